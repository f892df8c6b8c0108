//! Run time against error (`raypack bench --error`, and the viewer's quick
//! sweep of its view): every knob of the renderer and of the BVH builders
//! swept one at a time from the defaults, each configuration
//! timed (medians of interleaved passes) and compared with a reference
//! image (the renderer on exact f64 geometry at high supersampling, see
//! `reference::render`) by FLIP and PSNR, and its rays with the f64
//! reference ([`geometry`]). The report lists every configuration, the
//! Pareto front of time against mean FLIP, and the equal-time and
//! equal-error winners ([`summary`], [`plot`]).

pub mod geometry;
pub mod image;
pub mod plot;
pub mod summary;

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::accel::{BuildSettings, Builder, TlasBuilder};
use crate::reference::Reference;
use crate::render::{render_samples, with_queries, Frame, Mode, RayKind, RenderSettings, SpawnOffset, World};
use crate::scene::Camera;

use super::Kind;
pub use geometry::GeometryError;
pub use image::ImageError;

/// Depth of the reference image's bounces (deeper than any swept value,
/// so that depth is an error like any other).
pub const REFERENCE_DEPTH: u32 = 8;

/// Frame budgets of the equal-time table, in ms.
pub const TIME_BUDGETS: [f64; 2] = [33.0, 100.0];

/// Mean FLIP of the equal-error table.
pub const ERROR_BUDGET: f64 = 0.01;

/// What to run.
#[derive(Clone, Debug)]
pub struct ErrorOptions {
    pub width: u32,
    pub height: u32,
    /// Samples per pixel of the reference image.
    pub reference_samples: u32,
    /// Timed passes per configuration (medians), after one untimed pass
    /// that gives the image.
    pub passes: usize,
    /// Rays per kind compared with the reference per configuration (every
    /// n-th ray of the set).
    pub geometry_rays: usize,
    /// The settings the sweep starts from (its `default` configuration) and
    /// varies one knob at a time; its size is `width` x `height`, and
    /// jitter and debug views are off (the reference shades).
    pub base: RenderSettings,
    /// Set to stop the sweep: it then ends with [`Cancelled`] at its next
    /// step (a configuration's image, timing pass or measure; the
    /// reference image once it is done).
    pub cancel: Option<Arc<AtomicBool>>,
}

impl Default for ErrorOptions {
    fn default() -> Self {
        ErrorOptions {
            width: 480,
            height: 270,
            reference_samples: 64,
            passes: 3,
            geometry_rays: 2000,
            base: RenderSettings::default(),
            cancel: None,
        }
    }
}

impl ErrorOptions {
    /// The viewer's quick sweep: 160x90, 4 reference samples per pixel, one
    /// timed pass, 200 rays per kind against the f64 reference, from `base`
    /// (the viewer's settings).
    pub fn quick(base: RenderSettings) -> ErrorOptions {
        ErrorOptions { width: 160, height: 90, reference_samples: 4, passes: 1, geometry_rays: 200, base, cancel: None }
    }

    /// Err([`Cancelled`]) once `cancel` is set.
    fn check(&self) -> Result<()> {
        match &self.cancel {
            Some(c) if c.load(Ordering::Relaxed) => Err(Cancelled.into()),
            _ => Ok(()),
        }
    }
}

/// A sweep stopped through [`ErrorOptions::cancel`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the sweep was cancelled")]
pub struct Cancelled;

/// One configuration: render settings, supersampling and resolution scale.
#[derive(Clone, Debug, Serialize)]
pub struct Config {
    pub name: String,
    /// The knob it turns ("default" for the defaults, "combination" for
    /// several).
    pub knob: String,
    pub settings: RenderSettings,
    pub samples: u32,
    /// Rendered at this share of the report's resolution, resampled up.
    pub scale: f32,
    /// `--no-skip` also walks the TLAS for a lone instance.
    pub no_skip: bool,
    /// Traced on BVHs of this BLAS / TLAS builder (None: the world's own).
    pub builder: Option<Builder>,
    pub tlas_builder: Option<TlasBuilder>,
}

