//! Viewer configuration: `config/default.toml` (compiled in), overridden by a
//! user file (`--config FILE`), overridden by the command line.
//!
//! The layers merge as TOML tables (key by key; arrays and values are replaced
//! whole) and the result is deserialised once, with unknown keys denied at
//! every level, so a mistake in the user file is reported with the full key
//! path (`view.resolution_scale: invalid type ...`). The render settings reuse
//! [`RenderSettings`] rather than repeating its fields.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use winit::keyboard::KeyCode;

use crate::accel::{BuildSettings, Builder, TlasBuilder};
use crate::render::RenderSettings;

/// The defaults, compiled into the binary.
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// Everything the viewer reads from configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub window: WindowConfig,
    pub view: ViewConfig,
    pub camera: CameraConfig,
    pub lights: LightConfig,
    pub bvh: BvhConfig,
    pub render: RenderSettings,
    pub keys: KeyBindings,
}

/// How the viewer builds BLASes (the overlay's Scene section switches the
/// builder and rebuilds in the background).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BvhConfig {
    pub builder: Builder,
    pub tlas_builder: TlasBuilder,
    /// SBVH spatial-split threshold (`BuildSettings::split_alpha`), 0..=1.
    pub split_alpha: f32,
}

impl BvhConfig {
    pub fn settings(&self) -> BuildSettings {
        BuildSettings {
            builder: self.builder,
            tlas_builder: self.tlas_builder,
            split_alpha: self.split_alpha,
            ..BuildSettings::default()
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowConfig {
    /// Initial inner size in logical pixels.
    pub width: u32,
    pub height: u32,
    pub vsync: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewConfig {
    /// Fraction of the window size that is traced (the rest is upscaling).
    pub resolution_scale: f32,
    /// Lower the scale while the view changes to hold `target_frame_ms`.
    pub auto_scale: bool,
    pub target_frame_ms: f32,
    pub min_scale: f32,
    pub upscale: Upscale,
    pub exposure: f32,
    /// Progressive jittered anti-aliasing while nothing changes.
    pub accumulate: bool,
    pub max_samples: u32,
    /// Render threads; 0 = one per core.
    pub threads: usize,
    pub overlay: bool,
}

/// The present pass's upscale filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Upscale {
    Nearest,
    Linear,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Scene diagonals per second.
    pub speed: f32,
    pub fast_multiplier: f32,
    pub scroll_factor: f32,
    /// Degrees per pixel.
    pub mouse_sensitivity: f32,
    pub invert_y: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightConfig {
    pub intensity_scale: f32,
    pub headlight: bool,
}

/// The keys bound to each viewer action.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyBindings {
    pub forward: Vec<Key>,
    pub back: Vec<Key>,
    pub left: Vec<Key>,
    pub right: Vec<Key>,
    pub down: Vec<Key>,
    pub up: Vec<Key>,
    pub fast: Vec<Key>,
    pub cycle_primary_mode: Vec<Key>,
    pub cycle_shadow_mode: Vec<Key>,
    pub cycle_reflection_mode: Vec<Key>,
    pub cycle_debug_view: Vec<Key>,
    pub toggle_accumulation: Vec<Key>,
    pub toggle_auto_scale: Vec<Key>,
    pub toggle_overlay: Vec<Key>,
    pub toggle_playback: Vec<Key>,
    pub frame_scene: Vec<Key>,
    pub next_camera: Vec<Key>,
    pub copy_camera: Vec<Key>,
    pub quick_sweep: Vec<Key>,
    pub open_file: Vec<Key>,
    pub quit: Vec<Key>,
}

/// A viewer action a key can be bound to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Action {
    Forward,
    Back,
    Left,
    Right,
    Down,
    Up,
    Fast,
    CyclePrimaryMode,
    CycleShadowMode,
    CycleReflectionMode,
    CycleDebugView,
    ToggleAccumulation,
    ToggleAutoScale,
    ToggleOverlay,
    /// Play or pause the scene's animation.
    TogglePlayback,
    FrameScene,
    NextCamera,
    /// Copy the camera as `--eye/--target/--up/--fov` (clipboard and log).
    CopyCamera,
    /// Start a quick `bench --error` sweep of the view (in the background).
    QuickSweep,
    OpenFile,
    Quit,
}

impl KeyBindings {
    /// Every binding with its action.
    pub fn iter(&self) -> impl Iterator<Item = (Action, &[Key])> {
        [
            (Action::Forward, &self.forward),
            (Action::Back, &self.back),
            (Action::Left, &self.left),
            (Action::Right, &self.right),
            (Action::Down, &self.down),
            (Action::Up, &self.up),
            (Action::Fast, &self.fast),
            (Action::CyclePrimaryMode, &self.cycle_primary_mode),
            (Action::CycleShadowMode, &self.cycle_shadow_mode),
            (Action::CycleReflectionMode, &self.cycle_reflection_mode),
            (Action::CycleDebugView, &self.cycle_debug_view),
            (Action::ToggleAccumulation, &self.toggle_accumulation),
            (Action::ToggleAutoScale, &self.toggle_auto_scale),
            (Action::ToggleOverlay, &self.toggle_overlay),
            (Action::TogglePlayback, &self.toggle_playback),
            (Action::FrameScene, &self.frame_scene),
            (Action::NextCamera, &self.next_camera),
            (Action::CopyCamera, &self.copy_camera),
            (Action::QuickSweep, &self.quick_sweep),
            (Action::OpenFile, &self.open_file),
            (Action::Quit, &self.quit),
        ]
        .into_iter()
        .map(|(a, k)| (a, k.as_slice()))
    }

    /// The actions bound to `code` (a key may serve several).
    pub fn actions(&self, code: KeyCode) -> impl Iterator<Item = Action> + '_ {
        self.iter().filter(move |(_, keys)| keys.iter().any(|k| k.0 == code)).map(|(a, _)| a)
    }

    /// The first key bound to `action`, for labels in the overlay.
    pub fn label(&self, action: Action) -> String {
        self.iter()
            .find(|(a, _)| *a == action)
            .and_then(|(_, keys)| keys.first())
            .map_or_else(|| "unbound".to_string(), |k| k.to_string())
    }
}

/// A physical key, written in config files by name (see `default.toml`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Key(pub KeyCode);

/// The keys a config file can name: winit's `KeyCode` names, matched case-insensitively.
const NAMED_KEYS: &[KeyCode] = {
    use KeyCode::*;
    &[
        KeyA,
        KeyB,
        KeyC,
        KeyD,
        KeyE,
        KeyF,
        KeyG,
        KeyH,
        KeyI,
        KeyJ,
        KeyK,
        KeyL,
        KeyM,
        KeyN,
        KeyO,
        KeyP,
        KeyQ,
        KeyR,
        KeyS,
        KeyT,
        KeyU,
        KeyV,
        KeyW,
        KeyX,
        KeyY,
        KeyZ,
        Digit0,
        Digit1,
        Digit2,
        Digit3,
        Digit4,
        Digit5,
        Digit6,
        Digit7,
        Digit8,
        Digit9,
        F1,
        F2,
        F3,
        F4,
        F5,
        F6,
        F7,
        F8,
        F9,
        F10,
        F11,
        F12,
        Space,
        Escape,
        Tab,
        Enter,
        Backspace,
        Delete,
        Insert,
        Home,
        End,
        PageUp,
        PageDown,
        ArrowUp,
        ArrowDown,
        ArrowLeft,
        ArrowRight,
        ShiftLeft,
        ShiftRight,
        ControlLeft,
        ControlRight,
        AltLeft,
        AltRight,
        Minus,
        Equal,
        BracketLeft,
        BracketRight,
        Backslash,
        Semicolon,
        Quote,
        Backquote,
        Comma,
        Period,
        Slash,
        Numpad0,
        Numpad1,
        Numpad2,
        Numpad3,
        Numpad4,
        Numpad5,
        Numpad6,
        Numpad7,
        Numpad8,
        Numpad9,
        NumpadAdd,
        NumpadSubtract,
    ]
};

impl Key {
    /// Parses a key name: a letter, a digit, a short alias ("Up", "Esc",
    /// "Ctrl", "Shift", "Alt", "Return") or a winit `KeyCode` name.
    pub fn parse(name: &str) -> Option<Key> {
        let n = name.trim();
        let mut chars = n.chars();
        let canonical = match (chars.next(), chars.next()) {
            (Some(c), None) if c.is_ascii_alphabetic() => format!("Key{}", c.to_ascii_uppercase()),
            (Some(c), None) if c.is_ascii_digit() => format!("Digit{c}"),
            _ => match n.to_ascii_lowercase().as_str() {
                "up" | "down" | "left" | "right" => format!("Arrow{n}"),
                "esc" => "Escape".into(),
                "return" => "Enter".into(),
                "ctrl" | "control" => "ControlLeft".into(),
                "shift" => "ShiftLeft".into(),
                "alt" => "AltLeft".into(),
                _ => n.to_string(),
            },
        };
        NAMED_KEYS.iter().find(|k| format!("{k:?}").eq_ignore_ascii_case(&canonical)).map(|&k| Key(k))
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = format!("{:?}", self.0);
        let short = name
            .strip_prefix("Key")
            .or_else(|| name.strip_prefix("Digit"))
            .or_else(|| name.strip_prefix("Arrow"))
            .unwrap_or(&name);
        f.write_str(short)
    }
}

impl TryFrom<String> for Key {
    type Error = String;
    fn try_from(s: String) -> Result<Key, String> {
        Key::parse(&s).ok_or_else(|| format!("unknown key name `{s}` (see config/default.toml)"))
    }
}

impl From<Key> for String {
    fn from(k: Key) -> String {
        k.to_string()
    }
}

/// What the command line sets; `None` keeps the config value.
#[derive(Clone, Debug, Default)]
pub struct CliOverrides {
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub builder: Option<Builder>,
    pub tlas_builder: Option<TlasBuilder>,
}

/// Why a configuration could not be loaded. Messages name the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {}: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config file {file}: {message}")]
    Syntax { file: String, message: String },
    #[error("config file {file}: key `{key}`: {message}")]
    Invalid { file: String, key: String, message: String },
}

