//! Per-pixel, variance-driven adaptive sampling: an error estimate per pixel, a stop rule with
//! a dilated active mask, and the allocation of each pass's samples by error and cost.
//!
//! Error estimators (`adaptive.estimator`):
//!
//! - `variance`: the relative standard error of the pixel's luminance estimate,
//!   e = √( s² / n / (μ² + ε) ), with s² the unbiased sample variance from Welford's running
//!   update, μ the mean and ε = 10⁻⁴ (so pixels darker than 0.01 are judged by absolute error).
//! - `two_buffer`: the difference between the estimate from the even-indexed samples (A) and
//!   from all samples (I), normalised by the square root of the intensity, as Cycles does after
//!   Dammertz et al. 2010: e = Σ_c |I_c − A_c| / (10⁻⁴ + √(Σ_c I_c)).
//!
//! Decisions use the root mean square of the errors over the 5×5 box around each pixel *with
//! the pixel itself left out* (see [`smoothed_errors`], [`box_leave_one_out`]). A pixel has
//! converged when it has at least `min_spp` samples and that error is below `threshold`. The
//! active set (not converged) is dilated by one pixel, so a pixel next to a noisy one keeps
//! sampling, and it is recomputed from every pixel's current estimate before each pass, so a
//! pixel whose neighbourhood turns noisy again (a late firefly) becomes active again.
//!
//! Allocation (issue 13): with σᵢ the relative standard deviation of one sample of pixel i
//! (σᵢ² the mean over the colour channels of the sample variance over μ_c² + 0.01, relMSE's
//! own per-channel form and ε: [`per_sample_deviations`], pooled over the same leave-one-out
//! box) and cᵢ its cost per sample, the allocation minimising the expected
//! relMSE Σσᵢ²/nᵢ for a fixed total cost Σnᵢcᵢ is nᵢ ∝ σᵢ/√cᵢ (Lagrange); for a fixed sample
//! count it is nᵢ ∝ σᵢ. `adaptive.cost` chooses (`auto`: cost-aware under a time budget).
//! The cost measure is the pixel's rays (camera, extension, shadow) per sample plus one ray
//! for the sample's own overhead ([`relative_costs`], [`Pixel::rays`], counted by the pass
//! loop, pooled over the box with the pixel left out): deterministic for a seed whatever the
//! thread count, and carried in checkpoints. A pass of B samples first gives every active
//! pixel one sample (defensive mixing), then shares the rest in proportion to each pixel's
//! deficit against its target total (Σn + B)·wᵢ/Σw, wᵢ = σᵢ/√cᵢ (or σᵢ), with stochastic
//! rounding by a deterministic hash, capped at 8 × `step` per pixel and pass.
//!
//! Bias: stopping (or allocating) on a pixel's *own* estimated error correlates its sample
//! count with its values and biases it (towards values whose samples happened to agree: a
//! pixel that drew no firefly yet stops, one that did is diluted). Leaving the pixel out of
//! every figure its own count depends on (error, σ, cost) removes that correlation to first
//! order: its count then depends on its neighbours' samples only. The root mean square
//! (not the mean) keeps a heavy-tailed region from stopping while most of its pixels have been
//! lucky. `tests/adaptive.rs` checks both on synthetic heavy-tailed pixels and bounds the bias
//! on the shared indirect_room scene.

use super::{Film, Pixel};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The `adaptive.estimator` setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorEstimator {
    Variance,
    TwoBuffer,
}

/// ε of the variance estimator's normalisation.
pub const VARIANCE_EPSILON: f64 = 1e-4;

/// Resolved adaptive settings.
#[derive(Clone, Copy, Debug)]
pub struct Adaptive {
    pub threshold: f32,
    pub min_spp: u32,
    pub step: u32,
    pub estimator: ErrorEstimator,
    /// Allocate by σᵢ/√cᵢ (cost-aware) rather than σᵢ.
    pub cost_aware: bool,
}

