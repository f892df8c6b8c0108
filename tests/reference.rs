//! Every traversal mode against the independent f64 reference
//! (`raypack::reference`), on the procedural default scene and on shared
//! glTF scenes.
//!
//! tests/oracle.rs compares the traversal bit for bit with a brute force
//! built from the same triangle test, instance transform and alpha test:
//! it proves that BVH culling loses nothing, but a bug in those shared
//! parts would appear on both sides. Here the other side is f64
//! Möller-Trumbore with an f64 instance inverse and its own alpha test,
//! so the comparison needs a tolerance, stated per ray by the reference:
//!
//! - certain rays (no f32 test within the reference's error bounds can
//!   answer otherwise): hit or miss, instance and primitive must agree,
//!   |t - t64| <= t_err (~2e-6 of the deepest vertex depth for world-space
//!   triangles, see `reference::intersect::T_ERROR`) and the barycentrics
//!   within their bounds; occlusion must agree with tmax = the ray's own,
//!   t64 / 2 (false) and t64 + 2 t_err (true);
//! - doubtful rays (a hit within the f32 error of an edge, of tmin/tmax, of
//!   another hit's t, or of the alpha cutoff): the traversal's answer must
//!   still be one the reference allows (a possible triangle at its t within
//!   the bound, or a miss where no triangle is surely hit); they are
//!   counted, and capped.
//!
//! Rays come in two buckets. "Generic": the renderer's own primary, shadow
//! and reflection rays, and random rays aimed at triangle interiors or in
//! random directions. "Edge": random rays aimed exactly at vertices and
//! edges, doubtful by construction: only the allowed-answer check applies.
//!
//! Needs the shared scenes (`RAYPACK_SCENES`, else `../shared/scenes`) for
//! every case but the default scene: a missing scene fails the test unless
//! `RAYPACK_ALLOW_SKIP=1`.

mod common;

use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;

use common::*;
use raypack::accel::traverse::alpha_passes;
use raypack::accel::{Hit, Ray};
use raypack::geom::Aabb;
use raypack::reference::{AlphaVerdict, Doubt, Judged, Reference};
use raypack::render::tiles::record_rays;
use raypack::render::{Mode, Modes, RayKind, RenderSettings, World};
use raypack::scene::procedural::default_scene;
use raypack::scene::Scene;

/// f64 triangle tests per scene (~10 ns each: a few seconds on 2 cores).
const BUDGET: f64 = 3e8;
const MIN_RAYS: usize = 1_500;
const MAX_RAYS: usize = 100_000;

/// Doubtful generic rays allowed, as a share, per scene (the cap's job is
/// to keep the strict comparison meaningful: a reference whose bounds
/// grew loose, or rays that stopped probing anything definite, fail it).
///
/// The bounds are worst-case (every rounding at its extreme, in the same
/// direction), so they are wide where triangles are small against their
/// distance from the ray origin in object space: a band of relative width
/// ~8u |v - o| / L (|v - o| the distance, L the triangle's size, divided
/// by the cosine of the incidence) along each edge, and t bounds that
/// overlap on near-coincident surfaces. Expected share per surface
/// crossed ~6 x that width: ~1e-4 for SimpleInstancing (L/|v - o| ~ 1e-2),
/// ~1e-3 for DamagedHelmet and NegativeScaleTest (finer meshes), and a few
/// percent for the default scene's and Sponza's small instanced triangles
/// seen from across the scene (bands up to 0.3 of a triangle, 2-3
/// surfaces per ray, Sponza's coplanar duplicates as ties). The caps are
/// about twice what was measured (see the closing note of issue 13).
fn max_doubtful(name: &str) -> f64 {
    match name {
        "SimpleInstancing" => 0.006,
        "DamagedHelmet" | "NegativeScaleTest" => 0.025,
        _ => 0.10,
    }
}

/// Spawned rays are few (~500 per scene): a floor on their cap for the
/// noise of small counts (4 of 554 doubtful at an edge on SimpleInstancing).
const SPAWNED_FLOOR: f64 = 0.02;

/// Share of generic rays that must hit something certain (so the
/// comparison is not vacuous).
const MIN_CERTAIN_HITS: f64 = 0.2;

struct Case {
    name: &'static str,
    path: Option<&'static str>,
}

