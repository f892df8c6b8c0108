//! The 8-wide BVH that single-ray traversal walks: collapsed once from the
//! binary tree a builder made (binned SAH or SBVH), so its boxes are the
//! binary tree's boxes and its leaves the binary tree's leaves.
//!
//! A node holds up to eight children, their boxes stored as structure of
//! arrays so that one ray is tested against all of them in one SIMD
//! operation per slab plane (as Embree's BVH8 and tinybvh's BVH8_CPU do).
//! The collapse opens, while a node has fewer than eight children, the
//! interior child with the largest surface area: under the SAH the child
//! most likely to be entered is the one whose test is most worth merging
//! into its parent's (Wald et al. 2008, "Getting rid of packets"; the same
//! greedy rule as Embree's wide builders).

use glam::Vec3;
use rayon::prelude::*;

use super::bvh::Node;
use crate::geom::Aabb;

/// Children per wide node.
pub const WIDTH: usize = 8;

/// A reference to a child: an interior node, a leaf, or nothing.
///
/// Encoded in 32 bits: `EMPTY`; bit 31 set for a leaf, with its first
/// primitive in bits 0..27 and `count - 1` in bits 27..31; else the index
/// of an interior node.
#[derive(Clone, Copy, Debug, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(transparent)]
pub struct ChildRef(pub u32);

const LEAF_BIT: u32 = 1 << 31;
const FIRST_BITS: u32 = 27;
/// Most primitives a wide leaf can hold (the builders' leaves hold at most 16).
pub const MAX_LEAF: u32 = 16;
/// Most primitives a wide BVH can index.
pub const MAX_PRIMITIVES: u32 = 1 << FIRST_BITS;

impl ChildRef {
    pub const EMPTY: ChildRef = ChildRef(u32::MAX);

    #[inline(always)]
    pub fn node(index: u32) -> ChildRef {
        debug_assert!(index & LEAF_BIT == 0);
        ChildRef(index)
    }

    #[inline(always)]
    pub fn leaf(first: u32, count: u32) -> ChildRef {
        assert!((1..=MAX_LEAF).contains(&count) && first < MAX_PRIMITIVES, "leaf {first}+{count} not encodable");
        ChildRef(LEAF_BIT | ((count - 1) << FIRST_BITS) | first)
    }

    #[inline(always)]
    pub fn is_leaf(self) -> bool {
        self.0 & LEAF_BIT != 0
    }

    /// (first, count) of a leaf.
    #[inline(always)]
    pub fn range(self) -> (u32, u32) {
        (self.0 & (MAX_PRIMITIVES - 1), ((self.0 & !LEAF_BIT) >> FIRST_BITS) + 1)
    }

    #[inline(always)]
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// A wide node: eight child boxes as structure of arrays, and the children.
/// 224 bytes, aligned to the 64-byte cache line (256 bytes with padding).
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C, align(64))]
pub struct Node8 {
    /// `bounds[2 * axis]` are the children's minima on `axis`,
    /// `bounds[2 * axis + 1]` their maxima. Empty slots hold an empty box.
    pub bounds: [[f32; WIDTH]; 6],
    pub children: [ChildRef; WIDTH],
    /// Bit k set when slot k holds a child.
    pub occupied: u32,
    pub _pad: [u32; 7],
}

const _: () = assert!(std::mem::size_of::<Node8>() == 256);

impl Node8 {
    fn empty() -> Node8 {
        let mut bounds = [[0.0; WIDTH]; 6];
        for axis in 0..3 {
            bounds[2 * axis] = [f32::INFINITY; WIDTH];
            bounds[2 * axis + 1] = [f32::NEG_INFINITY; WIDTH];
        }
        Node8 { bounds, children: [ChildRef::EMPTY; WIDTH], occupied: 0, _pad: [0; 7] }
    }

    /// The box of child slot `k`.
    pub fn child_bounds(&self, k: usize) -> Aabb {
        let b = &self.bounds;
        Aabb { min: Vec3::new(b[0][k], b[2][k], b[4][k]), max: Vec3::new(b[1][k], b[3][k], b[5][k]) }
    }

    fn set_child(&mut self, k: usize, bounds: &Aabb, child: ChildRef) {
        for axis in 0..3 {
            self.bounds[2 * axis][k] = bounds.min[axis];
            self.bounds[2 * axis + 1][k] = bounds.max[axis];
        }
        self.children[k] = child;
        self.occupied |= 1 << k;
    }
}

