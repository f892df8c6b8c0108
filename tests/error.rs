//! The f64 reference renderer against closed-form scenes, and the run-time
//! against error report (`bench::error`) on a tiny scene.

use glam::{Affine3A, Vec2, Vec3, Vec4};

use raypack::accel::{BuildSettings, Ray};
use raypack::bench::error::{self, ErrorOptions};
use raypack::reference::Reference;
use raypack::render::{render_samples, shade, RenderSettings, World};
use raypack::scene::{Camera, Instance, Light, LightKind, Material, Mesh, Scene};

/// A square of side 2 `half` in the plane through `center` spanned by `a`, `b`.
fn quad(center: Vec3, a: Vec3, b: Vec3, half: f32, material: u32) -> Mesh {
    let p = [center - (a + b) * half, center + (a - b) * half, center + (a + b) * half, center + (b - a) * half];
    Mesh {
        name: "quad".into(),
        positions: p.to_vec(),
        uvs: vec![Vec2::ZERO, Vec2::X, Vec2::ONE, Vec2::Y],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        triangle_materials: vec![material; 2],
        ..Default::default()
    }
}

/// A lat-long sphere (vertices on the unit sphere, facets inside it).
fn sphere(rings: u32, segments: u32, material: u32) -> Mesh {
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
            triangles.push([a, b, a + segments]);
            triangles.push([b, b + segments, a + segments]);
        }
    }
    let n = triangles.len();
    Mesh { name: "sphere".into(), positions, triangles, triangle_materials: vec![material; n], ..Default::default() }
}

fn scene(meshes: Vec<Mesh>, materials: Vec<Material>, lights: Vec<Light>) -> Scene {
    let instances = (0..meshes.len())
        .map(|i| Instance { mesh: i as u32, transform: Affine3A::IDENTITY, name: String::new() })
        .collect();
    Scene {
        name: "analytic".into(),
        meshes,
        instances,
        materials,
        lights,
        lights_from_file: true,
        ..Default::default()
    }
}

fn diffuse(color: Vec3) -> Material {
    Material { base_color: color.extend(1.0), metallic: 0.0, roughness: 1.0, ..Material::default() }
}

fn point_light(position: Vec3, intensity: f32) -> Light {
    Light {
        name: "light".into(),
        kind: LightKind::Point,
        intensity: Vec3::splat(intensity),
        position,
        direction: Vec3::NEG_Y,
        range: None,
    }
}

/// The centre pixel of a 9x9 reference render (its ray is the camera's forward).
fn centre_pixel(world: &World, camera: &Camera) -> Vec3 {
    let reference = Reference::new(&world.scene, true);
    let s = RenderSettings { width: 9, height: 9, tile_size: 4, ..Default::default() };
    let (frame, _) = render_samples(world, camera, &s, 1, &reference, |_| {});
    frame.pixels[4 * 9 + 4]
}

#[test]
fn a_lit_plane_has_its_closed_form_hit_and_radiance() {
    let albedo = Vec3::new(0.5, 0.6, 0.7);
    let (height, intensity) = (5.0f32, 30.0f32);
    let eye = Vec3::new(0.0, height, 0.0);
    let s = scene(
        vec![quad(Vec3::ZERO, Vec3::X, Vec3::Z, 10.0, 0)],
        vec![diffuse(albedo)],
        vec![point_light(eye, intensity)],
    );
    let world = World::new(s, &BuildSettings::default());
    let reference = Reference::new(&world.scene, true);
    let hit = reference.closest(&Ray::new(eye, Vec3::NEG_Y, 0.0, f32::INFINITY)).unwrap();
    assert_eq!(hit.t, height as f64);
    // Oblique: from (0, 5, 0) towards (3, 0, 4) the plane is 1 ray length away.
    let oblique = reference.closest(&Ray::new(eye, Vec3::new(3.0, -5.0, 4.0), 0.0, f32::INFINITY)).unwrap();
    assert_eq!(oblique.t, 1.0);
    // Light, eye and normal aligned: n.l = 1, h = n, roughness 1 gives
    // Blinn-Phong exponent 1 and the normalisation 9 / (8 pi); F = f0 = 0.04
    // (ior 1.5) at normal incidence; irradiance I / d^2.
    let camera = Camera::look_at("down", eye, Vec3::ZERO, Vec3::NEG_Z, 1.0);
    let e = intensity / (height * height);
    let expected = albedo * shade::AMBIENT
        + (albedo / std::f32::consts::PI + Vec3::splat(0.04 * 9.0 / (8.0 * std::f32::consts::PI))) * e;
    let got = centre_pixel(&world, &camera);
    assert!((got - expected).abs().max_element() < 1e-5, "{got} vs {expected}");
}

