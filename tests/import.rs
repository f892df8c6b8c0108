//! glTF import: every shared scene, counts against `INDEX.md`, features,
//! and a corpus of broken files that must be refused with a clear error.
//!
//! Documented differences from `../shared/scenes/INDEX.md` (which counts raw
//! index triples over every mesh in the file):
//! - MetalRoughSpheresNoTextures: 196 triangles (2 per sphere mesh) have an
//!   exactly zero cross product and are dropped at import.
//! - MultipleScenes: only the default scene (scene 1) is imported, so the
//!   "unique" count is that scene's 2 triangles, not the file's 3.

use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use glam::{Vec2, Vec3};
use raypack::scene::{load, load_from_bytes, AlphaMode, LightKind, LoadError, LoadOptions, Scene, Wrap};
use serde_json::{json, Value};

// ---------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------

#[path = "common/gltf_bytes.rs"]
mod gltf_bytes;
mod resources;

use gltf_bytes::{b64, data_uri, embedded, f32s, glb};
use resources::scenes_dir;

/// Every .gltf/.glb under `dir` (all variants), sorted.
fn scene_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if matches!(p.extension().and_then(|e| e.to_str()), Some("gltf" | "glb")) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// A file of the shared scenes, loaded; a missing file fails the test
/// (see `resources`).
fn shared(rel: &str) -> Option<Scene> {
    let path = resources::scene_file(rel)?;
    Some(load(&path, &LoadOptions::default()).unwrap_or_else(|e| panic!("{e}")))
}

/// Structural invariants every imported scene must satisfy.
fn check_invariants(s: &Scene, what: &str) {
    for m in &s.meshes {
        let n = m.positions.len();
        assert!(!m.triangles.is_empty(), "{what}: mesh '{}' is empty", m.name);
        assert!(m.normals.is_empty() || m.normals.len() == n, "{what}: normals of '{}'", m.name);
        assert!(m.uvs.is_empty() || m.uvs.len() == n, "{what}: uvs of '{}'", m.name);
        assert!(m.colors.is_empty() || m.colors.len() == n, "{what}: colors of '{}'", m.name);
        assert_eq!(m.triangle_materials.len(), m.triangles.len(), "{what}: materials of '{}'", m.name);
        for (t, &mat) in m.triangles.iter().zip(&m.triangle_materials) {
            assert!(t.iter().all(|&i| (i as usize) < n), "{what}: index out of range in '{}'", m.name);
            assert!((mat as usize) < s.materials.len(), "{what}: material {mat} out of range");
        }
        for i in 0..m.triangles.len() {
            let [a, b, c] = m.triangle(i);
            let cross = (b - a).cross(c - a);
            assert!(cross.is_finite() && cross != Vec3::ZERO, "{what}: degenerate triangle kept");
        }
        for nrm in &m.normals {
            assert!(*nrm == Vec3::ZERO || (nrm.length() - 1.0).abs() < 1e-4, "{what}: normal {nrm}");
        }
    }
    for inst in &s.instances {
        assert!((inst.mesh as usize) < s.meshes.len(), "{what}: instance mesh");
        let det = inst.transform.matrix3.determinant();
        assert!(det != 0.0 && det.is_finite(), "{what}: singular instance '{}'", inst.name);
    }
    for mat in &s.materials {
        for t in [&mat.base_color_texture, &mat.metallic_roughness_texture, &mat.emissive_texture].into_iter().flatten()
        {
            assert!((t.texture as usize) < s.textures.len(), "{what}: texture ref");
        }
    }
    for t in &s.textures {
        let img = &t.image;
        assert!(img.width > 0 && img.height > 0);
        assert_eq!(img.rgba8.len(), 4 * img.width as usize * img.height as usize, "{what}: image size");
    }
    assert!(!s.lights.is_empty(), "{what}: no lights (defaults missing)");
    for l in &s.lights {
        assert!((l.direction.length() - 1.0).abs() < 1e-4, "{what}: light direction");
    }
    for c in &s.cameras {
        assert!(c.position.is_finite() && (c.forward.length() - 1.0).abs() < 1e-4);
    }
}

/// One triangle: 36 bytes of positions, 6 of u16 indices, 2 of padding.
fn triangle_bin() -> Vec<u8> {
    let mut b = f32s(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    for i in [0u16, 1, 2] {
        b.extend(i.to_le_bytes());
    }
    b.extend([0, 0]);
    b
}

/// A valid one-triangle document; `buffers` is left for the caller.
fn triangle_json() -> Value {
    json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "tri"}],
        "meshes": [{"name": "triangle", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
             "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0]},
            {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": 36, "byteLength": 6}
        ],
    })
}

