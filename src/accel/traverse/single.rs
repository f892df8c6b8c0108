//! Single-ray traversal: one ray at a time through the 8-wide BVHs
//! (`accel::wide`), the TLAS then each entered instance's BLAS, every node
//! one SIMD test of its eight child boxes (`walk8`), nearest child first.
//! It is the reference every other mode is tested against.

use super::lanes::{Candidates, Doubt};
use super::tri8::{close_lanes, intersect_lanes, TriRay};
use super::walk8::{walk_below, BoxRay, BoxTest, Visit};
use super::{alpha_passes_doubting, pad_up};
use crate::accel::triangle::{EdgeError, RayPre, TriHit};
use crate::accel::wide::ChildRef;
use crate::accel::{Accel, Blas, Hit, Ray, RayCost};
use crate::exact::{settle, ClosestHit, Doubted, Settled, Space};
use crate::simd::{dispatch, Float, Kernel, Level, Mask, Simd};

/// The SIMD level single rays use at most: eight lanes test a node's eight
/// children at once (AVX-512 would leave half of each vector idle).
fn level(asked: Level) -> Level {
    asked.min(Level::Avx2)
}

/// The closest hit of one ray, with the best SIMD level of this CPU.
pub fn closest(accel: &Accel, ray: &Ray) -> (Hit, RayCost) {
    let mut out = [(Hit::MISS, RayCost::default())];
    let rays = std::slice::from_ref(ray);
    dispatch(level(Level::best()), Closest::<false> { accel, rays, out: Out::Both(&mut out) });
    out[0]
}

/// Whether anything blocks the ray in [tmin, tmax].
pub fn occluded(accel: &Accel, ray: &Ray) -> (bool, RayCost) {
    let mut out = [(false, RayCost::default())];
    let rays = std::slice::from_ref(ray);
    dispatch(level(Level::best()), Occluded::<false> { accel, rays, out: Out::Both(&mut out) });
    out[0]
}

/// Closest hits of a batch, with SIMD `level` (or the nearest it can run);
/// `exact`: report doubtful rays in `costs` (`RayCost::uncertain`). Exact
/// mode is a separate compilation of the kernel (`EXACT`), so that the f32
/// path carries none of its checks.
pub fn closest_batch(
    accel: &Accel,
    level: Level,
    exact: bool,
    rays: &[Ray],
    hits: &mut [Hit],
    costs: Option<&mut [RayCost]>,
) {
    let out = match costs {
        Some(costs) => Out::Split(hits, costs),
        None => Out::Only(hits),
    };
    let level = self::level(level);
    if exact {
        dispatch(level, Closest::<true> { accel, rays, out });
    } else {
        dispatch(level, Closest::<false> { accel, rays, out });
    }
}

/// Occlusion of a batch, with SIMD `level` (or the nearest it can run);
/// `exact` as for [`closest_batch`].
pub fn occluded_batch(
    accel: &Accel,
    level: Level,
    exact: bool,
    rays: &[Ray],
    occluded: &mut [bool],
    costs: Option<&mut [RayCost]>,
) {
    let out = match costs {
        Some(costs) => Out::Split(occluded, costs),
        None => Out::Only(occluded),
    };
    let level = self::level(level);
    if exact {
        dispatch(level, Occluded::<true> { accel, rays, out });
    } else {
        dispatch(level, Occluded::<false> { accel, rays, out });
    }
}

/// Where a batch's results go.
enum Out<'a, T> {
    Only(&'a mut [T]),
    Split(&'a mut [T], &'a mut [RayCost]),
    Both(&'a mut [(T, RayCost)]),
}

impl<T> Out<'_, T> {
    #[inline(always)]
    fn set(&mut self, i: usize, value: T, cost: RayCost) {
        match self {
            Out::Only(v) => v[i] = value,
            Out::Split(v, c) => (v[i], c[i]) = (value, cost),
            Out::Both(v) => v[i] = (value, cost),
        }
    }
}

/// Closest hits of a batch; `EXACT`: with exact mode's checks.
struct Closest<'a, const EXACT: bool> {
    accel: &'a Accel,
    rays: &'a [Ray],
    out: Out<'a, Hit>,
}

