//! Samples per second of one whole 1-spp pass of every shared scene (`../shared/scenes`, the
//! scenes with independent references) at 256×256, depth 18, through the render driver — on
//! one worker thread and on all cores, so a change's effect on speed and on thread scaling
//! shows per scene. Scenes that are not there are skipped with a note.

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use lodestar::config::Config;
use lodestar::render::{RenderControl, prepare, render};
use std::path::Path;
use std::time::Duration;

const SIZE: u32 = 256;
const SCENES: [&str; 5] = [
    "cornell",
    "indirect_room",
    "many_lights",
    "furnace",
    "furnace_closed",
];

fn config(file: &Path, threads: usize) -> Config {
    let mut config = Config::default();
    config.scene.file = file.display().to_string();
    config.render.width = SIZE;
    config.render.height = SIZE;
    config.render.spp = 1;
    config.render.threads = threads;
    config.integrator.max_depth = 18;
    config
}

fn scenes(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes");
    for name in SCENES {
        let file = root.join(name).join(format!("{name}.gltf"));
        if !file.is_file() {
            eprintln!("scenes/{name}: {} not found, skipped", file.display());
            continue;
        }
        let prepared = match prepare(&config(&file, 0)) {
            Ok(p) => p,
            Err(e) => panic!("cannot prepare {}: {e}", file.display()),
        };
        let mut group = c.benchmark_group(format!("scenes/{name}-256"));
        group
            .sample_size(10)
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(3))
            .sampling_mode(SamplingMode::Flat)
            .throughput(Throughput::Elements(u64::from(SIZE * SIZE)));
        for (label, threads) in [("1-thread", 1), ("all-cores", 0)] {
            let config = config(&file, threads);
            let check = render(&prepared, &config, RenderControl::quiet());
            assert!(check.error.is_none(), "{name}: {:?}", check.error);
            assert_eq!(check.stats.samples, u64::from(SIZE * SIZE), "{name}: 1 spp");
            group.bench_function(label, |b| {
                b.iter(|| {
                    render(&prepared, &config, RenderControl::quiet())
                        .stats
                        .samples
                })
            });
        }
        group.finish();
    }
}

criterion_group!(benches, scenes);
criterion_main!(benches);
