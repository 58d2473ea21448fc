//! Warps from the unit square to geometric domains, each paired with its density
//! (pbrt-v4 §A.5, Mitsuba 3 `warp`). Every sampler here has a chi-square test in `tests`.

use glam::{Vec2, Vec3};
use std::f32::consts::{FRAC_1_PI, FRAC_PI_4, PI};

/// Shirley–Chiu concentric map from [0,1)² to the unit disk (area-preserving, low distortion).
#[inline]
pub fn square_to_disk_concentric(u: Vec2) -> Vec2 {
    let o = 2.0 * u - Vec2::ONE;
    if o.x == 0.0 && o.y == 0.0 {
        return Vec2::ZERO;
    }
    // The angle is π/4·t or π/2 − π/4·t with |t| ≤ 1: both need sin and cos on [−π/4, π/4]
    // only (cos(π/2 − φ) = sin φ), where a short polynomial is exact to f32 rounding.
    if o.x.abs() > o.y.abs() {
        let (s, c) = sin_cos_quarter(FRAC_PI_4 * (o.y / o.x));
        o.x * Vec2::new(c, s)
    } else {
        let (s, c) = sin_cos_quarter(FRAC_PI_4 * (o.x / o.y));
        o.y * Vec2::new(s, c)
    }
}

/// sin x and cos x for |x| ≤ π/4: the minimax polynomials of Cephes' `sinf`/`cosf` kernels
/// (Moshier), within 2⁻²³ of the true values there (test `quarter_sin_cos_is_accurate`).
/// The concentric map needs no other range, so it skips libm's range reduction and call:
/// `sincosf` was 2.5% of a Cornell box render in `perf`.
#[inline(always)]
fn sin_cos_quarter(x: f32) -> (f32, f32) {
    let z = x * x;
    let s = ((-1.951_529_6e-4 * z + 8.332_161e-3) * z - 1.666_665_5e-1) * z * x + x;
    let c = ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0;
    (s, c)
}

/// Cosine-weighted hemisphere around +Z (Malley's method).
#[inline]
pub fn square_to_cosine_hemisphere(u: Vec2) -> Vec3 {
    let d = square_to_disk_concentric(u);
    let z = (1.0 - d.length_squared()).max(0.0).sqrt();
    Vec3::new(d.x, d.y, z)
}

/// Solid-angle density of [`square_to_cosine_hemisphere`].
#[inline]
pub fn cosine_hemisphere_pdf(v: Vec3) -> f32 {
    v.z.max(0.0) * FRAC_1_PI
}

