//! Numerical stress tests of the triangle test, the BVH builders and the
//! traversal (every mode in `Mode::ALL`), and of the renderer's
//! self-intersection offset (`shade::offset_origin`).
//!
//! Each test prints its figures on lines starting with `[figures]`
//! (`cargo test --release --test stress -- --nocapture | grep figures`).

mod common;

use std::time::{Duration, Instant};

use glam::{Affine3A, DVec3, Mat3, Vec3};
use rayon::prelude::*;

use common::*;
use raypack::accel::traverse::single;
use raypack::accel::triangle::{intersect, RayPre};
use raypack::accel::{BuildSettings, Builder, Hit, Ray};
use raypack::geom::{is_degenerate, Aabb};
use raypack::render::shade::{offset_origin, spawn_origin, surface};
use raypack::render::{Mode, World};
use raypack::scene::{Camera, Mesh};

/// Runs `f` on its own thread and fails the test if it takes longer than
/// `secs` (a hang in a builder or a traversal loop).
fn within<T: Send + 'static>(secs: u64, what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)));
    });
    match rx.recv_timeout(Duration::from_secs(secs)) {
        Ok(Ok(v)) => v,
        Ok(Err(p)) => std::panic::resume_unwind(p),
        Err(_) => panic!("{what}: did not finish within {secs} s (hang?)"),
    }
}

/// Closest hits and occlusion of `rays` in every mode; panics unless all
/// modes agree bit for bit. Returns the (common) answers.
fn trace_all(world: &World, rays: &[Ray]) -> (Vec<Hit>, Vec<bool>) {
    let mut first: Option<(Vec<Hit>, Vec<bool>)> = None;
    for mode in Mode::ALL {
        let h = closest(&world.accel, mode, rays);
        let o = occluded(&world.accel, mode, rays);
        match &first {
            None => first = Some((h, o)),
            Some((h0, o0)) => {
                for i in 0..rays.len() {
                    assert!(same_hit(&h[i], &h0[i]), "{mode:?} differs from {:?} on {:?}", Mode::ALL[0], rays[i]);
                    assert_eq!(o[i], o0[i], "{mode:?} occlusion differs on {:?}", rays[i]);
                }
            }
        }
    }
    first.expect("Mode::ALL is never empty")
}

// ---------------------------------------------------------------- 3a

/// Rays from inside closed meshes (a fine UV sphere and a box of grids),
/// centred at 0, 1e5, 1e6 and 1e7, with vertices baked at the centre or
/// placed by an instance translation: random directions, and rays aimed
/// exactly at every vertex and at edge points. Every ray must hit.
#[test]
fn watertight_closed_meshes_far_from_the_origin() {
    let start = Instant::now();
    let mut total_rays = 0usize;
    let mut total_leaks = 0usize;
    let mut lines = Vec::new();
    for (ci, c) in [0.0f64, 1e5, 1e6, 1e7].into_iter().enumerate() {
        let center = DVec3::new(c, -0.5 * c, 0.75 * c);
        let radius = if c == 0.0 { 1.0 } else { c * 1e-3 };
        for shape in ["sphere", "box"] {
            for placed in ["baked", "instanced"] {
                let obj_center = if placed == "baked" { center } else { DVec3::ZERO };
                let m = match shape {
                    "sphere" => closed_sphere(obj_center, radius, 192, 96),
                    _ => closed_box(obj_center, DVec3::splat(radius), 40),
                };
                let t =
                    if placed == "baked" { Affine3A::IDENTITY } else { Affine3A::from_translation(center.as_vec3()) };
                let w = world(scene_of(vec![m.clone()], &[(0, t)]));
                let mut rng =
                    Rng::new(0x3A + ci as u64 * 10 + (shape == "box") as u64 * 3 + (placed == "baked") as u64);
                let world_v: Vec<Vec3> = m.positions.iter().map(|&p| t.transform_point3(p)).collect();
                let inside = |rng: &mut Rng| (center + rng.unit64() * radius * 0.9 * rng.f64().cbrt()).as_vec3();
                let mut rays = Vec::new();
                // Random directions, some unnormalised.
                for _ in 0..30_000 {
                    let o = inside(&mut rng);
                    let mut d = rng.unit();
                    if rng.below(4) == 0 {
                        d *= rng.log_uniform(1e-3, 1e3) as f32;
                    }
                    rays.push(Ray::new(o, d, 0.0, f32::INFINITY));
                }
                // Exactly at every vertex, from the exact centre and from random interior points.
                let c32 = center.as_vec3();
                for &v in &world_v {
                    rays.push(Ray::new(c32, v - c32, 0.0, f32::INFINITY));
                    let o = inside(&mut rng);
                    rays.push(Ray::new(o, v - o, 0.0, f32::INFINITY));
                }
                // At edge midpoints and random edge points (each edge is shared
                // by two triangles: one edge per triangle covers them all).
                for (ti, tri) in m.triangles.iter().enumerate() {
                    {
                        let k = ti % 3;
                        let (a, b) = (world_v[tri[k] as usize], world_v[tri[(k + 1) % 3] as usize]);
                        let s = if rng.coin() { 0.5 } else { rng.f32() };
                        let o = inside(&mut rng);
                        rays.push(Ray::new(o, a + (b - a) * s - o, 0.0, f32::INFINITY));
                    }
                }
                // Occlusion with a finite tmax beyond the surface, too.
                let finite: Vec<Ray> =
                    rays.iter().map(|r| Ray { tmax: (4.0 * radius) as f32 / r.dir.length(), ..*r }).collect();
                let (hits, occ) = trace_all(&w, &rays);
                let (_, occ_finite) = trace_all(&w, &finite);
                let leaks = hits.iter().filter(|h| !h.is_hit()).count()
                    + occ.iter().filter(|&&o| !o).count()
                    + occ_finite.iter().filter(|&&o| !o).count();
                if let Some(i) = hits.iter().position(|h| !h.is_hit()) {
                    println!("LEAK {shape} {placed} c={c}: {:?}", rays[i]);
                }
                total_rays += rays.len();
                total_leaks += leaks;
                lines.push(format!(
                    "{shape} {placed} centre {c:e} radius {radius:e} ({} tris): {} rays x3 queries, {leaks} leaks",
                    m.triangles.len(),
                    rays.len()
                ));
            }
        }
    }
    for l in &lines {
        report(&format!("watertight {l}"));
    }
    report(&format!(
        "watertight total: {total_rays} rays (each closest + occluded inf + occluded finite, {} modes), {total_leaks} leaks, {:.1?}",
        Mode::ALL.len(),
        start.elapsed()
    ));
    assert_eq!(total_leaks, 0, "rays escaped closed meshes");
}

// ---------------------------------------------------------------- 3b

/// Six plates (two triangles each) at distance `d` around the origin, each
/// `2d` in half-size so every axis and diagonal direction hits one.
fn plates(d: f32) -> Mesh {
    let tris: Vec<[Vec3; 3]> =
        (0..3).flat_map(|a| [d, -d].into_iter().flat_map(move |o| plate(a, o, 2.0 * d))).collect();
    soup("plates", &tris)
}

/// Exact 90-degree rotations (entries 0 and +-1 only).
fn right_angle_rotations() -> Vec<Mat3> {
    vec![
        Mat3::from_cols(Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, -1.0, 0.0)),
        Mat3::from_cols(Vec3::new(0.0, 0.0, -1.0), Vec3::new(0.0, 1.0, 0.0), Vec3::new(1.0, 0.0, 0.0)),
        Mat3::from_cols(Vec3::new(0.0, 1.0, 0.0), Vec3::new(-1.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 1.0)),
        Mat3::from_cols(Vec3::new(0.0, -1.0, 0.0), Vec3::new(0.0, 0.0, -1.0), Vec3::new(1.0, 0.0, 0.0)),
    ]
}

#[test]
fn axis_aligned_and_signed_zero_directions() {
    let start = Instant::now();
    let zeros_and_ones = [-1.0f32, -0.0, 0.0, 1.0];
    let mut base = Vec::new();
    for &x in &zeros_and_ones {
        for &y in &zeros_and_ones {
            for &z in &zeros_and_ones {
                let d = Vec3::new(x, y, z);
                if d.to_array().contains(&0.0) && d != Vec3::ZERO {
                    base.push(d);
                }
            }
        }
    }
    assert_eq!(base.len(), 48);
    let mut dirs = base.clone();
    for m in [1e-30f32, 1e-20, 1e-12, 1e-6] {
        for &b in &base {
            dirs.push(b * m);
            // Zero components replaced by tiny ones of either sign.
            let mut d = b;
            for k in 0..3 {
                if d[k] == 0.0 {
                    d[k] = if d[k].is_sign_negative() { -m } else { m };
                }
            }
            dirs.push(d);
        }
    }
    let mut checked = 0usize;
    let mut failures = Vec::new();
    // (centre, plate distance): small integers, large offsets, tiny scale.
    let setups = [
        (Vec3::ZERO, 1.0f32),
        (Vec3::new(1024.0, -512.0, 256.0), 64.0),
        (Vec3::new(100_000.0, -300_000.0, 700_000.0), 4.0),
        (Vec3::new(0.5, 0.25, -0.125), 1.0 / 1024.0),
    ];
    for (si, &(p, d)) in setups.iter().enumerate() {
        let mut placements = vec![("baked".to_string(), soup_at(&plates(d), p), Affine3A::IDENTITY)];
        for (ri, r) in right_angle_rotations().into_iter().enumerate() {
            placements.push((format!("rotated {ri}"), plates(d), Affine3A::from_mat3_translation(r, p)));
        }
        for (name, m, t) in placements {
            let w = world(scene_of(vec![m], &[(0, t)]));
            // (origin, direction, analytic t)
            let mut cases: Vec<(Vec3, Vec3, f64)> = Vec::new();
            for &dir in &dirs {
                let dd = dir.as_dvec3();
                let tmax_comp = dd.abs().max_element();
                cases.push((p, dir, d as f64 / tmax_comp));
            }
            // Origins exactly on a box face, moving along a zero component:
            // on a plate's plane (coplanar with it), and on the edge plane of
            // the plates (the root box face), where they run along an edge.
            for a in 0..3 {
                for s in [1.0f32, -1.0] {
                    for (off, _what) in [(d, "plate plane"), (2.0 * d, "box face")] {
                        let mut o = p;
                        o[a] += s * off;
                        for b in 0..3 {
                            if b == a {
                                continue;
                            }
                            for sb in [1.0f32, -1.0] {
                                for zero in [0.0f32, -0.0] {
                                    let mut dir = Vec3::splat(zero);
                                    dir[b] = sb;
                                    cases.push((o, dir, d as f64));
                                }
                            }
                        }
                    }
                }
            }
            let rays: Vec<Ray> = cases.iter().map(|&(o, dir, _)| Ray::new(o, dir, 0.0, f32::INFINITY)).collect();
            let full: Vec<Ray> =
                cases.iter().map(|&(o, dir, t)| Ray::new(o, dir, 0.0, (t * (1.0 + 1e-4)) as f32)).collect();
            let short: Vec<Ray> = cases.iter().map(|&(o, dir, t)| Ray::new(o, dir, 0.0, (t * 0.99) as f32)).collect();
            let (hits, _) = trace_all(&w, &rays);
            let (_, occ_full) = trace_all(&w, &full);
            let (_, occ_short) = trace_all(&w, &short);
            let at_hit: Vec<Ray> = rays.iter().zip(&hits).map(|(r, h)| Ray { tmax: h.t, ..*r }).collect();
            let (_, occ_at_hit) = trace_all(&w, &at_hit);
            for (i, &(o, dir, t)) in cases.iter().enumerate() {
                let h = hits[i];
                let ok_t = h.is_hit() && ((h.t as f64) - t).abs() <= 1e-4 * t;
                if !(ok_t && occ_full[i] && !occ_short[i] && occ_at_hit[i]) {
                    failures.push(format!(
                        "setup {si} {name}: o {o:?} d {dir:?} (bits {:x?}) analytic t {t:e}: hit {h:?}, occluded full {} short {} at hit {}",
                        dir.to_array().map(f32::to_bits),
                        occ_full[i],
                        occ_short[i],
                        occ_at_hit[i]
                    ));
                }
                checked += 1;
            }
        }
    }
    for f in failures.iter().take(12) {
        println!("FAIL {f}");
    }
    report(&format!(
        "axis-aligned/signed-zero: {checked} rays ({} directions incl. |d_i| 1e-30..1e-6, on-face origins; baked and 4 exact 90-degree instances; 4 setups), each closest + 3 occlusion queries, {} failures, {:.1?}",
        dirs.len(),
        failures.len(),
        start.elapsed()
    ));
    assert!(failures.is_empty(), "{} failures, first: {}", failures.len(), failures[0]);
}

