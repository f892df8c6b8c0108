//! Packet frusta for the ranged traversal's early-miss test (Overbeck et
//! al. 2008; lecture 4, slides 21-23).
//!
//! Every frustum here is described along a dominant axis `k` (the largest
//! component of the sum of the directions, lecture method 2 step 1) by the
//! distance `l = s * (p[k] - k0)` (s = the rays' common sign along k) and,
//! for the two other axes u and v, bounds linear in `l`:
//! `u in [u0_lo + su_lo * l, u0_hi + su_hi * l]` for `l in [0, l_max]`.
//! Each bound is one frustum side plane; a box entirely outside one of them
//! (or outside the l range) is missed by every ray of the packet.
//!
//! - [`Method::CommonOrigin`] (method 1, primary rays): the planes pass
//!   through the shared origin; the slopes bound `d[u] / |d[k]|`, i.e. the
//!   four side planes through the corner rays of the bounding rectangle of
//!   the directions on the plane `k = 1`.
//! - [`Method::General`] (method 3, rays without a common origin): two
//!   planes orthogonal to k, `P_near` behind all origins (from the origins'
//!   bounds) and `P_far` at the far side of the scene bounds; each ray's
//!   crossing points with both give two rectangles, and the side planes join
//!   corresponding edges (the lecture's corner rays far - near).
//! - [`Method::CommonEndpoint`] (method 2, shadow rays to a point light):
//!   the same two-plane construction with `P_far` through the segments'
//!   ends, which cluster at the light, so the far rectangle shrinks to
//!   (nearly) the light itself and the frustum converges on it.
//!
//! The early-miss test must never reject a box that some lane's own slab
//! test (with its padding) would enter: every bound is widened by a
//! relative margin of 1e-5 (about 80 ulps, against a few ulps of rounding
//! here and the slab test's 2*gamma(3) = 3.6e-7), scaled by the magnitude
//! of the coordinates involved. A packet whose rays do not all travel the
//! same way along k, or that start before t = 0, gets no frustum
//! ([`Method::Off`]): its boxes are only culled ray by ray.

// Passes index the packet's parallel per-lane arrays by group.
#![allow(clippy::needless_range_loop)]

use glam::Vec3;

use super::super::bvh::Node;
use super::lanes::{Hits, Row, Soa};
use crate::geom::Aabb;
use crate::simd::{Float, Mask, Simd};

/// Lanes that are neither infinite nor NaN.
#[inline(always)]
fn finite<S: Simd>(s: S, x: S::F) -> S::M {
    x.abs().lt(s.splat(f32::INFINITY))
}

/// The smallest of the first `LANES` lanes (and `init`).
#[inline(always)]
fn hmin<S: Simd>(v: S::F, init: f32) -> f32 {
    v.to_array()[..S::LANES].iter().fold(init, |a, &x| if x < a { x } else { a })
}

/// The largest of the first `LANES` lanes (and `init`); NaN wins.
#[inline(always)]
fn hmax<S: Simd>(v: S::F, init: f32) -> f32 {
    v.to_array()[..S::LANES].iter().fold(init, |a, &x| if x > a || x.is_nan() { x } else { a })
}

/// Relative widening of every frustum bound.
const MARGIN: f32 = 1e-5;

/// How a packet's frustum was built.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Method {
    /// No frustum (rays spread over more than a half-space, or tmin < 0).
    #[default]
    Off,
    CommonOrigin,
    CommonEndpoint,
    General,
}

/// A packet frustum (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct Frustum {
    pub method: Method,
    k: usize,
    u: usize,
    v: usize,
    s: f32,
    k0: f32,
    /// Static far limit (scene bounds or segment ends), with margin.
    l_far: f32,
    /// Current far limit (the farthest a lane can still accept a hit).
    l_max: f32,
    /// The far limit must be recomputed from the lanes' cull distances.
    pub dirty: bool,
    u_lo: f32,
    u_hi: f32,
    su_lo: f32,
    su_hi: f32,
    v_lo: f32,
    v_hi: f32,
    sv_lo: f32,
    sv_hi: f32,
    /// Absolute margin (coordinate magnitude times MARGIN).
    m: f32,
    /// Far limits from distances are allowed (every lane's kz is k).
    dynamic: bool,
    /// Per lane: l of the origin and |d[k]|, for the dynamic far limit.
    l_origin: Vec<f32>,
    adk: Vec<f32>,
}

