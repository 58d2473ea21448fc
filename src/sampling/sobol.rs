//! Owen-scrambled Sobol' points with hash-based scrambling and per-dimension index shuffles
//! (Burley 2020, "Practical Hash-based Owen Scrambling", JCGT 9(4)): the sampler the camera
//! and the first bounces draw from with `integrator.sampler = "sobol"`.
//!
//! Each draw of a sample (a 1D draw, or a 2D draw of two consecutive dimensions) uses the
//! first one or two Sobol' dimensions — van der Corput and the Pascal-matrix dimension, a
//! (0, 2)-sequence — at the pixel's sample index after a nested uniform scramble of that index
//! with a seed of its own (so draws of different dimensions are decorrelated, "padding"),
//! then Owen-scrambles the point with seeds of its own. Every point is uniformly distributed
//! on its own (the estimator stays unbiased), and the first 2^m samples of a pixel form a
//! (0, m, 2)-net in every 2D draw: stratified in every dyadic grid of 2^m cells. Hand-written
//! (two dimensions need only the 32 direction numbers below) because the crate that offers
//! this, `sobol_burley` 0.5, caps a sequence at 2^16 samples, which a long render, a
//! reference or a farm's merged shards pass; here the index is any `u32`.

/// The sampler of a render's camera samples (`integrator.sampler`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplerKind {
    /// Every dimension an independent uniform number (hashed from seed, pixel, sample index
    /// and dimension).
    Independent,
    /// The camera's and the first bounces' dimensions from Owen-scrambled Sobol' points,
    /// stratified across a pixel's samples; later dimensions independent.
    Sobol,
}

/// Direction numbers of Sobol' dimension 1 (primitive polynomial x + 1, m₁ = 1:
/// mₖ = 2mₖ₋₁ ⊕ mₖ₋₁), bit-reversed: entry k is the reversed direction number of index bit k,
/// so XOR-ing the entries of an index's set bits gives the point already reversed, as the
/// scramble wants it.
const REVERSED_DIRECTIONS_1: [u32; 32] = {
    let mut v = [0u32; 32];
    let mut m: u32 = 1;
    let mut k = 0;
    while k < 32 {
        // vₖ = mₖ · 2^(31 − k) as a 32-bit fraction, then reversed: mₖ reversed into the
        // top k + 1 bits becomes mₖ's bits at the bottom, i.e. reverse(mₖ << (31 − k)).
        v[k] = (m << (31 - k)).reverse_bits();
        if k < 31 {
            m = (m << 1) ^ m;
        }
        k += 1;
    }
    v
};

/// Per-byte tables of [`REVERSED_DIRECTIONS_1`]: the reversed dimension-1 point of an index
/// is four loads and three XORs, with no branch on the index's bits.
const TABLE_1: [[u32; 256]; 4] = {
    let mut t = [[0u32; 256]; 4];
    let mut byte = 0;
    while byte < 4 {
        let mut b = 0;
        while b < 256 {
            let mut x = 0u32;
            let mut bit = 0;
            while bit < 8 {
                if b & (1 << bit) != 0 {
                    x ^= REVERSED_DIRECTIONS_1[byte * 8 + bit];
                }
                bit += 1;
            }
            t[byte][b] = x;
            b += 1;
        }
        byte += 1;
    }
    t
};

/// The bit-reversed Sobol' dimension-1 point of `index`.
#[inline(always)]
fn reversed_sobol_1(index: u32) -> u32 {
    let b = index.to_le_bytes();
    TABLE_1[0][b[0] as usize]
        ^ TABLE_1[1][b[1] as usize]
        ^ TABLE_1[2][b[2] as usize]
        ^ TABLE_1[3][b[3] as usize]
}

/// A hash in which every output bit depends only on the input bits at or below it (additions
/// and multiplications by even constants carry upward only): applied to a bit-reversed value it
/// is a nested uniform (Owen) scramble of it. The constants are those of Burley 2020 §3.
#[inline(always)]
fn upward_hash(mut x: u32, seed: u32) -> u32 {
    x = x.wrapping_add(seed);
    x ^= x.wrapping_mul(0x6c50_b47c);
    x ^= x.wrapping_mul(0xb82f_1e52);
    x ^= x.wrapping_mul(0xc7af_e638);
    x ^= x.wrapping_mul(0x8d22_f6e6);
    x
}

