//! Background BLAS rebuilds of deformed meshes: once refits have degraded
//! a skinned or morphed mesh's BLAS past `BLAS_REBUILD_RATIO`
//! (`FrameUpdate::rebuild_due`), the viewer builds a new one on a thread of
//! its own from a copy of the mesh and installs it between frames
//! (`World::install_blas`, which refits it to that frame's vertices), so
//! playback never waits for a build. Results for a world that is no longer
//! shown are dropped.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;

use raypack::accel::Blas;
use raypack::render::World;

/// A finished rebuild: the world it was made for, the mesh, the BLAS.
type Done = (u64, u32, Blas);

pub struct Rebuilds {
    tx: Sender<Done>,
    rx: Receiver<Done>,
    wake: Arc<dyn Fn() + Send + Sync>,
    /// (world, mesh) of the rebuilds running.
    running: Vec<(u64, u32)>,
}

impl Rebuilds {
    /// `wake` is called from the building thread when a rebuild is done.
    pub fn new(wake: Arc<dyn Fn() + Send + Sync>) -> Rebuilds {
        let (tx, rx) = channel();
        Rebuilds { tx, rx, wake, running: Vec::new() }
    }

    /// Starts a rebuild of each mesh in `due` of `world` (identified by
    /// `serial`) that has none running.
    pub fn start(&mut self, serial: u64, world: &World, due: &[u32]) {
        for &mesh in due {
            if self.running.contains(&(serial, mesh)) {
                continue;
            }
            self.running.push((serial, mesh));
            let m = world.scene.meshes[mesh as usize].clone();
            let materials = world.scene.materials.clone();
            let settings = world.accel.settings;
            let (tx, wake) = (self.tx.clone(), self.wake.clone());
            log::info!(
                "mesh '{}': BLAS SAH cost {:.2}x its build after refits; rebuilding in the background",
                m.name,
                world.accel.blases[mesh as usize].sah_degradation()
            );
            std::thread::spawn(move || {
                let blas = Blas::build(&m, &materials, &settings);
                if tx.send((serial, mesh, blas)).is_ok() {
                    wake();
                }
            });
        }
    }

    /// Whether no rebuild is running (nothing to install).
    pub fn is_idle(&self) -> bool {
        self.running.is_empty()
    }

    /// Installs the finished rebuilds made for `world` (`serial`); returns
    /// how many.
    pub fn install(&mut self, serial: u64, world: &mut World) -> usize {
        let mut installed = 0;
        while let Ok((s, mesh, blas)) = self.rx.try_recv() {
            self.running.retain(|&r| r != (s, mesh));
            if s != serial {
                continue;
            }
            match world.install_blas(mesh, blas) {
                Ok(_) => installed += 1,
                Err(e) => log::warn!("rebuilt BLAS not installed: {e}"),
            }
        }
        installed
    }
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    use raypack::accel::BuildSettings;
    use raypack::scene::procedural::default_scene;

    use super::*;

    #[test]
    fn a_rebuild_runs_in_the_background_and_is_installed_once() {
        let mut world = World::new(default_scene(), &BuildSettings::default());
        let mut rebuilds = Rebuilds::new(Arc::new(|| {}));
        let before = world.accel.updates.blas_rebuilds;
        rebuilds.start(7, &world, &[0, 0]);
        rebuilds.start(7, &world, &[0]);
        assert_eq!(rebuilds.running, vec![(7, 0)], "one rebuild per mesh at a time");
        let start = Instant::now();
        let mut installed = 0;
        while installed == 0 && start.elapsed() < Duration::from_secs(60) {
            installed = rebuilds.install(7, &mut world);
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(installed, 1);
        assert_eq!(world.accel.updates.blas_rebuilds, before + 1);
        assert!(rebuilds.is_idle());
        world.accel.blases[0].validate(&world.accel.settings).unwrap();
        // A rebuild for another world is dropped.
        rebuilds.start(8, &world, &[0]);
        let start = Instant::now();
        while !rebuilds.running.is_empty() && start.elapsed() < Duration::from_secs(60) {
            assert_eq!(rebuilds.install(9, &mut world), 0);
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(world.accel.updates.blas_rebuilds, before + 1);
    }
}
