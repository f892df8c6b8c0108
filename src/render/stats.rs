//! Per-frame counters: rays per kind, time per phase, Mrays/s.

use std::time::Duration;

use super::settings::RayKind;

/// What one frame cost. Phase times are summed over worker threads
/// (thread time); `wall` is the elapsed time of the whole frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RenderStats {
    /// Rays traced per [`RayKind`] (index with `RayKind::index`).
    pub rays: [u64; 3],
    /// Trace time per ray kind, summed over threads.
    pub trace_time: [Duration; 3],
    /// Primary ray generation, summed over threads.
    pub generate_time: Duration,
    /// Shading (including spawning secondary rays), summed over threads.
    pub shade_time: Duration,
    /// BVH nodes visited (TLAS and BLAS) over all rays; counted only in the
    /// heatmap debug views (0 otherwise).
    pub node_visits: u64,
    /// Ray/triangle tests over all rays.
    pub triangle_tests: u64,
    pub wall: Duration,
    pub threads: usize,
    /// The frame was given up before every tile was traced (`render_cancellable`).
    pub cancelled: bool,
}

impl RenderStats {
    pub fn total_rays(&self) -> u64 {
        self.rays.iter().sum()
    }

    /// Rays of all kinds per wall-clock second, in millions.
    pub fn mrays_per_s(&self) -> f64 {
        mrays(self.total_rays(), self.wall)
    }

    /// Rays of one kind per second of that kind's trace time, in millions,
    /// scaled by the thread count so it compares with `mrays_per_s`.
    pub fn kind_mrays_per_s(&self, kind: RayKind) -> f64 {
        let t = self.trace_time[kind.index()].as_secs_f64() / self.threads.max(1) as f64;
        if t <= 0.0 {
            return 0.0;
        }
        self.rays[kind.index()] as f64 / t * 1e-6
    }

    pub fn add(&mut self, o: &RenderStats) {
        for k in 0..3 {
            self.rays[k] += o.rays[k];
            self.trace_time[k] += o.trace_time[k];
        }
        self.generate_time += o.generate_time;
        self.shade_time += o.shade_time;
        self.node_visits += o.node_visits;
        self.triangle_tests += o.triangle_tests;
        self.cancelled |= o.cancelled;
    }

    /// The frame split into wall-clock shares: each phase's per-thread sum
    /// divided by the thread count, the rest (tile bookkeeping, accumulation,
    /// idle threads at the end of the frame) as `other`, so they add up to
    /// the frame.
    pub fn breakdown(&self) -> Breakdown {
        let n = self.threads.max(1) as f64;
        let share = |d: Duration| d.as_secs_f64() * 1e3 / n;
        let frame_ms = self.wall.as_secs_f64() * 1e3;
        let trace_ms = self.trace_time.iter().copied().map(share).sum::<f64>();
        let (shade_ms, generate_ms) = (share(self.shade_time), share(self.generate_time));
        let other_ms = (frame_ms - trace_ms - shade_ms - generate_ms).max(0.0);
        Breakdown { frame_ms, trace_ms, shade_ms, generate_ms, other_ms }
    }

    /// One line for the CLI and the log.
    pub fn summary(&self) -> String {
        let kinds: Vec<String> = RayKind::ALL
            .iter()
            .map(|&k| format!("{} {} ({:.2} Mrays/s)", k.name(), self.rays[k.index()], self.kind_mrays_per_s(k)))
            .collect();
        let b = self.breakdown();
        let mut s = format!(
            "render {:.1} ms (trace {:.1}, shade {:.1}, generate {:.1}, other {:.1}), {} threads, rays: {}; total {:.2} Mrays/s",
            b.frame_ms,
            b.trace_ms,
            b.shade_ms,
            b.generate_ms,
            b.other_ms,
            self.threads,
            kinds.join(", "),
            self.mrays_per_s()
        );
        if self.node_visits > 0 {
            let n = self.total_rays().max(1) as f64;
            s += &format!(
                "; per ray: {:.1} nodes, {:.1} triangles",
                self.node_visits as f64 / n,
                self.triangle_tests as f64 / n
            );
        }
        s
    }
}

/// A frame's phases in wall-clock milliseconds (see [`RenderStats::breakdown`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Breakdown {
    /// The render of the frame (no load or build).
    pub frame_ms: f64,
    /// All traversal, alpha tests included.
    pub trace_ms: f64,
    /// Surface evaluation, texturing, lighting, spawning rays.
    pub shade_ms: f64,
    /// Camera-ray generation.
    pub generate_ms: f64,
    /// The rest of the frame.
    pub other_ms: f64,
}

impl Breakdown {
    /// Everything that is not traversal, as a fraction of the frame.
    pub fn non_trace_fraction(&self) -> f64 {
        if self.frame_ms > 0.0 {
            1.0 - self.trace_ms / self.frame_ms
        } else {
            0.0
        }
    }
}

/// Millions of rays per second.
pub fn mrays(rays: u64, time: Duration) -> f64 {
    let s = time.as_secs_f64();
    if s <= 0.0 {
        0.0
    } else {
        rays as f64 / s * 1e-6
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn breakdown_shares_add_up_to_the_frame() {
        let ms = Duration::from_millis;
        let s = RenderStats {
            trace_time: [ms(300), ms(200), ms(100)],
            shade_time: ms(160),
            generate_time: ms(40),
            wall: ms(500),
            threads: 2,
            ..Default::default()
        };
        let b = s.breakdown();
        assert!((b.trace_ms - 300.0).abs() < 1e-9);
        assert!((b.shade_ms - 80.0).abs() < 1e-9 && (b.generate_ms - 20.0).abs() < 1e-9);
        assert!((b.trace_ms + b.shade_ms + b.generate_ms + b.other_ms - b.frame_ms).abs() < 1e-9);
        assert!((b.non_trace_fraction() - 0.4).abs() < 1e-9);
    }
}
