//! The tile renderer: rayon over bands of tiles; per tile, primary rays are
//! traced as one batch, shaded, and the shadow and secondary rays they
//! spawn are traced batch by batch (a small wavefront per tile).

use std::cell::RefCell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use glam::Vec3;
use rayon::prelude::*;

use super::cone::Cone;
use super::plan::{is_possible_mirror, RenderPlan};
use super::settings::{DebugView, Mode, RayKind, RenderSettings};
use super::shade;
use super::tile_cull::TilePyramid;
use super::{Frame, RenderStats, World};
use crate::accel::traverse::{trace_closest_hinted, trace_occluded_hinted, TraceHint};
use crate::accel::{Accel, Hit, Ray, RayCost};
use crate::geom::Aabb;
use crate::scene::camera::RayBasis;
use crate::scene::{Camera, Light, HEADLIGHT_NAME};

/// Paths whose weight falls below this spawn no further rays.
const MIN_WEIGHT: f32 = 1e-3;

/// Who answers the renderer's ray queries: the traversal over `Accel`
/// (every frame), or the f64 reference (`reference::render`), so that both
/// images come from one shading code.
pub trait RayQueries: Sync {
    /// Closest hits of one batch (`mode` and `hint` as the settings ask).
    fn closest(&self, mode: Mode, hint: &TraceHint, rays: &[Ray], hits: &mut [Hit], costs: Option<&mut [RayCost]>);
    /// Occlusion of one batch.
    fn occluded(
        &self,
        mode: Mode,
        hint: &TraceHint,
        rays: &[Ray],
        occluded: &mut [bool],
        costs: Option<&mut [RayCost]>,
    );
}

impl RayQueries for Accel {
    fn closest(&self, mode: Mode, hint: &TraceHint, rays: &[Ray], hits: &mut [Hit], costs: Option<&mut [RayCost]>) {
        trace_closest_hinted(self, mode, hint, rays, hits, costs);
    }

    fn occluded(
        &self,
        mode: Mode,
        hint: &TraceHint,
        rays: &[Ray],
        occluded: &mut [bool],
        costs: Option<&mut [RayCost]>,
    ) {
        trace_occluded_hinted(self, mode, hint, rays, occluded, costs);
    }
}

/// Renders one frame into `frame` (resized to the settings) on the current
/// rayon pool, with the world's traversal (exact mode's when
/// `settings.exact`: see `World::exact`).
pub fn render(world: &World, camera: &Camera, settings: &RenderSettings, frame: &mut Frame) -> RenderStats {
    with_queries(world, settings, |q| render_recording(world, camera, settings, frame, None, None, q))
}

/// Calls `f` with the world's ray queries for `settings`: its traversal, or
/// exact mode's.
pub fn with_queries<T>(world: &World, settings: &RenderSettings, f: impl FnOnce(&dyn RayQueries) -> T) -> T {
    if settings.exact {
        f(&world.exact())
    } else {
        f(&world.accel)
    }
}

/// Like [`render`], with every ray query answered by `queries`.
pub fn render_with(
    world: &World,
    camera: &Camera,
    settings: &RenderSettings,
    frame: &mut Frame,
    queries: &dyn RayQueries,
) -> RenderStats {
    render_recording(world, camera, settings, frame, None, None, queries)
}

/// Like [`render`], but gives up when `cancel` is set: every band of tiles
/// checks it before each tile, so the frame stops within one tile's time.
/// A cancelled frame (`RenderStats::cancelled`) is incomplete and must not
/// be shown.
pub fn render_cancellable(
    world: &World,
    camera: &Camera,
    settings: &RenderSettings,
    frame: &mut Frame,
    cancel: &AtomicBool,
) -> RenderStats {
    with_queries(world, settings, |q| render_recording(world, camera, settings, frame, None, Some(cancel), q))
}

/// Rays of one kind as the renderer traced them, in tile order, with the
/// pixel (y * width + x) each belongs to.
#[derive(Clone, Debug, Default)]
pub struct RaySet {
    pub width: u32,
    pub height: u32,
    pub rays: Vec<Ray>,
    pub pixels: Vec<u32>,
}

