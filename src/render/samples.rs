//! Anti-aliasing by supersampling: a frame is the mean of `n` frames whose
//! primary rays are offset inside the pixel by stratified jitters: sample
//! `i` at x stratum `i` and at the y stratum of rank `i` by base-2 radical
//! inverse (the Hammersley set made a Latin square, so that both axes are
//! stratified for any `n`, not only powers of two; Pharr, Jakob, Humphreys,
//! PBR 4th ed., 8.6).

use glam::Vec3;

use super::tiles::{render_with, RayQueries};
use super::{Frame, RenderSettings, RenderStats, World};
use crate::scene::Camera;

/// The sub-pixel offsets (in [-0.5, 0.5) pixels) of `n` samples; one
/// sample is the pixel centre.
pub fn jitters(n: u32) -> Vec<[f32; 2]> {
    if n <= 1 {
        return vec![[0.0, 0.0]];
    }
    let mut by_inverse: Vec<u32> = (0..n).collect();
    by_inverse.sort_by_key(|i| i.reverse_bits());
    let mut rank = vec![0u32; n as usize];
    for (r, &i) in by_inverse.iter().enumerate() {
        rank[i as usize] = r as u32;
    }
    let cell = |k: u32| (k as f32 + 0.5) / n as f32 - 0.5;
    (0..n).map(|i| [cell(i), cell(rank[i as usize])]).collect()
}

/// Renders `samples` jittered frames with `queries` and averages them in
/// linear light; the stats add up every pass (`wall` too: the time of the
/// whole supersampled frame). `progress` sees each finished pass.
pub fn render_samples(
    world: &World,
    camera: &Camera,
    settings: &RenderSettings,
    samples: u32,
    queries: &dyn RayQueries,
    mut progress: impl FnMut(u32),
) -> (Frame, RenderStats) {
    let mut sum = vec![Vec3::ZERO; settings.width as usize * settings.height as usize];
    let mut total = RenderStats::default();
    let mut frame = Frame::new(settings.width, settings.height);
    let offsets = jitters(samples);
    for (i, &jitter) in offsets.iter().enumerate() {
        let s = RenderSettings { jitter, ..settings.clone() };
        let stats = render_with(world, camera, &s, &mut frame, queries);
        for (a, p) in sum.iter_mut().zip(&frame.pixels) {
            *a += *p;
        }
        total.add(&stats);
        total.wall += stats.wall;
        total.threads = stats.threads;
        progress(i as u32 + 1);
    }
    let scale = 1.0 / offsets.len() as f32;
    frame.pixels = sum.into_iter().map(|p| p * scale).collect();
    (frame, total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jitters_are_stratified_in_both_axes() {
        for n in [2u32, 4, 7, 16, 64] {
            let j = jitters(n);
            assert_eq!(j.len(), n as usize);
            for axis in 0..2 {
                let mut cells: Vec<usize> = j.iter().map(|p| ((p[axis] + 0.5) * n as f32) as usize).collect();
                cells.sort_unstable();
                // One sample per 1/n stratum on each axis.
                assert_eq!(cells, (0..n as usize).collect::<Vec<_>>(), "n {n} axis {axis}: {j:?}");
            }
        }
        assert_eq!(jitters(1), vec![[0.0, 0.0]]);
    }
}
