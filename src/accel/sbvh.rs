//! Spatial-split BVH builder (Stich, Friedrich, Dietrich 2009, "Spatial
//! Splits in Bounding Volume Hierarchies"; lecture slides 37-41).
//!
//! Top-down like the binned builder, over *references*: a triangle and the
//! box of the part of it a subtree is responsible for. At every node the
//! best binned object split is found first; where its two children overlap
//! by more than `alpha` times the root's surface area, a spatial split is
//! also tried: the node box is cut into equal slabs, every reference is
//! clipped into each slab it spans, and the cheapest plane by the SAH wins.
//! A reference that straddles the chosen plane is split in two, unless
//! putting it whole on one side is cheaper ("reference unsplitting").
//!
//! Clipping rounds outward, so a clipped box always contains its part of the
//! triangle: the union of a triangle's leaf boxes covers the triangle, which
//! is all the traversal needs. Leaves list triangle indices (duplicated
//! where a triangle was split), so the caller stores the original ids and
//! every reference of a triangle reports the same hit.

use glam::{DVec3, Vec3};

use super::build::{
    best_object_split, bin_of, Bins, BuildSettings, Built, MAX_BINS, PARALLEL_THRESHOLD, SAH_DEPTH_LIMIT,
};
use super::bvh::Node;
use crate::geom::{Aabb, Aabb3A};

/// A spatial-split bin: the clipped boxes of the references that enter it.
#[derive(Clone, Copy)]
struct Bin {
    bounds: Aabb,
    count: usize,
}

/// A triangle, or the part of it inside `bounds`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    pub bounds: Aabb,
    pub triangle: u32,
}

/// A built tree whose `order` may list a triangle several times, with the
/// clipped box of each of those references (same index as `order`).
pub struct SplitBuilt {
    pub built: Built,
    pub reference_bounds: Vec<Aabb>,
}

/// Builds an SBVH over non-degenerate triangles.
pub fn build(triangles: &[[Vec3; 3]], settings: &BuildSettings) -> SplitBuilt {
    let refs: Vec<Reference> = triangles
        .iter()
        .enumerate()
        .map(|(i, t)| Reference { bounds: Aabb::from_points(t), triangle: i as u32 })
        .collect();
    if refs.is_empty() {
        return SplitBuilt { built: Built { nodes: Vec::new(), order: Vec::new() }, reference_bounds: Vec::new() };
    }
    let root = union_of(&refs);
    let ctx = Ctx { triangles, settings, min_overlap: settings.split_alpha.max(0.0) * root.half_area() };
    let (nodes, refs) = ctx.subtree(refs, 1);
    SplitBuilt {
        built: Built { nodes, order: refs.iter().map(|r| r.triangle).collect() },
        reference_bounds: refs.iter().map(|r| r.bounds).collect(),
    }
}

struct Ctx<'a> {
    triangles: &'a [[Vec3; 3]],
    settings: &'a BuildSettings,
    /// Overlap area (half area) above which spatial splits are tried.
    min_overlap: f32,
}

/// A spatial split candidate: `plane` on `axis`, with the bounds and counts
/// the binning predicts for its sides.
struct SpatialSplit {
    cost: f32,
    axis: usize,
    plane: f32,
    left: Aabb,
    right: Aabb,
    left_count: usize,
    right_count: usize,
}

fn union_of(refs: &[Reference]) -> Aabb {
    refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds))
}

fn intersection(a: &Aabb, b: &Aabb) -> Aabb {
    Aabb { min: a.min.max(b.min), max: a.max.min(b.max) }
}

