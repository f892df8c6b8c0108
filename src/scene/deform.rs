//! Deformed meshes (glTF 2.0 spec, sections 3.7.2.2 "Morph Targets" and
//! 3.7.3 "Skins"): a deformed mesh's vertices are recomputed from its rest
//! vertices whenever its pose changes. Morph targets come first: each
//! target's POSITION (and NORMAL) deltas are added, times its weight. Then
//! the skin: linear blend skinning, `p' = sum_k w_k J[j_k] p` with the
//! joint matrices `J = world(joint) * inverseBind`, blended before they
//! are applied, and normals through the cofactor of the blended matrix (the
//! inverse transpose up to scale, right for any scale), renormalised.
//!
//! A skinned mesh's own node transform is ignored (the joints place it), so
//! its instance stays at identity. Deformation happens in the scene;
//! `Accel::update` then refits the mesh's BLAS (`Blas::refit`).

use std::sync::Arc;

use glam::{Affine3A, Mat3A, Vec3, Vec3A};
use rayon::prelude::*;

use super::{Mesh, Scene};

/// Vertices deformed on one thread below this count.
const PARALLEL_VERTICES: usize = 4096;

/// A skin bound to one mesh's vertices.
#[derive(Clone, Debug, PartialEq)]
pub struct Skin {
    /// The skin's name, for messages.
    pub name: String,
    /// The node visit (`NodeTree::visits` index) of each joint.
    pub joints: Vec<u32>,
    /// Per joint: the mesh's bind space to the joint's space.
    pub inverse_bind: Vec<Affine3A>,
    /// Per vertex: four indices into `joints` and their weights (summing to
    /// one; a joint of weight zero is not read).
    pub vertex_joints: Vec<[u16; 4]>,
    pub vertex_weights: Vec<[f32; 4]>,
}

/// One morph target: per-vertex deltas (each list empty or one per vertex).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MorphTarget {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
}

/// A mesh's morph targets and what weighs them.
#[derive(Clone, Debug, PartialEq)]
pub struct Morph {
    pub targets: Vec<MorphTarget>,
    /// The glTF node whose `weights` channels animate them.
    pub node: u32,
    /// The weights when no channel animates them (the node's, else the
    /// mesh's, else zeros): one per target.
    pub weights: Vec<f32>,
}

/// What deforms one mesh, and its rest vertices.
#[derive(Clone, Debug, PartialEq)]
pub struct Deformation {
    /// The mesh's name, for messages.
    pub name: String,
    pub rest_positions: Vec<Vec3>,
    /// Empty, or one per vertex (as `Mesh::normals`).
    pub rest_normals: Vec<Vec3>,
    pub morph: Option<Morph>,
    pub skin: Option<Skin>,
}

/// The inputs of a deformation at one time: the joint matrices and the
/// morph weights.
#[derive(Clone, Debug, Default)]
pub struct Pose {
    pub joints: Vec<Affine3A>,
    pub weights: Vec<f32>,
}

impl Pose {
    /// Equal bit for bit: the same pose deforms to the same vertices.
    fn same(&self, other: &Pose) -> bool {
        let bits = |m: &Affine3A| m.to_cols_array().map(f32::to_bits);
        self.joints.len() == other.joints.len()
            && self.joints.iter().zip(&other.joints).all(|(a, b)| bits(a) == bits(b))
            && self.weights.iter().map(|w| w.to_bits()).eq(other.weights.iter().map(|w| w.to_bits()))
    }
}

/// A deformed mesh of the scene: which one, how, and the pose it shows.
#[derive(Clone, Debug)]
pub struct Deformer {
    /// The `Scene::meshes` entry it writes.
    pub mesh: u32,
    /// Shared: cloning a scene does not copy the rest vertices.
    pub deformation: Arc<Deformation>,
    /// The pose the mesh's vertices show (None: the file's rest vertices).
    pub pose: Option<Pose>,
}

impl Deformation {
    /// The pose given the world transform of every node visit and the
    /// animated weights (None: the static ones).
    pub fn pose(&self, world: &[Affine3A], weights: Option<Vec<f32>>) -> Pose {
        let joints = self.skin.as_ref().map_or_else(Vec::new, |s| {
            s.joints.iter().zip(&s.inverse_bind).map(|(&v, ibm)| world[v as usize] * *ibm).collect()
        });
        let weights = match (&self.morph, weights) {
            (None, _) => Vec::new(),
            (Some(m), Some(mut w)) => {
                w.resize(m.targets.len(), 0.0);
                w
            }
            (Some(m), None) => m.weights.clone(),
        };
        Pose { joints, weights }
    }

