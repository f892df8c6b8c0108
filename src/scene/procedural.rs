//! The embedded scenes, generated in code and named on the command line
//! like files ([`EMBEDDED`]):
//! - `default`: a checkered floor, a mirror, a glass sphere, and instanced
//!   torus knots and spheres (shared meshes, so the TLAS has work), lit by
//!   a point light with hard shadows;
//! - `swarm`: the stress scene of moving instances: thousands of spheres
//!   and knots orbiting over a floor, their motion a function of time
//!   ([`Motion::Procedural`]), so the TLAS is rebuilt every frame at scale.

use std::f32::consts::{PI, TAU};
use std::sync::Arc;

use glam::{Affine3A, Quat, Vec2, Vec3};

use super::animation::Motion;
use super::material::{Image, Sampler, Texture, TextureRef};
use super::{Camera, Instance, Light, LightKind, Material, Mesh, Scene};

/// Makes an embedded scene.
pub type MakeScene = fn() -> Scene;

/// The embedded scenes by the name a command line gives them.
pub const EMBEDDED: [(&str, MakeScene); 2] = [("default", default_scene), ("swarm", swarm_scene)];

/// The embedded scene called `name`.
pub fn embedded(name: &str) -> Option<Scene> {
    EMBEDDED.iter().find(|(n, _)| *n == name).map(|(_, make)| make())
}

/// Builds the default scene (about 65k unique, 280k instanced triangles).
pub fn default_scene() -> Scene {
    let mut scene = Scene { name: "default scene".into(), lights_from_file: true, ..Default::default() };
    scene.textures.push(checker_texture(256, 8));
    let floor_mat = push(
        &mut scene.materials,
        Material {
            base_color_texture: Some(TextureRef { texture: 0, transform: None }),
            ..plain("checker floor", Vec3::splat(0.9), 0.0, 0.8)
        },
    );
    let mirror_mat = push(&mut scene.materials, plain("mirror", Vec3::new(0.95, 0.95, 0.97), 1.0, 0.0));
    let frame_mat = push(&mut scene.materials, plain("mirror frame", Vec3::new(0.25, 0.12, 0.06), 0.0, 0.6));
    let knot_mat = push(&mut scene.materials, plain("gold", Vec3::new(1.0, 0.76, 0.33), 1.0, 0.2));
    let sphere_mat = push(&mut scene.materials, plain("red plastic", Vec3::new(0.8, 0.1, 0.08), 0.0, 0.4));
    let glass_mat = push(
        &mut scene.materials,
        Material { transmission: 1.0, ior: 1.5, double_sided: true, ..plain("glass", Vec3::ONE, 0.0, 0.0) },
    );

    let floor = push(&mut scene.meshes, grid("floor", 24.0, 8, floor_mat, 6.0));
    let mirror = push(&mut scene.meshes, mirror_mesh(mirror_mat, frame_mat));
    let knot = push(&mut scene.meshes, torus_knot("torus knot", 512, 64, knot_mat));
    let sphere = push(&mut scene.meshes, uv_sphere("sphere", 1.0, 128, 64, sphere_mat));
    let glass = push(&mut scene.meshes, uv_sphere("glass sphere", 1.0, 96, 48, glass_mat));

    let mut place = |mesh: u32, name: &str, t: Affine3A| {
        scene.instances.push(Instance { mesh, transform: t, name: name.into() });
    };
    place(floor, "floor", Affine3A::IDENTITY);
    place(
        mirror,
        "mirror",
        Affine3A::from_rotation_translation(Quat::from_rotation_y(0.35), Vec3::new(-1.5, 0.0, -5.5)),
    );
    for (i, x) in [-3.2f32, 0.0, 3.2].into_iter().enumerate() {
        let rot = Quat::from_rotation_y(i as f32 * 0.9) * Quat::from_rotation_x(0.3 * i as f32);
        place(
            knot,
            &format!("knot {i}"),
            Affine3A::from_scale_rotation_translation(Vec3::splat(0.9), rot, Vec3::new(x, 1.6, -1.0)),
        );
    }
    for i in 0..8 {
        let a = i as f32 / 8.0 * TAU;
        let p = Vec3::new(5.0 * a.cos(), 0.45, 5.0 * a.sin() + 0.5);
        place(
            sphere,
            &format!("sphere {i}"),
            Affine3A::from_scale_rotation_translation(Vec3::splat(0.45), Quat::IDENTITY, p),
        );
    }
    place(
        glass,
        "glass sphere",
        Affine3A::from_scale_rotation_translation(Vec3::splat(0.8), Quat::IDENTITY, Vec3::new(1.4, 0.8, 2.2)),
    );

    scene.lights.extend(key_and_fill_lights(90.0, Vec3::new(3.0, 7.0, 4.0)));
    scene.cameras.push(Camera::look_at(
        "overview",
        Vec3::new(0.0, 4.2, 10.5),
        Vec3::new(0.0, 1.0, -1.0),
        Vec3::Y,
        50f32.to_radians(),
    ));
    scene.cameras.push(Camera::look_at(
        "mirror view",
        Vec3::new(4.0, 2.0, 3.0),
        Vec3::new(-1.5, 1.5, -5.5),
        Vec3::Y,
        55f32.to_radians(),
    ));
    scene.build_mips();
    scene
}

