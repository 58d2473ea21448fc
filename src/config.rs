//! Configuration: the only code that knows TOML. The serde structs below are the single source
//! of truth for every setting and its default; `config/default.toml` documents the same values
//! (a test keeps the two equal).
//!
//! A render's settings are layered, later layers winning: built-in defaults, the scene TOML,
//! `--config FILE`, the command-line flags, then `--set section.key=value` overrides. Each file
//! is checked on its own first, so an unknown key or a wrong type is reported with the file it
//! is in. Paths inside a TOML (`scene.file`, `environment.map`) are relative to that TOML.

use crate::film::output::{Aov, Tonemap};
use crate::integrator::{IntegratorKind, RouletteKind};
use crate::light::LightSamplerKind;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a config layer or a whole config is refused. Every variant names where the setting
/// came from (a file, `--set …`, a flag) or the setting itself.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read the config {}: {source}", .path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Text that is not TOML at all.
    #[error("{}: invalid TOML: {source}", .origin.display())]
    Syntax {
        origin: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    /// A section or key no setting has: `key` is `section` or `section.key`; `message` is
    /// the TOML reader's (it lists the expected keys).
    #[error("{origin}: {message}")]
    UnknownKey {
        origin: String,
        key: String,
        message: String,
    },
    /// A value of the wrong type, or not one of the setting's choices (the TOML reader's
    /// message, on one line).
    #[error("{origin}: {message}")]
    BadValue { origin: String, message: String },
    /// The merged layers do not make a config (each layer alone was accepted).
    #[error("{message}")]
    Merged { message: String },
    /// A `--set` (or flag) without `=`.
    #[error("{origin}: expected section.key=value")]
    NotAnAssignment { origin: String },
    /// A `--set` key that is not `section.key`.
    #[error("{origin}: expected section.key=value (e.g. render.spp=128)")]
    BadKey { origin: String, key: String },
    /// A SCENE argument that is neither a render TOML nor a glTF.
    #[error("{}: expected a render .toml or a .gltf/.glb scene", .path.display())]
    NotAScene { path: PathBuf },
    /// A value the types accept but the renderer cannot use; `field` is its dotted key.
    #[error("{message}")]
    Invalid { field: String, message: String },
    #[error("render.shard: {0}")]
    Shard(#[source] crate::shard::ShardError),
    #[error("cannot serialise the config: {0}")]
    Serialize(#[from] toml::ser::Error),
}

/// [`ConfigError::Invalid`] for `field`.
fn invalid(field: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field: field.to_string(),
        message: message.into(),
    }
}

/// The first section or key of `table` that [`Config`] does not have (`section` or
/// `section.key`).
fn unknown_key(table: &toml::Table) -> Option<String> {
    let known = toml::Table::try_from(Config::default()).ok()?;
    for (section, value) in table {
        let Some(toml::Value::Table(keys)) = known.get(section) else {
            return Some(section.clone());
        };
        if let toml::Value::Table(t) = value
            && let Some(k) = t.keys().find(|k| !keys.contains_key(*k))
        {
            return Some(format!("{section}.{k}"));
        }
    }
    None
}

/// The error for a layer from `origin` that TOML read but [`Config`] refused.
fn schema_error(origin: &str, table: &toml::Table, e: impl std::fmt::Display) -> ConfigError {
    let message = tidy(&e.to_string());
    let origin = origin.to_string();
    match unknown_key(table) {
        Some(key) => ConfigError::UnknownKey {
            origin,
            key,
            message,
        },
        None => ConfigError::BadValue { origin, message },
    }
}

#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub scene: SceneConfig,
    pub camera: CameraConfig,
    pub render: RenderConfig,
    pub integrator: IntegratorConfig,
    pub environment: EnvironmentConfig,
    pub adaptive: AdaptiveConfig,
    pub guiding: GuidingConfig,
    pub output: OutputConfig,
}