impl<const EXACT: bool> Kernel for Closest<'_, EXACT> {
    type Output = ();
    #[inline(always)]
    fn run<S: Simd>(mut self, s: S) {
        for (i, ray) in self.rays.iter().enumerate() {
            let mut cost = RayCost::default();
            let hit = closest_one::<S, EXACT>(s, self.accel, ray, &mut cost);
            self.out.set(i, hit, cost);
        }
    }
}

/// Occlusion of a batch; `EXACT` as for [`Closest`].
struct Occluded<'a, const EXACT: bool> {
    accel: &'a Accel,
    rays: &'a [Ray],
    out: Out<'a, bool>,
}

impl<const EXACT: bool> Kernel for Occluded<'_, EXACT> {
    type Output = ();
    #[inline(always)]
    fn run<S: Simd>(mut self, s: S) {
        for (i, ray) in self.rays.iter().enumerate() {
            let mut cost = RayCost::default();
            let found = occluded_one::<S, EXACT>(s, self.accel, ray, &mut cost);
            self.out.set(i, found, cost);
        }
    }
}

#[inline(always)]
fn closest_one<S: Simd, const EXACT: bool>(s: S, accel: &Accel, ray: &Ray, cost: &mut RayCost) -> Hit {
    if !ray.is_valid() {
        return Hit::MISS;
    }
    let mut tlas = Instances::<S, EXACT> {
        s,
        accel,
        ray,
        pre: world_pre(ray, EXACT),
        slack: 0.0,
        hit: Hit { t: ray.tmax, ..Hit::MISS },
        any: false,
        found: false,
    };
    tlas.run(cost);
    if tlas.hit.is_hit() {
        tlas.hit
    } else {
        Hit::MISS
    }
}

#[inline(always)]
fn occluded_one<S: Simd, const EXACT: bool>(s: S, accel: &Accel, ray: &Ray, cost: &mut RayCost) -> bool {
    if !ray.is_valid() {
        return false;
    }
    let pre = world_pre(ray, EXACT);
    let mut tlas = Instances::<S, EXACT> { s, accel, ray, pre, slack: 0.0, hit: Hit::MISS, any: true, found: false };
    tlas.run(cost);
    tlas.found
}

/// The world-space ray's constants, with exact mode's error model.
#[inline(always)]
fn world_pre(ray: &Ray, exact: bool) -> RayPre {
    RayPre { edge: exact.then_some(EdgeError::WORLD), ..RayPre::new(ray) }
}

/// The TLAS level of one ray: its leaves are instances, each traced in its
/// BLAS. `slack` is the ray's cull allowance (`Accel::cull_allowance`),
/// used at both levels. `EXACT`: exact mode (`pre.edge` is set).
struct Instances<'a, S: Simd, const EXACT: bool> {
    s: S,
    accel: &'a Accel,
    ray: &'a Ray,
    /// The world-space ray's constants (an identity instance reuses them).
    pre: RayPre,
    slack: f32,
    /// Closest hit so far (closest queries).
    hit: Hit,
    /// An any-hit query: stop at the first hit, recorded in `found`.
    any: bool,
    found: bool,
}

