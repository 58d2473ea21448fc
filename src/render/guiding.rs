//! Path guiding, and the adjoint of adjoint-driven roulette, as a learner of the render driver: after each training pass the vertices the
//! paths recorded become training samples of the [`GuidingField`] (merged in row order, so the
//! field is the same whatever the thread count), and the next pass's tracer samples from the
//! updated field. Training follows the doubling schedule of practical path guiding (Müller et
//! al. 2017: 1, 2, 4, … spp per iteration) for `guiding.training_passes` passes; then the field
//! is frozen and the driver sizes passes by time again.
//!
//! Every sample of every pass, training passes included, goes into the one film: each is an
//! unbiased estimate (the guided vertices use one-sample MIS with the exact mixture density),
//! so the image stays unbiased; the early, less well guided samples only carry more variance.
//!
//! With `integrator.rr = "adjoint"` the same field is trained (whether or not it guides
//! directions) for its radiance estimate, and the learner keeps the pixel estimate: the film's
//! luminance after each training pass, box-filtered over 3×3 pixels so one noisy pixel does not
//! drive the window (Vorba & Křivánek 2016 use a pre-pass image likewise).

use super::learner::{Learner, LearnerStats, TrialOutcome};
use crate::config::Config;
use crate::film::Film;
use crate::guiding::{FieldParams, GuidingField, SplitSample, StrategyRecord, TrainingSample};
use crate::integrator::recorder::{IncidentRecorder, RecordedVertex, VertexSink};
use crate::integrator::scatter::AdjointKind;
use crate::integrator::{GuideField, PathTracer};
use crate::sampling::rng::{mix64, to_unit_f32};
use std::time::Instant;

/// Collects one row's training samples.
pub struct GuidingSink {
    samples: Vec<TrainingSample>,
    /// The splits of the kept camera samples (empty unless the render splits).
    splits: Vec<SplitSample>,
    /// Keep a camera sample's vertices with this probability (subsampling to the per-pass cap).
    keep: f32,
    key: u64,
    counter: u64,
    keep_current: bool,
    /// Camera samples whose vertices were kept, and all their vertices (delta ones too).
    kept_samples: u64,
    kept_vertices: u64,
    decision_vertices: u64,
    /// Is this the trial pass? Then the sink measures it: per part ([`ARM_TECHNIQUE`],
    /// [`ARM_PLAIN`], [`ARM_SPLIT`]) and for the current pixel.
    in_trial: bool,
    trial: [TrialHalf; 3],
    pixel: PixelMoments,
}

/// One pixel's samples in the current pass: count, sum and sum of squares of the luminance,
/// its estimate from earlier passes, which part of the trial it is in (its arm) and when its
/// last sample ended.
#[derive(Clone, Copy, Default)]
struct PixelMoments {
    n: u32,
    s1: f64,
    s2: f64,
    estimate: Option<f32>,
    arm: usize,
    started: Option<Instant>,
}

/// The trial's parts: the technique (with roulette only, for one that splits), the plain path
/// tracer, and (for a technique that splits) the technique with its splitting.
const ARM_TECHNIQUE: usize = 0;
const ARM_PLAIN: usize = 1;
const ARM_SPLIT: usize = 2;

/// What a trial pass measured in one half of the pixels: the sum over pixels of the relative
/// per-sample variance of the pass's own samples (over Ĩ² + ε, relMSE's normalisation), the
/// pixels it summed, and the camera samples with the worker-thread seconds they took.
#[derive(Clone, Copy, Debug, Default)]
struct TrialHalf {
    relative_variance: f64,
    pixels: u64,
    samples: u64,
    seconds: f64,
}

impl TrialHalf {
    fn add(&mut self, o: &TrialHalf) {
        self.relative_variance += o.relative_variance;
        self.pixels += o.pixels;
        self.samples += o.samples;
        self.seconds += o.seconds;
    }

    /// Relative variance per camera sample times seconds per camera sample, plus `extra`
    /// seconds per sample (the technique's training): lower is better. None without enough
    /// pixels to tell.
    fn inefficiency(&self, extra: f64) -> Option<f64> {
        if self.pixels < TRIAL_MIN_PIXELS || self.samples == 0 {
            return None;
        }
        let variance = self.relative_variance / self.pixels as f64;
        Some(variance * (self.seconds / self.samples as f64 + extra))
    }
}

impl GuidingSink {
    fn new(keep: f32, key: u64, in_trial: bool) -> Self {
        let mut s = Self {
            samples: Vec::new(),
            splits: Vec::new(),
            keep,
            key,
            counter: 0,
            keep_current: true,
            kept_samples: 0,
            kept_vertices: 0,
            decision_vertices: 0,
            in_trial,
            trial: [TrialHalf::default(); 3],
            pixel: PixelMoments::default(),
        };
        s.keep_current = s.draw();
        s
    }

    /// Adds the current pixel's relative variance to its half of the trial.
    fn flush_pixel(&mut self) {
        let p = self.pixel;
        if p.n >= 2 {
            let n = f64::from(p.n);
            let var = ((p.s2 - p.s1 * p.s1 / n) / (n - 1.0)).max(0.0);
            let e = p.estimate.map_or(p.s1 / n, f64::from);
            let r = var / (e * e + crate::compare::metrics::REL_MSE_EPSILON);
            if r.is_finite() {
                let h = &mut self.trial[p.arm];
                h.relative_variance += r;
                h.pixels += 1;
            }
        }
        self.pixel = PixelMoments::default();
    }

