//! Adaptive sampling and time budgets.

mod common;
use common::*;
use glam::Vec3;
use lodestar::compare::metrics;
use lodestar::config::Config;
use lodestar::film::Film;
use lodestar::film::adaptive::{CostMode, ErrorEstimator};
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

/// Also with the cost-aware allocation: its cost measure is rays per sample, a function of
/// the seed and the sample indices, never of the clock or the thread count.
#[test]
fn adaptive_render_is_deterministic_across_threads() {
    for cost in [CostMode::Off, CostMode::On] {
        let mut a = config(32, true, ErrorEstimator::Variance);
        a.adaptive.cost = cost;
        a.render.threads = 1;
        let mut b = a.clone();
        b.render.threads = 2;
        let fa = render_scene(three_regions(), &a);
        let fb = render_scene(three_regions(), &b);
        for (p, q) in fa.pixels.iter().zip(&fb.pixels) {
            assert_eq!((p.count, p.rays), (q.count, q.rays));
            assert_eq!(
                p.sum().to_array().map(f64::to_bits),
                q.sum().to_array().map(f64::to_bits)
            );
        }
    }
}

/// The cost-aware allocation gives cheap pixels more samples where noise is alike: on the
/// three-region scene at equal samples, the rays it spends are fewer than the plain
/// allocation's and the error no worse than 10% above it (it trades error per sample for
/// error per ray). Its model is the independent sampler's error σ²/n, so the claim is tested
/// there: with Sobol' points a pixel's error falls faster than 1/n, and moving samples
/// between pixels by σ²/n costs more (here 1.23× the plain allocation's error at equal
/// samples; README, "Sampling").
#[test]
fn cost_aware_allocation_spends_fewer_rays() {
    let mut plain = config(64, true, ErrorEstimator::Variance);
    plain.integrator.sampler = lodestar::sampling::sobol::SamplerKind::Independent;
    plain.adaptive.cost = CostMode::Off;
    let mut aware = plain.clone();
    aware.adaptive.cost = CostMode::On;
    let rays = |f: &Film| f.pixels.iter().map(|p| p.rays).sum::<u64>();
    let (fp, fa) = (
        render_scene(three_regions(), &plain),
        render_scene(three_regions(), &aware),
    );
    let reference = render_scene(three_regions(), &{
        let mut c = config(4096, false, ErrorEstimator::Variance);
        c.render.seed = 99;
        c
    });
    let (ep, ea) = (rel_mse(&fp, &reference), rel_mse(&fa, &reference));
    eprintln!(
        "plain: {} rays, relMSE {ep:.3e}; cost-aware: {} rays, relMSE {ea:.3e}",
        rays(&fp),
        rays(&fa)
    );
    assert_eq!(fp.total_samples(), fa.total_samples());
    assert!(rays(&fa) < rays(&fp), "{} vs {}", rays(&fa), rays(&fp));
    assert!(ea < 1.1 * ep, "{ea} vs {ep}");
}