/// An 8-wide BVH. `root` is the whole tree: a lone leaf when the binary tree
/// is one leaf, else node 0. An empty tree has `root == EMPTY`.
#[derive(Clone, Debug, Default)]
pub struct Bvh8 {
    pub nodes: Vec<Node8>,
    pub root: Option<(ChildRef, Aabb)>,
    /// The binary node each occupied slot was collapsed from (`u32::MAX`
    /// for an empty slot): a refit copies the refitted binary boxes into
    /// the same slots (`refit`), so the wide topology stays as collapsed.
    /// Kept apart from `nodes` so that traversal does not load it.
    pub sources: Vec<[u32; WIDTH]>,
}

impl Bvh8 {
    /// Collapses a binary tree (root at 0, see `bvh::Node`) into wide nodes.
    pub fn collapse(binary: &[Node]) -> Bvh8 {
        let Some(root) = binary.first() else { return Bvh8::default() };
        if root.is_leaf() {
            return Bvh8 {
                nodes: Vec::new(),
                root: Some((ChildRef::leaf(root.left_first, root.count), root.bounds())),
                sources: Vec::new(),
            };
        }
        // Sponza and the default scene collapse to a wide node per 6-7
        // binary nodes: reserving one per 4 spares regrowing (and copying)
        // the arrays, which was 30% of the collapse's instructions.
        let mut nodes = Vec::with_capacity(binary.len() / 4 + 1);
        let mut sources = Vec::with_capacity(binary.len() / 4 + 1);
        nodes.push(Node8::empty());
        sources.push([u32::MAX; WIDTH]);
        // (wide node to fill, binary interior node whose children go into it)
        let mut todo = vec![(0usize, 0u32)];
        while let Some((wide, b)) = todo.pop() {
            let n = &binary[b as usize];
            // The binary nodes that become this node's children, and their
            // areas (computed once each, not at every comparison).
            let mut slots = Slots { nodes: [0; WIDTH], areas: [0.0; WIDTH], len: 0 };
            slots.push(binary, n.left_first);
            slots.push(binary, n.left_first + 1);
            while slots.len < WIDTH {
                // Open the interior child of largest area (the last of equals).
                let widest = (0..slots.len).filter(|&k| !binary[slots.nodes[k] as usize].is_leaf()).reduce(|w, k| {
                    if slots.areas[k].total_cmp(&slots.areas[w]).is_ge() {
                        k
                    } else {
                        w
                    }
                });
                let Some(k) = widest else { break };
                let cn = &binary[slots.swap_remove(k) as usize];
                slots.push(binary, cn.left_first);
                slots.push(binary, cn.left_first + 1);
            }
            let slots = &mut slots.nodes[..slots.len];
            // Keep the binary tree's left-to-right order: leaves then cover
            // the primitive array in order, which `validate` relies on.
            slots.sort_unstable();
            for (k, &c) in slots.iter().enumerate() {
                let cn = &binary[c as usize];
                let child = if cn.is_leaf() {
                    ChildRef::leaf(cn.left_first, cn.count)
                } else {
                    nodes.push(Node8::empty());
                    sources.push([u32::MAX; WIDTH]);
                    todo.push((nodes.len() - 1, c));
                    ChildRef::node(nodes.len() as u32 - 1)
                };
                nodes[wide].set_child(k, &cn.bounds(), child);
                sources[wide][k] = c;
            }
        }
        Bvh8 { nodes, root: Some((ChildRef::node(0), root.bounds())), sources }
    }

    /// Copies the boxes of `binary`, refitted since the collapse (same
    /// topology, see `bvh::refit`), into the slots they were collapsed to.
    pub fn refit(&mut self, binary: &[Node]) {
        if let (Some((_, bounds)), Some(root)) = (&mut self.root, binary.first()) {
            *bounds = root.bounds();
        }
        self.nodes.par_iter_mut().zip(&self.sources).with_min_len(256).for_each(|(node, sources)| {
            for (k, &c) in sources.iter().enumerate() {
                if c != u32::MAX {
                    let b = binary[c as usize].bounds();
                    for axis in 0..3 {
                        node.bounds[2 * axis][k] = b.min[axis];
                        node.bounds[2 * axis + 1][k] = b.max[axis];
                    }
                }
            }
        });
    }

    pub fn memory_bytes(&self) -> usize {
        self.nodes.len() * std::mem::size_of::<Node8>() + self.sources.len() * std::mem::size_of::<[u32; WIDTH]>()
    }

