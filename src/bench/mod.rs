//! Traversal benchmark: the rays the renderer traces (recorded once per
//! scene and camera) traced again with every mode, timing trace work only.
//!
//! For each ray kind the recorded rays are cut into the batches the
//! renderer would hand to the traversal (one screen tile each; primary
//! batches with their tile layout). For each (kind, thread count) every
//! tracer (each raypack variant, and each mode of a [`Rival`] such as
//! Embree) runs one warm-up pass, then `passes` timed passes interleaved
//! round-robin (the starting tracer rotating each round), so that machine
//! noise hits all of them alike; the median is reported. The results of
//! every raypack pass are checked against `single` so a benchmark never
//! reports a mode that gives different answers; a rival's answers are
//! compared with raypack's with a tolerance ([`Agreement`]).
//!
//! Reflection rays: so that every scene has some (Sponza has no mirror),
//! the recording renders with every surface a mirror (`mirror_metallic_min
//! = 0`, `mirror_roughness_max = 1`), one bounce; primary and shadow rays
//! do not depend on that. Diffuse rays: see [`diffuse`].

pub mod builders;
pub mod deform;
pub mod diffuse;
#[cfg(feature = "embree")]
pub mod embree;
pub mod error;
pub mod refit;
pub mod tlas;

use std::time::{Duration, Instant};

use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;

use crate::accel::traverse::TraceHint;
use crate::accel::{Accel, Hit, Ray, RayCost};
use crate::render::tiles::{record_rays, RaySet};
use crate::render::{Mode, RayKind, RayOrder, RayQueries, RenderSettings, World};
use crate::scene::{AlphaMode, Camera, Scene};
use crate::simd::Level;

/// The kinds of ray the benchmark traces: the renderer's three, and
/// diffuse rays (a bench and `raycast` kind only, see [`diffuse`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Primary,
    Shadow,
    /// Reflection rays (every surface a mirror in the bench).
    Reflection,
    /// One cosine-weighted hemisphere ray per primary hit.
    Diffuse,
}

impl Kind {
    pub const ALL: [Kind; 4] = [Kind::Primary, Kind::Shadow, Kind::Reflection, Kind::Diffuse];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Primary => "primary",
            Kind::Shadow => "shadow",
            Kind::Reflection => "reflection",
            Kind::Diffuse => "diffuse",
        }
    }

    /// The renderer's kind whose settings and recorded rays these are:
    /// diffuse rays are secondary rays.
    pub fn ray_kind(self) -> RayKind {
        match self {
            Kind::Primary => RayKind::Primary,
            Kind::Shadow => RayKind::Shadow,
            Kind::Reflection | Kind::Diffuse => RayKind::Reflection,
        }
    }

    /// The kind the traversal's hint names. Diffuse rays are none of the
    /// renderer's kinds, so that `auto` learns their costs apart from
    /// reflection rays' (`accel::traverse::auto`): the bench alternates
    /// the two, and either would mislead the other for a while.
    fn hint_kind(self) -> Option<RayKind> {
        (self != Kind::Diffuse).then(|| self.ray_kind())
    }

    /// Occlusion queries (shadow rays) rather than closest hits.
    pub fn occlusion(self) -> bool {
        self == Kind::Shadow
    }
}

/// The rays of `kind` for `camera` with `settings` (the renderer's for
/// primary, shadow and reflection rays, [`diffuse::record`] for diffuse).
pub fn record_kind(world: &World, camera: &Camera, settings: &RenderSettings, kind: Kind) -> RaySet {
    match kind {
        Kind::Diffuse => diffuse::record(world, camera, settings),
        _ => record_rays(world, camera, settings, kind.ray_kind()),
    }
}

/// Makes every material opaque, so that traversal does no alpha test and
/// its hits are pure geometry (comparable with a tracer that has none).
/// raypack's triangle test is double-sided in any case.
pub fn make_geometry_only(scene: &mut Scene) {
    for m in &mut scene.materials {
        m.alpha_mode = AlphaMode::Opaque;
    }
}

/// A traversal configuration to time: a mode with its packet settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Variant {
    pub mode: Mode,
    pub packet_size: u32,
    pub ray_order: RayOrder,
    /// None: the best level of this CPU.
    #[serde(serialize_with = "ser_level")]
    pub simd: Option<Level>,
    /// Exact mode (`crate::exact`): the doubtful rays re-evaluated in f64.
    pub exact: bool,
}

fn ser_level<S: serde::Serializer>(l: &Option<Level>, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(l.map_or("best", Level::name))
}

impl Variant {
    pub fn new(mode: Mode) -> Variant {
        Variant { mode, packet_size: 16, ray_order: RayOrder::default(), simd: None, exact: false }
    }

