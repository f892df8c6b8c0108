//! Motion: the shared animated glTF samples load and animate, a posed
//! world is the world a fresh build of the posed scene gives (same
//! instances; the same TLAS when it was rebuilt, a valid refitted one
//! otherwise; the same hits), the BVH invariants hold after every update,
//! and moving instances (random rigid, mirrored, near-singular and singular
//! transforms, frame after frame) trace like the brute force in every mode.
//! Deformation: skinned vertices (SimpleSkin, Fox) and morphed ones (a
//! synthetic file) against hand-computed values, refitted BLASes (binned
//! and SBVH) valid and traced like the brute force, bad skin data refused
//! or warned about, a still pose refitting nothing.
//!
//! Needs the shared scenes (`RAYPACK_SCENES`, else `../shared/scenes`): a
//! missing scene fails the test unless `RAYPACK_ALLOW_SKIP=1`.

mod common;

use glam::{Affine3A, DVec3, Mat3, Quat, Vec3};
use rayon::prelude::*;
use serde_json::{json, Value};

use common::gltf_bytes::embedded;
use common::*;
use raypack::accel::{BuildSettings, Builder, Ray};
use raypack::render::World;
use raypack::scene::procedural::{swarm_scene, SWARM_MOVERS};
use raypack::scene::{load_from_bytes, LoadError, LoadOptions, Scene};

/// Rays towards random surface points, from random points around them.
fn surface_rays(oracle: &Oracle, rng: &mut Rng, n: usize) -> Vec<Ray> {
    (0..n)
        .map(|_| {
            let p = oracle.surface_point(rng).expect("a scene with triangles");
            let o = p + rng.unit() * rng.range(0.5, 8.0);
            Ray::new(o, p - o, 0.0, f32::INFINITY)
        })
        .collect()
}

/// Every mode against the brute force on rays at the posed world's surfaces.
fn check_hits(what: &str, w: &World, rng: &mut Rng, n: usize) {
    let oracle = Oracle::new(w);
    if oracle.traced.is_empty() {
        return;
    }
    let rays = surface_rays(&oracle, rng, n);
    let want: Vec<_> = rays.par_iter().map(|r| oracle.closest(r)).collect();
    let want_occ: Vec<bool> = rays.par_iter().map(|r| oracle.occluded(r)).collect();
    for mode in raypack::render::Mode::ALL {
        let got = closest(&w.accel, mode, &rays);
        let occ = occluded(&w.accel, mode, &rays);
        for i in 0..rays.len() {
            assert!(
                same_hit(&got[i], &want[i]),
                "{what} {mode:?}: ray {:?} got {:?} want {:?}",
                rays[i],
                got[i],
                want[i]
            );
            assert_eq!(occ[i], want_occ[i], "{what} {mode:?}: occlusion of {:?}", rays[i]);
        }
    }
}

/// The posed world against a fresh build of its posed scene: the same
/// instances and shortcuts, the same TLAS leaves, and (when the update
/// rebuilt it) the same TLAS node for node.
fn assert_like_a_fresh_build(what: &str, w: &World, tlas_rebuilt: bool) {
    let fresh = World::new(w.scene.clone(), &w.accel.settings);
    let (a, b) = (&w.accel, &fresh.accel);
    if tlas_rebuilt {
        assert_eq!(format!("{:?}", a.tlas.nodes), format!("{:?}", b.tlas.nodes), "{what}: TLAS nodes");
        assert_eq!(a.tlas.instance_ids, b.tlas.instance_ids, "{what}: TLAS leaves");
    }
    let sorted = |ids: &[u32]| {
        let mut ids = ids.to_vec();
        ids.sort_unstable();
        ids
    };
    assert_eq!(sorted(&a.tlas.instance_ids), sorted(&b.tlas.instance_ids), "{what}: TLAS instances");
    assert_eq!(format!("{:?}", a.instances), format!("{:?}", b.instances), "{what}: instances");
    assert_eq!(a.lone_instance, b.lone_instance, "{what}: lone instance");
    assert_eq!(a.tlas_margin.to_bits(), b.tlas_margin.to_bits(), "{what}: TLAS margin");
    assert_eq!(a.tlas_depth_scale.to_bits(), b.tlas_depth_scale.to_bits(), "{what}: depth scale");
}

fn transforms(s: &Scene) -> Vec<Affine3A> {
    s.instances.iter().map(|i| i.transform).collect()
}

