//! glTF as artists export it (issue 16): texture transforms, strips and fans, alpha blending,
//! thin-walled and volumetric transmission, orthographic and user cameras, quantised
//! attributes and the warning about ignored extensions. Every test writes a small glTF of its
//! own and asserts on what lodestar renders (or loads) from it.

mod common;
use common::*;
use glam::Vec3;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// Collects a glTF's binary buffer, buffer views and accessors.
#[derive(Default)]
struct Buffers {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Buffers {
    /// Appends `bytes` as a buffer view (4-byte aligned) and returns its index.
    fn view(&mut self, bytes: &[u8], stride: Option<usize>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut v = json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(s) = stride {
            v["byteStride"] = json!(s);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    fn accessor(&mut self, a: Value) -> usize {
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    /// A float accessor of `kind` ("VEC2", "VEC3") with min/max.
    fn floats(&mut self, data: &[f32], kind: &str) -> usize {
        let n = if kind == "VEC2" { 2 } else { 3 };
        let bytes: Vec<u8> = data.iter().flat_map(|f| f.to_le_bytes()).collect();
        let view = self.view(&bytes, None);
        let (mut lo, mut hi) = (vec![f32::INFINITY; n], vec![f32::NEG_INFINITY; n]);
        for c in data.chunks(n) {
            for k in 0..n {
                lo[k] = lo[k].min(c[k]);
                hi[k] = hi[k].max(c[k]);
            }
        }
        self.accessor(json!({"bufferView": view, "componentType": 5126,
            "count": data.len() / n, "type": kind, "min": lo, "max": hi}))
    }

    fn indices(&mut self, idx: &[u16]) -> usize {
        let bytes: Vec<u8> = idx.iter().flat_map(|i| i.to_le_bytes()).collect();
        let view = self.view(&bytes, None);
        self.accessor(json!({"bufferView": view, "componentType": 5123,
            "count": idx.len(), "type": "SCALAR"}))
    }
}

/// Writes `doc` (its "buffers", "bufferViews" and "accessors" from `b`) as `name` in `dir`.
fn write(dir: &Path, name: &str, mut doc: Value, b: Buffers) -> PathBuf {
    let bin = format!("{name}.bin");
    std::fs::write(dir.join(&bin), &b.bin).unwrap();
    doc["asset"] = json!({"version": "2.0"});
    doc["buffers"] = json!([{"byteLength": b.bin.len(), "uri": bin}]);
    doc["bufferViews"] = json!(b.views);
    doc["accessors"] = json!(b.accessors);
    let path = dir.join(format!("{name}.gltf"));
    std::fs::write(&path, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    path
}

/// Writes an 8-bit RGBA PNG of `w`×`h` texels (row 0 at the top) and returns its file name.
fn png(dir: &Path, name: &str, w: u32, h: u32, texels: &[[u8; 4]]) -> String {
    let raw: Vec<u8> = texels.iter().flatten().copied().collect();
    let img = image::RgbaImage::from_raw(w, h, raw).unwrap();
    img.save(dir.join(name)).unwrap();
    name.to_string()
}

/// A camera node at `z` on the axis looking down −Z with vertical field of view `yfov`.
fn camera_node(z: f32) -> Value {
    json!({"camera": 0, "translation": [0.0, 0.0, z]})
}

fn perspective(yfov: f32) -> Value {
    json!([{"type": "perspective", "perspective": {"yfov": yfov, "znear": 0.01}}])
}

/// Renders `path` with `sets` and a few fixed settings: small, deterministic.
fn render(path: &Path, w: u32, h: u32, spp: u32, sets: &[&str]) -> lodestar::film::Film {
    let size = [
        format!("render.width={w}"),
        format!("render.height={h}"),
        format!("render.spp={spp}"),
    ];
    let mut all: Vec<&str> = size.iter().map(String::as_str).collect();
    all.extend_from_slice(sets);
    render_config(&config_for(path, &all))
}

fn max_abs_difference(a: &lodestar::film::Film, b: &lodestar::film::Film) -> f32 {
    film_rgb(a)
        .iter()
        .zip(film_rgb(b))
        .map(|(x, y)| (*x - y).abs().max_element())
        .fold(0.0, f32::max)
}

/// A zig-zag ribbon of `n` vertices (a strip's natural order: top, bottom, top, …) whose
/// top edge varies in depth, so a wrong triangulation changes the surface, not just its order.
fn ribbon(n: usize) -> Vec<f32> {
    (0..n)
        .flat_map(|i| {
            let x = -1.0 + 2.0 * (i / 2) as f32 / ((n / 2 - 1) as f32);
            if i % 2 == 0 {
                [x, 0.6, 0.4 * ((i / 2) as f32).sin()]
            } else {
                [x, -0.6, 0.0]
            }
        })
        .collect()
}

/// One mesh of one primitive with `positions`, optional `indices` and `mode`, material 0
/// (grey Lambertian, double-sided), seen by a camera at z = 3.
fn single_primitive(
    dir: &Path,
    name: &str,
    positions: &[f32],
    indices: Option<&[u16]>,
    mode: u32,
) -> PathBuf {
    let mut b = Buffers::default();
    let pos = b.floats(positions, "VEC3");
    let mut prim = json!({"attributes": {"POSITION": pos}, "mode": mode, "material": 0});
    if let Some(i) = indices {
        prim["indices"] = json!(b.indices(i));
    }
    let doc = json!({
        "scene": 0, "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0}, camera_node(3.0)],
        "cameras": perspective(0.9),
        "meshes": [{"primitives": [prim]}],
        "materials": [{"doubleSided": true, "pbrMetallicRoughness":
            {"baseColorFactor": [0.5, 0.5, 0.5, 1.0], "metallicFactor": 0.0}}]
    });
    write(dir, name, doc, b)
}

/// Strips and fans, indexed and not, render exactly as the same triangles given as a list,
/// with the strip's alternating winding (every triangle faces the same way).
#[test]
fn strips_and_fans_render_as_their_triangle_lists() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let sets = ["environment.color=[1, 1, 1]", "integrator.max_depth=3"];
    let n = 12;
    let pos = ribbon(n);
    // The list, built quad by quad: (2k, 2k+1, 2k+2) and (2k+1, 2k+3, 2k+2).
    let mut list = Vec::new();
    for k in 0..(n as u16 / 2 - 1) {
        let a = 2 * k;
        list.extend([a, a + 1, a + 2, a + 1, a + 3, a + 2]);
    }
    let as_list = single_primitive(d, "list", &pos, Some(&list), 4);
    let strip_order: Vec<u16> = (0..n as u16).collect();
    let strip_indexed = single_primitive(d, "strip_i", &pos, Some(&strip_order), 5);
    let strip_plain = single_primitive(d, "strip", &pos, None, 5);
    let reference = render(&as_list, 48, 32, 4, &sets);
    for p in [strip_indexed, strip_plain] {
        let scene = lodestar::scene::gltf::load(&p, &Default::default()).unwrap();
        assert_eq!(
            scene.mesh.triangles.len(),
            list.len() / 3,
            "{}",
            p.display()
        );
        assert!(
            scene.report.warnings.is_empty(),
            "{:?}",
            scene.report.warnings
        );
        // One winding for all: the geometric normals all face the camera (+Z).
        for t in 0..scene.mesh.triangles.len() {
            let [a, b, c] = scene.mesh.vertices(t);
            assert!(
                (b - a).cross(c - a).z > 0.0,
                "triangle {t} is wound backwards"
            );
        }
        let img = render(&p, 48, 32, 4, &sets);
        assert_eq!(max_abs_difference(&img, &reference), 0.0, "{}", p.display());
    }
    // A fan: a convex polygon around vertex 0 (a heptagon), against its list (0, i+1, i+2)
    // rotated to the fan's vertex order.
    let fan_pos: Vec<f32> = (0..7)
        .flat_map(|i| {
            let a = std::f32::consts::TAU * i as f32 / 7.0;
            [a.cos(), 0.8 * a.sin(), 0.2 * (3.0 * a).cos()]
        })
        .collect();
    let fan_list: Vec<u16> = (0..5).flat_map(|i| [i + 1, i + 2, 0]).collect();
    let fan_reference = render(
        &single_primitive(d, "fan_list", &fan_pos, Some(&fan_list), 4),
        48,
        32,
        4,
        &sets,
    );
    let order: Vec<u16> = (0..7).collect();
    for p in [
        single_primitive(d, "fan_i", &fan_pos, Some(&order), 6),
        single_primitive(d, "fan", &fan_pos, None, 6),
    ] {
        let img = render(&p, 48, 32, 4, &sets);
        assert_eq!(
            max_abs_difference(&img, &fan_reference),
            0.0,
            "{}",
            p.display()
        );
    }
    // And the surface is really there (a skipped primitive shows the white background).
    // (The white background alone has mean 1; the grey ribbon covers about a fifth.)
    let m = reference.mean().x;
    assert!(m < 0.95, "mean {m}");
}

/// A unit quad in the XY plane facing +Z with UVs (0,0) top left to (1,1) bottom right, in
/// TEXCOORD_0 (or only in TEXCOORD_1, with TEXCOORD_0 all zero, when `uv1`).
fn textured_quad(b: &mut Buffers, uv1: bool) -> Value {
    let pos = b.floats(
        &[
            -1.0, -1.0, 0.0, 1.0, -1.0, 0.0, 1.0, 1.0, 0.0, -1.0, 1.0, 0.0,
        ],
        "VEC3",
    );
    let uv = [0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0];
    let idx = b.indices(&[0, 1, 2, 0, 2, 3]);
    if uv1 {
        let zero = b.floats(&[0.0; 8], "VEC2");
        let real = b.floats(&uv, "VEC2");
        json!({"attributes": {"POSITION": pos, "TEXCOORD_0": zero, "TEXCOORD_1": real},
            "indices": idx, "material": 0})
    } else {
        let real = b.floats(&uv, "VEC2");
        json!({"attributes": {"POSITION": pos, "TEXCOORD_0": real}, "indices": idx, "material": 0})
    }
}

/// An emissive quad filling most of the view, its emission from `texture_info`.
fn emissive_quad(dir: &Path, name: &str, image: &str, texture_info: Value, uv1: bool) -> PathBuf {
    let mut b = Buffers::default();
    let prim = textured_quad(&mut b, uv1);
    let doc = json!({
        "scene": 0, "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0}, camera_node(2.2)],
        "cameras": perspective(0.8),
        "extensionsUsed": ["KHR_texture_transform"],
        "meshes": [{"primitives": [prim]}],
        "images": [{"uri": image}],
        "samplers": [{"magFilter": 9729, "wrapS": 10497, "wrapT": 10497}],
        "textures": [{"source": 0, "sampler": 0}],
        "materials": [{"emissiveFactor": [1.0, 1.0, 1.0], "emissiveTexture": texture_info,
            "pbrMetallicRoughness": {"baseColorFactor": [0.0, 0.0, 0.0, 1.0]}}]
    });
    write(dir, name, doc, b)
}

/// KHR_texture_transform: a texture offset by half a tile renders as the texture whose texels
/// were rolled by half its width, and a texCoord override reads TEXCOORD_1.
#[test]
fn texture_offset_by_half_a_tile_equals_rolled_texels() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (w, h) = (8u32, 4u32);
    let texel = |x: u32, y: u32| -> [u8; 4] {
        [
            (30 * x + 10) as u8,
            (60 * y + 20) as u8,
            ((x * 7 + y * 13) % 5 * 50) as u8,
            255,
        ]
    };
    let texels: Vec<[u8; 4]> = (0..h)
        .flat_map(|y| (0..w).map(move |x| texel(x, y)))
        .collect();
    let rolled: Vec<[u8; 4]> = (0..h)
        .flat_map(|y| (0..w).map(move |x| texel((x + w / 2) % w, y)))
        .collect();
    let tex = png(d, "t.png", w, h, &texels);
    let tex_rolled = png(d, "rolled.png", w, h, &rolled);
    let sets = ["integrator.max_depth=1"];
    let shifted = emissive_quad(
        d,
        "shifted",
        &tex,
        json!({"index": 0, "extensions": {"KHR_texture_transform": {"offset": [0.5, 0.0]}}}),
        false,
    );
    let reference = render(
        &emissive_quad(d, "rolled", &tex_rolled, json!({"index": 0}), false),
        64,
        64,
        2,
        &sets,
    );
    let img = render(&shifted, 64, 64, 2, &sets);
    let diff = max_abs_difference(&img, &reference);
    assert!(
        diff < 1e-4,
        "offset image differs from the rolled one by {diff}"
    );
    // Without the transform the image differs (the check can fail).
    let plain = render(
        &emissive_quad(d, "plain", &tex, json!({"index": 0}), false),
        64,
        64,
        2,
        &sets,
    );
    assert!(max_abs_difference(&plain, &reference) > 0.05);
    // The extension's texCoord overrides the textureInfo's (TEXCOORD_0 here is all zero).
    let override_uv1 = emissive_quad(
        d,
        "uv1",
        &tex_rolled,
        json!({"index": 0, "texCoord": 0, "extensions": {"KHR_texture_transform": {"texCoord": 1}}}),
        true,
    );
    let img = render(&override_uv1, 64, 64, 2, &sets);
    let diff = max_abs_difference(&img, &reference);
    assert!(diff < 1e-4, "TEXCOORD_1 image differs by {diff}");
}

/// Every texture slot reads its own transform (offset, rotation, scale) and set, and a bad
/// transform is an error naming the material, the slot and the field.
#[test]
fn every_texture_slot_reads_its_transform() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let tex = png(d, "t.png", 2, 2, &[[128, 128, 255, 255]; 4]);
    let info = |k: f32| {
        json!({"index": 0, "extensions": {"KHR_texture_transform":
            {"offset": [k, 0.0], "rotation": 0.25 * k, "scale": [1.0 + k, 2.0]}}})
    };
    let material = json!({
        "pbrMetallicRoughness": {"baseColorTexture": info(1.0),
            "metallicRoughnessTexture": info(2.0)},
        "normalTexture": info(3.0),
        "emissiveTexture": info(4.0), "emissiveFactor": [1.0, 1.0, 1.0],
        "extensions": {"KHR_materials_transmission": {"transmissionTexture": info(5.0)}}
    });
    let make = |name: &str, material: Value| {
        let mut b = Buffers::default();
        let prim = textured_quad(&mut b, false);
        let doc = json!({
            "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
            "extensionsUsed": ["KHR_texture_transform", "KHR_materials_transmission"],
            "meshes": [{"primitives": [prim]}],
            "images": [{"uri": tex}], "textures": [{"source": 0}],
            "materials": [material]
        });
        write(d, name, doc, b)
    };
    let scene =
        lodestar::scene::gltf::load(&make("slots", material.clone()), &Default::default()).unwrap();
    let m = &scene.materials[0];
    let slots = [
        m.base_color_texture,
        m.metallic_roughness_texture,
        m.normal_texture,
        m.emissive_texture,
        m.transmission_texture,
    ];
    for (i, slot) in slots.iter().enumerate() {
        let k = (i + 1) as f32;
        let t = slot.unwrap_or_else(|| panic!("slot {i} not loaded"));
        let expect = lodestar::scene::material::UvMap::new(
            0,
            glam::Vec2::new(k, 0.0),
            0.25 * k,
            glam::Vec2::new(1.0 + k, 2.0),
        );
        assert_eq!(t.uv, expect, "slot {i}");
    }
    let mut bad = material;
    bad["normalTexture"]["extensions"]["KHR_texture_transform"]["scale"] = json!([1.0]);
    let e = lodestar::scene::gltf::load(&make("bad", bad), &Default::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bad.gltf") && e.contains("normal map") && e.contains("scale"),
        "{e}"
    );
}

/// A quad of `material` in front of the camera (filling the view) at z = 0 and, when
/// `backdrop`, an emissive backdrop at z = −1: left half emitting 1, right half 0.25.
fn sheet_scene(
    dir: &Path,
    name: &str,
    material: Value,
    backdrop: bool,
    extensions: &[&str],
) -> PathBuf {
    let mut b = Buffers::default();
    let quad = |b: &mut Buffers, x0: f32, x1: f32, z: f32, m: u32| {
        let pos = b.floats(&[x0, -3.0, z, x1, -3.0, z, x1, 3.0, z, x0, 3.0, z], "VEC3");
        let idx = b.indices(&[0, 1, 2, 0, 2, 3]);
        json!({"attributes": {"POSITION": pos}, "indices": idx, "material": m})
    };
    let mut prims = vec![quad(&mut b, -3.0, 3.0, 0.0, 0)];
    if backdrop {
        prims.push(quad(&mut b, -6.0, 0.0, -1.0, 1));
        prims.push(quad(&mut b, 0.0, 6.0, -1.0, 2));
    }
    let emitter = |e: f32| {
        json!({"emissiveFactor": [e, e, e], "doubleSided": true,
            "pbrMetallicRoughness": {"baseColorFactor": [0.0, 0.0, 0.0, 1.0]}})
    };
    let doc = json!({
        "scene": 0, "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0}, camera_node(2.0)],
        "cameras": perspective(0.5),
        "extensionsUsed": extensions,
        "meshes": [{"primitives": prims}],
        "materials": [material, emitter(1.0), emitter(0.25)]
    });
    write(dir, name, doc, b)
}

/// Mean of the left and right halves of the image.
fn halves(f: &lodestar::film::Film) -> (f32, f32) {
    let rgb = film_rgb(f);
    let (mut l, mut r) = (0.0f64, 0.0f64);
    for (i, c) in rgb.iter().enumerate() {
        if (i as u32 % f.width) < f.width / 2 {
            l += c.x as f64;
        } else {
            r += c.x as f64;
        }
    }
    let n = rgb.len() as f64 / 2.0;
    ((l / n) as f32, (r / n) as f32)
}

/// Fresnel reflectance of a dielectric of IOR `eta` at incidence cosine `c` (the textbook
/// formula, written out here independently of the renderer).
fn fresnel(c: f32, eta: f32) -> f32 {
    let s2 = (1.0 - c * c) / (eta * eta);
    let ct = (1.0 - s2).sqrt();
    let rs = (c - eta * ct) / (c + eta * ct);
    let rp = (eta * c - ct) / (eta * c + ct);
    0.5 * (rs * rs + rp * rp)
}

/// A thin-walled sheet (KHR_materials_transmission, no volume) of IOR 1.5 and base colour 1
/// transmits 1 − F of the light behind it, unbent and without the 1/η² of entering a medium
/// (which made such sheets 2.25× too dark).
#[test]
fn thin_sheet_transmits_one_minus_fresnel() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let sheet = json!({"doubleSided": true,
        "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0,
            "roughnessFactor": 0.0},
        "extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0}}});
    let with = sheet_scene(d, "sheet", sheet, true, &["KHR_materials_transmission"]);
    let without = sheet_scene(
        d,
        "bare",
        json!({"pbrMetallicRoughness": {"baseColorFactor": [0.0, 0.0, 0.0, 0.0]},
            "alphaMode": "MASK"}),
        true,
        &[],
    );
    let (w, h) = (64, 32);
    let a = render(&with, w, h, 16, &[]);
    let b = render(&without, w, h, 16, &[]);
    let (al, ar) = halves(&a);
    let (bl, br) = halves(&b);
    // The camera's rays meet the sheet within 0.3 rad of the normal: F ≈ 0.040 there.
    let f = fresnel(0.98, 1.5);
    for (got, open) in [(al, bl), (ar, br)] {
        let ratio = got / open;
        assert!(
            (ratio - (1.0 - f)).abs() < 0.008,
            "transmitted {ratio} of the light behind, expected 1 − F = {}",
            1.0 - f
        );
    }
    assert!(
        (bl - 1.0).abs() < 0.02 && (br - 0.25).abs() < 0.02,
        "{bl} {br}"
    );
}

/// KHR_materials_volume with thickness > 0: a solid, and light inside it is attenuated by
/// Beer–Lambert, T = attenuationColor^(d / attenuationDistance). Index-matched (IOR 1), so
/// the rays go straight through a box of depth 1 and then of depth 2.
#[test]
fn volume_attenuates_by_beer_lambert() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let make = |name: &str, depth: f32| {
        let mut b = Buffers::default();
        // A box from z = −depth to 0, 4 wide, wound outwards.
        let (x, z0, z1) = (2.0f32, -depth, 0.0f32);
        let corners: Vec<f32> = (0..8)
            .flat_map(|i| {
                [
                    if i & 1 == 0 { -x } else { x },
                    if i & 2 == 0 { -x } else { x },
                    if i & 4 == 0 { z0 } else { z1 },
                ]
            })
            .collect();
        let pos = b.floats(&corners, "VEC3");
        let faces: [[u16; 4]; 6] = [
            [4, 5, 7, 6], // +z
            [0, 2, 3, 1], // −z
            [0, 1, 5, 4], // −y
            [2, 6, 7, 3], // +y
            [0, 4, 6, 2], // −x
            [1, 3, 7, 5], // +x
        ];
        let idx: Vec<u16> = faces
            .iter()
            .flat_map(|f| [f[0], f[1], f[2], f[0], f[2], f[3]])
            .collect();
        let idx = b.indices(&idx);
        let back = b.floats(
            &[
                -9.0, -9.0, -5.0, 9.0, -9.0, -5.0, 9.0, 9.0, -5.0, -9.0, 9.0, -5.0,
            ],
            "VEC3",
        );
        let back_idx = b.indices(&[0, 1, 2, 0, 2, 3]);
        let doc = json!({
            "scene": 0, "scenes": [{"nodes": [0, 1]}],
            "nodes": [{"mesh": 0}, camera_node(2.0)],
            "cameras": perspective(0.1),
            "extensionsUsed": ["KHR_materials_transmission", "KHR_materials_volume",
                "KHR_materials_ior"],
            "meshes": [{"primitives": [
                {"attributes": {"POSITION": pos}, "indices": idx, "material": 0},
                {"attributes": {"POSITION": back}, "indices": back_idx, "material": 1}]}],
            "materials": [
                {"pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                    "metallicFactor": 0.0, "roughnessFactor": 0.0},
                 "extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0},
                    "KHR_materials_ior": {"ior": 1.0},
                    "KHR_materials_volume": {"thicknessFactor": 1.0,
                        "attenuationColor": [0.5, 0.25, 1.0], "attenuationDistance": 1.0}}},
                {"emissiveFactor": [1.0, 1.0, 1.0],
                 "pbrMetallicRoughness": {"baseColorFactor": [0.0, 0.0, 0.0, 1.0]}}]
        });
        write(d, name, doc, b)
    };
    for depth in [1.0f32, 2.0] {
        let img = render(&make(&format!("box{depth}"), depth), 24, 24, 4, &[]);
        let m = img.mean();
        // Rays within 0.07 rad of the axis travel depth / cos θ ≤ 1.0025·depth inside.
        let expect = Vec3::new(0.5f32.powf(depth), 0.25f32.powf(depth), 1.0);
        for k in 0..3 {
            assert!(
                (m[k] / expect[k] - 1.0).abs() < 0.01,
                "depth {depth} channel {k}: {} vs {}",
                m[k],
                expect[k]
            );
        }
    }
}

