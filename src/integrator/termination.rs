//! Termination policies: Russian roulette and splitting. The path loop consults a policy at
//! two fixed points of every bounce, each with the random number of its own dimension:
//!
//! - [`Termination::after_bounce`], once a direction is sampled and before its ray is traced
//!   (throughput roulette decides here: a killed path costs no ray);
//! - [`Termination::at_vertex`], once the next vertex is found and its scattering object is
//!   built, before next-event estimation (a weight window decides here: it needs the vertex to
//!   know the expected contribution, and each child of a split does its own light sample and
//!   BSDF sample).
//!
//! A policy sees only a small [`TerminationContext`], so adjoint-driven roulette and splitting
//! (Vorba & Křivánek 2016), which needs the pixel estimate and the adjoint, is one more variant
//! here, not a change to the path loop.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// The `integrator.rr` setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RouletteKind {
    /// Throughput roulette for a plain path tracer, efficiency-aware roulette with path
    /// guiding ([`crate::config::Config::roulette`] resolves it).
    Auto,
    /// Never terminate early (paths end at `max_depth` or when they leave the scene).
    None,
    /// Survival probability min(1, max component of throughput).
    Throughput,
    /// Adjoint-driven roulette (and splitting, with `integrator.splitting`): a weight window
    /// around the pixel estimate over the expected radiance at the vertex (Vorba & Křivánek
    /// 2016), with the guiding field's radiance estimate as the adjoint.
    Adjoint,
    /// Efficiency-aware roulette and splitting (after Rath et al. 2022, "EARS"): the split
    /// factor that minimises the image's relative variance × cost, from the second moment and
    /// cost of the radiance leaving each vertex (learned by the guiding field) and the image's
    /// variance and cost per camera sample (from the film).
    Efficiency,
}

/// What the policy decides for a path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decision {
    Stop,
    /// Continue, dividing the throughput by `survival` (≤ 1) to stay unbiased.
    Continue {
        survival: f32,
    },
    /// Continue as `n` ≥ 1 independent children, each with the throughput divided by `q`,
    /// where E[n] = q (so the expected total weight of the children is the parent's).
    Split {
        n: u32,
        q: f32,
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
    /// The pixel's estimated value Ĩ (luminance, from earlier passes), if known.
    pub pixel_estimate: Option<f32>,
    /// The expected radiance L̃ leaving this vertex towards the previous one (luminance), if
    /// known: the adjoint of Vorba & Křivánek 2016. For efficiency-aware roulette: the root
    /// second moment over root cost of the radiance leaving the vertex.
    pub adjoint: Option<f32>,
    /// Efficiency-aware roulette: the root variance over root cost of the same — once the
    /// region has seen enough splits, the variance at a vertex that its splits measured (what a
    /// split is judged by; see [`crate::guiding::Region::roulette_factors`]); `None` for other
    /// policies.
    pub adjoint_spread: Option<f32>,
}

/// The weight window of Vorba & Křivánek 2016, §4 (after Booth's weight windows in neutron
/// transport): with centre C = Ĩ / L̃ and ratio `s`, the window is [δ⁻, δ⁺] with
/// δ⁻ = 2C / (1 + s) and δ⁺ = s·δ⁻. A path of weight `w` below the window survives with
/// probability w / δ⁻ (and then weighs δ⁻); above it, it splits into n = ⌊w/δ⁺ + u⌋ ≥ 1 children
/// of weight w / q, q = w / δ⁺; inside it, it continues. `max_split` caps n (q is capped with
/// it, which keeps E[n] = q and so the estimate unbiased).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WeightWindow {
    pub lower: f32,
    pub upper: f32,
}

impl WeightWindow {
    /// The window around centre `c` with ratio `s` (> 1).
    #[inline]
    pub fn new(c: f32, s: f32) -> Self {
        let lower = 2.0 * c / (1.0 + s);
        Self {
            lower,
            upper: s * lower,
        }
    }

