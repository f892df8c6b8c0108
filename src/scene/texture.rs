//! Textures: decoded images with a glTF sampler, their mip-maps, and
//! filtered sampling (nearest, bilinear, trilinear by level of detail).
//!
//! Texels stay in their 8-bit encoding (4 bytes a texel, cache-friendly);
//! bytes are decoded by 256-entry tables (sRGB, and unorm `b / 255`), never
//! by `powf` or a division per sample.
//! Mip levels are box-filtered in linear space and stored in the same
//! encoding as the base image. Level 0 is the decoded image itself, which the
//! any-hit alpha test reads (`sample_alpha`), so traversal never depends on
//! a level of detail.

use std::sync::{Arc, LazyLock};

use glam::{Vec2, Vec4};
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wrap {
    Repeat,
    MirroredRepeat,
    ClampToEdge,
}

/// The glTF minification filter (glTF 2.0, 5.26 "Sampler"; the OpenGL names).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MinFilter {
    /// Base level, nearest texel.
    Nearest,
    /// Base level, bilinear.
    Linear,
    NearestMipmapNearest,
    LinearMipmapNearest,
    NearestMipmapLinear,
    /// Trilinear; also what a sampler without `minFilter` gets.
    #[default]
    LinearMipmapLinear,
}

impl MinFilter {
    /// (bilinear within a level, uses mip-maps, blends two levels)
    fn parts(self) -> (bool, bool, bool) {
        match self {
            MinFilter::Nearest => (false, false, false),
            MinFilter::Linear => (true, false, false),
            MinFilter::NearestMipmapNearest => (false, true, false),
            MinFilter::LinearMipmapNearest => (true, true, false),
            MinFilter::NearestMipmapLinear => (false, true, true),
            MinFilter::LinearMipmapLinear => (true, true, true),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sampler {
    pub wrap_s: Wrap,
    pub wrap_t: Wrap,
    /// Magnification filter is nearest (else bilinear).
    pub nearest: bool,
    pub min_filter: MinFilter,
}

impl Default for Sampler {
    fn default() -> Self {
        Sampler { wrap_s: Wrap::Repeat, wrap_t: Wrap::Repeat, nearest: false, min_filter: MinFilter::default() }
    }
}

/// Decoded RGBA8 pixels, shared between textures that use the same image.
#[derive(Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// Row-major RGBA8, top row first (glTF uv (0,0) is the top-left corner).
    pub rgba8: Vec<u8>,
}

/// Mip levels 1.. of an image (level 0 is the image), each half the size
/// of the one before (rounded down, at least 1).
#[derive(Debug, Default, PartialEq)]
pub struct MipChain {
    /// How the levels were filtered.
    pub usage: MipUse,
    pub levels: Vec<Image>,
}

/// How materials use a texture, which decides how its levels are filtered.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MipUse {
    /// Colors, filtered in linear light (else data, filtered as stored).
    pub srgb: bool,
    /// Alpha-tested: texel alpha at or above this passes. Each level's alpha
    /// is then scaled to keep the base level's coverage (see `coverage_scale`).
    pub alpha_cutoff: Option<f32>,
}

impl MipUse {
    pub const DATA: MipUse = MipUse { srgb: false, alpha_cutoff: None };
    pub const COLOR: MipUse = MipUse { srgb: true, alpha_cutoff: None };
}

/// A glTF texture: an image plus a sampler. Raw bytes are kept; the user
/// decides whether they are sRGB (colors) or linear (data) when sampling.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub name: String,
    pub image: Arc<Image>,
    pub sampler: Sampler,
    /// Empty until [`build_mips`] (then sampling minifies through it).
    pub mips: Arc<MipChain>,
    /// 0.5 log2(width * height): added to a uv-space level of detail.
    texel_lod: f32,
}

/// sRGB-encoded byte to linear float (IEC 61966-2-1), by table.
#[inline]
pub fn srgb_to_linear(c: u8) -> f32 {
    SRGB_LUT[c as usize]
}

static SRGB_LUT: LazyLock<[f32; 256]> = LazyLock::new(|| {
    let mut lut = [0.0; 256];
    for (i, v) in lut.iter_mut().enumerate() {
        let c = i as f32 / 255.0;
        *v = if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) };
    }
    lut
});

