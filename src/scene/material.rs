//! Materials as the glTF 2.0 metallic-roughness model defines them (spec Appendix B), with the
//! extensions lodestar supports. Textures are optional: a constant material never does a lookup.

use super::texture::Texture;
use glam::{Vec2, Vec3, Vec4};

/// A reference to a texture of the scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TextureRef(pub u32);

/// How the alpha channel is used (glTF `alphaMode`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AlphaMode {
    Opaque,
    /// Cut-out: fragments with alpha below the cutoff are not there at all.
    Mask(f32),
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
    /// KHR_materials_ior (1.5 by default).
    pub ior: f32,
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
            ior: 1.5,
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
    }

    /// Resolves the parameters at texture coordinate `uv`.
    #[inline]
    pub fn evaluate(&self, uv: Vec2, textures: &[Texture]) -> MaterialSample {
        let mut base = self.base_color;
        if let Some(t) = self.base_color_texture {
            base *= textures[t.0 as usize].sample(uv);
        }
        let (mut metallic, mut roughness) = (self.metallic, self.roughness);
        if let Some(t) = self.metallic_roughness_texture {
            let mr = textures[t.0 as usize].sample(uv);
            roughness *= mr.y;
            metallic *= mr.z;
        }
        MaterialSample {
            base_color: base.truncate().clamp(Vec3::ZERO, Vec3::ONE),
            metallic: metallic.clamp(0.0, 1.0),
            roughness: roughness.clamp(0.0, 1.0),
            specular_factor: self.specular_factor,
            specular_color: self.specular_color,
            transmission: self.transmission,
            ior: self.ior,
        }
    }

    /// Emitted radiance at `uv` (front face; the caller handles sidedness).
    #[inline]
    pub fn emission(&self, uv: Vec2, textures: &[Texture]) -> Vec3 {
        match self.emissive_texture {
            Some(t) => self.emissive * textures[t.0 as usize].sample(uv).truncate(),
            None => self.emissive,
        }
    }

    /// Mean emitted radiance over the texture (for light power estimates).
    pub fn average_emission(&self, textures: &[Texture]) -> Vec3 {
        match self.emissive_texture {
            Some(t) => self.emissive * textures[t.0 as usize].average.truncate(),
            None => self.emissive,
        }
    }

    /// Alpha at `uv` (only looked up for masked materials).
    #[inline]
    pub fn alpha(&self, uv: Vec2, textures: &[Texture]) -> f32 {
        match self.base_color_texture {
            Some(t) => self.base_color.w * textures[t.0 as usize].sample(uv).w,
            None => self.base_color.w,
        }
    }
}
