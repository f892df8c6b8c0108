//! Shared helpers of the correctness and robustness suites: a seeded RNG,
//! geometry generators, the brute-force oracle, BVH invariant checks, and
//! batch tracing over every traversal mode.
//!
//! Every integration test file that needs them says `mod common;`; each
//! uses a different subset, hence the `dead_code` allowance.
#![allow(dead_code)]

#[path = "../resources/mod.rs"]
pub mod resources;

pub mod gltf_bytes;

use std::collections::HashMap;
use std::path::Path;

use glam::{Affine3A, DVec3, Vec3};
use rayon::prelude::*;

use raypack::accel::traverse::{alpha_passes, trace_closest, trace_occluded};
use raypack::accel::triangle::{intersect, RayPre};
use raypack::accel::{Accel, AccelInstance, BuildSettings, Builder, Hit, Ray};
use raypack::geom::{is_degenerate, Aabb};
use raypack::render::{Mode, World};
use raypack::scene::{Camera, Instance, Material, Mesh, Scene};

// ---------------------------------------------------------------- RNG

/// SplitMix64: tiny, fast, good enough for test inputs, and seeded so that
/// every run sees the same rays.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x5DEE_CE66_D1CE_4E5B)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    pub fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [0, 1).
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }

    pub fn range64(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// Uniform integer in [0, n).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }

    pub fn coin(&mut self) -> bool {
        self.next_u64() & 1 == 1
    }

    pub fn sign(&mut self) -> f64 {
        if self.coin() {
            1.0
        } else {
            -1.0
        }
    }

    /// Log-uniform magnitude in [lo, hi].
    pub fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        (lo.ln() + (hi.ln() - lo.ln()) * self.f64()).exp()
    }

    /// Uniform on the unit sphere (computed in f64).
    pub fn unit64(&mut self) -> DVec3 {
        let z = self.range64(-1.0, 1.0);
        let phi = self.range64(0.0, std::f64::consts::TAU);
        let r = (1.0 - z * z).max(0.0).sqrt();
        DVec3::new(r * phi.cos(), r * phi.sin(), z)
    }

    pub fn unit(&mut self) -> Vec3 {
        self.unit64().as_vec3()
    }

    /// Uniform in the box.
    pub fn in_box(&mut self, b: &Aabb) -> Vec3 {
        Vec3::new(self.range(b.min.x, b.max.x), self.range(b.min.y, b.max.y), self.range(b.min.z, b.max.z))
    }

    pub fn pick<T: Copy>(&mut self, items: &[T]) -> T {
        items[self.below(items.len())]
    }

    /// A random unit quaternion (uniform rotation).
    pub fn rotation(&mut self) -> glam::Quat {
        let (u1, u2, u3) = (self.f64(), self.f64(), self.f64());
        let tau = std::f64::consts::TAU;
        let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
        glam::DQuat::from_xyzw(a * (tau * u2).sin(), a * (tau * u2).cos(), b * (tau * u3).sin(), b * (tau * u3).cos())
            .normalize()
            .as_quat()
    }
}

// ---------------------------------------------------------------- geometry

