//! Chi-square goodness-of-fit tests for sampling routines (in the spirit of Mitsuba 3's `chi2`
//! module), over the sphere of directions and over the unit square.
//!
//! Test machinery, not part of the renderer: built for the crate's own tests and with the
//! `test-support` feature (which the integration tests get).
//!
//! # Method
//!
//! A sampling routine is a pair: `sample(u)`, mapping a uniform point of [0,1)² to a point of the
//! domain (or `None` when the sample is absorbed/fails), and `pdf(x)`, the density the routine
//! claims to sample with (solid angle on the sphere, area on the square). The test checks that the
//! two agree:
//!
//! 1. The domain is cut into equal-measure cells: on the sphere a grid over (cos θ, φ) ∈
//!    [-1, 1] × [0, 2π) (the map (cos θ, φ) → direction preserves area, so every cell has solid
//!    angle 4π / cells and the integrand needs no Jacobian); on the square a plain grid.
//! 2. `n_samples` points are drawn with a deterministic SplitMix64 stream seeded by `seed` and
//!    binned into a histogram. Failed (`None`) samples are only counted.
//! 3. The expected count of every cell is `n_samples · ∫_cell pdf`, integrated numerically by a
//!    globally adaptive 5×5 Gauss–Legendre cubature inside each cell: a region's error is
//!    estimated per axis, as the difference between the rule on the region and on its two
//!    halves across that axis; the worst region is halved across its worse axis until the
//!    estimated error is below 2% of the cell's Poisson noise `sqrt(expected)` or a relative
//!    1e-3, whichever is smaller (or a budget of about 2·10⁵ evaluations per cell is spent).
//!    Sharp lobes (a GGX lobe with roughness 0.05, a cos^1000 lobe) and discontinuities inside
//!    cells (a cone's rim) are therefore resolved, while a smooth cell costs 125 evaluations.
//!    Features narrower than the rule's nodes are invisible to any error estimate, but not to
//!    the sampler: the first 32 samples of each cell are used as probes, and a region whose pdf
//!    at a probe is far above the region's average is split until the feature shows (this is
//!    what finds a small bright texel of an environment map inside a large cell).
//! 4. Cells are sorted by expected count and those expecting fewer than 5 samples are pooled
//!    into merged bins of at least 5 (Mitsuba's approach; a leftover pool is folded into the
//!    next bin), so the χ² approximation holds. The statistic `Σ (O − E)² / E` over the bins has
//!    `bins − 1` degrees of freedom (exact when no sample fails; when a fraction p of them
//!    fails the statistic gains p·χ²(1), which is negligible next to thousands of bins).
//! 5. The p-value is the χ² survival function, `Q(dof/2, statistic/2)`, with the regularized
//!    upper incomplete gamma function `Q` evaluated by its power series (x < a + 1) or its
//!    continued fraction (x ≥ a + 1) in double precision. The test passes if the p-value
//!    exceeds the Šidák-corrected significance `1 − (1 − alpha)^(1 / test_count)`, so that a
//!    suite of `test_count` correct routines fails with probability `alpha` overall.
//!
//! Independently of the statistic the test fails when the pdf's total mass disagrees with the
//! observed fraction of successful samples by more than five binomial standard deviations plus
//! 5e-4 plus the cubature's error estimate (the pdf is then wrong as a whole, e.g. it ignores
//! failed samples or is not normalised; the slack absorbs quadrature error and `f32` rounding,
//! which is why failure counts are not put into the statistic, where a mass error of 1e-6
//! would already matter at 10⁷ samples), when the
//! pdf returns negative or non-finite values, and when the sampler returns points outside the
//! domain (non-finite, or directions that are not unit length).

use crate::sampling::rng::{mix64, to_unit_f32};
use glam::{Vec2, Vec3};
use std::cell::Cell;
use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::f64::consts::{PI, TAU};
use std::fmt::Write as _;

/// Result of a chi-square test.
#[derive(Debug, Clone)]
pub struct Chi2Result {
    /// The χ² statistic `Σ (observed − expected)² / expected` over the (pooled) bins.
    pub statistic: f64,
    /// Degrees of freedom: number of bins after pooling, minus one.
    pub dof: usize,
    /// Probability that a correct sampler produces a statistic at least this large.
    pub p_value: f64,
    /// Number of cells whose expected count was below the threshold and that were pooled.
    pub merged_bins: usize,
    /// Whether every check passed and `p_value` exceeds the corrected significance level.
    pub passed: bool,
    /// Human-readable summary (and the reasons for a failure).
    pub message: String,
}

/// Cells expecting fewer samples than this are pooled.
const MIN_EXPECTED: f64 = 5.0;
/// Target quadrature error of a cell, as a fraction of its Poisson noise `sqrt(expected)`.
const NOISE_FRACTION: f64 = 0.02;
/// Largest acceptable quadrature error estimate of a cell, as a fraction of its Poisson noise;
/// cells above it are reported (they bias the statistic by up to this fraction squared).
const REQUIRED_NOISE_FRACTION: f64 = 0.05;
/// Target relative accuracy of a cell's integral in the chi-square tests, which binds only in
/// cells expecting fewer than ~400 samples (elsewhere the noise target is stricter). Tighter
/// targets burn the split budget on discontinuities (texel edges of an environment map), where
/// the cubature converges slowly; the mass check allows for the remaining error estimate.
const RELATIVE_TOLERANCE: f64 = 1e-3;
/// Target relative accuracy of a cell's integral in [`integrate_sphere`]. Peaked pdfs
/// evaluated in `f32` are noisy at about this level.
const INTEGRATE_RELATIVE_TOLERANCE: f64 = 1e-5;
/// At most this many region splits per cell (each split costs 200 pdf evaluations).
const MAX_SPLITS_PER_CELL: usize = 1024;
/// Allowed absolute deviation between the pdf's mass and the observed success fraction, on top
/// of five standard deviations of binomial noise and the cubature's summed error estimate.
/// Covers `f32` rounding:
/// e.g. a pdf with a 1/sin θ pole singularity (equirectangular maps) loses ~1e-4 of its mass
/// because directions within 2.4e-4 rad of ±Z all have `z == ±1.0` in `f32`.
const MASS_SLACK: f64 = 5e-4;
/// The first this many samples of every cell guide the cubature (see [`integrate_rect`]).
const POINTS_PER_CELL: u64 = 32;
/// A sample point whose pdf value times its region's area exceeds this multiple of the
/// region's integral forces a split.
const SPIKE_RATIO: f64 = 4.0;
/// Regions are not split by sample points below this size relative to their cell (2^-30).
const MIN_RELATIVE_SIZE: f64 = 1.0 / 1_073_741_824.0;
/// Largest accepted number of cells.
const MAX_CELLS: usize = 1 << 24;
/// Sampled directions whose squared length is further than this from 1 are rejected.
const UNIT_LENGTH_SLACK: f32 = 1e-3;

/// `sample(u) -> Option<Vec3>`: map a uniform 2D sample to a unit direction (None = sample
/// failed/absorbed; counted as missing mass). `pdf(dir) -> f32`: the routine's own solid-angle
/// pdf (may integrate to < 1 over the sphere if the routine can fail).
///
/// Bins the sphere in (cos θ ∈ [-1, 1]) × (φ ∈ [0, 2π)) with `res_theta` × `res_phi`
/// equal-area cells, θ measured from +Z (cos θ = `dir.z`) and φ = atan2(y, x). Compares the
/// histogram of `n_samples` samples (deterministic RNG seeded by `seed`) against the expected
/// counts from integrating `pdf` over every cell, pooling cells expecting fewer than 5 samples.
/// `passed` is `p_value > 1 − (1 − alpha)^(1/test_count)` (Šidák correction) and all sanity
/// checks (total mass, valid samples, valid pdf values) passing; a `test_count` of 0 counts
/// as 1. Invalid arguments (no samples, an empty or oversized grid, `alpha` outside (0, 1))
/// give a failed result rather than a panic. See the module docs.
#[allow(clippy::too_many_arguments)]
pub fn chi2_test_sphere(
    sample: impl Fn(Vec2) -> Option<Vec3>,
    pdf: impl Fn(Vec3) -> f32,
    n_samples: usize,
    res_theta: usize,
    res_phi: usize,
    seed: u64,
    alpha: f64,        // e.g. 0.01
    test_count: usize, // number of tests in the suite, for Sidak correction
) -> Chi2Result {
    if let Some(bad) = check_arguments(n_samples, res_theta, res_phi, alpha) {
        return bad;
    }
    let tally = draw_histogram(n_samples, res_theta * res_phi, seed, |u| {
        sample(u).map(|d| bin_direction(d, res_theta, res_phi))
    });
    // Cells are parameterised by x = φ, y = cos θ.
    let integrand = |phi: f64, z: f64| pdf(direction(z, phi)) as f64;
    let cell_measure = 4.0 * PI / (res_theta * res_phi) as f64;
    let grid = sphere_grid(res_theta, res_phi);
    finish_grid_test(
        tally,
        &grid,
        cell_measure,
        &integrand,
        (n_samples, alpha, test_count),
        "directions",
    )
}

