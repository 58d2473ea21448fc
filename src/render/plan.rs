//! Pass planning: how many samples each pixel gets in the next pass. Uniform passes grow
//! towards a target pass length (responsive progress and interrupts, little per-pass
//! overhead); while a learner is still learning they follow a fixed doubling schedule
//! (1, 2, 4, … spp) instead, so what it learns never depends on the machine's speed; adaptive
//! passes take their per-pixel counts from the error estimate ([`crate::film::adaptive`]).

use super::StopReason;
use crate::film::adaptive::Adaptive;
use crate::film::{Film, Tally};
use crate::shard::Shard;
use std::time::{Duration, Instant};

/// The samples of one pass.
#[derive(Clone, Debug, PartialEq)]
pub enum PassPlan {
    /// The same count for every pixel.
    Uniform(u32),
    /// A count per pixel (row-major).
    PerPixel(Vec<u32>),
}

impl PassPlan {
    #[inline]
    pub fn samples_of(&self, pixel: usize) -> u32 {
        match self {
            PassPlan::Uniform(n) => *n,
            PassPlan::PerPixel(v) => v[pixel],
        }
    }
}

/// The driver's planning state, carried from pass to pass.
pub struct Planner {
    target: u32,
    total_budget: u64,
    n_pixels: u64,
    max_pass: f64,
    seed: u64,
    adaptive: Option<Adaptive>,
    timed: bool,
    /// Samples per pixel done in uniform passes (the film's minimum in adaptive ones).
    pub done: u32,
    pass_spp: u32,
    seconds_per_sample: Option<f64>,
    /// Multiplier of the adaptive pass budget under a time budget (1 otherwise, so that a
    /// sample-budget render is the same whatever the machine's speed).
    adaptive_scale: f64,
    /// Adaptive passes done (the allocation's rounding hash uses it; restored on resume).
    pub adaptive_passes: u32,
    pub last_active: usize,
    /// Converged share and mean error of the last adaptive plan.
    pub last_plan_info: (f32, f32),
    pub adaptive_time: Duration,
    /// Was the current pass adaptive?
    adaptive_pass: bool,
    /// The active pixels of the current adaptive plan: committed to `last_active` (and the
    /// pass counted in `adaptive_passes`) only when the pass completes, so a dropped pass
    /// (interrupted, or over its deadline) leaves the state a checkpoint saves untouched.
    pending_active: usize,
    /// Scale the warm-up with a time budget: the largest share of the expected spp it may
    /// take (0: the warm-up is `min_spp`, as under a sample budget).
    warmup_share: f64,
    /// The `min_spp` the warm-up may not exceed (the configured or automatic one).
    max_warmup: u32,
}

/// The fewest samples per pixel a scaled warm-up gives (the error estimate of fewer is too
/// rough to allocate by, even judged over a neighbourhood).
pub const MIN_WARMUP_SPP: u32 = 16;

/// The warm-up of a time-budgeted adaptive render: `share` of the spp the budget is expected to
/// reach (`done` plus what the remaining seconds buy at the measured rate), within
/// [[`MIN_WARMUP_SPP`], `max`].
pub fn scaled_warmup(share: f64, done: u32, expected_more: f64, max: u32) -> u32 {
    let expected = done as f64 + expected_more.max(0.0);
    ((share * expected).round().min(u32::MAX as f64) as u32).clamp(MIN_WARMUP_SPP.min(max), max)
}

