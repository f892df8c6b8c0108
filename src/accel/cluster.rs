//! Bottom-up TLAS builder by agglomerative clustering: Parallel
//! Locally-Ordered Clustering (PLOC; Meister & Bittner 2018, "Parallel
//! Locally-Ordered Clustering for Bounding Volume Hierarchy Construction").
//!
//! Walter et al. 2008 ("Fast agglomerative clustering for rendering",
//! lecture slide 49) merge two clusters when each is the other's best
//! match, the one whose union with it has the smallest surface area, and
//! find matches with a kd-tree. PLOC keeps that rule but applies it to all
//! clusters at once: sorted along a Morton curve, each cluster looks for
//! its best match among its `SEARCH_RADIUS` neighbours on each side, every
//! mutual pair merges (in parallel), and the merged list, still in curve
//! order, goes round again until one cluster is left.
//!
//! Leaves hold one primitive each (the TLAS's instances), and the result
//! has the binned builder's layout (`bvh::Node`, root at 0, children
//! after their parent, leaves left to right over `order`), so the wide
//! collapse, validation and traversal take either.

use glam::Vec3;
use rayon::prelude::*;

use super::build::{Built, MAX_DEPTH};
use super::bvh::Node;
use crate::geom::Aabb;

/// Neighbours searched on each side along the Morton curve (Meister and
/// Bittner's default). On the unit test's boxes 8 and 64 gave SAH costs
/// within 3% of 16's, neither better on both distributions.
pub const SEARCH_RADIUS: usize = 16;

/// Clusters below which a pass runs on one thread (rayon's split overhead
/// outweighs the search).
const PARALLEL_MIN: usize = 2048;

/// Builds a tree over primitives given by their (non-empty) bounds. None
/// when the clustered tree is deeper than the traversal stacks allow
/// (`MAX_DEPTH`; agglomeration has no depth bound, e.g. for exponentially
/// growing boxes): the caller then builds top-down.
pub fn build(bounds: &[Aabb]) -> Option<Built> {
    let n = bounds.len();
    if n == 0 {
        return Some(Built { nodes: Vec::new(), order: Vec::new() });
    }
    // Every cluster is a node of `tree`: the leaves first (primitive i at
    // i), then each merge appends one.
    let mut tree: Vec<Cluster> = bounds.iter().map(|&b| Cluster { bounds: b, children: None, depth: 1 }).collect();
    tree.reserve(n - 1);
    let mut live: Vec<u32> = morton_order(bounds);
    let mut best = Vec::with_capacity(n);
    while live.len() > 1 {
        let m = live.len();
        let boxes: Vec<Aabb> = live.iter().map(|&c| tree[c as usize].bounds).collect();
        (0..m).into_par_iter().with_min_len(PARALLEL_MIN).map(|i| best_match(&boxes, i)).collect_into_vec(&mut best);
        // Mutual best matches merge; the merged cluster takes the lower
        // position, so the list stays in curve order. The globally
        // cheapest pair (ties by position) is always mutual: every pass
        // merges at least once.
        let mut next = Vec::with_capacity(m);
        for i in 0..m {
            let j = best[i] as usize;
            if best[j] as usize != i {
                next.push(live[i]);
            } else if i < j {
                let depth = 1 + tree[live[i] as usize].depth.max(tree[live[j] as usize].depth);
                if depth > MAX_DEPTH {
                    return None;
                }
                tree.push(Cluster { bounds: boxes[i].union(&boxes[j]), children: Some([live[i], live[j]]), depth });
                next.push(tree.len() as u32 - 1);
            }
        }
        live = next;
    }
    Some(layout(&tree, live[0]))
}

struct Cluster {
    bounds: Aabb,
    children: Option<[u32; 2]>,
    /// Nodes on the longest path down to a leaf (a leaf: 1).
    depth: usize,
}

