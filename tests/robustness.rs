//! Numerical robustness on hard cases, invalid-sample diagnostics, checkpoints that resume
//! bit-identically, and loaders that never panic on garbage.

mod common;
use common::*;
use glam::{Vec3, Vec4};
use lodestar::config::Config;
use lodestar::film::Film;
use lodestar::scene::{Environment, Material, Scene};
use std::process::Command;

fn cornell() -> Scene {
    lodestar::scene::gltf::load(
        &shared_scenes().join("cornell/cornell.gltf"),
        &Default::default(),
    )
    .unwrap()
}

fn small(spp: u32) -> Config {
    let mut c = Config::default();
    c.render.width = 48;
    c.render.height = 48;
    c.render.spp = spp;
    c.integrator.max_depth = 8;
    c
}

/// Block z-test of two independent renders (see tests/estimators.rs).
fn same_image(a: &Film, b: &Film, what: &str) {
    let (ba, bb) = (blocks(a, 8), blocks(b, 8));
    let mut z2 = 0.0f64;
    let mut n = 0;
    for ((ma, va), (mb, vb)) in ba.iter().zip(&bb) {
        for c in 0..3 {
            let var = (va[c] + vb[c]) as f64;
            if var > 1e-14 {
                z2 += ((ma[c] - mb[c]) as f64).powi(2) / var;
                n += 1;
            }
        }
    }
    let m = z2 / n.max(1) as f64;
    eprintln!("{what}: mean z² {m:.3}, means {} vs {}", a.mean(), b.mean());
    assert!(m < 1.8, "{what}: mean z² {m}");
}

fn transformed_cornell(scale: f32, offset: Vec3) -> Scene {
    let mut s = cornell();
    for p in s.mesh.positions.iter_mut() {
        *p = *p * scale + offset;
    }
    for c in s.cameras.iter_mut() {
        c.origin = c.origin * scale + offset;
    }
    // Radiance is scale-free: emission is per unit area and solid angle.
    s
}

fn check_invariance(cases: &[(f32, Vec3)]) {
    let mut base_cfg = small(256);
    base_cfg.render.seed = 1;
    let base = render_scene(transformed_cornell(1.0, Vec3::ZERO), &base_cfg);
    assert_eq!(base.invalid_samples(), 0);
    for (i, &(scale, offset)) in cases.iter().enumerate() {
        let mut c = small(256);
        c.render.seed = 10 + i as u64;
        let f = render_scene(transformed_cornell(scale, offset), &c);
        assert_eq!(f.invalid_samples(), 0, "scale {scale} offset {offset}");
        same_image(&base, &f, &format!("scale {scale}, offset {offset}"));
    }
}

/// The same scene at scales 1e-4, 1e-3 and 1e4 renders the same image within noise as at
/// scale 1: no acne, no light leaks, no invalid samples. (Before the accelerator's unit space,
/// obvhs's absolute 1e-4 node clamp lost near hits: 0.7% too dark at 1e-3, 9% at 1e-4.)
#[test]
fn scale_invariance() {
    check_invariance(&[(1e-4, Vec3::ZERO), (1e-3, Vec3::ZERO), (1e4, Vec3::ZERO)]);
}

/// With the same seed, the scaled scenes trace the same paths: their means agree to 1e-3
/// relative, far tighter than the noise (a leak or acne shows at once).
#[test]
fn scale_invariance_with_the_same_seed() {
    let mut c = small(64);
    c.render.seed = 3;
    let base = render_scene(transformed_cornell(1.0, Vec3::ZERO), &c).mean();
    for scale in [1e-4f32, 1e-3, 1e-2, 1e3, 1e4] {
        let m = render_scene(transformed_cornell(scale, Vec3::ZERO), &c).mean();
        let rel = ((m - base).abs() / base).max_element();
        eprintln!("scale {scale:e}: mean {m} vs {base}, relative difference {rel:.2e}");
        assert!(rel < 1e-3, "scale {scale}: mean {m} vs {base}");
    }
}

