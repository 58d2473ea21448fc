//! Mixtures of von Mises–Fisher (vMF) lobes on the sphere of directions: density, sampling and
//! fitting by weighted stepwise EM with MAP priors.
//!
//! A lobe with mean direction μ (unit) and concentration κ ≥ 0 has the solid-angle density
//!
//! ```text
//! v(ω | μ, κ) = κ / (2π (1 − e^{−2κ})) · e^{κ (μ·ω − 1)}
//! ```
//!
//! (the form of Jakob 2012, "Numerically stable sampling of the von Mises–Fisher distribution
//! on S²", with the factor e^{κ} moved into the exponent so nothing overflows). A mixture is
//! `Σ_j π_j v(ω | μ_j, κ_j)` with weights π_j summing to 1.
//!
//! Fitting follows Vorba et al. 2014, "On-line learning of parametric mixture models for light
//! transport simulation" (§4–5: weighted EM where every sample carries the weight
//! `radiance / pdf`, run on-line as stepwise EM after Cappé & Moulines 2009, with MAP priors on
//! the weights and the concentrations), with the prior on the mean cosine in the spirit of
//! Ruppert et al. 2020 ("Robust fitting of parallax-aware mixtures for path guiding"), to keep
//! sparse data from producing spikes. The formulas are written out at [`fit_step`].

use crate::sampling::warp::Frame;
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::f32::consts::{PI, TAU};

/// Most lobes a mixture can hold (fixed storage: a mixture never allocates).
pub const MAX_COMPONENTS: usize = 32;

/// Largest concentration a lobe can have: a lobe of angular radius about 1/√κ ≈ 0.1°, far
/// sharper than anything a guiding region should learn, and still exactly representable by the
/// `f32` density and sampling formulas.
pub const KAPPA_MAX: f32 = 3.0e5;

/// Lobes below this concentration are treated as exactly uniform by both the density and the
/// sampler (the true density differs from 1/(4π) by a relative 2κ ≤ 2e-6 there).
const KAPPA_UNIFORM: f32 = 1e-6;

const INV_FOUR_PI: f32 = 1.0 / (4.0 * PI);

/// A concentration made safe: NaN, negative and below [`KAPPA_UNIFORM`] become 0, above
/// [`KAPPA_MAX`] becomes [`KAPPA_MAX`].
#[inline]
fn sanitize_kappa(kappa: f32) -> f32 {
    if kappa >= KAPPA_UNIFORM {
        kappa.min(KAPPA_MAX)
    } else {
        0.0
    }
}

/// The normalisation `κ / (2π (1 − e^{−2κ}))` with `1 − e^{−2κ}` as `−expm1(−2κ)` (no
/// cancellation at small κ), and its limit 1/(4π) at κ = 0 (no 0/0). `kappa` is sanitised.
///
/// This runs several times per guided vertex, so the expensive `expm1` is used only where it
/// matters: above κ = 9, e^{−2κ} < 2·10⁻⁸ is below f32's resolution of 1 and the factor is 1;
/// above κ = 0.25, 1 − e^{−2κ} ≥ 0.39 has no cancellation to speak of (error ≤ 2 ulp).
#[inline]
fn lobe_normalization(kappa: f32) -> f32 {
    if kappa > 9.0 {
        kappa * (1.0 / TAU)
    } else if kappa > 0.25 {
        kappa / (TAU * (1.0 - (-2.0 * kappa).exp()))
    } else if kappa > 0.0 {
        kappa / (TAU * -(-2.0 * kappa).exp_m1())
    } else {
        INV_FOUR_PI
    }
}

/// `1 − μ·ω` computed as `|ω − μ|² / 2` (equal for unit vectors), which keeps its relative
/// precision near the mean where `1 − μ·ω` would cancel: this is what lets κ = 10⁵ lobes be
/// evaluated in `f32`.
#[inline(always)]
fn one_minus_cos(mu: Vec3, w: Vec3) -> f32 {
    (0.5 * (w - mu).length_squared()).min(2.0)
}

/// Solid-angle density of one vMF lobe (mean `mu`, unit; concentration `kappa`) at the unit
/// direction `w`. Stable for κ ∈ [0, [`KAPPA_MAX`]]; κ outside that range is clamped into it.
#[inline]
pub fn lobe_pdf(mu: Vec3, kappa: f32, w: Vec3) -> f32 {
    let kappa = sanitize_kappa(kappa);
    if kappa == 0.0 {
        return INV_FOUR_PI;
    }
    lobe_normalization(kappa) * (-kappa * one_minus_cos(mu, w)).exp()
}

/// Samples one vMF lobe (mean `mu`, unit; concentration `kappa`) from a uniform point of
/// [0,1)² by inverting the CDF of `t = 1 − cos θ` (Jakob 2012:
/// `cos θ = 1 + ln(ξ + (1 − ξ) e^{−2κ}) / κ`), written as `t = −log1p(ξ · expm1(−2κ)) / κ`,
/// which is exact at small κ (no `1 + tiny`) and at huge κ (no `e^{κ}`). `sin θ` is
/// `√(t (2 − t))`, so directions near the mean keep their precision. The result is consistent
/// with [`lobe_pdf`] for every κ (both treat κ < 1e-6 as uniform).
#[inline]
pub fn sample_lobe(mu: Vec3, kappa: f32, u2: Vec2) -> Vec3 {
    let kappa = sanitize_kappa(kappa);
    let t = if kappa > 0.0 {
        -(u2.x * (-2.0 * kappa).exp_m1()).ln_1p() / kappa
    } else {
        2.0 * u2.x
    };
    let t = t.clamp(0.0, 2.0);
    let sin_theta = (t * (2.0 - t)).max(0.0).sqrt();
    let (sin_phi, cos_phi) = (TAU * u2.y).sin_cos();
    let local = Vec3::new(sin_theta * cos_phi, sin_theta * sin_phi, 1.0 - t);
    Frame::from_normal(mu).to_world(local)
}

/// The mean cosine `E[μ·ω] = coth κ − 1/κ` of a lobe (the length of its mean resultant
/// vector), with the series κ/3 − κ³/45 at small κ where the difference cancels.
pub fn mean_cosine(kappa: f32) -> f32 {
    let k = f64::from(sanitize_kappa(kappa));
    let r = if k < 1e-3 {
        k / 3.0 - k * k * k / 45.0
    } else {
        1.0 / k.tanh() - 1.0 / k
    };
    r as f32
}

/// Concentration of a lobe whose mean cosine is `r`: Banerjee et al. 2005's approximation
/// `κ ≈ (3r − r³) / (1 − r²)` of the inverse of [`mean_cosine`] (exact in both limits r → 0 and
/// r → 1, at most ~5% high in between, around κ ≈ 5), clamped to [0, [`KAPPA_MAX`]]: r ≤ 0
/// or NaN give 0, r ≥ 1 gives [`KAPPA_MAX`].
pub fn kappa_from_mean_cosine(r: f32) -> f32 {
    if r.is_nan() {
        return 0.0;
    }
    kappa_from_one_minus_mean_cosine(1.0 - f64::from(r))
}

/// [`kappa_from_mean_cosine`] from `d = 1 − r`, which the EM computes without cancellation.
fn kappa_from_one_minus_mean_cosine(d: f64) -> f32 {
    if d.is_nan() || d >= 1.0 {
        return 0.0;
    }
    if !(d > 0.0) {
        return KAPPA_MAX;
    }
    let r = 1.0 - d;
    let kappa = r * (3.0 - r * r) / (d * (2.0 - d));
    sanitize_kappa(kappa.min(f64::from(KAPPA_MAX)) as f32)
}

/// A source seen from elsewhere: the point y = o + μ/d (direction μ, unit, and inverse
/// distance d > 0 from an origin o) seen from o − `offset`, as (direction, inverse distance):
/// y − (o − offset) = offset + μ/d ∝ μ + offset·d, at distance |μ + offset·d| / d. `None`
/// where the new origin is (numerically) the source itself or the result is not finite.
#[inline]
pub fn shift_source(mean: Vec3, inv_distance: f32, offset: Vec3) -> Option<(Vec3, f32)> {
    let v = mean + offset * inv_distance;
    let l2 = v.length_squared();
    if !(l2 > 1e-12) || !l2.is_finite() {
        return None;
    }
    let inv = l2.sqrt().recip();
    let d = inv_distance * inv;
    d.is_finite().then_some((v * inv, d))
}

/// [`shift_source`], or the lobe unchanged where that has no answer.
#[inline(always)]
pub(crate) fn turned(mean: Vec3, inv_distance: f32, offset: Vec3) -> (Vec3, f32) {
    shift_source(mean, inv_distance, offset).unwrap_or((mean, inv_distance))
}

/// One lobe of a mixture, as handed in and out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VmfLobe {
    /// Mean direction (unit).
    pub mean: Vec3,
    /// Concentration κ ≥ 0 (0 is the uniform density).
    pub kappa: f32,
    /// Mixture weight π ≥ 0 (a mixture's weights sum to 1).
    pub weight: f32,
}

