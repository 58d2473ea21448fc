//! Helpers shared by the integration tests.
#![allow(dead_code)]

use glam::{Vec2, Vec3, Vec4};
use lodestar::config::{Config, ConfigBuilder};
use lodestar::film::Film;
use lodestar::render::{self, RenderControl};
use lodestar::scene::{Camera, Material, Mesh, Scene, Triangle};
use std::path::{Path, PathBuf};

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The shared reference scenes (`../shared/scenes` beside the repository).
pub fn shared_scenes() -> PathBuf {
    repo().join("../shared/scenes")
}

/// A config for `gltf` with `sets` applied (`section.key=value`).
pub fn config_for(gltf: &Path, sets: &[&str]) -> Config {
    let mut b = ConfigBuilder::new();
    b.set(&format!("scene.file=\"{}\"", gltf.display()))
        .unwrap();
    for s in sets {
        b.set(s).unwrap();
    }
    b.build().unwrap()
}

pub fn render_config(config: &Config) -> Film {
    let prepared = render::prepare(config).unwrap();
    let r = render::render(&prepared, config, RenderControl::quiet());
    assert!(r.error.is_none(), "{:?}", r.error);
    r.film
}

pub fn render_scene(scene: Scene, config: &Config) -> Film {
    let prepared = render::prepare_scene(scene, config, Default::default()).unwrap();
    let r = render::render(&prepared, config, RenderControl::quiet());
    assert!(r.error.is_none(), "{:?}", r.error);
    r.film
}

/// Appends one vertex (no tangent) to `mesh`; returns its index.
pub fn push_vertex(mesh: &mut Mesh, p: Vec3, n: Vec3, uv: Vec2) -> u32 {
    mesh.positions.push(p);
    mesh.normals.push(n);
    mesh.uvs.push(uv);
    mesh.tangents.push(Vec4::ZERO);
    (mesh.positions.len() - 1) as u32
}

/// Appends the triangle `corners` (no shading attributes) to `mesh`.
pub fn add_triangle(mesh: &mut Mesh, corners: [Vec3; 3], material: u32) {
    let v = corners.map(|p| push_vertex(mesh, p, Vec3::ZERO, Vec2::ZERO));
    mesh.triangles.push(Triangle {
        v,
        material,
        flags: 0,
    });
}

/// Appends the quad `corners` (in order around it, no shading attributes) to `mesh`, wound so
/// that its geometric normal is `facing`.
pub fn add_quad(mesh: &mut Mesh, corners: [Vec3; 4], facing: Vec3, material: u32) {
    let n = (corners[1] - corners[0]).cross(corners[2] - corners[0]);
    let [a, b, c, d] = corners;
    let (t0, t1) = if n.dot(facing) > 0.0 {
        ([a, b, c], [a, c, d])
    } else {
        ([a, c, b], [a, d, c])
    };
    add_triangle(mesh, t0, material);
    add_triangle(mesh, t1, material);
}

/// A unit sphere of material 0 (32 × 64 facets, smooth normals) in a uniform environment of
/// radiance 0.5, seen from 3.5 away: a white furnace when the material conserves energy.
pub fn sphere_in_furnace(m: Material) -> Scene {
    let mut mesh = Mesh::default();
    add_sphere(&mut mesh, Vec3::ZERO, 1.0, 0, 32, 64);
    let cam = Camera::look_at(
        "c".into(),
        Vec3::new(0.0, 0.0, 3.5),
        Vec3::ZERO,
        Vec3::Y,
        0.8,
    );
    let mut s = scene_with(mesh, vec![m, Material::default()], cam);
    s.environment = Some(lodestar::scene::Environment::Constant(Vec3::splat(0.5)));
    s
}