    /// Decides for a path of weight `w` (luminance of the throughput) with one uniform `u`.
    #[inline]
    pub fn decide(&self, w: f32, u: f32, splitting: bool, max_split: u32) -> Decision {
        if !(w > 0.0) || !w.is_finite() {
            return Decision::Stop;
        }
        if w < self.lower {
            // Survival probability w/δ⁻ — not δ⁻/w, the inverted ratio of a known bug.
            let survival = w / self.lower;
            return if u < survival {
                Decision::Continue { survival }
            } else {
                Decision::Stop
            };
        }
        if splitting && w > self.upper {
            return decide_factor(w / self.upper, u, true, max_split);
        }
        Decision::Continue { survival: 1.0 }
    }
}

/// Survival probability below which efficiency-aware roulette does not go (a bound on the
/// weight a surviving path can gain, 1/0.05 = 20, so a misjudged estimate cannot make
/// fireflies).
pub const MIN_SURVIVAL: f32 = 0.05;

/// The split factor q as a decision with one uniform `u`: q < 1 survives with probability
/// max(q, [`MIN_SURVIVAL`]); q > 1 (when splitting) becomes n = ⌊q + u⌋ children of weight
/// 1/q, capped at `max_split` (q capped with it, so E[n] = q still holds).
#[inline]
pub fn decide_factor(q: f32, u: f32, splitting: bool, max_split: u32) -> Decision {
    if !(q > 0.0) || !q.is_finite() {
        return Decision::Continue { survival: 1.0 };
    }
    if q < 1.0 {
        let survival = q.max(MIN_SURVIVAL);
        return if u < survival {
            Decision::Continue { survival }
        } else {
            Decision::Stop
        };
    }
    if splitting && max_split > 1 {
        let q = q.min(max_split as f32);
        let n = ((q + u) as u32).clamp(1, max_split);
        if !(n == 1 && q < 1.0 + f32::EPSILON) {
            return Decision::Split { n, q };
        }
    }
    Decision::Continue { survival: 1.0 }
}

/// Efficiency-aware decision from the two factors of Rath et al. 2022: `by_moment` (from the
/// second moment of the radiance leaving the vertex) decides roulette, `by_variance` (from
/// its variance) decides splitting — a split pays only for the variance it averages away —
/// and where they disagree (the moment asks for more paths, the variance not) the path just
/// continues.
#[inline]
pub fn efficiency_decision(
    by_moment: f32,
    by_variance: f32,
    u: f32,
    splitting: bool,
    max_split: u32,
) -> Decision {
    if by_moment < 1.0 {
        decide_factor(by_moment, u, splitting, max_split)
    } else if by_variance > 1.0 {
        decide_factor(by_variance, u, splitting, max_split)
    } else {
        Decision::Continue { survival: 1.0 }
    }
}

/// A termination policy.
#[derive(Clone, Copy, Debug)]
pub enum Termination {
    Never,
    /// Russian roulette on the throughput from bounce `start_depth` on.
    Throughput {
        start_depth: u32,
    },
    /// A weight window whose centre is the pixel estimate over the adjoint (Vorba & Křivánek
    /// 2016), decided at each vertex from `start_depth` on; where either estimate is missing
    /// the path falls back to throughput roulette at that vertex.
    Window {
        start_depth: u32,
        ratio: f32,
        splitting: bool,
        max_split: u32,
        /// Where the estimates are missing: throughput roulette from this bounce on.
        fallback_depth: u32,
    },
    /// Efficiency-aware roulette and splitting, decided at each vertex from `start_depth` on:
    /// the split factor q = w · a · `gain` / √(Ĩ² + `epsilon`), where w is the path weight, a
    /// the vertex's root second moment of leaving radiance over root cost
    /// ([`TerminationContext::adjoint`]), Ĩ the pixel estimate and `gain` = √(C̄ / V̄) the
    /// image's cost over relative variance per camera sample. This is the q minimising
    /// (V + w²M₂/q)(C + q·C_x) — variance times cost — with V and C the camera sample's
    /// relative variance and cost (Rath et al. 2022, §4, with the image's relMSE as the
    /// objective). Where any estimate is missing (`gain` 0 before the learner sets it) the
    /// path falls back to throughput roulette.
    Efficiency {
        start_depth: u32,
        splitting: bool,
        max_split: u32,
        fallback_depth: u32,
        gain: f32,
        epsilon: f32,
        /// A camera sample's tree splits no more past this many vertices: a small multiple
        /// of the mean cost of a camera sample (set with `gain`), so a misjudged factor
        /// cannot multiply the time per sample (the path loop's fixed caps still apply).
        tree_vertices: u32,
    },
}