/// A mesh with one material (index 0) on every triangle.
pub fn mesh(name: &str, positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Mesh {
    let n = triangles.len();
    Mesh { name: name.into(), positions, triangles, triangle_materials: vec![0; n], ..Default::default() }
}

/// A triangle soup: three fresh vertices per triangle.
pub fn soup(name: &str, tris: &[[Vec3; 3]]) -> Mesh {
    let positions = tris.iter().flatten().copied().collect();
    let triangles = (0..tris.len() as u32).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
    mesh(name, positions, triangles)
}

/// A closed UV sphere: single pole vertices and a seam that reuses the
/// first column, so every edge is shared by exactly two triangles.
/// Positions are computed in f64 (centre + offset) and rounded once.
pub fn closed_sphere(center: DVec3, radius: f64, segments: u32, rings: u32) -> Mesh {
    let mut p = vec![(center + DVec3::new(0.0, radius, 0.0)).as_vec3()];
    for j in 1..rings {
        let theta = j as f64 / rings as f64 * std::f64::consts::PI;
        for i in 0..segments {
            let phi = i as f64 / segments as f64 * std::f64::consts::TAU;
            let d = DVec3::new(theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin());
            p.push((center + d * radius).as_vec3());
        }
    }
    p.push((center - DVec3::new(0.0, radius, 0.0)).as_vec3());
    let south = p.len() as u32 - 1;
    let ring = |j: u32, i: u32| 1 + (j - 1) * segments + i % segments;
    let mut t = Vec::new();
    for i in 0..segments {
        t.push([0, ring(1, i + 1), ring(1, i)]);
        t.push([south, ring(rings - 1, i), ring(rings - 1, i + 1)]);
    }
    for j in 1..rings - 1 {
        for i in 0..segments {
            let (a, b, c, d) = (ring(j, i), ring(j, i + 1), ring(j + 1, i), ring(j + 1, i + 1));
            t.push([a, b, c]);
            t.push([b, d, c]);
        }
    }
    mesh("closed sphere", p, t)
}

/// A closed box `center +- half` whose six faces are `n x n` grids of quads
/// (two triangles each); vertices on the box edges are shared by the faces.
pub fn closed_box(center: DVec3, half: DVec3, n: u32) -> Mesh {
    let mut index: HashMap<[u32; 3], u32> = HashMap::new();
    let mut positions = Vec::new();
    let mut vertex = |l: [u32; 3]| {
        *index.entry(l).or_insert_with(|| {
            let f = |k: usize| center[k] + half[k] * (2.0 * l[k] as f64 / n as f64 - 1.0);
            positions.push(DVec3::new(f(0), f(1), f(2)).as_vec3());
            positions.len() as u32 - 1
        })
    };
    let mut tris = Vec::new();
    for axis in 0..3 {
        for side in [0, n] {
            let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
            for i in 0..n {
                for j in 0..n {
                    let at = |di: u32, dj: u32| {
                        let mut l = [0u32; 3];
                        l[axis] = side;
                        l[a1] = i + di;
                        l[a2] = j + dj;
                        l
                    };
                    let (a, b, c, d) = (vertex(at(0, 0)), vertex(at(1, 0)), vertex(at(0, 1)), vertex(at(1, 1)));
                    tris.push([a, b, c]);
                    tris.push([b, d, c]);
                }
            }
        }
    }
    mesh("closed box", positions, tris)
}

/// A square in the plane `axis = offset`, spanning `+-half` in the other axes.
pub fn plate(axis: usize, offset: f32, half: f32) -> [[Vec3; 3]; 2] {
    let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
    let corner = |s1: f32, s2: f32| {
        let mut v = Vec3::ZERO;
        v[axis] = offset;
        v[a1] = s1 * half;
        v[a2] = s2 * half;
        v
    };
    let (a, b, c, d) = (corner(-1.0, -1.0), corner(1.0, -1.0), corner(-1.0, 1.0), corner(1.0, 1.0));
    [[a, b, c], [b, d, c]]
}

/// A scene of the given meshes placed by `(mesh, transform)`; one default
/// material, no lights, no cameras.
pub fn scene_of(meshes: Vec<Mesh>, instances: &[(u32, Affine3A)]) -> Scene {
    Scene {
        name: "test scene".into(),
        meshes,
        instances: instances
            .iter()
            .enumerate()
            .map(|(i, &(mesh, transform))| Instance { mesh, transform, name: format!("instance {i}") })
            .collect(),
        materials: vec![Material { metallic: 0.0, roughness: 0.8, ..Material::default() }],
        lights_from_file: true,
        ..Default::default()
    }
}

/// One mesh, one identity instance.
pub fn single_mesh_scene(m: Mesh) -> Scene {
    scene_of(vec![m], &[(0, Affine3A::IDENTITY)])
}

pub fn world(scene: Scene) -> World {
    World::new(scene, &BuildSettings::default())
}

/// The scene's first camera, or one framing its bounds.
pub fn camera_of(scene: &Scene) -> Camera {
    scene.cameras.first().cloned().unwrap_or_else(|| Camera::framing(&scene.bounds()))
}

// ---------------------------------------------------------------- shared scenes

/// Loads a file of the shared scenes, which the calling test needs: a
/// missing file fails the test (see `resources`).
pub fn load_shared(rel: &str) -> Option<Scene> {
    Some(load_path(&resources::scene_file(rel)?))
}

fn load_path(path: &Path) -> Scene {
    raypack::scene::load(path, &Default::default()).unwrap_or_else(|e| panic!("loading {}: {e}", path.display()))
}

// ---------------------------------------------------------------- brute force

/// One candidate triangle of the brute-force reference.
#[derive(Clone, Copy)]
struct RefTri {
    primitive: u32,
    /// Index of the triangle in its BLAS's leaf order (for the alpha test).
    leaf: u32,
    v: [Vec3; 3],
}

/// The brute-force reference: every non-degenerate triangle of every traced
/// instance, with exactly the per-ray work the traversal does (object-space
/// ray from `AccelInstance::to_object`, `triangle::intersect`, the alpha test
/// and the (t, instance, primitive) tie-break) but no BVH.
pub struct Oracle<'a> {
    pub accel: &'a Accel,
    /// Per mesh.
    tris: Vec<Vec<RefTri>>,
    /// Instances that a ray can hit, in index order.
    pub traced: Vec<u32>,
}

