//! glTF 2.0 import: `.gltf` (external or data-URI buffers) and `.glb` files
//! become a [`Scene`].
//!
//! The `gltf` crate parses and validates the JSON, but everything that touches
//! bytes is done here: buffers are loaded by this module (data URIs, relative
//! file URIs, the GLB BIN chunk) under an explicit URI policy, and accessors
//! are read by this module after their ranges have been checked against the
//! buffers' *actual* sizes, so a malformed file is refused with an error
//! before anything is allocated for it. As a last line of defence the whole
//! import runs under `catch_unwind`.
//!
//! What becomes what:
//! - The default scene (else the first; with no scene at all, every root node)
//!   is walked; world transforms are composed as `Affine3A`. Each (node, mesh)
//!   pair is an [`Instance`]; `EXT_mesh_gpu_instancing` adds one instance per
//!   TRS entry. A glTF mesh used by several nodes is ONE [`Mesh`].
//! - All triangle primitives of a glTF mesh are merged into one [`Mesh`] with a
//!   material per triangle (primitives over the same vertex accessors share
//!   one copy of the vertices); strips and fans are converted, points and
//!   lines skipped (one counted warning per mesh). Triangles with non-finite
//!   positions or an exactly zero cross product are dropped (one counted
//!   warning per file). Instances whose world transform is singular or not
//!   finite are skipped (one warning naming them).
//! - Primitives without a material get one shared default material appended
//!   after the file's materials: [`Material::default()`], i.e. the glTF spec
//!   default (white, metallic 1, roughness 1). We stay faithful to the spec
//!   (three.js does the same); under the default lights it is a rough white
//!   metal.
//! - Only the base color, metallic-roughness and emissive textures of
//!   materials that imported triangles use are decoded (in parallel with
//!   rayon); each image once, shared by `Arc`. Only TEXCOORD_0 is supported;
//!   a texture on another set is dropped with a warning.
//! - KHR_lights_punctual lights and perspective cameras are placed by their
//!   nodes; orthographic cameras are skipped with a warning. Without lights
//!   in the file the documented defaults are added.
//! - Animations (translation, rotation and scale channels) become
//!   [`Motion::Keyframed`] over the walked node tree, so
//!   [`Scene::set_time`] moves instances, cameras and lights; an animated
//!   file keeps instances that are singular at rest. Unplayable channels are
//!   dropped with a warning (see `animation`).
//! - Skins (JOINTS_0 / WEIGHTS_0, inverse bind matrices) and morph targets
//!   (POSITION / NORMAL deltas, default and animated weights) become
//!   [`Scene::deformers`] over the meshes they deform, posed at rest on
//!   load and by [`Scene::set_time`] (see `deform`).
//!
//! Refused with a [`LoadError`] (naming the file and the problem): bad GLB
//! headers or chunk lengths, invalid JSON or glTF, glTF 1.x, unsupported
//! `extensionsRequired`, node cycles, URIs outside the scene folder (unless
//! [`LoadOptions::allow_outside_uris`]), unreadable or short buffers, views
//! and accessors past their data, strides smaller than the element, indices
//! past the vertex count, corrupt or unknown images, and declared sizes the
//! file cannot justify (zero-filled sparse accessors, many meshes over one
//! huge accessor, more than [`MAX_NODE_VISITS`] node visits or
//! [`MAX_INSTANCES`] instances, images above 16384 px or 512 MiB).
//!
//! One submodule per step, in the order the import runs: `container` (GLB
//! chunks or plain JSON), `document` (JSON → validated document), `uri` and
//! `buffers` (buffer bytes under the URI policy), `accessor` (checked
//! accessor reads), `animation` (channels and their keys), `nodes`
//! (hierarchy, instances, cameras, lights), `mesh`
//! (primitives → merged meshes), `deform` (skins and morph targets bound to
//! the instances), `material` and `texture` (materials and the images they
//! use).

mod accessor;
mod animation;
mod buffers;
mod container;
mod deform;
mod document;
mod material;
mod mesh;
mod nodes;
mod texture;
mod uri;

use std::borrow::Cow;
use std::collections::HashMap;
use std::fmt;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;

