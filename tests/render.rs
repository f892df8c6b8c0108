//! Rendering tests: the render plan's skips (proved by ray counts),
//! analytic images, determinism, and golden images.

mod resources;

use std::path::Path;

use glam::{Affine3A, Vec2, Vec3, Vec4};
use raypack::accel::BuildSettings;
use raypack::render::shade::AMBIENT;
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

/// Side of the square regions the golden comparison bounds separately.
const GOLDEN_REGION: u32 = 16;
/// Per region, pixels that may differ from the golden by more than
/// `GOLDEN_LEVELS` (8-bit sRGB levels): isolated pixels whose ray meets
/// another triangle at an edge, or libm differences across machines,
/// change a pixel here and there; a lost or moved shadow, highlight or
/// reflection changes a connected patch of them.
const GOLDEN_PER_REGION: usize = 3;
const GOLDEN_LEVELS: u8 = 2;
/// Over the whole image, at most this share of pixels may differ by more
/// than `GOLDEN_LEVELS`.
const GOLDEN_SHARE: f64 = 0.005;

/// Compares with a stored PNG (sRGB8): a change detector for the whole
/// renderer (the analytic tests below check correctness). Fails when more
/// than `GOLDEN_SHARE` of the pixels, or more than `GOLDEN_PER_REGION` in
/// any 16x16 region, differ by more than `GOLDEN_LEVELS`.
///
/// `RAYPACK_BLESS=1` writes the new image, then compares it with the old
/// one all the same: a bless run that changes the image fails (saying the
/// file was rewritten), so a blessed regression cannot pass unnoticed; the
/// next run compares with the new file.
fn check_golden(name: &str, frame: &Frame) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden").join(name);
    let rgba = frame.to_rgba8(1.0);
    let golden = image::open(&path).map(|g| g.to_rgba8());
    let bless = std::env::var_os("RAYPACK_BLESS").is_some();
    if bless {
        image::save_buffer(&path, &rgba, frame.width, frame.height, image::ColorType::Rgba8).unwrap();
    }
    let golden = match golden {
        Ok(g) => g,
        Err(_) if bless => return,
        Err(e) => panic!("{}: {e} (RAYPACK_BLESS=1 writes it)", path.display()),
    };
    let blessed = if bless { " (RAYPACK_BLESS: the new image was written; run again to compare with it)" } else { "" };
    assert_eq!((golden.width(), golden.height()), (frame.width, frame.height), "{name}{blessed}");
    let (w, h) = (frame.width, frame.height);
    let regions_x = w.div_ceil(GOLDEN_REGION);
    let mut per_region = vec![0usize; (regions_x * h.div_ceil(GOLDEN_REGION)) as usize];
    let mut off = 0usize;
    let mut worst = 0u8;
    for (i, (a, b)) in rgba.chunks_exact(4).zip(golden.as_raw().chunks_exact(4)).enumerate() {
        let d = (0..3).map(|c| a[c].abs_diff(b[c])).max().unwrap();
        worst = worst.max(d);
        if d > GOLDEN_LEVELS {
            off += 1;
            let (x, y) = (i as u32 % w, i as u32 / w);
            per_region[((y / GOLDEN_REGION) * regions_x + x / GOLDEN_REGION) as usize] += 1;
        }
    }
    let n = (w * h) as usize;
    let (r, most) = per_region.iter().enumerate().max_by_key(|(_, c)| **c).map_or((0, 0), |(r, c)| (r, *c));
    assert!(
        off as f64 <= GOLDEN_SHARE * n as f64 && most <= GOLDEN_PER_REGION,
        "{name}: {off} of {n} pixels differ by more than {GOLDEN_LEVELS} levels (worst by {worst}); {most} of them in the {GOLDEN_REGION}-pixel region at ({}, {}) (at most {GOLDEN_PER_REGION} per region){blessed}",
        (r as u32 % regions_x) * GOLDEN_REGION,
        (r as u32 / regions_x) * GOLDEN_REGION
    );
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

