//! Light selection: which light a shading point samples. One small interface —
//! `sample(u, p, n) → (light, probability)` and `pmf(light, p, n)` — shared by `uniform`,
//! `power` and the light hierarchy `bvh` ([`bvh`]), so the integrator does not know which one
//! it talks to.
//!
//! `n` is the receiver's geometric normal on the side that receives light, or zero for a
//! surface that receives from both sides (transmission); only `bvh` reads `p` and `n`.
//!
//! `auto` picks one of the three for the scene by a short deterministic pilot ([`choice`]).

pub mod bvh;
pub mod choice;

use super::LightSet;
use crate::sampling::Distribution1D;
use crate::scene::Scene;
use bvh::LightBvh;
use glam::Vec3;
use std::time::Duration;

/// Which strategy the config asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LightSamplerKind {
    /// Every light equally likely.
    Uniform,
    /// In proportion to emitted power.
    Power,
    /// The light hierarchy: in proportion to a bound on the contribution at the receiver.
    Bvh,
    /// The strategy with the lowest cost × second moment in a deterministic pilot
    /// ([`choice`]); by light count ([`AUTO_BVH_MIN_LIGHTS`]) where no pilot can run.
    Auto,
}

/// Without a pilot (no receivers: [`LightSampler::build`], or no camera ray reaches a lit
/// surface) `auto` picks `bvh` when a scene has more than this many lights (after lights
/// without power are dropped), `power` otherwise.
pub const AUTO_BVH_MIN_LIGHTS: usize = 8;

impl LightSamplerKind {
    /// The concrete strategy for a scene with `lights` lights when no pilot can judge
    /// (`auto` resolved by count).
    pub fn resolve(self, lights: usize) -> Self {
        match self {
            LightSamplerKind::Auto if lights > AUTO_BVH_MIN_LIGHTS => LightSamplerKind::Bvh,
            LightSamplerKind::Auto => LightSamplerKind::Power,
            k => k,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            LightSamplerKind::Uniform => "uniform",
            LightSamplerKind::Power => "power",
            LightSamplerKind::Bvh => "bvh",
            LightSamplerKind::Auto => "auto",
        }
    }
}

/// A light-selection strategy.
pub enum LightSampler {
    /// No lights at all: nothing to sample.
    Empty,
    /// Exactly one light: no table, probability 1.
    Single,
    Uniform {
        count: usize,
    },
    Power(Distribution1D),
    Bvh(Box<BvhSampler>),
}

impl LightSampler {
    /// The strategy `kind` (`auto` resolved by light count: see [`Self::auto`] for the pilot).
    pub fn build(kind: LightSamplerKind, lights: &LightSet, scene: &Scene) -> Self {
        match lights.len() {
            0 => LightSampler::Empty,
            1 => LightSampler::Single,
            n => match kind.resolve(n) {
                LightSamplerKind::Uniform => LightSampler::Uniform { count: n },
                LightSamplerKind::Bvh => {
                    LightSampler::Bvh(Box::new(BvhSampler::build(lights, scene)))
                }
                LightSamplerKind::Power | LightSamplerKind::Auto => Self::power(lights, scene),
            },
        }
    }

    fn power(lights: &LightSet, scene: &Scene) -> Self {
        let w: Vec<f32> = lights
            .lights
            .iter()
            .map(|l| lights.power(l, scene))
            .collect();
        LightSampler::Power(Distribution1D::new(&w))
    }

    /// `auto`: builds `power` and `bvh`, runs the pilot ([`choice::choose`]) and keeps the
    /// strategy it chooses. `None` for the choice when there is nothing to choose (fewer than
    /// two lights).
    pub fn auto(
        lights: &LightSet,
        scene: &Scene,
        pilot: &choice::Pilot,
    ) -> (Self, Option<choice::Choice>) {
        if lights.len() < 2 {
            return (Self::build(LightSamplerKind::Power, lights, scene), None);
        }
        let power = Self::power(lights, scene);
        let bvh = LightSampler::Bvh(Box::new(BvhSampler::build(lights, scene)));
        let choice = choice::choose(lights, scene, &power, &bvh, pilot);
        let sampler = match choice.kind {
            LightSamplerKind::Bvh => bvh,
            LightSamplerKind::Uniform => LightSampler::Uniform {
                count: lights.len(),
            },
            _ => power,
        };
        (sampler, Some(choice))
    }

    /// A short name of the strategy in use.
    pub fn name(&self) -> &'static str {
        match self {
            LightSampler::Empty => "none (no lights)",
            LightSampler::Single => "single light",
            LightSampler::Uniform { .. } => "uniform",
            LightSampler::Power(_) => "power",
            LightSampler::Bvh(_) => "bvh",
        }
    }

    /// The light hierarchy, if this is the `bvh` strategy.
    pub fn bvh(&self) -> Option<&BvhSampler> {
        match self {
            LightSampler::Bvh(b) => Some(b),
            _ => None,
        }
    }

    /// Picks a light for a receiver at `p` with normal `n`: (index, probability).
    #[inline]
    pub fn sample(&self, u: f32, p: Vec3, n: Vec3) -> Option<(u32, f32)> {
        match self {
            LightSampler::Empty => None,
            LightSampler::Single => Some((0, 1.0)),
            LightSampler::Uniform { count } => {
                let i = ((u * *count as f32) as usize).min(count - 1);
                Some((i as u32, 1.0 / *count as f32))
            }
            LightSampler::Power(d) => {
                let (i, p, _) = d.sample_discrete(u);
                (p > 0.0).then_some((i as u32, p))
            }
            LightSampler::Bvh(b) => b.sample(u, p, n),
        }
    }

    /// Probability that [`Self::sample`] picks `light` for a receiver at `p` with normal `n`.
    #[inline]
    pub fn pmf(&self, light: u32, p: Vec3, n: Vec3) -> f32 {
        match self {
            LightSampler::Empty => 0.0,
            LightSampler::Single => 1.0,
            LightSampler::Uniform { count } => 1.0 / *count as f32,
            LightSampler::Power(d) => d.pmf(light as usize),
            LightSampler::Bvh(b) => b.pmf(light, p, n),
        }
    }
}

