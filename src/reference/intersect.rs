//! One ray against one triangle in f64, and a bound on how far an f32
//! intersector's answer can be from it.
//!
//! The intersection is the textbook one (Möller & Trumbore 1997, "Fast,
//! Minimum Storage Ray/Triangle Intersection", JGT 2(1)), on f32 inputs
//! widened exactly. Its own rounding (2^-53) is ~10^-9 of the f32 bounds
//! below and is ignored.
//!
//! The error bounds model an f32 test that decides the hit from the three
//! edge functions of the vertices relative to the ray origin (Plücker
//! coordinates, or the sheared 2D form of Woop et al. 2013) and takes t as
//! the weighted mean of the vertex depths: every such test rounds the same
//! quantities, whatever its code. They are what makes a disagreement
//! "ill-conditioned" (the exact answer is within the f32 test's reach of
//! changing) rather than a bug.

use glam::DVec3;

use crate::geom::numerics::{gamma64, UNIT_ROUNDOFF};

/// Absolute error of an f32 2D edge-function coordinate (a vertex relative
/// to the origin, sheared or projected perpendicular to the ray), in units
/// of the vertex's distance `|v - o|inf`: the subtraction, the shear
/// factor, its product and the difference round by ~6u (first order);
/// 8u leaves room for second-order terms.
pub const COORD_ERROR: f64 = 8.0 * UNIT_ROUNDOFF;

/// Relative error of an f32 t, in units of the deepest vertex depth
/// `|v - o|inf / |d|inf`: twice the 8 gamma(3) an f32 weighted mean of the
/// vertex depths can be off by (pbrt-v4 bounds the same ~6 gamma(3)).
pub const T_ERROR: f64 = 2.0 * 8.0 * gamma64(3.0);

/// A ray in f64.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray64 {
    pub origin: DVec3,
    pub dir: DVec3,
    pub tmin: f64,
    pub tmax: f64,
}

impl Ray64 {
    /// A ray that can hit anything: finite origin, finite non-zero
    /// direction, an interval that is not NaN and not reversed.
    pub fn is_traceable(&self) -> bool {
        self.origin.is_finite()
            && self.dir.is_finite()
            && self.dir != DVec3::ZERO
            && !self.tmin.is_nan()
            && !self.tmax.is_nan()
            && self.tmin <= self.tmax
    }
}

/// Absolute error bounds (per component) of the ray as an f32 intersector
/// sees it, on top of its own rounding: 0 for a world-space ray, the f32
/// instance transform's error for an object-space one.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct InputError {
    pub origin: f64,
    pub dir: f64,
}

/// The plane hit of a ray with a triangle and how well an f32 test can
/// resolve it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Ray parameter of the plane hit.
    pub t: f64,
    /// Weights of v0, v1, v2 at the plane hit (sum 1; any sign).
    pub bary: [f64; 3],
    /// How far each weight can be from 0 and still change sign in an f32
    /// test (the edge function's error over the determinant).
    pub bary_err: [f64; 3],
    /// Bound on the error of each weight's value in an f32 test.
    pub weight_err: [f64; 3],
    /// Bound on the error of t in an f32 test.
    pub t_err: f64,
}

impl Candidate {
    /// Inside the triangle and the interval, exactly.
    pub fn is_hit(&self, tmin: f64, tmax: f64) -> bool {
        self.bary.iter().all(|&b| b >= 0.0) && self.t >= tmin && self.t <= tmax
    }

    /// An f32 test could report a hit (every weight's sign and t within
    /// its error; all three signs flipped, for a triangle seen edge-on).
    pub fn may_hit(&self, tmin: f64, tmax: f64) -> bool {
        let inside =
            (0..3).all(|i| self.bary[i] >= -self.bary_err[i]) || (0..3).all(|i| self.bary[i] <= self.bary_err[i]);
        inside && self.t >= tmin - self.t_err && self.t <= tmax + self.t_err
    }

    /// Every f32 test within the bounds finds the ray inside the triangle
    /// (whatever the interval).
    pub fn edges_sure(&self) -> bool {
        (0..3).all(|i| self.bary[i] > self.bary_err[i])
    }