impl<S: Simd, const EXACT: bool> Instances<'_, S, EXACT> {
    #[inline(always)]
    fn run(&mut self, cost: &mut RayCost) {
        // TLAS boxes are world space, instances are hit in object space
        // through a rounded transform: grow the boxes by what that rounding
        // can move the ray, and cull only beyond the t error of any
        // triangle behind them, or a winning hit could be culled.
        let (grow, slack) = self.accel.cull_allowance(self.ray);
        self.slack = slack;
        if let Some(inst) = self.accel.lone_instance {
            self.instance(inst, cost);
            return;
        }
        if let Some((root, _)) = self.accel.tlas.wide.root {
            self.walk_below(root, grow, cost);
        }
    }

    /// Walks the TLAS below `start` with its boxes grown by `grow`.
    #[inline(always)]
    fn walk_below(&mut self, start: ChildRef, grow: f32, cost: &mut RayCost) {
        // The cull slack below tmin too: a triangle whose true hit lies just
        // before tmin may still come out inside [tmin, tmax] (found by
        // fuzz/traverse).
        let boxes = BoxRay::new(self.s, &self.pre, self.pre.tmin - self.slack, grow);
        let (s, tlas) = (self.s, &self.accel.tlas.wide);
        if self.any {
            walk_below(s, tlas, start, &boxes, BoxTest::Entry, &mut Unordered(self), cost);
        } else {
            walk_below(s, tlas, start, &boxes, BoxTest::Entry, self, cost);
        }
    }

    /// [`finish_tlas`]: walks below `start`, hands the closest hit back in
    /// `hit`; true when an any-hit query found a hit.
    #[inline(always)]
    fn finish(mut self, start: ChildRef, grow: f32, hit: &mut Hit, cost: &mut RayCost) -> bool {
        self.walk_below(start, grow, cost);
        *hit = self.hit;
        self.found
    }

    /// Traces instance `inst`'s BLAS; true when an any-hit query is done.
    #[inline(always)]
    fn instance(&mut self, inst: u32, cost: &mut RayCost) -> bool {
        let a = &self.accel.instances[inst as usize];
        let mut pre = a.object_pre(self.ray, &self.pre);
        if EXACT && !a.identity {
            pre.edge = Some(EdgeError::object(a, self.ray.origin));
        }
        let Some((root, _)) = self.accel.blases[a.blas as usize].wide.root else { return false };
        let (s, accel, ray) = (self.s, self.accel, self.ray);
        self.found = walk_blas::<S, EXACT>(s, accel, inst, ray, &pre, self.slack, root, &mut self.hit, self.any, cost);
        self.found
    }
}

/// Walks the BLAS of instance `inst` below `start` with the object-space
/// ray `pre` (of world ray `world`) and cull slack `slack`, updating `hit`
/// (closest) or returning true at the first hit (`any`). Packet lanes
/// finishing alone call it too (Embree's hybrid traversal); exact mode
/// when `pre.edge` is set.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn blas_below<S: Simd>(
    s: S,
    accel: &Accel,
    inst: u32,
    world: &Ray,
    pre: &RayPre,
    slack: f32,
    start: ChildRef,
    hit: &mut Hit,
    any: bool,
    cost: &mut RayCost,
) -> bool {
    if pre.edge.is_some() {
        walk_blas::<S, true>(s, accel, inst, world, pre, slack, start, hit, any, cost)
    } else {
        walk_blas::<S, false>(s, accel, inst, world, pre, slack, start, hit, any, cost)
    }
}

/// [`blas_below`] compiled with (`EXACT`) or without exact mode's checks.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn walk_blas<S: Simd, const EXACT: bool>(
    s: S,
    accel: &Accel,
    inst: u32,
    world: &Ray,
    pre: &RayPre,
    slack: f32,
    start: ChildRef,
    hit: &mut Hit,
    any: bool,
    cost: &mut RayCost,
) -> bool {
    let a = &accel.instances[inst as usize];
    let blas = &accel.blases[a.blas as usize];
    let boxes = BoxRay::new(s, pre, pre.tmin - slack, 0.0);
    let mut tris = Triangles::<S, EXACT> {
        s,
        accel,
        blas,
        tri: TriRay::new(s, pre),
        world,
        tmax: pre.tmax,
        slack,
        inst,
        hit,
        any,
        found: false,
    };
    if any {
        walk_below(s, &blas.wide, start, &boxes, BoxTest::Depth, &mut Unordered(&mut tris), cost);
    } else {
        walk_below(s, &blas.wide, start, &boxes, BoxTest::Depth, &mut tris, cost);
    }
    tris.found
}

