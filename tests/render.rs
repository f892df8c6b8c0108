//! Rendering tests: the render plan's skips (proved by ray counts),
//! analytic images, determinism, and golden images.

mod resources;

use std::path::Path;

use glam::{Affine3A, Vec2, Vec3, Vec4};
use raypack::accel::BuildSettings;
use raypack::render::{render, Frame, RayKind, RenderPlan, RenderSettings, World};
use raypack::scene::{procedural::default_scene, Camera, Instance, Light, LightKind, Material, Mesh, Scene};

fn world(scene: Scene) -> World {
    World::new(scene, &BuildSettings::default())
}

fn small(w: u32, h: u32) -> RenderSettings {
    RenderSettings { width: w, height: h, ..Default::default() }
}

fn quad(name: &str, corners: [Vec3; 4], material: u32) -> Mesh {
    let n = (corners[1] - corners[0]).cross(corners[2] - corners[0]).normalize();
    Mesh {
        name: name.into(),
        positions: corners.to_vec(),
        normals: vec![n; 4],
        uvs: vec![Vec2::ZERO, Vec2::X, Vec2::ONE, Vec2::Y],
        colors: vec![],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        triangle_materials: vec![material; 2],
    }
}

fn diffuse(name: &str, rgb: Vec3) -> Material {
    Material { name: name.into(), base_color: rgb.extend(1.0), metallic: 0.0, roughness: 1.0, ..Material::default() }
}

/// A floor quad (y = 0, 10 x 10) seen from above, with the given lights.
fn floor_scene(lights: Vec<Light>) -> Scene {
    let s = 5.0;
    let mut scene = Scene { name: "floor".into(), lights_from_file: true, lights, ..Default::default() };
    scene.materials.push(diffuse("white", Vec3::splat(0.8)));
    scene.meshes.push(quad(
        "floor",
        [Vec3::new(-s, 0.0, s), Vec3::new(s, 0.0, s), Vec3::new(s, 0.0, -s), Vec3::new(-s, 0.0, -s)],
        0,
    ));
    scene.instances.push(Instance { mesh: 0, transform: Affine3A::IDENTITY, name: "floor".into() });
    scene.cameras.push(Camera::look_at("top", Vec3::new(0.0, 4.0, 0.0), Vec3::ZERO, Vec3::NEG_Z, 60f32.to_radians()));
    scene
}

fn point_light(p: Vec3, intensity: f32) -> Light {
    Light {
        name: "point".into(),
        kind: LightKind::Point,
        intensity: Vec3::splat(intensity),
        position: p,
        direction: Vec3::NEG_Y,
        range: None,
    }
}

fn pixel(f: &Frame, x: u32, y: u32) -> Vec3 {
    f.pixels[(y * f.width + x) as usize]
}

#[test]
fn no_lights_means_no_shadow_rays() {
    let w = world(floor_scene(vec![]));
    let settings = small(32, 32);
    let plan = RenderPlan::new(&w, &settings);
    assert!(!plan.shadow_rays && !plan.direct_light);
    assert!(plan.reasons.iter().any(|r| r.contains("no lights")), "{:?}", plan.reasons);
    let mut f = Frame::new(32, 32);
    let stats = render(&w, &w.scene.cameras[0], &settings, &mut f);
    assert_eq!(stats.rays[RayKind::Primary.index()], 32 * 32);
    assert_eq!(stats.rays[RayKind::Shadow.index()], 0);
    assert_eq!(stats.rays[RayKind::Reflection.index()], 0);
}

#[test]
fn one_shadow_ray_per_light_per_lit_hit_and_none_when_off() {
    let lights = vec![point_light(Vec3::new(0.0, 3.0, 0.0), 10.0), point_light(Vec3::new(1.0, 3.0, 1.0), 10.0)];
    let w = world(floor_scene(lights));
    let mut settings = small(32, 32);
    let mut f = Frame::new(32, 32);
    let stats = render(&w, &w.scene.cameras[0], &settings, &mut f);
    // Every pixel sees the floor (the camera is 4 above a 10 x 10 quad).
    assert_eq!(stats.rays[RayKind::Shadow.index()], 2 * 32 * 32);
    settings.shadows = false;
    let stats = render(&w, &w.scene.cameras[0], &settings, &mut f);
    assert_eq!(stats.rays[RayKind::Shadow.index()], 0);
}

