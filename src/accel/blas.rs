//! Bottom-level acceleration structure: a BVH over one mesh's triangles,
//! in the mesh's object space.

use std::sync::OnceLock;
use std::time::Instant;

use glam::{Vec2, Vec3};

use super::build::{build, BuildSettings, Builder};
use super::bvh::{sah_cost, shape, validate, validate_stats, BvhStats, Node};
use super::sbvh;
use super::wide::{Bvh8, TriangleSoa};
use crate::geom::{is_degenerate, Aabb};
use crate::scene::{Material, Mesh, TextureRef};

/// What the any-hit alpha test needs of one alpha-tested triangle.
#[derive(Clone, Debug, PartialEq)]
pub struct AlphaTri {
    pub uv: [Vec2; 3],
    /// Base color factor alpha times COLOR_0 alpha, per vertex.
    pub alpha: [f32; 3],
    pub texture: Option<TextureRef>,
    pub cutoff: f32,
}

/// A BVH over one mesh, with its triangles stored in leaf order.
pub struct Blas {
    /// The binary tree (the packet kernels walk it).
    pub nodes: Vec<Node>,
    /// The same tree collapsed to 8-wide nodes (single-ray traversal).
    pub wide: Bvh8,
    /// Vertices of each triangle, in leaf order (a triangle the SBVH split
    /// appears once per leaf that references it).
    pub triangles: Vec<[Vec3; 3]>,
    /// The same, as coordinate arrays (single rays test a leaf's triangles in SIMD lanes).
    pub soa: TriangleSoa,
    /// Mesh triangle index of each leaf-order triangle: what a hit reports
    /// and the tie-break compares, the same for every reference of a triangle.
    pub primitive_ids: Vec<u32>,
    /// Alpha-test data of each leaf-order triangle (index into `alpha_tris`,
    /// `u32::MAX` for opaque), only for meshes with alpha-tested materials.
    pub alpha_index: Vec<u32>,
    pub alpha_tris: Vec<AlphaTri>,
    /// Mesh vertex indices of each leaf-order triangle, for `refit`.
    pub vertex_ids: Vec<[u32; 3]>,
    /// Vertices of the mesh built over (what `refit` expects).
    pub vertex_count: usize,
    /// Mesh triangles left out as degenerate, with their vertex indices: a
    /// refit that makes one of them hittable must be a rebuild.
    pub left_out: Vec<(u32, [u32; 3])>,
    pub stats: BvhStats,
    /// Exact mode: a leaf-order index of each mesh triangle (u32::MAX for
    /// one left out), built on first use (`Blas::leaf_of`).
    leaf_index: OnceLock<Vec<u32>>,
}

impl Blas {
    /// Builds over the non-degenerate triangles of `mesh` with the
    /// settings' builder.
    pub fn build(mesh: &Mesh, materials: &[Material], settings: &BuildSettings) -> Blas {
        let start = Instant::now();
        // The triangles built over (their mesh indices and vertices) and those left out.
        let mut ids = Vec::with_capacity(mesh.triangles.len());
        let mut tris: Vec<[Vec3; 3]> = Vec::with_capacity(mesh.triangles.len());
        let mut left_out = Vec::new();
        for (i, &vertices) in mesh.triangles.iter().enumerate() {
            let t = mesh.triangle(i);
            if is_degenerate(t[0], t[1], t[2]) {
                left_out.push((i as u32, vertices));
            } else {
                ids.push(i as u32);
                tris.push(t);
            }
        }
        let built = match settings.builder {
            Builder::Binned => {
                let bounds: Vec<Aabb> = tris.iter().map(|t| Aabb::from_points(t)).collect();
                build(&bounds, settings)
            }
            Builder::Sbvh => sbvh::build(&tris, settings).built,
        };
        let primitive_ids: Vec<u32> = built.order.iter().map(|&o| ids[o as usize]).collect();
        let triangles: Vec<[Vec3; 3]> = built.order.iter().map(|&o| tris[o as usize]).collect();
        let vertex_ids = primitive_ids.iter().map(|&p| mesh.triangles[p as usize]).collect();
        let soa = TriangleSoa::new(&triangles);
        let (alpha_index, alpha_tris) = alpha_data(mesh, materials, &primitive_ids);
        let (depth, leaves) = shape(&built.nodes);
        let collapse_start = Instant::now();
        let wide = Bvh8::collapse(&built.nodes);
        let collapse_time = collapse_start.elapsed();
        let sah = sah_cost(&built.nodes, settings.costs);
        let stats = BvhStats {
            nodes: built.nodes.len(),
            leaves,
            depth,
            primitives: ids.len(),
            references: built.order.len(),
            sah_cost: sah,
            sah_cost_at_build: sah,
            costs: settings.costs,
            build_time: start.elapsed(),
            collapse_time,
        };
        Blas {
            nodes: built.nodes,
            wide,
            triangles,
            soa,
            primitive_ids,
            alpha_index,
            alpha_tris,
            vertex_ids,
            vertex_count: mesh.positions.len(),
            left_out,
            stats,
            leaf_index: OnceLock::new(),
        }
    }

