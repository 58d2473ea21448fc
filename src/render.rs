//! The render driver: loads and prepares a scene, runs progressive passes over the film with
//! rayon until the sample or time budget is spent (or the user interrupts), and reports.
//!
//! Every pass adds samples to every pixel ("swapped loop nesting"). A pass renders each row
//! into a copy of that row and the copies replace the film only when the whole pass finished,
//! so an interrupted, timed-out or failed pass is dropped cleanly, never half-counted.

use crate::accel::Accel;
use crate::config::Config;
use crate::film::{Film, Pixel};
use crate::integrator::{NoRecorder, PathTracer, RayCounts, Termination};
use crate::light::{LightSampler, LightSet};
use crate::sampling::SampleStream;
use crate::scene::gltf::LoadOptions;
use crate::scene::{Camera, Environment, EnvironmentMap, Scene, Texture, Wrap};
use glam::{Vec2, Vec4};
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Set by the Ctrl-C / SIGTERM handler; polled by the workers.
pub static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// A scene ready to render.
pub struct Prepared {
    pub scene: Scene,
    pub accel: Accel,
    pub lights: LightSet,
    pub light_sampler: LightSampler,
    pub camera: Camera,
    pub load_time: Duration,
}

/// Loads the environment the config describes.
fn load_environment(config: &Config) -> Result<Option<Environment>, String> {
    let e = &config.environment;
    if !e.map.is_empty() {
        let path = Path::new(&e.map);
        let (w, h, px) =
            crate::film::output::read_exr_rgb(path).map_err(|m| format!("environment.map: {m}"))?;
        if w == 0 || h == 0 {
            return Err(format!(
                "environment.map {}: the image is empty",
                path.display()
            ));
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
pub fn prepare(config: &Config) -> Result<Prepared, String> {
    if config.scene.file.is_empty() {
        return Err("no scene file: give a .gltf/.glb or set scene.file in the TOML".into());
    }
    let start = Instant::now();
    let options = LoadOptions {
        lumens_per_watt: config.scene.lumens_per_watt,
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
) -> Result<Prepared, String> {
    let camera = scene
        .select_camera(&config.scene.camera)
        .map_err(|e| format!("scene.camera: {e}"))?;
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

/// The summary of a render.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RenderStats {
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    pub samples: u64,
    pub passes: u32,
    pub render_seconds: f64,
    pub load_seconds: f64,
    pub bvh_build_seconds: f64,
    /// The light selection strategy in use (`auto` resolved).
    pub light_sampler: String,
    /// Build time and heap memory of the light hierarchy (0 unless `bvh` is in use).
    pub light_bvh_build_seconds: f64,
    pub light_bvh_bytes: usize,
    pub samples_per_second: f64,
    pub rays: RayCounts,
    pub peak_memory_bytes: u64,
    pub triangles: usize,
    pub lights: usize,
    pub interrupted: bool,
    pub stop_reason: String,
    pub mean_radiance: [f32; 3],
}

/// The outcome: the film (always, whatever happened) and what happened.
pub struct RenderResult {
    pub film: Film,
    pub stats: RenderStats,
    /// A worker failure; the film holds every pass completed before it.
    pub error: Option<String>,
}

/// Peak resident memory of this process (Linux `VmHWM`), 0 where unknown.
pub fn peak_memory_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<u64>().ok())
                    .map(|kb| kb * 1024)
            })
        })
        .unwrap_or(0)
}

/// Renders one camera sample of pixel (x, y).
#[allow(clippy::too_many_arguments)]
#[inline]
fn render_sample(
    tracer: &PathTracer,
    camera: &Camera,
    w: u32,
    h: u32,
    x: u32,
    y: u32,
    index: u32,
    seed: u64,
    counts: &mut RayCounts,
    px: &mut Pixel,
) {
    let mut stream = SampleStream::new(seed, y * w + x, index);
    let jitter = stream.next_2d();
    let (o, d) = camera.generate_ray(Vec2::new(x as f32 + jitter.x, y as f32 + jitter.y), w, h);
    let ray = crate::accel::Ray::new(o, d, f32::INFINITY);
    let r = tracer.li(ray, &mut stream, counts, &mut NoRecorder);
    px.add(r.radiance, r.albedo, r.normal, r.depth);
}

