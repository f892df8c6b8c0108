//! One ray against up to eight triangles of a leaf at once: the watertight
//! test of `triangle::intersect` (Woop, Benthin, Wald 2013) with the
//! triangles in SIMD lanes, on the structure-of-arrays copy of a BLAS's
//! leaf-order triangles (`TriangleSoa`).
//!
//! Every lane performs exactly the float operations of the scalar test in
//! the same order (no FMA, IEEE division), and edge functions that come out
//! exactly zero are recomputed in f64 as there, so the hits (t, u, v) are
//! bit-identical to `triangle::intersect`'s.

use super::lanes::edges_f64;
use crate::accel::triangle::RayPre;
use crate::accel::wide::TriangleSoa;
use crate::simd::{Float, Mask, Simd};

/// The per-ray constants of the test, splatted: the origin and the shear
/// in the ray's (kx, ky, kz) frame.
#[derive(Clone, Copy)]
pub struct TriRay<S: Simd> {
    o: [S::F; 3],
    sx: S::F,
    sy: S::F,
    sz: S::F,
    tmin: S::F,
    /// Rows of `TriangleSoa::coords` per vertex, in kx, ky, kz order.
    rows: [[usize; 3]; 3],
}

impl<S: Simd> TriRay<S> {
    #[inline(always)]
    pub fn new(s: S, pre: &RayPre) -> TriRay<S> {
        let k = [pre.kx, pre.ky, pre.kz];
        let mut rows = [[0; 3]; 3];
        for (vertex, r) in rows.iter_mut().enumerate() {
            for j in 0..3 {
                r[j] = 3 * vertex + k[j];
            }
        }
        TriRay {
            o: [s.splat(pre.origin[pre.kx]), s.splat(pre.origin[pre.ky]), s.splat(pre.origin[pre.kz])],
            sx: s.splat(pre.sx),
            sy: s.splat(pre.sy),
            sz: s.splat(pre.sz),
            tmin: s.splat(pre.tmin),
            rows,
        }
    }
}

/// Tests triangles `first..first + S::LANES` (lanes set in `active`) with
/// `tmax`; returns the hit lanes with their t, u and v.
#[inline(always)]
pub fn intersect_lanes<S: Simd>(
    s: S,
    r: &TriRay<S>,
    soa: &TriangleSoa,
    first: usize,
    tmax: f32,
    active: S::M,
) -> (S::M, S::F, S::F, S::F) {
    let c = &soa.coords;
    let mut rel = [[s.splat(0.0); 3]; 3];
    for vertex in 0..3 {
        for j in 0..3 {
            rel[vertex][j] = s.load(&c[r.rows[vertex][j]][first..]) - r.o[j];
        }
    }
    let [a, b, cc] = rel;
    let ax = a[0] - r.sx * a[2];
    let ay = a[1] - r.sy * a[2];
    let bx = b[0] - r.sx * b[2];
    let by = b[1] - r.sy * b[2];
    let cx = cc[0] - r.sx * cc[2];
    let cy = cc[1] - r.sy * cc[2];
    let mut u = cx * by - cy * bx;
    let mut v = ax * cy - ay * cx;
    let mut w = bx * ay - by * ax;
    let zero = s.splat(0.0);
    let z = (u.eq(zero) | v.eq(zero) | w.eq(zero)) & active;
    if z.any() {
        let (mut ua, mut va, mut wa) = (u.to_array(), v.to_array(), w.to_array());
        let e = [ax.to_array(), ay.to_array(), bx.to_array(), by.to_array(), cx.to_array(), cy.to_array()];
        edges_f64(z.bits(), &e, &mut ua, &mut va, &mut wa);
        (u, v, w) = (s.load(&ua), s.load(&va), s.load(&wa));
    }
    let neg = u.lt(zero) | v.lt(zero) | w.lt(zero);
    let pos = u.gt(zero) | v.gt(zero) | w.gt(zero);
    let inside = active.and_not(neg & pos);
    if !inside.any() {
        return (inside, zero, zero, zero);
    }
    let det = u + v + w;
    let az = r.sz * a[2];
    let bz = r.sz * b[2];
    let cz = r.sz * cc[2];
    let t_scaled = u * az + v * bz + w * cz;
    let inv_det = s.splat(1.0) / det;
    let t = t_scaled * inv_det;
    let ok = inside.and_not(det.eq(zero)) & t.ge(r.tmin) & t.le(s.splat(tmax));
    (ok, t, v * inv_det, w * inv_det)
}
