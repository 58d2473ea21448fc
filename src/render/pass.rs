//! One pass: every row of the film rendered in parallel into the same row of a second film
//! (the back buffer: the row is copied there, then the pass's samples are added), with one
//! learner recorder per row. The driver swaps the two films only when the whole pass
//! finished, so an interrupted, timed-out or failed pass is dropped cleanly, never
//! half-counted. The back buffer, made at the first pass that needs it, lives as long as the
//! render: a pass allocates nothing and copies each row once, in parallel, just before its samples are added to it (the pixels
//! are then warm in the cache).
//!
//! A film that holds no sample yet (a render's first pass) needs no back buffer: what a
//! dropped pass must restore is the empty pixel, so the pass renders in place
//! ([`Target::Blank`]): a cut pass's unfinished rows never began, so they are still empty,
//! and a dropped pass's rows are emptied again. A one-pass render then allocates one film,
//! not two, and copies nothing.
//!
//! Under a time budget a pass the deadline overtakes is *cut* rather than dropped: the rows it
//! finished are kept ([`PassFailure::Aborted`] says which) and the rest lack its samples. Such
//! a pass can run its rows in a spread order ([`RowOrder::Spread`]), so the rows a cut keeps
//! are scattered over the whole image instead of forming a band.

use super::learner::Learner;
use super::plan::PassPlan;
use crate::film::{Film, Pixel, Tally};
use crate::integrator::{PathContext, PathRecorder, PathTracer, RayCounts, SampleResult};
use crate::sampling::SampleStream;
use crate::scene::Camera;
use glam::Vec2;
use rayon::prelude::*;

/// What a completed pass produced (its pixels are in the target's film).
pub struct PassOutput<R> {
    pub counts: RayCounts,
    /// The sample counts of the film the pass left (every row's, tallied as it finished).
    pub tally: Tally,
    /// The learner's recorders, one per row, in row order.
    pub recorders: Vec<R>,
}

/// How a pass ended when it did not complete.
pub enum PassFailure {
    /// `abort` said stop (interrupt or hard deadline): the rows that had finished.
    Aborted(Cut),
    /// A worker panicked; the message.
    Panicked(String),
}

/// The rows of an aborted pass that finished before the abort: their pixels in the back
/// buffer hold the film's plus this pass's samples (the other rows' are unspecified; in a
/// [`Target::Blank`] film the finished rows hold this pass's samples and the others are empty).
pub struct Cut {
    /// Per row (top to bottom): did it finish?
    pub done: Vec<bool>,
    /// Rays the finished rows traced.
    pub counts: RayCounts,
}

impl Cut {
    /// How many rows finished.
    pub fn rows_done(&self) -> u32 {
        self.done.iter().filter(|&&d| d).count() as u32
    }
}

/// The order in which a pass takes its rows (the image is the same whichever it is).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowOrder {
    /// Top to bottom.
    Natural,
    /// By the bit-reversed row index (0, h/2, h/4, 3h/4, …): any run of rows in this order,
    /// as a cut pass keeps, is spread evenly over the image.
    Spread,
}

/// The position of row `y` of `h` in [`RowOrder::Spread`]: its index's bits reversed (within
/// the bits `h - 1` needs), a one-to-one map of [0, h) into [0, 2^bits).
pub fn spread_key(y: u32, h: u32) -> u32 {
    let bits = u32::BITS - h.saturating_sub(1).leading_zeros();
    if bits == 0 {
        0
    } else {
        y.reverse_bits() >> (u32::BITS - bits)
    }
}

/// Where the pass renders.
pub struct PassInput<'a> {
    pub tracer: &'a PathTracer<'a>,
    pub camera: &'a Camera,
    pub seed: u64,
    /// Leading dimensions of a camera sample drawn from Sobol' points (0: none).
    pub qmc_dimensions: u32,
    pub pass: u32,
    /// The render's shard: a pixel's k-th sample here is sample `shard.sample_index(k)`.
    pub shard: crate::shard::Shard,
}

/// Where a pass renders.
enum Target<'a> {
    /// Into `back` (a film of `film`'s size, whose old contents are overwritten row by row):
    /// on success it holds `film` plus the pass's samples; `film` is not changed.
    Back { film: &'a Film, back: &'a mut Film },
    /// In place, into a film whose pixels hold no sample ([`Tally::is_blank`]): on success
    /// it holds the pass's samples; on an abort its unfinished rows are still empty, and on a
    /// panic all its rows are emptied again (as the film was before the pass).
    Blank(&'a mut Film),
}

