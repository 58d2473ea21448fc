//! Deterministic procedural scenes for benchmarks and tests: large triangle counts and large
//! emitter counts without shipping big files. The same `(size, seed)` always gives the same
//! scene, bit for bit.
//!
//! Test machinery, not part of the renderer: built for the crate's own tests and with the
//! `test-support` feature (which the integration tests, benches and `export_scene` get).

use super::mesh::flags;
use super::{Camera, LoadReport, Material, Mesh, PunctualLight, Scene, Triangle};
use glam::{Vec2, Vec3, Vec4};
use rand::{RngExt, SeedableRng, rngs::SmallRng};

/// A pure Lambertian material (no specular layer), double-sided.
fn lambertian(name: &str, albedo: Vec3) -> Material {
    Material {
        name: name.into(),
        metallic: 0.0,
        roughness: 1.0,
        specular_factor: 0.0,
        double_sided: true,
        base_color: albedo.extend(1.0),
        ..Material::default()
    }
}

/// A black Lambertian emitter of radiance `emissive`.
fn emitter(name: &str, emissive: Vec3, double_sided: bool) -> Material {
    Material {
        emissive,
        double_sided,
        ..lambertian(name, Vec3::ZERO)
    }
}

/// A smooth random displacement: a sum of a few sinusoids with random wave vectors.
struct Wobble {
    waves: [(Vec3, f32, f32); 3],
}

impl Wobble {
    /// Waves of frequency (radians per unit) in `freq` and total amplitude about `amp`.
    fn new(rng: &mut SmallRng, freq: (f32, f32), amp: f32) -> Self {
        let waves = std::array::from_fn(|_| {
            let k = random_unit(rng) * (freq.0 + (freq.1 - freq.0) * rng.random::<f32>());
            let phase = rng.random::<f32>() * std::f32::consts::TAU;
            (k, phase, amp * (0.2 + 0.4 * rng.random::<f32>()))
        });
        Self { waves }
    }

    #[inline]
    fn at(&self, p: Vec3) -> f32 {
        self.waves
            .iter()
            .map(|&(k, phase, a)| a * (k.dot(p) + phase).sin())
            .sum()
    }
}