    /// Every f32 test within the bounds reports a hit.
    pub fn surely_hits(&self, tmin: f64, tmax: f64) -> bool {
        self.edges_sure() && self.t > tmin + self.t_err && self.t < tmax - self.t_err
    }
}

/// The plane hit of `ray` with triangle `v` (Möller-Trumbore), with its
/// f32 error bounds; None when the ray is parallel to the plane (or the
/// arithmetic overflows). `err` is the ray's input error.
pub fn candidate(ray: &Ray64, v: &[DVec3; 3], err: &InputError) -> Option<Candidate> {
    let (o, d) = (ray.origin, ray.dir);
    let e1 = v[1] - v[0];
    let e2 = v[2] - v[0];
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - v[0];
    let b1 = s.dot(p) * inv;
    let q = s.cross(e1);
    let b2 = d.dot(q) * inv;
    let t = e2.dot(q) * inv;
    let bary = [1.0 - b1 - b2, b1, b2];
    if !(t.is_finite() && b1.is_finite() && b2.is_finite()) {
        return None;
    }

    // Error bounds. An f32 test decides with the 2D edge functions of
    // the vertices projected along d (Woop's shear, or Plücker products):
    // E_jk = p_j x p_k, with |p_v| <= sqrt(3) r_v (r_v the distance of v
    // from the ray's line; the dominant-axis shear stretches by <= sqrt(3))
    // and absolute error delta_v per coordinate from rounding `v - o` and
    // the shear, plus the input errors. E_jk is then off by at most
    // 2 (delta_j |p_k| + delta_k |p_j| + delta_j delta_k) + 4u |p_j||p_k|,
    // and their sum is the 2D determinant |det| / |d|inf (the triple
    // product is invariant under the shear).
    let dn = d.abs().max_element();
    let rel = [v[0] - o, v[1] - o, v[2] - o];
    let n = rel.map(|a| a.abs().max_element());
    let delta = n.map(|n| (COORD_ERROR + 2.0 * err.dir / dn) * n + 2.0 * err.origin);
    let det2 = det.abs() / dn;
    // First a bound from the largest distance alone (cheap, valid: |p_v| <=
    // 3 |v - o|inf): most triangles are missed by far more than it.
    let nmax = n[0].max(n[1]).max(n[2]);
    let (dmax, pmax) = ((COORD_ERROR + 2.0 * err.dir / dn) * nmax + 2.0 * err.origin, 3.0 * nmax);
    let coarse = (2.0 * (2.0 * dmax * pmax + dmax * dmax) + 4.0 * UNIT_ROUNDOFF * pmax * pmax) / det2;
    let (lo, hi) = (bary[0].min(b1).min(b2), bary[0].max(b1).max(b2));
    if lo < -coarse && hi > coarse {
        let loose = bounds(t, bary, det2, dn, n, n.map(|n| 3.0 * n), delta, 2.0 * nmax / dn, err);
        return Some(loose);
    }
    let dl = d.length();
    let p = rel.map(|a| 3f64.sqrt() * a.cross(d).length() / dl);
    // Depths of the vertices along d, in units of t.
    let z = rel.map(|a| a.dot(d) / (dl * dl));
    let spread = z[0].max(z[1]).max(z[2]) - z[0].min(z[1]).min(z[2]);
    Some(bounds(t, bary, det2, dn, n, p, delta, spread, err))
}