    /// Every occupied slot holds the box of the binary node it came from
    /// (bit for bit) and, for a leaf, its primitive range: the wide tree
    /// is the binary tree's, also after a refit.
    pub fn matches(&self, binary: &[Node]) -> Result<(), String> {
        if let (Some((_, b)), Some(root)) = (&self.root, binary.first()) {
            if *b != root.bounds() {
                return Err(format!("root box {b:?} is not the binary root's {:?}", root.bounds()));
            }
        }
        for (i, (node, sources)) in self.nodes.iter().zip(&self.sources).enumerate() {
            for (k, &c) in sources.iter().enumerate() {
                if node.occupied & (1 << k) == 0 {
                    continue;
                }
                let Some(src) = binary.get(c as usize) else {
                    return Err(format!("node {i} slot {k} comes from binary node {c} of {}", binary.len()));
                };
                if node.child_bounds(k) != src.bounds() {
                    return Err(format!("node {i} slot {k} box differs from binary node {c}'s"));
                }
                let leaf = node.children[k].is_leaf();
                if leaf != src.is_leaf() || (leaf && node.children[k].range() != (src.left_first, src.count)) {
                    return Err(format!("node {i} slot {k} is not binary node {c}"));
                }
            }
        }
        Ok(())
    }

    /// Mean number of occupied child slots per node.
    pub fn fill(&self) -> f32 {
        if self.nodes.is_empty() {
            return 0.0;
        }
        self.nodes.iter().map(|n| n.occupied.count_ones()).sum::<u32>() as f32 / self.nodes.len() as f32
    }

    /// Checks the invariants every traversal relies on, for a tree over
    /// `primitives` primitives: every interior node is reached once, child
    /// boxes lie inside their parent's box, empty slots hold empty boxes, and
    /// the leaves cover `0..primitives` exactly once.
    pub fn validate(&self, primitives: usize) -> Result<(), String> {
        let Some((root, root_box)) = self.root else {
            return if primitives == 0 { Ok(()) } else { Err(format!("empty tree over {primitives} primitives")) };
        };
        if self.sources.len() != self.nodes.len() {
            return Err(format!("{} nodes but {} slot sources", self.nodes.len(), self.sources.len()));
        }
        let mut seen = vec![false; self.nodes.len()];
        let mut covered = vec![0u8; primitives];
        let mut stack = vec![(root, root_box)];
        while let Some((r, b)) = stack.pop() {
            if r.is_leaf() {
                let (first, count) = r.range();
                for p in first..first + count {
                    let c = covered.get_mut(p as usize).ok_or(format!("leaf primitive {p} out of range"))?;
                    *c += 1;
                }
                continue;
            }
            let i = r.index();
            let n = self.nodes.get(i).ok_or(format!("node {i} out of range"))?;
            if std::mem::replace(&mut seen[i], true) {
                return Err(format!("node {i} reached twice"));
            }
            for k in 0..WIDTH {
                let cb = n.child_bounds(k);
                if n.occupied & (1 << k) == 0 {
                    if !cb.is_empty() || n.children[k] != ChildRef::EMPTY {
                        return Err(format!("node {i} slot {k} is empty but holds a box or child"));
                    }
                    continue;
                }
                if !b.contains(&cb) {
                    return Err(format!("node {i} child {k} box {cb:?} is outside its parent {b:?}"));
                }
                stack.push((n.children[k], cb));
            }
        }
        if let Some(i) = seen.iter().position(|s| !s) {
            return Err(format!("node {i} is unreachable"));
        }
        if let Some(p) = covered.iter().position(|&c| c != 1) {
            return Err(format!("primitive {p} is in {} leaves", covered[p]));
        }
        Ok(())
    }
}

/// Leaf-order triangles as nine coordinate arrays (`coords[3 * vertex + axis]`),
/// each padded so that a full vector can be loaded at any triangle index.
#[derive(Clone, Debug, Default)]
pub struct TriangleSoa {
    pub coords: [Vec<f32>; 9],
}

/// Padding after the last triangle, so that a vector of eight lanes (the
/// most single rays use, `single::level`) can be loaded at any triangle.
const PAD: usize = WIDTH - 1;