/// alphaMode BLEND is stochastic transparency: a black quad of α = 0.25 in a white furnace
/// lets 75% of the light behind it through, for camera rays and for shadow rays alike;
/// OPAQUE blocks all of it and MASK (cutoff 0.5) none.
#[test]
fn blend_quad_of_alpha_quarter_transmits_three_quarters() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let black = |mode: &str| {
        json!({"alphaMode": mode, "doubleSided": true,
            "pbrMetallicRoughness": {"baseColorFactor": [0.0, 0.0, 0.0, 0.25],
                "metallicFactor": 0.0},
            "extensions": {"KHR_materials_specular": {"specularFactor": 0.0}}})
    };
    let ext = ["KHR_materials_specular"];
    let sets = ["environment.color=[1, 1, 1]", "integrator.max_depth=2"];
    for (mode, expect, tol) in [
        ("BLEND", 0.75, 0.012),
        ("OPAQUE", 0.0, 1e-6),
        ("MASK", 1.0, 1e-6),
    ] {
        let p = sheet_scene(d, mode, black(mode), false, &ext);
        let scene = lodestar::scene::gltf::load(&p, &Default::default()).unwrap();
        assert!(
            scene.report.warnings.is_empty(),
            "{:?}",
            scene.report.warnings
        );
        let img = render(&p, 32, 32, 16, &sets);
        let m = img.mean().x;
        assert!((m - expect).abs() < tol, "{mode}: {m} vs {expect}");
    }
    // Shadow rays: a white floor under a directional light, the camera between the floor and
    // a BLEND quad above it, so only the light's shadow rays cross the quad.
    let floor_scene = |name: &str, with_quad: bool| {
        let mut b = Buffers::default();
        let quad = |b: &mut Buffers, z: f32, m: u32| {
            let pos = b.floats(
                &[-9.0, -9.0, z, 9.0, -9.0, z, 9.0, 9.0, z, -9.0, 9.0, z],
                "VEC3",
            );
            let idx = b.indices(&[0, 1, 2, 0, 2, 3]);
            json!({"attributes": {"POSITION": pos}, "indices": idx, "material": m})
        };
        let mut prims = vec![quad(&mut b, 0.0, 0)];
        if with_quad {
            prims.push(quad(&mut b, 2.0, 1));
        }
        let doc = json!({
            "scene": 0, "scenes": [{"nodes": [0, 1, 2]}],
            "nodes": [{"mesh": 0}, camera_node(1.0),
                {"extensions": {"KHR_lights_punctual": {"light": 0}}}],
            "cameras": perspective(0.6),
            "extensionsUsed": ["KHR_lights_punctual", "KHR_materials_specular"],
            "extensions": {"KHR_lights_punctual": {"lights": [
                {"type": "directional", "intensity": 683.0}]}},
            "meshes": [{"primitives": prims}],
            "materials": [
                {"pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                    "metallicFactor": 0.0},
                 "extensions": {"KHR_materials_specular": {"specularFactor": 0.0}}},
                black("BLEND")]
        });
        write(d, name, doc, b)
    };
    let open = render(
        &floor_scene("open", false),
        32,
        32,
        16,
        &["integrator.max_depth=2"],
    );
    let shaded = render(
        &floor_scene("shaded", true),
        32,
        32,
        16,
        &["integrator.max_depth=2"],
    );
    let ratio = shaded.mean().x / open.mean().x;
    assert!(open.mean().x > 0.1, "{}", open.mean());
    assert!(
        (ratio - 0.75).abs() < 0.015,
        "shadow-ray transmission {ratio}"
    );
}

