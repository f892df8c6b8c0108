//! Skins and morph targets (glTF 2.0 spec, sections 3.7.3 "Skins" and
//! 3.7.2.2 "Morph Targets") bound to the instances that use them: each
//! node that places a mesh with a skin or with morph targets gets a
//! [`Deformer`] over its own copy of the mesh (the mesh itself when no
//! other node uses it). A skinned instance is placed by its joints, so its
//! transform is the identity (the `EXT_mesh_gpu_instancing` one under it,
//! if any).
//!
//! Refused with an error naming the skin: inverse bind matrices that are
//! not MAT4 floats, or fewer than the joints. Drawn without the skin, with
//! a warning naming it: a joint outside the scene, non-finite inverse bind
//! matrices, a primitive without JOINTS_0 / WEIGHTS_0, and vertices whose
//! weights are not finite, negative or all zero, or that weigh a joint the
//! skin does not have. Missing inverse bind matrices are identities (the
//! spec's default); weights are normalised to sum one.

use std::sync::Arc;

use glam::{Affine3A, Mat4};

use super::mesh::VertexDeform;
use super::nodes::PlacedMesh;
use super::{Ctx, R};
use crate::scene::animation::Visit;
use crate::scene::deform::{Deformation, Deformer, Morph, Skin};
use crate::scene::Mesh;

/// A skin as the file has it.
pub(super) struct SkinDef {
    name: String,
    /// glTF node of each joint.
    joints: Vec<usize>,
    inverse_bind: Vec<Affine3A>,
}

/// The meshes, instances and placements the binding rewrites.
pub(super) struct Bound<'a> {
    pub(super) meshes: &'a mut Vec<Mesh>,
    /// Per scene mesh, what may deform it.
    pub(super) deforms: &'a [VertexDeform],
    /// Per instance: its placement and scene mesh; the transform of a
    /// skinned one becomes its `EXT_mesh_gpu_instancing` transform and its
    /// visit None.
    pub(super) placed: &'a mut [(PlacedMesh, u32)],
    pub(super) visits: &'a [Visit],
}

impl Ctx<'_> {
    /// Every skin of the file, in file order.
    pub(super) fn read_skins(&self) -> R<Vec<SkinDef>> {
        self.doc
            .skins()
            .map(|skin| {
                let name = skin.name().map_or_else(|| format!("skin {}", skin.index()), str::to_string);
                let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
                let inverse_bind = match skin.inverse_bind_matrices() {
                    None => vec![Affine3A::IDENTITY; joints.len()],
                    Some(acc) => {
                        let what = format!("skin '{name}' inverseBindMatrices");
                        let m = self.read_matrices(&acc, &what)?;
                        if m.len() < joints.len() {
                            return Err(format!("{what}: {} matrices for {} joints", m.len(), joints.len()));
                        }
                        m.iter().take(joints.len()).map(|c| Affine3A::from_mat4(Mat4::from_cols_array(c))).collect()
                    }
                };
                Ok(SkinDef { name, joints, inverse_bind })
            })
            .collect()
    }
}

/// Gives each instance whose node has a skin, or whose mesh has morph
/// targets, a deformer (see the module documentation).
pub(super) fn bind(doc: &gltf::Document, skins: &[SkinDef], b: Bound, warnings: &mut Vec<String>) -> Vec<Deformer> {
    let mut first_visit = vec![None; doc.nodes().len()];
    for (i, v) in b.visits.iter().enumerate().rev() {
        first_visit[v.node as usize] = Some(i as u32);
    }
    // Visits placing each scene mesh (a mesh of several must be copied to deform).
    let mut users: Vec<Vec<u32>> = vec![Vec::new(); b.meshes.len()];
    for (p, mesh) in b.placed.iter() {
        if !users[*mesh as usize].contains(&p.visit) {
            users[*mesh as usize].push(p.visit);
        }
    }
    let mut deformers: Vec<Deformer> = Vec::new();
    // (visit, source mesh) -> the deformed mesh and whether it is skinned,
    // for the instances of one node.
    type Deformed = Option<(u32, bool)>;
    let mut done: Vec<((u32, u32), Deformed)> = Vec::new();
    for i in 0..b.placed.len() {
        let (visit, source) = (b.placed[i].0.visit, b.placed[i].1);
        let deformed = match done.iter().find(|(k, _)| *k == (visit, source)) {
            Some(&(_, m)) => m,
            None => {
                let node = doc.nodes().nth(b.visits[visit as usize].node as usize).expect("a walked node");
                let made = deformation(
                    &node,
                    &b.meshes[source as usize],
                    &b.deforms[source as usize],
                    skins,
                    &first_visit,
                    warnings,
                );
                let m = made.map(|d| {
                    let m = if users[source as usize].len() == 1 {
                        source
                    } else {
                        b.meshes.push(b.meshes[source as usize].clone());
                        b.meshes.len() as u32 - 1
                    };
                    let skinned = d.skin.is_some();
                    deformers.push(Deformer { mesh: m, deformation: Arc::new(d), pose: None });
                    (m, skinned)
                });
                done.push(((visit, source), m));
                m
            }
        };
        if let Some((m, skinned)) = deformed {
            let (p, mesh) = &mut b.placed[i];
            *mesh = m;
            if skinned {
                p.world = p.extra.unwrap_or(Affine3A::IDENTITY);
                p.skinned = true;
            }
        }
    }
    deformers
}

