//! An independent f64 reference for ray queries against a [`Scene`]:
//! the geometric truth the BVH traversal is tested against.
//!
//! Written apart from the production code on purpose: it shares no helper
//! with `accel` (no `RayPre`, no instance transform, no triangle test, no
//! alpha test, no tie-break code), so a bug there cannot appear on both
//! sides of a comparison. It reads only scene data: vertices, transforms,
//! materials and the texture sampler (for alpha).
//!
//! - Instances: `object_to_world` is widened to f64 and inverted in f64; the
//!   ray is mapped to object space without renormalising the direction, so
//!   t means the same in both spaces.
//! - Triangles: [`intersect::candidate`] (Möller-Trumbore in f64).
//! - Ties: the smaller t, then the smaller instance, then the smaller
//!   primitive (the documented rule of every traversal mode).
//! - Doubt: each answer says whether an f32 intersector could rightly give
//!   another one (a hit within its error of an edge, of tmin/tmax, of
//!   another hit's t, or of the alpha cutoff): see [`Judged`].
//!
//! [`Reference`] searches with an f64 BVH over the instances and one per
//! mesh ([`bvh`]); its `*_brute` twins test every triangle of every
//! instance, for checking the BVH. [`Judge`] accumulates the candidates of
//! either search alike.

pub mod bvh;
pub mod intersect;
pub mod render;

use std::borrow::Cow;
use std::cell::Cell;
use std::ops::ControlFlow;

use glam::{DAffine3, DMat3, DVec3};

use crate::accel::Ray;
use crate::geom::numerics::UNIT_ROUNDOFF;
use crate::scene::Scene;
use bvh::{Box64, Bvh64};
pub use intersect::{candidate, Candidate, InputError, Ray64};

/// An answer of the reference: the exact hit and how sure an f32 test is
/// to find the same.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefHit {
    pub t: f64,
    /// Index into `Scene::instances`.
    pub instance: u32,
    /// Index into the mesh's `triangles`.
    pub primitive: u32,
    /// Weights of the triangle's vertices 0, 1, 2.
    pub bary: [f64; 3],
    /// See [`Candidate`].
    pub bary_err: [f64; 3],
    pub weight_err: [f64; 3],
    pub t_err: f64,
    /// Every f32 test within the error bounds reports this triangle as hit
    /// (weights, interval and alpha test alike).
    pub sure: bool,
}

impl RefHit {
    /// The tie-break key: instance, then primitive.
    pub fn key(&self) -> (u32, u32) {
        (self.instance, self.primitive)
    }

    /// Whether this hit comes before `o` by the tie rule.
    fn before(&self, o: &RefHit) -> bool {
        self.t < o.t || (self.t == o.t && self.key() < o.key())
    }
}

/// Why an f32 intersector could rightly disagree with the reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Doubt {
    /// A triangle at or before the winner (or the winner) is hit within
    /// the f32 error of one of its edges.
    Edge,
    /// The winner's t is within its f32 error of tmin or tmax.
    Interval,
    /// Another hit's t is within the f32 errors of the winner's.
    Tie,
    /// A hit at or before the winner passes the alpha test by less than
    /// the f32 error of its alpha.
    Alpha,
}

/// A closest-hit query answered with its doubts.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Judged {
    pub hit: Option<RefHit>,
    /// Empty: every f32 test within the bounds gives `hit`.
    pub doubts: Vec<Doubt>,
    /// Every triangle an f32 test could report as the closest hit (the
    /// winner included), for checking answers to doubtful rays.
    pub possible: Vec<RefHit>,
    /// No triangle is surely hit: an f32 test may report a miss.
    pub miss_possible: bool,
    /// Triangles missed by more than [`EDGE_ON`] of their size that the
    /// bounds would allow, left out of `possible`.
    pub edge_on: usize,
}

impl Judged {
    pub fn is_certain(&self) -> bool {
        self.doubts.is_empty()
    }

    /// Whether an f32 test may answer `hit` (`None`: a miss) with distance
    /// `t`: one of the possible triangles, at its t within the error bound.
    pub fn allows(&self, hit: Option<((u32, u32), f32)>) -> bool {
        match hit {
            None => self.miss_possible,
            Some((key, t)) => self.possible.iter().any(|p| p.key() == key && (t as f64 - p.t).abs() <= p.t_err),
        }
    }
}

/// The alpha test's verdict on a candidate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AlphaVerdict {
    Pass,
    Fail,
    /// Passes or fails by less than the f32 error of the alpha.
    Unsure {
        pass: bool,
    },
}

/// A triangle the ray misses by more than this share of its size (some
/// weight below -EDGE_ON) is left out of the possible answers, and
/// counted. Only a triangle seen within the f32 error of edge-on can be
/// "possible" that far out: the worst-case bound then lets an f32 test hit
/// the sliver anywhere along its axis, but only with every rounding at its
/// extreme and in concert, and on scenes of 10^5 triangles nearly every
/// ray has such a sliver somewhere. An answer that is one of them is a
/// far-off false hit the comparison should report, so they stay misses.
pub const EDGE_ON: f64 = 0.5;

/// Most triangles one ray may be reported to hit (a ray through Sponza
/// crosses ~100 surfaces); more means the error bounds are broken.
pub const MAX_CANDIDATES: usize = 4096;

/// Collects the candidates of one closest-hit query (over any number of
/// instances and triangles, in any order) and judges the result.
pub struct Judge {
    ray: Ray64,
    edge_on: usize,
    /// Exact hits and candidates an f32 test could report, with whether
    /// each is an exact hit.
    seen: Vec<(RefHit, bool)>,
}

impl Judge {
    /// A query for `ray` (world space: its tmin/tmax are used as they are).
    pub fn new(ray: Ray64) -> Judge {
        Judge { ray, edge_on: 0, seen: Vec::new() }
    }

