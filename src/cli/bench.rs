//! `raypack bench`: time every traversal mode on the rays the renderer
//! traces (see `raypack::bench`), with `--features embree` beside Embree.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use glam::Vec3;

use raypack::accel::{BuildSettings, Builder, TlasBuilder};
use raypack::bench::error::{self as error_bench, ErrorOptions};
use raypack::bench::{self, BenchConfig, Kind, Report, Rival, Variant};
use raypack::render::{Mode, RayOrder, World};
use raypack::scene::{Camera, Light, LightKind, Scene};
use raypack::simd::Level;

/// What `raypack bench --help` says about Embree.
#[cfg(feature = "embree")]
pub const EMBREE_HELP: &str = "Built with the `embree` feature: Embree 3's single-ray and 4/8/16-ray packet modes are \
timed as extra rows on the same rays and batches (passes interleaved with raypack's), raypack traces geometry only \
(no alpha test), and the ratios, hit agreement and build times (raypack, Embree HIGH and MEDIUM) are printed. \
--no-embree leaves Embree out.";
#[cfg(not(feature = "embree"))]
pub const EMBREE_HELP: &str = "To time Embree 3 side by side on the same rays (ratios, hit agreement, build times), \
install Debian's libembree-dev and build with `cargo build --release --features embree`.";

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Scenes (.gltf/.glb); `default` is the embedded default scene (also
    /// what no scene means).
    pub scenes: Vec<PathBuf>,
    /// Cameras by index, for scenes that have them (missing ones are
    /// skipped); default: the first (or one framing the scene).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<usize>,
    /// Eye position x,y,z: one camera looking from here (replaces --cameras).
    #[arg(long, value_parser = super::parse_vec3, allow_hyphen_values = true, requires = "target")]
    pub eye: Option<Vec3>,
    /// Look-at target x,y,z (with --eye).
    #[arg(long, value_parser = super::parse_vec3, allow_hyphen_values = true, requires = "eye")]
    pub target: Option<Vec3>,
    /// Up vector x,y,z (with --eye).
    #[arg(long, value_parser = super::parse_vec3, allow_hyphen_values = true, default_value = "0,1,0")]
    pub up: Vec3,
    /// Vertical field of view in degrees (default: the camera's, 50 with --eye).
    #[arg(long)]
    pub fov: Option<f32>,
    /// One point light at x,y,z replacing the scene's lights (for the shadow rays).
    #[arg(long, value_parser = super::parse_vec3, allow_hyphen_values = true)]
    pub light: Option<Vec3>,
    /// Trace geometry only: every material opaque, no alpha test (always on with Embree rows).
    #[arg(long)]
    pub geometry_only: bool,
    /// Leave Embree's rows out.
    #[cfg(feature = "embree")]
    #[arg(long)]
    pub no_embree: bool,
    /// Image width (default 1280; 480 with --error).
    #[arg(long)]
    pub width: Option<u32>,
    /// Image height (default 720; 270 with --error).
    #[arg(long)]
    pub height: Option<u32>,
    /// Tile size the rays are recorded and batched with.
    #[arg(long, default_value_t = 16)]
    pub tile_size: u32,
    /// Timed passes per measurement (the median is reported), after one warm-up.
    #[arg(long, default_value_t = 5)]
    pub passes: usize,
    /// Thread counts (default: 1 and all cores).
    #[arg(long, value_delimiter = ',')]
    pub threads: Vec<usize>,
    /// Modes to time (default: all); `single` is always timed as the baseline.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub modes: Vec<Mode>,
    /// Ray kinds (default: all).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub kinds: Vec<Kind>,
    /// Ranged packet sides to time (default: 16).
    #[arg(long, value_delimiter = ',')]
    pub packet_sizes: Vec<u32>,
    /// Ranged ray orders to time (default: morton).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub ray_orders: Vec<RayOrder>,
    /// Also time each mode with these SIMD levels (soft, sse4.1, avx2, avx512).
    #[arg(long, value_delimiter = ',')]
    pub simd: Vec<String>,
    /// Write the measurements as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Allow buffer and image URIs outside the scene's folder.
    #[arg(long)]
    pub allow_outside_uris: bool,
    /// BLAS builders to compare (default: binned and sbvh): each scene is
    /// built and timed once per builder, its rows named `scene [builder]`.
    #[arg(long = "builder", value_enum, value_delimiter = ',')]
    pub builders: Vec<Builder>,
    /// Time raypack with BLASes from this builder as the rival instead of
    /// Embree: passes interleaved, ratios and agreement against it.
    #[arg(long, value_enum)]
    pub versus_builder: Option<Builder>,
    /// TLAS builder of the timed worlds.
    #[arg(long, value_enum, default_value_t = TlasBuilder::default())]
    pub tlas_builder: TlasBuilder,
    /// Time raypack with a TLAS from this builder (BLASes as the main
    /// world's) as the rival instead of Embree; combines with --versus-builder.
    #[arg(long, value_enum)]
    pub versus_tlas_builder: Option<TlasBuilder>,
    /// Also time every variant in exact mode (rows "<mode> exact", passes
    /// interleaved with the f32 rows; checked against `single exact`).
    #[arg(long)]
    pub exact: bool,
    /// SBVH spatial-split threshold (see `raypack stats --help`).
    #[arg(long, default_value_t = raypack::accel::build::DEFAULT_SPLIT_ALPHA, value_parser = super::parse_unit)]
    pub split_alpha: f32,
    #[command(flatten)]
    pub time: super::TimeArgs,
    /// Run time against error instead: sweep every renderer knob one at a
    /// time, compare each image with an f64 reference image (FLIP, PSNR)
    /// and its rays with the f64 reference, and write --report DIR
    /// (report.json, summary.md, pareto.png/.svg, reference.png, maps/).
    #[arg(long, requires = "report")]
    pub error: bool,
    /// Folder of the --error report (one subfolder per scene when several).
    #[arg(long, requires = "error")]
    pub report: Option<PathBuf>,
    /// Samples per pixel of the --error reference image.
    #[arg(long, default_value_t = ErrorOptions::default().reference_samples, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub reference_samples: u32,
    /// Time the TLAS builders instead: build time, SAH cost and primary-ray
    /// trace time on synthetic instance sets (uniform and clustered), and
    /// TLAS refit against rebuild for moving instances (no scene arguments).
    #[arg(long, conflicts_with_all = ["error", "refit"])]
    pub tlas: bool,
    /// Instance counts of --tlas.
    #[arg(long, value_delimiter = ',', default_values_t = raypack::bench::tlas::TlasOptions::default().counts)]
    pub instances: Vec<usize>,
    /// Displacements of the moving instances of --tlas, in mean instance spacings.
    #[arg(long, value_delimiter = ',', default_values_t = raypack::bench::tlas::TlasOptions::default().moves)]
    pub moves: Vec<f32>,
    /// Time BLAS refit against rebuild instead: every mesh of each scene
    /// twisted by each --turns, refitted or rebuilt, traced.
    #[arg(long, conflicts_with = "error")]
    pub refit: bool,
    /// Twists of --refit, in turns from the bottom of a mesh to its top.
    #[arg(long, value_delimiter = ',', default_values_t = raypack::bench::refit::RefitOptions::default().turns)]
    pub turns: Vec<f32>,
    /// Play one loop of each animation of each skinned or morphed scene
    /// instead, frame by frame: update, BLAS refit and rebuild times
    /// against a fresh build of every frame, rebuilds fired, traced.
    #[arg(long, conflicts_with_all = ["error", "refit", "tlas"])]
    pub deform: bool,
    /// Frames per second of animation time for --deform.
    #[arg(long, default_value_t = raypack::bench::deform::DeformOptions::default().fps)]
    pub fps: f32,
    /// Rays per kind and configuration compared with the f64 reference (--error).
    #[arg(long, default_value_t = ErrorOptions::default().geometry_rays)]
    pub geometry_rays: usize,
}