/// What deforms `mesh` at `node`: its skin (if usable) and morph targets;
/// None if neither.
fn deformation(
    node: &gltf::Node,
    mesh: &Mesh,
    deform: &VertexDeform,
    skins: &[SkinDef],
    first_visit: &[Option<u32>],
    warnings: &mut Vec<String>,
) -> Option<Deformation> {
    let skin = node.skin().and_then(|s| match bind_skin(&skins[s.index()], mesh, deform, first_visit) {
        Ok(skin) => Some(skin),
        Err(e) => {
            let node = node.name().map_or_else(|| format!("node {}", node.index()), |n| format!("node '{n}'"));
            warnings.push(format!(
                "skin '{}' of {node} (mesh '{}'): {e}; drawn without the skin",
                skins[s.index()].name,
                mesh.name
            ));
            None
        }
    });
    let morph = (!deform.targets.is_empty()).then(|| {
        let targets = deform.targets.len();
        let weights = match node.weights() {
            Some(w) if w.len() == targets && w.iter().all(|w| w.is_finite()) => w.to_vec(),
            Some(w) => {
                warnings.push(format!(
                    "node {}: its {} morph weights do not fit the {targets} targets of mesh '{}' (or are not finite); the mesh's used",
                    node.index(),
                    w.len(),
                    mesh.name
                ));
                deform.weights_default.clone()
            }
            None => deform.weights_default.clone(),
        };
        Morph { targets: deform.targets.clone(), node: node.index() as u32, weights }
    });
    (skin.is_some() || morph.is_some()).then(|| Deformation {
        name: mesh.name.clone(),
        rest_positions: mesh.positions.clone(),
        rest_normals: mesh.normals.clone(),
        morph,
        skin,
    })
}

/// The skin bound to the mesh's vertices, or why it cannot be.
fn bind_skin(def: &SkinDef, mesh: &Mesh, deform: &VertexDeform, first_visit: &[Option<u32>]) -> Result<Skin, String> {
    if let Some(p) = deform.unskinned {
        return Err(format!("primitive {p} has no JOINTS_0 or WEIGHTS_0"));
    }
    if deform.joints.len() != mesh.positions.len() {
        return Err("the mesh has no JOINTS_0 / WEIGHTS_0".into());
    }
    if def.joints.len() > u16::MAX as usize + 1 {
        return Err(format!("{} joints, more than JOINTS_0 can index", def.joints.len()));
    }
    let joints = def
        .joints
        .iter()
        .map(|&n| first_visit[n].ok_or(format!("joint node {n} is not in the scene")))
        .collect::<Result<Vec<u32>, String>>()?;
    if let Some(k) = def.inverse_bind.iter().position(|m| !m.is_finite()) {
        return Err(format!("inverse bind matrix {k} is not finite"));
    }
    let mut weights = Vec::with_capacity(deform.weights.len());
    let mut bad: Option<(usize, String)> = None;
    let mut bad_count = 0;
    for (v, (j, w)) in deform.joints.iter().zip(&deform.weights).enumerate() {
        let sum: f32 = w.iter().sum();
        let problem = if !w.iter().all(|x| x.is_finite() && *x >= 0.0) {
            Some(format!("weights {w:?}"))
        } else if !(sum > 0.0) {
            Some("all weights zero".into())
        } else {
            (0..4)
                .find(|&k| w[k] > 0.0 && j[k] as usize >= joints.len())
                .map(|k| format!("joint index {} (the skin has {} joints)", j[k], joints.len()))
        };
        match problem {
            Some(p) => {
                bad_count += 1;
                bad.get_or_insert((v, p));
            }
            None => weights.push(w.map(|x| x / sum)),
        }
    }
    if let Some((v, p)) = bad {
        return Err(format!("{bad_count} vertex(es) cannot be skinned, the first vertex {v}: {p}"));
    }
    Ok(Skin {
        name: def.name.clone(),
        joints,
        inverse_bind: def.inverse_bind.clone(),
        vertex_joints: deform.joints.clone(),
        vertex_weights: weights,
    })
}