fn png(w: u32, h: u32, px: &[[u8; 4]]) -> Vec<u8> {
    let img = image::RgbaImage::from_raw(w, h, px.concat()).unwrap();
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn from_bytes(bytes: &[u8], name: &str) -> Result<Scene, LoadError> {
    load_from_bytes(bytes, None, name, &LoadOptions::default())
}

fn ok(bytes: &[u8]) -> Scene {
    from_bytes(bytes, "test.gltf").unwrap_or_else(|e| panic!("{e}"))
}

/// A fresh folder under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!("raypack-import-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

// ---------------------------------------------------------------------------
// The shared scenes
// ---------------------------------------------------------------------------

/// Files among the shared scenes that are refused on purpose, with the
/// reason that must appear in the error. None at present: every file loads.
const REFUSED: &[(&str, &str)] = &[];

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn every_shared_scene_loads_and_matches_the_index() {
    let Some(dir) = scenes_dir() else { return };
    let files = scene_files(&dir);
    assert!(files.len() >= 40, "expected the shared scene corpus, found {} files", files.len());
    let mut loaded: Vec<(PathBuf, Scene)> = Vec::new();
    for f in &files {
        let rel = f.strip_prefix(&dir).unwrap().to_string_lossy().into_owned();
        match load(f, &LoadOptions::default()) {
            Ok(s) => {
                assert!(!REFUSED.iter().any(|(r, _)| *r == rel), "{rel} was expected to be refused");
                assert_eq!(s.name, f.file_name().unwrap().to_string_lossy());
                check_invariants(&s, &rel);
                loaded.push((f.clone(), s));
            }
            Err(e) => {
                let why = REFUSED.iter().find(|(r, _)| *r == rel).map(|(_, w)| *w);
                match why {
                    Some(w) => assert!(e.reason.contains(w), "{rel}: refused for another reason: {e}"),
                    None => panic!("{rel} failed to load: {e}"),
                }
            }
        }
    }

    // Compare with every row of INDEX.md.
    let index = std::fs::read_to_string(dir.join("INDEX.md")).unwrap();
    let mut rows = 0;
    for line in index.lines().skip(2) {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells.len() < 6 {
            continue;
        }
        let (model, variant) = (cells[1], cells[2]);
        let unique: usize = cells[3].parse().unwrap();
        let instanced: usize = cells[4].parse().unwrap();
        let folder = if variant == "-" { dir.join(model) } else { dir.join(model).join(variant) };
        let Some((f, s)) = loaded.iter().find(|(f, _)| f.parent() == Some(folder.as_path())) else {
            panic!("no loaded file for INDEX row {model}/{variant}");
        };
        let (want_unique, want_instanced) = match model {
            "MetalRoughSpheresNoTextures" => (unique - 196, instanced - 196),
            "MultipleScenes" => (2, 2),
            _ => (unique, instanced),
        };
        assert_eq!(s.unique_triangle_count(), want_unique, "unique triangles of {}", f.display());
        assert_eq!(s.instanced_triangle_count(), want_instanced, "instanced triangles of {}", f.display());
        rows += 1;
    }
    assert!(rows >= 40, "parsed only {rows} INDEX rows");
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn selected_counts() {
    let Some(s) = shared("SimpleInstancing/glTF-Binary/SimpleInstancing.glb") else {
        return;
    };
    assert_eq!((s.unique_triangle_count(), s.instanced_triangle_count()), (12, 1500));
    assert_eq!(s.meshes.len(), 1);
    assert_eq!(s.instances.len(), 125);
    let s2 = shared("SimpleInstancing/glTF/SimpleInstancing.gltf").unwrap();
    for (a, b) in s.instances.iter().zip(&s2.instances) {
        assert!(a.transform.abs_diff_eq(b.transform, 1e-6), "glb and gltf variants differ");
    }

    let s = shared("MetalRoughSpheresNoTextures/glTF-Binary/MetalRoughSpheresNoTextures.glb").unwrap();
    assert_eq!(s.instanced_triangle_count(), 1_040_409 - 196);
    assert!(s.warnings.iter().any(|w| w.contains("dropped 196 degenerate")), "{:?}", s.warnings);
    assert_eq!(s.warnings.len(), 1, "one aggregated warning: {:?}", s.warnings);

    let s = shared("NegativeScaleTest/glTF/NegativeScaleTest.gltf").unwrap();
    assert_eq!((s.unique_triangle_count(), s.instanced_triangle_count()), (3884, 7724));
    assert!(s.instances.iter().any(|i| i.transform.matrix3.determinant() < 0.0), "negative scale kept");

    let s = shared("DamagedHelmet/glTF-Binary/DamagedHelmet.glb").unwrap();
    assert_eq!(s.instanced_triangle_count(), 15452);
    let g = shared("DamagedHelmet/glTF/DamagedHelmet.gltf").unwrap();
    assert_eq!(s.meshes[0].positions, g.meshes[0].positions);
    assert_eq!(s.textures.len(), 3, "base color, metallic-roughness, emissive (normal/occlusion skipped)");
    assert_eq!(s.textures[0].image, g.textures[0].image, "same pixels from bufferView and from file");

    let s = shared("SimpleMeshes/glTF/SimpleMeshes.gltf").unwrap();
    assert_eq!(s.meshes.len(), 1);
    assert_eq!(s.instances.len(), 2, "one mesh shared by two nodes");
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn sponza_cameras_textures_and_progress() {
    let Some(dir) = scenes_dir() else { return };
    let messages = Arc::new(Mutex::new(Vec::<String>::new()));
    let sink = messages.clone();
    let loader = std::thread::current().id();
    let opts = LoadOptions {
        progress: Some(Arc::new(move |m: &str| {
            assert_eq!(std::thread::current().id(), loader, "progress must come from the loading thread");
            sink.lock().unwrap().push(m.to_string())
        })),
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let s = load(&dir.join("Sponza/Sponza.gltf"), &opts).unwrap();
    let took = t.elapsed();
    assert!(took.as_secs_f64() < 20.0, "Sponza took {took:?}");
    assert_eq!((s.unique_triangle_count(), s.instanced_triangle_count()), (115_580, 262_087));
    assert_eq!(s.meshes.len(), 44);
    let names: Vec<&str> = s.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["CameraMain", "CameraAlternate", "CameraBalcony", "CameraAlcove"]);
    assert!(s.find_camera("CameraMain").is_some());
    let main = &s.cameras[0];
    assert!((main.position - Vec3::new(15.464552, 4.387878, 0.452397)).length() < 1e-4);
    assert!(main.forward.x < -0.9, "CameraMain looks down -X along the nave: {}", main.forward);
    // 49 images, of which the 38 non-normal-map ones are used.
    assert_eq!(s.textures.len(), 38);
    assert!(!s.lights_from_file && s.lights.len() == 2, "default lights");
    let msgs = messages.lock().unwrap();
    assert!(msgs.iter().any(|m| m == "parsing"));
    assert!(msgs.iter().any(|m| m == "decoding textures 38/38"), "{msgs:?}");
    let alpha = s.materials.iter().filter(|m| matches!(m.alpha_mode, AlphaMode::Mask { .. })).count();
    assert!(alpha > 0, "Sponza has alpha-masked foliage");
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn cameras_file_keeps_perspective_and_warns_about_orthographic() {
    let Some(s) = shared("Cameras/glTF/Cameras.gltf") else {
        return;
    };
    assert_eq!(s.cameras.len(), 1);
    assert_eq!(s.cameras[0].name, "camera 0");
    assert!(s.warnings.iter().any(|w| w.contains("orthographic")), "{:?}", s.warnings);
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn materials_from_shared_scenes() {
    let Some(s) = shared("UnlitTest/glTF/UnlitTest.gltf") else {
        return;
    };
    assert!(s.materials.iter().all(|m| m.unlit));

    let s = shared("EmissiveStrengthTest/glTF/EmissiveStrengthTest.gltf").unwrap();
    let e16 = s.materials.iter().find(|m| m.name == "Emit16").unwrap();
    assert!((e16.emissive - Vec3::new(0.1, 0.5, 0.9) * 16.0).length() < 1e-5);
    let e1 = s.materials.iter().find(|m| m.name == "Emit1").unwrap();
    assert!((e1.emissive - Vec3::new(0.1, 0.5, 0.9)).length() < 1e-6);

    let s = shared("TransmissionRoughnessTest/glTF-Binary/TransmissionRoughnessTest.glb").unwrap();
    let m = s.materials.iter().find(|m| m.name == "Mat_IOR_1.33").unwrap();
    assert_eq!((m.transmission, m.ior), (1.0, 1.33));
    assert!(!m.double_sided);
    assert!(s.materials.iter().find(|m| m.name == "SmoothVsRough").unwrap().double_sided);
    assert_eq!(s.materials.iter().find(|m| m.name == "Mat_Opaque").unwrap().transmission, 0.0);

    let s = shared("AlphaBlendModeTest/glTF-Binary/AlphaBlendModeTest.glb").unwrap();
    let mode = |n: &str| s.materials.iter().find(|m| m.name == n).unwrap().alpha_mode;
    assert_eq!(mode("MatBlend"), AlphaMode::Blend);
    assert_eq!(mode("MatCutoff25"), AlphaMode::Mask { cutoff: 0.25 });
    assert_eq!(mode("MatCutoffDefault"), AlphaMode::Mask { cutoff: 0.5 });
    assert_eq!(mode("MatOpaque"), AlphaMode::Opaque);

    let s = shared("SheenChair/glTF/SheenChair.gltf").unwrap();
    let wood = s.materials.iter().find(|m| m.name == "wood Brown").unwrap();
    let t = wood.base_color_texture.unwrap().transform.expect("KHR_texture_transform");
    assert_eq!(t.scale, Vec2::splat(3.0));
    assert!((t.rotation - 0.08726647).abs() < 1e-7);

    let s = shared("TextureSettingsTest/glTF/TextureSettingsTest.gltf").unwrap();
    let tex = |n: &str| s.textures.iter().find(|t| t.name == n).unwrap();
    assert_eq!(tex("TextureMirrorTextureT").sampler.wrap_t, Wrap::MirroredRepeat);
    assert_eq!(tex("TextureClampTextureT").sampler.wrap_t, Wrap::ClampToEdge);
    assert_eq!(tex("TextureClampTextureT").sampler.wrap_s, Wrap::Repeat);
    // Three images behind nine textures: each decoded once and shared.
    let distinct: std::collections::HashSet<*const _> = s.textures.iter().map(|t| Arc::as_ptr(&t.image)).collect();
    assert_eq!(distinct.len(), 3);

    let s = shared("VertexColorTest/glTF/VertexColorTest.gltf").unwrap();
    assert!(s.meshes.iter().any(|m| !m.colors.is_empty()));
}

/// Needs the shared scenes (a missing one fails the test; `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn primitive_modes_sparse_and_default_material() {
    let Some(s) = shared("MeshPrimitiveModes/glTF/MeshPrimitiveModes.gltf") else {
        return;
    };
    assert_eq!(s.instanced_triangle_count(), 16, "triangles, strip and fan converted");
    assert_eq!(s.warnings.iter().filter(|w| w.contains("point and")).count(), 4, "{:?}", s.warnings);

    let s = shared("SimpleSparseAccessor/glTF/SimpleSparseAccessor.gltf").unwrap();
    let e = shared("SimpleSparseAccessor/glTF-Embedded/SimpleSparseAccessor.gltf").unwrap();
    assert_eq!(s.meshes[0].positions, e.meshes[0].positions);
    // The sparse substitution lifts some vertices above y = 0..2.
    assert!(s.meshes[0].positions.iter().any(|p| p.y > 2.0), "{:?}", s.meshes[0].positions);

    let s = shared("Triangle/glTF/Triangle.gltf").unwrap();
    assert_eq!(s.materials.len(), 1);
    let d = &s.materials[0];
    assert_eq!((d.name.as_str(), d.metallic, d.roughness), ("default", 1.0, 1.0), "glTF spec default material");

    let s = shared("MultipleScenes/glTF/MultipleScenes.gltf").unwrap();
    assert_eq!(s.instances.len(), 1, "only the default scene (1)");
}

// ---------------------------------------------------------------------------
// Valid files built in memory
// ---------------------------------------------------------------------------

#[test]
fn lights_are_placed_in_world_space() {
    let mut j = triangle_json();
    j["extensionsUsed"] = json!(["KHR_lights_punctual"]);
    j["extensions"] = json!({"KHR_lights_punctual": {"lights": [
        {"type": "point", "color": [1.0, 0.5, 0.25], "intensity": 4.0, "range": 10.0, "name": "bulb"},
        {"type": "spot", "intensity": 2.0, "spot": {"innerConeAngle": 0.1, "outerConeAngle": 0.5}},
        {"type": "directional", "intensity": 3.0, "name": "sun"}
    ]}});
    // Rotation of -90 degrees about X turns -Z into -Y (pointing down).
    let down = [-std::f32::consts::FRAC_1_SQRT_2, 0.0, 0.0, std::f32::consts::FRAC_1_SQRT_2];
    j["nodes"] = json!([
        {"mesh": 0, "name": "tri"},
        {"name": "parent", "translation": [10.0, 0.0, 0.0], "children": [2, 3]},
        {"name": "bulb node", "translation": [0.0, 5.0, 0.0], "extensions": {"KHR_lights_punctual": {"light": 0}}},
        {"name": "spot node", "rotation": down, "extensions": {"KHR_lights_punctual": {"light": 1}}},
        {"name": "sun node", "rotation": down, "scale": [3.0, 3.0, 3.0], "extensions": {"KHR_lights_punctual": {"light": 2}}}
    ]);
    j["scenes"] = json!([{"nodes": [0, 1, 4]}]);
    let s = ok(&embedded(j, &triangle_bin()));
    assert!(s.lights_from_file);
    assert_eq!(s.lights.len(), 3);
    let bulb = &s.lights[0];
    assert_eq!(bulb.name, "bulb");
    assert_eq!(bulb.kind, LightKind::Point);
    assert!((bulb.position - Vec3::new(10.0, 5.0, 0.0)).length() < 1e-6);
    assert_eq!(bulb.intensity, Vec3::new(4.0, 2.0, 1.0));
    assert_eq!(bulb.range, Some(10.0));
    let spot = &s.lights[1];
    assert_eq!(spot.name, "spot node", "unnamed light takes the node name");
    assert_eq!(spot.kind, LightKind::Spot { inner_cone: 0.1, outer_cone: 0.5 });
    assert!((spot.position - Vec3::new(10.0, 0.0, 0.0)).length() < 1e-6);
    assert!((spot.direction - Vec3::NEG_Y).length() < 1e-5, "{}", spot.direction);
    let sun = &s.lights[2];
    assert_eq!(sun.kind, LightKind::Directional);
    assert!((sun.direction - Vec3::NEG_Y).length() < 1e-5, "scale does not affect the unit direction");
    assert_eq!(sun.range, None);
}

#[test]
fn merged_primitives_default_material_and_attributes() {
    // Two primitives over the same triangle data: the first with normals,
    // uvs, colors and material 0; the second with none and no material.
    let mut bin = triangle_bin();
    let normals = bin.len();
    bin.extend(f32s(&[0.0, 0.0, 2.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]));
    let uvs = bin.len();
    bin.extend(f32s(&[0.0, 0.0, 1.0, 0.0, 0.0, 1.0]));
    let colors = bin.len();
    bin.extend([255u8, 0, 0, 255, 0, 255, 0, 255, 0, 0, 255, 128]);
    let mut j = triangle_json();
    j["bufferViews"].as_array_mut().unwrap().extend([
        json!({"buffer": 0, "byteOffset": normals, "byteLength": 36}),
        json!({"buffer": 0, "byteOffset": uvs, "byteLength": 24}),
        json!({"buffer": 0, "byteOffset": colors, "byteLength": 12}),
    ]);
    j["accessors"].as_array_mut().unwrap().extend([
        json!({"bufferView": 2, "componentType": 5126, "count": 3, "type": "VEC3"}),
        json!({"bufferView": 3, "componentType": 5126, "count": 3, "type": "VEC2"}),
        json!({"bufferView": 4, "componentType": 5121, "normalized": true, "count": 3, "type": "VEC4"}),
    ]);
    j["materials"] = json!([{"name": "red", "pbrMetallicRoughness": {"baseColorFactor": [1.0, 0.0, 0.0, 1.0]}}]);
    j["meshes"] = json!([{"primitives": [
        {"attributes": {"POSITION": 0, "NORMAL": 2, "TEXCOORD_0": 3, "COLOR_0": 4}, "indices": 1, "material": 0},
        {"attributes": {"POSITION": 0}, "indices": 1}
    ]}]);
    let s = ok(&embedded(j, &bin));
    assert_eq!(s.materials.len(), 2);
    assert_eq!(s.materials[1].name, "default");
    let m = &s.meshes[0];
    assert_eq!(m.name, "mesh 0");
    assert_eq!(m.positions.len(), 6);
    assert_eq!(m.triangles, vec![[0, 1, 2], [3, 4, 5]]);
    assert_eq!(m.triangle_materials, vec![0, 1]);
    assert_eq!(m.normals[0], Vec3::Z, "normals are normalised");
    assert_eq!(m.normals[3], Vec3::ZERO, "missing normals are zero");
    assert_eq!(m.uvs[1], Vec2::new(1.0, 0.0));
    assert_eq!(m.uvs[4], Vec2::ZERO);
    assert_eq!(m.colors[0], glam::Vec4::new(1.0, 0.0, 0.0, 1.0));
    assert!((m.colors[2].w - 128.0 / 255.0).abs() < 1e-6, "normalized u8 colors");
    assert_eq!(m.colors[5], glam::Vec4::ONE, "missing colors are white");
}

#[test]
fn primitives_sharing_a_vertex_buffer_share_vertices() {
    let mut j = triangle_json();
    j["materials"] = json!([{"name": "a"}, {"name": "b"}]);
    j["meshes"] = json!([{"primitives": [
        {"attributes": {"POSITION": 0}, "indices": 1, "material": 0},
        {"attributes": {"POSITION": 0}, "indices": 1, "material": 1},
        {"attributes": {"POSITION": 0}, "material": 1}
    ]}]);
    let s = ok(&embedded(j, &triangle_bin()));
    let m = &s.meshes[0];
    assert_eq!(m.positions.len(), 3, "one copy of the shared vertices");
    assert_eq!(m.triangles, vec![[0, 1, 2]; 3]);
    assert_eq!(m.triangle_materials, vec![0, 1, 1]);
}

#[test]
fn many_meshes_over_one_huge_accessor_are_refused_before_converting() {
    let n = 100_000;
    let bin = vec![0u8; n * 12];
    let mut j = json!({
        "asset": {"version": "2.0"},
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": n, "type": "VEC3",
                       "min": [0.0, 0.0, 0.0], "max": [0.0, 0.0, 0.0]}],
        "bufferViews": [{"buffer": 0, "byteLength": n * 12}],
    });
    let count = 1000;
    j["meshes"] = Value::Array(vec![json!({"primitives": [{"attributes": {"POSITION": 0}}]}); count]);
    j["nodes"] = Value::Array((0..count).map(|i| json!({"mesh": i})).collect());
    j["scenes"] = json!([{"nodes": (0..count).collect::<Vec<_>>()}]);
    let t = std::time::Instant::now();
    let e = from_bytes(&embedded(j, &bin), "bomb.gltf").unwrap_err();
    assert!(e.reason.contains("far more than the file"), "{e}");
    assert!(t.elapsed().as_secs_f64() < 5.0, "refused before converting");
}

#[test]
fn degenerate_triangles_and_singular_instances_are_dropped_with_warnings() {
    // Vertices: a good triangle, a repeated vertex, a NaN vertex.
    let mut bin = f32s(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, f32::NAN, 0.0, 0.0]);
    for i in [0u16, 1, 2, 0, 1, 1, 0, 1, 3, 0, 2, 1] {
        bin.extend(i.to_le_bytes());
    }
    let mut j = triangle_json();
    j["accessors"][0]["count"] = json!(4);
    j["accessors"][1]["count"] = json!(12);
    j["bufferViews"] = json!([
        {"buffer": 0, "byteOffset": 0, "byteLength": 48},
        {"buffer": 0, "byteOffset": 48, "byteLength": 24}
    ]);
    j["nodes"] = json!([
        {"mesh": 0, "name": "good"},
        {"mesh": 0, "name": "flat", "scale": [1.0, 0.0, 1.0]},
        {"mesh": 0, "name": "mirrored", "scale": [-1.0, 1.0, 1.0]}
    ]);
    j["scenes"] = json!([{"nodes": [0, 1, 2]}]);
    let s = ok(&embedded(j, &bin));
    assert_eq!(s.meshes[0].triangles, vec![[0, 1, 2], [0, 2, 1]]);
    assert!(s.warnings.iter().any(|w| w.contains("dropped 2 degenerate")), "{:?}", s.warnings);
    let names: Vec<&str> = s.instances.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(names, ["good", "mirrored"]);
    assert!(s.warnings.iter().any(|w| w.contains("singular") && w.contains("'flat'")), "{:?}", s.warnings);
}

#[test]
fn gpu_instancing_hierarchy_and_matrix_nodes() {
    let mut bin = triangle_bin();
    let t = bin.len();
    bin.extend(f32s(&[0.0, 0.0, 0.0, 5.0, 0.0, 0.0]));
    let r = bin.len();
    // Identity and 180 degrees about Z as normalized i16 quaternions.
    for q in [[0i16, 0, 0, 32767], [0, 0, 32767, 0]] {
        for c in q {
            bin.extend(c.to_le_bytes());
        }
    }
    let mut j = triangle_json();
    j["extensionsUsed"] = json!(["EXT_mesh_gpu_instancing"]);
    j["extensionsRequired"] = json!(["EXT_mesh_gpu_instancing"]);
    j["bufferViews"].as_array_mut().unwrap().extend([
        json!({"buffer": 0, "byteOffset": t, "byteLength": 24}),
        json!({"buffer": 0, "byteOffset": r, "byteLength": 16}),
    ]);
    j["accessors"].as_array_mut().unwrap().extend([
        json!({"bufferView": 2, "componentType": 5126, "count": 2, "type": "VEC3"}),
        json!({"bufferView": 3, "componentType": 5122, "normalized": true, "count": 2, "type": "VEC4"}),
    ]);
    j["nodes"] = json!([
        {"name": "root", "matrix": [2.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0, 1.0],
         "children": [1]},
        {"name": "crowd", "mesh": 0, "translation": [1.0, 0.0, 0.0],
         "extensions": {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": 2, "ROTATION": 3}}}}
    ]);
    let s = ok(&embedded(j, &bin));
    assert_eq!(s.meshes.len(), 1);
    assert_eq!(s.instances.len(), 2);
    assert_eq!(s.instances[1].name, "crowd [1]");
    // world = root(scale 2, z+1) * node(x+1) * instance(x+5, rot 180 about Z)
    let p = s.instances[1].transform.transform_point3(Vec3::X);
    assert!((p - Vec3::new(2.0 * (1.0 + 5.0 - 1.0), 0.0, 1.0)).length() < 1e-3, "{p}");
    let p0 = s.instances[0].transform.transform_point3(Vec3::ZERO);
    assert!((p0 - Vec3::new(2.0, 0.0, 1.0)).length() < 1e-6, "{p0}");
}

#[test]
fn textures_share_images_and_tex_coord_1_is_dropped() {
    let img = png(2, 1, &[[255, 0, 0, 255], [0, 0, 255, 255]]);
    let mut j = triangle_json();
    j["images"] = json!([{"uri": format!("data:image/png;base64,{}", b64(&img)), "name": "checker"}]);
    j["samplers"] = json!([{"magFilter": 9728, "wrapS": 33071}, {}]);
    j["textures"] = json!([{"source": 0, "sampler": 0, "name": "nearest"}, {"source": 0, "sampler": 1}]);
    j["materials"] = json!([{
        "pbrMetallicRoughness": {
            "baseColorTexture": {"index": 0},
            "metallicRoughnessTexture": {"index": 1, "texCoord": 1}
        },
        "emissiveTexture": {"index": 1},
        "emissiveFactor": [1.0, 1.0, 1.0]
    }]);
    j["meshes"][0]["primitives"][0]["material"] = json!(0);
    let s = ok(&embedded(j, &triangle_bin()));
    assert_eq!(s.textures.len(), 2);
    assert!(Arc::ptr_eq(&s.textures[0].image, &s.textures[1].image), "one decode, shared");
    assert_eq!((s.textures[0].image.width, s.textures[0].image.height), (2, 1));
    assert_eq!(&s.textures[0].image.rgba8[..4], &[255, 0, 0, 255]);
    assert!(s.textures[0].sampler.nearest);
    assert_eq!(s.textures[0].sampler.wrap_s, Wrap::ClampToEdge);
    assert!(!s.textures[1].sampler.nearest);
    assert_eq!(s.textures[1].name, "checker", "unnamed texture takes the image name");
    let m = &s.materials[0];
    assert!(m.base_color_texture.is_some() && m.emissive_texture.is_some());
    assert!(m.metallic_roughness_texture.is_none());
    assert!(s.warnings.iter().any(|w| w.contains("TEXCOORD_1")), "{:?}", s.warnings);
}

/// Loading from inside a one-thread rayon pool (as a background loader
/// might) must not deadlock on the parallel texture decode.
#[test]
fn loading_inside_a_rayon_pool_does_not_deadlock() {
    let img = png(1, 1, &[[1, 2, 3, 255]]);
    let mut j = triangle_json();
    j["images"] = json!([{"uri": format!("data:image/png;base64,{}", b64(&img))}]);
    j["textures"] = json!([{"source": 0}]);
    j["materials"] = json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
    j["meshes"][0]["primitives"][0]["material"] = json!(0);
    let bytes = embedded(j, &triangle_bin());
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let seen = Arc::new(Mutex::new(Vec::<String>::new()));
    let sink = seen.clone();
    let opts = LoadOptions {
        progress: Some(Arc::new(move |m: &str| sink.lock().unwrap().push(m.to_string()))),
        ..Default::default()
    };
    let s = pool.install(|| load_from_bytes(&bytes, None, "pool.gltf", &opts)).unwrap();
    assert_eq!(s.textures.len(), 1);
    assert!(seen.lock().unwrap().iter().any(|m| m == "decoding textures 1/1"));
}

#[test]
fn unused_materials_and_scene_less_files() {
    // Material 1 is used by no triangle: its (corrupt) texture is never decoded.
    let good = png(1, 1, &[[1, 2, 3, 255]]);
    let mut j = triangle_json();
    j["images"] = json!([
        {"uri": format!("data:image/png;base64,{}", b64(&good))},
        {"uri": format!("data:image/png;base64,{}", b64(b"\x89PNG\r\n\x1a\nbroken"))}
    ]);
    j["textures"] = json!([{"source": 0}, {"source": 1}]);
    j["materials"] = json!([
        {"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}},
        {"name": "unused", "pbrMetallicRoughness": {"baseColorTexture": {"index": 1}}}
    ]);
    j["meshes"][0]["primitives"][0]["material"] = json!(0);
    // No "scene" and no "scenes": every root node is shown.
    j.as_object_mut().unwrap().remove("scene");
    j.as_object_mut().unwrap().remove("scenes");
    j["nodes"] = json!([{"mesh": 0, "children": [1]}, {"mesh": 0}, {"mesh": 0}]);
    let s = ok(&embedded(j, &triangle_bin()));
    assert_eq!(s.textures.len(), 1);
    assert_eq!(s.materials.len(), 2);
    assert!(s.materials[1].base_color_texture.is_none());
    assert_eq!(s.instances.len(), 3, "roots 0 and 2, and child 1");
    assert!(s.warnings.iter().any(|w| w.contains("no scene")), "{:?}", s.warnings);
}

#[test]
fn shared_subtrees_cannot_explode() {
    // Each node lists the next one twice: 2^40 paths to the last node.
    let mut nodes: Vec<Value> = (0..40).map(|i| json!({"children": [i + 1, i + 1]})).collect();
    nodes.push(json!({"mesh": 0}));
    let mut j = triangle_json();
    j["nodes"] = Value::Array(nodes);
    let e = from_bytes(&embedded(j, &triangle_bin()), "dag.gltf").unwrap_err();
    assert!(e.reason.contains("node visits"), "{e}");
}

#[test]
fn uris_outside_the_folder_need_permission() {
    let tmp = TempDir::new("outside");
    let scene_dir = tmp.0.join("scene");
    std::fs::create_dir_all(&scene_dir).unwrap();
    std::fs::write(tmp.0.join("shared.bin"), triangle_bin()).unwrap();
    let mut j = triangle_json();
    j["buffers"] = json!([{"byteLength": 44, "uri": "../shared.bin"}]);
    let file = scene_dir.join("up.gltf");
    std::fs::write(&file, serde_json::to_vec(&j).unwrap()).unwrap();
    let e = load(&file, &LoadOptions::default()).unwrap_err();
    assert!(e.reason.contains("outside"), "{e}");
    let opts = LoadOptions { allow_outside_uris: true, ..Default::default() };
    assert_eq!(load(&file, &opts).unwrap().instanced_triangle_count(), 1);
    // Absolute path to the same file: refused, then allowed.
    j["buffers"][0]["uri"] = json!(format!("file://{}", tmp.0.join("shared.bin").display()));
    std::fs::write(&file, serde_json::to_vec(&j).unwrap()).unwrap();
    assert!(load(&file, &LoadOptions::default()).unwrap_err().reason.contains("outside"));
    assert!(load(&file, &opts).is_ok());
    // An absolute file URI that points inside the folder is fine.
    std::fs::write(scene_dir.join("in.bin"), triangle_bin()).unwrap();
    j["buffers"][0]["uri"] = json!(format!("file://{}", scene_dir.join("in.bin").display()));
    std::fs::write(&file, serde_json::to_vec(&j).unwrap()).unwrap();
    assert!(load(&file, &LoadOptions::default()).is_ok());
    // Percent-encoded relative names are decoded.
    std::fs::write(scene_dir.join("a b.bin"), triangle_bin()).unwrap();
    j["buffers"][0]["uri"] = json!("a%20b.bin");
    std::fs::write(&file, serde_json::to_vec(&j).unwrap()).unwrap();
    assert!(load(&file, &LoadOptions::default()).is_ok());
    // From memory without a base folder, only data URIs work.
    let e = from_bytes(&serde_json::to_vec(&j).unwrap(), "mem.gltf").unwrap_err();
    assert!(e.reason.contains("base folder"), "{e}");
    assert_eq!(e.path, PathBuf::from("mem.gltf"));
    let s = load_from_bytes(&serde_json::to_vec(&j).unwrap(), Some(&scene_dir), "mem.gltf", &LoadOptions::default());
    assert_eq!(s.unwrap().name, "mem.gltf");
}

#[test]
fn glb_round_trip() {
    let s = from_bytes(&glb(triangle_json(), &triangle_bin()), "t.glb").unwrap();
    assert_eq!(s.instanced_triangle_count(), 1);
    assert_eq!(s.instances[0].name, "tri");
    assert_eq!(s.name, "t.glb");
}

// ---------------------------------------------------------------------------
// Broken files
// ---------------------------------------------------------------------------

/// One broken file: its name, bytes and words its error must contain.
struct Broken {
    file: &'static str,
    bytes: Vec<u8>,
    expect: &'static [&'static str],
}

fn broken(file: &'static str, bytes: Vec<u8>, expect: &'static [&'static str]) -> Broken {
    Broken { file, bytes, expect }
}

fn json_with(edit: impl FnOnce(&mut Value)) -> Vec<u8> {
    let mut j = triangle_json();
    j["buffers"] = json!([{"byteLength": 44, "uri": data_uri(&triangle_bin())}]);
    edit(&mut j);
    serde_json::to_vec(&j).unwrap()
}

fn broken_corpus() -> Vec<Broken> {
    let good_json = json_with(|_| {});
    let good_glb = glb(triangle_json(), &triangle_bin());
    let corrupt_png = {
        let mut p = png(4, 4, &[[9, 9, 9, 255]; 16]);
        let n = p.len();
        for b in &mut p[40..n - 12] {
            *b ^= 0x5a;
        }
        p
    };
    let with_image = |uri: String| {
        json_with(move |j| {
            j["images"] = json!([{"uri": uri}]);
            j["textures"] = json!([{"source": 0}]);
            j["materials"] = json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
            j["meshes"][0]["primitives"][0]["material"] = json!(0);
        })
    };
    let mut glb_json_len = good_glb.clone();
    glb_json_len[12..16].copy_from_slice(&10_000u32.to_le_bytes());
    let mut glb_bin_len = good_glb.clone();
    let bin_at = 20 + u32::from_le_bytes(good_glb[12..16].try_into().unwrap()) as usize;
    glb_bin_len[bin_at..bin_at + 4].copy_from_slice(&1_000u32.to_le_bytes());
    let mut glb_short_json = good_glb.clone();
    glb_short_json[12..16].copy_from_slice(&40u32.to_le_bytes());
    let mut glb_truncated_fixed = good_glb[..good_glb.len() - 10].to_vec();
    let l = glb_truncated_fixed.len() as u32;
    glb_truncated_fixed[8..12].copy_from_slice(&l.to_le_bytes());

    vec![
        broken("empty.gltf", Vec::new(), &["empty file"]),
        broken("empty.glb", Vec::new(), &["empty file"]),
        broken("image.glb", png(1, 1, &[[0, 0, 0, 255]]), &["png image", "not a gltf"]),
        broken("garbage.glb", b"hello world, not a glb".to_vec(), &["not a glb"]),
        broken("truncated.gltf", good_json[..good_json.len() / 2].to_vec(), &["invalid json", "eof"]),
        broken("not-gltf.gltf", b"{\"foo\": 1}".to_vec(), &["asset.version"]),
        broken("v1.gltf", json_with(|j| j["asset"]["version"] = json!("1.0")), &["version '1.0'"]),
        broken("truncated.glb", good_glb[..good_glb.len() - 10].to_vec(), &["truncated glb"]),
        broken("truncated-header.glb", good_glb[..9].to_vec(), &["truncated glb", "header"]),
        broken("truncated-bin.glb", glb_truncated_fixed, &["bin", "declares"]),
        broken("json-chunk-length.glb", glb_json_len, &["chunk 0 (json) declares 10000 bytes"]),
        broken("bin-chunk-length.glb", glb_bin_len, &["chunk 1 (bin) declares 1000 bytes"]),
        broken("short-json-chunk.glb", glb_short_json, &["invalid"]),
        broken("short-buffer.gltf", json_with(|j| j["buffers"][0]["byteLength"] = json!(400)), &["buffer 0", "400"]),
        broken(
            "view-past-buffer.gltf",
            json_with(|j| j["bufferViews"][0]["byteLength"] = json!(4000)),
            &["bufferview 0", "past the end of buffer 0"],
        ),
        broken(
            "accessor-past-view.gltf",
            json_with(|j| j["accessors"][0]["count"] = json!(4)),
            &["position", "need 48 bytes", "has 36"],
        ),
        broken(
            "accessor-offset-past-view.gltf",
            json_with(|j| j["accessors"][0]["byteOffset"] = json!(4)),
            &["position", "need 40 bytes"],
        ),
        broken(
            "small-stride.gltf",
            json_with(|j| j["bufferViews"][0]["byteStride"] = json!(8)),
            &["bytestride 8", "smaller than the 12-byte element"],
        ),
        broken(
            "index-out-of-range.gltf",
            json_with(|j| {
                let mut bin = triangle_bin();
                bin[40..42].copy_from_slice(&7u16.to_le_bytes());
                j["buffers"][0]["uri"] = json!(data_uri(&bin));
            }),
            &["index 7", "out of range", "3 vertices"],
        ),
        broken(
            "4e9-vertices.gltf",
            json_with(|j| j["accessors"][0]["count"] = json!(4_000_000_000u64)),
            &["position", "4000000000 elements"],
        ),
        broken(
            "4e9-sparse-vertices.gltf",
            json_with(|j| {
                j["accessors"][0] = json!({
                    "componentType": 5126, "count": 4_000_000_000u64, "type": "VEC3",
                    "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0],
                    "sparse": {"count": 1, "indices": {"bufferView": 1, "componentType": 5123},
                               "values": {"bufferView": 0}}
                });
            }),
            &["4000000000 elements", "far more than the file"],
        ),
        broken(
            "sparse-index-out-of-range.gltf",
            json_with(|j| {
                j["accessors"][0]["sparse"] = json!({"count": 3,
                    "indices": {"bufferView": 1, "componentType": 5123},
                    "values": {"bufferView": 0}});
                let mut bin = triangle_bin();
                bin[40..42].copy_from_slice(&9u16.to_le_bytes());
                j["buffers"][0]["uri"] = json!(data_uri(&bin));
                // Indices stay in range for the primitive only through the sparse accessor.
                j["meshes"][0]["primitives"][0].as_object_mut().unwrap().remove("indices");
            }),
            &["sparse index 9", "out of range"],
        ),
        broken(
            "position-vec2.gltf",
            json_with(|j| j["accessors"][0]["type"] = json!("VEC2")),
            &["position", "2 components"],
        ),
        broken(
            "normal-count.gltf",
            json_with(|j| {
                j["accessors"].as_array_mut().unwrap().push(json!(
                    {"bufferView": 0, "componentType": 5126, "count": 2, "type": "VEC3"}));
                j["meshes"][0]["primitives"][0]["attributes"]["NORMAL"] = json!(2);
            }),
            &["normal has 2 elements but position has 3"],
        ),
        broken(
            "float-indices.gltf",
            json_with(|j| j["accessors"][1]["componentType"] = json!(5126)),
            &["index accessor 1", "unsigned integer"],
        ),
        broken(
            "missing-accessor.gltf",
            json_with(|j| j["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(99)),
            &["accessor 99 does not exist"],
        ),
        broken(
            "bad-component-type.gltf",
            json_with(|j| j["accessors"][0]["componentType"] = json!(1234)),
            &["invalid gltf", "componenttype"],
        ),
        broken(
            "node-cycle.gltf",
            json_with(|j| {
                j["nodes"] = json!([{"name": "a", "children": [1]}, {"name": "b", "mesh": 0, "children": [2]},
                                    {"name": "c", "children": [0]}]);
            }),
            &["cycle", "node 0 'a'"],
        ),
        broken("self-parent.gltf", json_with(|j| j["nodes"] = json!([{"mesh": 0, "children": [0]}])), &["cycle"]),
        broken(
            "missing-buffer.gltf",
            json_with(|j| j["buffers"][0]["uri"] = json!("missing.bin")),
            &["buffer 0", "file not found", "missing.bin"],
        ),
        broken("missing-image.gltf", with_image("missing.png".into()), &["image 0", "missing.png", "not found"]),
        broken(
            "malformed-data-uri.gltf",
            json_with(|j| {
                j["buffers"][0]["uri"] = json!("data:application/octet-stream;base64,@@@@AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA")
            }),
            &["buffer 0", "malformed data uri", "invalid base64"],
        ),
        broken(
            "data-uri-without-comma.gltf",
            json_with(|j| j["buffers"][0]["uri"] = json!("data:application/octet-stream;base64")),
            &["buffer 0"],
        ),
        broken(
            "corrupt-png.gltf",
            with_image(format!("data:image/png;base64,{}", b64(&corrupt_png))),
            &["image 0", "corrupt"],
        ),
        broken(
            "not-an-image.gltf",
            with_image(format!("data:image/png;base64,{}", b64(b"definitely not pixels"))),
            &["image 0", "unrecognised image format"],
        ),
        broken(
            "required-extension.gltf",
            json_with(|j| {
                j["extensionsUsed"] = json!(["KHR_draco_mesh_compression"]);
                j["extensionsRequired"] = json!(["KHR_draco_mesh_compression"]);
            }),
            &["required extension 'khr_draco_mesh_compression' is not supported"],
        ),
        broken(
            "etc-passwd.gltf",
            json_with(|j| j["buffers"][0]["uri"] = json!("../../etc/passwd")),
            &["buffer 0", "../../etc/passwd", "outside the scene's folder"],
        ),
        broken(
            "absolute.gltf",
            json_with(|j| j["buffers"][0]["uri"] = json!("/etc/passwd")),
            &["buffer 0", "outside the scene's folder"],
        ),
        broken(
            "file-uri.gltf",
            json_with(|j| j["buffers"][0]["uri"] = json!("file:///etc/passwd")),
            &["outside the scene's folder"],
        ),
        broken(
            "encoded-parent.gltf",
            json_with(|j| j["buffers"][0]["uri"] = json!("%2e%2e/%2e%2e/etc/passwd")),
            &["outside the scene's folder"],
        ),
        broken(
            "outside-image.gltf",
            with_image("../../../etc/passwd".into()),
            &["image 0", "outside the scene's folder"],
        ),
        broken(
            "http.gltf",
            json_with(|j| j["buffers"][0]["uri"] = json!("https://example.com/x.bin")),
            &["unsupported uri scheme 'https:'"],
        ),
        broken(
            "no-bin-chunk.gltf",
            json_with(|j| {
                j["buffers"][0].as_object_mut().unwrap().remove("uri");
            }),
            &["buffer 0 has no uri"],
        ),
    ]
}

#[test]
fn broken_files_are_refused_with_clear_errors() {
    let tmp = TempDir::new("broken");
    let corpus = broken_corpus();
    assert!(corpus.len() >= 40);
    for case in corpus {
        let path = tmp.0.join(case.file);
        std::fs::write(&path, &case.bytes).unwrap();
        let e = match load(&path, &LoadOptions::default()) {
            Ok(_) => panic!("{}: loaded although broken", case.file),
            Err(e) => e,
        };
        let msg = e.to_string();
        println!("{msg}");
        assert_eq!(e.path, path, "{msg}");
        assert!(msg.starts_with(&path.display().to_string()), "error must name the file: {msg}");
        assert!(!msg.contains("internal error"), "{}: a check is missing: {msg}", case.file);
        let lower = msg.to_lowercase();
        for want in case.expect {
            assert!(lower.contains(want), "{}: expected '{want}' in: {msg}", case.file);
        }
        // Loading the same bytes from memory gives the same verdict.
        let mem = load_from_bytes(&case.bytes, Some(&tmp.0), case.file, &LoadOptions::default());
        assert!(mem.is_err(), "{}", case.file);
    }
}

/// Every prefix and many single-byte corruptions of a small GLB must give a
/// clean result (a scene or an error found by a check, never a panic).
#[test]
fn truncations_and_byte_flips_never_reach_the_panic_guard() {
    let mut j = triangle_json();
    j["nodes"] = json!([{"mesh": 0, "children": [1]}, {"mesh": 0, "scale": [2.0, 2.0, 2.0]}]);
    j["scenes"] = json!([{"nodes": [0]}]);
    let good = glb(j, &triangle_bin());
    assert!(from_bytes(&good, "fuzz.glb").is_ok());
    let check = |bytes: &[u8], what: &str| {
        if let Err(e) = from_bytes(bytes, "fuzz.glb") {
            assert!(!e.reason.contains("internal error"), "{what}: {e}");
        }
    };
    for n in 0..good.len() {
        check(&good[..n], &format!("prefix {n}"));
    }
    let json_end = 20 + u32::from_le_bytes(good[12..16].try_into().unwrap()) as usize;
    for i in 0..good.len() {
        for v in [0x00u8, 0xff, b'9'] {
            // Inside the JSON only digits matter (anything else is a syntax error).
            if (20..json_end).contains(&i) && !good[i].is_ascii_digit() {
                continue;
            }
            let mut b = good.clone();
            b[i] = v;
            check(&b, &format!("byte {i} = {v:#x}"));
        }
    }
}

// ---------------------------------------------------------------------------
// Animations
// ---------------------------------------------------------------------------

/// One sampler of an animation channel: (path, interpolation, key times,
/// values as flat floats, accessor type of the values).
type Track<'a> = (&'a str, &'a str, &'a [f32], &'a [f32], &'a str);

/// The one-triangle document with node 0 animated by `tracks` (one
/// channel each) and the node's own fields from `node`.
fn animated(node: Value, tracks: &[Track]) -> Vec<u8> {
    let mut bin = triangle_bin();
    let mut j = triangle_json();
    j["nodes"] = json!([node]);
    let (mut channels, mut samplers) = (Vec::new(), Vec::new());
    for (k, (path, interpolation, times, values, ty)) in tracks.iter().enumerate() {
        let dims = match *ty {
            "SCALAR" => 1,
            "VEC2" => 2,
            "VEC3" => 3,
            _ => 4,
        };
        for (data, count, ty) in [(*times, times.len(), "SCALAR"), (*values, values.len() / dims, *ty)] {
            let at = bin.len();
            bin.extend(f32s(data));
            let views = j["bufferViews"].as_array_mut().unwrap();
            views.push(json!({"buffer": 0, "byteOffset": at, "byteLength": data.len() * 4}));
            let view = views.len() - 1;
            let accessors = j["accessors"].as_array_mut().unwrap();
            accessors.push(json!({"bufferView": view, "componentType": 5126, "count": count, "type": ty}));
        }
        let n = j["accessors"].as_array().unwrap().len();
        samplers.push(json!({"input": n - 2, "output": n - 1, "interpolation": interpolation}));
        channels.push(json!({"sampler": k, "target": {"node": 0, "path": path}}));
    }
    j["animations"] = json!([{"name": "clip", "channels": channels, "samplers": samplers}]);
    embedded(j, &bin)
}

#[test]
fn animation_channels_move_the_node_with_each_interpolation() {
    let node = json!({"mesh": 0, "name": "tri"});
    let quarter = std::f32::consts::FRAC_1_SQRT_2;
    let s = ok(&animated(
        node,
        &[
            ("translation", "LINEAR", &[0.0, 2.0], &[0.0, 0.0, 0.0, 4.0, 0.0, 0.0], "VEC3"),
            ("scale", "STEP", &[0.0, 1.0], &[1.0, 1.0, 1.0, 2.0, 2.0, 2.0], "VEC3"),
            // CUBICSPLINE with zero tangents from identity to 90 degrees about z.
            (
                "rotation",
                "CUBICSPLINE",
                &[0.0, 2.0],
                &[
                    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, quarter,
                    quarter, 0.0, 0.0, 0.0, 0.0,
                ],
                "VEC4",
            ),
        ],
    ));
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    assert_eq!(s.animations(), vec![("clip".to_string(), 2.0)]);
    let mut moved = s.clone();
    moved.set_time(0, 1.5);
    let m = moved.instances[0].transform;
    // x = 3 (LINEAR), scale 2 (STEP past its second key), rotation: the
    // Hermite weight of the end at s = 0.75 is 0.84375 of the way (by
    // components, then normalised).
    assert!((Vec3::from(m.translation) - Vec3::new(3.0, 0.0, 0.0)).length() < 1e-5, "{m:?}");
    let x = m.transform_vector3(Vec3::X);
    assert!((x.length() - 2.0).abs() < 1e-5);
    let (w, z) = (1.0 - 0.84375 + 0.84375 * quarter, 0.84375 * quarter);
    let angle = 2.0 * z.atan2(w);
    assert!((x.y.atan2(x.x) - angle).abs() < 1e-4, "{x} vs {angle}");
}

#[test]
fn bad_animation_data_is_dropped_with_a_warning() {
    let node = || json!({"mesh": 0, "name": "tri"});
    let xyz = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0];
    let cases: [(&str, Track, &str); 6] = [
        ("NaN key time", ("translation", "LINEAR", &[0.0, f32::NAN], &xyz, "VEC3"), "key time 1 is NaN"),
        ("NaN value", ("scale", "LINEAR", &[0.0, 1.0], &[1.0, 1.0, f32::NAN, 1.0, 1.0, 1.0], "VEC3"), "not finite"),
        ("times out of order", ("translation", "STEP", &[1.0, 0.5], &xyz, "VEC3"), "not increasing"),
        (
            "more times than values",
            ("translation", "LINEAR", &[0.0, 1.0, 2.0], &xyz, "VEC3"),
            "3 key times but 2 values",
        ),
        ("cubic without tangents", ("translation", "CUBICSPLINE", &[0.0, 1.0], &xyz, "VEC3"), "expected 6"),
        (
            "zero quaternion",
            ("rotation", "LINEAR", &[0.0, 1.0], &[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], "VEC4"),
            "zero quaternion",
        ),
    ];
    for (what, track, reason) in cases {
        let s = ok(&animated(node(), &[track]));
        assert!(s.animations().is_empty(), "{what}: {:?}", s.animations());
        assert!(
            s.warnings
                .iter()
                .any(|w| w.contains("animation 'clip' channel 0") && w.contains(reason) && w.contains("skipped")),
            "{what}: {:?}",
            s.warnings
        );
        assert_eq!(s.instances.len(), 1, "{what}: the scene itself still loads");
    }
    // A good channel next to a bad one keeps the animation.
    let s = ok(&animated(
        node(),
        &[("translation", "LINEAR", &[0.0, 1.0], &xyz, "VEC3"), ("scale", "LINEAR", &[0.0, f32::NAN], &xyz, "VEC3")],
    ));
    assert_eq!(s.animations(), vec![("clip".to_string(), 1.0)]);
    // Values of the wrong type refuse the file, naming the channel.
    let e = from_bytes(&animated(node(), &[("translation", "LINEAR", &[0.0, 1.0], &[0.0; 4], "VEC2")]), "bad.gltf")
        .unwrap_err();
    assert!(e.reason.contains("channel 0") && e.reason.contains("expected [3]"), "{e}");
    // A matrix node may not be animated.
    let matrix =
        json!({"mesh": 0, "matrix": [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]});
    let s = ok(&animated(matrix, &[("translation", "LINEAR", &[0.0, 1.0], &xyz, "VEC3")]));
    assert!(s.animations().is_empty() && s.warnings.iter().any(|w| w.contains("matrix")), "{:?}", s.warnings);
}

#[test]
fn an_animated_node_singular_at_rest_is_kept_and_traced_once_it_grows() {
    let node = json!({"mesh": 0, "name": "grows", "scale": [0.0, 0.0, 0.0]});
    let s = ok(&animated(node, &[("scale", "LINEAR", &[0.0, 1.0], &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0], "VEC3")]));
    assert_eq!(s.instances.len(), 1, "kept: {:?}", s.warnings);
    let mut w = raypack::render::World::new(s, &Default::default());
    assert!(w.accel.tlas.instance_ids.is_empty(), "singular at rest: not in the TLAS");
    let u = w.set_time(0, 0.5);
    assert_eq!((u.moved, u.tlas_rebuilt), (1, true));
    assert_eq!(w.accel.tlas.instance_ids, vec![0]);
}
