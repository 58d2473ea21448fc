//! The unidirectional path tracer (Kajiya 1986) with three estimators of direct light:
//!
//! - `bsdf`: BSDF sampling only; emission counts when a path hits an emitter. Punctual lights,
//!   which no ray can hit, contribute nothing: this is the plain baseline.
//! - `nee`: next-event estimation only: every non-delta vertex samples one light; emission
//!   found by BSDF rays counts only for camera rays and after delta bounces.
//! - `mis`: both, weighted by the power heuristic with β = 2 (Veach 1997, §9.2.4).
//!
//! Depth follows Mitsuba 3: `max_depth` 1 shows emitters seen directly, 2 adds direct
//! illumination, and so on; −1 is unlimited (bounded by Russian roulette).

use super::scatter::{Scatter, ScatterSample};
use super::termination::{Decision, Termination, TerminationContext};
use super::{NeeRecord, PathContext, PathRecorder, PathVertex, RayCounts, VertexId};
use crate::accel::{Accel, Ray};
use crate::bsdf::Bsdf;
use crate::light::{LightSampler, LightSet};
use crate::sampling::SampleStream;
use crate::sampling::warp::Frame;
use crate::scene::mesh::flags;
use crate::scene::{AlphaMode, Scene};
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// The `integrator.kind` setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum IntegratorKind {
    Bsdf,
    Nee,
    Mis,
}

/// The radiance estimate of one camera sample plus the first-hit AOVs.
#[derive(Clone, Copy, Debug, Default)]
pub struct SampleResult {
    pub radiance: Vec3,
    pub albedo: Vec3,
    pub normal: Vec3,
    /// Distance to the first hit (0 if the camera ray escaped).
    pub depth: f32,
}

/// Power heuristic with β = 2.
#[inline]
fn power_heuristic(a: f32, b: f32) -> f32 {
    let (a2, b2) = (a * a, b * b);
    if a2.is_infinite() {
        return 1.0;
    }
    if a2 + b2 > 0.0 { a2 / (a2 + b2) } else { 0.0 }
}

/// Everything the integrator reads; shared by all threads, read-only during a pass.
#[derive(Clone)]
pub struct PathTracer<'a> {
    pub scene: &'a Scene,
    pub accel: &'a Accel,
    pub lights: &'a LightSet,
    pub light_sampler: &'a LightSampler,
    pub kind: IntegratorKind,
    /// Mitsuba convention; `u32::MAX` for unlimited.
    pub max_depth: u32,
    pub termination: Termination,
    /// A fixed adjoint estimate for the weight-window policy (a learner replaces it).
    pub adjoint: Option<f32>,
    /// Path guiding's field, when a learner has trained one.
    pub guide: Option<super::scatter::GuideField<'a>>,
    /// The plain path tracer's termination, for pixels whose context says `plain`: they are
    /// traced without guide or adjoint under this policy (a learner's trial, see
    /// `render::guiding`). None: every pixel uses this tracer as it is.
    pub plain_termination: Option<Termination>,
    /// The technique's termination with splitting, for pixels whose context says `split`
    /// (the trial's judge of splitting, which the other pixels hold back until then). None:
    /// every pixel uses this tracer's.
    pub split_termination: Option<Termination>,
    test_alpha: bool,
}

/// Surface data at a hit.
struct Shading {
    p: Vec3,
    /// Geometric normal, front face (winding) orientation.
    ng: Vec3,
    ns: Vec3,
    /// TEXCOORD_0 and TEXCOORD_1.
    uv: [Vec2; 2],
    material: u32,
    front: bool,
}

/// Random dimensions used by the camera ray (pixel jitter).
pub const CAMERA_DIMENSIONS: u32 = 2;
/// Random dimensions of one bounce, a fixed block whatever the path does: light selection (1),
/// light sample (2), lobe/strategy choice (1), direction (2), termination (1). A child of a
/// split keeps the layout on its own branched stream.
pub const BOUNCE_DIMENSIONS: u32 = 7;

/// Bounces whose dimensions come from Sobol' points with `integrator.sampler = "sobol"` (the
/// camera's come from them too): stratification pays most in the first bounces (the direct
/// light and the first indirect bounce of every pixel) and costs a few integer operations per
/// draw, so deeper bounces keep the cheaper independent numbers.
pub const SOBOL_BOUNCES: u32 = 1;

