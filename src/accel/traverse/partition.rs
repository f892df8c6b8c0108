//! Partition traversal for divergent rays (lecture 4, slides 27-32).
//!
//! The whole batch walks the tree together, as a list of ray indices. At
//! every node the list of the rays that entered the parent is partitioned
//! in place: the rays that enter this node are swapped to its front, and
//! only they go on. The test runs SIMD over the compacted list (`L` indices
//! at a time, ray data gathered), so the SIMD lanes stay busy however few
//! rays are left, at the price of a gather per ray and the index swaps.
//!
//! At a TLAS leaf the rays that entered it are gathered, transformed into
//! the instance's object space into a compact packet of their own, and the
//! BLAS is partition-traversed with that packet; the results are written
//! back. Leaf triangles are tested one ray at a time (few rays reach a leaf
//! together when rays diverge). Per ray every test is `single`'s, so the
//! results are identical. Occlusion: a ray drops out of the lists on its
//! first hit.

#![allow(clippy::too_many_arguments)]

use std::cell::RefCell;

use super::super::build::MAX_DEPTH;
use super::super::bvh::Node;
use super::super::triangle::intersect_doubting;
use super::lanes::{near_first, slab_gather, Hits, Row, Soa, MAX_LANES};
use super::{alpha_passes_doubting, pad_up, TraceHint};
use crate::accel::{Accel, Hit, Ray, RayCost};
use crate::exact::{settle, ClosestHit, Doubted, Settled};
use crate::simd::{dispatch, Kernel, Mask, Simd};

/// Rays partition-traversed together at most (longer batches are cut).
pub const MAX_BATCH: usize = 4096;

#[derive(Default)]
struct Scratch {
    world: Soa,
    hits: Hits,
    alive: Vec<u32>,
    idx: Vec<u32>,
    object: Soa,
    ohits: Hits,
    oalive: Vec<u32>,
    oidx: Vec<u32>,
    live: Vec<u32>,
    spill: Vec<u32>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// Closest hits of a batch.
pub fn closest_batch(accel: &Accel, hint: &TraceHint, rays: &[Ray], out: &mut [Hit], costs: Option<&mut [RayCost]>) {
    let mut costs = costs;
    for (k, (r, o)) in rays.chunks(MAX_BATCH).zip(out.chunks_mut(MAX_BATCH)).enumerate() {
        let c = costs.as_deref_mut().map(|c| &mut c[k * MAX_BATCH..k * MAX_BATCH + r.len()]);
        SCRATCH.with(|sc| {
            let sc = &mut *sc.borrow_mut();
            sc.hits.track = c.is_some() && hint.count_work;
            run(hint, accel, r, sc, false);
            let h = &sc.hits;
            for (i, o) in o.iter_mut().enumerate() {
                *o = if h.inst[i] != u32::MAX {
                    Hit { t: h.t[i], instance: h.inst[i], primitive: h.prim[i], u: h.u[i], v: h.v[i] }
                } else {
                    Hit::MISS
                };
            }
            if let Some(c) = c {
                for (i, c) in c.iter_mut().enumerate() {
                    *c = h.cost(i);
                }
            }
        });
    }
}

/// Occlusion of a batch.
pub fn occluded_batch(accel: &Accel, hint: &TraceHint, rays: &[Ray], out: &mut [bool], costs: Option<&mut [RayCost]>) {
    let mut costs = costs;
    for (k, (r, o)) in rays.chunks(MAX_BATCH).zip(out.chunks_mut(MAX_BATCH)).enumerate() {
        let c = costs.as_deref_mut().map(|c| &mut c[k * MAX_BATCH..k * MAX_BATCH + r.len()]);
        SCRATCH.with(|sc| {
            let sc = &mut *sc.borrow_mut();
            sc.hits.track = c.is_some() && hint.count_work;
            run(hint, accel, r, sc, true);
            o.copy_from_slice(&sc.hits.occluded[..r.len()]);
            if let Some(c) = c {
                for (i, c) in c.iter_mut().enumerate() {
                    let h = &sc.hits;
                    *c = h.cost(i);
                }
            }
        });
    }
}

/// Traces a batch. Exact mode is a separate compilation of the kernel
/// (`EXACT`), so that the f32 path carries none of its checks.
fn run(hint: &TraceHint, accel: &Accel, rays: &[Ray], sc: &mut Scratch, occlusion: bool) {
    if hint.exact {
        dispatch(hint.level(), Batch::<true> { accel, rays, sc, occlusion });
    } else {
        dispatch(hint.level(), Batch::<false> { accel, rays, sc, occlusion });
    }
}

/// A batch; `EXACT`: with exact mode's checks.
struct Batch<'a, const EXACT: bool> {
    accel: &'a Accel,
    rays: &'a [Ray],
    sc: &'a mut Scratch,
    occlusion: bool,
}

