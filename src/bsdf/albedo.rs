//! Directional albedo of the GGX specular layer, for energy-conserving layering of the glTF
//! dielectric (albedo scaling: Kelemen & Szirmay-Kalos 2001; Kulla & Conty 2017, "Revisiting
//! Physically Based Shading at Imageworks"; the technique KHR_materials_clearcoat and
//! KHR_materials_sheen prescribe for their layers).
//!
//! With Schlick's Fresnel `F = F0 + (F90 − F0)(1 − v·h)⁵` the specular albedo is linear in F0
//! and F90: `E(μ) = F0 · A(μ, α) + F90 · B(μ, α)`, where A and B are the single-scattering
//! integrals of `D G2 / (4 μo μi) · μi` weighted by `1 − (1 − v·h)⁵` and `(1 − v·h)⁵`. They
//! are tabulated once (32 × 32 over μ and √α, stratified visible-normal quadrature, no random
//! numbers, ~10 ms) and looked up bilinearly; `E_avg = 2 ∫ E(μ) μ dμ` likewise. The diffuse base
//! under the layer is then weighted by `(1 − E(μo)) (1 − E(μi)) / (1 − E_avg)`, which is
//! reciprocal and makes the layered albedo exactly `E(μo) + ρ (1 − E(μo)) ≤ 1`.
//!
//! Written here because no crate tabulates these terms for glTF's Schlick parameterisation.

use super::microfacet::{DELTA_ALPHA, Ggx, reflect};
use glam::{Vec2, Vec3};
use std::sync::OnceLock;

const N_MU: usize = 32;
const N_R: usize = 32;
/// Strata per side of the visible-normal quadrature of each cell.
const STRATA: usize = 24;

struct Table {
    /// (A, B) at (μ_i = i / (N_MU − 1), r_j = j / (N_R − 1), α = r²), row-major in j.
    ab: Vec<[f32; 2]>,
    /// Hemispherical averages 2 ∫ (A, B) μ dμ per r_j.
    avg: Vec<[f32; 2]>,
}

fn terms_at(mu: f32, alpha: f32) -> [f32; 2] {
    let mu = mu.clamp(1e-4, 1.0);
    if alpha < DELTA_ALPHA {
        let s5 = (1.0 - mu).powi(5);
        return [1.0 - s5, s5];
    }
    let ggx = Ggx { alpha };
    let wo = Vec3::new((1.0 - mu * mu).max(0.0).sqrt(), 0.0, mu);
    let g1 = ggx.g1(wo);
    let mut ab = [0.0f64; 2];
    for y in 0..STRATA {
        for x in 0..STRATA {
            let u = Vec2::new(
                (x as f32 + 0.5) / STRATA as f32,
                (y as f32 + 0.5) / STRATA as f32,
            );
            let m = ggx.sample_visible_normal(wo, u);
            let wi = reflect(wo, m);
            if wi.z <= 0.0 {
                continue;
            }
            // Visible-normal sampling of D G2/(4 μo μi) μi: weight G2 / G1(wo).
            let w = (ggx.g2(wo, wi) / g1) as f64;
            let s5 = (1.0 - wo.dot(m).clamp(0.0, 1.0)).powi(5) as f64;
            ab[0] += (1.0 - s5) * w;
            ab[1] += s5 * w;
        }
    }
    let n = (STRATA * STRATA) as f64;
    [(ab[0] / n) as f32, (ab[1] / n) as f32]
}

fn table() -> &'static Table {
    static TABLE: OnceLock<Table> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut ab = Vec::with_capacity(N_MU * N_R);
        let mut avg = Vec::with_capacity(N_R);
        for j in 0..N_R {
            let r = j as f32 / (N_R - 1) as f32;
            let row: Vec<[f32; 2]> = (0..N_MU)
                .map(|i| terms_at(i as f32 / (N_MU - 1) as f32, r * r))
                .collect();
            // 2 ∫ f(μ) μ dμ of the piecewise-linear interpolant, exactly: per segment
            // 2 · h/6 · (f0 (2μ0 + μ1) + f1 (μ0 + 2μ1)).
            let h = 1.0 / (N_MU - 1) as f32;
            let mut a = [0.0f32; 2];
            for i in 0..N_MU - 1 {
                let (m0, m1) = (i as f32 * h, (i + 1) as f32 * h);
                for (k, slot) in a.iter_mut().enumerate() {
                    *slot +=
                        h / 3.0 * (row[i][k] * (2.0 * m0 + m1) + row[i + 1][k] * (m0 + 2.0 * m1));
                }
            }
            avg.push(a);
            ab.extend(row);
        }
        Table { ab, avg }
    })
}

