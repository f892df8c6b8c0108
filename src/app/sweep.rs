//! The overlay's quick sweep: `raypack bench --error` of the current view
//! (`bench::error::sweep`, the same code), at the low resolution and few
//! reference samples of `ErrorOptions::quick`, on a thread of its own.
//!
//! [`QuickSweep::start`] takes a copy of the scene and camera; the thread
//! builds its own BVHs (the sweep turns the world's flags and rebuilds it
//! with other builders) on a rayon pool of half the cores, so the viewer
//! stays interactive, and reports each stage. [`QuickSweep::cancel`] stops
//! it at its next step; [`QuickSweep::poll`] hands over the outcome once.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver};
use std::sync::Arc;
use std::time::{Duration, Instant};

use raypack::accel::BuildSettings;
use raypack::bench::error::{self, Cancelled, ErrorOptions, ErrorReport};
use raypack::panic::panic_message;
use raypack::render::World;
use raypack::scene::{Camera, Scene};

/// How a sweep ended.
#[derive(Debug)]
pub enum Outcome {
    Report(Box<ErrorReport>),
    Cancelled,
    Failed(String),
}

/// Where the sweep is, for the overlay.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepStatus {
    pub stage: String,
    pub done: u64,
    pub total: u64,
    pub started: Instant,
    /// Cancel was asked for; the sweep stops at its next step.
    pub cancelling: bool,
}

enum Event {
    Stage(String, u64, u64),
    Done(Outcome),
}

/// A sweep running in the background.
pub struct QuickSweep {
    rx: Receiver<Event>,
    cancel: Arc<AtomicBool>,
    status: SweepStatus,
    /// Where it writes its report (report.json, plots, error maps).
    pub dir: PathBuf,
}

/// Least time between two wake-ups for progress.
const WAKE_EVERY: Duration = Duration::from_millis(100);

impl QuickSweep {
    /// Sweeps `scene` seen by `camera` (BVHs built with `build`) with `opts`
    /// into `dir`; `wake` is called when there is news.
    pub fn start(
        scene: Scene,
        build: BuildSettings,
        camera: Camera,
        mut opts: ErrorOptions,
        dir: PathBuf,
        wake: Arc<dyn Fn() + Send + Sync>,
    ) -> QuickSweep {
        let (tx, rx) = channel();
        let cancel = Arc::new(AtomicBool::new(false));
        opts.cancel = Some(cancel.clone());
        let out = dir.clone();
        std::thread::spawn(move || {
            let mut last_wake = Instant::now();
            let progress_tx = tx.clone();
            let progress_wake = wake.clone();
            let run = catch_unwind(AssertUnwindSafe(|| -> anyhow::Result<ErrorReport> {
                let threads = std::thread::available_parallelism().map_or(1, |n| (n.get() / 2).max(1));
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
                pool.install(|| {
                    let _ = progress_tx.send(Event::Stage("building BVHs".into(), 0, 1));
                    progress_wake();
                    let mut world = World::new(scene, &build);
                    let mut progress = |stage: &str, done: u64, total: u64| {
                        let _ = progress_tx.send(Event::Stage(stage.into(), done, total));
                        if last_wake.elapsed() >= WAKE_EVERY || done == total {
                            last_wake = Instant::now();
                            progress_wake();
                        }
                    };
                    error::sweep(&mut world, &camera, "view", &opts, &out, &mut progress)
                })
            }));
            let outcome = match run {
                Ok(Ok(report)) => Outcome::Report(Box::new(report)),
                Ok(Err(e)) if e.is::<Cancelled>() => Outcome::Cancelled,
                Ok(Err(e)) => Outcome::Failed(format!("{e:#}")),
                Err(panic) => Outcome::Failed(format!("panicked: {}", panic_message(panic.as_ref()))),
            };
            // The receiver goes away only when the viewer no longer waits.
            let _ = tx.send(Event::Done(outcome));
            wake();
        });
        let status =
            SweepStatus { stage: "starting".into(), done: 0, total: 1, started: Instant::now(), cancelling: false };
        QuickSweep { rx, cancel, status, dir }
    }

    /// Asks the sweep to stop; `poll` then gives `Outcome::Cancelled`
    /// (unless it had finished).
    pub fn cancel(&mut self) {
        self.cancel.store(true, Ordering::Relaxed);
        self.status.cancelling = true;
    }

    pub fn status(&self) -> &SweepStatus {
        &self.status
    }

    /// Takes in the progress so far; the outcome once the sweep is over.
    pub fn poll(&mut self) -> Option<Outcome> {
        loop {
            match self.rx.try_recv() {
                Ok(Event::Stage(stage, done, total)) => {
                    self.status = SweepStatus { stage, done, total, ..self.status.clone() };
                }
                Ok(Event::Done(outcome)) => return Some(outcome),
                Err(std::sync::mpsc::TryRecvError::Empty) => return None,
                Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                    return Some(Outcome::Failed("the sweep thread ended without a result".into()))
                }
            }
        }
    }
}

