//! What a comparison concludes: time to reach the baseline's error, speed-ups, and the files
//! that say so (`results.csv`, `report.md`).
//!
//! **Time to reach the baseline's final error** is read off each variant's error-versus-time
//! curve: the time from which the curve stays at or below the baseline's final error, found
//! between the last snapshot above that level and the next one, interpolated linearly in
//! log(error)–log(time). "Stays" (rather than "first dips") keeps a lucky noisy snapshot from
//! flattering a variant. A curve that ends above the level has **not reached** it; one that
//! starts below it reached it before its first snapshot, at a time the curve does not show:
//! it is **extrapolated** back from the first snapshot by the 1/t law of an unbiased
//! estimator (t ≈ t₁·e₁/level), and marked as such. (Taking the first snapshot's own time
//! instead gave two identical estimators speed-ups of 66× and 116×, depending only on when
//! their first snapshot fell.) The speed-up is the baseline's total time over that time.
//!
//! The **efficiency ratio** (error × time of the baseline over that of the variant) is the
//! speed-up that ideal 1/t convergence would predict from the two final images alone; it is
//! given beside the measured speed-up, never in its place.

use super::metrics::Errors;
use super::runs::{Budget, Run};
use std::fmt::Write as _;
use std::path::Path;

/// The error a comparison is judged on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Metric {
    /// relMSE over every pixel (the default).
    RelMse,
    /// relMSE with the top 0.1% (or `--discard`) per-pixel errors left out.
    RelMseTrimmed,
    Mse,
    Mape,
}

impl Metric {
    pub fn parse(s: &str) -> Result<Self, super::CompareError> {
        match s {
            "relmse" => Ok(Self::RelMse),
            "relmse_trimmed" => Ok(Self::RelMseTrimmed),
            "mse" => Ok(Self::Mse),
            "mape" => Ok(Self::Mape),
            _ => Err(format!("--metric {s}: expected relmse, relmse_trimmed, mse or mape").into()),
        }
    }

    /// The column name in `results.csv`.
    pub fn column(self) -> &'static str {
        match self {
            Self::RelMse => "relmse",
            Self::RelMseTrimmed => "relmse_trimmed",
            Self::Mse => "mse",
            Self::Mape => "mape",
        }
    }

    /// The name shown to people.
    pub fn label(self) -> &'static str {
        match self {
            Self::RelMse => "relMSE",
            Self::RelMseTrimmed => "trimmed relMSE",
            Self::Mse => "MSE",
            Self::Mape => "MAPE",
        }
    }

    pub fn of(self, e: &Errors) -> f64 {
        match self {
            Self::RelMse => e.rel_mse,
            Self::RelMseTrimmed => e.rel_mse_trimmed,
            Self::Mse => e.mse,
            Self::Mape => e.mape,
        }
    }
}

/// When a curve reaches a level (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reach {
    /// Already below the level at the first snapshot (at `first` seconds); `estimate` is the
    /// time extrapolated back by the 1/t law.
    Before {
        first: f64,
        estimate: f64,
    },
    /// At this (interpolated) time.
    At(f64),
    NotReached,
}

impl Reach {
    pub fn time(self) -> Option<f64> {
        match self {
            Reach::Before { estimate: t, .. } | Reach::At(t) => Some(t),
            Reach::NotReached => None,
        }
    }
}

/// The time from which `points` (time, error; in time order) stay at or below `level`.
pub fn time_to_reach(points: &[(f64, f64)], level: f64) -> Reach {
    let below = |e: f64| e <= level;
    let Some(last_above) = points.iter().rposition(|&(_, e)| !below(e)) else {
        return match points.first() {
            Some(&(t, e)) => Reach::Before {
                first: t,
                estimate: if e > 0.0 && level > 0.0 && e.is_finite() {
                    t * e / level
                } else {
                    t
                },
            },
            None => Reach::NotReached,
        };
    };
    if last_above + 1 >= points.len() {
        return Reach::NotReached;
    }
    let (t0, e0) = points[last_above];
    let (t1, e1) = points[last_above + 1];
    if !(e0.is_finite() && e0 > 0.0 && e1 > 0.0 && level > 0.0 && t0 > 0.0 && t1 > t0) {
        return Reach::At(t1);
    }
    let f = (level.ln() - e0.ln()) / (e1.ln() - e0.ln());
    Reach::At((t0.ln() + f.clamp(0.0, 1.0) * (t1.ln() - t0.ln())).exp())
}