use super::animation::{Keyframed, Motion, NodeTree};
use super::material::Material;
use super::{Instance, Mesh, Scene};
use crate::panic::panic_message;
use mesh::{ConvertedMesh, VertexDeform};

/// Extensions this importer understands; any other name in
/// `extensionsRequired` refuses the file.
pub const SUPPORTED_EXTENSIONS: &[&str] = &[
    "KHR_lights_punctual",
    "KHR_materials_emissive_strength",
    "KHR_materials_transmission",
    "KHR_materials_ior",
    "KHR_texture_transform",
    "KHR_materials_volume",
    "KHR_materials_unlit",
    "EXT_mesh_gpu_instancing",
];

/// Node visits allowed while walking the hierarchy (guards against a node
/// shared by many parents multiplying the work exponentially).
pub const MAX_NODE_VISITS: usize = 1 << 20;
/// Converted mesh memory allowed: this many bytes per byte of input, plus
/// `MESH_BYTES_FREE`. Legitimate files reach ~100x (MetalRoughSpheres: 102
/// meshes over one shared sphere accessor); a hostile file that points
/// thousands of meshes at one large accessor is refused before converting.
const MESH_BYTES_PER_FILE_BYTE: u64 = 256;
const MESH_BYTES_FREE: u64 = 1 << 30;
/// Instances allowed in one scene.
pub const MAX_INSTANCES: usize = 1 << 22;

/// How a file is loaded.
#[derive(Clone, Default)]
pub struct LoadOptions {
    /// Allow buffer/image URIs outside the scene file's folder (../, absolute paths, file:// elsewhere). Default false: refused with an error.
    pub allow_outside_uris: bool,
    /// Progress reports ("parsing", "decoding textures 3/49", ...), called from the loading thread.
    #[allow(clippy::type_complexity)] // the agreed public type, spelled out
    pub progress: Option<Arc<dyn Fn(&str) + Send + Sync>>,
}

impl fmt::Debug for LoadOptions {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LoadOptions")
            .field("allow_outside_uris", &self.allow_outside_uris)
            .field("progress", &self.progress.as_ref().map(|_| "Fn(&str)"))
            .finish()
    }
}

/// A file that could not be loaded, and why.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {reason}")]
pub struct LoadError {
    /// The scene file (or the name given to [`load_from_bytes`]).
    pub path: PathBuf,
    /// What is wrong with it.
    pub reason: String,
}

/// Loads a `.gltf` or `.glb` file; relative URIs resolve against its folder.
pub fn load(path: &Path, opts: &LoadOptions) -> Result<Scene, LoadError> {
    let err = |reason: String| LoadError { path: path.to_path_buf(), reason };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| path.display().to_string());
    report(opts, &format!("reading {name}"));
    let bytes = std::fs::read(path).map_err(|e| err(format!("cannot read file: {e}")))?;
    let base = match path.parent() {
        Some(p) if p.as_os_str().is_empty() => Path::new("."),
        Some(p) => p,
        None => Path::new("."),
    };
    import_guarded(&bytes, Some(base), &name, opts).map_err(err)
}

/// `name` is used for errors and Scene::name; `base_dir` resolves relative URIs (None: only data URIs / GLB BIN allowed).
pub fn load_from_bytes(
    bytes: &[u8],
    base_dir: Option<&Path>,
    name: &str,
    opts: &LoadOptions,
) -> Result<Scene, LoadError> {
    import_guarded(bytes, base_dir, name, opts).map_err(|reason| LoadError { path: PathBuf::from(name), reason })
}

/// Passes a progress message to [`LoadOptions::progress`], if set.
fn report(opts: &LoadOptions, msg: &str) {
    if let Some(p) = &opts.progress {
        p(msg);
    }
}

/// Runs the import, turning a panic anywhere inside into an error.
fn import_guarded(bytes: &[u8], base_dir: Option<&Path>, name: &str, opts: &LoadOptions) -> Result<Scene, String> {
    match catch_unwind(AssertUnwindSafe(|| import(bytes, base_dir, name, opts))) {
        Ok(result) => result,
        Err(payload) => Err(format!("internal error while importing: {}", panic_message(&*payload))),
    }
}

