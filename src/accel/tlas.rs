//! Top-level acceleration structure: a BVH over instance world bounds.
//!
//! Built bottom-up by agglomerative clustering (`cluster`), or top-down
//! with the BLAS's binned SAH builder (`BuildSettings::tlas_builder`); the
//! node layout is shared, so the rest of the TLAS is the same for both.

use std::time::Instant;

use glam::{Affine3A, DMat3, DVec3, Vec3};

use super::build::{build, BuildSettings, TlasBuilder};
use super::bvh::{sah_cost, shape, validate, validate_stats, BvhStats, Node};
use super::cluster;
use super::ray::Ray;
use super::triangle::RayPre;
use super::wide::Bvh8;
use crate::geom::numerics::gamma64;
use crate::geom::Aabb;
use crate::reference::ObjectMap;

/// An instance as the traversal sees it.
#[derive(Clone, Debug)]
pub struct AccelInstance {
    pub blas: u32,
    pub object_to_world: Affine3A,
    pub world_to_object: Affine3A,
    /// The transform is exactly the identity: rays are used as they are.
    pub identity: bool,
    /// The transform is a translation (the inverse's linear part exactly
    /// the identity; all of Sponza's 170 instances are): a ray keeps its
    /// direction in object space, and with it the direction's constants
    /// (`object_pre`).
    pub translation: bool,
    /// The object bounds in world space, grown by what rounding can move
    /// the instance by as the traversal sees it (see `transform_error`), so
    /// the world-space TLAS test never culls a hit found in object space.
    pub world_bounds: Aabb,
    /// Growth of TLAS boxes per unit of the ray origin's magnitude
    /// (`Accel::cull_allowance`); 0 for the identity.
    pub ray_margin: f32,
    /// `|M|inf * |M^-1|inf` (1 for the identity): bounds how much deeper an
    /// object-space vertex can be, in t, than its world-space distance.
    pub depth_scale: f32,
    /// `|M^-1|inf` and the largest magnitude of M^-1's translation: what
    /// an object-space ray origin's error scales with (`EdgeError::object`).
    pub inverse_norm: f32,
    pub inverse_shift: f32,
    /// How the f64 reference maps world rays into this instance's object
    /// space (None: it leaves the instance out). Exact mode settles its
    /// doubtful triangle tests through it (`exact::Space`); made here once,
    /// not at every instance visit.
    pub exact_map: Option<ObjectMap>,
}

impl AccelInstance {
    pub fn new(blas: u32, object_to_world: Affine3A, object_bounds: Aabb) -> AccelInstance {
        let world_to_object = object_to_world.inverse();
        let identity = object_to_world == Affine3A::IDENTITY;
        let translation = world_to_object.matrix3 == glam::Mat3A::IDENTITY;
        let exact = object_bounds.transformed(&object_to_world);
        let (world_bounds, ray_margin) = if identity || exact.is_empty() {
            (exact, 0.0)
        } else {
            transform_error(&object_to_world, &world_to_object, &object_bounds, &exact)
        };
        let norm = |m: &glam::Mat3A| (0..3).map(|i| m.row(i).abs().element_sum()).fold(0.0, f32::max);
        let inverse_norm = norm(&world_to_object.matrix3);
        let inverse_shift = Vec3::from(world_to_object.translation).abs().max_element();
        let depth_scale = if identity { 1.0 } else { norm(&object_to_world.matrix3) * inverse_norm * 1.0001 };
        AccelInstance {
            blas,
            object_to_world,
            world_to_object,
            identity,
            translation,
            world_bounds,
            ray_margin,
            depth_scale,
            inverse_norm,
            inverse_shift,
            exact_map: ObjectMap::new(&object_to_world),
        }
    }

    /// Whether the transform can be inverted (a usable instance).
    pub fn is_invertible(object_to_world: &Affine3A) -> bool {
        crate::scene::Instance::places_anything(object_to_world)
    }

