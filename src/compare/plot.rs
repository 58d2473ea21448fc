//! Plots for `lodestar compare`, drawn with plotters into SVG and PNG from the same code.
//!
//! Text is laid out and rasterised by `ab_glyph` with DejaVu Sans embedded in the binary (the
//! `dejavu` crate), so plots need no system font, fontconfig or FreeType. The PNG is drawn into
//! an in-memory RGB buffer and encoded by the `image` crate lodestar already uses. The SVG
//! names the font family `sans-serif` and leaves the glyphs to the viewer.
//!
//! The false-colour maps of per-pixel error use a small built-in colormap (a 9-stop sampling
//! of matplotlib's *inferno*, interpolated linearly in sRGB), on a log scale.

use super::CompareError;
use plotters::coord::Shift;
use plotters::coord::combinators::{BindKeyPoints, LogCoord, WithKeyPoints};
use plotters::coord::ranged1d::{IntoSegmentedCoord, SegmentValue};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;
use std::sync::Once;

/// One line of a plot: a name and its (x, y) points.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// Line colours (Tableau 10), in series order.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

pub fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

const SIZE: (u32, u32) = (960, 600);

static FONT: Once = Once::new();

fn register_font() {
    FONT.call_once(|| {
        // DejaVu Sans is a valid font: registering it cannot fail.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Tick labels: 0.5, 2, 30, 1e-4 …
fn format_tick(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (1e-3..1e4).contains(&a) {
        let s = format!("{v:.3}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    } else {
        format!("{v:.0e}")
    }
}

/// A short number for bar labels.
pub fn format_value(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e4).contains(&a) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// Runs `f` on an SVG backend for `svg` and on a bitmap backend that is saved as `png`.
macro_rules! on_both_backends {
    ($svg:expr, $png:expr, $f:expr) => {{
        register_font();
        {
            let root = SVGBackend::new($svg, SIZE).into_drawing_area();
            ($f)(&root).map_err(|e| draw_error($svg, e))?;
            root.present().map_err(|e| CompareError::PlotWrite {
                path: $svg.to_path_buf(),
                message: e.to_string(),
            })?;
        }
        let mut buf = vec![255u8; (SIZE.0 * SIZE.1 * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
            ($f)(&root).map_err(|e| draw_error($png, e))?;
            root.present().map_err(|e| draw_error($png, e))?;
        }
        save_rgb($png, SIZE.0, SIZE.1, buf)
    }};
}

/// [`CompareError::Draw`] for the plot `path`.
fn draw_error(path: &Path, e: impl std::fmt::Display) -> CompareError {
    CompareError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn save_rgb(path: &Path, w: u32, h: u32, bytes: Vec<u8>) -> Result<(), CompareError> {
    Ok(crate::film::output::save_rgb_png(w, h, bytes, path)?)
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// Positive, finite points only (a log axis has no place for the rest).
fn loggable(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    points
        .iter()
        .copied()
        .filter(|&(x, y)| x > 0.0 && y > 0.0 && x.is_finite() && y.is_finite())
        .collect()
}

/// A log-log plot of error against time, one line per series, with an optional dashed
/// horizontal line (label, level) — the baseline's final error.
pub fn error_vs_time(
    series: &[Series],
    level: Option<(&str, f64)>,
    x_label: &str,
    y_label: &str,
    title: &str,
    svg: &Path,
    png: &Path,
) -> Result<(), CompareError> {
    let clean: Vec<Series> = series
        .iter()
        .map(|s| Series {
            name: s.name.clone(),
            points: loggable(&s.points),
        })
        .collect();
    let all: Vec<(f64, f64)> = clean.iter().flat_map(|s| s.points.clone()).collect();
    if all.is_empty() {
        return Err(CompareError::NothingToPlot {
            path: svg.to_path_buf(),
            empty_errors: true,
        });
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in &all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if let Some((_, l)) = level
        && l > 0.0
        && l.is_finite()
    {
        y0 = y0.min(l);
        y1 = y1.max(l);
    }
    let (x0, x1) = (x0 / 1.25, x1 * 1.25);
    let (y0, y1) = (y0 / 1.6, y1 * 1.6);
    on_both_backends!(svg, png, |root| plot_lines(
        root,
        &clean,
        level,
        (x0, x1),
        (y0, y1),
        x_label,
        y_label,
        title
    ))
}

/// Labelled ticks at 1, 2, 5 × 10ᵏ (only 1 × 10ᵏ over more than four decades; every
/// integer multiple over less than one), light grid lines at every integer multiple of 10ᵏ.
/// (plotters' own log axis leaves out the ticks below the range's first power of ten.)
pub fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let (mut bold, mut light) = (Vec::new(), Vec::new());
    if !(lo > 0.0 && hi > lo && hi.is_finite()) {
        return (bold, light);
    }
    let decades = (hi / lo).log10();
    let picked: &[u32] = if decades > 4.0 {
        &[1]
    } else if decades < 1.0 {
        &[1, 2, 3, 4, 5, 6, 7, 8, 9]
    } else {
        &[1, 2, 5]
    };
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    for k in k0..=k1 {
        let p = 10f64.powi(k);
        for m in 1..=9u32 {
            let v = m as f64 * p;
            if v < lo || v > hi {
                continue;
            }
            light.push(v);
            if picked.contains(&m) {
                bold.push(v);
            }
        }
    }
    (bold, light)
}

fn log_axis(lo: f64, hi: f64) -> WithKeyPoints<LogCoord<f64>> {
    let (bold, light) = log_ticks(lo, hi);
    (lo..hi)
        .log_scale()
        .with_key_points(bold)
        .with_light_points(light)
}

#[allow(clippy::too_many_arguments)]
fn plot_lines<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    series: &[Series],
    level: Option<(&str, f64)>,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    x_label: &str,
    y_label: &str,
    title: &str,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(80)
        .build_cartesian_2d(log_axis(x0, x1), log_axis(y0, y1))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_label_formatter(&|x| format_tick(*x))
        .y_label_formatter(&|y| format_tick(*y))
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (i, s) in series.iter().enumerate() {
        let c = colour(i);
        chart
            .draw_series(LineSeries::new(s.points.clone(), c.stroke_width(2)))?
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(2)));
        chart.draw_series(s.points.iter().map(|&p| Circle::new(p, 3, c.filled())))?;
    }
    if let Some((name, l)) = level
        && l > 0.0
        && l.is_finite()
    {
        let style = RGBColor(60, 60, 60).stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(vec![(x0, l), (x1, l)], 6, 5, style))?
            .label(name.to_string())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(120, 120, 120))
        .draw()?;
    Ok(())
}

/// A bar chart, one bar per (name, value), value printed above each bar.
pub fn bars(
    values: &[(String, f64)],
    y_label: &str,
    title: &str,
    svg: &Path,
    png: &Path,
) -> Result<(), CompareError> {
    if values.is_empty() {
        return Err(CompareError::NothingToPlot {
            path: svg.to_path_buf(),
            empty_errors: false,
        });
    }
    let (lo, hi) = bar_range(values);
    on_both_backends!(svg, png, |root| plot_bars(
        root,
        values,
        (lo, hi),
        y_label,
        title
    ))
}

/// The log axis of a bar chart: from the power of ten below the smallest positive value to
/// a third of a decade above the largest (room for the labels), so bars an order of
/// magnitude apart are all visible; (0.1, 1) when no value is positive.
pub fn bar_range(values: &[(String, f64)]) -> (f64, f64) {
    let positive = values
        .iter()
        .map(|v| v.1)
        .filter(|v| *v > 0.0 && v.is_finite());
    let (min, max) = positive.fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    if max <= 0.0 {
        return (0.1, 1.0);
    }
    let lo = 10f64.powf(min.log10().floor());
    let lo = if lo >= min { lo / 10.0 } else { lo };
    (lo, max * 10f64.powf(1.0 / 3.0))
}

fn plot_bars<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    values: &[(String, f64)],
    (lo, hi): (f64, f64),
    y_label: &str,
    title: &str,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let n = values.len();
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(90)
        // An integer range's segments include its end: n bars take 0..n − 1.
        .build_cartesian_2d((0..n.saturating_sub(1)).into_segmented(), log_axis(lo, hi))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&|v| match v {
            SegmentValue::CenterOf(i) | SegmentValue::Exact(i) if *i < n => values[*i].0.clone(),
            _ => String::new(),
        })
        .y_label_formatter(&|y| format_tick(*y))
        .y_desc(y_label)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    // Bars rise from the axis' bottom; a value ≤ 0 or not finite has none (its label says it).
    let height = |v: f64| if v > lo && v.is_finite() { v } else { lo };
    for (i, (_, v)) in values.iter().enumerate() {
        let mut bar = Rectangle::new(
            [
                (SegmentValue::Exact(i), lo),
                (SegmentValue::Exact(i + 1), height(*v)),
            ],
            colour(i).filled(),
        );
        bar.set_margin(0, 0, 18, 18);
        chart.draw_series(std::iter::once(bar))?;
    }
    let style =
        TextStyle::from(("sans-serif", 15).into_font()).pos(Pos::new(HPos::Center, VPos::Bottom));
    chart.draw_series(values.iter().enumerate().map(|(i, (_, v))| {
        Text::new(
            format_value(*v),
            (SegmentValue::CenterOf(i), height(*v)),
            style.clone(),
        )
    }))?;
    Ok(())
}

/// matplotlib's inferno at 9 evenly spaced points (sRGB).
const INFERNO: [[u8; 3]; 9] = [
    [0, 0, 4],
    [31, 12, 72],
    [85, 15, 109],
    [136, 34, 106],
    [186, 54, 85],
    [227, 89, 51],
    [249, 140, 10],
    [249, 201, 50],
    [252, 255, 164],
];

/// The colormap at t ∈ [0, 1] (clamped).
pub fn inferno(t: f64) -> [u8; 3] {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        1.0
    };
    let x = t * (INFERNO.len() - 1) as f64;
    let i = (x.floor() as usize).min(INFERNO.len() - 2);
    let f = x - i as f64;
    let (a, b) = (INFERNO[i], INFERNO[i + 1]);
    let mix = |k: usize| (a[k] as f64 + (b[k] as f64 - a[k] as f64) * f).round() as u8;
    [mix(0), mix(1), mix(2)]
}