/// Byte `b` to `b as f32 / 255.0` (the same bits), by table: a load where
/// the decode of every texel channel would otherwise divide.
static UNORM_LUT: [f32; 256] = {
    let mut lut = [0.0; 256];
    let mut i = 0;
    while i < 256 {
        lut[i] = i as f32 / 255.0;
        i += 1;
    }
    lut
};

/// The table a texture's RGB bytes decode through: sRGB (colors) or unorm (data).
#[inline]
fn rgb_table(srgb: bool) -> &'static [f32; 256] {
    if srgb {
        &SRGB_LUT
    } else {
        &UNORM_LUT
    }
}

/// Linear [0, 1] in 2^16 steps to the sRGB byte whose decoded value is
/// nearest (the steps are finer than any byte's interval, so at most values
/// within 2^-17 of a decision point round the other way); for mip levels.
static SRGB_ENCODE: LazyLock<Vec<u8>> = LazyLock::new(|| {
    let lut = &*SRGB_LUT;
    let mid: Vec<f32> = (0..255).map(|i| 0.5 * (lut[i] + lut[i + 1])).collect();
    (0..=u16::MAX).map(|i| mid.partition_point(|&m| m < i as f32 / 65535.0) as u8).collect()
});

/// Linear float to an sRGB byte by table (load time only).
fn linear_to_srgb_byte(v: f32) -> u8 {
    SRGB_ENCODE[(v.clamp(0.0, 1.0) * 65535.0 + 0.5) as usize]
}

#[inline]
fn wrap(coord: i64, size: u32, mode: Wrap) -> u32 {
    let n = size as i64;
    if (0..n).contains(&coord) {
        return coord as u32;
    }
    match mode {
        Wrap::Repeat => coord.rem_euclid(n) as u32,
        Wrap::ClampToEdge => coord.clamp(0, n - 1) as u32,
        Wrap::MirroredRepeat => {
            let m = coord.rem_euclid(2 * n);
            (if m < n { m } else { 2 * n - 1 - m }) as u32
        }
    }
}

impl Image {
    #[inline(always)]
    fn texel_at(&self, byte: usize) -> [u8; 4] {
        let t = &self.rgba8[byte..byte + 4];
        [t[0], t[1], t[2], t[3]]
    }
}

/// A texel to linear float: RGB through `rgb` ([`rgb_table`]), alpha as
/// unorm. The tables hold `b / 255` divided, not multiplied by 1/255, so
/// that every level and filter decodes alike.
#[inline(always)]
fn decode_with(t: [u8; 4], rgb: &[f32; 256]) -> Vec4 {
    Vec4::new(rgb[t[0] as usize], rgb[t[1] as usize], rgb[t[2] as usize], UNORM_LUT[t[3] as usize])
}

fn decode(t: [u8; 4], srgb: bool) -> Vec4 {
    decode_with(t, rgb_table(srgb))
}

/// floor(x) as an integer, for |x| <= 1e9 (no libm call on baseline x86-64).
#[inline]
fn floor_i64(x: f32) -> i64 {
    let i = x as i64;
    i - ((i as f32) > x) as i64
}

/// Texel-space coordinates of `uv` on an image of `w` x `h`, finite and in
/// a range where i64 conversion is exact, shifted so texel centres are integers.
#[inline]
fn texel_coords(uv: Vec2, w: u32, h: u32) -> (f32, f32) {
    let uv = if uv.is_finite() { uv } else { Vec2::ZERO };
    ((uv.x * w as f32).clamp(-1e9, 1e9) - 0.5, (uv.y * h as f32).clamp(-1e9, 1e9) - 0.5)
}

/// What a nearest or bilinear lookup of one level reads: the byte offsets
/// of its texels (one, or four: top left, top right, bottom left, bottom
/// right) and the bilinear weights. Textures of one layout share it.
#[derive(Clone, Copy)]
struct Taps {
    bytes: [usize; 4],
    fx: f32,
    fy: f32,
    bilinear: bool,
}

