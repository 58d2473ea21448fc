//! Sampling building blocks: the per-sample random stream, warps from the unit square to
//! geometric domains with their densities, and tabulated distributions. The chi-square tests
//! of sampling routines (`chi2`) are test machinery: built for the crate's tests and with the
//! `test-support` feature only.

#[cfg(any(test, feature = "test-support"))]
pub mod chi2;
pub mod distribution;
pub mod rng;
pub mod sobol;
pub mod warp;

pub use distribution::{Distribution1D, Distribution2D};
pub use rng::SampleStream;