/// Path guiding (see `guiding` and `render::guiding`): an on-line trained von Mises–Fisher
/// mixture field that vertices sample directions from, mixed with BSDF sampling by one-sample
/// MIS.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuidingConfig {
    pub enabled: bool,
    /// vMF lobes per region (1–32). Default 8: on the shared indirect scene 8 lobes reach
    /// the error of 16 (within 3% at equal spp) at 25% less time per sample.
    pub components: usize,
    /// Training samples a region sees before it splits in two.
    pub split_threshold: usize,
    /// Probability of sampling the BSDF (not the guide) at a guided vertex, in (0, 1): every
    /// vertex with `selection = "fixed"`, and regions that have not judged theirs yet.
    pub bsdf_fraction: f32,
    /// How a region decides how often to sample its guide: `learned` (from its own samples,
    /// where the guide lowers variance enough to pay for its cost; 0 turns it off there) or
    /// `fixed` (1 − `bsdf_fraction` everywhere).
    pub selection: GuideSelection,
    /// Training passes on the doubling schedule (1, 2, 4, … spp); the field is frozen after
    /// them. 0 = train on every pass.
    pub training_passes: u32,
    /// Training samples kept per pass at most (camera samples beyond it are subsampled,
    /// deterministically), bounding memory and update time.
    pub max_samples_per_pass: usize,
    /// Vertices whose BSDF has no diffuse part and a GGX roughness below this are not guided
    /// (a narrow lobe is better sampled by the BSDF).
    pub min_roughness: f32,
    /// Parallax compensation (Ruppert et al. 2020): each region's lobes learn how far away
    /// their light is, and a vertex sees them turned towards where that light is from its
    /// own position (see [`crate::guiding::FieldParams::parallax`]). Only with `enabled`:
    /// roulette alone samples no directions.
    pub parallax: bool,
    /// Try the learned technique against the plain path tracer in one training pass (an
    /// eighth of the pixels plain; time-budgeted renders only) and switch it off for the rest of the render if the plain tracer's
    /// relative variance × cost per sample is lower. `false` keeps the technique whatever it
    /// costs (for comparing techniques as they are).
    pub verify: bool,
    /// How the image combines the samples of the training passes with the later ones:
    /// weighted per stage by inverse variance (`film::stages`) or all equally.
    pub combine: StageCombine,
}

impl Default for GuidingConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            components: 8,
            split_threshold: 16000,
            bsdf_fraction: 0.5,
            selection: GuideSelection::Learned,
            training_passes: 8,
            max_samples_per_pass: 1_000_000,
            min_roughness: 0.1,
            parallax: false,
            verify: true,
            combine: StageCombine::InverseVariance,
        }
    }
}

/// The `guiding.selection` setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum GuideSelection {
    Learned,
    Fixed,
}

/// The `guiding.combine` setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StageCombine {
    InverseVariance,
    Equal,
}

/// Adaptive sampling (see `film::adaptive` for the estimators and the allocation).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptiveConfig {
    pub enabled: bool,
    /// Relative error target; a pixel stops when its estimate is below it. 0 = never stop
    /// early, only allocate by error.
    pub threshold: f32,
    /// Samples every pixel gets before any may stop; 0 = automatic (4/√threshold in [16, 1024]).
    pub min_spp: u32,
    /// Samples per active pixel (on average) between error estimates.
    pub step: u32,
    pub estimator: crate::film::adaptive::ErrorEstimator,
    /// Cost-aware allocation (nᵢ ∝ σᵢ/√cᵢ, cᵢ the pixel's rays per sample): `auto` (on under a
    /// time budget, where it minimises the error for the time; off under a sample budget,
    /// where nᵢ ∝ σᵢ minimises it for the samples), `on` or `off`.
    pub cost: crate::film::adaptive::CostMode,
    /// Under a time budget with `min_spp = 0`, the uniform warm-up is at most this share of the
    /// spp the budget is expected to reach (never below 16 spp, never above the automatic
    /// `min_spp`); 0 turns the scaling off.
    pub warmup_share: f32,
}

impl Default for AdaptiveConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            threshold: 0.01,
            min_spp: 0,
            step: 4,
            estimator: crate::film::adaptive::ErrorEstimator::Variance,
            cost: crate::film::adaptive::CostMode::Auto,
            warmup_share: 0.5,
        }
    }
}

impl AdaptiveConfig {
    /// The settings with `min_spp` resolved.
    pub fn resolve(&self) -> crate::film::adaptive::Adaptive {
        crate::film::adaptive::Adaptive {
            threshold: self.threshold,
            min_spp: if self.min_spp == 0 {
                crate::film::adaptive::auto_min_spp(self.threshold)
            } else {
                self.min_spp
            },
            step: self.step.max(1),
            estimator: self.estimator,
            // `auto` is resolved by the planner, which knows whether a time budget applies.
            cost_aware: self.cost == crate::film::adaptive::CostMode::On,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneConfig {
    /// glTF 2.0 file (`.gltf` or `.glb`), relative to the TOML that names it.
    pub file: String,
    /// Camera name or index; empty = the first camera (or a framing camera if none).
    pub camera: String,
    /// KHR_lights_punctual photometric → radiometric conversion (lm/W).
    pub lumens_per_watt: f32,
    /// Let the glTF's buffer URIs name files outside its folder (absolute paths, `..`), as
    /// glTF viewers refuse by default.
    pub allow_external_paths: bool,
}

/// A camera of the user's own, overriding the file's cameras (and `scene.camera`) when
/// `position` is set. Coordinates are the glTF file's world space.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Eye position [x, y, z]; empty = no user camera.
    pub position: Vec<f32>,
    /// Point looked at [x, y, z]; empty = the centre of the scene's bounds (unless `rotation`).
    pub target: Vec<f32>,
    /// Orientation as a glTF node rotation, a unit quaternion [x, y, z, w] turning the
    /// camera's −Z view direction and +Y up; instead of `target`.
    pub rotation: Vec<f32>,
    /// Up direction for `target` [x, y, z].
    pub up: [f32; 3],
    /// Vertical field of view in degrees.
    pub yfov: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            position: Vec::new(),
            target: Vec::new(),
            rotation: Vec::new(),
            up: [0.0, 1.0, 0.0],
            yfov: 45.0,
        }
    }
}