impl<'a> Oracle<'a> {
    pub fn new(world: &'a World) -> Oracle<'a> {
        let (scene, accel) = (&world.scene, &world.accel);
        let tris: Vec<Vec<RefTri>> = scene
            .meshes
            .iter()
            .enumerate()
            .map(|(m, mesh)| {
                let blas = &accel.blases[m];
                let mut leaf_of = vec![u32::MAX; mesh.triangles.len()];
                for (leaf, &p) in blas.primitive_ids.iter().enumerate() {
                    leaf_of[p as usize] = leaf as u32;
                }
                (0..mesh.triangles.len())
                    .filter_map(|i| {
                        let v = mesh.triangle(i);
                        (!is_degenerate(v[0], v[1], v[2])).then(|| RefTri { primitive: i as u32, leaf: leaf_of[i], v })
                    })
                    .collect()
            })
            .collect();
        // The TLAS rule, restated: an invertible transform, a mesh with at
        // least one triangle that can be hit, finite non-empty world bounds.
        let traced = scene
            .instances
            .iter()
            .enumerate()
            .filter(|(_, inst)| {
                let m = &tris[inst.mesh as usize];
                if m.is_empty() || !AccelInstance::is_invertible(&inst.transform) {
                    return false;
                }
                let mut b = Aabb::EMPTY;
                for t in m {
                    for &v in &t.v {
                        b.grow(v);
                    }
                }
                !b.transformed(&inst.transform).is_empty()
            })
            .map(|(i, _)| i as u32)
            .collect();
        Oracle { accel, tris, traced }
    }

    fn mesh_of(&self, inst: u32) -> usize {
        self.accel.instances[inst as usize].blas as usize
    }

    /// Triangles a ray is tested against.
    pub fn triangle_count(&self) -> usize {
        self.traced.iter().map(|&i| self.tris[self.mesh_of(i)].len()).sum()
    }

    pub fn closest(&self, ray: &Ray) -> Hit {
        if !ray.is_valid() {
            return Hit::MISS;
        }
        let mut hit = Hit { t: ray.tmax, ..Hit::MISS };
        for &inst in &self.traced {
            let m = self.mesh_of(inst);
            let blas = &self.accel.blases[m];
            let pre = RayPre::new(&self.accel.instances[inst as usize].to_object(ray));
            for t in &self.tris[m] {
                if let Some(h) = intersect(&pre, t.v[0], t.v[1], t.v[2], hit.t) {
                    let key = ((inst as u64) << 32) | t.primitive as u64;
                    if hit.is_beaten_by(h.t, key) && alpha_passes(self.accel, blas, t.leaf as usize, h.u, h.v) {
                        hit = Hit { t: h.t, instance: inst, primitive: t.primitive, u: h.u, v: h.v };
                    }
                }
            }
        }
        if hit.is_hit() {
            hit
        } else {
            Hit::MISS
        }
    }

    pub fn occluded(&self, ray: &Ray) -> bool {
        if !ray.is_valid() {
            return false;
        }
        for &inst in &self.traced {
            let m = self.mesh_of(inst);
            let blas = &self.accel.blases[m];
            let pre = RayPre::new(&self.accel.instances[inst as usize].to_object(ray));
            for t in &self.tris[m] {
                if let Some(h) = intersect(&pre, t.v[0], t.v[1], t.v[2], ray.tmax) {
                    if alpha_passes(self.accel, blas, t.leaf as usize, h.u, h.v) {
                        return true;
                    }
                }
            }
        }
        false
    }
}

// ---------------------------------------------------------------- tracing

/// Rays per batch handed to a traversal mode (a tile's worth).
pub const BATCH: usize = 256;

/// Closest hits of all rays with one mode, batches in parallel.
pub fn closest(accel: &Accel, mode: Mode, rays: &[Ray]) -> Vec<Hit> {
    let mut hits = vec![Hit::MISS; rays.len()];
    hits.par_chunks_mut(BATCH).zip(rays.par_chunks(BATCH)).for_each(|(h, r)| trace_closest(accel, mode, r, h, None));
    hits
}

/// Occlusion of all rays with one mode, batches in parallel.
pub fn occluded(accel: &Accel, mode: Mode, rays: &[Ray]) -> Vec<bool> {
    let mut occ = vec![false; rays.len()];
    occ.par_chunks_mut(BATCH).zip(rays.par_chunks(BATCH)).for_each(|(o, r)| trace_occluded(accel, mode, r, o, None));
    occ
}

/// Bit-identical hits (t, barycentrics, ids).
pub fn same_hit(a: &Hit, b: &Hit) -> bool {
    a.t.to_bits() == b.t.to_bits()
        && a.instance == b.instance
        && a.primitive == b.primitive
        && a.u.to_bits() == b.u.to_bits()
        && a.v.to_bits() == b.v.to_bits()
}

// ---------------------------------------------------------------- BVH invariants

/// Checks every BLAS and the TLAS of a world: tree invariants, each
/// non-degenerate triangle referenced exactly once (binned) or at least
/// once (SBVH: spatial splits duplicate references; `Blas::validate` then
/// checks that a triangle's references' leaf boxes cover it), triangles
/// stored as the mesh has them, reported statistics equal to recomputed
/// ones, TLAS over exactly the traceable instances. Returns (BLAS nodes,
/// max depth).
pub fn check_accel(what: &str, world: &World, settings: &BuildSettings) -> (usize, usize) {
    let (scene, accel) = (&world.scene, &world.accel);
    assert_eq!(accel.blases.len(), scene.meshes.len());
    let (mut total_nodes, mut max_depth) = (0, 0);
    for (m, (mesh, blas)) in scene.meshes.iter().zip(&accel.blases).enumerate() {
        let what = format!("{what}: BLAS {m} ({})", mesh.name);
        let expected: Vec<u32> = (0..mesh.triangles.len() as u32)
            .filter(|&i| {
                let [a, b, c] = mesh.triangle(i as usize);
                !is_degenerate(a, b, c)
            })
            .collect();
        let mut ids = blas.primitive_ids.clone();
        ids.sort_unstable();
        if settings.builder == Builder::Sbvh {
            ids.dedup();
        }
        assert_eq!(ids, expected, "{what}: leaf primitives are not the non-degenerate triangles, each once");
        assert_eq!(blas.triangles.len(), blas.primitive_ids.len());
        for (t, &p) in blas.triangles.iter().zip(&blas.primitive_ids) {
            assert_eq!(*t, mesh.triangle(p as usize), "{what}: stored triangle {p} differs from the mesh");
        }
        blas.validate(settings).unwrap_or_else(|e| panic!("{what}: {e}"));
        total_nodes += blas.nodes.len();
        max_depth = max_depth.max(blas.stats.depth);
    }
    let oracle = Oracle::new(world);
    let mut ids = accel.tlas.instance_ids.clone();
    ids.sort_unstable();
    assert_eq!(ids, oracle.traced, "{what}: TLAS instances are not the traceable ones, each once");
    let tlas = &accel.tlas;
    tlas.validate(&accel.instances, settings).unwrap_or_else(|e| panic!("{what}: TLAS: {e}"));
    for &i in &tlas.instance_ids {
        let inst = &accel.instances[i as usize];
        let b = accel.blases[inst.blas as usize].bounds().transformed(&inst.object_to_world);
        assert!(inst.world_bounds.contains(&b), "{what}: instance {i} world bounds {:?} miss {b:?}", inst.world_bounds);
    }
    (total_nodes, max_depth.max(tlas.stats.depth))
}

/// Builds the same scene on a 1-thread and a 2-thread pool and requires
/// bit-identical trees.
pub fn check_deterministic(what: &str, scene: &Scene, settings: &BuildSettings) {
    let build = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| Accel::build(scene, settings))
    };
    let (a, b) = (build(1), build(2));
    for (m, (x, y)) in a.blases.iter().zip(&b.blases).enumerate() {
        let (nx, ny): (&[u32], &[u32]) = (bytemuck::cast_slice(&x.nodes), bytemuck::cast_slice(&y.nodes));
        assert!(nx == ny, "{what}: BLAS {m} nodes differ between 1 and 2 threads");
        assert_eq!(x.primitive_ids, y.primitive_ids, "{what}: BLAS {m} order differs");
    }
    let (nx, ny): (&[u32], &[u32]) = (bytemuck::cast_slice(&a.tlas.nodes), bytemuck::cast_slice(&b.tlas.nodes));
    assert!(nx == ny, "{what}: TLAS nodes differ between 1 and 2 threads");
    assert_eq!(a.tlas.instance_ids, b.tlas.instance_ids);
}

