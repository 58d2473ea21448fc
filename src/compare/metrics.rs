//! Image error metrics against a reference, over all pixels and RGB channels.
//!
//! relMSE follows the convention of the shared scenes' figures (and of most path-guiding
//! papers): mean of (v − r)² / (r² + ε) with ε = 0.01.

use glam::Vec3;

/// ε of relMSE.
pub const REL_MSE_EPSILON: f64 = 0.01;

/// Errors of one image against a reference.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Errors {
    /// Mean of (v − r)² / (r² + 0.01).
    pub rel_mse: f64,
    /// Mean of (v − r)².
    pub mse: f64,
    /// Mean of |v − r| / (r + 0.01).
    pub mape: f64,
    /// Mean of the image over mean of the reference, per channel averaged.
    pub mean_ratio: f64,
}

/// Computes the errors; the images must have the same number of pixels.
pub fn compare(image: &[Vec3], reference: &[Vec3]) -> Result<Errors, String> {
    if image.len() != reference.len() || image.is_empty() {
        return Err(format!(
            "image has {} pixels, reference {}",
            image.len(),
            reference.len()
        ));
    }
    let mut e = Errors::default();
    let (mut si, mut sr) = (0.0f64, 0.0f64);
    for (v, r) in image.iter().zip(reference) {
        for c in 0..3 {
            let (v, r) = (v[c] as f64, r[c] as f64);
            let d = v - r;
            e.rel_mse += d * d / (r * r + REL_MSE_EPSILON);
            e.mse += d * d;
            e.mape += d.abs() / (r.abs() + REL_MSE_EPSILON);
            si += v;
            sr += r;
        }
    }
    let n = (image.len() * 3) as f64;
    e.rel_mse /= n;
    e.mse /= n;
    e.mape /= n;
    e.mean_ratio = if sr != 0.0 { si / sr } else { f64::NAN };
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_on_known_values() {
        let r = vec![Vec3::splat(1.0), Vec3::splat(0.0)];
        let v = vec![Vec3::splat(1.1), Vec3::splat(0.1)];
        let e = compare(&v, &r).unwrap();
        let expect = (0.01 / 1.01 + 0.01 / 0.01) / 2.0;
        assert!((e.rel_mse - expect).abs() < 1e-6, "{}", e.rel_mse);
        assert!((e.mse - 0.01).abs() < 1e-6);
        assert!((e.mean_ratio - 1.2).abs() < 1e-6);
        assert!(compare(&v, &r[..1]).is_err());
    }
}
