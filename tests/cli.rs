//! The command line, run as a user would: outputs, summaries, and clear
//! errors with exit code 2 for bad input.

use std::path::PathBuf;
use std::process::{Command, Output};

use raypack::accel::traverse::single;
use raypack::accel::BuildSettings;
use raypack::rayfile::{Query, RayFile};
use raypack::render::World;
use raypack::scene::procedural::default_scene;

fn raypack(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_raypack")).args(args).output().expect("run raypack")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("raypack-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn render_default_scene_writes_png_and_summary() {
    let out = tmp("default.png");
    let o = raypack(&["render", "--out", out.to_str().unwrap(), "--width", "64", "--height", "40"]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    for word in ["default scene", "triangles", "instances", "build", "primary", "shadow", "reflection", "Mrays/s"] {
        assert!(stdout.contains(word), "summary lacks {word:?}: {stdout}");
    }
    let img = image::open(&out).unwrap();
    assert_eq!((img.width(), img.height()), (64, 40));
}

#[test]
fn render_json_breakdown_adds_up_to_the_frame() {
    let (out, json) = (tmp("json.png"), tmp("frame.json"));
    let o = raypack(&[
        "render",
        "--out",
        out.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
        "--width",
        "96",
        "--height",
        "64",
        "--threads",
        "2",
    ]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {v}"));
    let sum = f("trace_ms") + f("shade_ms") + f("generate_ms") + f("other_ms");
    assert!((sum - f("frame_ms")).abs() < 1e-6 * f("frame_ms").max(1.0), "{v}");
    assert!(f("trace_ms") > 0.0 && f("shade_ms") > 0.0 && f("generate_ms") > 0.0, "{v}");
    assert_eq!(v["rays"]["primary"].as_u64(), Some(96 * 64));
    assert!(v["rays"]["shadow"].as_u64().unwrap() > 0 && v["rays"]["reflection"].is_u64(), "{v}");
    assert_eq!(v["settings"]["width"].as_u64(), Some(96));
    assert_eq!(v["machine"]["threads"].as_u64(), Some(2));
    assert!(v["machine"]["cpu"].as_str().is_some_and(|c| !c.is_empty()) && v["machine"]["simd"].is_string());
    // The summary line prints the same split.
    assert!(stdout.contains(&format!("render {:.1} ms (trace {:.1}, shade", f("frame_ms"), f("trace_ms"))), "{stdout}");
}

#[test]
fn stats_reports_bvh() {
    let o = raypack(&["stats"]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    for word in ["BLAS:", "TLAS:", "SAH cost", "nodes", "depth", "memory"] {
        assert!(stdout.contains(word), "stats lacks {word:?}: {stdout}");
    }
    // `default` names the embedded scene, as for `raypack bench`.
    let named = raypack(&["stats", "default"]);
    let (named_out, named_err) = text(&named);
    assert!(named.status.success(), "{named_err}");
    let head = |s: &str| s.lines().take(3).collect::<Vec<_>>().join("\n");
    assert_eq!(head(&named_out), head(&stdout));
    assert!(stdout.starts_with("scene: default scene (embedded)"), "{stdout}");
}

fn assert_clean_error(o: &Output, needle: &str) {
    let (_, stderr) = text(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {stderr}");
    assert!(stderr.contains(needle), "error should mention {needle:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn bad_input_is_a_clear_error_with_exit_code_2() {
    let out = tmp("never.png");
    let out = out.to_str().unwrap();
    assert_clean_error(&raypack(&["render", "/nonexistent/scene.gltf", "--out", out]), "scene.gltf");

    let empty = tmp("empty.glb");
    std::fs::write(&empty, b"").unwrap();
    assert_clean_error(&raypack(&["render", empty.to_str().unwrap(), "--out", out]), "empty.glb");

    let junk = tmp("junk.gltf");
    std::fs::write(&junk, b"{ this is not json").unwrap();
    assert_clean_error(&raypack(&["stats", junk.to_str().unwrap()]), "junk.gltf");

    assert_clean_error(&raypack(&["render", "--out", out, "--camera", "nope"]), "no camera");
    assert_clean_error(&raypack(&["render", "--out", out, "--width", "0"]), "image size");
    assert_clean_error(&raypack(&["render", "--out", out, "--eye", "1,2"]), "x,y,z");
    assert_clean_error(
        &raypack(&["render", "--out", "/nonexistent-dir/x.png", "--width", "8", "--height", "8"]),
        "x.png",
    );

    let rays = tmp("bad.rays");
    std::fs::write(&rays, b"RPKRAYS1 short").unwrap();
    let hits = tmp("bad.hits");
    assert_clean_error(
        &raypack(&["raycast", "--rays", rays.to_str().unwrap(), "--hits", hits.to_str().unwrap()]),
        "bad.rays",
    );
}

#[test]
fn raycast_round_trip_matches_the_library() {
    let rays = tmp("primary.rays");
    let hits = tmp("primary.hits");
    let o = raypack(&[
        "raycast",
        "--write-rays",
        rays.to_str().unwrap(),
        "--kind",
        "primary",
        "--width",
        "48",
        "--height",
        "32",
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let file = RayFile::read(&rays).unwrap();
    assert_eq!(file.rays.len(), 48 * 32);
    assert_eq!(file.query, Query::Closest);
    let mut pixels = file.pixels.clone();
    pixels.sort();
    assert_eq!(pixels, (0..48 * 32).collect::<Vec<u32>>(), "one primary ray per pixel");

    let o = raypack(&["raycast", "--rays", rays.to_str().unwrap(), "--hits", hits.to_str().unwrap(), "--reps", "2"]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    assert!(stdout.contains("Mrays/s") && stdout.contains("median"), "{stdout}");
    let bytes = std::fs::read(&hits).unwrap();
    assert_eq!(bytes.len(), file.rays.len() * 12);
    let world = World::new(default_scene(), &BuildSettings::default());
    for (i, ray) in file.rays.iter().enumerate() {
        let expect = single::closest(&world.accel, ray).0;
        let rec = &bytes[i * 12..i * 12 + 12];
        let t = f32::from_le_bytes(rec[0..4].try_into().unwrap());
        let inst = u32::from_le_bytes(rec[4..8].try_into().unwrap());
        let prim = u32::from_le_bytes(rec[8..12].try_into().unwrap());
        assert_eq!((t.to_bits(), inst, prim), (expect.t.to_bits(), expect.instance, expect.primitive), "ray {i}");
    }

    let shadow = tmp("shadow.rays");
    let occ = tmp("shadow.hits");
    let o = raypack(&[
        "raycast",
        "--write-rays",
        shadow.to_str().unwrap(),
        "--kind",
        "shadow",
        "--width",
        "32",
        "--height",
        "24",
    ]);
    assert!(o.status.success());
    let file = RayFile::read(&shadow).unwrap();
    assert_eq!(file.query, Query::Occluded);
    assert!(!file.rays.is_empty());
    let o = raypack(&["raycast", "--rays", shadow.to_str().unwrap(), "--hits", occ.to_str().unwrap(), "--reps", "1"]);
    assert!(o.status.success());
    let bytes = std::fs::read(&occ).unwrap();
    assert_eq!(bytes.len(), file.rays.len());
    for (i, ray) in file.rays.iter().enumerate() {
        assert_eq!(bytes[i] == 1, single::occluded(&world.accel, ray).0, "shadow ray {i}");
    }
}

#[test]
fn raycast_writes_diffuse_rays_one_per_primary_hit() {
    let (primary, diffuse) = (tmp("geo_primary.rays"), tmp("geo_diffuse.rays"));
    for (kind, out) in [("primary", &primary), ("diffuse", &diffuse)] {
        let o = raypack(&[
            "raycast",
            "--geometry-only",
            "--write-rays",
            out.to_str().unwrap(),
            "--kind",
            kind,
            "--width",
            "40",
            "--height",
            "30",
        ]);
        assert!(o.status.success(), "{}", text(&o).1);
    }
    let (p, d) = (RayFile::read(&primary).unwrap(), RayFile::read(&diffuse).unwrap());
    assert_eq!(d.query, Query::Closest);
    let world = World::new(default_scene(), &BuildSettings::default());
    let hit_pixels: Vec<u32> = p
        .rays
        .iter()
        .zip(&p.pixels)
        .filter(|(r, _)| single::closest(&world.accel, r).0.is_hit())
        .map(|(_, &px)| px)
        .collect();
    assert!(!hit_pixels.is_empty() && hit_pixels.len() < p.rays.len());
    assert_eq!(d.pixels, hit_pixels, "one diffuse ray per primary hit, in the primary rays' order");
    assert!(d.rays.iter().all(|r| r.is_valid() && (r.dir.length() - 1.0).abs() < 1e-5));
    // Fixed seed: the same file twice.
    let again = tmp("geo_diffuse2.rays");
    let o = raypack(&[
        "raycast",
        "--geometry-only",
        "--write-rays",
        again.to_str().unwrap(),
        "--kind",
        "diffuse",
        "--width",
        "40",
        "--height",
        "30",
    ]);
    assert!(o.status.success());
    assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&diffuse).unwrap());
}

#[test]
fn bench_takes_a_camera_a_light_and_the_diffuse_kind() {
    let json = tmp("bench.json");
    let o = raypack(&[
        "bench",
        "--width",
        "48",
        "--height",
        "32",
        "--passes",
        "1",
        "--threads",
        "1",
        "--modes",
        "single,auto",
        "--kinds",
        "shadow,diffuse",
        "--eye",
        "0,3,9",
        "--target",
        "0,1,0",
        "--fov",
        "60",
        "--light",
        "0,4,0",
        "--geometry-only",
        "--json",
        json.to_str().unwrap(),
    ]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    assert!(stdout.contains("camera eye \"command line\"") && stdout.contains("geometry only"), "{stdout}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let ms = report["measurements"].as_array().unwrap();
    let kinds: Vec<&str> = ms.iter().map(|m| m["kind"].as_str().unwrap()).collect();
    assert!(kinds.contains(&"diffuse") && kinds.contains(&"shadow") && !kinds.contains(&"primary"), "{kinds:?}");
    assert!(ms.iter().all(|m| m["rays"].as_u64().unwrap() > 0 && m["mrays_per_s"].as_f64().unwrap() > 0.0));
    assert!(report["machine"]["cpu"].is_string() && report["machine"]["simd"].is_string());

    // The light moves the shadow rays: one point light, one ray per lit hit at most.
    let elsewhere = raypack(&[
        "bench",
        "--width",
        "48",
        "--height",
        "32",
        "--passes",
        "1",
        "--threads",
        "1",
        "--modes",
        "single",
        "--kinds",
        "shadow,primary",
        "--eye",
        "0,3,9",
        "--target",
        "0,1,0",
        "--fov",
        "60",
        "--light",
        "0,4,0",
    ]);
    let (out, err) = text(&elsewhere);
    assert!(elsewhere.status.success(), "{err}");
    let count = |s: &str, k: &str| -> usize {
        let line = s.lines().find(|l| l.contains("camera eye")).unwrap();
        line.split(", ").find_map(|p| p.rsplit_once(&format!("{k} ")).map(|(_, n)| n.parse().unwrap())).unwrap()
    };
    assert!(count(&out, "shadow") <= count(&out, "primary"), "{out}");

    let help = text(&raypack(&["bench", "--help"])).0;
    assert!(help.contains("--features embree") || help.contains("--no-embree"), "{help}");
}
