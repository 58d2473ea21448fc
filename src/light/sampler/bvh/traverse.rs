//! Choosing a light (see the [module docs](super)): the weights of the entries below a node,
//! the descent that samples a light and the retracing of its trail that gives its probability,
//! compiled for the x86-64 baseline and for AVX2 and picked at run time.

use super::bounds::Receiver;
use super::layout::{Block, LANES};
use super::{LEAF, LightBvh, decode};
use glam::Vec3;

/// Largest f32 below one.
const ONE_MINUS_EPSILON: f32 = 1.0 - f32::EPSILON / 2.0;

/// The weights of the 1–8 entries below a node (children or lights) and their inclusive
/// prefix sums. The sums use a fixed tree of additions, so `sample` and `pmf` get the same
/// numbers bit for bit, and they are monotone: an entry of weight zero has the same prefix
/// sum as the one before it and can never be chosen.
#[derive(Clone, Copy, Debug)]
pub(super) struct Weights {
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

impl LightBvh {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