/// An orthographic camera (xmag 2, ymag 1) over a 64×32 image: a pixel covers 1/16 × 1/16
/// of the view plane, so a 1 × 1 emissive square covers 256 pixels, whatever its distance.
#[test]
fn orthographic_camera_pixel_footprint() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for z in [3.0f32, 30.0] {
        let mut b = Buffers::default();
        let pos = b.floats(
            &[
                -0.5, -0.5, 0.0, 0.5, -0.5, 0.0, 0.5, 0.5, 0.0, -0.5, 0.5, 0.0,
            ],
            "VEC3",
        );
        let idx = b.indices(&[0, 1, 2, 0, 2, 3]);
        let doc = json!({
            "scene": 0, "scenes": [{"nodes": [0, 1]}],
            "nodes": [{"mesh": 0}, camera_node(z)],
            "cameras": [{"type": "orthographic",
                "orthographic": {"xmag": 2.0, "ymag": 1.0, "znear": 0.01, "zfar": 100.0}}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": pos}, "indices": idx,
                "material": 0}]}],
            "materials": [{"emissiveFactor": [1.0, 1.0, 1.0],
                "pbrMetallicRoughness": {"baseColorFactor": [0.0, 0.0, 0.0, 1.0]}}]
        });
        let p = write(d, &format!("ortho{z}"), doc, b);
        let scene = lodestar::scene::gltf::load(&p, &Default::default()).unwrap();
        assert_eq!(scene.cameras.len(), 1, "{:?}", scene.report.warnings);
        let img = render(&p, 64, 32, 4, &["integrator.max_depth=1"]);
        let rgb = film_rgb(&img);
        let total: f32 = rgb.iter().map(|c| c.x).sum();
        let lit = rgb.iter().filter(|c| c.x > 0.5).count();
        assert!((total - 256.0).abs() < 1.0, "z {z}: covered {total} pixels");
        assert!((248..=264).contains(&lit), "z {z}: {lit} lit pixels");
    }
}