    /// A deterministic keep decision for camera sample `counter` of this row (never, once
    /// the learner has stopped learning: `keep` is 0).
    fn draw(&self) -> bool {
        self.keep >= 1.0
            || (self.keep > 0.0 && to_unit_f32(mix64(self.key ^ mix64(self.counter))) < self.keep)
    }
}

impl VertexSink for GuidingSink {
    #[inline]
    fn wants_current(&self) -> bool {
        self.keep_current
    }
    #[inline]
    fn take(&mut self, v: &RecordedVertex) {
        let x = &v.vertex;
        self.kept_vertices += self.keep_current as u64;
        // A vertex past the first is where a roulette policy decides.
        self.decision_vertices += (self.keep_current && v.parent.is_some()) as u64;
        if self.keep_current && !x.delta && x.pdf > 0.0 {
            let outgoing = if x.albedo > 0.0 {
                crate::color::luminance(v.outgoing()) / x.albedo
            } else {
                0.0
            };
            self.samples.push(TrainingSample {
                position: x.position,
                direction: x.wi,
                radiance: v.incident,
                pdf: x.pdf,
                strategy: StrategyRecord {
                    normal: x.normal,
                    bsdf_cos: crate::color::luminance(x.weight * x.pdf),
                    bsdf_pdf: x.bsdf_pdf,
                    radiance_mis: crate::color::luminance(v.incident_mis),
                },
                outgoing,
                cost: v.cost as f32,
                distance: v.distance,
            });
        }
        // Every measured split, whatever its first child sampled (a filter on one of the
        // values inside the variance would select the splits it averages).
        if self.keep_current
            && let Some(variance) = v.split_variance
        {
            self.splits.push(SplitSample {
                position: x.position,
                variance,
            });
        }
    }
    fn begin_pixel(&mut self, ctx: &crate::integrator::PathContext) {
        if self.in_trial {
            self.flush_pixel();
            self.pixel.estimate = ctx.pixel_estimate;
            self.pixel.arm = if ctx.plain {
                ARM_PLAIN
            } else if ctx.split {
                ARM_SPLIT
            } else {
                ARM_TECHNIQUE
            };
            self.pixel.started = Some(Instant::now());
            // A plain pixel's samples are not recorded: the plain half's time is then what a
            // plain render's samples cost (recording is a cost of the technique).
            self.keep_current = !ctx.plain && self.draw();
        }
    }
    fn end_sample(&mut self, radiance: glam::Vec3) {
        if let Some(t) = self.pixel.started {
            // This sample's time: since the pixel's previous sample ended (or it began).
            let now = Instant::now();
            let h = &mut self.trial[self.pixel.arm];
            h.seconds += (now - t).as_secs_f64();
            h.samples += 1;
            self.pixel.started = Some(now);
            let l = f64::from(crate::color::luminance(radiance));
            if l.is_finite() {
                self.pixel.n += 1;
                self.pixel.s1 += l;
                self.pixel.s2 += l * l;
            }
        }
        self.kept_samples += self.keep_current as u64;
        self.counter += 1;
        self.keep_current = self.pixel.arm != ARM_PLAIN && self.draw();
    }
}

/// The guiding learner.
pub struct GuidingLearner {
    field: GuidingField,
    /// The field update's scratch, kept between training passes (freed when training stops).
    buffers: crate::guiding::UpdateBuffers,
    /// The rows' training-sample buffers of the last pass, emptied, for the next pass's
    /// recorders: a pass's hundreds of megabytes are then not allocated, page-faulted and
    /// zeroed again each time (5–6% of a 15-spp guided render of cornell in `perf`). Which
    /// row gets which buffer does not matter (only capacity is reused). Freed when training
    /// stops.
    sample_buffers: std::sync::Mutex<Vec<Vec<TrainingSample>>>,
    /// Guide directions (path guiding on) / keep a pixel estimate (adjoint roulette).
    sample_directions: bool,
    adjoint: bool,
    /// Efficiency-aware roulette (`rr = "efficiency"`): the image's √(cost / relative
    /// variance) per camera sample and the ε of its relative variance, 0 until a pass is done.
    efficiency: bool,
    gain: f32,
    epsilon: f32,
    /// Mean vertices of a camera sample in the last training pass (0 before one).
    mean_vertices: f32,
    /// The filtered pixel estimate (luminance), empty until the first pass.
    estimate: Vec<f32>,
    probability: f32,
    min_roughness: f32,
    training_passes: u32,
    max_samples: usize,
    passes: u32,
    /// Camera samples of the coming pass, and the training samples per camera sample seen so
    /// far (to size the subsampling).
    pass_samples: u64,
    samples_per_camera_sample: f64,
    keep: f32,
    seed: u64,
    update_seconds: f64,
    training_samples: u64,
    learn_selection: bool,
    split_threshold: usize,
    /// Training stopped early after this many passes (see `after_pass`).
    stopped_after: Option<u32>,
    /// Try the technique against the plain path tracer (`guiding.verify`), and the plain
    /// tracer's termination policy; the trial's outcome once decided.
    verify: bool,
    plain_termination: crate::integrator::Termination,
    /// Does the configured termination split? Then the trial also judges splitting.
    splits: bool,
    trial: Option<TrialOutcome>,
    /// Worker threads, and the seconds of the last update (the trial charges the technique
    /// that training time per camera sample, in thread-seconds).
    threads: usize,
    last_update_seconds: f64,
}

/// Training passes done (1 + 2 + 4 = 7 spp) before the trial pass, which is then the next
/// one (once the field has seen [`STOP_MIN_REGIONS`] regions' worth of samples).
const TRIAL_MIN_PASSES: u32 = 3;
/// Pixels a half of the trial needs (with two or more samples) to be judged.
const TRIAL_MIN_PIXELS: u64 = 256;