/// The same for a 2D domain [0,1]² (for piecewise-constant distributions / environment map
/// sampling in (u, v) space): `res_x` × `res_y` cells, `pdf` is an area density on the square,
/// points outside [0,1]² are invalid samples.
#[allow(clippy::too_many_arguments)]
pub fn chi2_test_square(
    sample: impl Fn(Vec2) -> Option<Vec2>,
    pdf: impl Fn(Vec2) -> f32,
    n_samples: usize,
    res_x: usize,
    res_y: usize,
    seed: u64,
    alpha: f64,
    test_count: usize,
) -> Chi2Result {
    if let Some(bad) = check_arguments(n_samples, res_x, res_y, alpha) {
        return bad;
    }
    let tally = draw_histogram(n_samples, res_x * res_y, seed, |u| {
        sample(u).map(|p| bin_square(p, res_x, res_y))
    });
    let integrand = |x: f64, y: f64| pdf(Vec2::new(x as f32, y as f32)) as f64;
    let cell_measure = 1.0 / (res_x * res_y) as f64;
    let grid = square_grid(res_x, res_y);
    finish_grid_test(
        tally,
        &grid,
        cell_measure,
        &integrand,
        (n_samples, alpha, test_count),
        "points",
    )
}

/// The part the continuous tests share: integrate the pdf over every cell (refined where the
/// samples fell, to the accuracy the sample count needs) and evaluate the statistic.
/// `(n_samples, alpha, test_count)` as the tests take them.
fn finish_grid_test<F: Fn(f64, f64) -> f64>(
    tally: Tally,
    grid: &[Rect],
    cell_measure: f64,
    integrand: &F,
    (n_samples, alpha, test_count): (usize, f64, usize),
    what: &str,
) -> Chi2Result {
    let n = n_samples as f64;
    let tolerance = |mass: f64| cell_tolerance(mass, n, cell_measure);
    let required = |mass: f64| REQUIRED_NOISE_FRACTION * poisson_noise(mass, n);
    let expectation = integrate_grid(
        &checked(integrand),
        grid,
        &tally.points,
        tolerance,
        required,
    );
    evaluate(tally, expectation, n_samples, alpha, test_count, what)
}

/// The same test for a discrete distribution: `observed[i]` picks of outcome `i` in
/// `n_samples` draws against its claimed probability `probability[i]` (draws that picked
/// nothing are the missing mass). Outcomes expecting fewer than 5 picks are pooled as for the
/// continuous tests; the mass check, the statistic and the Šidák-corrected significance are
/// the same. Negative or non-finite probabilities fail the test.
pub fn chi2_test_discrete(
    probability: &[f64],
    observed: &[u64],
    n_samples: usize,
    alpha: f64,
    test_count: usize,
) -> Chi2Result {
    if let Some(bad) = check_arguments(n_samples, probability.len().max(1), 1, alpha) {
        return bad;
    }
    if probability.len() != observed.len() || probability.is_empty() {
        return Chi2Result {
            statistic: f64::NAN,
            dof: 0,
            p_value: 0.0,
            merged_bins: 0,
            passed: false,
            message: format!(
                "chi2 test FAILED: {} probabilities but {} counts",
                probability.len(),
                observed.len()
            ),
        };
    }
    let binned: u64 = observed.iter().sum();
    let tally = Tally {
        counts: observed.to_vec(),
        absorbed: n_samples as u64 - binned.min(n_samples as u64),
        invalid: 0,
        points: Vec::new(),
    };
    let bad_evaluations = probability
        .iter()
        .filter(|p| !p.is_finite() || **p < 0.0)
        .count();
    let expectation = Expectation {
        mass: probability
            .iter()
            .map(|&p| if p.is_finite() { p.max(0.0) } else { 0.0 })
            .collect(),
        bad_evaluations,
        unconverged: 0,
        // Exact probabilities: no integration error.
        error: 0.0,
    };
    evaluate(tally, expectation, n_samples, alpha, test_count, "outcomes")
}

/// Numerically integrates a function of direction (typically a solid-angle pdf) over the whole
/// sphere and returns the total, using the same `res_theta` × `res_phi` (cos θ, φ) grid and
/// adaptive cubature as [`chi2_test_sphere`] (target relative accuracy about 1e-5 per cell;
/// features much narrower than a tenth of a grid cell can be missed, so keep the grid fine
/// enough for the pdf's sharpest lobe).
/// Useful to check that a pdf integrates to 1 (or to at most 1 for a routine that can fail).
/// Returns NaN if `f` produces non-finite values and 0 for an empty grid.
pub fn integrate_sphere(f: impl Fn(Vec3) -> f32, res_theta: usize, res_phi: usize) -> f64 {
    if res_theta == 0 || res_phi == 0 {
        return 0.0;
    }
    let cell_area = 4.0 * PI / (res_theta * res_phi) as f64;
    let integrand = |phi: f64, z: f64| f(direction(z, phi)) as f64;
    let tolerance = |mass: f64| INTEGRATE_RELATIVE_TOLERANCE * mass.abs() + 1e-12 * cell_area;
    let grid = sphere_grid(res_theta, res_phi);
    let mut total = 0.0;
    for rect in &grid {
        total += integrate_rect(&integrand, rect, &[], &tolerance).0;
    }
    total
}

// ---------------------------------------------------------------------------------------------
// Histogram
// ---------------------------------------------------------------------------------------------

/// The `i`-th uniform point of [0, 1)² of the stream `seed`: two independent 24-bit floats
/// from the `i`-th output of SplitMix64 (Steele, Lea & Flood 2014), whose state after `i + 1`
/// steps is `seed + (i + 1)·γ` and whose output is the finaliser [`mix64`] of that state.
fn uniform_point(seed: u64, i: u64) -> Vec2 {
    const GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;
    let bits = mix64(seed.wrapping_add(i.wrapping_add(1).wrapping_mul(GAMMA)));
    let y = ((bits >> 8) & 0x00ff_ffff) as u32 as f32 * (1.0 / 16_777_216.0);
    Vec2::new(to_unit_f32(bits), y)
}

/// Where a sample went: a cell (with the sample's coordinates in the cell's parameterisation),
/// or outside the domain.
enum Bin {
    Cell(usize, [f64; 2]),
    Invalid,
}

struct Tally {
    counts: Vec<u64>,
    absorbed: u64,
    invalid: u64,
    /// The first [`POINTS_PER_CELL`] samples of every cell, as (cell, coordinates).
    points: Vec<(usize, [f64; 2])>,
}

fn draw_histogram(
    n_samples: usize,
    cells: usize,
    seed: u64,
    sample: impl Fn(Vec2) -> Option<Bin>,
) -> Tally {
    let mut tally = Tally {
        counts: vec![0; cells],
        absorbed: 0,
        invalid: 0,
        points: Vec::new(),
    };
    for i in 0..n_samples {
        match sample(uniform_point(seed, i as u64)) {
            None => tally.absorbed += 1,
            Some(Bin::Invalid) => tally.invalid += 1,
            Some(Bin::Cell(i, point)) => match tally.counts.get_mut(i) {
                Some(c) => {
                    if *c < POINTS_PER_CELL {
                        tally.points.push((i, point));
                    }
                    *c += 1;
                }
                None => tally.invalid += 1,
            },
        }
    }
    tally.points.sort_by_key(|&(i, _)| i);
    tally
}

/// Index of the interval containing `t ∈ [0, 1]` among `n ≥ 1` equal intervals (clamped; the
/// float-to-int cast saturates, so out-of-range values cannot index out of bounds).
fn interval_index(t: f64, n: usize) -> usize {
    ((t * n as f64) as usize).min(n.saturating_sub(1))
}

fn bin_direction(d: Vec3, res_theta: usize, res_phi: usize) -> Bin {
    let len2 = d.length_squared();
    if !d.is_finite() || (len2 - 1.0).abs() > UNIT_LENGTH_SLACK {
        return Bin::Invalid;
    }
    let d = d.as_dvec3() / (len2 as f64).sqrt();
    let z = d.z.clamp(-1.0, 1.0);
    let mut phi = d.y.atan2(d.x);
    if phi < 0.0 {
        phi += TAU;
    }
    let row = interval_index(0.5 * (z + 1.0), res_theta);
    let col = interval_index(phi / TAU, res_phi);
    Bin::Cell(row * res_phi + col, [phi, z])
}

