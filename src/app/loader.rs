//! Background scene loading: parse, textures and BVH build off the event loop.
//!
//! [`check_drop`] rejects what cannot be a scene (several files, a folder, an
//! empty file, another format) before any thread starts, with a message for
//! the overlay. [`Loader::start`] then imports and builds on a thread of its
//! own, reporting each stage; the current scene stays interactive, and the
//! finished [`World`] is picked up by [`Loader::poll`]. A newer load
//! supersedes an older one, whose result is dropped.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};

use raypack::accel::BuildSettings;
use raypack::render::World;
use raypack::scene::{self, LoadOptions, Scene};

use raypack::panic::panic_message;

/// A finished load.
pub struct Loaded {
    pub path: PathBuf,
    pub world: World,
    /// The scene already shown, rebuilt with other BVH settings
    /// (`Loader::rebuild`): the view stays where it is.
    pub rebuilt: bool,
    /// Import plus BVH build.
    pub elapsed: Duration,
}

/// A failed load: which file and why.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadFailure {
    pub path: PathBuf,
    pub message: String,
}

/// The load in progress, for the overlay.
#[derive(Clone, Debug)]
pub struct LoadStatus {
    pub path: PathBuf,
    pub stage: String,
    pub started: Instant,
}

enum Event {
    Stage(u64, String),
    Done(u64, Result<Box<Loaded>, LoadFailure>),
}

pub struct Loader {
    tx: Sender<Event>,
    rx: Receiver<Event>,
    wake: Arc<dyn Fn() + Send + Sync>,
    generation: u64,
    status: Option<LoadStatus>,
}

/// Why a dropped or opened path cannot be loaded, or the one path that can.
pub fn check_drop(paths: &[PathBuf]) -> Result<PathBuf, String> {
    match paths {
        [] => Err("nothing was dropped".into()),
        [path] => check_path(path).map(|()| path.clone()),
        many => Err(format!(
            "{} files were dropped at once ({}); drop a single .gltf or .glb file",
            many.len(),
            many.iter().map(|p| file_name(p)).collect::<Vec<_>>().join(", ")
        )),
    }
}

/// Checks that `path` is a non-empty `.gltf`/`.glb` file.
pub fn check_path(path: &Path) -> Result<(), String> {
    let name = file_name(path);
    let meta = std::fs::metadata(path).map_err(|e| format!("cannot open {}: {e}", path.display()))?;
    if meta.is_dir() {
        return Err(format!("{name} is a folder; drop a .gltf or .glb file"));
    }
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    if !matches!(ext.as_deref(), Some("gltf" | "glb")) {
        return Err(format!("{name} is not a glTF scene (expected a .gltf or .glb file)"));
    }
    if meta.len() == 0 {
        return Err(format!("{name} is empty (0 bytes)"));
    }
    Ok(())
}

/// The file name for messages and titles.
pub fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned())
}

impl Loader {
    /// `wake` is called from the loading thread whenever there is news.
    pub fn new(wake: Arc<dyn Fn() + Send + Sync>) -> Loader {
        let (tx, rx) = channel();
        Loader { tx, rx, wake, generation: 0, status: None }
    }

    pub fn status(&self) -> Option<&LoadStatus> {
        self.status.as_ref()
    }

    /// Loads `path` on a new thread, superseding any load in progress.
    pub fn start(&mut self, path: PathBuf, build: BuildSettings) {
        log::info!("loading {} ...", path.display());
        let label = path.clone();
        self.spawn(label, false, move |stage| {
            let progress = stage.clone();
            let options =
                LoadOptions { progress: Some(Arc::new(move |s: &str| progress(s))), ..LoadOptions::default() };
            // The failure names the file itself; keep only the reason.
            let scene = scene::load(&path, &options).map_err(|e| e.reason)?;
            stage(&format!("building BVH ({} triangles)", scene.instanced_triangle_count()));
            Ok(World::new(scene, &build))
        });
    }

    /// Rebuilds the BVHs of `scene` (the one shown, named `label`) with
    /// `build` on a new thread, superseding any load in progress.
    pub fn rebuild(&mut self, label: PathBuf, scene: Scene, build: BuildSettings) {
        log::info!(
            "rebuilding {} with the {} BLAS and {} TLAS builders ...",
            label.display(),
            build.builder,
            build.tlas_builder
        );
        self.spawn(label, true, move |stage| {
            let what = format!("{} BLAS, {} TLAS", build.builder, build.tlas_builder);
            stage(&format!("building BVH ({what}, {} triangles)", scene.instanced_triangle_count()));
            Ok(World::new(scene, &build))
        });
    }

