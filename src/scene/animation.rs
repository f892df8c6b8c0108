//! Motion: glTF keyframe animations (glTF 2.0 spec, section 3.11
//! "Animations") over the node hierarchy, or motion computed in code (the
//! embedded stress scene), evaluated at a time into instance transforms,
//! cameras and lights ([`Scene::set_time`]).
//!
//! A channel overrides one node's translation, rotation or scale; the
//! others keep their rest values. Times wrap around the animation's
//! duration (the largest key time of its channels), so every animation
//! loops. Before its first key a channel holds the first value, after its
//! last the last. Interpolation follows the spec's appendix C: STEP holds
//! the key's value, LINEAR lerps vectors and slerps rotations, CUBICSPLINE
//! is the cubic Hermite spline through the keys with the stored in/out
//! tangents scaled by the key interval; rotations are normalised after
//! interpolating. Morph target weights are animated the same way, every
//! weight of a key interpolated alike; they deform meshes (see `deform`),
//! as skins do from the posed joints.

use std::sync::Arc;

use glam::{Affine3A, Quat, Vec3, Vec4};

use super::{Camera, Light, Scene};

/// How values between two keys are found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interpolation {
    Step,
    Linear,
    /// Values are stored as (in-tangent, value, out-tangent) triples.
    CubicSpline,
}

/// What a channel animates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    Translation,
    /// A quaternion (x, y, z, w).
    Rotation,
    Scale,
    /// The weights of the node's mesh's morph targets (this many).
    Weights(u32),
}

impl Target {
    /// `Vec4`s per key value: one, or the weights four to a `Vec4`.
    pub fn width(self) -> usize {
        match self {
            Target::Weights(n) => (n as usize).div_ceil(4),
            _ => 1,
        }
    }
}

/// Key times and values of one channel (vectors in xyz, quaternions in
/// xyzw, weights four to a `Vec4`, `Target::width` of them per value).
#[derive(Clone, Debug, PartialEq)]
pub struct Sampler {
    interpolation: Interpolation,
    times: Vec<f32>,
    values: Vec<Vec4>,
    width: usize,
}

impl Sampler {
    /// Checks the keys: at least one, finite, strictly increasing times;
    /// one value per key (three for CUBICSPLINE), all finite; rotation key
    /// values not zero.
    pub fn new(
        interpolation: Interpolation,
        times: Vec<f32>,
        values: Vec<Vec4>,
        target: Target,
    ) -> Result<Sampler, String> {
        let width = target.width();
        if times.is_empty() {
            return Err("no keyframes".into());
        }
        if let Some(k) = times.iter().position(|t| !t.is_finite()) {
            return Err(format!("key time {k} is {}", times[k]));
        }
        if let Some(k) = times.windows(2).position(|w| w[1] <= w[0]) {
            return Err(format!("key times are not increasing: {} then {} at key {}", times[k], times[k + 1], k + 1));
        }
        let per_key = if interpolation == Interpolation::CubicSpline { 3 } else { 1 };
        if values.len() != times.len() * per_key * width {
            return Err(format!(
                "{} key times but {} values (expected {} for {interpolation:?})",
                times.len(),
                values.len() / width,
                times.len() * per_key
            ));
        }
        if let Some(k) = values.iter().position(|v| !v.is_finite()) {
            return Err(format!("value {k} is not finite ({})", values[k]));
        }
        if target == Target::Rotation {
            if let Some(k) = values.iter().skip(per_key / 2).step_by(per_key).position(|v| v.length() == 0.0) {
                return Err(format!("rotation key {k} is the zero quaternion"));
            }
        }
        Ok(Sampler { interpolation, times, values, width })
    }

    /// The last key time.
    pub fn end(&self) -> f32 {
        *self.times.last().expect("at least one key")
    }

    /// The value at time `t` of a one-`Vec4` channel (rotations normalised).
    pub fn sample(&self, t: f32, target: Target) -> Vec4 {
        let mut v = [Vec4::ZERO];
        self.sample_into(t, target, &mut v);
        v[0]
    }