#[test]
fn no_reflective_material_means_no_reflection_rays() {
    let mut scene = default_scene();
    for m in &mut scene.materials {
        m.metallic = 0.0;
        m.transmission = 0.0;
    }
    let w = world(scene);
    let settings = small(64, 36);
    let plan = RenderPlan::new(&w, &settings);
    assert!(!plan.reflection_rays && !plan.refraction_rays && plan.max_depth == 0);
    let mut f = Frame::new(64, 36);
    let stats = render(&w, &w.scene.cameras[0], &settings, &mut f);
    assert_eq!(stats.rays[RayKind::Reflection.index()], 0);
    assert!(stats.rays[RayKind::Shadow.index()] > 0);

    // The real default scene has mirrors, gold and glass: it reflects.
    let w = world(default_scene());
    let stats = render(&w, &w.scene.cameras[0], &settings, &mut f);
    assert!(stats.rays[RayKind::Reflection.index()] > 0);
    let off = RenderSettings { reflections: false, refractions: false, ..settings };
    let stats = render(&w, &w.scene.cameras[0], &off, &mut f);
    assert_eq!(stats.rays[RayKind::Reflection.index()], 0);
}

#[test]
fn lone_identity_instance_skips_the_tlas_and_opaque_skips_alpha() {
    let w = world(floor_scene(vec![]));
    assert!(w.accel.lone_instance.is_some());
    let plan = RenderPlan::new(&w, &small(8, 8));
    assert!(!plan.uses_tlas && !plan.alpha_test);
    let mut scene = floor_scene(vec![]);
    scene.instances[0].transform = Affine3A::from_translation(Vec3::X);
    let w = world(scene);
    assert!(w.accel.lone_instance.is_none());
    assert!(RenderPlan::new(&w, &small(8, 8)).uses_tlas);
}

#[test]
fn shadowed_point_is_dark_and_lit_point_matches_lambert() {
    // A point light 2 above the floor's centre; a small occluder card at
    // height 1 shadows the centre. Camera straight down.
    let light = point_light(Vec3::new(0.0, 2.0, 0.0), 8.0);
    let mut scene = floor_scene(vec![light]);
    scene.materials.push(diffuse("card", Vec3::splat(0.5)));
    let c = 0.3;
    scene.meshes.push(quad(
        "card",
        [Vec3::new(-c, 1.0, c), Vec3::new(c, 1.0, c), Vec3::new(c, 1.0, -c), Vec3::new(-c, 1.0, -c)],
        1,
    ));
    // The card hangs below the camera: move the camera beside the light so it sees the floor.
    scene.instances.push(Instance { mesh: 1, transform: Affine3A::IDENTITY, name: "card".into() });
    scene.cameras[0] =
        Camera::look_at("side", Vec3::new(0.0, 0.5, 3.0), Vec3::new(0.0, 0.0, 0.0), Vec3::Y, 60f32.to_radians());
    let w = world(scene);
    let settings = small(64, 64);
    let mut f = Frame::new(64, 64);
    render(&w, &w.scene.cameras[0], &settings, &mut f);
    // The image centre looks at the floor's origin, in the card's shadow:
    // only the ambient term remains.
    let ambient = 0.8 * raypack::render::shade::AMBIENT;
    let centre = pixel(&f, 32, 32);
    assert!((centre.x - ambient).abs() < 1e-3, "shadowed {centre} vs ambient {ambient}");

    // Without the card the same point is lit: E = I / d^2 at normal incidence,
    // diffuse = albedo / pi * E, plus ambient and a (view-dependent) highlight.
    let w = world(floor_scene(vec![point_light(Vec3::new(0.0, 2.0, 0.0), 8.0)]));
    let cam = Camera::look_at("side", Vec3::new(0.0, 0.5, 3.0), Vec3::ZERO, Vec3::Y, 60f32.to_radians());
    render(&w, &cam, &settings, &mut f);
    let lit = pixel(&f, 32, 32);
    let lambert = 0.8 / std::f32::consts::PI * 8.0 / 4.0 + ambient;
    assert!(lit.x >= lambert * 0.999 && lit.x < lambert * 1.2, "lit {lit} vs lambert {lambert}");
}

