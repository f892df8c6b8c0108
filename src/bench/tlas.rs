//! `raypack bench --tlas`: the TLAS builders on synthetic instance sets.
//!
//! A few meshes of the default scene (torus knot, sphere, mirror) placed
//! `n` times with random rotations, scales (0.5-2) and positions, either
//! uniformly in a cube whose volume grows with `n` (so the density stays
//! the same) or in 16 tight clusters of it. For each set and TLAS builder:
//! `Tlas::build` time (median of the passes, builders interleaved), SAH
//! cost and depth, and the time to trace the primary rays of a camera
//! looking into the set (`single`, median of the interleaved passes), with
//! the hits of both builders compared bit for bit.
//!
//! Moving instances: every instance drifts along its own random direction;
//! after a displacement of `k` times the mean instance spacing the TLAS is
//! either refitted (`Tlas::refit`, topology of the start) or rebuilt, and
//! both are timed and traced: what `Accel::update_tlas` chooses between.

use std::time::Instant;

use glam::{Affine3A, Quat, Vec3, Vec3A};
use serde::Serialize;

use super::{median, time_closest};
use crate::accel::{Accel, AccelInstance, BuildSettings, Hit, Ray, Tlas, TlasBuilder};
use crate::render::tiles::record_rays;
use crate::render::{Mode, Modes, RayKind, RenderSettings, World};
use crate::scene::procedural::default_scene;
use crate::scene::{Camera, Instance, Scene};

/// How the instances are spread.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Spread {
    Uniform,
    Clustered,
}

impl Spread {
    pub const ALL: [Spread; 2] = [Spread::Uniform, Spread::Clustered];

    pub fn name(self) -> &'static str {
        match self {
            Spread::Uniform => "uniform",
            Spread::Clustered => "clustered",
        }
    }
}

#[derive(Clone, Debug)]
pub struct TlasOptions {
    pub counts: Vec<usize>,
    pub passes: usize,
    pub width: u32,
    pub height: u32,
    /// Displacements (in mean instance spacings) of the motion part; empty: none.
    pub moves: Vec<f32>,
}

impl Default for TlasOptions {
    fn default() -> Self {
        TlasOptions {
            counts: vec![100, 1_000, 10_000, 100_000],
            passes: 5,
            width: 640,
            height: 360,
            moves: vec![0.1, 0.3, 1.0, 3.0],
        }
    }
}

/// One instance set built by one TLAS builder.
#[derive(Clone, Debug, Serialize)]
pub struct BuildRow {
    pub spread: Spread,
    pub instances: usize,
    pub builder: TlasBuilder,
    pub build_ms: f64,
    pub sah_cost: f32,
    pub depth: usize,
    pub rays: usize,
    pub trace_ms: f64,
    /// Hits bit-identical to the first builder's.
    pub identical: bool,
}

