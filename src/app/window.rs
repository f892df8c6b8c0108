//! The winit application: window, input, the frame loop and scene swaps.
//!
//! The event loop never waits on tracing. Each turn (`about_to_wait`) it
//! picks up whatever finished (a traced frame from the [`Tracer`], a scene
//! from the [`Loader`], a file from the open dialog), moves the camera by the
//! held keys, applies changed controls, and submits the next frame if the
//! tracer is free and the view needs one. A finished frame goes into
//! pixels' buffer and is presented on the next redraw, together with the
//! egui overlay.

use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::mpsc::{channel, Receiver};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context as _};
use glam::Vec3;
use pixels::{Pixels, PixelsBuilder, SurfaceTexture};
use winit::application::ApplicationHandler;
use winit::dpi::{LogicalSize, PhysicalPosition};
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoopProxy};
use winit::keyboard::PhysicalKey;
use winit::window::{Window, WindowId};

use raypack::accel::{AccelStats, BlasRebuilds};
use raypack::bench::error::ErrorOptions;
use raypack::config::{Action, Config, LightConfig};
use raypack::render::{DebugView, Frame, FrameUpdate, Mode, RayKind, RenderPlan, RenderSettings, RenderStats, World};
use raypack::scene::{Camera, Light, Scene, HEADLIGHT_NAME};

use super::fly_camera::{FlyCamera, MoveInput};
use super::jobs::{jitter, AutoScale, Job, Tracer, ViewKey};
use super::loader::{self, Loader};
use super::overlay::{self, Command, Controls, Facts, Level, Overlay, Refinement};
use super::playback::Playback;
use super::present::{EguiFrame, PresentParams, Presenter, FRAME_FORMAT};
use super::rebuilds::Rebuilds;
use super::sweep::{self, Outcome, QuickSweep};
use super::ViewOptions;

/// Sent by worker threads to wake the event loop.
#[derive(Debug, Clone, Copy)]
pub struct Wake;

/// How long after the last view change the view counts as moving (auto scale).
const MOVING_GRACE: Duration = Duration::from_millis(250);
/// Frame statistics go to the log this often.
const LOG_EVERY: Duration = Duration::from_secs(2);

/// GPU and window state, created in `resumed`.
struct Gfx {
    window: Arc<Window>,
    pixels: Pixels<'static>,
    presenter: Presenter,
    egui_ctx: egui::Context,
    egui_state: egui_winit::State,
    /// Size of pixels' buffer (the render size of the frame in it).
    buffer_size: [u32; 2],
    /// The last overlay drawn, for screenshots taken outside a redraw.
    last_ui: Option<EguiFrame>,
}

/// The scene being shown and what is derived from it.
struct Current {
    world: Arc<World>,
    /// Changes whenever the world (or its lights) changes: part of the view key.
    id: u64,
    /// The id it was created with: names this world for background BLAS rebuilds.
    serial: u64,
    path: Option<PathBuf>,
    accel: AccelStats,
    /// Lights as loaded, before the light controls.
    base_lights: Vec<Light>,
    /// The light controls applied to `world.scene.lights`.
    lights: LightConfig,
    diagonal: f32,
    camera_index: Option<usize>,
}

/// The frame currently in pixels' buffer.
struct Shown {
    key: ViewKey,
    samples: u32,
}

#[derive(Default)]
struct Input {
    held: HashSet<Action>,
    looking: bool,
    cursor: Option<PhysicalPosition<f64>>,
}

pub struct App {
    config: Config,
    frames_limit: Option<u64>,
    screenshot: Option<PathBuf>,
    proxy: EventLoopProxy<Wake>,
    gfx: Option<Gfx>,
    /// A failure that ends the app (reported by `run`).
    fatal: Option<anyhow::Error>,

    current: Current,
    next_id: u64,
    fly: FlyCamera,
    input: Input,
    last_tick: Instant,

    controls: Controls,
    /// The controls whose side effects (thread pool, lights, log lines) have been applied.
    applied: Controls,
    plan: RenderPlan,
    plan_key: (u64, RenderSettings),
    tracer: Tracer,
    loader: Loader,
    /// The quick sweep of the view running in the background, if any.
    sweep: Option<QuickSweep>,
    wake: Arc<dyn Fn() + Send + Sync>,
    rebuilds: Rebuilds,
    dialog: Option<Receiver<Option<PathBuf>>>,
    overlay: Overlay,
    auto: AutoScale,
    motion_key: (u64, Camera, RenderSettings),
    last_motion: Instant,

    playback: Playback,
    /// The (animation, time) the world is posed at; None: as loaded.
    posed: Option<(usize, f32)>,
    /// The last posing's cost, for the overlay.
    last_update: Option<FrameUpdate>,
    last_animation_tick: Instant,
    /// `--animation`/`--time` for the scene named on the command line, until it is shown.
    start_pose: Option<(Option<String>, f32)>,

    shown: Option<Shown>,
    failed: Option<ViewKey>,
    stats: Option<RenderStats>,
    /// A frame is in pixels' buffer that no redraw has presented yet.
    unpresented: bool,
    presented: u64,
    last_log: (Instant, u64),
    /// Main-thread time spent in redraws since the last log line, and their count.
    redraw_time: (Duration, u32),
    egui_repaint_at: Option<Instant>,
    pending_drops: Vec<PathBuf>,
    exiting: bool,
    /// An input event (key press, mouse look) of this event-loop turn; it
    /// becomes `pending_input` if the view changes with it.
    input_candidate: Option<Instant>,
    /// The earliest view-changing input that no submitted frame shows yet.
    pending_input: Option<Instant>,
    /// The input time of the frame in pixels' buffer waiting to be presented.
    unpresented_input: Option<Instant>,
    /// Input to first presented frame that shows it, last measured.
    input_latency: Option<Duration>,
    /// Frames given up because the view changed under them.
    cancelled: u64,
    /// Main-thread time of the last redraw.
    last_redraw: Duration,
}