impl BenchArgs {
    #[cfg(feature = "embree")]
    fn with_embree(&self) -> bool {
        !self.no_embree
    }

    #[cfg(not(feature = "embree"))]
    fn with_embree(&self) -> bool {
        false
    }
}

/// raypack with another builder, or Embree on `world`, as the rival, when wanted.
#[cfg(feature = "embree")]
fn rival(args: &BenchArgs, world: &World) -> Result<Option<Box<dyn Rival>>> {
    if let Some(r) = versus(args, world) {
        return Ok(Some(r));
    }
    if !args.with_embree() {
        return Ok(None);
    }
    let e = bench::embree::Embree::new(world).map_err(anyhow::Error::msg)?;
    Ok(Some(Box::new(e)))
}

#[cfg(not(feature = "embree"))]
fn rival(args: &BenchArgs, world: &World) -> Result<Option<Box<dyn Rival>>> {
    Ok(versus(args, world))
}

fn versus(args: &BenchArgs, world: &World) -> Option<Box<dyn Rival>> {
    if args.versus_builder.is_none() && args.versus_tlas_builder.is_none() {
        return None;
    }
    let main = world.accel.settings;
    let settings = BuildSettings {
        builder: args.versus_builder.unwrap_or(main.builder),
        tlas_builder: args.versus_tlas_builder.unwrap_or(main.tlas_builder),
        split_alpha: args.split_alpha,
        ..main
    };
    Some(Box::new(bench::builders::OtherBuilder::new(world, &settings)))
}

