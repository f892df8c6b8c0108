//! Single-ray traversal: stack based, nearer child first, TLAS then BLAS.

use super::super::build::MAX_DEPTH;
use super::super::triangle::{intersect, RayPre};
use super::{alpha_passes, pad_up, slab, slab_depth};
use crate::accel::tlas::grown;
use crate::accel::{Accel, Blas, Hit, Node, Ray, RayCost};

/// The closest hit of one ray.
pub fn closest(accel: &Accel, ray: &Ray) -> (Hit, RayCost) {
    let mut cost = RayCost::default();
    if !ray.is_valid() {
        return (Hit::MISS, cost);
    }
    let mut hit = Hit { t: ray.tmax, ..Hit::MISS };
    for_instances(accel, ray, &mut cost, |inst, object_ray, slack, cost| {
        let blas = &accel.blases[accel.instances[inst as usize].blas as usize];
        blas_closest(accel, blas, inst, &RayPre::new(object_ray), slack, &mut hit, cost);
        pad_up(hit.t)
    });
    (if hit.is_hit() { hit } else { Hit::MISS }, cost)
}

/// Whether anything blocks the ray in [tmin, tmax].
pub fn occluded(accel: &Accel, ray: &Ray) -> (bool, RayCost) {
    let mut cost = RayCost::default();
    if !ray.is_valid() {
        return (false, cost);
    }
    let mut found = false;
    for_instances(accel, ray, &mut cost, |inst, object_ray, slack, cost| {
        let blas = &accel.blases[accel.instances[inst as usize].blas as usize];
        found = blas_any(accel, blas, &RayPre::new(object_ray), slack, cost);
        // A negative cull distance ends the TLAS walk.
        if found {
            f32::NEG_INFINITY
        } else {
            pad_up(ray.tmax)
        }
    });
    (found, cost)
}

pub fn closest_batch(accel: &Accel, rays: &[Ray], hits: &mut [Hit], costs: Option<&mut [RayCost]>) {
    match costs {
        Some(costs) => {
            for ((r, h), c) in rays.iter().zip(hits.iter_mut()).zip(costs.iter_mut()) {
                (*h, *c) = closest(accel, r);
            }
        }
        None => {
            for (r, h) in rays.iter().zip(hits.iter_mut()) {
                *h = closest(accel, r).0;
            }
        }
    }
}

pub fn occluded_batch(accel: &Accel, rays: &[Ray], occluded: &mut [bool], costs: Option<&mut [RayCost]>) {
    match costs {
        Some(costs) => {
            for ((r, o), c) in rays.iter().zip(occluded.iter_mut()).zip(costs.iter_mut()) {
                (*o, *c) = self::occluded(accel, r);
            }
        }
        None => {
            for (r, o) in rays.iter().zip(occluded.iter_mut()) {
                *o = self::occluded(accel, r).0;
            }
        }
    }
}

/// Walks the TLAS (or goes straight to a lone identity instance) and calls
/// `visit(instance, object_space_ray, slack, cost)` for every instance whose
/// bounds the ray enters; `visit` returns the new cull distance. `slack` is
/// the ray's cull allowance (`Accel::cull_allowance`), used at both levels.
#[inline(always)]
fn for_instances(
    accel: &Accel,
    ray: &Ray,
    cost: &mut RayCost,
    mut visit: impl FnMut(u32, &Ray, f32, &mut RayCost) -> f32,
) {
    // TLAS boxes are world space, instances are hit in object space through
    // a rounded transform: grow the boxes by what that rounding can move
    // the ray, and cull only beyond the t error of any triangle behind them,
    // or a winning hit could be culled.
    let (grow, slack) = accel.cull_allowance(ray);
    if let Some(inst) = accel.lone_instance {
        visit(inst, ray, slack, cost);
        return;
    }
    let nodes = &accel.tlas.nodes;
    if nodes.is_empty() {
        return;
    }
    // The same slack below tmin: a triangle whose true hit lies just before
    // tmin may still come out inside [tmin, tmax] (found by fuzz/traverse).
    let pre = RayPre::new(ray);
    let pre = RayPre { tmin: pre.tmin - slack, ..pre };
    let slab = |pre: &RayPre, n: &Node, tcull: f32| {
        if grow > 0.0 {
            slab(pre, &grown(n, grow), tcull)
        } else {
            slab(pre, n, tcull)
        }
    };
    let mut tcull = pad_up(ray.tmax) + slack;
    let mut stack = [(0u32, 0f32); MAX_DEPTH];
    let mut sp = 0;
    let mut node = 0u32;
    let mut tnode = slab(&pre, &nodes[0], tcull);
    if tnode == f32::INFINITY {
        return;
    }
    loop {
        if tnode <= tcull {
            cost.nodes += 1;
            let n = &nodes[node as usize];
            if n.is_leaf() {
                for &inst in &accel.tlas.instance_ids[n.left_first as usize..(n.left_first + n.count) as usize] {
                    let object_ray = accel.instances[inst as usize].to_object(ray);
                    tcull = visit(inst, &object_ray, slack, cost);
                    if tcull == f32::NEG_INFINITY {
                        return;
                    }
                    tcull += slack;
                }
            } else {
                let (near, far) = (n.left_first, n.left_first + 1);
                let mut tn = slab(&pre, &nodes[near as usize], tcull);
                let mut tf = slab(&pre, &nodes[far as usize], tcull);
                let (mut near, mut far) = (near, far);
                if tf < tn {
                    std::mem::swap(&mut tn, &mut tf);
                    std::mem::swap(&mut near, &mut far);
                }
                if tn != f32::INFINITY {
                    if tf != f32::INFINITY {
                        stack[sp] = (far, tf);
                        sp += 1;
                    }
                    node = near;
                    tnode = tn;
                    continue;
                }
            }
        }
        if sp == 0 {
            return;
        }
        sp -= 1;
        (node, tnode) = stack[sp];
    }
}

