//! One ray against up to eight triangles of a leaf at once: the watertight
//! test of `triangle::intersect` (Woop, Benthin, Wald 2013) with the
//! triangles in SIMD lanes, on the structure-of-arrays copy of a BLAS's
//! leaf-order triangles (`TriangleSoa`).
//!
//! Every lane performs exactly the float operations of the scalar test in
//! the same order (no FMA, IEEE division), and edge functions that come out
//! exactly zero are recomputed in f64 as there, so the hits (t, u, v) are
//! bit-identical to `triangle::intersect`'s.

use super::lanes::{woop_sheared, Candidates, Doubt};
use crate::accel::triangle::RayPre;
use crate::accel::wide::TriangleSoa;
use crate::simd::Simd;

/// The per-ray constants of the test, splatted: the origin and the shear
/// in the ray's (kx, ky, kz) frame.
#[derive(Clone, Copy)]
pub struct TriRay<S: Simd> {
    o: [S::F; 3],
    sx: S::F,
    sy: S::F,
    sz: S::F,
    tmin: S::F,
    /// Exact mode: the ray's `EdgeError` (rel, abs), splatted (zero without).
    edge: [S::F; 2],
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
            edge: pre.edge.map_or([s.splat(0.0); 2], |e| [s.splat(e.rel), s.splat(e.abs)]),
            rows,
        }
    }
}

/// Tests triangles `first..first + S::LANES` (lanes set in `active`) with
/// `tmax`; returns the hit lanes with their t, u and v (None: no hit).
/// `EXACT` (exact mode, `RayPre::edge` set): sets `doubt.lanes` where
/// rounding could have decided a lane's answer against `tmin` or `tmax`.
#[inline(always)]
pub fn intersect_lanes<S: Simd, const EXACT: bool>(
    s: S,
    r: &TriRay<S>,
    soa: &TriangleSoa,
    first: usize,
    tmax: f32,
    active: S::M,
    doubt: &mut Doubt<S::F>,
) -> Option<Candidates<S>> {
    let c = &soa.coords;
    let mut rel = [[s.splat(0.0); 3]; 3];
    for vertex in 0..3 {
        for j in 0..3 {
            rel[vertex][j] = s.load(&c[r.rows[vertex][j]][first..]) - r.o[j];
        }
    }
    woop_sheared::<S, EXACT>(s, rel, [r.sx, r.sy, r.sz], r.tmin, s.splat(tmax), active, r.edge, doubt)
}

/// Exact mode: the lanes of `bits` (hits of one leaf group) whose t is
/// within twice their summed errors `err` of another's. The group is tested
/// against one `tmax`, so `woop_sheared`'s check against the closest hit
/// does not see a tie between two of its lanes: rounding could decide
/// which of them the lane-order update keeps.
pub fn close_lanes(bits: u32, t: &[f32; 16], err: &[f32; 16]) -> u32 {
    let mut close = 0;
    let mut rest = bits;
    while rest != 0 {
        let i = rest.trailing_zeros() as usize;
        rest &= rest - 1;
        let mut others = rest;
        while others != 0 {
            let j = others.trailing_zeros() as usize;
            others &= others - 1;
            if !((t[i] - t[j]).abs() > 2.0 * (err[i] + err[j])) {
                close |= (1 << i) | (1 << j);
            }
        }
    }
    close
}