#[test]
fn shared_animated_samples_load_and_move() {
    // (file, animations, instances that move: the skinned Fox and
    // SimpleSkin deform, their instances stay at the identity)
    let samples = [
        ("AnimatedCube/glTF/AnimatedCube.gltf", &["animation_AnimatedCube"][..], 1),
        ("BoxAnimated/glTF-Binary/BoxAnimated.glb", &["animation 0"][..], 1),
        ("CesiumMilkTruck/glTF/CesiumMilkTruck.gltf", &["Wheels"][..], 2),
        ("Fox/glTF-Binary/Fox.glb", &["Survey", "Walk", "Run"][..], 0),
        ("SimpleSkin/glTF/SimpleSkin.gltf", &["animation 0"][..], 0),
    ];
    let mut rng = Rng::new(0xA11);
    let settings = BuildSettings::default();
    for (rel, names, moving) in samples {
        let Some(scene) = load_shared(rel) else { continue };
        let clips = scene.animations();
        assert_eq!(clips.iter().map(|c| c.0.as_str()).collect::<Vec<_>>(), names, "{rel}");
        assert!(clips.iter().all(|c| c.1 > 0.0), "{rel}: durations {clips:?}");
        let rest = transforms(&scene);
        let mut w = World::new(scene, &settings);
        let mut moved = vec![false; rest.len()];
        for (clip, (name, duration)) in clips.iter().enumerate() {
            for k in 0..5 {
                let t = duration * k as f32 / 5.0 + 0.013;
                let u = w.set_time(clip, t);
                for (m, (a, b)) in moved.iter_mut().zip(transforms(&w.scene).iter().zip(&rest)) {
                    *m |= a != b;
                }
                let changed = u.moved > 0 || u.reshaped > 0;
                assert_eq!(
                    u.tlas_rebuilt || u.tlas_refitted,
                    changed,
                    "{rel}: a TLAS update only when something moved"
                );
                let what = format!("{rel} {name} t={t}");
                check_accel(&what, &w, &settings);
                assert_like_a_fresh_build(&what, &w, u.tlas_rebuilt);
                check_hits(&what, &w, &mut rng, 500);
            }
        }
        assert_eq!(moved.iter().filter(|&&m| m).count(), moving, "{rel}: instances that move");
        println!("{rel}: {clips:?}, {moving} moving instance(s), {:?}", w.accel.updates);
    }
}

#[test]
fn the_truck_wheels_turn_about_their_axle_and_the_body_stays() {
    let Some(scene) = load_shared("CesiumMilkTruck/glTF/CesiumMilkTruck.gltf") else { return };
    let mut w = World::new(scene, &BuildSettings::default());
    let rest = transforms(&w.scene);
    w.set_time(0, 0.3125); // a quarter of the 1.25 s loop
    let now = transforms(&w.scene);
    let (still, turned): (Vec<usize>, Vec<usize>) = (0..rest.len()).partition(|&i| rest[i] == now[i]);
    assert_eq!((still.len(), turned.len()), (1, 2));
    for i in turned {
        // Rigid: the same linear part up to a rotation, translation kept
        // (the wheels spin in place).
        let (a, b) = (Mat3::from(rest[i].matrix3), Mat3::from(now[i].matrix3));
        let r = b * a.inverse();
        assert!((r * r.transpose() - Mat3::IDENTITY).abs_diff_eq(Mat3::ZERO, 1e-4), "a rotation: {r}");
        assert!((Vec3::from(now[i].translation) - Vec3::from(rest[i].translation)).length() < 1e-4);
        assert!(r.to_cols_array().iter().zip(Mat3::IDENTITY.to_cols_array()).any(|(x, y)| (x - y).abs() > 0.1));
    }
}