/// Renders a frame and records every ray of `kind` (for `raypack raycast
/// --write-rays` and the benchmark).
pub fn record_rays(world: &World, camera: &Camera, settings: &RenderSettings, kind: RayKind) -> RaySet {
    let sink = Mutex::new(Vec::new());
    let mut frame = Frame::new(settings.width, settings.height);
    with_queries(world, settings, |q| {
        render_recording(world, camera, settings, &mut frame, Some((kind, &sink)), None, q)
    });
    let mut tiles = sink.into_inner().unwrap_or_else(|e| e.into_inner());
    tiles.sort_by_key(|(tile, _, _)| *tile);
    let mut set = RaySet { width: settings.width, height: settings.height, ..Default::default() };
    for (_, rays, pixels) in tiles {
        set.rays.extend(rays);
        set.pixels.extend(pixels);
    }
    set
}

type Sink<'a> = Option<(RayKind, &'a Mutex<Vec<(u32, Vec<Ray>, Vec<u32>)>>)>;

fn render_recording(
    world: &World,
    camera: &Camera,
    settings: &RenderSettings,
    frame: &mut Frame,
    sink: Sink,
    cancel: Option<&AtomicBool>,
    queries: &dyn RayQueries,
) -> RenderStats {
    let start = Instant::now();
    frame.resize(settings.width, settings.height);
    let plan = RenderPlan::new(world, settings);
    let lights = frame_lights(world, camera);
    let scene_bounds = world.accel.bounds();
    let ctx = Ctx { world, camera, settings, plan: &plan, lights: &lights, scene_bounds, sink, queries };
    let (w, ts) = (settings.width as usize, settings.tile_size.max(1) as usize);
    let mut stats = if w == 0 {
        RenderStats::default()
    } else {
        frame
            .pixels
            .par_chunks_mut(w * ts)
            .enumerate()
            .map(|(band, pixels)| {
                SCRATCH.with(|s| {
                    let mut scratch = s.borrow_mut();
                    let mut stats = RenderStats::default();
                    let rows = pixels.len() / w;
                    for tx in (0..w).step_by(ts) {
                        if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                            stats.cancelled = true;
                            break;
                        }
                        let tile = Tile { x0: tx, y0: band * ts, w: ts.min(w - tx), h: rows };
                        let index = (band * w.div_ceil(ts) + tx / ts) as u32;
                        ctx.render_tile(&tile, index, pixels, &mut scratch, &mut stats);
                    }
                    stats
                })
            })
            .reduce(RenderStats::default, |mut a, b| {
                a.add(&b);
                a
            })
    };
    stats.wall = start.elapsed();
    stats.threads = rayon::current_num_threads();
    stats
}

/// The scene's lights for this frame, with the default headlight at the camera.
fn frame_lights(world: &World, camera: &Camera) -> Vec<Light> {
    world
        .scene
        .lights
        .iter()
        .map(|l| {
            let mut l = l.clone();
            if l.name == HEADLIGHT_NAME && !world.scene.lights_from_file {
                l.position = camera.position;
            }
            l
        })
        .collect()
}

struct Tile {
    x0: usize,
    y0: usize,
    w: usize,
    h: usize,
}

struct Ctx<'a> {
    world: &'a World,
    camera: &'a Camera,
    settings: &'a RenderSettings,
    plan: &'a RenderPlan,
    lights: &'a [Light],
    /// The TLAS root's box: camera rays of a tile that misses it are not traced.
    scene_bounds: Aabb,
    sink: Sink<'a>,
    queries: &'a dyn RayQueries,
}

/// A ray waiting to be traced, with the pixel and weight it carries.
#[derive(Clone, Copy)]
struct PathRay {
    pixel: u32,
    weight: Vec3,
    depth: u32,
    /// The ray's cone, for the texture level of detail at its hit.
    cone: Cone,
}

