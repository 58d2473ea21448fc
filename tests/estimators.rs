//! The three estimators (`bsdf`, `nee`, `mis`) converge to the same image; a white furnace
//! renders the environment's radiance everywhere; renders are bit-identical across thread
//! counts.

mod common;
use common::*;
use glam::Vec3;
use lodestar::integrator::IntegratorKind;
use lodestar::scene::Material;

/// Renders with each estimator, each with its own seed so the three images are independent.
fn three_ways(
    config: &lodestar::config::Config,
    scene: impl Fn() -> lodestar::scene::Scene,
    label: &str,
) {
    let mut films = Vec::new();
    for (i, kind) in [
        IntegratorKind::Bsdf,
        IntegratorKind::Nee,
        IntegratorKind::Mis,
    ]
    .into_iter()
    .enumerate()
    {
        let mut c = config.clone();
        c.integrator.kind = kind;
        c.render.seed = 100 + i as u64;
        films.push(render_scene(scene(), &c));
    }
    assert_same_image(&films[0], &films[2], &format!("{label}: bsdf vs mis"));
    assert_same_image(&films[1], &films[2], &format!("{label}: nee vs mis"));
    assert_same_image(&films[0], &films[1], &format!("{label}: bsdf vs nee"));
}

fn cornell() -> lodestar::scene::Scene {
    lodestar::scene::gltf::load(
        &shared_scenes().join("cornell/cornell.gltf"),
        &Default::default(),
    )
    .unwrap()
}

fn small_config(spp: u32) -> lodestar::config::Config {
    let mut c = lodestar::config::Config::default();
    c.render.width = 64;
    c.render.height = 64;
    c.render.spp = spp;
    c.integrator.max_depth = 6;
    c
}

#[test]
fn estimators_agree_on_the_cornell_box() {
    three_ways(&small_config(1024), cornell, "cornell");
}

/// The Cornell box made glossy: GGX plastic walls, a rough metal tall box, a rough glass short
/// box — every non-delta lobe type takes part in both BSDF and light sampling.
#[test]
fn estimators_agree_on_glossy_metal_and_glass() {
    let glossy = || {
        let mut s = cornell();
        for m in s.materials.iter_mut() {
            match m.name.as_str() {
                "white" | "red" | "green" => {
                    m.specular_factor = 1.0;
                    m.roughness = 0.35;
                }
                _ => {}
            }
        }
        // The boxes are the white material too; give the triangles above the floor of the
        // short box a metal and the tall box a glass material by position.
        let metal = Material {
            name: "metal".into(),
            base_color: glam::Vec4::new(0.9, 0.7, 0.5, 1.0),
            metallic: 1.0,
            roughness: 0.3,
            ..Material::default()
        };
        let glass = Material {
            name: "glass".into(),
            metallic: 0.0,
            roughness: 0.3,
            transmission: 1.0,
            ior: 1.5,
            double_sided: true,
            ..Material::default()
        };
        let metal_id = s.materials.len() as u32;
        s.materials.push(metal);
        s.materials.push(glass);
        let white = s.materials.iter().position(|m| m.name == "white").unwrap() as u32;
        for i in 0..s.mesh.triangles.len() {
            let [a, b, c] = s.mesh.vertices(i);
            let centre = (a + b + c) / 3.0;
            let t = &mut s.mesh.triangles[i];
            let inside = centre.x.abs() < 0.95
                && centre.z.abs() < 0.95
                && centre.y > 0.01
                && centre.y < 1.95;
            if t.material == white && inside {
                t.material = if centre.x > 0.0 {
                    metal_id
                } else {
                    metal_id + 1
                };
            }
        }
        s
    };
    three_ways(&small_config(1024), glossy, "glossy cornell");
}

/// White furnace: an albedo-1 Lambertian sphere (and a smooth and a rough clear glass sphere,
/// which conserve energy too) in a uniform environment of radiance 0.5 is invisible: every
/// pixel is 0.5.
#[test]
fn white_furnace() {
    let config = lodestar::config::Config {
        render: lodestar::config::RenderConfig {
            width: 48,
            height: 48,
            spp: 256,
            ..Default::default()
        },
        ..Default::default()
    };
    let glass = |roughness: f32| Material {
        base_color: glam::Vec4::ONE,
        metallic: 0.0,
        roughness,
        transmission: 1.0,
        ior: 1.5,
        double_sided: true,
        ..Material::default()
    };
    // Rough glass loses a little energy: a single-scattering microfacet model drops the light
    // that would scatter between microfacets (Heitz et al. 2016); it must never gain any.
    for (name, m, lo, hi) in [
        ("lambert", lambert(Vec3::ONE), 0.4975, 0.5025),
        ("smooth glass", glass(0.0), 0.4975, 0.5025),
        ("rough glass", glass(0.3), 0.46, 0.5025),
    ] {
        let film = render_scene(sphere_in_furnace(m), &config);
        let mean = film.mean();
        let mut worst = 0.0f32;
        for p in &film.pixels {
            let v = p.mean();
            assert!(v.is_finite());
            worst = worst.max((v - Vec3::splat(0.5)).abs().max_element());
        }
        eprintln!("furnace {name}: mean {mean}, worst pixel deviation {worst}");
        assert!(
            mean.min_element() > lo && mean.max_element() < hi,
            "{name}: mean {mean}"
        );
    }
}

#[test]
fn same_seed_same_image_on_1_and_2_threads() {
    let gltf = repo().join("scenes/materials.gltf");
    let base = [
        "render.width=64",
        "render.height=48",
        "render.spp=9",
        "render.seed=42",
    ];
    let same = |extra: &[&str]| {
        let mut one: Vec<&str> = base.to_vec();
        one.extend_from_slice(extra);
        let mut two = one.clone();
        one.push("render.threads=1");
        two.push("render.threads=2");
        let a = render_config(&config_for(&gltf, &one));
        let b = render_config(&config_for(&gltf, &two));
        for (p, q) in a.pixels.iter().zip(&b.pixels) {
            assert_eq!(
                p.sum().to_array().map(f64::to_bits),
                q.sum().to_array().map(f64::to_bits)
            );
            assert_eq!(p.count, q.count);
        }
        a
    };
    let a = same(&[]);
    // The Sobol' sampler too, and it draws other numbers than the independent one.
    let s = same(&["integrator.sampler=\"sobol\""]);
    assert!(a.pixels.iter().zip(&s.pixels).any(|(p, q)| p.sum != q.sum));
    // A different seed gives a different image.
    let mut other: Vec<&str> = base.to_vec();
    other[3] = "render.seed=43";
    let c = render_config(&config_for(&gltf, &other));
    assert!(a.pixels.iter().zip(&c.pixels).any(|(p, q)| p.sum != q.sum));
}
