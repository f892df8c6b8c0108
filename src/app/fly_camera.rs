//! The fly camera: WASD-style movement, mouse look, speed that scales with the scene.
//!
//! Pure state and math, no window types, so it is unit-tested directly. The
//! window turns held keys into a [`MoveInput`] and mouse deltas into
//! [`FlyCamera::look`] calls.

use glam::Vec3;

use raypack::config::CameraConfig;
use raypack::scene::Camera;

/// Pitch stays this far from straight up/down so `up` is always defined.
const MAX_PITCH: f32 = 89.0 * std::f32::consts::PI / 180.0;

/// Which way the held keys push, each axis in [-1, 1].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MoveInput {
    /// +1 forward (along the view direction), -1 back.
    pub forward: f32,
    /// +1 right, -1 left.
    pub right: f32,
    /// +1 up, -1 down (world up, +Y).
    pub up: f32,
    /// The "fast" modifier is held.
    pub fast: bool,
}

impl MoveInput {
    pub fn is_idle(&self) -> bool {
        self.forward == 0.0 && self.right == 0.0 && self.up == 0.0
    }
}

/// A free-flying camera. It keeps the exact [`Camera`] it was given (so a glTF
/// camera is shown as authored, roll included) until the user turns it; yaw
/// and pitch are measured from -Z about world +Y.
#[derive(Clone, Debug, PartialEq)]
pub struct FlyCamera {
    camera: Camera,
    yaw: f32,
    pitch: f32,
    /// World units per second at speed factor 1: `config.speed` scene diagonals.
    base_speed: f32,
    /// The user's wheel adjustment, multiplies `base_speed`.
    speed_factor: f32,
    fast_multiplier: f32,
    scroll_factor: f32,
    /// Radians per pixel.
    sensitivity: f32,
    invert_y: bool,
}

impl FlyCamera {
    /// A fly camera starting at `camera`, for a scene whose bounds have diagonal `scene_diagonal`.
    pub fn new(camera: Camera, scene_diagonal: f32, config: &CameraConfig) -> FlyCamera {
        let (yaw, pitch) = yaw_pitch(camera.forward);
        let diagonal = if scene_diagonal.is_finite() && scene_diagonal > 0.0 { scene_diagonal } else { 1.0 };
        FlyCamera {
            camera,
            yaw,
            pitch,
            base_speed: config.speed * diagonal,
            speed_factor: 1.0,
            fast_multiplier: config.fast_multiplier,
            scroll_factor: config.scroll_factor,
            sensitivity: config.mouse_sensitivity.to_radians(),
            invert_y: config.invert_y,
        }
    }

    /// Jumps to `camera`, keeping speed and controls.
    pub fn set_camera(&mut self, camera: Camera) {
        (self.yaw, self.pitch) = yaw_pitch(camera.forward);
        self.camera = camera;
    }

    /// The camera to render.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Current speed in world units per second (without the fast modifier).
    pub fn speed(&self) -> f32 {
        self.base_speed * self.speed_factor
    }

    /// Moves for `dt` seconds; returns whether the camera changed.
    pub fn update(&mut self, input: &MoveInput, dt: f32) -> bool {
        if input.is_idle() || !(dt > 0.0) {
            return false;
        }
        let c = &mut self.camera;
        let dir = c.forward * input.forward.clamp(-1.0, 1.0)
            + c.right() * input.right.clamp(-1.0, 1.0)
            + Vec3::Y * input.up.clamp(-1.0, 1.0);
        let Some(dir) = dir.try_normalize() else { return false };
        let fast = if input.fast { self.fast_multiplier } else { 1.0 };
        c.position += dir * (self.base_speed * self.speed_factor * fast * dt);
        true
    }

    /// Turns by a mouse motion of (`dx`, `dy`) pixels; returns whether the camera changed.
    pub fn look(&mut self, dx: f32, dy: f32) -> bool {
        if dx == 0.0 && dy == 0.0 {
            return false;
        }
        let dy = if self.invert_y { -dy } else { dy };
        self.yaw = (self.yaw + dx * self.sensitivity).rem_euclid(std::f32::consts::TAU);
        self.pitch = (self.pitch - dy * self.sensitivity).clamp(-MAX_PITCH, MAX_PITCH);
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        let forward = Vec3::new(cp * sy, sp, -cp * cy);
        let c = &self.camera;
        self.camera = Camera::look_at(&c.name, c.position, c.position + forward, Vec3::Y, c.yfov);
        true
    }

    /// Scales the speed by `scroll_factor` per wheel notch (positive: faster).
    pub fn scroll(&mut self, notches: f32) {
        self.speed_factor = (self.speed_factor * self.scroll_factor.powf(notches)).clamp(1e-3, 1e3);
    }
}