impl Config {
    fn new(name: impl Into<String>, knob: &str, settings: RenderSettings) -> Config {
        Config {
            name: name.into(),
            knob: knob.into(),
            settings,
            samples: 1,
            scale: 1.0,
            no_skip: false,
            builder: None,
            tlas_builder: None,
        }
    }

    /// The BVH settings it traces: `own`'s, with its builders.
    fn build(&self, own: &BuildSettings) -> BuildSettings {
        BuildSettings {
            builder: self.builder.unwrap_or(own.builder),
            tlas_builder: self.tlas_builder.unwrap_or(own.tlas_builder),
            ..*own
        }
    }
}

/// The configurations swept for a scene of bounding-box diagonal `diag`
/// whose BVHs were built with `build`: one knob at a time from `base` (and
/// from `build`'s builders), then a few combinations. Texture filtering
/// is not a knob: it is each texture's glTF sampler, at the level of
/// detail the ray cones give.
pub fn configs(base: &RenderSettings, build: &BuildSettings, diag: f32) -> Vec<Config> {
    let mut out = vec![Config::new("default", "default", base.clone())];
    for kind in RayKind::ALL {
        for mode in Mode::ALL {
            if mode == base.modes.get(kind) {
                continue;
            }
            let mut s = base.clone();
            s.modes.set(kind, mode);
            out.push(Config::new(format!("{} {}", kind.name(), mode.name()), "traversal mode", s));
        }
    }
    for scale in [0.5f32, 0.75] {
        out.push(Config { scale, ..Config::new(format!("scale {scale}"), "resolution scale", base.clone()) });
    }
    for depth in [0u32, 1, 2, 5] {
        if depth != base.max_depth {
            let s = RenderSettings { max_depth: depth, ..base.clone() };
            out.push(Config::new(format!("depth {depth}"), "max depth", s));
        }
    }
    for samples in [4u32, 16] {
        out.push(Config { samples, ..Config::new(format!("{samples} samples"), "samples", base.clone()) });
    }
    // On/off knobs: the one not already set in `base` (the viewer's may be off).
    type Switch = fn(&mut RenderSettings) -> &mut bool;
    let switches: [(&str, Switch); 3] = [
        ("shadows", |s| &mut s.shadows),
        ("reflections", |s| &mut s.reflections),
        ("refractions", |s| &mut s.refractions),
    ];
    for (knob, switch) in switches {
        let mut s = base.clone();
        let on = switch(&mut s);
        *on = !*on;
        let name = format!("{} {knob}", if *on { "with" } else { "no" });
        out.push(Config::new(name, knob, s));
    }
    for (name, eps) in [("offset 1e-4", 1e-4), ("offset 1e-3 scene", 1e-3 * diag)] {
        let s = RenderSettings { spawn_offset: SpawnOffset::Fixed(eps), ..base.clone() };
        out.push(Config::new(name, "secondary-ray offset", s));
    }
    if !base.no_skip {
        out.push(Config {
            no_skip: true,
            ..Config::new("no skip", "no-skip (debug)", RenderSettings { no_skip: true, ..base.clone() })
        });
    }
    // Exact mode: same image but where f32 rounding decided a hit; its cost.
    if !base.exact {
        out.push(Config::new("exact", "exact mode", RenderSettings { exact: true, ..base.clone() }));
    }
    // The builders: the same hits (every BVH is exact), other times.
    for builder in Builder::ALL.into_iter().filter(|&b| b != build.builder) {
        let c = Config::new(format!("builder {}", builder.name()), "BLAS builder", base.clone());
        out.push(Config { builder: Some(builder), ..c });
    }
    for tlas in TlasBuilder::ALL.into_iter().filter(|&b| b != build.tlas_builder) {
        let c = Config::new(format!("TLAS builder {}", tlas.name()), "TLAS builder", base.clone());
        out.push(Config { tlas_builder: Some(tlas), ..c });
    }
    // Combinations: anti-aliasing paid for by resolution or depth.
    out.push(Config { scale: 0.5, samples: 4, ..Config::new("scale 0.5 + 4 samples", "combination", base.clone()) });
    out.push(Config {
        samples: 4,
        ..Config::new("depth 2 + 4 samples", "combination", RenderSettings { max_depth: 2, ..base.clone() })
    });
    out
}