impl Taps {
    #[inline(always)]
    fn new(width: u32, height: u32, sampler: &Sampler, uv: Vec2, bilinear: bool) -> Taps {
        let (ws, wt) = (sampler.wrap_s, sampler.wrap_t);
        let (x, y) = texel_coords(uv, width, height);
        let at = |x: u32, y: u32| 4 * (y as usize * width as usize + x as usize);
        if !bilinear {
            let (x, y) = (floor_i64(x + 0.5), floor_i64(y + 0.5));
            let b = at(wrap(x, width, ws), wrap(y, height, wt));
            return Taps { bytes: [b; 4], fx: 0.0, fy: 0.0, bilinear };
        }
        let (x0, y0) = (floor_i64(x), floor_i64(y));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let bytes = if x0 >= 0 && y0 >= 0 && x0 + 1 < width as i64 && y0 + 1 < height as i64 {
            // Inside the image: two adjacent texels from each of two rows.
            let (i, row) = (at(x0 as u32, y0 as u32), 4 * width as usize);
            [i, i + 4, i + row, i + row + 4]
        } else {
            let (xa, xb) = (wrap(x0, width, ws), wrap(x0 + 1, width, ws));
            let (ya, yb) = (wrap(y0, height, wt), wrap(y0 + 1, height, wt));
            [at(xa, ya), at(xb, ya), at(xa, yb), at(xb, yb)]
        };
        Taps { bytes, fx, fy, bilinear }
    }

    /// The filtered, decoded value of `img` (of the size the taps were made for).
    #[inline(always)]
    fn read(&self, img: &Image, rgb: &[f32; 256]) -> Vec4 {
        let a = decode_with(img.texel_at(self.bytes[0]), rgb);
        if !self.bilinear {
            return a;
        }
        let b = decode_with(img.texel_at(self.bytes[1]), rgb);
        let c = decode_with(img.texel_at(self.bytes[2]), rgb);
        let d = decode_with(img.texel_at(self.bytes[3]), rgb);
        a.lerp(b, self.fx).lerp(c.lerp(d, self.fx), self.fy)
    }
}

/// Which levels a filtered lookup reads: level `k`, blended towards level
/// `k + 1` by `f` when `f > 0`, each bilinear or nearest.
#[derive(Clone, Copy)]
struct LevelPick {
    k: usize,
    f: f32,
    bilinear: bool,
}

impl Texture {
    /// A texture without mip-maps (see [`build_mips`]).
    pub fn new(name: String, image: Arc<Image>, sampler: Sampler) -> Texture {
        let texel_lod = 0.5 * ((image.width as f32) * (image.height as f32)).log2();
        Texture { name, image, sampler, mips: Arc::default(), texel_lod }
    }

    fn level(&self, k: usize) -> &Image {
        if k == 0 {
            &self.image
        } else {
            &self.mips.levels[k - 1]
        }
    }

    /// The same base size, sampler and number of levels: every lookup reads
    /// the same texels with the same weights (see [`sample_lod_all`]).
    pub fn same_layout(&self, o: &Texture) -> bool {
        (self.image.width, self.image.height) == (o.image.width, o.image.height)
            && self.sampler == o.sampler
            && self.mips.levels.len() == o.mips.levels.len()
    }

    /// Bilinear (or nearest) sample of the base level at `uv`; `srgb`
    /// decodes RGB from sRGB. Filtering happens after decoding, in linear
    /// space. Non-finite uv reads texel (0,0).
    pub fn sample(&self, uv: Vec2, srgb: bool) -> Vec4 {
        let img = &*self.image;
        Taps::new(img.width, img.height, &self.sampler, uv, !self.sampler.nearest).read(img, rgb_table(srgb))
    }

    /// Alpha only, bilinear on the base level, for the any-hit alpha test.
    pub fn sample_alpha(&self, uv: Vec2) -> f32 {
        self.sample(uv, false).w
    }

    /// The level of detail of this texture for a footprint whose
    /// `uv_lod` = log2(footprint side in uv units) (see
    /// `render::cone`): log2 of the footprint in base-level texels.
    #[inline]
    pub fn lod(&self, uv_lod: f32) -> f32 {
        uv_lod + self.texel_lod
    }

    /// Filtered sample at level of detail `lod` (log2 of the footprint in
    /// base-level texels; <= 0 magnifies): the sampler's magnification
    /// filter on the base level, or its minification filter, trilinear by
    /// default. Levels past the last clamp to it.
    pub fn sample_lod(&self, uv: Vec2, lod: f32, srgb: bool) -> Vec4 {
        let [c] = sample_lod_all([(self, srgb)], uv, lod);
        c
    }

