//! How a batch is cut into packets and in which order the rays of a packet
//! are numbered (lecture 4, slides 24-26).
//!
//! - A batch that is a screen tile (the hint gives its width) is cut into
//!   square blocks of `side x side` pixels; inside a block the rays are
//!   numbered row by row, quadrant by quadrant, or in Morton (Z) order.
//! - Shadow rays come compacted in pixel order, one per light per hit, the
//!   lights interleaved. They are first split by light: rays whose segments
//!   end at (nearly) the same point (a point light) or that share a
//!   direction (a directional light) form a cluster, kept in pixel order,
//!   and each cluster is cut into packets of nearly equal size.
//! - Anything else is cut into consecutive packets.

use glam::Vec3;

use super::TraceHint;
use super::{RayKind, RayOrder};
use crate::accel::Ray;

/// At most this many clusters are made; further rays go to one last cluster.
const MAX_CLUSTERS: usize = 8;

/// A batch's processing order: `order[i]` is the ray traced as the i-th,
/// and `packets` are ranges of `order`.
#[derive(Default)]
pub struct Order {
    pub order: Vec<u32>,
    pub packets: Vec<(usize, usize)>,
    /// The last tile layout built and its key: in `order` and `packets`
    /// (`tile_in_use`), or kept here while other batches use them. A
    /// renderer alternates tiles of one size with their shadow batches, so
    /// each tile after the first reuses the layout instead of sorting again.
    tile: TileLayout,
    tile_in_use: bool,
    cluster_of: Vec<u8>,
    /// Shadow clustering's representatives: an end point with its squared
    /// tolerance, or a unit direction (kept, so a batch allocates nothing).
    reps: Vec<(bool, Vec3, f32)>,
    keys: Vec<(u32, u32)>,
}

/// A tile layout ([`Order::build_blocks`]) kept for reuse.
#[derive(Default)]
struct TileLayout {
    /// (tile width, rays, block w, block h, order, packet size limit).
    key: Option<(usize, usize, usize, usize, RayOrder, usize)>,
    order: Vec<u32>,
    packets: Vec<(usize, usize)>,
}

impl Order {
    /// Packets of at most `max` rays (ranged: one block each).
    pub fn build(&mut self, rays: &[Ray], hint: &TraceHint, max: usize) {
        let side = hint.packet_side();
        self.build_blocks(rays, hint, side, side, max);
    }

    /// As `build`, with screen tiles cut into `bw x bh` blocks.
    pub fn build_blocks(&mut self, rays: &[Ray], hint: &TraceHint, bw: usize, bh: usize, max: usize) {
        let n = rays.len();
        let w = hint.tile_width as usize;
        let max = max.max(1);
        if w > 0 && n > 0 && n.is_multiple_of(w) {
            let key = (w, n, bw, bh, hint.ray_order, max);
            self.use_tile_layout(true);
            if self.tile.key != Some(key) {
                self.tile_layout(w, n / w, bw, bh, hint.ray_order, max);
                self.tile.key = Some(key);
            }
            return;
        }
        self.use_tile_layout(false);
        self.order.clear();
        self.packets.clear();
        if hint.kind == Some(RayKind::Shadow) && self.cluster(rays) {
            self.limit(max);
            return;
        }
        self.order.extend(0..n as u32);
        chunk(&mut self.packets, 0, n, max);
    }

    /// Puts the kept tile layout into `order` and `packets` (`on`), or
    /// moves it out of them so that another batch can use them.
    fn use_tile_layout(&mut self, on: bool) {
        if self.tile_in_use != on {
            std::mem::swap(&mut self.order, &mut self.tile.order);
            std::mem::swap(&mut self.packets, &mut self.tile.packets);
            self.tile_in_use = on;
        }
    }

    fn tile_layout(&mut self, w: usize, h: usize, bw: usize, bh: usize, ord: RayOrder, max: usize) {
        self.order.clear();
        self.packets.clear();
        for by in (0..h).step_by(bh) {
            for bx in (0..w).step_by(bw) {
                let (cw, ch) = (bw.min(w - bx), bh.min(h - by));
                self.keys.clear();
                for y in 0..ch {
                    for x in 0..cw {
                        let k = match ord {
                            RayOrder::RowMajor => (y * cw + x) as u32,
                            RayOrder::Quadrant => {
                                let q = usize::from(y >= ch.div_ceil(2)) * 2 + usize::from(x >= cw.div_ceil(2));
                                ((q << 16) | (y << 8) | x) as u32
                            }
                            RayOrder::Morton => morton(x as u32, y as u32),
                        };
                        self.keys.push((k, ((by + y) * w + bx + x) as u32));
                    }
                }
                self.keys.sort_unstable();
                let start = self.order.len();
                self.order.extend(self.keys.iter().map(|&(_, i)| i));
                chunk(&mut self.packets, start, self.order.len(), max);
            }
        }
    }