#[test]
fn a_mirror_shows_what_faces_it_exactly() {
    // A white metal mirror at z = 0 (Schlick with f0 = 1 reflects all), an
    // unlit red wall at z = 10 behind the camera at z = 5, no lights.
    let red = Vec3::new(0.8, 0.1, 0.1);
    let mirror = Material { metallic: 1.0, roughness: 0.0, ..Material::default() };
    let wall = Material { unlit: true, ..diffuse(red) };
    let s = scene(
        vec![quad(Vec3::ZERO, Vec3::X, Vec3::Y, 3.0, 0), quad(Vec3::new(0.0, 0.0, 10.0), Vec3::X, Vec3::Y, 100.0, 1)],
        vec![mirror, wall],
        vec![],
    );
    let world = World::new(s, &BuildSettings::default());
    let camera = Camera::look_at("front", Vec3::new(0.0, 0.0, 5.0), Vec3::ZERO, Vec3::Y, 0.5);
    let got = centre_pixel(&world, &camera);
    assert!((got - red).abs().max_element() < 1e-6, "{got} vs {red}");
    // Without reflections the mirror is black (no lights, metal: no ambient).
    let reference = Reference::new(&world.scene, true);
    let s = RenderSettings { width: 9, height: 9, reflections: false, ..Default::default() };
    let (frame, _) = render_samples(&world, &camera, &s, 1, &reference, |_| {});
    assert_eq!(frame.pixels[4 * 9 + 4], Vec3::ZERO);
}

#[test]
fn sphere_hits_lie_between_the_inscribed_and_the_true_sphere() {
    let (rings, segments) = (24u32, 48u32);
    let s = scene(vec![sphere(rings, segments, 0)], vec![diffuse(Vec3::ONE)], vec![]);
    let reference = Reference::new(&s, true);
    // Facets are inside the unit sphere and outside the sphere through
    // their centres: radius >= cos of the largest half-angle of a facet.
    let inner = (std::f32::consts::PI / rings as f32).cos() * (std::f32::consts::PI / segments as f32).cos();
    let mut hits = 0;
    for i in 0..2000u32 {
        let a = i as f32 * 2.399_963; // golden angle
        let offset = Vec3::new(a.cos(), a.sin(), 0.0) * (1.3 * (i as f32 / 2000.0).sqrt());
        let origin = Vec3::new(0.0, 0.0, -4.0) + offset;
        let ray = Ray::new(origin, Vec3::Z, 0.0, f32::INFINITY);
        let miss_distance = offset.length();
        match reference.closest(&ray) {
            Some(h) => {
                hits += 1;
                assert!(miss_distance <= 1.0 + 1e-6, "hit outside the sphere at {miss_distance}");
                let p = origin.as_dvec3() + glam::DVec3::Z * h.t;
                let r = p.length();
                assert!(r <= 1.0 + 1e-6 && r >= inner as f64 - 1e-6, "ray {i}: radius {r}");
                // The near side: t at most the analytic sphere's far root.
                let far = 4.0 + (1.0 - (miss_distance as f64).powi(2)).max(0.0).sqrt();
                assert!(h.t <= far);
            }
            None => assert!(miss_distance >= inner - 1e-6, "ray {i} missed at {miss_distance}"),
        }
    }
    assert!(hits > 1000, "{hits}");
}