    /// Offers triangle `primitive` of `instance`, given as its candidate
    /// (in any space that keeps t) and its alpha verdict.
    pub fn offer(
        &mut self,
        instance: u32,
        primitive: u32,
        c: &Candidate,
        alpha: impl FnOnce(&Candidate) -> AlphaVerdict,
    ) {
        let (tmin, tmax) = (self.ray.tmin, self.ray.tmax);
        if !c.may_hit(tmin, tmax) {
            return;
        }
        if !c.is_hit(tmin, tmax) && c.bary.iter().any(|&b| b < -EDGE_ON) {
            // Missed by half the triangle or more: see EDGE_ON.
            self.edge_on += 1;
            return;
        }
        let (pass, alpha_sure) = match alpha(c) {
            AlphaVerdict::Pass => (true, true),
            AlphaVerdict::Fail => return,
            AlphaVerdict::Unsure { pass } => (pass, false),
        };
        let hit = RefHit {
            t: c.t,
            instance,
            primitive,
            bary: c.bary,
            bary_err: c.bary_err,
            weight_err: c.weight_err,
            t_err: c.t_err,
            sure: alpha_sure && c.surely_hits(tmin, tmax),
        };
        self.seen.push((hit, pass && c.is_hit(tmin, tmax)));
        // Error bounds this loose would make every comparison vacuous.
        assert!(self.seen.len() <= MAX_CANDIDATES, "reference: over {MAX_CANDIDATES} possible hits for {:?}", self.ray);
    }

    /// The exact winner, the doubts about it, and the possible answers.
    pub fn finish(self) -> Judged {
        let (tmin, tmax) = (self.ray.tmin, self.ray.tmax);
        let first = |keep: &dyn Fn(&(RefHit, bool)) -> bool| {
            let mut best: Option<RefHit> = None;
            for s in self.seen.iter().filter(|s| keep(s)) {
                if best.is_none_or(|b| s.0.before(&b)) {
                    best = Some(s.0);
                }
            }
            best
        };
        let best = first(&|s| s.1);
        // An f32 test may skip anything before the first sure hit, never
        // that one: what it can answer lies within that hit's reach.
        let first_sure = first(&|s| s.0.sure);
        let reach = first_sure.map_or(f64::INFINITY, |b| b.t + b.t_err);
        let possible: Vec<RefHit> = self.seen.iter().map(|(h, _)| *h).filter(|h| h.t - h.t_err <= reach).collect();
        let mut doubts = Vec::new();
        let mut add = |d: Doubt| {
            if !doubts.contains(&d) {
                doubts.push(d);
            }
        };
        let as_candidate = |h: &RefHit| Candidate {
            t: h.t,
            bary: h.bary,
            bary_err: h.bary_err,
            weight_err: h.weight_err,
            t_err: h.t_err,
        };
        if let Some(b) = &best {
            let c = as_candidate(b);
            if b.t - b.t_err <= tmin || b.t + b.t_err >= tmax {
                add(Doubt::Interval);
            }
            if !c.edges_sure() {
                add(Doubt::Edge);
            } else if !b.sure && c.surely_hits(tmin, tmax) {
                add(Doubt::Alpha);
            }
        }
        for h in &possible {
            if best.is_some_and(|b| b.key() == h.key()) {
                continue;
            }
            let c = as_candidate(h);
            if !c.edges_sure() {
                add(Doubt::Edge);
            } else if !c.surely_hits(tmin, tmax) {
                add(Doubt::Interval);
            } else if !h.sure {
                add(Doubt::Alpha);
            } else {
                add(Doubt::Tie);
            }
        }
        doubts.sort_unstable();
        Judged { hit: best, doubts, possible, miss_possible: first_sure.is_none(), edge_on: self.edge_on }
    }
}

/// One instance as the reference traces it.
#[derive(Clone, Debug)]
struct RefInstance {
    index: u32,
    mesh: u32,
    map: ObjectMap,
    /// World box of the instanced mesh (its object box's corners mapped in f64).
    world_box: Box64,
}

/// How the reference maps a world ray into an instance's object space: the
/// f64 inverse of the instance transform widened to f64, and what an f32
/// object-space ray can be off by. Exact mode (`crate::exact::Space`) maps
/// rays with it too, so that it tests a triangle as the reference does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectMap {
    identity: bool,
    world_to_object: DAffine3,
    /// What an f32 object-space ray can be off by, per unit of the world
    /// origin's and direction's magnitude, and a constant.
    per_origin: f64,
    constant: f64,
    per_dir: f64,
}

/// The instance transform as f64, and whether an f32 renderer could use it:
/// every entry finite, determinant finite and non-zero.
fn widen(m: &glam::Affine3A) -> (DAffine3, bool) {
    let m3 = DMat3::from_cols(m.matrix3.x_axis.as_dvec3(), m.matrix3.y_axis.as_dvec3(), m.matrix3.z_axis.as_dvec3());
    let a = DAffine3 { matrix3: m3, translation: m.translation.as_dvec3() };
    let det = m3.determinant();
    let ok = m3.is_finite() && a.translation.is_finite() && det.is_finite() && det != 0.0;
    (a, ok)
}

/// Infinity norm (max row sum) of a 3x3 matrix.
fn norm_inf(m: &DMat3) -> f64 {
    (0..3).map(|i| m.row(i).abs().element_sum()).fold(0.0, f64::max)
}

