//! What a hostile user tried (issue 17): special files and symlinks as outputs, resumes that
//! fail, renders that complete no pass, colliding outputs, absurd thread counts and sizes,
//! glTF buffers that point at devices, FIFOs or files outside the asset — each ends in a clear
//! error or a deliberate result, never in destroyed files, a hang or an abort.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What a run of the CLI gave: its exit code (None: killed by a signal) and stderr.
struct Run {
    code: Option<i32>,
    stderr: String,
}

impl Run {
    fn ok(&self) -> bool {
        self.code == Some(0)
    }
}

/// Runs lodestar with `args`, killing it (and failing the test) after `timeout`.
fn run_for(args: &[&str], timeout: Duration) -> Run {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run lodestar");
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut stderr = String::new();
            use std::io::Read;
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut stderr)
                .unwrap();
            assert!(!stderr.contains("panicked"), "lodestar panicked: {stderr}");
            return Run {
                code: status.code(),
                stderr,
            };
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            panic!("lodestar {args:?} still running after {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn run(args: &[&str]) -> Run {
    run_for(args, Duration::from_secs(120))
}

fn cornell() -> String {
    repo().join("scenes/cornell.toml").display().to_string()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A small render of the Cornell box to `out` with `extra` flags.
fn render_small(out: &Path, extra: &[&str]) -> Run {
    let c = cornell();
    let mut a = vec![
        "render",
        &c,
        "--width",
        "16",
        "--height",
        "16",
        "--spp",
        "2",
        "--out",
        s(out),
    ];
    a.extend_from_slice(extra);
    run(&a)
}

fn mkfifo(path: &Path) {
    let st = Command::new("mkfifo").arg(path).status().unwrap();
    assert!(st.success(), "mkfifo failed");
}

/// Item 1: an `--out` that is a FIFO (a special file, like /dev/null) is refused before
/// rendering and stays a FIFO; an `--out` that is a symlink is followed: the file it names
/// gets the image and the link stays a link.
#[test]
fn special_files_and_symlinks_as_outputs() {
    let d = tempfile::tempdir().unwrap();
    let fifo = d.path().join("pipe.exr");
    mkfifo(&fifo);
    let r = render_small(&fifo, &["-q"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("pipe.exr") && r.stderr.contains("not a regular file"));
    use std::os::unix::fs::FileTypeExt;
    let ft = std::fs::symlink_metadata(&fifo).unwrap().file_type();
    assert!(ft.is_fifo(), "the FIFO was replaced");
    assert!(!d.path().join("pipe.png").exists());

    let real = d.path().join("real.exr");
    std::fs::write(&real, b"old").unwrap();
    let link = d.path().join("link.exr");
    std::os::unix::fs::symlink("real.exr", &link).unwrap();
    let r = render_small(&link, &["-q", "--set", "output.png=false"]);
    assert!(r.ok(), "{}", r.stderr);
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert!(
        std::fs::read(&real).unwrap().len() > 100,
        "the link's target got the EXR"
    );
    assert_eq!(exr_bits(&link).len(), 16 * 16 * 3);
}

/// Item 2: a resume that fails its size check leaves the existing output alone and writes
/// nothing.
#[test]
fn a_failed_resume_keeps_the_existing_output() {
    let d = tempfile::tempdir().unwrap();
    let ck = d.path().join("c.ckpt");
    let keep = d.path().join("keep.exr");
    let r = render_small(&keep, &["-q", "--checkpoint", s(&ck)]);
    assert!(r.ok(), "{}", r.stderr);
    let before = std::fs::read(&keep).unwrap();
    let png_before = std::fs::read(keep.with_extension("png")).unwrap();
    let r = run(&[
        "render",
        "--resume",
        s(&ck),
        "--width",
        "32",
        "--spp",
        "4",
        "--out",
        s(&keep),
        "-q",
    ]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("16×16") && r.stderr.contains("nothing was written"));
    assert_eq!(
        std::fs::read(&keep).unwrap(),
        before,
        "keep.exr was overwritten"
    );
    assert_eq!(
        std::fs::read(keep.with_extension("png")).unwrap(),
        png_before
    );
}

/// Item 3: a render in which nothing finished — here a time budget (1 ns) that is over
/// before the first row starts — is an error (exit 1) that writes nothing, not a black 0-spp
/// image over a good file with exit 0, and keeps an existing checkpoint. (A budget that lets
/// any row finish writes it: `a_time_budget_shorter_than_a_pass_writes_what_it_has`.)
#[test]
fn a_render_that_completes_no_pass_writes_nothing() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("good.exr");
    let ck = d.path().join("good.ckpt");
    std::fs::write(&out, b"a good image").unwrap();
    std::fs::write(&ck, b"a good checkpoint").unwrap();
    let c = cornell();
    let r = run(&[
        "render",
        &c,
        "--width",
        "1024",
        "--height",
        "1024",
        "--time",
        "1e-9",
        "--out",
        s(&out),
        "--checkpoint",
        s(&ck),
        "-q",
    ]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("before any row of the first pass")
            && r.stderr.contains("nothing was written"),
        "{}",
        r.stderr
    );
    assert_eq!(std::fs::read(&out).unwrap(), b"a good image");
    assert_eq!(std::fs::read(&ck).unwrap(), b"a good checkpoint");
    assert!(!d.path().join("good.png").exists());
}

/// Item 3, second half: a time budget far shorter than one pass (a 1024² first pass on one
/// thread takes seconds; the budget is 50 ms) still gives an image. The deadline cuts the pass
/// and its finished rows are kept: exit 0, the image, spp map and stats written, and the
/// pixels without a sample counted (stats) and warned about. Before, this exited 1 with
/// "nothing was written".
#[test]
fn a_time_budget_shorter_than_a_pass_writes_what_it_has() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("cut.exr");
    let stats = d.path().join("cut.json");
    let map = d.path().join("cut_spp.png");
    let c = cornell();
    let r = run(&[
        "render",
        &c,
        "--width",
        "1024",
        "--height",
        "1024",
        "--threads",
        "1",
        "--time",
        "0.05",
        "--out",
        s(&out),
        "--stats",
        s(&stats),
        "--spp-map",
        s(&map),
        "-q",
    ]);
    assert!(r.ok(), "{}", r.stderr);
    assert!(out.exists() && map.exists() && out.with_extension("png").exists());
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&stats).unwrap()).unwrap();
    let rows = j["partial_pass_rows"].as_u64().unwrap();
    let samples = j["samples"].as_u64().unwrap();
    let empty = j["pixels_without_samples"].as_u64().unwrap();
    assert!(rows > 0 && rows < 1024, "{j}");
    // Every finished row of the 1-spp first pass has its 1024 samples; the others none.
    assert_eq!(samples, rows * 1024, "{j}");
    assert_eq!(empty, (1024 - rows) * 1024, "{j}");
    assert_eq!(
        (j["spp"].as_u64(), j["passes"].as_u64()),
        (Some(0), Some(0))
    );
    assert_eq!(j["stop_reason"], "time budget reached");
    assert!(
        r.stderr.contains(&format!("{empty} of 1048576 pixels"))
            && r.stderr.contains("have no sample"),
        "{}",
        r.stderr
    );
}

