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

use glam::Vec3;

use super::bvh::{Node, SahCosts};
use crate::geom::Aabb;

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

/// Builds a BVH over primitives given by their bounds and centroids.
/// Primitives with empty bounds must be filtered out by the caller.
pub fn build(bounds: &[Aabb], centroids: &[Vec3], settings: &BuildSettings) -> Built {
    debug_assert_eq!(bounds.len(), centroids.len());
    let mut order: Vec<u32> = (0..bounds.len() as u32).collect();
    if order.is_empty() {
        return Built { nodes: Vec::new(), order };
    }
    let ctx = Ctx { bounds, centroids, settings };
    let whole = ctx.node_bounds(&order);
    let nodes = ctx.subtree(&mut order, 0, 1, whole);
    Built { nodes, order }
}

struct Ctx<'a> {
    bounds: &'a [Aabb],
    centroids: &'a [Vec3],
    settings: &'a BuildSettings,
}

#[derive(Clone, Copy)]
pub(super) struct Bin {
    pub bounds: Aabb,
    pub count: usize,
}

/// A node's bounds and the bounds of its primitives' centroids.
type NodeBounds = (Aabb, Aabb);

impl Ctx<'_> {
    fn node_bounds(&self, prims: &[u32]) -> NodeBounds {
        let mut b = Aabb::EMPTY;
        let mut c = Aabb::EMPTY;
        for &p in prims {
            b = b.union(&self.bounds[p as usize]);
            c.grow(self.centroids[p as usize]);
        }
        (b, c)
    }

    /// Builds the subtree over `prims` (which start at `first` in the global
    /// order and have bounds `nb`); returns its nodes with the subtree root
    /// at index 0.
    fn subtree(&self, prims: &mut [u32], first: u32, depth: usize, nb: NodeBounds) -> Vec<Node> {
        if prims.len() <= PARALLEL_THRESHOLD {
            let mut nodes = Vec::with_capacity(2 * prims.len().div_ceil(2));
            nodes.push(Node::default_leaf());
            self.subdivide_serial(&mut nodes, 0, prims, first, depth, nb);
            return nodes;
        }
        let mut root = Node::default_leaf();
        root.set_bounds(&nb.0);
        let Some((mid, [lb, rb])) = self.choose_and_partition(prims, &nb, depth) else {
            root.left_first = first;
            root.count = prims.len() as u32;
            return vec![root];
        };
        let (lp, rp) = prims.split_at_mut(mid);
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

    fn subdivide_serial(
        &self,
        nodes: &mut Vec<Node>,
        index: usize,
        prims: &mut [u32],
        first: u32,
        depth: usize,
        nb: NodeBounds,
    ) {
        nodes[index].set_bounds(&nb.0);
        let Some((mid, [lb, rb])) = self.choose_and_partition(prims, &nb, depth) else {
            nodes[index].left_first = first;
            nodes[index].count = prims.len() as u32;
            return;
        };
        let left = nodes.len();
        nodes.push(Node::default_leaf());
        nodes.push(Node::default_leaf());
        nodes[index].left_first = left as u32;
        nodes[index].count = 0;
        let (lp, rp) = prims.split_at_mut(mid);
        self.subdivide_serial(nodes, left, lp, first, depth + 1, lb);
        self.subdivide_serial(nodes, left + 1, rp, first + mid as u32, depth + 1, rb);
    }

    /// Picks a split, or None for a leaf; partitions `prims` and returns the
    /// number that went left (always in 1..len) and both sides' bounds.
    fn choose_and_partition(
        &self,
        prims: &mut [u32],
        nb: &NodeBounds,
        depth: usize,
    ) -> Option<(usize, [NodeBounds; 2])> {
        let n = prims.len();
        if n <= 1 {
            return None;
        }
        let halves = |prims: &[u32]| {
            let (l, r) = prims.split_at(n / 2);
            Some((n / 2, [self.node_bounds(l), self.node_bounds(r)]))
        };
        if depth >= SAH_DEPTH_LIMIT {
            return if n > self.settings.max_leaf() { halves(prims) } else { None };
        }
        let (bounds, cbounds) = nb;
        let costs = self.settings.costs;
        let leaf_cost = costs.intersection * n as f32 * bounds.half_area();
        let bins = self.settings.bins_for(n);
        let prim = |i: usize| (self.bounds[prims[i] as usize], self.centroids[prims[i] as usize]);
        match best_object_split(n, prim, cbounds, bins) {
            Some(split) => {
                let split_cost = costs.traversal * bounds.half_area() + costs.intersection * split.cost;
                if split_cost >= leaf_cost && n <= self.settings.max_leaf() {
                    return None;
                }
                let (mid, lc, rc) = self.partition(prims, &split, bins);
                // A split that puts everything on one side cannot happen for
                // a bin boundary chosen between non-empty bins; guard anyway.
                if mid == 0 || mid == n {
                    return halves(prims);
                }
                Some((mid, [(split.left, lc), (split.right, rc)]))
            }
            None if n <= self.settings.max_leaf() => None,
            // All centroids coincide: half the primitives each way.
            None => halves(prims),
        }
    }

    /// Partitions `prims` in place by `split`; returns the number that went
    /// left and the centroid bounds of both sides (the sides' bounds are the
    /// split's, so no pass over the children is needed).
    fn partition(&self, prims: &mut [u32], split: &ObjectSplit, bins: usize) -> (usize, Aabb, Aabb) {
        let (mut lc, mut rc) = (Aabb::EMPTY, Aabb::EMPTY);
        let mut i = 0;
        for j in 0..prims.len() {
            let c = self.centroids[prims[j] as usize];
            if split.goes_left(c, bins) {
                lc.grow(c);
                prims.swap(i, j);
                i += 1;
            } else {
                rc.grow(c);
            }
        }
        (i, lc, rc)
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
    pub left: Aabb,
    pub right: Aabb,
}

impl ObjectSplit {
    /// Whether a primitive with centroid `c` goes left.
    #[inline]
    pub fn goes_left(&self, c: Vec3, bins: usize) -> bool {
        bin_of(c[self.axis], self.cmin, self.scale, bins) < self.bin
    }
}

/// The cheapest bin boundary over `n` primitives (`prim(i)` gives the
/// bounds and centroid of the i-th), or None when every centroid coincides.
pub(super) fn best_object_split(
    n: usize,
    prim: impl Fn(usize) -> (Aabb, Vec3),
    cbounds: &Aabb,
    bins: usize,
) -> Option<ObjectSplit> {
    let extent = cbounds.diagonal();
    let active = extent.to_array().map(|e| e > 0.0);
    let scale = Vec3::from_array([0, 1, 2].map(|a| if active[a] { bins as f32 / extent[a] } else { 0.0 }));
    // All axes binned in one pass over the primitives (a flat axis, scale
    // 0, fills bin 0 and is not swept).
    let mut binned = [[Bin { bounds: Aabb::EMPTY, count: 0 }; MAX_BINS]; 3];
    for i in 0..n {
        let (b, c) = prim(i);
        for axis in 0..3 {
            let slot = &mut binned[axis][bin_of(c[axis], cbounds.min[axis], scale[axis], bins)];
            slot.count += 1;
            slot.bounds = slot.bounds.union(&b);
        }
    }
    let mut best: Option<ObjectSplit> = None;
    for axis in (0..3).filter(|&a| active[a]) {
        let (cmin, scale, bin) = (cbounds.min[axis], scale[axis], &binned[axis]);
        // Sweep from the right to get suffix areas, then from the left.
        let mut right_bounds = [Aabb::EMPTY; MAX_BINS];
        let mut right_cost = [0f32; MAX_BINS];
        let mut acc = Aabb::EMPTY;
        let mut count = 0;
        for i in (1..bins).rev() {
            acc = acc.union(&bin[i].bounds);
            count += bin[i].count;
            right_bounds[i] = acc;
            right_cost[i] = acc.half_area() * count as f32;
        }
        let mut acc = Aabb::EMPTY;
        let mut count = 0;
        for i in 1..bins {
            acc = acc.union(&bin[i - 1].bounds);
            count += bin[i - 1].count;
            if count == 0 || count == n {
                continue;
            }
            let cost = acc.half_area() * count as f32 + right_cost[i];
            if best.as_ref().is_none_or(|b| cost < b.cost) {
                best = Some(ObjectSplit { cost, axis, bin: i, cmin, scale, left: acc, right: right_bounds[i] });
            }
        }
    }
    best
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
    use super::*;
    use crate::accel::bvh::{sah_cost, shape, validate};

    fn boxes(n: usize, seed: u64) -> (Vec<Aabb>, Vec<Vec3>) {
        let mut s = seed;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let b: Vec<Aabb> = (0..n)
            .map(|_| {
                let c = Vec3::new(next(), next(), next()) * 100.0;
                Aabb { min: c, max: c + Vec3::new(next(), next(), next()) }
            })
            .collect();
        let c = b.iter().map(Aabb::center).collect();
        (b, c)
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
            let (b, c) = boxes(n, 7 + n as u64);
            let built = build(&b, &c, &s);
            check(&built, &b, &s);
        }
    }

    #[test]
    fn same_tree_on_one_and_many_threads() {
        let (b, c) = boxes(50_000, 3);
        let s = BuildSettings::default();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let a = one.install(|| build(&b, &c, &s));
        let m = build(&b, &c, &s);
        assert_eq!(a.nodes, m.nodes);
        assert_eq!(a.order, m.order);
    }

    #[test]
    fn coincident_centroids_split_by_count_with_bounded_depth() {
        let b = vec![Aabb { min: Vec3::ZERO, max: Vec3::ONE }; 100_000];
        let c = vec![Vec3::splat(0.5); 100_000];
        let s = BuildSettings::default();
        let built = build(&b, &c, &s);
        check(&built, &b, &s);
        let (depth, _) = shape(&built.nodes);
        assert!(depth <= 20, "depth {depth}");
    }

    #[test]
    fn more_bins_never_hurt_much_and_cost_is_sane() {
        let (b, c) = boxes(20_000, 11);
        let c8 = sah_cost(&build(&b, &c, &BuildSettings::fast()).nodes, SahCosts::default());
        let c32 = sah_cost(&build(&b, &c, &BuildSettings::quality()).nodes, SahCosts::default());
        assert!(c32 <= c8 * 1.05, "{c32} vs {c8}");
        // Far better than one big leaf (cost = N).
        assert!(c32 < 20_000.0 / 50.0);
    }
}
