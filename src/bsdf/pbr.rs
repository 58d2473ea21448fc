//! The glTF metallic-roughness BSDF (glTF 2.0 spec, Appendix B):
//!
//! ```text
//! f = (1 − metallic) · [ (1 − t) · mix(diffuse, specular, F_dielectric) + t · glass ]
//!     + metallic · specular · F_schlick(baseColor)
//! ```
//! except that the diffuse base under the dielectric specular layer is weighted by albedo
//! scaling, `(1 − E(μo)) (1 − E(μi)) / (1 − E_avg)` ([`super::albedo`]), instead of the spec's
//! `1 − F(v·h)`: the spec's mix is not energy conserving (a smooth plastic reflected up to 1.6×
//! the light it received at grazing incidence); this one is, and stays reciprocal.
//! with the GGX specular lobe `D · G2 / (4 |n·l| |n·v|)` (height-correlated Smith), Schlick
//! Fresnel with KHR_materials_specular's F0/F90, and — for KHR_materials_transmission — a rough
//! or smooth dielectric interface (Walter et al. 2007, "Microfacet Models for Refraction through
//! Rough Surfaces") with exact Fresnel, tinted by the base colour at every crossing (as the
//! extension's BTDF reads; Blender's importer instead tints by √base per crossing, so a closed
//! object is tinted by base once). The interface is one of two kinds:
//!
//! - thin-walled (the extension's default, when KHR_materials_volume is absent or its
//!   thickness is 0): a sheet whose two refractions cancel, so light passes once, unbent, with
//!   no 1/η² radiance scaling: smooth, straight through with weight (1 − F)·base; rough, the
//!   GGX reflection lobe mirrored through the sheet, weighted (1 − F)·base;
//! - solid (KHR_materials_volume with thickness > 0): a refracting boundary of a medium, with
//!   the 1/η² scaling of radiance entering it; the medium's attenuation is the integrator's.
//!
//! Sampling picks a lobe in proportion to its estimated albedo at the outgoing direction and
//! evaluates the one-sample mixture pdf over all non-delta lobes, so weights stay low-variance.
//! Reflection versus transmission is decided by the geometric normal, and a direction the
//! shading frame and the geometry disagree about carries nothing (no light leaks).

use super::albedo::SpecularAlbedo;
use super::microfacet::{Ggx, fresnel_dielectric, reflect, refract, schlick};
use super::{BsdfSample, Lobe};
use crate::color::luminance;
use crate::sampling::warp::{Frame, square_to_cosine_hemisphere};
use crate::scene::MaterialSample;
use glam::{Vec2, Vec3};
use std::f32::consts::FRAC_1_PI;

/// The BSDF at one shading point.
#[derive(Clone, Copy, Debug)]
pub struct Bsdf {
    pub frame: Frame,
    /// Geometric normal, world space (orientation as the integrator set it).
    pub ng: Vec3,
    /// Diffuse albedo, already scaled by (1 − metallic)(1 − transmission).
    diffuse: Vec3,
    /// Weight of the dielectric specular layer: (1 − metallic)(1 − transmission).
    dielectric: f32,
    f0: Vec3,
    f90: f32,
    metallic: f32,
    metal_f0: Vec3,
    ggx: Ggx,
    /// (1 − metallic) · transmission.
    glass: f32,
    eta: f32,
    tint: Vec3,
    /// Thin-walled transmission (no refraction) rather than a solid interface.
    thin: bool,
    /// The diffuse lobe's own shading normal (world space) when it differs from the frame's:
    /// the frame's normal is bent for the specular lobes only (see `set_diffuse_normal`).
    diffuse_normal: Option<Vec3>,
    /// Lobe selection probabilities: diffuse, specular, glass.
    p: [f32; 3],
    /// Energy-conserving layering of the diffuse base under the specular layer (only when
    /// both are present): the layer's albedo terms and 1 / (1 − E_avg) per channel.
    layer: Option<(SpecularAlbedo, Vec3)>,
}

/// `1 − E(μ)` of a specular layer with Schlick terms `f0`, `f90` (1 without a layer).
#[inline]
fn layer_transmittance(
    layer: &Option<(SpecularAlbedo, Vec3)>,
    f0: Vec3,
    f90: f32,
    mu: f32,
) -> Vec3 {
    match layer {
        Some((s, _)) => {
            let [a, b] = s.terms(mu);
            (Vec3::ONE - (f0 * a + Vec3::splat(f90 * b))).max(Vec3::ZERO)
        }
        None => Vec3::ONE,
    }
}

#[inline]
fn mirror_z(v: Vec3) -> Vec3 {
    Vec3::new(v.x, v.y, -v.z)
}

