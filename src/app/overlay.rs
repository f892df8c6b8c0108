//! The egui overlay: performance, traversal modes, render settings, scene
//! facts, and the notices (load errors, warnings, render panics) that stay
//! until dismissed.
//!
//! The overlay edits a [`Controls`] value in place and returns one-shot
//! [`Command`]s; the window compares `Controls` before and after to apply
//! and log changes, so keyboard shortcuts and widgets share one path.

use std::collections::VecDeque;
use std::path::Path;
use std::time::{Duration, Instant};

use egui::{Color32, RichText, Ui};

use raypack::accel::{AccelStats, Builder, TlasBuilder};
use raypack::config::{Action, KeyBindings, LightConfig, Upscale, ViewConfig};
use raypack::render::{
    Breakdown, DebugView, FrameUpdate, Mode, RayKind, RayOrder, RenderPlan, RenderSettings, RenderStats, World,
};

use super::loader::LoadStatus;
use super::playback::{Playback, SPEEDS};
use super::sweep::SweepStatus;

/// Everything the user can change from the overlay or the keyboard.
#[derive(Clone, Debug, PartialEq)]
pub struct Controls {
    /// width, height and jitter are set per frame by the window.
    pub render: RenderSettings,
    pub view: ViewConfig,
    pub lights: LightConfig,
}

/// One-shot requests from the overlay.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    OpenFile,
    FrameScene,
    SelectCamera(usize),
    /// Copy the camera as `--eye/--target/--up/--fov` options.
    CopyCamera,
    /// Rebuild the scene's BVHs with these BLAS and TLAS builders (in the background).
    Rebuild(Builder, TlasBuilder),
    /// Start a quick `bench --error` sweep of the view (in the background).
    QuickSweep,
    CancelSweep,
    Quit,
}

/// How far progressive anti-aliasing has got.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refinement {
    /// The view is changing: every frame is a first sample.
    Moving,
    Accumulating {
        samples: u32,
        max: u32,
    },
    /// `max` samples reached; nothing is traced until the view changes.
    Converged {
        samples: u32,
    },
    /// Accumulation is off and the view is still: idle.
    Idle,
    /// The last frame's job panicked; nothing is traced until the view changes.
    Failed,
}

/// What the overlay shows this frame (borrowed from the window).
pub struct Facts<'a> {
    pub world: &'a World,
    pub scene_path: Option<&'a Path>,
    pub accel: &'a AccelStats,
    pub plan: &'a RenderPlan,
    pub stats: Option<&'a RenderStats>,
    pub render_size: [u32; 2],
    pub window_size: [u32; 2],
    /// The scale in use (auto scale may hold it below `view.resolution_scale`).
    pub scale: f32,
    pub refinement: Refinement,
    pub load: Option<&'a LoadStatus>,
    pub threads: usize,
    pub camera_speed: f32,
    pub keys: &'a KeyBindings,
    /// Input to the first presented frame that shows it, last measured.
    pub input_latency: Option<Duration>,
    /// Main-thread time of the last redraw (egui and presentation).
    pub present_ms: f64,
    /// The last posing of the world at the animation's time.
    pub update: Option<&'a FrameUpdate>,
    /// The quick sweep running, if any.
    pub sweep: Option<&'a SweepStatus>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Error,
    Warning,
}

/// A message that stays until dismissed.
#[derive(Clone, Debug, PartialEq)]
pub struct Notice {
    pub id: u64,
    pub level: Level,
    pub text: String,
}

/// Rolling frame statistics: presented frames per second and a Mrays/s history.
#[derive(Clone, Debug)]
pub struct Perf {
    start: Instant,
    presented: VecDeque<Instant>,
    /// (seconds since start, Mrays/s)
    history: VecDeque<[f64; 2]>,
    /// The last frames' phase times, oldest first.
    breakdowns: VecDeque<Breakdown>,
    pub total_frames: u64,
}

/// How many frames the breakdown bars show.
const BARS: usize = 60;
/// The colors of trace, shade, generate, other and present in the bars.
const PHASE_COLORS: [Color32; 5] = [
    Color32::from_rgb(80, 140, 230),
    Color32::from_rgb(230, 150, 60),
    Color32::from_rgb(120, 200, 110),
    Color32::from_rgb(150, 150, 150),
    Color32::from_rgb(200, 90, 200),
];

