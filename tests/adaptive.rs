//! Adaptive sampling and time budgets.

mod common;
use common::*;
use glam::Vec3;
use lodestar::compare::metrics;
use lodestar::config::Config;
use lodestar::film::Film;
use lodestar::film::adaptive::ErrorEstimator;
use lodestar::scene::{Camera, Environment, Material, Mesh, Scene};

/// A bright, a dark and a noisy region: a constant environment seen directly (bright,
/// noiseless), a black quad (dark, noiseless) and a white sphere lit by the environment and
/// shadowed by the quad (noisy).
fn three_regions() -> Scene {
    let mut mesh = Mesh::default();
    add_sphere(&mut mesh, Vec3::new(0.35, -0.1, 0.0), 0.45, 0, 32, 64);
    let quad = [
        Vec3::new(-1.2, -0.9, 0.2),
        Vec3::new(-0.1, -0.9, 0.2),
        Vec3::new(-0.1, 0.9, 0.2),
        Vec3::new(-1.2, 0.9, 0.2),
    ];
    add_quad(&mut mesh, quad, Vec3::Z, 1);
    let cam = Camera::look_at(
        "c".into(),
        Vec3::new(0.0, 0.0, 3.0),
        Vec3::ZERO,
        Vec3::Y,
        0.9,
    );
    let mut s = scene_with(
        mesh,
        vec![
            lambert(Vec3::splat(0.8)),
            lambert(Vec3::ZERO),
            Material::default(),
        ],
        cam,
    );
    s.environment = Some(Environment::Constant(Vec3::splat(1.0)));
    s
}

fn config(spp: u32, adaptive: bool, estimator: ErrorEstimator) -> Config {
    let mut c = Config::default();
    c.render.width = 64;
    c.render.height = 64;
    c.render.spp = spp;
    c.adaptive.enabled = adaptive;
    c.adaptive.estimator = estimator;
    c
}

fn rel_mse(film: &Film, reference: &Film) -> f64 {
    metrics::compare(&film_rgb(film), &film_rgb(reference))
        .unwrap()
        .rel_mse
}

#[test]
fn adaptive_beats_uniform_at_equal_samples() {
    let reference = render_scene(three_regions(), &{
        let mut c = config(4096, false, ErrorEstimator::Variance);
        c.render.seed = 99;
        c
    });
    let uniform = render_scene(
        three_regions(),
        &config(64, false, ErrorEstimator::Variance),
    );
    let e_uniform = rel_mse(&uniform, &reference);
    for est in [ErrorEstimator::Variance, ErrorEstimator::TwoBuffer] {
        let adaptive = render_scene(three_regions(), &config(64, true, est));
        assert!(
            adaptive.total_samples() <= uniform.total_samples(),
            "equal budget: {} adaptive vs {} uniform samples",
            adaptive.total_samples(),
            uniform.total_samples()
        );
        let e = rel_mse(&adaptive, &reference);
        let ratio = adaptive.mean().x / reference.mean().x;
        eprintln!(
            "{est:?}: relMSE {e:.3e} vs uniform {e_uniform:.3e} ({:.2}×), mean ratio {ratio:.4}",
            e_uniform / e
        );
        assert!(
            e < 0.75 * e_uniform,
            "{est:?}: adaptive {e} vs uniform {e_uniform}"
        );
        assert!((ratio - 1.0).abs() < 0.005, "{est:?}: bias {ratio}");
    }
}

