//! The Markdown summary of an error report: every configuration, the
//! Pareto front, the equal-time and the equal-error tables.

use super::{ConfigResult, ErrorReport, ERROR_BUDGET};

fn psnr(r: &ConfigResult) -> String {
    r.psnr.map_or("identical".into(), |p| format!("{p:.1}"))
}

/// The worst hit/miss disagreement over the kinds, as a percentage.
fn worst_disagreement(r: &ConfigResult) -> f64 {
    r.geometry.iter().map(|g| g.hit_miss_disagreement).fold(0.0, f64::max) * 100.0
}

pub fn markdown(r: &ErrorReport) -> String {
    let mut s = format!(
        "# Run time against error: {} camera {}\n\n{}x{}, {} threads, {}. Reference: exact f64 geometry, {} \
         stratified samples per pixel, depth {}, {:.0} s. FLIP (nv-flip, 67 ppd) and PSNR of the tonemapped \
         images at exposure 1; times are medians of interleaved passes of whole frames (all samples).\n\n",
        r.scene,
        r.camera,
        r.width,
        r.height,
        r.threads,
        r.cpu,
        r.reference_samples,
        r.reference_depth,
        r.reference_ms / 1e3
    );
    s += "## Equal time: lowest error within a frame budget\n\n| budget | configuration | frame ms | mean FLIP | PSNR |\n|---:|---|---:|---:|---:|\n";
    for e in &r.equal_time {
        match e.winner.as_ref().and_then(|w| r.configs.iter().find(|c| &c.name == w)) {
            Some(c) => {
                s += &format!(
                    "| {:.0} ms | {} | {:.1} | {:.4} | {} |\n",
                    e.budget_ms,
                    c.name,
                    c.frame_ms,
                    c.flip_mean,
                    psnr(c)
                )
            }
            None => s += &format!("| {:.0} ms | none fits | | | |\n", e.budget_ms),
        }
    }
    s += &format!(
        "\n## Equal error: fastest with mean FLIP <= {ERROR_BUDGET} and no geometric failure\n\n\
         | configuration | frame ms | mean FLIP | PSNR |\n|---|---:|---:|---:|\n"
    );
    match r.equal_error.as_ref().and_then(|w| r.configs.iter().find(|c| &c.name == w)) {
        Some(c) => s += &format!("| {} | {:.1} | {:.4} | {} |\n", c.name, c.frame_ms, c.flip_mean, psnr(c)),
        None => s += "| none reaches it | | | |\n",
    }
    s += &format!("\n## Pareto front (fastest first)\n\n{}\n\n", r.front.join(" → "));
    s += "## Every configuration (fastest first)\n\n\
          | configuration | knob | frame ms | trace ms | mean FLIP | p95 | p99 | PSNR | = default image | hit/miss disagreement (worst kind) | geometric failures | front |\n\
          |---|---|---:|---:|---:|---:|---:|---:|:-:|---:|---:|:-:|\n";
    let mut order: Vec<&ConfigResult> = r.configs.iter().collect();
    order.sort_by(|a, b| a.frame_ms.total_cmp(&b.frame_ms));
    for c in order {
        s += &format!(
            "| {} | {} | {:.1} | {:.1} | {:.4} | {:.4} | {:.4} | {} | {} | {:.3}% | {} | {} |\n",
            c.name,
            c.knob,
            c.frame_ms,
            c.trace_ms,
            c.flip_mean,
            c.flip_p95,
            c.flip_p99,
            psnr(c),
            if c.same_image_as_default { "yes" } else { "" },
            worst_disagreement(c),
            c.geometric_failures,
            if c.pareto { "●" } else { "" }
        );
    }
    s += "\n## The benchmark's ray sets against the f64 reference (single, and single exact)\n\n\
          | kind | rays (every n-th) | hit/miss disagreement | primitive mismatch | dt/t p50 | p99 | max | doubtful | failures |\n\
          |---|---:|---:|---:|---:|---:|---:|---:|---:|\n";
    let exact = r.bench_rays_exact.iter().map(|g| (g, " exact"));
    for (g, label) in r.bench_rays.iter().map(|g| (g, "")).chain(exact) {
        s += &format!(
            "| {}{label} | {} (1/{}) | {:.3}% | {:.3}% | {:.1e} | {:.1e} | {:.1e} | {} | {} |\n",
            g.kind,
            g.rays,
            g.stride,
            g.hit_miss_disagreement * 100.0,
            g.primitive_mismatch * 100.0,
            g.dt_rel_p50,
            g.dt_rel_p99,
            g.dt_rel_max,
            g.doubtful,
            g.failures
        );
    }
    s
}