/// Passes (1 + 2 + 4 + 8 = 15 spp) before training may stop for lack of guided regions, and
/// the share of a pass's vertices in guided regions below which it does.
const STOP_MIN_PASSES: u32 = 4;
const STOP_GUIDED_FRACTION: f64 = 0.05;
/// Training samples seen before training may stop, in regions' worth (`split_threshold`
/// samples each): a field judged on fewer has not had the chance to learn.
const STOP_MIN_REGIONS: u64 = 4;
/// Roulette alone stops training when fewer camera samples than this share reach a vertex
/// where its policy decides (a second scattering vertex).
const STOP_DECISION_SHARE: f64 = 0.01;

impl GuidingLearner {
    /// A learner for `config`'s `[guiding]` settings over the scene bounds `(min, max)`.
    pub fn new(config: &Config, bounds: (glam::Vec3, glam::Vec3)) -> Self {
        let g = &config.guiding;
        let params = FieldParams {
            components: g.components,
            split_threshold: g.split_threshold,
            learn_selection: g.selection == crate::config::GuideSelection::Learned,
            // Parallax shapes how directions are sampled: nothing to learn without guiding.
            parallax: g.parallax && g.enabled,
            // Efficiency-aware roulette alone reads no mixture.
            directional: g.enabled
                || config.roulette() != crate::integrator::RouletteKind::Efficiency,
            ..FieldParams::default()
        };
        Self {
            field: GuidingField::new(bounds.0, bounds.1, params),
            buffers: Default::default(),
            sample_buffers: Default::default(),
            sample_directions: g.enabled,
            adjoint: matches!(
                config.roulette(),
                crate::integrator::RouletteKind::Adjoint
                    | crate::integrator::RouletteKind::Efficiency
            ),
            efficiency: config.roulette() == crate::integrator::RouletteKind::Efficiency,
            gain: 0.0,
            epsilon: 0.0,
            mean_vertices: 0.0,
            estimate: Vec::new(),
            probability: 1.0 - g.bsdf_fraction,
            min_roughness: g.min_roughness,
            training_passes: g.training_passes,
            // Roulette alone learns only per-region moments (means, not 16-lobe fits), which
            // settle on a quarter of the samples: a quarter of the update's cost.
            max_samples: if g.enabled {
                g.max_samples_per_pass
            } else {
                (g.max_samples_per_pass / 4).max(1000)
            },
            passes: 0,
            pass_samples: 0,
            samples_per_camera_sample: 3.0,
            keep: 1.0,
            seed: config.render.seed,
            update_seconds: 0.0,
            training_samples: 0,
            learn_selection: g.selection == crate::config::GuideSelection::Learned,
            stopped_after: None,
            split_threshold: g.split_threshold,
            // The trial judges by time, so it runs only where the render already depends
            // on the machine's speed: under a time budget. A sample-budget render stays a
            // function of the seed and the sample count.
            verify: g.verify && config.render.time > 0.0,
            threads: super::worker_threads(config.render.threads),
            last_update_seconds: 0.0,
            plain_termination: crate::integrator::Termination::new(
                crate::integrator::RouletteKind::Throughput,
                config.integrator.rr_depth,
                config.integrator.rr_window,
                false,
            ),
            splits: crate::integrator::Termination::new(
                config.roulette(),
                config.integrator.rr_depth,
                config.integrator.rr_window,
                config.integrator.splitting,
            )
            .splits(),
            trial: None,
        }
    }

    /// Is the coming pass the trial? (Once, while learning, after [`TRIAL_MIN_PASSES`]
    /// passes and enough training samples.)
    fn trial_due(&self) -> bool {
        self.verify
            && self.trial.is_none()
            && self.is_learning()
            && self.passes >= TRIAL_MIN_PASSES
            && self.training_samples >= STOP_MIN_REGIONS * self.split_threshold as u64
    }

    /// Has the trial switched the technique off?
    fn plain_won(&self) -> bool {
        self.trial.is_some_and(|t| !t.kept)
    }

    /// Has the trial kept splitting off (the technique kept, with roulette only)?
    fn splitting_off(&self) -> bool {
        self.trial.is_some_and(|t| t.kept && t.splitting_off)
    }

    /// Is splitting held back, because a trial is still to judge it? Splitting that does not
    /// pay can cost several times the time per sample and, learned from, skews the roulette's
    /// statistics (the costs of split trees), so until the trial the technique trains with
    /// roulette only, and the trial weighs splitting in a part of its pixels. Without a trial
    /// (a sample budget, `guiding.verify = false`, or training ending before one) it splits
    /// as configured.
    fn holds_splitting(&self) -> bool {
        self.splits && self.verify && self.trial.is_none() && self.is_learning()
    }

    /// The trial's arm of `pixel`: by a hash of the pixel index, an eighth of the pixels
    /// plain and, for a technique that splits, three eighths with splitting.
    fn trial_arm(&self, pixel: u32) -> usize {
        match mix64(self.seed ^ mix64(u64::from(pixel) | 1 << 40)) & 7 {
            0 => ARM_PLAIN,
            1..=3 if self.splits => ARM_SPLIT,
            _ => ARM_TECHNIQUE,
        }
    }

    pub fn field(&self) -> &GuidingField {
        &self.field
    }
}

impl Learner for GuidingLearner {
    type Recorder = IncidentRecorder<GuidingSink>;

