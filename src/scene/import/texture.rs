//! Texture data (glTF 2.0 spec, section 3.8 "Texture Data"): the images
//! behind the textures that materials use are read (from a buffer view or
//! a URI, under the URI policy) on the loading thread, decoded in parallel
//! with rayon under size limits, each image once and shared by `Arc`, and
//! paired with their samplers' wrap modes and filters; the scene then
//! builds their mip-maps (`Scene::build_mips`).

use std::borrow::Cow;
use std::sync::Arc;

use rayon::prelude::*;

use super::{report, Ctx, FirstUse, R};
use crate::panic::panic_message;
use crate::scene::material::{Image, MinFilter, Sampler, Texture, Wrap};

/// Largest accepted image side, in pixels.
const MAX_IMAGE_SIDE: u32 = 16384;
/// Largest accepted decoder allocation per image, in bytes.
const MAX_IMAGE_ALLOC: u64 = 512 << 20;

impl Ctx<'_> {
    /// Decodes the images behind the used textures (in parallel) and builds them.
    /// `textures` are the glTF textures used, in order of first use.
    pub(super) fn decode_textures(&self, textures: &FirstUse) -> R<Vec<Texture>> {
        if textures.order.is_empty() {
            return Ok(Vec::new());
        }
        let image_of = |t: usize| self.doc.textures().nth(t).expect("validated texture").source().index();
        // Which images, in order of first use.
        let mut used_images = FirstUse::default();
        for &t in &textures.order {
            used_images.add(image_of(t));
        }
        // Gather the encoded bytes on this thread (file I/O, URI policy).
        let mut sources: Vec<(String, Cow<[u8]>)> = Vec::with_capacity(used_images.order.len());
        for &i in &used_images.order {
            let json = &self.doc.as_json().images[i];
            let mut label = format!("image {i}");
            if let Some(n) = &json.name {
                label += &format!(" '{n}'");
            }
            if let Some(u) = json.uri.as_deref().filter(|u| !u.starts_with("data:")) {
                label += &format!(" (\"{u}\")");
            }
            let bytes: Cow<[u8]> = match (&json.buffer_view, &json.uri) {
                (Some(v), _) => {
                    let view = self
                        .doc
                        .views()
                        .nth(v.value())
                        .ok_or(format!("{label}: bufferView {} does not exist", v.value()))?;
                    Cow::Borrowed(self.view_bytes(&view))
                }
                (None, Some(uri)) => Cow::Owned(self.load_uri(uri, &label, 0)?),
                (None, None) => return Err(format!("{label} has neither a uri nor a bufferView")),
            };
            sources.push((label, bytes));
        }
        let total = sources.len();
        report(self.opts, &format!("decoding textures 0/{total}"));
        let decoded: Vec<R<Image>> = if rayon::current_thread_index().is_some() {
            // Already on a rayon worker: blocking it on a channel could starve
            // a small pool, so decode here and report once at the end.
            let d = sources.par_iter().map(|(label, bytes)| decode_image(bytes, label)).collect();
            report(self.opts, &format!("decoding textures {total}/{total}"));
            d
        } else {
            self.decode_reporting(&sources)
        };
        let mut images: Vec<Arc<Image>> = Vec::with_capacity(total);
        for r in decoded {
            images.push(Arc::new(r?));
        }
        Ok(textures.order.iter().map(|&t| self.texture(t, images[used_images.slot(image_of(t))].clone())).collect())
    }

    /// Decodes on the rayon pool from a helper thread while this (the
    /// loading) thread reports progress as images complete.
    fn decode_reporting(&self, sources: &[(String, Cow<[u8]>)]) -> Vec<R<Image>> {
        let total = sources.len();
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        std::thread::scope(|s| {
            let worker = s.spawn(|| {
                let tx = tx;
                sources
                    .par_iter()
                    .map_with(tx, |tx, (label, bytes)| {
                        let r = decode_image(bytes, label);
                        let _ = tx.send(());
                        r
                    })
                    .collect::<Vec<_>>()
            });
            let mut done = 0;
            for () in rx.iter() {
                done += 1;
                report(self.opts, &format!("decoding textures {done}/{total}"));
            }
            match worker.join() {
                Ok(v) => v,
                Err(p) => vec![Err(format!("internal error while decoding images: {}", panic_message(&*p)))],
            }
        })
    }

    /// glTF texture `t` with its decoded image.
    fn texture(&self, t: usize, image: Arc<Image>) -> Texture {
        let tex = self.doc.textures().nth(t).expect("validated texture");
        let s = tex.sampler();
        let wrap = |w: gltf::texture::WrappingMode| match w {
            gltf::texture::WrappingMode::ClampToEdge => Wrap::ClampToEdge,
            gltf::texture::WrappingMode::MirroredRepeat => Wrap::MirroredRepeat,
            gltf::texture::WrappingMode::Repeat => Wrap::Repeat,
        };
        let sampler = Sampler {
            wrap_s: wrap(s.wrap_s()),
            wrap_t: wrap(s.wrap_t()),
            nearest: s.mag_filter() == Some(gltf::texture::MagFilter::Nearest),
            min_filter: match s.min_filter() {
                Some(gltf::texture::MinFilter::Nearest) => MinFilter::Nearest,
                Some(gltf::texture::MinFilter::Linear) => MinFilter::Linear,
                Some(gltf::texture::MinFilter::NearestMipmapNearest) => MinFilter::NearestMipmapNearest,
                Some(gltf::texture::MinFilter::LinearMipmapNearest) => MinFilter::LinearMipmapNearest,
                Some(gltf::texture::MinFilter::NearestMipmapLinear) => MinFilter::NearestMipmapLinear,
                Some(gltf::texture::MinFilter::LinearMipmapLinear) | None => MinFilter::LinearMipmapLinear,
            },
        };
        let name = tex.name().or(tex.source().name()).map_or_else(|| format!("texture {t}"), str::to_string);
        Texture::new(name, image, sampler)
    }
}

/// Decodes a PNG or JPEG to RGBA8 under the size limits.
fn decode_image(bytes: &[u8], label: &str) -> R<Image> {
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("{label}: cannot read: {e}"))?;
    if reader.format().is_none() {
        return Err(format!("{label}: unrecognised image format (PNG and JPEG are supported)"));
    }
    let mut reader = reader;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    limits.max_alloc = Some(MAX_IMAGE_ALLOC);
    reader.limits(limits);
    let img = reader.decode().map_err(|e| format!("{label}: corrupt or unsupported image: {e}"))?;
    let rgba = img.into_rgba8();
    let (width, height) = rgba.dimensions();
    if width == 0 || height == 0 {
        return Err(format!("{label}: image is empty ({width}x{height})"));
    }
    Ok(Image { width, height, rgba8: rgba.into_raw() })
}
