//! Fuzzing the two loaders that read user files, the glTF loader and the TOML config, without
//! `cargo fuzz` (it needs a nightly toolchain, which this project's machines cannot fetch):
//! byte-level and structure-aware (JSON value) mutations of a seed corpus, in process, with
//! every accepted scene also prepared and rendered at 4×4 pixels.
//!
//! - `replay_corpus` loads every file in `tests/corpus/` (seeds and the inputs fuzzing once
//!   broke) and asserts no panic and errors that name the file;
//! - `mutations_do_not_panic` runs a fixed, seeded batch of mutations on every `cargo test`;
//! - `fuzz_for_a_while` (ignored) runs for `LODESTAR_FUZZ_SECONDS` (default 180) from a
//!   time-based seed and saves any input that panics into `tests/corpus/found/`:
//!   `cargo test --test fuzz -- --ignored --nocapture`.

mod common;
use common::*;
use rand::{RngExt, SeedableRng, rngs::SmallRng};
use std::path::{Path, PathBuf};

fn corpus(kind: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(repo().join("tests/corpus").join(kind))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
}

/// Loads `path` as a scene; a scene that loads is prepared and rendered (1 spp, 4×4). Panics
/// propagate; errors must name the file.
fn exercise_gltf(path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let name = path.file_name().unwrap().to_string_lossy().to_string();
    let scene = match lodestar::scene::gltf::load(path, &Default::default()) {
        Ok(s) => s,
        Err(e) => {
            assert!(e.path == path, "the error does not name {name}: {e}");
            assert!(
                e.to_string().contains(&name),
                "the error does not name {name}: {e}"
            );
            // The loader's last-resort catch of a panic inside the gltf crate: a finding too.
            assert!(
                !matches!(e.kind, lodestar::scene::LoadErrorKind::ParserPanic),
                "{name}: {e}"
            );
            return Err(e.into());
        }
    };
    let mut c = lodestar::config::Config::default();
    c.render.width = 4;
    c.render.height = 4;
    c.render.spp = 1;
    c.integrator.max_depth = 4;
    let prepared = lodestar::render::prepare_scene(scene, &c, Default::default())?;
    let r = lodestar::render::render(&prepared, &c, lodestar::render::RenderControl::quiet());
    // The renderer turns a worker panic into an error (keeping the film); for fuzzing it is
    // a panic all the same.
    if let Some(e) = r.error {
        assert!(!e.contains("render worker failed"), "{name}: {e}");
        return Err(e.into());
    }
    Ok(())
}

fn exercise_toml(text: &str) -> Result<(), lodestar::config::ConfigError> {
    let mut b = lodestar::config::ConfigBuilder::new();
    b.add_str(text, Path::new("fuzz.toml"))?;
    b.build().map(|_| ())
}

fn mutate_bytes(rng: &mut SmallRng, bytes: &mut Vec<u8>) {
    for _ in 0..rng.random_range(1..8) {
        if bytes.is_empty() {
            bytes.push(b'{');
        }
        let at = rng.random_range(0..bytes.len());
        match rng.random_range(0..4) {
            0 => bytes[at] = rng.random::<u8>(),
            1 => {
                bytes.remove(at);
            }
            2 => bytes.insert(at, b"{}[]\",:0123456789e-.nN"[rng.random_range(0..22)]),
            _ => bytes.truncate(at.max(1)),
        }
    }
}

/// Extreme values a mutated JSON number may take.
const NUMBERS: [f64; 12] = [
    0.0,
    -1.0,
    1.0,
    2.0,
    3.0,
    255.0,
    65535.0,
    4294967295.0,
    1e9,
    -1e38,
    1e300,
    0.5,
];

/// Structure-aware mutation: replace numbers (indices, counts, offsets, factors) with extreme
/// values, drop object keys, empty or repeat arrays, swap types.
fn mutate_json(rng: &mut SmallRng, v: &mut serde_json::Value) {
    use serde_json::Value;
    match v {
        Value::Number(_) => {
            *v = match rng.random_range(0..4) {
                0 => Value::String("NaN".into()),
                1 => Value::Null,
                _ => serde_json::json!(NUMBERS[rng.random_range(0..NUMBERS.len())]),
            }
        }
        Value::Array(a) if !a.is_empty() => match rng.random_range(0..6) {
            0 => a.clear(),
            1 => {
                let x = a[0].clone();
                a.push(x);
            }
            _ => {
                let i = rng.random_range(0..a.len());
                mutate_json(rng, &mut a[i]);
            }
        },
        Value::Object(o) if !o.is_empty() => {
            let keys: Vec<String> = o.keys().cloned().collect();
            let k = &keys[rng.random_range(0..keys.len())];
            if rng.random_range(0..8) == 0 {
                o.remove(k);
            } else {
                mutate_json(rng, o.get_mut(k).unwrap());
            }
        }
        Value::String(s) => {
            *s = ["", "data:", "x.png", "../../../../etc/passwd", "a\u{0}b"]
                [rng.random_range(0..5)]
            .into();
        }
        _ => *v = serde_json::json!(NUMBERS[rng.random_range(0..NUMBERS.len())]),
    }
}

