//! Materials as the glTF 2.0 metallic-roughness model defines them (spec Appendix B), with the
//! extensions lodestar supports. Textures are optional: a constant material never does a lookup.

use super::texture::Texture;
use glam::{Vec2, Vec3, Vec4};

/// Which texture coordinates a texture reads and how they are mapped first
/// (`KHR_texture_transform`: uv' = T·R·S·uv, offset, then rotation, then scale applied first).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvMap {
    /// The TEXCOORD set (0 or 1).
    pub set: u8,
    /// The affine map as the columns of a 2×3 matrix: uv' = c0·u + c1·v + c2.
    pub columns: [Vec2; 3],
}

impl Default for UvMap {
    /// TEXCOORD_0, untransformed.
    fn default() -> Self {
        Self {
            set: 0,
            columns: [Vec2::X, Vec2::Y, Vec2::ZERO],
        }
    }
}

impl UvMap {
    /// The spec's transform from `offset`, `rotation` (radians, counter-clockwise in UV) and
    /// `scale`.
    pub fn new(set: u8, offset: Vec2, rotation: f32, scale: Vec2) -> Self {
        let (s, c) = rotation.sin_cos();
        Self {
            set,
            columns: [
                Vec2::new(c, -s) * scale.x,
                Vec2::new(s, c) * scale.y,
                offset,
            ],
        }
    }

    /// The coordinates the texture is looked up at, from the surface's TEXCOORD sets.
    #[inline]
    pub fn apply(&self, uvs: &[Vec2; 2]) -> Vec2 {
        let uv = uvs[self.set as usize & 1];
        self.columns[0] * uv.x + self.columns[1] * uv.y + self.columns[2]
    }
}

/// A reference to a texture of the scene and the coordinates it is read at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TextureRef {
    pub index: u32,
    pub uv: UvMap,
}

impl TextureRef {
    /// Texture `index` read at TEXCOORD_0 untransformed.
    pub fn new(index: u32) -> Self {
        Self {
            index,
            uv: UvMap::default(),
        }
    }

    /// Bilinear lookup at the surface point with TEXCOORD sets `uvs`.
    #[inline]
    pub fn sample(&self, uvs: &[Vec2; 2], textures: &[Texture]) -> Vec4 {
        textures[self.index as usize].sample(self.uv.apply(uvs))
    }
}

/// How the alpha channel is used (glTF `alphaMode`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AlphaMode {
    Opaque,
    /// Cut-out: fragments with alpha below the cutoff are not there at all.
    Mask(f32),
    /// Stochastic transparency: a ray meets the surface with probability α and passes through
    /// it unchanged otherwise, so on average the surface covers α of what lies behind it (the
    /// spec's "over" blending), shadow rays included.
    Blend,
}

/// The medium a KHR_materials_volume material encloses: a solid whose boundary refracts and
/// whose interior attenuates by Beer–Lambert, T(d) = exp(−σ d) with
/// σ = −ln(attenuationColor) / attenuationDistance (per channel; σ = 0 for an infinite
/// distance or a white colour).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Volume {
    /// thicknessFactor (> 0; 0 is stored as no volume).
    pub thickness: f32,
    /// The attenuation coefficient σ per scene unit.
    pub sigma: Vec3,
}

impl Volume {
    /// From the extension's attenuationColor and attenuationDistance (+∞ for none).
    pub fn new(thickness: f32, color: Vec3, distance: f32) -> Self {
        let sigma = if distance.is_finite() {
            color.map(|c| -c.max(1e-6).ln() / distance)
        } else {
            Vec3::ZERO
        };
        Self {
            thickness,
            sigma: sigma.max(Vec3::ZERO),
        }
    }

    /// The fraction of light left after travelling `distance` inside.
    #[inline]
    pub fn transmittance(&self, distance: f32) -> Vec3 {
        (-self.sigma * distance).exp()
    }
}

/// A surface material.
#[derive(Clone, Debug)]
pub struct Material {
    pub name: String,
    pub base_color: Vec4,
    pub base_color_texture: Option<TextureRef>,
    pub metallic: f32,
    pub roughness: f32,
    /// glTF metallicRoughness texture: G = roughness, B = metallic.
    pub metallic_roughness_texture: Option<TextureRef>,
    pub normal_texture: Option<TextureRef>,
    pub normal_scale: f32,
    /// Emitted radiance (emissiveFactor × emissive_strength), W·sr⁻¹·m⁻².
    pub emissive: Vec3,
    pub emissive_texture: Option<TextureRef>,
    /// KHR_materials_specular: 0 removes the dielectric specular layer.
    pub specular_factor: f32,
    pub specular_color: Vec3,
    /// KHR_materials_transmission.
    pub transmission: f32,
    /// Its texture: R scales `transmission`.
    pub transmission_texture: Option<TextureRef>,
    /// KHR_materials_ior (1.5 by default).
    pub ior: f32,
    /// KHR_materials_volume: `None` (or thickness 0) makes transmission thin-walled.
    pub volume: Option<Volume>,
    pub double_sided: bool,
    pub alpha_mode: AlphaMode,
}

