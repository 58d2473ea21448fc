//! Property tests (proptest, fixed seed so CI is deterministic): warps and distributions
//! (sample and pdf agree, pdfs integrate to 1), BSDFs (reciprocity where the model is
//! reciprocal, directional albedo bounded at every angle and roughness, finite samples) and
//! robust ray offsets (the offset point leaves the surface on the requested side, by a
//! scale-relative amount, and a ray from it never hits its own triangle).

use glam::{Vec2, Vec3};
use lodestar::bsdf::Bsdf;
use lodestar::sampling::chi2::integrate_sphere;
use lodestar::sampling::warp::{self, Frame};
use lodestar::sampling::{Distribution1D, Distribution2D, SampleStream};
use lodestar::scene::MaterialSample;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

fn config(cases: u32) -> Config {
    Config {
        cases,
        rng_seed: RngSeed::Fixed(0x10de_57a2),
        failure_persistence: None,
        ..Config::default()
    }
}

fn unit_square() -> impl Strategy<Value = Vec2> {
    (0.0f32..1.0, 0.0f32..1.0).prop_map(|(x, y)| Vec2::new(x, y))
}

/// A unit direction from two uniform numbers, with `z` in `[z_lo, z_hi]`.
fn direction(z_lo: f32, z_hi: f32) -> impl Strategy<Value = Vec3> {
    (z_lo..=z_hi, 0.0f32..std::f32::consts::TAU).prop_map(|(z, phi)| {
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    })
}

fn material() -> impl Strategy<Value = MaterialSample> {
    (
        (0.0f32..=1.0, 0.0f32..=1.0, 0.0f32..=1.0),
        0.0f32..=1.0,
        0.02f32..=1.0,
        0.0f32..=1.0,
        1.0f32..=3.0,
    )
        .prop_map(
            |((r, g, b), metallic, roughness, spec, ior)| MaterialSample {
                base_color: Vec3::new(r, g, b),
                metallic,
                roughness,
                specular_factor: spec,
                specular_color: Vec3::ONE,
                transmission: 0.0,
                ior,
                thin_walled: false,
            },
        )
}

