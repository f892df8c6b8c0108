//! The interactive viewer: a winit window whose frames are traced on a rayon
//! pool and presented through pixels (WGSL upscale + tonemap), with an egui
//! overlay, a fly camera and drag-and-drop scene loading.
//!
//! - [`window`]: the `ApplicationHandler` and the frame loop;
//! - [`jobs`]: frame jobs on the render pool, progressive AA, auto scale;
//! - [`present`]: the present pass and egui drawing on pixels' device;
//! - [`overlay`]: the egui panels and notices;
//! - [`fly_camera`]: the camera controller;
//! - [`loader`]: background loading and drop validation;
//! - [`report`], [`sweep`]: the Error report panel and its quick sweep.

pub mod fly_camera;
pub mod jobs;
pub mod loader;
pub mod overlay;
pub mod playback;
pub mod present;
pub mod rebuilds;
pub mod report;
pub mod sweep;
pub mod window;

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use winit::event_loop::EventLoop;

use raypack::config::{CliOverrides, Config};

/// What `raypack view` was asked to do.
#[derive(Clone, Debug)]
pub struct ViewOptions {
    /// A .gltf/.glb file to load after start (the embedded scene shows meanwhile).
    pub scene: Option<PathBuf>,
    /// The embedded scene shown at start (`default` or `swarm`).
    pub embedded: String,
    /// Start the animation of the scene given (file or embedded) at `time`
    /// seconds, of this animation (index or name; default the first).
    pub animation: Option<String>,
    pub time: Option<f32>,
    /// Defaults, config file and command line, already merged.
    pub config: Config,
    /// Exit after this many presented frames (for automation).
    pub frames: Option<u64>,
    /// Write the last presented frame (with the overlay) here on exit.
    pub screenshot: Option<PathBuf>,
    /// A `raypack bench --error` report for the overlay's Error report
    /// section, and where it came from.
    pub report: Option<(raypack::bench::error::ErrorReport, String)>,
}

/// The `raypack view` command line (also what plain `raypack` runs).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ViewArgs {
    /// A .gltf or .glb scene to open (`default` or nothing: the embedded
    /// default scene; `swarm`: the embedded stress scene of moving instances).
    pub scene: Option<PathBuf>,
    /// Start the scene's animation at this time (seconds); animations play
    /// from 0 without it.
    #[arg(long, allow_hyphen_values = true, value_parser = crate::cli::parse_time)]
    pub time: Option<f32>,
    /// The animation to play: an index or a name (default: the first).
    #[arg(long)]
    pub animation: Option<String>,
    /// Window width in logical pixels (overrides the config).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub width: Option<u32>,
    /// Window height in logical pixels (overrides the config).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub height: Option<u32>,
    /// BLAS builder (overrides the config key `bvh.builder`).
    #[arg(long, value_enum)]
    pub builder: Option<raypack::accel::Builder>,
    /// TLAS builder (overrides the config key `bvh.tlas_builder`).
    #[arg(long, value_enum)]
    pub tlas_builder: Option<raypack::accel::TlasBuilder>,
    /// A TOML file overriding config/default.toml (any subset of its keys).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Exit after this many presented frames (for automation).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: Option<u64>,
    /// On exit, write the last frame as shown (with the overlay) to this PNG.
    #[arg(long)]
    pub screenshot: Option<PathBuf>,
    /// Show this `raypack bench --error --report DIR` report in the overlay.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

/// Runs `raypack view`: merges defaults, the config file and the command line, then opens the viewer.
pub fn run_cli(args: ViewArgs) -> anyhow::Result<()> {
    let mut config = Config::load(args.config.as_deref())?;
    config.apply(&CliOverrides {
        width: args.width,
        height: args.height,
        builder: args.builder,
        tlas_builder: args.tlas_builder,
    });
    let scene = raypack::scene::scene_file(args.scene.as_deref()).map(Path::to_path_buf);
    let embedded = match (&scene, &args.scene) {
        (None, Some(name)) => name.to_string_lossy().into_owned(),
        _ => "default".to_string(),
    };
    let report = match args.report.as_deref() {
        Some(dir) => Some((raypack::bench::error::load_report(dir)?, format!("--report {}", dir.display()))),
        None => None,
    };
    run(ViewOptions {
        scene,
        embedded,
        animation: args.animation,
        time: args.time,
        config,
        frames: args.frames,
        screenshot: args.screenshot,
        report,
    })
}

/// Opens the viewer and runs until the window closes.
pub fn run(opts: ViewOptions) -> anyhow::Result<()> {
    let event_loop = EventLoop::<window::Wake>::with_user_event()
        .build()
        .context("cannot connect to the display (is DISPLAY or WAYLAND_DISPLAY set?)")?;
    let mut app = window::App::new(opts, event_loop.create_proxy())?;
    event_loop.run_app(&mut app).context("the event loop failed")?;
    app.finish()
}