/// `[camera]` (here through `--set`) overrides the file's camera, in the file's world
/// coordinates even far from the origin: the user camera renders what a file camera at the
/// same place renders, by target and by rotation.
#[test]
fn user_camera_overrides_the_file_camera() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let make = |name: &str, camera_at: [f32; 3]| {
        let mut b = Buffers::default();
        let pos = b.floats(
            &[999.0, -1.0, 0.0, 1001.0, -1.0, 0.0, 1000.0, 1.0, 0.0],
            "VEC3",
        );
        let doc = json!({
            "scene": 0, "scenes": [{"nodes": [0, 1]}],
            "nodes": [{"mesh": 0}, {"camera": 0, "translation": camera_at}],
            "cameras": perspective(30f32.to_radians()),
            "meshes": [{"primitives": [{"attributes": {"POSITION": pos}, "material": 0}]}],
            "materials": [{"emissiveFactor": [1.0, 0.5, 0.25],
                "pbrMetallicRoughness": {"baseColorFactor": [0.0, 0.0, 0.0, 1.0]}}]
        });
        write(d, name, doc, b)
    };
    let reference = render(&make("here", [1000.0, 0.0, 4.0]), 32, 32, 2, &[]);
    let elsewhere = make("elsewhere", [0.0, 50.0, 4.0]);
    let away = render(&elsewhere, 32, 32, 2, &[]);
    assert!(max_abs_difference(&away, &reference) > 0.5);
    for view in ["camera.target=[1000, 0, 0]", "camera.rotation=[0, 0, 0, 1]"] {
        let img = render(
            &elsewhere,
            32,
            32,
            2,
            &["camera.position=[1000, 0, 4]", view, "camera.yfov=30"],
        );
        let diff = max_abs_difference(&img, &reference);
        assert!(diff < 1e-3, "{view}: differs by {diff}");
    }
}