/// A time-budgeted render takes the rows of a pass that may not fit (its first, whose cost is
/// not known yet) in a spread order; the image is the same: with a sample budget reached long
/// before the time budget, it is byte-identical to the untimed render's.
#[test]
fn the_spread_row_order_leaves_the_image_unchanged() {
    let d = tempfile::tempdir().unwrap();
    let timed = d.path().join("timed.exr");
    let untimed = d.path().join("untimed.exr");
    let r = render_small(&timed, &["-q", "--time", "600"]);
    assert!(r.ok(), "{}", r.stderr);
    let r = render_small(&untimed, &["-q"]);
    assert!(r.ok(), "{}", r.stderr);
    assert_eq!(
        std::fs::read(&timed).unwrap(),
        std::fs::read(&untimed).unwrap()
    );
}

/// Item 4: outputs that name the same file are refused before rendering: `--out x.png` (the
/// preview would overwrite the EXR), `--stats` or `--checkpoint` equal to `--out`, even
/// spelled differently.
#[test]
fn colliding_outputs_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let png = d.path().join("x.png");
    let r = render_small(&png, &["-q"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("same file"), "{}", r.stderr);
    assert!(!png.exists());
    let exr = d.path().join("x.exr");
    let other_spelling = d.path().join(".").join("x.exr");
    for flag in ["--stats", "--checkpoint", "--spp-map"] {
        let r = render_small(&exr, &["-q", flag, s(&other_spelling)]);
        assert_eq!(r.code, Some(1), "{flag}: {}", r.stderr);
        assert!(
            r.stderr.contains("same file") && r.stderr.contains(flag),
            "{flag}: {}",
            r.stderr
        );
        assert!(!exr.exists());
    }
    let r = render_small(
        &exr,
        &[
            "-q",
            "--stats",
            s(&d.path().join("s.json")),
            "--checkpoint",
            s(&d.path().join("s.json")),
        ],
    );
    assert_eq!(r.code, Some(1), "{}", r.stderr);
}

