//! Refitting (lecture slides 37, 46-47 and 52): after a mesh deforms, or
//! instances move, the boxes of the built trees are recomputed bottom-up
//! for the new geometry while the topology stays: the same leaves over the
//! same triangles, the same wide collapse, the same SoA layout, all
//! updated in place. Far cheaper than a build, but the tree keeps grouping
//! what was close at build time, so its SAH cost grows as the geometry
//! moves away from that; past a threshold a rebuild pays again.

use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;

use super::blas::Blas;
use super::bvh::{refit, sah_cost};
use super::tlas::{AccelInstance, Tlas};
use super::Accel;
use crate::geom::{is_degenerate, Aabb};

/// A refitted BLAS is due for a rebuild when its SAH cost exceeds the
/// cost at build by this factor. Measured on twisted meshes (BENCHMARKS.md,
/// "Refit"): below ~1.4x the refitted trees traced within the noise of
/// rebuilt ones (x0.9-1.1, one outlier), at 1.46-1.74x 5-24% slower, at
/// 2.4x 24% slower; a rebuild costs 3.6-70x a refit, so it is started where
/// the loss begins.
pub const BLAS_REBUILD_RATIO: f32 = 1.5;

/// The TLAS is rebuilt rather than refitted once a refit would leave its
/// SAH cost this far above the cost at its last build. Rebuilding a TLAS
/// is cheap next to tracing a frame (BENCHMARKS.md, "TLAS refit", under
/// load: 0.2-24 ms for 100-1000 instances, 55-330 ms for 10k, against
/// 0.36-2.4 s to trace 640x360 primary rays), while moving instances by
/// three spacings left refitted trees 1.2-1.4x slower to trace: only
/// motion small enough to keep the SAH within 5% (a fraction of the
/// spacing, traced within noise) is refitted.
pub const TLAS_REBUILD_RATIO: f32 = 1.05;

/// Why a refit was refused; the tree is then left as it was.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RefitError {
    #[error("refit with {got} vertex positions, but the mesh the BLAS was built over has {expected}")]
    VertexCount { expected: usize, got: usize },
    #[error("vertex {vertex} of triangle {triangle} is not finite ({position})")]
    NonFinite { triangle: u32, vertex: u32, position: Vec3 },
    #[error("triangle {triangle} degenerates (zero area): rebuild the BLAS, which leaves such triangles out")]
    Degenerate { triangle: u32 },
    #[error("triangle {triangle} was degenerate when the BLAS was built and is not any more: rebuild the BLAS")]
    Appears { triangle: u32 },
    #[error("no mesh {mesh} (the scene has {meshes})")]
    NoMesh { mesh: usize, meshes: usize },
}

impl Blas {
    /// Moves the mesh's vertices to `positions` (one per vertex of the mesh
    /// built over) and refits the tree: triangles, their SoA copy, the
    /// binary boxes bottom-up and the wide boxes, in place. SBVH references
    /// get their whole triangle's box (a clipped part cannot be moved), which
    /// still covers the triangle. Refuses, leaving everything as it was, a
    /// position count that differs, a non-finite vertex, a triangle that
    /// degenerates (no BVH holds one) and a left-out degenerate triangle
    /// that no longer is (the tree has no leaf for it): those need a rebuild.
    pub fn refit(&mut self, positions: &[Vec3]) -> Result<(), RefitError> {
        if positions.len() != self.vertex_count {
            return Err(RefitError::VertexCount { expected: self.vertex_count, got: positions.len() });
        }
        let corners = |v: &[u32; 3]| v.map(|i| positions[i as usize]);
        let bad = |v: &[u32; 3]| {
            let [a, b, c] = corners(v);
            is_degenerate(a, b, c)
        };
        if let Some(k) = self.vertex_ids.par_iter().with_min_len(4096).position_first(bad) {
            let (triangle, v) = (self.primitive_ids[k], self.vertex_ids[k]);
            return Err(match (0..3).find(|&j| !positions[v[j] as usize].is_finite()) {
                Some(j) => RefitError::NonFinite { triangle, vertex: v[j], position: positions[v[j] as usize] },
                None => RefitError::Degenerate { triangle },
            });
        }
        if let Some(&(triangle, _)) = self.left_out.iter().find(|(_, v)| !bad(v)) {
            return Err(RefitError::Appears { triangle });
        }
        self.triangles.par_iter_mut().zip(&self.vertex_ids).with_min_len(4096).for_each(|(t, v)| *t = corners(v));
        self.soa.update(&self.triangles);
        let triangles = &self.triangles;
        refit(&mut self.nodes, |first, count| {
            triangles[first..first + count].iter().fold(Aabb::EMPTY, |b, t| b.union(&Aabb::from_points(t)))
        });
        self.wide.refit(&self.nodes);
        self.stats.sah_cost = sah_cost(&self.nodes, self.stats.costs);
        Ok(())
    }

