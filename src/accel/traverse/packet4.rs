//! Packet traversal (Wald, Slusallek, Benthin, Wagner 2001, "Interactive
//! Rendering with Coherent Ray Tracing"; lecture 4, slides 13-17) over the
//! 8-wide BVHs: the rays of one SIMD register traverse together. At each
//! node every child box is tested against all lanes in one SIMD operation;
//! the packet enters a child if any active lane does, with the lanes that
//! do, nearest child first; at a leaf the triangles are tested against the
//! active lanes. A node that at most [`switch`] lanes reach is finished by
//! each of them alone with the single-ray kernel (Benthin, Wald, Woop,
//! Ernst, Mark 2012, "Combining Single and Packet-Ray Tracing for Arbitrary
//! Ray Distributions"; Embree's hybrid traversal).
//!
//! Packets are 4x2 pixels (8 lanes, AVX2) for screen tiles, 2x2 where the
//! CPU has only SSE4.1, else 8 (4) consecutive rays; [`TraceHint::simd`]
//! chooses another width (AVX-512: 4x4 = 16). Per lane the work is
//! exactly `single`'s: a lane visits a node only when its own slab test
//! enters it, with its own cull distance, so results are identical.
//! Occlusion: lanes retire on their first hit, the packet when all have.

use std::cell::RefCell;

use super::lanes::{leaf_any, leaf_closest, slab_group_box, Hits, Row, Soa};
use super::order::Order;
use super::single::{blas_below, finish_tlas};
use super::walk8::{walk_packet, PacketVisit};
use super::TraceHint;
use crate::accel::wide::ChildRef;
use crate::accel::{Accel, Hit, Ray, RayCost};
use crate::simd::{dispatch, Kernel, Level, Simd};

#[derive(Default)]
struct Scratch {
    world: Soa,
    object: Soa,
    hits: Hits,
    alive: Vec<u32>,
    order: Order,
    /// `order` with padding (u32::MAX) so every packet fills one group.
    padded: Vec<u32>,
    one: Vec<u32>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// The instruction set (and so the packet width) `hint` asks for: up to 8
/// lanes unless a level is given explicitly (the 8-wide nodes' child tests
/// pay for 4x2 packets: on Sponza 8 lanes were 1.3-1.8x faster than 4).
fn level(hint: &TraceHint) -> Level {
    match hint.simd {
        Some(l) => l,
        None => Level::at_most(8),
    }
}

/// Closest hits of a batch, packet by packet.
pub fn closest_batch(accel: &Accel, hint: &TraceHint, rays: &[Ray], out: &mut [Hit], costs: Option<&mut [RayCost]>) {
    SCRATCH.with(|sc| {
        let sc = &mut *sc.borrow_mut();
        sc.hits.track = costs.is_some() && hint.count_work;
        run(hint, accel, rays, sc, false);
        let h = &sc.hits;
        let mut costs = costs;
        for (lane, &ri) in sc.padded.iter().enumerate() {
            if ri == u32::MAX {
                continue;
            }
            let ri = ri as usize;
            out[ri] = if h.inst[lane] != u32::MAX {
                Hit { t: h.t[lane], instance: h.inst[lane], primitive: h.prim[lane], u: h.u[lane], v: h.v[lane] }
            } else {
                Hit::MISS
            };
            if let Some(c) = costs.as_deref_mut() {
                c[ri] = h.cost(lane);
            }
        }
    })
}

/// Occlusion of a batch, packet by packet.
pub fn occluded_batch(accel: &Accel, hint: &TraceHint, rays: &[Ray], out: &mut [bool], costs: Option<&mut [RayCost]>) {
    SCRATCH.with(|sc| {
        let sc = &mut *sc.borrow_mut();
        sc.hits.track = costs.is_some() && hint.count_work;
        run(hint, accel, rays, sc, true);
        let h = &sc.hits;
        let mut costs = costs;
        for (lane, &ri) in sc.padded.iter().enumerate() {
            if ri == u32::MAX {
                continue;
            }
            out[ri as usize] = h.occluded[lane];
            if let Some(c) = costs.as_deref_mut() {
                c[ri as usize] = h.cost(lane);
            }
        }
    })
}

/// Traces a batch. Exact mode is a separate compilation of the kernel
/// (`EXACT`), so that the f32 path carries none of its checks.
fn run(hint: &TraceHint, accel: &Accel, rays: &[Ray], sc: &mut Scratch, occlusion: bool) {
    if hint.exact {
        dispatch(level(hint), Batch::<true> { accel, hint, rays, sc, occlusion });
    } else {
        dispatch(level(hint), Batch::<false> { accel, hint, rays, sc, occlusion });
    }
}

/// A batch; `EXACT`: with exact mode's checks.
struct Batch<'a, const EXACT: bool> {
    accel: &'a Accel,
    hint: &'a TraceHint,
    rays: &'a [Ray],
    sc: &'a mut Scratch,
    occlusion: bool,
}

