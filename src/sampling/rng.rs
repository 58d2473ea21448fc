//! Counter-based random numbers: every value is a pure function of
//! (seed, pixel, sample index, dimension), so an image depends only on the seed and the sample
//! count — never on thread count or scheduling — and any dimension of any sample can be
//! regenerated on its own (needed later for splitting and `--debug-pixel` re-tracing).
//!
//! Hand-written rather than taken from `rand`: `rand`'s generators are sequential streams, while
//! the renderer needs random access by (pixel, sample, dimension). The mixing function is the
//! 64-bit finaliser of SplitMix64 / MurmurHash3 (Steele et al. 2014), which passes BigCrush when
//! used as a counter-based generator.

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

/// The random stream of one camera sample: (seed, pixel, sample index) fixed, dimensions drawn
/// in order. Cheap to create (two mixes) and `Copy`, so a path can fork it.
#[derive(Clone, Copy, Debug)]
pub struct SampleStream {
    key: u64,
    dimension: u32,
}

impl SampleStream {
    /// The stream for sample `sample_index` of pixel `pixel` under `seed`.
    #[inline]
    pub fn new(seed: u64, pixel: u32, sample_index: u32) -> Self {
        let key = mix64(
            mix64(seed ^ 0x9e37_79b9_7f4a_7c15)
                ^ ((pixel as u64) << 32 | sample_index as u64).wrapping_mul(0xd6e8_feb8_6659_fd93),
        );
        Self { key, dimension: 0 }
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

    /// Next uniform value in [0, 1).
    #[inline(always)]
    pub fn next_1d(&mut self) -> f32 {
        let d = self.dimension as u64;
        self.dimension = self.dimension.wrapping_add(1);
        to_unit_f32(mix64(self.key ^ d.wrapping_mul(0x9e37_79b9_7f4a_7c15)))
    }

    /// Next uniform point in [0, 1)².
    #[inline(always)]
    pub fn next_2d(&mut self) -> glam::Vec2 {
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
    fn different_samples_differ() {
        let a = SampleStream::new(0, 0, 0).next_1d();
        let b = SampleStream::new(0, 0, 1).next_1d();
        let c = SampleStream::new(0, 1, 0).next_1d();
        let d = SampleStream::new(1, 0, 0).next_1d();
        assert!(a != b && a != c && a != d && b != c);
    }
}