    /// SAH cost now over SAH cost at build (1 for a tree never refitted).
    pub fn sah_degradation(&self) -> f32 {
        degradation(self.stats.sah_cost, self.stats.sah_cost_at_build)
    }

    /// Whether refits have degraded the tree past `BLAS_REBUILD_RATIO`: the
    /// owner of the mesh should build a new BLAS (`Blas::build`, in its
    /// background) and hand it to `Accel::replace_blas`.
    pub fn rebuild_due(&self) -> bool {
        self.sah_degradation() > BLAS_REBUILD_RATIO
    }
}

fn degradation(now: f32, at_build: f32) -> f32 {
    if at_build > 0.0 {
        now / at_build
    } else {
        1.0
    }
}

impl Tlas {
    /// Refits the boxes to the instances' current world bounds (the same
    /// instances, in the same leaves), binary and wide, in place.
    pub fn refit(&mut self, instances: &[AccelInstance]) {
        let ids = &self.instance_ids;
        refit(&mut self.nodes, |first, count| {
            ids[first..first + count].iter().fold(Aabb::EMPTY, |b, &i| b.union(&instances[i as usize].world_bounds))
        });
        self.wide.refit(&self.nodes);
        self.stats.sah_cost = sah_cost(&self.nodes, self.stats.costs);
    }

    /// SAH cost now over SAH cost at the last build.
    pub fn sah_degradation(&self) -> f32 {
        degradation(self.stats.sah_cost, self.stats.sah_cost_at_build)
    }
}

/// What `Accel::update_tlas` did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TlasUpdate {
    /// Boxes refitted, quality within `TLAS_REBUILD_RATIO`.
    Refitted,
    /// Built anew: the traced instances changed, or a refit degraded it too far.
    Rebuilt,
}

impl Accel {
    /// Moves the vertices of mesh `mesh` to `positions` (see `Blas::refit`),
    /// then the world bounds of every instance of it and the TLAS
    /// (`update_tlas`). On an error nothing changes. `rebuild_due` on the
    /// BLAS says when a rebuild would pay.
    pub fn refit_mesh(&mut self, mesh: usize, positions: &[Vec3]) -> Result<TlasUpdate, RefitError> {
        let meshes = self.blases.len();
        self.blases.get_mut(mesh).ok_or(RefitError::NoMesh { mesh, meshes })?.refit(positions)?;
        self.updates.blas_refits += 1;
        Ok(self.mesh_changed(mesh))
    }

    /// Installs a BLAS rebuilt for mesh `mesh` (over its current vertices,
    /// e.g. in the background after `Blas::rebuild_due`), then updates the
    /// instances of it and the TLAS as `refit_mesh` does.
    pub fn replace_blas(&mut self, mesh: usize, blas: Blas) -> Result<TlasUpdate, RefitError> {
        let meshes = self.blases.len();
        *self.blases.get_mut(mesh).ok_or(RefitError::NoMesh { mesh, meshes })? = blas;
        self.updates.blas_rebuilds += 1;
        Ok(self.mesh_changed(mesh))
    }

    fn mesh_changed(&mut self, mesh: usize) -> TlasUpdate {
        let bounds = self.blases[mesh].bounds();
        for inst in self.instances.iter_mut().filter(|i| i.blas as usize == mesh) {
            *inst = AccelInstance::new(inst.blas, inst.object_to_world, bounds);
        }
        self.update_tlas()
    }

