//! `light_sampler = "auto"`: the strategy with the lowest expected **cost × second moment**
//! of next-event estimation, judged by a short deterministic pilot when the scene is prepared.
//!
//! # Estimate
//!
//! At a receiver x, next-event estimation with selection probabilities p_s(i | x) and a point
//! y sampled on light i with density p(y | i) returns F = f_i(y) / (p_s(i | x) p(y | i)), with
//! f the unoccluded incident radiance (luminance) times the receiver's cosine. Its second
//! moment is M_s(x) = Σ_i E_y[(f_i / p(y|i))²] / p_s(i | x). The pilot estimates M_s for every
//! candidate s ∈ {uniform, power, bvh} from the same samples: the light is drawn from the
//! defensive mixture q = ½ (p_bvh + p_power) (even samples from `bvh`, odd from `power`: a
//! two-sample balance-heuristic estimator, Veach 1997 §9.2), so that
//! c² / (p_s(i) q(i)), with c = f / p(y | i), is an unbiased estimate of M_s(x) for each s at
//! once, and both heavy tails (a near, weak light that `power` seldom picks; a far, strong one
//! that `bvh`'s bound undervalues) are sampled. The receivers are weighted as relMSE weighs
//! pixels: by 1 / (μ(x)² + 0.01 μ̄²), with μ(x) = E[F] (the same for every s) estimated from the
//! same samples and μ̄ its mean over the receivers.
//!
//! # Cost
//!
//! Cost per path vertex, in units of one evaluation of an 8-wide block of the hierarchy (the
//! importance of eight children):
//! the rest of the vertex ([`VERTEX_BASE`] + [`VERTEX_PER_LOG2_TRIANGLE`] · log₂ triangles:
//! extension and shadow rays, shading, BSDF), plus the sampler's `sample` and, at the share h
//! of BSDF rays that hit an emitter (where MIS asks `pmf`), its `pmf`. `bvh` costs the blocks
//! it evaluates (the pilot counts them: one for the root, one per level of the chosen light's
//! trail) plus [`BVH_FIXED`]; `power` a binary search, [`POWER_FIXED`] +
//! [`POWER_PER_LOG2_LIGHT`] · log₂ N; `uniform` [`UNIFORM_FIXED`]. The winner minimises
//! cost × weighted second moment (the inverse of an estimator's efficiency 1 / (σ² t),
//! Hammersley & Handscomb 1964). The second moment rather than the variance M − μ²: a pixel's
//! noise also has parts no light choice changes (visibility, the BSDF, later bounces), and
//! keeping the common μ² in stands in for them, so that a small gain in variance does not
//! outweigh a large cost.
//!
//! Everything is a function of the scene and the fixed receivers and random numbers: the
//! choice is the same on every run and thread count, and no clock is read for it (only its
//! duration is reported).

use super::{LightSampler, LightSamplerKind};
use crate::light::LightSet;
use crate::sampling::rng::{mix64, to_unit_f32};
use crate::scene::Scene;
use glam::{Vec2, Vec3};
use std::time::{Duration, Instant};