/// The automatic `min_spp`: enough samples for the error estimate to be trusted, growing as
/// the threshold shrinks (4/√threshold: 40 at 1%, 126 at 0.1%), within [16, 1024].
pub fn auto_min_spp(threshold: f32) -> u32 {
    if !(threshold > 0.0) {
        return 16;
    }
    (4.0 / threshold.sqrt()).round().clamp(16.0, 1024.0) as u32
}

/// The error estimate of one pixel (∞ while fewer than two samples exist).
#[inline]
pub fn pixel_error(p: &Pixel, estimator: ErrorEstimator) -> f32 {
    if p.count < 2 {
        return f32::INFINITY;
    }
    let n = p.count as f64;
    let e = match estimator {
        ErrorEstimator::Variance => {
            let var = (p.lum_m2 / (n - 1.0)).max(0.0);
            (var / n / (p.lum_mean * p.lum_mean + VARIANCE_EPSILON)).sqrt()
        }
        ErrorEstimator::TwoBuffer => {
            let i = p.sum() / n;
            let n_even = p.count.div_ceil(2) as f64;
            let a = p.sum_even / n_even;
            let d = (i - a).abs();
            (d.x + d.y + d.z) / (1e-4 + (i.x + i.y + i.z).max(0.0).sqrt())
        }
    };
    if e.is_finite() {
        e as f32
    } else {
        f32::INFINITY
    }
}

/// What one adaptive pass will do.
#[derive(Clone, Debug, Default)]
pub struct Plan {
    /// Samples for each pixel in this pass.
    pub samples: Vec<u32>,
    pub total: u64,
    /// Pixels in the (dilated) active set.
    pub active: usize,
    /// Share of pixels that have converged (before dilation).
    pub converged_share: f32,
    /// Mean error estimate over the pixels with a finite estimate.
    pub mean_error: f32,
}

/// Per-pixel error estimates.
pub fn errors(film: &Film, estimator: ErrorEstimator) -> Vec<f32> {
    film.pixels
        .par_iter()
        .with_min_len(PAR_CHUNK)
        .map(|p| pixel_error(p, estimator))
        .collect()
}

/// Pixels per parallel task of the planning's per-pixel loops. Planning runs between passes
/// while the workers wait, so on the render's pool (the driver calls it there) it is spread
/// over them; each pixel's figures depend on nothing but the film, so the results are the
/// same whatever the thread count.
const PAR_CHUNK: usize = 4096;

/// Radius of the box filter over per-pixel errors.
pub const SMOOTHING_RADIUS: usize = 2;

/// Ray-equivalents a sample costs beyond its rays (camera sample generation, film update):
/// the constant term of the cost measure cᵢ = rays per sample + this.
pub const SAMPLE_OVERHEAD_RAYS: f64 = 1.0;

/// The `adaptive.cost` setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CostMode {
    /// On under a time budget, off under a sample budget.
    Auto,
    On,
    Off,
}

/// The mean of `values` over the (2r+1)² box around each pixel (clipped at the borders)
/// *leaving the pixel itself out* (its own value where the box holds no other pixel).
///
/// Leaving the pixel out is what makes the decisions sound: a pixel's sample count then
/// depends on its neighbours' samples, not on its own, so the stopping time and the
/// allocation are (to first order) independent of the values they average and add no bias;
/// and a pixel whose own few samples were lucky (no firefly drawn yet) is judged by the 24
/// neighbours' samples, which a heavy tail is 24 times likelier to have shown.
pub fn box_leave_one_out(values: &[f64], width: usize, height: usize, r: usize) -> Vec<f64> {
    let (w, h) = (width, height);
    if w == 0 || h == 0 {
        return Vec::new();
    }
    let rows = (PAR_CHUNK / w).max(1);
    let mut tmp = vec![0.0f64; w * h];
    tmp.par_chunks_mut(w)
        .with_min_len(rows)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, t) in row.iter_mut().enumerate() {
                let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
                *t = values[y * w + x0..y * w + x1].iter().sum();
            }
        });
    let mut out = vec![0.0f64; w * h];
    out.par_chunks_mut(w)
        .with_min_len(rows)
        .enumerate()
        .for_each(|(y, row)| {
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            for (x, o) in row.iter_mut().enumerate() {
                let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
                let k = (x1 - x0) * (y1 - y0);
                let v = values[y * w + x];
                if k <= 1 {
                    *o = v;
                    continue;
                }
                let s: f64 = (y0..y1).map(|yy| tmp[yy * w + x]).sum();
                *o = ((s - v) / (k - 1) as f64).max(0.0);
            }
        });
    out
}