impl Bsdf {
    /// Builds the BSDF for material parameters `m` in shading frame `frame`, with geometric
    /// normal `ng`, for light leaving towards `wo` (world space).
    #[inline(always)]
    pub fn new(m: &MaterialSample, frame: Frame, ng: Vec3, wo_world: Vec3) -> Self {
        // Every field is computed first and the struct built once, as the last expression: a
        // struct built and then patched was copied (a 200-byte memcpy per vertex, 3% of a
        // plain render of indirect_room).
        let metallic = m.metallic;
        let t = m.transmission;
        let dielectric = (1.0 - metallic) * (1.0 - t);
        let ior_f0 = ((m.ior - 1.0) / (m.ior + 1.0)).powi(2);
        let f0 = (Vec3::splat(ior_f0) * m.specular_color).min(Vec3::ONE) * m.specular_factor;
        let f90 = m.specular_factor.min(1.0);
        let diffuse = m.base_color * dielectric;
        let ggx = Ggx::from_roughness(m.roughness);
        let glass = (1.0 - metallic) * t;
        let layer = (diffuse != Vec3::ZERO && (f90 > 0.0 || f0 != Vec3::ZERO)).then(|| {
            let s = SpecularAlbedo::new(ggx.alpha);
            let one_minus_avg = Vec3::ONE - (f0 * s.avg[0] + Vec3::splat(f90 * s.avg[1]));
            let inv = one_minus_avg.map(|x| if x > 1e-4 { 1.0 / x } else { 0.0 });
            (s, inv)
        });
        let cos = frame.to_local(wo_world).z.abs();
        let fd = schlick(f0, Vec3::splat(f90), cos);
        let fm = schlick(m.base_color, Vec3::ONE, cos);
        let w_diffuse = luminance(diffuse * layer_transmittance(&layer, f0, f90, cos)).max(0.0);
        // The Fresnel terms at other half-vectors exceed those at the normal (black metal is 0
        // at normal incidence, yet reflects at grazing half-vectors): a small floor keeps any
        // present specular lobe selectable, so BSDF sampling covers its whole support.
        let w_spec = luminance(dielectric * fd + metallic * fm).max(0.0)
            + 1e-3 * (dielectric * f90 + metallic);
        let w_glass = glass * luminance(m.base_color).max(0.05);
        let sum = w_diffuse + w_spec + w_glass;
        let p = if sum > 0.0 && sum.is_finite() {
            [w_diffuse / sum, w_spec / sum, w_glass / sum]
        } else {
            [0.0; 3]
        };
        Self {
            frame,
            ng,
            diffuse,
            dielectric,
            f0,
            f90,
            metallic,
            metal_f0: m.base_color,
            ggx,
            glass,
            eta: m.ior,
            tint: m.base_color,
            thin: m.thin_walled,
            diffuse_normal: None,
            p,
            layer,
        }
    }

    /// Gives the diffuse lobe its own shading normal `n` (unit, world space, on `wo`'s side),
    /// where the frame's normal was bent so that the view's mirror reflection leaves the
    /// surface: the bend is for the specular lobes, whose reflection it keeps valid, while the
    /// diffuse lobe keeps the normal the mesh or normal map gives it (as Cycles' Principled
    /// BSDF does). Without this, strongly normal-mapped rims of glossy materials came out
    /// 20–29% brighter than Cycles renders them.
    #[inline]
    pub fn set_diffuse_normal(&mut self, n: Vec3) {
        if n != self.frame.n {
            self.diffuse_normal = Some(n);
        }
    }

    /// Is every lobe a delta (no point in light sampling)?
    pub fn is_delta_only(&self) -> bool {
        self.p[0] == 0.0
            && (self.p[1] == 0.0 || self.ggx.is_delta())
            && (self.p[2] == 0.0 || self.ggx.is_delta())
    }

    /// Can a sample come from a delta lobe (smooth specular layer or smooth glass)?
    pub fn has_delta_lobe(&self) -> bool {
        self.ggx.is_delta() && (self.p[1] > 0.0 || self.p[2] > 0.0)
    }

    /// Does light pass through (a glass share)? Then both hemispheres matter.
    pub fn transmits(&self) -> bool {
        self.p[2] > 0.0
    }

    /// Probability of choosing the diffuse lobe (0 for pure metals and glass).
    pub fn diffuse_probability(&self) -> f32 {
        self.p[0]
    }

    /// GGX roughness α of the specular lobes (for learners: how glossy the vertex is).
    pub fn alpha(&self) -> f32 {
        self.ggx.alpha
    }

    /// Does this BSDF scatter at all?
    pub fn is_black(&self) -> bool {
        self.p == [0.0; 3]
    }

    /// An albedo estimate for the `albedo` AOV.
    pub fn albedo(&self) -> Vec3 {
        self.diffuse
            + self.dielectric * self.f0
            + self.metallic * self.metal_f0
            + self.glass * self.tint
    }

    /// The share of light at cosine `mu` that passes the specular layer to the diffuse base
    /// and back, `1 − E(μ)` (times `1 / (1 − E_avg)` once per pair; see [`super::albedo`]).
    #[inline]
    fn diffuse_transmittance(&self, mu: f32) -> Vec3 {
        layer_transmittance(&self.layer, self.f0, self.f90, mu)
    }

