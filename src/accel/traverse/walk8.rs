//! One ray through an 8-wide BVH (`accel::wide`): the node intersector (one
//! ray against a node's eight child boxes, SIMD over the children) and the
//! stack walk, written once for both levels; what a leaf means (instances
//! or triangles) and how far the walk may go are the caller's [`Visit`].
//!
//! Exactness: each child box is tested with the same float operations as
//! the binary kernels' `slab` (TLAS) and `slab_depth` (BLAS), so culling is
//! exactly as conservative and every hit the brute force returns is found.

use std::mem::MaybeUninit;

use super::lanes::MAX_LANES;
use super::SLAB_PAD;
use crate::accel::build::MAX_DEPTH;
use crate::accel::triangle::RayPre;
use crate::accel::wide::{Bvh8, ChildRef, Node8, WIDTH};
use crate::accel::RayCost;
use crate::simd::{Float, Mask, Simd};

/// How a node's child boxes are tested and ordered.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum BoxTest {
    /// TLAS boxes: entered when the full entry is within the cull distance;
    /// ordered by the full entry (`traverse::slab`).
    Entry,
    /// BLAS boxes: entered when the ray meets the box and its entry along
    /// the shear axis `kz` is within the cull distance; ordered by that
    /// entry (`traverse::slab_depth` says why).
    Depth,
}

/// The per-ray constants of the node intersector, splatted once per ray
/// (and per instance): origin, reciprocal direction, the lowered tmin, and
/// which of a slot's two planes is the near one on each axis.
#[derive(Clone, Copy)]
pub struct BoxRay<S: Simd> {
    org: [S::F; 3],
    inv: [S::F; 3],
    tmin: S::F,
    pad: S::F,
    /// `Node8::bounds` row of the near and the far plane per axis: the
    /// minimum for a positive direction, the maximum for a negative one.
    near: [usize; 3],
    far: [usize; 3],
    /// Added to the planes loaded as near and far: `-grow` to a minimum,
    /// `+grow` to a maximum (TLAS boxes grown per ray, `tlas::grown`).
    near_grow: [S::F; 3],
    far_grow: [S::F; 3],
    grown: bool,
    /// Some reciprocal is infinite: `0 * inf = NaN` can occur and means
    /// "unconstrained" (`traverse::robust_near_far`); such rays take the
    /// min/max path, the others pick planes by sign.
    robust: bool,
    kz: usize,
}

impl<S: Simd> BoxRay<S> {
    /// Constants for `pre`, with boxes tested from `tmin` and grown by `grow` (0: not grown).
    #[inline(always)]
    pub fn new(s: S, pre: &RayPre, tmin: f32, grow: f32) -> BoxRay<S> {
        // Plain loops, not closures: those would not inherit the caller's
        // target features.
        let (o, inv) = (pre.origin.to_array(), pre.inv_dir.to_array());
        let zero = s.splat(0.0);
        let mut r = BoxRay {
            org: [zero; 3],
            inv: [zero; 3],
            tmin: s.splat(tmin),
            pad: s.splat(SLAB_PAD),
            near: [0; 3],
            far: [0; 3],
            near_grow: [zero; 3],
            far_grow: [zero; 3],
            grown: grow > 0.0,
            robust: pre.robust,
            kz: pre.kz,
        };
        for a in 0..3 {
            let neg = inv[a].is_sign_negative();
            r.org[a] = s.splat(o[a]);
            r.inv[a] = s.splat(inv[a]);
            r.near[a] = 2 * a + neg as usize;
            r.far[a] = 2 * a + 1 - neg as usize;
            // The robust path loads the minimum and maximum planes as they are.
            let near_is_max = neg && !pre.robust;
            r.near_grow[a] = s.splat(if near_is_max { grow } else { -grow });
            r.far_grow[a] = s.splat(if near_is_max { -grow } else { grow });
        }
        r
    }
}

/// Tests the ray against every child box of `n`: bit k of the result is
/// set when child k is entered, and `dist[k]` is its ordering distance.
#[inline(always)]
fn test_children<S: Simd>(s: S, r: &BoxRay<S>, n: &Node8, test: BoxTest, tcull: f32, dist: &mut [f32; WIDTH]) -> u32 {
    debug_assert!(S::LANES <= WIDTH, "one ray against eight children: at most 8 lanes");
    let tc = s.splat(tcull);
    let mut bits = 0;
    let mut g = 0;
    while g < WIDTH {
        let mut near = [r.tmin; 3];
        let mut far = [r.tmin; 3];
        for a in 0..3 {
            let (lo, hi) = if r.robust {
                (s.load(&n.bounds[2 * a][g..]), s.load(&n.bounds[2 * a + 1][g..]))
            } else {
                (s.load(&n.bounds[r.near[a]][g..]), s.load(&n.bounds[r.far[a]][g..]))
            };
            let (lo, hi) = if r.grown { (lo + r.near_grow[a], hi + r.far_grow[a]) } else { (lo, hi) };
            let t0 = (lo - r.org[a]) * r.inv[a];
            let t1 = (hi - r.org[a]) * r.inv[a];
            if r.robust {
                // Here `lo`/`hi` are the minimum and maximum planes.
                let nan = t0.is_nan() | t1.is_nan();
                near[a] = S::F::select(nan, s.splat(f32::NEG_INFINITY), t0.min(t1));
                far[a] = S::F::select(nan, s.splat(f32::INFINITY), t0.max(t1));
            } else {
                (near[a], far[a]) = (t0, t1);
            }
        }
        let tnear = near[0].max(near[1]).max(near[2]).max(r.tmin);
        let tfar = far[0].min(far[1]).min(far[2]);
        let padded = tfar + tfar.abs() * r.pad;
        let (hit, d) = match test {
            BoxTest::Entry => (tnear.le(tc.min(padded)), tnear),
            BoxTest::Depth => (tnear.le(padded) & near[r.kz].le(tc), near[r.kz]),
        };
        d.store(&mut dist[g..]);
        bits |= hit.bits() << g;
        g += S::LANES;
    }
    bits & n.occupied
}