/// Efficiency-aware splitting stops in a camera sample's tree past this many times the mean
/// vertices of a camera sample.
pub const EFFICIENCY_TREE_BUDGET: f32 = 4.0;

/// Children one vertex may split into, at most (the cap the path loop's tree caps add to).
pub const MAX_SPLIT: u32 = 8;

impl Termination {
    /// The policy for `kind`; `start_depth` is `integrator.rr_depth`, `ratio` the window's
    /// s and `splitting` whether heavy paths split (both only for `adjoint`).
    pub fn new(kind: RouletteKind, start_depth: u32, ratio: f32, splitting: bool) -> Self {
        match kind {
            RouletteKind::None => Termination::Never,
            RouletteKind::Throughput | RouletteKind::Auto => {
                Termination::Throughput { start_depth }
            }
            RouletteKind::Adjoint => Termination::Window {
                start_depth: 1,
                ratio,
                splitting,
                max_split: MAX_SPLIT,
                fallback_depth: start_depth,
            },
            RouletteKind::Efficiency => Termination::Efficiency {
                start_depth: 1,
                splitting,
                max_split: MAX_SPLIT,
                fallback_depth: start_depth,
                gain: 0.0,
                epsilon: 0.0,
                tree_vertices: u32::MAX,
            },
        }
    }

    /// Can this policy split paths?
    pub fn splits(&self) -> bool {
        match *self {
            Termination::Window { splitting, .. } | Termination::Efficiency { splitting, .. } => {
                splitting
            }
            _ => false,
        }
    }

    /// The same policy with splitting off (roulette only): what the trial measures a
    /// splitting technique against, and what renders after the trial found splitting does not
    /// pay.
    pub fn without_splitting(mut self) -> Self {
        match &mut self {
            Termination::Window { splitting, .. } | Termination::Efficiency { splitting, .. } => {
                *splitting = false
            }
            _ => {}
        }
        self
    }

    /// Sets the image-level factors of the efficiency-aware policy (no-op for others): the
    /// gain, ε and the mean vertices of a camera sample (which bounds its split trees to
    /// [`EFFICIENCY_TREE_BUDGET`] times that).
    pub fn set_efficiency(&mut self, image_gain: f32, image_epsilon: f32, mean_vertices: f32) {
        if let Termination::Efficiency {
            gain,
            epsilon,
            tree_vertices,
            ..
        } = self
        {
            *gain = image_gain;
            *epsilon = image_epsilon;
            *tree_vertices = if mean_vertices > 0.0 && mean_vertices.is_finite() {
                (EFFICIENCY_TREE_BUDGET * mean_vertices)
                    .ceil()
                    .clamp(2.0, 1e9) as u32
            } else {
                u32::MAX
            };
        }
    }

    /// Vertices past which a camera sample's tree splits no more under this policy.
    #[inline]
    pub fn tree_vertex_budget(&self) -> u32 {
        match self {
            Termination::Efficiency { tree_vertices, .. } => *tree_vertices,
            _ => u32::MAX,
        }
    }

    /// Does this policy take the efficiency-aware adjoint (second moment over cost) rather
    /// than the expected radiance?
    #[inline]
    pub fn wants_efficiency_adjoint(&self) -> bool {
        matches!(self, Termination::Efficiency { .. })
    }

    /// Does this policy decide at vertices (and so need the pixel estimate and adjoint)?
    #[inline]
    pub fn decides_at_vertex(&self) -> bool {
        matches!(
            self,
            Termination::Window { .. } | Termination::Efficiency { .. }
        )
    }

    /// The decision after a bounce, before its ray is traced.
    #[inline]
    pub fn after_bounce(&self, ctx: &TerminationContext, u: f32) -> Decision {
        match *self {
            Termination::Throughput { start_depth } if ctx.depth >= start_depth => {
                throughput_roulette(ctx, u)
            }
            _ => Decision::Continue { survival: 1.0 },
        }
    }

