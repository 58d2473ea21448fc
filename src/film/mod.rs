//! The film: per-pixel sums, sums of squares and sample counts (the statistics adaptive
//! sampling and adjoint-driven roulette need), plus first-hit AOVs.
//!
//! Samples are added to a pixel strictly in sample-index order, so the sums — and the image —
//! are bit-identical whatever the thread count and however the render was split into passes.

pub mod adaptive;
pub mod output;

use glam::{DVec3, Vec3};

/// Statistics of one pixel.
#[derive(Clone, Copy, Debug, Default)]
pub struct Pixel {
    pub sum: DVec3,
    pub sum_sq: DVec3,
    /// Sum of the samples with even index (the "A" buffer of the two-buffer error estimate).
    pub sum_even: DVec3,
    /// Welford running mean and M2 of the samples' luminance (adaptive sampling's variance
    /// estimate; numerically stable whatever the sample count).
    pub lum_mean: f64,
    pub lum_m2: f64,
    pub count: u32,
    /// Samples rejected as NaN, infinite or negative (counted, never added).
    pub invalid: u32,
    pub albedo: Vec3,
    pub normal: Vec3,
    pub depth: f32,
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
        self.sum += r;
        self.sum_sq += r * r;
        self.count += 1;
        let l = crate::color::luminance_f64(r);
        let delta = l - self.lum_mean;
        self.lum_mean += delta / self.count as f64;
        self.lum_m2 += delta * (l - self.lum_mean);
        self.albedo += albedo;
        self.normal += normal;
        self.depth += depth;
    }

    /// The pixel's estimate (mean of its samples).
    #[inline]
    pub fn mean(&self) -> Vec3 {
        if self.count == 0 {
            Vec3::ZERO
        } else {
            (self.sum / self.count as f64).as_vec3()
        }
    }

    /// Variance of the pixel's mean, per channel (sample variance / n).
    #[inline]
    pub fn variance_of_mean(&self) -> Vec3 {
        if self.count < 2 {
            return Vec3::ZERO;
        }
        let n = self.count as f64;
        let mean = self.sum / n;
        let var = ((self.sum_sq / n - mean * mean) * (n / (n - 1.0))).max(DVec3::ZERO);
        (var / n).as_vec3()
    }
}

/// The image being rendered.
#[derive(Clone, Debug)]
pub struct Film {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<Pixel>,
}

impl Film {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            pixels: vec![Pixel::default(); width as usize * height as usize],
        }
    }

    /// The per-pixel estimate of the image (what adjoint-driven roulette will read).
    pub fn estimate(&self) -> Vec<Vec3> {
        self.pixels.iter().map(Pixel::mean).collect()
    }

    /// Samples per pixel, minimum over the film.
    pub fn min_spp(&self) -> u32 {
        self.pixels.iter().map(|p| p.count).min().unwrap_or(0)
    }

    /// Samples rejected as invalid, over the film.
    pub fn invalid_samples(&self) -> u64 {
        self.pixels.iter().map(|p| p.invalid as u64).sum()
    }

    /// Total samples taken.
    pub fn total_samples(&self) -> u64 {
        self.pixels.iter().map(|p| p.count as u64).sum()
    }

    /// Mean radiance over the image.
    pub fn mean(&self) -> Vec3 {
        let s: DVec3 = self.pixels.iter().map(|p| p.mean().as_dvec3()).sum();
        (s / self.pixels.len().max(1) as f64).as_vec3()
    }

    /// One row, mutable.
    pub fn row_mut(&mut self, y: u32) -> &mut [Pixel] {
        let w = self.width as usize;
        &mut self.pixels[y as usize * w..(y as usize + 1) * w]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
