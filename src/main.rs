//! The `lodestar` command line: parses arguments, calls the library, reports errors as one
//! paragraph and a non-zero exit code.

use clap::{Parser, Subcommand};
use lodestar::config::{Config, ConfigBuilder};
use lodestar::render::{self, RenderControl};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// A command's failure: one of the library's error types (`ConfigError`, `LoadError`,
/// `CheckpointError`, `MergeError`, `CompareError`, …) or a message of the command line's own.
/// [`main`] prints its text as one paragraph and exits with status 1.
type CliError = Box<dyn std::error::Error>;

#[derive(Parser)]
#[command(
    name = "lodestar",
    version,
    about = "A CPU path tracer for glTF 2.0 scenes"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone, Default)]
struct RenderArgs {
    /// A render TOML (naming its glTF in [scene] file) or a .gltf/.glb file (not needed with
    /// --resume).
    #[arg(required_unless_present = "resume")]
    scene: Option<PathBuf>,
    /// Samples per pixel.
    #[arg(long)]
    spp: Option<u32>,
    /// Time budget in seconds (alone: render for that long whatever spp the config names).
    #[arg(long)]
    time: Option<f64>,
    /// Output EXR path (the PNG preview goes beside it).
    #[arg(long)]
    out: Option<PathBuf>,
    /// bsdf | nee | mis
    #[arg(long)]
    integrator: Option<String>,
    /// Write the render summary as JSON.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Adaptive sampling: on | off.
    #[arg(long, value_parser = ["on", "off"])]
    adaptive: Option<String>,
    /// Adaptive sampling's relative error target (e.g. 0.01).
    #[arg(long)]
    threshold: Option<f32>,
    /// Path guiding: on | off (the [guiding] section has its settings).
    #[arg(long, value_parser = ["on", "off"])]
    guiding: Option<String>,
    /// Write a false-colour PNG of the per-pixel sample counts.
    #[arg(long)]
    spp_map: Option<PathBuf>,
    /// Write the full render state here at the end (and every --checkpoint-every seconds).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Seconds between checkpoints (0 = only at the end; needs --checkpoint).
    #[arg(long, value_name = "S")]
    checkpoint_every: Option<f64>,
    /// Continue a checkpointed render (its settings, with --spp/--time/--out/... overriding).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Instead of rendering, re-trace pixel X,Y's samples (the first --spp of them) and print
    /// every path vertex: position, lobe, pdfs, throughput, MIS weights, light samples.
    #[arg(long, value_name = "X,Y")]
    debug_pixel: Option<String>,
    #[command(flatten)]
    shard: ShardArgs,
    #[command(flatten)]
    common: CommonArgs,
}

/// Render farms (README, "Render farms"): render one shard of the sample indices.
#[derive(clap::Args, Clone, Default)]
struct ShardArgs {
    /// Render only shard I of N (I from 0): the sample indices ≡ I mod N, written in the
    /// checkpoint format (to --checkpoint, or NAME.shard-I-of-N.ckpt beside --out) instead of
    /// an image, for `lodestar merge`.
    #[arg(long, value_name = "I/N", conflicts_with = "shard_index_env")]
    shard: Option<String>,
    /// Read the shard index I from this environment variable (SLURM_ARRAY_TASK_ID,
    /// JOB_COMPLETION_INDEX, …); N from --shard-count.
    #[arg(long, value_name = "VAR", requires = "shard_count")]
    shard_index_env: Option<String>,
    /// The number of shards N, with --shard-index-env.
    #[arg(long, value_name = "N", requires = "shard_index_env")]
    shard_count: Option<u32>,
}

impl ShardArgs {
    /// The `render.shard` override the flags give, if any.
    fn set(&self) -> Result<Option<String>, CliError> {
        let shard = match (&self.shard, &self.shard_index_env, self.shard_count) {
            (Some(s), _, _) => {
                lodestar::shard::Shard::parse(s).map_err(|e| format!("--shard: {e}"))?
            }
            (None, Some(var), Some(n)) => lodestar::shard::Shard::from_env(var, n)?,
            _ => return Ok(None),
        };
        Ok(Some(format!("render.shard=\"{shard}\"")))
    }
}

#[derive(clap::Args)]
struct MergeArgs {
    /// The shard files (`render --shard I/N` writes them).
    #[arg(required = true)]
    shards: Vec<PathBuf>,
    /// Output EXR path (the PNG preview goes beside it).
    #[arg(long)]
    out: PathBuf,
    /// Merge even if shards are missing or unfinished, and say how many samples there are.
    #[arg(long)]
    allow_partial: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Render a scene to EXR (plus a PNG preview).
    Render(Box<RenderArgs>),
    /// Print what a scene contains: triangles, materials, lights, textures, bounds, BVH build time.
    Info {
        /// A render TOML or a .gltf/.glb file.
        scene: PathBuf,
        /// Also report the guiding field a checkpoint of this scene holds (regions, depth,
        /// samples, learned selection probabilities, cached products, memory).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
    },
    /// Error metrics of an EXR against a reference EXR (same as `metrics IMAGE REF`).
    Error {
        image: PathBuf,
        #[arg(long)]
        reference: PathBuf,
    },
    /// Error metrics between two EXRs: relMSE, MSE, MAPE, mean ratio, bias.
    Metrics(MetricsArgs),
    /// Render a ground-truth reference (MIS, fixed spp, no time budget) and its own error.
    Reference(ReferenceArgs),
    /// Render variants with equal time (or spp) and compare their error against a reference.
    Compare(CompareArgs),
    /// Merge render shards into the image (EXR, PNG, AOVs) one render would have made.
    Merge(MergeArgs),
}