    fn before_pass(&mut self, camera_samples: u64) {
        self.pass_samples = camera_samples;
        if !self.is_learning() {
            // Nothing learns from this pass (the driver runs it without recorders, see
            // `Frozen`; were one made, it would record nothing).
            self.keep = 0.0;
            return;
        }
        let expected = camera_samples as f64 * self.samples_per_camera_sample;
        self.keep = if expected <= self.max_samples as f64 {
            1.0
        } else {
            (self.max_samples as f64 / expected) as f32
        };
    }

    fn recorder(&self, row: u32) -> Self::Recorder {
        let key = mix64(self.seed ^ mix64((self.passes as u64) << 32 | row as u64));
        let mut sink = GuidingSink::new(self.keep, key, self.trial_due());
        if self.keep > 0.0 {
            // A poisoned lock only means no buffer is reused.
            if let Some(buffer) = self.sample_buffers.lock().ok().and_then(|mut b| b.pop()) {
                sink.samples = buffer;
            }
        }
        IncidentRecorder::new(sink)
    }

    fn configure<'a>(&'a self, tracer: &mut PathTracer<'a>) {
        if self.plain_won() {
            tracer.termination = self.plain_termination;
            return;
        }
        let trial = self.trial_due();
        if trial {
            tracer.plain_termination = Some(self.plain_termination);
        }
        if self.field.updates() > 0 {
            tracer.guide = Some(GuideField {
                field: &self.field,
                probability: self.probability,
                min_roughness: self.min_roughness,
                sample_directions: self.sample_directions,
                adjoint: if self.efficiency {
                    AdjointKind::Efficiency
                } else {
                    AdjointKind::Radiance
                },
            });
        }
        tracer
            .termination
            .set_efficiency(self.gain, self.epsilon, self.mean_vertices);
        if self.splitting_off() {
            tracer.termination = tracer.termination.without_splitting();
        } else if self.holds_splitting() {
            if trial {
                tracer.split_termination = Some(tracer.termination);
            }
            tracer.termination = tracer.termination.without_splitting();
        }
    }

    fn pixel_plain(&self, pixel: u32) -> bool {
        // An eighth of the pixels: enough to measure (8k at 256²), and the pass loses
        // little where the technique is the better one (a plain pixel there costs several
        // times a guided one's variance).
        self.trial_due() && self.trial_arm(pixel) == ARM_PLAIN
    }

    fn pixel_split(&self, pixel: u32) -> bool {
        // Three eighths: the arm that judges splitting is the technique's own (recorded, so
        // the field also learns from split paths before it decides).
        self.trial_due() && self.trial_arm(pixel) == ARM_SPLIT
    }

    fn pixel_estimate(&self, pixel: u32) -> Option<f32> {
        self.estimate
            .get(pixel as usize)
            .copied()
            .filter(|&e| e > 0.0)
    }

    fn after_pass(&mut self, film: &Film, mut recorders: Vec<Self::Recorder>, _spp: u32) {
        if !self.is_learning() {
            return;
        }
        let t0 = Instant::now();
        if self.trial_due() {
            let mut arms = [TrialHalf::default(); 3];
            for r in &mut recorders {
                r.sink.flush_pixel();
                for (arm, h) in arms.iter_mut().zip(&r.sink.trial) {
                    arm.add(h);
                }
            }
            let training = self.last_update_seconds * self.threads as f64
                / arms.iter().map(|a| a.samples).sum::<u64>().max(1) as f64;
            let technique = arms[ARM_TECHNIQUE].inefficiency(training);
            let plain = arms[ARM_PLAIN].inefficiency(0.0);
            let with_splitting = arms[ARM_SPLIT].inefficiency(training);
            self.trial = Some(decide_trial(
                self.passes + 1,
                technique,
                plain,
                with_splitting,
            ));
            let kept = self.trial.is_some_and(|t| t.kept);
            if !kept {
                // The plain path tracer renders the rest: nothing more to learn.
                self.passes += 1;
                self.stopped_after = Some(self.passes);
                self.buffers = Default::default();
                self.sample_buffers = Default::default();
                self.update_seconds += t0.elapsed().as_secs_f64();
                return;
            }
        }
        if self.adjoint {
            self.estimate = filtered_luminance(film);
        }
        let (mut n, mut kept, mut vertices, mut decisions) = (0usize, 0u64, 0u64, 0u64);
        for r in &recorders {
            n += r.sink.samples.len();
            kept += r.sink.kept_samples;
            vertices += r.sink.kept_vertices;
            decisions += r.sink.decision_vertices;
        }
        if self.efficiency && kept > 0 {
            // A camera sample costs its vertices plus one for the camera ray and the film.
            let cost = 1.0 + vertices as f64 / kept as f64;
            self.mean_vertices = (vertices as f64 / kept as f64) as f32;
            (self.gain, self.epsilon) = image_efficiency(film, &self.estimate, cost);
        }
        // The rows' samples in row order, without concatenating them.
        let parts: Vec<&[TrainingSample]> = recorders.iter().map(|r| &r.sink.samples[..]).collect();
        if kept > 0 {
            self.samples_per_camera_sample = n as f64 / kept as f64;
        }
        self.field.update_from(&parts, &mut self.buffers);
        let splits: Vec<&[SplitSample]> = recorders.iter().map(|r| &r.sink.splits[..]).collect();
        self.field.add_splits(&splits);
        self.training_samples += n as u64;
        self.passes += 1;
        // Guiding with learned selection (alone or with efficiency-aware roulette, whose
        // moments have settled by then): once the regions the pass's vertices fell in have
        // (nearly) all switched their guide off, more training costs without paying, so the
        // field is frozen (deterministically: it depends on the samples only). The adjoint
        // window keeps training (it needs the field's radiance estimates).
        // Roulette alone, where (nearly) no path reaches a second scattering vertex (a
        // policy decides there): nothing to learn for, so training stops after the first
        // pass (the paths of such a scene do not change with the policy).
        if !self.sample_directions
            && self.adjoint
            && kept > 0
            && (decisions as f64) < STOP_DECISION_SHARE * kept as f64
        {
            self.stopped_after = Some(self.passes);
        }
        if self.sample_directions
            && (!self.adjoint || self.efficiency)
            && self.learn_selection
            && self.passes >= STOP_MIN_PASSES
            && self.training_samples >= STOP_MIN_REGIONS * self.split_threshold as u64
            && self.field.guided_fraction(&parts) < STOP_GUIDED_FRACTION
        {
            self.stopped_after = Some(self.passes);
        }
        if self.is_learning() {
            if let Ok(mut pool) = self.sample_buffers.lock() {
                pool.clear();
                pool.extend(recorders.iter_mut().map(|r| {
                    let mut b = std::mem::take(&mut r.sink.samples);
                    b.clear();
                    b
                }));
            }
        } else {
            self.buffers = Default::default();
            self.sample_buffers = Default::default();
        }
        self.last_update_seconds = t0.elapsed().as_secs_f64();
        self.update_seconds += self.last_update_seconds;
    }

    fn is_learning(&self) -> bool {
        self.stopped_after.is_none()
            && (self.training_passes == 0 || self.passes < self.training_passes)
    }

    fn state(&self) -> Option<serde_json::Value> {
        serde_json::to_value(LearnerState {
            field: self.field.clone(),
            estimate: self.estimate.clone(),
            passes: self.passes,
            stopped_after: self.stopped_after,
            samples_per_camera_sample: self.samples_per_camera_sample,
            training_samples: self.training_samples,
            gain: self.gain,
            epsilon: self.epsilon,
            mean_vertices: self.mean_vertices,
            trial: self.trial,
        })
        .ok()
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<(), String> {
        let s: LearnerState = serde_json::from_value(state.clone())
            .map_err(|e| format!("not a guiding field of this lodestar ({e})"))?;
        self.field = s.field;
        self.field.rebuild_caches();
        self.estimate = s.estimate;
        self.passes = s.passes;
        self.stopped_after = s.stopped_after;
        self.samples_per_camera_sample = s.samples_per_camera_sample;
        self.training_samples = s.training_samples;
        self.gain = s.gain;
        self.epsilon = s.epsilon;
        self.mean_vertices = s.mean_vertices;
        self.trial = s.trial;
        Ok(())
    }

    fn stats(&self) -> Option<LearnerStats> {
        let name = match (self.sample_directions, self.adjoint, self.efficiency) {
            (true, true, true) => "guiding + efficiency-aware roulette",
            (true, true, false) => "guiding + adjoint roulette",
            (true, false, _) => "guiding",
            (false, _, true) => "efficiency-aware roulette (field trained, directions not guided)",
            _ => "adjoint roulette (field trained, directions not guided)",
        };
        let parallax = self.sample_directions && self.field.params().parallax;
        Some(LearnerStats {
            name: if parallax {
                name.replacen("guiding", "guiding (parallax)", 1)
            } else {
                name.into()
            },
            update_seconds: self.update_seconds,
            training_samples: self.training_samples,
            nodes: self.field.node_count(),
            memory_bytes: self.field.memory_bytes(),
            guided_share: 0.0,
            stopped_after: self.stopped_after,
            trial: self.trial,
        })
    }
}