    /// The decision at a vertex, before its light sample and scattering.
    #[inline]
    pub fn at_vertex(&self, ctx: &TerminationContext, u: f32) -> Decision {
        match *self {
            Termination::Window {
                start_depth,
                ratio,
                splitting,
                max_split,
                fallback_depth,
            } if ctx.depth >= start_depth => {
                let w = crate::color::luminance(ctx.throughput * ctx.eta_scale);
                match (ctx.pixel_estimate, ctx.adjoint) {
                    (Some(i), Some(l)) if i > 0.0 && l > 0.0 && (i / l).is_finite() => {
                        WeightWindow::new(i / l, ratio).decide(w, u, splitting, max_split)
                    }
                    _ if ctx.depth >= fallback_depth => throughput_roulette(ctx, u),
                    _ => Decision::Continue { survival: 1.0 },
                }
            }
            Termination::Efficiency {
                start_depth,
                splitting,
                max_split,
                fallback_depth,
                gain,
                epsilon,
                ..
            } if ctx.depth >= start_depth => {
                let w = crate::color::luminance(ctx.throughput);
                match (ctx.pixel_estimate, ctx.adjoint) {
                    (Some(i), Some(a)) if gain > 0.0 && a > 0.0 => {
                        if !(w > 0.0) || !w.is_finite() {
                            return Decision::Stop;
                        }
                        let scale = w * gain / (i * i + epsilon).sqrt();
                        efficiency_decision(
                            scale * a,
                            scale * ctx.adjoint_spread.unwrap_or(a),
                            u,
                            splitting,
                            max_split,
                        )
                    }
                    _ if ctx.depth >= fallback_depth => throughput_roulette(ctx, u),
                    _ => Decision::Continue { survival: 1.0 },
                }
            }
            _ => Decision::Continue { survival: 1.0 },
        }
    }
}

