//! Writes one of the procedural scenes (`lodestar::scene::procedural`) as a glTF 2.0 file with
//! an external `.bin` buffer, so the command line can render, inspect and compare it:
//!
//! ```sh
//! cargo run --release --example export_scene -- city 10000 1 /tmp/city.gltf
//! cargo run --release --example export_scene -- many_lights 100000 1 /tmp/ml100k.gltf
//! cargo run --release --example export_scene -- mixed 0 1 /tmp/mixed.gltf
//! lodestar info /tmp/city.gltf
//! ```
//!
//! Arguments: scene (`city`, `many_lights`, `mixed`), emitter count (ignored by `mixed`), seed,
//! output path. Materials keep lodestar's conventions (Lambertian = metallic 0, roughness 1,
//! `KHR_materials_specular` factor 0; emission as factor × `KHR_materials_emissive_strength`);
//! punctual lights are written with `KHR_lights_punctual` in photometric units (× 683 lm/W).

use glam::{Mat3, Quat, Vec3};
use lodestar::scene::{PunctualLight, Scene, procedural};
use serde_json::{Value, json};
use std::path::Path;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 {
        eprintln!("usage: export_scene city|many_lights|mixed COUNT SEED OUT.gltf");
        std::process::exit(2);
    }
    let count: usize = args[2].parse().expect("COUNT is a number");
    let seed: u64 = args[3].parse().expect("SEED is a number");
    let scene = match args[1].as_str() {
        "city" => procedural::city_lights_scene(count, seed),
        "many_lights" => procedural::many_lights_scene(count, seed),
        "mixed" => procedural::mixed_lights_scene(seed),
        other => {
            eprintln!("unknown scene {other}");
            std::process::exit(2);
        }
    };
    let out = Path::new(&args[4]);
    if let Err(e) = write_gltf(&scene, out) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
    let emissive = scene.emissive_triangles().len();
    eprintln!(
        "wrote {} ({} triangles, {emissive} emissive, {} punctual lights)",
        out.display(),
        scene.mesh.triangles.len(),
        scene.punctual_lights.len()
    );
}

const WATTS_TO_LUMENS: f32 = 683.0;

