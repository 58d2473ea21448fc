//! Scattering: the glTF 2.0 metallic-roughness BSDF (spec Appendix B) with its transmission,
//! IOR and specular extensions. The interface follows Mitsuba 3 (`eval`, `pdf`, `sample`),
//! everything in world space at the call, in the local shading frame inside.

pub mod albedo;
pub mod microfacet;
pub mod pbr;

pub use pbr::Bsdf;

use glam::Vec3;

/// Which lobe produced a sample (for the path's bookkeeping and `--debug-pixel` traces).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lobe {
    Diffuse,
    GlossyReflection,
    SpecularReflection,
    GlossyTransmission,
    SpecularTransmission,
    /// Index-matched interface: the ray continues unchanged.
    PassThrough,
}

impl Lobe {
    /// A delta lobe cannot be hit by light sampling and takes no part in MIS.
    pub fn is_delta(self) -> bool {
        matches!(
            self,
            Lobe::SpecularReflection | Lobe::SpecularTransmission | Lobe::PassThrough
        )
    }
}

/// A sampled direction.
#[derive(Clone, Copy, Debug)]
pub struct BsdfSample {
    /// Incident direction, world space, pointing away from the surface.
    pub wi: Vec3,
    /// f · |cos θi| / pdf: the factor the path throughput is multiplied by.
    pub weight: Vec3,
    /// Solid-angle density of the sample (for delta lobes: the lobe's selection probability).
    pub pdf: f32,
    pub lobe: Lobe,
}