/// Moving instances in the swarm scene (besides its floor).
pub const SWARM_MOVERS: usize = 4000;
/// The swarm's motion repeats after this many seconds.
pub const SWARM_PERIOD: f32 = 20.0;

/// The stress scene: [`SWARM_MOVERS`] spheres and torus knots (three
/// shared meshes) orbiting on tilted rings over a floor, each spinning; the
/// floor (instance 0) stays. About 8k unique, 7M instanced triangles.
pub fn swarm_scene() -> Scene {
    let mut scene = Scene { name: "swarm".into(), lights_from_file: true, ..Default::default() };
    scene.textures.push(checker_texture(256, 8));
    let floor_mat = push(
        &mut scene.materials,
        Material {
            base_color_texture: Some(TextureRef { texture: 0, transform: None }),
            ..plain("checker floor", Vec3::splat(0.9), 0.0, 0.8)
        },
    );
    let gold = push(&mut scene.materials, plain("gold", Vec3::new(1.0, 0.76, 0.33), 1.0, 0.2));
    let red = push(&mut scene.materials, plain("red plastic", Vec3::new(0.8, 0.1, 0.08), 0.0, 0.4));
    let blue = push(&mut scene.materials, plain("blue plastic", Vec3::new(0.1, 0.2, 0.8), 0.0, 0.5));
    let floor = push(&mut scene.meshes, grid("floor", 40.0, 8, floor_mat, 10.0));
    let meshes = [
        push(&mut scene.meshes, torus_knot("torus knot", 128, 16, gold)),
        push(&mut scene.meshes, uv_sphere("red sphere", 1.0, 32, 16, red)),
        push(&mut scene.meshes, uv_sphere("blue sphere", 1.0, 24, 12, blue)),
    ];
    scene.instances.push(Instance { mesh: floor, transform: Affine3A::IDENTITY, name: "floor".into() });
    for i in 1..=SWARM_MOVERS {
        let mesh = meshes[i % meshes.len()];
        scene.instances.push(Instance { mesh, transform: swarm_motion(i, 0.0), name: format!("mover {i}") });
    }
    scene.motion = Some(Motion::Procedural { name: "orbits".into(), duration: SWARM_PERIOD, transform: swarm_motion });
    scene.lights.extend(key_and_fill_lights(400.0, Vec3::new(4.0, 16.0, 6.0)));
    scene.cameras.push(Camera::look_at(
        "overview",
        Vec3::new(0.0, 9.0, 24.0),
        Vec3::new(0.0, 3.0, 0.0),
        Vec3::Y,
        50f32.to_radians(),
    ));
    scene.build_mips();
    scene
}

