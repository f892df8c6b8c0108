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
/// `Summary::perm` of a group whose lanes do not share one permutation.
pub const MIXED: u8 = u8::MAX;

/// A per-lane value of a [`Soa`]. The rows a box test reads come first,
/// then the triangle test's, so a group's working set is a few adjacent
/// cache lines.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Row {
    Ox,
    Oy,
    Oz,
    /// The reciprocal direction.
    Ix,
    Iy,
    Iz,
    /// The tmin of box tests, lowered by the cull slack as `single` does (a
    /// triangle whose true hit lies just before tmin may still come out
    /// inside the interval).
    TminBox,
    /// The TLAS box growth and the cull slack of both levels
    /// (`Accel::cull_allowance`; [`Hits::tcull`] includes the slack).
    Grow,
    Slack,
    /// The origin in the watertight test's (kx, ky, kz) order.
    Okx,
    Oky,
    Okz,
    /// The shear constants of the watertight test.
    Sx,
    Sy,
    Sz,
    Tmin,
    Tmax,
    /// Exact mode: the lane's [`EdgeError`] (rel, abs).
    EdgeRel,
    EdgeAbs,
    Dx,
    Dy,
    Dz,
    /// The shear axis kz, as 0.0, 1.0 or 2.0 (for gathers).
    Kzf,
}

impl Row {
    /// Rows per lane.
    pub const COUNT: usize = Row::Kzf as usize + 1;
}

/// What the kernels know of one lane group as a whole.
#[derive(Clone, Copy, Default)]
pub struct Summary {
    /// The permutation all its lanes share, or [`MIXED`].
    pub perm: u8,
    /// Lanes with kx == 0, kx == 1, ky == 0, ky == 1, kz == 0, kz == 1.
    pub perm_bits: [u32; 6],
    /// Lanes that need the robust slab path (`RayPre::robust`).
    pub robust: u32,
}

/// Rays in structure-of-arrays form with their precomputed constants,
/// stored group by group: group `g` is one block of `Row::COUNT * L` floats
/// (`L` lanes per group), row `r` at `r * L` in it. A kernel checks the
/// bounds of a group once ([`Soa::group`]) and reads its rows at fixed
/// offsets, instead of checking every row's array.
#[derive(Default)]
pub struct Soa {
    /// Lanes in use.
    pub n: usize,
    /// Group width this was filled for.
    pub lanes: usize,
    /// The rows, group by group.
    rows: Vec<f32>,
    /// Permutation id per lane (see [`PERMS`]).
    pub perm: Vec<u8>,
    /// Per group.
    pub summary: Vec<Summary>,
    /// Some lane needs the robust slab path.
    pub any_robust: bool,
    /// Largest [`Row::Grow`] of the lanes.
    pub grow_max: f32,
    /// Sum of the directions of the lanes filled (child ordering, frustum axis).
    pub dir_sum: Vec3,
    /// Exact mode: the triangle tests report doubtful answers, with each
    /// lane's [`EdgeError`] ([`Row::EdgeRel`], [`Row::EdgeAbs`]). Set by
    /// the fills (their `EXACT`).
    pub exact: bool,
    /// Exact mode: each lane's world-space ray, and the space the lanes'
    /// rays are in, for settling a doubtful test in f64 on the spot as the
    /// reference computes it (`crate::exact::settle`).
    pub world_rays: Vec<Ray>,
    pub space: Space,
}

/// The rows and summary of one lane group of a [`Soa`], bounds-checked once.
#[derive(Clone, Copy)]
pub struct Group<'a, S: Simd> {
    s: S,
    /// Exactly `Row::COUNT * S::LANES` floats, so every row's load at its
    /// constant offset is in bounds by construction (no check left).
    rows: &'a [f32],
    pub summary: &'a Summary,
}

