//! Textures: decoded once at load into linear floating-point RGBA and sampled with bilinear
//! filtering. Colour textures (base colour, emission) are linearised from sRGB at load, so the
//! hot loop never converts.

use glam::{Vec2, Vec4};

/// How texture coordinates outside [0, 1] are handled (glTF sampler wrap modes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wrap {
    Repeat,
    MirroredRepeat,
    ClampToEdge,
}

/// A decoded image in linear RGBA, row 0 at the top (v = 0, as glTF defines).
#[derive(Clone, Debug)]
pub struct Texture {
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub texels: Vec<Vec4>,
    pub wrap_s: Wrap,
    pub wrap_t: Wrap,
    /// Mean of the texels (used for light power and lobe-selection estimates).
    pub average: Vec4,
}

/// sRGB electro-optical transfer function (IEC 61966-2-1).
#[inline]
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Inverse of [`srgb_to_linear`].
#[inline]
pub fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

impl Texture {
    /// Builds a texture; non-finite texels are replaced by zero (reported by the caller).
    pub fn new(
        name: String,
        width: u32,
        height: u32,
        mut texels: Vec<Vec4>,
        wrap_s: Wrap,
        wrap_t: Wrap,
    ) -> Self {
        for t in texels.iter_mut() {
            if !t.is_finite() {
                *t = Vec4::ZERO;
            }
        }
        let mut sum = glam::DVec4::ZERO;
        for t in &texels {
            sum += t.as_dvec4();
        }
        let average = if texels.is_empty() {
            Vec4::ZERO
        } else {
            (sum / texels.len() as f64).as_vec4()
        };
        Self {
            name,
            width,
            height,
            texels,
            wrap_s,
            wrap_t,
            average,
        }
    }

    #[inline]
    fn wrap(i: i64, n: u32, mode: Wrap) -> usize {
        let n = n as i64;
        let r = match mode {
            Wrap::Repeat => i.rem_euclid(n),
            Wrap::ClampToEdge => i.clamp(0, n - 1),
            Wrap::MirroredRepeat => {
                let p = i.rem_euclid(2 * n);
                if p < n { p } else { 2 * n - 1 - p }
            }
        };
        r as usize
    }

    #[inline]
    fn texel(&self, x: i64, y: i64) -> Vec4 {
        let xi = Self::wrap(x, self.width, self.wrap_s);
        let yi = Self::wrap(y, self.height, self.wrap_t);
        self.texels[yi * self.width as usize + xi]
    }

    /// Bilinear lookup at texture coordinate `uv` (texel centres at half-integers).
    #[inline]
    pub fn sample(&self, uv: Vec2) -> Vec4 {
        if !uv.is_finite() {
            return self.average;
        }
        let x = uv.x * self.width as f32 - 0.5;
        let y = uv.y * self.height as f32 - 0.5;
        let x0 = x.floor();
        let y0 = y.floor();
        let fx = x - x0;
        let fy = y - y0;
        // Clamp before the integer conversion so huge coordinates cannot overflow.
        let x0 = x0.clamp(-1e9, 1e9) as i64;
        let y0 = y0.clamp(-1e9, 1e9) as i64;
        let a = self.texel(x0, y0);
        let b = self.texel(x0 + 1, y0);
        let c = self.texel(x0, y0 + 1);
        let d = self.texel(x0 + 1, y0 + 1);
        (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_roundtrip() {
        for i in 0..=255 {
            let c = i as f32 / 255.0;
            assert!((linear_to_srgb(srgb_to_linear(c)) - c).abs() < 1e-5);
        }
        assert!((srgb_to_linear(0.5) - 0.214_041).abs() < 1e-5);
    }

    #[test]
    fn bilinear_and_wrap() {
        let t = Texture::new(
            "t".into(),
            2,
            1,
            vec![Vec4::ZERO, Vec4::ONE],
            Wrap::ClampToEdge,
            Wrap::ClampToEdge,
        );
        assert!((t.sample(Vec2::new(0.5, 0.5)).x - 0.5).abs() < 1e-6);
        assert!((t.sample(Vec2::new(0.0, 0.5)).x - 0.0).abs() < 1e-6);
        assert!((t.sample(Vec2::new(1.0, 0.5)).x - 1.0).abs() < 1e-6);
        let r = Texture {
            wrap_s: Wrap::Repeat,
            ..t.clone()
        };
        // At u = 0 with repeat, halfway between the last and first texel.
        assert!((r.sample(Vec2::new(0.0, 0.5)).x - 0.5).abs() < 1e-6);
        assert!((r.sample(Vec2::new(f32::NAN, 0.5)).x - 0.5).abs() < 1e-6);
        assert_eq!(Texture::wrap(-1, 4, Wrap::MirroredRepeat), 0);
        assert_eq!(Texture::wrap(5, 4, Wrap::MirroredRepeat), 2);
    }
}
