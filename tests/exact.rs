//! Exact mode (`raypack::exact`, `--exact`): its answers equal the f64
//! reference's (`Reference::closest` / `occluded`) on rays where the f32
//! traversal's do not, in every traversal mode, and every mode gives the
//! same hits bit for bit.
//!
//! The rays are the ill-conditioned ones of tests/stress.rs (grazing long
//! slivers, coplanar duplicates, instanced copies) and the renderer's own
//! rays of every kind on the default scene and Sponza (needs the shared
//! scenes: a missing one fails unless `RAYPACK_ALLOW_SKIP=1`).

mod common;

use glam::{Affine3A, DVec3, Quat, Vec3};
use rayon::prelude::*;

use common::resources;
use common::*;
use raypack::accel::traverse::TraceHint;
use raypack::accel::{BuildSettings, Hit, Ray};
use raypack::exact::Exact;
use raypack::reference::Reference;
use raypack::render::tiles::record_rays;
use raypack::render::{Mode, RayKind, RenderSettings, World};
use raypack::scene::{self, procedural::default_scene, Camera};

/// Answers of one tracer: closest hits and occlusion of the same rays.
struct Answers {
    hits: Vec<Hit>,
    occluded: Vec<bool>,
}

/// Answers of `mode`, through `exact` when given.
fn trace(world: &World, mode: Mode, exact: Option<&Exact>, rays: &[Ray]) -> Answers {
    let hint = TraceHint::default();
    let mut hits = vec![Hit::MISS; rays.len()];
    let mut occluded = vec![false; rays.len()];
    hits.par_chunks_mut(BATCH).zip(rays.par_chunks(BATCH)).for_each(|(h, r)| {
        if let Some(e) = exact {
            e.closest(mode, &hint, r, h, None)
        } else {
            raypack::accel::traverse::trace_closest_hinted(&world.accel, mode, &hint, r, h, None)
        }
    });
    occluded.par_chunks_mut(BATCH).zip(rays.par_chunks(BATCH)).for_each(|(o, r)| {
        if let Some(e) = exact {
            e.occluded(mode, &hint, r, o, None)
        } else {
            raypack::accel::traverse::trace_occluded_hinted(&world.accel, mode, &hint, r, o, None)
        }
    });
    Answers { hits, occluded }
}

/// Rays whose answer differs from the reference's: hit/miss, the hit
/// triangle, t beyond the f32 test's error bound, or occlusion.
fn disagreements(reference: &Reference, rays: &[Ray], a: &Answers) -> (usize, usize) {
    let bad: Vec<(bool, bool)> = (0..rays.len())
        .into_par_iter()
        .map(|i| {
            let want = reference.closest(&rays[i]);
            let h = &a.hits[i];
            let closest_ok = match want {
                None => !h.is_hit(),
                Some(w) => {
                    h.is_hit()
                        && (h.instance, h.primitive) == w.key()
                        && ((h.t as f64) - w.t).abs() <= w.t_err.max(f64::MIN_POSITIVE)
                }
            };
            if !closest_ok && std::env::var("EXACT_VERBOSE").is_ok() {
                let j = reference.closest_judged(&rays[i]);
                eprintln!("DISAGREE {:?}: got {h:?}, want {want:?}, doubts {:?}", rays[i], j.doubts);
            }
            (!closest_ok, a.occluded[i] != reference.occluded(&rays[i]))
        })
        .collect();
    (bad.iter().filter(|b| b.0).count(), bad.iter().filter(|b| b.1).count())
}

/// What one case showed: the f32 traversal's disagreements with the
/// reference (closest, occlusion), and the doubted tests exact mode
/// flipped to the f64 verdict on the spot.
struct Checked {
    f32_bad: (usize, usize),
    flipped: u64,
}

