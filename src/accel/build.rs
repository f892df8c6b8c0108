//! Top-down binned SAH builder (Wald 2007, "On fast Construction of
//! SAH-based Bounding Volume Hierarchies"), used for both BLAS (over
//! triangles) and TLAS (over instances); the builder settings, including
//! the choice of the spatial-split builder for BLASes (`sbvh`) and of the
//! clustering builder for the TLAS (`cluster`).
//!
//! Primitives are binned by centroid along each axis; the split with the
//! lowest SAH cost wins; a node becomes a leaf when no split is cheaper than
//! intersecting all its primitives (the SAH termination rule) and it is
//! small enough. Large subtrees are built in parallel (rayon) and stitched
//! together, so the result is the same node array on any thread count.

use glam::{Mat4, Vec3A, Vec4};

use super::bvh::{Node, SahCosts};
use crate::geom::{Aabb, Aabb3A};

/// Which builder makes the BLASes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Builder {
    /// Binned SAH over triangle centroids (this module): fast to build.
    #[default]
    Binned,
    /// Spatial-split BVH (`sbvh`): object and spatial splits, triangles may
    /// be referenced by several leaves; slower to build, cheaper to trace.
    Sbvh,
}

impl Builder {
    pub const ALL: [Builder; 2] = [Builder::Binned, Builder::Sbvh];

    pub fn name(self) -> &'static str {
        match self {
            Builder::Binned => "binned",
            Builder::Sbvh => "sbvh",
        }
    }

    pub fn parse(s: &str) -> Option<Builder> {
        Builder::ALL.into_iter().find(|b| b.name() == s)
    }
}

impl std::fmt::Display for Builder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which builder makes the TLAS.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TlasBuilder {
    /// Top-down binned SAH over instance centroids (this module).
    Binned,
    /// Bottom-up agglomerative clustering (`cluster`, PLOC). The default:
    /// 18-26% lower TLAS SAH cost and up to 1.3x faster primary rays on
    /// instance sets of 100-100k, for 2-18x the build time (BENCHMARKS.md, "TLAS").
    #[default]
    Cluster,
}

impl TlasBuilder {
    pub const ALL: [TlasBuilder; 2] = [TlasBuilder::Binned, TlasBuilder::Cluster];

    pub fn name(self) -> &'static str {
        match self {
            TlasBuilder::Binned => "binned",
            TlasBuilder::Cluster => "cluster",
        }
    }
}

impl std::fmt::Display for TlasBuilder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Builder parameters; presets as named constructors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BuildSettings {
    /// The BLAS builder.
    pub builder: Builder,
    /// The TLAS builder (over whole instances, one per leaf).
    pub tlas_builder: TlasBuilder,
    /// SBVH: spatial splits are tried only where the two children of the
    /// best object split overlap by more than this fraction of the root's
    /// surface area (Stich et al. 2009's alpha; 0 tries them everywhere,
    /// 1 never).
    pub split_alpha: f32,
    /// Bins per axis, 8..=32 (at most: small nodes use fewer, see `bins_for`).
    pub bins: usize,
    /// Leaves never hold more primitives than this (forced split); at most
    /// `wide::MAX_LEAF` (16), what a wide BVH leaf can hold.
    pub max_leaf_size: usize,
    pub costs: SahCosts,
}

impl Default for BuildSettings {
    fn default() -> Self {
        BuildSettings {
            builder: Builder::default(),
            tlas_builder: TlasBuilder::default(),
            split_alpha: DEFAULT_SPLIT_ALPHA,
            bins: 16,
            max_leaf_size: 16,
            costs: SahCosts::default(),
        }
    }
}

impl BuildSettings {
    /// Faster build, slightly worse tree.
    pub fn fast() -> Self {
        BuildSettings { bins: 8, ..Default::default() }
    }

    /// Better tree, slower build.
    pub fn quality() -> Self {
        BuildSettings { bins: 32, ..Default::default() }
    }

    /// The same settings with another BLAS builder.
    pub fn with_builder(self, builder: Builder) -> Self {
        BuildSettings { builder, ..self }
    }

