//! Moving instances (lecture slides 46–47): a rigidly moving instance keeps
//! its BLAS (rays are transformed into object space); only its
//! [`AccelInstance`] (inverse, world bounds, ray margin, depth scale) is
//! recomputed, and the TLAS is rebuilt over the new world bounds with the
//! same builder as at load, with the scene-wide margins and the
//! lone-identity-instance shortcut (an identity instance that starts to
//! move loses it). A frame in which nothing moved rebuilds nothing.
//!
//! The result is the structure `Accel::build` makes for the moved scene,
//! node for node (tested), so every traversal mode's answers are those of
//! a fresh build.

use std::time::{Duration, Instant};

use glam::Affine3A;
use rayon::prelude::*;
use serde::Serialize;

use super::{Accel, AccelInstance};

/// What one [`Accel::set_instance_transforms`] changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct InstanceUpdate {
    /// Indices of the instances whose transform changed, ascending.
    pub moved: Vec<u32>,
    pub tlas_rebuilt: bool,
    /// Wall time of the update (instances and TLAS).
    pub time: Duration,
}

/// Running totals since the build, so reports can show that a still scene
/// rebuilds nothing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct UpdateCounters {
    /// Calls of `set_instance_transforms`.
    pub updates: u64,
    /// Instances recomputed, summed over the updates.
    pub instances_moved: u64,
    pub tlas_rebuilds: u64,
}

/// Moved instances recomputed on one thread below this count.
const PARALLEL_INSTANCES: usize = 1024;

impl Accel {
    /// Gives every instance (one transform per `instances` entry, object to
    /// world) its transform for this frame. Instances whose transform is
    /// unchanged (bit for bit) are left alone; if none moved, nothing is
    /// rebuilt. BLASes are never touched.
    ///
    /// Panics if `transforms` does not have one entry per instance.
    pub fn set_instance_transforms(&mut self, transforms: &[Affine3A]) -> InstanceUpdate {
        assert_eq!(transforms.len(), self.instances.len(), "one transform per instance");
        let start = Instant::now();
        let bits = |m: &Affine3A| m.to_cols_array().map(f32::to_bits);
        let moved: Vec<u32> = (0..transforms.len() as u32)
            .filter(|&i| bits(&self.instances[i as usize].object_to_world) != bits(&transforms[i as usize]))
            .collect();
        self.updates.updates += 1;
        if moved.is_empty() {
            return InstanceUpdate { moved, tlas_rebuilt: false, time: start.elapsed() };
        }
        let blases = &self.blases;
        let fresh = |&i: &u32| {
            let blas = self.instances[i as usize].blas;
            AccelInstance::new(blas, transforms[i as usize], blases[blas as usize].bounds())
        };
        let recomputed: Vec<AccelInstance> = if moved.len() >= PARALLEL_INSTANCES {
            moved.par_iter().map(fresh).collect()
        } else {
            moved.iter().map(fresh).collect()
        };
        for (&i, a) in moved.iter().zip(recomputed) {
            self.instances[i as usize] = a;
        }
        self.build_top_level();
        self.updates.instances_moved += moved.len() as u64;
        self.updates.tlas_rebuilds += 1;
        InstanceUpdate { moved, tlas_rebuilt: true, time: start.elapsed() }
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
        assert!(u.tlas_rebuilt);
        assert_same_top_level(&accel, &Accel::build(&scene(&moved), &settings));
        assert_eq!(accel.tlas.instance_ids.len(), 5);
        assert_eq!(accel.blases.iter().map(|b| b.nodes.len()).collect::<Vec<_>>(), blas_nodes);
        // Back again: the singular instance returns.
        accel.set_instance_transforms(&start);
        assert_same_top_level(&accel, &Accel::build(&scene(&start), &settings));
        assert_eq!(accel.updates, UpdateCounters { updates: 2, instances_moved: 4, tlas_rebuilds: 2 });
    }

    #[test]
    fn a_still_scene_rebuilds_nothing() {
        let t = [Affine3A::IDENTITY, Affine3A::from_translation(Vec3::X * 4.0)];
        let mut accel = Accel::build(&scene(&t), &BuildSettings::default());
        let built = accel.tlas.stats.build_time;
        for _ in 0..3 {
            let u = accel.set_instance_transforms(&t);
            assert!(u.moved.is_empty() && !u.tlas_rebuilt);
        }
        assert_eq!(accel.updates, UpdateCounters { updates: 3, instances_moved: 0, tlas_rebuilds: 0 });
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
}
