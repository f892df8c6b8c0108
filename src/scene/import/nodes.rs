//! The node hierarchy (glTF 2.0 spec, section 3.5 "Scenes"): the chosen
//! scene is walked with world transforms composed from each node's matrix or
//! TRS (section 3.5.3 "Transformations"); each (node, mesh) pair becomes a
//! placed mesh, `EXT_mesh_gpu_instancing` adds one per TRS entry, and the
//! nodes' perspective cameras (section 3.10) and `KHR_lights_punctual`
//! lights are placed in world space. Cycles are refused (section 3.5.2
//! "Nodes and Hierarchy" requires disjoint strict trees); a node with
//! several parents is tolerated, the walk bounded by `MAX_NODE_VISITS`.

use glam::{Affine3A, Mat4, Quat, Vec3};
use gltf::json;

use super::{summarize, Ctx, MAX_INSTANCES, MAX_NODE_VISITS, R};
use crate::scene::animation::{Local, Trs, Visit};
use crate::scene::{Camera, Instance, Light, LightKind};

/// Refuses cycles anywhere in the node graph.
pub(super) fn check_node_graph(doc: &gltf::Document) -> R<()> {
    let nodes = &doc.as_json().nodes;
    // 0 = unvisited, 1 = on the current path, 2 = done.
    let mut state = vec![0u8; nodes.len()];
    for start in 0..nodes.len() {
        if state[start] != 0 {
            continue;
        }
        let mut stack: Vec<(usize, usize)> = vec![(start, 0)];
        state[start] = 1;
        while let Some(top) = stack.last_mut() {
            let (n, k) = *top;
            top.1 += 1;
            let children = nodes[n].children.as_deref().unwrap_or(&[]);
            if let Some(child) = children.get(k) {
                let c = child.value();
                match state.get(c) {
                    Some(1) => {
                        let name =
                            |i: usize| nodes[i].name.clone().map_or(format!("node {i}"), |s| format!("node {i} '{s}'"));
                        return Err(format!(
                            "cycle in the node hierarchy: {} is its own ancestor (via {})",
                            name(c),
                            name(n)
                        ));
                    }
                    Some(0) => {
                        state[c] = 1;
                        stack.push((c, 0));
                    }
                    Some(_) => {}
                    None => return Err(format!("node {n} has child {c}, which does not exist")),
                }
            } else {
                state[n] = 2;
                stack.pop();
            }
        }
    }
    Ok(())
}

/// A (node, mesh) pair with its world transform.
pub(super) struct PlacedMesh {
    pub(super) mesh: usize,
    pub(super) world: Affine3A,
    pub(super) name: String,
    /// The visit that placed it and the `EXT_mesh_gpu_instancing` transform under its node.
    pub(super) visit: u32,
    pub(super) extra: Option<Affine3A>,
    /// Skinned: its joints place it, not its node (`deform::bind`).
    pub(super) skinned: bool,
}

/// What the walk placed in world space, and the walk itself (for animations).
#[derive(Default)]
pub(super) struct Placed {
    pub(super) meshes: Vec<PlacedMesh>,
    pub(super) cameras: Vec<Camera>,
    pub(super) lights: Vec<Light>,
    pub(super) visits: Vec<Visit>,
    /// The visit of each camera and light.
    pub(super) camera_visits: Vec<u32>,
    pub(super) light_visits: Vec<u32>,
}

/// The node's name, else "node N".
fn node_label(node: &gltf::Node) -> String {
    node.name().map_or_else(|| format!("node {}", node.index()), str::to_string)
}

/// The node's matrix, or its translation, rotation and scale.
pub(super) fn local_transform(node: &gltf::Node) -> Local {
    match node.transform() {
        gltf::scene::Transform::Matrix { matrix } => {
            Local::Matrix(Affine3A::from_mat4(Mat4::from_cols_array_2d(&matrix)))
        }
        gltf::scene::Transform::Decomposed { translation, rotation, scale } => Local::Trs(Trs {
            translation: Vec3::from(translation),
            rotation: Quat::from_array(rotation),
            scale: Vec3::from(scale),
        }),
    }
}