/// A variant's verdict against the baseline.
#[derive(Clone, Debug)]
pub struct Verdict {
    pub name: String,
    pub final_error: f64,
    pub seconds: f64,
    pub reach: Reach,
    /// Baseline time / time to reach; `None` when not reached.
    pub speedup: Option<f64>,
    /// (error·time) of the baseline over that of the variant.
    pub efficiency_ratio: f64,
    /// The final image's mean against the reference's: (relative offset, z in units of its
    /// own noise; see [`crate::compare::metrics::mean_offset`]). 0 until set.
    pub mean_offset: (f64, f64),
}

impl Verdict {
    /// Is the final image's mean off the reference beyond its noise? Then it converges to
    /// another image, and its speed-up is no like-for-like comparison.
    pub fn biased(&self) -> bool {
        self.mean_offset.1.abs() > crate::compare::metrics::BIAS_Z
    }

    /// A warning for a biased variant, else `None`.
    pub fn bias_warning(&self) -> Option<String> {
        self.biased().then(|| {
            format!(
                "{}'s mean is {:+.2}% off the reference, {:.0}× its own noise (z = {:.1}): it converges to a different image (a depth limit, clamping, a bias) — its error and speed-up are not like for like",
                self.name,
                100.0 * self.mean_offset.0,
                self.mean_offset.1.abs(),
                self.mean_offset.1
            )
        })
    }
}

/// The curve of `run` in `metric`: (seconds, error) per snapshot.
pub fn curve(run: &Run, metric: Metric) -> Vec<(f64, f64)> {
    run.snapshots
        .iter()
        .map(|s| (s.seconds, metric.of(&s.errors)))
        .collect()
}

/// Verdicts of every run against the first (the baseline).
pub fn verdicts(runs: &[Run], metric: Metric) -> Vec<Verdict> {
    let Some(base) = runs.first() else {
        return Vec::new();
    };
    let level = metric.of(&base.final_snapshot().errors);
    let base_t = base.final_snapshot().seconds;
    runs.iter()
        .enumerate()
        .map(|(i, r)| {
            let fin = r.final_snapshot();
            let e = metric.of(&fin.errors);
            let reach = if i == 0 {
                Reach::At(base_t)
            } else {
                time_to_reach(&curve(r, metric), level)
            };
            Verdict {
                name: r.variant.name.clone(),
                final_error: e,
                seconds: fin.seconds,
                reach,
                speedup: reach.time().map(|t| base_t / t.max(1e-12)),
                efficiency_ratio: (level * base_t) / (e * fin.seconds),
                mean_offset: (0.0, 0.0),
            }
        })
        .collect()
}

/// The variant (not the baseline) with the largest speed-up, if any reached the level; a
/// biased variant is never named fastest.
pub fn fastest(verdicts: &[Verdict]) -> Option<&Verdict> {
    verdicts
        .iter()
        .skip(1)
        .filter(|v| v.speedup.is_some() && !v.biased())
        .max_by(|a, b| {
            a.speedup
                .unwrap_or(0.0)
                .total_cmp(&b.speedup.unwrap_or(0.0))
        })
}

/// `results.csv`: one row per snapshot; `final` = 1 on each run's final image.
pub fn csv(runs: &[Run]) -> String {
    let mut s =
        String::from("variant,seconds,spp,relmse,relmse_trimmed,mse,mape,mean_ratio,bias,final\n");
    for r in runs {
        for p in &r.snapshots {
            let e = &p.errors;
            let _ = writeln!(
                s,
                "{},{:.6},{},{:.9e},{:.9e},{:.9e},{:.9e},{:.9},{:.9e},{}",
                r.variant.name,
                p.seconds,
                p.spp,
                e.rel_mse,
                e.rel_mse_trimmed,
                e.mse,
                e.mape,
                e.mean_ratio,
                e.bias,
                u8::from(p.is_final)
            );
        }
    }
    s
}