    /// Splits shadow rays by light; false (nothing done) when no cluster
    /// gathers more than one ray in eight. Distances and angles are
    /// compared squared (no square root per ray and representative).
    fn cluster(&mut self, rays: &[Ray]) -> bool {
        let reps = &mut self.reps;
        reps.clear();
        self.cluster_of.clear();
        let mut counts = [0usize; MAX_CLUSTERS + 1];
        const COS2: f32 = 0.99999 * 0.99999;
        for r in rays {
            let c = if !r.is_valid() {
                MAX_CLUSTERS
            } else if r.tmax.is_finite() {
                // Within 1e-3 of the segment's length of the representative's
                // end point (or of its own tolerance, whichever is larger).
                let e = r.origin + r.dir * r.tmax;
                let span = r.tmax - r.tmin.max(0.0);
                let tol2 = (1e-6 * r.dir.length_squared() * span * span).max(1e-18);
                let found = reps.iter().position(|&(point, p, t2)| point && (e - p).length_squared() <= tol2.max(t2));
                match found {
                    Some(c) => c,
                    None if reps.len() < MAX_CLUSTERS && e.is_finite() => {
                        reps.push((true, e, tol2));
                        reps.len() - 1
                    }
                    None => MAX_CLUSTERS,
                }
            } else {
                // Within 0.99999 in cosine of the representative's direction.
                let (d, d2) = (r.dir, r.dir.length_squared());
                let near = |p: Vec3| {
                    let c = d.dot(p);
                    c > 0.0 && c * c >= COS2 * d2
                };
                match reps.iter().position(|&(point, p, _)| !point && near(p)) {
                    Some(c) => c,
                    None if reps.len() < MAX_CLUSTERS && d2 > 0.0 => {
                        reps.push((false, d / d2.sqrt(), 0.0));
                        reps.len() - 1
                    }
                    None => MAX_CLUSTERS,
                }
            };
            counts[c] += 1;
            self.cluster_of.push(c as u8);
        }
        if counts[..MAX_CLUSTERS].iter().all(|&c| c * 8 < rays.len().max(8)) {
            return false;
        }
        // One scatter pass: each cluster's rays in pixel order, clusters in
        // representative order, the unclustered last.
        let mut next = [0usize; MAX_CLUSTERS + 1];
        let mut start = 0;
        for (c, &count) in counts.iter().enumerate() {
            next[c] = start;
            if count > 0 {
                self.packets.push((start, start + count));
            }
            start += count;
        }
        self.order.resize(rays.len(), 0);
        for (i, &c) in self.cluster_of.iter().enumerate() {
            self.order[next[c as usize]] = i as u32;
            next[c as usize] += 1;
        }
        true
    }

    /// Re-cuts packets longer than `max` into nearly equal parts.
    pub fn limit(&mut self, max: usize) {
        if self.packets.iter().all(|&(a, b)| b - a <= max) {
            return;
        }
        let old = std::mem::take(&mut self.packets);
        for (a, b) in old {
            chunk(&mut self.packets, a, b, max);
        }
    }
}

/// Cuts `a..b` into ceil((b - a) / max) nearly equal ranges.
fn chunk(out: &mut Vec<(usize, usize)>, a: usize, b: usize, max: usize) {
    let n = b - a;
    if n == 0 {
        return;
    }
    let parts = n.div_ceil(max);
    let base = n / parts;
    let extra = n % parts;
    let mut s = a;
    for p in 0..parts {
        let len = base + usize::from(p < extra);
        out.push((s, s + len));
        s += len;
    }
}

