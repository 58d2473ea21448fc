//! The film: per-pixel sums, sums of squares and sample counts (the statistics adaptive
//! sampling and adjoint-driven roulette need), plus first-hit AOVs.
//!
//! Everything an image is made of — the radiance sums and sums of squares, the counts and the
//! first-hit AOVs — is summed order-independently ([`exact::ExactSum`], fixed point for the
//! AOVs), so the image is bit-identical whatever the thread count, however the render was split
//! into passes, and when shards of its samples rendered apart are merged (`lodestar merge`).
//! Samples are still added in sample-index order (the adaptive estimators' running state,
//! which no image shows except adaptive renders' `error` AOV, depends on it).
//!
//! The image is [`Film::estimate`]: each pixel's mean, or in a learning render its samples'
//! mean weighted per training stage by inverse variance ([`stages`]).

pub mod adaptive;
pub mod exact;
pub mod output;
pub mod stages;

use exact::ExactSum;
use glam::{DVec3, Vec3};
use rayon::prelude::*;

/// Fixed-point scale of the first-hit AOV sums (albedo, normal): 2⁻²⁴ steps.
const AOV_SCALE: f64 = 16_777_216.0;
/// Per-sample bound of an albedo or normal component in the AOV sums (2³¹ samples of it fit
/// an `i64`).
const AOV_LIMIT: f64 = 255.0;

/// A merge of pixels that would hold 2³¹ samples or more (the film's exact sums hold fewer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("more than 2³¹ samples in a pixel")]
pub struct SampleOverflow;

/// Statistics of one pixel.
#[derive(Clone, Copy, Debug, Default, bytemuck::Zeroable)]
pub struct Pixel {
    /// Sums of the radiance samples and of their squares, per channel, order-independent.
    pub sum: [ExactSum; 3],
    pub sum_sq: [ExactSum; 3],
    /// Sum of the samples with even index (the "A" buffer of the two-buffer error estimate;
    /// adaptive state, in sample order).
    pub sum_even: DVec3,
    /// Welford running mean and M2 of the samples' luminance (adaptive sampling's variance
    /// estimate; numerically stable whatever the sample count).
    pub lum_mean: f64,
    pub lum_m2: f64,
    pub count: u32,
    /// Samples rejected as NaN, infinite or negative (counted, never added).
    pub invalid: u32,
    /// First-hit albedo and normal sums in fixed point ([`AOV_SCALE`]), depth order-independent.
    pub albedo: [i64; 3],
    pub normal: [i64; 3],
    pub depth: ExactSum,
    /// Rays traced (camera, extension and shadow) for this pixel's samples, valid and
    /// invalid: adaptive sampling's cost per sample. Adaptive state, no image shows it; a
    /// function of the seed and the sample indices, so deterministic whatever the threads.
    pub rays: u64,
}

/// A first-hit AOV component in fixed point (NaN counts as 0).
#[inline]
fn fixed(v: f32) -> i64 {
    let v = if v.is_nan() { 0.0 } else { v as f64 };
    let y = v.clamp(-AOV_LIMIT, AOV_LIMIT) * AOV_SCALE;
    // Rounded half away from zero (`as` truncates; `f64::round` is a libm call on baseline x86-64).
    (y + if y >= 0.0 { 0.5 } else { -0.5 }) as i64
}

impl Pixel {
    /// Index of the next sample of this pixel (valid and invalid samples both use one up, so
    /// a rejected sample is never drawn again).
    #[inline]
    pub fn next_index(&self) -> u32 {
        self.count + self.invalid
    }

    /// Adds one sample; a NaN, infinite or negative radiance is counted in `invalid` instead.
    #[inline]
    pub fn add(&mut self, radiance: Vec3, albedo: Vec3, normal: Vec3, depth: f32) {
        if !radiance.is_finite() || radiance.min_element() < 0.0 {
            self.invalid += 1;
            return;
        }
        let r = radiance.as_dvec3();
        if self.count.is_multiple_of(2) {
            self.sum_even += r;
        }
        for c in 0..3 {
            // An f32 and its square are exact in f64: the sums see the sample's exact value.
            self.sum[c].add(r[c]);
            self.sum_sq[c].add(r[c] * r[c]);
        }
        self.count += 1;
        let l = crate::color::luminance_f64(r);
        let delta = l - self.lum_mean;
        self.lum_mean += delta / self.count as f64;
        self.lum_m2 += delta * (l - self.lum_mean);
        for c in 0..3 {
            self.albedo[c] += fixed(albedo[c]);
            self.normal[c] += fixed(normal[c]);
        }
        if depth.is_finite() {
            self.depth.add(depth as f64);
        }
    }

