//! The BVH node layout shared by the BLAS and the TLAS, and its statistics.

use std::time::Duration;

use super::build::MAX_DEPTH;
use crate::geom::Aabb;
use glam::Vec3;
use rayon::prelude::*;

/// A 32-byte BVH node (two per cache line). An interior node (`count == 0`)
/// has its children at `left_first` and `left_first + 1`; a leaf holds
/// `count` primitives starting at `left_first` in the reordered primitive array.
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C, align(32))]
pub struct Node {
    pub min: [f32; 3],
    pub left_first: u32,
    pub max: [f32; 3],
    pub count: u32,
}

const _: () = assert!(std::mem::size_of::<Node>() == 32);

impl Node {
    /// A node with box `b`: a leaf of `count` primitives from `left_first`,
    /// or (count 0) an interior node with children at `left_first`.
    pub fn new(b: &Aabb, left_first: u32, count: u32) -> Node {
        Node { min: b.min.into(), left_first, max: b.max.into(), count }
    }

    #[inline]
    pub fn is_leaf(&self) -> bool {
        self.count != 0
    }

    #[inline]
    pub fn bounds(&self) -> Aabb {
        Aabb { min: Vec3::from(self.min), max: Vec3::from(self.max) }
    }

    pub fn set_bounds(&mut self, b: &Aabb) {
        self.min = b.min.into();
        self.max = b.max.into();
    }
}

/// Builder statistics.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BvhStats {
    pub nodes: usize,
    pub leaves: usize,
    /// Longest root-to-leaf path, counted in nodes (a lone leaf: 1).
    pub depth: usize,
    /// Primitives the tree is over.
    pub primitives: usize,
    /// Primitive references in its leaves: more than `primitives` where
    /// spatial splits put a primitive in several leaves.
    pub references: usize,
    /// SAH cost, with node areas relative to the root's (see `sah_cost`).
    pub sah_cost: f32,
    /// `sah_cost` when the tree was built: a refit changes `sah_cost` (the
    /// boxes), not this, so their ratio measures how far the tree degraded.
    pub sah_cost_at_build: f32,
    /// The constants both costs were computed with.
    pub costs: SahCosts,
    pub build_time: Duration,
    /// Of `build_time`, the collapse to the 8-wide tree (`wide::Bvh8::collapse`).
    pub collapse_time: Duration,
}

/// Cost constants of the surface area heuristic.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SahCosts {
    pub traversal: f32,
    pub intersection: f32,
}

impl Default for SahCosts {
    fn default() -> Self {
        SahCosts { traversal: 1.0, intersection: 1.0 }
    }
}

/// The SAH cost of a tree: the sum over interior nodes of `traversal * A(n)`
/// and over leaves of `intersection * count * A(n)`, divided by `A(root)`.
pub fn sah_cost(nodes: &[Node], costs: SahCosts) -> f32 {
    let Some(root) = nodes.first() else { return 0.0 };
    let root_area = root.bounds().half_area();
    if root_area <= 0.0 {
        return 0.0;
    }
    let sum: f64 = reachable(nodes)
        .map(|n| {
            let a = n.bounds().half_area() as f64;
            if n.is_leaf() {
                costs.intersection as f64 * n.count as f64 * a
            } else {
                costs.traversal as f64 * a
            }
        })
        .sum();
    (sum / root_area as f64) as f32
}

/// Recomputes every box bottom-up for the same topology (a refit): a
/// leaf's box from `leaf_bounds(first, count)`, an interior node's from its
/// children. The builders put children after their parent (`validate`
/// checks it), so one sweep from the last node to the root sees every
/// child before its parent.
pub fn refit(nodes: &mut [Node], leaf_bounds: impl Fn(usize, usize) -> Aabb + Sync) {
    // Leaves (the bulk of the work) in parallel, then the interior sweep.
    nodes.par_iter_mut().with_min_len(1024).filter(|n| n.is_leaf()).for_each(|n| {
        n.set_bounds(&leaf_bounds(n.left_first as usize, n.count as usize));
    });
    for i in (0..nodes.len()).rev() {
        let n = nodes[i];
        if !n.is_leaf() {
            let l = n.left_first as usize;
            let b = nodes[l].bounds().union(&nodes[l + 1].bounds());
            nodes[i].set_bounds(&b);
        }
    }
}

/// Nodes reachable from the root (all of them, in a well-formed tree).
pub fn reachable(nodes: &[Node]) -> impl Iterator<Item = &Node> {
    let mut stack = if nodes.is_empty() { vec![] } else { vec![0u32] };
    std::iter::from_fn(move || {
        let i = stack.pop()?;
        let n = &nodes[i as usize];
        if !n.is_leaf() {
            stack.push(n.left_first + 1);
            stack.push(n.left_first);
        }
        Some(n)
    })
}

