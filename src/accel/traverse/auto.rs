//! `Mode::Auto`: which mode traces a batch.
//!
//! - Primary and shadow rays (a common origin, or segments to a common
//!   light) go to `ranged`: the fastest on every scene measured
//!   (BENCHMARKS.md, "`auto`: measured per batch").
//! - Reflection/refraction rays and rays of unknown kind go to `single` or
//!   `ranged`, whichever has been faster on this thread for batches of the
//!   same coherence. Which one wins depends on the scene, not only on the
//!   rays' directions: at the same measured coherence `ranged` costs 0.46x
//!   of `single` on one scene and 1.7x on another (a million-triangle
//!   scene of curved mirrors), so `auto` keeps measuring: now and then it
//!   traces a batch with both modes (the results are identical) and keeps
//!   decaying sums of their times. Timing the two on the same batch
//!   matters: batches of one class differ in cost by more than the modes
//!   do. The pairs come less often the clearer the winner, at most one
//!   batch in `EXPLORE_EVERY`, so exploring costs under 1%.
//!
//! Coherence is the mean cosine between consecutive valid directions of
//! the batch (sampled): reflections off neighbouring pixels of a smooth
//! surface are near 1 even when the whole tile's directions fan out,
//! cosine-weighted hemisphere rays are near 0.4. Every mode gives the same
//! hits, so the choice changes only time (and the per-ray work counts,
//! which describe the mode that ran last).

use std::cell::RefCell;
use std::time::Instant;

use super::{Mode, RayKind, TraceHint};
use crate::accel::ray::Ray;

/// Smaller batches go to `single`: below this a packet's fixed costs
/// (ordering, frustum) are not repaid, and a timing this short is mostly
/// clock noise.
const MIN_MEASURED_RAYS: usize = 16;

/// Consecutive pairs sampled for the coherence of a batch.
const COHERENCE_PAIRS: usize = 32;

/// Lower edges of the coherence classes above the first (mean consecutive
/// cosine): divergent (diffuse-like), curved, gently curved and flat
/// mirrors.
const COHERENCE_EDGES: [f32; 3] = [0.8, 0.95, 0.995];
const CLASSES: usize = COHERENCE_EDGES.len() + 1;

/// A class traces a pair after `EXPLORE_EVERY` times the winner's time
/// advantage (at most `EXPLORE_MAX`) batches of the winner alone.
const EXPLORE_EVERY: f64 = 128.0;
const EXPLORE_MAX: u32 = 4096;

/// Each pair scales a class's earlier sums by 1 - `NEW_WEIGHT`, so that
/// the class follows a changing view. A pair's times are first clamped to
/// within `SPIKE_CLAMP` of each other, so that one preempted run does not
/// decide for long.
const NEW_WEIGHT: f64 = 0.125;
const SPIKE_CLAMP: f64 = 4.0;

/// What `auto` does with a batch.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Choice {
    /// Trace with this mode.
    Trace(Mode),
    /// Trace with both `single` and `ranged` (in this order when
    /// `single_first`), report both times to `Chooser::record`.
    Pair { class: usize, single_first: bool },
}

/// The candidates' times on one kind of batch.
#[derive(Clone, Copy, Debug, Default)]
struct Class {
    /// Decaying sums of the pairs' times. Sums, not a mean of per-batch
    /// ratios: the choice should minimise total time, and a small batch
    /// that one mode traces 2x faster matters less than a large one.
    single: f64,
    ranged: f64,
    pairs: u32,
    /// Batches given to the winner since the last pair.
    since_pair: u32,
}

impl Class {
    fn winner(&self) -> Mode {
        if self.ranged < self.single {
            Mode::Ranged
        } else {
            Mode::Single
        }
    }

    fn choose(&mut self, class: usize) -> Choice {
        let advantage = (self.ranged / self.single).max(self.single / self.ranged);
        let interval = (EXPLORE_EVERY * advantage).min(EXPLORE_MAX as f64) as u32;
        if self.pairs > 0 && self.since_pair < interval {
            self.since_pair += 1;
            return Choice::Trace(self.winner());
        }
        self.since_pair = 0;
        // Alternate the order: the second run finds the caches warmer.
        Choice::Pair { class, single_first: self.pairs.is_multiple_of(2) }
    }

    fn record(&mut self, single: f64, ranged: f64) {
        if !(single > 0.0 && ranged > 0.0 && single.is_finite() && ranged.is_finite()) {
            return;
        }
        let (single, ranged) = (single.min(ranged * SPIKE_CLAMP), ranged.min(single * SPIKE_CLAMP));
        let keep = if self.pairs == 0 { 0.0 } else { 1.0 - NEW_WEIGHT };
        self.single = self.single * keep + single;
        self.ranged = self.ranged * keep + ranged;
        self.pairs += 1;
    }
}

/// Per-thread times of the candidates, by exact mode, kind (secondary or
/// unknown) and coherence class.
#[derive(Clone, Debug, Default)]
struct Chooser {
    classes: [Class; 4 * CLASSES],
}

