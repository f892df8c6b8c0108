//! Surface evaluation at a hit, the Whitted shading terms, and the
//! self-intersection-free origin offset for secondary rays.

use std::sync::LazyLock;

use glam::{DMat3, DVec3, Vec2, Vec3, Vec3A, Vec4};

use crate::accel::triangle::T_ERROR;
use crate::accel::{AccelInstance, Hit, Ray};
use crate::geom::numerics::gamma64;
use crate::scene::texture::sample_lod_all;
use crate::scene::{Light, LightKind, Material, Scene, Texture, TextureRef};

use super::cone::{self, Cone};
use super::settings::SpawnOffset;
use super::World;

/// Everything shading needs about a hit, in world space. Both normals face
/// the side the ray came from.
#[derive(Clone, Debug)]
pub struct Surface {
    pub position: Vec3,
    /// Per-axis bound on how far rounding can put `position` (and a ray
    /// spawned from it, once the traversal has it in object space) off the
    /// triangle's plane: see `spawn_origin`.
    pub position_error: Vec3,
    pub geometric_normal: Vec3,
    pub shading_normal: Vec3,
    /// The ray hit the side the geometric normal points to (entering a solid).
    pub front_face: bool,
    pub base_color: Vec4,
    pub metallic: f32,
    pub roughness: f32,
    pub emissive: Vec3,
    pub material: u32,
    /// log2 of the texture footprint's side in uv units (see `cone::uv_lod`).
    pub uv_lod: f32,
}

/// Interpolates the hit triangle's attributes and the material, reading
/// textures at their base level.
pub fn surface(world: &World, ray: &Ray, hit: &Hit) -> Surface {
    surface_in_cone(world, ray, hit, Cone::NONE)
}