/// What one configuration measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfigResult {
    pub name: String,
    pub knob: String,
    pub settings: RenderSettings,
    pub samples: u32,
    pub scale: f32,
    /// The BVH builders it traced with (BLAS, TLAS).
    #[serde(default)]
    pub builder: String,
    #[serde(default)]
    pub tlas_builder: String,
    /// Median wall time of the whole (supersampled) frame, and its share
    /// spent tracing rays.
    pub frame_ms: f64,
    pub trace_ms: f64,
    pub flip_mean: f64,
    pub flip_p95: f64,
    pub flip_p99: f64,
    /// None where the image equals the reference.
    pub psnr: Option<f64>,
    /// Per ray kind, this configuration's rays against the f64 reference.
    pub geometry: Vec<GeometryError>,
    /// Disagreements the f32 bounds do not explain, over all kinds.
    pub geometric_failures: usize,
    /// Its image is bit for bit that of the default configuration.
    pub same_image_as_default: bool,
    /// On the Pareto front of frame_ms against flip_mean.
    pub pareto: bool,
    /// File of its FLIP error map, relative to the report folder.
    pub error_map: String,
}

/// A line of the equal-time table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EqualTime {
    pub budget_ms: f64,
    /// Lowest mean FLIP within the budget (None: nothing fits).
    pub winner: Option<String>,
}

/// The report of one scene and camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorReport {
    pub scene: String,
    pub camera: String,
    pub width: u32,
    pub height: u32,
    pub reference_samples: u32,
    pub reference_depth: u32,
    pub reference_ms: f64,
    pub threads: usize,
    pub cpu: String,
    pub configs: Vec<ConfigResult>,
    /// Names on the Pareto front, fastest first.
    pub front: Vec<String>,
    pub equal_time: Vec<EqualTime>,
    /// Fastest with mean FLIP <= `ERROR_BUDGET` and no geometric failure.
    pub equal_error: Option<String>,
    /// The benchmark's ray sets (`bench::record`: reflection rays with
    /// every surface a mirror) against the f64 reference, single mode.
    pub bench_rays: Vec<GeometryError>,
    /// The same in exact mode (`crate::exact`).
    #[serde(default)]
    pub bench_rays_exact: Vec<GeometryError>,
}

/// Where the sweep is, for a progress bar: (stage, done, total).
pub type Progress<'a> = &'a mut dyn FnMut(&str, u64, u64);

/// A configuration's settings at its own resolution.
fn scaled(c: &Config, opts: &ErrorOptions) -> RenderSettings {
    let dim = |d: u32| ((d as f32 * c.scale).round() as u32).max(1);
    RenderSettings { width: dim(opts.width), height: dim(opts.height), ..c.settings.clone() }
}

/// The reference image: `base` with exact geometry, `REFERENCE_DEPTH`
/// bounces and `opts.reference_samples` stratified samples per pixel.
pub fn reference_image(
    world: &World,
    reference: &Reference,
    camera: &Camera,
    base: &RenderSettings,
    opts: &ErrorOptions,
    progress: Progress,
) -> (Frame, f64) {
    let s = RenderSettings { width: opts.width, height: opts.height, max_depth: REFERENCE_DEPTH, ..base.clone() };
    let n = opts.reference_samples.max(1);
    let (frame, stats) =
        render_samples(world, camera, &s, n, reference, |done| progress("reference image", done as u64, n as u64));
    (frame, stats.wall.as_secs_f64() * 1e3)
}

