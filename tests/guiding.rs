//! Path guiding and adjoint-driven roulette and splitting: both stay unbiased (they converge
//! to the plain path tracer's image and to analytic values), are deterministic whatever the
//! thread count, resume from a checkpoint to the same image, and stay bounded in work.

mod common;
use common::*;
use lodestar::config::Config;
use lodestar::film::Film;

fn shared(scene: &str, sets: &[&str]) -> Config {
    config_for(&shared_scenes().join(format!("{scene}/{scene}.gltf")), sets)
}

fn render(config: &Config) -> (Film, lodestar::render::RenderStats) {
    let prepared = lodestar::render::prepare(config).unwrap();
    let r = lodestar::render::render(&prepared, config, lodestar::render::RenderControl::quiet());
    assert!(r.error.is_none(), "{:?}", r.error);
    (r.film, r.stats)
}

/// The combinations the comparisons run.
const VARIANTS: [(&str, &[&str]); 7] = [
    (
        "guided",
        &["guiding.enabled=true", "guiding.selection=\"fixed\""],
    ),
    (
        "guided with parallax",
        &[
            "guiding.enabled=true",
            "guiding.selection=\"fixed\"",
            "guiding.parallax=true",
        ],
    ),
    ("learned selection", &["guiding.enabled=true"]),
    ("adjoint", &["integrator.rr=\"adjoint\""]),
    (
        "guided + adjoint",
        &[
            "guiding.enabled=true",
            "guiding.selection=\"fixed\"",
            "integrator.rr=\"adjoint\"",
        ],
    ),
    ("efficiency", &["integrator.rr=\"efficiency\""]),
    (
        "guided + efficiency",
        &[
            "guiding.enabled=true",
            "guiding.selection=\"fixed\"",
            "integrator.rr=\"efficiency\"",
        ],
    ),
];

/// Cornell box (depth 8): each technique's image agrees block by block with the plain path
/// tracer's (independent seeds), and guiding did guide.
#[test]
fn guided_and_adjoint_renders_converge_to_the_plain_image_on_cornell() {
    let base = [
        "render.width=64",
        "render.height=64",
        "render.spp=128",
        "integrator.max_depth=8",
        "guiding.split_threshold=2000",
        "integrator.splitting=true",
    ];
    let (plain, _) = render(&shared("cornell", &base));
    let mut shares = Vec::new();
    for (i, (name, sets)) in VARIANTS.iter().enumerate() {
        let mut all: Vec<&str> = base.to_vec();
        all.extend_from_slice(sets);
        let mut c = shared("cornell", &all);
        c.render.seed = 10 + i as u64;
        let (film, stats) = render(&c);
        let l = stats.learner.expect("a learner ran");
        assert!(l.training_samples > 100_000, "{name}: {l:?}");
        if name.starts_with("guided") {
            assert!(
                l.guided_share > 0.3,
                "{name}: guided share {}",
                l.guided_share
            );
        }
        // The summary says which model guided.
        assert_eq!(
            l.name.contains("(parallax)"),
            name.contains("parallax"),
            "{name}: {}",
            l.name
        );
        shares.push(l.guided_share);
        if name.ends_with("efficiency") {
            // Throughput roulette (the fallback) never splits: these splits are the policy's.
            assert!(stats.rays.splits > 1000, "{name}: {:?}", stats.rays);
        }
        assert_same_image_z(&plain, &film, &format!("cornell: plain vs {name}"));
    }
    // In the Cornell box the light is direct (next-event estimation covers it) and the
    // indirect light broad: the learned selection turns the guide off in most regions.
    assert!(
        shares[2] < 0.5 * shares[0],
        "learned guided share {} vs fixed {}",
        shares[2],
        shares[0]
    );
}

