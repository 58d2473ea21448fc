//! The scattering object of one path vertex: the only thing the path loop samples directions
//! from or weighs them with. It wraps the BSDF and (when path guiding is on) a learned
//! directional distribution with its selection probability, and answers with the BSDF's own
//! verbs — `sample`, `eval_pdf`, `pdf` — so the three places that need a pdf (the throughput
//! weight, the MIS weight of emission found by the sampled ray, and the MIS weight of the light
//! sample) always see the same density. A guided vertex is one-sample MIS of the two
//! strategies (Veach 1997 §9.2.4, the "balance" combination): p = α·p_guide + (1 − α)·p_bsdf.

use crate::bsdf::{Bsdf, BsdfSample, Lobe};
use crate::guiding::product::{COSINE_KAPPA, PRUNE};
use crate::guiding::{GuidingField, VmfMixture};
use glam::{Vec2, Vec3};

/// The guiding field as the path loop uses it: where a trained region covers a vertex whose
/// BSDF is not (near-)specular, its mixture is mixed into the vertex's sampling.
#[derive(Clone, Copy)]
pub struct GuideField<'a> {
    pub field: &'a GuidingField,
    /// Probability of sampling the guide at a guided vertex (1 − `guiding.bsdf_fraction`),
    /// where the region has not learned its own ([`crate::guiding::Region::selection`]).
    pub probability: f32,
    /// BSDFs without a diffuse part and rougher than nothing below this are not guided.
    pub min_roughness: f32,
    /// Sample directions from the field (path guiding)? Off, the field only answers how much
    /// light arrives (for adjoint-driven roulette).
    pub sample_directions: bool,
    /// Which adjoint the termination policy asks for.
    pub adjoint: AdjointKind,
}

/// The adjoint a termination policy reads at a vertex.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdjointKind {
    /// The radiance expected to leave towards the previous vertex (the weight window).
    Radiance,
    /// Albedo × the region's root second moment of leaving radiance over root cost
    /// ([`crate::guiding::Region::roulette_factor`], efficiency-aware roulette).
    Efficiency,
}

/// Regions with fewer training samples than this give no adjoint estimate.
pub const MIN_ADJOINT_SAMPLES: u64 = 256;

impl GuideField<'_> {
    /// Samples a region needs before its roulette moments are trusted:
    /// [`MIN_EFFICIENCY_SAMPLES`], or a quarter of the split threshold where regions split
    /// sooner (a child inherits a quarter of its parent's samples).
    #[inline]
    fn efficiency_min_samples(&self) -> f64 {
        MIN_EFFICIENCY_SAMPLES.min(self.field.params().split_threshold as f64 * 0.25)
    }

    /// The scattering object at `p` with shading normal `n` for `bsdf`, and (when `adjoint`
    /// is asked for) the adjoint estimate there, from one lookup.
    ///
    /// Guiding: at a surface that only reflects, the guide is the region's mixture times the
    /// clamped cosine around `n` ([`product_with_cosine`](crate::guiding::product::product_with_cosine)), so nothing is wasted below the
    /// surface; BSDFs that are delta-only, or without a diffuse part and smoother than
    /// `min_roughness`, are left to BSDF sampling.
    ///
    /// The adjoint of Vorba & Křivánek 2016 is the radiance (luminance) expected to leave
    /// towards the previous vertex, from the region's incident radiance Φ = ∫ L_i dω and its
    /// mixture: ∫ L_i cos⁺ dω ≈ Φ·π·∫ mix·vMF(n, κ_c) dω (the cosine as π·vMF), times the
    /// BSDF's albedo over π; a surface that transmits takes the mean over both sides, ρΦ/(2π).
    /// `None` where the region has too few samples to be trusted. The adjoint comes as
    /// (value, spread): for efficiency-aware roulette the moment and variance factors
    /// ([`efficiency_adjoint`]), for the window the radiance twice.
    #[inline]
    pub fn at<'b>(
        &'b self,
        bsdf: &'b Bsdf,
        p: Vec3,
        n: Vec3,
        adjoint: bool,
        scratch: &'b mut VmfMixture,
    ) -> (Scatter<'b>, Option<(f32, f32)>) {
        let may_guide = self.sample_directions
            && !bsdf.is_delta_only()
            && (bsdf.diffuse_probability() > 0.0 || bsdf.alpha() >= self.min_roughness);
        if !may_guide && !adjoint {
            return (Scatter::new(bsdf), None);
        }
        let Some((view, region)) = self.field.lookup_view(p) else {
            return (Scatter::new(bsdf), None);
        };
        if !view.is_trained() {
            // Efficiency-aware roulette needs no mixture (it may not be fitted at all).
            let l = (adjoint && self.adjoint == AdjointKind::Efficiency)
                .then(|| efficiency_adjoint(bsdf, view, self.efficiency_min_samples()))
                .flatten();
            return (Scatter::new(bsdf), l);
        }
        // The region's learned selection probability, where it has one (0: not guided here).
        let probability = view.selection().unwrap_or(self.probability);
        let guide = may_guide && probability > 0.0;
        if !guide && !adjoint {
            return (Scatter::new(bsdf), None);
        }
        let transmits = bsdf.transmits();
        let radiance_adjoint = adjoint && self.adjoint == AdjointKind::Radiance;
        // The product for the normal's bin when the region caches it, else the exact one;
        // only where something reads it (a vertex that only asks for the efficiency adjoint
        // would pay a cache miss on the product for nothing).
        let cached = if transmits || !(guide || radiance_adjoint) {
            None
        } else {
            view.product_slot(n).and_then(|i| region.product(i))
        };
        let (product, integral) = if transmits {
            (false, 0.0)
        } else if let Some(c) = cached {
            (c.is_product, c.integral)
        } else if guide {
            region
                .mixture()
                .product_into(n, COSINE_KAPPA, PRUNE, scratch)
        } else if radiance_adjoint {
            (false, region.mixture().integral_with_lobe(n, COSINE_KAPPA))
        } else {
            (false, 0.0)
        };
        let mut l = None;
        if adjoint {
            l = match self.adjoint {
                AdjointKind::Efficiency => {
                    efficiency_adjoint(bsdf, view, self.efficiency_min_samples())
                }
                AdjointKind::Radiance if view.samples_seen() >= MIN_ADJOINT_SAMPLES => {
                    let rho = crate::color::luminance(bsdf.albedo());
                    let phi = crate::color::luminance(view.incident_radiance_integral());
                    let v = if transmits {
                        rho * phi * std::f32::consts::FRAC_1_PI * 0.5
                    } else {
                        rho * phi * integral
                    };
                    (v > 0.0 && v.is_finite()).then_some((v, v))
                }
                AdjointKind::Radiance => None,
            };
        }
        if !guide {
            return (Scatter::new(bsdf), l);
        }
        // Parallax: the region's lobes turned towards their sources as seen from `p` (a
        // copy in `scratch`, or `scratch`'s exact product turned in place).
        let distribution: &VmfMixture = match (view.parallax_offset(p), cached) {
            (None, Some(c)) => &c.mixture,
            (None, None) if product => scratch,
            (None, None) => region.mixture(),
            (Some(offset), Some(c)) => {
                c.mixture.parallax_into(offset, scratch);
                scratch
            }
            (Some(offset), None) if product => {
                scratch.parallax_in_place(offset);
                scratch
            }
            (Some(offset), None) => {
                region.mixture().parallax_into(offset, scratch);
                scratch
            }
        };
        let scatter = Scatter::guided(
            bsdf,
            Guide {
                distribution,
                probability,
            },
        );
        (scatter, l)
    }
}

