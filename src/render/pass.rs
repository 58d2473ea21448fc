//! One pass: every row of the film rendered in parallel into the same row of a second film
//! (the back buffer: the row is copied there, then the pass's samples are added), with one
//! learner recorder per row. The driver swaps the two films only when the whole pass
//! finished, so an interrupted, timed-out or failed pass is dropped cleanly, never
//! half-counted. The back buffer lives as long as the render: a pass allocates nothing and
//! copies each row once, in parallel, just before its samples are added to it (the pixels
//! are then warm in the cache).
//!
//! Under a time budget a pass the deadline overtakes is *cut* rather than dropped: the rows it
//! finished are kept ([`PassFailure::Aborted`] says which) and the rest lack its samples. Such
//! a pass can run its rows in a spread order ([`RowOrder::Spread`]), so the rows a cut keeps
//! are scattered over the whole image instead of forming a band.

use super::learner::Learner;
use super::plan::PassPlan;
use crate::film::Film;
use crate::integrator::{PathContext, PathRecorder, PathTracer, RayCounts, SampleResult};
use crate::sampling::SampleStream;
use crate::scene::Camera;
use glam::Vec2;
use rayon::prelude::*;

/// What a completed pass produced (its pixels are in the back buffer).
pub struct PassOutput<R> {
    pub counts: RayCounts,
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
/// buffer hold the film's plus this pass's samples (the other rows' are unspecified).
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
    pub pass: u32,
    /// The render's shard: a pixel's k-th sample here is sample `shard.sample_index(k)`.
    pub shard: crate::shard::Shard,
}

/// Renders one pass of `plan` over `film` on `pool` into `back` (a film of the same size,
/// whose old contents are overwritten row by row), taking rows in `order`; `abort` is polled
/// per row. On success `back` holds `film` plus this pass's samples; on an abort the finished
/// rows of `back` do ([`Cut`]), the others are unspecified; on a panic all are unspecified.
#[allow(clippy::too_many_arguments)]
pub fn run_pass<L: Learner>(
    pool: &rayon::ThreadPool,
    film: &Film,
    back: &mut Film,
    plan: &PassPlan,
    input: &PassInput,
    learner: &L,
    order: RowOrder,
    abort: &(dyn Fn() -> bool + Sync),
) -> Result<PassOutput<L::Recorder>, PassFailure> {
    let (w, h) = (film.width, film.height);
    assert_eq!(
        (back.width, back.height),
        (w, h),
        "back buffer of another size"
    );
    // One row: None if `abort` said stop before it began.
    let render_row = |y: u32, row: &mut [crate::film::Pixel], old: &[crate::film::Pixel]| {
        if abort() {
            return None;
        }
        let start = (y * w) as usize;
        // The back buffer's row becomes the film's (a row the plan gives no sample is only
        // copied: adaptive passes late in a render touch few rows).
        row.copy_from_slice(old);
        let mut recorder = learner.recorder(y);
        let mut counts = RayCounts::default();
        if let PassPlan::PerPixel(v) = plan
            && v[start..start + w as usize].iter().all(|&n| n == 0)
        {
            return Some((counts, recorder));
        }
        for (x, px) in row.iter_mut().enumerate() {
            let pixel = start as u32 + x as u32;
            let ctx = PathContext {
                pixel,
                pass: input.pass,
                pixel_estimate: learner.pixel_estimate(pixel),
                plain: learner.pixel_plain(pixel),
            };
            recorder.begin_pixel(&ctx);
            for _ in 0..plan.samples_of(start + x) {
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
        Some((counts, recorder))
    };
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        pool.install(|| match order {
            // One row per task: adaptive passes give rows very different amounts of work (the
            // active pixels are scattered), and single-row tasks let the threads share it out.
            RowOrder::Natural => back
                .pixels
                .par_chunks_mut(w as usize)
                .zip(film.pixels.par_chunks(w as usize))
                .enumerate()
                .with_max_len(1)
                .map(|(y, (row, old))| render_row(y as u32, row, old))
                .collect::<Vec<_>>(),
            RowOrder::Spread => {
                let mut rows: Vec<_> = back
                    .pixels
                    .chunks_mut(w as usize)
                    .zip(film.pixels.chunks(w as usize))
                    .enumerate()
                    .map(|(y, (row, old))| (y as u32, row, old))
                    .collect();
                rows.sort_unstable_by_key(|r| spread_key(r.0, h));
                let mut out: Vec<_> = rows
                    .into_par_iter()
                    .with_max_len(1)
                    .map(|(y, row, old)| (y, render_row(y, row, old)))
                    .collect();
                out.sort_unstable_by_key(|r| r.0);
                out.into_iter().map(|r| r.1).collect()
            }
        })
    }));
    let rows_out = result.map_err(|panic| {
        PassFailure::Panicked(
            panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into()),
        )
    })?;
    if rows_out.iter().any(Option::is_none) {
        let mut cut = Cut {
            done: rows_out.iter().map(Option::is_some).collect(),
            counts: RayCounts::default(),
        };
        for (counts, _) in rows_out.iter().flatten() {
            cut.counts.add(counts);
        }
        return Err(PassFailure::Aborted(cut));
    }
    let mut out = PassOutput {
        counts: RayCounts::default(),
        recorders: Vec::with_capacity(rows_out.len()),
    };
    for (counts, recorder) in rows_out.into_iter().flatten() {
        out.counts.add(&counts);
        out.recorders.push(recorder);
    }
    Ok(out)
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
    let mut stream = SampleStream::new(input.seed, y * w + x, index);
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
