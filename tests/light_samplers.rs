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

/// `auto` chooses by the pilot's cost × second moment, not by the light count: not the
/// hierarchy in the closed box of 12 uniform emitters (`furnace_closed`, where it costs more
/// and gains nothing), the hierarchy among 2048 small emitters (`many_lights`) and among the
/// 4 of `easy_background`, whose one-sided backdrop `power` samples from behind. An explicit
/// strategy is taken as given, with no pilot.
#[test]
fn auto_chooses_by_cost_and_second_moment() {
    let scenes = [
        (
            shared_scenes().join("furnace_closed/furnace_closed.gltf"),
            false,
        ),
        (shared_scenes().join("many_lights/many_lights.gltf"), true),
        (repo().join("scenes/easy_background.gltf"), true),
    ];
    for (gltf, want_bvh) in scenes {
        let p = lodestar::render::prepare(&config_for(&gltf, &[])).unwrap();
        let choice = p.light_choice.as_ref().expect("auto makes a choice");
        assert_eq!(
            choice.kind == LightSamplerKind::Bvh,
            want_bvh,
            "{}: {choice}",
            gltf.display()
        );
        assert_eq!(p.light_sampler.name(), choice.kind.name());
        assert_eq!(choice.candidates.len(), 3, "{choice}");
        for kind in SAMPLERS {
            let set = format!("integrator.light_sampler=\"{}\"", kind.name());
            let p = lodestar::render::prepare(&config_for(&gltf, &[&set])).unwrap();
            assert!(p.light_choice.is_none());
            assert_eq!(p.light_sampler.name(), kind.name());
        }
    }
}

/// The procedural city (4000 emissive windows and lamps, a camera in a street) gets the
/// hierarchy: a many-lights scene made in code, not only the shared one.
#[test]
fn auto_takes_the_hierarchy_in_the_procedural_city() {
    let scene = lodestar::scene::procedural::city_lights_scene(4000, 1);
    let p = lodestar::render::prepare_scene(scene, &small_config(1), Default::default()).unwrap();
    let choice = p.light_choice.as_ref().unwrap();
    assert_eq!(choice.kind, LightSamplerKind::Bvh, "{choice}");
}

/// A render with `auto` is the render with the strategy it chose, pixel for pixel: the pilot
/// changes which sampler is built, never how it samples.
#[test]
fn auto_renders_exactly_what_its_choice_renders() {
    let gltf = shared_scenes().join("furnace_closed/furnace_closed.gltf");
    let mut config = small_config(4);
    config.scene.file = gltf.to_string_lossy().to_string();
    let chosen = lodestar::render::prepare(&config)
        .unwrap()
        .light_choice
        .unwrap()
        .kind;
    let auto = render_config(&config);
    config.integrator.light_sampler = chosen;
    let explicit = render_config(&config);
    assert_eq!(film_rgb(&auto), film_rgb(&explicit));
}
