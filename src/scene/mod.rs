//! The scene model: what a glTF file (or the procedural default) becomes.
//!
//! Data flows one way: `import` (or `procedural`) fills a [`Scene`], the
//! acceleration structure is built from it, and the renderer reads it.
//! Everything is in linear units; colors are linear RGB.

pub mod animation;
pub mod camera;
pub mod deform;
pub mod import;
pub mod material;
pub mod procedural;
pub mod texture;

use std::path::Path;

use glam::{Affine3A, Vec2, Vec3, Vec4};

pub use animation::Motion;
pub use camera::Camera;
pub use deform::Deformer;
pub use import::{load, load_from_bytes, LoadError, LoadOptions};
pub use material::{AlphaMode, Material, TextureRef, UvTransform};
pub use texture::{MinFilter, Sampler, Texture, Wrap};

use crate::geom::Aabb;

/// A complete scene: shared meshes placed by instances, with materials,
/// lights and cameras.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    /// File name (or "default scene") for titles and reports.
    pub name: String,
    pub meshes: Vec<Mesh>,
    pub instances: Vec<Instance>,
    pub materials: Vec<Material>,
    pub textures: Vec<Texture>,
    pub lights: Vec<Light>,
    pub cameras: Vec<Camera>,
    /// Whether `lights` came from the file (false: the documented defaults were added).
    pub lights_from_file: bool,
    /// Non-fatal problems met while loading (skipped primitives, dropped triangles...).
    pub warnings: Vec<String>,
    /// How the scene moves ([`Scene::set_time`]); None: it does not.
    pub motion: Option<Motion>,
    /// Meshes deformed by skins or morph targets ([`Scene::deform`]).
    pub deformers: Vec<Deformer>,
}

/// The scene file a command-line path names: None for an embedded scene
/// (no path, or the name of one, `default` or `swarm`, unless a file of
/// that name exists).
pub fn scene_file(path: Option<&Path>) -> Option<&Path> {
    path.filter(|p| p.exists() || !procedural::EMBEDDED.iter().any(|(name, _)| p.as_os_str() == *name))
}

/// The embedded scene a command-line path names (see [`scene_file`]): the
/// default scene for no path; None for a file.
pub fn embedded_scene(path: Option<&Path>) -> Option<Scene> {
    match path {
        None => Some(procedural::default_scene()),
        Some(p) if scene_file(Some(p)).is_none() => procedural::embedded(p.to_str()?),
        Some(_) => None,
    }
}

/// One mesh: all primitives of a glTF mesh merged into one triangle list
/// with a material index per triangle. Optional attributes are either empty
/// or have one entry per position.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub name: String,
    pub positions: Vec<Vec3>,
    /// Empty, or per vertex; a zero normal means "use the geometric normal".
    pub normals: Vec<Vec3>,
    /// TEXCOORD_0: empty, or per vertex.
    pub uvs: Vec<Vec2>,
    /// COLOR_0 as linear RGBA: empty, or per vertex.
    pub colors: Vec<Vec4>,
    pub triangles: Vec<[u32; 3]>,
    /// Index into [`Scene::materials`] for each triangle.
    pub triangle_materials: Vec<u32>,
}

