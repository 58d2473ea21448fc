//! Light sources: emissive triangles (area lights), punctual lights and the environment, each
//! with `sample_li` (a direction towards the light from a receiving point, with its radiance
//! and solid-angle pdf) and `pdf_li` (the same pdf for a direction found by BSDF sampling, for
//! MIS). Which light to sample is the job of a [`sampler::LightSampler`].

pub mod sampler;

use crate::sampling::warp;
use crate::scene::mesh::flags;
use crate::scene::{Environment, PunctualLight, Scene};
use glam::{Vec2, Vec3};
use std::f32::consts::PI;

pub use sampler::{LightSampler, LightSamplerKind};

/// One light.
#[derive(Clone, Debug)]
pub enum Light {
    /// An emissive triangle (index in BVH order).
    Triangle {
        triangle: u32,
        area: f32,
        two_sided: bool,
    },
    Point {
        position: Vec3,
        intensity: Vec3,
    },
    Spot {
        position: Vec3,
        direction: Vec3,
        intensity: Vec3,
        cos_inner: f32,
        cos_outer: f32,
    },
    Directional {
        direction: Vec3,
        irradiance: Vec3,
    },
    Environment,
}

/// A sampled connection to a light.
#[derive(Clone, Copy, Debug)]
pub struct LightSample {
    /// Direction from the receiver towards the light.
    pub wi: Vec3,
    /// Incident radiance (or, for delta lights, the radiance-equivalent `I / d²`).
    pub li: Vec3,
    /// Solid-angle pdf (delta lights: 1). Does not include the light-selection probability.
    pub pdf: f32,
    /// A point on the light for the shadow ray, or `None` for lights at infinity.
    pub point: Option<Vec3>,
    /// A delta light (point, spot, directional): BSDF sampling can never hit it.
    pub delta: bool,
}

/// All lights of a scene plus the mapping from emissive triangles to lights.
pub struct LightSet {
    pub lights: Vec<Light>,
    /// For each triangle (BVH order), its light index, or `u32::MAX`.
    triangle_light: Vec<u32>,
    /// Index of the environment light, if any.
    pub environment: Option<u32>,
    /// Bounding sphere of the scene (for the power of lights at infinity).
    pub scene_radius: f32,
    pub scene_centre: Vec3,
}

/// Spot light angular falloff of the glTF KHR_lights_punctual reference implementation.
#[inline]
fn spot_falloff(cos: f32, cos_inner: f32, cos_outer: f32) -> f32 {
    let scale = 1.0 / (cos_inner - cos_outer).max(1e-3);
    let t = ((cos - cos_outer) * scale).clamp(0.0, 1.0);
    t * t
}

impl LightSet {
    /// Collects the lights of `scene`; triangles must already be in BVH order. Lights with no
    /// power (black emission, zero area, zero intensity) are left out, so selection never
    /// divides by them.
    pub fn build(scene: &Scene) -> Self {
        let mut lights = Vec::new();
        let mut triangle_light = Vec::new();
        let any_emissive = scene.materials.iter().any(|m| m.is_emissive());
        if any_emissive {
            triangle_light = vec![u32::MAX; scene.mesh.triangles.len()];
            for (i, t) in scene.mesh.triangles.iter().enumerate() {
                let m = &scene.materials[t.material as usize];
                if !m.is_emissive() || m.average_emission(&scene.textures).max_element() <= 0.0 {
                    continue;
                }
                let area = scene.mesh.area(i);
                if !(area > 0.0) {
                    continue;
                }
                triangle_light[i] = lights.len() as u32;
                lights.push(Light::Triangle {
                    triangle: i as u32,
                    area,
                    two_sided: m.double_sided,
                });
            }
        }
        for l in &scene.punctual_lights {
            let light = match *l {
                PunctualLight::Point {
                    position,
                    intensity,
                } => Light::Point {
                    position,
                    intensity,
                },
                PunctualLight::Spot {
                    position,
                    direction,
                    intensity,
                    cos_inner,
                    cos_outer,
                } => Light::Spot {
                    position,
                    direction,
                    intensity,
                    cos_inner,
                    cos_outer,
                },
                PunctualLight::Directional {
                    direction,
                    irradiance,
                } => Light::Directional {
                    direction,
                    irradiance,
                },
            };
            lights.push(light);
        }
        let mut environment = None;
        if let Some(env) = &scene.environment
            && !env.is_black()
        {
            environment = Some(lights.len() as u32);
            lights.push(Light::Environment);
        }
        let (lo, hi) = scene.mesh.bounds();
        let scene_centre = 0.5 * (lo + hi);
        let scene_radius = (0.5 * (hi - lo).length()).max(1e-3);
        let mut set = Self {
            lights,
            triangle_light,
            environment,
            scene_radius,
            scene_centre,
        };
        set.drop_powerless(scene);
        set
    }

