//! Preparing a scene for rendering: load (glTF, environment), build the BVH and the light
//! structures. Everything here runs once, before the first pass.

use crate::accel::Accel;
use crate::config::Config;
use crate::integrator::{PathTracer, Termination};
use crate::light::sampler::choice::{Choice, Pilot, Receiver};
use crate::light::{LightSampler, LightSamplerKind, LightSet};
use crate::scene::gltf::LoadOptions;
use crate::scene::{Camera, Environment, EnvironmentMap, Scene, Texture, Wrap};
use glam::{Vec3, Vec4};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Why a scene cannot be prepared for rendering.
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error("no scene file: give a .gltf/.glb or set scene.file in the TOML")]
    NoSceneFile,
    #[error(transparent)]
    Load(#[from] crate::scene::LoadError),
    /// `environment.map` cannot be read.
    #[error("environment.map: {0}")]
    EnvironmentMap(#[source] crate::film::output::OutputError),
    #[error("environment.map {}: the image is empty", .path.display())]
    EmptyEnvironmentMap { path: PathBuf },
    /// `camera.position` alone, at the scene's centre (which `camera.target` defaults to).
    #[error(
        "camera.position is the centre of the scene, which camera.target defaults to: give camera.target or camera.rotation"
    )]
    CameraAtCentre,
    #[error("scene.camera: {0}")]
    Camera(#[source] crate::scene::NoSuchCamera),
}

/// A scene ready to render.
pub struct Prepared {
    pub scene: Scene,
    pub accel: Accel,
    pub lights: LightSet,
    pub light_sampler: LightSampler,
    /// What `light_sampler = "auto"` chose and why (`None` for an explicit strategy, or with
    /// fewer than two lights).
    pub light_choice: Option<Choice>,
    pub camera: Camera,
    pub load_time: Duration,
}

impl Prepared {
    /// The path tracer for this scene with the config's integrator settings.
    pub fn tracer(&self, config: &Config) -> PathTracer<'_> {
        PathTracer::new(
            &self.scene,
            &self.accel,
            &self.lights,
            &self.light_sampler,
            config.integrator.kind,
            config.integrator.max_depth,
            Termination::new(
                config.roulette(),
                config.integrator.rr_depth,
                config.integrator.rr_window,
                config.integrator.splitting,
            ),
        )
    }
}

/// Loads the environment the config describes.
fn load_environment(config: &Config) -> Result<Option<Environment>, PrepareError> {
    let e = &config.environment;
    if !e.map.is_empty() {
        let path = Path::new(&e.map);
        let (w, h, px) =
            crate::film::output::read_exr_rgb(path).map_err(PrepareError::EnvironmentMap)?;
        if w == 0 || h == 0 {
            return Err(PrepareError::EmptyEnvironmentMap {
                path: path.to_path_buf(),
            });
        }
        let bad = px
            .iter()
            .filter(|p| !p.is_finite() || p.min_element() < 0.0)
            .count();
        if bad > 0 {
            eprintln!(
                "warning: environment.map {}: {bad} texels were NaN, infinite or negative and are set to 0",
                path.display()
            );
        }
        let texels: Vec<Vec4> = px
            .iter()
            .map(|p| {
                if p.is_finite() && p.min_element() >= 0.0 {
                    p.extend(1.0)
                } else {
                    Vec4::ZERO
                }
            })
            .collect();
        let tex = Texture::new(
            e.map.clone(),
            w as u32,
            h as u32,
            texels,
            Wrap::Repeat,
            Wrap::ClampToEdge,
        );
        return Ok(Some(Environment::Map(EnvironmentMap::new(
            tex,
            e.intensity,
            e.rotation,
        ))));
    }
    let c = glam::Vec3::from(e.color) * e.intensity;
    Ok(if c.max_element() > 0.0 {
        Some(Environment::Constant(c))
    } else {
        None
    })
}

/// Loads the scene, builds the BVH and the light structures.
pub fn prepare(config: &Config) -> Result<Prepared, PrepareError> {
    if config.scene.file.is_empty() {
        return Err(PrepareError::NoSceneFile);
    }
    let start = Instant::now();
    let options = LoadOptions {
        lumens_per_watt: config.scene.lumens_per_watt,
        allow_external_paths: config.scene.allow_external_paths,
    };
    let mut scene = crate::scene::gltf::load(Path::new(&config.scene.file), &options)?;
    scene.environment = load_environment(config)?;
    let load_time = start.elapsed();
    prepare_scene(scene, config, load_time)
}

