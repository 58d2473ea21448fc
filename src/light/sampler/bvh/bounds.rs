//! The bounds of emitters and of groups of them (see the [module docs](super)): [`LightBounds`]
//! with its angles spelled out, `Prim` with them as cosines and sines for the build, and the
//! tree's `Node`, whose importance at a receiver is the scalar reference of the blocks' one.

use super::{COUNT_SHIFT, FIRST_MASK, LEAF};
use crate::color::luminance;
use crate::light::{Light, LightSet};
use crate::scene::Scene;
use glam::{Vec3, Vec3A};
use std::f32::consts::{FRAC_PI_2, PI};

/// Importances are clamped here so that the sum of two siblings stays finite.
pub(super) const MAX_IMPORTANCE: f32 = 1e30;
/// Floor of the clamped squared distance (only reached when a receiver sits on a point light).
pub(super) const MIN_DIST2: f32 = 1e-20;

/// Bounds of one emitter or of a group of emitters (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LightBounds {
    pub lo: Vec3,
    pub hi: Vec3,
    /// Total power Φ (luminance-weighted watts).
    pub phi: f32,
    /// Mean emission direction (unit).
    pub axis: Vec3,
    /// Every normal lies within this angle of `axis` (radians, 0..=π).
    pub theta_o: f32,
    /// Emission reaches at most this far beyond a normal (radians, 0..=π/2).
    pub theta_e: f32,
}

impl LightBounds {
    /// Bounds that accept a possibly degenerate description and make it safe: a non-finite or
    /// zero axis becomes an omnidirectional cone, angles are clamped, a non-finite or negative
    /// power becomes 0. θe beyond π/2 is folded into an omnidirectional cone, so that θe ≤ π/2
    /// holds everywhere (the importance relies on cos θe ≥ 0).
    pub fn new(lo: Vec3, hi: Vec3, phi: f32, axis: Vec3, theta_o: f32, theta_e: f32) -> Self {
        let a = axis.normalize_or_zero();
        let (axis, mut theta_o) = if a == Vec3::ZERO || !a.is_finite() {
            (Vec3::Z, PI)
        } else {
            (a, theta_o.clamp(0.0, PI))
        };
        let mut theta_e = if theta_e.is_finite() {
            theta_e.clamp(0.0, PI)
        } else {
            FRAC_PI_2
        };
        if theta_e > FRAC_PI_2 {
            theta_o = PI;
            theta_e = FRAC_PI_2;
        }
        if theta_o.is_nan() {
            theta_o = PI;
        }
        let phi = if phi.is_finite() && phi > 0.0 {
            phi
        } else {
            0.0
        };
        Self {
            lo: lo.min(hi),
            hi: hi.max(lo),
            phi,
            axis,
            theta_o,
            theta_e,
        }
    }

    /// The bounds of `light`, or `None` for lights at infinity (directional, environment),
    /// which the hierarchy does not hold.
    pub fn of_light(set: &LightSet, light: &Light, scene: &Scene) -> Option<Self> {
        let phi = set.power(light, scene);
        match *light {
            Light::Triangle {
                triangle,
                two_sided,
                ..
            } => {
                let [a, b, c] = scene.mesh.vertices(triangle as usize);
                // The emitting side, as `LightSet::sample_li` defines it.
                let n = (b - a).cross(c - a);
                let theta_o = if two_sided { PI } else { 0.0 };
                Some(Self::new(
                    a.min(b).min(c),
                    a.max(b).max(c),
                    phi,
                    n,
                    theta_o,
                    FRAC_PI_2,
                ))
            }
            Light::Point { position, .. } => {
                Some(Self::new(position, position, phi, Vec3::Z, PI, FRAC_PI_2))
            }
            Light::Spot {
                position,
                direction,
                intensity,
                cos_inner,
                cos_outer,
            } => {
                // Emission is zero from θ_outer on and full inside θ_inner (see
                // `spot_falloff`); an inner cone wider than the outer one collapses onto it.
                let outer = cos_outer.clamp(-1.0, 1.0).acos();
                let inner = cos_inner.clamp(-1.0, 1.0).acos().min(outer);
                let phi = 4.0 * PI * luminance(intensity);
                Some(Self::new(
                    position,
                    position,
                    phi,
                    direction,
                    inner,
                    outer - inner,
                ))
            }
            Light::Directional { .. } | Light::Environment => None,
        }
    }