impl Default for Material {
    /// The glTF default material.
    fn default() -> Self {
        Self {
            name: "default".into(),
            base_color: Vec4::ONE,
            base_color_texture: None,
            metallic: 1.0,
            roughness: 1.0,
            metallic_roughness_texture: None,
            normal_texture: None,
            normal_scale: 1.0,
            emissive: Vec3::ZERO,
            emissive_texture: None,
            specular_factor: 1.0,
            specular_color: Vec3::ONE,
            transmission: 0.0,
            transmission_texture: None,
            ior: 1.5,
            volume: None,
            double_sided: false,
            alpha_mode: AlphaMode::Opaque,
        }
    }
}

/// The material's parameters resolved at one surface point (textures looked up).
#[derive(Clone, Copy, Debug)]
pub struct MaterialSample {
    pub base_color: Vec3,
    pub metallic: f32,
    pub roughness: f32,
    pub specular_factor: f32,
    pub specular_color: Vec3,
    pub transmission: f32,
    pub ior: f32,
    /// Transmission is thin-walled (no volume): no bending, no 1/η².
    pub thin_walled: bool,
}

impl Material {
    pub fn is_emissive(&self) -> bool {
        self.emissive.max_element() > 0.0
    }

    /// Does this material need texture coordinates at all?
    pub fn uses_textures(&self) -> bool {
        self.base_color_texture.is_some()
            || self.metallic_roughness_texture.is_some()
            || self.normal_texture.is_some()
            || self.emissive_texture.is_some()
            || self.transmission_texture.is_some()
    }

    /// Does any texture read TEXCOORD_1?
    pub fn uses_second_uv_set(&self) -> bool {
        [
            self.base_color_texture,
            self.metallic_roughness_texture,
            self.normal_texture,
            self.emissive_texture,
            self.transmission_texture,
        ]
        .iter()
        .flatten()
        .any(|t| t.uv.set == 1)
    }

    /// Resolves the parameters at a surface point with TEXCOORD sets `uvs`.
    #[inline(always)]
    pub fn evaluate(&self, uvs: &[Vec2; 2], textures: &[Texture]) -> MaterialSample {
        let mut base = self.base_color;
        if let Some(t) = self.base_color_texture {
            base *= t.sample(uvs, textures);
        }
        let (mut metallic, mut roughness) = (self.metallic, self.roughness);
        if let Some(t) = self.metallic_roughness_texture {
            let mr = t.sample(uvs, textures);
            roughness *= mr.y;
            metallic *= mr.z;
        }
        let mut transmission = self.transmission;
        if let Some(t) = self.transmission_texture {
            transmission *= t.sample(uvs, textures).x;
        }
        MaterialSample {
            base_color: base.truncate().clamp(Vec3::ZERO, Vec3::ONE),
            metallic: metallic.clamp(0.0, 1.0),
            roughness: roughness.clamp(0.0, 1.0),
            specular_factor: self.specular_factor,
            specular_color: self.specular_color,
            transmission: transmission.clamp(0.0, 1.0),
            ior: self.ior,
            thin_walled: self.volume.is_none(),
        }
    }

    /// Emitted radiance at TEXCOORD sets `uvs` (front face; the caller handles sidedness).
    #[inline]
    pub fn emission(&self, uvs: &[Vec2; 2], textures: &[Texture]) -> Vec3 {
        match self.emissive_texture {
            Some(t) => self.emissive * t.sample(uvs, textures).truncate(),
            None => self.emissive,
        }
    }

    /// Mean emitted radiance over the texture (for light power estimates).
    pub fn average_emission(&self, textures: &[Texture]) -> Vec3 {
        match self.emissive_texture {
            Some(t) => self.emissive * textures[t.index as usize].average.truncate(),
            None => self.emissive,
        }
    }

    /// Alpha at TEXCOORD sets `uvs` (only looked up for masked and blended materials).
    #[inline]
    pub fn alpha(&self, uvs: &[Vec2; 2], textures: &[Texture]) -> f32 {
        match self.base_color_texture {
            Some(t) => self.base_color.w * t.sample(uvs, textures).w,
            None => self.base_color.w,
        }
    }
}