impl<S: Simd> Group<'_, S> {
    /// The lanes of `row`.
    #[inline(always)]
    pub fn get(&self, row: Row) -> S::F {
        self.s.load(&self.rows[row as usize * S::LANES..])
    }

    /// The origins and the directions.
    #[inline(always)]
    pub fn origin(&self) -> [S::F; 3] {
        [self.get(Row::Ox), self.get(Row::Oy), self.get(Row::Oz)]
    }

    #[inline(always)]
    pub fn dir(&self) -> [S::F; 3] {
        [self.get(Row::Dx), self.get(Row::Dy), self.get(Row::Dz)]
    }
}

/// One lane group's rows, for filling.
struct GroupMut<'a, S: Simd> {
    rows: &'a mut [f32],
    _s: S,
}

impl<S: Simd> GroupMut<'_, S> {
    #[inline(always)]
    fn set(&mut self, row: Row, v: S::F) {
        v.store(&mut self.rows[row as usize * S::LANES..]);
    }
}

impl Soa {
    /// Room for `n` lanes in groups of `lanes`. The rows keep what they
    /// held (not cleared: a fill writes every row it and the kernels read,
    /// for every group it fills, and clearing was a tenth of a packet's cost).
    fn resize(&mut self, n: usize, lanes: usize) {
        let cap = n.div_ceil(MAX_LANES) * MAX_LANES + MAX_LANES;
        let groups = cap / lanes;
        self.n = n;
        self.lanes = lanes;
        self.rows.resize(cap * Row::COUNT, 0.0);
        self.perm.resize(cap, 0);
        self.summary.resize(groups, Summary::default());
        self.dir_sum = Vec3::ZERO;
        self.grow_max = 0.0;
        self.any_robust = false;
    }

    /// Exact mode: room for every lane's world ray (the scratch may have
    /// been sized by a batch without exact mode).
    fn resize_world_rays(&mut self) {
        if self.exact && self.world_rays.len() != self.perm.len() {
            self.world_rays.resize(self.perm.len(), Ray::new(Vec3::ZERO, Vec3::Z, 0.0, 0.0));
        }
    }

    /// Number of lane groups covering `n` lanes.
    #[inline]
    pub fn groups(&self) -> usize {
        self.n.div_ceil(self.lanes)
    }

    /// Lanes the rows have room for (a multiple of any group width).
    #[inline]
    pub fn capacity(&self) -> usize {
        self.perm.len()
    }

    /// Groups the rows have room for.
    #[inline]
    pub fn group_capacity(&self) -> usize {
        self.summary.len()
    }

