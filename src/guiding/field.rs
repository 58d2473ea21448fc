//! The guiding field: an adaptive kd-tree over the scene's bounds whose leaves ("regions") each
//! hold a vMF mixture of the incident light there, fitted on-line from training samples
//! (a spatial hierarchy of directional mixtures as in Vorba et al. 2014; the tree is refined
//! where samples land, in the manner of Ruppert et al. 2020).
//!
//! # Structure
//!
//! A binary kd-tree in a flat node array: an inner node stores its split axis, its split
//! position and the index of its left child (the right child follows it); a leaf stores the
//! index of its [`Region`]. A lookup walks from the root without recursion.
//!
//! # Refinement
//!
//! A leaf splits once it has seen more than [`FieldParams::split_threshold`] samples since it
//! was created. It splits at the **mean of the sample positions** it has seen, along the axis
//! of their **largest variance** (so a leaf around a wall is cut along the wall, never across
//! it into empty space, and the cut follows the sample density, giving leaves of similar
//! sample counts). The split is kept 1% of the leaf's extent away from its faces; a leaf never
//! splits below [`FieldParams::max_depth`], with fewer than 16 recorded positions, or when the
//! positions have no spread. The children inherit copies of the parent's mixture and
//! statistics with half the confidence ([`VmfStatistics::scaled`]), and its radiance estimate
//! with a quarter of its sample count, and then learn from their own samples.
//!
//! # Determinism
//!
//! [`GuidingField::update`] depends only on the ordered slice it is given: samples are routed
//! to leaves in slice order, leaves are split in index order, and each leaf's fit is a
//! sequential function of its own samples, so fitting leaves in parallel (rayon) cannot change
//! the result. Callers merge per-thread buffers in a fixed order (see
//! [`super::samples::SampleStorage::append`]).

use super::product::{COSINE_KAPPA, PRUNE};
use super::samples::{SplitSample, TrainingSample, luminance};
use super::vmm::{
    DirectionalSample, FitParams, MAX_COMPONENTS, VmfMixture, VmfStatistics,
    fit_step_with_distances, turned,
};
use glam::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Settings of a [`GuidingField`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FieldParams {
    /// Lobes per region's mixture, 1 to [`MAX_COMPONENTS`]. Default 16: enough for a few
    /// light sources plus indirect light per region, at 16 exponentials per pdf evaluation.
    pub components: usize,
    /// Concentration of the initial Fibonacci lobes. Default 5: 16 such lobes overlap into a
    /// density within a factor 2.5 of uniform, a safe distribution before any training.
    pub initial_kappa: f32,
    /// Samples a leaf sees before it splits. Default 16 000: about a thousand per lobe, enough
    /// for the EM to be well past its priors (see [`FitParams::mean_cosine_prior_strength`])
    /// before the region's data is divided between two children.
    pub split_threshold: usize,
    /// Deepest level a leaf can reach (the root is level 0). Default 24: up to 16 M leaves,
    /// far more than any realistic sample budget fills at 16 000 samples a leaf, so it only
    /// bounds the tree against degenerate input (e.g. samples crowded into a sliver).
    pub max_depth: u32,
    /// How each region's mixture is fitted.
    pub fit: FitParams,
    /// Learn each region's guide selection probability from its samples
    /// ([`Region::selection`])? Off, every region guides with the tracer's fixed probability.
    pub learn_selection: bool,
    /// Extra cost of a guided vertex over a BSDF-sampled one, as a fraction of a vertex's
    /// cost (the learned selection turns a region's guide off unless it lowers the variance by
    /// more than this). Default [`GUIDED_VERTEX_COST`].
    pub guided_cost: f32,
    /// Fit the directional mixtures (and their cached products and selections)? Off when
    /// nothing samples or integrates them — efficiency-aware roulette without guiding needs
    /// only the regions' radiance moments — which skips the EM, the update's main cost.
    pub directional: bool,
    /// Parallax compensation (Ruppert et al. 2020, §4): each region learns its mixture as
    /// seen from a pivot (the mean position of its first samples) with a source distance per
    /// lobe, and a vertex elsewhere in the region sees every lobe turned towards the lobe's
    /// source ([`VmfMixture::parallax_into`]), so a region larger than its distance to the
    /// light still guides towards it. Off: the mixture is taken to be the same at every
    /// point of the region.
    pub parallax: bool,
}

/// A guided vertex's extra cost (lookup, cosine product, mixture sampling and two mixture
/// pdfs) as a fraction of a plain vertex (intersection, shading, light sample): measured with
/// `cargo bench --bench guiding` against the per-vertex time of `lodestar bench` on the shared
/// scenes, 0.2–0.35; the larger is taken so guiding has to pay for itself.
pub const GUIDED_VERTEX_COST: f32 = 0.35;

/// Selection probabilities a region chooses from (0: the region does not guide).
pub const SELECTION_CANDIDATES: [f32; 4] = [0.0, 0.25, 0.5, 0.75];
/// Samples of one update a region judges its selection on, at most (evenly strided), and at
/// least (fewer keep the previous choice).
const SELECTION_MAX_SAMPLES: usize = 256;
const SELECTION_MIN_SAMPLES: usize = 64;

impl Default for FieldParams {
    fn default() -> Self {
        Self {
            components: 16,
            initial_kappa: 5.0,
            split_threshold: 16_000,
            max_depth: 24,
            fit: FitParams::default(),
            learn_selection: false,
            guided_cost: GUIDED_VERTEX_COST,
            directional: true,
            parallax: false,
        }
    }
}

/// Leaves never split with fewer recorded positions than this.
const MIN_SPLIT_SAMPLES: f64 = 16.0;
/// A child starts with this fraction of its parent's EM confidence.
const INHERITED_FIT: f64 = 0.5;
/// A child starts with this fraction of its parent's radiance-estimate sample count.
const INHERITED_RADIANCE: f64 = 0.25;
/// Splits a region must have seen before their children's variance replaces the region's
/// variance in its split factor (see [`Region::roulette_factors`]).
const MIN_SPLITS: f64 = 32.0;
/// Split planes keep this fraction of the leaf's extent away from its faces.
const SPLIT_MARGIN: f32 = 0.01;
/// A deeper tree than this is never built, whatever the parameters say.
const DEPTH_LIMIT: u32 = 48;
/// `Node::axis` of a leaf.
const LEAF: u32 = 3;

/// A kd-tree node: inner (`axis` < 3; `index` = left child, right child = `index + 1`) or
/// leaf (`axis` = 3; `index` = region).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
struct Node {
    axis: u32,
    split: f32,
    index: u32,
}

impl Node {
    fn leaf(region: usize) -> Self {
        Node {
            axis: LEAF,
            split: 0.0,
            index: region as u32,
        }
    }
}

/// Two levels of the kd-tree as one step of the render-time walk (derived from the nodes,
/// see [`GuidingField::rebuild_views`]). A lookup is a chain of dependent loads and compares:
/// the binary walk pays a node load, a coordinate load and a compare in series per level,
/// while a step's three compares (a node's and both its children's) run side by side, so the
/// chain is about half as long. 16 bytes, four to a cache line: the walk is bound by loads
/// as much as by compares (three levels per step, 40 bytes with their padding, were slower
/// than two). The four grandchildren are consecutive steps from the `first` index, so the
/// next index is computed without another load.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(16))]
struct WideNode {
    /// Split positions: the node's, its left child's, its right child's.
    split: [f32; 3],
    /// Bits 0–24: `first` (the region, for a leaf); 25–30: the three split axes, two bits
    /// each; 31: leaf.
    packed: u32,
}

/// Levels of the kd-tree per [`WideNode`].
const WIDE_LEVELS: usize = 2;
/// Mask of `first` in [`WideNode::packed`].
const WIDE_FIRST: u32 = (1 << 25) - 1;
const WIDE_LEAF: u32 = 1 << 31;

impl WideNode {
    fn leaf(region: u32) -> Self {
        WideNode {
            split: [0.0; 3],
            packed: WIDE_LEAF | (region & WIDE_FIRST),
        }
    }
}

/// A leaf of the field: the directional distribution of incident light in a box of space, and
/// how much light arrives there.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Region {
    mixture: VmfMixture,
    stats: VmfStatistics,
    min: [f32; 3],
    max: [f32; 3],
    depth: u32,
    /// The leaf node that points here.
    node: u32,
    /// Samples routed here since the leaf was created (drives splitting).
    samples_seen: u64,
    /// Positions recorded since creation, relative to the box centre (for the split plane):
    /// count, Σ (p − c), Σ (p − c)².
    position_count: f64,
    position_sum: [f64; 3],
    position_sq: [f64; 3],
    /// Running mean of radiance / pdf: Σ and count (inherited share included).
    radiance_sum: [f64; 3],
    radiance_count: f64,
    /// Efficiency-aware roulette: Σ outgoing², Σ cost and their count (inherited share
    /// included) of the samples' radiance leaving their vertex (see [`Region::roulette_factor`]).
    #[serde(default)]
    outgoing_sum: f64,
    #[serde(default)]
    outgoing_sq: f64,
    #[serde(default)]
    cost_sum: f64,
    #[serde(default)]
    outgoing_count: f64,
    /// Splits made here: Σ of their children's sample variance of the outgoing radiance
    /// ([`SplitSample`]) and their count (inherited share included).
    #[serde(default)]
    split_variance_sum: f64,
    #[serde(default)]
    split_count: f64,
    /// [`Region::roulette_factors`] as of the last update (derived; rebuilt after a
    /// checkpoint is read), so a vertex does no division or square root for it.
    #[serde(skip)]
    roulette: Option<(f32, f32)>,
    /// The learned guide selection probability, once judged (see [`Region::selection`]).
    #[serde(default)]
    selection: Option<f32>,
    /// Normal bins ([`normal_bin`], sorted) this region's training vertices had, and the
    /// guide's cosine product for each bin's central normal ([`Region::cached_product`]);
    /// the products are rebuilt from the mixture after a checkpoint is read.
    #[serde(default)]
    product_bins: Vec<u16>,
    #[serde(skip)]
    products: Vec<CachedProduct>,
    /// Parallax: the point the mixture is learnt from (see [`FieldParams::parallax`]); `None`
    /// without parallax, or before the region's first samples.
    #[serde(default)]
    pivot: Option<[f32; 3]>,
}

/// The guide of one normal bin: the mixture × cosine product, whether it is one (if not, the
/// mixture itself), and ∫ mixture · cosine lobe. In this order (`repr(C)`): a vertex reads the
/// flag and the integral first, which then share a cache line with the mixture's first
/// lobes (after the mixture, 900 bytes on, they were a cache miss of their own).
#[derive(Clone, Debug)]
#[repr(C)]
pub struct CachedProduct {
    pub is_product: bool,
    pub integral: f32,
    pub mixture: VmfMixture,
}

