//! Meshes (glTF 2.0 spec, section 3.7.2 "Meshes"): the triangle primitives
//! of a glTF mesh become one [`Mesh`] with a material per triangle.
//! Primitives over the same vertex accessors share one copy of the vertices;
//! strips and fans are turned into triangle lists by the spec's formulas
//! (section 3.7.2.1); points and lines are skipped; triangles with
//! non-finite positions or a zero cross product are dropped and counted.
//! What deforms the vertices comes along (JOINTS_0 / WEIGHTS_0 and morph
//! targets, section 3.7.2.2), for the skins the nodes bind (`skin`).
//! Before anything is converted, [`Ctx::estimate_mesh_bytes`] bounds what
//! the conversion will allocate.

use std::collections::HashMap;

use glam::{Vec2, Vec3, Vec4};
use gltf::mesh::{Mode, Semantic};

use super::accessor::{check_index_type, vector_dims};
use super::{Ctx, R};
use crate::scene::deform::MorphTarget;
use crate::scene::Mesh;

/// A vertex attribute that is imported: its semantic, its name in messages
/// and the component counts it may have.
struct Attribute {
    semantic: Semantic,
    name: &'static str,
    dims: &'static [usize],
}

const POSITION: Attribute = Attribute { semantic: Semantic::Positions, name: "POSITION", dims: &[3] };
const NORMAL: Attribute = Attribute { semantic: Semantic::Normals, name: "NORMAL", dims: &[3] };
const TEXCOORD_0: Attribute = Attribute { semantic: Semantic::TexCoords(0), name: "TEXCOORD_0", dims: &[2] };
const COLOR_0: Attribute = Attribute { semantic: Semantic::Colors(0), name: "COLOR_0", dims: &[3, 4] };
const JOINTS_0: Attribute = Attribute { semantic: Semantic::Joints(0), name: "JOINTS_0", dims: &[4] };
const WEIGHTS_0: Attribute = Attribute { semantic: Semantic::Weights(0), name: "WEIGHTS_0", dims: &[4] };
/// Every imported attribute, in the order they are read.
const ATTRIBUTES: [Attribute; 6] = [POSITION, NORMAL, TEXCOORD_0, COLOR_0, JOINTS_0, WEIGHTS_0];

/// The vertex accessors of a primitive (one per [`ATTRIBUTES`] entry, then
/// the POSITION and NORMAL of each morph target): primitives with equal
/// keys share vertices.
type VertexKey = Vec<Option<usize>>;

fn vertex_key(prim: &gltf::Primitive) -> VertexKey {
    let attributes = ATTRIBUTES.iter().map(|attr| prim.get(&attr.semantic).map(|a| a.index()));
    let targets = prim.morph_targets().flat_map(|t| [t.positions(), t.normals()].map(|a| a.map(|a| a.index())));
    attributes.chain(targets).collect()
}

/// The vertices of one primitive; the optional attributes have one entry per position.
struct VertexSet {
    positions: Vec<Vec3>,
    normals: Option<Vec<Vec3>>,
    uvs: Option<Vec<Vec2>>,
    colors: Option<Vec<Vec4>>,
    joints: Option<Vec<[u16; 4]>>,
    weights: Option<Vec<[f32; 4]>>,
    targets: Vec<TargetDeltas>,
}

/// One morph target's POSITION and NORMAL deltas (each optional).
type TargetDeltas = (Option<Vec<Vec3>>, Option<Vec<Vec3>>);

/// What may deform a converted mesh's vertices (one entry per vertex of
/// the mesh where present).
#[derive(Default)]
pub(super) struct VertexDeform {
    /// JOINTS_0 and WEIGHTS_0 as stored; empty where no primitive has
    /// them, zero for the vertices of primitives without them.
    pub(super) joints: Vec<[u16; 4]>,
    pub(super) weights: Vec<[f32; 4]>,
    /// The first triangle primitive without JOINTS_0 or WEIGHTS_0, if any
    /// (a skin cannot place its vertices).
    pub(super) unskinned: Option<usize>,
    pub(super) targets: Vec<MorphTarget>,
    /// The mesh's default morph weights (one per target).
    pub(super) weights_default: Vec<f32>,
}