/// Instance `i` of the swarm at time `t`: the floor (0) stays; every other
/// instance orbits the y axis on a ring of its own (radius, height, tilt
/// and phase hashed from `i`) a whole number of turns per period, spinning
/// as it goes, so the motion repeats every [`SWARM_PERIOD`].
fn swarm_motion(i: usize, t: f32) -> Affine3A {
    if i == 0 {
        return Affine3A::IDENTITY;
    }
    // splitmix64 of (i, k): uniform in [0, 1).
    let h = |k: u64| {
        let mut z = (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15).wrapping_add(k.wrapping_mul(0xbf58_476d_1ce4_e5b9));
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    };
    let radius = 2.0 + 13.0 * h(0);
    // Tilts up to 0.15 rad dip a ring by 0.15 of its radius: kept above the floor.
    let tilt = (h(2) - 0.5) * 0.3;
    let height = 0.6 + 0.16 * radius + 6.0 * h(1);
    let turns = (1 + (h(4) * 3.0) as i32) as f32 * if h(5) < 0.5 { 1.0 } else { -1.0 };
    let angle = TAU * (h(3) + turns * t / SWARM_PERIOD);
    let ring = Quat::from_rotation_x(tilt) * Vec3::new(radius * angle.cos(), 0.0, radius * angle.sin());
    let spin = Quat::from_rotation_y(TAU * 2.0 * t / SWARM_PERIOD) * Quat::from_rotation_x(TAU * h(6));
    // Knots (every third instance, see `swarm_scene`) are smaller meshes: twice the size.
    let scale = (0.15 + 0.25 * h(7)) * if i.is_multiple_of(3) { 2.0 } else { 1.0 };
    Affine3A::from_scale_rotation_translation(Vec3::splat(scale), spin, ring + Vec3::Y * height)
}

/// An untextured opaque material.
fn plain(name: &str, rgb: Vec3, metallic: f32, roughness: f32) -> Material {
    Material { name: name.into(), base_color: rgb.extend(1.0), metallic, roughness, ..Material::default() }
}

/// The embedded scenes' lights: a warm point light of `power` at
/// `position` and a dim bluish directional fill from above.
fn key_and_fill_lights(power: f32, position: Vec3) -> [Light; 2] {
    [
        Light {
            name: "key light".into(),
            kind: LightKind::Point,
            intensity: Vec3::new(1.0, 0.95, 0.85) * power,
            position,
            direction: Vec3::NEG_Y,
            range: None,
        },
        Light {
            name: "fill light".into(),
            kind: LightKind::Directional,
            intensity: Vec3::new(0.35, 0.4, 0.5),
            position: Vec3::ZERO,
            direction: Vec3::new(-0.4, -1.0, -0.2).normalize(),
            range: None,
        },
    ]
}

fn push<T>(v: &mut Vec<T>, x: T) -> u32 {
    v.push(x);
    (v.len() - 1) as u32
}

/// A grayscale checkerboard with `squares` squares per side.
fn checker_texture(size: u32, squares: u32) -> Texture {
    let mut rgba8 = Vec::with_capacity((size * size * 4) as usize);
    for y in 0..size {
        for x in 0..size {
            let odd = ((x * squares / size) + (y * squares / size)) % 2 == 1;
            let c = if odd { 60 } else { 230 };
            rgba8.extend_from_slice(&[c, c, c, 255]);
        }
    }
    Texture::new("checker".into(), Arc::new(Image { width: size, height: size, rgba8 }), Sampler::default())
}

