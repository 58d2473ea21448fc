//! Agreement with independent reference renders (Mitsuba 3, checked against Blender Cycles) of
//! the shared scenes: at the references' depth (18, Mitsuba's convention), the image mean is
//! within 2% of the reference and the relMSE is no worse than 1.5× that of Mitsuba's own
//! 256-spp render (figures from `../shared/scenes/figures.tsv`), scaled by 256/spp for a
//! render of `spp` samples (an unbiased estimator's relMSE falls as 1/spp). The suite renders
//! 64 spp (the slowest scenes ~1140 s and ~710 s at 256 spp on a loaded 2-core machine); the
//! 256-spp forms, Mitsuba's own sample count, are `#[ignore]`d:
//! `cargo test --profile release-tests --test references -- --ignored`.

mod common;
use common::*;
use lodestar::compare::metrics;

/// The samples per pixel of the suite's reference checks.
const FAST_SPP: u32 = 64;

fn check(scene: &str, spp: u32) {
    check_with(scene, spp, &[]);
}

/// [`check`] with more settings (the same limits).
fn check_with(scene: &str, spp: u32, extra: &[&str]) {
    let dir = shared_scenes().join(scene);
    let spp_set = format!("render.spp={spp}");
    let mut sets = vec![
        "render.width=256",
        "render.height=256",
        &spp_set,
        "integrator.max_depth=18",
    ];
    sets.extend_from_slice(extra);
    let config = config_for(&dir.join(format!("{scene}.gltf")), &sets);
    let film = render_config(&config);
    let (w, h, reference) =
        lodestar::film::output::read_exr_rgb(&dir.join("reference.exr")).unwrap();
    assert_eq!((w, h), (256, 256));
    let img = film_rgb(&film);
    let e = metrics::compare(&img, &reference).unwrap();
    let limit = 1.5 * mitsuba_figure(scene) * 256.0 / spp as f64;
    eprintln!(
        "{scene} at {spp} spp: relMSE {:.6} (limit {limit:.6}), mean ratio {:.5}",
        e.rel_mse, e.mean_ratio
    );
    assert!(
        (e.mean_ratio - 1.0).abs() < 0.02,
        "{scene}: mean ratio {}",
        e.mean_ratio
    );
    assert!(
        e.rel_mse <= limit,
        "{scene}: relMSE {} > {limit}",
        e.rel_mse
    );
}

#[test]
fn cornell() {
    check("cornell", FAST_SPP);
}

/// The Sobol' sampler (`integrator.sampler = "sobol"`) against the same references and
/// limits: its image means must agree as the independent sampler's do (it is unbiased), on
/// the scenes where it stratifies most (direct light; a light choice among 1024).
#[test]
fn cornell_sobol() {
    check_with("cornell", FAST_SPP, &["integrator.sampler=\"sobol\""]);
}

#[test]
fn many_lights_sobol() {
    check_with("many_lights", FAST_SPP, &["integrator.sampler=\"sobol\""]);
}

#[test]
#[ignore = "long: 256 spp at 256²; the suite runs the 64-spp form"]
fn cornell_256spp() {
    check("cornell", 256);
}

#[test]
fn indirect_room() {
    check("indirect_room", FAST_SPP);
}

#[test]
#[ignore = "long: 256 spp at 256²; the suite runs the 64-spp form"]
fn indirect_room_256spp() {
    check("indirect_room", 256);
}

#[test]
fn many_lights() {
    check("many_lights", FAST_SPP);
}

#[test]
#[ignore = "long: 256 spp at 256²; the suite runs the 64-spp form"]
fn many_lights_256spp() {
    check("many_lights", 256);
}

#[test]
fn furnace() {
    check("furnace", FAST_SPP);
}

#[test]
#[ignore = "long: 256 spp at 256²; the suite runs the 64-spp form"]
fn furnace_256spp() {
    check("furnace", 256);
}

#[test]
fn furnace_closed() {
    check("furnace_closed", FAST_SPP);
}

#[test]
#[ignore = "long: 256 spp at 256²; the suite runs the 64-spp form"]
fn furnace_closed_256spp() {
    check("furnace_closed", 256);
}

/// The closed furnace also has an analytic answer: Le·Σρⁱ over the 17 reflections that depth
/// 18 allows, 0.2·(1 − 0.8¹⁸)/(1 − 0.8) = 0.98199 in every pixel.
#[test]
fn furnace_closed_analytic() {
    let dir = shared_scenes().join("furnace_closed");
    let config = config_for(
        &dir.join("furnace_closed.gltf"),
        &[
            "render.width=32",
            "render.height=32",
            "render.spp=256",
            "integrator.max_depth=18",
        ],
    );
    let expect = 0.2 * (1.0 - 0.8f32.powi(18)) / 0.2;
    // Both samplers: the Sobol' points must leave the estimator unbiased.
    for sampler in ["independent", "sobol"] {
        let mut c = config.clone();
        c.integrator.sampler = match sampler {
            "sobol" => lodestar::sampling::sobol::SamplerKind::Sobol,
            _ => lodestar::sampling::sobol::SamplerKind::Independent,
        };
        let m = render_config(&c).mean();
        for c in 0..3 {
            assert!(
                (m[c] - expect).abs() < 0.005 * expect,
                "{sampler}: mean {m} vs {expect}"
            );
        }
    }
    // Infinite depth converges to Le / (1 − ρ) = 1.
    let config = config_for(
        &dir.join("furnace_closed.gltf"),
        &["render.width=32", "render.height=32", "render.spp=256"],
    );
    let m = render_config(&config).mean();
    assert!((m.x - 1.0).abs() < 0.01, "infinite depth: {m}");
}