/// How many Mrays/s samples the plot keeps.
pub const HISTORY_LEN: usize = 300;
/// The window over which FPS is measured.
const FPS_WINDOW: Duration = Duration::from_secs(1);
/// No frame for this long reads as 0 FPS (converged or idle).
const IDLE_AFTER: Duration = Duration::from_secs(5);

impl Perf {
    pub fn new(start: Instant) -> Perf {
        Perf {
            start,
            presented: VecDeque::new(),
            history: VecDeque::with_capacity(HISTORY_LEN),
            breakdowns: VecDeque::with_capacity(BARS),
            total_frames: 0,
        }
    }

    /// Records a presented frame.
    pub fn frame(&mut self, now: Instant, stats: &RenderStats) {
        self.total_frames += 1;
        self.presented.push_back(now);
        self.trim(now);
        if self.history.len() == HISTORY_LEN {
            self.history.pop_front();
        }
        self.history.push_back([now.duration_since(self.start).as_secs_f64(), stats.mrays_per_s()]);
        if self.breakdowns.len() == BARS {
            self.breakdowns.pop_front();
        }
        self.breakdowns.push_back(stats.breakdown());
    }

    /// Drops frames older than the FPS window, but keeps the last two so slow
    /// frames (longer than the window) still give a rate.
    fn trim(&mut self, now: Instant) {
        while self.presented.len() > 2 && self.presented.front().is_some_and(|&t| now.duration_since(t) > FPS_WINDOW) {
            self.presented.pop_front();
        }
    }

    /// Presented frames per second over the last second (or the last two
    /// frames, when they are slower than that); 0 once frames stop coming.
    pub fn fps(&mut self, now: Instant) -> f64 {
        self.trim(now);
        match (self.presented.front(), self.presented.back()) {
            (Some(_), Some(&last)) if now.duration_since(last) > IDLE_AFTER => 0.0,
            (Some(&first), Some(&last)) if self.presented.len() > 1 => {
                (self.presented.len() - 1) as f64 / last.duration_since(first).as_secs_f64().max(1e-6)
            }
            _ => 0.0,
        }
    }

    pub fn history(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        self.history.iter().copied()
    }
}

pub struct Overlay {
    pub visible: bool,
    notices: Vec<Notice>,
    next_notice: u64,
    pub perf: Perf,
    /// The camera options last copied, shown under Camera.
    pub copied: Option<String>,
    /// The report shown in the Error report section (see `report::ui`):
    /// the `--report` given to the viewer, or the last quick sweep's; and
    /// where it came from.
    pub report: Option<(raypack::bench::error::ErrorReport, String)>,
}

impl Overlay {
    pub fn new(visible: bool, now: Instant) -> Overlay {
        Overlay { visible, notices: Vec::new(), next_notice: 0, perf: Perf::new(now), copied: None, report: None }
    }

    /// Adds a notice (an identical one still shown is not repeated); returns its id.
    pub fn notify(&mut self, level: Level, text: impl Into<String>) -> u64 {
        let text = text.into();
        if let Some(n) = self.notices.iter().find(|n| n.level == level && n.text == text) {
            return n.id;
        }
        self.next_notice += 1;
        self.notices.push(Notice { id: self.next_notice, level, text });
        self.next_notice
    }

    pub fn dismiss(&mut self, id: u64) {
        self.notices.retain(|n| n.id != id);
    }

    pub fn dismiss_all(&mut self) {
        self.notices.clear();
    }

