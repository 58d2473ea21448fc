//! Order-independent sums: a pixel's sums must come out the same bits whether its samples were
//! added one by one on one machine or as partial sums from several shards merged later
//! (`lodestar merge`). Floating-point addition is not associative, so the film does not add
//! in floating point: [`ExactSum`] keeps the summands' bits in three 32-bit-aligned integer
//! bins, which integer addition combines exactly in any order and any grouping.
//!
//! The idea is that of the binned ("indexed") reproducible sums of Demmel & Nguyen
//! (*Parallel Reproducible Summation*, IEEE Trans. Computers 64(7), 2015), made simpler by
//! integers: the binary expansion of every summand is cut at fixed absolute bit positions
//! (multiples of 32 above 2⁻¹⁰⁸⁸, below every finite `f64`) into 32-bit slices; the sum keeps
//! the slices of the three bins at and below the highest bin any summand reached, in `i64`
//! counters. Which bins are kept depends only on the largest summand, and the slices of each
//! summand are fixed by its value, so the state is a function of the multiset of summands:
//! bit-identical whatever the order or grouping. What it drops is below 2⁻⁶⁴ of the largest
//! summand per summand (an f64 running sum drops up to 2⁻⁵³ of the running total per add).
//! Up to 2³¹ summands fit without overflow.

/// The absolute bit position of bin 0's lowest bit (a multiple of 32 below 2⁻¹⁰⁷⁴).
const BASE: i32 = -1088;
/// Bins kept.
const BINS: usize = 3;

/// An order-independent sum of `f64` values; see the module docs. All-zero bits are the
/// empty sum (`Default`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, bytemuck::Zeroable)]
pub struct ExactSum {
    /// Index of the bin `bins[0]` holds; `bins[i]` holds bin `top - i`.
    top: i32,
    bins: [i64; BINS],
}

/// (mantissa as an integer, position of its lowest bit above `BASE`, sign) of a finite value.
#[inline]
fn decompose(x: f64) -> (u64, i32, bool) {
    let bits = x.to_bits();
    let exp = ((bits >> 52) & 0x7ff) as i32;
    let frac = bits & ((1u64 << 52) - 1);
    let (m, e) = if exp == 0 {
        (frac, -1074)
    } else {
        (frac | (1u64 << 52), exp - 1075)
    };
    (m, e - BASE, bits >> 63 == 1)
}

/// `v · 2^k` for any `k` (in steps that stay in range; deterministic).
fn scale(mut v: f64, mut k: i32) -> f64 {
    let pow2 = |k: i32| f64::from_bits(((k + 1023) as u64) << 52);
    while k > 1023 {
        v *= pow2(1023);
        k -= 1023;
    }
    while k < -1022 {
        v *= pow2(-1022);
        k += 1022;
    }
    v * pow2(k)
}

impl ExactSum {
    /// Moves the kept bins up so that `bins[0]` is bin `top` (dropping the lowest).
    #[inline]
    fn raise(&mut self, top: i32) {
        if top <= self.top {
            return;
        }
        let d = (top - self.top) as usize;
        for i in (0..BINS).rev() {
            self.bins[i] = if i >= d { self.bins[i - d] } else { 0 };
        }
        self.top = top;
    }

    /// Adds `x`; zero and non-finite values change nothing (the film rejects the latter first).
    #[inline]
    pub fn add(&mut self, x: f64) {
        if x == 0.0 || !x.is_finite() {
            return;
        }
        let (m, q, negative) = decompose(x);
        let highest_bit = q + 63 - m.leading_zeros() as i32; // ≥ 14
        self.raise(highest_bit >> 5);
        // The summand's bits from the lowest kept bin's lowest bit up: below 2⁹⁶, since its
        // highest bit is in the top bin.
        let s = q - 32 * (self.top - (BINS as i32 - 1));
        let wide = if s >= 0 {
            (m as u128) << s
        } else if s > -64 {
            (m >> -s) as u128
        } else {
            0
        };
        for i in 0..BINS {
            let slice = (wide >> (32 * (BINS - 1 - i))) as u32 as i64;
            self.bins[i] += if negative { -slice } else { slice };
        }
    }

