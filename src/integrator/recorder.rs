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
}

/// Where finished vertices go (a learner's training buffer).
pub trait VertexSink {
    fn take(&mut self, v: &RecordedVertex);
    /// The camera sample whose vertices were just handed over is complete.
    fn end_sample(&mut self) {}
}

/// Collects the path tree of the current camera sample and hands each vertex to its sink
/// when the sample ends.
pub struct IncidentRecorder<S> {
    current: Vec<RecordedVertex>,
    pub sink: S,
}

impl<S: VertexSink> IncidentRecorder<S> {
    pub fn new(sink: S) -> Self {
        Self {
            current: Vec::new(),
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
        self.current.push(RecordedVertex {
            vertex: *vertex,
            parent,
            incident: Vec3::ZERO,
            incident_mis: Vec3::ZERO,
            distance: 0.0,
        });
        (self.current.len() - 1) as VertexId
    }

    fn add_radiance(&mut self, through: Option<VertexId>, c: Vec3) {
        self.spread(through, c);
    }

    fn ray_hit(&mut self, id: VertexId, t: f32, le: Vec3, c: Vec3) {
        let v = &mut self.current[id as usize];
        v.distance = t;
        let beta = v.vertex.throughput * v.vertex.weight;
        v.incident += unweight(le, beta);
        v.incident_mis += unweight(c, beta);
        let parent = v.parent;
        self.spread(parent, c);
    }

    fn end_path(&mut self, _radiance: Vec3) {
        for v in &self.current {
            self.sink.take(v);
        }
        self.sink.end_sample();
        self.current.clear();
    }
}