impl<const EXACT: bool> Kernel for Batch<'_, EXACT> {
    type Output = ();
    #[inline(always)]
    fn run<S: Simd>(self, s: S) {
        let Batch { accel, hint, rays, sc, occlusion } = self;
        let l = S::LANES;
        // 2x2 / 4x2 / 4x4 blocks of a screen tile, else runs of L rays.
        let (bw, bh) = match l {
            4 => (2, 2),
            8 => (4, 2),
            _ => (4, 4),
        };
        sc.order.build_blocks(rays, hint, bw, bh, l);
        sc.padded.clear();
        for &(a, b) in &sc.order.packets {
            sc.padded.extend_from_slice(&sc.order.order[a..b]);
            sc.padded.resize(sc.padded.len().next_multiple_of(l), u32::MAX);
        }
        sc.world.fill_world::<S, EXACT>(s, accel, rays, Some(&sc.padded), &mut sc.alive, &mut sc.hits);
        sc.one.clear();
        sc.one.resize(sc.alive.len(), 0);
        let mut p = Packets::<EXACT> {
            accel,
            rays,
            lanes: &sc.padded,
            world: &sc.world,
            object: &mut sc.object,
            hits: &mut sc.hits,
            alive: &mut sc.alive,
            one: &mut sc.one,
        };
        for g in 0..sc.world.groups() {
            let act = p.alive[g];
            if act == 0 {
                continue;
            }
            match accel.lone_instance {
                Some(inst) => {
                    let blas = &accel.blases[accel.instances[inst as usize].blas as usize];
                    let mut level = BlasLevel { p: &mut p, g, inst, object: false, any: occlusion };
                    walk_packet(s, &blas.wide, act, switch(l), &mut level);
                }
                None => {
                    walk_packet(s, &accel.tlas.wide, act, switch(l), &mut TlasLevel { p: &mut p, g, any: occlusion })
                }
            }
        }
    }
}

/// The most lanes at a node that finish it one by one as single rays
/// rather than as a packet: a quarter of the packet (measured on Sponza,
/// 8 lanes: 0, 1, 2, 3, 4 and 6 lanes; 2 was best or within noise of it
/// on every ray kind, see BENCHMARKS.md).
const fn switch(lanes: usize) -> u32 {
    lanes as u32 / 4
}

/// The batch's packets; `EXACT` as for [`Batch`].
struct Packets<'a, const EXACT: bool> {
    accel: &'a Accel,
    rays: &'a [Ray],
    /// The ray of each lane (u32::MAX: padding).
    lanes: &'a [u32],
    world: &'a Soa,
    object: &'a mut Soa,
    hits: &'a mut Hits,
    alive: &'a mut Vec<u32>,
    /// All zero but while filling one group of `object`.
    one: &'a mut Vec<u32>,
}

impl<const EXACT: bool> Packets<'_, EXACT> {
    /// Fills group `g` of the object-space packet for instance `inst` with
    /// lanes `act`; false (use the world packet) for an identity instance.
    #[inline(always)]
    fn space<S: Simd>(&mut self, s: S, inst: u32, g: usize, act: u32) -> bool {
        let ai = &self.accel.instances[inst as usize];
        if ai.identity {
            return false;
        }
        self.one[g] = act;
        self.object.fill_object::<S, EXACT>(s, self.world, ai, self.one, g, g);
        self.one[g] = 0;
        true
    }

    /// The current cull distances of group `g`'s lanes.
    #[inline(always)]
    fn tcull<S: Simd>(&self, s: S, g: usize) -> S::F {
        s.load(&self.hits.tcull[g * S::LANES..])
    }

    /// Lane `i`'s closest hit so far.
    #[inline(always)]
    fn hit(&self, i: usize) -> Hit {
        let h = &self.hits;
        Hit { t: h.t[i], instance: h.inst[i], primitive: h.prim[i], u: h.u[i], v: h.v[i] }
    }

    /// What lane `i` brings to a walk it finishes alone: no work yet, and
    /// whether exact mode flagged it already (so that it is counted once).
    #[inline(always)]
    fn cost(&self, i: usize) -> RayCost {
        RayCost { uncertain: self.hits.uncertain[i], ..RayCost::default() }
    }

    /// Records what lane `i` (of `S::LANES`-wide groups) found alone.
    #[inline(always)]
    fn finished(&mut self, lanes: usize, i: usize, hit: Hit, found: bool, cost: RayCost) {
        let h = &mut *self.hits;
        if found {
            h.occluded[i] = true;
            self.alive[i / lanes] &= !(1 << (i % lanes));
        } else if hit.t != h.t[i] || hit.instance != h.inst[i] || hit.primitive != h.prim[i] {
            (h.t[i], h.inst[i], h.prim[i], h.u[i], h.v[i]) = (hit.t, hit.instance, hit.primitive, hit.u, hit.v);
            h.tcull[i] = super::pad_up(hit.t) + self.world.lane(Row::Slack, i);
        }
        h.uncertain[i] = cost.uncertain;
        if h.track {
            h.nodes[i] += cost.nodes;
            h.tris[i] += cost.triangles;
        }
    }
}

/// The TLAS level of group `g`'s walk: leaves are instances.
struct TlasLevel<'p, 'a, const EXACT: bool> {
    p: &'p mut Packets<'a, EXACT>,
    g: usize,
    any: bool,
}

