//! The model is learnt on-line from the paths a render traces, for the integrator to sample
//! directions from and to ask how much light arrives where.
//!
//! The module knows no BSDF, no glTF and no integrator: it is fed [`TrainingSample`]s
//! (position, sampled direction, incident radiance, pdf) between passes and answers queries
//! during a pass, read-only, so the render loop takes no locks.
//!
//! - [`vmm`]: von Mises–Fisher mixtures — density, sampling (Jakob 2012) and weighted stepwise
//!   EM with MAP priors (Vorba et al. 2014; Ruppert et al. 2020).
//! - [`field`]: [`GuidingField`], an adaptive kd-tree of [`Region`]s, each with a mixture and
//!   an estimate of the incident radiance.
//! - [`samples`]: the training sample and the per-thread [`SampleStorage`].
//!
//! ```
//! use glam::{Vec2, Vec3};
//! use lodestar::guiding::{FieldParams, GuidingField, TrainingSample};
//!
//! let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, FieldParams::default());
//! // Between passes: learn from what the paths recorded.
//! field.update(&[TrainingSample {
//!     position: Vec3::splat(0.5),
//!     direction: Vec3::Z,
//!     radiance: Vec3::ONE,
//!     pdf: 0.25,
//!     ..Default::default()
//! }]);
//! // During a pass: sample a direction and evaluate its density.
//! if let Some(region) = field.lookup(Vec3::new(0.4, 0.5, 0.6)) {
//!     let wi = region.mixture().sample(0.3, Vec2::new(0.7, 0.1));
//!     assert!(region.mixture().pdf(wi) > 0.0);
//! }
//! ```

pub mod field;
pub mod product;
pub mod samples;
pub mod vmm;

pub use field::{FieldParams, GuidingField, Region, RegionView, UpdateBuffers};
pub use samples::{SampleStorage, SplitSample, StrategyRecord, TrainingSample};
pub use vmm::{
    DirectionalSample, FitParams, VmfLobe, VmfMixture, VmfStatistics, fit_step,
    fit_step_with_distances,
};