impl Mesh {
    /// Vertex positions of triangle `i`.
    #[inline]
    pub fn triangle(&self, i: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[i];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    /// Bounds of the referenced vertices.
    pub fn bounds(&self) -> Aabb {
        let mut b = Aabb::EMPTY;
        for t in &self.triangles {
            for &v in t {
                b.grow(self.positions[v as usize]);
            }
        }
        b
    }
}

/// A mesh placed in the world.
#[derive(Clone, Debug)]
pub struct Instance {
    pub mesh: u32,
    /// Object to world.
    pub transform: Affine3A,
    /// Node name, for reports.
    pub name: String,
}

impl Instance {
    /// Whether a transform can place anything: finite and not singular.
    pub fn places_anything(m: &Affine3A) -> bool {
        let d = m.matrix3.determinant();
        d != 0.0 && d.is_finite() && m.translation.is_finite()
    }
}

/// KHR_lights_punctual light, in world space.
#[derive(Clone, Debug, PartialEq)]
pub struct Light {
    pub name: String,
    pub kind: LightKind,
    /// Linear color times intensity (candela for point/spot, lux for directional).
    pub intensity: Vec3,
    pub position: Vec3,
    /// Direction the light travels (unit), for spot and directional lights.
    pub direction: Vec3,
    /// Distance beyond which the light has no effect (None: infinite).
    pub range: Option<f32>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LightKind {
    Point,
    /// Cone angles in radians, measured from the spot direction.
    Spot {
        inner_cone: f32,
        outer_cone: f32,
    },
    Directional,
}

impl Scene {
    /// World-space bounds of all instances (but those an animation has made
    /// singular, which place nothing).
    pub fn bounds(&self) -> Aabb {
        let mesh_bounds: Vec<Aabb> = self.meshes.iter().map(Mesh::bounds).collect();
        let mut b = Aabb::EMPTY;
        for inst in self.instances.iter().filter(|i| Instance::places_anything(&i.transform)) {
            b = b.union(&mesh_bounds[inst.mesh as usize].transformed(&inst.transform));
        }
        b
    }

    /// Triangles summed over instances (what the renderer actually sees).
    pub fn instanced_triangle_count(&self) -> usize {
        self.instances.iter().map(|i| self.meshes[i.mesh as usize].triangles.len()).sum()
    }

    /// Triangles summed over meshes (what is stored).
    pub fn unique_triangle_count(&self) -> usize {
        self.meshes.iter().map(|m| m.triangles.len()).sum()
    }

    /// Builds every texture's mip-maps (in parallel), filtering those a
    /// material samples as color (base color, emissive) in linear light and
    /// keeping the alpha coverage of base colors that are alpha-tested.
    pub fn build_mips(&mut self) {
        let mut uses = vec![texture::MipUse::DATA; self.textures.len()];
        for m in &self.materials {
            for t in [&m.base_color_texture, &m.emissive_texture].into_iter().flatten() {
                if let Some(u) = uses.get_mut(t.texture as usize) {
                    u.srgb = true;
                }
            }
            // The test is factor * texel >= cutoff: the texel's own cutoff.
            let cutoff = m.alpha_mode.cutoff().filter(|_| m.base_color.w > 0.0).map(|c| c / m.base_color.w);
            if let (Some(c), Some(t)) = (cutoff, &m.base_color_texture) {
                if let Some(u) = uses.get_mut(t.texture as usize) {
                    u.alpha_cutoff.get_or_insert(c);
                }
            }
        }
        texture::build_mips(&mut self.textures, &uses);
    }

    /// A camera by index or by name.
    pub fn find_camera(&self, key: &str) -> Option<&Camera> {
        match key.parse::<usize>() {
            Ok(i) => self.cameras.get(i),
            Err(_) => self.cameras.iter().find(|c| c.name == key),
        }
    }

    /// The documented default lights for a scene that has none: a "sun"
    /// (directional, from above and behind the viewer's left shoulder) and a
    /// dim "headlight" point light that the renderer places at the camera.
    /// Intensities scale with the scene size so any model is lit alike.
    pub fn add_default_lights(&mut self) {
        let b = self.bounds();
        let diag = if b.is_empty() { 1.0 } else { b.diagonal().length().max(1e-6) };
        self.lights.push(Light {
            name: "default sun".into(),
            kind: LightKind::Directional,
            intensity: Vec3::splat(2.5),
            position: Vec3::ZERO,
            direction: Vec3::new(0.3, -1.0, -0.4).normalize(),
            range: None,
        });
        self.lights.push(Light {
            name: HEADLIGHT_NAME.into(),
            kind: LightKind::Point,
            intensity: Vec3::splat(0.15 * diag * diag),
            position: b.center(),
            direction: Vec3::NEG_Z,
            range: None,
        });
        self.lights_from_file = false;
    }
}

/// Name of the default light that follows the camera.
pub const HEADLIGHT_NAME: &str = "default headlight";