#[test]
fn the_swarm_rebuilds_its_tlas_and_traces_like_the_brute_force() {
    let settings = BuildSettings::default();
    let mut w = World::new(swarm_scene(), &settings);
    let mut rng = Rng::new(0x5A);
    for (k, t) in [0.0f32, 0.5, 7.25].into_iter().enumerate() {
        let u = w.set_time(0, t);
        assert_eq!(u.moved, if k == 0 { 0 } else { SWARM_MOVERS }, "t={t}");
        w.accel.tlas.validate(&w.accel.instances, &settings).unwrap();
        assert_like_a_fresh_build(&format!("swarm t={t}"), &w, u.tlas_rebuilt);
        // The brute force tests all 7M instanced triangles per ray: few rays
        // (tests/packets.rs compares every mode on many more).
        check_hits(&format!("swarm t={t}"), &w, &mut rng, 40);
    }
    let tlas_updates = |w: &World| w.accel.updates.tlas_rebuilds + w.accel.updates.tlas_refits;
    assert_eq!(tlas_updates(&w), 2);
    // The same time again updates nothing.
    let u = w.set_time(0, 7.25);
    assert!(u.moved == 0 && !u.tlas_rebuilt && !u.tlas_refitted);
    assert_eq!(tlas_updates(&w), 2);
}

/// Random transforms of every kind the importer lets through, and singular
/// ones an animation may produce, changing frame after frame on a subset of
/// the instances.
#[test]
fn moving_instances_frame_after_frame_trace_like_the_brute_force() {
    let mut rng = Rng::new(0x3D);
    let meshes = vec![closed_sphere(DVec3::ZERO, 1.0, 16, 8), closed_box(DVec3::ZERO, DVec3::splat(0.7), 2)];
    let random_transform = |rng: &mut Rng| -> Affine3A {
        let p = Vec3::new(rng.range(-12.0, 12.0), rng.range(-3.0, 3.0), rng.range(-12.0, 12.0));
        let linear = match rng.below(7) {
            0 => Mat3::IDENTITY,
            1 => Mat3::from_quat(rng.rotation()),
            2 => Mat3::from_quat(rng.rotation()) * Mat3::from_diagonal(Vec3::new(-1.0, 1.0, 1.0)),
            3 => Mat3::from_diagonal(Vec3::new(rng.range(0.1, 3.0), rng.range(0.1, 3.0), rng.range(0.1, 3.0))),
            4 => Mat3::from_quat(rng.rotation()) * Mat3::from_diagonal(Vec3::new(1.0, 1.0, 1e-5)),
            5 => Mat3::ZERO, // scaled to nothing: out of the TLAS
            _ => Mat3::from_diagonal(Vec3::splat(f32::NAN)),
        };
        Affine3A::from_mat3_translation(linear, p)
    };
    // One identity instance first, alone, so the lone-instance shortcut is tried.
    let mut placed = vec![(0u32, Affine3A::IDENTITY)];
    let mut w = world(scene_of(meshes.clone(), &placed));
    assert_eq!(w.accel.lone_instance, Some(0));
    w.scene.instances[0].transform = Affine3A::from_translation(Vec3::X);
    w.follow_instances();
    assert_eq!(w.accel.lone_instance, None, "an identity instance that moves loses the shortcut");
    check_hits("lone instance moved", &w, &mut rng, 300);
    for i in 1..24 {
        placed.push(((i % 2) as u32, random_transform(&mut rng)));
    }
    let mut w = world(scene_of(meshes, &placed));
    let settings = BuildSettings::default();
    for frame in 0..8 {
        let mut next = transforms(&w.scene);
        for _ in 0..rng.below(6) + 1 {
            let i = rng.below(next.len());
            next[i] = random_transform(&mut rng);
        }
        for (inst, t) in w.scene.instances.iter_mut().zip(&next) {
            inst.transform = *t;
        }
        let u = w.follow_instances();
        assert!((u.tlas_rebuilt || u.tlas_refitted) && u.moved > 0);
        let what = format!("moving instances, frame {frame}");
        check_accel(&what, &w, &settings);
        assert_like_a_fresh_build(&what, &w, u.tlas_rebuilt);
        check_hits(&what, &w, &mut rng, 1500);
    }
}

// ---------------------------------------------------------------- deformation

