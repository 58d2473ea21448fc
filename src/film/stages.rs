//! Inverse-variance weighting of a learning render's stages, as practical path guiding does
//! for its training iterations (Müller, "Practical path guiding in production", in the
//! SIGGRAPH 2019 course *Path guiding in production*; the 2017 paper kept only the last one).
//!
//! A render that learns (path guiding, learned roulette) draws its early samples from worse
//! distributions than its late ones: on the shared indirect room the first 7 spp have about
//! 5× the per-sample relative variance of the samples after 15 spp. Weighting every sample
//! equally lets those few samples carry a large share of the final error. Here the render is
//! cut into *stages* — each training pass one stage (the first ones merged until a stage has
//! [`MIN_STAGE_SPP`] samples per pixel), and every pass after training one last stage — and a
//! pixel's estimate is the mean of its samples weighted per stage by 1/V, V the stage's
//! per-sample relative variance over the image:
//!
//! Î_p = Σ_s u_s S_ps / Σ_s u_s n_ps,   u_s = 1 / V_s,
//!
//! with S_ps and n_ps the sum and count of pixel p's samples in stage s. With equal V it is
//! the plain mean; per-pixel counts may differ (adaptive sampling, a cut pass).
//!
//! **Bias.** Weights estimated from the samples they weigh make the estimate biased: a
//! firefly raises its own stage's V and so lowers its own weight. Here the pixels are split
//! in two checkerboard classes and each class's weights are estimated from the *other*
//! class's samples only, so a pixel's own samples never weigh themselves and, given the
//! learned distributions, the estimate is unbiased. A pixel's relative variance is taken over
//! the median mean of its four diagonal neighbours (its own class), not its own mean, which
//! would hide its fireflies. What is left is second order: a stage's
//! distributions were learned from earlier samples of every pixel. `guiding.combine =
//! "equal"` gives the plain mean (measured against it in the README).
//!
//! The state is kept beside the film's exact sums (it never changes them, so checkpoints,
//! shards and the adaptive estimators see the film as before); whole renders only.

use super::Pixel;
use crate::compare::metrics::REL_MSE_EPSILON;
use glam::{DVec3, Vec3};

/// Samples per pixel (on average) a stage needs before it may close: a per-pixel variance
/// needs two samples, and a few more keep the stage's estimate steady.
pub const MIN_STAGE_SPP: f64 = 4.0;
/// Pixels with two or more samples each class needs for a stage's variance to be trusted.
const MIN_PIXELS: usize = 64;

/// One pixel's stage state: its sums at the current stage's start, and the weighted sums of
/// its closed stages.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StagePixel {
    pub base_sum: DVec3,
    pub base_sq: DVec3,
    pub base_count: u32,
    pub weighted_sum: DVec3,
    pub weight: f64,
}

/// A closed stage: its mean samples per pixel and relative variance per sample of the pixels
/// in each class (1 / that is the other class's weight for the stage).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageRecord {
    pub spp: f64,
    pub variance: [f64; 2],
}

/// The stages of a render; see the module docs.
#[derive(Clone, Debug, PartialEq)]
pub struct Stages {
    pub pixels: Vec<StagePixel>,
    pub width: u32,
    /// Closed stages, in order.
    pub closed: Vec<StageRecord>,
}

/// The pixel's class: the other class estimates its weights.
#[inline]
fn class(i: usize, width: u32) -> usize {
    let (x, y) = (i % width as usize, i / width as usize);
    (x + y) & 1
}

impl Stages {
    /// Stages over a film, the first starting now.
    pub fn new(pixels: &[Pixel], width: u32) -> Self {
        let mut s = Self {
            pixels: vec![StagePixel::default(); pixels.len()],
            width,
            closed: Vec::new(),
        };
        s.rebase(pixels);
        s
    }

    /// [`Self::new`] for `len` pixels that hold no sample.
    pub fn blank(len: usize, width: u32) -> Self {
        Self {
            pixels: vec![StagePixel::default(); len],
            width,
            closed: Vec::new(),
        }
    }