impl Ctx<'_> {
    /// Builds the subtree over `refs`; returns its nodes (root at 0, leaves
    /// indexing the returned references).
    fn subtree(&self, refs: Vec<Reference>, depth: usize) -> (Vec<Node>, Vec<Reference>) {
        if refs.len() <= PARALLEL_THRESHOLD {
            let mut nodes = vec![leaf(0, 0)];
            let mut out = Vec::with_capacity(refs.len() * 5 / 4);
            self.subdivide_serial(&mut nodes, &mut out, 0, refs, depth);
            return (nodes, out);
        }
        let bounds = union_of(&refs);
        let (l, r) = match self.split(refs, &bounds, depth) {
            Ok(sides) => sides,
            Err(refs) => {
                let mut root = leaf(0, refs.len() as u32);
                root.set_bounds(&bounds);
                return (vec![root], refs);
            }
        };
        let ((left, lrefs), (right, rrefs)) = rayon::join(|| self.subtree(l, depth + 1), || self.subtree(r, depth + 1));
        // Stitch: [root, left root, right root, rest of left, rest of right];
        // the right subtree's leaves move past the left's references.
        let mut root = leaf(0, 0);
        root.set_bounds(&bounds);
        root.left_first = 1;
        let mut nodes = Vec::with_capacity(1 + left.len() + right.len());
        nodes.push(root);
        let (left_shift, right_shift, right_refs) = (2u32, 1 + left.len() as u32, lrefs.len() as u32);
        let remap = |mut n: Node, shift: u32, ref_shift: u32| {
            n.left_first += if n.is_leaf() { ref_shift } else { shift };
            n
        };
        nodes.push(remap(left[0], left_shift, 0));
        nodes.push(remap(right[0], right_shift, right_refs));
        nodes.extend(left[1..].iter().map(|&n| remap(n, left_shift, 0)));
        nodes.extend(right[1..].iter().map(|&n| remap(n, right_shift, right_refs)));
        let mut refs = lrefs;
        refs.extend(rrefs);
        (nodes, refs)
    }

    fn subdivide_serial(
        &self,
        nodes: &mut Vec<Node>,
        out: &mut Vec<Reference>,
        index: usize,
        refs: Vec<Reference>,
        depth: usize,
    ) {
        let bounds = union_of(&refs);
        nodes[index].set_bounds(&bounds);
        match self.split(refs, &bounds, depth) {
            Err(refs) => {
                nodes[index].left_first = out.len() as u32;
                nodes[index].count = refs.len() as u32;
                out.extend(refs);
            }
            Ok((l, r)) => {
                let left = nodes.len();
                nodes.push(leaf(0, 0));
                nodes.push(leaf(0, 0));
                nodes[index].left_first = left as u32;
                nodes[index].count = 0;
                self.subdivide_serial(nodes, out, left, l, depth + 1);
                self.subdivide_serial(nodes, out, left + 1, r, depth + 1);
            }
        }
    }

    /// The two sides of the cheapest split, or the references back when the
    /// node should be a leaf. Each side is non-empty and smaller than the node.
    #[allow(clippy::type_complexity)]
    fn split(
        &self,
        refs: Vec<Reference>,
        bounds: &Aabb,
        depth: usize,
    ) -> Result<(Vec<Reference>, Vec<Reference>), Vec<Reference>> {
        let n = refs.len();
        let max_leaf = self.settings.max_leaf();
        if n <= 1 {
            return Err(refs);
        }
        if depth >= SAH_DEPTH_LIMIT {
            // As the binned builder: past the SAH depth, split by count.
            return if n > max_leaf { Ok(halves(refs)) } else { Err(refs) };
        }
        let bins = self.settings.bins();
        let mut cbounds = Aabb3A::EMPTY;
        for r in &refs {
            cbounds.grow(Aabb3A::from(&r.bounds).center());
        }
        let object = best_object_split(&mut Bins::new(), n, |i| Aabb3A::from(&refs[i].bounds), &cbounds, bins);
        let overlap =
            object.as_ref().map_or(f32::INFINITY, |o| intersection(&o.left.into(), &o.right.into()).half_area());
        let spatial = if overlap > self.min_overlap { self.best_spatial_split(&refs, bounds) } else { None };
        let costs = self.settings.costs;
        let area = bounds.half_area();
        let leaf_cost = costs.intersection * n as f32 * area;
        let object_cost = object.as_ref().map_or(f32::INFINITY, |o| o.cost);
        let best = spatial.as_ref().map_or(object_cost, |s| s.cost.min(object_cost));
        if best.is_finite() && costs.traversal * area + costs.intersection * best >= leaf_cost && n <= max_leaf {
            return Err(refs);
        }
        let refs = match spatial {
            Some(s) if s.cost < object_cost => match self.partition_spatial(refs, &s) {
                Ok(sides) => return Ok(sides),
                Err(refs) => refs,
            },
            _ => refs,
        };
        match object {
            Some(o) => {
                let (l, r): (Vec<Reference>, Vec<Reference>) =
                    refs.into_iter().partition(|r| o.goes_left(Aabb3A::from(&r.bounds).center()));
                // A boundary between non-empty bins never leaves a side empty.
                debug_assert!(!l.is_empty() && !r.is_empty());
                Ok((l, r))
            }
            None if n <= max_leaf => Err(refs),
            // Every centroid coincides: half the references each way.
            None => Ok(halves(refs)),
        }
    }

    /// Bins the node box into equal slabs on each axis, clipping every
    /// reference into the slabs it spans; the cheapest slab boundary whose
    /// sides are both non-empty and smaller than the node.
    fn best_spatial_split(&self, refs: &[Reference], bounds: &Aabb) -> Option<SpatialSplit> {
        let bins = self.settings.bins();
        let n = refs.len();
        let extent = bounds.diagonal();
        let mut best: Option<SpatialSplit> = None;
        for axis in 0..3 {
            if !(extent[axis] > 0.0) {
                continue;
            }
            let (lo, scale) = (bounds.min[axis], bins as f32 / extent[axis]);
            let planes = slab_planes(bounds, axis, bins);
            let mut bin = [Bin { bounds: Aabb::EMPTY, count: 0 }; MAX_BINS];
            // Entries are counted in `bin[..].count`, exits here.
            let mut exits = [0usize; MAX_BINS];
            for r in refs {
                let first = bin_of(r.bounds.min[axis], lo, scale, bins);
                let last = bin_of(r.bounds.max[axis], lo, scale, bins).max(first);
                bin[first].count += 1;
                exits[last] += 1;
                if first == last {
                    bin[first].bounds = bin[first].bounds.union(&r.bounds);
                    continue;
                }
                let tri = &self.triangles[r.triangle as usize];
                for (b, slot) in bin.iter_mut().enumerate().take(last + 1).skip(first) {
                    // Only an estimate of the cost: plain f32 is enough here.
                    let part = clip_with(tri, &r.bounds, axis, planes[b], planes[b + 1], edge_point_estimate);
                    slot.bounds = slot.bounds.union(&part);
                }
            }
            let mut right_bounds = [Aabb::EMPTY; MAX_BINS];
            let mut right_count = [0usize; MAX_BINS];
            let (mut acc, mut count) = (Aabb::EMPTY, 0);
            for i in (1..bins).rev() {
                acc = acc.union(&bin[i].bounds);
                count += exits[i];
                right_bounds[i] = acc;
                right_count[i] = count;
            }
            let (mut acc, mut count) = (Aabb::EMPTY, 0);
            for i in 1..bins {
                acc = acc.union(&bin[i - 1].bounds);
                count += bin[i - 1].count;
                let rc = right_count[i];
                if count == 0 || rc == 0 || count >= n || rc >= n {
                    continue;
                }
                let cost = acc.half_area() * count as f32 + right_bounds[i].half_area() * rc as f32;
                if best.as_ref().is_none_or(|b| cost < b.cost) {
                    best = Some(SpatialSplit {
                        cost,
                        axis,
                        plane: planes[i],
                        left: acc,
                        right: right_bounds[i],
                        left_count: count,
                        right_count: rc,
                    });
                }
            }
        }
        best
    }

    /// Sends each reference to the side of `s.plane` it lies on; one that
    /// straddles the plane is clipped into both, or kept whole on one side
    /// when that is cheaper by the SAH (Stich et al. 2009, section 4.4).
    /// Gives the references back when a side would be empty or as large as
    /// the node (then the object split is used).
    #[allow(clippy::type_complexity)]
    fn partition_spatial(
        &self,
        refs: Vec<Reference>,
        s: &SpatialSplit,
    ) -> Result<(Vec<Reference>, Vec<Reference>), Vec<Reference>> {
        let (axis, plane) = (s.axis, s.plane);
        let (mut lb, mut rb) = (s.left, s.right);
        let (mut nl, mut nr) = (s.left_count as f32, s.right_count as f32);
        let mut left = Vec::with_capacity(s.left_count);
        let mut right = Vec::with_capacity(s.right_count);
        for r in &refs {
            if r.bounds.max[axis] <= plane {
                left.push(*r);
                continue;
            }
            if r.bounds.min[axis] >= plane {
                right.push(*r);
                continue;
            }
            let split_cost = lb.half_area() * nl + rb.half_area() * nr;
            let whole_left = lb.union(&r.bounds);
            let whole_right = rb.union(&r.bounds);
            let left_cost = whole_left.half_area() * nl + rb.half_area() * (nr - 1.0);
            let right_cost = lb.half_area() * (nl - 1.0) + whole_right.half_area() * nr;
            if left_cost < split_cost && left_cost <= right_cost {
                left.push(*r);
                lb = whole_left;
                nr -= 1.0;
            } else if right_cost < split_cost {
                right.push(*r);
                rb = whole_right;
                nl -= 1.0;
            } else {
                let tri = &self.triangles[r.triangle as usize];
                let l = clip(tri, &r.bounds, axis, r.bounds.min[axis], plane);
                let h = clip(tri, &r.bounds, axis, plane, r.bounds.max[axis]);
                // An empty part holds none of the triangle (the box is a
                // superset of the part): that side needs no reference.
                if !l.is_empty() {
                    left.push(Reference { bounds: l, triangle: r.triangle });
                }
                if !h.is_empty() {
                    right.push(Reference { bounds: h, triangle: r.triangle });
                }
            }
        }
        let n = refs.len();
        if left.is_empty() || right.is_empty() || left.len() >= n || right.len() >= n {
            return Err(refs);
        }
        Ok((left, right))
    }
}