/// Yaw (about +Y, 0 = looking down -Z, positive turns right) and pitch of a unit direction.
fn yaw_pitch(forward: Vec3) -> (f32, f32) {
    let f = forward.try_normalize().unwrap_or(Vec3::NEG_Z);
    let yaw = f.x.atan2(-f.z).rem_euclid(std::f32::consts::TAU);
    (yaw, f.y.clamp(-1.0, 1.0).asin().clamp(-MAX_PITCH, MAX_PITCH))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> CameraConfig {
        CameraConfig { speed: 0.5, fast_multiplier: 4.0, scroll_factor: 2.0, mouse_sensitivity: 1.0, invert_y: false }
    }

    fn start() -> FlyCamera {
        let cam = Camera::look_at("c", Vec3::ZERO, Vec3::NEG_Z, Vec3::Y, 1.0);
        FlyCamera::new(cam, 10.0, &config())
    }

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).length() < 1e-4
    }

    #[test]
    fn speed_scales_with_scene_size() {
        assert!((start().speed() - 5.0).abs() < 1e-6);
        let big = FlyCamera::new(start().camera().clone(), 1000.0, &config());
        assert!((big.speed() - 500.0).abs() < 1e-3);
        // A degenerate scene still moves.
        let empty = FlyCamera::new(start().camera().clone(), f32::NAN, &config());
        assert!(empty.speed() > 0.0);
    }

    #[test]
    fn moves_along_view_right_and_world_up() {
        let mut f = start();
        assert!(f.update(&MoveInput { forward: 1.0, ..Default::default() }, 0.5));
        assert!(close(f.camera().position, Vec3::new(0.0, 0.0, -2.5)));
        f.update(&MoveInput { right: 1.0, ..Default::default() }, 1.0);
        assert!(close(f.camera().position, Vec3::new(5.0, 0.0, -2.5)));
        f.update(&MoveInput { up: -1.0, fast: true, ..Default::default() }, 0.1);
        assert!(close(f.camera().position, Vec3::new(5.0, -2.0, -2.5)));
    }

    #[test]
    fn diagonal_movement_is_not_faster() {
        let mut f = start();
        f.update(&MoveInput { forward: 1.0, right: 1.0, ..Default::default() }, 1.0);
        assert!((f.camera().position.length() - 5.0).abs() < 1e-4);
    }

    #[test]
    fn idle_input_or_zero_dt_changes_nothing() {
        let mut f = start();
        let before = f.clone();
        assert!(!f.update(&MoveInput::default(), 1.0));
        assert!(!f.update(&MoveInput { forward: 1.0, ..Default::default() }, 0.0));
        assert!(!f.look(0.0, 0.0));
        assert_eq!(f, before);
    }

    #[test]
    fn mouse_right_turns_right_and_down_looks_down() {
        let mut f = start();
        assert!(f.look(90.0, 0.0)); // 90 pixels at 1 degree per pixel
        assert!(close(f.camera().forward, Vec3::X));
        let mut f = start();
        f.look(0.0, 30.0);
        assert!(f.camera().forward.y < -0.49 && f.camera().forward.y > -0.51);
        let mut inverted = FlyCamera::new(start().camera().clone(), 10.0, &CameraConfig { invert_y: true, ..config() });
        inverted.look(0.0, 30.0);
        assert!(inverted.camera().forward.y > 0.49);
    }

    #[test]
    fn pitch_is_clamped_and_camera_stays_orthonormal() {
        let mut f = start();
        f.look(10.0, -1000.0);
        let c = f.camera();
        assert!(c.forward.y < 1.0 && c.forward.y > 0.99);
        assert!((c.forward.length() - 1.0).abs() < 1e-5);
        assert!((c.up.length() - 1.0).abs() < 1e-5);
        assert!(c.forward.dot(c.up).abs() < 1e-5);
        assert!(c.up.y > 0.0);
    }

    #[test]
    fn scroll_changes_speed_within_limits() {
        let mut f = start();
        f.scroll(1.0);
        assert!((f.speed() - 10.0).abs() < 1e-4);
        f.scroll(-2.0);
        assert!((f.speed() - 2.5).abs() < 1e-4);
        f.scroll(1000.0);
        assert!(f.speed() <= 5.0 * 1e3 + 1e-2);
    }

    #[test]
    fn authored_camera_is_kept_exactly_until_turned() {
        // A camera with roll: up is not in the plane of forward and +Y.
        let rolled = Camera {
            name: "rolled".into(),
            position: Vec3::new(1.0, 2.0, 3.0),
            forward: Vec3::NEG_Z,
            up: Vec3::new(1.0, 1.0, 0.0).normalize(),
            yfov: 0.7,
        };
        let mut f = start();
        f.set_camera(rolled.clone());
        assert_eq!(f.camera(), &rolled);
        f.update(&MoveInput { forward: 1.0, ..Default::default() }, 0.2);
        assert_eq!(f.camera().up, rolled.up);
        assert_eq!(f.camera().yfov, 0.7);
        // Turning keeps the direction continuous: yaw/pitch came from the authored forward.
        f.look(1e-3, 0.0);
        assert!(f.camera().forward.dot(rolled.forward) > 0.9999);
        assert_eq!(f.camera().name, "rolled");
    }

    #[test]
    fn yaw_pitch_round_trip() {
        for dir in [Vec3::new(1.0, 0.5, 0.0), Vec3::new(-0.3, -0.2, 0.9), Vec3::NEG_Z] {
            let mut f = start();
            f.set_camera(Camera::look_at("c", Vec3::ZERO, dir, Vec3::Y, 1.0));
            f.look(1e-6, 0.0);
            assert!(f.camera().forward.dot(dir.normalize()) > 0.9999, "{dir}");
        }
    }
}
