//! Integrators: radiance estimates for one camera sample. One module, three estimators chosen
//! by `integrator.kind` (see [`path`]).
//!
//! # Where a new technique plugs in
//! - **How a direction is sampled and weighed**: [`scatter::Scatter`] is the only thing the path
//!   loop samples from or takes a pdf of (throughput weight, emission MIS, light-sample MIS).
//!   Path guiding adds its learned distribution there ([`scatter::Guide`]).
//! - **Whether a path goes on**: [`termination::Termination`] decides after every bounce and at
//!   every vertex: stop, continue (roulette) or split into children ([`Decision::Split`]); the
//!   path loop follows children on a small explicit stack, each with its own
//!   [`SampleStream::branch`](crate::sampling::SampleStream::branch) stream.
//! - **What a learner sees**: a [`PathRecorder`] receives every scattering vertex and the
//!   radiance that later reaches the camera through it, so the incident radiance at each vertex
//!   is known even when paths split. The no-op recorder compiles away.
//! - **What the path knows of its pixel**: [`PathContext`] (pixel, pass, pixel estimate).

pub mod path;
pub mod recorder;
pub mod scatter;
pub mod termination;

pub use path::{IntegratorKind, PathTracer, SampleResult};
pub use scatter::{Guide, GuideField, Scatter, ScatterSample};
pub use termination::{Decision, RouletteKind, Termination, TerminationContext, WeightWindow};

use glam::Vec3;

/// What a camera sample knows of where it is going: handed to the integrator with the ray.
#[derive(Clone, Copy, Debug, Default)]
pub struct PathContext {
    /// Pixel index (y · width + x).
    pub pixel: u32,
    /// The render pass this sample belongs to.
    pub pass: u32,
    /// The pixel's estimated value (luminance) from earlier passes, if a learner provides one.
    pub pixel_estimate: Option<f32>,
    /// Render this pixel with the plain tracer (the learner's trial of its technique against
    /// the plain path tracer, [`PathTracer::plain_termination`]).
    pub plain: bool,
    /// Render this pixel with the technique's splitting, held back elsewhere until the trial
    /// has judged it ([`PathTracer::split_termination`]).
    pub split: bool,
}

/// One scattering vertex of a path, as a recorder sees it.
#[derive(Clone, Copy, Debug)]
pub struct PathVertex {
    pub position: Vec3,
    /// Shading normal, oriented as the BSDF used it.
    pub normal: Vec3,
    /// Geometric normal, oriented as the BSDF used it.
    pub geometric_normal: Vec3,
    /// Direction towards the previous vertex.
    pub wo: Vec3,
    /// Sampled direction towards the next vertex (zero when sampling failed: the vertex still
    /// carries its light sample).
    pub wi: Vec3,
    /// Solid-angle pdf of `wi` under the vertex's whole strategy (for delta lobes, the lobe
    /// probability; 0 when sampling failed).
    pub pdf: f32,
    pub delta: bool,
    /// Was `wi` drawn from a guiding distribution?
    pub guided: bool,
    /// Path throughput up to (not including) this vertex's scattering.
    pub throughput: Vec3,
    /// Radiance the camera sample had gathered before this vertex scattered.
    pub radiance_before: Vec3,
    /// The BSDF lobe that produced `wi` and its weight f·cos/pdf.
    pub lobe: crate::bsdf::Lobe,
    pub weight: Vec3,
    /// Emission found at this vertex (unweighted) and its MIS weight.
    pub emission: Vec3,
    pub emission_weight: f32,
    /// The light sample taken at this vertex.
    pub nee: NeeRecord,
    /// The decision taken at this vertex (before its light sample) and the survival
    /// probability / split factor it applied (1 when none).
    pub decision: termination::Decision,
    /// Relative index of refraction of the material (η), and its GGX roughness α.
    pub eta: f32,
    pub roughness: f32,
    /// Selection probability of the guide at this vertex (0 when unguided), and the guide's
    /// own density at `wi` (0 when unguided or the recorder is not `DETAILED`).
    pub guide_probability: f32,
    pub guide_pdf: f32,
    /// The BSDF's own density at `wi` (0 for delta lobes or when sampling failed).
    pub bsdf_pdf: f32,
    /// The adjoint and pixel estimates the termination policy saw here, if any.
    pub adjoint: Option<f32>,
    pub pixel_estimate: Option<f32>,
    /// Luminance of the BSDF's albedo (what a learner normalises leaving radiance by).
    pub albedo: f32,
}