/// Samples (with the inherited share) a region needs before efficiency-aware roulette trusts
/// its moments: second moments of heavy-tailed radiance settle slowly, and an underestimate
/// kills paths that matter (Rath et al. 2022 wait for 40 000 per cache cell; our regions split
/// at `split_threshold`, 16 000 by default, and children inherit a quarter of the parent's).
pub const MIN_EFFICIENCY_SAMPLES: f64 = 4096.0;

/// The efficiency-aware adjoint at a vertex: the BSDF's albedo times the region's
/// [`roulette_factors`](crate::guiding::Region::roulette_factors) (moment, variance).
#[inline]
fn efficiency_adjoint(
    bsdf: &Bsdf,
    region: &crate::guiding::RegionView,
    min_samples: f64,
) -> Option<(f32, f32)> {
    let (m, v) = region.roulette_factors(min_samples)?;
    let rho = crate::color::luminance(bsdf.albedo());
    let (m, v) = (rho * m, rho * v);
    (m > 0.0 && m.is_finite() && v.is_finite()).then_some((m, v))
}

/// A sampled direction, as the path loop needs it.
#[derive(Clone, Copy, Debug)]
pub struct ScatterSample {
    /// Incident direction, world space, pointing away from the surface.
    pub wi: Vec3,
    /// f · |cos θi| / pdf: the factor the path throughput is multiplied by.
    pub weight: Vec3,
    /// Solid-angle density of the whole strategy at `wi` (for delta lobes: the probability of
    /// choosing that lobe), the pdf MIS must use.
    pub pdf: f32,
    /// The BSDF lobe `wi` belongs to (for guided samples: the lobe class of the BSDF at `wi`,
    /// reported as the diffuse or glossy class; only the BSDF produces delta lobes).
    pub lobe: Lobe,
    /// Was `wi` drawn from the guide (not the BSDF)?
    pub guided: bool,
    /// The BSDF's own solid-angle density at `wi` (0 for delta lobes): what a learner weighs
    /// the strategies with.
    pub bsdf_pdf: f32,
}

/// A learned directional distribution mixed into a vertex's sampling.
#[derive(Clone, Copy)]
pub struct Guide<'b> {
    pub distribution: &'b VmfMixture,
    /// Probability α of sampling the guide instead of the BSDF.
    pub probability: f32,
}