/// A packet lane finishing alone below TLAS node `start` (Embree's hybrid
/// traversal), with the constants the packet already holds for it: `pre`
/// (`RayPre::new(ray)`) and `(grow, slack)` (`Accel::cull_allowance(ray)`).
/// `hit` is the lane's closest hit so far, updated; true when an any-hit
/// query (`any`) found a hit. Exact mode when `pre.edge` is set.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn finish_tlas<S: Simd>(
    s: S,
    accel: &Accel,
    ray: &Ray,
    pre: &RayPre,
    (grow, slack): (f32, f32),
    start: ChildRef,
    hit: &mut Hit,
    any: bool,
    cost: &mut RayCost,
) -> bool {
    if pre.edge.is_some() {
        Instances::<S, true> { s, accel, ray, pre: *pre, slack, hit: *hit, any, found: false }
            .finish(start, grow, hit, cost)
    } else {
        Instances::<S, false> { s, accel, ray, pre: *pre, slack, hit: *hit, any, found: false }
            .finish(start, grow, hit, cost)
    }
}

impl<S: Simd, const EXACT: bool> Visit for Instances<'_, S, EXACT> {
    const ORDERED: bool = true;

    #[inline(always)]
    fn tcull(&self) -> f32 {
        // An any-hit query culls at tmax; `hit.t` stays tmax for it.
        let t = if self.any { self.ray.tmax } else { self.hit.t };
        pad_up(t) + self.slack
    }

    #[inline(always)]
    fn leaf(&mut self, first: u32, count: u32, cost: &mut RayCost) -> bool {
        let ids = &self.accel.tlas.instance_ids[first as usize..(first + count) as usize];
        for &inst in ids {
            if self.instance(inst, cost) {
                return true;
            }
        }
        false
    }
}

/// The BLAS level: leaves are triangles of one instance's mesh, tested
/// `S::LANES` at a time (`tri8`); `EXACT`: with exact mode's checks.
struct Triangles<'a, S: Simd, const EXACT: bool> {
    s: S,
    accel: &'a Accel,
    blas: &'a Blas,
    tri: TriRay<S>,
    /// The world-space ray (exact mode settles doubtful tests with it).
    world: &'a Ray,
    tmax: f32,
    slack: f32,
    inst: u32,
    hit: &'a mut Hit,
    any: bool,
    found: bool,
}

impl<S: Simd, const EXACT: bool> Visit for Triangles<'_, S, EXACT> {
    const ORDERED: bool = true;

    #[inline(always)]
    fn tcull(&self) -> f32 {
        // Cull only boxes whose triangles cannot reach the closest t even
        // with their rounding error (`slack`), as the brute force would.
        let t = if self.any { self.tmax } else { self.hit.t };
        pad_up(t) + self.slack
    }

    #[inline(always)]
    fn leaf(&mut self, first: u32, count: u32, cost: &mut RayCost) -> bool {
        let (s, blas) = (self.s, self.blas);
        let end = (first + count) as usize;
        let mut g = first as usize;
        cost.triangles += count;
        while g < end {
            let lanes = (end - g).min(S::LANES);
            let active = s.mask((1u32 << lanes) - 1);
            let tmax = if self.any { self.tmax } else { self.hit.t };
            let mut doubt = Doubt::new(s);
            let mut hits = intersect_lanes::<S, EXACT>(s, &self.tri, &blas.soa, g, tmax, active, &mut doubt);
            // Exact mode: the doubtful misses the f64 test finds hit.
            let mut taken = 0;
            if EXACT && !cost.uncertain {
                let (hit, t) = hits.map_or((0, [0.0; 16]), |h| (h.0.bits(), h.1.to_array()));
                if !self.any && hit.count_ones() > 1 {
                    doubt.lanes |= close_lanes(hit, &t, &doubt.t_err.to_array());
                }
                // Doubtful misses now; doubtful hits in the update order below.
                if doubt.lanes & !hit != 0 {
                    match self.settle_misses(g, tmax, doubt.lanes & !hit) {
                        Some(t) if t.bits != 0 => {
                            (taken, hits) = (t.bits, Some(t.merged(s, hits)));
                            // Their f32 t may misorder them with the other hits:
                            // every hit of the group is settled against the
                            // closest so far.
                            if !self.any {
                                doubt.lanes |= hit;
                            }
                        }
                        Some(_) => {}
                        None => cost.uncertain = true,
                    }
                }
            }
            // Exact mode: a lane of this group replaced the closest hit.
            let mut moved = false;
            if let Some((ok, t, u, v)) = hits {
                let mut bits = ok.bits();
                let (mut t, mut u, mut v) = (t.to_array(), u.to_array(), v.to_array());
                while bits != 0 {
                    let k = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let i = g + k;
                    // Exact mode: the f64 verdict takes this lane whatever its f32 t says.
                    let mut force = false;
                    if EXACT && taken & (1 << k) != 0 && !moved {
                        // Taken over the closest hit before this group, which is
                        // still the closest (else it is settled again below).
                        force = true;
                    } else if EXACT && doubt.lanes & (1 << k) != 0 && !cost.uncertain {
                        // Against the closest hit as the lanes before it left it.
                        let now = if self.any { self.tmax } else { self.hit.t };
                        let hit = (t[k] <= now).then_some(t[k]);
                        match self.settle_hit(g + k, now, hit) {
                            Settled::Stands => {}
                            Settled::Skip => continue,
                            Settled::Take(hit) => {
                                (t[k], u[k], v[k]) = (hit.t, hit.u, hit.v);
                                force = true;
                            }
                            Settled::Retrace => cost.uncertain = true,
                        }
                    }
                    let doubt = EXACT.then_some(&mut cost.uncertain);
                    if self.any {
                        if alpha_passes_doubting(self.accel, blas, i, u[k], v[k], doubt) {
                            self.found = true;
                            return true;
                        }
                        continue;
                    }
                    let key = ((self.inst as u64) << 32) | blas.primitive_ids[i] as u64;
                    if (force || self.hit.is_beaten_by(t[k], key))
                        && alpha_passes_doubting(self.accel, blas, i, u[k], v[k], doubt)
                    {
                        *self.hit =
                            Hit { t: t[k], instance: self.inst, primitive: blas.primitive_ids[i], u: u[k], v: v[k] };
                        moved = EXACT;
                    }
                }
            }
            g += S::LANES;
        }
        false
    }
}