    /// The union of two bounds. A side without power is ignored entirely: it can light
    /// nothing, so the union need not contain it.
    pub fn union(&self, other: &Self) -> Self {
        if !(other.phi > 0.0) {
            return *self;
        }
        if !(self.phi > 0.0) {
            return *other;
        }
        let (axis, theta_o) = cone_union(self.axis, self.theta_o, other.axis, other.theta_o);
        Self {
            lo: self.lo.min(other.lo),
            hi: self.hi.max(other.hi),
            phi: self.phi + other.phi,
            axis,
            theta_o,
            theta_e: self.theta_e.max(other.theta_e),
        }
    }

    /// The importance of these bounds for a receiver at `p` with normal `n` (see the module
    /// docs). Mostly for tests; the hierarchy evaluates its compact nodes.
    pub fn importance(&self, p: Vec3, n: Vec3) -> f32 {
        Node::interior(self, 0).importance(p, n)
    }
}

/// The smallest cone holding both cones (axis, half-angle); the axes are unit vectors.
fn cone_union(a: Vec3, theta_a: f32, b: Vec3, theta_b: f32) -> (Vec3, f32) {
    if theta_a >= PI || theta_b >= PI {
        return (a, PI);
    }
    let d = angle_between(a, b);
    if d + theta_b <= theta_a {
        return (a, theta_a);
    }
    if d + theta_a <= theta_b {
        return (b, theta_b);
    }
    // The union spans from a's far edge to b's far edge: half of that is the new half-angle,
    // and the axis turns from a towards b until it sits in the middle.
    let theta = 0.5 * (theta_a + d + theta_b);
    if theta >= PI {
        return (a, PI);
    }
    let turn = theta - theta_a;
    let perp = b - a * a.dot(b);
    let v = if perp.length_squared() > 1e-12 {
        perp.normalize()
    } else {
        // Opposite axes: any perpendicular turns a towards b.
        a.any_orthonormal_vector()
    };
    let (s, c) = turn.sin_cos();
    let axis = (a * c + v * s).normalize_or_zero();
    if axis == Vec3::ZERO || !axis.is_finite() {
        return (a, PI);
    }
    // A little slack against rounding in the rotated axis keeps the union conservative.
    (axis, (theta + 1e-5).min(PI))
}

/// The angle between two unit vectors, accurate near 0 and π (unlike `acos` of the dot).
fn angle_between(a: Vec3, b: Vec3) -> f32 {
    if a.dot(b) < 0.0 {
        PI - 2.0 * ((a + b).length() * 0.5).min(1.0).asin()
    } else {
        2.0 * ((a - b).length() * 0.5).min(1.0).asin()
    }
}

/// One node of the hierarchy while it is built (and the scalar reference of the importance
/// that [`Block`](super::layout::Block) computes four at a time): one 64-byte cache line.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub(super) struct Node {
    pub(super) centre: [f32; 3],
    /// Radius of the bounding sphere, |half|.
    pub(super) radius: f32,
    /// Half the box's extent.
    pub(super) half: [f32; 3],
    pub(super) phi: f32,
    pub(super) axis: [f32; 3],
    pub(super) cos_o: f32,
    pub(super) sin_o: f32,
    pub(super) cos_e: f32,
    /// Interior: `(count − 1) << COUNT_SHIFT | first`, its 2–4 children `nodes[first..]`
    /// (while building, binary: the first of two children, the second following it). Leaf:
    /// `LEAF | (count − 1) << COUNT_SHIFT | first`, its lights the sorted lights from
    /// `first` (in a light's own node: its index).
    pub(super) child: u32,
}

impl Node {
    /// A node from a box, a power and a cone given by its cosines.
    fn new(
        lo: Vec3,
        hi: Vec3,
        phi: f32,
        axis: Vec3,
        (cos_o, sin_o): (f32, f32),
        cos_e: f32,
        child: u32,
    ) -> Self {
        let half = (0.5 * (hi - lo)).max(Vec3::ZERO);
        Self {
            centre: (0.5 * (lo + hi)).to_array(),
            radius: half.length(),
            half: half.to_array(),
            phi,
            axis: axis.to_array(),
            cos_o,
            sin_o: if cos_o <= -1.0 { 0.0 } else { sin_o.max(0.0) },
            cos_e: cos_e.max(0.0),
            child,
        }
    }

