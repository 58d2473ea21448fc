//! `lodestar reference`: a high-sample render meant as ground truth, with its own estimated
//! remaining error written beside it.
//!
//! Settings are the plain, robust ones whatever the layers say: the `mis` integrator, a fixed
//! sample count with no time budget (so nothing stops it early), no clamping (lodestar has
//! none) and no adaptive sampling (`adaptive.enabled` is forced off). Russian roulette stays as
//! configured: it is unbiased.
//!
//! Beside `ref.exr` (linear RGB plus the `spp` and `variance.R/G/B` channels — the per-pixel
//! variance of the mean) go `ref.png` and `ref.error.json`, whose `estimated_rel_mse` is the
//! reference's own expected relMSE against the true image: the mean over pixels and channels of
//! Var[mean] / (mean² + 0.01). A test image compared against this reference measures about its
//! own relMSE *plus* this figure (the two noises are independent), so it is the floor under any
//! comparison made with it.

use super::CompareError;
use super::metrics::REL_MSE_EPSILON;
use crate::config::{Config, ConfigBuilder, ConfigError, toml_string};
use crate::film::Film;
use crate::film::output::Aov;
use crate::integrator::IntegratorKind;
use crate::render::{self, RenderControl, RenderStats};
use std::path::{Path, PathBuf};

/// What to render.
#[derive(Clone, Debug)]
pub struct ReferenceOptions {
    pub scene: PathBuf,
    pub config_file: Option<PathBuf>,
    /// Overrides from the command line (`--set`, `--width`, …).
    pub sets: Vec<String>,
    pub spp: u32,
    pub out: PathBuf,
    pub progress: bool,
    /// Cancels the render (Ctrl-C).
    pub cancel: render::CancelToken,
}

/// What was written.
pub struct ReferenceSummary {
    pub exr: PathBuf,
    pub png: PathBuf,
    pub json: PathBuf,
    pub estimated_rel_mse: f64,
    pub stats: RenderStats,
    /// Settings of the layers that the reference overrode, for a warning.
    pub overridden: Vec<String>,
}

/// The JSON written beside a reference: `ref.exr` → `ref.error.json`.
pub fn error_json_path(reference: &Path) -> PathBuf {
    reference.with_extension("error.json")
}

/// The reference's config, and what of the user's layers it had to override.
pub fn reference_config(opts: &ReferenceOptions) -> Result<(Config, Vec<String>), CompareError> {
    if opts.spp == 0 {
        return Err("reference: --spp must be at least 1".into());
    }
    let layers = |b: &mut ConfigBuilder| -> Result<(), ConfigError> {
        b.add_scene(&opts.scene)?;
        if let Some(c) = &opts.config_file {
            b.add_file(c)?;
        }
        for s in &opts.sets {
            b.set(s)?;
        }
        Ok(())
    };
    let mut plain = ConfigBuilder::new();
    layers(&mut plain)?;
    // The user's layers alone may not validate (e.g. spp = 0 without a time): only for notes.
    let asked = plain.build().ok();
    let mut b = ConfigBuilder::new();
    layers(&mut b)?;
    b.set("integrator.kind=\"mis\"")?;
    b.set(&format!("render.spp={}", opts.spp))?;
    b.set("render.time=0.0")?;
    b.set("adaptive.enabled=false")?;
    b.set("output.aovs=[\"spp\", \"variance\"]")?;
    b.set("output.png=true")?;
    b.set(&format!(
        "output.file={}",
        toml_string(&opts.out.to_string_lossy())
    ))?;
    let config = b.build()?;
    let mut overridden = Vec::new();
    if let Some(a) = asked {
        if a.integrator.kind != IntegratorKind::Mis {
            overridden.push(format!("integrator.kind {:?} → mis", a.integrator.kind));
        }
        if a.render.time > 0.0 {
            overridden.push(format!(
                "render.time {} → none (references stop at their spp only)",
                a.render.time
            ));
        }
    }
    Ok((config, overridden))
}

/// Mean over pixels and channels of Var[mean] / (mean² + ε).
pub fn estimated_rel_mse(film: &Film) -> f64 {
    let mut s = 0.0;
    for p in &film.pixels {
        let m = p.mean();
        let v = p.variance_of_mean();
        for c in 0..3 {
            let r = m[c] as f64;
            s += v[c] as f64 / (r * r + REL_MSE_EPSILON);
        }
    }
    s / (3 * film.pixels.len().max(1)) as f64
}