proptest! {
    #![proptest_config(config(512))]

    /// Every warp's sample is a unit direction (or a point in its domain) whose density, as
    /// the paired pdf reports it, is positive and finite.
    #[test]
    fn warps_sample_inside_their_domain(u in unit_square(), cos_max in -1.0f32..0.999) {
        let d = warp::square_to_cosine_hemisphere(u);
        prop_assert!((d.length() - 1.0).abs() < 1e-5 && d.z >= 0.0);
        let p = warp::cosine_hemisphere_pdf(d);
        prop_assert!(p.is_finite() && (p - d.z / std::f32::consts::PI).abs() < 1e-6);
        let s = warp::square_to_uniform_sphere(u);
        prop_assert!((s.length() - 1.0).abs() < 1e-5);
        let c = warp::square_to_uniform_cone(u, cos_max);
        prop_assert!((c.length() - 1.0).abs() < 1e-5 && c.z >= cos_max - 1e-6, "{c} {cos_max}");
        prop_assert!(warp::uniform_cone_pdf(cos_max).is_finite());
        let b = warp::square_to_triangle(u);
        prop_assert!(b.x >= 0.0 && b.y >= 0.0 && b.x + b.y <= 1.0 + 1e-6);
        let k = warp::square_to_disk_concentric(u);
        prop_assert!(k.length() <= 1.0 + 1e-6);
    }

    /// Frames are orthonormal for any normal, also with a degenerate tangent hint.
    #[test]
    fn frames_are_orthonormal(n in direction(-1.0, 1.0), t in direction(-1.0, 1.0), v in direction(-1.0, 1.0)) {
        for f in [Frame::from_normal(n), Frame::from_normal_tangent(n, t), Frame::from_normal_tangent(n, n)] {
            prop_assert!((f.s.length() - 1.0).abs() < 1e-4 && (f.t.length() - 1.0).abs() < 1e-4);
            prop_assert!(f.s.dot(f.t).abs() < 1e-4 && f.s.dot(f.n).abs() < 1e-4 && f.t.dot(f.n).abs() < 1e-4);
            prop_assert!((f.to_world(f.to_local(v)) - v).length() < 1e-4);
        }
    }

    /// Piecewise-constant distributions: the density a sample reports equals `pdf` there, and
    /// the discrete probability equals `pmf`; zero-weight cells are never picked.
    #[test]
    fn distributions_sample_and_pdf_agree(
        weights in prop::collection::vec(prop_oneof![Just(0.0f32), 0.0f32..10.0], 1..40),
        u in 0.0f32..1.0,
        u2 in unit_square(),
    ) {
        prop_assume!(weights.iter().any(|&w| w > 0.0));
        let d = Distribution1D::new(&weights);
        let (i, p, _) = d.sample_discrete(u);
        prop_assert!(weights[i] > 0.0, "picked a zero-weight cell");
        prop_assert!((p - d.pmf(i)).abs() <= 1e-6);
        let (x, pdf, _) = d.sample_continuous(u);
        prop_assert!((0.0..1.0).contains(&x));
        prop_assert!((pdf - d.pdf(x)).abs() <= 1e-4 * pdf.max(1.0), "{pdf} vs {}", d.pdf(x));
        let total: f32 = (0..d.len()).map(|i| d.pmf(i)).sum();
        prop_assert!((total - 1.0).abs() < 1e-5);
        let w = (weights.len() as f64).sqrt().ceil() as usize;
        let mut grid = weights.clone();
        grid.resize(w * w, 1.0);
        let d2 = Distribution2D::new(&grid, w, w);
        let (p2, pdf2) = d2.sample(u2);
        prop_assert!((pdf2 - d2.pdf(p2)).abs() <= 1e-3 * pdf2.max(1.0), "{pdf2} vs {}", d2.pdf(p2));
    }

    /// Opaque glTF BSDFs are reciprocal: f(wo, wi) = f(wi, wo) (eval includes |cos θi|).
    #[test]
    fn opaque_bsdfs_are_reciprocal(m in material(), a in direction(0.01, 1.0), b in direction(0.01, 1.0)) {
        let frame = Frame::from_normal(Vec3::Z);
        let fa = Bsdf::new(&m, frame, Vec3::Z, a).eval(a, b) / b.z;
        let fb = Bsdf::new(&m, frame, Vec3::Z, b).eval(b, a) / a.z;
        prop_assert!(fa.is_finite() && fb.is_finite());
        prop_assert!(
            (fa - fb).abs().max_element() <= 1e-3 * fa.max_element().max(1e-2),
            "{fa} vs {fb}"
        );
    }

    /// Samples are finite, with positive pdfs equal to `pdf()` and non-negative weights, at
    /// every angle down to grazing and from both sides for glass.
    #[test]
    fn bsdf_samples_are_finite(
        m in material(),
        transmission in prop_oneof![Just(0.0f32), Just(1.0f32), 0.0f32..1.0],
        wo in direction(-1.0, 1.0),
        ul in 0.0f32..1.0,
        u in unit_square(),
    ) {
        let m = MaterialSample { transmission, ..m };
        prop_assume!(transmission > 0.0 || wo.z > 0.0);
        let b = Bsdf::new(&m, Frame::from_normal(Vec3::Z), Vec3::Z, wo);
        if let Some(s) = b.sample(wo, ul, u) {
            prop_assert!(s.wi.is_finite() && (s.wi.length() - 1.0).abs() < 1e-3);
            prop_assert!(s.weight.is_finite() && s.weight.min_element() >= 0.0, "{:?}", s);
            prop_assert!(s.pdf.is_finite() && s.pdf > 0.0);
            if !s.lobe.is_delta() {
                let p = b.pdf(wo, s.wi);
                prop_assert!((p - s.pdf).abs() <= 2e-3 * p.max(1e-2), "{p} vs {}", s.pdf);
            }
        }
    }
}

