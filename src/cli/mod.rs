//! Argument parsing and the subcommands.

mod bench;
mod raycast;
mod render;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use glam::Vec3;

use raypack::accel::{BuildSettings, Builder, TlasBuilder};
use raypack::render::{DebugView, FrameUpdate, Mode, Modes, RayOrder, RenderSettings, SpawnOffset, World};
use raypack::scene::{self, Camera, LoadOptions, Scene};

#[derive(Parser, Debug)]
#[command(
    name = "raypack",
    version,
    about = "Interactive real-time CPU ray tracer: ray packets through a two-level BVH"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Open the interactive viewer (also what `raypack` without a subcommand does).
    View(crate::app::ViewArgs),
    /// Render one frame to a PNG and print a summary.
    Render(render::RenderArgs),
    /// Print scene and BVH statistics.
    Stats(SceneArgs),
    /// Trace a ray set from a file (or write the renderer's rays to one).
    Raycast(raycast::RaycastArgs),
    /// Time every traversal mode on the rays the renderer traces.
    #[command(after_help = bench::EMBREE_HELP)]
    Bench(bench::BenchArgs),
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Some(Command::Render(a)) => render::run(a),
        Some(Command::Stats(a)) => stats(a),
        Some(Command::Raycast(a)) => raycast::run(a),
        Some(Command::Bench(a)) => bench::run(a),
        Some(Command::View(a)) => crate::app::run_cli(a),
        None => crate::app::run_cli(crate::app::ViewArgs::default()),
    }
}

/// The scene to load: a .gltf/.glb path, or the embedded default scene.
#[derive(Args, Debug, Clone)]
pub struct SceneArgs {
    /// A .gltf or .glb file; `default` or nothing: the embedded default
    /// scene; `swarm`: the embedded stress scene of moving instances.
    pub scene: Option<PathBuf>,
    /// Allow buffer and image URIs outside the scene's folder.
    #[arg(long)]
    pub allow_outside_uris: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// SAH bins per axis for the BVH builder (8..=32).
    #[arg(long, default_value_t = BuildSettings::default().bins as u32, value_parser = clap::value_parser!(u32).range(8..=32))]
    pub bins: u32,
    #[command(flatten)]
    pub bvh: BvhArgs,
    #[command(flatten)]
    pub time: TimeArgs,
}

/// The animation time, shared by every command that traces a scene.
#[derive(Args, Debug, Clone, Default)]
pub struct TimeArgs {
    /// Pose the scene at this time (seconds) of its animation (animations
    /// loop); without it the scene is traced as loaded (its rest pose).
    #[arg(long, allow_hyphen_values = true, value_parser = parse_time)]
    pub time: Option<f32>,
    /// The animation `--time` plays: an index or a name (default: the first).
    #[arg(long, requires = "time")]
    pub animation: Option<String>,
}

impl TimeArgs {
    /// The animation and time asked for, checked against the scene (None without --time).
    pub fn pose(&self, scene: &Scene) -> Result<Option<(usize, f32)>> {
        let Some(t) = self.time else { return Ok(None) };
        let clips = scene.animations();
        if clips.is_empty() {
            log::warn!("{} has no animations: --time {t} changes nothing", scene.name);
        }
        let clip = match &self.animation {
            None => 0,
            Some(key) => match scene.find_animation(key) {
                Some(i) => i,
                None => {
                    let names: Vec<String> =
                        clips.iter().enumerate().map(|(i, (n, d))| format!("{i} \"{n}\" ({d:.2} s)")).collect();
                    bail!(
                        "no animation {key:?} in {} (animations: {})",
                        scene.name,
                        if names.is_empty() { "none".into() } else { names.join(", ") }
                    )
                }
            },
        };
        Ok(Some((clip, t)))
    }

    /// Poses `world` at --time (nothing without it).
    pub fn apply(&self, world: &mut World) -> Result<Option<FrameUpdate>> {
        Ok(self.pose(&world.scene)?.map(|(clip, t)| world.set_time(clip, t)))
    }
}

