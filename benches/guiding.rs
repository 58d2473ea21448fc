//! The cost of path guiding's building blocks, single-threaded: a 16-lobe vMF mixture's `pdf`
//! and `sample` (what every guided bounce pays, once or twice), its parallax turn
//! (`parallax_into`, what a guided bounce in a parallax region pays), one `fit_step` on a 4096-sample
//! batch (what an update pays per region), and `GuidingField::lookup` in a trained field of a
//! few hundred leaves (once per bounce).
//!
//! The mixture is a fitted one (lobes of κ from 0 to a few hundred, as training produces), the
//! field is trained on a synthetic box lit from a position-dependent direction.
//! `LODESTAR_BENCH_GUIDING_SAMPLES` (default 300 000) sets the field's training samples.
//!
//! Time is the benchmark thread's CPU time (`LODESTAR_BENCH_CLOCK=wall` for wall time), as in
//! `traversal`; the field's training runs on rayon's pool and is not timed.

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use glam::{Vec2, Vec3};
use lodestar::guiding::vmm::{DirectionalSample, FitParams, VmfMixture, VmfStatistics, fit_step};
use lodestar::guiding::{FieldParams, GuidingField, TrainingSample};
use lodestar::sampling::rng::{mix64, to_unit_f32};
use lodestar::sampling::warp::{UNIFORM_SPHERE_PDF, square_to_uniform_sphere};
use std::time::{Duration, Instant};

mod common;
use common::{env_usize, thread_cpu_time, time};

/// Value `d` of random draw `i`.
fn uniform(i: u64, d: u64) -> f32 {
    to_unit_f32(mix64(i.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ d))
}

fn uniform2(i: u64, d: u64) -> Vec2 {
    Vec2::new(uniform(i, d), uniform(i, d + 1))
}

/// Incident light of the synthetic box: a cone of cos > 0.9 around +x in the left half,
/// around −y in the right half, around +z above z = 0.7.
fn light_at(p: Vec3) -> Vec3 {
    if p.z > 0.7 {
        Vec3::Z
    } else if p.x < 0.5 {
        Vec3::X
    } else {
        -Vec3::Y
    }
}

fn training_sample(i: u64) -> TrainingSample {
    let position = Vec3::new(uniform(i, 0), uniform(i, 1), uniform(i, 2));
    let direction = square_to_uniform_sphere(uniform2(i, 3));
    let lit = direction.dot(light_at(position)) > 0.9;
    TrainingSample {
        position,
        direction,
        radiance: if lit { Vec3::ONE } else { Vec3::splat(0.02) },
        pdf: UNIFORM_SPHERE_PDF,
        ..Default::default()
    }
}

fn guiding(c: &mut Criterion) {
    const N: usize = 4096;
    // A fitted 16-lobe mixture: two lights and a dim background.
    let target = |i: u64| {
        let dir = square_to_uniform_sphere(uniform2(i, 10));
        let lit = dir.dot(Vec3::X) > 0.9 || dir.dot(Vec3::new(0.0, 0.6, 0.8)) > 0.95;
        DirectionalSample {
            dir,
            weight: if lit { 1.0 } else { 0.02 },
        }
    };
    let params = FitParams::default();
    let mut mixture = VmfMixture::new_fibonacci(16, 5.0);
    let mut stats = VmfStatistics::new();
    for b in 0..8u64 {
        let batch: Vec<_> = (0..N as u64).map(|i| target(b * N as u64 + i)).collect();
        fit_step(&mut mixture, &mut stats, &batch, &params);
    }
    let batch: Vec<_> = (0..N as u64).map(|i| target(1_000_000 + i)).collect();

    let directions: Vec<Vec3> = (0..N as u64)
        .map(|i| square_to_uniform_sphere(uniform2(i, 20)))
        .collect();
    let randoms: Vec<(f32, Vec2)> = (0..N as u64)
        .map(|i| (uniform(i, 30), uniform2(i, 31)))
        .collect();

    let n_train = env_usize("LODESTAR_BENCH_GUIDING_SAMPLES", 300_000) as u64;
    let mut field = GuidingField::new(
        Vec3::ZERO,
        Vec3::ONE,
        FieldParams {
            split_threshold: 1000,
            ..FieldParams::default()
        },
    );
    let started = Instant::now();
    let per_pass = 50_000u64;
    let mut first = 0;
    while first < n_train {
        let n = per_pass.min(n_train - first);
        let samples: Vec<_> = (first..first + n).map(training_sample).collect();
        field.update(&samples);
        first += n;
    }
    let points: Vec<Vec3> = (0..N as u64)
        .map(|i| Vec3::new(uniform(i, 40), uniform(i, 41), uniform(i, 42)))
        .collect();
    eprintln!(
        "guiding field: {} samples in {:.0} ms, {} leaves, {} nodes, {:.2} MiB",
        field.samples_total(),
        started.elapsed().as_secs_f64() * 1e3,
        field.leaf_count(),
        field.node_count(),
        field.memory_bytes() as f64 / 1048576.0
    );

    let wall = std::env::var("LODESTAR_BENCH_CLOCK").is_ok_and(|v| v == "wall")
        || thread_cpu_time().is_none();
    let mut group = c.benchmark_group("guiding");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sampling_mode(SamplingMode::Flat);
    group.throughput(Throughput::Elements(N as u64));
    group.bench_function("mixture16/pdf", |b| {
        b.iter_custom(|iters| {
            time(iters, wall, || {
                directions.iter().map(|&w| mixture.pdf(w)).sum::<f32>()
            })
        })
    });
    group.bench_function("mixture16/sample", |b| {
        b.iter_custom(|iters| {
            time(iters, wall, || {
                randoms
                    .iter()
                    .map(|&(u, u2)| mixture.sample(u, u2))
                    .fold(Vec3::ZERO, |a, w| a + w)
            })
        })
    });
    // Parallax: the turn a guided vertex of a parallax region makes (every lobe at a finite
    // distance), for N points.
    let mut near = mixture.clone();
    near.set_inv_distances(&[0.5; 16]);
    let offsets: Vec<Vec3> = (0..N as u64)
        .map(|i| square_to_uniform_sphere(uniform2(i, 50)) * uniform(i, 51))
        .collect();
    group.bench_function("mixture16/parallax", |b| {
        b.iter_custom(|iters| {
            time(iters, wall, || {
                let mut seen = VmfMixture::uniform();
                offsets
                    .iter()
                    .map(|&o| {
                        near.parallax_into(o, &mut seen);
                        seen.lobe(0).map_or(0.0, |l| l.mean.x)
                    })
                    .sum::<f32>()
            })
        })
    });
    group.bench_function("fit_step/4096", |b| {
        b.iter_custom(|iters| {
            time(iters, wall, || {
                let (mut m, mut s) = (mixture.clone(), stats.clone());
                fit_step(&mut m, &mut s, &batch, &params);
                m.pdf(Vec3::X)
            })
        })
    });
    group.bench_function("field/lookup", |b| {
        b.iter_custom(|iters| {
            time(iters, wall, || {
                points
                    .iter()
                    .filter_map(|&p| field.lookup(p))
                    .map(|r| r.samples_seen())
                    .sum::<u64>()
            })
        })
    });
    group.finish();
}

criterion_group!(benches, guiding);
criterion_main!(benches);
