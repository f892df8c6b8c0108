//! Render settings: what the viewer's overlay, the CLI and the config file set.

use serde::{Deserialize, Serialize};

/// The three kinds of ray the renderer traces; each has its own traversal mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RayKind {
    Primary,
    Shadow,
    /// Reflection and refraction rays.
    Secondary,
}

impl RayKind {
    pub const ALL: [RayKind; 3] = [RayKind::Primary, RayKind::Shadow, RayKind::Secondary];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            RayKind::Primary => "primary",
            RayKind::Shadow => "shadow",
            RayKind::Secondary => "reflection",
        }
    }
}

/// How a batch of rays is traversed. Every mode gives the same hits; only speed differs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// One ray at a time: the reference.
    Single,
    /// 2x2 packets in one SIMD register (Wald et al. 2001).
    Packet4,
    /// Large packets with first/last active ray and a frustum early-miss
    /// test (Overbeck et al. 2008), SIMD over groups of 4/8/16 rays.
    Ranged,
    /// Partition traversal for divergent rays: the active rays are
    /// compacted at every node.
    Partition,
    /// The fastest for each kind of ray (see `accel::traverse::auto_mode`).
    Auto,
}

impl Mode {
    /// Every mode that exists, in the order the overlay lists them.
    pub const ALL: [Mode; 5] = [Mode::Single, Mode::Packet4, Mode::Ranged, Mode::Partition, Mode::Auto];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Single => "single",
            Mode::Packet4 => "packet4",
            Mode::Ranged => "ranged",
            Mode::Partition => "partition",
            Mode::Auto => "auto",
        }
    }
}

/// The order of the rays inside a ranged packet (lecture slides 24-26).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RayOrder {
    /// Row by row.
    #[value(name = "rowmajor")]
    RowMajor,
    /// The packet's four quadrants one after the other, row by row in each.
    Quadrant,
    /// Z-order (Morton) over the packet.
    #[default]
    Morton,
}

impl RayOrder {
    pub const ALL: [RayOrder; 3] = [RayOrder::RowMajor, RayOrder::Quadrant, RayOrder::Morton];

    pub fn name(self) -> &'static str {
        match self {
            RayOrder::RowMajor => "rowmajor",
            RayOrder::Quadrant => "quadrant",
            RayOrder::Morton => "morton",
        }
    }
}

/// A traversal mode per ray kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Modes {
    pub primary: Mode,
    pub shadow: Mode,
    pub secondary: Mode,
}

impl Modes {
    pub fn all(mode: Mode) -> Modes {
        Modes { primary: mode, shadow: mode, secondary: mode }
    }

    pub fn get(&self, kind: RayKind) -> Mode {
        match kind {
            RayKind::Primary => self.primary,
            RayKind::Shadow => self.shadow,
            RayKind::Secondary => self.secondary,
        }
    }

    pub fn set(&mut self, kind: RayKind, mode: Mode) {
        match kind {
            RayKind::Primary => self.primary = mode,
            RayKind::Shadow => self.shadow = mode,
            RayKind::Secondary => self.secondary = mode,
        }
    }
}

/// `auto` for every kind: the fastest measured mode (BENCHMARKS.md).
impl Default for Modes {
    fn default() -> Self {
        Modes::all(Mode::Auto)
    }
}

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
        }
    }
}
