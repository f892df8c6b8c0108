//! `raypack raycast`: trace a ray set from a file, or write one.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Result};
use clap::Args;
use rayon::prelude::*;

use raypack::accel::traverse::TraceHint;
use raypack::accel::{Hit, Ray};
use raypack::bench::{self, Kind};
use raypack::rayfile::{self, Query, RayFile};
use raypack::render::{with_queries, Mode, RayKind, RayQueries, World};

use super::{CameraArgs, RenderOpts, SceneArgs};

#[derive(Args, Debug)]
pub struct RaycastArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Ray set to trace.
    #[arg(long, conflicts_with = "write_rays", requires = "hits")]
    pub rays: Option<PathBuf>,
    /// Where to write the hits of `--rays`.
    #[arg(long)]
    pub hits: Option<PathBuf>,
    /// Timed passes; the median is reported.
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
    /// Traversal mode.
    #[arg(long, value_enum, default_value_t = Mode::Single)]
    pub mode: Mode,
    /// Write the rays the renderer traces for `--kind` to this file instead.
    #[arg(long, requires = "kind")]
    pub write_rays: Option<PathBuf>,
    /// Ray kind to write (`diffuse`: one cosine-weighted hemisphere ray per primary hit, fixed seed).
    #[arg(long, value_enum)]
    pub kind: Option<Kind>,
    /// Trace (and record) geometry only: every material opaque, no alpha test.
    #[arg(long)]
    pub geometry_only: bool,
    #[command(flatten)]
    pub camera: CameraArgs,
    #[command(flatten)]
    pub opts: RenderOpts,
}

pub fn run(args: RaycastArgs) -> Result<()> {
    if args.rays.is_none() && args.write_rays.is_none() {
        bail!("give --rays FILE --hits OUT to trace, or --write-rays FILE --kind KIND to write a ray set");
    }
    if args.reps == 0 {
        bail!("--reps must be at least 1");
    }
    if args.opts.tile_size == 0 {
        bail!("--tile-size must be at least 1");
    }
    args.scene.with_pool(|| {
        let mut scene = args.scene.load()?;
        if args.geometry_only {
            bench::make_geometry_only(&mut scene);
        }
        let mut world = World::new(scene, &args.scene.build_settings());
        if let Some(u) = args.scene.time.apply(&mut world)? {
            log::info!("{}", super::describe_update(&u));
        }
        if let (Some(out), Some(kind)) = (&args.write_rays, args.kind) {
            let settings = args.opts.settings()?;
            let camera = args.camera.camera(&world.scene)?;
            let set = bench::record_kind(&world, &camera, &settings, kind);
            let file = RayFile {
                width: set.width,
                height: set.height,
                query: if kind.occlusion() { Query::Occluded } else { Query::Closest },
                pixels: set.pixels,
                rays: set.rays,
            };
            file.write(out)?;
            println!("wrote {} {} rays to {}", file.rays.len(), kind.name(), out.display());
            return Ok(());
        }
        let (Some(path), Some(hits_out)) = (&args.rays, &args.hits) else { unreachable!("checked above") };
        let file = RayFile::read(path)?;
        // Rays are grouped into screen tiles (by pixel index) of --tile-size, as the renderer traces them.
        let groups = TileGroups::new(&file, args.opts.tile_size);
        let settings = args.opts.settings()?;
        let hint =
            TraceHint { packet_size: settings.packet_size, ray_order: settings.ray_order, ..TraceHint::default() };
        let mut times = Vec::with_capacity(args.reps);
        // --exact: through exact mode (its f64 geometry is built before timing).
        with_queries(&world, &settings, |queries| -> Result<()> {
            match file.query {
                Query::Closest => {
                    let mut hits = vec![Hit::MISS; file.rays.len()];
                    // One untimed warm-up pass, then the timed ones.
                    for rep in 0..=args.reps {
                        let t = Instant::now();
                        groups.closest(queries, args.mode, &hint, &mut hits);
                        if rep > 0 {
                            times.push(t.elapsed().as_secs_f64());
                        }
                    }
                    rayfile::write_hits(hits_out, &groups.unsort(&hits))?;
                    let n = hits.iter().filter(|h| h.is_hit()).count();
                    report(&file, &times, args.mode, &format!("{n} hits"));
                }
                Query::Occluded => {
                    let mut occ = vec![false; file.rays.len()];
                    for rep in 0..=args.reps {
                        let t = Instant::now();
                        groups.occluded(queries, args.mode, &hint, &mut occ);
                        if rep > 0 {
                            times.push(t.elapsed().as_secs_f64());
                        }
                    }
                    rayfile::write_occlusion(hits_out, &groups.unsort(&occ))?;
                    let n = occ.iter().filter(|&&o| o).count();
                    report(&file, &times, args.mode, &format!("{n} occluded"));
                }
            }
            Ok(())
        })
    })
}