/// The trial's verdict from each arm's relative variance × cost per camera sample (lower is
/// better; None: too few pixels to tell): the technique stays unless the plain tracer beats
/// the better of its arms (roulette only, and with splitting where it splits), and splitting
/// stays off unless its arm is the better (an arm too small to judge keeps it as
/// configured).
fn decide_trial(
    pass: u32,
    technique: Option<f64>,
    plain: Option<f64>,
    with_splitting: Option<f64>,
) -> TrialOutcome {
    let splitting_off = matches!((technique, with_splitting), (Some(t), Some(s)) if t <= s);
    let best = match (technique, with_splitting) {
        (Some(t), Some(s)) => Some(t.min(s)),
        (t, s) => t.or(s),
    };
    let kept = match (best, plain) {
        (Some(t), Some(p)) => t <= p,
        _ => true,
    };
    TrialOutcome {
        pass,
        technique,
        plain,
        kept,
        with_splitting,
        splitting_off: kept && splitting_off,
    }
}

/// What a checkpoint keeps of the learner.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LearnerState {
    field: GuidingField,
    estimate: Vec<f32>,
    passes: u32,
    #[serde(default)]
    stopped_after: Option<u32>,
    samples_per_camera_sample: f64,
    training_samples: u64,
    #[serde(default)]
    gain: f32,
    #[serde(default)]
    epsilon: f32,
    #[serde(default)]
    mean_vertices: f32,
    #[serde(default)]
    trial: Option<TrialOutcome>,
}

/// A report of the guiding learner's state as a checkpoint holds it (`lodestar info
/// --checkpoint`): the training passes and the field's [`GuidingField::report`].
pub fn report(state: &serde_json::Value) -> Result<String, String> {
    let s: LearnerState = serde_json::from_value(state.clone())
        .map_err(|e| format!("not a guiding field of this lodestar ({e})"))?;
    let mut out = format!("passes       {} training passes", s.passes);
    if let Some(p) = s.stopped_after {
        out += &format!(" (stopped early after pass {p})");
    }
    out += &format!(
        ", {} training samples, pixel estimate {}\n",
        s.training_samples,
        if s.estimate.is_empty() {
            "none"
        } else {
            "kept"
        }
    );
    Ok(out + &s.field.report())
}

