//! The refit benchmark's deformation: a procedural twist, which moves
//! vertices far from where the BVH grouped them (the worst case of a
//! refit), by a known amount.

use glam::{Quat, Vec3};

use crate::geom::Aabb;

/// `positions` twisted about the vertical (y) axis through the centre of
/// `bounds`: a vertex at the top turns by `turns` full turns, one at the
/// bottom not at all, linearly in between.
pub fn twist(positions: &[Vec3], bounds: &Aabb, turns: f32) -> Vec<Vec3> {
    let (c, h) = (bounds.center(), bounds.diagonal().y.max(f32::MIN_POSITIVE));
    positions
        .iter()
        .map(|&p| {
            let angle = turns * std::f32::consts::TAU * (p.y - bounds.min.y) / h;
            c + Quat::from_rotation_y(angle) * (p - c)
        })
        .collect()
}