/// A mixture of at most [`MAX_COMPONENTS`] vMF lobes with weights summing to 1, stored in a
/// fixed array, lobe by lobe (so the density loop streams through its first lines). Always has
/// at least one lobe, finite parameters, unit means and normalised weights: every constructor
/// and the fit maintain that, and deserialisation checks it.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(into = "MixtureState", try_from = "MixtureState")]
// In declaration order: `len`, which every density and sampling loop reads, beside the
// first lobes (Rust's own layout put it after both arrays, 900 bytes on: a cache line more
// per guided vertex).
#[repr(C)]
pub struct VmfMixture {
    len: usize,
    /// Lobe by lobe (not field by field): a vertex's pdf and sampling read the first `len`
    /// lobes, which then share as few cache lines as they can.
    lobes: [Packed; MAX_COMPONENTS],
    /// Parallax (Ruppert et al. 2020, §4): per lobe, 1 / the distance from the mixture's
    /// pivot to where the lobe's light comes from (0: infinitely far, or not learnt). Apart
    /// from `lobes`, which the density loop reads: only [`Self::parallax_into`] needs it.
    inv_distance: [f32; MAX_COMPONENTS],
}

/// One lobe of a [`VmfMixture`] as stored.
#[derive(Clone, Copy, Debug)]
struct Packed {
    mean: Vec3,
    kappa: f32,
    weight: f32,
    /// `weight · lobe_normalization(kappa)`, cached for [`VmfMixture::pdf`].
    scale: f32,
}

impl VmfMixture {
    /// `k` lobes of concentration `kappa` centred on a spherical Fibonacci point set (an
    /// even covering of the sphere: point i at z = 1 − (2i + 1)/k, φ = 2π i/Φ with Φ the golden
    /// ratio), equal weights. `k` is clamped to [1, [`MAX_COMPONENTS`]] and `kappa` to
    /// [0, [`KAPPA_MAX`]]. Lobes that overlap their neighbours give a start close to uniform:
    /// the guiding field uses κ = 5 for 16 lobes (within a factor 2.5 of 1/(4π) everywhere).
    pub fn new_fibonacci(k: usize, kappa: f32) -> Self {
        let k = k.clamp(1, MAX_COMPONENTS);
        let mut m = Self::empty();
        m.len = k;
        let golden = (1.0 + 5f64.sqrt()) / 2.0;
        for i in 0..k {
            let z = 1.0 - (2 * i + 1) as f64 / k as f64;
            let phi = std::f64::consts::TAU * (i as f64 / golden).fract();
            let r = (1.0 - z * z).max(0.0).sqrt();
            let mean = Vec3::new((r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32);
            m.set(i, mean.normalize(), kappa, 1.0 / k as f32);
        }
        m
    }

    /// A single uniform lobe (κ = 0): the density 1/(4π).
    pub fn uniform() -> Self {
        // `new_fibonacci(1, 0.0)` without its trigonometry (the path loop makes one per
        // guided camera sample): the one point of that set is +x.
        let mut m = Self::empty();
        m.len = 1;
        m.set(0, Vec3::X, 0.0, 1.0);
        m
    }

    /// A mixture from explicit lobes: means are normalised, κ clamped to [0, [`KAPPA_MAX`]],
    /// weights normalised to sum 1 (values already unit or summing to 1 within 1e-6 are kept
    /// as they are). `None` for no lobes or more than [`MAX_COMPONENTS`], a
    /// non-finite or zero-length mean, a non-finite κ, a negative or non-finite weight, or
    /// weights summing to 0.
    pub fn from_lobes(lobes: &[VmfLobe]) -> Option<Self> {
        if lobes.is_empty() || lobes.len() > MAX_COMPONENTS {
            return None;
        }
        let mut total = 0.0f64;
        for l in lobes {
            let length = l.mean.length();
            if !(length > 0.0) || !length.is_finite() || l.kappa.is_nan() {
                return None;
            }
            if !(l.weight >= 0.0) || !l.weight.is_finite() {
                return None;
            }
            total += f64::from(l.weight);
        }
        if !(total > 0.0) || !total.is_finite() {
            return None;
        }
        // Values that already satisfy the invariants (to 1e-6) are kept bit for bit, so a
        // serialised mixture loads back exactly.
        let normalized_weights = (total - 1.0).abs() <= 1e-6;
        let mut m = Self::empty();
        m.len = lobes.len();
        for (i, l) in lobes.iter().enumerate() {
            let w = if normalized_weights {
                l.weight
            } else {
                (f64::from(l.weight) / total) as f32
            };
            let unit = (l.mean.length_squared() - 1.0).abs() <= 2e-6;
            let mean = if unit { l.mean } else { l.mean.normalize() };
            m.set(i, mean, l.kappa, w);
        }
        Some(m)
    }

    fn empty() -> Self {
        Self {
            len: 0,
            lobes: [Packed {
                mean: Vec3::Z,
                kappa: 0.0,
                weight: 0.0,
                scale: 0.0,
            }; MAX_COMPONENTS],
            inv_distance: [0.0; MAX_COMPONENTS],
        }
    }

    /// Sets lobe `i` (mean already unit), keeping the cached scale in step.
    #[inline]
    fn set(&mut self, i: usize, mean: Vec3, kappa: f32, weight: f32) {
        let kappa = sanitize_kappa(kappa);
        self.lobes[i].mean = mean;
        self.lobes[i].kappa = kappa;
        self.lobes[i].weight = weight;
        self.lobes[i].scale = weight * lobe_normalization(kappa);
    }

    /// Lobe `i` times the vMF lobe (`n`, `kc`; `nc` its normalisation): the product of two
    /// lobes is a lobe, κ'μ' = κμ + κ_c n, with scale w·N(κ)·N(κ_c)·e^{κ' − κ − κ_c} (N the
    /// normalisation; the exponent is ≤ 0, so nothing overflows) and unnormalised weight
    /// scale / N(κ'), its integral. Returns (μ', κ', weight, scale), `None` for a degenerate
    /// product. All in f32 on the cached scales: this runs at every guided vertex.
    #[inline]
    fn lobe_product(&self, i: usize, n: Vec3, kc: f32, nc: f32) -> Option<(Vec3, f32, f32, f32)> {
        let k = self.lobes[i].kappa;
        let v = self.lobes[i].mean * k + n * kc;
        let kp = v.length();
        if !(kp > KAPPA_UNIFORM) {
            return None;
        }
        let scale = self.lobes[i].scale * nc * (kp - k - kc).exp();
        let weight = scale / lobe_normalization(kp.min(KAPPA_MAX));
        (weight > 0.0 && weight.is_finite()).then(|| (v / kp, kp.min(KAPPA_MAX), weight, scale))
    }

    /// Writes the product of this mixture with the vMF lobe (`n`, `kc`) into `m`, normalised,
    /// dropping lobes whose share of the product is below `prune` (a share of the mass, so the
    /// result is an exact mixture of the lobes kept; guiding samples and evaluates that same
    /// mixture). `m` is a reused buffer: the path loop keeps one per camera sample, so no
    /// mixture is built or moved per vertex. Returns whether `m` holds the product (if not,
    /// `m` is a copy of this mixture) and ∫ mixture · lobe.
    pub fn product_into(&self, n: Vec3, kc: f32, prune: f32, m: &mut VmfMixture) -> (bool, f32) {
        let nc = lobe_normalization(kc);
        m.len = 0;
        let mut total = 0.0f32;
        for i in 0..self.len {
            let Some((mean, kappa, weight, scale)) = self.lobe_product(i, n, kc, nc) else {
                continue;
            };
            let j = m.len;
            m.lobes[j].mean = mean;
            m.lobes[j].kappa = kappa;
            m.lobes[j].weight = weight;
            m.lobes[j].scale = scale;
            // A product lobe's light comes from where its mixture lobe's does.
            m.inv_distance[j] = self.inv_distance[i];
            m.len += 1;
            total += weight;
        }
        // Σ of the unnormalised weights is ∫ mixture · lobe.
        let integral = total;
        if !(total > 0.0) || !total.is_finite() {
            *m = self.clone();
            return (false, integral);
        }
        // Prune, then normalise what is kept.
        let mut kept = 0;
        let mut kept_total = 0.0f32;
        for i in 0..m.len {
            if m.lobes[i].weight >= prune * total {
                m.lobes[kept].mean = m.lobes[i].mean;
                m.lobes[kept].kappa = m.lobes[i].kappa;
                m.lobes[kept].weight = m.lobes[i].weight;
                m.lobes[kept].scale = m.lobes[i].scale;
                m.inv_distance[kept] = m.inv_distance[i];
                kept_total += m.lobes[i].weight;
                kept += 1;
            }
        }
        m.len = kept;
        if kept == 0 || !(kept_total > 0.0) {
            *m = self.clone();
            return (false, integral);
        }
        // weight·N(κ') is the scale computed above, so normalising both by the same factor
        // keeps them consistent without evaluating N again.
        let inv = 1.0 / kept_total;
        for i in 0..kept {
            m.lobes[i].weight *= inv;
            m.lobes[i].scale *= inv;
        }
        (true, integral)
    }

    /// ∫ mixture(ω) · vMF(ω; n, kc) dω: the total weight of [`Self::product_into`]'s
    /// product, without building it (the adjoint needs only this).
    pub fn integral_with_lobe(&self, n: Vec3, kc: f32) -> f32 {
        let nc = lobe_normalization(kc);
        (0..self.len)
            .filter_map(|i| self.lobe_product(i, n, kc, nc))
            .map(|(_, _, weight, _)| weight)
            .sum()
    }

    /// Number of lobes (at least 1).
    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always `false`: a mixture has at least one lobe.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Lobe `i`, or `None` past the end.
    pub fn lobe(&self, i: usize) -> Option<VmfLobe> {
        (i < self.len).then(|| VmfLobe {
            mean: self.lobes[i].mean,
            kappa: self.lobes[i].kappa,
            weight: self.lobes[i].weight,
        })
    }

    /// The lobes in order.
    pub fn lobes(&self) -> impl Iterator<Item = VmfLobe> + '_ {
        (0..self.len).filter_map(|i| self.lobe(i))
    }

