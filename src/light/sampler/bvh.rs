//! The light hierarchy behind `light_sampler = "bvh"`: a bounding-volume hierarchy over
//! every emitter with a position (emissive triangles, point and spot lights) that picks a light
//! with a probability that follows an upper bound on its contribution to the shading point.
//!
//! # Model
//!
//! Conty Estevez & Kulla, "Importance Sampling of Many Lights with Adaptive Tree Splitting"
//! (Proc. ACM Comput. Graph. Interact. Tech. 1(2), 2018), as refined by pbrt-v4 (§12.6.3,
//! `BVHLightSampler`). Every node bounds the emitters below it by [`LightBounds`]:
//!
//! - a box that holds every emitting point;
//! - Φ, the total emitted power (luminance-weighted watts, [`LightSet::power`]; a spot light
//!   counts as the point light of the same intensity, 4π·I, because its cone is carried by the
//!   orientation bounds and would otherwise be counted twice);
//! - an orientation cone: every surface normal (or spot axis) lies within θo of `axis`, and no
//!   light leaves an emitter at more than θe from its normal (π/2 for Lambertian emitters; the
//!   penumbra θ_outer − θ_inner for spots). Two-sided emitters and point lights have θo = π.
//!
//! # Importance (the weight of a node at a receiver)
//!
//! With the node's bounding sphere (centre c, radius r), d = |p − c| and θb the half-angle the
//! sphere subtends at p, the angle between `axis` and the direction c → p is reduced by θo and
//! θb (the most favourable orientation of any emitter towards any point of the sphere) to θ';
//! beyond θe nothing reaches p. The receiver's cosine is bounded the same way, with the angle
//! between its normal and p → c reduced by θb:
//!
//! ```text
//! importance = Φ · cos θ' · max(0, cos θ'_i) / max(d², r²)          (0 if θ' > θe)
//! ```
//!
//! The squared distance is clamped against the *squared* radius (pbrt-v4 compares d² with the
//! unsquared half-diagonal, which depends on the scene's units). A receiver inside a node's
//! sphere gets Φ / r² with no angular factors: nothing can be bounded there. A receiver normal
//! of zero (a surface that transmits, lit from both sides) drops the receiver term. The bounds
//! are conservative, so an importance of zero means that no emitter below the node can light
//! the receiver.
//!
//! # Sampling
//!
//! The tree is 8 wide (a binary tree collapsed three levels at a time), each node's children
//! stored side by side in one block of plain `f32` arrays, so that their eight importances
//! are computed at once with SIMD; a leaf holds up to 8 lights, stored the same way. From the
//! root, a child is chosen in proportion to its importance with one uniform number that is
//! rescaled to [0, 1) after every choice, down to a light of a leaf, chosen among in
//! proportion to the lights' own importances. The probability of the light reached is the
//! product of the choices. [`LightBvh::pmf`] retraces the same path from a light's *bit
//! trail* (3 bits per level: the child taken; stored per light, terminated by a 1 bit) and
//! multiplies the same numbers in the same order, so it returns exactly the probability
//! `sample` returned.
//!
//! If no child of the root has positive importance, no light can reach the receiver:
//! `sample` gives `None` and `pmf` 0. If deeper down all children of a node (or all lights of
//! a leaf) have zero importance — the parent's looser bound let the receiver in — the choice
//! falls back to power, so that the probabilities of all lights still sum to one; such lights
//! cannot contribute, so this costs a wasted sample but no bias.
//!
//! # Build
//!
//! In the manner of HLBVH (Pantaleoni & Luebke 2010): the lights are sorted (radix sort)
//! along a 39-bit Morton curve of their centroids with the way they face (6 classes: the
//! dominant axis of the normal and its sign; a 7th for omnidirectional emitters) inserted
//! below the top octree level, and cut at the highest differing bit of that key
//! into cells of at most 64 lights. The top of the tree arranges these clusters top-down by
//! the surface-area-orientation heuristic (SAOH) of Conty Estevez & Kulla §4.4, choosing the
//! lowest cost among 12 buckets per axis of the cluster centroids: cost = Σ over both sides
//! of Φ · M_Ω · area · K_r, with the orientation measure M_Ω (the cosine-weighted solid angle
//! of the cone θo widened by θe) and the regulariser K_r = (longest extent / extent along the
//! split axis) against thin slabs. Nodes of more than 1024 clusters estimate the buckets from
//! a regular subsample. Inside a cluster the tree follows the Morton splits down to leaves of
//! at most 8 lights. Bucket and leaf cones are conservative cones about the power-weighted
//! mean normal, computed without trigonometry; the cones of interior nodes are exact unions
//! of their children's. Coincident lights are split by count; the depth is capped at 63 (bit
//! trails fit a `u64`) by switching to balanced splits when a subtree would go deeper. The two
//! halves of the top levels are built in parallel. The binary tree is then collapsed to 8
//! wide.

use crate::light::{Light, LightSet};
use crate::scene::Scene;
use crate::scene::environment::luminance;
use glam::{Vec3, Vec3A};
use rayon::prelude::*;
use std::f32::consts::{FRAC_PI_2, PI};
use std::time::{Duration, Instant};

/// Buckets per axis for the SAOH split search.
const BUCKETS: usize = 12;
/// Importances are clamped here so that the sum of two siblings stays finite.
const MAX_IMPORTANCE: f32 = 1e30;
/// Floor of the clamped squared distance (only reached when a receiver sits on a point light).
const MIN_DIST2: f32 = 1e-20;
/// Largest f32 below one.
const ONE_MINUS_EPSILON: f32 = 1.0 - f32::EPSILON / 2.0;
/// Marks a leaf in [`Node::child`]: `LEAF | (count − 1) << COUNT_SHIFT | first light`.
const LEAF: u32 = 1 << 31;
const COUNT_SHIFT: u32 = 28;
const FIRST_MASK: u32 = (1 << COUNT_SHIFT) - 1;
/// Most lights in one leaf; within a leaf each light is weighted by its own importance.
const LEAF_SIZE: usize = 8;
/// The most lights a hierarchy holds (leaf indices have 28 bits).
pub const MAX_LIGHTS: usize = 1 << COUNT_SHIFT;
/// The SAOH arranges Morton cells of at most this many lights (split further by Morton code
/// inside); see the module docs.
const CLUSTER_SIZE: usize = 64;
/// Deepest SAOH leaf: leaves the depth a cluster's Morton splits may need.
const SAOH_MAX_DEPTH: u32 = MAX_DEPTH - CLUSTER_SIZE.ilog2() - 1;
/// Nodes with more lights estimate the split heuristic from a regular subsample of about this
/// many (the partition itself is exact).
const BIN_SAMPLES: usize = 1024;
/// Deepest leaf of the binary tree: after collapsing to 8 wide (at least three binary levels
/// per level) that is at most 21 levels, whose bit trail (3 bits per level plus a
/// terminating 1) fits a `u64`.
const MAX_DEPTH: u32 = 61;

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
/// that [`Block`] computes four at a time): one 64-byte cache line.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
struct Node {
    centre: [f32; 3],
    /// Radius of the bounding sphere, |half|.
    radius: f32,
    /// Half the box's extent.
    half: [f32; 3],
    phi: f32,
    axis: [f32; 3],
    cos_o: f32,
    sin_o: f32,
    cos_e: f32,
    /// Interior: `(count − 1) << COUNT_SHIFT | first`, its 2–4 children `nodes[first..]`
    /// (while building, binary: the first of two children, the second following it). Leaf:
    /// `LEAF | (count − 1) << COUNT_SHIFT | first`, its lights the sorted lights from
    /// `first` (in a light's own node: its index).
    child: u32,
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

