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
            Termination::new(config.integrator.rr, config.integrator.rr_depth),
        )
    }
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
    /// Radiance samples rejected at the film as NaN, infinite or negative.
    pub invalid_samples: u64,
    pub triangles: usize,
    pub lights: usize,
    pub interrupted: bool,
    pub stop_reason: String,
    pub mean_radiance: [f32; 3],
    /// Adaptive renders: share of converged pixels and mean error estimate at the end.
    pub converged_share: Option<f32>,
    pub mean_error: Option<f32>,
    /// Adaptive renders: seconds spent estimating errors and planning passes.
    pub adaptive_seconds: Option<f64>,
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

/// Traces sample `index` of pixel (x, y): the camera jitter and every later dimension come from
/// the sample's own stream, so the render and `--debug-pixel` trace the very same path.
#[allow(clippy::too_many_arguments)]
#[inline]
fn trace_sample<R: crate::integrator::PathRecorder>(
    tracer: &PathTracer,
    camera: &Camera,
    (w, h): (u32, u32),
    (x, y): (u32, u32),
    index: u32,
    seed: u64,
    counts: &mut RayCounts,
    recorder: &mut R,
) -> crate::integrator::path::SampleResult {
    let mut stream = SampleStream::new(seed, y * w + x, index);
    let jitter = stream.next_2d();
    let (o, d) = camera.generate_ray(Vec2::new(x as f32 + jitter.x, y as f32 + jitter.y), w, h);
    let ray = crate::accel::Ray::new(o, d, f32::INFINITY);
    tracer.li(ray, &mut stream, counts, recorder)
}

/// Renders one camera sample of pixel (x, y) into `px`.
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
    let r = trace_sample(
        tracer,
        camera,
        (w, h),
        (x, y),
        index,
        seed,
        counts,
        &mut NoRecorder,
    );
    px.add(r.radiance, r.albedo, r.normal, r.depth);
}

/// Re-traces sample `index` of pixel (x, y) exactly as the render does, handing every vertex
/// to `recorder` (for `--debug-pixel`). Returns the sample's radiance.
pub fn trace_pixel<R: crate::integrator::PathRecorder>(
    prepared: &Prepared,
    config: &Config,
    x: u32,
    y: u32,
    index: u32,
    recorder: &mut R,
) -> glam::Vec3 {
    let size = (config.render.width, config.render.height);
    let tracer = prepared.tracer(config);
    let mut counts = RayCounts::default();
    trace_sample(
        &tracer,
        &prepared.camera,
        size,
        (x, y),
        index,
        config.render.seed,
        &mut counts,
        recorder,
    )
    .radiance
}

/// Options of a render that are not part of the scene's config.
/// A callback after each completed pass: (film, render seconds so far, spp done).
pub type PassObserver<'a> = dyn FnMut(&Film, f64, u32) + 'a;

#[derive(Default)]
pub struct RenderControl<'a> {
    /// Show a progress bar (only when stderr is a terminal).
    pub progress: bool,
    /// Called after every completed pass with the film, the render time so far in seconds
    /// (time spent inside the observer excluded, and added to any time budget) and the spp
    /// done. Used for convergence snapshots.
    pub observer: Option<&'a mut PassObserver<'a>>,
    /// Longest wanted pass in seconds (0 = the default, 0.5 s); shorter passes give finer
    /// snapshots at a small cost per pass.
    pub max_pass_seconds: f64,
    /// Continue from a checkpoint's film and driver state instead of an empty film.
    pub resume: Option<(Film, crate::checkpoint::DriverState)>,
    /// Write a checkpoint here at the end, and every `.1` seconds (0 = only at the end).
    pub checkpoint: Option<(std::path::PathBuf, f64)>,
}

impl RenderControl<'_> {
    /// No progress bar, no observer.
    pub fn quiet() -> Self {
        Self::default()
    }
}

