//! Building the hierarchy (see the [module docs](super)): the lights' bounds, their Morton
//! keys and radix sort, the clusters, the binary tree over them, and the bit trails.

use super::bounds::{LightBounds, Node, Prim};
use super::layout::{collapse, into_blocks};
use super::saoh::split;
use super::{COUNT_SHIFT, LEAF, LightBvh, MAX_LIGHTS, decode};
use crate::color::luminance;
use crate::light::{Light, LightSet};
use crate::scene::Scene;
use glam::Vec3A;
use rayon::prelude::*;
use std::f32::consts::PI;
use std::time::Instant;

/// Most lights in one leaf; within a leaf each light is weighted by its own importance.
const LEAF_SIZE: usize = 8;

/// The SAOH arranges Morton cells of at most this many lights (split further by Morton code
/// inside); see the module docs.
const CLUSTER_SIZE: usize = 64;
/// Deepest SAOH leaf: leaves the depth a cluster's Morton splits may need.
const SAOH_MAX_DEPTH: u32 = MAX_DEPTH - CLUSTER_SIZE.ilog2() - 1;

/// Deepest leaf of the binary tree: after collapsing to 8 wide (at least three binary levels
/// per level) that is at most 21 levels, whose bit trail (3 bits per level plus a
/// terminating 1) fits a `u64`.
pub(super) const MAX_DEPTH: u32 = 61;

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

/// ⌈log₂ n⌉ for n ≥ 1.
pub(super) fn ceil_log2(n: usize) -> u32 {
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