/// The leading dimensions of a camera sample that come from Sobol' points.
pub fn qmc_dimensions(sampler: crate::sampling::sobol::SamplerKind) -> u32 {
    match sampler {
        crate::sampling::sobol::SamplerKind::Independent => 0,
        crate::sampling::sobol::SamplerKind::Sobol => bounce_dimension(SOBOL_BOUNCES),
    }
}

/// First dimension of the block of the bounce at `depth`.
#[inline]
pub fn bounce_dimension(depth: u32) -> u32 {
    CAMERA_DIMENSIONS.wrapping_add(BOUNCE_DIMENSIONS.wrapping_mul(depth))
}

/// Paths (the camera path and every child of a split) of one camera sample's tree, at most:
/// with `max_depth` this bounds the work of one sample to MAX_TREE_PATHS × max_depth vertices.
pub const MAX_TREE_PATHS: u32 = 64;
/// Once a tree has this many vertices it splits no more (for unlimited depth).
pub const MAX_TREE_VERTICES: u32 = 1024;

/// One path (or child of a split) being followed.
struct PathState {
    ray: Ray,
    beta: Vec3,
    eta_scale: f32,
    depth: u32,
    prev: Previous,
    stream: SampleStream,
    /// The recorded vertex whose sampled direction `ray` follows.
    parent: Option<VertexId>,
    /// For a child of a split: the vertex already found (its emission already counted).
    found: Option<crate::accel::Hit>,
}

/// What a camera sample's path tree gathers.
struct Accumulator {
    radiance: Vec3,
    tree_vertices: u32,
    paths: u32,
    pending: Vec<PathState>,
}

/// State of the previous scattering vertex, for MIS of emission found by BSDF sampling.
#[derive(Clone, Copy)]
struct Previous {
    p: Vec3,
    /// The normal its light sample was chosen with (so `pmf` sees what `sample` saw).
    n: Vec3,
    pdf: f32,
    delta: bool,
}

impl<'a> PathTracer<'a> {
    pub fn new(
        scene: &'a Scene,
        accel: &'a Accel,
        lights: &'a LightSet,
        light_sampler: &'a LightSampler,
        kind: IntegratorKind,
        max_depth: i32,
        termination: Termination,
    ) -> Self {
        let max_depth = if max_depth < 0 {
            u32::MAX
        } else {
            max_depth as u32
        };
        let test_alpha = scene.has_masked_materials();
        Self {
            scene,
            accel,
            lights,
            light_sampler,
            kind,
            max_depth,
            termination,
            adjoint: None,
            guide: None,
            plain_termination: None,
            split_termination: None,
            test_alpha,
        }
    }

    /// Alpha test (only called when the scene has masked or blended materials): a masked
    /// surface is there where its alpha reaches the cutoff; a blended one is met with
    /// probability α, decided by a hash of the ray and the triangle (as pbrt-v4's stochastic
    /// alpha does), so the decision is a uniform variate fixed by the path's own random
    /// numbers: deterministic for a seed, whatever the thread count. The expected image is
    /// α × surface + (1 − α) × what lies behind, for camera, bounce and shadow rays alike.
    #[inline]
    fn alpha_accepts(&self, ray: &Ray, tri: usize, b: Vec2) -> bool {
        let t = &self.scene.mesh.triangles[tri];
        if t.flags & flags::MASKED == 0 {
            return true;
        }
        let m = &self.scene.materials[t.material as usize];
        let uv = self.scene.mesh.uvs_at(tri, b);
        match m.alpha_mode {
            AlphaMode::Opaque => true,
            AlphaMode::Mask(cutoff) => m.alpha(&uv, &self.scene.textures) >= cutoff,
            AlphaMode::Blend => {
                let alpha = m.alpha(&uv, &self.scene.textures);
                let (o, d) = (ray.origin, ray.direction);
                let words = [o.x, o.y, o.z, d.x, d.y, d.z].map(f32::to_bits);
                let words = [
                    words[0], words[1], words[2], words[3], words[4], words[5], tri as u32,
                ];
                alpha >= 1.0 || crate::sampling::rng::hash_to_unit(&words) < alpha
            }
        }
    }

    #[inline]
    pub fn intersect(&self, ray: &Ray) -> Option<crate::accel::Hit> {
        self.accel
            .intersect(ray, self.test_alpha, |t, b| self.alpha_accepts(ray, t, b))
    }

    #[inline]
    pub fn occluded(&self, ray: &Ray) -> bool {
        self.accel
            .occluded(ray, self.test_alpha, |t, b| self.alpha_accepts(ray, t, b))
    }

