//! The Pareto plot: frame time against mean FLIP, log-log, one point per
//! configuration, the front drawn as a staircase with its points labelled
//! (`plotters`, as SVG and as PNG through an RGB buffer so that no second
//! image encoder is built; text in egui's embedded Ubuntu Light).

use std::path::Path;
use std::sync::Once;

use anyhow::{anyhow, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::ErrorReport;

const SIZE: (u32, u32) = (1000, 700);
/// Errors below this are drawn at it (a log axis has no 0).
const MIN_ERROR: f64 = 1e-5;

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Fails only for a font ab_glyph cannot parse; the embedded one parses.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT);
    });
}

/// Writes the plot as SVG to `svg` and as PNG to `png`.
pub fn pareto(report: &ErrorReport, svg: &Path, png: &Path) -> Result<()> {
    register_font();
    {
        let root = SVGBackend::new(svg, SIZE).into_drawing_area();
        draw(report, &root).map_err(|e| anyhow!("cannot draw {}: {e}", svg.display()))?;
        root.present().map_err(|e| anyhow!("cannot write {}: {e}", svg.display()))?;
    }
    let mut rgb = vec![0u8; (SIZE.0 * SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, SIZE).into_drawing_area();
        draw(report, &root).map_err(|e| anyhow!("cannot draw {}: {e}", png.display()))?;
        root.present().map_err(|e| anyhow!("cannot draw {}: {e}", png.display()))?;
    }
    image::save_buffer(png, &rgb, SIZE.0, SIZE.1, image::ColorType::Rgb8)
        .with_context(|| format!("cannot write {}", png.display()))
}

fn draw<DB: DrawingBackend>(report: &ErrorReport, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let pts: Vec<(f64, f64, &str, bool)> = report
        .configs
        .iter()
        .map(|c| (c.frame_ms.max(1e-3), c.flip_mean.max(MIN_ERROR), c.name.as_str(), c.pareto))
        .collect();
    let range = |v: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) = v.fold((f64::INFINITY, 0.0f64), |(l, h), x| (l.min(x), h.max(x)));
        if lo.is_finite() {
            (lo / 1.5, hi * 1.5)
        } else {
            (0.1, 10.0)
        }
    };
    let (t0, t1) = range(&mut pts.iter().map(|p| p.0));
    let (e0, e1) = range(&mut pts.iter().map(|p| p.1));
    let caption = format!(
        "{} camera {}, {}x{}: frame time against mean FLIP ({} threads)",
        report.scene, report.camera, report.width, report.height, report.threads
    );
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 22))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d((t0..t1).log_scale(), (e0..e1).log_scale())
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("frame time (ms, median)")
        .y_desc("mean FLIP against the reference")
        .label_style(("sans-serif", 15))
        .x_labels(8)
        .y_labels(8)
        .max_light_lines(1)
        .x_label_formatter(&|v| format!("{v:.3}").trim_end_matches('0').trim_end_matches('.').to_string())
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()
        .map_err(e)?;
    let mut front: Vec<(f64, f64)> = pts.iter().filter(|p| p.3).map(|p| (p.0, p.1)).collect();
    front.sort_by(|a, b| a.0.total_cmp(&b.0));
    // The front as a staircase: each point's error holds until the next.
    let mut stairs = Vec::new();
    for (i, &(t, err)) in front.iter().enumerate() {
        stairs.push((t, err));
        if let Some(&(next, _)) = front.get(i + 1) {
            stairs.push((next, err));
        }
    }
    chart.draw_series(LineSeries::new(stairs, RED.stroke_width(2))).map_err(e)?;
    chart
        .draw_series(pts.iter().filter(|p| !p.3).map(|p| Circle::new((p.0, p.1), 4, BLUE.mix(0.6).filled())))
        .map_err(e)?;
    chart
        .draw_series(pts.iter().filter(|p| p.3).enumerate().map(|(i, p)| {
            // Alternate above and below so neighbours' labels do not overlap.
            let dy = if i % 2 == 0 { -18 } else { 6 };
            EmptyElement::at((p.0, p.1))
                + Circle::new((0, 0), 5, RED.filled())
                + Text::new(p.2.to_string(), (7, dy), ("sans-serif", 14))
        }))
        .map_err(e)?;
    Ok(())
}