/// A finite time in seconds.
pub fn parse_time(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(t) if t.is_finite() => Ok(t),
        Ok(t) => Err(format!("{t} is not a finite time")),
        Err(e) => Err(format!("not a number: {e}")),
    }
}

/// The BLAS builder choice, shared by every command that builds a BVH.
#[derive(Args, Debug, Clone)]
pub struct BvhArgs {
    /// BLAS builder: binned SAH, or spatial splits (SBVH).
    #[arg(long, value_enum, default_value_t = Builder::default())]
    pub builder: Builder,
    /// SBVH: try spatial splits where the best object split's children
    /// overlap by more than this fraction of the root's surface area (0..=1).
    #[arg(long, default_value_t = raypack::accel::build::DEFAULT_SPLIT_ALPHA, value_parser = parse_unit)]
    pub split_alpha: f32,
    /// TLAS builder: top-down binned SAH, or bottom-up agglomerative clustering (PLOC).
    #[arg(long, value_enum, default_value_t = TlasBuilder::default())]
    pub tlas_builder: TlasBuilder,
}

impl BvhArgs {
    pub fn apply(&self, settings: BuildSettings) -> BuildSettings {
        BuildSettings {
            builder: self.builder,
            tlas_builder: self.tlas_builder,
            split_alpha: self.split_alpha,
            ..settings
        }
    }
}

/// A number in 0..=1.
pub fn parse_unit(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(x) if (0.0..=1.0).contains(&x) => Ok(x),
        Ok(x) => Err(format!("{x} is not between 0 and 1")),
        Err(e) => Err(format!("not a number: {e}")),
    }
}

impl SceneArgs {
    pub fn load(&self) -> Result<Scene> {
        load_scene(self.scene.as_deref(), self.allow_outside_uris)
    }

    pub fn build_settings(&self) -> BuildSettings {
        self.bvh.apply(BuildSettings { bins: self.bins as usize, ..Default::default() })
    }

    /// Runs `f` on a pool with the requested thread count.
    pub fn with_pool<T: Send>(&self, f: impl FnOnce() -> Result<T> + Send) -> Result<T> {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(n) = self.threads {
            if n == 0 {
                bail!("--threads must be at least 1");
            }
            b = b.num_threads(n);
        }
        b.build().context("cannot start the thread pool")?.install(f)
    }

    /// Loads and builds (at rest: pose it with `time`); returns the world
    /// and the load time in seconds.
    pub fn world(&self) -> Result<(World, f64)> {
        let start = Instant::now();
        let scene = self.load()?;
        let load = start.elapsed().as_secs_f64();
        Ok((World::new(scene, &self.build_settings()), load))
    }
}

/// The scene at `path` (see [`scene::scene_file`]), logging its import warnings.
pub fn load_scene(path: Option<&Path>, allow_outside_uris: bool) -> Result<Scene> {
    match scene::scene_file(path) {
        Some(path) => {
            let opts = LoadOptions { allow_outside_uris, ..Default::default() };
            let scene = scene::load(path, &opts)?;
            for w in &scene.warnings {
                log::warn!("{}: {w}", path.display());
            }
            Ok(scene)
        }
        None => Ok(scene::embedded_scene(path).expect("not a file: an embedded scene")),
    }
}

/// Camera selection shared by `render` and `raycast --write-rays`.
#[derive(Args, Debug, Clone)]
pub struct CameraArgs {
    /// A glTF camera by index or name (default: the scene's first camera, else one framing the scene).
    #[arg(long)]
    pub camera: Option<String>,
    /// Eye position x,y,z (overrides --camera).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub eye: Option<Vec3>,
    /// Look-at target x,y,z (with --eye).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub target: Option<Vec3>,
    /// Up vector x,y,z (with --eye).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true, default_value = "0,1,0")]
    pub up: Vec3,
    /// Vertical field of view in degrees (default: the camera's).
    #[arg(long)]
    pub fov: Option<f32>,
}

