//! One pass: every row of the film rendered in parallel into the same row of a second film
//! (the back buffer: the row is copied there, then the pass's samples are added), with one
//! learner recorder per row. The driver swaps the two films only when the whole pass
//! finished, so an interrupted, timed-out or failed pass is dropped cleanly, never
//! half-counted. The back buffer lives as long as the render: a pass allocates nothing and
//! copies each row once, in parallel, just before its samples are added to it (the pixels
//! are then warm in the cache).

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
    /// `abort` said stop (interrupt or hard deadline).
    Aborted,
    /// A worker panicked; the message.
    Panicked(String),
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
/// whose old contents are overwritten row by row); `abort` is polled per row. On success
/// `back` holds `film` plus this pass's samples; on failure its contents are unspecified.
pub fn run_pass<L: Learner>(
    pool: &rayon::ThreadPool,
    film: &Film,
    back: &mut Film,
    plan: &PassPlan,
    input: &PassInput,
    learner: &L,
    abort: &(dyn Fn() -> bool + Sync),
) -> Result<PassOutput<L::Recorder>, PassFailure> {
    let (w, h) = (film.width, film.height);
    assert_eq!(
        (back.width, back.height),
        (w, h),
        "back buffer of another size"
    );
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        pool.install(|| {
            // One row per task: adaptive passes give rows very different amounts of work (the
            // active pixels are scattered), and single-row tasks let the threads share it out.
            back.pixels
                .par_chunks_mut(w as usize)
                .zip(film.pixels.par_chunks(w as usize))
                .enumerate()
                .with_max_len(1)
                .map(|(y, (row, old))| {
                    let y = y as u32;
                    if abort() {
                        return None;
                    }
                    let start = (y * w) as usize;
                    // The back buffer's row becomes the film's (a row the plan gives no
                    // sample is only copied: adaptive passes late in a render touch few rows).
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
                })
                .collect::<Vec<_>>()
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
    let mut out = PassOutput {
        counts: RayCounts::default(),
        recorders: Vec::with_capacity(rows_out.len()),
    };
    for r in rows_out {
        let (counts, recorder) = r.ok_or(PassFailure::Aborted)?;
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
