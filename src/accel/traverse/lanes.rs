//! Structure-of-arrays rays and the per-lane kernels every packet mode
//! shares: the slab test and the watertight triangle test of `L` rays at
//! once (`L` = the [`Simd`] width), performing per lane exactly the float
//! operations of [`super::slab`] and [`crate::accel::triangle::intersect`]
//! in the same order, so every lane's result is bit-identical to the
//! single-ray kernels'.
//!
//! Lanes are grouped: group `g` is lanes `g*L .. g*L + L`. Per group the
//! packet keeps bit masks (bit k = lane `g*L + k`) of the lanes that are
//! alive (a valid ray that is not yet occluded) and of those that need the
//! robust slab path.

// Kernels take the packet's parallel arrays and index them by lane/group.
#![allow(clippy::too_many_arguments, clippy::needless_range_loop)]

use glam::Vec3;

use super::super::blas::Blas;
use super::super::bvh::Node;
use super::super::ray::Ray;
use super::super::tlas::AccelInstance;
use super::super::triangle::{EdgeError, ObjectEdgeError, RayPre, T_DOUBT};
use super::{alpha_passes_doubting, pad_up, SLAB_PAD};
use crate::accel::{Accel, RayCost};
use crate::exact::{settle, ClosestHit, Doubted, Settled, Space};
use crate::simd::{Float, Mask, Simd};

/// Widest lane group any kernel uses; arrays are padded to a multiple of it.
pub const MAX_LANES: usize = 16;

/// `(kx, ky, kz)` of the watertight test per permutation id `kz * 2 + swapped`.
pub const PERMS: [(usize, usize, usize); 6] = [(1, 2, 0), (2, 1, 0), (2, 0, 1), (0, 2, 1), (0, 1, 2), (1, 0, 2)];
/// `Soa::gperm` of a group whose lanes do not share one permutation.
pub const MIXED: u8 = u8::MAX;

/// Rays in structure-of-arrays form with their precomputed constants.
#[derive(Default)]
pub struct Soa {
    /// Lanes in use.
    pub n: usize,
    /// Group width this was filled for.
    pub lanes: usize,
    pub ox: Vec<f32>,
    pub oy: Vec<f32>,
    pub oz: Vec<f32>,
    pub dx: Vec<f32>,
    pub dy: Vec<f32>,
    pub dz: Vec<f32>,
    pub ix: Vec<f32>,
    pub iy: Vec<f32>,
    pub iz: Vec<f32>,
    pub tmin: Vec<f32>,
    /// Per lane: the tmin of box tests, lowered by the cull slack as
    /// `single` does (a triangle whose true hit lies just before tmin may
    /// still come out inside the interval).
    pub tmin_box: Vec<f32>,
    pub tmax: Vec<f32>,
    /// Origin components in the watertight test's (kx, ky, kz) order.
    pub okx: Vec<f32>,
    pub oky: Vec<f32>,
    pub okz: Vec<f32>,
    pub sx: Vec<f32>,
    pub sy: Vec<f32>,
    pub sz: Vec<f32>,
    /// Permutation id per lane (see [`PERMS`]).
    pub perm: Vec<u8>,
    /// The shear axis kz per lane, as 0.0, 1.0 or 2.0 (for gathers).
    pub kzf: Vec<f32>,
    /// Per group: the permutation all its lanes share, or [`MIXED`].
    pub gperm: Vec<u8>,
    /// Per group: lanes with kx == 0, kx == 1, ky == 0, ky == 1, kz == 0, kz == 1.
    pub perm_bits: Vec<[u32; 6]>,
    /// Per group: lanes that need the robust slab path (`RayPre::robust`).
    pub robust: Vec<u32>,
    /// Some lane does.
    pub any_robust: bool,
    /// Per lane: the TLAS box growth and the cull slack of both levels
    /// (`Accel::cull_allowance`).
    pub grow: Vec<f32>,
    pub slack: Vec<f32>,
    /// Largest `grow` of the lanes.
    pub grow_max: f32,
    /// Sum of the directions of the lanes filled (child ordering, frustum axis).
    pub dir_sum: Vec3,
    /// Exact mode: the triangle tests report doubtful answers, with each
    /// lane's [`EdgeError`] (`edge_rel`, `edge_abs`). Set before filling.
    pub exact: bool,
    pub edge_rel: Vec<f32>,
    pub edge_abs: Vec<f32>,
    /// Exact mode: each lane's world-space ray, and the space the lanes'
    /// rays are in, for settling a doubtful test in f64 on the spot as the
    /// reference computes it (`crate::exact::settle`).
    pub world_rays: Vec<Ray>,
    pub space: Space,
}

impl Soa {
    fn resize(&mut self, n: usize, lanes: usize) {
        let cap = n.div_ceil(MAX_LANES) * MAX_LANES + MAX_LANES;
        let groups = cap / lanes;
        self.n = n;
        self.lanes = lanes;
        for v in [
            &mut self.ox,
            &mut self.oy,
            &mut self.oz,
            &mut self.dx,
            &mut self.dy,
            &mut self.dz,
            &mut self.ix,
            &mut self.iy,
            &mut self.iz,
            &mut self.tmin,
            &mut self.tmin_box,
            &mut self.tmax,
            &mut self.okx,
            &mut self.oky,
            &mut self.okz,
            &mut self.sx,
            &mut self.sy,
            &mut self.sz,
            &mut self.grow,
            &mut self.slack,
            &mut self.kzf,
            &mut self.edge_rel,
            &mut self.edge_abs,
        ] {
            v.clear();
            v.resize(cap, 0.0);
        }
        self.perm.clear();
        self.perm.resize(cap, 0);
        self.gperm.clear();
        self.gperm.resize(groups, 0);
        self.perm_bits.clear();
        self.perm_bits.resize(groups, [0; 6]);
        self.robust.clear();
        self.robust.resize(groups, 0);
        self.dir_sum = Vec3::ZERO;
        self.grow_max = 0.0;
        self.any_robust = false;
    }

    /// Exact mode: room for every lane's world ray (the scratch may have
    /// been sized by a batch without exact mode).
    fn resize_world_rays(&mut self) {
        if self.exact && self.world_rays.len() != self.ox.len() {
            self.world_rays.resize(self.ox.len(), Ray::new(Vec3::ZERO, Vec3::Z, 0.0, 0.0));
        }
    }

    /// Number of lane groups covering `n` lanes.
    #[inline]
    pub fn groups(&self) -> usize {
        self.n.div_ceil(self.lanes)
    }