/// A tiny scene: floor, mirror, sphere, one light.
fn tiny_world() -> World {
    let floor = quad(Vec3::ZERO, Vec3::X, Vec3::Z, 4.0, 0);
    let mirror = quad(Vec3::new(0.0, 1.0, -2.0), Vec3::X, Vec3::Y, 1.0, 1);
    let mut ball = sphere(8, 12, 0);
    for p in &mut ball.positions {
        *p = *p * 0.5 + Vec3::new(0.8, 0.5, 0.0);
    }
    let materials =
        vec![diffuse(Vec3::new(0.7, 0.6, 0.5)), Material { metallic: 1.0, roughness: 0.0, ..Material::default() }];
    let mut s = scene(vec![floor, mirror, ball], materials, vec![point_light(Vec3::new(1.0, 4.0, 2.0), 40.0)]);
    s.materials[0].base_color = Vec4::new(0.7, 0.6, 0.5, 1.0);
    s.cameras.push(Camera::look_at("cam", Vec3::new(0.0, 1.5, 4.0), Vec3::new(0.0, 0.7, 0.0), Vec3::Y, 0.9));
    World::new(s, &BuildSettings::default())
}

#[test]
fn the_report_of_a_tiny_scene_has_every_field_and_a_front() {
    let mut world = tiny_world();
    let camera = world.scene.cameras[0].clone();
    let dir = std::env::temp_dir().join(format!("raypack-error-report-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = ErrorOptions {
        width: 24,
        height: 16,
        reference_samples: 8,
        passes: 1,
        geometry_rays: 100,
        ..Default::default()
    };
    let mut stages = Vec::new();
    let report = error::sweep(&mut world, &camera, "0", &opts, &dir, &mut |s: &str, _, _| {
        if !stages.iter().any(|x| x == s) {
            stages.push(s.to_string());
        }
    })
    .unwrap();
    assert_eq!(stages, ["reference image", "images", "timing", "geometry"]);
    // The sweep, then the combinations its front suggested (named "a + b").
    let swept = error::configs(&RenderSettings::default(), &world.accel.settings, 1.0);
    assert!(report.configs.len() >= swept.len());
    for c in &report.configs[swept.len()..] {
        assert_eq!(c.knob, "front combination");
        let (a, b) = c.name.split_once(" + ").unwrap();
        assert!(swept.iter().any(|s| s.name == a) && swept.iter().any(|s| s.name == b), "{}", c.name);
    }
    assert!(!report.front.is_empty());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let configs = json["configs"].as_array().unwrap();
    assert_eq!(configs.len(), report.configs.len());
    for c in configs {
        for key in [
            "name",
            "settings",
            "frame_ms",
            "trace_ms",
            "flip_mean",
            "flip_p95",
            "flip_p99",
            "psnr",
            "geometry",
            "pareto",
            "builder",
            "tlas_builder",
        ] {
            assert!(c.get(key).is_some(), "{key} missing in {c}");
        }
        assert!(c["frame_ms"].as_f64().unwrap() > 0.0);
        let geometry = c["geometry"].as_array().unwrap();
        assert_eq!(geometry.len(), 4);
        for g in geometry {
            for key in [
                "kind",
                "rays",
                "hit_miss_disagreement",
                "primitive_mismatch",
                "dt_rel_p50",
                "dt_rel_p99",
                "dt_rel_max",
                "failures",
            ] {
                assert!(g.get(key).is_some(), "{key} missing in {g}");
            }
        }
        assert!(dir.join(c["error_map"].as_str().unwrap()).is_file());
    }
    let by_name = |n: &str| report.configs.iter().find(|c| c.name == n).unwrap();
    // Traversal modes change time, never the image.
    assert!(report.configs.iter().filter(|c| c.knob == "traversal mode").all(|c| c.same_image_as_default));
    // Skipping changes nothing in the image either, nor do the builders
    // (every BVH gives the same hits).
    assert!(by_name("no skip").same_image_as_default);
    let builders: Vec<_> = report.configs.iter().filter(|c| c.knob.ends_with("builder")).collect();
    assert_eq!(builders.len(), 2);
    assert!(builders.iter().all(|c| c.same_image_as_default));
    assert_eq!((by_name("builder sbvh").builder.as_str(), by_name("default").builder.as_str()), ("sbvh", "binned"));
    assert_eq!(by_name("TLAS builder binned").tlas_builder, "binned");
    // Supersampling converges to the (supersampled) reference.
    assert!(by_name("16 samples").flip_mean < by_name("default").flip_mean);
    // PSNR is null exactly where the image equals the reference (FLIP 0);
    // one sample per pixel aliases, so the default is not one of them.
    assert!(report.configs.iter().all(|c| c.psnr.is_none() == (c.flip_mean == 0.0)));
    assert!(by_name("default").psnr.is_some());
    for f in ["summary.md", "pareto.png", "pareto.svg", "reference.png"] {
        assert!(std::fs::metadata(dir.join(f)).unwrap().len() > 0, "{f}");
    }
    let svg = std::fs::read_to_string(dir.join("pareto.svg")).unwrap();
    assert!(report.front.iter().all(|n| svg.contains(n.as_str())), "front labels in the plot");
    let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    assert!(md.contains("Equal time") && md.contains("Equal error") && md.contains("Pareto front"));
    // The viewer's panel reads it back whole; a folder without one is a clear error.
    let back = error::load_report(&dir).unwrap();
    assert_eq!(back.front, report.front);
    assert_eq!(back.equal_error, report.equal_error);
    let names = |r: &error::ErrorReport| r.configs.iter().map(|c| c.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(&back), names(&report));
    let missing = error::load_report(&dir.join("maps")).unwrap_err().to_string();
    assert!(missing.contains("report.json"), "{missing}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bench_error_on_the_default_scene_writes_the_report() {
    let dir = std::env::temp_dir().join(format!("raypack-bench-error-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_raypack"))
        .args(["bench", "--error", "--report"])
        .arg(&dir)
        .args(["--width", "32", "--height", "18", "--reference-samples", "2", "--passes", "1", "--geometry-rays", "50"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("## Equal time") && stdout.contains("## Pareto front"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["scene"], "default scene");
    assert!(!json["front"].as_array().unwrap().is_empty());
    assert_eq!(json["bench_rays"].as_array().unwrap().len(), 4);
    std::fs::remove_dir_all(&dir).unwrap();
    // --error needs --report: a clear error, exit code 2.
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_raypack")).args(["bench", "--error"]).output().unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--report"));
}

#[test]
fn render_supersamples_and_renders_the_reference() {
    let dir = std::env::temp_dir().join(format!("raypack-render-samples-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let render = |name: &str, extra: &[&str]| {
        let out = dir.join(name);
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_raypack"))
            .args(["render", "--width", "48", "--height", "27", "--out"])
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        image::open(&out).unwrap().to_rgb8()
    };
    let one = render("one.png", &[]);
    let four = render("four.png", &["--samples", "4"]);
    let reference = render("reference.png", &["--reference", "--samples", "4"]);
    // Anti-aliasing changes edge pixels, not the whole image.
    let differing = one.pixels().zip(four.pixels()).filter(|(a, b)| a != b).count();
    assert!(differing > 0 && differing < one.len() / 3 / 2, "{differing} of {}", one.len() / 3);
    // The same samples on exact geometry: nearly the same image (geometry
    // agrees; only rays within f32 error of an edge may differ).
    let off = four.pixels().zip(reference.pixels()).filter(|(a, b)| a != b).count();
    assert!(off * 50 < four.len() / 3, "{off} pixels differ from the reference render");
    std::fs::remove_dir_all(&dir).unwrap();
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_raypack"))
        .args(["render", "--out", "/tmp/x.png", "--samples", "0"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
}

#[test]
fn the_viewer_refuses_a_folder_without_a_report() {
    // The report is read before any window opens: a clear error, no display needed.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_raypack"))
        .args(["view", "--report", "/nonexistent-raypack-report"])
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("/nonexistent-raypack-report/report.json"), "{err}");
}