impl ObjectMap {
    /// The map of the instance transform `m` (object to world); None when an
    /// f32 renderer could not use it (see `widen`): the reference leaves such
    /// an instance out.
    pub fn new(m: &glam::Affine3A) -> Option<ObjectMap> {
        let (a, ok) = widen(m);
        if !ok {
            return None;
        }
        let w = a.inverse();
        let identity = *m == glam::Affine3A::IDENTITY;
        // An f32 object-space ray W o + w, W d (with W the f32 inverse of
        // M, entries off by ~kappa u for a condition number kappa: cofactors
        // over the determinant) is off by (2 kappa + 3) u (|W||o| + |w|),
        // resp. |W||d|: the inverse's error plus gamma(3) for applying it.
        let kappa = norm_inf(&a.matrix3) * norm_inf(&w.matrix3);
        let rel = if identity { 0.0 } else { (2.0 * kappa.max(1.0) + 3.0) * UNIT_ROUNDOFF };
        let wn = norm_inf(&w.matrix3);
        Some(ObjectMap {
            identity,
            world_to_object: w,
            per_origin: rel * wn,
            constant: rel * w.translation.abs().max_element(),
            per_dir: rel * wn,
        })
    }

    /// The world ray `r` in object space (the direction not renormalised,
    /// so t means the same in both), and the f32 object-space ray's error.
    pub fn to_object(&self, r: &Ray64) -> (Ray64, InputError) {
        if self.identity {
            return (*r, InputError::default());
        }
        let ray = Ray64 {
            origin: self.world_to_object.transform_point3(r.origin),
            dir: self.world_to_object.transform_vector3(r.dir),
            ..*r
        };
        let err = InputError {
            origin: self.per_origin * r.origin.abs().max_element() + self.constant,
            dir: self.per_dir * r.dir.abs().max_element(),
        };
        (ray, err)
    }
}

impl RefInstance {
    fn new(index: u32, mesh: u32, m: &glam::Affine3A, object_box: &Box64) -> Option<RefInstance> {
        let map = ObjectMap::new(m)?;
        let (a, _) = widen(m);
        Some(RefInstance {
            index,
            mesh,
            map,
            world_box: Box64::of_points(&corners(object_box).map(|c| a.transform_point3(c))),
        })
    }
}

/// One triangle of a mesh, in f64.
#[derive(Clone, Copy, Debug)]
struct RefTri {
    v: [DVec3; 3],
    primitive: u32,
}

/// The eight corners of a box.
fn corners(b: &Box64) -> [DVec3; 8] {
    std::array::from_fn(|i| {
        DVec3::new(
            if i & 1 == 0 { b.lo.x } else { b.hi.x },
            if i & 2 == 0 { b.lo.y } else { b.hi.y },
            if i & 4 == 0 { b.lo.z } else { b.hi.z },
        )
    })
}

/// Exact f64 ray queries against a scene.
pub struct Reference<'a> {
    scene: &'a Scene,
    geometry: Cow<'a, Geometry>,
    alpha: bool,
}

/// The f64 copy of a scene's geometry and its BVHs: what [`Reference::new`]
/// builds, kept apart so a long-lived owner (the viewer's exact mode) can
/// build it once and lend it to [`Reference::with_geometry`].
#[derive(Clone, Debug)]
pub struct Geometry {
    /// Non-degenerate triangles per mesh.
    meshes: Vec<Vec<RefTri>>,
    /// A BVH over each mesh's `meshes` entry, and its box's magnitude.
    mesh_bvhs: Vec<(Bvh64, f64)>,
    /// Instances a ray can hit, in index order.
    instances: Vec<RefInstance>,
    /// A BVH over `instances` (world boxes), and the world's magnitude.
    instance_bvh: (Bvh64, f64),
}

/// A mesh's non-degenerate triangles in f64.
fn ref_triangles(m: &crate::scene::Mesh) -> Vec<RefTri> {
    (0..m.triangles.len())
        .filter_map(|i| {
            let v = m.triangles[i].map(|k| m.positions[k as usize].as_dvec3());
            (!intersect::is_degenerate(&v)).then_some(RefTri { v, primitive: i as u32 })
        })
        .collect()
}

/// A BVH over a mesh's triangles, and its box's magnitude.
fn mesh_bvh(tris: &[RefTri]) -> (Bvh64, f64) {
    let boxes: Vec<Box64> = tris.iter().map(|t| Box64::of_points(&t.v)).collect();
    let all = boxes.iter().fold(Box64::EMPTY, |a, b| a.union(*b));
    (Bvh64::build(&boxes), if all.is_empty() { 0.0 } else { all.magnitude() })
}

/// Which search a query runs.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Search {
    Bvh,
    Brute,
}

impl Geometry {
    /// The f64 geometry of `scene`, with its BVHs.
    pub fn new(scene: &Scene) -> Geometry {
        let meshes: Vec<Vec<RefTri>> = scene.meshes.iter().map(ref_triangles).collect();
        let mesh_bvhs: Vec<(Bvh64, f64)> = meshes.iter().map(|tris| mesh_bvh(tris)).collect();
        let mut g = Geometry { meshes, mesh_bvhs, instances: Vec::new(), instance_bvh: (Bvh64::build(&[]), 0.0) };
        g.place_instances(scene);
        g
    }

    /// Takes the vertices `scene` has now for the meshes in `reshaped` (a
    /// skin or morph targets moved them): their triangles and BVHs are
    /// rebuilt; call `place_instances` after.
    pub fn reshape_meshes(&mut self, scene: &Scene, reshaped: &[u32]) {
        for &m in reshaped {
            self.meshes[m as usize] = ref_triangles(&scene.meshes[m as usize]);
            self.mesh_bvhs[m as usize] = mesh_bvh(&self.meshes[m as usize]);
        }
    }

    /// Places the instances where `scene` has them now (the meshes must be
    /// those this geometry was built from): after an animation moved them,
    /// this rebuilds the instance level only.
    pub fn place_instances(&mut self, scene: &Scene) {
        let meshes = &self.meshes;
        let object_box = |m: usize| meshes[m].iter().fold(Box64::EMPTY, |b, t| b.union(Box64::of_points(&t.v)));
        self.instances = scene
            .instances
            .iter()
            .enumerate()
            .filter(|(_, inst)| !meshes[inst.mesh as usize].is_empty())
            .filter_map(|(i, inst)| {
                RefInstance::new(i as u32, inst.mesh, &inst.transform, &object_box(inst.mesh as usize))
            })
            .collect();
        let boxes: Vec<Box64> = self.instances.iter().map(|i| i.world_box).collect();
        let world = boxes.iter().fold(Box64::EMPTY, |a, b| a.union(*b));
        self.instance_bvh = (Bvh64::build(&boxes), if world.is_empty() { 0.0 } else { world.magnitude() });
    }
}

