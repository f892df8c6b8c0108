//! The render plan: what this scene, with these settings, needs traced.
//! Everything a scene cannot use is skipped, and the plan says why, so the
//! overlay and the tests can see it.

use super::settings::{DebugView, RenderSettings};
use super::World;
use crate::scene::{Material, Scene};

#[derive(Clone, Debug, PartialEq)]
pub struct RenderPlan {
    /// Trace shadow rays (there are lights and shadows are on).
    pub shadow_rays: bool,
    /// Shade with the lights at all (false: no lights, only emission and ambient).
    pub direct_light: bool,
    /// Spawn mirror reflection rays (some material reflects).
    pub reflection_rays: bool,
    /// Spawn refraction rays (some material transmits).
    pub refraction_rays: bool,
    /// Bounces allowed beyond the primary hit.
    pub max_depth: u32,
    /// Some instanced mesh needs the any-hit alpha test.
    pub alpha_test: bool,
    /// Traversal goes through the TLAS (false: a lone identity instance).
    pub uses_tlas: bool,
    /// Debug views that only look at the primary hit trace nothing else.
    pub primary_only: bool,
    /// Why each thing is traced or skipped, for the overlay and logs.
    pub reasons: Vec<String>,
}

impl RenderPlan {
    pub fn new(world: &World, settings: &RenderSettings) -> RenderPlan {
        let scene = &world.scene;
        let primary_only = matches!(settings.debug_view, DebugView::Normals | DebugView::Albedo);
        let used = used_materials(scene);
        let has_lights = !scene.lights.is_empty();
        // --no-skip: act as if some material mirrored and transmitted.
        let mirrors = settings.no_skip || used.iter().any(|m| is_possible_mirror(m, settings));
        let transmits = settings.no_skip || used.iter().any(|m| m.transmission > 0.0);
        let mut reasons = Vec::new();
        let mut say = |on: bool, yes: &str, no: String| reasons.push(if on { yes.to_string() } else { no });

        let direct_light = has_lights && !primary_only;
        let shadow_rays = direct_light && settings.shadows;
        say(
            shadow_rays,
            "shadow rays: one per light per shaded hit",
            if primary_only {
                "no shadow rays: debug view shows primary hits only".into()
            } else if !has_lights {
                "no shadow rays: the scene has no lights".into()
            } else {
                "no shadow rays: shadows are off".into()
            },
        );
        let reflection_rays = !primary_only && settings.reflections && settings.max_depth > 0 && (mirrors || transmits);
        say(
            reflection_rays,
            "reflection rays: mirror or glass materials present",
            if !(mirrors || transmits) {
                format!(
                    "no reflection rays: no material has metallic >= {} and roughness <= {}, none transmits",
                    settings.mirror_metallic_min, settings.mirror_roughness_max
                )
            } else {
                "no reflection rays: reflections off, depth 0 or a debug view".into()
            },
        );
        let refraction_rays = !primary_only && settings.refractions && settings.max_depth > 0 && transmits;
        say(
            refraction_rays,
            "refraction rays: transmissive materials present",
            if transmits {
                "no refraction rays: refractions off, depth 0 or a debug view".into()
            } else {
                "no refraction rays: no material transmits".into()
            },
        );
        let alpha_test = world.accel.has_alpha_test();
        say(
            alpha_test,
            "alpha test: on for alpha-masked meshes only",
            "no alpha test: every material is opaque".into(),
        );
        let uses_tlas = world.accel.lone_instance.is_none();
        say(uses_tlas, "TLAS: traversed over instances", "no TLAS hop: one instance with identity transform".into());
        RenderPlan {
            shadow_rays,
            direct_light,
            reflection_rays,
            refraction_rays,
            max_depth: if reflection_rays || refraction_rays { settings.max_depth } else { 0 },
            alpha_test,
            uses_tlas,
            primary_only,
            reasons,
        }
    }
}

/// Whether a material can be a mirror somewhere: factors are upper bounds
/// of the textured values (glTF multiplies), so a textured roughness can
/// only make it smoother.
pub fn is_possible_mirror(m: &Material, s: &RenderSettings) -> bool {
    m.metallic >= s.mirror_metallic_min
        && (m.roughness <= s.mirror_roughness_max || m.metallic_roughness_texture.is_some())
        && !m.unlit
}

/// Materials referenced by some instanced triangle.
fn used_materials(scene: &Scene) -> Vec<&Material> {
    let mut used = vec![false; scene.materials.len()];
    let mut mesh_seen = vec![false; scene.meshes.len()];
    for inst in &scene.instances {
        let mi = inst.mesh as usize;
        if std::mem::replace(&mut mesh_seen[mi], true) {
            continue;
        }
        for &m in &scene.meshes[mi].triangle_materials {
            if let Some(u) = used.get_mut(m as usize) {
                *u = true;
            }
        }
    }
    scene.materials.iter().zip(used).filter(|(_, u)| *u).map(|(m, _)| m).collect()
}
