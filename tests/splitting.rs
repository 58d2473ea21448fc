//! The path loop's splitting and roulette at vertices (the seams adjoint-driven roulette uses),
//! driven here by a fixed weight window through the public learner hook: a path tree converges
//! to the same image as throughput roulette, the recorded incident radiance adds up to the
//! sample's radiance, and a split render is deterministic whatever the thread count.

mod common;
use common::*;
use glam::Vec3;
use lodestar::film::Film;
use lodestar::integrator::recorder::{IncidentRecorder, RecordedVertex, VertexSink};
use lodestar::integrator::{IntegratorKind, NoRecorder, PathTracer, Termination};
use lodestar::render::{self, Learner, RenderControl};

/// A "learner" that learns nothing: it sets a weight window with a fixed centre (pixel
/// estimate `centre`, adjoint 1), the classic fixed weight window of transport codes.
struct FixedWindow {
    centre: f32,
    splitting: bool,
}

impl Learner for FixedWindow {
    type Recorder = NoRecorder;
    fn recorder(&self, _row: u32) -> NoRecorder {
        NoRecorder
    }
    fn configure<'a>(&'a self, tracer: &mut PathTracer<'a>) {
        tracer.termination = Termination::Window {
            start_depth: 1,
            ratio: 5.0,
            splitting: self.splitting,
            max_split: 8,
            fallback_depth: 5,
        };
        tracer.adjoint = Some(1.0);
    }
    fn pixel_estimate(&self, _pixel: u32) -> Option<f32> {
        Some(self.centre)
    }
    fn after_pass(&mut self, _: &Film, _: Vec<NoRecorder>, _: u32) {}
    fn is_learning(&self) -> bool {
        false
    }
}

fn render_window(config: &lodestar::config::Config, learner: FixedWindow) -> Film {
    let prepared = render::prepare(config).unwrap();
    let r = render::render_with(&prepared, config, RenderControl::quiet(), &mut { learner });
    assert!(r.error.is_none(), "{:?}", r.error);
    r.film
}

fn furnace_closed(spp: u32) -> lodestar::config::Config {
    config_for(
        &shared_scenes().join("furnace_closed/furnace_closed.gltf"),
        &[
            "render.width=32",
            "render.height=32",
            &format!("render.spp={spp}"),
            "integrator.max_depth=18",
        ],
    )
}

/// furnace_closed is Le·Σρⁱ = 1 − 0.8¹⁸ = 0.98199 at depth 18: with the window centred so that
/// early paths split (w = 0.8 > δ⁺ = 0.5) and late ones are rouletted (w < δ⁻ = 0.1), with and
/// without splitting, the mean is within 0.5% of it.
#[test]
fn split_and_rouletted_paths_match_the_closed_furnace() {
    let c = furnace_closed(64);
    for splitting in [true, false] {
        let film = render_window(
            &c,
            FixedWindow {
                centre: 0.3,
                splitting,
            },
        );
        let m = film.mean();
        let expected = 1.0 - 0.8f32.powi(17) * 0.8;
        for v in m.to_array() {
            assert!(
                (v / expected - 1.0).abs() < 0.005,
                "splitting {splitting}: mean {v}, expected {expected}"
            );
        }
    }
}

/// On the Cornell box (MIS, depth 8) the window's image and throughput roulette's image agree
/// block by block (independent seeds).
#[test]
fn split_paths_converge_to_the_throughput_roulette_image() {
    let mut c = config_for(
        &shared_scenes().join("cornell/cornell.gltf"),
        &[
            "render.width=64",
            "render.height=64",
            "render.spp=128",
            "integrator.max_depth=8",
        ],
    );
    let plain = render_config(&c);
    c.render.seed = 77;
    // The Cornell box's pixels are ~0.1–1: a centre of 0.2 splits the first bounces.
    let split = render_window(
        &c,
        FixedWindow {
            centre: 0.2,
            splitting: true,
        },
    );
    assert_same_image_z(
        &plain,
        &split,
        "cornell: weight window vs throughput roulette",
    );
}

/// Thread count does not change a split render, bit for bit.
#[test]
fn split_render_is_deterministic_across_thread_counts() {
    let mut c = furnace_closed(8);
    let mut films = Vec::new();
    for threads in [1, 2, 3] {
        c.render.threads = threads;
        films.push(render_window(
            &c,
            FixedWindow {
                centre: 0.3,
                splitting: true,
            },
        ));
    }
    for f in &films[1..] {
        assert!(
            f.pixels
                .iter()
                .zip(&films[0].pixels)
                .all(|(a, b)| a.sum == b.sum)
        );
    }
}

/// Collects the vertices a recorder reconstructs.
#[derive(Default)]
struct Keep(Vec<RecordedVertex>);
impl VertexSink for Keep {
    fn take(&mut self, v: &RecordedVertex) {
        self.0.push(*v);
    }
}

