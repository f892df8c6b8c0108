//! SIMD lane types for the packet traversal kernels, with run-time dispatch.
//!
//! A kernel is written once, generic over a [`Simd`] *token*, and run by
//! [`dispatch`] with the widest instruction set the CPU has (or the one
//! asked for). Tokens are zero-sized proofs that the CPU supports an
//! instruction set: [`x86::Sse41`], [`x86::Avx2`] and [`x86::Avx512`] can
//! only be obtained after `is_x86_feature_detected!` said yes, and lane
//! values ([`Simd::F`], [`Simd::M`]) can only be made through a token, so
//! holding one proves the instructions behind its methods exist. [`soft`]
//! is the portable fallback: plain arrays with exactly the same per-lane
//! semantics, which the SIMD paths are tested against.
//!
//! Semantics every implementation keeps (they are those of the scalar
//! kernels, so packet results are bit-identical to single-ray ones):
//! - `+ - * /` are single IEEE operations (no FMA contraction, no
//!   approximate reciprocal);
//! - `min(a, b)` is `if a < b { a } else { b }` and `max(a, b)` is
//!   `if a > b { a } else { b }` (glam's `Vec3::min/max` and x86 `minps/maxps`:
//!   with a NaN operand the *second* one is returned);
//! - comparisons are ordered (false when either side is NaN), as Rust's
//!   `<`, `<=`, `==`, `>=`, `>` on `f32`.

pub mod soft;
#[cfg(target_arch = "x86_64")]
pub mod x86;

use std::fmt;
use std::ops::{Add, BitAnd, BitOr, Div, Mul, Not, Sub};

/// A proof that some lane width's instructions can run; makes lane values.
pub trait Simd: Copy + Send + Sync + 'static {
    /// Lanes per vector: 4, 8 or 16.
    const LANES: usize;
    /// Which implementation this is (for reports and tests).
    const LEVEL: Level;
    type F: Float<M = Self::M>;
    type M: Mask;

    fn splat(self, x: f32) -> Self::F;
    /// The first `LANES` values of `s` (panics when `s` is shorter).
    fn load(self, s: &[f32]) -> Self::F;
    /// `base[idx[k]]` for every lane (panics when an index is out of bounds
    /// or `idx` is shorter than `LANES`).
    fn gather(self, base: &[f32], idx: &[u32]) -> Self::F;
    /// `gather` from several arrays with the same indices (checked once).
    #[inline(always)]
    fn gather_many<const K: usize>(self, bases: [&[f32]; K], idx: &[u32]) -> [Self::F; K] {
        // A loop, not `map`: closures do not inherit target features.
        let mut out = [self.splat(0.0); K];
        for (o, b) in out.iter_mut().zip(bases) {
            *o = self.gather(b, idx);
        }
        out
    }
    /// A mask with lane k set when bit k of `bits` is.
    fn mask(self, bits: u32) -> Self::M;
}

/// A vector of `f32` lanes.
pub trait Float: Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> {
    type M: Mask;
    /// Stores all lanes to the front of `s` (panics when `s` is shorter).
    fn store(self, s: &mut [f32]);
    /// `if self < o { self } else { o }` per lane.
    fn min(self, o: Self) -> Self;
    /// `if self > o { self } else { o }` per lane.
    fn max(self, o: Self) -> Self;
    /// Clears the sign bit.
    fn abs(self) -> Self;
    fn lt(self, o: Self) -> Self::M;
    fn le(self, o: Self) -> Self::M;
    fn gt(self, o: Self) -> Self::M;
    fn ge(self, o: Self) -> Self::M;
    fn eq(self, o: Self) -> Self::M;
    fn is_nan(self) -> Self::M;
    /// `if m { a } else { b }` per lane.
    fn select(m: Self::M, a: Self, b: Self) -> Self;
    /// Lanes as an array (only the first `LANES` entries are meaningful).
    #[inline(always)]
    fn to_array(self) -> [f32; 16] {
        let mut a = [0.0; 16];
        self.store(&mut a);
        a
    }
}

/// A per-lane boolean.
pub trait Mask: Copy + BitAnd<Output = Self> + BitOr<Output = Self> + Not<Output = Self> {
    /// Bit k set when lane k is.
    fn bits(self) -> u32;
    /// `self & !o`.
    fn and_not(self, o: Self) -> Self;
    #[inline(always)]
    fn any(self) -> bool {
        self.bits() != 0
    }
}

/// An instruction set a kernel can run with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// Portable arrays (any CPU).
    Soft,
    /// 4 lanes, SSE4.1.
    Sse41,
    /// 8 lanes, AVX2.
    Avx2,
    /// 16 lanes, AVX-512F.
    Avx512,
}

impl Level {
    pub const ALL: [Level; 4] = [Level::Soft, Level::Sse41, Level::Avx2, Level::Avx512];