    /// The value at time `t` into `out` (`Target::width` `Vec4`s).
    pub fn sample_into(&self, t: f32, target: Target, out: &mut [Vec4]) {
        let rotation = target == Target::Rotation;
        let n = self.times.len();
        // Keys k and k + 1 around t, or a single key outside the range.
        let k = self.times.partition_point(|&x| x <= t);
        for (c, v) in out.iter_mut().enumerate().take(self.width) {
            *v = match k {
                0 => self.key(0, c),
                k if k == n => self.key(n - 1, c),
                k => {
                    let (k, t0, t1) = (k - 1, self.times[k - 1], self.times[k]);
                    let s = (t - t0) / (t1 - t0);
                    match self.interpolation {
                        Interpolation::Step => self.key(k, c),
                        Interpolation::Linear if rotation => {
                            Vec4::from(slerp(Quat::from_vec4(self.key(k, c)), Quat::from_vec4(self.key(k + 1, c)), s))
                        }
                        Interpolation::Linear => self.key(k, c).lerp(self.key(k + 1, c), s),
                        Interpolation::CubicSpline => {
                            let dt = t1 - t0;
                            let (p0, m0) = (self.part(k, 1, c), self.part(k, 2, c) * dt);
                            let (p1, m1) = (self.part(k + 1, 1, c), self.part(k + 1, 0, c) * dt);
                            hermite(p0, m0, p1, m1, s)
                        }
                    }
                }
            };
            if rotation {
                *v = v.normalize();
            }
        }
    }

    /// Part `c` of the value of key `k` (the middle of a CUBICSPLINE triple).
    fn key(&self, k: usize, c: usize) -> Vec4 {
        match self.interpolation {
            Interpolation::CubicSpline => self.part(k, 1, c),
            _ => self.values[k * self.width + c],
        }
    }

    /// Part `c` of CUBICSPLINE key `k`'s in-tangent (0), value (1) or out-tangent (2).
    fn part(&self, k: usize, which: usize, c: usize) -> Vec4 {
        self.values[(3 * k + which) * self.width + c]
    }
}

/// The cubic Hermite spline at `s` in [0, 1] (glTF 2.0 appendix C.4).
fn hermite(p0: Vec4, m0: Vec4, p1: Vec4, m1: Vec4, s: f32) -> Vec4 {
    let (s2, s3) = (s * s, s * s * s);
    p0 * (2.0 * s3 - 3.0 * s2 + 1.0) + m0 * (s3 - 2.0 * s2 + s) + p1 * (-2.0 * s3 + 3.0 * s2) + m1 * (s3 - s2)
}

/// Spherical linear interpolation along the shorter arc (glTF 2.0
/// appendix C.3); nearly equal rotations are lerped, and the result is
/// normalised.
pub fn slerp(a: Quat, b: Quat, s: f32) -> Quat {
    let (a, mut b) = (a.normalize(), b.normalize());
    let mut d = a.dot(b);
    if d < 0.0 {
        b = -b;
        d = -d;
    }
    if d > 0.9995 {
        return Quat::from_vec4(Vec4::from(a).lerp(Vec4::from(b), s)).normalize();
    }
    let theta = d.acos();
    let (wa, wb) = (((1.0 - s) * theta).sin(), (s * theta).sin());
    Quat::from_vec4((Vec4::from(a) * wa + Vec4::from(b) * wb) / theta.sin()).normalize()
}

/// One animated property of one node.
#[derive(Clone, Debug, PartialEq)]
pub struct Channel {
    /// glTF node index.
    pub node: u32,
    pub target: Target,
    pub sampler: Sampler,
}

/// A named set of channels played together.
#[derive(Clone, Debug, PartialEq)]
pub struct Animation {
    pub name: String,
    pub channels: Vec<Channel>,
    /// The largest key time of the channels: the loop length.
    pub duration: f32,
}

impl Animation {
    pub fn new(name: String, channels: Vec<Channel>) -> Animation {
        let duration = channels.iter().map(|c| c.sampler.end()).fold(0.0, f32::max);
        Animation { name, channels, duration }
    }

    /// `t` wrapped into [0, duration) (0 for an animation of one instant).
    pub fn local_time(&self, t: f32) -> f32 {
        if self.duration > 0.0 && t.is_finite() {
            t.rem_euclid(self.duration)
        } else {
            0.0
        }
    }
}

/// A node's translation, rotation and scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trs {
    pub translation: Vec3,
    pub rotation: Quat,
    pub scale: Vec3,
}

impl Trs {
    /// T * R * S with the quaternion normalised (a zero quaternion stays invalid).
    pub fn affine(&self) -> Affine3A {
        let len = self.rotation.length();
        let r = if len > 0.0 { self.rotation / len } else { Quat::from_xyzw(f32::NAN, f32::NAN, f32::NAN, f32::NAN) };
        Affine3A::from_scale_rotation_translation(self.scale, r, self.translation)
    }
}