    pub(super) fn interior(b: &LightBounds, child: u32) -> Self {
        Self::new(
            b.lo,
            b.hi,
            b.phi,
            b.axis,
            (cos_of(b.theta_o), sin_of(b.theta_o)),
            cos_of(b.theta_e),
            child,
        )
    }

    #[inline]
    pub(super) fn is_leaf(&self) -> bool {
        self.child & LEAF != 0
    }

    /// An interior node's children or a leaf's lights: (first index, count).
    #[inline]
    pub(super) fn range(&self) -> (usize, usize) {
        (
            (self.child & FIRST_MASK) as usize,
            (((self.child & !LEAF) >> COUNT_SHIFT) + 1) as usize,
        )
    }

    /// The importance of the node for a receiver at `p` with normal `n` (zero: no receiver
    /// term). See the module docs.
    #[inline]
    fn importance(&self, p: Vec3, n: Vec3) -> f32 {
        self.importance_for(&Receiver::new(p, n))
    }

    /// The importance, computed without data-dependent branches (they mispredict): every
    /// case is evaluated and the right one selected.
    #[inline]
    pub(super) fn importance_for(&self, r: &Receiver) -> f32 {
        let centre = Vec3::from(self.centre);
        let half = Vec3::from(self.half);
        let axis = Vec3::from(self.axis);
        let d = r.p - centre; // from the node towards the receiver
        let dist2 = d.length_squared();
        let dist = dist2.sqrt();
        // The whole box behind the receiver's tangent plane?
        let behind_receiver = r.has_normal && half.dot(r.n_abs) <= d.dot(r.n);
        // The receiver behind every emitter's front half-space? With every normal within θo
        // < π/2 of the axis and D = max over the box of (p − q)·axis ≤ 0, (p − q)·normal is
        // at most D cos θo + |p − q| sin θo; emission needs it positive (θe ≤ π/2).
        let front = d.dot(axis) + half.dot(axis.abs());
        let behind_emitter = self.cos_o > 0.0
            && front <= 0.0
            && front * self.cos_o + (dist + self.radius) * self.sin_o <= 0.0;
        let r2 = self.radius * self.radius;
        let inside = !(dist2 > r2);

        // 1/d² runs beside √d² (the traversal waits on this chain at every level).
        let inv_dist2 = 1.0 / dist2;
        let inv_dist = dist * inv_dist2;
        let sin_b = (self.radius * inv_dist).min(1.0);
        let cos_b = (1.0 - r2 * inv_dist2).max(0.0).sqrt();
        // Emitter orientation: θ' = max(0, θw − θo − θb), zero beyond θe.
        let cos_w = (axis.dot(d) * inv_dist).clamp(-1.0, 1.0);
        let sin_w = (1.0 - cos_w * cos_w).max(0.0).sqrt();
        let within_o = cos_w >= self.cos_o;
        let cos_x = if within_o {
            1.0
        } else {
            cos_w * self.cos_o + sin_w * self.sin_o
        };
        let sin_x = if within_o {
            0.0
        } else {
            sin_w * self.cos_o - cos_w * self.sin_o
        };
        let cos_p = if cos_x >= cos_b {
            1.0
        } else {
            cos_x * cos_b + sin_x * sin_b
        };
        // Receiver: θ'_i = max(0, θi − θb), nothing from behind the tangent plane.
        let cos_i = (-r.n.dot(d) * inv_dist).clamp(-1.0, 1.0);
        let sin_i = (1.0 - cos_i * cos_i).max(0.0).sqrt();
        let cos_ip = if cos_i >= cos_b || !r.has_normal {
            1.0
        } else {
            cos_i * cos_b + sin_i * sin_b
        };
        let outside = self.phi * cos_p.max(0.0) * cos_ip * inv_dist2.min(1.0 / MIN_DIST2);
        // Inside the bounding sphere no angle can be bounded.
        let within = self.phi / r2.max(MIN_DIST2);
        let zero = !(self.phi > 0.0)
            || !(dist2 < f32::INFINITY)
            || behind_receiver
            || behind_emitter
            || (!inside && (cos_p < self.cos_e || !(cos_ip > 0.0)));
        let importance = if inside { within } else { outside };
        if zero || !(importance > 0.0) {
            0.0
        } else {
            importance.min(MAX_IMPORTANCE)
        }
    }
}