pub fn run(args: BenchArgs) -> Result<()> {
    if args.passes == 0 {
        bail!("--passes must be at least 1");
    }
    let (width, height) = if args.error {
        (args.width.unwrap_or(ErrorOptions::default().width), args.height.unwrap_or(ErrorOptions::default().height))
    } else {
        (args.width.unwrap_or(1280), args.height.unwrap_or(720))
    };
    if width == 0 || height == 0 || args.tile_size == 0 || width > 16384 || height > 16384 {
        bail!("--width and --height must be between 1 and 16384, --tile-size at least 1");
    }
    if let Some(fov) = args.fov {
        if !(fov > 0.0 && fov < 180.0) {
            bail!("--fov must be between 0 and 180 degrees, got {fov}");
        }
    }
    if args.error {
        return run_error(&args, width, height);
    }
    if args.tlas {
        return run_tlas(&args);
    }
    if args.refit {
        return run_refit(&args);
    }
    if args.deform {
        return run_deform(&args);
    }
    let mut cfg = BenchConfig { width, height, tile_size: args.tile_size, passes: args.passes, ..Default::default() };
    if !args.threads.is_empty() {
        if args.threads.contains(&0) {
            bail!("--threads must be at least 1");
        }
        cfg.threads = args.threads.clone();
    }
    if !args.kinds.is_empty() {
        cfg.kinds = args.kinds.clone();
    }
    let modes = if args.modes.is_empty() { Mode::ALL.to_vec() } else { args.modes.clone() };
    let sizes = if args.packet_sizes.is_empty() { vec![16] } else { args.packet_sizes.clone() };
    if let Some(s) = sizes.iter().find(|s| !(4..=32).contains(*s)) {
        bail!("--packet-sizes must be between 4 and 32, got {s}");
    }
    let orders = if args.ray_orders.is_empty() { vec![RayOrder::default()] } else { args.ray_orders.clone() };
    let mut levels = vec![None];
    for name in &args.simd {
        let Some(l) = Level::ALL.into_iter().find(|l| l.name() == name) else {
            bail!("unknown --simd level {name:?} (soft, sse4.1, avx2, avx512)");
        };
        if !l.available() {
            bail!("--simd {name}: this CPU does not have it");
        }
        levels.push(Some(l));
    }
    cfg.variants.clear();
    for &mode in &modes {
        for &simd in &levels {
            if mode == Mode::Ranged {
                for &packet_size in &sizes {
                    for &ray_order in &orders {
                        cfg.variants.push(Variant { mode, packet_size, ray_order, simd, exact: false });
                    }
                }
            } else {
                cfg.variants.push(Variant { simd, ..Variant::new(mode) });
            }
        }
    }
    if args.exact {
        let exact: Vec<Variant> = cfg.variants.iter().map(|v| Variant { exact: true, ..*v }).collect();
        cfg.variants.extend(exact);
    }
    let geometry_only = args.geometry_only || args.with_embree();

    let versus = args.versus_builder.is_some() || args.versus_tlas_builder.is_some();
    if versus && args.with_embree() {
        bail!("--versus-builder and --versus-tlas-builder replace Embree as the rival: add --no-embree");
    }
    let builders = match (&args.builders[..], versus) {
        ([], true) => vec![Builder::default()],
        ([], false) => Builder::ALL.to_vec(),
        (b, _) => b.to_vec(),
    };
    let scenes = scene_paths(&args);
    println!(
        "raypack bench: {}x{}, tile {}, {} passes (median, interleaved), threads {:?}, SIMD {}, CPU {}{}",
        cfg.width,
        cfg.height,
        cfg.tile_size,
        cfg.passes,
        cfg.threads,
        Level::best(),
        bench::cpu_model(),
        if geometry_only { ", geometry only (no alpha test)" } else { "" }
    );
    let mut all = Report {
        machine: vec![
            ("cpu".into(), bench::cpu_model()),
            ("simd".into(), Level::best().name().into()),
            ("threads".into(), format!("{:?}", cfg.threads)),
            ("geometry only".into(), geometry_only.to_string()),
        ],
        ..Default::default()
    };
    let mut rival_name = String::from("Embree");
    for path in &scenes {
        let scene = load_scene(&args, path, geometry_only)?;
        for &builder in &builders {
            let settings = BuildSettings {
                builder,
                tlas_builder: args.tlas_builder,
                split_alpha: args.split_alpha,
                ..Default::default()
            };
            let mut world = World::new(scene.clone(), &settings);
            if let Some(u) = args.time.apply(&mut world)? {
                println!("{}: {}", world.scene.name, super::describe_update(&u));
            }
            let name =
                if builders.len() > 1 { format!("{} [{builder}]", world.scene.name) } else { world.scene.name.clone() };
            let tree = bench::TreeReport::new(&world.scene.name, &world);
            println!("{name}: {tree}");
            all.trees.push(tree);
            let rival = rival(&args, &world)?;
            if let Some(r) = &rival {
                rival_name = r.name().to_string();
            }
            if let Some(r) = &rival {
                for (k, v) in r.describe() {
                    if !all.machine.iter().any(|(key, _)| *key == k) {
                        println!("{k}: {v}");
                        all.machine.push((k, v));
                    }
                }
            }
            let cameras = cameras(&args, &world);
            for (cam_name, camera) in &cameras {
                let sets = bench::record(&world, camera, &cfg);
                let counts: Vec<String> = sets.iter().map(|b| format!("{} {}", b.kind.name(), b.len())).collect();
                println!("{name} camera {cam_name} \"{}\": {}", camera.name, counts.join(", "));
                let work: Vec<_> = sets.iter().map(|b| bench::Work::count(&name, cam_name, &world, b)).collect();
                let line: Vec<String> = work.iter().map(ToString::to_string).collect();
                println!("  work per ray (single): {}", line.join(", "));
                all.work.extend(work);
                let r = bench::run(&name, cam_name, &world, &sets, &cfg, rival.as_deref(), |m| {
                    println!(
                        "  {:<10} {:<28} {} thr {:>8.2} ms {:>7.2} Mrays/s  x{:.2}{}",
                        m.kind,
                        m.variant,
                        m.threads,
                        m.median_ms,
                        m.mrays_per_s,
                        m.speedup,
                        if m.identical == Some(false) { "  RESULTS DIFFER FROM SINGLE" } else { "" }
                    );
                });
                all.measurements.extend(r.measurements);
                all.ratios.extend(r.ratios);
                all.agreement.extend(r.agreement);
            }
            if let Some(r) = &rival {
                all.builds.extend(bench::time_builds(&world, &cfg.threads, 3, r.as_ref()));
            }
        }
    }
    println!("\n{}", bench::table(&all.measurements));
    if all.trees.len() > 1 {
        println!("BVHs\n");
        for t in &all.trees {
            println!("  {}: {t}", t.scene);
        }
        println!();
    }
    if !all.ratios.is_empty() {
        println!("raypack over {rival_name} (above 1: raypack faster; medians of one interleaved run)\n");
        println!("{}", bench::ratio_table(&all.ratios));
    }
    if !all.agreement.is_empty() {
        println!("Agreement with raypack single (t within 1e-4 relative + 4 ulps of the origin)\n");
        println!("{}", bench::agreement_table(&all.agreement));
    }
    if !all.builds.is_empty() {
        println!("Build times (medians of 3, interleaved)\n");
        println!("{}", bench::build_table(&all.builds));
    }
    if let Some(out) = &args.json {
        let json = serde_json::to_string_pretty(&all)?;
        std::fs::write(out, json).with_context(|| format!("cannot write {}", out.display()))?;
        println!("wrote {}", out.display());
    }
    if all.measurements.iter().any(|m| m.identical == Some(false)) {
        bail!("some mode gave results different from single");
    }
    Ok(())
}

