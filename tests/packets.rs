//! Every traversal mode against `single`: camera rays of every kind (as the
//! renderer records them), random rays, rays with signed-zero direction
//! components and rays on box planes, invalid and NaN rays; every SIMD level
//! the CPU has and the portable lanes; several packet sizes and orders; and
//! `raypack render --mode M` giving the same PNG for every mode.
//!
//! Results must be identical: same instance and primitive, t and
//! barycentrics to the bit, the same occlusion answer.
//!
//! Needs the shared scenes (`RAYPACK_SCENES`, else `../shared/scenes`) for
//! every case but the default scene: a missing scene fails the test unless
//! `RAYPACK_ALLOW_SKIP=1`.

mod resources;

use std::sync::OnceLock;
use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;

use raypack::accel::traverse::{
    trace_closest_hinted, trace_closest_masked, trace_occluded_hinted, trace_occluded_masked, TraceHint,
};
use raypack::accel::{BuildSettings, Hit, Ray};
use raypack::render::tiles::record_rays;
use raypack::render::{Mode, RayKind, RayOrder, RenderSettings, World};
use raypack::scene::{self, procedural::default_scene, Camera};
use raypack::simd::Level;

const SCENES: [(&str, Option<&str>); 6] = [
    ("default", None),
    ("Sponza", Some("Sponza/Sponza.gltf")),
    ("DamagedHelmet", Some("DamagedHelmet/glTF-Binary/DamagedHelmet.glb")),
    ("SimpleInstancing", Some("SimpleInstancing/glTF-Binary/SimpleInstancing.glb")),
    ("NegativeScaleTest", Some("NegativeScaleTest/glTF/NegativeScaleTest.gltf")),
    ("MetalRoughSpheresNoTextures", Some("MetalRoughSpheresNoTextures/glTF-Binary/MetalRoughSpheresNoTextures.glb")),
];

static WORLDS: [OnceLock<Option<World>>; 6] = [const { OnceLock::new() }; 6];

fn world(i: usize) -> Option<&'static World> {
    WORLDS[i]
        .get_or_init(|| {
            let (name, path) = SCENES[i];
            let scene = match path {
                None => default_scene(),
                Some(p) => {
                    let full = resources::scene_file(p)?;
                    scene::load(&full, &Default::default()).unwrap_or_else(|e| panic!("{name}: {e}"))
                }
            };
            Some(World::new(scene, &BuildSettings::default()))
        })
        .as_ref()
}

fn camera(w: &World) -> Camera {
    w.scene.cameras.first().cloned().unwrap_or_else(|| Camera::framing(&w.scene.bounds()))
}

/// A small deterministic generator (xorshift*).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn f32(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn unit(&mut self) -> Vec3 {
        loop {
            let v = Vec3::new(self.f32(), self.f32(), self.f32()) * 2.0 - Vec3::ONE;
            let l = v.length_squared();
            if l > 1e-4 && l <= 1.0 {
                return v / l.sqrt();
            }
        }
    }
}

/// Random rays in the (enlarged) scene bounds: random directions, towards
/// random vertices, axis-aligned with signed zeros, origins exactly on BVH
/// box planes, short segments, and invalid/NaN ones.
fn random_rays(w: &World, n: usize, seed: u64) -> Vec<Ray> {
    let mut rng = Rng(seed | 1);
    let b = w.accel.bounds();
    let pad = b.diagonal() * 0.1;
    let (lo, size) = (b.min - pad, b.diagonal() + 2.0 * pad);
    let verts: Vec<Vec3> = w
        .accel
        .tlas
        .instance_ids
        .iter()
        .flat_map(|&i| {
            let inst = &w.accel.instances[i as usize];
            let blas = &w.accel.blases[inst.blas as usize];
            blas.triangles.iter().step_by(97).map(move |t| inst.object_to_world.transform_point3(t[0]))
        })
        .collect();
    let planes: Vec<(usize, f32)> = w
        .accel
        .blases
        .iter()
        .flat_map(|bl| {
            bl.nodes.iter().step_by(31).flat_map(|nd| (0..3).flat_map(move |a| [(a, nd.min[a]), (a, nd.max[a])]))
        })
        .collect();
    (0..n)
        .map(|i| {
            let mut o = lo + Vec3::new(rng.f32(), rng.f32(), rng.f32()) * size;
            let mut d = match rng.below(5) {
                0 | 1 => rng.unit(),
                2 if !verts.is_empty() => verts[rng.below(verts.len())] - o,
                _ => {
                    let mut d = Vec3::ZERO;
                    for k in 0..3 {
                        d[k] = if rng.below(2) == 0 { 0.0 } else { -0.0 };
                        if rng.below(3) == 0 {
                            d[k] = rng.f32() - 0.5;
                        }
                    }
                    d[rng.below(3)] = if rng.below(2) == 0 { 1.0 } else { -1.0 };
                    d
                }
            };
            if rng.below(4) == 0 && !planes.is_empty() {
                // Origin exactly on a box plane (with a zero direction
                // component along it sometimes): the 0 * inf slab case.
                let (a, p) = planes[rng.below(planes.len())];
                o[a] = p;
                if rng.below(2) == 0 {
                    d[a] = 0.0;
                }
            }
            if d == Vec3::ZERO {
                d = Vec3::Y;
            }
            let tmin = if rng.below(8) == 0 { rng.f32() * 0.05 } else { 0.0 };
            let tmax = if rng.below(6) == 0 { tmin + rng.f32() * size.length() } else { f32::INFINITY };
            let mut r = Ray::new(o, d, tmin, tmax);
            match i % 97 {
                0 => r.dir = Vec3::ZERO,
                1 => r.origin.x = f32::NAN,
                2 => r.dir.y = f32::NAN,
                3 => r.tmax = f32::NAN,
                4 => (r.tmin, r.tmax) = (2.0, 1.0),
                5 => r.origin.z = f32::INFINITY,
                6 => (r.tmin, r.tmax) = (f32::NEG_INFINITY, f32::NEG_INFINITY),
                _ => {}
            }
            r
        })
        .collect()
}