/// Appends a UV sphere to `mesh` with smooth normals.
pub fn add_sphere(
    mesh: &mut Mesh,
    centre: Vec3,
    radius: f32,
    material: u32,
    rings: u32,
    segments: u32,
) {
    let base = mesh.positions.len() as u32;
    for i in 0..=rings {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..=segments {
            let phi = 2.0 * std::f32::consts::PI * j as f32 / segments as f32;
            let n = Vec3::new(
                theta.sin() * phi.cos(),
                theta.cos(),
                theta.sin() * phi.sin(),
            );
            let uv = Vec2::new(j as f32 / segments as f32, i as f32 / rings as f32);
            push_vertex(mesh, centre + n * radius, n, uv);
        }
    }
    let stride = segments + 1;
    for i in 0..rings {
        for j in 0..segments {
            let a = base + i * stride + j;
            let b = a + stride;
            // Counter-clockwise seen from outside.
            for v in [[a, a + 1, b], [a + 1, b + 1, b]] {
                let t = Triangle {
                    v,
                    material,
                    flags: lodestar::scene::mesh::flags::NORMALS,
                };
                let p = [
                    mesh.positions[v[0] as usize],
                    mesh.positions[v[1] as usize],
                    mesh.positions[v[2] as usize],
                ];
                if (p[1] - p[0]).cross(p[2] - p[0]).length_squared() > 0.0 {
                    mesh.triangles.push(t);
                }
            }
        }
    }
}

pub fn lambert(albedo: Vec3) -> Material {
    Material {
        name: "lambert".into(),
        base_color: albedo.extend(1.0),
        metallic: 0.0,
        roughness: 1.0,
        specular_factor: 0.0,
        double_sided: true,
        ..Material::default()
    }
}

pub fn scene_with(mesh: Mesh, materials: Vec<Material>, camera: Camera) -> Scene {
    Scene {
        mesh,
        materials,
        textures: Vec::new(),
        cameras: vec![camera],
        punctual_lights: Vec::new(),
        environment: None,
        world_offset: Vec3::ZERO,
        report: Default::default(),
    }
}

/// Block means and block variances of the means (pixels grouped `b`×`b`), for statistical
/// comparisons that are close to Gaussian even where single pixels are heavy-tailed. The means
/// are the image's ([`Film::estimate`]: stage-weighted in a learning render); the variances
/// are the plain means', which near-optimal inverse-variance weights only lower (the z-scores
/// of a weighted image are then, if anything, a little small).
pub fn blocks(film: &Film, b: u32) -> Vec<(Vec3, Vec3)> {
    let image = film.estimate();
    let (bw, bh) = (film.width / b, film.height / b);
    let mut out = Vec::new();
    for by in 0..bh {
        for bx in 0..bw {
            let mut m = Vec3::ZERO;
            let mut v = Vec3::ZERO;
            for y in by * b..(by + 1) * b {
                for x in bx * b..(bx + 1) * b {
                    let i = (y * film.width + x) as usize;
                    m += image[i];
                    v += film.pixels[i].variance_of_mean();
                }
            }
            let n = (b * b) as f32;
            out.push((m / n, v / (n * n)));
        }
    }
    out
}

pub fn film_rgb(film: &Film) -> Vec<Vec3> {
    film.estimate()
}

/// Compares two films block by block (8×8 pixels: block means are close to Gaussian even
/// where single pixels are heavy-tailed) with the variance both films measured themselves.
/// Asserts that the normalised differences look like a standard normal: mean of z² near 1 and
/// no block beyond 6σ; and that the image means agree within 1%.
pub fn assert_same_image(a: &lodestar::film::Film, b: &lodestar::film::Film, what: &str) {
    assert_same_blocks(a, b, what);
    let (ma, mb) = (a.mean(), b.mean());
    assert!(
        (ma - mb).abs().max_element() < 0.01 * ma.max_element().max(1e-3),
        "{what}: means {ma} vs {mb}"
    );
}

/// The block part of [`assert_same_image`].
pub fn assert_same_blocks(a: &lodestar::film::Film, b: &lodestar::film::Film, what: &str) {
    let ba = blocks(a, 8);
    let bb = blocks(b, 8);
    let mut z2_sum = 0.0f64;
    let mut n = 0usize;
    let mut worst = 0.0f64;
    for ((ma, va), (mb, vb)) in ba.iter().zip(&bb) {
        for c in 0..3 {
            let var = (va[c] + vb[c]) as f64;
            if var <= 1e-14 {
                assert!(
                    (ma[c] - mb[c]).abs() < 1e-5,
                    "{what}: noiseless blocks differ: {} vs {}",
                    ma[c],
                    mb[c]
                );
                continue;
            }
            let z = (ma[c] - mb[c]) as f64 / var.sqrt();
            z2_sum += z * z;
            worst = worst.max(z.abs());
            n += 1;
        }
    }
    let mean_z2 = z2_sum / n as f64;
    eprintln!("{what}: {n} block-channels, mean z² {mean_z2:.3}, worst |z| {worst:.2}");
    // Variance estimates from finite samples make z slightly heavier-tailed than normal; a
    // biased estimator shifts mean z² far above 1.
    assert!(mean_z2 < 1.6, "{what}: mean z² = {mean_z2}");
    assert!(worst < 6.0, "{what}: a block differs by {worst} σ");
}