impl CameraArgs {
    /// `camera` as the options that select it (`--eye --target --up --fov`),
    /// so a view found by flying in the viewer can be rendered and
    /// benchmarked. The target lies as far along the view as the eye is from
    /// the origin (at least 1), so that target - eye keeps the direction to
    /// f32 precision however far the camera is.
    pub fn options_for(camera: &Camera) -> String {
        let v = |v: Vec3| format!("{},{},{}", v.x, v.y, v.z);
        let reach = camera.position.length().max(1.0);
        format!(
            "--eye {} --target {} --up {} --fov {}",
            v(camera.position),
            v(camera.position + camera.forward * reach),
            v(camera.up),
            camera.yfov.to_degrees()
        )
    }

    pub fn camera(&self, scene: &Scene) -> Result<Camera> {
        let mut cam = if let Some(eye) = self.eye {
            let target = self.target.context("--eye needs --target")?;
            Camera::look_at("command line", eye, target, self.up, 50f32.to_radians())
        } else if let Some(key) = &self.camera {
            match scene.find_camera(key) {
                Some(c) => c.clone(),
                None => {
                    let names: Vec<String> =
                        scene.cameras.iter().enumerate().map(|(i, c)| format!("{i} \"{}\"", c.name)).collect();
                    bail!(
                        "no camera {key:?} in {} (cameras: {})",
                        scene.name,
                        if names.is_empty() { "none".into() } else { names.join(", ") }
                    )
                }
            }
        } else {
            scene.cameras.first().cloned().unwrap_or_else(|| Camera::framing(&scene.bounds()))
        };
        if let Some(fov) = self.fov {
            if !(fov > 0.0 && fov < 180.0) {
                bail!("--fov must be between 0 and 180 degrees, got {fov}");
            }
            cam.yfov = fov.to_radians();
        }
        Ok(cam)
    }
}

/// Render settings shared by `render` and `raycast --write-rays`.
#[derive(Args, Debug, Clone)]
pub struct RenderOpts {
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    #[arg(long, default_value_t = 720)]
    pub height: u32,
    /// Maximum reflection/refraction depth.
    #[arg(long, default_value_t = RenderSettings::default().max_depth)]
    pub max_depth: u32,
    #[arg(long)]
    pub no_shadows: bool,
    #[arg(long)]
    pub no_reflections: bool,
    #[arg(long)]
    pub no_refractions: bool,
    /// Tile size in pixels.
    #[arg(long, default_value_t = RenderSettings::default().tile_size)]
    pub tile_size: u32,
    /// Traversal mode for every ray kind (default: auto).
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    #[arg(long, value_enum)]
    pub primary_mode: Option<Mode>,
    #[arg(long, value_enum)]
    pub shadow_mode: Option<Mode>,
    #[arg(long, value_enum)]
    pub reflection_mode: Option<Mode>,
    /// Side of a ranged packet in rays (4..=32; packets of side² rays).
    #[arg(long, default_value_t = RenderSettings::default().packet_size, value_parser = clap::value_parser!(u32).range(4..=32))]
    pub packet_size: u32,
    /// Order of the rays inside a ranged packet.
    #[arg(long, value_enum, default_value_t = RenderSettings::default().ray_order)]
    pub ray_order: RayOrder,
    /// What the image shows.
    #[arg(long, value_enum, default_value_t = DebugView::Shaded)]
    pub view: DebugView,
    /// A material mirrors when its metallic is at least this...
    #[arg(long, default_value_t = RenderSettings::default().mirror_metallic_min)]
    pub mirror_metallic_min: f32,
    /// ...and its roughness at most this (0 and 1 make every surface a mirror, for benchmarks).
    #[arg(long, default_value_t = RenderSettings::default().mirror_roughness_max)]
    pub mirror_roughness_max: f32,
    /// Move secondary-ray origins this fixed distance off the surface
    /// (world units) instead of past the hit point's error bound.
    #[arg(long)]
    pub spawn_offset: Option<f32>,
    /// Debug: trace what the render plan skips for this scene (the image
    /// must not change, only the time).
    #[arg(long)]
    pub no_skip: bool,
    /// Exact mode: every hit and shadow test equals the f64 reference's
    /// (the rays the f32 traversal doubts are traced again in f64).
    #[arg(long)]
    pub exact: bool,
}