    /// Fills lanes with `rays[order[i]]` (all rays when `order` is None) in
    /// world space; sets `alive` (one word per group) to the lanes that can
    /// hit anything and `hits` to their initial state. Invalid rays, and rays
    /// whose padded tmax is NaN (tmax = -inf, which `single` never traverses),
    /// are dead from the start.
    #[inline(always)]
    pub fn fill_world<S: Simd>(
        &mut self,
        s: S,
        accel: &Accel,
        rays: &[Ray],
        order: Option<&[u32]>,
        alive: &mut Vec<u32>,
        hits: &mut Hits,
    ) {
        let lanes = S::LANES;
        let tlas = accel.lone_instance.is_none();
        let n = order.map_or(rays.len(), <[u32]>::len);
        self.resize(n, lanes);
        self.resize_world_rays();
        self.space = Space::default();
        let groups = self.gperm.len();
        alive.clear();
        alive.resize(groups, 0);
        hits.reset(self.ox.len());
        let mut sum = Vec3::ZERO;
        for g in 0..n.div_ceil(lanes) {
            let mut f = [[0f32; MAX_LANES]; 8];
            let mut bits = 0u32;
            for k in 0..lanes.min(n - g * lanes) {
                let i = g * lanes + k;
                let ri = order.map_or(i, |o| o[i] as usize);
                // u32::MAX in `order`: a padding lane.
                let Some(ray) = rays.get(ri) else { continue };
                if !ray.is_valid() || pad_up(ray.tmax).is_nan() {
                    continue;
                }
                bits |= 1 << k;
                let (o, d) = (ray.origin, ray.dir);
                (f[0][k], f[1][k], f[2][k], f[3][k], f[4][k], f[5][k]) = (o.x, o.y, o.z, d.x, d.y, d.z);
                (f[6][k], f[7][k]) = (ray.tmin, ray.tmax);
                sum += d;
                hits.t[i] = ray.tmax;
                hits.tcull[i] = pad_up(ray.tmax);
                let (grow, slack) = accel.cull_allowance(ray);
                if tlas {
                    self.grow[i] = grow;
                    self.grow_max = self.grow_max.max(grow);
                }
                self.slack[i] = slack;
                self.tmin_box[i] = ray.tmin - slack;
                if self.exact {
                    (self.edge_rel[i], self.edge_abs[i]) = (EdgeError::WORLD.rel, EdgeError::WORLD.abs);
                    self.world_rays[i] = *ray;
                }
            }
            alive[g] = bits;
            let o = [s.load(&f[0]), s.load(&f[1]), s.load(&f[2])];
            let d = [s.load(&f[3]), s.load(&f[4]), s.load(&f[5])];
            precompute(s, self, g, o, d, s.load(&f[6]), s.load(&f[7]), bits);
        }
        self.dir_sum = sum;
    }

    /// Fills the lanes of groups `g0..=g1` set in `act` with the object-space
    /// rays of `inst`: exactly `RayPre::new(&inst.to_object(ray))` (glam's
    /// `transform_point3`/`transform_vector3` operation by operation) of the
    /// world rays in `world`.
    #[inline(always)]
    pub fn fill_object<S: Simd>(&mut self, s: S, world: &Soa, inst: &AccelInstance, act: &[u32], g0: usize, g1: usize) {
        self.exact = world.exact;
        if self.n != world.n || self.lanes != S::LANES || self.ox.len() != world.ox.len() {
            self.resize(world.n, S::LANES);
        }
        self.resize_world_rays();
        if self.exact {
            self.space = Space::of(inst);
        }
        let m = &inst.world_to_object;
        let (xa, ya, za, t) = (m.matrix3.x_axis, m.matrix3.y_axis, m.matrix3.z_axis, m.translation);
        for g in g0..=g1 {
            let b = g * S::LANES;
            let (ox, oy, oz) = (s.load(&world.ox[b..]), s.load(&world.oy[b..]), s.load(&world.oz[b..]));
            let (dx, dy, dz) = (s.load(&world.dx[b..]), s.load(&world.dy[b..]), s.load(&world.dz[b..]));
            let mut o = [ox; 3];
            let mut d = [dx; 3];
            for c in 0..3 {
                o[c] = s.splat(xa[c]) * ox + s.splat(ya[c]) * oy + s.splat(za[c]) * oz + s.splat(t[c]);
                d[c] = s.splat(xa[c]) * dx + s.splat(ya[c]) * dy + s.splat(za[c]) * dz;
            }
            let (tmin, tmax) = (s.load(&world.tmin[b..]), s.load(&world.tmax[b..]));
            precompute(s, self, g, o, d, tmin, tmax, act[g]);
            s.load(&world.slack[b..]).store(&mut self.slack[b..]);
            s.load(&world.tmin_box[b..]).store(&mut self.tmin_box[b..]);
            if self.exact {
                self.set_exact(s, inst, b, [ox, oy, oz]);
                self.world_rays[b..b + S::LANES].copy_from_slice(&world.world_rays[b..b + S::LANES]);
            }
        }
        // The sum of the transformed directions (the map is linear).
        self.dir_sum = inst.world_to_object.transform_vector3(world.dir_sum);
    }

    /// Fills lanes `0..lanes.len()` with the world lanes `lanes` of
    /// `world`, in the object space of `inst` (as `fill_object`), compacted.
    #[inline(always)]
    pub fn fill_gathered<S: Simd>(&mut self, s: S, world: &Soa, inst: &AccelInstance, lanes: &[u32]) {
        let n = lanes.len();
        self.exact = world.exact;
        self.resize(n, S::LANES);
        self.resize_world_rays();
        if self.exact {
            self.space = Space::of(inst);
        }
        let m = &inst.world_to_object;
        let (xa, ya, za, t) = (m.matrix3.x_axis, m.matrix3.y_axis, m.matrix3.z_axis, m.translation);
        for g in 0..n.div_ceil(S::LANES) {
            let b = g * S::LANES;
            let cnt = S::LANES.min(n - b);
            let mut idx = [lanes[b]; MAX_LANES];
            idx[..cnt].copy_from_slice(&lanes[b..b + cnt]);
            let w = world;
            let [ox, oy, oz, dx, dy, dz, tmin, tmax, slack, tmin_box] = s
                .gather_many([&w.ox, &w.oy, &w.oz, &w.dx, &w.dy, &w.dz, &w.tmin, &w.tmax, &w.slack, &w.tmin_box], &idx);
            let mut o = [ox, oy, oz];
            let mut d = [dx, dy, dz];
            if !inst.identity {
                for c in 0..3 {
                    o[c] = s.splat(xa[c]) * ox + s.splat(ya[c]) * oy + s.splat(za[c]) * oz + s.splat(t[c]);
                    d[c] = s.splat(xa[c]) * dx + s.splat(ya[c]) * dy + s.splat(za[c]) * dz;
                }
            }
            let act = if cnt >= 32 { u32::MAX } else { (1u32 << cnt) - 1 };
            precompute(s, self, g, o, d, tmin, tmax, act);
            slack.store(&mut self.slack[b..]);
            tmin_box.store(&mut self.tmin_box[b..]);
            if self.exact {
                self.set_exact(s, inst, b, [ox, oy, oz]);
                for (k, &i) in lanes[b..b + cnt].iter().enumerate() {
                    self.world_rays[b + k] = world.world_rays[i as usize];
                }
            }
        }
        self.dir_sum = inst.world_to_object.transform_vector3(world.dir_sum);
    }

