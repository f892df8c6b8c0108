//! Diffuse rays for the benchmark and `raycast --write-rays --kind
//! diffuse`: one cosine-weighted hemisphere ray per primary hit, around the
//! geometric normal on the side the primary ray came from, leaving from the
//! renderer's spawn origin. The random numbers hash the pixel index with a
//! fixed seed, so the set is the same on every run and thread count.
//! (The renderer traces no such rays: this is the divergent, path-tracing
//! kind of ray a tracer must also be fast on.)

use glam::Vec3;
use rayon::prelude::*;

use crate::accel::traverse::trace_closest;
use crate::accel::{Hit, Ray};
use crate::render::shade::{spawn_origin_by, surface};
use crate::render::tiles::{record_rays, RaySet};
use crate::render::{Mode, RayKind, RenderSettings, World};
use crate::scene::Camera;

/// The fixed seed of the hemisphere samples.
pub const SEED: u64 = 0x5eed_d1ff_05e0_0001;

/// The diffuse rays of the primary hits of `camera`, in the primary rays'
/// (tile) order, each with its pixel.
pub fn record(world: &World, camera: &Camera, settings: &RenderSettings) -> RaySet {
    let primary = record_rays(world, camera, settings, RayKind::Primary);
    let mut hits = vec![Hit::MISS; primary.rays.len()];
    const CHUNK: usize = 1024;
    hits.par_chunks_mut(CHUNK).zip(primary.rays.par_chunks(CHUNK)).for_each(|(h, r)| {
        trace_closest(&world.accel, Mode::Single, r, h, None);
    });
    let mut set = RaySet { width: primary.width, height: primary.height, ..Default::default() };
    for ((ray, hit), &pixel) in primary.rays.iter().zip(&hits).zip(&primary.pixels) {
        if !hit.is_hit() {
            continue;
        }
        let s = surface(world, ray, hit);
        // `surface` turns the geometric normal towards the incoming ray.
        let n = s.geometric_normal;
        let (u1, u2) = uniform2(SEED, pixel);
        set.rays.push(Ray::new(
            spawn_origin_by(&s, n, settings.spawn_offset),
            cosine_hemisphere(n, u1, u2),
            0.0,
            f32::INFINITY,
        ));
        set.pixels.push(pixel);
    }
    set
}

/// Two uniform numbers in [0, 1) from `seed` and `index` (SplitMix64,
/// Steele, Lea & Flood 2014, as in `java.util.SplittableRandom`).
pub fn uniform2(seed: u64, index: u32) -> (f32, f32) {
    let mut z = seed.wrapping_add((index as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    // 24 bits each: exactly representable, below 1.
    let f = |bits: u64| (bits & 0xff_ffff) as f32 / (1u32 << 24) as f32;
    (f(z), f(z >> 32))
}

/// A direction with density cos(theta)/pi about the unit normal `n`
/// (Malley's method: a uniform disk point lifted to the hemisphere), in
/// the orthonormal basis of Duff et al. 2017 ("Building an Orthonormal
/// Basis, Revisited", JCGT 6(1)).
pub fn cosine_hemisphere(n: Vec3, u1: f32, u2: f32) -> Vec3 {
    let r = u1.sqrt();
    let phi = std::f32::consts::TAU * u2;
    let (x, y, z) = (r * phi.cos(), r * phi.sin(), (1.0 - u1).max(0.0).sqrt());
    let sign = 1f32.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    let t = Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x);
    let bt = Vec3::new(b, sign + n.y * n.y * a, -n.y);
    (t * x + bt * y + n * z).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_in_the_hemisphere_and_cosine_distributed() {
        for n in [Vec3::Z, Vec3::NEG_Z, Vec3::X, Vec3::new(0.3, -0.8, 0.52).normalize()] {
            let mut mean_cos = 0.0;
            let count = 20_000;
            for i in 0..count {
                let (u1, u2) = uniform2(SEED, i);
                assert!((0.0..1.0).contains(&u1) && (0.0..1.0).contains(&u2));
                let d = cosine_hemisphere(n, u1, u2);
                assert!((d.length() - 1.0).abs() < 1e-5);
                assert!(d.dot(n) >= -1e-6, "{d} below {n}");
                mean_cos += d.dot(n) as f64;
            }
            // E[cos] under cos/pi is 2/3.
            let mean = mean_cos / count as f64;
            assert!((mean - 2.0 / 3.0).abs() < 0.01, "mean cosine {mean} about {n}");
        }
    }

    #[test]
    fn the_seed_fixes_the_samples() {
        assert_eq!(uniform2(SEED, 7), uniform2(SEED, 7));
        assert_ne!(uniform2(SEED, 7), uniform2(SEED, 8));
        assert_ne!(uniform2(SEED, 7), uniform2(SEED + 1, 7));
    }
}