/// Per-pixel errors for decisions: the root mean square of the errors of the pixels in the
/// 5×5 box around each one, the pixel itself left out ([`box_leave_one_out`]).
///
/// Why a neighbourhood: with the raw estimate a pixel that happened to draw a firefly gets many
/// more samples (diluting it) while its neighbours that did not keep few, and the image darkens
/// (measured: −12% on the indirect_room scene at 64 spp with the raw two-buffer estimate, −1%
/// after smoothing). Why the root mean square (the error of the pooled variance) rather than
/// the mean: one neighbour that has drawn a firefly weighs 1/√24 rather than 1/24, so a
/// heavy-tailed region is not declared converged while most of its pixels have been lucky.
pub fn smoothed_errors(film: &Film, estimator: ErrorEstimator) -> Vec<f32> {
    let (w, h) = (film.width as usize, film.height as usize);
    let sq: Vec<f64> = errors(film, estimator)
        .iter()
        .map(|&e| {
            let e = e.min(1e3) as f64;
            e * e
        })
        .collect();
    box_leave_one_out(&sq, w, h, SMOOTHING_RADIUS)
        .iter()
        .map(|&v| v.sqrt() as f32)
        .collect()
}

/// ε of the allocation's normalisation: the relMSE's own (`compare::metrics`: (v − r)² /
/// (r² + 0.01)), so that the allocation minimises the error the project measures. Pixels
/// darker than 0.1 are weighed by absolute error; the stop rule keeps [`VARIANCE_EPSILON`].
pub const ALLOCATION_EPSILON: f64 = 1e-2;

/// The relative standard deviation of one sample of each pixel, √(mean over channels c of
/// σ_c² / (μ_c² + ε)) with ε = [`ALLOCATION_EPSILON`] — the figure relMSE averages, per channel:
/// a luminance figure misses noise in a saturated colour's weak channels (many_lights at 8 s:
/// the luminance allocation cost 1.11× uniform's relMSE at equal true cost, this one 0.97×) —
/// pooled over the 5×5 box around it with the pixel left out
/// ([`box_leave_one_out`] of the per-sample relative variances). A per-sample figure does not
/// shrink with the neighbours' sample counts, so pooling it is sound where they differ.
/// `two_buffer` has no per-sample variance: its error² × n stands in.
pub fn per_sample_deviations(film: &Film, estimator: ErrorEstimator) -> Vec<f64> {
    let (w, h) = (film.width as usize, film.height as usize);
    let v: Vec<f64> = film
        .pixels
        .par_iter()
        .with_min_len(PAR_CHUNK)
        .map(|p| {
            if p.count < 2 {
                return 1e6;
            }
            let n = p.count as f64;
            let rel = match estimator {
                ErrorEstimator::Variance => {
                    let mean = p.sum() / n;
                    (p.sample_variance() / (mean * mean + ALLOCATION_EPSILON)).element_sum() / 3.0
                }
                ErrorEstimator::TwoBuffer => {
                    let e = pixel_error(p, estimator) as f64;
                    e * e * n
                }
            };
            if rel.is_finite() { rel.min(1e6) } else { 1e6 }
        })
        .collect();
    box_leave_one_out(&v, w, h, SMOOTHING_RADIUS)
        .iter()
        .map(|&x| x.sqrt())
        .collect()
}