#[derive(clap::Args)]
struct MetricsArgs {
    test: PathBuf,
    reference: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Fraction of largest per-pixel errors the trimmed relMSE discards.
    #[arg(long, default_value_t = lodestar::compare::metrics::DEFAULT_DISCARD)]
    discard: f64,
}

/// Settings shared by `render`, `reference` and `compare`, turned into `--set` overrides.
#[derive(clap::Args, Clone, Default)]
struct CommonArgs {
    /// An extra TOML layer applied over the scene's settings.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Image width in pixels (1–32768; render.width).
    #[arg(long)]
    width: Option<u32>,
    /// Image height in pixels (1–32768; render.height).
    #[arg(long)]
    height: Option<u32>,
    /// Worker threads (0 = one per core; at most 4 per core, more are capped with a warning).
    #[arg(long)]
    threads: Option<usize>,
    /// Random seed, 0–9223372036854775807: the image depends only on it and the sample
    /// count (render.seed).
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=i64::MAX as u64))]
    seed: Option<u64>,
    /// Any config key: --set section.key=value (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
    /// No progress output.
    #[arg(long, short)]
    quiet: bool,
}

impl CommonArgs {
    /// The overrides the named flags give, without the `--set` ones: (the flag as typed, its
    /// `section.key=value`).
    fn flag_sets(&self) -> Vec<(String, String)> {
        let mut v = Vec::new();
        if let Some(x) = self.width {
            v.push((format!("--width {x}"), format!("render.width={x}")));
        }
        if let Some(x) = self.height {
            v.push((format!("--height {x}"), format!("render.height={x}")));
        }
        if let Some(x) = self.threads {
            v.push((format!("--threads {x}"), format!("render.threads={x}")));
        }
        if let Some(x) = self.seed {
            v.push((format!("--seed {x}"), format!("render.seed={x}")));
        }
        v
    }

    /// All overrides: the named flags', then `--set`'s (which win).
    fn sets(&self) -> Vec<String> {
        let mut v: Vec<String> = self.flag_sets().into_iter().map(|(_, s)| s).collect();
        v.extend(self.set.iter().cloned());
        v
    }
}

#[derive(clap::Args)]
struct ReferenceArgs {
    /// A render TOML or a .gltf/.glb file.
    scene: PathBuf,
    /// Samples per pixel.
    #[arg(long)]
    spp: u32,
    /// Output EXR (the PNG and the .error.json go beside it).
    #[arg(long, default_value = "reference.exr")]
    out: PathBuf,
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(clap::Args)]
struct CompareArgs {
    /// A render TOML or a .gltf/.glb file.
    scene: PathBuf,
    /// The reference EXR; renders take its resolution.
    #[arg(long)]
    reference: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Render seconds per variant (equal time; default 30).
    #[arg(long)]
    time: Option<f64>,
    /// What every variant gets alike: time or spp.
    #[arg(long, default_value = "time", value_parser = ["time", "spp"])]
    equal: String,
    /// Samples per pixel per variant, with --equal spp.
    #[arg(long)]
    spp: Option<u32>,
    /// A variant after bsdf and mis: NAME=key=value,key=value (repeatable).
    #[arg(long = "variant", value_name = "NAME=KEY=VALUE,...")]
    variant: Vec<String>,
    /// A TOML of [[variant]] tables (name, set = [...]), run after --variant ones.
    #[arg(long)]
    variants: Option<PathBuf>,
    /// The error speed-ups are judged on: relmse, relmse_trimmed, mse or mape.
    #[arg(long, default_value = "relmse")]
    metric: String,
    /// Fraction of largest per-pixel errors the trimmed relMSE discards.
    #[arg(long, default_value_t = lodestar::compare::metrics::DEFAULT_DISCARD)]
    discard: f64,
    #[command(flatten)]
    common: CompareCommonArgs,
}

/// [`CommonArgs`] without `--width`/`--height`: every variant renders at the reference's
/// resolution, so those flags could only fail.
#[derive(clap::Args, Clone, Default)]
struct CompareCommonArgs {
    /// An extra TOML layer applied over the scene's settings.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Worker threads (0 = one per core; at most 4 per core, more are capped with a warning).
    #[arg(long)]
    threads: Option<usize>,
    /// Random seed, 0–9223372036854775807 (render.seed).
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=i64::MAX as u64))]
    seed: Option<u64>,
    /// Any config key: --set section.key=value (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
    /// No progress output.
    #[arg(long, short)]
    quiet: bool,
}

impl CompareCommonArgs {
    fn sets(&self) -> Vec<String> {
        CommonArgs {
            threads: self.threads,
            seed: self.seed,
            set: self.set.clone(),
            ..Default::default()
        }
        .sets()
    }
}

