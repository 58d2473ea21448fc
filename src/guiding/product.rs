//! The product of a mixture with the clamped cosine of a surface (Herholz et al. 2016,
//! "Product importance sampling for light transport path guiding", §4): the cosine
//! max(0, n·ω) is approximated by one vMF lobe around n, and the product of two vMF lobes is
//! a vMF lobe (scaled), so the product of a mixture with it is again a mixture — one that
//! leaves almost nothing below the surface, where a reflecting BSDF would waste the sample, and
//! favours directions near the normal as the rendering equation's cosine does.
//!
//! The product mixture is sampled and evaluated exactly (its own normalised density), so
//! guiding with it stays unbiased; the cosine approximation only shapes the distribution.

use super::vmm::VmfMixture;
use glam::Vec3;

/// Concentration of the vMF lobe closest (least squares) to the clamped cosine: with
/// amplitude π, π·vMF(ω; n, 2.18853) is within 0.1 of max(0, n·ω) everywhere (Herholz 2016).
pub const COSINE_KAPPA: f32 = 2.18853;

/// Lobes with less than this share of a product's mass are dropped (the rest renormalised):
/// fewer exponentials per density evaluation at every guided vertex.
pub const PRUNE: f32 = 0.005;

/// `mixture` × vMF(n, [`COSINE_KAPPA`]), normalised ([`VmfMixture::product_into`]), lobes
/// below `prune` of the mass dropped; `mixture` itself if nothing is left. The path loop calls
/// `product_into` on a reused buffer; this is the allocating form.
pub fn product_with_cosine(mixture: &VmfMixture, n: Vec3, prune: f32) -> VmfMixture {
    let mut m = mixture.clone();
    mixture.product_into(n, COSINE_KAPPA, prune, &mut m);
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guiding::vmm::{VmfLobe, lobe_pdf};

    /// The product's density is proportional to mixture × cosine lobe: the ratio is the same
    /// in every direction (to f32 precision), for broad, sharp and opposed lobes.
    #[test]
    fn product_is_proportional_to_mixture_times_cosine_lobe() {
        let m = VmfMixture::from_lobes(&[
            VmfLobe {
                mean: Vec3::new(0.3, 0.9, 0.1).normalize(),
                kappa: 20.0,
                weight: 0.5,
            },
            VmfLobe {
                mean: Vec3::new(-0.6, -0.7, 0.2).normalize(),
                kappa: 3.0,
                weight: 0.3,
            },
            VmfLobe {
                mean: Vec3::X,
                kappa: 0.0,
                weight: 0.2,
            },
        ])
        .unwrap();
        let n = Vec3::new(0.1, 1.0, -0.2).normalize();
        // Unpruned, so the product is exactly proportional.
        let p = product_with_cosine(&m, n, 0.0);
        let mut ratios = Vec::new();
        for i in 0..200 {
            let mut s = crate::sampling::SampleStream::new(3, i, 0);
            let w = crate::sampling::warp::square_to_uniform_sphere(s.next_2d());
            let target = m.pdf(w) * lobe_pdf(n, COSINE_KAPPA, w);
            ratios.push(p.pdf(w) / target);
        }
        let r0 = ratios[0];
        assert!(r0.is_finite() && r0 > 0.0);
        for r in &ratios {
            assert!((r / r0 - 1.0).abs() < 2e-3, "ratio {r} vs {r0}");
        }
        // The normalising constant is ∫ mixture · lobe (what the adjoint uses): the cheap form,
        // the product's own and a numerical integral agree.
        let integral = m.integral_with_lobe(n, COSINE_KAPPA);
        let (_, from_product) = m.product_into(n, COSINE_KAPPA, 0.0, &mut m.clone());
        let numeric = crate::sampling::chi2::integrate_sphere(
            |w| m.pdf(w) * lobe_pdf(n, COSINE_KAPPA, w),
            128,
            256,
        ) as f32;
        assert!((integral / from_product - 1.0).abs() < 1e-5);
        assert!(
            (integral / numeric - 1.0).abs() < 3e-3,
            "{integral} vs {numeric}"
        );
        assert!(
            (r0 * integral - 1.0).abs() < 3e-3,
            "1/ratio {} vs {integral}",
            1.0 / r0
        );
        // Little mass below the surface: the product's lower hemisphere holds < 10%.
        let below = crate::sampling::chi2::integrate_sphere(
            |w| if w.dot(n) < 0.0 { p.pdf(w) } else { 0.0 },
            128,
            256,
        );
        assert!(below < 0.1, "mass below the surface {below}");
        let total = crate::sampling::chi2::integrate_sphere(|w| p.pdf(w), 128, 256);
        assert!((total - 1.0).abs() < 2e-3, "integral {total}");
    }

    /// Concentrations far apart (κ = 10⁵ against the cosine's 2.2) stay finite and the
    /// sharp lobe keeps its direction.
    #[test]
    fn extreme_concentrations_stay_finite() {
        let m = VmfMixture::from_lobes(&[VmfLobe {
            mean: Vec3::new(0.0, 0.6, 0.8),
            kappa: 1e5,
            weight: 1.0,
        }])
        .unwrap();
        let p = product_with_cosine(&m, Vec3::Y, PRUNE);
        let l = p.lobe(0).unwrap();
        assert!(l.kappa.is_finite() && l.mean.is_finite());
        assert!(l.mean.dot(Vec3::new(0.0, 0.6, 0.8)) > 0.9999);
        // A lobe straight below the surface: the product still normalises.
        let down = VmfMixture::from_lobes(&[VmfLobe {
            mean: -Vec3::Y,
            kappa: 50.0,
            weight: 1.0,
        }])
        .unwrap();
        let q = product_with_cosine(&down, Vec3::Y, PRUNE);
        let s: f32 = q.lobes().map(|l| l.weight).sum();
        assert!((s - 1.0).abs() < 1e-5);
    }
}
