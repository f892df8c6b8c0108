//! Ranged traversal of large packets (Overbeck, Ramamoorthi, Mark 2008,
//! "Large Ray Packets for Real-time Whitted Ray Tracing"; lecture 4,
//! slides 18-26 and 33-34).
//!
//! A packet is up to 32x32 rays, in SIMD groups of `L` = 4/8/16 lanes. It
//! walks the tree with an explicit stack of (node, first, last) where first
//! and last are the first and last group that may still be active. At each
//! node:
//! 1. early hit: the first active group is tested; if any of its lanes
//!    enters the box, the node is traversed;
//! 2. early miss: otherwise the packet frustum (see [`super::frustum`]) is
//!    tested against the box; outside: the node is skipped;
//! 3. otherwise the following groups are scanned for one that enters; it
//!    becomes the new first active group (none: skipped).
//!
//! At an interior node the last active group is found by scanning back from
//! `last`; at a leaf every group in [first, last] is tested against the leaf
//! box and only its lanes that enter are tested against the triangles, so a
//! lane only ever meets triangles that its own single-ray traversal would
//! (which keeps results identical to `single`). The TLAS is walked the same
//! way; at a TLAS leaf the lanes entering the instance are transformed into
//! object space and the BLAS is walked with a frustum built there.
//!
//! Occlusion: a lane retires on its first hit, the packet when all have.

#![allow(clippy::too_many_arguments)]

use std::cell::RefCell;

use super::super::build::MAX_DEPTH;
use super::super::bvh::Node;
use super::super::tlas::AccelInstance;
use super::frustum::Frustum;
use super::lanes::{leaf_any, leaf_closest, near_first, slab_group, Group, Hits, Row, Soa};
use super::order::Order;
use super::TraceHint;
use crate::accel::{Accel, Hit, Ray, RayCost};
use crate::simd::{dispatch, Kernel, Mask, Simd};

/// Per-thread buffers, reused across batches.
#[derive(Default)]
pub struct Scratch {
    world: Soa,
    object: Soa,
    hits: Hits,
    alive: Vec<u32>,
    act: Vec<u32>,
    fw: Frustum,
    fo: Frustum,
    order: Order,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// Closest hits of a batch, packet by packet.
pub fn closest_batch(accel: &Accel, hint: &TraceHint, rays: &[Ray], out: &mut [Hit], costs: Option<&mut [RayCost]>) {
    SCRATCH.with(|sc| {
        let sc = &mut *sc.borrow_mut();
        sc.hits.track = costs.is_some() && hint.count_work;
        sc.order.build(rays, hint, hint.packet_rays());
        let mut costs = costs;
        for p in 0..sc.order.packets.len() {
            let (a, b) = sc.order.packets[p];
            trace(hint, accel, rays, (a, b), sc, false);
            let sc = &*sc;
            for (lane, &ri) in sc.order.order[a..b].iter().enumerate() {
                let ri = ri as usize;
                let h = &sc.hits;
                out[ri] = if h.inst[lane] != u32::MAX {
                    Hit { t: h.t[lane], instance: h.inst[lane], primitive: h.prim[lane], u: h.u[lane], v: h.v[lane] }
                } else {
                    Hit::MISS
                };
                if let Some(c) = costs.as_deref_mut() {
                    c[ri] = h.cost(lane);
                }
            }
        }
    })
}

/// Occlusion of a batch, packet by packet.
pub fn occluded_batch(accel: &Accel, hint: &TraceHint, rays: &[Ray], out: &mut [bool], costs: Option<&mut [RayCost]>) {
    SCRATCH.with(|sc| {
        let sc = &mut *sc.borrow_mut();
        sc.hits.track = costs.is_some() && hint.count_work;
        sc.order.build(rays, hint, hint.packet_rays());
        let mut costs = costs;
        for p in 0..sc.order.packets.len() {
            let (a, b) = sc.order.packets[p];
            trace(hint, accel, rays, (a, b), sc, true);
            let sc = &*sc;
            for (lane, &ri) in sc.order.order[a..b].iter().enumerate() {
                let ri = ri as usize;
                out[ri] = sc.hits.occluded[lane];
                if let Some(c) = costs.as_deref_mut() {
                    let h = &sc.hits;
                    c[ri] = h.cost(lane);
                }
            }
        }
    })
}

/// Traces the packet `range` of `sc.order.order`. Exact mode is a separate
/// compilation of the kernel (`EXACT`), so that the f32 path carries none
/// of its checks (as `single`'s).
fn trace(hint: &TraceHint, accel: &Accel, rays: &[Ray], range: (usize, usize), sc: &mut Scratch, occlusion: bool) {
    if hint.exact {
        dispatch(hint.level(), Packet::<true> { accel, rays, range, sc, occlusion });
    } else {
        dispatch(hint.level(), Packet::<false> { accel, rays, range, sc, occlusion });
    }
}

/// One packet; `EXACT`: with exact mode's checks.
struct Packet<'a, const EXACT: bool> {
    accel: &'a Accel,
    rays: &'a [Ray],
    /// Range of `sc.order.order` this packet traces.
    range: (usize, usize),
    sc: &'a mut Scratch,
    occlusion: bool,
}

