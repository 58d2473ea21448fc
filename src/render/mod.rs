//! The render driver: runs progressive passes over the film with rayon until the sample or
//! time budget is spent, every pixel converged or the user cancels, and reports.
//!
//! # Shape, and where a new technique plugs in
//! - [`prepare`]: config → scene → BVH and light structures (once).
//! - [`plan`]: the next pass's per-pixel sample counts (uniform, adaptive, or the fixed
//!   training schedule while a learner learns).
//! - [`pass`]: one pass in parallel, returning rows, ray counts, the film's tally and per-row
//!   learner recorders; [`pass::Films`] holds the image and the back buffer a pass renders
//!   into (none for a render's first pass, which renders in place into the blank film).
//! - [`learner`]: the hook a learning technique implements ([`Learner`]): a recorder per worker
//!   task, an update after each pass (counted as render time), the tracer configuration for the
//!   next pass, checkpoint state. The driver knows no learner by name; [`render`] picks the
//!   one the config asks for.
//! - this module: `begin` (film, pool, planner), the loop in [`render_with`] — plan, run,
//!   learn, checkpoint, observe — and `finish` (last checkpoint, summary). A
//!   learning render's film also weights its stages (each training pass, then the rest) by
//!   inverse variance (`film::stages`): a stage ends after every pass the learner learned from.
//!
//! Every pass adds samples to every planned pixel in sample-index order, so a render with a
//! sample budget is a function of the seed and the sample count, whatever the thread count.

pub mod guiding;
pub mod learner;
pub mod pass;
pub mod plan;
pub mod prepare;
mod progress;

pub use learner::{Learner, LearnerStats, NoLearner};
pub use prepare::{PrepareError, Prepared, prepare, prepare_scene};

use crate::config::Config;
use crate::film::{Film, Tally};
use crate::integrator::{PathContext, RayCounts};
use crate::shard::Shard;
use pass::{PassEnd, PassFailure, PassInput, RowOrder};
use plan::Planner;
use serde::Serialize;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Cancels renders: cheap to clone, shared with a Ctrl-C handler or another thread.
#[derive(Clone, Debug, Default)]
pub struct CancelToken(Arc<AtomicBool>);