/// With BSDF sampling only (no light samples, every emission weight 1), a camera sample's
/// radiance is the emission at its first vertex plus that vertex's scattering throughput times
/// the incident radiance recorded there — exactly, for split trees too: the recorder's
/// reconstruction loses and invents nothing.
#[test]
fn recorded_incident_radiance_adds_up_to_the_sample() {
    let mut c = config_for(
        &shared_scenes().join("cornell/cornell.gltf"),
        &[
            "render.width=32",
            "render.height=32",
            "integrator.max_depth=10",
        ],
    );
    c.integrator.kind = IntegratorKind::Bsdf;
    let prepared = render::prepare(&c).unwrap();
    let window = FixedWindow {
        centre: 0.2,
        splitting: true,
    };
    let (mut checked, mut split_trees) = (0, 0);
    for with_window in [false, true] {
        let mut tracer = prepared.tracer(&c);
        if with_window {
            window.configure(&mut tracer);
        }
        for pixel in (0..32 * 32).step_by(7) {
            let (x, y) = (pixel % 32, pixel / 32);
            for s in 0..4 {
                let mut rec = IncidentRecorder::new(Keep::default());
                let mut stream = lodestar::sampling::SampleStream::new(1, pixel, s);
                let j = stream.next_2d();
                let (o, d) = prepared.camera.generate_ray(
                    glam::Vec2::new(x as f32 + j.x, y as f32 + j.y),
                    32,
                    32,
                );
                let ctx = lodestar::integrator::PathContext {
                    pixel,
                    pass: 0,
                    pixel_estimate: with_window.then_some(0.2),
                    plain: false,
                    split: false,
                };
                let mut counts = Default::default();
                let r = tracer.li(
                    lodestar::accel::Ray::new(o, d, f32::INFINITY),
                    &ctx,
                    stream,
                    &mut counts,
                    &mut rec,
                );
                let vs = &rec.sink.0;
                let Some(first) = vs.first() else { continue };
                assert!(first.parent.is_none());
                let roots = vs.iter().filter(|v| v.parent == Some(0)).count();
                if roots > 1 {
                    split_trees += 1;
                }
                let v = &first.vertex;
                let rebuilt = v.emission + v.throughput * v.weight * first.incident;
                let err = (rebuilt - r.radiance).abs().max_element();
                assert!(
                    err <= 1e-4 * r.radiance.max_element().max(1e-3),
                    "pixel {pixel} sample {s}: radiance {} rebuilt {rebuilt}",
                    r.radiance
                );
                for v in vs {
                    assert!(v.incident.is_finite() && v.incident.min_element() >= 0.0);
                }
                checked += 1;
            }
        }
    }
    assert!(checked > 400, "{checked} samples checked");
    assert!(
        split_trees > 10,
        "only {split_trees} samples split after their first vertex"
    );
}

/// The window splits, so the ray counts grow — but bounded: no camera sample's tree exceeds
/// the vertex cap, even with a window that asks for splitting at every vertex.
#[test]
fn splitting_is_bounded() {
    let c = furnace_closed(2);
    let prepared = render::prepare(&c).unwrap();
    let hungry = FixedWindow {
        centre: 1e-6,
        splitting: true,
    };
    let r = render::render_with(&prepared, &c, RenderControl::quiet(), &mut { hungry });
    let per_sample = r.stats.rays.extension as f64 / r.stats.samples as f64;
    let cap = (lodestar::integrator::path::MAX_TREE_PATHS * 18) as f64;
    eprintln!("extension rays per sample with a greedy window: {per_sample:.1}");
    assert!(per_sample > 17.0, "the window did split ({per_sample})");
    assert!(per_sample <= cap + 1.0, "{per_sample} rays per sample");
    let m = r.film.mean().x;
    assert!((m / 0.98199 - 1.0).abs() < 0.01, "mean {m}");
    let _ = Vec3::ZERO;
}

/// A split's children start at the vertex whose decision made them and do not decide there
/// again: with one deciding vertex per path (max_depth 3) and a window that always asks for
/// more than `max_split` children, a camera sample splits at most once. Before, each child
/// re-split at the same vertex (its weight 1/q still above the window), up to the 64-path cap.
#[test]
fn children_do_not_split_again_where_they_were_made() {
    let mut c = furnace_closed(2);
    c.integrator.max_depth = 3;
    let prepared = render::prepare(&c).unwrap();
    let hungry = FixedWindow {
        centre: 1e-6,
        splitting: true,
    };
    let r = render::render_with(&prepared, &c, RenderControl::quiet(), &mut { hungry });
    let (splits, children) = (r.stats.rays.splits, r.stats.rays.split_children);
    let samples = r.stats.samples;
    assert!(
        splits > samples / 2,
        "the window did split ({splits} splits, {samples} samples)"
    );
    assert!(
        splits <= samples,
        "{splits} splits for {samples} camera samples"
    );
    assert!(
        children <= 8 * splits,
        "{children} children of {splits} splits"
    );
    let m = r.film.mean().x;
    assert!(m > 0.0 && m.is_finite());
}