    fn drop_powerless(&mut self, scene: &Scene) {
        let powers: Vec<f32> = self.lights.iter().map(|l| self.power(l, scene)).collect();
        if powers.iter().all(|&p| p > 0.0) {
            return;
        }
        let old = std::mem::take(&mut self.lights);
        let mut remap = vec![u32::MAX; old.len()];
        for (i, (l, p)) in old.into_iter().zip(powers).enumerate() {
            if p > 0.0 {
                remap[i] = self.lights.len() as u32;
                self.lights.push(l);
            }
        }
        for t in self.triangle_light.iter_mut() {
            if *t != u32::MAX {
                *t = remap[*t as usize];
            }
        }
        self.environment = self
            .environment
            .and_then(|e| (remap[e as usize] != u32::MAX).then_some(remap[e as usize]));
    }

    pub fn len(&self) -> usize {
        self.lights.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lights.is_empty()
    }

    /// The light of an emissive triangle, if it is one.
    #[inline]
    pub fn light_of_triangle(&self, triangle: u32) -> Option<u32> {
        self.triangle_light
            .get(triangle as usize)
            .copied()
            .filter(|&l| l != u32::MAX)
    }

    /// Total emitted power (luminance-weighted watts), the weight of the `power` sampler.
    pub fn power(&self, light: &Light, scene: &Scene) -> f32 {
        use crate::color::luminance;
        let p = match *light {
            Light::Triangle {
                triangle,
                area,
                two_sided,
            } => {
                let m = &scene.materials[scene.mesh.triangles[triangle as usize].material as usize];
                luminance(m.average_emission(&scene.textures))
                    * area
                    * PI
                    * if two_sided { 2.0 } else { 1.0 }
            }
            Light::Point { intensity, .. } => 4.0 * PI * luminance(intensity),
            Light::Spot {
                intensity,
                cos_inner,
                cos_outer,
                ..
            } => 2.0 * PI * luminance(intensity) * (1.0 - 0.5 * (cos_inner + cos_outer)),
            Light::Directional { irradiance, .. } => {
                PI * self.scene_radius * self.scene_radius * luminance(irradiance)
            }
            Light::Environment => {
                let avg = scene
                    .environment
                    .as_ref()
                    .map(|e| e.average())
                    .unwrap_or(Vec3::ZERO);
                4.0 * PI * PI * self.scene_radius * self.scene_radius * luminance(avg)
            }
        };
        if p.is_finite() { p.max(0.0) } else { 0.0 }
    }