    /// The vertices of mesh triangle `primitive` (exact mode orders a hit
    /// against the closest one so far with them); None for one left out.
    pub fn triangle_of(&self, primitive: u32) -> Option<&[Vec3; 3]> {
        let index = self.leaf_index.get_or_init(|| {
            let n = self.primitive_ids.iter().map(|&p| p as usize + 1).max().unwrap_or(0);
            let mut index = vec![u32::MAX; n];
            for (leaf, &p) in self.primitive_ids.iter().enumerate() {
                index[p as usize] = leaf as u32;
            }
            index
        });
        let &leaf = index.get(primitive as usize)?;
        self.triangles.get(leaf as usize)
    }

    /// Checks the tree (`bvh::validate` over the stored triangles' boxes; an
    /// SBVH reference's leaf holds only its part of the triangle, so there
    /// the triangle must instead be covered by its references' leaf boxes,
    /// see `covers_its_triangles`), its collapsed wide form, the SoA copy
    /// (the same coordinates, bit for bit) and the reported statistics.
    pub fn validate(&self, settings: &BuildSettings) -> Result<(), String> {
        let n = self.triangles.len();
        if self.primitive_ids.len() != n || self.vertex_ids.len() != n {
            return Err(format!(
                "{n} triangles but {} primitive ids and {} vertex index triples",
                self.primitive_ids.len(),
                self.vertex_ids.len()
            ));
        }
        for (k, c) in self.soa.coords.iter().enumerate() {
            let (vertex, axis) = (k / 3, k % 3);
            let same =
                c.len() >= n && self.triangles.iter().zip(c).all(|(t, x)| t[vertex][axis].to_bits() == x.to_bits());
            if !same {
                return Err(format!("SoA coordinate array {k} differs from the triangles"));
            }
        }
        let split = settings.builder == Builder::Sbvh;
        // Every box contains the empty box: no containment test for split references.
        validate(&self.nodes, n, settings.max_leaf(), |i| {
            if split {
                Aabb::EMPTY
            } else {
                Aabb::from_points(&self.triangles[i])
            }
        })?;
        self.covers_its_triangles()?;
        self.wide.validate(n).and_then(|()| self.wide.matches(&self.nodes)).map_err(|e| format!("wide tree: {e}"))?;
        if self.stats.references != n {
            return Err(format!("stats say {} references, the leaves hold {n}", self.stats.references));
        }
        validate_stats(&self.nodes, &self.stats, settings.costs)
    }