/// Boundaries of `bins` equal slabs of `bounds` on `axis`: `bins + 1`
/// values from `min` to `max` exactly, non-decreasing.
fn slab_planes(bounds: &Aabb, axis: usize, bins: usize) -> [f32; MAX_BINS + 1] {
    let (lo, hi) = (bounds.min[axis], bounds.max[axis]);
    let mut planes = [hi; MAX_BINS + 1];
    for (i, p) in planes.iter_mut().enumerate().take(bins) {
        *p = (lo + (hi - lo) * (i as f32 / bins as f32)).clamp(lo, hi);
    }
    planes[0] = lo;
    for i in 1..=bins {
        planes[i] = planes[i].max(planes[i - 1]);
    }
    planes
}

/// Bounds of the part of triangle `tri` inside `within` and the slab
/// `lo <= x[axis] <= hi`, rounded outward: the result contains every point
/// of that part (it may be empty when the part is).
pub fn clip(tri: &[Vec3; 3], within: &Aabb, axis: usize, lo: f32, hi: f32) -> Aabb {
    clip_with(tri, within, axis, lo, hi, edge_point)
}

/// `clip` with the given edge/plane crossing (bounds below and above it).
#[inline(always)]
fn clip_with(
    tri: &[Vec3; 3],
    within: &Aabb,
    axis: usize,
    lo: f32,
    hi: f32,
    edge_point: impl Fn(Vec3, Vec3, usize, f32) -> (Vec3, Vec3),
) -> Aabb {
    let mut b = Aabb::EMPTY;
    for k in 0..3 {
        let (a, c) = (tri[k], tri[(k + 1) % 3]);
        if (lo..=hi).contains(&a[axis]) {
            b.grow(a);
        }
        // Where the edge crosses a slab plane strictly between its ends.
        for p in [lo, hi] {
            if (a[axis] < p && p < c[axis]) || (c[axis] < p && p < a[axis]) {
                let (lower, upper) = edge_point(a, c, axis, p);
                b.grow(lower);
                b.grow(upper);
            }
        }
    }
    let mut b = intersection(&b, within);
    b.min[axis] = b.min[axis].max(lo);
    b.max[axis] = b.max[axis].min(hi);
    b
}