impl<'a> Reference<'a> {
    /// The reference for `scene`; `alpha`: run the alpha test of masked
    /// and blended materials (as the renderer does), else all is opaque.
    pub fn new(scene: &'a Scene, alpha: bool) -> Reference<'a> {
        Reference { scene, geometry: Cow::Owned(Geometry::new(scene)), alpha }
    }

    /// The reference for `scene` with its geometry built already
    /// (`Geometry::new(scene)`, of this very scene).
    pub fn with_geometry(scene: &'a Scene, geometry: &'a Geometry, alpha: bool) -> Reference<'a> {
        Reference { scene, geometry: Cow::Borrowed(geometry), alpha }
    }

    /// Calls `visit` with every (instance, triangle, candidate) the search
    /// reaches within [tmin, limit] (the BVH) or with all of them (brute
    /// force, in index order), until it breaks.
    fn search(
        &self,
        r: &Ray64,
        how: Search,
        limit: &Cell<f64>,
        mut visit: impl FnMut(&RefInstance, &RefTri, &Candidate) -> ControlFlow<()>,
    ) {
        let mut instance = |inst: &RefInstance| -> ControlFlow<()> {
            let (local, err) = inst.map.to_object(r);
            let tris = &self.geometry.meshes[inst.mesh as usize];
            let (tree, magnitude) = &self.geometry.mesh_bvhs[inst.mesh as usize];
            let grow = bvh::margin(local.origin, *magnitude);
            // Only where the ray meets the triangle's grown box: see `bvh`
            // on why that loses nothing.
            let mut each = |tri: &RefTri| {
                if !bvh::meets(&local, &Box64::of_points(&tri.v), grow, limit.get()) {
                    return ControlFlow::Continue(());
                }
                match candidate(&local, &tri.v, &err) {
                    Some(c) => visit(inst, tri, &c),
                    None => ControlFlow::Continue(()),
                }
            };
            match how {
                Search::Brute => tris.iter().try_for_each(each),
                Search::Bvh => {
                    let mut flow = ControlFlow::Continue(());
                    tree.walk(
                        &local,
                        grow,
                        || limit.get(),
                        |i| {
                            flow = each(&tris[i as usize]);
                            flow
                        },
                    );
                    flow
                }
            }
        };
        match how {
            Search::Brute => {
                let _ = self.geometry.instances.iter().try_for_each(instance);
            }
            Search::Bvh => {
                let (tree, magnitude) = &self.geometry.instance_bvh;
                let grow = bvh::margin(r.origin, *magnitude);
                tree.walk(r, grow, || limit.get(), |i| instance(&self.geometry.instances[i as usize]));
            }
        }
    }

    /// Indices of the instances a ray can hit.
    pub fn traced_instances(&self) -> Vec<u32> {
        self.geometry.instances.iter().map(|i| i.index).collect()
    }

    /// Triangles one ray is tested against.
    pub fn triangle_count(&self) -> usize {
        self.geometry.instances.iter().map(|i| self.geometry.meshes[i.mesh as usize].len()).sum()
    }

