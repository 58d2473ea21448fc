//! What a pass leaves in the image when it does not complete (`render::pass::Films`): a render's
//! first pass renders in place into the blank film, later ones into the back buffer, and in
//! both a pass the time budget cuts keeps exactly its finished rows, while a dropped one
//! (interrupt, worker panic) leaves the image as it was before the pass.

mod common;
use common::*;
use lodestar::film::{Film, Pixel, Tally};
use lodestar::render::pass::{Films, PassEnd, PassFailure, PassInput, PassJob, RowOrder};
use lodestar::render::plan::PassPlan;
use lodestar::render::{NoLearner, Prepared};
use std::sync::atomic::{AtomicUsize, Ordering};

const W: u32 = 24;
const H: u32 = 16;

fn prepared() -> (lodestar::config::Config, Prepared) {
    let config = config_for(
        &repo().join("scenes/cornell.gltf"),
        &[
            &format!("render.width={W}"),
            &format!("render.height={H}"),
            "integrator.max_depth=6",
        ],
    );
    let prepared = lodestar::render::prepare(&config).unwrap();
    (config, prepared)
}

fn pool() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
}

/// Runs pass `pass` (2 spp) over `films`; `abort` is polled per row, `keep_cut` after the pass.
fn run(
    films: &mut Films,
    prepared: &Prepared,
    config: &lodestar::config::Config,
    pass: u32,
    abort: &(dyn Fn() -> bool + Sync),
    keep_cut: bool,
) -> PassEnd<lodestar::integrator::NoRecorder> {
    let tracer = prepared.tracer(config);
    let input = PassInput {
        tracer: &tracer,
        camera: &prepared.camera,
        seed: 7,
        qmc_dimensions: 0,
        pass,
        shard: lodestar::shard::Shard::WHOLE,
    };
    let plan = PassPlan::Uniform(2);
    let job = PassJob {
        plan: &plan,
        input: &input,
        learner: &NoLearner,
        order: RowOrder::Natural,
        abort,
    };
    films.run(&pool(), &job, || keep_cut)
}

fn blank() -> Films {
    Films::new(Film::new(W, H), Tally::blank((W * H) as u64))
}

fn same(a: &[Pixel], b: &[Pixel]) -> bool {
    format!("{a:?}") == format!("{b:?}")
}

fn rows(f: &Film) -> Vec<&[Pixel]> {
    f.pixels.chunks(W as usize).collect()
}

/// `abort` that says stop from its `k`-th call on (rows that began before finish).
fn stop_after(k: usize) -> impl Fn() -> bool + Sync {
    let calls = AtomicUsize::new(0);
    move || calls.fetch_add(1, Ordering::SeqCst) >= k
}

#[test]
fn cut_and_dropped_passes_leave_the_image_as_they_should() {
    let (config, prepared) = prepared();
    let never = || false;
    // References: one and two complete passes.
    let mut one = blank();
    assert!(matches!(
        run(&mut one, &prepared, &config, 0, &never, true),
        PassEnd::Completed(_)
    ));
    assert_eq!(*one.tally(), one.film().tally());
    assert_eq!(one.tally().samples, 2 * (W * H) as u64);
    let mut two = Films::new(one.film().clone(), *one.tally());
    assert!(matches!(
        run(&mut two, &prepared, &config, 1, &never, true),
        PassEnd::Completed(_)
    ));
    assert_eq!(*two.tally(), two.film().tally());
    let empty = vec![Pixel::default(); W as usize];

    // First pass (in place), cut by the time budget: its finished rows are the complete
    // pass's, the others empty; the tally is the film's.
    let mut f = blank();
    let PassEnd::Cut(cut) = run(&mut f, &prepared, &config, 0, &stop_after(5), true) else {
        panic!("the pass was not cut");
    };
    let done = cut.rows_done() as usize;
    assert!((1..H as usize).contains(&done), "{done} rows finished");
    for (y, (row, full)) in rows(f.film()).into_iter().zip(rows(one.film())).enumerate() {
        let want = if cut.done[y] { full } else { &empty[..] };
        assert!(same(row, want), "row {y} (finished: {})", cut.done[y]);
    }
    assert_eq!(*f.tally(), f.film().tally());
    assert_eq!(f.tally().samples, 2 * W as u64 * done as u64);

    // First pass interrupted: dropped, the film blank again (finished rows emptied).
    let mut f = blank();
    let PassEnd::Dropped(PassFailure::Aborted(_)) =
        run(&mut f, &prepared, &config, 0, &stop_after(5), false)
    else {
        panic!("the pass was not dropped");
    };
    assert!(f.film().pixels.iter().all(|p| same(&[*p], &empty[..1])));
    assert!(f.tally().is_blank() && f.film().tally().is_blank());

    // First pass with a worker panic: dropped, the film blank again.
    let mut f = blank();
    let calls = AtomicUsize::new(0);
    let panics = || {
        if calls.fetch_add(1, Ordering::SeqCst) == 5 {
            panic!("injected worker failure");
        }
        false
    };
    match run(&mut f, &prepared, &config, 0, &panics, true) {
        PassEnd::Dropped(PassFailure::Panicked(m)) => assert!(m.contains("injected"), "{m}"),
        _ => panic!("the panic was not reported"),
    }
    assert!(f.film().pixels.iter().all(|p| same(&[*p], &empty[..1])));
    assert!(f.tally().is_blank() && f.film().tally().is_blank());

    // Second pass (into the back buffer), cut: finished rows have both passes, the others
    // the first pass only.
    let mut f = Films::new(one.film().clone(), *one.tally());
    let PassEnd::Cut(cut) = run(&mut f, &prepared, &config, 1, &stop_after(7), true) else {
        panic!("the second pass was not cut");
    };
    assert!((1..H).contains(&cut.rows_done()));
    let (after_one, after_two) = (rows(one.film()), rows(two.film()));
    for (y, row) in rows(f.film()).into_iter().enumerate() {
        let want = if cut.done[y] {
            after_two[y]
        } else {
            after_one[y]
        };
        assert!(same(row, want), "row {y} (finished: {})", cut.done[y]);
    }
    assert_eq!(*f.tally(), f.film().tally());

    // Second pass interrupted, and one with a panic: the image is the first pass's.
    for (what, abort) in [
        ("interrupt", &stop_after(7) as &(dyn Fn() -> bool + Sync)),
        ("panic", &panics),
    ] {
        calls.store(0, Ordering::SeqCst);
        let mut f = Films::new(one.film().clone(), *one.tally());
        assert!(
            matches!(
                run(&mut f, &prepared, &config, 1, abort, false),
                PassEnd::Dropped(_)
            ),
            "{what}"
        );
        assert!(same(&f.film().pixels, &one.film().pixels), "{what}");
        assert_eq!(*f.tally(), *one.tally(), "{what}");
    }
}

