//! The BVH oracle and the BVH invariants, on the procedural default scene
//! and on shared glTF scenes.
//!
//! Oracle: for random rays and for the rays the renderer itself traces
//! (primary, shadow and reflection rays recorded at a small resolution),
//! every traversal mode must return exactly what a brute-force loop over
//! all triangles returns (see `common::Oracle`): hit or miss, t and
//! barycentrics to the bit, instance and primitive. Occlusion is checked
//! with the ray's own tmax and with tmax at, just below and well below the
//! closest hit.
//!
//! Invariants: bounds containment, every non-degenerate triangle exactly
//! once (at least once, and covered by its references' leaves, with spatial
//! splits), reported statistics (SAH cost, depth, leaves) equal to
//! recomputed ones, depth <= MAX_DEPTH, and the same tree on 1 and 2 threads.
//!
//! Every case runs with both BLAS builders (binned and SBVH), and the
//! instanced ones also with the other TLAS builder (binned top-down or
//! clustering): the trees differ, the answers must not. Refitted BLASes
//! (a twisted mesh, instanced) must answer as the brute force over the
//! moved triangles does.
//!
//! Needs the shared scenes (`RAYPACK_SCENES`, else `../shared/scenes`) for
//! every case but the default scene: a missing scene fails the test unless
//! `RAYPACK_ALLOW_SKIP=1`.

mod common;

use std::sync::OnceLock;
use std::time::Instant;

use common::*;
use glam::{Affine3A, DVec3, Vec3};
use raypack::accel::{BuildSettings, Builder, Hit, Ray, TlasBuilder, TlasUpdate};
use raypack::bench::refit::twist;
use raypack::render::tiles::record_rays;
use raypack::render::{Mode, Modes, RayKind, RenderSettings, World};
use raypack::scene::procedural::default_scene;

/// Brute-force triangle tests allowed per scene (~4 ns each): keeps each
/// scene's oracle within a few seconds on 2 cores.
const TEST_BUDGET: f64 = 6e8;
const MAX_RAYS: usize = 20_000;

struct Case {
    name: &'static str,
    /// Relative to the shared scene folder; None: the procedural default.
    path: Option<&'static str>,
}

const CASES: [Case; 6] = [
    Case { name: "default", path: None },
    Case { name: "Sponza", path: Some("Sponza/Sponza.gltf") },
    Case { name: "DamagedHelmet", path: Some("DamagedHelmet/glTF-Binary/DamagedHelmet.glb") },
    Case { name: "SimpleInstancing", path: Some("SimpleInstancing/glTF-Binary/SimpleInstancing.glb") },
    Case { name: "NegativeScaleTest", path: Some("NegativeScaleTest/glTF/NegativeScaleTest.gltf") },
    Case {
        name: "MetalRoughSpheresNoTextures",
        path: Some("MetalRoughSpheresNoTextures/glTF-Binary/MetalRoughSpheresNoTextures.glb"),
    },
];

/// What a case's world is built with: each BLAS builder with the default
/// TLAS builder, and the binned BLAS with the other TLAS builder.
#[derive(Clone, Copy)]
enum Trees {
    Blas(Builder),
    OtherTlas,
}

impl Trees {
    fn settings(self) -> BuildSettings {
        match self {
            Trees::Blas(b) => BuildSettings::default().with_builder(b),
            Trees::OtherTlas => {
                let other = TlasBuilder::ALL.into_iter().find(|&t| t != TlasBuilder::default()).unwrap();
                BuildSettings::default().with_tlas_builder(other)
            }
        }
    }

    fn index(self) -> usize {
        match self {
            Trees::Blas(b) => b as usize,
            Trees::OtherTlas => 2,
        }
    }
}

impl std::fmt::Display for Trees {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.settings();
        write!(f, "{}, TLAS {}", s.builder, s.tlas_builder)
    }
}

static WORLDS: [[OnceLock<Option<World>>; 6]; 3] = [const { [const { OnceLock::new() }; 6] }; 3];

fn world_of(i: usize, trees: Trees) -> Option<&'static World> {
    WORLDS[trees.index()][i]
        .get_or_init(|| {
            let c = &CASES[i];
            let t = Instant::now();
            let scene = match c.path {
                None => default_scene(),
                Some(p) => load_shared(p)?,
            };
            let w = World::new(scene, &trees.settings());
            println!("{} ({trees}): loaded and built in {:.2?}", c.name, t.elapsed());
            Some(w)
        })
        .as_ref()
}