    /// Exact mode: the [`EdgeError`] in `inst`'s space of the lanes of the
    /// group at `b`, whose world origins are `o`: `EdgeError::object` lane
    /// by lane, with the same operations.
    #[inline(always)]
    fn set_exact<S: Simd>(&mut self, s: S, inst: &AccelInstance, b: usize, o: [S::F; 3]) {
        let (rel, abs) = if inst.identity {
            (s.splat(EdgeError::WORLD.rel), s.splat(EdgeError::WORLD.abs))
        } else {
            let e = ObjectEdgeError::of(inst);
            let m = o[0].abs().max(o[1].abs()).max(o[2].abs());
            let abs = e.abs_lanes(s, m);
            // An overflowing bound doubts everything rather than nothing.
            let (finite, inf) = (abs.lt(s.splat(f32::INFINITY)), s.splat(f32::INFINITY));
            (S::F::select(finite, s.splat(e.rel), inf), S::F::select(finite, abs, inf))
        };
        rel.store(&mut self.edge_rel[b..]);
        abs.store(&mut self.edge_abs[b..]);
    }

    /// The scalar constants of lane `i` (for scalar fallbacks).
    pub fn pre(&self, i: usize) -> RayPre {
        let p = PERMS[self.perm[i] as usize];
        let inv_dir = Vec3::new(self.ix[i], self.iy[i], self.iz[i]);
        RayPre {
            origin: Vec3::new(self.ox[i], self.oy[i], self.oz[i]),
            dir: Vec3::new(self.dx[i], self.dy[i], self.dz[i]),
            inv_dir,
            tmin: self.tmin[i],
            tmax: self.tmax[i],
            kx: p.0,
            ky: p.1,
            kz: p.2,
            sx: self.sx[i],
            sy: self.sy[i],
            sz: self.sz[i],
            robust: !inv_dir.is_finite(),
            edge: self.exact.then(|| EdgeError { rel: self.edge_rel[i], abs: self.edge_abs[i] }),
        }
    }
}

/// `v[0]` where `is0`, else `v[1]` where `is1`, else `v[2]`.
#[inline(always)]
fn pick3<S: Simd>(is0: S::M, is1: S::M, v: &[S::F; 3]) -> S::F {
    S::F::select(is0, v[0], S::F::select(is1, v[1], v[2]))
}

/// `RayPre::new` of the lanes of group `g` (origins `o`, directions `d`),
/// stored into `r`; `act` are the lanes that matter (group summaries).
#[inline(always)]
fn precompute<S: Simd>(s: S, r: &mut Soa, g: usize, o: [S::F; 3], d: [S::F; 3], tmin: S::F, tmax: S::F, act: u32) {
    let b = g * S::LANES;
    let (zero, one, inf) = (s.splat(0.0), s.splat(1.0), s.splat(f32::INFINITY));
    let a = [d[0].abs(), d[1].abs(), d[2].abs()];
    // The dominant axis kz, as `RayPre::new` picks it.
    let m0 = a[0].ge(a[1]) & a[0].ge(a[2]);
    let m1 = a[1].ge(a[2]).and_not(m0);
    let m2 = !(m0 | m1);
    let dkz = pick3::<S>(m0, m1, &d);
    let sw = dkz.lt(zero);
    let (nsw, m) = (!sw, [m0, m1, m2]);
    // kx = (kz + 1) % 3 and ky = (kx + 1) % 3, swapped when d[kz] < 0.
    let kx0 = (m[1] & sw) | (m[2] & nsw);
    let kx1 = (m[0] & nsw) | (m[2] & sw);
    let ky0 = (m[1] & nsw) | (m[2] & sw);
    let ky1 = (m[0] & sw) | (m[2] & nsw);
    let dkx = pick3::<S>(kx0, kx1, &d);
    let dky = pick3::<S>(ky0, ky1, &d);
    let inv = [one / d[0], one / d[1], one / d[2]];
    // (No closures in SIMD code: they would not inherit the target features.)
    o[0].store(&mut r.ox[b..]);
    o[1].store(&mut r.oy[b..]);
    o[2].store(&mut r.oz[b..]);
    d[0].store(&mut r.dx[b..]);
    d[1].store(&mut r.dy[b..]);
    d[2].store(&mut r.dz[b..]);
    inv[0].store(&mut r.ix[b..]);
    inv[1].store(&mut r.iy[b..]);
    inv[2].store(&mut r.iz[b..]);
    tmin.store(&mut r.tmin[b..]);
    tmax.store(&mut r.tmax[b..]);
    pick3::<S>(kx0, kx1, &o).store(&mut r.okx[b..]);
    pick3::<S>(ky0, ky1, &o).store(&mut r.oky[b..]);
    pick3::<S>(m0, m1, &o).store(&mut r.okz[b..]);
    (dkx / dkz).store(&mut r.sx[b..]);
    (dky / dkz).store(&mut r.sy[b..]);
    (one / dkz).store(&mut r.sz[b..]);
    S::F::select(m0, zero, S::F::select(m1, one, s.splat(2.0))).store(&mut r.kzf[b..]);
    let finite = inv[0].abs().lt(inf) & inv[1].abs().lt(inf) & inv[2].abs().lt(inf);
    r.robust[g] = (!finite).bits() & act;
    r.any_robust |= r.robust[g] != 0;
    r.perm_bits[g] = [kx0.bits(), kx1.bits(), ky0.bits(), ky1.bits(), m0.bits(), m1.bits()];
    for k in 0..S::LANES {
        let kz = if m0.bits() & (1 << k) != 0 {
            0
        } else if m1.bits() & (1 << k) != 0 {
            1
        } else {
            2
        };
        r.perm[b + k] = (kz * 2 + usize::from(sw.bits() & (1 << k) != 0)) as u8;
    }
    let uniform = |bits: u32| bits & act == 0 || bits & act == act;
    r.gperm[g] = if act == 0 {
        0
    } else if uniform(m0.bits()) && uniform(m1.bits()) && uniform(sw.bits()) {
        r.perm[b + act.trailing_zeros() as usize]
    } else {
        MIXED
    };
}

/// Per-lane results: the closest hit so far (or occlusion) and the cull distance.
#[derive(Default)]
pub struct Hits {
    pub t: Vec<f32>,
    /// `pad_up(t)` (closest hit) or `pad_up(tmax)` (occlusion).
    pub tcull: Vec<f32>,
    pub u: Vec<f32>,
    pub v: Vec<f32>,
    pub inst: Vec<u32>,
    pub prim: Vec<u32>,
    pub occluded: Vec<bool>,
    /// Exact mode: the lane met a triangle whose answer rounding could
    /// have decided (see `triangle::EdgeError`).
    pub uncertain: Vec<bool>,
    /// Per-lane work, when asked for.
    pub nodes: Vec<u32>,
    pub tris: Vec<u32>,
    pub track: bool,
}