    /// Brings the TLAS up to date after instances' world bounds changed:
    /// a refit when the same instances are traced and the refitted tree's
    /// SAH cost stays within `TLAS_REBUILD_RATIO` of its last build, else a
    /// rebuild; then the per-ray constants (`lone_instance`, margins).
    pub fn update_tlas(&mut self) -> TlasUpdate {
        let ids = self.traced_instances();
        let mut in_tlas = vec![false; self.instances.len()];
        for &i in &self.tlas.instance_ids {
            in_tlas[i as usize] = true;
        }
        let same = ids.len() == self.tlas.instance_ids.len() && ids.iter().all(|&i| in_tlas[i as usize]);
        let update = if same {
            self.tlas.refit(&self.instances);
            if self.tlas.sah_degradation() > TLAS_REBUILD_RATIO {
                TlasUpdate::Rebuilt
            } else {
                TlasUpdate::Refitted
            }
        } else {
            TlasUpdate::Rebuilt
        };
        match update {
            TlasUpdate::Rebuilt => {
                self.tlas = Tlas::build(&self.instances, &ids, &self.settings);
                self.updates.tlas_rebuilds += 1;
            }
            TlasUpdate::Refitted => self.updates.tlas_refits += 1,
        }
        self.set_tlas_constants();
        update
    }
}

#[cfg(test)]
mod tests {
    use glam::Affine3A;

    use super::*;
    use crate::accel::{BuildSettings, Builder};
    use crate::bench::refit::twist;
    use crate::scene::{Instance, Material, Mesh, Scene};

