//! Comparing techniques honestly: error metrics against a reference ([`metrics`]), reference
//! renders ([`reference`]), timed runs of variants with convergence snapshots ([`runs`]),
//! plots ([`plot`]) and the verdict with its files ([`report`]).
//!
//! `lodestar compare` renders every variant — `bsdf` (the plain path-tracer baseline), `mis`,
//! then any others — with the same budget, one after another, and writes into its folder:
//!
//! | file | what |
//! |---|---|
//! | `results.csv` | variant, seconds, spp and every metric at every snapshot (`final` = 1 on the last) |
//! | `NAME.exr`, `NAME.png` | each variant's final image |
//! | `NAME_relmse.png` | its per-pixel relMSE in false colour (one log scale for all) |
//! | `reference.png` | the reference, tone-mapped like the variants |
//! | `error_vs_time.png/.svg` | log-log error against render time, one line per variant |
//! | `equal_time_relmse.png/.svg` | final relMSE per variant (`equal_spp_relmse` with `--equal spp`) |
//! | `report.md` | the table, speed-ups at equal error, the plots and images side by side |

pub mod metrics;
pub mod plot;
pub mod reference;
pub mod report;
pub mod runs;

use crate::film::{Film, Pixel};
use crate::render::{self, Prepared};
use glam::Vec3;
use metrics::Errors;
use report::{Metric, Verdict};
use runs::{Budget, Run, Setup, Variant};
use std::path::{Path, PathBuf};

