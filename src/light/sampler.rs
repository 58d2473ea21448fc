//! Light selection: which light a shading point samples. One small interface —
//! `sample(u, p, n) → (light, probability)` and `pmf(light, p, n)` — so the light hierarchy of
//! a later change slots in beside `uniform` and `power` without touching the integrator.

use super::LightSet;
use crate::sampling::Distribution1D;
use crate::scene::Scene;
use glam::Vec3;

/// Which strategy the config asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LightSamplerKind {
    Uniform,
    Power,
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
}

impl LightSampler {
    pub fn build(kind: LightSamplerKind, lights: &LightSet, scene: &Scene) -> Self {
        match lights.len() {
            0 => LightSampler::Empty,
            1 => LightSampler::Single,
            n => match kind {
                LightSamplerKind::Uniform => LightSampler::Uniform { count: n },
                LightSamplerKind::Power => {
                    let w: Vec<f32> = lights
                        .lights
                        .iter()
                        .map(|l| lights.power(l, scene))
                        .collect();
                    LightSampler::Power(Distribution1D::new(&w))
                }
            },
        }
    }

    /// Picks a light for a receiver at `p` with normal `n`: (index, probability).
    #[inline]
    pub fn sample(&self, u: f32, _p: Vec3, _n: Vec3) -> Option<(u32, f32)> {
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
        }
    }

    /// Probability that [`Self::sample`] picks `light` for a receiver at `p` with normal `n`.
    #[inline]
    pub fn pmf(&self, light: u32, _p: Vec3, _n: Vec3) -> f32 {
        match self {
            LightSampler::Empty => 0.0,
            LightSampler::Single => 1.0,
            LightSampler::Uniform { count } => 1.0 / *count as f32,
            LightSampler::Power(d) => d.pmf(light as usize),
        }
    }
}