    /// Lobe `i`'s inverse source distance (see [`Self::parallax_into`]; 0 past the end).
    pub fn inv_distance(&self, i: usize) -> f32 {
        if i < self.len {
            self.inv_distance[i]
        } else {
            0.0
        }
    }

    /// Sets every lobe's inverse source distance (non-finite and negative values become 0).
    pub fn set_inv_distances(&mut self, inv_distances: &[f32]) {
        for (d, &v) in self.inv_distance[..self.len].iter_mut().zip(inv_distances) {
            *d = if v >= 0.0 && v.is_finite() { v } else { 0.0 };
        }
    }

    /// Does any lobe have a finite source distance (so that [`Self::parallax_into`] moves
    /// it)?
    #[inline]
    pub fn has_parallax(&self) -> bool {
        self.inv_distance[..self.len].iter().any(|&d| d > 0.0)
    }

    /// Writes into `m` this mixture as seen from a point `offset` away from its pivot
    /// (`offset` = pivot − point): parallax compensation after Ruppert et al. 2020, §4. Lobe j
    /// stands for light from the point y_j = pivot + μ_j / d_j (d_j its inverse distance), so
    /// from the point its mean is the direction of y_j − point, ∝ μ_j + offset·d_j; κ and the
    /// weights are kept, so `m` is an exact mixture (a valid density for sampling and MIS,
    /// whatever the geometry). Lobes at infinity (d_j = 0) and lobes whose source is the point
    /// itself keep their mean.
    #[inline]
    pub fn parallax_into(&self, offset: Vec3, m: &mut VmfMixture) {
        let n = self.len.min(MAX_COMPONENTS);
        m.len = self.len;
        m.lobes[..n].copy_from_slice(&self.lobes[..n]);
        m.inv_distance[..n].copy_from_slice(&self.inv_distance[..n]);
        m.parallax_in_place(offset);
    }

    /// [`Self::parallax_into`] in place.
    #[inline]
    pub fn parallax_in_place(&mut self, offset: Vec3) {
        let n = self.len.min(MAX_COMPONENTS);
        for (l, d) in self.lobes[..n].iter_mut().zip(&mut self.inv_distance[..n]) {
            if *d > 0.0 {
                (l.mean, *d) = turned(l.mean, *d, offset);
            }
        }
    }

    /// Moves the mixture's pivot by `-offset` (`offset` = old pivot − new pivot), turning the
    /// lobes as [`Self::parallax_in_place`] does, and its EM statistics with it: each lobe's
    /// direction sum
    /// turns to the new mean keeping its length (its mean cosine), and its inverse-distance
    /// sum follows the new distance. Used when a guiding region's child takes a pivot of its
    /// own.
    pub fn move_pivot(&mut self, stats: &mut VmfStatistics, offset: Vec3) {
        for j in 0..self.len {
            let d = self.inv_distance[j];
            if !(d > 0.0) {
                continue;
            }
            let Some((mean, d)) = shift_source(self.lobes[j].mean, d, offset) else {
                continue;
            };
            self.lobes[j].mean = mean;
            self.inv_distance[j] = d;
            let s = stats.direction_sums[j];
            let length = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
            stats.direction_sums[j] = [
                length * f64::from(mean.x),
                length * f64::from(mean.y),
                length * f64::from(mean.z),
            ];
            stats.inv_distance_sums[j] = stats.weight_sums[j] * f64::from(d);
        }
    }

    /// Solid-angle density of the mixture at the unit direction `w`.
    #[inline]
    pub fn pdf(&self, w: Vec3) -> f32 {
        let mut p = 0.0;
        for i in 0..self.len {
            p += self.lobes[i].scale
                * (-self.lobes[i].kappa * one_minus_cos(self.lobes[i].mean, w)).exp();
        }
        p
    }

    /// Samples a direction: `u` picks a lobe by the cumulative weights (never a lobe of
    /// weight 0), `u2` samples it with [`sample_lobe`]. The density is [`VmfMixture::pdf`].
    #[inline]
    pub fn sample(&self, u: f32, u2: Vec2) -> Vec3 {
        let mut chosen = 0;
        let mut acc = 0.0;
        for i in 0..self.len {
            if self.lobes[i].weight > 0.0 {
                chosen = i;
                acc += self.lobes[i].weight;
                if u < acc {
                    break;
                }
            }
        }
        sample_lobe(self.lobes[chosen].mean, self.lobes[chosen].kappa, u2)
    }
}

/// What a mixture serialises as: its lobes (the cached scales are rebuilt on load, and a state
/// that breaks the mixture's invariants is rejected).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct MixtureState {
    /// (mean, κ, weight) per lobe.
    lobes: Vec<([f32; 3], f32, f32)>,
    /// Inverse source distance per lobe (empty: none learnt, all 0).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    inv_distances: Vec<f32>,
}

impl From<VmfMixture> for MixtureState {
    fn from(m: VmfMixture) -> Self {
        MixtureState {
            lobes: m
                .lobes()
                .map(|l| (l.mean.to_array(), l.kappa, l.weight))
                .collect(),
            inv_distances: if m.has_parallax() {
                m.inv_distance[..m.len].to_vec()
            } else {
                Vec::new()
            },
        }
    }
}

impl TryFrom<MixtureState> for VmfMixture {
    type Error = String;

    fn try_from(s: MixtureState) -> Result<Self, String> {
        let lobes: Vec<VmfLobe> = s
            .lobes
            .iter()
            .map(|&(mean, kappa, weight)| VmfLobe {
                mean: Vec3::from_array(mean),
                kappa,
                weight,
            })
            .collect();
        let mut m = VmfMixture::from_lobes(&lobes).ok_or_else(|| {
            format!(
                "invalid vMF mixture: {} lobes (1 to {MAX_COMPONENTS} with finite means, κ and \
                 non-negative weights summing to more than 0 expected)",
                lobes.len()
            )
        })?;
        if !s.inv_distances.is_empty() {
            if s.inv_distances.len() != lobes.len()
                || s.inv_distances
                    .iter()
                    .any(|d| !(*d >= 0.0) || !d.is_finite())
            {
                return Err(format!(
                    "invalid vMF mixture: {} inverse distances for {} lobes (one finite, \
                     non-negative value per lobe expected)",
                    s.inv_distances.len(),
                    lobes.len()
                ));
            }
            m.set_inv_distances(&s.inv_distances);
        }
        Ok(m)
    }
}

/// A training direction for [`fit_step`]: `weight` is the sample's contribution to the
/// target density, e.g. incident luminance divided by the pdf the direction was sampled with.
/// Zero weights are allowed (they carry no information); negative, NaN and infinite weights,
/// and non-finite or zero-length directions, are skipped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DirectionalSample {
    pub dir: Vec3,
    pub weight: f32,
}

/// Settings of [`fit_step`]. The defaults are for guiding regions that see thousands of
/// samples per update.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FitParams {
    /// Step-size exponent of stepwise EM: batch k (from 0) is blended in with
    /// η = (k + 1)^−α (Cappé & Moulines 2009 need α ∈ (0.5, 1] to converge; 1 gives the plain
    /// average of all batches, smaller values forget old batches faster). Default 0.65: well
    /// inside that range, so the batches fitted from the poor initial mixture fade out while
    /// the steps still shrink. Clamped to [0, 1].
    pub alpha: f32,
    /// EM iterations per batch (E-step with the current mixture, blend, M-step). Default 2:
    /// later batches start close to the fixed point, and the render's training passes come in
    /// a doubling series, so the lobes keep moving onto the data pass after pass; the update
    /// is render time, and each iteration is an exponential per sample and lobe.
    pub iterations: u32,
    /// Pseudo-count v of the Dirichlet prior on the weights (Vorba 2014 §5): the MAP weight
    /// is (n_j + v) / (n + K v) for a lobe with n_j of the n effective samples, so no weight
    /// collapses to exactly 0 and sparse data cannot starve lobes completely. Default 0.01.
    pub weight_prior: f32,
    /// Prior mean cosine r̄₀ ∈ [0, 1) the lobes' mean cosines are pulled towards (after
    /// Ruppert et al. 2020, in the form r̄ = (n_j r̄_ML + a r̄₀) / (n_j + a)). Default 0:
    /// without evidence a lobe falls back to the uniform density, the safe guess for guiding.
    pub mean_cosine_prior: f32,
    /// Strength a of that prior, in effective samples. Default 0.2: one effective sample in
    /// a single direction gives at most r̄ = 0.83 (κ ≈ 6.3) rather than a spike at
    /// [`KAPPA_MAX`], ten
    /// give κ ≈ 50, and by a few thousand the prior shifts 1 − r̄ by 1e-4 or less (κ = 100
    /// learnt from 2000 effective samples comes out 1% lower).
    pub mean_cosine_prior_strength: f32,
    /// Blend batches by their sample counts (η = n_batch / (n_before + n_batch), statistics
    /// as per-sample means) instead of η = (k + 1)^−α per batch. Default true: the render's
    /// training passes double in size, and a per-batch step would give the small early
    /// batches — and any batch in which one bright sample carries all the weight — as much
    /// say as the large late ones.
    pub count_weighted: bool,
}