/// Where the viewer's quick sweeps write (one folder per viewer process).
pub fn default_dir() -> PathBuf {
    std::env::temp_dir().join(format!("raypack-quick-sweep-{}", std::process::id()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use raypack::render::{DebugView, RenderSettings};
    use raypack::scene::procedural::default_scene;

    /// Polls until the sweep is over (or `limit` passes).
    fn wait(s: &mut QuickSweep, limit: Duration) -> Outcome {
        let start = Instant::now();
        loop {
            if let Some(o) = s.poll() {
                return o;
            }
            assert!(start.elapsed() < limit, "the sweep did not finish within {limit:?}: {:?}", s.status());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn tiny() -> ErrorOptions {
        let quick = ErrorOptions::quick(RenderSettings::default());
        ErrorOptions { width: 24, height: 16, reference_samples: 2, passes: 1, geometry_rays: 40, ..quick }
    }

    #[test]
    fn the_background_sweep_reports_every_field_of_the_view() {
        let scene = default_scene();
        let camera = scene.cameras[0].clone();
        let dir = std::env::temp_dir().join(format!("raypack-quick-sweep-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let wakes = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let counter = wakes.clone();
        let wake: Arc<dyn Fn() + Send + Sync> = Arc::new(move || {
            counter.fetch_add(1, Ordering::Relaxed);
        });
        // The viewer's settings as they are (here: depth 2, shadows off, a
        // debug view that the sweep must not measure) are where it starts.
        let base =
            RenderSettings { max_depth: 2, shadows: false, debug_view: DebugView::Normals, ..Default::default() };
        let opts = ErrorOptions { base: base.clone(), ..tiny() };
        let mut sweep = QuickSweep::start(scene, BuildSettings::default(), camera, opts, dir.clone(), wake);
        let Outcome::Report(report) = wait(&mut sweep, Duration::from_secs(300)) else {
            panic!("the sweep did not report")
        };
        assert!(wakes.load(Ordering::Relaxed) >= 2, "progress wakes the viewer");
        assert_eq!(sweep.status().stage, "geometry", "the last stage reported");
        assert_eq!((report.width, report.height, report.reference_samples), (24, 16, 2));
        assert_eq!(report.camera, "view");
        assert!(!report.front.is_empty() && report.equal_time.len() == 2);
        assert_eq!(report.bench_rays.len(), 4);
        assert_eq!(report.bench_rays_exact.len(), 4);
        let swept = error::configs(&base, &BuildSettings::default(), 1.0);
        assert!(report.configs.len() >= swept.len());
        let default = &report.configs[0];
        assert_eq!(default.name, "default");
        assert_eq!((default.settings.max_depth, default.settings.shadows), (2, false));
        assert_eq!(default.settings.debug_view, DebugView::default(), "the sweep shades");
        let names: Vec<&str> = report.configs.iter().map(|c| c.name.as_str()).collect();
        assert!(names.contains(&"with shadows") && !names.contains(&"no shadows") && !names.contains(&"depth 2"));
        for c in &report.configs {
            assert!(c.frame_ms > 0.0 && c.trace_ms >= 0.0 && c.flip_mean >= 0.0, "{}", c.name);
            assert!(c.flip_p95 <= c.flip_p99, "{}", c.name);
            assert_eq!(c.geometry.len(), 4, "{}", c.name);
            assert!(!c.builder.is_empty() && !c.tlas_builder.is_empty());
            assert!(dir.join(&c.error_map).is_file(), "{}", c.error_map);
        }
        // What the panel shows is what the folder holds.
        let back = error::load_report(&dir).unwrap();
        assert_eq!((back.front, back.equal_error), (report.front.clone(), report.equal_error.clone()));
        for f in ["summary.md", "pareto.png", "pareto.svg", "reference.png"] {
            assert!(std::fs::metadata(dir.join(f)).unwrap().len() > 0, "{f}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_cancelled_sweep_says_so() {
        let scene = default_scene();
        let camera = scene.cameras[0].clone();
        let dir = std::env::temp_dir().join(format!("raypack-quick-sweep-cancel-{}", std::process::id()));
        let opts = ErrorOptions { reference_samples: 64, ..tiny() };
        let mut sweep = QuickSweep::start(scene, BuildSettings::default(), camera, opts, dir.clone(), Arc::new(|| {}));
        sweep.cancel();
        assert!(sweep.status().cancelling);
        assert!(matches!(wait(&mut sweep, Duration::from_secs(300)), Outcome::Cancelled));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
