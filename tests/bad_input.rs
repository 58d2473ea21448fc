//! Bad input gets a clear, one-paragraph error naming the file and what was wrong, a non-zero
//! exit code, and never a panic.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;

fn lodestar(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args(args)
        .output()
        .expect("run lodestar");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!stderr.contains("panicked"), "lodestar panicked: {stderr}");
    (out.status.success(), stderr)
}

fn b64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for i in 0..4 {
            if i <= c.len() {
                s.push(T[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// A one-triangle glTF with the given positions, primitive mode and optional material JSON.
fn gltf_text(positions: [[f32; 3]; 3], mode: u32, material: Option<&str>, extra: &str) -> String {
    let bytes: Vec<u8> = positions
        .iter()
        .flatten()
        .flat_map(|f| f.to_le_bytes())
        .collect();
    let (mat_ref, mats) = match material {
        Some(m) => (", \"material\": 0", format!(", \"materials\": [{m}]")),
        None => ("", String::new()),
    };
    format!(
        r#"{{"asset": {{"version": "2.0"}}, "scene": 0, "scenes": [{{"nodes": [0]}}],
  "nodes": [{{"mesh": 0}}],
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}, "mode": {mode}{mat_ref}}}]}}],
  "buffers": [{{"byteLength": 36, "uri": "data:application/octet-stream;base64,{}"}}],
  "bufferViews": [{{"buffer": 0, "byteLength": 36}}],
  "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0,0,0], "max": [1,1,0]}}]{mats}{extra}}}"#,
        b64(&bytes)
    )
}

const TRI: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

fn temp_dir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn render_args<'a>(scene: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "render", scene, "--spp", "1", "--width", "8", "--height", "8", "--out", out, "-q",
    ]
}

#[test]
fn a_valid_minimal_file_renders() {
    let d = temp_dir();
    let g = write(d.path(), "ok.gltf", &gltf_text(TRI, 4, None, ""));
    let out = d.path().join("ok.exr");
    let (ok, err) = lodestar(&render_args(g.to_str().unwrap(), out.to_str().unwrap()));
    assert!(ok, "{err}");
    assert!(out.exists() && d.path().join("ok.png").exists());
}

#[test]
fn missing_file() {
    let (ok, err) = lodestar(&["render", "/nonexistent/scene.gltf", "-q"]);
    assert!(!ok);
    assert!(
        err.contains("/nonexistent/scene.gltf") && err.contains("cannot read"),
        "{err}"
    );
    let (ok, err) = lodestar(&["render", "/nonexistent/scene.toml", "-q"]);
    assert!(!ok && err.contains("/nonexistent/scene.toml"), "{err}");
}

#[test]
fn malformed_json() {
    let d = temp_dir();
    let g = write(
        d.path(),
        "broken.gltf",
        "{\"asset\": {\"version\": \"2.0\"}, \"nodes\": [",
    );
    let out = d.path().join("o.exr");
    let (ok, err) = lodestar(&render_args(g.to_str().unwrap(), out.to_str().unwrap()));
    assert!(!ok);
    assert!(
        err.contains("broken.gltf") && err.contains("not a valid glTF"),
        "{err}"
    );
    assert!(!out.exists());
}

#[test]
fn nan_position() {
    let d = temp_dir();
    let mut p = TRI;
    p[1][1] = f32::NAN;
    let g = write(d.path(), "nan.gltf", &gltf_text(p, 4, None, ""));
    let out = d.path().join("o.exr");
    let (ok, err) = lodestar(&render_args(g.to_str().unwrap(), out.to_str().unwrap()));
    assert!(!ok);
    assert!(
        err.contains("nan.gltf") && err.contains("POSITION") && err.contains("non-finite"),
        "{err}"
    );
}

#[test]
fn non_triangle_primitives_are_skipped_with_a_warning() {
    let d = temp_dir();
    let g = write(d.path(), "lines.gltf", &gltf_text(TRI, 1, None, ""));
    let out = d.path().join("o.exr");
    let (ok, err) = lodestar(&render_args(g.to_str().unwrap(), out.to_str().unwrap()));
    assert!(ok, "{err}");
    assert!(
        err.contains("warning") && err.contains("not triangles") && err.contains("skipped"),
        "{err}"
    );
    let (ok, info) = {
        let o = Command::new(env!("CARGO_BIN_EXE_lodestar"))
            .args(["info", g.to_str().unwrap()])
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stdout).to_string(),
        )
    };
    assert!(ok && info.contains("1 primitives skipped"), "{info}");
}

#[test]
fn missing_texture() {
    let d = temp_dir();
    let mat = r#"{"name": "tex", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}"#;
    let extra = r#", "textures": [{"source": 0}], "images": [{"uri": "no_such_image.png"}]"#;
    let g = write(d.path(), "tex.gltf", &gltf_text(TRI, 4, Some(mat), extra));
    let out = d.path().join("o.exr");
    let (ok, err) = lodestar(&render_args(g.to_str().unwrap(), out.to_str().unwrap()));
    assert!(!ok);
    assert!(
        err.contains("tex.gltf")
            && err.contains("no_such_image.png")
            && err.contains("base colour"),
        "{err}"
    );
}

#[test]
fn unsupported_required_extension() {
    let d = temp_dir();
    let extra = r#", "extensionsUsed": ["KHR_draco_mesh_compression"], "extensionsRequired": ["KHR_draco_mesh_compression"]"#;
    let g = write(d.path(), "draco.gltf", &gltf_text(TRI, 4, None, extra));
    let out = d.path().join("o.exr");
    let (ok, err) = lodestar(&render_args(g.to_str().unwrap(), out.to_str().unwrap()));
    assert!(!ok);
    assert!(err.contains("KHR_draco_mesh_compression"), "{err}");
}

#[test]
fn unknown_toml_key() {
    let d = temp_dir();
    write(d.path(), "s.gltf", &gltf_text(TRI, 4, None, ""));
    let t = write(
        d.path(),
        "s.toml",
        "[scene]\nfile = \"s.gltf\"\n[render]\nspp = 4\nsamples = 9\n",
    );
    let (ok, err) = lodestar(&["render", t.to_str().unwrap(), "-q"]);
    assert!(!ok);
    assert!(err.contains("s.toml") && err.contains("samples"), "{err}");
    let good = write(d.path(), "good.toml", "[scene]\nfile = \"s.gltf\"\n");
    let (ok, err) = lodestar(&[
        "render",
        good.to_str().unwrap(),
        "--set",
        "render.bogus=1",
        "-q",
    ]);
    assert!(!ok && err.contains("bogus"), "{err}");
}

#[test]
fn unwritable_output_path() {
    let d = temp_dir();
    let g = write(d.path(), "ok.gltf", &gltf_text(TRI, 4, None, ""));
    let (ok, err) = lodestar(&render_args(
        g.to_str().unwrap(),
        "/nonexistent_dir/out.exr",
    ));
    assert!(!ok);
    assert!(
        err.contains("/nonexistent_dir/out.exr") && err.contains("cannot write"),
        "{err}"
    );
}

#[test]
fn shipped_scenes_load() {
    for s in ["cornell", "materials", "envmap", "textured", "punctual"] {
        let p = repo().join(format!("scenes/{s}.toml"));
        let o = Command::new(env!("CARGO_BIN_EXE_lodestar"))
            .args(["info", p.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{s}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let p = repo().join("scenes/textured.glb");
    let o = Command::new(env!("CARGO_BIN_EXE_lodestar"))
        .args(["info", p.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "glb: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("textures     4") || text.contains("textures     3"),
        "{text}"
    );
}