/// One displacement of the moving set: refit against rebuild.
#[derive(Clone, Debug, Serialize)]
pub struct MotionRow {
    pub instances: usize,
    pub builder: TlasBuilder,
    /// Displacement in mean instance spacings.
    pub moved: f32,
    pub refit_ms: f64,
    pub rebuild_ms: f64,
    /// SAH cost of the refitted tree over its cost at build.
    pub degradation: f32,
    /// SAH cost refitted over rebuilt.
    pub sah_ratio: f32,
    /// Trace time through the refitted TLAS over the rebuilt one's.
    pub trace_ratio: f64,
    pub identical: bool,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct TlasReport {
    pub builds: Vec<BuildRow>,
    pub motion: Vec<MotionRow>,
}

/// Side of the cube of `n` instances: about 30 mesh sizes of room each.
fn side(n: usize) -> f32 {
    4.0 * (n as f32).cbrt()
}

/// `n` instances of the default scene's knot, sphere and mirror meshes.
pub fn instance_scene(n: usize, spread: Spread, seed: u64) -> Scene {
    let base = default_scene();
    let mut rng = SplitMix(seed);
    let l = side(n);
    let centres: Vec<Vec3> = (0..16).map(|_| rng.vec3() * l).collect();
    let mut meshes: Vec<u32> =
        base.instances.iter().map(|i| i.mesh).filter(|&m| base.meshes[m as usize].triangles.len() > 100).collect();
    meshes.sort_unstable();
    meshes.dedup();
    let instances = (0..n)
        .map(|i| {
            let position = match spread {
                Spread::Uniform => rng.vec3() * l,
                Spread::Clustered => centres[i % 16] + (rng.vec3() - 0.5) * (l / 8.0),
            };
            let rotation = Quat::from_euler(glam::EulerRot::XYZ, rng.f32() * 6.3, rng.f32() * 6.3, rng.f32() * 6.3);
            let scale = Vec3::splat(0.5 + 1.5 * rng.f32());
            let mesh = meshes[i % meshes.len()];
            Instance {
                mesh,
                transform: Affine3A::from_scale_rotation_translation(scale, rotation, position),
                name: format!("instance {i}"),
            }
        })
        .collect();
    Scene { name: format!("{n} instances ({})", spread.name()), instances, ..base }
}

/// A camera outside the set, looking at its centre.
fn outside(world: &World) -> Camera {
    let b = world.accel.bounds();
    let eye = b.center() + Vec3::new(0.3, 0.4, 1.0) * b.diagonal().length() * 0.6;
    Camera::look_at("bench", eye, b.center(), Vec3::Y, 50f32.to_radians())
}

/// The primary rays of `camera` (they do not depend on the geometry).
pub(super) fn primary_rays(world: &World, camera: &Camera, width: u32, height: u32) -> Vec<Ray> {
    let settings =
        RenderSettings { width, height, tile_size: 16, modes: Modes::all(Mode::Single), ..Default::default() };
    record_rays(world, camera, &settings, RayKind::Primary).rays
}

/// Runs both parts; `progress` sees each row as text.
pub fn run(opts: &TlasOptions, mut progress: impl FnMut(String)) -> TlasReport {
    let mut report = TlasReport::default();
    for &n in &opts.counts {
        for spread in Spread::ALL {
            let rows = builds(n, spread, opts);
            for r in &rows {
                progress(format!(
                    "{:>9} {:>6} instances  TLAS {:<7}  build {:>8.2} ms  SAH {:>7.2}  depth {:>3}  trace {:>8.2} ms ({} rays){}",
                    spread.name(),
                    n,
                    r.builder.name(),
                    r.build_ms,
                    r.sah_cost,
                    r.depth,
                    r.trace_ms,
                    r.rays,
                    if r.identical { "" } else { "  HITS DIFFER" }
                ));
            }
            report.builds.extend(rows);
        }
        if !opts.moves.is_empty() {
            for builder in TlasBuilder::ALL {
                for r in motion(n, builder, opts) {
                    progress(format!(
                        "   moving {:>6} instances  TLAS {:<7}  moved {:>4.1} spacings  refit {:>7.2} ms  rebuild {:>7.2} ms  \
                         refit SAH x{:.3} of its build, x{:.3} of the rebuilt  trace x{:.3} of the rebuilt{}",
                        n,
                        builder.name(),
                        r.moved,
                        r.refit_ms,
                        r.rebuild_ms,
                        r.degradation,
                        r.sah_ratio,
                        r.trace_ratio,
                        if r.identical { "" } else { "  HITS DIFFER" }
                    ));
                    report.motion.push(r);
                }
            }
        }
    }
    report
}

fn builds(n: usize, spread: Spread, opts: &TlasOptions) -> Vec<BuildRow> {
    let settings = |b| BuildSettings::default().with_tlas_builder(b);
    let mut world = World::new(instance_scene(n, spread, 0x71A5 + n as u64), &settings(TlasBuilder::ALL[0]));
    let rays = primary_rays(&world, &outside(&world), opts.width, opts.height);
    let ids = world.accel.traced_instances();
    let count = TlasBuilder::ALL.len();
    let mut tlases: Vec<Tlas> =
        TlasBuilder::ALL.iter().map(|&b| Tlas::build(&world.accel.instances, &ids, &settings(b))).collect();
    let (mut build_ms, mut trace_ms) = (vec![Vec::new(); count], vec![Vec::new(); count]);
    let mut hits = vec![vec![Hit::MISS; rays.len()]; count];
    for pass in 0..=opts.passes {
        for k in (0..count).map(|k| (k + pass) % count) {
            let start = Instant::now();
            tlases[k] = Tlas::build(&world.accel.instances, &ids, &settings(TlasBuilder::ALL[k]));
            let built = start.elapsed().as_secs_f64() * 1e3;
            let traced = traced_with(&mut world.accel, &mut tlases[k], &rays, &mut hits[k]);
            if pass > 0 {
                build_ms[k].push(built);
                trace_ms[k].push(traced);
            }
        }
    }
    TlasBuilder::ALL
        .iter()
        .enumerate()
        .map(|(k, &builder)| BuildRow {
            spread,
            instances: n,
            builder,
            build_ms: median(&mut build_ms[k]),
            sah_cost: tlases[k].stats.sah_cost,
            depth: tlases[k].stats.depth,
            rays: rays.len(),
            trace_ms: median(&mut trace_ms[k]),
            identical: same_hits(&hits[0], &hits[k]),
        })
        .collect()
}

/// Trace time (ms) of `rays` through `accel` with `tlas` swapped in.
fn traced_with(accel: &mut Accel, tlas: &mut Tlas, rays: &[Ray], hits: &mut [Hit]) -> f64 {
    std::mem::swap(&mut accel.tlas, tlas);
    let ms = time_closest(accel, rays, hits);
    std::mem::swap(&mut accel.tlas, tlas);
    ms
}

fn motion(n: usize, builder: TlasBuilder, opts: &TlasOptions) -> Vec<MotionRow> {
    let settings = BuildSettings::default().with_tlas_builder(builder);
    let mut world = World::new(instance_scene(n, Spread::Uniform, 0x3107 + n as u64), &settings);
    let rays = primary_rays(&world, &outside(&world), opts.width, opts.height);
    let spacing = side(n) / (n as f32).cbrt();
    let mut rng = SplitMix(0xD1F7 + n as u64);
    let dirs: Vec<Vec3> = (0..n).map(|_| (rng.vec3() - 0.5).normalize_or_zero()).collect();
    let ids = world.accel.traced_instances();
    let at_rest = world.accel.instances.clone();
    let built_at_rest = world.accel.tlas.clone();
    let mut rows = Vec::new();
    for &moved in &opts.moves {
        for (inst, (rest, d)) in world.accel.instances.iter_mut().zip(at_rest.iter().zip(&dirs)) {
            let mut m = rest.object_to_world;
            m.translation += Vec3A::from(*d * moved * spacing);
            *inst = AccelInstance::new(rest.blas, m, world.accel.blases[rest.blas as usize].bounds());
        }
        world.accel.set_tlas_constants();
        let mut refitted = built_at_rest.clone();
        let mut rebuilt = built_at_rest.clone();
        let (mut refit_ms, mut rebuild_ms, mut refit_trace, mut rebuilt_trace) = (vec![], vec![], vec![], vec![]);
        let (mut a, mut b) = (vec![Hit::MISS; rays.len()], vec![Hit::MISS; rays.len()]);
        for pass in 0..=opts.passes {
            let start = Instant::now();
            refitted.refit(&world.accel.instances);
            let r = start.elapsed().as_secs_f64() * 1e3;
            let start = Instant::now();
            rebuilt = Tlas::build(&world.accel.instances, &ids, &settings);
            let rb = start.elapsed().as_secs_f64() * 1e3;
            let (ta, tb) = if pass % 2 == 0 {
                let ta = traced_with(&mut world.accel, &mut refitted, &rays, &mut a);
                (ta, traced_with(&mut world.accel, &mut rebuilt, &rays, &mut b))
            } else {
                let tb = traced_with(&mut world.accel, &mut rebuilt, &rays, &mut b);
                (traced_with(&mut world.accel, &mut refitted, &rays, &mut a), tb)
            };
            if pass > 0 {
                refit_ms.push(r);
                rebuild_ms.push(rb);
                refit_trace.push(ta);
                rebuilt_trace.push(tb);
            }
        }
        rows.push(MotionRow {
            instances: n,
            builder,
            moved,
            refit_ms: median(&mut refit_ms),
            rebuild_ms: median(&mut rebuild_ms),
            degradation: refitted.sah_degradation(),
            sah_ratio: refitted.stats.sah_cost / rebuilt.stats.sah_cost,
            trace_ratio: median(&mut refit_trace) / median(&mut rebuilt_trace),
            identical: same_hits(&a, &b),
        });
    }
    rows
}

pub(super) fn same_hits(a: &[Hit], b: &[Hit]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            x.t.to_bits() == y.t.to_bits()
                && x.instance == y.instance
                && x.primitive == y.primitive
                && x.u.to_bits() == y.u.to_bits()
                && x.v.to_bits() == y.v.to_bits()
        })
}

/// Seeded SplitMix64, for reproducible instance sets.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn f32(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }

    fn vec3(&mut self) -> Vec3 {
        Vec3::new(self.f32(), self.f32(), self.f32())
    }
}