#[test]
fn mirror_shows_the_emitter_behind_the_camera() {
    // A mirror at z = 0 facing +z; behind the camera (z = 4) a red emitter
    // facing -z. No lights: the mirror pixel is F0 * emission exactly.
    let mut scene = Scene { name: "mirror".into(), lights_from_file: true, ..Default::default() };
    scene.materials.push(Material {
        name: "mirror".into(),
        base_color: Vec4::new(0.9, 0.9, 0.9, 1.0),
        metallic: 1.0,
        roughness: 0.0,
        ..Material::default()
    });
    scene.materials.push(Material {
        name: "red light".into(),
        base_color: Vec4::new(0.0, 0.0, 0.0, 1.0),
        emissive: Vec3::new(1.0, 0.0, 0.0),
        metallic: 0.0,
        ..Material::default()
    });
    let s = 3.0;
    scene.meshes.push(quad(
        "mirror",
        [Vec3::new(-s, -s, 0.0), Vec3::new(s, -s, 0.0), Vec3::new(s, s, 0.0), Vec3::new(-s, s, 0.0)],
        0,
    ));
    let e = 50.0;
    scene.meshes.push(quad(
        "emitter",
        [Vec3::new(-e, -e, 6.0), Vec3::new(-e, e, 6.0), Vec3::new(e, e, 6.0), Vec3::new(e, -e, 6.0)],
        1,
    ));
    for m in 0..2 {
        scene.instances.push(Instance { mesh: m, transform: Affine3A::IDENTITY, name: format!("{m}") });
    }
    let w = world(scene);
    let cam = Camera::look_at("c", Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y, 30f32.to_radians());
    let settings = small(16, 16);
    let mut f = Frame::new(16, 16);
    let stats = render(&w, &cam, &settings, &mut f);
    assert!(stats.rays[RayKind::Reflection.index()] > 0);
    let p = pixel(&f, 8, 8);
    assert!((p - Vec3::new(0.9, 0.0, 0.0)).length() < 1e-3, "mirror pixel {p}");
}

#[test]
fn renders_are_deterministic_across_runs_and_thread_counts() {
    let w = world(default_scene());
    let settings = small(96, 54);
    let cam = w.scene.cameras[0].clone();
    let mut a = Frame::new(96, 54);
    render(&w, &cam, &settings, &mut a);
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let mut b = Frame::new(96, 54);
    one.install(|| render(&w, &cam, &settings, &mut b));
    assert_eq!(a, b);
    let odd_tiles = RenderSettings { tile_size: 7, ..settings };
    let mut c = Frame::new(96, 54);
    render(&w, &cam, &odd_tiles, &mut c);
    assert_eq!(a, c, "tile size changes nothing");
}

/// Compares with a stored PNG (sRGB8): at most 0.5 % of pixels may differ by
/// more than 2 levels (libm differences across machines), none by more than 64.
/// `RAYPACK_BLESS=1` rewrites the reference.
fn check_golden(name: &str, frame: &Frame) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden").join(name);
    let rgba = frame.to_rgba8(1.0);
    if std::env::var_os("RAYPACK_BLESS").is_some() {
        image::save_buffer(&path, &rgba, frame.width, frame.height, image::ColorType::Rgba8).unwrap();
        return;
    }
    let golden = image::open(&path).unwrap_or_else(|e| panic!("{}: {e} (RAYPACK_BLESS=1 writes it)", path.display()));
    let golden = golden.to_rgba8();
    assert_eq!((golden.width(), golden.height()), (frame.width, frame.height));
    let mut off = 0usize;
    let mut worst = 0u8;
    for (a, b) in rgba.chunks_exact(4).zip(golden.as_raw().chunks_exact(4)) {
        let d = (0..3).map(|i| a[i].abs_diff(b[i])).max().unwrap();
        worst = worst.max(d);
        off += (d > 2) as usize;
    }
    let n = (frame.width * frame.height) as usize;
    assert!(off * 200 <= n && worst <= 64, "{name}: {off} of {n} pixels differ, worst by {worst}");
}

#[test]
fn golden_default_scene() {
    let w = world(default_scene());
    let settings = small(160, 90);
    let mut f = Frame::new(160, 90);
    render(&w, &w.scene.cameras[0], &settings, &mut f);
    check_golden("default_160x90.png", &f);
}

/// Needs the shared scene DamagedHelmet (a missing one fails the test;
/// `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn golden_damaged_helmet() {
    let Some(path) = resources::scene_file("DamagedHelmet/glTF-Binary/DamagedHelmet.glb") else { return };
    let scene = raypack::scene::load(&path, &Default::default()).expect("DamagedHelmet loads");
    let w = world(scene);
    let cam = Camera::framing(&w.scene.bounds());
    let settings = small(96, 96);
    let mut f = Frame::new(96, 96);
    render(&w, &cam, &settings, &mut f);
    check_golden("damaged_helmet_96.png", &f);
}