    /// The same settings with another TLAS builder.
    pub fn with_tlas_builder(self, tlas_builder: TlasBuilder) -> Self {
        BuildSettings { tlas_builder, ..self }
    }

    /// The leaf size the builder honours (`max_leaf_size` clamped to what a
    /// wide leaf can hold).
    pub fn max_leaf(&self) -> usize {
        self.max_leaf_size.clamp(1, super::wide::MAX_LEAF as usize)
    }

    pub(super) fn bins(&self) -> usize {
        self.bins.clamp(2, MAX_BINS)
    }

    /// Bins for a node of `n` primitives: fewer for small nodes, where a
    /// sweep over many mostly empty bins costs more than it finds (Embree's
    /// binned builders use `min(bins, 4 + 0.05 n)`). On Sponza this builds
    /// 1.7x faster for a 0.4% higher SAH cost (BENCHMARKS.md).
    pub(super) fn bins_for(&self, n: usize) -> usize {
        self.bins().min(4 + n / 20)
    }
}

/// Stich et al. 2009 suggest 1e-5: spatial splits only where they can pay.
pub const DEFAULT_SPLIT_ALPHA: f32 = 1e-5;
pub(super) const MAX_BINS: usize = 32;
/// Subtrees with more primitives than this are split off to other threads.
pub(super) const PARALLEL_THRESHOLD: usize = 8 * 1024;
/// Below this depth the SAH decides; deeper nodes (pathological inputs such
/// as exponentially spaced geometry) are split at the median, which bounds
/// the depth by `SAH_DEPTH_LIMIT + log2(n)` and so the traversal stacks.
pub const SAH_DEPTH_LIMIT: usize = 32;
/// Traversal stack size that every tree this builder makes fits in.
pub const MAX_DEPTH: usize = SAH_DEPTH_LIMIT + 34;

/// A built tree: nodes (root at 0) and the primitive order its leaves index.
pub struct Built {
    pub nodes: Vec<Node>,
    pub order: Vec<u32>,
}

/// Builds a BVH over primitives given by their bounds, binned by the
/// bounds' centres. Primitives with empty bounds (or NaN) must be filtered
/// out by the caller (`best_object_split` relies on it).
pub fn build(bounds: &[Aabb], settings: &BuildSettings) -> Built {
    let mut order: Vec<u32> = (0..bounds.len() as u32).collect();
    if order.is_empty() {
        return Built { nodes: Vec::new(), order };
    }
    let mut boxes: Vec<Aabb3A> = bounds.iter().map(Aabb3A::from).collect();
    let whole = node_bounds(&boxes);
    let nodes = Ctx { settings }.subtree(Prims { boxes: &mut boxes, ids: &mut order }, 0, 1, whole);
    Built { nodes, order }
}

struct Ctx<'a> {
    settings: &'a BuildSettings,
}

/// A node's primitives: their boxes and indices, partitioned together, so
/// that every pass reads the boxes in memory order (not through the indices).
struct Prims<'a> {
    boxes: &'a mut [Aabb3A],
    ids: &'a mut [u32],
}

impl<'a> Prims<'a> {
    fn len(&self) -> usize {
        self.ids.len()
    }

    fn split_at(self, mid: usize) -> (Prims<'a>, Prims<'a>) {
        let (lb, rb) = self.boxes.split_at_mut(mid);
        let (li, ri) = self.ids.split_at_mut(mid);
        (Prims { boxes: lb, ids: li }, Prims { boxes: rb, ids: ri })
    }
}

/// A node's bounds and the bounds of its primitives' centroids.
type NodeBounds = (Aabb3A, Aabb3A);

fn node_bounds(boxes: &[Aabb3A]) -> NodeBounds {
    let mut b = Aabb3A::EMPTY;
    let mut c = Aabb3A::EMPTY;
    for p in boxes {
        b = b.union(p);
        c.grow(p.center());
    }
    (b, c)
}