fn bin_square(p: Vec2, res_x: usize, res_y: usize) -> Bin {
    if !p.is_finite() || p.x < 0.0 || p.y < 0.0 || p.x > 1.0 || p.y > 1.0 {
        return Bin::Invalid;
    }
    let col = interval_index(p.x as f64, res_x);
    let row = interval_index(p.y as f64, res_y);
    Bin::Cell(row * res_x + col, [p.x as f64, p.y as f64])
}

// ---------------------------------------------------------------------------------------------
// Expected counts: adaptive cubature per cell
// ---------------------------------------------------------------------------------------------

/// Axis-aligned integration region.
#[derive(Clone, Copy, Debug)]
struct Rect {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Rect {
    /// The two halves across x (`along_x`) or across y.
    fn halves(&self, along_x: bool) -> [Rect; 2] {
        let mut lo = *self;
        let mut hi = *self;
        if along_x {
            let xm = 0.5 * (self.x0 + self.x1);
            lo.x1 = xm;
            hi.x0 = xm;
        } else {
            let ym = 0.5 * (self.y0 + self.y1);
            lo.y1 = ym;
            hi.y0 = ym;
        }
        [lo, hi]
    }

    fn contains(&self, p: [f64; 2]) -> bool {
        self.x0 <= p[0] && p[0] <= self.x1 && self.y0 <= p[1] && p[1] <= self.y1
    }

    fn clamp(&self, p: [f64; 2]) -> [f64; 2] {
        [p[0].clamp(self.x0, self.x1), p[1].clamp(self.y0, self.y1)]
    }

    fn area(&self) -> f64 {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }
}

/// Cells of the sphere grid in (cos θ, φ), row-major with rows along cos θ (matches
/// [`bin_direction`]).
fn sphere_grid(res_theta: usize, res_phi: usize) -> Vec<Rect> {
    let mut cells = Vec::with_capacity(res_theta * res_phi);
    for row in 0..res_theta {
        let y0 = -1.0 + 2.0 * row as f64 / res_theta as f64;
        let y1 = -1.0 + 2.0 * (row + 1) as f64 / res_theta as f64;
        for col in 0..res_phi {
            let x0 = TAU * col as f64 / res_phi as f64;
            let x1 = TAU * (col + 1) as f64 / res_phi as f64;
            // x = φ, y = cos θ.
            cells.push(Rect { x0, x1, y0, y1 });
        }
    }
    cells
}

/// Cells of the unit square, row-major with rows along y (matches [`bin_square`]).
fn square_grid(res_x: usize, res_y: usize) -> Vec<Rect> {
    let mut cells = Vec::with_capacity(res_x * res_y);
    for row in 0..res_y {
        for col in 0..res_x {
            cells.push(Rect {
                x0: col as f64 / res_x as f64,
                x1: (col + 1) as f64 / res_x as f64,
                y0: row as f64 / res_y as f64,
                y1: (row + 1) as f64 / res_y as f64,
            });
        }
    }
    cells
}

/// Unit direction for (cos θ = z, φ).
fn direction(z: f64, phi: f64) -> Vec3 {
    let s = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new((s * phi.cos()) as f32, (s * phi.sin()) as f32, z as f32)
}

/// Integrand counting the pdf evaluations that were negative or non-finite.
struct Checked<'a, F> {
    f: &'a F,
    bad: Cell<usize>,
}

fn checked<F: Fn(f64, f64) -> f64>(f: &F) -> Checked<'_, F> {
    Checked {
        f,
        bad: Cell::new(0),
    }
}

impl<F: Fn(f64, f64) -> f64> Checked<'_, F> {
    fn eval(&self, x: f64, y: f64) -> f64 {
        let v = (self.f)(x, y);
        if !(v.is_finite() && v >= 0.0) {
            self.bad.set(self.bad.get() + 1);
        }
        v
    }
}

/// 5-point Gauss–Legendre nodes and weights on [-1, 1].
const GL_NODES: [f64; 5] = [
    -0.906_179_845_938_664,
    -0.538_469_310_105_683_1,
    0.0,
    0.538_469_310_105_683_1,
    0.906_179_845_938_664,
];
const GL_WEIGHTS: [f64; 5] = [
    0.236_926_885_056_189_08,
    0.478_628_670_499_366_47,
    0.568_888_888_888_888_9,
    0.478_628_670_499_366_47,
    0.236_926_885_056_189_08,
];

/// Tensor 5×5 Gauss–Legendre rule over `r`.
fn gauss_rect(f: &impl Fn(f64, f64) -> f64, r: &Rect) -> f64 {
    let (cx, hx) = (0.5 * (r.x0 + r.x1), 0.5 * (r.x1 - r.x0));
    let (cy, hy) = (0.5 * (r.y0 + r.y1), 0.5 * (r.y1 - r.y0));
    let mut sum = 0.0;
    for (ty, wy) in GL_NODES.iter().zip(GL_WEIGHTS) {
        let y = cy + hy * ty;
        let mut row = 0.0;
        for (tx, wx) in GL_NODES.iter().zip(GL_WEIGHTS) {
            row += wx * f(cx + hx * tx, y);
        }
        sum += wy * row;
    }
    sum * hx * hy
}

/// A region of the adaptive cubature. Besides the rule on the region itself (the coarse
/// estimate, passed in), the rule is applied to its two halves across x and its two halves
/// across y. Halving across x keeps the y nodes, so `|x halves − coarse|` estimates the x part
/// of the coarse rule's error alone (and likewise for y): error-driven refinement halves a
/// region across the axis with the larger part, which lets a discontinuity or ridge along one
/// axis (a cone's rim, a lobe at the pole) be refined at a cost linear in the depth.
struct Region {
    rect: Rect,
    across_x: [f64; 2],
    across_y: [f64; 2],
    /// Whether the x part of the error dominates.
    split_x: bool,
    /// Best estimate of the integral: the halves across the dominant axis.
    value: f64,
    /// Error estimate: the sum of both axes' parts.
    error: f64,
}

impl Region {
    fn new(f: &impl Fn(f64, f64) -> f64, rect: Rect, coarse: f64) -> Self {
        let across_x = rect.halves(true).map(|h| gauss_rect(f, &h));
        let across_y = rect.halves(false).map(|h| gauss_rect(f, &h));
        let error_x = (across_x[0] + across_x[1] - coarse).abs();
        let error_y = (across_y[0] + across_y[1] - coarse).abs();
        let split_x = error_x > error_y;
        let value = if split_x {
            across_x[0] + across_x[1]
        } else {
            across_y[0] + across_y[1]
        };
        Region {
            rect,
            across_x,
            across_y,
            split_x,
            value,
            error: error_x + error_y,
        }
    }
}

/// The regions of one cell's cubature: an arena of all regions ever made (split ones are
/// marked dead), a max-heap of (error, index) for the error-driven phase (stale entries are
/// skipped when popped), and running sums over the live regions.
struct Partition {
    regions: Vec<Region>,
    alive: Vec<bool>,
    heap: BinaryHeap<(OrderedError, usize)>,
    value: f64,
    error: f64,
}

/// `f64` error ordered by `total_cmp`, for the heap.
#[derive(PartialEq, Clone, Copy)]
struct OrderedError(f64);

impl Eq for OrderedError {}
impl PartialOrd for OrderedError {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for OrderedError {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0)
    }
}

impl Partition {
    fn new(root: Region) -> Self {
        let mut p = Partition {
            regions: Vec::new(),
            alive: Vec::new(),
            heap: BinaryHeap::new(),
            value: 0.0,
            error: 0.0,
        };
        p.add(root);
        p
    }

    fn add(&mut self, r: Region) {
        self.value += r.value;
        self.error += r.error;
        self.heap.push((OrderedError(r.error), self.regions.len()));
        self.regions.push(r);
        self.alive.push(true);
    }

    /// Replaces live region `i` by its two halves across x (`along_x`) or y.
    fn split(&mut self, f: &impl Fn(f64, f64) -> f64, i: usize, along_x: bool) {
        self.alive[i] = false;
        let r = &self.regions[i];
        self.value -= r.value;
        self.error -= r.error;
        let coarse = if along_x { r.across_x } else { r.across_y };
        let halves = r.rect.halves(along_x);
        for (half, c) in halves.into_iter().zip(coarse) {
            self.add(Region::new(f, half, c));
        }
        self.error = self.error.max(0.0);
    }

    /// Index of the live region with the largest error.
    fn worst(&mut self) -> Option<usize> {
        while let Some(&(_, i)) = self.heap.peek() {
            if self.alive[i] {
                return Some(i);
            }
            self.heap.pop();
        }
        None
    }