/// The Cornell box placed 10⁵ units from the origin by a glTF node transform renders the same
/// image within noise (the loader composes transforms in f64 and renders in a space centred on
/// the geometry).
#[test]
fn translation_invariance() {
    let text = std::fs::read_to_string(shared_scenes().join("cornell/cornell.gltf")).unwrap();
    let mut g: serde_json::Value = serde_json::from_str(&text).unwrap();
    let roots = g["scenes"][0]["nodes"].clone();
    let nodes = g["nodes"].as_array_mut().unwrap();
    nodes.push(
        serde_json::json!({"name": "far", "translation": [1e5, -3e4, 2e4], "children": roots}),
    );
    let far = nodes.len() - 1;
    g["scenes"][0]["nodes"] = serde_json::json!([far]);
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("far.gltf");
    std::fs::write(&path, g.to_string()).unwrap();
    let moved = lodestar::scene::gltf::load(&path, &Default::default()).unwrap();
    let mut c = small(256);
    c.render.seed = 5;
    let a = render_scene(cornell(), &small(256));
    let b = render_scene(moved, &c);
    assert_eq!(b.invalid_samples(), 0);
    same_image(&a, &b, "translated 1e5");
}

/// A closed box of albedo 0.99 emitting 0.01 with no depth limit: Russian roulette ends every
/// path, and the radiance is the analytic Le / (1 − ρ) = 1.
#[test]
fn deep_transport_terminates_with_the_analytic_answer() {
    let mut s = lodestar::scene::gltf::load(
        &shared_scenes().join("furnace_closed/furnace_closed.gltf"),
        &Default::default(),
    )
    .unwrap();
    for m in s.materials.iter_mut() {
        m.base_color = Vec4::new(0.99, 0.99, 0.99, 1.0);
        if m.is_emissive() {
            m.emissive = Vec3::splat(0.01);
        }
    }
    let mut c = small(512);
    c.render.width = 16;
    c.render.height = 16;
    c.integrator.max_depth = -1;
    let prepared = lodestar::render::prepare_scene(s, &c, Default::default()).unwrap();
    let r = lodestar::render::render(&prepared, &c, lodestar::render::RenderControl::quiet());
    let mean = r.film.mean();
    let bounces = r.stats.rays.extension as f64 / r.stats.rays.camera as f64;
    eprintln!("albedo 0.99 box: mean {mean}, {bounces:.1} bounces per path");
    assert_eq!(r.film.invalid_samples(), 0);
    assert!((mean.x - 1.0).abs() < 0.03, "mean {mean}");
    assert!(
        bounces < 200.0,
        "paths are bounded ({bounces} bounces on average)"
    );
}

/// Microfacet extremes render finite images with no invalid samples; an index-matched
/// (IOR 1.0) clear sphere disappears exactly.
#[test]
fn microfacet_extremes_are_finite() {
    let c = small(32);
    let cases = [
        (
            "roughness 0 metal",
            Material {
                metallic: 1.0,
                roughness: 0.0,
                ..Material::default()
            },
        ),
        (
            "roughness 1e-4 metal",
            Material {
                metallic: 1.0,
                roughness: 1e-4,
                ..Material::default()
            },
        ),
        (
            "roughness 1 metal",
            Material {
                metallic: 1.0,
                roughness: 1.0,
                ..Material::default()
            },
        ),
        (
            "black metal",
            Material {
                metallic: 1.0,
                roughness: 0.3,
                base_color: Vec4::new(0.0, 0.0, 0.0, 1.0),
                ..Material::default()
            },
        ),
        (
            "glass ior 2.4",
            Material {
                metallic: 0.0,
                roughness: 0.0,
                transmission: 1.0,
                ior: 2.4,
                ..Material::default()
            },
        ),
        (
            "rough glass ior 2.4",
            Material {
                metallic: 0.0,
                roughness: 0.2,
                transmission: 1.0,
                ior: 2.4,
                ..Material::default()
            },
        ),
        (
            "glass roughness 1e-4",
            Material {
                metallic: 0.0,
                roughness: 1e-4,
                transmission: 1.0,
                ior: 1.5,
                ..Material::default()
            },
        ),
    ];
    for (name, m) in cases {
        let f = render_scene(sphere_in_furnace(m), &c);
        assert_eq!(f.invalid_samples(), 0, "{name}");
        let mean = f.mean();
        assert!(
            mean.is_finite() && mean.max_element() <= 0.5 + 1e-3,
            "{name}: mean {mean} (energy gain?)"
        );
    }
    let matched = Material {
        metallic: 0.0,
        roughness: 0.0,
        transmission: 1.0,
        ior: 1.0,
        ..Material::default()
    };
    let f = render_scene(sphere_in_furnace(matched), &c);
    for p in &f.pixels {
        assert!(
            (p.mean() - Vec3::splat(0.5)).abs().max_element() < 1e-5,
            "IOR 1.0 is invisible: {}",
            p.mean()
        );
    }
}