impl Ctx<'_> {
    /// Builds the subtree over `prims` (which start at `first` in the global
    /// order and have bounds `nb`); returns its nodes with the subtree root
    /// at index 0.
    fn subtree(&self, mut prims: Prims, first: u32, depth: usize, nb: NodeBounds) -> Vec<Node> {
        let mut bins = Bins::new();
        if prims.len() <= PARALLEL_THRESHOLD {
            let mut nodes = Vec::with_capacity(2 * prims.len().div_ceil(2));
            nodes.push(Node::default_leaf());
            self.subdivide_serial(&mut nodes, &mut bins, 0, prims, first, depth, nb);
            return nodes;
        }
        let mut root = Node::default_leaf();
        root.set_bounds(&nb.0.into());
        let Some((mid, [lb, rb])) = self.choose_and_partition(&mut bins, &mut prims, &nb, depth) else {
            root.left_first = first;
            root.count = prims.len() as u32;
            return vec![root];
        };
        let (lp, rp) = prims.split_at(mid);
        let (left, right) = rayon::join(
            || self.subtree(lp, first, depth + 1, lb),
            || self.subtree(rp, first + mid as u32, depth + 1, rb),
        );
        // Stitch: [root, left root, right root, rest of left, rest of right].
        let mut nodes = Vec::with_capacity(1 + left.len() + right.len());
        root.left_first = 1;
        nodes.push(root);
        let left_shift = 2u32;
        let right_shift = 1 + left.len() as u32;
        let remap = |mut n: Node, shift: u32| {
            if !n.is_leaf() {
                n.left_first += shift;
            }
            n
        };
        nodes.push(remap(left[0], left_shift));
        nodes.push(remap(right[0], right_shift));
        nodes.extend(left[1..].iter().map(|&n| remap(n, left_shift)));
        nodes.extend(right[1..].iter().map(|&n| remap(n, right_shift)));
        nodes
    }

    #[allow(clippy::too_many_arguments)]
    fn subdivide_serial(
        &self,
        nodes: &mut Vec<Node>,
        bins: &mut Bins,
        index: usize,
        mut prims: Prims,
        first: u32,
        depth: usize,
        nb: NodeBounds,
    ) {
        nodes[index].set_bounds(&nb.0.into());
        let Some((mid, [lb, rb])) = self.choose_and_partition(bins, &mut prims, &nb, depth) else {
            nodes[index].left_first = first;
            nodes[index].count = prims.len() as u32;
            return;
        };
        let left = nodes.len();
        nodes.push(Node::default_leaf());
        nodes.push(Node::default_leaf());
        nodes[index].left_first = left as u32;
        nodes[index].count = 0;
        let (lp, rp) = prims.split_at(mid);
        self.subdivide_serial(nodes, bins, left, lp, first, depth + 1, lb);
        self.subdivide_serial(nodes, bins, left + 1, rp, first + mid as u32, depth + 1, rb);
    }

    /// Picks a split, or None for a leaf; partitions `prims` and returns the
    /// number that went left (always in 1..len) and both sides' bounds.
    fn choose_and_partition(
        &self,
        bins: &mut Bins,
        prims: &mut Prims,
        nb: &NodeBounds,
        depth: usize,
    ) -> Option<(usize, [NodeBounds; 2])> {
        let n = prims.len();
        if n <= 1 {
            return None;
        }
        let halves = |boxes: &[Aabb3A]| {
            let (l, r) = boxes.split_at(n / 2);
            Some((n / 2, [node_bounds(l), node_bounds(r)]))
        };
        if depth >= SAH_DEPTH_LIMIT {
            return if n > self.settings.max_leaf() { halves(prims.boxes) } else { None };
        }
        let (bounds, cbounds) = nb;
        let costs = self.settings.costs;
        let leaf_cost = costs.intersection * n as f32 * bounds.half_area();
        let boxes = &*prims.boxes;
        match best_object_split(bins, n, |i| boxes[i], cbounds, self.settings.bins_for(n)) {
            Some(split) => {
                let split_cost = costs.traversal * bounds.half_area() + costs.intersection * split.cost;
                if split_cost >= leaf_cost && n <= self.settings.max_leaf() {
                    return None;
                }
                let (mid, lc, rc) = partition(prims, &split);
                // A split that puts everything on one side cannot happen for
                // a bin boundary chosen between non-empty bins; guard anyway.
                if mid == 0 || mid == n {
                    return halves(prims.boxes);
                }
                Some((mid, [(split.left, lc), (split.right, rc)]))
            }
            None if n <= self.settings.max_leaf() => None,
            // All centroids coincide: half the primitives each way.
            None => halves(prims.boxes),
        }
    }
}