/// indirect_room (the case guiding is for; depth 18): the guided + adjoint image agrees with
/// the plain one, and its error against the shared reference is far lower at equal spp.
#[test]
fn guided_adjoint_converges_on_the_indirect_room() {
    let base = [
        "render.width=64",
        "render.height=64",
        "render.spp=64",
        "integrator.max_depth=18",
        "guiding.split_threshold=4000",
        "integrator.splitting=true",
    ];
    let (plain, _) = render(&shared("indirect_room", &base));
    let mut all: Vec<&str> = base.to_vec();
    all.extend_from_slice(VARIANTS[4].1);
    let mut c = shared("indirect_room", &all);
    c.render.seed = 3;
    let (guided, stats) = render(&c);
    assert_same_image_z(&plain, &guided, "indirect_room: plain vs guided + adjoint");
    // Equal-spp variance: the film's own variance estimate of the image mean.
    let (vp, vg) = (
        standard_error_of_mean(&plain).max_element(),
        standard_error_of_mean(&guided).max_element(),
    );
    eprintln!("standard error of the mean: plain {vp:.5}, guided + adjoint {vg:.5}; {stats:?}");
    assert!(vg < 0.6 * vp, "guided + adjoint {vg} vs plain {vp}");
}

/// The closed furnace is Le·Σρⁱ = 1 − 0.8¹⁸ = 0.98199 at depth 18: every technique's mean is
/// within 0.5% of it, splitting on and off.
#[test]
fn closed_furnace_is_exact_with_guiding_and_adjoint_roulette() {
    let expected = 1.0 - 0.8f32.powi(18);
    for splitting in ["true", "false"] {
        for (name, sets) in VARIANTS {
            let split = format!("integrator.splitting={splitting}");
            let mut all = vec![
                "render.width=32",
                "render.height=32",
                "render.spp=64",
                "integrator.max_depth=18",
                split.as_str(),
            ];
            all.extend_from_slice(sets);
            let (film, _) = render(&shared("furnace_closed", &all));
            for v in film.mean().to_array() {
                assert!(
                    (v / expected - 1.0).abs() < 0.005,
                    "{name}, splitting {splitting}: mean {v}, expected {expected}"
                );
            }
        }
    }
}

/// A guided, adjoint-rouletted render at a fixed spp is the same, bit for bit, with 1, 2 and
/// 3 threads (the field is merged in row order and trained on a fixed schedule); with and
/// without parallax compensation.
#[test]
fn guided_render_is_independent_of_the_thread_count() {
    for (rr, parallax) in [
        ("integrator.rr=\"adjoint\"", "guiding.parallax=false"),
        ("integrator.rr=\"efficiency\"", "guiding.parallax=true"),
    ] {
        let mut films = Vec::new();
        for threads in ["1", "2", "3"] {
            let t = format!("render.threads={threads}");
            let c = shared(
                "cornell",
                &[
                    "render.width=48",
                    "render.height=32",
                    "render.spp=24",
                    "integrator.max_depth=8",
                    "guiding.enabled=true",
                    rr,
                    "integrator.splitting=true",
                    "guiding.split_threshold=1000",
                    parallax,
                    &t,
                ],
            );
            films.push(render(&c).0);
        }
        for f in &films[1..] {
            let same = f
                .pixels
                .iter()
                .zip(&films[0].pixels)
                .all(|(a, b)| a.sum == b.sum && a.count == b.count);
            assert!(same, "a guided render ({rr}) depends on the thread count");
            // The image, stage weights included.
            assert!(f.stages.is_some());
            assert_eq!(
                f.estimate(),
                films[0].estimate(),
                "{rr}: stage weights differ"
            );
        }
    }
}

/// A guided render checkpointed at a boundary of the training schedule (15 spp = 1+2+4+8) and
/// resumed to 40 spp is bit-identical to an uninterrupted 40-spp render: the field, the pixel
/// estimate and the schedule's position are in the checkpoint.
#[test]
fn guided_resume_is_bit_identical() {
    guided_resume_is_bit_identical_with("integrator.rr=\"adjoint\"", "guiding.parallax=false");
    guided_resume_is_bit_identical_with("integrator.rr=\"efficiency\"", "guiding.parallax=true");
}

fn guided_resume_is_bit_identical_with(rr: &str, parallax: &str) {
    let d = tempfile::tempdir().unwrap();
    let scene = shared_scenes().join("cornell/cornell.gltf");
    let args = [
        "--width",
        "40",
        "--height",
        "32",
        "--guiding",
        "on",
        "--set",
        rr,
        "--set",
        "integrator.splitting=true",
        "--set",
        "guiding.split_threshold=500",
        "--set",
        parallax,
        "--set",
        "integrator.max_depth=8",
        "-q",
    ];
    let (full, part, resumed) = render_and_resume(d.path(), &scene, &args, (15, 40), "guided");
    let (f, r) = (exr_bits(&full), exr_bits(&resumed));
    let differing = f.iter().zip(&r).filter(|(a, b)| a != b).count();
    assert_eq!(
        differing, 0,
        "{differing} values of the resumed guided render ({rr}) differ"
    );
    assert_ne!(exr_bits(&part), f);
}