/// The mesh moved by `p` (vertices baked).
fn soup_at(m: &Mesh, p: Vec3) -> Mesh {
    Mesh { positions: m.positions.iter().map(|&v| v + p).collect(), ..m.clone() }
}

// ---------------------------------------------------------------- 3c

/// Special values for ray components.
const SPECIALS: [f32; 14] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::MAX,
    -f32::MAX,
    0.0,
    -0.0,
    f32::MIN_POSITIVE,
    1e-45,
    1.0,
    -1.0,
    1e30,
    -1e30,
    0.5,
];

/// A small instanced scene (TLAS path) and a lone sphere (no-TLAS path).
fn small_scenes() -> Vec<(&'static str, World)> {
    let sphere = closed_sphere(DVec3::ZERO, 1.0, 32, 16);
    let cube = closed_box(DVec3::ZERO, DVec3::splat(0.5), 3);
    let mut rng = Rng::new(0xC0);
    let instances: Vec<(u32, Affine3A)> = (0..12)
        .map(|i| {
            let t = Affine3A::from_scale_rotation_translation(
                Vec3::splat(rng.range(0.3, 2.0)),
                rng.rotation(),
                Vec3::new(rng.range(-5.0, 5.0), rng.range(-5.0, 5.0), rng.range(-5.0, 5.0)),
            );
            (i % 2, t)
        })
        .collect();
    vec![
        ("instanced", world(scene_of(vec![sphere.clone(), cube], &instances))),
        ("lone sphere", world(single_mesh_scene(sphere))),
    ]
}

#[test]
fn nan_and_inf_rays_are_defined_misses() {
    let report_line = within(120, "NaN/Inf rays", || {
        let start = Instant::now();
        let scenes = small_scenes();
        let mut rng = Rng::new(0xC3);
        let mut rays = Vec::new();
        let good = |rng: &mut Rng| {
            Ray::new(
                Vec3::new(rng.range(-8.0, 8.0), rng.range(-8.0, 8.0), rng.range(-8.0, 8.0)),
                rng.unit(),
                0.0,
                f32::INFINITY,
            )
        };
        // One special value in each of the 8 slots of an otherwise good ray.
        for slot in 0..8 {
            for &s in &SPECIALS {
                for _ in 0..20 {
                    let mut r = good(&mut rng);
                    match slot {
                        0..=2 => r.origin[slot] = s,
                        3..=5 => r.dir[slot - 3] = s,
                        6 => r.tmin = s,
                        _ => r.tmax = s,
                    }
                    rays.push(r);
                }
            }
        }
        // Random combinations of specials everywhere.
        for _ in 0..20_000 {
            let mut r = good(&mut rng);
            for k in 0..3 {
                if rng.below(3) == 0 {
                    r.origin[k] = rng.pick(&SPECIALS);
                }
                if rng.below(3) == 0 {
                    r.dir[k] = rng.pick(&SPECIALS);
                }
            }
            if rng.coin() {
                r.tmin = rng.pick(&[f32::NEG_INFINITY, -0.0, 0.0, f32::NAN, 1.0, f32::INFINITY, -1.0]);
            }
            if rng.coin() {
                r.tmax = rng.pick(&[f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 0.0, -0.0, f32::MAX, 1e30, 10.0]);
            }
            rays.push(r);
        }
        let mut invalid = 0;
        let mut valid_checked = 0;
        let mut extreme = 0;
        let mut max_invalid_cost = 0;
        for (name, w) in &scenes {
            let oracle = Oracle::new(w);
            let (hits, occ) = trace_all(w, &rays);
            let expected: Vec<Hit> = rays.par_iter().map(|r| oracle.closest(r)).collect();
            let expected_occ: Vec<bool> = rays.par_iter().map(|r| oracle.occluded(r)).collect();
            for (i, r) in rays.iter().enumerate() {
                if !r.is_valid() {
                    invalid += 1;
                    assert!(same_hit(&hits[i], &Hit::MISS), "{name}: invalid ray {r:?} hit {:?}", hits[i]);
                    assert!(!occ[i], "{name}: invalid ray {r:?} occluded");
                    let (h, cost) = single::closest(&w.accel, r);
                    let (o, ocost) = single::occluded(&w.accel, r);
                    assert!(!h.is_hit() && !o);
                    max_invalid_cost = max_invalid_cost.max(cost.nodes).max(ocost.nodes);
                    assert!(
                        cost.nodes <= 2 && ocost.nodes <= 2,
                        "{name}: invalid ray {r:?} visited {cost:?} {ocost:?}"
                    );
                } else {
                    valid_checked += 1;
                    // Beyond ~1e30 (or below ~1e-30) the triangle test's products
                    // overflow or underflow and its t loses all accuracy, so its
                    // answer and the BVH's culling need not agree; defined,
                    // deterministic and within [tmin, tmax] is all that is asked.
                    let sane = |v: Vec3| v.abs().max_element() <= 1e30 && v.abs().max_element() >= 1e-30;
                    if !(sane(r.origin) || r.origin == Vec3::ZERO) || !sane(r.dir) {
                        extreme += 1;
                        if hits[i].is_hit() {
                            assert!(
                                hits[i].t >= r.tmin && hits[i].t <= r.tmax,
                                "{name}: hit outside [tmin, tmax]: {r:?}"
                            );
                        }
                        continue;
                    }
                    assert!(
                        same_hit(&hits[i], &expected[i]),
                        "{name}: {r:?} got {:?} oracle {:?}",
                        hits[i],
                        expected[i]
                    );
                    assert_eq!(occ[i], expected_occ[i], "{name}: {r:?} occlusion vs oracle");
                    if hits[i].is_hit() {
                        assert!(hits[i].t >= r.tmin && hits[i].t <= r.tmax, "{name}: hit outside [tmin, tmax]: {r:?}");
                    }
                }
            }
            // tmin = -0 and +0 are the same interval.
            let neg: Vec<Ray> = rays.iter().filter(|r| r.tmin == 0.0).map(|r| Ray { tmin: -0.0, ..*r }).collect();
            let pos: Vec<Ray> = neg.iter().map(|r| Ray { tmin: 0.0, ..*r }).collect();
            let (hn, on) = trace_all(w, &neg);
            let (hp, op) = trace_all(w, &pos);
            for i in 0..neg.len() {
                assert!(same_hit(&hn[i], &hp[i]) && on[i] == op[i], "{name}: tmin -0 vs +0 differ on {:?}", pos[i]);
            }
        }
        // Extreme rays are told apart by their inputs alone (not by the
        // answer), so no regression moves rays there; the floor keeps the
        // comparison meaningful (measured: 17546).
        assert!(valid_checked - extreme >= 15_000, "only {} valid rays compared", valid_checked - extreme);
        format!(
            "NaN/Inf: {} rays x {} scenes, {invalid} invalid (all defined misses, max {max_invalid_cost} node visits), {} valid rays equal to the brute force, {extreme} valid rays with components beyond 1e+-30 (defined, within [tmin, tmax]), {:.1?}",
            rays.len(),
            scenes.len(),
            valid_checked - extreme,
            start.elapsed()
        )
    });
    report(&report_line);
}

// ---------------------------------------------------------------- 3d

fn random_bits_vec(rng: &mut Rng, finite: bool) -> Vec3 {
    let mut c = || loop {
        let f = f32::from_bits(rng.next_u32());
        if !finite || f.is_finite() {
            return f;
        }
    };
    Vec3::new(c(), c(), c())
}

/// Degenerate and garbage geometry: the builders finish quickly with
/// bounded depth and memory, the invariants hold, every traversal equals
/// the brute force, and no degenerate triangle is ever hit.
/// Share of the garbage rays that may disagree with the brute force because
/// one of the two answers has an over/underflowed t. Measured: 12 of 26400
/// (0.045%), all on random-bit and huge coordinates; twice that is the cap,
/// so a traversal bug that disagrees on a few rays per thousand fails.
const GARBAGE_INACCURATE_CAP: f64 = 1e-3;

