//! A recorder that reconstructs, for every vertex of a camera sample's path tree, the radiance
//! that arrived at it along its sampled direction — what a learner (path guiding) trains on.
//!
//! The integrator hands over contributions already multiplied by the path throughput, with the
//! vertex they passed through. Dividing by the throughput just after a vertex's scattering
//! (β·f·cos/pdf, before any roulette after it) gives that vertex's share; roulette and split
//! factors further down stay in, so the reconstructed radiance is an unbiased estimate of the
//! incident radiance even when the path was killed early or split. Emission found by a
//! vertex's own ray counts without its MIS weight for that vertex (it is all the light arriving
//! from that direction), MIS-weighted for the vertices before it (where it is one of two
//! strategies), and with the roulette factor after the vertex in both.

use super::{PathRecorder, PathVertex, VertexId};
use glam::Vec3;

/// One vertex of a finished camera sample.
#[derive(Clone, Copy, Debug)]
pub struct RecordedVertex {
    pub vertex: PathVertex,
    pub parent: Option<VertexId>,
    /// Radiance that arrived along `vertex.wi` (an unbiased estimate; 0 if the path ended).
    pub incident: Vec3,
    /// The same with the emission found by this vertex's own ray MIS-weighted: the part of
    /// `incident` that sampling `wi` actually contributed next to the vertex's light sample.
    pub incident_mis: Vec3,
    /// Distance to the next vertex along `vertex.wi` (∞: the ray left the scene; 0: no ray).
    pub distance: f32,
    /// Vertices of the path tree from this vertex on, itself included (set when the camera
    /// sample ends): what continuing the path here cost.
    pub cost: u32,
    /// On the first child of a split (set when the camera sample ends; the children of a
    /// split share their parent, and only a split gives a parent more than one child): the
    /// sample variance of the children's albedo-normalised outgoing luminance (see
    /// [`RecordedVertex::outgoing`]). Given the vertex the children are independent draws
    /// (while the tree's caps do not bind: a cap reached in one child's subtree limits the
    /// splits of the children after it), so this estimates the variance a split can average
    /// away — the conditional variance at this vertex, without the spread of the outgoing
    /// radiance over a region's vertices that a region's moments also contain. `None`
    /// elsewhere, and where a child's value is not finite.
    pub split_variance: Option<f32>,
}

impl RecordedVertex {
    /// The radiance that left this vertex towards the previous one: its light sample plus
    /// what its sampled direction brought (with directly hit emission MIS-weighted against
    /// the light sample), before the vertex's own roulette or split factor; emission of the
    /// vertex itself excluded.
    #[inline]
    pub fn outgoing(&self) -> Vec3 {
        self.vertex.nee.contribution + self.vertex.weight * self.incident_mis
    }
}

/// Where finished vertices go (a learner's training buffer).
pub trait VertexSink {
    /// Does the sink keep the current camera sample? (If not, the recorder skips its tree.)
    fn wants_current(&self) -> bool {
        true
    }
    fn take(&mut self, v: &RecordedVertex);
    /// The camera sample whose vertices were just handed over is complete; `radiance` is its
    /// estimate (whether or not the sink kept its vertices).
    fn end_sample(&mut self, _radiance: Vec3) {}
    /// The camera samples that follow are pixel `ctx.pixel`'s.
    fn begin_pixel(&mut self, _ctx: &super::PathContext) {}
}

/// Collects the path tree of the current camera sample and hands each vertex to its sink
/// when the sample ends.
pub struct IncidentRecorder<S> {
    current: Vec<RecordedVertex>,
    /// Scratch for [`Self::set_split_variances`].
    order: Vec<u32>,
    /// Is the current camera sample recorded (the sink wants it)?
    active: bool,
    pub sink: S,
}

impl<S: VertexSink> IncidentRecorder<S> {
    pub fn new(sink: S) -> Self {
        Self {
            current: Vec::new(),
            order: Vec::new(),
            active: sink.wants_current(),
            sink,
        }
    }

    /// Adds `c` (throughput-weighted) to vertex `through` and its ancestors.
    fn spread(&mut self, mut through: Option<VertexId>, c: Vec3) {
        while let Some(i) = through {
            let v = &mut self.current[i as usize];
            let u = unweight(c, v.vertex.throughput * v.vertex.weight);
            v.incident += u;
            v.incident_mis += u;
            through = v.parent;
        }
    }
}