/// Closest hit in one BLAS, updating `hit` (t is the cull distance).
#[inline(always)]
fn blas_closest(accel: &Accel, blas: &Blas, inst: u32, ray: &RayPre, slack: f32, hit: &mut Hit, cost: &mut RayCost) {
    let nodes = &blas.nodes;
    if nodes.is_empty() {
        return;
    }
    let mut stack = [(0u32, 0f32); MAX_DEPTH];
    let mut sp = 0;
    let mut node = 0u32;
    // Cull only boxes whose triangles cannot reach hit.t even with their
    // rounding error (`slack`), as the brute force would. Boxes are tested with tmin lowered by the same slack: a triangle whose
    // true hit lies just before tmin can come out inside the interval.
    let boxes = RayPre { tmin: ray.tmin - slack, ..*ray };
    let mut tnode = slab_depth(&boxes, &nodes[0], pad_up(hit.t) + slack);
    if tnode == f32::INFINITY {
        return;
    }
    let key_base = (inst as u64) << 32;
    loop {
        if tnode <= pad_up(hit.t) + slack {
            cost.nodes += 1;
            let n = &nodes[node as usize];
            if n.is_leaf() {
                let first = n.left_first as usize;
                for i in first..first + n.count as usize {
                    cost.triangles += 1;
                    let [a, b, c] = blas.triangles[i];
                    if let Some(h) = intersect(ray, a, b, c, hit.t) {
                        let key = key_base | blas.primitive_ids[i] as u64;
                        if hit.is_beaten_by(h.t, key) && alpha_passes(accel, blas, i, h.u, h.v) {
                            *hit = Hit { t: h.t, instance: inst, primitive: blas.primitive_ids[i], u: h.u, v: h.v };
                        }
                    }
                }
            } else {
                let tcull = pad_up(hit.t) + slack;
                let (mut near, mut far) = (n.left_first, n.left_first + 1);
                let mut tn = slab_depth(&boxes, &nodes[near as usize], tcull);
                let mut tf = slab_depth(&boxes, &nodes[far as usize], tcull);
                if tf < tn {
                    std::mem::swap(&mut tn, &mut tf);
                    std::mem::swap(&mut near, &mut far);
                }
                if tn != f32::INFINITY {
                    if tf != f32::INFINITY {
                        stack[sp] = (far, tf);
                        sp += 1;
                    }
                    node = near;
                    tnode = tn;
                    continue;
                }
            }
        }
        if sp == 0 {
            return;
        }
        sp -= 1;
        (node, tnode) = stack[sp];
    }
}

/// Any hit in one BLAS within the ray's interval.
#[inline(always)]
fn blas_any(accel: &Accel, blas: &Blas, ray: &RayPre, slack: f32, cost: &mut RayCost) -> bool {
    let nodes = &blas.nodes;
    if nodes.is_empty() {
        return false;
    }
    let tmax = ray.tmax;
    let tcull = pad_up(tmax) + slack;
    // tmin lowered by the slack too, as in `blas_closest`.
    let boxes = RayPre { tmin: ray.tmin - slack, ..*ray };
    let mut stack = [0u32; MAX_DEPTH];
    let mut sp = 0;
    let mut node = 0u32;
    if slab_depth(&boxes, &nodes[0], tcull) == f32::INFINITY {
        return false;
    }
    loop {
        cost.nodes += 1;
        let n = &nodes[node as usize];
        if n.is_leaf() {
            let first = n.left_first as usize;
            for i in first..first + n.count as usize {
                cost.triangles += 1;
                let [a, b, c] = blas.triangles[i];
                if let Some(h) = intersect(ray, a, b, c, tmax) {
                    if alpha_passes(accel, blas, i, h.u, h.v) {
                        return true;
                    }
                }
            }
        } else {
            let l = n.left_first;
            let hl = slab_depth(&boxes, &nodes[l as usize], tcull) != f32::INFINITY;
            let hr = slab_depth(&boxes, &nodes[l as usize + 1], tcull) != f32::INFINITY;
            match (hl, hr) {
                (true, true) => {
                    stack[sp] = l + 1;
                    sp += 1;
                    node = l;
                    continue;
                }
                (true, false) => {
                    node = l;
                    continue;
                }
                (false, true) => {
                    node = l + 1;
                    continue;
                }
                (false, false) => {}
            }
        }
        if sp == 0 {
            return false;
        }
        sp -= 1;
        node = stack[sp];
    }
}
