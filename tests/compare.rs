//! `lodestar reference`, `compare` and `metrics` end to end, through the binary.
//!
//! The renders here are small (48×48 and 16×16 Cornell boxes; the shared scenes at 16 spp) and
//! run one at a time (a lock), so the equal-time runs are not timed against each other's load.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;

static HEAVY: Mutex<()> = Mutex::new(());

fn lodestar(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args(args)
        .current_dir(repo())
        .output()
        .expect("run lodestar")
}

fn ok(args: &[&str]) -> String {
    let out = lodestar(args);
    assert!(
        out.status.success(),
        "lodestar {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

fn fails(args: &[&str]) -> String {
    let out = lodestar(args);
    assert!(!out.status.success(), "lodestar {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).to_string()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// One CSV row.
struct Row {
    variant: String,
    seconds: f64,
    spp: u32,
    relmse: f64,
    is_final: bool,
}

fn parse_csv(text: &str) -> Vec<Row> {
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "variant,seconds,spp,relmse,relmse_trimmed,mse,mape,mean_ratio,bias,final"
    );
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 10, "{l}");
            for x in &f[3..9] {
                let v: f64 = x.parse().unwrap_or_else(|_| panic!("{x} in {l}"));
                assert!(v.is_finite(), "{l}");
            }
            Row {
                variant: f[0].to_string(),
                seconds: f[1].parse().unwrap(),
                spp: f[2].parse().unwrap(),
                relmse: f[3].parse().unwrap(),
                is_final: match f[9] {
                    "1" => true,
                    "0" => false,
                    x => panic!("final = {x}"),
                },
            }
        })
        .collect()
}

fn rows_of<'a>(rows: &'a [Row], v: &str) -> Vec<&'a Row> {
    rows.iter().filter(|r| r.variant == v).collect()
}