    /// "ranged", or "ranged 8x8 rowmajor avx2" when not the defaults
    /// (" exact" for exact mode).
    pub fn label(&self) -> String {
        let mut s = self.mode.name().to_string();
        let d = Variant::new(self.mode);
        if self.mode == Mode::Ranged && (self.packet_size, self.ray_order) != (d.packet_size, d.ray_order) {
            s += &format!(" {0}x{0} {1}", self.packet_size, self.ray_order.name());
        }
        if let Some(l) = self.simd {
            s += &format!(" {}", l.name());
        }
        if self.exact {
            s += " exact";
        }
        s
    }

    fn hint(&self, kind: Kind, tile_width: u32) -> TraceHint {
        TraceHint {
            kind: kind.hint_kind(),
            tile_width,
            packet_size: self.packet_size,
            ray_order: self.ray_order,
            simd: self.simd,
            ..TraceHint::default()
        }
    }
}

/// Another tracer timed beside raypack on exactly the same batches (Embree
/// with `--features embree`). Every slot of `hits`/`occluded` is written;
/// invalid rays (`Ray::is_valid`) miss.
pub trait Rival: Sync {
    /// "embree".
    fn name(&self) -> &str;
    /// Its modes, e.g. "single", "packet16"; `mode` below indexes these.
    /// The first is its single-ray mode (the `single / single` ratio).
    fn modes(&self) -> Vec<String>;
    /// Closest hits of one batch; `tile_width` as in `TraceHint::tile_width`.
    fn closest(&self, mode: usize, rays: &[Ray], tile_width: u32, hits: &mut [Hit]);
    /// Occlusion of one batch.
    fn occluded(&self, mode: usize, rays: &[Ray], tile_width: u32, occluded: &mut [bool]);
    /// Builds its acceleration structure for `world` once per build
    /// setting it reports (on `threads` threads), returning (label, time).
    fn time_builds(&self, world: &World, threads: usize) -> Vec<(String, Duration)>;
    /// Facts for the report (version, ISA...), as (key, value).
    fn describe(&self) -> Vec<(String, String)>;
}

/// The recorded rays of one kind, cut into tile batches.
pub struct Batches {
    pub kind: Kind,
    pub rays: Vec<Ray>,
    /// (start, end, tile width for a full row-major tile, else 0).
    pub batches: Vec<(usize, usize, u32)>,
}

impl Batches {
    /// Cuts a recorded set at tile boundaries (`tile_size` as rendered).
    pub fn new(kind: Kind, set: RaySet, tile_size: u32) -> Batches {
        let w = set.width.max(1);
        let ts = tile_size.max(1);
        let tile_of = |p: u32| ((p / w) / ts, (p % w) / ts);
        let mut batches = Vec::new();
        let mut start = 0;
        for i in 1..=set.pixels.len() {
            if i == set.pixels.len() || tile_of(set.pixels[i]) != tile_of(set.pixels[start]) {
                let px = &set.pixels[start..i];
                let xs = px.iter().map(|p| p % w);
                let (x0, x1) = (xs.clone().min().unwrap_or(0), xs.max().unwrap_or(0));
                let tw = x1 - x0 + 1;
                let full = kind == Kind::Primary && (i - start) % tw as usize == 0;
                batches.push((start, i, if full { tw } else { 0 }));
                start = i;
            }
        }
        Batches { kind, rays: set.rays, batches }
    }

    pub fn len(&self) -> usize {
        self.rays.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rays.is_empty()
    }

    fn fresh(&self) -> Answer {
        if self.kind.occlusion() {
            Answer::Occluded(vec![false; self.len()])
        } else {
            Answer::Closest(vec![Hit::MISS; self.len()])
        }
    }
}

/// Results of one pass (closest hits or occlusion), for the checks.
#[derive(PartialEq)]
enum Answer {
    Closest(Vec<Hit>),
    Occluded(Vec<bool>),
}

fn same_hits(a: &[Hit], b: &[Hit]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            x.t.to_bits() == y.t.to_bits()
                && (x.instance, x.primitive) == (y.instance, y.primitive)
                && x.u.to_bits() == y.u.to_bits()
                && x.v.to_bits() == y.v.to_bits()
        })
}

fn same_answer(a: &Answer, b: &Answer) -> bool {
    match (a, b) {
        (Answer::Closest(a), Answer::Closest(b)) => same_hits(a, b),
        (a, b) => a == b,
    }
}

/// Something timed: a raypack variant or a rival's mode.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Tracer {
    Raypack(Variant),
    Rival(usize),
}

/// The batches as disjoint output slices, one per batch.
fn split<'a, T>(out: &'a mut [T], b: &Batches) -> Vec<&'a mut [T]> {
    let mut parts = Vec::with_capacity(b.batches.len());
    let mut rest = out;
    for &(s, e, _) in &b.batches {
        let (h, r) = std::mem::take(&mut rest).split_at_mut(e - s);
        parts.push(h);
        rest = r;
    }
    parts
}