/// Item 5: an absurd thread count is capped with a warning (it spawned over 5000 threads and
/// ignored SIGINT for 13 minutes), and SIGINT stops the render promptly, writing what was done.
#[test]
fn huge_thread_counts_are_capped_and_interruptible() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("t.exr");
    let c = cornell();
    let mut child = Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args([
            "render",
            &c,
            "--threads",
            "100000",
            "--width",
            "64",
            "--height",
            "64",
            "--spp",
            "1000000",
            "--out",
            s(&out),
        ])
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("still running 30 s after SIGINT");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stderr = String::new();
    use std::io::Read;
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    assert!(stderr.contains("capped to"), "{stderr}");
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert!(out.exists(), "the passes done before SIGINT were written");
}

/// Overwrites the data window of a small EXR's header so that it claims `size`² pixels.
fn exr_claiming(dir: &Path, size: i32) -> PathBuf {
    let path = dir.join(format!("claims_{size}.exr"));
    let mut film = lodestar::film::Film::new(4, 4);
    for p in &mut film.pixels {
        p.add(glam::Vec3::ONE, glam::Vec3::ONE, glam::Vec3::Z, 1.0);
    }
    lodestar::film::output::write_exr(
        &film,
        &[],
        lodestar::film::adaptive::ErrorEstimator::Variance,
        &path,
    )
    .unwrap();
    let mut bytes = std::fs::read(&path).unwrap();
    for name in [&b"dataWindow\0box2i\0"[..], &b"displayWindow\0box2i\0"[..]] {
        let at = bytes
            .windows(name.len())
            .position(|w| w == name)
            .expect("window attribute")
            + name.len()
            + 4;
        bytes[at + 8..at + 12].copy_from_slice(&(size - 1).to_le_bytes());
        bytes[at + 12..at + 16].copy_from_slice(&(size - 1).to_le_bytes());
    }
    std::fs::write(&path, bytes).unwrap();
    path
}

/// Item 6: sizes that do not fit in memory are errors, not allocation aborts (exit 134): a
/// 32768² render (137 GB of film), and `metrics` inputs or an environment map whose EXR
/// header claims 200000² pixels (checked from the header before decoding).
#[test]
fn absurd_sizes_are_errors_not_aborts() {
    let d = tempfile::tempdir().unwrap();
    let c = cornell();
    let out = d.path().join("big.exr");
    let r = run(&[
        "render",
        &c,
        "--width",
        "32768",
        "--height",
        "32768",
        "--out",
        s(&out),
        "-q",
    ]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("GB of memory"), "{}", r.stderr);
    let huge = exr_claiming(d.path(), 200_000);
    let small = exr_claiming(d.path(), 4);
    let r = run(&["metrics", s(&huge), s(&small)]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("claims_200000.exr") && r.stderr.contains("200000×200000"),
        "{}",
        r.stderr
    );
    let r = run(&[
        "render",
        &c,
        "--width",
        "8",
        "--height",
        "8",
        "--spp",
        "1",
        "--set",
        &format!("environment.map={:?}", huge.display().to_string()),
        "--out",
        s(&out),
        "-q",
    ]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("200000×200000"), "{}", r.stderr);
}

/// A one-triangle glTF whose buffer is the URI `uri` (36 bytes of positions).
fn gltf_with_buffer(uri: &str) -> String {
    format!(
        r#"{{"asset": {{"version": "2.0"}}, "scene": 0, "scenes": [{{"nodes": [0]}}],
  "nodes": [{{"mesh": 0}}],
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}}}]}}],
  "buffers": [{{"byteLength": 36, "uri": {uri:?}}}],
  "bufferViews": [{{"buffer": 0, "byteLength": 36}}],
  "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0,0,0], "max": [1,1,0]}}]}}"#
    )
}