/// Renders one configuration with the traversal: image at the report's
/// resolution and stats.
fn render_config(
    world: &mut World,
    camera: &Camera,
    c: &Config,
    opts: &ErrorOptions,
) -> (Frame, crate::render::RenderStats) {
    let s = scaled(c, opts);
    let lone = world.accel.lone_instance;
    if c.no_skip {
        world.accel.lone_instance = None;
    }
    let (frame, stats) = with_queries(world, &s, |q| render_samples(world, camera, &s, c.samples, q, |_| {}));
    world.accel.lone_instance = lone;
    (image::resample(&frame, opts.width, opts.height), stats)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The geometric measures of configuration `c`'s own rays, every kind.
fn config_geometry(
    world: &World,
    reference: &Reference,
    camera: &Camera,
    c: &Config,
    opts: &ErrorOptions,
) -> Vec<GeometryError> {
    let s = scaled(c, opts);
    Kind::ALL
        .iter()
        .map(|&kind| {
            let set = super::record_kind(world, camera, &s, kind);
            let mode = s.modes.get(kind.ray_kind());
            geometry::measure(world, reference, mode, s.exact, kind, &set.rays, opts.geometry_rays)
        })
        .collect()
}

/// Names of the configurations on the Pareto front of (time, error),
/// fastest first: none other is at least as fast and as accurate and
/// better in one.
pub fn pareto_front(points: &[(String, f64, f64)]) -> Vec<String> {
    let mut front: Vec<&(String, f64, f64)> = points
        .iter()
        .filter(|(_, t, e)| !points.iter().any(|(_, t2, e2)| t2 <= t && e2 <= e && (t2 < t || e2 < e)))
        .collect();
    front.sort_by(|a, b| a.1.total_cmp(&b.1));
    front.into_iter().map(|p| p.0.clone()).collect()
}

/// Runs the sweep on `world` seen by `camera` and writes the report into
/// `dir`: report.json, summary.md, pareto.png/.svg, reference.png, and a
/// FLIP map per configuration under maps/.
pub fn sweep(
    world: &mut World,
    camera: &Camera,
    camera_name: &str,
    opts: &ErrorOptions,
    dir: &Path,
    progress: Progress,
) -> Result<ErrorReport> {
    std::fs::create_dir_all(dir.join("maps")).with_context(|| format!("cannot create {}", dir.display()))?;
    let base = RenderSettings {
        width: opts.width,
        height: opts.height,
        jitter: [0.0, 0.0],
        debug_view: Default::default(),
        ..opts.base.clone()
    };
    let b = world.scene.bounds();
    let diag = if b.is_empty() { 1.0 } else { b.diagonal().length() };
    let configs = configs(&base, &world.accel.settings, diag);

    // The reference's scene is the world's (a clone: the sweep mutates the
    // world's accel flags, never the scene).
    let scene = world.scene.clone();
    let reference = Reference::new(&scene, true);
    opts.check()?;
    let (reference_frame, reference_ms) = reference_image(world, &reference, camera, &base, opts, progress);
    reference_frame.save_png(&dir.join("reference.png"), 1.0).context("cannot write reference.png")?;

    let mut run =
        Run { world, rebuilt: Vec::new(), camera, reference: &reference, reference_frame: &reference_frame, opts, dir };
    let (mut results, images) = run.measure(&configs, None, progress)?;
    // Combinations the front suggests: its time savers with its error
    // reducers, measured the same way (their passes interleave among
    // themselves).
    let suggested = suggest(&configs, &results);
    if !suggested.is_empty() {
        let (more, _) = run.measure(&suggested, Some(&images[0]), progress)?;
        results.extend(more);
    }
    let points: Vec<(String, f64, f64)> = results.iter().map(|r| (r.name.clone(), r.frame_ms, r.flip_mean)).collect();
    let front = pareto_front(&points);
    for r in &mut results {
        r.pareto = front.contains(&r.name);
    }
    let equal_time = TIME_BUDGETS
        .iter()
        .map(|&budget_ms| EqualTime {
            budget_ms,
            winner: results
                .iter()
                .filter(|r| r.frame_ms <= budget_ms)
                .min_by(|a, b| a.flip_mean.total_cmp(&b.flip_mean))
                .map(|r| r.name.clone()),
        })
        .collect();
    let equal_error = results
        .iter()
        .filter(|r| r.flip_mean <= ERROR_BUDGET && r.geometric_failures == 0)
        .min_by(|a, b| a.frame_ms.total_cmp(&b.frame_ms))
        .map(|r| r.name.clone());

    let bench_cfg = super::BenchConfig { width: opts.width, height: opts.height, ..Default::default() };
    let sets = super::record(world, camera, &bench_cfg);
    let bench_measure = |exact: bool| -> Vec<GeometryError> {
        let measure = |set: &super::Batches| {
            geometry::measure(world, &reference, Mode::Single, exact, set.kind, &set.rays, opts.geometry_rays)
        };
        sets.iter().map(measure).collect()
    };
    let (bench_rays, bench_rays_exact) = (bench_measure(false), bench_measure(true));
    opts.check()?;

    let report = ErrorReport {
        scene: world.scene.name.clone(),
        camera: camera_name.into(),
        width: opts.width,
        height: opts.height,
        reference_samples: opts.reference_samples,
        reference_depth: REFERENCE_DEPTH,
        reference_ms,
        threads: rayon::current_num_threads(),
        cpu: super::cpu_model(),
        configs: results,
        front,
        equal_time,
        equal_error,
        bench_rays,
        bench_rays_exact,
    };
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(dir.join("report.json"), json + "\n").context("cannot write report.json")?;
    std::fs::write(dir.join("summary.md"), summary::markdown(&report)).context("cannot write summary.md")?;
    plot::pareto(&report, &dir.join("pareto.svg"), &dir.join("pareto.png"))?;
    Ok(report)
}

/// Reads the report.json a sweep wrote into `dir`.
pub fn load_report(dir: &Path) -> Result<ErrorReport> {
    let path = dir.join("report.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a raypack bench --error report", path.display()))
}