/// Why a comparison (or a reference render, or a metrics run) failed.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Output(#[from] crate::film::output::OutputError),
    #[error(transparent)]
    Prepare(#[from] render::PrepareError),
    #[error(transparent)]
    Write(#[from] render::WriteError),
    #[error(transparent)]
    Metrics(#[from] metrics::MetricsError),
    /// Something about one variant (its settings or its run).
    #[error("variant {variant}: {source}")]
    Variant {
        variant: String,
        #[source]
        source: Box<CompareError>,
    },
    #[error("cannot read the variants {}: {source}", .path.display())]
    ReadVariants {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An entry of a variants file is refused.
    #[error("{}: {source}", .path.display())]
    VariantsFile {
        path: PathBuf,
        #[source]
        source: Box<CompareError>,
    },
    /// A test image and its reference differ in size.
    #[error("{} is {}×{} but the reference {} is {}×{}", .image.display(), .size.0, .size.1, .reference.display(), .reference_size.0, .reference_size.1)]
    SizeMismatch {
        image: PathBuf,
        size: (u32, u32),
        reference: PathBuf,
        reference_size: (u32, u32),
    },
    #[error("the reference {} has {count} NaN or infinite pixels", .path.display())]
    NonFiniteReference { path: PathBuf, count: usize },
    #[error("cannot create the output folder {}: {source}", .path.display())]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {}: {source}", .path.display())]
    WriteFile {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// plotters failed drawing the plot `path`.
    #[error("cannot draw {}: {message}", .path.display())]
    Draw { path: PathBuf, message: String },
    /// plotters failed writing the SVG `path`.
    #[error("cannot write {}: {message}", .path.display())]
    PlotWrite { path: PathBuf, message: String },
    /// A plot of no data (no positive finite values).
    #[error("nothing to plot in {}{}", .path.display(), if *.empty_errors { ": no positive finite errors" } else { "" })]
    NothingToPlot { path: PathBuf, empty_errors: bool },
    /// Any other refusal, in words: a malformed `--variant`, `--metric` or variants file, a
    /// render's own failure, an interruption, a budget too small.
    #[error("{0}")]
    Invalid(String),
}

impl From<String> for CompareError {
    fn from(message: String) -> Self {
        Self::Invalid(message)
    }
}

impl From<&str> for CompareError {
    fn from(message: &str) -> Self {
        Self::Invalid(message.to_string())
    }
}

impl CompareError {
    /// `self`, said of the variant `name`.
    pub fn in_variant(self, name: &str) -> Self {
        Self::Variant {
            variant: name.to_string(),
            source: Box::new(self),
        }
    }
}

/// A whole comparison.
#[derive(Clone, Debug)]
pub struct CompareOptions {
    /// A render TOML or a glTF.
    pub scene: PathBuf,
    pub config_file: Option<PathBuf>,
    /// Overrides for every variant.
    pub sets: Vec<String>,
    pub reference: PathBuf,
    pub budget: Budget,
    pub out_dir: PathBuf,
    /// Variants after the standard `bsdf` and `mis`.
    pub variants: Vec<Variant>,
    pub metric: Metric,
    /// Fraction of per-pixel errors the trimmed relMSE discards.
    pub discard: f64,
    /// Cancels the runs (Ctrl-C).
    pub cancel: crate::render::CancelToken,
    /// No per-variant progress lines on stderr.
    pub quiet: bool,
}

/// What a comparison found and wrote.
pub struct Outcome {
    pub report: PathBuf,
    pub verdicts: Vec<Verdict>,
    pub files: Vec<PathBuf>,
}

/// A film holding `rgb` as one sample per pixel (to write images that were not rendered).
pub fn film_from_rgb(width: u32, height: u32, rgb: &[Vec3]) -> Film {
    let mut f = Film::new(width, height);
    for (p, c) in f.pixels.iter_mut().zip(rgb) {
        *p = Pixel::default();
        for k in 0..3 {
            p.sum[k].add(c[k] as f64);
            p.sum_sq[k].add(c[k] as f64 * c[k] as f64);
        }
        p.count = 1;
    }
    f
}

/// Reads an EXR's RGB as (width, height, pixels).
fn read_rgb(path: &Path) -> Result<(u32, u32, Vec<Vec3>), CompareError> {
    let (w, h, px) = crate::film::output::read_exr_rgb(path)?;
    Ok((w as u32, h as u32, px))
}

/// The metrics between two EXR files of the same size: (width, height, errors).
pub fn metrics_of_files(
    test: &Path,
    reference: &Path,
    discard: f64,
) -> Result<(u32, u32, Errors), CompareError> {
    let (w, h, img) = read_rgb(test)?;
    let (rw, rh, r) = read_rgb(reference)?;
    if (w, h) != (rw, rh) {
        return Err(CompareError::SizeMismatch {
            image: test.to_path_buf(),
            size: (w, h),
            reference: reference.to_path_buf(),
            reference_size: (rw, rh),
        });
    }
    Ok((w, h, metrics::compare_with(&img, &r, discard)?))
}

/// The `--json` object of `lodestar metrics`.
pub fn metrics_json(width: u32, height: u32, e: &Errors) -> serde_json::Value {
    serde_json::json!({
        "relmse": e.rel_mse,
        "relmse_trimmed": e.rel_mse_trimmed,
        "discard": e.discard,
        "discarded_pixels": e.discarded_pixels,
        "mse": e.mse,
        "mape": e.mape,
        "mean_ratio": e.mean_ratio,
        "bias": e.bias,
        "nonfinite_pixels": e.nonfinite_pixels,
        "epsilon": metrics::REL_MSE_EPSILON,
        "width": width,
        "height": height,
    })
}

/// The human-readable line of `lodestar metrics`.
pub fn metrics_line(e: &Errors) -> String {
    let mut s = format!(
        "relMSE {:.6} (all pixels; {:.6} with the top {:.1}% = {} pixels discarded)  MSE {:.6e}  MAPE {:.4}  mean ratio {:.5}  bias {:.4e}",
        e.rel_mse,
        e.rel_mse_trimmed,
        100.0 * e.discard,
        e.discarded_pixels,
        e.mse,
        e.mape,
        e.mean_ratio,
        e.bias
    );
    if e.nonfinite_pixels > 0 {
        s.push_str(&format!("  ({} non-finite pixels)", e.nonfinite_pixels));
    }
    s
}

/// Runs a comparison (see the module docs).
pub fn run(opts: &CompareOptions) -> Result<Outcome, CompareError> {
    let (w, h, reference) = read_rgb(&opts.reference)?;
    let bad = reference.iter().filter(|p| !p.is_finite()).count();
    if bad > 0 {
        return Err(CompareError::NonFiniteReference {
            path: opts.reference.clone(),
            count: bad,
        });
    }
    let variants = runs::assemble(opts.variants.clone())?;
    let setup = Setup {
        scene: opts.scene.clone(),
        config_file: opts.config_file.clone(),
        sets: opts.sets.clone(),
        width: w,
        height: h,
        budget: opts.budget,
    };
    // Every config is checked before anything renders.
    let configs = variants
        .iter()
        .map(|v| runs::variant_config(&setup, v))
        .collect::<Result<Vec<_>, _>>()?;
    let dir = &opts.out_dir;
    std::fs::create_dir_all(dir).map_err(|source| CompareError::CreateDir {
        path: dir.clone(),
        source,
    })?;
    crate::film::output::check_writable(&dir.join("results.csv"))?;

    let mut files = Vec::new();
    let mut all: Vec<Run> = Vec::new();
    let mut cache: Option<(String, Prepared)> = None;
    for (v, config) in variants.iter().zip(&configs) {
        let key = runs::prepare_key(config);
        if cache.as_ref().is_none_or(|(k, _)| *k != key) {
            drop(cache.take()); // free the previous scene first
            let p = render::prepare(config)?;
            if all.is_empty() {
                for warn in &p.scene.report.warnings {
                    eprintln!("warning: {warn}");
                }
            }
            cache = Some((key, p));
        }
        let prepared = &cache.as_ref().expect("just set").1;
        let run = runs::run_variant(
            prepared,
            v,
            config,
            opts.budget,
            &reference,
            opts.discard,
            &opts.cancel,
        )?;
        let fin = run.final_snapshot();
        if !opts.quiet {
            eprintln!(
                "{:<12} {:>7.2} s  {:>6} spp  relMSE {:.6}  ({} snapshots)",
                v.name,
                fin.seconds,
                fin.spp,
                fin.errors.rel_mse,
                run.snapshots.len()
            );
        }
        let exr = dir.join(format!("{}.exr", v.name));
        crate::film::output::write_exr(&run.film, &[], run.config.adaptive.estimator, &exr)?;
        let png = dir.join(format!("{}.png", v.name));
        crate::film::output::write_png(
            &run.film,
            config.output.exposure,
            config.output.tonemap,
            &png,
        )?;
        files.push(exr);
        files.push(png);
        all.push(run);
    }
    drop(cache);

    // Per-pixel error maps on one shared log scale: four decades below the largest 99.5th
    // percentile, rounded up to a power of ten.
    let maps = all
        .iter()
        .map(|r| metrics::rel_mse_map(&r.film.estimate(), &reference))
        .collect::<Result<Vec<_>, _>>()?;
    let mut q = 0.0f64;
    for m in &maps {
        let mut v: Vec<f64> = m.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            continue;
        }
        let k = ((v.len() - 1) as f64 * 0.995) as usize;
        v.select_nth_unstable_by(k, f64::total_cmp);
        q = q.max(v[k]);
    }
    let hi = if q > 0.0 {
        10f64.powf(q.log10().ceil())
    } else {
        1.0
    };
    let range = (hi * 1e-4, hi);
    for (r, m) in all.iter().zip(&maps) {
        let p = dir.join(format!("{}_relmse.png", r.variant.name));
        plot::false_colour_png(m, w, h, range.0, range.1, &p)?;
        files.push(p);
    }
    let ref_png = dir.join("reference.png");
    crate::film::output::write_png(
        &film_from_rgb(w, h, &reference),
        configs[0].output.exposure,
        configs[0].output.tonemap,
        &ref_png,
    )?;
    files.push(ref_png);

    let csv = dir.join("results.csv");
    std::fs::write(&csv, report::csv(&all)).map_err(|source| CompareError::WriteFile {
        path: csv.clone(),
        source,
    })?;
    files.push(csv);

    let metric = opts.metric;
    let mut verdicts = report::verdicts(&all, metric);
    for (v, r) in verdicts.iter_mut().zip(&all) {
        v.mean_offset = metrics::mean_offset(&r.film, &reference);
    }
    let series: Vec<plot::Series> = all
        .iter()
        .map(|r| plot::Series {
            name: r.variant.name.clone(),
            points: report::curve(r, metric),
        })
        .collect();
    let base_label = format!("{} final", all[0].variant.name);
    let scene_name = opts
        .scene
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let (curve_svg, curve_png) = ("error_vs_time.svg", "error_vs_time.png");
    plot::error_vs_time(
        &series,
        Some((&base_label, verdicts[0].final_error)),
        "render time (s)",
        metric.label(),
        &format!("{scene_name}: {} against time", metric.label()),
        &dir.join(curve_svg),
        &dir.join(curve_png),
    )?;
    files.push(dir.join(curve_svg));
    files.push(dir.join(curve_png));
    let (bars_stem, bars_title) = match opts.budget {
        Budget::Time(t) => (
            "equal_time_relmse",
            format!("{scene_name}: {} after {t} s", metric.label()),
        ),
        Budget::Spp(n) => (
            "equal_spp_relmse",
            format!("{scene_name}: {} at {n} spp", metric.label()),
        ),
    };
    let (bars_svg, bars_png) = (format!("{bars_stem}.svg"), format!("{bars_stem}.png"));
    let values: Vec<(String, f64)> = verdicts
        .iter()
        .map(|v| (v.name.clone(), v.final_error))
        .collect();
    plot::bars(
        &values,
        metric.label(),
        &bars_title,
        &dir.join(&bars_svg),
        &dir.join(&bars_png),
    )?;
    files.push(dir.join(&bars_svg));
    files.push(dir.join(&bars_png));

    let threads = match configs[0].render.threads {
        0 => std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        n => n,
    };
    let md = report::markdown(&report::ReportInput {
        scene: &opts.scene,
        reference: &opts.reference,
        reference_rel_mse: reference::read_estimate(&opts.reference),
        width: w,
        height: h,
        budget: opts.budget,
        metric,
        discard: opts.discard,
        threads,
        runs: &all,
        verdicts: &verdicts,
        curve_png,
        curve_svg,
        bars_png: &bars_png,
        bars_svg: &bars_svg,
        map_range: range,
    });
    let report_path = dir.join("report.md");
    std::fs::write(&report_path, md).map_err(|source| CompareError::WriteFile {
        path: report_path.clone(),
        source,
    })?;
    files.push(report_path.clone());
    Ok(Outcome {
        report: report_path,
        verdicts,
        files,
    })
}