/// A node's local transform: a matrix (which glTF forbids animating) or TRS.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Local {
    Matrix(Affine3A),
    Trs(Trs),
}

impl Local {
    pub fn affine(&self) -> Affine3A {
        match self {
            Local::Matrix(m) => *m,
            Local::Trs(t) => t.affine(),
        }
    }
}

/// One visit of the hierarchy walk (a node under several parents is
/// visited once per parent).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Visit {
    /// glTF node index.
    pub node: u32,
    /// Index of the parent's visit (always an earlier one), None for a root.
    pub parent: Option<u32>,
}

/// The node hierarchy as the importer walked it, and what each visit placed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NodeTree {
    /// Each glTF node's local transform at rest.
    pub rest: Vec<Local>,
    /// Parents before children.
    pub visits: Vec<Visit>,
    /// Per `Scene::instances` entry: its visit (None for a skinned mesh,
    /// which its joints place), and the `EXT_mesh_gpu_instancing`
    /// transform under the node (if any).
    pub instances: Vec<(Option<u32>, Option<Affine3A>)>,
    /// Per `Scene::cameras` entry: its visit.
    pub cameras: Vec<u32>,
    /// The file's lights: the visit and the name of each (a light a
    /// command replaced, e.g. `bench --light`, is not moved).
    pub lights: Vec<(u32, String)>,
}

impl NodeTree {
    /// World transforms of every visit with the given local transforms,
    /// composed as the importer composed them (so the rest pose is the
    /// loaded scene bit for bit).
    pub fn world_transforms(&self, locals: &[Local]) -> Vec<Affine3A> {
        let mut world: Vec<Affine3A> = Vec::with_capacity(self.visits.len());
        for v in &self.visits {
            let parent = v.parent.map_or(Affine3A::IDENTITY, |p| world[p as usize]);
            world.push(parent * locals[v.node as usize].affine());
        }
        world
    }
}

/// glTF animations over the node tree.
#[derive(Clone, Debug, PartialEq)]
pub struct Keyframed {
    pub tree: NodeTree,
    /// At least one.
    pub animations: Vec<Animation>,
}

impl Keyframed {
    /// The local transforms of every node at time `t` of animation `clip`.
    pub fn locals(&self, clip: usize, t: f32) -> Vec<Local> {
        let mut locals = self.tree.rest.clone();
        let Some(anim) = self.animations.get(clip) else { return locals };
        let t = anim.local_time(t);
        for c in &anim.channels {
            // The importer drops transform channels on matrix nodes.
            if let Some(Local::Trs(trs)) = locals.get_mut(c.node as usize) {
                match c.target {
                    Target::Translation => trs.translation = c.sampler.sample(t, c.target).truncate(),
                    Target::Rotation => trs.rotation = Quat::from_vec4(c.sampler.sample(t, c.target)),
                    Target::Scale => trs.scale = c.sampler.sample(t, c.target).truncate(),
                    Target::Weights(_) => {}
                }
            }
        }
        locals
    }

    /// The morph target weights of glTF node `node` at time `t` of
    /// animation `clip`, if a channel animates them.
    pub fn weights(&self, clip: usize, t: f32, node: u32) -> Option<Vec<f32>> {
        let anim = self.animations.get(clip)?;
        let c = anim.channels.iter().find(|c| c.node == node && matches!(c.target, Target::Weights(_)))?;
        let Target::Weights(n) = c.target else { return None };
        let mut v = vec![Vec4::ZERO; c.target.width()];
        c.sampler.sample_into(anim.local_time(t), c.target, &mut v);
        Some(v.iter().flat_map(|v| v.to_array()).take(n as usize).collect())
    }
}

/// Instance `i`'s transform at time `t`, computed in code.
pub type InstanceMotion = fn(usize, f32) -> Affine3A;

/// How a scene moves.
#[derive(Clone, Debug)]
pub enum Motion {
    /// glTF animations (shared: cloning a scene does not copy the keys).
    Keyframed(Arc<Keyframed>),
    /// Every instance moves by a function of time; one "animation" of the
    /// given name and loop length.
    Procedural { name: String, duration: f32, transform: InstanceMotion },
}

impl Motion {
    /// (name, duration in seconds) of each selectable animation.
    pub fn clips(&self) -> Vec<(String, f32)> {
        match self {
            Motion::Keyframed(k) => k.animations.iter().map(|a| (a.name.clone(), a.duration)).collect(),
            Motion::Procedural { name, duration, .. } => vec![(name.clone(), *duration)],
        }
    }
}