/// Per-thread buffers, reused across tiles and frames.
#[derive(Default)]
struct Scratch {
    rays: Vec<Ray>,
    paths: Vec<PathRay>,
    hits: Vec<Hit>,
    costs: Vec<RayCost>,
    next_rays: Vec<Ray>,
    next_paths: Vec<PathRay>,
    shadow_rays: Vec<Ray>,
    shadow_paths: Vec<PathRay>,
    occluded: Vec<bool>,
    shadow_costs: Vec<RayCost>,
    /// Linear color per tile pixel.
    color: Vec<Vec3>,
    /// Traversal cost per tile pixel (heatmap views).
    pixel_cost: Vec<RayCost>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

impl Ctx<'_> {
    fn render_tile(&self, tile: &Tile, index: u32, band: &mut [Vec3], s: &mut Scratch, stats: &mut RenderStats) {
        let settings = self.settings;
        let n = tile.w * tile.h;
        let heatmap = matches!(settings.debug_view, DebugView::NodeVisits | DebugView::TriangleTests);
        s.color.clear();
        s.color.resize(n, Vec3::ZERO);
        s.pixel_cost.clear();
        if heatmap {
            s.pixel_cost.resize(n, RayCost::default());
        }

        let t0 = Instant::now();
        self.primary_rays(tile, s);
        stats.generate_time += t0.elapsed();

        let mut kind = RayKind::Primary;
        while !s.rays.is_empty() {
            self.record(kind, index, &s.rays, &s.paths, tile);
            let t = Instant::now();
            s.hits.clear();
            s.hits.resize(s.rays.len(), Hit::MISS);
            let costs = if heatmap {
                s.costs.clear();
                s.costs.resize(s.rays.len(), RayCost::default());
                Some(&mut s.costs[..])
            } else {
                None
            };
            // Primary rays are the whole tile, row by row (packet modes use the layout).
            let hint = TraceHint::new(kind, settings.packet_size, settings.ray_order);
            let hint = if kind == RayKind::Primary { hint.tile(tile.w) } else { hint };
            // Heatmaps count the traversal's own work, so they trace every ray.
            let culled = kind == RayKind::Primary && !heatmap && self.tile_misses_scene(tile);
            if !culled {
                self.queries.closest(settings.modes.get(kind), &hint, &s.rays, &mut s.hits, costs);
            }
            add_time(stats, kind, t.elapsed(), s.rays.len());
            if heatmap {
                for (p, c) in s.paths.iter().zip(&s.costs) {
                    s.pixel_cost[p.pixel as usize] += *c;
                    stats.node_visits += c.nodes as u64;
                    stats.triangle_tests += c.triangles as u64;
                }
            }

            let t = Instant::now();
            s.next_rays.clear();
            s.next_paths.clear();
            s.shadow_rays.clear();
            s.shadow_paths.clear();
            for i in 0..s.rays.len() {
                let (ray, hit, path) = (s.rays[i], s.hits[i], s.paths[i]);
                self.shade(&ray, &hit, path, s);
            }
            stats.shade_time += t.elapsed();

            if !s.shadow_rays.is_empty() {
                self.record(RayKind::Shadow, index, &s.shadow_rays, &s.shadow_paths, tile);
                let t = Instant::now();
                s.occluded.clear();
                s.occluded.resize(s.shadow_rays.len(), false);
                let costs = if heatmap {
                    s.shadow_costs.clear();
                    s.shadow_costs.resize(s.shadow_rays.len(), RayCost::default());
                    Some(&mut s.shadow_costs[..])
                } else {
                    None
                };
                self.queries.occluded(
                    settings.modes.get(RayKind::Shadow),
                    &TraceHint::new(RayKind::Shadow, settings.packet_size, settings.ray_order),
                    &s.shadow_rays,
                    &mut s.occluded,
                    costs,
                );
                add_time(stats, RayKind::Shadow, t.elapsed(), s.shadow_rays.len());
                for (i, p) in s.shadow_paths.iter().enumerate() {
                    if !s.occluded[i] {
                        s.color[p.pixel as usize] += p.weight;
                    }
                    if heatmap {
                        s.pixel_cost[p.pixel as usize] += s.shadow_costs[i];
                        stats.node_visits += s.shadow_costs[i].nodes as u64;
                        stats.triangle_tests += s.shadow_costs[i].triangles as u64;
                    }
                }
            }
            std::mem::swap(&mut s.rays, &mut s.next_rays);
            std::mem::swap(&mut s.paths, &mut s.next_paths);
            kind = RayKind::Reflection;
        }

        for (c, cost) in s.color.iter_mut().zip(&s.pixel_cost) {
            match settings.debug_view {
                DebugView::NodeVisits => *c = heat(cost.nodes as f32 / 150.0),
                DebugView::TriangleTests => *c = heat(cost.triangles as f32 / 60.0),
                _ => {}
            }
        }
        let w = settings.width as usize;
        for y in 0..tile.h {
            let row = &mut band[y * w + tile.x0..y * w + tile.x0 + tile.w];
            row.copy_from_slice(&s.color[y * tile.w..(y + 1) * tile.w]);
        }
    }