impl RenderOpts {
    pub fn settings(&self) -> Result<RenderSettings> {
        if self.width == 0 || self.height == 0 || self.width > 16384 || self.height > 16384 {
            bail!("image size must be between 1x1 and 16384x16384, got {}x{}", self.width, self.height);
        }
        if self.tile_size == 0 {
            bail!("--tile-size must be at least 1");
        }
        if let Some(e) = self.spawn_offset {
            if !(e.is_finite() && e >= 0.0) {
                bail!("--spawn-offset must be a finite distance >= 0, got {e}");
            }
        }
        let mut modes = self.mode.map_or_else(Modes::default, Modes::all);
        modes.primary = self.primary_mode.unwrap_or(modes.primary);
        modes.shadow = self.shadow_mode.unwrap_or(modes.shadow);
        modes.reflection = self.reflection_mode.unwrap_or(modes.reflection);
        Ok(RenderSettings {
            width: self.width,
            height: self.height,
            tile_size: self.tile_size,
            max_depth: self.max_depth,
            shadows: !self.no_shadows,
            reflections: !self.no_reflections,
            refractions: !self.no_refractions,
            modes,
            packet_size: self.packet_size,
            ray_order: self.ray_order,
            debug_view: self.view,
            mirror_metallic_min: self.mirror_metallic_min,
            mirror_roughness_max: self.mirror_roughness_max,
            spawn_offset: self.spawn_offset.map_or(SpawnOffset::ErrorBound, SpawnOffset::Fixed),
            no_skip: self.no_skip,
            exact: self.exact,
            ..RenderSettings::default()
        })
    }
}

fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let v: Vec<f32> =
        s.split(',').map(|p| p.trim().parse::<f32>().map_err(|e| format!("{p:?}: {e}"))).collect::<Result<_, _>>()?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vec3::new(*x, *y, *z)),
        _ => Err(format!("expected three finite numbers x,y,z, got {s:?}")),
    }
}

/// The line that reports posing a world at --time.
pub fn describe_update(u: &FrameUpdate) -> String {
    format!("pose: {}", u.summary())
}

/// `raypack stats`.
fn stats(args: SceneArgs) -> Result<()> {
    args.with_pool(|| {
        let (mut world, load) = args.world()?;
        let update = args.time.apply(&mut world)?;
        print!("{}", describe(&world, load, args.scene.as_deref()));
        if let Some(u) = update {
            println!("{}", describe_update(&u));
        }
        Ok(())
    })
}