/// Like [`surface`], with textures filtered over the footprint of the ray's `cone`.
pub fn surface_in_cone(world: &World, ray: &Ray, hit: &Hit, cone: Cone) -> Surface {
    let scene = &world.scene;
    let inst = &world.accel.instances[hit.instance as usize];
    let mesh = &scene.meshes[scene.instances[hit.instance as usize].mesh as usize];
    let prim = hit.primitive as usize;
    let tri = mesh.triangles[prim].map(|i| i as usize);
    let (u, v) = (hit.u, hit.v);
    let w = 1.0 - u - v;
    let [p0, p1, p2] = tri.map(|i| mesh.positions[i]);
    // Position from barycentrics in object space (more accurate than o + t d;
    // Wächter & Binder 2019), then to world.
    let object_position = p0 * w + p1 * u + p2 * v;
    // Identity instances (most of a typical glTF scene) skip the matrix
    // products, whose terms would be exactly x * 1 + 0.
    let position = if inst.identity { object_position } else { inst.object_to_world.transform_point3(object_position) };
    let to_world =
        |n: Vec3| if inst.identity { Vec3A::from(n).normalize_or_zero().into() } else { inst.normal_to_world(n) };
    let fresh;
    let errors = match world.instance_errors.get(hit.instance as usize) {
        Some(e) => e,
        None => {
            fresh = InstanceError::new(inst);
            &fresh
        }
    };
    let position_error = position_error(errors, [p0, p1, p2], [w, u, v], object_position, position);
    let mut ng = to_world((p1 - p0).cross(p2 - p0));
    let mut ns = if mesh.normals.is_empty() {
        ng
    } else {
        let n = mesh.normals[tri[0]] * w + mesh.normals[tri[1]] * u + mesh.normals[tri[2]] * v;
        if n.length_squared() > 0.0 && n.is_finite() {
            to_world(n)
        } else {
            ng
        }
    };
    if ns == Vec3::ZERO {
        ns = ng;
    }
    let front_face = ng.dot(ray.dir) < 0.0;
    if !front_face {
        ng = -ng;
    }
    if ns.dot(ray.dir) > 0.0 {
        ns = -ns;
    }
    let uv = if mesh.uvs.is_empty() {
        Vec2::ZERO
    } else {
        mesh.uvs[tri[0]] * w + mesh.uvs[tri[1]] * u + mesh.uvs[tri[2]] * v
    };
    let color = if mesh.colors.is_empty() {
        Vec4::ONE
    } else {
        mesh.colors[tri[0]] * w + mesh.colors[tri[1]] * u + mesh.colors[tri[2]] * v
    };
    let material = mesh.triangle_materials.get(prim).copied().unwrap_or(0);
    let m = material_or_default(scene, material);
    let textured =
        m.base_color_texture.is_some() || m.metallic_roughness_texture.is_some() || m.emissive_texture.is_some();
    let uv_lod = if textured && cone.spread + cone.width > 0.0 && !mesh.uvs.is_empty() {
        let [t0, t1, t2] = tri.map(|i| mesh.uvs[i]);
        let uv_area = (t1 - t0).perp_dot(t2 - t0).abs();
        let (e1, e2) = (p1 - p0, p2 - p0);
        let world_area = if inst.identity {
            e1.cross(e2).length()
        } else {
            let m = &inst.object_to_world;
            m.transform_vector3(e1).cross(m.transform_vector3(e2)).length()
        };
        let len = ray.dir.length();
        let cos = ng.dot(ray.dir) / (ng.length() * len);
        cone::uv_lod(cone.width_at(hit.t * len), cos, uv_area, world_area)
    } else {
        f32::NEG_INFINITY
    };
    let sample = |t: Option<(&TextureRef, &Texture)>, srgb: bool| {
        t.map_or(Vec4::ONE, |(r, tex)| tex.sample_lod(r.uv(uv), tex.lod(uv_lod + r.lod_bias()), srgb))
    };
    let (base, mr) = (texture_of(scene, &m.base_color_texture), texture_of(scene, &m.metallic_roughness_texture));
    let (base, mr) = match (base, mr) {
        // Same transform and layout: one footprint for both maps.
        (Some((rb, tb)), Some((rm, tm))) if rb.transform == rm.transform && tb.same_layout(tm) => {
            let [b, m] = sample_lod_all([(tb, true), (tm, false)], rb.uv(uv), tb.lod(uv_lod + rb.lod_bias()));
            (b, m)
        }
        _ => (sample(base, true), sample(mr, false)),
    };
    let base_color = m.base_color * base * color;
    Surface {
        position,
        position_error,
        geometric_normal: ng,
        shading_normal: ns,
        front_face,
        base_color,
        metallic: (m.metallic * mr.z).clamp(0.0, 1.0),
        roughness: (m.roughness * mr.y).clamp(0.0, 1.0),
        emissive: m.emissive * sample(texture_of(scene, &m.emissive_texture), true).truncate(),
        material,
        uv_lod,
    }
}

/// Material `index` of the scene, or the default material for an index
/// without one (made once: its name would be an allocation per hit).
fn material_or_default(scene: &Scene, index: u32) -> &Material {
    static DEFAULT: LazyLock<Material> = LazyLock::new(Material::default);
    scene.materials.get(index as usize).unwrap_or(&DEFAULT)
}

/// A material's texture slot and the texture it names, if both exist.
fn texture_of<'a>(scene: &'a Scene, slot: &'a Option<TextureRef>) -> Option<(&'a TextureRef, &'a Texture)> {
    slot.as_ref().and_then(|r| Some((r, scene.textures.get(r.texture as usize)?)))
}

/// Schlick's Fresnel approximation.
#[inline]
pub fn schlick(f0: Vec3, cos_theta: f32) -> Vec3 {
    let m = (1.0 - cos_theta.clamp(0.0, 1.0)).powi(5);
    f0 + (Vec3::ONE - f0) * m
}

/// Reflectance at normal incidence: glTF's metal/dielectric blend.
#[inline]
pub fn f0(s: &Surface, ior: f32) -> Vec3 {
    let d = ((ior - 1.0) / (ior + 1.0)).powi(2);
    Vec3::splat(d).lerp(s.base_color.truncate(), s.metallic)
}