/// One mutated input from a seed, written to `dir`; returns its path.
fn mutant(rng: &mut SmallRng, seed: &Path, dir: &Path, n: usize) -> PathBuf {
    let bytes = std::fs::read(seed).unwrap();
    let ext = seed.extension().unwrap().to_string_lossy().to_string();
    let json = (ext == "gltf")
        .then(|| serde_json::from_slice::<serde_json::Value>(&bytes).ok())
        .flatten();
    let out = match json {
        Some(mut j) if rng.random_range(0..3) > 0 => {
            for _ in 0..rng.random_range(1..4) {
                mutate_json(rng, &mut j);
            }
            serde_json::to_vec(&j).unwrap()
        }
        _ => {
            let mut b = bytes;
            mutate_bytes(rng, &mut b);
            b
        }
    };
    let path = dir.join(format!("mutant{}.{ext}", n % 8));
    std::fs::write(&path, out).unwrap();
    path
}

/// Runs mutants until `rounds` or `deadline`; returns (rejected, rendered) counts.
fn run_mutations(
    rng: &mut SmallRng,
    rounds: usize,
    deadline: Option<std::time::Instant>,
) -> (usize, usize) {
    let d = tempfile::tempdir().unwrap();
    let gltf_seeds = corpus("gltf");
    let toml_seeds = corpus("toml");
    let (mut errors, mut rendered) = (0, 0);
    for n in 0..rounds {
        if deadline.is_some_and(|t| std::time::Instant::now() > t) {
            break;
        }
        let seed = &gltf_seeds[n % gltf_seeds.len()];
        let path = mutant(rng, seed, d.path(), n);
        let r = std::panic::catch_unwind(|| exercise_gltf(&path));
        match r {
            Ok(Ok(())) => rendered += 1,
            Ok(Err(_)) => errors += 1,
            Err(_) => {
                let found = repo().join("tests/corpus/found");
                std::fs::create_dir_all(&found).unwrap();
                let keep = found.join(path.file_name().unwrap());
                std::fs::copy(&path, &keep).unwrap();
                panic!("the glTF path panicked on a mutant of {seed:?}, kept as {keep:?}");
            }
        }
        let mut t = std::fs::read(&toml_seeds[n % toml_seeds.len()]).unwrap();
        mutate_bytes(rng, &mut t);
        let text = String::from_utf8_lossy(&t).to_string();
        let r = std::panic::catch_unwind(|| exercise_toml(&text));
        assert!(r.is_ok(), "the config parser panicked on {text:?}");
    }
    (errors, rendered)
}

#[test]
fn replay_corpus() {
    let gltf = corpus("gltf");
    assert!(gltf.len() >= 3, "the glTF corpus is missing");
    let mut loaded = 0;
    for p in &gltf {
        let r = std::panic::catch_unwind(|| exercise_gltf(p));
        match r {
            Ok(Ok(())) => loaded += 1,
            Ok(Err(e)) => eprintln!("{p:?}: {e}"),
            Err(_) => panic!("panicked on corpus file {p:?}"),
        }
    }
    // The seeds (not the kept failures) are valid scenes.
    assert!(loaded >= 3, "only {loaded} corpus scenes rendered");
    for p in corpus("toml") {
        let text = std::fs::read_to_string(&p).unwrap();
        let r = std::panic::catch_unwind(|| exercise_toml(&text));
        assert!(r.is_ok(), "the config parser panicked on {p:?}");
    }
}

#[test]
fn mutations_do_not_panic() {
    let mut rng = SmallRng::seed_from_u64(11);
    let (errors, rendered) = run_mutations(&mut rng, 300, None);
    eprintln!("{errors} mutants rejected, {rendered} rendered");
    assert!(
        errors > 50,
        "most mutants are invalid files ({errors} errors)"
    );
    assert!(
        rendered > 5,
        "some mutants are valid scenes ({rendered} rendered)"
    );
}

#[test]
#[ignore = "long-running fuzzing session; run with --ignored"]
fn fuzz_for_a_while() {
    let seconds: u64 = std::env::var("LODESTAR_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(180);
    let seed = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    eprintln!("fuzzing for {seconds} s from seed {seed}");
    let mut rng = SmallRng::seed_from_u64(seed);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(seconds);
    let (errors, rendered) = run_mutations(&mut rng, usize::MAX, Some(deadline));
    eprintln!("{errors} mutants rejected with an error, {rendered} rendered, no panic");
}