    /// The levels a lookup at `lod` reads.
    #[inline]
    fn pick(&self, lod: f32) -> LevelPick {
        // NaN (degenerate footprint) and magnification read the base level
        // with the magnification filter (the same values as `sample`).
        if !(lod > 0.0) {
            return LevelPick { k: 0, f: 0.0, bilinear: !self.sampler.nearest };
        }
        let (bilinear, mipmapped, blend) = self.sampler.min_filter.parts();
        let last = self.mips.levels.len();
        if !mipmapped || last == 0 {
            return LevelPick { k: 0, f: 0.0, bilinear };
        }
        let lod = lod.min(last as f32);
        if !blend {
            return LevelPick { k: (lod + 0.5) as usize, f: 0.0, bilinear };
        }
        let k = lod as usize;
        let f = if k == last { 0.0 } else { lod - k as f32 };
        LevelPick { k, f, bilinear }
    }
}

/// [`Texture::sample_lod`] of several textures of one layout
/// ([`Texture::same_layout`]) at the same `uv` and `lod`, each with its own
/// sRGB flag: the levels, texel positions and weights are worked out once
/// (a material's base color and metallic-roughness maps usually share
/// them). Each result equals its own `sample_lod` bit for bit.
#[inline]
pub fn sample_lod_all<const N: usize>(textures: [(&Texture, bool); N], uv: Vec2, lod: f32) -> [Vec4; N] {
    let first = textures[0].0;
    debug_assert!(textures.iter().all(|(t, _)| t.same_layout(first)));
    let mut tables = [&UNORM_LUT; N];
    for (table, &(_, srgb)) in tables.iter_mut().zip(&textures) {
        *table = rgb_table(srgb);
    }
    let pick = first.pick(lod);
    let mut out = [Vec4::ZERO; N];
    read_level(&textures, &tables, pick.k, uv, pick.bilinear, &mut out, None);
    if pick.f != 0.0 {
        read_level(&textures, &tables, pick.k + 1, uv, pick.bilinear, &mut out, Some(pick.f));
    }
    out
}

/// One level of [`sample_lod_all`] into `out`, or blended into it by `blend`.
/// A function with loops, not a closure or `array::map`, which the compiler
/// leaves as calls.
#[inline(always)]
fn read_level<const N: usize>(
    textures: &[(&Texture, bool); N],
    tables: &[&[f32; 256]; N],
    k: usize,
    uv: Vec2,
    bilinear: bool,
    out: &mut [Vec4; N],
    blend: Option<f32>,
) {
    let first = textures[0].0;
    let img = first.level(k);
    let taps = Taps::new(img.width, img.height, &first.sampler, uv, bilinear);
    for ((o, &(t, _)), table) in out.iter_mut().zip(textures).zip(tables) {
        let c = taps.read(t.level(k), table);
        *o = match blend {
            Some(f) => o.lerp(c, f),
            None => c,
        };
    }
}

/// Builds the mip chain of every texture (in parallel; an image shared by
/// textures of the same use is filtered once). `uses[i]` says how texture
/// `i` is used (a texture without an entry is data).
pub fn build_mips(textures: &mut [Texture], uses: &[MipUse]) {
    let mut jobs: Vec<(Arc<Image>, MipUse)> = Vec::new();
    let mut slot = Vec::with_capacity(textures.len());
    for (i, t) in textures.iter().enumerate() {
        let key = (t.image.clone(), uses.get(i).copied().unwrap_or_default());
        let j = jobs.iter().position(|(im, u)| Arc::ptr_eq(im, &key.0) && *u == key.1).unwrap_or_else(|| {
            jobs.push(key);
            jobs.len() - 1
        });
        slot.push(j);
    }
    let chains: Vec<Arc<MipChain>> = jobs.par_iter().map(|(image, usage)| Arc::new(mip_chain(image, *usage))).collect();
    for (t, j) in textures.iter_mut().zip(slot) {
        t.mips = chains[j].clone();
    }
}