/// Relative cost per sample of each pixel, cᵢ / mean(c): rays per sample
/// ([`Pixel::rays_per_sample`]) plus [`SAMPLE_OVERHEAD_RAYS`], averaged over the 5×5 box with
/// the pixel left out (as the errors are, so that a pixel's own path lengths do not steer its
/// sample count). Pixels without samples count at the mean.
pub fn relative_costs(film: &Film) -> Vec<f64> {
    let (w, h) = (film.width as usize, film.height as usize);
    let raw: Vec<f64> = film
        .pixels
        .iter()
        .map(|p| {
            if p.count + p.invalid == 0 {
                0.0
            } else {
                p.rays_per_sample() + SAMPLE_OVERHEAD_RAYS
            }
        })
        .collect();
    let known: Vec<f64> = raw.iter().copied().filter(|&c| c > 0.0).collect();
    if known.is_empty() {
        return vec![1.0; w * h];
    }
    let mean = known.iter().sum::<f64>() / known.len() as f64;
    let filled: Vec<f64> = raw
        .iter()
        .map(|&c| if c > 0.0 { c } else { mean })
        .collect();
    box_leave_one_out(&filled, w, h, SMOOTHING_RADIUS)
        .iter()
        .map(|&c| (c / mean).max(1e-3))
        .collect()
}