    /// Primitive ids of the non-degenerate triangles of mesh `m`.
    pub fn mesh_primitives(&self, m: usize) -> impl Iterator<Item = u32> + '_ {
        self.geometry.meshes[m].iter().map(|t| t.primitive)
    }

    /// The exact closest hit in [tmin, tmax], with its doubts.
    pub fn closest_judged(&self, ray: &Ray) -> Judged {
        self.judged(ray, Search::Bvh)
    }

    /// [`Reference::closest_judged`] by brute force (for testing the BVH).
    pub fn closest_judged_brute(&self, ray: &Ray) -> Judged {
        self.judged(ray, Search::Brute)
    }

    fn judged(&self, ray: &Ray, how: Search) -> Judged {
        let r = widen_ray(ray);
        if !r.is_traceable() {
            return Judged { miss_possible: true, ..Judged::default() };
        }
        let mut judge = Judge::new(r);
        // What the judge can still count lies within the reach of the
        // first sure hit (see `Judge::finish`), and a little beyond for the
        // t error of what is not yet seen.
        let limit = Cell::new(r.tmax);
        self.search(&r, how, &limit, |inst, tri, c| {
            let verdict = self.alpha_verdict(inst, tri.primitive, c);
            judge.offer(inst.index, tri.primitive, c, |_| verdict);
            if verdict == AlphaVerdict::Pass && c.surely_hits(r.tmin, r.tmax) {
                let reach = c.t + c.t_err;
                limit.set(limit.get().min(reach + reach.abs() * (1.0 / 4096.0)));
            }
            ControlFlow::Continue(())
        });
        judge.finish()
    }

    /// The exact closest hit in [tmin, tmax] (the tie rule: t, then
    /// instance, then primitive): `closest_judged(ray).hit`, faster.
    pub fn closest(&self, ray: &Ray) -> Option<RefHit> {
        let r = widen_ray(ray);
        if !r.is_traceable() {
            return None;
        }
        let limit = Cell::new(r.tmax);
        let mut best: Option<RefHit> = None;
        self.search(&r, Search::Bvh, &limit, |inst, tri, c| {
            if !c.is_hit(r.tmin, limit.get()) {
                return ControlFlow::Continue(());
            }
            let verdict = self.alpha_verdict(inst, tri.primitive, c);
            if matches!(verdict, AlphaVerdict::Pass | AlphaVerdict::Unsure { pass: true }) {
                let hit = RefHit {
                    t: c.t,
                    instance: inst.index,
                    primitive: tri.primitive,
                    bary: c.bary,
                    bary_err: c.bary_err,
                    weight_err: c.weight_err,
                    t_err: c.t_err,
                    sure: verdict == AlphaVerdict::Pass && c.surely_hits(r.tmin, r.tmax),
                };
                if best.is_none_or(|b| hit.before(&b)) {
                    best = Some(hit);
                    limit.set(c.t);
                }
            }
            ControlFlow::Continue(())
        });
        best
    }

    /// Whether anything is hit in [tmin, tmax]: Some(answer) when every f32
    /// test within the error bounds agrees, None when they may differ.
    pub fn occluded_judged(&self, ray: &Ray) -> Option<bool> {
        self.occluded_search(ray, Search::Bvh)
    }

    /// [`Reference::occluded_judged`] by brute force (for testing the BVH).
    pub fn occluded_judged_brute(&self, ray: &Ray) -> Option<bool> {
        self.occluded_search(ray, Search::Brute)
    }

    fn occluded_search(&self, ray: &Ray, how: Search) -> Option<bool> {
        let r = widen_ray(ray);
        if !r.is_traceable() {
            return Some(false);
        }
        let (mut unsure, mut sure) = (false, false);
        self.search(&r, how, &Cell::new(r.tmax), |inst, tri, c| {
            if !c.may_hit(r.tmin, r.tmax) {
                return ControlFlow::Continue(());
            }
            match self.alpha_verdict(inst, tri.primitive, c) {
                AlphaVerdict::Pass if c.surely_hits(r.tmin, r.tmax) => {
                    sure = true;
                    return ControlFlow::Break(());
                }
                AlphaVerdict::Fail => {}
                _ => unsure = true,
            }
            ControlFlow::Continue(())
        });
        if sure {
            Some(true)
        } else {
            (!unsure).then_some(false)
        }
    }

    /// Whether anything is hit in [tmin, tmax], exactly.
    pub fn occluded(&self, ray: &Ray) -> bool {
        let r = widen_ray(ray);
        if !r.is_traceable() {
            return false;
        }
        let mut hit = false;
        self.search(&r, Search::Bvh, &Cell::new(r.tmax), |inst, tri, c| {
            if c.is_hit(r.tmin, r.tmax) && self.passes_alpha(inst, tri.primitive, c) {
                hit = true;
                return ControlFlow::Break(());
            }
            ControlFlow::Continue(())
        });
        hit
    }

    /// The exact alpha test (the verdict's pass, sure or not).
    fn passes_alpha(&self, inst: &RefInstance, primitive: u32, c: &Candidate) -> bool {
        matches!(self.alpha_verdict(inst, primitive, c), AlphaVerdict::Pass | AlphaVerdict::Unsure { pass: true })
    }

    /// The alpha test of a candidate (see `alpha_at`), with the f32 test's
    /// weight error at this candidate.
    fn alpha_verdict(&self, inst: &RefInstance, primitive: u32, c: &Candidate) -> AlphaVerdict {
        let werr: f64 = c.weight_err.iter().sum::<f64>() + 8.0 * UNIT_ROUNDOFF;
        self.alpha_at(inst.mesh, primitive, c.bary, werr).map_or(AlphaVerdict::Pass, |a| a.verdict())
    }

    /// The alpha test of triangle `primitive` of mesh `mesh` at weights
    /// `bary` (of vertices 0, 1, 2) known to within `werr` (summed over the
    /// three): the material's alpha (base color factor times COLOR_0 alpha
    /// times the base color texture's alpha) against its cutoff. Sure when
    /// every alpha within reach of the error is on the same side: the
    /// vertex alpha's interpolation error, and the texture alpha's range over
    /// the uv error box (`texel_alpha_range`), so that neither a texture flat
    /// around the sample (most of an alpha mask) nor a precisely known uv on
    /// an alpha edge leaves doubt. None when the triangle is not alpha-tested
    /// (or the reference was built without the alpha test).
    pub fn alpha_at(&self, mesh: u32, primitive: u32, bary: [f64; 3], werr: f64) -> Option<AlphaRange> {
        if !self.alpha {
            return None;
        }
        let mesh = &self.scene.meshes[mesh as usize];
        let material =
            mesh.triangle_materials.get(primitive as usize).and_then(|&m| self.scene.materials.get(m as usize))?;
        let cutoff = material.alpha_mode.cutoff()?;
        let cutoff = cutoff as f64;
        let idx = mesh.triangles[primitive as usize].map(|k| k as usize);
        let w = bary;
        let vertex_alpha: [f64; 3] =
            idx.map(|k| material.base_color.w as f64 * mesh.colors.get(k).map_or(1.0, |c| c.w as f64));
        let alpha: f64 = (0..3).map(|i| vertex_alpha[i] * w[i]).sum();
        let amax = vertex_alpha.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
        // The vertex alpha's interval: weight errors, and the f32 sums by a few u.
        let spread = amax * werr + amax * 8.0 * UNIT_ROUNDOFF;
        let (vlo, vhi) = (alpha - spread, alpha + spread);
        let tex = material.base_color_texture.and_then(|t| self.scene.textures.get(t.texture as usize).map(|x| (t, x)));
        let (central, lo, hi) = match tex {
            None => (alpha, vlo, vhi),
            Some((tref, texture)) => {
                let uvs = idx.map(|k| mesh.uvs.get(k).map_or(glam::DVec2::ZERO, |u| u.as_dvec2()));
                let uv = uvs[0] * w[0] + uvs[1] * w[1] + uvs[2] * w[2];
                let uv = tref.uv(uv.as_vec2()).as_dvec2();
                let umax = uvs.iter().fold(1.0f64, |a, u| a.max(u.abs().max_element()));
                // uv error: the weight errors times the uv spread, plus the
                // f32 rounding of uv (and its transform) and of the texel position.
                let duv = (werr * 2.0 * umax + 16.0 * UNIT_ROUNDOFF * umax) * transform_gain(&tref)
                    + 1e-4 / texture.image.width.max(texture.image.height) as f64;
                let a = texture.sample_alpha(uv.as_vec2()) as f64;
                let (tlo, thi) = texel_alpha_range(texture, uv, duv, a);
                let products = [vlo * tlo, vlo * thi, vhi * tlo, vhi * thi];
                let lo = products.iter().fold(f64::INFINITY, |a, &b| a.min(b));
                let hi = products.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
                // The f32 lerps and the final product round by a few u.
                let slack = 8.0 * UNIT_ROUNDOFF * hi.abs().max(lo.abs());
                (alpha * a, lo - slack, hi + slack)
            }
        };
        Some(AlphaRange { cutoff, alpha: central, lo, hi })
    }
}

