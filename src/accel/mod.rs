//! The two-level acceleration structure: a BLAS (BVH in object space) per
//! mesh and a TLAS over the instances that place them, plus the traversal
//! kernels that trace rays through it.

pub mod blas;
pub mod build;
pub mod bvh;
pub mod cluster;
pub mod dynamic;
pub mod ray;
pub mod refit;
pub mod sbvh;
pub mod tlas;
pub mod traverse;
pub mod triangle;
pub mod wide;

use std::time::{Duration, Instant};

use rayon::prelude::*;

pub use blas::Blas;
pub use build::{BuildSettings, Builder, TlasBuilder};
pub use bvh::{BvhStats, Node};
pub use dynamic::{BlasRebuilds, InstanceUpdate, SceneUpdate, UpdateCounters};
pub use ray::{Hit, Ray, RayCost};
pub use refit::{RefitError, TlasUpdate};
pub use tlas::{AccelInstance, Tlas};

use crate::geom::Aabb;
use crate::scene::{Scene, Texture};

/// The acceleration structure of a scene.
pub struct Accel {
    /// One per `Scene::meshes` entry.
    pub blases: Vec<Blas>,
    /// One per `Scene::instances` entry (same index).
    pub instances: Vec<AccelInstance>,
    pub tlas: Tlas,
    /// Set when the scene is one identity instance: traversal skips the TLAS.
    pub lone_instance: Option<u32>,
    /// Largest `AccelInstance::ray_margin` of the instances in the TLAS.
    pub tlas_margin: f32,
    /// Largest `AccelInstance::depth_scale` of the instances in the TLAS.
    pub tlas_depth_scale: f32,
    /// The scene's textures, for the any-hit alpha test (images are shared).
    pub textures: Vec<Texture>,
    /// Wall time of building all BLASes (in parallel).
    pub blas_build_time: Duration,
    /// What the BVHs were built with.
    pub settings: BuildSettings,
    /// What the updates since the build changed (`set_instance_transforms`,
    /// `follow_scene`, `refit_mesh`, `replace_blas`).
    pub updates: UpdateCounters,
}

/// Totals for reports.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AccelStats {
    pub blas_count: usize,
    pub blas_nodes: usize,
    pub blas_leaves: usize,
    pub blas_max_depth: usize,
    /// Triangles in the BLASes, and their references in leaves (more where
    /// the SBVH split triangles: references / triangles is the duplication).
    pub blas_triangles: usize,
    pub blas_references: usize,
    /// Triangle-weighted mean of the BLAS SAH costs.
    pub blas_sah_cost: f32,
    pub blas_build_time: Duration,
    /// The BLASes' 8-wide nodes, and the thread time their collapses took
    /// (summed over the trees, which are built in parallel).
    pub blas_wide_nodes: usize,
    pub blas_collapse_time: Duration,
    pub tlas: BvhStats,
    pub instances_in_tlas: usize,
    pub skips_tlas: bool,
    pub memory_bytes: usize,
    pub updates: UpdateCounters,
}

impl Accel {
    /// Builds every BLAS (in parallel across meshes and inside large ones)
    /// and the TLAS. Instances with singular transforms or empty meshes are
    /// left out of the TLAS (the importer warns about the former).
    pub fn build(scene: &Scene, settings: &BuildSettings) -> Accel {
        let start = Instant::now();
        let blases: Vec<Blas> = scene.meshes.par_iter().map(|m| Blas::build(m, &scene.materials, settings)).collect();
        let blas_build_time = start.elapsed();
        let instances = scene
            .instances
            .iter()
            .map(|inst| AccelInstance::new(inst.mesh, inst.transform, blases[inst.mesh as usize].bounds()))
            .collect();
        let mut accel = Accel {
            blases,
            instances,
            tlas: Tlas::build(&[], &[], settings),
            lone_instance: None,
            tlas_margin: 0.0,
            tlas_depth_scale: 0.0,
            textures: scene.textures.clone(),
            blas_build_time,
            settings: *settings,
            updates: UpdateCounters::default(),
        };
        accel.build_top_level();
        accel
    }

    /// Builds the TLAS over the instances that can be hit (a mesh with
    /// triangles, an invertible transform, non-empty world bounds) and what
    /// traversal derives from it: the lone-identity-instance shortcut and
    /// the largest ray margin and depth scale.
    fn build_top_level(&mut self) {
        self.tlas = Tlas::build(&self.instances, &self.traced_instances(), &self.settings);
        self.set_tlas_constants();
    }

    /// The instances a ray can hit, in index order: an invertible transform,
    /// a mesh with a triangle, non-empty world bounds. The TLAS holds these.
    pub fn traced_instances(&self) -> Vec<u32> {
        traced(&self.blases, &self.instances)
    }