/// What `sweep` measures every configuration against.
struct Run<'a> {
    world: &'a mut World,
    /// The world's scene with BVHs of other builders, built when a
    /// configuration first asks for them.
    rebuilt: Vec<World>,
    camera: &'a Camera,
    reference: &'a Reference<'a>,
    reference_frame: &'a Frame,
    opts: &'a ErrorOptions,
    dir: &'a Path,
}

impl Run<'_> {
    /// The world configuration `c` traces: the sweep's, or one of its scene
    /// with BVHs of `c`'s builders.
    fn world_for(&mut self, c: &Config) -> &mut World {
        let build = c.build(&self.world.accel.settings);
        if build == self.world.accel.settings {
            return self.world;
        }
        let i = match self.rebuilt.iter().position(|w| w.accel.settings == build) {
            Some(i) => i,
            None => {
                self.rebuilt.push(World::new(self.world.scene.clone(), &build));
                self.rebuilt.len() - 1
            }
        };
        &mut self.rebuilt[i]
    }

    /// Images, times, image and geometric error of `configs`: one untimed
    /// pass per configuration gives its image, then `passes` timed rounds
    /// over all of them, the starting one rotating. `default_image`: the
    /// default configuration's (None: `configs[0]` is the default).
    fn measure(
        &mut self,
        configs: &[Config],
        default_image: Option<&Frame>,
        progress: Progress,
    ) -> Result<(Vec<ConfigResult>, Vec<Frame>)> {
        let (camera, opts) = (self.camera, self.opts);
        let n = configs.len();
        let mut images = Vec::with_capacity(n);
        for (i, c) in configs.iter().enumerate() {
            opts.check()?;
            images.push(render_config(self.world_for(c), camera, c, opts).0);
            progress("images", i as u64 + 1, n as u64);
        }
        let mut times = vec![Vec::new(); n];
        let total = (opts.passes.max(1) * n) as u64;
        for p in 0..opts.passes.max(1) {
            for k in 0..n {
                opts.check()?;
                let i = (k + p) % n;
                let (_, stats) = render_config(self.world_for(&configs[i]), camera, &configs[i], opts);
                let b = stats.breakdown();
                times[i].push((b.frame_ms, b.trace_ms));
                progress("timing", (p * n + k) as u64 + 1, total);
            }
        }
        let default_image = default_image.unwrap_or(&images[0]);
        let mut results = Vec::with_capacity(n);
        for (i, c) in configs.iter().enumerate() {
            opts.check()?;
            let (err, map) = image::compare(self.reference_frame, &images[i]);
            let file = format!("maps/{}.png", slug(&c.name));
            image::save_map(&map, opts.width, opts.height, &self.dir.join(&file))
                .with_context(|| format!("cannot write {file}"))?;
            let reference = self.reference;
            let world = self.world_for(c);
            let build = world.accel.settings;
            let geometry = config_geometry(world, reference, camera, c, opts);
            progress("geometry", i as u64 + 1, n as u64);
            let mut frame: Vec<f64> = times[i].iter().map(|t| t.0).collect();
            let mut trace: Vec<f64> = times[i].iter().map(|t| t.1).collect();
            results.push(ConfigResult {
                name: c.name.clone(),
                knob: c.knob.clone(),
                settings: scaled(c, opts),
                samples: c.samples,
                scale: c.scale,
                builder: build.builder.name().into(),
                tlas_builder: build.tlas_builder.name().into(),
                frame_ms: median(&mut frame),
                trace_ms: median(&mut trace),
                flip_mean: err.flip_mean,
                flip_p95: err.flip_p95,
                flip_p99: err.flip_p99,
                psnr: err.psnr,
                geometric_failures: geometry.iter().map(|g| g.failures).sum(),
                geometry,
                same_image_as_default: images[i] == *default_image,
                pareto: false,
                error_map: file,
            });
        }
        Ok((results, images))
    }
}