/// An alpha-tested point as the reference sees it: the cutoff, the alpha
/// at the exact weights, and the interval any f32 evaluation within the
/// error bounds can land in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlphaRange {
    pub cutoff: f64,
    pub alpha: f64,
    pub lo: f64,
    pub hi: f64,
}

impl AlphaRange {
    /// Pass or fail when the whole interval is on one side of the cutoff.
    pub fn verdict(&self) -> AlphaVerdict {
        if self.lo >= self.cutoff {
            AlphaVerdict::Pass
        } else if self.hi < self.cutoff {
            AlphaVerdict::Fail
        } else {
            AlphaVerdict::Unsure { pass: self.alpha >= self.cutoff }
        }
    }
}

/// The least and greatest alpha (0..1) that a sample of `texture`'s base
/// level anywhere in the uv box `uv +- duv` can take, given `at`, its value
/// at `uv`. Two bounds, intersected: the texels the filter can read there
/// (a bilinear value is a convex combination of its four texels, a nearest
/// one is a texel), and for bilinear filtering `at` plus the steepest slope
/// between neighbouring texels of the box times its half-size in texels
/// (bilinear is piecewise linear along each axis). (0, 1) when the box is
/// not finite or spans more than `MAX_SPAN` texels on an axis.
fn texel_alpha_range(texture: &crate::scene::Texture, uv: glam::DVec2, duv: f64, at: f64) -> (f64, f64) {
    const MAX_SPAN: i64 = 64;
    let img = &*texture.image;
    let (w, h) = (img.width as i64, img.height as i64);
    // Texel-space coordinates (texel centres at integers).
    let axis = |c: f64, size: i64| {
        let (lo, hi) = ((c - duv) * size as f64 - 0.5, (c + duv) * size as f64 - 0.5);
        if !(lo.is_finite() && hi.is_finite()) || hi - lo > MAX_SPAN as f64 {
            return None;
        }
        // Bilinear reads floor(x) and floor(x) + 1; nearest reads round(x).
        Some(if texture.sampler.nearest {
            ((lo + 0.5).floor() as i64, (hi + 0.5).floor() as i64)
        } else {
            (lo.floor() as i64, hi.floor() as i64 + 1)
        })
    };
    let (Some((x0, x1)), Some((y0, y1))) = (axis(uv.x, w), axis(uv.y, h)) else { return (0.0, 1.0) };
    let texel = |x: i64, y: i64| {
        let (tx, ty) = (wrap_texel(x, w, texture.sampler.wrap_s), wrap_texel(y, h, texture.sampler.wrap_t));
        img.rgba8[4 * (ty * w + tx) as usize + 3] as f64 / 255.0
    };
    let (mut lo, mut hi, mut slope) = (1.0f64, 0.0f64, 0.0f64);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let a = texel(x, y);
            (lo, hi) = (lo.min(a), hi.max(a));
            if x < x1 {
                slope = slope.max((texel(x + 1, y) - a).abs());
            }
            if y < y1 {
                slope = slope.max((texel(x, y + 1) - a).abs());
            }
        }
    }
    if texture.sampler.nearest {
        return (lo, hi);
    }
    // The f32 lerps of `at` round by a few u; the slope bound covers the box.
    let reach = slope * duv * (w + h) as f64 + 8.0 * UNIT_ROUNDOFF;
    (lo.max(at - reach), hi.min(at + reach))
}

/// A texel index wrapped into `0..size` (glTF sampler wrap modes).
fn wrap_texel(i: i64, size: i64, mode: crate::scene::Wrap) -> i64 {
    use crate::scene::Wrap;
    match mode {
        Wrap::Repeat => i.rem_euclid(size),
        Wrap::ClampToEdge => i.clamp(0, size - 1),
        Wrap::MirroredRepeat => {
            let m = i.rem_euclid(2 * size);
            if m < size {
                m
            } else {
                2 * size - 1 - m
            }
        }
    }
}

/// How much a KHR_texture_transform can stretch uv errors (its largest scale).
fn transform_gain(t: &crate::scene::TextureRef) -> f64 {
    t.transform.map_or(1.0, |x| x.scale.abs().max_element().max(1.0) as f64)
}

