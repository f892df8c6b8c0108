//! Traversal kernels. Every mode answers the same query with the same
//! result (ties broken by (t, instance, primitive), see `Hit::key`); only
//! speed differs. `single` is the reference the others are tested against.

pub mod auto;
pub mod frustum;
pub mod lanes;
pub mod mode;
pub mod order;
pub mod packet4;
pub mod partition;
pub mod ranged;
pub mod single;
pub mod tri8;
pub mod walk8;

use glam::Vec3;

use super::blas::Blas;
use super::bvh::Node;
use super::ray::{Hit, Ray, RayCost};
use super::triangle::RayPre;
use super::Accel;
use crate::geom::numerics::gamma;
use crate::simd::Level;
pub use mode::{Mode, Modes, RayKind, RayOrder};

/// Relative padding of slab distances: Ize 2013 ("Robust BVH Ray
/// Traversal") shows that scaling the far distance by 1 + 2*gamma(3)
/// (gamma(n) = n*eps / (1 - n*eps), eps = 2^-24) loses no box hit to
/// rounding. Cull distances are padded the same way, so a node whose
/// entry equals the current closest t (a possible tie) is still visited.
pub const SLAB_PAD: f32 = 2.0 * gamma(3);

/// `t` widened by the slab padding (towards +inf).
#[inline(always)]
pub fn pad_up(t: f32) -> f32 {
    t + t.abs() * SLAB_PAD
}

/// Slab test (Kay/Kajiya with Ize's conservative far distance). Returns the
/// entry distance, or +inf for a miss.
///
/// Per axis, near/far are `min`/`max` of the two plane distances with
/// glam's (and x86 `minps`/`maxps`) semantics: `if a < b { a } else { b }`.
/// A ray whose `inv_dir` has an infinite component (a zero or denormal
/// direction component, `RayPre::robust`) can get `0 * inf = NaN` when its
/// origin lies exactly on a slab plane: it then runs inside that plane, so
/// the axis is left unconstrained (near -inf, far +inf) rather than letting
/// the NaN cull the box. Every packet kernel performs these same operations
/// per lane, so culling decisions are identical in every mode.
#[inline(always)]
pub fn slab(ray: &RayPre, node: &Node, tcull: f32) -> f32 {
    let t0 = (Vec3::from(node.min) - ray.origin) * ray.inv_dir;
    let t1 = (Vec3::from(node.max) - ray.origin) * ray.inv_dir;
    let (near, far) = if ray.robust { robust_near_far(t0, t1) } else { (t0.min(t1), t0.max(t1)) };
    let tnear = near.max_element().max(ray.tmin);
    // `tcull` first: a far distance of -inf (the box is behind the ray on
    // an axis it runs parallel to) pads to NaN, which must cull the box
    // rather than be ignored (it used to make axis-aligned rays visit
    // every box on one side of them).
    let p = pad_up(far.min_element());
    let tfar = if tcull < p { tcull } else { p };
    if tnear <= tfar {
        tnear
    } else {
        f32::INFINITY
    }
}

/// The slab test of a BLAS box, where distance culling must use the box's
/// entry along the ray's shear axis `kz` rather than its full entry.
///
/// The t that `triangle::intersect` returns is a weighted mean (weights
/// u, v, w of one sign) of the vertex depths `sz * (v - o)[kz]`, however
/// inaccurate the weights are (ill-conditioned, huge or far-off triangles);
/// those depths are computed with the same roundings as this box's kz
/// plane distances, so they lie within [near[kz], far[kz]] exactly, and t
/// can only fall short of near[kz] by its own rounding (`t_error_bound`,
/// which callers add to `tcull`). The full entry (`max` over the three
/// axes) can lie far beyond such a t: culling by it lost winning hits
/// (tests/stress.rs, far from the origin). So: the box is entered when the
/// ray meets it (`tnear <= pad_up(tfar)`, no cull distance) and its kz
/// entry is within `tcull`; the kz entry is returned (ordering, cull on pop).
#[inline(always)]
pub fn slab_depth(ray: &RayPre, node: &Node, tcull: f32) -> f32 {
    let t0 = (Vec3::from(node.min) - ray.origin) * ray.inv_dir;
    let t1 = (Vec3::from(node.max) - ray.origin) * ray.inv_dir;
    let (near, far) = if ray.robust { robust_near_far(t0, t1) } else { (t0.min(t1), t0.max(t1)) };
    let tnear = near.max_element().max(ray.tmin);
    let p = pad_up(far.min_element());
    let tz = near[ray.kz];
    if tnear <= p && tz <= tcull {
        tz
    } else {
        f32::INFINITY
    }
}

