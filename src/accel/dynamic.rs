//! Moving and deforming geometry (lecture slides 46–52). A rigidly moving
//! instance keeps its BLAS (rays are transformed into object space); only
//! its [`AccelInstance`] (inverse, world bounds, ray margin, depth scale)
//! is recomputed. A mesh whose vertices moved (a skin, morph targets) has
//! its BLAS refitted (`Blas::refit`), or rebuilt when the refit is refused
//! (a triangle degenerated or appeared) or refits have degraded it past
//! `BLAS_REBUILD_RATIO` — at once, or left to the caller's background
//! ([`BlasRebuilds`]). Then the TLAS is refitted or rebuilt once
//! (`Accel::update_tlas`, the measured `TLAS_REBUILD_RATIO` policy), with
//! the scene-wide margins and the lone-identity-instance shortcut (an
//! identity instance that starts to move loses it). A frame in which
//! nothing moved does nothing.
//!
//! A rebuilt TLAS is the one `Accel::build` makes for the moved scene, node
//! for node (tested); a refitted one is validated like any tree, and every
//! traversal mode's answers are those of the brute force either way.

use std::time::{Duration, Instant};

use glam::Affine3A;
use rayon::prelude::*;
use serde::Serialize;

use super::refit::TlasUpdate;
use super::{Accel, AccelInstance, Blas};
use crate::scene::Scene;

/// What one [`Accel::set_instance_transforms`] changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct InstanceUpdate {
    /// Indices of the instances whose transform changed, ascending.
    pub moved: Vec<u32>,
    /// What happened to the TLAS (None: nothing moved).
    pub tlas: Option<TlasUpdate>,
    /// Wall time of the update (instances and TLAS).
    pub time: Duration,
}

/// How a BLAS that refits have degraded past `BLAS_REBUILD_RATIO` is rebuilt.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BlasRebuilds {
    /// At once, inside the update (rendering a given time).
    #[default]
    Inline,
    /// By the caller (`SceneUpdate::rebuild_due`), in its background, then
    /// installed with `Accel::replace_blas` (the viewer, which must not stall).
    Deferred,
}

/// What one [`Accel::follow_scene`] changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneUpdate {
    /// Instances whose transform changed, ascending.
    pub moved: Vec<u32>,
    /// Meshes whose BLAS was refitted, ascending.
    pub refitted: Vec<u32>,
    /// Meshes whose BLAS was rebuilt in the update, ascending.
    pub rebuilt: Vec<u32>,
    /// Refitted meshes whose BLAS is due for a rebuild, left to the caller
    /// (`BlasRebuilds::Deferred`).
    pub rebuild_due: Vec<u32>,
    /// What happened to the TLAS (None: nothing moved).
    pub tlas: Option<TlasUpdate>,
    /// Wall time of the BLAS refits.
    pub refit_time: Duration,
    /// Wall time of the rest: BLAS rebuilds, instances and TLAS.
    pub rebuild_time: Duration,
}

/// Running totals since the build, so reports can show that a still scene
/// rebuilds nothing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct UpdateCounters {
    /// Calls of `set_instance_transforms` and `follow_scene`.
    pub updates: u64,
    /// Instances recomputed because their transform changed, summed over the updates.
    pub instances_moved: u64,
    pub tlas_rebuilds: u64,
    pub tlas_refits: u64,
    /// BLASes refitted to moved vertices, and rebuilt (in an update or
    /// installed by `replace_blas`).
    pub blas_refits: u64,
    pub blas_rebuilds: u64,
}

/// Moved instances recomputed on one thread below this count.
const PARALLEL_INSTANCES: usize = 1024;

impl Accel {
    /// Gives every instance (one transform per `instances` entry, object to
    /// world) its transform for this frame. Instances whose transform is
    /// unchanged (bit for bit) are left alone; if none moved, nothing is
    /// updated. BLASes are never touched.
    ///
    /// Panics if `transforms` does not have one entry per instance.
    pub fn set_instance_transforms(&mut self, transforms: &[Affine3A]) -> InstanceUpdate {
        let start = Instant::now();
        self.updates.updates += 1;
        let (moved, recomputed) = self.recompute_instances(transforms, &[]);
        let tlas = recomputed.then(|| self.update_tlas());
        InstanceUpdate { moved, tlas, time: start.elapsed() }
    }