/// Exact mode against the reference and across modes on `rays`, and its
/// on-the-spot verdicts against the whole re-trace of every disagreement
/// (`Exact::retracing_disagreements`), hit for hit; with
/// `f32_must_disagree`, the f32 traversal must get some of them wrong
/// (else the case shows nothing).
fn check(label: &str, world: &World, rays: &[Ray], f32_must_disagree: bool) -> Checked {
    let reference = Reference::new(&world.scene, true);
    let f32_answers = trace(world, Mode::Single, None, rays);
    let f32_bad = disagreements(&reference, rays, &f32_answers);
    // Every mode's f32 pass first: exact mode then reuses packet scratch
    // that batches without it have sized.
    for mode in Mode::ALL.into_iter().filter(|&m| m != Mode::Single) {
        let got = trace(world, mode, None, rays);
        assert!(got.occluded == f32_answers.occluded, "{label}: f32 {mode:?} occlusion differs from single's");
    }
    if f32_must_disagree {
        assert!(f32_bad.0 + f32_bad.1 > 0, "{label}: the f32 traversal agrees with the reference on every ray");
    }
    let exact = world.exact();
    let want = trace(world, Mode::Single, Some(&exact), rays);
    assert_eq!(disagreements(&reference, rays, &want), (0, 0), "{label}: exact single disagrees with the reference");
    let retracing = world.exact().retracing_disagreements();
    let retraced = trace(world, Mode::Single, Some(&retracing), rays);
    assert_eq!(retracing.flipped(), 0, "{label}: the re-tracing exact mode flipped a test");
    for (i, ray) in rays.iter().enumerate() {
        assert!(
            same_hit(&want.hits[i], &retraced.hits[i]),
            "{label}: settled on the spot {:?}, re-traced {:?}, on {ray:?}",
            want.hits[i],
            retraced.hits[i]
        );
        assert_eq!(want.occluded[i], retraced.occluded[i], "{label}: occlusion settled on the spot differs on {ray:?}");
    }
    for mode in Mode::ALL.into_iter().filter(|&m| m != Mode::Single) {
        let got = trace(world, mode, Some(&exact), rays);
        for (i, ray) in rays.iter().enumerate() {
            assert!(
                same_hit(&got.hits[i], &want.hits[i]),
                "{label}: exact {mode:?} differs from exact single on {:?}: {:?} vs {:?}",
                ray,
                got.hits[i],
                want.hits[i]
            );
            assert_eq!(got.occluded[i], want.occluded[i], "{label}: exact {mode:?} occlusion differs on {:?}", ray);
        }
    }
    let (n, re) = exact.counts();
    let why = exact.fallbacks();
    // Each re-traced ray is counted once, by the first reason met.
    assert_eq!(why.iter().map(|w| w.1).sum::<u64>(), re, "{label}: fallback counts {why:?}");
    let why: Vec<String> = why.iter().map(|(f, k)| format!("{} {k}", f.name())).collect();
    let (_, retraced) = retracing.counts();
    report(&format!(
        "exact {label}: {} rays, f32 disagrees with the f64 reference on {} closest and {} occlusion answers, exact on none (every mode); {re} of {n} traced rays re-evaluated ({}), {} doubted tests flipped on the spot; re-tracing every disagreement instead (single): {retraced} of {} rays, the same answers",
        rays.len(),
        f32_bad.0,
        f32_bad.1,
        why.join(", "),
        exact.flipped(),
        2 * rays.len(),
    ));
    Checked { f32_bad, flipped: exact.flipped() }
}

/// Grazing rays on long thin triangles (tests/stress.rs): near-parallel
/// rays at elevations 1e-6..1e-1 rad, aimed within two widths of slivers
/// of aspect 1e-3 and 1e-6, axis-aligned and rotated.
#[test]
fn exact_equals_the_reference_on_grazing_slivers() {
    let mut rng = Rng::new(0x96);
    let (mut f32_bad, mut flipped) = (0, 0);
    for length in [1e2f64, 1e4] {
        for aspect in [1e-3f64, 1e-6] {
            let width = length * aspect;
            let base = [DVec3::ZERO, DVec3::new(length, 0.5 * width, 0.0), DVec3::new(length, -0.5 * width, 0.0)];
            let rot = rng.rotation().as_dquat();
            for k in 0..2 {
                let tri = base.map(|p| if k == 0 { p } else { rot * p }).map(|p| p.as_vec3());
                let w = world(single_mesh_scene(soup("sliver", &[tri])));
                let v = tri.map(|p| p.as_dvec3());
                let n = (v[1] - v[0]).cross(v[2] - v[0]).normalize();
                let (e_long, e_wide) = ((v[1] + v[2]) * 0.5 - v[0], v[1] - v[2]);
                let rays: Vec<Ray> = (0..4000)
                    .map(|i| {
                        let q = v[0]
                            + e_long * rng.range64(-0.05, 1.05)
                            + e_wide * rng.range64(-1.0, 1.0) * (rng.range64(0.0, 1.0) + 0.01);
                        let heading = if i % 2 == 0 {
                            e_long.normalize()
                        } else {
                            (e_long.normalize() + e_wide.normalize() * rng.range64(-1.0, 1.0)).normalize()
                        };
                        let angle = rng.log_uniform(1e-6, 1e-1);
                        let dir = (heading * angle.cos() - n * angle.sin() * rng.sign()).normalize();
                        let o = q - dir * length * rng.log_uniform(1e-3, 2.0);
                        Ray::new(o.as_vec3(), dir.as_vec3(), 0.0, f32::INFINITY)
                    })
                    .collect();
                let label =
                    format!("sliver {length:e} x {aspect:e} {}", if k == 0 { "axis-aligned" } else { "rotated" });
                let c = check(&label, &w, &rays, false);
                f32_bad += c.f32_bad.0 + c.f32_bad.1;
                flipped += c.flipped;
            }
        }
    }
    assert!(f32_bad > 0, "the f32 traversal agreed with the reference on every grazing ray: the case shows nothing");
    assert!(flipped > 0, "no doubted test was flipped on the spot: the comparison with the re-trace shows nothing");
}