/// Degenerate and extreme emitters: zero-area emissive triangles (dropped at load), a tiny
/// very bright emitter, a 1e6 W/sr pinhole light, a zero-power point light.
#[test]
fn extreme_emitters() {
    let mut s = cornell();
    // A zero-area emissive triangle: collinear vertices.
    let light_mat = s.materials.iter().position(|m| m.is_emissive()).unwrap() as u32;
    let collinear = [0.0, 0.1, 0.2].map(|x| Vec3::new(x, 1.0, 0.0));
    add_triangle(&mut s.mesh, collinear, light_mat);
    // A tiny, very bright emitter (1e-6 m², radiance 1e6) seen from both sides.
    let bright = Material {
        emissive: Vec3::splat(1e6),
        double_sided: true,
        ..common::lambert(Vec3::ZERO)
    };
    s.materials.push(bright);
    let bm = (s.materials.len() - 1) as u32;
    let tiny = [
        Vec3::new(0.3, 0.5, 0.3),
        Vec3::new(0.301, 0.5, 0.3),
        Vec3::new(0.3, 0.5, 0.302),
    ];
    add_triangle(&mut s.mesh, tiny, bm);
    s.punctual_lights
        .push(lodestar::scene::PunctualLight::Point {
            position: Vec3::new(0.0, 1.5, 0.0),
            intensity: Vec3::ZERO,
        });
    // A 1e6 W/sr pinhole light inside the box, close to a wall.
    s.punctual_lights
        .push(lodestar::scene::PunctualLight::Point {
            position: Vec3::new(-0.5, -0.5, 0.2),
            intensity: Vec3::splat(1e6),
        });
    let f = render_scene(s, &small(64));
    assert_eq!(f.invalid_samples(), 0);
    assert!(f.mean().is_finite());
}