/// What a walk does at its leaves.
pub trait Visit {
    /// Children are visited nearest first (closest-hit queries); any-hit
    /// queries take them as they come.
    const ORDERED: bool;
    /// The current cull distance.
    fn tcull(&self) -> f32;
    /// Handles the primitives `first..first + count`; true ends the walk.
    fn leaf(&mut self, first: u32, count: u32, cost: &mut RayCost) -> bool;
}

/// Entries a walk's stack can hold: a node pushes at most `WIDTH - 1`, and
/// a wide tree is no deeper than the binary tree it was collapsed from.
const STACK: usize = (WIDTH - 1) * MAX_DEPTH + 1;

/// A fixed-size stack of (child, distance) that is never initialised as a
/// whole: a walk usually uses a few entries of its thousands of bytes.
struct Stack<T: Copy> {
    items: [MaybeUninit<(ChildRef, T)>; STACK],
    len: usize,
}

impl<T: Copy> Stack<T> {
    #[inline(always)]
    fn new() -> Stack<T> {
        Stack { items: [const { MaybeUninit::uninit() }; STACK], len: 0 }
    }

    #[inline(always)]
    fn push(&mut self, item: (ChildRef, T)) {
        self.items[self.len] = MaybeUninit::new(item);
        self.len += 1;
    }

    #[inline(always)]
    fn pop(&mut self) -> Option<(ChildRef, T)> {
        self.len = self.len.checked_sub(1)?;
        // SAFETY: entries below `len` were written by `push` and are `Copy`.
        Some(unsafe { self.items[self.len].assume_init() })
    }
}

/// Walks `bvh` with `ray`, nearest child first when `V::ORDERED`, calling
/// `visit.leaf` for every leaf entered within `visit.tcull()`.
#[inline(always)]
pub fn walk<S: Simd, V: Visit>(s: S, bvh: &Bvh8, ray: &BoxRay<S>, test: BoxTest, visit: &mut V, cost: &mut RayCost) {
    if let Some((root, _)) = bvh.root {
        walk_below(s, bvh, root, ray, test, visit, cost);
    }
}

/// [`walk`] of the subtree below `start` (a packet's lane finishing alone).
#[inline(always)]
pub fn walk_below<S: Simd, V: Visit>(
    s: S,
    bvh: &Bvh8,
    start: ChildRef,
    ray: &BoxRay<S>,
    test: BoxTest,
    visit: &mut V,
    cost: &mut RayCost,
) {
    let mut stack = Stack::new();
    let mut cur = (start, f32::NEG_INFINITY);
    loop {
        let (child, d) = cur;
        if d <= visit.tcull() {
            if child.is_leaf() {
                let (first, count) = child.range();
                if visit.leaf(first, count, cost) {
                    return;
                }
            } else {
                cost.nodes += 1;
                let n = &bvh.nodes[child.index()];
                let mut dist = [0.0; WIDTH];
                let mut bits = test_children(s, ray, n, test, visit.tcull(), &mut dist);
                if bits != 0 {
                    let k = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    if bits == 0 {
                        cur = (n.children[k], dist[k]);
                        continue;
                    }
                    if !V::ORDERED {
                        while bits != 0 {
                            let j = bits.trailing_zeros() as usize;
                            bits &= bits - 1;
                            stack.push((n.children[j], dist[j]));
                        }
                        cur = (n.children[k], dist[k]);
                        continue;
                    }
                    // Sort the entered children far to near (insertion sort
                    // of at most eight), push all but the nearest.
                    let mut list = [(0.0f32, ChildRef::EMPTY); WIDTH];
                    list[0] = (dist[k], n.children[k]);
                    let mut m = 1;
                    while bits != 0 {
                        let j = bits.trailing_zeros() as usize;
                        bits &= bits - 1;
                        let x = (dist[j], n.children[j]);
                        let mut i = m;
                        while i > 0 && list[i - 1].0 < x.0 {
                            list[i] = list[i - 1];
                            i -= 1;
                        }
                        list[i] = x;
                        m += 1;
                    }
                    for &(d, c) in &list[..m - 1] {
                        stack.push((c, d));
                    }
                    cur = (list[m - 1].1, list[m - 1].0);
                    continue;
                }
            }
        }
        match stack.pop() {
            Some(next) => cur = next,
            None => return,
        }
    }
}

