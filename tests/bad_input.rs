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

/// CRC-32 (ISO 3309, as PNG chunks use), bitwise.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG that declares `w`×`h` 8-bit RGB pixels but holds none.
fn png_header(w: u32, h: u32) -> Vec<u8> {
    let mut png = vec![0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
    let mut chunk = b"IHDR".to_vec();
    chunk.extend_from_slice(&w.to_be_bytes());
    chunk.extend_from_slice(&h.to_be_bytes());
    chunk.extend_from_slice(&[8, 2, 0, 0, 0]);
    png.extend_from_slice(&13u32.to_be_bytes());
    png.extend_from_slice(&chunk);
    png.extend_from_slice(&crc32(&chunk).to_be_bytes());
    // An empty image-data chunk and the end: the header reads, the pixels do not.
    for name in [b"IDAT", b"IEND"] {
        png.extend_from_slice(&0u32.to_be_bytes());
        png.extend_from_slice(name);
        png.extend_from_slice(&crc32(name).to_be_bytes());
    }
    png
}

/// A texture too large to decode (12000² texels, over the 2²⁷ limit) is refused from its
/// header, before any decoding, with an error naming the image, its size and the material.
#[test]
fn huge_texture_is_refused_before_decoding() {
    let d = temp_dir();
    std::fs::write(d.path().join("huge.png"), png_header(12000, 12000)).unwrap();
    let mat = r#"{"name": "big", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}"#;
    let extra = r#", "textures": [{"source": 0}], "images": [{"uri": "huge.png"}]"#;
    let g = write(d.path(), "huge.gltf", &gltf_text(TRI, 4, Some(mat), extra));
    let out = d.path().join("o.exr");
    let (ok, err) = lodestar(&render_args(g.to_str().unwrap(), out.to_str().unwrap()));
    assert!(!ok);
    assert!(
        err.contains("huge.gltf")
            && err.contains("huge.png")
            && err.contains("12000×12000")
            && err.contains("big"),
        "{err}"
    );
    // A header of an ordinary size passes the check and then fails as the truncated file it
    // is, also with a clear error.
    std::fs::write(d.path().join("huge.png"), png_header(64, 64)).unwrap();
    let (ok, err) = lodestar(&render_args(g.to_str().unwrap(), out.to_str().unwrap()));
    assert!(
        !ok && err.contains("huge.png") && !err.contains("64×64"),
        "{err}"
    );
}

/// NaN and infinite NORMAL values are sanitised (the vertex falls back to the geometric
/// normal) with a warning naming the primitive and the attribute; the render is clean.
#[test]
fn nan_normals_are_replaced_with_a_warning() {
    let positions = TRI.iter().flatten().copied();
    let normals = [
        0.0f32,
        0.0,
        1.0,
        f32::NAN,
        0.0,
        1.0,
        0.0,
        f32::INFINITY,
        1.0,
    ];
    let bytes: Vec<u8> = positions
        .chain(normals)
        .flat_map(|f: f32| f.to_le_bytes())
        .collect();
    let text = format!(
        r#"{{"asset": {{"version": "2.0"}}, "scene": 0, "scenes": [{{"nodes": [0, 1]}}],
  "nodes": [{{"mesh": 0}}, {{"camera": 0, "translation": [0.3, 0.3, 2]}}],
  "cameras": [{{"type": "perspective", "perspective": {{"yfov": 0.8, "znear": 0.01}}}}],
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0, "NORMAL": 1}}, "material": 0}}]}}],
  "materials": [{{"emissiveFactor": [1, 1, 1]}}],
  "buffers": [{{"byteLength": 72, "uri": "data:application/octet-stream;base64,{}"}}],
  "bufferViews": [{{"buffer": 0, "byteLength": 36}}, {{"buffer": 0, "byteOffset": 36, "byteLength": 36}}],
  "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0,0,0], "max": [1,1,0]}},
                {{"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC3"}}]}}"#,
        b64(&bytes)
    );
    let d = temp_dir();
    let g = write(d.path(), "nan_normals.gltf", &text);
    let out = d.path().join("o.exr");
    let stats = d.path().join("s.json");
    let mut args = render_args(g.to_str().unwrap(), out.to_str().unwrap());
    args.retain(|a| *a != "-q");
    args.extend(["--stats", stats.to_str().unwrap()]);
    let (ok, err) = lodestar(&args);
    assert!(ok, "{err}");
    assert!(err.contains("2 NORMAL values are NaN or infinite"), "{err}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(s["invalid_samples"], 0, "{s}");
}