/// What one pass renders and how.
pub struct PassJob<'a, L> {
    pub plan: &'a PassPlan,
    pub input: &'a PassInput<'a>,
    /// The learner whose recorders (one per row) the pass fills.
    pub learner: &'a L,
    pub order: RowOrder,
    /// Polled before each row: stop (interrupt, hard deadline)?
    pub abort: &'a (dyn Fn() -> bool + Sync),
}

/// What a finished row gives back.
type RowOutput<R> = (RayCounts, R, Tally);

/// Renders row `y` of `job` into `row`, first copying `old` there (None: the row is blank
/// already). None if `abort` said stop before it began (a row either finishes or never begins).
fn render_row<L: Learner>(
    job: &PassJob<L>,
    (w, h): (u32, u32),
    y: u32,
    row: &mut [Pixel],
    old: Option<&[Pixel]>,
) -> Option<RowOutput<L::Recorder>> {
    if (job.abort)() {
        return None;
    }
    let start = (y * w) as usize;
    match old {
        // The back buffer's row becomes the film's (a row the plan gives no sample is only
        // copied: adaptive passes late in a render touch few rows).
        Some(old) => row.copy_from_slice(old),
        // Blank already, but write it before the pass reads it: a zeroed allocation's
        // untouched pages are the shared zero page, and a read before the first write maps
        // it, so the write then faults again and flushes every core's TLB (5% of a 15-spp
        // guided Cornell box render). Written first, a page faults once. (Zeroed: all-zero
        // bits are the empty pixel, test `zeroed_pixels_are_empty`; a memset, where `fill`
        // would copy the 328-byte default pixel by pixel.)
        None => bytemuck::fill_zeroes(row),
    }
    let mut recorder = job.learner.recorder(y);
    let mut counts = RayCounts::default();
    if let PassPlan::PerPixel(v) = job.plan
        && v[start..start + w as usize].iter().all(|&n| n == 0)
    {
        return Some((counts, recorder, Tally::of_row(row)));
    }
    let input = job.input;
    for (x, px) in row.iter_mut().enumerate() {
        let pixel = start as u32 + x as u32;
        let ctx = PathContext {
            pixel,
            pass: input.pass,
            pixel_estimate: job.learner.pixel_estimate(pixel),
            plain: job.learner.pixel_plain(pixel),
            split: job.learner.pixel_split(pixel),
        };
        recorder.begin_pixel(&ctx);
        for _ in 0..job.plan.samples_of(start + x) {
            let index = input.shard.sample_index(px.next_index());
            let rays_before = counts.total();
            let r = trace_sample(
                input,
                (w, h),
                (x as u32, y),
                index,
                &ctx,
                &mut counts,
                &mut recorder,
            );
            px.add(r.radiance, r.albedo, r.normal, r.depth);
            px.rays += counts.total() - rays_before;
        }
    }
    // Tallied while the row is in the cache (the driver plans by these counts).
    Some((counts, recorder, Tally::of_row(row)))
}

/// Renders one pass of `job` into `target` on `pool`. On success the target's film holds
/// the pass's samples on top of the old ones; on an abort its finished rows do ([`Cut`]);
/// see [`Target`] for the rest.
fn run_pass<L: Learner>(
    pool: &rayon::ThreadPool,
    target: Target,
    job: &PassJob<L>,
) -> Result<PassOutput<L::Recorder>, PassFailure> {
    let (out, old) = match target {
        Target::Back { film, back } => {
            assert_eq!(
                (back.width, back.height),
                (film.width, film.height),
                "back buffer of another size"
            );
            (back, Some(film))
        }
        Target::Blank(film) => (film, None),
    };
    let size = (out.width, out.height);
    let w = size.0 as usize;
    let old_row = |y: usize| old.map(|f| &f.pixels[y * w..(y + 1) * w]);
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        pool.install(|| match job.order {
            // One row per task: adaptive passes give rows very different amounts of work (the
            // active pixels are scattered), and single-row tasks let the threads share it out.
            RowOrder::Natural => out
                .pixels
                .par_chunks_mut(w)
                .enumerate()
                .with_max_len(1)
                .map(|(y, row)| render_row(job, size, y as u32, row, old_row(y)))
                .collect::<Vec<_>>(),
            RowOrder::Spread => {
                let mut rows: Vec<_> = out.pixels.chunks_mut(w).enumerate().collect();
                rows.sort_unstable_by_key(|r| spread_key(r.0 as u32, size.1));
                let mut done: Vec<_> = rows
                    .into_par_iter()
                    .with_max_len(1)
                    .map(|(y, row)| (y, render_row(job, size, y as u32, row, old_row(y))))
                    .collect();
                done.sort_unstable_by_key(|r| r.0);
                done.into_iter().map(|r| r.1).collect()
            }
        })
    }));
    match result {
        Ok(rows) => gather(rows, out.pixels.is_empty()),
        Err(panic) => {
            if old.is_none() {
                // The film was blank before the pass, and is again.
                bytemuck::fill_zeroes(&mut out.pixels);
            }
            Err(PassFailure::Panicked(panic_message(&*panic)))
        }
    }
}

