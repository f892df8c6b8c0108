//! An f64 bounding volume hierarchy for the reference, so that it can
//! answer every ray of a frame on scenes of 10^5 triangles (brute force
//! is ~10 ms per ray on Sponza).
//!
//! Written apart from `accel` like the rest of the reference: a binary
//! tree, binned SAH on centroids (Wald 2007, "On fast Construction of
//! SAH-based Bounding Volume Hierarchies"), slab tests in f64. A walk only
//! decides which items a query looks at; the answer is still the exact
//! test of every triangle it reaches. Boxes are grown at query time by a
//! margin that covers how far off its triangle an f32 test's hit can lie
//! (see [`margin`]). A triangle is a candidate only where the ray meets
//! its grown box, for the brute force too: an f32 test's t is a weighted
//! mean of the vertex depths, so it cannot report a hit outside it (only
//! the plane hit of a sliver seen edge-on can lie there).

use std::ops::ControlFlow;

use glam::DVec3;

use super::intersect::Ray64;

/// Leaves hold at most this many items.
const LEAF_SIZE: usize = 4;
/// SAH bins per axis.
const BINS: usize = 16;

#[derive(Clone, Copy, Debug)]
struct Node {
    lo: DVec3,
    hi: DVec3,
    /// Leaf: first item in `order`; inner: index of the second child (the
    /// first child follows the node).
    first: u32,
    /// Items in a leaf; 0 for an inner node.
    count: u32,
}

/// A binary BVH over boxes (triangles of a mesh, or instances).
#[derive(Clone, Debug, Default)]
pub struct Bvh64 {
    nodes: Vec<Node>,
    /// Item indices, leaf by leaf.
    order: Vec<u32>,
}

/// An axis-aligned box in f64.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Box64 {
    pub lo: DVec3,
    pub hi: DVec3,
}

impl Box64 {
    pub const EMPTY: Box64 = Box64 { lo: DVec3::INFINITY, hi: DVec3::NEG_INFINITY };

    pub fn of_points(points: &[DVec3]) -> Box64 {
        points.iter().fold(Box64::EMPTY, |b, &p| b.grow(p))
    }

    pub fn grow(self, p: DVec3) -> Box64 {
        Box64 { lo: self.lo.min(p), hi: self.hi.max(p) }
    }

    pub fn union(self, o: Box64) -> Box64 {
        Box64 { lo: self.lo.min(o.lo), hi: self.hi.max(o.hi) }
    }

    pub fn is_empty(&self) -> bool {
        !(self.lo.cmple(self.hi).all())
    }

    fn half_area(&self) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        let e = self.hi - self.lo;
        e.x * e.y + e.y * e.z + e.z * e.x
    }

    fn centroid(&self) -> DVec3 {
        (self.lo + self.hi) * 0.5
    }

    /// Largest coordinate magnitude.
    pub fn magnitude(&self) -> f64 {
        self.lo.abs().max(self.hi.abs()).max_element()
    }
}

/// How far a query grows every box: an f32 test's hit on a triangle can
/// lie off it by the error of its edge functions, ~8u times the distance
/// from the origin (`intersect::COORD_ERROR`), plus the instance
/// transform's input error; 2^-16 of the larger of the origin's and the
/// scene's magnitudes covers both with room to spare (up to condition
/// numbers of ~100 for instance transforms).
pub fn margin(origin: DVec3, scene_magnitude: f64) -> f64 {
    (origin.abs().max_element() + scene_magnitude) * (1.0 / 65536.0)
}

impl Bvh64 {
    /// A tree over `boxes` (empty boxes are left out).
    pub fn build(boxes: &[Box64]) -> Bvh64 {
        let mut items: Vec<u32> = (0..boxes.len() as u32).filter(|&i| !boxes[i as usize].is_empty()).collect();
        let mut bvh = Bvh64 { nodes: Vec::with_capacity(2 * items.len() / LEAF_SIZE + 1), order: Vec::new() };
        if !items.is_empty() {
            let n = items.len();
            bvh.split(boxes, &mut items, 0, n);
        }
        bvh.order = items;
        bvh
    }

    /// Builds the subtree over `items[start..start + len]`, returning its
    /// node index (the left child follows its parent; halving fallbacks
    /// keep the depth logarithmic).
    fn split(&mut self, boxes: &[Box64], items: &mut [u32], start: usize, len: usize) -> u32 {
        let node = self.push_node();
        let slice = &mut items[start..start + len];
        let bounds = slice.iter().fold(Box64::EMPTY, |b, &i| b.union(boxes[i as usize]));
        let mid = if len <= LEAF_SIZE { None } else { sah_split(boxes, slice, &bounds) };
        (self.nodes[node as usize].lo, self.nodes[node as usize].hi) = (bounds.lo, bounds.hi);
        match mid {
            None => {
                self.nodes[node as usize].first = start as u32;
                self.nodes[node as usize].count = len as u32;
            }
            Some(mid) => {
                self.split(boxes, items, start, mid);
                let right = self.split(boxes, items, start + mid, len - mid);
                self.nodes[node as usize].first = right;
            }
        }
        node
    }