impl Hits {
    fn reset(&mut self, cap: usize) {
        for v in [&mut self.t, &mut self.tcull, &mut self.u, &mut self.v] {
            v.clear();
            v.resize(cap, f32::NEG_INFINITY);
        }
        self.u.fill(0.0);
        self.v.fill(0.0);
        for v in [&mut self.inst, &mut self.prim] {
            v.clear();
            v.resize(cap, u32::MAX);
        }
        for v in [&mut self.occluded, &mut self.uncertain] {
            v.clear();
            v.resize(cap, false);
        }
        if self.track {
            for v in [&mut self.nodes, &mut self.tris] {
                v.clear();
                v.resize(cap, 0);
            }
        }
    }

    /// Makes every array at least `cap` long (values unspecified).
    pub fn resize(&mut self, cap: usize) {
        if self.t.len() < cap {
            for v in [&mut self.t, &mut self.tcull, &mut self.u, &mut self.v] {
                v.resize(cap, 0.0);
            }
            self.inst.resize(cap, u32::MAX);
            self.prim.resize(cap, u32::MAX);
            self.occluded.resize(cap, false);
            self.uncertain.resize(cap, false);
        }
        if self.track && self.nodes.len() < cap {
            self.nodes.resize(cap, 0);
            self.tris.resize(cap, 0);
        }
    }

    /// Lane `i`'s work (when tracked) and exact mode's flag.
    #[inline(always)]
    pub fn cost(&self, i: usize) -> RayCost {
        let (nodes, triangles) = if self.track { (self.nodes[i], self.tris[i]) } else { (0, 0) };
        RayCost { nodes, triangles, uncertain: self.uncertain[i] }
    }

    /// Counts one node visit for every lane set in `bits` of group `g`.
    #[inline(always)]
    pub fn count_nodes(&mut self, g: usize, lanes: usize, bits: u32) {
        if self.track {
            add_bits(&mut self.nodes, g * lanes, bits, 1);
        }
    }

    /// Counts `n` triangle tests for every lane set in `bits` of group `g`.
    #[inline(always)]
    pub fn count_tris(&mut self, g: usize, lanes: usize, bits: u32, n: u32) {
        if self.track {
            add_bits(&mut self.tris, g * lanes, bits, n);
        }
    }
}

fn add_bits(v: &mut [u32], base: usize, mut bits: u32, n: u32) {
    while bits != 0 {
        let k = bits.trailing_zeros() as usize;
        bits &= bits - 1;
        v[base + k] += n;
    }
}

/// Iterates the set bits of a mask, lowest first.
#[inline(always)]
pub fn for_bits(mut bits: u32, mut f: impl FnMut(usize)) {
    while bits != 0 {
        let k = bits.trailing_zeros() as usize;
        bits &= bits - 1;
        f(k);
    }
}

// ---------------------------------------------------------------- slab

/// The slab test of the lanes of group `g` against `node` with per-lane
/// cull distances `tcull`: the lanes that enter it, and their entry
/// distances. Per lane exactly [`super::slab`].
///
/// With `grow`, the box is first grown by a per-lane amount on every side,
/// as `tlas::grown` does (the TLAS allowance of `Accel::cull_allowance`).
/// `tmin` is the per-lane array of box-test tmin (`Soa::tmin_box`).
///
/// `depth`: a BLAS box, tested as [`super::slab_depth`] (distance culling by
/// the entry along each lane's shear axis kz); else as [`super::slab`].
#[inline(always)]
pub fn slab_group<S: Simd>(
    s: S,
    r: &Soa,
    g: usize,
    node: &Node,
    tmin: &[f32],
    tcull: S::F,
    grow: Option<S::F>,
    depth: bool,
) -> (S::M, S::F) {
    slab_group_box(s, r, g, node.min, node.max, tmin, tcull, grow, depth)
}

/// [`slab_group`] of the box `lo`..`hi` (a child slot of a wide node).
#[inline(always)]
pub fn slab_group_box<S: Simd>(
    s: S,
    r: &Soa,
    g: usize,
    lo: [f32; 3],
    hi: [f32; 3],
    tmin: &[f32],
    tcull: S::F,
    grow: Option<S::F>,
    depth: bool,
) -> (S::M, S::F) {
    let b = g * S::LANES;
    let o = [s.load(&r.ox[b..]), s.load(&r.oy[b..]), s.load(&r.oz[b..])];
    let inv = [s.load(&r.ix[b..]), s.load(&r.iy[b..]), s.load(&r.iz[b..])];
    let kz = if depth { Some((s.mask(r.perm_bits[g][4]), s.mask(r.perm_bits[g][5]))) } else { None };
    slab_core(s, o, inv, s.load(&tmin[b..]), r.robust[g], lo, hi, tcull, grow, kz)
}

/// As [`slab_group`] for the lanes `idx[..LANES]` of `r` (gathered).
#[inline(always)]
pub fn slab_gather<S: Simd>(
    s: S,
    r: &Soa,
    idx: &[u32],
    node: &Node,
    tmin: &[f32],
    tcull: S::F,
    grow: Option<S::F>,
    depth: bool,
) -> (S::M, S::F) {
    let [ox, oy, oz, ix, iy, iz, tmin, kzf] =
        s.gather_many([&r.ox, &r.oy, &r.oz, &r.ix, &r.iy, &r.iz, tmin, &r.kzf], idx);
    let kz = if depth { Some((kzf.eq(s.splat(0.0)), kzf.eq(s.splat(1.0)))) } else { None };
    let mut robust = 0;
    if r.any_robust {
        for (k, &i) in idx[..S::LANES].iter().enumerate() {
            let (g, l) = (i as usize / S::LANES, i as usize % S::LANES);
            robust |= ((r.robust[g] >> l) & 1) << k;
        }
    }
    slab_core(s, [ox, oy, oz], [ix, iy, iz], tmin, robust, node.min, node.max, tcull, grow, kz)
}

