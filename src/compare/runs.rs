//! Variants and the timed runs of `lodestar compare`.
//!
//! A **variant** is a name and a list of `--set` overrides (`section.key=value`), applied over
//! the scene's settings and the command line's. Two always come first: the baseline `bsdf`
//! (BSDF sampling only, throughput roulette — a plain path tracer) and `mis` (the default
//! integrator). Any later technique is compared by naming its keys, without new code here.
//!
//! Each run renders through [`render::render`] with a pass observer that computes the error
//! against the reference at geometric checkpoints — 0.5, 1, 2, 4, … s for equal time (started
//! lower for budgets under 4 s), 1, 2, 4, … spp for equal samples — and once more on the final
//! image. The driver excludes the observer's time from the run's clock and budget; the time
//! spent there is recorded too, so a report can show it.

use super::CompareError;
use super::metrics::{self, Errors};
use crate::config::{Config, ConfigBuilder};
use crate::film::Film;
use crate::render::{self, Prepared, RenderControl, RenderStats};
use glam::Vec3;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A named set of config overrides.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Variant {
    pub name: String,
    /// `section.key=value` assignments, applied in order.
    pub sets: Vec<String>,
}

impl Variant {
    pub fn new(name: &str, sets: &[&str]) -> Self {
        Self {
            name: name.to_string(),
            sets: sets.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// Parses `NAME=key=value,key=value,…` (or a bare `NAME` for the defaults). Commas inside
    /// brackets, braces or quotes do not split, so `NAME=environment.color=[1, 2, 3]` works.
    pub fn parse(spec: &str) -> Result<Self, CompareError> {
        let (name, rest) = spec.split_once('=').unwrap_or((spec, ""));
        let name = name.trim();
        check_name(name).map_err(|e| format!("--variant {spec}: {e}"))?;
        let sets = split_top_level(rest)
            .into_iter()
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect::<Vec<_>>();
        for s in &sets {
            if !s.contains('=') {
                return Err(
                    format!("--variant {spec}: `{s}` is not a section.key=value override").into(),
                );
            }
        }
        Ok(Self {
            name: name.to_string(),
            sets,
        })
    }
}

/// Names become file names: letters, digits, `-`, `_` and `.` only.
fn check_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("a variant needs a name (NAME=key=value,…)".into());
    }
    if name.starts_with('.')
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
    {
        return Err(format!(
            "variant name `{name}`: use letters, digits, '-', '_' and '.' only (it names files)"
        ));
    }
    Ok(())
}

/// Splits at commas that are not inside `[]`, `{}` or quotes.
fn split_top_level(s: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut depth = 0i32;
    let mut quote: Option<char> = None;
    let mut escaped = false;
    for c in s.chars() {
        if let Some(q) = quote {
            cur.push(c);
            if escaped {
                escaped = false;
            } else if c == '\\' && q == '"' {
                escaped = true;
            } else if c == q {
                quote = None;
            }
            continue;
        }
        match c {
            '"' | '\'' => {
                quote = Some(c);
                cur.push(c);
            }
            '[' | '{' => {
                depth += 1;
                cur.push(c);
            }
            ']' | '}' => {
                depth -= 1;
                cur.push(c);
            }
            ',' if depth == 0 => out.push(std::mem::take(&mut cur)),
            _ => cur.push(c),
        }
    }
    out.push(cur);
    out
}