impl Config {
    /// The compiled-in defaults.
    pub fn embedded() -> Config {
        // `default.toml` is a compile-time constant checked by the tests below.
        Config::from_layers(None).expect("config/default.toml is valid")
    }

    /// Defaults overridden by the file at `user` (if any).
    pub fn load(user: Option<&Path>) -> Result<Config, ConfigError> {
        match user {
            None => Config::from_layers(None),
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
                Config::from_layers(Some((&path.display().to_string(), &text)))
            }
        }
    }

    /// Defaults overridden by `(file name, TOML text)`.
    pub fn from_layers(user: Option<(&str, &str)>) -> Result<Config, ConfigError> {
        let parse = |file: &str, text: &str| {
            text.parse::<toml::Table>().map_err(|e| ConfigError::Syntax { file: file.into(), message: e.to_string() })
        };
        let mut merged = parse("config/default.toml (built in)", DEFAULT_TOML)?;
        let file = match user {
            Some((file, text)) => {
                merge(&mut merged, parse(file, text)?);
                file
            }
            None => "config/default.toml (built in)",
        };
        let config: Config =
            serde_path_to_error::deserialize(toml::Value::Table(merged)).map_err(|e| invalid(file, e))?;
        config.validate().map_err(|(key, message)| ConfigError::Invalid {
            file: file.into(),
            key: key.into(),
            message,
        })?;
        Ok(config)
    }

    /// The command line wins over both files.
    pub fn apply(&mut self, cli: &CliOverrides) {
        if let Some(w) = cli.width {
            self.window.width = w;
        }
        if let Some(h) = cli.height {
            self.window.height = h;
        }
        if let Some(b) = cli.builder {
            self.bvh.builder = b;
        }
        if let Some(b) = cli.tlas_builder {
            self.bvh.tlas_builder = b;
        }
    }

    /// Range checks serde cannot express.
    fn validate(&self) -> Result<(), (&'static str, String)> {
        let positive = |key, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err((key, format!("must be a positive number, got {v}")))
            }
        };
        let unit = |key, v: f32| {
            if v > 0.0 && v <= 1.0 {
                Ok(())
            } else {
                Err((key, format!("must be in (0, 1], got {v}")))
            }
        };
        unit("view.resolution_scale", self.view.resolution_scale)?;
        unit("view.min_scale", self.view.min_scale)?;
        positive("view.target_frame_ms", self.view.target_frame_ms)?;
        positive("view.exposure", self.view.exposure)?;
        if !(0.0..=1.0).contains(&self.bvh.split_alpha) {
            return Err(("bvh.split_alpha", format!("must be in [0, 1], got {}", self.bvh.split_alpha)));
        }
        positive("camera.speed", self.camera.speed)?;
        positive("camera.fast_multiplier", self.camera.fast_multiplier)?;
        positive("camera.scroll_factor", self.camera.scroll_factor)?;
        positive("camera.mouse_sensitivity", self.camera.mouse_sensitivity)?;
        if !(self.lights.intensity_scale >= 0.0) {
            return Err(("lights.intensity_scale", "must be >= 0".into()));
        }
        if self.window.width == 0 || self.window.height == 0 {
            return Err(("window", "width and height must be at least 1".into()));
        }
        if self.render.tile_size == 0 {
            return Err(("render.tile_size", "must be at least 1".into()));
        }
        if self.view.max_samples == 0 {
            return Err(("view.max_samples", "must be at least 1".into()));
        }
        Ok(())
    }
}