/// The point where segment `a..c` meets the plane `x[axis] = p`, as f32
/// bounds below and above it: computed in f64 (error below 2^-50 of the
/// coordinates' magnitude, far under an f32 ulp) and rounded outward.
fn edge_point(a: Vec3, c: Vec3, axis: usize, p: f32) -> (Vec3, Vec3) {
    let (a64, c64) = (a.as_dvec3(), c.as_dvec3());
    let t = (f64::from(p) - a64[axis]) / (c64[axis] - a64[axis]);
    let x = a64 + (c64 - a64) * t;
    let err = (a64.abs() + c64.abs()) * f64::powi(2.0, -50);
    let (mut lower, mut upper) = (round_down(x - err), round_up(x + err));
    lower[axis] = p;
    upper[axis] = p;
    (lower, upper)
}

/// The crossing in f32, unrounded: for cost estimates only.
#[inline(always)]
fn edge_point_estimate(a: Vec3, c: Vec3, axis: usize, p: f32) -> (Vec3, Vec3) {
    let mut x = a + (c - a) * ((p - a[axis]) / (c[axis] - a[axis]));
    x[axis] = p;
    (x, x)
}

fn round_down(x: DVec3) -> Vec3 {
    let f = x.as_vec3();
    Vec3::from_array(std::array::from_fn(|i| if f64::from(f[i]) > x[i] { f[i].next_down() } else { f[i] }))
}

