//! Filtered textures in the renderer: the level of detail that ray cones
//! pick, and a minified checkerboard that no longer aliases.

use std::sync::Arc;

use glam::{Affine3A, Vec2, Vec3, Vec4};
use raypack::accel::traverse::single;
use raypack::accel::{BuildSettings, Ray};
use raypack::render::{render, shade, Cone, DebugView, Frame, RenderSettings, World};
use raypack::scene::material::Image;
use raypack::scene::{Camera, Instance, Material, Mesh, Sampler, Scene, Texture, TextureRef};

/// A square of side `side` in the xz plane (y = 0, facing +y), uv [0, repeat]^2.
fn plane(side: f32, repeat: f32) -> Mesh {
    let h = 0.5 * side;
    Mesh {
        name: "plane".into(),
        positions: vec![Vec3::new(-h, 0.0, -h), Vec3::new(-h, 0.0, h), Vec3::new(h, 0.0, h), Vec3::new(h, 0.0, -h)],
        normals: vec![Vec3::Y; 4],
        uvs: vec![Vec2::ZERO, Vec2::new(0.0, repeat), Vec2::splat(repeat), Vec2::new(repeat, 0.0)],
        colors: vec![],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        triangle_materials: vec![0; 2],
    }
}

/// Black and white squares of `cell` texels on a `size`-texel image.
fn checker(size: u32, cell: u32) -> Texture {
    let mut rgba8 = Vec::new();
    for y in 0..size {
        for x in 0..size {
            let c = if (x / cell + y / cell).is_multiple_of(2) { 255 } else { 0 };
            rgba8.extend_from_slice(&[c, c, c, 255]);
        }
    }
    Texture::new("checker".into(), Arc::new(Image { width: size, height: size, rgba8 }), Sampler::default())
}

fn textured_plane(side: f32, repeat: f32, texture: Texture) -> Scene {
    let mut scene = Scene { name: "plane".into(), lights_from_file: true, ..Default::default() };
    scene.textures.push(texture);
    scene.materials.push(Material {
        base_color: Vec4::ONE,
        base_color_texture: Some(TextureRef { texture: 0, transform: None }),
        metallic: 0.0,
        ..Material::default()
    });
    scene.meshes.push(plane(side, repeat));
    scene.instances.push(Instance { mesh: 0, transform: Affine3A::IDENTITY, name: "plane".into() });
    scene.build_mips();
    scene
}

#[test]
fn a_head_on_cone_picks_the_analytic_level() {
    // A 4x4 plane with uv [0,1]^2 and a 512-texel texture: 128 texels per
    // world unit. From 8 units above with a 90 degree fov at 256 rows one
    // pixel spans 8 * 2/256 = 1/16 world, 8 texels: level 3.
    let w = World::new(textured_plane(4.0, 1.0, checker(512, 4)), &BuildSettings::default());
    let cone = Cone::primary(90f32.to_radians(), 256);
    let ray = Ray::new(Vec3::new(0.1, 8.0, 0.2), -Vec3::Y, 0.0, f32::INFINITY);
    let hit = single::closest(&w.accel, &ray).0;
    assert!(hit.is_hit());
    let surf = shade::surface_in_cone(&w, &ray, &hit, cone);
    let lod = w.scene.textures[0].lod(surf.uv_lod);
    assert!((lod - 3.0).abs() < 0.01, "level {lod}");
    // Twice as far (and a ray direction of another length): one level up.
    let far = Ray::new(Vec3::new(0.1, 16.0, 0.2), -Vec3::Y * 3.0, 0.0, f32::INFINITY);
    let hit = single::closest(&w.accel, &far).0;
    let lod = w.scene.textures[0].lod(shade::surface_in_cone(&w, &far, &hit, cone).uv_lod);
    assert!((lod - 4.0).abs() < 0.01, "level {lod}");
    // KHR_texture_transform scaling uv by 4 in both axes: two levels up.
    let mut scene = textured_plane(4.0, 1.0, checker(512, 4));
    scene.materials[0].base_color_texture.as_mut().unwrap().transform =
        Some(raypack::scene::UvTransform { offset: Vec2::ZERO, rotation: 0.3, scale: Vec2::splat(4.0) });
    let tref = scene.materials[0].base_color_texture.unwrap();
    assert!((scene.textures[0].lod(surf.uv_lod + tref.lod_bias()) - 5.0).abs() < 0.01);
}

/// Mean squared difference of two frames.
fn mse(a: &Frame, b: &Frame) -> f64 {
    a.pixels.iter().zip(&b.pixels).map(|(p, q)| (*p - *q).length_squared() as f64).sum::<f64>() / a.pixels.len() as f64
}

#[test]
fn a_minified_checkerboard_no_longer_aliases() {
    // A checkerboard floor repeated 200 times over 200 units, seen at a
    // grazing angle: far away, many squares fall into each pixel.
    let scene = textured_plane(200.0, 200.0, checker(64, 8));
    let mut unfiltered = scene.clone();
    unfiltered.textures[0].mips = Default::default();
    let (mipped, plain) = (World::new(scene, &Default::default()), World::new(unfiltered, &Default::default()));
    let cam = Camera::look_at("c", Vec3::new(0.0, 1.5, 0.0), Vec3::new(0.0, 0.0, -30.0), Vec3::Y, 50f32.to_radians());
    let settings = RenderSettings { width: 64, height: 40, debug_view: DebugView::Albedo, ..Default::default() };
    let one = |w: &World| {
        let mut f = Frame::new(64, 40);
        render(w, &cam, &settings, &mut f);
        f
    };
    // The reference: the unfiltered texture box-filtered over each pixel
    // by 12x12 jittered samples.
    let n = 12;
    let mut reference = Frame::new(64, 40);
    let mut f = Frame::new(64, 40);
    for j in 0..n * n {
        let jitter = [((j % n) as f32 + 0.5) / n as f32 - 0.5, ((j / n) as f32 + 0.5) / n as f32 - 0.5];
        render(&plain, &cam, &RenderSettings { jitter, ..settings.clone() }, &mut f);
        for (r, p) in reference.pixels.iter_mut().zip(&f.pixels) {
            *r += *p / (n * n) as f32;
        }
    }
    let (with_mips, without) = (mse(&one(&mipped), &reference), mse(&one(&plain), &reference));
    assert!(without > 0.01, "the scene must alias without mip-maps (mse {without})");
    assert!(with_mips < 0.4 * without, "mip-mapped mse {with_mips} vs unfiltered {without}");
}