    /// The direction of the camera ray through pixel (x, y) of the image.
    #[inline]
    fn pixel_direction(&self, basis: &RayBasis, x: usize, y: usize) -> Vec3 {
        let (w, h) = (self.settings.width as f32, self.settings.height as f32);
        let [jx, jy] = self.settings.jitter;
        let px = x as f32 + 0.5 + jx;
        let py = y as f32 + 0.5 + jy;
        basis.direction(2.0 * px / w - 1.0, 1.0 - 2.0 * py / h)
    }

    /// Every camera ray of `tile` misses the scene's box (see `tile_cull`).
    fn tile_misses_scene(&self, tile: &Tile) -> bool {
        let basis = self.camera.ray_basis(self.settings.width as f32 / self.settings.height as f32);
        let (x0, y0, x1, y1) = (tile.x0, tile.y0, tile.x0 + tile.w - 1, tile.y0 + tile.h - 1);
        let corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)].map(|(x, y)| self.pixel_direction(&basis, x, y));
        TilePyramid::new(self.camera.position, corners).misses(&self.scene_bounds)
    }

    fn primary_rays(&self, tile: &Tile, s: &mut Scratch) {
        let cone = Cone::primary(self.camera.yfov, self.settings.height);
        let basis = self.camera.ray_basis(self.settings.width as f32 / self.settings.height as f32);
        s.rays.clear();
        s.paths.clear();
        for y in 0..tile.h {
            for x in 0..tile.w {
                let dir = self.pixel_direction(&basis, tile.x0 + x, tile.y0 + y);
                s.rays.push(Ray::new(self.camera.position, dir, 0.0, f32::INFINITY));
                s.paths.push(PathRay { pixel: (y * tile.w + x) as u32, weight: Vec3::ONE, depth: 0, cone });
            }
        }
    }

    /// Shades one hit: adds emission and ambient, queues shadow rays with
    /// their unoccluded contribution, and queues reflection/refraction rays.
    fn shade(&self, ray: &Ray, hit: &Hit, path: PathRay, s: &mut Scratch) {
        let px = path.pixel as usize;
        if !hit.is_hit() {
            if !self.plan.primary_only {
                s.color[px] += path.weight * shade::sky(ray.dir);
            }
            return;
        }
        let world = self.world;
        let distance = hit.t * ray.dir.length();
        let surf = shade::surface_in_cone(world, ray, hit, path.cone);
        let path = PathRay { cone: path.cone.continued(distance), ..path };
        match self.settings.debug_view {
            DebugView::Normals => {
                s.color[px] = surf.shading_normal * 0.5 + Vec3::splat(0.5);
                return;
            }
            DebugView::Albedo => {
                s.color[px] = surf.base_color.truncate();
                return;
            }
            _ => {}
        }
        let material = world.scene.materials.get(surf.material as usize);
        if material.is_some_and(|m| m.unlit) {
            s.color[px] += path.weight * surf.base_color.truncate();
            return;
        }
        let (ior, transmission) = shade::ior_and_transmission(&world.scene, surf.material);
        let refracts = self.plan.refraction_rays && transmission > 0.0;
        let view = -ray.dir.normalize();
        let f0 = shade::f0(&surf, ior);
        let diffuse_weight = 1.0 - transmission;
        let albedo = surf.base_color.truncate();
        s.color[px] +=
            path.weight * (surf.emissive + albedo * ((1.0 - surf.metallic) * diffuse_weight * shade::AMBIENT));

        if self.plan.direct_light {
            let origin = self.spawn_origin(&surf, surf.geometric_normal);
            let brdf = shade::Brdf::new(&surf, f0, diffuse_weight);
            for light in self.lights {
                let Some((l, dist, radiance)) = shade::light_sample(light, surf.position) else { continue };
                let contribution = path.weight * radiance * brdf.cos_weighted(l, view);
                if contribution.max_element() <= 0.0 {
                    continue;
                }
                if self.plan.shadow_rays {
                    s.shadow_rays.push(Ray::new(origin, l, 0.0, dist));
                    s.shadow_paths.push(PathRay { weight: contribution, ..path });
                } else {
                    s.color[px] += contribution;
                }
            }
        }

        if path.depth >= self.plan.max_depth {
            return;
        }
        let mirror = self.plan.reflection_rays
            && material.is_some_and(|m| is_possible_mirror(m, self.settings))
            && surf.metallic >= self.settings.mirror_metallic_min
            && surf.roughness <= self.settings.mirror_roughness_max;
        // A hit that neither mirrors nor refracts spawns nothing (most hits).
        if !mirror && !refracts {
            return;
        }
        let fresnel = shade::schlick(f0, view.dot(surf.shading_normal));
        let mut reflect_weight = if mirror || (refracts && self.plan.reflection_rays) { fresnel } else { Vec3::ZERO };
        if refracts {
            // Entering the front face goes from air (1) into the material.
            let eta = if surf.front_face { 1.0 / ior } else { ior };
            let tw = path.weight * (Vec3::ONE - fresnel) * transmission * albedo;
            match shade::refract(ray.dir.normalize(), surf.shading_normal, eta) {
                Some(t) if t.dot(surf.geometric_normal) < 0.0 => {
                    self.spawn(s, self.spawn_origin(&surf, -surf.geometric_normal), t, tw, path);
                }
                _ => reflect_weight += (Vec3::ONE - fresnel) * transmission,
            }
        }
        if reflect_weight.max_element() > 0.0 && self.plan.reflection_rays {
            let r = shade::reflect(ray.dir.normalize(), &surf);
            self.spawn(s, self.spawn_origin(&surf, surf.geometric_normal), r, path.weight * reflect_weight, path);
        }
    }

    /// Where rays leaving `surf` on the side of `n` start (see `SpawnOffset`).
    fn spawn_origin(&self, surf: &shade::Surface, n: Vec3) -> Vec3 {
        shade::spawn_origin_by(surf, n, self.settings.spawn_offset)
    }

    fn spawn(&self, s: &mut Scratch, origin: Vec3, dir: Vec3, weight: Vec3, path: PathRay) {
        if weight.max_element() < MIN_WEIGHT {
            return;
        }
        s.next_rays.push(Ray::new(origin, dir, 0.0, f32::INFINITY));
        s.next_paths.push(PathRay { weight, depth: path.depth + 1, ..path });
    }

    fn record(&self, kind: RayKind, index: u32, rays: &[Ray], paths: &[PathRay], tile: &Tile) {
        let Some((want, sink)) = self.sink else { return };
        if want != kind || rays.is_empty() {
            return;
        }
        let w = self.settings.width;
        let pixels = paths
            .iter()
            .map(|p| {
                let (x, y) = (p.pixel as usize % tile.w, p.pixel as usize / tile.w);
                (tile.y0 + y) as u32 * w + (tile.x0 + x) as u32
            })
            .collect();
        sink.lock().unwrap_or_else(|e| e.into_inner()).push((index, rays.to_vec(), pixels));
    }
}

fn add_time(stats: &mut RenderStats, kind: RayKind, t: Duration, rays: usize) {
    stats.trace_time[kind.index()] += t;
    stats.rays[kind.index()] += rays as u64;
}

/// A blue-green-yellow-red heat color for x in [0, 1] (clamped).
fn heat(x: f32) -> Vec3 {
    let x = x.clamp(0.0, 1.0);
    let stops = [
        Vec3::new(0.0, 0.0, 0.25),
        Vec3::new(0.0, 0.4, 1.0),
        Vec3::new(0.0, 0.9, 0.3),
        Vec3::new(1.0, 0.9, 0.0),
        Vec3::new(1.0, 0.1, 0.0),
    ];
    let f = x * (stops.len() - 1) as f32;
    let i = (f as usize).min(stops.len() - 2);
    stops[i].lerp(stops[i + 1], f - i as f32)
}