#[test]
fn garbage_geometry_builds_bounded_and_degenerates_never_hit() {
    let line = within(240, "garbage geometry", || {
        let start = Instant::now();
        let mut rng = Rng::new(0xD0);
        let mut cases: Vec<(&str, Vec<[Vec3; 3]>)> = Vec::new();
        cases.push((
            "random bit patterns",
            (0..20_000).map(|_| [0; 3].map(|_| random_bits_vec(&mut rng, false))).collect(),
        ));
        cases.push((
            "finite random bit patterns",
            (0..20_000).map(|_| [0; 3].map(|_| random_bits_vec(&mut rng, true))).collect(),
        ));
        cases.push((
            "huge coordinates",
            (0..5_000)
                .map(|_| {
                    [0; 3].map(|_| {
                        (rng.unit64() * rng.log_uniform(1e36, 3.4e38))
                            .as_vec3()
                            .clamp(Vec3::splat(-f32::MAX), Vec3::splat(f32::MAX))
                    })
                })
                .collect(),
        ));
        cases.push((
            "collinear",
            (0..10_000)
                .map(|i| {
                    let a = rng.unit() * 10.0;
                    let d = if i % 2 == 0 { Vec3::ONE } else { rng.unit() };
                    let (s, t) = (rng.range(-3.0, 3.0), if i % 2 == 0 { 2.0 } else { rng.range(-3.0, 3.0) });
                    if i % 2 == 0 {
                        let a = a.round();
                        [a, a + d, a + d * t]
                    } else {
                        [a, a + d * s, a + d * t]
                    }
                })
                .collect(),
        ));
        cases.push((
            "zero area (repeated vertex)",
            (0..10_000)
                .map(|_| {
                    let (a, b) = (rng.unit(), rng.unit());
                    match rng.below(3) {
                        0 => [a, a, b],
                        1 => [a, b, a],
                        _ => [b, a, a],
                    }
                })
                .collect(),
        ));
        let one = [Vec3::new(-1.0, -1.0, 0.5), Vec3::new(1.0, -1.0, 0.5), Vec3::new(0.0, 1.0, 0.5)];
        cases.push(("100k copies of one triangle", vec![one; 100_000]));
        cases.push(("all vertices equal", vec![[Vec3::new(1.0, 2.0, 3.0); 3]; 10_000]));
        cases.push((
            "exponentially spaced",
            (0..4_000)
                .map(|i| {
                    let x = 2f32.powi((i % 200) - 100);
                    let s = x * 0.25;
                    [Vec3::new(x, 0.0, 0.0), Vec3::new(x + s, s, 0.0), Vec3::new(x, s, s)]
                })
                .collect(),
        ));
        cases.push((
            "mixed degenerate and valid",
            (0..20_000)
                .map(|i| {
                    let a = rng.unit() * 5.0;
                    match i % 4 {
                        0 => [a, a, a],
                        1 => [a, a + Vec3::X, a + 2.0 * Vec3::X],
                        2 => [a, a + Vec3::new(f32::NAN, 0.0, 0.0), a + Vec3::Y],
                        _ => [a, a + rng.unit() * 0.3, a + rng.unit() * 0.3],
                    }
                })
                .collect(),
        ));
        let settings = BuildSettings::default();
        let mut lines = Vec::new();
        let mut total_rays = 0;
        let mut inaccurate = 0;
        for (name, tris) in cases {
            let t0 = Instant::now();
            let w = world(single_mesh_scene(soup(name, &tris)));
            let build = t0.elapsed();
            assert!(build < Duration::from_secs(20), "{name}: build took {build:?}");
            let (nodes, depth) = check_accel(name, &w, &settings);
            let valid = tris.iter().filter(|t| !is_degenerate(t[0], t[1], t[2])).count();
            let blas = &w.accel.blases[0];
            // 200 bytes per valid triangle, plus what refits need: 12 of
            // vertex indices per triangle, 32 of slot sources per wide node
            // (18 per triangle is ample), and the 16 a BLAS keeps of each
            // left-out degenerate triangle (a refit must refuse to leave out
            // one that becomes hittable).
            let degenerate = tris.len() - valid;
            assert!(
                blas.memory_bytes() <= 230 * valid.max(1) + 16 * degenerate,
                "{name}: {} bytes for {valid} triangles and {degenerate} degenerate ones",
                blas.memory_bytes()
            );
            // Rays: at (finite) triangle points, and random.
            let oracle = Oracle::new(&w);
            let n = (4e7 / tris.len() as f64).clamp(100.0, 4_000.0) as usize;
            let b = w.accel.bounds();
            let rays: Vec<Ray> = (0..n)
                .map(|_| {
                    // The box grown by a tenth of its largest side on every
                    // axis: a flat scene (all of one plane) gets origins off
                    // its plane too, not only rays running inside it.
                    let o = if b.is_empty() || !b.diagonal().is_finite() {
                        rng.unit() * 20.0
                    } else {
                        let pad = Vec3::splat(b.diagonal().max_element() * 0.1);
                        rng.in_box(&Aabb { min: b.min - pad, max: b.max + pad })
                    };
                    let target = oracle.surface_point(&mut rng).filter(|p| p.is_finite());
                    let d = target.map_or(rng.unit(), |p| p - o);
                    Ray::new(o, if d.is_finite() && d != Vec3::ZERO { d } else { rng.unit() }, 0.0, f32::INFINITY)
                })
                .collect();
            let (hits, occ) = trace_all(&w, &rays);
            let expected: Vec<Hit> = rays.par_iter().map(|r| oracle.closest(r)).collect();
            let (mut hit_count, mut case_inaccurate) = (0, 0);
            // With coordinates near f32::MAX or tiny products, the triangle
            // test's t can overflow or underflow (and be wrong by far more than
            // any bound); the BVH may then cull differently from the brute
            // force. Such disagreements are counted, not failed, when one of
            // the two hits has an inaccurate t (checked in f64).
            let accurate = |h: &Hit, r: &Ray| {
                !h.is_hit()
                    || plane_hit64(r.origin.as_dvec3(), r.dir.as_dvec3(), &tris[h.primitive as usize])
                        .is_some_and(|(t, _, _)| (h.t as f64 - t).abs() <= 1e-3 * t.abs() + 1e-30)
            };
            for i in 0..rays.len() {
                if !same_hit(&hits[i], &expected[i])
                    && (!accurate(&hits[i], &rays[i]) || !accurate(&expected[i], &rays[i]))
                {
                    case_inaccurate += 1;
                    continue;
                }
                assert!(
                    same_hit(&hits[i], &expected[i]),
                    "{name}: {:?} got {:?} oracle {:?}",
                    rays[i],
                    hits[i],
                    expected[i]
                );
                assert_eq!(occ[i], expected[i].is_hit(), "{name}: occlusion of {:?}", rays[i]);
                if hits[i].is_hit() {
                    hit_count += 1;
                    let [a, b, c] = tris[hits[i].primitive as usize];
                    assert!(!is_degenerate(a, b, c), "{name}: degenerate triangle {} hit", hits[i].primitive);
                }
            }
            if name.starts_with("100k") {
                // Every copy ties: the smallest primitive wins in every mode
                // (on enough hits that this says something).
                assert!(hit_count * 4 >= rays.len(), "{name}: only {hit_count} of {} rays hit", rays.len());
                assert!(hits.iter().filter(|h| h.is_hit()).all(|h| h.primitive == 0), "{name}: tie-break");
            }
            // Only coordinates near the ends of the f32 range can make a
            // triangle's t overflow or underflow: elsewhere every ray must
            // equal the brute force.
            let extreme = name.contains("bit patterns") || name.contains("huge");
            assert!(
                extreme || case_inaccurate == 0,
                "{name}: {case_inaccurate} rays disagree with the brute force with an inaccurate t, on ordinary coordinates"
            );
            inaccurate += case_inaccurate;
            total_rays += rays.len();
            lines.push(format!(
                "{name}: {} tris ({valid} non-degenerate), build {build:.1?}, {nodes} nodes, depth {depth}, {} bytes, {} rays ({hit_count} hits) = brute force, {case_inaccurate} with an inaccurate t",
                tris.len(),
                blas.memory_bytes(),
                rays.len()
            ));
        }
        // Garbage instance transforms around a valid mesh.
        let m = closed_sphere(DVec3::ZERO, 1.0, 16, 8);
        let mut instances = Vec::new();
        for _ in 0..300 {
            let mut cols = [Vec3::ZERO; 4];
            for c in &mut cols {
                *c =
                    if rng.below(3) == 0 { random_bits_vec(&mut rng, false) } else { rng.unit() * rng.range(0.0, 3.0) };
            }
            instances.push((0, Affine3A::from_cols(cols[0].into(), cols[1].into(), cols[2].into(), cols[3].into())));
        }
        let w = world(scene_of(vec![m], &instances));
        let (nodes, depth) = check_accel("garbage transforms", &w, &settings);
        let oracle = Oracle::new(&w);
        let rays: Vec<Ray> = (0..3000).map(|_| Ray::new(rng.unit() * 4.0, rng.unit(), 0.0, f32::INFINITY)).collect();
        let (hits, _) = trace_all(&w, &rays);
        for (r, h) in rays.iter().zip(&hits) {
            assert!(same_hit(h, &oracle.closest(r)), "garbage transforms: {r:?}");
        }
        lines.push(format!(
            "garbage transforms: 300 instances ({} traced), TLAS {} nodes, BLAS nodes {nodes}, depth {depth}, 3000 rays = brute force",
            w.accel.tlas.instance_ids.len(),
            w.accel.tlas.nodes.len()
        ));
        for l in &lines {
            report(&format!("garbage {l}"));
        }
        let line = format!(
            "garbage total: {total_rays} rays, all equal to the brute force except {inaccurate} whose triangle t over/underflowed (f32 t off the f64 one by > 1e-3; cap {GARBAGE_INACCURATE_CAP:e} of the rays), {:.1?}",
            start.elapsed()
        );
        (line, inaccurate, total_rays)
    });
    let (line, inaccurate, total_rays) = line;
    report(&line);
    assert!(total_rays >= 25_000, "only {total_rays} rays compared");
    assert!(
        inaccurate as f64 <= GARBAGE_INACCURATE_CAP * total_rays as f64,
        "{inaccurate} of {total_rays} rays excused as inaccurate: more than the cap {GARBAGE_INACCURATE_CAP:e}"
    );
}

