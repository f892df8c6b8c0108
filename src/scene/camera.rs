//! Pinhole cameras.

use glam::{Affine3A, Vec3};

use crate::geom::Aabb;

/// A pinhole camera in world space. `forward` and `up` are unit and orthogonal.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub name: String,
    pub position: Vec3,
    pub forward: Vec3,
    pub up: Vec3,
    /// Vertical field of view in radians.
    pub yfov: f32,
}

impl Camera {
    /// A camera at `eye` looking at `target`; `up` is re-orthogonalised.
    pub fn look_at(name: &str, eye: Vec3, target: Vec3, up: Vec3, yfov: f32) -> Camera {
        let forward = (target - eye).try_normalize().unwrap_or(Vec3::NEG_Z);
        let right = forward.cross(up).try_normalize().unwrap_or_else(|| forward.any_orthonormal_vector());
        Camera { name: name.into(), position: eye, forward, up: right.cross(forward), yfov }
    }

    /// A glTF camera: looks down the node's -Z with +Y up.
    pub fn from_node(name: &str, world: &Affine3A, yfov: f32) -> Camera {
        let eye = world.translation.into();
        let forward = world.transform_vector3(Vec3::NEG_Z);
        let up = world.transform_vector3(Vec3::Y);
        Camera::look_at(name, eye, eye + forward, up, yfov)
    }

    /// A camera that frames `bounds`, looking slightly down from the front (+Z).
    pub fn framing(bounds: &Aabb) -> Camera {
        let yfov = 50f32.to_radians();
        if bounds.is_empty() {
            return Camera::look_at("frame scene", Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::Y, yfov);
        }
        let center = bounds.center();
        let radius = (0.5 * bounds.diagonal().length()).max(1e-6);
        let dist = radius / (0.5 * yfov).sin();
        let dir = Vec3::new(0.35, 0.3, 1.0).normalize();
        Camera::look_at("frame scene", center + dir * dist, center, Vec3::Y, yfov)
    }

    pub fn right(&self) -> Vec3 {
        self.forward.cross(self.up)
    }

    /// Unnormalised-then-normalised primary ray direction through the point
    /// (sx, sy) of the image plane, both in [-1, 1] with +sy up.
    #[inline]
    pub fn ray_direction(&self, sx: f32, sy: f32, aspect: f32) -> Vec3 {
        self.ray_basis(aspect).direction(sx, sy)
    }

    /// What every primary ray of a frame shares (the tangent and the basis),
    /// computed once per frame instead of once per pixel.
    pub fn ray_basis(&self, aspect: f32) -> RayBasis {
        let h = (0.5 * self.yfov).tan();
        RayBasis { forward: self.forward, right: self.right(), up: self.up, h, aspect }
    }
}

/// A camera's image-plane basis for one frame (see [`Camera::ray_basis`]).
#[derive(Clone, Copy, Debug)]
pub struct RayBasis {
    forward: Vec3,
    right: Vec3,
    up: Vec3,
    h: f32,
    aspect: f32,
}

impl RayBasis {
    /// The same direction as `Camera::ray_direction`, bit for bit.
    #[inline]
    pub fn direction(&self, sx: f32, sy: f32) -> Vec3 {
        (self.forward + self.right * (sx * self.h * self.aspect) + self.up * (sy * self.h)).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_is_orthonormal() {
        let c = Camera::look_at("c", Vec3::new(1.0, 2.0, 3.0), Vec3::ZERO, Vec3::Y, 1.0);
        assert!((c.forward.length() - 1.0).abs() < 1e-6);
        assert!((c.up.length() - 1.0).abs() < 1e-6);
        assert!(c.forward.dot(c.up).abs() < 1e-6);
        let centre = c.ray_direction(0.0, 0.0, 1.5);
        assert!((centre - c.forward).length() < 1e-6);
    }

    #[test]
    fn framing_sees_the_whole_box() {
        let b = Aabb { min: Vec3::splat(-1.0), max: Vec3::splat(1.0) };
        let c = Camera::framing(&b);
        let to_center = (b.center() - c.position).normalize();
        assert!(to_center.dot(c.forward) > 0.999);
        assert!((c.position - b.center()).length() > b.diagonal().length() / 2.0);
    }

    #[test]
    fn gltf_camera_looks_down_negative_z() {
        let c = Camera::from_node("n", &Affine3A::from_translation(Vec3::X), 0.8);
        assert_eq!(c.position, Vec3::X);
        assert!((c.forward - Vec3::NEG_Z).length() < 1e-6);
    }
}
