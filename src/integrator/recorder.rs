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
    /// Is the current camera sample recorded (the sink wants it)?
    active: bool,
    pub sink: S,
}

impl<S: VertexSink> IncidentRecorder<S> {
    pub fn new(sink: S) -> Self {
        Self {
            current: Vec::new(),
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
        for v in &self.current {
            self.sink.take(v);
        }
        self.sink.end_sample(radiance);
        self.current.clear();
        self.active = self.sink.wants_current();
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