    /// Runs `job` on a thread of its own, reporting its stages and result
    /// as the newest generation.
    fn spawn(
        &mut self,
        path: PathBuf,
        rebuilt: bool,
        job: impl FnOnce(Arc<dyn Fn(&str) + Send + Sync>) -> Result<World, String> + Send + 'static,
    ) {
        self.generation += 1;
        let generation = self.generation;
        self.status = Some(LoadStatus { path: path.clone(), stage: "starting".into(), started: Instant::now() });
        let (tx, wake) = (self.tx.clone(), self.wake.clone());
        let stage: Arc<dyn Fn(&str) + Send + Sync> = {
            let (tx, wake) = (tx.clone(), wake.clone());
            Arc::new(move |s: &str| {
                let _ = tx.send(Event::Stage(generation, s.to_string()));
                wake();
            })
        };
        let spawned = std::thread::Builder::new().name("raypack-loader".into()).spawn(move || {
            let started = Instant::now();
            let result = catch_unwind(AssertUnwindSafe(|| job(stage)));
            let result = match result {
                Ok(Ok(world)) => Ok(Box::new(Loaded { path, world, rebuilt, elapsed: started.elapsed() })),
                Ok(Err(message)) => Err(LoadFailure { path, message }),
                Err(panic) => {
                    let message = format!("the importer panicked: {}", panic_message(panic.as_ref()));
                    Err(LoadFailure { path, message })
                }
            };
            let _ = tx.send(Event::Done(generation, result));
            wake();
        });
        if let Err(e) = spawned {
            let path = self.status.take().map(|s| s.path).unwrap_or_default();
            let _ = self.tx.send(Event::Done(generation, Err(LoadFailure { path, message: e.to_string() })));
        }
    }

    /// Applies stage reports and returns a finished load of the latest generation.
    pub fn poll(&mut self) -> Option<Result<Box<Loaded>, LoadFailure>> {
        while let Ok(event) = self.rx.try_recv() {
            match event {
                Event::Stage(g, stage) if g == self.generation => {
                    if let Some(s) = &mut self.status {
                        log::info!("loading {}: {stage}", file_name(&s.path));
                        s.stage = stage;
                    }
                }
                Event::Done(g, result) if g == self.generation => {
                    self.status = None;
                    return Some(result);
                }
                // A superseded load.
                _ => {}
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("raypack-loader-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn bad_drops_are_explained() {
        let dir = temp_dir("drops");
        let empty = dir.join("empty.glb");
        std::fs::write(&empty, b"").unwrap();
        let png = dir.join("picture.png");
        std::fs::write(&png, b"\x89PNG").unwrap();
        let good = dir.join("scene.GLB");
        std::fs::write(&good, b"glTF").unwrap();

        assert!(check_drop(&[empty]).unwrap_err().contains("empty.glb is empty"));
        assert!(check_drop(std::slice::from_ref(&png)).unwrap_err().contains("picture.png is not a glTF scene"));
        assert!(check_drop(std::slice::from_ref(&dir)).unwrap_err().contains("is a folder"));
        assert!(check_drop(&[dir.join("missing.gltf")]).unwrap_err().contains("cannot open"));
        let many = check_drop(&[good.clone(), png]).unwrap_err();
        assert!(many.contains("2 files were dropped at once"), "{many}");
        assert!(check_drop(&[]).is_err());
        assert_eq!(check_drop(std::slice::from_ref(&good)), Ok(good));
        std::fs::remove_dir_all(dir).unwrap();
    }

    fn wait(loader: &mut Loader) -> Result<Box<Loaded>, LoadFailure> {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(r) = loader.poll() {
                return r;
            }
            assert!(Instant::now() < deadline, "load did not finish");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[test]
    fn a_rebuild_builds_the_same_scene_with_the_new_builders() {
        use raypack::accel::{Builder, TlasBuilder};
        let mut loader = Loader::new(Arc::new(|| {}));
        let scene = raypack::scene::procedural::default_scene();
        let triangles = scene.instanced_triangle_count();
        let other = TlasBuilder::ALL.into_iter().find(|&t| t != TlasBuilder::default()).unwrap();
        let build = BuildSettings { tlas_builder: other, ..BuildSettings::default().with_builder(Builder::Sbvh) };
        loader.rebuild(PathBuf::from("default"), scene, build);
        assert!(loader.status().is_some_and(|s| s.path == Path::new("default")));
        let loaded = wait(&mut loader).unwrap_or_else(|f| panic!("{}", f.message));
        assert!(loaded.rebuilt);
        assert_eq!(loaded.world.accel.settings.builder, Builder::Sbvh);
        assert_eq!(loaded.world.accel.settings.tlas_builder, other);
        assert_eq!(loaded.world.scene.instanced_triangle_count(), triangles);
        assert!(loader.status().is_none());
    }

    #[test]
    fn a_broken_gltf_fails_on_the_loader_thread_without_panicking() {
        let dir = temp_dir("broken");
        let broken = dir.join("broken.gltf");
        std::fs::write(&broken, b"{ this is not json").unwrap();
        let mut loader = Loader::new(Arc::new(|| {}));
        loader.start(broken.clone(), BuildSettings::default());
        assert!(loader.status().is_some());
        let result = wait(&mut loader);
        let failure = result.err().expect("a broken file must fail");
        assert_eq!(failure.path, broken);
        assert!(!failure.message.is_empty());
        assert!(loader.status().is_none());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
