//! Traversal benchmark: the rays the renderer traces (recorded once per
//! scene and camera) traced again with every mode, timing trace work only.
//!
//! For each ray kind the recorded rays are cut into the batches the
//! renderer would hand to the traversal (one screen tile each; primary
//! batches with their tile layout), and each (mode, kind, thread count) is
//! timed as the median of `passes` passes after one warm-up pass. The
//! results of every pass are checked against `single` so a benchmark never
//! reports a mode that gives different answers.
//!
//! Reflection rays: so that every scene has some (Sponza has no mirror),
//! the recording renders with every surface a mirror (`mirror_metallic_min
//! = 0`, `mirror_roughness_max = 1`), one bounce; primary and shadow rays
//! do not depend on that.

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::accel::traverse::{trace_closest_hinted, trace_occluded_hinted, TraceHint};
use crate::accel::{Hit, Ray};
use crate::render::tiles::{record_rays, RaySet};
use crate::render::{Mode, RayKind, RayOrder, RenderSettings, World};
use crate::scene::Camera;
use crate::simd::Level;

/// A traversal configuration to time: a mode with its packet settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Variant {
    pub mode: Mode,
    pub packet_size: u32,
    pub ray_order: RayOrder,
    /// None: the best level of this CPU.
    #[serde(serialize_with = "ser_level")]
    pub simd: Option<Level>,
}

fn ser_level<S: serde::Serializer>(l: &Option<Level>, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(l.map_or("best", Level::name))
}

impl Variant {
    pub fn new(mode: Mode) -> Variant {
        Variant { mode, packet_size: 16, ray_order: RayOrder::default(), simd: None }
    }

    /// "ranged", or "ranged 8x8 rowmajor avx2" when not the defaults.
    pub fn label(&self) -> String {
        let mut s = self.mode.name().to_string();
        let d = Variant::new(self.mode);
        if self.mode == Mode::Ranged && (self.packet_size, self.ray_order) != (d.packet_size, d.ray_order) {
            s += &format!(" {0}x{0} {1}", self.packet_size, self.ray_order.name());
        }
        if let Some(l) = self.simd {
            s += &format!(" {}", l.name());
        }
        s
    }

    fn hint(&self, kind: RayKind, tile_width: u32) -> TraceHint {
        TraceHint {
            kind: Some(kind),
            tile_width,
            packet_size: self.packet_size,
            ray_order: self.ray_order,
            simd: self.simd,
        }
    }
}

/// The recorded rays of one kind, cut into tile batches.
pub struct Batches {
    pub kind: RayKind,
    pub rays: Vec<Ray>,
    /// (start, end, tile width for a full row-major tile, else 0).
    pub batches: Vec<(usize, usize, u32)>,
}

impl Batches {
    /// Cuts a recorded set at tile boundaries (`tile_size` as rendered).
    pub fn new(kind: RayKind, set: RaySet, tile_size: u32) -> Batches {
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
                let full = kind == RayKind::Primary && (i - start) % tw as usize == 0;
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
}

/// Results of one pass (closest hits or occlusion), for the check.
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

/// One pass over all batches on the current rayon pool; returns the time
/// spent tracing (wall) and the answers.
fn pass(world: &World, v: &Variant, b: &Batches, answer: &mut Answer) -> f64 {
    let accel = &world.accel;
    let t = Instant::now();
    match answer {
        Answer::Closest(hits) => {
            let mut out: Vec<&mut [Hit]> = Vec::with_capacity(b.batches.len());
            let mut rest = &mut hits[..];
            for &(s, e, _) in &b.batches {
                let (h, r) = std::mem::take(&mut rest).split_at_mut(e - s);
                out.push(h);
                rest = r;
            }
            out.into_par_iter().zip(b.batches.par_iter()).for_each(|(h, &(s, e, tw))| {
                trace_closest_hinted(accel, v.mode, &v.hint(b.kind, tw), &b.rays[s..e], h, None)
            });
        }
        Answer::Occluded(occ) => {
            let mut out: Vec<&mut [bool]> = Vec::with_capacity(b.batches.len());
            let mut rest = &mut occ[..];
            for &(s, e, _) in &b.batches {
                let (o, r) = std::mem::take(&mut rest).split_at_mut(e - s);
                out.push(o);
                rest = r;
            }
            out.into_par_iter().zip(b.batches.par_iter()).for_each(|(o, &(s, e, tw))| {
                trace_occluded_hinted(accel, v.mode, &v.hint(b.kind, tw), &b.rays[s..e], o, None)
            });
        }
    }
    t.elapsed().as_secs_f64()
}

/// One timed (scene, camera, kind, variant, threads) cell.
#[derive(Clone, Debug, Serialize)]
pub struct Measurement {
    pub scene: String,
    pub camera: String,
    pub kind: &'static str,
    pub variant: String,
    pub mode: &'static str,
    pub threads: usize,
    pub rays: usize,
    /// Median pass time in milliseconds.
    pub median_ms: f64,
    pub min_ms: f64,
    pub mrays_per_s: f64,
    /// Over `single` with the same kind and thread count.
    pub speedup: f64,
    /// Same answers as `single` in every pass.
    pub identical: bool,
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
    pub kinds: Vec<RayKind>,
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
            kinds: RayKind::ALL.to_vec(),
        }
    }
}

