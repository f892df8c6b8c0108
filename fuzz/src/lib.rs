//! What the fuzz targets run, as plain functions (so a finding can be
//! replayed from a test or a debugger): each panics on a violated
//! invariant and returns normally otherwise.

use glam::{Affine3A, Vec3};
use raypack::accel::traverse::{trace_closest, trace_occluded};
use raypack::accel::triangle::{intersect, RayPre};
use raypack::accel::{Accel, BuildSettings, Hit, Ray};
use raypack::geom::is_degenerate;
use raypack::render::{Mode, World};
use raypack::scene::{Instance, Material, Mesh, Scene};

/// Reads little-endian f32s and bytes from the fuzz input, then zeros.
pub struct Input<'a> {
    data: &'a [u8],
}

impl<'a> Input<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Input { data }
    }
    pub fn byte(&mut self) -> u8 {
        let (b, rest) = self.data.split_first().map_or((0, &[][..]), |(b, r)| (*b, r));
        self.data = rest;
        b
    }
    pub fn f32(&mut self) -> f32 {
        f32::from_le_bytes([self.byte(), self.byte(), self.byte(), self.byte()])
    }
    pub fn vec3(&mut self) -> Vec3 {
        Vec3::new(self.f32(), self.f32(), self.f32())
    }
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

/// glTF import from bytes must return Ok or Err, never panic (the importer
/// turns internal panics into an "internal error" Err, which counts as a
/// finding here), and whatever it returns must build and trace.
pub fn gltf_import(data: &[u8]) {
    match raypack::scene::load_from_bytes(data, None, "fuzz.glb", &Default::default()) {
        Ok(scene) => {
            let world = World::new(scene, &BuildSettings::fast());
            check_accel(&world, &BuildSettings::fast());
            let b = world.accel.bounds();
            let c = if b.is_empty() { Vec3::ZERO } else { b.center() };
            let rays: Vec<Ray> = (0..16)
                .map(|i| {
                    let d = Vec3::new((i as f32).sin(), (i as f32 * 0.7).cos(), 0.3);
                    Ray::new(c - d * 10.0, d, 0.0, f32::INFINITY)
                })
                .collect();
            compare_modes(&world.accel, &rays);
        }
        Err(e) => assert!(!e.reason.contains("internal error"), "importer panicked: {e}"),
    }
}

/// A scene from fuzz bytes: a header byte of build settings, triangles as
/// 9 floats each, then instances as 12 floats each (a 3x4 matrix).
pub fn scene_from(input: &mut Input, max_tris: usize) -> (Scene, BuildSettings) {
    let settings = BuildSettings {
        bins: 2 + (input.byte() % 31) as usize,
        max_leaf_size: 1 + (input.byte() % 20) as usize,
        ..Default::default()
    };
    let ntris = (input.byte() as usize * 4).min(max_tris);
    let ninst = (input.byte() % 8) as usize;
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    for i in 0..ntris {
        if input.is_empty() {
            break;
        }
        for _ in 0..3 {
            positions.push(input.vec3());
        }
        triangles.push([3 * i as u32, 3 * i as u32 + 1, 3 * i as u32 + 2]);
    }
    let n = triangles.len();
    let mesh = Mesh { name: "fuzz".into(), positions, triangles, triangle_materials: vec![0; n], ..Default::default() };
    let mut instances = vec![Instance { mesh: 0, transform: Affine3A::IDENTITY, name: "0".into() }];
    for i in 0..ninst {
        instances.push(Instance { mesh: 0, transform: affine_from(input), name: format!("{}", i + 1) });
    }
    let scene = Scene {
        meshes: vec![mesh],
        instances,
        materials: vec![Material::default()],
        lights_from_file: true,
        ..Default::default()
    };
    (scene, settings)
}

/// A 3x4 matrix of 12 floats.
fn affine_from(input: &mut Input) -> Affine3A {
    let cols = [input.vec3(), input.vec3(), input.vec3(), input.vec3()];
    Affine3A::from_cols(cols[0].into(), cols[1].into(), cols[2].into(), cols[3].into())
}