/// Cost of a path vertex outside light selection, in block evaluations, at one triangle.
/// Calibrated from back-to-back renders (512², 16 spp, depth 18, 2 threads, explicit `power`
/// and `bvh`, three alternating rounds on a loaded machine; the ratios held). `furnace_closed`
/// (12 triangles, all emissive, so MIS asks a `pmf` at every vertex): `bvh` 1.25–1.41× (mean
/// 1.32×) `power`'s time per vertex, for ≈ 5 blocks (2 per `sample`, 2 per `pmf`, with
/// [`BVH_FIXED`]) against `power`'s 0.8: one block ≈ 71 ns there, the rest of the vertex
/// ≈ 13.6 blocks. `many_lights` (2720 triangles; the pilot counts ≈ 4.9 blocks per vertex
/// for `bvh`): 1.21–1.35× (mean 1.28×), one block ≈ 94 ns, the rest ≈ 17.8 blocks. A line
/// through both in log₂ triangles: 11.7 + 0.54 · log₂ triangles.
pub const VERTEX_BASE: f64 = 11.7;
/// Growth of the vertex cost with the scene (two rays per vertex, each ≈ log₂ triangles
/// levels of the triangle BVH): see [`VERTEX_BASE`].
pub const VERTEX_PER_LOG2_TRIANGLE: f64 = 0.54;
/// `bvh`'s overhead per call beyond its blocks (the split against lights at infinity, the
/// descent's bookkeeping).
pub const BVH_FIXED: f64 = 0.5;
/// `power`'s binary search: a fixed part and one per halving of the light count.
pub const POWER_FIXED: f64 = 0.3;
pub const POWER_PER_LOG2_LIGHT: f64 = 0.05;
/// `uniform`: one multiplication.
pub const UNIFORM_FIXED: f64 = 0.1;

/// Light samples per receiver (half from each proposal).
const SAMPLES_PER_RECEIVER: u32 = 8;
/// Fixed seed of the pilot's random numbers.
const SEED: u64 = 0x6c69_6768_7470_696c;

/// A shading point of the pilot: position and the geometric normal on the side the light
/// arrives (zero: lit from both sides).
#[derive(Clone, Copy, Debug)]
pub struct Receiver {
    pub p: Vec3,
    pub n: Vec3,
}

/// Where the pilot looks: receivers where the path tracer will estimate direct light, and
/// the share of BSDF-sampled rays that hit an emitter (each costs a `pmf`).
#[derive(Clone, Debug, Default)]
pub struct Pilot {
    pub receivers: Vec<Receiver>,
    pub emitter_hit_share: f32,
}

/// One candidate's figures.
#[derive(Clone, Copy, Debug)]
pub struct Candidate {
    pub kind: LightSamplerKind,
    /// Weighted second moment of the unoccluded NEE estimator (relative units).
    pub second_moment: f64,
    /// Cost per path vertex in block evaluations, the rest of the vertex included.
    pub cost: f64,
}

impl Candidate {
    /// Cost × second moment: lower is better.
    pub fn inefficiency(&self) -> f64 {
        self.cost * self.second_moment
    }
}

/// What `auto` chose and why.
#[derive(Clone, Debug)]
pub struct Choice {
    pub kind: LightSamplerKind,
    /// Every candidate that was judged, the chosen one first; empty when no pilot ran.
    pub candidates: Vec<Candidate>,
    pub receivers: usize,
    pub samples: usize,
    /// Wall time of the pilot (reported only; the choice does not depend on it).
    pub time: Duration,
}

impl std::fmt::Display for Choice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Some(best) = self.candidates.first() else {
            return write!(
                f,
                "auto: no pilot receiver (no camera ray hit a surface lit by a light): {} by light count (bvh above {} lights)",
                self.kind.name(),
                super::AUTO_BVH_MIN_LIGHTS
            );
        };
        write!(f, "auto: cost × second moment")?;
        for c in &self.candidates {
            write!(
                f,
                " {} {:.3}×",
                c.kind.name(),
                c.inefficiency() / best.inefficiency().max(f64::MIN_POSITIVE)
            )?;
        }
        write!(f, " (cost/vertex")?;
        for c in &self.candidates {
            write!(f, " {} {:.1}", c.kind.name(), c.cost)?;
        }
        write!(
            f,
            " blocks; pilot {} receivers, {} samples, {:.2} ms)",
            self.receivers,
            self.samples,
            self.time.as_secs_f64() * 1e3
        )
    }
}

/// A number in [0, 1) for receiver `k`, sample `j`, dimension `d`.
#[inline]
fn rand(k: usize, j: u32, d: u64) -> f32 {
    to_unit_f32(mix64(SEED ^ mix64(mix64(k as u64) ^ ((j as u64) << 8 | d))))
}

