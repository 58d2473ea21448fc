//! Preparing a scene for rendering: load (glTF, environment), build the BVH and the light
//! structures. Everything here runs once, before the first pass.

use crate::accel::Accel;
use crate::config::Config;
use crate::integrator::{PathTracer, Termination};
use crate::light::{LightSampler, LightSet};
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
    let light_sampler = LightSampler::build(config.integrator.light_sampler, &lights, &scene);
    Ok(Prepared {
        scene,
        accel,
        lights,
        light_sampler,
        camera,
        load_time,
    })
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
