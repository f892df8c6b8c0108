//! `raypack bench`: time every traversal mode on the rays the renderer
//! traces (see `raypack::bench`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;

use raypack::accel::BuildSettings;
use raypack::bench::{self, BenchConfig, Measurement, Variant};
use raypack::render::{Mode, RayKind, RayOrder, World};
use raypack::scene::Camera;
use raypack::simd::Level;

use super::raycast::KindArg;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Scenes (.gltf/.glb); `default` is the embedded default scene (also
    /// what no scene means).
    pub scenes: Vec<PathBuf>,
    /// Cameras by index, for scenes that have them (missing ones are
    /// skipped); default: the first (or one framing the scene).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<usize>,
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    #[arg(long, default_value_t = 720)]
    pub height: u32,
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
    pub kinds: Vec<KindArg>,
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
}

pub fn run(args: BenchArgs) -> Result<()> {
    if args.passes == 0 {
        bail!("--passes must be at least 1");
    }
    if args.width == 0 || args.height == 0 || args.tile_size == 0 {
        bail!("--width, --height and --tile-size must be at least 1");
    }
    let mut cfg = BenchConfig {
        width: args.width,
        height: args.height,
        tile_size: args.tile_size,
        passes: args.passes,
        ..Default::default()
    };
    if !args.threads.is_empty() {
        if args.threads.contains(&0) {
            bail!("--threads must be at least 1");
        }
        cfg.threads = args.threads.clone();
    }
    if !args.kinds.is_empty() {
        cfg.kinds = args.kinds.iter().map(|&k| RayKind::from(k)).collect();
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
                        cfg.variants.push(Variant { mode, packet_size, ray_order, simd });
                    }
                }
            } else {
                cfg.variants.push(Variant { simd, ..Variant::new(mode) });
            }
        }
    }

    let scenes = if args.scenes.is_empty() { vec![PathBuf::from("default")] } else { args.scenes.clone() };
    println!(
        "raypack bench: {}x{}, tile {}, {} passes (median), threads {:?}, SIMD {}",
        cfg.width,
        cfg.height,
        cfg.tile_size,
        cfg.passes,
        cfg.threads,
        Level::best()
    );
    let mut all: Vec<Measurement> = Vec::new();
    for path in &scenes {
        let scene = super::load_scene(Some(path), args.allow_outside_uris)?;
        let world = World::new(scene, &BuildSettings::default());
        let name = world.scene.name.clone();
        let cameras: Vec<(String, Camera)> = if world.scene.cameras.is_empty() {
            vec![("framing".into(), Camera::framing(&world.scene.bounds()))]
        } else if args.cameras.is_empty() {
            vec![("0".into(), world.scene.cameras[0].clone())]
        } else {
            args.cameras
                .iter()
                .filter_map(|&i| world.scene.cameras.get(i).map(|c| (i.to_string(), c.clone())))
                .collect()
        };
        for (cam_name, camera) in &cameras {
            let sets = bench::record(&world, camera, &cfg);
            let counts: Vec<String> = sets.iter().map(|b| format!("{} {}", b.kind.name(), b.len())).collect();
            println!("{name} camera {cam_name} \"{}\": {}", camera.name, counts.join(", "));
            let ms = bench::run(&name, cam_name, &world, &sets, &cfg, |m| {
                println!(
                    "  {:<10} {:<28} {} thr {:>8.2} ms {:>7.2} Mrays/s  x{:.2}{}",
                    m.kind,
                    m.variant,
                    m.threads,
                    m.median_ms,
                    m.mrays_per_s,
                    m.speedup,
                    if m.identical { "" } else { "  RESULTS DIFFER FROM SINGLE" }
                );
            });
            all.extend(ms);
        }
    }
    println!("\n{}", bench::table(&all));
    if let Some(out) = &args.json {
        let json = serde_json::to_string_pretty(&all)?;
        std::fs::write(out, json).with_context(|| format!("cannot write {}", out.display()))?;
        println!("wrote {}", out.display());
    }
    if all.iter().any(|m| !m.identical) {
        bail!("some mode gave results different from single");
    }
    Ok(())
}