    /// Follows `scene` (the one built over) after it changed: the BLAS of
    /// each mesh in `reshaped` (whose vertices moved) is refitted, or
    /// rebuilt when the refit is refused or, with `BlasRebuilds::Inline`,
    /// when refits have degraded it past `BLAS_REBUILD_RATIO`; instances
    /// whose transform changed or whose mesh was reshaped are recomputed;
    /// then the TLAS is updated once (`update_tlas`). Nothing changed:
    /// nothing is done.
    ///
    /// Panics if the scene does not have the built meshes and instances.
    pub fn follow_scene(&mut self, scene: &Scene, reshaped: &[u32], rebuilds: BlasRebuilds) -> SceneUpdate {
        assert_eq!(scene.meshes.len(), self.blases.len(), "the scene built over");
        let start = Instant::now();
        self.updates.updates += 1;
        let mut mask = vec![false; self.blases.len()];
        for &m in reshaped {
            mask[m as usize] = true;
        }
        let refits: Vec<(u32, bool)> = self
            .blases
            .par_iter_mut()
            .enumerate()
            .filter(|(m, _)| mask[*m])
            .map(|(m, blas)| match blas.refit(&scene.meshes[m].positions) {
                Ok(()) => (m as u32, true),
                Err(e) => {
                    log::debug!("mesh '{}': {e}; rebuilt", scene.meshes[m].name);
                    (m as u32, false)
                }
            })
            .collect();
        let refit_time = start.elapsed();
        let mut u = SceneUpdate { refit_time, ..SceneUpdate::default() };
        let mut rebuild = Vec::new();
        for (m, ok) in refits {
            if ok {
                u.refitted.push(m);
            }
            if !ok || self.blases[m as usize].rebuild_due() {
                match (ok, rebuilds) {
                    (true, BlasRebuilds::Deferred) => u.rebuild_due.push(m),
                    _ => rebuild.push(m),
                }
            }
        }
        let settings = self.settings;
        let built: Vec<Blas> =
            rebuild.par_iter().map(|&m| Blas::build(&scene.meshes[m as usize], &scene.materials, &settings)).collect();
        for (&m, blas) in rebuild.iter().zip(built) {
            self.blases[m as usize] = blas;
        }
        self.updates.blas_refits += u.refitted.len() as u64;
        self.updates.blas_rebuilds += rebuild.len() as u64;
        u.rebuilt = rebuild;
        let transforms: Vec<Affine3A> = scene.instances.iter().map(|i| i.transform).collect();
        let (moved, recomputed) = self.recompute_instances(&transforms, &mask);
        u.moved = moved;
        u.tlas = recomputed.then(|| self.update_tlas());
        u.rebuild_time = start.elapsed() - refit_time;
        u
    }

    /// Recomputes the instances whose transform changed (bit for bit) or
    /// whose mesh is marked in `reshaped` (empty: none). Returns the moved
    /// ones and whether any instance was recomputed.
    fn recompute_instances(&mut self, transforms: &[Affine3A], reshaped: &[bool]) -> (Vec<u32>, bool) {
        assert_eq!(transforms.len(), self.instances.len(), "one transform per instance");
        let bits = |m: &Affine3A| m.to_cols_array().map(f32::to_bits);
        let moved: Vec<u32> = (0..transforms.len() as u32)
            .filter(|&i| bits(&self.instances[i as usize].object_to_world) != bits(&transforms[i as usize]))
            .collect();
        let reshaped_instances = (0..transforms.len() as u32)
            .filter(|&i| reshaped.get(self.instances[i as usize].blas as usize) == Some(&true));
        let mut changed: Vec<u32> = moved.iter().copied().chain(reshaped_instances).collect();
        changed.sort_unstable();
        changed.dedup();
        let blases = &self.blases;
        let fresh = |&i: &u32| {
            let blas = self.instances[i as usize].blas;
            AccelInstance::new(blas, transforms[i as usize], blases[blas as usize].bounds())
        };
        let recomputed: Vec<AccelInstance> = if changed.len() >= PARALLEL_INSTANCES {
            changed.par_iter().map(fresh).collect()
        } else {
            changed.iter().map(fresh).collect()
        };
        for (&i, a) in changed.iter().zip(recomputed) {
            self.instances[i as usize] = a;
        }
        self.updates.instances_moved += moved.len() as u64;
        (moved, !changed.is_empty())
    }
}

#[cfg(test)]
mod tests {
    use glam::{Quat, Vec3};

    use super::*;
    use crate::accel::BuildSettings;
    use crate::scene::procedural::{grid, uv_sphere};
    use crate::scene::{Instance, Material, Scene};

    fn scene(transforms: &[Affine3A]) -> Scene {
        Scene {
            meshes: vec![uv_sphere("ball", 1.0, 16, 8, 0), grid("floor", 4.0, 2, 0, 1.0)],
            instances: transforms
                .iter()
                .enumerate()
                .map(|(i, &transform)| Instance { mesh: (i % 2) as u32, transform, name: format!("{i}") })
                .collect(),
            materials: vec![Material::default()],
            ..Default::default()
        }
    }