impl<S: Simd, const EXACT: bool> PacketVisit<S> for TlasLevel<'_, '_, EXACT> {
    const ORDERED: bool = true;

    #[inline(always)]
    fn tcull(&self, s: S) -> S::F {
        self.p.tcull(s, self.g)
    }

    #[inline(always)]
    fn alive(&self) -> u32 {
        self.p.alive[self.g]
    }

    #[inline(always)]
    fn test(&self, s: S, lo: [f32; 3], hi: [f32; 3], tcull: S::F) -> (S::M, S::F) {
        let w = self.p.world.group(s, self.g);
        slab_group_box(s, &w, lo, hi, tcull, Some(w.get(Row::Grow)), false)
    }

    #[inline(always)]
    fn count_node(&mut self, act: u32) {
        self.p.hits.count_nodes(self.g, S::LANES, act);
    }

    #[inline(always)]
    fn leaf(&mut self, s: S, first: u32, count: u32, act: u32) -> bool {
        let accel = self.p.accel;
        for &inst in &accel.tlas.instance_ids[first as usize..(first + count) as usize] {
            let a = act & self.p.alive[self.g];
            if a == 0 {
                break;
            }
            let object = self.p.space(s, inst, self.g, a);
            let blas = &accel.blases[accel.instances[inst as usize].blas as usize];
            let mut level = BlasLevel { p: &mut *self.p, g: self.g, inst, object, any: self.any };
            walk_packet(s, &blas.wide, a, switch(S::LANES), &mut level);
        }
        self.p.alive[self.g] == 0
    }

    #[inline(always)]
    fn single(&mut self, s: S, node: ChildRef, lane: usize) -> bool {
        let i = self.g * S::LANES + lane;
        let (w, ray) = (self.p.world, &self.p.rays[self.p.lanes[i] as usize]);
        let allowance = (w.lane(Row::Grow, i), w.lane(Row::Slack, i));
        let mut hit = self.p.hit(i);
        let mut cost = self.p.cost(i);
        let found = finish_tlas(s, self.p.accel, ray, &w.pre(i), allowance, node, &mut hit, self.any, &mut cost);
        self.p.finished(S::LANES, i, hit, found, cost);
        self.p.alive[self.g] == 0
    }
}

/// The BLAS level of group `g`'s walk through instance `inst`, with the
/// object-space packet (`object`) or the world one.
struct BlasLevel<'p, 'a, const EXACT: bool> {
    p: &'p mut Packets<'a, EXACT>,
    g: usize,
    inst: u32,
    object: bool,
    any: bool,
}

impl<const EXACT: bool> BlasLevel<'_, '_, EXACT> {
    #[inline(always)]
    fn rays(&self) -> &Soa {
        if self.object {
            self.p.object
        } else {
            self.p.world
        }
    }
}

impl<S: Simd, const EXACT: bool> PacketVisit<S> for BlasLevel<'_, '_, EXACT> {
    const ORDERED: bool = true;

    #[inline(always)]
    fn tcull(&self, s: S) -> S::F {
        self.p.tcull(s, self.g)
    }

    #[inline(always)]
    fn alive(&self) -> u32 {
        self.p.alive[self.g]
    }

    #[inline(always)]
    fn test(&self, s: S, lo: [f32; 3], hi: [f32; 3], tcull: S::F) -> (S::M, S::F) {
        slab_group_box(s, &self.rays().group(s, self.g), lo, hi, tcull, None, true)
    }

    #[inline(always)]
    fn count_node(&mut self, act: u32) {
        self.p.hits.count_nodes(self.g, S::LANES, act);
    }

    #[inline(always)]
    fn leaf(&mut self, s: S, first: u32, count: u32, act: u32) -> bool {
        let (g, inst, accel) = (self.g, self.inst, self.p.accel);
        let blas = &accel.blases[accel.instances[inst as usize].blas as usize];
        let (first, count) = (first as usize, count as usize);
        let r: &Soa = if self.object { self.p.object } else { self.p.world };
        if self.any {
            let found = leaf_any::<S, EXACT>(s, r, g, act, accel, blas, first, count, self.p.hits);
            self.p.alive[g] &= !found;
            self.p.alive[g] == 0
        } else {
            leaf_closest::<S, EXACT>(s, r, g, act, accel, blas, inst, first, count, self.p.hits);
            false
        }
    }

    #[inline(always)]
    fn single(&mut self, s: S, node: ChildRef, lane: usize) -> bool {
        let i = self.g * S::LANES + lane;
        let r = self.rays();
        let (pre, slack) = (r.pre(i), r.lane(Row::Slack, i));
        let ray = &self.p.rays[self.p.lanes[i] as usize];
        let mut hit = self.p.hit(i);
        let mut cost = self.p.cost(i);
        let found = blas_below(s, self.p.accel, self.inst, ray, &pre, slack, node, &mut hit, self.any, &mut cost);
        self.p.finished(S::LANES, i, hit, found, cost);
        self.p.alive[self.g] == 0
    }
}
