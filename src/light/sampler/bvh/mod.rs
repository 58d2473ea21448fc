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
//!
//! # Structure
//!
//! - `mod.rs`: [`LightBvh`] and its accessors, the references to what lies below a node
//!   (`LEAF`, `COUNT_SHIFT`), and the tests of the whole;
//! - `bounds.rs`: the bounds — [`LightBounds`], their build-time form `Prim` (cones as cosine
//!   and sine, unions), the tree's `Node` with the scalar importance, cone unions;
//! - `build.rs`: [`LightBvh::build`] and [`LightBvh::from_bounds`] — Morton keys and their
//!   radix sort, the clusters, the binary tree, the bit trails;
//! - `saoh.rs`: the split heuristic (SAOH) that arranges the clusters;
//! - `layout.rs`: the 8-wide tree — the binary one collapsed, the blocks of eight lanes and
//!   their importance;
//! - `traverse.rs`: choosing a light and its probability ([`LightBvh::query`],
//!   [`LightBvh::sample`], [`LightBvh::pmf`]), with the run-time dispatch to AVX2.
//!
//! [`LightSet::power`]: crate::light::LightSet::power

mod bounds;
mod build;
mod layout;
mod saoh;
mod traverse;

pub use bounds::LightBounds;
pub use traverse::Query;

use layout::Block;
use std::time::Duration;

/// Marks a leaf in [`Node::child`]: `LEAF | (count − 1) << COUNT_SHIFT | first light`.
///
/// [`Node::child`]: bounds::Node::child
const LEAF: u32 = 1 << 31;
const COUNT_SHIFT: u32 = 28;
const FIRST_MASK: u32 = (1 << COUNT_SHIFT) - 1;

/// The most lights a hierarchy holds (leaf indices have 28 bits).
pub const MAX_LIGHTS: usize = 1 << COUNT_SHIFT;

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
    /// The `j`-th entry below `node`: a child's reference, or (below a leaf) a light index.
    #[inline]
    fn entry(&self, node: u32, j: usize) -> u32 {
        self.blocks[decode(node).0].child[j]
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

    /// Levels below the root to `light`'s leaf (0 when the root is a leaf, or the hierarchy
    /// does not hold `light`).
    pub fn levels(&self, light: u32) -> u32 {
        match self.trails.get(light as usize) {
            Some(&t) if t != 0 => (63 - t.leading_zeros()) / 3,
            _ => 0,
        }
    }

    /// Does the hierarchy hold `light`?
    #[inline]
    pub fn contains(&self, light: u32) -> bool {
        self.trails.get(light as usize).is_some_and(|&t| t != 0)
    }
}

#[cfg(test)]
mod tests {
    use super::build::MAX_DEPTH;
    use super::*;
    use crate::light::{Light, LightSampler, LightSamplerKind, LightSet};
    use crate::sampling::chi2::chi2_test_discrete;
    use crate::sampling::rng::{mix64, to_unit_f32};
    use crate::scene::procedural::many_lights_scene;
    use crate::scene::{Environment, PunctualLight, Scene};
    use glam::Vec3;
    use std::f32::consts::{FRAC_PI_2, PI};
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
    pub(super) fn mixed_scene() -> Scene {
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

    /// Without a pilot (`LightSampler::build`, no receivers) `auto` goes by the light count;
    /// with one it judges cost and variance (`choice`).
    #[test]
    fn auto_without_a_pilot_chooses_by_light_count() {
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
}