/// The pass's output from its rows' (in row order), or the [`Cut`] if some did not run.
fn gather<R>(
    rows: Vec<Option<RowOutput<R>>>,
    no_pixels: bool,
) -> Result<PassOutput<R>, PassFailure> {
    if rows.iter().any(Option::is_none) {
        let mut cut = Cut {
            done: rows.iter().map(Option::is_some).collect(),
            counts: RayCounts::default(),
        };
        for (counts, _, _) in rows.iter().flatten() {
            cut.counts.add(counts);
        }
        // A row either finishes or never begins (`abort` is polled between rows), so a blank
        // target's unfinished rows are untouched: still empty.
        return Err(PassFailure::Aborted(cut));
    }
    let mut pass = PassOutput {
        counts: RayCounts::default(),
        tally: Tally::EMPTY,
        recorders: Vec::with_capacity(rows.len()),
    };
    for (counts, recorder, tally) in rows.into_iter().flatten() {
        pass.counts.add(&counts);
        pass.tally.merge(&tally);
        pass.recorders.push(recorder);
    }
    if no_pixels {
        pass.tally.min_spp = 0;
    }
    Ok(pass)
}

/// A worker panic's message.
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "unknown panic".into())
}

/// How a pass of [`Films::run`] ended.
pub enum PassEnd<R> {
    /// Completed: its samples are in the image.
    Completed(PassOutput<R>),
    /// Cut by the time budget: the rows it finished are in the image, the others lack its
    /// samples.
    Cut(Cut),
    /// Dropped (interrupt, worker failure): the image is as it was before the pass.
    Dropped(PassFailure),
}

impl<R> PassEnd<R> {
    /// The same end with the recorders dropped (as another recorder type, of which there are
    /// then none): for a pass whose learner had stopped learning.
    pub fn without_recorders<S>(self) -> PassEnd<S> {
        match self {
            PassEnd::Completed(out) => PassEnd::Completed(PassOutput {
                counts: out.counts,
                tally: out.tally,
                recorders: Vec::new(),
            }),
            PassEnd::Cut(cut) => PassEnd::Cut(cut),
            PassEnd::Dropped(failure) => PassEnd::Dropped(failure),
        }
    }
}

/// The render's image, the second film its passes render into, and the image's tally. Only
/// passes change the image's samples, so the tally (which decides whether a pass may render
/// in place) cannot go stale.
pub struct Films {
    film: Film,
    /// Made at the first pass that needs it: one into a blank film renders in place. Its
    /// contents never matter: a pass copies each row there before adding to it, and only
    /// rows a pass finished are ever read, so it starts zeroed (free pages, no copy).
    back: Option<Film>,
    /// The image's sample counts, kept from each pass's own tally.
    tally: Tally,
}

impl Films {
    /// The image `film`, whose sample counts are `tally`.
    pub fn new(film: Film, tally: Tally) -> Self {
        debug_assert_eq!(tally.pixels, film.pixels.len() as u64);
        Films {
            film,
            back: None,
            tally,
        }
    }

    pub fn film(&self) -> &Film {
        &self.film
    }

    pub fn tally(&self) -> &Tally {
        &self.tally
    }

    pub fn into_film(self) -> Film {
        self.film
    }

    /// Starts weighting the image's stages ([`Film::start_stages`]).
    pub fn start_stages(&mut self) {
        self.film.start_stages(&self.tally);
    }

    /// Ends the image's current stage if it can be judged ([`Film::close_stage`]).
    pub fn close_stage(&mut self) {
        self.film.close_stage();
    }