    /// Opaque part (diffuse + specular reflection) with `wo` on the +Z side; the specular lobe
    /// needs `wi` there too, the diffuse lobe a positive `cos_d`, the cosine of `wi` to its own
    /// normal (`None`: the frame's, `wi.z`).
    #[inline]
    fn eval_opaque(&self, wo: Vec3, wi: Vec3, cos_d: Option<f32>) -> (Vec3, f32, f32) {
        let cd = cos_d.unwrap_or(wi.z);
        if wo.z <= 0.0 || (wi.z <= 0.0 && cd <= 0.0) {
            return (Vec3::ZERO, 0.0, 0.0);
        }
        if wi.z <= 0.0 {
            // Only the diffuse lobe sees this direction.
            let layer = match &self.layer {
                Some((_, inv_avg)) => {
                    self.diffuse_transmittance(wo.z) * self.diffuse_transmittance(cd) * *inv_avg
                }
                None => Vec3::ONE,
            };
            return (self.diffuse * layer * (FRAC_1_PI * cd), cd * FRAC_1_PI, 0.0);
        }
        let h = (wo + wi).normalize_or_zero();
        if h == Vec3::ZERO {
            return (Vec3::ZERO, 0.0, 0.0);
        }
        let voh = wo.dot(h).max(0.0);
        let fd = schlick(self.f0, Vec3::splat(self.f90), voh);
        // The diffuse base under the specular layer, energy-conserving and reciprocal:
        // ρ (1 − E(μo)) (1 − E(μi)) / (1 − E_avg) / π, instead of the spec's ρ (1 − F(v·h)) / π,
        // which gains energy at grazing angles (up to 60% at μo = 1e-4).
        let cd = cd.max(0.0);
        let layer = match &self.layer {
            Some((_, inv_avg)) => {
                self.diffuse_transmittance(wo.z) * self.diffuse_transmittance(cd) * *inv_avg
            }
            None => Vec3::ONE,
        };
        let mut value = self.diffuse * layer * (FRAC_1_PI * cd);
        let pdf_d = cd * FRAC_1_PI;
        let mut pdf_s = 0.0;
        if !self.ggx.is_delta() && self.p[1] > 0.0 {
            let fm = schlick(self.metal_f0, Vec3::ONE, voh);
            let spec = self.ggx.d(h) * self.ggx.g2(wo, wi) / (4.0 * wo.z);
            value += (self.dielectric * fd + self.metallic * fm) * spec;
            pdf_s = self.ggx.pdf_visible_normal(wo, h) / (4.0 * voh.max(1e-8));
        }
        (value, pdf_d, pdf_s)
    }

    /// Rough glass: (f · |cos θi|, pdf). Directions in the local frame, any sides.
    #[inline]
    fn eval_glass(&self, wo: Vec3, wi: Vec3) -> (Vec3, f32) {
        if self.ggx.is_delta() || self.glass <= 0.0 || (self.eta - 1.0).abs() < 1e-3 {
            return (Vec3::ZERO, 0.0);
        }
        let (cos_o, cos_i) = (wo.z, wi.z);
        if cos_o == 0.0 || cos_i == 0.0 {
            return (Vec3::ZERO, 0.0);
        }
        let reflect = cos_o * cos_i > 0.0;
        if self.thin {
            // The reflection lobe, for transmission evaluated at wi mirrored back through the
            // sheet: f_t(wo, wi) = (1 − F) D G2 / (4 |cos θo| |cos θi|) · base.
            let (o, i) = if cos_o < 0.0 {
                (mirror_z(wo), mirror_z(wi))
            } else {
                (wo, wi)
            };
            let i = if reflect { i } else { mirror_z(i) };
            let wm = (o + i).normalize_or_zero();
            if wm.z <= 0.0 || wm.dot(o) <= 0.0 {
                return (Vec3::ZERO, 0.0);
            }
            let f = fresnel_dielectric(o.dot(wm), self.eta);
            let d = self.ggx.d(wm);
            let g = self.ggx.g2(o, i);
            let vis = self.ggx.g1(o) * d / (4.0 * o.z);
            let share = if reflect { f } else { 1.0 - f };
            let value = d * g * share / (4.0 * o.z);
            let tint = if reflect { Vec3::ONE } else { self.tint };
            return (tint * value, vis * share);
        }
        let etap = if reflect {
            1.0
        } else if cos_o > 0.0 {
            self.eta
        } else {
            1.0 / self.eta
        };
        let mut wm = wi * etap + wo;
        if wm.length_squared() < 1e-16 {
            return (Vec3::ZERO, 0.0);
        }
        wm = wm.normalize();
        if wm.z < 0.0 {
            wm = -wm;
        }
        if wm.dot(wi) * cos_i < 0.0 || wm.dot(wo) * cos_o < 0.0 {
            return (Vec3::ZERO, 0.0);
        }
        let f = fresnel_dielectric(wo.dot(wm), self.eta);
        let d = self.ggx.d(wm);
        let g = self.ggx.g2(wo, wi);
        let vis = self.ggx.g1(wo) * wo.dot(wm).abs() * d / cos_o.abs();
        if reflect {
            let value = Vec3::splat(d * g * f / (4.0 * cos_o.abs()));
            let pdf = vis / (4.0 * wo.dot(wm).abs()) * f;
            (value, pdf)
        } else {
            let denom = (wi.dot(wm) + wo.dot(wm) / etap).powi(2);
            if denom <= 0.0 {
                return (Vec3::ZERO, 0.0);
            }
            let ft = (1.0 - f) * d * g * (wi.dot(wm) * wo.dot(wm)).abs()
                / (cos_o.abs() * denom)
                / (etap * etap);
            let pdf = vis * wi.dot(wm).abs() / denom * (1.0 - f);
            (self.tint * ft, pdf)
        }
    }

    /// f(wo, wi) · |cos θi|, world-space directions.
    #[inline]
    pub fn eval(&self, wo_world: Vec3, wi_world: Vec3) -> Vec3 {
        self.eval_pdf(wo_world, wi_world).0
    }

    /// Solid-angle density of [`Self::sample`] producing `wi`.
    #[inline]
    pub fn pdf(&self, wo_world: Vec3, wi_world: Vec3) -> f32 {
        self.eval_pdf(wo_world, wi_world).1
    }