#[inline(always)]
fn slab_core<S: Simd>(
    s: S,
    o: [S::F; 3],
    inv: [S::F; 3],
    tmin: S::F,
    robust: u32,
    min: [f32; 3],
    max: [f32; 3],
    tcull: S::F,
    grow: Option<S::F>,
    kz: Option<(S::M, S::M)>,
) -> (S::M, S::F) {
    let (mut lo, mut hi) =
        ([s.splat(min[0]), s.splat(min[1]), s.splat(min[2])], [s.splat(max[0]), s.splat(max[1]), s.splat(max[2])]);
    if let Some(gr) = grow {
        lo = [lo[0] - gr, lo[1] - gr, lo[2] - gr];
        hi = [hi[0] + gr, hi[1] + gr, hi[2] + gr];
    }
    let t0x = (lo[0] - o[0]) * inv[0];
    let t1x = (hi[0] - o[0]) * inv[0];
    let t0y = (lo[1] - o[1]) * inv[1];
    let t1y = (hi[1] - o[1]) * inv[1];
    let t0z = (lo[2] - o[2]) * inv[2];
    let t1z = (hi[2] - o[2]) * inv[2];
    let (mut nx, mut fx) = (t0x.min(t1x), t0x.max(t1x));
    let (mut ny, mut fy) = (t0y.min(t1y), t0y.max(t1y));
    let (mut nz, mut fz) = (t0z.min(t1z), t0z.max(t1z));
    if robust != 0 {
        let rm = s.mask(robust);
        let (ninf, inf) = (s.splat(f32::NEG_INFINITY), s.splat(f32::INFINITY));
        let mx = (t0x.is_nan() | t1x.is_nan()) & rm;
        let my = (t0y.is_nan() | t1y.is_nan()) & rm;
        let mz = (t0z.is_nan() | t1z.is_nan()) & rm;
        nx = S::F::select(mx, ninf, nx);
        fx = S::F::select(mx, inf, fx);
        ny = S::F::select(my, ninf, ny);
        fy = S::F::select(my, inf, fy);
        nz = S::F::select(mz, ninf, nz);
        fz = S::F::select(mz, inf, fz);
    }
    let tnear = nx.max(ny.max(nz)).max(tmin);
    let far = fx.min(fy.min(fz));
    let p = far + far.abs() * s.splat(SLAB_PAD);
    if let Some((k0, k1)) = kz {
        let tz = pick3::<S>(k0, k1, &[nx, ny, nz]);
        return (tnear.le(p) & tz.le(tcull), tz);
    }
    let tfar = tcull.min(p);
    (tnear.le(tfar), tnear)
}

// ---------------------------------------------------------------- triangles

/// Per-group ray constants of the watertight test.
struct GroupRay<F> {
    okx: F,
    oky: F,
    okz: F,
    sx: F,
    sy: F,
    sz: F,
    tmin: F,
    /// Exact mode: the lanes' `EdgeError` (rel, abs); zero without.
    edge: [F; 2],
}

impl<F: Float> GroupRay<F> {
    /// The constants of group `b..`; `EXACT`: with the lanes' `EdgeError`.
    #[inline(always)]
    fn load<S: Simd<F = F>, const EXACT: bool>(s: S, r: &Soa, b: usize) -> GroupRay<F> {
        GroupRay {
            okx: s.load(&r.okx[b..]),
            oky: s.load(&r.oky[b..]),
            okz: s.load(&r.okz[b..]),
            sx: s.load(&r.sx[b..]),
            sy: s.load(&r.sy[b..]),
            sz: s.load(&r.sz[b..]),
            tmin: s.load(&r.tmin[b..]),
            edge: if EXACT { [s.load(&r.edge_rel[b..]), s.load(&r.edge_abs[b..])] } else { [s.splat(0.0); 2] },
        }
    }
}

/// Picks the (kx, ky, kz) components of a vertex per lane.
trait Pick<S: Simd> {
    fn pick(&self, s: S, v: &Vec3) -> (S::F, S::F, S::F);
}

/// All lanes share one permutation.
struct Uniform(usize, usize, usize);

impl<S: Simd> Pick<S> for Uniform {
    #[inline(always)]
    fn pick(&self, s: S, v: &Vec3) -> (S::F, S::F, S::F) {
        (s.splat(v[self.0]), s.splat(v[self.1]), s.splat(v[self.2]))
    }
}

/// Lanes differ: select per lane.
struct Mixed<M>([M; 6]);

impl<M> Mixed<M> {
    /// From a group's `Soa::perm_bits` (no closure: it would not be
    /// compiled with the kernel's target features).
    #[inline(always)]
    fn of<S: Simd<M = M>>(s: S, b: &[u32; 6]) -> Mixed<M> {
        Mixed([s.mask(b[0]), s.mask(b[1]), s.mask(b[2]), s.mask(b[3]), s.mask(b[4]), s.mask(b[5])])
    }
}

impl<S: Simd> Pick<S> for Mixed<S::M> {
    #[inline(always)]
    fn pick(&self, s: S, v: &Vec3) -> (S::F, S::F, S::F) {
        let xyz = [s.splat(v.x), s.splat(v.y), s.splat(v.z)];
        let m = &self.0;
        (pick3::<S>(m[0], m[1], &xyz), pick3::<S>(m[2], m[3], &xyz), pick3::<S>(m[4], m[5], &xyz))
    }
}

/// Exact mode's findings of one `woop_sheared` call.
pub struct Doubt<F> {
    /// Lanes whose answer rounding could have decided.
    pub lanes: u32,
    /// Per lane: the bound on t's error (lanes inside their edges).
    pub t_err: F,
}

impl<F: Float> Doubt<F> {
    #[inline(always)]
    pub fn new<S: Simd<F = F>>(s: S) -> Doubt<F> {
        Doubt { lanes: 0, t_err: s.splat(0.0) }
    }
}

/// A triangle of a leaf as exact mode settles a doubtful test of it: its
/// vertices, tie-break key (instance, primitive) and leaf index `i` in `blas`.
struct LeafTri<'a> {
    tri: &'a [Vec3; 3],
    instance: u32,
    primitive: u32,
    blas: &'a Blas,
    i: usize,
}

/// Exact mode: the lanes of a lane group where the f64 test of one
/// triangle leaves the answer unsettled (to be re-traced), skips the f32
/// hit, or takes a hit the f32 test did not find.
#[derive(Clone, Copy, Default)]
struct Verdicts {
    retrace: u32,
    skip: u32,
    take: u32,
}

/// Exact mode: the f64 verdicts on the doubtful tests `doubt` of `tri` by
/// the lanes of group `b..` (rays; the lanes in `cand` hit at its t, in an
/// interval up to `tmax`). Each lane meets one triangle at a time, so a hit
/// taken is simply the lane's new closest hit: a closest-hit query (`h`:
/// the lanes' closest hits so far) records it there (t, u, v, ids); an
/// any-hit query takes it as the lane's occluder. A taken hit passes the
/// alpha test first.
#[cold]
#[inline(never)]
fn unsettled(
    r: &Soa,
    b: usize,
    doubt: u32,
    cand: (u32, &[f32; 16]),
    tmax: &[f32; 16],
    tri: &LeafTri,
    accel: &Accel,
    mut h: Option<&mut Hits>,
) -> Verdicts {
    let mut out = Verdicts::default();
    for_bits(doubt, |k| {
        let i = b + k;
        let doubted = Doubted {
            tri: tri.tri,
            instance: tri.instance,
            primitive: tri.primitive,
            f32_hit: (cand.0 & (1 << k) != 0).then_some(cand.1[k]),
        };
        let closest = h.as_deref().filter(|h| h.inst[i] != u32::MAX).map(|h| ClosestHit {
            accel,
            instance: h.inst[i],
            primitive: h.prim[i],
            t: tmax[k],
        });
        match settle(&r.space, &r.world_rays[i], tmax[k], &doubted, closest.as_ref(), &|| r.pre(i)) {
            Settled::Stands => {}
            Settled::Skip => out.skip |= 1 << k,
            Settled::Take(hit) => {
                let mut doubt = false;
                if alpha_passes_doubting(accel, tri.blas, tri.i, hit.u, hit.v, Some(&mut doubt)) {
                    out.take |= 1 << k;
                    if let Some(h) = h.as_deref_mut() {
                        (h.t[i], h.u[i], h.v[i], h.inst[i], h.prim[i]) =
                            (hit.t, hit.u, hit.v, tri.instance, tri.primitive);
                    }
                } else {
                    // An f32 miss the f64 test finds hit and the alpha test rejects.
                    out.skip |= 1 << k;
                }
                out.retrace |= (doubt as u32) << k;
            }
            Settled::Retrace => out.retrace |= 1 << k,
        }
    });
    out
}