/// Guiding costs nothing where no vertex can use it: with max_depth 2 (direct light only) no
/// field is built, and the image is the plain one bit for bit.
#[test]
fn no_field_where_no_vertex_can_use_it() {
    let base = [
        "render.width=32",
        "render.height=32",
        "render.spp=8",
        "integrator.max_depth=2",
    ];
    let (plain, s0) = render(&shared("cornell", &base));
    let mut all = base.to_vec();
    all.push("guiding.enabled=true");
    let (guided, s1) = render(&shared("cornell", &all));
    assert!(s0.learner.is_none() && s1.learner.is_none());
    assert!(
        plain
            .pixels
            .iter()
            .zip(&guided.pixels)
            .all(|(a, b)| a.sum == b.sum)
    );
}

/// Bad [guiding] settings are clear errors naming the key.
#[test]
fn bad_guiding_settings_are_errors() {
    for (set, key) in [
        ("guiding.bsdf_fraction=1.0", "guiding.bsdf_fraction"),
        ("guiding.components=0", "guiding.components"),
        ("guiding.components=40", "guiding.components"),
        ("integrator.rr_window=0.5", "integrator.rr_window"),
        ("guiding.compnents=8", "compnents"),
    ] {
        let mut b = lodestar::config::ConfigBuilder::new();
        let e = b.set(set).err().or_else(|| b.build().err()).expect(set);
        assert!(e.to_string().contains(key), "{set}: {e}");
    }
}

/// `guiding.training_passes` stops training after that many passes of the schedule, and
/// `guiding.max_samples_per_pass` bounds each pass's training samples (camera samples beyond
/// it are subsampled).
#[test]
fn training_schedule_and_sample_cap_are_honoured() {
    // 32 spp = training passes of 1, 2, 4, 8 and 16 spp, then a last pass of 1 spp, after
    // which nothing is learnt (no pass would use it).
    let run = |extra: &[&str]| {
        let mut a = vec![
            "render.width=64",
            "render.height=64",
            "render.spp=32",
            "integrator.max_depth=8",
            "guiding.enabled=true",
            "guiding.selection=\"fixed\"",
        ];
        a.extend_from_slice(extra);
        render(&shared("cornell", &a))
            .1
            .learner
            .unwrap()
            .training_samples as f64
    };
    let all = run(&[]);
    // Learning after the last pass is skipped: 31 spp (passes 1, 2, 4, 8, 16) learn from the
    // first four passes only, as 16 spp (1, 2, 4, 8, 1) do.
    let last_skipped = run(&["render.spp=31"]);
    let sixteen = run(&["render.spp=16"]);
    assert_eq!(last_skipped, sixteen);
    assert!(sixteen < 0.7 * all, "{sixteen} of {all}");
    // Two passes are 3 of the 31 spp.
    let two = run(&["guiding.training_passes=2"]);
    assert!(two > 0.0 && two < 0.15 * all, "{two} of {all}");
    // Five passes of at most ~5000 each (the first pass guesses the samples per camera sample,
    // later ones measure it).
    let capped = run(&["guiding.max_samples_per_pass=5000"]);
    assert!(
        capped > 0.6 * 25_000.0 && capped < 1.5 * 25_000.0 && capped < 0.2 * all,
        "capped {capped}, uncapped {all}"
    );
}