/// (MetalRoughSpheresNoTextures, 10^6 triangles, is left to the bit-exact
/// oracle: a brute force over it costs ~10 ms per ray.)
const CASES: [Case; 5] = [
    Case { name: "default", path: None },
    Case { name: "Sponza", path: Some("Sponza/Sponza.gltf") },
    Case { name: "DamagedHelmet", path: Some("DamagedHelmet/glTF-Binary/DamagedHelmet.glb") },
    Case { name: "SimpleInstancing", path: Some("SimpleInstancing/glTF-Binary/SimpleInstancing.glb") },
    Case { name: "NegativeScaleTest", path: Some("NegativeScaleTest/glTF/NegativeScaleTest.gltf") },
];

/// Non-degenerate triangles of the traced instances, for aiming rays.
struct Targets<'a> {
    scene: &'a Scene,
    /// (instance, primitive)
    tris: Vec<(u32, u32)>,
}

impl<'a> Targets<'a> {
    fn new(scene: &'a Scene, reference: &Reference) -> Targets<'a> {
        let mut tris = Vec::new();
        for i in reference.traced_instances() {
            let m = scene.instances[i as usize].mesh as usize;
            tris.extend(reference.mesh_primitives(m).map(|p| (i, p)));
        }
        Targets { scene, tris }
    }

    /// A world-space point on a random triangle: interior (weights in
    /// [0.01, 0.98]) or, with `edge`, exactly a vertex or on an edge.
    fn point(&self, rng: &mut Rng, edge: bool) -> Vec3 {
        let (i, p) = self.tris[rng.below(self.tris.len())];
        let inst = &self.scene.instances[i as usize];
        let [a, b, c] = self.scene.meshes[inst.mesh as usize].triangle(p as usize);
        let local = if edge {
            if rng.coin() {
                [a, b, c][rng.below(3)]
            } else {
                let (p, q) = [(a, b), (b, c), (c, a)][rng.below(3)];
                p + (q - p) * if rng.coin() { 0.5 } else { rng.f32() }
            }
        } else {
            let (mut u, mut v) = (rng.range(0.01, 0.98), rng.range(0.01, 0.98));
            if u + v > 0.99 {
                (u, v) = (0.99 - u, 0.99 - v);
            }
            a * (1.0 - u - v) + b * u.max(0.01) + c * v.max(0.01)
        };
        inst.transform.transform_point3(local)
    }
}

/// Random rays from the (enlarged) scene bounds: aimed at targets or in
/// random directions; some with tmin > 0 or a finite tmax.
fn random_rays(bounds: &Aabb, targets: &Targets, n: usize, seed: u64, edge: bool) -> Vec<Ray> {
    let mut rng = Rng::new(seed);
    let pad = bounds.diagonal() * 0.1;
    let outer = Aabb { min: bounds.min - pad, max: bounds.max + pad };
    let diag = bounds.diagonal().length();
    (0..n)
        .map(|_| {
            let o = rng.in_box(&outer);
            let mut dir = if edge || rng.below(3) != 0 { targets.point(&mut rng, edge) - o } else { rng.unit() };
            if dir == Vec3::ZERO {
                dir = Vec3::X;
            }
            if rng.coin() {
                dir = dir.normalize();
            }
            let tmin = if rng.below(8) == 0 { rng.f32() * 0.05 } else { 0.0 };
            let tmax = if rng.below(8) == 0 { tmin + rng.f32() * diag } else { f32::INFINITY };
            Ray::new(o, dir, tmin, tmax)
        })
        .collect()
}

#[derive(Default)]
struct Tally {
    rays: usize,
    certain: usize,
    certain_hits: usize,
    doubtful: usize,
    /// Far-off misses the bounds would allow (`reference::EDGE_ON`).
    edge_on: usize,
    /// Doubtful for another reason than the interval alone.
    doubtful_not_interval: usize,
    /// Doubtful rays per reason (a ray can have several).
    reasons: std::collections::BTreeMap<String, usize>,
    occlusion_checks: usize,
    /// Sampled rays where the reference's own occlusion query was compared
    /// with the answer derived from its closest hit.
    self_checks: usize,
    failures: Vec<String>,
}

impl Tally {
    fn fail(&mut self, s: String) {
        if self.failures.len() < 1000 {
            self.failures.push(s);
        }
    }
}

/// Whether a certain answer and a traversal hit agree within the bounds.
fn agrees(j: &Judged, h: &Hit) -> bool {
    match &j.hit {
        None => !h.is_hit(),
        Some(r) => {
            h.is_hit()
                && (h.instance, h.primitive) == r.key()
                && (h.t as f64 - r.t).abs() <= r.t_err
                && (h.u as f64 - r.bary[1]).abs() <= r.weight_err[1]
                && (h.v as f64 - r.bary[2]).abs() <= r.weight_err[2]
        }
    }
}

fn check(label: &str, world: &World, reference: &Reference, rays: &[Ray], tally: &mut Tally) {
    let judged: Vec<Judged> = rays.par_iter().map(|r| reference.closest_judged(r)).collect();
    // Occlusion queries derived from the closest answer: (ray, expected;
    // None where an f32 test may answer either way).
    let mut occ_rays = Vec::new();
    let mut occ_expected: Vec<Option<bool>> = Vec::new();
    for (r, j) in rays.iter().zip(&judged) {
        occ_rays.push(*r);
        occ_expected.push(if j.is_certain() {
            Some(j.hit.is_some())
        } else if !j.miss_possible {
            Some(true)
        } else {
            None
        });
        if let (true, Some(h)) = (j.is_certain(), &j.hit) {
            let half = (h.t * 0.5) as f32;
            if (half as f64) < h.t - h.t_err && half >= r.tmin {
                occ_rays.push(Ray { tmax: half, ..*r });
                occ_expected.push(Some(false));
            }
            let beyond = ((h.t + 2.0 * h.t_err) * (1.0 + 2.0 * f32::EPSILON as f64)) as f32;
            if beyond <= r.tmax {
                occ_rays.push(Ray { tmax: beyond, ..*r });
                occ_expected.push(Some(true));
            }
        }
    }
    // The derivation, checked against the reference's own occlusion query.
    let sample: Vec<usize> = (0..occ_rays.len()).step_by(17).collect();
    let own: Vec<Option<bool>> = sample.par_iter().map(|&i| reference.occluded_judged(&occ_rays[i])).collect();
    for (&i, o) in sample.iter().zip(&own) {
        if let (Some(a), Some(b)) = (o, occ_expected[i]) {
            if *a != b {
                tally.fail(format!("{label}: reference occlusion {a} vs derived {b} for {:?}", occ_rays[i]));
            }
        }
        tally.self_checks += 1;
    }

    for mode in Mode::ALL {
        let hits = closest(&world.accel, mode, rays);
        for (i, (h, j)) in hits.iter().zip(&judged).enumerate() {
            let answer = h.is_hit().then_some(((h.instance, h.primitive), h.t));
            if j.is_certain() {
                if !agrees(j, h) {
                    tally.fail(format!("{label} {mode:?}: ray {i} {:?}: got {h:?}, reference {:?}", rays[i], j.hit));
                }
            } else if !j.allows(answer) {
                tally.fail(format!(
                    "{label} {mode:?}: doubtful ray {i} {:?} ({:?}): got {h:?}, not among {:?} (miss allowed: {})",
                    rays[i], j.doubts, j.possible, j.miss_possible
                ));
            }
        }
        let occ = occluded(&world.accel, mode, &occ_rays);
        for (i, (o, e)) in occ.iter().zip(&occ_expected).enumerate() {
            if let Some(e) = e {
                if o != e {
                    tally.fail(format!("{label} {mode:?}: occlusion {:?}: got {o}, reference {e}", occ_rays[i]));
                }
            }
        }
    }
    tally.occlusion_checks += occ_expected.iter().filter(|e| e.is_some()).count();
    tally.rays += rays.len();
    for j in &judged {
        tally.edge_on += j.edge_on;
        if j.is_certain() {
            tally.certain += 1;
            tally.certain_hits += j.hit.is_some() as usize;
        } else {
            tally.doubtful += 1;
            tally.doubtful_not_interval += j.doubts.iter().any(|d| *d != Doubt::Interval) as usize;
            for d in &j.doubts {
                *tally.reasons.entry(format!("{d:?}")).or_default() += 1;
            }
        }
    }
}

/// Points probed per scene with alpha-tested triangles (each: one production
/// alpha test and one reference evaluation, no ray search: ~1 µs).
const ALPHA_PROBES: usize = 40_000;
/// Share of probes where the reference cannot tell pass from fail (its
/// interval straddles the cutoff). Measured on Sponza: 24 of 40000
/// (0.06%); an alpha error bound turning loose fails this.
const MAX_ALPHA_UNSURE: f64 = 0.002;
/// Sure probes required with an exact alpha within `ALPHA_NEAR` above and
/// below the cutoff: they are what a shifted or inverted cutoff gets wrong
/// (measured on Sponza: 120 above, 111 below).
const MIN_ALPHA_NEAR: usize = 50;
const ALPHA_NEAR: f64 = 0.05;

/// Production's any-hit alpha test (`traverse::alpha_passes`, which every
/// mode and the bit-exact oracle share) against the reference's own alpha
/// evaluation, at random f32 weights on random alpha-tested triangles. The
/// ray searches above see an alpha error only where a ray happens to meet
/// an alpha edge with a sure verdict (a few rays per scene); these probes
/// meet thousands. Returns a summary, or None without alpha-tested triangles.
fn alpha_probes(name: &str, world: &World, reference: &Reference, seed: u64) -> Option<String> {
    let accel = &world.accel;
    let tested: Vec<(usize, usize)> = (0..accel.blases.len())
        .flat_map(|b| {
            let blas = &accel.blases[b];
            (0..blas.alpha_index.len()).filter(move |&i| blas.alpha_index[i] != u32::MAX).map(move |i| (b, i))
        })
        .collect();
    if tested.is_empty() {
        return None;
    }
    let mut rng = Rng::new(seed);
    let (mut sure, mut unsure, mut near_above, mut near_below, mut passes) = (0, 0, 0, 0, 0);
    let mut failures = Vec::new();
    for _ in 0..ALPHA_PROBES {
        let (b, i) = tested[rng.below(tested.len())];
        let blas = &accel.blases[b];
        let (mut u, mut v) = (rng.f32(), rng.f32());
        if u + v > 1.0 {
            (u, v) = (1.0 - u, 1.0 - v);
        }
        let ours = alpha_passes(accel, blas, i, u, v);
        let bary = [1.0 - u as f64 - v as f64, u as f64, v as f64];
        // The f32 weight 1 - u - v rounds twice.
        let werr = 4.0 * f32::EPSILON as f64;
        let Some(range) = reference.alpha_at(b as u32, blas.primitive_ids[i], bary, werr) else {
            failures.push(format!("mesh {b} leaf triangle {i}: alpha-tested in the BLAS but not by the reference"));
            continue;
        };
        match range.verdict() {
            AlphaVerdict::Unsure { .. } => unsure += 1,
            verdict => {
                sure += 1;
                let pass = verdict == AlphaVerdict::Pass;
                passes += pass as usize;
                let d = range.alpha - range.cutoff;
                near_above += (0.0..ALPHA_NEAR).contains(&d) as usize;
                near_below += (d < 0.0 && d > -ALPHA_NEAR) as usize;
                if pass != ours && failures.len() < 10 {
                    failures.push(format!(
                        "mesh {b} leaf triangle {i} at (u, v) = ({u}, {v}): production {}, reference {range:?}",
                        if ours { "passes" } else { "fails" }
                    ));
                }
            }
        }
    }
    let line = format!(
        "alpha probes {name}: {ALPHA_PROBES} points on {} alpha-tested triangles, {sure} sure ({passes} pass), {unsure} unsure ({:.2}%), sure within {ALPHA_NEAR} of the cutoff: {near_above} above, {near_below} below",
        tested.len(),
        100.0 * unsure as f64 / ALPHA_PROBES as f64
    );
    report(&line);
    assert!(failures.is_empty(), "{name}: the alpha test disagrees with the reference: {}", failures.join("; "));
    assert!(
        unsure as f64 <= MAX_ALPHA_UNSURE * ALPHA_PROBES as f64,
        "{name}: too many unsure alpha probes (cap {}%): {line}",
        100.0 * MAX_ALPHA_UNSURE
    );
    assert!(
        near_above >= MIN_ALPHA_NEAR && near_below >= MIN_ALPHA_NEAR,
        "{name}: too few sure probes near the cutoff to see it move: {line}"
    );
    Some(line)
}

fn reference_case(i: usize) {
    let case = &CASES[i];
    let name = case.name;
    let scene = match case.path {
        None => default_scene(),
        Some(p) => match load_shared(p) {
            Some(s) => s,
            None => return,
        },
    };
    let world = world(scene);
    let start = Instant::now();
    let reference = Reference::new(&world.scene, true);
    let tris = reference.triangle_count().max(1);
    let n = ((BUDGET / tris as f64) as usize).clamp(MIN_RAYS, MAX_RAYS);
    let targets = Targets::new(&world.scene, &reference);
    assert!(!targets.tris.is_empty(), "{name}: nothing to trace");
    let (mut generic, mut spawned, mut edge) = (Tally::default(), Tally::default(), Tally::default());

    // The renderer's rays: primary rays count as generic; shadow and
    // reflection rays start on a surface: the triangle they leave lies
    // within the reference's t bound of tmin (the renderer's offset is sized
    // to production's own, tighter, bound), so doubts at the interval are
    // expected there and only their other doubts are capped.
    let camera = camera_of(&world.scene);
    let settings =
        RenderSettings { width: 48, height: 32, tile_size: 16, modes: Modes::all(Mode::Single), ..Default::default() };
    let mut counts = Vec::new();
    for kind in RayKind::ALL {
        let set = record_rays(&world, &camera, &settings, kind);
        let step = set.rays.len().div_ceil((n / 9).max(1)).max(1);
        let rays: Vec<Ray> = set.rays.iter().step_by(step).copied().collect();
        counts.push(format!("{} {}", kind.name(), rays.len()));
        let tally = if kind == RayKind::Primary { &mut generic } else { &mut spawned };
        check(&format!("{name} {}", kind.name()), &world, &reference, &rays, tally);
    }
    let bounds = world.accel.bounds();
    let random =
        random_rays(&bounds, &targets, n.saturating_sub(generic.rays + spawned.rays), 0x5EED + i as u64, false);
    check(&format!("{name} random"), &world, &reference, &random, &mut generic);
    let aimed = random_rays(&bounds, &targets, n / 10, 0xED6E + i as u64, true);
    check(&format!("{name} edge"), &world, &reference, &aimed, &mut edge);
    let alpha = alpha_probes(name, &world, &reference, 0xA1FA + i as u64);
    if name == "Sponza" {
        assert!(alpha.is_some(), "Sponza has alpha-tested foliage and chains");
    }

    let summary = |t: &Tally| {
        let reasons = t.reasons.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ");
        format!(
            "{} rays, certain {} ({} hits), doubtful {} ({:.2}%; {reasons}), edge-on misses {}",
            t.rays,
            t.certain,
            t.certain_hits,
            t.doubtful,
            100.0 * t.doubtful as f64 / t.rays.max(1) as f64,
            t.edge_on
        )
    };
    report(&format!(
        "reference {name}: {tris} triangles, {} instances, rays ({}, random {}); generic: {}; spawned: {}; edge: {}; occlusion checks {}, reference self-checks {}; modes {}; {:.1?}",
        reference.traced_instances().len(),
        counts.join(", "),
        random.len(),
        summary(&generic),
        summary(&spawned),
        summary(&edge),
        generic.occlusion_checks + spawned.occlusion_checks + edge.occlusion_checks,
        generic.self_checks + spawned.self_checks + edge.self_checks,
        Mode::ALL.len(),
        start.elapsed()
    ));
    let failures: Vec<&String> = generic.failures.iter().chain(&spawned.failures).chain(&edge.failures).collect();
    for f in failures.iter().take(10) {
        eprintln!("FAILURE {f}");
    }
    assert!(failures.is_empty(), "{name}: {} failures, first: {}", failures.len(), failures[0]);
    assert!(generic.rays + spawned.rays >= MIN_RAYS, "{name}: only {} rays compared", generic.rays + spawned.rays);
    let share = |k: usize, t: &Tally| k as f64 / t.rays.max(1) as f64;
    assert!(
        share(generic.doubtful, &generic) <= max_doubtful(name),
        "{name}: too many doubtful generic rays (cap {:.1}%): {}",
        100.0 * max_doubtful(name),
        summary(&generic)
    );
    assert!(
        share(spawned.doubtful_not_interval, &spawned) <= max_doubtful(name).max(SPAWNED_FLOOR),
        "{name}: too many spawned rays doubtful other than at tmin (cap {:.1}%): {}",
        100.0 * max_doubtful(name).max(SPAWNED_FLOOR),
        summary(&spawned)
    );
    assert!(
        generic.certain_hits as f64 >= MIN_CERTAIN_HITS * generic.rays as f64,
        "{name}: too few certain hits for a meaningful comparison: {}",
        summary(&generic)
    );
}

#[test]
fn reference_default_scene() {
    reference_case(0);
}
/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn reference_sponza() {
    reference_case(1);
}
/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn reference_damaged_helmet() {
    reference_case(2);
}
/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn reference_simple_instancing() {
    reference_case(3);
}
/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn reference_negative_scale() {
    reference_case(4);
}