/// Invariants (bounds, each triangle once, SAH, depth, determinism) on
/// random inputs of several distributions and sizes, with several builder
/// settings.
#[test]
fn bvh_invariants_on_random_inputs() {
    let start = Instant::now();
    let mut rng = Rng::new(0x1A);
    let mut count = 0;
    for (si, settings) in [
        BuildSettings::default(),
        BuildSettings::fast(),
        BuildSettings::quality(),
        BuildSettings { max_leaf_size: 1, ..BuildSettings::default() },
        BuildSettings { max_leaf_size: 64, bins: 3, ..BuildSettings::default() },
        BuildSettings::default().with_builder(Builder::Binned),
        BuildSettings::default().with_builder(Builder::Sbvh),
        BuildSettings { max_leaf_size: 1, split_alpha: 0.0, ..BuildSettings::default().with_builder(Builder::Sbvh) },
        BuildSettings { bins: 8, split_alpha: 0.0, ..BuildSettings::default().with_builder(Builder::Sbvh) },
    ]
    .into_iter()
    .enumerate()
    {
        for n in [0usize, 1, 2, 3, 15, 16, 17, 100, 1000, 9000, 30_000] {
            let kind = rng.below(4);
            let tris: Vec<[Vec3; 3]> = (0..n)
                .map(|_| {
                    let c = match kind {
                        0 => rng.unit() * 100.0 * rng.f32(),
                        1 => Vec3::new(rng.range(0.0, 1000.0), 0.0, rng.range(0.0, 1000.0)),
                        2 => (rng.unit64() * rng.log_uniform(1e-6, 1e6)).as_vec3(),
                        _ => Vec3::splat(rng.below(4) as f32),
                    };
                    let s = rng.log_uniform(1e-4, 10.0) as f32;
                    [c, c + rng.unit() * s, c + rng.unit() * s]
                })
                .collect();
            let scene = single_mesh_scene(soup("random", &tris));
            let w = World::new(scene.clone(), &settings);
            check_accel(&format!("settings {si}, {n} tris, kind {kind}"), &w, &settings);
            if n >= 9000 {
                check_deterministic(&format!("settings {si}, {n} tris"), &scene, &settings);
            }
            count += 1;
        }
    }
    // Instanced: TLAS over many instances.
    let m = closed_box(DVec3::ZERO, DVec3::ONE, 2);
    let instances: Vec<(u32, Affine3A)> = (0..20_000)
        .map(|_| (0, Affine3A::from_rotation_translation(rng.rotation(), rng.unit() * rng.range(0.0, 1000.0))))
        .collect();
    let scene = scene_of(vec![m], &instances);
    let w = world(scene.clone());
    check_accel("20k instances", &w, &BuildSettings::default());
    check_deterministic("20k instances", &scene, &BuildSettings::default());
    report(&format!(
        "invariants random inputs: {count} trees (9 settings x 11 sizes), TLAS of 20k instances, deterministic, {:.1?}",
        start.elapsed()
    ));
}

/// Refitted BLASes (binned and SBVH, whose split references get their
/// whole triangle's box) of random soups whose vertices move frame after
/// frame (jitter, large throws, a mirrored copy, some triangles collapsing
/// to a point), on instances that move too: after each update the tree
/// invariants hold (every box bounds its triangles, `check_accel`) and
/// every mode gives the brute force's answers.
#[test]
fn refitted_blases_keep_the_invariants_and_trace_like_the_brute_force() {
    let start = Instant::now();
    let mut rng = Rng::new(0x12D);
    let (mut refits, mut rebuilds) = (0, 0);
    for settings in [
        BuildSettings::default(),
        BuildSettings { max_leaf_size: 1, ..BuildSettings::default() },
        BuildSettings::default().with_builder(Builder::Sbvh),
        BuildSettings { max_leaf_size: 1, split_alpha: 0.0, ..BuildSettings::default().with_builder(Builder::Sbvh) },
    ] {
        for n in [1usize, 17, 300, 3000] {
            let tris: Vec<[Vec3; 3]> = (0..n)
                .map(|_| {
                    let c = rng.unit() * 20.0 * rng.f32();
                    let s = rng.log_uniform(1e-3, 3.0) as f32;
                    [c, c + rng.unit() * s, c + rng.unit() * s]
                })
                .collect();
            let mesh = soup("moving", &tris);
            let placed: Vec<(u32, Affine3A)> =
                (0..4).map(|_| (0, Affine3A::from_rotation_translation(rng.rotation(), rng.unit() * 30.0))).collect();
            let mut w = World::new(scene_of(vec![mesh], &placed), &settings);
            for frame in 0..4 {
                let what = format!("{} leaf {} {n} tris frame {frame}", settings.builder, settings.max_leaf_size);
                let positions = &mut w.scene.meshes[0].positions;
                match frame {
                    0 => positions.iter_mut().for_each(|p| *p += rng.unit() * 0.05),
                    1 => positions.iter_mut().for_each(|p| *p += rng.unit() * rng.range(0.0, 15.0)),
                    2 => positions.iter_mut().for_each(|p| p.x = -p.x),
                    _ => {
                        // A tenth of the triangles collapse: the refit is refused, the BLAS rebuilt.
                        for t in (0..n).step_by(10) {
                            positions[3 * t + 1] = positions[3 * t];
                        }
                    }
                }
                for inst in w.scene.instances.iter_mut().skip(frame % 2) {
                    inst.transform = Affine3A::from_translation(rng.unit()) * inst.transform;
                }
                let u = w.follow_scene(&[0]);
                refits += u.blas_refits;
                rebuilds += u.blas_rebuilds;
                // Refitted, rebuilt (a refit refused, or due), or both.
                assert!(
                    u.blas_refits + u.blas_rebuilds >= 1 && u.blas_refits.max(u.blas_rebuilds) == 1,
                    "{what}: {u:?}"
                );
                if frame == 3 {
                    assert_eq!(
                        (u.blas_refits, u.blas_rebuilds),
                        (0, 1),
                        "{what}: collapsed triangles cannot be refitted"
                    );
                }
                check_accel(&what, &w, &settings);
                let oracle = Oracle::new(&w);
                let rays: Vec<Ray> = (0..300)
                    .filter_map(|_| {
                        let p = oracle.surface_point(&mut rng)?;
                        let o = p + rng.unit() * rng.range(0.5, 40.0);
                        Some(Ray::new(o, p - o, 0.0, f32::INFINITY))
                    })
                    .collect();
                let (hits, occ) = trace_all(&w, &rays);
                for (i, r) in rays.iter().enumerate() {
                    assert!(same_hit(&hits[i], &oracle.closest(r)), "{what}: {r:?} {:?}", hits[i]);
                    assert_eq!(occ[i], oracle.occluded(r), "{what}: occlusion {r:?}");
                }
            }
        }
    }
    assert!(refits >= 32 && rebuilds >= 16, "refits {refits}, rebuilds {rebuilds}");
    report(&format!(
        "refitted BLASes: 16 moving soups x 4 frames (binned and SBVH), {refits} refits, {rebuilds} rebuilds, {:.1?}",
        start.elapsed()
    ));
}

// ---------------------------------------------------------------- 3e

/// The spawn rule of the renderer: shade::surface at the hit (barycentric
/// position in object space, then object_to_world), then offset_origin
/// along the geometric normal of the side the new ray leaves from.
fn spawned(world: &World, ray: &Ray, hit: &Hit, rng: &mut Rng, n: usize, old_rule: bool) -> Vec<Ray> {
    let s = surface(world, ray, hit);
    let ng = s.geometric_normal;
    if ng == Vec3::ZERO || !ng.is_finite() || !s.position.is_finite() {
        return Vec::new();
    }
    // The exact plane normal (f64, from the f32 vertices and transform): a
    // new ray must really leave on the outgoing side, or crossing the plane
    // again would be legitimate (the f32 normal of a huge sliver can be off).
    let inst = &world.accel.instances[hit.instance as usize];
    let v = world.scene.meshes[inst.blas as usize].triangle(hit.primitive as usize).map(|p| p.as_dvec3());
    let m = inst.object_to_world.matrix3.as_dmat3();
    let exact = (m.inverse().transpose() * (v[1] - v[0]).cross(v[2] - v[0])).normalize();
    let mut out = Vec::new();
    for side in [1.0f32, -1.0] {
        let n_out = ng * side;
        let exact_out = exact * exact.dot(n_out.as_dvec3()).signum();
        let origin = if old_rule { offset_origin(s.position, n_out) } else { spawn_origin(&s, n_out) };
        for k in 0..n {
            let mut d = rng.unit();
            if d.dot(n_out) < 0.0 {
                d = -d;
            }
            if k == 0 {
                // Grazing: nearly tangent.
                d = (d - n_out * d.dot(n_out)).normalize_or_zero() + n_out * 1e-3;
            }
            if k == 1 {
                d = n_out;
            }
            if d.dot(n_out) > 0.0 && d.as_dvec3().dot(exact_out) > 0.0 && d.is_finite() {
                out.push(Ray::new(origin, d, 0.0, f32::INFINITY));
            }
        }
    }
    out
}