/// A shading point as the importance reads it.
#[derive(Clone, Copy, Debug)]
pub(super) struct Receiver {
    pub(super) p: Vec3,
    pub(super) n: Vec3,
    pub(super) n_abs: Vec3,
    pub(super) has_normal: bool,
}

impl Receiver {
    #[inline]
    pub(super) fn new(p: Vec3, n: Vec3) -> Self {
        Self {
            p,
            n,
            n_abs: n.abs(),
            has_normal: n != Vec3::ZERO,
        }
    }
}

/// An emitter (or a cluster of emitters) during the build: everything a node needs, with the
/// cone as cosine and sine.
#[derive(Clone, Copy, Debug)]
pub(super) struct Prim {
    pub(super) lo: Vec3A,
    pub(super) hi: Vec3A,
    pub(super) axis: Vec3A,
    pub(super) phi: f32,
    pub(super) cos_o: f32,
    /// sin θo, kept apart: near θo = 0 the cosine cannot resolve the angle in `f32`.
    pub(super) sin_o: f32,
    pub(super) cos_e: f32,
    /// The light index (a cluster: its index).
    pub(super) light: u32,
}

/// cos θ, exact for the angles emitters usually have.
#[inline]
fn cos_of(theta: f32) -> f32 {
    if theta == 0.0 {
        1.0
    } else if theta >= PI {
        -1.0
    } else if theta == FRAC_PI_2 {
        0.0
    } else {
        theta.cos()
    }
}

/// sin θ for θ in [0, π], exact for the angles emitters usually have.
#[inline]
fn sin_of(theta: f32) -> f32 {
    if theta == 0.0 || theta >= PI {
        0.0
    } else if theta == FRAC_PI_2 {
        1.0
    } else {
        theta.sin().max(0.0)
    }
}

impl Prim {
    pub(super) fn new(b: &LightBounds, light: u32) -> Self {
        Self {
            lo: b.lo.into(),
            hi: b.hi.into(),
            axis: b.axis.into(),
            phi: b.phi,
            cos_o: cos_of(b.theta_o),
            sin_o: sin_of(b.theta_o),
            cos_e: cos_of(b.theta_e).max(0.0),
            light,
        }
    }

    /// Twice the centroid (the factor ½ does not change any split).
    #[inline]
    pub(super) fn centroid2(&self) -> Vec3A {
        self.lo + self.hi
    }