impl Ctx<'_> {
    /// Walks the chosen scene: instances, cameras and lights in world space.
    /// `keep_singular`: an animated file keeps instances whose transform is
    /// singular at rest (an animation may scale them up from zero; the BVH
    /// leaves them out while they are singular).
    pub(super) fn walk_scene(&self, keep_singular: bool, warnings: &mut Vec<String>) -> R<Placed> {
        let doc = self.doc;
        let roots: Vec<gltf::Node> = match doc.default_scene().or_else(|| doc.scenes().next()) {
            Some(scene) => scene.nodes().collect(),
            None => {
                let mut is_child = vec![false; doc.nodes().len()];
                for n in doc.nodes() {
                    for c in n.children() {
                        is_child[c.index()] = true;
                    }
                }
                let roots: Vec<gltf::Node> = doc.nodes().filter(|n| !is_child[n.index()]).collect();
                if !roots.is_empty() {
                    warnings.push(format!("the file has no scene; showing its {} root nodes", roots.len()));
                }
                roots
            }
        };
        let mut placed = Placed::default();
        let mut singular: Vec<String> = Vec::new();
        let mut visits = 0usize;
        // (node, parent's world transform, parent's visit)
        let mut stack: Vec<(gltf::Node, Affine3A, Option<u32>)> =
            roots.into_iter().rev().map(|n| (n, Affine3A::IDENTITY, None)).collect();
        while let Some((node, parent, parent_visit)) = stack.pop() {
            visits += 1;
            if visits > MAX_NODE_VISITS {
                return Err(format!(
                    "the node hierarchy needs more than {MAX_NODE_VISITS} node visits (nodes shared by several parents?)"
                ));
            }
            let visit = placed.visits.len() as u32;
            placed.visits.push(Visit { node: node.index() as u32, parent: parent_visit });
            let world = parent * local_transform(&node).affine();
            let label = node_label(&node);
            if let Some(mesh) = node.mesh() {
                let mut transforms = Vec::new();
                match node.extension_value("EXT_mesh_gpu_instancing") {
                    Some(ext) => {
                        for (i, t) in self.gpu_instances(&label, ext)?.into_iter().enumerate() {
                            transforms.push((world * t, Some(t), format!("{label} [{i}]")));
                        }
                    }
                    None => transforms.push((world, None, label.clone())),
                }
                for (world, extra, name) in transforms {
                    if !keep_singular && !Instance::places_anything(&world) {
                        singular.push(name);
                        continue;
                    }
                    if placed.meshes.len() >= MAX_INSTANCES {
                        return Err(format!("more than {MAX_INSTANCES} instances"));
                    }
                    placed.meshes.push(PlacedMesh { mesh: mesh.index(), world, name, visit, extra, skinned: false });
                }
            }
            if let Some(cam) = node.camera() {
                if self.place_camera(&cam, &node, &world, &mut placed.cameras, warnings) {
                    placed.camera_visits.push(visit);
                }
            }
            if let Some(light) = node.light() {
                if place_light(&light, &label, &world, &mut placed.lights, warnings) {
                    placed.light_visits.push(visit);
                }
            }
            let children: Vec<gltf::Node> = node.children().collect();
            for c in children.into_iter().rev() {
                stack.push((c, world, Some(visit)));
            }
        }
        if !singular.is_empty() {
            warnings.push(format!(
                "{} instance(s) skipped because their transform is singular or not finite: {}",
                singular.len(),
                summarize(&singular)
            ));
        }
        Ok(placed)
    }

    /// EXT_mesh_gpu_instancing: one local TRS per instance.
    fn gpu_instances(&self, label: &str, ext: &serde_json::Value) -> R<Vec<Affine3A>> {
        let what = format!("node '{label}' EXT_mesh_gpu_instancing");
        let attrs = ext.get("attributes").and_then(|a| a.as_object()).ok_or(format!("{what}: no attributes object"))?;
        let accessor = |key: &str| -> R<Option<gltf::Accessor>> {
            match attrs.get(key) {
                None => Ok(None),
                Some(v) => {
                    let i = v.as_u64().ok_or(format!("{what}: {key} is not an accessor index"))?;
                    self.doc
                        .accessors()
                        .nth(i as usize)
                        .map(Some)
                        .ok_or(format!("{what}: {key} refers to accessor {i}, which does not exist"))
                }
            }
        };
        let t = accessor("TRANSLATION")?
            .map(|a| self.read_floats::<3>(&a, &format!("{what} TRANSLATION"), &[3], 0.0))
            .transpose()?;
        let r = accessor("ROTATION")?
            .map(|a| self.read_floats::<4>(&a, &format!("{what} ROTATION"), &[4], 0.0))
            .transpose()?;
        let s =
            accessor("SCALE")?.map(|a| self.read_floats::<3>(&a, &format!("{what} SCALE"), &[3], 1.0)).transpose()?;
        let counts: Vec<usize> = [t.as_ref().map(Vec::len), r.as_ref().map(Vec::len), s.as_ref().map(Vec::len)]
            .into_iter()
            .flatten()
            .collect();
        let Some(&n) = counts.first() else {
            return Ok(vec![Affine3A::IDENTITY]);
        };
        if counts.iter().any(|&c| c != n) {
            return Err(format!("{what}: the attributes have different counts {counts:?}"));
        }
        Ok((0..n)
            .map(|i| {
                let translation = t.as_ref().map_or(Vec3::ZERO, |t| Vec3::from(t[i]));
                let rotation = r.as_ref().map_or(Quat::IDENTITY, |r| Quat::from_array(r[i]));
                let scale = s.as_ref().map_or(Vec3::ONE, |s| Vec3::from(s[i]));
                Trs { translation, rotation, scale }.affine()
            })
            .collect())
    }

    /// A perspective camera at its node (true); others are skipped with a warning.
    fn place_camera(
        &self,
        cam: &gltf::Camera,
        node: &gltf::Node,
        world: &Affine3A,
        cameras: &mut Vec<Camera>,
        warnings: &mut Vec<String>,
    ) -> bool {
        let name = cam.name().or(node.name()).map_or_else(|| format!("camera {}", cameras.len()), str::to_string);
        let json = &self.doc.as_json().cameras[cam.index()];
        use json::camera::Type;
        match (json.type_.as_ref(), &json.perspective) {
            (json::validation::Checked::Valid(Type::Perspective), Some(p)) => {
                let yfov = p.yfov;
                if !(yfov.is_finite() && yfov > 0.0 && yfov < std::f32::consts::PI) {
                    warnings.push(format!("camera '{name}': invalid yfov {yfov}; skipped"));
                    return false;
                }
                let c = Camera::from_node(&name, world, yfov);
                if !(c.position.is_finite() && c.forward.is_finite() && c.up.is_finite()) {
                    warnings.push(format!("camera '{name}': its node transform is not finite; skipped"));
                    return false;
                }
                cameras.push(c);
                true
            }
            (json::validation::Checked::Valid(Type::Orthographic), _) => {
                warnings
                    .push(format!("camera '{name}' is orthographic; skipped (only perspective cameras are supported)"));
                false
            }
            _ => {
                warnings.push(format!("camera '{name}' has no usable projection; skipped"));
                false
            }
        }
    }
}