/// Luminance of the unoccluded radiance from `light` at `r` times the receiver's cosine,
/// over the point's density: c = f / p(y | i). 0 when nothing arrives.
fn contribution(lights: &LightSet, scene: &Scene, light: u32, r: &Receiver, u: Vec2) -> f64 {
    let Some(ls) = lights.sample_li(&lights.lights[light as usize], scene, r.p, u) else {
        return 0.0;
    };
    let cos = if r.n == Vec3::ZERO {
        1.0
    } else {
        r.n.dot(ls.wi).max(0.0)
    };
    let c = crate::color::luminance(ls.li) as f64 * cos as f64 / ls.pdf as f64;
    if c.is_finite() && c > 0.0 { c } else { 0.0 }
}

/// The pilot's estimates at one receiver.
#[derive(Clone, Copy, Debug)]
struct Moments {
    /// Estimates of the second moments M_s for s = uniform, power, bvh.
    second: [f64; 3],
    /// Estimate of μ = E[F], the unoccluded direct light (luminance × cosine).
    mean: f64,
    /// Blocks the hierarchy evaluated over `bvh_picks` of its own picks.
    blocks: u64,
    bvh_picks: u64,
}

/// `samples` light samples (alternately from `bvh` and `power`) at receiver `r` (number `k`,
/// for the random numbers): the mean of c²/(p_s q) for every s and of c/q.
fn moments(
    lights: &LightSet,
    scene: &Scene,
    power: &LightSampler,
    bvh: &LightSampler,
    r: &Receiver,
    k: usize,
    samples: u32,
) -> Moments {
    let uniform_p = 1.0 / lights.len().max(1) as f64;
    let hierarchy = bvh.bvh();
    let (mut m, mut mu) = ([0.0f64; 3], 0.0f64);
    let (mut blocks, mut bvh_picks) = (0u64, 0u64);
    for j in 0..samples {
        let from_bvh = j % 2 == 0;
        let u = rand(k, j, 0);
        let picked = if from_bvh {
            bvh.sample(u, r.p, r.n)
        } else {
            power.sample(u, r.p, r.n)
        };
        let Some((light, _)) = picked else {
            continue;
        };
        if from_bvh && let Some(b) = hierarchy {
            blocks += b.blocks_per_pick(light) as u64;
            bvh_picks += 1;
        }
        let p_power = power.pmf(light, r.p, r.n) as f64;
        let p_bvh = bvh.pmf(light, r.p, r.n) as f64;
        let q = 0.5 * (p_power + p_bvh);
        let c = contribution(
            lights,
            scene,
            light,
            r,
            Vec2::new(rand(k, j, 1), rand(k, j, 2)),
        );
        if !(q > 0.0) || c == 0.0 {
            continue;
        }
        let c2q = c * c / q;
        m[0] += c2q / uniform_p;
        // A strategy that cannot pick a light that contributes has an infinite moment (it
        // is biased there); the conservative samplers never do, but guard anyway.
        m[1] += if p_power > 0.0 {
            c2q / p_power
        } else {
            f64::INFINITY
        };
        m[2] += if p_bvh > 0.0 {
            c2q / p_bvh
        } else {
            f64::INFINITY
        };
        mu += c / q;
    }
    let inv = 1.0 / samples.max(1) as f64;
    Moments {
        second: m.map(|x| x * inv),
        mean: mu * inv,
        blocks,
        bvh_picks,
    }
}