/// The `bvh` strategy: the light hierarchy for lights with a position, plus the lights at
/// infinity (directional lights, the environment), which no hierarchy can bound.
///
/// Lights at infinity together get probability
/// `p_inf = clamp(Φ_inf / (Φ_inf + Φ_bvh), 0.1, 0.9)` (powers as the `power` strategy weighs
/// them; 1 without lights in the hierarchy, 0 without lights at infinity), split among them by
/// power; the hierarchy gets the rest. At a receiver that no light of the hierarchy can reach,
/// the lights at infinity get everything.
pub struct BvhSampler {
    bvh: LightBvh,
    /// (light index, share among the lights at infinity); the shares sum to one.
    infinite: Vec<(u32, f32)>,
    p_infinite: f32,
}

impl BvhSampler {
    pub fn build(lights: &LightSet, scene: &Scene) -> Self {
        let bvh = LightBvh::build(lights, scene);
        let (mut inf_power, mut bvh_power) = (0.0f64, 0.0f64);
        let mut infinite = Vec::new();
        for (i, l) in lights.lights.iter().enumerate() {
            let p = lights.power(l, scene) as f64;
            if bvh.contains(i as u32) {
                bvh_power += p;
            } else if matches!(
                l,
                super::Light::Directional { .. } | super::Light::Environment
            ) {
                inf_power += p;
                infinite.push((i as u32, p as f32));
            }
        }
        let n_inf = infinite.len() as f32;
        for (_, share) in infinite.iter_mut() {
            *share = if inf_power > 0.0 {
                (*share as f64 / inf_power) as f32
            } else {
                1.0 / n_inf
            };
        }
        let p_infinite = if infinite.is_empty() {
            0.0
        } else if bvh.is_empty() {
            1.0
        } else {
            let total = inf_power + bvh_power;
            let f = if total > 0.0 {
                (inf_power / total) as f32
            } else {
                0.5
            };
            f.clamp(0.1, 0.9)
        };
        Self {
            bvh,
            infinite,
            p_infinite,
        }
    }

    pub fn hierarchy(&self) -> &LightBvh {
        &self.bvh
    }

    /// Probability that the lights at infinity are chosen (before the receiver is known).
    pub fn infinite_probability(&self) -> f32 {
        self.p_infinite
    }

    pub fn build_time(&self) -> Duration {
        self.bvh.build_time()
    }

    /// Blocks of eight entries that picking `light` evaluates (the root's, then one per level
    /// of its trail); `pmf` retraces the same. The pilot's cost proxy.
    pub fn blocks_per_pick(&self, light: u32) -> u32 {
        if self.p_infinite >= 1.0 {
            0
        } else {
            1 + self.bvh.levels(light)
        }
    }

    pub fn memory_bytes(&self) -> usize {
        self.bvh.memory_bytes() + self.infinite.capacity() * std::mem::size_of::<(u32, f32)>()
    }

    /// The probability of the lights at infinity at a receiver, and the hierarchy's query.
    #[inline]
    fn split(&self, p: Vec3, n: Vec3) -> (f32, Option<bvh::Query>) {
        if self.p_infinite >= 1.0 {
            return (1.0, None);
        }
        let q = self.bvh.query(p, n);
        let p_inf = if q.reaches() {
            self.p_infinite
        } else if self.infinite.is_empty() {
            0.0
        } else {
            1.0
        };
        (p_inf, Some(q))
    }

    #[inline]
    pub fn sample(&self, u: f32, p: Vec3, n: Vec3) -> Option<(u32, f32)> {
        let (p_inf, q) = self.split(p, n);
        if u < p_inf {
            let mut u = u / p_inf;
            for &(light, share) in &self.infinite {
                if u < share {
                    return Some((light, p_inf * share));
                }
                u -= share;
            }
            let &(light, share) = self.infinite.last()?;
            return Some((light, p_inf * share));
        }
        let q = q?;
        let u = ((u - p_inf) / (1.0 - p_inf)).clamp(0.0, 1.0);
        let (light, prob) = self.bvh.sample_query(u, &q)?;
        Some((light, (1.0 - p_inf) * prob))
    }

    #[inline]
    pub fn pmf(&self, light: u32, p: Vec3, n: Vec3) -> f32 {
        if self.bvh.contains(light) {
            let (p_inf, q) = self.split(p, n);
            return match q {
                Some(q) => (1.0 - p_inf) * self.bvh.pmf_query(light, &q),
                None => 0.0,
            };
        }
        let (p_inf, _) = self.split(p, n);
        self.infinite
            .iter()
            .find(|(l, _)| *l == light)
            .map_or(0.0, |&(_, share)| p_inf * share)
    }
}