fn triangle_bytes() -> Vec<u8> {
    [0f32, 0., 0., 1., 0., 0., 0., 1., 0.]
        .iter()
        .flat_map(|f| f.to_le_bytes())
        .collect()
}

/// Item 7: buffer URIs are read only from regular files inside the asset's folder and never
/// past their byteLength: a FIFO does not hang, `/dev/zero` does not eat memory, absolute
/// paths, `..` and a symlink out of the folder are refused unless
/// `scene.allow_external_paths`; a buffer file longer than byteLength is read only to it.
#[test]
fn buffer_uris_are_bounded_and_stay_in_the_folder() {
    let outside = tempfile::tempdir().unwrap();
    let secret = outside.path().join("secret.bin");
    std::fs::write(&secret, triangle_bytes()).unwrap();
    let d = tempfile::tempdir().unwrap();
    let asset = d.path().join("asset");
    std::fs::create_dir(&asset).unwrap();
    mkfifo(&asset.join("pipe.bin"));
    std::os::unix::fs::symlink(&secret, asset.join("link.bin")).unwrap();
    let mut long = triangle_bytes();
    long.resize(1 << 20, 7);
    std::fs::write(asset.join("long.bin"), &long).unwrap();
    let out = d.path().join("o.exr");
    let render = |uri: &str, extra: &[&str]| {
        let g = asset.join("t.gltf");
        std::fs::write(&g, gltf_with_buffer(uri)).unwrap();
        let mut a = vec![
            "render",
            s(&g),
            "--width",
            "4",
            "--height",
            "4",
            "--spp",
            "1",
            "--out",
            s(&out),
            "-q",
        ];
        a.extend_from_slice(extra);
        run_for(&a, Duration::from_secs(60))
    };
    for (uri, says) in [
        ("pipe.bin", "not a regular file"),
        ("/dev/zero", "not a regular file"),
        (secret.to_str().unwrap(), "outside the glTF's folder"),
        ("../../secret.bin", "No such file"),
        ("link.bin", "outside the glTF's folder"),
    ] {
        let r = render(uri, &[]);
        assert_eq!(r.code, Some(1), "{uri}: {}", r.stderr);
        assert!(r.stderr.contains(says), "{uri}: {}", r.stderr);
    }
    let rel = format!(
        "../{}/secret.bin",
        outside.path().file_name().unwrap().to_str().unwrap()
    );
    std::fs::rename(&secret, d.path().join("secret.bin")).unwrap();
    let r = render("../secret.bin", &[]);
    assert!(
        r.stderr.contains("outside the glTF's folder"),
        "{}",
        r.stderr
    );
    let _ = rel;
    let r = render(
        "../secret.bin",
        &["--set", "scene.allow_external_paths=true"],
    );
    assert!(r.ok(), "{}", r.stderr);
    let r = render("long.bin", &[]);
    assert!(r.ok(), "{}", r.stderr);
}

/// Item 8: output paths are checked before rendering: `--out` naming a directory,
/// `--stats`/`--spp-map`/`--checkpoint` into a missing folder, a duplicate AOV — each fails
/// at once, before any pass (the summary line never appears).
#[test]
fn every_output_is_checked_before_rendering() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("o.exr");
    let dir = d.path().join("adir");
    std::fs::create_dir(&dir).unwrap();
    let r = render_small(&dir, &["-q"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("is a directory"), "{}", r.stderr);
    let missing = d.path().join("missing/x");
    for flag in ["--stats", "--spp-map", "--checkpoint"] {
        let r = render_small(&out, &["-q", flag, s(&missing)]);
        assert_eq!(r.code, Some(1), "{flag}: {}", r.stderr);
        assert!(
            r.stderr.contains(flag) && r.stderr.contains("missing/x"),
            "{flag}: {}",
            r.stderr
        );
        assert!(
            !r.stderr.contains("Msamples/s") && !out.exists(),
            "{flag}: rendered first"
        );
    }
    let r = render_small(
        &out,
        &["-q", "--set", r#"output.aovs=["spp","depth","spp"]"#],
    );
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("\"spp\" twice"), "{}", r.stderr);
    assert!(!out.exists());
}

