//! Exact mode: ray queries whose answers equal the f64 reference's
//! (`crate::reference`) for the f32 rays given, at nearly the f32 speed.
//!
//! The f32 traversal is watertight but not exact: a ray grazing an edge,
//! a t near tmin, or two surfaces within rounding of each other can come
//! out either way. With `TraceHint::exact` every triangle test checks its
//! edge functions and t against their error bounds (`triangle::EdgeError`:
//! one compare per lane, Woop et al. 2013's shear makes the bound cheap):
//! a test outside such a case (most) gives the f32 answer the f64 one would.
//!
//! The doubtful triangle tests, hits and near misses alike, are settled on
//! the spot: the kernel (`settle`) runs the reference's own f64 test on that one triangle, on
//! the ray as the reference sees it (in an instance's object space: the
//! world ray mapped by the reference's f64 inverse, `Space`), and keeps the
//! f32 answer when both say hit, or both miss (ordered in f64 against the
//! closest hit when a tie with it is in reach). When they disagree the
//! kernel takes the f64 verdict (`Settled::Skip`, `Settled::Take`) and goes
//! on. Only what it cannot decide that way flags the ray
//! (`RayCost::uncertain`) for the whole re-trace by the f64 reference
//! (`Fallback`, counted): a tie the f64 test cannot order, an alpha near
//! its cutoff, an instance the reference leaves out.
//!
//! A hit found in f64 keeps the f32 test's t, u, v for the triangle the
//! reference found (`triangle::plane_hit`, what the kernels compute for it),
//! on the spot and in the re-trace alike, so the answer does not depend on
//! which rays a traversal mode happened to flag: every mode gives the same
//! hits, bit for bit, as without exact mode.

use std::cell::{Cell, RefCell};
use std::sync::atomic::{AtomicU64, Ordering};

use glam::Vec3;

use crate::accel::tlas::AccelInstance;
use crate::accel::traverse::{trace_closest_hinted, trace_occluded_hinted, Mode, TraceHint};
use crate::accel::triangle::{plane_hit, RayPre, TriHit};
use crate::accel::{Accel, Hit, Ray, RayCost};
use crate::reference::intersect::{candidate, Candidate, InputError, Ray64};
use crate::reference::{widen_ray, Geometry, ObjectMap, RefHit, Reference};
use crate::render::{RayQueries, World};
use crate::scene::Scene;

/// Exact ray queries against a world: its traversal, and the f64 reference
/// for the rays the traversal doubts.
pub struct Exact<'a> {
    accel: &'a Accel,
    scene: &'a Scene,
    reference: Reference<'a>,
    rays: AtomicU64,
    reevaluated: AtomicU64,
    fallbacks: [AtomicU64; 4],
    flipped: AtomicU64,
    /// Disagreements go to the whole re-trace instead of taking the f64
    /// verdict on the spot ([`Exact::retracing_disagreements`]).
    retrace_disagreements: bool,
}

thread_local! {
    static COSTS: RefCell<Vec<RayCost>> = const { RefCell::new(Vec::new()) };
}

impl<'a> Exact<'a> {
    /// Exact mode on `world`, building the f64 reference of its scene (a few
    /// seconds on Sponza; see [`Exact::with_geometry`] to build it once).
    pub fn new(world: &'a World) -> Exact<'a> {
        Exact::from_reference(world, Reference::new(&world.scene, true))
    }

    /// Exact mode on `world` with its scene's f64 geometry already built.
    pub fn with_geometry(world: &'a World, geometry: &'a Geometry) -> Exact<'a> {
        Exact::from_reference(world, Reference::with_geometry(&world.scene, geometry, true))
    }