/// Partitions `prims` in place by `split`; returns the number that went
/// left and the centroid bounds of both sides (the sides' bounds are the
/// split's, so no pass over the children is needed).
fn partition(prims: &mut Prims, split: &ObjectSplit) -> (usize, Aabb3A, Aabb3A) {
    let (mut lc, mut rc) = (Aabb3A::EMPTY, Aabb3A::EMPTY);
    // One length for both, so that the loop has no bounds checks.
    let n = prims.boxes.len();
    let (boxes, ids) = (&mut *prims.boxes, &mut prims.ids[..n]);
    let mut i = 0;
    for j in 0..n {
        let b = boxes[j];
        let c = b.center();
        if split.goes_left(c) {
            lc.grow(c);
            boxes[j] = boxes[i];
            boxes[i] = b;
            ids.swap(i, j);
            i += 1;
        } else {
            rc.grow(c);
        }
    }
    (i, lc, rc)
}

/// The per-axis bins of a node. One set serves every node of a serial
/// subtree (a node clears only the bins it uses), so small nodes do not pay
/// for clearing all `MAX_BINS`.
pub(super) struct Bins {
    boxes: [[Aabb3A; MAX_BINS]; 3],
    /// Primitives per bin, the three axes side by side (`counts[bin][axis]`)
    /// so that the sweeps add them for all axes at once (i32 is enough: a
    /// wide BVH indexes fewer than `wide::MAX_PRIMITIVES`, 2^27).
    counts: [[i32; 4]; MAX_BINS],
    /// The sweeps' cost at each boundary (lane = axis), and on which axes
    /// the boundary is valid (bit = axis).
    cost: [Vec4; MAX_BINS],
    valid: [u32; MAX_BINS],
}

impl Bins {
    pub fn new() -> Bins {
        Bins {
            boxes: [[Aabb3A::EMPTY; MAX_BINS]; 3],
            counts: [[0; 4]; MAX_BINS],
            cost: [Vec4::ZERO; MAX_BINS],
            valid: [0; MAX_BINS],
        }
    }
}

/// The best centroid-binned object split of a node.
pub(super) struct ObjectSplit {
    /// Sum of area times count over both sides.
    pub cost: f32,
    pub axis: usize,
    /// Primitives in bins `< bin` go left.
    pub bin: usize,
    pub cmin: f32,
    pub scale: f32,
    /// Bounds of the two sides.
    pub left: Aabb3A,
    pub right: Aabb3A,
}

impl ObjectSplit {
    /// Whether a primitive with centroid `c` goes left: `bin_of(c) < bin`
    /// without the cast (the bin is below `bin` exactly when the scaled
    /// offset is, and NaN or negative offsets bin to 0). Computed on all
    /// lanes, the split axis's lane being the scalar test, so that the axis
    /// picks a mask bit rather than a lane.
    #[inline]
    pub fn goes_left(&self, c: Vec3A) -> bool {
        let offset = (c - Vec3A::splat(self.cmin)) * self.scale;
        offset.cmpge(Vec3A::splat(self.bin as f32)).bitmask() & (1 << self.axis) == 0
    }
}

/// The cheapest bin boundary over `n` primitives (`prim(i)` gives the
/// bounds of the i-th, binned by its centre; `cbounds` bounds the centres),
/// or None when every centroid coincides. Every box must be non-empty (no
/// NaN): `sweep` takes areas without the emptiness test.
pub(super) fn best_object_split(
    scratch: &mut Bins,
    n: usize,
    prim: impl Fn(usize) -> Aabb3A,
    cbounds: &Aabb3A,
    bins: usize,
) -> Option<ObjectSplit> {
    if n == 2 {
        two_split(prim(0), prim(1), cbounds, bins)
    } else {
        binned_split(scratch, n, prim, cbounds, bins)
    }
}