    /// Draws the overlay; returns what the user asked for.
    pub fn ui(
        &mut self,
        ui: &mut Ui,
        controls: &mut Controls,
        playback: &mut Playback,
        facts: &Facts<'_>,
    ) -> Vec<Command> {
        let mut commands = Vec::new();
        let now = Instant::now();
        self.notices_window(ui.ctx());
        if self.visible {
            self.menu_bar(ui, facts, &mut commands);
            let fps = self.perf.fps(now);
            // Below the menu bar, and never taller than the window (it scrolls instead).
            let room = ui.available_rect_before_wrap().shrink(4.0);
            egui::Window::new("raypack")
                .default_pos(room.min)
                .default_width(300.0)
                .max_height(room.height() - 32.0)
                .constrain_to(room)
                .vscroll(true)
                .show(ui.ctx(), |ui| {
                    egui::CollapsingHeader::new("Performance")
                        .default_open(true)
                        .show(ui, |ui| self.performance(ui, fps, facts));
                    egui::CollapsingHeader::new("Traversal").show(ui, |ui| traversal(ui, controls, facts));
                    egui::CollapsingHeader::new("Rendering").show(ui, |ui| rendering(ui, controls, facts));
                    egui::CollapsingHeader::new("Camera")
                        .show(ui, |ui| camera(ui, facts, self.copied.as_deref(), &mut commands));
                    egui::CollapsingHeader::new("Animation")
                        .default_open(!playback.clips.is_empty())
                        .show(ui, |ui| animation(ui, playback, facts));
                    egui::CollapsingHeader::new("Scene").show(ui, |ui| scene(ui, facts, &mut commands));
                    egui::CollapsingHeader::new("Keys").show(ui, |ui| keys(ui, facts.keys));
                });
            egui::Window::new("Error report")
                .default_pos([room.max.x - 380.0, room.min.y])
                .default_width(360.0)
                .default_open(self.report.is_some())
                .max_height(room.height() - 32.0)
                .constrain_to(room)
                .vscroll(true)
                .show(ui.ctx(), |ui| {
                    let key = facts.keys.label(Action::QuickSweep);
                    super::report::sweep_control(ui, facts.sweep, &key, &mut commands);
                    if let Some((r, source)) = &self.report {
                        ui.separator();
                        ui.weak(source);
                        super::report::ui(ui, r);
                    }
                });
        }
        commands
    }

    fn menu_bar(&mut self, ui: &mut Ui, facts: &Facts<'_>, commands: &mut Vec<Command>) {
        egui::Panel::top("raypack menu").show(ui, |ui| {
            egui::MenuBar::new().ui(ui, |ui| {
                ui.menu_button("File", |ui| {
                    let open = ui.button(format!("Open… ({})", facts.keys.label(Action::OpenFile)));
                    if open.on_hover_text("needs xdg-desktop-portal or zenity; dropping a file always works").clicked()
                    {
                        commands.push(Command::OpenFile);
                    }
                    if ui.button("Quit").clicked() {
                        commands.push(Command::Quit);
                    }
                });
                ui.menu_button("View", |ui| {
                    if ui.button("Frame scene").clicked() {
                        commands.push(Command::FrameScene);
                    }
                    if ui.button(format!("Copy camera as options ({})", facts.keys.label(Action::CopyCamera))).clicked()
                    {
                        commands.push(Command::CopyCamera);
                    }
                    if ui.button(format!("Hide overlay ({})", facts.keys.label(Action::ToggleOverlay))).clicked() {
                        self.visible = false;
                    }
                });
                if let Some(load) = facts.load {
                    ui.separator();
                    ui.spinner();
                    ui.label(format!(
                        "loading {}: {} ({:.1} s)",
                        super::loader::file_name(&load.path),
                        load.stage,
                        load.started.elapsed().as_secs_f64()
                    ));
                } else {
                    ui.separator();
                    ui.weak("drop a .gltf/.glb file on the window to load it");
                }
            });
        });
    }

    fn notices_window(&mut self, ctx: &egui::Context) {
        if self.notices.is_empty() {
            return;
        }
        let mut dismiss = None;
        let mut dismiss_all = false;
        egui::Window::new("Messages")
            .anchor(egui::Align2::CENTER_TOP, [0.0, 32.0])
            .collapsible(false)
            .resizable(false)
            .default_width(480.0)
            .show(ctx, |ui| {
                for n in &self.notices {
                    ui.horizontal(|ui| {
                        let (tag, color) = match n.level {
                            Level::Error => ("error", Color32::from_rgb(255, 110, 100)),
                            Level::Warning => ("warning", Color32::from_rgb(240, 200, 90)),
                        };
                        if ui.small_button("✖").on_hover_text("dismiss").clicked() {
                            dismiss = Some(n.id);
                        }
                        ui.colored_label(color, tag);
                        ui.label(&n.text);
                    });
                }
                if self.notices.len() > 1 && ui.button("Dismiss all").clicked() {
                    dismiss_all = true;
                }
            });
        if dismiss_all {
            self.dismiss_all();
        } else if let Some(id) = dismiss {
            self.dismiss(id);
        }
    }