proptest! {
    #![proptest_config(config(48))]

    /// The GGX visible-normal reflection density integrates to the fraction of samples that
    /// stay above the surface (≤ 1) for any roughness and angle; every sample is counted.
    #[test]
    fn bsdf_pdf_integrates_to_its_success_rate(
        roughness in 0.2f32..=1.0,
        metallic in 0.0f32..=1.0,
        wo in direction(0.05, 1.0),
    ) {
        let m = MaterialSample {
            base_color: Vec3::splat(0.7),
            metallic,
            roughness,
            specular_factor: 1.0,
            specular_color: Vec3::ONE,
            transmission: 0.0,
            ior: 1.5,
            thin_walled: false,
        };
        let b = Bsdf::new(&m, Frame::from_normal(Vec3::Z), Vec3::Z, wo);
        let mass = integrate_sphere(|wi| b.pdf(wo, wi), 128, 256);
        let n = 20_000;
        let ok = (0..n)
            .filter(|&i| {
                let mut s = SampleStream::new(5, i, 0);
                b.sample(wo, s.next_1d(), s.next_2d()).is_some()
            })
            .count();
        let rate = ok as f64 / n as f64;
        prop_assert!(mass <= 1.0 + 2e-3, "mass {mass}");
        prop_assert!((mass - rate).abs() < 0.01, "pdf mass {mass} vs success rate {rate}");
    }

    /// Directional albedo by Monte Carlo (4096 samples, 0.03 allowed for noise): at most 1 at
    /// every angle and roughness, for metals, glass and the layered dielectric alike.
    #[test]
    fn directional_albedo_is_bounded(
        m in material(),
        transmission in prop_oneof![Just(0.0f32), Just(1.0f32)],
        cos in prop_oneof![Just(1e-4f32), Just(1.0f32), 1e-3f32..1.0],
    ) {
        let m = MaterialSample { transmission, ..m };
        let wo = Vec3::new((1.0 - cos * cos).sqrt(), 0.0, cos);
        let b = Bsdf::new(&m, Frame::from_normal(Vec3::Z), Vec3::Z, wo);
        let n = 4096;
        let mut sum = Vec3::ZERO;
        for i in 0..n {
            let mut s = SampleStream::new(6, i, 0);
            if let Some(smp) = b.sample(wo, s.next_1d(), s.next_2d()) {
                sum += smp.weight;
            }
        }
        let albedo = (sum / n as f32).max_element();
        let limit = 1.03;
        prop_assert!(albedo <= limit, "albedo {albedo} > {limit} for {m:?} at cos {cos}");
    }

    /// Ray offsets: the offset point lies strictly on the requested side of the surface, no
    /// further than a small scale-relative distance, at magnitudes from 1e-4 to 1e5.
    #[test]
    fn offsets_leave_on_the_requested_side(
        p in (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0),
        magnitude in prop_oneof![Just(1e-4f32), Just(1.0f32), Just(1e3f32), Just(1e5f32)],
        n in direction(-1.0, 1.0),
        scale in prop_oneof![Just(1e-3f32), Just(1.0f32), Just(1e4f32)],
    ) {
        let p = Vec3::new(p.0, p.1, p.2) * magnitude;
        let o = lodestar::accel::offset_ray_origin(p, n, scale);
        let along = (o - p).dot(n) as f64;
        prop_assert!(along > 0.0, "offset {} along {n} from {p}", along);
        let bound = 1e-3 * p.abs().max_element().max(scale);
        prop_assert!((o - p).length() <= bound, "offset {} > {bound}", (o - p).length());
    }

    /// A ray leaving a random point of a random triangle (any size, anywhere up to 1e5 from
    /// the origin) never hits that triangle, on either side.
    #[test]
    fn spawned_rays_miss_their_own_triangle(
        tri in prop::array::uniform3((-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0)),
        size in prop_oneof![Just(1e-3f32), Just(1.0f32), Just(1e3f32)],
        offset in prop_oneof![Just(0.0f32), Just(1e3f32), Just(1e5f32)],
        bary in unit_square(),
        dir in direction(-1.0, 1.0),
    ) {
        let v = tri.map(|(x, y, z)| Vec3::new(x, y, z) * size + Vec3::splat(offset));
        let ng = (v[1] - v[0]).cross(v[2] - v[0]);
        prop_assume!(ng.length() > 1e-3 * size * size);
        let ng = ng.normalize();
        prop_assume!(dir.dot(ng).abs() > 1e-3);
        let mut mesh = lodestar::scene::Mesh {
            positions: v.to_vec(),
            normals: vec![Vec3::ZERO; 3],
            uvs: vec![Vec2::ZERO; 3],
            uvs1: Vec::new(),
            tangents: vec![glam::Vec4::ZERO; 3],
            triangles: vec![lodestar::scene::Triangle { v: [0, 1, 2], material: 0, flags: 0 }],
        };
        let accel = lodestar::accel::Accel::build(&mut mesh);
        let b = warp::square_to_triangle(bary);
        let hp = v[0] * (1.0 - b.x - b.y) + v[1] * b.x + v[2] * b.y;
        let ray = accel.spawn_ray(hp, ng, dir);
        prop_assert!(accel.intersect(&ray, false, |_, _| true).is_none(), "self-hit from {hp}");
    }

    /// Bent shading normals: unit length, in front of `wo`, and the mirror reflection of `wo`
    /// about them leaves the surface; normals that already reflect validly are unchanged.
    #[test]
    fn bent_shading_normals_reflect_above_the_surface(
        wo in direction(1e-4, 1.0),
        ns in direction(-1.0, 1.0),
    ) {
        use lodestar::integrator::path::bend_shading_normal;
        let ng = Vec3::Z;
        let b = bend_shading_normal(ng, wo, ns);
        prop_assert!((b.length() - 1.0).abs() < 1e-4, "{b}");
        let t = (0.9 * wo.z).min(0.01);
        let r = 2.0 * wo.dot(b) * b - wo;
        prop_assert!(wo.dot(b) > 0.0 && r.z >= t - 1e-4, "wo {wo} ns {ns} -> {b}, r {r}");
        let r0 = 2.0 * wo.dot(ns) * ns - wo;
        if wo.dot(ns) > 0.0 && r0.z >= t {
            prop_assert_eq!(b, ns);
        }
    }
}
