//! Geometry and floating-point vocabulary below both the scene and the
//! acceleration structure: boxes, the triangle-validity rule, and the
//! rounding-error bounds every robustness argument in the crate cites.

pub mod aabb;
pub mod numerics;

pub use aabb::{Aabb, Aabb3A};

use glam::Vec3;

/// A triangle that no ray may hit: a non-finite vertex or an exactly zero
/// cross product (collinear or coincident vertices). Such triangles are
/// left out of every BVH and of the brute-force oracles alike.
pub fn is_degenerate(v0: Vec3, v1: Vec3, v2: Vec3) -> bool {
    let n = (v1 - v0).cross(v2 - v0);
    !(v0.is_finite() && v1.is_finite() && v2.is_finite() && n.is_finite()) || n == Vec3::ZERO
}
