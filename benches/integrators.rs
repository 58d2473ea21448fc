//! Samples per second of one whole 1-spp pass of the Cornell box at 256×256 (depth 18, the
//! references' setting) for each integrator, through the render driver on all cores: what a
//! user's render gets, including the driver's per-pass costs (thread pool, film).

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use lodestar::config::Config;
use lodestar::integrator::IntegratorKind;
use lodestar::render::{RenderControl, prepare, render};
use std::time::Duration;

const SIZE: u32 = 256;

fn cornell_config(kind: IntegratorKind) -> Config {
    let mut config = Config::default();
    config.scene.file = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/cornell.gltf").to_string();
    config.render.width = SIZE;
    config.render.height = SIZE;
    config.render.spp = 1;
    config.integrator.max_depth = 18;
    config.integrator.kind = kind;
    config
}

fn integrators(c: &mut Criterion) {
    let base = cornell_config(IntegratorKind::Mis);
    let prepared = match prepare(&base) {
        Ok(p) => p,
        Err(e) => panic!("cannot prepare {}: {e}", base.scene.file),
    };

    let mut group = c.benchmark_group("integrators/cornell-256");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sampling_mode(SamplingMode::Flat);
    group.throughput(Throughput::Elements(u64::from(SIZE * SIZE)));
    for (name, kind) in [
        ("bsdf", IntegratorKind::Bsdf),
        ("nee", IntegratorKind::Nee),
        ("mis", IntegratorKind::Mis),
    ] {
        let config = cornell_config(kind);
        let check = render(&prepared, &config, RenderControl::quiet());
        assert!(check.error.is_none(), "{name}: {:?}", check.error);
        assert_eq!(
            check.stats.samples,
            u64::from(SIZE * SIZE),
            "{name}: one pass of 1 spp"
        );
        let rays = check.stats.rays;
        eprintln!(
            "{name}: {:.2} rays per sample (camera {}, extension {}, shadow {}), mean radiance {:?}",
            rays.total() as f64 / check.stats.samples as f64,
            rays.camera,
            rays.extension,
            rays.shadow,
            check.stats.mean_radiance
        );
        group.bench_function(name, |b| {
            b.iter(|| {
                render(&prepared, &config, RenderControl::quiet())
                    .stats
                    .samples
            })
        });
    }
    group.finish();
}

criterion_group!(benches, integrators);
criterion_main!(benches);
