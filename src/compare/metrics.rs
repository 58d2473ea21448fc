//! Image error metrics against a reference.
//!
//! All metrics are means over pixels and RGB channels unless said otherwise:
//!
//! - **relMSE** = mean of (v − r)² / (r² + ε), ε = 0.01 — the convention of the shared scenes'
//!   figures and of most path-guiding papers (e.g. Müller et al. 2017, "Practical Path Guiding",
//!   §6; Rousselle et al. 2011). `rel_mse` always uses **every** pixel; `rel_mse_trimmed`
//!   first discards the pixels whose own relMSE (mean over their three channels) is in the top
//!   `discard` fraction — 0.1% by default, ⌊n·0.001⌋ pixels, so none at all below 1000 pixels —
//!   which keeps a handful of fireflies from deciding a comparison. Reports say which they show;
//!   lodestar's headline number is the untrimmed `rel_mse`.
//! - **MSE** = mean of (v − r)².
//! - **MAPE** = mean of |v − r| / (|r| + ε), the same ε.
//! - **mean ratio** = mean luminance of the image / mean luminance of the reference
//!   (Rec.709 Y); 1 for an unbiased image up to noise.
//! - **bias** = mean luminance of the image − mean luminance of the reference, in radiance
//!   units (the "mean-image bias"; the mean of the signed error).

use crate::color::luminance_f64;
use glam::Vec3;

/// ε of relMSE (and MAPE).
pub const REL_MSE_EPSILON: f64 = 0.01;

/// Fraction of pixels with the largest errors that `rel_mse_trimmed` discards by default.
pub const DEFAULT_DISCARD: f64 = 0.001;

/// Errors of one image against a reference.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Errors {
    /// Mean of (v − r)² / (r² + 0.01) over every pixel and channel.
    pub rel_mse: f64,
    /// The same with the top `discard` fraction of per-pixel relMSE values left out.
    pub rel_mse_trimmed: f64,
    /// The fraction `rel_mse_trimmed` was asked to discard.
    pub discard: f64,
    /// How many pixels it did discard (⌊pixels · discard⌋).
    pub discarded_pixels: usize,
    /// Mean of (v − r)².
    pub mse: f64,
    /// Mean of |v − r| / (|r| + 0.01).
    pub mape: f64,
    /// Mean luminance of the image over that of the reference.
    pub mean_ratio: f64,
    /// Mean luminance of the image minus that of the reference.
    pub bias: f64,
    /// Pixels of the image with a NaN or infinite channel (they make the untrimmed metrics
    /// non-finite, as they should).
    pub nonfinite_pixels: usize,
}

/// Why errors cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// The image and the reference differ in pixel count (or are empty).
    #[error("image has {image} pixels, reference {reference}")]
    PixelCounts { image: usize, reference: usize },
    #[error("the discarded fraction must be in [0, 1) (got {0})")]
    Discard(f64),
}

fn check_sizes(image: &[Vec3], reference: &[Vec3]) -> Result<(), MetricsError> {
    if image.len() != reference.len() || image.is_empty() {
        return Err(MetricsError::PixelCounts {
            image: image.len(),
            reference: reference.len(),
        });
    }
    Ok(())
}

/// relMSE of one pixel: mean over its channels of (v − r)² / (r² + ε).
#[inline]
/// How far an image's mean is from the reference's, in units of its own noise: for each
/// channel, (mean of the film − mean of the reference) / the standard error of the film's
/// mean (the pixels' variances of their means, summed, over pixels²); the channel with the
/// largest |z|. Returns (relative offset of that channel's mean, z). An unbiased estimator
/// stays within a few units; a biased one (a depth limit, clamping) grows with the samples.
/// The reference's own noise is not counted, so a noisy reference flags sooner.
pub fn mean_offset(film: &crate::film::Film, reference: &[Vec3]) -> (f64, f64) {
    let n = film.pixels.len().max(1) as f64;
    let mut worst = (0.0, 0.0);
    for c in 0..3 {
        let (mut m, mut r, mut var) = (0.0f64, 0.0f64, 0.0f64);
        for (p, q) in film.pixels.iter().zip(reference) {
            m += p.mean()[c] as f64;
            r += q[c] as f64;
            var += p.variance_of_mean()[c] as f64;
        }
        let (m, r, se) = (m / n, r / n, var.max(0.0).sqrt() / n);
        let z = if se > 0.0 {
            (m - r) / se
        } else if m == r {
            0.0
        } else {
            f64::INFINITY.copysign(m - r)
        };
        if z.abs() > f64::abs(worst.1) || c == 0 {
            worst = ((m - r) / r.abs().max(1e-12), z);
        }
    }
    worst
}