impl CancelToken {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    #[inline]
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Why a render stopped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum StopReason {
    #[default]
    SampleBudget,
    TimeBudget,
    Converged,
    Interrupted,
    WorkerFailure,
}

impl StopReason {
    pub fn as_str(self) -> &'static str {
        match self {
            StopReason::SampleBudget => "sample budget reached",
            StopReason::TimeBudget => "time budget reached",
            StopReason::Converged => "every pixel converged",
            StopReason::Interrupted => "interrupted",
            StopReason::WorkerFailure => "worker failure",
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for StopReason {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// The summary of a render.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RenderStats {
    pub width: u32,
    pub height: u32,
    /// Samples every pixel has at least (the fewest of any pixel; adaptive renders give
    /// some pixels more).
    pub spp: u32,
    /// Samples per pixel on average (`samples` / pixels): the figure the summary line prints.
    pub mean_spp: f64,
    /// Samples in the film, a resumed checkpoint's included.
    pub samples: u64,
    pub passes: u32,
    pub render_seconds: f64,
    pub load_seconds: f64,
    pub bvh_build_seconds: f64,
    /// The light selection strategy in use (`auto` resolved).
    pub light_sampler: String,
    /// Why `auto` chose it: the pilot's figures (`None` for an explicit strategy).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub light_choice: Option<String>,
    /// Build time and heap memory of the light hierarchy (0 unless `bvh` is in use).
    pub light_bvh_build_seconds: f64,
    pub light_bvh_bytes: usize,
    /// Samples rendered by this run (a resumed checkpoint's excluded) per render second.
    pub samples_per_second: f64,
    pub rays: RayCounts,
    pub peak_memory_bytes: u64,
    /// Radiance samples rejected at the film as NaN, infinite or negative.
    pub invalid_samples: u64,
    pub triangles: usize,
    pub lights: usize,
    pub interrupted: bool,
    pub stop_reason: StopReason,
    /// Rows of the last pass that were finished when the time budget cut it short, and are in
    /// the image (0: no pass was cut). The other rows lack that pass's samples: after a cut
    /// first pass they have none ([`pixels_without_samples`](Self::pixels_without_samples)).
    pub partial_pass_rows: u32,
    /// Pixels without a single sample (black in the image; the spp map shows where): only a
    /// render whose first pass the time budget cut has any.
    pub pixels_without_samples: u64,
    pub mean_radiance: [f32; 3],
    /// Adaptive renders: share of converged pixels and mean error estimate at the end.
    pub converged_share: Option<f32>,
    pub mean_error: Option<f32>,
    /// Adaptive renders: seconds spent estimating errors and planning passes.
    pub adaptive_seconds: Option<f64>,
    /// The learner in use (guiding, pixel estimates), if any: its update time is included in
    /// `render_seconds`.
    pub learner: Option<LearnerStats>,
    /// A learning render's stages, weighted by inverse variance in the image (`film::stages`;
    /// the last one still open at the end): samples per pixel and relative variance per
    /// sample of each checkerboard class. None: every sample weighs the same.
    pub stages: Option<Vec<crate::film::stages::StageRecord>>,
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

/// A callback after each completed pass: (film, render seconds so far, spp done).
pub type PassObserver<'a> = dyn FnMut(&Film, f64, u32) + 'a;

/// Options of a render that are not part of the scene's config.
#[derive(Default)]
pub struct RenderControl<'a> {
    /// Show progress: a bar when stderr is a terminal, else a line per pass.
    pub progress: bool,
    /// Called after every completed pass with the film, the render time so far in seconds
    /// (time spent inside the observer excluded, and added to any time budget: it is
    /// measurement, not rendering — a learner's updates, in contrast, are render time) and the
    /// spp done. Used for convergence snapshots.
    pub observer: Option<&'a mut PassObserver<'a>>,
    /// Longest wanted pass in seconds (0 = the default, 0.5 s); shorter passes give finer
    /// snapshots at a small cost per pass.
    pub max_pass_seconds: f64,
    /// Continue from a checkpoint's film and driver state instead of an empty film.
    pub resume: Option<(Film, crate::checkpoint::DriverState)>,
    /// Write a checkpoint here at the end, and every `.1` seconds (0 = only at the end).
    pub checkpoint: Option<(std::path::PathBuf, f64)>,
    /// Stops the render at the next row (the film keeps every completed pass).
    pub cancel: CancelToken,
}

impl RenderControl<'_> {
    /// No progress bar, no observer.
    pub fn quiet() -> Self {
        Self::default()
    }
}

/// Runs the passes with the learner the config asks for.
pub fn render(prepared: &Prepared, config: &Config, control: RenderControl) -> RenderResult {
    if let Some(mut learner) = learner_for(prepared, config) {
        return render_with(prepared, config, control, &mut learner);
    }
    render_with(prepared, config, control, &mut NoLearner)
}

/// Is guiding on, and can any vertex use it? Paths of at most two vertices (max_depth 1 or 2:
/// emitters and direct light only) never sample a direction that a field could improve.
pub fn guiding_applies(config: &Config) -> bool {
    config.guiding.enabled && !(0..=2).contains(&config.integrator.max_depth)
}

/// The film (fresh or resumed), the resumed driver state and the worker pool; or the result
/// of a render that could not start.
#[allow(clippy::result_large_err)] // returned once per render, never in a loop
fn start<L: Learner>(
    config: &Config,
    control: &mut RenderControl,
    learner: &mut L,
) -> Result<(Film, crate::checkpoint::DriverState, rayon::ThreadPool), RenderResult> {
    let (w, h) = (config.render.width, config.render.height);
    if let Err(e) = crate::memory::check_film(w, h) {
        return Err(failed(Film::new(0, 0), e.to_string()));
    }
    let resume = control.resume.take();
    let resumed = resume.as_ref().map(|r| r.1.clone()).unwrap_or_default();
    let film = match resume {
        Some((f, _)) if f.width == w && f.height == h => f,
        Some((f, _)) => {
            let e = format!(
                "the checkpoint's film is {}×{} but the render is {w}×{h}",
                f.width, f.height
            );
            return Err(failed(Film::new(0, 0), e));
        }
        None => Film::new(w, h),
    };
    if let Some(state) = &resumed.learner
        && let Err(e) = learner.restore(state)
    {
        return Err(failed(film, format!("the checkpoint's learner state: {e}")));
    }
    match rayon::ThreadPoolBuilder::new()
        .num_threads(worker_threads(config.render.threads))
        .build()
    {
        Ok(pool) => Ok((film, resumed, pool)),
        Err(e) => Err(failed(film, format!("cannot start worker threads: {e}"))),
    }
}

/// Worker threads beyond this many per core only slow a render down (thousands of them made
/// a machine unresponsive for minutes), so [`worker_threads`] caps a request there.
pub const MAX_THREADS_PER_CORE: usize = 4;

/// The worker threads a render uses for `requested` (`render.threads`): one per core for 0,
/// at most [`MAX_THREADS_PER_CORE`] per core otherwise. Thread counts never change the image.
pub fn worker_threads(requested: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    match requested {
        0 => cores,
        n => n.min(MAX_THREADS_PER_CORE * cores),
    }
}

/// A failed start: nothing rendered.
fn failed(film: Film, error: String) -> RenderResult {
    RenderResult {
        film,
        stats: RenderStats::default(),
        error: Some(error),
    }
}

/// What a render runs with, from its start to its summary.
struct Run {
    films: pass::Films,
    /// The driver state a resumed checkpoint brought (default: none).
    resumed: crate::checkpoint::DriverState,
    pool: rayon::ThreadPool,
    planner: Planner,
    budget: Option<Duration>,
    shard: Shard,
    /// The scene's fingerprint, for checkpoints (empty without them).
    scene: String,
    /// Samples the checkpoint brought: not rendered now, so not in this run's samples/s.
    resumed_samples: u64,
}

/// How the pass loop ended, and what it did.
struct Ended {
    stop_reason: StopReason,
    passes: u32,
    counts: RayCounts,
    /// Rows kept of a pass the time budget cut (0: none was cut).
    partial_pass_rows: u32,
    /// The error that stopped the render, and the last checkpoint write's.
    error: Option<String>,
    checkpoint_error: Option<String>,
}

/// Runs the passes with `learner` updated between them (the caller keeps what it learned).
pub fn render_with<L: Learner>(
    prepared: &Prepared,
    config: &Config,
    mut control: RenderControl,
    learner: &mut L,
) -> RenderResult {
    let mut run = match begin(prepared, config, &mut control, learner) {
        Ok(run) => run,
        Err(failure) => return *failure,
    };
    let progress = progress::Progress::new(control.progress, run.planner.target(), run.budget);
    let mut clock = Clock::new(run.budget);
    let (mut passes, mut counts, mut partial_pass_rows) = (0u32, RayCounts::default(), 0u32);
    let (mut error, mut checkpoint_error) = (None, None);
    let mut last_checkpoint = Instant::now();
    let base = prepared.tracer(config);
    let stop_reason = loop {
        if control.cancel.is_cancelled() {
            break StopReason::Interrupted;
        }
        let remaining = clock.remaining();
        if remaining == Some(0.0) {
            break StopReason::TimeBudget;
        }
        let (films, planner) = (&mut run.films, &mut run.planner);
        // On the pool, so the adaptive planning's per-pixel loops use the idle workers.
        let (plan, total) = match run
            .pool
            .install(|| planner.next(films.film(), films.tally(), remaining))
        {
            Ok(p) => p,
            Err(reason) => break reason,
        };
        let learning = learner.is_learning();
        let pass_start = Instant::now();
        let hard_deadline = (clock.deadline).map(|d| d + planner.slack(total, config.render.time));
        let cancel = &control.cancel;
        let abort =
            || cancel.is_cancelled() || hard_deadline.is_some_and(|dl| Instant::now() >= dl);
        learner.before_pass(total);
        let mut tracer = base.clone();
        learner.configure(&mut tracer);
        let input = PassInput {
            tracer: &tracer,
            camera: &prepared.camera,
            seed: config.render.seed,
            qmc_dimensions: crate::integrator::path::qmc_dimensions(config.integrator.sampler),
            pass: passes,
            shard: run.shard,
        };
        let order = row_order(remaining, planner.seconds_per_sample(), total);
        // A pass the time budget cut keeps its finished rows (finished work); the render ends
        // there (the pass is not counted, nor learned from).
        let keep_cut = || run.budget.is_some() && !cancel.is_cancelled();
        let end = if learning {
            let job = pass::PassJob {
                plan: &plan,
                input: &input,
                learner: &*learner,
                order,
                abort: &abort,
            };
            films.run(&run.pool, &job, keep_cut)
        } else {
            // Nothing learns from this pass: the plain path loop, without recorders.
            let frozen = learner::Frozen(&*learner);
            let job = pass::PassJob {
                plan: &plan,
                input: &input,
                learner: &frozen,
                order,
                abort: &abort,
            };
            films.run(&run.pool, &job, keep_cut).without_recorders()
        };
        let out = match end {
            PassEnd::Completed(out) => out,
            PassEnd::Cut(cut) => {
                counts.add(&cut.counts);
                partial_pass_rows = cut.rows_done();
                break StopReason::TimeBudget;
            }
            PassEnd::Dropped(failure) => {
                let (reason, e) = stop_for(failure, cancel, films.film());
                error = e;
                break reason;
            }
        };
        if learning {
            // The learner changes the distributions after a training pass: a stage ends.
            films.close_stage();
        }
        counts.add(&out.counts);
        passes += 1;
        let seconds = pass_start.elapsed().as_secs_f64();
        planner.completed(films.tally(), total, seconds, learning);
        // Learning is render time: it is inside the clock and the budget. After the last
        // pass nothing would use it, unless a checkpoint keeps the learner for a resume
        // (which must continue as an uninterrupted render would have).
        let last = planner.budget_spent(films.tally()) || clock.remaining() == Some(0.0);
        if !last || control.checkpoint.is_some() {
            learner.after_pass(films.film(), out.recorders, planner.done);
        }
        if let Some(e) =
            run.io(config)
                .periodic(&mut control, &mut clock, &mut last_checkpoint, learner)
        {
            checkpoint_error = Some(e);
        }
        progress.update(&status(&run, passes, &clock));
    };
    progress.finish();
    let ended = Ended {
        stop_reason,
        passes,
        counts,
        partial_pass_rows,
        error,
        checkpoint_error,
    };
    finish(prepared, config, &control, run, ended, clock, learner)
}

/// A render's start: its film (new or resumed), the learner's restored state, the pool, the
/// planner and the stages; or, if it cannot start, the failed result.
fn begin<L: Learner>(
    prepared: &Prepared,
    config: &Config,
    control: &mut RenderControl,
    learner: &mut L,
) -> Result<Run, Box<RenderResult>> {
    let resumed_film = control.resume.is_some();
    let (film, resumed, pool) = start(config, control, learner).map_err(Box::new)?;
    // The film's sample counts (a new film's are known: it is not read, so its zeroed pages
    // stay unmapped until a pass writes them; read first, each page would fault twice, the
    // second time flushing every core's TLB).
    let tally = if resumed_film {
        film.tally()
    } else {
        Tally::blank(film.pixels.len() as u64)
    };
    let planner = Planner::from_config(&tally, config, control.max_pass_seconds, &resumed);
    let shard = crate::shard::Shard::parse(&config.render.shard).unwrap_or(Shard::WHOLE);
    let mut run = Run {
        films: pass::Films::new(film, tally),
        resumed,
        pool,
        planner,
        budget: (config.render.time > 0.0).then(|| Duration::from_secs_f64(config.render.time)),
        shard,
        // Checkpoints say which scene they are of (shards of others are refused by the
        // merge); computed before the render clock starts.
        scene: (control.checkpoint.as_ref())
            .map_or_else(String::new, |_| prepared.scene.fingerprint()),
        resumed_samples: tally.samples,
    };
    start_stages(&mut run.films, config, shard, &*learner);
    Ok(run)
}

impl Run {
    /// What the between-pass outputs read.
    fn io<'a>(&'a self, config: &'a Config) -> PassIo<'a> {
        PassIo {
            config,
            film: self.films.film(),
            tally: self.films.tally(),
            planner: &self.planner,
            resumed: &self.resumed,
            scene: &self.scene,
        }
    }
}

/// A render's end: the last checkpoint and the summary.
fn finish<L: Learner>(
    prepared: &Prepared,
    config: &Config,
    control: &RenderControl,
    run: Run,
    ended: Ended,
    clock: Clock,
    learner: &L,
) -> RenderResult {
    let render_seconds = clock.start.elapsed().as_secs_f64();
    let stop_reason = ended.stop_reason;
    let last = run
        .io(config)
        .last(control, run.shard, stop_reason, render_seconds, learner);
    let error = ended.error.or(last).or(ended.checkpoint_error);
    // On the pool: the summary's per-pixel loops (the image mean) use the workers.
    let stats = run.pool.install(|| {
        let counts = RunCounts {
            passes: ended.passes,
            rays: ended.counts,
            render_seconds,
        };
        summary(prepared, &run.films, &run.planner, counts, learner)
    });
    let resumed_samples = run.resumed_samples;
    RenderResult {
        stats: RenderStats {
            partial_pass_rows: ended.partial_pass_rows,
            stop_reason,
            interrupted: stop_reason == StopReason::Interrupted,
            // This run's samples only: a resumed checkpoint's were rendered before the clock.
            samples_per_second: (stats.samples - resumed_samples.min(stats.samples)) as f64
                / render_seconds.max(1e-9),
            ..stats
        },
        film: run.films.into_film(),
        error,
    }
}

/// A learning render weights its stages by inverse variance (`film::stages`): from its first
/// sample (a resumed one brings its stages along), over the whole image only, and where its
/// state fits in memory (else every sample weighs the same).
fn start_stages<L: Learner>(films: &mut pass::Films, config: &Config, shard: Shard, learner: &L) {
    let stage_bytes = films.tally().pixels * crate::film::stages::Stages::PIXEL_BYTES as u64;
    if learner.is_learning()
        && config.guiding.combine == crate::config::StageCombine::InverseVariance
        && shard.is_whole()
        && films.tally().samples == 0
        && crate::memory::check_fits(stage_bytes, "stage weights").is_ok()
    {
        films.start_stages();
    }
}

/// The order a pass takes its rows in. A timed pass that may not fit the time left (the first
/// of a run, whose cost is not known yet, or one predicted to overrun) takes them in the
/// spread order: if the deadline cuts it, the rows it keeps are scattered over the image.
fn row_order(remaining: Option<f64>, seconds_per_sample: Option<f64>, total: u64) -> RowOrder {
    match (remaining, seconds_per_sample) {
        (Some(rem), Some(sps)) if sps * total as f64 <= rem => RowOrder::Natural,
        (Some(_), _) => RowOrder::Spread,
        (None, _) => RowOrder::Natural,
    }
}

/// What the between-pass outputs (periodic checkpoint, observer) read.
struct PassIo<'a> {
    config: &'a Config,
    film: &'a Film,
    tally: &'a Tally,
    planner: &'a Planner,
    resumed: &'a crate::checkpoint::DriverState,
    scene: &'a str,
}

impl PassIo<'_> {
    /// Writes a periodic checkpoint when one is due and calls the observer; neither counts as
    /// render time. Returns a checkpoint write error, if any.
    fn periodic<L: Learner>(
        &self,
        control: &mut RenderControl,
        clock: &mut Clock,
        last_checkpoint: &mut Instant,
        learner: &L,
    ) -> Option<String> {
        let mut error = None;
        if let Some((_, every)) = &control.checkpoint
            && *every > 0.0
            && last_checkpoint.elapsed().as_secs_f64() >= *every
        {
            let t0 = Instant::now();
            let state = driver_state(self.planner, self.resumed, clock.seconds_at(t0), learner);
            error = write_checkpoint(control, self.config, self.film, &state, self.scene).err();
            *last_checkpoint = Instant::now();
            clock.exclude(t0); // writing is not render time
        }
        if let Some(observe) = control.observer.as_mut() {
            let t0 = Instant::now();
            observe(self.film, clock.seconds_at(t0), self.planner.done);
            clock.exclude(t0); // the observer's time is measurement, not render time
        }
        error
    }