impl<S: Simd, const EXACT: bool> Triangles<'_, S, EXACT> {
    /// Exact mode: settles the doubtful misses `doubt` of leaf group `g`,
    /// tested against `tmax` (the closest hit before the group): the ones
    /// the f64 test finds hit, or None when the ray must be re-traced.
    #[cold]
    #[inline(never)]
    fn settle_misses(&self, g: usize, tmax: f32, doubt: u32) -> Option<Taken> {
        let mut out = Taken::default();
        let (space, closest) = self.settling();
        let mut bits = doubt;
        while bits != 0 {
            let k = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            match settle(&space, self.world, tmax, &self.doubted(g + k, None), closest.as_ref(), &|| self.object_ray())
            {
                // An f32 miss is never skipped.
                Settled::Stands | Settled::Skip => {}
                Settled::Take(hit) => out.add(k, hit),
                Settled::Retrace => return None,
            }
        }
        Some(out)
    }

    /// Exact mode: settles the doubtful test of leaf triangle `i`, an f32
    /// hit at `hit` in [tmin, tmax] or not, against the closest hit so far.
    #[cold]
    #[inline(never)]
    fn settle_hit(&self, i: usize, tmax: f32, hit: Option<f32>) -> Settled {
        let (space, closest) = self.settling();
        settle(&space, self.world, tmax, &self.doubted(i, hit), closest.as_ref(), &|| self.object_ray())
    }

    /// What settling needs of this instance visit: its space (made here,
    /// not per visit: most visits doubt nothing) and the closest hit.
    #[inline(always)]
    fn settling(&self) -> (Space, Option<ClosestHit<'_>>) {
        let h = &self.hit;
        let closest = (!self.any && h.is_hit()).then_some(ClosestHit {
            accel: self.accel,
            instance: h.instance,
            primitive: h.primitive,
            t: h.t,
        });
        (Space::of(&self.accel.instances[self.inst as usize]), closest)
    }

    /// The f32 ray the triangles were tested with, as the walk made it
    /// (`AccelInstance::object_pre` of the world ray).
    fn object_ray(&self) -> RayPre {
        self.accel.instances[self.inst as usize].object_pre(self.world, &RayPre::new(self.world))
    }

    /// The doubted test of leaf triangle `i`, an f32 hit at `hit`.
    #[inline(always)]
    fn doubted(&self, i: usize, hit: Option<f32>) -> Doubted<'_> {
        Doubted {
            tri: &self.blas.triangles[i],
            instance: self.inst,
            primitive: self.blas.primitive_ids[i],
            f32_hit: hit,
        }
    }
}

