//! The light selection strategies `uniform`, `power` and `bvh` are different estimators of the
//! same image: rendered with independent seeds they agree within the noise each film measures
//! itself (8×8-pixel blocks, and the whole-image mean within 4 standard errors), on the shared `many_lights` scene (2048 one-sided emitters) and on a procedural
//! scene that mixes area, point and spot lights.

mod common;
use common::*;
use lodestar::config::Config;
use lodestar::light::LightSamplerKind;

const SAMPLERS: [LightSamplerKind; 3] = [
    LightSamplerKind::Uniform,
    LightSamplerKind::Power,
    LightSamplerKind::Bvh,
];

fn small_config(spp: u32) -> Config {
    let mut c = Config::default();
    c.render.width = 64;
    c.render.height = 64;
    c.render.spp = spp;
    c.integrator.max_depth = 6;
    c
}

/// Renders with each sampler (own seed each) and compares every pair.
fn three_samplers(render: impl Fn(&Config) -> lodestar::film::Film, config: &Config, label: &str) {
    let films: Vec<_> = SAMPLERS
        .iter()
        .enumerate()
        .map(|(i, &kind)| {
            let mut c = config.clone();
            c.integrator.light_sampler = kind;
            c.render.seed = 200 + i as u64;
            render(&c)
        })
        .collect();
    assert_same_image_z(&films[0], &films[2], &format!("{label}: uniform vs bvh"));
    assert_same_image_z(&films[1], &films[2], &format!("{label}: power vs bvh"));
    assert_same_image_z(&films[0], &films[1], &format!("{label}: uniform vs power"));
}

#[test]
fn samplers_agree_on_the_shared_many_lights_scene() {
    let gltf = shared_scenes().join("many_lights/many_lights.gltf");
    let mut config = small_config(384);
    config.scene.file = gltf.to_string_lossy().to_string();
    three_samplers(render_config, &config, "many_lights");
}

#[test]
fn samplers_agree_with_area_point_and_spot_lights() {
    let config = small_config(256);
    three_samplers(
        |c| render_scene(lodestar::scene::procedural::mixed_lights_scene(1), c),
        &config,
        "mixed lights",
    );
}