/// Survival probability min(1, max component of throughput · η scale).
#[inline]
fn throughput_roulette(ctx: &TerminationContext, u: f32) -> Decision {
    let q = (ctx.throughput * ctx.eta_scale).max_element().min(1.0);
    if !(q > 0.0) || u >= q {
        Decision::Stop
    } else {
        Decision::Continue { survival: q }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx(throughput: Vec3) -> TerminationContext {
        TerminationContext {
            depth: 3,
            throughput,
            eta_scale: 1.0,
            pixel_estimate: None,
            adjoint: None,
            adjoint_spread: None,
        }
    }

    /// E[1/survival · survives] = 1.
    #[test]
    fn roulette_is_unbiased() {
        let t = Termination::new(RouletteKind::Throughput, 0, 5.0, true);
        let c = ctx(Vec3::new(0.3, 0.1, 0.2));
        let n = 100_000;
        let mut sum = 0.0f64;
        for i in 0..n {
            let u = crate::sampling::SampleStream::new(4, i, 0).next_1d();
            if let Decision::Continue { survival } = t.after_bounce(&c, u) {
                sum += 1.0 / survival as f64;
            }
        }
        let mean = sum / n as f64;
        assert!((mean - 1.0).abs() < 0.02, "E[weight] = {mean}");
        assert_eq!(
            Termination::Never.after_bounce(&c, 0.99),
            Decision::Continue { survival: 1.0 }
        );
        assert_eq!(t.after_bounce(&ctx(Vec3::ZERO), 0.0), Decision::Stop);
    }

    /// The expected total weight of what a decision leaves (children × 1/q, or a survivor ×
    /// 1/survival) is the parent's, for weights below, inside and above the window; and the
    /// direction of each decision is the right one (the inverted survival ratio δ⁻/w would
    /// make low-weight paths survive more often than high-weight ones and fail here).
    #[test]
    fn weight_window_is_unbiased_and_decides_the_right_way() {
        let window = WeightWindow::new(1.0, 5.0); // δ⁻ = 1/3, δ⁺ = 5/3
        assert!((window.lower - 1.0 / 3.0).abs() < 1e-6);
        assert!((window.upper - 5.0 / 3.0).abs() < 1e-6);
        let n = 200_000u32;
        for (w, max_split) in [
            (0.01f32, 8),
            (0.1, 8),
            (0.3, 8),
            (1.0, 8),
            (2.0, 8),
            (4.7, 8),
            (9.9, 8),
            (100.0, 8),
            (3.3, 2),
        ] {
            let (mut total, mut survived, mut children) = (0.0f64, 0u32, 0u64);
            for i in 0..n {
                let u = crate::sampling::SampleStream::new(21, i, 0).next_1d();
                match window.decide(w, u, true, max_split) {
                    Decision::Stop => {}
                    Decision::Continue { survival } => {
                        survived += 1;
                        children += 1;
                        total += 1.0 / survival as f64;
                    }
                    Decision::Split { n, q } => {
                        assert!(n >= 1 && n <= max_split, "n = {n}");
                        survived += 1;
                        children += n as u64;
                        total += n as f64 / q as f64;
                    }
                }
            }
            let mean = total / n as f64;
            // Binomial / split-count noise: the standard error is below 0.003 for every case.
            assert!(
                (mean - 1.0).abs() < 0.012,
                "w {w}: E[total weight] = {mean}"
            );
            let share = survived as f64 / n as f64;
            let mean_children = children as f64 / n as f64;
            if w < window.lower {
                let expected = (w / window.lower) as f64;
                assert!(
                    (share - expected).abs() < 0.01,
                    "w {w}: survival {share}, expected w/δ⁻ = {expected}"
                );
            } else if w > window.upper {
                let q = ((w / window.upper) as f64).min(max_split as f64);
                assert!(
                    (mean_children - q).abs() < 0.02 * q,
                    "w {w}: {mean_children} children on average, expected {q}"
                );
            } else {
                assert_eq!(share, 1.0);
                assert_eq!(mean_children, 1.0);
            }
        }
        // Without splitting, heavy paths just continue.
        assert_eq!(
            window.decide(50.0, 0.5, false, 8),
            Decision::Continue { survival: 1.0 }
        );
        assert_eq!(window.decide(f32::NAN, 0.5, true, 8), Decision::Stop);
    }

    /// Without a pixel estimate or adjoint the window policy is throughput roulette; before
    /// `start_depth` it never decides.
    #[test]
    fn window_falls_back_to_throughput_roulette() {
        let t = Termination::Window {
            start_depth: 2,
            ratio: 5.0,
            splitting: true,
            max_split: 8,
            fallback_depth: 2,
        };
        let c = ctx(Vec3::splat(0.25));
        for u in [0.1f32, 0.3] {
            assert_eq!(t.at_vertex(&c, u), throughput_roulette(&c, u));
        }
        let early = TerminationContext { depth: 1, ..c };
        assert_eq!(
            t.at_vertex(&early, 0.99),
            Decision::Continue { survival: 1.0 }
        );
        // With both estimates: a heavy path (w = 0.25 ≫ δ⁺ = 5/3 · 0.01) splits.
        let known = TerminationContext {
            pixel_estimate: Some(0.01),
            adjoint: Some(1.0),
            ..c
        };
        assert!(matches!(t.at_vertex(&known, 0.5), Decision::Split { .. }));
        assert_eq!(
            t.after_bounce(&known, 0.99),
            Decision::Continue { survival: 1.0 }
        );
    }

    /// The efficiency-aware decision keeps the expected weight (Σ children / q, or 1/survival
    /// on survival) at the parent's for factors below, at and above one, kills more the lower
    /// q is, never gives a survivor more than 1/MIN_SURVIVAL, and splits by ⌊q + u⌋.
    #[test]
    fn efficiency_factor_is_unbiased_and_bounded() {
        let n = 20_000;
        for q in [0.01f32, 0.2, 0.7, 1.0, 1.6, 3.3, 7.9, 40.0] {
            let (mut total, mut alive) = (0.0f64, 0usize);
            for i in 0..n {
                let u = (i as f32 + 0.5) / n as f32;
                match decide_factor(q, u, true, MAX_SPLIT) {
                    Decision::Stop => {}
                    Decision::Continue { survival } => {
                        assert!(survival >= MIN_SURVIVAL);
                        total += 1.0 / survival as f64;
                        alive += 1;
                    }
                    Decision::Split { n: k, q: qq } => {
                        assert!((1..=MAX_SPLIT).contains(&k) && qq <= MAX_SPLIT as f32);
                        total += k as f64 / qq as f64;
                        alive += 1;
                    }
                }
            }
            let mean = total / n as f64;
            assert!((mean - 1.0).abs() < 2e-3, "q {q}: expected weight {mean}");
            let share = alive as f32 / n as f32;
            let expected = q.clamp(MIN_SURVIVAL, 1.0);
            assert!((share - expected).abs() < 2e-3, "q {q}: survival {share}");
        }
        // Roulette only: a heavy path continues as one.
        assert_eq!(
            decide_factor(3.0, 0.5, false, MAX_SPLIT),
            Decision::Continue { survival: 1.0 }
        );
        assert_eq!(
            decide_factor(3.4, 0.7, true, MAX_SPLIT),
            Decision::Split { n: 4, q: 3.4 }
        );
    }

    /// Roulette by the second moment, splitting by the variance, nothing where they disagree.
    #[test]
    fn efficiency_decision_splits_by_variance_and_kills_by_moment() {
        assert_eq!(
            efficiency_decision(0.5, 0.1, 0.4, true, MAX_SPLIT),
            Decision::Continue { survival: 0.5 }
        );
        assert_eq!(
            efficiency_decision(0.5, 0.1, 0.6, true, MAX_SPLIT),
            Decision::Stop
        );
        assert_eq!(
            efficiency_decision(3.0, 0.8, 0.9, true, MAX_SPLIT),
            Decision::Continue { survival: 1.0 }
        );
        assert_eq!(
            efficiency_decision(3.0, 2.5, 0.6, true, MAX_SPLIT),
            Decision::Split { n: 3, q: 2.5 }
        );
    }

    /// The efficiency policy's factor is w · a · gain / √(Ĩ² + ε); without the image factor
    /// or the vertex's estimate it falls back to throughput roulette from its depth.
    #[test]
    fn efficiency_policy_uses_its_factor_and_falls_back() {
        let mut t = Termination::new(RouletteKind::Efficiency, 3, 5.0, true);
        let c = TerminationContext {
            depth: 3,
            pixel_estimate: Some(0.5),
            adjoint: Some(2.0),
            ..ctx(Vec3::splat(0.1))
        };
        // No gain yet: throughput roulette (depth 3 ≥ rr_depth 3).
        assert_eq!(t.at_vertex(&c, 0.05), throughput_roulette(&c, 0.05));
        assert_eq!(t.at_vertex(&c, 0.5), throughput_roulette(&c, 0.5));
        // q = 0.1 · 2 · 1 / √(0.25 + 0) = 0.4.
        t.set_efficiency(1.0, 0.0, 0.0);
        assert_eq!(t.at_vertex(&c, 0.3), Decision::Continue { survival: 0.4 });
        assert_eq!(t.at_vertex(&c, 0.45), Decision::Stop);
        // gain 10: q = 4, a split into ⌊4 + u⌋.
        t.set_efficiency(10.0, 0.0, 0.0);
        assert_eq!(t.at_vertex(&c, 0.5), Decision::Split { n: 4, q: 4.0 });
        // ε enters the denominator: √(0.25 + 0.75) = 1, q = 2.
        t.set_efficiency(1.0, 0.75, 0.0);
        let heavy = TerminationContext {
            throughput: Vec3::splat(1.0),
            ..c
        };
        assert_eq!(t.at_vertex(&heavy, 0.2), Decision::Split { n: 2, q: 2.0 });
        // Never on the camera ray's vertex.
        let first = TerminationContext { depth: 0, ..c };
        assert_eq!(
            t.at_vertex(&first, 0.99),
            Decision::Continue { survival: 1.0 }
        );
    }

    /// The efficiency policy bounds a camera sample's split tree to a multiple of the mean
    /// vertices of a camera sample; other policies leave it to the path loop's fixed caps.
    #[test]
    fn efficiency_tree_budget_follows_the_mean_cost() {
        let mut t = Termination::new(RouletteKind::Efficiency, 5, 5.0, true);
        assert_eq!(t.tree_vertex_budget(), u32::MAX);
        t.set_efficiency(1.0, 0.01, 3.2);
        assert_eq!(
            t.tree_vertex_budget(),
            (EFFICIENCY_TREE_BUDGET * 3.2).ceil() as u32
        );
        t.set_efficiency(1.0, 0.01, 0.0);
        assert_eq!(t.tree_vertex_budget(), u32::MAX);
        let mut w = Termination::new(RouletteKind::Adjoint, 5, 5.0, true);
        w.set_efficiency(1.0, 0.01, 3.2);
        assert_eq!(w.tree_vertex_budget(), u32::MAX);
    }
}