    /// The checkpoint at the end of a render. A film without a sample holds nothing to
    /// resume: an existing checkpoint is kept. A shard still leaves its file where there is
    /// none (the merge then names it unfinished).
    fn last<L: Learner>(
        &self,
        control: &RenderControl,
        shard: Shard,
        stop_reason: StopReason,
        render_seconds: f64,
        learner: &L,
    ) -> Option<String> {
        let (path, _) = control.checkpoint.as_ref()?;
        if self.tally.samples == 0 && (shard.is_whole() || path.exists()) {
            return None;
        }
        let state = crate::checkpoint::DriverState {
            stop_reason: stop_reason.as_str().to_string(),
            ..driver_state(self.planner, self.resumed, render_seconds, learner)
        };
        write_checkpoint(control, self.config, self.film, &state, self.scene).err()
    }
}

/// What the progress display shows after a pass.
fn status(run: &Run, passes: u32, clock: &Clock) -> progress::Status {
    let (film, samples, planner) = (run.films.film(), run.films.tally().samples, &run.planner);
    progress::Status {
        passes,
        spp: planner.done,
        mean_spp: samples as f64 / (film.width as f64 * film.height as f64).max(1.0),
        target: planner.target(),
        seconds: clock.start.elapsed().as_secs_f64(),
        new_samples: samples - run.resumed_samples.min(samples),
        adaptive: (planner.is_adaptive() && planner.adaptive_passes > 0)
            .then_some(planner.last_plan_info),
    }
}

