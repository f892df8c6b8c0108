//! Motion: the shared animated glTF samples load and animate, a posed
//! world is the world a fresh build of the posed scene gives (same BVH,
//! same hits), the BVH invariants hold after every update, and moving
//! instances (random rigid, mirrored, near-singular and singular
//! transforms, frame after frame) trace like the brute force in every mode.
//!
//! Needs the shared scenes (`RAYPACK_SCENES`, else `../shared/scenes`): a
//! missing scene fails the test unless `RAYPACK_ALLOW_SKIP=1`.

mod common;

use glam::{Affine3A, DVec3, Mat3, Vec3};
use rayon::prelude::*;

use common::*;
use raypack::accel::{BuildSettings, Ray};
use raypack::render::World;
use raypack::scene::procedural::{swarm_scene, SWARM_MOVERS};
use raypack::scene::Scene;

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
/// instances, TLAS and shortcuts, node for node.
fn assert_like_a_fresh_build(what: &str, w: &World) {
    let fresh = World::new(w.scene.clone(), &w.accel.settings);
    let (a, b) = (&w.accel, &fresh.accel);
    assert_eq!(format!("{:?}", a.tlas.nodes), format!("{:?}", b.tlas.nodes), "{what}: TLAS nodes");
    assert_eq!(a.tlas.instance_ids, b.tlas.instance_ids, "{what}: TLAS leaves");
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
    // SimpleSkin move joints only, which rigid instances do not follow)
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
                assert_eq!(u.tlas_rebuilt, u.moved > 0, "{rel}: a TLAS rebuild only when something moved");
                let what = format!("{rel} {name} t={t}");
                check_accel(&what, &w, &settings);
                assert_like_a_fresh_build(&what, &w);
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
        assert_like_a_fresh_build(&format!("swarm t={t}"), &w);
        // The brute force tests all 7M instanced triangles per ray: few rays
        // (tests/packets.rs compares every mode on many more).
        check_hits(&format!("swarm t={t}"), &w, &mut rng, 40);
    }
    assert_eq!(w.accel.updates.tlas_rebuilds, 2);
    // The same time again rebuilds nothing.
    let u = w.set_time(0, 7.25);
    assert!(u.moved == 0 && !u.tlas_rebuilt);
    assert_eq!(w.accel.updates.tlas_rebuilds, 2);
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
        assert!(u.tlas_rebuilt && u.moved > 0);
        let what = format!("moving instances, frame {frame}");
        check_accel(&what, &w, &settings);
        assert_like_a_fresh_build(&what, &w);
        check_hits(&what, &w, &mut rng, 1500);
    }
}