/// SimpleSkin: a 1 x 2 strip of 10 vertices on two joints, node 1 at the
/// origin and node 2 at y = 1 (inverse bind: y - 1), node 2 turned about z
/// by LINEAR keys every 0.5 s: 0, 45, 90, 90, 45, 0, 0, -45, -90, -90, -45,
/// 0 degrees (quaternion z = 0.383 / 0.707). A vertex at height y has the
/// weights (1 - w, w) with w = 0, 0, 0.25, 0.5, 0.75, 1 up the strip...
#[test]
fn simple_skin_vertices_follow_their_two_joints() {
    let Some(scene) = load_shared("SimpleSkin/glTF/SimpleSkin.gltf") else { return };
    let rest = scene.meshes[0].positions.clone();
    assert_eq!(rest.len(), 10);
    assert_eq!(scene.deformers.len(), 1);
    assert_eq!(scene.instances[0].transform, Affine3A::IDENTITY, "placed by its joints");
    let mut w = World::new(scene, &BuildSettings::default());
    // The file's weights on joint 1 (vertex k at height k / 2 rounded down).
    let on_joint_1 = [0.0, 0.0, 0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 1.0, 1.0];
    let (a45, a90) = (2.0 * 0.383f32.atan2(0.924), 2.0 * 0.707f32.atan2(0.707));
    // (time, angle of joint 1): keys and slerps halfway between keys.
    for (t, angle) in [
        (0.0, 0.0),
        (0.25, a45 / 2.0),
        (0.5, a45),
        (1.0, a90),
        (1.25, a90),
        (2.75, 0.0),
        (3.75, -(a45 + a90) / 2.0),
        (4.0, -a90),
    ] {
        let u = w.set_time(0, t);
        let got = &w.scene.meshes[0].positions;
        for (k, (p, &wt)) in rest.iter().zip(&on_joint_1).enumerate() {
            // Joint 1: to its space (y - 1), turned, back (y + 1); blended with joint 0 (identity).
            let turned = Quat::from_rotation_z(angle) * (*p - Vec3::Y) + Vec3::Y;
            let want = *p * (1.0 - wt) + turned * wt;
            assert!((got[k] - want).length() < 1e-5, "t={t}: vertex {k} at {} want {want} (update {u:?})", got[k]);
        }
        check_accel(&format!("SimpleSkin t={t}"), &w, &w.accel.settings.clone());
    }
    // Between two equal keys the joint does not move: nothing is refitted.
    w.set_time(0, 1.1);
    let refits = w.accel.updates.blas_refits;
    let u = w.set_time(0, 1.4);
    assert_eq!((u.reshaped, u.blas_refits, u.moved), (0, 0, 0), "{u:?}");
    assert!(!u.tlas_rebuilt && !u.tlas_refitted);
    let u = w.set_time(0, 1.4);
    assert_eq!(u.reshaped, 0);
    assert_eq!(w.accel.updates.blas_refits, refits, "a still pose refits nothing");
}

/// The Fox's three animations deform it: at several times of each, with a
/// binned and an SBVH BLAS, the vertices have moved, the refitted (or
/// rebuilt) BLAS is valid, and every mode traces like the brute force.
#[test]
fn fox_animations_deform_it_and_refitted_blases_trace_like_the_brute_force() {
    let Some(scene) = load_shared("Fox/glTF-Binary/Fox.glb") else { return };
    let rest = scene.meshes[0].positions.clone();
    let mut rng = Rng::new(0xF0C5);
    for builder in [Builder::Binned, Builder::Sbvh] {
        let settings = BuildSettings::default().with_builder(builder);
        let mut w = World::new(scene.clone(), &settings);
        let nodes = w.accel.blases[0].nodes.len();
        for (clip, (name, duration)) in scene.animations().into_iter().enumerate() {
            for k in 0..4 {
                let t = duration * (k as f32 + 0.37) / 4.0;
                let u = w.set_time(clip, t);
                let what = format!("Fox {builder} {name} t={t}");
                assert_eq!(u.reshaped, 1, "{what}: {u:?}");
                assert_eq!(u.blas_refits + u.blas_rebuilds, 1, "{what}: {u:?}");
                let moved =
                    w.scene.meshes[0].positions.iter().zip(&rest).filter(|(a, b)| (**a - **b).length() > 0.1).count();
                assert!(moved > rest.len() / 10, "{what}: only {moved} of {} vertices moved", rest.len());
                if u.blas_rebuilds == 0 {
                    assert_eq!(w.accel.blases[0].nodes.len(), nodes, "{what}: a refit keeps the topology");
                }
                check_accel(&what, &w, &settings);
                assert_like_a_fresh_build(&what, &w, u.tlas_rebuilt);
                check_hits(&what, &w, &mut rng, 10_000);
            }
        }
        let c = w.accel.updates;
        println!("Fox {builder}: {c:?}");
        assert!(c.blas_refits >= 8, "{c:?}");
    }
}