    /// Everything traversal reads from the top level, compared with a fresh build.
    fn assert_same_top_level(a: &Accel, b: &Accel) {
        assert_eq!(a.tlas.nodes.len(), b.tlas.nodes.len());
        for (x, y) in a.tlas.nodes.iter().zip(&b.tlas.nodes) {
            assert_eq!(format!("{x:?}"), format!("{y:?}"));
        }
        assert_eq!(a.tlas.instance_ids, b.tlas.instance_ids);
        assert_eq!(a.lone_instance, b.lone_instance);
        assert_eq!(a.tlas_margin.to_bits(), b.tlas_margin.to_bits());
        assert_eq!(a.tlas_depth_scale.to_bits(), b.tlas_depth_scale.to_bits());
        for (x, y) in a.instances.iter().zip(&b.instances) {
            assert_eq!(format!("{x:?}"), format!("{y:?}"));
        }
        a.tlas.validate(&a.instances, &a.settings).unwrap();
    }

    #[test]
    fn moved_instances_give_the_structure_of_a_fresh_build() {
        let settings = BuildSettings::default();
        let start: Vec<Affine3A> =
            (0..6).map(|i| Affine3A::from_translation(Vec3::new(3.0 * i as f32, 0.0, 0.0))).collect();
        let mut accel = Accel::build(&scene(&start), &settings);
        let mut moved = start.clone();
        moved[1] = Affine3A::from_rotation_translation(Quat::from_rotation_y(0.7), Vec3::new(-5.0, 2.0, 1.0));
        moved[4] = Affine3A::from_scale(Vec3::ZERO); // singular: leaves the TLAS
        let blas_nodes: Vec<usize> = accel.blases.iter().map(|b| b.nodes.len()).collect();
        let u = accel.set_instance_transforms(&moved);
        assert_eq!(u.moved, vec![1, 4]);
        assert_eq!(u.tlas, Some(TlasUpdate::Rebuilt), "the traced instances changed");
        assert_same_top_level(&accel, &Accel::build(&scene(&moved), &settings));
        assert_eq!(accel.tlas.instance_ids.len(), 5);
        assert_eq!(accel.blases.iter().map(|b| b.nodes.len()).collect::<Vec<_>>(), blas_nodes);
        // Back again: the singular instance returns.
        accel.set_instance_transforms(&start);
        assert_same_top_level(&accel, &Accel::build(&scene(&start), &settings));
        assert_eq!(
            accel.updates,
            UpdateCounters { updates: 2, instances_moved: 4, tlas_rebuilds: 2, ..Default::default() }
        );
    }

    #[test]
    fn a_still_scene_rebuilds_nothing() {
        let t = [Affine3A::IDENTITY, Affine3A::from_translation(Vec3::X * 4.0)];
        let mut accel = Accel::build(&scene(&t), &BuildSettings::default());
        let built = accel.tlas.stats.build_time;
        for _ in 0..3 {
            let u = accel.set_instance_transforms(&t);
            assert!(u.moved.is_empty() && u.tlas.is_none());
        }
        assert_eq!(accel.updates, UpdateCounters { updates: 3, ..Default::default() });
        assert_eq!(accel.tlas.stats.build_time, built, "the TLAS is the one of the build");
    }

    #[test]
    fn a_lone_identity_instance_that_moves_loses_the_shortcut() {
        let settings = BuildSettings::default();
        let mut accel = Accel::build(&scene(&[Affine3A::IDENTITY]), &settings);
        assert_eq!(accel.lone_instance, Some(0));
        assert_eq!(accel.tlas_margin, 0.0);
        let moved = [Affine3A::from_rotation_translation(Quat::from_rotation_x(0.3), Vec3::new(1e3, 0.0, 0.0))];
        accel.set_instance_transforms(&moved);
        assert_eq!(accel.lone_instance, None);
        assert!(accel.tlas_margin > 0.0 && accel.tlas_depth_scale >= 1.0);
        assert_same_top_level(&accel, &Accel::build(&scene(&moved), &settings));
        accel.set_instance_transforms(&[Affine3A::IDENTITY]);
        assert_eq!(accel.lone_instance, Some(0));
        assert_eq!(accel.tlas_margin, 0.0);
    }

