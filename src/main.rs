//! The `lodestar` command line: parses arguments, calls the library, reports errors as one
//! paragraph and a non-zero exit code.

use clap::{Parser, Subcommand};
use lodestar::config::{Config, ConfigBuilder};
use lodestar::render::{self, RenderControl};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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

#[derive(clap::Args, Clone)]
struct RenderArgs {
    /// A render TOML (naming its glTF in [scene] file) or a .gltf/.glb file.
    scene: PathBuf,
    /// An extra TOML layer applied over the scene's settings.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Samples per pixel.
    #[arg(long)]
    spp: Option<u32>,
    /// Time budget in seconds (alone: render for that long whatever spp the config names).
    #[arg(long)]
    time: Option<f64>,
    /// Output EXR path (the PNG preview goes beside it).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// Worker threads (0 = one per core).
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    /// bsdf | nee | mis
    #[arg(long)]
    integrator: Option<String>,
    /// Write the render summary as JSON.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Any config key: --set section.key=value (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Render a scene to EXR (plus a PNG preview).
    Render(RenderArgs),
    /// Print what a scene contains: triangles, materials, lights, textures, bounds, BVH build time.
    Info {
        /// A render TOML or a .gltf/.glb file.
        scene: PathBuf,
    },
    /// Error metrics of an EXR against a reference EXR (relMSE, MSE, MAPE, mean ratio).
    Error {
        image: PathBuf,
        #[arg(long)]
        reference: PathBuf,
    },
}

/// Builds the layered config for SCENE plus the command-line overrides.
fn build_config(args: &RenderArgs) -> Result<Config, String> {
    let mut b = ConfigBuilder::new();
    add_scene_layer(&mut b, &args.scene)?;
    if let Some(c) = &args.config {
        b.add_file(c)?;
    }
    let q = |s: &str| format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""));
    if let Some(v) = args.spp {
        b.set(&format!("render.spp={v}"))?;
    }
    if let Some(v) = args.time {
        b.set(&format!("render.time={v:?}"))?;
        if args.spp.is_none() {
            // --time alone renders for that long whatever sample count the config names.
            b.set("render.spp=0")?;
        }
    }
    if let Some(v) = &args.out {
        b.set(&format!("output.file={}", q(&v.to_string_lossy())))?;
    }
    if let Some(v) = args.width {
        b.set(&format!("render.width={v}"))?;
    }
    if let Some(v) = args.height {
        b.set(&format!("render.height={v}"))?;
    }
    if let Some(v) = args.threads {
        b.set(&format!("render.threads={v}"))?;
    }
    if let Some(v) = args.seed {
        b.set(&format!("render.seed={v}"))?;
    }
    if let Some(v) = &args.integrator {
        b.set(&format!("integrator.kind={}", q(v)))?;
    }
    if let Some(v) = &args.stats {
        b.set(&format!("output.stats={}", q(&v.to_string_lossy())))?;
    }
    for s in &args.set {
        b.set(s)?;
    }
    b.build()
}

/// SCENE is a TOML (a layer) or a glTF (its path becomes scene.file).
fn add_scene_layer(b: &mut ConfigBuilder, scene: &Path) -> Result<(), String> {
    let ext = scene
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "toml" => b.add_file(scene),
        "gltf" | "glb" => {
            let q = scene
                .to_string_lossy()
                .replace('\\', "\\\\")
                .replace('"', "\\\"");
            b.set(&format!("scene.file=\"{q}\""))
        }
        _ => Err(format!(
            "{}: expected a render .toml or a .gltf/.glb scene",
            scene.display()
        )),
    }
}

fn run_render(args: &RenderArgs) -> Result<(), String> {
    let config = build_config(args)?;
    let out = config.output_path();
    lodestar::film::output::check_writable(&out)?;
    let prepared = render::prepare(&config)?;
    for w in &prepared.scene.report.warnings {
        eprintln!("warning: {w}");
    }
    let _ =
        ctrlc::set_handler(|| render::INTERRUPTED.store(true, std::sync::atomic::Ordering::SeqCst));
    let result = render::render(
        &prepared,
        &config,
        &RenderControl {
            progress: !args.quiet,
        },
    );
    let written = render::write_outputs(&result, &config);
    let s = &result.stats;
    eprintln!(
        "{}×{} · {} spp in {} passes · {:.2} s ({}) · {:.2} Msamples/s · rays: {} camera, {} extension, {} shadow · load {:.3} s, BVH {:.3} s, light sampler {}{} · peak memory {:.1} MiB",
        s.width,
        s.height,
        s.spp,
        s.passes,
        s.render_seconds,
        s.stop_reason,
        s.samples_per_second / 1e6,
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
    match written {
        Ok(files) => eprintln!("wrote {}", files.join(", ")),
        Err(e) => return Err(e),
    }
    if let Some(e) = result.error {
        return Err(e);
    }
    if s.interrupted {
        return Err(format!(
            "interrupted after {} spp; the image so far was written",
            s.spp
        ));
    }
    Ok(())
}

fn run_info(scene: &Path) -> Result<(), String> {
    let args = RenderArgs {
        scene: scene.to_path_buf(),
        config: None,
        spp: None,
        time: None,
        out: None,
        width: None,
        height: None,
        threads: None,
        seed: None,
        integrator: None,
        stats: None,
        set: Vec::new(),
        quiet: true,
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
    let kind = config.integrator.light_sampler;
    println!(
        "light select {}{}",
        p.light_sampler.name(),
        if kind == lodestar::light::LightSamplerKind::Auto {
            format!(
                " (auto: bvh above {} lights)",
                lodestar::light::sampler::AUTO_BVH_MIN_LIGHTS
            )
        } else {
            String::new()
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

fn run_error(image: &Path, reference: &Path) -> Result<(), String> {
    let (w, h, img) = lodestar::film::output::read_exr_rgb(image)?;
    let (rw, rh, r) = lodestar::film::output::read_exr_rgb(reference)?;
    if (w, h) != (rw, rh) {
        return Err(format!(
            "{} is {w}×{h} but the reference {} is {rw}×{rh}",
            image.display(),
            reference.display()
        ));
    }
    let e = lodestar::compare::metrics::compare(&img, &r)?;
    println!(
        "relMSE {:.6}  MSE {:.6e}  MAPE {:.4}  mean ratio {:.5}",
        e.rel_mse, e.mse, e.mape, e.mean_ratio
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match &cli.command {
        Command::Render(a) => run_render(a),
        Command::Info { scene } => run_info(scene),
        Command::Error { image, reference } => run_error(image, reference),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