/// Levels 1.. of `image`: each an exact box filter of the level before over
/// its footprint (2x2 texels for even sides; fractional weights on odd
/// sides, so no texel is dropped or counted twice), computed in linear
/// float from the unquantised level before and then encoded to 8 bits.
/// With an alpha cutoff, each encoded level's alpha is scaled to keep the
/// base level's coverage (the filtered chain itself stays unscaled).
pub fn mip_chain(image: &Image, usage: MipUse) -> MipChain {
    let srgb = usage.srgb;
    let (mut w, mut h) = (image.width as usize, image.height as usize);
    let mut cur: Vec<Vec4> = image.rgba8.chunks_exact(4).map(|t| decode([t[0], t[1], t[2], t[3]], srgb)).collect();
    let base_coverage = usage.alpha_cutoff.map(|c| (c, coverage(&cur, c, 1.0)));
    let mut levels = Vec::new();
    while w > 1 || h > 1 {
        let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
        let (wx, wy) = (box_weights(w, nw), box_weights(h, nh));
        // Horizontal pass (rows in parallel), then vertical.
        let mut tmp = vec![Vec4::ZERO; nw * h];
        tmp.par_chunks_mut(nw).enumerate().for_each(|(y, row)| {
            for (x, out) in row.iter_mut().enumerate() {
                *out = wx[x].iter().map(|&(i, f)| cur[y * w + i] * f).sum();
            }
        });
        let mut next = vec![Vec4::ZERO; nw * nh];
        next.par_chunks_mut(nw).enumerate().for_each(|(y, row)| {
            for (x, out) in row.iter_mut().enumerate() {
                *out = wy[y].iter().map(|&(j, f)| tmp[j * nw + x] * f).sum();
            }
        });
        let alpha_scale = base_coverage.map_or(1.0, |(cutoff, target)| coverage_scale(&next, cutoff, target));
        let rgba8 = next.iter().flat_map(|c| encode(c.with_w((c.w * alpha_scale).min(1.0)), srgb)).collect();
        levels.push(Image { width: nw as u32, height: nh as u32, rgba8 });
        (cur, w, h) = (next, nw, nh);
    }
    MipChain { usage, levels }
}

/// The fraction of `texels` whose alpha, times `scale`, passes `cutoff`.
fn coverage(texels: &[Vec4], cutoff: f32, scale: f32) -> f32 {
    let passing = texels.iter().filter(|t| (t.w * scale).min(1.0) >= cutoff).count();
    passing as f32 / texels.len().max(1) as f32
}