/// An f32 ray widened exactly to f64.
pub fn widen_ray(r: &Ray) -> Ray64 {
    Ray64 { origin: r.origin.as_dvec3(), dir: r.dir.as_dvec3(), tmin: r.tmin as f64, tmax: r.tmax as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{AlphaMode, Instance, Material, Mesh};
    use glam::{Affine3A, Vec2, Vec3, Vec4};

    /// The unit right triangle in z = 0, as a mesh (twice: primitives 0 and 1 coincide).
    fn tri_mesh(copies: usize) -> Mesh {
        let positions = vec![Vec3::ZERO, Vec3::X, Vec3::Y];
        Mesh {
            name: "tri".into(),
            positions,
            triangles: vec![[0, 1, 2]; copies],
            triangle_materials: vec![0; copies],
            uvs: vec![Vec2::ZERO, Vec2::X, Vec2::Y],
            ..Default::default()
        }
    }

    fn scene(mesh: Mesh, transforms: &[Affine3A], material: Material) -> Scene {
        Scene {
            meshes: vec![mesh],
            instances: transforms.iter().map(|&t| Instance { mesh: 0, transform: t, name: String::new() }).collect(),
            materials: vec![material],
            ..Default::default()
        }
    }

    fn down(x: f32, y: f32, z: f32) -> Ray {
        Ray::new(Vec3::new(x, y, z), Vec3::NEG_Z, 0.0, f32::INFINITY)
    }

    #[test]
    fn transformed_instance_in_closed_form() {
        // Scaled by 2, rotated 90 degrees about z, moved to z = -1: the
        // triangle spans (0,0)-(0,2)-(-2,0) at z = -1.
        // (Entries written out: an f32 quaternion's cos(pi/2) is not 0.)
        let m = Affine3A::from_cols(
            Vec3::new(0.0, 2.0, 0.0).into(),
            Vec3::new(-2.0, 0.0, 0.0).into(),
            Vec3::new(0.0, 0.0, 2.0).into(),
            Vec3::new(0.0, 0.0, -1.0).into(),
        );
        let s = scene(tri_mesh(1), &[m], Material::default());
        let r = Reference::new(&s, true);
        let h = r.closest(&down(-0.5, 0.5, 3.0)).unwrap();
        assert!((h.t - 4.0).abs() < 1e-12, "{}", h.t);
        // World (-0.5, 0.5) is object (0.25, 0.25).
        assert!((h.bary[1] - 0.25).abs() < 1e-12 && (h.bary[2] - 0.25).abs() < 1e-12, "{:?}", h.bary);
        assert!(r.closest(&down(0.5, 0.5, 3.0)).is_none());
        // t is in units of the world direction, whatever its length.
        let long = Ray::new(Vec3::new(-0.5, 0.5, 3.0), Vec3::new(0.0, 0.0, -4.0), 0.0, f32::INFINITY);
        assert!((r.closest(&long).unwrap().t - 1.0).abs() < 1e-12);
    }

    #[test]
    fn ties_go_to_the_smaller_instance_then_primitive() {
        let s = scene(tri_mesh(2), &[Affine3A::IDENTITY, Affine3A::IDENTITY], Material::default());
        let j = Reference::new(&s, true).closest_judged(&down(0.2, 0.3, 1.0));
        let h = j.hit.unwrap();
        assert_eq!((h.instance, h.primitive, h.t), (0, 0, 1.0));
        // Four coincident hits: a tie an f32 test resolves by the same rule
        // only if its t values agree, so the reference flags it.
        assert_eq!(j.possible.len(), 4);
        assert_eq!(j.doubts, vec![Doubt::Tie]);
        // A nearer instance wins whatever its index.
        let near = Affine3A::from_translation(Vec3::new(0.0, 0.0, 0.5));
        let s = scene(tri_mesh(1), &[Affine3A::IDENTITY, near], Material::default());
        let j = Reference::new(&s, true).closest_judged(&down(0.2, 0.3, 1.0));
        assert_eq!(j.hit.unwrap().instance, 1);
        assert!(j.is_certain(), "{:?}", j.doubts);
    }

    #[test]
    fn doubts_at_edges_and_interval_ends() {
        let s = scene(tri_mesh(1), &[Affine3A::IDENTITY], Material::default());
        let r = Reference::new(&s, true);
        let j = r.closest_judged(&down(0.5, 0.5, 1.0));
        assert!(j.hit.is_some() && j.doubts == vec![Doubt::Edge] && j.miss_possible);
        assert!(j.allows(None) && j.allows(Some(((0, 0), 1.0))) && !j.allows(Some(((0, 0), 1.1))));
        let j = r.closest_judged(&Ray::new(Vec3::new(0.2, 0.2, 1.0), Vec3::NEG_Z, 0.0, 1.0));
        assert_eq!(j.doubts, vec![Doubt::Interval]);
        let j = r.closest_judged(&Ray::new(Vec3::new(0.2, 0.2, 1.0), Vec3::NEG_Z, 0.0, 0.5));
        assert!(j.hit.is_none() && j.is_certain());
        assert_eq!(r.occluded_judged(&Ray::new(Vec3::new(0.2, 0.2, 1.0), Vec3::NEG_Z, 0.0, 0.5)), Some(false));
        assert_eq!(r.occluded_judged(&down(0.2, 0.2, 1.0)), Some(true));
        assert_eq!(r.occluded_judged(&down(0.5, 0.5, 1.0)), None);
        // Untraceable rays miss.
        assert!(r.closest(&Ray::new(Vec3::ZERO, Vec3::ZERO, 0.0, 1.0)).is_none());
    }

    #[test]
    fn alpha_cutoff_from_vertex_colors() {
        // COLOR_0 alpha 0 at vertex 1, 1 elsewhere; cutoff 0.5: the hole is
        // where the weight of vertex 1 exceeds 0.5.
        let mut mesh = tri_mesh(1);
        mesh.colors = vec![Vec4::ONE, Vec4::new(1.0, 1.0, 1.0, 0.0), Vec4::ONE];
        let m = Material { alpha_mode: AlphaMode::Mask { cutoff: 0.5 }, ..Material::default() };
        let s = scene(mesh, &[Affine3A::IDENTITY], m);
        let r = Reference::new(&s, true);
        assert!(r.closest(&down(0.1, 0.1, 1.0)).is_some());
        assert!(r.closest(&down(0.7, 0.1, 1.0)).is_none());
        assert!(Reference::new(&s, false).closest(&down(0.7, 0.1, 1.0)).is_some());
        // On the cutoff line: doubtful.
        let j = r.closest_judged(&down(0.5, 0.1, 1.0));
        assert_eq!(j.doubts, vec![Doubt::Alpha]);
    }

    #[test]
    fn singular_instances_and_degenerate_triangles_are_left_out() {
        let mut mesh = tri_mesh(1);
        mesh.positions.push(Vec3::new(2.0, 0.0, 0.0));
        mesh.triangles.push([0, 1, 3]);
        mesh.triangle_materials.push(0);
        let flat = Affine3A::from_scale(Vec3::new(1.0, 1.0, 0.0));
        let s = scene(mesh, &[flat, Affine3A::IDENTITY], Material::default());
        let r = Reference::new(&s, true);
        assert_eq!(r.traced_instances(), vec![1]);
        assert_eq!(r.mesh_primitives(0).collect::<Vec<_>>(), vec![0]);
        assert_eq!(r.triangle_count(), 1);
    }

    /// A lat-long sphere of radius 1 at the origin (with pole slivers).
    fn sphere(rings: u32, segments: u32) -> Mesh {
        let mut positions = Vec::new();
        for r in 0..=rings {
            let th = std::f32::consts::PI * r as f32 / rings as f32;
            for k in 0..segments {
                let ph = std::f32::consts::TAU * k as f32 / segments as f32;
                positions.push(Vec3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin()));
            }
        }
        let mut triangles = Vec::new();
        for r in 0..rings {
            for k in 0..segments {
                let (a, b) = (r * segments + k, r * segments + (k + 1) % segments);
                let (c, d) = (a + segments, b + segments);
                triangles.push([a, b, c]);
                triangles.push([b, d, c]);
            }
        }
        let n = triangles.len();
        Mesh { name: "sphere".into(), positions, triangles, triangle_materials: vec![0; n], ..Default::default() }
    }

    /// Deterministic uniform numbers in [0, 1).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f32 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (self.0 >> 40) as f32 / (1u64 << 24) as f32
        }
        fn point(&mut self, lo: f32, hi: f32) -> Vec3 {
            Vec3::new(self.next(), self.next(), self.next()) * (hi - lo) + Vec3::splat(lo)
        }
    }

    /// Rays from random points towards triangle interiors, edges and
    /// vertices of random instances, some with a finite interval.
    fn aimed_rays(s: &Scene, n: usize, rng: &mut Lcg) -> Vec<Ray> {
        (0..n)
            .map(|i| {
                let inst = &s.instances[(rng.next() * s.instances.len() as f32) as usize];
                let mesh = &s.meshes[inst.mesh as usize];
                let [a, b, c] = mesh.triangle((rng.next() * mesh.triangles.len() as f32) as usize);
                let (u, v) = match i % 3 {
                    0 => (rng.next() * 0.5, rng.next() * 0.5),
                    1 => (rng.next(), 0.0),
                    _ => (0.0, 0.0),
                };
                let target = inst.transform.transform_point3(a + (b - a) * u + (c - a) * v);
                let origin = rng.point(-6.0, 6.0);
                let tmax = if i % 5 == 0 { rng.next() * 1.5 } else { f32::INFINITY };
                Ray::new(origin, target - origin, if i % 7 == 0 { 0.3 } else { 0.0 }, tmax)
            })
            .collect()
    }

    fn keys(j: &Judged) -> Vec<(u32, u32)> {
        let mut k: Vec<_> = j.possible.iter().map(RefHit::key).collect();
        k.sort_unstable();
        k
    }

    /// The BVH search gives the brute force's answers: the same exact hit,
    /// doubts, possible answers and occlusion verdicts.
    fn bvh_agrees_with_brute_force(s: &Scene, rays: &[Ray]) {
        let r = Reference::new(s, true);
        let mut hits = 0;
        for (i, ray) in rays.iter().enumerate() {
            let (bvh, brute) = (r.closest_judged(ray), r.closest_judged_brute(ray));
            assert_eq!(bvh.hit, brute.hit, "ray {i} {ray:?}");
            assert_eq!(bvh.doubts, brute.doubts, "ray {i} {ray:?}");
            assert_eq!(keys(&bvh), keys(&brute), "ray {i} {ray:?}");
            assert_eq!(bvh.miss_possible, brute.miss_possible, "ray {i}");
            assert_eq!(r.closest(ray), brute.hit, "ray {i}");
            assert_eq!(r.occluded(ray), brute.hit.is_some(), "ray {i}");
            assert_eq!(r.occluded_judged(ray), r.occluded_judged_brute(ray), "ray {i}");
            hits += brute.hit.is_some() as usize;
        }
        // Enough hits that the comparison means something.
        assert!(hits * 3 > rays.len(), "{hits} hits of {}", rays.len());
    }

    #[test]
    fn bvh_equals_brute_force_on_instanced_spheres() {
        // Overlapping and coincident instances (ties), a rotated and scaled
        // one, a mirrored one.
        let transforms = [
            Affine3A::IDENTITY,
            Affine3A::IDENTITY,
            Affine3A::from_translation(Vec3::new(1.2, 0.3, -0.5)),
            Affine3A::from_scale_rotation_translation(
                Vec3::new(2.0, 0.5, 1.0),
                glam::Quat::from_rotation_y(0.7),
                Vec3::new(-2.0, 1.0, 1.0),
            ),
            Affine3A::from_scale(Vec3::new(-1.0, 1.0, 1.0)) * Affine3A::from_translation(Vec3::new(0.0, -2.5, 0.0)),
        ];
        let s = scene(sphere(12, 16), &transforms, Material::default());
        let rays = aimed_rays(&s, 3000, &mut Lcg(7));
        bvh_agrees_with_brute_force(&s, &rays);
    }

    #[test]
    fn bvh_equals_brute_force_on_the_default_scene() {
        let s = crate::scene::procedural::default_scene();
        let rays = aimed_rays(&s, 300, &mut Lcg(11));
        bvh_agrees_with_brute_force(&s, &rays);
    }
}