/// Rays spawned from hits never hit the triangle they left, for triangles
/// with coordinates log-uniform in 1e-8..1e8 and for instances under random
/// transforms (scale 1e-4..1e4, translation up to 1e8, rotation).
#[test]
fn spawned_rays_never_hit_their_own_triangle() {
    let start = Instant::now();
    let mut rng = Rng::new(0xE0);
    let lu = |rng: &mut Rng| rng.sign() * rng.log_uniform(1e-8, 1e8);
    // Scene 1: triangles with independent log-uniform coordinates, and
    // compact triangles at log-uniform positions.
    let mut tris = Vec::new();
    for i in 0..3000 {
        if i % 2 == 0 {
            tris.push([0; 3].map(|_| DVec3::new(lu(&mut rng), lu(&mut rng), lu(&mut rng)).as_vec3()));
        } else {
            let c = DVec3::new(lu(&mut rng), lu(&mut rng), lu(&mut rng));
            let s = c.abs().max_element() * rng.log_uniform(1e-4, 1.0) + 1e-8;
            tris.push([0; 3].map(|_| (c + rng.unit64() * s).as_vec3()));
        }
    }
    let scene1 = single_mesh_scene(soup("log-uniform", &tris));
    // Scene 2: instances of small random meshes under random transforms.
    let meshes: Vec<Mesh> = (0..4)
        .map(|_| {
            let t: Vec<[Vec3; 3]> = (0..40)
                .map(|_| [0; 3].map(|_| Vec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0))))
                .collect();
            soup("random", &t)
        })
        .collect();
    let instances: Vec<(u32, Affine3A)> = (0..400)
        .map(|i| {
            let scale = if i % 3 == 0 {
                Vec3::splat(rng.log_uniform(1e-4, 1e4) as f32)
            } else {
                Vec3::new(
                    rng.log_uniform(1e-4, 1e4) as f32,
                    rng.log_uniform(1e-4, 1e4) as f32,
                    rng.log_uniform(1e-4, 1e4) as f32,
                )
            };
            let tr = DVec3::new(rng.sign(), rng.sign(), rng.sign()) * rng.log_uniform(1e-3, 1e8);
            (i % 4, Affine3A::from_scale_rotation_translation(scale, rng.rotation(), tr.as_vec3()))
        })
        .collect();
    let scene2 = scene_of(meshes, &instances);
    let mut lines = Vec::new();
    let mut total_spawned = 0usize;
    let mut total_self = 0usize;
    let mut total_sliver = 0usize;
    // Caps on the two buckets that depend on the traced answer (measured:
    // 1964 of 11960 and 197 of 10004 hits ill-conditioned; 14 and 0 sliver
    // false hits in ~79000 spawned rays): 1.3-1.5x the measured share, so a
    // triangle test whose t or weights go wrong on a few percent more hits,
    // or an offset that leaves more slivers re-hit, fails.
    // (name, scene, ill-conditioned share of hits, sliver false hits share of spawned rays)
    for (name, scene, ill_cap, sliver_cap) in
        [("log-uniform triangles", scene1, 0.22, 5e-4), ("random instance transforms", scene2, 0.03, 1e-4)]
    {
        let w = world(scene);
        let oracle = Oracle::new(&w);
        // Incoming rays aimed at triangle points from log-uniform distances.
        let mut incoming = Vec::new();
        for _ in 0..12_000 {
            let Some(p) = oracle.surface_point(&mut rng) else { break };
            let dist = p.abs().max_element().max(1e-6) * rng.log_uniform(1e-4, 10.0) as f32;
            let o = p + rng.unit() * dist;
            if o.is_finite() && (p - o) != Vec3::ZERO {
                incoming.push(Ray::new(o, (p - o).normalize_or(Vec3::X), 0.0, f32::INFINITY));
            }
        }
        let (hits, _) = trace_all(&w, &incoming);
        let mut spawned_rays = Vec::new();
        let mut sources = Vec::new();
        let mut old_rays = Vec::new();
        let mut old_sources = Vec::new();
        let mut ill = 0;
        for (r, h) in incoming.iter().zip(&hits) {
            if h.is_hit() {
                // A hit whose f32 t is off the exact plane crossing (f64) has no
                // meaningful position: a sliver thinner than eps x distance /
                // sin(angle), where the triangle test's weights are noise. It
                // is counted, not spawned from.
                let inst = &w.accel.instances[h.instance as usize];
                let tri = w.scene.meshes[inst.blas as usize].triangle(h.primitive as usize);
                let orr = inst.to_object(r);
                let exact = plane_hit64(orr.origin.as_dvec3(), orr.dir.as_dvec3(), &tri).map(|(t, _, _)| t);
                if !exact.is_some_and(|t| (h.t as f64 - t).abs() <= 1e-4 * t.abs()) {
                    ill += 1;
                    continue;
                }
                let mut r2 = rng.clone();
                for s in spawned(&w, r, h, &mut rng, 4, false) {
                    spawned_rays.push(s);
                    sources.push(*h);
                }
                // The same directions from Wächter & Binder's fixed offset, for comparison.
                for s in spawned(&w, r, h, &mut r2, 4, true) {
                    old_rays.push(s);
                    old_sources.push(*h);
                }
            }
        }
        // Strict: the spawned ray against its source triangle alone (the
        // same object-space ray and triangle test the traversal uses).
        // (re-hits with the origin on the wrong side of the exact plane: the
        // offset failed; re-hits from the right side: the triangle test's own
        // false hit on an ill-conditioned sliver)
        let rehits = |rays: &[Ray], sources: &[Hit], examples: &mut Vec<String>| {
            let (mut wrong_side, mut false_hit) = (0, 0);
            for (s, h) in rays.iter().zip(sources) {
                let inst = &w.accel.instances[h.instance as usize];
                let tri = w.scene.meshes[inst.blas as usize].triangle(h.primitive as usize);
                let os = inst.to_object(s);
                if let Some(x) = intersect(&RayPre::new(&os), tri[0], tri[1], tri[2], f32::INFINITY) {
                    let crossing = plane_hit64(os.origin.as_dvec3(), os.dir.as_dvec3(), &tri).map(|(t, _, _)| t);
                    if crossing.is_some_and(|t| t >= 0.0) {
                        wrong_side += 1;
                        if examples.len() < 5 {
                            examples
                                .push(format!("{s:?} from {h:?} re-hit at t {} (plane crossing {crossing:?})", x.t));
                        }
                    } else {
                        false_hit += 1;
                    }
                }
            }
            (wrong_side, false_hit)
        };
        let mut examples = Vec::new();
        let (self_hits, sliver_false_hits) = rehits(&spawned_rays, &sources, &mut examples);
        let (old_self_hits, old_false) = rehits(&old_rays, &old_sources, &mut Vec::new());
        total_sliver += sliver_false_hits;
        // And through the traversal in every mode.
        let (again, _) = trace_all(&w, &spawned_rays);
        let via_traversal = again
            .iter()
            .zip(&sources)
            .filter(|(a, h)| a.is_hit() && a.instance == h.instance && a.primitive == h.primitive)
            .count();
        assert!(via_traversal <= self_hits + sliver_false_hits, "{name}: traversal re-hits beyond the direct test");
        for e in &examples {
            println!("SELF-HIT {name}: {e}");
        }
        let hit_count = hits.iter().filter(|h| h.is_hit()).count();
        assert!(
            hit_count >= 9_000 && spawned_rays.len() >= 60_000,
            "{name}: {hit_count} hits, {} spawned rays",
            spawned_rays.len()
        );
        assert!(
            ill as f64 <= ill_cap * hit_count as f64,
            "{name}: {ill} of {hit_count} hits ill-conditioned (cap {ill_cap})"
        );
        assert!(
            sliver_false_hits as f64 <= sliver_cap * spawned_rays.len() as f64,
            "{name}: {sliver_false_hits} of {} spawned rays re-hit a sliver (cap {sliver_cap})",
            spawned_rays.len()
        );
        total_spawned += spawned_rays.len();
        total_self += self_hits;
        lines.push(format!(
            "{name}: {} incoming rays, {} hits ({ill} ill-conditioned, t off the f64 plane crossing by > 1e-4, skipped), {} spawned rays (both sides, incl. grazing and normal), {self_hits} re-hit their triangle from the wrong side of it (offset failure), {sliver_false_hits} from the right side (the triangle test's false hit on a sliver thinner than eps x distance), {via_traversal} re-hits through the traversal; with offset_origin (256 ulps / 1/65536) instead: {old_self_hits} offset failures (+{old_false} sliver false hits) of {}",
            incoming.len(),
            hits.iter().filter(|h| h.is_hit()).count(),
            spawned_rays.len(),
            old_rays.len()
        ));
    }
    for l in &lines {
        report(&format!("re-intersection {l}"));
    }
    report(&format!(
        "re-intersection total: {total_spawned} spawned rays, {total_self} offset failures, {total_sliver} triangle-test false hits on slivers, {:.1?}",
        start.elapsed()
    ));
    assert_eq!(total_self, 0, "spawned rays hit their own triangle");
}

// ---------------------------------------------------------------- 3f

/// Plane (an 8x8 grid), a sphere resting on it, a box standing on it, in
/// local units; object ids 0, 1, 2.
fn contact_meshes() -> Vec<Mesh> {
    let mut plane = Vec::new();
    for i in 0..8 {
        for j in 0..8 {
            let (x0, z0) = (-20.0 + 5.0 * i as f32, -20.0 + 5.0 * j as f32);
            let (a, b, c, d) = (
                Vec3::new(x0, 0.0, z0),
                Vec3::new(x0 + 5.0, 0.0, z0),
                Vec3::new(x0, 0.0, z0 + 5.0),
                Vec3::new(x0 + 5.0, 0.0, z0 + 5.0),
            );
            plane.push([a, c, b]);
            plane.push([b, c, d]);
        }
    }
    vec![
        soup("plane", &plane),
        closed_sphere(DVec3::new(0.0, 1.0, 0.0), 1.0, 32, 16),
        closed_box(DVec3::new(2.5, 1.0, 0.0), DVec3::ONE, 4),
    ]
}

/// f64 reference: the closest triangle of `tris` along (o, d) within
/// (tmin, inf), skipping `skip`.
fn closest64(tris: &[(usize, [Vec3; 3])], o: DVec3, d: DVec3, tmin: f64, skip: Option<usize>) -> Option<(f64, usize)> {
    let mut best: Option<(f64, usize)> = None;
    for (i, (_, v)) in tris.iter().enumerate() {
        if Some(i) == skip {
            continue;
        }
        if let Some((t, _)) = tri_hit64(o, d, v, tmin, best.map_or(f64::INFINITY, |b| b.0)) {
            best = Some((t, i));
        }
    }
    best
}