/// Near and far slab distances per axis, with a NaN distance (origin on the
/// slab plane, infinite reciprocal) meaning "unconstrained".
#[inline(always)]
pub fn robust_near_far(t0: Vec3, t1: Vec3) -> (Vec3, Vec3) {
    let (mut near, mut far) = (t0.min(t1), t0.max(t1));
    for a in 0..3 {
        if t0[a].is_nan() || t1[a].is_nan() {
            near[a] = f32::NEG_INFINITY;
            far[a] = f32::INFINITY;
        }
    }
    (near, far)
}

/// The any-hit alpha test of leaf-order triangle `i` at barycentrics (u, v).
#[inline]
pub fn alpha_passes(accel: &Accel, blas: &Blas, i: usize, u: f32, v: f32) -> bool {
    alpha_passes_doubting(accel, blas, i, u, v, None)
}

/// How close to its cutoff an alpha must come for exact mode to doubt the
/// f32 verdict: the f64 reference samples the texture at its own (f64)
/// barycentrics; 1/64 covers a uv error of 1/64 texel at the steepest
/// 8-bit alpha edge a bilinear filter can have.
pub const ALPHA_DOUBT: f32 = 1.0 / 64.0;

/// [`alpha_passes`]; exact mode (`doubt`): sets it when the alpha is within
/// [`ALPHA_DOUBT`] of the cutoff (and counts the ray, if it was not set).
#[inline]
pub fn alpha_passes_doubting(accel: &Accel, blas: &Blas, i: usize, u: f32, v: f32, doubt: Option<&mut bool>) -> bool {
    let Some(&idx) = blas.alpha_index.get(i) else { return true };
    if idx == u32::MAX {
        return true;
    }
    let tri = &blas.alpha_tris[idx as usize];
    let w = 1.0 - u - v;
    let uv = tri.uv[0] * w + tri.uv[1] * u + tri.uv[2] * v;
    let mut alpha = tri.alpha[0] * w + tri.alpha[1] * u + tri.alpha[2] * v;
    if let Some(t) = &tri.texture {
        if let Some(tex) = accel.textures.get(t.texture as usize) {
            alpha *= tex.sample_alpha(t.uv(uv));
        }
    }
    if let Some(d) = doubt {
        if !*d && !((alpha - tri.cutoff).abs() > ALPHA_DOUBT) {
            *d = true;
            crate::exact::note(crate::exact::Fallback::Alpha);
        }
    }
    alpha >= tri.cutoff
}

/// What the caller knows about a batch of rays, and the packet settings.
/// Only speed depends on it: every mode gives the same results whatever
/// the hint says.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceHint {
    /// The kind of rays (None: unknown; `auto` then looks at the batch).
    pub kind: Option<RayKind>,
    /// The batch is a screen tile of this width, rays row by row (0: no
    /// 2D layout).
    pub tile_width: u32,
    /// Side of a ranged packet in rays (`packet_size`² rays), clamped to 4..=32.
    pub packet_size: u32,
    /// Order of the rays inside a ranged packet.
    pub ray_order: RayOrder,
    /// SIMD instruction set (None: the best this CPU has, see `Level::best`).
    pub simd: Option<Level>,
    /// Exact mode: the triangle tests report the rays whose answer rounding
    /// could have decided (`RayCost::uncertain`, in the costs when asked
    /// for); the hits are the same. `crate::exact` re-evaluates those rays.
    pub exact: bool,
    /// With costs asked for: count each ray's work too (`RayCost::nodes`,
    /// `triangles`; without, the packet modes leave them 0). Exact mode asks
    /// for costs for their `uncertain` flags alone, and the packet modes'
    /// per-lane counting at every node is not free.
    pub count_work: bool,
}

