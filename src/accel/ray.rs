//! Rays, hits and the per-ray constants every kernel precomputes.

use glam::Vec3;

/// A ray segment: points `origin + t * dir` for t in `[tmin, tmax]`.
/// `dir` need not be unit: t is measured in units of `dir`.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct Ray {
    pub origin: Vec3,
    pub tmin: f32,
    pub dir: Vec3,
    pub tmax: f32,
}

impl Ray {
    pub fn new(origin: Vec3, dir: Vec3, tmin: f32, tmax: f32) -> Ray {
        Ray { origin, tmin, dir, tmax }
    }

    /// A ray any kernel can trace: finite origin, finite non-zero direction,
    /// and a non-NaN interval (tmax may be +inf). Anything else is a miss.
    #[inline]
    pub fn is_valid(&self) -> bool {
        self.origin.is_finite()
            && self.dir.is_finite()
            && self.dir != Vec3::ZERO
            && !self.tmin.is_nan()
            && !self.tmax.is_nan()
            && self.tmin <= self.tmax
    }

    #[inline]
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.dir * t
    }
}

/// The closest hit of a ray. `t = +inf` and ids `u32::MAX` on a miss.
/// (u, v) are the barycentric weights of the triangle's 2nd and 3rd vertex.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f32,
    /// Index into `Scene::instances`.
    pub instance: u32,
    /// Triangle index in the instance's mesh (`Mesh::triangles`).
    pub primitive: u32,
    pub u: f32,
    pub v: f32,
}

impl Default for Hit {
    fn default() -> Self {
        Hit::MISS
    }
}

impl Hit {
    pub const MISS: Hit = Hit { t: f32::INFINITY, instance: u32::MAX, primitive: u32::MAX, u: 0.0, v: 0.0 };

    #[inline]
    pub fn is_hit(&self) -> bool {
        self.instance != u32::MAX
    }

    /// The deterministic tie-break key: among equal t, the smaller
    /// (instance, primitive) wins, in every traversal mode.
    #[inline]
    pub fn key(&self) -> u64 {
        ((self.instance as u64) << 32) | self.primitive as u64
    }

    /// Whether a candidate at `t` with `key` beats this hit.
    #[inline]
    pub fn is_beaten_by(&self, t: f32, key: u64) -> bool {
        t < self.t || (t == self.t && key < self.key())
    }
}

/// Work done for one ray: BVH nodes visited and triangles tested; and,
/// in exact mode (`TraceHint::exact`), whether a triangle test met an
/// answer rounding could have decided (the ray needs the f64 re-evaluation
/// of `crate::exact`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RayCost {
    pub nodes: u32,
    pub triangles: u32,
    pub uncertain: bool,
}

impl std::ops::AddAssign for RayCost {
    fn add_assign(&mut self, o: RayCost) {
        self.nodes += o.nodes;
        self.triangles += o.triangles;
        self.uncertain |= o.uncertain;
    }
}