/// Combinations the one-knob front suggests: each of its two fastest
/// time savers (faster than the defaults, another image) with each of its
/// two cheapest error reducers (less error than the defaults), where both
/// turn different knobs and the pair is not swept already.
pub fn suggest(configs: &[Config], results: &[ConfigResult]) -> Vec<Config> {
    let points: Vec<(String, f64, f64)> = results.iter().map(|r| (r.name.clone(), r.frame_ms, r.flip_mean)).collect();
    let front = pareto_front(&points);
    let Some(default) = results.iter().find(|r| r.knob == "default") else { return Vec::new() };
    let on_front = |r: &&ConfigResult| front.contains(&r.name) && !r.same_image_as_default && r.knob != "combination";
    let mut savers: Vec<&ConfigResult> =
        results.iter().filter(on_front).filter(|r| r.frame_ms < default.frame_ms).collect();
    savers.sort_by(|a, b| a.frame_ms.total_cmp(&b.frame_ms));
    let mut reducers: Vec<&ConfigResult> =
        results.iter().filter(on_front).filter(|r| r.flip_mean < default.flip_mean).collect();
    reducers.sort_by(|a, b| a.frame_ms.total_cmp(&b.frame_ms));
    let config = |r: &ConfigResult| configs.iter().find(|c| c.name == r.name);
    let mut out = Vec::new();
    for s in savers.iter().take(2) {
        for r in reducers.iter().take(2) {
            let (Some(a), Some(b)) = (config(s), config(r)) else { continue };
            let name = format!("{} + {}", a.name, b.name);
            if a.knob == b.knob || configs.iter().any(|c| c.name == name) {
                continue;
            }
            if let Some(c) = combine(&configs[0], a, b, name) {
                out.push(c);
            }
        }
    }
    out
}

/// `a` with what `b` changes from `base` (settings field by field,
/// samples, scale, no-skip, builders) also changed.
fn combine(base: &Config, a: &Config, b: &Config, name: String) -> Option<Config> {
    let (Ok(serde_json::Value::Object(mut va)), Ok(serde_json::Value::Object(vb)), Ok(serde_json::Value::Object(v0))) =
        (serde_json::to_value(&a.settings), serde_json::to_value(&b.settings), serde_json::to_value(&base.settings))
    else {
        return None;
    };
    for (k, v) in vb {
        if v0.get(&k) != Some(&v) {
            va.insert(k, v);
        }
    }
    let settings = serde_json::from_value(serde_json::Value::Object(va)).ok()?;
    Some(Config {
        name,
        knob: "front combination".into(),
        settings,
        samples: if b.samples != base.samples { b.samples } else { a.samples },
        scale: if b.scale != base.scale { b.scale } else { a.scale },
        no_skip: a.no_skip || b.no_skip,
        builder: b.builder.or(a.builder),
        tlas_builder: b.tlas_builder.or(a.tlas_builder),
    })
}

