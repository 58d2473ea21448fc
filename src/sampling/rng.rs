//! Counter-based random numbers: every value is a pure function of
//! (seed, pixel, sample index, dimension), so an image depends only on the seed and the sample
//! count — never on thread count or scheduling — and any dimension of any sample can be
//! regenerated on its own (needed later for splitting and `--debug-pixel` re-tracing).
//!
//! Hand-written rather than taken from `rand`: `rand`'s generators are sequential streams, while
//! the renderer needs random access by (pixel, sample, dimension). The mixing function is the
//! 64-bit finaliser of SplitMix64 / MurmurHash3 (Steele et al. 2014), which passes BigCrush when
//! used as a counter-based generator. A stream made by [`SampleStream::with_qmc`] draws its
//! first dimensions from Owen-scrambled Sobol' points instead ([`crate::sampling::sobol`]),
//! still a pure function of the same four values.

/// Mixes 64 bits into 64 well-distributed bits (SplitMix64 finaliser).
#[inline(always)]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Converts the top 24 bits of `bits` to a float in [0, 1).
#[inline(always)]
pub fn to_unit_f32(bits: u64) -> f32 {
    ((bits >> 40) as u32) as f32 * (1.0 / 16_777_216.0)
}

/// A uniform value in [0, 1) that is a pure function of `words` (for decisions keyed by
/// data already random, such as a ray, where no stream dimension is free).
#[inline]
pub fn hash_to_unit(words: &[u32]) -> f32 {
    let mut h = 0x243f_6a88_85a3_08d3u64;
    for &w in words {
        h = mix64(h ^ u64::from(w).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    }
    to_unit_f32(h)
}

/// The random stream of one camera sample: (seed, pixel, sample index) fixed, dimensions drawn
/// in order. Cheap to create (two mixes). Deliberately not `Copy`: a copy replays the same
/// numbers, so a path that forks (splitting) must ask for [`SampleStream::branch`] instead.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SampleStream {
    key: u64,
    dimension: u32,
    /// Dimensions below this come from Owen-scrambled Sobol' points
    /// ([`crate::sampling::sobol`]) at the sample's index; 0: every dimension is independent.
    qmc_dimensions: u32,
    /// The sample index, bit-reversed (what the Sobol' draws take).
    reversed_index: u32,
    /// The pixel's key under the seed (the Sobol' draws' scrambles are per pixel and
    /// dimension, the same for every sample of the pixel).
    pixel_key: u64,
}

impl SampleStream {
    /// The stream for sample `sample_index` of pixel `pixel` under `seed`, every dimension
    /// independent.
    #[inline]
    pub fn new(seed: u64, pixel: u32, sample_index: u32) -> Self {
        Self::with_qmc(seed, pixel, sample_index, 0)
    }

    /// [`Self::new`] whose first `qmc_dimensions` dimensions are Owen-scrambled Sobol'
    /// points: a pixel's samples are then stratified against each other in every draw of
    /// those dimensions (a 2D draw's first 2^m samples form a (0, m, 2)-net), each sample
    /// still uniform on its own. The later dimensions are those of [`Self::new`].
    #[inline]
    pub fn with_qmc(seed: u64, pixel: u32, sample_index: u32, qmc_dimensions: u32) -> Self {
        let seed_key = mix64(seed ^ 0x9e37_79b9_7f4a_7c15);
        let key = mix64(
            seed_key
                ^ ((pixel as u64) << 32 | sample_index as u64).wrapping_mul(0xd6e8_feb8_6659_fd93),
        );
        let pixel_key = if qmc_dimensions > 0 {
            mix64(seed_key ^ (pixel as u64).wrapping_mul(0xa076_1d64_78bd_642f))
        } else {
            0
        };
        Self {
            key,
            dimension: 0,
            qmc_dimensions,
            reversed_index: sample_index.reverse_bits(),
            pixel_key,
        }
    }