/// The adversarial scene of learned roulette and splitting (a 1 cm² light of radiance 10⁵ seen
/// through a near-mirror floor, `glossy_spark_scene`): with guiding and adjoint or
/// efficiency-aware roulette with splitting, the work per camera sample stays bounded — within
/// 8× throughput roulette's rays per sample on average over four seeds, where the caps alone
/// would allow 64 paths of 18 vertices (≈ 100×) — and the image agrees with throughput
/// roulette's in the mean, pooled over the seeds. Both move with the seed on this
/// heavy-tailed scene: efficiency-aware splitting read 2.9–6.6× over seeds 1–5 with the
/// independent sampler and 3.8–8.3× over seeds 0–5 with Sobol' points, and one render of it
/// caught a rare spark path that put its mean 5.5 of its own estimated standard errors above
/// throughput roulette's (the other eleven renders of seeds 0–5: |z| ≤ 1.6), so one seed can
/// carry neither the bound nor the z-test.
#[test]
fn splitting_stays_bounded_on_a_glossy_spark() {
    let run = |rr: lodestar::integrator::RouletteKind, splitting: bool, seed: u64| {
        let mut c = lodestar::config::Config::default();
        c.render.seed = seed;
        c.render.width = 32;
        c.render.height = 32;
        c.render.spp = 31;
        c.integrator.max_depth = 18;
        c.integrator.rr = rr;
        c.integrator.splitting = splitting;
        c.guiding.enabled = true;
        let scene = lodestar::scene::procedural::glossy_spark_scene();
        let prepared = render::prepare_scene(scene, &c, Default::default()).unwrap();
        let r = render::render(&prepared, &c, RenderControl::quiet());
        assert!(r.error.is_none(), "{:?}", r.error);
        let rays = r.stats.rays;
        let per_sample = (rays.extension + rays.shadow) as f64 / r.stats.samples as f64;
        let m = r.film.mean();
        // The standard error of the image mean, from the pixels' variances of their means.
        let n = r.film.pixels.len() as f64;
        let var: f64 = r
            .film
            .pixels
            .iter()
            .map(|p| {
                let v = p.variance_of_mean();
                f64::from(v.x + v.y + v.z) / 3.0
            })
            .sum();
        let se = var.sqrt() / n;
        (per_sample, (m.x + m.y + m.z) as f64 / 3.0, se, rays.splits)
    };
    use lodestar::integrator::RouletteKind;
    const SEEDS: [u64; 4] = [0, 1, 2, 3];
    let mut ratios = [[0.0f64; SEEDS.len()]; 2];
    // Per technique: Σ (mean − throughput's mean) and Σ of their variances, over the seeds.
    let mut pooled = [(0.0f64, 0.0f64); 2];
    for (k, &seed) in SEEDS.iter().enumerate() {
        let (base_rays, base_mean, base_se, _) = run(RouletteKind::Throughput, false, seed);
        assert!(
            base_mean > 0.0 && base_rays > 1.0,
            "{base_mean} {base_rays}"
        );
        for (j, rr) in [RouletteKind::Adjoint, RouletteKind::Efficiency]
            .into_iter()
            .enumerate()
        {
            let (rays, mean, se, splits) = run(rr, true, seed);
            let z = (mean - base_mean) / (se * se + base_se * base_se).sqrt();
            eprintln!(
                "seed {seed}, {rr:?}: {rays:.1} rays per sample ({:.2}× throughput roulette's), {splits} splits, mean {mean:.4} ± {se:.4} vs {base_mean:.4} ± {base_se:.4} (z = {z:.2})",
                rays / base_rays
            );
            ratios[j][k] = rays / base_rays;
            pooled[j].0 += mean - base_mean;
            pooled[j].1 += se * se + base_se * base_se;
            // No single seed near the caps' ≈ 100×.
            assert!(rays < 16.0 * base_rays, "{rr:?}: {rays} vs {base_rays}");
        }
    }
    for (r, (d, v)) in ratios.iter().zip(pooled) {
        let mean = r.iter().sum::<f64>() / r.len() as f64;
        assert!(
            mean < 8.0,
            "rays per sample over throughput roulette's: {r:?}"
        );
        let z = d / v.sqrt();
        assert!(
            z.abs() < 4.0,
            "pooled mean difference {d} over {} seeds, z = {z}",
            SEEDS.len()
        );
    }
}