/// A small Cornell box reference and an equal-time comparison of bsdf, mis and (from a
/// variants file) nee: every file is written, the CSV parses, mis converges, and the report
/// names a light-sampling variant as faster than the plain path tracer — the Cornell box's
/// light is small, so BSDF sampling alone finds it rarely.
#[test]
fn compare_cornell_equal_time() {
    let _lock = HEAVY.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let reference = tmp.path().join("ref.exr");
    ok(&[
        "reference",
        "scenes/cornell.toml",
        "--spp",
        "1024",
        "--width",
        "48",
        "--height",
        "48",
        "--out",
        s(&reference),
        "-q",
    ]);
    let json = std::fs::read_to_string(tmp.path().join("ref.error.json")).unwrap();
    let est: serde_json::Value = serde_json::from_str(&json).unwrap();
    let est = est["estimated_rel_mse"].as_f64().unwrap();
    assert!(est > 0.0 && est < 0.01, "reference's own relMSE {est}");
    assert!(tmp.path().join("ref.png").exists());

    let variants = tmp.path().join("variants.toml");
    std::fs::write(
        &variants,
        "[[variant]]\nname = \"nee\"\nset = [\"integrator.kind=\\\"nee\\\"\"]\n",
    )
    .unwrap();
    let out = tmp.path().join("out");
    ok(&[
        "compare",
        "scenes/cornell.toml",
        "--reference",
        s(&reference),
        "--time",
        "1",
        "--out",
        s(&out),
        "--variants",
        s(&variants),
        "-q",
    ]);
    let names = ["bsdf", "mis", "nee"];
    let mut expect: Vec<String> = [
        "results.csv",
        "report.md",
        "reference.png",
        "error_vs_time.png",
        "error_vs_time.svg",
        "equal_time_relmse.png",
        "equal_time_relmse.svg",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for n in names {
        expect.extend([
            format!("{n}.exr"),
            format!("{n}.png"),
            format!("{n}_relmse.png"),
        ]);
    }
    for f in &expect {
        let p = out.join(f);
        assert!(p.exists(), "{f} missing");
        if f.ends_with(".png") {
            image::open(&p).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
        if f.ends_with(".svg") {
            assert!(std::fs::read_to_string(&p).unwrap().contains("<svg"));
        }
    }
    let (w, h, _) = lodestar::film::output::read_exr_rgb(&out.join("mis.exr")).unwrap();
    assert_eq!((w, h), (48, 48));

    let rows = parse_csv(&std::fs::read_to_string(out.join("results.csv")).unwrap());
    for n in names {
        let r = rows_of(&rows, n);
        assert!(r.len() >= 3, "{n}: {} snapshots", r.len());
        assert!(
            r.windows(2)
                .all(|p| p[1].seconds > p[0].seconds && p[1].spp > p[0].spp)
        );
        assert!(r.last().unwrap().is_final && r.iter().filter(|x| x.is_final).count() == 1);
        let t = r.last().unwrap().seconds;
        assert!(t > 0.5 && t < 1.3, "{n} ran {t} s of a 1 s budget");
    }
    // mis converges: every snapshot at most a little above the one before, and the last far
    // below the first.
    let mis = rows_of(&rows, "mis");
    for p in mis.windows(2) {
        assert!(
            p[1].relmse < 1.3 * p[0].relmse,
            "{} → {}",
            p[0].relmse,
            p[1].relmse
        );
    }
    let (first, last) = (mis[0].relmse, mis.last().unwrap().relmse);
    assert!(last < 0.2 * first, "mis relMSE {first} → {last}");
    // The final error agrees with `lodestar metrics` on the written EXR.
    let m: serde_json::Value = serde_json::from_str(&ok(&[
        "metrics",
        s(&out.join("mis.exr")),
        s(&reference),
        "--json",
    ]))
    .unwrap();
    let rel = m["relmse"].as_f64().unwrap();
    assert!((rel - last).abs() < 1e-5 * last, "{rel} vs {last}");

    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    let verdict = report
        .lines()
        .find(|l| l.starts_with("Fastest to the baseline's final relMSE"))
        .unwrap_or_else(|| panic!("no verdict in\n{report}"));
    assert!(
        (verdict.contains("**mis**") || verdict.contains("**nee**"))
            && verdict.contains("faster than bsdf"),
        "{verdict}"
    );
    for n in names {
        assert!(report.contains(&format!("![{n}]({n}.png)")), "{n} image");
        assert!(report.contains(&format!("({n}_relmse.png)")), "{n} map");
        assert!(report.contains(&format!("| {n} |")), "{n} row");
    }
    assert!(report.contains("(error_vs_time.png)") && report.contains("all pixels kept"));
    assert!(report.contains("its own estimated relMSE"));
}

/// `--equal spp` gives every variant the same samples; bad variants are refused before any
/// rendering.
#[test]
fn compare_equal_spp_and_bad_variants() {
    let _lock = HEAVY.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let reference = tmp.path().join("small.exr");
    let size = ["--width", "16", "--height", "16"];
    let mut args = vec!["reference", "scenes/cornell.toml", "--spp", "256"];
    args.extend(size);
    args.extend(["--out", s(&reference), "-q"]);
    ok(&args);
    let out = tmp.path().join("spp");
    ok(&[
        "compare",
        "scenes/cornell.toml",
        "--reference",
        s(&reference),
        "--equal",
        "spp",
        "--spp",
        "16",
        "--out",
        s(&out),
        "--variant",
        "shallow=integrator.max_depth=3,integrator.kind=nee",
        "-q",
    ]);
    let rows = parse_csv(&std::fs::read_to_string(out.join("results.csv")).unwrap());
    for n in ["bsdf", "mis", "shallow"] {
        let r = rows_of(&rows, n);
        assert_eq!(r.last().unwrap().spp, 16, "{n}");
        assert_eq!(r[0].spp, 1, "{n}: the first pass is snapshotted");
    }
    assert!(out.join("equal_spp_relmse.svg").exists());
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("equal samples, 16 spp per variant"));
    assert!(report.contains("`integrator.max_depth=3` `integrator.kind=nee`"));

    let base = [
        "compare",
        "scenes/cornell.toml",
        "--reference",
        s(&reference),
        "--time",
        "1",
        "--out",
    ];
    let bad = tmp.path().join("bad");
    let run_bad = |extra: &[&str]| {
        let mut a = base.to_vec();
        a.push(s(&bad));
        a.extend(extra);
        fails(&a)
    };
    assert!(run_bad(&["--variant", "mis=integrator.kind=nee"]).contains("twice"));
    assert!(run_bad(&["--variant", "x=render.spp=4"]).contains("budget"));
    assert!(run_bad(&["--variant", "x=integrator.kind=fast"]).contains("variant x"));
    assert!(run_bad(&["--variant", "x=render.width=20"]).contains("reference is 16×16"));
    assert!(run_bad(&["--equal", "spp"]).contains("--spp"));
    assert!(!bad.exists(), "nothing is written for a refused comparison");
    let e = fails(&["metrics", s(&reference), "scenes/sky.exr"]);
    assert!(e.contains("16×16"), "{e}");
}

/// `lodestar metrics` reads the shared Mitsuba 3 references, and lodestar's own reference
/// renders of those scenes (16 spp, depth 18, seed 0) agree with them within the documented
/// tolerance: mean luminance within 2%, and relMSE at most 1.5× Mitsuba's 256-spp figure
/// scaled to 16 spp (×16: relMSE of an unbiased render falls as 1/spp).
#[test]
fn metrics_agree_with_shared_references() {
    let _lock = HEAVY.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let spp = 16u32;
    for scene in [
        "cornell",
        "indirect_room",
        "many_lights",
        "furnace",
        "furnace_closed",
    ] {
        let dir: PathBuf = shared_scenes().join(scene);
        let ours = tmp.path().join(format!("{scene}.exr"));
        ok(&[
            "reference",
            s(&dir.join(format!("{scene}.gltf"))),
            "--spp",
            &spp.to_string(),
            "--width",
            "256",
            "--height",
            "256",
            "--set",
            "integrator.max_depth=18",
            "--out",
            s(&ours),
            "-q",
        ]);
        let shared = dir.join("reference.exr");
        let j: serde_json::Value =
            serde_json::from_str(&ok(&["metrics", s(&ours), s(&shared), "--json"])).unwrap();
        let ratio = j["mean_ratio"].as_f64().unwrap();
        let rel = j["relmse"].as_f64().unwrap();
        let limit = 1.5 * mitsuba_figure(scene) * (256.0 / spp as f64);
        eprintln!("{scene}: relMSE {rel:.5} (limit {limit:.5}), mean ratio {ratio:.5}");
        assert_eq!(
            (j["width"].as_u64(), j["height"].as_u64()),
            (Some(256), Some(256))
        );
        for k in ["mse", "mape", "bias", "relmse_trimmed"] {
            assert!(j[k].as_f64().is_some_and(f64::is_finite), "{k}");
        }
        assert!((ratio - 1.0).abs() < 0.02, "{scene}: mean ratio {ratio}");
        assert!(rel <= limit, "{scene}: relMSE {rel} > {limit}");
        if scene == "cornell" {
            // The older spelling still works and prints the same numbers.
            let line = ok(&["error", s(&ours), "--reference", s(&shared)]);
            assert_eq!(line, ok(&["metrics", s(&ours), s(&shared)]));
            assert!(line.starts_with("relMSE "), "{line}");
        }
    }
}
