//! Animations (glTF 2.0 spec, section 3.11): each channel's sampler is read
//! into a checked [`Sampler`]. Accessors past their data refuse the file
//! like any other accessor; keys that cannot be played (NaN, times out of
//! order, value counts that do not match the times, zero quaternions),
//! transform channels on matrix nodes (the spec forbids them) and weight
//! channels on a node without morph targets drop the channel with a
//! warning; an animation left without channels is dropped. A weights
//! channel has one value per morph target of the node's mesh per key.

use glam::Vec4;
use gltf::animation::{Interpolation as GltfInterpolation, Property};

use super::{Ctx, R};
use crate::scene::animation::{Animation, Channel, Interpolation, Sampler, Target};

impl Ctx<'_> {
    /// The file's playable animations, in file order.
    pub(super) fn read_animations(&self, warnings: &mut Vec<String>) -> R<Vec<Animation>> {
        let mut animations = Vec::new();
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
                        let targets =
                            node.mesh().and_then(|m| m.primitives().next()).map_or(0, |p| p.morph_targets().len());
                        if targets == 0 {
                            warnings.push(format!("{what}: the node's mesh has no morph targets; skipped"));
                            continue;
                        }
                        Target::Weights(targets as u32)
                    }
                };
                let is_matrix = matches!(node.transform(), gltf::scene::Transform::Matrix { .. });
                if is_matrix && !matches!(target, Target::Weights(_)) {
                    warnings.push(format!("{what}: the node has a matrix, which glTF forbids animating; skipped"));
                    continue;
                }
                let sampler = ch.sampler();
                let times: Vec<f32> = self
                    .read_floats::<1>(&sampler.input(), &format!("{what} input"), &[1], 0.0)?
                    .into_iter()
                    .map(|[t]| t)
                    .collect();
                let output = &format!("{what} output");
                let values: Vec<Vec4> = match target {
                    Target::Weights(n) => {
                        let w: Vec<f32> = self
                            .read_floats::<1>(&sampler.output(), output, &[1], 0.0)?
                            .into_iter()
                            .map(|[w]| w)
                            .collect();
                        if !w.len().is_multiple_of(n as usize) {
                            warnings.push(format!(
                                "{what}: {} weights are not a multiple of the {n} morph targets; skipped",
                                w.len()
                            ));
                            continue;
                        }
                        // Four weights to a Vec4, each key's value padded with zeros.
                        w.chunks(n as usize)
                            .flat_map(|value| {
                                value.chunks(4).map(|c| Vec4::from_slice(&[c, &[0.0; 4][c.len()..]].concat()))
                            })
                            .collect()
                    }
                    _ => {
                        let dims = if target == Target::Rotation { 4 } else { 3 };
                        self.read_floats::<4>(&sampler.output(), output, &[dims], 0.0)?
                            .into_iter()
                            .map(Vec4::from)
                            .collect()
                    }
                };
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
        Ok(animations)
    }
}