fn same(a: &Hit, b: &Hit) -> bool {
    a.t.to_bits() == b.t.to_bits()
        && a.instance == b.instance
        && a.primitive == b.primitive
        && a.u.to_bits() == b.u.to_bits()
        && a.v.to_bits() == b.v.to_bits()
}

const BATCH: usize = 256;

/// Closest hits of `rays` (through exact mode when `hint.exact`).
fn closest(w: &World, mode: Mode, hint: &TraceHint, rays: &[Ray], batch: usize) -> Vec<Hit> {
    let mut hits = vec![Hit::MISS; rays.len()];
    let exact = hint.exact.then(|| w.exact());
    hits.par_chunks_mut(batch).zip(rays.par_chunks(batch)).for_each(|(h, r)| match &exact {
        Some(e) => e.closest(mode, hint, r, h, None),
        None => trace_closest_hinted(&w.accel, mode, hint, r, h, None),
    });
    hits
}

fn occluded(w: &World, mode: Mode, hint: &TraceHint, rays: &[Ray], batch: usize) -> Vec<bool> {
    let mut occ = vec![false; rays.len()];
    let exact = hint.exact.then(|| w.exact());
    occ.par_chunks_mut(batch).zip(rays.par_chunks(batch)).for_each(|(o, r)| match &exact {
        Some(e) => e.occluded(mode, hint, r, o, None),
        None => trace_occluded_hinted(&w.accel, mode, hint, r, o, None),
    });
    occ
}

/// Hints to try a mode with: every SIMD level (and the portable lanes),
/// packet sizes and orders; exact mode's hits when `exact`.
fn hints(kind: Option<RayKind>, tile_width: u32, exact: bool) -> Vec<TraceHint> {
    let mut out = Vec::new();
    for level in Level::ALL.into_iter().filter(|l| l.available()) {
        out.push(TraceHint { kind, tile_width, simd: Some(level), exact, ..TraceHint::default() });
    }
    for (size, order) in
        [(8, RayOrder::RowMajor), (32, RayOrder::Quadrant), (4, RayOrder::Morton), (13, RayOrder::Morton)]
    {
        out.push(TraceHint { kind, tile_width, packet_size: size, ray_order: order, exact, ..TraceHint::default() });
    }
    out
}

/// Compares every mode with `single` on `rays` (both in exact mode when
/// `exact`); returns the mismatch count (and prints the first few).
fn check(
    label: &str,
    w: &World,
    kind: Option<RayKind>,
    tile_width: u32,
    rays: &[Ray],
    batch: usize,
    exact: bool,
) -> usize {
    let base = TraceHint { kind, tile_width, exact, ..TraceHint::default() };
    let want = closest(w, Mode::Single, &base, rays, batch);
    // Occlusion at the ray's own tmax and just at / below its closest hit.
    let mut occ_rays = rays.to_vec();
    for (r, h) in rays.iter().zip(&want) {
        if h.is_hit() {
            occ_rays.push(Ray { tmax: h.t, ..*r });
            occ_rays.push(Ray { tmax: h.t * (1.0 - 1e-6), ..*r });
        }
    }
    let want_occ = occluded(w, Mode::Single, &base, &occ_rays, batch);
    let mut bad = 0;
    for mode in Mode::ALL.into_iter().filter(|&m| m != Mode::Single) {
        for hint in hints(kind, tile_width, exact) {
            let t0 = Instant::now();
            let got = closest(w, mode, &hint, rays, batch);
            if std::env::var("PACKETS_VERBOSE").is_ok() {
                eprintln!("{label} {mode:?} {hint:?}: {:?}", t0.elapsed());
            }
            for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                if !same(g, e) {
                    if bad < 8 {
                        println!("MISMATCH {label} {mode:?} {hint:?}: ray {i} {:?} got {g:?} want {e:?}", rays[i]);
                    }
                    bad += 1;
                }
            }
            let got = occluded(w, mode, &hint, &occ_rays, batch);
            for (i, (g, e)) in got.iter().zip(&want_occ).enumerate() {
                if g != e {
                    if bad < 8 {
                        println!("MISMATCH {label} {mode:?} {hint:?}: occlusion of {:?} got {g} want {e}", occ_rays[i]);
                    }
                    bad += 1;
                }
            }
        }
    }
    bad
}