/// The image-level factors of efficiency-aware roulette from the film after a pass:
/// `(√(C̄ / V̄), ε)`, where V̄ is the mean over pixels of the per-sample variance of the
/// pixel's luminance over (Ĩ² + ε) — the image's relative variance per camera sample, with
/// Ĩ the filtered `estimate` — and C̄ = `cost` the camera sample's cost in vertices. ε is the
/// relMSE's own ([`crate::compare::metrics::REL_MSE_EPSILON`]): the roulette minimises the
/// error `lodestar compare` reports. (0, 0) when the film cannot tell yet.
pub fn image_efficiency(film: &Film, estimate: &[f32], cost: f64) -> (f32, f32) {
    let n = estimate.len().min(film.pixels.len());
    if n == 0 || !(cost > 0.0) {
        return (0.0, 0.0);
    }
    let epsilon = crate::compare::metrics::REL_MSE_EPSILON;
    let (mut v, mut m) = (0.0f64, 0usize);
    for (p, &e) in film.pixels[..n].iter().zip(estimate) {
        if p.count < 2 {
            continue;
        }
        let sigma = (p.variance_of_mean() * p.count as f32)
            .max(glam::Vec3::ZERO)
            .sqrt();
        let s = f64::from(crate::color::luminance(sigma));
        let r = s * s / (f64::from(e).powi(2) + epsilon);
        if r.is_finite() {
            v += r;
            m += 1;
        }
    }
    if m == 0 || !(v > 0.0) || !(epsilon > 0.0) {
        return (0.0, 0.0);
    }
    let gain = (cost / (v / m as f64)).sqrt() as f32;
    if gain.is_finite() && gain > 0.0 {
        (gain, epsilon as f32)
    } else {
        (0.0, 0.0)
    }
}