#[test]
fn converged_pixels_stop_and_dilation_keeps_neighbours_sampling() {
    let c = config(64, true, ErrorEstimator::Variance);
    let min_spp = c.adaptive.resolve().min_spp;
    let film = render_scene(three_regions(), &c);
    // Pixels of noiseless regions far from any noise: exactly min_spp samples.
    let (w, h) = (film.width as i32, film.height as i32);
    let noisy: Vec<bool> = film
        .pixels
        .iter()
        .map(|p| p.variance_of_mean().max_element() > 0.0)
        .collect();
    let near_noise = |x: i32, y: i32, r: i32| {
        (-r..=r).any(|dy| {
            (-r..=r).any(|dx| {
                let (nx, ny) = (x + dx, y + dy);
                nx >= 0 && ny >= 0 && nx < w && ny < h && noisy[(ny * w + nx) as usize]
            })
        })
    };
    let (mut far, mut next) = (0, 0);
    for y in 0..h {
        for x in 0..w {
            let p = &film.pixels[(y * w + x) as usize];
            if noisy[(y * w + x) as usize] {
                continue;
            }
            if !near_noise(x, y, 4) {
                assert_eq!(
                    p.count, min_spp,
                    "a converged pixel at ({x},{y}) kept sampling"
                );
                far += 1;
            } else if near_noise(x, y, 1) {
                assert!(
                    p.count > min_spp,
                    "the noiseless neighbour ({x},{y}) of a noisy pixel stopped"
                );
                next += 1;
            }
        }
    }
    assert!(
        far > 500 && next > 50,
        "the scene has both kinds of pixels ({far}, {next})"
    );
    let max = film.pixels.iter().map(|p| p.count).max().unwrap();
    assert!(
        max > 2 * min_spp,
        "noisy pixels got more samples (max {max})"
    );
}

#[test]
fn adaptive_render_is_deterministic_across_threads() {
    let mut a = config(32, true, ErrorEstimator::Variance);
    a.render.threads = 1;
    let mut b = a.clone();
    b.render.threads = 2;
    let fa = render_scene(three_regions(), &a);
    let fb = render_scene(three_regions(), &b);
    for (p, q) in fa.pixels.iter().zip(&fb.pixels) {
        assert_eq!(p.count, q.count);
        assert_eq!(
            p.sum().to_array().map(f64::to_bits),
            q.sum().to_array().map(f64::to_bits)
        );
    }
}

/// The time budget is honoured (a behaviour with a generous bound, not a benchmark): `--time 3`
/// on the Cornell box renders for between 3 and 3.5 s by its own clock.
#[test]
fn time_budget_is_honoured() {
    for adaptive in [false, true] {
        let mut c = config_for(
            &repo().join("scenes/cornell.gltf"),
            &[
                "render.width=256",
                "render.height=256",
                "render.spp=0",
                "render.time=3.0",
            ],
        );
        c.adaptive.enabled = adaptive;
        let prepared = lodestar::render::prepare(&c).unwrap();
        let r = lodestar::render::render(&prepared, &c, lodestar::render::RenderControl::quiet());
        let t = r.stats.render_seconds;
        eprintln!(
            "adaptive {adaptive}: {t:.3} s, {} passes, {} samples",
            r.stats.passes, r.stats.samples
        );
        assert!(
            (3.0..=3.5).contains(&t),
            "adaptive {adaptive}: rendered {t} s"
        );
        assert!(r.film.total_samples() > 0);
    }
}

/// Adaptive stopping's bias stays small even where single samples are heavy-tailed: on the
/// shared indirect_room scene (lit only indirectly, fireflies) the image mean is within 2% of
/// the reference at 64 spp.
#[test]
fn stopping_bias_is_bounded_on_a_heavy_tailed_scene() {
    let dir = shared_scenes().join("indirect_room");
    let mut c = config_for(
        &dir.join("indirect_room.gltf"),
        &[
            "render.width=128",
            "render.height=128",
            "render.spp=64",
            "integrator.max_depth=18",
        ],
    );
    c.adaptive.enabled = true;
    let film = render_config(&c);
    let (_, _, reference) =
        lodestar::film::output::read_exr_rgb(&dir.join("reference.exr")).unwrap();
    let ref_mean: Vec3 = reference.iter().copied().sum::<Vec3>() / reference.len() as f32;
    let ratio = film.mean() / ref_mean;
    eprintln!("indirect_room adaptive mean ratio {ratio}");
    assert!((ratio - Vec3::ONE).abs().max_element() < 0.02, "{ratio}");
}