/// The candidate's error bounds from the vertex distances `n`, the 2D
/// coordinate magnitudes `p`, their errors `delta` and the spread of the
/// vertex depths in units of t (see `candidate`).
#[allow(clippy::too_many_arguments)]
fn bounds(
    t: f64,
    bary: [f64; 3],
    det2: f64,
    dn: f64,
    n: [f64; 3],
    p: [f64; 3],
    delta: [f64; 3],
    spread: f64,
    err: &InputError,
) -> Candidate {
    let edge_err = |j: usize, k: usize| {
        2.0 * (delta[j] * p[k] + delta[k] * p[j] + delta[j] * delta[k]) + 4.0 * UNIT_ROUNDOFF * p[j] * p[k]
    };
    let e = [edge_err(1, 2), edge_err(2, 0), edge_err(0, 1)];
    // The sign of weight i is that of E_i: an f32 test can flip it when
    // |E_i| <= e_i. Its value E_i / sum(E) is off by the errors of both.
    let bary_err = e.map(|e| e / det2);
    let e_sum = e[0] + e[1] + e[2];
    let weight_err = [0, 1, 2].map(|i| (e[i] + bary[i].abs() * e_sum) / det2 + 4.0 * UNIT_ROUNDOFF);
    // t is a weighted mean of the vertex depths z_i: its own rounding, the
    // weights' errors (which sum to 0) times the spread of the z_i, and
    // the input error along d.
    let depth = n[0].max(n[1]).max(n[2]) / dn;
    let t_err = T_ERROR * depth
        + (weight_err[0] + weight_err[1] + weight_err[2]) * spread
        + 2.0 * err.origin / dn
        + 2.0 * t.abs() * err.dir / dn;
    Candidate { t, bary, bary_err, weight_err, t_err }
}

/// The exact hit of `ray` with triangle `v` within the ray's interval:
/// (t, weights of v0, v1, v2), or None.
pub fn intersect(ray: &Ray64, v: &[DVec3; 3]) -> Option<(f64, [f64; 3])> {
    let c = candidate(ray, v, &InputError::default())?;
    c.is_hit(ray.tmin, ray.tmax).then_some((c.t, c.bary))
}