/// How the user camera looks, once checked (see [`CameraConfig`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UserView {
    /// At a point, or at the scene's centre when `None`, with an up direction.
    Target(Option<[f32; 3]>, [f32; 3]),
    /// A unit quaternion [x, y, z, w].
    Rotation([f32; 4]),
}

/// The user camera: position, view, vertical field of view in radians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UserCamera {
    pub position: [f32; 3],
    pub view: UserView,
    pub yfov: f32,
}

impl CameraConfig {
    /// The user camera, or `None` when `position` is unset. Assumes [`Config::validate`] passed.
    pub fn resolve(&self) -> Option<UserCamera> {
        let v3 = |v: &[f32]| [v[0], v[1], v[2]];
        if self.position.len() != 3 {
            return None;
        }
        let view = if self.rotation.len() == 4 {
            let q = &self.rotation;
            UserView::Rotation([q[0], q[1], q[2], q[3]])
        } else {
            UserView::Target((self.target.len() == 3).then(|| v3(&self.target)), self.up)
        };
        Some(UserCamera {
            position: v3(&self.position),
            view,
            yfov: self.yfov.to_radians(),
        })
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        for (key, v, n) in [
            ("position", &self.position, 3),
            ("target", &self.target, 3),
            ("rotation", &self.rotation, 4),
        ] {
            if !(v.is_empty() || (v.len() == n && finite(v))) {
                return Err(invalid(
                    &format!("camera.{key}"),
                    format!("camera.{key} must be {n} finite numbers, or [] for none (got {v:?})"),
                ));
            }
        }
        let set = !self.position.is_empty();
        if !set && (!self.target.is_empty() || !self.rotation.is_empty()) {
            return Err(invalid(
                "camera.target",
                "camera.target and camera.rotation need camera.position",
            ));
        }
        if !self.target.is_empty() && !self.rotation.is_empty() {
            return Err(invalid(
                "camera.target",
                "camera.target and camera.rotation both set: give one of them",
            ));
        }
        let len = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
        if !self.rotation.is_empty() && (len(&self.rotation) - 1.0).abs() > 1e-3 {
            return Err(invalid(
                "camera.rotation",
                format!(
                    "camera.rotation must be a unit quaternion [x, y, z, w] (got {:?}, length {})",
                    self.rotation,
                    len(&self.rotation)
                ),
            ));
        }
        if !(finite(&self.up) && len(&self.up) > 0.0) {
            return Err(invalid(
                "camera.up",
                format!("camera.up must be a non-zero direction (got {:?})", self.up),
            ));
        }
        if set && self.target == self.position {
            return Err(invalid(
                "camera.target",
                "camera.target equals camera.position: no view direction",
            ));
        }
        if self.rotation.is_empty() && set && self.target.len() == 3 {
            let d: Vec<f32> = (0..3).map(|i| self.target[i] - self.position[i]).collect();
            let cross = [
                d[1] * self.up[2] - d[2] * self.up[1],
                d[2] * self.up[0] - d[0] * self.up[2],
                d[0] * self.up[1] - d[1] * self.up[0],
            ];
            if len(&cross) <= 1e-6 * len(&d) * len(&self.up) {
                return Err(invalid(
                    "camera.up",
                    "camera.up is parallel to the view direction (target − position)",
                ));
            }
        }
        if !(self.yfov > 0.0 && self.yfov < 180.0) {
            return Err(invalid(
                "camera.yfov",
                format!(
                    "camera.yfov must be in (0, 180) degrees (got {})",
                    self.yfov
                ),
            ));
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    pub width: u32,
    pub height: u32,
    /// Samples per pixel; 0 = no sample limit (then `time` must be set).
    pub spp: u32,
    /// Wall-clock budget for rendering in seconds (scene loading excluded); 0 = none.
    pub time: f64,
    pub seed: u64,
    /// Worker threads; 0 = one per core.
    pub threads: usize,
    /// `"I/N"`: render only the I-th of N disjoint sets of sample indices (a shard, written in
    /// the checkpoint format for `lodestar merge`); empty = the whole render.
    pub shard: String,
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct IntegratorConfig {
    pub kind: IntegratorKind,
    /// Mitsuba 3 convention: 1 = emitters seen directly, 2 = direct light, …; −1 = unlimited.
    pub max_depth: i32,
    /// The roulette policy (`auto` resolves through [`Config::roulette`]).
    pub rr: RouletteKind,
    /// Bounces before Russian roulette may terminate a path (for `adjoint` and `efficiency`:
    /// before the fallback to throughput roulette where the estimates are not yet trusted).
    pub rr_depth: u32,
    /// `rr = "adjoint"` / `"efficiency"`: also split paths whose weight is above the window /
    /// whose split factor is above 1.
    pub splitting: bool,
    /// `rr = "adjoint"`: the weight window's ratio s = δ⁺/δ⁻ (> 1).
    pub rr_window: f32,
    /// `uniform`, `power`, `bvh`, or `auto` (the lowest cost × second moment in a
    /// deterministic pilot: [`crate::light::sampler::choice`]).
    pub light_sampler: LightSamplerKind,
    /// `independent` or `sobol` (Owen-scrambled Sobol' points for the camera and the first
    /// bounces: [`crate::sampling::sobol`]).
    pub sampler: crate::sampling::sobol::SamplerKind,
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvironmentConfig {
    /// Constant radiance, used when `map` is empty.
    pub color: [f32; 3],
    /// Equirectangular EXR, relative to the TOML that names it.
    pub map: String,
    pub intensity: f32,
    /// Rotation about +Y in degrees.
    pub rotation: f32,
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// EXR path, relative to the working directory; empty = `<scene name>.exr`.
    pub file: String,
    /// Also write a tone-mapped PNG preview beside the EXR.
    pub png: bool,
    pub aovs: Vec<Aov>,
    /// Exposure of the preview in stops.
    pub exposure: f32,
    pub tonemap: Tonemap,
    /// Write the render summary as JSON to this path; empty = don't.
    pub stats: String,
    /// Write a false-colour PNG of the per-pixel sample counts here; empty = don't.
    pub spp_map: String,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            file: String::new(),
            camera: String::new(),
            lumens_per_watt: 683.0,
            allow_external_paths: false,
        }
    }
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            width: 512,
            height: 512,
            spp: 64,
            time: 0.0,
            seed: 0,
            threads: 0,
            shard: String::new(),
        }
    }
}

