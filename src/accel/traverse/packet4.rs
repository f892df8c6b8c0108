//! Packet traversal (Wald, Slusallek, Benthin, Wagner 2001, "Interactive
//! Rendering with Coherent Ray Tracing"; lecture 4, slides 13-17): the rays
//! of one SIMD register traverse together. At each node all lanes are
//! tested at once; the packet descends if any active lane enters the box,
//! with the active mask narrowed to the lanes that do; at a leaf the
//! triangles are tested against the active lanes.
//!
//! Packets are 2x2 pixels (4 lanes, SSE4.1) for screen tiles, else 4
//! consecutive rays. With a wider [`TraceHint::simd`] level the packets are
//! that wide (AVX2: 4x2 = 8 rays, AVX-512: 4x4 = 16). Per lane the work is
//! exactly `single`'s: a lane visits a node only when its own slab test
//! enters it, with its own cull distance, so results are identical.
//! Occlusion: lanes retire on their first hit, the packet when all have.

#![allow(clippy::too_many_arguments)]

use std::cell::RefCell;

use super::super::build::MAX_DEPTH;
use super::lanes::{leaf_any, leaf_closest, slab_group, Hits, Soa, MAX_LANES};
use super::order::Order;
use super::TraceHint;
use crate::accel::{Accel, Hit, Ray, RayCost};
use crate::simd::{dispatch, Float, Kernel, Level, Mask, Simd};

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

/// The instruction set (and so the packet width) `hint` asks for: 4 lanes
/// unless a level is given explicitly.
fn level(hint: &TraceHint) -> Level {
    match hint.simd {
        Some(l) => l,
        None => Level::at_most(4),
    }
}

/// Closest hits of a batch, packet by packet.
pub fn closest_batch(accel: &Accel, hint: &TraceHint, rays: &[Ray], out: &mut [Hit], costs: Option<&mut [RayCost]>) {
    SCRATCH.with(|sc| {
        let sc = &mut *sc.borrow_mut();
        sc.hits.track = costs.is_some();
        dispatch(level(hint), Batch { accel, hint, rays, sc, occlusion: false });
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
                c[ri] = RayCost { nodes: h.nodes[lane], triangles: h.tris[lane] };
            }
        }
    })
}

/// Occlusion of a batch, packet by packet.
pub fn occluded_batch(accel: &Accel, hint: &TraceHint, rays: &[Ray], out: &mut [bool], costs: Option<&mut [RayCost]>) {
    SCRATCH.with(|sc| {
        let sc = &mut *sc.borrow_mut();
        sc.hits.track = costs.is_some();
        dispatch(level(hint), Batch { accel, hint, rays, sc, occlusion: true });
        let h = &sc.hits;
        let mut costs = costs;
        for (lane, &ri) in sc.padded.iter().enumerate() {
            if ri == u32::MAX {
                continue;
            }
            out[ri as usize] = h.occluded[lane];
            if let Some(c) = costs.as_deref_mut() {
                c[ri as usize] = RayCost { nodes: h.nodes[lane], triangles: h.tris[lane] };
            }
        }
    })
}

struct Batch<'a> {
    accel: &'a Accel,
    hint: &'a TraceHint,
    rays: &'a [Ray],
    sc: &'a mut Scratch,
    occlusion: bool,
}

impl Kernel for Batch<'_> {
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
        sc.world.fill_world(s, accel, rays, Some(&sc.padded), &mut sc.alive, &mut sc.hits);
        sc.one.clear();
        sc.one.resize(sc.alive.len(), 0);
        let mut p = Packets {
            accel,
            world: &sc.world,
            object: &mut sc.object,
            hits: &mut sc.hits,
            alive: &mut sc.alive,
            one: &mut sc.one,
        };
        for g in 0..sc.world.groups() {
            if p.alive[g] == 0 {
                continue;
            }
            if occlusion {
                p.occluded(s, g);
            } else {
                p.closest(s, g);
            }
        }
    }
}

struct Packets<'a> {
    accel: &'a Accel,
    world: &'a Soa,
    object: &'a mut Soa,
    hits: &'a mut Hits,
    alive: &'a mut Vec<u32>,
    /// All zero but while filling one group of `object`.
    one: &'a mut Vec<u32>,
}

/// Per-lane entry distances of a pushed node (NaN: the lane did not enter).
type Entry = [f32; MAX_LANES];

