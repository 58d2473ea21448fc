//! The Trowbridge–Reitz (GGX) microfacet distribution, isotropic: its normal distribution D,
//! height-correlated Smith masking–shadowing (Heitz 2014, "Understanding the Masking-Shadowing
//! Function", eq. 99), and visible-normal sampling (Heitz 2018, "Sampling the GGX Distribution
//! of Visible Normals"). Directions are in the local shading frame (+Z = normal).

use glam::{Vec2, Vec3};
use std::f32::consts::PI;

/// Below this α (= roughness²) the lobe is treated as a perfect mirror / refractor: a delta
/// distribution sampled exactly, instead of a spike that overflows or produces NaN.
pub const DELTA_ALPHA: f32 = 1e-4;

#[derive(Clone, Copy, Debug)]
pub struct Ggx {
    pub alpha: f32,
}

impl Ggx {
    /// From perceptual roughness (glTF: α = roughness²).
    pub fn from_roughness(roughness: f32) -> Self {
        Self {
            alpha: (roughness * roughness).max(0.0),
        }
    }

    #[inline]
    pub fn is_delta(&self) -> bool {
        self.alpha < DELTA_ALPHA
    }

    /// D(m): density of microfacet normals per unit projected area,
    /// α² / (π (sin²θ + α² cos²θ)²). The denominator is formed from m's tangential part
    /// rather than as 1 − cos²θ (1 + α² ...): in f32, 1 − α² rounds to 1 for α < 1.7·10⁻⁴, which
    /// made D infinite at the peak and lost up to 95% of the light of surfaces with roughness
    /// 0.010–0.013, just above the delta threshold.
    #[inline]
    pub fn d(&self, m: Vec3) -> f32 {
        if m.z <= 0.0 {
            return 0.0;
        }
        let a2 = self.alpha * self.alpha;
        let t = m.x * m.x + m.y * m.y + m.z * m.z * a2;
        a2 / (PI * t * t)
    }

    /// Smith Λ(w).
    #[inline]
    pub fn lambda(&self, w: Vec3) -> f32 {
        let c2 = w.z * w.z;
        if c2 <= 0.0 {
            return f32::INFINITY;
        }
        let s2 = (1.0 - c2).max(0.0);
        let tan2 = s2 / c2;
        0.5 * (-1.0 + (1.0 + self.alpha * self.alpha * tan2).sqrt())
    }

    #[inline]
    pub fn g1(&self, w: Vec3) -> f32 {
        1.0 / (1.0 + self.lambda(w))
    }

    /// Height-correlated masking–shadowing G2(wo, wi).
    #[inline]
    pub fn g2(&self, wo: Vec3, wi: Vec3) -> f32 {
        1.0 / (1.0 + self.lambda(wo) + self.lambda(wi))
    }

    /// Density of visible normals seen from `wo` (wo.z > 0): G1(wo) max(0, wo·m) D(m) / wo.z.
    #[inline]
    pub fn pdf_visible_normal(&self, wo: Vec3, m: Vec3) -> f32 {
        if wo.z <= 0.0 {
            return 0.0;
        }
        self.g1(wo) * wo.dot(m).max(0.0) * self.d(m) / wo.z
    }