/// What a path vertex reads of a region, packed in one cache-line-aligned record apart from
/// the region's training state (a [`Region`] is ≈ 2 KB, and the fields a lookup needs sat in
/// three cache lines of it, each a miss at most vertices: a quarter of a guided render's
/// lookup time). Derived from the region after every update and after a checkpoint is read.
#[derive(Clone, Debug)]
#[repr(C, align(64))]
pub struct RegionView {
    trained: bool,
    /// Entries of `bins` in use.
    bins_len: u8,
    selection: Option<f32>,
    roulette: Option<(f32, f32)>,
    outgoing_count: f64,
    samples_seen: u64,
    incident: Vec3,
    /// Parallax: the region's pivot, and whether any lobe has a finite source distance
    /// (only then does a vertex turn the lobes, see [`RegionView::parallax_offset`]).
    pivot: Vec3,
    parallax: bool,
    /// The region's cached normal bins, sorted (its [`CachedProduct`]s in the same order).
    bins: [u16; MAX_CACHED_BINS],
}

impl RegionView {
    fn of(r: &Region) -> Self {
        let mut bins = [u16::MAX; MAX_CACHED_BINS];
        let n = r
            .product_bins
            .len()
            .min(MAX_CACHED_BINS)
            .min(r.products.len());
        bins[..n].copy_from_slice(&r.product_bins[..n]);
        RegionView {
            trained: r.is_trained(),
            bins_len: n as u8,
            selection: r.selection,
            roulette: r.roulette,
            outgoing_count: r.outgoing_count,
            samples_seen: r.samples_seen,
            incident: r.incident_radiance_integral(),
            pivot: r.pivot.map_or(Vec3::ZERO, Vec3::from_array),
            parallax: r.pivot.is_some() && r.mixture.has_parallax(),
            bins,
        }
    }

    /// Parallax: the offset (pivot − `p`) a vertex at `p` sees the region's mixtures and
    /// cached products from ([`VmfMixture::parallax_into`]); `None` where the region has no
    /// parallax to compensate.
    #[inline]
    pub fn parallax_offset(&self, p: Vec3) -> Option<Vec3> {
        self.parallax.then(|| self.pivot - p)
    }

    /// [`Region::is_trained`].
    #[inline]
    pub fn is_trained(&self) -> bool {
        self.trained
    }

    /// [`Region::selection`].
    #[inline]
    pub fn selection(&self) -> Option<f32> {
        self.selection
    }

    /// [`Region::roulette_factors`].
    #[inline]
    pub fn roulette_factors(&self, min_samples: f64) -> Option<(f32, f32)> {
        self.roulette.filter(|_| self.outgoing_count >= min_samples)
    }

    /// [`Region::samples_seen`].
    #[inline]
    pub fn samples_seen(&self) -> u64 {
        self.samples_seen
    }

    /// [`Region::incident_radiance_integral`].
    #[inline]
    pub fn incident_radiance_integral(&self) -> Vec3 {
        self.incident
    }

    /// Index into the region's cached products of the bin of normal `n`, if cached.
    #[inline]
    pub fn product_slot(&self, n: Vec3) -> Option<usize> {
        let b = normal_bin(n)?;
        self.bins[..usize::from(self.bins_len)]
            .binary_search(&b)
            .ok()
    }
}

/// Resolution of the octahedral normal bins (per axis): 16 × 16 bins, each within 15° of
/// its centre (≈ 5° on average). The guide of a vertex is the product for its bin's central normal: a valid
/// density in its own right (sampling and MIS use the same one), only slightly less well
/// shaped than the exact product, at the cost of one bin lookup instead of a product.
pub const NORMAL_BINS: u32 = 16;
/// Bins a region caches at most: its most frequent ones (a region with more distinct normals
/// than this is curved, and keeps the exact product for the rarer bins).
const MAX_CACHED_BINS: usize = 48;

/// The octahedral bin of unit vector `n` (`None` for a zero or non-finite vector).
pub fn normal_bin(n: Vec3) -> Option<u16> {
    let l1 = n.x.abs() + n.y.abs() + n.z.abs();
    if !(l1 > 0.0) || !l1.is_finite() {
        return None;
    }
    let (mut x, mut y) = (n.x / l1, n.y / l1);
    if n.z < 0.0 {
        let (ax, ay) = (x, y);
        x = (1.0 - ay.abs()) * if ax >= 0.0 { 1.0 } else { -1.0 };
        y = (1.0 - ax.abs()) * if ay >= 0.0 { 1.0 } else { -1.0 };
    }
    let cell =
        |v: f32| ((v * 0.5 + 0.5) * NORMAL_BINS as f32).clamp(0.0, NORMAL_BINS as f32 - 1.0) as u32;
    Some((cell(y) * NORMAL_BINS + cell(x)) as u16)
}

/// The unit normal at the centre of bin `b`.
pub fn bin_normal(b: u16) -> Vec3 {
    let (i, j) = (u32::from(b) % NORMAL_BINS, u32::from(b) / NORMAL_BINS);
    let x = (i as f32 + 0.5) / NORMAL_BINS as f32 * 2.0 - 1.0;
    let y = (j as f32 + 0.5) / NORMAL_BINS as f32 * 2.0 - 1.0;
    let z = 1.0 - x.abs() - y.abs();
    let (x, y) = if z < 0.0 {
        (
            (1.0 - y.abs()) * if x >= 0.0 { 1.0 } else { -1.0 },
            (1.0 - x.abs()) * if y >= 0.0 { 1.0 } else { -1.0 },
        )
    } else {
        (x, y)
    };
    Vec3::new(x, y, z).normalize()
}

impl Region {
    fn new(min: [f32; 3], max: [f32; 3], depth: u32, node: usize, mixture: VmfMixture) -> Self {
        Region {
            mixture,
            stats: VmfStatistics::new(),
            min,
            max,
            depth,
            node: node as u32,
            samples_seen: 0,
            position_count: 0.0,
            position_sum: [0.0; 3],
            position_sq: [0.0; 3],
            radiance_sum: [0.0; 3],
            radiance_count: 0.0,
            outgoing_sum: 0.0,
            outgoing_sq: 0.0,
            cost_sum: 0.0,
            outgoing_count: 0.0,
            split_variance_sum: 0.0,
            split_count: 0.0,
            roulette: None,
            selection: None,
            product_bins: Vec::new(),
            products: Vec::new(),
            pivot: None,
        }
    }

    /// Parallax: the pivot the region's mixture is learnt from (see
    /// [`FieldParams::parallax`]).
    pub fn pivot(&self) -> Option<Vec3> {
        self.pivot.map(Vec3::from_array)
    }

    /// The mean of the positions recorded since the region was created (`None` without any).
    fn position_mean(&self) -> Option<[f32; 3]> {
        let n = self.position_count;
        let c = self.centre();
        let m: [f32; 3] = std::array::from_fn(|a| (c[a] + self.position_sum[a] / n) as f32);
        (n > 0.0 && m.iter().all(|x| x.is_finite())).then_some(m)
    }

    /// A child's own pivot: the mean of its first positions, with the inherited mixture and
    /// statistics moved there from the parent's pivot (a child without positions keeps the
    /// parent's).
    fn take_own_pivot(&mut self) {
        let (Some(old), Some(new)) = (self.pivot, self.position_mean()) else {
            return;
        };
        let offset = Vec3::from_array(old) - Vec3::from_array(new);
        self.mixture.move_pivot(&mut self.stats, offset);
        self.pivot = Some(new);
    }

    /// The guide's cosine product for normal `n`, if this region caches its bin.
    #[inline]
    pub fn cached_product(&self, n: Vec3) -> Option<&CachedProduct> {
        let b = normal_bin(n)?;
        let i = self.product_bins.binary_search(&b).ok()?;
        self.products.get(i)
    }

    /// The cached product in slot `i` ([`RegionView::product_slot`]).
    #[inline]
    pub fn product(&self, i: usize) -> Option<&CachedProduct> {
        self.products.get(i)
    }

    /// Adds the normal bins of this update's samples (up to [`MAX_CACHED_BINS`], in bin
    /// order) and recomputes every cached product from the current mixture.
    fn cache_products(&mut self, batch: &[TrainingSample]) {
        let mut seen: Vec<u16> = batch
            .iter()
            .filter_map(|s| normal_bin(s.strategy.normal))
            .collect();
        seen.sort_unstable();
        // (count, bin) of every bin seen; bins cached before count as seen once more.
        let mut counts: Vec<(usize, u16)> = Vec::new();
        for b in seen {
            match counts.last_mut() {
                Some((c, last)) if *last == b => *c += 1,
                _ => counts.push((1, b)),
            }
        }
        for &b in &self.product_bins {
            match counts.binary_search_by_key(&b, |&(_, x)| x) {
                Ok(i) => counts[i].0 += 1,
                Err(i) => counts.insert(i, (1, b)),
            }
        }
        // The most frequent bins (ties: the lower bin), then in bin order for the lookup.
        counts.sort_unstable_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut bins: Vec<u16> = counts
            .iter()
            .take(MAX_CACHED_BINS)
            .map(|&(_, b)| b)
            .collect();
        bins.sort_unstable();
        self.product_bins = bins;
        self.rebuild_products();
    }

    /// The products of [`Self::product_bins`] from the current mixture.
    fn rebuild_products(&mut self) {
        let mixture = &self.mixture;
        self.products = self
            .product_bins
            .iter()
            .map(|&b| {
                let mut m = mixture.clone();
                let (is_product, integral) =
                    mixture.product_into(bin_normal(b), COSINE_KAPPA, PRUNE, &mut m);
                CachedProduct {
                    mixture: m,
                    is_product,
                    integral,
                }
            })
            .collect();
    }

    /// The learned probability of sampling the guide here (`None`: not learned, use the fixed
    /// one; 0: do not guide here). Chosen after each update from the update's samples, among
    /// [`SELECTION_CANDIDATES`], to minimise variance × cost of the one-sample estimate of the
    /// light a vertex's sampled direction brings, F = f·|cos|·L_mis (the incident radiance with
    /// directly hit emission MIS-weighted, so light that next-event estimation already covers
    /// does not count for the guide). For a density p_α = α·p_guide + (1 − α)·p_bsdf and
    /// samples drawn from p_s, E_pα[(F/p_α)²] = E_ps[F² / (p_α·p_s)], so every candidate is
    /// judged on the same samples whatever strategy drew them (Müller et al. 2020's learned
    /// selection, here by direct second-moment estimates instead of gradient steps). The
    /// variance is multiplied by 1 for α = 0 and by 1 + `guided_cost` otherwise: a guide must
    /// pay for its own cost. Fixed during a pass, so every pass stays unbiased.
    pub fn selection(&self) -> Option<f32> {
        self.selection
    }