/// Coplanar duplicates and rays along shared edges: two copies of a grid
/// (ties broken by primitive), one of them instanced with a rotation, hit
/// at its vertices and edges, and rays grazing the grid's plane.
#[test]
fn exact_equals_the_reference_on_ties_edges_and_instances() {
    let mut rng = Rng::new(0x11);
    let grid = closed_box(DVec3::ZERO, DVec3::splat(1.0), 8);
    let t = Affine3A::from_rotation_translation(Quat::from_rotation_y(0.7), Vec3::new(0.3, 0.0, 0.2));
    let scene = scene_of(vec![grid], &[(0, Affine3A::IDENTITY), (0, Affine3A::IDENTITY), (0, t)]);
    let w = world(scene);
    let verts: Vec<Vec3> = w.scene.meshes[0].positions.clone();
    let rays: Vec<Ray> = (0..20_000)
        .map(|i| {
            let o = Vec3::new(rng.range(-3.0, 3.0), rng.range(-3.0, 3.0), rng.range(-3.0, 3.0));
            let target = match i % 3 {
                // A vertex or the middle of an edge, exactly.
                0 => rng.pick(&verts),
                1 => (rng.pick(&verts) + rng.pick(&verts)) * 0.5,
                _ => Vec3::new(rng.range(-1.0, 1.0), 1.0, rng.range(-1.0, 1.0)),
            };
            let mut d = target - o;
            if i % 5 == 0 {
                d.y *= 1e-4; // grazing the grid's plane
            }
            let tmin = if i % 7 == 0 { (target - o).length() / d.length().max(1e-30) } else { 0.0 };
            Ray::new(o, if d == Vec3::ZERO { Vec3::Y } else { d }, tmin * 0.999_999_9, f32::INFINITY)
        })
        .collect();
    check("coplanar duplicates, edges and vertices, a rotated instance", &w, &rays, true);
}

fn camera(w: &World) -> Camera {
    w.scene.cameras.first().cloned().unwrap_or_else(|| Camera::framing(&w.scene.bounds()))
}

/// The renderer's rays of every kind (every surface a mirror, so that
/// there are reflection rays), as the bench records them.
fn rendered_rays(w: &World, width: u32, height: u32) -> Vec<(RayKind, Vec<Ray>)> {
    let settings = RenderSettings {
        width,
        height,
        mirror_metallic_min: 0.0,
        mirror_roughness_max: 1.0,
        ..RenderSettings::default()
    };
    RayKind::ALL.iter().map(|&k| (k, record_rays(w, &camera(w), &settings, k).rays)).collect()
}

#[test]
fn exact_equals_the_reference_on_the_default_scene() {
    let w = World::new(default_scene(), &BuildSettings::default());
    for (kind, rays) in rendered_rays(&w, 160, 90) {
        check(&format!("default scene {}", kind.name()), &w, &rays, false);
    }
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn exact_equals_the_reference_on_sponza() {
    let Some(path) = resources::scene_file("Sponza/Sponza.gltf") else { return };
    let w = World::new(scene::load(&path, &Default::default()).expect("Sponza loads"), &BuildSettings::default());
    let mut flipped = 0;
    for (kind, rays) in rendered_rays(&w, 96, 54) {
        flipped += check(&format!("Sponza {}", kind.name()), &w, &rays, false).flipped;
    }
    assert!(flipped > 0, "no doubted test was flipped on the spot: the comparison with the re-trace shows nothing");
}

/// `raypack render --exact`: the setting reaches the frame (its JSON), and
/// on the default scene, where the f32 traversal is exact already on these
/// rays (see above), the image is the f32 one.
#[test]
fn render_exact_on_the_command_line() {
    let dir = std::env::temp_dir().join(format!("raypack-exact-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |extra: &[&str], name: &str| {
        let (png, json) = (dir.join(format!("{name}.png")), dir.join(format!("{name}.json")));
        let mut args = vec!["render", "--width", "64", "--height", "36", "--out", png.to_str().unwrap()];
        args.extend(["--json", json.to_str().unwrap()]);
        args.extend(extra);
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_raypack")).args(&args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
        (std::fs::read(png).unwrap(), report["settings"]["exact"].as_bool().unwrap())
    };
    let (f32_png, f32_flag) = run(&[], "f32");
    let (exact_png, exact_flag) = run(&["--exact"], "exact");
    assert!(!f32_flag && exact_flag);
    assert_eq!(f32_png, exact_png);
}
