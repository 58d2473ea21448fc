//! The ray-tracing accelerator: the only obvhs-aware file. A compressed wide BVH (CWBVH,
//! Ylitie et al. 2017) over all triangles, closest-hit and occlusion queries, and the robust
//! ray-origin offset of Wächter & Binder, "A Fast and Robust Method for Avoiding
//! Self-Intersection" (Ray Tracing Gems, ch. 6).

use crate::scene::Mesh;
use glam::{UVec2, Vec2, Vec3, Vec3A};
use obvhs::cwbvh::{CwBvh, Traversal};
use obvhs::rt_triangle::RtTriangle;
use std::cell::RefCell;
use std::time::{Duration, Instant};

thread_local! {
    /// Each thread's traversal state (a 32-entry node stack and the current groups), reused by
    /// every closest-hit query (occlusion uses obvhs's own: see [`Accel::occluded`]). obvhs's
    /// `ray_traverse` builds a fresh one per ray, and zeroing its 256-byte stack was 3% of a
    /// Cornell box render (a `memset` per ray); `reinit` only resets the stack's length.
    static TRAVERSAL: RefCell<Option<Traversal>> = const { RefCell::new(None) };
}

/// Runs `traverse` with this thread's reusable traversal state reset for `direction` (a fresh
/// state if the thread's own is in use, so a nested query can never fail).
#[inline(always)]
fn with_traversal<R>(
    bvh: &CwBvh,
    direction: Vec3A,
    traverse: impl FnOnce(&mut Traversal) -> R,
) -> R {
    TRAVERSAL.with(|cell| match cell.try_borrow_mut() {
        Ok(mut slot) => {
            let state = slot.get_or_insert_with(|| bvh.new_traversal(direction));
            state.reinit(direction);
            traverse(state)
        }
        Err(_) => traverse(&mut bvh.new_traversal(direction)),
    })
}

/// A ray with a parametric extent (0, `t_max`].
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub origin: Vec3,
    pub direction: Vec3,
    pub t_max: f32,
}

impl Ray {
    #[inline]
    pub fn new(origin: Vec3, direction: Vec3, t_max: f32) -> Self {
        Self {
            origin,
            direction,
            t_max,
        }
    }
}

/// obvhs 0.4's CWBVH node test clamps a child's entry distance to at least an absolute 1e-4
/// (`cwbvh::node::EPSILON`), so every hit closer than 1e-4 along a ray is lost: at millimetre
/// scale whole corners leak (Cornell box at scale 1e-4: 9% too dark at depth 8). The accelerator
/// therefore works in a *unit space* — scene space times a power of two ([`Accel::to_unit`], so
/// the scaling is exact and intersections are bit-identical at every scale) that brings the
/// scene's extent into (0.5, 1] — and starts each traversal ray this far back along its line,
/// which moves every real hit beyond the clamp; `tmin` rejects hits behind the real origin. The
/// shifted origin is rounded by at most half an ULP of a unit-sized coordinate, far below the
/// scene-relative surface offset of [`offset_ray_origin`] (≥ 1/65536 of the extent or 256 ULPs).
const OBVHS_T_SHIFT: f32 = 2e-4;

/// A closest hit: distance, triangle (in BVH order, the order of `Mesh::triangles` after
/// [`Accel::build`]) and barycentrics (b1, b2) of vertices 1 and 2.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f32,
    pub triangle: u32,
    pub barycentrics: Vec2,
}

/// The BVH and the triangles in BVH order.
pub struct Accel {
    bvh: CwBvh,
    triangles: Vec<RtTriangle>,
    pub build_time: Duration,
    /// The scene's extent (largest side of its bounds), the scale of ray offsets.
    pub scale: f32,
    /// Power of two taking scene space to the accelerator's unit space (see [`OBVHS_T_SHIFT`]).
    to_unit: f32,
}

/// The power of two 2⁻ᵉ with `extent · 2⁻ᵉ` in (0.5, 1] (exponent clamped to ±120).
fn unit_scale(extent: f32) -> f32 {
    let e = if extent.is_finite() && extent > 0.0 {
        (extent.log2().ceil() as i32).clamp(-120, 120)
    } else {
        0
    };
    f32::from_bits(((127 - e) as u32) << 23)
}