    /// Judges [`Self::selection`] on this update's samples with the freshly fitted mixture.
    fn judge_selection(&mut self, batch: &[TrainingSample], cost: f32) {
        let stride = batch.len().div_ceil(SELECTION_MAX_SAMPLES).max(1);
        let mut exact = self.mixture.clone();
        let mut seen = self.mixture.clone();
        // The guide as a vertex at `p` sees it (parallax-compensated where the region is).
        let pivot = self
            .pivot
            .map(Vec3::from_array)
            .filter(|_| self.mixture.has_parallax());
        let pdf_at = |m: &VmfMixture, seen: &mut VmfMixture, p: Vec3, w: Vec3| match pivot {
            Some(o) => {
                m.parallax_into(o - p, seen);
                seen.pdf(w)
            }
            None => m.pdf(w),
        };
        let (mut n, mut mean) = (0usize, 0.0f64);
        let mut second = [0.0f64; SELECTION_CANDIDATES.len()];
        for s in batch.iter().step_by(stride) {
            let st = &s.strategy;
            if !(st.bsdf_pdf > 0.0) || !st.bsdf_pdf.is_finite() || !(s.pdf > 0.0) {
                continue;
            }
            let f = st.bsdf_cos * st.radiance_mis;
            if !(f >= 0.0) || !f.is_finite() {
                continue;
            }
            n += 1;
            if f == 0.0 {
                continue;
            }
            // The guide exactly as the tracer will build it (cached bin or exact product).
            let (p, w) = (s.position, s.direction);
            let p_guide = match self.cached_product(st.normal) {
                Some(c) => pdf_at(&c.mixture, &mut seen, p, w),
                None => {
                    let (is_product, _) =
                        self.mixture
                            .product_into(st.normal, COSINE_KAPPA, PRUNE, &mut exact);
                    if is_product {
                        pdf_at(&exact, &mut seen, p, w)
                    } else {
                        pdf_at(&self.mixture, &mut seen, p, w)
                    }
                }
            };
            let (f, ps) = (f64::from(f), f64::from(s.pdf));
            mean += f / ps;
            for (m, &a) in second.iter_mut().zip(&SELECTION_CANDIDATES) {
                let a = f64::from(a);
                let p = a * f64::from(p_guide) + (1.0 - a) * f64::from(st.bsdf_pdf);
                *m += f * f / (p * ps);
            }
        }
        if n < SELECTION_MIN_SAMPLES {
            return;
        }
        let nf = n as f64;
        let mu2 = (mean / nf).powi(2);
        let mut best = (f64::INFINITY, 0.0f32);
        for (m, &a) in second.iter().zip(&SELECTION_CANDIDATES) {
            let variance = (m / nf - mu2).max(0.0);
            let c = if a > 0.0 { 1.0 + f64::from(cost) } else { 1.0 };
            let e = variance * c;
            if e.is_finite() && e < best.0 {
                best = (e, a);
            }
        }
        if best.0.is_finite() {
            self.selection = Some(best.1);
        }
    }

    /// The directional distribution of incident light (solid angle), for sampling and MIS.
    pub fn mixture(&self) -> &VmfMixture {
        &self.mixture
    }

    /// The EM statistics behind the mixture.
    pub fn statistics(&self) -> &VmfStatistics {
        &self.stats
    }

    /// Whether the mixture has learnt from at least one batch with nonzero weight (here or in
    /// an ancestor region); an untrained region holds its initial near-uniform mixture.
    pub fn is_trained(&self) -> bool {
        self.stats.updates() > 0
    }

    /// Estimate of ∫_{S²} L_i(ω) dω at this region: the mean of radiance / pdf over the samples
    /// it has seen, zeros included (an unbiased estimate for each sample, so the mean is one
    /// too for a spatially constant field; the parent's estimate enters a new child with a
    /// quarter of its count). Zero before any sample.
    pub fn incident_radiance_integral(&self) -> Vec3 {
        if self.radiance_count > 0.0 {
            let s = self.radiance_sum;
            let n = self.radiance_count;
            Vec3::new((s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32)
        } else {
            Vec3::ZERO
        }
    }

    /// Approximate incident radiance from direction `w` (unit): the integral times the
    /// mixture's density, `L_i(ω) ≈ (∫ L_i) · p(ω)` (exact when the mixture matches the
    /// luminance-weighted shape of L_i) — what an adjoint-driven roulette asks.
    pub fn incident_radiance(&self, w: Vec3) -> Vec3 {
        self.incident_radiance_integral() * self.mixture.pdf(w)
    }

    /// The efficiency-aware roulette's per-vertex factors here: (√(E[L_o²] / E[C]),
    /// √(V / E[C])), the root second moment and the root variance of the (albedo-normalised)
    /// radiance leaving a vertex towards the previous one, each over the root of the cost
    /// (vertices) of the path tree from it — Rath et al. 2022's M₂/C and V/C. V is the
    /// region's Var[L_o] until it has seen [`MIN_SPLITS`] splits, then the smaller of that and
    /// the mean variance of the splits' children (the variance at a vertex, which is what a
    /// split averages away; see [`GuidingField::add_splits`]). `None` below `min_samples`
    /// samples (inherited share included) or where no light left. Computed after each update
    /// and after [`GuidingField::add_splits`].
    #[inline]
    pub fn roulette_factors(&self, min_samples: f64) -> Option<(f32, f32)> {
        self.roulette.filter(|_| self.outgoing_count >= min_samples)
    }

    fn compute_roulette_factors(&self) -> Option<(f32, f32)> {
        let n = self.outgoing_count;
        if !(n > 0.0) || !(self.cost_sum > 0.0) {
            return None;
        }
        let (m1, m2, c) = (
            self.outgoing_sum / n,
            self.outgoing_sq / n,
            self.cost_sum / n,
        );
        let moment = (m2 / c).sqrt() as f32;
        // What a split averages away is the variance at the vertex it splits, not the spread
        // of the outgoing radiance over the region's vertices that m2 − m1² also holds: the
        // splits made here measure it directly (their children are independent given the
        // vertex), once there are enough of them; never above the region's variance.
        let mut spread = (m2 - m1 * m1).max(0.0);
        if self.split_count >= MIN_SPLITS {
            spread = spread.min(self.split_variance_sum / self.split_count);
        }
        let variance = (spread / c).sqrt() as f32;
        (moment > 0.0 && moment.is_finite()).then_some((moment, variance))
    }

    /// Samples routed to this leaf since it was created.
    pub fn samples_seen(&self) -> u64 {
        self.samples_seen
    }

    /// Depth in the tree (0 = root).
    pub fn depth(&self) -> u32 {
        self.depth
    }

    /// The leaf's box (min, max).
    pub fn bounds(&self) -> (Vec3, Vec3) {
        (Vec3::from_array(self.min), Vec3::from_array(self.max))
    }

    fn centre(&self) -> [f64; 3] {
        std::array::from_fn(|a| 0.5 * (f64::from(self.min[a]) + f64::from(self.max[a])))
    }

    fn add_positions(&mut self, positions: impl Iterator<Item = Vec3>) {
        let c = self.centre();
        for p in positions {
            self.position_count += 1.0;
            for a in 0..3 {
                let d = f64::from(p[a]) - c[a];
                self.position_sum[a] += d;
                self.position_sq[a] += d * d;
            }
        }
    }

    /// The split plane (axis, position): the positions' mean along their axis of largest
    /// variance, kept [`SPLIT_MARGIN`] inside the box. `None` without enough positions or
    /// spread.
    fn split_plane(&self) -> Option<(usize, f32)> {
        let n = self.position_count;
        if !(n >= MIN_SPLIT_SAMPLES) {
            return None;
        }
        let mut best: Option<(usize, f64, f64)> = None;
        for a in 0..3 {
            let extent = f64::from(self.max[a]) - f64::from(self.min[a]);
            let mean = self.position_sum[a] / n;
            let variance = self.position_sq[a] / n - mean * mean;
            let spread_needed = 1e-6 * extent;
            if !(extent > 0.0) || !(variance > spread_needed * spread_needed) {
                continue;
            }
            if best.is_none_or(|(_, v, _)| variance > v) {
                best = Some((a, variance, mean));
            }
        }
        let (axis, _, mean) = best?;
        let (lo, hi) = (self.min[axis], self.max[axis]);
        let margin = SPLIT_MARGIN * (hi - lo);
        let split = ((self.centre()[axis] + mean) as f32).clamp(lo + margin, hi - margin);
        (split > lo && split < hi && split.is_finite()).then_some((axis, split))
    }

    /// A child covering `min`..`max` at leaf node `node`: the parent's mixture, its statistics
    /// and radiance estimate with reduced confidence, no samples of its own yet.
    fn child(&self, min: [f32; 3], max: [f32; 3], node: usize) -> Region {
        let mut c = Region::new(min, max, self.depth + 1, node, self.mixture.clone());
        c.stats = self.stats.scaled(INHERITED_FIT);
        c.radiance_sum = self.radiance_sum.map(|s| s * INHERITED_RADIANCE);
        c.radiance_count = self.radiance_count * INHERITED_RADIANCE;
        c.outgoing_sum = self.outgoing_sum * INHERITED_RADIANCE;
        c.outgoing_sq = self.outgoing_sq * INHERITED_RADIANCE;
        c.cost_sum = self.cost_sum * INHERITED_RADIANCE;
        c.outgoing_count = self.outgoing_count * INHERITED_RADIANCE;
        c.split_variance_sum = self.split_variance_sum * INHERITED_RADIANCE;
        c.split_count = self.split_count * INHERITED_RADIANCE;
        c.roulette = c.compute_roulette_factors();
        c.selection = self.selection;
        c.product_bins = self.product_bins.clone();
        c.products = self.products.clone();
        c.pivot = self.pivot;
        c
    }

    /// Learns from this update's samples (all valid). With `parallax` (and `directional`),
    /// the region takes its pivot from its positions if it has none yet, and every sample's
    /// direction and source distance are re-expressed from the pivot: light from the point
    /// x + ω t (x the vertex, t the distance) arrives at the pivot o from the direction of
    /// x + ω t − o (Ruppert et al. 2020, §4).
    fn train(
        &mut self,
        batch: &[TrainingSample],
        fit: &FitParams,
        directional: bool,
        parallax: bool,
    ) {
        if batch.is_empty() {
            return;
        }
        self.samples_seen += batch.len() as u64;
        if directional && parallax && self.pivot.is_none() {
            self.pivot = self.position_mean();
        }
        let pivot = self
            .pivot
            .filter(|_| directional && parallax)
            .map(Vec3::from_array);
        let mut samples = Vec::with_capacity(if directional { batch.len() } else { 0 });
        let mut inv_distances = Vec::with_capacity(if pivot.is_some() { batch.len() } else { 0 });
        for s in batch {
            let Some(q) = s.radiance_over_pdf() else {
                continue;
            };
            for a in 0..3 {
                self.radiance_sum[a] += f64::from(q[a]);
            }
            self.radiance_count += 1.0;
            if s.cost >= 1.0 && s.outgoing >= 0.0 && s.outgoing.is_finite() {
                self.outgoing_sum += f64::from(s.outgoing);
                self.outgoing_sq += f64::from(s.outgoing).powi(2);
                self.cost_sum += f64::from(s.cost);
                self.outgoing_count += 1.0;
            }
            if directional {
                let mut dir = s.direction;
                if let Some(o) = pivot {
                    let d = s.inv_distance();
                    let (seen, d) = if d > 0.0 {
                        turned(dir.normalize_or_zero(), d, s.position - o)
                    } else {
                        (dir, 0.0)
                    };
                    dir = seen;
                    inv_distances.push(d);
                }
                samples.push(DirectionalSample {
                    dir,
                    weight: luminance(q),
                });
            }
        }
        if directional {
            let d = pivot.is_some().then_some(&inv_distances[..]);
            fit_step_with_distances(&mut self.mixture, &mut self.stats, &samples, d, fit);
        }
        self.roulette = self.compute_roulette_factors();
    }
}

/// Scratch memory of [`GuidingField::update_from`], kept by the learner between updates (not
/// part of the field: it is neither saved nor cloned with it).
#[derive(Debug, Default)]
pub struct UpdateBuffers {
    /// The update's samples grouped by leaf.
    sorted: Vec<TrainingSample>,
    /// The right-hand samples of a leaf being split.
    pending: Vec<TrainingSample>,
}

impl UpdateBuffers {
    /// Heap bytes held.
    pub fn memory_bytes(&self) -> usize {
        (self.sorted.capacity() + self.pending.capacity()) * std::mem::size_of::<TrainingSample>()
    }
}

/// The spatio-directional model of incident light: an adaptive kd-tree of [`Region`]s over the
/// scene's bounds. Read-only during a render pass ([`GuidingField::lookup`]), updated between
/// passes ([`GuidingField::update`]); serialisable for checkpoints.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GuidingField {
    params: FieldParams,
    min: [f32; 3],
    max: [f32; 3],
    nodes: Vec<Node>,
    regions: Vec<Region>,
    /// [`RegionView`] of every region (derived: rebuilt after every update and by
    /// [`GuidingField::rebuild_caches`]).
    #[serde(skip)]
    views: Vec<RegionView>,
    /// The tree as [`WideNode`]s for lookups (derived like `views`; empty: walk `nodes`).
    #[serde(skip)]
    wide: Vec<WideNode>,
    samples_total: u64,
    updates: u64,
}