/// Everything `report.md` says.
pub struct ReportInput<'a> {
    pub scene: &'a Path,
    pub reference: &'a Path,
    /// The reference's own estimated relMSE, when a `.error.json` lies beside it.
    pub reference_rel_mse: Option<f64>,
    pub width: u32,
    pub height: u32,
    pub budget: Budget,
    pub metric: Metric,
    pub discard: f64,
    pub threads: usize,
    pub runs: &'a [Run],
    pub verdicts: &'a [Verdict],
    /// File names (in the output folder) of the plots.
    pub curve_png: &'a str,
    pub curve_svg: &'a str,
    pub bars_png: &'a str,
    pub bars_svg: &'a str,
    /// The false-colour range.
    pub map_range: (f64, f64),
}

fn fmt_e(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v != 0.0 && !(1e-3..1e3).contains(&v.abs()) {
        format!("{v:.3e}")
    } else {
        format!("{v:.5}")
    }
}

fn fmt_reach(r: Reach) -> String {
    match r {
        Reach::Before { first, estimate } => {
            format!(
                "≈ {estimate:.3} s (extrapolated 1/t; below it at the first snapshot, {first:.2} s)"
            )
        }
        Reach::At(t) => format!("{t:.2} s"),
        Reach::NotReached => "not reached".into(),
    }
}

fn fmt_speedup(v: &Verdict) -> String {
    match (v.reach, v.speedup) {
        (Reach::Before { .. }, Some(s)) => format!("≈ {s:.2}× (extrapolated)"),
        (_, Some(s)) => format!("{s:.2}×"),
        _ => "—".into(),
    }
}