/// Why a pass that failed stops the render, and the error to report.
fn stop_for(
    failure: PassFailure,
    cancel: &CancelToken,
    film: &Film,
) -> (StopReason, Option<String>) {
    match failure {
        PassFailure::Aborted(_) if cancel.is_cancelled() => (StopReason::Interrupted, None),
        PassFailure::Aborted(_) => (StopReason::TimeBudget, None),
        PassFailure::Panicked(msg) => (
            StopReason::WorkerFailure,
            Some(format!(
                "a render worker failed ({msg}); the image holds the {} samples completed before it",
                film.total_samples()
            )),
        ),
    }
}

/// The render clock: time excluded from it (checkpoint writes, observers) moves the start
/// and the deadline forward together.
struct Clock {
    start: Instant,
    deadline: Option<Instant>,
}

impl Clock {
    /// A clock started now, with a deadline `budget` from now (if any).
    fn new(budget: Option<Duration>) -> Self {
        let start = Instant::now();
        Clock {
            start,
            deadline: budget.map(|b| start + b),
        }
    }

    fn remaining(&self) -> Option<f64> {
        self.deadline
            .map(|dl| dl.saturating_duration_since(Instant::now()).as_secs_f64())
    }
    fn seconds_at(&self, t: Instant) -> f64 {
        t.duration_since(self.start).as_secs_f64()
    }
    /// Excludes the time since `t0` from the render time.
    fn exclude(&mut self, t0: Instant) {
        let spent = t0.elapsed();
        self.start += spent;
        self.deadline = self.deadline.map(|d| d + spent);
    }
}