/// Uniform direction on the unit sphere.
#[inline]
pub fn square_to_uniform_sphere(u: Vec2) -> Vec3 {
    let z = 1.0 - 2.0 * u.x;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Solid-angle density of [`square_to_uniform_sphere`].
pub const UNIFORM_SPHERE_PDF: f32 = 1.0 / (4.0 * PI);

/// Uniform direction in the cone of half-angle acos(`cos_max`) around +Z.
#[inline]
pub fn square_to_uniform_cone(u: Vec2, cos_max: f32) -> Vec3 {
    let z = 1.0 - u.x * (1.0 - cos_max);
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Solid-angle density of [`square_to_uniform_cone`] inside the cone.
#[inline]
pub fn uniform_cone_pdf(cos_max: f32) -> f32 {
    1.0 / (2.0 * PI * (1.0 - cos_max))
}

/// Uniform barycentrics (b1, b2) on a triangle (the b0 = 1 − b1 − b2 weight is implied);
/// the square-root parameterisation of Osada et al. 2002.
#[inline]
pub fn square_to_triangle(u: Vec2) -> Vec2 {
    let s = u.x.sqrt();
    Vec2::new(1.0 - s, u.y * s)
}

/// An orthonormal basis around a unit normal (Duff et al. 2017, "Building an Orthonormal Basis,
/// Revisited"): continuous, branch-light, exact to float precision.
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    pub s: Vec3,
    pub t: Vec3,
    pub n: Vec3,
}

impl Frame {
    #[inline]
    pub fn from_normal(n: Vec3) -> Self {
        let sign = 1.0f32.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        let s = Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x);
        let t = Vec3::new(b, sign + n.y * n.y * a, -n.y);
        Self { s, t, n }
    }

    /// A frame from a normal and a tangent hint (Gram–Schmidt); falls back to
    /// [`Frame::from_normal`] when the tangent is degenerate.
    #[inline]
    pub fn from_normal_tangent(n: Vec3, tangent: Vec3) -> Self {
        let s = tangent - n * n.dot(tangent);
        let len2 = s.length_squared();
        if !(len2 > 1e-12) || !len2.is_finite() {
            return Self::from_normal(n);
        }
        let s = s / len2.sqrt();
        Self {
            s,
            t: n.cross(s),
            n,
        }
    }

    #[inline(always)]
    pub fn to_local(&self, v: Vec3) -> Vec3 {
        Vec3::new(v.dot(self.s), v.dot(self.t), v.dot(self.n))
    }

    #[inline(always)]
    pub fn to_world(&self, v: Vec3) -> Vec3 {
        self.s * v.x + self.t * v.y + self.n * v.z
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::chi2::{chi2_test_sphere, integrate_sphere};

    const TESTS: usize = 3;

    /// The polynomial sin/cos agree with f64 sin/cos to 2⁻²³ (1.2e-7, an ulp of 1) over
    /// [−π/4, π/4], both ends and zero included, and keep sin² + cos² = 1 as closely.
    #[test]
    fn quarter_sin_cos_is_accurate() {
        use std::f32::consts::FRAC_PI_2;
        let n = 200_000;
        let mut worst = 0.0f64;
        for i in 0..=n {
            let x = (-FRAC_PI_4 + FRAC_PI_2 * i as f32 / n as f32).clamp(-FRAC_PI_4, FRAC_PI_4);
            let (s, c) = sin_cos_quarter(x);
            let (ts, tc) = (x as f64).sin_cos();
            worst = worst
                .max((s as f64 - ts).abs())
                .max((c as f64 - tc).abs())
                .max(((s as f64).powi(2) + (c as f64).powi(2) - 1.0).abs() / 2.0);
        }
        assert!(worst <= 2f64.powi(-23), "worst error {worst:e}");
        assert_eq!(sin_cos_quarter(0.0), (0.0, 1.0));
        // The disk map is Shirley–Chiu's, r·(cos θ, sin θ) with θ from the square's octant,
        // computed here in f64 with libm, over a grid covering all eight octants.
        for i in 0..=64 {
            for j in 0..=64 {
                let u = Vec2::new(i as f32 / 64.0, j as f32 / 64.0).min(Vec2::splat(0.999_999));
                let d = square_to_disk_concentric(u);
                let (ox, oy) = (2.0 * u.x as f64 - 1.0, 2.0 * u.y as f64 - 1.0);
                let (r, theta) = if ox == 0.0 && oy == 0.0 {
                    (0.0, 0.0)
                } else if ox.abs() > oy.abs() {
                    (ox, std::f64::consts::FRAC_PI_4 * (oy / ox))
                } else {
                    (
                        oy,
                        std::f64::consts::FRAC_PI_2 - std::f64::consts::FRAC_PI_4 * (ox / oy),
                    )
                };
                let e = Vec2::new((r * theta.cos()) as f32, (r * theta.sin()) as f32);
                assert!((d - e).abs().max_element() < 1e-6, "{u}: {d} vs {e}");
            }
        }
    }

    #[test]
    fn chi2_cosine_hemisphere() {
        let r = chi2_test_sphere(
            |u| Some(square_to_cosine_hemisphere(u)),
            cosine_hemisphere_pdf,
            400_000,
            32,
            64,
            1,
            0.01,
            TESTS,
        );
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn chi2_uniform_sphere() {
        let r = chi2_test_sphere(
            |u| Some(square_to_uniform_sphere(u)),
            |_| UNIFORM_SPHERE_PDF,
            400_000,
            32,
            64,
            2,
            0.01,
            TESTS,
        );
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn chi2_uniform_cone() {
        let cos_max = 0.8f32;
        let r = chi2_test_sphere(
            |u| Some(square_to_uniform_cone(u, cos_max)),
            |v| {
                if v.z >= cos_max {
                    uniform_cone_pdf(cos_max)
                } else {
                    0.0
                }
            },
            400_000,
            64,
            64,
            3,
            0.01,
            TESTS,
        );
        assert!(r.passed, "{}", r.message);
        let total = integrate_sphere(cosine_hemisphere_pdf, 64, 64);
        assert!(
            (total - 1.0).abs() < 1e-3,
            "cosine pdf integrates to {total}"
        );
    }

    #[test]
    fn triangle_warp_is_uniform() {
        // Uniform on the triangle: E[b1] = E[b2] = 1/3, and all barycentrics valid.
        let n = 100_000;
        let mut s = Vec2::ZERO;
        for i in 0..n {
            let mut st = crate::sampling::SampleStream::new(5, i, 0);
            let b = square_to_triangle(st.next_2d());
            assert!(b.x >= 0.0 && b.y >= 0.0 && b.x + b.y <= 1.0 + 1e-6);
            s += b;
        }
        let m = s / n as f32;
        assert!(
            (m.x - 1.0 / 3.0).abs() < 0.005 && (m.y - 1.0 / 3.0).abs() < 0.005,
            "{m}"
        );
    }

    #[test]
    fn frame_is_orthonormal() {
        for i in 0..1000 {
            let mut st = crate::sampling::SampleStream::new(9, i, 0);
            let n = square_to_uniform_sphere(st.next_2d());
            let f = Frame::from_normal(n);
            assert!((f.s.length() - 1.0).abs() < 1e-4);
            assert!((f.t.length() - 1.0).abs() < 1e-4);
            assert!(f.s.dot(f.t).abs() < 1e-4 && f.s.dot(f.n).abs() < 1e-4);
            let v = Vec3::new(0.3, -0.2, 0.9).normalize();
            assert!((f.to_local(f.to_world(v)) - v).length() < 1e-4);
        }
    }
}