/// A triangle no ray can hit: a non-finite vertex, or an exactly zero
/// cross product of its edges (computed in f64: collinear or coincident
/// vertices).
pub fn is_degenerate(v: &[DVec3; 3]) -> bool {
    let n = (v[1] - v[0]).cross(v[2] - v[0]);
    !(v.iter().all(|p| p.is_finite()) && n.is_finite()) || n == DVec3::ZERO
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray64 {
        Ray64 { origin: DVec3::from(o), dir: DVec3::from(d), tmin: 0.0, tmax: f64::INFINITY }
    }

    const TRI: [DVec3; 3] = [DVec3::new(0.0, 0.0, 0.0), DVec3::new(1.0, 0.0, 0.0), DVec3::new(0.0, 1.0, 0.0)];

    #[test]
    fn closed_form_hit_and_weights() {
        // Straight down onto (0.25, 0.5) from z = 3: t = 3, weights (0.25, 0.25, 0.5).
        let (t, b) = intersect(&ray([0.25, 0.5, 3.0], [0.0, 0.0, -1.0]), &TRI).unwrap();
        assert_eq!(t, 3.0);
        assert_eq!(b, [0.25, 0.25, 0.5]);
        // A direction of length 2 halves t; the back face is hit too.
        let (t, _) = intersect(&ray([0.25, 0.5, 3.0], [0.0, 0.0, -2.0]), &TRI).unwrap();
        assert_eq!(t, 1.5);
        let (t, _) = intersect(&ray([0.25, 0.5, -2.0], [0.0, 0.0, 1.0]), &TRI).unwrap();
        assert_eq!(t, 2.0);
        // Oblique: from (0, 0, 1) along (0.2, 0.3, -1) meets z = 0 at t = 1.
        let (t, b) = intersect(&ray([0.0, 0.0, 1.0], [0.2, 0.3, -1.0]), &TRI).unwrap();
        assert!((t - 1.0).abs() < 1e-15 && (b[1] - 0.2).abs() < 1e-15 && (b[2] - 0.3).abs() < 1e-15);
    }

    #[test]
    fn misses_outside_behind_parallel_and_out_of_interval() {
        assert!(intersect(&ray([0.6, 0.6, 1.0], [0.0, 0.0, -1.0]), &TRI).is_none());
        assert!(intersect(&ray([0.25, 0.25, 1.0], [0.0, 0.0, 1.0]), &TRI).is_none());
        assert!(candidate(&ray([0.25, 0.25, 1.0], [1.0, 0.0, 0.0]), &TRI, &InputError::default()).is_none());
        let mut r = ray([0.25, 0.25, 1.0], [0.0, 0.0, -1.0]);
        r.tmax = 0.999;
        assert!(intersect(&r, &TRI).is_none());
        r.tmax = 1.0;
        assert!(intersect(&r, &TRI).is_some());
        r.tmin = 1.001;
        r.tmax = 5.0;
        assert!(intersect(&r, &TRI).is_none());
    }

    #[test]
    fn edge_hits_are_flagged_ill_conditioned() {
        // Exactly on the hypotenuse: a hit, but not surely one.
        let c = candidate(&ray([0.5, 0.5, 1.0], [0.0, 0.0, -1.0]), &TRI, &InputError::default()).unwrap();
        assert_eq!(c.bary[0], 0.0);
        assert!(c.is_hit(0.0, 10.0) && c.may_hit(0.0, 10.0) && !c.surely_hits(0.0, 10.0));
        // Well inside: sure; the bounds are near f32 rounding, not huge.
        let c = candidate(&ray([0.2, 0.3, 1.0], [0.0, 0.0, -1.0]), &TRI, &InputError::default()).unwrap();
        assert!(c.surely_hits(0.0, 10.0));
        assert!(c.bary_err.iter().all(|&e| e > UNIT_ROUNDOFF && e < 1e-4), "{:?}", c.bary_err);
        assert!(c.weight_err.iter().all(|&e| e > UNIT_ROUNDOFF && e < 1e-4), "{:?}", c.weight_err);
        // Far from the ray, the signs stay sure: the bounds scale with the
        // distance, not with its square.
        let far = candidate(&ray([100.0, 100.0, 1.0], [0.0, 0.0, -1.0]), &TRI, &InputError::default()).unwrap();
        assert!(!far.may_hit(0.0, 10.0), "{far:?}");
        assert!(c.t_err > UNIT_ROUNDOFF && c.t_err < 1e-4, "{}", c.t_err);
        // Just outside by less than the bound: may hit, does not hit.
        let c = candidate(&ray([0.5 + 1e-9, 0.5, 1.0], [0.0, 0.0, -1.0]), &TRI, &InputError::default()).unwrap();
        assert!(!c.is_hit(0.0, 10.0) && c.may_hit(0.0, 10.0));
        // Near tmax: a hit, but not surely.
        assert!(!c.surely_hits(0.0, 1.0 + 1e-9));
    }

    #[test]
    fn input_error_widens_the_bounds() {
        let r = ray([0.2, 0.3, 1.0], [0.0, 0.0, -1.0]);
        let a = candidate(&r, &TRI, &InputError::default()).unwrap();
        let b = candidate(&r, &TRI, &InputError { origin: 1e-3, dir: 1e-3 }).unwrap();
        assert_eq!((a.t, a.bary), (b.t, b.bary));
        assert!(b.t_err > a.t_err + 1e-3 && (0..3).all(|i| b.bary_err[i] > a.bary_err[i]));
    }

    #[test]
    fn degenerate_triangles() {
        let p = DVec3::new(1.0, 2.0, 3.0);
        assert!(is_degenerate(&[p, p, p]));
        assert!(is_degenerate(&[DVec3::ZERO, DVec3::X, 2.0 * DVec3::X]));
        assert!(is_degenerate(&[DVec3::ZERO, DVec3::X, DVec3::new(f64::NAN, 0.0, 0.0)]));
        assert!(!is_degenerate(&TRI));
        // A sliver of f32-sized area is still a triangle.
        assert!(!is_degenerate(&[DVec3::ZERO, DVec3::X, DVec3::new(0.5, 1e-30, 0.0)]));
    }

    #[test]
    fn untraceable_rays() {
        let ok = ray([0.0; 3], [0.0, 0.0, 1.0]);
        assert!(ok.is_traceable());
        assert!(!Ray64 { dir: DVec3::ZERO, ..ok }.is_traceable());
        assert!(!Ray64 { origin: DVec3::new(f64::INFINITY, 0.0, 0.0), ..ok }.is_traceable());
        assert!(!Ray64 { tmin: 2.0, tmax: 1.0, ..ok }.is_traceable());
        assert!(!Ray64 { tmax: f64::NAN, ..ok }.is_traceable());
    }
}