impl GuidingField {
    /// An untrained field (one region) over the box `min`..`max` (the scene's bounds), which
    /// is enlarged by 0.1% of its largest extent plus a relative 1e-4 of its coordinates, so
    /// that surface points on the bounds and points offset from them lie inside. Swapped
    /// corners are reordered; non-finite bounds give the box [−1, 1]³ (points outside the box
    /// are still looked up, in the nearest leaf). Parameters out of range are clamped
    /// (components to [1, [`MAX_COMPONENTS`]], threshold to ≥ 1, depth to ≤ 48).
    pub fn new(min: Vec3, max: Vec3, params: FieldParams) -> Self {
        let params = FieldParams {
            components: params.components.clamp(1, MAX_COMPONENTS),
            split_threshold: params.split_threshold.max(1),
            max_depth: params.max_depth.min(DEPTH_LIMIT),
            ..params
        };
        let (mut lo, mut hi) = (min.min(max), min.max(max));
        if !(lo.is_finite() && hi.is_finite()) {
            (lo, hi) = (Vec3::splat(-1.0), Vec3::ONE);
        }
        let extent = (hi - lo).max_element();
        let magnitude = lo.abs().max(hi.abs()).max_element();
        let pad = 1e-3 * extent + 1e-4 * (1.0 + magnitude);
        let (plo, phi) = (lo - Vec3::splat(pad), hi + Vec3::splat(pad));
        if plo.is_finite() && phi.is_finite() {
            (lo, hi) = (plo, phi);
        }
        let mixture = VmfMixture::new_fibonacci(params.components, params.initial_kappa);
        let region = Region::new(lo.to_array(), hi.to_array(), 0, 0, mixture);
        GuidingField {
            params,
            min: lo.to_array(),
            max: hi.to_array(),
            nodes: vec![Node::leaf(0)],
            views: vec![RegionView::of(&region)],
            wide: vec![WideNode::leaf(0)],
            regions: vec![region],
            samples_total: 0,
            updates: 0,
        }
    }

    /// The parameters in use (after clamping).
    pub fn params(&self) -> &FieldParams {
        &self.params
    }

