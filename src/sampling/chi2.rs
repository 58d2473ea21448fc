//! TEMPORARY placeholder until the real chi-square module lands.
use glam::{Vec2, Vec3};
#[derive(Debug, Clone)]
pub struct Chi2Result { pub statistic: f64, pub dof: usize, pub p_value: f64, pub merged_bins: usize, pub passed: bool, pub message: String }
#[allow(clippy::too_many_arguments)]
pub fn chi2_test_sphere(_s: impl Fn(Vec2) -> Option<Vec3>, _p: impl Fn(Vec3) -> f32, _n: usize, _a: usize, _b: usize, _seed: u64, _alpha: f64, _t: usize) -> Chi2Result { Chi2Result { statistic: 0.0, dof: 0, p_value: 0.0, merged_bins: 0, passed: false, message: "placeholder".into() } }
#[allow(clippy::too_many_arguments)]
pub fn chi2_test_square(_s: impl Fn(Vec2) -> Option<Vec2>, _p: impl Fn(Vec2) -> f32, _n: usize, _a: usize, _b: usize, _seed: u64, _alpha: f64, _t: usize) -> Chi2Result { Chi2Result { statistic: 0.0, dof: 0, p_value: 0.0, merged_bins: 0, passed: false, message: "placeholder".into() } }
pub fn integrate_sphere(_f: impl Fn(Vec3) -> f32, _a: usize, _b: usize) -> f64 { 0.0 }
