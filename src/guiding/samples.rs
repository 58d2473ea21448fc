//! Training data of the guiding field: one sample per scattering vertex, recorded by the
//! integrator's path recorder (which lives in `integrator/`, so guiding imports nothing above
//! it) into per-thread [`SampleStorage`]s that the driver merges in a fixed order between
//! passes.

use glam::Vec3;

pub use crate::color::luminance;

/// What a path vertex teaches the field: light arrived at `position` from `direction`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrainingSample {
    /// Where the vertex is (world space).
    pub position: Vec3,
    /// The sampled incident direction (unit, pointing away from the vertex towards where the
    /// light came from).
    pub direction: Vec3,
    /// Incident radiance arriving along `direction`: everything the rest of the path brought
    /// back, next-event estimation included. May be 0.
    pub radiance: Vec3,
    /// Solid-angle pdf `direction` was sampled with.
    pub pdf: f32,
    /// What the vertex's strategies did there, for the learned selection probability.
    pub strategy: StrategyRecord,
    /// Luminance of the radiance that left the vertex towards the previous one (its light
    /// sample plus what its sampled direction brought, emission at the vertex excluded), over
    /// the luminance of the BSDF's albedo: the efficiency-aware roulette's moment sample.
    pub outgoing: f32,
    /// Vertices of the path tree from this vertex on (itself included): the cost of
    /// continuing a path here. 0 = not recorded.
    pub cost: f32,
    /// Distance along `direction` to where the light came from (the next vertex; ∞: from
    /// outside the scene), for parallax compensation. 0 or not finite-positive = unknown
    /// (the sample then counts as light from infinitely far).
    pub distance: f32,
}

impl TrainingSample {
    /// 1 / [`Self::distance`], 0 where the distance is infinite or unknown.
    #[inline]
    pub fn inv_distance(&self) -> f32 {
        let d = 1.0 / self.distance;
        if self.distance > 0.0 && d.is_finite() {
            d
        } else {
            0.0
        }
    }
}

/// A training sample's view of the vertex's sampling strategies: enough to estimate, for any
/// guide selection probability α, the second moment of the one-sample estimate of the light
/// the sampled direction brings (see [`crate::guiding::field::Region::selection`]). A
/// `bsdf_pdf` of 0 means "not recorded" (the sample then only trains the mixture).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StrategyRecord {
    /// Shading normal at the vertex, as the BSDF used it (the guide's cosine product is taken
    /// around it).
    pub normal: Vec3,
    /// Luminance of f·|cos θ| at `direction`.
    pub bsdf_cos: f32,
    /// The BSDF's own solid-angle density at `direction`.
    pub bsdf_pdf: f32,
    /// Luminance of the incident radiance with the emission found by the vertex's own ray
    /// MIS-weighted: what sampling `direction` contributes next to the light sample.
    pub radiance_mis: f32,
}

impl TrainingSample {
    /// `radiance / pdf`, the one-sample estimate of ∫ L_i dω, or `None` when the sample is
    /// unusable: non-finite or zero-length position/direction, pdf not positive and finite,
    /// negative or non-finite radiance, or an overflowing quotient.
    #[inline]
    pub fn radiance_over_pdf(&self) -> Option<Vec3> {
        let ok = self.position.is_finite()
            && self.direction.is_finite()
            && self.direction.length_squared() > 0.0
            && self.pdf > 0.0
            && self.pdf.is_finite()
            && self.radiance.is_finite()
            && self.radiance.min_element() >= 0.0;
        let q = self.radiance / self.pdf;
        (ok && q.is_finite()).then_some(q)
    }
}

/// A split a path tree made at a vertex: where, and its children's sample variance of the
/// radiance leaving the vertex (albedo-normalised luminance; see
/// [`crate::integrator::recorder::RecordedVertex::split_variance`]). Only renders that split
/// record these, so the training samples of the others stay as they were.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SplitSample {
    pub position: Vec3,
    pub variance: f32,
}

/// A growable buffer of training samples (one per render thread), merged in row order by the
/// caller with [`SampleStorage::append`] so the field's input — and therefore its state — does
/// not depend on the thread count.
#[derive(Clone, Debug, Default)]
pub struct SampleStorage {
    samples: Vec<TrainingSample>,
}

impl SampleStorage {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            samples: Vec::with_capacity(capacity),
        }
    }

    #[inline]
    pub fn push(&mut self, sample: TrainingSample) {
        self.samples.push(sample);
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Empties the buffer, keeping its allocation for the next pass.
    pub fn clear(&mut self) {
        self.samples.clear();
    }

    /// Moves all of `other`'s samples to the end of `self`, leaving `other` empty.
    pub fn append(&mut self, other: &mut SampleStorage) {
        self.samples.append(&mut other.samples);
    }

    /// The samples in the order they were pushed and appended.
    pub fn samples(&self) -> &[TrainingSample] {
        &self.samples
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(x: f32) -> TrainingSample {
        TrainingSample {
            position: Vec3::splat(x),
            direction: Vec3::Z,
            radiance: Vec3::ONE,
            pdf: 0.5,
            ..Default::default()
        }
    }

    #[test]
    fn storage_appends_in_order() {
        let mut a = SampleStorage::new();
        let mut b = SampleStorage::with_capacity(4);
        a.push(sample(0.0));
        b.push(sample(1.0));
        b.push(sample(2.0));
        a.append(&mut b);
        assert!(b.is_empty());
        assert_eq!(a.len(), 3);
        let xs: Vec<f32> = a.samples().iter().map(|s| s.position.x).collect();
        assert_eq!(xs, [0.0, 1.0, 2.0]);
        a.clear();
        assert!(a.is_empty());
    }

    #[test]
    fn invalid_samples_are_recognised() {
        assert_eq!(sample(0.0).radiance_over_pdf(), Some(Vec3::splat(2.0)));
        let zero = TrainingSample {
            radiance: Vec3::ZERO,
            ..sample(0.0)
        };
        assert_eq!(zero.radiance_over_pdf(), Some(Vec3::ZERO));
        for bad in [
            TrainingSample {
                pdf: 0.0,
                ..sample(0.0)
            },
            TrainingSample {
                pdf: f32::NAN,
                ..sample(0.0)
            },
            TrainingSample {
                pdf: 1e-45,
                radiance: Vec3::splat(1e30),
                ..sample(0.0)
            },
            TrainingSample {
                radiance: Vec3::new(1.0, -1.0, 0.0),
                ..sample(0.0)
            },
            TrainingSample {
                direction: Vec3::ZERO,
                ..sample(0.0)
            },
            sample(f32::INFINITY),
        ] {
            assert_eq!(bad.radiance_over_pdf(), None, "{bad:?}");
        }
        assert!((luminance(Vec3::ONE) - 1.0).abs() < 1e-6);
    }
}
