//! The environment: radiance arriving from infinitely far away. glTF has none, so it comes
//! from the config: a constant colour or an equirectangular HDR map, rotated about +Y.
//!
//! Convention (shared with `scenes/generate.py`): for a world direction d (after undoing the
//! rotation), u = 0.5 + atan2(d.x, −d.z) / 2π and v = acos(d.y) / π, with row 0 straight up.

// Re-exported for the callers that still name it here; the definition is `crate::color`.
pub use crate::color::luminance;

use super::texture::Texture;
use crate::sampling::Distribution2D;
use glam::{Vec2, Vec3};
use std::f32::consts::PI;

#[derive(Clone, Debug)]
pub enum Environment {
    Constant(Vec3),
    Map(EnvironmentMap),
}

/// An equirectangular map importance-sampled by a 2D piecewise-constant distribution over
/// luminance × sin θ (pbrt-v4 `ImageInfiniteLight`), evaluated with bilinear filtering.
#[derive(Clone, Debug)]
pub struct EnvironmentMap {
    pub texture: Texture,
    pub intensity: f32,
    /// Rotation about +Y in radians.
    pub rotation: f32,
    pub distribution: Distribution2D,
    cos_r: f32,
    sin_r: f32,
}

impl EnvironmentMap {
    pub fn new(texture: Texture, intensity: f32, rotation_degrees: f32) -> Self {
        let (w, h) = (texture.width as usize, texture.height as usize);
        let mut weights = vec![0.0f32; w * h];
        for y in 0..h {
            let sin_theta = (PI * (y as f32 + 0.5) / h as f32).sin();
            for x in 0..w {
                // The maximum over a texel's bilinear footprint would be safer for sharp
                // features; the texel's own value plus a small floor keeps every texel sampleable.
                let c = texture.texels[y * w + x].truncate();
                weights[y * w + x] = (luminance(c).max(0.0) + 1e-6) * sin_theta;
            }
        }
        let distribution = Distribution2D::new(&weights, w, h);
        let rotation = rotation_degrees.to_radians();
        Self {
            texture,
            intensity,
            rotation,
            distribution,
            cos_r: rotation.cos(),
            sin_r: rotation.sin(),
        }
    }

    /// World direction → map coordinates.
    #[inline]
    pub fn direction_to_uv(&self, d: Vec3) -> Vec2 {
        // Undo the rotation about +Y.
        let x = self.cos_r * d.x - self.sin_r * d.z;
        let z = self.sin_r * d.x + self.cos_r * d.z;
        let u = 0.5 + x.atan2(-z) / (2.0 * PI);
        let v = d.y.clamp(-1.0, 1.0).acos() / PI;
        Vec2::new(u.rem_euclid(1.0), v)
    }

    /// Map coordinates → world direction.
    #[inline]
    pub fn uv_to_direction(&self, uv: Vec2) -> Vec3 {
        let phi = (uv.x - 0.5) * 2.0 * PI;
        let theta = uv.y * PI;
        let (st, ct) = theta.sin_cos();
        // x = sin θ sin φ, z = −sin θ cos φ in the unrotated frame.
        let x = st * phi.sin();
        let z = -st * phi.cos();
        Vec3::new(
            self.cos_r * x + self.sin_r * z,
            ct,
            -self.sin_r * x + self.cos_r * z,
        )
    }

    #[inline]
    pub fn eval(&self, d: Vec3) -> Vec3 {
        self.texture.sample(self.direction_to_uv(d)).truncate() * self.intensity
    }

    /// Samples a direction: (direction, radiance, solid-angle pdf).
    #[inline]
    pub fn sample(&self, u: Vec2) -> Option<(Vec3, Vec3, f32)> {
        let (uv, pdf_uv) = self.distribution.sample(u);
        let sin_theta = (uv.y * PI).sin();
        if pdf_uv <= 0.0 || sin_theta <= 1e-7 {
            return None;
        }
        let d = self.uv_to_direction(uv);
        let pdf = pdf_uv / (2.0 * PI * PI * sin_theta);
        Some((d, self.eval(d), pdf))
    }

    /// Solid-angle pdf of [`Self::sample`] for direction `d`.
    #[inline]
    pub fn pdf(&self, d: Vec3) -> f32 {
        let uv = self.direction_to_uv(d);
        let sin_theta = (uv.y * PI).sin();
        if sin_theta <= 1e-7 {
            return 0.0;
        }
        self.distribution.pdf(uv) / (2.0 * PI * PI * sin_theta)
    }
}

impl Environment {
    #[inline]
    pub fn eval(&self, d: Vec3) -> Vec3 {
        match self {
            Environment::Constant(c) => *c,
            Environment::Map(m) => m.eval(d),
        }
    }

    /// Is there any light coming from the environment?
    pub fn is_black(&self) -> bool {
        match self {
            Environment::Constant(c) => c.max_element() <= 0.0,
            Environment::Map(m) => {
                m.intensity <= 0.0 || m.texture.average.truncate().max_element() <= 0.0
            }
        }
    }

    /// Average radiance (for the power of the environment as a light).
    pub fn average(&self) -> Vec3 {
        match self {
            Environment::Constant(c) => *c,
            Environment::Map(m) => m.texture.average.truncate() * m.intensity,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::texture::Wrap;
    use glam::Vec4;

    fn test_map() -> EnvironmentMap {
        // A smooth map with a strong bright lobe: the chi-square test integrates the pdf
        // numerically per cell, which is accurate for it (sharp steps between texels would
        // need far finer cells than the test uses).
        let (w, h) = (128u32, 64u32);
        let texels: Vec<Vec4> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let (dx, dy) = (x as f32 - 40.0, y as f32 - 20.0);
                let bright = 1.0 + 60.0 * (-(dx * dx + dy * dy) / 60.0).exp();
                Vec4::new(bright * (1.0 + x as f32 / 64.0), bright, bright * 0.5, 1.0)
            })
            .collect();
        EnvironmentMap::new(
            Texture::new("env".into(), w, h, texels, Wrap::Repeat, Wrap::ClampToEdge),
            2.0,
            30.0,
        )
    }

    #[test]
    fn uv_direction_roundtrip() {
        let m = test_map();
        for i in 0..500 {
            let u = crate::sampling::SampleStream::new(2, i, 0).next_2d();
            let uv = Vec2::new(u.x, 0.01 + 0.98 * u.y);
            let d = m.uv_to_direction(uv);
            let back = m.direction_to_uv(d);
            let du = (back.x - uv.x).abs();
            assert!(
                du.min(1.0 - du) < 1e-4 && (back.y - uv.y).abs() < 1e-4,
                "{uv} {back}"
            );
        }
    }

    #[test]
    fn chi2_environment_sampling() {
        let m = test_map();
        let r = crate::sampling::chi2::chi2_test_sphere(
            |u| m.sample(u).map(|s| s.0),
            |d| m.pdf(d),
            500_000,
            32,
            64,
            11,
            0.01,
            1,
        );
        assert!(r.passed, "{}", r.message);
        for i in 0..200 {
            let u = crate::sampling::SampleStream::new(3, i, 0).next_2d();
            if let Some((d, _, pdf)) = m.sample(u) {
                assert!((pdf - m.pdf(d)).abs() <= 2e-3 * pdf, "{pdf} {}", m.pdf(d));
            }
        }
    }
}