fn report(file: &RayFile, times: &[f64], mode: Mode, what: &str) {
    let mut sorted = times.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    println!(
        "{} rays, {what}, mode {}, {} threads: median {:.2} ms over {} passes, {:.2} Mrays/s",
        file.rays.len(),
        mode.name(),
        rayon::current_num_threads(),
        median * 1e3,
        times.len(),
        file.rays.len() as f64 / median * 1e-6
    );
}

/// The rays reordered so that each screen tile's rays are contiguous
/// (stable within a tile), as the renderer would trace them.
struct TileGroups {
    order: Vec<u32>,
    rays: Vec<Ray>,
    /// Start of each tile's run in `rays`, plus the end.
    bounds: Vec<usize>,
    /// Per run: its width when it is a whole tile row by row (the layout
    /// packet modes use), else 0.
    widths: Vec<u32>,
}

impl TileGroups {
    fn new(file: &RayFile, tile: u32) -> TileGroups {
        let tiles_x = file.width.max(1).div_ceil(tile);
        let tile_of = |p: u32| {
            let (x, y) = (p % file.width.max(1), p / file.width.max(1));
            (y / tile) as u64 * tiles_x as u64 + (x / tile) as u64
        };
        let mut order: Vec<u32> = (0..file.rays.len() as u32).collect();
        order.sort_by_key(|&i| tile_of(file.pixels[i as usize]));
        let rays: Vec<Ray> = order.iter().map(|&i| file.rays[i as usize]).collect();
        let mut bounds = vec![0];
        for i in 1..order.len() {
            if tile_of(file.pixels[order[i] as usize]) != tile_of(file.pixels[order[i - 1] as usize]) {
                bounds.push(i);
            }
        }
        bounds.push(order.len());
        let w = file.width.max(1);
        let widths = bounds
            .windows(2)
            .map(|r| {
                let px: Vec<u32> = order[r[0]..r[1]].iter().map(|&i| file.pixels[i as usize]).collect();
                let (x0, y0) =
                    (px.iter().map(|p| p % w).min().unwrap_or(0), px.iter().map(|p| p / w).min().unwrap_or(0));
                let tw = px.iter().map(|p| p % w).max().unwrap_or(0) - x0 + 1;
                let row_major = px.iter().enumerate().all(|(k, &p)| p == (y0 + k as u32 / tw) * w + x0 + k as u32 % tw);
                if row_major && px.len().is_multiple_of(tw as usize) {
                    tw
                } else {
                    0
                }
            })
            .collect();
        TileGroups { order, rays, bounds, widths }
    }

    fn segments<'a, T>(&self, out: &'a mut [T]) -> Vec<(&'a mut [T], &[Ray], u32)> {
        let mut segs = Vec::with_capacity(self.bounds.len());
        let mut rest = out;
        for (w, &tw) in self.bounds.windows(2).zip(&self.widths) {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(w[1] - w[0]);
            segs.push((head, &self.rays[w[0]..w[1]], tw));
            rest = tail;
        }
        segs
    }

    /// Closest hits; the kind of rays is not known (`auto` looks at them).
    fn closest(&self, queries: &dyn RayQueries, mode: Mode, hint: &TraceHint, hits: &mut [Hit]) {
        self.segments(hits)
            .into_par_iter()
            .for_each(|(h, r, tw)| queries.closest(mode, &hint.tile(tw as usize), r, h, None));
    }

    /// Occlusion queries: shadow rays.
    fn occluded(&self, queries: &dyn RayQueries, mode: Mode, hint: &TraceHint, occ: &mut [bool]) {
        let hint = TraceHint { kind: Some(RayKind::Shadow), ..*hint };
        self.segments(occ).into_par_iter().for_each(|(o, r, _)| queries.occluded(mode, &hint, r, o, None));
    }

    /// Results back in file order.
    fn unsort<T: Copy + Default>(&self, sorted: &[T]) -> Vec<T> {
        let mut out = vec![T::default(); sorted.len()];
        for (k, &i) in self.order.iter().enumerate() {
            out[i as usize] = sorted[k];
        }
        out
    }
}