    pub fn name(self) -> &'static str {
        match self {
            Level::Soft => "soft",
            Level::Sse41 => "sse4.1",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
        }
    }

    /// Lanes of this level's widest vector (the soft level emulates 4).
    pub fn lanes(self) -> usize {
        match self {
            Level::Soft | Level::Sse41 => 4,
            Level::Avx2 => 8,
            Level::Avx512 => 16,
        }
    }

    /// Whether this CPU can run it.
    pub fn available(self) -> bool {
        match self {
            Level::Soft => true,
            #[cfg(target_arch = "x86_64")]
            Level::Sse41 => x86::Sse41::new().is_some(),
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => x86::Avx2::new().is_some(),
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => x86::Avx512::new().is_some(),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The widest level this CPU runs, unless `RAYPACK_SIMD` (soft, sse4.1,
    /// avx2, avx512) asks for a narrower one. Detected once.
    pub fn best() -> Level {
        static BEST: std::sync::OnceLock<Level> = std::sync::OnceLock::new();
        *BEST.get_or_init(|| {
            let widest = Level::ALL.into_iter().rev().find(|l| l.available()).unwrap_or(Level::Soft);
            match std::env::var("RAYPACK_SIMD").ok().and_then(|v| Level::ALL.into_iter().find(|l| l.name() == v)) {
                Some(asked) if asked <= widest => asked,
                _ => widest,
            }
        })
    }

    /// The best available level with at most `lanes` lanes.
    pub fn at_most(lanes: usize) -> Level {
        let best = Level::best();
        Level::ALL.into_iter().rev().find(|l| *l <= best && l.lanes() <= lanes && l.available()).unwrap_or(Level::Soft)
    }
}

impl fmt::Display for Level {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A computation generic over the lane type, run by [`dispatch`].
pub trait Kernel {
    type Output;
    /// Implementations should be `#[inline(always)]`, so that the body is
    /// compiled with the target features of the dispatching function.
    fn run<S: Simd>(self, s: S) -> Self::Output;
}

/// Runs `k` with `level`'s lanes when the CPU has them, else with the best
/// narrower level (down to [`soft::Soft4`]).
pub fn dispatch<K: Kernel>(level: Level, k: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    {
        if level >= Level::Avx512 {
            if let Some(s) = x86::Avx512::new() {
                return x86::run_avx512(s, k);
            }
        }
        if level >= Level::Avx2 {
            if let Some(s) = x86::Avx2::new() {
                return x86::run_avx2(s, k);
            }
        }
        if level >= Level::Sse41 {
            if let Some(s) = x86::Sse41::new() {
                return x86::run_sse41(s, k);
            }
        }
    }
    let _ = level;
    k.run(soft::Soft4)
}

/// Runs `k` with portable lanes of the same width as `level` (the reference
/// the SIMD paths are tested against).
pub fn dispatch_soft<K: Kernel>(level: Level, k: K) -> K::Output {
    match level.lanes() {
        16 => k.run(soft::Soft16),
        8 => k.run(soft::Soft8),
        _ => k.run(soft::Soft4),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Edge values: signed zeros, infinities, NaN, denormals, ordinary numbers.
    const VALUES: [f32; 16] = [
        0.0,
        -0.0,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        1.0,
        -1.0,
        1e-40,
        -3.5,
        2.25,
        f32::MAX,
        f32::MIN_POSITIVE,
        -1e-45,
        7.0,
        0.1,
        -0.1,
    ];

    struct Ops<'a> {
        a: &'a [f32],
        b: &'a [f32],
    }

    impl Kernel for Ops<'_> {
        /// Bits of every op's result per lane, over all lane groups.
        type Output = Vec<u32>;
        #[inline(always)]
        fn run<S: Simd>(self, s: S) -> Vec<u32> {
            let mut out = Vec::new();
            let n = S::LANES;
            let idx: Vec<u32> = (0..n as u32).map(|k| (k * 7 + 3) % self.a.len() as u32).collect();
            for g in (0..self.a.len()).step_by(n) {
                let a = s.load(&self.a[g..]);
                let b = s.load(&self.b[g..]);
                let mut push = |v: S::F| out.extend(v.to_array()[..n].iter().map(|x| x.to_bits()));
                push(a + b);
                push(a - b);
                push(a * b);
                push(a / b);
                push(a.min(b));
                push(a.max(b));
                push(a.abs());
                push(S::F::select(a.lt(b), a, b));
                push(s.gather(self.a, &idx));
                for v in s.gather_many([self.b, self.a], &idx) {
                    push(v);
                }
                let bits = |m: S::M| m.bits() & ((1u64 << n) - 1) as u32;
                out.push(bits(a.lt(b)));
                out.push(bits(a.le(b)));
                out.push(bits(a.gt(b)));
                out.push(bits(a.ge(b)));
                out.push(bits(a.eq(b)));
                out.push(bits(a.is_nan()));
                out.push(bits(!a.eq(b)));
                out.push(bits(a.lt(b) & a.le(b)));
                out.push(bits(a.lt(b) | a.gt(b)));
                out.push(bits(a.le(b).and_not(a.eq(b))));
                out.push(bits(s.mask(0b1010_0110_1001_0111)));
            }
            out
        }
    }

    #[test]
    fn every_level_matches_the_portable_lanes() {
        let a: Vec<f32> = (0..256).map(|i| VALUES[i % 16]).collect();
        let b: Vec<f32> = (0..256).map(|i| VALUES[(i / 16) % 16]).collect();
        for level in Level::ALL {
            if !level.available() {
                println!("simd level {level} not available on this CPU: skipped");
                continue;
            }
            let got = dispatch(level, Ops { a: &a, b: &b });
            let want = dispatch_soft(level, Ops { a: &a, b: &b });
            assert_eq!(got, want, "level {level}");
        }
    }

    #[test]
    fn soft_min_max_follow_glam() {
        let a: Vec<f32> = (0..256).map(|i| VALUES[i % 16]).collect();
        let b: Vec<f32> = (0..256).map(|i| VALUES[(i / 16) % 16]).collect();
        for (&x, &y) in a.iter().zip(&b) {
            let g = glam::Vec3::splat(x).min(glam::Vec3::splat(y)).x;
            let h = glam::Vec3::splat(x).max(glam::Vec3::splat(y)).x;
            let s = soft::Soft4;
            let m = s.splat(x).min(s.splat(y)).to_array()[0];
            let n = s.splat(x).max(s.splat(y)).to_array()[0];
            assert_eq!(g.to_bits(), m.to_bits(), "min({x}, {y})");
            assert_eq!(h.to_bits(), n.to_bits(), "max({x}, {y})");
        }
    }
}