#[test]
fn shadows_have_no_acne_and_do_not_leak() {
    let start = Instant::now();
    let (width, height) = (32u32, 24u32);
    let mut configs = Vec::new();
    for offset in [0.0f64, 1e3, 1e5, 1e7] {
        for scale in [1e-4f64, 1e-2, 1.0, 1e2, 1e4] {
            // Keep features resolvable: an ulp of the offset at most 2^-12 of the scale.
            let ulp = if offset == 0.0 { 0.0 } else { offset * f64::from(f32::EPSILON) };
            if ulp <= scale * 2f64.powi(-12) {
                configs.push((offset, scale));
            }
        }
    }
    let mut lines = Vec::new();
    let (mut acne_total, mut leak_total, mut compared_total, mut ambiguous_total, mut shift_total) = (0, 0, 0, 0, 0);
    let mut skipped_total = 0;
    let (mut worst_leak, mut worst_offset) = (0, 0f64);
    let tilt = glam::DQuat::from_euler(glam::EulerRot::XYZ, 0.3, 0.7, -0.2);
    for &(offset, scale) in &configs {
        let off = DVec3::new(offset, 0.5 * offset, -0.7 * offset);
        for (tilted, q) in [(false, glam::DQuat::IDENTITY), (true, tilt)] {
            let to_world = |p: Vec3| (off + (q * p.as_dvec3()) * scale).as_vec3();
            for placed in ["baked", "instanced"] {
                let local = contact_meshes();
                let scene = if placed == "baked" {
                    let meshes: Vec<Mesh> = local
                        .iter()
                        .map(|m| Mesh { positions: m.positions.iter().map(|&p| to_world(p)).collect(), ..m.clone() })
                        .collect();
                    scene_of(meshes, &[(0, Affine3A::IDENTITY), (1, Affine3A::IDENTITY), (2, Affine3A::IDENTITY)])
                } else {
                    let t = Affine3A::from_scale_rotation_translation(
                        Vec3::splat(scale as f32),
                        q.as_quat(),
                        off.as_vec3(),
                    );
                    scene_of(local, &[(0, t), (1, t), (2, t)])
                };
                let w = world(scene);
                // f64 reference geometry: the world-space triangles as the tracer
                // sees them (baked f32 vertices, or the transformed object
                // vertices), tagged with their object.
                let tris64: Vec<(usize, [Vec3; 3])> = w
                    .scene
                    .instances
                    .iter()
                    .enumerate()
                    .flat_map(|(i, inst)| {
                        let m = &w.scene.meshes[inst.mesh as usize];
                        let t = inst.transform;
                        (0..m.triangles.len()).map(move |k| (i, m.triangle(k).map(|p| t.transform_point3(p))))
                    })
                    .collect();
                let eye = to_world(Vec3::new(3.0, 7.0, 11.0));
                let target = to_world(Vec3::new(1.0, 0.5, 0.0));
                let up = (q * DVec3::Y).as_vec3();
                let camera = Camera::look_at("test", eye, target, up, 50f32.to_radians());
                for elevation in [1.0f64, 5.0, 60.0] {
                    let (el, az) = (elevation.to_radians(), 200f64.to_radians());
                    let l64 = (q * DVec3::new(el.cos() * az.cos(), el.sin(), el.cos() * az.sin())).normalize();
                    let l = l64.as_vec3();
                    let mut primary = Vec::new();
                    for y in 0..height {
                        for x in 0..width {
                            let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                            let aspect = width as f32 / height as f32;
                            let d = camera.ray_direction(
                                2.0 * px / width as f32 - 1.0,
                                1.0 - 2.0 * py / height as f32,
                                aspect,
                            );
                            primary.push(Ray::new(camera.position, d, 0.0, f32::INFINITY));
                        }
                    }
                    let (hits, _) = trace_all(&w, &primary);
                    // The renderer's shadow rays (tiles.rs: spawn_origin along the
                    // geometric normal, towards the light, only when it faces it).
                    let shadow: Vec<Option<(Ray, Vec3)>> = primary
                        .iter()
                        .zip(&hits)
                        .map(|(r, h)| {
                            if !h.is_hit() {
                                return None;
                            }
                            let s = surface(&w, r, h);
                            (s.geometric_normal.dot(l) > 0.0).then(|| {
                                (Ray::new(spawn_origin(&s, s.geometric_normal), l, 0.0, f32::INFINITY), s.position)
                            })
                        })
                        .collect();
                    let shadow_rays: Vec<Ray> = shadow.iter().flatten().map(|s| s.0).collect();
                    let (_, occ) = trace_all(&w, &shadow_rays);
                    let mut occ_iter = occ.into_iter();
                    let ours: Vec<Option<bool>> =
                        shadow.iter().map(|s| s.map(|_| occ_iter.next().expect("one answer per ray"))).collect();
                    // Per pixel, in f64: Some((lit from the exact surface point,
                    // lit from the tracer's own shadow-ray origin)), None to skip
                    // (background, silhouette, terminator, or a shadow edge within
                    // a tiny displacement).
                    let reference: Vec<Option<(bool, Option<bool>)>> = primary
                        .par_iter()
                        .zip(&hits)
                        .zip(&shadow)
                        .map(|((r, h), sh)| {
                            let (o, d) = (r.origin.as_dvec3(), r.dir.as_dvec3());
                            let (t, tri) = closest64(&tris64, o, d, 0.0, None)?;
                            if !h.is_hit() || tris64[tri].0 != h.instance as usize {
                                return None;
                            }
                            let v = tris64[tri].1.map(|p| p.as_dvec3());
                            let mut n = (v[1] - v[0]).cross(v[2] - v[0]).normalize();
                            if n.dot(d) > 0.0 {
                                n = -n;
                            }
                            let ndl = n.dot(l64);
                            if ndl.abs() < 1e-3 {
                                return None;
                            }
                            if ndl < 0.0 {
                                return Some((false, None));
                            }
                            let p = o + d * t;
                            let eps = 1e-9 * (p.abs().max_element() + scale);
                            let lit = |q: DVec3, skip: Option<usize>, tmin: f64| {
                                !tris64.iter().enumerate().any(|(k, (_, v))| {
                                    Some(k) != skip && tri_hit64(q, l64, v, tmin, f64::INFINITY).is_some()
                                })
                            };
                            let mut rng = Rng::new(tri as u64 * 7919 + t.to_bits());
                            let mut stable = |at: DVec3, skip: Option<usize>, tmin: f64| {
                                let base = lit(at, skip, tmin);
                                for _ in 0..2 {
                                    let q = at + rng.unit64() * (2e-4 * scale);
                                    if lit(q - n * (q - at).dot(n), skip, tmin) != base {
                                        return None;
                                    }
                                }
                                Some(base)
                            };
                            let exact = stable(p, Some(tri), eps)?;
                            let own = sh.map(|(ray, _)| stable(ray.origin.as_dvec3(), None, 0.0)).flatten();
                            Some((exact, own))
                        })
                        .collect();
                    let (mut acne, mut leak, mut compared, mut ambiguous, mut shift) = (0, 0, 0, 0, 0);
                    for (i, r) in reference.iter().enumerate() {
                        let Some((lit_ref, lit_own)) = *r else {
                            skipped_total += 1;
                            continue;
                        };
                        // Ours: lit only with a shadow ray that was not occluded.
                        let lit_ours = ours[i] == Some(false);
                        compared += 1;
                        if lit_ref == lit_ours {
                            continue;
                        }
                        // How far the origin was moved off the surface, relative to the scene.
                        let moved =
                            shadow[i].map_or(0.0, |(ray, p)| (ray.origin.as_dvec3() - p.as_dvec3()).length() / scale);
                        worst_offset = worst_offset.max(moved);
                        let big = moved > 1e-3;
                        let kind = match (lit_ref, lit_own) {
                            // Occluded although its own ray is not (self-hit or a false
                            // hit), or because the offset was too big for the scene.
                            (true, Some(true)) => "ACNE",
                            (true, _) if big => "ACNE",
                            // Lit although its own ray is occluded (slipped through), or
                            // because the offset carried the origin past an occluder.
                            (false, Some(false)) => "LEAK",
                            (false, _) if big => "LEAK",
                            // The offset (small for the scene) moved a shadow edge.
                            (_, Some(_)) => "shift",
                            (_, None) => "ambiguous",
                        };
                        match kind {
                            "ACNE" => acne += 1,
                            "LEAK" => leak += 1,
                            "shift" => shift += 1,
                            _ => ambiguous += 1,
                        }
                        if (kind == "ACNE" && acne <= 2) || (kind == "LEAK" && leak <= 2) {
                            println!(
                                "{kind} offset {offset:e} scale {scale:e} tilted {tilted} {placed} light {elevation} px {i}: hit {:?}, origin moved {moved:e} x scale",
                                hits[i]
                            );
                        }
                    }
                    acne_total += acne;
                    leak_total += leak;
                    shift_total += shift;
                    worst_leak = worst_leak.max(leak);
                    compared_total += compared;
                    ambiguous_total += ambiguous;
                    if acne > 0 || leak > 1 {
                        lines.push(format!(
                            "offset {offset:e} scale {scale:e} tilted {tilted} {placed} light {elevation} deg: {acne} acne, {leak} leaks"
                        ));
                    }
                }
            }
        }
    }
    for l in &lines {
        println!("{l}");
    }
    report(&format!(
        "acne/leaks: {} configs (offset x scale) x 2 orientations x 2 placements x 3 light angles (1, 5, 60 deg), {width}x{height} px: {compared_total} pixels compared with the f64 reference ({skipped_total} skipped: background, silhouette, terminator, shadow edge, another primary hit; {ambiguous_total} differing where the shadow ray's own origin is at a shadow edge), {acne_total} acne, {leak_total} leaks (worst image {worst_leak}), {shift_total} shadow-edge shifts by the origin offset (worst offset {worst_offset:.1e} of the scene scale), {:.1?}",
        configs.len(),
        start.elapsed()
    ));
    assert_eq!(acne_total, 0, "shadow acne");
    assert!(worst_leak <= 1, "more than one leaking pixel in an image");
    // Skipped pixels include those whose primary hit is another instance than
    // the f64 one, and ambiguous ones are differences: both grow when the
    // tracer goes wrong. Measured: 16146 skipped of 101376 (15.9%), 0
    // ambiguous, 0 shifts; caps 18% (the geometry's own silhouettes and
    // terminators are most of it) and 0.1% of the compared pixels.
    let pixels = compared_total + skipped_total;
    assert!(compared_total >= 80_000, "only {compared_total} pixels compared");
    assert!(skipped_total as f64 <= 0.18 * pixels as f64, "{skipped_total} of {pixels} pixels skipped (cap 18%)");
    assert!(
        (ambiguous_total + shift_total) as f64 <= 1e-3 * compared_total as f64,
        "{ambiguous_total} ambiguous and {shift_total} shifted of {compared_total} pixels (cap 0.1%)"
    );
}

// ---------------------------------------------------------------- 3g