    /// Reconstructs the surface at a hit: position from barycentrics (more accurate than
    /// o + t·d), geometric and shading normals, texture coordinates, normal mapping.
    fn shade(&self, hit: &crate::accel::Hit) -> Shading {
        let mesh = &self.scene.mesh;
        let t = &mesh.triangles[hit.triangle as usize];
        let [a, b, c] = mesh.vertices(hit.triangle as usize);
        let (b1, b2) = (hit.barycentrics.x, hit.barycentrics.y);
        let b0 = 1.0 - b1 - b2;
        let p = a * b0 + b * b1 + c * b2;
        let ng = (b - a).cross(c - a).normalize();
        let [i0, i1, i2] = t.v.map(|i| i as usize);
        let mut ns = ng;
        if t.flags & flags::NORMALS != 0 {
            let n = mesh.normals[i0] * b0 + mesh.normals[i1] * b1 + mesh.normals[i2] * b2;
            let n = n.normalize_or_zero();
            if n != Vec3::ZERO {
                // Vertex normals that disagree with the winding are taken as flipped data.
                ns = if n.dot(ng) < 0.0 { -n } else { n };
            }
        }
        let mut uv = [Vec2::ZERO; 2];
        let m = &self.scene.materials[t.material as usize];
        if t.flags & (flags::UVS | flags::UVS1) != 0 && m.uses_textures() {
            uv = mesh.uvs_at(hit.triangle as usize, hit.barycentrics);
            let nt_set = m.normal_texture.map_or(flags::UVS, |nt| {
                if nt.uv.set == 1 {
                    flags::UVS1
                } else {
                    flags::UVS
                }
            });
            if let Some(nt) = m.normal_texture
                && t.flags & nt_set != 0
            {
                let (tangent, sign) = if t.flags & flags::TANGENTS != 0 {
                    let tv =
                        mesh.tangents[i0] * b0 + mesh.tangents[i1] * b1 + mesh.tangents[i2] * b2;
                    (
                        tv.truncate(),
                        if mesh.tangents[i0].w < 0.0 { -1.0 } else { 1.0 },
                    )
                } else {
                    // No TANGENT attribute: derive the frame from the parameterisation the
                    // normal map is read with (dp/du and the handedness of dp/dv, after its
                    // texture transform), per triangle.
                    let set = if nt.uv.set == 1 {
                        &mesh.uvs1
                    } else {
                        &mesh.uvs
                    };
                    let map = |i: usize| nt.uv.apply(&[set[i], set[i]]);
                    let (uv0, uv1, uv2) = (map(i0), map(i1), map(i2));
                    let (d1, d2) = (uv1 - uv0, uv2 - uv0);
                    let det = d1.x * d2.y - d1.y * d2.x;
                    if det.abs() > 1e-12 {
                        let inv = 1.0 / det;
                        let dpdu = ((b - a) * d2.y - (c - a) * d1.y) * inv;
                        let dpdv = ((c - a) * d1.x - (b - a) * d2.x) * inv;
                        // glTF normal maps have +Y towards −V (image up).
                        let sign = if ns.cross(dpdu).dot(-dpdv) >= 0.0 {
                            1.0
                        } else {
                            -1.0
                        };
                        (dpdu, sign)
                    } else {
                        (Vec3::ZERO, 1.0)
                    }
                };
                let frame = Frame::from_normal_tangent(ns, tangent);
                if frame.s.dot(tangent) > 0.0 {
                    let tex = nt.sample(&uv, &self.scene.textures);
                    let mut tn = Vec3::new(tex.x * 2.0 - 1.0, tex.y * 2.0 - 1.0, tex.z * 2.0 - 1.0);
                    tn.x *= m.normal_scale;
                    tn.y *= m.normal_scale;
                    let bit = ns.cross(frame.s) * sign;
                    let mapped = (frame.s * tn.x + bit * tn.y + ns * tn.z).normalize_or_zero();
                    if mapped != Vec3::ZERO && mapped.is_finite() {
                        ns = mapped;
                    }
                }
            }
        }
        Shading {
            p,
            ng,
            ns,
            uv,
            material: t.material,
            front: true,
        }
    }

