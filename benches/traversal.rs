//! Ray traversal throughput of the CWBVH over a ~1M-triangle procedural scene, single-threaded,
//! through the `Accel` wrapper the renderer uses and through raw obvhs calls (the wrapper's
//! overhead is the ratio of the two).
//!
//! `LODESTAR_BENCH_TRIANGLES` (default 1 000 000) and `LODESTAR_BENCH_RAYS` (default 100 000)
//! change the sizes.
//!
//! Time is the CPU time of the benchmark thread (Linux `/proc/thread-self/schedstat`), not wall
//! time, so other processes competing for the cores slow the numbers down much less (they still
//! share caches and memory bandwidth). `LODESTAR_BENCH_CLOCK=wall`, or a system without that
//! file, measures wall time instead.

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use glam::{Vec3, Vec3A};
use lodestar::accel::{Accel, Ray};
use lodestar::scene::procedural::triangle_soup_scene;
use rand::{RngExt, SeedableRng, rngs::SmallRng};
use std::hint::black_box;
use std::time::{Duration, Instant};

mod common;
use common::{env_usize, thread_cpu_time};

/// A ray with the length the occlusion variants use.
struct BenchRay {
    origin: Vec3,
    direction: Vec3,
    shadow_t_max: f32,
}

/// `n` rays with origins uniform in the box `(lo, hi)`, uniform directions, and shadow-ray
/// lengths uniform in (0, half the box diagonal].
fn random_rays(n: usize, lo: Vec3, hi: Vec3, seed: u64) -> Vec<BenchRay> {
    let mut rng = SmallRng::seed_from_u64(seed);
    let max_len = 0.5 * (hi - lo).length();
    (0..n)
        .map(|_| {
            let u = Vec3::new(rng.random(), rng.random(), rng.random());
            let z = 2.0 * rng.random::<f32>() - 1.0;
            let phi = rng.random::<f32>() * std::f32::consts::TAU;
            let r = (1.0 - z * z).max(0.0).sqrt();
            BenchRay {
                origin: lo + (hi - lo) * u,
                direction: Vec3::new(r * phi.cos(), r * phi.sin(), z),
                shadow_t_max: max_len * (1.0 - rng.random::<f32>()),
            }
        })
        .collect()
}

/// The clock the iterations are timed with.
#[derive(Clone, Copy)]
enum Clock {
    ThreadCpu,
    Wall,
}

impl Clock {
    fn choose() -> Self {
        let wall = std::env::var("LODESTAR_BENCH_CLOCK").is_ok_and(|v| v == "wall");
        if wall || thread_cpu_time().is_none() {
            Clock::Wall
        } else {
            Clock::ThreadCpu
        }
    }

    /// Runs `f` `iters` times and says how long it took.
    fn time<O>(self, iters: u64, mut f: impl FnMut() -> O) -> Duration {
        let (wall, cpu) = (Instant::now(), thread_cpu_time());
        for _ in 0..iters {
            black_box(f());
        }
        match self {
            Clock::Wall => wall.elapsed(),
            Clock::ThreadCpu => thread_cpu_time()
                .unwrap_or_default()
                .saturating_sub(cpu.unwrap_or_default()),
        }
    }
}

fn mib(bytes: usize) -> f64 {
    bytes as f64 / (1024.0 * 1024.0)
}

