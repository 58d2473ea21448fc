//! Render farms (issue 15): shards of a render's sample indices, rendered apart and merged,
//! give the unsharded render bit for bit; the merge refuses shards that do not belong
//! together, clearly and without writing anything; the schedulers' index variables work.

mod common;

use common::*;
use lodestar::checkpoint::{self, CheckpointError, Defect};
use lodestar::config::Config;
use lodestar::film::Film;
use lodestar::render::{self, Prepared, RenderControl};
use lodestar::shard::{self, MergeError, Shard};
use std::path::{Path, PathBuf};
use std::process::Command;

const AOVS: &str = r#"output.aovs=["spp","variance","albedo","normal","depth"]"#;

fn cornell() -> PathBuf {
    repo().join("scenes/cornell.gltf")
}

fn small(spp: u32, extra: &[&str]) -> Config {
    let spp = format!("render.spp={spp}");
    let mut sets = vec![
        "render.width=12",
        "render.height=10",
        "render.seed=5",
        "render.threads=1",
        AOVS,
        &spp,
    ];
    sets.extend_from_slice(extra);
    config_for(&cornell(), &sets)
}

/// Renders `config` as `shard` into the shard file `path` (the checkpoint the CLI writes).
fn render_shard(prepared: &Prepared, config: &Config, shard: Shard, path: &Path) -> Film {
    let mut c = config.clone();
    c.render.shard = shard.to_string();
    let r = render::render(
        prepared,
        &c,
        RenderControl {
            checkpoint: Some((path.to_path_buf(), 0.0)),
            ..RenderControl::quiet()
        },
    );
    assert!(r.error.is_none(), "{:?}", r.error);
    r.film
}

/// Every number an image is made of, per pixel, as bits.
fn image_bits(film: &Film) -> Vec<u64> {
    film.pixels
        .iter()
        .flat_map(|p| {
            let (a, n, d) = p.first_hit();
            let mut v: Vec<u64> = p.sum().to_array().map(f64::to_bits).to_vec();
            v.extend(p.sum_sq().to_array().map(f64::to_bits));
            v.extend(a.to_array().map(|x| x.to_bits() as u64));
            v.extend(n.to_array().map(|x| x.to_bits() as u64));
            v.extend([d.to_bits() as u64, p.count as u64, p.invalid as u64]);
            v
        })
        .collect()
}

/// The EXR (with every AOV) and PNG a render writes, as bytes.
fn output_bytes(film: &Film, config: &Config, out: &Path) -> (Vec<u8>, Vec<u8>) {
    let mut c = config.clone();
    c.output.file = out.display().to_string();
    let result = render::RenderResult {
        film: film.clone(),
        stats: render::RenderStats {
            invalid_samples: film.invalid_samples(),
            ..Default::default()
        },
        error: None,
    };
    render::write_outputs(&result, &c).unwrap();
    (
        std::fs::read(out).unwrap(),
        std::fs::read(out.with_extension("png")).unwrap(),
    )
}

/// N = 1, 2, 3, 7 shards, for spp that N does not divide (and N > spp): the merged film, its
/// EXR with every AOV and its PNG are bit-identical to the unsharded render's — with the
/// shards on 2 threads and the unsharded render on 1.
#[test]
fn merged_shards_are_bit_identical_to_the_whole_render() {
    let dir = tempfile::tempdir().unwrap();
    let prepared = render::prepare(&small(1, &[])).unwrap();
    for (n, spps) in [
        (1u32, &[5u32, 12][..]),
        (2, &[5, 11]),
        (3, &[5, 11, 13]),
        (7, &[5, 11, 13]),
    ] {
        for &spp in spps {
            let config = small(spp, &[]);
            let whole = render::render(&prepared, &config, RenderControl::quiet()).film;
            let mut two_threads = config.clone();
            two_threads.render.threads = 2;
            let paths: Vec<PathBuf> = (0..n)
                .map(|i| {
                    let p = dir.path().join(format!("s{spp}-{i}-of-{n}.ckpt"));
                    render_shard(&prepared, &two_threads, Shard { index: i, count: n }, &p);
                    p
                })
                .collect();
            let merged = shard::merge(&paths, false).unwrap();
            assert!(merged.partial.is_empty());
            assert_eq!(merged.film.total_samples(), spp as u64 * 120);
            assert!(
                image_bits(&merged.film) == image_bits(&whole),
                "{n} shards of {spp} spp differ from the whole render"
            );
            let a = output_bytes(&whole, &config, &dir.path().join("whole.exr"));
            let b = output_bytes(&merged.film, &merged.config, &dir.path().join("merged.exr"));
            assert!(a == b, "{n} shards of {spp} spp: the EXR or PNG differs");
        }
    }
}