/// Options of a render that are not part of the scene's config.
pub struct RenderControl {
    pub progress: bool,
}

/// Runs the passes.
pub fn render(prepared: &Prepared, config: &Config, control: &RenderControl) -> RenderResult {
    let (w, h) = (config.render.width, config.render.height);
    let mut film = Film::new(w, h);
    let tracer = PathTracer::new(
        &prepared.scene,
        &prepared.accel,
        &prepared.lights,
        &prepared.light_sampler,
        config.integrator.kind,
        config.integrator.max_depth,
        Termination::new(config.integrator.rr, config.integrator.rr_depth),
    );
    let target = if config.render.spp == 0 {
        u32::MAX
    } else {
        config.render.spp
    };
    let budget = (config.render.time > 0.0).then(|| Duration::from_secs_f64(config.render.time));
    let seed = config.render.seed;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.render.threads)
        .build();
    let pool = match pool {
        Ok(p) => p,
        Err(e) => {
            return RenderResult {
                film,
                stats: RenderStats::default(),
                error: Some(format!("cannot start worker threads: {e}")),
            };
        }
    };
    let bar = if control.progress && std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        let len = if target != u32::MAX {
            target as u64
        } else {
            budget.map(|b| b.as_millis() as u64).unwrap_or(0)
        };
        let b = indicatif::ProgressBar::new(len);
        let template = if target != u32::MAX {
            "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} spp  {msg}  ETA {eta}"
        } else {
            "{spinner} [{elapsed_precise}] {wide_bar} {msg}"
        };
        if let Ok(style) = indicatif::ProgressStyle::with_template(template) {
            b.set_style(style);
        }
        Some(b)
    } else {
        None
    };

    let start = Instant::now();
    let deadline = budget.map(|b| start + b);
    let mut done: u32 = 0;
    let mut passes = 0u32;
    let mut counts = RayCounts::default();
    let mut pass_spp: u32 = 1;
    let mut seconds_per_spp: Option<f64> = None;
    let mut error = None;
    let mut stop_reason = "sample budget reached";
    let rows: Vec<u32> = (0..h).collect();
    loop {
        if done >= target {
            break;
        }
        if INTERRUPTED.load(Ordering::Relaxed) {
            stop_reason = "interrupted";
            break;
        }
        let mut n = pass_spp.min(target - done);
        if let Some(dl) = deadline {
            let now = Instant::now();
            if now >= dl {
                stop_reason = "time budget reached";
                break;
            }
            if let Some(sps) = seconds_per_spp {
                let remaining = (dl - now).as_secs_f64();
                let fits = (remaining / sps).floor();
                if fits < 1.0 {
                    // Not even one more sample per pixel fits: stop at the budget instead of
                    // overrunning it.
                    stop_reason = "time budget reached";
                    break;
                }
                n = n.min(fits as u32).max(1);
            }
        }
        let pass_start = Instant::now();
        let base = done;
        let abort = || {
            INTERRUPTED.load(Ordering::Relaxed)
                || deadline.is_some_and(|dl| Instant::now() >= dl + Duration::from_millis(200))
        };
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.install(|| {
                rows.par_iter()
                    .map(|&y| {
                        if abort() {
                            return None;
                        }
                        let mut row: Vec<Pixel> =
                            film.pixels[(y * w) as usize..((y + 1) * w) as usize].to_vec();
                        let mut c = RayCounts::default();
                        for (x, px) in row.iter_mut().enumerate() {
                            for s in 0..n {
                                render_sample(
                                    &tracer,
                                    &prepared.camera,
                                    w,
                                    h,
                                    x as u32,
                                    y,
                                    base + s,
                                    seed,
                                    &mut c,
                                    px,
                                );
                            }
                        }
                        Some((row, c))
                    })
                    .collect::<Vec<_>>()
            })
        }));
        let rows_out = match result {
            Ok(r) => r,
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "unknown panic".into());
                error = Some(format!(
                    "a render worker failed ({msg}); the image holds the {done} spp completed before it"
                ));
                stop_reason = "worker failure";
                break;
            }
        };
        if rows_out.iter().any(Option::is_none) {
            stop_reason = if INTERRUPTED.load(Ordering::Relaxed) {
                "interrupted"
            } else {
                "time budget reached"
            };
            break;
        }
        for (y, r) in rows_out.into_iter().enumerate() {
            let (row, c) = r.expect("checked above");
            film.row_mut(y as u32).copy_from_slice(&row);
            counts.add(&c);
        }
        done += n;
        passes += 1;
        let dt = pass_start.elapsed().as_secs_f64();
        let sps = dt / n as f64;
        seconds_per_spp = Some(match seconds_per_spp {
            Some(old) => 0.5 * (old + sps),
            None => sps,
        });
        // Grow passes towards about half a second each: responsive progress and interrupts,
        // little per-pass overhead.
        let ideal = (0.5 / sps.max(1e-9)).clamp(1.0, 1e6) as u32;
        pass_spp = ideal.min(pass_spp.saturating_mul(2)).max(1);
        if let Some(b) = &bar {
            let elapsed = start.elapsed().as_secs_f64();
            let rate = film.total_samples() as f64 / elapsed.max(1e-9);
            b.set_message(format!("{:.2} Msamples/s, pass {passes}", rate / 1e6));
            if target != u32::MAX {
                b.set_position(done as u64);
            } else {
                b.set_position(start.elapsed().as_millis() as u64);
            }
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let render_seconds = start.elapsed().as_secs_f64();
    let samples = film.total_samples();
    let mean = film.mean();
    let stats = RenderStats {
        width: w,
        height: h,
        spp: done,
        samples,
        passes,
        render_seconds,
        load_seconds: prepared.load_time.as_secs_f64(),
        bvh_build_seconds: prepared.accel.build_time.as_secs_f64(),
        light_sampler: prepared.light_sampler.name().to_string(),
        light_bvh_build_seconds: prepared
            .light_sampler
            .bvh()
            .map_or(0.0, |b| b.build_time().as_secs_f64()),
        light_bvh_bytes: prepared.light_sampler.bvh().map_or(0, |b| b.memory_bytes()),
        samples_per_second: samples as f64 / render_seconds.max(1e-9),
        rays: counts,
        peak_memory_bytes: peak_memory_bytes(),
        triangles: prepared.scene.mesh.triangles.len(),
        lights: prepared.lights.len(),
        interrupted: stop_reason == "interrupted",
        stop_reason: stop_reason.to_string(),
        mean_radiance: mean.to_array(),
    };
    RenderResult { film, stats, error }
}

/// Writes the EXR, the PNG preview and the stats JSON that the config asks for.
pub fn write_outputs(result: &RenderResult, config: &Config) -> Result<Vec<String>, String> {
    let mut written = Vec::new();
    let exr = config.output_path();
    crate::film::output::write_exr(&result.film, &config.output.aovs, &exr)?;
    written.push(exr.display().to_string());
    if config.output.png {
        let png = exr.with_extension("png");
        crate::film::output::write_png(
            &result.film,
            config.output.exposure,
            config.output.tonemap,
            &png,
        )?;
        written.push(png.display().to_string());
    }
    if !config.output.stats.is_empty() {
        let path = Path::new(&config.output.stats);
        let json = serde_json::to_string_pretty(&result.stats).map_err(|e| e.to_string())?;
        std::fs::write(path, json)
            .map_err(|e| format!("cannot write the stats {}: {e}", path.display()))?;
        written.push(path.display().to_string());
    }
    Ok(written)
}