/// The two variants every comparison starts with; the first is the baseline.
pub fn standard_variants() -> Vec<Variant> {
    vec![
        Variant::new(
            "bsdf",
            &["integrator.kind=\"bsdf\"", "integrator.rr=\"throughput\""],
        ),
        Variant::new("mis", &["integrator.kind=\"mis\""]),
    ]
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct VariantsFile {
    #[serde(default)]
    variant: Vec<VariantEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct VariantEntry {
    name: String,
    #[serde(default)]
    set: Vec<String>,
}

/// Reads a variants TOML:
///
/// ```toml
/// [[variant]]
/// name = "nee"
/// set = ["integrator.kind=\"nee\""]
/// ```
pub fn load_variants_file(path: &Path) -> Result<Vec<Variant>, CompareError> {
    let text = std::fs::read_to_string(path).map_err(|source| CompareError::ReadVariants {
        path: path.to_path_buf(),
        source,
    })?;
    parse_variants_toml(&text).map_err(|e| CompareError::VariantsFile {
        path: path.to_path_buf(),
        source: Box::new(e),
    })
}

/// Parses the text of a variants TOML (see [`load_variants_file`]).
pub fn parse_variants_toml(text: &str) -> Result<Vec<Variant>, CompareError> {
    let f: VariantsFile = toml::from_str(text).map_err(|e| {
        e.to_string()
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join(" ")
    })?;
    f.variant
        .into_iter()
        .map(|v| {
            check_name(&v.name)?;
            Ok(Variant {
                name: v.name,
                sets: v.set,
            })
        })
        .collect()
}

/// The standard variants followed by `extra`, with every name checked to be unique.
pub fn assemble(extra: Vec<Variant>) -> Result<Vec<Variant>, CompareError> {
    let mut all = standard_variants();
    for v in extra {
        if all.iter().any(|a| a.name == v.name) {
            return Err(format!(
                "variant `{}` is given twice (bsdf and mis are always run: pick another name)",
                v.name
            )
            .into());
        }
        all.push(v);
    }
    Ok(all)
}

/// What every variant gets alike.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Budget {
    /// Seconds of rendering per variant.
    Time(f64),
    /// Samples per pixel per variant.
    Spp(u32),
}

impl Budget {
    pub fn describe(&self) -> String {
        match self {
            Budget::Time(t) => format!("equal time, {t} s per variant"),
            Budget::Spp(n) => format!("equal samples, {n} spp per variant"),
        }
    }
}

/// The layers shared by every variant.
#[derive(Clone, Debug)]
pub struct Setup {
    /// A render TOML or a glTF.
    pub scene: PathBuf,
    /// An extra TOML layer.
    pub config_file: Option<PathBuf>,
    /// Overrides for every variant (from the command-line flags and `--set`).
    pub sets: Vec<String>,
    /// The reference's resolution, which every render takes.
    pub width: u32,
    pub height: u32,
    pub budget: Budget,
}

/// The config of one variant: defaults, scene, `--config`, the reference's resolution, the
/// shared overrides, the variant's overrides, then the budget (which a variant may not change).
pub fn variant_config(setup: &Setup, variant: &Variant) -> Result<Config, CompareError> {
    let ctx = |e: CompareError| e.in_variant(&variant.name);
    for s in &variant.sets {
        let key = s.split('=').next().unwrap_or("").trim();
        if key == "render.spp" || key == "render.time" {
            return Err(ctx(format!(
                "`{s}`: the budget is the comparison's (--time or --equal spp --spp), the same for every variant"
            )
            .into()));
        }
    }
    let mut b = ConfigBuilder::new();
    b.add_scene(&setup.scene)?;
    if let Some(c) = &setup.config_file {
        b.add_file(c)?;
    }
    b.set(&format!("render.width={}", setup.width))?;
    b.set(&format!("render.height={}", setup.height))?;
    for s in &setup.sets {
        b.set(s)?;
    }
    for s in &variant.sets {
        b.set(s).map_err(|e| ctx(e.into()))?;
    }
    match setup.budget {
        Budget::Time(t) => {
            b.set(&format!("render.time={t:?}"))?;
            b.set("render.spp=0")?;
        }
        Budget::Spp(n) => {
            b.set(&format!("render.spp={n}"))?;
            b.set("render.time=0.0")?;
        }
    }
    let c = b.build().map_err(|e| ctx(e.into()))?;
    if (c.render.width, c.render.height) != (setup.width, setup.height) {
        return Err(ctx(format!(
            "renders {}×{} but the reference is {}×{}: drop the width/height override",
            c.render.width, c.render.height, setup.width, setup.height
        )
        .into()));
    }
    Ok(c)
}

/// What `render::prepare` reads from a config: variants with equal keys share one prepared
/// scene. (Keep in step with `render::prepare`.)
pub fn prepare_key(c: &Config) -> String {
    // Everything `render::prepare` reads: the scene, the environment and the light sampler.
    serde_json::to_string(&(&c.scene, &c.environment, &c.integrator.light_sampler))
        .unwrap_or_default()
}

/// The error at one moment of a run.
#[derive(Clone, Copy, Debug)]
pub struct Snapshot {
    /// Render time so far (observer time excluded).
    pub seconds: f64,
    pub spp: u32,
    pub errors: Errors,
    /// The run's final image.
    pub is_final: bool,
}

/// One finished run.
pub struct Run {
    pub variant: Variant,
    pub config: Config,
    pub snapshots: Vec<Snapshot>,
    pub film: Film,
    pub stats: RenderStats,
    /// Time spent computing snapshots (not counted in the run's time).
    pub observer_seconds: f64,
}

impl Run {
    pub fn final_snapshot(&self) -> &Snapshot {
        self.snapshots
            .last()
            .expect("a run always has its final snapshot")
    }
}

/// Geometric checkpoints: the first pass (1 spp), then time points 0.5·2ᵏ s (starting lower,
/// down to budget/8, for short budgets) or spp points 2ᵏ.
#[derive(Clone, Copy, Debug)]
pub struct Schedule {
    next: f64,
    by_spp: bool,
    started: bool,
}

impl Schedule {
    pub fn new(budget: Budget) -> Self {
        match budget {
            Budget::Time(t) => {
                let mut first = 0.5;
                while first > t / 8.0 && first > 1e-3 {
                    first /= 2.0;
                }
                Self {
                    next: first,
                    by_spp: false,
                    started: false,
                }
            }
            Budget::Spp(_) => Self {
                next: 1.0,
                by_spp: true,
                started: false,
            },
        }
    }

    /// Whether a snapshot is due at (seconds, spp); advances past it if so.
    pub fn due(&mut self, seconds: f64, spp: u32) -> bool {
        let x = if self.by_spp { spp as f64 } else { seconds };
        let first = !self.started;
        self.started = true;
        if x < self.next && !first {
            return false;
        }
        while self.next <= x {
            self.next *= 2.0;
        }
        true
    }
}

/// Renders one variant with error snapshots against `reference` (row-major RGB at the
/// config's resolution). `discard` is the trimmed relMSE's fraction.
pub fn run_variant(
    prepared: &Prepared,
    variant: &Variant,
    config: &Config,
    budget: Budget,
    reference: &[Vec3],
    discard: f64,
    cancel: &render::CancelToken,
) -> Result<Run, CompareError> {
    let mut snapshots: Vec<Snapshot> = Vec::new();
    let mut observer_seconds = 0.0;
    let mut failure: Option<metrics::MetricsError> = None;
    let mut schedule = Schedule::new(budget);
    // Short passes resolve the early checkpoints; a few ms per pass of overhead at most.
    let max_pass_seconds = match budget {
        Budget::Time(t) => (t / 60.0).clamp(0.05, 0.25),
        Budget::Spp(_) => 0.25,
    };
    let result = {
        let mut observe = |film: &Film, seconds: f64, spp: u32| {
            if failure.is_some() || !schedule.due(seconds, spp) {
                return;
            }
            let t0 = Instant::now();
            match metrics::compare_with(&film.estimate(), reference, discard) {
                Ok(errors) => snapshots.push(Snapshot {
                    seconds,
                    spp,
                    errors,
                    is_final: false,
                }),
                Err(e) => failure = Some(e),
            }
            observer_seconds += t0.elapsed().as_secs_f64();
        };
        render::render(
            prepared,
            config,
            RenderControl {
                progress: false,
                observer: Some(&mut observe),
                max_pass_seconds,
                cancel: cancel.clone(),
                ..Default::default()
            },
        )
    };
    let ctx = |e: CompareError| e.in_variant(&variant.name);
    if let Some(e) = result.error {
        return Err(ctx(e.into()));
    }
    if let Some(e) = failure {
        return Err(ctx(e.into()));
    }
    if result.stats.interrupted {
        return Err(ctx("interrupted".into()));
    }
    if result.stats.spp == 0 {
        return Err(ctx(
            "not one sample per pixel fitted in the budget: give it more time".into(),
        ));
    }
    let errors = metrics::compare_with(&result.film.estimate(), reference, discard)
        .map_err(|e| ctx(e.into()))?;
    let last = Snapshot {
        seconds: result.stats.render_seconds,
        spp: result.stats.spp,
        errors,
        is_final: true,
    };
    match snapshots.last_mut() {
        Some(s) if s.spp == last.spp => *s = last,
        _ => snapshots.push(last),
    }
    Ok(Run {
        variant: variant.clone(),
        config: config.clone(),
        snapshots,
        film: result.film,
        stats: result.stats,
        observer_seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigError;

    #[test]
    fn parse_variant_specs() {
        let v = Variant::parse("nee=integrator.kind=nee").unwrap();
        assert_eq!(v, Variant::new("nee", &["integrator.kind=nee"]));
        let v = Variant::parse("deep=integrator.kind=\"mis\", integrator.max_depth=18").unwrap();
        assert_eq!(
            v.sets,
            vec!["integrator.kind=\"mis\"", "integrator.max_depth=18"]
        );
        let v = Variant::parse("env=environment.color=[1, 2, 3],render.seed=4").unwrap();
        assert_eq!(v.sets, vec!["environment.color=[1, 2, 3]", "render.seed=4"]);
        let v = Variant::parse("q=scene.camera=\"a,b\"").unwrap();
        assert_eq!(v.sets, vec!["scene.camera=\"a,b\""]);
        assert_eq!(Variant::parse("plain").unwrap().sets, Vec::<String>::new());
        assert_eq!(Variant::parse("plain=").unwrap().sets, Vec::<String>::new());
        assert!(Variant::parse("=integrator.kind=nee").is_err());
        assert!(Variant::parse("a/b=integrator.kind=nee").is_err());
        assert!(Variant::parse("x=integrator.kind").is_err());
    }

    #[test]
    fn variants_file_and_assembly() {
        let v = parse_variants_toml(
            "[[variant]]\nname = \"nee\"\nset = [\"integrator.kind=\\\"nee\\\"\"]\n\n[[variant]]\nname = \"shallow\"\nset = [\"integrator.max_depth=3\"]\n",
        )
        .unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].sets, vec!["integrator.kind=\"nee\""]);
        let all = assemble(v).unwrap();
        let names: Vec<_> = all.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["bsdf", "mis", "nee", "shallow"]);
        assert!(assemble(vec![Variant::new("mis", &[])]).is_err());
        assert!(parse_variants_toml("[[variant]]\nname = \"a\"\nsett = []\n").is_err());
        assert!(parse_variants_toml("[[variant]]\nname = \"a b\"\n").is_err());
    }

    #[test]
    fn configs_layer_and_keep_the_budget() {
        let setup = Setup {
            scene: PathBuf::from("scenes/cornell.gltf"),
            config_file: None,
            sets: vec!["integrator.max_depth=7".into()],
            width: 40,
            height: 30,
            budget: Budget::Time(2.5),
        };
        let all = standard_variants();
        let c = variant_config(&setup, &all[0]).unwrap();
        assert_eq!(c.integrator.kind, crate::integrator::IntegratorKind::Bsdf);
        assert_eq!(c.roulette(), crate::integrator::RouletteKind::Throughput);
        assert_eq!((c.render.width, c.render.height), (40, 30));
        assert_eq!((c.render.time, c.render.spp), (2.5, 0));
        assert_eq!(c.integrator.max_depth, 7);
        let m = variant_config(&setup, &all[1]).unwrap();
        assert_eq!(m.integrator.kind, crate::integrator::IntegratorKind::Mis);
        assert_eq!(prepare_key(&c), prepare_key(&m));
        let e = variant_config(&setup, &Variant::new("x", &["render.spp=4"])).unwrap_err();
        assert!(e.to_string().contains("budget"), "{e}");
        let e = variant_config(&setup, &Variant::new("x", &["render.width=8"])).unwrap_err();
        assert!(e.to_string().contains("reference"), "{e}");
        let e = variant_config(&setup, &Variant::new("y", &["integrator.kind=fast"])).unwrap_err();
        // The variant's own override is refused by the config, said of the variant.
        match &e {
            CompareError::Variant { variant, source } => {
                assert_eq!(variant, "y");
                assert!(
                    matches!(**source, CompareError::Config(ConfigError::BadValue { .. })),
                    "{source:?}"
                );
            }
            other => panic!("{other:?}"),
        }
        assert!(e.to_string().starts_with("variant y:"), "{e}");
        let spp = Setup {
            budget: Budget::Spp(16),
            ..setup
        };
        let c = variant_config(&spp, &all[1]).unwrap();
        assert_eq!((c.render.time, c.render.spp), (0.0, 16));
    }

    #[test]
    fn schedules_are_geometric() {
        let mut s = Schedule::new(Budget::Time(30.0));
        let due: Vec<f64> = [0.1, 0.2, 0.45, 0.6, 0.7, 1.2, 1.9, 2.1, 9.0, 9.5, 17.0]
            .into_iter()
            .filter(|&t| s.due(t, 0))
            .collect();
        // The first pass always, then 0.5, 1, 2, 4 (none between 4 and 8), 16.
        assert_eq!(due, [0.1, 0.6, 1.2, 2.1, 9.0, 17.0]);
        // Short budgets start lower: at most budget/8.
        let mut s = Schedule::new(Budget::Time(2.0));
        assert!(s.due(0.01, 1));
        assert!(!s.due(0.2, 0));
        assert!(s.due(0.25, 0));
        let mut s = Schedule::new(Budget::Spp(64));
        let due: Vec<u32> = [1, 3, 7, 15, 16, 17, 40, 64]
            .into_iter()
            .filter(|&n| s.due(0.0, n))
            .collect();
        assert_eq!(due, [1, 3, 7, 15, 16, 40, 64]);
    }
}