/// Writes a false-colour PNG of `values` (row-major, `w`×`h`) on a log scale from `lo` (black)
/// to `hi` (pale yellow); values ≤ lo are black, ≥ hi (and NaN) pale yellow.
pub fn false_colour_png(
    values: &[f64],
    w: u32,
    h: u32,
    lo: f64,
    hi: f64,
    path: &Path,
) -> Result<(), CompareError> {
    let (l0, l1) = (lo.max(f64::MIN_POSITIVE).log10(), hi.log10());
    let span = (l1 - l0).max(1e-9);
    let mut bytes = Vec::with_capacity(values.len() * 3);
    for &v in values {
        let t = if v.is_nan() {
            1.0
        } else if v <= lo {
            0.0
        } else {
            (v.log10() - l0) / span
        };
        bytes.extend_from_slice(&inferno(t));
    }
    save_rgb(path, w, h, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bar chart's log axis spans every positive value with room above: bars 100× apart
    /// are both visible (a linear axis drew the small one as a line).
    #[test]
    fn bar_axis_is_logarithmic_over_all_values() {
        let v = |x: &[f64]| x.iter().map(|&x| (String::new(), x)).collect::<Vec<_>>();
        let (lo, hi) = bar_range(&v(&[0.0123, 1.5, 0.0]));
        assert!((lo / 0.01 - 1.0).abs() < 1e-12, "{lo}");
        assert!(hi > 1.5 && hi < 4.0, "{hi}");
        let (lo, _) = bar_range(&v(&[0.01, 0.2]));
        assert!(
            lo < 0.01 * 0.99 && lo > 0.0009,
            "the smallest bar has height: {lo}"
        );
        assert_eq!(bar_range(&v(&[0.0, f64::NAN])), (0.1, 1.0));
    }

    #[test]
    fn colormap_ends_and_ticks() {
        assert_eq!(inferno(0.0), INFERNO[0]);
        assert_eq!(inferno(1.0), INFERNO[8]);
        assert_eq!(inferno(-3.0), INFERNO[0]);
        assert_eq!(inferno(f64::NAN), INFERNO[8]);
        assert_eq!(inferno(0.5), INFERNO[4]);
        assert_eq!(format_tick(0.5), "0.5");
        assert_eq!(format_tick(30.0), "30");
        assert_eq!(format_tick(0.0001), "1e-4");
        assert_eq!(format_tick(0.002), "0.002");
        let (bold, light) = log_ticks(0.3, 30.0);
        assert_eq!(bold, [0.5, 1.0, 2.0, 5.0, 10.0, 20.0]);
        assert_eq!(light.len(), 7 + 9 + 3);
        assert_eq!(log_ticks(1e-5, 1.0).0, [1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0]);
    }

    #[test]
    fn plots_write_svg_and_png() {
        let dir = tempfile::tempdir().unwrap();
        let s = [
            Series {
                name: "a".into(),
                points: vec![(0.5, 1.0), (1.0, 0.5), (2.0, 0.26)],
            },
            Series {
                name: "b".into(),
                points: vec![(0.5, 0.1), (1.0, 0.05), (2.0, 0.0)],
            },
        ];
        let (svg, png) = (dir.path().join("e.svg"), dir.path().join("e.png"));
        error_vs_time(
            &s,
            Some(("a final", 0.26)),
            "t (s)",
            "relMSE",
            "test",
            &svg,
            &png,
        )
        .unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.contains("<svg") && text.contains("relMSE"));
        let img = image::open(&png).unwrap();
        assert_eq!((img.width(), img.height()), SIZE);
        let (svg, png) = (dir.path().join("b.svg"), dir.path().join("b.png"));
        bars(
            &[("a".into(), 0.3), ("b".into(), 0.1)],
            "relMSE",
            "bars",
            &svg,
            &png,
        )
        .unwrap();
        assert!(std::fs::read_to_string(&svg).unwrap().contains("0.3000"));
        assert!(image::open(&png).is_ok());
    }
}