/// Tree invariants of every BLAS and the TLAS (`Blas::validate`, `Tlas::validate`).
pub fn check_accel(world: &World, settings: &BuildSettings) {
    let (scene, accel) = (&world.scene, &world.accel);
    for (mesh, blas) in scene.meshes.iter().zip(&accel.blases) {
        let valid = (0..mesh.triangles.len())
            .filter(|&i| {
                let [a, b, c] = mesh.triangle(i);
                !is_degenerate(a, b, c)
            })
            .count();
        assert_eq!(blas.triangles.len(), valid, "every non-degenerate triangle once");
        let mut ids = blas.primitive_ids.clone();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), valid);
        blas.validate(settings).unwrap_or_else(|e| panic!("BLAS: {e}"));
    }
    accel.tlas.validate(&accel.instances, settings).unwrap_or_else(|e| panic!("TLAS: {e}"));
}

/// Every mode gives the same answers (bit for bit).
pub fn compare_modes(accel: &Accel, rays: &[Ray]) -> (Vec<Hit>, Vec<bool>) {
    let mut first: Option<(Vec<Hit>, Vec<bool>)> = None;
    for mode in Mode::ALL {
        let mut hits = vec![Hit::MISS; rays.len()];
        let mut occ = vec![false; rays.len()];
        trace_closest(accel, mode, rays, &mut hits, None);
        trace_occluded(accel, mode, rays, &mut occ, None);
        if let Some((h0, o0)) = &first {
            for i in 0..rays.len() {
                let same = hits[i].t.to_bits() == h0[i].t.to_bits()
                    && hits[i].instance == h0[i].instance
                    && hits[i].primitive == h0[i].primitive;
                assert!(same && occ[i] == o0[i], "{mode:?} differs on {:?}", rays[i]);
            }
        } else {
            first = Some((hits, occ));
        }
    }
    first.expect("at least one mode")
}

/// BVH build from arbitrary triangles and instance transforms; then the
/// instances move to the arbitrary transforms the rest of the input gives
/// (`World::follow_instances`): the updated structure keeps the invariants
/// and has the instances of a fresh build of the moved scene (and its TLAS,
/// node for node, when the update rebuilt it); then the vertices move to
/// arbitrary positions and the BLAS is refitted (or rebuilt where a refit
/// is refused, `World::follow_scene`): the invariants hold (every
/// refitted box bounds its triangles), every mode gives the same answers,
/// and within the range where t means something (`scene_sane`) those of a
/// fresh build on rays through the moved vertices.
pub fn bvh_build(data: &[u8]) {
    let mut input = Input::new(data);
    let (scene, settings) = scene_from(&mut input, 1020);
    let mut world = World::new(scene, &settings);
    check_accel(&world, &settings);
    for inst in &mut world.scene.instances {
        if input.is_empty() {
            return;
        }
        inst.transform = affine_from(&mut input);
    }
    let u = world.follow_instances();
    check_accel(&world, &settings);
    let fresh = World::new(world.scene.clone(), &settings);
    if u.tlas_rebuilt {
        assert_eq!(format!("{:?}", world.accel.tlas.nodes), format!("{:?}", fresh.accel.tlas.nodes), "moved TLAS");
        assert_eq!(world.accel.tlas.instance_ids, fresh.accel.tlas.instance_ids);
    }
    assert_eq!(format!("{:?}", world.accel.instances), format!("{:?}", fresh.accel.instances), "moved instances");
    assert_eq!(world.accel.lone_instance, fresh.accel.lone_instance);
    let mut moved = world.scene.meshes[0].positions.clone();
    for p in &mut moved {
        if input.is_empty() {
            return;
        }
        *p = input.vec3();
    }
    world.scene.meshes[0].positions.clone_from(&moved);
    world.follow_scene(&[0]);
    check_accel(&world, &settings);
    let fresh = World::new(world.scene.clone(), &settings);
    let rays: Vec<Ray> = moved
        .iter()
        .take(64)
        .enumerate()
        .map(|(i, &p)| {
            let d = Vec3::new((i as f32).sin(), (i as f32 * 0.7).cos(), 0.3);
            Ray::new(p - d * 10.0, d, 0.0, f32::INFINITY)
        })
        .collect();
    let (a, b) = (compare_modes(&world.accel, &rays), compare_modes(&fresh.accel, &rays));
    if !scene_sane(&world) {
        return;
    }
    for (i, r) in rays.iter().enumerate() {
        let same = a.0[i].t.to_bits() == b.0[i].t.to_bits() && (a.0[i].instance, a.0[i].primitive) == (b.0[i].instance, b.0[i].primitive);
        assert!(same && a.1[i] == b.1[i], "refitted and fresh BVHs differ on {r:?}: {:?} vs {:?}", a.0[i], b.0[i]);
    }
}