// ---------------------------------------------------------------- analytic goldens
//
// Scenes built here, whose images are computed independently in f64: the
// renderer's documented model (tiles.rs `shade`, shade.rs: emission +
// ambient; per light Lambert diffuse + normalised Blinn-Phong weighted by
// Schlick, point lights falling off as 1 / d^2, visible only without an
// occluder; mirrors and glass spawn Schlick-weighted reflection and
// refraction rays up to `max_depth`, paths lighter than MIN_WEIGHT end; a
// miss sees the sky gradient) applied to the exact f64 intersections with
// the same triangles. Every pixel is compared, except where the f64 image
// itself is discontinuous within a hundredth of a pixel (silhouettes,
// shadow and terminator edges, where an f32 ray may legitimately land on
// either side); those are counted and capped.

/// Per pixel: |rendered - expected| <= REL * max channel of expected + ABS.
/// The renderer computes in f32 (~1e-7 relative per operation, amplified
/// most by the mirror's highlight (n.h)^4096); measured worst: 6e-5
/// relative (mirror), ~1e-6 elsewhere. A lost ambient term, shadow,
/// highlight or bounce is 1e-2 or more.
const ANALYTIC_REL: f64 = 5e-4;
const ANALYTIC_ABS: f64 = 2e-5;
/// Pixels at a discontinuity of the f64 image, skipped, as a share at most.
const ANALYTIC_MAX_SKIPPED: f64 = 0.08;
/// Mirrors `tiles::MIN_WEIGHT`: lighter paths are not traced.
const MIN_WEIGHT: f64 = 1e-3;

struct Tri64 {
    v: [glam::DVec3; 3],
    /// Vertex normals (the geometric normal when the mesh has none).
    n: [glam::DVec3; 3],
    material: usize,
}

/// The f64 model of a scene made of identity instances without textures.
struct Analytic<'a> {
    scene: &'a Scene,
    settings: RenderSettings,
    tris: Vec<Tri64>,
    reflection_rays: bool,
    refraction_rays: bool,
}