/// Random rays of several kinds: from anywhere in (slightly enlarged)
/// bounds in random directions, aimed at triangle interiors, vertices and
/// edges, axis-aligned (with signed zeros), and some with tmin > 0 or a
/// finite tmax.
fn random_rays(world: &World, oracle: &Oracle, n: usize, seed: u64) -> Vec<Ray> {
    let mut rng = Rng::new(seed);
    let b = world.accel.bounds();
    let pad = b.diagonal() * 0.1;
    let outer = raypack::geom::Aabb { min: b.min - pad, max: b.max + pad };
    let diag = b.diagonal().length();
    (0..n)
        .map(|_| {
            let o = rng.in_box(&outer);
            let mut dir = match rng.below(4) {
                0 => rng.unit(),
                1 => {
                    let mut d = glam::Vec3::ZERO;
                    for k in 0..3 {
                        d[k] = if rng.coin() { 0.0 } else { -0.0 };
                    }
                    d[rng.below(3)] = rng.sign() as f32;
                    d
                }
                _ => oracle.surface_point(&mut rng).map_or(rng.unit(), |p| p - o),
            };
            if dir == glam::Vec3::ZERO {
                dir = glam::Vec3::X;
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
    hits: usize,
    occlusion_queries: usize,
    brute_occlusion: usize,
    mismatches: Vec<String>,
}

/// Checks every mode against the oracle on `rays` (closest with the ray's
/// own interval; occlusion with its own tmax and with tmax = t*, just below
/// t* and t*/2, where t* is the closest hit over [tmin, inf)).
fn check_rays(label: &str, world: &World, oracle: &Oracle, rays: &[Ray], tally: &mut Tally) {
    use rayon::prelude::*;
    let unbounded: Vec<Ray> = rays.iter().map(|r| Ray { tmax: f32::INFINITY, ..*r }).collect();
    let star: Vec<Hit> = unbounded.par_iter().map(|r| oracle.closest(r)).collect();
    let expect = |r: &Ray, s: &Hit| if s.is_hit() && s.t <= r.tmax { *s } else { Hit::MISS };
    let expected: Vec<Hit> = rays.iter().zip(&star).map(|(r, s)| expect(r, s)).collect();
    // Occlusion queries and their expected answers, derived from t*: the
    // ray is occluded exactly when t* <= tmax.
    let mut occ_rays = Vec::new();
    let mut occ_expected = Vec::new();
    for (r, s) in rays.iter().zip(&star) {
        occ_rays.push(*r);
        occ_expected.push(s.is_hit() && s.t <= r.tmax);
        if s.is_hit() {
            for tmax in [s.t, next_down(s.t), s.t * 0.5] {
                if tmax >= r.tmin {
                    occ_rays.push(Ray { tmax, ..*r });
                    occ_expected.push(s.t <= tmax);
                }
            }
        }
    }
    // The derivation above, checked against the brute-force occlusion loop
    // itself on a sample of the queries.
    let sample: Vec<usize> = (0..occ_rays.len()).step_by(16).collect();
    let brute: Vec<bool> = sample.par_iter().map(|&i| oracle.occluded(&occ_rays[i])).collect();
    for (&i, &b) in sample.iter().zip(&brute) {
        if b != occ_expected[i] {
            tally
                .mismatches
                .push(format!("{label}: brute occlusion {b} vs derived {} for {:?}", occ_expected[i], occ_rays[i]));
        }
    }
    tally.brute_occlusion += sample.len();
    for mode in Mode::ALL {
        let hits = closest(&world.accel, mode, rays);
        for (i, (h, e)) in hits.iter().zip(&expected).enumerate() {
            if !same_hit(h, e) {
                tally.mismatches.push(format!(
                    "{label} {mode:?}: ray {i} {:?} (bits o {:?} d {:?}) got {h:?} expected {e:?}",
                    rays[i],
                    rays[i].origin.to_array().map(f32::to_bits),
                    rays[i].dir.to_array().map(f32::to_bits)
                ));
            }
        }
        let occ = occluded(&world.accel, mode, &occ_rays);
        for (i, (o, e)) in occ.iter().zip(&occ_expected).enumerate() {
            if o != e {
                tally.mismatches.push(format!("{label} {mode:?}: occlusion {:?} got {o} expected {e}", occ_rays[i]));
            }
        }
    }
    tally.rays += rays.len();
    tally.hits += expected.iter().filter(|h| h.is_hit()).count();
    tally.occlusion_queries += occ_rays.len();
}

fn oracle_case(i: usize, trees: Trees) {
    let name = format!("{} ({trees})", CASES[i].name);
    let Some(world) = world_of(i, trees) else { return };
    oracle_world(&name, world, 0x0AC1E + i as u64, TEST_BUDGET);
}

/// Camera and random rays through every mode against the brute force,
/// about `budget` brute-force triangle tests.
fn oracle_world(name: &str, world: &World, seed: u64, budget: f64) {
    let start = Instant::now();
    let oracle = Oracle::new(world);
    let tris = oracle.triangle_count().max(1);
    let n_total = ((budget / tris as f64) as usize).clamp(1_000, MAX_RAYS);
    let mut tally = Tally::default();

    // Camera rays, as the renderer traces them (a share of the budget).
    let camera = camera_of(&world.scene);
    let settings =
        RenderSettings { width: 48, height: 32, tile_size: 16, modes: Modes::all(Mode::Single), ..Default::default() };
    let mut camera_counts = Vec::new();
    for kind in RayKind::ALL {
        let set = record_rays(world, &camera, &settings, kind);
        let cap = n_total / 6;
        let step = set.rays.len().div_ceil(cap.max(1)).max(1);
        let rays: Vec<Ray> = set.rays.iter().step_by(step).copied().collect();
        camera_counts.push(format!("{} {}/{}", kind.name(), rays.len(), set.rays.len()));
        check_rays(&format!("{name} {}", kind.name()), world, &oracle, &rays, &mut tally);
    }
    let camera_rays = tally.rays;
    let n_random = n_total.saturating_sub(camera_rays).max(n_total / 2);
    let rays = random_rays(world, &oracle, n_random, seed);
    check_rays(&format!("{name} random"), world, &oracle, &rays, &mut tally);

    report(&format!(
        "oracle {name}: {} triangles traced, {} instances; rays {} (camera {} [{}], random {}), hits {}, occlusion queries {} ({} also brute-forced), modes {}, mismatches {}, {:.1?}",
        tris,
        oracle.traced.len(),
        tally.rays,
        camera_rays,
        camera_counts.join(", "),
        n_random,
        tally.hits,
        tally.occlusion_queries,
        tally.brute_occlusion,
        Mode::ALL.len(),
        tally.mismatches.len(),
        start.elapsed()
    ));
    for m in tally.mismatches.iter().take(10) {
        println!("MISMATCH {m}");
    }
    assert!(
        tally.mismatches.is_empty(),
        "{name}: {} mismatches, first: {}",
        tally.mismatches.len(),
        tally.mismatches[0]
    );
    assert!(tally.hits > tally.rays / 10, "{name}: too few hits ({}) for a meaningful oracle", tally.hits);
}

fn invariants_case(i: usize, trees: Trees) {
    let name = format!("{} ({trees})", CASES[i].name);
    let name = name.as_str();
    let Some(world) = world_of(i, trees) else { return };
    let start = Instant::now();
    let settings = trees.settings();
    let builder = settings.builder;
    let (nodes, depth) = check_accel(name, world, &settings);
    // The SBVH of a million triangles takes tens of seconds per build on
    // this machine: its determinism is checked on the smaller scenes (and
    // in accel::sbvh's own tests).
    let triangles = world.accel.stats().blas_triangles;
    if builder == Builder::Binned || triangles < 500_000 {
        check_deterministic(name, &world.scene, &settings);
    }
    report(&format!(
        "invariants {name}: {} BLAS, {nodes} BLAS nodes, max depth {depth} (limit {}), TLAS {} nodes, SAH {:.2}, deterministic 1 vs 2 threads, {:.1?}",
        world.accel.blases.len(),
        raypack::accel::build::MAX_DEPTH,
        world.accel.tlas.nodes.len(),
        world.accel.stats().blas_sah_cost,
        start.elapsed()
    ));
}

/// One test per case and builder; all but the default scene need the shared
/// scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
macro_rules! cases {
    ($($case:literal: $oracle:ident $invariants:ident $oracle_sbvh:ident $invariants_sbvh:ident;)*) => {$(
        #[test]
        fn $oracle() {
            oracle_case($case, Trees::Blas(Builder::Binned));
        }
        #[test]
        fn $invariants() {
            invariants_case($case, Trees::Blas(Builder::Binned));
        }
        #[test]
        fn $oracle_sbvh() {
            oracle_case($case, Trees::Blas(Builder::Sbvh));
        }
        #[test]
        fn $invariants_sbvh() {
            invariants_case($case, Trees::Blas(Builder::Sbvh));
        }
    )*};
}

cases! {
    0: oracle_default_scene invariants_default_scene oracle_default_scene_sbvh invariants_default_scene_sbvh;
    1: oracle_sponza invariants_sponza oracle_sponza_sbvh invariants_sponza_sbvh;
    2: oracle_damaged_helmet invariants_damaged_helmet oracle_damaged_helmet_sbvh invariants_damaged_helmet_sbvh;
    3: oracle_simple_instancing invariants_simple_instancing oracle_simple_instancing_sbvh
        invariants_simple_instancing_sbvh;
    4: oracle_negative_scale invariants_negative_scale oracle_negative_scale_sbvh invariants_negative_scale_sbvh;
    5: oracle_metal_rough_spheres invariants_metal_rough_spheres oracle_metal_rough_spheres_sbvh
        invariants_metal_rough_spheres_sbvh;
}

/// The instanced cases (170 and 125 instances: the TLAS matters) with the TLAS
/// builder that is not the default.
macro_rules! other_tlas_cases {
    ($($case:literal: $oracle:ident $invariants:ident;)*) => {$(
        #[test]
        fn $oracle() {
            oracle_case($case, Trees::OtherTlas);
        }
        #[test]
        fn $invariants() {
            invariants_case($case, Trees::OtherTlas);
        }
    )*};
}

other_tlas_cases! {
    1: oracle_sponza_other_tlas invariants_sponza_other_tlas;
    3: oracle_simple_instancing_other_tlas invariants_simple_instancing_other_tlas;
}

/// A closed box of grid faces, tall along y, placed 24 times with random
/// rotations, scales and positions (some overlapping).
fn twisted_scene(seed: u64) -> raypack::scene::Scene {
    let mesh = closed_box(DVec3::new(0.3, 1.0, -0.2), DVec3::new(0.5, 2.0, 0.4), 12);
    let mut rng = Rng::new(seed);
    let placements: Vec<(u32, Affine3A)> = (0..24)
        .map(|_| {
            let t = Affine3A::from_scale_rotation_translation(
                Vec3::splat(rng.range(0.5, 2.0)),
                rng.rotation(),
                Vec3::new(rng.range(-8.0, 8.0), rng.range(-2.0, 2.0), rng.range(-8.0, 8.0)),
            );
            (0, t)
        })
        .collect();
    scene_of(vec![mesh], &placements)
}

/// A refitted BLAS answers as the brute force over the moved triangles, in
/// every mode, with both BLAS builders; its invariants hold.
fn refit_case(builder: Builder) {
    let settings = BuildSettings::default().with_builder(builder);
    let mut world = World::new(twisted_scene(0x7715), &settings);
    let (positions, bounds) = (world.scene.meshes[0].positions.clone(), world.scene.meshes[0].bounds());
    let mut updates: Vec<TlasUpdate> = Vec::new();
    for turns in [0.1, 0.6] {
        let moved = twist(&positions, &bounds, turns);
        updates.push(world.accel.refit_mesh(0, &moved).unwrap());
        world.scene.meshes[0].positions = moved;
        let name = format!("twisted {turns} turns, refitted ({builder})");
        check_accel(&name, &world, &settings);
        oracle_world(&name, &world, 0x7E1 + (turns * 10.0) as u64, TEST_BUDGET / 4.0);
    }
    assert!(world.accel.blases[0].sah_degradation() > 1.0);
    // Refitted or rebuilt by the policy: both were traced above.
    println!("TLAS updates: {updates:?}");
}

#[test]
fn oracle_refitted_blas() {
    refit_case(Builder::Binned);
}

#[test]
fn oracle_refitted_blas_sbvh() {
    refit_case(Builder::Sbvh);
}