    /// Merges another pixel's statistics of other samples (a shard of the same pixel): exact
    /// for everything an image shows; the adaptive running state is combined by Chan et al.'s
    /// pairwise update (not bit-identical to one sequential run).
    pub fn merge(&mut self, o: &Pixel) -> Result<(), SampleOverflow> {
        let count = self
            .count
            .checked_add(o.count)
            .filter(|&c| c < 1 << 31)
            .ok_or(SampleOverflow)?;
        for c in 0..3 {
            self.sum[c].merge(&o.sum[c]);
            self.sum_sq[c].merge(&o.sum_sq[c]);
            self.albedo[c] += o.albedo[c];
            self.normal[c] += o.normal[c];
        }
        self.depth.merge(&o.depth);
        self.sum_even += o.sum_even;
        let (na, nb) = (self.count as f64, o.count as f64);
        if count > 0 {
            let delta = o.lum_mean - self.lum_mean;
            let n = na + nb;
            self.lum_m2 += o.lum_m2 + delta * delta * na * nb / n;
            self.lum_mean += delta * nb / n;
        }
        self.count = count;
        self.invalid += o.invalid;
        self.rays += o.rays;
        Ok(())
    }

    /// Rays per sample (valid and invalid samples both cost rays), 0 before any sample.
    #[inline]
    pub fn rays_per_sample(&self) -> f64 {
        let n = self.count as u64 + self.invalid as u64;
        if n == 0 {
            0.0
        } else {
            self.rays as f64 / n as f64
        }
    }

    /// The radiance sum per channel.
    #[inline]
    pub fn sum(&self) -> DVec3 {
        DVec3::new(
            self.sum[0].value(),
            self.sum[1].value(),
            self.sum[2].value(),
        )
    }

    /// The sum of squared radiance per channel.
    #[inline]
    pub fn sum_sq(&self) -> DVec3 {
        DVec3::new(
            self.sum_sq[0].value(),
            self.sum_sq[1].value(),
            self.sum_sq[2].value(),
        )
    }

    /// Mean first-hit albedo, normal and depth (the AOVs).
    pub fn first_hit(&self) -> (Vec3, Vec3, f32) {
        if self.count == 0 {
            return (Vec3::ZERO, Vec3::ZERO, 0.0);
        }
        let n = self.count as f64;
        let avg = |v: [i64; 3]| DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64) / (AOV_SCALE * n);
        (
            avg(self.albedo).as_vec3(),
            avg(self.normal).as_vec3(),
            (self.depth.value() / n) as f32,
        )
    }

    /// The pixel's estimate (mean of its samples).
    #[inline]
    pub fn mean(&self) -> Vec3 {
        if self.count == 0 {
            Vec3::ZERO
        } else {
            (self.sum() / self.count as f64).as_vec3()
        }
    }

    /// Variance of the pixel's mean, per channel (sample variance / n).
    #[inline]
    pub fn variance_of_mean(&self) -> Vec3 {
        if self.count < 2 {
            return Vec3::ZERO;
        }
        (self.sample_variance() / self.count as f64).as_vec3()
    }

    /// The unbiased sample variance of one sample, per channel, from the exact sums (0 with
    /// fewer than two samples).
    #[inline]
    pub fn sample_variance(&self) -> DVec3 {
        if self.count < 2 {
            return DVec3::ZERO;
        }
        let n = self.count as f64;
        let mean = self.sum() / n;
        ((self.sum_sq() / n - mean * mean) * (n / (n - 1.0))).max(DVec3::ZERO)
    }
}

/// The image being rendered.
#[derive(Clone, Debug)]
pub struct Film {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<Pixel>,
    /// A learning render's stages, when its estimate weights them by inverse variance
    /// ([`stages`]); the sums above stay every sample's, unweighted.
    pub stages: Option<Box<stages::Stages>>,
}

impl Film {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            // All-zero bits are `Pixel::default()` (test `zeroed_pixels_are_empty`), so the
            // allocation is a zeroed one: the system's fresh pages, no 328 bytes written per
            // pixel (a 256² film is 21 MB) before the pass that writes them anyway.
            pixels: bytemuck::zeroed_vec(width as usize * height as usize),
            stages: None,
        }
    }

    /// The image: each pixel's mean, or with [`stages`](Self::stages) its stage-weighted
    /// mean. What the outputs write and comparisons measure.
    pub fn estimate(&self) -> Vec<Vec3> {
        match &self.stages {
            Some(s) => s.estimate(&self.pixels),
            // In parallel on the current pool (per-pixel, so the same on any thread count).
            None => self
                .pixels
                .par_iter()
                .with_min_len(4096)
                .map(Pixel::mean)
                .collect(),
        }
    }

    /// Starts weighting stages, the first beginning now; `tally` is the film's.
    pub fn start_stages(&mut self, tally: &Tally) {
        self.stages = Some(Box::new(if tally.is_blank() {
            // Not read: a new film's pages stay unmapped until the first pass writes them.
            stages::Stages::blank(self.pixels.len(), self.width)
        } else {
            stages::Stages::new(&self.pixels, self.width)
        }));
    }

    /// Ends the current stage if it can be judged (see [`stages::Stages::close`]).
    pub fn close_stage(&mut self) -> bool {
        match &mut self.stages {
            Some(s) => s.close(&self.pixels),
            None => false,
        }
    }

    /// Samples per pixel, minimum over the film.
    pub fn min_spp(&self) -> u32 {
        self.tally().min_spp
    }

    /// Samples rejected as invalid, over the film.
    pub fn invalid_samples(&self) -> u64 {
        self.tally().invalid
    }

    /// Total samples taken.
    pub fn total_samples(&self) -> u64 {
        self.tally().samples
    }

    /// Mean radiance over the image ([`estimate`](Self::estimate)'s).
    pub fn mean(&self) -> Vec3 {
        let s: DVec3 = self.estimate().iter().map(|p| p.as_dvec3()).sum();
        (s / self.pixels.len().max(1) as f64).as_vec3()
    }

    /// The film's sample counts in one sweep (a 256² film is 21 MB: the render driver keeps
    /// this instead of walking the film for each count; passes tally their rows as they
    /// finish them, see [`Tally::of_row`]).
    pub fn tally(&self) -> Tally {
        let w = (self.width as usize).max(1);
        let mut t = Tally::EMPTY;
        for row in self.pixels.chunks(w) {
            t.merge(&Tally::of_row(row));
        }
        if self.pixels.is_empty() {
            t.min_spp = 0;
        }
        t
    }
}