    /// Writes the vertices (and normals) of `pose` into `mesh`, in parallel
    /// for large meshes.
    pub fn apply(&self, pose: &Pose, mesh: &mut Mesh) {
        let normals = !self.rest_normals.is_empty() && mesh.normals.len() == mesh.positions.len();
        if normals {
            mesh.positions
                .par_iter_mut()
                .zip(mesh.normals.par_iter_mut())
                .enumerate()
                .with_min_len(PARALLEL_VERTICES)
                .for_each(|(i, (p, n))| (*p, *n) = self.vertex(pose, i, true));
        } else {
            mesh.positions
                .par_iter_mut()
                .enumerate()
                .with_min_len(PARALLEL_VERTICES)
                .for_each(|(i, p)| *p = self.vertex(pose, i, false).0);
        }
    }

    /// Vertex `i` (and its normal, if asked) in `pose`.
    fn vertex(&self, pose: &Pose, i: usize, normal: bool) -> (Vec3, Vec3) {
        let mut p = self.rest_positions[i];
        let mut n = if normal { self.rest_normals[i] } else { Vec3::ZERO };
        if let Some(m) = &self.morph {
            for (t, &w) in m.targets.iter().zip(&pose.weights) {
                if w != 0.0 {
                    if let Some(d) = t.positions.get(i) {
                        p += *d * w;
                    }
                    if let (true, Some(d)) = (normal, t.normals.get(i)) {
                        n += *d * w;
                    }
                }
            }
        }
        if let Some(s) = &self.skin {
            let m = blend(&pose.joints, s.vertex_joints[i], s.vertex_weights[i]);
            p = m.transform_point3(p);
            if normal {
                n = cofactor(m.matrix3) * n;
            }
        }
        (p, if normal { n.normalize_or_zero() } else { n })
    }
}

/// `sum_k w_k J[j_k]` over the weights that are not zero.
fn blend(joints: &[Affine3A], j: [u16; 4], w: [f32; 4]) -> Affine3A {
    let (mut m, mut t) = (Mat3A::ZERO, Vec3A::ZERO);
    for k in 0..4 {
        if w[k] != 0.0 {
            let a = &joints[j[k] as usize];
            m += a.matrix3 * w[k];
            t += a.translation * w[k];
        }
    }
    Affine3A { matrix3: m, translation: t }
}

/// The cofactor matrix of `m`: `det(m) * m^-T`, signed so that it keeps
/// the orientation of normals under mirroring (then `m^-T` up to a positive
/// scale); zero for a singular `m` (the geometric normal is used).
fn cofactor(m: Mat3A) -> Mat3A {
    let c = Mat3A::from_cols(m.y_axis.cross(m.z_axis), m.z_axis.cross(m.x_axis), m.x_axis.cross(m.y_axis));
    if m.determinant() < 0.0 {
        -c
    } else {
        c
    }
}

impl Scene {
    /// Brings every deformed mesh to its pose for these node world
    /// transforms (per visit) and animated morph weights (per glTF node;
    /// None: the static weights). A mesh whose pose did not change (bit for
    /// bit) is left alone. Returns the meshes whose vertices changed.
    pub fn deform(&mut self, world: &[Affine3A], weights: &dyn Fn(u32) -> Option<Vec<f32>>) -> Vec<u32> {
        let mut changed = Vec::new();
        for d in &mut self.deformers {
            let animated = d.deformation.morph.as_ref().and_then(|m| weights(m.node));
            let pose = d.deformation.pose(world, animated);
            if d.pose.as_ref().is_some_and(|p| p.same(&pose)) {
                continue;
            }
            d.deformation.apply(&pose, &mut self.meshes[d.mesh as usize]);
            d.pose = Some(pose);
            changed.push(d.mesh);
        }
        changed
    }
}

#[cfg(test)]
mod tests {
    use glam::Quat;

    use super::*;

    fn skinned(positions: Vec<Vec3>, normals: Vec<Vec3>, joints: Vec<[u16; 4]>, weights: Vec<[f32; 4]>) -> Deformation {
        Deformation {
            name: "m".into(),
            rest_positions: positions,
            rest_normals: normals,
            morph: None,
            skin: Some(Skin {
                name: "s".into(),
                joints: vec![0, 1],
                inverse_bind: vec![Affine3A::IDENTITY, Affine3A::from_translation(-Vec3::Y)],
                vertex_joints: joints,
                vertex_weights: weights,
            }),
        }
    }