impl App {
    pub fn new(opts: ViewOptions, proxy: EventLoopProxy<Wake>) -> anyhow::Result<App> {
        let ViewOptions { scene, embedded, animation, time, config, frames, screenshot, report } = opts;
        let file_given = scene.is_some();
        let wake: Arc<dyn Fn() + Send + Sync> = {
            let proxy = proxy.clone();
            Arc::new(move || {
                let _ = proxy.send_event(Wake);
            })
        };
        let tracer = Tracer::new(config.view.threads, wake.clone()).map_err(|e| anyhow!(e))?;
        let rebuilds = Rebuilds::new(wake.clone());
        let mut loader = Loader::new(wake.clone());
        let now = Instant::now();
        let mut overlay = Overlay::new(config.view.overlay, now);
        overlay.report = report;

        let started = Instant::now();
        let start_scene = raypack::scene::procedural::embedded(&embedded)
            .ok_or_else(|| anyhow!("no embedded scene named {embedded:?}"))?;
        let world = World::new(start_scene, &config.bvh.settings());
        log::info!(
            "{} ready: {} triangles, built in {:.0} ms",
            world.scene.name,
            world.scene.instanced_triangle_count(),
            started.elapsed().as_secs_f64() * 1e3
        );
        let current = Current::new(world, 1, None, &config.lights);
        if let Some(path) = scene {
            match loader::check_path(&path) {
                Ok(()) => loader.start(path, config.bvh.settings()),
                Err(e) => {
                    log::error!("cannot load {}: {e}", path.display());
                    overlay.notify(Level::Error, e);
                }
            }
        }
        let fly = FlyCamera::new(current.start_camera(), current.diagonal, &config.camera);
        let controls =
            Controls { render: config.render.clone(), view: config.view.clone(), lights: config.lights.clone() };
        let plan = RenderPlan::new(&current.world, &controls.render);
        let mut start_pose = match (animation, time) {
            (None, None) => None,
            (animation, t) => Some((animation, t.unwrap_or(0.0))),
        };
        let playback = if !file_given {
            new_playback(&current.world.scene, &mut start_pose, &mut overlay)
        } else {
            Playback::new(&current.world.scene, 0, 0.0)
        };
        Ok(App {
            playback,
            posed: None,
            last_update: None,
            last_animation_tick: now,
            start_pose,
            frames_limit: frames,
            screenshot,
            proxy,
            gfx: None,
            fatal: None,
            next_id: 2,
            motion_key: (current.id, fly.camera().clone(), controls.render.clone()),
            plan_key: (current.id, controls.render.clone()),
            plan,
            current,
            fly,
            input: Input::default(),
            last_tick: now,
            applied: controls.clone(),
            auto: AutoScale { scale: controls.view.resolution_scale },
            controls,
            tracer,
            loader,
            sweep: None,
            wake,
            rebuilds,
            dialog: None,
            overlay,
            // A view that has not moved yet is still: the first frames are at full scale.
            last_motion: now.checked_sub(MOVING_GRACE).unwrap_or(now),
            shown: None,
            failed: None,
            stats: None,
            unpresented: false,
            presented: 0,
            last_log: (now, 0),
            redraw_time: (Duration::ZERO, 0),
            input_candidate: None,
            pending_input: None,
            unpresented_input: None,
            input_latency: None,
            cancelled: 0,
            last_redraw: Duration::ZERO,
            egui_repaint_at: None,
            pending_drops: Vec::new(),
            exiting: false,
            config,
        })
    }