    fn performance(&self, ui: &mut Ui, fps: f64, facts: &Facts<'_>) {
        let Some(s) = facts.stats else {
            ui.label("waiting for the first frame…");
            return;
        };
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        egui::Grid::new("perf").num_columns(2).striped(true).show(ui, |ui| {
            ui.label("FPS");
            ui.label(format!("{fps:.1}"));
            ui.end_row();
            ui.label("frame");
            ui.label(format!("{:.1} ms wall, {} threads", ms(s.wall), s.threads));
            ui.end_row();
            ui.label("Mrays/s");
            ui.label(RichText::new(format!("{:.2}", s.mrays_per_s())).strong());
            ui.end_row();
            for kind in RayKind::ALL {
                ui.label(format!("  {}", kind.name()));
                ui.label(format!(
                    "{} rays, {:.2} Mrays/s, {:.1} ms",
                    s.rays[kind.index()],
                    s.kind_mrays_per_s(kind),
                    ms(s.trace_time[kind.index()])
                ));
                ui.end_row();
            }
            ui.label("generate");
            ui.label(format!("{:.1} ms", ms(s.generate_time)));
            ui.end_row();
            ui.label("shade");
            ui.label(format!("{:.1} ms", ms(s.shade_time)));
            ui.end_row();
            ui.label("BVH work");
            if s.node_visits == 0 {
                // The kernels only count per-ray work when a heatmap needs it.
                ui.weak("counted in the node-visit and triangle-test views");
            } else {
                let rays = s.total_rays().max(1) as f64;
                ui.label(format!(
                    "{:.1} nodes, {:.1} triangles per ray",
                    s.node_visits as f64 / rays,
                    s.triangle_tests as f64 / rays
                ));
            }
            ui.end_row();
        });
        ui.weak("phase times are summed over threads");
        self.breakdown_bars(ui, facts);
        let points: egui_plot::PlotPoints<'_> = self.perf.history().collect();
        egui_plot::Plot::new("mrays plot")
            .height(70.0)
            .include_y(0.0)
            .allow_drag(false)
            .allow_zoom(false)
            .allow_scroll(false)
            .allow_boxed_zoom(false)
            .allow_double_click_reset(false)
            .show_x(false)
            .show(ui, |plot| plot.line(egui_plot::Line::new("Mrays/s", points)));
    }
}

impl Overlay {
    /// The last frames as stacked bars (wall-clock shares of trace, shade,
    /// generate, other, then the present pass), the latest on the right.
    fn breakdown_bars(&self, ui: &mut Ui, facts: &Facts<'_>) {
        let Some(last) = self.perf.breakdowns.back() else { return };
        ui.label(format!(
            "frame {:.1} ms = trace {:.1} + shade {:.1} + generate {:.1} + other {:.1}; present {:.1} ms",
            last.frame_ms, last.trace_ms, last.shade_ms, last.generate_ms, last.other_ms, facts.present_ms
        ));
        ui.label(format!(
            "scale {:.2} ({}×{}), input latency {}",
            facts.scale,
            facts.render_size[0],
            facts.render_size[1],
            facts.input_latency.map_or("–".into(), |d| format!("{:.0} ms", d.as_secs_f64() * 1e3))
        ));
        let (rect, _) = ui.allocate_exact_size(egui::vec2(ui.available_width().min(300.0), 60.0), egui::Sense::hover());
        let painter = ui.painter_at(rect);
        let parts = |b: &Breakdown| [b.trace_ms, b.shade_ms, b.generate_ms, b.other_ms, facts.present_ms];
        let top = self.perf.breakdowns.iter().map(|b| parts(b).iter().sum::<f64>()).fold(1.0, f64::max);
        let w = rect.width() / BARS as f32;
        let skip = BARS - self.perf.breakdowns.len();
        for (i, b) in self.perf.breakdowns.iter().enumerate() {
            let x = rect.left() + (skip + i) as f32 * w;
            let mut y = rect.bottom();
            for (ms, color) in parts(b).into_iter().zip(PHASE_COLORS) {
                let h = (ms / top) as f32 * rect.height();
                let bar = egui::Rect::from_min_max(egui::pos2(x, y - h), egui::pos2(x + w * 0.85, y));
                painter.rect_filled(bar, 0.0, color);
                y -= h;
            }
        }
        ui.horizontal_wrapped(|ui| {
            for (name, color) in ["trace", "shade", "generate", "other", "present"].into_iter().zip(PHASE_COLORS) {
                ui.colored_label(color, format!("■ {name}"));
            }
            ui.weak(format!("(top {top:.0} ms)"));
        });
    }
}

