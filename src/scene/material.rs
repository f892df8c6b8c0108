//! glTF metallic-roughness materials and their use of textures.

use glam::{Vec2, Vec3, Vec4};

pub use super::texture::{Image, MinFilter, Sampler, Texture, Wrap};

/// How a material's alpha is used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AlphaMode {
    Opaque,
    /// Texels with alpha below the cutoff are holes (tested during traversal).
    Mask {
        cutoff: f32,
    },
    /// Treated as a mask at 0.5: a Whitted tracer has no ordered blending.
    Blend,
}

impl AlphaMode {
    /// The cutoff used by the any-hit alpha test, or None for opaque.
    pub fn cutoff(self) -> Option<f32> {
        match self {
            AlphaMode::Opaque => None,
            AlphaMode::Mask { cutoff } => Some(cutoff),
            AlphaMode::Blend => Some(0.5),
        }
    }
}

/// A pbrMetallicRoughness material.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub name: String,
    /// Linear RGBA factor.
    pub base_color: Vec4,
    pub base_color_texture: Option<TextureRef>,
    pub metallic: f32,
    pub roughness: f32,
    /// Metallic in B, roughness in G (glTF convention).
    pub metallic_roughness_texture: Option<TextureRef>,
    /// Linear emitted radiance, KHR_materials_emissive_strength applied.
    pub emissive: Vec3,
    pub emissive_texture: Option<TextureRef>,
    pub alpha_mode: AlphaMode,
    pub double_sided: bool,
    /// KHR_materials_transmission factor (0: opaque).
    pub transmission: f32,
    /// KHR_materials_ior (default 1.5).
    pub ior: f32,
    /// KHR_materials_unlit: base color is the final color.
    pub unlit: bool,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            name: "default".into(),
            base_color: Vec4::ONE,
            base_color_texture: None,
            metallic: 1.0,
            roughness: 1.0,
            metallic_roughness_texture: None,
            emissive: Vec3::ZERO,
            emissive_texture: None,
            alpha_mode: AlphaMode::Opaque,
            double_sided: false,
            transmission: 0.0,
            ior: 1.5,
            unlit: false,
        }
    }
}

/// A material's use of a texture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TextureRef {
    /// Index into `Scene::textures`.
    pub texture: u32,
    /// KHR_texture_transform, if present.
    pub transform: Option<UvTransform>,
}

/// KHR_texture_transform as a 2x3 matrix applied to TEXCOORD_0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvTransform {
    pub offset: Vec2,
    pub rotation: f32,
    pub scale: Vec2,
}

impl UvTransform {
    /// uv' = T * R * S * uv, as the extension specifies.
    pub fn apply(&self, uv: Vec2) -> Vec2 {
        let (s, c) = self.rotation.sin_cos();
        let p = uv * self.scale;
        Vec2::new(c * p.x + s * p.y, -s * p.x + c * p.y) + self.offset
    }
}

impl TextureRef {
    pub fn uv(&self, uv: Vec2) -> Vec2 {
        match &self.transform {
            Some(t) => t.apply(uv),
            None => uv,
        }
    }

    /// log2 of how much the transform scales uv lengths (its scale's
    /// area factor, rotation and offset keep lengths), for the level of detail.
    pub fn lod_bias(&self) -> f32 {
        self.transform.map_or(0.0, |t| 0.5 * (t.scale.x * t.scale.y).abs().log2())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uv_transform_order() {
        let t = UvTransform { offset: Vec2::new(1.0, 0.0), rotation: 0.0, scale: Vec2::splat(2.0) };
        assert_eq!(t.apply(Vec2::new(0.5, 0.5)), Vec2::new(2.0, 1.0));
    }
}