/// Interleaves the bits of x and y (x in the even bits).
pub fn morton(x: u32, y: u32) -> u32 {
    fn spread(mut v: u32) -> u32 {
        v &= 0xffff;
        v = (v | (v << 8)) & 0x00ff_00ff;
        v = (v | (v << 4)) & 0x0f0f_0f0f;
        v = (v | (v << 2)) & 0x3333_3333;
        v = (v | (v << 1)) & 0x5555_5555;
        v
    }
    spread(x) | (spread(y) << 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tile_orders_are_permutations_in_blocks() {
        let rays = vec![Ray::new(Vec3::ZERO, Vec3::X, 0.0, 1.0); 20 * 12];
        for ord in RayOrder::ALL {
            let hint = TraceHint { tile_width: 20, ray_order: ord, packet_size: 8, ..TraceHint::default() };
            let mut o = Order::default();
            o.build(&rays, &hint, 64);
            let mut seen = o.order.clone();
            seen.sort_unstable();
            assert_eq!(seen, (0..240).collect::<Vec<u32>>(), "{ord:?}");
            // 3 x 2 blocks of at most 8 x 8.
            assert_eq!(o.packets.len(), 6, "{ord:?}");
            assert!(o.packets.iter().all(|&(a, b)| b - a <= 64));
        }
        assert_eq!(morton(3, 5), 0b100111);
    }

    #[test]
    fn a_tile_layout_is_kept_across_other_batches() {
        let tile = vec![Ray::new(Vec3::ZERO, Vec3::X, 0.0, 1.0); 16 * 16];
        let hint = TraceHint { tile_width: 16, ray_order: RayOrder::Morton, packet_size: 8, ..TraceHint::default() };
        let shadow: Vec<Ray> = (0..40).map(|i| Ray::new(Vec3::splat(i as f32), Vec3::Y, 0.0, 2.0)).collect();
        let shadow_hint = TraceHint { kind: Some(RayKind::Shadow), ..TraceHint::default() };
        let fresh = |max| {
            let mut o = Order::default();
            o.build(&tile, &hint, max);
            (o.order, o.packets)
        };
        let mut o = Order::default();
        for max in [64, 64, 32, 64] {
            o.build(&tile, &hint, max);
            assert_eq!((o.order.clone(), o.packets.clone()), fresh(max), "tile, max {max}");
            assert_eq!(o.tile.key, Some((16, 256, 8, 8, RayOrder::Morton, max)));
            o.build(&shadow, &shadow_hint, 16);
            assert_eq!(o.order, (0..40).collect::<Vec<u32>>());
            assert_eq!(o.packets, vec![(0, 14), (14, 27), (27, 40)]);
        }
    }

    #[test]
    fn shadow_rays_split_by_light() {
        let light = Vec3::new(0.0, 5.0, 0.0);
        let sun = Vec3::new(0.3, 1.0, 0.2).normalize();
        let mut rays = Vec::new();
        for i in 0..100 {
            let o = Vec3::new(i as f32 * 0.1, 0.0, 0.0);
            let to = light - o;
            rays.push(Ray::new(o, to / to.length(), 0.0, to.length()));
            rays.push(Ray::new(o, sun, 0.0, f32::INFINITY));
        }
        let hint = TraceHint { kind: Some(RayKind::Shadow), ..TraceHint::default() };
        let mut o = Order::default();
        o.build(&rays, &hint, 256);
        assert_eq!(o.packets, vec![(0, 100), (100, 200)]);
        o.build(&rays, &hint, 64);
        assert_eq!(o.packets, vec![(0, 50), (50, 100), (100, 150), (150, 200)]);
        assert!(o.order[..100].iter().all(|&i| i % 2 == 0));

        // Ten point lights: light 0 behind every even ray, lights 1-9 in turn
        // behind the odd ones. Lights 0-7 get a cluster each (in the order
        // they first appear), the rays of lights 8 and 9 share the overflow
        // cluster; every cluster keeps pixel order.
        let light_of = |i: usize| if i.is_multiple_of(2) { 0 } else { (i / 2) % 9 + 1 };
        let rays: Vec<Ray> = (0..180)
            .map(|i| {
                let o = Vec3::new(i as f32 * 0.01, 0.0, 0.0);
                let to = Vec3::new(light_of(i) as f32 * 3.0, 5.0, 0.0) - o;
                Ray::new(o, to / to.length(), 0.0, to.length())
            })
            .collect();
        o.build(&rays, &hint, 256);
        let sizes = [90, 10, 10, 10, 10, 10, 10, 10, 20];
        let mut start = 0;
        for (c, &n) in sizes.iter().enumerate() {
            assert_eq!(o.packets[c], (start, start + n), "cluster {c}");
            let want: Vec<u32> = (0..180)
                .filter(|&i| if c < 8 { light_of(i) == c } else { light_of(i) >= 8 })
                .map(|i| i as u32)
                .collect();
            assert_eq!(o.order[start..start + n], want[..], "cluster {c}");
            start += n;
        }
        assert_eq!(o.packets.len(), sizes.len());
    }
}