fn traversal(ui: &mut Ui, controls: &mut Controls, facts: &Facts<'_>) {
    let keys = [Action::CyclePrimaryMode, Action::CycleShadowMode, Action::CycleReflectionMode];
    egui::Grid::new("modes").num_columns(2).show(ui, |ui| {
        for (kind, action) in RayKind::ALL.into_iter().zip(keys) {
            ui.label(format!("{} ({})", kind.name(), facts.keys.label(action)));
            let mut mode = controls.render.modes.get(kind);
            egui::ComboBox::from_id_salt(("mode", kind.index())).selected_text(mode.name()).show_ui(ui, |ui| {
                for m in Mode::ALL {
                    ui.selectable_value(&mut mode, m, m.name());
                }
            });
            controls.render.modes.set(kind, mode);
            ui.end_row();
        }
    });
    let cores = std::thread::available_parallelism().map_or(4, |n| n.get());
    let mut threads = if controls.view.threads == 0 { facts.threads } else { controls.view.threads };
    if ui.add(egui::Slider::new(&mut threads, 1..=cores.max(facts.threads) * 2).text("threads")).changed() {
        controls.view.threads = threads;
    }
    ui.add(egui::Slider::new(&mut controls.render.tile_size, 4..=128).text("tile size"));
    ui.add(egui::Slider::new(&mut controls.render.packet_size, 4..=32).text("ranged packet side"));
    egui::ComboBox::from_label("ray order in a packet").selected_text(controls.render.ray_order.name()).show_ui(
        ui,
        |ui| {
            for o in RayOrder::ALL {
                ui.selectable_value(&mut controls.render.ray_order, o, o.name());
            }
        },
    );
}

fn rendering(ui: &mut Ui, controls: &mut Controls, facts: &Facts<'_>) {
    let r = &mut controls.render;
    let v = &mut controls.view;
    ui.horizontal(|ui| {
        ui.checkbox(&mut r.shadows, "shadows");
        ui.checkbox(&mut r.reflections, "reflections");
        ui.checkbox(&mut r.refractions, "refractions");
    });
    ui.add(egui::Slider::new(&mut r.max_depth, 0..=16).text("max depth"));
    // Exact mode: the first exact frame builds the scene's f64 reference
    // (in the render job; seconds on large scenes).
    let exact_label = if r.exact && !facts.world.exact_ready() { "exact (building f64 reference…)" } else { "exact" };
    ui.checkbox(&mut r.exact, exact_label).on_hover_text(
        "Every hit and shadow test equals the f64 reference's: the rays the f32 traversal doubts \
         (an edge, tmin or a tie within rounding) are traced again in f64.",
    );
    ui.add(egui::Slider::new(&mut v.resolution_scale, 0.1..=1.0).text("resolution scale"));
    ui.horizontal(|ui| {
        ui.checkbox(&mut v.auto_scale, "auto scale");
        ui.add_enabled(v.auto_scale, egui::Slider::new(&mut v.target_frame_ms, 5.0..=200.0).text("target ms"));
    });
    ui.label(format!(
        "traced {}×{} of {}×{} (scale {:.2})",
        facts.render_size[0], facts.render_size[1], facts.window_size[0], facts.window_size[1], facts.scale
    ));
    ui.horizontal(|ui| {
        ui.label("upscale");
        ui.radio_value(&mut v.upscale, Upscale::Linear, "linear");
        ui.radio_value(&mut v.upscale, Upscale::Nearest, "nearest");
    });
    ui.horizontal(|ui| {
        ui.checkbox(&mut v.accumulate, "AA accumulation");
        ui.add_enabled(v.accumulate, egui::Slider::new(&mut v.max_samples, 1..=1024).logarithmic(true).text("samples"));
    });
    ui.label(refinement_text(facts.refinement));
    ui.add(egui::Slider::new(&mut v.exposure, 0.05..=16.0).logarithmic(true).text("exposure"));
    ui.add(egui::Slider::new(&mut controls.lights.intensity_scale, 0.0..=8.0).text("light scale"));
    ui.checkbox(&mut controls.lights.headlight, "default headlight");
    egui::ComboBox::from_label(format!("debug view ({})", facts.keys.label(Action::CycleDebugView)))
        .selected_text(r.debug_view.name())
        .show_ui(ui, |ui| {
            for d in DebugView::ALL {
                ui.selectable_value(&mut r.debug_view, d, d.name());
            }
        });
}