    /// What `run` returns once the loop has ended.
    pub fn finish(self) -> anyhow::Result<()> {
        match self.fatal {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn title(&self) -> String {
        let name = match &self.current.path {
            Some(p) => loader::file_name(p),
            None => self.current.world.scene.name.clone(),
        };
        format!("raypack - {name}")
    }

    fn create_gfx(&mut self, event_loop: &ActiveEventLoop) -> anyhow::Result<Gfx> {
        let w = &self.config.window;
        let attrs = Window::default_attributes()
            .with_title(self.title())
            .with_inner_size(LogicalSize::new(w.width, w.height))
            .with_resizable(true);
        let window = Arc::new(event_loop.create_window(attrs).context("cannot open a window")?);
        let size = window.inner_size();
        let (sw, sh) = (size.width.max(1), size.height.max(1));
        let buffer_size = render_size([sw, sh], self.controls.view.resolution_scale);
        let surface = SurfaceTexture::new(sw, sh, window.clone());
        let pixels = PixelsBuilder::new(buffer_size[0], buffer_size[1], surface)
            .texture_format(FRAME_FORMAT)
            .enable_vsync(w.vsync)
            .build()
            .context(
                "cannot set up the GPU surface (on Linux without a GPU, install Mesa's lavapipe: mesa-vulkan-drivers)",
            )?;
        let info = pixels.adapter().get_info();
        log::info!(
            "window {sw}x{sh} physical (scale factor {:.2}), GPU {} ({:?}), surface {:?}",
            window.scale_factor(),
            info.name,
            info.backend,
            pixels.surface_texture_format()
        );
        let presenter = Presenter::new(&pixels);
        let egui_ctx = egui::Context::default();
        let max_side = pixels.device().limits().max_texture_dimension_2d as usize;
        let egui_state = egui_winit::State::new(
            egui_ctx.clone(),
            egui::ViewportId::ROOT,
            &window,
            Some(window.scale_factor() as f32),
            window.theme(),
            Some(max_side),
        );
        Ok(Gfx { window, pixels, presenter, egui_ctx, egui_state, buffer_size, last_ui: None })
    }

    /// The effective resolution scale right now.
    fn scale(&self, now: Instant) -> f32 {
        let v = &self.controls.view;
        let moving = now.duration_since(self.last_motion) < MOVING_GRACE;
        if v.auto_scale && moving {
            self.auto.scale.min(v.resolution_scale)
        } else {
            v.resolution_scale
        }
    }

    fn window_size(&self) -> [u32; 2] {
        self.gfx.as_ref().map_or([1, 1], |g| {
            let s = g.window.inner_size();
            [s.width.max(1), s.height.max(1)]
        })
    }

    fn refinement(&self) -> Refinement {
        self.next_sample(&self.view_key(Instant::now())).0
    }

    /// Where progressive refinement of `key` stands, and the next sample to
    /// trace (jitter, accumulate), if any. With `--frames` it never idles, so
    /// the frame count always advances.
    fn next_sample(&self, key: &ViewKey) -> (Refinement, Option<([f32; 2], bool)>) {
        if self.failed.as_ref() == Some(key) {
            return (Refinement::Failed, None);
        }
        let keep_going = self.frames_limit.is_some();
        let v = &self.controls.view;
        match &self.shown {
            Some(s) if s.key == *key => {
                if !v.accumulate {
                    (Refinement::Idle, keep_going.then_some(([0.0, 0.0], false)))
                } else if s.samples >= v.max_samples && !keep_going {
                    (Refinement::Converged { samples: s.samples }, None)
                } else {
                    let state = Refinement::Accumulating { samples: s.samples, max: v.max_samples };
                    (state, Some((jitter(s.samples), true)))
                }
            }
            _ => (Refinement::Moving, Some(([0.0, 0.0], false))),
        }
    }

    fn view_key(&self, now: Instant) -> ViewKey {
        let [width, height] = render_size(self.window_size(), self.scale(now));
        let settings = RenderSettings { width, height, jitter: [0.0, 0.0], ..self.controls.render.clone() };
        ViewKey { world_id: self.current.id, camera: self.fly.camera().clone(), settings }
    }

    fn moving(&self, now: Instant) -> bool {
        now.duration_since(self.last_motion) < MOVING_GRACE
    }

    /// Cancels the frame in flight when it no longer shows what the window
    /// wants: another world or other settings, or another camera unless it
    /// is itself a (cheap, adaptive-scale) moving frame that is not yet
    /// late. So a still frame or an accumulation sample never delays a
    /// move, and while moving each frame still gets finished.
    fn cancel_stale(&mut self, now: Instant) {
        let Some(f) = self.tracer.in_flight() else { return };
        let want = self.view_key(now);
        let mut settings = f.key.settings.clone();
        (settings.width, settings.height) = (want.settings.width, want.settings.height);
        let v = &self.controls.view;
        let min_width = render_size(self.window_size(), v.min_scale.min(v.resolution_scale))[0];
        let age_ms = now.duration_since(f.started).as_secs_f32() * 1e3;
        let late = late_frame_gives_way(age_ms, v.target_frame_ms, f.key.settings.width, min_width);
        let stale = f.key.world_id != want.world_id
            || settings != want.settings
            || (f.key.camera != want.camera && (!f.moving || late));
        if stale {
            self.tracer.cancel();
        }
    }

    /// Submits the next frame if the tracer is free and the view needs one.
    fn schedule(&mut self, now: Instant) {
        if self.gfx.is_none() || self.exiting {
            return;
        }
        if self.tracer.busy() {
            self.cancel_stale(now);
            return;
        }
        let key = self.view_key(now);
        let Some((jitter, accumulate)) = self.next_sample(&key).1 else { return };
        let moving = self.controls.view.auto_scale && self.moving(now);
        let input_at = self.pending_input.take();
        self.tracer.submit(Job { world: self.current.world.clone(), key, jitter, accumulate, moving, input_at });
    }

    /// Notes an input event; it counts for the latency if the view changes this turn.
    fn input_event(&mut self, at: Instant) {
        self.input_candidate.get_or_insert(at);
    }

    /// Picks up a finished frame and puts it into pixels' buffer.
    fn collect_frame(&mut self, now: Instant) {
        let Some(gfx) = self.gfx.as_mut() else { return };
        let mut resize_error = None;
        // A frame of a world that has since been replaced (a load, a light change) is not shown.
        let current = self.current.id;
        let done = self.tracer.poll(|done, bytes| {
            if done.key.world_id != current {
                return;
            }
            if gfx.buffer_size != [done.width, done.height] {
                if let Err(e) = gfx.pixels.resize_buffer(done.width, done.height) {
                    resize_error = Some(format!("cannot resize the frame buffer: {e}"));
                    return;
                }
                gfx.presenter.rebind(&gfx.pixels);
                gfx.buffer_size = [done.width, done.height];
            }
            // pixels sizes its buffer through f32 arithmetic; never trust the lengths to match.
            let dst = gfx.pixels.frame_mut();
            let n = dst.len().min(bytes.len());
            dst[..n].copy_from_slice(&bytes[..n]);
        });
        let Some(done) = done else { return };
        if done.cancelled {
            // A moving frame given up as late: its time so far bounds its cost.
            if done.moving && self.controls.view.auto_scale {
                let v = &self.controls.view;
                let scale = done.width as f32 / self.window_size()[0].max(1) as f32;
                let ms = done.stats.wall.as_secs_f32() * 1e3;
                self.auto.jump(ms, scale, v.target_frame_ms, v.min_scale.min(v.resolution_scale), v.resolution_scale);
            }
            // Its input still waits for a frame that shows it.
            if let Some(t) = done.input_at {
                self.pending_input = Some(self.pending_input.map_or(t, |p| p.min(t)));
            }
            self.cancelled += 1;
            log::debug!("frame cancelled ({}x{}): the view changed", done.width, done.height);
            return;
        }
        if done.key.world_id != current {
            return;
        }
        if let Some(e) = resize_error {
            log::error!("{e}");
            self.overlay.notify(Level::Error, e);
            self.failed = Some(done.key);
            return;
        }
        match done.outcome {
            Err(message) => {
                log::error!("render job panicked: {message}; keeping the last good frame");
                self.overlay.notify(Level::Error, format!("rendering failed: {message}"));
                self.failed = Some(done.key);
            }
            Ok(()) => {
                if self.controls.view.auto_scale && now.duration_since(self.last_motion) < MOVING_GRACE {
                    let v = &self.controls.view;
                    let ms = done.stats.wall.as_secs_f32() * 1e3;
                    self.auto.update(ms, v.target_frame_ms, v.min_scale.min(v.resolution_scale), v.resolution_scale);
                }
                self.overlay.perf.frame(now, &done.stats);
                self.shown = Some(Shown { key: done.key, samples: done.samples });
                self.stats = Some(done.stats);
                self.failed = None;
                self.unpresented = true;
                // Several frames may arrive between redraws: keep the earliest input.
                self.unpresented_input = match (self.unpresented_input, done.input_at) {
                    (Some(a), Some(b)) => Some(a.min(b)),
                    (a, b) => a.or(b),
                };
                if let Some(g) = &self.gfx {
                    g.window.request_redraw();
                }
            }
        }
    }

    /// Swaps in a finished load, or reports why it failed.
    fn collect_load(&mut self) {
        let Some(result) = self.loader.poll() else {
            if self.loader.status().is_some() {
                self.request_redraw();
            }
            return;
        };
        match result {
            Ok(loaded) => {
                let name = loader::file_name(&loaded.path);
                let s = &loaded.world.scene;
                log::info!(
                    "loaded scene {name}: {} triangles, {} meshes, {} instances, {} lights, {} cameras in {:.0} ms",
                    s.instanced_triangle_count(),
                    s.meshes.len(),
                    s.instances.len(),
                    s.lights.len(),
                    s.cameras.len(),
                    loaded.elapsed.as_secs_f64() * 1e3
                );
                self.next_id += 1;
                if loaded.rebuilt {
                    // Same scene, new BVH: the view and the camera stay.
                    let (path, camera_index) = (self.current.path.clone(), self.current.camera_index);
                    self.current = Current::new(loaded.world, self.next_id, path, &self.controls.lights);
                    self.current.camera_index = camera_index;
                    // Built at rest: pose it again at the animation's time.
                    self.posed = None;
                    self.request_redraw();
                    return;
                }
                for w in &s.warnings {
                    log::warn!("{name}: {w}");
                    self.overlay.notify(Level::Warning, format!("{name}: {w}"));
                }
                self.current = Current::new(loaded.world, self.next_id, Some(loaded.path), &self.controls.lights);
                self.playback = new_playback(&self.current.world.scene, &mut self.start_pose, &mut self.overlay);
                self.posed = None;
                self.last_update = None;
                self.fly = FlyCamera::new(self.current.start_camera(), self.current.diagonal, &self.config.camera);
                self.shown = None;
                self.failed = None;
                if let Some(g) = &self.gfx {
                    g.window.set_title(&self.title());
                }
            }
            Err(f) => {
                log::error!("failed to load {}: {}", f.path.display(), f.message);
                self.overlay
                    .notify(Level::Error, format!("could not load {}: {}", loader::file_name(&f.path), f.message));
            }
        }
        self.request_redraw();
    }

    fn handle_drops(&mut self) {
        if self.pending_drops.is_empty() {
            return;
        }
        let drops = std::mem::take(&mut self.pending_drops);
        log::info!("dropped: {}", drops.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
        self.open(&drops);
    }

    /// Starts loading the one path in `paths`, or reports why not.
    fn open(&mut self, paths: &[PathBuf]) {
        match loader::check_drop(paths) {
            Ok(path) => self.loader.start(path, self.config.bvh.settings()),
            Err(e) => {
                log::error!("cannot load the dropped file: {e}; keeping the current scene");
                self.overlay.notify(Level::Error, e);
            }
        }
        self.request_redraw();
    }

    fn open_dialog(&mut self) {
        if self.dialog.is_some() {
            return;
        }
        let (tx, rx) = channel();
        let proxy = self.proxy.clone();
        let spawned = std::thread::Builder::new().name("raypack-open-dialog".into()).spawn(move || {
            let picked = rfd::FileDialog::new()
                .set_title("Open a glTF scene")
                .add_filter("glTF scenes", &["gltf", "glb"])
                .pick_file();
            let _ = tx.send(picked);
            let _ = proxy.send_event(Wake);
        });
        match spawned {
            Ok(_) => self.dialog = Some(rx),
            Err(e) => {
                self.overlay.notify(Level::Error, format!("cannot open a file dialog: {e}"));
            }
        }
    }

    fn collect_dialog(&mut self) {
        let Some(rx) = &self.dialog else { return };
        match rx.try_recv() {
            Ok(Some(path)) => {
                self.dialog = None;
                self.open(&[path]);
            }
            Ok(None) => {
                self.dialog = None;
                log::info!("file dialog closed without a file (or no dialog backend: xdg portal or zenity)");
            }
            Err(std::sync::mpsc::TryRecvError::Empty) => {}
            Err(std::sync::mpsc::TryRecvError::Disconnected) => self.dialog = None,
        }
    }

    /// Moves the camera by the held keys.
    fn tick_camera(&mut self, now: Instant) {
        let dt = now.duration_since(self.last_tick).as_secs_f32().min(0.1);
        self.last_tick = now;
        let held = |a| if self.input.held.contains(&a) { 1.0 } else { 0.0 };
        let input = MoveInput {
            forward: held(Action::Forward) - held(Action::Back),
            right: held(Action::Right) - held(Action::Left),
            up: held(Action::Up) - held(Action::Down),
            fast: self.input.held.contains(&Action::Fast),
        };
        self.fly.update(&input, dt);
    }

    /// Advances the animation's clock and, when no frame holds the world,
    /// poses the world at it (on the render pool): moved instances, deformed
    /// meshes (BLAS refits; rebuilds in the background, installed here when
    /// done), the TLAS, cameras and lights. A camera chosen from the scene
    /// that the user has not moved away from follows its animated node.
    fn tick_animation(&mut self, now: Instant) {
        let dt = now.duration_since(self.last_animation_tick).as_secs_f32().min(0.1);
        self.last_animation_tick = now;
        // The clock starts once the start time has been shown.
        if self.posed.is_some() {
            self.playback.advance(dt);
        }
        let serial = self.current.serial;
        if let (false, Some(world)) = (self.rebuilds.is_idle(), Arc::get_mut(&mut self.current.world)) {
            // The same vertices, a better tree: the hits (and the image) do not change.
            if self.tracer.install(|| self.rebuilds.install(serial, world)) > 0 {
                self.current.accel = world.accel.stats();
            }
        }
        let Some((clip, t)) = self.playback.pose() else { return };
        if self.posed == Some((clip, t)) {
            return;
        }
        // A frame in flight holds the world: pose it on a later turn.
        let Some(world) = Arc::get_mut(&mut self.current.world) else { return };
        let (cameras, lights) = (world.scene.cameras.clone(), world.scene.lights.clone());
        let update = self.tracer.install(|| world.set_time(clip, t));
        self.rebuilds.start(serial, world, &update.rebuild_due);
        self.posed = Some((clip, t));
        let followed = self.current.camera_index.and_then(|i| Some((cameras.get(i)?, world.scene.cameras.get(i)?)));
        if let Some((before, after)) = followed {
            if self.fly.camera() == before && before != after {
                self.fly.set_camera(after.clone());
            }
        }
        if update.moved > 0 || update.reshaped > 0 || world.scene.cameras != cameras || world.scene.lights != lights {
            self.current.accel = world.accel.stats();
            self.next_id += 1;
            self.current.id = self.next_id;
        }
        if self.last_update.is_none() {
            log::info!("first pose of {} at {t:.2} s: {}", self.current.world.scene.name, update.summary());
        }
        self.last_update = Some(update);
    }

    fn moving_keys_held(&self) -> bool {
        [Action::Forward, Action::Back, Action::Left, Action::Right, Action::Up, Action::Down]
            .iter()
            .any(|a| self.input.held.contains(a))
    }

    /// Applies changed controls: thread pool, lights, plan; logs each change.
    fn sync_controls(&mut self, now: Instant) {
        if self.controls != self.applied {
            for line in overlay::describe_changes(&self.applied, &self.controls) {
                log::info!("{line}");
            }
            if self.controls.view.threads != self.applied.view.threads {
                match self.tracer.set_threads(self.controls.view.threads) {
                    Ok(()) => log::info!("render pool: {} threads", self.tracer.threads()),
                    Err(e) => {
                        self.overlay.notify(Level::Error, e);
                        self.controls.view.threads = self.applied.view.threads;
                    }
                }
            }
            if self.controls.view.resolution_scale != self.applied.view.resolution_scale {
                self.auto.scale = self.controls.view.resolution_scale;
            }
            self.applied = self.controls.clone();
        }
        // Lights live in the world; change them when no job holds it.
        if self.current.lights != self.controls.lights {
            if let Some(world) = Arc::get_mut(&mut self.current.world) {
                world.scene.lights = apply_lights(&self.current.base_lights, &self.controls.lights);
                self.current.lights = self.controls.lights.clone();
                // The base lights are the loaded ones: move them to the animation's time again.
                self.posed = None;
                self.next_id += 1;
                self.current.id = self.next_id;
            }
        }
        let plan_key = (self.current.id, self.controls.render.clone());
        if plan_key != self.plan_key {
            self.plan = RenderPlan::new(&self.current.world, &self.controls.render);
            self.plan_key = plan_key;
        }
        let motion_key = (self.current.id, self.fly.camera().clone(), self.controls.render.clone());
        if motion_key != self.motion_key {
            // A still view starts to move: its last frame predicts the scale.
            if !self.moving(now) && self.controls.view.auto_scale {
                if let (Some(stats), Some(g)) = (&self.stats, &self.gfx) {
                    let v = &self.controls.view;
                    let scale = g.buffer_size[0] as f32 / self.window_size()[0].max(1) as f32;
                    let ms = stats.wall.as_secs_f32() * 1e3;
                    let min = v.min_scale.min(v.resolution_scale);
                    self.auto.scale = v.resolution_scale;
                    self.auto.jump(ms, scale, v.target_frame_ms, min, v.resolution_scale);
                }
            }
            self.motion_key = motion_key;
            self.last_motion = now;
            if let Some(t) = self.input_candidate {
                self.pending_input.get_or_insert(t);
            }
        }
        self.input_candidate = None;
    }

    fn request_redraw(&self) {
        if let Some(g) = &self.gfx {
            g.window.request_redraw();
        }
    }

    fn on_key(&mut self, event_loop: &ActiveEventLoop, code: winit::keyboard::KeyCode, pressed: bool, repeat: bool) {
        let actions: Vec<Action> = self.config.keys.actions(code).collect();
        for action in actions {
            let held = matches!(
                action,
                Action::Forward
                    | Action::Back
                    | Action::Left
                    | Action::Right
                    | Action::Up
                    | Action::Down
                    | Action::Fast
            );
            if pressed && !repeat {
                self.input_event(Instant::now());
            }
            if held {
                if pressed {
                    self.input.held.insert(action);
                } else {
                    self.input.held.remove(&action);
                }
                continue;
            }
            if !pressed || repeat {
                continue;
            }
            match action {
                Action::CyclePrimaryMode => self.cycle_mode(RayKind::Primary),
                Action::CycleShadowMode => self.cycle_mode(RayKind::Shadow),
                Action::CycleReflectionMode => self.cycle_mode(RayKind::Reflection),
                Action::CycleDebugView => {
                    self.controls.render.debug_view = overlay::cycle(&DebugView::ALL, self.controls.render.debug_view);
                }
                Action::ToggleAccumulation => self.controls.view.accumulate ^= true,
                Action::ToggleAutoScale => self.controls.view.auto_scale ^= true,
                Action::ToggleOverlay => self.overlay.visible ^= true,
                Action::TogglePlayback if self.playback.pose().is_some() => {
                    self.playback.playing ^= true;
                    log::info!("animation {}", if self.playback.playing { "playing" } else { "paused" });
                }
                Action::FrameScene => self.command(event_loop, Command::FrameScene),
                Action::NextCamera => {
                    let n = self.current.world.scene.cameras.len();
                    if n > 0 {
                        let next = self.current.camera_index.map_or(0, |i| (i + 1) % n);
                        self.command(event_loop, Command::SelectCamera(next));
                    }
                }
                Action::OpenFile => self.command(event_loop, Command::OpenFile),
                Action::CopyCamera => self.command(event_loop, Command::CopyCamera),
                Action::QuickSweep => self.command(event_loop, Command::QuickSweep),
                Action::Quit => self.command(event_loop, Command::Quit),
                _ => {}
            }
        }
        self.request_redraw();
    }

    /// Cycles one ray kind's traversal mode over `Mode::ALL` and logs it (even
    /// when only one mode exists, so the switch is visible).
    fn cycle_mode(&mut self, kind: RayKind) {
        let mode = overlay::cycle(&Mode::ALL, self.controls.render.modes.get(kind));
        self.controls.render.modes.set(kind, mode);
        self.applied.render.modes.set(kind, mode);
        log::info!("{} mode -> {}", kind.name(), mode.name());
    }

    fn command(&mut self, event_loop: &ActiveEventLoop, command: Command) {
        match command {
            Command::OpenFile => self.open_dialog(),
            Command::FrameScene => {
                self.fly.set_camera(Camera::framing(&self.current.world.accel.bounds()));
                self.current.camera_index = None;
                log::info!("camera -> frame scene");
            }
            Command::SelectCamera(i) => {
                if let Some(c) = self.current.world.scene.cameras.get(i) {
                    log::info!("camera -> {i} \"{}\"", c.name);
                    self.fly.set_camera(c.clone());
                    self.current.camera_index = Some(i);
                }
            }
            Command::CopyCamera => {
                let text = crate::cli::CameraArgs::options_for(self.fly.camera());
                log::info!("camera: {text}");
                if let Some(g) = &self.gfx {
                    g.egui_ctx.copy_text(text.clone());
                    g.window.request_redraw();
                }
                self.overlay.copied = Some(text);
            }
            Command::Rebuild(builder, tlas_builder) => {
                self.config.bvh.builder = builder;
                self.config.bvh.tlas_builder = tlas_builder;
                let mut scene = self.current.world.scene.clone();
                // The loaded lights: the light controls are applied again on arrival.
                scene.lights = self.current.base_lights.clone();
                let label = self.current.path.clone().unwrap_or_else(|| PathBuf::from("default"));
                self.loader.rebuild(label, scene, self.config.bvh.settings());
            }
            Command::QuickSweep => self.start_sweep(),
            Command::CancelSweep => {
                if let Some(s) = &mut self.sweep {
                    s.cancel();
                    log::info!("quick sweep: cancelling");
                }
            }
            Command::Quit => self.quit(event_loop),
        }
    }

    /// Starts a quick `bench --error` sweep of the scene as shown (its
    /// lights as set) from the camera and the render settings as they are,
    /// unless one runs already.
    fn start_sweep(&mut self) {
        if self.sweep.is_some() {
            return;
        }
        let scene = self.current.world.scene.clone();
        let dir = sweep::default_dir();
        log::info!("quick sweep of the view: {} into {}", scene.name, dir.display());
        let opts = ErrorOptions::quick(self.controls.render.clone());
        let camera = self.fly.camera().clone();
        let build = self.current.world.accel.settings;
        self.sweep = Some(QuickSweep::start(scene, build, camera, opts, dir, self.wake.clone()));
    }

    /// Shows a finished quick sweep's report, or says why there is none.
    fn collect_sweep(&mut self) {
        let Some(s) = &mut self.sweep else { return };
        let Some(outcome) = s.poll() else { return };
        let dir = s.dir.clone();
        self.sweep = None;
        match outcome {
            Outcome::Report(report) => {
                log::info!("quick sweep done: {} configurations, written to {}", report.configs.len(), dir.display());
                let source = format!("quick sweep of the view ({}), {}", report.scene, dir.display());
                self.overlay.report = Some((*report, source));
            }
            Outcome::Cancelled => {
                log::info!("quick sweep cancelled");
                self.overlay.notify(Level::Warning, "the quick sweep was cancelled");
            }
            Outcome::Failed(e) => {
                log::error!("quick sweep failed: {e}");
                self.overlay.notify(Level::Error, format!("the quick sweep failed: {e}"));
            }
        }
        self.request_redraw();
    }

    /// Writes the screenshot (if asked for) and ends the loop.
    fn quit(&mut self, event_loop: &ActiveEventLoop) {
        if self.exiting {
            return;
        }
        self.exiting = true;
        if let Some(path) = self.screenshot.clone() {
            if let Err(e) = self.write_screenshot(&path) {
                log::error!("screenshot {}: {e}", path.display());
                self.fatal.get_or_insert(anyhow!("cannot write the screenshot {}: {e}", path.display()));
            }
        }
        log::info!("exiting after {} presented frames", self.presented);
        event_loop.exit();
    }

    /// The window as shown (frame and overlay), or else the traced frame alone.
    fn write_screenshot(&mut self, path: &std::path::Path) -> Result<(), String> {
        let Some(gfx) = self.gfx.as_mut() else { return Err("no window".into()) };
        let size = gfx.window.inner_size();
        let captured = gfx.presenter.capture(
            &gfx.pixels,
            [size.width.max(1), size.height.max(1)],
            self.controls.view.upscale,
            gfx.last_ui.as_ref(),
        );
        match captured {
            Ok(image) => {
                image.save(path).map_err(|e| e.to_string())?;
                log::info!(
                    "screenshot written: {} ({}x{}, window with overlay)",
                    path.display(),
                    image.width(),
                    image.height()
                );
            }
            Err(e) => {
                log::warn!("cannot capture the window ({e}); writing the traced frame instead");
                let frame = frame_from_f16(gfx.buffer_size, gfx.pixels.frame());
                frame.save_png(path, self.controls.view.exposure).map_err(|e| e.to_string())?;
                log::info!("screenshot written: {} ({}x{}, traced frame)", path.display(), frame.width, frame.height);
            }
        }
        Ok(())
    }

    fn redraw(&mut self, event_loop: &ActiveEventLoop) {
        let now = Instant::now();
        let window_size = self.window_size();
        let refinement = self.refinement();
        let scale = self.scale(now);
        let App {
            gfx,
            overlay,
            controls,
            current,
            plan,
            stats,
            tracer,
            loader,
            fly,
            config,
            input_latency,
            last_redraw,
            playback,
            last_update,
            sweep,
            ..
        } = self;
        let Some(gfx) = gfx.as_mut() else { return };
        let size = gfx.window.inner_size();
        if size.width == 0 || size.height == 0 {
            return;
        }
        let facts = Facts {
            world: &current.world,
            scene_path: current.path.as_deref(),
            accel: &current.accel,
            plan,
            stats: stats.as_ref(),
            render_size: gfx.buffer_size,
            window_size,
            scale,
            refinement,
            load: loader.status(),
            threads: tracer.threads(),
            camera_speed: fly.speed(),
            keys: &config.keys,
            input_latency: *input_latency,
            present_ms: last_redraw.as_secs_f64() * 1e3,
            update: last_update.as_ref(),
            sweep: sweep.as_ref().map(QuickSweep::status),
        };
        let input = gfx.egui_state.take_egui_input(&gfx.window);
        let mut commands = Vec::new();
        let output = gfx.egui_ctx.run_ui(input, |ui| commands = overlay.ui(ui, controls, playback, &facts));
        gfx.egui_state.handle_platform_output(&gfx.window, output.platform_output);
        let primitives = gfx.egui_ctx.tessellate(output.shapes, output.pixels_per_point);
        let screen = egui_wgpu::ScreenDescriptor {
            size_in_pixels: [size.width, size.height],
            pixels_per_point: output.pixels_per_point,
        };
        let ui_frame = EguiFrame { primitives, screen };
        gfx.presenter.update_egui_textures(&gfx.pixels, &output.textures_delta);
        let params = PresentParams {
            exposure: controls.view.exposure,
            tonemap: controls.render.debug_view == DebugView::Shaded,
            upscale: controls.view.upscale,
        };
        gfx.presenter.set_params(gfx.pixels.queue(), &params);
        let presenter = &mut gfx.presenter;
        let result = gfx.pixels.render_with(|encoder, target, ctx| {
            presenter.encode(&ctx.device, &ctx.queue, encoder, target, params.upscale, Some(&ui_frame));
            Ok(())
        });
        gfx.presenter.free_egui_textures(&output.textures_delta);
        gfx.last_ui = Some(ui_frame);
        if let Err(e) = result {
            log::error!("presenting failed: {e}");
            overlay.notify(Level::Error, format!("presenting failed: {e}"));
        }
        self.egui_repaint_at = output
            .viewport_output
            .get(&egui::ViewportId::ROOT)
            .map(|v| v.repaint_delay)
            .filter(|d| *d < Duration::from_secs(1))
            .map(|d| now + d);
        self.last_redraw = now.elapsed();
        self.redraw_time.0 += self.last_redraw;
        self.redraw_time.1 += 1;
        if self.unpresented {
            self.unpresented = false;
            self.frame_presented(event_loop, now);
        }
        for c in commands {
            self.command(event_loop, c);
        }
    }

    fn frame_presented(&mut self, event_loop: &ActiveEventLoop, now: Instant) {
        self.presented += 1;
        if let Some(t) = self.unpresented_input.take() {
            self.input_latency = Some(now.duration_since(t));
        }
        let Some(stats) = &self.stats else { return };
        let [w, h] = self.gfx.as_ref().map_or([0, 0], |g| g.buffer_size);
        if self.presented == 1 {
            log::info!("first frame presented: {w}x{h}, {}", stats.summary());
        } else if now.duration_since(self.last_log.0) >= LOG_EVERY {
            let frames = self.presented - self.last_log.1;
            let fps = frames as f64 / now.duration_since(self.last_log.0).as_secs_f64();
            let (busy, redraws) = self.redraw_time;
            let b = stats.breakdown();
            log::info!(
                "presented {} frames ({fps:.1} fps): {w}x{h}, trace {:.1} ms/frame, {:.2} Mrays/s, redraw {:.1} ms; {}; \
                 scale {:.2}{}; split: trace {:.1}, shade {:.1}, generate {:.1}, other {:.1} ms; input latency {}; \
                 {} frames cancelled",
                self.presented,
                b.frame_ms,
                stats.mrays_per_s(),
                busy.as_secs_f64() * 1e3 / f64::from(redraws.max(1)),
                overlay::refinement_text(self.refinement()),
                // The presented frame's scale (the window may differ by rounding).
                w as f32 / self.window_size()[0].max(1) as f32,
                if self.controls.view.auto_scale { " (adaptive)" } else { "" },
                b.trace_ms,
                b.shade_ms,
                b.generate_ms,
                b.other_ms,
                self.input_latency.map_or("-".into(), |d| format!("{:.0} ms", d.as_secs_f64() * 1e3)),
                self.cancelled
            );
            if let (Some((clip, t)), Some(u)) = (self.playback.pose(), &self.last_update) {
                log::info!(
                    "animation \"{}\" at {t:.2} s ({}): last pose {}; since load {:?}",
                    self.playback.clips[clip].0,
                    if self.playback.playing { "playing" } else { "paused" },
                    u.summary(),
                    self.current.accel.updates
                );
            }
            self.last_log = (now, self.presented);
            self.redraw_time = (Duration::ZERO, 0);
        }
        // `--frames N` ends on a full-resolution frame (the screenshot's), so
        // frames traced at the adaptive scale do not count towards the end.
        // A playing animation keeps the view moving, and so at the adaptive
        // scale: once N frames are shown it pauses, and the still view's
        // next frame is the full-resolution one.
        let full = render_size(self.window_size(), self.controls.view.resolution_scale) == [w, h];
        if self.frames_limit.is_some_and(|n| self.presented >= n) {
            if full {
                self.quit(event_loop);
            } else if self.playback.playing {
                self.playback.playing = false;
                log::info!(
                    "animation paused after {} presented frames, for a full-resolution last frame",
                    self.presented
                );
            }
        }
    }
}

impl ApplicationHandler<Wake> for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.gfx.is_some() {
            return;
        }
        match self.create_gfx(event_loop) {
            Ok(gfx) => {
                gfx.window.request_redraw();
                self.gfx = Some(gfx);
                self.schedule(Instant::now());
            }
            Err(e) => {
                log::error!("{e:#}");
                self.fatal = Some(e);
                event_loop.exit();
            }
        }
    }

    fn user_event(&mut self, _event_loop: &ActiveEventLoop, _event: Wake) {
        // The work happens in about_to_wait, which follows every batch of events.
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        let Some(gfx) = self.gfx.as_mut() else { return };
        let response = gfx.egui_state.on_window_event(&gfx.window, &event);
        if response.repaint {
            gfx.window.request_redraw();
        }
        let over_ui = gfx.egui_ctx.is_pointer_over_egui();
        let typing = gfx.egui_ctx.text_edit_focused();
        match event {
            WindowEvent::CloseRequested => self.quit(event_loop),
            WindowEvent::Resized(size) => {
                if size.width > 0 && size.height > 0 {
                    if let Err(e) = gfx.pixels.resize_surface(size.width, size.height) {
                        log::error!("cannot resize the surface: {e}");
                    }
                }
                gfx.window.request_redraw();
            }
            WindowEvent::RedrawRequested => self.redraw(event_loop),
            WindowEvent::Focused(false) => self.input = Input::default(),
            WindowEvent::KeyboardInput { event, .. } => {
                if let PhysicalKey::Code(code) = event.physical_key {
                    let pressed = event.state == ElementState::Pressed;
                    // Releases always count, so no key stays held.
                    if !typing || !pressed {
                        self.on_key(event_loop, code, pressed, event.repeat);
                    }
                }
            }
            WindowEvent::MouseInput { state, button: MouseButton::Right, .. } => {
                self.input.looking = state == ElementState::Pressed && !over_ui;
            }
            WindowEvent::CursorMoved { position, .. } => {
                if self.input.looking {
                    self.input_event(Instant::now());
                    if let Some(last) = self.input.cursor {
                        self.fly.look((position.x - last.x) as f32, (position.y - last.y) as f32);
                    }
                }
                self.input.cursor = Some(position);
            }
            WindowEvent::CursorLeft { .. } => self.input.cursor = None,
            WindowEvent::MouseWheel { delta, .. } if !over_ui => {
                let notches = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y,
                    MouseScrollDelta::PixelDelta(p) => (p.y / 40.0) as f32,
                };
                self.fly.scroll(notches);
            }
            WindowEvent::DroppedFile(path) => self.pending_drops.push(path),
            WindowEvent::HoveredFile(path) => log::debug!("hovering {}", path.display()),
            _ => {}
        }
    }