fn traversal(c: &mut Criterion) {
    let n_triangles = env_usize("LODESTAR_BENCH_TRIANGLES", 1_000_000);
    let n_rays = env_usize("LODESTAR_BENCH_RAYS", 100_000);

    let t0 = Instant::now();
    let mut scene = triangle_soup_scene(n_triangles, 1);
    let generate = t0.elapsed();
    let accel = Accel::build(&mut scene.mesh);
    let mesh = &scene.mesh;
    let tris = mesh.triangles.len();
    let (lo, hi) = mesh.bounds();
    let rays = random_rays(n_rays, lo, hi, 2);

    // The wrapper and raw obvhs must do the same work, or the comparison means nothing.
    let wrapped_hits = rays
        .iter()
        .filter(|r| {
            accel
                .intersect(
                    &Ray::new(r.origin, r.direction, f32::INFINITY),
                    false,
                    |_, _| true,
                )
                .is_some()
        })
        .count();
    let raw_hits = rays
        .iter()
        .filter(|r| accel.raw_closest(r.origin.into(), r.direction.into()) < f32::INFINITY)
        .count();
    let wrapped_occluded = rays
        .iter()
        .filter(|r| {
            accel.occluded(
                &Ray::new(r.origin, r.direction, r.shadow_t_max),
                false,
                |_, _| true,
            )
        })
        .count();
    let raw_occluded = rays
        .iter()
        .filter(|r| accel.raw_occluded(r.origin.into(), r.direction.into(), r.shadow_t_max))
        .count();
    assert_eq!(
        wrapped_hits, raw_hits,
        "closest hit: wrapper and raw obvhs disagree"
    );
    assert_eq!(
        wrapped_occluded, raw_occluded,
        "occlusion: wrapper and raw obvhs disagree"
    );

    let (accel_bytes, mesh_bytes) = (accel.memory_bytes(), mesh.memory_bytes());
    eprintln!(
        "traversal scene: {tris} triangles, {} vertices, bounds {lo} .. {hi}",
        mesh.positions.len()
    );
    eprintln!(
        "  generated in {:.3} s, BVH built in {:.3} s",
        generate.as_secs_f64(),
        accel.build_time.as_secs_f64()
    );
    eprintln!(
        "  memory: accel {:.1} MiB ({:.1} B/tri), mesh {:.1} MiB ({:.1} B/tri), total {:.1} B/tri",
        mib(accel_bytes),
        accel_bytes as f64 / tris as f64,
        mib(mesh_bytes),
        mesh_bytes as f64 / tris as f64,
        (accel_bytes + mesh_bytes) as f64 / tris as f64
    );
    eprintln!(
        "  peak RSS {:.1} MiB",
        mib(lodestar::render::peak_memory_bytes() as usize)
    );
    eprintln!(
        "  {n_rays} rays: {:.1}% hit something, {:.1}% of the shadow rays are occluded",
        100.0 * wrapped_hits as f64 / n_rays as f64,
        100.0 * wrapped_occluded as f64 / n_rays as f64
    );

    let clock = Clock::choose();
    eprintln!(
        "  timing with {}",
        match clock {
            Clock::ThreadCpu => "the thread's CPU time (LODESTAR_BENCH_CLOCK=wall for wall time)",
            Clock::Wall => "wall time",
        }
    );

    let mut group = c.benchmark_group("traversal");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        // Each iteration traces every ray (~0.1 s): equal-sized samples, not a linear ramp.
        .sampling_mode(SamplingMode::Flat);
    group.throughput(Throughput::Elements(n_rays as u64));
    group.bench_function("closest/accel", |b| {
        b.iter_custom(|iters| {
            clock.time(iters, || {
                let mut sum = 0.0f32;
                for r in &rays {
                    if let Some(h) = accel.intersect(
                        &Ray::new(r.origin, r.direction, f32::INFINITY),
                        false,
                        |_, _| true,
                    ) {
                        sum += h.t;
                    }
                }
                black_box(sum)
            })
        })
    });
    group.bench_function("closest/raw", |b| {
        b.iter_custom(|iters| {
            clock.time(iters, || {
                let mut sum = 0.0f32;
                for r in &rays {
                    let t = accel.raw_closest(Vec3A::from(r.origin), Vec3A::from(r.direction));
                    if t < f32::INFINITY {
                        sum += t;
                    }
                }
                black_box(sum)
            })
        })
    });
    group.bench_function("occluded/accel", |b| {
        b.iter_custom(|iters| {
            clock.time(iters, || {
                rays.iter()
                    .filter(|r| {
                        accel.occluded(
                            &Ray::new(r.origin, r.direction, r.shadow_t_max),
                            false,
                            |_, _| true,
                        )
                    })
                    .count()
            })
        })
    });
    group.bench_function("occluded/raw", |b| {
        b.iter_custom(|iters| {
            clock.time(iters, || {
                rays.iter()
                    .filter(|r| {
                        accel.raw_occluded(
                            Vec3A::from(r.origin),
                            Vec3A::from(r.direction),
                            r.shadow_t_max,
                        )
                    })
                    .count()
            })
        })
    });
    group.finish();
}

criterion_group!(benches, traversal);
criterion_main!(benches);