impl Default for IntegratorConfig {
    fn default() -> Self {
        Self {
            kind: IntegratorKind::Mis,
            max_depth: -1,
            rr: RouletteKind::Auto,
            rr_depth: 5,
            splitting: false,
            rr_window: 5.0,
            light_sampler: LightSamplerKind::Auto,
            sampler: crate::sampling::sobol::SamplerKind::Independent,
        }
    }
}

impl Default for EnvironmentConfig {
    fn default() -> Self {
        Self {
            color: [0.0; 3],
            map: String::new(),
            intensity: 1.0,
            rotation: 0.0,
        }
    }
}

impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            file: String::new(),
            png: true,
            aovs: Vec::new(),
            exposure: 0.0,
            tonemap: Tonemap::Aces,
            stats: String::new(),
            spp_map: String::new(),
        }
    }
}

/// Builds a [`Config`] from layers.
#[derive(Default)]
pub struct ConfigBuilder {
    table: toml::Table,
}

fn merge(into: &mut toml::Table, from: toml::Table) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// Rewrites a relative path key inside `table[section][key]` to be relative to `dir`.
fn rebase(table: &mut toml::Table, section: &str, key: &str, dir: &Path) {
    if let Some(toml::Value::Table(s)) = table.get_mut(section)
        && let Some(toml::Value::String(p)) = s.get_mut(key)
        && !p.is_empty()
        && Path::new(p.as_str()).is_relative()
    {
        *p = dir.join(p.as_str()).to_string_lossy().to_string();
    }
}