impl<S> IncidentRecorder<S> {
    /// Sets [`RecordedVertex::split_variance`] on the first child of every split of the
    /// current tree. A tree without a split is a chain, which one pass over it recognises (the
    /// common case, and all of it in renders that do not split); others are small (at most
    /// the integrator's tree caps) and are grouped by parent.
    fn set_split_variances(&mut self) {
        let n = self.current.len();
        // A path that did not split is a chain: every vertex the child of the one before.
        let chain = self
            .current
            .iter()
            .enumerate()
            .all(|(i, v)| v.parent == i.checked_sub(1).map(|p| p as VertexId));
        if chain {
            return;
        }
        // Children per parent (`None`: the camera ray's hits).
        let mut order = std::mem::take(&mut self.order);
        order.clear();
        order.extend(0..n as u32);
        order.sort_by_key(|&i| {
            self.current[i as usize]
                .parent
                .map_or(0, |p| u64::from(p) + 1)
        });
        let key = |v: &RecordedVertex| v.parent.map_or(0, |p| u64::from(p) + 1);
        let mut a = 0;
        while a < n {
            let k = key(&self.current[order[a] as usize]);
            let mut b = a + 1;
            while b < n && key(&self.current[order[b] as usize]) == k {
                b += 1;
            }
            if b - a >= 2 {
                let group = &order[a..b];
                let values = group.iter().map(|&i| {
                    let v = &self.current[i as usize];
                    let albedo = v.vertex.albedo;
                    if albedo > 0.0 {
                        f64::from(crate::color::luminance(v.outgoing()) / albedo)
                    } else {
                        0.0
                    }
                });
                let (mut s1, mut s2) = (0.0f64, 0.0f64);
                for o in values {
                    s1 += o;
                    s2 += o * o;
                }
                let m = (b - a) as f64;
                let variance = (s2 - s1 * s1 / m) / (m - 1.0);
                // The stable sort keeps a group in tree order: its first child comes first.
                // A non-finite child (checked before the clamp, which would turn NaN into 0)
                // leaves the split unmeasured.
                if s1.is_finite() && s2.is_finite() && variance.is_finite() {
                    self.current[group[0] as usize].split_variance = Some(variance.max(0.0) as f32);
                }
            }
            a = b;
        }
        self.order = order;
    }
}

/// `c / beta` per channel, 0 where `beta` is 0 (no light can come back through it).
#[inline]
fn unweight(c: Vec3, beta: Vec3) -> Vec3 {
    let f = |c: f32, b: f32| if b > 0.0 { c / b } else { 0.0 };
    Vec3::new(f(c.x, beta.x), f(c.y, beta.y), f(c.z, beta.z))
}

impl<S: VertexSink> PathRecorder for IncidentRecorder<S> {
    const ENABLED: bool = true;

    fn record_vertex(&mut self, parent: Option<VertexId>, vertex: &PathVertex) -> VertexId {
        if !self.active {
            return 0;
        }
        self.current.push(RecordedVertex {
            vertex: *vertex,
            parent,
            incident: Vec3::ZERO,
            incident_mis: Vec3::ZERO,
            distance: 0.0,
            cost: 1,
            split_variance: None,
        });
        (self.current.len() - 1) as VertexId
    }

    fn add_radiance(&mut self, through: Option<VertexId>, c: Vec3) {
        if self.active {
            self.spread(through, c);
        }
    }

    fn ray_hit(&mut self, id: VertexId, t: f32, le: Vec3, c: Vec3) {
        if !self.active {
            return;
        }
        let v = &mut self.current[id as usize];
        v.distance = t;
        let beta = v.vertex.throughput * v.vertex.weight;
        v.incident += unweight(le, beta);
        v.incident_mis += unweight(c, beta);
        let parent = v.parent;
        self.spread(parent, c);
    }

    fn end_path(&mut self, radiance: Vec3) {
        // Children come after their parents: one backward sweep sums the tree sizes.
        for i in (0..self.current.len()).rev() {
            if let Some(p) = self.current[i].parent {
                let c = self.current[i].cost;
                self.current[p as usize].cost += c;
            }
        }
        self.set_split_variances();
        for v in &self.current {
            self.sink.take(v);
        }
        self.sink.end_sample(radiance);
        self.current.clear();
        self.active = self.sink.wants_current();
    }

    #[inline(always)]
    fn recording(&self) -> bool {
        self.active
    }

