//! `raypack render`: one frame to a PNG.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use raypack::reference::Reference;
use raypack::render::{
    render_samples, FrameUpdate, RayKind, RayQueries, RenderPlan, RenderSettings, RenderStats, World,
};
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
    /// Anti-aliasing: samples per pixel (stratified jitters, averaged).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub samples: u32,
    /// Trace every ray with the exact f64 reference instead of the BVH
    /// traversal (the reference image of `bench --error`; slow).
    #[arg(long)]
    pub reference: bool,
    /// Also write the frame's breakdown (phase times, rays, settings, machine) as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(args: RenderArgs) -> Result<()> {
    let settings = args.opts.settings()?;
    args.scene.with_pool(|| {
        let (mut world, load) = args.scene.world()?;
        let pose = args.scene.time.pose(&world.scene)?;
        let update = pose.map(|(clip, t)| world.set_time(clip, t));
        let camera = args.camera.camera(&world.scene)?;
        let plan = RenderPlan::new(&world, &settings);
        for r in &plan.reasons {
            log::info!("plan: {r}");
        }
        let scene = world.scene.clone();
        let reference = args.reference.then(|| Reference::new(&scene, true));
        let exact = (settings.exact && reference.is_none()).then(|| world.exact());
        let queries: &dyn RayQueries = match (&reference, &exact) {
            (Some(r), _) => r,
            (None, Some(e)) => e,
            (None, None) => &world.accel,
        };
        // A bar for long jobs: supersampled, repeated or reference frames.
        let passes = (args.samples * args.repeat) as u64;
        let bar = (args.reference || passes > 4).then(|| {
            let b = indicatif::ProgressBar::new(passes);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "rendering [{bar:40}] {pos}/{len} passes {elapsed_precise} (eta {eta})",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            b
        });
        let mut runs = Vec::new();
        let mut frame = None;
        for _ in 0..args.repeat {
            let (f, stats) = render_samples(&world, &camera, &settings, args.samples, queries, |_| {
                if let Some(b) = &bar {
                    b.inc(1);
                }
            });
            frame = Some(f);
            runs.push(stats);
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        let frame = frame.expect("--repeat is at least 1");
        runs.sort_by_key(|s| s.wall);
        let stats = runs.swap_remove(runs.len() / 2);
        frame.save_png(&args.out, args.exposure).with_context(|| format!("cannot write {}", args.out.display()))?;
        if let Some(path) = &args.json {
            let report = frame_report(&world, &camera.name, &settings, &stats, pose.zip(update.as_ref()));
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
        if let Some(u) = &update {
            println!("{}", super::describe_update(u));
        }
        Ok(())
    })
}

/// The JSON of `--json`: the breakdown's fields at the top level (with
/// `update_ms`, `refit_ms` and `rebuild_ms` of posing the world at --time,
/// 0 without),
/// then rays per kind, the animation, the settings and the machine.
fn frame_report(
    world: &World,
    camera: &str,
    settings: &RenderSettings,
    stats: &RenderStats,
    posed: Option<((usize, f32), &FrameUpdate)>,
) -> Value {
    let b = stats.breakdown();
    let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
    let update = posed.map(|(_, u)| u);
    let animation = match posed {
        Some(((clip, t), u)) => json!({
            "name": world.scene.animations().get(clip).map(|(n, _)| n.clone()),
            "time": t,
            "instances_moved": u.moved,
            "meshes_deformed": u.reshaped,
            "blas_refits": u.blas_refits,
            "blas_rebuilds": u.blas_rebuilds,
            "tlas_rebuilt": u.tlas_rebuilt,
            "tlas_refitted": u.tlas_refitted,
        }),
        None => Value::Null,
    };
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
        "update_ms": update.map_or(0.0, |u| ms(u.update)),
        "refit_ms": update.map_or(0.0, |u| ms(u.refit)),
        "rebuild_ms": update.map_or(0.0, |u| ms(u.rebuild)),
        "trace_ms_by_kind": RayKind::ALL.iter().map(|k| (k.name().to_string(),
            json!(stats.trace_time[k.index()].as_secs_f64() * 1e3 / stats.threads.max(1) as f64)))
            .collect::<serde_json::Map<String, Value>>(),
        "rays": rays,
        "mrays_per_s": stats.mrays_per_s(),
        "animation": animation,
        "updates": world.accel.updates,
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