    fn rebase(&mut self, pixels: &[Pixel]) {
        for (s, p) in self.pixels.iter_mut().zip(pixels) {
            s.base_sum = p.sum();
            s.base_sq = p.sum_sq();
            s.base_count = p.count;
        }
    }

    /// The open stage's mean samples per pixel and per-sample relative variance per class
    /// (None for a class with too few pixels of two or more samples).
    pub fn open_stage(&self, pixels: &[Pixel]) -> (f64, [Option<f64>; 2]) {
        let mut sum = [0.0f64; 2];
        let mut n = [0usize; 2];
        let mut samples = 0u64;
        let lum: Vec<f64> = pixels
            .iter()
            .map(|p| {
                let m = crate::color::luminance_f64(p.sum() / p.count.max(1) as f64);
                if m.is_finite() { m } else { 0.0 }
            })
            .collect();
        for (i, (s, p)) in self.pixels.iter().zip(pixels).enumerate() {
            let k = p.count.saturating_sub(s.base_count);
            samples += k as u64;
            if k < 2 {
                continue;
            }
            let kf = k as f64;
            let ds = p.sum() - s.base_sum;
            let mean = ds / kf;
            let var = ((p.sum_sq() - s.base_sq - ds * mean) / (kf - 1.0)).max(DVec3::ZERO);
            // Relative as relMSE is (the mean over channels of the squared error over the
            // true value² + ε). The pixel's own mean would hide its fireflies (one sample F
            // among k gives var ≈ F²/k over mean² ≈ F²/k²): the median of its four diagonal
            // neighbours' means stands in, which are of its own class.
            let m = self.neighbour_median(&lum, i);
            let rel = (var.x + var.y + var.z) / 3.0 / (m * m + REL_MSE_EPSILON);
            if rel.is_finite() {
                let c = class(i, self.width);
                sum[c] += rel;
                n[c] += 1;
            }
        }
        let spp = samples as f64 / self.pixels.len().max(1) as f64;
        let v = |c: usize| (n[c] >= MIN_PIXELS && sum[c] > 0.0).then(|| sum[c] / n[c] as f64);
        (spp, [v(0), v(1)])
    }

