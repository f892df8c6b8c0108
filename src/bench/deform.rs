//! `raypack bench --deform`: a deformed (skinned or morphed) scene played
//! frame by frame through one loop of each animation, as the viewer plays
//! it: each frame the scene is posed (`World::set_time`: the vertices
//! deform, the BLASes are refitted, rebuilt inline once `rebuild_due`
//! fires), and against it a fresh `Accel::build` of the same posed scene is
//! timed. The primary rays of a camera framing the scene are traced through
//! both (interleaved) and must hit the same.

use std::time::Instant;

use serde::Serialize;

use super::tlas::{primary_rays, same_hits};
use super::{median, time_closest};
use crate::accel::{Accel, Hit};
use crate::render::World;
use crate::scene::Camera;

/// `raypack bench --deform` settings.
#[derive(Clone, Debug)]
pub struct DeformOptions {
    /// Frames per second of animation time.
    pub fps: f32,
    pub width: u32,
    pub height: u32,
}

impl Default for DeformOptions {
    fn default() -> Self {
        DeformOptions { fps: 30.0, width: 640, height: 360 }
    }
}

/// One loop of one animation.
#[derive(Clone, Debug, Serialize)]
pub struct DeformRow {
    pub scene: String,
    pub animation: String,
    pub frames: usize,
    /// Triangles of the deformed meshes.
    pub triangles: usize,
    /// Medians per frame: posing the scene (animation, vertices), the BLAS
    /// refits, the rest of the update (inline BLAS rebuilds, instances,
    /// TLAS), and a fresh `Accel::build` of the posed scene.
    pub update_ms: f64,
    pub refit_ms: f64,
    pub rebuild_ms: f64,
    pub fresh_build_ms: f64,
    /// The largest frame cost of the update (a frame whose BLAS was rebuilt).
    pub max_update_ms: f64,
    /// Frames in which a BLAS was rebuilt (`rebuild_due` fired, or a refit was refused).
    pub blas_rebuilds: usize,
    /// The largest BLAS SAH cost over its cost at build seen after an update.
    pub max_degradation: f32,
    /// Median over frames of the trace time through the updated BVH over a fresh one's.
    pub trace_ratio: f64,
    pub rays: usize,
    /// Updated and fresh BVHs gave bit-identical hits in every frame.
    pub identical: bool,
}

/// Plays each animation of `world`'s scene for one loop at `opts.fps` (see
/// the module documentation). Fails on a scene without deformed meshes.
pub fn run(world: &World, opts: &DeformOptions, mut progress: impl FnMut(String)) -> Result<Vec<DeformRow>, String> {
    let scene = &world.scene;
    if scene.deformers.is_empty() {
        return Err(format!("{}: no skinned or morphed meshes to deform", scene.name));
    }
    let camera = scene.cameras.first().cloned().unwrap_or_else(|| Camera::framing(&world.accel.bounds()));
    let triangles = scene.deformers.iter().map(|d| scene.meshes[d.mesh as usize].triangles.len()).sum();
    let mut rows = Vec::new();
    for (clip, (name, duration)) in scene.animations().into_iter().enumerate() {
        let mut w = World::new(scene.clone(), &world.accel.settings);
        let frames = ((duration * opts.fps).ceil() as usize).max(1);
        let (mut update, mut refit, mut rebuild, mut fresh_build, mut trace) = (vec![], vec![], vec![], vec![], vec![]);
        let (mut rebuilds, mut max_degradation, mut identical, mut rays_traced) = (0, 1.0f32, true, 0);
        for f in 0..frames {
            let u = w.set_time(clip, duration * f as f32 / frames as f32);
            let start = Instant::now();
            let fresh = Accel::build(&w.scene, &w.accel.settings);
            fresh_build.push(start.elapsed().as_secs_f64() * 1e3);
            for d in &w.scene.deformers {
                max_degradation = max_degradation.max(w.accel.blases[d.mesh as usize].sah_degradation());
            }
            rebuilds += usize::from(u.blas_rebuilds > 0);
            let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
            update.push(ms(u.update));
            refit.push(ms(u.refit));
            rebuild.push(ms(u.rebuild));
            let rays = primary_rays(&w, &camera, opts.width, opts.height);
            rays_traced = rays.len();
            let (mut a, mut b) = (vec![Hit::MISS; rays.len()], vec![Hit::MISS; rays.len()]);
            let (ta, tb) = if f % 2 == 0 {
                let ta = time_closest(&w.accel, &rays, &mut a);
                (ta, time_closest(&fresh, &rays, &mut b))
            } else {
                let tb = time_closest(&fresh, &rays, &mut b);
                (time_closest(&w.accel, &rays, &mut a), tb)
            };
            trace.push(ta / tb.max(1e-9));
            identical &= same_hits(&a, &b);
        }
        let total: Vec<f64> = (0..frames).map(|f| update[f] + refit[f] + rebuild[f]).collect();
        let row = DeformRow {
            scene: scene.name.clone(),
            animation: name,
            frames,
            triangles,
            update_ms: median(&mut update),
            refit_ms: median(&mut refit),
            rebuild_ms: median(&mut rebuild),
            fresh_build_ms: median(&mut fresh_build),
            max_update_ms: total.iter().copied().fold(0.0, f64::max),
            blas_rebuilds: rebuilds,
            max_degradation,
            trace_ratio: median(&mut trace),
            rays: rays_traced,
            identical,
        };
        progress(format!(
            "{} \"{}\": {} frames of {} triangles  update {:.3} ms  refit {:.3} ms  rebuild {:.3} ms (max frame {:.3} ms)  \
             fresh build {:.3} ms  BLAS rebuilt in {} frames  SAH up to x{:.3} of the build  trace x{:.3} of a fresh BVH ({} rays){}",
            row.scene,
            row.animation,
            row.frames,
            row.triangles,
            row.update_ms,
            row.refit_ms,
            row.rebuild_ms,
            row.max_update_ms,
            row.fresh_build_ms,
            row.blas_rebuilds,
            row.max_degradation,
            row.trace_ratio,
            row.rays,
            if row.identical { "" } else { "  HITS DIFFER" }
        ));
        rows.push(row);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::BuildSettings;
    use crate::scene::procedural::default_scene;

    #[test]
    fn a_scene_without_deformed_meshes_is_refused() {
        let w = World::new(default_scene(), &BuildSettings::default());
        let e = run(&w, &DeformOptions::default(), |_| {}).unwrap_err();
        assert!(e.contains("no skinned or morphed meshes"), "{e}");
    }
}