/// A square grid in the xz plane centred at the origin, facing +y.
pub(crate) fn grid(name: &str, size: f32, cells: u32, material: u32, uv_repeat: f32) -> Mesh {
    let mut m = Mesh { name: name.into(), ..Default::default() };
    let n = cells + 1;
    for j in 0..n {
        for i in 0..n {
            let (u, v) = (i as f32 / cells as f32, j as f32 / cells as f32);
            m.positions.push(Vec3::new((u - 0.5) * size, 0.0, (v - 0.5) * size));
            m.normals.push(Vec3::Y);
            m.uvs.push(Vec2::new(u, v) * uv_repeat);
        }
    }
    for j in 0..cells {
        for i in 0..cells {
            let a = j * n + i;
            m.triangles.push([a, a + n, a + 1]);
            m.triangles.push([a + 1, a + n, a + n + 1]);
        }
    }
    m.triangle_materials = vec![material; m.triangles.len()];
    m
}

/// A 3 x 2.4 mirror standing on the floor (facing +z), in a wooden frame.
fn mirror_mesh(mirror: u32, frame: u32) -> Mesh {
    let mut m = Mesh { name: "mirror".into(), ..Default::default() };
    let quad = |m: &mut Mesh, lo: Vec3, hi: Vec3, z: f32, mat: u32| {
        let b = m.positions.len() as u32;
        for p in
            [Vec3::new(lo.x, lo.y, z), Vec3::new(hi.x, lo.y, z), Vec3::new(hi.x, hi.y, z), Vec3::new(lo.x, hi.y, z)]
        {
            m.positions.push(p);
            m.normals.push(Vec3::Z);
        }
        m.triangles.push([b, b + 1, b + 2]);
        m.triangles.push([b, b + 2, b + 3]);
        m.triangle_materials.extend([mat, mat]);
    };
    quad(&mut m, Vec3::new(-1.5, 0.3, 0.0), Vec3::new(1.5, 2.7, 0.0), 0.0, mirror);
    // The frame sits slightly in front so its inner edge overlaps the glass.
    let t = 0.12;
    for (lo, hi) in [
        (Vec3::new(-1.5 - t, 0.3 - t, 0.0), Vec3::new(1.5 + t, 0.3, 0.0)),
        (Vec3::new(-1.5 - t, 2.7, 0.0), Vec3::new(1.5 + t, 2.7 + t, 0.0)),
        (Vec3::new(-1.5 - t, 0.3, 0.0), Vec3::new(-1.5, 2.7, 0.0)),
        (Vec3::new(1.5, 0.3, 0.0), Vec3::new(1.5 + t, 2.7, 0.0)),
    ] {
        quad(&mut m, lo, hi, 0.002, frame);
    }
    quad(&mut m, Vec3::new(-0.1, 0.0, 0.0), Vec3::new(0.1, 0.3 - t, 0.0), -0.01, frame);
    m
}

/// A UV sphere of `radius` with smooth normals.
pub(crate) fn uv_sphere(name: &str, radius: f32, segments: u32, rings: u32, material: u32) -> Mesh {
    let mut m = Mesh { name: name.into(), ..Default::default() };
    for j in 0..=rings {
        let theta = j as f32 / rings as f32 * PI;
        for i in 0..=segments {
            let phi = i as f32 / segments as f32 * TAU;
            let n = Vec3::new(theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin());
            m.positions.push(n * radius);
            m.normals.push(n);
            m.uvs.push(Vec2::new(i as f32 / segments as f32, j as f32 / rings as f32));
        }
    }
    let row = segments + 1;
    for j in 0..rings {
        for i in 0..segments {
            let a = j * row + i;
            if j != 0 {
                m.triangles.push([a, a + 1, a + row]);
            }
            if j != rings - 1 {
                m.triangles.push([a + 1, a + row + 1, a + row]);
            }
        }
    }
    m.triangle_materials = vec![material; m.triangles.len()];
    m
}