/// A learner that learns from its first `learning` passes only, counting the recorders it
/// makes and the vertices they see.
struct FirstPasses {
    learning: u32,
    passes: u32,
    recorders_made: AtomicUsize,
    vertices: usize,
    recorders_handed: Vec<usize>,
}

struct Counting(usize);

impl lodestar::integrator::PathRecorder for Counting {
    const ENABLED: bool = true;
    fn record_vertex(
        &mut self,
        _parent: Option<lodestar::integrator::VertexId>,
        _vertex: &lodestar::integrator::PathVertex,
    ) -> lodestar::integrator::VertexId {
        self.0 += 1;
        0
    }
    fn end_path(&mut self, _radiance: glam::Vec3) {}
}

impl lodestar::render::Learner for FirstPasses {
    type Recorder = Counting;
    fn recorder(&self, _row: u32) -> Counting {
        self.recorders_made.fetch_add(1, Ordering::Relaxed);
        Counting(0)
    }
    fn configure<'a>(&'a self, _tracer: &mut lodestar::integrator::PathTracer<'a>) {}
    fn after_pass(&mut self, _film: &Film, recorders: Vec<Counting>, _spp: u32) {
        self.recorders_handed.push(recorders.len());
        self.vertices += recorders.iter().map(|r| r.0).sum::<usize>();
        if !recorders.is_empty() {
            self.passes += 1;
        }
    }
    fn is_learning(&self) -> bool {
        self.passes < self.learning
    }
}

/// Once a learner stops learning, the driver renders the passes after without its
/// recorders (`render::learner::Frozen`): none is made, `after_pass` is handed none, and the
/// image is the one the same tracer renders without a learner.
#[test]
fn passes_after_learning_run_without_the_learners_recorders() {
    let (mut config, prepared) = prepared();
    config.render.spp = 15;
    config.render.threads = 2;
    let mut learner = FirstPasses {
        learning: 2,
        passes: 0,
        recorders_made: AtomicUsize::new(0),
        vertices: 0,
        recorders_handed: Vec::new(),
    };
    let r = lodestar::render::render_with(
        &prepared,
        &config,
        lodestar::render::RenderControl::quiet(),
        &mut learner,
    );
    assert!(r.error.is_none(), "{:?}", r.error);
    // Passes of 1 and 2 spp learning, then at least one more.
    assert!(r.stats.passes >= 3, "{} passes", r.stats.passes);
    let rows = H as usize;
    assert_eq!(learner.recorders_made.into_inner(), 2 * rows);
    assert_eq!(learner.recorders_handed[..2], [rows, rows]);
    assert!(learner.recorders_handed[2..].iter().all(|&n| n == 0));
    // Every camera sample of the two learning passes records at least its first vertex.
    assert!(
        learner.vertices >= 3 * (W * H) as usize,
        "{}",
        learner.vertices
    );
    let plain = lodestar::render::render_with(
        &prepared,
        &config,
        lodestar::render::RenderControl::quiet(),
        &mut NoLearner,
    );
    assert_eq!(r.film.mean(), plain.film.mean());
    assert_eq!(r.stats.rays.extension, plain.stats.rays.extension);
}