fn scene_paths(args: &BenchArgs) -> Vec<PathBuf> {
    if args.scenes.is_empty() {
        vec![PathBuf::from("default")]
    } else {
        args.scenes.clone()
    }
}

/// Loads a scene (opaque with `geometry_only`, lit by --light) and builds it.
fn load_world(args: &BenchArgs, path: &std::path::Path, geometry_only: bool) -> Result<World> {
    let mut world = World::new(load_scene(args, path, geometry_only)?, &BuildSettings::default());
    args.time.apply(&mut world)?;
    Ok(world)
}

/// Loads a scene, opaque with `geometry_only`, lit by --light.
fn load_scene(args: &BenchArgs, path: &std::path::Path, geometry_only: bool) -> Result<Scene> {
    let mut scene = super::load_scene(Some(path), args.allow_outside_uris)?;
    if geometry_only {
        bench::make_geometry_only(&mut scene);
    }
    if let Some(p) = args.light {
        let b = scene.bounds();
        let diag = if b.is_empty() { 1.0 } else { b.diagonal().length().max(1e-6) };
        scene.lights = vec![Light {
            name: "bench light".into(),
            kind: LightKind::Point,
            intensity: Vec3::splat(0.15 * diag * diag),
            position: p,
            direction: Vec3::NEG_Z,
            range: None,
        }];
        scene.lights_from_file = true;
    }
    Ok(scene)
}