/// A shard rendered to 5 spp and resumed to 11 merges with the other shards of 11 spp into
/// the 11-spp render, bit for bit (resume keeps its guarantee for shards).
#[test]
fn resumed_shards_merge_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let config = small(11, &[]);
    let prepared = render::prepare(&config).unwrap();
    let whole = render::render(&prepared, &config, RenderControl::quiet()).film;
    let p = |i: u32| dir.path().join(format!("{i}.ckpt"));
    let s = |i: u32| Shard { index: i, count: 3 };
    render_shard(&prepared, &config, s(0), &p(0));
    render_shard(&prepared, &config, s(2), &p(2));
    render_shard(&prepared, &small(5, &[]), s(1), &p(1));
    let (mut c, film, state) = checkpoint::read(&p(1)).unwrap();
    assert_eq!(c.render.shard, "1/3");
    c.render.spp = 11;
    let r = render::render(
        &prepared,
        &c,
        RenderControl {
            resume: Some((film, state)),
            checkpoint: Some((p(1), 0.0)),
            ..RenderControl::quiet()
        },
    );
    assert!(r.error.is_none());
    let merged = shard::merge(&[p(0), p(1), p(2)], false).unwrap();
    assert!(image_bits(&merged.film) == image_bits(&whole));
}

/// Each way shards can fail to belong together is a clear error naming the file at fault;
/// `--allow-partial` lets missing and unfinished shards through and says so.
#[test]
fn merge_errors_are_clear() {
    let dir = tempfile::tempdir().unwrap();
    let config = small(5, &[]);
    let prepared = render::prepare(&config).unwrap();
    let p = |name: &str| dir.path().join(name);
    let s = |i: u32, n: u32| Shard { index: i, count: n };
    for i in 0..3 {
        render_shard(&prepared, &config, s(i, 3), &p(&format!("{i}.ckpt")));
    }
    let good = [p("0.ckpt"), p("1.ckpt"), p("2.ckpt")];
    let err = |paths: &[PathBuf]| match shard::merge(paths, false) {
        Ok(_) => panic!("merge of {paths:?} must fail"),
        Err(e) => e,
    };
    let with = |i: usize, q: PathBuf| {
        let mut v = good.to_vec();
        v[i] = q;
        v
    };

    // Another scene (same settings otherwise).
    let mut other = config.clone();
    other.scene.file = repo().join("scenes/materials.gltf").display().to_string();
    let other_prepared = render::prepare(&other).unwrap();
    render_shard(&other_prepared, &other, s(1, 3), &p("other_scene.ckpt"));
    let m = err(&with(1, p("other_scene.ckpt")));
    let e = m.to_string();
    assert!(
        matches!(&m, MergeError::OtherScene { path, first, .. }
            if *path == p("other_scene.ckpt") && *first == p("0.ckpt")),
        "{m:?}"
    );
    assert!(
        e.contains("other_scene.ckpt") && e.contains("another scene"),
        "{e}"
    );

    // Other settings: the differing key and both values are named.
    render_shard(
        &prepared,
        &small(5, &["render.seed=6"]),
        s(1, 3),
        &p("seed.ckpt"),
    );
    let m = err(&with(1, p("seed.ckpt")));
    let e = m.to_string();
    assert!(
        matches!(&m, MergeError::OtherSettings { differences, .. }
            if differences == &["render.seed = 5 vs 6".to_string()]),
        "{m:?}"
    );
    assert!(
        e.contains("seed.ckpt") && e.contains("render.seed = 5 vs 6"),
        "{e}"
    );
    render_shard(&prepared, &small(6, &[]), s(1, 3), &p("spp.ckpt"));
    let m = err(&with(1, p("spp.ckpt")));
    let e = m.to_string();
    assert!(e.contains("render.spp = 5 vs 6"), "{e}");

    // Overlap: a shard twice (under another name), or shards of another split.
    std::fs::copy(p("0.ckpt"), p("copy.ckpt")).unwrap();
    let mut v = good.to_vec();
    v.push(p("copy.ckpt"));
    let m = err(&v);
    let e = m.to_string();
    assert!(
        matches!(&m, MergeError::Overlap { path, shard, .. }
            if *path == p("copy.ckpt") && *shard == s(0, 3)),
        "{m:?}"
    );
    assert!(
        e.contains("copy.ckpt") && e.contains("both shard 0/3"),
        "{e}"
    );
    render_shard(&prepared, &config, s(1, 2), &p("half.ckpt"));
    let m = err(&with(1, p("half.ckpt")));
    let e = m.to_string();
    assert!(
        matches!(&m, MergeError::OtherSplit { shard, first_shard, .. }
            if *shard == s(1, 2) && *first_shard == s(0, 3)),
        "{m:?}"
    );
    assert!(
        e.contains("shard 1/2") && e.contains("different splits"),
        "{e}"
    );

    // Missing: named; with --allow-partial merged, and the sample count says so.
    let m = err(&[p("0.ckpt"), p("2.ckpt")]);
    let e = m.to_string();
    assert!(
        matches!(&m, MergeError::Missing { missing, count: 3 } if missing == &[1]),
        "{m:?}"
    );
    assert!(e.contains("missing shard(s) 1/3"), "{e}");
    let m = shard::merge(&[p("0.ckpt"), p("2.ckpt")], true).unwrap();
    assert_eq!(m.partial, vec!["missing shard(s) 1/3".to_string()]);
    assert_eq!(m.film.total_samples(), (2 + 1) * 120); // indices 0, 3 and 2

    // Truncated or corrupt shard files.
    let bytes = std::fs::read(p("1.ckpt")).unwrap();
    std::fs::write(p("cut.ckpt"), &bytes[..bytes.len() - 7]).unwrap();
    let m = err(&with(1, p("cut.ckpt")));
    let e = m.to_string();
    assert!(
        matches!(
            &m,
            MergeError::Checkpoint(CheckpointError::Invalid {
                defect: Defect::BodySize { .. },
                ..
            })
        ),
        "{m:?}"
    );
    assert!(e.contains("cut.ckpt") && e.contains("truncated"), "{e}");
    let mut flipped = bytes.clone();
    let k = flipped.len() - 500;
    flipped[k] ^= 1;
    std::fs::write(p("flip.ckpt"), &flipped).unwrap();
    let m = err(&with(1, p("flip.ckpt")));
    let e = m.to_string();
    assert!(
        matches!(
            &m,
            MergeError::Checkpoint(CheckpointError::Invalid {
                defect: Defect::Crc { .. },
                ..
            })
        ),
        "{m:?}"
    );
    assert!(e.contains("flip.ckpt") && e.contains("corrupt"), "{e}");

    // Unfinished: an interrupted shard (it would resume), merged only with --allow-partial.
    let mut c = config.clone();
    c.render.shard = "1/3".into();
    let cancel = render::CancelToken::new();
    cancel.cancel();
    render::render(
        &prepared,
        &c,
        RenderControl {
            checkpoint: Some((p("stopped.ckpt"), 0.0)),
            cancel,
            ..RenderControl::quiet()
        },
    );
    let m = err(&with(1, p("stopped.ckpt")));
    let e = m.to_string();
    assert!(
        matches!(&m, MergeError::Unfinished { path, shard, .. }
            if *path == p("stopped.ckpt") && *shard == s(1, 3)),
        "{m:?}"
    );
    assert!(
        e.contains("stopped.ckpt") && e.contains("interrupted") && e.contains("--resume"),
        "{e}"
    );
    let m = shard::merge(&with(1, p("stopped.ckpt")), true).unwrap();
    assert_eq!(m.partial.len(), 1);

    assert!(shard::merge(&good, false).is_ok());
}