impl Packets<'_> {
    /// The lanes of group `g` among `mask` entering `node`, with their entry
    /// distances (NaN elsewhere). `tlas`: world boxes grown per lane.
    #[inline(always)]
    fn test<S: Simd>(&self, s: S, r: &Soa, g: usize, node: &crate::accel::Node, mask: u32, tlas: bool) -> (u32, S::F) {
        let b = g * S::LANES;
        let grow = if tlas { Some(s.load(&self.world.grow[b..])) } else { None };
        let tcull = s.load(&self.hits.tcull[b..]) + s.load(&self.world.slack[b..]);
        let (m, tn) = slab_group(s, r, g, node, &r.tmin_box, tcull, grow, !tlas);
        let bits = m.bits() & mask;
        // NaN, not +inf, for lanes that did not enter: `still` must never
        // pass them (a lane with no hit yet has a cull distance of +inf).
        (bits, S::F::select(s.mask(bits), tn, s.splat(f32::NAN)))
    }

    /// The lanes of `entry` whose entry distance is within their current
    /// cull distance (`single`'s check when it pops a node).
    #[inline(always)]
    fn still<S: Simd>(&self, s: S, g: usize, entry: S::F) -> u32 {
        let b = g * S::LANES;
        let tcull = s.load(&self.hits.tcull[b..]) + s.load(&self.world.slack[b..]);
        entry.le(tcull).bits() & self.alive[g]
    }

    /// Fills group `g` of the object-space packet for instance `inst` with
    /// lanes `act`; false (use the world packet) for an identity instance.
    #[inline(always)]
    fn space<S: Simd>(&mut self, s: S, inst: u32, g: usize, act: u32) -> bool {
        let ai = &self.accel.instances[inst as usize];
        if ai.identity {
            return false;
        }
        self.one[g] = act;
        self.object.fill_object(s, self.world, ai, self.one, g, g);
        self.one[g] = 0;
        true
    }

    #[inline(always)]
    fn closest<S: Simd>(&mut self, s: S, g: usize) {
        let accel = self.accel;
        if let Some(inst) = accel.lone_instance {
            self.blas_closest(s, inst, g, self.alive[g], false);
            return;
        }
        let nodes = &accel.tlas.nodes;
        if nodes.is_empty() {
            return;
        }
        let world = self.world;
        let mut stack: [(u32, Entry); MAX_DEPTH + 1] = [(0, [0.0; MAX_LANES]); MAX_DEPTH + 1];
        let mut sp = 0;
        let (m, mut entry) = self.test(s, world, g, &nodes[0], self.alive[g], true);
        if m == 0 {
            return;
        }
        let mut node = 0u32;
        loop {
            let act = self.still(s, g, entry);
            if act != 0 {
                let n = &nodes[node as usize];
                self.hits.count_nodes(g, S::LANES, act);
                if n.is_leaf() {
                    let first = n.left_first as usize;
                    for &inst in &accel.tlas.instance_ids[first..first + n.count as usize] {
                        let obj = self.space(s, inst, g, act);
                        self.blas_closest(s, inst, g, act, obj);
                    }
                } else {
                    let (l, r) = (n.left_first, n.left_first + 1);
                    let (ml, tl) = self.test(s, world, g, &nodes[l as usize], act, true);
                    let (mr, tr) = self.test(s, world, g, &nodes[r as usize], act, true);
                    if let Some((near, tn, far, tf)) = order(s, l, ml, tl, r, mr, tr) {
                        if let Some(tf) = tf {
                            tf.store(&mut stack[sp].1);
                            stack[sp].0 = far;
                            sp += 1;
                        }
                        node = near;
                        entry = tn;
                        continue;
                    }
                }
            }
            if sp == 0 {
                return;
            }
            sp -= 1;
            node = stack[sp].0;
            entry = s.load(&stack[sp].1);
        }
    }

    #[inline(always)]
    fn blas_closest<S: Simd>(&mut self, s: S, inst: u32, g: usize, act: u32, obj: bool) {
        let accel = self.accel;
        let blas = &accel.blases[accel.instances[inst as usize].blas as usize];
        let nodes = &blas.nodes;
        if nodes.is_empty() {
            return;
        }
        let mut stack: [(u32, Entry); MAX_DEPTH + 1] = [(0, [0.0; MAX_LANES]); MAX_DEPTH + 1];
        let mut sp = 0;
        let r: &Soa = if obj { self.object } else { self.world };
        let (m, mut entry) = self.test(s, r, g, &nodes[0], act, false);
        if m == 0 {
            return;
        }
        let mut node = 0u32;
        loop {
            let a = self.still(s, g, entry) & act;
            if a != 0 {
                let n = &nodes[node as usize];
                self.hits.count_nodes(g, S::LANES, a);
                if n.is_leaf() {
                    leaf_closest(s, r, g, a, accel, blas, inst, n.left_first as usize, n.count as usize, self.hits);
                } else {
                    let (l, rr) = (n.left_first, n.left_first + 1);
                    let (ml, tl) = self.test(s, r, g, &nodes[l as usize], a, false);
                    let (mr, tr) = self.test(s, r, g, &nodes[rr as usize], a, false);
                    if let Some((near, tn, far, tf)) = order(s, l, ml, tl, rr, mr, tr) {
                        if let Some(tf) = tf {
                            tf.store(&mut stack[sp].1);
                            stack[sp].0 = far;
                            sp += 1;
                        }
                        node = near;
                        entry = tn;
                        continue;
                    }
                }
            }
            if sp == 0 {
                return;
            }
            sp -= 1;
            node = stack[sp].0;
            entry = s.load(&stack[sp].1);
        }
    }

    #[inline(always)]
    fn occluded<S: Simd>(&mut self, s: S, g: usize) {
        let accel = self.accel;
        if let Some(inst) = accel.lone_instance {
            self.blas_any(s, inst, g, false);
            return;
        }
        let nodes = &accel.tlas.nodes;
        if nodes.is_empty() {
            return;
        }
        let world = self.world;
        let mut stack = [(0u32, 0u32); MAX_DEPTH + 1];
        let (m, _) = self.test(s, world, g, &nodes[0], self.alive[g], true);
        if m == 0 {
            return;
        }
        stack[0] = (0, m);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (ni, mask) = stack[sp];
            let act = mask & self.alive[g];
            if act == 0 {
                continue;
            }
            let n = &nodes[ni as usize];
            self.hits.count_nodes(g, S::LANES, act);
            if n.is_leaf() {
                let first = n.left_first as usize;
                for &inst in &accel.tlas.instance_ids[first..first + n.count as usize] {
                    let a = act & self.alive[g];
                    if a == 0 {
                        return;
                    }
                    let obj = self.space(s, inst, g, a);
                    self.blas_any_masked(s, inst, g, a, obj);
                }
            } else {
                let (l, r) = (n.left_first, n.left_first + 1);
                let (mr, _) = self.test(s, world, g, &nodes[r as usize], act, true);
                let (ml, _) = self.test(s, world, g, &nodes[l as usize], act, true);
                if mr != 0 {
                    stack[sp] = (r, mr);
                    sp += 1;
                }
                if ml != 0 {
                    stack[sp] = (l, ml);
                    sp += 1;
                }
            }
        }
    }

    #[inline(always)]
    fn blas_any<S: Simd>(&mut self, s: S, inst: u32, g: usize, obj: bool) {
        let a = self.alive[g];
        self.blas_any_masked(s, inst, g, a, obj);
    }

    #[inline(always)]
    fn blas_any_masked<S: Simd>(&mut self, s: S, inst: u32, g: usize, act: u32, obj: bool) {
        let accel = self.accel;
        let blas = &accel.blases[accel.instances[inst as usize].blas as usize];
        let nodes = &blas.nodes;
        if nodes.is_empty() {
            return;
        }
        let r: &Soa = if obj { self.object } else { self.world };
        let mut stack = [(0u32, 0u32); MAX_DEPTH + 1];
        let (m, _) = self.test(s, r, g, &nodes[0], act, false);
        if m == 0 {
            return;
        }
        stack[0] = (0, m);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (ni, mask) = stack[sp];
            let a = mask & self.alive[g];
            if a == 0 {
                continue;
            }
            let n = &nodes[ni as usize];
            self.hits.count_nodes(g, S::LANES, a);
            if n.is_leaf() {
                let found = leaf_any(s, r, g, a, accel, blas, n.left_first as usize, n.count as usize, self.hits);
                if found != 0 {
                    self.alive[g] &= !found;
                    if self.alive[g] == 0 {
                        return;
                    }
                }
            } else {
                let (l, rr) = (n.left_first, n.left_first + 1);
                let (mr, _) = self.test(s, r, g, &nodes[rr as usize], a, false);
                let (ml, _) = self.test(s, r, g, &nodes[l as usize], a, false);
                if mr != 0 {
                    stack[sp] = (rr, mr);
                    sp += 1;
                }
                if ml != 0 {
                    stack[sp] = (l, ml);
                    sp += 1;
                }
            }
        }
    }
}

/// (near child, its entries, far child, its entries when it is entered).
type Visit<S> = (u32, <S as Simd>::F, u32, Option<<S as Simd>::F>);

/// Which child to visit first: the one the first lane entering both enters
/// sooner. Returns (near, its entries, far, its entries if it is entered).
#[inline(always)]
fn order<S: Simd>(s: S, l: u32, ml: u32, tl: S::F, r: u32, mr: u32, tr: S::F) -> Option<Visit<S>> {
    let _ = s;
    match (ml != 0, mr != 0) {
        (true, true) => {
            let both = ml & mr;
            let right_first = if both != 0 {
                let k = both.trailing_zeros() as usize;
                tr.to_array()[k] < tl.to_array()[k]
            } else {
                ml.trailing_zeros() > mr.trailing_zeros()
            };
            if right_first {
                Some((r, tr, l, Some(tl)))
            } else {
                Some((l, tl, r, Some(tr)))
            }
        }
        (true, false) => Some((l, tl, r, None)),
        (false, true) => Some((r, tr, l, None)),
        (false, false) => None,
    }
}