    fn push_node(&mut self) -> u32 {
        self.nodes.push(Node { lo: DVec3::ZERO, hi: DVec3::ZERO, first: 0, count: 0 });
        (self.nodes.len() - 1) as u32
    }

    /// Visits the items whose boxes (grown by `grow`) the ray meets within
    /// [ray.tmin, limit()], nearer subtrees first; `limit` is read before
    /// each node (a closest-hit search shrinks it), `visit` may stop the walk.
    pub fn walk(
        &self,
        ray: &Ray64,
        grow: f64,
        mut limit: impl FnMut() -> f64,
        mut visit: impl FnMut(u32) -> ControlFlow<()>,
    ) {
        if self.nodes.is_empty() {
            return;
        }
        let inv = DVec3::ONE / ray.dir;
        let enter = |n: &Node, tmax: f64| slab(ray, inv, n.lo - grow, n.hi + grow, tmax);
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        if enter(&self.nodes[0], limit()).is_none() {
            return;
        }
        stack.push(0);
        while let Some(i) = stack.pop() {
            let n = &self.nodes[i as usize];
            let tmax = limit();
            if enter(n, tmax).is_none() {
                continue;
            }
            if n.count > 0 {
                for &item in &self.order[n.first as usize..(n.first + n.count) as usize] {
                    if visit(item).is_break() {
                        return;
                    }
                }
                continue;
            }
            let (a, b) = (i + 1, n.first);
            let (ta, tb) = (enter(&self.nodes[a as usize], tmax), enter(&self.nodes[b as usize], tmax));
            match (ta, tb) {
                (Some(x), Some(y)) => {
                    // Push the farther first so the nearer is walked first.
                    if x <= y {
                        stack.extend([b, a]);
                    } else {
                        stack.extend([a, b]);
                    }
                }
                (Some(_), None) => stack.push(a),
                (None, Some(_)) => stack.push(b),
                (None, None) => {}
            }
        }
    }
}

/// Whether the ray meets box `b` grown by `grow` within [tmin, tmax] (the
/// test every node of a walk passes).
pub fn meets(ray: &Ray64, b: &Box64, grow: f64, tmax: f64) -> bool {
    slab(ray, DVec3::ONE / ray.dir, b.lo - grow, b.hi + grow, tmax).is_some()
}

/// Entry distance of the ray into box [lo, hi] within [tmin, tmax], with
/// the interval widened by a relative 2^-20 (f64 slab rounding is ~2^-52
/// of it; triangle t errors are covered by the grown box).
fn slab(ray: &Ray64, inv: DVec3, lo: DVec3, hi: DVec3, tmax: f64) -> Option<f64> {
    let slack = |t: f64| t.abs() * (1.0 / 1048576.0);
    let (mut t0, mut t1) = (ray.tmin - slack(ray.tmin), tmax + slack(tmax));
    for k in 0..3 {
        let (o, d) = (ray.origin[k], ray.dir[k]);
        if d == 0.0 {
            if o < lo[k] || o > hi[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[k] - o) * inv[k], (hi[k] - o) * inv[k]);
        let (near, far) = if a <= b { (a, b) } else { (b, a) };
        t0 = t0.max(near);
        t1 = t1.min(far);
    }
    (t0 <= t1).then_some(t0)
}

