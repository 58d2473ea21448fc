//! The 8-wide tree (see the [module docs](super)): the binary tree collapsed three levels at a
//! time, laid out in blocks of eight lanes whose importances are computed together.

use super::bounds::{MAX_IMPORTANCE, MIN_DIST2, Node, Prim, Receiver};
use super::{COUNT_SHIFT, LEAF};
use glam::Vec3;
use rayon::prelude::*;

/// Lanes per block: the children of a node of the 8-wide tree, or the lights of a leaf.
pub(super) const LANES: usize = 8;

/// Eight nodes side by side (structure of arrays) whose importances are computed together:
/// the 2–8 children of an interior node, or the 1–8 lights of a leaf. Unused lanes have no
/// power and so no importance. Plain arrays, which LLVM vectorises: two SSE operations per
/// step in the baseline build, one AVX operation where the CPU has AVX2 (see
/// [`LightBvh::query`](super::LightBvh::query)). 512 bytes.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
pub(super) struct Block {
    cx: [f32; LANES],
    cy: [f32; LANES],
    cz: [f32; LANES],
    hx: [f32; LANES],
    hy: [f32; LANES],
    hz: [f32; LANES],
    radius: [f32; LANES],
    pub(super) phi: [f32; LANES],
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
    pub(super) child: [u32; LANES],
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
    pub(super) fn importance(&self, r: &Receiver) -> [f32; LANES] {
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

/// Lays the 8-wide tree (`nodes`, in breadth-first order, root first, each node's children
/// side by side; leaves refer to ranges of `order`, the sorted `lights`) out in blocks: block `i` holds
/// what lies below node `i` — its children, or its lights. Siblings' blocks are therefore
/// neighbours too. Every block depends only on its own node, so they are filled in parallel.
/// Returns the blocks and the reference to what lies below the root.
pub(super) fn into_blocks(nodes: &[Node], lights: &[Prim], order: &[u32]) -> (Vec<Block>, u32) {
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

/// Turns the binary tree (children of `nodes[i]` at `child` and `child + 1`) into an 8-wide
/// one: the children of a node are its descendants three binary levels down, or a nearer
/// descendant where that is a leaf, and then, while there is room for 8, the children of the
/// first of those that are interior (2 to 8 in all, stored together,
/// `child = first | (count − 1) << COUNT_SHIFT`). Each level then weighs up to eight
/// independent bounds (two blocks side by side), and a traversal takes a third of the
/// dependent steps. Every interior node of the result lies at least three binary levels
/// below its parent, which bounds the depth and so the bit trails. Breadth-first order keeps
/// the top levels together in memory.
pub(super) fn collapse(binary: &[Node]) -> Vec<Node> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::light::LightSet;
    use crate::light::sampler::bvh::LightBounds;
    use crate::light::sampler::bvh::tests::mixed_scene;
    use crate::sampling::rng::{mix64, to_unit_f32};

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
}