/// Builds the layered config for SCENE plus the command-line overrides.
fn build_config(args: &RenderArgs) -> Result<Config, CliError> {
    let mut b = ConfigBuilder::new();
    match (&args.resume, &args.scene) {
        (Some(ckpt), scene) => {
            // The checkpoint's settings are the base layer; flags still override them.
            let (stored, _, _) = lodestar::checkpoint::read(ckpt)?;
            if let Some(scene) = scene {
                check_resume_scene(scene, &stored, ckpt)?;
            }
            b.add_str(&stored.to_toml_string()?, ckpt)?;
        }
        (None, Some(scene)) => b.add_scene(scene)?,
        (None, None) => return Err("give a SCENE or --resume CHECKPOINT".into()),
    }
    if let Some(c) = &args.common.config {
        b.add_file(c)?;
    }
    let q = lodestar::config::toml_string;
    let path = |p: &PathBuf| q(&p.to_string_lossy());
    if let Some(v) = args.spp {
        b.set_from(&format!("--spp {v}"), &format!("render.spp={v}"))?;
    }
    if let Some(v) = args.time {
        b.set_from(&format!("--time {v}"), &format!("render.time={v:?}"))?;
        if args.spp.is_none() {
            // --time alone renders for that long whatever sample count the config names.
            b.set("render.spp=0")?;
        }
    }
    if let Some(v) = &args.out {
        b.set_from("--out", &format!("output.file={}", path(v)))?;
    }
    for (flag, v) in args.common.flag_sets() {
        b.set_from(&flag, &v)?;
    }
    if let Some(v) = &args.integrator {
        b.set_from(
            &format!("--integrator {v}"),
            &format!("integrator.kind={}", q(v)),
        )?;
    }
    if let Some(v) = &args.stats {
        b.set_from("--stats", &format!("output.stats={}", path(v)))?;
    }
    if let Some(v) = &args.adaptive {
        b.set(&format!("adaptive.enabled={}", v == "on"))?;
    }
    if let Some(v) = &args.guiding {
        b.set(&format!("guiding.enabled={}", v == "on"))?;
    }
    if let Some(v) = args.threshold {
        b.set_from(
            &format!("--threshold {v}"),
            &format!("adaptive.threshold={v:?}"),
        )?;
    }
    if let Some(v) = &args.spp_map {
        b.set_from("--spp-map", &format!("output.spp_map={}", path(v)))?;
    }
    if let Some(s) = args.shard.set()? {
        b.set(&s)?;
    }
    for s in &args.common.set {
        b.set(s)?;
    }
    Ok(b.build()?)
}

/// `render SCENE --resume CK` continues CK's scene: a SCENE that names another glTF is an
/// error, not silently replaced by the checkpoint's.
fn check_resume_scene(scene: &Path, stored: &Config, ckpt: &Path) -> Result<(), CliError> {
    let mut b = ConfigBuilder::new();
    b.add_scene(scene)?;
    let given = b.scene_file();
    let same = |a: &str, b: &str| {
        let c = |p: &str| std::fs::canonicalize(p).unwrap_or_else(|_| PathBuf::from(p));
        c(a) == c(b)
    };
    if given.is_empty() || same(&given, &stored.scene.file) {
        return Ok(());
    }
    Err(format!(
        "{} renders {given}, but the checkpoint {} is of {}: a resume continues the checkpoint's scene — drop the SCENE argument, or start a new render",
        scene.display(),
        ckpt.display(),
        stored.scene.file
    ).into())
}

/// The files a render writes, checked before it starts (writable, none the same as another).
fn check_render_outputs(config: &Config, checkpoint: Option<&PathBuf>) -> Result<(), CliError> {
    let exr = config.output_path();
    let mut outputs = vec![("the output (--out)", exr.clone())];
    if config.output.png {
        outputs.push((
            "the PNG preview (--out with .png)",
            exr.with_extension("png"),
        ));
    }
    if !config.output.stats.is_empty() {
        outputs.push(("--stats", PathBuf::from(&config.output.stats)));
    }
    if !config.output.spp_map.is_empty() {
        outputs.push(("--spp-map", PathBuf::from(&config.output.spp_map)));
    }
    if let Some(c) = checkpoint {
        outputs.push(("--checkpoint", c.clone()));
    }
    Ok(lodestar::film::output::check_outputs(&outputs)?)
}

/// `--checkpoint-every S`: a finite S ≥ 0, and only with `--checkpoint`.
fn checkpoint_every(args: &RenderArgs) -> Result<f64, CliError> {
    match (args.checkpoint_every, &args.checkpoint) {
        (None, _) => Ok(0.0),
        (Some(s), _) if !(s.is_finite() && s >= 0.0) => Err(format!(
            "--checkpoint-every {s}: expected a number of seconds ≥ 0 (0 = only at the end)"
        )
        .into()),
        (Some(_), None) => Err(
            "--checkpoint-every needs --checkpoint FILE (the file the checkpoints go to)".into(),
        ),
        (Some(s), Some(_)) => Ok(s),
    }
}

/// Prints each vertex of the paths it is handed.
struct TracePrinter {
    vertex: u32,
    /// The weight window's ratio s (integrator.rr_window), for the decision's bounds.
    window: f32,
}