/// A converted mesh, its warnings and its count of dropped degenerate triangles.
pub(super) struct ConvertedMesh {
    pub(super) mesh: Mesh,
    pub(super) deform: VertexDeform,
    pub(super) warnings: Vec<String>,
    pub(super) dropped: usize,
}

/// The mesh's name, else "mesh N".
fn mesh_label(mesh: &gltf::Mesh) -> String {
    mesh.name().map_or_else(|| format!("mesh {}", mesh.index()), str::to_string)
}

impl Ctx<'_> {
    /// Converts one glTF mesh: all its triangle primitives merged. Primitives
    /// that use the same vertex accessors (one vertex buffer, several
    /// materials) share one copy of the vertices.
    pub(super) fn convert_mesh(&self, mesh: gltf::Mesh, default_material: u32) -> R<ConvertedMesh> {
        let name = mesh_label(&mesh);
        let mut warnings = Vec::new();
        struct Prim {
            set: usize,
            triangles: Vec<[u32; 3]>,
            material: u32,
        }
        let mut sets: Vec<VertexSet> = Vec::new();
        let mut set_of: HashMap<VertexKey, usize> = HashMap::new();
        let mut prims: Vec<Prim> = Vec::new();
        let (mut points, mut lines, mut dropped, mut trailing) = (0usize, 0usize, 0usize, 0usize);
        let mut unskinned = None;
        for prim in mesh.primitives() {
            let mode = prim.mode();
            match mode {
                Mode::Points => {
                    points += 1;
                    continue;
                }
                Mode::Lines | Mode::LineLoop | Mode::LineStrip => {
                    lines += 1;
                    continue;
                }
                Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan => {}
            }
            let what = format!("mesh '{name}' primitive {}", prim.index());
            if prim.get(&JOINTS_0.semantic).is_none() || prim.get(&WEIGHTS_0.semantic).is_none() {
                unskinned.get_or_insert(prim.index());
            }
            let key = vertex_key(&prim);
            let set = match set_of.get(&key) {
                Some(&set) => set,
                None => {
                    sets.push(self.read_vertices(&prim, &what)?);
                    set_of.insert(key, sets.len() - 1);
                    sets.len() - 1
                }
            };
            let positions = &sets[set].positions;
            let n = positions.len();
            let indices: Vec<u32> = match prim.indices() {
                Some(a) => {
                    let idx = self.read_indices(&a, &format!("{what} indices"))?;
                    if let Some((k, &bad)) = idx.iter().enumerate().find(|(_, &i)| i as usize >= n) {
                        return Err(format!(
                            "{what}: index {bad} (at position {k}) is out of range: the primitive has {n} vertices"
                        ));
                    }
                    idx
                }
                None => {
                    if n > u32::MAX as usize {
                        return Err(format!("{what}: too many vertices ({n})"));
                    }
                    (0..n as u32).collect()
                }
            };
            let (raw, rest) = assemble_triangles(mode, &indices);
            trailing += rest;
            let mut triangles = Vec::with_capacity(raw.len());
            for t in raw {
                let [a, b, c] = t.map(|i| positions[i as usize]);
                let cross = (b - a).cross(c - a);
                if cross.is_finite() && cross != Vec3::ZERO {
                    triangles.push(t);
                } else {
                    dropped += 1;
                }
            }
            let material = prim.material().index().map_or(default_material, |i| i as u32);
            prims.push(Prim { set, triangles, material });
        }
        if points + lines > 0 {
            warnings.push(format!(
                "mesh '{name}': skipped {points} point and {lines} line primitive(s) (only triangles are rendered)"
            ));
        }
        if trailing > 0 {
            warnings.push(format!("mesh '{name}': ignored {trailing} trailing index(es) that do not form a triangle"));
        }
        let any_normals = sets.iter().any(|p| p.normals.is_some());
        let any_uvs = sets.iter().any(|p| p.uvs.is_some());
        let any_colors = sets.iter().any(|p| p.colors.is_some());
        let any_skin = sets.iter().any(|p| p.joints.is_some() && p.weights.is_some());
        let target_counts: Vec<usize> = sets.iter().map(|p| p.targets.len()).collect();
        let targets = target_counts.first().copied().unwrap_or(0);
        let targets = if target_counts.iter().all(|&n| n == targets) {
            targets
        } else {
            // glTF 2.0 spec, section 3.7.2.2: all primitives have the same targets.
            warnings.push(format!(
                "mesh '{name}': its primitives have different numbers of morph targets ({target_counts:?}); morph targets ignored"
            ));
            0
        };
        let vertices: usize = sets.iter().map(|p| p.positions.len()).sum();
        if vertices > u32::MAX as usize {
            return Err(format!("mesh '{name}': too many vertices ({vertices})"));
        }
        let triangles: usize = prims.iter().map(|p| p.triangles.len()).sum();
        let mut out = Mesh {
            name,
            positions: Vec::with_capacity(vertices),
            normals: Vec::with_capacity(if any_normals { vertices } else { 0 }),
            uvs: Vec::with_capacity(if any_uvs { vertices } else { 0 }),
            colors: Vec::with_capacity(if any_colors { vertices } else { 0 }),
            triangles: Vec::with_capacity(triangles),
            triangle_materials: Vec::with_capacity(triangles),
        };
        let mut deform = VertexDeform {
            unskinned,
            targets: vec![MorphTarget::default(); targets],
            weights_default: self.default_morph_weights(&mesh, targets, &mut warnings),
            ..Default::default()
        };
        let mut bases = Vec::with_capacity(sets.len());
        for v in sets {
            bases.push(out.positions.len() as u32);
            let n = v.positions.len();
            out.positions.extend(v.positions);
            if any_normals {
                append(&mut out.normals, v.normals, n, Vec3::ZERO);
            }
            if any_uvs {
                append(&mut out.uvs, v.uvs, n, Vec2::ZERO);
            }
            if any_colors {
                append(&mut out.colors, v.colors, n, Vec4::ONE);
            }
            if any_skin {
                append(&mut deform.joints, v.joints, n, [0; 4]);
                append(&mut deform.weights, v.weights, n, [0.0; 4]);
            }
            for (target, (positions, normals)) in deform.targets.iter_mut().zip(v.targets) {
                append(&mut target.positions, positions, n, Vec3::ZERO);
                append(&mut target.normals, normals, n, Vec3::ZERO);
            }
        }
        // A target without any NORMAL (or POSITION) deltas keeps its list empty.
        for t in &mut deform.targets {
            for list in [&mut t.positions, &mut t.normals] {
                if list.iter().all(|d| *d == Vec3::ZERO) {
                    list.clear();
                }
            }
        }
        for p in prims {
            let base = bases[p.set];
            out.triangle_materials.extend(std::iter::repeat_n(p.material, p.triangles.len()));
            out.triangles.extend(p.triangles.into_iter().map(|t| t.map(|i| i + base)));
        }
        if out.triangles.is_empty() && points + lines == 0 {
            warnings.push(format!("mesh '{}' has no triangles; its instances are skipped", out.name));
        }
        Ok(ConvertedMesh { mesh: out, deform, warnings, dropped })
    }

    /// The mesh's `weights` (one per morph target), else zeros.
    fn default_morph_weights(&self, mesh: &gltf::Mesh, targets: usize, warnings: &mut Vec<String>) -> Vec<f32> {
        match mesh.weights() {
            Some(w) if w.len() == targets && w.iter().all(|w| w.is_finite()) => w.to_vec(),
            Some(w) => {
                warnings.push(format!(
                    "mesh '{}': its {} default morph weights do not fit its {targets} targets (or are not finite); zeros used",
                    mesh_label(mesh),
                    w.len()
                ));
                vec![0.0; targets]
            }
            None => vec![0.0; targets],
        }
    }

    /// POSITION, NORMAL, TEXCOORD_0 and COLOR_0 of a primitive, checked to
    /// have the same count.
    fn read_vertices(&self, prim: &gltf::Primitive, what: &str) -> R<VertexSet> {
        let pos_acc = prim.get(&POSITION.semantic).ok_or(format!("{what}: no POSITION attribute"))?;
        let positions: Vec<Vec3> = self
            .read_floats::<3>(&pos_acc, &format!("{what} POSITION"), POSITION.dims, 0.0)?
            .into_iter()
            .map(Vec3::from)
            .collect();
        let n = positions.len();
        let normals = self.read_attribute::<3>(prim, &NORMAL, what, 0.0, n)?;
        let uvs = self.read_attribute::<2>(prim, &TEXCOORD_0, what, 0.0, n)?;
        let colors = self.read_attribute::<4>(prim, &COLOR_0, what, 1.0, n)?;
        let joints = self.read_skin_attribute(prim, &JOINTS_0, what, n, |a, w| self.read_joints(a, w))?;
        let weights = self.read_skin_attribute(prim, &WEIGHTS_0, what, n, |a, w| self.read_weights(a, w))?;
        let mut targets = Vec::new();
        for (k, t) in prim.morph_targets().enumerate() {
            let delta = |acc: Option<gltf::Accessor>, attr: &str| -> R<Option<Vec<Vec3>>> {
                let Some(acc) = acc else { return Ok(None) };
                let what = format!("{what} morph target {k} {attr}");
                let v = self.read_floats::<3>(&acc, &what, &[3], 0.0)?;
                if v.len() != n {
                    return Err(format!("{what} has {} elements but POSITION has {n}", v.len()));
                }
                Ok(Some(v.into_iter().map(Vec3::from).collect()))
            };
            targets.push((delta(t.positions(), "POSITION")?, delta(t.normals(), "NORMAL")?));
        }
        Ok(VertexSet {
            positions,
            normals: normals
                .map(|v| v.into_iter().map(|n| Vec3::from(n).try_normalize().unwrap_or(Vec3::ZERO)).collect()),
            uvs: uvs.map(|v| v.into_iter().map(Vec2::from).collect()),
            colors: colors.map(|v| v.into_iter().map(Vec4::from).collect()),
            joints,
            weights,
            targets,
        })
    }

    /// JOINTS_0 or WEIGHTS_0 of `prim` read by `read`, checked to have the
    /// `count` elements of POSITION.
    fn read_skin_attribute<T>(
        &self,
        prim: &gltf::Primitive,
        attr: &Attribute,
        what: &str,
        count: usize,
        read: impl Fn(&gltf::Accessor, &str) -> R<Vec<T>>,
    ) -> R<Option<Vec<T>>> {
        let Some(acc) = prim.get(&attr.semantic) else { return Ok(None) };
        let v = read(&acc, &format!("{what} {}", attr.name))?;
        if v.len() != count {
            return Err(format!("{what}: {} has {} elements but POSITION has {count}", attr.name, v.len()));
        }
        Ok(Some(v))
    }

    /// An optional vertex attribute of `prim` as `N` floats per vertex
    /// (missing components `pad`), checked to have the `count` elements of
    /// POSITION.
    fn read_attribute<const N: usize>(
        &self,
        prim: &gltf::Primitive,
        attr: &Attribute,
        what: &str,
        pad: f32,
        count: usize,
    ) -> R<Option<Vec<[f32; N]>>> {
        let Some(acc) = prim.get(&attr.semantic) else { return Ok(None) };
        let v = self.read_floats::<N>(&acc, &format!("{what} {}", attr.name), attr.dims, pad)?;
        if v.len() != count {
            return Err(format!("{what}: {} has {} elements but POSITION has {count}", attr.name, v.len()));
        }
        Ok(Some(v))
    }

    /// An upper bound of the bytes the converted meshes need, from the
    /// declared counts alone, after checking that every accessor involved
    /// fits its data (each one is then bounded by the file, but many meshes
    /// can share one accessor).
    pub(super) fn estimate_mesh_bytes(&self, meshes: &[usize]) -> R<u64> {
        let mut total = 0u64;
        for &m in meshes {
            let Some(mesh) = self.doc.meshes().nth(m) else { continue };
            let name = mesh_label(&mesh);
            let mut seen: Vec<VertexKey> = Vec::new();
            for prim in mesh.primitives() {
                if !matches!(prim.mode(), Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan) {
                    continue;
                }
                let what = format!("mesh '{name}' primitive {}", prim.index());
                for attr in &ATTRIBUTES {
                    if let Some(a) = prim.get(&attr.semantic) {
                        let what = format!("{what} {}", attr.name);
                        vector_dims(&a, &what, attr.dims)?;
                        self.check_bounds(&a, &what)?;
                    }
                }
                for (k, t) in prim.morph_targets().enumerate() {
                    for (a, attr) in [(t.positions(), "POSITION"), (t.normals(), "NORMAL")] {
                        if let Some(a) = a {
                            let what = format!("{what} morph target {k} {attr}");
                            vector_dims(&a, &what, &[3])?;
                            self.check_bounds(&a, &what)?;
                        }
                    }
                }
                if let Some(a) = prim.indices() {
                    let what = format!("{what} indices");
                    check_index_type(&a, &what)?;
                    self.check_bounds(&a, &what)?;
                }
                let n = prim.get(&POSITION.semantic).map_or(0, |a| a.count() as u64);
                let key = vertex_key(&prim);
                if !seen.contains(&key) {
                    // As if every attribute were present; skin, morph deltas
                    // and the rest copy of a deformed mesh.
                    let targets = prim.morph_targets().len() as u64;
                    let per_vertex = 12 + 12 + 8 + 16 + 8 + 16 + 24 + targets * 24;
                    total = total.saturating_add(n.saturating_mul(per_vertex));
                    seen.push(key);
                }
                let indices = prim.indices().map_or(n, |a| a.count() as u64);
                // Indices read as u32, then up to one 12-byte triangle + material per index.
                total = total.saturating_add(indices.saturating_mul(4 + 16));
            }
        }
        Ok(total)
    }
}