fn camera(ui: &mut Ui, facts: &Facts<'_>, copied: Option<&str>, commands: &mut Vec<Command>) {
    ui.label(format!("speed {:.3} units/s (mouse wheel)", facts.camera_speed));
    if ui.button(format!("Frame scene ({})", facts.keys.label(Action::FrameScene))).clicked() {
        commands.push(Command::FrameScene);
    }
    if ui.button(format!("Copy as options ({})", facts.keys.label(Action::CopyCamera))).clicked() {
        commands.push(Command::CopyCamera);
    }
    if let Some(text) = copied {
        ui.weak(format!("copied: {text}"));
    }
    let cameras = &facts.world.scene.cameras;
    if cameras.is_empty() {
        ui.weak("the scene has no cameras");
    }
    for (i, c) in cameras.iter().enumerate() {
        let name = if c.name.is_empty() { format!("camera {i}") } else { c.name.clone() };
        if ui.button(name).clicked() {
            commands.push(Command::SelectCamera(i));
        }
    }
}

fn animation(ui: &mut Ui, p: &mut Playback, facts: &Facts<'_>) {
    if p.clips.is_empty() {
        ui.weak("the scene does not move");
        return;
    }
    let shown = format!("{} ({:.2} s)", p.clips[p.clip].0, p.clips[p.clip].1);
    egui::ComboBox::from_label("animation").selected_text(shown).show_ui(ui, |ui| {
        for (i, (name, d)) in p.clips.iter().enumerate() {
            ui.selectable_value(&mut p.clip, i, format!("{name} ({d:.2} s)"));
        }
    });
    ui.horizontal(|ui| {
        let label = if p.playing { "Pause" } else { "Play" };
        if ui.button(format!("{label} ({})", facts.keys.label(Action::TogglePlayback))).clicked() {
            p.playing ^= true;
        }
        ui.add(egui::Slider::new(&mut p.speed, SPEEDS).logarithmic(true).text("speed"));
    });
    let end = p.duration().max(1e-3);
    ui.add(egui::Slider::new(&mut p.time, 0.0..=end).text("time (s)").fixed_decimals(2));
    if let Some(u) = facts.update {
        ui.weak(format!("last update: {}", u.summary()));
    }
    let c = facts.accel.updates;
    ui.weak(format!(
        "since load: {} updates, TLAS {} rebuilds / {} refits, BLAS {} refits / {} rebuilds",
        c.updates, c.tlas_rebuilds, c.tlas_refits, c.blas_refits, c.blas_rebuilds
    ));
}

fn scene(ui: &mut Ui, facts: &Facts<'_>, commands: &mut Vec<Command>) {
    let s = &facts.world.scene;
    let a = facts.accel;
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    ui.label(RichText::new(&s.name).strong());
    if let Some(p) = facts.scene_path {
        ui.weak(p.display().to_string());
    }
    let (blas, tlas) = (facts.world.accel.settings.builder, facts.world.accel.settings.tlas_builder);
    egui::ComboBox::from_label("BLAS builder (rebuilds in the background)").selected_text(blas.name()).show_ui(
        ui,
        |ui| {
            for b in Builder::ALL {
                if ui.selectable_label(b == blas, b.name()).clicked() && b != blas {
                    commands.push(Command::Rebuild(b, tlas));
                }
            }
        },
    );
    egui::ComboBox::from_label("TLAS builder (rebuilds in the background)").selected_text(tlas.name()).show_ui(
        ui,
        |ui| {
            for t in TlasBuilder::ALL {
                if ui.selectable_label(t == tlas, t.name()).clicked() && t != tlas {
                    commands.push(Command::Rebuild(blas, t));
                }
            }
        },
    );
    egui::Grid::new("scene facts").num_columns(2).striped(true).show(ui, |ui| {
        let mut row = |k: &str, v: String| {
            ui.label(k);
            ui.label(v);
            ui.end_row();
        };
        row("triangles", format!("{} instanced, {} unique", s.instanced_triangle_count(), s.unique_triangle_count()));
        row("meshes", s.meshes.len().to_string());
        row("instances", s.instances.len().to_string());
        row("materials", format!("{} ({} textures)", s.materials.len(), s.textures.len()));
        row(
            "lights",
            format!("{} ({})", s.lights.len(), if s.lights_from_file { "from the file" } else { "defaults" }),
        );
        row("cameras", s.cameras.len().to_string());
        row(
            "BLAS",
            format!(
                "{}: {} trees, {} nodes, {} leaves, depth {}, SAH {:.2}, references x{:.3}",
                blas,
                a.blas_count,
                a.blas_nodes,
                a.blas_leaves,
                a.blas_max_depth,
                a.blas_sah_cost,
                a.blas_references as f64 / a.blas_triangles.max(1) as f64
            ),
        );
        row(
            "TLAS",
            format!(
                "{} instances, {} nodes, depth {}{}",
                a.instances_in_tlas,
                a.tlas.nodes,
                a.tlas.depth,
                if a.skips_tlas { " (skipped)" } else { "" }
            ),
        );
        row("build", format!("{:.1} ms ({:.1} MiB)", ms(facts.world.build_time), a.memory_bytes as f64 / 1048576.0));
    });
    ui.label("render plan:");
    for reason in &facts.plan.reasons {
        ui.label(format!("• {reason}"));
    }
}

