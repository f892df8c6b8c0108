//! Watertight ray/triangle intersection (Woop, Benthin, Wald 2013,
//! "Watertight Ray/Triangle Intersection", JCGT 2(1)).
//!
//! The ray is sheared so that it runs along +z; the triangle is projected
//! into that frame and the 2D edge functions U, V, W decide the hit. A hit
//! on a shared edge is found by both triangles: no ray slips between them.
//! When an edge function is exactly zero it is recomputed in f64, as the
//! paper prescribes, so the sign is exact.

use glam::Vec3;

use super::ray::Ray;
use super::tlas::AccelInstance;
use crate::geom::numerics::gamma;
use crate::simd::Simd;

/// Per-ray constants of the watertight test (and the slab test).
#[derive(Clone, Copy, Debug)]
pub struct RayPre {
    pub origin: Vec3,
    pub dir: Vec3,
    /// 1/dir per axis (+-inf for a zero component, matching its sign).
    pub inv_dir: Vec3,
    pub tmin: f32,
    pub tmax: f32,
    /// Dominant axis of dir, and the two others (swapped to keep winding).
    pub kx: usize,
    pub ky: usize,
    pub kz: usize,
    pub sx: f32,
    pub sy: f32,
    pub sz: f32,
    /// Some `inv_dir` component is not finite (a zero or denormal direction
    /// component): the slab test must then treat `0 * inf = NaN` as "on the
    /// slab plane" (see `traverse::slab`).
    pub robust: bool,
    /// Exact mode: the error model of this ray's edge functions, so the
    /// test can report an answer that rounding could have decided (see
    /// [`EdgeError`]); None (the default) tests as fast as it can.
    pub edge: Option<EdgeError>,
}

impl RayPre {
    /// Precomputes a valid ray (see `Ray::is_valid`).
    #[inline]
    pub fn new(ray: &Ray) -> RayPre {
        let d = ray.dir;
        let a = d.abs();
        let kz = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        let inv_dir = Vec3::ONE / d;
        RayPre {
            origin: ray.origin,
            dir: d,
            inv_dir,
            tmin: ray.tmin,
            tmax: ray.tmax,
            kx,
            ky,
            kz,
            sx: d[kx] / d[kz],
            sy: d[ky] / d[kz],
            sz: 1.0 / d[kz],
            robust: !inv_dir.is_finite(),
            edge: None,
        }
    }
}

/// Exact mode's error model of the watertight test (Woop et al. 2013) on
/// one ray: an edge function of the sheared vertex coordinates (largest
/// magnitude `m`, largest depth along kz `z`) is within
/// `m * (rel * (m + z) + abs)` of its exact value. Each coordinate is off by
/// ~5u (m + z) (the subtraction of the origin, the shear factor and its
/// product) plus the ray's input error, and the two products and their
/// difference add ~6u m^2; `rel` = 64u covers that twice over. An object-space
/// ray carries the f32 instance transform's error too (`EdgeError::object`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeError {
    pub rel: f32,
    pub abs: f32,
}

/// The terms of [`EdgeError::object`] for one (non-identity) instance:
/// `rel`, and `abs` as a function of the world origin's largest magnitude
/// (the packet kernels evaluate it lane by lane with the same operations).
#[derive(Clone, Copy, Debug)]
pub struct ObjectEdgeError {
    pub rel: f32,
    /// `k`: the relative error of the f32 inverse and applying it.
    pub k: f32,
    pub inverse_norm: f32,
    pub inverse_shift: f32,
}

impl ObjectEdgeError {
    pub fn of(inst: &AccelInstance) -> ObjectEdgeError {
        let k = 2.0 * (inst.depth_scale + 3.0) * f32::EPSILON * 0.5;
        ObjectEdgeError {
            rel: EdgeError::WORLD.rel + 8.0 * k,
            k,
            inverse_norm: inst.inverse_norm,
            inverse_shift: inst.inverse_shift,
        }
    }