    /// Estimates the radiance arriving at the camera along `ray`, drawing from `stream` (whose
    /// first [`CAMERA_DIMENSIONS`] the caller used for the ray). A path that splits continues
    /// as several children on a small explicit stack; without splitting the stack is never
    /// touched (it does not allocate).
    pub fn li<R: PathRecorder>(
        &self,
        ray: Ray,
        ctx: &PathContext,
        stream: SampleStream,
        counts: &mut RayCounts,
        recorder: &mut R,
    ) -> SampleResult {
        // A learner's trial: the plain tracer's pixels (no guide, no adjoint) and those of
        // the technique with its splitting run on a tracer with that termination.
        let arm = match (ctx.plain, ctx.split) {
            (true, _) => self.plain_termination.map(|t| (t, true)),
            (false, true) => self.split_termination.map(|t| (t, false)),
            (false, false) => None,
        };
        if let Some((termination, plain)) = arm {
            let tracer = PathTracer {
                termination,
                adjoint: self.adjoint.filter(|_| !plain),
                guide: self.guide.filter(|_| !plain),
                plain_termination: None,
                split_termination: None,
                ..self.clone()
            };
            return tracer.li(ray, ctx, stream, counts, recorder);
        }
        let mut out = SampleResult::default();
        let mut acc = Accumulator {
            radiance: Vec3::ZERO,
            tree_vertices: 0,
            paths: 1,
            pending: Vec::new(),
        };
        counts.camera += 1;
        let mut state = PathState {
            prev: Previous {
                p: ray.origin,
                n: Vec3::ZERO,
                pdf: 0.0,
                delta: true,
            },
            ray,
            beta: Vec3::ONE,
            eta_scale: 1.0,
            depth: 0,
            stream,
            parent: None,
            found: None,
        };
        // The guide's product mixture of the current vertex: one buffer per camera sample,
        // so no mixture is built or moved per vertex (only touched when guiding is on).
        let mut scratch: Option<crate::guiding::VmfMixture> = None;
        loop {
            while self.bounce(
                &mut state,
                ctx,
                &mut acc,
                &mut out,
                counts,
                recorder,
                &mut scratch,
            ) {}
            match acc.pending.pop() {
                Some(child) => state = child,
                None => break,
            }
        }
        if R::ENABLED {
            recorder.end_path(acc.radiance);
        }
        out.radiance = acc.radiance;
        out
    }

    #[allow(clippy::too_many_arguments)]
    /// One bounce of a path: finds the next vertex (or the environment), adds its emission,
    /// lets the termination policy decide, samples a light and the next direction. Returns
    /// whether the path goes on. Inlined into [`Self::li`], so the path state stays in
    /// registers (as one function, the loop it replaced was 24% faster than an outlined one).
    #[inline(always)]
    fn bounce<R: PathRecorder>(
        &self,
        st: &mut PathState,
        ctx: &PathContext,
        acc: &mut Accumulator,
        out: &mut SampleResult,
        counts: &mut RayCounts,
        recorder: &mut R,
        scratch: &mut Option<crate::guiding::VmfMixture>,
    ) -> bool {
        let scene = self.scene;
        let (hit, child) = match st.found.take() {
            // A child of a split starts at the vertex its parent found and counted.
            Some(hit) => (hit, true),
            None => match self.intersect(&st.ray) {
                Some(hit) => (hit, false),
                None => {
                    self.escape(st, acc, recorder);
                    return false;
                }
            },
        };
        acc.tree_vertices += 1;
        let mut sh = self.shade(&hit);
        let wo = -st.ray.direction;
        sh.front = wo.dot(sh.ng) > 0.0;
        // A ray that meets the back of a KHR_materials_volume surface travelled inside its
        // medium (closed, outward-wound meshes, as the extension requires): Beer–Lambert
        // attenuation over the segment.
        if !child
            && !sh.front
            && let Some(v) = scene.materials[sh.material as usize].volume
        {
            st.beta *= v.transmittance(hit.t);
        }
        let emission = if child {
            (Vec3::ZERO, 0.0)
        } else {
            self.emission_at(st, &hit, &sh, acc, recorder)
        };
        if st.depth == 0 {
            out.depth = hit.t;
            out.normal = sh.ns;
        }
        if st.depth + 1 >= self.max_depth {
            return false;
        }
        let material = &scene.materials[sh.material as usize];
        let m = material.evaluate(&sh.uv, &scene.textures);
        let (ng, ns, ns_diffuse) = orient_normals(&m, &sh, wo);
        let frame = Frame::from_normal(ns);
        let mut bsdf = Bsdf::new(&m, frame, ng, wo);
        // In place: the BSDF is a few hundred bytes, and a by-value builder copied it twice.
        bsdf.set_diffuse_normal(ns_diffuse);
        if st.depth == 0 {
            out.albedo = bsdf.albedo();
        }
        if bsdf.is_black() {
            return false;
        }
        // A child of a split starts at the vertex whose decision made it: it does not decide
        // there again (with its weight 1/q it would only re-split, recursively, where q was
        // capped at `max_split`, up to the tree's caps).
        let wants_adjoint = st.depth > 0 && !child && self.termination.decides_at_vertex();
        let (scatter, field_adjoint) = match &self.guide {
            Some(g) => {
                let buffer = scratch.get_or_insert_with(crate::guiding::VmfMixture::uniform);
                g.at(&bsdf, sh.p, ns, wants_adjoint, buffer)
            }
            None => (Scatter::new(&bsdf), self.adjoint.map(|a| (a, a))),
        };
        if scatter.is_guided() {
            counts.guided_vertices += 1;
        }

        // Roulette or splitting at this vertex (policies that need the vertex).
        let mut decision = Decision::Continue { survival: 1.0 };
        let mut vertex_adjoint = None;
        if wants_adjoint {
            vertex_adjoint = field_adjoint.map(|a| a.0);
            decision = self.decide_at_vertex(st, ctx, &hit, acc, counts, field_adjoint);
            if decision == Decision::Stop {
                counts.vertex_kills += 1;
                return false;
            }
        }
        st.stream.set_dimension(bounce_dimension(st.depth));

        // The normal the light sampler bounds the receiver's cosine with: the side that
        // receives light, or none for a surface that also transmits.
        let n_sel = if m.transmission > 0.0 { Vec3::ZERO } else { ng };

        let radiance_before = acc.radiance;
        let nee = self.next_event(st, &scatter, &sh, ng, n_sel, wo, acc, counts, recorder);

        // The next direction.
        let u_lobe = st.stream.next_1d();
        let u_dir = st.stream.next_2d();
        let sample = scatter.sample(wo, u_lobe, u_dir);
        let mut id = 0;
        if R::ENABLED && recorder.recording() {
            let at = VertexAt {
                p: sh.p,
                ns,
                ng,
                wo,
                radiance_before,
                emission,
                nee,
                decision,
                eta: m.ior,
                adjoint: vertex_adjoint,
                pixel_estimate: ctx.pixel_estimate,
            };
            id = record_vertex(recorder, st, &scatter, sample, &at);
        }
        let Some(s) = sample else {
            return false;
        };
        self.continue_path(st, &m, &sh, ng, n_sel, wo, s, counts, id)
    }