    /// Group `g` (of `S::LANES` lanes: the width this was filled for).
    #[inline(always)]
    pub fn group<S: Simd>(&self, s: S, g: usize) -> Group<'_, S> {
        debug_assert_eq!(self.lanes, S::LANES, "filled for another width");
        let size = Row::COUNT * S::LANES;
        Group { s, rows: &self.rows[g * size..][..size], summary: &self.summary[g] }
    }

    /// Groups `g0..g1`, bounds-checked once for the whole range.
    #[inline(always)]
    pub fn group_range<S: Simd>(
        &self,
        s: S,
        g0: usize,
        g1: usize,
    ) -> impl DoubleEndedIterator<Item = Group<'_, S>> + ExactSizeIterator {
        debug_assert_eq!(self.lanes, S::LANES, "filled for another width");
        let size = Row::COUNT * S::LANES;
        let rows = self.rows[g0 * size..g1 * size].chunks_exact(size);
        rows.zip(&self.summary[g0..g1]).map(move |(rows, summary)| Group { s, rows, summary })
    }

    #[inline(always)]
    fn group_mut<S: Simd>(&mut self, s: S, g: usize) -> GroupMut<'_, S> {
        debug_assert_eq!(self.lanes, S::LANES, "filled for another width");
        let size = Row::COUNT * S::LANES;
        GroupMut { rows: &mut self.rows[g * size..][..size], _s: s }
    }

    /// Where lane `i`'s `row` is stored.
    #[inline]
    fn at(&self, row: Row, i: usize) -> usize {
        let l = self.lanes;
        (i / l * Row::COUNT + row as usize) * l + i % l
    }

    /// Lane `i`'s `row` (scalar paths).
    #[inline]
    pub fn lane(&self, row: Row, i: usize) -> f32 {
        self.rows[self.at(row, i)]
    }

    /// `rows` of the lanes `lanes[..S::LANES]`, gathered.
    #[inline(always)]
    pub fn gather<S: Simd, const K: usize>(&self, s: S, rows: [Row; K], lanes: &[u32]) -> [S::F; K] {
        debug_assert_eq!(self.lanes, S::LANES, "filled for another width");
        let l = S::LANES;
        // Each lane's index in its group's first row.
        let mut idx = [0u32; MAX_LANES];
        for (d, &i) in idx.iter_mut().zip(&lanes[..l]) {
            let i = i as usize;
            *d = (i / l * Row::COUNT * l + i % l) as u32;
        }
        // A loop, not `map`: closures do not inherit target features.
        let mut out = [s.splat(0.0); K];
        for (o, row) in out.iter_mut().zip(rows) {
            *o = s.gather(&self.rows[row as usize * l..], &idx);
        }
        out
    }

    /// Fills lanes with `rays[order[i]]` (all rays when `order` is None) in
    /// world space; sets `alive` (one word per group) to the lanes that can
    /// hit anything and `hits` to their initial state. Invalid rays, and rays
    /// whose padded tmax is NaN (tmax = -inf, which `single` never traverses),
    /// are dead from the start. `EXACT`: for exact mode (the kernels'
    /// `EXACT` must match).
    #[inline(always)]
    pub fn fill_world<S: Simd, const EXACT: bool>(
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
        self.exact = EXACT;
        self.resize(n, lanes);
        self.resize_world_rays();
        self.space = Space::default();
        alive.clear();
        alive.resize(self.group_capacity(), 0);
        hits.reset(self.capacity());
        let mut sum = Vec3::ZERO;
        // The rows a ray gives, in this order.
        use Row::*;
        const GIVEN: [Row; 13] = [Ox, Oy, Oz, Dx, Dy, Dz, Tmin, Tmax, Grow, Slack, TminBox, EdgeRel, EdgeAbs];
        for g in 0..n.div_ceil(lanes) {
            // The group's rows as the rays give them (dead lanes: zero).
            let mut f = [[0f32; MAX_LANES]; GIVEN.len()];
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
                sum += d;
                hits.t[i] = ray.tmax;
                let (grow, slack) = accel.cull_allowance(ray);
                hits.tcull[i] = pad_up(ray.tmax) + slack;
                let grow = if tlas { grow } else { 0.0 };
                self.grow_max = self.grow_max.max(grow);
                let (rel, abs) = if EXACT { (EdgeError::WORLD.rel, EdgeError::WORLD.abs) } else { (0.0, 0.0) };
                if EXACT {
                    self.world_rays[i] = *ray;
                }
                let given = [o.x, o.y, o.z, d.x, d.y, d.z, ray.tmin, ray.tmax, grow, slack, ray.tmin - slack, rel, abs];
                for (row, x) in f.iter_mut().zip(given) {
                    row[k] = x;
                }
            }
            alive[g] = bits;
            let [o0, o1, o2, d0, d1, d2, tmin, tmax, rest @ ..] = &f;
            let o = [s.load(o0), s.load(o1), s.load(o2)];
            let d = [s.load(d0), s.load(d1), s.load(d2)];
            precompute(s, self, g, o, d, s.load(tmin), s.load(tmax), bits);
            let mut grp = self.group_mut(s, g);
            for (&row, x) in GIVEN[8..].iter().zip(rest) {
                grp.set(row, s.load(x));
            }
        }
        self.dir_sum = sum;
    }

    /// Fills the lanes of groups `g0..=g1` set in `act` with the object-space
    /// rays of `inst`: exactly `RayPre::new(&inst.to_object(ray))` (glam's
    /// `transform_point3`/`transform_vector3` operation by operation) of the
    /// world rays in `world` (filled with the same `EXACT`).
    #[inline(always)]
    pub fn fill_object<S: Simd, const EXACT: bool>(
        &mut self,
        s: S,
        world: &Soa,
        inst: &AccelInstance,
        act: &[u32],
        g0: usize,
        g1: usize,
    ) {
        debug_assert_eq!(world.exact, EXACT, "filled for the other mode");
        self.exact = EXACT;
        if self.n != world.n || self.lanes != S::LANES || self.capacity() != world.capacity() {
            self.resize(world.n, S::LANES);
        }
        self.resize_world_rays();
        if EXACT {
            self.space = Space::of(inst);
        }
        let m = &inst.world_to_object;
        let (xa, ya, za, t) = (m.matrix3.x_axis, m.matrix3.y_axis, m.matrix3.z_axis, m.translation);
        for g in g0..=g1 {
            let w = world.group(s, g);
            let ([ox, oy, oz], [dx, dy, dz]) = (w.origin(), w.dir());
            let mut o = [ox; 3];
            for c in 0..3 {
                o[c] = s.splat(xa[c]) * ox + s.splat(ya[c]) * oy + s.splat(za[c]) * oz + s.splat(t[c]);
            }
            if inst.translation && w.summary.robust & act[g] == 0 {
                translate(s, self, world, g, o, act[g]);
            } else {
                let mut d = [dx; 3];
                for c in 0..3 {
                    d[c] = s.splat(xa[c]) * dx + s.splat(ya[c]) * dy + s.splat(za[c]) * dz;
                }
                precompute(s, self, g, o, d, w.get(Row::Tmin), w.get(Row::Tmax), act[g]);
            }
            let mut grp = self.group_mut(s, g);
            grp.set(Row::Slack, w.get(Row::Slack));
            grp.set(Row::TminBox, w.get(Row::TminBox));
            if EXACT {
                self.set_exact(s, inst, g, [ox, oy, oz]);
                let b = g * S::LANES;
                self.world_rays[b..b + S::LANES].copy_from_slice(&world.world_rays[b..b + S::LANES]);
            }
        }
        // The sum of the transformed directions (the map is linear).
        self.dir_sum = inst.world_to_object.transform_vector3(world.dir_sum);
    }

    /// Fills lanes `0..lanes.len()` with the world lanes `lanes` of
    /// `world`, in the object space of `inst` (as `fill_object`), compacted.
    #[inline(always)]
    pub fn fill_gathered<S: Simd, const EXACT: bool>(
        &mut self,
        s: S,
        world: &Soa,
        inst: &AccelInstance,
        lanes: &[u32],
    ) {
        let n = lanes.len();
        debug_assert_eq!(world.exact, EXACT, "filled for the other mode");
        self.exact = EXACT;
        self.resize(n, S::LANES);
        self.resize_world_rays();
        if EXACT {
            self.space = Space::of(inst);
        }
        let m = &inst.world_to_object;
        let (xa, ya, za, t) = (m.matrix3.x_axis, m.matrix3.y_axis, m.matrix3.z_axis, m.translation);
        for g in 0..n.div_ceil(S::LANES) {
            let b = g * S::LANES;
            let cnt = S::LANES.min(n - b);
            let mut idx = [lanes[b]; MAX_LANES];
            idx[..cnt].copy_from_slice(&lanes[b..b + cnt]);
            use Row::*;
            let rows = [Ox, Oy, Oz, Dx, Dy, Dz, Tmin, Tmax, Slack, TminBox];
            let [ox, oy, oz, dx, dy, dz, tmin, tmax, slack, tmin_box] = world.gather(s, rows, &idx);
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
            let mut grp = self.group_mut(s, g);
            grp.set(Slack, slack);
            grp.set(TminBox, tmin_box);
            if EXACT {
                self.set_exact(s, inst, g, [ox, oy, oz]);
                for (k, &i) in lanes[b..b + cnt].iter().enumerate() {
                    self.world_rays[b + k] = world.world_rays[i as usize];
                }
            }
        }
        self.dir_sum = inst.world_to_object.transform_vector3(world.dir_sum);
    }

    /// Exact mode: the [`EdgeError`] in `inst`'s space of the lanes of group
    /// `g`, whose world origins are `o`: `EdgeError::object` lane by lane,
    /// with the same operations.
    #[inline(always)]
    fn set_exact<S: Simd>(&mut self, s: S, inst: &AccelInstance, g: usize, o: [S::F; 3]) {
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
        let mut grp = self.group_mut(s, g);
        grp.set(Row::EdgeRel, rel);
        grp.set(Row::EdgeAbs, abs);
    }

    /// The scalar constants of lane `i` (for scalar fallbacks).
    pub fn pre(&self, i: usize) -> RayPre {
        let p = PERMS[self.perm[i] as usize];
        let lane = |row: Row| self.lane(row, i);
        let inv_dir = Vec3::new(lane(Row::Ix), lane(Row::Iy), lane(Row::Iz));
        RayPre {
            origin: Vec3::new(lane(Row::Ox), lane(Row::Oy), lane(Row::Oz)),
            dir: Vec3::new(lane(Row::Dx), lane(Row::Dy), lane(Row::Dz)),
            inv_dir,
            tmin: lane(Row::Tmin),
            tmax: lane(Row::Tmax),
            kx: p.0,
            ky: p.1,
            kz: p.2,
            sx: lane(Row::Sx),
            sy: lane(Row::Sy),
            sz: lane(Row::Sz),
            robust: !inv_dir.is_finite(),
            edge: self.exact.then(|| EdgeError { rel: lane(Row::EdgeRel), abs: lane(Row::EdgeAbs) }),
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
    let mut grp = r.group_mut(s, g);
    grp.set(Row::Ox, o[0]);
    grp.set(Row::Oy, o[1]);
    grp.set(Row::Oz, o[2]);
    grp.set(Row::Dx, d[0]);
    grp.set(Row::Dy, d[1]);
    grp.set(Row::Dz, d[2]);
    grp.set(Row::Ix, inv[0]);
    grp.set(Row::Iy, inv[1]);
    grp.set(Row::Iz, inv[2]);
    grp.set(Row::Tmin, tmin);
    grp.set(Row::Tmax, tmax);
    grp.set(Row::Okx, pick3::<S>(kx0, kx1, &o));
    grp.set(Row::Oky, pick3::<S>(ky0, ky1, &o));
    grp.set(Row::Okz, pick3::<S>(m0, m1, &o));
    grp.set(Row::Sx, dkx / dkz);
    grp.set(Row::Sy, dky / dkz);
    grp.set(Row::Sz, one / dkz);
    grp.set(Row::Kzf, S::F::select(m0, zero, S::F::select(m1, one, s.splat(2.0))));
    let finite = inv[0].abs().lt(inf) & inv[1].abs().lt(inf) & inv[2].abs().lt(inf);
    let robust = (!finite).bits() & act;
    r.any_robust |= robust != 0;
    // Per lane kz * 2 + swapped (m0, m1, m2 are exclusive: kz = m1 + 2 m2).
    let (b1, b2, bs) = (m1.bits(), m2.bits(), sw.bits());
    let perm = &mut r.perm[b..b + S::LANES];
    for (k, p) in perm.iter_mut().enumerate() {
        *p = ((((b1 >> k) & 1) << 1) | (((b2 >> k) & 1) << 2) | ((bs >> k) & 1)) as u8;
    }
    let uniform = |bits: u32| bits & act == 0 || bits & act == act;
    let shared = if act == 0 {
        0
    } else if uniform(m0.bits()) && uniform(m1.bits()) && uniform(sw.bits()) {
        perm[act.trailing_zeros() as usize]
    } else {
        MIXED
    };
    let perm_bits = [kx0.bits(), kx1.bits(), ky0.bits(), ky1.bits(), m0.bits(), m1.bits()];
    r.summary[g] = Summary { perm: shared, perm_bits, robust };
}

/// [`precompute`] of group `g` of `world` moved into the object space of a
/// translation (new origins `o`), for lanes `act` whose reciprocals are all
/// finite: `transform_vector3` maps such a direction to itself bit for bit
/// (`AccelInstance::object_pre` says why), so every row that depends on the
/// direction alone is the world's, copied; only the origins are new.
#[inline(always)]
fn translate<S: Simd>(s: S, r: &mut Soa, world: &Soa, g: usize, o: [S::F; 3], act: u32) {
    let w = world.group(s, g);
    let pb = w.summary.perm_bits;
    let (kx0, kx1, ky0, ky1, m0, m1) =
        (s.mask(pb[0]), s.mask(pb[1]), s.mask(pb[2]), s.mask(pb[3]), s.mask(pb[4]), s.mask(pb[5]));
    let mut grp = r.group_mut(s, g);
    use Row::*;
    for row in [Dx, Dy, Dz, Ix, Iy, Iz, Sx, Sy, Sz, Kzf, Tmin, Tmax] {
        grp.set(row, w.get(row));
    }
    grp.set(Ox, o[0]);
    grp.set(Oy, o[1]);
    grp.set(Oz, o[2]);
    grp.set(Okx, pick3::<S>(kx0, kx1, &o));
    grp.set(Oky, pick3::<S>(ky0, ky1, &o));
    grp.set(Okz, pick3::<S>(m0, m1, &o));
    let b = g * S::LANES;
    r.perm[b..b + S::LANES].copy_from_slice(&world.perm[b..b + S::LANES]);
    // The world's shared permutation was taken over a superset of `act`
    // (lanes only retire), so it still holds for `act`.
    r.summary[g] = Summary { robust: w.summary.robust & act, ..*w.summary };
}

/// Per-lane results: the closest hit so far (or occlusion) and the cull distance.
#[derive(Default)]
pub struct Hits {
    pub t: Vec<f32>,
    /// The distance box tests cull by: `pad_up(t)` (closest hit) or
    /// `pad_up(tmax)` (occlusion) plus the lane's cull slack (`Row::Slack`),
    /// added once here rather than at every box test.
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

    /// Counts one node visit for every lane set in `act[g]` of the groups
    /// `g0..=g1`: one branch when work is not tracked, the count out of line.
    #[inline(always)]
    pub fn count_nodes_in(&mut self, act: &[u32], g0: usize, g1: usize, lanes: usize) {
        if self.track {
            self.add_nodes_in(act, g0, g1, lanes);
        }
    }

    #[cold]
    #[inline(never)]
    fn add_nodes_in(&mut self, act: &[u32], g0: usize, g1: usize, lanes: usize) {
        for (g, &bits) in act.iter().enumerate().take(g1 + 1).skip(g0) {
            add_bits(&mut self.nodes, g * lanes, bits, 1);
        }
    }

    /// Counts one node visit for every lane in `idx` (as [`Hits::count_nodes_in`]).
    #[inline(always)]
    pub fn count_nodes_of(&mut self, idx: &[u32]) {
        if self.track {
            self.add_nodes_of(idx);
        }
    }

    #[cold]
    #[inline(never)]
    fn add_nodes_of(&mut self, idx: &[u32]) {
        for &i in idx {
            self.nodes[i as usize] += 1;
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

/// The slab test of the lanes of group `r` against `node` with per-lane
/// cull distances `tcull`: the lanes that enter it, and their entry
/// distances. Per lane exactly [`super::slab`], from [`Row::TminBox`].
///
/// With `grow`, the box is first grown by a per-lane amount on every side,
/// as `tlas::grown` does (the TLAS allowance of `Accel::cull_allowance`).
///
/// `depth`: a BLAS box, tested as [`super::slab_depth`] (distance culling by
/// the entry along each lane's shear axis kz); else as [`super::slab`].
#[inline(always)]
pub fn slab_group<S: Simd>(
    s: S,
    r: &Group<S>,
    node: &Node,
    tcull: S::F,
    grow: Option<S::F>,
    depth: bool,
) -> (S::M, S::F) {
    slab_group_box(s, r, node.min, node.max, tcull, grow, depth)
}

/// [`slab_group`] of the box `lo`..`hi` (a child slot of a wide node).
#[inline(always)]
pub fn slab_group_box<S: Simd>(
    s: S,
    r: &Group<S>,
    lo: [f32; 3],
    hi: [f32; 3],
    tcull: S::F,
    grow: Option<S::F>,
    depth: bool,
) -> (S::M, S::F) {
    let inv = [r.get(Row::Ix), r.get(Row::Iy), r.get(Row::Iz)];
    let pb = &r.summary.perm_bits;
    let kz = if depth { Some((s.mask(pb[4]), s.mask(pb[5]))) } else { None };
    slab_core(s, r.origin(), inv, r.get(Row::TminBox), r.summary.robust, lo, hi, tcull, grow, kz)
}

/// As [`slab_group`] for the lanes `idx[..LANES]` of `r` (gathered).
#[inline(always)]
pub fn slab_gather<S: Simd>(
    s: S,
    r: &Soa,
    idx: &[u32],
    node: &Node,
    tcull: S::F,
    grow: Option<S::F>,
    depth: bool,
) -> (S::M, S::F) {
    use Row::*;
    let [ox, oy, oz, ix, iy, iz, tmin, kzf] = r.gather(s, [Ox, Oy, Oz, Ix, Iy, Iz, TminBox, Kzf], idx);
    let kz = if depth { Some((kzf.eq(s.splat(0.0)), kzf.eq(s.splat(1.0)))) } else { None };
    let mut robust = 0;
    if r.any_robust {
        for (k, &i) in idx[..S::LANES].iter().enumerate() {
            let (g, l) = (i as usize / S::LANES, i as usize % S::LANES);
            robust |= ((r.summary[g].robust >> l) & 1) << k;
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
    /// The cull slack (a new closest hit's cull distance, `Hits::tcull`).
    slack: F,
    /// Exact mode: the lanes' `EdgeError` (rel, abs); zero without.
    edge: [F; 2],
}

impl<F: Float> GroupRay<F> {
    /// The constants of group `r`; `EXACT`: with the lanes' `EdgeError`.
    #[inline(always)]
    fn load<S: Simd<F = F>, const EXACT: bool>(s: S, r: &Group<S>) -> GroupRay<F> {
        GroupRay {
            okx: r.get(Row::Okx),
            oky: r.get(Row::Oky),
            okz: r.get(Row::Okz),
            sx: r.get(Row::Sx),
            sy: r.get(Row::Sy),
            sz: r.get(Row::Sz),
            tmin: r.get(Row::Tmin),
            slack: r.get(Row::Slack),
            edge: if EXACT { [r.get(Row::EdgeRel), r.get(Row::EdgeAbs)] } else { [s.splat(0.0); 2] },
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
/// `EXACT`: with exact mode's checks (`r` filled for exact mode).
#[inline(always)]
pub fn leaf_closest<S: Simd, const EXACT: bool>(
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
    debug_assert_eq!(r.exact, EXACT, "filled for the other mode");
    h.count_tris(g, S::LANES, active, count as u32);
    let b = g * S::LANES;
    let grp = r.group(s, g);
    let ray = GroupRay::load::<S, EXACT>(s, &grp);
    let act = s.mask(active);
    match grp.summary.perm {
        MIXED => {
            let p = Mixed::of(s, &grp.summary.perm_bits);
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
        let tc = t + t.abs() * s.splat(SLAB_PAD) + ray.slack;
        let old = s.load(&h.tcull[b..]);
        S::F::select(s.mask(changed), tc, old).store(&mut h.tcull[b..]);
    }
    changed
}

/// Occlusion of the lanes of group `g` set in `active` by leaf triangles
/// `first..first + count` of `blas`: the lanes found occluded. `EXACT` as
/// for [`leaf_closest`].
#[inline(always)]
pub fn leaf_any<S: Simd, const EXACT: bool>(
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
    debug_assert_eq!(r.exact, EXACT, "filled for the other mode");
    h.count_tris(g, S::LANES, active, count as u32);
    let b = g * S::LANES;
    let grp = r.group(s, g);
    let ray = GroupRay::load::<S, EXACT>(s, &grp);
    let tmax = grp.get(Row::Tmax);
    // Exact mode: lanes flagged already are not settled (nor counted) again.
    let mut uncertain = if EXACT { flagged(h, b, S::LANES) } else { 0 };
    let found = match grp.summary.perm {
        MIXED => {
            let p = Mixed::of(s, &grp.summary.perm_bits);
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
    for_bits(found, |k| h.occluded[b + k] = true);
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
                for (row, x) in [(Row::Ox, r.origin.x), (Row::Oy, r.origin.y), (Row::Oz, r.origin.z)] {
                    let at = world.at(row, i);
                    world.rows[at] = x;
                }
                world.world_rays[i] = *r;
            }
            let mut object = Soa::default();
            let all = vec![u32::MAX; world.groups()];
            object.fill_object::<_, true>(Soft8, &world, &inst, &all, 0, world.groups() - 1);
            for (i, r) in rays.iter().enumerate() {
                let e = EdgeError::object(&inst, r.origin);
                assert_eq!(
                    (object.lane(Row::EdgeRel, i).to_bits(), object.lane(Row::EdgeAbs, i).to_bits()),
                    (e.rel.to_bits(), e.abs.to_bits())
                );
                assert_eq!(object.world_rays[i], *r);
                overflowed += usize::from(e.abs == f32::INFINITY);
            }
        }
        assert!(overflowed > 0 && overflowed < rays.len(), "some bounds overflow, not all: {overflowed}");
    }

    /// The fill of a translated instance, which copies the world lanes'
    /// direction rows where every reciprocal is finite, gives every lane
    /// exactly `RayPre::new` of its object-space ray.
    #[test]
    fn translated_lanes_have_the_object_rays_constants() {
        let s = Soft8;
        let inst = AccelInstance::new(0, Affine3A::from_translation(Vec3::new(-13.7, 4.8, 1.8)), Aabb::EMPTY);
        assert!(inst.translation && !inst.identity);
        // Lanes 0..8 have no zero direction component (their rows are
        // copied), lanes 8..16 some (signed zeros too: recomputed).
        let rays: Vec<Ray> = (0..16)
            .map(|i| {
                let f = i as f32;
                let d = match i {
                    0..=7 => Vec3::new(0.3 + f * 0.1, -1.0, 0.1 + f),
                    9 => Vec3::new(-0.0, -1.0, 0.5),
                    12 => Vec3::new(1e-40, 0.0, -2.0),
                    _ => Vec3::new(0.0, f - 10.0, 0.25),
                };
                Ray::new(Vec3::new(f * 1.7 - 9.0, f * f * 0.3, -f * 1e3), d, 1e-3 * f, 1e4)
            })
            .collect();
        let mut world = Soa::default();
        world.resize(rays.len(), Soft8::LANES);
        for g in 0..world.groups() {
            let lane = |c: fn(&Ray) -> f32| -> [f32; MAX_LANES] {
                std::array::from_fn(|k| rays.get(g * 8 + k).map_or(0.0, c))
            };
            let o = [lane(|r| r.origin.x), lane(|r| r.origin.y), lane(|r| r.origin.z)].map(|v| s.load(&v));
            let d = [lane(|r| r.dir.x), lane(|r| r.dir.y), lane(|r| r.dir.z)].map(|v| s.load(&v));
            let (tmin, tmax) = (s.load(&lane(|r| r.tmin)), s.load(&lane(|r| r.tmax)));
            precompute(s, &mut world, g, o, d, tmin, tmax, 0xff);
        }
        assert_eq!((world.summary[0].robust, world.summary[1].robust != 0), (0, true));
        let mut object = Soa::default();
        object.fill_object::<_, false>(s, &world, &inst, &[0xff, 0xff], 0, 1);
        let bits = |p: RayPre| {
            let v = [p.origin, p.dir, p.inv_dir].map(|v| v.to_array().map(f32::to_bits));
            (v, [p.tmin, p.tmax, p.sx, p.sy, p.sz].map(f32::to_bits), [p.kx, p.ky, p.kz], p.robust)
        };
        for (i, r) in rays.iter().enumerate() {
            assert_eq!(bits(object.pre(i)), bits(RayPre::new(&inst.to_object(r))), "lane {i}");
        }
    }
}