    /// The (enlarged) box the tree covers.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        (Vec3::from_array(self.min), Vec3::from_array(self.max))
    }

    /// The region containing `p`; points outside the bounds get the leaf they would fall into
    /// if the outermost leaves extended to infinity (i.e. the bounds are clamped). `None` only
    /// for a non-finite `p` (or a corrupt deserialised tree).
    #[inline]
    pub fn lookup(&self, p: Vec3) -> Option<&Region> {
        self.find_leaf(p).and_then(|r| self.regions.get(r))
    }

    /// [`Self::lookup`] for the path loop: the region's [`RegionView`] (one cache line for
    /// everything a vertex decides on) and the region (touched only for its products or
    /// mixture). `None` also for a field read from a checkpoint before
    /// [`Self::rebuild_caches`].
    #[inline]
    pub fn lookup_view(&self, p: Vec3) -> Option<(&RegionView, &Region)> {
        let r = self.find_leaf(p)?;
        Some((self.views.get(r)?, self.regions.get(r)?))
    }

    /// The leaf (region index) containing `p`, by the [`WideNode`] walk where it is built,
    /// else by [`Self::leaf_index`] (the same leaf). Only for reads between updates (the wide
    /// nodes are rebuilt at the end of every change to the tree).
    #[inline]
    fn find_leaf(&self, p: Vec3) -> Option<usize> {
        if self.wide.is_empty() {
            return self.leaf_index(p);
        }
        if !p.is_finite() {
            return None;
        }
        // Four coordinates, so an axis masked to two bits indexes without a bounds check.
        let q = p.extend(0.0).to_array();
        let mut i = 0usize;
        loop {
            let n = self.wide.get(i)?;
            let w = n.packed;
            let first = (w & WIDE_FIRST) as usize;
            if w & WIDE_LEAF != 0 {
                return (first < self.regions.len()).then_some(first);
            }
            // All three compares, independent of each other; then the node's picks the
            // child whose compare counts.
            let axis = |k: u32| ((w >> (25 + 2 * k)) & 3) as usize;
            let c0 = q[axis(0)] >= n.split[0];
            let c1 = q[axis(1)] >= n.split[1];
            let c2 = q[axis(2)] >= n.split[2];
            let next = first + 2 * usize::from(c0) + usize::from(if c0 { c2 } else { c1 });
            // Children always follow their parent; anything else is a corrupt tree.
            if next <= i {
                return None;
            }
            i = next;
        }
    }

    /// The leaf containing `p` by the binary walk over the nodes (the tree as stored; what
    /// an update routes its samples with while it changes the tree).
    #[inline]
    fn leaf_index(&self, p: Vec3) -> Option<usize> {
        if !p.is_finite() {
            return None;
        }
        // An array indexed by the axis (a load), not `Vec3`'s index (a branch per axis, which
        // mispredicts at every level: the guiding bench's lookup took 1.6× as long).
        let q = p.to_array();
        let mut i = 0usize;
        loop {
            let node = self.nodes.get(i)?;
            if node.axis >= LEAF {
                let r = node.index as usize;
                return (r < self.regions.len()).then_some(r);
            }
            let next = node.index as usize + usize::from(q[node.axis as usize] >= node.split);
            // Children always follow their parent; anything else is a corrupt tree.
            if next <= i {
                return None;
            }
            i = next;
        }
    }

    /// All regions (leaves), in creation order.
    pub fn regions(&self) -> &[Region] {
        &self.regions
    }

    /// Share of the samples of `parts` (every 8th of them) whose region guides (its learned
    /// selection is not 0).
    pub fn guided_fraction(&self, parts: &[&[TrainingSample]]) -> f64 {
        let (mut n, mut guided) = (0u64, 0u64);
        for s in parts.iter().flat_map(|p| p.iter()).step_by(8) {
            if let Some(r) = self.lookup(s.position) {
                n += 1;
                guided += u64::from(r.selection() != Some(0.0));
            }
        }
        if n == 0 {
            0.0
        } else {
            guided as f64 / n as f64
        }
    }

    /// Recomputes the regions' cached guide products and roulette factors (not stored in
    /// checkpoints) from their mixtures and moments, after deserialisation.
    pub fn rebuild_caches(&mut self) {
        self.regions.par_iter_mut().for_each(|r| {
            r.rebuild_products();
            r.roulette = r.compute_roulette_factors();
        });
        self.rebuild_views();
    }

    fn rebuild_views(&mut self) {
        self.views = self.regions.iter().map(RegionView::of).collect();
        self.wide = self.build_wide().unwrap_or_default();
    }

    /// The nodes as [`WideNode`]s, breadth first (a wide node's four grandchildren are
    /// consecutive, so the walk computes the next index). A node above the bottom level
    /// that is a leaf takes the split −∞ (every finite coordinate is ≥ it) and hands itself
    /// to both its slots below, so every path through a wide node that reaches it ends in it.
    /// `None` for a tree that is not well formed (the walk then uses the nodes, which guard
    /// themselves).
    fn build_wide(&self) -> Option<Vec<WideNode>> {
        let nodes = &self.nodes;
        let mut wide = vec![WideNode::leaf(0)];
        // (wide slot, node) pairs to fill, in order.
        let mut queue = std::collections::VecDeque::from([(0usize, 0usize)]);
        while let Some((slot, root)) = queue.pop_front() {
            let n = nodes.get(root)?;
            if n.axis >= LEAF {
                if n.index > WIDE_FIRST {
                    return None;
                }
                wide[slot] = WideNode::leaf(n.index);
                continue;
            }
            let first = u32::try_from(wide.len())
                .ok()
                .filter(|&f| f <= WIDE_FIRST)?;
            let mut node = WideNode {
                split: [f32::NEG_INFINITY; 3],
                packed: first,
            };
            // The tree's nodes at heap slots 0..3 of this step, then the four below them.
            let mut level = vec![root];
            let mut j = 0;
            for _ in 0..WIDE_LEVELS {
                let mut below = Vec::with_capacity(2 * level.len());
                for &k in &level {
                    let n = nodes.get(k)?;
                    if n.axis >= LEAF {
                        below.extend([k, k]);
                    } else {
                        let c = n.index as usize;
                        // Children follow their parent (as `leaf_index` requires).
                        if c <= k || c + 1 >= nodes.len() {
                            return None;
                        }
                        node.packed |= n.axis << (25 + 2 * j);
                        node.split[j] = n.split;
                        below.extend([c, c + 1]);
                    }
                    j += 1;
                }
                level = below;
            }
            wide[slot] = node;
            // A well-formed tree gives at most four wide nodes per node; more means nodes
            // that share children (a corrupt checkpoint), which could expand without bound.
            if wide.len() > 4 * nodes.len() + 4 {
                return None;
            }
            for k in level {
                queue.push_back((wide.len(), k));
                wide.push(WideNode::leaf(0));
            }
        }
        Some(wide)
    }

    /// Learns from one batch of samples (see [`GuidingField::update_from`]).
    pub fn update(&mut self, samples: &[TrainingSample]) {
        self.update_from(&[samples], &mut UpdateBuffers::default());
    }

    /// Learns from the training samples of `parts`, taken in order (a pass's rows). Routes
    /// valid samples (see [`TrainingSample::radiance_over_pdf`]; others are ignored) to their
    /// leaves, splits leaves past the threshold (repeatedly, so a first large batch builds a
    /// deep tree at once), then fits every leaf that received samples with [`fit_step`] on
    /// weights luminance(radiance) / pdf, leaves in parallel. Deterministic for given samples
    /// in a given order, however they are cut into parts (see the module docs).
    ///
    /// Each leaf's samples are laid out contiguously in `buffers` (a counting sort by leaf
    /// that keeps the samples' order), so the per-leaf work reads memory in order and no
    /// per-leaf vectors are allocated; the buffers are kept by the caller between updates, so
    /// a pass's hundreds of megabytes are not allocated (and page-faulted in) again each time.
    pub fn update_from(&mut self, parts: &[&[TrainingSample]], buffers: &mut UpdateBuffers) {
        // The leaf of every sample, found in parallel (the tree is read-only here).
        let leaves: Vec<u32> = parts
            .par_iter()
            .flat_map_iter(|part| {
                part.iter().map(|s| match s.radiance_over_pdf() {
                    Some(_) => self.leaf_index(s.position).map_or(u32::MAX, |r| r as u32),
                    None => u32::MAX,
                })
            })
            .collect();
        let mut ranges = vec![(0usize, 0usize); self.regions.len()];
        for &r in &leaves {
            if let Some(n) = ranges.get_mut(r as usize) {
                n.1 += 1;
            }
        }
        let mut accepted = 0usize;
        for range in &mut ranges {
            let n = range.1;
            *range = (accepted, accepted);
            accepted += n;
        }
        if accepted == 0 {
            return;
        }
        let sorted = &mut buffers.sorted;
        sorted.clear();
        sorted.resize(accepted, TrainingSample::default());
        for (s, &r) in parts.iter().flat_map(|p| p.iter()).zip(&leaves) {
            if let Some(range) = ranges.get_mut(r as usize) {
                sorted[range.1] = *s;
                range.1 += 1;
            }
        }
        drop(leaves);
        self.regions
            .par_iter_mut()
            .zip(ranges.par_iter())
            .for_each(|(region, &(a, b))| {
                region.add_positions(sorted[a..b].iter().map(|s| s.position));
            });
        let mut r = 0;
        while r < ranges.len() {
            while self.should_split(r, ranges[r].1 - ranges[r].0)
                && self.split(r, &mut ranges, sorted, &mut buffers.pending)
            {}
            r += 1;
        }
        let fit = self.params.fit;
        let (learn, cost) = (self.params.learn_selection, self.params.guided_cost);
        let (directional, parallax) = (self.params.directional, self.params.parallax);
        let sorted = &buffers.sorted;
        self.regions
            .par_iter_mut()
            .zip(ranges.par_iter())
            .for_each(|(region, &(a, b))| {
                let batch = &sorted[a..b];
                region.train(batch, &fit, directional, parallax);
                if directional && region.is_trained() && !batch.is_empty() {
                    region.cache_products(batch);
                    if learn {
                        region.judge_selection(batch, cost);
                    }
                }
            });
        self.samples_total += accepted as u64;
        self.updates += 1;
        self.rebuild_views();
    }

    /// Learns from the splits of a pass (taken in order), after [`Self::update_from`] on its
    /// training samples: each split's children's variance goes to the leaf it was made in,
    /// and the leaves' roulette factors are recomputed (see [`Region::roulette_factors`]).
    pub fn add_splits(&mut self, parts: &[&[SplitSample]]) {
        if parts.iter().all(|p| p.is_empty()) {
            return;
        }
        let mut touched = vec![false; self.regions.len()];
        for s in parts.iter().flat_map(|p| p.iter()) {
            if !(s.variance >= 0.0) || !s.variance.is_finite() {
                continue;
            }
            let Some(r) = self.leaf_index(s.position) else {
                continue;
            };
            let region = &mut self.regions[r];
            region.split_variance_sum += f64::from(s.variance);
            region.split_count += 1.0;
            touched[r] = true;
        }
        if !touched.contains(&true) {
            return;
        }
        for (region, _) in self.regions.iter_mut().zip(&touched).filter(|(_, t)| **t) {
            region.roulette = region.compute_roulette_factors();
        }
        self.rebuild_views();
    }

    fn should_split(&self, r: usize, new_samples: usize) -> bool {
        let region = &self.regions[r];
        region.depth < self.params.max_depth
            && region.samples_seen + new_samples as u64 > self.params.split_threshold as u64
            && region.split_plane().is_some()
    }

    /// Splits leaf region `r` in two (the left child keeps index `r`, the right one is
    /// appended) and divides its pending samples `sorted[ranges[r]]` between them, in place
    /// and in order (left ones first; `pending` is scratch). `false` if it cannot.
    fn split(
        &mut self,
        r: usize,
        ranges: &mut Vec<(usize, usize)>,
        sorted: &mut [TrainingSample],
        pending: &mut Vec<TrainingSample>,
    ) -> bool {
        let parent = &self.regions[r];
        let Some((axis, split)) = parent.split_plane() else {
            return false;
        };
        let node = parent.node as usize;
        let (left_node, right_region) = (self.nodes.len(), self.regions.len());
        if node >= self.nodes.len()
            || left_node + 1 > u32::MAX as usize
            || right_region >= u32::MAX as usize
        {
            return false;
        }
        let (mut left_max, mut right_min) = (parent.max, parent.min);
        left_max[axis] = split;
        right_min[axis] = split;
        let mut left = parent.child(parent.min, left_max, left_node);
        let mut right = parent.child(right_min, parent.max, left_node + 1);

        // A stable partition (the same comparison as `leaf_index`): left samples move down
        // in place, right ones wait in `pending` and follow them.
        let (a, b) = ranges[r];
        pending.clear();
        let mut m = a;
        for i in a..b {
            let s = sorted[i];
            if s.position[axis] < split {
                sorted[m] = s;
                m += 1;
            } else {
                pending.push(s);
            }
        }
        sorted[m..b].copy_from_slice(pending);
        left.add_positions(sorted[a..m].iter().map(|s| s.position));
        right.add_positions(sorted[m..b].iter().map(|s| s.position));
        if self.params.parallax && self.params.directional {
            left.take_own_pivot();
            right.take_own_pivot();
        }

        self.nodes[node] = Node {
            axis: axis as u32,
            split,
            index: left_node as u32,
        };
        self.nodes.push(Node::leaf(r));
        self.nodes.push(Node::leaf(right_region));
        self.regions[r] = left;
        self.regions.push(right);
        ranges[r] = (a, m);
        ranges.push((m, b));
        true
    }

    /// Nodes in the tree (inner and leaves).
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Leaves (regions) in the tree.
    pub fn leaf_count(&self) -> usize {
        self.regions.len()
    }

    /// Heap and inline memory of the field, in bytes (cached guide products included).
    pub fn memory_bytes(&self) -> usize {
        std::mem::size_of::<Self>()
            + self.nodes.capacity() * std::mem::size_of::<Node>()
            + self.regions.capacity() * std::mem::size_of::<Region>()
            + self.views.capacity() * std::mem::size_of::<RegionView>()
            + self.wide.capacity() * std::mem::size_of::<WideNode>()
            + self
                .regions
                .iter()
                .map(|r| {
                    r.products.capacity() * std::mem::size_of::<CachedProduct>()
                        + r.product_bins.capacity() * std::mem::size_of::<u16>()
                })
                .sum::<usize>()
    }

    /// Valid samples the field has learnt from, over all updates.
    pub fn samples_total(&self) -> u64 {
        self.samples_total
    }

    /// Updates that had at least one valid sample.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// A human-readable summary: the tree's shape, what the regions learned and how often
    /// they guide (for `lodestar info --checkpoint`).
    pub fn report(&self) -> String {
        let n = self.regions.len();
        let trained = self.regions.iter().filter(|r| r.is_trained()).count();
        let depths: Vec<u32> = self.regions.iter().map(|r| r.depth).collect();
        let max_depth = depths.iter().copied().max().unwrap_or(0);
        let mean_depth = depths.iter().map(|&d| f64::from(d)).sum::<f64>() / n.max(1) as f64;
        let seen: Vec<u64> = self.regions.iter().map(|r| r.samples_seen).collect();
        let max_seen = seen.iter().copied().max().unwrap_or(0);
        let median_seen = {
            let mut s = seen.clone();
            s.sort_unstable();
            s.get(s.len() / 2).copied().unwrap_or(0)
        };
        // Learned selection probabilities: not judged, then each candidate.
        let mut selection = vec![0usize; SELECTION_CANDIDATES.len() + 1];
        for r in &self.regions {
            match r.selection {
                None => selection[0] += 1,
                Some(a) => {
                    let k = SELECTION_CANDIDATES
                        .iter()
                        .position(|&c| c == a)
                        .unwrap_or(0);
                    selection[k + 1] += 1;
                }
            }
        }
        let bins: usize = self.regions.iter().map(|r| r.product_bins.len()).sum();
        let mut s = format!(
            "regions      {n} ({trained} trained), {} nodes, depth mean {mean_depth:.1} max {max_depth}\n",
            self.nodes.len()
        );
        s += &format!(
            "samples      {} over {} updates; per region median {median_seen}, max {max_seen}\n",
            self.samples_total, self.updates
        );
        s += &format!("selection α  not judged {}", selection[0]);
        for (a, c) in SELECTION_CANDIDATES.iter().zip(&selection[1..]) {
            s += &format!(", {a}: {c}");
        }
        s += " regions\n";
        let pivots = self.regions.iter().filter(|r| r.pivot.is_some()).count();
        if pivots > 0 {
            // The source distances the lobes learnt (weight over 1%; 0 = infinitely far).
            let mut distances: Vec<f32> = self
                .regions
                .iter()
                .filter(|r| r.pivot.is_some())
                .flat_map(|r| {
                    let m = &r.mixture;
                    (0..m.len())
                        .filter(|&j| m.lobe(j).is_some_and(|l| l.weight > 0.01))
                        .map(|j| m.inv_distance(j))
                        .filter(|&d| d > 0.0)
                        .map(|d| 1.0 / d)
                        .collect::<Vec<_>>()
                })
                .collect();
            distances.sort_unstable_by(f32::total_cmp);
            let median = distances
                .get(distances.len() / 2)
                .copied()
                .unwrap_or(f32::INFINITY);
            s += &format!(
                "parallax     {pivots} regions with a pivot; lobes' source distance median {median:.3} \
                 ({} lobes at a finite distance)\n",
                distances.len()
            );
        }
        s += &format!(
            "cached       {bins} guide products ({:.1} per region)\nmemory       {:.2} MiB\n",
            bins as f64 / n.max(1) as f64,
            self.memory_bytes() as f64 / (1024.0 * 1024.0)
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guiding::samples::StrategyRecord;
    use crate::sampling::rng::{mix64, to_unit_f32};
    use crate::sampling::warp::{UNIFORM_SPHERE_PDF, square_to_uniform_sphere};
    use glam::Vec2;

    fn uniform(seed: u64, i: u64, d: u64) -> f32 {
        to_unit_f32(mix64(
            mix64(seed ^ 0x2545_f491_4f6c_dd1d) ^ (i.wrapping_mul(0x9e37_79b9_7f4a_7c15) + d),
        ))
    }

    /// Sample `i` of a unit box lit through a cone (cos > `cos_max`) around `light(p)` with
    /// radiance `l0`; directions uniform over the sphere.
    fn synthetic(
        seed: u64,
        i: u64,
        cos_max: f32,
        l0: Vec3,
        light: impl Fn(Vec3) -> Vec3,
    ) -> TrainingSample {
        let position = Vec3::new(
            uniform(seed, i, 0),
            uniform(seed, i, 1),
            uniform(seed, i, 2),
        );
        let direction =
            square_to_uniform_sphere(Vec2::new(uniform(seed, i, 3), uniform(seed, i, 4)));
        let lit = direction.dot(light(position)) > cos_max;
        TrainingSample {
            position,
            direction,
            radiance: if lit { l0 } else { Vec3::ZERO },
            pdf: UNIFORM_SPHERE_PDF,
            ..Default::default()
        }
    }

    /// Left half (x < 0.5) lit from +x, right half from −y.
    fn two_halves(p: Vec3) -> Vec3 {
        if p.x < 0.5 { Vec3::X } else { -Vec3::Y }
    }

    fn batch(
        seed: u64,
        from: u64,
        n: u64,
        light: impl Fn(Vec3) -> Vec3 + Copy,
    ) -> Vec<TrainingSample> {
        (from..from + n)
            .map(|i| synthetic(seed, i, 0.9, Vec3::new(1.0, 0.8, 0.6), light))
            .collect()
    }

    fn small_params(threshold: usize) -> FieldParams {
        FieldParams {
            split_threshold: threshold,
            ..FieldParams::default()
        }
    }

    fn trained_two_halves() -> GuidingField {
        let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(1000));
        for b in 0..8 {
            field.update(&batch(1, b * 8000, 8000, two_halves));
        }
        field
    }

    /// The left and right halves learn their own light: at points well inside each half
    /// (|x − 0.5| ≥ 0.2, so no leaf there straddles the boundary) the density towards the
    /// true light is more than 8× uniform (the cone's own density is 20× uniform), and more
    /// than 10× the density towards the other half's light.
    #[test]
    fn field_learns_position_dependent_light() {
        let field = trained_two_halves();
        assert!(field.leaf_count() >= 16, "{} leaves", field.leaf_count());
        assert_eq!(field.node_count(), 2 * field.leaf_count() - 1);
        assert_eq!(field.samples_total(), 64_000);
        let (mut worst, mut worst_ratio) = (f32::MAX, f32::MAX);
        for (x, light, other) in [
            (0.1, Vec3::X, -Vec3::Y),
            (0.3, Vec3::X, -Vec3::Y),
            (0.7, -Vec3::Y, Vec3::X),
            (0.9, -Vec3::Y, Vec3::X),
        ] {
            for (y, z) in [(0.1, 0.1), (0.5, 0.5), (0.9, 0.2), (0.2, 0.8)] {
                let region = field.lookup(Vec3::new(x, y, z)).expect("inside");
                assert!(region.is_trained());
                let m = region.mixture();
                let (p_light, p_other) = (m.pdf(light), m.pdf(other));
                assert!(
                    p_light > 8.0 * UNIFORM_SPHERE_PDF && p_light > 10.0 * p_other,
                    "at ({x}, {y}, {z}): towards the light {p_light}, elsewhere {p_other}"
                );
                worst = worst.min(p_light / UNIFORM_SPHERE_PDF);
                worst_ratio = worst_ratio.min(p_light / p_other);
            }
        }
        println!(
            "{} leaves, worst peak {worst:.1}× uniform, worst contrast {worst_ratio:.3e}",
            field.leaf_count()
        );
    }

    #[test]
    fn field_update_is_deterministic_across_thread_counts() {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("thread pool");
            pool.install(|| {
                let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(500));
                for b in 0..3 {
                    field.update(&batch(2, b * 4000, 4000, two_halves));
                }
                let json = serde_json::to_string(&field).expect("serialise");
                (field, json)
            })
        };
        let ((field, a), (_, b), (_, c)) = (run(1), run(1), run(3));
        assert!(field.leaf_count() > 8);
        assert_eq!(a, b);
        assert_eq!(a, c);
        // The state loads back. serde_json (without its `float_roundtrip` feature) may parse
        // an f64 statistic one ulp off, so the reloaded field is compared by what it answers;
        // the f32 parameters of the tree and mixtures load exactly.
        let back: GuidingField = serde_json::from_str(&a).expect("deserialise");
        assert_eq!(field.leaf_count(), back.leaf_count());
        for i in 0..200 {
            let p = Vec3::new(uniform(13, i, 0), uniform(13, i, 1), uniform(13, i, 2));
            let w = square_to_uniform_sphere(Vec2::new(uniform(13, i, 3), uniform(13, i, 4)));
            let (r, q) = (
                field.lookup(p).expect("inside"),
                back.lookup(p).expect("inside"),
            );
            assert_eq!(r.bounds(), q.bounds());
            assert_eq!(r.mixture().pdf(w), q.mixture().pdf(w));
            let (e, f) = (
                r.incident_radiance_integral(),
                q.incident_radiance_integral(),
            );
            assert!(
                (e - f).abs().max_element() <= 1e-6 * e.max_element(),
                "{e} {f}"
            );
        }
    }

    /// An update from a pass's samples cut into rows (of uneven sizes, some empty), with
    /// scratch buffers reused from update to update, learns exactly what one slice of them
    /// teaches with fresh buffers.
    #[test]
    fn update_from_parts_equals_update_from_one_slice() {
        let mut whole = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(500));
        let mut parts = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(500));
        let mut buffers = UpdateBuffers::default();
        for b in 0..3 {
            let samples = batch(4, b * 6000, 6000, two_halves);
            whole.update(&samples);
            let mut rows: Vec<&[TrainingSample]> = Vec::new();
            let mut rest = &samples[..];
            for k in 0.. {
                let n = (k * 37 % 501).min(rest.len());
                let (row, tail) = rest.split_at(n);
                rows.push(row);
                rest = tail;
                if rest.is_empty() {
                    break;
                }
            }
            parts.update_from(&rows, &mut buffers);
        }
        assert!(whole.leaf_count() > 8, "{} leaves", whole.leaf_count());
        assert!(buffers.memory_bytes() >= 6000 * std::mem::size_of::<TrainingSample>());
        assert_eq!(
            serde_json::to_string(&whole).expect("serialise"),
            serde_json::to_string(&parts).expect("serialise")
        );
    }

    #[test]
    fn zero_radiance_gives_zero_and_no_nan() {
        let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(300));
        for b in 0..3 {
            let dark: Vec<TrainingSample> = batch(3, b * 2000, 2000, two_halves)
                .into_iter()
                .map(|s| TrainingSample {
                    radiance: Vec3::ZERO,
                    ..s
                })
                .collect();
            field.update(&dark);
        }
        assert!(field.leaf_count() > 1);
        let start = VmfMixture::new_fibonacci(16, 5.0);
        for region in field.regions() {
            assert!(!region.is_trained());
            assert_eq!(region.incident_radiance_integral(), Vec3::ZERO);
            assert_eq!(region.incident_radiance(Vec3::X), Vec3::ZERO);
            for (a, b) in region.mixture().lobes().zip(start.lobes()) {
                assert_eq!(a, b);
            }
        }
    }

    /// Radiance L0 from a cone of half-angle 60° (Ω = π) everywhere, directions uniform over
    /// the sphere: ∫ L_i dω = L0 π. With 40 000 samples in one region the estimate's standard
    /// deviation is √(0.75 / (0.25 · 40 000)) ≈ 0.9%: tolerance 3%. Split into leaves of
    /// 2 000–4 000 samples (σ ≈ 4–5% each), every leaf is within 20% and their mean within 4%.
    #[test]
    fn incident_radiance_integral_matches_analytic_value() {
        let l0 = Vec3::new(2.0, 1.0, 0.5);
        let expected = l0 * std::f32::consts::PI;
        let cone = |seed: u64, n: u64, b: u64| -> Vec<TrainingSample> {
            (b * n..(b + 1) * n)
                .map(|i| synthetic(seed, i, 0.5, l0, |_| Vec3::Z))
                .collect()
        };
        let relative = |v: Vec3| ((v - expected) / expected).abs().max_element();

        let mut single = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(usize::MAX));
        for b in 0..4 {
            single.update(&cone(4, 10_000, b));
        }
        assert_eq!(single.leaf_count(), 1);
        let region = single.lookup(Vec3::splat(0.5)).expect("inside");
        let estimate = region.incident_radiance_integral();
        println!("one region: {:.4}", relative(estimate));
        assert!(relative(estimate) < 0.03, "{estimate} vs {expected}");
        // The directional part: much more light from the cone's axis than from behind.
        assert!(region.incident_radiance(Vec3::Z).x > 10.0 * region.incident_radiance(-Vec3::Z).x);

        let mut split = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(4000));
        for b in 0..8 {
            split.update(&cone(5, 8000, b));
        }
        assert!(split.leaf_count() >= 8, "{}", split.leaf_count());
        let mut mean = Vec3::ZERO;
        for r in split.regions() {
            let e = r.incident_radiance_integral();
            assert!(relative(e) < 0.2, "leaf {e} vs {expected}");
            mean += e;
        }
        mean /= split.leaf_count() as f32;
        let worst = split
            .regions()
            .iter()
            .map(|r| relative(r.incident_radiance_integral()))
            .fold(0.0, f32::max);
        println!(
            "{} leaves: worst {worst:.4}, mean {:.4}",
            split.leaf_count(),
            relative(mean)
        );
        assert!(relative(mean) < 0.04, "mean {mean} vs {expected}");
    }

    /// The wide walk of lookups finds the leaf of the binary walk over the stored nodes,
    /// everywhere: in unbalanced trees (samples crowded into a corner and onto a wall, so
    /// leaves sit at every depth and wide nodes end in leaves at every level), outside the
    /// bounds, and on the split planes themselves (where `>=` decides).
    #[test]
    fn wide_walk_finds_the_leaf_of_the_binary_walk() {
        let crowded = |seed: u64| {
            let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(300));
            for b in 0..4 {
                let samples: Vec<_> = batch(seed, b * 6000, 6000, two_halves)
                    .into_iter()
                    .enumerate()
                    .map(|(i, s)| {
                        let mut p = s.position.powf(3.0);
                        if i % 3 == 0 {
                            p.z = 0.3;
                        }
                        TrainingSample { position: p, ..s }
                    })
                    .collect();
                field.update(&samples);
            }
            field
        };
        for (field, uneven) in [
            (crowded(11), true),
            (crowded(12), true),
            (trained_two_halves(), false),
        ] {
            assert!(field.leaf_count() > 20, "{}", field.leaf_count());
            assert!(!field.wide.is_empty());
            let depths: Vec<u32> = field.regions.iter().map(|r| r.depth()).collect();
            let residue = |p| depths.iter().any(|&d| d as usize % WIDE_LEVELS == p);
            assert!(!uneven || (0..WIDE_LEVELS).all(residue), "{depths:?}");
            let mut points: Vec<Vec3> = (0..20_000)
                .map(|i| {
                    let u = Vec3::new(uniform(13, i, 0), uniform(13, i, 1), uniform(13, i, 2));
                    if i % 2 == 0 {
                        u.powf(3.0)
                    } else {
                        u * 1.4 - Vec3::splat(0.2)
                    }
                })
                .collect();
            for (k, n) in field
                .nodes
                .iter()
                .enumerate()
                .filter(|(_, n)| n.axis < LEAF)
            {
                let mut p = points[k];
                p[n.axis as usize] = n.split;
                points.push(p);
            }
            for p in points {
                assert_eq!(field.find_leaf(p), field.leaf_index(p), "{p}");
            }
            assert_eq!(field.find_leaf(Vec3::NAN), None);
        }
        // A corrupt tree whose nodes share children (node k's are k + 1 and k + 2: 2^40 paths)
        // is not expanded; lookups fall back to the guarded binary walk.
        let mut field = trained_two_halves();
        let n = 42;
        field.nodes = (0..n)
            .map(|k| match k {
                k if k + 2 < n => Node {
                    axis: (k % 3) as u32,
                    split: 0.5,
                    index: k as u32 + 1,
                },
                k => Node::leaf(k + 2 - n),
            })
            .collect();
        field.rebuild_views();
        assert!(field.wide.is_empty());
        for i in 0..100 {
            let p = Vec3::new(uniform(14, i, 0), uniform(14, i, 1), uniform(14, i, 2));
            assert!(field.lookup(p).is_some());
            assert_eq!(field.find_leaf(p), field.leaf_index(p));
        }
    }

    #[test]
    fn lookup_clamps_and_rejects_nan() {
        let field = trained_two_halves();
        let (lo, hi) = field.bounds();
        assert!(lo.cmplt(Vec3::ZERO).all() && hi.cmpgt(Vec3::ONE).all());
        assert!(field.lookup(Vec3::splat(-100.0)).is_some());
        assert!(field.lookup(Vec3::splat(1e30)).is_some());
        assert!(field.lookup(Vec3::new(f32::NAN, 0.5, 0.5)).is_none());
        assert!(field.lookup(Vec3::splat(f32::INFINITY)).is_none());
        // A point's region contains it.
        for i in 0..200 {
            let p = Vec3::new(uniform(6, i, 0), uniform(6, i, 1), uniform(6, i, 2));
            let (a, b) = field.lookup(p).expect("inside").bounds();
            assert!(p.cmpge(a).all() && p.cmple(b).all(), "{p} outside {a}..{b}");
        }
        assert!(field.memory_bytes() >= field.leaf_count() * std::mem::size_of::<Region>());
    }

    /// A tiny threshold and degenerate positions cannot grow the tree without bound.
    #[test]
    fn tree_growth_is_bounded() {
        let params = FieldParams {
            split_threshold: 1,
            max_depth: 6,
            ..FieldParams::default()
        };
        let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, params);
        field.update(&batch(7, 0, 5000, two_halves));
        assert!(field.leaf_count() <= 64, "{}", field.leaf_count());
        assert!(field.regions().iter().all(|r| r.depth() <= 6));

        // Every sample at one point: no spread, no split.
        let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(10));
        let same: Vec<_> = batch(8, 0, 2000, two_halves)
            .into_iter()
            .map(|s| TrainingSample {
                position: Vec3::splat(0.25),
                ..s
            })
            .collect();
        field.update(&same);
        assert_eq!(field.leaf_count(), 1);

        // Invalid samples are ignored; bad bounds fall back to a cube.
        let mut field = GuidingField::new(Vec3::NAN, Vec3::ONE, small_params(10));
        let bad = TrainingSample {
            pdf: 0.0,
            ..batch(9, 0, 1, two_halves)[0]
        };
        field.update(&[bad; 100]);
        assert_eq!((field.samples_total(), field.updates()), (0, 0));
        assert!(field.bounds().0.is_finite() && field.bounds().1.is_finite());
    }

    /// Samples of a diffuse (albedo 1) vertex facing +z, directions uniform over the upper
    /// hemisphere, incident radiance `light(direction)` (no direct emission to MIS-weight).
    fn hemisphere_batch(
        seed: u64,
        start: u64,
        n: u64,
        light: impl Fn(Vec3) -> f32,
    ) -> Vec<TrainingSample> {
        (start..start + n)
            .map(|i| {
                let d =
                    square_to_uniform_sphere(Vec2::new(uniform(seed, i, 3), uniform(seed, i, 4)));
                let d = Vec3::new(d.x, d.y, d.z.abs());
                let l = light(d);
                TrainingSample {
                    position: Vec3::new(
                        uniform(seed, i, 0),
                        uniform(seed, i, 1),
                        uniform(seed, i, 2),
                    ),
                    direction: d,
                    radiance: Vec3::splat(l),
                    pdf: 2.0 * UNIFORM_SPHERE_PDF,
                    strategy: StrategyRecord {
                        normal: Vec3::Z,
                        bsdf_cos: d.z * std::f32::consts::FRAC_1_PI,
                        bsdf_pdf: d.z * std::f32::consts::FRAC_1_PI,
                        radiance_mis: l,
                    },
                    ..Default::default()
                }
            })
            .collect()
    }

    fn learned_selection(light: impl Fn(Vec3) -> f32 + Copy) -> Option<f32> {
        let params = FieldParams {
            learn_selection: true,
            ..small_params(1_000_000)
        };
        let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, params);
        for b in 0..6 {
            field.update(&hemisphere_batch(21, b * 4000, 4000, light));
        }
        assert_eq!(field.leaf_count(), 1);
        field.regions()[0].selection()
    }

    /// The learned selection turns the guide on where light arrives from a narrow cone (BSDF
    /// sampling rarely finds it) and off where the incident light is uniform (cosine sampling
    /// is then exact, so any guide share only adds variance and cost).
    #[test]
    fn learned_selection_guides_only_where_it_pays() {
        let cone = learned_selection(|d| if d.z > 0.97 { 50.0 } else { 0.0 });
        assert!(cone.is_some_and(|a| a >= 0.5), "cone: {cone:?}");
        let uniform_light = learned_selection(|_| 1.0);
        assert_eq!(uniform_light, Some(0.0));
        // Off by default: no region judges its selection.
        let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(1_000_000));
        field.update(&hemisphere_batch(21, 0, 4000, |_| 1.0));
        assert_eq!(field.regions()[0].selection(), None);
    }

    /// Normal bins: every unit vector lands in a bin whose centre is within the bin's size.
    #[test]
    fn normal_bins_cover_the_sphere() {
        let mut worst = 1.0f32;
        for i in 0..20_000u64 {
            let n = square_to_uniform_sphere(Vec2::new(uniform(5, i, 0), uniform(5, i, 1)));
            let b = normal_bin(n).unwrap();
            assert!(u32::from(b) < NORMAL_BINS * NORMAL_BINS);
            worst = worst.min(bin_normal(b).dot(n));
        }
        // 16 × 16 octahedral bins: each within 15 degrees of its centre (the measured worst
        // case is 14.7°, at the fold of the octahedron).
        assert!(worst > 15f32.to_radians().cos(), "worst cos {worst}");
        for axis in [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::X, -Vec3::Y, -Vec3::Z] {
            assert!(bin_normal(normal_bin(axis).unwrap()).dot(axis) > 0.99);
        }
        assert_eq!(normal_bin(Vec3::ZERO), None);
        assert_eq!(normal_bin(Vec3::NAN), None);
    }

    /// The cached products are the product for the bin's centre, survive a checkpoint round
    /// trip (rebuilt from the mixture), and answer for normals in that bin.
    #[test]
    fn cached_products_match_the_bin_product_and_survive_serialisation() {
        let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(1_000_000));
        for b in 0..3 {
            field.update(&hemisphere_batch(3, b * 4000, 4000, |d| {
                if d.x > 0.8 { 5.0 } else { 0.1 }
            }));
        }
        let region = &field.regions()[0];
        let c = region
            .cached_product(Vec3::Z)
            .expect("the samples' bin is cached");
        let mut exact = VmfMixture::uniform();
        let (is_product, integral) = region.mixture().product_into(
            bin_normal(normal_bin(Vec3::Z).unwrap()),
            COSINE_KAPPA,
            PRUNE,
            &mut exact,
        );
        assert_eq!((c.is_product, c.integral), (is_product, integral));
        let w = Vec3::new(0.6, 0.0, 0.8);
        assert_eq!(c.mixture.pdf(w), exact.pdf(w));
        assert!(region.cached_product(-Vec3::Z).is_none());
        let json = serde_json::to_string(&field).unwrap();
        let mut back: GuidingField = serde_json::from_str(&json).unwrap();
        assert!(back.regions()[0].cached_product(Vec3::Z).is_none());
        let report = back.report();
        assert!(report.contains("regions      1 (1 trained)"), "{report}");
        assert!(report.contains("not judged 1, 0: 0"), "{report}");
        assert!(report.contains("cached       1 guide products"), "{report}");
        back.rebuild_caches();
        assert_eq!(
            back.regions()[0]
                .cached_product(Vec3::Z)
                .unwrap()
                .mixture
                .pdf(w),
            exact.pdf(w)
        );
    }

    /// What a vertex reads through [`GuidingField::lookup_view`] is its region's own state,
    /// after every update and after a checkpoint is read back (none before the caches are
    /// rebuilt, so a stale view is never read).
    #[test]
    fn region_views_mirror_their_regions() {
        let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, small_params(3000));
        let check = |field: &GuidingField| {
            let mut products = 0;
            for i in 0..400u64 {
                let p = Vec3::new(uniform(9, i, 0), uniform(9, i, 1), uniform(9, i, 2));
                // Half the normals are the samples' own (+Z, cached), half anywhere.
                let n = if i % 2 == 0 {
                    Vec3::Z
                } else {
                    square_to_uniform_sphere(Vec2::new(uniform(9, i, 3), uniform(9, i, 4)))
                };
                let (view, region) = field.lookup_view(p).expect("inside");
                assert!(std::ptr::eq(region, field.lookup(p).unwrap()));
                assert_eq!(view.is_trained(), region.is_trained());
                assert_eq!(view.selection(), region.selection());
                assert_eq!(view.samples_seen(), region.samples_seen());
                assert_eq!(
                    view.incident_radiance_integral(),
                    region.incident_radiance_integral()
                );
                for m in [0.0, 10.0, 1e9] {
                    assert_eq!(view.roulette_factors(m), region.roulette_factors(m));
                }
                let by_view = view.product_slot(n).and_then(|s| region.product(s));
                let direct = region.cached_product(n);
                assert_eq!(by_view.is_some(), direct.is_some());
                if let (Some(a), Some(b)) = (by_view, direct) {
                    assert!(std::ptr::eq(a, b));
                    products += 1;
                }
            }
            products
        };
        for b in 0..4 {
            field.update(&hemisphere_batch(5, b * 4000, 4000, |d| {
                if d.x > 0.8 { 5.0 } else { 0.1 }
            }));
            check(&field);
        }
        assert!(field.leaf_count() > 1);
        let json = serde_json::to_string(&field).unwrap();
        let mut back: GuidingField = serde_json::from_str(&json).unwrap();
        assert!(back.lookup_view(Vec3::splat(0.5)).is_none());
        back.rebuild_caches();
        assert!(check(&back) > 0, "no lookup found a cached product");
    }

    /// A region's roulette factors are √(E[x²]/E[c]) and √(Var x/E[c]) of its samples'
    /// outgoing values x and costs c, also with the mixtures left unfitted; none below the
    /// sample minimum, and samples without a recorded cost do not count.
    #[test]
    fn roulette_factors_are_moments_over_cost() {
        let params = FieldParams {
            directional: false,
            split_threshold: 1_000_000,
            ..FieldParams::default()
        };
        let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, params);
        let n = 4000;
        let samples: Vec<TrainingSample> = (0..n)
            .map(|i| TrainingSample {
                position: Vec3::splat(0.5),
                direction: Vec3::Z,
                radiance: Vec3::ONE,
                pdf: 1.0,
                // x alternates 1 and 3 (mean 2, E[x²] 5, Var 1); c alternates 2 and 4.
                outgoing: if i % 2 == 0 { 1.0 } else { 3.0 },
                cost: if i % 2 == 0 { 2.0 } else { 4.0 },
                ..Default::default()
            })
            .chain((0..100).map(|_| TrainingSample {
                position: Vec3::splat(0.5),
                direction: Vec3::Z,
                radiance: Vec3::ONE,
                pdf: 1.0,
                outgoing: 100.0,
                cost: 0.0,
                ..Default::default()
            }))
            .collect();
        field.update(&samples);
        let region = field.lookup(Vec3::splat(0.5)).unwrap();
        assert!(!region.is_trained(), "no mixture was fitted");
        assert!(region.roulette_factors(n as f64 + 1.0).is_none());
        let (m, v) = region.roulette_factors(n as f64).unwrap();
        assert!(
            (m - (5.0f32 / 3.0).sqrt()).abs() < 1e-5,
            "moment factor {m}"
        );
        assert!(
            (v - (1.0f32 / 3.0).sqrt()).abs() < 1e-5,
            "variance factor {v}"
        );

        // Splits made here measure the variance a split averages away. Fewer than
        // MIN_SPLITS leave the region's variance in charge; then their mean variance (0.25
        // here) replaces it, and a split variance above the region's is capped by it.
        let at = |v: f32| SplitSample {
            position: Vec3::splat(0.5),
            variance: v,
        };
        let factors = |f: &GuidingField| {
            f.lookup_view(Vec3::splat(0.5))
                .unwrap()
                .0
                .roulette_factors(0.0)
                .unwrap()
        };
        let few = vec![at(0.25); MIN_SPLITS as usize - 1];
        field.add_splits(&[&few[..]]);
        let (_, v) = factors(&field);
        assert!((v - (1.0f32 / 3.0).sqrt()).abs() < 1e-5, "{v}");
        // NaN and negative variances are ignored; the last valid one reaches MIN_SPLITS.
        field.add_splits(&[&[at(f32::NAN), at(-1.0)], &[at(0.25)]]);
        let (m2, v) = factors(&field);
        assert!(
            (m2 - m).abs() < 1e-6,
            "the moment factor stays: {m2} vs {m}"
        );
        assert!((v - (0.25f32 / 3.0).sqrt()).abs() < 1e-5, "{v}");
        let mut capped = field.clone();
        capped.add_splits(&[&vec![at(1e6); 1000][..]]);
        let (_, v) = factors(&capped);
        assert!(
            (v - (1.0f32 / 3.0).sqrt()).abs() < 1e-5,
            "capped at the region's: {v}"
        );
    }

    /// A small light (3° wide from everywhere) near a unit box at `NEAR_LIGHT`: sample `i`
    /// at a uniform position, its direction drawn from a narrow lobe around the light's
    /// direction (with its exact pdf), radiance 1 inside the light's cone, at the light's
    /// distance.
    const NEAR_LIGHT: Vec3 = Vec3::new(0.5, 0.5, 1.3);

    fn near_light_sample(seed: u64, i: u64) -> TrainingSample {
        use crate::guiding::vmm::{lobe_pdf, sample_lobe};
        let position = Vec3::new(
            uniform(seed, i, 0),
            uniform(seed, i, 1),
            uniform(seed, i, 2),
        );
        let to = NEAR_LIGHT - position;
        let mu = to.normalize();
        let direction = sample_lobe(
            mu,
            500.0,
            Vec2::new(uniform(seed, i, 3), uniform(seed, i, 4)),
        );
        let lit = direction.dot(mu) > 3f32.to_radians().cos();
        TrainingSample {
            position,
            direction,
            radiance: if lit { Vec3::ONE } else { Vec3::ZERO },
            pdf: lobe_pdf(mu, 500.0, direction),
            distance: to.length(),
            ..Default::default()
        }
    }

    /// The guide's density towards the light at `p`, as a vertex there sees it.
    fn density_towards_light(field: &GuidingField, p: Vec3) -> f32 {
        let (view, region) = field.lookup_view(p).expect("inside");
        let w = (NEAR_LIGHT - p).normalize();
        match view.parallax_offset(p) {
            Some(offset) => {
                let mut seen = VmfMixture::uniform();
                region.mixture().parallax_into(offset, &mut seen);
                seen.pdf(w)
            }
            None => region.mixture().pdf(w),
        }
    }

    /// Parallax compensation: with a light close to the box, one region's mixture cannot point
    /// at it from everywhere (its direction changes by about 90° across the box), but with
    /// parallax every point of the region — and of the children a split gives — sees lobes
    /// turned onto the light: the density towards it is many times higher at every test point
    /// and of the order of the light cone's own (≈ 116 sr⁻¹; the fitted lobes are narrower). Off, no region
    /// has a pivot.
    #[test]
    fn parallax_points_every_vertex_at_a_near_light() {
        let train = |parallax: bool, threshold: usize| {
            let params = FieldParams {
                parallax,
                components: 8,
                ..small_params(threshold)
            };
            let mut field = GuidingField::new(Vec3::ZERO, Vec3::ONE, params);
            for b in 0..6 {
                let batch: Vec<_> = (0..6000)
                    .map(|i| near_light_sample(4, b * 6000 + i))
                    .collect();
                field.update(&batch);
            }
            field
        };
        for threshold in [1_000_000, 3000] {
            let (off, on) = (train(false, threshold), train(true, threshold));
            assert!(off.regions().iter().all(|r| r.pivot().is_none()));
            assert!(on.regions().iter().all(|r| r.pivot().is_some()));
            if threshold < 100_000 {
                assert!(on.leaf_count() >= 8, "{} leaves", on.leaf_count());
            }
            let (mut worst_ratio, mut worst_on) = (f32::MAX, f32::MAX);
            for i in 0..27u64 {
                let p = Vec3::new(
                    0.1 + 0.4 * (i % 3) as f32,
                    0.1 + 0.4 * ((i / 3) % 3) as f32,
                    0.1 + 0.4 * (i / 9) as f32,
                );
                let (a, b) = (
                    density_towards_light(&off, p),
                    density_towards_light(&on, p),
                );
                worst_ratio = worst_ratio.min(b / a);
                worst_on = worst_on.min(b);
            }
            println!(
                "threshold {threshold}: worst on/off {worst_ratio:.2}, worst on {worst_on:.1}"
            );
            // Measured: 173× and 181 sr⁻¹ in one region, 29× and 145 sr⁻¹ with splits.
            let (min_ratio, min_on) = if threshold > 100_000 {
                (20.0, 60.0)
            } else {
                (5.0, 50.0)
            };
            assert!(
                worst_ratio > min_ratio,
                "threshold {threshold}: on/off {worst_ratio}"
            );
            assert!(
                worst_on > min_on,
                "threshold {threshold}: density {worst_on}"
            );
        }
    }
}