/// The neighbour within `SEARCH_RADIUS` whose union with cluster `i` has
/// the smallest surface area. Exact ties (coincident instances) go by a
/// hash of the pair: a strict order on pairs that both clusters of a pair
/// agree on, which matches tied clusters up at random (a fixed rule such
/// as "lowest positions" would merge one pair per pass into a chain).
fn best_match(boxes: &[Aabb], i: usize) -> u32 {
    let lo = i.saturating_sub(SEARCH_RADIUS);
    let hi = (i + SEARCH_RADIUS).min(boxes.len() - 1);
    let mut best = (f32::INFINITY, u64::MAX, u32::MAX);
    for j in (lo..=hi).filter(|&j| j != i) {
        let cost = boxes[i].union(&boxes[j]).half_area();
        // NaN (from infinite boxes) ranks with infinity.
        let key = (if cost.is_nan() { f32::INFINITY } else { cost }, pair_hash(i.min(j), i.max(j)), j as u32);
        if key.0 < best.0 || (key.0 == best.0 && key.1 < best.1) {
            best = key;
        }
    }
    best.2
}

/// SplitMix64's finaliser of the pair (a < b): distinct pairs, distinct keys.
fn pair_hash(a: usize, b: usize) -> u64 {
    let mut z = ((a as u64) << 32 | b as u64).wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Primitive indices sorted by the 63-bit Morton code of their centroids
/// in the centroids' bounds (ties by index, so the order is deterministic).
fn morton_order(bounds: &[Aabb]) -> Vec<u32> {
    let centroids: Vec<Vec3> = bounds.par_iter().with_min_len(PARALLEL_MIN).map(Aabb::center).collect();
    let mut cb = Aabb::EMPTY;
    for c in centroids.iter().filter(|c| c.is_finite()) {
        cb.grow(*c);
    }
    let scale = Vec3::splat(((1u32 << 21) - 1) as f32) / cb.diagonal();
    let mut keyed: Vec<(u64, u32)> = centroids
        .par_iter()
        .with_min_len(PARALLEL_MIN)
        .enumerate()
        .map(|(i, &c)| {
            // Saturating casts: NaN (a flat axis, an infinite box) goes to 0.
            let q = ((c - cb.min) * scale).to_array().map(|x| x.clamp(0.0, ((1u32 << 21) - 1) as f32) as u64);
            (spread(q[0]) | spread(q[1]) << 1 | spread(q[2]) << 2, i as u32)
        })
        .collect();
    keyed.par_sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// The 21 low bits of `x` moved to every third bit.
fn spread(x: u64) -> u64 {
    let mut x = x & 0x1f_ffff;
    x = (x | x << 32) & 0x1f_0000_0000_ffff;
    x = (x | x << 16) & 0x1f_0000_ff00_00ff;
    x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
    x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
    (x | x << 2) & 0x1249_2492_4924_9249
}

/// The clustered tree in the binned builder's node layout: depth first,
/// each node's two children side by side after it, leaves in left-to-right
/// order over `order`.
fn layout(tree: &[Cluster], root: u32) -> Built {
    let leaves = tree.iter().filter(|c| c.children.is_none()).count();
    let mut nodes = Vec::with_capacity(2 * leaves - 1);
    let mut order = Vec::with_capacity(leaves);
    nodes.push(Node::new(&tree[root as usize].bounds, 0, 0));
    // (cluster, its node): children pushed right first, so left is laid out first.
    let mut stack = vec![(root, 0usize)];
    while let Some((c, at)) = stack.pop() {
        match tree[c as usize].children {
            None => {
                nodes[at] = Node::new(&tree[c as usize].bounds, order.len() as u32, 1);
                order.push(c);
            }
            Some([l, r]) => {
                let first = nodes.len();
                nodes[at].left_first = first as u32;
                nodes.push(Node::new(&tree[l as usize].bounds, 0, 0));
                nodes.push(Node::new(&tree[r as usize].bounds, 0, 0));
                stack.push((r, first + 1));
                stack.push((l, first));
            }
        }
    }
    Built { nodes, order }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::build::{build as binned, BuildSettings};
    use crate::accel::bvh::{sah_cost, validate, SahCosts};

    fn boxes(n: usize, seed: u64, clustered: bool) -> Vec<Aabb> {
        let mut s = seed;
        let mut f = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let centres: Vec<Vec3> = (0..16).map(|_| Vec3::new(f(), f(), f()) * 1000.0).collect();
        (0..n)
            .map(|i| {
                let c = if clustered {
                    centres[i % 16] + (Vec3::new(f(), f(), f()) - 0.5) * 40.0
                } else {
                    Vec3::new(f(), f(), f()) * 1000.0
                };
                let h = Vec3::new(f(), f(), f()) * 3.0 + 0.1;
                Aabb { min: c - h, max: c + h }
            })
            .collect()
    }

    fn check(built: &Built, b: &[Aabb]) {
        validate(&built.nodes, b.len(), 1, |p| b[built.order[p] as usize]).unwrap();
        let mut order = built.order.clone();
        order.sort_unstable();
        assert!(order.iter().enumerate().all(|(i, &o)| o as usize == i), "the order is a permutation");
    }

    #[test]
    fn trees_are_valid_and_near_top_down_quality() {
        for clustered in [false, true] {
            for n in [1, 2, 3, 5, 100, 3000, 20_000] {
                let b = boxes(n, 5 + n as u64, clustered);
                let built = build(&b).unwrap();
                check(&built, &b);
                if n >= 100 {
                    let s = BuildSettings { max_leaf_size: 1, ..Default::default() };
                    let top_down = sah_cost(&binned(&b, &s).nodes, SahCosts::default());
                    let clustered_cost = sah_cost(&built.nodes, SahCosts::default());
                    // Measured: 0.97-1.05x the binned cost on clustered
                    // boxes, 1.14x on uniform ones (greedy merging of small
                    // sparse boxes is not what top-down SAH sweeps are bad at).
                    let limit = if clustered { 1.1 } else { 1.2 };
                    assert!(clustered_cost < top_down * limit, "n {n}: {clustered_cost} vs binned {top_down}");
                }
            }
        }
    }

    #[test]
    fn same_tree_on_one_and_many_threads() {
        let b = boxes(30_000, 9, true);
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let a = one.install(|| build(&b)).unwrap();
        let m = build(&b).unwrap();
        assert_eq!(a.nodes, m.nodes);
        assert_eq!(a.order, m.order);
    }

    #[test]
    fn coincident_infinite_and_flat_boxes() {
        let unit = Aabb { min: Vec3::ZERO, max: Vec3::ONE };
        check(&build(&vec![unit; 1000]).unwrap(), &vec![unit; 1000]);
        let mut b = boxes(200, 3, false);
        b[7] = Aabb { min: Vec3::NEG_INFINITY, max: Vec3::INFINITY };
        b[8] = Aabb { min: Vec3::new(0.0, f32::NEG_INFINITY, 0.0), max: Vec3::new(1.0, 1.0, f32::INFINITY) };
        check(&build(&b).unwrap(), &b);
        let flat: Vec<Aabb> =
            (0..100).map(|i| Aabb { min: Vec3::new(i as f32, 0.0, 0.0), max: Vec3::new(i as f32, 0.0, 0.0) }).collect();
        check(&build(&flat).unwrap(), &flat);
    }

    #[test]
    fn too_deep_a_tree_is_refused() {
        // Boxes growing by 1.5x nest: each merges with the cluster of all
        // smaller ones, a chain as deep as the input is long.
        let b: Vec<Aabb> = (0..100).map(|i| Aabb { min: Vec3::ZERO, max: Vec3::splat(1.5f32.powi(i)) }).collect();
        assert!(build(&b).is_none());
        assert!(build(&b[..40]).is_some());
    }
}
