//! Exact mode: ray queries whose answers equal the f64 reference's
//! (`crate::reference`) for the f32 rays given, at nearly the f32 speed.
//!
//! The f32 traversal is watertight but not exact: a ray grazing an edge,
//! a t near tmin, or two surfaces within rounding of each other can come
//! out either way. With `TraceHint::exact` every triangle test checks its
//! edge functions and t against their error bounds (`triangle::EdgeError`:
//! one compare per lane, Woop et al. 2013's shear makes the bound cheap) and
//! reports the rays it met such a case on, hits and near misses alike
//! (`RayCost::uncertain`). Only those rays are traced again, by the f64
//! reference; every other ray's f32 answer is the exact one already.
//!
//! Most doubtful triangle tests are settled on the spot: the kernel
//! (`settles`) runs the reference's own f64 test on that one triangle and
//! keeps the f32 answer when both say hit, or both miss, and no tie with the
//! closest hit is in reach. Only a disagreement, a tie, or a doubt in an
//! instance's object space (the reference maps the ray in f64, the kernel
//! in f32) flags the ray for the whole re-trace.
//!
//! A re-evaluated hit keeps the f32 test's t, u, v for the triangle the
//! reference found (`triangle::plane_hit`, what the kernels compute for it),
//! so the answer does not depend on which rays a traversal mode happened to
//! flag: every mode gives the same hits, bit for bit, as without exact mode.

use std::cell::RefCell;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::accel::traverse::{trace_closest_hinted, trace_occluded_hinted, Mode, TraceHint};
use crate::accel::triangle::{plane_hit, RayPre};
use glam::Vec3;

use crate::accel::{Accel, Hit, Ray, RayCost};
use crate::reference::intersect::{candidate, InputError, Ray64};
use crate::reference::{Geometry, RefHit, Reference};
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
        }
    }

    /// Rays traced so far, and how many of them the f64 reference traced again.
    pub fn counts(&self) -> (u64, u64) {
        (self.rays.load(Ordering::Relaxed), self.reevaluated.load(Ordering::Relaxed))
    }

    /// Closest hits of a batch: the f64 reference's hit, with the f32 test's
    /// t, u, v for that triangle.
    pub fn closest(&self, mode: Mode, hint: &TraceHint, rays: &[Ray], hits: &mut [Hit], costs: Option<&mut [RayCost]>) {
        let hint = TraceHint { exact: true, ..*hint };
        with_costs(rays.len(), costs, |c| {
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
        let hint = TraceHint { exact: true, ..*hint };
        with_costs(rays.len(), costs, |c| {
            trace_occluded_hinted(self.accel, mode, &hint, rays, occluded, Some(c));
            self.reevaluate(c, |i| occluded[i] = self.reference.occluded(&rays[i]));
        });
    }

    /// Calls `f` on every ray the traversal doubts, and counts.
    fn reevaluate(&self, costs: &[RayCost], mut f: impl FnMut(usize)) {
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
        let f = plane_hit(&pre, v[0], v[1], v[2]);
        let (t, u, v) = if f.t.is_finite() && f.u.is_finite() && f.v.is_finite() {
            (f.t, f.u, f.v)
        } else {
            (h.t as f32, h.bary[1] as f32, h.bary[2] as f32)
        };
        Hit { t, instance: h.instance, primitive: h.primitive, u, v }
    }
}

/// Settles a triangle test the kernel doubted, for a world-space ray
/// (origin `o`, direction `d`, interval [tmin, tmax] with tmax the closest
/// hit so far): true when the f32 answer `f32_hit` stands, as the f64
/// reference's test of this triangle (`reference::intersect::candidate`,
/// what `Reference::closest` runs on it) says the same and its t is not
/// within twice its f32 error of tmax (a tie the closest hit decides).
pub fn settles(o: Vec3, d: Vec3, tmin: f32, tmax: f32, tri: &[Vec3; 3], f32_hit: bool) -> bool {
    let ray = Ray64 { origin: o.as_dvec3(), dir: d.as_dvec3(), tmin: tmin as f64, tmax: tmax as f64 };
    let c = candidate(&ray, &tri.map(|p| p.as_dvec3()), &InputError::default());
    let hit = c.is_some_and(|c| c.is_hit(ray.tmin, ray.tmax));
    let tie = c.is_some_and(|c| c.bary.iter().all(|&b| b >= 0.0) && (c.t - ray.tmax).abs() <= 2.0 * c.t_err);
    hit == f32_hit && !tie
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
