//! raypack against Embree 3 on the same rays (`--features embree`): every
//! ray kind of the benchmark, every Embree mode, on the embedded default
//! scene (instanced meshes) and on a one-identity-instance scene (which
//! Embree gets flattened, as raypack skips its TLAS). Hits must agree on
//! hit/miss and t (within `bench::t_tolerance`) for at least 99.99% of the
//! rays, and the benchmark's own report must count the same.

#![cfg(feature = "embree")]

use glam::{Affine3A, Vec3};
use raypack::accel::traverse::{trace_closest, trace_occluded};
use raypack::accel::{BuildSettings, Hit};
use raypack::bench::embree::Embree;
use raypack::bench::{self, Batches, BenchConfig, Kind, Rival};
use raypack::render::{Mode, World};
use raypack::scene::procedural::default_scene;
use raypack::scene::Scene;

const MIN_AGREEMENT: f64 = 0.9999;

fn config() -> BenchConfig {
    BenchConfig { width: 320, height: 180, passes: 1, threads: vec![1], ..Default::default() }
}

fn world(mut scene: Scene) -> World {
    bench::make_geometry_only(&mut scene);
    World::new(scene, &BuildSettings::default())
}

/// Disagreeing rays of Embree's `mode` against raypack `single`, counted
/// here independently of the benchmark's code; also (rays hit, rays missed).
fn disagreements(world: &World, embree: &Embree, mode: usize, b: &Batches) -> (usize, usize, usize) {
    let n = b.len();
    let mut bad = 0;
    let (mut hit, mut missed) = (0, 0);
    if b.kind.occlusion() {
        let mut ours = vec![false; n];
        trace_occluded(&world.accel, Mode::Single, &b.rays, &mut ours, None);
        let mut theirs = vec![true; n];
        for &(s, e, tw) in &b.batches {
            embree.occluded(mode, &b.rays[s..e], tw, &mut theirs[s..e]);
        }
        for (x, y) in ours.iter().zip(&theirs) {
            bad += (x != y) as usize;
            if *x {
                hit += 1;
            } else {
                missed += 1;
            }
        }
    } else {
        let mut ours = vec![Hit::MISS; n];
        trace_closest(&world.accel, Mode::Single, &b.rays, &mut ours, None);
        // Not MISS: Embree's wrapper must write every slot.
        let junk = Hit { t: -1.0, instance: 7, primitive: 7, u: 0.0, v: 0.0 };
        let mut theirs = vec![junk; n];
        for &(s, e, tw) in &b.batches {
            embree.closest(mode, &b.rays[s..e], tw, &mut theirs[s..e]);
        }
        for ((r, x), y) in b.rays.iter().zip(&ours).zip(&theirs) {
            let ok = match (x.is_hit(), y.is_hit()) {
                (true, true) => (x.t - y.t).abs() <= bench::t_tolerance(r, x.t),
                (a, b) => a == b && y.t == f32::INFINITY,
            };
            bad += !ok as usize;
            if x.is_hit() {
                hit += 1;
            } else {
                missed += 1;
            }
        }
    }
    (bad, hit, missed)
}