    /// Every leaf box of a reference meets its triangle's box, and every point
    /// of a triangle lies in the leaf box of one of its references (checked
    /// at a grid of barycentric points, vertices and edges included, allowing
    /// for the rounding of the sample point itself). With spatial splits the
    /// references each hold a part of a triangle; together they must hold
    /// all of it, which is what traversal relies on.
    pub fn covers_its_triangles(&self) -> Result<(), String> {
        let mut boxes: std::collections::HashMap<u32, Vec<Aabb>> = std::collections::HashMap::new();
        let mut stack = if self.nodes.is_empty() { vec![] } else { vec![0usize] };
        while let Some(i) = stack.pop() {
            let n = &self.nodes[i];
            if !n.is_leaf() {
                stack.extend([n.left_first as usize, n.left_first as usize + 1]);
                continue;
            }
            let b = n.bounds();
            for slot in n.left_first as usize..(n.left_first + n.count) as usize {
                let (t, p) = (&self.triangles[slot], self.primitive_ids[slot]);
                let tb = Aabb::from_points(t);
                if (Aabb { min: tb.min.max(b.min), max: tb.max.min(b.max) }).is_empty() {
                    return Err(format!("leaf {i} {b:?} misses its triangle {p}"));
                }
                boxes.entry(p).or_default().push(b);
            }
        }
        const STEPS: usize = 6;
        for (t, &p) in self.triangles.iter().zip(&self.primitive_ids) {
            let Some(leaves) = boxes.remove(&p) else { continue };
            let e = t[0].abs().max(t[1].abs()).max(t[2].abs()) * (4.0 * f32::EPSILON);
            for i in 0..=STEPS {
                for j in 0..=STEPS - i {
                    let (u, v) = (i as f32 / STEPS as f32, j as f32 / STEPS as f32);
                    let x = t[0] * (1.0 - u - v) + t[1] * u + t[2] * v;
                    if !leaves.iter().any(|b| (b.min - e).cmple(x).all() && (b.max + e).cmpge(x).all()) {
                        return Err(format!("point {x} of triangle {p} is in none of its {} leaves", leaves.len()));
                    }
                }
            }
        }
        Ok(())
    }

    pub fn bounds(&self) -> Aabb {
        self.nodes.first().map_or(Aabb::EMPTY, Node::bounds)
    }

    /// Whether any triangle needs the any-hit alpha test.
    pub fn has_alpha_test(&self) -> bool {
        !self.alpha_tris.is_empty()
    }

    pub fn memory_bytes(&self) -> usize {
        self.nodes.len() * std::mem::size_of::<Node>()
            + self.wide.memory_bytes()
            + self.soa.memory_bytes()
            + self.triangles.len() * std::mem::size_of::<[Vec3; 3]>()
            + self.primitive_ids.len() * 4
            + self.alpha_index.len() * 4
            + self.alpha_tris.len() * std::mem::size_of::<AlphaTri>()
            + self.vertex_ids.len() * 12
            + self.left_out.len() * 16
    }
}

fn alpha_data(mesh: &Mesh, materials: &[Material], primitive_ids: &[u32]) -> (Vec<u32>, Vec<AlphaTri>) {
    let cutoff_of = |tri: u32| {
        let m = mesh.triangle_materials.get(tri as usize).and_then(|&m| materials.get(m as usize))?;
        m.alpha_mode.cutoff().map(|c| (c, m))
    };
    if !primitive_ids.iter().any(|&p| cutoff_of(p).is_some()) {
        return (Vec::new(), Vec::new());
    }
    let mut index = Vec::with_capacity(primitive_ids.len());
    let mut tris = Vec::new();
    for &p in primitive_ids {
        let Some((cutoff, m)) = cutoff_of(p) else {
            index.push(u32::MAX);
            continue;
        };
        let vi = mesh.triangles[p as usize].map(|v| v as usize);
        let uv = vi.map(|v| mesh.uvs.get(v).copied().unwrap_or(Vec2::ZERO));
        let alpha = vi.map(|v| m.base_color.w * mesh.colors.get(v).map_or(1.0, |c| c.w));
        index.push(tris.len() as u32);
        tris.push(AlphaTri { uv, alpha, texture: m.base_color_texture, cutoff });
    }
    (index, tris)
}