/// Sample counts over a set of pixels: what the render driver plans and reports by.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tally {
    /// Pixels tallied.
    pub pixels: u64,
    /// Valid samples.
    pub samples: u64,
    /// Samples rejected as invalid.
    pub invalid: u64,
    /// Pixels without a valid sample.
    pub empty: u64,
    /// Fewest valid samples of a pixel (`u32::MAX` over no pixel).
    pub min_spp: u32,
}

impl Tally {
    /// The tally of no pixel.
    pub const EMPTY: Tally = Tally {
        pixels: 0,
        samples: 0,
        invalid: 0,
        empty: 0,
        min_spp: u32::MAX,
    };

    /// The tally of `pixels` pixels that hold no sample.
    pub fn blank(pixels: u64) -> Tally {
        Tally {
            pixels,
            samples: 0,
            invalid: 0,
            empty: pixels,
            min_spp: 0,
        }
    }

    /// The tally of `row`'s pixels.
    pub fn of_row(row: &[Pixel]) -> Tally {
        let mut t = Tally::EMPTY;
        t.pixels = row.len() as u64;
        for p in row {
            t.samples += p.count as u64;
            t.invalid += p.invalid as u64;
            t.empty += (p.count == 0) as u64;
            t.min_spp = t.min_spp.min(p.count);
        }
        t
    }

    /// Adds another set of pixels' tally.
    pub fn merge(&mut self, o: &Tally) {
        self.pixels += o.pixels;
        self.samples += o.samples;
        self.invalid += o.invalid;
        self.empty += o.empty;
        self.min_spp = self.min_spp.min(o.min_spp);
    }

    /// Does no pixel hold a sample, valid or not (so every pixel is empty)?
    pub fn is_blank(&self) -> bool {
        self.samples == 0 && self.invalid == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A zeroed allocation (what `Film::new` makes) holds empty pixels, field for field, and
    /// they take samples as `Pixel::default()` does.
    #[test]
    fn zeroed_pixels_are_empty() {
        let film = Film::new(3, 2);
        let mut zeroed = film.pixels[4];
        let mut default = Pixel::default();
        assert_eq!(format!("{zeroed:?}"), format!("{default:?}"));
        for v in [0.5f32, 3.0, 1e-30] {
            zeroed.add(Vec3::splat(v), Vec3::ONE, Vec3::Z, 2.0);
            default.add(Vec3::splat(v), Vec3::ONE, Vec3::Z, 2.0);
        }
        assert_eq!(format!("{zeroed:?}"), format!("{default:?}"));
        assert_eq!(zeroed.sum[0], default.sum[0]);
        assert_eq!(film.total_samples(), 0);
    }

    #[test]
    fn pixel_statistics() {
        let mut p = Pixel::default();
        for v in [1.0f32, 2.0, 3.0, 4.0] {
            p.add(Vec3::splat(v), Vec3::ZERO, Vec3::ZERO, 0.0);
        }
        assert_eq!(p.count, 4);
        assert!((p.mean().x - 2.5).abs() < 1e-6);
        // Sample variance 5/3, of the mean 5/12.
        assert!((p.variance_of_mean().x - 5.0 / 12.0).abs() < 1e-6);
        // Invalid samples are counted, not added, and use up a sample index.
        p.add(Vec3::new(f32::NAN, 0.0, 0.0), Vec3::ZERO, Vec3::ZERO, 0.0);
        p.add(
            Vec3::new(0.0, f32::INFINITY, 0.0),
            Vec3::ZERO,
            Vec3::ZERO,
            0.0,
        );
        p.add(Vec3::new(0.0, 0.0, -1.0), Vec3::ZERO, Vec3::ZERO, 0.0);
        assert_eq!((p.count, p.invalid, p.next_index()), (4, 3, 7));
        assert!((p.mean().x - 2.5).abs() < 1e-6);
    }
}