impl Scene {
    /// (name, duration in seconds) of each animation (empty: a still scene).
    pub fn animations(&self) -> Vec<(String, f32)> {
        self.motion.as_ref().map_or_else(Vec::new, Motion::clips)
    }

    /// An animation by index or by name.
    pub fn find_animation(&self, key: &str) -> Option<usize> {
        let clips = self.animations();
        match key.parse::<usize>() {
            Ok(i) => (i < clips.len()).then_some(i),
            Err(_) => clips.iter().position(|(n, _)| n == key),
        }
    }

    /// Poses the scene at time `t` (seconds) of animation `clip`: instance
    /// transforms, cameras and the file's lights move (camera fields of
    /// view, light colors and everything else stay), and skinned or morphed
    /// meshes deform ([`Scene::deform`]). A still scene, or a clip it does
    /// not have, is left as it is. Returns the meshes whose vertices changed.
    pub fn set_time(&mut self, clip: usize, t: f32) -> Vec<u32> {
        match &self.motion {
            Some(Motion::Procedural { transform, .. }) if clip == 0 => {
                for (i, inst) in self.instances.iter_mut().enumerate() {
                    inst.transform = transform(i, t);
                }
                Vec::new()
            }
            None | Some(Motion::Procedural { .. }) => Vec::new(),
            Some(Motion::Keyframed(k)) => {
                if clip >= k.animations.len() {
                    return Vec::new();
                }
                let k = k.clone();
                let world = k.tree.world_transforms(&k.locals(clip, t));
                for (inst, &(visit, extra)) in self.instances.iter_mut().zip(&k.tree.instances) {
                    let w = visit.map_or(Affine3A::IDENTITY, |v| world[v as usize]);
                    inst.transform = extra.map_or(w, |e| w * e);
                }
                for (cam, &visit) in self.cameras.iter_mut().zip(&k.tree.cameras) {
                    place_camera(cam, &world[visit as usize]);
                }
                for (light, (visit, name)) in self.lights.iter_mut().zip(&k.tree.lights) {
                    if light.name == *name {
                        place_light(light, &world[*visit as usize]);
                    }
                }
                self.deform(&world, &|node| k.weights(clip, t, node))
            }
        }
    }
}

/// Moves `cam` to a node's world transform (a non-finite one leaves it).
fn place_camera(cam: &mut Camera, world: &Affine3A) {
    let c = Camera::from_node(&cam.name, world, cam.yfov);
    if c.position.is_finite() && c.forward.is_finite() && c.up.is_finite() {
        *cam = c;
    }
}