    /// The ray in object space (lecture slide 50). The direction is not
    /// renormalised, so t means the same in both spaces.
    #[inline]
    pub fn to_object(&self, ray: &Ray) -> Ray {
        if self.identity {
            return *ray;
        }
        Ray {
            origin: self.world_to_object.transform_point3(ray.origin),
            dir: self.world_to_object.transform_vector3(ray.dir),
            tmin: ray.tmin,
            tmax: ray.tmax,
        }
    }

    /// `RayPre::new(&self.to_object(ray))`, given `world = RayPre::new(ray)`.
    /// A translation maps a direction with no zero component (`!robust`:
    /// every reciprocal finite) to itself bit for bit (`x * 1 + y * 0 +
    /// z * 0 = x` for `x != 0`, as `transform_vector3` computes it), so every
    /// constant of the direction (reciprocal, shear, dominant axis) is
    /// `world`'s and only the origin is mapped. `edge` is `world`'s for the
    /// identity and the translation (exact mode sets its own).
    #[inline(always)]
    pub fn object_pre(&self, ray: &Ray, world: &RayPre) -> RayPre {
        if self.identity {
            *world
        } else if self.translation && !world.robust {
            RayPre { origin: self.world_to_object.transform_point3(ray.origin), ..*world }
        } else {
            RayPre::new(&self.to_object(ray))
        }
    }

    /// An object-space normal to world space (inverse transpose), unit length.
    #[inline]
    pub fn normal_to_world(&self, n: Vec3) -> Vec3 {
        self.world_to_object.matrix3.transpose().mul_vec3a(n.into()).normalize_or_zero().into()
    }
}

/// How far rounding can move an instance between the world-space TLAS test
/// and the object-space triangle test, as (grown world bounds, growth per
/// unit of ray origin magnitude).
///
/// The traversal hits an instance with the rounded object-space ray
/// `o' = W o + w (+ dO)`, `d' = W d (+ dD)` (`to_object`; `|dO| <= g4 (|W||o| + |w|)`,
/// `|dD| <= g3 |W||d|`, g = gamma), where `W, w` is the rounded inverse of
/// `M, T`. Mapped back exactly, that ray's point at t is the world ray's
/// point moved by `e(t) = R o + r + t R d + M (dO + t dD)` with the residuals
/// `R = M W - I`, `r = M w + T` (computed exactly in f64 from the stored
/// floats). With `|t d| <= |p| + |o|` for the world point p in the box:
/// `|e| <= (|R| + g3 K) |p| + |r| + g4 |M||w| + (2|R| + 2 g4 K) |o|`, `K = |M||W|`.
/// The `|p|` and constant terms (plus the rounding of `Aabb::transformed`)
/// grow the world bounds here; the `|o|` term depends on the ray and is
/// applied per ray to every TLAS box. Both are doubled for second-order
/// terms. Without this a hit exactly at tmax (or a near tie between
/// instances) could be culled by a TLAS box that rounding left a few ulps
/// short (found by tests/oracle.rs on SimpleInstancing and Sponza).
fn transform_error(m: &Affine3A, w: &Affine3A, object: &Aabb, world: &Aabb) -> (Aabb, f32) {
    let g = gamma64;
    let (mm, wm) = (m.matrix3.as_dmat3(), w.matrix3.as_dmat3());
    let (t, wt) = (DVec3::from(Vec3::from(m.translation)), DVec3::from(Vec3::from(w.translation)));
    let residual = (mm * wm - DMat3::IDENTITY).abs();
    let r = (mm * wt + t).abs();
    let (ma, wa) = (mm.abs(), wm.abs());
    let k = ma * wa;
    let big = |b: &Aabb| b.min.as_dvec3().abs().max(b.max.as_dvec3().abs());
    let (p, c) = (big(world), big(object));
    let grow = 2.0 * ((residual + k * g(3.0)) * p + r + ma * wt.abs() * g(4.0) + (ma * c + t.abs()) * g(4.0));
    // Two more ulps of each coordinate so the f32 rounding below stays outside.
    let (lo, hi) = (world.min.as_dvec3(), world.max.as_dvec3());
    let lo = lo - grow - lo.abs() * f64::from(f32::EPSILON) * 2.0;
    let hi = hi + grow + hi.abs() * f64::from(f32::EPSILON) * 2.0;
    let per_origin = 2.0 * (residual * 2.0 + k * (2.0 * g(4.0))) * DVec3::ONE;
    // Extreme (but invertible) matrices can overflow the bound: then the
    // instance may be anywhere, rather than nowhere (a NaN box culls all).
    let lo = DVec3::select(lo.cmpeq(lo), lo, DVec3::NEG_INFINITY);
    let hi = DVec3::select(hi.cmpeq(hi), hi, DVec3::INFINITY);
    let margin = per_origin.max_element() as f32;
    (Aabb { min: lo.as_vec3(), max: hi.as_vec3() }, if margin.is_nan() { f32::INFINITY } else { margin })
}