/// Checks the invariants every traversal relies on, for a binary tree whose
/// leaves index primitives `0..primitives` with boxes `primitive_bounds(i)`:
/// every node is reached from the root exactly once (no orphan, no shared
/// child), no box is empty, a node's box contains its children's boxes and
/// a leaf's box its primitives' boxes, every primitive is in exactly one
/// leaf of at most `max_leaf`, children come after their parent (what
/// `refit` relies on), and the depth fits the traversal stacks
/// (`build::MAX_DEPTH`). `Bvh8::validate` checks the collapsed tree.
pub fn validate(
    nodes: &[Node],
    primitives: usize,
    max_leaf: usize,
    primitive_bounds: impl Fn(usize) -> Aabb,
) -> Result<(), String> {
    if nodes.is_empty() {
        return if primitives == 0 { Ok(()) } else { Err(format!("no nodes over {primitives} primitives")) };
    }
    let mut covered = vec![0u8; primitives];
    let mut reached = vec![false; nodes.len()];
    let mut stack = vec![(0usize, 1usize)];
    while let Some((i, depth)) = stack.pop() {
        if std::mem::replace(&mut reached[i], true) {
            return Err(format!("node {i} reached twice"));
        }
        if depth > MAX_DEPTH {
            return Err(format!("node {i} at depth {depth} > MAX_DEPTH {MAX_DEPTH}"));
        }
        let n = &nodes[i];
        let b = n.bounds();
        if b.is_empty() {
            return Err(format!("node {i} has empty bounds {b:?}"));
        }
        if n.is_leaf() {
            let (first, end) = (n.left_first as usize, n.left_first as usize + n.count as usize);
            if n.count as usize > max_leaf {
                return Err(format!("leaf {i} holds {} > {max_leaf} primitives", n.count));
            }
            if end > primitives {
                return Err(format!("leaf {i} range {first}..{end} beyond {primitives} primitives"));
            }
            for (p, c) in covered.iter_mut().enumerate().take(end).skip(first) {
                *c = c.saturating_add(1);
                let pb = primitive_bounds(p);
                if !b.contains(&pb) {
                    return Err(format!("leaf {i} {b:?} does not contain primitive {p} {pb:?}"));
                }
            }
        } else {
            let l = n.left_first as usize;
            if l == 0 || l + 1 >= nodes.len() {
                return Err(format!("node {i} children {l},{} out of {} nodes", l + 1, nodes.len()));
            }
            if l <= i {
                return Err(format!("node {i} has its children at {l},{} before it", l + 1));
            }
            for c in [l, l + 1] {
                let cb = nodes[c].bounds();
                if !b.contains(&cb) {
                    return Err(format!("node {i} {b:?} does not contain child {c} {cb:?}"));
                }
                stack.push((c, depth + 1));
            }
        }
    }
    if let Some(i) = reached.iter().position(|r| !r) {
        return Err(format!("node {i} is unreachable"));
    }
    if let Some(p) = covered.iter().position(|&c| c != 1) {
        return Err(format!("primitive {p} is in {} leaves", covered[p]));
    }
    Ok(())
}

/// The reported statistics of a tree are those of its nodes (`stats.nodes`,
/// depth and leaves as `shape` counts them, the SAH cost bit for bit).
pub fn validate_stats(nodes: &[Node], stats: &BvhStats, costs: SahCosts) -> Result<(), String> {
    let (depth, leaves) = shape(nodes);
    if stats.costs != costs {
        return Err(format!("stats were computed with {:?}, not {costs:?}", stats.costs));
    }
    let sah = sah_cost(nodes, costs);
    if (stats.nodes, stats.depth, stats.leaves) != (nodes.len(), depth, leaves) {
        return Err(format!(
            "stats say {} nodes, depth {}, {} leaves; the tree has {}, {depth}, {leaves}",
            stats.nodes,
            stats.depth,
            stats.leaves,
            nodes.len()
        ));
    }
    if stats.sah_cost.to_bits() != sah.to_bits() {
        return Err(format!("stats say SAH cost {}, the tree's is {sah}", stats.sah_cost));
    }
    Ok(())
}

/// Depth and leaf count of a tree.
pub fn shape(nodes: &[Node]) -> (usize, usize) {
    if nodes.is_empty() {
        return (0, 0);
    }
    let (mut depth, mut leaves) = (0, 0);
    let mut stack = vec![(0u32, 1usize)];
    while let Some((i, d)) = stack.pop() {
        let n = &nodes[i as usize];
        depth = depth.max(d);
        if n.is_leaf() {
            leaves += 1;
        } else {
            stack.push((n.left_first, d + 1));
            stack.push((n.left_first + 1, d + 1));
        }
    }
    (depth, leaves)
}