/// `guiding.min_roughness`: a BSDF without a diffuse part and smoother than it is left to BSDF
/// sampling; rougher, it is guided.
#[test]
fn min_roughness_decides_which_glossy_vertices_are_guided() {
    let share = |min_roughness: f32| {
        let mut scene = lodestar::scene::gltf::load(
            &shared_scenes().join("cornell/cornell.gltf"),
            &Default::default(),
        )
        .unwrap();
        for m in scene.materials.iter_mut() {
            m.metallic = 1.0;
            m.roughness = 0.5; // GGX α = 0.25
        }
        let mut c = shared(
            "cornell",
            &[
                "render.width=32",
                "render.height=32",
                "render.spp=15",
                "integrator.max_depth=6",
                "guiding.enabled=true",
                "guiding.selection=\"fixed\"",
            ],
        );
        c.guiding.min_roughness = min_roughness;
        let prepared = lodestar::render::prepare_scene(scene, &c, Default::default()).unwrap();
        let r = lodestar::render::render(&prepared, &c, lodestar::render::RenderControl::quiet());
        r.stats.learner.unwrap().guided_share
    };
    let (smooth_only, all_rough) = (share(0.5), share(0.1));
    assert_eq!(smooth_only, 0.0);
    assert!(all_rough > 0.3, "guided share {all_rough}");
}

/// Guiding alone with the learned selection stops training once the guide is off in the
/// regions the paths visit (the furnace: light from everywhere, cosine sampling is right), and
/// keeps training where it pays (the indirect room); the frozen render still converges.
#[test]
fn training_stops_early_where_the_guide_does_not_pay() {
    let base = [
        "render.width=128",
        "render.height=128",
        "render.spp=32",
        "integrator.max_depth=18",
        "guiding.enabled=true",
    ];
    let (_, furnace) = render(&shared("furnace", &base));
    let l = furnace.learner.expect("a learner ran");
    assert_eq!(l.stopped_after, Some(4), "{l:?}");
    let (_, room) = render(&shared("indirect_room", &base));
    let l = room.learner.expect("a learner ran");
    assert_eq!(l.stopped_after, None, "{l:?}");
    // Too few samples to judge (32², 15 spp by pass 4): training goes on.
    let mut small = base.to_vec();
    small.extend_from_slice(&["render.width=32", "render.height=32"]);
    let (_, f) = render(&shared("furnace", &small));
    assert_eq!(f.learner.unwrap().stopped_after, None);
    // Fixed selection never stops early.
    let mut fixed = base.to_vec();
    fixed.push("guiding.selection=\"fixed\"");
    let (_, f) = render(&shared("furnace", &fixed));
    assert_eq!(f.learner.unwrap().stopped_after, None);
}

/// Under a time budget the technique is tried against the plain path tracer in one pass and
/// kept where it pays (the indirect room, where guiding is several times more efficient);
/// a sample-budget render has no trial (it stays a function of seed and sample count).
#[test]
fn the_trial_keeps_guiding_where_it_pays_and_only_under_a_time_budget() {
    let base = [
        "render.width=96",
        "render.height=96",
        "integrator.max_depth=18",
        "guiding.enabled=true",
    ];
    let mut timed = base.to_vec();
    timed.extend_from_slice(&["render.spp=0", "render.time=4"]);
    let (_, room) = render(&shared("indirect_room", &timed));
    let l = room.learner.expect("a learner ran");
    let t = l.trial.expect("a trial ran");
    assert!(t.kept, "{t:?}");
    assert!(t.technique.unwrap() < t.plain.unwrap(), "{t:?}");
    assert!(l.stopped_after.is_none());
    let mut fixed = base.to_vec();
    fixed.push("render.spp=32");
    let (_, room) = render(&shared("indirect_room", &fixed));
    assert_eq!(room.learner.unwrap().trial, None);
}

/// With splitting on, a time-budgeted render trains with roulette only until the trial,
/// which measures splitting in a part of its pixels (so paths split) and whose verdict
/// follows the two figures. Without splitting there is no such arm and no split.
#[test]
fn the_trial_judges_splitting_under_a_time_budget() {
    let base = [
        "render.width=48",
        "render.height=48",
        "integrator.max_depth=18",
        "guiding.enabled=true",
        "render.spp=0",
        "render.time=3",
    ];
    let trial_of = |s: &lodestar::render::RenderStats| {
        s.learner
            .as_ref()
            .and_then(|l| l.trial)
            .expect("a learner ran a trial")
    };
    let mut split = base.to_vec();
    split.push("integrator.splitting=true");
    let (_, s) = render(&shared("indirect_room", &split));
    let t = trial_of(&s);
    let (without, with) = (t.technique.unwrap(), t.with_splitting.unwrap());
    assert!(with > 0.0 && without > 0.0, "{t:?}");
    assert_eq!(t.splitting_off, t.kept && without <= with, "{t:?}");
    // The trial pass split in its arm.
    assert!(s.rays.splits > 0, "{:?}", s.rays);
    let (_, s) = render(&shared("indirect_room", &base));
    let t = trial_of(&s);
    assert_eq!((t.with_splitting, t.splitting_off), (None, false));
    assert_eq!(s.rays.splits, 0);
}