impl<const EXACT: bool> Kernel for Packet<'_, EXACT> {
    type Output = ();
    #[inline(always)]
    fn run<S: Simd>(self, s: S) {
        let Packet { accel, rays, range: (a, b), sc, occlusion } = self;
        let order = &sc.order.order[a..b];
        sc.world.fill_world::<S, EXACT>(s, accel, rays, Some(order), &mut sc.alive, &mut sc.hits);
        let groups = sc.world.groups();
        if groups == 0 || sc.alive.iter().all(|&b| b == 0) {
            return;
        }
        let mut t = Tracer::<EXACT> {
            accel,
            world: &sc.world,
            object: &mut sc.object,
            hits: &mut sc.hits,
            alive: &mut sc.alive,
            act: &mut sc.act,
            obj_key: None,
            fo: &mut sc.fo,
            occlusion,
            remaining: 0,
        };
        t.remaining = t.alive.iter().map(|b| b.count_ones()).sum();
        let last = groups - 1;
        sc.fw.build(s, t.world, t.alive, 0, last, &accel.bounds());
        match accel.lone_instance {
            Some(inst) => {
                t.act.clear();
                t.act.extend_from_slice(t.alive);
                t.blas(s, inst, true, &mut sc.fw, 0, last);
            }
            None => t.tlas(s, &mut sc.fw, last),
        }
    }
}

/// One packet's traversal state; `EXACT` as for [`Packet`].
struct Tracer<'a, const EXACT: bool> {
    accel: &'a Accel,
    world: &'a Soa,
    object: &'a mut Soa,
    hits: &'a mut Hits,
    /// Lanes not yet retired, per group.
    alive: &'a mut Vec<u32>,
    /// Lanes taking part in the current BLAS walk, per group.
    act: &'a mut Vec<u32>,
    /// The transform `object` was filled for.
    obj_key: Option<[u32; 12]>,
    fo: &'a mut Frustum,
    occlusion: bool,
    /// Lanes alive (occlusion: the packet retires at 0).
    remaining: u32,
}

/// How a level of the walk tests boxes (both levels cull by `Hits::tcull`,
/// which includes the lanes' cull slack, and test boxes from `Row::TminBox`).
#[derive(Clone, Copy)]
struct Cull {
    /// BLAS boxes: distance culling by the kz entry (`slab_depth`).
    depth: bool,
    /// TLAS boxes: grown per lane (`Row::Grow`).
    grow: bool,
    grow_max: f32,
}

/// The lanes a frustum's dynamic far limit is computed over: all that are
/// alive in the packet.
#[derive(Clone, Copy)]
struct FarSet<'a> {
    alive: &'a [u32],
    last: usize,
}

/// The lanes of group `g` in `act` that enter `node`.
#[inline(always)]
fn test<S: Simd>(s: S, r: &Soa, hits: &Hits, c: Cull, act: &[u32], node: &Node, g: usize) -> u32 {
    let b = g * S::LANES;
    test_group(s, &r.group(s, g), &hits.tcull[b..b + S::LANES], act[g], c, node)
}

/// The lanes of `a` (of the group `grp`, with cull distances `tcull`) that
/// enter `node`.
#[inline(always)]
fn test_group<S: Simd>(s: S, grp: &Group<S>, tcull: &[f32], a: u32, c: Cull, node: &Node) -> u32 {
    if a == 0 {
        return 0;
    }
    let grow = if c.grow { Some(grp.get(Row::Grow)) } else { None };
    let (m, _) = slab_group(s, grp, node, s.load(tcull), grow, c.depth);
    m.bits() & a
}