    /// Next-event estimation at a vertex: one light sample added to the estimate (and handed
    /// to the recorder), or, for the `bsdf` integrator and delta-only vertices, the same
    /// random dimensions skipped so the block layout stays fixed.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn next_event<R: PathRecorder>(
        &self,
        st: &mut PathState,
        scatter: &Scatter,
        sh: &Shading,
        ng: Vec3,
        n_sel: Vec3,
        wo: Vec3,
        acc: &mut Accumulator,
        counts: &mut RayCounts,
        recorder: &mut R,
    ) -> NeeRecord {
        if self.kind == IntegratorKind::Bsdf || scatter.is_delta_only() {
            st.stream.next_1d();
            st.stream.next_2d();
            return NeeRecord::default();
        }
        let nee = self.sample_direct(scatter, sh.p, ng, n_sel, wo, &mut st.stream, counts);
        let c = st.beta * nee.contribution;
        acc.radiance += c;
        if R::ENABLED {
            recorder.add_radiance(st.parent, c);
        }
        nee
    }

    /// Applies a sampled direction to the path: throughput, η scale, MIS state, the next ray,
    /// and the termination policy's decision before that ray is traced.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn continue_path(
        &self,
        st: &mut PathState,
        m: &crate::scene::MaterialSample,
        sh: &Shading,
        ng: Vec3,
        n_sel: Vec3,
        wo: Vec3,
        s: ScatterSample,
        counts: &mut RayCounts,
        id: VertexId,
    ) -> bool {
        st.beta *= s.weight;
        if !m.thin_walled
            && (s.lobe == crate::bsdf::Lobe::SpecularTransmission
                || s.lobe == crate::bsdf::Lobe::GlossyTransmission)
        {
            // Radiance scales by 1/η² through a refraction; undo that for roulette.
            let entering = wo.dot(sh.ng) > 0.0;
            st.eta_scale *= if entering {
                m.ior * m.ior
            } else {
                1.0 / (m.ior * m.ior)
            };
        }
        if !(st.beta.max_element() > 0.0) || !st.beta.is_finite() {
            return false;
        }
        st.prev = Previous {
            p: sh.p,
            n: n_sel,
            pdf: s.pdf,
            delta: s.lobe.is_delta(),
        };
        st.parent = Some(id);
        st.depth += 1;
        st.ray = self.accel.spawn_ray(sh.p, ng, s.wi);
        counts.extension += 1;

        let u_rr = st.stream.next_1d();
        let ctx = TerminationContext {
            depth: st.depth,
            throughput: st.beta,
            eta_scale: st.eta_scale,
            pixel_estimate: None,
            adjoint: None,
            adjoint_spread: None,
        };
        match self.termination.after_bounce(&ctx, u_rr) {
            Decision::Stop => false,
            Decision::Continue { survival } => {
                st.beta /= survival;
                true
            }
            // No policy splits before the ray is traced (children would share it).
            Decision::Split { .. } => true,
        }
    }

    /// The termination policy's decision at a vertex (depth ≥ 1): roulette scales the
    /// throughput; a split pushes the extra children (independent streams, the same vertex)
    /// and keeps this path as child 0. Bounded: a camera sample's tree has at most
    /// [`MAX_TREE_PATHS`] paths and splits no more after [`MAX_TREE_VERTICES`] vertices;
    /// children refused by a cap are folded into the weight of those that go (n children of
    /// weight 1/q become m of weight n/(m·q)), which keeps the estimate unbiased.
    #[inline]
    fn decide_at_vertex(
        &self,
        st: &mut PathState,
        ctx: &PathContext,
        hit: &crate::accel::Hit,
        acc: &mut Accumulator,
        counts: &mut RayCounts,
        adjoint: Option<(f32, f32)>,
    ) -> Decision {
        // The termination dimension of the previous bounce's block (unused by this policy
        // after that bounce), so the block layout stays fixed.
        st.stream
            .set_dimension(bounce_dimension(st.depth - 1) + BOUNCE_DIMENSIONS - 1);
        let u = st.stream.next_1d();
        let tctx = TerminationContext {
            depth: st.depth,
            throughput: st.beta,
            eta_scale: st.eta_scale,
            pixel_estimate: ctx.pixel_estimate,
            adjoint: adjoint.map(|a| a.0),
            adjoint_spread: adjoint.map(|a| a.1),
        };
        let decision = self.termination.at_vertex(&tctx, u);
        match decision {
            Decision::Stop => {}
            Decision::Continue { survival } => st.beta /= survival,
            Decision::Split { n, q } => {
                let cap = MAX_TREE_VERTICES.min(self.termination.tree_vertex_budget());
                let room = if acc.tree_vertices >= cap {
                    0
                } else {
                    MAX_TREE_PATHS - acc.paths
                };
                let go = n.min(room + 1).max(1);
                acc.paths += go - 1;
                counts.splits += 1;
                counts.split_children += go as u64;
                if go < n {
                    counts.splits_capped += 1;
                }
                // n children of weight 1/q, or `go` of them carrying n/go each.
                st.beta *= n as f32 / (q * go as f32);
                for k in 1..go {
                    acc.pending.push(PathState {
                        ray: st.ray,
                        beta: st.beta,
                        eta_scale: st.eta_scale,
                        depth: st.depth,
                        prev: st.prev,
                        stream: st.stream.branch(k),
                        parent: st.parent,
                        found: Some(*hit),
                    });
                }
            }
        }
        decision
    }

    /// Emission found by the ray of `st` at `hit`, added MIS-weighted; returns (Le, weight).
    #[inline]
    fn emission_at<R: PathRecorder>(
        &self,
        st: &PathState,
        hit: &crate::accel::Hit,
        sh: &Shading,
        acc: &mut Accumulator,
        recorder: &mut R,
    ) -> (Vec3, f32) {
        let scene = self.scene;
        let material = &scene.materials[sh.material as usize];
        let mut emission = (Vec3::ZERO, 0.0f32);
        if material.is_emissive() && (sh.front || material.double_sided) {
            let prev = st.prev;
            let le = material.emission(&sh.uv, &scene.textures);
            let w = self.emission_weight(
                prev,
                || match self.lights.light_of_triangle(hit.triangle) {
                    Some(l) => {
                        self.light_sampler.pmf(l, prev.p, prev.n)
                            * self.lights.pdf_li_triangle(
                                &self.lights.lights[l as usize],
                                prev.p,
                                sh.p,
                                sh.ng,
                            )
                    }
                    None => 0.0,
                },
                st.depth,
            );
            acc.radiance += st.beta * le * w;
            emission = (le, w);
        }
        if R::ENABLED
            && let Some(id) = st.parent
        {
            recorder.ray_hit(
                id,
                hit.t,
                st.beta * emission.0,
                st.beta * emission.0 * emission.1,
            );
        }
        emission
    }

    /// A ray that left the scene: the environment's emission, MIS-weighted.
    #[inline]
    fn escape<R: PathRecorder>(&self, st: &PathState, acc: &mut Accumulator, recorder: &mut R) {
        let scene = self.scene;
        let ray = &st.ray;
        let prev = st.prev;
        let mut le = Vec3::ZERO;
        let mut c = Vec3::ZERO;
        if let (Some(env), Some(env_light)) = (scene.environment.as_ref(), self.lights.environment)
        {
            le = env.eval(ray.direction);
            let w = self.emission_weight(
                prev,
                || {
                    self.light_sampler.pmf(env_light, prev.p, prev.n)
                        * self.lights.pdf_li_environment(scene, ray.direction)
                },
                st.depth,
            );
            c = st.beta * le * w;
            acc.radiance += c;
        }
        if R::ENABLED
            && let Some(id) = st.parent
        {
            recorder.ray_hit(id, f32::INFINITY, st.beta * le, c);
        }
    }

    /// MIS weight of emission found by a BSDF-sampled ray (or the camera ray).
    #[inline]
    fn emission_weight(&self, prev: Previous, light_pdf: impl FnOnce() -> f32, depth: u32) -> f32 {
        if depth == 0 || prev.delta {
            return 1.0;
        }
        match self.kind {
            IntegratorKind::Bsdf => 1.0,
            IntegratorKind::Nee => 0.0,
            IntegratorKind::Mis => power_heuristic(prev.pdf, light_pdf()),
        }
    }

    /// One light sample at a non-delta vertex, MIS-weighted for `mis` against the vertex's
    /// scattering strategy. `n_sel` is the normal the light sampler is given (see
    /// [`LightSampler`]).
    #[allow(clippy::too_many_arguments)]
    fn sample_direct(
        &self,
        scatter: &Scatter,
        p: Vec3,
        ng: Vec3,
        n_sel: Vec3,
        wo: Vec3,
        stream: &mut SampleStream,
        counts: &mut RayCounts,
    ) -> NeeRecord {
        let u_sel = stream.next_1d();
        let u = stream.next_2d();
        let mut rec = NeeRecord::default();
        let Some((li_index, sel_pdf)) = self.light_sampler.sample(u_sel, p, n_sel) else {
            return rec;
        };
        rec.light = Some(li_index);
        let light = &self.lights.lights[li_index as usize];
        let Some(ls) = self.lights.sample_li(light, self.scene, p, u) else {
            return rec;
        };
        rec.wi = ls.wi;
        rec.light_pdf = sel_pdf * ls.pdf;
        if !(ls.pdf > 0.0) || ls.li.max_element() <= 0.0 {
            return rec;
        }
        let (f, bsdf_pdf) = scatter.eval_pdf(wo, ls.wi);
        rec.bsdf_pdf = bsdf_pdf;
        if f.max_element() <= 0.0 {
            return rec;
        }
        let shadow = match ls.point {
            Some(q) => self.accel.spawn_ray_to(p, ng, q),
            None => {
                let mut r = self.accel.spawn_ray(p, ng, ls.wi);
                r.t_max = f32::INFINITY;
                r
            }
        };
        counts.shadow += 1;
        if self.occluded(&shadow) {
            rec.occluded = true;
            return rec;
        }
        let light_pdf = sel_pdf * ls.pdf;
        let w = if ls.delta || self.kind == IntegratorKind::Nee {
            1.0
        } else {
            power_heuristic(light_pdf, bsdf_pdf)
        };
        let contrib = f * ls.li * (w / light_pdf);
        rec.mis_weight = w;
        rec.li = ls.li;
        // A non-finite contribution is kept: the film counts it as invalid and reports it,
        // rather than the integrator hiding it.
        rec.contribution = contrib;
        rec
    }
}