type R<T> = Result<T, String>;

/// The little-endian `u32` at byte `at` (GLB headers, accessor data).
fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// What one import works with: the document, the buffers' bytes and the
/// options; each submodule adds its own methods.
struct Ctx<'a> {
    doc: &'a gltf::Document,
    /// Buffer contents, each exactly `byteLength` long.
    buffers: Vec<Cow<'a, [u8]>>,
    base_dir: Option<&'a Path>,
    opts: &'a LoadOptions,
    /// Bytes the file actually brought (file + buffers): bounds zero-filled accessors.
    budget: u64,
}

/// The import itself, step by step (see the module documentation).
fn import(bytes: &[u8], base_dir: Option<&Path>, name: &str, opts: &LoadOptions) -> R<Scene> {
    report(opts, "parsing");
    let container = container::split_container(bytes, name)?;
    let doc = document::parse_document(container.json)?;

    let mut warnings: Vec<String> = Vec::new();
    nodes::check_node_graph(&doc)?;

    report(opts, "loading buffers");
    let mut ctx = Ctx { doc: &doc, buffers: Vec::new(), base_dir, opts, budget: bytes.len() as u64 };
    ctx.load_buffers(&container)?;
    ctx.check_views()?;

    let animations = ctx.read_animations(&mut warnings)?;
    report(opts, "walking the node hierarchy");
    let placed = ctx.walk_scene(!animations.is_empty(), &mut warnings)?;

    // Meshes, in order of first use.
    let mut used_meshes = FirstUse::default();
    for p in &placed.meshes {
        used_meshes.add(p.mesh);
    }
    let material_count = doc.materials().len() as u32;
    let needs_default = used_meshes.order.iter().any(|&m| {
        let mesh = doc.meshes().nth(m).expect("validated mesh index");
        mesh.primitives().any(|p| p.material().index().is_none())
    });
    let need = ctx.estimate_mesh_bytes(&used_meshes.order)?;
    let limit = ctx.budget.saturating_mul(MESH_BYTES_PER_FILE_BYTE).saturating_add(MESH_BYTES_FREE);
    if need > limit {
        return Err(format!(
            "the meshes would need about {} MB, far more than the file's {} bytes justify (nodes sharing huge accessors?)",
            need >> 20,
            ctx.budget
        ));
    }
    report(opts, &format!("building {} meshes", used_meshes.order.len()));
    let converted: Vec<R<ConvertedMesh>> = used_meshes
        .order
        .par_iter()
        .map(|&m| ctx.convert_mesh(doc.meshes().nth(m).expect("validated mesh index"), material_count))
        .collect();
    let mut meshes: Vec<Option<u32>> = Vec::with_capacity(converted.len());
    let mut scene_meshes: Vec<Mesh> = Vec::new();
    let mut deforms: Vec<VertexDeform> = Vec::new();
    let mut degenerate: Vec<String> = Vec::new();
    let mut degenerate_total = 0;
    for result in converted {
        let ConvertedMesh { mesh, deform, warnings: w, dropped } = result?;
        warnings.extend(w);
        if dropped > 0 {
            degenerate_total += dropped;
            degenerate.push(format!("'{}' ({dropped})", mesh.name));
        }
        if mesh.triangles.is_empty() {
            meshes.push(None);
        } else {
            meshes.push(Some(scene_meshes.len() as u32));
            scene_meshes.push(mesh);
            deforms.push(deform);
        }
    }
    if degenerate_total > 0 {
        // One warning for the file: MetalRoughSpheres has 98 meshes sharing one sphere.
        warnings.push(format!(
            "dropped {degenerate_total} degenerate triangle(s) (zero area or non-finite positions) in {} mesh(es): {}",
            degenerate.len(),
            summarize_raw(&degenerate, degenerate.len())
        ));
    }
    let mut kept: Vec<(nodes::PlacedMesh, u32)> =
        placed.meshes.into_iter().filter_map(|p| meshes[used_meshes.slot(p.mesh)].map(|m| (p, m))).collect();
    let skins = ctx.read_skins()?;
    let bound =
        deform::Bound { meshes: &mut scene_meshes, deforms: &deforms, placed: &mut kept, visits: &placed.visits };
    let deformers = deform::bind(&doc, &skins, bound, &mut warnings);
    let instances: Vec<Instance> =
        kept.iter().map(|(p, mesh)| Instance { mesh: *mesh, transform: p.world, name: p.name.clone() }).collect();
    let tree = NodeTree {
        rest: doc.nodes().map(|n| nodes::local_transform(&n)).collect(),
        visits: placed.visits,
        instances: kept.iter().map(|(p, _)| ((!p.skinned).then_some(p.visit), p.extra)).collect(),
        cameras: placed.camera_visits,
        lights: placed.light_visits.iter().zip(&placed.lights).map(|(&v, l)| (v, l.name.clone())).collect(),
    };
    // Deformed meshes start in the rest pose of their joints and weights.
    let rest_world = (!deformers.is_empty()).then(|| tree.world_transforms(&tree.rest));
    let motion = (!animations.is_empty()).then(|| Motion::Keyframed(Arc::new(Keyframed { tree, animations })));

    if instances.is_empty() {
        warnings.push("the scene has no triangles to render".into());
    }

    // Materials and the textures they use (only for materials in use).
    report(opts, "converting materials");
    let mut textures = FirstUse::default();
    let mut used = vec![false; material_count as usize + 1];
    for m in &scene_meshes {
        for &t in &m.triangle_materials {
            used[t as usize] = true;
        }
    }
    let mut materials: Vec<Material> = doc
        .materials()
        .enumerate()
        .map(|(i, m)| material::convert_material(&m, used[i], &mut textures, &mut warnings))
        .collect();
    if needs_default {
        materials.push(Material::default());
    }
    let textures = ctx.decode_textures(&textures)?;

    let mut scene = Scene {
        name: name.to_string(),
        meshes: scene_meshes,
        instances,
        materials,
        textures,
        lights: placed.lights,
        cameras: placed.cameras,
        lights_from_file: false,
        warnings,
        motion,
        deformers,
    };
    if let Some(world) = rest_world {
        scene.deform(&world, &|_| None);
    }
    report(opts, "building mip-maps");
    scene.build_mips();
    if scene.lights.is_empty() {
        scene.add_default_lights();
    } else {
        scene.lights_from_file = true;
    }
    for w in &scene.warnings {
        log::warn!("{name}: {w}");
    }
    if container.glb {
        log::debug!("{name}: GLB with {} bytes of BIN chunk", container.bin.map_or(0, <[u8]>::len));
    }
    report(opts, "done");
    Ok(scene)
}