    fn begin_pixel(&mut self, ctx: &super::PathContext) {
        self.sink.begin_pixel(ctx);
        // The sink may decide per pixel (the trial records only the technique's pixels).
        self.active = self.sink.wants_current();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrator::NeeRecord;

    struct Keep(Vec<RecordedVertex>);
    impl VertexSink for Keep {
        fn take(&mut self, v: &RecordedVertex) {
            self.0.push(*v);
        }
    }

    fn vertex(nee: f32) -> PathVertex {
        PathVertex {
            position: Vec3::ZERO,
            normal: Vec3::Z,
            geometric_normal: Vec3::Z,
            wo: Vec3::Z,
            wi: Vec3::Z,
            pdf: 1.0,
            delta: false,
            guided: false,
            throughput: Vec3::ONE,
            radiance_before: Vec3::ZERO,
            lobe: crate::bsdf::Lobe::Diffuse,
            weight: Vec3::splat(0.5),
            emission: Vec3::ZERO,
            emission_weight: 1.0,
            nee: NeeRecord {
                contribution: Vec3::splat(nee),
                ..NeeRecord::default()
            },
            decision: crate::integrator::Decision::Continue { survival: 1.0 },
            eta: 1.0,
            roughness: 1.0,
            guide_probability: 0.0,
            guide_pdf: 0.0,
            bsdf_pdf: 1.0,
            adjoint: None,
            pixel_estimate: None,
            albedo: 0.5,
        }
    }

    /// A chain has no split; the children of a split (a parent's vertices) carry their sample
    /// variance of the albedo-normalised outgoing luminance on the first of them only.
    #[test]
    fn a_split_records_its_childrens_variance_once() {
        let mut r = IncidentRecorder::new(Keep(Vec::new()));
        let a = r.record_vertex(None, &vertex(0.0));
        let b = r.record_vertex(Some(a), &vertex(0.0));
        r.record_vertex(Some(b), &vertex(0.0));
        r.end_path(Vec3::ZERO);
        assert!(r.sink.0.iter().all(|v| v.split_variance.is_none()));
        r.sink.0.clear();

        // a splits its next vertex into three children with light samples 0.2, 0.4 and 0.9
        // (albedo 0.5: outgoing 0.4, 0.8, 1.8; mean 1, sample variance 1.04 / 2).
        let a = r.record_vertex(None, &vertex(0.0));
        let b1 = r.record_vertex(Some(a), &vertex(0.2));
        r.record_vertex(Some(b1), &vertex(0.0));
        r.record_vertex(Some(a), &vertex(0.4));
        r.record_vertex(Some(a), &vertex(0.9));
        r.end_path(Vec3::ZERO);
        let v: Vec<Option<f32>> = r.sink.0.iter().map(|x| x.split_variance).collect();
        assert!(matches!(v[1], Some(x) if (x - 0.52).abs() < 1e-6), "{v:?}");
        for i in [0, 2, 3, 4] {
            assert_eq!(v[i], None, "{v:?}");
        }
        r.sink.0.clear();

        // A child whose value is not finite leaves the split unmeasured (not a variance of 0).
        let a = r.record_vertex(None, &vertex(0.0));
        r.record_vertex(Some(a), &vertex(0.2));
        r.record_vertex(Some(a), &vertex(f32::INFINITY));
        r.end_path(Vec3::ZERO);
        assert!(r.sink.0.iter().all(|v| v.split_variance.is_none()));
    }

    /// The split variance is unbiased for the children's variance: over 20 000 splits into 3
    /// children with light samples u ~ U[0, 1) (albedo 0.5: outgoing 2u, variance 1/3), the
    /// mean estimate is within 4 standard errors of 1/3 (dividing by m instead of m − 1
    /// would give 2/9, about 90 standard errors off).
    #[test]
    fn split_variance_is_unbiased() {
        use crate::sampling::rng::{mix64, to_unit_f32};
        let mut r = IncidentRecorder::new(Keep(Vec::new()));
        let n = 20_000u64;
        for k in 0..n {
            let a = r.record_vertex(None, &vertex(0.0));
            for c in 0..3 {
                r.record_vertex(Some(a), &vertex(to_unit_f32(mix64(k * 3 + c + 1))));
            }
            r.end_path(Vec3::ZERO);
        }
        let v: Vec<f64> = r
            .sink
            .0
            .iter()
            .filter_map(|x| x.split_variance.map(f64::from))
            .collect();
        assert_eq!(v.len() as u64, n, "one measurement per split");
        let mean = v.iter().sum::<f64>() / n as f64;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        let se = sd / (n as f64).sqrt();
        assert!(
            (mean - 1.0 / 3.0).abs() < 4.0 * se,
            "mean {mean}, expected 1/3 ± {se}"
        );
    }

    /// A tree a → (b → d, c): costs are subtree sizes (4, 2, 1, 1), and a vertex's outgoing
    /// radiance is its light sample plus weight × what its direction brought.
    #[test]
    fn costs_are_subtree_sizes_and_outgoing_adds_the_light_sample() {
        let mut r = IncidentRecorder::new(Keep(Vec::new()));
        let a = r.record_vertex(None, &vertex(0.1));
        let b = r.record_vertex(Some(a), &vertex(0.2));
        let c = r.record_vertex(Some(a), &vertex(0.0));
        let _d = r.record_vertex(Some(b), &vertex(0.0));
        // Light 0.4 (throughput-weighted: a's throughput 1 × weight 0.5 → 0.8 arrived at a)
        // reached the camera through b (its light sample, handed to a).
        r.add_radiance(Some(a), Vec3::splat(0.4));
        let _ = c;
        r.end_path(Vec3::ZERO);
        let v = &r.sink.0;
        let costs: Vec<u32> = v.iter().map(|x| x.cost).collect();
        assert_eq!(costs, vec![4, 2, 1, 1]);
        // a: 0.1 + 0.5 × 0.8 = 0.5.
        assert!(
            (v[0].outgoing().x - 0.5).abs() < 1e-6,
            "{:?}",
            v[0].outgoing()
        );
        assert!((v[1].outgoing().x - 0.2).abs() < 1e-6);
    }
}
