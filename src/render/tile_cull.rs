//! Culling a tile's camera rays against the scene's bounds before they are
//! traced: a tile that shows only sky costs its ray generation and sky
//! shading, not a traversal set-up per packet.
//!
//! All primary rays of a tile leave the eye, and their (unnormalised)
//! directions are affine in the pixel position, so every one of them lies
//! in the pyramid spanned by the rays through the tile's four corner pixels.
//! If the scene's box lies entirely outside one of the pyramid's four side
//! planes, no ray of the tile can hit anything (the plane test of frustum
//! culling; Assarsson & Möller, "Optimized View Frustum Culling Algorithms
//! for Bounding Boxes", JGT 2000).

use glam::Vec3;

use crate::geom::Aabb;

/// Angular margin (radians, as a sine) by which a box must lie outside a
/// side plane: far above the rounding of the rays' directions (~1e-7), so a
/// culled tile's rays provably miss the box as traced.
const MARGIN: f32 = 1e-4;

/// The side planes of the pyramid from `eye` through `corners` (the corner
/// pixels' ray directions, in order around the tile), as inward normals.
pub struct TilePyramid {
    eye: Vec3,
    normals: [Vec3; 4],
}

impl TilePyramid {
    pub fn new(eye: Vec3, corners: [Vec3; 4]) -> TilePyramid {
        let centre = corners.iter().sum::<Vec3>();
        let normals = std::array::from_fn(|i| {
            let n = corners[i].cross(corners[(i + 1) % 4]).normalize_or_zero();
            if n.dot(centre) < 0.0 {
                -n
            } else {
                n
            }
        });
        TilePyramid { eye, normals }
    }

    /// No ray inside the pyramid can meet `b`: all eight corners of `b`
    /// lie beyond one side plane (by `MARGIN` of their distance from the eye).
    /// False for a degenerate pyramid (a one-pixel tile) or box.
    pub fn misses(&self, b: &Aabb) -> bool {
        if b.is_empty() {
            return true;
        }
        self.normals.iter().any(|&n| {
            n != Vec3::ZERO
                && (0..8).all(|k| {
                    let p = Vec3::new(
                        if k & 1 == 0 { b.min.x } else { b.max.x },
                        if k & 2 == 0 { b.min.y } else { b.max.y },
                        if k & 4 == 0 { b.min.z } else { b.max.z },
                    ) - self.eye;
                    n.dot(p) < -MARGIN * p.length()
                })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box_at(c: Vec3) -> Aabb {
        Aabb { min: c - Vec3::splat(0.5), max: c + Vec3::splat(0.5) }
    }

    /// A pyramid looking down -z through the square [-s, s]^2 at distance 1.
    fn pyramid(s: f32) -> TilePyramid {
        TilePyramid::new(
            Vec3::ZERO,
            [Vec3::new(-s, -s, -1.0), Vec3::new(s, -s, -1.0), Vec3::new(s, s, -1.0), Vec3::new(-s, s, -1.0)],
        )
    }

    #[test]
    fn boxes_in_front_or_around_the_eye_are_kept() {
        let p = pyramid(0.1);
        assert!(!p.misses(&unit_box_at(Vec3::new(0.0, 0.0, -10.0))));
        // Straddling a side plane.
        assert!(!p.misses(&unit_box_at(Vec3::new(1.4, 0.0, -10.0))));
        // The eye inside the box.
        assert!(!p.misses(&unit_box_at(Vec3::new(0.2, 0.1, 0.0))));
    }

    #[test]
    fn boxes_beside_or_behind_the_pyramid_are_culled() {
        let p = pyramid(0.1);
        assert!(p.misses(&unit_box_at(Vec3::new(3.0, 0.0, -10.0))));
        assert!(p.misses(&unit_box_at(Vec3::new(0.0, -3.0, -10.0))));
        assert!(p.misses(&unit_box_at(Vec3::new(0.0, 0.0, 10.0))));
        assert!(p.misses(&Aabb::EMPTY));
    }

    /// Against brute force: a box that any ray of a 5x5 grid inside the
    /// pyramid hits (slab test) is never culled.
    #[test]
    fn never_culls_a_box_a_ray_inside_hits() {
        let p = pyramid(0.05);
        let mut culled = 0;
        for i in 0..2000u32 {
            let h = |k: u32| (i.wrapping_mul(2654435761).rotate_left(k * 7) % 10007) as f32 / 10007.0 - 0.5;
            let c = Vec3::new(h(1) * 6.0, h(2) * 6.0, h(3) * 30.0 - 10.0);
            let b = Aabb { min: c - Vec3::splat(0.3 + h(4).abs()), max: c + Vec3::splat(0.3 + h(5).abs()) };
            let hit = (0..25).any(|g| {
                let d = Vec3::new(0.1 * ((g % 5) as f32 / 4.0 - 0.5), 0.1 * ((g / 5) as f32 / 4.0 - 0.5), -1.0);
                let (t0, t1) = ((b.min - Vec3::ZERO) / d, (b.max - Vec3::ZERO) / d);
                let (near, far) = (t0.min(t1).max_element(), t0.max(t1).min_element());
                near <= far && far >= 0.0
            });
            let misses = p.misses(&b);
            assert!(!(hit && misses), "box {b:?} is hit but culled");
            culled += misses as u32;
        }
        assert!(culled > 500, "the test exercises culling ({culled} of 2000)");
    }
}