impl Chooser {
    /// What to do with `rays` traced with `hint`.
    fn choose(&mut self, hint: &TraceHint, rays: &[Ray]) -> Choice {
        let secondary = match hint.kind {
            Some(RayKind::Primary | RayKind::Shadow) => return Choice::Trace(Mode::Ranged),
            Some(RayKind::Reflection) => true,
            None if shared_origin_or_segments(rays) => return Choice::Trace(Mode::Ranged),
            None => false,
        };
        if rays.len() < MIN_MEASURED_RAYS {
            return Choice::Trace(Mode::Single);
        }
        let coherence = coherence_class(local_coherence(rays));
        let class = (usize::from(hint.exact) * 2 + usize::from(secondary)) * CLASSES + coherence;
        self.classes[class].choose(class)
    }

    /// The times a `Choice::Pair` took.
    fn record(&mut self, class: usize, single: f64, ranged: f64) {
        self.classes[class].record(single, ranged);
    }
}

thread_local! {
    static CHOOSER: RefCell<Chooser> = RefCell::new(Chooser::default());
}

/// Traces the batch as `auto` decides: `trace` is called with the mode to
/// use, once, or twice (both candidates, timed) when the batch is one to
/// learn from.
pub fn trace(hint: &TraceHint, rays: &[Ray], mut trace: impl FnMut(Mode)) {
    let choice = CHOOSER.with(|c| c.borrow_mut().choose(hint, rays));
    match choice {
        Choice::Trace(mode) => trace(mode),
        Choice::Pair { class, single_first } => {
            let mut timed = |mode| {
                let start = Instant::now();
                trace(mode);
                start.elapsed().as_secs_f64()
            };
            let (single, ranged) = if single_first {
                let s = timed(Mode::Single);
                (s, timed(Mode::Ranged))
            } else {
                let r = timed(Mode::Ranged);
                (timed(Mode::Single), r)
            };
            CHOOSER.with(|c| c.borrow_mut().record(class, single, ranged));
        }
    }
}