/// `lodestar info --checkpoint`: the report of a guided render's field names its regions,
/// their learned selection probabilities (one count per region) and the training passes.
#[test]
fn the_field_report_describes_a_checkpointed_field() {
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("g.ckpt");
    let c = shared(
        "indirect_room",
        &[
            "render.width=32",
            "render.height=32",
            "render.spp=15",
            "integrator.max_depth=8",
            "guiding.enabled=true",
            "guiding.split_threshold=2000",
        ],
    );
    let prepared = lodestar::render::prepare(&c).unwrap();
    lodestar::render::render(
        &prepared,
        &c,
        lodestar::render::RenderControl {
            checkpoint: Some((ck.clone(), 0.0)),
            ..lodestar::render::RenderControl::quiet()
        },
    );
    let (_, _, state) = lodestar::checkpoint::read(&ck).unwrap();
    let report = lodestar::render::guiding::report(&state.learner.unwrap()).unwrap();
    assert!(
        report.contains("passes       4 training passes"),
        "{report}"
    );
    let regions: usize = report
        .lines()
        .find_map(|l| l.strip_prefix("regions"))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .expect("a regions line");
    assert!(regions > 1, "{report}");
    // Every region is counted once among the selection probabilities.
    let line = report.lines().find(|l| l.starts_with("selection")).unwrap();
    let counted: usize = line
        .trim_end_matches(" regions")
        .split(',')
        .filter_map(|part| part.split_whitespace().last()?.parse::<usize>().ok())
        .sum();
    assert_eq!(counted, regions, "{report}");
    assert!(lodestar::render::guiding::report(&serde_json::json!({"x": 1})).is_err());
}

/// A guided render weights its training stages by inverse variance: the stages it reports
/// are the training passes (the first three merged to 7 spp) and the rest, the first stage's
/// variance per sample (drawn while the field is untrained) well above the last's; the image
/// agrees with the plain path tracer's; `guiding.combine = "equal"` gives the plain mean of
/// the same samples, bit for bit.
#[test]
fn training_stages_are_weighted_by_inverse_variance() {
    let base = [
        "render.width=64",
        "render.height=64",
        "render.spp=96",
        "integrator.max_depth=18",
        "guiding.split_threshold=4000",
        "guiding.enabled=true",
        "guiding.training_passes=5",
    ];
    let (weighted, stats) = render(&shared("indirect_room", &base));
    let stages = stats.stages.expect("a guided render weights its stages");
    let spp: Vec<f64> = stages.iter().map(|s| s.spp).collect();
    assert_eq!(spp, [7.0, 8.0, 16.0, 65.0], "{stages:?}");
    let (first, last) = (stages[0].variance, stages[3].variance);
    eprintln!("stage variances per sample: {stages:?}");
    for c in 0..2 {
        assert!(first[c] > 2.0 * last[c], "{stages:?}");
    }
    let mut all = base.to_vec();
    all.push("guiding.combine=\"equal\"");
    let (equal, stats) = render(&shared("indirect_room", &all));
    assert!(equal.stages.is_none() && stats.stages.is_none());
    let plain_means: Vec<glam::Vec3> = equal.pixels.iter().map(|p| p.mean()).collect();
    assert_eq!(equal.estimate(), plain_means);
    // The same samples (the weights change only the image).
    assert!(
        weighted
            .pixels
            .iter()
            .zip(&equal.pixels)
            .all(|(a, b)| a.sum == b.sum)
    );
    assert_ne!(weighted.estimate(), plain_means);
    let mut c = shared("indirect_room", &base[..4]);
    c.render.seed = 5;
    let (plain, _) = render(&c);
    assert_same_image_z(
        &plain,
        &weighted,
        "indirect_room: plain vs stage-weighted guided",
    );
}
