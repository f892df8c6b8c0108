//! The reference image: the renderer's own tile loop and shading (one
//! code, `render::render_with`) with every ray query answered by the f64
//! [`Reference`] instead of the f32 traversal, at high supersampling.
//!
//! Why this design rather than a renderer generic over the float type: the
//! error an image can show comes from geometry (a wrong or missed hit, a
//! self-intersection, a leaked shadow) and from sampling (aliasing), not
//! from rounding in the shading arithmetic, whose f32 error (~1e-6
//! relative) is far below what 8-bit tonemapped pixels or FLIP resolve
//! (~4e-3). So geometry is exact (f64 on the f32 inputs, the tie rule
//! t, instance, primitive) and shading is the production code, evaluated
//! at the exact hits; every knob of the renderer applies to the reference
//! unchanged.

use crate::accel::traverse::TraceHint;
use crate::accel::{Hit, Ray, RayCost};
use crate::render::{Mode, RayQueries};

use super::{RefHit, Reference};

impl RefHit {
    /// As the renderer's hit: t rounded to f32, weights of vertices 1 and 2.
    pub fn to_hit(&self) -> Hit {
        Hit {
            t: self.t as f32,
            instance: self.instance,
            primitive: self.primitive,
            u: self.bary[1] as f32,
            v: self.bary[2] as f32,
        }
    }
}

impl RayQueries for Reference<'_> {
    fn closest(&self, _: Mode, _: &TraceHint, rays: &[Ray], hits: &mut [Hit], _: Option<&mut [RayCost]>) {
        for (r, h) in rays.iter().zip(hits) {
            *h = Reference::closest(self, r).map_or(Hit::MISS, |x| x.to_hit());
        }
    }

    fn occluded(&self, _: Mode, _: &TraceHint, rays: &[Ray], occluded: &mut [bool], _: Option<&mut [RayCost]>) {
        for (r, o) in rays.iter().zip(occluded) {
            *o = Reference::occluded(self, r);
        }
    }
}