/// The ray sets of one camera: primary, shadow, reflection.
pub fn record(world: &World, camera: &Camera, cfg: &BenchConfig) -> Vec<Batches> {
    let base = RenderSettings { width: cfg.width, height: cfg.height, tile_size: cfg.tile_size, ..Default::default() };
    let mirrors = RenderSettings { mirror_metallic_min: 0.0, mirror_roughness_max: 1.0, max_depth: 1, ..base.clone() };
    cfg.kinds
        .iter()
        .map(|&kind| {
            let s = if kind == RayKind::Secondary { &mirrors } else { &base };
            Batches::new(kind, record_rays(world, camera, s, kind), cfg.tile_size)
        })
        .collect()
}

/// Times every variant on every ray set, for each thread count; `progress`
/// sees each measurement as it is made.
pub fn run(
    scene: &str,
    camera: &str,
    world: &World,
    sets: &[Batches],
    cfg: &BenchConfig,
    mut progress: impl FnMut(&Measurement),
) -> Vec<Measurement> {
    let mut out = Vec::new();
    for &threads in &cfg.threads {
        let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build() {
            Ok(p) => p,
            Err(e) => {
                log::warn!("cannot start {threads} threads: {e}");
                continue;
            }
        };
        for b in sets {
            if b.is_empty() {
                continue;
            }
            let fresh = || match b.kind {
                RayKind::Shadow => Answer::Occluded(vec![false; b.len()]),
                _ => Answer::Closest(vec![Hit::MISS; b.len()]),
            };
            // `single` first: the reference answers and the baseline time.
            let single = Variant::new(Mode::Single);
            let mut reference = fresh();
            let mut single_ms = 1.0;
            let mut list = vec![single];
            list.extend(cfg.variants.iter().copied().filter(|v| *v != single));
            for v in list {
                let mut answer = fresh();
                let mut times = Vec::with_capacity(cfg.passes);
                let mut identical = true;
                pool.install(|| {
                    pass(world, &v, b, &mut answer);
                    for _ in 0..cfg.passes.max(1) {
                        times.push(pass(world, &v, b, &mut answer));
                        identical &= match (&answer, &reference) {
                            _ if v == single => true,
                            (Answer::Closest(a), Answer::Closest(r)) => same_hits(a, r),
                            (a, r) => a == r,
                        };
                    }
                });
                times.sort_by(f64::total_cmp);
                let median = times[times.len() / 2];
                let ms = median * 1e3;
                if v == single {
                    single_ms = ms;
                    reference = answer;
                }
                let m = Measurement {
                    scene: scene.to_string(),
                    camera: camera.to_string(),
                    kind: b.kind.name(),
                    variant: v.label(),
                    mode: v.mode.name(),
                    threads,
                    rays: b.len(),
                    median_ms: ms,
                    min_ms: times[0] * 1e3,
                    mrays_per_s: b.len() as f64 / median * 1e-6,
                    speedup: single_ms / ms,
                    identical,
                };
                progress(&m);
                if v != single || cfg.variants.contains(&single) {
                    out.push(m);
                }
            }
        }
    }
    out
}

/// A Markdown table of measurements: one row per (scene, camera, variant,
/// threads), Mrays/s and speedup per kind.
pub fn table(ms: &[Measurement]) -> String {
    let mut s = String::from(
        "| scene | camera | mode | threads | primary Mrays/s | x | shadow Mrays/s | x | reflection Mrays/s | x |\n\
         |---|---|---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut keys: Vec<(String, String, String, usize)> = Vec::new();
    for m in ms {
        let k = (m.scene.clone(), m.camera.clone(), m.variant.clone(), m.threads);
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    for (scene, camera, variant, threads) in keys {
        let cell = |kind: RayKind| {
            ms.iter()
                .find(|m| {
                    m.scene == scene
                        && m.camera == camera
                        && m.variant == variant
                        && m.threads == threads
                        && m.kind == kind.name()
                })
                .map_or(" | ".to_string(), |m| {
                    format!("{:.2}{} | {:.2}", m.mrays_per_s, if m.identical { "" } else { " (DIFFERS)" }, m.speedup)
                })
        };
        s += &format!(
            "| {scene} | {camera} | {variant} | {threads} | {} | {} | {} |\n",
            cell(RayKind::Primary),
            cell(RayKind::Shadow),
            cell(RayKind::Secondary)
        );
    }
    s
}