/// One pass over all batches on the current rayon pool; returns the time
/// spent tracing (wall).
/// Exact variants trace through `World::exact` (its f64 geometry is built
/// by the first, untimed, pass). Never inlined: a profiler counts exactly
/// the traced passes by toggling on this function (BENCHMARKS.md, "Where
/// the instructions go against Embree").
#[inline(never)]
fn pass(world: &World, rival: Option<&dyn Rival>, t: Tracer, b: &Batches, answer: &mut Answer) -> f64 {
    let exact = matches!(t, Tracer::Raypack(v) if v.exact).then(|| world.exact());
    let queries: &dyn RayQueries = match &exact {
        Some(e) => e,
        None => &world.accel,
    };
    let start = Instant::now();
    match answer {
        Answer::Closest(hits) => {
            let parts = split(hits, b);
            parts.into_par_iter().zip(b.batches.par_iter()).for_each(|(h, &(s, e, tw))| match t {
                Tracer::Raypack(v) => queries.closest(v.mode, &v.hint(b.kind, tw), &b.rays[s..e], h, None),
                Tracer::Rival(m) => rival.expect("a rival mode needs the rival").closest(m, &b.rays[s..e], tw, h),
            });
        }
        Answer::Occluded(occ) => {
            let parts = split(occ, b);
            parts.into_par_iter().zip(b.batches.par_iter()).for_each(|(o, &(s, e, tw))| match t {
                Tracer::Raypack(v) => queries.occluded(v.mode, &v.hint(b.kind, tw), &b.rays[s..e], o, None),
                Tracer::Rival(m) => rival.expect("a rival mode needs the rival").occluded(m, &b.rays[s..e], tw, o),
            });
        }
    }
    start.elapsed().as_secs_f64()
}

/// One timed (scene, camera, kind, tracer, threads) cell.
#[derive(Clone, Debug, Serialize)]
pub struct Measurement {
    pub scene: String,
    pub camera: String,
    pub kind: &'static str,
    /// "raypack", or the rival's name.
    pub tracer: String,
    /// The row label: raypack's variant label, or "<rival> <mode>".
    pub variant: String,
    pub mode: String,
    pub threads: usize,
    pub rays: usize,
    /// Median pass time in milliseconds.
    pub median_ms: f64,
    pub min_ms: f64,
    pub mrays_per_s: f64,
    /// Over the same tracer's `single` with the same kind and thread count.
    pub speedup: f64,
    /// raypack rows: same answers as `single` in every pass. Rival rows:
    /// None (see [`Agreement`]).
    pub identical: Option<bool>,
}

/// raypack against the rival for one (scene, camera, kind, threads), from
/// the medians of one interleaved run. Ratios above 1: raypack is faster.
#[derive(Clone, Debug, Serialize)]
pub struct Ratio {
    pub scene: String,
    pub camera: String,
    pub kind: &'static str,
    pub threads: usize,
    pub raypack_best: String,
    pub raypack_best_mrays_per_s: f64,
    pub rival_best: String,
    pub rival_best_mrays_per_s: f64,
    /// raypack's best mode over the rival's best mode.
    pub best_ratio: f64,
    /// raypack `single` over the rival's single-ray mode.
    pub single_ratio: f64,
}

/// How well a rival's answers agree with raypack `single`'s on one ray set.
/// A closest hit agrees when both miss, or both hit with t within
/// [`t_tolerance`]; an occlusion answer when both say the same.
#[derive(Clone, Debug, Serialize)]
pub struct Agreement {
    pub scene: String,
    pub camera: String,
    pub kind: &'static str,
    /// The rival's mode ("embree single", ...).
    pub rival: String,
    pub rays: usize,
    /// Rays where raypack and the rival agree on hit or miss.
    pub hit_miss_agree: usize,
    /// Hit by raypack only / by the rival only.
    pub raypack_only: usize,
    pub rival_only: usize,
    /// Hit (occluded) by both.
    pub both_hit: usize,
    /// Closest hits: of `both_hit`, those with t within tolerance, and
    /// those with the same instance and triangle (None for occlusion).
    pub t_agree: Option<usize>,
    pub same_primitive: Option<usize>,
    /// Disagreeing rays (closest hits) that one tracer hit on a triangle's
    /// edge (a barycentric below [`EDGE`]) and the other missed or hit
    /// another triangle: a ray through a shared edge, which a watertight
    /// test (raypack's) never lets through and Embree's non-robust one can.
    pub edge: Option<usize>,
    /// Disagreeing rays that hit the same triangle with t within
    /// [`t_resolution`]: what f32 can resolve for that ray and triangle.
    pub resolution: Option<usize>,
    /// Disagreeing rays that are neither.
    pub unexplained: usize,
    /// Agreeing rays (hit/miss, and t when both hit) over all rays.
    pub fraction: f64,
    /// Largest |t difference| / tolerance over rays both hit.
    pub worst_t_over_tolerance: f64,
}