/// What a packet walk ([`walk_packet`]) does: the per-lane box test, the
/// leaves, and a lane that finishes alone.
pub trait PacketVisit<S: Simd> {
    /// Children are visited nearest first (closest-hit queries).
    const ORDERED: bool;
    /// The lanes' current cull distances.
    fn tcull(&self, s: S) -> S::F;
    /// Lanes still taking part (any-hit queries retire lanes).
    fn alive(&self) -> u32;
    /// The lanes entering the box `lo`..`hi` within `tcull`, and their
    /// ordering distances (the same operations as `BoxRay`'s test).
    fn test(&self, s: S, lo: [f32; 3], hi: [f32; 3], tcull: S::F) -> (S::M, S::F);
    /// Counts a node visited by the lanes `act`.
    fn count_node(&mut self, act: u32);
    /// Handles the primitives `first..first + count` for lanes `act`; true ends the walk.
    fn leaf(&mut self, s: S, first: u32, count: u32, act: u32) -> bool;
    /// Lane `lane` walks the subtree below `node` alone, as a single ray
    /// (Embree's hybrid traversal); true ends the walk.
    fn single(&mut self, s: S, node: ChildRef, lane: usize) -> bool;
}

/// Entry distances of a pushed child per lane (NaN: the lane did not enter).
type Entries = [f32; MAX_LANES];

/// Walks `bvh` with the packet lanes `act`: every child box is tested
/// against all lanes in one SIMD operation, a child is entered when any
/// lane enters it, with the lanes that do; children are taken nearest first
/// (by their nearest lane) when `V::ORDERED`. A node reached by at most
/// `switch` lanes is finished by each of them alone (`PacketVisit::single`).
/// A lane visits a node only when its own box test enters it within its own
/// cull distance, so the hits are those of the single-ray walk.
#[inline(always)]
pub fn walk_packet<S: Simd, V: PacketVisit<S>>(s: S, bvh: &Bvh8, act: u32, switch: u32, visit: &mut V) {
    let Some((root, _)) = bvh.root else { return };
    let nan = s.splat(f32::NAN);
    let mut stack: Stack<Entries> = Stack::new();
    let (mut cur, mut entry) = (root, S::F::select(s.mask(act), s.splat(f32::NEG_INFINITY), nan));
    loop {
        // NaN entries never pass: lanes that did not enter stay out.
        let a = entry.le(visit.tcull(s)).bits() & visit.alive();
        if a != 0 {
            if a.count_ones() <= switch {
                let mut bits = a;
                while bits != 0 {
                    let lane = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    if visit.single(s, cur, lane) {
                        return;
                    }
                }
            } else if cur.is_leaf() {
                let (first, count) = cur.range();
                if visit.leaf(s, first, count, a) {
                    return;
                }
            } else {
                visit.count_node(a);
                let n = &bvh.nodes[cur.index()];
                let tc = visit.tcull(s);
                // Entered children sorted far to near by their nearest lane.
                let mut list = [(0.0f32, ChildRef::EMPTY, nan); WIDTH];
                let mut m = 0;
                let mut occupied = n.occupied;
                while occupied != 0 {
                    let k = occupied.trailing_zeros() as usize;
                    occupied &= occupied - 1;
                    let b = &n.bounds;
                    let (lo, hi) = ([b[0][k], b[2][k], b[4][k]], [b[1][k], b[3][k], b[5][k]]);
                    let (hit, d) = visit.test(s, lo, hi, tc);
                    let bits = hit.bits() & a;
                    if bits == 0 {
                        continue;
                    }
                    let e = S::F::select(s.mask(bits), d, nan);
                    let key = if V::ORDERED { nearest::<S>(e) } else { 0.0 };
                    let mut i = m;
                    while V::ORDERED && i > 0 && list[i - 1].0 < key {
                        list[i] = list[i - 1];
                        i -= 1;
                    }
                    list[i] = (key, n.children[k], e);
                    m += 1;
                }
                if m > 0 {
                    for &(_, c, e) in &list[..m - 1] {
                        let mut item = [f32::NAN; MAX_LANES];
                        e.store(&mut item);
                        stack.push((c, item));
                    }
                    (cur, entry) = (list[m - 1].1, list[m - 1].2);
                    continue;
                }
            }
        }
        match stack.pop() {
            Some((c, e)) => (cur, entry) = (c, s.load(&e)),
            None => return,
        }
    }
}

/// The smallest non-NaN lane of `e`.
#[inline(always)]
fn nearest<S: Simd>(e: S::F) -> f32 {
    e.to_array()[..S::LANES].iter().fold(f32::INFINITY, |a, &x| if x < a { x } else { a })
}
