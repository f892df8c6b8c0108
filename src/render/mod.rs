//! The Whitted-style tile renderer.
//!
//! [`World`] pairs a [`Scene`] with its acceleration structure; [`render`]
//! traces one frame of it on the current rayon pool: the image is cut into
//! tiles, each tile traces its primary rays as one batch, shades them, and
//! traces the shadow and secondary rays they spawn generation by generation,
//! each batch with the traversal mode chosen for its ray kind.

pub mod cone;
pub mod frame;
pub mod plan;
pub mod samples;
pub mod settings;
pub mod shade;
pub mod stats;
pub mod tile_cull;
pub mod tiles;

use std::sync::OnceLock;
use std::time::{Duration, Instant};

use glam::Affine3A;

use crate::accel::{Accel, BuildSettings};
use crate::exact::Exact;
use crate::reference::Geometry;
use crate::scene::Scene;

pub use cone::Cone;
pub use frame::Frame;
pub use plan::RenderPlan;
pub use samples::render_samples;
pub use settings::{DebugView, Mode, Modes, RayKind, RayOrder, RenderSettings, SpawnOffset};
pub use stats::{Breakdown, RenderStats};
pub use tiles::{render, render_cancellable, render_with, with_queries, RayQueries};

/// A scene ready to render: the scene and its two-level BVH.
pub struct World {
    pub scene: Scene,
    pub accel: Accel,
    /// Wall time of `Accel::build` (all BLASes and the TLAS).
    pub build_time: Duration,
    /// Per-instance terms of the spawn-offset error bound (shade::position_error).
    pub instance_errors: Vec<shade::InstanceError>,
    /// Exact mode's f64 copy of the scene, built on first use (`World::exact`).
    exact_geometry: OnceLock<Geometry>,
}

impl World {
    /// Builds the acceleration structure for `scene` on the current rayon pool.
    pub fn new(scene: Scene, build: &BuildSettings) -> World {
        let start = Instant::now();
        let accel = Accel::build(&scene, build);
        let build_time = start.elapsed();
        let instance_errors = accel.instances.iter().map(shade::InstanceError::new).collect();
        World { scene, accel, build_time, instance_errors, exact_geometry: OnceLock::new() }
    }

    /// Exact-mode ray queries on this world; the first call builds the f64
    /// reference geometry (seconds on large scenes), later ones reuse it.
    pub fn exact(&self) -> Exact<'_> {
        Exact::with_geometry(self, self.exact_geometry.get_or_init(|| Geometry::new(&self.scene)))
    }

    /// Whether `exact` is ready without building anything.
    pub fn exact_ready(&self) -> bool {
        self.exact_geometry.get().is_some()
    }

    /// Poses the world at time `t` (seconds) of animation `clip` (see
    /// `Scene::set_time`): the scene moves, then the acceleration structure
    /// follows ([`World::follow_instances`]).
    pub fn set_time(&mut self, clip: usize, t: f32) -> FrameUpdate {
        let start = Instant::now();
        self.scene.set_time(clip, t);
        let update = start.elapsed();
        FrameUpdate { update, ..self.follow_instances() }
    }

    /// Brings the acceleration structure (and the per-instance error terms)
    /// to the scene's instance transforms after they changed
    /// (`Accel::set_instance_transforms`: nothing is rebuilt if none did).
    pub fn follow_instances(&mut self) -> FrameUpdate {
        let start = Instant::now();
        let transforms: Vec<Affine3A> = self.scene.instances.iter().map(|i| i.transform).collect();
        let u = self.accel.set_instance_transforms(&transforms);
        for &i in &u.moved {
            self.instance_errors[i as usize] = shade::InstanceError::new(&self.accel.instances[i as usize]);
        }
        // Exact mode's f64 copy follows the instances too.
        if let (false, Some(g)) = (u.moved.is_empty(), self.exact_geometry.get_mut()) {
            g.place_instances(&self.scene);
        }
        FrameUpdate {
            update: Duration::ZERO,
            rebuild: start.elapsed(),
            moved: u.moved.len(),
            tlas_rebuilt: u.tlas_rebuilt,
        }
    }
}

/// What posing a world at a time cost and changed ([`World::set_time`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameUpdate {
    /// The scene side: animation and node hierarchy to instance
    /// transforms, cameras and lights.
    pub update: Duration,
    /// The acceleration structure: moved instances and the TLAS rebuild.
    pub rebuild: Duration,
    /// Instances whose transform changed.
    pub moved: usize,
    pub tlas_rebuilt: bool,
}