/// `node`'s box grown by `by` on every side (for the per-ray TLAS growth).
#[inline(always)]
pub fn grown(node: &Node, by: f32) -> Node {
    let g = Vec3::splat(by);
    Node { min: (Vec3::from(node.min) - g).into(), max: (Vec3::from(node.max) + g).into(), ..*node }
}

/// The TLAS: nodes whose leaves index `instance_ids`.
#[derive(Clone, Debug)]
pub struct Tlas {
    /// The binary tree (the packet kernels walk it).
    pub nodes: Vec<Node>,
    /// The same tree collapsed to 8-wide nodes (single-ray traversal).
    pub wide: Bvh8,
    /// Instance index (into `Accel::instances`) per leaf slot.
    pub instance_ids: Vec<u32>,
    pub stats: BvhStats,
}

impl Tlas {
    /// Builds over the given instances (ids into `instances`).
    pub fn build(instances: &[AccelInstance], ids: &[u32], settings: &BuildSettings) -> Tlas {
        let start = Instant::now();
        let bounds: Vec<Aabb> = ids.iter().map(|&i| instances[i as usize].world_bounds).collect();
        // Instances are few and large: one per leaf keeps traversal simple.
        let settings = BuildSettings { max_leaf_size: 1, ..*settings };
        let clustered = match settings.tlas_builder {
            TlasBuilder::Cluster => cluster::build(&bounds),
            TlasBuilder::Binned => None,
        };
        let built = clustered.unwrap_or_else(|| build(&bounds, &settings));
        let (depth, leaves) = shape(&built.nodes);
        let sah = sah_cost(&built.nodes, settings.costs);
        let collapse_start = Instant::now();
        let wide = Bvh8::collapse(&built.nodes);
        let collapse_time = collapse_start.elapsed();
        let stats = BvhStats {
            nodes: built.nodes.len(),
            leaves,
            depth,
            primitives: ids.len(),
            references: ids.len(),
            sah_cost: sah,
            sah_cost_at_build: sah,
            costs: settings.costs,
            build_time: start.elapsed(),
            collapse_time,
        };
        let instance_ids = built.order.iter().map(|&o| ids[o as usize]).collect();
        Tlas { nodes: built.nodes, wide, instance_ids, stats }
    }

    /// Checks the tree over its instances' grown world bounds (one instance
    /// per leaf), its collapsed wide form and the reported statistics.
    pub fn validate(&self, instances: &[AccelInstance], settings: &BuildSettings) -> Result<(), String> {
        let n = self.instance_ids.len();
        if let Some(&i) = self.instance_ids.iter().find(|&&i| i as usize >= instances.len()) {
            return Err(format!("instance id {i} out of {}", instances.len()));
        }
        validate(&self.nodes, n, 1, |k| instances[self.instance_ids[k] as usize].world_bounds)?;
        self.wide.validate(n).and_then(|()| self.wide.matches(&self.nodes)).map_err(|e| format!("wide tree: {e}"))?;
        validate_stats(&self.nodes, &self.stats, settings.costs)
    }
}