/// The standard error of a film's mean (per channel), from its pixels' variances.
pub fn standard_error_of_mean(film: &lodestar::film::Film) -> glam::DVec3 {
    let n = film.pixels.len().max(1) as f64;
    let v: glam::DVec3 = film
        .pixels
        .iter()
        .map(|p| p.variance_of_mean().as_dvec3())
        .sum();
    (v / (n * n)).map(f64::sqrt)
}

/// [`assert_same_image`] for scenes whose whole-image mean is too noisy for a fixed 1%
/// tolerance: the blocks as there, and the image means within 4 standard errors.
pub fn assert_same_image_z(a: &lodestar::film::Film, b: &lodestar::film::Film, what: &str) {
    let (ma, mb) = (a.mean().as_dvec3(), b.mean().as_dvec3());
    let se =
        (standard_error_of_mean(a).powf(2.0) + standard_error_of_mean(b).powf(2.0)).map(f64::sqrt);
    let z = (ma - mb) / se.max(glam::DVec3::splat(1e-12));
    eprintln!("{what}: means {ma:.4} vs {mb:.4}, z {z:.2}");
    assert!(
        z.abs().max_element() < 4.0,
        "{what}: means {ma} vs {mb} differ by {z} σ"
    );
    assert_same_blocks(a, b, what);
}

/// Mitsuba 3's own relMSE at 256 spp for a shared scene, from `figures.tsv`.
pub fn mitsuba_figure(scene: &str) -> f64 {
    let text = std::fs::read_to_string(shared_scenes().join("figures.tsv")).expect("figures.tsv");
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            (f.first() == Some(&scene)).then(|| f[2].trim().parse::<f64>().unwrap())
        })
        .unwrap_or_else(|| panic!("{scene} not in figures.tsv"))
}

/// The RGB of an EXR as bits, for exact comparisons.
pub fn exr_bits(path: &Path) -> Vec<u32> {
    let (_, _, px) = lodestar::film::output::read_exr_rgb(path).unwrap();
    px.iter()
        .flat_map(|p| p.to_array().map(f32::to_bits))
        .collect()
}

/// Renders `scene` with the CLI three ways, with `args` each time: `full` spp in one go, `part`
/// spp with a checkpoint, and that checkpoint resumed to `full` spp. Returns the images
/// (full, part, resumed) written in `dir`, named by `tag`.
pub fn render_and_resume(
    dir: &Path,
    scene: &Path,
    args: &[&str],
    (part, full): (u32, u32),
    tag: &str,
) -> (PathBuf, PathBuf, PathBuf) {
    let bin = env!("CARGO_BIN_EXE_lodestar");
    let out = |what: &str| dir.join(format!("{what}_{tag}.exr"));
    let (full_exr, part_exr, resumed_exr) = (out("full"), out("part"), out("resumed"));
    let ckpt = dir.join(format!("c_{tag}.ckpt"));
    let run = |extra: Vec<String>| {
        let o = std::process::Command::new(bin)
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let with = |mut v: Vec<String>| {
        v.extend(args.iter().map(|a| a.to_string()));
        v
    };
    let s = |p: &Path| p.display().to_string();
    run(with(vec![
        "render".into(),
        s(scene),
        "--spp".into(),
        full.to_string(),
        "--out".into(),
        s(&full_exr),
    ]));
    run(with(vec![
        "render".into(),
        s(scene),
        "--spp".into(),
        part.to_string(),
        "--out".into(),
        s(&part_exr),
        "--checkpoint".into(),
        s(&ckpt),
    ]));
    run(vec![
        "render".into(),
        "--resume".into(),
        s(&ckpt),
        "--spp".into(),
        full.to_string(),
        "--out".into(),
        s(&resumed_exr),
        "-q".into(),
    ]);
    (full_exr, part_exr, resumed_exr)
}