    fn from_reference(world: &'a World, reference: Reference<'a>) -> Exact<'a> {
        Exact {
            accel: &world.accel,
            scene: &world.scene,
            reference,
            rays: AtomicU64::new(0),
            reevaluated: AtomicU64::new(0),
            fallbacks: Default::default(),
            flipped: AtomicU64::new(0),
            retrace_disagreements: false,
        }
    }

    /// This exact mode with every disagreement between a doubted f32 test
    /// and its f64 test re-traced whole, as before the kernels took the f64
    /// verdict on the spot: the same answers, slower (tests/exact.rs
    /// compares the two hit for hit).
    pub fn retracing_disagreements(self) -> Exact<'a> {
        Exact { retrace_disagreements: true, ..self }
    }

    /// Rays traced so far, and how many of them the f64 reference traced again.
    pub fn counts(&self) -> (u64, u64) {
        (self.rays.load(Ordering::Relaxed), self.reevaluated.load(Ordering::Relaxed))
    }

    /// Doubted triangle tests whose f32 answer the kernels replaced by the
    /// f64 one on the spot (a test counts each time it is met).
    pub fn flipped(&self) -> u64 {
        self.flipped.load(Ordering::Relaxed)
    }

    /// The re-traced rays by why the kernels could not settle them (they sum
    /// to the re-traced rays of [`Exact::counts`]).
    pub fn fallbacks(&self) -> [(Fallback, u64); 4] {
        Fallback::ALL.map(|f| (f, self.fallbacks[f as usize].load(Ordering::Relaxed)))
    }

    /// Closest hits of a batch: the f64 reference's hit, with the f32 test's
    /// t, u, v for that triangle.
    pub fn closest(&self, mode: Mode, hint: &TraceHint, rays: &[Ray], hits: &mut [Hit], costs: Option<&mut [RayCost]>) {
        let hint = exact_hint(hint, costs.is_some());
        with_costs(rays.len(), costs, |c| {
            self.begin();
            trace_closest_hinted(self.accel, mode, &hint, rays, hits, Some(c));
            self.reevaluate(c, |i| {
                hits[i] = self.reference.closest(&rays[i]).map_or(Hit::MISS, |h| self.f32_hit(&rays[i], &h))
            });
        });
    }

    /// Occlusion of a batch, as the f64 reference finds it.
    pub fn occluded(
        &self,
        mode: Mode,
        hint: &TraceHint,
        rays: &[Ray],
        occluded: &mut [bool],
        costs: Option<&mut [RayCost]>,
    ) {
        let hint = exact_hint(hint, costs.is_some());
        with_costs(rays.len(), costs, |c| {
            self.begin();
            trace_occluded_hinted(self.accel, mode, &hint, rays, occluded, Some(c));
            self.reevaluate(c, |i| occluded[i] = self.reference.occluded(&rays[i]));
        });
    }

    /// Before a batch: this thread's counts cleared, and the kernels told
    /// whether to take the f64 verdict of a disagreement on the spot.
    fn begin(&self) {
        drain_counts();
        FLIP_ON_THE_SPOT.with(|f| f.set(!self.retrace_disagreements));
    }

    /// Calls `f` on every ray the traversal doubts, and counts.
    fn reevaluate(&self, costs: &[RayCost], mut f: impl FnMut(usize)) {
        let (fallbacks, flipped) = drain_counts();
        for (count, n) in self.fallbacks.iter().zip(fallbacks) {
            count.fetch_add(n, Ordering::Relaxed);
        }
        self.flipped.fetch_add(flipped, Ordering::Relaxed);
        let mut n = 0;
        for (i, _) in costs.iter().enumerate().filter(|(_, c)| c.uncertain) {
            f(i);
            n += 1;
        }
        self.rays.fetch_add(costs.len() as u64, Ordering::Relaxed);
        self.reevaluated.fetch_add(n, Ordering::Relaxed);
    }

    /// The reference's hit as the traversal reports it: the f32 watertight
    /// test's values for the triangle (in the instance's space, as the
    /// kernels transform the ray), the f64 ones only when the f32 test
    /// cannot give any (a ray in the triangle's plane).
    fn f32_hit(&self, ray: &Ray, h: &RefHit) -> Hit {
        let inst = &self.accel.instances[h.instance as usize];
        let mesh = &self.scene.meshes[self.scene.instances[h.instance as usize].mesh as usize];
        let v = mesh.triangles[h.primitive as usize].map(|k| mesh.positions[k as usize]);
        let pre = if inst.identity { RayPre::new(ray) } else { RayPre::new(&inst.to_object(ray)) };
        let f = f32_values(&pre, &v, h.t, h.bary);
        Hit { t: f.t, instance: h.instance, primitive: h.primitive, u: f.u, v: f.v }
    }
}