impl Accel {
    /// Builds the BVH over `mesh` and permutes `mesh.triangles` into BVH order once, so a hit's
    /// primitive index addresses the triangle directly (no indirection in the hot loop).
    pub fn build(mesh: &mut Mesh) -> Self {
        let start = Instant::now();
        if mesh.triangles.is_empty() {
            return Self {
                bvh: CwBvh::default(),
                triangles: Vec::new(),
                build_time: start.elapsed(),
                scale: 1.0,
                to_unit: 1.0,
            };
        }
        let (lo, hi) = mesh.bounds();
        let scale = (hi - lo).max_element().max(1e-30);
        let to_unit = unit_scale(scale);
        let tris: Vec<obvhs::triangle::Triangle> = (0..mesh.triangles.len())
            .map(|i| {
                let [a, b, c] = mesh.vertices(i);
                obvhs::triangle::Triangle {
                    v0: (a * to_unit).into(),
                    v1: (b * to_unit).into(),
                    v2: (c * to_unit).into(),
                }
            })
            .collect();
        let mut core = Duration::default();
        let bvh = obvhs::cwbvh::builder::build_cwbvh_from_tris(
            &tris,
            obvhs::BvhBuildParams::medium_build(),
            &mut core,
        );
        drop(tris);
        // obvhs reserves one node per primitive; give back what the tree did not use.
        let mut bvh = bvh;
        bvh.nodes.shrink_to_fit();
        let order = &bvh.primitive_indices;
        let permuted: Vec<_> = order.iter().map(|&i| mesh.triangles[i as usize]).collect();
        mesh.triangles = permuted;
        let triangles = (0..mesh.triangles.len())
            .map(|i| {
                let [a, b, c] = mesh.vertices(i);
                RtTriangle::new(
                    (a * to_unit).into(),
                    (b * to_unit).into(),
                    (c * to_unit).into(),
                )
            })
            .collect();
        Self {
            bvh,
            triangles,
            build_time: start.elapsed(),
            scale,
            to_unit,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// [`spawn_ray`] at this scene's scale.
    #[inline]
    pub fn spawn_ray(&self, p: Vec3, ng: Vec3, d: Vec3) -> Ray {
        spawn_ray(p, ng, d, self.scale)
    }

    /// [`spawn_ray_to`] at this scene's scale.
    #[inline]
    pub fn spawn_ray_to(&self, p: Vec3, ng: Vec3, target: Vec3) -> Ray {
        spawn_ray_to(p, ng, target, self.scale)
    }

    /// `ray` in unit space, started [`OBVHS_T_SHIFT`] back along its line.
    #[inline(always)]
    fn unit_ray(&self, ray: &Ray) -> obvhs::ray::Ray {
        // Adding +0 turns −0 components into +0: obvhs 0.4 takes the sign of a zero component
        // for its inverse (−1/ε) but not for its traversal order, so a ray along an axis
        // with a −0 component (an orthographic camera's (−0, −0, −1)) missed everything.
        let d = Vec3A::from(ray.direction) + Vec3A::ZERO;
        obvhs::ray::Ray::new(
            Vec3A::from(ray.origin) * self.to_unit - OBVHS_T_SHIFT * d,
            d,
            OBVHS_T_SHIFT,
            ray.t_max * self.to_unit + OBVHS_T_SHIFT,
        )
    }

    /// Closest hit along `ray`. `accept(triangle, barycentrics)` is asked about every candidate
    /// hit when `test_alpha` is set (alpha cut-outs); otherwise every hit counts.
    #[inline]
    pub fn intersect<F: Fn(usize, Vec2) -> bool>(
        &self,
        ray: &Ray,
        test_alpha: bool,
        accept: F,
    ) -> Option<Hit> {
        if self.triangles.is_empty() {
            return None;
        }
        let r = self.unit_ray(ray);
        let mut hit = obvhs::ray::RayHit::none();
        let found = if test_alpha {
            self.closest(r, &mut hit, |r, id| {
                let tri = &self.triangles[id];
                let t = tri.intersect(r);
                if t < f32::INFINITY && !accept(id, tri.compute_barycentric(r)) {
                    return f32::INFINITY;
                }
                t
            })
        } else {
            self.closest(r, &mut hit, |r, id| self.triangles[id].intersect(r))
        };
        if !found {
            return None;
        }
        let tri = &self.triangles[hit.primitive_id as usize];
        let barycentrics = tri.compute_barycentric(&r);
        Some(Hit {
            t: (hit.t - OBVHS_T_SHIFT) / self.to_unit,
            triangle: hit.primitive_id,
            barycentrics,
        })
    }

    /// Is anything hit along `ray` before `t_max`?
    #[inline]
    pub fn occluded<F: Fn(usize, Vec2) -> bool>(
        &self,
        ray: &Ray,
        test_alpha: bool,
        accept: F,
    ) -> bool {
        if self.triangles.is_empty() {
            return false;
        }
        let r = self.unit_ray(ray);
        let miss = if test_alpha {
            self.bvh.ray_traverse_miss(r, |r, id| {
                let tri = &self.triangles[id];
                let t = tri.intersect(r);
                if t < f32::INFINITY && !accept(id, tri.compute_barycentric(r)) {
                    return f32::INFINITY;
                }
                t
            })
        } else {
            // obvhs's own traversal: on the thread's reused state (as `closest` uses) occlusion
            // ran 15% slower in the traversal bench (1M triangles), for reasons not found.
            self.bvh
                .ray_traverse_miss(r, |r, id| self.triangles[id].intersect(r))
        };
        !miss
    }

    /// obvhs's closest-hit traversal (`CwBvh::ray_traverse`) on the thread's reused state:
    /// the same node and primitive order, so the same hits.
    #[inline(always)]
    fn closest(
        &self,
        ray: obvhs::ray::Ray,
        hit: &mut obvhs::ray::RayHit,
        mut intersect: impl FnMut(&obvhs::ray::Ray, usize) -> f32,
    ) -> bool {
        with_traversal(&self.bvh, ray.direction, |state| {
            let mut traverse_ray = ray;
            let mut node;
            obvhs::traverse!(
                self.bvh,
                node,
                state,
                node.intersect_ray(&traverse_ray, state.oct_inv4),
                {
                    let t = intersect(&traverse_ray, state.primitive_id as usize);
                    if t < traverse_ray.tmax {
                        hit.primitive_id = state.primitive_id;
                        hit.t = t;
                        traverse_ray.tmax = t;
                    }
                }
            );
            hit.t < ray.tmax
        })
    }

    /// Bytes held by the BVH nodes and the intersection triangles.
    pub fn memory_bytes(&self) -> usize {
        self.bvh.nodes.capacity() * std::mem::size_of::<obvhs::cwbvh::node::CwBvhNode>()
            + self.bvh.primitive_indices.capacity() * 4
            + self.triangles.capacity() * std::mem::size_of::<RtTriangle>()
    }

    /// Raw obvhs traversal (`CwBvh::ray_traverse`, a fresh state per ray) of the same
    /// unit-space ray [`Self::intersect`] traces, for the benchmark that checks the wrapper's
    /// overhead: the same ray, so both find the same hits (distance in unit space, ∞ if none).
    #[doc(hidden)]
    pub fn raw_closest(&self, origin: Vec3A, direction: Vec3A) -> f32 {
        let mut hit = obvhs::ray::RayHit::none();
        let r = self.unit_ray(&Ray::new(origin.into(), direction.into(), f32::INFINITY));
        self.bvh
            .ray_traverse(r, &mut hit, |r, id| self.triangles[id].intersect(r));
        hit.t
    }

    /// Raw obvhs occlusion traversal (see [`Self::raw_closest`]).
    #[doc(hidden)]
    pub fn raw_occluded(&self, origin: Vec3A, direction: Vec3A, t_max: f32) -> bool {
        let r = self.unit_ray(&Ray::new(origin.into(), direction.into(), t_max));
        !self
            .bvh
            .ray_traverse_miss(r, |r, id| self.triangles[id].intersect(r))
    }
}

/// Offsets a surface point along the geometric normal `n` (pointing to the side the new ray
/// leaves from) far enough to escape the surface's floating-point error, by an amount that
/// scales with the magnitude of the coordinates: integer ULP steps away from the origin, a
/// small absolute step near it (Ray Tracing Gems ch. 6, Wächter & Binder).
#[inline]
///
/// The method's constants assume a scene of size about 1; `scale` (the scene's extent) makes
/// the near-origin absolute step and its threshold relative, so a scene modelled in
/// millimetres renders like the same scene in metres.
pub fn offset_ray_origin(p: Vec3, n: Vec3, scale: f32) -> Vec3 {
    let origin = scale / 32.0;
    let float_scale = scale / 65536.0;
    const INT_SCALE: f32 = 256.0;
    let step = |p: f32, n: f32| -> f32 {
        let of_i = (INT_SCALE * n) as i32;
        let bits = p.to_bits() as i32;
        let moved = f32::from_bits(bits.wrapping_add(if p < 0.0 { -of_i } else { of_i }) as u32);
        if p.abs() < origin {
            p + float_scale * n
        } else {
            moved
        }
    };
    Vec3::new(step(p.x, n.x), step(p.y, n.y), step(p.z, n.z))
}

/// A ray from surface point `p` (geometric normal `ng`) in direction `d`, offset to the side of
/// `ng` that `d` leaves into.
#[inline]
pub fn spawn_ray(p: Vec3, ng: Vec3, d: Vec3, scale: f32) -> Ray {
    let n = if ng.dot(d) >= 0.0 { ng } else { -ng };
    Ray::new(offset_ray_origin(p, n, scale), d, f32::INFINITY)
}

/// A shadow ray from surface point `p` towards point `target` (not reaching it: the far end is
/// shortened by a relative margin, so the light's own surface does not occlude).
#[inline]
pub fn spawn_ray_to(p: Vec3, ng: Vec3, target: Vec3, scale: f32) -> Ray {
    let d0 = target - p;
    let n = if ng.dot(d0) >= 0.0 { ng } else { -ng };
    let o = offset_ray_origin(p, n, scale);
    let d = target - o;
    let dist = d.length();
    Ray::new(o, d / dist, dist * (1.0 - 1e-4))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Mesh, Triangle};

    fn quad_mesh(scale: f32, offset: Vec3) -> Mesh {
        let p = [
            Vec3::new(-1., 0., -1.),
            Vec3::new(1., 0., -1.),
            Vec3::new(1., 0., 1.),
            Vec3::new(-1., 0., 1.),
        ];
        Mesh {
            positions: p.iter().map(|&v| v * scale + offset).collect(),
            normals: vec![Vec3::Y; 4],
            uvs: vec![Vec2::ZERO; 4],
            uvs1: Vec::new(),
            tangents: vec![glam::Vec4::ZERO; 4],
            triangles: vec![
                Triangle {
                    v: [0, 2, 1],
                    material: 0,
                    flags: 0,
                },
                Triangle {
                    v: [0, 3, 2],
                    material: 0,
                    flags: 0,
                },
            ],
        }
    }

    #[test]
    fn barycentrics_reconstruct_the_hit_point() {
        let mut mesh = quad_mesh(1.0, Vec3::ZERO);
        let accel = Accel::build(&mut mesh);
        let o = Vec3::new(0.3, 2.0, -0.45);
        let hit = accel
            .intersect(&Ray::new(o, Vec3::NEG_Y, f32::INFINITY), false, |_, _| true)
            .unwrap();
        assert!((hit.t - 2.0).abs() < 1e-5);
        let [a, b, c] = mesh.vertices(hit.triangle as usize);
        let (b1, b2) = (hit.barycentrics.x, hit.barycentrics.y);
        let p = a * (1.0 - b1 - b2) + b * b1 + c * b2;
        assert!((p - Vec3::new(0.3, 0.0, -0.45)).length() < 1e-5, "{p}");
    }

    /// Axis-aligned rays hit whatever the sign of their zero components (an orthographic
    /// camera's rays are (−0, −0, −1) or the like; obvhs 0.4 missed them).
    #[test]
    fn axis_aligned_rays_with_negative_zeros_hit() {
        let mut mesh = quad_mesh(1.0, Vec3::ZERO);
        let accel = Accel::build(&mut mesh);
        for d in [
            Vec3::new(-0.0, -1.0, -0.0),
            Vec3::new(0.0, -1.0, -0.0),
            Vec3::NEG_Y,
        ] {
            let ray = Ray::new(Vec3::new(0.3, 2.0, -0.45), d, f32::INFINITY);
            let hit = accel.intersect(&ray, false, |_, _| true);
            assert!(
                hit.is_some_and(|h| (h.t - 2.0).abs() < 1e-5),
                "{d}: {hit:?}"
            );
            assert!(
                accel.occluded(&Ray { t_max: 3.0, ..ray }, false, |_, _| true),
                "{d}"
            );
        }
    }

    #[test]
    fn offset_escapes_surface_at_all_scales() {
        for &(scale, off) in &[(1e-3f32, 0.0f32), (1.0, 0.0), (1e4, 0.0), (1.0, 1e5)] {
            let mut mesh = quad_mesh(scale, Vec3::splat(off));
            let accel = Accel::build(&mut mesh);
            let mut self_hits = 0;
            for i in 0..2000 {
                let mut s = crate::sampling::SampleStream::new(1, i, 0);
                let u = s.next_2d();
                let p = Vec3::new(u.x * 1.8 - 0.9, 0.0, u.y * 1.8 - 0.9) * scale + Vec3::splat(off);
                // Cast a ray down onto the surface, then leave from the hit point grazing-ish.
                let down = Ray::new(p + Vec3::Y * scale, Vec3::NEG_Y, f32::INFINITY);
                let h = accel.intersect(&down, false, |_, _| true).unwrap();
                let hp = down.origin + down.direction * h.t;
                let d = crate::sampling::warp::square_to_cosine_hemisphere(s.next_2d());
                let d = Vec3::new(d.x, d.z.max(1e-3), d.y).normalize();
                if accel
                    .intersect(&accel.spawn_ray(hp, Vec3::Y, d), false, |_, _| true)
                    .is_some()
                {
                    self_hits += 1;
                }
                // Leaving below must hit nothing either (the quad is the only geometry).
                if accel
                    .intersect(&accel.spawn_ray(hp, Vec3::Y, -d), false, |_, _| true)
                    .is_some()
                {
                    self_hits += 1;
                }
            }
            assert_eq!(self_hits, 0, "scale {scale} offset {off}");
        }
    }

    /// Hits closer than obvhs's absolute 1e-4 node clamp are found, by closest-hit and
    /// occlusion queries alike, at every scale (the millimetre-scale leak of issue 3).
    #[test]
    fn near_hits_are_found_at_every_scale() {
        for &scale in &[1e-6f32, 1e-4, 1e-2, 1.0, 1e3] {
            let mut mesh = quad_mesh(scale, Vec3::ZERO);
            let accel = Accel::build(&mut mesh);
            for &h in &[1e-7f32, 1e-5, 1e-3, 0.3] {
                let o = Vec3::new(0.1, h, -0.2) * scale;
                let r = Ray::new(o, Vec3::NEG_Y, f32::INFINITY);
                let hit = accel.intersect(&r, false, |_, _| true);
                let t = hit.map(|h| h.t).unwrap_or(f32::NAN);
                assert!(
                    // The shift costs the distance a few ULPs of OBVHS_T_SHIFT in unit space.
                    (t - h * scale).abs() <= 1e-4 * h * scale + 1e-10 * scale,
                    "scale {scale}, height {h}: t {t}"
                );
                let short = Ray::new(o, Vec3::NEG_Y, 1.01 * h * scale);
                assert!(
                    accel.occluded(&short, false, |_, _| true),
                    "scale {scale} h {h}"
                );
                let shorter = Ray::new(o, Vec3::NEG_Y, 0.99 * h * scale);
                assert!(
                    !accel.occluded(&shorter, false, |_, _| true),
                    "scale {scale} h {h}"
                );
                // Nothing behind the origin counts.
                let up = Ray::new(o, Vec3::Y, f32::INFINITY);
                assert!(accel.intersect(&up, false, |_, _| true).is_none());
            }
        }
    }

    #[test]
    fn occlusion() {
        let mut mesh = quad_mesh(1.0, Vec3::ZERO);
        let accel = Accel::build(&mut mesh);
        let r = Ray::new(Vec3::new(0.0, 1.0, 0.0), Vec3::NEG_Y, 2.0);
        assert!(accel.occluded(&r, false, |_, _| true));
        let r = Ray::new(Vec3::new(0.0, 1.0, 0.0), Vec3::NEG_Y, 0.5);
        assert!(!accel.occluded(&r, false, |_, _| true));
        assert!(!accel.occluded(&r, true, |_, _| false));
        let r2 = Ray::new(Vec3::new(0.0, 1.0, 0.0), Vec3::NEG_Y, 2.0);
        assert!(
            !accel.occluded(&r2, true, |_, _| false),
            "rejected by the alpha test"
        );
    }

    /// Closest hits on the reused per-thread traversal state are exactly obvhs's own
    /// traversal's (the same triangle and distance bits for every ray; occlusion agrees too),
    /// also for a query made from inside another one (an alpha test that traces: it gets a
    /// fresh state) and from several threads at once.
    #[test]
    fn reused_traversal_state_matches_obvhs() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(11);
        let mut v = || Vec3::new(rng.random(), rng.random(), rng.random()) * 4.0 - 2.0;
        let mut mesh = quad_mesh(1.0, Vec3::ZERO);
        mesh.positions.clear();
        mesh.triangles.clear();
        for i in 0..400u32 {
            let c = v();
            for _ in 0..3 {
                mesh.positions.push(c + v() * 0.2);
            }
            mesh.triangles.push(Triangle {
                v: [3 * i, 3 * i + 1, 3 * i + 2],
                material: 0,
                flags: 0,
            });
        }
        let n = mesh.positions.len();
        mesh.normals = vec![Vec3::Y; n];
        mesh.uvs = vec![Vec2::ZERO; n];
        mesh.tangents = vec![glam::Vec4::ZERO; n];
        let accel = Accel::build(&mut mesh);
        let rays: Vec<Ray> = (0..3000)
            .map(|_| {
                let o = v() * 1.5;
                Ray::new(o, (v() * 0.5 - o).normalize(), 1.0 + 2.0 * v().x.abs())
            })
            .collect();
        let obvhs_answer = |ray: &Ray| {
            let r = accel.unit_ray(ray);
            let mut hit = obvhs::ray::RayHit::none();
            let found = accel
                .bvh
                .ray_traverse(r, &mut hit, |r, id| accel.triangles[id].intersect(r));
            let miss = accel
                .bvh
                .ray_traverse_miss(r, |r, id| accel.triangles[id].intersect(r));
            let t = (hit.t - OBVHS_T_SHIFT) / accel.to_unit;
            (found.then_some((hit.primitive_id, t.to_bits())), !miss)
        };
        let ours = |ray: &Ray, nested: bool| {
            // With `nested`, every candidate hit asks another query first (which runs while
            // this thread's state is borrowed) and then accepts it.
            let accept = |_: usize, _: Vec2| {
                if nested {
                    let inner = Ray::new(Vec3::ZERO, Vec3::X, f32::INFINITY);
                    std::hint::black_box(accel.intersect(&inner, false, |_, _| true));
                }
                true
            };
            let hit = accel.intersect(ray, nested, accept);
            let occluded = accel.occluded(ray, nested, accept);
            (hit.map(|h| (h.triangle, h.t.to_bits())), occluded)
        };
        let expected: Vec<_> = rays.iter().map(obvhs_answer).collect();
        let hits = expected.iter().filter(|e| e.0.is_some()).count();
        assert!(
            hits > 500 && hits < 2900,
            "{hits} of 3000 rays hit: a poor test"
        );
        for nested in [false, true] {
            let got: Vec<_> = rays.iter().map(|r| ours(r, nested)).collect();
            for (i, (g, e)) in got.iter().zip(&expected).enumerate() {
                assert_eq!(g.0, e.0, "ray {i}, nested {nested}");
                assert_eq!(g.1, e.1, "ray {i} occlusion, nested {nested}");
            }
        }
        // Several threads at once, each with its own state.
        std::thread::scope(|s| {
            let handles: Vec<_> = (0..4)
                .map(|_| s.spawn(|| rays.iter().map(|r| ours(r, false)).collect::<Vec<_>>()))
                .collect();
            for h in handles {
                let got = h.join().unwrap();
                assert!(got.iter().zip(&expected).all(|(g, e)| g == e));
            }
        });
    }
}