fn driver_state<L: Learner>(
    planner: &Planner,
    resumed: &crate::checkpoint::DriverState,
    seconds: f64,
    learner: &L,
) -> crate::checkpoint::DriverState {
    crate::checkpoint::DriverState {
        passes: planner.adaptive_passes,
        last_active: planner.last_active as u64,
        seconds: resumed.seconds + seconds,
        pass_spp: planner.pass_spp(),
        learner: learner.state(),
        stop_reason: String::new(),
    }
}

fn write_checkpoint(
    control: &RenderControl,
    config: &Config,
    film: &Film,
    state: &crate::checkpoint::DriverState,
    scene: &str,
) -> Result<(), String> {
    match &control.checkpoint {
        Some((path, _)) => {
            crate::checkpoint::write(path, config, film, state, scene).map_err(|e| e.to_string())
        }
        None => Ok(()),
    }
}

/// What a run did, for its summary.
struct RunCounts {
    passes: u32,
    rays: RayCounts,
    render_seconds: f64,
}

fn summary<L: Learner>(
    prepared: &Prepared,
    films: &pass::Films,
    planner: &Planner,
    run: RunCounts,
    learner: &L,
) -> RenderStats {
    let (film, tally) = (films.film(), films.tally());
    let RunCounts {
        passes,
        rays: counts,
        render_seconds,
    } = run;
    let samples = tally.samples;
    let n_pixels = (film.width as f64 * film.height as f64).max(1.0);
    let adaptive = planner.is_adaptive();
    RenderStats {
        converged_share: adaptive.then_some(planner.last_plan_info.0),
        mean_error: adaptive.then_some(planner.last_plan_info.1),
        adaptive_seconds: adaptive.then_some(planner.adaptive_time.as_secs_f64()),
        learner: learner.stats().map(|mut s| {
            s.guided_share =
                counts.guided_vertices as f64 / (counts.camera + counts.extension).max(1) as f64;
            s
        }),
        width: film.width,
        height: film.height,
        spp: planner.done,
        samples,
        passes,
        render_seconds,
        load_seconds: prepared.load_time.as_secs_f64(),
        bvh_build_seconds: prepared.accel.build_time.as_secs_f64(),
        light_sampler: prepared.light_sampler.name().to_string(),
        light_choice: prepared.light_choice.as_ref().map(|c| c.to_string()),
        light_bvh_build_seconds: prepared
            .light_sampler
            .bvh()
            .map_or(0.0, |b| b.build_time().as_secs_f64()),
        light_bvh_bytes: prepared.light_sampler.bvh().map_or(0, |b| b.memory_bytes()),
        mean_spp: samples as f64 / n_pixels,
        pixels_without_samples: tally.empty,
        stages: film.stages.as_ref().map(|st| {
            let mut all = st.closed.clone();
            if let (spp, [Some(a), Some(b)]) = st.open_stage(&film.pixels) {
                all.push(crate::film::stages::StageRecord {
                    spp,
                    variance: [a, b],
                });
            }
            all
        }),
        samples_per_second: samples as f64 / render_seconds.max(1e-9),
        rays: counts,
        peak_memory_bytes: peak_memory_bytes(),
        invalid_samples: tally.invalid,
        triangles: prepared.scene.mesh.triangles.len(),
        lights: prepared.lights.len(),
        mean_radiance: film.mean().to_array(),
        ..Default::default()
    }
}