/// The scene and BVH report printed by `stats`.
pub fn describe(world: &World, load_s: f64, path: Option<&Path>) -> String {
    let s = &world.scene;
    let a = world.accel.stats();
    let mut out = String::new();
    let mut line = |l: String| {
        out.push_str(&l);
        out.push('\n');
    };
    line(format!(
        "scene: {} ({})",
        s.name,
        scene::scene_file(path).map_or("embedded".into(), |p| p.display().to_string())
    ));
    line(format!(
        "triangles: {} instanced, {} unique; meshes: {}; instances: {}; materials: {}; textures: {}",
        s.instanced_triangle_count(),
        s.unique_triangle_count(),
        s.meshes.len(),
        s.instances.len(),
        s.materials.len(),
        s.textures.len()
    ));
    line(format!(
        "lights: {} ({}); cameras: {}",
        s.lights.len(),
        if s.lights_from_file { "from the file" } else { "defaults: sun + headlight" },
        s.cameras.iter().enumerate().map(|(i, c)| format!("{i} \"{}\"", c.name)).collect::<Vec<_>>().join(", ")
    ));
    line(format!(
        "BLAS: {} trees, {} nodes, {} leaves, max depth {}, SAH cost {:.2} (triangle-weighted mean), \
         {} references to {} triangles (x{:.3}), build {:.1} ms ({} builder); 8-wide: {} nodes, \
         collapse {:.1} ms of thread time",
        a.blas_count,
        a.blas_nodes,
        a.blas_leaves,
        a.blas_max_depth,
        a.blas_sah_cost,
        a.blas_references,
        a.blas_triangles,
        a.blas_references as f64 / a.blas_triangles.max(1) as f64,
        a.blas_build_time.as_secs_f64() * 1e3,
        world.accel.settings.builder,
        a.blas_wide_nodes,
        a.blas_collapse_time.as_secs_f64() * 1e3
    ));
    line(format!(
        "TLAS: {} instances, {} nodes, depth {}, SAH cost {:.2}, build {:.3} ms ({} builder){}",
        a.instances_in_tlas,
        a.tlas.nodes,
        a.tlas.depth,
        a.tlas.sah_cost,
        a.tlas.build_time.as_secs_f64() * 1e3,
        world.accel.settings.tlas_builder,
        if a.skips_tlas { " (skipped: one identity instance)" } else { "" }
    ));
    let clips = s.animations();
    if !clips.is_empty() {
        let names: Vec<String> =
            clips.iter().enumerate().map(|(i, (n, d))| format!("{i} \"{n}\" ({d:.2} s)")).collect();
        line(format!("animations: {}", names.join(", ")));
    }
    let u = a.updates;
    line(format!(
        "updates: {} (instances moved {}, TLAS rebuilds {}, TLAS refits {}, BLAS refits {}, BLAS rebuilds {})",
        u.updates, u.instances_moved, u.tlas_rebuilds, u.tlas_refits, u.blas_refits, u.blas_rebuilds
    ));
    if !s.deformers.is_empty() {
        let skinned = s.deformers.iter().filter(|d| d.deformation.skin.is_some()).count();
        let morphed = s.deformers.iter().filter(|d| d.deformation.morph.is_some()).count();
        line(format!("deformed meshes: {} ({skinned} skinned, {morphed} with morph targets)", s.deformers.len()));
    }
    line(format!(
        "memory: {:.1} MiB acceleration structure; load {:.0} ms, build {:.0} ms",
        a.memory_bytes as f64 / (1 << 20) as f64,
        load_s * 1e3,
        world.build_time.as_secs_f64() * 1e3
    ));
    for w in &s.warnings {
        line(format!("warning: {w}"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Parser)]
    struct CameraOnly {
        #[command(flatten)]
        camera: CameraArgs,
    }

    #[test]
    fn copied_camera_options_select_the_same_camera() {
        let scene = scene::procedural::default_scene();
        let cameras = [
            Camera::look_at("near", Vec3::new(0.5, 1.25, -3.0), Vec3::ZERO, Vec3::Y, 50f32.to_radians()),
            Camera::look_at(
                "tilted",
                Vec3::new(-2.0, 0.1, 7.5),
                Vec3::new(1.0, -0.3, 0.2),
                Vec3::X,
                35f32.to_radians(),
            ),
            Camera::look_at(
                "far",
                Vec3::new(12000.0, -800.0, 4500.5),
                Vec3::new(11990.0, -801.0, 4510.0),
                Vec3::Y,
                1.0,
            ),
        ];
        for cam in cameras {
            let text = CameraArgs::options_for(&cam);
            let args = CameraOnly::try_parse_from(std::iter::once("raypack").chain(text.split(' ')))
                .unwrap_or_else(|e| panic!("{}: {text}: {e}", cam.name));
            let got = args.camera.camera(&scene).unwrap();
            assert_eq!(got.position, cam.position, "{text}");
            for (a, b, what) in [(got.forward, cam.forward, "forward"), (got.up, cam.up, "up")] {
                assert!((a - b).length() < 1e-5, "{}: {what} {a} vs {b} from {text}", cam.name);
            }
            assert!((got.yfov - cam.yfov).abs() < 1e-6, "{}: fov {} vs {}", cam.name, got.yfov, cam.yfov);
        }
    }
}