/// The binned-SAH split of `items` (reordered in place): the number of
/// items going left, or None when a leaf is no worse (or nothing splits).
fn sah_split(boxes: &[Box64], items: &mut [u32], bounds: &Box64) -> Option<usize> {
    let cb = items.iter().fold(Box64::EMPTY, |b, &i| b.grow(boxes[i as usize].centroid()));
    let extent = cb.hi - cb.lo;
    let mut best: Option<(f64, usize, usize)> = None; // (cost, axis, first bin on the right)
    for axis in 0..3 {
        if !(extent[axis] > 0.0) {
            continue;
        }
        let bin_of = |c: f64| (((c - cb.lo[axis]) / extent[axis] * BINS as f64) as usize).min(BINS - 1);
        let mut bins = [(Box64::EMPTY, 0usize); BINS];
        for &i in items.iter() {
            let b = &boxes[i as usize];
            let k = bin_of(b.centroid()[axis]);
            bins[k] = (bins[k].0.union(*b), bins[k].1 + 1);
        }
        // Sweep from the right, then from the left.
        let mut right = [(0.0, 0usize); BINS];
        let (mut acc, mut count) = (Box64::EMPTY, 0);
        for k in (1..BINS).rev() {
            acc = acc.union(bins[k].0);
            count += bins[k].1;
            right[k] = (acc.half_area(), count);
        }
        let (mut acc, mut count) = (Box64::EMPTY, 0);
        for k in 0..BINS - 1 {
            acc = acc.union(bins[k].0);
            count += bins[k].1;
            let (ra, rc) = right[k + 1];
            if count == 0 || rc == 0 {
                continue;
            }
            let cost = acc.half_area() * count as f64 + ra * rc as f64;
            if best.is_none_or(|b| cost < b.0) {
                best = Some((cost, axis, k + 1));
            }
        }
    }
    // Leaf cost: one test per item over the parent's area (traversal cost 1
    // against an intersection cost of 1, as the reference tests exactly).
    let leaf = bounds.half_area() * items.len() as f64;
    let (cost, axis, split_bin) = match best {
        Some(b) => b,
        // All centroids coincide: halve the list so leaves stay small.
        None => return Some(items.len() / 2),
    };
    if cost >= leaf && items.len() <= 4 * LEAF_SIZE {
        return None;
    }
    let bin_of = |c: f64| (((c - cb.lo[axis]) / extent[axis] * BINS as f64) as usize).min(BINS - 1);
    let mut left = 0;
    for j in 0..items.len() {
        if bin_of(boxes[items[j] as usize].centroid()[axis]) < split_bin {
            items.swap(left, j);
            left += 1;
        }
    }
    if left == 0 || left == items.len() {
        return Some(items.len() / 2);
    }
    Some(left)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_boxes(n: usize) -> Vec<Box64> {
        (0..n)
            .map(|i| {
                let p = DVec3::new((i % 7) as f64, ((i / 7) % 5) as f64, (i / 35) as f64);
                Box64 { lo: p, hi: p + DVec3::splat(0.5) }
            })
            .collect()
    }

    #[test]
    fn every_item_is_in_one_leaf_and_inside_its_boxes() {
        let boxes = unit_boxes(300);
        let bvh = Bvh64::build(&boxes);
        let mut seen = bvh.order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..300).collect::<Vec<u32>>());
        // Each leaf's items lie inside the leaf box and every ancestor's.
        fn check(bvh: &Bvh64, boxes: &[Box64], i: u32, outer: Box64) {
            let n = bvh.nodes[i as usize];
            let b = Box64 { lo: n.lo, hi: n.hi };
            assert!(outer.lo.cmple(b.lo).all() && b.hi.cmple(outer.hi).all());
            if n.count > 0 {
                assert!(n.count as usize <= 4 * LEAF_SIZE);
                for &it in &bvh.order[n.first as usize..(n.first + n.count) as usize] {
                    let x = boxes[it as usize];
                    assert!(b.lo.cmple(x.lo).all() && x.hi.cmple(b.hi).all());
                }
            } else {
                check(bvh, boxes, i + 1, b);
                check(bvh, boxes, n.first, b);
            }
        }
        let root = bvh.nodes[0];
        check(&bvh, &boxes, 0, Box64 { lo: root.lo, hi: root.hi });
    }

    #[test]
    fn a_walk_visits_every_box_the_ray_meets() {
        let boxes = unit_boxes(300);
        let bvh = Bvh64::build(&boxes);
        let ray = Ray64 { origin: DVec3::new(-1.0, 0.25, 0.25), dir: DVec3::X, tmin: 0.0, tmax: f64::INFINITY };
        let mut hit = Vec::new();
        bvh.walk(
            &ray,
            0.0,
            || f64::INFINITY,
            |i| {
                hit.push(i);
                ControlFlow::Continue(())
            },
        );
        // The row y in [0, 0.5], z in [0, 0.5] (items 0..7), and no more
        // than the leaves they are in.
        assert!((0..7).all(|i| hit.contains(&i)), "{hit:?}");
        assert!(hit.len() <= 7 + 4 * LEAF_SIZE * 7, "{hit:?}");
        assert!(hit.iter().all(|&i| meets(&ray, &boxes[i as usize], 0.0, f64::INFINITY) || i >= 7));
        // The limit cuts the walk; nearer items come first.
        let mut first = None;
        bvh.walk(
            &ray,
            0.0,
            || 2.0,
            |i| {
                first.get_or_insert(i);
                ControlFlow::Continue(())
            },
        );
        assert_eq!(first, Some(0));
    }
}