/// Chooses among `uniform`, `power` (built: `power`) and `bvh` (built: `bvh`) by the pilot at
/// `pilot`'s receivers (see the module docs). With no
/// receiver that any light reaches, falls back to the light count
/// ([`super::AUTO_BVH_MIN_LIGHTS`]).
pub fn choose(
    lights: &LightSet,
    scene: &Scene,
    power: &LightSampler,
    bvh: &LightSampler,
    pilot: &Pilot,
) -> Choice {
    let start = Instant::now();
    let n = lights.len();
    // Per receiver: the estimates of M_s and μ; then the receiver weights.
    let mut per_receiver: Vec<([f64; 3], f64)> = Vec::with_capacity(pilot.receivers.len());
    let (mut blocks, mut bvh_picks) = (0u64, 0u64);
    for (k, r) in pilot.receivers.iter().enumerate() {
        let m = moments(lights, scene, power, bvh, r, k, SAMPLES_PER_RECEIVER);
        blocks += m.blocks;
        bvh_picks += m.bvh_picks;
        if m.mean > 0.0 {
            per_receiver.push((m.second, m.mean));
        }
    }
    let samples = pilot.receivers.len() * SAMPLES_PER_RECEIVER as usize;
    if per_receiver.is_empty() {
        return Choice {
            kind: LightSamplerKind::Auto.resolve(n),
            candidates: Vec::new(),
            receivers: pilot.receivers.len(),
            samples,
            time: start.elapsed(),
        };
    }
    let mean_mu = per_receiver.iter().map(|r| r.1).sum::<f64>() / per_receiver.len() as f64;
    let floor = 0.01 * mean_mu * mean_mu;
    let mut moment = [0.0f64; 3];
    for (m, mu) in &per_receiver {
        let w = 1.0 / (mu * mu + floor);
        for s in 0..3 {
            moment[s] += w * m[s];
        }
    }
    let moment = moment.map(|m| m / per_receiver.len() as f64);

    let h = pilot.emitter_hit_share.clamp(0.0, 1.0) as f64;
    let triangles = scene.mesh.triangles.len().max(2) as f64;
    let base = VERTEX_BASE + VERTEX_PER_LOG2_TRIANGLE * triangles.log2();
    let uniform_cost = UNIFORM_FIXED * (1.0 + h);
    let power_cost = POWER_FIXED * (1.0 + h) + POWER_PER_LOG2_LIGHT * (n.max(2) as f64).log2();
    let mean_blocks = if bvh_picks > 0 {
        blocks as f64 / bvh_picks as f64
    } else {
        1.0
    };
    let bvh_cost = (mean_blocks + BVH_FIXED) * (1.0 + h);
    let mut candidates = vec![
        Candidate {
            kind: LightSamplerKind::Uniform,
            second_moment: moment[0],
            cost: base + uniform_cost,
        },
        Candidate {
            kind: LightSamplerKind::Power,
            second_moment: moment[1],
            cost: base + power_cost,
        },
        Candidate {
            kind: LightSamplerKind::Bvh,
            second_moment: moment[2],
            cost: base + bvh_cost,
        },
    ];
    // Stable: on a tie the cheaper (earlier) strategy wins.
    candidates.sort_by(|a, b| a.inefficiency().total_cmp(&b.inefficiency()));
    Choice {
        kind: candidates[0].kind,
        candidates,
        receivers: pilot.receivers.len(),
        samples,
        time: start.elapsed(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::procedural::{many_lights_scene, mixed_lights_scene};

    fn samplers(scene: &Scene) -> (LightSet, LightSampler, LightSampler) {
        let set = LightSet::build(scene);
        let power = LightSampler::build(LightSamplerKind::Power, &set, scene);
        let bvh = LightSampler::build(LightSamplerKind::Bvh, &set, scene);
        (set, power, bvh)
    }

    /// The mixture estimate of M_s at a receiver converges to the exact
    /// Σ_i E_y[c_i²] / p_s(i), computed light by light (E_y with many samples per light), for
    /// all three strategies; and μ to Σ_i E_y[c_i].
    #[test]
    fn pilot_estimates_the_second_moment_of_each_strategy() {
        let scene = mixed_lights_scene(3);
        let (set, power, bvh) = samplers(&scene);
        assert!(set.len() >= 4, "{} lights", set.len());
        let receivers = [
            Receiver {
                p: Vec3::new(3.0, 0.0, 2.0),
                n: Vec3::Y,
            },
            Receiver {
                p: Vec3::new(-0.4, 2.6, 3.1),
                n: Vec3::ZERO,
            },
        ];
        let mut spread = 0.0f64;
        for (k, r) in receivers.iter().enumerate() {
            let n_y = 16384u32;
            let (mut exact, mut mean) = ([0.0f64; 3], 0.0f64);
            for i in 0..set.len() as u32 {
                let (mut g, mut e) = (0.0f64, 0.0f64);
                for j in 0..n_y {
                    let u = Vec2::new(rand(1000 + i as usize, j, 7), rand(1000 + i as usize, j, 8));
                    let c = contribution(&set, &scene, i, r, u);
                    g += c * c;
                    e += c;
                }
                let (g, e) = (g / n_y as f64, e / n_y as f64);
                if g == 0.0 {
                    continue;
                }
                exact[0] += g * set.len() as f64;
                exact[1] += g / power.pmf(i, r.p, r.n) as f64;
                exact[2] += g / bvh.pmf(i, r.p, r.n) as f64;
                mean += e;
            }
            assert!(mean > 0.0, "receiver {k} is lit");
            let m = moments(&set, &scene, &power, &bvh, r, k, 400_000);
            for (s, (est, exact)) in m.second.iter().zip(exact).enumerate() {
                let rel = est / exact - 1.0;
                assert!(
                    rel.abs() < 0.05,
                    "receiver {k}, strategy {s}: estimate {est} vs exact {exact} ({rel:+.3})"
                );
            }
            assert!((m.mean / mean - 1.0).abs() < 0.03, "{} vs {mean}", m.mean);
            spread = spread.max((exact[1] / exact[2] - 1.0).abs());
            assert!((exact[0] / exact[1] - 1.0).abs() > 0.05, "{exact:?}");
        }
        // The strategies differ somewhere, or the test would not tell them apart.
        assert!(spread > 0.05, "power and bvh within {spread} of each other");
    }

    /// Same scene and receivers → the same choice and the same figures, bit for bit, whatever
    /// the rayon pool (the hierarchy builds in parallel).
    #[test]
    fn the_choice_is_deterministic() {
        let scene = many_lights_scene(300, 2);
        let pilot = Pilot {
            receivers: (0..64)
                .map(|k| Receiver {
                    p: Vec3::new(rand(k, 0, 5) * 8.0 - 4.0, 0.0, rand(k, 0, 6) * 8.0 - 4.0),
                    n: Vec3::Y,
                })
                .collect(),
            emitter_hit_share: 0.1,
        };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    let set = LightSet::build(&scene);
                    let (sampler, choice) = LightSampler::auto(&set, &scene, &pilot);
                    let c = choice.expect("300 lights: a choice");
                    assert_eq!(sampler.name(), c.kind.name());
                    c.candidates
                        .iter()
                        .map(|c| (c.kind, c.second_moment.to_bits(), c.cost.to_bits()))
                        .collect::<Vec<_>>()
                })
        };
        let one = run(1);
        assert_eq!(one.len(), 3);
        assert_eq!(one, run(2));
        assert_eq!(one, run(1));
    }

    /// With no receiver the pilot cannot judge, and `auto` falls back to the light count.
    #[test]
    fn without_receivers_the_count_decides() {
        for (lights, kind) in [(5, LightSamplerKind::Power), (50, LightSamplerKind::Bvh)] {
            let scene = many_lights_scene(lights, 1);
            let set = LightSet::build(&scene);
            let (sampler, choice) = LightSampler::auto(&set, &scene, &Pilot::default());
            let c = choice.unwrap();
            assert_eq!(c.kind, kind);
            assert!(c.candidates.is_empty());
            assert_eq!(sampler.name(), kind.name());
            assert!(c.to_string().contains("by light count"), "{c}");
        }
    }
}