/// KHR_mesh_quantization: integer positions (dequantised by the node's scale), normalised
/// byte normals and normalised short UVs render as the float mesh does.
#[test]
fn quantised_attributes_render_as_floats() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let tex = png(
        d,
        "t.png",
        2,
        2,
        &[
            [255, 0, 0, 255],
            [0, 255, 0, 255],
            [0, 0, 255, 255],
            [255, 255, 255, 255],
        ],
    );
    let doc_with = |prim: Value, scale: f32, extensions: &[&str]| {
        json!({
            "scene": 0, "scenes": [{"nodes": [0, 1]}],
            "nodes": [{"mesh": 0, "scale": [scale, scale, scale]}, camera_node(2.5)],
            "cameras": perspective(0.9),
            "extensionsUsed": extensions, "extensionsRequired": extensions,
            "meshes": [{"primitives": [prim]}],
            "images": [{"uri": tex}], "textures": [{"source": 0}],
            "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0},
                "metallicFactor": 0.0}}]
        })
    };
    // Floats.
    let mut b = Buffers::default();
    let prim = {
        let pos = b.floats(
            &[
                -1.0, -1.0, 0.0, 1.0, -1.0, 0.0, 1.0, 1.0, 0.0, -1.0, 1.0, 0.0,
            ],
            "VEC3",
        );
        let n = b.floats(&[0.0, 0.0, 1.0].repeat(4), "VEC3");
        let uv = b.floats(&[0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0], "VEC2");
        let idx = b.indices(&[0, 1, 2, 0, 2, 3]);
        json!({"attributes": {"POSITION": pos, "NORMAL": n, "TEXCOORD_0": uv},
            "indices": idx, "material": 0})
    };
    let doc = doc_with(prim, 1.0, &[]);
    let floats = write(d, "floats", doc, b);
    // Quantised: i16 positions ±2 (scale 0.5), i8 normalised normals (stride 4), u16
    // normalised UVs.
    let mut b = Buffers::default();
    let prim = {
        let p: [i16; 12] = [-2, -2, 0, 2, -2, 0, 2, 2, 0, -2, 2, 0];
        let bytes: Vec<u8> = p
            .chunks(3)
            .flat_map(|c| {
                let mut v: Vec<u8> = c.iter().flat_map(|x| x.to_le_bytes()).collect();
                v.extend([0, 0]);
                v
            })
            .collect();
        let view = b.view(&bytes, Some(8));
        let pos = b.accessor(
            json!({"bufferView": view, "componentType": 5122, "count": 4,
            "type": "VEC3", "min": [-2, -2, 0], "max": [2, 2, 0]}),
        );
        let nb: Vec<u8> = (0..4).flat_map(|_| [0u8, 0, 127, 0]).collect();
        let view = b.view(&nb, Some(4));
        let n = b.accessor(
            json!({"bufferView": view, "componentType": 5120, "count": 4,
            "type": "VEC3", "normalized": true}),
        );
        let uv: [u16; 8] = [0, 65535, 65535, 65535, 65535, 0, 0, 0];
        let ub: Vec<u8> = uv.iter().flat_map(|x| x.to_le_bytes()).collect();
        let view = b.view(&ub, None);
        let uv = b.accessor(
            json!({"bufferView": view, "componentType": 5123, "count": 4,
            "type": "VEC2", "normalized": true}),
        );
        let idx = b.indices(&[0, 1, 2, 0, 2, 3]);
        json!({"attributes": {"POSITION": pos, "NORMAL": n, "TEXCOORD_0": uv},
            "indices": idx, "material": 0})
    };
    let doc = doc_with(prim, 0.5, &["KHR_mesh_quantization"]);
    let quantised = write(d, "quantised", doc, b);
    let sets = ["environment.color=[1, 1, 1]", "integrator.max_depth=2"];
    let a = render(&floats, 32, 32, 4, &sets);
    let q = render(&quantised, 32, 32, 4, &sets);
    let diff = max_abs_difference(&a, &q);
    assert!(diff < 1e-4, "quantised mesh differs by {diff}");
    assert!(a.mean().x < 0.9, "the quad is in view: {}", a.mean());
}