/// Per-axis bin scales (`bins / extent`, 0 on a flat axis) and which axes are not flat.
fn bin_scales(cbounds: &Aabb3A, bins: usize) -> (Vec3A, glam::BVec3A) {
    let extent = cbounds.max - cbounds.min;
    let active = extent.cmpgt(Vec3A::ZERO);
    (Vec3A::select(active, Vec3A::splat(bins as f32) / extent, Vec3A::ZERO), active)
}

/// What `binned_split` finds for two primitives, without the bins (two in
/// five nodes hold two primitives): on every axis where their centres
/// differ, the lower one is in bin 0 (offset 0) and the upper one in bin
/// `bins - 1` (its offset scales to `bins`, up to rounding), so every
/// boundary costs the same sum of the two areas and the first, bin 1 of
/// the first such axis, wins.
fn two_split(a: Aabb3A, b: Aabb3A, cbounds: &Aabb3A, bins: usize) -> Option<ObjectSplit> {
    let (scale, active) = bin_scales(cbounds, bins);
    let axis = (0..3).find(|&k| active.test(k))?;
    let (left, right) = if a.center()[axis] < b.center()[axis] { (a, b) } else { (b, a) };
    Some(ObjectSplit {
        cost: left.half_area() * 1.0 + right.half_area() * 1.0,
        axis,
        bin: 1,
        cmin: cbounds.min[axis],
        scale: scale[axis],
        left,
        right,
    })
}

/// The cheapest bin boundary by binning the primitives on all three axes
/// and sweeping the bins.
fn binned_split(
    scratch: &mut Bins,
    n: usize,
    prim: impl Fn(usize) -> Aabb3A,
    cbounds: &Aabb3A,
    bins: usize,
) -> Option<ObjectSplit> {
    let (scale, active) = bin_scales(cbounds, bins);
    let last = Vec3A::splat((bins - 1) as f32);
    for axis in 0..3 {
        scratch.boxes[axis][..bins].fill(Aabb3A::EMPTY);
    }
    scratch.counts[..bins].fill([0; 4]);
    // All axes binned in one pass over the primitives (a flat axis, scale
    // 0, fills bin 0 and is not swept).
    for i in 0..n {
        let b = prim(i);
        // `bin_of` on the three axes at once: clamping to [0, bins - 1]
        // before the cast gives what the cast and `min` give (NaN goes to 0:
        // SIMD max returns its second operand).
        let slot = ((b.center() - cbounds.min) * scale).max(Vec3A::ZERO).min(last);
        for axis in 0..3 {
            // SAFETY: `slot` is finite and in [0, bins - 1]; the mask (a no-op,
            // bins <= MAX_BINS, a power of two) spares the bounds check.
            let k = unsafe { slot[axis].to_int_unchecked::<u32>() } as usize & (MAX_BINS - 1);
            let bin = &mut scratch.boxes[axis][k];
            *bin = bin.union(&b);
            scratch.counts[k][axis] += 1;
        }
    }
    let (axis, bin, cost) = sweep(scratch, n, bins, active)?;
    // The two sides' boxes, unioned in the order the sweeps union them.
    let boxes = &scratch.boxes[axis];
    let left = boxes[..bin].iter().fold(Aabb3A::EMPTY, |acc, b| acc.union(b));
    let right = boxes[bin..bins].iter().rev().fold(Aabb3A::EMPTY, |acc, b| acc.union(b));
    Some(ObjectSplit { cost, axis, bin, cmin: cbounds.min[axis], scale: scale[axis], left, right })
}