impl<'a> Analytic<'a> {
    fn new(scene: &'a Scene, settings: RenderSettings) -> Analytic<'a> {
        let mut tris = Vec::new();
        for inst in &scene.instances {
            assert_eq!(inst.transform, Affine3A::IDENTITY, "the analytic model takes identity instances");
            let m = &scene.meshes[inst.mesh as usize];
            for (k, t) in m.triangles.iter().enumerate() {
                let v = t.map(|i| m.positions[i as usize].as_dvec3());
                let ng = (v[1] - v[0]).cross(v[2] - v[0]).normalize();
                let n = if m.normals.is_empty() { [ng; 3] } else { t.map(|i| m.normals[i as usize].as_dvec3()) };
                tris.push(Tri64 { v, n, material: m.triangle_materials[k] as usize });
            }
        }
        let transmits = scene.materials.iter().any(|m| m.transmission > 0.0);
        let mirrors = scene.materials.iter().any(|m| raypack::render::plan::is_possible_mirror(m, &settings));
        let deep = settings.max_depth > 0;
        let reflection_rays = deep && settings.reflections && (mirrors || transmits);
        let refraction_rays = deep && settings.refractions && transmits;
        Analytic { scene, settings, tris, reflection_rays, refraction_rays }
    }

    /// Closest hit in (tmin, tmax): (t, triangle, barycentrics of v1 and v2).
    fn closest(&self, o: glam::DVec3, d: glam::DVec3, tmin: f64, tmax: f64) -> Option<(f64, usize, f64, f64)> {
        let mut best: Option<(f64, usize, f64, f64)> = None;
        for (k, tri) in self.tris.iter().enumerate() {
            let (e1, e2) = (tri.v[1] - tri.v[0], tri.v[2] - tri.v[0]);
            let p = d.cross(e2);
            let det = e1.dot(p);
            if det == 0.0 {
                continue;
            }
            let s = o - tri.v[0];
            let u = s.dot(p) / det;
            let q = s.cross(e1);
            let v = d.dot(q) / det;
            let t = e2.dot(q) / det;
            if u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t > tmin && t < tmax && best.is_none_or(|b| t < b.0) {
                best = Some((t, k, u, v));
            }
        }
        best
    }

    fn camera_ray(&self, cam: &Camera, px: f64, py: f64) -> (glam::DVec3, glam::DVec3) {
        let (w, h) = (self.settings.width as f64, self.settings.height as f64);
        let (sx, sy) = (2.0 * px / w - 1.0, 1.0 - 2.0 * py / h);
        let tan = (0.5 * cam.yfov as f64).tan();
        let d = cam.forward.as_dvec3() + cam.right().as_dvec3() * (sx * tan * w / h) + cam.up.as_dvec3() * (sy * tan);
        (cam.position.as_dvec3(), d.normalize())
    }

    /// Radiance along the unit direction `d` from `o`, for a path of
    /// accumulated `weight` at `depth` bounces.
    fn radiance(&self, o: glam::DVec3, d: glam::DVec3, weight: glam::DVec3, depth: u32) -> glam::DVec3 {
        use glam::DVec3;
        let scale = 1e-9 * (1.0 + o.abs().max_element());
        let Some((t, k, u, v)) = self.closest(o, d, if depth == 0 { 0.0 } else { scale }, f64::INFINITY) else {
            let s = 0.5 * (d.y + 1.0);
            return DVec3::new(0.60, 0.62, 0.66).lerp(DVec3::new(0.22, 0.38, 0.70), s);
        };
        let tri = &self.tris[k];
        let m = &self.scene.materials[tri.material];
        let p = o + d * t;
        let mut ng = (tri.v[1] - tri.v[0]).cross(tri.v[2] - tri.v[0]).normalize();
        let mut ns = (tri.n[0] * (1.0 - u - v) + tri.n[1] * u + tri.n[2] * v).normalize();
        let front = ng.dot(d) < 0.0;
        if !front {
            ng = -ng;
        }
        if ns.dot(d) > 0.0 {
            ns = -ns;
        }
        let albedo = m.base_color.truncate().as_dvec3();
        if m.unlit {
            return albedo;
        }
        let (metallic, roughness) = (m.metallic.clamp(0.0, 1.0) as f64, m.roughness.clamp(0.0, 1.0) as f64);
        let (ior, transmission) = (m.ior as f64, m.transmission as f64);
        let refracts = self.refraction_rays && transmission > 0.0;
        let view = -d;
        let f0 = DVec3::splat(((ior - 1.0) / (ior + 1.0)).powi(2)).lerp(albedo, metallic);
        let schlick = |cos: f64| f0 + (DVec3::ONE - f0) * (1.0 - cos.clamp(0.0, 1.0)).powi(5);
        let diffuse_weight = 1.0 - transmission;
        let mut out = m.emissive.as_dvec3() + albedo * ((1.0 - metallic) * diffuse_weight * AMBIENT as f64);
        for light in &self.scene.lights {
            assert_eq!(light.kind, LightKind::Point, "the analytic model has point lights");
            let to = light.position.as_dvec3() - p;
            let dist = to.length();
            let l = to / dist;
            let (ndl, gdl) = (ns.dot(l), ng.dot(l));
            if ndl <= 0.0 || gdl <= 0.0 {
                continue;
            }
            let diffuse = albedo * ((1.0 - metallic) * diffuse_weight / std::f64::consts::PI);
            let h = (l + view).normalize();
            let alpha = (roughness * roughness).max(1e-3);
            let shininess = (2.0 / (alpha * alpha) - 2.0).clamp(1.0, 4096.0);
            let spec = schlick(h.dot(view))
                * ((shininess + 8.0) / (8.0 * std::f64::consts::PI) * ns.dot(h).max(0.0).powf(shininess));
            let lit = self.closest(p, l, scale * (1.0 + p.abs().max_element()), dist).is_none();
            if lit {
                out += light.intensity.as_dvec3() / (dist * dist) * (diffuse + spec) * ndl;
            }
        }
        if depth >= self.settings.max_depth {
            return out;
        }
        let fresnel = schlick(view.dot(ns));
        let mirror = self.reflection_rays
            && raypack::render::plan::is_possible_mirror(m, &self.settings)
            && metallic >= self.settings.mirror_metallic_min as f64
            && roughness <= self.settings.mirror_roughness_max as f64;
        let mut reflect_weight = if mirror || (refracts && self.reflection_rays) { fresnel } else { DVec3::ZERO };
        if refracts {
            let eta = if front { 1.0 / ior } else { ior };
            let tw = (DVec3::ONE - fresnel) * transmission * albedo;
            let cos_i = -d.dot(ns);
            let k = 1.0 - eta * eta * (1.0 - cos_i * cos_i);
            let refracted = (k >= 0.0).then(|| (eta * d + (eta * cos_i - k.sqrt()) * ns).normalize());
            match refracted {
                Some(r) if r.dot(ng) < 0.0 => {
                    if (weight * tw).max_element() >= MIN_WEIGHT {
                        out += tw * self.radiance(p, r, weight * tw, depth + 1);
                    }
                }
                _ => reflect_weight += (DVec3::ONE - fresnel) * transmission,
            }
        }
        if reflect_weight.max_element() > 0.0 && self.reflection_rays {
            let r = d - 2.0 * d.dot(ns) * ns;
            let r = if r.dot(ng) > 0.0 { r.normalize() } else { (d - 2.0 * d.dot(ng) * ng).normalize() };
            if (weight * reflect_weight).max_element() >= MIN_WEIGHT {
                out += reflect_weight * self.radiance(p, r, weight * reflect_weight, depth + 1);
            }
        }
        out
    }

    /// The f64 value of a pixel, or None where the image is discontinuous
    /// within a hundredth of a pixel of its centre.
    fn pixel(&self, cam: &Camera, x: u32, y: u32) -> Option<glam::DVec3> {
        let at = |dx: f64, dy: f64| {
            let (o, d) = self.camera_ray(cam, x as f64 + 0.5 + dx, y as f64 + 0.5 + dy);
            self.radiance(o, d, glam::DVec3::ONE, 0)
        };
        let c = at(0.0, 0.0);
        let e = 0.01;
        let tol = 10.0 * (ANALYTIC_REL * c.max_element() + ANALYTIC_ABS);
        [(e, 0.0), (-e, 0.0), (0.0, e), (0.0, -e)]
            .iter()
            .all(|&(dx, dy)| (at(dx, dy) - c).abs().max_element() <= tol)
            .then_some(c)
    }
}

/// Renders `scene` from its first camera and compares every pixel with the
/// f64 model; returns (compared, skipped). `must_show` names regions
/// (by material) that must cover at least 5% of the compared pixels, so the
/// scene really shows what it is meant to test.
fn check_analytic(name: &str, scene: Scene, w: u32, h: u32, must_show: &[&str]) -> Shown {
    let settings = small(w, h);
    let world = world(scene);
    let cam = world.scene.cameras[0].clone();
    let mut frame = Frame::new(w, h);
    render(&world, &cam, &settings, &mut frame);
    let model = Analytic::new(&world.scene, settings.clone());
    use rayon::prelude::*;
    let expected: Vec<Option<glam::DVec3>> =
        (0..w * h).into_par_iter().map(|i| model.pixel(&cam, i % w, i / w)).collect();
    let (mut compared, mut skipped, mut worst) = (0, 0, (0.0f64, 0u32));
    let mut bad = Vec::new();
    for (i, e) in expected.iter().enumerate() {
        let Some(e) = e else {
            skipped += 1;
            continue;
        };
        compared += 1;
        let got = frame.pixels[i].as_dvec3();
        let tol = ANALYTIC_REL * e.max_element() + ANALYTIC_ABS;
        let err = (got - *e).abs().max_element();
        if err / tol > worst.0 {
            worst = (err / tol, i as u32);
        }
        if err > tol && bad.len() < 5 {
            bad.push(format!("pixel ({}, {}): rendered {got}, expected {e}", i as u32 % w, i as u32 / w));
        }
    }
    assert!(bad.is_empty(), "{name}: pixels off the closed form: {}", bad.join("; "));
    let n = (w * h) as usize;
    assert!(
        skipped as f64 <= ANALYTIC_MAX_SKIPPED * n as f64,
        "{name}: {skipped} of {n} pixels at discontinuities (cap {ANALYTIC_MAX_SKIPPED})"
    );
    // Which material each compared pixel's primary ray meets, in f64.
    for region in must_show {
        let mat = world.scene.materials.iter().position(|m| m.name == *region).unwrap();
        let count = (0..w * h)
            .filter(|&i| expected[i as usize].is_some())
            .filter(|&i| {
                let (o, d) = model.camera_ray(&cam, (i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                model.closest(o, d, 0.0, f64::INFINITY).is_some_and(|(_, k, _, _)| model.tris[k].material == mat)
            })
            .count();
        assert!(count * 20 >= compared, "{name}: only {count} of {compared} compared pixels show {region}");
    }
    // Compared pixels whose primary hit does not see a light: shadows.
    let shadowed = (0..w * h)
        .filter(|&i| expected[i as usize].is_some())
        .filter(|&i| {
            let (o, d) = model.camera_ray(&cam, (i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            model.closest(o, d, 0.0, f64::INFINITY).is_some_and(|(t, _, _, _)| {
                let p = o + d * t;
                world.scene.lights.iter().any(|l| {
                    let to = l.position.as_dvec3() - p;
                    let dist = to.length();
                    model.closest(p, to / dist, 1e-9 * (1.0 + p.abs().max_element()), dist).is_some()
                })
            })
        })
        .count();
    println!(
        "{name}: {compared} pixels within {ANALYTIC_REL} x value + {ANALYTIC_ABS} of the closed form (worst {:.2} of the tolerance at pixel {}), {skipped} skipped at discontinuities, {shadowed} in a shadow",
        worst.0, worst.1
    );
    Shown { compared, shadowed }
}

/// What an analytic image compared: pixels, and those of them in a shadow.
struct Shown {
    compared: usize,
    shadowed: usize,
}

/// A UV sphere with exact unit normals as vertex normals.
fn sphere(name: &str, centre: Vec3, radius: f32, segments: u32, rings: u32, material: u32) -> Mesh {
    let mut positions = Vec::new();
    let mut normals = Vec::new();
    for r in 0..=rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..=segments {
            let phi = 2.0 * std::f32::consts::PI * s as f32 / segments as f32;
            let n = Vec3::new(theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin());
            positions.push(centre + n * radius);
            normals.push(n);
        }
    }
    let mut triangles = Vec::new();
    let row = segments + 1;
    for r in 0..rings {
        for s in 0..segments {
            let (a, b, c, d) = (r * row + s, r * row + s + 1, (r + 1) * row + s, (r + 1) * row + s + 1);
            if r != 0 {
                triangles.push([a, b, c]);
            }
            if r != rings - 1 {
                triangles.push([b, d, c]);
            }
        }
    }
    let n = triangles.len();
    Mesh {
        name: name.into(),
        positions,
        normals,
        uvs: vec![],
        colors: vec![],
        triangles,
        triangle_materials: vec![material; n],
    }
}

fn glossy(name: &str, rgb: Vec3, roughness: f32) -> Material {
    Material { roughness, ..diffuse(name, rgb) }
}

#[test]
fn analytic_plane_under_a_point_light() {
    let mut scene = floor_scene(vec![point_light(Vec3::new(0.7, 2.0, -0.4), 8.0)]);
    scene.materials[0].name = "floor".into();
    scene.cameras[0] = Camera::look_at("c", Vec3::new(0.0, 3.0, 4.0), Vec3::ZERO, Vec3::Y, 60f32.to_radians());
    check_analytic("plane", scene, 64, 48, &["floor"]);
}

#[test]
fn analytic_lit_sphere_with_its_shadow() {
    let mut scene = floor_scene(vec![point_light(Vec3::new(2.5, 3.5, -1.0), 30.0)]);
    scene.materials[0].name = "floor".into();
    scene.materials.push(glossy("sphere", Vec3::new(0.8, 0.3, 0.2), 0.4));
    scene.meshes.push(sphere("sphere", Vec3::new(0.0, 1.0, 0.0), 1.0, 48, 24, 1));
    scene.instances.push(Instance { mesh: 1, transform: Affine3A::IDENTITY, name: "sphere".into() });
    scene.cameras[0] =
        Camera::look_at("c", Vec3::new(0.5, 2.5, 5.0), Vec3::new(0.0, 0.6, 0.0), Vec3::Y, 55f32.to_radians());
    let shown = check_analytic("lit sphere", scene, 64, 48, &["floor", "sphere"]);
    // The sphere's shadow (and its own unlit side, hidden from the light by
    // itself) is in view: a renderer that loses shadows fails above.
    assert!(shown.shadowed * 20 >= shown.compared, "{} of {} pixels in shadow", shown.shadowed, shown.compared);
}

#[test]
fn analytic_mirror_reflects_the_lit_floor() {
    let mut scene = floor_scene(vec![point_light(Vec3::new(0.5, 2.5, 1.0), 10.0)]);
    scene.materials[0].name = "floor".into();
    scene.materials.push(Material {
        name: "mirror".into(),
        base_color: Vec4::new(0.9, 0.85, 0.8, 1.0),
        metallic: 1.0,
        roughness: 0.0,
        ..Material::default()
    });
    let (x, y) = (2.0, 2.5);
    scene.meshes.push(quad(
        "mirror",
        [Vec3::new(-x, 0.0, -2.0), Vec3::new(x, 0.0, -2.0), Vec3::new(x, y, -2.0), Vec3::new(-x, y, -2.0)],
        1,
    ));
    scene.instances.push(Instance { mesh: 1, transform: Affine3A::IDENTITY, name: "mirror".into() });
    scene.cameras[0] =
        Camera::look_at("c", Vec3::new(-0.6, 1.6, 3.5), Vec3::new(0.0, 0.9, -2.0), Vec3::Y, 60f32.to_radians());
    check_analytic("mirror", scene, 64, 48, &["floor", "mirror"]);
}

#[test]
fn analytic_glass_slab_in_front_of_the_sky() {
    let mut scene = Scene { name: "slab".into(), lights_from_file: true, ..Default::default() };
    scene.materials.push(Material {
        name: "glass".into(),
        base_color: Vec4::new(0.95, 0.97, 1.0, 1.0),
        metallic: 0.0,
        roughness: 0.0,
        transmission: 1.0,
        ior: 1.5,
        ..Material::default()
    });
    // Two faces of a slab 0.4 thick, tilted so the rays cross it obliquely.
    let (s, t) = (30.0, 0.4);
    let tilt = Affine3A::from_rotation_x(0.5) * Affine3A::from_rotation_y(0.3);
    let face = |z: f32, flip: bool| {
        let c = [Vec3::new(-s, -s, z), Vec3::new(s, -s, z), Vec3::new(s, s, z), Vec3::new(-s, s, z)]
            .map(|p| tilt.transform_point3(p));
        quad(if flip { "back" } else { "front" }, if flip { [c[0], c[3], c[2], c[1]] } else { c }, 0)
    };
    scene.meshes.push(face(0.0, false));
    scene.meshes.push(face(-t, true));
    for m in 0..2 {
        scene.instances.push(Instance { mesh: m, transform: Affine3A::IDENTITY, name: format!("{m}") });
    }
    scene.cameras.push(Camera::look_at("c", Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y, 50f32.to_radians()));
    check_analytic("glass slab", scene, 48, 36, &["glass"]);
}
