//! Integrators: radiance estimates for one camera sample. One module, three estimators chosen
//! by `integrator.kind` (see [`path`]), plus the interfaces later techniques build on: a
//! [`PathRecorder`] that sees every path vertex (for path guiding) and a
//! [`termination::Termination`] policy consulted after every bounce (for adjoint-driven
//! roulette). Both cost nothing when unused: the recorder is a generic parameter, and the
//! no-op recorder compiles away.

pub mod path;
pub mod termination;

pub use path::{IntegratorKind, PathTracer, SampleResult};
pub use termination::{Decision, RouletteKind, Termination, TerminationContext};

use glam::Vec3;

/// One scattering vertex of a path, as a recorder sees it.
#[derive(Clone, Copy, Debug)]
pub struct PathVertex {
    pub position: Vec3,
    pub normal: Vec3,
    /// Direction towards the previous vertex.
    pub wo: Vec3,
    /// Sampled direction towards the next vertex.
    pub wi: Vec3,
    /// Solid-angle pdf of `wi` (for delta lobes, the lobe probability).
    pub pdf: f32,
    pub delta: bool,
    /// Path throughput up to (not including) this vertex's scattering.
    pub throughput: Vec3,
    /// Radiance the path had gathered before this vertex scattered.
    pub radiance_before: Vec3,
    /// The BSDF lobe that produced `wi` and its weight f·cos/pdf.
    pub lobe: crate::bsdf::Lobe,
    pub weight: Vec3,
    /// Emission found at this vertex (unweighted) and its MIS weight.
    pub emission: Vec3,
    pub emission_weight: f32,
    /// The light sample taken at this vertex.
    pub nee: NeeRecord,
}

/// What next-event estimation did at a vertex (for traces).
#[derive(Clone, Copy, Debug, Default)]
pub struct NeeRecord {
    pub light: Option<u32>,
    /// Selection probability × solid-angle pdf of the light sample.
    pub light_pdf: f32,
    /// The BSDF's pdf for the same direction.
    pub bsdf_pdf: f32,
    pub mis_weight: f32,
    pub occluded: bool,
    /// The sample's contribution before the path throughput.
    pub contribution: Vec3,
}

/// Receives the vertices of every path (per thread, so no locks), then the path's final
/// radiance so the incident radiance at each vertex can be reconstructed.
pub trait PathRecorder {
    /// `false` lets the integrator skip building vertices at all.
    const ENABLED: bool;
    fn record_vertex(&mut self, vertex: &PathVertex);
    fn end_path(&mut self, radiance: Vec3);
}

/// The recorder of a render without learning: does nothing, costs nothing.
pub struct NoRecorder;

impl PathRecorder for NoRecorder {
    const ENABLED: bool = false;
    #[inline(always)]
    fn record_vertex(&mut self, _vertex: &PathVertex) {}
    #[inline(always)]
    fn end_path(&mut self, _radiance: Vec3) {}
}

/// Rays traced, by kind.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct RayCounts {
    pub camera: u64,
    pub extension: u64,
    pub shadow: u64,
}

impl RayCounts {
    pub fn add(&mut self, o: &RayCounts) {
        self.camera += o.camera;
        self.extension += o.extension;
        self.shadow += o.shadow;
    }

    pub fn total(&self) -> u64 {
        self.camera + self.extension + self.shadow
    }
}