impl lodestar::integrator::PathRecorder for TracePrinter {
    const ENABLED: bool = true;
    const DETAILED: bool = true;
    fn record_vertex(&mut self, parent: Option<u32>, v: &lodestar::integrator::PathVertex) -> u32 {
        let f = |a: glam::Vec3| format!("({:.4}, {:.4}, {:.4})", a.x, a.y, a.z);
        println!(
            "  vertex {}{}: p {} n {} throughput {} radiance so far {}",
            self.vertex,
            parent.map_or(String::new(), |p| format!(" (after vertex {p})")),
            f(v.position),
            f(v.normal),
            f(v.throughput),
            f(v.radiance_before)
        );
        if v.emission.max_element() > 0.0 {
            println!(
                "    emission {} × MIS weight {:.4}",
                f(v.emission),
                v.emission_weight
            );
        }
        match v.nee.light {
            Some(l) => println!(
                "    light sample: light {l}, light pdf {:.4e}, bsdf pdf {:.4e}, MIS weight {:.4}, {}contribution {}",
                v.nee.light_pdf,
                v.nee.bsdf_pdf,
                v.nee.mis_weight,
                if v.nee.occluded { "occluded, " } else { "" },
                f(v.nee.contribution)
            ),
            None => println!("    no light sample"),
        }
        if let (Some(i), Some(l)) = (v.pixel_estimate, v.adjoint) {
            let w = lodestar::integrator::WeightWindow::new(i / l, self.window);
            println!(
                "    weight window: pixel estimate Ĩ {i:.4e}, adjoint L̃ {l:.4e}, C {:.4e}, δ⁻ {:.4e}, δ⁺ {:.4e} (s = {}); path weight after the decision {:.4e}",
                i / l,
                w.lower,
                w.upper,
                self.window,
                lodestar::color::luminance(v.throughput)
            );
        }
        match v.decision {
            lodestar::integrator::Decision::Continue { survival: 1.0 } => {}
            d => println!("    termination at this vertex: {d:?}"),
        }
        if v.guide_probability > 0.0 {
            println!(
                "    guided vertex: guide selection probability {:.3}, {} sample, guide pdf {:.4e}",
                v.guide_probability,
                if v.guided { "guide" } else { "bsdf" },
                v.guide_pdf
            );
        }
        if v.pdf > 0.0 {
            println!(
                "    {} sample: lobe {:?}, wi {}, pdf {:.4e}, weight {}",
                if v.guided { "guide" } else { "bsdf" },
                v.lobe,
                f(v.wi),
                v.pdf,
                f(v.weight)
            );
        } else {
            println!("    no scattering sample (the path ends here)");
        }
        self.vertex += 1;
        self.vertex - 1
    }
    fn end_path(&mut self, radiance: glam::Vec3) {
        println!(
            "  path radiance ({:.5}, {:.5}, {:.5})",
            radiance.x, radiance.y, radiance.z
        );
    }
}

fn run_debug_pixel(args: &RenderArgs, spec: &str) -> Result<(), CliError> {
    let config = build_config(args)?;
    let parse = || -> Option<(u32, u32)> {
        let (x, y) = spec.split_once(',')?;
        Some((x.trim().parse().ok()?, y.trim().parse().ok()?))
    };
    let (x, y) =
        parse().ok_or_else(|| format!("--debug-pixel {spec}: expected X,Y (e.g. 120,64)"))?;
    if x >= config.render.width || y >= config.render.height {
        return Err(format!(
            "--debug-pixel {x},{y} is outside the {}×{} image",
            config.render.width, config.render.height
        )
        .into());
    }
    let prepared = render::prepare(&config)?;
    let n = if config.render.spp == 0 {
        16
    } else {
        config.render.spp
    };
    // A render that learns is traced with what it learns: its training passes first.
    let learner = render::learner_for(&prepared, &config).map(|mut l| {
        let mut c = config.clone();
        c.render.spp = (1u32 << config.guiding.training_passes.clamp(1, 12)) - 1;
        c.render.time = 0.0;
        let r = render::render_with(&prepared, &c, RenderControl::quiet(), &mut l);
        println!(
            "trained on {} spp first: {}",
            c.render.spp,
            r.stats.learner.map_or(String::new(), |s| format!(
                "{}, {} training samples, {} field nodes",
                s.name, s.training_samples, s.nodes
            ))
        );
        l
    });
    let mut sum = glam::Vec3::ZERO;
    for s in 0..n {
        println!("sample {s} of pixel ({x}, {y}):");
        let mut p = TracePrinter {
            vertex: 0,
            window: config.integrator.rr_window,
        };
        let r = match &learner {
            Some(l) => render::trace_pixel_with(&prepared, &config, l, (x, y), s, &mut p),
            None => render::trace_pixel(&prepared, &config, x, y, s, &mut p),
        };
        sum += r;
    }
    println!("mean of {n} samples: {:?}", (sum / n as f32).to_array());
    Ok(())
}