/// The cameras asked for: --eye, else --cameras, else the first (or one framing the scene).
fn cameras(args: &BenchArgs, world: &World) -> Vec<(String, Camera)> {
    let mut cameras: Vec<(String, Camera)> = if let (Some(eye), Some(target)) = (args.eye, args.target) {
        vec![("eye".into(), Camera::look_at("command line", eye, target, args.up, 50f32.to_radians()))]
    } else if world.scene.cameras.is_empty() {
        vec![("framing".into(), Camera::framing(&world.scene.bounds()))]
    } else if args.cameras.is_empty() {
        vec![("0".into(), world.scene.cameras[0].clone())]
    } else {
        args.cameras.iter().filter_map(|&i| world.scene.cameras.get(i).map(|c| (i.to_string(), c.clone()))).collect()
    };
    if let Some(fov) = args.fov {
        for (_, c) in &mut cameras {
            c.yfov = fov.to_radians();
        }
    }
    cameras
}

/// `bench --error`: the run-time-against-error sweep per scene and camera.
/// `bench --tlas`.
fn run_tlas(args: &BenchArgs) -> Result<()> {
    if !args.scenes.is_empty() {
        bail!("--tlas builds its own instance sets: give no scenes");
    }
    if args.instances.contains(&0) || args.moves.iter().any(|m| !(m.is_finite() && *m >= 0.0)) {
        bail!("--instances must be at least 1 and --moves finite and >= 0");
    }
    let opts = bench::tlas::TlasOptions {
        counts: args.instances.clone(),
        passes: args.passes,
        width: args.width.unwrap_or(640),
        height: args.height.unwrap_or(360),
        moves: args.moves.clone(),
    };
    println!(
        "raypack bench --tlas: {}x{} primary rays, {} passes (median, interleaved), {} threads, CPU {}",
        opts.width,
        opts.height,
        opts.passes,
        rayon::current_num_threads(),
        bench::cpu_model()
    );
    let report = bench::tlas::run(&opts, |line| println!("{line}"));
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    if report.builds.iter().any(|r| !r.identical) || report.motion.iter().any(|r| !r.identical) {
        bail!("the TLAS builders (or refit and rebuild) gave different hits");
    }
    Ok(())
}

