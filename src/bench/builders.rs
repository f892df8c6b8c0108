//! raypack itself, with its BLASes built by another builder, as the
//! [`Rival`]: the same rays and batches, passes interleaved with the main
//! world's, so two builders compare as ratios of one run (a loaded machine
//! slows both alike) with the agreement tables checking they hit the same.

use std::time::{Duration, Instant};

use super::Rival;
use crate::accel::traverse::{trace_closest_hinted, trace_occluded_hinted, TraceHint};
use crate::accel::{Accel, BuildSettings, Hit, Ray};
use crate::render::{Mode, World};

/// The world's scene traced through BVHs built with other settings.
pub struct OtherBuilder {
    accel: Accel,
    name: String,
}

/// The modes the rival offers: all but `auto` (which needs the ray kind).
const MODES: [Mode; 4] = [Mode::Single, Mode::Packet4, Mode::Ranged, Mode::Partition];

impl OtherBuilder {
    pub fn new(world: &World, settings: &BuildSettings) -> OtherBuilder {
        let name = format!("raypack {} (TLAS {})", settings.builder, settings.tlas_builder);
        OtherBuilder { accel: Accel::build(&world.scene, settings), name }
    }

    fn hint(tile_width: u32) -> TraceHint {
        TraceHint { tile_width, ..TraceHint::default() }
    }
}

impl Rival for OtherBuilder {
    fn name(&self) -> &str {
        &self.name
    }

    fn modes(&self) -> Vec<String> {
        MODES.iter().map(|m| m.name().to_string()).collect()
    }

    fn closest(&self, mode: usize, rays: &[Ray], tile_width: u32, hits: &mut [Hit]) {
        trace_closest_hinted(&self.accel, MODES[mode], &Self::hint(tile_width), rays, hits, None);
    }

    fn occluded(&self, mode: usize, rays: &[Ray], tile_width: u32, occluded: &mut [bool]) {
        trace_occluded_hinted(&self.accel, MODES[mode], &Self::hint(tile_width), rays, occluded, None);
    }

    fn time_builds(&self, world: &World, threads: usize) -> Vec<(String, Duration)> {
        let Ok(pool) = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build() else { return vec![] };
        let start = Instant::now();
        let accel = pool.install(|| Accel::build(&world.scene, &self.accel.settings));
        let total = start.elapsed();
        let builder = self.accel.settings.builder;
        vec![
            (format!("{} BLAS ({builder})", self.name), accel.blas_build_time),
            (format!("{} BLAS+TLAS ({builder})", self.name), total),
        ]
    }

    fn describe(&self) -> Vec<(String, String)> {
        let a = self.accel.stats();
        vec![(
            "rival".into(),
            format!(
                "{}: BLAS SAH cost {:.2}, {} nodes, {} references to {} triangles",
                self.name, a.blas_sah_cost, a.blas_nodes, a.blas_references, a.blas_triangles
            ),
        )]
    }
}