fn run_render(args: &RenderArgs) -> Result<(), CliError> {
    // First, so Ctrl-C / SIGTERM are handled from the start: during loading and the BVH
    // build they stop the render before it begins.
    let cancel = interrupt_token();
    if let Some(spec) = &args.debug_pixel {
        return run_debug_pixel(args, spec);
    }
    let every = checkpoint_every(args)?;
    let mut config = build_config(args)?;
    config.render.threads = capped_threads(config.render.threads);
    let shard_file = shard_file(&config, args)?;
    if shard_file.is_none() {
        check_render_outputs(&config, args.checkpoint.as_ref())?;
    }
    let resume = match &args.resume {
        Some(path) => {
            let (saved, film, state) = lodestar::checkpoint::read(path)?;
            if saved.render.shard != config.render.shard {
                // Its samples sit at the indices of the shard it was rendered as.
                return Err(format!(
                    "{} was rendered as shard \"{}\"; a resume cannot make it shard \"{}\"",
                    path.display(),
                    saved.render.shard,
                    config.render.shard
                )
                .into());
            }
            let (w, h) = (config.render.width, config.render.height);
            if (film.width, film.height) != (w, h) {
                return Err(format!(
                    "the checkpoint {} holds a {}×{} film but the render is {w}×{h}: resume at the checkpoint's size (drop --width/--height); nothing was written",
                    path.display(),
                    film.width,
                    film.height
                ).into());
            }
            Some((film, state))
        }
        None => None,
    };
    lodestar::memory::check_film(config.render.width, config.render.height)?;
    let prepared = render::prepare(&config)?;
    for w in &prepared.scene.report.warnings {
        eprintln!("warning: {w}");
    }
    if cancel.is_cancelled() {
        return Err("interrupted while loading the scene; nothing was rendered or written".into());
    }
    let result = render::render(
        &prepared,
        &config,
        RenderControl {
            progress: !args.common.quiet,
            resume,
            checkpoint: shard_file
                .clone()
                .or(args.checkpoint.clone())
                .map(|p| (p, every)),
            cancel,
            ..Default::default()
        },
    );
    if shard_file.is_none() && result.film.total_samples() == 0 {
        // Not one sample: writing would put a black image over a good file.
        return Err(result.error.unwrap_or_else(|| {
            format!(
                "{} before any row of the first pass ({}×{} pixels) finished; nothing was written{}",
                match result.stats.stop_reason {
                    render::StopReason::Interrupted => "interrupted".to_string(),
                    _ => format!("the time budget of {} s ended", config.render.time),
                },
                config.render.width,
                config.render.height,
                if result.stats.stop_reason == render::StopReason::Interrupted {
                    ""
                } else {
                    ": give more --time, or fewer pixels"
                }
            )
        })
        .into());
    }
    let written = match &shard_file {
        Some(path) => write_shard_outputs(&result, &config, path),
        None => render::write_outputs(&result, &config).map_err(CliError::from),
    };
    let s = &result.stats;
    eprintln!(
        "{}×{} · {:.1} spp{} in {} passes · {:.2} s ({}) · {:.2} Msamples/s{} · rays: {} camera, {} extension, {} shadow · load {:.3} s, BVH {:.3} s, light sampler {}{} · peak memory {:.1} MiB",
        s.width,
        s.height,
        s.mean_spp,
        if (s.mean_spp - s.spp as f64).abs() > 0.05 {
            format!(" (at least {} in every pixel)", s.spp)
        } else {
            String::new()
        },
        s.passes,
        s.render_seconds,
        s.stop_reason,
        s.samples_per_second / 1e6,
        if args.resume.is_some() {
            " (this run's samples)"
        } else {
            ""
        },
        s.rays.camera,
        s.rays.extension,
        s.rays.shadow,
        s.load_seconds,
        s.bvh_build_seconds,
        s.light_sampler,
        if s.light_sampler == "bvh" {
            format!(" (built in {:.3} s)", s.light_bvh_build_seconds)
        } else {
            String::new()
        },
        s.peak_memory_bytes as f64 / (1024.0 * 1024.0)
    );
    if let Some(c) = &s.light_choice {
        eprintln!("light sampler {}: {c}", s.light_sampler);
    }
    if let (Some(c), Some(e), Some(t)) = (s.converged_share, s.mean_error, s.adaptive_seconds) {
        eprintln!(
            "adaptive: {:.1}% of pixels converged, mean error estimate {e:.5}, bookkeeping {t:.3} s ({:.2}% of render time)",
            100.0 * c,
            100.0 * t / s.render_seconds.max(1e-9)
        );
    }
    if let Some(l) = &s.learner {
        eprintln!(
            "{}: {} training samples, {} field nodes ({:.1} MiB), updates {:.3} s ({:.2}% of render time), {:.1}% of vertices guided",
            l.name,
            l.training_samples,
            l.nodes,
            l.memory_bytes as f64 / (1024.0 * 1024.0),
            l.update_seconds,
            100.0 * l.update_seconds / s.render_seconds.max(1e-9),
            100.0 * l.guided_share
        );
        match (l.trial, l.stopped_after) {
            (Some(t), _) if !t.kept => eprintln!(
                "{}: switched off after the trial in pass {}: the plain path tracer was more efficient (relative variance × seconds per sample {}{} vs {}); the plain tracer rendered the rest",
                l.name,
                t.pass,
                trial_figure(t.technique),
                t.with_splitting
                    .map(|v| format!(", with splitting {}", trial_figure(Some(v))))
                    .unwrap_or_default(),
                trial_figure(t.plain)
            ),
            (trial, stopped) => {
                if let Some(t) = trial {
                    eprintln!(
                        "{}: kept after the trial in pass {} (relative variance × seconds per sample {} vs the plain tracer's {})",
                        l.name,
                        t.pass,
                        trial_figure(t.technique),
                        trial_figure(t.plain)
                    );
                    if t.with_splitting.is_some() {
                        eprintln!(
                            "{}: splitting {} after the trial (relative variance × seconds per sample roulette only {}, with splitting {})",
                            l.name,
                            if t.splitting_off { "kept off" } else { "on" },
                            trial_figure(t.technique),
                            trial_figure(t.with_splitting)
                        );
                    }
                }
                if let Some(p) = stopped {
                    eprintln!(
                        "{}: training stopped after pass {p}: it no longer paid (regions the paths visit do not guide, or paths rarely reach a vertex where roulette decides)",
                        l.name
                    );
                }
            }
        }
    }
    if let Some(stages) = s.stages.as_ref().filter(|st| st.len() > 1) {
        let list: Vec<String> = stages
            .iter()
            .map(|st| {
                let v = 0.5 * (st.variance[0] + st.variance[1]);
                format!("{:.0} spp × {v:.3}", st.spp)
            })
            .collect();
        eprintln!(
            "stages weighted by 1 / relative variance per sample: {}",
            list.join(", ")
        );
    }
    if s.pixels_without_samples > 0 {
        let n = s.width as u64 * s.height as u64;
        eprintln!(
            "warning: {} of {n} pixels ({:.1}%) have no sample: the time budget ended during the first pass ({} of {} rows finished); they are black in the image (the spp map, --spp-map, shows where): give more --time for a complete image",
            s.pixels_without_samples,
            100.0 * s.pixels_without_samples as f64 / n.max(1) as f64,
            s.partial_pass_rows,
            s.height
        );
    } else if s.partial_pass_rows > 0 {
        eprintln!(
            "note: the time budget cut the last pass: {} of {} rows have its samples (every pixel has at least {} spp)",
            s.partial_pass_rows, s.height, s.spp
        );
    }
    if s.invalid_samples > 0 {
        eprintln!(
            "warning: {} radiance samples were NaN, infinite or negative and were left out; the `invalid` AOV (output.aovs) shows where",
            s.invalid_samples
        );
    }
    match written {
        Ok(files) => eprintln!("wrote {}", files.join(", ")),
        Err(e) => return Err(e),
    }
    if let Some(e) = result.error {
        return Err(e.into());
    }
    if s.interrupted {
        return Err(format!(
            "interrupted after {} spp; the image so far was written",
            s.spp
        )
        .into());
    }
    Ok(())
}