/// Item 11: `render OTHER --resume CK` with OTHER a different scene is refused; the
/// checkpoint's own scene is accepted.
#[test]
fn a_resume_refuses_another_scene() {
    let d = tempfile::tempdir().unwrap();
    let ck = d.path().join("c.ckpt");
    let r = render_small(&d.path().join("a.exr"), &["-q", "--checkpoint", s(&ck)]);
    assert!(r.ok(), "{}", r.stderr);
    let other = repo().join("scenes/materials.toml");
    let out = d.path().join("b.exr");
    let r = run(&[
        "render",
        s(&other),
        "--resume",
        s(&ck),
        "--spp",
        "4",
        "--out",
        s(&out),
        "-q",
    ]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("materials.gltf") && r.stderr.contains("cornell.gltf"),
        "{}",
        r.stderr
    );
    assert!(!out.exists());
    let c = cornell();
    let r = run(&[
        "render",
        &c,
        "--resume",
        s(&ck),
        "--spp",
        "4",
        "--out",
        s(&out),
        "-q",
    ]);
    assert!(r.ok(), "{}", r.stderr);
}

/// A one-triangle glTF (embedded buffer) with `material` JSON and `accessor_count`.
fn gltf_material(material: &str, accessor_count: u64) -> String {
    let b64 = {
        const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let bytes = triangle_bytes();
        let mut out = String::new();
        for c in bytes.chunks(3) {
            let n = (c[0] as u32) << 16
                | (*c.get(1).unwrap_or(&0) as u32) << 8
                | *c.get(2).unwrap_or(&0) as u32;
            for i in 0..4 {
                out.push(if i <= c.len() {
                    T[(n >> (18 - 6 * i) & 63) as usize] as char
                } else {
                    '='
                });
            }
        }
        out
    };
    format!(
        r#"{{"asset": {{"version": "2.0"}}, "scene": 0, "scenes": [{{"nodes": [0]}}],
  "nodes": [{{"mesh": 0}}],
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}, "material": 0}}]}}],
  "materials": [{material}],
  "buffers": [{{"byteLength": 36, "uri": "data:application/octet-stream;base64,{b64}"}}],
  "bufferViews": [{{"buffer": 0, "byteLength": 36}}],
  "accessors": [{{"bufferView": 0, "componentType": 5126, "count": {accessor_count}, "type": "VEC3", "min": [0,0,0], "max": [1,1,0]}}]}}"#
    )
}

/// Item 12: negative roughness or metallic factors are errors naming the material and
/// field (they were clamped silently); an emissive factor so large the light's power
/// overflows is an error (the light vanished: "0 emissive triangles"); an accessor whose count
/// runs past its buffer view says so (it was reported as "no POSITION attribute").
#[test]
fn bad_material_factors_and_accessor_counts_are_named() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("o.exr");
    let load = |material: &str, count: u64| {
        let g = d.path().join("m.gltf");
        std::fs::write(&g, gltf_material(material, count)).unwrap();
        run(&["info", s(&g)])
    };
    let _ = &out;
    for (m, field) in [
        (
            r#"{"name": "rough", "pbrMetallicRoughness": {"roughnessFactor": -0.5}}"#,
            "roughnessFactor",
        ),
        (
            r#"{"name": "metal", "pbrMetallicRoughness": {"metallicFactor": -1}}"#,
            "metallicFactor",
        ),
        (
            r#"{"name": "hot", "emissiveFactor": [1e38, 1e38, 1e38]}"#,
            "emissiveFactor",
        ),
    ] {
        let r = load(m, 3);
        assert_eq!(r.code, Some(1), "{m}: {}", r.stderr);
        assert!(r.stderr.contains(field), "{m}: {}", r.stderr);
    }
    let r = load(r#"{"name": "ok", "emissiveFactor": [1e6, 1e6, 1e6]}"#, 3);
    assert!(r.ok(), "{}", r.stderr);
    let r = load(r#"{"name": "ok"}"#, 1 << 40);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("count 1099511627776") && !r.stderr.contains("no POSITION"),
        "{}",
        r.stderr
    );
}

/// Item 13: `--checkpoint-every` must be a finite number ≥ 0, and needs `--checkpoint`.
#[test]
fn checkpoint_every_is_checked() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("o.exr");
    let ck = d.path().join("c.ckpt");
    for v in ["-1", "nan", "inf"] {
        let every = format!("--checkpoint-every={v}");
        let r = render_small(&out, &["-q", "--checkpoint", s(&ck), &every]);
        assert_eq!(r.code, Some(1), "{v}: {}", r.stderr);
        assert!(r.stderr.contains("--checkpoint-every"), "{v}: {}", r.stderr);
    }
    let r = render_small(&out, &["-q", "--checkpoint-every", "5"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("needs --checkpoint"), "{}", r.stderr);
    assert!(!out.exists());
    let r = render_small(
        &out,
        &["-q", "--checkpoint", s(&ck), "--checkpoint-every", "5"],
    );
    assert!(r.ok(), "{}", r.stderr);
}