impl Default for TraceHint {
    fn default() -> Self {
        TraceHint {
            kind: None,
            tile_width: 0,
            packet_size: 16,
            ray_order: RayOrder::default(),
            simd: None,
            exact: false,
            count_work: true,
        }
    }
}

impl TraceHint {
    /// Rays of `kind` with the given ranged-packet settings.
    pub fn new(kind: RayKind, packet_size: u32, ray_order: RayOrder) -> TraceHint {
        TraceHint { kind: Some(kind), packet_size, ray_order, ..TraceHint::default() }
    }

    /// The batch is a screen tile `width` rays wide, row by row.
    pub fn tile(self, width: usize) -> TraceHint {
        TraceHint { tile_width: width as u32, ..self }
    }

    pub fn packet_side(&self) -> usize {
        self.packet_size.clamp(4, 32) as usize
    }

    pub fn packet_rays(&self) -> usize {
        self.packet_side() * self.packet_side()
    }

    pub fn level(&self) -> Level {
        self.simd.unwrap_or_else(Level::best)
    }
}

/// Closest hits for a batch of rays. Invalid rays (see `Ray::is_valid`) miss.
/// `costs`, when given, receives each ray's work.
pub fn trace_closest(accel: &Accel, mode: Mode, rays: &[Ray], hits: &mut [Hit], costs: Option<&mut [RayCost]>) {
    trace_closest_hinted(accel, mode, &TraceHint::default(), rays, hits, costs)
}

/// Occlusion for a batch of rays: true when anything is hit in [tmin, tmax].
pub fn trace_occluded(accel: &Accel, mode: Mode, rays: &[Ray], occluded: &mut [bool], costs: Option<&mut [RayCost]>) {
    trace_occluded_hinted(accel, mode, &TraceHint::default(), rays, occluded, costs)
}

/// `trace_closest` with what the caller knows about the batch.
pub fn trace_closest_hinted(
    accel: &Accel,
    mode: Mode,
    hint: &TraceHint,
    rays: &[Ray],
    hits: &mut [Hit],
    costs: Option<&mut [RayCost]>,
) {
    assert_eq!(rays.len(), hits.len());
    if let Some(c) = &costs {
        assert_eq!(c.len(), rays.len());
    }
    match mode {
        Mode::Single => single::closest_batch(accel, hint.level(), hint.exact, rays, hits, costs),
        Mode::Packet4 => packet4::closest_batch(accel, hint, rays, hits, costs),
        Mode::Ranged => ranged::closest_batch(accel, hint, rays, hits, costs),
        Mode::Partition => partition::closest_batch(accel, hint, rays, hits, costs),
        Mode::Auto => {
            let mut costs = costs;
            auto::trace(hint, rays, |mode| trace_closest_hinted(accel, mode, hint, rays, hits, costs.as_deref_mut()))
        }
    }
}

/// `trace_occluded` with what the caller knows about the batch.
pub fn trace_occluded_hinted(
    accel: &Accel,
    mode: Mode,
    hint: &TraceHint,
    rays: &[Ray],
    occluded: &mut [bool],
    costs: Option<&mut [RayCost]>,
) {
    assert_eq!(rays.len(), occluded.len());
    if let Some(c) = &costs {
        assert_eq!(c.len(), rays.len());
    }
    match mode {
        Mode::Single => single::occluded_batch(accel, hint.level(), hint.exact, rays, occluded, costs),
        Mode::Packet4 => packet4::occluded_batch(accel, hint, rays, occluded, costs),
        Mode::Ranged => ranged::occluded_batch(accel, hint, rays, occluded, costs),
        Mode::Partition => partition::occluded_batch(accel, hint, rays, occluded, costs),
        Mode::Auto => {
            let mut costs = costs;
            auto::trace(hint, rays, |mode| {
                trace_occluded_hinted(accel, mode, hint, rays, occluded, costs.as_deref_mut())
            })
        }
    }
}

