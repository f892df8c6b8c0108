//! Axis-aligned bounding boxes.

use glam::{Affine3A, Vec3, Vec3A};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    /// The identity for `union`: contains nothing.
    pub const EMPTY: Aabb = Aabb { min: Vec3::splat(f32::INFINITY), max: Vec3::splat(f32::NEG_INFINITY) };

    pub fn from_points(points: &[Vec3]) -> Aabb {
        let mut b = Aabb::EMPTY;
        for &p in points {
            b.grow(p);
        }
        b
    }

    #[inline]
    pub fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    #[inline]
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb { min: self.min.min(o.min), max: self.max.max(o.max) }
    }

    #[inline]
    pub fn is_empty(&self) -> bool {
        !(self.min.x <= self.max.x && self.min.y <= self.max.y && self.min.z <= self.max.z)
    }

    #[inline]
    pub fn diagonal(&self) -> Vec3 {
        self.max - self.min
    }

    #[inline]
    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }

    /// Half the surface area (the SAH only needs ratios); 0 for an empty box.
    #[inline]
    pub fn half_area(&self) -> f32 {
        if self.is_empty() {
            return 0.0;
        }
        let d = self.diagonal();
        d.x * d.y + d.y * d.z + d.z * d.x
    }

    pub fn contains(&self, o: &Aabb) -> bool {
        o.is_empty() || (self.min.cmple(o.min).all() && self.max.cmpge(o.max).all())
    }

    /// Bounds of the eight transformed corners.
    pub fn transformed(&self, m: &Affine3A) -> Aabb {
        if self.is_empty() {
            return Aabb::EMPTY;
        }
        let mut b = Aabb::EMPTY;
        for i in 0..8 {
            let c = Vec3::new(
                if i & 1 == 0 { self.min.x } else { self.max.x },
                if i & 2 == 0 { self.min.y } else { self.max.y },
                if i & 4 == 0 { self.min.z } else { self.max.z },
            );
            b.grow(m.transform_point3(c));
        }
        b
    }
}

/// An `Aabb` with 4-lane corners (the fourth lane unused), so that a union
/// is one SIMD min and one max: what the binned builder bins with (Embree
/// bins 4-wide boxes too). Lane by lane the same arithmetic as `Aabb`
/// (glam's scalar `Vec3` min and max are defined as the SIMD ones), so
/// converting back gives the same bits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb3A {
    pub min: Vec3A,
    pub max: Vec3A,
}

impl Aabb3A {
    pub const EMPTY: Aabb3A = Aabb3A { min: Vec3A::INFINITY, max: Vec3A::NEG_INFINITY };

    #[inline(always)]
    pub fn union(&self, o: &Aabb3A) -> Aabb3A {
        Aabb3A { min: self.min.min(o.min), max: self.max.max(o.max) }
    }

    #[inline(always)]
    pub fn grow(&mut self, p: Vec3A) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// `Aabb::center`.
    #[inline(always)]
    pub fn center(&self) -> Vec3A {
        0.5 * (self.min + self.max)
    }

    /// `Aabb::half_area`.
    #[inline(always)]
    pub fn half_area(&self) -> f32 {
        if !self.min.cmple(self.max).all() {
            return 0.0;
        }
        let d = self.max - self.min;
        d.x * d.y + d.y * d.z + d.z * d.x
    }
}

impl From<&Aabb> for Aabb3A {
    #[inline(always)]
    fn from(b: &Aabb) -> Aabb3A {
        Aabb3A { min: b.min.into(), max: b.max.into() }
    }
}

impl From<Aabb3A> for Aabb {
    #[inline(always)]
    fn from(b: Aabb3A) -> Aabb {
        Aabb { min: b.min.into(), max: b.max.into() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_is_union_identity() {
        let b = Aabb { min: Vec3::ZERO, max: Vec3::ONE };
        assert_eq!(Aabb::EMPTY.union(&b), b);
        assert!(Aabb::EMPTY.is_empty());
        assert_eq!(Aabb::EMPTY.half_area(), 0.0);
        assert_eq!(b.half_area(), 3.0);
        assert!(b.contains(&Aabb::EMPTY));
    }

    #[test]
    fn aabb3a_is_aabb_bit_for_bit() {
        // Signed zeros, an empty box and a flat one: union, centre and area
        // agree with `Aabb`'s to the bit.
        let boxes = [
            Aabb { min: Vec3::new(-0.0, 1.0, -3.5), max: Vec3::new(0.0, 2.25, 1e-30) },
            Aabb { min: Vec3::new(0.0, -7.0, 1e-30), max: Vec3::new(-0.0, 1e20, 4.0) },
            Aabb { min: Vec3::new(0.1, 0.2, 0.3), max: Vec3::new(0.1, 0.7, 0.3) },
            Aabb::EMPTY,
        ];
        let bits = |b: &Aabb| (b.min.to_array().map(f32::to_bits), b.max.to_array().map(f32::to_bits));
        for a in &boxes {
            assert_eq!(bits(&Aabb::from(Aabb3A::from(a))), bits(a));
            assert_eq!(Aabb3A::from(a).half_area().to_bits(), a.half_area().to_bits());
            assert_eq!(
                Vec3::from(Aabb3A::from(a).center()).to_array().map(f32::to_bits),
                a.center().to_array().map(f32::to_bits)
            );
            for b in &boxes {
                assert_eq!(bits(&Aabb::from(Aabb3A::from(a).union(&Aabb3A::from(b)))), bits(&a.union(b)));
                let mut g = Aabb3A::from(a);
                g.grow(b.min.into());
                let mut h = *a;
                h.grow(b.min);
                assert_eq!(bits(&Aabb::from(g)), bits(&h));
            }
        }
    }

    #[test]
    fn transformed_contains_rotated_corners() {
        let b = Aabb { min: Vec3::ZERO, max: Vec3::ONE };
        let m = Affine3A::from_rotation_z(std::f32::consts::FRAC_PI_4);
        let t = b.transformed(&m);
        assert!((t.min.x + std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
        assert!((t.max.y - std::f32::consts::SQRT_2).abs() < 1e-6);
    }
}