/// A uniformly distributed unit vector.
fn random_unit(rng: &mut SmallRng) -> Vec3 {
    let z = 2.0 * rng.random::<f32>() - 1.0;
    let phi = rng.random::<f32>() * std::f32::consts::TAU;
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Two unit vectors completing `n` to a right-handed frame (u × v = n).
fn frame(n: Vec3) -> (Vec3, Vec3) {
    let u = n.any_orthonormal_vector();
    (u, n.cross(u))
}

/// Appends the triangles of a `k`×`k`-quad grid whose vertices were just pushed row by row
/// starting at index `base` (vertex (i, j) at `base + j·(k+1) + i`). The winding follows
/// (∂/∂i × ∂/∂j).
fn push_grid_triangles(mesh: &mut Mesh, base: u32, k: u32, material: u32) {
    let f = flags::NORMALS;
    for j in 0..k {
        for i in 0..k {
            let v00 = base + j * (k + 1) + i;
            let v10 = v00 + 1;
            let v01 = v00 + k + 1;
            let v11 = v01 + 1;
            mesh.triangles.push(Triangle {
                v: [v00, v10, v11],
                material,
                flags: f,
            });
            mesh.triangles.push(Triangle {
                v: [v00, v11, v01],
                material,
                flags: f,
            });
        }
    }
}

/// A displaced sphere of radius `radius` built from a cube with `k`×`k` quads per face
/// projected outwards (12·k² triangles, none degenerate, outward winding).
fn push_sphere(
    mesh: &mut Mesh,
    rng: &mut SmallRng,
    centre: Vec3,
    radius: f32,
    k: u32,
    material: u32,
) {
    // (face normal, u, v) with u × v = normal, so the grid winding faces outwards.
    const FACES: [(Vec3, Vec3, Vec3); 6] = [
        (Vec3::X, Vec3::Y, Vec3::Z),
        (Vec3::NEG_X, Vec3::Z, Vec3::Y),
        (Vec3::Y, Vec3::Z, Vec3::X),
        (Vec3::NEG_Y, Vec3::X, Vec3::Z),
        (Vec3::Z, Vec3::X, Vec3::Y),
        (Vec3::NEG_Z, Vec3::Y, Vec3::X),
    ];
    let wobble = Wobble::new(rng, (2.0, 7.0), 0.15);
    for (n, u, v) in FACES {
        let base = mesh.positions.len() as u32;
        for j in 0..=k {
            for i in 0..=k {
                let s = 2.0 * i as f32 / k as f32 - 1.0;
                let t = 2.0 * j as f32 / k as f32 - 1.0;
                let d = (n + u * s + v * t).normalize();
                mesh.positions
                    .push(centre + d * radius * (1.0 + wobble.at(d)));
            }
        }
        push_grid_triangles(mesh, base, k, material);
    }
}

/// A displaced square patch of side `size` centred at `centre` with normal `n`, `k`×`k` quads
/// (2·k² triangles).
fn push_patch(
    mesh: &mut Mesh,
    wobble: &Wobble,
    centre: Vec3,
    n: Vec3,
    size: f32,
    k: u32,
    material: u32,
) {
    let (u, v) = frame(n);
    let base = mesh.positions.len() as u32;
    for j in 0..=k {
        for i in 0..=k {
            let s = (i as f32 / k as f32 - 0.5) * size;
            let t = (j as f32 / k as f32 - 0.5) * size;
            let h = wobble.at(Vec3::new(s, t, 0.0));
            mesh.positions.push(centre + u * s + v * t + n * h);
        }
    }
    push_grid_triangles(mesh, base, k, material);
}

/// Fills `mesh.normals` with area-weighted vertex normals and the other attributes with zeros.
fn finish_attributes(mesh: &mut Mesh) {
    let mut normals = vec![Vec3::ZERO; mesh.positions.len()];
    for t in &mesh.triangles {
        let [a, b, c] = t.v.map(|i| mesh.positions[i as usize]);
        let n = (b - a).cross(c - a);
        for &i in &t.v {
            normals[i as usize] += n;
        }
    }
    for n in &mut normals {
        *n = n.normalize_or_zero();
    }
    mesh.normals = normals;
    mesh.uvs = vec![Vec2::ZERO; mesh.positions.len()];
    mesh.tangents = vec![Vec4::ZERO; mesh.positions.len()];
}

/// Keeps the first `n` triangles and drops the vertices past the last one they use (the
/// geometry is emitted object by object, so that tail is unused).
fn truncate_triangles(mesh: &mut Mesh, n: usize) {
    mesh.triangles.truncate(n);
    let used = mesh
        .triangles
        .iter()
        .flat_map(|t| t.v)
        .max()
        .map_or(0, |m| m as usize + 1);
    mesh.positions.truncate(used);
}

fn shrink(mesh: &mut Mesh) {
    mesh.positions.shrink_to_fit();
    mesh.normals.shrink_to_fit();
    mesh.uvs.shrink_to_fit();
    mesh.tangents.shrink_to_fit();
    mesh.triangles.shrink_to_fit();
}

fn scene_of(mesh: Mesh, materials: Vec<Material>, camera: Camera) -> Scene {
    Scene {
        mesh,
        materials,
        textures: Vec::new(),
        cameras: vec![camera],
        punctual_lights: Vec::new(),
        environment: None,
        world_offset: Vec3::ZERO,
        report: LoadReport::default(),
    }
}

/// A scene of exactly `n_triangles.max(2)` small triangles that looks like real geometry:
/// a displaced terrain (about a tenth of the triangles) under hundreds of displaced spheres
/// (cube-mapped, 12·k² triangles each) and randomly oriented displaced grid patches, all with
/// shared vertices and shading normals, in four Lambertian colours, lit by one emissive quad
/// (the last 2 triangles) above them, with one camera. The box the objects fill grows with
/// the cube root of the triangle count, so the density of geometry stays about the same.
pub fn triangle_soup_scene(n_triangles: usize, seed: u64) -> Scene {
    let mut rng = SmallRng::seed_from_u64(seed);
    let geometry = n_triangles.saturating_sub(2);
    let mut materials: Vec<Material> = (0..4)
        .map(|i| {
            let albedo =
                Vec3::new(rng.random(), rng.random(), rng.random()) * 0.6 + Vec3::splat(0.2);
            lambertian(&format!("diffuse {i}"), albedo)
        })
        .collect();

    // About 1800 triangles per object on average (see the k ranges below).
    let objects = geometry as f32 * 0.9 / 1800.0 + 1.0;
    let half = 1.5 * objects.cbrt();
    let mut mesh = Mesh::default();
    mesh.triangles.reserve(geometry + 5000);
    mesh.positions.reserve(geometry / 2 + 5000);

    // The terrain under the objects.
    let floor_k = ((geometry as f32 * 0.1 / 2.0).sqrt() as u32).max(1);
    let terrain = Wobble::new(&mut rng, (0.2, 0.8), 0.05 * half);
    push_patch(
        &mut mesh,
        &terrain,
        Vec3::new(0.0, -half, 0.0),
        Vec3::Y,
        2.2 * half,
        floor_k,
        0,
    );

    while mesh.triangles.len() < geometry {
        let centre = Vec3::new(
            (2.0 * rng.random::<f32>() - 1.0) * half,
            (2.0 * rng.random::<f32>() - 1.0) * half,
            (2.0 * rng.random::<f32>() - 1.0) * half,
        );
        let material = rng.random_range(0..4u32);
        if rng.random::<f32>() < 0.6 {
            let radius = 0.3 + 0.9 * rng.random::<f32>();
            let segments = rng.random_range(6..=20);
            push_sphere(&mut mesh, &mut rng, centre, radius, segments, material);
        } else {
            let size = 0.5 + 2.0 * rng.random::<f32>();
            let wobble = Wobble::new(&mut rng, (3.0, 8.0), 0.1 * size);
            let n = random_unit(&mut rng);
            push_patch(
                &mut mesh,
                &wobble,
                centre,
                n,
                size,
                rng.random_range(12..=40),
                material,
            );
        }
    }
    truncate_triangles(&mut mesh, geometry);

    // The light: a down-facing quad above the box (two triangles, one-sided).
    let light = materials.len() as u32;
    materials.push(emitter("light", Vec3::splat(30.0), false));
    let (y, s) = (1.3 * half, 0.3 * half);
    let base = mesh.positions.len() as u32;
    mesh.positions.extend([
        Vec3::new(-s, y, -s),
        Vec3::new(s, y, -s),
        Vec3::new(s, y, s),
        Vec3::new(-s, y, s),
    ]);
    // x × (x + z) = (x + z) × z = −y: both front faces point down.
    mesh.triangles.push(Triangle {
        v: [base, base + 1, base + 2],
        material: light,
        flags: 0,
    });
    mesh.triangles.push(Triangle {
        v: [base, base + 2, base + 3],
        material: light,
        flags: 0,
    });

    finish_attributes(&mut mesh);
    shrink(&mut mesh);
    let camera = Camera::look_at(
        "procedural".into(),
        Vec3::new(1.2 * half, 0.6 * half, 2.8 * half),
        Vec3::ZERO,
        Vec3::Y,
        45f32.to_radians(),
    );
    scene_of(mesh, materials, camera)
}

/// A floor (two Lambertian triangles) with `n_emitters` tiny down-facing one-sided emissive
/// triangles at random positions and heights above it, about one per unit of floor area.
/// Their radiance has random hue and a strength spread over two decades, from a palette of
/// `min(n_emitters, 64)` emissive materials (so millions of lights don't need millions of
/// materials). The floor is the first two triangles, the emitters follow; one camera.
pub fn many_lights_scene(n_emitters: usize, seed: u64) -> Scene {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut materials = vec![lambertian("floor", Vec3::splat(0.7))];
    let palette = n_emitters.clamp(1, 64) as u32;
    for i in 0..palette {
        let hue = Vec3::new(rng.random(), rng.random(), rng.random()) + Vec3::splat(0.05);
        let colour = hue / hue.max_element();
        let strength = 10f32.powf(1.0 + 2.0 * rng.random::<f32>());
        materials.push(emitter(&format!("emitter {i}"), colour * strength, false));
    }

    let half = 0.5 * (n_emitters as f32).sqrt().max(2.0);
    let mut mesh = Mesh::default();
    mesh.positions.extend([
        Vec3::new(-half, 0.0, -half),
        Vec3::new(-half, 0.0, half),
        Vec3::new(half, 0.0, half),
        Vec3::new(half, 0.0, -half),
    ]);
    // z × (x + z) = (x + z) × x = +y: the floor faces up.
    mesh.triangles.push(Triangle {
        v: [0, 1, 2],
        material: 0,
        flags: 0,
    });
    mesh.triangles.push(Triangle {
        v: [0, 2, 3],
        material: 0,
        flags: 0,
    });

    mesh.positions.reserve(3 * n_emitters);
    mesh.triangles.reserve(n_emitters);
    const EDGE: f32 = 0.05;
    for _ in 0..n_emitters {
        let p = Vec3::new(
            (2.0 * rng.random::<f32>() - 1.0) * half,
            0.25 + 0.75 * rng.random::<f32>(),
            (2.0 * rng.random::<f32>() - 1.0) * half,
        );
        let phi = rng.random::<f32>() * std::f32::consts::TAU;
        let (ex, ez) = (
            Vec3::new(phi.cos(), 0.0, phi.sin()),
            Vec3::new(-phi.sin(), 0.0, phi.cos()),
        );
        // ex × ez = −y: the front face points down at the floor.
        let base = mesh.positions.len() as u32;
        mesh.positions.extend([p, p + ex * EDGE, p + ez * EDGE]);
        let material = 1 + rng.random_range(0..palette);
        mesh.triangles.push(Triangle {
            v: [base, base + 1, base + 2],
            material,
            flags: 0,
        });
    }

    finish_attributes(&mut mesh);
    shrink(&mut mesh);
    let camera = Camera::look_at(
        "procedural".into(),
        Vec3::new(0.0, 0.8 * half + 1.0, 1.6 * half + 1.0),
        Vec3::new(0.0, 0.0, -0.2 * half),
        Vec3::Y,
        50f32.to_radians(),
    );
    scene_of(mesh, materials, camera)
}

/// Appends a flat quad with corners `o`, `o + u`, `o + u + v`, `o + v` (two triangles, front
/// face along u × v).
fn push_quad(mesh: &mut Mesh, o: Vec3, u: Vec3, v: Vec3, material: u32) {
    let base = mesh.positions.len() as u32;
    mesh.positions.extend([o, o + u, o + u + v, o + v]);
    for tri in [[base, base + 1, base + 2], [base, base + 2, base + 3]] {
        mesh.triangles.push(Triangle {
            v: tri,
            material,
            flags: 0,
        });
    }
}

/// Appends an axis-aligned box from `lo` to `hi` with outward-facing quads.
fn push_box(mesh: &mut Mesh, lo: Vec3, hi: Vec3, material: u32) {
    let d = hi - lo;
    let (x, y, z) = (Vec3::X * d.x, Vec3::Y * d.y, Vec3::Z * d.z);
    push_quad(mesh, lo, z, y, material); // −x
    push_quad(mesh, lo + x, y, z, material); // +x
    push_quad(mesh, lo, x, z, material); // −y
    push_quad(mesh, lo + y, z, x, material); // +y
    push_quad(mesh, lo, y, x, material); // −z
    push_quad(mesh, lo + z, x, y, material); // +z
}

/// The adversarial scene of adjoint-driven splitting: a tiny, very bright emitter (a
/// 1 cm² quad of radiance 10⁵ under the ceiling of a closed grey box) seen through a
/// near-mirror metal floor (roughness 0.05) at a grazing angle, so the learned adjoint
/// estimates are far off where the light's glossy reflection is (few samples find it) and
/// a policy that trusts them would split paths without end. One camera.
pub fn glossy_spark_scene() -> Scene {
    let mut materials = vec![
        lambertian("walls", Vec3::splat(0.6)),
        Material {
            name: "mirror-ish floor".into(),
            metallic: 1.0,
            roughness: 0.05,
            double_sided: true,
            base_color: Vec3::splat(0.95).extend(1.0),
            ..Material::default()
        },
    ];
    materials.push(emitter("spark", Vec3::splat(1e5), true));
    let mut mesh = Mesh::default();
    // The box [−2, 2] × [0, 2] × [−2, 2], walls facing in (the box's quads face out, and the
    // walls are two-sided).
    push_box(
        &mut mesh,
        Vec3::new(-2.0, 0.0, -2.0),
        Vec3::new(2.0, 2.0, 2.0),
        0,
    );
    // The floor, slightly above the box's bottom, facing up: z × x = +y.
    push_quad(
        &mut mesh,
        Vec3::new(-1.99, 0.001, -1.99),
        Vec3::Z * 3.98,
        Vec3::X * 3.98,
        1,
    );
    // The spark: 1 cm on a side, facing down (x × z = −y), near the back of the ceiling.
    push_quad(
        &mut mesh,
        Vec3::new(-0.005, 1.9, -1.2),
        Vec3::X * 0.01,
        Vec3::Z * 0.01,
        2,
    );
    finish_attributes(&mut mesh);
    shrink(&mut mesh);
    let camera = Camera::look_at(
        "procedural".into(),
        Vec3::new(0.0, 0.4, 1.9),
        Vec3::new(0.0, 0.2, -1.0),
        Vec3::Y,
        50f32.to_radians(),
    );
    scene_of(mesh, materials, camera)
}

/// A colour of random hue with maximum component 1.
fn random_hue(rng: &mut SmallRng) -> Vec3 {
    let hue = Vec3::new(rng.random(), rng.random(), rng.random()) + Vec3::splat(0.15);
    hue / hue.max_element()
}

/// Every kind of light the hierarchy holds, together: a floor, a back wall and a box under
/// 48 small emissive quads (random orientations, a third of them two-sided; 96 triangles),
/// 24 point lights and 24 spot lights (aimed roughly downwards, cones of 15°–60°), with one
/// camera. Light strengths are spread so that every kind matters.
pub fn mixed_lights_scene(seed: u64) -> Scene {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut materials = vec![
        lambertian("floor", Vec3::splat(0.6)),
        lambertian("wall", Vec3::new(0.5, 0.55, 0.6)),
        lambertian("box", Vec3::new(0.7, 0.45, 0.3)),
    ];
    let mut mesh = Mesh::default();
    push_quad(
        &mut mesh,
        Vec3::new(-6.0, 0.0, -6.0),
        Vec3::new(0.0, 0.0, 12.0),
        Vec3::new(12.0, 0.0, 0.0),
        0,
    );
    push_quad(
        &mut mesh,
        Vec3::new(-6.0, 0.0, -6.0),
        Vec3::new(12.0, 0.0, 0.0),
        Vec3::new(0.0, 6.0, 0.0),
        1,
    );
    push_box(
        &mut mesh,
        Vec3::new(-1.0, 0.0, -1.5),
        Vec3::new(1.0, 1.5, 0.5),
        2,
    );
    let first_emitter = materials.len() as u32;
    for i in 0..8 {
        let strength = 10f32.powf(1.0 + rng.random::<f32>());
        materials.push(emitter(
            &format!("emitter {i}"),
            random_hue(&mut rng) * strength,
            i % 3 == 0,
        ));
    }
    for _ in 0..48 {
        let c = Vec3::new(
            (2.0 * rng.random::<f32>() - 1.0) * 5.0,
            0.5 + 3.5 * rng.random::<f32>(),
            (2.0 * rng.random::<f32>() - 1.0) * 5.0,
        );
        let n = random_unit(&mut rng);
        let (u, v) = frame(n);
        let size = 0.2 + 0.3 * rng.random::<f32>();
        let m = first_emitter + rng.random_range(0..8u32);
        push_quad(&mut mesh, c - 0.5 * size * (u + v), u * size, v * size, m);
    }
    finish_attributes(&mut mesh);
    shrink(&mut mesh);
    let camera = Camera::look_at(
        "procedural".into(),
        Vec3::new(0.0, 3.0, 9.0),
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::Y,
        55f32.to_radians(),
    );
    let mut scene = scene_of(mesh, materials, camera);
    for _ in 0..24 {
        let position = Vec3::new(
            (2.0 * rng.random::<f32>() - 1.0) * 5.0,
            0.5 + 3.5 * rng.random::<f32>(),
            (2.0 * rng.random::<f32>() - 1.0) * 5.0,
        );
        let intensity = random_hue(&mut rng) * 10f32.powf(rng.random::<f32>() * 1.3 - 0.3);
        scene.punctual_lights.push(PunctualLight::Point {
            position,
            intensity,
        });
    }
    for _ in 0..24 {
        let position = Vec3::new(
            (2.0 * rng.random::<f32>() - 1.0) * 5.0,
            2.0 + 2.5 * rng.random::<f32>(),
            (2.0 * rng.random::<f32>() - 1.0) * 5.0,
        );
        // Within 60° of straight down.
        let tilt = random_unit(&mut rng) * 0.9;
        let direction = (Vec3::NEG_Y + tilt).normalize();
        let outer = (15.0 + 45.0 * rng.random::<f32>()).to_radians();
        let inner = outer * 0.8 * rng.random::<f32>();
        let intensity = random_hue(&mut rng) * 10f32.powf(0.5 + rng.random::<f32>());
        scene.punctual_lights.push(PunctualLight::Spot {
            position,
            direction,
            intensity,
            cos_inner: inner.cos(),
            cos_outer: outer.cos(),
        });
    }
    scene
}

/// A city block grid at night: Lambertian buildings (boxes 12 m square, 8–60 m tall, on a
/// 20 m grid) whose four façades carry lit windows — one-sided emissive quads 1.2 × 1.5 m
/// facing the street, warm or cool, about half of the window slots lit — plus a down-facing
/// street lamp at every block corner, on a dark ground. Exactly `n_emitters` emissive
/// triangles (rounded up to even: two per window or lamp); the grid grows until they fit,
/// filled from the centre out. The camera stands 6 m up in a central street, looking along it.
pub fn city_lights_scene(n_emitters: usize, seed: u64) -> Scene {
    let target = n_emitters.div_ceil(2) * 2;
    // About 4 × 4 × 8 lit windows of two triangles per building.
    let mut grid = ((target as f32 / 260.0).sqrt().ceil() as i32).max(2);
    loop {
        if let Some(scene) = city_of(grid, target, seed) {
            return scene;
        }
        grid += 1;
    }
}

/// The city on a `grid` × `grid` block grid, or `None` if fewer than `target` emissive
/// triangles fit.
fn city_of(grid: i32, target: usize, seed: u64) -> Option<Scene> {
    const PITCH: f32 = 20.0;
    const SIZE: f32 = 12.0;
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut materials = vec![
        lambertian("ground", Vec3::splat(0.25)),
        lambertian("facade", Vec3::new(0.55, 0.52, 0.5)),
        emitter("lamp", Vec3::new(1.0, 0.75, 0.45) * 60.0, false),
    ];
    let first_window = materials.len() as u32;
    for i in 0..16 {
        let warm = Vec3::new(
            1.0,
            0.7 + 0.2 * rng.random::<f32>(),
            0.35 + 0.3 * rng.random::<f32>(),
        );
        let cool = Vec3::new(0.6 + 0.2 * rng.random::<f32>(), 0.8, 1.0);
        let colour = if i % 3 == 0 { cool } else { warm };
        let strength = 1.0 + 5.0 * rng.random::<f32>();
        materials.push(emitter(&format!("window {i}"), colour * strength, false));
    }
    let half = 0.5 * grid as f32 * PITCH;
    let mut mesh = Mesh::default();
    push_quad(
        &mut mesh,
        Vec3::new(-half - PITCH, 0.0, -half - PITCH),
        Vec3::new(0.0, 0.0, 2.0 * half + 2.0 * PITCH),
        Vec3::new(2.0 * half + 2.0 * PITCH, 0.0, 0.0),
        0,
    );
    // Blocks from the centre out, so the camera's street is always built up.
    let mut blocks: Vec<(i32, i32)> = (0..grid * grid).map(|i| (i % grid, i / grid)).collect();
    let mid = (grid - 1) as f32 * 0.5;
    let ring = |b: &(i32, i32)| (b.0 as f32 - mid).abs().max((b.1 as f32 - mid).abs());
    blocks.sort_by(|a, b| ring(a).total_cmp(&ring(b)).then(a.cmp(b)));
    let mut emitted = 0usize;
    for &(gx, gz) in &blocks {
        let lo = Vec3::new(
            -half + gx as f32 * PITCH + 0.5 * (PITCH - SIZE),
            0.0,
            -half + gz as f32 * PITCH + 0.5 * (PITCH - SIZE),
        );
        let height = 8.0 + 52.0 * rng.random::<f32>().powf(1.5);
        push_box(&mut mesh, lo, lo + Vec3::new(SIZE, height, SIZE), 1);
        if emitted < target {
            // The lamp at the block's corner: 6 m up, facing down (X × Z = −Y).
            let c = Vec3::new(
                lo.x - 0.5 * (PITCH - SIZE),
                6.0,
                lo.z - 0.5 * (PITCH - SIZE),
            );
            push_quad(&mut mesh, c, Vec3::X * 0.6, Vec3::Z * 0.6, 2);
            emitted += 2;
        }
        // Façades: (corner, direction along the façade, outward normal).
        let facades = [
            (lo, Vec3::X, Vec3::NEG_Z),
            (lo + Vec3::new(SIZE, 0.0, SIZE), Vec3::NEG_X, Vec3::Z),
            (lo + Vec3::new(SIZE, 0.0, 0.0), Vec3::Z, Vec3::X),
            (lo + Vec3::new(0.0, 0.0, SIZE), Vec3::NEG_Z, Vec3::NEG_X),
        ];
        let floors = ((height - 2.0) / 3.5) as i32;
        for (o, along, out) in facades {
            for f in 0..floors {
                for c in 0..4 {
                    if rng.random::<f32>() < 0.5 || emitted >= target {
                        continue;
                    }
                    let corner = o
                        + along * (1.2 + 3.0 * c as f32)
                        + Vec3::Y * (2.0 + 3.5 * f as f32)
                        + out * 0.02;
                    // The front face (u × v) must point out of the building.
                    let (u, v) = (along * 1.2, Vec3::Y * 1.5);
                    let (u, v) = if u.cross(v).dot(out) > 0.0 {
                        (u, v)
                    } else {
                        (v, u)
                    };
                    let m = first_window + rng.random_range(0..16u32);
                    push_quad(&mut mesh, corner, u, v, m);
                    emitted += 2;
                }
            }
        }
    }
    if emitted < target {
        return None;
    }
    finish_attributes(&mut mesh);
    shrink(&mut mesh);
    // The street west of the central block column, looking north along it.
    let street = -half + PITCH * (grid / 2) as f32;
    let camera = Camera::look_at(
        "procedural".into(),
        Vec3::new(street, 6.0, half - 2.0),
        Vec3::new(street + 0.1 * half, 12.0, -half),
        Vec3::Y,
        60f32.to_radians(),
    );
    Some(scene_of(mesh, materials, camera))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn normal(mesh: &Mesh, i: usize) -> Vec3 {
        let [a, b, c] = mesh.vertices(i);
        (b - a).cross(c - a)
    }

    #[test]
    fn triangle_soup_has_the_requested_size_and_sane_geometry() {
        for &n in &[2usize, 3, 100, 20_000] {
            let scene = triangle_soup_scene(n, 7);
            let mesh = &scene.mesh;
            assert_eq!(mesh.triangles.len(), n, "n = {n}");
            assert_eq!(mesh.normals.len(), mesh.positions.len());
            assert_eq!(mesh.uvs.len(), mesh.positions.len());
            assert_eq!(mesh.tangents.len(), mesh.positions.len());
            let (lo, hi) = mesh.bounds();
            assert!(
                lo.is_finite() && hi.is_finite() && (hi - lo).min_element() >= 0.0,
                "{lo} {hi}"
            );
            assert!(
                mesh.triangles
                    .iter()
                    .all(|t| t.v.iter().all(|&i| (i as usize) < mesh.positions.len()))
            );
            for i in 0..mesh.triangles.len() {
                assert!(mesh.area(i) > 0.0, "triangle {i} of {n} is degenerate");
            }
            let emitters = scene.emissive_triangles();
            assert_eq!(emitters, vec![n - 2, n - 1]);
            for &i in &emitters {
                assert!(
                    normal(mesh, i).normalize().dot(Vec3::NEG_Y) > 0.99,
                    "the light faces down"
                );
            }
            assert!(camera_sees_bounds(&scene));
        }
        // Shared vertices: far fewer vertices than 3 per triangle.
        let scene = triangle_soup_scene(20_000, 7);
        assert!(scene.mesh.positions.len() < scene.mesh.triangles.len());
    }

    #[test]
    fn scenes_are_deterministic_per_seed() {
        let (a, b, c) = (
            triangle_soup_scene(5000, 1),
            triangle_soup_scene(5000, 1),
            triangle_soup_scene(5000, 2),
        );
        assert_eq!(a.mesh.positions, b.mesh.positions);
        assert_eq!(a.mesh.triangles, b.mesh.triangles);
        assert_ne!(a.mesh.positions, c.mesh.positions);
        let (a, b) = (many_lights_scene(300, 5), many_lights_scene(300, 5));
        assert_eq!(a.mesh.positions, b.mesh.positions);
        assert_eq!(a.mesh.triangles, b.mesh.triangles);
    }

    #[test]
    fn many_lights_has_one_light_per_emitter() {
        for &n in &[1usize, 10, 1000] {
            let scene = many_lights_scene(n, 3);
            let mesh = &scene.mesh;
            assert_eq!(mesh.triangles.len(), n + 2);
            let (lo, hi) = mesh.bounds();
            assert!(lo.is_finite() && hi.is_finite());
            // The two floor triangles first, then exactly the n emitters.
            assert_eq!(scene.emissive_triangles(), (2..n + 2).collect::<Vec<_>>());
            for i in 2..n + 2 {
                assert!(mesh.area(i) > 0.0);
                assert!(
                    normal(mesh, i).normalize().dot(Vec3::NEG_Y) > 0.99,
                    "emitter {i} faces down"
                );
                assert!(mesh.vertices(i).iter().all(|p| p.y > 0.0));
            }
            assert_eq!(crate::light::LightSet::build(&scene).len(), n);
            assert!(camera_sees_bounds(&scene));
        }
    }

    #[test]
    fn city_has_the_requested_emitters_facing_out_of_their_buildings() {
        for &n in &[10usize, 1001, 10_000] {
            let scene = city_lights_scene(n, 4);
            let mesh = &scene.mesh;
            let emissive = scene.emissive_triangles();
            assert_eq!(emissive.len(), n.div_ceil(2) * 2, "n = {n}");
            for &i in &emissive {
                assert!(mesh.area(i) > 0.0);
                let nrm = normal(mesh, i).normalize();
                let [a, b, c] = mesh.vertices(i);
                let centre = (a + b + c) / 3.0;
                if (centre.y - 6.0).abs() < 1e-4 && nrm.y < -0.99 {
                    continue; // a street lamp, facing down
                }
                assert!(nrm.y.abs() < 1e-4, "windows are vertical");
                // The building behind a window lies on the side opposite its normal.
                let behind = centre - nrm * 0.5;
                // The ground's first corner is (−half − 20, 0, −half − 20); blocks start at
                // −half on a 20 m pitch and the building fills 4..16 m of each.
                let origin = mesh.positions[0].x + 20.0;
                let block = |v: f32| (v - origin).rem_euclid(20.0);
                let (bx, bz) = (block(behind.x), block(behind.z));
                assert!(
                    (4.0..=16.0).contains(&bx) && (4.0..=16.0).contains(&bz),
                    "window {i} at {centre} faces into its building ({nrm})"
                );
            }
            assert!(camera_sees_bounds(&scene));
        }
        let (a, b) = (city_lights_scene(500, 2), city_lights_scene(500, 2));
        assert_eq!(a.mesh.positions, b.mesh.positions);
    }

    #[test]
    fn mixed_lights_has_every_kind() {
        let scene = mixed_lights_scene(1);
        let emissive = scene.emissive_triangles().len();
        assert_eq!(emissive, 96);
        let spots = scene
            .punctual_lights
            .iter()
            .filter(|l| matches!(l, PunctualLight::Spot { .. }))
            .count();
        assert_eq!((scene.punctual_lights.len(), spots), (48, 24));
        assert!(
            scene
                .materials
                .iter()
                .any(|m| m.is_emissive() && m.double_sided)
        );
        assert_eq!(crate::light::LightSet::build(&scene).len(), 144);
        assert!(camera_sees_bounds(&scene));
    }

    /// Is the centre of the bounds in front of the first camera?
    fn camera_sees_bounds(scene: &Scene) -> bool {
        let (lo, hi) = scene.mesh.bounds();
        let c = &scene.cameras[0];
        (0.5 * (lo + hi) - c.origin).dot(c.forward) > 0.0
    }
}