/// Bilinear position of `x` ∈ [0, 1] on an `n`-point grid: (lower index, fraction).
#[inline]
fn grid(x: f32, n: usize) -> (usize, f32) {
    let t = x.clamp(0.0, 1.0) * (n - 1) as f32;
    let i = (t as usize).min(n - 2);
    (i, t - i as f32)
}

/// The specular layer's albedo terms at the tabulated resolution.
#[derive(Clone, Copy, Debug)]
pub struct SpecularAlbedo {
    /// Row of the table for this roughness, pre-interpolated in r.
    j: usize,
    fr: f32,
    /// `(A_avg, B_avg)` at this roughness.
    pub avg: [f32; 2],
}

impl SpecularAlbedo {
    /// For GGX of this α.
    pub fn new(alpha: f32) -> Self {
        let t = table();
        let (j, fr) = grid(alpha.max(0.0).sqrt(), N_R);
        let lerp =
            |a: [f32; 2], b: [f32; 2]| [a[0] + (b[0] - a[0]) * fr, a[1] + (b[1] - a[1]) * fr];
        Self {
            j,
            fr,
            avg: lerp(t.avg[j], t.avg[j + 1]),
        }
    }

    /// `(A(μ), B(μ))`: the albedo is `F0 · A + F90 · B`.
    #[inline]
    pub fn terms(&self, mu: f32) -> [f32; 2] {
        let t = table();
        let (i, fm) = grid(mu, N_MU);
        let at = |i: usize, j: usize| t.ab[j * N_MU + i];
        let (a00, a10, a01, a11) = (
            at(i, self.j),
            at(i + 1, self.j),
            at(i, self.j + 1),
            at(i + 1, self.j + 1),
        );
        let mut out = [0.0; 2];
        for (k, o) in out.iter_mut().enumerate() {
            let lo = a00[k] + (a10[k] - a00[k]) * fm;
            let hi = a01[k] + (a11[k] - a01[k]) * fm;
            *o = lo + (hi - lo) * self.fr;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A perfect reflector (F0 = F90 = 1) loses only to single-scattering masking: its albedo
    /// is ≤ 1, is 1 for a smooth surface, and falls with roughness (Kulla & Conty fig. 3: about
    /// 0.4 at α = 1 averaged over the hemisphere).
    #[test]
    fn white_layer_albedo() {
        for (alpha, lo, hi) in [(0.0f32, 0.999, 1.001), (0.25, 0.85, 1.0), (1.0, 0.35, 0.55)] {
            let s = SpecularAlbedo::new(alpha);
            let avg = s.avg[0] + s.avg[1];
            assert!((lo..=hi).contains(&avg), "α {alpha}: E_avg {avg}");
            for mu in [0.01f32, 0.3, 1.0] {
                let [a, b] = s.terms(mu);
                assert!(
                    a >= 0.0 && b >= 0.0 && a + b <= 1.0 + 1e-4,
                    "α {alpha} μ {mu}: {a} {b}"
                );
            }
        }
    }

    /// The table agrees with a direct high-resolution quadrature between its nodes.
    #[test]
    fn interpolation_matches_direct_quadrature() {
        for (mu, r) in [(0.37f32, 0.41f32), (0.9, 0.07), (0.05, 0.8)] {
            let direct = terms_at(mu, r * r);
            let table = SpecularAlbedo::new(r * r).terms(mu);
            for k in 0..2 {
                assert!(
                    (direct[k] - table[k]).abs() < 0.01,
                    "μ {mu} r {r}: {direct:?} vs {table:?}"
                );
            }
        }
    }
}