/// Every extension in extensionsUsed that lodestar ignores is named in a warning; the ones it
/// implements are not.
#[test]
fn ignored_extensions_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Buffers::default();
    let pos = b.floats(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0], "VEC3");
    let doc = json!({
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "extensionsUsed": ["KHR_materials_sheen", "KHR_texture_transform",
            "EXT_meshopt_compression_not_really", "KHR_materials_volume"],
        "meshes": [{"primitives": [{"attributes": {"POSITION": pos}}]}]
    });
    let p = write(dir.path(), "ext", doc, b);
    let scene = lodestar::scene::gltf::load(&p, &Default::default()).unwrap();
    let w = scene.report.warnings.join("\n");
    assert!(
        w.contains("KHR_materials_sheen") && w.contains("EXT_meshopt_compression_not_really"),
        "{w}"
    );
    assert!(
        !w.contains("KHR_texture_transform") && !w.contains("KHR_materials_volume"),
        "{w}"
    );
}

/// A normal map tilting the normal 60° (camera straight down, so the view's mirror reflection
/// about it would point into the surface): the shading normal is bent for the specular lobe
/// only. A material with a negligible specular layer (specularFactor 10⁻⁴, which triggers the
/// bend) must render as the purely diffuse one (factor 0, no bend); the diffuse lobe once
/// took the bent normal too, which is what made normal-mapped rims 20–29% brighter than
/// Cycles.
#[test]
fn bent_normals_leave_the_diffuse_lobe_alone() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let t = 60f32.to_radians();
    let texel = [
        ((t.sin() * 0.5 + 0.5) * 255.0).round() as u8,
        128,
        ((t.cos() * 0.5 + 0.5) * 255.0).round() as u8,
        255,
    ];
    let tex = png(d, "n.png", 2, 2, &[texel; 4]);
    let make = |name: &str, specular: f32| {
        let mut b = Buffers::default();
        let prim = textured_quad(&mut b, false);
        let half = 15f32.to_radians();
        let doc = json!({
            "scene": 0, "scenes": [{"nodes": [0, 1, 2]}],
            "nodes": [{"mesh": 0}, camera_node(2.2),
                {"rotation": [0.0, half.sin(), 0.0, half.cos()],
                 "extensions": {"KHR_lights_punctual": {"light": 0}}}],
            "cameras": perspective(0.8),
            "extensionsUsed": ["KHR_lights_punctual", "KHR_materials_specular"],
            "extensions": {"KHR_lights_punctual": {"lights": [
                {"type": "directional", "intensity": 683.0}]}},
            "meshes": [{"primitives": [prim]}],
            "images": [{"uri": tex}], "textures": [{"source": 0}],
            "materials": [{"normalTexture": {"index": 0},
                "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.8, 0.8, 1.0],
                    "metallicFactor": 0.0, "roughnessFactor": 0.5},
                "extensions": {"KHR_materials_specular": {"specularFactor": specular}}}]
        });
        write(d, name, doc, b)
    };
    let sets = ["integrator.max_depth=2"];
    let diffuse = render(&make("diffuse", 0.0), 24, 24, 16, &sets);
    let layered = render(&make("layered", 1e-4), 24, 24, 16, &sets);
    let (a, b) = (diffuse.mean().x, layered.mean().x);
    // Lambert with the mapped normal: 0.8 · cos 30° / π of E = 1 W/m².
    let expect = 0.8 * 30f32.to_radians().cos() / std::f32::consts::PI;
    assert!((a / expect - 1.0).abs() < 0.03, "diffuse {a} vs {expect}");
    assert!((b / a - 1.0).abs() < 0.005, "layered {b} vs diffuse {a}");
}