impl<const EXACT: bool> Kernel for Batch<'_, EXACT> {
    type Output = ();
    #[inline(always)]
    fn run<S: Simd>(self, s: S) {
        let Batch { accel, rays, sc, occlusion } = self;
        sc.world.fill_world::<S, EXACT>(s, accel, rays, None, &mut sc.alive, &mut sc.hits);
        sc.idx.clear();
        let l = S::LANES;
        for (g, &bits) in sc.alive.iter().enumerate() {
            let mut b = bits;
            while b != 0 {
                sc.idx.push((g * l + b.trailing_zeros() as usize) as u32);
                b &= b - 1;
            }
        }
        if sc.idx.is_empty() {
            return;
        }
        let mut t = Walk::<EXACT> {
            accel,
            occlusion,
            world: &sc.world,
            hits: &mut sc.hits,
            alive: &mut sc.alive,
            object: &mut sc.object,
            ohits: &mut sc.ohits,
            oalive: &mut sc.oalive,
            oidx: &mut sc.oidx,
            live: &mut sc.live,
            spill: &mut sc.spill,
        };
        match accel.lone_instance {
            Some(inst) => t.instance(s, inst, &sc.idx),
            None => t.tlas(s, &mut sc.idx),
        }
    }
}

/// A batch's walk; `EXACT` as for [`Batch`].
struct Walk<'a, const EXACT: bool> {
    accel: &'a Accel,
    occlusion: bool,
    world: &'a Soa,
    hits: &'a mut Hits,
    alive: &'a mut Vec<u32>,
    object: &'a mut Soa,
    ohits: &'a mut Hits,
    oalive: &'a mut Vec<u32>,
    oidx: &'a mut Vec<u32>,
    live: &'a mut Vec<u32>,
    spill: &'a mut Vec<u32>,
}

/// Partitions `idx[..cnt]` so the rays entering `node` come first (a
/// stable partition: rays that miss go through `spill`); returns how many
/// do. `tlas`: a TLAS node (boxes grown per ray). `alive`: rays that
/// retired (occlusion) are dropped as if they missed.
#[inline(always)]
fn partition<S: Simd>(
    s: S,
    r: &Soa,
    hits: &Hits,
    alive: Option<&[u32]>,
    tlas: bool,
    idx: &mut [u32],
    spill: &mut Vec<u32>,
    cnt: usize,
    node: &Node,
) -> usize {
    let l = S::LANES;
    if spill.len() < cnt {
        spill.resize(cnt, 0);
    }
    let (mut out, mut miss) = (0, 0);
    let mut i = 0;
    while i < cnt {
        let n = l.min(cnt - i);
        let mut chunk = [idx[i]; MAX_LANES];
        chunk[..n].copy_from_slice(&idx[i..i + n]);
        let tcull = s.gather(&hits.tcull, &chunk);
        let grow = if tlas { Some(r.gather(s, [Row::Grow], &chunk)[0]) } else { None };
        let (m, _) = slab_gather(s, r, &chunk, node, tcull, grow, !tlas);
        let mut bits = m.bits();
        if let Some(alive) = alive {
            for (k, &lane) in chunk[..n].iter().enumerate() {
                let lane = lane as usize;
                bits &= !((((alive[lane / l] >> (lane % l)) & 1) ^ 1) << k);
            }
        }
        // Branch-free: every ray is written to both places, the cursor of
        // the one it belongs to advances (`out <= i`: the chunk was read).
        for (k, &v) in chunk[..n].iter().enumerate() {
            let hit = ((bits >> k) & 1) as usize;
            idx[out] = v;
            spill[miss] = v;
            out += hit;
            miss += 1 - hit;
        }
        i += n;
    }
    idx[out..cnt].copy_from_slice(&spill[..miss]);
    out
}