fn write_gltf(scene: &Scene, out: &Path) -> Result<(), String> {
    let mesh = &scene.mesh;
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut push_view = |bin: &mut Vec<u8>, bytes: &[u8], target: u32| -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let offset = bin.len();
        bin.extend_from_slice(bytes);
        views.push(
            json!({"buffer": 0, "byteOffset": offset, "byteLength": bytes.len(), "target": target}),
        );
        views.len() - 1
    };
    let f32_bytes = |v: &[Vec3]| -> Vec<u8> {
        v.iter()
            .flat_map(|p| p.to_array())
            .flat_map(f32::to_le_bytes)
            .collect()
    };
    // One primitive per material, each with only the vertices it uses.
    let mut primitives = Vec::new();
    for m in 0..scene.materials.len() {
        let mut remap = std::collections::HashMap::new();
        let (mut pos, mut nrm, mut idx) = (Vec::new(), Vec::new(), Vec::new());
        for t in mesh.triangles.iter().filter(|t| t.material as usize == m) {
            for &v in &t.v {
                let next = pos.len() as u32;
                let i = *remap.entry(v).or_insert_with(|| {
                    pos.push(mesh.positions[v as usize]);
                    let n = mesh.normals[v as usize];
                    nrm.push(if n.length_squared() > 0.0 {
                        n.normalize()
                    } else {
                        Vec3::Y
                    });
                    next
                });
                idx.push(i);
            }
        }
        if idx.is_empty() {
            continue;
        }
        let (lo, hi) = pos.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        );
        let pv = push_view(&mut bin, &f32_bytes(&pos), 34962);
        accessors.push(
            json!({"bufferView": pv, "componentType": 5126, "count": pos.len(),
            "type": "VEC3", "min": lo.to_array(), "max": hi.to_array()}),
        );
        let nv = push_view(&mut bin, &f32_bytes(&nrm), 34962);
        accessors.push(
            json!({"bufferView": nv, "componentType": 5126, "count": nrm.len(), "type": "VEC3"}),
        );
        let bytes: Vec<u8> = idx.iter().flat_map(|i| i.to_le_bytes()).collect();
        let iv = push_view(&mut bin, &bytes, 34963);
        accessors.push(
            json!({"bufferView": iv, "componentType": 5125, "count": idx.len(), "type": "SCALAR"}),
        );
        let n = accessors.len();
        primitives.push(json!({"attributes": {"POSITION": n - 3, "NORMAL": n - 2}, "indices": n - 1, "material": m}));
    }
    let materials: Vec<Value> = scene
        .materials
        .iter()
        .map(|m| {
            let mut v = json!({
                "name": m.name,
                "pbrMetallicRoughness": {
                    "baseColorFactor": m.base_color.to_array(),
                    "metallicFactor": m.metallic,
                    "roughnessFactor": m.roughness,
                },
                "doubleSided": m.double_sided,
            });
            let mut ext = serde_json::Map::new();
            let e = m.emissive.max_element();
            if e > 0.0 {
                v["emissiveFactor"] = json!((m.emissive / e).to_array());
                ext.insert(
                    "KHR_materials_emissive_strength".into(),
                    json!({"emissiveStrength": e}),
                );
            }
            if m.specular_factor != 1.0 {
                ext.insert(
                    "KHR_materials_specular".into(),
                    json!({"specularFactor": m.specular_factor}),
                );
            }
            if !ext.is_empty() {
                v["extensions"] = Value::Object(ext);
            }
            v
        })
        .collect();
    let cam = &scene.cameras[0];
    // glTF cameras look down their local −Z with +Y up.
    let rotation = Quat::from_mat3(&Mat3::from_cols(cam.right, cam.up, -cam.forward)).normalize();
    let mut nodes = vec![
        json!({"mesh": 0}),
        json!({"camera": 0, "translation": cam.origin.to_array(), "rotation": rotation.to_array()}),
    ];
    let mut lights = Vec::new();
    for l in &scene.punctual_lights {
        let (light, position, direction) = match *l {
            PunctualLight::Point {
                position,
                intensity,
            } => {
                let (c, i) = colour_and_scale(intensity);
                (
                    json!({"type": "point", "color": c, "intensity": i * WATTS_TO_LUMENS}),
                    position,
                    Vec3::NEG_Z,
                )
            }
            PunctualLight::Spot {
                position,
                direction,
                intensity,
                cos_inner,
                cos_outer,
            } => {
                let (c, i) = colour_and_scale(intensity);
                (
                    json!({"type": "spot", "color": c, "intensity": i * WATTS_TO_LUMENS,
                    "spot": {"innerConeAngle": cos_inner.clamp(-1.0, 1.0).acos(), "outerConeAngle": cos_outer.clamp(-1.0, 1.0).acos()}}),
                    position,
                    direction,
                )
            }
            PunctualLight::Directional {
                direction,
                irradiance,
            } => {
                let (c, i) = colour_and_scale(irradiance);
                (
                    json!({"type": "directional", "color": c, "intensity": i * WATTS_TO_LUMENS}),
                    Vec3::ZERO,
                    direction,
                )
            }
        };
        lights.push(light);
        let r = Quat::from_rotation_arc(Vec3::NEG_Z, direction.normalize());
        nodes.push(
            json!({"translation": position.to_array(), "rotation": r.to_array(),
            "extensions": {"KHR_lights_punctual": {"light": lights.len() - 1}}}),
        );
    }
    let bin_name = out
        .with_extension("bin")
        .file_name()
        .map(|f| f.to_string_lossy().to_string())
        .ok_or("bad output path")?;
    let mut used = vec!["KHR_materials_emissive_strength", "KHR_materials_specular"];
    let mut doc = json!({
        "asset": {"version": "2.0", "generator": "lodestar scenes/export_scene.rs"},
        "scene": 0,
        "scenes": [{"nodes": (0..nodes.len()).collect::<Vec<_>>()}],
        "nodes": nodes,
        "meshes": [{"primitives": primitives}],
        "materials": materials,
        "cameras": [{"type": "perspective", "perspective": {"yfov": cam.yfov(), "znear": 0.01}}],
        "buffers": [{"uri": bin_name, "byteLength": bin.len()}],
        "bufferViews": views,
        "accessors": accessors,
    });
    if !lights.is_empty() {
        used.push("KHR_lights_punctual");
        doc["extensions"] = json!({"KHR_lights_punctual": {"lights": lights}});
    }
    doc["extensionsUsed"] = json!(used);
    std::fs::write(out.with_extension("bin"), &bin).map_err(|e| e.to_string())?;
    let text = serde_json::to_string(&doc).map_err(|e| e.to_string())?;
    std::fs::write(out, text).map_err(|e| e.to_string())
}

/// glTF light colours are in [0, 1] with the magnitude in `intensity`.
fn colour_and_scale(c: Vec3) -> ([f32; 3], f32) {
    let m = c.max_element();
    if m > 0.0 {
        ((c / m).to_array(), m)
    } else {
        ([1.0; 3], 0.0)
    }
}