/// The tolerance on t between two tracers: 1e-4 relative, plus 4 ulps of
/// the origin's largest coordinate (the rounding of the hit point's
/// position) in units of the ray's direction.
pub fn t_tolerance(ray: &Ray, t: f32) -> f32 {
    let m = ray.origin.abs().max_element();
    let ulp = m.next_up() - m;
    1e-4 * t.abs() + 4.0 * ulp / ray.dir.length()
}

/// A barycentric coordinate below this puts a hit on the triangle's edge.
pub const EDGE: f32 = 1e-4;

/// The t difference f32 cannot resolve between two tracers' hits of one
/// triangle: [`t_tolerance`]'s relative part, plus 32 ulps of the largest
/// coordinate among the ray's origin and the triangle's vertices (a
/// ray/triangle test's t is a quotient of products of coordinate
/// differences, each rounded at that scale) divided by |n . d| for the
/// triangle's unit normal n (a plane distance becomes t over it: grazing
/// rays). 32 covers the worst seen on Sponza (about 22) with margin.
pub fn t_resolution(ray: &Ray, t: f32, triangle: [Vec3; 3]) -> f32 {
    let m = triangle.iter().map(|v| v.abs().max_element()).fold(ray.origin.abs().max_element(), f32::max);
    let ulp = m.next_up() - m;
    let cos = (triangle[1] - triangle[0]).cross(triangle[2] - triangle[0]).normalize_or_zero().dot(ray.dir).abs();
    1e-4 * t.abs() + 32.0 * ulp / cos
}

/// The world-space vertices of the triangle `hit` hit.
fn hit_triangle(scene: &Scene, hit: &Hit) -> [Vec3; 3] {
    let inst = &scene.instances[hit.instance as usize];
    scene.meshes[inst.mesh as usize].triangle(hit.primitive as usize).map(|p| inst.transform.transform_point3(p))
}

fn on_edge(h: &Hit) -> bool {
    h.is_hit() && h.u.min(h.v).min(1.0 - h.u - h.v) < EDGE
}

fn agreement(scene: &Scene, rays: &[Ray], ours: &Answer, theirs: &Answer) -> Agreement {
    let mut a = Agreement {
        scene: String::new(),
        camera: String::new(),
        kind: "",
        rival: String::new(),
        rays: rays.len(),
        hit_miss_agree: 0,
        raypack_only: 0,
        rival_only: 0,
        both_hit: 0,
        t_agree: None,
        same_primitive: None,
        edge: None,
        resolution: None,
        unexplained: 0,
        fraction: 1.0,
        worst_t_over_tolerance: 0.0,
    };
    let mut agree = 0;
    match (ours, theirs) {
        (Answer::Closest(o), Answer::Closest(t)) => {
            let (mut t_agree, mut same, mut edge, mut resolution) = (0, 0, 0, 0);
            for ((r, x), y) in rays.iter().zip(o).zip(t) {
                let explain = |edge: &mut usize, resolution: &mut usize, unexplained: &mut usize| {
                    if x.key() == y.key() && (x.t - y.t).abs() <= t_resolution(r, x.t, hit_triangle(scene, x)) {
                        *resolution += 1;
                    } else if x.key() != y.key() && (on_edge(x) || on_edge(y)) {
                        *edge += 1;
                    } else {
                        *unexplained += 1;
                    }
                };
                match (x.is_hit(), y.is_hit()) {
                    (true, true) => {
                        a.hit_miss_agree += 1;
                        a.both_hit += 1;
                        let tol = t_tolerance(r, x.t);
                        let off = ((x.t - y.t).abs() / tol) as f64;
                        a.worst_t_over_tolerance = a.worst_t_over_tolerance.max(off);
                        if (x.t - y.t).abs() <= tol {
                            t_agree += 1;
                            agree += 1;
                        } else {
                            explain(&mut edge, &mut resolution, &mut a.unexplained);
                        }
                        if (x.instance, x.primitive) == (y.instance, y.primitive) {
                            same += 1;
                        }
                    }
                    (false, false) => {
                        a.hit_miss_agree += 1;
                        agree += 1;
                    }
                    (true, false) => {
                        a.raypack_only += 1;
                        explain(&mut edge, &mut resolution, &mut a.unexplained);
                    }
                    (false, true) => {
                        a.rival_only += 1;
                        explain(&mut edge, &mut resolution, &mut a.unexplained);
                    }
                }
            }
            (a.t_agree, a.same_primitive) = (Some(t_agree), Some(same));
            (a.edge, a.resolution) = (Some(edge), Some(resolution));
        }
        (Answer::Occluded(o), Answer::Occluded(t)) => {
            for (&x, &y) in o.iter().zip(t) {
                match (x, y) {
                    (true, false) => {
                        a.raypack_only += 1;
                        a.unexplained += 1;
                    }
                    (false, true) => {
                        a.rival_only += 1;
                        a.unexplained += 1;
                    }
                    _ => {
                        a.hit_miss_agree += 1;
                        agree += 1;
                        a.both_hit += x as usize;
                    }
                }
            }
        }
        _ => unreachable!("both answers are of the ray set's query"),
    }
    if !rays.is_empty() {
        a.fraction = agree as f64 / rays.len() as f64;
    }
    a
}