/// Re-traces sample `index` of pixel (x, y) exactly as a render without learning does, handing
/// every vertex to `recorder` (for `--debug-pixel`). Returns the sample's radiance.
pub fn trace_pixel<R: crate::integrator::PathRecorder>(
    prepared: &Prepared,
    config: &Config,
    x: u32,
    y: u32,
    index: u32,
    recorder: &mut R,
) -> glam::Vec3 {
    trace_pixel_with(prepared, config, &NoLearner, (x, y), index, recorder)
}

/// The learner `render` would use for `config` (guiding, adjoint roulette), if any.
pub fn learner_for(prepared: &Prepared, config: &Config) -> Option<guiding::GuidingLearner> {
    (guiding_applies(config)
        || matches!(
            config.roulette(),
            crate::integrator::RouletteKind::Adjoint | crate::integrator::RouletteKind::Efficiency
        ))
    .then(|| guiding::GuidingLearner::new(config, prepared.scene.mesh.bounds()))
}

/// [`trace_pixel`] with the tracer and pixel estimate a (trained) learner gives.
pub fn trace_pixel_with<L: Learner, R: crate::integrator::PathRecorder>(
    prepared: &Prepared,
    config: &Config,
    learner: &L,
    (x, y): (u32, u32),
    index: u32,
    recorder: &mut R,
) -> glam::Vec3 {
    let size = (config.render.width, config.render.height);
    let mut tracer = prepared.tracer(config);
    learner.configure(&mut tracer);
    let input = PassInput {
        tracer: &tracer,
        camera: &prepared.camera,
        seed: config.render.seed,
        qmc_dimensions: crate::integrator::path::qmc_dimensions(config.integrator.sampler),
        pass: 0,
        shard: Shard::WHOLE,
    };
    let pixel = y * size.0 + x;
    let ctx = PathContext {
        pixel,
        pass: 0,
        pixel_estimate: learner.pixel_estimate(pixel),
        plain: learner.pixel_plain(pixel),
        split: learner.pixel_split(pixel),
    };
    let mut counts = RayCounts::default();
    pass::trace_sample(&input, size, (x, y), index, &ctx, &mut counts, recorder).radiance
}