    /// `abs` for a world origin of largest magnitude `m`.
    #[inline(always)]
    pub fn abs(&self, m: f32) -> f32 {
        16.0 * (self.k * (self.inverse_norm * m + self.inverse_shift))
    }

    /// [`Self::abs`] lane by lane, with the same operations.
    #[inline(always)]
    pub fn abs_lanes<S: Simd>(&self, s: S, m: S::F) -> S::F {
        s.splat(16.0) * (s.splat(self.k) * (s.splat(self.inverse_norm) * m + s.splat(self.inverse_shift)))
    }
}

/// Relative error of t an exact-mode test allows for its own rounding, in
/// units of the deepest vertex depth (twice `T_ERROR`, as the f64 reference).
pub const T_DOUBT: f32 = 2.0 * T_ERROR;

impl EdgeError {
    /// A world-space ray: its coordinates are exact.
    pub const WORLD: EdgeError = EdgeError { rel: 64.0 * f32::EPSILON * 0.5, abs: 0.0 };

    /// The ray of world origin `origin` mapped into `inst`'s object space by
    /// its f32 inverse: the origin is off by ~(kappa + 3)u (|W| |o| + |w|)
    /// (kappa = `depth_scale`, the inverse's own error plus applying it),
    /// the direction by (kappa + 3)u relative; they enter every coordinate
    /// (origin) and the shear (direction, times the depth).
    pub fn object(inst: &AccelInstance, origin: Vec3) -> EdgeError {
        if inst.identity {
            return EdgeError::WORLD;
        }
        let e = ObjectEdgeError::of(inst);
        let abs = e.abs(origin.abs().max_element());
        // An overflowing bound doubts everything rather than nothing.
        if abs.is_finite() {
            EdgeError { rel: e.rel, abs }
        } else {
            EdgeError { rel: f32::INFINITY, abs: f32::INFINITY }
        }
    }

    /// Whether rounding could flip the sign of an edge function: the
    /// smallest |U|, |V|, |W| is within the bound (`m`, `z` as above; NaN
    /// doubts). Returns the bound too.
    #[inline(always)]
    pub fn near_edge(&self, xy: [f32; 6], z: [f32; 3], uvw: [f32; 3]) -> (bool, f32) {
        let m = xy.iter().fold(0f32, |a, &b| a.max(b.abs()));
        let zm = z[0].abs().max(z[1].abs()).max(z[2].abs());
        let bound = m * (self.rel * (m + zm) + self.abs);
        let least = uvw[0].abs().min(uvw[1].abs()).min(uvw[2].abs());
        (!(least > bound), bound)
    }

    /// Whether rounding could move t (of a triangle seen inside its edges,
    /// determinant `det`, sheared vertex depths `zs`) across `tmin` or
    /// `tmax`: t's own rounding (`T_DOUBT` of the deepest vertex), the edge
    /// errors times the depths' spread, and the input error along the ray;
    /// `tmax` (the closest hit so far) gets twice that, for the other hit's error.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn near_interval(&self, bound: f32, det: f32, zs: [f32; 3], sz: f32, t: f32, tmin: f32, tmax: f32) -> bool {
        let depth = zs[0].abs().max(zs[1].abs()).max(zs[2].abs());
        let spread = zs[0].max(zs[1]).max(zs[2]) - zs[0].min(zs[1]).min(zs[2]);
        let err = T_DOUBT * depth + 3.0 * bound / det.abs() * spread + self.abs * sz.abs();
        !((t - tmin).abs() > err) || !((t - tmax).abs() > 2.0 * err)
    }
}

/// Result of a triangle test: distance and the weights of vertices 1 and 2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriHit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
}