    fn interior(b: &LightBounds, child: u32) -> Self {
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
    fn is_leaf(&self) -> bool {
        self.child & LEAF != 0
    }

    /// An interior node's children or a leaf's lights: (first index, count).
    #[inline]
    fn range(&self) -> (usize, usize) {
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
    fn importance_for(&self, r: &Receiver) -> f32 {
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
struct Receiver {
    p: Vec3,
    n: Vec3,
    n_abs: Vec3,
    has_normal: bool,
}

impl Receiver {
    #[inline]
    fn new(p: Vec3, n: Vec3) -> Self {
        Self {
            p,
            n,
            n_abs: n.abs(),
            has_normal: n != Vec3::ZERO,
        }
    }
}

/// Lanes per block: the children of a node of the 8-wide tree, or the lights of a leaf.
const LANES: usize = 8;

/// Eight nodes side by side (structure of arrays) whose importances are computed together:
/// the 2–8 children of an interior node, or the 1–8 lights of a leaf. Unused lanes have no
/// power and so no importance. Plain arrays, which LLVM vectorises: two SSE operations per
/// step in the baseline build, one AVX operation where the CPU has AVX2 (see
/// [`LightBvh::query`]). 512 bytes.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
struct Block {
    cx: [f32; LANES],
    cy: [f32; LANES],
    cz: [f32; LANES],
    hx: [f32; LANES],
    hy: [f32; LANES],
    hz: [f32; LANES],
    radius: [f32; LANES],
    phi: [f32; LANES],
    ax: [f32; LANES],
    ay: [f32; LANES],
    az: [f32; LANES],
    cos_o: [f32; LANES],
    sin_o: [f32; LANES],
    cos_e: [f32; LANES],
    /// h·|axis| (h: half the box's extent): how far the box reaches along the axis.
    front_reach: [f32; LANES],
    /// Per lane: what lies below a child — its children or its lights, as a reference
    /// ([`LEAF`] flag, `(count − 1) << COUNT_SHIFT`, block index) — or, in a leaf's block,
    /// the light's index.
    child: [u32; LANES],
}

/// `a > b ? a : b` — one `maxps` (`f32::max` also orders NaN, which costs more).
#[inline(always)]
fn max_f(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// `a < b ? a : b` — one `minps`.
#[inline(always)]
fn min_f(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

impl Block {
    /// A block of empty lanes (no power).
    const EMPTY: Block = Block {
        cx: [0.0; LANES],
        cy: [0.0; LANES],
        cz: [0.0; LANES],
        hx: [0.0; LANES],
        hy: [0.0; LANES],
        hz: [0.0; LANES],
        radius: [0.0; LANES],
        phi: [0.0; LANES],
        ax: [0.0; LANES],
        ay: [0.0; LANES],
        az: [0.0; LANES],
        cos_o: [0.0; LANES],
        sin_o: [0.0; LANES],
        cos_e: [0.0; LANES],
        front_reach: [0.0; LANES],
        child: [0; LANES],
    };

    /// Puts `node` (with its `child` field) in lane `k`.
    fn set(&mut self, k: usize, node: &Node) {
        [self.cx[k], self.cy[k], self.cz[k]] = node.centre;
        [self.hx[k], self.hy[k], self.hz[k]] = node.half;
        [self.ax[k], self.ay[k], self.az[k]] = node.axis;
        self.radius[k] = node.radius;
        self.phi[k] = node.phi;
        self.cos_o[k] = node.cos_o;
        self.sin_o[k] = node.sin_o;
        self.cos_e[k] = node.cos_e;
        self.front_reach[k] = Vec3::from(node.half).dot(Vec3::from(node.axis).abs());
        self.child[k] = node.child;
    }

    /// The block of `nodes` (at most eight), with their `child` fields.
    #[cfg(test)]
    fn of(nodes: &[Node]) -> Self {
        let mut block = Self::EMPTY;
        for (k, n) in nodes.iter().enumerate() {
            block.set(k, n);
        }
        block
    }

    /// The importances of the eight lanes at receiver `r`: [`Node::importance_for`], eight
    /// at once and without branches.
    ///
    /// It works with lengths scaled by the distance d instead of unit cosines: with
    /// D = p − centre, d·cos θw = axis·D, d·sin θw = √(d² − (axis·D)²), d·cos θb =
    /// √(d² − r²) and d·sin θb = r, and likewise for the receiver's angle, so the four square
    /// roots are independent of each other (not a chain of normalise-then-complement) and the
    /// angle differences are products and sums of those: d²·cos θ' and d²·cos θ'_i. One
    /// division (1/d²) turns the product into the importance.
    #[inline(always)]
    fn importance(&self, r: &Receiver) -> [f32; LANES] {
        let mut out = [0.0f32; LANES];
        let (p, n, na, has_normal) = (r.p, r.n, r.n_abs, r.has_normal);
        for (k, o) in out.iter_mut().enumerate() {
            let (dx, dy, dz) = (p.x - self.cx[k], p.y - self.cy[k], p.z - self.cz[k]);
            let dist2 = dx * dx + dy * dy + dz * dz;
            let ad = dx * self.ax[k] + dy * self.ay[k] + dz * self.az[k];
            let nd = dx * n.x + dy * n.y + dz * n.z;
            let radius = self.radius[k];
            let r2 = radius * radius;
            let (cos_o, sin_o) = (self.cos_o[k], self.sin_o[k]);
            // Independent square roots and the one division.
            let dist = dist2.sqrt();
            let s_w = max_f(dist2 - ad * ad, 0.0).sqrt();
            let c_b = max_f(dist2 - r2, 0.0).sqrt();
            let s_i = max_f(dist2 - nd * nd, 0.0).sqrt();
            let inv_dist2 = 1.0 / dist2;
            // Emitter orientation: d·cos(θw − θo), d·sin(θw − θo) (θw ≤ θo: the cone holds
            // the direction), then d²·cos θ' with θ' = max(0, θw − θo − θb).
            let within_o = ad >= cos_o * dist;
            let x_c = if within_o {
                dist
            } else {
                ad * cos_o + s_w * sin_o
            };
            let x_s = if within_o {
                0.0
            } else {
                s_w * cos_o - ad * sin_o
            };
            let p_e = if x_c >= c_b {
                dist2
            } else {
                x_c * c_b + x_s * radius
            };
            // Receiver: d²·cos θ'_i with θ'_i = max(0, θi − θb) and d·cos θi = −n·D.
            let c_i = -nd;
            let p_i = if (c_i >= c_b) | !has_normal {
                dist2
            } else {
                c_i * c_b + s_i * radius
            };
            let falloff = min_f(inv_dist2, 1.0 / MIN_DIST2);
            let phi = self.phi[k];
            let outside = (phi * falloff) * (max_f(p_e, 0.0) * inv_dist2) * (p_i * inv_dist2);
            // Inside the bounding sphere no angle can be bounded.
            let inside = dist2 <= r2;
            let within = phi / max_f(r2, MIN_DIST2);
            let importance = if inside { within } else { outside };
            // The whole box behind the receiver's tangent plane?
            let reach_n = self.hx[k] * na.x + self.hy[k] * na.y + self.hz[k] * na.z;
            let behind_receiver = has_normal & (reach_n <= nd);
            // The receiver behind every emitter's front half-space? (See `importance_for`.)
            let front = ad + self.front_reach[k];
            let behind_emitter =
                (cos_o > 0.0) & (front <= 0.0) & (front * cos_o + (dist + radius) * sin_o <= 0.0);
            let cone_fails = !inside & ((p_e < self.cos_e[k] * dist2) | !(p_i > 0.0));
            // (A receiver far enough away to overflow d² gets 0 or NaN, both void.)
            let void = behind_receiver | behind_emitter | cone_fails | !(importance > 0.0);
            *o = if void {
                0.0
            } else {
                min_f(importance, MAX_IMPORTANCE)
            };
        }
        out
    }
}

/// The weights of the 1–8 entries below a node (children or lights) and their inclusive
/// prefix sums. The sums use a fixed tree of additions, so `sample` and `pmf` get the same
/// numbers bit for bit, and they are monotone: an entry of weight zero has the same prefix
/// sum as the one before it and can never be chosen.
#[derive(Clone, Copy, Debug)]
pub struct Weights {
    w: [f32; LANES],
    /// `c[k] = w[0] + … + w[k]`; `c[7]` is the total. Lanes past the count weigh nothing.
    c: [f32; LANES],
}

impl Weights {
    #[inline(always)]
    fn new(w: [f32; LANES]) -> Self {
        let (p01, p23, p45, p67) = (w[0] + w[1], w[2] + w[3], w[4] + w[5], w[6] + w[7]);
        let c3 = p01 + p23;
        let c = [
            w[0],
            p01,
            p01 + w[2],
            c3,
            c3 + w[4],
            c3 + p45,
            c3 + (p45 + w[6]),
            c3 + (p45 + p67),
        ];
        Self { w, c }
    }

    #[inline(always)]
    fn sum(&self) -> f32 {
        self.c[LANES - 1]
    }

    /// Chooses an entry in proportion to its weight with `u` in [0, 1): (entry, its
    /// probability, `u` rescaled to [0, 1) within the entry). The sum must be positive.
    #[inline(always)]
    fn pick(&self, u: f32) -> Option<(usize, f32, f32)> {
        let sum = self.sum();
        let t = u * sum;
        // The first entry whose prefix sum exceeds t: count the prefix sums ≤ t (the last
        // one is the total, and not counted).
        let mut j = self.c[..LANES - 1]
            .iter()
            .map(|&c| (c <= t) as usize)
            .sum::<usize>();
        if !(self.w[j] > 0.0) {
            // Rounding carried t to the total: take the last entry with weight.
            j = (0..LANES).rev().find(|&k| self.w[k] > 0.0)?;
        }
        let before = if j == 0 { 0.0 } else { self.c[j - 1] };
        let wj = self.w[j];
        Some((
            j,
            wj / sum,
            ((t - before) / wj).clamp(0.0, ONE_MINUS_EPSILON),
        ))
    }
}

/// A reference to what lies below a node: its children (interior) or its lights (leaf), as
/// `[LEAF |] (count − 1) << COUNT_SHIFT | block`.
#[inline(always)]
fn decode(node: u32) -> (usize, usize) {
    (
        (node & FIRST_MASK) as usize,
        (((node & !LEAF) >> COUNT_SHIFT) + 1) as usize,
    )
}

/// The light hierarchy. Built once per scene, read-only while rendering.
#[derive(Clone, Debug, Default)]
pub struct LightBvh {
    /// The children of every interior node and the lights of every leaf, one block each, in
    /// breadth-first order.
    blocks: Vec<Block>,
    /// What lies below the root (a reference as in [`Block::child`]).
    root: u32,
    /// Per light index: the path from the root to its leaf (bits 3k..3k+3: the entry taken at
    /// level k), terminated by a 1 bit; 0 for lights the hierarchy does not hold.
    trails: Vec<u64>,
    nodes: usize,
    light_count: usize,
    depth: u32,
    build_time: Duration,
}

impl LightBvh {
    /// Builds the hierarchy over the lights of `set` that have a position.
    pub fn build(set: &LightSet, scene: &Scene) -> Self {
        let start = Instant::now();
        // Emitted radiance → power per unit area, once per material.
        let material_power: Vec<f32> = scene
            .materials
            .iter()
            .map(|m| PI * luminance(m.average_emission(&scene.textures)))
            .collect();
        let mesh = &scene.mesh;
        let lights: Vec<Prim> = set
            .lights
            .par_iter()
            .enumerate()
            // `map`, not `filter_map`: an indexed iterator collects straight into place.
            // Lights at infinity become entries with an out-of-range index, which
            // `from_prims` drops.
            .map(|(i, l)| match *l {
                // The common case, without the detour through `LightBounds`.
                Light::Triangle {
                    triangle,
                    area,
                    two_sided,
                } => {
                    let t = triangle as usize;
                    let [a, b, c] = mesh.vertices(t);
                    let (a, b, c) = (Vec3A::from(a), Vec3A::from(b), Vec3A::from(c));
                    let n = (b - a).cross(c - a);
                    let len = n.length();
                    let sides = if two_sided { 2.0 } else { 1.0 };
                    let phi = material_power[mesh.triangles[t].material as usize] * area * sides;
                    let oriented = len > 0.0 && len.is_finite();
                    Prim {
                        lo: a.min(b).min(c),
                        hi: a.max(b).max(c),
                        axis: if oriented { n / len } else { Vec3A::Z },
                        phi: if phi.is_finite() && phi > 0.0 {
                            phi
                        } else {
                            0.0
                        },
                        cos_o: if two_sided || !oriented { -1.0 } else { 1.0 },
                        sin_o: 0.0,
                        cos_e: 0.0,
                        light: i as u32,
                    }
                }
                _ => match LightBounds::of_light(set, l, scene) {
                    Some(b) => Prim::new(&b, i as u32),
                    None => Prim::new(&LightBounds::default(), u32::MAX),
                },
            })
            .collect();
        let mut bvh = Self::from_prims(lights, set.lights.len());
        bvh.build_time = start.elapsed();
        bvh
    }

    /// Builds the hierarchy over `bounds[i]` for light index `i`; `None` entries are left out,
    /// and so is everything past the first [`MAX_LIGHTS`] lights.
    pub fn from_bounds(bounds: &[Option<LightBounds>]) -> Self {
        let start = Instant::now();
        let lights: Vec<Prim> = bounds
            .iter()
            .enumerate()
            .filter_map(|(i, b)| b.as_ref().map(|b| Prim::new(b, i as u32)))
            .collect();
        let mut bvh = Self::from_prims(lights, bounds.len());
        bvh.build_time = start.elapsed();
        bvh
    }

    /// Builds the hierarchy over `lights` (light indices below `count`).
    fn from_prims(mut lights: Vec<Prim>, count: usize) -> Self {
        let count = count.min(MAX_LIGHTS);
        lights.retain(|p| (p.light as usize) < count);
        let mut bvh = Self {
            trails: vec![0; count],
            ..Self::default()
        };
        if lights.is_empty() {
            return bvh;
        }
        let (order, codes) = morton_order(&lights);
        let ranges = clusters(&codes, CLUSTER_SIZE);
        let mut prims: Vec<Prim> = ranges
            .par_iter()
            .enumerate()
            .map(|(i, &(s, n))| {
                let members = &order[s as usize..(s + n) as usize];
                Prim::union_of(members.iter().map(|&l| &lights[l as usize]), i as u32)
            })
            .collect();
        let ctx = Context {
            lights: &lights,
            order: &order,
            codes: &codes,
            ranges: &ranges,
        };
        let tree = build(&mut prims, &ctx, 0);
        let nodes = collapse(&tree.nodes);
        bvh.nodes = nodes.len();
        bvh.light_count = lights.len();
        (bvh.blocks, bvh.root) = into_blocks(&nodes, &lights, &order);
        bvh.set_trails();
        bvh
    }

    /// The `j`-th entry below `node`: a child's reference, or (below a leaf) a light index.
    #[inline]
    fn entry(&self, node: u32, j: usize) -> u32 {
        self.blocks[decode(node).0].child[j]
    }

    /// Records every light's path from the root.
    fn set_trails(&mut self) {
        if self.blocks.is_empty() {
            return;
        }
        let mut stack = vec![(self.root, 0u32, 0u64)];
        while let Some((node, level, trail)) = stack.pop() {
            let (_, n) = decode(node);
            if node & LEAF != 0 {
                for j in 0..n {
                    let light = self.entry(node, j);
                    self.trails[light as usize] = trail | (1u64 << (3 * level));
                }
                self.depth = self.depth.max(level);
            } else {
                for j in 0..n {
                    let trail = trail | ((j as u64) << (3 * level));
                    stack.push((self.entry(node, j), level + 1, trail));
                }
            }
        }
    }

    /// Does the hierarchy hold any light?
    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Number of nodes of the 8-wide tree, interior and leaves.
    pub fn node_count(&self) -> usize {
        self.nodes
    }

    /// Number of lights held.
    pub fn light_count(&self) -> usize {
        self.light_count
    }

    /// Depth of the deepest leaf in levels of the 8-wide tree (the root is depth 0).
    pub fn depth(&self) -> u32 {
        self.depth
    }

    pub fn build_time(&self) -> Duration {
        self.build_time
    }

    /// Heap memory of the hierarchy: node and light blocks and bit trails.
    pub fn memory_bytes(&self) -> usize {
        self.blocks.capacity() * std::mem::size_of::<Block>()
            + self.trails.capacity() * std::mem::size_of::<u64>()
    }

    /// Does the hierarchy hold `light`?
    #[inline]
    pub fn contains(&self, light: u32) -> bool {
        self.trails.get(light as usize).is_some_and(|&t| t != 0)
    }

    /// Prepares the choice of a light for a receiver at `p` with normal `n` (zero: no
    /// receiver term): weighs the root's children once for [`Self::sample_query`] and
    /// [`Self::pmf_query`].
    ///
    /// The traversals (`query`, `sample_query`, `pmf_query`) are compiled twice, for the
    /// x86-64 baseline and for AVX2 (eight lanes per instruction), and the CPU picks one at
    /// run time (the `multiversion` crate; its dispatch is safe code for us). AVX2 without
    /// FMA: the same IEEE operations in the same order, so both give identical numbers.
    #[inline]
    pub fn query(&self, p: Vec3, n: Vec3) -> Query {
        let r = Receiver::new(p, n);
        let top = if self.blocks.is_empty() || !p.is_finite() {
            None
        } else {
            root_weights(&self.blocks, self.root, &r)
        };
        Query { r, top }
    }

    /// Can any light of the hierarchy reach a receiver at `p` with normal `n`? (Some child of
    /// the root has positive importance.)
    #[inline]
    pub fn reaches(&self, p: Vec3, n: Vec3) -> bool {
        self.query(p, n).reaches()
    }

    /// Picks a light for a receiver at `p` with normal `n` (zero: no receiver term) with one
    /// uniform number `u` in [0, 1): (light index, its probability). `None` when no light can
    /// reach the receiver.
    #[inline]
    pub fn sample(&self, u: f32, p: Vec3, n: Vec3) -> Option<(u32, f32)> {
        self.sample_query(u, &self.query(p, n))
    }

    /// [`Self::sample`] for a prepared query.
    #[inline]
    pub fn sample_query(&self, u: f32, q: &Query) -> Option<(u32, f32)> {
        let top = q.top?;
        sample_below(&self.blocks, self.root, top, &q.r, u)
    }

    /// The probability that [`Self::sample`] picks `light` for a receiver at `p` with normal
    /// `n`: exactly the number `sample` returns with it.
    #[inline]
    pub fn pmf(&self, light: u32, p: Vec3, n: Vec3) -> f32 {
        if !self.contains(light) {
            return 0.0;
        }
        self.pmf_query(light, &self.query(p, n))
    }

    /// [`Self::pmf`] for a prepared query.
    #[inline]
    pub fn pmf_query(&self, light: u32, q: &Query) -> f32 {
        let Some(top) = q.top else {
            return 0.0;
        };
        let trail = self.trails.get(light as usize).copied().unwrap_or(0);
        if trail == 0 {
            return 0.0;
        }
        pmf_below(&self.blocks, self.root, top, &q.r, light, trail)
    }
}

/// The weights of what lies below `node` (an interior node's 2–8 children, or a leaf's 1–8
/// lights) at a receiver — their importances; their powers if none has any; 1 each if none
/// has power either (see the module docs) — whose sum is positive, and whether any
/// importance was positive.
#[inline(always)]
fn weights(blocks: &[Block], node: u32, r: &Receiver) -> (Weights, bool) {
    let (b, n) = decode(node);
    let w = Weights::new(blocks[b].importance(r));
    if w.sum() > 0.0 {
        (w, true)
    } else {
        (unlit_weights(&blocks[b], n), false)
    }
}

/// [`weights`] where no entry has importance: powers, or 1 each.
#[cold]
fn unlit_weights(block: &Block, n: usize) -> Weights {
    let w = Weights::new(block.phi);
    if w.sum() > 0.0 {
        return w;
    }
    let mut ones = [0.0; LANES];
    ones[..n].fill(1.0);
    Weights::new(ones)
}

/// The weights of the root's children, if any of them can reach the receiver.
#[cfg_attr(
    target_arch = "x86_64",
    multiversion::multiversion(targets("x86_64+avx+avx2"))
)]
fn root_weights(blocks: &[Block], root: u32, r: &Receiver) -> Option<Weights> {
    let (w, lit) = weights(blocks, root, r);
    lit.then_some(w)
}

/// Descends from `node`, whose entries weigh `w`, with `u`: (light, probability).
#[cfg_attr(
    target_arch = "x86_64",
    multiversion::multiversion(targets("x86_64+avx+avx2"))
)]
fn sample_below(
    blocks: &[Block],
    mut node: u32,
    mut w: Weights,
    r: &Receiver,
    u: f32,
) -> Option<(u32, f32)> {
    let mut u = u.clamp(0.0, ONE_MINUS_EPSILON);
    let mut prob = 1.0f32;
    loop {
        let (j, p, next_u) = w.pick(u)?;
        prob *= p;
        u = next_u;
        let below = blocks[decode(node).0].child[j];
        if node & LEAF != 0 {
            return (prob > 0.0).then_some((below, prob));
        }
        node = below;
        w = weights(blocks, node, r).0;
    }
}

/// Retraces `light`'s `trail` from `node`, whose entries weigh `w`: the product of the same
/// probabilities [`sample_below`] multiplies.
#[cfg_attr(
    target_arch = "x86_64",
    multiversion::multiversion(targets("x86_64+avx+avx2"))
)]
fn pmf_below(
    blocks: &[Block],
    mut node: u32,
    mut w: Weights,
    r: &Receiver,
    light: u32,
    trail: u64,
) -> f32 {
    let mut bits = trail;
    let mut prob = 1.0f32;
    while node & LEAF == 0 {
        let j = (bits & 7) as usize;
        if bits < 8 || j >= decode(node).1 {
            return 0.0; // the trail ended early or is not this tree's
        }
        prob *= w.w[j] / w.sum();
        node = blocks[decode(node).0].child[j];
        bits >>= 3;
        w = weights(blocks, node, r).0;
    }
    if bits != 1 {
        return 0.0;
    }
    let (b, n) = decode(node);
    match blocks[b].child[..n].iter().position(|&l| l == light) {
        Some(j) => prob * (w.w[j] / w.sum()),
        None => 0.0,
    }
}