    /// The median luminance of pixel `i`'s diagonal neighbours (those inside the image).
    fn neighbour_median(&self, lum: &[f64], i: usize) -> f64 {
        let w = self.width as usize;
        let h = lum.len() / w.max(1);
        let (x, y) = (i % w, i / w);
        let mut v = [0.0f64; 4];
        let mut k = 0;
        for (dx, dy) in [(-1i64, -1i64), (1, -1), (-1, 1), (1, 1)] {
            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
            if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                v[k] = lum[ny as usize * w + nx as usize];
                k += 1;
            }
        }
        if k == 0 {
            return lum[i];
        }
        let v = &mut v[..k];
        v.sort_by(f64::total_cmp);
        if k % 2 == 1 {
            v[k / 2]
        } else {
            0.5 * (v[k / 2 - 1] + v[k / 2])
        }
    }

    /// Closes the open stage if it can be judged (enough samples per pixel and pixels in both
    /// classes), folding its samples into the weighted sums; returns whether it closed.
    pub fn close(&mut self, pixels: &[Pixel]) -> bool {
        let (spp, v) = self.open_stage(pixels);
        let [Some(v0), Some(v1)] = v else {
            return false;
        };
        if spp < MIN_STAGE_SPP {
            return false;
        }
        self.fold(pixels, [v0, v1]);
        self.closed.push(StageRecord {
            spp,
            variance: [v0, v1],
        });
        self.rebase(pixels);
        true
    }

    /// The weights of a stage with per-class variances `v`.
    fn weights_for(v: [f64; 2]) -> [f64; 2] {
        // Class 0's weight comes from class 1's variance and vice versa.
        [1.0 / v[1], 1.0 / v[0]]
    }

    /// Adds the open stage's samples to each pixel's weighted sums, weighted by the other
    /// class's 1/v.
    fn fold(&mut self, pixels: &[Pixel], v: [f64; 2]) {
        let u = Self::weights_for(v);
        let width = self.width;
        for ((i, s), p) in self.pixels.iter_mut().enumerate().zip(pixels) {
            let k = p.count.saturating_sub(s.base_count);
            let w = u[class(i, width)];
            s.weighted_sum += (p.sum() - s.base_sum) * w;
            s.weight += k as f64 * w;
        }
    }

    /// The weights the open stage gets now: its own if it can be judged, else the last
    /// closed stage's (the samples after training come from one distribution), else none
    /// (no stage judged: the plain mean).
    fn open_weights(&self, pixels: &[Pixel]) -> Option<[f64; 2]> {
        match self.open_stage(pixels) {
            (_, [Some(v0), Some(v1)]) => Some(Self::weights_for([v0, v1])),
            _ => self.closed.last().map(|r| Self::weights_for(r.variance)),
        }
    }

    /// Every pixel's weighted estimate (the open stage included).
    pub fn estimate(&self, pixels: &[Pixel]) -> Vec<Vec3> {
        let Some(u) = self.open_weights(pixels) else {
            return pixels.iter().map(Pixel::mean).collect();
        };
        let width = self.width;
        (self.pixels.iter().enumerate().zip(pixels))
            .map(|((i, s), p)| {
                let w = u[class(i, width)];
                let k = p.count.saturating_sub(s.base_count) as f64;
                let num = s.weighted_sum + (p.sum() - s.base_sum) * w;
                let den = s.weight + k * w;
                if den > 0.0 {
                    (num / den).as_vec3()
                } else {
                    p.mean()
                }
            })
            .collect()
    }

    /// Bytes of this state per pixel (for the memory estimate and the checkpoint).
    pub const PIXEL_BYTES: usize = 3 * 8 + 3 * 8 + 4 + 3 * 8 + 8;

    /// The per-pixel state as little-endian bytes (checkpoints).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(self.pixels.len() * Self::PIXEL_BYTES);
        for s in &self.pixels {
            for v in s.base_sum.to_array().iter().chain(&s.base_sq.to_array()) {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&s.base_count.to_le_bytes());
            for v in s.weighted_sum.to_array() {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&s.weight.to_le_bytes());
        }
        b
    }

    /// Reads [`to_bytes`](Self::to_bytes)'s records (None: wrong length or a non-finite value).
    pub fn from_bytes(bytes: &[u8], width: u32, closed: Vec<StageRecord>) -> Option<Self> {
        if !bytes.len().is_multiple_of(Self::PIXEL_BYTES) {
            return None;
        }
        let f = |b: &[u8]| f64::from_le_bytes(b.try_into().unwrap());
        let mut pixels = Vec::with_capacity(bytes.len() / Self::PIXEL_BYTES);
        for r in bytes.chunks_exact(Self::PIXEL_BYTES) {
            let d =
                |k: usize| DVec3::new(f(&r[k..k + 8]), f(&r[k + 8..k + 16]), f(&r[k + 16..k + 24]));
            let s = StagePixel {
                base_sum: d(0),
                base_sq: d(24),
                base_count: u32::from_le_bytes(r[48..52].try_into().unwrap()),
                weighted_sum: d(52),
                weight: f(&r[76..84]),
            };
            let finite = s.base_sum.is_finite()
                && s.base_sq.is_finite()
                && s.weighted_sum.is_finite()
                && s.weight.is_finite();
            if !finite {
                return None;
            }
            pixels.push(s);
        }
        Some(Self {
            pixels,
            width,
            closed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn add(p: &mut Pixel, v: f32) {
        p.add(Vec3::splat(v), Vec3::ZERO, Vec3::ZERO, 0.0);
    }

    /// Two stages: a noisy one (samples 0 and 2) and a quiet one (1.0 and 1.2). The weighted
    /// estimate leans to the quiet stage by the ratio of their relative variances.
    #[test]
    fn stages_are_weighted_by_inverse_variance() {
        let (w, h) = (16u32, 16u32);
        let mut px = vec![Pixel::default(); (w * h) as usize];
        let mut st = Stages::new(&px, w);
        for p in px.iter_mut() {
            for v in [0.0, 2.0, 0.0, 2.0] {
                add(p, v);
            }
        }
        assert!(st.close(&px), "the noisy stage closes");
        for p in px.iter_mut() {
            for v in [1.0, 1.2, 1.0, 1.2] {
                add(p, v);
            }
        }
        let est = st.estimate(&px);
        // Per-sample variances 4/3 and 0.04/3, relative to the pixel's mean at the time
        // (1 when the first stage closed, 1.05 now).
        let eps = REL_MSE_EPSILON;
        let (un, uq) = (
            (1.0 + eps) / (4.0 / 3.0),
            (1.05f64 * 1.05 + eps) / (0.04 / 3.0),
        );
        let expected = (4.0 * un + 4.0 * 1.1 * uq) / (4.0 * un + 4.0 * uq);
        for (i, e) in est.iter().enumerate() {
            assert!(
                (e.x as f64 - expected).abs() < 1e-5,
                "pixel {i}: {} vs {expected}",
                e.x
            );
        }
        // The plain mean would be halfway, 1.05.
        assert!(est[0].x > 1.09, "{}", est[0].x);
    }

    /// Stages of equal variance give the plain mean; a stage too short to judge stays open.
    #[test]
    fn equal_stages_give_the_plain_mean_and_short_stages_stay_open() {
        let (w, h) = (16u32, 16u32);
        let mut px = vec![Pixel::default(); (w * h) as usize];
        let mut st = Stages::new(&px, w);
        for p in px.iter_mut() {
            add(p, 1.0);
            add(p, 3.0);
        }
        assert!(!st.close(&px), "2 spp is below the minimum");
        for p in px.iter_mut() {
            add(p, 1.0);
            add(p, 3.0);
        }
        assert!(st.close(&px));
        for p in px.iter_mut() {
            for v in [3.0, 1.0, 3.0, 1.0, 1.0, 3.0, 1.0, 3.0] {
                add(p, v);
            }
        }
        let est = st.estimate(&px);
        for (e, p) in est.iter().zip(&px) {
            assert!((e.x - p.mean().x).abs() < 1e-5, "{} vs {}", e.x, p.mean().x);
        }
    }

    /// A pixel's own samples never change its own weights: a firefly in one pixel of class 0
    /// changes class 1's weights (it raises class 0's variance), not class 0's.
    #[test]
    fn a_pixels_weights_come_from_the_other_class() {
        let (w, h) = (16u32, 16u32);
        let run = |firefly: f32| {
            let mut px = vec![Pixel::default(); (w * h) as usize];
            let mut st = Stages::new(&px, w);
            for p in px.iter_mut() {
                for v in [0.5, 1.5, 0.5, 1.5] {
                    add(p, v);
                }
            }
            add(&mut px[0], firefly); // pixel (0, 0): class 0
            assert!(st.close(&px));
            for p in px.iter_mut() {
                for v in [1.9, 2.1, 1.9, 2.1] {
                    add(p, v);
                }
            }
            let est = st.estimate(&px);
            (est[2].x, est[1].x) // class 0 and class 1 pixels without the firefly
        };
        let (a0, a1) = run(1.0);
        let (b0, b1) = run(1000.0);
        assert_eq!(a0, b0, "class 0's weights moved with its own sample");
        assert!(a1 != b1, "class 1's weights read class 0's variance");
    }

    #[test]
    fn state_round_trips_through_bytes() {
        let (w, h) = (16u32, 16u32);
        let mut px = vec![Pixel::default(); (w * h) as usize];
        let mut st = Stages::new(&px, w);
        for (i, p) in px.iter_mut().enumerate() {
            for v in [0.5, 1.5, 0.5, i as f32] {
                add(p, v);
            }
        }
        assert!(st.close(&px));
        let back = Stages::from_bytes(&st.to_bytes(), w, st.closed.clone()).unwrap();
        assert_eq!(back, st);
        let mut bad = st.to_bytes();
        bad[76..84].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(Stages::from_bytes(&bad, w, Vec::new()).is_none());
        assert!(Stages::from_bytes(&bad[1..], w, Vec::new()).is_none());
    }
}