impl TriangleSoa {
    pub fn new(triangles: &[[Vec3; 3]]) -> TriangleSoa {
        if triangles.is_empty() {
            return TriangleSoa::default();
        }
        let mut coords: [Vec<f32>; 9] = std::array::from_fn(|_| vec![0.0; triangles.len() + PAD]);
        for (k, c) in coords.iter_mut().enumerate() {
            copy_coordinate(k, triangles, c);
        }
        TriangleSoa { coords }
    }

    /// Overwrites the coordinates with those of `triangles` (as many as
    /// the arrays were made for: a refit moves vertices, not the layout).
    pub fn update(&mut self, triangles: &[[Vec3; 3]]) {
        self.coords.par_iter_mut().enumerate().for_each(|(k, c)| copy_coordinate(k, triangles, c));
    }

    pub fn memory_bytes(&self) -> usize {
        self.coords.iter().map(|c| c.len() * 4).sum()
    }
}

/// Copies coordinate `k` (`3 * vertex + axis`) of each triangle into `out`.
fn copy_coordinate(k: usize, triangles: &[[Vec3; 3]], out: &mut [f32]) {
    // As an array index (`Vec3`'s index is a match per element), so the
    // loop is one strided load and one store per triangle.
    let (vertex, axis) = (k / 3, k % 3);
    for (x, t) in out.iter_mut().zip(triangles) {
        *x = t[vertex].to_array()[axis];
    }
}

/// The binary nodes a wide node is being collapsed from, with their areas.
struct Slots {
    nodes: [u32; WIDTH],
    areas: [f32; WIDTH],
    len: usize,
}

impl Slots {
    fn push(&mut self, binary: &[Node], node: u32) {
        self.nodes[self.len] = node;
        self.areas[self.len] = binary[node as usize].bounds().half_area();
        self.len += 1;
    }

    /// Removes slot `k`, moving the last slot into it (as `Vec::swap_remove`).
    fn swap_remove(&mut self, k: usize) -> u32 {
        let node = self.nodes[k];
        self.len -= 1;
        self.nodes[k] = self.nodes[self.len];
        self.areas[k] = self.areas[self.len];
        node
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::accel::build::{build, BuildSettings};

    fn random_boxes(n: usize) -> Vec<Aabb> {
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut f = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 40) as f32 / (1u64 << 24) as f32
        };
        (0..n)
            .map(|_| {
                let c = Vec3::new(f(), f(), f()) * 100.0;
                let h = Vec3::new(f(), f(), f());
                Aabb { min: c - h, max: c + h }
            })
            .collect()
    }

    #[test]
    fn collapse_keeps_every_primitive_and_box() {
        for n in [1, 2, 7, 8, 9, 100, 5000] {
            let boxes = random_boxes(n);
            let built = build(&boxes, &BuildSettings::default());
            let wide = Bvh8::collapse(&built.nodes);
            wide.validate(n).unwrap_or_else(|e| panic!("{n} primitives: {e}"));
            assert_eq!(wide.root.unwrap().1, built.nodes[0].bounds());
            if n > 100 {
                // Wide nodes are well filled: the greedy rule opens interior
                // children until eight slots are used (only leaves stop it).
                assert!(wide.fill() > 4.0, "fill {}", wide.fill());
                let interior = built.nodes.iter().filter(|n| !n.is_leaf()).count();
                assert!(wide.nodes.len() * 3 < interior, "{} wide vs {interior} binary", wide.nodes.len());
            }
        }
    }

    #[test]
    fn validate_catches_broken_trees() {
        let boxes = random_boxes(300);
        let built = build(&boxes, &BuildSettings::default());
        let good = Bvh8::collapse(&built.nodes);
        let mut lost = good.clone();
        let k = lost.nodes[0].occupied.trailing_zeros() as usize;
        lost.nodes[0].occupied &= !(1 << k);
        assert!(lost.validate(300).is_err(), "a dropped child loses primitives");
        let mut shrunk = good.clone();
        shrunk.nodes[0].bounds[1][k] = f32::NEG_INFINITY;
        assert!(shrunk.validate(300).is_err(), "a child box outside its parent");
        assert!(good.validate(301).is_err(), "a primitive no leaf covers");
    }

    #[test]
    fn child_refs_round_trip() {
        for (first, count) in [(0, 1), (7, 16), (MAX_PRIMITIVES - 1, 3)] {
            let r = ChildRef::leaf(first, count);
            assert!(r.is_leaf());
            assert_eq!(r.range(), (first, count));
        }
        assert!(!ChildRef::node(12345).is_leaf());
        assert_eq!(ChildRef::node(12345).index(), 12345);
    }
}