/// The values an exact answer reports for the triangle `tri` the reference
/// hits at `t` with weights `bary`, on the f32 ray `pre` the kernels test
/// it with: the f32 test's t, u, v (`plane_hit`), the f64 ones only when
/// the f32 test cannot give any (a ray in the triangle's plane). The
/// re-trace ([`Exact::f32_hit`]) and the kernels' on-the-spot verdicts
/// ([`Settled::Take`]) both report this.
fn f32_values(pre: &RayPre, tri: &[Vec3; 3], t: f64, bary: [f64; 3]) -> TriHit {
    let f = plane_hit(pre, tri[0], tri[1], tri[2]);
    if f.t.is_finite() && f.u.is_finite() && f.v.is_finite() {
        f
    } else {
        TriHit { t: t as f32, u: bary[1] as f32, v: bary[2] as f32 }
    }
}

/// The space a traversal's rays are in, as exact mode settles its doubtful
/// triangle tests there: the world (the default; or an identity instance),
/// or an instance's object space, mapped as the f64 reference maps it (the
/// instance's [`ObjectMap`], made with the instance: `AccelInstance::exact_map`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Space {
    #[default]
    World,
    Object(ObjectMap),
    /// An instance the reference leaves out (a transform it cannot invert).
    Unmapped,
}

impl Space {
    /// The object space of `inst` (world space for the identity).
    pub fn of(inst: &AccelInstance) -> Space {
        match inst.exact_map {
            _ if inst.identity => Space::World,
            Some(map) => Space::Object(map),
            None => Space::Unmapped,
        }
    }

    /// The ray the reference tests this space's triangles with, for the
    /// world ray `world` (whose tmax is left as it is), and the f32 object
    /// ray's input error; None when the reference leaves the instance out.
    fn ray(&self, world: &Ray) -> Option<(Ray64, InputError)> {
        let r = widen_ray(world);
        match self {
            Space::World => Some((r, InputError::default())),
            Space::Object(map) => Some(map.to_object(&r)),
            Space::Unmapped => None,
        }
    }
}

/// A triangle test the kernel doubted: the triangle (in the space of the
/// traversal's rays), its tie-break key, and the f32 answer (t of a hit in
/// the interval tested).
#[derive(Clone, Copy, Debug)]
pub struct Doubted<'a> {
    pub tri: &'a [Vec3; 3],
    pub instance: u32,
    pub primitive: u32,
    pub f32_hit: Option<f32>,
}

/// The closest hit so far of a closest-hit query (the interval a doubted
/// test was tested in ends at its t).
#[derive(Clone, Copy)]
pub struct ClosestHit<'a> {
    pub accel: &'a Accel,
    pub instance: u32,
    pub primitive: u32,
    pub t: f32,
}

/// What the f64 test makes of a triangle test the kernel doubted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Settled {
    /// The f32 answer is the reference's.
    Stands,
    /// The f32 test takes the triangle (a hit in the interval, before the
    /// closest hit), the reference does not: the kernel leaves it out.
    Skip,
    /// The reference takes the triangle, the f32 test does not: the kernel
    /// records this hit, with the values the re-trace would report for it
    /// ([`f32_values`]).
    Take(TriHit),
    /// Only the whole f64 re-trace can say ([`note`]d why).
    Retrace,
}