/// Indices (of meshes, textures, images) in order of first use: each
/// distinct index gets the next slot.
#[derive(Default)]
struct FirstUse {
    /// The distinct indices, by slot.
    order: Vec<usize>,
    slot: HashMap<usize, usize>,
}

impl FirstUse {
    /// The slot of `index`, the next free one on its first use.
    fn add(&mut self, index: usize) -> usize {
        *self.slot.entry(index).or_insert_with(|| {
            self.order.push(index);
            self.order.len() - 1
        })
    }

    /// The slot of an index already added.
    fn slot(&self, index: usize) -> usize {
        self.slot[&index]
    }
}

/// "'a', 'b', 'c', 'd', 'e' and 3 more"
fn summarize(names: &[String]) -> String {
    let quoted: Vec<String> = names.iter().take(5).map(|n| format!("'{n}'")).collect();
    summarize_raw(&quoted, names.len())
}

fn summarize_raw(shown: &[String], total: usize) -> String {
    let mut s = shown.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
    if total > 5 {
        s += &format!(" and {} more", total - 5);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panics_become_errors() {
        let r = catch_unwind(|| -> R<()> { panic!("boom") });
        assert_eq!(panic_message(&*r.unwrap_err()), "boom");
    }

    #[test]
    fn options_debug_hides_the_closure() {
        let o = LoadOptions { allow_outside_uris: true, progress: Some(Arc::new(|_: &str| {})) };
        let s = format!("{o:?}");
        assert!(s.contains("allow_outside_uris: true") && s.contains("Fn(&str)"));
    }
}