fn keys(ui: &mut Ui, keys: &KeyBindings) {
    egui::Grid::new("keys").num_columns(2).striped(true).show(ui, |ui| {
        for (action, bound) in keys.iter() {
            ui.label(format!("{action:?}"));
            ui.label(bound.iter().map(|k| k.to_string()).collect::<Vec<_>>().join(", "));
            ui.end_row();
        }
        ui.label("look");
        ui.label("hold the right mouse button");
        ui.end_row();
    });
}

/// The overlay's line about progressive anti-aliasing.
pub fn refinement_text(r: Refinement) -> String {
    match r {
        Refinement::Moving => "AA: view changing, 1 sample per frame".into(),
        Refinement::Accumulating { samples, max } => format!("AA: accumulating {samples}/{max} samples"),
        Refinement::Converged { samples } => format!("AA: converged at {samples} samples, idle"),
        Refinement::Idle => "AA off: view still, idle".into(),
        Refinement::Failed => "render failed: idle until something changes".into(),
    }
}

/// The next entry of `all` after `current` (wrapping), for the cycling shortcuts.
pub fn cycle<T: Copy + PartialEq>(all: &[T], current: T) -> T {
    match all.iter().position(|&x| x == current) {
        Some(i) => all[(i + 1) % all.len()],
        None => all.first().copied().unwrap_or(current),
    }
}