/// `report.md`.
pub fn markdown(r: &ReportInput) -> String {
    let mut s = String::new();
    let base = &r.verdicts[0].name;
    let label = r.metric.label();
    let scene_name = r
        .scene
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let _ = writeln!(s, "# lodestar compare — {scene_name}\n");
    let _ = writeln!(
        s,
        "- **Scene**: `{}`, {}×{}.",
        r.scene.display(),
        r.width,
        r.height
    );
    let _ = writeln!(
        s,
        "- **Reference**: `{}`{}.",
        r.reference.display(),
        match r.reference_rel_mse {
            Some(e) => format!(
                "; its own estimated relMSE is {} (from the `.error.json` beside it) — measured errors near that level are the reference's noise, not the variant's",
                fmt_e(e)
            ),
            None => "; its own remaining error is unknown (no `.error.json` beside it)".into(),
        }
    );
    let total_render: f64 = r.runs.iter().map(|x| x.stats.render_seconds).sum();
    let total_obs: f64 = r.runs.iter().map(|x| x.observer_seconds).sum();
    let _ = writeln!(
        s,
        "- **Budget**: {}. Time is render time only: scene loading, the BVH build and the error snapshots are excluded (snapshots took {:.3} s in all, {:.2}% of the render time, and the driver stops the clock while they run).",
        r.budget.describe(),
        total_obs,
        100.0 * total_obs / total_render.max(1e-9)
    );
    let _ = writeln!(
        s,
        "- **Machine**: {} worker threads. Timings on a shared machine move with its load; variants run one after another, never at once.",
        r.threads
    );
    let _ = writeln!(
        s,
        "- **Error**: relMSE = mean over pixels and channels of (v − r)² / (r² + 0.01), **all pixels kept**; \"trimmed\" relMSE discards the {:.1}% of pixels with the largest per-pixel relMSE. MAPE = mean |v − r| / (|r| + 0.01); mean ratio = mean luminance of the image / of the reference; bias = their difference. Speed-ups are judged on **{label}**.",
        100.0 * r.discard
    );
    let _ = writeln!(
        s,
        "- **Snapshots** at geometric points ({}), plus each final image; every one is in `results.csv`.\n",
        match r.budget {
            Budget::Time(_) => "time doubling from ≤ 0.5 s",
            Budget::Spp(_) => "spp doubling from 1",
        }
    );

    let _ = writeln!(s, "## Result\n");
    let base_err = r.verdicts[0].final_error;
    match fastest(r.verdicts) {
        Some(v) if v.speedup.is_some_and(|x| x > 1.0) => {
            let _ = writeln!(
                s,
                "Fastest to the baseline's final {label} ({}): **{}**, {} faster than {base} (reached at {}).\n",
                fmt_e(base_err),
                v.name,
                fmt_speedup(v),
                fmt_reach(v.reach)
            );
        }
        Some(v) => {
            let _ = writeln!(
                s,
                "No variant reached the baseline's final {label} ({}) sooner than {base} itself; the closest was **{}** ({}).\n",
                fmt_e(base_err),
                v.name,
                fmt_speedup(v)
            );
        }
        None => {
            let _ = writeln!(
                s,
                "No variant reached the baseline's final {label} ({}) within its budget.\n",
                fmt_e(base_err)
            );
        }
    }
    for v in r.verdicts.iter().filter(|v| v.biased()) {
        let _ = writeln!(
            s,
            "**Warning**: {}.\n",
            v.bias_warning().unwrap_or_default()
        );
    }
    let _ = writeln!(
        s,
        "| variant | overrides | time (s) | spp | Msamples/s | relMSE | trimmed relMSE | MSE | MAPE | mean ratio | bias | time to {base}'s final {label} | speed-up | efficiency ratio |"
    );
    let _ = writeln!(
        s,
        "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|"
    );
    for (run, v) in r.runs.iter().zip(r.verdicts) {
        let e = &run.final_snapshot().errors;
        let overrides = if run.variant.sets.is_empty() {
            "—".to_string()
        } else {
            run.variant
                .sets
                .iter()
                .map(|x| format!("`{}`", x.replace('|', "\\|")))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {} | {:.3} | {} | {} | {} | {} | {:.4} | {} | {} | {} | {:.2}× |",
            v.name,
            overrides,
            v.seconds,
            run.stats.spp,
            run.stats.samples_per_second / 1e6,
            fmt_e(e.rel_mse),
            fmt_e(e.rel_mse_trimmed),
            fmt_e(e.mse),
            fmt_e(e.mape),
            e.mean_ratio,
            fmt_e(e.bias),
            fmt_reach(v.reach),
            fmt_speedup(v),
            v.efficiency_ratio
        );
    }
    let _ = writeln!(
        s,
        "\n*Time to {base}'s final {label}*: the time from which the variant's curve stays at or below that level, interpolated log-log between the snapshots around it (\"≈ … extrapolated\": already below it at the first snapshot, so the time is extrapolated back from there by the 1/t law; \"not reached\": its final error is above it). *Speed-up* = {base}'s time ÷ that time. *Efficiency ratio* = ({label} × time) of {base} ÷ that of the variant: what ideal 1/t convergence would predict from the final images alone.\n"
    );

    let _ = writeln!(s, "## Convergence\n");
    let _ = writeln!(
        s,
        "![{label} against time, log-log]({}) ([SVG]({}))\n",
        r.curve_png, r.curve_svg
    );
    let _ = writeln!(
        s,
        "![final {label} per variant]({}) ([SVG]({}))\n",
        r.bars_png, r.bars_svg
    );

    let _ = writeln!(s, "## Images\n");
    let mut head = String::from("| reference |");
    let mut rule = String::from("|:-:|");
    let mut imgs = String::from("| ![reference](reference.png) |");
    let mut maps = String::from("| per-pixel relMSE → |");
    for run in r.runs {
        let n = &run.variant.name;
        let _ = write!(head, " {n} |");
        rule.push_str(":-:|");
        let _ = write!(imgs, " ![{n}]({n}.png) |");
        let _ = write!(maps, " ![{n} relMSE]({n}_relmse.png) |");
    }
    let _ = writeln!(s, "{head}\n{rule}\n{imgs}\n{maps}\n");
    let _ = writeln!(
        s,
        "Top row: tone-mapped final images (EXR beside each PNG). Bottom row: per-pixel relMSE (mean over channels) in false colour, log scale from {} (black) to {} (pale yellow), the same scale for every variant (inferno colormap).",
        fmt_e(r.map_range.0),
        fmt_e(r.map_range.1)
    );
    s
}

#[cfg(test)]
mod tests {