fn round_up(x: DVec3) -> Vec3 {
    let f = x.as_vec3();
    Vec3::from_array(std::array::from_fn(|i| if f64::from(f[i]) < x[i] { f[i].next_up() } else { f[i] }))
}

fn halves(mut refs: Vec<Reference>) -> (Vec<Reference>, Vec<Reference>) {
    let r = refs.split_off(refs.len() / 2);
    (refs, r)
}

fn leaf(first: u32, count: u32) -> Node {
    Node { min: [0.0; 3], left_first: first, max: [0.0; 3], count }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::build::Builder;
    use crate::accel::bvh::{reachable, sah_cost, SahCosts};

    fn rng(seed: u64) -> impl FnMut() -> f32 {
        let mut s = seed;
        move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    /// Long thin triangles at random angles (the case spatial splits are for)
    /// mixed with small ones.
    fn triangles(n: usize, seed: u64) -> Vec<[Vec3; 3]> {
        let mut f = rng(seed);
        (0..n)
            .map(|i| {
                let c = Vec3::new(f(), f(), f()) * 100.0;
                let size = if i % 4 == 0 { 60.0 } else { 2.0 };
                let d = (Vec3::new(f(), f(), f()) - 0.5) * size;
                let e = (Vec3::new(f(), f(), f()) - 0.5) * 0.5;
                [c, c + d, c + d * 0.5 + e]
            })
            .collect()
    }

    fn settings() -> BuildSettings {
        BuildSettings::default().with_builder(Builder::Sbvh)
    }

    /// Tree invariants plus: each clipped reference box lies inside its
    /// triangle's box and its leaf's box, and points sampled over every
    /// triangle each lie in some leaf box referencing that triangle.
    fn check(sb: &SplitBuilt, tris: &[[Vec3; 3]], s: &BuildSettings) {
        let (nodes, order) = (&sb.built.nodes, &sb.built.order);
        assert_eq!(order.len(), sb.reference_bounds.len());
        assert_eq!(reachable(nodes).count(), nodes.len(), "no orphan nodes");
        let mut leaves_of = vec![Vec::new(); tris.len()];
        for n in reachable(nodes) {
            let nb = n.bounds();
            if !n.is_leaf() {
                assert!(nb.contains(&nodes[n.left_first as usize].bounds()));
                assert!(nb.contains(&nodes[n.left_first as usize + 1].bounds()));
                continue;
            }
            assert!(n.count as usize <= s.max_leaf());
            let range = n.left_first as usize..(n.left_first + n.count) as usize;
            for (&t, &rb) in order[range.clone()].iter().zip(&sb.reference_bounds[range]) {
                let t = t as usize;
                assert!(!rb.is_empty());
                assert!(Aabb::from_points(&tris[t]).contains(&rb), "reference of {t} outside its triangle");
                assert!(nb.contains(&rb), "reference of {t} outside its leaf");
                leaves_of[t].push(nb);
            }
        }
        for (t, tri) in tris.iter().enumerate() {
            assert!(!leaves_of[t].is_empty(), "triangle {t} unreachable");
            for i in 0..=8 {
                for j in 0..=8 - i {
                    let (u, v) = (i as f32 / 8.0, j as f32 / 8.0);
                    let p = tri[0] * (1.0 - u - v) + tri[1] * u + tri[2] * v;
                    // The sample's own rounding: a box may only miss it by that.
                    let e = p.abs() * 4.0 * f32::EPSILON;
                    let covered = leaves_of[t].iter().any(|b| {
                        let g = Aabb { min: b.min - e, max: b.max + e };
                        g.contains(&Aabb { min: p, max: p })
                    });
                    assert!(covered, "point {p} of triangle {t} is in none of its leaves");
                }
            }
        }
    }

    #[test]
    fn references_cover_every_triangle_inside_their_nodes() {
        let s = settings();
        for n in [1, 2, 3, 17, 1000, 20_000] {
            let tris = triangles(n, 5 + n as u64);
            check(&build(&tris, &s), &tris, &s);
        }
    }

    #[test]
    fn splits_long_triangles_and_lowers_the_sah_cost() {
        let tris = triangles(20_000, 9);
        let s = settings();
        let sb = build(&tris, &s);
        assert!(sb.built.order.len() > tris.len(), "some triangles were split");
        let bounds: Vec<Aabb> = tris.iter().map(|t| Aabb::from_points(t)).collect();
        let binned = crate::accel::build::build(&bounds, &s);
        let (c_sbvh, c_binned) =
            (sah_cost(&sb.built.nodes, SahCosts::default()), sah_cost(&binned.nodes, SahCosts::default()));
        assert!(c_sbvh < c_binned * 0.9, "SBVH {c_sbvh} vs binned {c_binned}");
        // Alpha = 1 allows no spatial split: each triangle exactly once.
        let none = build(&tris, &BuildSettings { split_alpha: 1.0, ..s });
        let mut order = none.built.order.clone();
        order.sort_unstable();
        assert_eq!(order, (0..tris.len() as u32).collect::<Vec<_>>());
    }

    #[test]
    fn same_tree_on_one_and_many_threads() {
        let tris = triangles(30_000, 3);
        let s = settings();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let a = one.install(|| build(&tris, &s));
        let m = build(&tris, &s);
        assert_eq!(a.built.nodes, m.built.nodes);
        assert_eq!(a.built.order, m.built.order);
        assert_eq!(a.reference_bounds, m.reference_bounds);
    }

    #[test]
    fn clipping_rounds_outward() {
        // An edge whose plane crossing is not representable in f32.
        let tri = [Vec3::new(0.0, 0.1, 0.3), Vec3::new(3.0, 1.7, -0.9), Vec3::new(0.0, 2.9, 0.7)];
        let all = Aabb::from_points(&tri);
        for p in [0.1f32, 0.7, 1.3, 2.9] {
            let l = clip(&tri, &all, 0, 0.0, p);
            let r = clip(&tri, &all, 0, p, 3.0);
            assert!(l.max.x == p && r.min.x == p);
            // The exact crossing of edge 0-1 and edge 1-2, in f64.
            for (a, c) in [(tri[0], tri[1]), (tri[1], tri[2])] {
                let (a, c) = (a.as_dvec3(), c.as_dvec3());
                let t = (f64::from(p) - a.x) / (c.x - a.x);
                let x = a + (c - a) * t;
                for b in [l, r] {
                    assert!(b.min.as_dvec3().cmple(x).all() && b.max.as_dvec3().cmpge(x).all(), "{x} outside {b:?}");
                }
            }
        }
        // A slab the triangle misses (but its box does not) clips to nothing.
        let diagonal = [Vec3::ZERO, Vec3::new(1.0, 1.0, 0.0), Vec3::new(1.0, 1.0, 0.001)];
        let within = Aabb { min: Vec3::new(0.0, 0.8, -1.0), max: Vec3::new(0.2, 1.0, 1.0) };
        assert!(clip(&diagonal, &within, 0, 0.0, 0.2).is_empty());
    }
}