/// The lanes of the group at `b` that exact mode has flagged already.
#[inline(always)]
fn flagged(h: &Hits, b: usize, lanes: usize) -> u32 {
    let mut bits = 0;
    for (k, &u) in h.uncertain[b..b + lanes].iter().enumerate() {
        bits |= (u as u32) << k;
    }
    bits
}

/// Lanes hit in the interval, and their t, u, v.
pub(crate) type Candidates<S> = (<S as Simd>::M, <S as Simd>::F, <S as Simd>::F, <S as Simd>::F);

/// The watertight test of one triangle against the lanes in `active`:
/// the lanes hit in `[tmin, tmax]`, and t, u, v. Per lane exactly
/// `triangle::intersect` (edge functions recomputed in f64 when zero).
#[inline(always)]
fn woop<S: Simd, P: Pick<S>, const EXACT: bool>(
    s: S,
    p: &P,
    r: &GroupRay<S::F>,
    tri: &[Vec3; 3],
    tmax: S::F,
    active: S::M,
    doubt: &mut Doubt<S::F>,
) -> Option<Candidates<S>> {
    let (a0, a1, a2) = p.pick(s, &tri[0]);
    let (b0, b1, b2) = p.pick(s, &tri[1]);
    let (c0, c1, c2) = p.pick(s, &tri[2]);
    let rel = [
        [a0 - r.okx, a1 - r.oky, a2 - r.okz],
        [b0 - r.okx, b1 - r.oky, b2 - r.okz],
        [c0 - r.okx, c1 - r.oky, c2 - r.okz],
    ];
    woop_sheared::<S, EXACT>(s, rel, [r.sx, r.sy, r.sz], r.tmin, tmax, active, r.edge, doubt)
}

/// The watertight test on the three vertices relative to the ray origin,
/// in the ray's (kx, ky, kz) order, with its shear `[sx, sy, sz]`: the
/// lanes hit in `[tmin, tmax]`, and t, u, v, or None when no active lane's
/// edge functions agree in sign. Per lane exactly the operations of
/// `triangle::intersect`, in its order, whatever a lane holds (a ray of a
/// packet or a triangle of a leaf).
///
/// `EXACT` (exact mode; `edge`: the lanes' `EdgeError` rel and abs): sets
/// the bits of `doubt.lanes` for the active lanes whose answer rounding
/// could have decided, by the checks of `EdgeError::near_edge` and
/// `near_interval`, lane by lane, and stores the lanes' t error bound in
/// `doubt.t_err`. Without, `edge` and `doubt` are unused and compiled away.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn woop_sheared<S: Simd, const EXACT: bool>(
    s: S,
    rel: [[S::F; 3]; 3],
    [sx, sy, sz]: [S::F; 3],
    tmin: S::F,
    tmax: S::F,
    active: S::M,
    [er, ea]: [S::F; 2],
    doubt: &mut Doubt<S::F>,
) -> Option<Candidates<S>> {
    let [a, b, c] = rel;
    let ax = a[0] - sx * a[2];
    let ay = a[1] - sy * a[2];
    let bx = b[0] - sx * b[2];
    let by = b[1] - sy * b[2];
    let cx = c[0] - sx * c[2];
    let cy = c[1] - sy * c[2];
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
    // Exact mode: `EdgeError::near_edge` per lane (no closure: it would
    // not be compiled with the kernel's target features).
    let mut edge_bound = zero;
    if EXACT {
        let m = ax.abs().max(ay.abs()).max(bx.abs()).max(by.abs()).max(cx.abs()).max(cy.abs());
        let zm = a[2].abs().max(b[2].abs()).max(c[2].abs());
        edge_bound = m * (er * (m + zm) + ea);
        doubt.lanes |= active.and_not(u.abs().min(v.abs()).min(w.abs()).gt(edge_bound)).bits();
    }
    let neg = u.lt(zero) | v.lt(zero) | w.lt(zero);
    let pos = u.gt(zero) | v.gt(zero) | w.gt(zero);
    let inside = active.and_not(neg & pos);
    if !inside.any() {
        return None;
    }
    let det = u + v + w;
    let az = sz * a[2];
    let bz = sz * b[2];
    let cz = sz * c[2];
    let t_scaled = u * az + v * bz + w * cz;
    let inv_det = s.splat(1.0) / det;
    let t = t_scaled * inv_det;
    let solid = inside.and_not(det.eq(zero));
    if EXACT {
        // `EdgeError::near_interval` per lane.
        let depth = az.abs().max(bz.abs()).max(cz.abs());
        let spread = az.max(bz).max(cz) - az.min(bz).min(cz);
        let err = s.splat(T_DOUBT) * depth + s.splat(3.0) * edge_bound / det.abs() * spread + ea * sz.abs();
        let near_tmin = (t - tmin).abs().gt(err);
        let near_tmax = (t - tmax).abs().gt(s.splat(2.0) * err);
        doubt.lanes |= (solid.and_not(near_tmin) | solid.and_not(near_tmax)).bits();
        doubt.t_err = err;
    }
    let ok = solid & t.ge(tmin) & t.le(tmax);
    Some((ok, t, v * inv_det, w * inv_det))
}

/// The f64 recomputation of the edge functions that came out exactly zero
/// (lanes in `bits`), as `triangle::intersect` does.
#[cold]
#[inline(never)]
fn edges_f64(bits: u32, e: &[[f32; 16]; 6], u: &mut [f32; 16], v: &mut [f32; 16], w: &mut [f32; 16]) {
    let f = |ax: f32, ay: f32, bx: f32, by: f32| (ax as f64 * by as f64 - ay as f64 * bx as f64) as f32;
    for_bits(bits, |k| {
        let (ax, ay, bx, by, cx, cy) = (e[0][k], e[1][k], e[2][k], e[3][k], e[4][k], e[5][k]);
        if u[k] == 0.0 {
            u[k] = f(cx, cy, bx, by);
        }
        if v[k] == 0.0 {
            v[k] = f(ax, ay, cx, cy);
        }
        if w[k] == 0.0 {
            w[k] = f(bx, by, ax, ay);
        }
    });
}