    /// Index of a live region containing `p`.
    fn find(&self, p: [f64; 2]) -> Option<usize> {
        (0..self.regions.len()).find(|&i| self.alive[i] && self.regions[i].rect.contains(p))
    }

    /// Exact sums over the live regions: (integral, error estimate).
    fn totals(&self) -> (f64, f64) {
        self.regions
            .iter()
            .zip(&self.alive)
            .filter(|(_, alive)| **alive)
            .fold((0.0, 0.0), |(v, e), (r, _)| (v + r.value, e + r.error))
    }
}

/// Globally adaptive integration of `f` over `rect`, guided by sample points that fell into it.
///
/// Error-driven phase: the region with the largest error estimate is split until the summed
/// estimate is below `tolerance(current integral)`. A feature that falls between all nodes
/// (a small bright texel of an environment map inside a large cell) is invisible to any error
/// estimate, though; but the sampler puts samples on it. So in the point-driven phase every
/// sample point `p` is checked against the region containing it: while that region's error
/// estimate is small but `f(p) · area` exceeds [`SPIKE_RATIO`] times its integral (plus the
/// tolerance), `f` must vary strongly inside it unseen, and it is halved across its
/// relatively longer side. The phases alternate until neither splits anything or
/// [`MAX_SPLITS_PER_CELL`] splits were made. Returns the integral and the remaining error
/// estimate.
fn integrate_rect(
    f: &impl Fn(f64, f64) -> f64,
    rect: &Rect,
    points: &[[f64; 2]],
    tolerance: &impl Fn(f64) -> f64,
) -> (f64, f64) {
    let root = Region::new(f, *rect, gauss_rect(f, rect));
    if points.is_empty() && (root.error.is_nan() || root.error <= tolerance(root.value)) {
        // The common case: a smooth cell, converged at once (or NaN, reported by the caller).
        return (root.value, root.error);
    }
    let mut part = Partition::new(root);
    let points: Vec<([f64; 2], f64)> = points
        .iter()
        .map(|&p| {
            let p = rect.clamp(p);
            (p, f(p[0], p[1]))
        })
        .collect();
    let (width, height) = (rect.x1 - rect.x0, rect.y1 - rect.y0);
    let mut splits = 0;
    loop {
        // Error-driven refinement.
        while splits < MAX_SPLITS_PER_CELL
            && part.error > tolerance(part.value)
            && part.error.is_finite()
        {
            let Some(worst) = part.worst() else { break };
            let along_x = part.regions[worst].split_x;
            part.split(f, worst, along_x);
            splits += 1;
        }
        // Point-driven refinement.
        let floor = tolerance(part.value);
        let mut refined = false;
        for &(p, fp) in &points {
            while splits < MAX_SPLITS_PER_CELL {
                let Some(i) = part.find(p) else { break };
                let r = &part.regions[i];
                // Once the error estimate sees the feature, the error-driven phase takes over.
                if r.error > floor
                    || fp.is_nan()
                    || fp * r.rect.area() <= SPIKE_RATIO * r.value.max(0.0) + floor
                {
                    break;
                }
                let rel_w = (r.rect.x1 - r.rect.x0) / width;
                let rel_h = (r.rect.y1 - r.rect.y0) / height;
                if rel_w.max(rel_h) < MIN_RELATIVE_SIZE {
                    break;
                }
                part.split(f, i, rel_w >= rel_h);
                splits += 1;
                refined = true;
            }
        }
        if !refined || splits >= MAX_SPLITS_PER_CELL {
            break;
        }
    }
    part.totals()
}

struct Expectation {
    /// Integral of the pdf over every cell.
    mass: Vec<f64>,
    /// Number of negative or non-finite pdf evaluations.
    bad_evaluations: usize,
    /// Cells whose remaining error estimate is too large for the statistic.
    unconverged: usize,
    /// Sum of the cells' remaining error estimates.
    error: f64,
}

/// Integrates `f` over every cell to the target `tolerance`, guided by the sample `points`
/// (sorted by cell); cells whose final error estimate exceeds `required` are counted as
/// unconverged.
fn integrate_grid<F: Fn(f64, f64) -> f64>(
    f: &Checked<'_, F>,
    cells: &[Rect],
    points: &[(usize, [f64; 2])],
    tolerance: impl Fn(f64) -> f64,
    required: impl Fn(f64) -> f64,
) -> Expectation {
    let eval = |x: f64, y: f64| f.eval(x, y);
    let mut unconverged = 0;
    let mut total_error = 0.0;
    let mut rest = points;
    let mut cell_points = Vec::with_capacity(POINTS_PER_CELL as usize);
    let mass = cells
        .iter()
        .enumerate()
        .map(|(i, rect)| {
            cell_points.clear();
            while let Some((&(cell, p), tail)) = rest.split_first() {
                if cell != i {
                    break;
                }
                cell_points.push(p);
                rest = tail;
            }
            let (m, error) = integrate_rect(&eval, rect, &cell_points, &tolerance);
            unconverged += usize::from(error > required(m));
            total_error += error;
            m
        })
        .collect();
    Expectation {
        mass,
        bad_evaluations: f.bad.get(),
        unconverged,
        error: total_error,
    }
}

/// A cell's Poisson noise `sqrt(expected)` in units of mass (floored at one sample).
fn poisson_noise(mass: f64, n: f64) -> f64 {
    (n * mass.abs()).max(1.0).sqrt() / n
}

/// Target absolute error of the mass of a cell of measure `cell_measure`: a small fraction of
/// the cell's Poisson noise (so the statistic is unaffected) and at most a relative
/// [`RELATIVE_TOLERANCE`] (so that the total mass, which the mass check compares with the
/// success fraction, stays accurate), with a tiny absolute floor for cells where the pdf
/// vanishes.
fn cell_tolerance(mass: f64, n: f64, cell_measure: f64) -> f64 {
    let noise = NOISE_FRACTION * poisson_noise(mass, n);
    noise.min(RELATIVE_TOLERANCE * mass.abs()) + 1e-12 * cell_measure
}

// ---------------------------------------------------------------------------------------------
// Statistic
// ---------------------------------------------------------------------------------------------

fn check_arguments(n_samples: usize, res_a: usize, res_b: usize, alpha: f64) -> Option<Chi2Result> {
    let problem = if n_samples == 0 {
        "n_samples must be positive"
    } else if res_a == 0 || res_b == 0 {
        "the resolution must be positive in both dimensions"
    } else if res_a
        .checked_mul(res_b)
        .is_none_or(|cells| cells > MAX_CELLS)
    {
        "too many cells (at most 2^24)"
    } else if !(alpha > 0.0 && alpha < 1.0) {
        "alpha must lie in (0, 1)"
    } else {
        return None;
    };
    Some(Chi2Result {
        statistic: f64::NAN,
        dof: 0,
        p_value: 0.0,
        merged_bins: 0,
        passed: false,
        message: format!("chi2 test FAILED: {problem}"),
    })
}

/// Šidák-corrected per-test significance level.
fn sidak(alpha: f64, test_count: usize) -> f64 {
    -((-alpha).ln_1p() / test_count.max(1) as f64).exp_m1()
}

/// Pools cells with small expected counts and returns (statistic, bins, pooled cells).
/// `cells` holds (expected, observed) pairs.
fn pooled_statistic(cells: &mut [(f64, f64)]) -> (f64, usize, usize) {
    cells.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut bins: Vec<(f64, f64)> = Vec::with_capacity(cells.len());
    let (mut pool_e, mut pool_o, mut pool_n) = (0.0, 0.0, 0usize);
    let mut merged = 0;
    for &(e, o) in cells.iter() {
        if e == 0.0 && o == 0.0 {
            continue;
        }
        if e < MIN_EXPECTED {
            pool_e += e;
            pool_o += o;
            pool_n += 1;
            if pool_e >= MIN_EXPECTED {
                bins.push((pool_e, pool_o));
                merged += pool_n;
                (pool_e, pool_o, pool_n) = (0.0, 0.0, 0);
            }
        } else {
            // A leftover pool (total below the threshold) joins the first regular cell.
            bins.push((e + pool_e, o + pool_o));
            merged += pool_n;
            (pool_e, pool_o, pool_n) = (0.0, 0.0, 0);
        }
    }
    if pool_n > 0 {
        match bins.last_mut() {
            Some(last) => {
                last.0 += pool_e;
                last.1 += pool_o;
            }
            None => bins.push((pool_e, pool_o)),
        }
        merged += pool_n;
    }
    let statistic = bins
        .iter()
        .map(|&(e, o)| {
            if e > 0.0 {
                (o - e) * (o - e) / e
            } else {
                f64::INFINITY
            }
        })
        .sum();
    (statistic, bins.len(), merged)
}

