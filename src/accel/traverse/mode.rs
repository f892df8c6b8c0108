//! The traversal vocabulary: the kinds of ray, the traversal modes, the
//! order of rays inside a packet, and a mode per ray kind.

use serde::{Deserialize, Serialize};

/// The three kinds of ray the renderer traces; each has its own traversal mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RayKind {
    Primary,
    Shadow,
    /// Reflection and refraction rays.
    Reflection,
}

impl RayKind {
    pub const ALL: [RayKind; 3] = [RayKind::Primary, RayKind::Shadow, RayKind::Reflection];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            RayKind::Primary => "primary",
            RayKind::Shadow => "shadow",
            RayKind::Reflection => "reflection",
        }
    }
}

/// How a batch of rays is traversed. Every mode gives the same hits; only speed differs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// One ray at a time: the reference.
    Single,
    /// Packets of one SIMD register, 4x2 rays with AVX2, 2x2 with SSE (Wald et al. 2001).
    Packet4,
    /// Large packets with first/last active ray and a frustum early-miss
    /// test (Overbeck et al. 2008), SIMD over groups of 4/8/16 rays.
    Ranged,
    /// Partition traversal for divergent rays: the active rays are
    /// compacted at every node.
    Partition,
    /// The fastest for each batch, measured as it runs (see `accel::traverse::auto`).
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
    pub reflection: Mode,
}

impl Modes {
    pub fn all(mode: Mode) -> Modes {
        Modes { primary: mode, shadow: mode, reflection: mode }
    }

    pub fn get(&self, kind: RayKind) -> Mode {
        match kind {
            RayKind::Primary => self.primary,
            RayKind::Shadow => self.shadow,
            RayKind::Reflection => self.reflection,
        }
    }

    pub fn set(&mut self, kind: RayKind, mode: Mode) {
        match kind {
            RayKind::Primary => self.primary = mode,
            RayKind::Shadow => self.shadow = mode,
            RayKind::Reflection => self.reflection = mode,
        }
    }
}

/// `auto` for every kind: the fastest measured mode (BENCHMARKS.md).
impl Default for Modes {
    fn default() -> Self {
        Modes::all(Mode::Auto)
    }
}