/// A shard render's file (`--checkpoint`, else the resumed shard file, else beside the image),
/// checked writable; `None` for a whole render.
fn shard_file(config: &Config, args: &RenderArgs) -> Result<Option<PathBuf>, CliError> {
    let shard = lodestar::shard::Shard::parse(&config.render.shard)?;
    if shard.is_whole() {
        return Ok(None);
    }
    let path = args
        .checkpoint
        .clone()
        .or(args.resume.clone())
        .unwrap_or_else(|| shard.default_path(&config.output_path()));
    lodestar::film::output::check_writable(&path)?;
    Ok(Some(path))
}

/// A shard writes no image: its file (written by the render) and the stats JSON if asked.
fn write_shard_outputs(
    result: &render::RenderResult,
    config: &Config,
    path: &Path,
) -> Result<Vec<String>, CliError> {
    let mut written = vec![format!(
        "{} (shard {} of {} samples)",
        path.display(),
        config.render.shard,
        result.film.total_samples()
    )];
    written.extend(render::write_stats(result, config)?);
    Ok(written)
}

/// `lodestar merge`: every check first, then the image, as `render` writes it.
fn run_merge(args: &MergeArgs) -> Result<(), CliError> {
    let t0 = std::time::Instant::now();
    lodestar::film::output::check_writable(&args.out)?;
    let merged = lodestar::shard::merge(&args.shards, args.allow_partial)?;
    let mut config = merged.config;
    config.output.file = args.out.to_string_lossy().to_string();
    config.output.stats.clear();
    config.output.spp_map.clear();
    let film = merged.film;
    let tally = film.tally();
    let samples = tally.samples;
    let n_pixels = (film.width as f64 * film.height as f64).max(1.0);
    let result = render::RenderResult {
        stats: render::RenderStats {
            width: film.width,
            height: film.height,
            spp: tally.min_spp,
            samples,
            invalid_samples: tally.invalid,
            mean_radiance: film.mean().to_array(),
            ..Default::default()
        },
        film,
        error: None,
    };
    let written = render::write_outputs(&result, &config)?;
    for p in &merged.partial {
        eprintln!("warning: partial merge: {p}");
    }
    eprintln!(
        "merged {} of {} shards: {}×{}, {:.1} spp ({samples} samples{}) in {:.3} s; wrote {}",
        merged.shards,
        merged.of,
        result.stats.width,
        result.stats.height,
        samples as f64 / n_pixels,
        if config.render.spp > 0 && config.render.time == 0.0 {
            format!(" of the {} spp configured", config.render.spp)
        } else {
            String::new()
        },
        t0.elapsed().as_secs_f64(),
        written.join(", ")
    );
    Ok(())
}