/// Heavy tails (issue 13): pixels whose samples are 25 with probability 0.04 and 0 otherwise
/// (mean 1, relative deviation 4.9 per sample), the rare value also costing ten times the
/// rays. After an 8-sample warm-up 72% of the pixels have drawn only zeros, so their own error
/// estimate is 0; they must not stop on it (the decision pools the 24 neighbours' samples,
/// the pixel left out; under 2% stop, at the borders, where fewer neighbours pool — own
/// estimates would stop 72%). And the adaptive run's image mean, stopping and cost-aware allocation
/// included, stays within 4 standard errors of the true mean 1 (the pixel's own values never
/// steer its sample count, so stopping adds no bias).
#[test]
fn heavy_tailed_pixels_do_not_stop_on_lucky_samples_and_stopping_is_unbiased() {
    use lodestar::film::adaptive::{Adaptive, plan};
    use lodestar::sampling::rng::{mix64, to_unit_f32};
    let (w, h) = (64u32, 64u32);
    let draw = |pixel: usize, index: u32| -> (f32, u64) {
        let u = to_unit_f32(mix64(
            0x5eed ^ ((pixel as u64) << 32) ^ index as u64 ^ 0x9e37_79b9_7f4a_7c15,
        ));
        if u < 0.04 { (25.0, 20) } else { (0.0, 2) }
    };
    let mut film = Film::new(w, h);
    let add = |film: &mut Film, i: usize, k: u32| {
        for _ in 0..k {
            let p = &mut film.pixels[i];
            let (v, rays) = draw(i, p.next_index());
            p.add(Vec3::splat(v), Vec3::ONE, Vec3::Z, 1.0);
            p.rays += rays;
        }
    };
    let a = Adaptive {
        threshold: 0.25,
        min_spp: 8,
        step: 8,
        estimator: ErrorEstimator::Variance,
        cost_aware: true,
    };
    for i in 0..film.pixels.len() {
        add(&mut film, i, a.min_spp);
    }
    let lucky = film.pixels.iter().filter(|p| p.lum_mean == 0.0).count();
    let first = plan(&film, &a, a.step as u64 * film.pixels.len() as u64, 0, 7);
    eprintln!(
        "{lucky} of {} pixels drew only zeros; converged after the warm-up: {:.4}",
        film.pixels.len(),
        first.converged_share
    );
    assert!(lucky > film.pixels.len() / 2, "{lucky}");
    assert!(
        first.converged_share < 0.02,
        "pixels stopped on lucky samples: {}",
        first.converged_share
    );
    let mut active = film.pixels.len() as u64;
    let mut passes = 1;
    while passes < 1000 && film.total_samples() < 400 * film.pixels.len() as u64 {
        let p = plan(&film, &a, a.step as u64 * active, passes, 7);
        if p.active == 0 {
            break;
        }
        active = p.active as u64;
        for (i, &n) in p.samples.iter().enumerate() {
            add(&mut film, i, n);
        }
        passes += 1;
    }
    let means: Vec<f64> = film.pixels.iter().map(|p| p.mean().x as f64).collect();
    let n = means.len() as f64;
    let mean = means.iter().sum::<f64>() / n;
    let se = (means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt();
    let counts: Vec<u32> = film.pixels.iter().map(|p| p.count).collect();
    let (lo, hi) = (counts.iter().min().unwrap(), counts.iter().max().unwrap());
    eprintln!(
        "{passes} passes, spp {lo}..{hi} (mean {:.1}), image mean {mean:.4} ± {se:.4}",
        film.total_samples() as f64 / n
    );
    assert!(lo < hi, "the allocation varies per pixel");
    assert!((mean - 1.0).abs() < 4.0 * se, "biased: {mean} ± {se}");
}

/// The time budget is honoured (a behaviour with a generous bound, not a benchmark): `--time 3`
/// on the Cornell box renders for between 3 and 5 s by its own clock. (3.5 s flaked on a
/// machine loaded by other builds, where a pass's measured cost, and with it the slack a pass
/// may run past the deadline, grows; a render that ignored the budget would run unbounded.)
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
            (3.0..=5.0).contains(&t),
            "adaptive {adaptive}: rendered {t} s"
        );
        assert!(r.film.total_samples() > 0);
    }
}

/// Adaptive stopping's bias stays small even where single samples are heavy-tailed: on the
/// shared indirect_room scene (lit only indirectly, fireflies) the image mean is within 2% of
/// the reference at 64 spp, and at a short budget (24 spp after a 16-spp warm-up, cost-aware:
/// what an 8-second render does).
#[test]
fn stopping_bias_is_bounded_on_a_heavy_tailed_scene() {
    let dir = shared_scenes().join("indirect_room");
    let (_, _, reference) =
        lodestar::film::output::read_exr_rgb(&dir.join("reference.exr")).unwrap();
    let ref_mean: Vec3 = reference.iter().copied().sum::<Vec3>() / reference.len() as f32;
    for (spp, extra) in [
        ("render.spp=64", &[][..]),
        (
            "render.spp=24",
            &["adaptive.min_spp=16", "adaptive.cost=\"on\""][..],
        ),
    ] {
        let mut args = vec![
            "render.width=128",
            "render.height=128",
            spp,
            "integrator.max_depth=18",
        ];
        args.extend_from_slice(extra);
        let mut c = config_for(&dir.join("indirect_room.gltf"), &args);
        c.adaptive.enabled = true;
        let film = render_config(&c);
        let ratio = film.mean() / ref_mean;
        eprintln!("indirect_room adaptive {spp} {extra:?}: mean ratio {ratio}");
        assert!((ratio - Vec3::ONE).abs().max_element() < 0.02, "{ratio}");
    }
}