/// A file-name form of a configuration name.
pub fn slug(name: &str) -> String {
    let s: String = name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '.' { c } else { '-' }).collect();
    s.split('-').filter(|p| !p.is_empty()).collect::<Vec<_>>().join("-")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_front_keeps_exactly_the_undominated_points() {
        let p = |n: &str, t: f64, e: f64| (n.to_string(), t, e);
        let points = [p("a", 10.0, 0.1), p("b", 20.0, 0.05), p("c", 30.0, 0.06), p("d", 5.0, 0.2), p("e", 20.0, 0.05)];
        // c is dominated by b; b and e tie (both kept).
        assert_eq!(pareto_front(&points), vec!["d", "a", "b", "e"]);
    }

    fn result(c: &Config, frame_ms: f64, flip_mean: f64, same: bool) -> ConfigResult {
        ConfigResult {
            name: c.name.clone(),
            knob: c.knob.clone(),
            settings: c.settings.clone(),
            samples: c.samples,
            scale: c.scale,
            builder: "binned".into(),
            tlas_builder: "cluster".into(),
            frame_ms,
            trace_ms: frame_ms / 2.0,
            flip_mean,
            flip_p95: flip_mean,
            flip_p99: flip_mean,
            psnr: Some(30.0),
            geometry: Vec::new(),
            geometric_failures: 0,
            same_image_as_default: same,
            pareto: false,
            error_map: String::new(),
        }
    }

    #[test]
    fn the_front_suggests_savers_combined_with_reducers() {
        let c = configs(&RenderSettings::default(), &BuildSettings::default(), 10.0);
        let by = |n: &str| c.iter().find(|k| k.name == n).unwrap();
        let results = vec![
            result(by("default"), 100.0, 0.02, true),
            result(by("primary single"), 90.0, 0.02, true), // same image: not a saver
            result(by("scale 0.5"), 30.0, 0.08, false),
            result(by("no shadows"), 60.0, 0.05, false),
            result(by("depth 5"), 110.0, 0.019, false),
            result(by("4 samples"), 400.0, 0.008, false),
            result(by("16 samples"), 1600.0, 0.004, false),
            result(by("builder sbvh"), 80.0, 0.02, true), // same image: not a saver
        ];
        let s = suggest(&c, &results);
        let names: Vec<&str> = s.iter().map(|k| k.name.as_str()).collect();
        // "scale 0.5 + 4 samples" is swept already.
        assert_eq!(names, ["scale 0.5 + depth 5", "no shadows + depth 5", "no shadows + 4 samples"]);
        assert!(s.iter().all(|k| k.builder.is_none() && k.tlas_builder.is_none()));
        let k = &s[0];
        assert_eq!((k.scale, k.samples, k.settings.max_depth), (0.5, 1, 5));
        let k = &s[2];
        assert!(!k.settings.shadows && k.samples == 4 && k.scale == 1.0 && k.settings.max_depth == 3);
    }

    #[test]
    fn every_knob_is_swept_once_from_the_defaults() {
        let base = RenderSettings::default();
        let build = BuildSettings::default();
        let c = configs(&base, &build, 10.0);
        assert_eq!(c[0].name, "default");
        let names: Vec<&str> = c.iter().map(|c| c.name.as_str()).collect();
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len(), "{names:?}");
        // Each one-knob configuration differs from the defaults in one place.
        for k in c.iter().filter(|k| k.knob != "combination" && k.knob != "default") {
            let d = Config::new("", "", base.clone());
            let differs = (k.settings != d.settings) as u32
                + (k.samples != 1) as u32
                + (k.scale != 1.0) as u32
                + (k.build(&build) != build) as u32;
            assert_eq!(differs, 1, "{}", k.name);
        }
        // Each builder other than the world's, BLAS and TLAS.
        assert_eq!(c.iter().find(|k| k.name == "builder sbvh").and_then(|k| k.builder), Some(Builder::Sbvh));
        let tlas = c.iter().find(|k| k.name == "TLAS builder binned").and_then(|k| k.tlas_builder);
        assert_eq!(tlas, Some(TlasBuilder::Binned));
        let sbvh = BuildSettings { builder: Builder::Sbvh, ..build };
        assert!(configs(&base, &sbvh, 10.0).iter().any(|k| k.name == "builder binned"));
        assert!(c.iter().any(|k| matches!(k.settings.spawn_offset, SpawnOffset::Fixed(e) if (e - 1e-2).abs() < 1e-8)));
        assert_eq!(slug("offset 1e-3 scene"), "offset-1e-3-scene");
    }
}