fn evaluate(
    tally: Tally,
    expectation: Expectation,
    n_samples: usize,
    alpha: f64,
    test_count: usize,
    what: &str,
) -> Chi2Result {
    let n = n_samples as f64;
    let mut failures: Vec<String> = Vec::new();

    if expectation.bad_evaluations > 0 {
        failures.push(format!(
            "pdf returned {} negative or non-finite values",
            expectation.bad_evaluations
        ));
    }
    if tally.invalid > 0 {
        failures.push(format!(
            "sampler returned {} invalid {what} (non-finite or outside the domain)",
            tally.invalid
        ));
    }

    // Total mass of the pdf vs. the observed fraction of successful samples.
    let mass: f64 = expectation.mass.iter().sum();
    let binned: u64 = tally.counts.iter().sum();
    let observed_fraction = binned as f64 / n;
    let m = mass.clamp(0.0, 1.0);
    let sigma = (m * (1.0 - m)).max(1.0 / n).sqrt() / n.sqrt();
    let mass_bound = 5.0 * sigma + MASS_SLACK + expectation.error;
    if !mass.is_finite() || (observed_fraction - mass).abs() > mass_bound {
        failures.push(format!(
            "pdf integrates to {mass:.6} but a fraction {observed_fraction:.6} of the samples \
             succeeded (allowed deviation {mass_bound:.1e}): the pdf is wrong or does not \
             account for failed samples"
        ));
    }

    // Only the successful samples enter the statistic; failures were judged by the mass check.
    let mut cells: Vec<(f64, f64)> = expectation
        .mass
        .iter()
        .zip(&tally.counts)
        .map(|(&m, &c)| (n * m, c as f64))
        .collect();
    if cells.iter().any(|c| !c.0.is_finite()) {
        cells.retain(|c| c.0.is_finite());
    }
    let (statistic, bins, merged_bins) = pooled_statistic(&mut cells);
    let dof = bins.saturating_sub(1);
    let p_value = if dof == 0 {
        failures.push(format!(
            "too few degrees of freedom ({bins} bins after pooling)"
        ));
        0.0
    } else if statistic.is_finite() {
        chi2_survival(statistic, dof)
    } else {
        failures.push("the statistic is not finite".to_string());
        0.0
    };

    let significance = sidak(alpha, test_count);
    if p_value <= significance && dof > 0 && statistic.is_finite() {
        failures.push(format!(
            "p-value {p_value:.3e} is below the significance level {significance:.3e}: \
             the histogram does not match the pdf"
        ));
    }

    let passed = failures.is_empty();
    let mut message = if passed {
        "chi2 test passed".to_string()
    } else {
        format!("chi2 test FAILED: {}", failures.join("; "))
    };
    let _ = write!(
        message,
        ". Statistic {statistic:.2}, dof {dof}, p-value {p_value:.4e} \
         (significance {significance:.3e} = Sidak(alpha {alpha}, {} tests)); {merged_bins} \
         low-count cells pooled; pdf mass {mass:.6}, success fraction {observed_fraction:.6}, \
         {} absorbed of {n_samples} samples",
        test_count.max(1),
        tally.absorbed,
    );
    if expectation.unconverged > 0 {
        let _ = write!(
            message,
            "; note: the cubature error estimate exceeds {REQUIRED_NOISE_FRACTION} of the \
             Poisson noise in {} cells (pdf too sharp or discontinuous inside cells?)",
            expectation.unconverged
        );
    }
    Chi2Result {
        statistic,
        dof,
        p_value,
        merged_bins,
        passed,
        message,
    }
}

// ---------------------------------------------------------------------------------------------
// Chi-square distribution
// ---------------------------------------------------------------------------------------------

/// P(X > x) for X ~ χ²(dof).
fn chi2_survival(x: f64, dof: usize) -> f64 {
    regularized_gamma_q(0.5 * dof as f64, 0.5 * x)
}

/// The remainder of Stirling's series, ln Γ(x) − [(x − ½) ln x − x + ½ ln 2π], for x ≥ 10:
/// Σ B₂ₖ / (2k (2k−1) x^(2k−1)), accurate to about 1e-16 there.
fn stirling_remainder(x: f64) -> f64 {
    const COEFFS: [f64; 8] = [
        1.0 / 12.0,
        -1.0 / 360.0,
        1.0 / 1260.0,
        -1.0 / 1680.0,
        1.0 / 1188.0,
        -691.0 / 360_360.0,
        1.0 / 156.0,
        -3617.0 / 122_400.0,
    ];
    let inv = 1.0 / x;
    let inv2 = inv * inv;
    let mut series = 0.0;
    let mut power = inv;
    for c in COEFFS {
        series += c * power;
        power *= inv2;
    }
    series
}

/// ln Γ(x) for x > 0: upward recurrence to x ≥ 10, then Stirling's series.
fn ln_gamma(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 {
        return f64::NAN;
    }
    // ln Γ(x) = ln Γ(x + k) − ln(x (x+1) ... (x+k−1)); the product stays far from overflow.
    let mut x = x;
    let mut product = 1.0;
    while x < 10.0 {
        product *= x;
        x += 1.0;
    }
    (x - 0.5) * x.ln() - x + 0.5 * TAU.ln() + stirling_remainder(x) - product.ln()
}

/// ln(x^a e^(−x) / Γ(a)). For large `a` the leading terms of a ln x − x and ln Γ(a) cancel, so
/// they are combined analytically: a (ln(1 + t) − t) with t = x/a − 1 keeps full precision.
fn ln_gamma_prefactor(a: f64, x: f64) -> f64 {
    if a >= 10.0 {
        let t = (x - a) / a;
        a * (t.ln_1p() - t) + 0.5 * (a.ln() - TAU.ln()) - stirling_remainder(a)
    } else {
        a * x.ln() - x - ln_gamma(a)
    }
}