/// Runs the passes.
pub fn render(prepared: &Prepared, config: &Config, mut control: RenderControl) -> RenderResult {
    let (w, h) = (config.render.width, config.render.height);
    let resume = control.resume.take();
    let resumed_state = resume.as_ref().map(|r| r.1).unwrap_or_default();
    let mut film = match resume {
        Some((f, _)) if f.width == w && f.height == h => f,
        Some((f, _)) => {
            return RenderResult {
                film: Film::new(w, h),
                stats: RenderStats::default(),
                error: Some(format!(
                    "the checkpoint's film is {}×{} but the render is {w}×{h}",
                    f.width, f.height
                )),
            };
        }
        None => Film::new(w, h),
    };
    let tracer = prepared.tracer(config);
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

    let mut start = Instant::now();
    let mut deadline = budget.map(|b| start + b);
    let max_pass = if control.max_pass_seconds > 0.0 {
        control.max_pass_seconds
    } else {
        0.5
    };
    let n_pixels = (w as u64) * (h as u64);
    let adaptive = config.adaptive.enabled.then(|| config.adaptive.resolve());
    // The sample budget: spp per pixel, or (adaptive) spp × pixels in total.
    let total_budget: u64 = if target == u32::MAX {
        u64::MAX
    } else {
        target as u64 * n_pixels
    };
    let mut done: u32 = film.min_spp();
    let mut passes = 0u32;
    // Adaptive passes done (the allocation's rounding hash uses it; restored on resume).
    let mut adaptive_passes = resumed_state.passes;
    let mut counts = RayCounts::default();
    let mut pass_spp: u32 = 1;
    // Multiplier of the adaptive pass budget under a time budget (1 otherwise, so that a
    // sample-budget render is the same whatever the machine's speed).
    let mut adaptive_scale: f64 = 1.0;
    let mut seconds_per_sample: Option<f64> = None;
    let mut error = None;
    let mut stop_reason = "sample budget reached";
    let mut last_plan_info = (0.0f32, f32::INFINITY);
    let mut adaptive_time = Duration::ZERO;
    let mut last_active = if resumed_state.last_active > 0 {
        resumed_state.last_active as usize
    } else {
        n_pixels as usize
    };
    let mut last_checkpoint = Instant::now();
    let mut checkpoint_error: Option<String> = None;
    let write_checkpoint =
        |film: &Film, passes: u32, last_active: usize, seconds: f64| -> Result<(), String> {
            match &control.checkpoint {
                Some((path, _)) => crate::checkpoint::write(
                    path,
                    config,
                    film,
                    &crate::checkpoint::DriverState {
                        passes,
                        last_active: last_active as u64,
                        seconds: resumed_state.seconds + seconds,
                    },
                ),
                None => Ok(()),
            }
        };
    let rows: Vec<u32> = (0..h).collect();
    loop {
        let spent = film.total_samples();
        if spent >= total_budget || (adaptive.is_none() && done >= target) {
            break;
        }
        if INTERRUPTED.load(Ordering::Relaxed) {
            stop_reason = "interrupted";
            break;
        }
        let now = Instant::now();
        let remaining_time = deadline.map(|dl| dl.saturating_duration_since(now).as_secs_f64());
        if remaining_time == Some(0.0) {
            stop_reason = "time budget reached";
            break;
        }
        // Plan the pass: per-pixel sample counts.
        let plan: Vec<u32>;
        let mut pass_total: u64;
        // Adaptive renders start with uniform passes up to min_spp (time-sized like any
        // uniform pass), then plan by error.
        let warmup_target = adaptive.map(|a| a.min_spp.min(target));
        let mode = match (adaptive, warmup_target) {
            (Some(a), Some(wt)) if done >= wt => Some(a),
            _ => None,
        };
        match mode {
            None => {
                let cap = warmup_target.unwrap_or(target);
                let mut n = pass_spp.min(cap - done).min(target - done);
                if let (Some(rem), Some(sps)) = (remaining_time, seconds_per_sample) {
                    // Size the pass to end at the deadline (at least one sample per pixel).
                    let fits = (rem / (sps * n_pixels as f64)).ceil().max(1.0);
                    n = n.min(fits as u32).max(1);
                }
                plan = Vec::new();
                pass_total = n as u64 * n_pixels;
                pass_spp = n;
            }
            Some(a) => {
                let t_plan = Instant::now();
                // The active set of the previous plan sizes this pass's budget.
                let active = last_active;
                let budget_samples =
                    ((a.step as f64 * active as f64 * adaptive_scale).ceil() as u64).max(1);
                let mut budget_samples = budget_samples.min(total_budget - spent);
                if let (Some(rem), Some(sps)) = (remaining_time, seconds_per_sample) {
                    budget_samples = budget_samples.min(((rem / sps).ceil() as u64).max(1));
                }
                let p =
                    crate::film::adaptive::plan(&film, &a, budget_samples, adaptive_passes, seed);
                adaptive_passes += 1;
                last_plan_info = (p.converged_share, p.mean_error);
                last_active = p.active.max(1);
                adaptive_time += t_plan.elapsed();
                if p.active == 0 {
                    stop_reason = "every pixel converged";
                    break;
                }
                if p.total == 0 {
                    break; // the sample budget is spent
                }
                pass_total = p.total;
                plan = p.samples;
            }
        }
        let pass_start = Instant::now();
        // A pass that overruns the deadline by more than this is dropped whole.
        let slack = Duration::from_secs_f64(
            (0.02 * config.render.time)
                .max(2.0 * seconds_per_sample.unwrap_or(0.0) * pass_total as f64)
                .max(0.1),
        );
        let hard_deadline = deadline.map(|d| d + slack);
        let abort = || {
            INTERRUPTED.load(Ordering::Relaxed)
                || hard_deadline.is_some_and(|dl| Instant::now() >= dl)
        };
        let uniform_n = pass_spp;
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.install(|| {
                rows.par_iter()
                    .map(|&y| {
                        if abort() {
                            return None;
                        }
                        let start_i = (y * w) as usize;
                        let mut row: Vec<Pixel> =
                            film.pixels[start_i..start_i + w as usize].to_vec();
                        let mut c = RayCounts::default();
                        for (x, px) in row.iter_mut().enumerate() {
                            let n = if plan.is_empty() {
                                uniform_n
                            } else {
                                plan[start_i + x]
                            };
                            for _ in 0..n {
                                let index = px.next_index();
                                render_sample(
                                    &tracer,
                                    &prepared.camera,
                                    w,
                                    h,
                                    x as u32,
                                    y,
                                    index,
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
                    "a render worker failed ({msg}); the image holds the {} samples completed before it",
                    film.total_samples()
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
        if mode.is_none() {
            done += pass_spp;
        } else {
            done = film.min_spp();
        }
        pass_total = pass_total.max(1);
        passes += 1;
        let dt = pass_start.elapsed().as_secs_f64();
        let sps = dt / pass_total as f64;
        seconds_per_sample = Some(match seconds_per_sample {
            Some(old) => 0.5 * (old + sps),
            None => sps,
        });
        // Grow passes towards `max_pass` seconds each: responsive progress and interrupts,
        // little per-pass overhead.
        let per_spp = sps * n_pixels as f64;
        let ideal = (max_pass / per_spp.max(1e-12)).clamp(1.0, 1e6) as u32;
        pass_spp = ideal.min(pass_spp.saturating_mul(2)).max(1);
        if budget.is_some()
            && let Some(a) = adaptive
        {
            let active = last_active as f64;
            let ideal = max_pass / (sps.max(1e-12) * a.step as f64 * active);
            adaptive_scale = ideal.clamp(0.25, (adaptive_scale * 2.0).max(1.0));
        }
        if let Some((_, every)) = &control.checkpoint
            && *every > 0.0
            && last_checkpoint.elapsed().as_secs_f64() >= *every
        {
            let t0 = Instant::now();
            if let Err(e) = write_checkpoint(
                &film,
                adaptive_passes,
                last_active,
                t0.duration_since(start).as_secs_f64(),
            ) {
                checkpoint_error = Some(e);
            }
            last_checkpoint = Instant::now();
            // Writing is not render time.
            let spent = t0.elapsed();
            start += spent;
            deadline = deadline.map(|d| d + spent);
        }
        if let Some(observe) = control.observer.as_mut() {
            let t0 = Instant::now();
            observe(&film, t0.duration_since(start).as_secs_f64(), done);
            // The observer's time is not render time: shift the clock and the budget.
            let spent = t0.elapsed();
            start += spent;
            deadline = deadline.map(|d| d + spent);
        }
        if let Some(b) = &bar {
            let elapsed = start.elapsed().as_secs_f64();
            let rate = film.total_samples() as f64 / elapsed.max(1e-9);
            let mut msg = format!("{:.2} Msamples/s, pass {passes}", rate / 1e6);
            if adaptive.is_some() {
                msg += &format!(
                    ", {:.1}% converged, mean error {:.4}",
                    100.0 * last_plan_info.0,
                    last_plan_info.1
                );
            }
            b.set_message(msg);
            if target != u32::MAX {
                let pos = if adaptive.is_some() {
                    film.total_samples() / n_pixels
                } else {
                    done as u64
                };
                b.set_position(pos);
            } else {
                b.set_position(start.elapsed().as_millis() as u64);
            }
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let render_seconds = start.elapsed().as_secs_f64();
    if control.checkpoint.is_some()
        && let Err(e) = write_checkpoint(&film, adaptive_passes, last_active, render_seconds)
    {
        checkpoint_error = Some(e);
    }
    if error.is_none() {
        error = checkpoint_error;
    }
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
        invalid_samples: film.invalid_samples(),
        triangles: prepared.scene.mesh.triangles.len(),
        lights: prepared.lights.len(),
        interrupted: stop_reason == "interrupted",
        stop_reason: stop_reason.to_string(),
        mean_radiance: mean.to_array(),
        converged_share: adaptive.map(|_| last_plan_info.0),
        mean_error: adaptive.map(|_| last_plan_info.1),
        adaptive_seconds: adaptive.map(|_| adaptive_time.as_secs_f64()),
    };
    RenderResult { film, stats, error }
}

/// Writes the EXR, the PNG preview and the stats JSON that the config asks for.
pub fn write_outputs(result: &RenderResult, config: &Config) -> Result<Vec<String>, String> {
    let mut written = Vec::new();
    let exr = config.output_path();
    let mut aovs = config.output.aovs.clone();
    if result.stats.invalid_samples > 0 && !aovs.contains(&crate::film::output::Aov::Invalid) {
        aovs.push(crate::film::output::Aov::Invalid);
    }
    if config.adaptive.enabled {
        for a in [
            crate::film::output::Aov::Spp,
            crate::film::output::Aov::Error,
        ] {
            if !aovs.contains(&a) {
                aovs.push(a);
            }
        }
    }
    crate::film::output::write_exr(&result.film, &aovs, config.adaptive.estimator, &exr)?;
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
    if !config.output.spp_map.is_empty() {
        let path = Path::new(&config.output.spp_map);
        crate::film::output::write_spp_map(&result.film, path)?;
        written.push(path.display().to_string());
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