/// Why a render's outputs were not written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// No pixel has a sample; `failure` is the render's own error, if it failed.
    #[error("{}", .failure.as_deref().unwrap_or("no row of the first pass completed, so no pixel has a sample; nothing was written"))]
    NothingRendered { failure: Option<String> },
    #[error(transparent)]
    Output(#[from] crate::film::output::OutputError),
    #[error("cannot write the stats {}: {source}", .path.display())]
    Stats {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    StatsJson(#[source] serde_json::Error),
}

/// Writes the EXR, the PNG preview and the stats JSON that the config asks for.
/// A film without a single sample (nothing finished, or the render never started) is not
/// written: it would put a black image over whatever the paths held. A film some of whose
/// pixels have none (the time budget cut the first pass) is: those pixels are black, and
/// `stats.pixels_without_samples` counts them.
pub fn write_outputs(result: &RenderResult, config: &Config) -> Result<Vec<String>, WriteError> {
    if result.film.total_samples() == 0 {
        return Err(WriteError::NothingRendered {
            failure: result.error.clone(),
        });
    }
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
        let max = crate::film::output::write_spp_map(&result.film, path)?;
        written.push(format!(
            "{} (legend below the image: 0 to {max} spp, linear)",
            path.display()
        ));
    }
    written.extend(write_stats(result, config)?);
    Ok(written)
}

/// The stats JSON (`output.stats`), if asked for: the path written.
pub fn write_stats(result: &RenderResult, config: &Config) -> Result<Option<String>, WriteError> {
    if config.output.stats.is_empty() {
        return Ok(None);
    }
    let path = Path::new(&config.output.stats);
    let json = serde_json::to_string_pretty(&result.stats).map_err(WriteError::StatsJson)?;
    std::fs::write(path, json).map_err(|source| WriteError::Stats {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(Some(path.display().to_string()))
}