// ---------------------------------------------------------------- f64 helpers

/// f64 ray/triangle intersection (Möller-Trumbore) against the f32
/// vertices taken exactly; returns (t, b1, b2) of the plane hit whatever
/// the barycentrics (None only for a ray parallel to the plane).
pub fn plane_hit64(o: DVec3, d: DVec3, v: &[Vec3; 3]) -> Option<(f64, f64, f64)> {
    let (v0, v1, v2) = (v[0].as_dvec3(), v[1].as_dvec3(), v[2].as_dvec3());
    let (e1, e2) = (v1 - v0, v2 - v0);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let s = o - v0;
    let b1 = s.dot(p) / det;
    let q = s.cross(e1);
    let b2 = d.dot(q) / det;
    let t = e2.dot(q) / det;
    Some((t, b1, b2))
}

/// f64 hit of a triangle within [tmin, tmax], with its barycentric margin
/// (smallest of the three weights: > 0 inside, < 0 outside).
pub fn tri_hit64(o: DVec3, d: DVec3, v: &[Vec3; 3], tmin: f64, tmax: f64) -> Option<(f64, f64)> {
    let (t, b1, b2) = plane_hit64(o, d, v)?;
    let margin = b1.min(b2).min(1.0 - b1 - b2);
    (margin >= 0.0 && t >= tmin && t <= tmax).then_some((t, margin))
}