    /// Adds another sum: the result is the sum of both sets of summands, exactly as if they
    /// had been added one by one.
    #[inline]
    pub fn merge(&mut self, other: &ExactSum) {
        let mut o = *other;
        let top = self.top.max(o.top);
        self.raise(top);
        o.raise(top);
        for i in 0..BINS {
            self.bins[i] += o.bins[i];
        }
    }

    /// The sum as an `f64` (a fixed function of the state, so as order-independent as it).
    #[inline]
    pub fn value(&self) -> f64 {
        let low = 32 * (self.top - (BINS as i32 - 1)) + BASE;
        if (-1022..=1023 - 32 * (BINS as i32 - 1)).contains(&low) {
            // Every bin's weight is a normal power of two: the very products and sums
            // `scale` forms below, without its range loops (the image mean computes this
            // three times per pixel).
            let mut acc = 0.0;
            let mut weight = f64::from_bits(((low + 1023) as u64) << 52);
            for i in (0..BINS).rev() {
                acc += self.bins[i] as f64 * weight;
                weight *= 4_294_967_296.0;
            }
            return acc;
        }
        self.value_by_scaling()
    }

    /// [`Self::value`] for any top bin (a subnormal or huge bin weight, scaled in steps).
    fn value_by_scaling(&self) -> f64 {
        let mut acc = 0.0;
        for i in (0..BINS).rev() {
            acc += scale(self.bins[i] as f64, 32 * (self.top - i as i32) + BASE);
        }
        acc
    }

    /// The state as (top bin, bins), for checkpoints.
    pub fn to_parts(&self) -> (i32, [i64; BINS]) {
        (self.top, self.bins)
    }

    /// The sum from [`Self::to_parts`]'s output; `None` if the top bin is out of range.
    pub fn from_parts(top: i32, bins: [i64; BINS]) -> Option<Self> {
        (0..=(1024 - BASE) / 32)
            .contains(&top)
            .then_some(Self { top, bins })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng, seq::SliceRandom};

    fn sum_of(values: &[f64]) -> ExactSum {
        let mut s = ExactSum::default();
        for &v in values {
            s.add(v);
        }
        s
    }