    /// Samples a visible normal as seen from `wo` (wo.z > 0).
    #[inline]
    pub fn sample_visible_normal(&self, wo: Vec3, u: Vec2) -> Vec3 {
        let a = self.alpha;
        let vh = Vec3::new(a * wo.x, a * wo.y, wo.z).normalize();
        let lensq = vh.x * vh.x + vh.y * vh.y;
        let t1 = if lensq > 1e-14 {
            Vec3::new(-vh.y, vh.x, 0.0) / lensq.sqrt()
        } else {
            Vec3::X
        };
        let t2 = vh.cross(t1);
        let r = u.x.sqrt();
        let phi = 2.0 * PI * u.y;
        let p1 = r * phi.cos();
        let mut p2 = r * phi.sin();
        let s = 0.5 * (1.0 + vh.z);
        p2 = (1.0 - s) * (1.0 - p1 * p1).max(0.0).sqrt() + s * p2;
        let nh = t1 * p1 + t2 * p2 + vh * (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt();
        Vec3::new(a * nh.x, a * nh.y, nh.z.max(1e-7)).normalize()
    }
}

/// Mirror reflection of `w` about `n`.
#[inline]
pub fn reflect(w: Vec3, n: Vec3) -> Vec3 {
    2.0 * w.dot(n) * n - w
}

/// Refraction of `wo` through a surface with normal `n` (on the side of `wo`) and relative
/// index `eta` (transmitted over incident side). `None` on total internal reflection.
#[inline]
pub fn refract(wo: Vec3, n: Vec3, eta: f32) -> Option<Vec3> {
    let cos_i = wo.dot(n);
    let sin2_t = (1.0 - cos_i * cos_i).max(0.0) / (eta * eta);
    if sin2_t >= 1.0 {
        return None;
    }
    let cos_t = (1.0 - sin2_t).sqrt();
    Some(-wo / eta + (cos_i / eta - cos_t) * n)
}

/// Schlick's Fresnel approximation with explicit F0 and F90 (glTF Appendix B).
#[inline]
pub fn schlick(f0: Vec3, f90: Vec3, cos: f32) -> Vec3 {
    let m = (1.0 - cos.clamp(0.0, 1.0)).powi(5);
    f0 + (f90 - f0) * m
}

/// Exact unpolarised Fresnel reflectance of a dielectric interface; `cos_i` is signed with
/// respect to the normal on the outside, `eta` = inside/outside index.
#[inline]
pub fn fresnel_dielectric(cos_i: f32, eta: f32) -> f32 {
    let (cos_i, eta) = if cos_i < 0.0 {
        (-cos_i, 1.0 / eta)
    } else {
        (cos_i, eta)
    };
    let cos_i = cos_i.min(1.0);
    let sin2_t = (1.0 - cos_i * cos_i) / (eta * eta);
    if sin2_t >= 1.0 {
        return 1.0;
    }
    let cos_t = (1.0 - sin2_t).max(0.0).sqrt();
    let r_parl = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    let r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    0.5 * (r_parl * r_parl + r_perp * r_perp)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::chi2::{chi2_test_sphere, integrate_sphere};

    #[test]
    fn d_is_normalised_over_projected_area() {
        for &r in &[0.1f32, 0.5, 1.0] {
            let g = Ggx::from_roughness(r);
            let total = integrate_sphere(|m| g.d(m) * m.z.max(0.0), 128, 64);
            assert!(
                (total - 1.0).abs() < 0.01,
                "roughness {r}: ∫D cos = {total}"
            );
        }
    }

    /// Just above the delta threshold (α from 10⁻⁴) D must stay finite and peak at 1/(π α²);
    /// before the tangential form, 1 − α² rounded to 1 in f32 and D(n) was infinite for
    /// α < 1.7·10⁻⁴ (roughness 0.010–0.013).
    #[test]
    fn d_is_finite_just_above_the_delta_threshold() {
        for alpha in [DELTA_ALPHA, 1.1e-4, 1.5e-4, 1.7e-4, 3e-4, 1e-3] {
            let g = Ggx { alpha };
            let peak = g.d(Vec3::Z);
            let expected = 1.0 / (PI * alpha * alpha);
            assert!(
                peak.is_finite() && (peak / expected - 1.0).abs() < 1e-4,
                "α {alpha}: D(n) = {peak}, expected {expected}"
            );
            // Half the peak at tan θ = α·√(√2 − 1), from the closed form.
            let tan = alpha * (2f32.sqrt() - 1.0).sqrt();
            let m = Vec3::new(tan, 0.0, 1.0).normalize();
            let half = g.d(m) / peak;
            assert!((half - 0.5).abs() < 1e-3, "α {alpha}: D ratio {half}");
        }
    }

    #[test]
    fn chi2_visible_normals() {
        for (k, &r) in [0.2f32, 0.6, 1.0].iter().enumerate() {
            let g = Ggx::from_roughness(r);
            let wo = Vec3::new(0.6, 0.1, 0.5).normalize();
            let res = chi2_test_sphere(
                |u| Some(g.sample_visible_normal(wo, u)),
                |m| g.pdf_visible_normal(wo, m),
                300_000,
                64,
                128,
                k as u64,
                0.01,
                3,
            );
            assert!(res.passed, "roughness {r}: {}", res.message);
        }
    }

    #[test]
    fn fresnel_limits() {
        assert!((fresnel_dielectric(1.0, 1.5) - 0.04).abs() < 1e-4);
        assert!((fresnel_dielectric(1.0, 1.0)).abs() < 1e-6);
        // Total internal reflection from inside at grazing angles.
        assert_eq!(fresnel_dielectric(-0.1, 1.5), 1.0);
        assert!(fresnel_dielectric(1e-6, 1.5) > 0.99);
    }
}