impl Frustum {
    /// Builds the frustum of the lanes of groups `g0..=g1` set in `act`,
    /// for geometry within `bounds` (SIMD over the lane groups; `r.dir_sum`
    /// picks the axis).
    #[inline(always)]
    pub fn build<S: Simd>(&mut self, s: S, r: &Soa, act: &[u32], g0: usize, g1: usize, bounds: &Aabb) -> &mut Frustum {
        self.method = Method::Off;
        self.dirty = false;
        let sum = r.dir_sum;
        if bounds.is_empty() || !bounds.min.is_finite() || !bounds.max.is_finite() || !sum.is_finite() {
            return self;
        }
        let a = sum.abs();
        let k = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let (u, v) = ((k + 1) % 3, (k + 2) % 3);
        let sg = if sum[k] >= 0.0 { 1.0f32 } else { -1.0 };
        let (inf, ninf, zero) = (s.splat(f32::INFINITY), s.splat(f32::NEG_INFINITY), s.splat(0.0));
        let ssg = s.splat(sg);
        let Some(first) = (g0..=g1).find(|&g| act[g] != 0) else { return self };
        let fi = first * S::LANES + act[first].trailing_zeros() as usize;
        let o_first = [s.splat(r.lane(Row::Ox, fi)), s.splat(r.lane(Row::Oy, fi)), s.splat(r.lane(Row::Oz, fi))];

        // Pass 1: validity, slopes, the plane behind all origins, magnitudes.
        let (mut su_lo, mut su_hi, mut sv_lo, mut sv_hi) = (inf, ninf, inf, ninf);
        let (mut kmin, mut mag, mut back) = (inf, zero, zero);
        let (mut ok, mut common, mut finite_tmax) = (true, true, true);
        // Whether every lane's shear axis is k: only then is a far limit in
        // l (segment ends, hits so far) the kz-entry rule of `slab_depth`.
        let mut depth_ok = true;
        self.l_origin.resize(r.capacity(), 0.0);
        self.adk.resize(r.capacity(), 0.0);
        for g in g0..=g1 {
            let bits = act[g];
            if bits == 0 {
                continue;
            }
            let b = g * S::LANES;
            let m = s.mask(bits);
            let grp = r.group(s, g);
            let (o, d) = (grp.origin(), grp.dir());
            let dk = ssg * d[k];
            let (au, av) = (d[u] / dk, d[v] / dk);
            let good = finite(s, o[0])
                & finite(s, o[1])
                & finite(s, o[2])
                & finite(s, au)
                & finite(s, av)
                & dk.gt(zero)
                & grp.get(Row::Tmin).ge(zero);
            ok &= good.bits() & bits == bits;
            let same = o[0].eq(o_first[0]) & o[1].eq(o_first[1]) & o[2].eq(o_first[2]);
            common &= same.bits() & bits == bits;
            finite_tmax &= grp.get(Row::Tmax).abs().lt(inf).bits() & bits == bits;
            let pb = grp.summary.perm_bits;
            let on_k = match k {
                0 => pb[4],
                1 => pb[5],
                _ => !(pb[4] | pb[5]),
            };
            depth_ok &= on_k & bits == bits;
            su_lo = su_lo.min(S::F::select(m, au, inf));
            su_hi = su_hi.max(S::F::select(m, au, ninf));
            sv_lo = sv_lo.min(S::F::select(m, av, inf));
            sv_hi = sv_hi.max(S::F::select(m, av, ninf));
            let sk = ssg * o[k];
            kmin = kmin.min(S::F::select(m, sk, inf));
            mag = mag.max(S::F::select(m, o[0].abs().max(o[1].abs()).max(o[2].abs()), zero));
            // How far before its origin (in l) a lane's boxes are tested:
            // box tests lower tmin by the cull slack (`Row::TminBox`).
            back = back.max(S::F::select(m, grp.get(Row::Slack) * dk, zero));
            sk.store(&mut self.l_origin[b..]);
            dk.store(&mut self.adk[b..]);
        }
        if !ok {
            return self;
        }
        let (mut su_lo, mut su_hi) = (hmin::<S>(su_lo, f32::INFINITY), hmax::<S>(su_hi, f32::NEG_INFINITY));
        let (mut sv_lo, mut sv_hi) = (hmin::<S>(sv_lo, f32::INFINITY), hmax::<S>(sv_hi, f32::NEG_INFINITY));
        let kmin = hmin::<S>(kmin, f32::INFINITY);
        let back = hmax::<S>(back, 0.0);
        let mut mag = hmax::<S>(mag, 0.0).max(bounds.min.abs().max(bounds.max.abs()).max_element());
        if !(su_lo.is_finite() && su_hi.is_finite() && sv_lo.is_finite() && sv_hi.is_finite() && kmin.is_finite()) {
            return self;
        }
        let k0 = sg * kmin;
        let far_k = if sg > 0.0 { bounds.max[k] } else { bounds.min[k] };
        let mut l_far = sg * (far_k - k0);

        // Pass 2: l of each origin (s * o[k] - kmin = s * (o[k] - k0)) and
        // the farthest segment end.
        let skmin = s.splat(kmin);
        let mut l_end = zero;
        for g in g0..=g1 {
            let bits = act[g];
            if bits == 0 {
                continue;
            }
            let b = g * S::LANES;
            let lo = s.load(&self.l_origin[b..]) - skmin;
            lo.store(&mut self.l_origin[b..]);
            let e = lo + r.group(s, g).get(Row::Tmax) * s.load(&self.adk[b..]);
            l_end = l_end.max(S::F::select(s.mask(bits), e, zero));
        }
        let l_end = hmax::<S>(l_end, 0.0);
        let mut method = Method::General;
        if depth_ok && finite_tmax && l_end.is_finite() && l_end < l_far {
            l_far = l_end;
            method = Method::CommonEndpoint;
        }
        if common {
            method = Method::CommonOrigin;
        }
        if !(l_far >= 0.0) {
            // Everything is behind the origins: only the l range matters.
            l_far = 0.0;
        }
        let (u_lo, u_hi, v_lo, v_hi);
        if common {
            let o = [r.lane(Row::Ox, fi), r.lane(Row::Oy, fi), r.lane(Row::Oz, fi)];
            (u_lo, u_hi, v_lo, v_hi) = (o[u], o[u], o[v], o[v]);
        } else {
            // Pass 3: crossings with P_near (l = 0) and P_far (l = l_far).
            let (mut n0, mut n1, mut n2, mut n3) = (inf, ninf, inf, ninf);
            let (mut f0, mut f1, mut f2, mut f3) = (inf, ninf, inf, ninf);
            let lf = s.splat(l_far);
            for g in g0..=g1 {
                let bits = act[g];
                if bits == 0 {
                    continue;
                }
                let b = g * S::LANES;
                let m = s.mask(bits);
                let (dk, lo) = (s.load(&self.adk[b..]), s.load(&self.l_origin[b..]));
                let grp = r.group(s, g);
                let (o, d) = (grp.origin(), grp.dir());
                let (au, av) = (d[u] / dk, d[v] / dk);
                let nu = o[u] - au * lo;
                let nv = o[v] - av * lo;
                let (fu, fv) = (nu + au * lf, nv + av * lf);
                n0 = n0.min(S::F::select(m, nu, inf));
                n1 = n1.max(S::F::select(m, nu, ninf));
                n2 = n2.min(S::F::select(m, nv, inf));
                n3 = n3.max(S::F::select(m, nv, ninf));
                f0 = f0.min(S::F::select(m, fu, inf));
                f1 = f1.max(S::F::select(m, fu, ninf));
                f2 = f2.min(S::F::select(m, fv, inf));
                f3 = f3.max(S::F::select(m, fv, ninf));
            }
            let n = [
                hmin::<S>(n0, f32::INFINITY),
                hmax::<S>(n1, f32::NEG_INFINITY),
                hmin::<S>(n2, f32::INFINITY),
                hmax::<S>(n3, f32::NEG_INFINITY),
            ];
            let f = [
                hmin::<S>(f0, f32::INFINITY),
                hmax::<S>(f1, f32::NEG_INFINITY),
                hmin::<S>(f2, f32::INFINITY),
                hmax::<S>(f3, f32::NEG_INFINITY),
            ];
            (u_lo, u_hi, v_lo, v_hi) = (n[0], n[1], n[2], n[3]);
            if !(n.iter().chain(&f).all(|x| x.is_finite())) {
                return self;
            }
            if l_far > 1e-3 * mag && l_far.is_finite() {
                // Interpolated side planes (tighter than the slope bounds).
                su_lo = su_lo.max((f[0] - n[0]) / l_far);
                su_hi = su_hi.min((f[1] - n[1]) / l_far);
                sv_lo = sv_lo.max((f[2] - n[2]) / l_far);
                sv_hi = sv_hi.min((f[3] - n[3]) / l_far);
            }
            mag = mag.max(n.iter().fold(0f32, |a, x| a.max(x.abs())));
        }
        let slope = su_lo.abs().max(su_hi.abs()).max(sv_lo.abs()).max(sv_hi.abs());
        let m = MARGIN * mag + f32::MIN_POSITIVE + back * (1.0 + slope) * (1.0 + MARGIN);
        let m = if m.is_nan() { f32::INFINITY } else { m };
        let widen = |x: f32| MARGIN * (1.0 + x.abs());
        let (l_origin, adk) = (std::mem::take(&mut self.l_origin), std::mem::take(&mut self.adk));
        *self = Frustum {
            method,
            k,
            u,
            v,
            s: sg,
            k0,
            l_far: l_far * (1.0 + MARGIN) + m,
            l_max: l_far * (1.0 + MARGIN) + m,
            dirty: false,
            u_lo: u_lo - m,
            u_hi: u_hi + m,
            su_lo: su_lo - widen(su_lo),
            su_hi: su_hi + widen(su_hi),
            v_lo: v_lo - m,
            v_hi: v_hi + m,
            sv_lo: sv_lo - widen(sv_lo),
            sv_hi: sv_hi + widen(sv_hi),
            m,
            dynamic: depth_ok,
            l_origin,
            adk,
        };
        self
    }