impl Default for FitParams {
    fn default() -> Self {
        Self {
            alpha: 0.65,
            iterations: 2,
            weight_prior: 0.01,
            mean_cosine_prior: 0.0,
            mean_cosine_prior_strength: 0.2,
            count_weighted: true,
        }
    }
}

/// Sufficient statistics of stepwise EM for one mixture (Vorba 2014 §5): per lobe j the
/// blended, normalised sums `Σ γ_j w / Σ w` and `Σ γ_j w ω / Σ w` (the latter's direction is
/// the lobe's mean, its length over the former the mean cosine), plus the evidence behind them
/// and the number of batches k that updated them. The arrays follow the mixture's lobes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct VmfStatistics {
    weight_sums: [f64; MAX_COMPONENTS],
    direction_sums: [[f64; 3]; MAX_COMPONENTS],
    /// Per lobe, the blended `Σ γ_j w d / Σ w` of the samples' inverse source distances d
    /// (parallax; see [`fit_step_with_distances`]): over the weight sum, the lobe's
    /// weighted harmonic mean distance, inverted.
    #[serde(default = "zero_sums")]
    inv_distance_sums: [f64; MAX_COMPONENTS],
    /// Sum over batches of Kish's effective sample size (Σw)² / Σw²: what the priors are
    /// weighed against, so a batch whose weight sits in one sample counts as one sample.
    evidence: f64,
    /// Σ w over all accepted samples of all batches.
    total_weight: f64,
    /// Accepted samples with positive weight, over all batches.
    sample_count: u64,
    /// Batches with positive total weight (k of η = (k + 1)^−α).
    updates: u64,
    /// Samples of all batches, zero-weight ones included (decayed by [`Self::scaled`]): what a
    /// count-weighted blend weighs the previous statistics by.
    #[serde(default)]
    samples: f64,
}

fn zero_sums() -> [f64; MAX_COMPONENTS] {
    [0.0; MAX_COMPONENTS]
}

