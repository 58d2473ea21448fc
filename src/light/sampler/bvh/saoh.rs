//! The surface-area-orientation heuristic (SAOH) of Conty Estevez & Kulla §4.4, which arranges
//! the clusters at the top of the tree (see the [module docs](super)).

use super::bounds::Prim;
use super::build::ceil_log2;
use glam::Vec3A;
use std::f32::consts::{FRAC_PI_2, PI};

/// Buckets per axis for the SAOH split search.
const BUCKETS: usize = 12;

/// Nodes with more lights estimate the split heuristic from a regular subsample of about this
/// many (the partition itself is exact).
const BIN_SAMPLES: usize = 1024;

/// What the SAOH needs of a group of emitters, accumulated without trigonometry.
#[derive(Clone, Copy, Debug)]
struct Bucket {
    count: u32,
    lo: Vec3A,
    hi: Vec3A,
    phi: f32,
    /// Σ Φ·axis: the mean emission direction.
    axis_sum: Vec3A,
    /// The box of the axes of the powered emitters.
    axis_lo: Vec3A,
    axis_hi: Vec3A,
    /// The widest θo and θe of the powered emitters, as cosines and (after
    /// [`Bucket::finish`]) sines, and θe itself.
    cos_o: f32,
    sin_o: f32,
    cos_e: f32,
    sin_e: f32,
    theta_e: f32,
}

impl Bucket {
    const EMPTY: Bucket = Bucket {
        count: 0,
        lo: Vec3A::splat(f32::INFINITY),
        hi: Vec3A::splat(f32::NEG_INFINITY),
        phi: 0.0,
        axis_sum: Vec3A::ZERO,
        axis_lo: Vec3A::splat(f32::INFINITY),
        axis_hi: Vec3A::splat(f32::NEG_INFINITY),
        cos_o: 1.0,
        sin_o: 0.0,
        cos_e: 1.0,
        sin_e: 0.0,
        theta_e: 0.0,
    };

    #[inline]
    fn add(&mut self, p: &Prim) {
        self.count += 1;
        self.lo = self.lo.min(p.lo);
        self.hi = self.hi.max(p.hi);
        if p.phi > 0.0 {
            self.phi += p.phi;
            self.axis_sum += p.axis * p.phi;
            self.axis_lo = self.axis_lo.min(p.axis);
            self.axis_hi = self.axis_hi.max(p.axis);
            self.cos_o = self.cos_o.min(p.cos_o);
            self.cos_e = self.cos_e.min(p.cos_e);
        }
    }

    /// Derives the sines and θe once all emitters are added.
    #[inline]
    fn finish(&mut self) {
        self.sin_o = (1.0 - self.cos_o * self.cos_o).max(0.0).sqrt();
        self.sin_e = (1.0 - self.cos_e * self.cos_e).max(0.0).sqrt();
        self.theta_e = fast_acos(self.cos_e);
    }

    #[inline]
    fn merge(&mut self, b: &Bucket) {
        self.count += b.count;
        self.lo = self.lo.min(b.lo);
        self.hi = self.hi.max(b.hi);
        self.phi += b.phi;
        self.axis_sum += b.axis_sum;
        self.axis_lo = self.axis_lo.min(b.axis_lo);
        self.axis_hi = self.axis_hi.max(b.axis_hi);
        if b.cos_o < self.cos_o {
            self.cos_o = b.cos_o;
            self.sin_o = b.sin_o;
        }
        if b.cos_e < self.cos_e {
            self.cos_e = b.cos_e;
            self.sin_e = b.sin_e;
            self.theta_e = b.theta_e;
        }
    }

    /// The SAOH cost of the group: Φ · M_Ω · area (of the box widened by `pad`) · `k_r`.
    #[inline]
    fn cost(&self, pad: f32, k_r: f32) -> f32 {
        if !(self.phi > 0.0) {
            return 0.0;
        }
        let e = (self.hi - self.lo).max(Vec3A::ZERO) + Vec3A::splat(pad);
        let area = 2.0 * (e.x * e.y + e.y * e.z + e.z * e.x);
        // A cone about the mean axis: every axis in the box is within θs of it, so the cone
        // of half-angle θs + max θo holds every member's cone.
        let len2 = self.axis_sum.length_squared();
        let cos_o = if len2 > 1e-12 * self.phi * self.phi && self.cos_o > -1.0 {
            let a = self.axis_sum * len2.sqrt().recip();
            let cos_s = (a * self.axis_lo)
                .min(a * self.axis_hi)
                .element_sum()
                .clamp(-1.0, 1.0);
            if cos_s + self.cos_o <= 0.0 {
                -1.0
            } else {
                let sin_s = (1.0 - cos_s * cos_s).max(0.0).sqrt();
                cos_s * self.cos_o - sin_s * self.sin_o
            }
        } else {
            -1.0
        };
        self.phi * orientation_measure(cos_o, self.cos_e, self.sin_e, self.theta_e) * area * k_r
    }
}