/// The film's per-pixel mean luminance, box-filtered over 3×3 pixels (pixels without samples
/// left out of the average).
pub fn filtered_luminance(film: &Film) -> Vec<f32> {
    let (w, h) = (film.width as usize, film.height as usize);
    let lum: Vec<Option<f32>> = film
        .pixels
        .iter()
        .map(|p| (p.count > 0).then(|| crate::color::luminance(p.mean())))
        .collect();
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (mut s, mut n) = (0.0f32, 0u32);
            for yy in y.saturating_sub(1)..(y + 2).min(h) {
                for xx in x.saturating_sub(1)..(x + 2).min(w) {
                    if let Some(l) = lum[yy * w + xx].filter(|l| l.is_finite()) {
                        s += l;
                        n += 1;
                    }
                }
            }
            out[y * w + x] = if n > 0 { s / n as f32 } else { 0.0 };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    /// V̄ and C̄ give the gain √(C̄/V̄): every pixel's samples 1 and 3 (mean 2, sample variance
    /// 2 per sample) over Ĩ = 2 and ε = 0.01 give V̄ = 2 / 4.01; with C̄ = 4, gain = √(8.02).
    #[test]
    fn image_efficiency_is_cost_over_relative_variance() {
        let mut film = Film::new(4, 4);
        for p in film.pixels.iter_mut() {
            p.add(Vec3::splat(1.0), Vec3::ONE, Vec3::Z, 1.0);
            p.add(Vec3::splat(3.0), Vec3::ONE, Vec3::Z, 1.0);
        }
        let estimate = vec![2.0; 16];
        let (gain, eps) = image_efficiency(&film, &estimate, 4.0);
        assert!((eps - 0.01).abs() < 1e-7);
        let expected = (4.0f64 / (2.0 / 4.01)).sqrt() as f32;
        assert!(
            (gain - expected).abs() < 1e-4 * expected,
            "{gain} vs {expected}"
        );
        // Nothing to tell from a film without variance.
        assert_eq!(
            image_efficiency(&Film::new(4, 4), &estimate, 4.0),
            (0.0, 0.0)
        );
    }

    /// The trial sink: a pixel's relative variance is its samples' sample variance over
    /// Ĩ² + ε, added to its half (the plain half for a plain pixel), with every sample
    /// counted and timed; pixels with one sample tell nothing.
    #[test]
    fn trial_sink_measures_each_half() {
        let mut sink = GuidingSink::new(1.0, 7, true);
        let ctx = |pixel, plain| crate::integrator::PathContext {
            pixel,
            pass: 3,
            pixel_estimate: Some(2.0),
            plain,
            split: false,
        };
        // Only the technique's samples are recorded (wanted).
        sink.begin_pixel(&ctx(0, false));
        for l in [1.0, 3.0] {
            assert!(sink.wants_current());
            sink.end_sample(Vec3::splat(l));
        }
        sink.begin_pixel(&ctx(1, true));
        for l in [2.0, 2.0, 2.0] {
            assert!(!sink.wants_current());
            sink.end_sample(Vec3::splat(l));
        }
        sink.begin_pixel(&ctx(2, true));
        assert!(!sink.wants_current());
        sink.end_sample(Vec3::splat(5.0));
        sink.begin_pixel(&ctx(3, false));
        assert!(sink.wants_current());
        sink.flush_pixel();
        assert_eq!(sink.kept_samples, 2);
        let [t, p, n] = sink.trial;
        assert_eq!((n.pixels, n.samples), (0, 0));
        assert!((t.relative_variance - 2.0 / 4.01).abs() < 1e-9, "{t:?}");
        assert_eq!((t.pixels, t.samples), (1, 2));
        assert_eq!((p.relative_variance, p.pixels, p.samples), (0.0, 1, 4));
        assert!(t.seconds > 0.0 && p.seconds > 0.0);
    }

    /// Relative variance × seconds per sample decides; the technique carries its training
    /// cost per sample; a half with too few pixels cannot be judged.
    #[test]
    fn trial_judges_variance_times_time() {
        let half = |relative_variance: f64, seconds: f64| TrialHalf {
            relative_variance,
            pixels: 1000,
            samples: 8000,
            seconds,
        };
        // Half the variance at 1.5× the time per sample: better.
        let (t, p) = (half(100.0, 1.5), half(200.0, 1.0));
        assert!(t.inefficiency(0.0).unwrap() < p.inefficiency(0.0).unwrap());
        // …but not once training adds 2× a plain sample's time.
        let plain_sample = 1.0 / 8000.0;
        assert!(t.inefficiency(2.0 * plain_sample).unwrap() > p.inefficiency(0.0).unwrap());
        let few = TrialHalf {
            pixels: TRIAL_MIN_PIXELS - 1,
            ..half(1.0, 1.0)
        };
        assert_eq!(few.inefficiency(0.0), None);
    }

    /// Only a time-budgeted render has a trial, in one pass, with an eighth of the pixels
    /// plain.
    #[test]
    fn recorders_record_nothing_once_learning_has_stopped() {
        let mut config = Config::default();
        config.guiding.enabled = true;
        let mut l = GuidingLearner::new(&config, (Vec3::ZERO, Vec3::ONE));
        l.before_pass(1000);
        assert!(l.is_learning());
        let mut r = l.recorder(0);
        assert!(r.sink.wants_current());
        r.sink.end_sample(Vec3::ONE);
        assert!(r.sink.wants_current());
        // Stopped (the trial's verdict or the end of the schedule): no sample is recorded.
        l.stopped_after = Some(l.passes);
        l.before_pass(1000);
        let mut r = l.recorder(0);
        for _ in 0..100 {
            assert!(!r.sink.wants_current());
            r.sink.end_sample(Vec3::ONE);
        }
        assert_eq!(r.sink.kept_samples, 0);
    }

    /// Parallax is learnt only where directions are guided: adjoint roulette alone trains the
    /// field without pivots.
    #[test]
    fn parallax_only_with_guiding() {
        for (enabled, parallax, expected) in [
            (true, true, true),
            (true, false, false),
            (false, true, false),
        ] {
            let mut config = Config::default();
            config.guiding.enabled = enabled;
            config.guiding.parallax = parallax;
            config.integrator.rr = crate::integrator::RouletteKind::Adjoint;
            let l = GuidingLearner::new(&config, (Vec3::ZERO, Vec3::ONE));
            assert_eq!(l.field.params().parallax, expected, "{enabled} {parallax}");
        }
    }

    /// A training pass's sample buffers go to the next pass's recorders, emptied with their
    /// capacity kept, and are freed when learning stops.
    #[test]
    fn sample_buffers_are_reused_between_training_passes() {
        let mut config = Config::default();
        config.guiding.enabled = true;
        config.guiding.training_passes = 2;
        let mut l = GuidingLearner::new(&config, (Vec3::ZERO, Vec3::ONE));
        let film = Film::new(4, 4);
        l.before_pass(1000);
        let mut recorders: Vec<_> = (0..4).map(|y| l.recorder(y)).collect();
        for r in &mut recorders {
            r.sink
                .samples
                .extend(std::iter::repeat_n(TrainingSample::default(), 100));
        }
        l.after_pass(&film, recorders, 1);
        assert!(l.is_learning());
        assert_eq!(l.sample_buffers.lock().unwrap().len(), 4);
        l.before_pass(1000);
        let recorders: Vec<_> = (0..4).map(|y| l.recorder(y)).collect();
        for r in &recorders {
            assert!(r.sink.samples.is_empty() && r.sink.samples.capacity() >= 100);
        }
        assert!(l.sample_buffers.lock().unwrap().is_empty());
        // The second pass ends the schedule: its buffers are dropped, not kept.
        l.after_pass(&film, recorders, 1);
        assert!(!l.is_learning());
        assert!(l.sample_buffers.lock().unwrap().is_empty());
    }

    /// The verdict: the plain tracer must beat the better of the technique's arms to switch
    /// it off, and splitting comes on only where its arm beat roulette alone (and the
    /// technique stays).
    #[test]
    fn the_trial_decides_technique_and_splitting() {
        let d = |t, p, s| decide_trial(4, t, p, s);
        // Without a splitting arm: as before.
        let v = d(Some(2.0), Some(1.0), None);
        assert!(!v.kept && !v.splitting_off);
        let v = d(Some(1.0), Some(2.0), None);
        assert!(v.kept && !v.splitting_off);
        // Splitting pays: kept, splitting on.
        let v = d(Some(2.0), Some(3.0), Some(1.0));
        assert!(v.kept && !v.splitting_off, "{v:?}");
        // Roulette alone is best: kept, splitting off.
        let v = d(Some(1.0), Some(3.0), Some(2.0));
        assert!(v.kept && v.splitting_off, "{v:?}");
        // Roulette alone loses to plain, splitting beats it: kept, with splitting.
        let v = d(Some(4.0), Some(3.0), Some(2.0));
        assert!(v.kept && !v.splitting_off, "{v:?}");
        // Splitting loses to plain, roulette alone beats it: kept without splitting.
        let v = d(Some(2.0), Some(3.0), Some(4.0));
        assert!(v.kept && v.splitting_off, "{v:?}");
        // Both arms lose to plain: off.
        let v = d(Some(4.0), Some(1.0), Some(2.0));
        assert!(!v.kept && !v.splitting_off, "{v:?}");
        // An arm too small to judge: the other decides, splitting as configured.
        let v = d(None, Some(1.0), Some(2.0));
        assert!(!v.kept && !v.splitting_off, "{v:?}");
        let v = d(Some(2.0), Some(3.0), None);
        assert!(v.kept && !v.splitting_off, "{v:?}");
        assert_eq!(d(Some(1.0), Some(2.0), Some(3.0)).with_splitting, Some(3.0));
    }

    /// With splitting on and a trial to come, the technique trains with roulette only; the
    /// trial pass renders three eighths of the pixels with splitting (through the tracer's
    /// `split_termination`), and its verdict configures every later pass's tracer. Without
    /// a trial (a sample budget) splitting runs from the start.
    #[test]
    fn the_trial_arms_and_the_splitting_verdict_configure_the_tracer() {
        let config = |extra: &[&str]| {
            let mut b = crate::config::ConfigBuilder::new();
            let file = concat!(
                "scene.file=\"",
                env!("CARGO_MANIFEST_DIR"),
                "/scenes/cornell.gltf\""
            );
            for s in [
                file,
                "render.width=8",
                "render.height=8",
                "guiding.enabled=true",
            ]
            .iter()
            .chain(&["integrator.rr=\"efficiency\""])
            .chain(extra)
            {
                b.set(s).unwrap();
            }
            b.build().unwrap()
        };
        let timed = ["render.spp=0", "render.time=10"];
        let plain = config(&timed);
        let splitting = config(&[&timed[..], &["integrator.splitting=true"]].concat());
        let sample_budget = config(&["render.spp=16", "integrator.splitting=true"]);
        let prepared = crate::render::prepare(&splitting).unwrap();
        let bounds = prepared.scene.mesh.bounds();
        let configured = |l: &GuidingLearner, config: &Config| {
            let mut tracer = prepared.tracer(config);
            l.configure(&mut tracer);
            (
                tracer.termination.splits(),
                tracer.split_termination.map(|t| t.splits()),
            )
        };
        // A sample budget: no trial, splitting from the first pass.
        let l = GuidingLearner::new(&sample_budget, bounds);
        assert_eq!(configured(&l, &sample_budget), (true, None));
        for (config, splits) in [(&plain, false), (&splitting, true)] {
            let mut l = GuidingLearner::new(config, bounds);
            // Training before the trial: roulette only.
            assert_eq!(configured(&l, config), (false, None));
            l.passes = TRIAL_MIN_PASSES;
            l.training_samples = STOP_MIN_REGIONS * l.split_threshold as u64;
            assert!(l.trial_due());
            let (mut p, mut n) = (0, 0);
            for pixel in 0..65536 {
                let (is_plain, split) = (l.pixel_plain(pixel), l.pixel_split(pixel));
                assert!(!(is_plain && split));
                p += is_plain as u32;
                n += split as u32;
            }
            assert!((f64::from(p) / 65536.0 - 0.125).abs() < 0.01, "{p}");
            if splits {
                assert!((f64::from(n) / 65536.0 - 0.375).abs() < 0.01, "{n}");
            } else {
                assert_eq!(n, 0);
            }
            // The trial pass: the split arm splits, the rest does not.
            assert_eq!(configured(&l, config), (false, splits.then_some(true)));
            // A verdict against splitting: later passes do not split, and have no arms.
            l.trial = Some(decide_trial(4, Some(1.0), Some(3.0), splits.then_some(2.0)));
            assert_eq!(l.splitting_off(), splits);
            assert!(!l.trial_due() && !l.pixel_split(1));
            assert_eq!(configured(&l, config), (false, None));
            // A verdict for splitting: later passes split.
            l.trial = Some(decide_trial(4, Some(2.0), Some(3.0), splits.then_some(1.0)));
            assert_eq!(configured(&l, config), (splits, None));
        }
        // Training that ends before a trial could run splits as configured.
        let mut l = GuidingLearner::new(&splitting, bounds);
        l.stopped_after = Some(2);
        assert_eq!(configured(&l, &splitting), (true, None));
    }

    #[test]
    fn trial_pass_renders_an_eighth_of_the_pixels_plain() {
        let mut config = Config::default();
        config.guiding.enabled = true;
        let bounds = (Vec3::ZERO, Vec3::ONE);
        let mut timed = config.clone();
        timed.render.time = 10.0;
        for (c, trial) in [(&config, false), (&timed, true)] {
            let mut l = GuidingLearner::new(c, bounds);
            assert!(!l.trial_due());
            l.passes = TRIAL_MIN_PASSES;
            l.training_samples = STOP_MIN_REGIONS * l.split_threshold as u64;
            assert_eq!(l.trial_due(), trial);
            let plain = (0..65536).filter(|&p| l.pixel_plain(p)).count();
            if trial {
                assert!((plain as f64 / 65536.0 - 0.125).abs() < 0.01, "{plain}");
            } else {
                assert_eq!(plain, 0);
            }
            l.trial = Some(TrialOutcome {
                pass: 4,
                technique: Some(2.0),
                plain: Some(1.0),
                kept: false,
                with_splitting: None,
                splitting_off: false,
            });
            assert!(!l.trial_due() && !l.pixel_plain(1) && l.plain_won());
        }
    }
}