/// Newcomer friction: with stderr not a terminal, progress is a line per pass (there was no
/// output at all); `-q` silences it.
#[test]
fn progress_is_logged_per_pass_off_a_terminal() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("p.exr");
    let r = render_small(&out, &[]);
    assert!(r.ok(), "{}", r.stderr);
    let lines: Vec<&str> = r
        .stderr
        .lines()
        .filter(|l| l.starts_with("pass "))
        .collect();
    assert!(!lines.is_empty(), "{}", r.stderr);
    assert!(lines.last().unwrap().contains("2 spp of 2"), "{}", r.stderr);
    let r = render_small(&out, &["-q"]);
    assert!(!r.stderr.contains("pass 1:"), "{}", r.stderr);
}

/// Newcomer friction: the largest seed TOML can hold is accepted; a larger one is a usage
/// error naming the range (exit 2); errors of ordinary flags name the flag, not `--set`.
#[test]
fn flags_report_their_own_errors() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("s.exr");
    let r = render_small(&out, &["-q", "--seed", "9223372036854775807"]);
    assert!(r.ok(), "{}", r.stderr);
    let r = render_small(&out, &["-q", "--seed", "18446744073709551615"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("9223372036854775807") && !r.stderr.contains("--set"),
        "{}",
        r.stderr
    );
    let r = render_small(&out, &["-q", "--integrator", "fast"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("--integrator fast") && !r.stderr.contains("--set"),
        "{}",
        r.stderr
    );
}

fn stats_of(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Newcomer friction: the stats JSON's `mean_spp` is the summary line's spp (an adaptive
/// render's `spp` is the fewest any pixel has, and the summary says so); after `--resume`
/// samples/s counts this run's samples only (it was inflated up to 7079 M/s).
#[test]
fn stats_agree_with_the_summary_and_resume_rates_are_honest() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("a.exr");
    let stats = d.path().join("a.json");
    let c = cornell();
    let r = run(&[
        "render",
        &c,
        "--width",
        "24",
        "--height",
        "24",
        "--spp",
        "64",
        "--adaptive",
        "on",
        "--threshold",
        "0.05",
        "--set",
        "adaptive.min_spp=16",
        "--out",
        s(&out),
        "--stats",
        s(&stats),
        "-q",
    ]);
    assert!(r.ok(), "{}", r.stderr);
    let j = stats_of(&stats);
    let mean = j["mean_spp"].as_f64().unwrap();
    assert!((mean * 576.0 - j["samples"].as_f64().unwrap()).abs() < 1e-6);
    assert!(r.stderr.contains(&format!("{mean:.1} spp")), "{}", r.stderr);
    let min = j["spp"].as_u64().unwrap();
    if (mean - min as f64).abs() > 0.05 {
        assert!(
            r.stderr.contains(&format!("at least {min} in every pixel")),
            "{}",
            r.stderr
        );
    }

    let ck = d.path().join("c.ckpt");
    let r = render_small(&out, &["-q", "--checkpoint", s(&ck)]);
    assert!(r.ok(), "{}", r.stderr);
    let r = run(&[
        "render",
        "--resume",
        s(&ck),
        "--spp",
        "6",
        "--out",
        s(&out),
        "--stats",
        s(&stats),
        "-q",
    ]);
    assert!(r.ok(), "{}", r.stderr);
    let j = stats_of(&stats);
    let new = j["samples"].as_f64().unwrap() - 2.0 * 256.0;
    let rate = j["samples_per_second"].as_f64().unwrap() * j["render_seconds"].as_f64().unwrap();
    assert!(
        (rate / new - 1.0).abs() < 1e-6,
        "samples/s × seconds = {rate}, this run's samples {new}"
    );
}

/// Newcomer friction: `compare --help` offers no `--width`/`--height` (renders take the
/// reference's resolution, so they always failed), and `render --help` explains them.
#[test]
fn help_offers_only_flags_that_work() {
    let out = Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args(["compare", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(
        help.contains("--reference") && !help.contains("--width") && !help.contains("--height")
    );
    let out = Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args(["render", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    for flag in ["--width <WIDTH>", "--height <HEIGHT>", "--seed <SEED>"] {
        let line = help.lines().find(|l| l.contains(flag)).unwrap_or_default();
        let next = help
            .lines()
            .skip_while(|l| !l.contains(flag))
            .nth(1)
            .unwrap_or_default();
        assert!(
            line.trim().len() > flag.len()
                || next.trim().len() > 3 && !next.trim().starts_with('-'),
            "{flag} has no help text:\n{help}"
        );
    }
}

/// Beside item 7: an image URI that names a FIFO or a device is an error at once (the
/// decoder blocked on a FIFO forever).
#[test]
fn image_uris_must_be_regular_files() {
    let d = tempfile::tempdir().unwrap();
    mkfifo(&d.path().join("pipe.png"));
    let out = d.path().join("o.exr");
    for uri in ["pipe.png", "/dev/zero"] {
        let g = d.path().join("t.gltf");
        let text = gltf_material(
            r#"{"name": "tex", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}"#,
            3,
        );
        let text = text.trim_end().trim_end_matches('}').to_string()
            + &format!(r#", "textures": [{{"source": 0}}], "images": [{{"uri": {uri:?}}}]}}"#);
        std::fs::write(&g, text).unwrap();
        let r = run_for(
            &[
                "render",
                s(&g),
                "--width",
                "4",
                "--height",
                "4",
                "--spp",
                "1",
                "--out",
                s(&out),
                "-q",
            ],
            Duration::from_secs(60),
        );
        assert_eq!(r.code, Some(1), "{uri}: {}", r.stderr);
        assert!(
            r.stderr.contains("not a regular file") && r.stderr.contains("base colour"),
            "{uri}: {}",
            r.stderr
        );
    }
}

/// Item 10, end to end: an adaptive render stopped by SIGINT while an adaptive pass runs and
/// resumed to the same spp is bit-identical to an uninterrupted one. The signal is sent as
/// soon as the per-pass log (stderr is not a terminal) shows a completed adaptive pass, so it
/// lands in the adaptive phase whatever the machine's speed. (The planner's unit test pins the
/// cause; `adaptive_resume_after_sigint_is_bit_identical_long` is the original, slower form.)
#[test]
fn adaptive_resume_after_sigint_is_bit_identical() {
    adaptive_resume_after_sigint(24, 16, 2000, 64, None);
}

/// The long form of the test above (40×30 at 3000 spp, SIGINT after a fixed 0.8 s): took
/// 285 s on a loaded 2-core machine, and timed out there. `cargo test --profile release-tests -- --ignored`.
#[test]
#[ignore = "long: 40×30 at 3000 spp rendered about three times; the fast form runs in the suite"]
fn adaptive_resume_after_sigint_is_bit_identical_long() {
    adaptive_resume_after_sigint(40, 30, 3000, 4, Some(Duration::from_millis(800)));
}

/// Renders `w`×`h` adaptively to `spp` (`step` samples per active pixel and pass: large, the
/// passes are long and the signal lands inside one) with a checkpoint, sends SIGINT (after
/// `delay`, or once an adaptive pass completed), resumes, and compares with an uninterrupted
/// render.
fn adaptive_resume_after_sigint(w: u32, h: u32, spp: u32, step: u32, delay: Option<Duration>) {
    use std::io::BufRead;
    let d = tempfile::tempdir().unwrap();
    let c = cornell();
    let (full, part, resumed) = (
        d.path().join("full.exr"),
        d.path().join("part.exr"),
        d.path().join("resumed.exr"),
    );
    let ck = d.path().join("a.ckpt");
    let spp = spp.to_string();
    let args = |out: &Path| {
        vec![
            "render".to_string(),
            c.clone(),
            "--width".into(),
            w.to_string(),
            "--height".into(),
            h.to_string(),
            "--spp".into(),
            spp.clone(),
            "--adaptive".into(),
            "on".into(),
            "--threshold".into(),
            "0".into(),
            "--set".into(),
            "adaptive.min_spp=4".into(),
            "--set".into(),
            format!("adaptive.step={step}"),
            "--out".into(),
            out.display().to_string(),
        ]
    };
    let bin = env!("CARGO_BIN_EXE_lodestar");
    let mut a = args(&part);
    a.extend(["--checkpoint".into(), ck.display().to_string()]);
    if delay.is_some() {
        a.push("-q".into());
    }
    let mut child = Command::new(bin)
        .args(&a)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let mut lines = std::io::BufReader::new(stderr).lines();
    match delay {
        Some(t) => std::thread::sleep(t),
        // The log line of a completed adaptive pass ("… of pixels converged …").
        None => {
            for line in lines.by_ref() {
                if line.unwrap().contains("of pixels converged") {
                    break;
                }
            }
        }
    }
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    // Drain the log so the child never blocks on a full pipe.
    let drain = std::thread::spawn(move || lines.count());
    let start = Instant::now();
    let st = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if start.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("the render was still running 120 s after SIGINT");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    drain.join().unwrap();
    if st.success() {
        eprintln!("the render finished before SIGINT; nothing to resume on this machine");
        return;
    }
    let mut r = vec![
        "render",
        "--resume",
        s(&ck),
        "--spp",
        &spp,
        "--out",
        s(&resumed),
    ];
    r.push("-q");
    let r = run(&r);
    assert!(r.ok(), "{}", r.stderr);
    let mut f = args(&full);
    f.push("-q".into());
    let r = run(&f.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(r.ok(), "{}", r.stderr);
    let (f, g) = (exr_bits(&full), exr_bits(&resumed));
    assert_eq!(f.len(), (w * h * 3) as usize);
    let differing = f.iter().zip(&g).filter(|(a, b)| a != b).count();
    assert_eq!(
        differing, 0,
        "{differing} values of the resumed render differ"
    );
}

/// Item 5, for the other commands that render: `reference` (and `compare`, through the same
/// function) say when `--threads` is capped, as `render` does.
#[test]
fn reference_warns_when_threads_are_capped() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ref.exr");
    let r = run(&[
        "reference",
        &cornell(),
        "--spp",
        "1",
        "--width",
        "8",
        "--height",
        "8",
        "--threads",
        "100000",
        "-q",
        "--out",
        s(&out),
    ]);
    assert!(r.ok(), "{}", r.stderr);
    assert!(r.stderr.contains("capped to"), "{}", r.stderr);
    assert!(out.exists());
}

/// A render's first pass renders in place, into the blank film (no back buffer); an interrupt
/// during it must still drop the whole pass, as one into the back buffer is dropped: the film
/// holds no sample of it, not the rows that had finished. (An interrupt after a later pass
/// boundary leaves whole passes: every pixel has as many samples as every other.)
#[test]
fn an_interrupt_during_the_first_pass_drops_it_whole() {
    let config = config_for(
        &repo().join("scenes/cornell.gltf"),
        &[
            "render.width=512",
            "render.height=512",
            "render.threads=2",
            "render.spp=64",
            "integrator.max_depth=18",
        ],
    );
    let prepared = lodestar::render::prepare(&config).unwrap();
    let mut first_pass_interrupts = 0;
    for delay_ms in [20u64, 60] {
        let cancel = lodestar::render::CancelToken::new();
        let token = cancel.clone();
        let stopper = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(delay_ms));
            token.cancel();
        });
        let r = lodestar::render::render(
            &prepared,
            &config,
            lodestar::render::RenderControl {
                cancel,
                ..lodestar::render::RenderControl::quiet()
            },
        );
        stopper.join().unwrap();
        assert!(
            r.stats.interrupted,
            "{delay_ms} ms: {:?}",
            r.stats.stop_reason
        );
        let counts: Vec<u32> = r.film.pixels.iter().map(|p| p.count).collect();
        let first = counts[0];
        assert!(
            counts.iter().all(|&c| c == first),
            "{delay_ms} ms: pixels with {} to {} samples",
            counts.iter().min().unwrap(),
            counts.iter().max().unwrap()
        );
        assert_eq!(r.stats.samples, first as u64 * 512 * 512);
        assert_eq!(r.film.total_samples(), r.stats.samples);
        if r.stats.passes == 0 {
            first_pass_interrupts += 1;
            assert_eq!(r.stats.samples, 0);
            assert_eq!(r.stats.pixels_without_samples, 512 * 512);
        }
    }
    // A 512² first pass of the Cornell box takes far longer than 20 ms.
    assert!(
        first_pass_interrupts > 0,
        "no interrupt fell in the first pass"
    );
}