/// M_Ω of Conty Estevez & Kulla (eq. 1): the solid angle of the cone θo plus the solid angle of
/// the band from θo to θw = min(θo + θe, π) weighted by cos(θ − θo),
///
/// ```text
/// M_Ω = 2π (1 − cos θo) + π/2 · (2 (θw − θo) sin θo + cos θo − cos(2θw − θo)),
/// ```
///
/// from cos θo, cos θe, sin θe and θe without trigonometric calls (a polynomial arccos where the band
/// wraps around the sphere).
#[inline]
fn orientation_measure(cos_o: f32, cos_e: f32, sin_e: f32, theta_e: f32) -> f32 {
    let sin_o = (1.0 - cos_o * cos_o).max(0.0).sqrt();
    let cap = 2.0 * PI * (1.0 - cos_o);
    if cos_o + cos_e > 0.0 {
        // θo + θe < π: θw − θo = θe and cos(2θw − θo) = cos(θo + 2θe).
        let (cos_2e, sin_2e) = (2.0 * cos_e * cos_e - 1.0, 2.0 * sin_e * cos_e);
        let cos_far = cos_o * cos_2e - sin_o * sin_2e;
        cap + FRAC_PI_2 * (2.0 * theta_e * sin_o + cos_o - cos_far)
    } else {
        // θw = π: cos(2π − θo) = cos θo.
        cap + PI * (PI - fast_acos(cos_o)) * sin_o
    }
}

/// arccos to about 1e-4 radians (Abramowitz & Stegun 4.4.45), for the build heuristic only.
#[inline]
fn fast_acos(x: f32) -> f32 {
    let a = x.abs().min(1.0);
    let r =
        (1.0 - a).sqrt() * (1.570_728_8 + a * (-0.212_114_4 + a * (0.074_261 - a * 0.018_729_3)));
    if x < 0.0 { PI - r } else { r }
}

/// Reorders `prims` into two non-empty groups and returns the size of the first. Leaves of
/// the result must sit no deeper than `max_depth`.
pub(super) fn split(prims: &mut [Prim], depth: u32, max_depth: u32) -> usize {
    let n = prims.len();
    // Large nodes estimate the heuristic from a regular subsample; the partition is exact.
    let stride = n.div_ceil(BIN_SAMPLES);
    let (mut clo, mut chi) = (Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY));
    let (mut lo, mut hi) = (clo, chi);
    for p in prims.iter().step_by(stride) {
        let c = p.centroid2();
        clo = clo.min(c);
        chi = chi.max(c);
        lo = lo.min(p.lo);
        hi = hi.max(p.hi);
    }
    let extent = chi - clo;
    // Would an SAOH split (children of up to n − 1 lights) risk leaves deeper than the trails
    // can hold? Then split in half, which keeps every leaf within ⌈log₂ n⌉ more levels.
    let balanced = depth + 1 + ceil_log2(n - 1) > max_depth;
    if !balanced
        && extent.max_element() > 0.0
        && let Some(mid) = saoh_split(prims, stride, clo, extent, lo, hi)
    {
        return mid;
    }
    // Median along the widest centroid axis (any order if they all coincide).
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    let mid = n / 2;
    if extent.max_element() > 0.0 {
        prims.select_nth_unstable_by(mid, |a, b| {
            a.centroid2()[axis].total_cmp(&b.centroid2()[axis])
        });
    }
    mid
}