/// A build time: the median of the interleaved builds.
#[derive(Clone, Debug, Serialize)]
pub struct BuildTime {
    pub scene: String,
    /// "raypack BLAS", "raypack BLAS+TLAS", "embree HIGH"...
    pub what: String,
    pub threads: usize,
    pub median_ms: f64,
    pub builds: usize,
}

/// The BVH a scene was timed with: one per `--builder`.
#[derive(Clone, Debug, Serialize)]
pub struct TreeReport {
    pub scene: String,
    pub builder: String,
    /// Triangle-weighted mean BLAS SAH cost (`AccelStats::blas_sah_cost`).
    pub sah_cost: f32,
    /// Binary BLAS nodes, all meshes.
    pub nodes: usize,
    pub triangles: usize,
    /// Triangle references in leaves (`references / triangles`: the SBVH's duplication).
    pub references: usize,
    /// Wall time of `Accel::build` (BLASes and TLAS).
    pub build_ms: f64,
}

impl TreeReport {
    pub fn new(scene: &str, world: &crate::render::World) -> TreeReport {
        let a = world.accel.stats();
        TreeReport {
            scene: scene.to_string(),
            builder: world.accel.settings.builder.to_string(),
            sah_cost: a.blas_sah_cost,
            nodes: a.blas_nodes,
            triangles: a.blas_triangles,
            references: a.blas_references,
            build_ms: world.build_time.as_secs_f64() * 1e3,
        }
    }
}

impl std::fmt::Display for TreeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "BVH {}: SAH cost {:.2}, {} nodes, {} references to {} triangles (x{:.3}), build {:.0} ms",
            self.builder,
            self.sah_cost,
            self.nodes,
            self.references,
            self.triangles,
            self.references as f64 / self.triangles.max(1) as f64,
            self.build_ms
        )
    }
}

/// Everything one `raypack bench` run measured, for `--json`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    /// CPU model, SIMD level, thread counts, and what the rival reports.
    #[serde(serialize_with = "ser_pairs")]
    pub machine: Vec<(String, String)>,
    pub measurements: Vec<Measurement>,
    pub ratios: Vec<Ratio>,
    pub agreement: Vec<Agreement>,
    pub builds: Vec<BuildTime>,
    pub trees: Vec<TreeReport>,
    pub work: Vec<Work>,
}

/// What `single` does per ray of one set: the traversal's work counters
/// (`RayCost`), for saying where the time goes.
#[derive(Clone, Debug, Serialize)]
pub struct Work {
    pub scene: String,
    pub camera: String,
    pub kind: &'static str,
    pub rays: usize,
    /// Wide nodes tested (one SIMD test of up to eight child boxes each), TLAS and BLAS.
    pub nodes_per_ray: f64,
    /// Triangles tested (in groups of up to eight lanes).
    pub triangles_per_ray: f64,
}

impl Work {
    /// Counts `single`'s work on every ray of `b` (untimed).
    pub fn count(scene: &str, camera: &str, world: &World, b: &Batches) -> Work {
        let mut costs = vec![RayCost::default(); b.len()];
        let hint = Variant::new(Mode::Single).hint(b.kind, 0);
        let mut answer = b.fresh();
        match &mut answer {
            Answer::Closest(h) => world.accel.closest(Mode::Single, &hint, &b.rays, h, Some(&mut costs)),
            Answer::Occluded(o) => world.accel.occluded(Mode::Single, &hint, &b.rays, o, Some(&mut costs)),
        }
        let per_ray = |f: fn(&RayCost) -> u32| costs.iter().map(|c| f(c) as f64).sum::<f64>() / b.len().max(1) as f64;
        Work {
            scene: scene.into(),
            camera: camera.into(),
            kind: b.kind.name(),
            rays: b.len(),
            nodes_per_ray: per_ray(|c| c.nodes),
            triangles_per_ray: per_ray(|c| c.triangles),
        }
    }
}

impl std::fmt::Display for Work {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {:.1} nodes {:.1} triangles", self.kind, self.nodes_per_ray, self.triangles_per_ray)
    }
}

/// (key, value) pairs as a JSON object, in order.
fn ser_pairs<S: serde::Serializer>(pairs: &[(String, String)], s: S) -> Result<S::Ok, S::Error> {
    s.collect_map(pairs.iter().map(|(k, v)| (k, v)))
}