/// Recursively overlays `over` onto `base`: tables merge, everything else is replaced.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Turns a deserialisation error into one that names the offending key.
fn invalid(file: &str, e: serde_path_to_error::Error<toml::de::Error>) -> ConfigError {
    let path = e.path().to_string();
    let message = e.inner().message().trim().to_string();
    // An unknown field is reported at its parent; name the field itself.
    let key = match message.strip_prefix("unknown field `").and_then(|m| m.split_once('`')) {
        Some((field, _)) if path == "." => field.to_string(),
        Some((field, _)) => format!("{path}.{field}"),
        None => path,
    };
    let message = if message.starts_with("unknown field") { format!("unknown key; {message}") } else { message };
    ConfigError::Invalid { file: file.into(), key, message }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn user(text: &str) -> Result<Config, ConfigError> {
        Config::from_layers(Some(("user.toml", text)))
    }

    #[test]
    fn embedded_defaults_parse_and_are_valid() {
        let c = Config::embedded();
        assert_eq!(c.window.width, 1280);
        assert_eq!(c.view.upscale, Upscale::Linear);
        assert_eq!(c.render.tile_size, 16);
        assert_eq!(c.keys.forward[0], Key(KeyCode::KeyW));
        // Render fields the file leaves out keep RenderSettings' own defaults.
        let d = RenderSettings::default();
        assert_eq!(c.render.mirror_metallic_min, d.mirror_metallic_min);
    }

    #[test]
    fn every_action_has_a_default_key() {
        let c = Config::embedded();
        for (action, keys) in c.keys.iter() {
            assert!(!keys.is_empty(), "{action:?} is unbound");
        }
    }

    #[test]
    fn unknown_key_is_named() {
        let e = user("[view]\nresolution_scael = 0.5\n").unwrap_err().to_string();
        assert!(e.contains("user.toml"), "{e}");
        assert!(e.contains("view.resolution_scael"), "{e}");
        assert!(e.contains("unknown"), "{e}");

        let e = user("colour = 1\n").unwrap_err().to_string();
        assert!(e.contains("`colour`"), "{e}");

        let e = user("[render]\nshadowz = false\n").unwrap_err().to_string();
        assert!(e.contains("render.shadowz"), "{e}");
    }

    #[test]
    fn exact_mode_is_a_render_key() {
        assert!(!user("").unwrap().render.exact);
        assert!(user("[render]\nexact = true\n").unwrap().render.exact);
    }

    #[test]
    fn wrong_type_is_named() {
        let e = user("[view]\nresolution_scale = \"half\"\n").unwrap_err().to_string();
        assert!(e.contains("view.resolution_scale"), "{e}");
        assert!(e.contains("invalid type"), "{e}");

        let e = user("[render.modes]\nprimary = \"warp\"\n").unwrap_err().to_string();
        assert!(e.contains("render.modes.primary"), "{e}");

        let e = user("[keys]\nforward = [\"W\", \"Hyper\"]\n").unwrap_err().to_string();
        assert!(e.contains("keys.forward"), "{e}");
        assert!(e.contains("Hyper"), "{e}");
    }

    #[test]
    fn syntax_and_range_errors_name_the_file() {
        let e = user("[view\n").unwrap_err().to_string();
        assert!(e.starts_with("config file user.toml"), "{e}");
        let e = user("[view]\nresolution_scale = 2.0\n").unwrap_err().to_string();
        assert!(e.contains("view.resolution_scale") && e.contains("(0, 1]"), "{e}");
        let e = user("[bvh]\nsplit_alpha = 2.0\n").unwrap_err().to_string();
        assert!(e.contains("bvh.split_alpha") && e.contains("[0, 1]"), "{e}");
        let e = user("[bvh]\nbuilder = \"kd\"\n").unwrap_err().to_string();
        assert!(e.contains("bvh.builder") && e.contains("sbvh"), "{e}");
        assert_eq!(user("[bvh]\nbuilder = \"sbvh\"\n").unwrap().bvh.builder, Builder::Sbvh);
        let e = user("[bvh]\ntlas_builder = \"sah\"\n").unwrap_err().to_string();
        assert!(e.contains("bvh.tlas_builder") && e.contains("cluster"), "{e}");
        let c = user("[bvh]\ntlas_builder = \"cluster\"\n").unwrap();
        assert_eq!(c.bvh.settings().tlas_builder, TlasBuilder::Cluster);
    }

    #[test]
    fn override_order_default_then_file_then_cli() {
        let mut c =
            user("[window]\nwidth = 800\n[view]\nexposure = 2.0\n[render.modes]\nshadow = \"single\"\n").unwrap();
        // The file overrides only what it names.
        assert_eq!(c.window.width, 800);
        assert_eq!(c.window.height, 720);
        assert_eq!(c.view.exposure, 2.0);
        assert_eq!(c.render.max_depth, 3);
        // The command line overrides the file.
        c.apply(&CliOverrides {
            width: Some(640),
            height: None,
            builder: Some(Builder::Sbvh),
            tlas_builder: Some(TlasBuilder::Cluster),
        });
        assert_eq!(c.window.width, 640);
        assert_eq!(c.window.height, 720);
        assert_eq!(c.bvh.builder, Builder::Sbvh);
        assert_eq!(c.bvh.tlas_builder, TlasBuilder::Cluster);
    }

    #[test]
    fn arrays_replace_instead_of_appending() {
        let c = user("[keys]\nforward = [\"I\"]\n").unwrap();
        assert_eq!(c.keys.forward, vec![Key(KeyCode::KeyI)]);
        assert_eq!(c.keys.actions(KeyCode::KeyW).count(), 0);
        assert_eq!(c.keys.actions(KeyCode::KeyI).collect::<Vec<_>>(), vec![Action::Forward]);
    }

    #[test]
    fn key_names() {
        assert_eq!(Key::parse("w"), Some(Key(KeyCode::KeyW)));
        assert_eq!(Key::parse("7"), Some(Key(KeyCode::Digit7)));
        assert_eq!(Key::parse("up"), Some(Key(KeyCode::ArrowUp)));
        assert_eq!(Key::parse("Esc"), Some(Key(KeyCode::Escape)));
        assert_eq!(Key::parse("F11"), Some(Key(KeyCode::F11)));
        assert_eq!(Key::parse("controlleft"), Some(Key(KeyCode::ControlLeft)));
        assert_eq!(Key::parse("KeyQ"), Some(Key(KeyCode::KeyQ)));
        assert_eq!(Key::parse("Hyper"), None);
        assert_eq!(Key(KeyCode::KeyW).to_string(), "W");
        assert_eq!(Key(KeyCode::ArrowLeft).to_string(), "Left");
        // Display round-trips through parse.
        for &k in NAMED_KEYS {
            assert_eq!(Key::parse(&Key(k).to_string()), Some(Key(k)), "{k:?}");
        }
    }

    #[test]
    fn missing_file_is_a_read_error() {
        let e = Config::load(Some(Path::new("/nonexistent/raypack.toml"))).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }));
        assert!(e.to_string().contains("/nonexistent/raypack.toml"));
    }
}