/// Closest hits of the rays whose `active` flag is set (a valid mask, as
/// Embree's packet calls take): the hits of inactive rays are left as they
/// were. The active rays are traced as one compacted batch, which has no
/// screen layout any more unless every ray is active.
pub fn trace_closest_masked(
    accel: &Accel,
    mode: Mode,
    hint: &TraceHint,
    rays: &[Ray],
    active: &[bool],
    hits: &mut [Hit],
) {
    masked(hint, rays, active, hits, Hit::MISS, |h, r, o| trace_closest_hinted(accel, mode, h, r, o, None));
}

/// Occlusion of the rays whose `active` flag is set; the flags of
/// inactive rays are left as they were (see [`trace_closest_masked`]).
pub fn trace_occluded_masked(
    accel: &Accel,
    mode: Mode,
    hint: &TraceHint,
    rays: &[Ray],
    active: &[bool],
    occluded: &mut [bool],
) {
    masked(hint, rays, active, occluded, false, |h, r, o| trace_occluded_hinted(accel, mode, h, r, o, None));
}

/// Runs `trace` on the active rays alone and writes their results back.
fn masked<T: Copy>(
    hint: &TraceHint,
    rays: &[Ray],
    active: &[bool],
    out: &mut [T],
    blank: T,
    trace: impl FnOnce(&TraceHint, &[Ray], &mut [T]),
) {
    assert_eq!(rays.len(), active.len());
    assert_eq!(rays.len(), out.len());
    if active.iter().all(|&a| a) {
        return trace(hint, rays, out);
    }
    let lanes: Vec<usize> = (0..rays.len()).filter(|&i| active[i]).collect();
    let batch: Vec<Ray> = lanes.iter().map(|&i| rays[i]).collect();
    let mut results = vec![blank; batch.len()];
    trace(&TraceHint { tile_width: 0, ..*hint }, &batch, &mut results);
    for (&i, r) in lanes.iter().zip(results) {
        out[i] = r;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Without `count_work` the packet modes leave the work counts 0 and
    /// report the same hits and exact-mode flags as with them.
    #[test]
    fn work_is_counted_only_when_asked_for() {
        use crate::accel::BuildSettings;
        use crate::scene::procedural::default_scene;
        let scene = default_scene();
        let accel = Accel::build(&scene, &BuildSettings::default());
        let cam = &scene.cameras[0];
        let rays: Vec<Ray> = (0..1024)
            .map(|i| {
                let (x, y) = ((i % 32) as f32 / 31.0 * 2.0 - 1.0, (i / 32) as f32 / 31.0 * 2.0 - 1.0);
                Ray::new(cam.position, cam.ray_direction(x, y, 16.0 / 9.0), 0.0, f32::INFINITY)
            })
            .collect();
        for mode in [Mode::Packet4, Mode::Ranged, Mode::Partition] {
            let run = |count_work: bool| {
                let hint = TraceHint { exact: true, count_work, ..TraceHint::default() }.tile(32);
                let mut hits = vec![Hit::MISS; rays.len()];
                let mut costs = vec![RayCost::default(); rays.len()];
                trace_closest_hinted(&accel, mode, &hint, &rays, &mut hits, Some(&mut costs));
                let mut occluded = vec![false; rays.len()];
                let mut occ_costs = vec![RayCost::default(); rays.len()];
                trace_occluded_hinted(&accel, mode, &hint, &rays, &mut occluded, Some(&mut occ_costs));
                (hits, occluded, costs, occ_costs)
            };
            let (counted, uncounted) = (run(true), run(false));
            assert!(counted.0.iter().filter(|h| h.is_hit()).count() > 500, "{mode:?}: enough hits");
            assert_eq!(counted.0, uncounted.0, "{mode:?}: hits");
            assert_eq!(counted.1, uncounted.1, "{mode:?}: occlusion");
            for (with, without) in [(&counted.2, &uncounted.2), (&counted.3, &uncounted.3)] {
                assert!(with.iter().map(|c| c.nodes).sum::<u32>() > 0, "{mode:?}: nodes counted");
                assert!(without.iter().all(|c| c.nodes == 0 && c.triangles == 0), "{mode:?}: nothing counted");
                let flags = |c: &[RayCost]| c.iter().map(|c| c.uncertain).collect::<Vec<_>>();
                assert_eq!(flags(with), flags(without), "{mode:?}: exact mode's flags");
            }
        }
    }
}