impl Planner {
    /// `target` spp (u32::MAX: none), `timed` if a time budget applies, `max_pass` the wanted
    /// pass length in seconds; `resumed` the state of a resumed render (default: none);
    /// `warmup_share` > 0 scales the warm-up to the time budget (at most that share of the spp
    /// the budget is expected to reach; only with `timed`), 0 keeps `min_spp`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        tally: &Tally,
        target: u32,
        timed: bool,
        max_pass: f64,
        seed: u64,
        adaptive: Option<Adaptive>,
        resumed: &crate::checkpoint::DriverState,
        warmup_share: f64,
    ) -> Self {
        let (passes, last_active) = (resumed.passes, resumed.last_active);
        let n_pixels = tally.pixels;
        Self {
            target,
            total_budget: if target == u32::MAX {
                u64::MAX
            } else {
                target as u64 * n_pixels
            },
            n_pixels,
            max_pass,
            seed,
            adaptive,
            timed,
            done: tally.min_spp,
            pass_spp: resumed.pass_spp.max(1),
            seconds_per_sample: None,
            adaptive_scale: 1.0,
            adaptive_passes: passes,
            last_active: if last_active > 0 {
                last_active as usize
            } else {
                n_pixels as usize
            },
            last_plan_info: (0.0, f32::INFINITY),
            adaptive_time: Duration::ZERO,
            adaptive_pass: false,
            pending_active: 0,
            warmup_share: if timed { warmup_share.max(0.0) } else { 0.0 },
            max_warmup: adaptive.map_or(0, |a| a.min_spp),
        }
    }

    /// The next pass and its total sample count, or why the render stops. `remaining` is the
    /// time left of a budget.
    pub fn next(
        &mut self,
        film: &Film,
        tally: &Tally,
        remaining: Option<f64>,
    ) -> Result<(PassPlan, u64), StopReason> {
        let spent = tally.samples;
        if self.budget_spent(tally) {
            return Err(StopReason::SampleBudget);
        }
        // Adaptive renders start with uniform passes up to min_spp (time-sized like any uniform
        // pass), then plan by error. Under a time budget the warm-up (and with it the stop
        // rule's min_spp) scales with the spp the budget is expected to reach, re-estimated
        // after every warm-up pass and fixed when the adaptive passes begin.
        if let (Some(a), Some(rem), Some(sps)) =
            (self.adaptive.as_mut(), remaining, self.seconds_per_sample)
            && self.warmup_share > 0.0
            && self.done < a.min_spp
        {
            let more = rem / (sps * self.n_pixels as f64).max(1e-12);
            a.min_spp = scaled_warmup(self.warmup_share, self.done, more, self.max_warmup);
        }
        let warmup = self.adaptive.map(|a| a.min_spp.min(self.target));
        let mode = match (self.adaptive, warmup) {
            (Some(a), Some(wt)) if self.done >= wt => Some(a),
            _ => None,
        };
        self.adaptive_pass = mode.is_some();
        let Some(a) = mode else {
            let cap = warmup.unwrap_or(self.target);
            let mut n = self
                .pass_spp
                .min(cap - self.done)
                .min(self.target - self.done);
            if let (Some(rem), Some(sps)) = (remaining, self.seconds_per_sample) {
                // Size the pass to end at the deadline (at least one sample per pixel).
                let fits = (rem / (sps * self.n_pixels as f64)).ceil().max(1.0);
                n = n.min(fits as u32).max(1);
            }
            self.pass_spp = n;
            return Ok((PassPlan::Uniform(n), n as u64 * self.n_pixels));
        };
        let t_plan = Instant::now();
        // The active set of the previous plan sizes this pass's budget.
        let budget =
            ((a.step as f64 * self.last_active as f64 * self.adaptive_scale).ceil() as u64).max(1);
        let mut budget = budget.min(self.total_budget - spent);
        if let (Some(rem), Some(sps)) = (remaining, self.seconds_per_sample) {
            budget = budget.min(((rem / sps).ceil() as u64).max(1));
        }
        let p = crate::film::adaptive::plan(film, &a, budget, self.adaptive_passes, self.seed);
        self.last_plan_info = (p.converged_share, p.mean_error);
        self.pending_active = p.active.max(1);
        self.adaptive_time += t_plan.elapsed();
        if p.active == 0 {
            return Err(StopReason::Converged);
        }
        if p.total == 0 {
            return Err(StopReason::SampleBudget);
        }
        Ok((PassPlan::PerPixel(p.samples), p.total))
    }

    /// Has the film (whose counts `tally` has) reached the sample budget (no pass follows)?
    pub fn budget_spent(&self, tally: &Tally) -> bool {
        tally.samples >= self.total_budget || (self.adaptive.is_none() && self.done >= self.target)
    }

    /// How long past the deadline a pass of `total` samples may run before it is dropped.
    pub fn slack(&self, total: u64, time_budget: f64) -> Duration {
        Duration::from_secs_f64(
            (0.02 * time_budget)
                .max(2.0 * self.seconds_per_sample.unwrap_or(0.0) * total as f64)
                .max(0.1),
        )
    }

    /// The planner for `config`'s budgets and adaptive settings; `max_pass_seconds` is the
    /// wanted pass length (0: 0.5 s).
    pub fn from_config(
        tally: &Tally,
        config: &crate::config::Config,
        max_pass_seconds: f64,
        resumed: &crate::checkpoint::DriverState,
    ) -> Self {
        // A shard renders its share of the sample indices.
        let shard = crate::shard::Shard::parse(&config.render.shard).unwrap_or(Shard::WHOLE);
        let target = if config.render.spp == 0 {
            u32::MAX
        } else {
            shard.share(config.render.spp)
        };
        let max_pass = if max_pass_seconds > 0.0 {
            max_pass_seconds
        } else {
            0.5
        };
        let timed = config.render.time > 0.0;
        let adaptive = config.adaptive.enabled.then(|| {
            let mut a = config.adaptive.resolve();
            a.cost_aware = match config.adaptive.cost {
                crate::film::adaptive::CostMode::Auto => timed,
                crate::film::adaptive::CostMode::On => true,
                crate::film::adaptive::CostMode::Off => false,
            };
            a
        });
        // Only the automatic min_spp scales (a configured one is the user's floor).
        let share = if config.adaptive.min_spp == 0 {
            config.adaptive.warmup_share as f64
        } else {
            0.0
        };
        Self::new(
            tally,
            target,
            timed,
            max_pass,
            config.render.seed,
            adaptive,
            resumed,
            share,
        )
    }

    /// The spp target (u32::MAX: none).
    pub fn target(&self) -> u32 {
        self.target
    }

    /// Is this an adaptive render?
    pub fn is_adaptive(&self) -> bool {
        self.adaptive.is_some()
    }

    /// Seconds per sample measured over the passes of this run (None before the first).
    pub fn seconds_per_sample(&self) -> Option<f64> {
        self.seconds_per_sample
    }

    /// Samples per pixel of the next uniform pass (for checkpoints).
    pub fn pass_spp(&self) -> u32 {
        self.pass_spp
    }

    /// Records a completed pass of `total` samples that took `seconds`.
    pub fn completed(&mut self, tally: &Tally, total: u64, seconds: f64, learning: bool) {
        if self.adaptive_pass {
            self.done = tally.min_spp;
            self.adaptive_passes += 1;
            self.last_active = self.pending_active;
        } else {
            self.done += self.pass_spp;
        }
        let total = total.max(1);
        let sps = seconds / total as f64;
        self.seconds_per_sample = Some(match self.seconds_per_sample {
            Some(old) => 0.5 * (old + sps),
            None => sps,
        });
        if learning {
            // The training schedule: each pass twice the last, whatever the timing.
            self.pass_spp = self.pass_spp.saturating_mul(2);
        } else {
            // Grow passes towards `max_pass` seconds each.
            let per_spp = sps * self.n_pixels as f64;
            let ideal = (self.max_pass / per_spp.max(1e-12)).clamp(1.0, 1e6) as u32;
            self.pass_spp = ideal.min(self.pass_spp.saturating_mul(2)).max(1);
        }
        if self.timed
            && let Some(a) = self.adaptive
        {
            let ideal = self.max_pass / (sps.max(1e-12) * a.step as f64 * self.last_active as f64);
            self.adaptive_scale = ideal.clamp(0.25, (self.adaptive_scale * 2.0).max(1.0));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::film::adaptive::{Adaptive, ErrorEstimator};
    use glam::Vec3;

    /// A pass that is planned but dropped (Ctrl-C, deadline) leaves the adaptive state a
    /// checkpoint stores as it was, so a resume plans the same pass again; before, the pass
    /// count (the allocation's rounding hash) and the active set were advanced at planning and
    /// a resumed render differed from an uninterrupted one (relMSE 5·10⁻⁶).
    #[test]
    fn a_dropped_adaptive_pass_leaves_the_saved_state_unchanged() {
        let mut film = Film::new(8, 8);
        for (i, p) in film.pixels.iter_mut().enumerate() {
            for k in 0..4 {
                let v = ((i * 7 + k * 13) % 10) as f32 * 0.1;
                p.add(Vec3::splat(v), Vec3::ONE, Vec3::Z, 1.0);
            }
        }
        let a = Adaptive {
            threshold: 0.0,
            min_spp: 4,
            step: 4,
            estimator: ErrorEstimator::Variance,
            cost_aware: false,
        };
        let fresh = crate::checkpoint::DriverState::default();
        let mut planner = Planner::new(&film.tally(), 64, false, 0.5, 1, Some(a), &fresh, 0.0);
        let before = (planner.adaptive_passes, planner.last_active);
        let (first, _) = planner.next(&film, &film.tally(), None).unwrap();
        assert_eq!((planner.adaptive_passes, planner.last_active), before);
        // Planned again after the drop: the very same pass.
        let (again, total) = planner.next(&film, &film.tally(), None).unwrap();
        assert_eq!(first, again);
        planner.completed(&film.tally(), total, 0.01, false);
        assert_eq!(planner.adaptive_passes, before.0 + 1);
    }

    #[test]
    fn the_warm_up_scales_with_the_budget() {
        assert_eq!(scaled_warmup(0.25, 4, 96.0, 40), 25);
        assert_eq!(scaled_warmup(0.25, 1, 20.0, 40), MIN_WARMUP_SPP);
        assert_eq!(scaled_warmup(0.25, 1, 1e6, 40), 40);
        // A configured min_spp below the floor stays the ceiling.
        assert_eq!(scaled_warmup(0.25, 1, 1e6, 4), 4);
        // A timed planner: after a first pass of 1 spp at 1 ms per sample on 8×8 pixels
        // (64 ms per spp), 6.4 s left buy 100 spp more: the warm-up is a quarter of 101.
        // (The film starts empty: the planner counts the completed pass as 1 spp done.)
        let film = Film::new(8, 8);
        let a = Adaptive {
            threshold: 0.01,
            min_spp: 40,
            step: 4,
            estimator: ErrorEstimator::Variance,
            cost_aware: true,
        };
        let fresh = crate::checkpoint::DriverState::default();
        let mut planner =
            Planner::new(&film.tally(), u32::MAX, true, 0.5, 1, Some(a), &fresh, 0.25);
        planner.completed(&film.tally(), 64, 0.064, false);
        let (plan, _) = planner.next(&film, &film.tally(), Some(6.4)).unwrap();
        assert_eq!(planner.adaptive.unwrap().min_spp, 25);
        assert!(matches!(plan, PassPlan::Uniform(n) if n <= 24), "{plan:?}");
        // Without a time budget the warm-up is min_spp, whatever the share asked for.
        let mut untimed = Planner::new(&film.tally(), 64, false, 0.5, 1, Some(a), &fresh, 0.25);
        untimed.completed(&film.tally(), 64, 0.064, false);
        untimed.next(&film, &film.tally(), None).unwrap();
        assert_eq!(untimed.adaptive.unwrap().min_spp, 40);
    }
}