fn compare(scene: Scene, expect_flattened: bool) {
    let world = world(scene);
    assert_eq!(world.accel.lone_instance.is_some(), expect_flattened);
    let embree = Embree::new(&world).expect("Embree builds the scene");
    let cfg = config();
    let camera =
        world.scene.cameras.first().cloned().unwrap_or_else(|| raypack::scene::Camera::framing(&world.scene.bounds()));
    let sets = bench::record(&world, &camera, &cfg);
    assert_eq!(sets.iter().map(|b| b.kind).collect::<Vec<_>>(), Kind::ALL);
    let modes = embree.modes();
    assert_eq!(modes, ["single", "packet4", "packet8", "packet16"]);
    let report = bench::run(&world.scene.name, "0", &world, &sets, &cfg, Some(&embree), |_| {});
    for b in &sets {
        assert!(b.len() > 1000, "{}: only {} rays", b.kind.name(), b.len());
        for (m, name) in modes.iter().enumerate() {
            let (bad, hit, missed) = disagreements(&world, &embree, m, b);
            let what = format!("{} {} embree {name}", world.scene.name, b.kind.name());
            // Both outcomes occur, so agreement is not vacuous.
            assert!(hit > 100 && missed > 100, "{what}: {hit} hits, {missed} misses");
            let agree = 1.0 - bad as f64 / b.len() as f64;
            assert!(agree >= MIN_AGREEMENT, "{what}: {bad} of {} rays disagree", b.len());
            let a = report
                .agreement
                .iter()
                .find(|a| a.kind == b.kind.name() && a.rival == format!("embree {name}"))
                .unwrap_or_else(|| panic!("{what}: no agreement in the report"));
            assert_eq!((a.rays, a.rays - (a.fraction * a.rays as f64).round() as usize), (b.len(), bad), "{what}");
            eprintln!(
                "{what}: {bad} disagree ({:?} edge, {:?} f32 resolution, {} unexplained)",
                a.edge, a.resolution, a.unexplained
            );
        }
        let r = report.ratios.iter().find(|r| r.kind == b.kind.name()).expect("a ratio per kind");
        assert!(r.best_ratio > 0.0 && r.single_ratio > 0.0 && r.rival_best.starts_with("embree "));
    }
    let rows = report.measurements.iter().filter(|m| m.tracer == "embree").count();
    assert_eq!(rows, Kind::ALL.len() * modes.len());
    assert!(report.measurements.iter().all(|m| m.identical != Some(false)));
}

#[test]
fn embree_agrees_on_the_instanced_default_scene() {
    compare(default_scene(), false);
}

#[test]
fn embree_agrees_on_a_flattened_lone_instance() {
    let mut scene = default_scene();
    // The largest mesh alone, in place (identity): raypack skips its TLAS.
    let big = (0..scene.meshes.len()).max_by_key(|&m| scene.meshes[m].triangles.len()).unwrap();
    let mut inst = scene.instances.iter().find(|i| i.mesh as usize == big).unwrap().clone();
    inst.transform = Affine3A::IDENTITY;
    scene.instances = vec![inst];
    let b = scene.bounds();
    scene.cameras = vec![raypack::scene::Camera::look_at(
        "test",
        b.center() + (b.max - b.center()) * Vec3::new(1.5, 1.2, 2.5),
        b.center(),
        Vec3::Y,
        50f32.to_radians(),
    )];
    compare(scene, true);
}

/// Embree with every hit's t moved by 1e-3 relative: beyond the tolerance.
struct Skewed<'a>(&'a Embree);

impl Rival for Skewed<'_> {
    fn name(&self) -> &str {
        "skewed"
    }
    fn modes(&self) -> Vec<String> {
        vec!["single".into()]
    }
    fn closest(&self, mode: usize, rays: &[raypack::accel::Ray], tile_width: u32, hits: &mut [Hit]) {
        self.0.closest(mode, rays, tile_width, hits);
        for h in hits.iter_mut().filter(|h| h.is_hit()) {
            h.t *= 1.001;
        }
    }
    fn occluded(&self, mode: usize, rays: &[raypack::accel::Ray], tile_width: u32, occluded: &mut [bool]) {
        self.0.occluded(mode, rays, tile_width, occluded)
    }
    fn time_builds(&self, _: &World, _: usize) -> Vec<(String, std::time::Duration)> {
        Vec::new()
    }
    fn describe(&self) -> Vec<(String, String)> {
        Vec::new()
    }
}

/// The benchmark's agreement can fail: t off by more than the tolerance
/// disagrees on every ray both tracers hit, and only there.
#[test]
fn a_skewed_t_disagrees() {
    let world = world(default_scene());
    let embree = Embree::new(&world).unwrap();
    let cfg = BenchConfig { kinds: vec![Kind::Primary], ..config() };
    let sets = bench::record(&world, &world.scene.cameras[0], &cfg);
    let report = bench::run("default", "0", &world, &sets, &cfg, Some(&Skewed(&embree)), |_| {});
    let a = &report.agreement[0];
    assert!(a.both_hit > 1000, "{a:?}");
    assert_eq!((a.t_agree, a.hit_miss_agree, a.raypack_only, a.rival_only), (Some(0), a.rays, 0, 0), "{a:?}");
    assert_eq!(a.fraction, (a.rays - a.both_hit) as f64 / a.rays as f64);
    assert!(a.worst_t_over_tolerance > 1.0);
}