/// Moves `light` to a node's world transform, as the importer places it
/// (a transform without position or direction leaves what it lacks).
pub fn place_light(light: &mut Light, world: &Affine3A) {
    let p = Vec3::from(world.translation);
    if p.is_finite() {
        light.position = p;
    }
    if let Some(d) = world.transform_vector3(Vec3::NEG_Z).try_normalize() {
        light.direction = d;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f32) -> Vec4 {
        Vec4::new(x, 2.0 * x, -x, 0.0)
    }

    fn sampler(i: Interpolation, times: &[f32], values: &[Vec4], target: Target) -> Sampler {
        Sampler::new(i, times.to_vec(), values.to_vec(), target).unwrap()
    }

    fn close(a: Vec4, b: Vec4) -> bool {
        (a - b).abs().max_element() < 1e-6
    }

    #[test]
    fn step_holds_each_key_until_the_next() {
        let s = sampler(Interpolation::Step, &[1.0, 2.0, 4.0], &[v(1.0), v(5.0), v(-3.0)], Target::Translation);
        assert_eq!(s.sample(0.0, Target::Translation), v(1.0), "before the first key");
        assert_eq!(s.sample(1.0, Target::Translation), v(1.0));
        assert_eq!(s.sample(1.999, Target::Translation), v(1.0));
        assert_eq!(s.sample(2.0, Target::Translation), v(5.0));
        assert_eq!(s.sample(3.9, Target::Translation), v(5.0));
        assert_eq!(s.sample(4.0, Target::Translation), v(-3.0));
        assert_eq!(s.sample(9.0, Target::Translation), v(-3.0), "after the last key");
    }

    #[test]
    fn linear_interpolates_between_keys() {
        let s = sampler(Interpolation::Linear, &[0.0, 2.0, 3.0], &[v(1.0), v(5.0), v(-3.0)], Target::Scale);
        // 1 + (5 - 1) * 0.25 = 2; 5 + (-3 - 5) * 0.5 = 1.
        assert!(close(s.sample(0.5, Target::Scale), v(2.0)));
        assert!(close(s.sample(2.5, Target::Scale), v(1.0)));
        assert_eq!(s.sample(-1.0, Target::Scale), v(1.0));
        assert_eq!(s.sample(3.0, Target::Scale), v(-3.0));
    }

    #[test]
    fn cubic_spline_uses_the_scaled_tangents() {
        // Keys at t = 1 and t = 3 (dt = 2): p0 = 1 with out-tangent 3,
        // p1 = 4 with in-tangent -1 (the other tangents must not matter).
        let (a0, p0, b0, a1, p1, b1) = (100.0, 1.0, 3.0, -1.0, 4.0, 100.0);
        let values: Vec<Vec4> = [a0, p0, b0, a1, p1, b1].map(Vec4::splat).to_vec();
        let s = sampler(Interpolation::CubicSpline, &[1.0, 3.0], &values, Target::Translation);
        // At s = 0.5: h00 = h01 = 0.5, h10 = 0.125, h11 = -0.125, m0 = 2 * 3 = 6,
        // m1 = 2 * -1 = -2: 0.5 * 1 + 0.125 * 6 + 0.5 * 4 - 0.125 * -2 = 3.5.
        assert!(close(s.sample(2.0, Target::Translation), Vec4::splat(3.5)));
        // At s = 0.25: h00 = 0.84375, h10 = 0.140625, h01 = 0.15625, h11 = -0.046875:
        // 0.84375 + 0.84375 + 0.625 + 0.09375 = 2.40625.
        assert!(close(s.sample(1.5, Target::Translation), Vec4::splat(2.40625)));
        assert_eq!(s.sample(1.0, Target::Translation), Vec4::splat(p0), "keys hit their values");
        assert_eq!(s.sample(3.0, Target::Translation), Vec4::splat(p1));
        assert_eq!(s.sample(0.0, Target::Translation), Vec4::splat(p0));
    }

    #[test]
    fn rotations_slerp_along_the_shorter_arc_and_come_out_unit() {
        let a = Quat::IDENTITY;
        let b = Quat::from_rotation_z(std::f32::consts::FRAC_PI_2);
        // A quarter of the way from 0 to 90 degrees about z: 22.5 degrees.
        let q = slerp(a, b, 0.25);
        assert!(q.angle_between(Quat::from_rotation_z(std::f32::consts::FRAC_PI_8)) < 1e-5);
        // -b is the same rotation: the shorter arc gives the same answer.
        assert!(slerp(a, -b, 0.25).angle_between(q) < 1e-5);
        // Keys stored unnormalised (2x) are normalised.
        let keys = [Vec4::from(a) * 2.0, Vec4::from(b) * 3.0];
        let s = sampler(Interpolation::Linear, &[0.0, 1.0], &keys, Target::Rotation);
        let r = Quat::from_vec4(s.sample(0.25, Target::Rotation));
        assert!((r.length() - 1.0).abs() < 1e-6 && r.angle_between(q) < 1e-5);
        assert!((s.sample(5.0, Target::Rotation).length() - 1.0).abs() < 1e-6);
        // Cubic rotations are normalised too.
        let cubic = [Vec4::ZERO, Vec4::from(a) * 2.0, Vec4::ZERO, Vec4::ZERO, Vec4::from(b), Vec4::ZERO];
        let s = sampler(Interpolation::CubicSpline, &[0.0, 1.0], &cubic, Target::Rotation);
        assert!((s.sample(0.5, Target::Rotation).length() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn bad_keys_are_refused_with_a_reason() {
        let t = Target::Translation;
        let err = |i, times: &[f32], values: &[Vec4], target| Sampler::new(i, times.to_vec(), values.to_vec(), target);
        assert!(err(Interpolation::Linear, &[], &[], t).unwrap_err().contains("no keyframes"));
        assert!(err(Interpolation::Linear, &[0.0, f32::NAN], &[v(0.0), v(1.0)], t).unwrap_err().contains("NaN"));
        assert!(err(Interpolation::Linear, &[1.0, 1.0], &[v(0.0), v(1.0)], t).unwrap_err().contains("not increasing"));
        assert!(err(Interpolation::Linear, &[0.0, 1.0], &[v(0.0)], t)
            .unwrap_err()
            .contains("2 key times but 1 values"));
        assert!(err(Interpolation::CubicSpline, &[0.0, 1.0], &[v(0.0); 2], t).unwrap_err().contains("expected 6"));
        let nan = [v(0.0), Vec4::splat(f32::NAN)];
        assert!(err(Interpolation::Step, &[0.0, 1.0], &nan, t).unwrap_err().contains("not finite"));
        let zero = [Vec4::W, Vec4::ZERO];
        assert!(err(Interpolation::Linear, &[0.0, 1.0], &zero, Target::Rotation).unwrap_err().contains("zero"));
    }

    #[test]
    fn animations_loop_over_their_longest_channel() {
        let ch = |end: f32| Channel {
            node: 0,
            target: Target::Translation,
            sampler: sampler(Interpolation::Linear, &[0.0, end], &[v(0.0), v(1.0)], Target::Translation),
        };
        let a = Animation::new("a".into(), vec![ch(1.0), ch(2.5)]);
        assert_eq!(a.duration, 2.5);
        assert_eq!(a.local_time(1.0), 1.0);
        assert_eq!(a.local_time(3.0), 0.5);
        assert_eq!(a.local_time(-0.5), 2.0);
        assert_eq!(a.local_time(f32::NAN), 0.0);
        assert_eq!(Animation::new("still".into(), vec![]).local_time(3.0), 0.0);
    }

    /// Two nodes, the second a child of the first; the child's rotation
    /// and the parent's translation are animated.
    fn two_node_scene() -> Keyframed {
        let rest = |t: Vec3| Local::Trs(Trs { translation: t, rotation: Quat::IDENTITY, scale: Vec3::ONE });
        let lin = |values: &[Vec4], target| sampler(Interpolation::Linear, &[0.0, 2.0], values, target);
        let quarter = Vec4::from(Quat::from_rotation_y(std::f32::consts::FRAC_PI_2));
        Keyframed {
            tree: NodeTree {
                rest: vec![rest(Vec3::ZERO), rest(Vec3::X)],
                visits: vec![Visit { node: 0, parent: None }, Visit { node: 1, parent: Some(0) }],
                instances: vec![(Some(1), None)],
                cameras: vec![0],
                lights: vec![(1, "spot".into())],
            },
            animations: vec![Animation::new(
                "move".into(),
                vec![
                    Channel {
                        node: 0,
                        target: Target::Translation,
                        sampler: lin(&[Vec4::ZERO, Vec4::Y * 4.0], Target::Translation),
                    },
                    Channel { node: 1, target: Target::Rotation, sampler: lin(&[Vec4::W, quarter], Target::Rotation) },
                ],
            )],
        }
    }

    #[test]
    fn set_time_moves_instances_cameras_and_lights_through_the_hierarchy() {
        let k = two_node_scene();
        let mut scene = Scene {
            instances: vec![super::super::Instance { mesh: 0, transform: Affine3A::IDENTITY, name: "child".into() }],
            cameras: vec![Camera::look_at("cam", Vec3::ZERO, Vec3::NEG_Z, Vec3::Y, 0.7)],
            lights: vec![Light {
                name: "spot".into(),
                kind: super::super::LightKind::Directional,
                intensity: Vec3::ONE,
                position: Vec3::ZERO,
                direction: Vec3::NEG_Z,
                range: None,
            }],
            motion: Some(Motion::Keyframed(Arc::new(k))),
            ..Default::default()
        };
        assert_eq!(scene.animations(), vec![("move".to_string(), 2.0)]);
        // t = 1: parent at y = 2, child 45 degrees about y at x = 1 from it.
        scene.set_time(0, 1.0);
        let m = scene.instances[0].transform;
        assert!((Vec3::from(m.translation) - Vec3::new(1.0, 2.0, 0.0)).length() < 1e-6);
        let x = m.transform_vector3(Vec3::X);
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert!((x - Vec3::new(h, 0.0, -h)).length() < 1e-6, "{x}");
        assert!((scene.cameras[0].position - Vec3::new(0.0, 2.0, 0.0)).length() < 1e-6);
        assert_eq!(scene.cameras[0].yfov, 0.7);
        assert!((scene.lights[0].position - Vec3::new(1.0, 2.0, 0.0)).length() < 1e-6);
        assert!((scene.lights[0].direction - Vec3::new(-h, 0.0, -h)).length() < 1e-6);
        // Looping: t = 3 is t = 1.
        let at1 = scene.instances[0].transform;
        scene.set_time(0, 3.0);
        assert_eq!(scene.instances[0].transform, at1);
        // A clip the scene does not have changes nothing.
        scene.set_time(7, 0.0);
        assert_eq!(scene.instances[0].transform, at1);
    }
}
