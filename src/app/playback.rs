//! Animation playback in the viewer: which animation plays, its clock,
//! play/pause and speed. The window poses the world at [`Playback::pose`]
//! between frames (`World::set_time`).

use raypack::scene::Scene;

/// Playback speeds the overlay offers (a slider between these).
pub const SPEEDS: std::ops::RangeInclusive<f32> = 0.05..=4.0;

#[derive(Clone, Debug, PartialEq)]
pub struct Playback {
    /// (name, duration in seconds) of the scene's animations; empty: a still scene.
    pub clips: Vec<(String, f32)>,
    pub clip: usize,
    /// Seconds on the animation's clock, in [0, duration) once playing.
    pub time: f32,
    pub playing: bool,
    /// Animation seconds per wall-clock second.
    pub speed: f32,
}

impl Playback {
    /// Playback of `scene`'s animation `clip` from `start` seconds: playing
    /// if the scene has animations.
    pub fn new(scene: &Scene, clip: usize, start: f32) -> Playback {
        let clips = scene.animations();
        let clip = if clip < clips.len() { clip } else { 0 };
        Playback { playing: !clips.is_empty(), clips, clip, time: start, speed: 1.0 }
    }

    /// The selected animation's loop length (0 for a still scene).
    pub fn duration(&self) -> f32 {
        self.clips.get(self.clip).map_or(0.0, |c| c.1)
    }

    /// Advances the clock by `dt` wall-clock seconds while playing, wrapping
    /// around the animation's duration.
    pub fn advance(&mut self, dt: f32) {
        if !self.playing || self.clips.is_empty() || !(dt > 0.0) {
            return;
        }
        self.time += dt * self.speed;
        let d = self.duration();
        if d > 0.0 {
            self.time = self.time.rem_euclid(d);
        }
    }

    /// The (animation, time) the world should be posed at; None for a still scene.
    pub fn pose(&self) -> Option<(usize, f32)> {
        (!self.clips.is_empty()).then_some((self.clip, self.time))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_runs_at_its_speed_only_while_playing_and_loops() {
        let swarm = raypack::scene::procedural::swarm_scene();
        let period = raypack::scene::procedural::SWARM_PERIOD;
        let mut p = Playback::new(&swarm, 0, 1.0);
        assert!(p.playing);
        assert_eq!(p.pose(), Some((0, 1.0)));
        p.speed = 2.0;
        p.advance(0.5);
        assert_eq!(p.time, 2.0);
        p.advance(period / 2.0);
        assert!((p.time - 2.0).abs() < 1e-4, "wrapped around the period: {}", p.time);
        p.playing = false;
        p.advance(1.0);
        assert!((p.time - 2.0).abs() < 1e-4);
        let still = Playback::new(&raypack::scene::procedural::default_scene(), 3, 0.0);
        assert!(!still.playing && still.pose().is_none() && still.clip == 0);
    }
}