/// The channel mapping and colour spaces the glTF spec fixes, checked on the loaded material
/// (issue 16's "textured PBR asset darker than Cycles" suspects): metallic-roughness reads G
/// as roughness and B as metallic, linearly (R, the occlusion channel of packed ORM
/// textures, is unused); the emissive and base colour textures are sRGB, decoded per texel
/// before bilinear filtering.
#[test]
fn metallic_roughness_channels_and_colour_spaces() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mr = png(d, "mr.png", 1, 1, &[[255, 64, 191, 255]]);
    let colour = png(d, "c.png", 2, 1, &[[0, 0, 0, 255], [128, 128, 128, 255]]);
    let mut b = Buffers::default();
    let prim = textured_quad(&mut b, false);
    let doc = json!({
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [prim]}],
        "images": [{"uri": mr}, {"uri": colour}],
        "samplers": [{"wrapS": 33071, "wrapT": 33071}],
        "textures": [{"source": 0}, {"source": 1, "sampler": 0}],
        "materials": [{"emissiveFactor": [1.0, 1.0, 1.0], "emissiveTexture": {"index": 1},
            "pbrMetallicRoughness": {"metallicRoughnessTexture": {"index": 0},
                "baseColorTexture": {"index": 1}}}]
    });
    let p = write(d, "mr", doc, b);
    let scene = lodestar::scene::gltf::load(&p, &Default::default()).unwrap();
    let m = &scene.materials[0];
    let uvs = [glam::Vec2::new(0.75, 0.5); 2];
    let s = m.evaluate(&uvs, &scene.textures);
    assert!((s.roughness - 64.0 / 255.0).abs() < 1e-6, "{}", s.roughness);
    assert!((s.metallic - 191.0 / 255.0).abs() < 1e-6, "{}", s.metallic);
    // At the second texel's centre: sRGB 128 → 0.2158 linear, in both colour slots.
    let srgb128 = ((128.0f32 / 255.0 + 0.055) / 1.055).powf(2.4);
    assert!((s.base_color.x - srgb128).abs() < 1e-5, "{}", s.base_color);
    assert!((m.emission(&uvs, &scene.textures).x - srgb128).abs() < 1e-5);
    // Halfway between the texels: the mean of the decoded values (0.108), not the decode of
    // the mean code value (0.0513), which is what filtering 8-bit sRGB first would give.
    let mid = [glam::Vec2::new(0.5, 0.5); 2];
    let e = m.emission(&mid, &scene.textures).x;
    assert!((e - 0.5 * srgb128).abs() < 1e-5, "{e}");
}