/// |z| of [`mean_offset`] beyond which `compare` calls a variant biased: far past the noise
/// of any unbiased estimator (a 5σ event has odds of 1 in 1.7 million per channel).
pub const BIAS_Z: f64 = 5.0;

pub fn pixel_rel_mse(v: Vec3, r: Vec3) -> f64 {
    let mut s = 0.0;
    for c in 0..3 {
        let (v, r) = (v[c] as f64, r[c] as f64);
        let d = v - r;
        s += d * d / (r * r + REL_MSE_EPSILON);
    }
    s / 3.0
}

/// The per-pixel relMSE map (for false-colour images).
pub fn rel_mse_map(image: &[Vec3], reference: &[Vec3]) -> Result<Vec<f64>, MetricsError> {
    check_sizes(image, reference)?;
    Ok(image
        .iter()
        .zip(reference)
        .map(|(v, r)| pixel_rel_mse(*v, *r))
        .collect())
}

/// Computes the errors, discarding the default 0.1% for `rel_mse_trimmed`; the images must
/// have the same number of pixels.
pub fn compare(image: &[Vec3], reference: &[Vec3]) -> Result<Errors, MetricsError> {
    compare_with(image, reference, DEFAULT_DISCARD)
}

/// Computes the errors with `discard` (in [0, 1)) as the fraction of largest per-pixel errors
/// that `rel_mse_trimmed` leaves out.
pub fn compare_with(
    image: &[Vec3],
    reference: &[Vec3],
    discard: f64,
) -> Result<Errors, MetricsError> {
    check_sizes(image, reference)?;
    if !(0.0..1.0).contains(&discard) {
        return Err(MetricsError::Discard(discard));
    }
    let mut e = Errors {
        discard,
        ..Errors::default()
    };
    let (mut li, mut lr) = (0.0f64, 0.0f64);
    let mut per_pixel = Vec::with_capacity(image.len());
    for (v, r) in image.iter().zip(reference) {
        let p = pixel_rel_mse(*v, *r);
        per_pixel.push(p);
        e.rel_mse += p;
        for c in 0..3 {
            let (v, r) = (v[c] as f64, r[c] as f64);
            let d = v - r;
            e.mse += d * d;
            e.mape += d.abs() / (r.abs() + REL_MSE_EPSILON);
        }
        if !v.is_finite() {
            e.nonfinite_pixels += 1;
        }
        li += luminance_f64(v.as_dvec3());
        lr += luminance_f64(r.as_dvec3());
    }
    let n = image.len();
    e.rel_mse /= n as f64;
    e.mse /= (3 * n) as f64;
    e.mape /= (3 * n) as f64;
    e.mean_ratio = if lr != 0.0 { li / lr } else { f64::NAN };
    e.bias = (li - lr) / n as f64;
    let k = ((n as f64) * discard).floor() as usize;
    e.discarded_pixels = k;
    e.rel_mse_trimmed = if k == 0 {
        e.rel_mse
    } else {
        // NaN sorts above everything under total_cmp, so non-finite pixels go first.
        let keep = n - k;
        per_pixel.select_nth_unstable_by(keep, f64::total_cmp);
        per_pixel[..keep].iter().sum::<f64>() / keep as f64
    };
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 + 1e-6 * b.abs()
    }

    #[test]
    fn metrics_on_known_values() {
        let r = vec![Vec3::splat(1.0), Vec3::splat(0.0)];
        let v = vec![Vec3::splat(1.1), Vec3::splat(0.1)];
        let e = compare(&v, &r).unwrap();
        let expect = (0.01 / 1.01 + 0.01 / 0.01) / 2.0;
        assert!((e.rel_mse - expect).abs() < 1e-6, "{}", e.rel_mse);
        assert!((e.mse - 0.01).abs() < 1e-6);
        assert!((e.mean_ratio - 1.2).abs() < 1e-6);
        assert_eq!(
            compare(&v, &r[..1]).unwrap_err(),
            MetricsError::PixelCounts {
                image: v.len(),
                reference: 1
            }
        );
        assert_eq!(
            compare(&[], &[]).unwrap_err().to_string(),
            "image has 0 pixels, reference 0"
        );
    }

    #[test]
    fn identical_images_have_no_error() {
        let r: Vec<Vec3> = (0..100)
            .map(|i| Vec3::new(i as f32 * 0.1, 0.5, 2.0))
            .collect();
        let e = compare(&r, &r).unwrap();
        assert_eq!(e.rel_mse, 0.0);
        assert_eq!(e.rel_mse_trimmed, 0.0);
        assert_eq!(e.mse, 0.0);
        assert_eq!(e.mape, 0.0);
        assert_eq!(e.bias, 0.0);
        assert!(close(e.mean_ratio, 1.0));
    }

    /// v = r + c everywhere, r = R everywhere: relMSE = c²/(R² + ε), MSE = c²,
    /// MAPE = |c|/(R + ε), bias = c, mean ratio = (R + c)/R.
    #[test]
    fn constant_offset_closed_form() {
        let (big_r, c) = (0.5f64, 0.2f64);
        let r = vec![Vec3::splat(big_r as f32); 64];
        let v = vec![Vec3::splat((big_r + c) as f32); 64];
        let e = compare(&v, &r).unwrap();
        // f32 storage of 0.7 and 0.5 limits the agreement to ~1e-7 relative.
        let tol = |a: f64, b: f64| (a - b).abs() < 1e-6 * b.abs().max(1e-3);
        assert!(tol(e.rel_mse, c * c / (big_r * big_r + 0.01)), "{e:?}");
        assert!(tol(e.rel_mse_trimmed, e.rel_mse));
        assert!(tol(e.mse, c * c));
        assert!(tol(e.mape, c / (big_r + 0.01)));
        assert!(tol(e.bias, c));
        assert!(tol(e.mean_ratio, (big_r + c) / big_r));
        // A negative offset: same squared errors, negative bias.
        let v = vec![Vec3::splat((big_r - c) as f32); 64];
        let e = compare(&v, &r).unwrap();
        assert!(tol(e.rel_mse, c * c / (big_r * big_r + 0.01)));
        assert!(tol(-e.bias, c));
    }

    /// ε keeps black reference pixels finite: an offset c over r = 0 costs c²/ε.
    #[test]
    fn epsilon_on_black_reference() {
        let r = vec![Vec3::ZERO; 10];
        let v = vec![Vec3::splat(0.1); 10];
        let e = compare(&v, &r).unwrap();
        assert!(close(e.rel_mse, 0.01 / REL_MSE_EPSILON), "{}", e.rel_mse);
        assert!(close(e.mape, 0.1 / REL_MSE_EPSILON));
        assert!(e.mean_ratio.is_nan());
        assert!(close(e.bias, 0.1));
    }

    /// The trimmed relMSE drops ⌊n·fraction⌋ pixels with the largest errors, no more.
    #[test]
    fn outlier_discard() {
        let n = 2000;
        let r = vec![Vec3::splat(1.0); n];
        let mut v = vec![Vec3::splat(1.1); n];
        // Two fireflies: exactly the 0.1% of 2000 pixels.
        v[7] = Vec3::splat(101.0);
        v[1500] = Vec3::splat(51.0);
        let base = 0.01 / 1.01;
        let e = compare(&v, &r).unwrap();
        assert_eq!(e.discarded_pixels, 2);
        let full = ((n - 2) as f64 * base + 10000.0 / 1.01 + 2500.0 / 1.01) / n as f64;
        assert!(
            (e.rel_mse - full).abs() < 1e-6 * full,
            "{} vs {full}",
            e.rel_mse
        );
        assert!((e.rel_mse_trimmed - base).abs() < 1e-6, "{e:?}");
        // No discard: both the same.
        let e0 = compare_with(&v, &r, 0.0).unwrap();
        assert_eq!(e0.discarded_pixels, 0);
        assert_eq!(e0.rel_mse_trimmed, e0.rel_mse);
        // Below 1000 pixels the default discards nothing.
        let e = compare(&v[..999], &r[..999]).unwrap();
        assert_eq!(e.discarded_pixels, 0);
        assert_eq!(e.rel_mse_trimmed, e.rel_mse);
        // A NaN pixel poisons the full relMSE, is counted, and is discarded first.
        let mut v = vec![Vec3::splat(1.0); n];
        v[3] = Vec3::new(f32::NAN, 1.0, 1.0);
        let e = compare(&v, &r).unwrap();
        assert!(e.rel_mse.is_nan());
        assert_eq!(e.nonfinite_pixels, 1);
        assert_eq!(e.rel_mse_trimmed, 0.0);
        assert_eq!(
            compare_with(&v, &r, 1.0).unwrap_err(),
            MetricsError::Discard(1.0)
        );
        assert!(compare_with(&v, &r, -0.1).is_err());
    }
}