/// `s` as a TOML string value (quoted and escaped), for building `section.key=value`
/// assignments from paths and names.
pub fn toml_string(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

impl ConfigBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a TOML file as a layer (checked on its own for unknown keys and types).
    pub fn add_file(&mut self, path: &Path) -> Result<(), ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        self.add_str(&text, path)
    }

    /// Adds SCENE as a layer: a render TOML, or a glTF (`.gltf`/`.glb`) whose path becomes
    /// `scene.file`. The rule every command that takes a SCENE follows.
    pub fn add_scene(&mut self, scene: &Path) -> Result<(), ConfigError> {
        let ext = scene
            .extension()
            .map(|e| e.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        match ext.as_str() {
            "toml" => self.add_file(scene),
            "gltf" | "glb" => self.set(&format!(
                "scene.file={}",
                toml_string(&scene.to_string_lossy())
            )),
            _ => Err(ConfigError::NotAScene {
                path: scene.to_path_buf(),
            }),
        }
    }

    /// Adds TOML text that came from `origin` (a file, for messages and relative paths).
    pub fn add_str(&mut self, text: &str, origin: &Path) -> Result<(), ConfigError> {
        let mut table: toml::Table = text.parse().map_err(|source| ConfigError::Syntax {
            origin: origin.to_path_buf(),
            source,
        })?;
        toml::Value::Table(table.clone())
            .try_into::<Config>()
            .map_err(|e| schema_error(&origin.display().to_string(), &table, e))?;
        let dir = origin.parent().map(Path::to_path_buf).unwrap_or_default();
        rebase(&mut table, "scene", "file", &dir);
        rebase(&mut table, "environment", "map", &dir);
        merge(&mut self.table, table);
        Ok(())
    }

    /// Sets one key, `section.key`, to a TOML value (`128`, `"mis"`, `[1, 2, 3]`); text that
    /// does not parse as a TOML value is taken as a string.
    pub fn set(&mut self, assignment: &str) -> Result<(), ConfigError> {
        self.set_from(&format!("--set {assignment}"), assignment)
    }

    /// [`Self::set`] for a value that came from `origin` (a named flag such as `--width 0`),
    /// which its errors name instead of `--set`.
    pub fn set_from(&mut self, origin: &str, assignment: &str) -> Result<(), ConfigError> {
        let (key, value) =
            assignment
                .split_once('=')
                .ok_or_else(|| ConfigError::NotAnAssignment {
                    origin: origin.to_string(),
                })?;
        let key = key.trim();
        let value = value.trim();
        let parsed: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
            Ok(mut t) => t
                .remove("v")
                .unwrap_or(toml::Value::String(value.to_string())),
            Err(_) => toml::Value::String(value.to_string()),
        };
        let parts: Vec<&str> = key.split('.').collect();
        if parts.len() != 2 || parts.iter().any(|p| p.is_empty()) {
            return Err(ConfigError::BadKey {
                origin: origin.to_string(),
                key: key.to_string(),
            });
        }
        let mut layer = toml::Table::new();
        let mut inner = toml::Table::new();
        inner.insert(parts[1].to_string(), parsed);
        layer.insert(parts[0].to_string(), toml::Value::Table(inner));
        toml::Value::Table(layer.clone())
            .try_into::<Config>()
            .map_err(|e| schema_error(origin, &layer, e))?;
        merge(&mut self.table, layer);
        Ok(())
    }

    /// The `scene.file` the layers so far name (relative paths already made relative to
    /// the TOML that named them; "" if none).
    pub fn scene_file(&self) -> String {
        self.table
            .get("scene")
            .and_then(|s| s.get("file"))
            .and_then(|f| f.as_str())
            .unwrap_or_default()
            .to_string()
    }

    pub fn build(self) -> Result<Config, ConfigError> {
        let mut c: Config =
            toml::Value::Table(self.table)
                .try_into()
                .map_err(|e: toml::de::Error| ConfigError::Merged {
                    message: tidy(&e.to_string()),
                })?;
        // Absolute input paths, so a checkpointed config resumes from any directory.
        for p in [&mut c.scene.file, &mut c.environment.map] {
            if !p.is_empty()
                && let Ok(abs) = std::fs::canonicalize(&p)
            {
                *p = abs.to_string_lossy().to_string();
            }
        }
        c.validate()?;
        Ok(c)
    }
}

/// Makes toml's multi-line error text fit one paragraph.
fn tidy(s: &str) -> String {
    s.split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty() && *l != "|")
        .collect::<Vec<_>>()
        .join(" ")
}

impl Config {
    /// The roulette policy a render uses: `integrator.rr`, with `auto` resolved — throughput
    /// roulette for a plain path tracer, efficiency-aware roulette where path guiding applies.
    /// Throughput roulette reads a guided direction's high density as low importance (the
    /// throughput drops by p_bsdf / p_guided exactly where the light is) and kills the paths
    /// guiding found: on indirect_room at 30 s guiding with it is 1.06× plain MIS's relMSE,
    /// with efficiency-aware roulette 0.16× (CHANGELOG, issue 11).
    pub fn roulette(&self) -> RouletteKind {
        match self.integrator.rr {
            RouletteKind::Auto
                if self.guiding.enabled && !(0..=2).contains(&self.integrator.max_depth) =>
            {
                RouletteKind::Efficiency
            }
            RouletteKind::Auto => RouletteKind::Throughput,
            r => r,
        }
    }