/// Closest hits of the lanes of group `g` set in `active` against leaf
/// triangles `first..first + count` of `blas` (instance `inst`). Updates
/// `hits` (t, u, v, ids, tcull); returns the lanes whose hit changed.
#[inline(always)]
pub fn leaf_closest<S: Simd>(
    s: S,
    r: &Soa,
    g: usize,
    active: u32,
    accel: &Accel,
    blas: &Blas,
    inst: u32,
    first: usize,
    count: usize,
    h: &mut Hits,
) -> u32 {
    let changed = if r.exact {
        leaf_closest_as::<S, true>(s, r, g, active, accel, blas, inst, first, count, h)
    } else {
        leaf_closest_as::<S, false>(s, r, g, active, accel, blas, inst, first, count, h)
    };
    h.count_tris(g, S::LANES, active, count as u32);
    changed
}

/// [`leaf_closest`] compiled with (`EXACT`) or without exact mode's checks.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn leaf_closest_as<S: Simd, const EXACT: bool>(
    s: S,
    r: &Soa,
    g: usize,
    active: u32,
    accel: &Accel,
    blas: &Blas,
    inst: u32,
    first: usize,
    count: usize,
    h: &mut Hits,
) -> u32 {
    let b = g * S::LANES;
    let ray = GroupRay::load::<S, EXACT>(s, r, b);
    let act = s.mask(active);
    match r.gperm[g] {
        MIXED => {
            let p = Mixed::of(s, &r.perm_bits[g]);
            leaf_closest_with::<S, _, EXACT>(s, &p, r, &ray, b, act, accel, blas, inst, first, count, h)
        }
        id => {
            let (kx, ky, kz) = PERMS[id as usize];
            leaf_closest_with::<S, _, EXACT>(
                s,
                &Uniform(kx, ky, kz),
                r,
                &ray,
                b,
                act,
                accel,
                blas,
                inst,
                first,
                count,
                h,
            )
        }
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn leaf_closest_with<S: Simd, P: Pick<S>, const EXACT: bool>(
    s: S,
    p: &P,
    r: &Soa,
    ray: &GroupRay<S::F>,
    b: usize,
    act: S::M,
    accel: &Accel,
    blas: &Blas,
    inst: u32,
    first: usize,
    count: usize,
    h: &mut Hits,
) -> u32 {
    let mut t = s.load(&h.t[b..]);
    let mut u = s.load(&h.u[b..]);
    let mut v = s.load(&h.v[b..]);
    let mut changed = 0u32;
    let alpha = !blas.alpha_index.is_empty();
    // Exact mode: lanes flagged already are not settled (nor counted) again.
    let mut uncertain = if EXACT { flagged(h, b, S::LANES) } else { 0 };
    for i in first..first + count {
        let mut doubt = Doubt::new(s);
        let cand = woop::<S, P, EXACT>(s, p, ray, &blas.triangles[i], t, act, &mut doubt);
        // Exact mode: the lanes whose f64 verdict skips the triangle, or took it.
        let (mut skip, mut taken) = (0, 0);
        if EXACT && doubt.lanes & !uncertain != 0 {
            let (hit, ct) = cand.map_or((0, [0.0; 16]), |c| (c.0.bits(), c.1.to_array()));
            let (primitive, tri) = (blas.primitive_ids[i], &blas.triangles[i]);
            let tri = LeafTri { tri, instance: inst, primitive, blas, i };
            let f = unsettled(r, b, doubt.lanes & !uncertain, (hit, &ct), &t.to_array(), &tri, accel, Some(h));
            (uncertain, skip, taken) = (uncertain | f.retrace, f.skip, f.take);
            if taken != 0 {
                // Recorded in `h` already: the running values follow.
                let m = s.mask(taken);
                t = S::F::select(m, s.load(&h.t[b..]), t);
                u = S::F::select(m, s.load(&h.u[b..]), u);
                v = S::F::select(m, s.load(&h.v[b..]), v);
                changed |= taken;
            }
        }
        let Some((ok, tt, uu, vv)) = cand else { continue };
        if !ok.any() {
            continue;
        }
        let prim = blas.primitive_ids[i];
        let mut win = (ok & tt.lt(t)).bits();
        let ties = (ok & tt.eq(t)).bits();
        if ties != 0 {
            let key = ((inst as u64) << 32) | prim as u64;
            for_bits(ties, |k| {
                let old = ((h.inst[b + k] as u64) << 32) | h.prim[b + k] as u64;
                if key < old {
                    win |= 1 << k;
                }
            });
        }
        if EXACT {
            win &= !(skip | taken);
        }
        if alpha && blas.alpha_index[i] != u32::MAX && win != 0 {
            let (ua, va) = (uu.to_array(), vv.to_array());
            for_bits(win, |k| {
                let mut doubt = uncertain & (1 << k) != 0;
                if !alpha_passes_doubting(accel, blas, i, ua[k], va[k], EXACT.then_some(&mut doubt)) {
                    win &= !(1 << k);
                }
                uncertain |= (doubt as u32) << k;
            });
        }
        if win == 0 {
            continue;
        }
        let m = s.mask(win);
        t = S::F::select(m, tt, t);
        u = S::F::select(m, uu, u);
        v = S::F::select(m, vv, v);
        for_bits(win, |k| {
            h.inst[b + k] = inst;
            h.prim[b + k] = prim;
        });
        changed |= win;
    }
    if EXACT {
        for_bits(uncertain, |k| h.uncertain[b + k] = true);
    }
    if changed != 0 {
        t.store(&mut h.t[b..]);
        u.store(&mut h.u[b..]);
        v.store(&mut h.v[b..]);
        let tc = t + t.abs() * s.splat(SLAB_PAD);
        let old = s.load(&h.tcull[b..]);
        S::F::select(s.mask(changed), tc, old).store(&mut h.tcull[b..]);
    }
    changed
}

/// Occlusion of the lanes of group `g` set in `active` by leaf triangles
/// `first..first + count` of `blas`: the lanes found occluded.
#[inline(always)]
pub fn leaf_any<S: Simd>(
    s: S,
    r: &Soa,
    g: usize,
    active: u32,
    accel: &Accel,
    blas: &Blas,
    first: usize,
    count: usize,
    h: &mut Hits,
) -> u32 {
    let found = if r.exact {
        leaf_any_as::<S, true>(s, r, g, active, accel, blas, first, count, h)
    } else {
        leaf_any_as::<S, false>(s, r, g, active, accel, blas, first, count, h)
    };
    h.count_tris(g, S::LANES, active, count as u32);
    for_bits(found, |k| h.occluded[g * S::LANES + k] = true);
    found
}

/// [`leaf_any`] compiled with (`EXACT`) or without exact mode's checks.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn leaf_any_as<S: Simd, const EXACT: bool>(
    s: S,
    r: &Soa,
    g: usize,
    active: u32,
    accel: &Accel,
    blas: &Blas,
    first: usize,
    count: usize,
    h: &mut Hits,
) -> u32 {
    let b = g * S::LANES;
    let ray = GroupRay::load::<S, EXACT>(s, r, b);
    let tmax = s.load(&r.tmax[b..]);
    // Exact mode: lanes flagged already are not settled (nor counted) again.
    let mut uncertain = if EXACT { flagged(h, b, S::LANES) } else { 0 };
    let found = match r.gperm[g] {
        MIXED => {
            let p = Mixed::of(s, &r.perm_bits[g]);
            leaf_any_with::<S, _, EXACT>(s, &p, r, b, &ray, tmax, active, accel, blas, first, count, &mut uncertain)
        }
        id => {
            let (kx, ky, kz) = PERMS[id as usize];
            let p = Uniform(kx, ky, kz);
            leaf_any_with::<S, _, EXACT>(s, &p, r, b, &ray, tmax, active, accel, blas, first, count, &mut uncertain)
        }
    };
    if EXACT {
        for_bits(uncertain, |k| h.uncertain[b + k] = true);
    }
    found
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn leaf_any_with<S: Simd, P: Pick<S>, const EXACT: bool>(
    s: S,
    p: &P,
    r: &Soa,
    b: usize,
    ray: &GroupRay<S::F>,
    tmax: S::F,
    mut active: u32,
    accel: &Accel,
    blas: &Blas,
    first: usize,
    count: usize,
    uncertain: &mut u32,
) -> u32 {
    let mut found = 0u32;
    let alpha = !blas.alpha_index.is_empty();
    for i in first..first + count {
        let mut doubt = Doubt::new(s);
        let cand = woop::<S, P, EXACT>(s, p, ray, &blas.triangles[i], tmax, s.mask(active), &mut doubt);
        // Exact mode: the lanes whose f64 verdict skips the triangle.
        let mut skip = 0;
        if EXACT && doubt.lanes & !*uncertain != 0 {
            let (hit, ct) = cand.map_or((0, [0.0; 16]), |c| (c.0.bits(), c.1.to_array()));
            // Any-hit: no closest hit to order against (the key is unused).
            let (primitive, tri) = (blas.primitive_ids[i], &blas.triangles[i]);
            let tri = LeafTri { tri, instance: u32::MAX, primitive, blas, i };
            let f = unsettled(r, b, doubt.lanes & !*uncertain, (hit, &ct), &tmax.to_array(), &tri, accel, None);
            (*uncertain, skip) = (*uncertain | f.retrace, f.skip);
            // An f32 miss the f64 test takes: occluded.
            found |= f.take;
            active &= !f.take;
        }
        let Some((ok, _, uu, vv)) = cand else { continue };
        let mut hit = ok.bits() & !skip;
        if hit == 0 {
            continue;
        }
        if alpha && blas.alpha_index[i] != u32::MAX {
            let (ua, va) = (uu.to_array(), vv.to_array());
            for_bits(hit, |k| {
                let mut doubt = *uncertain & (1 << k) != 0;
                if !alpha_passes_doubting(accel, blas, i, ua[k], va[k], EXACT.then_some(&mut doubt)) {
                    hit &= !(1 << k);
                }
                *uncertain |= (doubt as u32) << k;
            });
        }
        found |= hit;
        active &= !hit;
        if active == 0 {
            break;
        }
    }
    found
}

/// The child to visit first: the one nearer along the axis that separates
/// the children's centres most, given the rays' overall direction.
#[inline(always)]
pub fn near_first(nodes: &[Node], left: u32, dir: Vec3) -> (u32, u32) {
    let (l, r) = (&nodes[left as usize], &nodes[left as usize + 1]);
    let c = Vec3::from(r.min) + Vec3::from(r.max) - Vec3::from(l.min) - Vec3::from(l.max);
    let a = c.abs();
    let axis = if a.x >= a.y && a.x >= a.z {
        0
    } else if a.y >= a.z {
        1
    } else {
        2
    };
    if (c[axis] >= 0.0) == (dir[axis] >= 0.0) {
        (left, left + 1)
    } else {
        (left + 1, left)
    }
}

#[cfg(test)]
mod tests {
    use glam::{Affine3A, Quat};

    use super::*;
    use crate::geom::Aabb;
    use crate::simd::soft::Soft8;

    /// An object-space fill gives every lane `EdgeError::object` of its
    /// world origin, bit for bit, and its world ray.
    #[test]
    fn object_lanes_have_the_scalar_edge_error() {
        let transforms = [
            Affine3A::from_translation(Vec3::new(-13.7, 4.8, 1.8)),
            Affine3A::from_scale_rotation_translation(Vec3::splat(0.01), Quat::from_rotation_y(0.7), Vec3::X * 3.0),
            // An inverse so large that the bound overflows for the far origins.
            Affine3A::from_scale(Vec3::splat(1e-12)),
        ];
        let rays: Vec<Ray> = (0..21)
            .map(|i| {
                let o = Vec3::new(i as f32 * 1.7 - 9.0, (i * i) as f32 * 0.3, -(i as f32) * 1e3);
                let o = if i % 5 == 0 { o * 1e28 } else { o };
                Ray::new(o, Vec3::new(0.3, -1.0, 0.1 * i as f32), 0.0, f32::INFINITY)
            })
            .collect();
        let mut overflowed = 0;
        for m in transforms {
            let inst = AccelInstance::new(0, m, Aabb { min: Vec3::ZERO, max: Vec3::ONE });
            let mut world = Soa { exact: true, ..Soa::default() };
            world.resize(rays.len(), Soft8::LANES);
            world.resize_world_rays();
            for (i, r) in rays.iter().enumerate() {
                (world.ox[i], world.oy[i], world.oz[i]) = (r.origin.x, r.origin.y, r.origin.z);
                world.world_rays[i] = *r;
            }
            let mut object = Soa::default();
            let all = vec![u32::MAX; world.groups()];
            object.fill_object(Soft8, &world, &inst, &all, 0, world.groups() - 1);
            for (i, r) in rays.iter().enumerate() {
                let e = EdgeError::object(&inst, r.origin);
                assert_eq!(
                    (object.edge_rel[i].to_bits(), object.edge_abs[i].to_bits()),
                    (e.rel.to_bits(), e.abs.to_bits())
                );
                assert_eq!(object.world_rays[i], *r);
                overflowed += usize::from(e.abs == f32::INFINITY);
            }
        }
        assert!(overflowed > 0 && overflowed < rays.len(), "some bounds overflow, not all: {overflowed}");
    }
}