/// The cheapest boundary (axis, bin, cost) over the binned primitives: the
/// first valid boundary (both sides hold primitives) of a sweep axis by axis,
/// bin by bin, unless a later one is strictly cheaper (NaN never is). Both
/// sweeps run on the three axes at once (lane = axis), the choice is then
/// made in that order. Areas are taken without `half_area`'s emptiness
/// test: a side that holds primitives is not empty (their boxes are not),
/// and a boundary with an empty side is not valid.
fn sweep(scratch: &mut Bins, n: usize, bins: usize, active: glam::BVec3A) -> Option<(usize, usize, f32)> {
    let boxes = &scratch.boxes;
    let union = |acc: [Aabb3A; 3], i: usize| [0, 1, 2].map(|axis| acc[axis].union(&boxes[axis][i]));
    // Right to left: each boundary's right side, area times count.
    let (mut acc, mut count) = ([Aabb3A::EMPTY; 3], [0; 4]);
    for i in (1..bins).rev() {
        acc = union(acc, i);
        count = add(count, scratch.counts[i]);
        scratch.cost[i] = half_areas(&acc) * as_f32(count);
    }
    // Left to right: plus the left side's, and whether both sides hold primitives.
    let (mut acc, mut count) = ([Aabb3A::EMPTY; 3], [0; 4]);
    for i in 1..bins {
        acc = union(acc, i - 1);
        count = add(count, scratch.counts[i - 1]);
        scratch.valid[i] = both_sides_hold(count, n as i32) & active.bitmask();
        scratch.cost[i] = half_areas(&acc) * as_f32(count) + scratch.cost[i];
    }
    let mut best: Option<(usize, usize, f32)> = None;
    for axis in 0..3 {
        for i in 1..bins {
            let cost = scratch.cost[i][axis];
            if scratch.valid[i] & (1 << axis) != 0 && best.is_none_or(|b| cost < b.2) {
                best = Some((axis, i, cost));
            }
        }
    }
    best
}

/// Per-axis counts added lane by lane (one vector add).
#[inline(always)]
fn add(a: [i32; 4], b: [i32; 4]) -> [i32; 4] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]]
}

/// Per-axis counts as f32 (one vector conversion; `count as f32` of each).
#[inline(always)]
fn as_f32(c: [i32; 4]) -> Vec4 {
    Vec4::from_array(c.map(|c| c as f32))
}

/// Bit `axis` set where `left` of the `n` primitives go left and some go
/// right, from all-ones lane masks (two vector compares and their sign bits).
#[inline(always)]
fn both_sides_hold(left: [i32; 4], n: i32) -> u32 {
    let lanes = left.map(|c| f32::from_bits(-((c != 0 && c != n) as i32) as u32));
    Vec4::from_array(lanes).is_negative_bitmask()
}

/// `half_area` of three non-empty boxes, one per lane (the fourth unused):
/// the same operations in the same order, on the transposed extents.
#[inline(always)]
fn half_areas(b: &[Aabb3A; 3]) -> Vec4 {
    let extent = |b: &Aabb3A| {
        let d = b.max - b.min;
        Vec4::new(d.x, d.y, d.z, 0.0)
    };
    let t = Mat4::from_cols(extent(&b[0]), extent(&b[1]), extent(&b[2]), Vec4::ZERO).transpose();
    let (x, y, z) = (t.x_axis, t.y_axis, t.z_axis);
    x * y + y * z + z * x
}

#[inline]
pub(super) fn bin_of(c: f32, cmin: f32, scale: f32, bins: usize) -> usize {
    (((c - cmin) * scale) as usize).min(bins - 1)
}

