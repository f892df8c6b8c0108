//! Image error against the reference image, on the tonemapped LDR images
//! (exposure 1, sRGB 8-bit, as shown and saved): FLIP (Andersson et al.
//! 2020, "FLIP: A Difference Evaluator for Alternating Images", through
//! NVIDIA's implementation in the `nv-flip` crate, at its default 67
//! pixels per degree) and PSNR.

use std::path::Path;

use glam::Vec3;
use serde::Serialize;

use crate::render::Frame;

/// The errors of one image.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImageError {
    pub flip_mean: f64,
    pub flip_p95: f64,
    pub flip_p99: f64,
    /// dB over the sRGB-encoded [0, 1] channels; None where the images are
    /// identical.
    pub psnr: Option<f64>,
}

/// The 8-bit sRGB RGB of `frame` at exposure 1.
fn rgb8(frame: &Frame) -> Vec<u8> {
    frame.to_rgba8(1.0).chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect()
}

/// FLIP's per-pixel error map (0..1) of `test` against `reference`.
pub fn flip_map(reference: &Frame, test: &Frame) -> Vec<f32> {
    assert_eq!((reference.width, reference.height), (test.width, test.height), "FLIP needs equal sizes");
    let (w, h) = (reference.width, reference.height);
    let r = nv_flip::FlipImageRgb8::with_data(w, h, &rgb8(reference));
    let t = nv_flip::FlipImageRgb8::with_data(w, h, &rgb8(test));
    nv_flip::flip(r, t, nv_flip::DEFAULT_PIXELS_PER_DEGREE).to_vec()
}

/// Mean and percentiles of a FLIP map, and the PSNR of the two images.
pub fn compare(reference: &Frame, test: &Frame) -> (ImageError, Vec<f32>) {
    let map = flip_map(reference, test);
    let mut sorted = map.clone();
    sorted.sort_by(f32::total_cmp);
    let pct = |p: f64| sorted.get(((sorted.len().max(1) - 1) as f64 * p).round() as usize).map_or(0.0, |&v| v as f64);
    let mean = map.iter().map(|&v| v as f64).sum::<f64>() / map.len().max(1) as f64;
    let e = ImageError { flip_mean: mean, flip_p95: pct(0.95), flip_p99: pct(0.99), psnr: psnr(reference, test) };
    (e, map)
}

/// Peak signal-to-noise ratio of the tonemapped 8-bit images in dB, None
/// when they are identical.
pub fn psnr(reference: &Frame, test: &Frame) -> Option<f64> {
    let (a, b) = (rgb8(reference), rgb8(test));
    let se: f64 = a.iter().zip(&b).map(|(&x, &y)| ((x as f64 - y as f64) / 255.0).powi(2)).sum();
    let mse = se / a.len().max(1) as f64;
    (mse > 0.0).then(|| -10.0 * mse.log10())
}

/// Writes a FLIP map as a PNG with FLIP's magma colour map.
pub fn save_map(map: &[f32], width: u32, height: u32, path: &Path) -> Result<(), image::ImageError> {
    let img = nv_flip::FlipImageFloat::with_data(width, height, map);
    let rgb = img.apply_color_lut(&nv_flip::magma_lut()).to_vec();
    image::save_buffer(path, &rgb, width, height, image::ColorType::Rgb8)
}

/// `frame` resampled to `width` x `height` (bilinear in linear light, pixel
/// centres aligned), for comparing a reduced-resolution render.
pub fn resample(frame: &Frame, width: u32, height: u32) -> Frame {
    if (frame.width, frame.height) == (width, height) {
        return frame.clone();
    }
    let mut out = Frame::new(width, height);
    let (sw, sh) = (frame.width as f32, frame.height as f32);
    let at = |x: i64, y: i64| {
        let x = x.clamp(0, frame.width as i64 - 1) as usize;
        let y = y.clamp(0, frame.height as i64 - 1) as usize;
        frame.pixels[y * frame.width as usize + x]
    };
    for y in 0..height {
        for x in 0..width {
            let fx = (x as f32 + 0.5) * sw / width as f32 - 0.5;
            let fy = (y as f32 + 0.5) * sh / height as f32 - 0.5;
            let (x0, y0) = (fx.floor(), fy.floor());
            let (tx, ty) = (fx - x0, fy - y0);
            let (x0, y0) = (x0 as i64, y0 as i64);
            let top: Vec3 = at(x0, y0).lerp(at(x0 + 1, y0), tx);
            let bottom: Vec3 = at(x0, y0 + 1).lerp(at(x0 + 1, y0 + 1), tx);
            out.pixels[(y * width + x) as usize] = top.lerp(bottom, ty);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth test image with edges (FLIP reacts to both).
    fn picture(w: u32, h: u32) -> Frame {
        let mut f = Frame::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let checker = ((x / 8 + y / 8) % 2) as f32;
                f.pixels[(y * w + x) as usize] =
                    Vec3::new(x as f32 / w as f32, y as f32 / h as f32, 0.2 + 0.5 * checker);
            }
        }
        f
    }

    fn noisy(f: &Frame, amplitude: f32, seed: u32) -> Frame {
        let mut out = f.clone();
        let mut s = seed;
        for p in &mut out.pixels {
            let mut n = || {
                s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
            };
            *p = (*p + Vec3::new(n(), n(), n()) * amplitude).max(Vec3::ZERO);
        }
        out
    }

    #[test]
    fn flip_of_an_image_against_itself_is_zero_and_grows_with_noise() {
        let f = picture(96, 64);
        let (same, map) = compare(&f, &f);
        assert_eq!(same.flip_mean, 0.0);
        assert!(map.iter().all(|&v| v == 0.0));
        assert_eq!(same.psnr, None);
        let mut last = 0.0;
        let mut last_psnr = f64::INFINITY;
        for amplitude in [0.02, 0.1, 0.4] {
            let (e, _) = compare(&f, &noisy(&f, amplitude, 3));
            assert!(e.flip_mean > last, "amplitude {amplitude}: {e:?} after {last}");
            assert!(e.flip_p99 >= e.flip_p95 && e.flip_p95 >= 0.0 && e.flip_p99 <= 1.0);
            let p = e.psnr.unwrap();
            assert!(p < last_psnr, "{p} after {last_psnr}");
            (last, last_psnr) = (e.flip_mean, p);
        }
        // Strong noise is clearly visible (FLIP ~0.1 and above).
        assert!(last > 0.05, "{last}");
    }

    #[test]
    fn psnr_of_a_known_difference() {
        // Every channel off by one 8-bit step: MSE (1/255)^2, PSNR 48.13 dB.
        let a = Frame { width: 2, height: 1, pixels: vec![Vec3::ZERO; 2] };
        let mut b = a.clone();
        // The smallest linear value that encodes to sRGB 1 (1/255/12.92 rounds up).
        b.pixels = vec![Vec3::splat(0.5 / 255.0 / 12.92 + 1e-6); 2];
        assert!((psnr(&a, &b).unwrap() - 20.0 * 255f64.log10()).abs() < 1e-9);
    }

    #[test]
    fn resampling_keeps_flat_images_and_sizes() {
        let mut f = Frame::new(4, 2);
        f.pixels.fill(Vec3::splat(0.3));
        let g = resample(&f, 8, 4);
        assert_eq!((g.width, g.height), (8, 4));
        assert!(g.pixels.iter().all(|p| (*p - Vec3::splat(0.3)).abs().max_element() < 1e-6));
    }
}
