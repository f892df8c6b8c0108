//! `raypack render`: one frame to a PNG.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use raypack::render::{render, Frame, RayKind, RenderPlan, RenderSettings, RenderStats, World};
use serde_json::{json, Value};

use super::{CameraArgs, RenderOpts, SceneArgs};

#[derive(Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub camera: CameraArgs,
    #[command(flatten)]
    pub opts: RenderOpts,
    /// Exposure applied before tonemapping.
    #[arg(long, default_value_t = 1.0)]
    pub exposure: f32,
    /// Render the frame this many times and report the one of median time
    /// (the image is the same every time).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub repeat: u32,
    /// Also write the frame's breakdown (phase times, rays, settings, machine) as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(args: RenderArgs) -> Result<()> {
    let settings = args.opts.settings()?;
    args.scene.with_pool(|| {
        let (world, load) = args.scene.world()?;
        let camera = args.camera.camera(&world.scene)?;
        let plan = RenderPlan::new(&world, &settings);
        for r in &plan.reasons {
            log::info!("plan: {r}");
        }
        let mut frame = Frame::new(settings.width, settings.height);
        let mut runs: Vec<_> = (0..args.repeat).map(|_| render(&world, &camera, &settings, &mut frame)).collect();
        runs.sort_by_key(|s| s.wall);
        let stats = runs.swap_remove(runs.len() / 2);
        frame.save_png(&args.out, args.exposure).with_context(|| format!("cannot write {}", args.out.display()))?;
        if let Some(path) = &args.json {
            let report = frame_report(&world, &camera.name, &settings, &stats);
            let text = serde_json::to_string_pretty(&report).context("cannot serialise the frame report")?;
            std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))?;
        }
        let s = &world.scene;
        println!(
            "{}: {} triangles ({} unique), {} instances, load {:.0} ms, build {:.0} ms, camera \"{}\", {}x{}, {}",
            s.name,
            s.instanced_triangle_count(),
            s.unique_triangle_count(),
            s.instances.len(),
            load * 1e3,
            world.build_time.as_secs_f64() * 1e3,
            camera.name,
            settings.width,
            settings.height,
            stats.summary()
        );
        Ok(())
    })
}

/// The JSON of `--json`: the breakdown's fields at the top level, then rays
/// per kind, the settings and the machine.
fn frame_report(world: &World, camera: &str, settings: &RenderSettings, stats: &RenderStats) -> Value {
    let b = stats.breakdown();
    let rays: serde_json::Map<String, Value> =
        RayKind::ALL.iter().map(|k| (k.name().to_string(), json!(stats.rays[k.index()]))).collect();
    json!({
        "scene": world.scene.name,
        "camera": camera,
        "frame_ms": b.frame_ms,
        "trace_ms": b.trace_ms,
        "shade_ms": b.shade_ms,
        "generate_ms": b.generate_ms,
        "other_ms": b.other_ms,
        "trace_ms_by_kind": RayKind::ALL.iter().map(|k| (k.name().to_string(),
            json!(stats.trace_time[k.index()].as_secs_f64() * 1e3 / stats.threads.max(1) as f64)))
            .collect::<serde_json::Map<String, Value>>(),
        "rays": rays,
        "mrays_per_s": stats.mrays_per_s(),
        "settings": settings,
        "machine": {
            "cpu": cpu_model(),
            "simd": raypack::simd::Level::best().name(),
            "threads": stats.threads,
        },
    })
}

/// The CPU's model name (Linux /proc/cpuinfo), or the architecture elsewhere.
fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| {
                l.strip_prefix("model name").and_then(|r| r.split_once(':')).map(|(_, v)| v.trim().to_string())
            })
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}