    /// Both at once (they share most of the work).
    #[inline]
    pub fn eval_pdf(&self, wo_world: Vec3, wi_world: Vec3) -> (Vec3, f32) {
        let geo_reflect = wo_world.dot(self.ng) * wi_world.dot(self.ng) > 0.0;
        let wo = self.frame.to_local(wo_world);
        let wi = self.frame.to_local(wi_world);
        let shading_reflect = wo.z * wi.z > 0.0;
        // The diffuse lobe's cosines to its own normal, when it has one.
        let diffuse_cos = self
            .diffuse_normal
            .map(|n| (wo_world.dot(n), wi_world.dot(n)));
        let diffuse_reflect = diffuse_cos.map_or(shading_reflect, |(o, i)| o * i > 0.0);
        if geo_reflect != shading_reflect && !(geo_reflect && diffuse_reflect) {
            return (Vec3::ZERO, 0.0);
        }
        let mut value = Vec3::ZERO;
        let mut pdf = 0.0;
        if geo_reflect && self.p[0] + self.p[1] > 0.0 {
            let (o, i) = if wo.z < 0.0 {
                (mirror_z(wo), mirror_z(wi))
            } else {
                (wo, wi)
            };
            let cos_d = diffuse_cos.map(|(_, i)| if diffuse_reflect { i.abs() } else { 0.0 });
            let (v, pd, ps) = self.eval_opaque(o, i, cos_d);
            value += v;
            pdf += self.p[0] * pd + self.p[1] * ps;
        }
        if self.p[2] > 0.0 && geo_reflect == shading_reflect {
            let (v, pg) = self.eval_glass(wo, wi);
            value += self.glass * v;
            pdf += self.p[2] * pg;
        }
        (value, pdf)
    }