// A small glTF written here: `Doc` collects accessors over one buffer.
struct Doc {
    j: Value,
    bin: Vec<u8>,
}

impl Doc {
    fn new() -> Doc {
        let j = json!({"asset": {"version": "2.0"}, "scene": 0, "accessors": [], "bufferViews": []});
        Doc { j, bin: Vec::new() }
    }

    /// An accessor over `bytes` (4-byte aligned): its index.
    fn accessor(&mut self, bytes: Vec<u8>, component: u32, count: usize, ty: &str, normalized: bool) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let at = self.bin.len();
        self.bin.extend(&bytes);
        let views = self.j["bufferViews"].as_array_mut().unwrap();
        views.push(json!({"buffer": 0, "byteOffset": at, "byteLength": bytes.len()}));
        let view = views.len() - 1;
        let accessors = self.j["accessors"].as_array_mut().unwrap();
        let mut a = json!({"bufferView": view, "componentType": component, "count": count, "type": ty});
        if normalized {
            a["normalized"] = json!(true);
        }
        accessors.push(a);
        accessors.len() - 1
    }

    /// A VEC3 float accessor with the min and max glTF requires of positions.
    fn points(&mut self, v: &[f32]) -> usize {
        let a = self.floats(v, "VEC3");
        let (min, max): (Vec<f32>, Vec<f32>) = (0..3)
            .map(|c| v.iter().skip(c).step_by(3).fold((f32::MAX, f32::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x))))
            .unzip();
        self.j["accessors"][a]["min"] = json!(min);
        self.j["accessors"][a]["max"] = json!(max);
        a
    }

    fn floats(&mut self, v: &[f32], ty: &str) -> usize {
        let dims = match ty {
            "SCALAR" => 1,
            "VEC2" => 2,
            "VEC3" => 3,
            "VEC4" => 4,
            _ => 16,
        };
        self.accessor(common::gltf_bytes::f32s(v), 5126, v.len() / dims, ty, false)
    }

    fn bytes(self) -> Vec<u8> {
        embedded(self.j, &self.bin)
    }
}

fn load_doc(doc: Doc) -> Result<Scene, LoadError> {
    load_from_bytes(&doc.bytes(), None, "synthetic.gltf", &LoadOptions::default())
}