/// Exact mode: the doubtful misses of a leaf group that the f64 test finds
/// hit (`bits`), with the values to record for them.
#[derive(Default)]
struct Taken {
    bits: u32,
    t: [f32; 16],
    u: [f32; 16],
    v: [f32; 16],
}

impl Taken {
    fn add(&mut self, k: usize, hit: TriHit) {
        self.bits |= 1 << k;
        (self.t[k], self.u[k], self.v[k]) = (hit.t, hit.u, hit.v);
    }

    /// The group's f32 hits with the taken lanes added.
    #[inline(always)]
    fn merged<S: Simd>(&self, s: S, hits: Option<Candidates<S>>) -> Candidates<S> {
        let m = s.mask(self.bits);
        let (t, u, v) = (s.load(&self.t), s.load(&self.u), s.load(&self.v));
        match hits {
            Some((ok, tt, uu, vv)) => (ok | m, S::F::select(m, t, tt), S::F::select(m, u, uu), S::F::select(m, v, vv)),
            None => (m, t, u, v),
        }
    }
}

/// Any-hit walks take children in the order they come (nothing is gained
/// by finding the nearest blocker first).
struct Unordered<'a, V>(&'a mut V);

impl<V: Visit> Visit for Unordered<'_, V> {
    const ORDERED: bool = false;

    #[inline(always)]
    fn tcull(&self) -> f32 {
        self.0.tcull()
    }

    #[inline(always)]
    fn leaf(&mut self, first: u32, count: u32, cost: &mut RayCost) -> bool {
        self.0.leaf(first, count, cost)
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::accel::BuildSettings;
    use crate::scene::procedural::default_scene;

    /// Every SIMD level of the wide kernel (8 lanes, 2x4 lanes, the portable
    /// lanes) gives bit-identical hits, occlusion and work counts.
    #[test]
    fn every_simd_level_gives_the_same_answers() {
        let scene = default_scene();
        let accel = Accel::build(&scene, &BuildSettings::default());
        let cam = &scene.cameras[0];
        let b = accel.bounds();
        let mut x = 0x9E37_79B9u32;
        let mut f = move || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            (x >> 8) as f32 / (1 << 24) as f32
        };
        let mut rays = Vec::new();
        for i in 0..4000 {
            let (sx, sy) = (f() * 2.0 - 1.0, f() * 2.0 - 1.0);
            rays.push(Ray::new(cam.position, cam.ray_direction(sx, sy, 16.0 / 9.0), 0.0, f32::INFINITY));
            // Random segments inside the scene bounds, some axis-aligned.
            let o = b.min + (b.max - b.min) * Vec3::new(f(), f(), f());
            let p = b.min + (b.max - b.min) * Vec3::new(f(), f(), f());
            let d = if i % 7 == 0 { Vec3::new(0.0, -(p - o).length(), 0.0) } else { p - o };
            rays.push(Ray::new(o, d, 0.0, 1.0));
        }
        let run = |level: Level| {
            let mut hits = vec![Hit::MISS; rays.len()];
            let mut occ = vec![false; rays.len()];
            let mut c1 = vec![RayCost::default(); rays.len()];
            let mut c2 = vec![RayCost::default(); rays.len()];
            closest_batch(&accel, level, false, &rays, &mut hits, Some(&mut c1));
            occluded_batch(&accel, level, false, &rays, &mut occ, Some(&mut c2));
            let hits: Vec<_> = hits.iter().map(|h| (h.t.to_bits(), h.instance, h.primitive, h.u.to_bits())).collect();
            (hits, occ, c1, c2)
        };
        let reference = run(Level::Soft);
        assert!(reference.0.iter().filter(|h| h.1 != u32::MAX).count() > 1000, "enough hits to compare");
        for level in [Level::Sse41, Level::Avx2, Level::Avx512] {
            if level.available() {
                assert!(run(level) == reference, "level {level}");
            }
        }
    }
}