/// What next-event estimation did at a vertex.
#[derive(Clone, Copy, Debug, Default)]
pub struct NeeRecord {
    pub light: Option<u32>,
    /// Direction towards the light sample (zero when none was drawn).
    pub wi: Vec3,
    /// Selection probability × solid-angle pdf of the light sample.
    pub light_pdf: f32,
    /// The scattering strategy's pdf for the same direction.
    pub bsdf_pdf: f32,
    pub mis_weight: f32,
    pub occluded: bool,
    /// Unweighted incident radiance of the sample (0 if occluded).
    pub li: Vec3,
    /// The sample's contribution before the path throughput.
    pub contribution: Vec3,
}

/// Identifies a recorded vertex within one camera sample.
pub type VertexId = u32;

/// Receives the vertices of every camera sample (per thread, so no locks) and the radiance
/// that reaches the camera through them. Contributions are handed over already multiplied by
/// the path throughput, with the vertex they passed through; a recorder divides by the
/// throughput after each vertex to get that vertex's incident radiance, which stays right
/// when paths split (each child adds its own share, weighted by its 1/q).
pub trait PathRecorder {
    /// `false` lets the integrator skip building vertices at all.
    const ENABLED: bool;
    /// Also fill the fields that cost extra work and only traces read (`guide_pdf`).
    const DETAILED: bool = false;
    /// A scattering vertex, found by the ray sampled at `parent` (None: the camera ray).
    fn record_vertex(&mut self, parent: Option<VertexId>, vertex: &PathVertex) -> VertexId;
    /// `c` (throughput-weighted) reached the camera through vertex `through` and all its
    /// ancestors (None: through no vertex, e.g. emission seen by the camera ray).
    fn add_radiance(&mut self, _through: Option<VertexId>, _c: Vec3) {}
    /// The ray sampled at `id` ended at distance `t` (∞: it left the scene) where it found
    /// emitted radiance Le, handed over as `le` = throughput × Le (not MIS-weighted: it is
    /// what arrived at `id` along its sampled direction), which reached the camera as `c`
    /// (MIS-weighted) through `id`'s ancestors.
    fn ray_hit(&mut self, _id: VertexId, _t: f32, _le: Vec3, _c: Vec3) {}
    /// The camera sample is done; `radiance` is its estimate.
    fn end_path(&mut self, radiance: Vec3);
    /// Does the current camera sample record its vertices? (A learner that subsamples its
    /// training samples skips most camera samples of a pass: the path loop then builds no
    /// vertex for them. A learner that has stopped gets no recorder at all, see
    /// `render::learner::Frozen`.)
    #[inline(always)]
    fn recording(&self) -> bool {
        Self::ENABLED
    }
    /// The camera samples that follow are pixel `ctx.pixel`'s.
    fn begin_pixel(&mut self, _ctx: &PathContext) {}
}

/// The recorder of a render without learning: does nothing, costs nothing.
pub struct NoRecorder;

impl PathRecorder for NoRecorder {
    const ENABLED: bool = false;
    #[inline(always)]
    fn record_vertex(&mut self, _parent: Option<VertexId>, _vertex: &PathVertex) -> VertexId {
        0
    }
    #[inline(always)]
    fn end_path(&mut self, _radiance: Vec3) {}
}

/// Rays traced, by kind, and what the termination policy did at vertices.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct RayCounts {
    pub camera: u64,
    pub extension: u64,
    pub shadow: u64,
    /// Paths stopped by a decision at a vertex (weight-window roulette).
    pub vertex_kills: u64,
    /// Splits, the children they made (the continuing path included), and splits a cap cut.
    pub splits: u64,
    pub split_children: u64,
    pub splits_capped: u64,
    /// Vertices that sampled with a guiding distribution in the mix.
    pub guided_vertices: u64,
}

impl RayCounts {
    pub fn add(&mut self, o: &RayCounts) {
        self.camera += o.camera;
        self.extension += o.extension;
        self.shadow += o.shadow;
        self.vertex_kills += o.vertex_kills;
        self.splits += o.splits;
        self.split_children += o.split_children;
        self.splits_capped += o.splits_capped;
        self.guided_vertices += o.guided_vertices;
    }

    pub fn total(&self) -> u64 {
        self.camera + self.extension + self.shadow
    }
}