/// Settles a triangle test the kernel doubted, for the world ray `world`
/// in `space`, tested in [world.tmin, `tmax`] (`tmax`: the closest hit's
/// t, given as `closest`, or the ray's own end); `ray` makes the f32 ray
/// the test used (the kernel's own constants, `RayPre::new` of the ray in
/// that space), called only for a [`Settled::Take`]. The verdict is the f64
/// reference's test of this triangle (`reference::intersect::candidate`
/// on the ray as `Reference::closest` maps it); where its t is within
/// twice its f32 error of the closest hit (a tie), the two are ordered as
/// the reference orders them (t, then instance, then primitive, both in
/// f64). The kernel then does what the reference does with this triangle.
///
/// Why that gives the re-trace's answer: the reference's closest hit is the
/// least, by its order, of the triangles it finds hit; the kernel keeps a
/// running least over the triangles it tests, each taken or left against the
/// running closest hit either here (in f64) or by an f32 test whose error
/// bounds say it decides as f64 does (the kernel's leaf code doubts every
/// other case, including two lanes of a single ray's leaf group that are
/// close in t). A running least whose every comparison is the reference's
/// ends at the reference's hit, if the walk culls nothing it could pick: it
/// culls at the running closest t plus the triangles' t error, and a hit
/// taken here keeps that property because its recorded t is within its
/// error bound of the reference's (checked below). The values recorded are
/// the re-trace's (`f32_values`; an f32 hit's are the same `plane_hit`).
pub fn settle(
    space: &Space,
    world: &Ray,
    tmax: f32,
    doubted: &Doubted,
    closest: Option<&ClosestHit>,
    ray: &dyn Fn() -> RayPre,
) -> Settled {
    let Some((mut ray64, err)) = space.ray(world) else {
        note(Fallback::Unmapped);
        return Settled::Retrace;
    };
    ray64.tmax = tmax as f64;
    let c = candidate(&ray64, &doubted.tri.map(|p| p.as_dvec3()), &err);
    let inside = |c: &Candidate| c.bary.iter().all(|&b| b >= 0.0);
    // Whether the reference and the f32 traversal take the triangle.
    let (f64_takes, f32_takes) = match (c, closest) {
        (Some(c), Some(closest)) if inside(&c) && (c.t - ray64.tmax).abs() <= 2.0 * c.t_err => {
            match first_as_the_reference(space, world, &c, doubted, closest) {
                Some(order) => order,
                None => {
                    note(Fallback::Tie);
                    return Settled::Retrace;
                }
            }
        }
        _ => (c.is_some_and(|c| c.is_hit(ray64.tmin, ray64.tmax)), doubted.f32_hit.is_some()),
    };
    if f64_takes == f32_takes {
        return Settled::Stands;
    }
    if !FLIP_ON_THE_SPOT.with(Cell::get) {
        note(Fallback::Disagrees);
        return Settled::Retrace;
    }
    let Some(c) = c.filter(|_| f64_takes) else {
        flipped();
        return Settled::Skip;
    };
    let hit = f32_values(&ray(), doubted.tri, c.t, c.bary);
    if !((hit.t as f64 - c.t).abs() <= c.t_err) {
        // Later tests are checked against the recorded t as against any f32
        // hit's: within its error bound of the reference's.
        note(Fallback::Disagrees);
        return Settled::Retrace;
    }
    flipped();
    Settled::Take(hit)
}

/// Whether the reference and the f32 traversal take the doubted triangle
/// (f64 candidate `c`) over the closest hit: (f64, f32), None when the
/// closest hit's triangle cannot be tested as the reference does.
fn first_as_the_reference(
    space: &Space,
    world: &Ray,
    c: &Candidate,
    d: &Doubted,
    closest: &ClosestHit,
) -> Option<(bool, bool)> {
    let inst = &closest.accel.instances[closest.instance as usize];
    let tri = closest.accel.blases[inst.blas as usize].triangle_of(closest.primitive)?;
    let other;
    let closest_space = if closest.instance == d.instance {
        space
    } else {
        other = Space::of(inst);
        &other
    };
    let (ray, err) = closest_space.ray(world)?;
    let a = candidate(&ray, &tri.map(|p| p.as_dvec3()), &err)?;
    let key = (d.instance, d.primitive);
    let closest_key = (closest.instance, closest.primitive);
    // The reference: inside, in the ray's interval, before the closest hit.
    let in_interval = c.t >= ray.tmin && c.t <= world.tmax as f64;
    let f64_first = in_interval && (c.t < a.t || (c.t == a.t && key < closest_key));
    // The traversal: a hit in [tmin, closest.t] that `Hit::is_beaten_by`.
    let f32_first = d.f32_hit.is_some_and(|t| t < closest.t || (t == closest.t && key < closest_key));
    Some((f64_first, f32_first))
}