/// Edge function, recomputed in f64 when the f32 result is exactly zero.
#[inline(always)]
fn edge(ax: f32, ay: f32, bx: f32, by: f32) -> f32 {
    let e = ax * by - ay * bx;
    if e == 0.0 {
        (ax as f64 * by as f64 - ay as f64 * bx as f64) as f32
    } else {
        e
    }
}

/// Intersects `ray` with triangle (v0, v1, v2); a hit needs `tmin <= t <= tmax`.
/// Both faces are hit. Degenerate (zero-area) triangles never hit.
#[inline(always)]
pub fn intersect(ray: &RayPre, v0: Vec3, v1: Vec3, v2: Vec3, tmax: f32) -> Option<TriHit> {
    woop(ray, v0, v1, v2, tmax, None, &mut false, true)
}

/// [`intersect`], setting `doubt` when the ray's [`EdgeError`] (exact mode)
/// says rounding could have decided the answer: an edge function within
/// its bound of zero, or t within its bound of tmin or tmax. The lanes of
/// `lanes::woop_sheared` perform the same checks.
#[inline(always)]
pub fn intersect_doubting(ray: &RayPre, v0: Vec3, v1: Vec3, v2: Vec3, tmax: f32, doubt: &mut bool) -> Option<TriHit> {
    woop(ray, v0, v1, v2, tmax, ray.edge, doubt, true)
}

/// The values (t, u, v) `intersect` computes for the triangle, whether it
/// hits or not (u or v may be negative, t outside the interval, or not
/// finite for a ray in the triangle's plane): exact mode's f32 answer for
/// a triangle the f64 re-evaluation found.
pub fn plane_hit(ray: &RayPre, v0: Vec3, v1: Vec3, v2: Vec3) -> TriHit {
    let none = TriHit { t: f32::NAN, u: f32::NAN, v: f32::NAN };
    woop(ray, v0, v1, v2, f32::INFINITY, None, &mut false, false).unwrap_or(none)
}

/// The watertight test; `reject`: return None for a miss (else the values
/// of any triangle with a non-zero determinant). `exact`: exact mode's
/// checks (a constant None compiles them away).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn woop(
    ray: &RayPre,
    v0: Vec3,
    v1: Vec3,
    v2: Vec3,
    tmax: f32,
    exact: Option<EdgeError>,
    doubt: &mut bool,
    reject: bool,
) -> Option<TriHit> {
    let (kx, ky, kz) = (ray.kx, ray.ky, ray.kz);
    let a = v0 - ray.origin;
    let b = v1 - ray.origin;
    let c = v2 - ray.origin;
    let ax = a[kx] - ray.sx * a[kz];
    let ay = a[ky] - ray.sy * a[kz];
    let bx = b[kx] - ray.sx * b[kz];
    let by = b[ky] - ray.sy * b[kz];
    let cx = c[kx] - ray.sx * c[kz];
    let cy = c[ky] - ray.sy * c[kz];
    let u = edge(cx, cy, bx, by);
    let v = edge(ax, ay, cx, cy);
    let w = edge(bx, by, ax, ay);
    let near = exact.map(|e| e.near_edge([ax, ay, bx, by, cx, cy], [a[kz], b[kz], c[kz]], [u, v, w]));
    if let Some((true, _)) = near {
        *doubt = true;
    }
    if reject && (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
        return None;
    }
    let det = u + v + w;
    if det == 0.0 {
        return None;
    }
    let az = ray.sz * a[kz];
    let bz = ray.sz * b[kz];
    let cz = ray.sz * c[kz];
    let t_scaled = u * az + v * bz + w * cz;
    let inv_det = 1.0 / det;
    let t = t_scaled * inv_det;
    if let (Some(e), Some((_, bound))) = (exact, near) {
        if e.near_interval(bound, det, [az, bz, cz], ray.sz, t, ray.tmin, tmax) {
            *doubt = true;
        }
    }
    if reject && !(t >= ray.tmin && t <= tmax) {
        return None;
    }
    Some(TriHit { t, u: v * inv_det, v: w * inv_det })
}