/// `bench --refit`.
fn run_refit(args: &BenchArgs) -> Result<()> {
    if args.turns.iter().any(|t| !t.is_finite()) {
        bail!("--turns must be finite");
    }
    let opts = bench::refit::RefitOptions {
        turns: args.turns.clone(),
        passes: args.passes,
        width: args.width.unwrap_or(640),
        height: args.height.unwrap_or(360),
    };
    println!(
        "raypack bench --refit: {}x{} primary rays, {} passes (median, interleaved), {} threads, CPU {}",
        opts.width,
        opts.height,
        opts.passes,
        rayon::current_num_threads(),
        bench::cpu_model()
    );
    per_world(
        args,
        |world| bench::refit::run(world, &opts, |line| println!("{line}")),
        |r| r.identical,
        "refitted and rebuilt BVHs gave different hits",
    )
}

/// `bench --deform`.
fn run_deform(args: &BenchArgs) -> Result<()> {
    if !(args.fps > 0.0 && args.fps <= 1000.0) {
        bail!("--fps must be above 0 and at most 1000");
    }
    let opts = bench::deform::DeformOptions {
        fps: args.fps,
        width: args.width.unwrap_or(640),
        height: args.height.unwrap_or(360),
    };
    println!(
        "raypack bench --deform: one loop per animation at {} fps, {}x{} primary rays per frame, {} threads, CPU {}",
        opts.fps,
        opts.width,
        opts.height,
        rayon::current_num_threads(),
        bench::cpu_model()
    );
    per_world(
        args,
        |world| bench::deform::run(world, &opts, |line| println!("{line}")),
        |r| r.identical,
        "updated and freshly built BVHs gave different hits",
    )
}

/// Runs `bench_one` on a world of each scene (built with the first
/// `--builder` and the `--tlas-builder`), writes all rows to `--json`, and
/// fails with `differ` when a row's hits were not `identical`.
fn per_world<R: serde::Serialize>(
    args: &BenchArgs,
    mut bench_one: impl FnMut(&World) -> Result<Vec<R>, String>,
    identical: impl Fn(&R) -> bool,
    differ: &str,
) -> Result<()> {
    let settings = BuildSettings {
        builder: args.builders.first().copied().unwrap_or_default(),
        tlas_builder: args.tlas_builder,
        split_alpha: args.split_alpha,
        ..Default::default()
    };
    let mut rows = Vec::new();
    for path in &scene_paths(args) {
        let world = World::new(load_scene(args, path, args.geometry_only)?, &settings);
        rows.extend(bench_one(&world).map_err(anyhow::Error::msg)?);
    }
    if let Some(path) = &args.json {
        write_json(path, &rows)?;
    }
    if !rows.iter().all(identical) {
        bail!("{differ}");
    }
    Ok(())
}

fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

fn run_error(args: &BenchArgs, width: u32, height: u32) -> Result<()> {
    let dir = args.report.clone().context("--error needs --report DIR")?;
    let opts = ErrorOptions {
        width,
        height,
        reference_samples: args.reference_samples,
        passes: args.passes,
        geometry_rays: args.geometry_rays.max(1),
        ..ErrorOptions::default()
    };
    let scenes = scene_paths(args);
    let many = scenes.len() > 1;
    for path in &scenes {
        let mut world = load_world(args, path, args.geometry_only)?;
        let cams = cameras(args, &world);
        let several = many || cams.len() > 1;
        for (cam_name, camera) in &cams {
            let out = if several {
                dir.join(error_bench::slug(&format!("{} camera {cam_name}", world.scene.name)))
            } else {
                dir.clone()
            };
            println!(
                "raypack bench --error: {} camera {cam_name}, {width}x{height}, reference {} samples per pixel, \
                 {} timed passes, {} threads, CPU {}",
                world.scene.name,
                opts.reference_samples,
                opts.passes,
                rayon::current_num_threads(),
                bench::cpu_model()
            );
            let bar = indicatif::ProgressBar::new(1);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{msg:>16} [{bar:40}] {pos}/{len} {elapsed_precise} (eta {eta})",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            let mut stage = String::new();
            let mut progress = |what: &str, done: u64, total: u64| {
                if what != stage {
                    stage = what.to_string();
                    bar.reset();
                    bar.set_message(stage.clone());
                    bar.set_length(total);
                }
                bar.set_position(done);
            };
            let report = error_bench::sweep(&mut world, camera, cam_name, &opts, &out, &mut progress)?;
            bar.finish_and_clear();
            println!("{}", error_bench::summary::markdown(&report));
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}