/// Mean cosine between consecutive directions, over up to
/// `COHERENCE_PAIRS` pairs spread over the batch (pairs with an invalid
/// ray are skipped; 0 when none is left).
fn local_coherence(rays: &[Ray]) -> f32 {
    let pairs = rays.len().saturating_sub(1);
    let step = pairs.div_ceil(COHERENCE_PAIRS).max(1);
    let (mut sum, mut n) = (0.0f32, 0u32);
    for i in (0..pairs).step_by(step) {
        let (a, b) = (&rays[i], &rays[i + 1]);
        if a.is_valid() && b.is_valid() {
            sum += a.dir.normalize().dot(b.dir.normalize());
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        sum / n as f32
    }
}

fn coherence_class(coherence: f32) -> usize {
    COHERENCE_EDGES.iter().filter(|&&e| coherence >= e).count()
}

/// A shared origin, or every ray a finite segment (shadow rays), judged
/// from up to 16 rays spread over the batch.
fn shared_origin_or_segments(rays: &[Ray]) -> bool {
    let Some(first) = rays.first() else { return false };
    let step = rays.len().div_ceil(16).max(1);
    let o = first.origin.to_array().map(f32::to_bits);
    let sample = || rays.iter().step_by(step);
    sample().all(|r| r.origin.to_array().map(f32::to_bits) == o) || sample().all(|r| r.tmax.is_finite())
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;

    fn hint(kind: Option<RayKind>) -> TraceHint {
        TraceHint { kind, ..TraceHint::default() }
    }

    /// 64 rays from a row of origins whose directions turn by `step_deg`
    /// from one ray to the next.
    fn turning(step_deg: f32, tmax: f32) -> Vec<Ray> {
        (0..64)
            .map(|i| {
                let a = (i as f32 * step_deg).to_radians();
                Ray::new(Vec3::new(i as f32, 0.0, 0.0), Vec3::new(a.sin(), 0.0, a.cos()), 0.0, tmax)
            })
            .collect()
    }

    const REFLECTION: Option<RayKind> = Some(RayKind::Reflection);

    #[test]
    fn coherent_kinds_go_to_ranged_and_small_batches_to_single() {
        let mut c = Chooser::default();
        let rays = turning(45.0, f32::INFINITY);
        for kind in [RayKind::Primary, RayKind::Shadow] {
            assert_eq!(c.choose(&hint(Some(kind)), &rays), Choice::Trace(Mode::Ranged), "{kind:?}");
        }
        // Unknown kind: a shared origin or finite segments are coherent.
        assert_eq!(c.choose(&hint(None), &turning(45.0, 10.0)), Choice::Trace(Mode::Ranged));
        let shared: Vec<Ray> = rays.iter().map(|r| Ray::new(Vec3::ONE, r.dir, 0.0, r.tmax)).collect();
        assert_eq!(c.choose(&hint(None), &shared), Choice::Trace(Mode::Ranged));
        assert!(matches!(c.choose(&hint(None), &rays), Choice::Pair { .. }));
        let few = &rays[..MIN_MEASURED_RAYS - 1];
        assert_eq!(c.choose(&hint(REFLECTION), few), Choice::Trace(Mode::Single));
    }

    #[test]
    fn coherence_is_the_mean_cosine_of_consecutive_rays() {
        let c = local_coherence(&turning(10.0, f32::INFINITY));
        assert!((c - 10f32.to_radians().cos()).abs() < 1e-5, "{c}");
        // A pair with an invalid ray is skipped.
        let mut rays = turning(0.0, f32::INFINITY);
        rays[1].dir = Vec3::new(-1.0, 0.0, 0.0);
        rays[1].tmax = f32::NAN;
        assert_eq!(local_coherence(&rays[..3]), 0.0);
        assert_eq!(local_coherence(&rays), 1.0);
        assert_eq!(local_coherence(&[]), 0.0);
        assert_eq!([0.5, 0.9, 0.99, 1.0].map(coherence_class), [0, 1, 2, 3]);
        // The classes are apart: a flat mirror's batch learns nothing from
        // a curved one's.
        let mut ch = Chooser::default();
        let Choice::Pair { class: curved, .. } = ch.choose(&hint(REFLECTION), &turning(10.0, f32::INFINITY)) else {
            panic!()
        };
        let Choice::Pair { class: flat, .. } = ch.choose(&hint(REFLECTION), &turning(0.0, f32::INFINITY)) else {
            panic!()
        };
        assert_ne!(curved, flat);
    }

    /// Runs `batches` choices whose pairs take the given times (single,
    /// ranged); returns (pairs traced, the last choice's mode).
    fn run(c: &mut Chooser, single: f64, ranged: f64, batches: usize) -> (usize, Mode) {
        let rays = turning(10.0, f32::INFINITY);
        let (mut pairs, mut last) = (0, Mode::Auto);
        for _ in 0..batches {
            match c.choose(&hint(REFLECTION), &rays) {
                Choice::Trace(m) => last = m,
                Choice::Pair { class, .. } => {
                    pairs += 1;
                    c.record(class, single, ranged);
                }
            }
        }
        (pairs, last)
    }

    #[test]
    fn the_faster_mode_wins_and_pairs_grow_rarer_the_clearer_it_wins() {
        let mut c = Chooser::default();
        assert_eq!(run(&mut c, 1.0, 2.0, 10).1, Mode::Single);
        let mut c = Chooser::default();
        assert_eq!(run(&mut c, 2.0, 1.0, 10).1, Mode::Ranged);
        // A 10% gap: a pair after about 128 * 1.1 batches; a 3x gap: 128 * 3.
        let (close, _) = run(&mut Chooser::default(), 1.0, 1.1, 4000);
        let (clear, _) = run(&mut Chooser::default(), 1.0, 3.0, 4000);
        assert!((28..=29).contains(&close), "{close}");
        assert!((10..=11).contains(&clear), "{clear}");
        // The view changes, ranged becomes the faster: its sum falls under
        // single's once the old pairs weigh (7/8)^n < 1/2, after 6 pairs.
        let mut c = Chooser::default();
        run(&mut c, 1.0, 3.0, 4000);
        assert_eq!(run(&mut c, 3.0, 1.0, 4000).1, Mode::Ranged);
    }

    #[test]
    fn pairs_alternate_their_order() {
        let mut c = Chooser::default();
        let rays = turning(10.0, f32::INFINITY);
        let mut orders = Vec::new();
        while orders.len() < 4 {
            if let Choice::Pair { class, single_first } = c.choose(&hint(REFLECTION), &rays) {
                orders.push(single_first);
                c.record(class, 1.0, 1.0);
            }
        }
        assert_eq!(orders, [true, false, true, false]);
    }

    #[test]
    fn one_slow_batch_does_not_decide_for_long() {
        let mut c = Chooser::default();
        run(&mut c, 2.0, 1.0, 5000);
        // The sums have settled at 8 * 2 (single) and 8 * 1 (ranged). A
        // preempted ranged run, 1000x single's time, counts as 4x:
        // 7 + 4 = 11 against 14 + 1, ranged still wins.
        let rays = turning(10.0, f32::INFINITY);
        let class = loop {
            if let Choice::Pair { class, .. } = c.choose(&hint(REFLECTION), &rays) {
                break class;
            }
        };
        c.record(class, 1.0, 1000.0);
        assert_eq!(run(&mut c, 2.0, 1.0, 1).1, Mode::Ranged);
    }

    #[test]
    fn auto_traces_with_the_chosen_modes() {
        let rays = turning(10.0, f32::INFINITY);
        let mut seen = Vec::new();
        for _ in 0..3 {
            trace(&hint(REFLECTION), &rays, |m| seen.push(m));
        }
        // A pair first (both candidates), then the winner alone.
        assert_eq!(seen.len(), 4, "{seen:?}");
        assert!(seen[..2].contains(&Mode::Single) && seen[..2].contains(&Mode::Ranged));
        assert_eq!(seen[2], seen[3]);
        trace(&hint(Some(RayKind::Shadow)), &rays, |m| assert_eq!(m, Mode::Ranged));
    }
}