/// The `estimated_rel_mse` of the `.error.json` beside `reference`, if there is one.
pub fn read_estimate(reference: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(error_json_path(reference)).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get("estimated_rel_mse")?.as_f64()
}

/// Renders and writes the reference.
pub fn render_reference(opts: &ReferenceOptions) -> Result<ReferenceSummary, CompareError> {
    let (config, overridden) = reference_config(opts)?;
    let exr = config.output_path();
    let json = error_json_path(&exr);
    crate::film::output::check_writable(&exr)?;
    crate::film::output::check_writable(&json)?;
    let prepared = render::prepare(&config)?;
    let result = render::render(
        &prepared,
        &config,
        RenderControl {
            progress: opts.progress,
            cancel: opts.cancel.clone(),
            ..Default::default()
        },
    );
    if let Some(e) = result.error {
        return Err(e.into());
    }
    if result.stats.interrupted {
        return Err(format!(
            "interrupted after {} of {} spp: no reference written",
            result.stats.spp, opts.spp
        )
        .into());
    }
    debug_assert!(config.output.aovs.contains(&Aov::Variance));
    let written = render::write_outputs(&result, &config)?;
    let png = exr.with_extension("png");
    let est = estimated_rel_mse(&result.film);
    let mean_var: f64 = result
        .film
        .pixels
        .iter()
        .map(|p| p.variance_of_mean().as_dvec3().element_sum() / 3.0)
        .sum::<f64>()
        / result.film.pixels.len().max(1) as f64;
    let doc = serde_json::json!({
        "reference": exr.file_name().map(|n| n.to_string_lossy().to_string()),
        "scene": config.scene.file,
        "width": config.render.width,
        "height": config.render.height,
        "spp": result.stats.spp,
        "render_seconds": result.stats.render_seconds,
        "seed": config.render.seed,
        "integrator": "mis",
        "max_depth": config.integrator.max_depth,
        "rr": config.roulette(),
        "estimated_rel_mse": est,
        "estimated_mse": mean_var,
        "epsilon": REL_MSE_EPSILON,
        "method": "estimated_rel_mse = mean over pixels and channels of Var[pixel mean] / (pixel mean² + epsilon), Var from the samples' own spread (sample variance / spp); the EXR's variance.R/G/B channels hold Var[pixel mean] per pixel. A test image measured against this reference shows about its own relMSE plus this.",
        "mean_radiance": result.stats.mean_radiance,
    });
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    std::fs::write(&json, text + "\n").map_err(|source| CompareError::WriteFile {
        path: json.clone(),
        source,
    })?;
    debug_assert!(written.iter().any(|w| Path::new(w) == png));
    Ok(ReferenceSummary {
        exr,
        png,
        json,
        estimated_rel_mse: est,
        stats: result.stats,
        overridden,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn forced_settings() {
        let opts = ReferenceOptions {
            scene: PathBuf::from("scenes/cornell.gltf"),
            config_file: None,
            sets: vec!["integrator.kind=bsdf".into(), "render.time=3".into()],
            spp: 100,
            out: PathBuf::from("/tmp/x/ref.exr"),
            progress: false,
            cancel: Default::default(),
        };
        let (c, notes) = reference_config(&opts).unwrap();
        assert_eq!(c.integrator.kind, IntegratorKind::Mis);
        assert_eq!((c.render.spp, c.render.time), (100, 0.0));
        assert!(c.output.aovs.contains(&Aov::Variance));
        assert_eq!(notes.len(), 2, "{notes:?}");
        assert_eq!(
            error_json_path(Path::new("/tmp/x/ref.exr")),
            Path::new("/tmp/x/ref.error.json")
        );
        let zero = ReferenceOptions { spp: 0, ..opts };
        assert!(reference_config(&zero).is_err());
    }

    #[test]
    fn estimate_of_own_error() {
        // Samples 0 and 2: mean 1, sample variance 2, variance of the mean 1.
        let mut f = Film::new(1, 1);
        for v in [0.0, 2.0] {
            f.pixels[0].add(Vec3::splat(v), Vec3::ZERO, Vec3::ZERO, 0.0);
        }
        let e = estimated_rel_mse(&f);
        assert!((e - 1.0 / 1.01).abs() < 1e-9, "{e}");
    }
}