/// A receiver prepared for the hierarchy: see [`LightBvh::query`].
pub struct Query {
    r: Receiver,
    /// The weights of the root's children; `None` when none of them can light the receiver.
    top: Option<Weights>,
}

impl Query {
    /// Can any light of the hierarchy reach the receiver?
    #[inline]
    pub fn reaches(&self) -> bool {
        self.top.is_some()
    }
}

/// Lays the 8-wide tree (`nodes`, in breadth-first order, root first, each node's children
/// side by side; leaves refer to ranges of `order`, the sorted `lights`) out in blocks: block `i` holds
/// what lies below node `i` — its children, or its lights. Siblings' blocks are therefore
/// neighbours too. Every block depends only on its own node, so they are filled in parallel.
/// Returns the blocks and the reference to what lies below the root.
fn into_blocks(nodes: &[Node], lights: &[Prim], order: &[u32]) -> (Vec<Block>, u32) {
    let reference = |i: usize| {
        let node = &nodes[i];
        let (_, count) = node.range();
        (node.child & LEAF) | ((count - 1) as u32) << COUNT_SHIFT | i as u32
    };
    let blocks = (0..nodes.len())
        .into_par_iter()
        .map(|i| {
            let node = &nodes[i];
            let (first, count) = node.range();
            let mut block = Block::EMPTY;
            if node.is_leaf() {
                for (k, &l) in order[first..first + count].iter().enumerate() {
                    let p = &lights[l as usize];
                    block.set(k, &p.node(p.light));
                }
            } else {
                for k in 0..count {
                    let mut child = nodes[first + k];
                    child.child = reference(first + k);
                    block.set(k, &child);
                }
            }
            block
        })
        .collect();
    (blocks, reference(0))
}