    /// The side of a cylinder (radius 1, height 4) of `segments x rings` quads.
    fn column(segments: u32, rings: u32) -> Mesh {
        let mut positions = Vec::new();
        for j in 0..=rings {
            for i in 0..segments {
                let a = i as f32 / segments as f32 * std::f32::consts::TAU;
                positions.push(Vec3::new(a.cos(), 4.0 * j as f32 / rings as f32, a.sin()));
            }
        }
        let at = |i: u32, j: u32| j * segments + i % segments;
        let mut triangles = Vec::new();
        for j in 0..rings {
            for i in 0..segments {
                triangles.push([at(i, j), at(i + 1, j), at(i, j + 1)]);
                triangles.push([at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        let n = triangles.len();
        Mesh { name: "column".into(), positions, triangles, triangle_materials: vec![0; n], ..Default::default() }
    }

    fn blas(mesh: &Mesh, builder: Builder) -> (Blas, BuildSettings) {
        let s = BuildSettings::default().with_builder(builder);
        (Blas::build(mesh, &[Material::default()], &s), s)
    }

    #[test]
    fn a_refitted_tree_bounds_every_triangle_and_degrades_with_the_twist() {
        let mesh = column(48, 64);
        for builder in Builder::ALL {
            let (mut b, s) = blas(&mesh, builder);
            assert_eq!(b.sah_degradation(), 1.0);
            let mut last = 1.0;
            for turns in [0.05, 0.25, 1.0] {
                let moved = twist(&mesh.positions, &mesh.bounds(), turns);
                b.refit(&moved).unwrap();
                b.validate(&s).unwrap_or_else(|e| panic!("{builder} twisted {turns}: {e}"));
                for (t, v) in b.triangles.iter().zip(&b.vertex_ids) {
                    assert_eq!(*t, v.map(|i| moved[i as usize]), "{builder}: triangles are the moved ones");
                }
                assert!(b.sah_degradation() > last, "{builder} {turns}: {} after {last}", b.sah_degradation());
                last = b.sah_degradation();
            }
            assert!(b.rebuild_due(), "{builder}: a full turn degrades past the threshold ({last})");
            // Back to the build positions: the boxes (and the cost) are the built ones.
            b.refit(&mesh.positions).unwrap();
            let (fresh, _) = blas(&mesh, builder);
            if builder == Builder::Binned {
                assert_eq!(b.nodes, fresh.nodes);
                assert_eq!(b.sah_degradation(), 1.0);
            }
        }
    }

    #[test]
    fn bad_positions_are_refused_and_keep_the_tree() {
        let mut mesh = column(8, 8);
        // A degenerate triangle at build (its three vertices coincide).
        let p = mesh.positions.len() as u32;
        mesh.positions.extend([Vec3::splat(9.0); 3]);
        mesh.triangles.push([p, p + 1, p + 2]);
        mesh.triangle_materials.push(0);
        let (mut b, s) = blas(&mesh, Builder::Binned);
        let (nodes, wide, soa) = (b.nodes.clone(), b.wide.nodes.clone(), b.soa.coords.clone());
        let n = mesh.positions.len();
        let mut cases = Vec::new();
        cases.push((mesh.positions[..n - 1].to_vec(), RefitError::VertexCount { expected: n, got: n - 1 }));
        let t0 = mesh.triangles[0];
        let mut nan = mesh.positions.clone();
        nan[t0[1] as usize].y = f32::NAN;
        let e = b.refit(&nan).unwrap_err();
        assert!(matches!(e, RefitError::NonFinite { vertex, .. } if vertex == t0[1]), "{e}");
        assert!(e.to_string().contains("not finite"), "{e}");
        let mut inf = mesh.positions.clone();
        inf[5].x = f32::INFINITY;
        assert!(matches!(b.refit(&inf), Err(RefitError::NonFinite { vertex: 5, .. })));
        let mut flat = mesh.positions.clone();
        flat[t0[2] as usize] = flat[t0[0] as usize];
        let e = b.refit(&flat).unwrap_err();
        assert!(matches!(e, RefitError::Degenerate { .. }) && e.to_string().contains("rebuild"), "{e}");
        let mut appears = mesh.positions.clone();
        appears[p as usize + 1].x += 1.0;
        appears[p as usize + 2].y += 1.0;
        cases.push((appears, RefitError::Appears { triangle: mesh.triangles.len() as u32 - 1 }));
        for (positions, expected) in cases {
            assert_eq!(b.refit(&positions), Err(expected));
        }
        assert_eq!(b.nodes, nodes, "the tree is as it was");
        assert_eq!(b.wide.nodes, wide);
        assert_eq!(b.soa.coords, soa);
        b.validate(&s).unwrap();
    }

    #[test]
    fn refit_mesh_moves_every_instance_and_the_tlas() {
        let mesh = column(24, 24);
        let instances: Vec<Instance> = (0..20)
            .map(|i| Instance {
                mesh: 0,
                transform: Affine3A::from_translation(Vec3::new(3.0 * (i % 5) as f32, 0.0, 5.0 * (i / 5) as f32)),
                name: format!("{i}"),
            })
            .collect();
        let scene =
            Scene { meshes: vec![mesh.clone()], instances, materials: vec![Material::default()], ..Default::default() };
        let s = BuildSettings::default();
        let mut accel = Accel::build(&scene, &s);
        let moved: Vec<Vec3> = mesh.positions.iter().map(|p| *p * Vec3::new(1.0, 1.02, 1.0)).collect();
        assert_eq!(accel.refit_mesh(0, &moved), Ok(TlasUpdate::Refitted));
        accel.tlas.validate(&accel.instances, &s).unwrap();
        for inst in &accel.instances {
            let b = accel.blases[0].bounds().transformed(&inst.object_to_world);
            assert!(inst.world_bounds.contains(&b) && b.max.y > 4.07, "{:?}", inst.world_bounds);
        }
        assert!(accel.bounds().max.y > 4.07);
        assert!(accel.tlas.sah_degradation() < TLAS_REBUILD_RATIO);
        assert_eq!(accel.refit_mesh(1, &moved), Err(RefitError::NoMesh { mesh: 1, meshes: 1 }));
        let rebuilt = Blas::build(&Mesh { positions: moved, ..mesh }, &scene.materials, &s);
        assert_eq!(accel.replace_blas(0, rebuilt), Ok(TlasUpdate::Refitted));
        accel.blases[0].validate(&s).unwrap();
    }
}