/// What a recorded vertex knows besides its path state and scattering.
struct VertexAt {
    p: Vec3,
    ns: Vec3,
    ng: Vec3,
    wo: Vec3,
    radiance_before: Vec3,
    emission: (Vec3, f32),
    nee: NeeRecord,
    decision: Decision,
    eta: f32,
    adjoint: Option<f32>,
    pixel_estimate: Option<f32>,
}

/// Hands a vertex to the recorder (only called when one listens, `R::ENABLED`).
#[inline(always)]
fn record_vertex<R: PathRecorder>(
    recorder: &mut R,
    st: &PathState,
    scatter: &Scatter,
    sample: Option<ScatterSample>,
    at: &VertexAt,
) -> VertexId {
    let vertex = PathVertex {
        position: at.p,
        normal: at.ns,
        geometric_normal: at.ng,
        wo: at.wo,
        wi: sample.map_or(Vec3::ZERO, |s| s.wi),
        pdf: sample.map_or(0.0, |s| s.pdf),
        delta: sample.is_some_and(|s| s.lobe.is_delta()),
        guided: sample.is_some_and(|s| s.guided),
        throughput: st.beta,
        radiance_before: at.radiance_before,
        lobe: sample.map_or(crate::bsdf::Lobe::Diffuse, |s| s.lobe),
        weight: sample.map_or(Vec3::ZERO, |s| s.weight),
        emission: at.emission.0,
        emission_weight: at.emission.1,
        nee: at.nee,
        decision: at.decision,
        eta: at.eta,
        roughness: scatter.bsdf.alpha(),
        guide_probability: scatter.guide_probability(),
        guide_pdf: match sample {
            Some(s) if R::DETAILED => scatter.guide_pdf(s.wi),
            _ => 0.0,
        },
        bsdf_pdf: sample.map_or(0.0, |s| s.bsdf_pdf),
        adjoint: at.adjoint,
        pixel_estimate: at.pixel_estimate,
        albedo: crate::color::luminance(scatter.bsdf.albedo()),
    };
    recorder.record_vertex(st.parent, &vertex)
}