/// The alpha scale that gives a filtered level the `target` coverage at
/// `cutoff`: box-filtered alpha regresses to the mean, so alpha-tested
/// foliage thins out (or fills in) with distance unless each level's alpha
/// is rescaled (I. Castaño, "Computing Alpha Mipmaps", 2010: a bisection
/// on the scale, coverage being monotonic in it).
fn coverage_scale(level: &[Vec4], cutoff: f32, target: f32) -> f32 {
    // Within a texel of the target already: alpha stays as filtered.
    if (coverage(level, cutoff, 1.0) - target).abs() * level.len() as f32 <= 1.0 {
        return 1.0;
    }
    let (mut lo, mut hi) = (0.0f32, 4.0f32);
    if coverage(level, cutoff, hi) < target {
        return hi;
    }
    for _ in 0..20 {
        let mid = 0.5 * (lo + hi);
        if coverage(level, cutoff, mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    // The smallest scale found that reaches the target, or the one just
    // below it if that lands nearer (coverage moves in steps of a texel).
    let (at_lo, at_hi) = (coverage(level, cutoff, lo), coverage(level, cutoff, hi));
    if (target - at_lo).abs() < (at_hi - target).abs() {
        lo
    } else {
        hi
    }
}

/// For each of `m` output texels over `n` input texels, the inputs its
/// box [i n/m, (i+1) n/m) covers and their weights (summing to 1).
fn box_weights(n: usize, m: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = n as f64 / m as f64;
    (0..m)
        .map(|i| {
            let (lo, hi) = (i as f64 * scale, (i + 1) as f64 * scale);
            (lo.floor() as usize..(hi.ceil() as usize).min(n))
                .map(|j| {
                    let cover = (hi.min(j as f64 + 1.0) - lo.max(j as f64)).max(0.0);
                    (j, (cover / scale) as f32)
                })
                .filter(|&(_, f)| f > 0.0)
                .collect()
        })
        .collect()
}

fn encode(c: Vec4, srgb: bool) -> [u8; 4] {
    let lin = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    if srgb {
        [linear_to_srgb_byte(c.x), linear_to_srgb_byte(c.y), linear_to_srgb_byte(c.z), lin(c.w)]
    } else {
        [lin(c.x), lin(c.y), lin(c.z), lin(c.w)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tex(w: u32, h: u32, px: &[[u8; 4]], wrap: Wrap) -> Texture {
        let sampler = Sampler { wrap_s: wrap, wrap_t: wrap, ..Sampler::default() };
        Texture::new("t".into(), Arc::new(Image { width: w, height: h, rgba8: px.concat() }), sampler)
    }

    #[test]
    fn wrap_modes() {
        assert_eq!(wrap(-1, 4, Wrap::Repeat), 3);
        assert_eq!(wrap(5, 4, Wrap::Repeat), 1);
        assert_eq!(wrap(-1, 4, Wrap::ClampToEdge), 0);
        assert_eq!(wrap(9, 4, Wrap::ClampToEdge), 3);
        assert_eq!(wrap(4, 4, Wrap::MirroredRepeat), 3);
        assert_eq!(wrap(-1, 4, Wrap::MirroredRepeat), 0);
        assert_eq!(wrap(2, 4, Wrap::MirroredRepeat), 2);
    }

    #[test]
    fn bilinear_midpoint_and_texel_centres() {
        let t = tex(2, 1, &[[0, 0, 0, 0], [255, 255, 255, 255]], Wrap::ClampToEdge);
        let centre0 = t.sample(Vec2::new(0.25, 0.5), false);
        assert_eq!(centre0, Vec4::ZERO);
        let mid = t.sample(Vec2::new(0.5, 0.5), false);
        assert!((mid.x - 0.5).abs() < 1e-6 && (mid.w - 0.5).abs() < 1e-6);
        assert_eq!(t.sample(Vec2::new(f32::NAN, 0.0), false), Vec4::ZERO);
    }

    #[test]
    fn srgb_decode_endpoints_and_encode_round_trip() {
        assert_eq!(srgb_to_linear(0), 0.0);
        assert!((srgb_to_linear(255) - 1.0).abs() < 1e-6);
        assert!((srgb_to_linear(188) - 0.5).abs() < 0.01);
        for b in 0..=255u8 {
            assert_eq!(linear_to_srgb_byte(srgb_to_linear(b)), b);
            // The unorm table is the division at run time, bit for bit.
            let runtime_division = std::hint::black_box(b) as f32 / std::hint::black_box(255.0f32);
            assert_eq!(UNORM_LUT[b as usize].to_bits(), runtime_division.to_bits(), "{b}");
        }
    }

    #[test]
    fn box_filter_levels_of_an_even_image() {
        // 4x2 linear data: level 1 is 2x1 of 2x2 averages, level 2 is 1x1.
        let px = [[0, 0, 0, 0], [100, 0, 0, 0], [200, 0, 0, 0], [40, 0, 0, 0]];
        let row2 = [[20, 0, 0, 0], [80, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]];
        let img = Image { width: 4, height: 2, rgba8: [px, row2].concat().concat() };
        let chain = mip_chain(&img, MipUse::DATA);
        assert_eq!(chain.levels.len(), 2);
        assert_eq!((chain.levels[0].width, chain.levels[0].height), (2, 1));
        assert_eq!(chain.levels[0].rgba8[0], 50); // (0 + 100 + 20 + 80) / 4
        assert_eq!(chain.levels[0].rgba8[4], 60); // (200 + 40 + 0 + 0) / 4
        assert_eq!((chain.levels[1].width, chain.levels[1].height), (1, 1));
        assert_eq!(chain.levels[1].rgba8[0], 55);
    }

    #[test]
    fn odd_sides_weigh_every_texel_by_its_coverage() {
        // 3x1 -> 1x1: the exact mean of the three texels, not of two.
        let img = Image { width: 3, height: 1, rgba8: [[30u8, 0, 0, 255], [60, 0, 0, 255], [240, 0, 0, 255]].concat() };
        let chain = mip_chain(&img, MipUse::DATA);
        assert_eq!(chain.levels.len(), 1);
        assert_eq!(chain.levels[0].rgba8[..4], [110, 0, 0, 255]);
        // 5 -> 2: weights 1, 1, 0.5 | 0.5, 1, 1 (over 2.5 texels each).
        let w = box_weights(5, 2);
        assert_eq!(w[0], vec![(0, 0.4), (1, 0.4), (2, 0.2)]);
        assert_eq!(w[1], vec![(2, 0.2), (3, 0.4), (4, 0.4)]);
        // A 7x5 image reaches 1x1 through 3x2 and 1x1.
        let big = Image { width: 7, height: 5, rgba8: vec![128; 7 * 5 * 4] };
        let sizes: Vec<_> = mip_chain(&big, MipUse::COLOR).levels.iter().map(|l| (l.width, l.height)).collect();
        assert_eq!(sizes, vec![(3, 2), (1, 1)]);
    }

    #[test]
    fn srgb_levels_average_in_linear_light() {
        // Black and white average to linear 0.5, which is sRGB 188, not 128.
        let img = Image { width: 2, height: 1, rgba8: [[0u8, 0, 0, 255], [255, 255, 255, 255]].concat() };
        assert_eq!(mip_chain(&img, MipUse::COLOR).levels[0].rgba8[..4], [188, 188, 188, 255]);
        assert_eq!(mip_chain(&img, MipUse::DATA).levels[0].rgba8[..4], [128, 128, 128, 255]);
    }

    #[test]
    fn alpha_tested_levels_keep_the_base_coverage() {
        // Foliage-like: alpha noise (uniform in [0, 0.77]) whose mean lies
        // below the cutoff 0.5, so 35% of the base texels pass.
        let (w, h) = (64u32, 64u32);
        let px: Vec<[u8; 4]> =
            (0..w * h).map(|i| [30, 140, 20, ((i.wrapping_mul(2654435761) >> 16) % 197) as u8]).collect();
        let img = Image { width: w, height: h, rgba8: px.concat() };
        let cov = |l: &Image| {
            let a: Vec<u8> = l.rgba8.chunks_exact(4).map(|t| t[3]).collect();
            a.iter().filter(|&&a| a as f32 / 255.0 >= 0.5).count() as f32 / a.len() as f32
        };
        let base = cov(&img);
        assert!((base - 0.35).abs() < 0.03, "{base}");
        let plain = mip_chain(&img, MipUse::COLOR);
        let kept = mip_chain(&img, MipUse { srgb: true, alpha_cutoff: Some(0.5) });
        assert_eq!(plain.levels.len(), kept.levels.len());
        for (k, (p, c)) in plain.levels.iter().zip(&kept.levels).enumerate() {
            let n = (c.width * c.height) as f32;
            if n >= 16.0 {
                let got = cov(c);
                assert!((got - base).abs() <= 1.0 / n + 0.02, "level {}: coverage {got}, base {base}", k + 1);
            }
            // Only alpha is rescaled.
            let rgb = |l: &Image| l.rgba8.chunks_exact(4).flat_map(|t| [t[0], t[1], t[2]]).collect::<Vec<_>>();
            assert_eq!(rgb(p), rgb(c), "level {}", k + 1);
        }
        // Plain box-filtered alpha regresses to the mean: the foliage thins out.
        assert!(cov(&plain.levels[2]) < 0.5 * base, "{}", cov(&plain.levels[2]));
        // An opaque texture in an alpha-tested material stays opaque.
        let opaque = Image { width: 8, height: 8, rgba8: [10u8, 20, 30, 255].repeat(64) };
        let chain = mip_chain(&opaque, MipUse { srgb: true, alpha_cutoff: Some(0.5) });
        assert!(chain.levels.iter().all(|l| l.rgba8.chunks_exact(4).all(|t| t[3] == 255)));
    }

    #[test]
    fn wrap_modes_apply_on_every_level() {
        // 4x4 with a bright left column: level 1 (2x2) has it in its left texels.
        let mut px = vec![[0u8, 0, 0, 255]; 16];
        for y in 0..4 {
            px[y * 4] = [255, 255, 255, 255];
        }
        for (wrap, right_edge) in [(Wrap::Repeat, 0.25), (Wrap::ClampToEdge, 0.0)] {
            let mut t = tex(4, 4, &px, wrap);
            build_mips(std::slice::from_mut(&mut t), &[MipUse::DATA]);
            // Just past the right edge of level 1: repeat blends in the
            // left (bright) column, clamp stays at the dark right column.
            let s = t.sample_lod(Vec2::new(0.999, 0.5), 1.0, false);
            assert!((s.x - right_edge).abs() < 0.01, "{wrap:?}: {s}");
        }
    }

    #[test]
    fn textures_of_one_layout_sampled_together_equal_their_own_samples() {
        // Two different 16x8 images, one read as sRGB, one as data, under every minFilter.
        let px = |k: u32| -> Vec<[u8; 4]> {
            (0..128u32)
                .map(|i| [(i * 7 + k) as u8, (i * 13) as u8 ^ k as u8, (i * 31 + 5 * k) as u8, (i * 3) as u8])
                .collect()
        };
        let (mut a, mut b) = (tex(16, 8, &px(1), Wrap::Repeat), tex(16, 8, &px(90), Wrap::Repeat));
        build_mips(std::slice::from_mut(&mut a), &[MipUse::COLOR]);
        build_mips(std::slice::from_mut(&mut b), &[MipUse::DATA]);
        assert!(a.same_layout(&b));
        for filter in [
            MinFilter::Nearest,
            MinFilter::LinearMipmapNearest,
            MinFilter::NearestMipmapLinear,
            MinFilter::LinearMipmapLinear,
        ] {
            a.sampler.min_filter = filter;
            b.sampler.min_filter = filter;
            for i in 0..200 {
                let uv = Vec2::new(i as f32 * 0.0377 - 2.1, 1.7 - i as f32 * 0.0213);
                let lod = i as f32 * 0.031 - 1.0;
                let [sa, sb] = sample_lod_all([(&a, true), (&b, false)], uv, lod);
                assert_eq!(
                    (sa, sb),
                    (a.sample_lod(uv, lod, true), b.sample_lod(uv, lod, false)),
                    "{filter:?} {uv} {lod}"
                );
            }
        }
        // A different size or sampler is another layout.
        assert!(!a.same_layout(&tex(8, 8, &px(1)[..64], Wrap::Repeat)));
        b.sampler.wrap_s = Wrap::ClampToEdge;
        assert!(!a.same_layout(&b));
    }

    #[test]
    fn lod_selects_levels_and_filters() {
        // 8x8 with every level a flat, distinct value would need non-box
        // data; use a checkerboard: level 0 alternates, level 1+ is grey.
        let px: Vec<[u8; 4]> =
            (0..64).map(|i| if (i % 8 + i / 8) % 2 == 0 { [255, 255, 255, 255] } else { [0, 0, 0, 255] }).collect();
        let mut t = tex(8, 8, &px, Wrap::Repeat);
        build_mips(std::slice::from_mut(&mut t), &[MipUse::DATA]);
        assert_eq!(t.mips.levels.len(), 3);
        let centre = Vec2::splat(0.5 / 8.0);
        assert_eq!(t.sample_lod(centre, 0.0, false).x, 1.0, "magnified: base texel");
        assert!((t.sample_lod(centre, 1.0, false).x - 128.0 / 255.0).abs() < 1e-6);
        // Halfway between levels 0 and 1: the blend of the two.
        let half = t.sample_lod(centre, 0.5, false).x;
        assert!((half - (1.0 + 128.0 / 255.0) / 2.0).abs() < 1e-6, "{half}");
        // Past the last level: clamped to it; NaN and negative: base level.
        assert_eq!(t.sample_lod(centre, 40.0, false), t.sample_lod(centre, 3.0, false));
        assert_eq!(t.sample_lod(centre, f32::NAN, false), t.sample(centre, false));
        // minFilter LINEAR ignores the mips; NEAREST_MIPMAP_NEAREST rounds the level.
        t.sampler.min_filter = MinFilter::Linear;
        assert_eq!(t.sample_lod(centre, 2.0, false), t.sample(centre, false));
        t.sampler.min_filter = MinFilter::NearestMipmapNearest;
        assert_eq!(t.sample_lod(centre, 0.4, false).x, 1.0);
        assert!((t.sample_lod(centre, 0.6, false).x - 128.0 / 255.0).abs() < 1e-6);
        // Magnified sampling is `sample` bit for bit, inside and across the edges.
        t.sampler.min_filter = MinFilter::LinearMipmapLinear;
        for i in 0..50 {
            let uv = Vec2::new(i as f32 * 0.0731 - 1.3, 0.9 - i as f32 * 0.047);
            assert_eq!(t.sample_lod(uv, -1.0, true), t.sample(uv, true), "{uv}");
            assert_eq!(t.sample_lod(uv, 0.0, false), t.sample(uv, false), "{uv}");
        }
        // lod(): a footprint of one base texel is level 0.
        assert_eq!(t.lod(-3.0), 0.0);
    }
}