/// Next f32 towards -inf (for finite positive x: the largest float below).
pub fn next_down(x: f32) -> f32 {
    if x.is_nan() || x == f32::NEG_INFINITY {
        return x;
    }
    if x == 0.0 {
        return -f32::from_bits(1);
    }
    let b = x.to_bits();
    f32::from_bits(if x > 0.0 { b - 1 } else { b + 1 })
}

/// Prints one figure line, collected by the report.
pub fn report(line: &str) {
    println!("[figures] {line}");
}

impl Oracle<'_> {
    /// A random point on a random traceable triangle, in world space:
    /// interior, exactly a vertex, or on an edge. None for an empty scene.
    pub fn surface_point(&self, rng: &mut Rng) -> Option<Vec3> {
        if self.traced.is_empty() {
            return None;
        }
        let inst = self.traced[rng.below(self.traced.len())];
        let tris = &self.tris[self.mesh_of(inst)];
        let t = &tris[rng.below(tris.len())];
        let [a, b, c] = t.v;
        let p = match rng.below(5) {
            0 => t.v[rng.below(3)],
            1 => {
                let s = if rng.coin() { 0.5 } else { rng.f32() };
                let (p, q) = [(a, b), (b, c), (c, a)][rng.below(3)];
                p + (q - p) * s
            }
            _ => {
                let (mut u, mut v) = (rng.f32(), rng.f32());
                if u + v > 1.0 {
                    (u, v) = (1.0 - u, 1.0 - v);
                }
                a * (1.0 - u - v) + b * u + c * v
            }
        };
        Some(self.accel.instances[inst as usize].object_to_world.transform_point3(p))
    }
}