    /// A biased variant — mean 0.95 of the reference, as `max_depth 4` gave — is flagged
    /// and never named fastest, however fast; an unbiased one of the same noise is neither.
    #[test]
    fn biased_variants_are_flagged_not_fastest() {
        use crate::film::Film;
        use glam::Vec3;
        let reference = vec![Vec3::splat(0.5); 32 * 32];
        let noisy = |scale: f32| {
            let mut f = Film::new(32, 32);
            for (i, p) in f.pixels.iter_mut().enumerate() {
                for k in 0..16u32 {
                    let u = ((i as u32).wrapping_mul(2654435761) ^ k.wrapping_mul(40503)) % 1000;
                    let u = u as f32 / 1000.0;
                    p.add(Vec3::splat(scale * u), Vec3::ONE, Vec3::Z, 1.0);
                }
            }
            f
        };
        // Means of 16 hashed uniforms times 1.0 average ≈ 0.5: the reference.
        let (off, z) = crate::compare::metrics::mean_offset(&noisy(1.0), &reference);
        assert!(z.abs() < 5.0 && off.abs() < 0.01, "unbiased: {off} {z}");
        let (off, z) = crate::compare::metrics::mean_offset(&noisy(0.95), &reference);
        assert!(z < -5.0 && (off + 0.05).abs() < 0.01, "biased: {off} {z}");
        let v = |name: &str, speedup: f64, z: f64| Verdict {
            name: name.into(),
            final_error: 0.1,
            seconds: 1.0,
            reach: Reach::At(1.0 / speedup),
            speedup: Some(speedup),
            efficiency_ratio: speedup,
            mean_offset: (-0.05, z),
        };
        let vs = [
            v("bsdf", 1.0, 0.0),
            v("shallow", 9.0, -40.0),
            v("mis", 3.0, 0.7),
        ];
        assert!(vs[1].biased() && !vs[2].biased());
        assert_eq!(fastest(&vs).unwrap().name, "mis");
        assert!(vs[1].bias_warning().unwrap().contains("-5.00%"));
    }

    use super::*;

    #[test]
    fn reach_interpolates_log_log() {
        let pts = [(1.0, 1.0), (2.0, 0.5), (4.0, 0.25), (8.0, 0.125)];
        // 0.35 lies between 2 s (0.5) and 4 s (0.25): on the 1/t line, t = 1/0.35.
        match time_to_reach(&pts, 0.35) {
            Reach::At(t) => assert!((t - 1.0 / 0.35).abs() < 1e-9, "{t}"),
            r => panic!("{r:?}"),
        }
        assert_eq!(time_to_reach(&pts, 0.5), Reach::At(2.0));
        assert_eq!(
            time_to_reach(&pts, 2.0),
            Reach::Before {
                first: 1.0,
                estimate: 0.5
            }
        );
        // Two identical estimators (error 0.02/t) whose first snapshots fall at different
        // times are extrapolated to the same time, not credited with their snapshot times.
        let a = [(0.1, 0.2), (0.2, 0.1)];
        let b = [(0.05, 0.4), (0.4, 0.05)];
        let (ta, tb) = (
            time_to_reach(&a, 1.0).time().unwrap(),
            time_to_reach(&b, 1.0).time().unwrap(),
        );
        assert!(
            (ta - 0.02).abs() < 1e-12 && (tb - 0.02).abs() < 1e-12,
            "{ta} {tb}"
        );
        assert_eq!(time_to_reach(&pts, 0.1), Reach::NotReached);
        assert_eq!(time_to_reach(&[], 0.1), Reach::NotReached);
        // A noisy dip below the level that comes back up does not count.
        let noisy = [(1.0, 1.0), (2.0, 0.2), (4.0, 0.4), (8.0, 0.1)];
        match time_to_reach(&noisy, 0.3) {
            Reach::At(t) => assert!(t > 4.0 && t < 8.0, "{t}"),
            r => panic!("{r:?}"),
        }
        // Zero error counts as below; NaN as above.
        assert_eq!(
            time_to_reach(&[(1.0, 1.0), (2.0, 0.0)], 0.5),
            Reach::At(2.0)
        );
        assert_eq!(
            time_to_reach(&[(1.0, 1.0), (2.0, f64::NAN)], 0.5),
            Reach::NotReached
        );
    }

    #[test]
    fn metric_names() {
        for m in ["relmse", "relmse_trimmed", "mse", "mape"] {
            assert_eq!(Metric::parse(m).unwrap().column(), m);
        }
        assert!(Metric::parse("psnr").is_err());
    }
}