/// A (2,3) torus knot tube with smooth normals.
pub(crate) fn torus_knot(name: &str, segments: u32, sides: u32, material: u32) -> Mesh {
    let (p, q) = (2.0f32, 3.0f32);
    let curve = |t: f32| {
        let r = 0.6 + 0.25 * (q * t).cos();
        Vec3::new(r * (p * t).cos(), 0.25 * (q * t).sin() + 0.0, r * (p * t).sin())
    };
    let tube = 0.12;
    let mut m = Mesh { name: name.into(), ..Default::default() };
    for i in 0..segments {
        let t = i as f32 / segments as f32 * TAU;
        let c = curve(t);
        let tangent = (curve(t + 1e-3) - curve(t - 1e-3)).normalize();
        let side = tangent.cross(Vec3::Y).normalize();
        let up = side.cross(tangent);
        for k in 0..sides {
            let a = k as f32 / sides as f32 * TAU;
            let n = side * a.cos() + up * a.sin();
            m.positions.push(c + n * tube);
            m.normals.push(n);
        }
    }
    for i in 0..segments {
        let i1 = (i + 1) % segments;
        for k in 0..sides {
            let k1 = (k + 1) % sides;
            let (a, b, c, d) = (i * sides + k, i1 * sides + k, i1 * sides + k1, i * sides + k1);
            m.triangles.push([a, b, c]);
            m.triangles.push([a, c, d]);
        }
    }
    m.triangle_materials = vec![material; m.triangles.len()];
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::is_degenerate;

    #[test]
    fn the_swarm_moves_periodically_and_keeps_its_floor() {
        let mut s = swarm_scene();
        assert_eq!(s.instances.len(), SWARM_MOVERS + 1);
        assert!(s.meshes.len() <= 4, "a few shared meshes");
        assert_eq!(s.animations(), vec![("orbits".to_string(), SWARM_PERIOD)]);
        let at0: Vec<Affine3A> = s.instances.iter().map(|i| i.transform).collect();
        s.set_time(0, 1.5);
        let moved = s.instances.iter().zip(&at0).filter(|(a, b)| a.transform != **b).count();
        assert_eq!(moved, SWARM_MOVERS, "everything but the floor moves");
        assert_eq!(s.instances[0].transform, Affine3A::IDENTITY);
        s.set_time(0, SWARM_PERIOD);
        for (a, b) in s.instances.iter().zip(&at0) {
            let d = (a.transform.translation - b.translation).abs().max_element();
            assert!(d < 1e-3, "{}: off by {d} after a period", a.name);
        }
        let movers = s.instances[1..].iter().map(|i| s.meshes[i.mesh as usize].bounds().transformed(&i.transform));
        let b = movers.fold(crate::geom::Aabb::EMPTY, |a, b| a.union(&b));
        assert!(b.min.y > 0.0 && b.max.y < 13.0 && b.max.x < 16.0, "over the floor, within reach: {b:?}");
        assert!(embedded("swarm").is_some() && embedded("default").is_some() && embedded("nope").is_none());
    }

    #[test]
    fn default_scene_is_rich_enough() {
        let s = default_scene();
        assert!(s.instanced_triangle_count() > 100_000, "{}", s.instanced_triangle_count());
        assert!(s.instances.len() > s.meshes.len(), "meshes are shared by instances");
        assert!(s.lights.iter().any(|l| l.kind == LightKind::Point));
        assert!(s.materials.iter().any(|m| m.metallic == 1.0 && m.roughness == 0.0), "has a mirror");
        assert!(!s.cameras.is_empty());
        for m in &s.meshes {
            assert_eq!(m.triangles.len(), m.triangle_materials.len());
            assert_eq!(m.positions.len(), m.normals.len());
            let degenerate = (0..m.triangles.len()).filter(|&i| {
                let [a, b, c] = m.triangle(i);
                is_degenerate(a, b, c)
            });
            assert_eq!(degenerate.count(), 0, "mesh {}", m.name);
        }
    }
}
