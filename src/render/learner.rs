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
    /// For a technique that splits (held back until the trial): relative variance × cost per
    /// camera sample of a part of the technique's pixels rendered with splitting (None: no
    /// such part, or too few pixels); `technique` is then the technique with roulette only.
    #[serde(default)]
    pub with_splitting: Option<f64>,
    /// Does splitting stay off after the trial (roulette alone was the more efficient)?
    #[serde(default)]
    pub splitting_off: bool,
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

    /// Does `pixel` render with the technique's splitting in the coming pass (the trial's
    /// judge of splitting, which the other pixels hold back until then)?
    fn pixel_split(&self, _pixel: u32) -> bool {
        false
    }

    /// Updates from a completed pass: the film after it and the pass's recorders, in row
    /// order. `spp` is the film's samples per pixel after the pass.
    fn after_pass(&mut self, film: &Film, recorders: Vec<Self::Recorder>, spp: u32);

    /// Will `after_pass` still change anything? While it will, the driver keeps pass sizes on a
    /// fixed schedule (1, 2, 4, … spp) so a render with a sample budget stays a function of
    /// the seed and the sample count only. Once false it stays false: the driver then runs
    /// passes without the learner's recorders (see [`Frozen`]) and hands `after_pass` none.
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

/// A learner that has stopped learning, for the passes after: its tracer configuration and
/// pixel context (the adjoint window's pixel estimate), with no recorder. The path loop is
/// then the plain one (`NoRecorder` builds no vertex and makes no call): with the learner's
/// recorder, even recording nothing, the loop kept its calls and checks, and a guided cornell
/// render whose trial had switched guiding off rendered 3–10% fewer samples per second than
/// the plain tracer.
pub struct Frozen<'a, L>(pub &'a L);

impl<L: Learner> Learner for Frozen<'_, L> {
    type Recorder = NoRecorder;
    #[inline]
    fn recorder(&self, _row: u32) -> NoRecorder {
        NoRecorder
    }
    fn configure<'a>(&'a self, tracer: &mut PathTracer<'a>) {
        self.0.configure(tracer);
    }
    #[inline]
    fn pixel_estimate(&self, pixel: u32) -> Option<f32> {
        self.0.pixel_estimate(pixel)
    }
    #[inline]
    fn pixel_plain(&self, pixel: u32) -> bool {
        self.0.pixel_plain(pixel)
    }
    #[inline]
    fn pixel_split(&self, pixel: u32) -> bool {
        self.0.pixel_split(pixel)
    }
    fn after_pass(&mut self, _film: &Film, _recorders: Vec<NoRecorder>, _spp: u32) {}
    fn is_learning(&self) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A learner with a pixel context of its own.
    struct Context;
    impl Learner for Context {
        type Recorder = NoRecorder;
        fn recorder(&self, _row: u32) -> NoRecorder {
            NoRecorder
        }
        fn configure<'a>(&'a self, _tracer: &mut PathTracer<'a>) {}
        fn pixel_estimate(&self, pixel: u32) -> Option<f32> {
            (!pixel.is_multiple_of(3)).then_some(pixel as f32 * 0.5)
        }
        fn pixel_plain(&self, pixel: u32) -> bool {
            pixel.is_multiple_of(2)
        }
        fn pixel_split(&self, pixel: u32) -> bool {
            pixel % 4 == 1
        }
        fn after_pass(&mut self, _film: &Film, _recorders: Vec<NoRecorder>, _spp: u32) {}
        fn is_learning(&self) -> bool {
            false
        }
    }

    #[test]
    fn frozen_keeps_the_pixel_context_and_records_nothing() {
        let inner = Context;
        let frozen = Frozen(&inner);
        for pixel in 0..64 {
            assert_eq!(frozen.pixel_estimate(pixel), inner.pixel_estimate(pixel));
            assert_eq!(frozen.pixel_plain(pixel), inner.pixel_plain(pixel));
            assert_eq!(frozen.pixel_split(pixel), inner.pixel_split(pixel));
        }
        assert!(!frozen.is_learning());
        const { assert!(!<Frozen<'_, Context> as Learner>::Recorder::ENABLED) };
    }
}