impl<const EXACT: bool> Walk<'_, EXACT> {
    #[inline(always)]
    fn tlas<S: Simd>(&mut self, s: S, idx: &mut [u32]) {
        let accel = self.accel;
        let nodes = &accel.tlas.nodes;
        if nodes.is_empty() {
            return;
        }
        let mut stack = [(0u32, 0u32); MAX_DEPTH + 1];
        stack[0] = (0, idx.len() as u32);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (ni, cnt) = stack[sp];
            let node = &nodes[ni as usize];
            let alive = if self.occlusion { Some(&self.alive[..]) } else { None };
            let c = partition(s, self.world, self.hits, alive, true, idx, self.spill, cnt as usize, node);
            if c == 0 {
                continue;
            }
            self.hits.count_nodes_of(&idx[..c]);
            if node.is_leaf() {
                let first = node.left_first as usize;
                for &inst in &accel.tlas.instance_ids[first..first + node.count as usize] {
                    self.instance(s, inst, &idx[..c]);
                }
                if self.occlusion && self.alive.iter().all(|&b| b == 0) {
                    return;
                }
            } else {
                let w = self.world;
                let i0 = idx[0] as usize;
                let dir = glam::Vec3::new(w.lane(Row::Dx, i0), w.lane(Row::Dy, i0), w.lane(Row::Dz, i0));
                let (near, far) = near_first(nodes, node.left_first, dir);
                stack[sp] = (far, c as u32);
                stack[sp + 1] = (near, c as u32);
                sp += 2;
            }
        }
    }

    /// Traces the world lanes `lanes` through instance `inst`: gathered into
    /// a compact object-space packet, partition-traversed, written back.
    #[inline(always)]
    fn instance<S: Simd>(&mut self, s: S, inst: u32, lanes: &[u32]) {
        let accel = self.accel;
        let ai = &accel.instances[inst as usize];
        let blas = &accel.blases[ai.blas as usize];
        if blas.nodes.is_empty() {
            return;
        }
        let l = S::LANES;
        let mut live = std::mem::take(self.live);
        live.clear();
        // Occluded rays (by an earlier instance) take no further part.
        live.extend(lanes.iter().copied().filter(|&i| self.alive[i as usize / l] & (1 << (i as usize % l)) != 0));
        let lanes = &live[..];
        let n = lanes.len();
        if n == 0 {
            *self.live = live;
            return;
        }
        self.object.fill_gathered::<S, EXACT>(s, self.world, ai, lanes);
        let h = &mut *self.ohits;
        h.track = self.hits.track;
        h.resize(self.object.capacity());
        self.oalive.clear();
        self.oalive.resize(self.object.group_capacity(), 0);
        self.oidx.clear();
        for (j, &i) in lanes.iter().enumerate() {
            let i = i as usize;
            (h.t[j], h.tcull[j], h.u[j], h.v[j]) = (self.hits.t[i], self.hits.tcull[i], self.hits.u[i], self.hits.v[i]);
            (h.inst[j], h.prim[j], h.occluded[j], h.uncertain[j]) =
                (self.hits.inst[i], self.hits.prim[i], false, self.hits.uncertain[i]);
            if h.track {
                (h.nodes[j], h.tris[j]) = (0, 0);
            }
            self.oalive[j / l] |= 1 << (j % l);
            self.oidx.push(j as u32);
        }
        let mut oidx = std::mem::take(self.oidx);
        self.blas(s, inst, &mut oidx[..n]);
        *self.oidx = oidx;
        let h = &*self.ohits;
        for (j, &i) in lanes.iter().enumerate() {
            let i = i as usize;
            if self.occlusion {
                if h.occluded[j] {
                    self.hits.occluded[i] = true;
                    self.alive[i / l] &= !(1 << (i % l));
                }
            } else {
                (self.hits.t[i], self.hits.tcull[i], self.hits.u[i], self.hits.v[i]) =
                    (h.t[j], h.tcull[j], h.u[j], h.v[j]);
                (self.hits.inst[i], self.hits.prim[i]) = (h.inst[j], h.prim[j]);
            }
            self.hits.uncertain[i] = h.uncertain[j];
            if h.track {
                self.hits.nodes[i] += h.nodes[j];
                self.hits.tris[i] += h.tris[j];
            }
        }
        *self.live = live;
    }

    #[inline(always)]
    fn blas<S: Simd>(&mut self, s: S, inst: u32, idx: &mut [u32]) {
        let accel = self.accel;
        let blas = &accel.blases[accel.instances[inst as usize].blas as usize];
        let nodes = &blas.nodes;
        let r: &Soa = self.object;
        let mut remaining = idx.len();
        let mut stack = [(0u32, 0u32); MAX_DEPTH + 1];
        stack[0] = (0, idx.len() as u32);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (ni, cnt) = stack[sp];
            let node = &nodes[ni as usize];
            let alive = if self.occlusion { Some(&self.oalive[..]) } else { None };
            let c = partition(s, r, self.ohits, alive, false, idx, self.spill, cnt as usize, node);
            if c == 0 {
                continue;
            }
            self.ohits.count_nodes_of(&idx[..c]);
            if node.is_leaf() {
                let (first, count) = (node.left_first as usize, node.count as usize);
                let h = &mut *self.ohits;
                for &j in &idx[..c] {
                    let j = j as usize;
                    let pre = r.pre(j);
                    if h.track {
                        h.tris[j] += count as u32;
                    }
                    for i in first..first + count {
                        let [a, b, cc] = blas.triangles[i];
                        let tmax = if self.occlusion { pre.tmax } else { h.t[j] };
                        let mut doubt = false;
                        let mut found = intersect_doubting(&pre, a, b, cc, tmax, &mut doubt);
                        // Exact mode: the f64 verdict takes the hit whatever its f32 t says.
                        let mut force = false;
                        if EXACT && doubt && !h.uncertain[j] {
                            let tri = [a, b, cc];
                            let doubted = Doubted {
                                tri: &tri,
                                instance: inst,
                                primitive: blas.primitive_ids[i],
                                f32_hit: found.map(|f| f.t),
                            };
                            let closest = (!self.occlusion && h.inst[j] != u32::MAX).then(|| ClosestHit {
                                accel,
                                instance: h.inst[j],
                                primitive: h.prim[j],
                                t: tmax,
                            });
                            match settle(&r.space, &r.world_rays[j], tmax, &doubted, closest.as_ref(), &|| pre) {
                                Settled::Stands => {}
                                Settled::Skip => found = None,
                                Settled::Take(hit) => (found, force) = (Some(hit), true),
                                Settled::Retrace => h.uncertain[j] = true,
                            }
                        }
                        if self.occlusion {
                            if let Some(t) = found {
                                let doubt = EXACT.then_some(&mut h.uncertain[j]);
                                if alpha_passes_doubting(accel, blas, i, t.u, t.v, doubt) {
                                    h.occluded[j] = true;
                                    self.oalive[j / S::LANES] &= !(1 << (j % S::LANES));
                                    remaining -= 1;
                                    break;
                                }
                            }
                        } else if let Some(t) = found {
                            let prim = blas.primitive_ids[i];
                            let key = ((inst as u64) << 32) | prim as u64;
                            let old = ((h.inst[j] as u64) << 32) | h.prim[j] as u64;
                            let beats = force || t.t < h.t[j] || (t.t == h.t[j] && key < old);
                            let doubt = EXACT.then_some(&mut h.uncertain[j]);
                            if beats && alpha_passes_doubting(accel, blas, i, t.u, t.v, doubt) {
                                (h.t[j], h.u[j], h.v[j], h.inst[j], h.prim[j]) = (t.t, t.u, t.v, inst, prim);
                                h.tcull[j] = pad_up(t.t) + r.lane(Row::Slack, j);
                            }
                        }
                    }
                }
                if self.occlusion && remaining == 0 {
                    return;
                }
            } else {
                let i0 = idx[0] as usize;
                let dir = glam::Vec3::new(r.lane(Row::Dx, i0), r.lane(Row::Dy, i0), r.lane(Row::Dz, i0));
                let (near, far) = near_first(nodes, node.left_first, dir);
                stack[sp] = (far, c as u32);
                stack[sp + 1] = (near, c as u32);
                sp += 2;
            }
        }
    }
}