/// Where a light is seen from `p`: unit direction towards it, distance
/// (inf for directional), and the radiance arriving (before visibility).
#[inline]
pub fn light_sample(light: &Light, p: Vec3) -> Option<(Vec3, f32, Vec3)> {
    match light.kind {
        LightKind::Directional => Some((-light.direction, f32::INFINITY, light.intensity)),
        LightKind::Point | LightKind::Spot { .. } => {
            let to = light.position - p;
            let d2 = to.length_squared();
            if !(d2 > 0.0) || !d2.is_finite() {
                return None;
            }
            let d = d2.sqrt();
            let l = to / d;
            let mut falloff = 1.0 / d2;
            if let Some(range) = light.range {
                // KHR_lights_punctual's recommended smooth range window.
                falloff *= (1.0 - (d / range).powi(4)).clamp(0.0, 1.0);
            }
            if let LightKind::Spot { inner_cone, outer_cone } = light.kind {
                let cos_outer = outer_cone.cos();
                let cos_inner = inner_cone.cos();
                let cd = (-l).dot(light.direction);
                let t = ((cd - cos_outer) / (cos_inner - cos_outer).max(1e-4)).clamp(0.0, 1.0);
                falloff *= t * t;
            }
            (falloff > 0.0).then_some((l, d, light.intensity * falloff))
        }
    }
}

/// Direct light reflected by a surface: Lambert diffuse for the dielectric
/// part plus a normalised Blinn-Phong highlight weighted by Fresnel, with
/// the terms that do not depend on the light worked out once per hit.
pub struct Brdf {
    n: Vec3,
    geometric_normal: Vec3,
    f0: Vec3,
    diffuse: Vec3,
    shininess: f32,
    /// Blinn-Phong's normalisation, (shininess + 8) / 8 pi.
    norm: f32,
}

impl Brdf {
    pub fn new(s: &Surface, f0: Vec3, diffuse_weight: f32) -> Brdf {
        let albedo = s.base_color.truncate();
        let alpha = (s.roughness * s.roughness).max(1e-3);
        let shininess = (2.0 / (alpha * alpha) - 2.0).clamp(1.0, 4096.0);
        Brdf {
            n: s.shading_normal,
            geometric_normal: s.geometric_normal,
            f0,
            diffuse: albedo * ((1.0 - s.metallic) * diffuse_weight / std::f32::consts::PI),
            shininess,
            norm: (shininess + 8.0) / (8.0 * std::f32::consts::PI),
        }
    }

    /// Light from unit direction `l` reflected towards `view` (unit,
    /// pointing away from the surface), times the cosine at the surface.
    #[inline]
    pub fn cos_weighted(&self, l: Vec3, view: Vec3) -> Vec3 {
        let n = self.n;
        let ndl = n.dot(l);
        if ndl <= 0.0 || self.geometric_normal.dot(l) <= 0.0 {
            return Vec3::ZERO;
        }
        let h = (l + view).normalize_or_zero();
        let ndh = n.dot(h).max(0.0);
        // 0^shininess is 0 (shininess >= 1): no highlight, no powf.
        if ndh == 0.0 {
            return self.diffuse * ndl;
        }
        let spec = schlick(self.f0, h.dot(view)) * (self.norm * ndh.powf(self.shininess));
        (self.diffuse + spec) * ndl
    }
}

/// Mirror reflection about the shading normal, kept above the geometric surface.
pub fn reflect(d: Vec3, s: &Surface) -> Vec3 {
    let r = d - 2.0 * d.dot(s.shading_normal) * s.shading_normal;
    if r.dot(s.geometric_normal) > 0.0 {
        r.normalize()
    } else {
        (d - 2.0 * d.dot(s.geometric_normal) * s.geometric_normal).normalize()
    }
}

/// Refraction of unit `d` through a surface with normal `n` facing `d`'s
/// origin side and relative index `eta` = n_incident / n_transmitted;
/// None on total internal reflection.
pub fn refract(d: Vec3, n: Vec3, eta: f32) -> Option<Vec3> {
    let cos_i = -d.dot(n);
    let k = 1.0 - eta * eta * (1.0 - cos_i * cos_i);
    (k >= 0.0).then(|| (eta * d + (eta * cos_i - k.sqrt()) * n).normalize())
}