    fn about_to_wait(&mut self, event_loop: &ActiveEventLoop) {
        if self.exiting {
            return;
        }
        let now = Instant::now();
        self.handle_drops();
        self.collect_dialog();
        self.collect_load();
        self.collect_sweep();
        self.tick_camera(now);
        self.collect_frame(now);
        self.sync_controls(now);
        self.tick_animation(now);
        self.schedule(now);
        if self.egui_repaint_at.is_some_and(|t| t <= now) {
            self.egui_repaint_at = None;
            self.request_redraw();
        }
        let mut wake = self.egui_repaint_at;
        let mut soonest = |t: Instant| wake = Some(wake.map_or(t, |w| w.min(t)));
        if self.moving_keys_held() || self.playback.playing {
            // Keep integrating the movement (or the animation's clock).
            soonest(now + Duration::from_millis(8));
        }
        if self.loader.status().is_some() || self.sweep.is_some() {
            // Keep the progress (and the elapsed time) moving.
            soonest(now + Duration::from_millis(250));
        }
        if self.controls.view.auto_scale && now.duration_since(self.last_motion) < MOVING_GRACE {
            // Wake when the view stops counting as moving, to trace at full scale.
            soonest(self.last_motion + MOVING_GRACE);
        }
        event_loop.set_control_flow(wake.map_or(ControlFlow::Wait, ControlFlow::WaitUntil));
    }
}