/// A smooth white metal whose metallic-roughness texel gives roughness 3/255 ≈ 0.012 (as the
/// visor of a real asset does, issue 16) reflects the white world it mirrors: every pixel ≈ 1.
/// Roughness 0.010–0.013 lies just above the delta threshold, where the GGX density used to
/// overflow in f32 and the surface came out 0.05–0.44 of its brightness.
#[test]
fn smooth_metal_just_above_the_delta_threshold_mirrors_the_world() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mr = png(d, "mr.png", 1, 1, &[[0, 3, 255, 255]]);
    let mut b = Buffers::default();
    let prim = textured_quad(&mut b, false);
    let doc = json!({
        "scene": 0, "scenes": [{"nodes": [0, 1]}], "nodes": [{"mesh": 0}, camera_node(2.2)],
        "cameras": perspective(0.8),
        "meshes": [{"primitives": [prim]}],
        "images": [{"uri": mr}], "textures": [{"source": 0}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0],
            "metallicFactor": 1.0, "roughnessFactor": 1.0,
            "metallicRoughnessTexture": {"index": 0}}}]
    });
    let p = write(d, "visor", doc, b);
    let sets = ["environment.color=[1, 1, 1]", "integrator.max_depth=2"];
    let film = render(&p, 16, 16, 4, &sets);
    let px = film_rgb(&film);
    let lo = px.iter().map(|c| c.x).fold(f32::INFINITY, f32::min);
    let mean = film.mean().x;
    assert!(
        (mean - 1.0).abs() < 0.01 && lo > 0.97,
        "mean {mean}, darkest pixel {lo}"
    );
}