fn scene_case(i: usize, random: usize) {
    let Some(w) = world(i) else { return };
    world_case(SCENES[i].0, w, random, 0x5eed + i as u64);
}

/// Every ray kind of a small frame, and `random` random rays, in every mode
/// against `single`.
fn world_case(name: &str, w: &World, random: usize, seed: u64) {
    let start = Instant::now();
    let mut bad = 0;
    let mut counts = Vec::new();
    // Every ray kind as the renderer traces it (small frame; every surface
    // a mirror so that there are reflection rays in every scene).
    let settings = RenderSettings {
        width: 96,
        height: 64,
        tile_size: 16,
        mirror_metallic_min: 0.0,
        mirror_roughness_max: 1.0,
        ..Default::default()
    };
    let cam = camera(w);
    for kind in RayKind::ALL {
        let set = record_rays(w, &cam, &settings, kind);
        counts.push(format!("{} {}", kind.name(), set.rays.len()));
        // Primary rays: in tile batches with the tile layout.
        let (tw, batch) = if kind == RayKind::Primary { (16, 256) } else { (0, BATCH) };
        bad += check(&format!("{name} {}", kind.name()), w, Some(kind), tw, &set.rays, batch, false);
        // The same rays with no hint at all, in odd-sized batches.
        bad += check(&format!("{name} {} (no hint)", kind.name()), w, None, 0, &set.rays, 100, false);
        // Exact mode: the same in every mode too, on the first quarter of
        // the rays (whole tiles for primary rays; its f64 re-traces are slow).
        let quarter = &set.rays[..set.rays.len() / 4];
        bad += check(&format!("{name} {} (exact)", kind.name()), w, Some(kind), tw, quarter, batch, true);
    }
    let rays = random_rays(w, random, seed);
    bad += check(&format!("{name} random"), w, None, 0, &rays, BATCH, false);
    bad += check(&format!("{name} random (exact)"), w, None, 0, &rays[..random / 4], BATCH, true);
    println!(
        "packets {name}: rays {} + {random} random, modes {:?}, {bad} mismatches, {:.1?}",
        counts.join(", "),
        Mode::ALL,
        start.elapsed()
    );
    assert_eq!(bad, 0, "{name}: {bad} mismatches");
}