impl Current {
    fn new(mut world: World, id: u64, path: Option<PathBuf>, lights: &LightConfig) -> Current {
        // The viewer must not stall: BLAS rebuilds of deformed meshes run in its background.
        world.blas_rebuilds = BlasRebuilds::Deferred;
        let base_lights = world.scene.lights.clone();
        world.scene.lights = apply_lights(&base_lights, lights);
        let bounds = world.accel.bounds();
        let diagonal = if bounds.is_empty() { 1.0 } else { bounds.diagonal().length() };
        let accel = world.accel.stats();
        let camera_index = if world.scene.cameras.is_empty() { None } else { Some(0) };
        Current {
            world: Arc::new(world),
            id,
            serial: id,
            path,
            accel,
            base_lights,
            lights: lights.clone(),
            diagonal,
            camera_index,
        }
    }

    /// The scene's first camera, or one framing its bounds.
    fn start_camera(&self) -> Camera {
        let scene: &Scene = &self.world.scene;
        scene.cameras.first().cloned().unwrap_or_else(|| Camera::framing(&self.world.accel.bounds()))
    }
}

/// Playback of a newly shown scene: from the command line's `--animation`
/// and `--time` the first time (a missing animation is a warning), else
/// its first animation from 0.
fn new_playback(scene: &Scene, start: &mut Option<(Option<String>, f32)>, overlay: &mut Overlay) -> Playback {
    let (clip, t) = match start.take() {
        None => (0, 0.0),
        Some((None, t)) => (0, t),
        Some((Some(key), t)) => match scene.find_animation(&key) {
            Some(clip) => (clip, t),
            None => {
                let text = format!("{} has no animation {key:?}; playing the first", scene.name);
                log::warn!("{text}");
                overlay.notify(Level::Warning, text);
                (0, t)
            }
        },
    };
    let p = Playback::new(scene, clip, t);
    if let Some((clip, t)) = p.pose() {
        log::info!("playing animation \"{}\" ({:.2} s) from {t:.2} s", p.clips[clip].0, p.duration());
    }
    p
}

