//! Ray cones for the texture level of detail (Akenine-Möller et al.,
//! "Texture Level of Detail Strategies for Real-Time Ray Tracing", Ray
//! Tracing Gems, ch. 20, 2019): each ray carries a cone's width at its
//! origin and its spread angle; at a hit the cone's width, projected onto
//! the triangle and scaled by the triangle's texel density, gives the level.

/// A ray's cone: width (world units) at the ray origin and spread angle (radians).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Cone {
    pub width: f32,
    pub spread: f32,
}

impl Cone {
    /// No footprint: textures are read at their base level.
    pub const NONE: Cone = Cone { width: 0.0, spread: 0.0 };

    /// A camera ray's cone: zero width at the eye, spreading by the angle
    /// one pixel subtends at the image centre (RTG eq. 20.30).
    pub fn primary(yfov: f32, height: u32) -> Cone {
        Cone { width: 0.0, spread: (2.0 * (0.5 * yfov).tan() / height.max(1) as f32).atan() }
    }

    /// The cone's width after `distance` along the ray.
    #[inline]
    pub fn width_at(self, distance: f32) -> f32 {
        self.width + self.spread * distance
    }

    /// The cone a reflection or refraction ray leaving a hit at `distance`
    /// continues with: the width there, the same spread. The surface
    /// curvature term of RTG 20.3.4 is left out, which is exact for the
    /// planar mirrors that dominate Whitted scenes and too sharp on curved ones.
    #[inline]
    pub fn continued(self, distance: f32) -> Cone {
        Cone { width: self.width_at(distance), spread: self.spread }
    }
}

/// log2 of a footprint's side in uv units on a triangle: a cone of `width`
/// meeting it at `cos` (between the ray and the normal), on a triangle of
/// `uv_area` in uv space and `world_area` in world space (both doubled or
/// not, alike): 0.5 log2(uv_area / world_area) + log2(width / |cos|) (RTG
/// eq. 20.34 without the texture size, which `Texture::lod` adds). -inf for
/// no footprint, NaN for a degenerate triangle (both read the base level).
#[inline]
pub fn uv_lod(width: f32, cos: f32, uv_area: f32, world_area: f32) -> f32 {
    0.5 * ((uv_area * width * width) / (world_area * cos * cos)).log2()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cone_at_known_distance_picks_the_analytic_level() {
        // 90 degree vertical fov at 512 rows: one pixel spans 2/512 at distance 1.
        let cone = Cone::primary(90f32.to_radians(), 512);
        assert!((cone.spread - (2.0f32 / 512.0).atan()).abs() < 1e-9);
        // A 2x2 world quad mapped to uv [0,1]^2 seen head-on at distance 8:
        // footprint 8 * 2/512 world = 1/64 uv; a 1024-texel texture has 16
        // texels under it, level 4. Tilted by 60 degrees it stretches 2x: level 5.
        let w = cone.width_at(8.0);
        let texels = 0.5 * (1024f32 * 1024.0).log2();
        assert!((uv_lod(w, 1.0, 1.0, 4.0) + texels - 4.0).abs() < 1e-3);
        assert!((uv_lod(w, 0.5, 1.0, 4.0) + texels - 5.0).abs() < 1e-3);
        // A reflection continues from the hit's width with the same spread.
        let r = cone.continued(8.0);
        assert!((r.width_at(8.0) - cone.width_at(16.0)).abs() < 1e-9);
        assert_eq!(uv_lod(Cone::NONE.width_at(5.0), 1.0, 1.0, 1.0), f32::NEG_INFINITY);
        assert!(uv_lod(1.0, 1.0, 0.0, 0.0).is_nan());
    }
}