/// Groups `g0..g1` of `r` with their lanes in `act` and their cull
/// distances, zipped: the range's bounds are checked once, not each group's.
#[inline(always)]
fn scan<'a, S: Simd>(
    s: S,
    r: &'a Soa,
    hits: &'a Hits,
    act: &'a [u32],
    g0: usize,
    g1: usize,
) -> impl DoubleEndedIterator<Item = (usize, u32, Group<'a, S>, &'a [f32])> {
    let tcull = hits.tcull[g0 * S::LANES..g1 * S::LANES].chunks_exact(S::LANES);
    let groups = (g0..g1).zip(&act[g0..g1]).zip(r.group_range(s, g0, g1)).zip(tcull);
    groups.map(|(((g, &a), grp), tcull)| (g, a, grp, tcull))
}

/// Steps 1-3 of the ranged node test: the first group in `fg..=lg` with a
/// lane entering `node`, and those lanes; None when the node is missed.
#[inline(always)]
fn first_active<S: Simd>(
    s: S,
    r: &Soa,
    hits: &Hits,
    c: Cull,
    act: &[u32],
    fr: &mut Frustum,
    far_set: FarSet,
    node: &Node,
    fg: usize,
    lg: usize,
) -> Option<(usize, u32)> {
    let m = test(s, r, hits, c, act, node, fg);
    if m != 0 {
        return Some((fg, m));
    }
    if fr.dirty {
        // Over every lane the frustum bounds (it is shared by the walks of
        // all instances, whose active lanes differ).
        fr.update_far(s, far_set.alive, 0, far_set.last, hits);
    }
    if fr.culls(node, c.grow_max) {
        return None;
    }
    // A loop, not `find_map`: a closure would not inherit the target features.
    for (g, a, grp, tcull) in scan(s, r, hits, act, fg + 1, lg + 1) {
        let m = test_group(s, &grp, tcull, a, c, node);
        if m != 0 {
            return Some((g, m));
        }
    }
    None
}

/// The last group in `fg..=lg` with a lane entering `node` (fg is known to).
#[inline(always)]
fn last_active<S: Simd>(s: S, r: &Soa, hits: &Hits, c: Cull, act: &[u32], node: &Node, fg: usize, lg: usize) -> usize {
    for (g, a, grp, tcull) in scan(s, r, hits, act, fg + 1, lg + 1).rev() {
        if test_group(s, &grp, tcull, a, c, node) != 0 {
            return g;
        }
    }
    fg
}

