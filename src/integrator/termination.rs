//! Termination policies: after each bounce the integrator asks whether the path stops or
//! continues (and with what weight). The policy sees only a small context, so adjoint-driven
//! roulette and splitting (Vorba & Křivánek 2016), which also needs the film's per-pixel
//! estimate, can be added as another variant without touching the path loop.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// The `integrator.rr` setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RouletteKind {
    /// Never terminate early (paths end at `max_depth` or when they leave the scene).
    None,
    /// Survival probability min(1, max component of throughput).
    Throughput,
}

/// What the policy decides for a path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decision {
    Stop,
    /// Continue, dividing the throughput by `survival` (≤ 1) to stay unbiased.
    Continue {
        survival: f32,
    },
}

/// What the policy may look at.
#[derive(Clone, Copy, Debug)]
pub struct TerminationContext {
    /// Bounces done so far (0 = camera ray).
    pub depth: u32,
    /// Path throughput, including the radiance scaling of refraction.
    pub throughput: Vec3,
    /// Accumulated η² of refractions, undone for the survival test (pbrt-v4's `etaScale`), so
    /// paths inside glass are not killed for a scaling that cancels on the way out.
    pub eta_scale: f32,
}

/// A termination policy.
#[derive(Clone, Copy, Debug)]
pub enum Termination {
    Never,
    /// Russian roulette on the throughput from bounce `start_depth` on.
    Throughput {
        start_depth: u32,
    },
}

impl Termination {
    pub fn new(kind: RouletteKind, start_depth: u32) -> Self {
        match kind {
            RouletteKind::None => Termination::Never,
            RouletteKind::Throughput => Termination::Throughput { start_depth },
        }
    }

    /// Decides with one uniform random number `u`.
    #[inline]
    pub fn decide(&self, ctx: &TerminationContext, u: f32) -> Decision {
        match *self {
            Termination::Never => Decision::Continue { survival: 1.0 },
            Termination::Throughput { start_depth } => {
                if ctx.depth < start_depth {
                    return Decision::Continue { survival: 1.0 };
                }
                let q = (ctx.throughput * ctx.eta_scale).max_element().min(1.0);
                if !(q > 0.0) || u >= q {
                    Decision::Stop
                } else {
                    Decision::Continue { survival: q }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roulette_is_unbiased() {
        let t = Termination::new(RouletteKind::Throughput, 0);
        let ctx = TerminationContext {
            depth: 3,
            throughput: Vec3::new(0.3, 0.1, 0.2),
            eta_scale: 1.0,
        };
        let n = 100_000;
        let mut sum = 0.0f64;
        for i in 0..n {
            let u = crate::sampling::SampleStream::new(4, i, 0).next_1d();
            if let Decision::Continue { survival } = t.decide(&ctx, u) {
                sum += 1.0 / survival as f64;
            }
        }
        let mean = sum / n as f64;
        assert!((mean - 1.0).abs() < 0.02, "E[weight] = {mean}");
        assert_eq!(
            Termination::Never.decide(&ctx, 0.99),
            Decision::Continue { survival: 1.0 }
        );
        let zero = TerminationContext {
            throughput: Vec3::ZERO,
            ..ctx
        };
        assert_eq!(t.decide(&zero, 0.0), Decision::Stop);
    }
}