/// A unit quad in z = 0 (vertices (0,0), (1,0), (1,1), (0,1)) with normals +z.
fn quad(doc: &mut Doc) -> Value {
    let p = doc.points(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
    let n = doc.floats(&[0.0, 0.0, 1.0].repeat(4), "VEC3");
    let i =
        doc.accessor([0u16, 1, 2, 0, 2, 3].iter().flat_map(|i| i.to_le_bytes()).collect(), 5123, 6, "SCALAR", false);
    json!({"attributes": {"POSITION": p, "NORMAL": n}, "indices": i})
}

/// A quad with two morph targets (0: the top edge +z, with a normal delta
/// -y on vertex 2; 1: vertex 1 +x), default weights (0.5, 0), a LINEAR
/// weights animation from (0, 0) at 0 s to (1, 1) at 2 s and a STEP one
/// (0, 1) then (1, 0) from 1 s to its end at 2 s.
fn morphed_quad() -> Doc {
    let mut doc = Doc::new();
    let mut prim = quad(&mut doc);
    let t0 = doc.points(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
    let t0n = doc.floats(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0], "VEC3");
    let t1 = doc.points(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    prim["targets"] = json!([{"POSITION": t0, "NORMAL": t0n}, {"POSITION": t1}]);
    let (lt, lv) = (doc.floats(&[0.0, 2.0], "SCALAR"), doc.floats(&[0.0, 0.0, 1.0, 1.0], "SCALAR"));
    let (st, sv) = (doc.floats(&[0.0, 1.0, 2.0], "SCALAR"), doc.floats(&[0.0, 1.0, 1.0, 0.0, 1.0, 0.0], "SCALAR"));
    let j = &mut doc.j;
    j["scenes"] = json!([{"nodes": [0]}]);
    j["nodes"] = json!([{"mesh": 0, "name": "quad"}]);
    j["meshes"] = json!([{"name": "morphed", "primitives": [prim], "weights": [0.5, 0.0]}]);
    let channel = |interpolation: &str, input: usize, output: usize| {
        json!({"channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
               "samplers": [{"input": input, "output": output, "interpolation": interpolation}]})
    };
    let (mut linear, mut step) = (channel("LINEAR", lt, lv), channel("STEP", st, sv));
    linear["name"] = json!("linear");
    step["name"] = json!("step");
    j["animations"] = json!([linear, step]);
    doc
}

#[test]
fn morph_targets_move_vertices_by_their_weights_and_trace_like_the_brute_force() {
    let scene = load_doc(morphed_quad()).unwrap();
    assert!(scene.warnings.is_empty(), "{:?}", scene.warnings);
    assert_eq!(scene.animations(), vec![("linear".to_string(), 2.0), ("step".to_string(), 2.0)]);
    // At load: the default weights (0.5, 0) lift the top edge by 0.5.
    let base = [Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y];
    let lift = |w0: f32, w1: f32| vec![base[0], base[1] + Vec3::X * w1, base[2] + Vec3::Z * w0, base[3] + Vec3::Z * w0];
    assert_eq!(scene.meshes[0].positions, lift(0.5, 0.0));
    let mut w = World::new(scene, &BuildSettings::default());
    let mut rng = Rng::new(0x3044);
    // (animation, time, weights): LINEAR halfway and three quarters, STEP before and after its key.
    for (clip, t, (w0, w1)) in [
        (0, 1.0, (0.5, 0.5)),
        (0, 1.5, (0.75, 0.75)),
        (0, 0.0, (0.0, 0.0)),
        (1, 0.5, (0.0, 1.0)),
        (1, 1.25, (1.0, 0.0)),
    ] {
        let u = w.set_time(clip, t);
        let what = format!("morph clip {clip} t={t}");
        assert_eq!(w.scene.meshes[0].positions, lift(w0, w1), "{what}: {u:?}");
        // Vertex 2's normal: +z plus w0 times -y, renormalised.
        let n = w.scene.meshes[0].normals[2];
        assert!((n - Vec3::new(0.0, -w0, 1.0).normalize()).length() < 1e-6, "{what}: normal {n}");
        check_accel(&what, &w, &w.accel.settings.clone());
        check_hits(&what, &w, &mut rng, 2000);
    }
    // STEP holds (1, 0) from 1 s: the same pose again refits nothing.
    let u = w.set_time(1, 1.5);
    assert_eq!((u.reshaped, u.blas_refits), (0, 0));
}

/// A quad on a two-joint skin: vertices 0, 1 on joint 0 (node 1 at the
/// origin), vertices 2, 3 on joint 1 (node 2, at y = 1, a child of node 1);
/// `joints` and `weights` are the JOINTS_0 / WEIGHTS_0 accessors' (component
/// type, normalized, bytes), `ibm` the inverse bind matrices (None: absent).
fn skinned_quad(joints: (u32, Vec<u8>), weights: (u32, bool, Vec<u8>), ibm: Option<(&str, Vec<f32>)>) -> Doc {
    let mut doc = Doc::new();
    let mut prim = quad(&mut doc);
    prim["attributes"]["JOINTS_0"] = json!(doc.accessor(joints.1, joints.0, 4, "VEC4", false));
    prim["attributes"]["WEIGHTS_0"] = json!(doc.accessor(weights.2, weights.0, 4, "VEC4", weights.1));
    let mut skin = json!({"name": "rig", "joints": [1, 2]});
    if let Some((ty, m)) = ibm {
        skin["inverseBindMatrices"] = json!(doc.floats(&m, ty));
    }
    let j = &mut doc.j;
    j["scenes"] = json!([{"nodes": [0, 1]}]);
    j["nodes"] = json!([
        {"mesh": 0, "skin": 0, "name": "skinned", "translation": [100.0, 0.0, 0.0]},
        {"children": [2], "name": "root"},
        {"translation": [0.0, 1.0, 0.0], "name": "tip"}
    ]);
    j["meshes"] = json!([{"name": "quad", "primitives": [prim]}]);
    j["skins"] = json!([skin]);
    doc
}

fn u8s(v: &[u8]) -> Vec<u8> {
    v.to_vec()
}

fn u16s(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn skins_take_every_allowed_accessor_type_and_bad_data_is_refused_or_warned_about() {
    let joints = [0u16, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0];
    let joints8: Vec<u8> = joints.iter().map(|&j| j as u8).collect();
    let weights = [1.0f32, 0.0, 0.0, 0.0].repeat(4);
    let identity =
        |n: usize| [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0].repeat(n);
    let mut bind = identity(2);
    bind[29] = -1.0; // joint 1's inverse bind: y - 1
                     // With the spec's inverse binds the rest pose is the file's quad; without
                     // (identities), joint 1 lifts its vertices by its y = 1. The skinned
                     // node's own translation (x = 100) is ignored.
    let quad = [Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y];
    let lifted = [quad[0], quad[1], quad[2] + Vec3::Y, quad[3] + Vec3::Y];
    let f32s = common::gltf_bytes::f32s;
    // Weights as normalized bytes (255 = 1) and shorts, and floats that do not sum to one.
    let w8 = u8s(&weights.iter().map(|&w| (w * 255.0) as u8).collect::<Vec<_>>());
    let w16 = u16s(&weights.iter().map(|&w| (w * 65535.0) as u16).collect::<Vec<_>>());
    let doubled: Vec<f32> = weights.iter().map(|w| w * 2.0).collect();
    let good = [
        ("u8 joints, u8 weights, no inverse binds", (5121, joints8.clone()), (5121, true, w8), None, lifted),
        ("u16 joints, u16 weights", (5123, u16s(&joints)), (5123, true, w16), Some(("MAT4", bind.clone())), quad),
        (
            "float weights summing to 2",
            (5121, joints8.clone()),
            (5126, false, f32s(&doubled)),
            Some(("MAT4", bind.clone())),
            quad,
        ),
    ];
    for (what, j, w, ibm, want) in good {
        let s = load_doc(skinned_quad(j, w, ibm)).unwrap_or_else(|e| panic!("{what}: {e}"));
        assert!(s.warnings.is_empty(), "{what}: {:?}", s.warnings);
        assert_eq!(s.meshes[0].positions, want, "{what}");
        assert_eq!(s.instances[0].transform, Affine3A::IDENTITY, "{what}: the node's own transform is ignored");
        assert_eq!(s.deformers.len(), 1);
        check_accel(what, &world(s), &BuildSettings::default());
    }
    // Drawn without the skin, at its node, with a warning naming the skin and the vertex.
    let mut nan = weights.clone();
    nan[4] = f32::NAN;
    let mut far = joints8.clone();
    far[8] = 5;
    let warned = [
        ("NaN weight", (5121, joints8.clone()), f32s(&nan), "vertex 1: weights [NaN"),
        ("joint out of range", (5121, far), f32s(&weights), "vertex 2: joint index 5 (the skin has 2 joints)"),
        ("zero weights", (5121, joints8.clone()), f32s(&[0.0; 16]), "all weights zero"),
    ];
    for (what, j, w, reason) in warned {
        let s = load_doc(skinned_quad(j, (5126, false, w), Some(("MAT4", bind.clone())))).unwrap();
        assert!(
            s.warnings
                .iter()
                .any(|m| m.contains("skin 'rig'") && m.contains(reason) && m.contains("drawn without the skin")),
            "{what}: {:?}",
            s.warnings
        );
        assert!(s.deformers.is_empty(), "{what}");
        assert_eq!(s.meshes[0].positions, quad, "{what}");
        assert_eq!(Vec3::from(s.instances[0].transform.translation), Vec3::X * 100.0, "{what}: placed by its node");
    }
    // Refused, naming the skin or the attribute.
    let refused = [
        (
            "float joints",
            (5126, f32s(&[0.0; 16])),
            (5126, false, f32s(&weights)),
            Some(("MAT4", bind.clone())),
            "JOINTS_0",
        ),
        ("normalized-less byte weights", (5121, joints8.clone()), (5121, false, vec![255; 16]), None, "WEIGHTS_0"),
        (
            "VEC4 inverse binds",
            (5121, joints8.clone()),
            (5126, false, f32s(&weights)),
            Some(("VEC4", bind.clone())),
            "skin 'rig' inverseBindMatrices",
        ),
        (
            "one inverse bind for two joints",
            (5121, joints8.clone()),
            (5126, false, f32s(&weights)),
            Some(("MAT4", identity(1))),
            "1 matrices for 2 joints",
        ),
    ];
    for (what, j, w, ibm, reason) in refused {
        let e = load_doc(skinned_quad(j, w, ibm)).unwrap_err();
        assert!(e.reason.contains(reason), "{what}: {e}");
    }
}
