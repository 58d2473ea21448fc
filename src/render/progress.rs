//! Progress reporting during a render: a bar on a terminal, one plain line per pass when
//! stderr is a file or a pipe (batch jobs, CI logs), nothing when quiet.

use std::io::IsTerminal;
use std::time::Duration;

/// Where progress goes.
pub(super) enum Progress {
    Off,
    /// A terminal: an indicatif bar redrawn after each pass.
    Bar(indicatif::ProgressBar),
    /// Not a terminal: a line per pass.
    Log,
}

/// What the driver knows after a pass.
pub(super) struct Status {
    pub passes: u32,
    /// Samples per pixel every pixel has (the planner's count).
    pub spp: u32,
    /// Samples per pixel on average.
    pub mean_spp: f64,
    /// The spp target (u32::MAX: none).
    pub target: u32,
    /// Render seconds so far and samples rendered in them (a resumed checkpoint's excluded).
    pub seconds: f64,
    pub new_samples: u64,
    /// Adaptive renders once they plan by error: (converged share, mean error estimate).
    pub adaptive: Option<(f32, f32)>,
}

/// The bar's layout: a fixed-width bar, so the line fits 80 columns with the message
/// (`status_text` keeps that to 29 characters); the elapsed time, position and ETA.
const BAR_TEMPLATE: &str = "{spinner} {elapsed_precise} {bar:10} {pos}/{len} spp ETA {eta} {msg}";
const TIMED_TEMPLATE: &str = "{spinner} {elapsed_precise} {bar:10} {msg}";

impl Progress {
    /// Progress for a render of `target` spp (u32::MAX: none) and an optional time budget.
    pub fn new(enabled: bool, target: u32, budget: Option<Duration>) -> Self {
        if !enabled {
            return Progress::Off;
        }
        if !std::io::stderr().is_terminal() {
            return Progress::Log;
        }
        let (len, template) = if target != u32::MAX {
            (target as u64, BAR_TEMPLATE)
        } else {
            (budget.map_or(0, |b| b.as_millis() as u64), TIMED_TEMPLATE)
        };
        let b = indicatif::ProgressBar::new(len);
        if let Ok(style) = indicatif::ProgressStyle::with_template(template) {
            b.set_style(style);
        }
        Progress::Bar(b)
    }

    /// Reports a completed pass.
    pub fn update(&self, s: &Status) {
        match self {
            Progress::Off => {}
            Progress::Log => eprintln!("{}", log_line(s)),
            Progress::Bar(b) => {
                b.set_message(status_text(s));
                if s.target != u32::MAX {
                    b.set_position(if s.adaptive.is_some() {
                        s.mean_spp as u64
                    } else {
                        s.spp as u64
                    });
                } else {
                    b.set_position((s.seconds * 1000.0) as u64);
                }
            }
        }
    }

    pub fn finish(&self) {
        if let Progress::Bar(b) = self {
            b.finish_and_clear();
        }
    }
}

/// The rate in Msamples/s.
fn rate(s: &Status) -> f64 {
    s.new_samples as f64 / s.seconds.max(1e-9) / 1e6
}

/// The bar's short message: rate, pass and, once the adaptive sampler plans by error, the
/// converged share and the mean error estimate (before that, "warm-up": there is no
/// estimate yet, rather than an infinite one).
pub(super) fn status_text(s: &Status) -> String {
    let r = rate(s);
    let mut t = if r >= 100.0 {
        format!("{r:.0}MS/s p{}", s.passes)
    } else {
        format!("{r:.1}MS/s p{}", s.passes)
    };
    match s.adaptive {
        Some((share, err)) if err.is_finite() => {
            let e = if (0.001..10.0).contains(&err) {
                format!("{err:.3}")
            } else {
                format!("{err:.1e}")
            };
            t += &format!(" {:.0}% err {e}", 100.0 * share);
        }
        Some(_) => t += " warm-up",
        None => {}
    }
    t
}

/// The line logged per pass when stderr is not a terminal.
pub(super) fn log_line(s: &Status) -> String {
    let target = if s.target == u32::MAX {
        String::new()
    } else {
        format!(" of {}", s.target)
    };
    let mut t = format!(
        "pass {}: {} spp{target} ({:.1} mean), {:.2} s, {:.2} Msamples/s",
        s.passes,
        s.spp,
        s.mean_spp,
        s.seconds,
        rate(s)
    );
    match s.adaptive {
        Some((share, err)) if err.is_finite() => {
            t += &format!(
                ", {:.1}% of pixels converged, mean error estimate {err:.4}",
                100.0 * share
            );
        }
        Some(_) => t += ", adaptive warm-up (uniform passes)",
        None => {}
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(adaptive: Option<(f32, f32)>) -> Status {
        Status {
            passes: 123,
            spp: 40,
            mean_spp: 64.0,
            target: 65536,
            seconds: 12345.6,
            // ≈ 9700 Msamples/s, beyond any CPU.
            new_samples: 120_000_000_000_000,
            adaptive,
        }
    }

    /// The bar's line fits 80 columns in the worst case (long timings, large counts, adaptive
    /// figures) — before, the message alone took ~60 columns and the bar shrank to nothing —
    /// and an adaptive render in its warm-up says so instead of "mean error inf".
    #[test]
    fn the_bar_fits_80_columns_and_never_shows_inf() {
        for a in [
            None,
            Some((0.0, f32::INFINITY)),
            Some((0.999, 1234.5678)),
            Some((1.0, 1.2345e-7)),
            Some((0.5, 0.0123)),
        ] {
            let msg = status_text(&status(a));
            // spinner, elapsed, bar, "65536/65536 spp", "ETA 99:59:59" and spaces.
            let fixed = "x 99:59:59 ".len() + 10 + " 65536/65536 spp ETA 99:59:59 ".len();
            assert!(fixed + msg.chars().count() <= 80, "{msg:?} too long");
            assert!(!msg.contains("inf"), "{msg}");
            assert!(!log_line(&status(a)).contains("inf"));
        }
        assert!(status_text(&status(Some((0.0, f32::INFINITY)))).contains("warm-up"));
        assert!(BAR_TEMPLATE.contains("{bar:10}") && !BAR_TEMPLATE.contains("wide_bar"));
    }
}