    /// Checks the values that types alone cannot.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.render;
        if r.width == 0 || r.height == 0 || r.width > 32768 || r.height > 32768 {
            return Err(invalid(
                "render.width",
                format!(
                    "render.width and render.height must be in 1..=32768 (got {}×{})",
                    r.width, r.height
                ),
            ));
        }
        if !(r.time >= 0.0) || !r.time.is_finite() {
            return Err(invalid(
                "render.time",
                format!(
                    "render.time must be a non-negative number of seconds (got {})",
                    r.time
                ),
            ));
        }
        if r.spp >= 1 << 31 {
            return Err(invalid(
                "render.spp",
                format!(
                    "render.spp must be below 2³¹ (got {}): the film's exact sums hold up to 2³¹ samples a pixel",
                    r.spp
                ),
            ));
        }
        crate::shard::Shard::parse(&r.shard).map_err(ConfigError::Shard)?;
        if r.spp == 0 && r.time == 0.0 {
            return Err(invalid(
                "render.spp",
                "render.spp = 0 (no sample limit) needs a time budget: set render.time or --time",
            ));
        }
        if self.integrator.max_depth < -1 {
            return Err(invalid(
                "integrator.max_depth",
                format!(
                    "integrator.max_depth must be -1 (unlimited) or ≥ 0 (got {})",
                    self.integrator.max_depth
                ),
            ));
        }
        let e = &self.environment;
        if !e.color.iter().all(|c| c.is_finite() && *c >= 0.0) {
            return Err(invalid(
                "environment.color",
                "environment.color must be three non-negative numbers",
            ));
        }
        if !(e.intensity.is_finite() && e.intensity >= 0.0 && e.rotation.is_finite()) {
            return Err(invalid(
                "environment.intensity",
                "environment.intensity must be ≥ 0 and environment.rotation finite",
            ));
        }
        self.camera.validate()?;
        if !(self.scene.lumens_per_watt > 0.0 && self.scene.lumens_per_watt.is_finite()) {
            return Err(invalid(
                "scene.lumens_per_watt",
                "scene.lumens_per_watt must be positive",
            ));
        }
        let a = &self.adaptive;
        if !(a.threshold.is_finite() && a.threshold >= 0.0) {
            return Err(invalid(
                "adaptive.threshold",
                format!("adaptive.threshold must be ≥ 0 (got {})", a.threshold),
            ));
        }
        if a.step == 0 {
            return Err(invalid("adaptive.step", "adaptive.step must be ≥ 1"));
        }
        if !(a.warmup_share.is_finite() && (0.0..=1.0).contains(&a.warmup_share)) {
            return Err(invalid(
                "adaptive.warmup_share",
                format!(
                    "adaptive.warmup_share must be in [0, 1] (got {})",
                    a.warmup_share
                ),
            ));
        }
        let aovs = &self.output.aovs;
        if let Some((i, a)) = aovs
            .iter()
            .enumerate()
            .find(|(i, a)| aovs[..*i].contains(a))
        {
            let name = serde_json::to_value(a).map_or(String::new(), |v| v.to_string());
            return Err(invalid(
                "output.aovs",
                format!(
                    "output.aovs names {name} twice (entries {} and {}): each AOV is one set of EXR channels",
                    aovs.iter().position(|b| b == a).unwrap_or(0) + 1,
                    i + 1
                ),
            ));
        }
        if !self.output.exposure.is_finite() {
            return Err(invalid("output.exposure", "output.exposure must be finite"));
        }
        let w = self.integrator.rr_window;
        if !(w > 1.0 && w.is_finite()) {
            return Err(invalid(
                "integrator.rr_window",
                format!("integrator.rr_window must be > 1 (got {w})"),
            ));
        }
        let g = &self.guiding;
        if !(1..=crate::guiding::vmm::MAX_COMPONENTS).contains(&g.components) {
            return Err(invalid(
                "guiding.components",
                format!(
                    "guiding.components must be in 1..={} (got {})",
                    crate::guiding::vmm::MAX_COMPONENTS,
                    g.components
                ),
            ));
        }
        if !(g.bsdf_fraction > 0.0 && g.bsdf_fraction < 1.0) {
            return Err(invalid(
                "guiding.bsdf_fraction",
                format!(
                    "guiding.bsdf_fraction must be strictly between 0 and 1 (got {}): the BSDF must keep a share for delta lobes and the guide must have one to be of use",
                    g.bsdf_fraction
                ),
            ));
        }
        if g.split_threshold < 64 {
            return Err(invalid(
                "guiding.split_threshold",
                format!(
                    "guiding.split_threshold must be ≥ 64 samples (got {})",
                    g.split_threshold
                ),
            ));
        }
        if g.max_samples_per_pass < 1000 {
            return Err(invalid(
                "guiding.max_samples_per_pass",
                format!(
                    "guiding.max_samples_per_pass must be ≥ 1000 (got {})",
                    g.max_samples_per_pass
                ),
            ));
        }
        if !(g.min_roughness.is_finite() && g.min_roughness >= 0.0) {
            return Err(invalid(
                "guiding.min_roughness",
                format!(
                    "guiding.min_roughness must be ≥ 0 (got {})",
                    g.min_roughness
                ),
            ));
        }
        Ok(())
    }

    /// The whole config as TOML (for checkpoints).
    pub fn to_toml_string(&self) -> Result<String, ConfigError> {
        Ok(toml::to_string(self)?)
    }

    /// The settings that differ from `other`, as `key = a vs b` lines (dotted keys).
    pub fn differences(&self, other: &Config) -> Result<Vec<String>, ConfigError> {
        let table = |c: &Config| toml::Table::try_from(c).map_err(ConfigError::Serialize);
        fn walk(prefix: &str, a: &toml::Table, b: &toml::Table, out: &mut Vec<String>) {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match (a.get(k), b.get(k)) {
                    (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                        walk(&key, x, y, out)
                    }
                    (x, y) if x != y => {
                        let show =
                            |v: Option<&toml::Value>| v.map_or("unset".into(), |v| v.to_string());
                        out.push(format!("{key} = {} vs {}", show(x), show(y)));
                    }
                    _ => {}
                }
            }
        }
        let mut out = Vec::new();
        walk("", &table(self)?, &table(other)?, &mut out);
        Ok(out)
    }

    /// Parses a whole config written by [`Self::to_toml_string`].
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let c: Config = toml::from_str(text).map_err(|e| {
            let table = text.parse::<toml::Table>().unwrap_or_default();
            schema_error(origin, &table, e)
        })?;
        c.validate()?;
        Ok(c)
    }

    /// The EXR path: `output.file`, or `<scene stem>.exr` in the working directory.
    pub fn output_path(&self) -> PathBuf {
        if !self.output.file.is_empty() {
            return PathBuf::from(&self.output.file);
        }
        let stem = Path::new(&self.scene.file)
            .file_stem()
            .map(|s| s.to_string_lossy().to_string());
        PathBuf::from(format!("{}.exr", stem.unwrap_or_else(|| "render".into())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_roulette_is_throughput_without_guiding_and_efficiency_with_it() {
        let mut c = Config::default();
        assert_eq!(c.integrator.rr, RouletteKind::Auto);
        assert_eq!(c.roulette(), RouletteKind::Throughput);
        c.guiding.enabled = true;
        assert_eq!(c.roulette(), RouletteKind::Efficiency);
        // Depth ≤ 2 has no vertex to guide (or to decide at).
        c.integrator.max_depth = 2;
        assert_eq!(c.roulette(), RouletteKind::Throughput);
        c.integrator.max_depth = -1;
        for r in [
            RouletteKind::None,
            RouletteKind::Throughput,
            RouletteKind::Adjoint,
            RouletteKind::Efficiency,
        ] {
            c.integrator.rr = r;
            assert_eq!(c.roulette(), r, "an explicit choice is kept");
        }
    }

    #[test]
    fn default_toml_equals_builtin_defaults() {
        let text = include_str!("../config/default.toml");
        let parsed: Config = toml::from_str(text).expect("config/default.toml parses");
        assert_eq!(parsed, Config::default());
        // And it documents every key: re-serialising the defaults gives no key it lacks.
        let table: toml::Table = text.parse().unwrap();
        let full = toml::Value::try_from(Config::default()).unwrap();
        for (section, keys) in full.as_table().unwrap() {
            let have = table
                .get(section)
                .and_then(|v| v.as_table())
                .unwrap_or_else(|| panic!("section [{section}] missing"));
            for key in keys.as_table().unwrap().keys() {
                assert!(
                    have.contains_key(key),
                    "config/default.toml lacks {section}.{key}"
                );
            }
        }
    }

    #[test]
    fn user_camera_from_set_and_its_errors() {
        let build = |sets: &[&str]| {
            let mut b = ConfigBuilder::new();
            for s in sets {
                b.set(s)?;
            }
            b.build()
        };
        let c = build(&[
            "camera.position=[1, 2, 3]",
            "camera.target=[0, 0, 0]",
            "camera.yfov=30",
        ])
        .unwrap();
        let u = c.camera.resolve().unwrap();
        assert_eq!(u.position, [1.0, 2.0, 3.0]);
        assert_eq!(u.view, UserView::Target(Some([0.0; 3]), [0.0, 1.0, 0.0]));
        assert!((u.yfov - 30f32.to_radians()).abs() < 1e-6);
        assert_eq!(build(&[]).unwrap().camera.resolve(), None);
        for (sets, needle) in [
            (&["camera.position=[1, 2]"][..], "camera.position must be 3"),
            (&["camera.target=[1, 2, 3]"][..], "need camera.position"),
            (
                &["camera.position=[0,0,1]", "camera.rotation=[0, 0, 0, 2]"][..],
                "unit quaternion",
            ),
            (
                &[
                    "camera.position=[0,0,1]",
                    "camera.target=[0,0,0]",
                    "camera.rotation=[0,0,0,1]",
                ][..],
                "give one",
            ),
            (
                &["camera.position=[0,1,0]", "camera.target=[0,0,0]"][..],
                "parallel",
            ),
            (
                &["camera.position=[0,0,1]", "camera.yfov=180"][..],
                "camera.yfov",
            ),
        ] {
            let e = build(sets).unwrap_err();
            assert!(
                matches!(&e, ConfigError::Invalid { field, .. } if field.starts_with("camera.")),
                "{sets:?}: {e:?}"
            );
            assert!(e.to_string().contains(needle), "{sets:?}: {e}");
        }
    }

    #[test]
    fn unknown_key_names_key_and_file() {
        let mut b = ConfigBuilder::new();
        let e = b
            .add_str("[render]\nsppp = 4\n", Path::new("scenes/x.toml"))
            .unwrap_err();
        match &e {
            ConfigError::UnknownKey { origin, key, .. } => {
                assert_eq!(
                    (origin.as_str(), key.as_str()),
                    ("scenes/x.toml", "render.sppp")
                );
            }
            other => panic!("an unknown key gave {other:?}"),
        }
        let text = e.to_string();
        assert!(
            text.contains("scenes/x.toml") && text.contains("sppp"),
            "{text}"
        );
        let e = b
            .add_str("[rendr]\nspp = 4\n", Path::new("y.toml"))
            .unwrap_err();
        assert!(
            matches!(&e, ConfigError::UnknownKey { key, .. } if key == "rendr"),
            "{e:?}"
        );
        let text = e.to_string();
        assert!(text.contains("y.toml") && text.contains("rendr"), "{text}");
        // Through --set, and in a checkpoint's stored settings, the same variant.
        let e = b.set("output.pgn=true").unwrap_err();
        assert!(
            matches!(&e, ConfigError::UnknownKey { origin, key, .. }
                if origin == "--set output.pgn=true" && key == "output.pgn"),
            "{e:?}"
        );
        let e = Config::from_toml_str("[guiding]\nlobes = 3\n", "c.ckpt").unwrap_err();
        assert!(
            matches!(&e, ConfigError::UnknownKey { key, .. } if key == "guiding.lobes"),
            "{e:?}"
        );
        // A known key with a value of the wrong type is not an unknown key.
        let e = b
            .add_str("[render]\nspp = \"many\"\n", Path::new("z.toml"))
            .unwrap_err();
        assert!(
            matches!(&e, ConfigError::BadValue { origin, .. } if origin == "z.toml"),
            "{e:?}"
        );
        let e = b.add_str("[render\n", Path::new("w.toml")).unwrap_err();
        assert!(matches!(&e, ConfigError::Syntax { .. }), "{e:?}");
        assert!(e.to_string().starts_with("w.toml: invalid TOML: "), "{e}");
    }

    #[test]
    fn layers_and_set() {
        let mut b = ConfigBuilder::new();
        b.add_str(
            "[scene]\nfile = \"a.gltf\"\n[render]\nspp = 4\nwidth = 10\n",
            Path::new("dir/s.toml"),
        )
        .unwrap();
        b.add_str("[render]\nspp = 8\n", Path::new("other.toml"))
            .unwrap();
        b.set("integrator.kind=nee").unwrap();
        b.set("render.height = 20").unwrap();
        b.set("environment.color=[1, 2, 3]").unwrap();
        let c = b.build().unwrap();
        assert_eq!(c.render.spp, 8);
        assert_eq!(c.render.width, 10);
        assert_eq!(c.render.height, 20);
        assert_eq!(c.integrator.kind, IntegratorKind::Nee);
        assert_eq!(c.environment.color, [1.0, 2.0, 3.0]);
        assert_eq!(Path::new(&c.scene.file), Path::new("dir/a.gltf"));
        let mut b = ConfigBuilder::new();
        let e = b.set("render.spp=lots").unwrap_err();
        assert!(
            matches!(&e, ConfigError::BadValue { origin, .. } if origin == "--set render.spp=lots"),
            "{e:?}"
        );
        assert!(e.to_string().contains("render.spp"), "{e}");
        assert!(matches!(
            b.set("nokey").unwrap_err(),
            ConfigError::NotAnAssignment { .. }
        ));
        assert!(matches!(
            b.set("spp=4").unwrap_err(),
            ConfigError::BadKey { key, .. } if key == "spp"
        ));
        assert!(b.set("integrator.kind=fast").is_err());
    }

    #[test]
    fn validation() {
        let mut c = Config::default();
        c.render.width = 0;
        assert!(matches!(
            c.validate().unwrap_err(),
            ConfigError::Invalid { field, .. } if field == "render.width"
        ));
        let mut c = Config::default();
        c.render.spp = 0;
        assert!(c.validate().is_err());
        let mut s = Config::default();
        s.render.shard = "4/4".into();
        let e = s.validate().unwrap_err();
        assert!(matches!(e, ConfigError::Shard(_)), "{e:?}");
        assert!(
            e.to_string().starts_with("render.shard: expected \"I/N\""),
            "{e}"
        );
        c.render.time = 2.0;
        assert!(c.validate().is_ok());
    }

    /// A SCENE argument: a glTF path of any spelling becomes `scene.file` verbatim; anything
    /// but TOML or glTF is refused, naming the file.
    #[test]
    fn scene_layers_and_toml_strings() {
        for odd in [
            "a \"quoted\" name.gltf",
            "C:\\scenes\\x.glb",
            "line\nbreak.gltf",
            "üñï.gltf",
        ] {
            let mut b = ConfigBuilder::new();
            b.add_scene(Path::new(odd)).unwrap();
            let c: Config = toml::Value::Table(b.table).try_into().unwrap();
            assert_eq!(c.scene.file, odd);
        }
        let err = ConfigBuilder::new()
            .add_scene(Path::new("model.obj"))
            .unwrap_err();
        assert!(
            matches!(&err, ConfigError::NotAScene { path } if path == Path::new("model.obj")),
            "{err:?}"
        );
        let err = err.to_string();
        assert!(err.contains("model.obj") && err.contains(".gltf"), "{err}");
    }
}
