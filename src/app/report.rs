//! The overlay's "Error report" section: a `raypack bench --error` report
//! (given with `raypack view --report DIR`, or the last quick sweep of the
//! view, `sweep`): its winners, the Pareto plot (log10 frame time against
//! log10 mean FLIP) and every configuration; and the quick sweep's control.

use egui::Ui;
use egui_plot::{Line, Plot, PlotPoints, Points};

use raypack::bench::error::{ErrorOptions, ErrorReport};

use super::overlay::Command;
use super::sweep::SweepStatus;

/// The quick sweep's button, or its progress and a cancel button while it runs.
/// `key`: the label of the key that starts a sweep.
pub fn sweep_control(ui: &mut Ui, running: Option<&SweepStatus>, key: &str, commands: &mut Vec<Command>) {
    match running {
        None => {
            let q = ErrorOptions::quick(Default::default());
            let hint = format!(
                "bench --error of this camera, scene and these settings at {}x{}, {} reference samples per pixel, \
                 {} timed pass, in the background (the report replaces the one shown)",
                q.width, q.height, q.reference_samples, q.passes
            );
            if ui.button(format!("Quick sweep of this view ({key})")).on_hover_text(hint).clicked() {
                commands.push(Command::QuickSweep);
            }
        }
        Some(s) => {
            ui.horizontal(|ui| {
                ui.spinner();
                let what = if s.cancelling { "cancelling" } else { &s.stage };
                ui.label(format!("{what} {}/{} ({:.0} s)", s.done, s.total, s.started.elapsed().as_secs_f64()));
            });
            ui.add(egui::ProgressBar::new(s.done as f32 / s.total.max(1) as f32));
            if !s.cancelling && ui.button("Cancel sweep").clicked() {
                commands.push(Command::CancelSweep);
            }
        }
    }
}

pub fn ui(ui: &mut Ui, r: &ErrorReport) {
    ui.label(format!(
        "{} camera {}, {}x{}, reference {} spp, {} threads",
        r.scene, r.camera, r.width, r.height, r.reference_samples, r.threads
    ));
    for e in &r.equal_time {
        ui.label(format!("within {:.0} ms: {}", e.budget_ms, e.winner.as_deref().unwrap_or("none fits")));
    }
    ui.label(format!(
        "FLIP <= {}: {}",
        raypack::bench::error::ERROR_BUDGET,
        r.equal_error.as_deref().unwrap_or("none reaches it")
    ));
    let log = |ms: f64, flip: f64| [ms.max(1e-3).log10(), flip.max(1e-5).log10()];
    let all: PlotPoints<'_> = r.configs.iter().map(|c| log(c.frame_ms, c.flip_mean)).collect();
    let mut front: Vec<[f64; 2]> =
        r.configs.iter().filter(|c| c.pareto).map(|c| log(c.frame_ms, c.flip_mean)).collect();
    front.sort_by(|a, b| a[0].total_cmp(&b[0]));
    Plot::new("pareto plot")
        .height(160.0)
        .x_axis_label("log10 frame ms")
        .y_axis_label("log10 mean FLIP")
        .allow_scroll(false)
        .show(ui, |plot| {
            plot.points(Points::new("configurations", all).radius(2.5));
            plot.line(Line::new("Pareto front", PlotPoints::from(front)));
        });
    egui::Grid::new("error configs").striped(true).show(ui, |ui| {
        ui.strong("configuration");
        ui.strong("ms");
        ui.strong("FLIP");
        ui.strong("front");
        ui.end_row();
        let mut order: Vec<_> = r.configs.iter().collect();
        order.sort_by(|a, b| a.frame_ms.total_cmp(&b.frame_ms));
        for c in order {
            ui.label(&c.name);
            ui.label(format!("{:.1}", c.frame_ms));
            ui.label(format!("{:.4}", c.flip_mean));
            ui.label(if c.pareto { "yes" } else { "" });
            ui.end_row();
        }
    });
}