/// Plans the next pass: the active set, then `budget` samples allocated over it.
pub fn plan(film: &Film, a: &Adaptive, budget: u64, pass: u32, seed: u64) -> Plan {
    let (w, h) = (film.width as usize, film.height as usize);
    let err = smoothed_errors(film, a.estimator);
    let converged: Vec<bool> = film
        .pixels
        .iter()
        .zip(&err)
        .map(|(p, &e)| a.threshold > 0.0 && p.count >= a.min_spp && e < a.threshold)
        .collect();
    // Dilate the active set (the complement of `converged`) by one pixel, 8-neighbourhood.
    let mut active = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            if converged[y * w + x] {
                continue;
            }
            for ny in y.saturating_sub(1)..(y + 2).min(h) {
                for nx in x.saturating_sub(1)..(x + 2).min(w) {
                    active[ny * w + nx] = true;
                }
            }
        }
    }
    let n_converged = converged.iter().filter(|&&c| c).count();
    let finite: Vec<f32> = err.iter().copied().filter(|e| e.is_finite()).collect();
    let mean_error = if finite.is_empty() {
        f32::INFINITY
    } else {
        finite.iter().sum::<f32>() / finite.len() as f32
    };
    // σ̂ᵢ = eᵢ·√nᵢ estimates the relative standard deviation of one sample; the allocation
    // minimising Σσᵢ²/nᵢ is nᵢ ∝ σᵢ, so each active pixel's target total is its share of all
    // samples after this pass, and the pass fills the deficits.
    // Cost-aware: the allocation minimising Σσᵢ²/nᵢ for a fixed total cost Σnᵢcᵢ is
    // nᵢ ∝ σᵢ/√cᵢ (Lagrange), so the weights are divided by √cᵢ.
    let floor = if a.threshold > 0.0 { a.threshold } else { 1e-6 };
    let costs = a.cost_aware.then(|| relative_costs(film));
    let per_sample = per_sample_deviations(film, a.estimator);
    let sigma: Vec<f64> = (0..w * h)
        .into_par_iter()
        .with_min_len(PAR_CHUNK)
        .map(|i| {
            if !active[i] {
                return 0.0;
            }
            let n = film.pixels[i].count.max(1) as f64;
            // σ̂ᵢ at least `threshold`·√nᵢ (a pixel's estimated error never counts below the
            // target, so no active pixel's weight is zero).
            let s = per_sample[i].min(1e3).max(floor as f64 * n.sqrt());
            match &costs {
                Some(c) => s / c[i].sqrt(),
                None => s,
            }
        })
        .collect();
    let n_active = active.iter().filter(|&&a| a).count() as u64;
    let sum_sigma: f64 = sigma.iter().sum();
    let active_samples: f64 = (0..w * h)
        .filter(|&i| active[i])
        .map(|i| film.pixels[i].count as f64)
        .sum();
    // One sample to every active pixel (defensive mixing: an estimate that is wrong by chance
    // cannot starve a pixel), the rest in proportion to the deficits.
    let base = if budget >= 2 * n_active { 1u32 } else { 0 };
    let rest = budget.saturating_sub(base as u64 * n_active) as f64;
    let deficit: Vec<f64> = (0..w * h)
        .into_par_iter()
        .with_min_len(PAR_CHUNK)
        .map(|i| {
            if sigma[i] == 0.0 || sum_sigma <= 0.0 {
                return 0.0;
            }
            let target = (active_samples + budget as f64) * sigma[i] / sum_sigma;
            (target - film.pixels[i].count as f64 - base as f64).max(0.0)
        })
        .collect();
    let sum_deficit: f64 = deficit.iter().sum();
    let cap = 8 * a.step.max(1);
    let mut samples: Vec<u32> = (0..w * h)
        .into_par_iter()
        .with_min_len(PAR_CHUNK)
        .map(|i| {
            if !active[i] {
                return 0;
            }
            // Pixels below min_spp are topped up first.
            let top_up = a.min_spp.saturating_sub(film.pixels[i].count);
            let share = if sum_deficit > 0.0 {
                rest * deficit[i] / sum_deficit
            } else {
                rest / n_active.max(1) as f64
            };
            let u = crate::sampling::rng::to_unit_f32(crate::sampling::rng::mix64(
                seed ^ ((i as u64) << 20) ^ (pass as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
            )) as f64;
            (base + (share + u).floor() as u32).min(cap).max(top_up)
        })
        .collect();
    let mut total: u64 = samples.iter().map(|&n| n as u64).sum();
    // Rounding and the one-sample base may exceed the budget slightly: trim deterministically
    // so equal-sample comparisons are exact.
    // First down to one sample per pixel, then (a tight last pass) to none.
    for floor in [1u32, 0] {
        while total > budget {
            let before = total;
            for n in samples.iter_mut() {
                if total <= budget {
                    break;
                }
                if *n > floor {
                    *n -= 1;
                    total -= 1;
                }
            }
            if total == before {
                break;
            }
        }
    }
    Plan {
        samples,
        total,
        active: active.iter().filter(|&&a| a).count(),
        converged_share: n_converged as f32 / (w * h).max(1) as f32,
        mean_error,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn pixel(values: &[f32]) -> Pixel {
        let mut p = Pixel::default();
        for &v in values {
            p.add(Vec3::splat(v), Vec3::ZERO, Vec3::ZERO, 0.0);
        }
        p
    }

    #[test]
    fn estimators() {
        let constant = pixel(&[0.5; 16]);
        assert_eq!(pixel_error(&constant, ErrorEstimator::Variance), 0.0);
        assert_eq!(pixel_error(&constant, ErrorEstimator::TwoBuffer), 0.0);
        // Alternating 0 / 2: mean 1, sample variance 16/15 · 1, n = 16.
        let vals: Vec<f32> = (0..16)
            .map(|i| if i % 2 == 0 { 0.0 } else { 2.0 })
            .collect();
        let p = pixel(&vals);
        let e = pixel_error(&p, ErrorEstimator::Variance) as f64;
        let expect = ((16.0 / 15.0) / 16.0 / (1.0 + VARIANCE_EPSILON)).sqrt();
        assert!((e - expect).abs() < 1e-6, "{e} vs {expect}");
        // Two-buffer: I = 1, A = 0 (even samples are 0): 3 / (1e-4 + √3).
        let e2 = pixel_error(&p, ErrorEstimator::TwoBuffer) as f64;
        assert!((e2 - 3.0 / (1e-4 + 3f64.sqrt())).abs() < 1e-5, "{e2}");
        assert_eq!(
            pixel_error(&pixel(&[1.0]), ErrorEstimator::Variance),
            f32::INFINITY
        );
        assert!(auto_min_spp(0.001) > auto_min_spp(0.01));
    }

    /// A pass never plans more than its budget, however tight (the last pass of an
    /// equal-sample run once overshot by 2 samples when every pixel was down to one).
    #[test]
    fn plans_never_exceed_the_budget() {
        let mut film = Film::new(16, 16);
        for (i, p) in film.pixels.iter_mut().enumerate() {
            let v = (i % 7) as f32 * 0.3;
            *p = pixel(&[v, 2.0 * v + 0.1, 0.5 * v, v + 1.0]);
        }
        let a = Adaptive {
            threshold: 0.0,
            min_spp: 4,
            step: 4,
            estimator: ErrorEstimator::Variance,
            cost_aware: false,
        };
        for budget in (1..800u64).step_by(7) {
            for pass in 0..3 {
                let p = plan(&film, &a, budget, pass, 5);
                assert!(p.total <= budget, "budget {budget}: planned {}", p.total);
                assert_eq!(p.total, p.samples.iter().map(|&n| n as u64).sum::<u64>());
            }
        }
    }

    #[test]
    fn converged_pixels_get_nothing_and_dilation_keeps_neighbours() {
        let mut film = Film::new(12, 1);
        for (i, p) in film.pixels.iter_mut().enumerate() {
            *p = if i == 0 {
                pixel(&[0.0, 2.0].repeat(16))
            } else {
                pixel(&[1.0; 32])
            };
        }
        let a = Adaptive {
            threshold: 0.01,
            min_spp: 16,
            step: 4,
            estimator: ErrorEstimator::Variance,
            cost_aware: false,
        };
        let plan = plan(&film, &a, 100, 0, 1);
        // The noisy pixel's error reaches two pixels through the 5×5 smoothing; dilation adds
        // one more.
        assert!(plan.samples[0] > 0, "the noisy pixel samples");
        for i in 1..4 {
            assert!(
                plan.samples[i] > 0,
                "pixel {i} near the noisy one keeps sampling"
            );
        }
        assert!(
            plan.samples[4..].iter().all(|&n| n == 0),
            "converged pixels stop: {:?}",
            plan.samples
        );
        assert_eq!(plan.active, 4);
        // Pixel 0 itself is judged by its (noiseless) neighbours, the pixel left out, so it
        // counts as converged; it samples on as a neighbour of pixels 1 and 2 (dilation).
        assert!(
            (plan.converged_share - 10.0 / 12.0).abs() < 1e-6,
            "{}",
            plan.converged_share
        );
        assert!(plan.total <= 100);
    }

    #[test]
    fn the_box_leaves_the_pixel_out() {
        // 5×1: pixel 2's box holds pixels 0..=4; left out, it is the mean of the others.
        let v = [1.0, 2.0, 100.0, 4.0, 5.0];
        let out = box_leave_one_out(&v, 5, 1, 2);
        assert!((out[2] - 3.0).abs() < 1e-12, "{out:?}");
        assert!((out[0] - (2.0 + 100.0) / 2.0).abs() < 1e-12, "{out:?}");
        // A lone pixel keeps its own value.
        assert_eq!(box_leave_one_out(&[7.0], 1, 1, 2), vec![7.0]);
    }

    /// Sample totals after a pass of `p` over pixels that had 16 samples each, in the left
    /// and right halves' columns away from the middle edge (the box smooths across it).
    fn side_totals(p: &Plan, w: u32, h: u32) -> (f64, f64) {
        let (mut l, mut r) = (0u64, 0u64);
        for (i, &n) in p.samples.iter().enumerate() {
            let x = i as u32 % w;
            if x < w / 2 - 3 {
                l += n as u64;
            } else if x >= w / 2 + 3 {
                r += n as u64;
            }
        }
        let cols = (w / 2 - 3) as u64 * h as u64;
        ((l + 16 * cols) as f64, (r + 16 * cols) as f64)
    }

    /// nᵢ ∝ σᵢ/√cᵢ: two halves of equal noise, the right one three times as costly per sample,
    /// reach sample totals in the ratio √3 : 1 (cost-aware) and 1 : 1 (not) after a pass that
    /// fills the targets.
    #[test]
    fn cost_aware_allocation_favours_cheap_pixels() {
        let (w, h) = (32u32, 8u32);
        let mut film = Film::new(w, h);
        for (i, p) in film.pixels.iter_mut().enumerate() {
            let vals: Vec<f32> = (0..16)
                .map(|k| ((i * 31 + k * 17) % 11) as f32 * 0.2)
                .collect();
            *p = pixel(&vals);
            let right = (i as u32 % w) >= w / 2;
            // Rays per sample: 1 (left) and 5 (right); with the 1-ray overhead, costs 2 and 6.
            p.rays = if right { 5 * 16 } else { 16 };
        }
        let mut a = Adaptive {
            threshold: 0.0,
            min_spp: 4,
            step: 16,
            estimator: ErrorEstimator::Variance,
            cost_aware: true,
        };
        let sums = |p: &Plan| {
            let (l, r) = side_totals(p, w, h);
            l / r
        };
        let budget = 16 * (w * h) as u64;
        let aware = sums(&plan(&film, &a, budget, 0, 3));
        a.cost_aware = false;
        let plain = sums(&plan(&film, &a, budget, 0, 3));
        // σ is equal in expectation only: allow for the pixels' own sample noise.
        assert!(
            (aware / plain - 3f64.sqrt()).abs() < 0.25,
            "{aware} vs {plain}"
        );
        assert!((plain - 1.0).abs() < 0.2, "{plain}");
    }

    /// The allocation weighs each channel's relative variance as relMSE does: a pixel whose
    /// noise is all in blue (a small share of the luminance) gets more samples than a grey one
    /// of smaller per-channel noise, by the ratio of their per-channel deviations (≈ 2.9), where
    /// a luminance figure would give it fewer.
    #[test]
    fn allocation_follows_the_per_channel_relative_variance() {
        let (w, h) = (32u32, 8u32);
        let mut film = Film::new(w, h);
        for (i, p) in film.pixels.iter_mut().enumerate() {
            let right = (i as u32 % w) >= w / 2;
            for k in 0..16 {
                let flip = (k + i) % 2 == 0;
                let v = if right {
                    // R = G = 0.5; B 0 or 1: variance 0.25 in blue alone.
                    Vec3::new(0.5, 0.5, if flip { 0.0 } else { 1.0 })
                } else {
                    // Grey 0.4 or 0.6: variance 0.01 in every channel.
                    Vec3::splat(if flip { 0.4 } else { 0.6 })
                };
                p.add(v, Vec3::ZERO, Vec3::ZERO, 0.0);
            }
        }
        let a = Adaptive {
            threshold: 0.0,
            min_spp: 4,
            step: 16,
            estimator: ErrorEstimator::Variance,
            cost_aware: false,
        };
        let (l, r) = side_totals(&plan(&film, &a, 16 * (w * h) as u64, 0, 3), w, h);
        // Per-sample relative deviations: grey √(0.01·16/15 / 0.26) = 0.2025, blue
        // √(0.25·16/15 / 0.26 / 3) = 0.5843; totals after the pass (16 + n) in that ratio.
        let ratio = r / l;
        assert!((ratio - 0.5843 / 0.2025).abs() < 0.2, "{ratio}");
    }
}