/// The sampling strategy at one vertex.
#[derive(Clone, Copy)]
pub struct Scatter<'b> {
    /// Borrowed, not copied: the BSDF is large and built once per vertex.
    pub bsdf: &'b Bsdf,
    guide: Option<Guide<'b>>,
}

impl<'b> Scatter<'b> {
    /// Plain BSDF sampling.
    #[inline]
    pub fn new(bsdf: &'b Bsdf) -> Self {
        Self { bsdf, guide: None }
    }

    /// Guided sampling with `guide`, where it can help: a guide cannot represent delta lobes,
    /// so they stay with the BSDF (weighted by its share 1 − α).
    #[inline]
    pub fn guided(bsdf: &'b Bsdf, guide: Guide<'b>) -> Self {
        let ok = guide.probability > 0.0 && guide.probability < 1.0 && !bsdf.is_delta_only();
        Self {
            bsdf,
            guide: ok.then_some(guide),
        }
    }

    /// Is a guide in use at this vertex?
    #[inline]
    pub fn is_guided(&self) -> bool {
        self.guide.is_some()
    }

    /// The guide's selection probability α (0 when unguided).
    #[inline]
    pub fn guide_probability(&self) -> f32 {
        self.guide.as_ref().map_or(0.0, |g| g.probability)
    }

    /// The guide's density at `wi` (0 when unguided), for traces.
    pub fn guide_pdf(&self, wi: Vec3) -> f32 {
        self.guide.as_ref().map_or(0.0, |g| g.distribution.pdf(wi))
    }

    #[inline]
    pub fn is_delta_only(&self) -> bool {
        self.bsdf.is_delta_only()
    }

    /// Samples the next direction from `u_lobe` (strategy and lobe choice) and `u` (direction).
    /// Unguided, this is exactly the BSDF's sample. Guided, `u_lobe` first chooses between the
    /// guide (below α) and the BSDF and is then rescaled to [0, 1) for the chosen strategy.
    #[inline(always)]
    pub fn sample(&self, wo: Vec3, u_lobe: f32, u: Vec2) -> Option<ScatterSample> {
        let Some(g) = &self.guide else {
            return self.bsdf.sample(wo, u_lobe, u).map(|s| plain(s, false));
        };
        let a = g.probability;
        if u_lobe < a {
            let wi = g.distribution.sample((u_lobe / a).min(ONE_MINUS_EPS), u);
            let (f, pdf_bsdf) = self.bsdf.eval_pdf(wo, wi);
            let pdf = a * g.distribution.pdf(wi) + (1.0 - a) * pdf_bsdf;
            if !(pdf > 0.0) || f.max_element() <= 0.0 {
                return None;
            }
            let lobe = if self.bsdf.diffuse_probability() > 0.0 {
                Lobe::Diffuse
            } else {
                Lobe::GlossyReflection
            };
            return Some(ScatterSample {
                wi,
                weight: f / pdf,
                pdf,
                lobe,
                guided: true,
                bsdf_pdf: pdf_bsdf,
            });
        }
        let ub = ((u_lobe - a) / (1.0 - a)).min(ONE_MINUS_EPS);
        let s = self.bsdf.sample(wo, ub, u)?;
        if s.lobe.is_delta() {
            // Only the BSDF's share can produce it.
            let b = 1.0 - a;
            return Some(ScatterSample {
                wi: s.wi,
                weight: s.weight / b,
                pdf: s.pdf * b,
                lobe: s.lobe,
                guided: false,
                bsdf_pdf: 0.0,
            });
        }
        // f·cos from the BSDF's own weight and pdf (no second evaluation).
        let f = s.weight * s.pdf;
        let pdf = a * g.distribution.pdf(s.wi) + (1.0 - a) * s.pdf;
        if !(pdf > 0.0) {
            return None;
        }
        Some(ScatterSample {
            wi: s.wi,
            weight: f / pdf,
            pdf,
            lobe: s.lobe,
            guided: false,
            bsdf_pdf: s.pdf,
        })
    }

    /// f(wo, wi)·|cos θi| and the strategy's solid-angle density at `wi`.
    #[inline]
    pub fn eval_pdf(&self, wo: Vec3, wi: Vec3) -> (Vec3, f32) {
        let (f, pdf) = self.bsdf.eval_pdf(wo, wi);
        match &self.guide {
            None => (f, pdf),
            Some(g) => {
                let a = g.probability;
                (f, a * g.distribution.pdf(wi) + (1.0 - a) * pdf)
            }
        }
    }

    /// The strategy's solid-angle density at `wi`.
    #[inline]
    pub fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        self.eval_pdf(wo, wi).1
    }
}

/// The largest f32 below 1 (rescaled random numbers must stay in [0, 1)).
const ONE_MINUS_EPS: f32 = 1.0 - f32::EPSILON / 2.0;

#[inline]
fn plain(s: BsdfSample, guided: bool) -> ScatterSample {
    ScatterSample {
        wi: s.wi,
        weight: s.weight,
        pdf: s.pdf,
        lobe: s.lobe,
        guided,
        bsdf_pdf: if s.lobe.is_delta() { 0.0 } else { s.pdf },
    }
}