/// Orients the frame. Opaque surfaces shade on the side the ray came from; glass keeps the
/// outward normal so the BSDF knows inside from outside. Returns the geometric normal, the
/// shading normal of the specular lobes and that of the diffuse lobe.
#[inline(always)]
fn orient_normals(m: &crate::scene::MaterialSample, sh: &Shading, wo: Vec3) -> (Vec3, Vec3, Vec3) {
    let (mut ng, mut ns) = (sh.ng, sh.ns);
    if m.transmission <= 0.0 && !sh.front {
        ng = -ng;
        ns = -ns;
    }
    let mut ns_diffuse = ns;
    if m.transmission <= 0.0 {
        // The diffuse lobe keeps its normal unless it hides wo, then falls back to the
        // geometric one (bending would change the diffuse look at every silhouette and
        // normal-mapped rim, which Mitsuba and Cycles do not).
        if wo.dot(ns) <= 1e-4 {
            ns_diffuse = ng;
        }
        ns = if m.metallic > 0.0 || m.specular_factor > 0.0 {
            // A specular lobe: keep the view's mirror reflection above the surface.
            bend_shading_normal(ng, wo, ns)
        } else {
            ns_diffuse
        };
    }
    (ng, ns, ns_diffuse)
}

/// Bends an opaque surface's shading normal `ns` (interpolated or normal-mapped) towards the
/// geometric normal `ng` just enough that the mirror reflection of `wo` about it leaves the
/// surface (elevation at least min(0.9 cos θo, 0.01) above the geometric plane), so a normal
/// pointing below the horizon, or tilted too far for the view, neither hides `wo` nor
/// reflects into the surface: a mirror keeps reflecting instead of going black, and diffuse
/// terminators brighten. Normals that already reflect validly are unchanged. `wo` and `ng`
/// are unit vectors on the same side (the integrator orients `ng` towards `wo`). The idea is
/// Cycles' "ensure valid reflection"; the construction here is the half vector of `wo` and the
/// nearest valid reflection direction.
#[inline]
pub fn bend_shading_normal(ng: Vec3, wo: Vec3, ns: Vec3) -> Vec3 {
    let cos_o = wo.dot(ng);
    if !(cos_o > 0.0) {
        return ns;
    }
    let t = (0.9 * cos_o).min(0.01);
    let r = 2.0 * wo.dot(ns) * ns - wo;
    if wo.dot(ns) > 0.0 && r.dot(ng) >= t {
        return ns;
    }
    // The reflection direction, lifted to elevation t about ng (or, if it has no tangential
    // part, the mirror of wo's).
    let tangential = r - ng * r.dot(ng);
    let dir = tangential
        .try_normalize()
        .or_else(|| (ng * cos_o - wo).try_normalize());
    let Some(dir) = dir else {
        return ng;
    };
    let r_valid = dir * (1.0 - t * t).sqrt() + ng * t;
    (wo + r_valid).try_normalize().unwrap_or(ng)
}
