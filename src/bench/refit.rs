//! `raypack bench --refit`: BLAS refit against rebuild on a deforming
//! scene. The deformation is a procedural twist, which moves vertices away
//! from where the BVH grouped them (what degrades a refitted tree) by a
//! known amount; the primary rays of the scene's camera are traced through
//! both and must hit the same.

use std::time::Instant;

use glam::{Quat, Vec3};
use serde::Serialize;

use super::tlas::{primary_rays, same_hits};
use super::{median, time_closest};
use crate::accel::{Accel, Hit};
use crate::geom::Aabb;
use crate::render::World;
use crate::scene::Camera;

/// `positions` twisted about the vertical (y) axis through the centre of
/// `bounds`: a vertex at the top turns by `turns` full turns, one at the
/// bottom not at all, linearly in between.
pub fn twist(positions: &[Vec3], bounds: &Aabb, turns: f32) -> Vec<Vec3> {
    let (c, h) = (bounds.center(), bounds.diagonal().y.max(f32::MIN_POSITIVE));
    positions
        .iter()
        .map(|&p| {
            let angle = turns * std::f32::consts::TAU * (p.y - bounds.min.y) / h;
            c + Quat::from_rotation_y(angle) * (p - c)
        })
        .collect()
}

/// `raypack bench --refit` settings.
#[derive(Clone, Debug)]
pub struct RefitOptions {
    /// Twists to measure, in turns from bottom to top.
    pub turns: Vec<f32>,
    pub passes: usize,
    pub width: u32,
    pub height: u32,
}

impl Default for RefitOptions {
    fn default() -> Self {
        RefitOptions { turns: vec![0.01, 0.03, 0.1, 0.3, 1.0], passes: 5, width: 640, height: 360 }
    }
}

/// One twist of a scene: refit against rebuild.
#[derive(Clone, Debug, Serialize)]
pub struct RefitRow {
    pub scene: String,
    pub turns: f32,
    pub triangles: usize,
    /// `Accel::refit_mesh` of every mesh (BLASes, instances, TLAS).
    pub refit_ms: f64,
    /// `Accel::build` over the twisted meshes.
    pub rebuild_ms: f64,
    /// Triangle-weighted BLAS SAH cost of the refitted trees over the cost at build.
    pub degradation: f32,
    /// Refitted over rebuilt (triangle-weighted BLAS SAH cost).
    pub sah_ratio: f32,
    /// Primary-ray trace time through the refitted trees over the rebuilt ones'.
    pub trace_ratio: f64,
    pub rays: usize,
    /// Refitted and rebuilt trees give bit-identical hits.
    pub identical: bool,
}

/// Twists every mesh of `world`'s scene (each about its own bounds) by each
/// of `opts.turns`, and times and traces the refitted BVHs against BVHs
/// built over the twisted meshes (passes interleaved, medians). Fails when
/// a twist makes a refit refuse (a triangle degenerates).
pub fn run(world: &World, opts: &RefitOptions, mut progress: impl FnMut(String)) -> Result<Vec<RefitRow>, String> {
    let scene = &world.scene;
    let camera = scene.cameras.first().cloned().unwrap_or_else(|| Camera::framing(&world.accel.bounds()));
    let rays = primary_rays(world, &camera, opts.width, opts.height);
    let at_build = world.accel.stats().blas_sah_cost;
    let mut rows = Vec::new();
    for &turns in &opts.turns {
        let twisted: Vec<Vec<Vec3>> = scene.meshes.iter().map(|m| twist(&m.positions, &m.bounds(), turns)).collect();
        let mut moved = scene.clone();
        for (m, p) in moved.meshes.iter_mut().zip(&twisted) {
            m.positions.clone_from(p);
        }
        let mut refitted = Accel::build(scene, &world.accel.settings);
        let mut rebuilt = Accel::build(&moved, &world.accel.settings);
        let (mut refit_ms, mut rebuild_ms, mut refit_trace, mut rebuilt_trace) = (vec![], vec![], vec![], vec![]);
        let (mut a, mut b) = (vec![Hit::MISS; rays.len()], vec![Hit::MISS; rays.len()]);
        for pass in 0..=opts.passes {
            let start = Instant::now();
            for (m, p) in twisted.iter().enumerate() {
                refitted.refit_mesh(m, p).map_err(|e| format!("{}: {turns} turns: mesh {m}: {e}", scene.name))?;
            }
            let r = start.elapsed().as_secs_f64() * 1e3;
            let start = Instant::now();
            rebuilt = Accel::build(&moved, &world.accel.settings);
            let rb = start.elapsed().as_secs_f64() * 1e3;
            let (ta, tb) = if pass % 2 == 0 {
                let ta = time_closest(&refitted, &rays, &mut a);
                (ta, time_closest(&rebuilt, &rays, &mut b))
            } else {
                let tb = time_closest(&rebuilt, &rays, &mut b);
                (time_closest(&refitted, &rays, &mut a), tb)
            };
            if pass > 0 {
                refit_ms.push(r);
                rebuild_ms.push(rb);
                refit_trace.push(ta);
                rebuilt_trace.push(tb);
            }
        }
        let (rs, bs) = (refitted.stats(), rebuilt.stats());
        let row = RefitRow {
            scene: scene.name.clone(),
            turns,
            triangles: rs.blas_triangles,
            refit_ms: median(&mut refit_ms),
            rebuild_ms: median(&mut rebuild_ms),
            degradation: rs.blas_sah_cost / at_build,
            sah_ratio: rs.blas_sah_cost / bs.blas_sah_cost,
            trace_ratio: median(&mut refit_trace) / median(&mut rebuilt_trace),
            rays: rays.len(),
            identical: same_hits(&a, &b),
        };
        progress(format!(
            "{}: twist {:>5.2} turns  refit {:>8.2} ms  rebuild {:>8.2} ms  SAH x{:.3} of the build, x{:.3} of the rebuilt  \
             trace x{:.3} of the rebuilt ({} rays){}",
            row.scene,
            row.turns,
            row.refit_ms,
            row.rebuild_ms,
            row.degradation,
            row.sah_ratio,
            row.trace_ratio,
            row.rays,
            if row.identical { "" } else { "  HITS DIFFER" }
        ));
        rows.push(row);
    }
    Ok(rows)
}