/// The CPU model from /proc/cpuinfo (Linux), else "unknown".
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).map(|m| m.trim().into())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// What to run.
#[derive(Clone, Debug)]
pub struct BenchConfig {
    pub width: u32,
    pub height: u32,
    pub tile_size: u32,
    pub passes: usize,
    pub threads: Vec<usize>,
    pub variants: Vec<Variant>,
    pub kinds: Vec<Kind>,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig {
            width: 1280,
            height: 720,
            tile_size: 16,
            passes: 5,
            threads: vec![1, std::thread::available_parallelism().map_or(1, |n| n.get())],
            variants: Mode::ALL.into_iter().map(Variant::new).collect(),
            kinds: Kind::ALL.to_vec(),
        }
    }
}

/// The ray sets of one camera, one per configured kind.
pub fn record(world: &World, camera: &Camera, cfg: &BenchConfig) -> Vec<Batches> {
    let base = RenderSettings { width: cfg.width, height: cfg.height, tile_size: cfg.tile_size, ..Default::default() };
    let mirrors = RenderSettings { mirror_metallic_min: 0.0, mirror_roughness_max: 1.0, max_depth: 1, ..base.clone() };
    cfg.kinds
        .iter()
        .map(|&kind| {
            let s = if kind == Kind::Reflection { &mirrors } else { &base };
            Batches::new(kind, record_kind(world, camera, s, kind), cfg.tile_size)
        })
        .collect()
}