    /// The Sobol' draws' seeds for the draw at dimension `d` (index shuffle and first
    /// scramble; second scramble).
    #[inline(always)]
    fn qmc_seeds(&self, d: u32) -> (u64, u32) {
        let s = mix64(self.pixel_key ^ u64::from(d).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        // The third seed from the same 64 bits by one odd multiply (a bijection whose top
        // half depends on every bit): the scramble hashes it further.
        (s, (s.wrapping_mul(0xe703_7ed1_a0b4_28db) >> 32) as u32)
    }

    /// Jumps to a given dimension (so the integrator can give each bounce a fixed block).
    #[inline]
    pub fn set_dimension(&mut self, dimension: u32) {
        self.dimension = dimension;
    }

    /// The current dimension index.
    #[inline]
    pub fn dimension(&self) -> u32 {
        self.dimension
    }

    /// The stream of child `k` of a path that splits here: an independent key derived from this
    /// stream's key, `k` and the current dimension (so children split at different bounces
    /// differ too), at the same dimension, so the child keeps the per-bounce block layout.
    /// Deterministic: the same parent state and `k` give the same child.
    #[inline]
    pub fn branch(&self, k: u32) -> Self {
        let salt = ((k as u64) << 32 | self.dimension as u64) ^ 0x632b_e59b_d9b4_e019;
        // A child continues on independent numbers: the Sobol' points stratify the samples
        // of a pixel, not the children of one vertex.
        Self {
            key: mix64(self.key ^ mix64(salt)),
            dimension: self.dimension,
            qmc_dimensions: 0,
            reversed_index: 0,
            pixel_key: 0,
        }
    }

    /// Next uniform value in [0, 1).
    #[inline(always)]
    pub fn next_1d(&mut self) -> f32 {
        let d = self.dimension;
        self.dimension = self.dimension.wrapping_add(1);
        if d < self.qmc_dimensions {
            let (s, _) = self.qmc_seeds(d);
            return crate::sampling::sobol::sample_1d(self.reversed_index, s);
        }
        to_unit_f32(mix64(
            self.key ^ u64::from(d).wrapping_mul(0x9e37_79b9_7f4a_7c15),
        ))
    }

    /// Next uniform point in [0, 1)².
    #[inline(always)]
    pub fn next_2d(&mut self) -> glam::Vec2 {
        let d = self.dimension;
        if d.wrapping_add(1) < self.qmc_dimensions {
            self.dimension = d + 2;
            let (s, s_y) = self.qmc_seeds(d);
            let (x, y) = crate::sampling::sobol::sample_2d(self.reversed_index, s, s_y);
            return glam::Vec2::new(x, y);
        }
        let x = self.next_1d();
        glam::Vec2::new(x, self.next_1d())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_is_deterministic_and_uniform() {
        let mut a = SampleStream::new(7, 12, 3);
        let mut b = SampleStream::new(7, 12, 3);
        for _ in 0..100 {
            assert_eq!(a.next_1d().to_bits(), b.next_1d().to_bits());
        }
        // Mean and variance of many draws across samples and dimensions.
        let n = 200_000;
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        let mut buckets = [0u32; 16];
        for i in 0..n {
            let mut st = SampleStream::new(1, i as u32 / 8, i as u32 % 8);
            st.set_dimension(i as u32 % 5);
            let x = st.next_1d() as f64;
            assert!((0.0..1.0).contains(&x));
            s += x;
            s2 += x * x;
            buckets[(x * 16.0) as usize] += 1;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!((mean - 0.5).abs() < 0.005, "mean {mean}");
        assert!((var - 1.0 / 12.0).abs() < 0.002, "var {var}");
        // Chi-square over 16 buckets, 15 dof: 99.9% quantile is 37.7.
        let e = n as f64 / 16.0;
        let chi: f64 = buckets.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        assert!(chi < 37.7, "chi2 {chi}");
    }

    #[test]
    fn branches_are_deterministic_and_independent() {
        let mut parent = SampleStream::new(3, 40, 7);
        parent.set_dimension(23);
        let draws = |s: &SampleStream| {
            let mut s = s.clone();
            (0..64).map(|_| s.next_1d()).collect::<Vec<f32>>()
        };
        // Deterministic, and the child keeps the parent's dimension.
        assert_eq!(parent.branch(1), parent.branch(1));
        assert_eq!(parent.branch(1).dimension(), 23);
        let own = draws(&parent);
        let kids: Vec<Vec<f32>> = (1..5).map(|k| draws(&parent.branch(k))).collect();
        for (i, a) in kids.iter().enumerate() {
            assert_ne!(a, &own, "child {} replays its parent", i + 1);
            for b in &kids[i + 1..] {
                assert_ne!(a, b);
            }
        }
        // Splitting at another dimension gives other children.
        let mut later = parent.clone();
        later.set_dimension(30);
        let mut a = parent.branch(1);
        let mut b = later.branch(1);
        b.set_dimension(23);
        assert_ne!(a.next_1d(), b.next_1d());
        // Independence: the correlation between a parent's and its children's values over many
        // streams is zero within statistical error (n = 20000 pairs: |ρ| < 4/sqrt(n) = 0.028).
        let n = 20_000;
        let (mut sx, mut sy, mut sxy, mut sxx, mut syy) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
        for i in 0..n {
            let mut p = SampleStream::new(11, i, 0);
            p.set_dimension(9);
            let x = p.clone().next_1d() as f64;
            let y = p.branch(1 + i % 3).next_1d() as f64;
            sx += x;
            sy += y;
            sxy += x * y;
            sxx += x * x;
            syy += y * y;
        }
        let nf = n as f64;
        let cov = sxy / nf - sx * sy / (nf * nf);
        let rho = cov / ((sxx / nf - (sx / nf).powi(2)) * (syy / nf - (sy / nf).powi(2))).sqrt();
        assert!(rho.abs() < 0.028, "parent/child correlation {rho}");
    }

    #[test]
    fn different_samples_differ() {
        let a = SampleStream::new(0, 0, 0).next_1d();
        let b = SampleStream::new(0, 0, 1).next_1d();
        let c = SampleStream::new(0, 1, 0).next_1d();
        let d = SampleStream::new(1, 0, 0).next_1d();
        assert!(a != b && a != c && a != d && b != c);
    }
}