    #[test]
    fn linear_blend_skinning_blends_the_joint_matrices() {
        // Joint 1 at y = 1 turned 90 degrees about z; a vertex at y = 2 fully
        // on it, one at y = 1 half on each joint.
        let d = skinned(
            vec![Vec3::new(-0.5, 2.0, 0.0), Vec3::new(-0.5, 1.0, 0.0)],
            vec![Vec3::X, Vec3::X],
            vec![[0, 1, 0, 0], [0, 1, 0, 0]],
            vec![[0.0, 1.0, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0]],
        );
        let world = [
            Affine3A::IDENTITY,
            Affine3A::from_rotation_translation(Quat::from_rotation_z(std::f32::consts::FRAC_PI_2), Vec3::Y),
        ];
        let pose = d.pose(&world, None);
        let mut mesh = Mesh { positions: vec![Vec3::ZERO; 2], normals: vec![Vec3::ZERO; 2], ..Default::default() };
        d.apply(&pose, &mut mesh);
        // (-0.5, 1) from the joint, turned: (-1, -0.5), back at the joint: (-1, 0.5).
        assert!((mesh.positions[0] - Vec3::new(-1.0, 0.5, 0.0)).length() < 1e-6, "{}", mesh.positions[0]);
        // Half of (-0.5, 1) and half of (0, 0.5).
        assert!((mesh.positions[1] - Vec3::new(-0.25, 0.75, 0.0)).length() < 1e-6, "{}", mesh.positions[1]);
        assert!((mesh.normals[0] - Vec3::Y).length() < 1e-6, "{}", mesh.normals[0]);
        // Half of x and half of y, renormalised.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert!((mesh.normals[1] - Vec3::new(h, h, 0.0)).length() < 1e-6, "{}", mesh.normals[1]);
    }

    #[test]
    fn normals_follow_non_uniform_scale_and_mirroring() {
        let d = skinned(
            vec![Vec3::ZERO],
            vec![Vec3::new(1.0, 1.0, 0.0).normalize()],
            vec![[0; 4]],
            vec![[1.0, 0.0, 0.0, 0.0]],
        );
        for (scale, want) in [
            (Vec3::new(2.0, 1.0, 1.0), Vec3::new(1.0, 2.0, 0.0)),
            (Vec3::new(-1.0, 1.0, 1.0), Vec3::new(-1.0, 1.0, 0.0)),
        ] {
            let pose = Pose { joints: vec![Affine3A::from_scale(scale), Affine3A::IDENTITY], weights: vec![] };
            let mut mesh = Mesh { positions: vec![Vec3::ZERO], normals: vec![Vec3::ZERO], ..Default::default() };
            d.apply(&pose, &mut mesh);
            assert!((mesh.normals[0] - want.normalize()).length() < 1e-6, "{scale}: {}", mesh.normals[0]);
        }
    }

    #[test]
    fn morph_targets_add_weighted_deltas_before_the_skin() {
        let mut d = skinned(vec![Vec3::ZERO], vec![], vec![[1, 0, 0, 0]], vec![[1.0, 0.0, 0.0, 0.0]]);
        d.morph = Some(Morph {
            targets: vec![
                MorphTarget { positions: vec![Vec3::X], normals: vec![] },
                MorphTarget { positions: vec![Vec3::Z], normals: vec![] },
            ],
            node: 0,
            weights: vec![0.5, 0.0],
        });
        // Joint 1 at y = 3, bound at y = 1: it lifts by 2.
        let world = [Affine3A::IDENTITY, Affine3A::from_translation(Vec3::Y * 3.0)];
        let mut mesh = Mesh { positions: vec![Vec3::ZERO], ..Default::default() };
        let pose = d.pose(&world, None);
        assert_eq!(pose.weights, vec![0.5, 0.0]);
        d.apply(&pose, &mut mesh);
        // 0.5 x, then moved up by 3 - 1 = 2 by joint 1.
        assert_eq!(mesh.positions[0], Vec3::new(0.5, 2.0, 0.0));
        // Animated weights replace the static ones (missing ones are zero).
        let pose = d.pose(&world, Some(vec![1.0]));
        assert_eq!(pose.weights, vec![1.0, 0.0]);
        d.apply(&pose, &mut mesh);
        assert_eq!(mesh.positions[0], Vec3::new(1.0, 2.0, 0.0));
    }

    #[test]
    fn a_pose_that_did_not_change_leaves_the_mesh() {
        let d = skinned(vec![Vec3::Y], vec![], vec![[1, 0, 0, 0]], vec![[1.0, 0.0, 0.0, 0.0]]);
        let mut scene = Scene {
            meshes: vec![Mesh { positions: vec![Vec3::Y], ..Default::default() }],
            deformers: vec![Deformer { mesh: 0, deformation: Arc::new(d), pose: None }],
            ..Default::default()
        };
        let world = [Affine3A::IDENTITY, Affine3A::from_translation(Vec3::X)];
        assert_eq!(scene.deform(&world, &|_| None), vec![0]);
        assert_eq!(scene.meshes[0].positions[0], Vec3::new(1.0, 0.0, 0.0));
        assert!(scene.deform(&world, &|_| None).is_empty(), "the same pose again");
        let world = [Affine3A::IDENTITY, Affine3A::from_translation(Vec3::Z)];
        assert_eq!(scene.deform(&world, &|_| None), vec![0]);
    }
}