/// `lodestar info --checkpoint FILE`: the guiding field the checkpoint holds.
fn run_field_report(path: &Path) -> Result<(), CliError> {
    let (_, _, state) = lodestar::checkpoint::read(path)?;
    let Some(learner) = state.learner else {
        return Err(format!(
            "{} holds no guiding field (the render had guiding and adjoint roulette off)",
            path.display()
        )
        .into());
    };
    println!("guiding field of {}:", path.display());
    print!("{}", render::guiding::report(&learner)?);
    Ok(())
}

fn run_info(scene: &Path) -> Result<(), CliError> {
    let args = RenderArgs {
        scene: Some(scene.to_path_buf()),
        common: CommonArgs {
            quiet: true,
            ..Default::default()
        },
        ..Default::default()
    };
    let config = build_config(&args)?;
    let p = render::prepare(&config)?;
    let s = &p.scene;
    let (lo, hi) = s.mesh.bounds();
    println!("scene        {}", config.scene.file);
    println!(
        "triangles    {} ({} degenerate dropped, {} primitives skipped)",
        s.mesh.triangles.len(),
        s.report.degenerate_triangles,
        s.report.skipped_primitives
    );
    println!("vertices     {}", s.mesh.positions.len());
    println!("materials    {}", s.materials.len() - 1);
    for m in s.materials.iter().take(s.materials.len() - 1).take(64) {
        println!(
            "  {:<24} base {:?} metallic {:.2} roughness {:.2}{}{}{}",
            m.name,
            m.base_color.truncate().to_array(),
            m.metallic,
            m.roughness,
            if m.is_emissive() {
                format!(" emissive {:?}", m.emissive.to_array())
            } else {
                String::new()
            },
            if m.transmission > 0.0 {
                format!(" transmission {:.2} ior {:.2}", m.transmission, m.ior)
            } else {
                String::new()
            },
            if m.uses_textures() { " textured" } else { "" }
        );
    }
    println!("textures     {}", s.textures.len());
    for t in &s.textures {
        println!("  {} {}×{}", t.name, t.width, t.height);
    }
    let area = p
        .lights
        .lights
        .iter()
        .filter(|l| matches!(l, lodestar::light::Light::Triangle { .. }))
        .count();
    println!(
        "lights       {} ({} emissive triangles, {} punctual, environment: {})",
        p.lights.len(),
        area,
        s.punctual_lights.len(),
        if s.environment.is_some() { "yes" } else { "no" }
    );
    println!(
        "cameras      {}",
        s.cameras
            .iter()
            .map(|c| c.name.clone())
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("bounds       {:?} – {:?}", lo.to_array(), hi.to_array());
    println!("load time    {:.3} s", p.load_time.as_secs_f64());
    println!("BVH build    {:.3} s", p.accel.build_time.as_secs_f64());
    println!(
        "light select {}{}",
        p.light_sampler.name(),
        match &p.light_choice {
            Some(c) => format!(" ({c})"),
            None => String::new(),
        }
    );
    // The light hierarchy is reported whatever the sampler in use, so its cost is visible.
    let bvh = match p.light_sampler.bvh() {
        Some(b) => b.hierarchy().clone(),
        None => lodestar::light::sampler::bvh::LightBvh::build(&p.lights, s),
    };
    if bvh.is_empty() {
        println!("light BVH    none (no lights with a position)");
    } else {
        let build = bvh.build_time().as_secs_f64();
        println!(
            "light BVH    {:.3} s ({:.1}% of the BVH build), {:.2} MiB, {} lights, {} nodes, depth {}",
            build,
            100.0 * build / p.accel.build_time.as_secs_f64().max(1e-9),
            bvh.memory_bytes() as f64 / 1048576.0,
            bvh.light_count(),
            bvh.node_count(),
            bvh.depth()
        );
    }
    println!(
        "memory       {:.1} MiB geometry + {:.1} MiB BVH",
        s.mesh.memory_bytes() as f64 / 1048576.0,
        p.accel.memory_bytes() as f64 / 1048576.0
    );
    for w in &s.report.warnings {
        println!("warning      {w}");
    }
    Ok(())
}

fn run_error(image: &Path, reference: &Path) -> Result<(), CliError> {
    run_metrics(&MetricsArgs {
        test: image.to_path_buf(),
        reference: reference.to_path_buf(),
        json: false,
        discard: lodestar::compare::metrics::DEFAULT_DISCARD,
    })
}

fn run_metrics(a: &MetricsArgs) -> Result<(), CliError> {
    use lodestar::compare;
    let (w, h, e) = compare::metrics_of_files(&a.test, &a.reference, a.discard)?;
    if a.json {
        println!("{}", compare::metrics_json(w, h, &e));
    } else {
        println!("{}", compare::metrics_line(&e));
    }
    Ok(())
}

/// The token Ctrl-C / SIGTERM cancels: the one handler of the process, installed here only.
fn interrupt_token() -> render::CancelToken {
    let token = render::CancelToken::new();
    let t = token.clone();
    // The first signal stops the render at the next row (the work so far is written); a
    // second one, if the first is not taking, ends the process at once.
    let _ = ctrlc::set_handler(move || {
        if t.is_cancelled() {
            eprintln!("interrupted twice: exiting without writing");
            std::process::exit(130);
        }
        t.cancel();
    });
    token
}

/// The worker threads a request gets (see [`render::worker_threads`]), with a warning when
/// the request is capped. `render`, `reference` and `compare` all say so.
fn capped_threads(requested: usize) -> usize {
    let threads = render::worker_threads(requested);
    if requested > threads {
        eprintln!(
            "warning: --threads {requested} capped to {threads} ({} per core): more threads than that only slow a render down",
            render::MAX_THREADS_PER_CORE
        );
        return threads;
    }
    requested
}

fn run_reference(a: &ReferenceArgs) -> Result<(), CliError> {
    use lodestar::compare::reference::{ReferenceOptions, render_reference};
    if let Some(t) = a.common.threads {
        capped_threads(t);
    }
    let s = render_reference(&ReferenceOptions {
        cancel: interrupt_token(),
        scene: a.scene.clone(),
        config_file: a.common.config.clone(),
        sets: a.common.sets(),
        spp: a.spp,
        out: a.out.clone(),
        progress: !a.common.quiet,
    })?;
    for o in &s.overridden {
        eprintln!("note: reference settings override {o}");
    }
    eprintln!(
        "{}×{} · {} spp · {:.2} s · estimated relMSE of the reference itself {:.3e} · wrote {}, {}, {}",
        s.stats.width,
        s.stats.height,
        s.stats.spp,
        s.stats.render_seconds,
        s.estimated_rel_mse,
        s.exr.display(),
        s.png.display(),
        s.json.display()
    );
    Ok(())
}

fn run_compare(a: &CompareArgs) -> Result<(), CliError> {
    use lodestar::compare::{self, report, report::Metric, runs};
    if let Some(t) = a.common.threads {
        capped_threads(t);
    }
    let budget = match a.equal.as_str() {
        "spp" => {
            if a.time.is_some() {
                return Err("--equal spp takes --spp, not --time".into());
            }
            match a.spp {
                Some(n) if n > 0 => runs::Budget::Spp(n),
                _ => return Err("--equal spp needs --spp N (N ≥ 1)".into()),
            }
        }
        _ => {
            if a.spp.is_some() {
                return Err("--spp belongs to --equal spp; equal time takes --time".into());
            }
            let t = a.time.unwrap_or(30.0);
            if !(t > 0.0 && t.is_finite()) {
                return Err(
                    format!("--time must be a positive number of seconds (got {t})").into(),
                );
            }
            runs::Budget::Time(t)
        }
    };
    let mut variants = a
        .variant
        .iter()
        .map(|v| runs::Variant::parse(v))
        .collect::<Result<Vec<_>, _>>()?;
    if let Some(f) = &a.variants {
        variants.extend(runs::load_variants_file(f)?);
    }
    let outcome = compare::run(&compare::CompareOptions {
        cancel: interrupt_token(),
        scene: a.scene.clone(),
        config_file: a.common.config.clone(),
        sets: a.common.sets(),
        reference: a.reference.clone(),
        budget,
        out_dir: a.out.clone(),
        variants,
        metric: Metric::parse(&a.metric)?,
        discard: a.discard,
        quiet: a.common.quiet,
    })?;
    for w in outcome.verdicts.iter().filter_map(|v| v.bias_warning()) {
        eprintln!("warning: {w}");
    }
    if !a.common.quiet {
        for v in outcome.verdicts.iter().skip(1) {
            eprintln!(
                "{:<12} time to {}'s final {}: {}",
                v.name,
                outcome.verdicts[0].name,
                a.metric,
                match (v.reach, v.speedup) {
                    (report::Reach::Before { first, estimate }, Some(x)) => format!(
                        "≈ {estimate:.3} s (≈ {x:.2}× faster, extrapolated 1/t: already below it at the first snapshot, {first:.2} s)"
                    ),
                    (report::Reach::At(t), Some(x)) => format!("{t:.2} s ({x:.2}× faster)"),
                    _ => "not reached".into(),
                }
            );
        }
        eprintln!(
            "wrote {} files; report: {}",
            outcome.files.len(),
            outcome.report.display()
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match &cli.command {
        Command::Render(a) => run_render(a),
        Command::Info { scene, checkpoint } => {
            run_info(scene).and_then(|()| checkpoint.as_deref().map_or(Ok(()), run_field_report))
        }
        Command::Error { image, reference } => run_error(image, reference),
        Command::Metrics(a) => run_metrics(a),
        Command::Reference(a) => run_reference(a),
        Command::Compare(a) => run_compare(a),
        Command::Merge(a) => run_merge(a),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// A trial's relative variance × seconds per sample, or why there is none.
fn trial_figure(v: Option<f64>) -> String {
    v.map_or_else(|| "(too few pixels)".into(), |v| format!("{v:.3e}"))
}