fn median(times: &mut [f64]) -> f64 {
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// Wall time (ms) of one `single`-mode pass of closest-hit queries over
/// `rays`, in tile-sized batches on the current pool.
fn time_closest(accel: &Accel, rays: &[Ray], hits: &mut [Hit]) -> f64 {
    let start = Instant::now();
    hits.par_chunks_mut(256).zip(rays.par_chunks(256)).for_each(|(h, r)| {
        crate::accel::traverse::trace_closest(accel, Mode::Single, r, h, None);
    });
    start.elapsed().as_secs_f64() * 1e3
}

/// Times every variant (and every mode of `rival`) on every ray set, for
/// each thread count, passes interleaved; `progress` sees each measurement
/// as it is made. Agreement with the rival is taken at the first thread
/// count (answers do not depend on it).
pub fn run(
    scene: &str,
    camera: &str,
    world: &World,
    sets: &[Batches],
    cfg: &BenchConfig,
    rival: Option<&dyn Rival>,
    mut progress: impl FnMut(&Measurement),
) -> Report {
    let mut report = Report::default();
    let single = Variant::new(Mode::Single);
    let mut tracers = vec![Tracer::Raypack(single)];
    tracers.extend(cfg.variants.iter().copied().filter(|v| *v != single).map(Tracer::Raypack));
    let rival_modes = rival.map_or_else(Vec::new, |r| r.modes());
    tracers.extend((0..rival_modes.len()).map(Tracer::Rival));
    let rival_name = rival.map_or("", |r| r.name());
    let label = |t: Tracer| match t {
        Tracer::Raypack(v) => v.label(),
        Tracer::Rival(m) => format!("{rival_name} {}", rival_modes[m]),
    };
    for (ti, &threads) in cfg.threads.iter().enumerate() {
        let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build() {
            Ok(p) => p,
            Err(e) => {
                log::warn!("cannot start {threads} threads: {e}");
                continue;
            }
        };
        for b in sets.iter().filter(|b| !b.is_empty()) {
            let n = tracers.len();
            let mut times = vec![Vec::with_capacity(cfg.passes); n];
            let mut identical = vec![true; n];
            pool.install(|| {
                // `single`'s warm-up gives the reference answers (`single
                // exact`'s for exact variants).
                let mut reference = b.fresh();
                pass(world, rival, tracers[0], b, &mut reference);
                let exact_reference = tracers.iter().any(|t| matches!(t, Tracer::Raypack(v) if v.exact)).then(|| {
                    let mut a = b.fresh();
                    pass(world, rival, Tracer::Raypack(Variant { exact: true, ..single }), b, &mut a);
                    a
                });
                let mut scratch = b.fresh();
                for &t in &tracers[1..] {
                    pass(world, rival, t, b, &mut scratch);
                    if let (Tracer::Rival(_), 0) = (t, ti) {
                        let mut a = agreement(&world.scene, &b.rays, &reference, &scratch);
                        (a.scene, a.camera, a.kind, a.rival) = (scene.into(), camera.into(), b.kind.name(), label(t));
                        report.agreement.push(a);
                    }
                }
                for p in 0..cfg.passes.max(1) {
                    for j in (0..n).map(|j| (j + p) % n) {
                        times[j].push(pass(world, rival, tracers[j], b, &mut scratch));
                        if let Tracer::Raypack(v) = tracers[j] {
                            let expected = if v.exact { exact_reference.as_ref() } else { None };
                            identical[j] &= same_answer(&scratch, expected.unwrap_or(&reference));
                        }
                    }
                }
            });
            let medians: Vec<f64> = times.iter_mut().map(|t| median(t) * 1e3).collect();
            let rival_single = tracers.iter().position(|&t| t == Tracer::Rival(0));
            let mut cells = Vec::with_capacity(n);
            for (j, &t) in tracers.iter().enumerate() {
                let base = match t {
                    Tracer::Raypack(_) => medians[0],
                    Tracer::Rival(_) => rival_single.map_or(medians[j], |k| medians[k]),
                };
                let m = Measurement {
                    scene: scene.to_string(),
                    camera: camera.to_string(),
                    kind: b.kind.name(),
                    tracer: match t {
                        Tracer::Raypack(_) => "raypack".into(),
                        Tracer::Rival(_) => rival_name.into(),
                    },
                    variant: label(t),
                    mode: match t {
                        Tracer::Raypack(v) => v.mode.name().into(),
                        Tracer::Rival(m) => rival_modes[m].clone(),
                    },
                    threads,
                    rays: b.len(),
                    median_ms: medians[j],
                    min_ms: times[j][0] * 1e3,
                    mrays_per_s: b.len() as f64 / medians[j] * 1e-3,
                    speedup: base / medians[j],
                    identical: matches!(t, Tracer::Raypack(_)).then_some(identical[j]),
                };
                progress(&m);
                // `single` is always timed (the baseline), reported when asked for.
                if j > 0 || cfg.variants.contains(&single) {
                    report.measurements.push(m.clone());
                }
                cells.push(m);
            }
            if let Some(k) = rival_single {
                let best = |raypack: bool| {
                    cells
                        .iter()
                        .filter(|m| (m.tracer == "raypack") == raypack)
                        .min_by(|x, y| x.median_ms.total_cmp(&y.median_ms))
                        .expect("both tracers have a row")
                };
                let (ours, theirs) = (best(true), best(false));
                report.ratios.push(Ratio {
                    scene: scene.into(),
                    camera: camera.into(),
                    kind: b.kind.name(),
                    threads,
                    raypack_best: ours.variant.clone(),
                    raypack_best_mrays_per_s: ours.mrays_per_s,
                    rival_best: theirs.variant.clone(),
                    rival_best_mrays_per_s: theirs.mrays_per_s,
                    best_ratio: theirs.median_ms / ours.median_ms,
                    single_ratio: medians[k] / medians[0],
                });
            }
        }
    }
    report
}

/// Build times of raypack (`Accel::build`: all BLASes, BLASes plus TLAS,
/// and the thread time of the BLASes' collapse to 8-wide nodes, part of the
/// first) and of the rival's builds, per thread count, `reps` builds each
/// interleaved (raypack, then the rival's), medians.
pub fn time_builds(world: &World, threads: &[usize], reps: usize, rival: &dyn Rival) -> Vec<BuildTime> {
    let mut out = Vec::new();
    for &n in threads {
        let Ok(pool) = rayon::ThreadPoolBuilder::new().num_threads(n.max(1)).build() else { continue };
        let mut times: Vec<(String, Vec<f64>)> = Vec::new();
        let mut add = |what: String, d: Duration| match times.iter_mut().find(|(w, _)| *w == what) {
            Some((_, v)) => v.push(d.as_secs_f64()),
            None => times.push((what, vec![d.as_secs_f64()])),
        };
        for _ in 0..reps.max(1) {
            let (accel, total) = pool.install(|| {
                let start = Instant::now();
                let accel = Accel::build(&world.scene, &world.accel.settings);
                (accel, start.elapsed())
            });
            let builder = world.accel.settings.builder;
            add(format!("raypack BLAS ({builder})"), accel.blas_build_time);
            add(format!("raypack BLAS+TLAS ({builder})"), total);
            add(format!("raypack BLAS collapse to 8-wide, thread time ({builder})"), accel.stats().blas_collapse_time);
            for (what, d) in rival.time_builds(world, n) {
                add(what, d);
            }
        }
        for (what, mut v) in times {
            out.push(BuildTime {
                scene: world.scene.name.clone(),
                what,
                threads: n,
                median_ms: median(&mut v) * 1e3,
                builds: v.len(),
            });
        }
    }
    out
}

/// A Markdown table of measurements: one row per (scene, camera, variant,
/// threads), Mrays/s and speedup per kind.
pub fn table(ms: &[Measurement]) -> String {
    let mut s = String::from("| scene | camera | mode | threads |");
    for k in Kind::ALL {
        s += &format!(" {} Mrays/s | x |", k.name());
    }
    s += "\n|---|---|---|---:|";
    s += &"---:|---:|".repeat(Kind::ALL.len());
    s += "\n";
    let mut keys: Vec<(String, String, String, usize)> = Vec::new();
    for m in ms {
        let k = (m.scene.clone(), m.camera.clone(), m.variant.clone(), m.threads);
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    for (scene, camera, variant, threads) in keys {
        let cell = |kind: Kind| {
            ms.iter()
                .find(|m| {
                    m.scene == scene
                        && m.camera == camera
                        && m.variant == variant
                        && m.threads == threads
                        && m.kind == kind.name()
                })
                .map_or(" | ".to_string(), |m| {
                    let differs = if m.identical == Some(false) { " (DIFFERS)" } else { "" };
                    format!("{:.2}{differs} | {:.2}", m.mrays_per_s, m.speedup)
                })
        };
        s += &format!("| {scene} | {camera} | {variant} | {threads} |");
        for k in Kind::ALL {
            s += &format!(" {} |", cell(k));
        }
        s += "\n";
    }
    s
}

/// The ratios as a Markdown table.
pub fn ratio_table(rs: &[Ratio]) -> String {
    let mut s = String::from(
        "| scene | camera | kind | threads | raypack best | Mrays/s | rival best | Mrays/s | best / best | single / single |\n\
         |---|---|---|---:|---|---:|---|---:|---:|---:|\n",
    );
    for r in rs {
        s += &format!(
            "| {} | {} | {} | {} | {} | {:.2} | {} | {:.2} | {:.2}x | {:.2}x |\n",
            r.scene,
            r.camera,
            r.kind,
            r.threads,
            r.raypack_best,
            r.raypack_best_mrays_per_s,
            r.rival_best,
            r.rival_best_mrays_per_s,
            r.best_ratio,
            r.single_ratio
        );
    }
    s
}

/// The agreement as a Markdown table.
pub fn agreement_table(a: &[Agreement]) -> String {
    let mut s = String::from(
        "| scene | camera | kind | against | rays | hit/miss agree | raypack only | rival only | both hit | t within tol. | same triangle | worst dt/tol | agreement | edge | f32 resolution | unexplained |\n\
         |---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    let opt = |v: Option<usize>| v.map_or("-".to_string(), |v| v.to_string());
    for g in a {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.3} | {:.4}% | {} | {} | {} |\n",
            g.scene,
            g.camera,
            g.kind,
            g.rival,
            g.rays,
            g.hit_miss_agree,
            g.raypack_only,
            g.rival_only,
            g.both_hit,
            opt(g.t_agree),
            opt(g.same_primitive),
            g.worst_t_over_tolerance,
            g.fraction * 100.0,
            opt(g.edge),
            opt(g.resolution),
            g.unexplained
        );
    }
    s
}

/// The build times as a Markdown table.
pub fn build_table(b: &[BuildTime]) -> String {
    let mut s = String::from("| scene | build | threads | median ms | builds |\n|---|---|---:|---:|---:|\n");
    for t in b {
        s += &format!("| {} | {} | {} | {:.1} | {} |\n", t.scene, t.what, t.threads, t.median_ms, t.builds);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::BuildSettings;
    use crate::scene::procedural::default_scene;

    #[test]
    fn geometry_only_turns_the_alpha_test_off() {
        let mut scene = default_scene();
        scene.materials[0].alpha_mode = AlphaMode::Mask { cutoff: 0.5 };
        assert!(Accel::build(&scene, &BuildSettings::default()).has_alpha_test());
        make_geometry_only(&mut scene);
        assert!(!Accel::build(&scene, &BuildSettings::default()).has_alpha_test());
    }

    #[test]
    fn tolerance_is_relative_plus_origin_ulps() {
        let r = Ray::new(Vec3::new(1024.0, 0.0, 0.0), Vec3::new(0.0, 2.0, 0.0), 0.0, f32::INFINITY);
        // ulp(1024) = 2^-13, 4 of them over |dir| = 2.
        assert_eq!(t_tolerance(&r, 0.0), 4.0 * 2f32.powi(-13) / 2.0);
        assert_eq!(t_tolerance(&r, 10.0), 1e-4 * 10.0 + 2f32.powi(-12));
    }

    #[test]
    fn resolution_grows_as_rays_graze() {
        let tri = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 1.0)];
        let head_on = Ray::new(Vec3::new(0.2, 1.0, 0.2), Vec3::NEG_Y, 0.0, f32::INFINITY);
        let grazing = Ray::new(Vec3::new(0.2, 1.0, 0.2), Vec3::new(1.0, -0.01, 0.0).normalize(), 0.0, f32::INFINITY);
        // 32 ulps of 1 (the largest coordinate) over |n . d|.
        assert_eq!(t_resolution(&head_on, 0.0, tri), 32.0 * f32::EPSILON);
        let r = t_resolution(&grazing, 0.0, tri);
        assert!((r / (32.0 * f32::EPSILON / grazing.dir.y.abs()) - 1.0).abs() < 1e-5, "{r}");
        assert!(on_edge(&Hit { t: 1.0, instance: 0, primitive: 0, u: 0.5, v: 0.5 }));
        assert!(!on_edge(&Hit { t: 1.0, instance: 0, primitive: 0, u: 0.3, v: 0.3 }));
    }
}