/// The lights to render: the loaded ones scaled, without the headlight if it is off.
pub fn apply_lights(base: &[Light], config: &LightConfig) -> Vec<Light> {
    base.iter()
        .filter(|l| config.headlight || l.name != HEADLIGHT_NAME)
        .map(|l| Light { intensity: l.intensity * config.intensity_scale, ..l.clone() })
        .collect()
}

/// The render size for a window of `window` physical pixels at `scale`.
/// Whether a moving frame traced at `width` for `age_ms` so far is given
/// up for the newer view: when it is late (twice the target) and a smaller
/// scale is left to restart at. At the minimum scale it is finished, so a
/// view that keeps changing still shows frames on a machine too slow for
/// the target (else every frame would be cancelled and none presented).
fn late_frame_gives_way(age_ms: f32, target_ms: f32, width: u32, min_width: u32) -> bool {
    age_ms > 2.0 * target_ms && width > min_width
}

pub fn render_size(window: [u32; 2], scale: f32) -> [u32; 2] {
    let s = if scale.is_finite() { scale.clamp(0.01, 1.0) } else { 1.0 };
    window.map(|w| ((w.max(1) as f32 * s).round() as u32).clamp(1, w.max(1)))
}

/// Rebuilds a linear frame from Rgba16Float bytes (the screenshot fallback).
fn frame_from_f16(size: [u32; 2], bytes: &[u8]) -> Frame {
    let mut frame = Frame::new(size[0], size[1]);
    for (p, px) in frame.pixels.iter_mut().zip(bytes.chunks_exact(8)) {
        let c = |i: usize| half::f16::from_le_bytes([px[i], px[i + 1]]).to_f32();
        *p = Vec3::new(c(0), c(2), c(4));
    }
    frame
}