/// Appends a vertex set's optional attribute to `dst`, or `n` copies of
/// `fill` where the set does not have it.
fn append<T: Clone>(dst: &mut Vec<T>, src: Option<Vec<T>>, n: usize, fill: T) {
    match src {
        Some(x) => dst.extend(x),
        None => dst.resize(dst.len() + n, fill),
    }
}

/// Triangles from an index list in the given mode, and the count of
/// trailing indices that form no triangle (list mode only).
fn assemble_triangles(mode: Mode, idx: &[u32]) -> (Vec<[u32; 3]>, usize) {
    match mode {
        Mode::Triangles => (idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(), idx.len() % 3),
        // glTF spec: p_i = {v_i, v_{i+(1+i%2)}, v_{i+(2-i%2)}}
        Mode::TriangleStrip => {
            ((0..idx.len().saturating_sub(2)).map(|i| [idx[i], idx[i + 1 + i % 2], idx[i + 2 - i % 2]]).collect(), 0)
        }
        // glTF spec: p_i = {v_{i+1}, v_{i+2}, v_0}
        Mode::TriangleFan => ((0..idx.len().saturating_sub(2)).map(|i| [idx[i + 1], idx[i + 2], idx[0]]).collect(), 0),
        _ => (Vec::new(), 0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strips_and_fans_follow_the_spec() {
        let idx = [0, 1, 2, 3, 4];
        let (t, rest) = assemble_triangles(Mode::TriangleStrip, &idx);
        assert_eq!(t, vec![[0, 1, 2], [1, 3, 2], [2, 3, 4]]);
        assert_eq!(rest, 0);
        let (t, _) = assemble_triangles(Mode::TriangleFan, &idx);
        assert_eq!(t, vec![[1, 2, 0], [2, 3, 0], [3, 4, 0]]);
        let (t, rest) = assemble_triangles(Mode::Triangles, &idx);
        assert_eq!(t, vec![[0, 1, 2]]);
        assert_eq!(rest, 2);
        assert!(assemble_triangles(Mode::TriangleStrip, &[0, 1]).0.is_empty());
    }
}
