//! The scene: geometry, materials, textures, cameras, punctual lights and the environment, in
//! world space and free of any file format. Only `gltf.rs` knows glTF.

pub mod camera;
pub mod environment;
pub mod gltf;
pub mod material;
pub mod mesh;
#[cfg(any(test, feature = "test-support"))]
pub mod procedural;
pub mod texture;

pub use camera::Camera;
pub use environment::{Environment, EnvironmentMap};
pub use material::{AlphaMode, Material, MaterialSample, TextureRef};
pub use mesh::{Mesh, Triangle};
pub use texture::{Texture, Wrap};

pub use gltf::{BufferError, LoadError, LoadErrorKind};

/// A `scene.camera` that names no camera of the scene; `cameras` are the scene's camera names
/// in file order.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("no camera named or numbered '{selector}'; the scene has {}", camera_list(.cameras))]
pub struct NoSuchCamera {
    pub selector: String,
    pub cameras: Vec<String>,
}

/// `0: 'a', 1: 'b'`, or `no cameras`.
fn camera_list(names: &[String]) -> String {
    if names.is_empty() {
        return "no cameras".into();
    }
    let numbered: Vec<String> = (names.iter().enumerate())
        .map(|(i, n)| format!("{i}: '{n}'"))
        .collect();
    numbered.join(", ")
}

use glam::Vec3;

/// A punctual light in radiometric units (KHR_lights_punctual, converted at load).
#[derive(Clone, Debug)]
pub enum PunctualLight {
    /// Radiant intensity `intensity` (W/sr per channel) from `position`.
    Point { position: Vec3, intensity: Vec3 },
    /// A spot light pointing along `direction` with a smooth falloff between the cosines of
    /// the inner and outer cone angles (the spec's smooth angular attenuation).
    Spot {
        position: Vec3,
        direction: Vec3,
        intensity: Vec3,
        cos_inner: f32,
        cos_outer: f32,
    },
    /// Irradiance `irradiance` (W/m²) on a surface facing the light, travelling along `direction`.
    Directional { direction: Vec3, irradiance: Vec3 },
}

/// What the loader noticed: counts for `lodestar info` and warnings for the user.
#[derive(Clone, Debug, Default)]
pub struct LoadReport {
    pub degenerate_triangles: usize,
    pub skipped_primitives: usize,
    pub warnings: Vec<String>,
}

/// A renderable scene.
#[derive(Clone, Debug)]
pub struct Scene {
    pub mesh: Mesh,
    pub materials: Vec<Material>,
    pub textures: Vec<Texture>,
    pub cameras: Vec<Camera>,
    pub punctual_lights: Vec<PunctualLight>,
    /// `None`: the world is black outside the scene's emitters.
    pub environment: Option<Environment>,
    /// Where the scene's origin lies in the file's world space: the loader centres the
    /// geometry on the origin for f32 precision, so world = scene + `world_offset`.
    pub world_offset: Vec3,
    pub report: LoadReport,
}

impl Scene {
    /// A fingerprint of what was loaded — geometry, materials, texels, cameras and punctual
    /// lights (CRC-32 as 8 hex digits) — so that shards of different scenes are told apart
    /// whatever path each machine loaded the scene from. The environment map's texels are not
    /// in it (the settings name the map).
    pub fn fingerprint(&self) -> String {
        let mut h = crc32fast::Hasher::new();
        fn floats<const N: usize>(h: &mut crc32fast::Hasher, v: impl Iterator<Item = [f32; N]>) {
            for a in v {
                for x in a {
                    h.update(&x.to_bits().to_le_bytes());
                }
            }
        }
        let m = &self.mesh;
        floats(&mut h, m.positions.iter().map(|v| v.to_array()));
        floats(&mut h, m.normals.iter().map(|v| v.to_array()));
        floats(&mut h, m.uvs.iter().map(|v| v.to_array()));
        floats(&mut h, m.tangents.iter().map(|v| v.to_array()));
        for t in &m.triangles {
            for x in [t.v[0], t.v[1], t.v[2], t.material, t.flags] {
                h.update(&x.to_le_bytes());
            }
        }
        for t in &self.textures {
            let head = format!(
                "{}:{}x{}:{:?}:{:?}",
                t.name, t.width, t.height, t.wrap_s, t.wrap_t
            );
            h.update(head.as_bytes());
            floats(&mut h, t.texels.iter().map(|v| v.to_array()));
        }
        let rest = format!(
            "{:?}{:?}{:?}",
            self.materials, self.cameras, self.punctual_lights
        );
        h.update(rest.as_bytes());
        format!("{:08x}", h.finalize())
    }

    /// Indices of the triangles whose material emits.
    pub fn emissive_triangles(&self) -> Vec<usize> {
        (0..self.mesh.triangles.len())
            .filter(|&i| self.materials[self.mesh.triangles[i].material as usize].is_emissive())
            .collect()
    }

    /// Picks a camera by name or index (`""` = the first one), or frames the scene bounds when
    /// the file has no camera.
    pub fn select_camera(&self, selector: &str) -> Result<Camera, NoSuchCamera> {
        if selector.is_empty() {
            return Ok(self
                .cameras
                .first()
                .cloned()
                .unwrap_or_else(|| self.default_camera()));
        }
        if let Some(c) = self.cameras.iter().find(|c| c.name == selector) {
            return Ok(c.clone());
        }
        if let Ok(i) = selector.parse::<usize>()
            && let Some(c) = self.cameras.get(i)
        {
            return Ok(c.clone());
        }
        Err(NoSuchCamera {
            selector: selector.to_string(),
            cameras: self.cameras.iter().map(|c| c.name.clone()).collect(),
        })
    }

    /// A camera of the user's own at `position` (file world space), looking at `target` (the
    /// centre of the bounds when `None`) with `up`, or turned by the glTF-style unit
    /// quaternion `rotation` when given; vertical field of view `yfov` in radians.
    pub fn user_camera(
        &self,
        position: Vec3,
        target: Option<Vec3>,
        up: Vec3,
        rotation: Option<glam::Quat>,
        yfov: f32,
    ) -> Camera {
        let eye = position - self.world_offset;
        match rotation {
            Some(q) => Camera::from_transform(
                "user".into(),
                glam::Mat4::from_rotation_translation(q, eye),
                yfov,
            ),
            None => {
                let (lo, hi) = self.mesh.bounds();
                let at = target.map_or(0.5 * (lo + hi), |t| t - self.world_offset);
                Camera::look_at("user".into(), eye, at, up, yfov)
            }
        }
    }

    /// A camera on +Z looking at the centre of the bounds, framing the bounding sphere.
    pub fn default_camera(&self) -> Camera {
        let (lo, hi) = self.mesh.bounds();
        let centre = 0.5 * (lo + hi);
        let radius = (0.5 * (hi - lo).length()).max(1e-3);
        let yfov = 45f32.to_radians();
        let dist = radius / (0.5 * yfov).sin();
        Camera::look_at(
            "default".into(),
            centre + Vec3::new(0.0, 0.0, dist),
            centre,
            Vec3::Y,
            yfov,
        )
    }

    /// Does any material cut out or blend geometry by alpha? (If none does, rays skip the
    /// alpha test altogether: opaque scenes pay nothing.)
    pub fn has_masked_materials(&self) -> bool {
        self.materials
            .iter()
            .any(|m| m.alpha_mode != AlphaMode::Opaque)
    }
}
