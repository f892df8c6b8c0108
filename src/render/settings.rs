//! Render settings: what the viewer's overlay, the CLI and the config file set.

use serde::{Deserialize, Serialize};

pub use crate::accel::traverse::{Mode, Modes, RayKind, RayOrder};

/// What the image shows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum DebugView {
    /// The Whitted-shaded image.
    #[default]
    Shaded,
    /// Shading normal of the primary hit, mapped to RGB.
    Normals,
    /// Base color of the primary hit, unlit.
    Albedo,
    /// Heatmap of BVH nodes visited per pixel (all ray kinds).
    NodeVisits,
    /// Heatmap of triangle tests per pixel (all ray kinds).
    TriangleTests,
}

impl DebugView {
    pub const ALL: [DebugView; 5] =
        [DebugView::Shaded, DebugView::Normals, DebugView::Albedo, DebugView::NodeVisits, DebugView::TriangleTests];

    pub fn name(self) -> &'static str {
        match self {
            DebugView::Shaded => "shaded",
            DebugView::Normals => "normals",
            DebugView::Albedo => "albedo",
            DebugView::NodeVisits => "node visits",
            DebugView::TriangleTests => "triangle tests",
        }
    }
}

/// How far a secondary ray's origin is moved off the surface it leaves.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SpawnOffset {
    /// Past the hit point's rounding error bound (`shade::spawn_origin`):
    /// no self-intersection at any scale.
    #[default]
    ErrorBound,
    /// A fixed distance along the geometric normal, in world units (the
    /// classic epsilon; for comparing against the error-bound method).
    Fixed(f32),
}

/// Everything that decides what one frame traces.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderSettings {
    pub width: u32,
    pub height: u32,
    /// Square screen tiles handed to the thread pool.
    pub tile_size: u32,
    /// Maximum number of reflection/refraction bounces.
    pub max_depth: u32,
    pub shadows: bool,
    pub reflections: bool,
    pub refractions: bool,
    /// A material mirrors when metallic >= this ...
    pub mirror_metallic_min: f32,
    /// ... and roughness <= this.
    pub mirror_roughness_max: f32,
    pub modes: Modes,
    /// Side of a ranged packet in rays (packets of `packet_size`² rays),
    /// 4..=32; 16 by default.
    pub packet_size: u32,
    /// Order of the rays inside a ranged packet.
    pub ray_order: RayOrder,
    pub debug_view: DebugView,
    /// Sub-pixel offset of the primary rays in pixels, in [-0.5, 0.5]
    /// (0,0 = pixel centres; the viewer jitters it to accumulate anti-aliasing).
    pub jitter: [f32; 2],
    /// Origin offset of shadow, reflection and refraction rays.
    pub spawn_offset: SpawnOffset,
    /// Debug: trace what the render plan would skip because the scene
    /// cannot use it (reflection/refraction bounces without mirrors or
    /// glass), to show that skipping changes time, not the image.
    pub no_skip: bool,
    /// Exact mode (`crate::exact`): every hit and shadow test equals the f64
    /// reference's; the rays the traversal doubts are traced again in f64.
    pub exact: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            width: 1280,
            height: 720,
            tile_size: 16,
            max_depth: 3,
            shadows: true,
            reflections: true,
            refractions: true,
            mirror_metallic_min: 0.5,
            mirror_roughness_max: 0.3,
            modes: Modes::default(),
            packet_size: 16,
            ray_order: RayOrder::default(),
            debug_view: DebugView::Shaded,
            jitter: [0.0, 0.0],
            spawn_offset: SpawnOffset::ErrorBound,
            no_skip: false,
            exact: false,
        }
    }
}