    /// Samples an incident direction from `u_lobe` (lobe choice) and `u` (direction).
    pub fn sample(&self, wo_world: Vec3, u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        let wo = self.frame.to_local(wo_world);
        if wo.z == 0.0 || self.is_black() {
            return None;
        }
        let flip = wo.z < 0.0;
        let wo_up = if flip { mirror_z(wo) } else { wo };
        let [pd, ps, _] = self.p;
        let (wi, delta) = if u_lobe < pd {
            let wi = square_to_cosine_hemisphere(u);
            match self.diffuse_normal {
                None => (if flip { mirror_z(wi) } else { wi }, None),
                Some(n) => {
                    let mut w = Frame::from_normal(n).to_world(wi);
                    if wo_world.dot(n) < 0.0 {
                        w -= 2.0 * w.dot(n) * n;
                    }
                    (self.frame.to_local(w), None)
                }
            }
        } else if u_lobe < pd + ps {
            if self.ggx.is_delta() {
                let wi = mirror_z(-wo); // (−x, −y, z)
                let fd = schlick(self.f0, Vec3::splat(self.f90), wo_up.z);
                let fm = schlick(self.metal_f0, Vec3::ONE, wo_up.z);
                let w = (self.dielectric * fd + self.metallic * fm) / ps;
                (wi, Some((w, ps, Lobe::SpecularReflection)))
            } else {
                let m = self.ggx.sample_visible_normal(wo_up, u);
                let wi = reflect(wo_up, m);
                if wi.z <= 0.0 {
                    return None;
                }
                (if flip { mirror_z(wi) } else { wi }, None)
            }
        } else {
            let pg = self.p[2];
            let uc = ((u_lobe - pd - ps) / pg).clamp(0.0, 1.0);
            // Delta weights are value / probability, the value carrying the glass share.
            let share = self.glass / pg;
            if (self.eta - 1.0).abs() < 1e-3 {
                (-wo, Some((self.tint * share, pg, Lobe::PassThrough)))
            } else if self.thin && self.ggx.is_delta() {
                // A smooth sheet: mirror reflection or straight through, no 1/η².
                let f = fresnel_dielectric(wo.z.abs(), self.eta);
                if uc < f {
                    (
                        mirror_z(-wo),
                        Some((Vec3::splat(share), pg * f, Lobe::SpecularReflection)),
                    )
                } else {
                    (
                        -wo,
                        Some((
                            self.tint * share,
                            pg * (1.0 - f),
                            Lobe::SpecularTransmission,
                        )),
                    )
                }
            } else if self.thin {
                let wo_out = if flip { -wo } else { wo };
                let m = self.ggx.sample_visible_normal(wo_out, u);
                let wm = if flip { -m } else { m };
                let f = fresnel_dielectric(wo.dot(wm).abs(), self.eta);
                let wi = reflect(wo, wm);
                if wi.z * wo.z <= 0.0 {
                    return None;
                }
                (if uc < f { wi } else { mirror_z(wi) }, None)
            } else if self.ggx.is_delta() {
                let f = fresnel_dielectric(wo.z, self.eta);
                if uc < f {
                    (
                        mirror_z(-wo),
                        Some((Vec3::splat(share), pg * f, Lobe::SpecularReflection)),
                    )
                } else {
                    let (n, etap) = if wo.z > 0.0 {
                        (Vec3::Z, self.eta)
                    } else {
                        (Vec3::NEG_Z, 1.0 / self.eta)
                    };
                    let wi = refract(wo, n, etap)?;
                    (
                        wi,
                        Some((
                            self.tint * share / (etap * etap),
                            pg * (1.0 - f),
                            Lobe::SpecularTransmission,
                        )),
                    )
                }
            } else {
                // Visible normals as seen from wo, flipped to the outside hemisphere and back.
                let wo_out = if flip { -wo } else { wo };
                let m = self.ggx.sample_visible_normal(wo_out, u);
                let wm = if flip { -m } else { m }; // on wo's side
                let f =
                    fresnel_dielectric(wo.dot(wm), if flip { 1.0 / self.eta } else { self.eta });
                if uc < f {
                    let wi = reflect(wo, wm);
                    if wi.z * wo.z <= 0.0 {
                        return None; // reflected below the macro-surface: no such path
                    }
                    (wi, None)
                } else {
                    let etap = if flip { 1.0 / self.eta } else { self.eta };
                    let wi = refract(wo, wm, etap)?;
                    if wi.z * wo.z >= 0.0 {
                        return None;
                    }
                    (wi, None)
                }
            }
        };
        let wi_world = self.frame.to_world(wi);
        if let Some((weight, pdf, lobe)) = delta {
            // Delta lobes must still respect the geometric side they belong to.
            let geo_reflect = wo_world.dot(self.ng) * wi_world.dot(self.ng) > 0.0;
            let wants_reflect = lobe == Lobe::SpecularReflection;
            if lobe != Lobe::PassThrough && geo_reflect != wants_reflect {
                return None;
            }
            return Some(BsdfSample {
                wi: wi_world,
                weight,
                pdf,
                lobe,
            });
        }
        let (value, pdf) = self.eval_pdf(wo_world, wi_world);
        if !(pdf > 0.0) || !value.is_finite() {
            return None;
        }
        let lobe = if u_lobe < pd {
            Lobe::Diffuse
        } else if wo.z * wi.z < 0.0 {
            Lobe::GlossyTransmission
        } else {
            Lobe::GlossyReflection
        };
        Some(BsdfSample {
            wi: wi_world,
            weight: value / pdf,
            pdf,
            lobe,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::SampleStream;
    use crate::sampling::chi2::chi2_test_sphere;

    fn material(
        base: Vec3,
        metallic: f32,
        roughness: f32,
        spec: f32,
        transmission: f32,
        ior: f32,
    ) -> MaterialSample {
        MaterialSample {
            base_color: base,
            metallic,
            roughness,
            specular_factor: spec,
            specular_color: Vec3::ONE,
            transmission,
            ior,
            thin_walled: false,
        }
    }

    fn thin(m: MaterialSample) -> MaterialSample {
        MaterialSample {
            thin_walled: true,
            ..m
        }
    }

    fn cases() -> Vec<(&'static str, MaterialSample)> {
        vec![
            (
                "lambert",
                material(Vec3::splat(0.8), 0.0, 1.0, 0.0, 0.0, 1.5),
            ),
            (
                "plastic",
                material(Vec3::new(0.8, 0.2, 0.1), 0.0, 0.3, 1.0, 0.0, 1.5),
            ),
            (
                "metal rough",
                material(Vec3::new(0.9, 0.6, 0.3), 1.0, 0.5, 1.0, 0.0, 1.5),
            ),
            (
                "metal glossy",
                material(Vec3::new(0.9, 0.9, 0.9), 1.0, 0.15, 1.0, 0.0, 1.5),
            ),
            (
                "half metal",
                material(Vec3::new(0.5, 0.7, 0.9), 0.5, 0.4, 1.0, 0.0, 1.5),
            ),
            ("rough glass", material(Vec3::ONE, 0.0, 0.4, 1.0, 1.0, 1.5)),
            (
                "rough glass half",
                material(Vec3::splat(0.9), 0.0, 0.6, 1.0, 0.5, 1.33),
            ),
            (
                "rough thin sheet",
                thin(material(Vec3::new(0.9, 0.7, 0.5), 0.0, 0.4, 1.0, 1.0, 1.5)),
            ),
            (
                "rough thin sheet half",
                thin(material(Vec3::splat(0.8), 0.0, 0.7, 1.0, 0.5, 1.33)),
            ),
        ]
    }

    /// Chi-square test of `b`'s sampling from `wo` against its `pdf` (400k samples, 64 × 128
    /// cells); the lobe choice takes its own stream (`lobe_key`), and every sample must be
    /// finite with a positive pdf.
    fn bsdf_chi2(
        b: &Bsdf,
        wo: Vec3,
        lobe_key: u64,
        seed: u64,
        n_tests: usize,
    ) -> crate::sampling::chi2::Chi2Result {
        let counter = std::cell::Cell::new(0u32);
        chi2_test_sphere(
            |u| {
                let c = counter.get();
                counter.set(c + 1);
                let ul = SampleStream::new(lobe_key, c, 1).next_1d();
                let smp = b.sample(wo, ul, u)?;
                assert!(
                    smp.weight.is_finite() && smp.pdf.is_finite() && smp.pdf > 0.0,
                    "wo {wo}: {smp:?}"
                );
                Some(smp.wi)
            },
            |wi| b.pdf(wo, wi),
            400_000,
            64,
            128,
            seed,
            0.01,
            n_tests,
        )
    }

    const WOS: [Vec3; 3] = [
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(0.7, 0.2, 0.4),
        Vec3::new(-0.3, 0.4, -0.6),
    ];

    #[test]
    fn chi2_every_lobe_and_whole_bsdf() {
        let frame = Frame::from_normal(Vec3::Z);
        let cs = cases();
        let n_tests = cs.len() * WOS.len();
        let mut k = 0;
        for (name, m) in &cs {
            for wo in WOS {
                let wo = wo.normalize();
                let opaque = m.transmission == 0.0;
                if opaque && wo.z < 0.0 {
                    continue;
                }
                let ng = Vec3::Z;
                let b = Bsdf::new(m, frame, ng, wo);
                let r = bsdf_chi2(&b, wo, k as u64, k as u64 + 100, n_tests);
                assert!(r.passed, "{name}, wo = {wo}: {}", r.message);
                k += 1;
            }
        }
    }

    /// A diffuse lobe with its own (unbent) normal, tilted from the specular frame's: its
    /// sampling still matches the mixture pdf, and it sees directions below the specular
    /// normal but above its own (issue 16).
    #[test]
    fn chi2_with_a_separate_diffuse_normal() {
        let frame = Frame::from_normal(Vec3::Z);
        let n_d = Vec3::new(0.6, 0.0, 0.8);
        let cases = [
            material(Vec3::new(0.8, 0.3, 0.2), 0.0, 0.3, 1.0, 0.0, 1.5),
            material(Vec3::splat(0.7), 0.0, 0.9, 1.0, 0.0, 1.5),
            material(Vec3::splat(0.5), 0.4, 0.6, 1.0, 0.0, 1.5),
        ];
        let wos = [Vec3::new(0.0, 0.0, 1.0), Vec3::new(-0.5, 0.3, 0.7)];
        let n_tests = cases.len() * wos.len();
        let mut k = 0;
        for m in &cases {
            for wo in wos {
                let wo = wo.normalize();
                let mut b = Bsdf::new(m, frame, Vec3::Z, wo);
                b.set_diffuse_normal(n_d);
                let r = bsdf_chi2(&b, wo, 700 + k, 800 + k, n_tests);
                assert!(r.passed, "{m:?}, wo = {wo}: {}", r.message);
                k += 1;
            }
        }
        // Below the specular normal, above the diffuse one (and above the geometry): diffuse
        // light only, ρ (1 − E(μo)) (1 − E(μi)) / (1 − E_avg) cos_d / π > 0.
        let mut b = Bsdf::new(&cases[0], frame, Vec3::new(0.6, 0.0, 0.8), Vec3::Z);
        b.set_diffuse_normal(n_d);
        let wi = Vec3::new(0.9, 0.0, -0.1).normalize();
        assert!(b.eval(Vec3::Z, wi).x > 0.0 && b.pdf(Vec3::Z, wi) > 0.0);
        let mut same = Bsdf::new(&cases[0], frame, Vec3::Z, Vec3::Z);
        same.set_diffuse_normal(Vec3::Z);
        assert_eq!(same.diffuse_normal, None);
    }

    /// Issue 3's microfacet extremes, where sampling is not delta: roughness 1, the lowest
    /// roughness whose lobe a 64 × 128 grid still resolves
    /// (0.1, α = 0.01; below that the cell integration, not the pdf, limits the test), black
    /// metal, IOR 2.4 rough glass (total
    /// internal reflection from inside), index-matched rough glass; at normal incidence, at
    /// 1e-3 and within 1e-6 of grazing (from both sides for glass).
    #[test]
    fn chi2_microfacet_extremes() {
        let frame = Frame::from_normal(Vec3::Z);
        let cases = [
            (
                "metal roughness 1",
                material(Vec3::splat(0.9), 1.0, 1.0, 1.0, 0.0, 1.5),
            ),
            (
                "plastic roughness 1",
                material(Vec3::splat(0.5), 0.0, 1.0, 1.0, 0.0, 1.5),
            ),
            (
                "metal roughness 0.1",
                material(Vec3::splat(0.9), 1.0, 0.1, 1.0, 0.0, 1.5),
            ),
            // Black metal still reflects at grazing angles (Schlick towards F90 = 1), and its
            // lobe must stay selectable where its Fresnel is 0 (normal incidence).
            ("black metal", material(Vec3::ZERO, 1.0, 0.3, 1.0, 0.0, 1.5)),
            (
                "rough glass ior 2.4",
                material(Vec3::ONE, 0.0, 0.3, 1.0, 1.0, 2.4),
            ),
            (
                "rough glass ior 1.01",
                material(Vec3::ONE, 0.0, 0.5, 1.0, 1.0, 1.01),
            ),
        ];
        let cosines = [1.0f32, 1e-3, 1e-6, -0.4, -1e-6];
        let n_tests = cases.len() * cosines.len();
        let mut k = 0;
        for (name, m) in &cases {
            for &cos in &cosines {
                if m.transmission == 0.0 && cos < 0.0 {
                    continue;
                }
                let wo = Vec3::new((1.0 - cos * cos).max(0.0).sqrt(), 0.0, cos);
                let b = Bsdf::new(m, frame, Vec3::Z, wo);
                let r = bsdf_chi2(&b, wo, k as u64 + 50, k as u64 + 900, n_tests);
                assert!(r.passed, "{name}, cos {cos}: {}", r.message);
                k += 1;
            }
        }
    }

    #[test]
    fn sample_weight_matches_eval_over_pdf() {
        let frame = Frame::from_normal(Vec3::Z);
        for (name, m) in cases() {
            let wo = Vec3::new(0.3, -0.2, 0.8).normalize();
            let b = Bsdf::new(&m, frame, Vec3::Z, wo);
            for i in 0..2000 {
                let mut s = SampleStream::new(3, i, 0);
                if let Some(smp) = b.sample(wo, s.next_1d(), s.next_2d()) {
                    assert!(!smp.lobe.is_delta());
                    let (v, p) = b.eval_pdf(wo, smp.wi);
                    assert!(
                        (p - smp.pdf).abs() <= 1e-3 * p.max(1e-3),
                        "{name}: pdf {p} vs {}",
                        smp.pdf
                    );
                    let w = v / p;
                    assert!(
                        (w - smp.weight).abs().max_element() <= 1e-3 * w.max_element().max(1.0),
                        "{name}"
                    );
                    assert!(smp.weight.is_finite() && smp.weight.min_element() >= 0.0);
                }
            }
        }
    }

    /// Directional albedo of `b` at `wo` by Monte Carlo over its sampling routine: the mean
    /// sample weight of `n` samples of stream `seed`.
    fn sampled_albedo(b: &Bsdf, wo: Vec3, seed: u64, n: u32) -> Vec3 {
        let mut sum = Vec3::ZERO;
        for i in 0..n {
            let mut s = SampleStream::new(seed, i, 0);
            if let Some(smp) = b.sample(wo, s.next_1d(), s.next_2d()) {
                sum += smp.weight;
            }
        }
        sum / n as f32
    }

    /// Directional albedo by Monte Carlo over the sampling routine: never above 1 (+noise), and
    /// Lambertian albedo exact.
    #[test]
    fn albedo_bounded_and_lambert_exact() {
        let frame = Frame::from_normal(Vec3::Z);
        for (name, m) in cases() {
            for &cos in &[1.0f32, 0.5, 0.1, 1e-3] {
                let wo = Vec3::new((1.0 - cos * cos).sqrt(), 0.0, cos);
                let b = Bsdf::new(&m, frame, Vec3::Z, wo);
                let albedo = sampled_albedo(&b, wo, 8, 20_000);
                // Energy-conserving layering (super::albedo): ≤ 1 at every angle, also for
                // the layered dielectric (the spec's 1 − F(v·h) mix gained up to 15% here).
                let limit = 1.02;
                assert!(
                    albedo.max_element() <= limit,
                    "{name} cos {cos}: albedo {albedo}"
                );
                if name == "lambert" {
                    assert!(
                        (albedo - Vec3::splat(0.8)).abs().max_element() < 1e-3,
                        "{albedo}"
                    );
                }
            }
        }
    }

    /// A white metal just above the delta threshold (roughness 0.010–0.013, α from 10⁻⁴)
    /// reflects everything, like the mirror below it and the glossy metal above it. Before the
    /// microfacet D was formed from the tangential part, D was infinite at its peak there and
    /// most samples were discarded: albedo 0.05–0.44 (issue 16: 4% dark visor of a real asset).
    #[test]
    fn white_metal_just_above_the_delta_threshold_reflects_everything() {
        let frame = Frame::from_normal(Vec3::Z);
        for r in [0.009f32, 0.0101, 0.011, 0.012, 0.013, 0.015] {
            for cos in [1.0f32, 0.8, 0.3] {
                let m = material(Vec3::ONE, 1.0, r, 1.0, 0.0, 1.5);
                let wo = Vec3::new((1.0 - cos * cos).sqrt(), 0.0, cos);
                let b = Bsdf::new(&m, frame, Vec3::Z, wo);
                let albedo = sampled_albedo(&b, wo, 21, 4000).x;
                assert!(
                    (albedo - 1.0).abs() < 2e-3,
                    "roughness {r}, cos {cos}: albedo {albedo}"
                );
            }
        }
    }

    /// A thin-walled sheet (no KHR_materials_volume) lets light straight through, unbent, with
    /// weight (1 − F)·base and no 1/η² (issue 16); a solid interface bends it and scales by
    /// 1/η².
    #[test]
    fn thin_sheet_transmits_one_minus_fresnel_unbent() {
        let frame = Frame::from_normal(Vec3::Z);
        for cos in [1.0f32, 0.5, -0.8] {
            let wo = Vec3::new((1.0 - cos * cos).sqrt(), 0.0, cos);
            let f = fresnel_dielectric(cos.abs(), 1.5);
            for thin_walled in [true, false] {
                let m = MaterialSample {
                    thin_walled,
                    ..material(Vec3::new(1.0, 0.5, 0.25), 0.0, 0.0, 1.0, 1.0, 1.5)
                };
                let b = Bsdf::new(&m, frame, Vec3::Z, wo);
                let n = 20_000;
                let (mut t, mut r) = (Vec3::ZERO, Vec3::ZERO);
                for i in 0..n {
                    let mut s = SampleStream::new(3, i, 0);
                    let smp = b.sample(wo, s.next_1d(), s.next_2d()).unwrap();
                    if smp.lobe == Lobe::SpecularTransmission {
                        if thin_walled {
                            assert!((smp.wi + wo).length() < 1e-6, "bent: {}", smp.wi);
                        } else if cos.abs() < 1.0 {
                            assert!((smp.wi + wo).length() > 1e-2, "not bent");
                        }
                        t += smp.weight;
                    } else {
                        r += smp.weight;
                    }
                }
                let (t, r) = (t / n as f32, r / n as f32);
                let eta2 = if !thin_walled && cos > 0.0 {
                    1.5 * 1.5
                } else if !thin_walled {
                    1.0 / (1.5 * 1.5)
                } else {
                    1.0
                };
                let expect = Vec3::new(1.0, 0.5, 0.25) * (1.0 - f) / eta2;
                if thin_walled || cos > 0.0 {
                    assert!(
                        (t - expect).abs().max_element() < 0.02 * expect.x.max(0.1),
                        "thin {thin_walled} cos {cos}: {t} vs {expect}"
                    );
                    assert!(
                        (r.x - f).abs() < 0.01,
                        "thin {thin_walled} cos {cos}: R {r}"
                    );
                }
            }
        }
    }

    /// The BSDF is linear in `transmission` (and `metallic`): the albedo of a mix equals the
    /// mix of the albedos, for smooth and rough glass. (The glass share was once dropped from
    /// the rough value and from the smooth weights, so half-transmissive materials reflected
    /// up to 1.4× too much.)
    #[test]
    fn partial_transmission_mixes_linearly() {
        let frame = Frame::from_normal(Vec3::Z);
        let albedo = |m: &MaterialSample, cos: f32| {
            let wo = Vec3::new((1.0 - cos * cos).sqrt(), 0.0, cos);
            let b = Bsdf::new(m, frame, Vec3::Z, wo);
            let n = 100_000;
            let mut sum = Vec3::ZERO;
            for i in 0..n {
                let mut s = SampleStream::new(9, i, 0);
                if let Some(smp) = b.sample(wo, s.next_1d(), s.next_2d()) {
                    sum += smp.weight;
                }
            }
            sum / n as f32
        };
        for roughness in [0.0f32, 0.6] {
            for (metallic, t) in [(0.0f32, 0.5f32), (0.3, 0.7)] {
                let mix = material(Vec3::new(0.9, 0.6, 0.3), metallic, roughness, 1.0, t, 1.33);
                let glass = MaterialSample {
                    transmission: 1.0,
                    metallic: 0.0,
                    ..mix
                };
                let opaque = MaterialSample {
                    transmission: 0.0,
                    metallic: 0.0,
                    ..mix
                };
                let metal = MaterialSample {
                    metallic: 1.0,
                    ..mix
                };
                for cos in [0.9f32, 0.2, 0.01] {
                    let expect = (1.0 - metallic)
                        * ((1.0 - t) * albedo(&opaque, cos) + t * albedo(&glass, cos))
                        + metallic * albedo(&metal, cos);
                    let got = albedo(&mix, cos);
                    assert!(
                        (got - expect).abs().max_element() < 0.02,
                        "roughness {roughness} metallic {metallic} t {t} cos {cos}: {got} vs {expect}"
                    );
                }
            }
        }
    }

    /// The albedo scaling conserves energy exactly, not just within 1: a white layered
    /// dielectric (ρ = 1) reflects E(μo) + ρ (1 − E(μo)) = 1 of the light at every angle and
    /// roughness, so a too-dark (or too-bright) diffuse base fails here.
    #[test]
    fn white_layered_dielectric_reflects_everything() {
        let frame = Frame::from_normal(Vec3::Z);
        for roughness in [0.0f32, 0.2, 0.5, 1.0] {
            for ior in [1.2f32, 1.5, 2.4] {
                let m = material(Vec3::ONE, 0.0, roughness, 1.0, 0.0, ior);
                for cos in [1.0f32, 0.5, 0.1, 0.01] {
                    let wo = Vec3::new((1.0 - cos * cos).sqrt(), 0.0, cos);
                    let b = Bsdf::new(&m, frame, Vec3::Z, wo);
                    let n = 40_000;
                    let mut sum = 0.0f64;
                    for i in 0..n {
                        let mut s = SampleStream::new(10, i, 0);
                        if let Some(smp) = b.sample(wo, s.next_1d(), s.next_2d()) {
                            sum += smp.weight.x as f64;
                        }
                    }
                    let albedo = sum / n as f64;
                    // Tabulation (32 × 32, bilinear) and Monte Carlo noise: 2%.
                    assert!(
                        (albedo - 1.0).abs() < 0.02,
                        "roughness {roughness} ior {ior} cos {cos}: albedo {albedo}"
                    );
                }
            }
        }
    }

    #[test]
    fn delta_lobes_are_finite() {
        let frame = Frame::from_normal(Vec3::Z);
        for (r, t, ior) in [
            (0.0f32, 0.0f32, 1.5f32),
            (1e-4, 0.0, 1.5),
            (0.0, 1.0, 1.5),
            (0.0, 1.0, 1.0),
            (0.0, 1.0, 2.4),
        ] {
            let m = material(
                Vec3::splat(0.9),
                if t > 0.0 { 0.0 } else { 1.0 },
                r,
                1.0,
                t,
                ior,
            );
            for &cos in &[1.0f32, 0.3, 1e-6, -0.5, -1e-6] {
                let wo = Vec3::new((1.0 - cos * cos).max(0.0).sqrt(), 0.0, cos);
                let b = Bsdf::new(&m, frame, Vec3::Z, wo);
                for i in 0..200 {
                    let mut s = SampleStream::new(2, i, 0);
                    if let Some(smp) = b.sample(wo, s.next_1d(), s.next_2d()) {
                        assert!(
                            smp.weight.is_finite() && smp.wi.is_finite() && smp.pdf > 0.0,
                            "r {r} t {t} ior {ior} cos {cos}"
                        );
                        assert!(
                            smp.weight.max_element() <= 1.0 + 1e-4 || ior != 1.5,
                            "weight {}",
                            smp.weight
                        );
                    }
                    let e = b.eval(wo, Vec3::new(0.1, 0.2, 0.97).normalize());
                    assert!(e.is_finite());
                }
            }
        }
    }

    #[test]
    fn glass_reciprocity_of_reflection() {
        // The rough reflection part (and the opaque lobes) are reciprocal: f(wo,wi)=f(wi,wo).
        let frame = Frame::from_normal(Vec3::Z);
        let m = material(Vec3::new(0.7, 0.5, 0.3), 0.3, 0.4, 1.0, 0.0, 1.5);
        let a = Vec3::new(0.3, 0.1, 0.9).normalize();
        let c = Vec3::new(-0.5, 0.4, 0.6).normalize();
        let ba = Bsdf::new(&m, frame, Vec3::Z, a);
        let f_ac = ba.eval(a, c) / c.z;
        let f_ca = ba.eval(c, a) / a.z;
        assert!((f_ac - f_ca).abs().max_element() < 1e-5, "{f_ac} {f_ca}");
    }
}