    /// Heavy-tailed values over a wide range, as radiance samples with fireflies are.
    fn values(n: usize, seed: u64, signed: bool) -> Vec<f64> {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let u: f64 = rng.random();
                let v = (u * 60.0 - 30.0).exp2() * rng.random::<f64>();
                let v = v as f32 as f64; // samples are f32
                if signed && rng.random::<bool>() {
                    -v
                } else {
                    v
                }
            })
            .collect()
    }

    /// Any order and any grouping into merged partial sums give the same state and value.
    #[test]
    fn order_and_grouping_do_not_matter() {
        for signed in [false, true] {
            let v = values(2000, 7, signed);
            let reference = sum_of(&v);
            let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
            for _ in 0..20 {
                let mut w = v.clone();
                w.shuffle(&mut rng);
                assert_eq!(sum_of(&w), reference);
                let cut1 = rng.random_range(0..w.len());
                let cut2 = rng.random_range(cut1..=w.len());
                let mut merged = sum_of(&w[cut2..]);
                let mut middle = sum_of(&w[cut1..cut2]);
                middle.merge(&sum_of(&w[..cut1]));
                merged.merge(&middle);
                assert_eq!(merged, reference);
                assert_eq!(merged.value().to_bits(), reference.value().to_bits());
            }
        }
        // A plain f64 sum does depend on the order for these values (so the test can fail).
        let v = values(2000, 7, false);
        let mut w = v.clone();
        w.reverse();
        assert_ne!(v.iter().sum::<f64>(), w.iter().sum::<f64>());
    }

    /// The fast path of `value` gives the bits of the scaling one, for sums of values of every
    /// magnitude (subnormal to near overflow, where the fast path does not apply), signed.
    #[test]
    fn value_fast_path_matches_scaling() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let mut fast = 0;
        for k in 0..4000 {
            let e = rng.random_range(-1074..1020);
            let n = 1 + k % 7;
            let mut s = ExactSum::default();
            for _ in 0..n {
                let m: f64 = rng.random_range(-1.0..1.0);
                s.add(scale(m, e - rng.random_range(0..40)));
            }
            let (v, slow) = (s.value(), s.value_by_scaling());
            assert_eq!(v.to_bits(), slow.to_bits(), "{s:?}: {v} vs {slow}");
            fast += (-1022..=1023 - 64).contains(&(32 * (s.top - 2) + BASE)) as u32;
        }
        // Both paths were taken.
        assert!(
            fast > 1000 && fast < 3990,
            "{fast} of 4000 on the fast path"
        );
    }

    /// The value matches a high-precision sum (f64 pairs summed exactly by two-sum) to a few
    /// f64 ulps, with values from 2⁻³⁰ to 2³⁰, tiny values, subnormals and huge values.
    #[test]
    fn value_is_accurate() {
        let exact = |v: &[f64]| {
            // Neumaier's compensated sum, accurate to an ulp for these sizes.
            let (mut s, mut c) = (0.0f64, 0.0f64);
            for &x in v {
                let t = s + x;
                c += if s.abs() >= x.abs() {
                    (s - t) + x
                } else {
                    (x - t) + s
                };
                s = t;
            }
            s + c
        };
        for (seed, signed) in [(1, false), (2, true)] {
            let v = values(5000, seed, signed);
            let (got, want) = (sum_of(&v).value(), exact(&v));
            assert!(
                (got - want).abs() <= 4.0 * f64::EPSILON * want.abs(),
                "{got} {want}"
            );
        }
        assert_eq!(sum_of(&[1e-310, 2e-310]).value(), 1e-310 + 2e-310);
        assert_eq!(sum_of(&[1e300, 1e300]).value(), 2e300);
        assert_eq!(sum_of(&[0.5, 0.25, -0.75]).value(), 0.0);
        assert_eq!(sum_of(&[3.0, f64::NAN, f64::INFINITY, 4.0]).value(), 7.0);
        assert_eq!(ExactSum::default().value(), 0.0);
        // Below 2⁻⁶⁴ of the largest summand is dropped, not above.
        assert_eq!(sum_of(&[1.0, 2f64.powi(-40)]).value(), 1.0 + 2f64.powi(-40));
    }

    /// The state is the one the definition gives: the top bin is the highest bin of any
    /// summand, and each kept bin holds the signed sum of the summands' 32 bits in it (computed
    /// here bin by bin, straight from each value's binary expansion).
    #[test]
    fn state_matches_the_definition() {
        let bits_in_bin = |x: f64, j: i32| -> i64 {
            let (m, q, neg) = decompose(x);
            let s = q - 32 * j;
            let v = if s >= 32 || s <= -64 {
                0
            } else if s >= 0 {
                ((m as u128) << s) as u32
            } else {
                (m >> -s) as u32
            } as i64;
            if neg { -v } else { v }
        };
        let top_bin = |x: f64| {
            let (m, q, _) = decompose(x);
            (q + 63 - m.leading_zeros() as i32) / 32
        };
        let cases = [
            values(3000, 11, false),
            values(3000, 12, true),
            vec![3e300, 1.0, 2e290, -5e295, 1e-310],
        ];
        for mut v in cases {
            v.extend([1e-310, -2.5e-20, 7.0]);
            let top = v.iter().map(|&x| top_bin(x)).max().unwrap();
            let bins: [i64; 3] =
                std::array::from_fn(|i| v.iter().map(|&x| bits_in_bin(x, top - i as i32)).sum());
            assert_eq!(sum_of(&v).to_parts(), (top, bins));
        }
    }

    #[test]
    fn parts_round_trip_and_are_checked() {
        let s = sum_of(&values(100, 4, true));
        let (t, b) = s.to_parts();
        assert_eq!(ExactSum::from_parts(t, b), Some(s));
        assert_eq!(ExactSum::from_parts(-1, b), None);
        assert_eq!(ExactSum::from_parts(10_000, b), None);
    }
}
