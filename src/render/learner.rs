//! The learner hook: how a technique that learns while it renders (path guiding, the pixel
//! estimate of adjoint-driven roulette) joins the driver without the driver knowing it by name.
//!
//! A pass runs with the learner read-only: each worker task gets its own
//! [`Learner::Recorder`], which sees every path vertex. After the pass the driver hands the
//! recorders back in row order (so the merge is deterministic) with the film, and the learner
//! updates itself; that time is render time. The next pass's tracer is configured from the
//! updated learner.

use crate::film::Film;
use crate::integrator::{NoRecorder, PathRecorder, PathTracer};

/// What a learner reports for the summary and `--stats`.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LearnerStats {
    pub name: String,
    /// Seconds spent in `after_pass` (counted as render time).
    pub update_seconds: f64,
    /// Training samples used so far.
    pub training_samples: u64,
    /// Nodes of the learner's spatial structure and its heap memory.
    pub nodes: usize,
    pub memory_bytes: usize,
    /// Share of scattering decisions that used the learned distribution.
    pub guided_share: f64,
    /// Training stopped after this many passes because the learned structure no longer paid
    /// (None: it trained on its full schedule, or still does).
    pub stopped_after: Option<u32>,
    /// The trial of the learned technique against the plain path tracer, once decided.
    pub trial: Option<TrialOutcome>,
}

/// A learner's trial of its technique against the plain path tracer: in one training pass
/// an eighth of the pixels (chosen by a hash of the pixel index) render plain, and each part's
/// relative variance times cost per camera sample is measured from that pass's own samples.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrialOutcome {
    /// The pass (1-based) the trial ran in.
    pub pass: u32,
    /// Relative variance × cost per camera sample of the technique's half and of the plain
    /// half (None: too few pixels to tell).
    pub technique: Option<f64>,
    pub plain: Option<f64>,
    /// Did the technique stay on? (Off: the plain path tracer renders the rest.)
    pub kept: bool,
}

/// A technique that learns between passes.
pub trait Learner: Sync {
    /// Per-task recorder of path vertices.
    type Recorder: PathRecorder + Send;

    /// Called before each pass with the number of camera samples it will trace.
    fn before_pass(&mut self, _camera_samples: u64) {}

    /// A fresh recorder for one worker task (row `row` of a pass).
    fn recorder(&self, row: u32) -> Self::Recorder;

    /// Configures the tracer of the next pass (read-only during it) from what was learned.
    fn configure<'a>(&'a self, tracer: &mut PathTracer<'a>);

    /// The pixel's estimated luminance for the path context, if this learner keeps one.
    fn pixel_estimate(&self, _pixel: u32) -> Option<f32> {
        None
    }

    /// Does `pixel` render with the plain path tracer in the coming pass (a trial of the
    /// learned technique against it)?
    fn pixel_plain(&self, _pixel: u32) -> bool {
        false
    }

    /// Updates from a completed pass: the film after it and the pass's recorders, in row
    /// order. `spp` is the film's samples per pixel after the pass.
    fn after_pass(&mut self, film: &Film, recorders: Vec<Self::Recorder>, spp: u32);

    /// Will `after_pass` still change anything? While it will, the driver keeps pass sizes on a
    /// fixed schedule (1, 2, 4, … spp) so a render with a sample budget stays a function of
    /// the seed and the sample count only.
    fn is_learning(&self) -> bool;

    /// Learner state for a checkpoint (None: nothing to keep).
    fn state(&self) -> Option<serde_json::Value> {
        None
    }

    /// Restores checkpointed state.
    fn restore(&mut self, _state: &serde_json::Value) -> Result<(), String> {
        Ok(())
    }

    fn stats(&self) -> Option<LearnerStats> {
        None
    }
}

/// A render without learning.
pub struct NoLearner;

impl Learner for NoLearner {
    type Recorder = NoRecorder;
    #[inline]
    fn recorder(&self, _row: u32) -> NoRecorder {
        NoRecorder
    }
    fn configure<'a>(&'a self, _tracer: &mut PathTracer<'a>) {}
    fn after_pass(&mut self, _film: &Film, _recorders: Vec<NoRecorder>, _spp: u32) {}
    fn is_learning(&self) -> bool {
        false
    }
}