/// The SAOH split over `BUCKETS` buckets per axis (the statistics from every `stride`-th
/// light), or `None` if no bucket boundary separates them.
fn saoh_split(
    prims: &mut [Prim],
    stride: usize,
    clo: Vec3A,
    extent: Vec3A,
    lo: Vec3A,
    hi: Vec3A,
) -> Option<usize> {
    // Small nodes get fewer buckets: the per-node cost of the sweep dominates down there.
    let nb = (prims.len().div_ceil(stride) / 2).clamp(2, BUCKETS);
    let nbf = nb as f32;
    let scale = Vec3A::select(
        extent.cmpgt(Vec3A::ZERO),
        Vec3A::splat(nbf) / extent,
        Vec3A::ZERO,
    );
    let top = Vec3A::splat(nbf - 1.0);
    let mut buckets = [[Bucket::EMPTY; BUCKETS]; 3];
    for p in prims.iter().step_by(stride) {
        let b = ((p.centroid2() - clo) * scale).max(Vec3A::ZERO).min(top);
        buckets[0][b.x as usize].add(p);
        buckets[1][b.y as usize].add(p);
        buckets[2][b.z as usize].add(p);
    }
    for b in buckets.iter_mut().flat_map(|a| a[..nb].iter_mut()) {
        b.finish();
    }
    let node_extent = (hi - lo).max(Vec3A::ZERO);
    let max_extent = node_extent.max_element();
    // Widening every box a little keeps the areas of flat or collinear groups informative.
    let pad = 1e-3 * max_extent.max(f32::MIN_POSITIVE);
    let mut best: Option<(f32, usize, usize)> = None;
    for axis in 0..3 {
        if !(extent[axis] > 0.0) {
            continue;
        }
        let k_r = if node_extent[axis] > 0.0 {
            max_extent / node_extent[axis]
        } else {
            1.0
        };
        let b = &buckets[axis][..nb];
        // Cost of everything right of each boundary, swept from the right.
        let mut right_cost = [0.0f32; BUCKETS];
        let mut right_count = [0u32; BUCKETS];
        let mut acc = Bucket::EMPTY;
        for i in (1..nb).rev() {
            acc.merge(&b[i]);
            right_cost[i] = acc.cost(pad, k_r);
            right_count[i] = acc.count;
        }
        let mut acc = Bucket::EMPTY;
        for i in 0..nb - 1 {
            acc.merge(&b[i]);
            if acc.count == 0 || right_count[i + 1] == 0 {
                continue;
            }
            let cost = acc.cost(pad, k_r) + right_cost[i + 1];
            if best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, i));
            }
        }
    }
    let (_, axis, boundary) = best?;
    // Partition: buckets ≤ boundary first.
    let (c0, s, t) = (clo[axis], scale[axis], top[axis]);
    let left = |p: &Prim| ((p.centroid2()[axis] - c0) * s).max(0.0).min(t) as usize <= boundary;
    let mut i = 0;
    let mut j = prims.len();
    while i < j {
        if left(&prims[i]) {
            i += 1;
        } else {
            j -= 1;
            prims.swap(i, j);
        }
    }
    (i > 0 && i < prims.len()).then_some(i)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orientation_measure_matches_closed_forms() {
        // A Lambertian emitter (θo = 0, θe = π/2): π. A point light (θo = π): 4π.
        assert!((orientation_measure(1.0, 0.0, 1.0, FRAC_PI_2) - PI).abs() < 1e-5);
        assert!((orientation_measure(-1.0, 0.0, 1.0, FRAC_PI_2) - 4.0 * PI).abs() < 1e-3);
        // A bare cone (θe = 0): its solid angle.
        let t: f32 = 0.7;
        assert!(
            (orientation_measure(t.cos(), 1.0, 0.0, 0.0) - 2.0 * PI * (1.0 - t.cos())).abs() < 1e-5
        );
        // Against a numeric integral of the definition.
        for (to, te) in [(0.3f32, 0.9f32), (1.2, 1.5), (2.5, 1.0)] {
            let tw = (to + te).min(PI);
            let steps = 20000;
            let mut m = 0.0f64;
            for i in 0..steps {
                let th = (i as f64 + 0.5) / steps as f64 * tw as f64;
                let w = if th < to as f64 {
                    1.0
                } else {
                    (th - to as f64).cos()
                };
                m += w * th.sin() * 2.0 * std::f64::consts::PI * tw as f64 / steps as f64;
            }
            let got = orientation_measure(to.cos(), te.cos(), te.sin(), te) as f64;
            assert!((got - m).abs() < 2e-3 * m, "θo {to} θe {te}: {got} vs {m}");
        }
    }

    #[test]
    fn fast_acos_is_close() {
        for i in 0..=200 {
            let x = -1.0 + i as f32 / 100.0;
            assert!((fast_acos(x) - x.acos()).abs() < 1e-4, "{x}");
        }
    }
}
