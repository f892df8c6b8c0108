//! Animations (glTF 2.0 spec, section 3.11): each channel's sampler is read
//! into a checked [`Sampler`]. Accessors past their data refuse the file
//! like any other accessor; keys that cannot be played (NaN, times out of
//! order, value counts that do not match the times, zero quaternions),
//! channels on matrix nodes (the spec forbids them) and morph target
//! weights (not imported) drop the channel with a warning; an animation
//! left without channels is dropped.

use glam::Vec4;
use gltf::animation::{Interpolation as GltfInterpolation, Property};

use super::{Ctx, R};
use crate::scene::animation::{Animation, Channel, Interpolation, Sampler, Target};

impl Ctx<'_> {
    /// The file's playable animations, in file order.
    pub(super) fn read_animations(&self, warnings: &mut Vec<String>) -> R<Vec<Animation>> {
        let mut animations = Vec::new();
        let mut morph_channels = 0;
        for anim in self.doc.animations() {
            let name = anim.name().map_or_else(|| format!("animation {}", anim.index()), str::to_string);
            let mut channels = Vec::new();
            for (k, ch) in anim.channels().enumerate() {
                let node = ch.target().node();
                let what = format!(
                    "animation '{name}' channel {k} ({} of node {})",
                    match ch.target().property() {
                        Property::Translation => "translation",
                        Property::Rotation => "rotation",
                        Property::Scale => "scale",
                        Property::MorphTargetWeights => "weights",
                    },
                    node.name().map_or_else(|| node.index().to_string(), |n| format!("'{n}'"))
                );
                let target = match ch.target().property() {
                    Property::Translation => Target::Translation,
                    Property::Rotation => Target::Rotation,
                    Property::Scale => Target::Scale,
                    Property::MorphTargetWeights => {
                        morph_channels += 1;
                        continue;
                    }
                };
                if matches!(node.transform(), gltf::scene::Transform::Matrix { .. }) {
                    warnings.push(format!("{what}: the node has a matrix, which glTF forbids animating; skipped"));
                    continue;
                }
                let sampler = ch.sampler();
                let times: Vec<f32> = self
                    .read_floats::<1>(&sampler.input(), &format!("{what} input"), &[1], 0.0)?
                    .into_iter()
                    .map(|[t]| t)
                    .collect();
                let dims = if target == Target::Rotation { 4 } else { 3 };
                let values: Vec<Vec4> = self
                    .read_floats::<4>(&sampler.output(), &format!("{what} output"), &[dims], 0.0)?
                    .into_iter()
                    .map(Vec4::from)
                    .collect();
                let interpolation = match sampler.interpolation() {
                    GltfInterpolation::Step => Interpolation::Step,
                    GltfInterpolation::Linear => Interpolation::Linear,
                    GltfInterpolation::CubicSpline => Interpolation::CubicSpline,
                };
                match Sampler::new(interpolation, times, values, target) {
                    Ok(sampler) => channels.push(Channel { node: node.index() as u32, target, sampler }),
                    Err(e) => warnings.push(format!("{what}: {e}; skipped")),
                }
            }
            if channels.is_empty() {
                if anim.channels().next().is_some() {
                    warnings.push(format!("animation '{name}' has no playable channel; skipped"));
                }
                continue;
            }
            animations.push(Animation::new(name, channels));
        }
        if morph_channels > 0 {
            warnings.push(format!(
                "{morph_channels} morph target weight channel(s) ignored (morph targets are not imported)"
            ));
        }
        Ok(animations)
    }
}