/// Distance in the triangle's plane from q (on the plane) to the triangle:
/// positive outside, negative inside (minus the distance to the boundary).
fn signed_distance64(q: DVec3, v: &[Vec3; 3]) -> f64 {
    let v = v.map(|p| p.as_dvec3());
    let seg = |a: DVec3, b: DVec3| {
        let ab = b - a;
        let s = ((q - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0);
        (a + ab * s - q).length()
    };
    let dist = seg(v[0], v[1]).min(seg(v[1], v[2])).min(seg(v[2], v[0]));
    let n = (v[1] - v[0]).cross(v[2] - v[0]);
    let inside = (0..3).all(|k| (v[(k + 1) % 3] - v[k]).cross(q - v[k]).dot(n) >= 0.0);
    if inside {
        -dist
    } else {
        dist
    }
}

#[test]
fn grazing_rays_on_long_thin_triangles() {
    let start = Instant::now();
    let mut rng = Rng::new(0x96);
    let (mut rays_total, mut false_hits, mut false_misses, mut hits_total) = (0, 0, 0, 0);
    let (mut ill_rays, mut ill_false_hits) = (0, 0);
    let mut worst_t = 0f64;
    let mut worst_example = String::new();
    for length in [1e2f64, 1e4, 1e6] {
        for aspect in [1e-3f64, 1e-6] {
            let width = length * aspect;
            // A sliver along x, and the same under a random rotation.
            let base = [DVec3::ZERO, DVec3::new(length, 0.5 * width, 0.0), DVec3::new(length, -0.5 * width, 0.0)];
            let rot = rng.rotation().as_dquat();
            let mut tris = Vec::new();
            for k in 0..2 {
                let v = base.map(|p| if k == 0 { p } else { rot * p });
                tris.push(v.map(|p| p.as_vec3()));
            }
            for tri in tris {
                if is_degenerate(tri[0], tri[1], tri[2]) {
                    continue;
                }
                let w = world(single_mesh_scene(soup("sliver", &[tri])));
                let v = tri.map(|p| p.as_dvec3());
                let n = (v[1] - v[0]).cross(v[2] - v[0]).normalize();
                let (e_long, e_wide) = ((v[1] + v[2]) * 0.5 - v[0], v[1] - v[2]);
                let mut rays = Vec::new();
                for i in 0..20_000 {
                    // A target near the sliver: along it, across it within +-2 widths.
                    let q = v[0]
                        + e_long * rng.range64(-0.05, 1.05)
                        + e_wide * rng.range64(-1.0, 1.0) * (rng.range64(0.0, 1.0) + 0.01);
                    // Near-parallel direction: in-plane heading, tiny elevation.
                    let heading = if i % 2 == 0 {
                        e_long.normalize()
                    } else {
                        (e_long.normalize() + e_wide.normalize() * rng.range64(-1.0, 1.0)).normalize()
                    };
                    let angle = rng.log_uniform(1e-6, 1e-1);
                    let dir = (heading * angle.cos() - n * angle.sin() * rng.sign()).normalize();
                    let dist = length * rng.log_uniform(1e-3, 2.0);
                    let o = q - dir * dist;
                    rays.push(Ray::new(o.as_vec3(), dir.as_vec3(), 0.0, f32::INFINITY));
                }
                // Rays exactly in the plane of an axis-aligned sliver (must miss).
                if tri[0].z == 0.0 && tri[1].z == 0.0 && tri[2].z == 0.0 {
                    for _ in 0..2_000 {
                        let o =
                            Vec3::new(rng.range(-1.0, 1.0) * length as f32, rng.range(-2.0, 2.0) * width as f32, 0.0);
                        let d =
                            Vec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), if rng.coin() { 0.0 } else { -0.0 });
                        rays.push(Ray::new(o, d, 0.0, f32::INFINITY));
                    }
                }
                let (hits, occ) = trace_all(&w, &rays);
                for (r, (h, &o)) in rays.iter().zip(hits.iter().zip(&occ)) {
                    assert_eq!(h.is_hit(), o);
                    let (o64, d64) = (r.origin.as_dvec3(), r.dir.as_dvec3());
                    // f32 rounding moves the effective hit by a few ulps of the
                    // coordinates, and (the sheared direction is rounded too) by
                    // a few ulps of the distance travelled divided by the sine
                    // of the elevation: a grazing hit is that ill-conditioned.
                    let reference = plane_hit64(o64, d64, &tri).filter(|(t, _, _)| *t >= 0.0);
                    let sin = (d64.normalize().dot(n)).abs().max(1e-12);
                    // The sheared vertex coordinates carry ~eps of the vertices'
                    // distance from the origin, which a grazing elevation
                    // stretches across the plane by 1 / sin.
                    let far = tri.iter().map(|v| (v.as_dvec3() - o64).length()).fold(0.0, f64::max);
                    let scale = o64.abs().max_element() + far / sin;
                    let tol = 128.0 * f64::from(f32::EPSILON) * scale;
                    let sd = reference.map(|(t, _, _)| signed_distance64(o64 + d64 * t, &tri));
                    // Thinner than ~16 x the error scale, the triangle test's
                    // edge functions are noise at the sliver's width: counted apart.
                    if width < 16.0 * f64::from(f32::EPSILON) * scale {
                        ill_rays += 1;
                        if h.is_hit() && sd.is_none_or(|s| s > tol) {
                            ill_false_hits += 1;
                        }
                        continue;
                    }
                    match (h.is_hit(), sd) {
                        (true, None) => false_hits += 1,
                        (true, Some(s)) if s > tol => {
                            false_hits += 1;
                            if false_hits <= 3 {
                                println!("FALSE HIT {r:?} on {tri:?}: outside by {s:e} (tol {tol:e})");
                            }
                        }
                        (false, Some(s)) if s < -tol => {
                            false_misses += 1;
                            if false_misses <= 3 {
                                println!("FALSE MISS {r:?} on {tri:?}: inside by {:e} (tol {tol:e})", -s);
                            }
                        }
                        _ => {}
                    }
                    if let (true, Some((t, _, _))) = (h.is_hit(), reference) {
                        hits_total += 1;
                        let e = (h.t as f64 - t).abs() * d64.length() / (f64::from(f32::EPSILON) * scale);
                        if e > worst_t {
                            worst_t = e;
                            worst_example = format!("{r:?} on {tri:?}: t {} vs f64 {t}", h.t);
                        }
                    }
                }
                rays_total += rays.len();
            }
        }
    }
    report(&format!(
        "grazing slivers: lengths 1e2..1e6, aspect 1e-3 and 1e-6, axis-aligned and rotated, elevations 1e-6..1e-1 rad plus in-plane rays: {rays_total} rays ({ill_rays} ill-conditioned: sliver narrower than 16 eps (|origin| + vertex distance / sin), with {ill_false_hits} false hits, not asserted), {hits_total} hits, {false_hits} false hits, {false_misses} false misses (beyond 128 eps (|origin| + vertex distance / sin elevation)), worst t error {worst_t:.2e} eps of that scale (t is a weighted mean of vertex depths: it is garbage once the sliver is thinner than eps x distance / sin, see the printed example), {:.1?}",
        start.elapsed()
    ));
    println!("worst t: {worst_example}");
    assert_eq!(false_hits, 0, "false hits on grazing rays");
    assert_eq!(false_misses, 0, "false misses on grazing rays");
    // Ill-conditioned rays are told apart by the geometry alone, so a
    // regression cannot move rays there; the floors keep the checked part
    // large (measured: 42526 checked rays, 21056 hits). Their false hits do
    // depend on the tracer: measured 32 of 209474 (0.015%), cap 0.1%.
    assert!(
        rays_total - ill_rays >= 40_000 && hits_total >= 20_000,
        "{} rays checked, {hits_total} hits",
        rays_total - ill_rays
    );
    assert!(
        ill_false_hits as f64 <= 1e-3 * ill_rays as f64,
        "{ill_false_hits} false hits on {ill_rays} ill-conditioned rays (cap 0.1%)"
    );
}

// ---------------------------------------------------------------- 3h

#[test]
fn tmax_max_and_infinity_behave_like_the_scene_diameter() {
    let start = Instant::now();
    let mut rng = Rng::new(0x4A);
    let mut scenes = small_scenes();
    scenes.push(("default", world(raypack::scene::procedural::default_scene())));
    let mut n = 0;
    for (name, w) in &scenes {
        let b = w.accel.bounds();
        let diameter = b.diagonal().length();
        let mut rays = Vec::new();
        for _ in 0..40_000 {
            let mut d = rng.unit();
            if rng.coin() {
                d *= rng.log_uniform(1e-3, 1e3) as f32;
            }
            rays.push(Ray::new(rng.in_box(&b), d, 0.0, f32::INFINITY));
        }
        let with = |tmax: &dyn Fn(&Ray) -> f32| rays.iter().map(|r| Ray { tmax: tmax(r), ..*r }).collect::<Vec<_>>();
        let (h_inf, o_inf) = trace_all(w, &rays);
        let (h_max, o_max) = trace_all(w, &with(&|_| f32::MAX));
        let (h_dia, o_dia) = trace_all(w, &with(&|r| diameter * 1.0001 / r.dir.length()));
        for i in 0..rays.len() {
            assert!(same_hit(&h_inf[i], &h_max[i]) && same_hit(&h_inf[i], &h_dia[i]), "{name}: {:?}", rays[i]);
            assert!(o_inf[i] == o_max[i] && o_inf[i] == o_dia[i], "{name}: occlusion {:?}", rays[i]);
        }
        n += rays.len();
    }
    report(&format!(
        "tmax inf / f32::MAX / diameter: {n} rays from inside the bounds over {} scenes, identical closest hits and occlusion, {:.1?}",
        scenes.len(),
        start.elapsed()
    ));
}

// ---------------------------------------------------------------- 3i