/// An emitter (or a cluster of emitters) during the build: everything a node needs, with the
/// cone as cosine and sine.
#[derive(Clone, Copy, Debug)]
struct Prim {
    lo: Vec3A,
    hi: Vec3A,
    axis: Vec3A,
    phi: f32,
    cos_o: f32,
    /// sin θo, kept apart: near θo = 0 the cosine cannot resolve the angle in `f32`.
    sin_o: f32,
    cos_e: f32,
    /// The light index (a cluster: its index).
    light: u32,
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
    fn new(b: &LightBounds, light: u32) -> Self {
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
    fn centroid2(&self) -> Vec3A {
        self.lo + self.hi
    }

    /// A conservative union of `ps`: the cone about the power-weighted mean axis A whose
    /// half-angle is the largest angle between A and a member's axis plus the largest member
    /// θo (a little wider than the tightest cone when the members' θo differ), from the
    /// largest chord |A − axis| so that it costs two or three trigonometric calls in all.
    /// Members without power are ignored (as by [`LightBounds::union`]) unless all lack it.
    fn union_of<'a>(ps: impl Iterator<Item = &'a Prim> + Clone, id: u32) -> Prim {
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
    fn node(&self, child: u32) -> Node {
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
    fn bounds(&self) -> LightBounds {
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

/// The Morton code of a point quantised to at most 2²¹ steps per axis (3 bits per step bit).
#[inline]
fn morton(q: [u32; 3]) -> u64 {
    #[inline]
    fn spread(v: u32) -> u64 {
        let mut x = (v & 0x1f_ffff) as u64;
        x = (x | x << 32) & 0x001f_0000_0000_ffff;
        x = (x | x << 16) & 0x001f_0000_ff00_00ff;
        x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
        x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
        x = (x | x << 2) & 0x1249_2492_4924_9249;
        x
    }
    spread(q[0]) << 2 | spread(q[1]) << 1 | spread(q[2])
}

/// Bits per axis of the Morton code: 2¹³ steps over the lights' extent, and with the 3 bits
/// of [`facing_class`] on top, 42-bit keys — four passes of the radix sort.
const MORTON_BITS: u32 = 13;

/// Octree levels above the facing class in the sort key (see [`morton_order`]). With the
/// class on top, a sphere of emitters splits into six caps whose bounds are loose at its
/// centre (the shared `furnace` scene: relMSE +16%); one octree level first (octants of
/// space, then the way they face) keeps the sphere as good as without classes and the city
/// as good as with them on top.
const CLASS_LEVEL: u32 = 1;

/// Which way an emitter faces, for the top bits of its sort key: the dominant axis of its
/// normal and that axis's sign (0–5), or 6 for emitters that face every way (two-sided
/// triangles, point lights).
#[inline]
fn facing_class(p: &Prim) -> u64 {
    if p.cos_o <= 0.0 {
        return 6;
    }
    let a = p.axis.abs();
    let axis = if a.x >= a.y && a.x >= a.z {
        0
    } else if a.y >= a.z {
        1
    } else {
        2
    };
    2 * axis + (p.axis[axis as usize] < 0.0) as u64
}

/// Orders `lights` by a key that interleaves the way they face ([`facing_class`], 3 bits)
/// into their Morton code (39 bits), below its top [`CLASS_LEVEL`] octree levels: returns the
/// light indices in that order (the lights themselves stay put: moving them costs more than
/// reading them through the order) and their keys. Cutting at the highest differing bit then
/// separates emitters that face different ways right after the octants of space: walls of
/// windows that face apart, or lamps that face down beside windows that face sideways, end up
/// in subtrees of their own, with tight orientation cones.
fn morton_order(lights: &[Prim]) -> (Vec<u32>, Vec<u64>) {
    let (mut lo, mut hi) = (Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY));
    for p in lights.iter() {
        lo = lo.min(p.centroid2());
        hi = hi.max(p.centroid2());
    }
    let extent = hi - lo;
    let steps = ((1u32 << MORTON_BITS) - 1) as f32;
    let scale = Vec3A::select(
        extent.cmpgt(Vec3A::ZERO),
        Vec3A::splat(steps) / extent,
        Vec3A::ZERO,
    );
    let mut keys: Vec<(u64, u32)> = lights
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let q = ((p.centroid2() - lo) * scale).clamp(Vec3A::ZERO, Vec3A::splat(steps));
            let code = morton([q.x as u32, q.y as u32, q.z as u32]);
            // The facing class sits below the top CLASS_LEVEL levels of the octree.
            let fine = 3 * (MORTON_BITS - CLASS_LEVEL);
            let key =
                (code >> fine) << (fine + 3) | facing_class(p) << fine | (code & ((1 << fine) - 1));
            (key, i as u32)
        })
        .collect();
    radix_sort(&mut keys);
    let (codes, order) = keys.into_iter().unzip();
    (order, codes)
}

/// Sorts (key, index) pairs by key, ties in index order (LSD radix, 11-bit digits, as many
/// passes as the largest key needs).
fn radix_sort(keys: &mut Vec<(u64, u32)>) {
    let n = keys.len();
    if n < 512 {
        keys.sort_unstable();
        return;
    }
    let top = keys.iter().map(|k| k.0).max().unwrap_or(0);
    let passes = (u64::BITS - top.leading_zeros()).div_ceil(11);
    let mut tmp = vec![(0u64, 0u32); n];
    for pass in 0..passes {
        let shift = 11 * pass;
        let mut count = [0usize; 2048];
        for k in keys.iter() {
            count[(k.0 >> shift) as usize & 2047] += 1;
        }
        if count.contains(&n) {
            continue; // every key has the same digit here
        }
        let mut sum = 0;
        for c in count.iter_mut() {
            let v = *c;
            *c = sum;
            sum += v;
        }
        for &k in keys.iter() {
            let d = (k.0 >> shift) as usize & 2047;
            tmp[count[d]] = k;
            count[d] += 1;
        }
        std::mem::swap(keys, &mut tmp);
    }
}

/// Where a Morton-sorted range splits: at the highest bit in which its codes differ (so both
/// halves are cells of the implicit octree), or in the middle if they are all equal.
#[inline]
fn morton_split(codes: &[u64]) -> usize {
    let (a, b) = (codes[0], codes[codes.len() - 1]);
    if a == b {
        return codes.len() / 2;
    }
    let bit = 63 - (a ^ b).leading_zeros();
    codes.partition_point(|&c| (c >> bit) & 1 == 0)
}

/// Cuts the Morton-sorted lights into cells of at most `max` lights: (first, count) ranges,
/// in order.
fn clusters(codes: &[u64], max: usize) -> Vec<(u32, u32)> {
    let mut out = Vec::with_capacity(2 * codes.len() / max + 1);
    let mut stack = vec![(0usize, codes.len())];
    while let Some((s, n)) = stack.pop() {
        if n <= max {
            out.push((s as u32, n as u32));
        } else {
            let m = morton_split(&codes[s..s + n]);
            stack.push((s + m, n - m));
            stack.push((s, m));
        }
    }
    out
}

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

/// Turns the binary tree (children of `nodes[i]` at `child` and `child + 1`) into an 8-wide
/// one: the children of a node are its descendants three binary levels down, or a nearer
/// descendant where that is a leaf, and then, while there is room for 8, the children of the
/// first of those that are interior (2 to 8 in all, stored together,
/// `child = first | (count − 1) << COUNT_SHIFT`). Each level then weighs up to eight
/// independent bounds (two blocks side by side), and a traversal takes a third of the
/// dependent steps. Every interior node of the result lies at least three binary levels
/// below its parent, which bounds the depth and so the bit trails. Breadth-first order keeps
/// the top levels together in memory.
fn collapse(binary: &[Node]) -> Vec<Node> {
    if binary.is_empty() {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(binary.len() / 4 + 1);
    out.push(binary[0]);
    let mut queue = vec![(0usize, 0usize)];
    let mut head = 0;
    while head < queue.len() {
        let (o, b) = queue[head];
        head += 1;
        let node = binary[b];
        if node.is_leaf() {
            continue;
        }
        let k = node.child as usize;
        // (binary index, binary depth below `node`)
        let mut kids = [(0usize, 0u32); 8];
        kids[0] = (k, 1);
        kids[1] = (k + 1, 1);
        let mut count = 2;
        let mut level = 1;
        loop {
            let mut grew = false;
            // Entries appended in this sweep are one level deeper and wait for the next.
            let level_end = count;
            for i in 0..level_end {
                let (x, d) = kids[i];
                if d == level && !binary[x].is_leaf() && count < 8 {
                    let g = binary[x].child as usize;
                    kids[i] = (g, d + 1);
                    kids[count] = (g + 1, d + 1);
                    count += 1;
                    grew = true;
                }
            }
            if !grew || count == 8 {
                break;
            }
            level += 1;
        }
        let first = out.len();
        for (j, &(kid, _)) in kids[..count].iter().enumerate() {
            out.push(binary[kid]);
            queue.push((first + j, kid));
        }
        out[o].child = first as u32 | ((count - 1) as u32) << COUNT_SHIFT;
    }
    out
}

/// ⌈log₂ n⌉ for n ≥ 1.
fn ceil_log2(n: usize) -> u32 {
    usize::BITS - (n.max(1) - 1).leading_zeros()
}

/// A hierarchy under construction: its root is `nodes[0]`.
#[derive(Default)]
struct Subtree {
    nodes: Vec<Node>,
    bounds: LightBounds,
}

/// The lights, their Morton order and keys, and the clusters the SAOH arranges.
struct Context<'a> {
    lights: &'a [Prim],
    /// The lights in Morton order (indices into `lights`).
    order: &'a [u32],
    codes: &'a [u64],
    ranges: &'a [(u32, u32)],
}

/// Subtrees over more clusters than this build their two halves in parallel.
const PARALLEL_CLUSTERS: usize = 512;

/// Builds the hierarchy of the clusters `prims` (non-empty), whose root sits at `depth`.
fn build(prims: &mut [Prim], ctx: &Context, depth: u32) -> Subtree {
    // Enough halves to keep every thread busy, no more: each level of halves costs a copy.
    let parallel_depth = ceil_log2(rayon::current_num_threads());
    if prims.len() <= PARALLEL_CLUSTERS || depth >= parallel_depth {
        let lights: usize = prims
            .iter()
            .map(|p| ctx.ranges[p.light as usize].1 as usize)
            .sum();
        let mut t = Subtree {
            nodes: Vec::with_capacity(lights / 3 + 1),
            ..Subtree::default()
        };
        t.nodes.push(Node::interior(&LightBounds::default(), 0));
        t.bounds = build_serial(&mut t, prims, ctx, 0, depth);
        return t;
    }
    let mid = split(prims, depth, SAOH_MAX_DEPTH);
    let (left, right) = prims.split_at_mut(mid);
    let (a, b) = rayon::join(
        || build(left, ctx, depth + 1),
        || build(right, ctx, depth + 1),
    );
    // Root, the two subtree roots, then the rest of each subtree: a child index j ≥ 1 of the
    // first subtree moves to j + 2, of the second to j + 1 + |first|. (Leaves index the
    // sorted lights, which do not move.)
    let union = a.bounds.union(&b.bounds);
    let na = a.nodes.len();
    let mut nodes = Vec::with_capacity(1 + na + b.nodes.len());
    nodes.push(Node::interior(&union, 1));
    let relocate = |n: &Node, shift: usize| {
        let mut n = *n;
        if !n.is_leaf() {
            n.child += shift as u32;
        }
        n
    };
    nodes.push(relocate(&a.nodes[0], 2));
    nodes.push(relocate(&b.nodes[0], na + 1));
    nodes.extend(a.nodes[1..].iter().map(|n| relocate(n, 2)));
    nodes.extend(b.nodes[1..].iter().map(|n| relocate(n, na + 1)));
    Subtree {
        nodes,
        bounds: union,
    }
}

/// Builds the SAOH subtree of the clusters `prims` into `t.nodes[index]` (already
/// allocated) and returns its bounds.
fn build_serial(
    t: &mut Subtree,
    prims: &mut [Prim],
    ctx: &Context,
    index: usize,
    depth: u32,
) -> LightBounds {
    if prims.len() == 1 {
        let (s, n) = ctx.ranges[prims[0].light as usize];
        return build_cluster(t, ctx, s as usize, n as usize, index, depth);
    }
    let mid = split(prims, depth, SAOH_MAX_DEPTH);
    let k = t.nodes.len();
    let placeholder = t.nodes[index];
    t.nodes.push(placeholder);
    t.nodes.push(placeholder);
    let (left, right) = prims.split_at_mut(mid);
    let a = build_serial(t, left, ctx, k, depth + 1);
    let b = build_serial(t, right, ctx, k + 1, depth + 1);
    let union = a.union(&b);
    t.nodes[index] = Node::interior(&union, k as u32);
    union
}

/// Builds the subtree of the `n` Morton-sorted lights from `start` (one cluster) into
/// `t.nodes[index]` by Morton splits, down to leaves of at most `LEAF_SIZE` lights, which
/// refer to their range of the sorted lights.
fn build_cluster(
    t: &mut Subtree,
    ctx: &Context,
    start: usize,
    n: usize,
    index: usize,
    depth: u32,
) -> LightBounds {
    let members = &ctx.order[start..start + n];
    if n <= LEAF_SIZE {
        let union = Prim::union_of(members.iter().map(|&l| &ctx.lights[l as usize]), 0);
        let child = LEAF | (((n - 1) as u32) << COUNT_SHIFT) | start as u32;
        t.nodes[index] = union.node(child);
        return union.bounds();
    }
    // Balanced halves once the depth budget runs short (see `split`).
    let m = if depth + 1 + ceil_log2(n - 1) > MAX_DEPTH {
        n / 2
    } else {
        morton_split(&ctx.codes[start..start + n])
    };
    let k = t.nodes.len();
    let placeholder = t.nodes[index];
    t.nodes.push(placeholder);
    t.nodes.push(placeholder);
    let a = build_cluster(t, ctx, start, m, k, depth + 1);
    let b = build_cluster(t, ctx, start + m, n - m, k + 1, depth + 1);
    let union = a.union(&b);
    t.nodes[index] = Node::interior(&union, k as u32);
    union
}

/// Reorders `prims` into two non-empty groups and returns the size of the first. Leaves of
/// the result must sit no deeper than `max_depth`.
fn split(prims: &mut [Prim], depth: u32, max_depth: u32) -> usize {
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
    use crate::light::{LightSampler, LightSamplerKind};
    use crate::sampling::chi2::chi2_test_discrete;
    use crate::sampling::rng::{mix64, to_unit_f32};
    use crate::scene::procedural::many_lights_scene;
    use crate::scene::{Environment, PunctualLight};

    /// χ² tests in this module, for the Šidák correction.
    const TESTS: usize = 40;

    /// Draws `draws` picks with hashed uniform numbers and checks that (1) every returned
    /// probability equals `pmf` of the light, (2) the pick frequencies match the probabilities
    /// (χ²), (3) the probabilities of all `count` lights sum to the fraction of draws that
    /// picked something — 1 unless no light can reach the receiver. Returns that sum.
    fn check_picks(
        sample: impl Fn(f32) -> Option<(u32, f32)>,
        pmf: impl Fn(u32) -> f32,
        count: usize,
        draws: usize,
        seed: u64,
        what: &str,
    ) -> f64 {
        let mut counts = vec![0u64; count];
        let mut worst = 0.0f64;
        for i in 0..draws {
            let u = to_unit_f32(mix64(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ i as u64));
            if let Some((l, q)) = sample(u) {
                assert!((l as usize) < count, "{what}: light {l} out of range");
                assert!(
                    q > 0.0 && q <= 1.0 && q.is_finite(),
                    "{what}: probability {q}"
                );
                let r = pmf(l);
                worst = worst.max(((q - r) / q).abs() as f64);
                counts[l as usize] += 1;
            }
        }
        assert!(
            worst <= 1e-6,
            "{what}: pmf differs from the returned probability by {worst}"
        );
        let probs: Vec<f64> = (0..count as u32).map(|l| pmf(l) as f64).collect();
        assert!(
            probs.iter().all(|p| p.is_finite() && *p >= 0.0),
            "{what}: {probs:?}"
        );
        let sum: f64 = probs.iter().sum();
        let picked: u64 = counts.iter().sum();
        if sum == 0.0 {
            assert_eq!(picked, 0, "{what}: picks with all probabilities zero");
            return 0.0;
        }
        assert!(
            (sum - 1.0).abs() < 1e-4,
            "{what}: probabilities sum to {sum}"
        );
        for (l, (&c, &p)) in counts.iter().zip(&probs).enumerate() {
            assert!(
                c == 0 || p > 0.0,
                "{what}: light {l} picked {c}× with probability 0"
            );
        }
        // A χ² needs two outcomes that expect a few picks.
        if probs.iter().filter(|&&p| p * draws as f64 >= 5.0).count() >= 2 {
            let r = chi2_test_discrete(&probs, &counts, draws, 0.01, TESTS);
            assert!(r.passed, "{what}: {}", r.message);
        }
        sum
    }

    /// 200 down-facing emissive triangles over a floor plus 10 point and 10 spot lights.
    fn mixed_scene() -> Scene {
        let mut scene = many_lights_scene(200, 3);
        for i in 0..10 {
            let t = i as f32;
            scene.punctual_lights.push(PunctualLight::Point {
                position: Vec3::new(5.0 * (t * 1.7).sin(), 0.2 + 0.13 * t, 5.0 * (t * 2.3).cos()),
                intensity: Vec3::new(1.0, 0.8, 0.5) * (0.5 + t),
            });
            scene.punctual_lights.push(PunctualLight::Spot {
                position: Vec3::new(4.0 * (t * 0.9).cos(), 1.2 + 0.08 * t, 4.0 * (t * 1.3).sin()),
                direction: Vec3::new(0.3 * (t - 4.5) / 4.5, -1.0, 0.1).normalize(),
                intensity: Vec3::splat(2.0 + t),
                cos_inner: (0.1 + 0.03 * t).cos(),
                cos_outer: (0.3 + 0.1 * t).cos(),
            });
        }
        scene
    }

    fn bvh_sampler(scene: &Scene) -> (LightSet, LightSampler) {
        let set = LightSet::build(scene);
        let s = LightSampler::build(LightSamplerKind::Bvh, &set, scene);
        assert!(s.bvh().is_some());
        (set, s)
    }

    #[test]
    fn pick_frequencies_match_probabilities() {
        let scene = mixed_scene();
        let (set, sampler) = bvh_sampler(&scene);
        assert_eq!(set.len(), 220);
        let tilted = Vec3::new(0.4, 0.5, -0.77).normalize();
        let points = [
            (Vec3::ZERO, Vec3::Y, "floor centre"),
            (Vec3::new(3.0, 0.0, -2.0), Vec3::Y, "floor"),
            (Vec3::new(0.0, 0.5, 0.0), tilted, "among the lights, tilted"),
            (
                Vec3::new(1.0, 0.6, 1.0),
                Vec3::ZERO,
                "among the lights, no normal",
            ),
            (Vec3::new(-5.0, 2.0, 5.0), Vec3::NEG_Y, "above, facing down"),
            (Vec3::new(20.0, 0.5, 0.0), Vec3::NEG_X, "far outside"),
        ];
        for (i, (p, n, what)) in points.into_iter().enumerate() {
            let sum = check_picks(
                |u| sampler.sample(u, p, n),
                |l| sampler.pmf(l, p, n),
                set.len(),
                200_000,
                i as u64,
                what,
            );
            assert!(
                sum > 0.0,
                "{what}: some light reaches every one of these points"
            );
        }
    }

    #[test]
    fn lights_at_infinity_share_the_choice() {
        let mut scene = many_lights_scene(50, 5);
        scene.punctual_lights.push(PunctualLight::Directional {
            direction: Vec3::new(0.2, -1.0, 0.1).normalize(),
            irradiance: Vec3::splat(0.5),
        });
        scene.environment = Some(Environment::Constant(Vec3::splat(0.05)));
        let (set, sampler) = bvh_sampler(&scene);
        let b = sampler.bvh().unwrap();
        let p_inf = b.infinite_probability();
        assert!((0.1..=0.9).contains(&p_inf), "{p_inf}");
        for (i, (p, n)) in [
            (Vec3::ZERO, Vec3::Y),
            (Vec3::new(1.0, 0.5, 2.0), Vec3::ZERO),
        ]
        .into_iter()
        .enumerate()
        {
            check_picks(
                |u| sampler.sample(u, p, n),
                |l| sampler.pmf(l, p, n),
                set.len(),
                100_000,
                10 + i as u64,
                "with lights at infinity",
            );
        }
        // Where no emitter of the hierarchy can reach (above them, facing up, behind their
        // backs), the lights at infinity get everything.
        let (p, n) = (Vec3::new(0.0, 3.0, 0.0), Vec3::Y);
        let sum = check_picks(
            |u| sampler.sample(u, p, n),
            |l| sampler.pmf(l, p, n),
            set.len(),
            20_000,
            12,
            "only infinite lights reach",
        );
        assert!((sum - 1.0).abs() < 1e-6);
        let env = set.environment.unwrap();
        let dir = (0..set.len() as u32)
            .find(|&l| matches!(set.lights[l as usize], Light::Directional { .. }))
            .unwrap();
        assert!((sampler.pmf(env, p, n) + sampler.pmf(dir, p, n) - 1.0).abs() < 1e-6);
    }

    fn point(position: Vec3, phi: f32) -> Option<LightBounds> {
        Some(LightBounds::new(
            position,
            position,
            phi,
            Vec3::Z,
            PI,
            FRAC_PI_2,
        ))
    }

    fn facing(lo: Vec3, hi: Vec3, phi: f32, normal: Vec3) -> Option<LightBounds> {
        Some(LightBounds::new(lo, hi, phi, normal, 0.0, FRAC_PI_2))
    }

    #[test]
    fn a_single_light() {
        let bvh = LightBvh::from_bounds(&[facing(
            Vec3::splat(-0.5),
            Vec3::new(0.5, 0.5, 0.0),
            2.0,
            Vec3::Z,
        )]);
        assert_eq!(bvh.light_count(), 1);
        let front = Vec3::new(0.3, 0.0, 2.0);
        assert_eq!(bvh.sample(0.7, front, Vec3::NEG_Z), Some((0, 1.0)));
        assert_eq!(bvh.pmf(0, front, Vec3::NEG_Z), 1.0);
        // Behind a one-sided emitter, or facing away from it: nothing to pick.
        for (p, n) in [(Vec3::new(0.0, 0.0, -2.0), Vec3::Z), (front, Vec3::Z)] {
            assert_eq!(bvh.sample(0.7, p, n), None);
            assert_eq!(bvh.pmf(0, p, n), 0.0);
        }
    }

    #[test]
    fn coincident_lights_are_picked_by_power() {
        let c = Vec3::new(1.0, 2.0, 3.0);
        let bounds: Vec<_> = (1..=40).map(|i| point(c, i as f32)).collect();
        let bvh = LightBvh::from_bounds(&bounds);
        assert!(bvh.depth() <= MAX_DEPTH.div_ceil(3));
        let total: f32 = (1..=40).map(|i| i as f32).sum();
        let p = Vec3::ZERO;
        for l in 0..40u32 {
            let expected = (l + 1) as f32 / total;
            assert!((bvh.pmf(l, p, Vec3::Y) - expected).abs() < 1e-5 * expected.max(1e-3));
        }
        check_picks(
            |u| bvh.sample(u, p, Vec3::Y),
            |l| bvh.pmf(l, p, Vec3::Y),
            40,
            100_000,
            20,
            "coincident points",
        );
        // Identical triangles too, seen from in front, from inside their box and from behind.
        let tris: Vec<_> = (0..30)
            .map(|i| {
                facing(
                    Vec3::ZERO,
                    Vec3::new(1.0, 1.0, 0.0),
                    1.0 + (i % 3) as f32,
                    Vec3::Z,
                )
            })
            .collect();
        let bvh = LightBvh::from_bounds(&tris);
        for (i, (p, n)) in [
            (Vec3::new(0.5, 0.5, 1.0), Vec3::NEG_Z),
            (Vec3::new(0.5, 0.5, 0.0), Vec3::ZERO),
        ]
        .into_iter()
        .enumerate()
        {
            check_picks(
                |u| bvh.sample(u, p, n),
                |l| bvh.pmf(l, p, n),
                30,
                50_000,
                21 + i as u64,
                "coincident triangles",
            );
        }
        assert_eq!(bvh.sample(0.5, Vec3::new(0.5, 0.5, -1.0), Vec3::ZERO), None);
    }

    #[test]
    fn zero_power_lights_are_never_picked() {
        let mut bounds: Vec<_> = (0..60)
            .map(|i| {
                point(
                    Vec3::new(i as f32 * 0.3, (i % 7) as f32, 0.0),
                    if i % 3 == 0 { 0.0 } else { 1.0 + i as f32 },
                )
            })
            .collect();
        // Absent lights (at infinity) are skipped too.
        bounds[5] = None;
        let bvh = LightBvh::from_bounds(&bounds);
        assert!(!bvh.contains(5) && bvh.contains(6));
        let p = Vec3::new(4.0, 1.0, 3.0);
        check_picks(
            |u| bvh.sample(u, p, Vec3::ZERO),
            |l| bvh.pmf(l, p, Vec3::ZERO),
            60,
            50_000,
            30,
            "zero power",
        );
        for l in (0..60).step_by(3) {
            assert_eq!(bvh.pmf(l, p, Vec3::ZERO), 0.0);
        }
        // No power at all: nothing is ever picked.
        let dark: Vec<_> = (0..20).map(|i| point(Vec3::splat(i as f32), 0.0)).collect();
        let bvh = LightBvh::from_bounds(&dark);
        assert_eq!(bvh.sample(0.3, p, Vec3::ZERO), None);
        assert!((0..20).all(|l| bvh.pmf(l, p, Vec3::ZERO) == 0.0));
    }

    #[test]
    fn lights_behind_the_receiver() {
        // All emitters face down from y ∈ [0.25, 1]: a receiver above them facing up, and one
        // on the floor facing down, can be reached by none.
        let scene = many_lights_scene(300, 9);
        let (set, sampler) = bvh_sampler(&scene);
        for (p, n) in [
            (Vec3::new(0.0, 3.0, 0.0), Vec3::Y),
            (Vec3::ZERO, Vec3::NEG_Y),
        ] {
            let sum = check_picks(
                |u| sampler.sample(u, p, n),
                |l| sampler.pmf(l, p, n),
                set.len(),
                10_000,
                40,
                "behind",
            );
            assert_eq!(sum, 0.0);
        }
        // Behind half of them: a wall at x = 0 facing +x. Only lights with x > 0 count.
        let (p, n) = (Vec3::new(0.0, 0.5, 0.0), Vec3::X);
        check_picks(
            |u| sampler.sample(u, p, n),
            |l| sampler.pmf(l, p, n),
            set.len(),
            100_000,
            41,
            "half behind",
        );
        for (l, light) in set.lights.iter().enumerate() {
            let Light::Triangle { triangle, .. } = light else {
                continue;
            };
            let [a, b, c] = scene.mesh.vertices(*triangle as usize);
            if a.x.max(b.x).max(c.x) < 0.0 {
                assert_eq!(
                    sampler.pmf(l as u32, p, n),
                    0.0,
                    "light {l} is behind the wall"
                );
            }
        }
    }

    #[test]
    fn zero_area_and_degenerate_input() {
        // A zero-area emitter (all three vertices equal, no normal) among ordinary ones.
        let q = Vec3::new(0.5, 1.0, 0.5);
        let mut bounds = vec![Some(LightBounds::new(
            q,
            q,
            3.0,
            Vec3::ZERO,
            0.0,
            FRAC_PI_2,
        ))];
        bounds.extend((0..10).map(|i| {
            facing(
                Vec3::new(i as f32, 2.0, 0.0),
                Vec3::new(i as f32 + 0.1, 2.0, 0.1),
                1.0,
                Vec3::NEG_Y,
            )
        }));
        let bvh = LightBvh::from_bounds(&bounds);
        assert!(bvh.contains(0));
        let p = Vec3::ZERO;
        check_picks(
            |u| bvh.sample(u, p, Vec3::Y),
            |l| bvh.pmf(l, p, Vec3::Y),
            11,
            50_000,
            50,
            "zero area",
        );
        // The scene loader's side: a collinear emissive triangle is no light at all.
        let mut scene = many_lights_scene(20, 1);
        let t = scene.mesh.triangles[5];
        let a = scene.mesh.positions[t.v[0] as usize];
        scene.mesh.positions[t.v[1] as usize] = a;
        scene.mesh.positions[t.v[2] as usize] = a;
        let (set, sampler) = bvh_sampler(&scene);
        assert_eq!(set.len(), 19);
        check_picks(
            |u| sampler.sample(u, Vec3::ZERO, Vec3::Y),
            |l| sampler.pmf(l, Vec3::ZERO, Vec3::Y),
            19,
            20_000,
            51,
            "collinear",
        );
        // Receivers that are not points: no panic, nothing picked.
        for p in [Vec3::NAN, Vec3::new(f32::INFINITY, 0.0, 0.0)] {
            assert_eq!(bvh.sample(0.5, p, Vec3::Y), None);
            assert_eq!(bvh.pmf(1, p, Vec3::Y), 0.0);
        }
        // A receiver exactly on a point light: finite probabilities.
        let bvh = LightBvh::from_bounds(&[point(Vec3::ZERO, 1.0), point(Vec3::X, 1.0)]);
        let s = check_picks(
            |u| bvh.sample(u, Vec3::ZERO, Vec3::ZERO),
            |l| bvh.pmf(l, Vec3::ZERO, Vec3::ZERO),
            2,
            10_000,
            52,
            "on a point light",
        );
        assert!(s > 0.0);
        // An empty hierarchy.
        let bvh = LightBvh::from_bounds(&[None, None]);
        assert!(bvh.is_empty() && bvh.sample(0.5, Vec3::ZERO, Vec3::Y).is_none());
        assert_eq!(bvh.pmf(0, Vec3::ZERO, Vec3::Y), 0.0);
    }

    #[test]
    fn deep_distributions_keep_trails_within_64_bits() {
        // Lights at geometrically shrinking distances make the most lopsided splits.
        let bounds: Vec<_> = (0..3000)
            .map(|i| point(Vec3::new(0.99f32.powi(i), 0.0, 0.0), 1.0))
            .collect();
        let bvh = LightBvh::from_bounds(&bounds);
        assert!(
            bvh.depth() <= MAX_DEPTH.div_ceil(3),
            "depth {}",
            bvh.depth()
        );
        assert!((0..3000).all(|l| bvh.contains(l)));
        let p = Vec3::new(0.5, 0.2, 0.0);
        check_picks(
            |u| bvh.sample(u, p, Vec3::ZERO),
            |l| bvh.pmf(l, p, Vec3::ZERO),
            3000,
            200_000,
            60,
            "deep",
        );
    }

    #[test]
    fn auto_chooses_by_light_count() {
        assert_eq!(LightSamplerKind::Auto.resolve(8), LightSamplerKind::Power);
        assert_eq!(LightSamplerKind::Auto.resolve(9), LightSamplerKind::Bvh);
        assert_eq!(
            LightSamplerKind::Uniform.resolve(1000),
            LightSamplerKind::Uniform
        );
        let scene = many_lights_scene(9, 1);
        let set = LightSet::build(&scene);
        assert!(
            LightSampler::build(LightSamplerKind::Auto, &set, &scene)
                .bvh()
                .is_some()
        );
        let scene = many_lights_scene(8, 1);
        let set = LightSet::build(&scene);
        assert_eq!(
            LightSampler::build(LightSamplerKind::Auto, &set, &scene).name(),
            "power"
        );
    }

    #[test]
    fn every_light_sits_in_its_trail_leaf() {
        let scene = mixed_scene();
        let set = LightSet::build(&scene);
        let bvh = LightBvh::build(&set, &scene);
        assert_eq!(bvh.light_count(), set.len());
        // Following each light's trail from the root ends in the leaf that holds it.
        for l in 0..set.len() as u32 {
            let mut bits = bvh.trails[l as usize];
            let mut node = bvh.root;
            while node & LEAF == 0 {
                let (_, n) = decode(node);
                assert!((2..=8).contains(&n));
                node = bvh.entry(node, (bits & 7) as usize);
                bits >>= 3;
            }
            assert_eq!(bits, 1, "light {l}: the trail is longer than the path");
            let (first, n) = decode(node);
            assert!((0..n).any(|j| bvh.entry(node, j) == l));
            // Lanes past a leaf's lights are empty.
            assert!(bvh.blocks[first].phi[n..].iter().all(|&phi| phi == 0.0));
        }
    }

    #[test]
    fn weights_pick_in_proportion() {
        // Zero weights are never picked, whatever u; the rescaled u stays in [0, 1).
        let w = Weights::new([0.0, 2.0, 0.0, 0.0, 1.0, 0.0, 3.0, 0.0]);
        assert_eq!(w.sum(), 6.0);
        for i in 0..1000 {
            let u = (i as f32 / 1000.0).min(ONE_MINUS_EPSILON);
            let (j, p, v) = w.pick(u).unwrap();
            assert!(w.w[j] > 0.0 && (0.0..1.0).contains(&v));
            assert_eq!(p, w.w[j] / 6.0);
            let expected = if u < 2.0 / 6.0 {
                1
            } else if u < 3.0 / 6.0 {
                4
            } else {
                6
            };
            assert_eq!(j, expected, "u {u}");
        }
        assert_eq!(w.pick(ONE_MINUS_EPSILON).unwrap().0, 6);
        let last = Weights::new([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(last.pick(ONE_MINUS_EPSILON).unwrap().0, 7);
    }

    #[test]
    fn block_importance_matches_the_scalar_one() {
        let scene = mixed_scene();
        let set = LightSet::build(&scene);
        let nodes: Vec<Node> = set
            .lights
            .iter()
            .filter_map(|l| LightBounds::of_light(&set, l, &scene))
            .map(|b| Node::interior(&b, 0))
            .collect();
        let mut k = 0u64;
        let mut rand = || {
            k += 1;
            to_unit_f32(mix64(k)) * 2.0 - 1.0
        };
        for chunk in nodes.chunks(LANES) {
            let block = Block::of(chunk);
            for i in 0..50 {
                let p = Vec3::new(8.0 * rand(), 2.0 * rand() + 1.0, 8.0 * rand());
                let n = Vec3::new(rand(), rand(), rand()).normalize_or_zero();
                let n = if i % 2 == 0 { Vec3::ZERO } else { n };
                let r = Receiver::new(p, n);
                let simd = block.importance(&r);
                for (j, node) in chunk.iter().enumerate() {
                    let scalar = node.importance_for(&r);
                    assert!(
                        (simd[j] - scalar).abs() <= 1e-4 * scalar.max(1e-6),
                        "{p} {n}: {} vs {scalar}",
                        simd[j]
                    );
                }
            }
        }
    }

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