/// A 32-bit fraction as an `f32` in [0, 1) (its top 24 bits, exactly representable).
#[inline(always)]
fn to_unit(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// The shuffled index of a draw: a nested uniform scramble of `index` (in bit-reversed order,
/// so the first 2^m indices map onto one aligned block of 2^m, which for a (0, 2)-sequence is
/// again a (0, m, 2)-net). Returned bit-reversed, as both dimensions below take it.
#[inline(always)]
fn shuffled_reversed(reversed_index: u32, seed: u32) -> u32 {
    upward_hash(reversed_index, seed)
}

/// The 1D draw at `reversed_index` (the pixel's sample index, bit-reversed) with the draw's
/// 64-bit `seed`: the scrambled van der Corput point of the shuffled index.
#[inline(always)]
pub fn sample_1d(reversed_index: u32, seed: u64) -> f32 {
    // `r` is the shuffled index reversed, which is also its van der Corput point; the point's
    // Owen scramble is reverse(hash(reverse(point))).
    let r = shuffled_reversed(reversed_index, seed as u32);
    to_unit(upward_hash(r.reverse_bits(), (seed >> 32) as u32).reverse_bits())
}

/// The 2D draw at `reversed_index` with the draw's seeds: Sobol' dimensions 0 and 1 of the
/// shuffled index, each Owen-scrambled with a seed of its own.
#[inline(always)]
pub fn sample_2d(reversed_index: u32, seed: u64, seed_y: u32) -> (f32, f32) {
    let r = shuffled_reversed(reversed_index, seed as u32);
    let shuffled = r.reverse_bits();
    let x = upward_hash(shuffled, (seed >> 32) as u32).reverse_bits();
    let y = upward_hash(reversed_sobol_1(shuffled), seed_y).reverse_bits();
    (to_unit(x), to_unit(y))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sobol' dimension 1 unscrambled, by its definition (Gray-code-free: XOR of the direction
    /// numbers of the index's set bits).
    fn sobol_1(index: u32) -> u32 {
        (0..32)
            .filter(|&k| index & (1 << k) != 0)
            .fold(0, |x, k| x ^ REVERSED_DIRECTIONS_1[k].reverse_bits())
    }

    /// The known start of dimension 1 in index (not Gray-code) order: 0, 1/2, 3/4, 1/4, 5/8,
    /// 1/8, 3/8, 7/8.
    #[test]
    fn dimension_one_is_sobols_second_dimension() {
        let expected = [0.0, 0.5, 0.75, 0.25, 0.625, 0.125, 0.375, 0.875];
        for (i, &e) in expected.iter().enumerate() {
            let x = sobol_1(i as u32) as f64 / 4_294_967_296.0;
            assert_eq!(x, e, "index {i}");
            assert_eq!(reversed_sobol_1(i as u32), sobol_1(i as u32).reverse_bits());
        }
        for i in [255u32, 256, 65_535, 1 << 20, u32::MAX] {
            assert_eq!(reversed_sobol_1(i), sobol_1(i).reverse_bits(), "index {i}");
        }
    }

    /// Does every cell of every dyadic 2^a × 2^(m−a) grid hold exactly one of the points?
    fn is_net(points: &[(f32, f32)], m: u32) -> bool {
        (0..=m).all(|a| {
            let (nx, ny) = (1usize << a, 1usize << (m - a));
            let mut cells = vec![0u32; nx * ny];
            for &(x, y) in points {
                let cx = ((x as f64 * nx as f64) as usize).min(nx - 1);
                let cy = ((y as f64 * ny as f64) as usize).min(ny - 1);
                cells[cy * nx + cx] += 1;
            }
            cells.iter().all(|&c| c == 1)
        })
    }

    /// The first 2^m samples of a 2D draw are a (0, m, 2)-net for every seed (the index
    /// shuffle keeps a prefix one aligned block, the scramble keeps nets), and of a 1D draw
    /// one point per interval of 2^−m.
    #[test]
    fn prefixes_are_nets_for_every_seed() {
        for s in 0..40u64 {
            let seed = crate::sampling::rng::mix64(s + 1);
            let seed_y = crate::sampling::rng::mix64(s + 1000) as u32;
            for m in 0..=10u32 {
                let n = 1u32 << m;
                let pts: Vec<(f32, f32)> = (0..n)
                    .map(|i| sample_2d(i.reverse_bits(), seed, seed_y))
                    .collect();
                assert!(is_net(&pts, m), "seed {s}, m {m}");
                let mut cells = vec![0u32; n as usize];
                for i in 0..n {
                    let x = sample_1d(i.reverse_bits(), seed);
                    cells[((x as f64 * n as f64) as usize).min(n as usize - 1)] += 1;
                }
                assert!(cells.iter().all(|&c| c == 1), "1D, seed {s}, m {m}");
            }
        }
    }

    /// Over seeds, a draw is uniform (chi-square over 64 bins, 1D and both 2D coordinates)
    /// and the two coordinates of a 2D draw are uncorrelated: each point alone is a uniform
    /// random point, so the estimators stay unbiased.
    #[test]
    fn each_point_is_uniform_over_seeds() {
        let n = 64_000u64;
        let mut bins = [[0u32; 64]; 3];
        let (mut sxy, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..n {
            let seed = crate::sampling::rng::mix64(k ^ 0x5555);
            let index = (k % 37) as u32;
            let a = sample_1d(index.reverse_bits(), seed);
            let (x, y) = sample_2d(index.reverse_bits(), seed, (seed >> 17) as u32);
            for (b, v) in bins.iter_mut().zip([a, x, y]) {
                assert!((0.0..1.0).contains(&v));
                b[(v * 64.0) as usize] += 1;
            }
            sxy += f64::from(x) * f64::from(y);
            sx += f64::from(x);
            sy += f64::from(y);
        }
        let e = n as f64 / 64.0;
        for b in &bins {
            let chi: f64 = b.iter().map(|&c| (f64::from(c) - e).powi(2) / e).sum();
            // 63 degrees of freedom: the 0.999 quantile is 103.4.
            assert!(chi < 103.4, "chi2 {chi}");
        }
        let nf = n as f64;
        let cov = sxy / nf - (sx / nf) * (sy / nf);
        // Uncorrelated: |ρ| = |cov| · 12 below 5 standard errors (1/√n).
        assert!(
            (cov * 12.0).abs() < 5.0 / nf.sqrt(),
            "correlation {}",
            cov * 12.0
        );
    }
}