/// A checkpointed render resumed to the same total spp is bit-identical to an uninterrupted
/// one, uniform and adaptive.
#[test]
fn resume_is_bit_identical() {
    let d = tempfile::tempdir().unwrap();
    let scene = repo().join("scenes/cornell.toml");
    let bin = env!("CARGO_BIN_EXE_lodestar");
    for adaptive in ["off", "on"] {
        let args = [
            "--width",
            "48",
            "--height",
            "32",
            "--adaptive",
            adaptive,
            "-q",
        ];
        let (full, part, resumed) = render_and_resume(d.path(), &scene, &args, (20, 48), adaptive);
        let (f, r) = (exr_bits(&full), exr_bits(&resumed));
        let differing = f.iter().zip(&r).filter(|(a, b)| a != b).count();
        assert_eq!(
            differing, 0,
            "adaptive {adaptive}: {differing} values of the resumed render differ"
        );
        assert!(
            exr_bits(&part) != f,
            "the partial render is a different image"
        );
    }
    // A truncated checkpoint is a clear error.
    let ckpt = d.path().join("c_off.ckpt");
    let bytes = std::fs::read(&ckpt).unwrap();
    std::fs::write(&ckpt, &bytes[..bytes.len() / 2]).unwrap();
    let o = Command::new(bin)
        .args(["render", "--resume", ckpt.to_str().unwrap(), "-q"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("c_off.ckpt") && err.contains("truncated"),
        "{err}"
    );
}

/// Random corruptions of a valid glTF and a valid TOML never panic the loaders (an in-process
/// stand-in for fuzzing: thousands of mutated inputs, each an Ok or a clear Err).
#[test]
fn loaders_never_panic_on_mutated_input() {
    use rand::{RngExt, SeedableRng, rngs::SmallRng};
    let d = tempfile::tempdir().unwrap();
    let gltf = std::fs::read(shared_scenes().join("cornell/cornell.gltf")).unwrap();
    let toml = std::fs::read(repo().join("config/default.toml")).unwrap();
    let mut rng = SmallRng::seed_from_u64(7);
    let path = d.path().join("m.gltf");
    let mut errors = 0;
    for i in 0..400 {
        let mut g = if i % 2 == 0 {
            gltf.clone()
        } else {
            gltf[..gltf.len().min(4000)].to_vec()
        };
        for _ in 0..rng.random_range(1..8) {
            let at = rng.random_range(0..g.len());
            match rng.random_range(0..3) {
                0 => g[at] = rng.random::<u8>(),
                1 => {
                    g.remove(at);
                }
                _ => g.insert(at, b"{}[]\",:0-9e"[rng.random_range(0..11)]),
            }
        }
        std::fs::write(&path, &g).unwrap();
        let r =
            std::panic::catch_unwind(|| lodestar::scene::gltf::load(&path, &Default::default()));
        let r = r.expect("the glTF loader panicked");
        if let Err(e) = r {
            assert!(e.path.ends_with("m.gltf"), "{e}");
            assert!(e.to_string().contains("m.gltf"), "{e}");
            errors += 1;
        }
        let mut t = toml.clone();
        let at = rng.random_range(0..t.len());
        t[at] = rng.random::<u8>();
        let text = String::from_utf8_lossy(&t).to_string();
        let r = std::panic::catch_unwind(|| {
            let mut b = lodestar::config::ConfigBuilder::new();
            b.add_str(&text, std::path::Path::new("x.toml"))
                .and_then(|_| b.build())
        });
        assert!(r.is_ok(), "the config parser panicked on {text:?}");
    }
    assert!(errors > 100, "most mutations are invalid files ({errors})");
}

/// `--debug-pixel` re-traces exactly the render's samples: the traced radiances of a pixel sum
/// to the film's sum for that pixel, bit for bit; and the CLI prints every vertex.
#[test]
fn debug_pixel_retraces_the_render() {
    struct Count(u32);
    impl lodestar::integrator::PathRecorder for Count {
        const ENABLED: bool = true;
        fn record_vertex(&mut self, _: Option<u32>, _: &lodestar::integrator::PathVertex) -> u32 {
            self.0 += 1;
            self.0 - 1
        }
        fn end_path(&mut self, _: Vec3) {}
    }
    let mut c = small(6);
    c.scene.file = shared_scenes()
        .join("cornell/cornell.gltf")
        .to_string_lossy()
        .to_string();
    let prepared = lodestar::render::prepare(&c).unwrap();
    let film =
        lodestar::render::render(&prepared, &c, lodestar::render::RenderControl::quiet()).film;
    let (x, y) = (20u32, 30u32);
    let mut traced = lodestar::film::Pixel::default();
    let mut rec = Count(0);
    for s in 0..6 {
        let r = lodestar::render::trace_pixel(&prepared, &c, x, y, s, &mut rec);
        traced.add(r, glam::Vec3::ZERO, glam::Vec3::ZERO, 0.0);
    }
    assert_eq!(
        traced.sum,
        film.pixels[(y * c.render.width + x) as usize].sum
    );
    assert!(rec.0 >= 6, "vertices were recorded");
    let o = Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args([
            "render",
            repo().join("scenes/cornell.toml").to_str().unwrap(),
            "--debug-pixel",
            "128,100",
            "--spp",
            "2",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success()
            && text.contains("vertex 0")
            && text.contains("light sample")
            && text.contains("path radiance"),
        "{text}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args([
            "render",
            repo().join("scenes/cornell.toml").to_str().unwrap(),
            "--debug-pixel",
            "999,1",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("outside"));
}

/// Interrupting a render (here: a time budget far shorter than its sample budget) still writes
/// an image and a checkpoint, and a worker panic would be an error, not an abort (see
/// render.rs). At 128² the first pass fits the budget even on a loaded machine (at 512² a
/// 1-spp pass took 0.26–0.31 s there, and one that overruns the budget's slack is dropped).
#[test]
fn a_render_stopped_early_still_writes_its_outputs() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("o.exr");
    let ck = d.path().join("o.ckpt");
    let o = Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args([
            "render",
            repo().join("scenes/cornell.toml").to_str().unwrap(),
            "--width",
            "128",
            "--height",
            "128",
            "--spp",
            "100000",
            "--time",
            "0.3",
            "--out",
            out.to_str().unwrap(),
            "--checkpoint",
            ck.to_str().unwrap(),
            "-q",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.exists() && ck.exists());
    let (_, film, _) = lodestar::checkpoint::read(&ck).unwrap();
    assert!(film.total_samples() > 0);
}

/// Shading normals that disagree with the geometry — interpolated normals tilted up to 85° and
/// some pointing below the geometric horizon — on a two-sided Lambertian sphere of albedo 1 in a
/// uniform environment: the image stays close to the environment's radiance (no black fringes,
/// no large energy gain) and every sample is valid.
#[test]
fn shading_normals_below_the_horizon() {
    use rand::{RngExt, SeedableRng, rngs::SmallRng};
    let mut s = sphere_in_furnace(common::lambert(Vec3::ONE));
    let mut rng = SmallRng::seed_from_u64(3);
    for n in s.mesh.normals.iter_mut() {
        // Tilt each vertex normal by up to 85°, a few of them past 90° (below the horizon).
        let t = Vec3::new(
            rng.random::<f32>() - 0.5,
            rng.random::<f32>() - 0.5,
            rng.random::<f32>() - 0.5,
        );
        let tilt = if rng.random::<f32>() < 0.1 { 2.5 } else { 1.2 };
        *n = (*n + t * tilt).normalize_or(*n);
    }
    let mut c = small(64);
    c.integrator.max_depth = -1;
    let f = render_scene(s, &c);
    assert_eq!(f.invalid_samples(), 0);
    let mean = f.mean();
    let darkest = f
        .pixels
        .iter()
        .map(|p| p.mean().x)
        .fold(f32::INFINITY, f32::min);
    eprintln!("perturbed shading normals: mean {mean}, darkest pixel {darkest}");
    assert!(
        mean.x > 0.45 && mean.x < 0.53,
        "mean {mean} (environment 0.5)"
    );
    assert!(darkest > 0.25, "a black fringe: darkest pixel {darkest}");
}

/// A long corridor: a diffuse floor at y = 0 and a one-sided emitting ceiling strip at y = 1
/// (radiance 2), facing `facing`; the camera looks down the corridor, so the far floor sees
/// the emitter, and the camera sees the ceiling, at grazing angles.
fn corridor(facing: Vec3) -> Scene {
    let mut mesh = lodestar::scene::Mesh::default();
    // The floor (material 0, facing up) and the ceiling (material 1, facing `facing`).
    for (y, normal, material) in [(0.0f32, Vec3::Y, 0u32), (1.0, facing, 1)] {
        let c = |x: f32, z: f32| Vec3::new(x, y, z);
        let corners = [c(-1., 1.), c(1., 1.), c(1., -200.), c(-1., -200.)];
        add_quad(&mut mesh, corners, normal, material);
    }
    let cam = lodestar::scene::Camera::look_at(
        "c".into(),
        Vec3::new(0.0, 0.5, 0.9),
        Vec3::new(0.0, 0.5, -200.0),
        Vec3::Y,
        1.2,
    );
    let emitter = Material {
        emissive: Vec3::splat(2.0),
        double_sided: false,
        ..common::lambert(Vec3::ZERO)
    };
    scene_with(mesh, vec![common::lambert(Vec3::splat(0.8)), emitter], cam)
}

fn corridor_config(kind: &str, seed: u64) -> Config {
    let mut c = small(128);
    c.render.seed = seed;
    c.integrator.max_depth = 2;
    c.integrator.kind = match kind {
        "bsdf" => lodestar::integrator::path::IntegratorKind::Bsdf,
        "nee" => lodestar::integrator::path::IntegratorKind::Nee,
        _ => lodestar::integrator::path::IntegratorKind::Mis,
    };
    c
}

/// An emitter seen at grazing angles, by the camera and by the receivers far down the
/// corridor: light sampling (pdf ∝ 1/cos at the emitter) and BSDF sampling converge to the
/// same image, with no invalid samples, and the directly seen emitter is exactly its radiance.
#[test]
fn emitter_seen_at_grazing_angles() {
    let nee = render_scene(corridor(Vec3::NEG_Y), &corridor_config("nee", 1));
    let bsdf = render_scene(corridor(Vec3::NEG_Y), &corridor_config("bsdf", 2));
    let mis = render_scene(corridor(Vec3::NEG_Y), &corridor_config("mis", 3));
    for f in [&nee, &bsdf, &mis] {
        assert_eq!(f.invalid_samples(), 0);
    }
    // The top rows see only the ceiling: exactly its radiance, at every angle.
    for y in 0..6 {
        for x in 0..48 {
            let p = mis.pixels[y * 48 + x].mean();
            assert!(
                (p - Vec3::splat(2.0)).abs().max_element() < 1e-5,
                "({x},{y}): {p}"
            );
        }
    }
    assert_same_image_z(&nee, &bsdf, "grazing emitter: nee vs bsdf");
    assert_same_image_z(&mis, &bsdf, "grazing emitter: mis vs bsdf");
}

/// The back face of a one-sided emitter emits nothing: with the ceiling facing away from the
/// floor, every estimator gives an exactly black image (no light through the back, no
/// division by a zero pdf).
#[test]
fn back_faces_of_one_sided_emitters_are_dark() {
    for (i, kind) in ["nee", "bsdf", "mis"].into_iter().enumerate() {
        let f = render_scene(corridor(Vec3::Y), &corridor_config(kind, i as u64));
        assert_eq!(f.invalid_samples(), 0, "{kind}");
        assert_eq!(
            f.mean(),
            Vec3::ZERO,
            "{kind}: light leaked through the back face"
        );
    }
}

/// A 16×16 tangent-space normal map of random normals, many far from the surface normal.
fn wild_normal_map() -> lodestar::scene::Texture {
    use rand::{RngExt, SeedableRng, rngs::SmallRng};
    let mut rng = SmallRng::seed_from_u64(21);
    let texels = (0..256)
        .map(|_| {
            let n = Vec3::new(
                rng.random::<f32>() * 2.0 - 1.0,
                rng.random::<f32>() * 2.0 - 1.0,
                rng.random::<f32>() * 0.8 + 0.2,
            )
            .normalize();
            ((n + Vec3::ONE) * 0.5).extend(1.0)
        })
        .collect();
    use lodestar::scene::{Texture, Wrap};
    Texture::new("wild".into(), 16, 16, texels, Wrap::Repeat, Wrap::Repeat)
}

/// The sphere of [`sphere_in_furnace`] with its UVs enabled, normal-mapped by [`wild_normal_map`].
fn normal_mapped_sphere(m: Material) -> Scene {
    let mut s = sphere_in_furnace(normal_mapped(m));
    for t in s.mesh.triangles.iter_mut() {
        t.flags |= lodestar::scene::mesh::flags::UVS;
    }
    s.textures.push(wild_normal_map());
    s
}

fn normal_mapped(m: Material) -> Material {
    Material {
        normal_texture: Some(lodestar::scene::TextureRef::new(0)),
        // Scale 3 pushes most mapped normals past 70° and many beyond the horizon.
        normal_scale: 3.0,
        double_sided: true,
        ..m
    }
}

/// Normal-mapped shading normals that point below the geometric horizon, on a closed sphere
/// and on both sides of a two-sided sheet, in a uniform environment of 0.5: a white
/// Lambertian surface must look like the environment (no energy gain, no black terminator
/// fringes), a mirror must stay at or below it, and nothing is invalid.
#[test]
fn normal_mapped_normals_below_the_horizon() {
    let mut c = small(64);
    c.integrator.max_depth = -1;
    // Shading normals tilted by θ from the geometric one lose light (a Lambertian's albedo is
    // (1 + cos θ)/2 over the geometric hemisphere), so images may be darker than the
    // environment, by a bounded amount; no pixel may be brighter beyond noise.
    let check = |name: &str, f: &Film, lo: f32, darkest_min: f32| {
        assert_eq!(f.invalid_samples(), 0, "{name}");
        let mean = f.mean();
        let darkest = f
            .pixels
            .iter()
            .map(|p| p.mean().x)
            .fold(f32::INFINITY, f32::min);
        let worst_gain = f
            .pixels
            .iter()
            .map(|p| (p.mean().x - 0.5) / p.variance_of_mean().x.sqrt().max(1e-4))
            .fold(f32::NEG_INFINITY, f32::max);
        eprintln!("{name}: mean {mean}, darkest pixel {darkest}, worst gain {worst_gain:.2} σ");
        assert!(
            mean.x > lo && mean.x < 0.505,
            "{name}: mean {mean} (environment 0.5)"
        );
        assert!(
            worst_gain < 5.0,
            "{name}: a pixel {worst_gain} σ above the environment"
        );
        assert!(
            darkest > darkest_min,
            "{name}: a black fringe: darkest pixel {darkest}"
        );
    };
    // A closed white sphere.
    let s = normal_mapped_sphere(common::lambert(Vec3::ONE));
    check(
        "normal-mapped white sphere",
        &render_scene(s, &c),
        0.4,
        0.15,
    );
    // A mirror sphere: reflection stays on the lit side (no light through the surface).
    let mirror = Material {
        metallic: 1.0,
        roughness: 0.0,
        base_color: Vec4::ONE,
        ..Material::default()
    };
    let s = normal_mapped_sphere(mirror);
    check(
        "normal-mapped mirror sphere",
        &render_scene(s, &c),
        0.499,
        0.499,
    );
    // A two-sided white sheet seen from above and from below.
    for (name, eye) in [("sheet from above", 2.0f32), ("sheet from below", -2.0)] {
        let mut mesh = lodestar::scene::Mesh::default();
        for (x, z) in [(-1.0f32, -1.0f32), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let uv = glam::Vec2::new(x * 2.0, z * 2.0);
            push_vertex(&mut mesh, Vec3::new(x, 0.0, z), Vec3::Y, uv);
        }
        for v in [[0, 2, 1], [0, 3, 2]] {
            mesh.triangles.push(lodestar::scene::Triangle {
                v,
                material: 0,
                flags: lodestar::scene::mesh::flags::NORMALS | lodestar::scene::mesh::flags::UVS,
            });
        }
        let cam = lodestar::scene::Camera::look_at(
            "c".into(),
            Vec3::new(0.0, eye, 1.5),
            Vec3::ZERO,
            Vec3::Y,
            0.9,
        );
        let mut s = scene_with(mesh, vec![normal_mapped(common::lambert(Vec3::ONE))], cam);
        s.textures.push(wild_normal_map());
        s.environment = Some(Environment::Constant(Vec3::splat(0.5)));
        check(name, &render_scene(s, &c), 0.42, 0.2);
    }
}
