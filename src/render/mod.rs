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

use std::time::{Duration, Instant};

use crate::accel::{Accel, BuildSettings};
use crate::scene::Scene;

pub use cone::Cone;
pub use frame::Frame;
pub use plan::RenderPlan;
pub use samples::render_samples;
pub use settings::{DebugView, Mode, Modes, RayKind, RayOrder, RenderSettings, SpawnOffset};
pub use stats::{Breakdown, RenderStats};
pub use tiles::{render, render_cancellable, render_with, RayQueries};

/// A scene ready to render: the scene and its two-level BVH.
pub struct World {
    pub scene: Scene,
    pub accel: Accel,
    /// Wall time of `Accel::build` (all BLASes and the TLAS).
    pub build_time: Duration,
    /// Per-instance terms of the spawn-offset error bound (shade::position_error).
    pub instance_errors: Vec<shade::InstanceError>,
}

impl World {
    /// Builds the acceleration structure for `scene` on the current rayon pool.
    pub fn new(scene: Scene, build: &BuildSettings) -> World {
        let start = Instant::now();
        let accel = Accel::build(&scene, build);
        let build_time = start.elapsed();
        let instance_errors = accel.instances.iter().map(shade::InstanceError::new).collect();
        World { scene, accel, build_time, instance_errors }
    }
}