    /// Runs a pass of `job`; an abort keeps the finished rows if `keep_cut()` says so (asked
    /// after the pass: an interrupt during it drops it) and drops the pass otherwise.
    pub fn run<L: Learner>(
        &mut self,
        pool: &rayon::ThreadPool,
        job: &PassJob<L>,
        keep_cut: impl Fn() -> bool,
    ) -> PassEnd<L::Recorder> {
        let in_place = self.tally.is_blank();
        let film = &mut self.film;
        let target = if in_place {
            Target::Blank(film)
        } else {
            let back = (self.back).get_or_insert_with(|| Film::new(film.width, film.height));
            Target::Back { film, back }
        };
        match (run_pass(pool, target, job), in_place) {
            (Ok(out), _) => {
                if let (false, Some(back)) = (in_place, &mut self.back) {
                    std::mem::swap(&mut self.film, back);
                    self.film.stages = back.stages.take();
                }
                self.tally = out.tally;
                PassEnd::Completed(out)
            }
            (Err(PassFailure::Aborted(cut)), _) if keep_cut() => {
                // In place, the finished rows are in the film already.
                if let (false, Some(back)) = (in_place, &self.back) {
                    keep_rows(&mut self.film, back, &cut.done);
                }
                self.tally = self.film.tally();
                PassEnd::Cut(cut)
            }
            (Err(PassFailure::Aborted(cut)), true) => {
                // The film was blank before the pass, and is again: the rows that never began
                // are untouched (and so stay unmapped), the finished ones are emptied.
                let w = self.film.width as usize;
                for (row, _) in (self.film.pixels.chunks_mut(w).zip(&cut.done)).filter(|r| *r.1) {
                    bytemuck::fill_zeroes(row);
                }
                PassEnd::Dropped(PassFailure::Aborted(cut))
            }
            (Err(failure), _) => PassEnd::Dropped(failure),
        }
    }
}

/// Copies the rows marked `done` from `back` into `film` (the finished rows of a cut pass).
fn keep_rows(film: &mut Film, back: &Film, done: &[bool]) {
    let w = film.width as usize;
    for ((row, new), _) in (film.pixels.chunks_mut(w))
        .zip(back.pixels.chunks(w))
        .zip(done)
        .filter(|(_, d)| **d)
    {
        row.copy_from_slice(new);
    }
}

/// Traces (global) sample `index` of pixel (x, y): the camera jitter and every later dimension come from
/// the sample's own stream, so the render and `--debug-pixel` trace the very same path.
#[inline]
pub fn trace_sample<R: PathRecorder>(
    input: &PassInput,
    (w, h): (u32, u32),
    (x, y): (u32, u32),
    index: u32,
    ctx: &PathContext,
    counts: &mut RayCounts,
    recorder: &mut R,
) -> SampleResult {
    let mut stream = SampleStream::with_qmc(input.seed, y * w + x, index, input.qmc_dimensions);
    let jitter = stream.next_2d();
    let (o, d) =
        input
            .camera
            .generate_ray(Vec2::new(x as f32 + jitter.x, y as f32 + jitter.y), w, h);
    let ray = crate::accel::Ray::new(o, d, f32::INFINITY);
    input.tracer.li(ray, ctx, stream, counts, recorder)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The spread order is a permutation of the rows, and its first rows are spread evenly
    /// (bit-reversed: 0, h/2, h/4, 3h/4, …), also for heights that are not powers of two.
    #[test]
    fn the_spread_order_permutes_the_rows_evenly() {
        for h in [1u32, 2, 3, 7, 8, 100, 1024, 1080] {
            let mut rows: Vec<u32> = (0..h).collect();
            rows.sort_by_key(|&y| spread_key(y, h));
            let mut sorted = rows.clone();
            sorted.sort();
            assert_eq!(sorted, (0..h).collect::<Vec<_>>(), "h = {h}");
            if h >= 8 {
                // The first 8 rows in spread order fall one in each eighth of the image (a
                // power-of-two height), or at least cover every quarter (any height).
                let part = |k: u32| {
                    let mut v: Vec<u32> = rows[..8].iter().map(|&y| y * k / h).collect();
                    v.sort();
                    v.dedup();
                    v
                };
                assert_eq!(part(4), [0, 1, 2, 3], "h = {h}: {:?}", &rows[..8]);
                if h.is_power_of_two() {
                    assert_eq!(part(8), (0..8).collect::<Vec<_>>(), "h = {h}");
                }
            }
        }
        assert_eq!(
            (0..8).map(|y| spread_key(y, 8)).collect::<Vec<_>>(),
            [0, 4, 2, 6, 1, 5, 3, 7]
        );
    }
}