    /// Samples a direction towards `light` from receiver `p`.
    #[inline]
    pub fn sample_li(&self, light: &Light, scene: &Scene, p: Vec3, u: Vec2) -> Option<LightSample> {
        match *light {
            Light::Triangle {
                triangle,
                area,
                two_sided,
            } => {
                let t = &scene.mesh.triangles[triangle as usize];
                let [a, b, c] = scene.mesh.vertices(triangle as usize);
                let bary = warp::square_to_triangle(u);
                let q = a * (1.0 - bary.x - bary.y) + b * bary.x + c * bary.y;
                let n = (b - a).cross(c - a).normalize();
                let d = q - p;
                let dist2 = d.length_squared();
                if !(dist2 > 0.0) {
                    return None;
                }
                let wi = d / dist2.sqrt();
                let cos_l = -wi.dot(n);
                let cos_abs = if two_sided { cos_l.abs() } else { cos_l };
                if cos_abs <= 0.0 {
                    return None;
                }
                let m = &scene.materials[t.material as usize];
                let textured = t.flags & (flags::UVS | flags::UVS1) != 0;
                let mut le = if m.emissive_texture.is_some() && textured {
                    m.emission(&scene.mesh.uvs_at(triangle as usize, bary), &scene.textures)
                } else {
                    m.emissive
                };
                // A blended emitter is met by rays with probability α, so what it sends
                // towards a point is α·Le on average: light sampling gives the expectation,
                // and both strategies of MIS estimate the same integral.
                if m.alpha_mode == crate::scene::AlphaMode::Blend {
                    le *= m.alpha(&scene.mesh.uvs_at(triangle as usize, bary), &scene.textures);
                }
                let pdf = dist2 / (cos_abs * area);
                if !pdf.is_finite() {
                    return None;
                }
                Some(LightSample {
                    wi,
                    li: le,
                    pdf,
                    point: Some(q),
                    delta: false,
                })
            }
            Light::Point {
                position,
                intensity,
            } => {
                let d = position - p;
                let dist2 = d.length_squared();
                if !(dist2 > 0.0) {
                    return None;
                }
                Some(LightSample {
                    wi: d / dist2.sqrt(),
                    li: intensity / dist2,
                    pdf: 1.0,
                    point: Some(position),
                    delta: true,
                })
            }
            Light::Spot {
                position,
                direction,
                intensity,
                cos_inner,
                cos_outer,
            } => {
                let d = position - p;
                let dist2 = d.length_squared();
                if !(dist2 > 0.0) {
                    return None;
                }
                let wi = d / dist2.sqrt();
                let falloff = spot_falloff(-wi.dot(direction), cos_inner, cos_outer);
                if falloff <= 0.0 {
                    return None;
                }
                Some(LightSample {
                    wi,
                    li: intensity * falloff / dist2,
                    pdf: 1.0,
                    point: Some(position),
                    delta: true,
                })
            }
            Light::Directional {
                direction,
                irradiance,
            } => Some(LightSample {
                wi: -direction,
                li: irradiance,
                pdf: 1.0,
                point: None,
                delta: true,
            }),
            Light::Environment => match scene.environment.as_ref()? {
                Environment::Constant(c) => {
                    let wi = warp::square_to_uniform_sphere(u);
                    Some(LightSample {
                        wi,
                        li: *c,
                        pdf: warp::UNIFORM_SPHERE_PDF,
                        point: None,
                        delta: false,
                    })
                }
                Environment::Map(m) => {
                    let (wi, li, pdf) = m.sample(u)?;
                    Some(LightSample {
                        wi,
                        li,
                        pdf,
                        point: None,
                        delta: false,
                    })
                }
            },
        }
    }

    /// Solid-angle pdf that [`Self::sample_li`] would have produced the point `q` (normal
    /// `n`) on triangle light `light` from receiver `p`.
    #[inline]
    pub fn pdf_li_triangle(&self, light: &Light, p: Vec3, q: Vec3, n: Vec3) -> f32 {
        match *light {
            Light::Triangle { area, .. } => {
                let d = q - p;
                let dist2 = d.length_squared();
                let cos = (d.dot(n) / dist2.sqrt()).abs();
                if cos <= 0.0 || !(dist2 > 0.0) {
                    0.0
                } else {
                    dist2 / (cos * area)
                }
            }
            _ => 0.0,
        }
    }

