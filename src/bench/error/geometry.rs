//! Geometric error of the traversal against the f64 reference, per ray
//! kind: how often hit/miss, the hit triangle or occlusion differ from the
//! exact answer for the same f32 rays, and how far t is off.
//!
//! A disagreement is a *failure* only when the reference's error bounds do
//! not allow it (`Judged::allows`, `Reference::occluded_judged`): an f32
//! test may rightly differ on a ray within its rounding of an edge, of
//! tmin, or of a tie. Failures are the exact mode's target (zero).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::accel::traverse::TraceHint;
use crate::accel::{Hit, Ray};
use crate::reference::Reference;
use crate::render::{with_queries, Mode, RenderSettings, World};

use super::super::Kind;

/// The measures of one ray kind.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GeometryError {
    pub kind: String,
    /// Rays compared (every `stride`-th ray of the set).
    pub rays: usize,
    pub stride: usize,
    /// Share of rays whose hit/miss (occlusion for shadow rays) differs
    /// from the exact answer.
    pub hit_miss_disagreement: f64,
    /// Share of rays hit by both whose triangle differs.
    pub primitive_mismatch: f64,
    /// |t - t64| / t64 over rays hit by both: median, 99th percentile, max.
    pub dt_rel_p50: f64,
    pub dt_rel_p99: f64,
    pub dt_rel_max: f64,
    /// Disagreements the f32 error bounds do not explain.
    pub failures: usize,
    /// Rays whose exact answer an f32 test could rightly miss (doubtful).
    pub doubtful: usize,
}

/// The traversal's answers for `rays` with `mode` (closest hits, or
/// occlusion for shadow rays; exact mode's when `exact`), in chunks on the
/// current pool.
pub fn trace(world: &World, mode: Mode, exact: bool, kind: Kind, rays: &[Ray]) -> (Vec<Hit>, Vec<bool>) {
    const CHUNK: usize = 256;
    let hint = TraceHint { kind: Some(kind.ray_kind()), ..TraceHint::default() };
    let settings = RenderSettings { exact, ..RenderSettings::default() };
    with_queries(world, &settings, |q| {
        if kind.occlusion() {
            let mut occ = vec![false; rays.len()];
            occ.par_chunks_mut(CHUNK).zip(rays.par_chunks(CHUNK)).for_each(|(o, r)| {
                q.occluded(mode, &hint, r, o, None);
            });
            (Vec::new(), occ)
        } else {
            let mut hits = vec![Hit::MISS; rays.len()];
            hits.par_chunks_mut(CHUNK).zip(rays.par_chunks(CHUNK)).for_each(|(h, r)| {
                q.closest(mode, &hint, r, h, None);
            });
            (hits, Vec::new())
        }
    })
}

/// Per-ray outcome, reduced into a [`GeometryError`].
#[derive(Clone, Copy, Default)]
struct Outcome {
    disagree: bool,
    both_hit: bool,
    mismatch: bool,
    dt_rel: Option<f64>,
    failure: bool,
    doubtful: bool,
}

/// Compares the traversal's answers on every `stride`-th ray of `rays`
/// (at most `max_rays` of them) with the reference.
pub fn measure(
    world: &World,
    reference: &Reference,
    mode: Mode,
    exact: bool,
    kind: Kind,
    rays: &[Ray],
    max_rays: usize,
) -> GeometryError {
    let stride = rays.len().div_ceil(max_rays.max(1)).max(1);
    let sample: Vec<Ray> = rays.iter().step_by(stride).copied().collect();
    let (hits, occluded) = trace(world, mode, exact, kind, &sample);
    let outcomes: Vec<Outcome> = (0..sample.len())
        .into_par_iter()
        .map(|i| {
            let ray = &sample[i];
            if kind.occlusion() {
                let exact = reference.occluded(ray);
                let judged = reference.occluded_judged(ray);
                let disagree = occluded[i] != exact;
                Outcome {
                    disagree,
                    failure: judged.is_some_and(|j| j != occluded[i]),
                    doubtful: judged.is_none(),
                    ..Outcome::default()
                }
            } else {
                let j = reference.closest_judged(ray);
                let h = hits[i];
                let got = h.is_hit().then_some(((h.instance, h.primitive), h.t));
                let mut o = Outcome {
                    disagree: h.is_hit() != j.hit.is_some(),
                    failure: !j.allows(got),
                    doubtful: !j.is_certain(),
                    ..Outcome::default()
                };
                if let (Some(e), true) = (j.hit, h.is_hit()) {
                    o.both_hit = true;
                    o.mismatch = e.key() != (h.instance, h.primitive);
                    o.dt_rel = Some(((h.t as f64 - e.t) / e.t.abs().max(f64::MIN_POSITIVE)).abs());
                }
                o
            }
        })
        .collect();
    let n = outcomes.len();
    let share = |c: usize, of: usize| if of == 0 { 0.0 } else { c as f64 / of as f64 };
    let both = outcomes.iter().filter(|o| o.both_hit).count();
    let mut dts: Vec<f64> = outcomes.iter().filter_map(|o| o.dt_rel).collect();
    dts.sort_by(f64::total_cmp);
    let pct = |p: f64| if dts.is_empty() { 0.0 } else { dts[((dts.len() - 1) as f64 * p).round() as usize] };
    GeometryError {
        kind: kind.name().into(),
        rays: n,
        stride,
        hit_miss_disagreement: share(outcomes.iter().filter(|o| o.disagree).count(), n),
        primitive_mismatch: share(outcomes.iter().filter(|o| o.mismatch).count(), both),
        dt_rel_p50: pct(0.5),
        dt_rel_p99: pct(0.99),
        dt_rel_max: dts.last().copied().unwrap_or(0.0),
        failures: outcomes.iter().filter(|o| o.failure).count(),
        doubtful: outcomes.iter().filter(|o| o.doubtful).count(),
    }
}