    /// A conservative union of `ps`: the cone about the power-weighted mean axis A whose
    /// half-angle is the largest angle between A and a member's axis plus the largest member
    /// θo (a little wider than the tightest cone when the members' θo differ), from the
    /// largest chord |A − axis| so that it costs two or three trigonometric calls in all.
    /// Members without power are ignored (as by [`LightBounds::union`]) unless all lack it.
    pub(super) fn union_of<'a>(ps: impl Iterator<Item = &'a Prim> + Clone, id: u32) -> Prim {
        let first = ps.clone().next().copied();
        let powered = ps.filter(|p| p.phi > 0.0);
        let mut u = Prim {
            lo: Vec3A::splat(f32::INFINITY),
            hi: Vec3A::splat(f32::NEG_INFINITY),
            axis: Vec3A::ZERO,
            phi: 0.0,
            cos_o: 1.0,
            sin_o: 0.0,
            cos_e: 1.0,
            light: id,
        };
        let mut axis_sum = Vec3A::ZERO;
        let (mut widest_cos, mut widest_sin) = (1.0f32, 0.0f32);
        for p in powered.clone() {
            u.lo = u.lo.min(p.lo);
            u.hi = u.hi.max(p.hi);
            u.phi += p.phi;
            axis_sum += p.axis * p.phi;
            u.cos_e = u.cos_e.min(p.cos_e);
            if p.cos_o < widest_cos {
                (widest_cos, widest_sin) = (p.cos_o, p.sin_o);
            }
        }
        if !(u.phi > 0.0) {
            return Prim {
                light: id,
                ..first.expect("a union of at least one emitter")
            };
        }
        let len = axis_sum.length();
        if !(len > 1e-6 * u.phi && len.is_finite()) || widest_cos <= -1.0 {
            u.axis = if len > 0.0 && len.is_finite() {
                axis_sum / len
            } else {
                Vec3A::Z
            };
            (u.cos_o, u.sin_o) = (-1.0, 0.0);
            return u;
        }
        u.axis = axis_sum / len;
        let chord = powered
            .map(|p| (u.axis - p.axis).length())
            .fold(0.0f32, f32::max);
        let spread = 2.0 * (0.5 * chord).min(1.0).asin();
        let theta_o = if widest_sin == 0.0 && widest_cos > 0.0 {
            0.0
        } else {
            widest_sin.atan2(widest_cos)
        };
        // A little slack against rounding keeps the cone conservative.
        let theta = spread + theta_o + if spread > 0.0 { 1e-6 } else { 0.0 };
        if theta >= PI {
            (u.cos_o, u.sin_o) = (-1.0, 0.0);
        } else if theta > 0.0 {
            (u.sin_o, u.cos_o) = theta.sin_cos();
        }
        u
    }

    /// The traversal node of these bounds.
    pub(super) fn node(&self, child: u32) -> Node {
        Node::new(
            self.lo.into(),
            self.hi.into(),
            self.phi,
            self.axis.into(),
            (self.cos_o, self.sin_o),
            self.cos_e,
            child,
        )
    }

    /// The same bounds with the angles spelled out.
    pub(super) fn bounds(&self) -> LightBounds {
        LightBounds {
            lo: self.lo.into(),
            hi: self.hi.into(),
            phi: self.phi,
            axis: self.axis.into(),
            theta_o: if self.cos_o <= -1.0 {
                PI
            } else {
                self.sin_o.atan2(self.cos_o)
            },
            theta_e: self.cos_e.clamp(0.0, 1.0).acos(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cone_union_contains_both() {
        let cases = [
            (Vec3::Z, 0.1, Vec3::X, 0.2),
            (Vec3::Z, 0.0, Vec3::NEG_Z, 0.0),
            (Vec3::Z, 1.0, Vec3::new(0.0, 0.1, 1.0).normalize(), 0.05),
            (Vec3::Y, 0.3, Vec3::new(1.0, -1.0, 0.3).normalize(), 1.2),
        ];
        for (a, ta, b, tb) in cases {
            let (w, t) = cone_union(a, ta, b, tb);
            assert!((w.length() - 1.0).abs() < 1e-5);
            assert!(
                angle_between(w, a) + ta <= t + 1e-5,
                "{a} {ta} {b} {tb}: {w} {t}"
            );
            assert!(
                angle_between(w, b) + tb <= t + 1e-5,
                "{a} {ta} {b} {tb}: {w} {t}"
            );
            assert!(t <= PI);
        }
        // Nested cones keep the wider one.
        let (w, t) = cone_union(Vec3::Z, 1.0, Vec3::new(0.0, 0.1, 1.0).normalize(), 0.05);
        assert_eq!((w, t), (Vec3::Z, 1.0));
    }

    #[test]
    fn clamp_uses_the_squared_radius() {
        // A node of radius 0.1 (half-diagonal) seen from 0.2 away: outside its sphere, so the
        // importance is Φ/d² = 25 Φ — not Φ/max(d², 0.1) = 10 Φ (the unsquared clamp).
        let h = 0.1 / 3f32.sqrt();
        let b = LightBounds::new(Vec3::splat(-h), Vec3::splat(h), 1.0, Vec3::Z, PI, FRAC_PI_2);
        let imp = b.importance(Vec3::new(0.0, 0.0, 0.2), Vec3::ZERO);
        assert!((imp - 25.0).abs() < 1e-3, "{imp}");
        // Inside the sphere: Φ / r².
        let imp = b.importance(Vec3::new(0.0, 0.0, 0.05), Vec3::ZERO);
        assert!((imp - 100.0).abs() < 1e-2, "{imp}");
    }
}