/// Within 1e+-10 (0 allowed): where the triangle test's t means something
/// (see `traverse`).
fn sane(x: f32) -> bool {
    x == 0.0 || (x.abs() >= 1e-10 && x.abs() <= 1e10)
}

fn sane_v(v: Vec3) -> bool {
    sane(v.x) && sane(v.y) && sane(v.z)
}

/// The vertices and instance matrices are all `sane`.
fn scene_sane(world: &World) -> bool {
    world.scene.meshes[0].positions.iter().all(|&p| sane_v(p))
        && world.scene.instances.iter().all(|i| i.transform.to_cols_array().iter().all(|&x| sane(x)))
}

/// Traversal of arbitrary rays through an arbitrary scene equals the brute
/// force over all triangles (same triangle test, same tie-break).
pub fn traverse(data: &[u8]) {
    let mut input = Input::new(data);
    let (scene, settings) = scene_from(&mut input, 256);
    let world = World::new(scene, &settings);
    let accel = &world.accel;
    let mut rays = Vec::new();
    while !input.is_empty() && rays.len() < 64 {
        rays.push(Ray::new(input.vec3(), input.vec3(), input.f32(), input.f32()));
    }
    let (hits, occ) = compare_modes(accel, &rays);
    for (r, h) in rays.iter().zip(&hits) {
        assert!(!h.is_hit() || (h.t >= r.tmin && h.t <= r.tmax), "hit outside [tmin, tmax]: {r:?} {h:?}");
    }
    // Far outside unit scale the triangle test's products over/underflow
    // (a 2e26 direction next to a 4e-14 one shears by a denormal 2e-40) and
    // its t stops meaning anything (an underflowed numerator gives t = -0),
    // so BVH culling and the brute force may then disagree: compared only
    // when the ray, the instance matrices and the vertices stay within
    // 1e+-10, and t within 1e+-20 (findings kept in tests/fuzz_regressions.rs).
    let sane_t = |x: f32| x == 0.0 || x.is_infinite() || (x.abs() >= 1e-20 && x.abs() <= 1e20);
    let scene_sane = scene_sane(&world);
    let traced: Vec<u32> = accel.tlas.instance_ids.clone();
    let mesh = &world.scene.meshes[0];
    for (r, (h, o)) in rays.iter().zip(hits.iter().zip(&occ)) {
        let ray_sane = sane_v(r.origin) && sane_v(r.dir) && sane_t(r.tmin) && sane_t(r.tmax);
        if !(scene_sane && ray_sane) {
            continue;
        }
        let mut best = Hit { t: r.tmax, ..Hit::MISS };
        let mut any = false;
        if r.is_valid() {
            let mut ids = traced.clone();
            ids.sort_unstable();
            for inst in ids {
                let pre = RayPre::new(&accel.instances[inst as usize].to_object(r));
                for i in 0..mesh.triangles.len() {
                    let [a, b, c] = mesh.triangle(i);
                    if is_degenerate(a, b, c) {
                        continue;
                    }
                    if let Some(x) = intersect(&pre, a, b, c, r.tmax) {
                        any = true;
                        if x.t <= best.t && best.is_beaten_by(x.t, ((inst as u64) << 32) | i as u64) {
                            best = Hit { t: x.t, instance: inst, primitive: i as u32, u: x.u, v: x.v };
                        }
                    }
                }
            }
        }
        let expected = if best.is_hit() { best } else { Hit::MISS };
        assert!(
            h.t.to_bits() == expected.t.to_bits()
                && h.instance == expected.instance
                && h.primitive == expected.primitive,
            "closest {r:?}: traversal {h:?}, brute force {expected:?}"
        );
        assert_eq!(*o, any, "occlusion {r:?}");
    }
}