/// Prepares a scene that is already in memory (built by code rather than loaded). The
/// environment is the scene's own; the config's `[environment]` is not consulted.
pub fn prepare_scene(
    mut scene: Scene,
    config: &Config,
    load_time: Duration,
) -> Result<Prepared, PrepareError> {
    let camera = match config.camera.resolve() {
        // `[camera]` overrides the file's cameras.
        Some(u) => {
            use crate::config::UserView;
            let (target, up, rotation) = match u.view {
                UserView::Target(t, up) => (t.map(Vec3::from), Vec3::from(up), None),
                UserView::Rotation(q) => (None, Vec3::Y, Some(glam::Quat::from_array(q))),
            };
            let position = Vec3::from(u.position);
            if target.is_none()
                && rotation.is_none()
                && (position - scene.world_offset - {
                    let (lo, hi) = scene.mesh.bounds();
                    0.5 * (lo + hi)
                })
                .length()
                    < 1e-6
            {
                return Err(PrepareError::CameraAtCentre);
            }
            scene.user_camera(position, target, up, rotation, u.yfov)
        }
        None => scene
            .select_camera(&config.scene.camera)
            .map_err(PrepareError::Camera)?,
    };
    let accel = Accel::build(&mut scene.mesh);
    let lights = LightSet::build(&scene);
    let (light_sampler, light_choice) = match config.integrator.light_sampler {
        LightSamplerKind::Auto if lights.len() >= 2 => {
            let pilot = pilot(&scene, &accel, &camera, config);
            LightSampler::auto(&lights, &scene, &pilot)
        }
        kind => (LightSampler::build(kind, &lights, &scene), None),
    };
    Ok(Prepared {
        scene,
        accel,
        lights,
        light_sampler,
        light_choice,
        camera,
        load_time,
    })
}

/// Side of the grid of camera rays `auto`'s pilot traces (pixel centres of a coarse film).
const PILOT_GRID: u32 = 16;

/// The receivers of `auto`'s pilot ([`crate::light::sampler::choice`]): the first hits of a
/// [`PILOT_GRID`]² grid of camera rays, and from each the hit of one cosine-distributed
/// bounce (fixed hashed numbers) — where next-event estimation runs at the first two
/// vertices — with the geometric normal turned towards the arriving ray; and the share of the
/// bounces that hit an emitter (each such hit costs the sampler a `pmf` for MIS).
fn pilot(scene: &Scene, accel: &Accel, camera: &Camera, config: &Config) -> Pilot {
    use crate::accel::Ray;
    use crate::sampling::rng::{mix64, to_unit_f32};
    use crate::sampling::warp::{Frame, square_to_cosine_hemisphere};
    let (w, h) = (config.render.width.max(1), config.render.height.max(1));
    let hit = |o: Vec3, d: Vec3, ray: &Ray| -> Option<(Receiver, bool)> {
        let hit = accel.intersect(ray, false, |_, _| true)?;
        let t = hit.triangle as usize;
        let [a, b, c] = scene.mesh.vertices(t);
        let mut n = (b - a).cross(c - a).normalize_or_zero();
        if n.dot(d) > 0.0 {
            n = -n;
        }
        let p = o + d * hit.t;
        let emitter = scene.materials[scene.mesh.triangles[t].material as usize].is_emissive();
        (p.is_finite() && n != Vec3::ZERO).then_some((Receiver { p, n }, emitter))
    };
    let mut receivers = Vec::new();
    let (mut bounces, mut emitter_hits) = (0u32, 0u32);
    for k in 0..PILOT_GRID * PILOT_GRID {
        let (x, y) = (k % PILOT_GRID, k / PILOT_GRID);
        let film = glam::Vec2::new(
            (x as f32 + 0.5) * w as f32 / PILOT_GRID as f32,
            (y as f32 + 0.5) * h as f32 / PILOT_GRID as f32,
        );
        let (o, d) = camera.generate_ray(film, w, h);
        let Some((r, _)) = hit(o, d, &Ray::new(o, d, f32::INFINITY)) else {
            continue;
        };
        receivers.push(r);
        let u = glam::Vec2::new(
            to_unit_f32(mix64(0x7069_6c6f_7400 + 2 * k as u64)),
            to_unit_f32(mix64(0x7069_6c6f_7401 + 2 * k as u64)),
        );
        let d2 = Frame::from_normal(r.n).to_world(square_to_cosine_hemisphere(u));
        let ray = accel.spawn_ray(r.p, r.n, d2);
        bounces += 1;
        if let Some((r2, emitter)) = hit(ray.origin, d2, &ray) {
            receivers.push(r2);
            emitter_hits += emitter as u32;
        }
    }
    Pilot {
        receivers,
        emitter_hit_share: emitter_hits as f32 / bounces.max(1) as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `scene.camera` the scene lacks, and a config without a scene file, are their own
    /// variants; the camera's lists the scene's cameras.
    #[test]
    fn prepare_errors_are_typed() {
        let mut config = Config::default();
        config.scene.camera = "overview".into();
        let scene = crate::scene::procedural::mixed_lights_scene(1);
        let cameras: Vec<String> = scene.cameras.iter().map(|c| c.name.clone()).collect();
        let e = match prepare_scene(scene, &config, Duration::ZERO) {
            Err(e) => e,
            Ok(_) => panic!("a camera the scene lacks must be refused"),
        };
        match &e {
            PrepareError::Camera(c) => {
                assert_eq!(c.selector, "overview");
                assert_eq!(c.cameras, cameras);
            }
            other => panic!("{other:?}"),
        }
        assert!(
            e.to_string().starts_with(
                "scene.camera: no camera named or numbered 'overview'; the scene has "
            ),
            "{e}"
        );
        assert!(matches!(
            prepare(&Config::default()),
            Err(PrepareError::NoSceneFile)
        ));
    }
}
