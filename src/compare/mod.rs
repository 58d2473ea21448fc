//! Comparing images: error metrics against a reference render.

pub mod metrics;