/// A `KHR_lights_punctual` light at its node (spot cones clamped to the
/// spec's ranges; true); a light without a usable position, direction or
/// intensity is skipped with a warning.
fn place_light(
    light: &gltf::khr_lights_punctual::Light,
    label: &str,
    world: &Affine3A,
    lights: &mut Vec<Light>,
    warnings: &mut Vec<String>,
) -> bool {
    use gltf::khr_lights_punctual::Kind;
    let name = light.name().map_or_else(|| label.to_string(), str::to_string);
    let position = Vec3::from(world.translation);
    let direction = world.transform_vector3(Vec3::NEG_Z).try_normalize();
    let kind = match light.kind() {
        Kind::Point => LightKind::Point,
        Kind::Directional => LightKind::Directional,
        Kind::Spot { inner_cone_angle, outer_cone_angle } => {
            let outer = outer_cone_angle.clamp(1e-4, std::f32::consts::FRAC_PI_2);
            LightKind::Spot { inner_cone: inner_cone_angle.clamp(0.0, outer), outer_cone: outer }
        }
    };
    let direction = match (direction, kind) {
        (Some(d), _) => d,
        (None, LightKind::Point) => Vec3::NEG_Z,
        (None, _) => {
            warnings.push(format!("light '{name}': its node transform has no direction; skipped"));
            return false;
        }
    };
    if !position.is_finite() {
        warnings.push(format!("light '{name}': its node position is not finite; skipped"));
        return false;
    }
    let intensity = Vec3::from(light.color()) * light.intensity();
    if !intensity.is_finite() || intensity.min_element() < 0.0 {
        warnings.push(format!("light '{name}': invalid color or intensity; skipped"));
        return false;
    }
    let range = light.range().filter(|r| r.is_finite() && *r > 0.0);
    lights.push(Light { name, kind, intensity, position, direction, range });
    true
}