/// Moves a hit point off its surface along `n`, far enough that a ray
/// leaving it on the side of `n` cannot hit that surface again: an integer
/// ULP offset scaled to the point's magnitude, or a small float offset near
/// the origin (Wächter & Binder 2019, "A Fast and Robust Method for
/// Avoiding Self-Intersection", Ray Tracing Gems ch. 6).
pub fn offset_origin(p: Vec3, n: Vec3) -> Vec3 {
    const ORIGIN: f32 = 1.0 / 32.0;
    const FLOAT_SCALE: f32 = 1.0 / 65536.0;
    const INT_SCALE: f32 = 256.0;
    let mut out = [0.0f32; 3];
    for k in 0..3 {
        let of = (INT_SCALE * n[k]) as i32;
        let bits = p[k].to_bits() as i32;
        let moved = f32::from_bits(bits.wrapping_add(if p[k] < 0.0 { -of } else { of }) as u32);
        out[k] = if p[k].abs() < ORIGIN { p[k] + FLOAT_SCALE * n[k] } else { moved };
    }
    Vec3::from(out)
}

/// The origin of a ray leaving surface `s` on the side of `n` (the geometric
/// normal or its opposite): the hit point pushed along `n` past its rounding
/// error bound, then rounded one ulp further away (pbrt-v4's
/// `OffsetRayOrigin`, Pharr, Jakob, Humphreys, PBR 4th ed., 6.8.6).
///
/// Unlike `offset_origin`, whose fixed 256-ulp / 1/65536 offsets assume
/// scenes of unit scale with compact triangles, the offset follows the
/// actual error, so it neither re-hits the triangle (large or sliver
/// triangles far from the hit point, instances with large translations or
/// scales: tests/stress.rs `spawned_rays_never_hit_their_own_triangle`) nor
/// lifts shadow rays over small nearby occluders (scenes of scale 1e-4:
/// `shadows_have_no_acne_and_do_not_leak`).
#[inline]
pub fn spawn_origin(s: &Surface, n: Vec3) -> Vec3 {
    let d = n.abs().dot(s.position_error);
    let mut o = s.position + n * d;
    for k in 0..3 {
        if n[k] > 0.0 {
            o[k] = o[k].next_up();
        } else if n[k] < 0.0 {
            o[k] = o[k].next_down();
        }
    }
    o
}

/// The origin of a ray leaving `s` on the side of `n` by the chosen method.
#[inline]
pub fn spawn_origin_by(s: &Surface, n: Vec3, method: SpawnOffset) -> Vec3 {
    match method {
        SpawnOffset::ErrorBound => spawn_origin(s, n),
        SpawnOffset::Fixed(eps) => s.position + n * eps,
    }
}

/// The per-axis error bound behind `spawn_origin`, in world space, doubled
/// for second-order terms:
/// - interpolation `b0 p0 + b1 p1 + b2 p2` in f32: gamma(7) sum |b_i p_i|;
/// - a spawned ray meeting this triangle again: the triangle test's t error
///   (`T_ERROR` times the vertex depth) as a distance, sqrt(3) T_ERROR times
///   the farthest vertex;
/// - for instances, `object_to_world` of the point (gamma(3) (|M||p| + |T|)
///   plus |M| times the object error) and the spawned ray's trip back to
///   object space (`to_object`: gamma(4) (|W||p| + |w|) mapped by |M|, plus
///   the residuals of the rounded inverse, |M W - I| |p| + |M w + T|).
fn position_error(inst: &InstanceError, v: [Vec3; 3], b: [f32; 3], object: Vec3, world: Vec3) -> Vec3 {
    let (v, object) = (v.map(|p| p.as_dvec3()), object.as_dvec3());
    let abs_sum: DVec3 = (0..3).map(|i| (v[i] * b[i] as f64).abs()).sum();
    let extent = (0..3).map(|i| (v[i] - object).abs().max_element()).fold(0.0, f64::max);
    let object_error = abs_sum * gamma64(7.0) + DVec3::splat(extent * 1.75 * T_ERROR as f64);
    let Some(i) = inst.terms.as_ref() else {
        return (object_error * 2.0).as_vec3();
    };
    let p = world.as_dvec3().abs();
    let e = (i.ma * object.abs() + i.t_abs) * gamma64(3.0)
        + i.ma * object_error * (1.0 + gamma64(3.0))
        + i.residual * p
        + i.residual_t
        + i.ma * (i.wa * p + i.wt_abs) * gamma64(4.0);
    (e * 2.0).as_vec3()
}