/// Why exact mode re-traces a ray in f64 rather than settling its doubtful
/// triangle tests one by one (counted per ray, the first reason met).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fallback {
    /// The f64 test of a doubtful triangle gives the other answer (or puts
    /// it on the other side of the closest hit it ties with), and the
    /// kernel cannot take that verdict on the spot: the f32 t of the hit it
    /// would record is beyond its error bound (or
    /// [`Exact::retracing_disagreements`]).
    Disagrees,
    /// A doubtful test ties with the closest hit, whose triangle the f64
    /// test cannot order it against (its plane is parallel to the ray in
    /// f64, or the reference leaves its instance out).
    Tie,
    /// An alpha within `traverse::ALPHA_DOUBT` of its cutoff (the reference
    /// samples the texture at its own uv).
    Alpha,
    /// The reference leaves the instance out (a transform it cannot invert).
    Unmapped,
}

impl Fallback {
    pub const ALL: [Fallback; 4] = [Fallback::Disagrees, Fallback::Tie, Fallback::Alpha, Fallback::Unmapped];

    pub fn name(self) -> &'static str {
        match self {
            Fallback::Disagrees => "disagrees",
            Fallback::Tie => "tie",
            Fallback::Alpha => "alpha",
            Fallback::Unmapped => "unmapped",
        }
    }
}

thread_local! {
    /// Rays sent to the re-trace by this thread's kernels, per [`Fallback`],
    /// and doubted tests they flipped on the spot (drained by [`Exact`]
    /// around each batch; the kernels run on the caller's thread).
    static FALLBACKS: Cell<[u64; 4]> = const { Cell::new([0; 4]) };
    static FLIPPED: Cell<u64> = const { Cell::new(0) };
    /// Whether [`settle`] takes the f64 verdict of a disagreement (else it
    /// re-traces the ray), as the running [`Exact`] says (default: takes it).
    static FLIP_ON_THE_SPOT: Cell<bool> = const { Cell::new(true) };
}

/// Counts a ray the kernel sends to the f64 re-trace, and why. The kernels
/// call it once per ray (when they first flag it).
#[cold]
pub fn note(why: Fallback) {
    FALLBACKS.with(|f| {
        let mut n = f.get();
        n[why as usize] += 1;
        f.set(n);
    });
}

/// Counts a doubted test whose f32 answer the kernel replaced by the f64 one.
#[cold]
fn flipped() {
    FLIPPED.with(|f| f.set(f.get() + 1));
}

/// This thread's fallback and flip counts since the last call.
fn drain_counts() -> ([u64; 4], u64) {
    (FALLBACKS.with(|f| f.replace([0; 4])), FLIPPED.with(|f| f.replace(0)))
}

/// The traversal's hint in exact mode: work is counted only when the
/// caller asked for costs (else they are exact mode's own, for the flags).
fn exact_hint(hint: &TraceHint, costs_asked: bool) -> TraceHint {
    TraceHint { exact: true, count_work: hint.count_work && costs_asked, ..*hint }
}

/// Calls `f` with per-ray costs: the caller's, or a scratch buffer.
fn with_costs(n: usize, costs: Option<&mut [RayCost]>, f: impl FnOnce(&mut [RayCost])) {
    match costs {
        Some(c) => f(c),
        None => COSTS.with(|scratch| {
            let mut c = scratch.borrow_mut();
            c.clear();
            c.resize(n, RayCost::default());
            f(&mut c);
        }),
    }
}

impl RayQueries for Exact<'_> {
    fn closest(&self, mode: Mode, hint: &TraceHint, rays: &[Ray], hits: &mut [Hit], costs: Option<&mut [RayCost]>) {
        Exact::closest(self, mode, hint, rays, hits, costs)
    }

    fn occluded(
        &self,
        mode: Mode,
        hint: &TraceHint,
        rays: &[Ray],
        occluded: &mut [bool],
        costs: Option<&mut [RayCost]>,
    ) {
        Exact::occluded(self, mode, hint, rays, occluded, costs)
    }
}