impl Node {
    fn default_leaf() -> Node {
        Node { min: [0.0; 3], left_first: 0, max: [0.0; 3], count: 0 }
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::accel::bvh::{sah_cost, shape, validate};

    fn boxes(n: usize, seed: u64) -> Vec<Aabb> {
        let mut s = seed;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        (0..n)
            .map(|_| {
                let c = Vec3::new(next(), next(), next()) * 100.0;
                Aabb { min: c, max: c + Vec3::new(next(), next(), next()) }
            })
            .collect()
    }

    fn check(built: &Built, bounds: &[Aabb], settings: &BuildSettings) {
        let leaf_order = |p: usize| bounds[built.order[p] as usize];
        validate(&built.nodes, bounds.len(), settings.max_leaf(), leaf_order).unwrap();
        let mut order = built.order.clone();
        order.sort_unstable();
        assert!(order.iter().enumerate().all(|(i, &o)| o as usize == i), "the order is a permutation");
    }

    #[test]
    fn invariants_small_and_parallel() {
        let s = BuildSettings::default();
        for n in [1, 2, 3, 17, 1000, 40_000] {
            let b = boxes(n, 7 + n as u64);
            let built = build(&b, &s);
            check(&built, &b, &s);
        }
    }

    #[test]
    fn same_tree_on_one_and_many_threads() {
        let b = boxes(50_000, 3);
        let s = BuildSettings::default();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let a = one.install(|| build(&b, &s));
        let m = build(&b, &s);
        assert_eq!(a.nodes, m.nodes);
        assert_eq!(a.order, m.order);
    }

    #[test]
    fn coincident_centroids_split_by_count_with_bounded_depth() {
        let b = vec![Aabb { min: Vec3::ZERO, max: Vec3::ONE }; 100_000];
        let s = BuildSettings::default();
        let built = build(&b, &s);
        check(&built, &b, &s);
        let (depth, _) = shape(&built.nodes);
        assert!(depth <= 20, "depth {depth}");
    }

    #[test]
    fn more_bins_never_hurt_much_and_cost_is_sane() {
        let b = boxes(20_000, 11);
        let c8 = sah_cost(&build(&b, &BuildSettings::fast()).nodes, SahCosts::default());
        let c32 = sah_cost(&build(&b, &BuildSettings::quality()).nodes, SahCosts::default());
        assert!(c32 <= c8 * 1.05, "{c32} vs {c8}");
        // Far better than one big leaf (cost = N).
        assert!(c32 < 20_000.0 / 50.0);
    }

    #[test]
    fn binning_and_partition_agree_with_bin_of() {
        // Centroid extents from subnormal (the scale overflows to infinity)
        // to huge: the vector bin index and the cast-free `goes_left` put
        // every primitive where the scalar `bin_of` does.
        for (spread, bins) in [(1e-40f32, 4), (1e-3, 7), (1.0, 16), (3e37, 32)] {
            let b: Vec<Aabb3A> = boxes(200, 5)
                .iter()
                .map(|a| {
                    let c = a.center() / 100.0 * spread;
                    Aabb3A::from(&Aabb { min: c, max: c })
                })
                .collect();
            let mut cb = Aabb3A::EMPTY;
            b.iter().for_each(|p| cb.grow(p.center()));
            let mut scratch = Bins::new();
            let split = best_object_split(&mut scratch, b.len(), |i| b[i], &cb, bins).expect("a split");
            for p in &b {
                let c = p.center();
                let scalar = bin_of(c[split.axis], split.cmin, split.scale, bins);
                assert_eq!(split.goes_left(c), scalar < split.bin, "spread {spread} centroid {c}");
            }
            for axis in 0..3 {
                let mut counts = [0; MAX_BINS];
                let scale = if cb.max[axis] > cb.min[axis] { bins as f32 / (cb.max[axis] - cb.min[axis]) } else { 0.0 };
                b.iter().for_each(|p| counts[bin_of(p.center()[axis], cb.min[axis], scale, bins)] += 1);
                let binned: Vec<i32> = scratch.counts[..bins].iter().map(|c| c[axis]).collect();
                assert_eq!(binned, counts[..bins], "spread {spread} axis {axis}");
            }
        }
    }

    type SplitBits = (u32, usize, usize, u32, u32, [[u32; 3]; 4]);

    /// Everything a split decides, as bits.
    fn split_bits(s: &ObjectSplit) -> SplitBits {
        let (l, r) = (Aabb::from(s.left), Aabb::from(s.right));
        (
            s.cost.to_bits(),
            s.axis,
            s.bin,
            s.cmin.to_bits(),
            s.scale.to_bits(),
            [l.min, l.max, r.min, r.max].map(|v| v.to_array().map(f32::to_bits)),
        )
    }

    /// The sweep axis by axis in scalar arithmetic (this builder's before
    /// the three-axis sweep): what `binned_split` must choose, bit for bit.
    fn scalar_split(prims: &[Aabb3A], cb: &Aabb3A, bins: usize) -> Option<SplitBits> {
        let (scale, active) = bin_scales(cb, bins);
        let mut best: Option<(f32, usize, usize, Aabb3A, Aabb3A)> = None;
        for axis in (0..3).filter(|&a| active.test(a)) {
            let mut boxes = [Aabb3A::EMPTY; MAX_BINS];
            let mut counts = [0usize; MAX_BINS];
            for p in prims {
                let k = bin_of(p.center()[axis], cb.min[axis], scale[axis], bins);
                boxes[k] = boxes[k].union(p);
                counts[k] += 1;
            }
            let (mut right, mut right_cost) = ([Aabb3A::EMPTY; MAX_BINS], [0.0f32; MAX_BINS]);
            let (mut acc, mut count) = (Aabb3A::EMPTY, 0);
            for i in (1..bins).rev() {
                acc = acc.union(&boxes[i]);
                count += counts[i];
                right[i] = acc;
                right_cost[i] = acc.half_area() * count as f32;
            }
            let (mut acc, mut count) = (Aabb3A::EMPTY, 0);
            for i in 1..bins {
                acc = acc.union(&boxes[i - 1]);
                count += counts[i - 1];
                if count == 0 || count == prims.len() {
                    continue;
                }
                let cost = acc.half_area() * count as f32 + right_cost[i];
                if best.is_none_or(|b| cost < b.0) {
                    best = Some((cost, axis, i, acc, right[i]));
                }
            }
        }
        best.map(|(cost, axis, bin, left, right)| {
            split_bits(&ObjectSplit { cost, axis, bin, cmin: cb.min[axis], scale: scale[axis], left, right })
        })
    }

    #[test]
    fn three_axis_sweep_chooses_as_the_scalar_sweep() {
        // Random boxes; duplicated ones (equal costs: the first boundary must
        // win); centres on a coarse grid (many ties across axes); a flat
        // axis; and extents that overflow the area to infinity or NaN.
        let mut cases: Vec<Vec<Aabb3A>> = Vec::new();
        for (k, n) in [3usize, 4, 7, 19, 64, 333, 2000].into_iter().enumerate() {
            let b: Vec<Aabb3A> = boxes(n, 17 + k as u64).iter().map(Aabb3A::from).collect();
            cases.push(b.clone());
            cases.push(b.iter().flat_map(|p| [*p, *p]).collect());
            cases.push(
                b.iter()
                    .map(|p| {
                        let c = (p.center() / 25.0).round() * 25.0;
                        Aabb3A { min: c - 1.0, max: c + 1.0 }
                    })
                    .collect(),
            );
            cases.push(b.iter().map(|p| Aabb3A { min: p.min.with_x(5.0), max: p.max.with_x(5.0) }).collect());
            cases.push(
                b.iter()
                    .enumerate()
                    .map(|(i, p)| {
                        if i % 3 == 0 {
                            Aabb3A { min: p.min.with_x(-3e38).with_y(1.0), max: p.max.with_x(3e38).with_y(1.0) }
                        } else {
                            *p
                        }
                    })
                    .collect(),
            );
        }
        let mut scratch = Bins::new();
        for (c, prims) in cases.iter().enumerate() {
            let mut cb = Aabb3A::EMPTY;
            prims.iter().for_each(|p| cb.grow(p.center()));
            for bins in [2, 4, 5, 9, 16, 32] {
                let fast = binned_split(&mut scratch, prims.len(), |i| prims[i], &cb, bins);
                assert_eq!(fast.as_ref().map(split_bits), scalar_split(prims, &cb, bins), "case {c}, {bins} bins");
            }
        }
    }

    #[test]
    fn two_primitives_split_as_the_bins_do() {
        let pairs = boxes(400, 13);
        for (k, pair) in pairs.chunks(2).enumerate() {
            let mut pair: Vec<Aabb3A> = pair.iter().map(Aabb3A::from).collect();
            // Some pairs share a centre coordinate (a flat axis), one pair all of them.
            if k % 3 == 1 {
                pair[1].min.x = pair[0].min.x;
                pair[1].max.x = pair[0].max.x;
            }
            if k == 5 {
                pair[1] = pair[0];
            }
            let mut cb = Aabb3A::EMPTY;
            pair.iter().for_each(|p| cb.grow(p.center()));
            for bins in [2, 4, 9, 16] {
                let fast = two_split(pair[0], pair[1], &cb, bins);
                let binned = binned_split(&mut Bins::new(), 2, |i| pair[i], &cb, bins);
                assert_eq!(fast.as_ref().map(split_bits), binned.as_ref().map(split_bits), "pair {k}, {bins} bins");
            }
        }
    }
}