/// The per-instance terms of `position_error`, computed once per world
/// (the same f64 values, so the bound is unchanged bit for bit).
#[derive(Clone, Debug)]
pub struct InstanceError {
    /// None for an identity instance.
    terms: Option<InstanceTerms>,
}

#[derive(Clone, Debug)]
struct InstanceTerms {
    /// |M|, |W| (object to world, world to object).
    ma: DMat3,
    wa: DMat3,
    /// |T|, |w|: the translations.
    t_abs: DVec3,
    wt_abs: DVec3,
    /// |M W - I| and |M w + T|: the residuals of the rounded inverse.
    residual: DMat3,
    residual_t: DVec3,
}

impl InstanceError {
    pub fn new(inst: &AccelInstance) -> InstanceError {
        if inst.identity {
            return InstanceError { terms: None };
        }
        let (m, w) = (inst.object_to_world.matrix3.as_dmat3(), inst.world_to_object.matrix3.as_dmat3());
        let (t, wt) = (
            Vec3::from(inst.object_to_world.translation).as_dvec3(),
            Vec3::from(inst.world_to_object.translation).as_dvec3(),
        );
        let terms = InstanceTerms {
            ma: m.abs(),
            wa: w.abs(),
            t_abs: t.abs(),
            wt_abs: wt.abs(),
            residual: (m * w - DMat3::IDENTITY).abs(),
            residual_t: (m * wt + t).abs(),
        };
        InstanceError { terms: Some(terms) }
    }
}

/// Background seen by rays that leave the scene: a sky gradient.
pub fn sky(dir: Vec3) -> Vec3 {
    let t = 0.5 * (dir.normalize_or_zero().y + 1.0);
    Vec3::new(0.60, 0.62, 0.66).lerp(Vec3::new(0.22, 0.38, 0.70), t)
}

/// Ambient term so that unlit sides read as shapes, not black holes.
pub const AMBIENT: f32 = 0.08;

/// The index of refraction and transmission of a material.
pub fn ior_and_transmission(scene: &Scene, material: u32) -> (f32, f32) {
    scene.materials.get(material as usize).map_or((1.5, 0.0), |m| (m.ior, m.transmission))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_moves_to_the_normal_side_at_any_scale() {
        for scale in [1e-6f32, 1e-2, 1.0, 1e3, 1e7] {
            let p = Vec3::new(scale, -scale, 0.5 * scale);
            let n = Vec3::new(0.0, 1.0, 0.0);
            let q = offset_origin(p, n);
            assert!(q.y > p.y, "scale {scale}");
            assert_eq!(q.x, p.x);
            let down = offset_origin(p, -n);
            assert!(down.y < p.y);
        }
    }

    #[test]
    fn refraction_obeys_snell_and_total_internal_reflection() {
        let n = Vec3::Y;
        let d = Vec3::new(1.0, -1.0, 0.0).normalize();
        let t = refract(d, n, 1.0 / 1.5).unwrap();
        let sin_t = t.x;
        assert!((sin_t - d.x / 1.5).abs() < 1e-6);
        assert!(refract(Vec3::new(0.9, -0.1, 0.0).normalize(), n, 1.5).is_none());
    }

    #[test]
    fn schlick_limits() {
        let f0 = Vec3::splat(0.04);
        assert!((schlick(f0, 1.0) - f0).length() < 1e-6);
        assert!((schlick(f0, 0.0) - Vec3::ONE).length() < 1e-6);
    }
}