#[cfg(test)]
mod tests {
    use super::*;
    use raypack::scene::LightKind;

    fn light(name: &str) -> Light {
        Light {
            name: name.into(),
            kind: LightKind::Point,
            intensity: Vec3::splat(2.0),
            position: Vec3::ZERO,
            direction: Vec3::NEG_Z,
            range: None,
        }
    }

    #[test]
    fn light_controls_scale_and_drop_the_headlight() {
        let base = vec![light("sun"), light(HEADLIGHT_NAME)];
        let all = apply_lights(&base, &LightConfig { intensity_scale: 1.0, headlight: true });
        assert_eq!(all, base);
        let dim = apply_lights(&base, &LightConfig { intensity_scale: 0.5, headlight: false });
        assert_eq!(dim.len(), 1);
        assert_eq!(dim[0].name, "sun");
        assert_eq!(dim[0].intensity, Vec3::ONE);
    }

    #[test]
    fn a_late_moving_frame_gives_way_only_to_a_cheaper_one() {
        let min = render_size([1280, 720], 0.125)[0];
        assert!(!late_frame_gives_way(60.0, 33.0, 640, min), "not late yet");
        assert!(late_frame_gives_way(70.0, 33.0, 640, min), "late, and a smaller scale is left");
        assert!(!late_frame_gives_way(500.0, 33.0, min, min), "at the minimum scale it is finished");
    }

    #[test]
    fn render_size_follows_the_scale() {
        assert_eq!(render_size([1280, 720], 1.0), [1280, 720]);
        assert_eq!(render_size([1280, 720], 0.5), [640, 360]);
        assert_eq!(render_size([3, 1], 0.01), [1, 1]);
        assert_eq!(render_size([0, 0], 1.0), [1, 1]);
        assert_eq!(render_size([100, 100], f32::NAN), [100, 100]);
    }

    #[test]
    fn f16_frames_decode() {
        let mut bytes = Vec::new();
        for v in [1.0f32, 0.5, 0.25, 1.0] {
            bytes.extend_from_slice(&half::f16::from_f32(v).to_le_bytes());
        }
        let f = frame_from_f16([1, 1], &bytes);
        assert_eq!(f.pixels, vec![Vec3::new(1.0, 0.5, 0.25)]);
    }
}