impl<const EXACT: bool> Tracer<'_, EXACT> {
    /// Walks the TLAS with the world-space packet.
    #[inline(always)]
    fn tlas<S: Simd>(&mut self, s: S, fw: &mut Frustum, last: usize) {
        let accel = self.accel;
        let nodes = &accel.tlas.nodes;
        if nodes.is_empty() {
            return;
        }
        let world = self.world;
        let cull = Cull { depth: false, grow: true, grow_max: world.grow_max };
        let mut stack = [(0u32, 0u16, 0u16); MAX_DEPTH + 1];
        stack[0] = (0, 0, last as u16);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (ni, fg, lg) = stack[sp];
            let (fg, lg) = (fg as usize, lg as usize);
            let node = &nodes[ni as usize];
            let far = FarSet { alive: self.alive, last };
            let Some((fg, m)) = first_active(s, world, self.hits, cull, self.alive, fw, far, node, fg, lg) else {
                continue;
            };
            if node.is_leaf() {
                // The lanes entering the instance, group by group.
                self.act.clear();
                self.act.resize(self.alive.len(), 0);
                self.act[fg] = m;
                let mut lg2 = fg;
                for (g, a, grp, tcull) in scan(s, world, self.hits, self.alive, fg + 1, lg + 1) {
                    let bits = test_group(s, &grp, tcull, a, cull, node);
                    self.act[g] = bits;
                    if bits != 0 {
                        lg2 = g;
                    }
                }
                self.hits.count_nodes_in(self.act, fg, lg2, S::LANES);
                let first = node.left_first as usize;
                for &inst in &accel.tlas.instance_ids[first..first + node.count as usize] {
                    let identity = accel.instances[inst as usize].identity;
                    self.blas(s, inst, identity, fw, fg, lg2);
                    if self.occlusion && self.remaining == 0 {
                        return;
                    }
                }
                fw.dirty = !self.occlusion;
            } else {
                let lg = last_active(s, world, self.hits, cull, self.alive, node, fg, lg);
                self.hits.count_nodes_in(self.alive, fg, lg, S::LANES);
                let (near, far) = near_first(nodes, node.left_first, world.dir_sum);
                stack[sp] = (far, fg as u16, lg as u16);
                stack[sp + 1] = (near, fg as u16, lg as u16);
                sp += 2;
            }
        }
    }

    /// Walks the BLAS of instance `inst` with the lanes in `act` of groups
    /// `g0..=g1`: the world-space packet (`identity`) or its object-space
    /// copy, with the frustum `fw` (world) or one built in object space.
    #[inline(always)]
    fn blas<S: Simd>(&mut self, s: S, inst: u32, identity: bool, fw: &mut Frustum, g0: usize, g1: usize) {
        let accel = self.accel;
        let ai = &accel.instances[inst as usize];
        let blas = &accel.blases[ai.blas as usize];
        let nodes = &blas.nodes;
        if nodes.is_empty() {
            return;
        }
        let world = self.world;
        let r: &Soa = if identity {
            world
        } else {
            // Object-space lanes, shared by all instances with the same
            // transform (all of Sponza's): every alive lane is transformed
            // once per packet and transform, with a frustum for them all.
            let key = transform_key(ai);
            if self.obj_key != Some(key) {
                let last = world.groups() - 1;
                self.object.fill_object::<S, EXACT>(s, world, ai, self.alive, 0, last);
                if ai.translation {
                    self.fo.translate_from(fw, ai.world_to_object.translation.into());
                } else {
                    let bounds = accel.bounds().transformed(&ai.world_to_object);
                    self.fo.build(s, self.object, self.alive, 0, last, &bounds);
                }
                self.obj_key = Some(key);
            }
            self.object
        };
        let fr: &mut Frustum = if identity { fw } else { self.fo };
        let cull = Cull { depth: true, grow: false, grow_max: 0.0 };
        let mut stack = [(0u32, 0u16, 0u16); MAX_DEPTH + 1];
        stack[0] = (0, g0 as u16, g1 as u16);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (ni, fg, lg) = stack[sp];
            let (fg, lg) = (fg as usize, lg as usize);
            let node = &nodes[ni as usize];
            let far = FarSet { alive: self.alive, last: world.groups() - 1 };
            let Some((fg, m)) = first_active(s, r, self.hits, cull, self.act, fr, far, node, fg, lg) else {
                continue;
            };
            self.hits.count_nodes_in(self.act, fg, lg, S::LANES);
            if node.is_leaf() {
                let (first, count) = (node.left_first as usize, node.count as usize);
                let mut changed = 0;
                let mut g = fg;
                let mut bits = m;
                loop {
                    if bits != 0 {
                        if self.occlusion {
                            let found = leaf_any::<S, EXACT>(s, r, g, bits, accel, blas, first, count, self.hits);
                            if found != 0 {
                                self.act[g] &= !found;
                                self.alive[g] &= !found;
                                self.remaining -= found.count_ones();
                                if self.remaining == 0 {
                                    return;
                                }
                            }
                        } else {
                            changed |=
                                leaf_closest::<S, EXACT>(s, r, g, bits, accel, blas, inst, first, count, self.hits);
                        }
                    }
                    g += 1;
                    if g > lg {
                        break;
                    }
                    bits = test(s, r, self.hits, cull, self.act, node, g);
                }
                if changed != 0 {
                    fr.dirty = true;
                }
            } else {
                let lg = last_active(s, r, self.hits, cull, self.act, node, fg, lg);
                let (near, far) = near_first(nodes, node.left_first, r.dir_sum);
                stack[sp] = (far, fg as u16, lg as u16);
                stack[sp + 1] = (near, fg as u16, lg as u16);
                sp += 2;
            }
        }
    }
}

/// The bits of an instance's world-to-object transform.
fn transform_key(ai: &AccelInstance) -> [u32; 12] {
    let m = ai.world_to_object.to_cols_array();
    m.map(f32::to_bits)
}