    /// Derives what traversal caches of the TLAS's instances: the lone
    /// identity instance that skips the TLAS, the largest ray margin and
    /// depth scale (see `cull_allowance`). Call after instances changed.
    pub fn set_tlas_constants(&mut self) {
        let ids = &self.tlas.instance_ids;
        self.lone_instance = match ids.as_slice() {
            [only] if self.instances[*only as usize].identity => Some(*only),
            _ => None,
        };
        self.tlas_margin = ids.iter().map(|&i| self.instances[i as usize].ray_margin).fold(0.0, f32::max);
        self.tlas_depth_scale = ids.iter().map(|&i| self.instances[i as usize].depth_scale).fold(0.0, f32::max);
    }

    /// The culling allowances for `ray`, which every traversal mode applies
    /// at both levels so that it culls only what the brute force would never
    /// return: (growth of every TLAS box, see `tlas::grown`: the part of the
    /// instance transform error that scales with the ray origin, see
    /// `tlas::transform_error`; slack added to every cull distance and
    /// taken off tmin in box tests: the t error of any triangle in the
    /// scene).
    ///
    /// The t of `triangle::intersect` is a weighted mean of the vertex depths
    /// `sz * (v - o)[kz]`, so its error is at most `T_ERROR` times the deepest
    /// vertex (`far / max|d|` in world space, times `depth_scale` for an
    /// instance's object space). Below the normal range relative bounds do
    /// not hold: every operation there rounds to a multiple of 2^-149, so an
    /// absolute `MIN_POSITIVE * (1 + far)` (2^23 times that per unit of
    /// depth) is added; it is ~1e-35 for ordinary scenes.
    #[inline]
    pub fn cull_allowance(&self, ray: &Ray) -> (f32, f32) {
        let grow = self.tlas_margin * ray.origin.abs().max_element();
        let grow = if grow.is_nan() { f32::INFINITY } else { grow };
        let b = self.bounds();
        let far = (b.min - ray.origin).abs().max((b.max - ray.origin).abs()).max_element() + grow;
        let depth_scale = self.tlas_depth_scale.max(1.0);
        let slack =
            triangle::T_ERROR * depth_scale * far / ray.dir.abs().max_element() + f32::MIN_POSITIVE * (1.0 + far);
        // NaN (0 * inf) or overflow: no culling at all rather than all of it.
        (grow, if slack.is_nan() { f32::INFINITY } else { slack })
    }

    pub fn stats(&self) -> AccelStats {
        let tris: usize = self.blases.iter().map(|b| b.stats.primitives).sum();
        let weighted: f64 = self.blases.iter().map(|b| b.stats.sah_cost as f64 * b.stats.primitives as f64).sum();
        AccelStats {
            blas_count: self.blases.len(),
            blas_nodes: self.blases.iter().map(|b| b.stats.nodes).sum(),
            blas_leaves: self.blases.iter().map(|b| b.stats.leaves).sum(),
            blas_max_depth: self.blases.iter().map(|b| b.stats.depth).max().unwrap_or(0),
            blas_triangles: tris,
            blas_references: self.blases.iter().map(|b| b.stats.references).sum(),
            blas_sah_cost: if tris == 0 { 0.0 } else { (weighted / tris as f64) as f32 },
            blas_build_time: self.blas_build_time,
            blas_wide_nodes: self.blases.iter().map(|b| b.wide.nodes.len()).sum(),
            blas_collapse_time: self.blases.iter().map(|b| b.stats.collapse_time).sum(),
            tlas: self.tlas.stats.clone(),
            instances_in_tlas: self.tlas.instance_ids.len(),
            skips_tlas: self.lone_instance.is_some(),
            memory_bytes: self.blases.iter().map(Blas::memory_bytes).sum::<usize>()
                + self.tlas.nodes.len() * std::mem::size_of::<Node>()
                + self.tlas.wide.memory_bytes()
                + self.instances.len() * std::mem::size_of::<AccelInstance>(),
            updates: self.updates,
        }
    }

    /// Whether any instanced mesh needs the any-hit alpha test.
    pub fn has_alpha_test(&self) -> bool {
        self.tlas.instance_ids.iter().any(|&i| self.blases[self.instances[i as usize].blas as usize].has_alpha_test())
    }

    /// World bounds of everything traced.
    pub fn bounds(&self) -> Aabb {
        self.tlas.nodes.first().map_or(Aabb::EMPTY, Node::bounds)
    }
}

fn traced(blases: &[Blas], instances: &[AccelInstance]) -> Vec<u32> {
    (0..instances.len() as u32)
        .filter(|&i| {
            let a = &instances[i as usize];
            !blases[a.blas as usize].nodes.is_empty()
                && AccelInstance::is_invertible(&a.object_to_world)
                && !a.world_bounds.is_empty()
        })
        .collect()
}