#[test]
fn modes_match_single_default_scene() {
    scene_case(0, 20_000);
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn modes_match_single_sponza() {
    scene_case(1, 6_000);
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn modes_match_single_damaged_helmet() {
    scene_case(2, 6_000);
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn modes_match_single_simple_instancing() {
    scene_case(3, 10_000);
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn modes_match_single_negative_scale() {
    scene_case(4, 10_000);
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn modes_match_single_metal_rough_spheres() {
    scene_case(5, 6_000);
}

/// With a valid mask, inactive rays keep whatever their hit (or occlusion
/// flag) held and active ones get exactly `single`'s unmasked answer, in
/// every mode, for masks that are empty, full, sparse and dense.
/// Animated scenes posed at several times: the TLAS updated over moved
/// instances (and the lone-instance shortcut recomputed) and the refitted
/// BLAS of a skinned mesh (the Fox; exact mode's f64 copy follows it)
/// answer alike in every mode.
#[test]
fn modes_match_single_at_animation_times() {
    let animated = [
        // The swarm is slow to trace (4000 overlapping instances): one posed time.
        ("swarm", None, &[3.3f32][..], 1_000),
        ("CesiumMilkTruck", Some("CesiumMilkTruck/glTF/CesiumMilkTruck.gltf"), &[0.0, 0.2, 0.71, 1.1][..], 5_000),
        ("BoxAnimated", Some("BoxAnimated/glTF-Binary/BoxAnimated.glb"), &[0.0, 0.9, 1.7, 3.0][..], 5_000),
        ("AnimatedCube", Some("AnimatedCube/glTF/AnimatedCube.gltf"), &[0.4, 1.5][..], 3_000),
        ("Fox", Some("Fox/glTF-Binary/Fox.glb"), &[0.2, 1.7, 3.1][..], 3_000),
    ];
    for (k, (name, path, times, random)) in animated.into_iter().enumerate() {
        let scene = match path {
            None => scene::procedural::swarm_scene(),
            Some(p) => {
                let Some(full) = resources::scene_file(p) else { continue };
                scene::load(&full, &Default::default()).unwrap_or_else(|e| panic!("{name}: {e}"))
            }
        };
        let mut w = World::new(scene, &BuildSettings::default());
        for &t in times {
            let u = w.set_time(0, t);
            world_case(&format!("{name} t={t} ({} moved)", u.moved), &w, random, 0xa11 + k as u64);
        }
        let u = w.accel.updates;
        assert!(u.tlas_rebuilds + u.tlas_refits > 0, "{name}: never moved");
    }
}

#[test]
fn masked_batches_leave_inactive_rays_unchanged() {
    let w = world(0).expect("the default scene is embedded");
    let settings = RenderSettings { width: 64, height: 32, tile_size: 16, ..Default::default() };
    let primary = record_rays(w, &camera(w), &settings, RayKind::Primary).rays;
    let random = random_rays(w, 4096, 0xa11);
    let sentinel = Hit { t: -7.0, instance: 12345, primitive: 678, u: 0.25, v: 0.5 };
    let mut rng = Rng(0x3a5c);
    for (rays, tile) in [(&primary, 16u32), (&random, 0)] {
        let want = closest(w, Mode::Single, &TraceHint::default(), rays, BATCH);
        let want_occ = occluded(w, Mode::Single, &TraceHint::default(), rays, BATCH);
        for mode in Mode::ALL {
            for density in [0, 1, 8, 15, 16] {
                let hint = TraceHint { tile_width: tile, ..TraceHint::default() };
                for (b, chunk) in rays.chunks(256).enumerate() {
                    let active: Vec<bool> = chunk.iter().map(|_| rng.below(16) < density).collect();
                    let mut hits = vec![sentinel; chunk.len()];
                    trace_closest_masked(&w.accel, mode, &hint, chunk, &active, &mut hits);
                    let flags: Vec<bool> = (0..chunk.len()).map(|i| i % 3 == 0).collect();
                    let mut occ = flags.clone();
                    trace_occluded_masked(&w.accel, mode, &hint, chunk, &active, &mut occ);
                    for (i, &a) in active.iter().enumerate() {
                        let k = b * 256 + i;
                        let (h, o) = if a { (want[k], want_occ[k]) } else { (sentinel, flags[i]) };
                        assert!(same(&hits[i], &h), "{mode:?} density {density}: ray {k} active {a}: {:?}", hits[i]);
                        assert_eq!(occ[i], o, "{mode:?} density {density}: occlusion of ray {k}, active {a}");
                    }
                }
            }
        }
    }
}

/// `raypack render` with each mode (and one mix of modes per ray kind)
/// writes the same PNG, byte for byte, as with `--mode single`.
fn render_png_case(i: usize) {
    let (name, path) = SCENES[i];
    let scene_arg = match path {
        None => None,
        Some(p) => {
            let Some(full) = resources::scene_file(p) else { return };
            Some(full.to_string_lossy().into_owned())
        }
    };
    let dir = std::env::temp_dir().join(format!("raypack-packets-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let render = |label: &str, mode_args: &[&str]| -> Vec<u8> {
        let out = dir.join(format!("{name}-{label}.png"));
        let mut args: Vec<String> = vec!["render".into()];
        args.extend(scene_arg.clone());
        args.extend(["--width", "320", "--height", "180", "--out"].map(String::from));
        args.push(out.to_string_lossy().into_owned());
        args.extend(mode_args.iter().map(|s| s.to_string()));
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_raypack")).args(&args).output().expect("run raypack");
        assert!(o.status.success(), "{name} {label}: {}", String::from_utf8_lossy(&o.stderr));
        std::fs::read(&out).unwrap()
    };
    let want = render("single", &["--mode", "single"]);
    let mut cases: Vec<(String, Vec<&str>)> =
        Mode::ALL.iter().skip(1).map(|m| (m.name().to_string(), vec!["--mode", m.name()])).collect();
    cases.push((
        "mixed".into(),
        vec!["--primary-mode", "ranged", "--shadow-mode", "packet4", "--reflection-mode", "partition"],
    ));
    for (label, args) in &cases {
        let got = render(label, args);
        assert!(got == want, "{name}: `raypack render {}` differs from --mode single", args.join(" "));
    }
    println!("packets {name}: {} renders byte-identical to single ({} bytes)", cases.len(), want.len());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn render_png_identical_in_every_mode_default_scene() {
    render_png_case(0);
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn render_png_identical_in_every_mode_sponza() {
    render_png_case(1);
}