    /// `world` moved by `w`: the frustum of the same rays in the object
    /// space of an instance whose world-to-object transform is the
    /// translation by `w` (directions unchanged, origins `o + w` rounded:
    /// the margin grows by the size of that rounding, many times over).
    pub fn translate_from(&mut self, world: &Frustum, w: Vec3) {
        let (l_origin, adk) = (std::mem::take(&mut self.l_origin), std::mem::take(&mut self.adk));
        *self = Frustum { l_origin, adk, ..world.clone_scalars() };
        self.l_origin.clone_from(&world.l_origin);
        self.adk.clone_from(&world.adk);
        if self.method == Method::Off {
            return;
        }
        let (k, u, v) = (self.k, self.u, self.v);
        self.k0 += w[k];
        self.u_lo += w[u];
        self.u_hi += w[u];
        self.v_lo += w[v];
        self.v_hi += w[v];
        self.m += MARGIN * w.abs().max_element();
        if !(self.k0.is_finite() && self.m.is_finite()) {
            self.method = Method::Off;
        }
    }

    /// A copy without the per-lane arrays.
    fn clone_scalars(&self) -> Frustum {
        Frustum { l_origin: Vec::new(), adk: Vec::new(), ..*self }
    }

    /// Whether every ray of the packet misses `node`'s box grown by `grow`
    /// on every side (the TLAS allowance, see `Accel::cull_allowance`).
    #[inline]
    pub fn culls(&self, node: &Node, grow: f32) -> bool {
        if self.method == Method::Off {
            return false;
        }
        let (k, u, v) = (self.k, self.u, self.v);
        let m = self.m + grow;
        let (la, lb) = if self.s > 0.0 {
            (node.min[k] - self.k0, node.max[k] - self.k0)
        } else {
            (self.k0 - node.max[k], self.k0 - node.min[k])
        };
        let la = la.max(-m);
        let lb = lb.min(self.l_max);
        if !(la <= lb + m) {
            return true;
        }
        let la = la.max(0.0);
        let lb = lb.max(la);
        let u_min = self.u_lo + (self.su_lo * la).min(self.su_lo * lb);
        let u_max = self.u_hi + (self.su_hi * la).max(self.su_hi * lb);
        let v_min = self.v_lo + (self.sv_lo * la).min(self.sv_lo * lb);
        let v_max = self.v_hi + (self.sv_hi * la).max(self.sv_hi * lb);
        node.max[u] + m < u_min || node.min[u] - m > u_max || node.max[v] + m < v_min || node.min[v] - m > v_max
    }

    /// Lowers the far limit to the farthest point any lane of `act` (groups
    /// `g0..=g1`) can still accept a hit at (its cull distance, which
    /// includes its cull slack).
    #[inline(always)]
    pub fn update_far<S: Simd>(&mut self, s: S, act: &[u32], g0: usize, g1: usize, hits: &Hits) {
        self.dirty = false;
        if self.method == Method::Off || !self.dynamic {
            return;
        }
        let mut l = s.splat(0.0);
        for g in g0..=g1 {
            let bits = act[g];
            if bits == 0 {
                continue;
            }
            let b = g * S::LANES;
            let tc = s.load(&hits.tcull[b..]);
            let e = s.load(&self.l_origin[b..]) + tc * s.load(&self.adk[b..]);
            // NaN (never expected) is kept: the limit then stays static.
            l = l.max(S::F::select(s.mask(bits), e, s.splat(0.0)));
        }
        let l = hmax::<S>(l, 0.0);
        let l = l * (1.0 + MARGIN) + self.m;
        self.l_max = if l < self.l_far { l } else { self.l_far };
    }
}
