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

use crate::accel::{Accel, Blas, BlasRebuilds, BuildSettings, RefitError, TlasUpdate};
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
    /// How a deformed mesh's BLAS that is due for a rebuild is rebuilt: in
    /// the update (the default), or by the owner in its background
    /// (`FrameUpdate::rebuild_due`, then [`World::install_blas`]).
    pub blas_rebuilds: BlasRebuilds,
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
        World {
            scene,
            accel,
            build_time,
            instance_errors,
            blas_rebuilds: BlasRebuilds::Inline,
            exact_geometry: OnceLock::new(),
        }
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
    /// `Scene::set_time`): the scene moves and deforms, then the
    /// acceleration structure follows ([`World::follow_scene`]).
    pub fn set_time(&mut self, clip: usize, t: f32) -> FrameUpdate {
        let start = Instant::now();
        let reshaped = self.scene.set_time(clip, t);
        let update = start.elapsed();
        FrameUpdate { update, ..self.follow_scene(&reshaped) }
    }

    /// Brings the acceleration structure (and the per-instance error terms)
    /// to the scene's instance transforms after they changed.
    pub fn follow_instances(&mut self) -> FrameUpdate {
        self.follow_scene(&[])
    }

    /// Brings the acceleration structure (and the per-instance error terms)
    /// to the scene after instance transforms changed or the vertices of
    /// the `reshaped` meshes moved (`Accel::follow_scene`: BLAS refits,
    /// rebuilds by `blas_rebuilds`, one TLAS update; nothing if nothing
    /// changed).
    pub fn follow_scene(&mut self, reshaped: &[u32]) -> FrameUpdate {
        let u = self.accel.follow_scene(&self.scene, reshaped, self.blas_rebuilds);
        for &i in &u.moved {
            self.instance_errors[i as usize] = shade::InstanceError::new(&self.accel.instances[i as usize]);
        }
        // Exact mode's f64 copy follows the meshes and instances too.
        if let Some(g) = self.exact_geometry.get_mut() {
            if !reshaped.is_empty() {
                g.reshape_meshes(&self.scene, reshaped);
            }
            if !u.moved.is_empty() || !reshaped.is_empty() {
                g.place_instances(&self.scene);
            }
        }
        FrameUpdate {
            update: Duration::ZERO,
            refit: u.refit_time,
            rebuild: u.rebuild_time,
            moved: u.moved.len(),
            reshaped: reshaped.len(),
            blas_refits: u.refitted.len(),
            blas_rebuilds: u.rebuilt.len(),
            rebuild_due: u.rebuild_due,
            tlas_rebuilt: u.tlas == Some(TlasUpdate::Rebuilt),
            tlas_refitted: u.tlas == Some(TlasUpdate::Refitted),
        }
    }

    /// Installs a BLAS for mesh `mesh` that the owner rebuilt in its
    /// background (after `FrameUpdate::rebuild_due`) over the mesh's
    /// vertices of an earlier frame: it is refitted to the current vertices
    /// (rebuilt here if that is refused), then replaces the mesh's BLAS and
    /// the TLAS follows (`Accel::replace_blas`).
    pub fn install_blas(&mut self, mesh: u32, mut blas: Blas) -> Result<TlasUpdate, RefitError> {
        let meshes = self.scene.meshes.len();
        let m = self.scene.meshes.get(mesh as usize).ok_or(RefitError::NoMesh { mesh: mesh as usize, meshes })?;
        if blas.refit(&m.positions).is_err() {
            blas = Blas::build(m, &self.scene.materials, &self.accel.settings);
        }
        self.accel.replace_blas(mesh as usize, blas)
    }
}

/// What posing a world at a time cost and changed ([`World::set_time`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameUpdate {
    /// The scene side: animation and node hierarchy to instance
    /// transforms, cameras and lights, and skinned or morphed vertices.
    pub update: Duration,
    /// BLAS refits of the deformed meshes.
    pub refit: Duration,
    /// The rest of the acceleration structure: BLAS rebuilds, moved
    /// instances and the TLAS refit or rebuild.
    pub rebuild: Duration,
    /// Instances whose transform changed.
    pub moved: usize,
    /// Meshes whose vertices moved.
    pub reshaped: usize,
    /// BLASes refitted, and rebuilt in the update.
    pub blas_refits: usize,
    pub blas_rebuilds: usize,
    /// Meshes whose refitted BLAS is due for a rebuild the owner makes
    /// (`BlasRebuilds::Deferred`).
    pub rebuild_due: Vec<u32>,
    pub tlas_rebuilt: bool,
    pub tlas_refitted: bool,
}

impl FrameUpdate {
    /// "N instances moved, TLAS rebuilt, M meshes deformed (R BLAS refits,
    /// B rebuilds), update X ms, refit Y ms, rebuild Z ms", for logs.
    pub fn summary(&self) -> String {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        format!(
            "{} instances moved, TLAS {}, {} meshes deformed ({} BLAS refits, {} rebuilds{}), update {:.3} ms, refit {:.3} ms, rebuild {:.3} ms",
            self.moved,
            match (self.tlas_rebuilt, self.tlas_refitted) {
                (true, _) => "rebuilt",
                (_, true) => "refitted",
                _ => "kept",
            },
            self.reshaped,
            self.blas_refits,
            self.blas_rebuilds,
            if self.rebuild_due.is_empty() { String::new() } else { format!(", {} due", self.rebuild_due.len()) },
            ms(self.update),
            ms(self.refit),
            ms(self.rebuild)
        )
    }
}