/// Relative bound (in units of the vertex depth) on the rounding error of
/// the t that `intersect` returns: 8 * gamma(3). t is a weighted mean of the
/// vertex depths `sz * (v - o)[kz]`, so its error scales with the deepest
/// vertex, not with t (a big triangle hit close to the origin can come out
/// ~1e-6 relative short: tests/oracle.rs found this on the default scene's
/// floor); pbrt-v4's triangle test bounds the same error by ~6 gamma(3) z.
pub const T_ERROR: f32 = 8.0 * gamma(3);

#[cfg(test)]
mod tests {
    use super::*;

    fn pre(o: Vec3, d: Vec3) -> RayPre {
        RayPre::new(&Ray::new(o, d, 0.0, f32::INFINITY))
    }

    const V0: Vec3 = Vec3::new(-1.0, -1.0, 0.0);
    const V1: Vec3 = Vec3::new(1.0, -1.0, 0.0);
    const V2: Vec3 = Vec3::new(0.0, 1.0, 0.0);

    #[test]
    fn hits_front_and_back_with_barycentrics() {
        let h = intersect(&pre(Vec3::new(0.0, 0.0, 2.0), Vec3::NEG_Z), V0, V1, V2, f32::INFINITY).unwrap();
        assert_eq!(h.t, 2.0);
        let p = V0 * (1.0 - h.u - h.v) + V1 * h.u + V2 * h.v;
        assert!(p.length() < 1e-6);
        let back = intersect(&pre(Vec3::new(0.0, 0.0, -3.0), Vec3::Z), V0, V1, V2, f32::INFINITY).unwrap();
        assert_eq!(back.t, 3.0);
    }

    #[test]
    fn respects_interval_and_misses_outside() {
        let r = pre(Vec3::new(0.0, 0.0, 2.0), Vec3::NEG_Z);
        assert!(intersect(&r, V0, V1, V2, 1.999).is_none());
        assert!(intersect(&r, V0, V1, V2, 2.0).is_some());
        assert!(intersect(&pre(Vec3::new(5.0, 0.0, 2.0), Vec3::NEG_Z), V0, V1, V2, 1e30).is_none());
        assert!(intersect(&pre(Vec3::new(0.0, 0.0, 2.0), Vec3::Z), V0, V1, V2, 1e30).is_none());
    }

    #[test]
    fn shared_edge_is_hit_by_both_triangles() {
        // Two triangles sharing the edge x = 0; a ray straight down the edge.
        let a = [Vec3::new(0.0, -1.0, 0.0), Vec3::new(0.0, 1.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
        let b = [Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, -1.0, 0.0), Vec3::new(1.0, 0.0, 0.0)];
        let r = pre(Vec3::new(0.0, 0.3, 1.0), Vec3::NEG_Z);
        assert!(intersect(&r, a[0], a[1], a[2], 1e30).is_some());
        assert!(intersect(&r, b[0], b[1], b[2], 1e30).is_some());
    }

    #[test]
    fn degenerate_triangles_never_hit() {
        let p = Vec3::new(0.0, 0.0, 0.0);
        let r = pre(Vec3::new(0.0, 0.0, 1.0), Vec3::NEG_Z);
        assert!(intersect(&r, p, p, p, 1e30).is_none());
        let line = [Vec3::new(-1.0, 0.0, 0.0), Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0)];
        assert!(intersect(&r, line[0], line[1], line[2], 1e30).is_none());
    }

    #[test]
    fn signed_zero_directions() {
        for d in [Vec3::new(0.0, 0.0, -1.0), Vec3::new(-0.0, -0.0, -1.0), Vec3::new(0.0, -0.0, -1.0)] {
            let h = intersect(&pre(Vec3::new(0.25, -0.25, 4.0), d), V0, V1, V2, f32::INFINITY).unwrap();
            assert_eq!(h.t, 4.0);
        }
    }
}