/// The CLI: an error writes nothing (an existing image is left alone); a good merge writes
/// the EXR and PNG.
#[test]
fn merge_cli_writes_nothing_on_error() {
    let dir = tempfile::tempdir().unwrap();
    let config = small(4, &[]);
    let prepared = render::prepare(&config).unwrap();
    let p = |name: &str| dir.path().join(name);
    for i in 0..2 {
        render_shard(
            &prepared,
            &config,
            Shard { index: i, count: 2 },
            &p(&format!("{i}.ckpt")),
        );
    }
    let out = p("image.exr");
    std::fs::write(&out, b"a good image").unwrap();
    let merge = |args: &[&Path]| {
        Command::new(env!("CARGO_BIN_EXE_lodestar"))
            .arg("merge")
            .args(args)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = merge(&[&p("0.ckpt")]);
    assert_eq!(o.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("missing shard(s) 1/2"), "{stderr}");
    assert_eq!(std::fs::read(&out).unwrap(), b"a good image");
    assert!(!out.with_extension("png").exists());
    let o = merge(&[&p("0.ckpt"), &p("1.ckpt")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(exr_bits(&out).len() == 3 * 120 && out.with_extension("png").exists());
}

/// `--shard-index-env` with Slurm's and Kubernetes' index variables: each task finds its
/// shard in the variable, writes NAME.shard-I-of-N.ckpt beside --out (and no image), and the
/// merge of the files is the unsharded CLI render, EXR and PNG bytes alike. A missing or
/// out-of-range index is a clear error.
#[test]
fn scheduler_index_variables_are_honoured() {
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_lodestar");
    let scene = cornell();
    let out = dir.path().join("room.exr");
    let base = |cmd: &mut Command| {
        cmd.args(["render", scene.to_str().unwrap()])
            .args([
                "--width", "12", "--height", "10", "--spp", "7", "--seed", "5",
            ])
            .args(["--set", AOVS, "-q"])
            .env_remove("SLURM_ARRAY_TASK_ID")
            .env_remove("JOB_COMPLETION_INDEX");
    };
    let task = |var: &str, value: &str| {
        let mut c = Command::new(bin);
        base(&mut c);
        c.args(["--out", out.to_str().unwrap()])
            .args(["--shard-index-env", var, "--shard-count", "3"])
            .env(var, value)
            .output()
            .unwrap()
    };
    for (var, i) in [
        ("SLURM_ARRAY_TASK_ID", 0),
        ("JOB_COMPLETION_INDEX", 1),
        ("SLURM_ARRAY_TASK_ID", 2),
    ] {
        let o = task(var, &i.to_string());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let file = dir.path().join(format!("room.shard-{i}-of-3.ckpt"));
        let (c, _, _) = checkpoint::read(&file).unwrap();
        assert_eq!(c.render.shard, format!("{i}/3"));
    }
    assert!(!out.exists(), "a shard writes no image");
    let o = task("JOB_COMPLETION_INDEX", "3");
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("JOB_COMPLETION_INDEX = 3") && e.contains("0 to 2"),
        "{e}"
    );
    let mut c = Command::new(bin);
    base(&mut c);
    let o = c
        .args([
            "--shard-index-env",
            "SLURM_ARRAY_TASK_ID",
            "--shard-count",
            "3",
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("SLURM_ARRAY_TASK_ID is not set"),
        "{e}"
    );

    let merged = dir.path().join("merged.exr");
    let mut m = Command::new(bin);
    m.arg("merge");
    for i in 0..3 {
        m.arg(dir.path().join(format!("room.shard-{i}-of-3.ckpt")));
    }
    let o = m.arg("--out").arg(&merged).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let whole = dir.path().join("whole.exr");
    let mut c = Command::new(bin);
    base(&mut c);
    let o = c.args(["--out", whole.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(std::fs::read(&merged).unwrap() == std::fs::read(&whole).unwrap());
    assert!(
        std::fs::read(merged.with_extension("png")).unwrap()
            == std::fs::read(whole.with_extension("png")).unwrap()
    );

    // A shard file resumes into itself (no image); it cannot be resumed as another shard.
    let file = |i: u32| dir.path().join(format!("room.shard-{i}-of-3.ckpt"));
    let resume = |extra: &[&str]| {
        Command::new(bin)
            .args(["render", "--resume", file(1).to_str().unwrap(), "-q"])
            .args(extra)
            .output()
            .unwrap()
    };
    let o = resume(&["--shard", "2/3"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("cannot make it shard \"2/3\""),
        "{e}"
    );
    let o = resume(&["--spp", "9"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (c, film, _) = checkpoint::read(&file(1)).unwrap();
    assert_eq!((c.render.spp, film.pixels[0].next_index()), (9, 3)); // indices 1, 4, 7
    assert!(!out.exists());
}

/// Time-budgeted and adaptive shards merge (not bit-identical: documented); the merged
/// sample count is the shards' sum.
#[test]
fn timed_and_adaptive_shards_merge() {
    let dir = tempfile::tempdir().unwrap();
    let prepared = render::prepare(&small(1, &[])).unwrap();
    for (tag, config) in [
        ("timed", small(0, &["render.time=0.2"])),
        (
            "adaptive",
            small(64, &["adaptive.enabled=true", "adaptive.min_spp=8"]),
        ),
    ] {
        let paths: Vec<PathBuf> = (0..2)
            .map(|i| dir.path().join(format!("{tag}{i}.ckpt")))
            .collect();
        let total: u64 = (0..2)
            .map(|i| {
                let s = Shard { index: i, count: 2 };
                render_shard(&prepared, &config, s, &paths[i as usize]).total_samples()
            })
            .sum();
        let m = shard::merge(&paths, false).unwrap();
        assert_eq!(m.film.total_samples(), total, "{tag}");
        assert!(m.film.min_spp() >= 2, "{tag}");
        if tag == "adaptive" {
            assert!(total <= 64 * 120);
        }
    }
}

/// Guided shards each train their own field; each is unbiased, so their merge is too: the
/// merge of 4 guided shards (guiding and adjoint roulette, 64 spp) agrees with a 512-spp
/// unguided render in the image mean (within 4 standard errors) and block by block.
#[test]
fn guided_shards_merge_without_bias() {
    let dir = tempfile::tempdir().unwrap();
    let sets = [
        "render.width=32",
        "render.height=32",
        "render.threads=2",
        "integrator.max_depth=8",
    ];
    let mut guided_sets = sets.to_vec();
    guided_sets.extend(["guiding.enabled=true", r#"integrator.rr="adjoint""#]);
    let guided_sets: Vec<&str> = guided_sets.into_iter().chain(["render.spp=64"]).collect();
    let guided = config_for(&cornell(), &guided_sets);
    let prepared = render::prepare(&guided).unwrap();
    let paths: Vec<PathBuf> = (0..4)
        .map(|i| {
            let p = dir.path().join(format!("g{i}.ckpt"));
            render_shard(&prepared, &guided, Shard { index: i, count: 4 }, &p);
            p
        })
        .collect();
    let merged = shard::merge(&paths, false).unwrap();
    let reference_sets: Vec<&str> = sets.into_iter().chain(["render.spp=512"]).collect();
    let reference = render_config(&config_for(&cornell(), &reference_sets));
    assert_same_image_z(&merged.film, &reference, "4 guided shards vs unguided");
}