/// Regularized upper incomplete gamma function Q(a, x) = Γ(a, x) / Γ(a), for a > 0, x ≥ 0.
fn regularized_gamma_q(a: f64, x: f64) -> f64 {
    if a.is_nan() || x.is_nan() || a <= 0.0 {
        return f64::NAN;
    }
    if x <= 0.0 {
        return 1.0;
    }
    if x == f64::INFINITY {
        return 0.0;
    }
    // x^a e^(−x) / Γ(a), in logs to survive large a and x.
    let log_prefactor = ln_gamma_prefactor(a, x);
    const EPS: f64 = f64::EPSILON;
    const MAX_ITER: usize = 1_000_000;
    if x < a + 1.0 {
        // P(a, x) = x^a e^(−x) / Γ(a) · Σₙ xⁿ / (a (a+1) ... (a+n)).
        let mut term = 1.0 / a;
        let mut sum = term;
        for k in 1..MAX_ITER {
            term *= x / (a + k as f64);
            sum += term;
            if term.abs() < sum.abs() * EPS {
                break;
            }
        }
        (1.0 - sum * log_prefactor.exp()).clamp(0.0, 1.0)
    } else {
        // Q(a, x) = x^a e^(−x) / Γ(a) · 1 / (x + 1 − a − 1·(1−a) / (x + 3 − a − 2·(2−a) / ...)),
        // evaluated with the modified Lentz algorithm.
        const TINY: f64 = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..MAX_ITER {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < EPS {
                break;
            }
        }
        (log_prefactor.exp() * h).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::PI as PI32;

    const N: usize = 1_000_000;
    const RES_THETA: usize = 64;
    const RES_PHI: usize = 128;
    const ALPHA: f64 = 0.01;
    /// Number of chi-square runs in this module that expect a pass.
    const TEST_COUNT: usize = 14;

    fn sphere(
        sample: impl Fn(Vec2) -> Option<Vec3>,
        pdf: impl Fn(Vec3) -> f32,
        seed: u64,
    ) -> Chi2Result {
        let r = chi2_test_sphere(sample, pdf, N, RES_THETA, RES_PHI, seed, ALPHA, TEST_COUNT);
        println!("{}", r.message);
        r
    }

    // --- Sampling routines under test -------------------------------------------------------

    fn uniform_sphere(u: Vec2) -> Vec3 {
        let z = 1.0 - 2.0 * u.x;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = 2.0 * PI32 * u.y;
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    }

    fn cosine_hemisphere(u: Vec2) -> Vec3 {
        let r = u.x.sqrt();
        let phi = 2.0 * PI32 * u.y;
        Vec3::new(r * phi.cos(), r * phi.sin(), (1.0 - u.x).max(0.0).sqrt())
    }

    fn cosine_hemisphere_pdf(d: Vec3) -> f32 {
        if d.z > 0.0 { d.z / PI32 } else { 0.0 }
    }

    /// Direction with cos θ = `z` around +Z.
    fn from_cos(z: f32, phi: f32) -> Vec3 {
        let s = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(s * phi.cos(), s * phi.sin(), z)
    }

    /// Power-cosine lobe `(n+1)/(2π) cos^n θ` around +Z, sampled exactly.
    fn power_cosine(u: Vec2, n: f32) -> Vec3 {
        from_cos(u.x.powf(1.0 / (n + 1.0)), 2.0 * PI32 * u.y)
    }

    fn power_cosine_pdf(d: Vec3, n: f32) -> f32 {
        if d.z > 0.0 {
            (n + 1.0) / (2.0 * PI32) * d.z.powf(n)
        } else {
            0.0
        }
    }

    /// Orthonormal basis (t, b, n) around a unit vector `n` (Duff et al. 2017).
    fn basis(n: Vec3) -> (Vec3, Vec3) {
        let sign = 1.0f32.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        (
            Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
            Vec3::new(b, sign + n.y * n.y * a, -n.y),
        )
    }

    fn rotate_to(axis: Vec3, local: Vec3) -> Vec3 {
        let (t, b) = basis(axis);
        (t * local.x + b * local.y + axis * local.z).normalize()
    }

    fn tilted_axis() -> Vec3 {
        Vec3::new(0.5, -0.3, 0.4).normalize()
    }

    /// GGX normal distribution D(h) for roughness `alpha` (h in the +Z frame).
    fn ggx_d(h: Vec3, alpha: f32) -> f32 {
        if h.z <= 0.0 {
            return 0.0;
        }
        let a2 = alpha * alpha;
        let c2 = h.z * h.z;
        let t = c2 * (a2 - 1.0) + 1.0;
        a2 / (PI32 * t * t)
    }

    /// Samples h with density D(h) cos θ_h.
    fn ggx_sample_normal(u: Vec2, alpha: f32) -> Vec3 {
        let tan2 = alpha * alpha * u.x / (1.0 - u.x);
        from_cos(1.0 / (1.0 + tan2).sqrt(), 2.0 * PI32 * u.y)
    }

    /// GGX reflection lobe for a fixed outgoing direction `wo`: samples a normal and reflects;
    /// fails when the reflection goes below the horizon.
    fn ggx_reflect_sample(u: Vec2, wo: Vec3, alpha: f32) -> Option<Vec3> {
        let h = ggx_sample_normal(u, alpha);
        let cos_oh = wo.dot(h);
        if cos_oh <= 0.0 {
            return None;
        }
        let wi = 2.0 * cos_oh * h - wo;
        (wi.z > 0.0).then(|| wi.normalize())
    }

    fn ggx_reflect_pdf(wi: Vec3, wo: Vec3, alpha: f32) -> f32 {
        if wi.z <= 0.0 {
            return 0.0;
        }
        let h = (wo + wi).normalize();
        let cos_oh = wo.dot(h);
        if cos_oh <= 0.0 {
            return 0.0;
        }
        ggx_d(h, alpha) * h.z / (4.0 * cos_oh)
    }

    fn wo_at(theta_deg: f32) -> Vec3 {
        let t = theta_deg.to_radians();
        Vec3::new(t.sin(), 0.0, t.cos())
    }

    // --- Chi-square distribution ------------------------------------------------------------

    #[test]
    fn gauss_legendre_rule_is_exact_for_degree_nine() {
        let r = Rect {
            x0: 0.0,
            x1: 1.0,
            y0: -1.0,
            y1: 2.0,
        };
        let v = gauss_rect(&|x: f64, y: f64| x.powi(9) * y.powi(8), &r);
        // ∫₀¹ x⁹ dx · ∫₋₁² y⁸ dy = 1/10 · (512 + 1)/9
        assert!((v - 0.1 * 513.0 / 9.0).abs() < 1e-12, "{v}");
    }

    #[test]
    fn ln_gamma_matches_known_values() {
        let cases = [
            (0.5, PI.sqrt().ln()),
            (1.0, 0.0),
            (2.0, 0.0),
            (3.5, (15.0 / 8.0 * PI.sqrt()).ln()),
            (10.0, 362_880.0f64.ln()),
            (30.0, 71.257_038_967_168_01),
        ];
        for (x, expected) in cases {
            let got = ln_gamma(x);
            assert!(
                (got - expected).abs() < 1e-12,
                "lnΓ({x}) = {got}, expected {expected}"
            );
        }
    }

    #[test]
    fn incomplete_gamma_matches_chi_square_tables() {
        // Critical values of the χ² distribution at the 5% and 1% levels.
        let cases = [
            (3.841_458_820_694_124, 1, 0.05),
            (6.634_896_601_021_214, 1, 0.01),
            (5.991_464_547_107_979, 2, 0.05),
            (18.307_038_053_275_146, 10, 0.05),
            (23.209_251_158_954_356, 10, 0.01),
            (124.342_113_404_004_08, 100, 0.05),
        ];
        for (x, dof, p) in cases {
            let got = chi2_survival(x, dof);
            assert!(
                (got - p).abs() < 1e-9,
                "P(X > {x} | {dof}) = {got}, expected {p}"
            );
        }
    }

    #[test]
    fn incomplete_gamma_closed_forms() {
        for x in [0.01, 0.3, 1.0, 2.5, 7.0, 40.0, 300.0] {
            // Q(1, x) = e^(−x); χ² with 2 dof: P(X > x) = e^(−x/2).
            let q1 = regularized_gamma_q(1.0, x);
            assert!((q1 / (-x).exp() - 1.0).abs() < 1e-10, "Q(1, {x}) = {q1}");
            // Q(3, x) = e^(−x) (1 + x + x²/2).
            let q3 = regularized_gamma_q(3.0, x);
            let e3 = (-x).exp() * (1.0 + x + 0.5 * x * x);
            assert!(
                (q3 / e3 - 1.0).abs() < 1e-10,
                "Q(3, {x}) = {q3}, expected {e3}"
            );
        }
        // Q(n, x) = e^(−x) Σ_{k<n} x^k / k! for integer n, on both sides of a = 10.
        for a in [9u32, 10, 12, 25] {
            for x in [1.0f64, 8.0, 11.0, 30.0, 80.0] {
                let (mut term, mut sum) = (1.0f64, 0.0f64);
                for k in 0..a {
                    sum += term;
                    term *= x / f64::from(k + 1);
                }
                let expected = (-x).exp() * sum;
                let got = regularized_gamma_q(f64::from(a), x);
                assert!(
                    (got / expected - 1.0).abs() < 1e-10,
                    "Q({a}, {x}) = {got} vs {expected}"
                );
            }
        }
        assert_eq!(regularized_gamma_q(2.0, 0.0), 1.0);
        assert_eq!(regularized_gamma_q(2.0, f64::INFINITY), 0.0);
        assert!(regularized_gamma_q(-1.0, 1.0).is_nan());
    }

    #[test]
    fn chi_square_survival_for_many_degrees_of_freedom() {
        // Exact values from an arbitrary-precision evaluation; also close to Wilson–Hilferty:
        // P(X > k | k) ≈ 1/2 − φ(0)·sqrt(2/(9k)), very accurate for large k.
        for k in [1000usize, 10_000, 100_000] {
            let kf = k as f64;
            let z = (2.0 / (9.0 * kf)).sqrt();
            let approx = 0.5 - z / (2.0 * PI).sqrt();
            let got = chi2_survival(kf, k);
            assert!((got - approx).abs() < 1e-4, "k={k}: {got} vs {approx}");
            let exact = match k {
                1000 => 0.494_052_853_829_239_64,
                10_000 => 0.498_119_365_966_182_6,
                _ => 0.499_405_291_895_206_7,
            };
            assert!((got - exact).abs() < 1e-11, "k={k}: {got} vs {exact}");
            // Far tails stay in [0, 1] and monotone.
            assert!(chi2_survival(0.5 * kf, k) > 0.999_999);
            assert!(chi2_survival(2.0 * kf, k) < 1e-6);
        }
    }

    /// The draws are SplitMix64's stream: its published first outputs for seed 0.
    #[test]
    fn uniform_points_follow_splitmix64() {
        let scale = 1.0 / 16_777_216.0;
        for (i, bits) in [
            0xe220_a839_7b1d_cdafu64,
            0x6e78_9e6a_a1b9_65f4,
            0x06c4_5d18_8009_454f,
        ]
        .into_iter()
        .enumerate()
        {
            let expected = Vec2::new(
                (bits >> 40) as f32 * scale,
                ((bits >> 8) & 0x00ff_ffff) as f32 * scale,
            );
            assert_eq!(uniform_point(0, i as u64), expected);
        }
    }

    #[test]
    fn sidak_correction() {
        assert!((sidak(0.01, 1) - 0.01).abs() < 1e-15);
        let s = sidak(0.01, 10);
        assert!(((1.0 - s).powi(10) - 0.99).abs() < 1e-12, "{s}");
    }

    // --- Integration ------------------------------------------------------------------------

    #[test]
    fn integrate_sphere_normalised_pdfs() {
        let uniform = integrate_sphere(|_| 1.0 / (4.0 * PI32), 16, 32);
        assert!((uniform - 1.0).abs() < 1e-6, "{uniform}");
        let cosine = integrate_sphere(cosine_hemisphere_pdf, 16, 32);
        assert!((cosine - 1.0).abs() < 1e-6, "{cosine}");
        let area = integrate_sphere(|_| 1.0, 7, 5);
        assert!((area - 4.0 * PI).abs() < 1e-5, "{area}");
        let lobe = integrate_sphere(|d| power_cosine_pdf(d, 1000.0), 16, 32);
        assert!((lobe - 1.0).abs() < 1e-4, "{lobe}");
        let axis = tilted_axis();
        let tilted = integrate_sphere(
            |d| power_cosine_pdf(Vec3::new(0.0, 0.0, d.dot(axis)), 1000.0),
            16,
            32,
        );
        assert!((tilted - 1.0).abs() < 1e-4, "{tilted}");
        let ggx = integrate_sphere(|h| ggx_d(h, 0.05) * h.z, 16, 32);
        assert!((ggx - 1.0).abs() < 1e-4, "{ggx}");
        // GGX's long tail sends about 0.5% of the reflections at 45° below the horizon.
        let reflected = integrate_sphere(|wi| ggx_reflect_pdf(wi, wo_at(45.0), 0.05), 16, 32);
        assert!(reflected > 0.99 && reflected < 1.0, "{reflected}");
        assert_eq!(integrate_sphere(|_| 1.0, 0, 8), 0.0);
    }

    // --- Correct samplers pass --------------------------------------------------------------

    #[test]
    fn uniform_sphere_passes() {
        let r = sphere(|u| Some(uniform_sphere(u)), |_| 1.0 / (4.0 * PI32), 1);
        assert!(r.passed, "{}", r.message);
        assert!(r.dof > 8000);
    }

    #[test]
    fn cosine_hemisphere_passes() {
        let r = sphere(|u| Some(cosine_hemisphere(u)), cosine_hemisphere_pdf, 2);
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn power_cosine_1000_passes() {
        let r = sphere(
            |u| Some(power_cosine(u, 1000.0)),
            |d| power_cosine_pdf(d, 1000.0),
            3,
        );
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn tilted_power_cosine_1000_passes() {
        let axis = tilted_axis();
        let r = sphere(
            |u| Some(rotate_to(axis, power_cosine(u, 1000.0))),
            |d| power_cosine_pdf(Vec3::new(0.0, 0.0, d.dot(axis)), 1000.0),
            4,
        );
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn ggx_normals_roughness_005_pass() {
        let r = sphere(
            |u| Some(ggx_sample_normal(u, 0.05)),
            |h| ggx_d(h, 0.05) * h.z,
            5,
        );
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn ggx_reflection_roughness_005_passes() {
        let wo = wo_at(45.0);
        let r = sphere(
            |u| ggx_reflect_sample(u, wo, 0.05),
            |wi| ggx_reflect_pdf(wi, wo, 0.05),
            6,
        );
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn grazing_ggx_reflection_with_absorbed_samples_passes() {
        let wo = wo_at(80.0);
        let r = sphere(
            |u| ggx_reflect_sample(u, wo, 0.5),
            |wi| ggx_reflect_pdf(wi, wo, 0.5),
            7,
        );
        let absorbed = integrate_sphere(|wi| ggx_reflect_pdf(wi, wo, 0.5), 32, 64);
        assert!(absorbed < 0.9, "expected a lossy lobe, mass {absorbed}");
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn equirectangular_uniform_with_pole_singularity_passes() {
        // Uniform in (θ, φ), as an environment map's (u, v) sampling: the solid-angle pdf
        // 1 / (2π² sin θ) is singular at both poles, at the edges of the polar cells.
        let r = sphere(
            |u| {
                let theta = PI32 * u.x;
                Some(from_cos(theta.cos(), 2.0 * PI32 * u.y))
            },
            |d| {
                let sin_theta = (1.0 - d.z * d.z).max(0.0).sqrt();
                if sin_theta > 0.0 {
                    1.0 / (2.0 * PI32 * PI32 * sin_theta)
                } else {
                    0.0
                }
            },
            22,
        );
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn sampler_with_failures_passes_when_pdf_accounts_for_them() {
        // Reject the cap z > 0.8 (10% of the sphere); the pdf excludes it too.
        let r = sphere(
            |u| (u.x >= 0.1).then(|| uniform_sphere(u)),
            |d| if d.z > 0.8 { 0.0 } else { 1.0 / (4.0 * PI32) },
            8,
        );
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn square_smooth_density_passes() {
        // p(x, y) = x + y on [0,1]², sampled by marginal x then conditional y.
        let sample = |u: Vec2| {
            let x = (-1.0 + (1.0 + 8.0 * u.x).sqrt()) / 2.0;
            let y = -x + (x * x + 2.0 * u.y * (x + 0.5)).sqrt();
            Some(Vec2::new(x, y.clamp(0.0, 1.0)))
        };
        let r = chi2_test_square(sample, |p| p.x + p.y, N, 64, 64, 9, ALPHA, TEST_COUNT);
        println!("{}", r.message);
        assert!(r.passed, "{}", r.message);
    }

    /// A 2D piecewise-constant distribution on a `w` × `h` table, sampled by inverting the
    /// marginal CDF of rows and then the conditional CDF within the row (binary searches).
    struct Table {
        w: usize,
        h: usize,
        weights: Vec<f32>,
        mean: f32,
        /// Marginal CDF over rows (h + 1 entries) and conditional CDFs per row (w + 1 each).
        row_cdf: Vec<f64>,
        col_cdf: Vec<f64>,
    }

    fn cdf(weights: impl Iterator<Item = f64>) -> Vec<f64> {
        let mut c = vec![0.0];
        for w in weights {
            c.push(c[c.len() - 1] + w);
        }
        let total = c[c.len() - 1];
        c.iter().map(|x| x / total).collect()
    }

    /// Inverts a CDF: (interval, position within it).
    fn invert(cdf: &[f64], u: f32) -> (usize, f32) {
        let u = f64::from(u);
        let n = cdf.len() - 1;
        let i = cdf
            .partition_point(|&c| c <= u)
            .saturating_sub(1)
            .min(n - 1);
        let t = (u - cdf[i]) / (cdf[i + 1] - cdf[i]);
        (i, (t as f32).clamp(0.0, 1.0 - f32::EPSILON))
    }

    impl Table {
        fn new(w: usize, h: usize, weights: Vec<f32>) -> Self {
            let mean = weights.iter().sum::<f32>() / weights.len() as f32;
            let row_cdf = cdf(weights
                .chunks(w)
                .map(|r| r.iter().map(|&x| f64::from(x)).sum()));
            let col_cdf = weights
                .chunks(w)
                .flat_map(|r| cdf(r.iter().map(|&x| f64::from(x))))
                .collect();
            Table {
                w,
                h,
                weights,
                mean,
                row_cdf,
                col_cdf,
            }
        }

        fn pdf(&self, p: Vec2) -> f32 {
            let col = ((p.x * self.w as f32) as usize).min(self.w - 1);
            let row = ((p.y * self.h as f32) as usize).min(self.h - 1);
            self.weights[row * self.w + col] / self.mean
        }

        fn sample(&self, u: Vec2) -> Vec2 {
            let (row, ty) = invert(&self.row_cdf, u.y);
            let cols = &self.col_cdf[row * (self.w + 1)..(row + 1) * (self.w + 1)];
            let (col, tx) = invert(cols, u.x);
            Vec2::new(
                (col as f32 + tx) / self.w as f32,
                (row as f32 + ty) / self.h as f32,
            )
        }
    }

    fn test_table() -> Table {
        let weights = (0..32).map(|i| 0.2 + ((i * 7 + 3) % 11) as f32).collect();
        Table::new(8, 4, weights)
    }

    #[test]
    fn square_piecewise_constant_passes() {
        let t = test_table();
        let r = chi2_test_square(
            |u| Some(t.sample(u)),
            |p| t.pdf(p),
            N,
            32,
            32,
            10,
            ALPHA,
            TEST_COUNT,
        );
        println!("{}", r.message);
        assert!(r.passed, "{}", r.message);
    }

    /// 90% uniform, 10% in a cap of radius 1° (a sun in an environment map), centred in a
    /// 4 × 8 grid's cell (z ∈ [0, 0.5], φ ∈ [π/4, π/2]) at a point that no node of the cell's
    /// initial cubature comes near: only the sample probes can reveal the cap.
    fn sun_sampler(cap_weight: f32) -> (impl Fn(Vec2) -> Option<Vec3>, impl Fn(Vec3) -> f32) {
        let z = 0.173 * 0.5;
        let phi = std::f32::consts::FRAC_PI_4 * 1.173;
        let axis = from_cos(z, phi);
        let cos_max = 1f32.to_radians().cos();
        let cap_pdf = 1.0 / (2.0 * PI32 * (1.0 - cos_max));
        let sample = move |u: Vec2| {
            Some(if u.x >= 0.1 {
                uniform_sphere(Vec2::new((u.x - 0.1) / 0.9, u.y))
            } else {
                let z = 1.0 - u.x / 0.1 * (1.0 - cos_max);
                rotate_to(axis, from_cos(z, 2.0 * PI32 * u.y))
            })
        };
        let pdf = move |d: Vec3| {
            let cap = if d.dot(axis) >= cos_max { cap_pdf } else { 0.0 };
            0.9 / (4.0 * PI32) + cap_weight * cap
        };
        (sample, pdf)
    }

    #[test]
    fn tiny_bright_cap_between_cubature_nodes_passes() {
        let (sample, pdf) = sun_sampler(0.1);
        let r = chi2_test_sphere(sample, pdf, N, 4, 8, 23, ALPHA, TEST_COUNT);
        println!("{}", r.message);
        assert!(r.passed, "{}", r.message);
    }

    #[test]
    fn tiny_bright_cap_with_wrong_weight_fails() {
        let (sample, pdf) = sun_sampler(0.105);
        let r = chi2_test_sphere(sample, pdf, N, 4, 8, 24, ALPHA, TEST_COUNT);
        println!("{}", r.message);
        assert!(!r.passed, "{}", r.message);
    }

    #[test]
    fn results_are_deterministic() {
        let run = |seed| {
            chi2_test_sphere(
                |u| Some(cosine_hemisphere(u)),
                cosine_hemisphere_pdf,
                20_000,
                8,
                16,
                seed,
                ALPHA,
                1,
            )
        };
        let (a, b, c) = (run(42), run(42), run(43));
        assert_eq!(a.statistic, b.statistic);
        assert_ne!(a.statistic, c.statistic);
    }

    #[test]
    fn p_values_of_a_correct_sampler_are_uniform() {
        // Kolmogorov–Smirnov check of 32 independent runs against U(0, 1): D < 1.63/sqrt(32)
        // (the 1% critical value). Validates statistic, pooling and dof together.
        let mut ps: Vec<f64> = (0..32u64)
            .map(|seed| {
                let r = chi2_test_sphere(
                    |u| Some(cosine_hemisphere(u)),
                    cosine_hemisphere_pdf,
                    50_000,
                    16,
                    32,
                    1000 + seed,
                    ALPHA,
                    1,
                );
                r.p_value
            })
            .collect();
        ps.sort_by(f64::total_cmp);
        let k = ps.len() as f64;
        let d = ps
            .iter()
            .enumerate()
            .map(|(i, &p)| (p - i as f64 / k).max((i + 1) as f64 / k - p))
            .fold(0.0, f64::max);
        assert!(d < 1.63 / k.sqrt(), "KS distance {d}, p-values {ps:?}");
    }

    #[test]
    fn uniform_cones_with_rims_inside_cells_pass() {
        // The pdf jumps at the rim, which cuts through a row of cells: the cubature must refine
        // along it (cos 0.999 is a cap of radius 2.6° inside the top row of cells).
        for (cos_max, seed) in [(0.9f32, 20), (0.999, 21)] {
            let r = sphere(
                |u| Some(from_cos(1.0 - u.x * (1.0 - cos_max), 2.0 * PI32 * u.y)),
                |d| {
                    if d.z >= cos_max {
                        1.0 / (2.0 * PI32 * (1.0 - cos_max))
                    } else {
                        0.0
                    }
                },
                seed,
            );
            assert!(r.passed, "{}", r.message);
            assert!(!r.message.contains("note"), "{}", r.message);
        }
    }

    // --- Wrong pdfs fail --------------------------------------------------------------------

    #[test]
    fn cosine_sampling_against_uniform_hemisphere_pdf_fails() {
        let r = sphere(
            |u| Some(cosine_hemisphere(u)),
            |d| if d.z > 0.0 { 1.0 / (2.0 * PI32) } else { 0.0 },
            11,
        );
        assert!(!r.passed, "{}", r.message);
        assert!(r.p_value < 1e-10);
    }

    #[test]
    fn power_cosine_20_against_exponent_22_fails() {
        let r = sphere(
            |u| Some(power_cosine(u, 20.0)),
            |d| power_cosine_pdf(d, 22.0),
            12,
        );
        assert!(!r.passed, "{}", r.message);
        assert!(r.message.contains("p-value"), "{}", r.message);
    }

    #[test]
    fn ggx_against_slightly_wrong_roughness_fails() {
        let r = sphere(
            |u| Some(ggx_sample_normal(u, 0.05)),
            |h| ggx_d(h, 0.055) * h.z,
            13,
        );
        assert!(!r.passed, "{}", r.message);
    }

    #[test]
    fn pdf_with_wrong_mass_fails() {
        let r = sphere(|u| Some(uniform_sphere(u)), |_| 1.0 / (2.0 * PI32), 14);
        assert!(!r.passed, "{}", r.message);
        assert!(r.message.contains("integrates to 2.0"), "{}", r.message);
    }

    #[test]
    fn samples_where_pdf_is_zero_fail() {
        let r = sphere(
            |u| Some(uniform_sphere(u)),
            |d| if d.z > 0.0 { 1.0 / (4.0 * PI32) } else { 0.0 },
            15,
        );
        assert!(!r.passed, "{}", r.message);
        assert!(r.message.contains("integrates to 0.5"), "{}", r.message);
    }

    #[test]
    fn unaccounted_failures_fail() {
        let r = sphere(
            |u| (u.x >= 0.1).then(|| uniform_sphere(u)),
            |_| 1.0 / (4.0 * PI32),
            16,
        );
        assert!(!r.passed, "{}", r.message);
        assert!(r.message.contains("succeeded"), "{}", r.message);
    }

    #[test]
    fn non_unit_directions_fail() {
        let r = sphere(
            |u| Some(2.0 * uniform_sphere(u)),
            |_| 1.0 / (4.0 * PI32),
            17,
        );
        assert!(!r.passed, "{}", r.message);
        assert!(r.message.contains("invalid"), "{}", r.message);
    }

    #[test]
    fn negative_or_nan_pdf_fails() {
        let r = chi2_test_square(
            Some,
            |p| if p.x < 0.5 { f32::NAN } else { 1.0 },
            10_000,
            8,
            8,
            18,
            ALPHA,
            1,
        );
        assert!(!r.passed, "{}", r.message);
        let r = chi2_test_square(
            Some,
            |p| if p.x < 0.5 { -1.0 } else { 3.0 },
            10_000,
            8,
            8,
            18,
            ALPHA,
            1,
        );
        assert!(!r.passed, "{}", r.message);
        assert!(r.message.contains("negative"), "{}", r.message);
    }

    #[test]
    fn square_table_with_one_weight_off_by_ten_percent_fails() {
        let t = test_table();
        let mut wrong = test_table();
        wrong.weights[13] *= 1.1;
        wrong.mean = wrong.weights.iter().sum::<f32>() / wrong.weights.len() as f32;
        let r = chi2_test_square(
            |u| Some(t.sample(u)),
            |p| wrong.pdf(p),
            N,
            32,
            32,
            19,
            ALPHA,
            TEST_COUNT,
        );
        println!("{}", r.message);
        assert!(!r.passed, "{}", r.message);
    }

    #[test]
    fn degenerate_arguments_fail() {
        let s = |u: Vec2| Some(uniform_sphere(u));
        let p = |_: Vec3| 1.0 / (4.0 * PI32);
        assert!(!chi2_test_sphere(s, p, 0, 8, 8, 0, ALPHA, 1).passed);
        assert!(!chi2_test_sphere(s, p, 100, 0, 8, 0, ALPHA, 1).passed);
        assert!(!chi2_test_sphere(s, p, 100, 8, 8, 0, 0.0, 1).passed);
        // A single cell leaves no degrees of freedom.
        let r = chi2_test_sphere(s, p, 100, 1, 1, 0, ALPHA, 1);
        assert!(
            !r.passed && r.message.contains("degrees of freedom"),
            "{}",
            r.message
        );
    }
}