    #[test]
    fn small_motion_refits_the_tlas_and_large_motion_rebuilds_it() {
        let settings = BuildSettings::default();
        let start: Vec<Affine3A> = (0..40)
            .map(|i| Affine3A::from_translation(Vec3::new(3.0 * (i % 8) as f32, 0.0, 3.0 * (i / 8) as f32)))
            .collect();
        let mut accel = Accel::build(&scene(&start), &settings);
        let nudged: Vec<Affine3A> = start.iter().map(|t| Affine3A::from_translation(Vec3::Y * 1e-3) * *t).collect();
        let u = accel.set_instance_transforms(&nudged);
        assert_eq!((u.moved.len(), u.tlas), (40, Some(TlasUpdate::Refitted)));
        accel.tlas.validate(&accel.instances, &settings).unwrap();
        let fresh = Accel::build(&scene(&nudged), &settings);
        for (x, y) in accel.instances.iter().zip(&fresh.instances) {
            assert_eq!(format!("{x:?}"), format!("{y:?}"));
        }
        // Shuffled far apart: the refitted tree would be poor, so it is rebuilt.
        let shuffled: Vec<Affine3A> = (0..40).map(|i| start[(i * 17) % 40]).collect();
        let u = accel.set_instance_transforms(&shuffled);
        assert_eq!(u.tlas, Some(TlasUpdate::Rebuilt));
        assert_same_top_level(&accel, &Accel::build(&scene(&shuffled), &settings));
        assert_eq!((accel.updates.tlas_refits, accel.updates.tlas_rebuilds), (1, 1));
    }

    #[test]
    fn reshaped_meshes_are_refitted_and_rebuilt_when_due_or_refused() {
        let settings = BuildSettings::default();
        let t =
            [Affine3A::IDENTITY, Affine3A::from_translation(Vec3::X * 4.0), Affine3A::from_translation(Vec3::Z * 4.0)];
        let mut s = scene(&t);
        let mut accel = Accel::build(&s, &settings);
        // Nothing reshaped, nothing moved: nothing done.
        let u = accel.follow_scene(&s, &[], BlasRebuilds::Inline);
        assert_eq!(u, SceneUpdate { refit_time: u.refit_time, rebuild_time: u.rebuild_time, ..Default::default() });
        // The ball stretched a little: a refit, its two instances' bounds follow.
        for p in &mut s.meshes[0].positions {
            p.y *= 1.1;
        }
        let u = accel.follow_scene(&s, &[0], BlasRebuilds::Inline);
        assert_eq!((u.refitted.clone(), u.rebuilt.clone(), u.moved.clone()), (vec![0], vec![], vec![]));
        assert!(u.tlas.is_some());
        assert_eq!(accel.blases[0].triangles[0], s.meshes[0].triangle(accel.blases[0].primitive_ids[0] as usize));
        assert!(accel.instances[2].world_bounds.max.y >= 1.1 * 0.999);
        // Every vertex thrown up to 2 radii away: the refitted tree is due for
        // a rebuild; deferred, that is reported, inline it is done.
        assert!(accel.blases[0].left_out.is_empty());
        let mut s2 = s.clone();
        for (i, p) in s2.meshes[0].positions.iter_mut().enumerate() {
            let h = |k: u32| ((i as u32).wrapping_mul(2654435761).wrapping_add(k * 40503) >> 16) as f32 / 65536.0 - 0.5;
            *p += Vec3::new(h(1), h(2), h(3)) * 4.0;
        }
        let u = accel.follow_scene(&s2, &[0], BlasRebuilds::Deferred);
        assert_eq!((u.refitted.clone(), u.rebuilt.clone(), u.rebuild_due.clone()), (vec![0], vec![], vec![0]));
        assert!(accel.blases[0].rebuild_due(), "degradation {}", accel.blases[0].sah_degradation());
        let u = accel.follow_scene(&s2, &[0], BlasRebuilds::Inline);
        assert_eq!((u.refitted.clone(), u.rebuilt.clone(), u.rebuild_due.clone()), (vec![0], vec![0], vec![]));
        assert!(!accel.blases[0].rebuild_due());
        accel.blases[0].validate(&settings).unwrap();
        // A triangle that degenerates cannot be refitted: rebuilt, whatever the policy.
        let mut s3 = s.clone();
        let [a, b, _] = s3.meshes[0].triangles[5];
        s3.meshes[0].positions[b as usize] = s3.meshes[0].positions[a as usize];
        let u = accel.follow_scene(&s3, &[0], BlasRebuilds::Deferred);
        assert_eq!((u.refitted.clone(), u.rebuilt.clone()), (vec![], vec![0]));
        accel.blases[0].validate(&settings).unwrap();
        assert!(accel.blases[0].primitive_ids.len() < s3.meshes[0].triangles.len(), "the degenerate ones are left out");
        assert!(accel.updates.blas_rebuilds >= 2 && accel.updates.blas_refits >= 2, "{:?}", accel.updates);
    }
}