#[test]
fn instance_transforms_match_world_space_geometry() {
    let start = Instant::now();
    let mut rng = Rng::new(0x31);
    let meshes = vec![closed_sphere(DVec3::ZERO, 1.0, 24, 12), closed_box(DVec3::ZERO, DVec3::splat(0.8), 3)];
    let q = rng.rotation();
    let mats: Vec<(&str, Mat3)> = vec![
        ("mirror x", Mat3::from_diagonal(Vec3::new(-1.0, 1.0, 1.0))),
        ("mirror, non-uniform", Mat3::from_diagonal(Vec3::new(-2.0, 0.5, 3.0))),
        ("rotated mirror", Mat3::from_quat(q) * Mat3::from_diagonal(Vec3::new(1.0, -1.0, 1.0))),
        ("all negative", Mat3::from_diagonal(Vec3::splat(-1.5))),
        ("non-uniform 1e-3..1e3", Mat3::from_diagonal(Vec3::new(1e-3, 1.0, 1e3))),
        ("non-uniform rotated", Mat3::from_quat(q) * Mat3::from_diagonal(Vec3::new(5.0, 0.2, 1.0))),
        ("flattened 1e-6", Mat3::from_diagonal(Vec3::new(1.0, 1.0, 1e-6))),
        ("sheared near-singular", Mat3::from_cols(Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 1e-5))),
        ("rotated near-singular", Mat3::from_quat(q) * Mat3::from_cols(Vec3::X, Vec3::new(1.0, 1e-4, 0.0), Vec3::Z)),
    ];
    let singular: Vec<(&str, Affine3A)> = vec![
        ("zero scale", Affine3A::from_scale(Vec3::new(1.0, 1.0, 0.0))),
        ("dependent columns", Affine3A::from_mat3(Mat3::from_cols(Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)))),
        ("NaN", Affine3A::from_mat3(Mat3::from_diagonal(Vec3::new(f32::NAN, 1.0, 1.0)))),
        ("infinite translation", Affine3A::from_translation(Vec3::new(f32::INFINITY, 0.0, 0.0))),
    ];
    let mut instances = Vec::new();
    let mut names = Vec::new();
    for (i, (name, m)) in mats.iter().enumerate() {
        for mesh in 0..2u32 {
            let pos = Vec3::new((i as f32 - 4.0) * 8.0, mesh as f32 * 8.0, 0.0);
            instances.push((mesh, Affine3A::from_mat3_translation(*m, pos)));
            names.push(*name);
        }
    }
    let first_singular = instances.len();
    for (name, t) in &singular {
        // Placed where the rays go (finite parts at the origin row).
        instances.push((0, Affine3A { translation: t.translation + glam::Vec3A::new(0.0, -8.0, 0.0), ..*t }));
        names.push(*name);
    }
    let w = world(scene_of(meshes.clone(), &instances));
    for (s, name) in names.iter().enumerate().skip(first_singular) {
        assert!(!w.accel.tlas.instance_ids.contains(&(s as u32)), "singular instance {s} ({name}) in the TLAS");
    }
    // World space: every vertex transformed explicitly (f64, rounded once),
    // one identity instance per original instance.
    let world_meshes: Vec<Mesh> = instances[..first_singular]
        .iter()
        .map(|&(mesh, t)| {
            let m = &meshes[mesh as usize];
            let (m3, tr) = (Mat3::from(t.matrix3).as_dmat3(), Vec3::from(t.translation).as_dvec3());
            Mesh { positions: m.positions.iter().map(|p| (m3 * p.as_dvec3() + tr).as_vec3()).collect(), ..m.clone() }
        })
        .collect();
    let k = world_meshes.len() as u32;
    let flat = world(scene_of(world_meshes, &(0..k).map(|i| (i, Affine3A::IDENTITY)).collect::<Vec<_>>()));
    let flat_oracle = Oracle::new(&flat);
    // Rays at the surfaces of the (valid and singular) instances.
    let oracle = Oracle::new(&w);
    let mut rays = Vec::new();
    for _ in 0..30_000 {
        let p = if rng.below(6) == 0 {
            Vec3::new(rng.range(-40.0, 40.0), -8.0 + rng.range(-1.0, 1.0), rng.range(-1.0, 1.0))
        } else {
            oracle.surface_point(&mut rng).expect("valid instances")
        };
        let o = p + rng.unit() * rng.range(2.0, 20.0);
        rays.push(Ray::new(o, p - o, 0.0, f32::INFINITY));
    }
    let (hits, _) = trace_all(&w, &rays);
    let flat_hits: Vec<Hit> = rays.par_iter().map(|r| flat_oracle.closest(r)).collect();
    // The exact (f64) closest hit over the world-space triangles: the f32
    // world-space test is itself ill-conditioned on the slivers that
    // non-uniform scales make, so it only counts as a second opinion.
    let ftris: Vec<(usize, [Vec3; 3])> = flat
        .scene
        .meshes
        .iter()
        .enumerate()
        .flat_map(|(k, m)| (0..m.triangles.len()).map(move |i| (k, m.triangle(i))))
        .collect();
    let exact: Vec<Option<(f64, usize)>> =
        rays.par_iter().map(|r| closest64(&ftris, r.origin.as_dvec3(), r.dir.as_dvec3(), 0.0, None)).collect();
    let (mut agree, mut disagree_near_edge, mut bad, mut normal_worst, mut front_mismatch) = (0, 0, 0, 0f32, 0);
    let mut per_kind: std::collections::BTreeMap<&str, (usize, usize)> = Default::default();
    // Flat instance k is the world-space copy of instance k.
    let world_tri = |h: &Hit| flat.scene.meshes[h.instance as usize].triangle(h.primitive as usize);
    // In f64: (t of the triangle's plane, signed distance of that point to the triangle).
    let on_tri = |r: &Ray, tri: &[Vec3; 3]| {
        let (o, d) = (r.origin.as_dvec3(), r.dir.as_dvec3());
        plane_hit64(o, d, tri).map(|(t, _, _)| (t, signed_distance64(o + d * t, tri)))
    };
    for (i, r) in rays.iter().enumerate() {
        let (h, f) = (hits[i], flat_hits[i]);
        assert!(
            !(h.is_hit() && h.instance as usize >= first_singular),
            "singular instance {} hit by {r:?}",
            names[h.instance as usize]
        );
        let mut ok = true;
        if h.is_hit() {
            let name = names[h.instance as usize];
            per_kind.entry(name).or_default().0 += 1;
            let ill = name.contains("singular") || name.contains("flat") || name.contains("1e-3");
            let (tol_t, tol_n) = if ill { (1e-3, 5e-2) } else { (1e-4, 1e-3) };
            let tri = world_tri(&h);
            // The instanced hit lies on the world-space copy of its triangle ...
            let Some((t_ref, dist)) = on_tri(r, &tri) else { panic!("{name}: hit parallel to its triangle: {r:?}") };
            // Rounding of the object-space ray moves the hit by up to the
            // traversal's own bound (`AccelInstance::ray_margin` x |origin|).
            let inst = &w.accel.instances[h.instance as usize];
            let tol_d = 1e-3 + 2.0 * (inst.ray_margin * r.origin.abs().max_element()) as f64;
            // A grazing hit's t is uncertain by the position error / sin.
            let v64 = tri.map(|p| p.as_dvec3());
            let sin = (v64[1] - v64[0]).cross(v64[2] - v64[0]).normalize().dot(r.dir.as_dvec3().normalize()).abs();
            let tol_along = tol_d / (r.dir.length() as f64 * sin.max(1e-6));
            ok &= (h.t as f64 - t_ref).abs() <= tol_t * t_ref.abs() + tol_along && dist < tol_d;
            // ... at the depth of the exact closest world-space hit (any
            // triangle), unless one of the two is at a triangle's edge ...
            match exact[i] {
                Some((t64, k)) => {
                    let same_depth = (h.t as f64 - t64).abs() <= tol_t * t64 + tol_along;
                    let edge64 = on_tri(r, &ftris[k].1).is_some_and(|(_, s)| s.abs() < tol_d);
                    ok &= same_depth || edge64 || dist.abs() < tol_d;
                }
                None => ok &= dist.abs() < tol_d,
            }
            // ... with its normal, and the glTF front face: a negative
            // determinant flips the winding, so the front is where the
            // inverse-transpose normal points (sign(det) times the world cross product).
            let det = w.scene.instances[h.instance as usize].transform.matrix3.determinant();
            let mut n_ref = ((tri[1] - tri[0]).cross(tri[2] - tri[0]) * det.signum()).normalize();
            let front_ref = n_ref.dot(r.dir) < 0.0;
            if !front_ref {
                n_ref = -n_ref;
            }
            let a = surface(&w, r, &h);
            // |cos|: at grazing incidence either orientation faces the ray.
            let angle = a.geometric_normal.dot(n_ref).abs().min(1.0).acos();
            normal_worst = normal_worst.max(angle);
            ok &= angle <= tol_n;
            if a.front_face != front_ref && dist < -1e-3 {
                front_mismatch += 1;
            }
            if !ok {
                per_kind.entry(name).or_default().1 += 1;
            }
        } else if let Some((_, k)) = exact[i] {
            let tol_d = 1e-3 + 2.0 * (w.accel.tlas_margin * r.origin.abs().max_element()) as f64;
            ok = on_tri(r, &ftris[k].1).is_some_and(|(_, s)| s.abs() < tol_d);
        }
        if ok {
            if h.is_hit() == f.is_hit() && (!h.is_hit() || (h.instance, h.primitive) == (f.instance, f.primitive)) {
                agree += 1;
            } else {
                disagree_near_edge += 1;
            }
        } else {
            bad += 1;
            if bad <= 8 {
                let detail = h.is_hit().then(|| (on_tri(r, &world_tri(&h)), surface(&w, r, &h).geometric_normal));
                let name = names[if h.is_hit() { h.instance } else { f.instance } as usize];
                println!("BAD {name}: {r:?}: instanced {h:?} world {f:?}, (t, dist) and normal {detail:?}");
            }
        }
    }
    for (k, (n, b)) in &per_kind {
        report(&format!("instances {k}: {n} hits, {b} bad"));
    }
    report(&format!(
        "instances: {} rays over mirrored / non-uniform / near-singular instances (+{} singular ones, never hit, not in the TLAS): {agree} hit the same triangle as the world-space brute force, {disagree_near_edge} another at the same depth or differ only at an edge, {bad} bad, worst normal angle {normal_worst:e} rad, {front_mismatch} front-face mismatches, {:.1?}",
        rays.len(),
        singular.len(),
        start.elapsed()
    ));
    assert_eq!(bad, 0);
    assert_eq!(front_mismatch, 0);
    // Instanced and baked vertices round differently, so at edges and at
    // equal depths the two can legitimately pick different triangles; a
    // tracer that picks wrong ones more often shows up here first.
    // Measured 4988 of 30000 (16.6%); cap 20%.
    assert!(agree >= 22_500, "only {agree} of {} rays hit the same triangle as the world-space copy", rays.len());
    assert!(
        disagree_near_edge as f64 <= 0.2 * rays.len() as f64,
        "{disagree_near_edge} of {} rays differ from the world-space copy (cap 20%)",
        rays.len()
    );
}