impl VmfStatistics {
    /// Empty statistics: the first [`fit_step`] replaces them (η = 1).
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of batches that updated the mixture (k).
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Accumulated effective sample size of the batches (see the field's docs).
    pub fn evidence(&self) -> f64 {
        self.evidence
    }

    /// Σ w over all accepted samples.
    pub fn total_weight(&self) -> f64 {
        self.total_weight
    }

    /// Number of accepted samples with positive weight.
    pub fn sample_count(&self) -> u64 {
        self.sample_count
    }

    /// The same statistics with their confidence scaled by `factor` ∈ [0, 1]: the evidence,
    /// total weight and sample count are multiplied by it and k becomes ⌈k · factor⌉ (so a
    /// trained mixture stays trained, and the next batch gets a larger step η). The normalised
    /// sums, which define the mixture, are unchanged. Used when a guiding region splits and its
    /// children inherit its statistics.
    pub fn scaled(&self, factor: f64) -> Self {
        let f = if factor.is_nan() {
            0.0
        } else {
            factor.clamp(0.0, 1.0)
        };
        Self {
            weight_sums: self.weight_sums,
            direction_sums: self.direction_sums,
            inv_distance_sums: self.inv_distance_sums,
            evidence: self.evidence * f,
            total_weight: self.total_weight * f,
            sample_count: (self.sample_count as f64 * f).round() as u64,
            updates: (self.updates as f64 * f).ceil() as u64,
            samples: self.samples * f,
        }
    }
}

/// One batch of weighted stepwise EM with MAP priors (Vorba 2014 §4–5).
///
/// Each of `params.iterations` iterations computes the responsibilities γ_ij of the current
/// mixture for every accepted sample (E-step, in the log domain so that samples far from every
/// lobe are still assigned), forms the batch's normalised statistics ŝ = Σ w γ (1, ω) / Σ w,
/// blends them with the statistics before this batch, s = (1 − η) s_prev + η ŝ with
/// η = (k + 1)^−α, and sets the mixture to the MAP estimate from s (M-step):
///
/// - weight π_j = (n s_j + v) / (n + K v), n the accumulated evidence, v the Dirichlet
///   pseudo-count ([`FitParams::weight_prior`]);
/// - mean μ_j = the direction of Σ w γ_j ω (unchanged if that vanishes);
/// - mean cosine r̄_j = (n_j r̄_ML + a r̄₀) / (n_j + a) with n_j = n s_j / Σs and
///   r̄_ML = |Σ w γ_j ω| / Σ w γ_j (computed as 1 − r̄ to keep precision near 1), and
///   κ_j = [`kappa_from_mean_cosine`]`(r̄_j)`.
///
/// The final blend is stored in `stats` and k is incremented. A batch with no accepted sample
/// of positive weight (empty, all zero, or all invalid) changes neither the mixture nor the
/// statistics. Weights are normalised by their sum in `f64`, so their scale does not matter
/// and one huge weight among tiny ones cannot overflow; it counts as about one effective sample
/// for the priors. The result is deterministic for a given input order.
pub fn fit_step(
    mixture: &mut VmfMixture,
    stats: &mut VmfStatistics,
    samples: &[DirectionalSample],
    params: &FitParams,
) {
    fit_step_with_distances(mixture, stats, samples, None, params);
}

/// [`fit_step`] that also learns each lobe's source distance for parallax compensation
/// (Ruppert et al. 2020, §4): `inv_distances[i]` is 1 / the distance from the mixture's pivot
/// to the point sample i's light came from (0: infinitely far), and the M-step sets lobe j's
/// inverse distance to Σ γ_j w d / Σ γ_j w over the blended statistics — the inverse of the
/// responsibility- and radiance-weighted harmonic mean distance, which the near sources
/// dominate, as the parallax of a lobe is theirs. `None` is exactly [`fit_step`].
pub fn fit_step_with_distances(
    mixture: &mut VmfMixture,
    stats: &mut VmfStatistics,
    samples: &[DirectionalSample],
    inv_distances: Option<&[f32]>,
    params: &FitParams,
) {
    let distance = |i: usize| -> f32 {
        let d = inv_distances.and_then(|d| d.get(i)).copied().unwrap_or(0.0);
        if d >= 0.0 && d.is_finite() { d } else { 0.0 }
    };
    // Accepted samples, directions normalised; weights in f64.
    let mut accepted: Vec<(Vec3, f64, f32)> = Vec::with_capacity(samples.len());
    let (mut sum_w, mut sum_w2) = (0.0f64, 0.0f64);
    for (i, s) in samples.iter().enumerate() {
        if !(s.weight > 0.0) || !s.weight.is_finite() || !s.dir.is_finite() {
            continue;
        }
        let length = s.dir.length();
        if !(length > 0.0) || !length.is_finite() {
            continue;
        }
        let w = f64::from(s.weight);
        accepted.push((s.dir / length, w, distance(i)));
        sum_w += w;
    }
    let parallax = inv_distances.is_some();
    // Every sample counts towards the batch's size, zero-valued ones included: radiance
    // weights L/p are unbiased whatever p was, so batches estimate the same integrals and a
    // batch's share of the blend is its share of the samples.
    let n_batch = samples
        .iter()
        .filter(|s| s.weight >= 0.0 && s.weight.is_finite() && s.dir.is_finite())
        .count() as f64;
    if accepted.is_empty() || !(sum_w > 0.0) || !sum_w.is_finite() {
        stats.samples += n_batch;
        return;
    }
    for (_, w, _) in &mut accepted {
        *w /= sum_w;
        sum_w2 += *w * *w;
    }
    let batch_ess = if sum_w2 > 0.0 { 1.0 / sum_w2 } else { 1.0 };

    let alpha = if params.alpha.is_nan() {
        0.65
    } else {
        f64::from(params.alpha.clamp(0.0, 1.0))
    };
    let eta = if params.count_weighted {
        // The statistics are per-sample means Σ w γ (1, ω) / N: blended by sample counts
        // (the batch's mean has its share of all N samples).
        if stats.updates == 0 || !(stats.samples > 0.0) {
            1.0
        } else {
            n_batch / (stats.samples + n_batch)
        }
    } else {
        ((stats.updates + 1) as f64).powf(-alpha)
    };
    // Count-weighted statistics are per-sample means, the batch's normalised sums times
    // Σw / N; the others are the normalised sums themselves.
    let batch_scale = if params.count_weighted {
        sum_w / n_batch
    } else {
        1.0
    };
    let evidence = stats.evidence + batch_ess;
    let k = mixture.len;

    let mut s0 = [0.0f64; MAX_COMPONENTS];
    let mut s1 = [[0.0f64; 3]; MAX_COMPONENTS];
    let mut s2 = stats.inv_distance_sums;
    for _ in 0..params.iterations.max(1) {
        let (b0, b1, b2) = batch_statistics(mixture, &accepted, parallax);
        for j in 0..k {
            s0[j] = (1.0 - eta) * stats.weight_sums[j] + eta * batch_scale * b0[j];
            for c in 0..3 {
                s1[j][c] = (1.0 - eta) * stats.direction_sums[j][c] + eta * batch_scale * b1[j][c];
            }
            if parallax {
                s2[j] = (1.0 - eta) * stats.inv_distance_sums[j] + eta * batch_scale * b2[j];
            }
        }
        // The M-step takes normalised sums.
        let total: f64 = s0[..k].iter().sum();
        if !(total > 0.0) || !total.is_finite() {
            return;
        }
        let mut n0 = s0;
        let mut n1 = s1;
        for (a, b) in n0[..k].iter_mut().zip(&mut n1[..k]) {
            *a /= total;
            for c in b.iter_mut() {
                *c /= total;
            }
        }
        m_step(mixture, &n0, &n1, evidence, params);
        if parallax {
            for j in 0..k {
                let d = s2[j] / s0[j];
                mixture.inv_distance[j] = if s0[j] > 0.0 && d >= 0.0 && d.is_finite() {
                    d as f32
                } else {
                    0.0
                };
            }
        }
    }
    stats.weight_sums = s0;
    stats.direction_sums = s1;
    stats.inv_distance_sums = s2;
    stats.evidence = evidence;
    stats.total_weight += sum_w;
    stats.sample_count += accepted.len() as u64;
    stats.updates += 1;
    stats.samples += n_batch;
}

/// E-step: Σ w γ_j, Σ w γ_j ω and (with `parallax`) Σ w γ_j d over the (normalised-weight)
/// batch.
#[allow(clippy::type_complexity)]
fn batch_statistics(
    mixture: &VmfMixture,
    accepted: &[(Vec3, f64, f32)],
    parallax: bool,
) -> (
    [f64; MAX_COMPONENTS],
    [[f64; 3]; MAX_COMPONENTS],
    [f64; MAX_COMPONENTS],
) {
    let k = mixture.len;
    let mut log_scale = [f32::NEG_INFINITY; MAX_COMPONENTS];
    for (l, s) in log_scale
        .iter_mut()
        .zip(mixture.lobes[..k].iter().map(|l| l.scale))
    {
        if s > 0.0 {
            *l = s.ln();
        }
    }
    let mut b0 = [0.0f64; MAX_COMPONENTS];
    let mut b1 = [[0.0f64; 3]; MAX_COMPONENTS];
    let mut b2 = [0.0f64; MAX_COMPONENTS];
    let mut log_p = [0.0f32; MAX_COMPONENTS];
    for &(dir, w, inv_distance) in accepted {
        let mut max = f32::NEG_INFINITY;
        for j in 0..k {
            log_p[j] =
                log_scale[j] - mixture.lobes[j].kappa * one_minus_cos(mixture.lobes[j].mean, dir);
            max = max.max(log_p[j]);
        }
        if !max.is_finite() {
            continue;
        }
        let mut total = 0.0f32;
        for p in log_p.iter_mut().take(k) {
            *p = (*p - max).exp();
            total += *p;
        }
        // total ≥ 1: the largest term is e⁰.
        let scale = w / f64::from(total);
        let d = [f64::from(dir.x), f64::from(dir.y), f64::from(dir.z)];
        let inv_distance = f64::from(inv_distance);
        for j in 0..k {
            let g = scale * f64::from(log_p[j]);
            b0[j] += g;
            for c in 0..3 {
                b1[j][c] += g * d[c];
            }
            if parallax {
                b2[j] += g * inv_distance;
            }
        }
    }
    (b0, b1, b2)
}

/// M-step: the MAP mixture from blended statistics (see [`fit_step`]).
fn m_step(
    mixture: &mut VmfMixture,
    s0: &[f64; MAX_COMPONENTS],
    s1: &[[f64; 3]; MAX_COMPONENTS],
    evidence: f64,
    params: &FitParams,
) {
    let k = mixture.len;
    let total: f64 = s0[..k].iter().sum();
    if !(total > 0.0) || !total.is_finite() {
        return;
    }
    let non_negative = |x: f32| if x >= 0.0 { f64::from(x) } else { 0.0 };
    let v = non_negative(params.weight_prior).min(1e9);
    let a = non_negative(params.mean_cosine_prior_strength).min(1e9);
    let r0 = non_negative(params.mean_cosine_prior).min(1.0);
    let n = if evidence.is_finite() {
        evidence.max(0.0)
    } else {
        0.0
    };
    let denominator = n + k as f64 * v;

    let mut weights = [0.0f64; MAX_COMPONENTS];
    let mut weight_total = 0.0;
    for j in 0..k {
        let share = (s0[j] / total).max(0.0);
        let n_j = n * share;
        weights[j] = if denominator > 0.0 {
            (n_j + v) / denominator
        } else {
            share
        };
        weight_total += weights[j];

        let r = s1[j];
        let length = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        let mut mean = mixture.lobes[j].mean;
        if length > 0.0 && length.is_finite() {
            let m = Vec3::new(
                (r[0] / length) as f32,
                (r[1] / length) as f32,
                (r[2] / length) as f32,
            );
            if m.length_squared() > 0.5 {
                mean = m.normalize();
            }
        }
        let r_ml = if s0[j] > 0.0 {
            (length / s0[j]).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let kappa = if n_j + a > 0.0 {
            let one_minus_r = (n_j * (1.0 - r_ml) + a * (1.0 - r0)) / (n_j + a);
            kappa_from_one_minus_mean_cosine(one_minus_r)
        } else {
            mixture.lobes[j].kappa
        };
        mixture.lobes[j].mean = mean;
        mixture.lobes[j].kappa = kappa;
    }
    if !(weight_total > 0.0) || !weight_total.is_finite() {
        return;
    }
    for (j, &w) in weights[..k].iter().enumerate() {
        let w = (w / weight_total) as f32;
        mixture.set(j, mixture.lobes[j].mean, mixture.lobes[j].kappa, w);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::chi2::{chi2_test_sphere, chi2_test_square, integrate_sphere};
    use crate::sampling::rng::{mix64, to_unit_f32};
    use crate::sampling::warp::square_to_uniform_sphere;

    /// Chi-square runs in this module that expect a pass (Šidák correction).
    const TEST_COUNT: usize = 12;
    const ALPHA: f64 = 0.01;

    /// Deterministic uniform numbers for the tests: value `d` of sample `i` under `seed`.
    fn uniform(seed: u64, i: u64, d: u64) -> f32 {
        to_unit_f32(mix64(
            mix64(seed ^ 0x5851_f42d_4c95_7f2d) ^ (i.wrapping_mul(0x9e37_79b9_7f4a_7c15) + d),
        ))
    }

    fn u2(seed: u64, i: u64) -> Vec2 {
        Vec2::new(uniform(seed, i, 1), uniform(seed, i, 2))
    }

    fn tilted() -> Vec3 {
        Vec3::new(0.3, -0.5, 0.8).normalize()
    }

    const KAPPAS: [f32; 7] = [0.0, 1e-3, 1.0, 10.0, 100.0, 1e3, 1e5];

    #[test]
    fn lobe_pdf_is_finite_and_stable() {
        let mu = tilted();
        for &kappa in &KAPPAS {
            let peak = lobe_pdf(mu, kappa, mu);
            assert!(peak.is_finite() && peak > 0.0, "κ {kappa}: {peak}");
            let back = lobe_pdf(mu, kappa, -mu);
            assert!(back.is_finite() && back >= 0.0, "κ {kappa}: {back}");
        }
        // The small-κ limit is continuous: 1/(4π) at 0 and nearly so at 1e-3.
        assert_eq!(lobe_pdf(mu, 0.0, -mu), INV_FOUR_PI);
        let near = lobe_pdf(mu, 1e-3, mu);
        assert!((near / INV_FOUR_PI - 1.0).abs() < 2e-3, "{near}");
        // Large-κ peak: κ/(2π).
        let peak = lobe_pdf(mu, 1e5, mu);
        assert!((peak / (1e5 / TAU) - 1.0).abs() < 1e-5, "{peak}");
        // Out-of-range κ is clamped, NaN treated as 0.
        assert_eq!(lobe_pdf(mu, f32::NAN, mu), INV_FOUR_PI);
        assert_eq!(lobe_pdf(mu, -3.0, mu), INV_FOUR_PI);
        assert!(lobe_pdf(mu, f32::INFINITY, mu).is_finite());
    }

    #[test]
    fn kappa_from_mean_cosine_inverts_mean_cosine() {
        assert_eq!(kappa_from_mean_cosine(0.0), 0.0);
        assert_eq!(kappa_from_mean_cosine(-0.5), 0.0);
        assert_eq!(kappa_from_mean_cosine(f32::NAN), 0.0);
        assert_eq!(kappa_from_mean_cosine(1.0), KAPPA_MAX);
        assert_eq!(kappa_from_mean_cosine(2.0), KAPPA_MAX);
        assert_eq!(kappa_from_mean_cosine(1.0 - 1e-7), KAPPA_MAX.min(1e7));
        // Banerjee's approximation is within 6% of the exact inverse over the whole range.
        for &kappa in &[1e-3f32, 0.1, 1.0, 3.0, 5.0, 10.0, 30.0, 100.0, 1e3, 1e4] {
            let back = kappa_from_mean_cosine(mean_cosine(kappa));
            assert!((back / kappa - 1.0).abs() < 0.06, "κ {kappa} → {back}");
        }
        let mut last = 0.0;
        for i in 0..1000 {
            let k = kappa_from_mean_cosine(i as f32 / 1000.0);
            assert!(k >= last && k.is_finite());
            last = k;
        }
    }

    /// Lobe sampling against `lobe_pdf` over the sphere, for every κ a sphere grid resolves.
    #[test]
    fn chi2_lobe_sampling_on_the_sphere() {
        let mu = tilted();
        for (i, &kappa) in KAPPAS[..6].iter().enumerate() {
            let r = chi2_test_sphere(
                |u| Some(sample_lobe(mu, kappa, u)),
                |w| lobe_pdf(mu, kappa, w),
                200_000,
                32,
                64,
                100 + i as u64,
                ALPHA,
                TEST_COUNT,
            );
            assert!(r.passed, "κ {kappa}: {}", r.message);
        }
    }

    /// Maps a lobe sample to [0,1)² in the lobe's frame: x = the CDF of t = 1 − cos θ,
    /// (1 − e^{−κt}) / (1 − e^{−2κ}), y = φ / 2π. For correct sampling (x, y) is uniform,
    /// at any κ; t is recovered from the tangential components, t = sin²θ / (1 + cos θ),
    /// which keeps its precision for lobes far narrower than a sphere grid cell.
    fn to_lobe_square(mu: Vec3, kappa: f32, w: Vec3) -> Vec2 {
        let l = Frame::from_normal(mu).to_local(w);
        let t = (l.x * l.x + l.y * l.y) / (1.0 + l.z);
        let x = (-kappa * t).exp_m1() / (-2.0 * kappa).exp_m1();
        let phi = l.y.atan2(l.x).rem_euclid(TAU);
        Vec2::new(x.clamp(0.0, 1.0 - f32::EPSILON), phi / TAU)
    }

    #[test]
    fn chi2_lobe_sampling_in_the_lobe_frame() {
        let mu = tilted();
        for (i, &kappa) in [1.0f32, 100.0, 1e3, 1e5, KAPPA_MAX].iter().enumerate() {
            let r = chi2_test_square(
                |u| Some(to_lobe_square(mu, kappa, sample_lobe(mu, kappa, u))),
                |_| 1.0,
                200_000,
                32,
                32,
                200 + i as u64,
                ALPHA,
                TEST_COUNT,
            );
            assert!(r.passed, "κ {kappa}: {}", r.message);
        }
    }

    /// The lobe-frame test has power: samples of κ = 1e5 do not pass as κ = 1.05e5 (5% off),
    /// and a direction that drifts off the mean fails.
    #[test]
    fn chi2_lobe_frame_test_detects_a_wrong_kappa() {
        let mu = tilted();
        let r = chi2_test_square(
            |u| Some(to_lobe_square(mu, 1.05e5, sample_lobe(mu, 1e5, u))),
            |_| 1.0,
            200_000,
            32,
            32,
            300,
            ALPHA,
            1,
        );
        assert!(!r.passed, "{}", r.message);
        let off = (mu + Vec3::new(0.0, 0.0, 1e-3)).normalize();
        let r = chi2_test_square(
            |u| Some(to_lobe_square(mu, 1e5, sample_lobe(off, 1e5, u))),
            |_| 1.0,
            200_000,
            32,
            32,
            301,
            ALPHA,
            1,
        );
        assert!(!r.passed, "{}", r.message);
    }

    /// A mixture with varied lobes: sharp and broad, one uniform, one of weight 0.
    fn test_mixture() -> VmfMixture {
        let base = VmfMixture::new_fibonacci(16, 1.0);
        let lobes: Vec<VmfLobe> = base
            .lobes()
            .enumerate()
            .map(|(i, l)| VmfLobe {
                mean: l.mean,
                kappa: [0.0, 2.0, 15.0, 80.0, 300.0][i % 5],
                weight: if i == 7 { 0.0 } else { 1.0 + (i % 3) as f32 },
            })
            .collect();
        VmfMixture::from_lobes(&lobes).expect("valid lobes")
    }

    #[test]
    fn chi2_mixture_sampling() {
        let m = test_mixture();
        let r = chi2_test_sphere(
            |u| {
                // The lobe choice takes its own dimension; the chi-square stream gives two.
                let bits = u64::from(u.x.to_bits()) ^ (u64::from(u.y.to_bits()) << 32);
                let pick = to_unit_f32(mix64(bits));
                Some(m.sample(pick, u))
            },
            |w| m.pdf(w),
            300_000,
            32,
            64,
            400,
            ALPHA,
            TEST_COUNT,
        );
        assert!(r.passed, "{}", r.message);
    }

    /// ∫ pdf dω over the sphere in the lobe's frame: 2π ∫₀² p(t) dt (dω = dt dφ), by Simpson's
    /// rule in s = κt on [0, 40] (e^{−40} is negligible) for sharp lobes.
    fn lobe_integral_local(kappa: f32) -> f64 {
        let mu = tilted();
        let frame = Frame::from_normal(mu);
        let s_max = 40.0f64.min(2.0 * f64::from(kappa));
        let n = 4000;
        let h = s_max / n as f64;
        let mut sum = 0.0;
        for i in 0..=n {
            let t = (i as f64 * h / f64::from(kappa)) as f32;
            let sin = (t * (2.0 - t)).max(0.0).sqrt();
            let w = frame.to_world(Vec3::new(sin, 0.0, 1.0 - t));
            let c = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            sum += c * f64::from(lobe_pdf(mu, kappa, w));
        }
        std::f64::consts::TAU * sum * h / 3.0 / f64::from(kappa)
    }

    #[test]
    fn pdfs_integrate_to_one() {
        let mu = tilted();
        for &kappa in &KAPPAS[..6] {
            let total = integrate_sphere(|w| lobe_pdf(mu, kappa, w), 64, 128);
            assert!((total - 1.0).abs() < 1e-3, "κ {kappa}: {total}");
        }
        for &kappa in &[100.0f32, 1e3, 1e5, KAPPA_MAX] {
            let total = lobe_integral_local(kappa);
            assert!((total - 1.0).abs() < 1e-3, "κ {kappa}: {total}");
        }
        let m = test_mixture();
        let total = integrate_sphere(|w| m.pdf(w), 64, 128);
        assert!((total - 1.0).abs() < 1e-3, "mixture: {total}");
        for k in [1, 5, 16, 32] {
            let m = VmfMixture::new_fibonacci(k, 5.0);
            let total = integrate_sphere(|w| m.pdf(w), 32, 64);
            assert!((total - 1.0).abs() < 1e-3, "fibonacci {k}: {total}");
        }
    }

    #[test]
    fn uniform_is_the_one_point_fibonacci_set() {
        let (a, b) = (VmfMixture::uniform(), VmfMixture::new_fibonacci(1, 0.0));
        assert_eq!(a.len(), 1);
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }

    #[test]
    fn fibonacci_start_is_nearly_uniform() {
        let m = VmfMixture::new_fibonacci(16, 5.0);
        assert_eq!(m.len(), 16);
        let (mut lo, mut hi) = (f32::MAX, 0.0f32);
        for i in 0..2000 {
            let p = m.pdf(square_to_uniform_sphere(u2(1, i)));
            lo = lo.min(p);
            hi = hi.max(p);
        }
        // Within a factor 2.5 of uniform everywhere: a safe first guiding distribution.
        assert!(
            lo > INV_FOUR_PI / 2.5 && hi < INV_FOUR_PI * 2.5,
            "{lo} {hi}"
        );
        assert_eq!(VmfMixture::new_fibonacci(0, 1.0).len(), 1);
        assert_eq!(VmfMixture::new_fibonacci(99, 1.0).len(), MAX_COMPONENTS);
    }

    #[test]
    fn from_lobes_rejects_invalid_input() {
        let good = VmfLobe {
            mean: Vec3::X,
            kappa: 1.0,
            weight: 1.0,
        };
        assert!(VmfMixture::from_lobes(&[]).is_none());
        assert!(VmfMixture::from_lobes(&[good; MAX_COMPONENTS + 1]).is_none());
        for bad in [
            VmfLobe {
                mean: Vec3::ZERO,
                ..good
            },
            VmfLobe {
                mean: Vec3::NAN,
                ..good
            },
            VmfLobe {
                kappa: f32::NAN,
                ..good
            },
            VmfLobe {
                weight: -1.0,
                ..good
            },
            VmfLobe {
                weight: f32::INFINITY,
                ..good
            },
            VmfLobe {
                weight: 0.0,
                ..good
            },
        ] {
            assert!(VmfMixture::from_lobes(&[bad]).is_none(), "{bad:?}");
        }
        let m = VmfMixture::from_lobes(&[
            VmfLobe {
                mean: Vec3::new(0.0, 3.0, 0.0),
                kappa: 1e9,
                weight: 3.0,
            },
            good,
        ])
        .expect("valid");
        let l = m.lobe(0).expect("lobe 0");
        assert_eq!((l.mean, l.kappa, l.weight), (Vec3::Y, KAPPA_MAX, 0.75));
    }

    #[test]
    fn serde_round_trip_and_validation() {
        let m = test_mixture();
        let json = serde_json::to_string(&m).expect("serialise");
        let back: VmfMixture = serde_json::from_str(&json).expect("deserialise");
        for (a, b) in m.lobes().zip(back.lobes()) {
            assert_eq!(a, b);
        }
        assert_eq!(m.pdf(Vec3::X), back.pdf(Vec3::X));
        assert!(serde_json::from_str::<VmfMixture>(r#"{"lobes":[]}"#).is_err());
        assert!(serde_json::from_str::<VmfMixture>(r#"{"lobes":[[[0,0,0],1,1]]}"#).is_err());
        let stats = VmfStatistics::new();
        let json = serde_json::to_string(&stats).expect("serialise");
        assert_eq!(
            serde_json::from_str::<VmfStatistics>(&json).expect("deserialise"),
            stats
        );
    }

    // --- Fitting -------------------------------------------------------------------------------

    /// The target of the recovery tests: 0.7 of a κ = 20 lobe and 0.3 of a κ = 80 lobe, 90°
    /// apart.
    fn target() -> VmfMixture {
        VmfMixture::from_lobes(&[
            VmfLobe {
                mean: Vec3::new(1.0, 0.2, 0.3).normalize(),
                kappa: 20.0,
                weight: 0.7,
            },
            VmfLobe {
                mean: Vec3::new(-0.2, 0.1, 1.0).normalize(),
                kappa: 80.0,
                weight: 0.3,
            },
        ])
        .expect("valid target")
    }

    /// ∫ |p − q| dω (0 for equal densities, 2 for disjoint ones).
    fn l1_distance(p: &VmfMixture, q: &VmfMixture) -> f64 {
        integrate_sphere(|w| (p.pdf(w) - q.pdf(w)).abs(), 32, 64)
    }

    /// The direction of the largest fitted density within 20° of `around` (a 0.25° search).
    fn mode_near(m: &VmfMixture, around: Vec3) -> Vec3 {
        let frame = Frame::from_normal(around);
        let mut best = (m.pdf(around), around);
        for i in 1..=80 {
            let theta = (i as f32 * 0.25).to_radians();
            for j in 0..144 {
                let phi = j as f32 * TAU / 144.0;
                let l = Vec3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                );
                let w = frame.to_world(l);
                let p = m.pdf(w);
                if p > best.0 {
                    best = (p, w);
                }
            }
        }
        best.1
    }

    fn angle_degrees(a: Vec3, b: Vec3) -> f32 {
        a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// Fits `batches` batches of `per_batch` samples from `draw(seed, i)` with the defaults,
    /// from a 16-lobe Fibonacci start.
    fn fit(
        batches: u64,
        per_batch: u64,
        draw: impl Fn(u64) -> DirectionalSample,
    ) -> (VmfMixture, VmfStatistics) {
        let mut m = VmfMixture::new_fibonacci(16, 5.0);
        let mut stats = VmfStatistics::new();
        let params = FitParams::default();
        for b in 0..batches {
            let batch: Vec<DirectionalSample> =
                (0..per_batch).map(|i| draw(b * per_batch + i)).collect();
            fit_step(&mut m, &mut stats, &batch, &params);
        }
        (m, stats)
    }

    fn assert_recovered(fitted: &VmfMixture, what: &str, max_l1: f64) {
        let t = target();
        let l1 = l1_distance(fitted, &t);
        println!("{what}: L1 {l1:.4}");
        assert!(l1 < max_l1, "{what}: ∫|p_fit − p_true| = {l1}");
        for lobe in t.lobes() {
            let mode = mode_near(fitted, lobe.mean);
            let angle = angle_degrees(mode, lobe.mean);
            println!("{what}: mode {angle:.2}° off");
            assert!(angle < 2.0, "{what}: mode {angle}° from {:?}", lobe.mean);
        }
        let total: f32 = fitted.lobes().map(|l| l.weight).sum();
        assert!((total - 1.0).abs() < 1e-5);
    }

    /// EM recovers a known mixture from 100 000 samples drawn from it (weight 1), in 10
    /// batches. Tolerances: ∫|p_fit − p_true| dω < 0.06 (the fit gives about 0.02: the 16
    /// lobes share the two targets, and κ from Banerjee's approximation is a few % high);
    /// the fitted modes within 2° of the true means (the sampling noise of a lobe's mean
    /// direction from n samples is about 1/√(κn) rad, far below a degree; the search grid
    /// is 0.25°).
    #[test]
    fn em_recovers_a_mixture_from_its_samples() {
        let t = target();
        let (m, stats) = fit(10, 10_000, |i| DirectionalSample {
            dir: t.sample(uniform(7, i, 0), u2(7, i)),
            weight: 1.0,
        });
        assert_eq!(stats.updates(), 10);
        assert!((stats.evidence() - 100_000.0).abs() < 1e-6);
        assert_recovered(&m, "direct", 0.06);
    }

    /// The same from 200 000 uniform directions weighted by p_true / p_uniform (what guiding
    /// sees: radiance / pdf). The effective sample size is only about 12 000 (the weights'
    /// second moment is 4π ∫p² ≈ 17), so the tolerance is looser: L1 < 0.08 (the fit gives
    /// about 0.025), modes within 2°.
    #[test]
    fn em_recovers_a_mixture_from_weighted_uniform_samples() {
        let t = target();
        let (m, _) = fit(10, 20_000, |i| {
            let dir = square_to_uniform_sphere(u2(8, i));
            DirectionalSample {
                dir,
                weight: t.pdf(dir) / INV_FOUR_PI,
            }
        });
        assert_recovered(&m, "weighted", 0.08);
    }

    /// Every invariant a fit must keep, whatever the input.
    fn assert_valid(m: &VmfMixture, what: &str) {
        assert!(!m.is_empty());
        let mut total = 0.0f32;
        for l in m.lobes() {
            assert!(
                l.mean.is_finite() && (l.mean.length() - 1.0).abs() < 1e-5,
                "{what}"
            );
            assert!(
                l.kappa.is_finite() && (0.0..=KAPPA_MAX).contains(&l.kappa),
                "{what}"
            );
            assert!(l.weight.is_finite() && l.weight >= 0.0, "{what}: {l:?}");
            total += l.weight;
        }
        assert!((total - 1.0).abs() < 1e-5, "{what}: weights sum to {total}");
        // The cached scales agree with the lobes (each lobe integrates to 1: see
        // `pdfs_integrate_to_one`), at the means and at scattered directions.
        let probes = m
            .lobes()
            .map(|l| l.mean)
            .chain((0..200).map(|i| square_to_uniform_sphere(u2(99, i))));
        for w in probes {
            let sum: f32 = m
                .lobes()
                .map(|l| l.weight * lobe_pdf(l.mean, l.kappa, w))
                .sum();
            let p = m.pdf(w);
            assert!(
                p.is_finite() && (p - sum).abs() <= 1e-5 * sum.max(1e-3),
                "{what}"
            );
        }
        let sharpest = m.lobes().map(|l| l.kappa).fold(0.0, f32::max);
        if sharpest <= 2000.0 {
            let mass = integrate_sphere(|w| m.pdf(w), 32, 64);
            assert!((mass - 1.0).abs() < 1e-3, "{what}: mass {mass}");
        }
    }

    #[test]
    fn degenerate_batches_leave_a_valid_mixture() {
        let params = FitParams::default();
        let start = VmfMixture::new_fibonacci(16, 5.0);
        let unchanged = |batch: &[DirectionalSample], what: &str| {
            let (mut m, mut s) = (start.clone(), VmfStatistics::new());
            fit_step(&mut m, &mut s, batch, &params);
            // Only the sample count may move (zero-valued samples are samples).
            let fresh = VmfStatistics::new();
            assert_eq!(s.weight_sums, fresh.weight_sums, "{what}");
            assert_eq!(s.direction_sums, fresh.direction_sums, "{what}");
            assert_eq!((s.updates, s.evidence), (0, 0.0), "{what}");
            for (a, b) in m.lobes().zip(start.lobes()) {
                assert_eq!(a, b, "{what}");
            }
        };
        unchanged(&[], "empty");
        let zeros: Vec<_> = (0..100)
            .map(|i| DirectionalSample {
                dir: square_to_uniform_sphere(u2(9, i)),
                weight: 0.0,
            })
            .collect();
        unchanged(&zeros, "all zero");
        let invalid = [
            DirectionalSample {
                dir: Vec3::X,
                weight: f32::NAN,
            },
            DirectionalSample {
                dir: Vec3::X,
                weight: f32::INFINITY,
            },
            DirectionalSample {
                dir: Vec3::X,
                weight: -1.0,
            },
            DirectionalSample {
                dir: Vec3::ZERO,
                weight: 1.0,
            },
            DirectionalSample {
                dir: Vec3::new(f32::NAN, 0.0, 1.0),
                weight: 1.0,
            },
            DirectionalSample {
                dir: Vec3::new(f32::INFINITY, 0.0, 1.0),
                weight: 1.0,
            },
        ];
        unchanged(&invalid, "all invalid");

        // All samples in one direction, many batches: sharp but finite lobes.
        let (mut m, mut s) = (start.clone(), VmfStatistics::new());
        let d = Vec3::new(0.1, 0.7, -0.3).normalize();
        let batch = vec![
            DirectionalSample {
                dir: d,
                weight: 1.0
            };
            5000
        ];
        for _ in 0..10 {
            fit_step(&mut m, &mut s, &batch, &params);
            assert_valid(&m, "one direction");
        }
        assert!(m.pdf(d) > 1000.0, "{}", m.pdf(d));

        // One sample in one direction: the prior keeps κ moderate (no spike).
        let (mut m, mut s) = (start.clone(), VmfStatistics::new());
        fit_step(&mut m, &mut s, &batch[..1], &params);
        assert_valid(&m, "one sample");
        let sharpest = m.lobes().map(|l| l.kappa).fold(0.0, f32::max);
        assert!(sharpest < 10.0, "one sample made κ = {sharpest}");

        // One huge weight among tiny ones (and invalid ones mixed in): about one effective
        // sample, so again no spike, and nothing overflows.
        let mut mixed: Vec<_> = (0..1000)
            .map(|i| DirectionalSample {
                dir: square_to_uniform_sphere(u2(10, i)),
                weight: 1e-30,
            })
            .collect();
        mixed[500] = DirectionalSample {
            dir: d,
            weight: f32::MAX,
        };
        mixed.extend_from_slice(&invalid);
        let (mut m, mut s) = (start.clone(), VmfStatistics::new());
        fit_step(&mut m, &mut s, &mixed, &params);
        assert_valid(&m, "huge weight");
        assert!(s.evidence() < 1.01, "{}", s.evidence());
        let sharpest = m.lobes().map(|l| l.kappa).fold(0.0, f32::max);
        assert!(sharpest < 10.0, "one huge weight made κ = {sharpest}");
        assert!(m.pdf(d) > m.pdf(-d));

        // Without priors, the single direction goes to the largest κ, still finite.
        let no_prior = FitParams {
            weight_prior: 0.0,
            mean_cosine_prior_strength: 0.0,
            ..params
        };
        let (mut m, mut s) = (start.clone(), VmfStatistics::new());
        fit_step(&mut m, &mut s, &batch, &no_prior);
        assert_valid(&m, "no prior");

        // Nonsensical parameters still give a valid mixture.
        let silly = FitParams {
            alpha: f32::NAN,
            iterations: 0,
            weight_prior: f32::NAN,
            mean_cosine_prior: 5.0,
            mean_cosine_prior_strength: f32::INFINITY,
            count_weighted: false,
        };
        let (mut m, mut s) = (start.clone(), VmfStatistics::new());
        fit_step(&mut m, &mut s, &mixed, &silly);
        assert_valid(&m, "silly params");
    }

    /// A single lobe fitted to data converges to the data's concentration (through the prior
    /// and Banerjee's approximation: within 8%).
    #[test]
    fn single_lobe_fit_matches_concentration() {
        let mu = tilted();
        let mut m = VmfMixture::new_fibonacci(1, 1.0);
        let mut s = VmfStatistics::new();
        for b in 0..4u64 {
            let batch: Vec<_> = (0..20_000)
                .map(|i| DirectionalSample {
                    dir: sample_lobe(mu, 50.0, u2(11, b * 20_000 + i)),
                    weight: 1.0,
                })
                .collect();
            fit_step(&mut m, &mut s, &batch, &FitParams::default());
        }
        let l = m.lobe(0).expect("one lobe");
        assert!(angle_degrees(l.mean, mu) < 0.5);
        assert!((l.kappa / 50.0 - 1.0).abs() < 0.08, "κ {}", l.kappa);
    }

    #[test]
    fn fit_is_deterministic() {
        let t = target();
        let run = || {
            fit(3, 2000, |i| DirectionalSample {
                dir: t.sample(uniform(12, i, 0), u2(12, i)),
                weight: 1.0 + (i % 7) as f32,
            })
        };
        let (a, sa) = run();
        let (b, sb) = run();
        assert_eq!(sa, sb);
        assert_eq!(
            serde_json::to_string(&a).expect("json"),
            serde_json::to_string(&b).expect("json")
        );
    }

    /// Parallax: a lobe with a finite source distance, seen from elsewhere, points at its
    /// source from there (exact geometry), keeps κ and its weight (so the density stays
    /// normalised), and lobes at infinity do not move; moving the pivot and back is the
    /// identity.
    #[test]
    fn parallax_turns_lobes_towards_their_sources() {
        let mut m = test_mixture();
        let n = m.len();
        // Lobe 0 sees a source 2 away, lobe 1 one 0.5 away, the others are far away.
        let mut d = vec![0.0f32; n];
        d[0] = 0.5;
        d[1] = 2.0;
        m.set_inv_distances(&d);
        assert!(m.has_parallax());
        let pivot = Vec3::new(0.3, -0.2, 0.1);
        let sources = [0, 1].map(|j| pivot + m.lobe(j).unwrap().mean / d[j]);
        let mut seen = VmfMixture::uniform();
        for i in 0..64u64 {
            let x = Vec3::new(
                uniform(7, i, 0) - 0.5,
                uniform(7, i, 1) - 0.5,
                uniform(7, i, 2) - 0.5,
            );
            m.parallax_into(pivot - x, &mut seen);
            assert_eq!(seen.len(), n);
            for j in 0..n {
                let (a, b) = (m.lobe(j).unwrap(), seen.lobe(j).unwrap());
                assert_eq!((a.kappa, a.weight), (b.kappa, b.weight), "lobe {j}");
                if let Some(source) = sources.get(j) {
                    let to = *source - x;
                    let miss = (b.mean - to.normalize()).length();
                    assert!(miss < 1e-5, "lobe {j} at {x}: {miss}");
                    let dist = 1.0 / seen.inv_distance(j);
                    assert!((dist / to.length() - 1.0).abs() < 1e-4, "lobe {j}: {dist}");
                } else {
                    assert_eq!(a.mean, b.mean, "lobe {j} is at infinity");
                }
            }
            if i == 0 {
                let total = integrate_sphere(|w| seen.pdf(w), 64, 128);
                assert!((total - 1.0).abs() < 1e-3, "seen from {x}: {total}");
            }
        }
        // Moving the pivot there and back.
        let mut stats = VmfStatistics::new();
        stats.weight_sums[..n].fill(0.1);
        for (j, &dj) in d.iter().enumerate() {
            stats.direction_sums[j] = (m.lobe(j).unwrap().mean * 0.05).as_dvec3().to_array();
            stats.inv_distance_sums[j] = 0.1 * f64::from(dj);
        }
        let (mut moved, mut moved_stats) = (m.clone(), stats.clone());
        let offset = Vec3::new(0.2, 0.1, -0.3);
        moved.move_pivot(&mut moved_stats, offset);
        let length = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        for j in 0..n {
            let r = moved_stats.direction_sums[j];
            assert!((length(r) - 0.05).abs() < 1e-6, "the mean cosine is kept");
            let mean = moved.lobe(j).unwrap().mean.as_dvec3();
            assert!((glam::DVec3::from_array(r) / length(r) - mean).length() < 1e-6);
            let ratio = moved_stats.inv_distance_sums[j] / moved_stats.weight_sums[j];
            assert!((ratio - f64::from(moved.inv_distance(j))).abs() < 1e-6);
        }
        moved.move_pivot(&mut moved_stats, -offset);
        for j in 0..n {
            let (a, b) = (m.lobe(j).unwrap(), moved.lobe(j).unwrap());
            assert!((a.mean - b.mean).length() < 1e-5, "lobe {j}");
            assert!((m.inv_distance(j) - moved.inv_distance(j)).abs() < 1e-5);
        }
        // A point at a lobe's source keeps the lobe's mean.
        m.parallax_into(pivot - sources[1], &mut seen);
        assert_eq!(seen.lobe(1).unwrap().mean, m.lobe(1).unwrap().mean);
    }

    /// EM learns each lobe's source distance: two sources in different directions at
    /// distances 1 and 4 from the pivot (every sample of a source sees it at its own distance,
    /// 0.9–1.1× the source's) give each lobe the inverse of the weighted harmonic mean distance
    /// of its own source's samples; `fit_step` (no distances) leaves them at 0.
    #[test]
    fn em_learns_the_source_distance_of_each_lobe() {
        let (a, b) = (Vec3::Z, Vec3::X);
        let draw = |i: u64| {
            let (mu, base) = if i.is_multiple_of(2) {
                (a, 1.0f32)
            } else {
                (b, 4.0)
            };
            let dir = sample_lobe(mu, 200.0, u2(21, i));
            let distance = base * (0.9 + 0.2 * uniform(22, i, 0));
            (DirectionalSample { dir, weight: 1.0 }, 1.0 / distance)
        };
        let expected = |base: f32| {
            // E[1/(base·U)], U uniform on [0.9, 1.1].
            (1.1f32 / 0.9).ln() / (0.2 * base)
        };
        let mut m = VmfMixture::new_fibonacci(8, 5.0);
        let mut stats = VmfStatistics::new();
        let mut plain = m.clone();
        let mut plain_stats = VmfStatistics::new();
        for batch in 0..8u64 {
            let (samples, d): (Vec<_>, Vec<_>) = (0..4000).map(|i| draw(batch * 4000 + i)).unzip();
            fit_step_with_distances(
                &mut m,
                &mut stats,
                &samples,
                Some(&d),
                &FitParams::default(),
            );
            fit_step(
                &mut plain,
                &mut plain_stats,
                &samples,
                &FitParams::default(),
            );
        }
        assert!(!plain.has_parallax());
        for (mu, base) in [(a, 1.0f32), (b, 4.0)] {
            // The weight-averaged inverse distance of the lobes near the source.
            let (mut wd, mut w) = (0.0f32, 0.0f32);
            for j in 0..m.len() {
                let l = m.lobe(j).unwrap();
                if angle_degrees(l.mean, mu) < 15.0 {
                    wd += l.weight * m.inv_distance(j);
                    w += l.weight;
                }
            }
            assert!(w > 0.4, "the lobes near {mu} hold {w}");
            let got = wd / w;
            let want = expected(base);
            assert!(
                (got / want - 1.0).abs() < 0.03,
                "source at {base}: 1/d {got}, expected {want}"
            );
        }
        // Distances survive serialisation; invalid ones are rejected.
        let back: VmfMixture = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        for j in 0..m.len() {
            assert_eq!(back.inv_distance(j), m.inv_distance(j));
        }
        assert!(
            serde_json::from_str::<VmfMixture>(r#"{"lobes":[[[0,0,1],1,1]],"inv_distances":[-1]}"#)
                .is_err()
        );
        assert!(
            serde_json::from_str::<VmfMixture>(
                r#"{"lobes":[[[0,0,1],1,1]],"inv_distances":[1,2]}"#
            )
            .is_err()
        );
        let one: VmfMixture =
            serde_json::from_str(r#"{"lobes":[[[0,0,1],1,1]],"inv_distances":[0.5]}"#).unwrap();
        assert_eq!(one.inv_distance(0), 0.5);
    }
}
