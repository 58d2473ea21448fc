//! The cost of choosing a light: `LightSampler::sample` calls per second for `uniform`,
//! `power` and `bvh`, single-threaded, on the procedural city (`city_lights_scene`, 10 000
//! emissive triangles by default) at a fixed set of shading points — the first hits of camera
//! rays, with the geometric normal turned towards the camera, as the path tracer passes them.
//! For scale, `shadow_ray` times what the chosen light then costs: `sample_li` plus the
//! occlusion ray.
//!
//! `LODESTAR_BENCH_LIGHTS` changes the emitter count. Time is the benchmark thread's CPU time
//! (`LODESTAR_BENCH_CLOCK=wall` for wall time), as in `traversal`.

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use glam::{Vec2, Vec3};
use lodestar::accel::{Accel, Ray};
use lodestar::light::{LightSampler, LightSamplerKind, LightSet};
use lodestar::sampling::rng::{mix64, to_unit_f32};
use lodestar::scene::procedural::city_lights_scene;
use std::time::Duration;

mod common;
use common::{env_usize, thread_cpu_time, time};

/// A shading point as the integrator hands it to the light sampler.
struct Receiver {
    p: Vec3,
    n: Vec3,
    u: f32,
    u2: Vec2,
}

fn lights(c: &mut Criterion) {
    let n_lights = env_usize("LODESTAR_BENCH_LIGHTS", 10_000);
    let mut scene = city_lights_scene(n_lights, 1);
    let accel = Accel::build(&mut scene.mesh);
    let set = LightSet::build(&scene);
    let camera = scene.cameras[0].clone();

    // First hits of a 96×64 grid of camera rays (diffuse surfaces: ground and façades).
    let (w, h) = (96u32, 64u32);
    let mut receivers = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let (o, d) = camera.generate_ray(Vec2::new(x as f32 + 0.5, y as f32 + 0.5), w, h);
            let Some(hit) = accel.intersect(&Ray::new(o, d, f32::INFINITY), false, |_, _| true)
            else {
                continue;
            };
            let t = hit.triangle as usize;
            if scene.materials[scene.mesh.triangles[t].material as usize].is_emissive() {
                continue;
            }
            let [a, b, c] = scene.mesh.vertices(t);
            let mut n = (b - a).cross(c - a).normalize();
            if n.dot(d) > 0.0 {
                n = -n;
            }
            let (b1, b2) = (hit.barycentrics.x, hit.barycentrics.y);
            let k = receivers.len() as u64;
            receivers.push(Receiver {
                p: a * (1.0 - b1 - b2) + b * b1 + c * b2,
                n,
                u: to_unit_f32(mix64(3 * k)),
                u2: Vec2::new(to_unit_f32(mix64(3 * k + 1)), to_unit_f32(mix64(3 * k + 2))),
            });
        }
    }

    let samplers: Vec<(&str, LightSampler)> = [
        ("uniform", LightSamplerKind::Uniform),
        ("power", LightSamplerKind::Power),
        ("bvh", LightSamplerKind::Bvh),
    ]
    .into_iter()
    .map(|(name, kind)| (name, LightSampler::build(kind, &set, &scene)))
    .collect();
    let bvh = samplers[2].1.bvh().expect("the bvh sampler");
    eprintln!(
        "lights scene: city, {} triangles, {} lights; {} shading points",
        scene.mesh.triangles.len(),
        set.len(),
        receivers.len()
    );
    eprintln!(
        "  triangle BVH built in {:.2} ms; light BVH in {:.2} ms ({} nodes, depth {}, {:.2} MiB)",
        accel.build_time.as_secs_f64() * 1e3,
        bvh.build_time().as_secs_f64() * 1e3,
        bvh.hierarchy().node_count(),
        bvh.hierarchy().depth(),
        bvh.memory_bytes() as f64 / 1048576.0
    );
    // How often a pick can contribute at all: the chosen light faces the receiver and the
    // receiver faces it (no occlusion test).
    for (name, s) in &samplers {
        let useful = receivers
            .iter()
            .filter(|r| {
                s.sample(r.u, r.p, r.n).is_some_and(|(l, _)| {
                    set.sample_li(&set.lights[l as usize], &scene, r.p, r.u2)
                        .is_some_and(|ls| ls.wi.dot(r.n) > 0.0)
                })
            })
            .count();
        eprintln!(
            "  {name}: {:.1}% of the picks face the receiver",
            100.0 * useful as f64 / receivers.len() as f64
        );
    }

    let wall = std::env::var("LODESTAR_BENCH_CLOCK").is_ok_and(|v| v == "wall")
        || thread_cpu_time().is_none();
    let mut group = c.benchmark_group("lights");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sampling_mode(SamplingMode::Flat);
    group.throughput(Throughput::Elements(receivers.len() as u64));
    for (name, s) in &samplers {
        group.bench_function(format!("sample/{name}"), |b| {
            b.iter_custom(|iters| {
                time(iters, wall, || {
                    let mut acc = 0.0f32;
                    for r in &receivers {
                        if let Some((l, p)) = s.sample(r.u, r.p, r.n) {
                            acc += p + l as f32;
                        }
                    }
                    acc
                })
            })
        });
    }
    // `pmf` is what MIS asks when a BSDF ray hits an emitter.
    let picks: Vec<(u32, &Receiver)> = receivers
        .iter()
        .filter_map(|r| samplers[2].1.sample(r.u, r.p, r.n).map(|(l, _)| (l, r)))
        .collect();
    group.bench_function("pmf/bvh", |b| {
        b.iter_custom(|iters| {
            time(iters, wall, || {
                picks
                    .iter()
                    .map(|&(l, r)| samplers[2].1.pmf(l, r.p, r.n))
                    .sum::<f32>()
            })
        })
    });
    // For scale: the shadow ray that follows a pick (sample_li and the occlusion test).
    group.bench_function("shadow_ray", |b| {
        b.iter_custom(|iters| {
            time(iters, wall, || {
                let mut n = 0usize;
                for &(l, r) in &picks {
                    if let Some(ls) = set.sample_li(&set.lights[l as usize], &scene, r.p, r.u2)
                        && let Some(q) = ls.point
                    {
                        let ray = accel.spawn_ray_to(r.p, r.n, q);
                        n += accel.occluded(&ray, false, |_, _| true) as usize;
                    }
                }
                n
            })
        })
    });
    group.finish();
}

criterion_group!(benches, lights);
criterion_main!(benches);