    /// Solid-angle pdf of sampling direction `wi` on the environment.
    #[inline]
    pub fn pdf_li_environment(&self, scene: &Scene, wi: Vec3) -> f32 {
        match scene.environment.as_ref() {
            Some(Environment::Constant(_)) => warp::UNIFORM_SPHERE_PDF,
            Some(Environment::Map(m)) => m.pdf(wi),
            None => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::chi2::chi2_test_sphere;
    use crate::scene::{Camera, Material, Mesh, Triangle};
    use glam::Vec4;

    /// One emissive triangle (one- or two-sided) seen from the origin.
    fn triangle_scene(two_sided: bool) -> Scene {
        let mesh = Mesh {
            positions: vec![
                Vec3::new(-0.5, 0.3, 1.0),
                Vec3::new(0.8, -0.2, 1.4),
                Vec3::new(0.1, 0.9, 0.6),
            ],
            normals: vec![Vec3::ZERO; 3],
            uvs: vec![Vec2::ZERO; 3],
            uvs1: Vec::new(),
            tangents: vec![Vec4::ZERO; 3],
            triangles: vec![Triangle {
                v: [0, 2, 1],
                material: 0,
                flags: 0,
            }],
        };
        let m = Material {
            emissive: Vec3::splat(2.0),
            double_sided: two_sided,
            ..Material::default()
        };
        Scene {
            mesh,
            materials: vec![m],
            textures: Vec::new(),
            cameras: vec![Camera::look_at(
                "c".into(),
                Vec3::ZERO,
                Vec3::Z,
                Vec3::Y,
                1.0,
            )],
            punctual_lights: Vec::new(),
            environment: None,
            world_offset: Vec3::ZERO,
            report: Default::default(),
        }
    }

    #[test]
    fn chi2_area_light_sampling() {
        for two_sided in [true, false] {
            let scene = triangle_scene(two_sided);
            let set = LightSet::build(&scene);
            assert_eq!(set.len(), 1);
            let light = &set.lights[0];
            // Receivers in front of and (for the two-sided case) behind the emitter.
            for p in [Vec3::ZERO, Vec3::new(0.2, 0.3, 2.5)] {
                let [a, b, c] = scene.mesh.vertices(0);
                let n = (b - a).cross(c - a).normalize();
                let facing = (p - a).dot(n) > 0.0;
                let r = chi2_test_sphere(
                    |u| set.sample_li(light, &scene, p, u).map(|s| s.wi),
                    |wi| {
                        // Find where the direction meets the triangle's plane, inside it.
                        let t = (a - p).dot(n) / wi.dot(n);
                        if !(t > 0.0) {
                            return 0.0;
                        }
                        let q = p + wi * t;
                        let (e1, e2, d) = (b - a, c - a, q - a);
                        let (d11, d12, d22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
                        let (d1, d2) = (d.dot(e1), d.dot(e2));
                        let det = d11 * d22 - d12 * d12;
                        let (v, w) = ((d22 * d1 - d12 * d2) / det, (d11 * d2 - d12 * d1) / det);
                        if v < 0.0 || w < 0.0 || v + w > 1.0 || (!two_sided && !facing) {
                            return 0.0;
                        }
                        set.pdf_li_triangle(light, p, q, n)
                    },
                    200_000,
                    64,
                    128,
                    5,
                    0.01,
                    4,
                );
                if !two_sided && !facing {
                    // Behind a one-sided emitter nothing can be sampled.
                    assert!(set.sample_li(light, &scene, p, Vec2::splat(0.3)).is_none());
                    continue;
                }
                assert!(r.passed, "two_sided {two_sided}, p {p}: {}", r.message);
            }
        }
    }

    #[test]
    fn zero_power_lights_are_excluded() {
        let mut scene = triangle_scene(true);
        scene.punctual_lights.push(PunctualLight::Point {
            position: Vec3::ZERO,
            intensity: Vec3::ZERO,
        });
        scene.punctual_lights.push(PunctualLight::Point {
            position: Vec3::ONE,
            intensity: Vec3::ONE,
        });
        scene.environment = Some(Environment::Constant(Vec3::ZERO));
        let set = LightSet::build(&scene);
        assert_eq!(
            set.len(),
            2,
            "the black point light and black environment are left out"
        );
        assert_eq!(set.light_of_triangle(0), Some(0));
        assert!(set.environment.is_none());
    }
}