/// Human-readable descriptions of what changed, for the log ("primary mode -> single").
pub fn describe_changes(old: &Controls, new: &Controls) -> Vec<String> {
    let mut out = Vec::new();
    for kind in RayKind::ALL {
        let (a, b) = (old.render.modes.get(kind), new.render.modes.get(kind));
        if a != b {
            out.push(format!("{} mode -> {}", kind.name(), b.name()));
        }
    }
    let (r0, r1) = (&old.render, &new.render);
    let (v0, v1) = (&old.view, &new.view);
    let mut flag = |name: &str, a: String, b: String| {
        if a != b {
            out.push(format!("{name} -> {b}"));
        }
    };
    flag("debug view", r0.debug_view.name().into(), r1.debug_view.name().into());
    flag("shadows", r0.shadows.to_string(), r1.shadows.to_string());
    flag("reflections", r0.reflections.to_string(), r1.reflections.to_string());
    flag("refractions", r0.refractions.to_string(), r1.refractions.to_string());
    flag("max depth", r0.max_depth.to_string(), r1.max_depth.to_string());
    flag("tile size", r0.tile_size.to_string(), r1.tile_size.to_string());
    flag("packet size", r0.packet_size.to_string(), r1.packet_size.to_string());
    flag("ray order", r0.ray_order.name().into(), r1.ray_order.name().into());
    flag("threads", v0.threads.to_string(), v1.threads.to_string());
    flag("AA accumulation", v0.accumulate.to_string(), v1.accumulate.to_string());
    flag("auto scale", v0.auto_scale.to_string(), v1.auto_scale.to_string());
    flag("upscale", format!("{:?}", v0.upscale).to_lowercase(), format!("{:?}", v1.upscale).to_lowercase());
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use raypack::config::Config;

    fn controls() -> Controls {
        let c = Config::embedded();
        Controls { render: c.render, view: c.view, lights: c.lights }
    }

    #[test]
    fn notices_stay_until_dismissed_and_do_not_repeat() {
        let mut o = Overlay::new(true, Instant::now());
        let a = o.notify(Level::Error, "bad.glb is empty (0 bytes)");
        let b = o.notify(Level::Warning, "3 primitives skipped");
        assert_eq!(o.notify(Level::Error, "bad.glb is empty (0 bytes)"), a);
        assert_eq!(o.notices.len(), 2);
        o.dismiss(a);
        assert_eq!(o.notices.iter().map(|n| n.id).collect::<Vec<_>>(), vec![b]);
        // After dismissal the same message can come back.
        let c = o.notify(Level::Error, "bad.glb is empty (0 bytes)");
        assert_ne!(c, a);
        o.dismiss_all();
        assert!(o.notices.is_empty());
    }

    #[test]
    fn fps_counts_frames_in_the_last_second() {
        let t0 = Instant::now();
        let mut p = Perf::new(t0);
        let stats = RenderStats::default();
        for i in 0..=20 {
            p.frame(t0 + Duration::from_millis(50 * i), &stats);
        }
        let fps = p.fps(t0 + Duration::from_millis(1000));
        assert!((fps - 20.0).abs() < 0.5, "{fps}");
        // Old frames fall out of the window; no frames at all reads as 0.
        assert_eq!(p.fps(t0 + Duration::from_secs(10)), 0.0);
        assert_eq!(p.total_frames, 21);
        // Frames slower than the window still give their rate.
        let mut slow = Perf::new(t0);
        assert_eq!(slow.fps(t0), 0.0);
        for i in 0..4 {
            slow.frame(t0 + Duration::from_millis(2000 * i), &stats);
        }
        assert!((slow.fps(t0 + Duration::from_millis(6500)) - 0.5).abs() < 1e-9);
    }

    #[test]
    fn history_is_bounded() {
        let t0 = Instant::now();
        let mut p = Perf::new(t0);
        for i in 0..(HISTORY_LEN as u64 + 50) {
            p.frame(t0 + Duration::from_millis(i), &RenderStats::default());
        }
        assert_eq!(p.history().count(), HISTORY_LEN);
        assert!(p.history().next().unwrap()[0] > 0.049);
    }

    #[test]
    fn cycling_wraps_over_every_entry() {
        assert_eq!(cycle(&Mode::ALL, *Mode::ALL.last().unwrap()), Mode::ALL[0]);
        let mut v = DebugView::Shaded;
        let mut seen = vec![v];
        for _ in 1..DebugView::ALL.len() {
            v = cycle(&DebugView::ALL, v);
            seen.push(v);
        }
        assert_eq!(seen, DebugView::ALL.to_vec());
        assert_eq!(cycle(&DebugView::ALL, v), DebugView::Shaded);
        assert_eq!(cycle::<u8>(&[], 3), 3);
    }

    #[test]
    fn changes_are_described_for_the_log() {
        let old = controls();
        let mut new = old.clone();
        assert!(describe_changes(&old, &new).is_empty());
        let other = Mode::ALL.into_iter().find(|&m| m != old.render.modes.get(RayKind::Shadow)).unwrap();
        new.render.modes.set(RayKind::Shadow, other);
        new.render.debug_view = DebugView::Normals;
        new.view.accumulate = !old.view.accumulate;
        let d = describe_changes(&old, &new);
        assert!(d.contains(&format!("shadow mode -> {}", other.name())), "{d:?}");
        assert!(d.contains(&"debug view -> normals".to_string()), "{d:?}");
        assert!(d.contains(&format!("AA accumulation -> {}", new.view.accumulate)), "{d:?}");
        // Exposure changes only the present pass and are not logged.
        let mut e = old.clone();
        e.view.exposure = 3.0;
        assert!(describe_changes(&old, &e).is_empty());
    }

    #[test]
    fn refinement_is_spelled_out() {
        assert_eq!(refinement_text(Refinement::Accumulating { samples: 3, max: 64 }), "AA: accumulating 3/64 samples");
        assert!(refinement_text(Refinement::Converged { samples: 64 }).contains("idle"));
    }
}
