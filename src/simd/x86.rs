//! x86-64 lanes: SSE4.1 (4), AVX2 (8) and AVX-512F (16).
//!
//! Soundness: every `unsafe` block here calls an intrinsic that needs a
//! target feature. A token ([`Sse41`], [`Avx2`], [`Avx512`]) is made only by
//! its `new`, after `is_x86_feature_detected!` confirmed the feature, and a
//! lane value can only be made from a token (or from other lane values of
//! the same type), so whenever one of these functions runs, the CPU has the
//! instructions it uses. Memory is touched only through bounds-checked
//! slices (`load`, `store`) or after checking every gather index.

use std::arch::x86_64::*;
use std::ops::{Add, BitAnd, BitOr, Div, Mul, Not, Sub};

use super::{Float, Kernel, Level, Mask, Simd};

// ---------------------------------------------------------------- SSE4.1

/// Proof that SSE4.1 is available.
#[derive(Clone, Copy, Debug)]
pub struct Sse41(());

impl Sse41 {
    pub fn new() -> Option<Sse41> {
        is_x86_feature_detected!("sse4.1").then_some(Sse41(()))
    }
}

/// 4 lanes of `f32` (SSE).
#[derive(Clone, Copy, Debug)]
pub struct F32x4(__m128);

/// 4 mask lanes (all-ones or zero per lane).
#[derive(Clone, Copy, Debug)]
pub struct M32x4(__m128);

#[target_feature(enable = "sse4.1")]
fn run_sse41_inner<K: Kernel>(s: Sse41, k: K) -> K::Output {
    k.run(s)
}

/// Runs `k` with SSE4.1 lanes, compiled for SSE4.1.
pub fn run_sse41<K: Kernel>(s: Sse41, k: K) -> K::Output {
    // SAFETY: `s` proves SSE4.1 is available (see the module docs).
    unsafe { run_sse41_inner(s, k) }
}

macro_rules! vop {
    ($ty:ident, $tr:ident, $f:ident, $intr:ident) => {
        impl $tr for $ty {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                // SAFETY: a value of this type proves the feature (module docs).
                $ty(unsafe { $intr(self.0, o.0) })
            }
        }
    };
}

vop!(F32x4, Add, add, _mm_add_ps);
vop!(F32x4, Sub, sub, _mm_sub_ps);
vop!(F32x4, Mul, mul, _mm_mul_ps);
vop!(F32x4, Div, div, _mm_div_ps);
vop!(M32x4, BitAnd, bitand, _mm_and_ps);
vop!(M32x4, BitOr, bitor, _mm_or_ps);

impl Not for M32x4 {
    type Output = Self;
    #[inline(always)]
    fn not(self) -> Self {
        // SAFETY: a value of this type proves the feature (module docs).
        M32x4(unsafe { _mm_xor_ps(self.0, _mm_castsi128_ps(_mm_set1_epi32(-1))) })
    }
}

impl Mask for M32x4 {
    #[inline(always)]
    fn bits(self) -> u32 {
        // SAFETY: a value of this type proves the feature (module docs).
        unsafe { _mm_movemask_ps(self.0) as u32 }
    }
    #[inline(always)]
    fn and_not(self, o: Self) -> Self {
        // SAFETY: a value of this type proves the feature (module docs).
        M32x4(unsafe { _mm_andnot_ps(o.0, self.0) })
    }
}

impl Float for F32x4 {
    type M = M32x4;
    #[inline(always)]
    fn store(self, s: &mut [f32]) {
        let s = &mut s[..4];
        // SAFETY: `s` has 4 writable floats; the value proves the feature.
        unsafe { _mm_storeu_ps(s.as_mut_ptr(), self.0) }
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        // SAFETY: as above. minps(a, b) = a < b ? a : b.
        F32x4(unsafe { _mm_min_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        // SAFETY: as above. maxps(a, b) = a > b ? a : b.
        F32x4(unsafe { _mm_max_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn abs(self) -> Self {
        // SAFETY: as above.
        F32x4(unsafe { _mm_and_ps(self.0, _mm_castsi128_ps(_mm_set1_epi32(i32::MAX))) })
    }
    #[inline(always)]
    fn lt(self, o: Self) -> M32x4 {
        // SAFETY: as above (ordered compare).
        M32x4(unsafe { _mm_cmplt_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn le(self, o: Self) -> M32x4 {
        // SAFETY: as above.
        M32x4(unsafe { _mm_cmple_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn gt(self, o: Self) -> M32x4 {
        // SAFETY: as above.
        M32x4(unsafe { _mm_cmpgt_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn ge(self, o: Self) -> M32x4 {
        // SAFETY: as above.
        M32x4(unsafe { _mm_cmpge_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn eq(self, o: Self) -> M32x4 {
        // SAFETY: as above.
        M32x4(unsafe { _mm_cmpeq_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn is_nan(self) -> M32x4 {
        // SAFETY: as above.
        M32x4(unsafe { _mm_cmpunord_ps(self.0, self.0) })
    }
    #[inline(always)]
    fn select(m: M32x4, a: Self, b: Self) -> Self {
        // SAFETY: as above; blendv takes its second operand where m is set.
        F32x4(unsafe { _mm_blendv_ps(b.0, a.0, m.0) })
    }
}

impl Simd for Sse41 {
    const LANES: usize = 4;
    const LEVEL: Level = Level::Sse41;
    type F = F32x4;
    type M = M32x4;
    #[inline(always)]
    fn splat(self, x: f32) -> F32x4 {
        // SAFETY: `self` proves the feature.
        F32x4(unsafe { _mm_set1_ps(x) })
    }
    #[inline(always)]
    fn load(self, s: &[f32]) -> F32x4 {
        let s = &s[..4];
        // SAFETY: `s` has 4 readable floats; `self` proves the feature.
        F32x4(unsafe { _mm_loadu_ps(s.as_ptr()) })
    }
    #[inline(always)]
    fn gather(self, base: &[f32], idx: &[u32]) -> F32x4 {
        let i = &idx[..4];
        let v = [base[i[0] as usize], base[i[1] as usize], base[i[2] as usize], base[i[3] as usize]];
        self.load(&v)
    }
    #[inline(always)]
    fn mask(self, bits: u32) -> M32x4 {
        // SAFETY: `self` proves the feature.
        unsafe {
            let lane = _mm_setr_epi32(1, 2, 4, 8);
            let b = _mm_and_si128(_mm_set1_epi32(bits as i32), lane);
            M32x4(_mm_castsi128_ps(_mm_cmpeq_epi32(b, lane)))
        }
    }
}

// ---------------------------------------------------------------- AVX2

/// Proof that AVX2 is available.
#[derive(Clone, Copy, Debug)]
pub struct Avx2(());

impl Avx2 {
    pub fn new() -> Option<Avx2> {
        is_x86_feature_detected!("avx2").then_some(Avx2(()))
    }
}

/// 8 lanes of `f32` (AVX).
#[derive(Clone, Copy, Debug)]
pub struct F32x8(__m256);

/// 8 mask lanes (all-ones or zero per lane).
#[derive(Clone, Copy, Debug)]
pub struct M32x8(__m256);

#[target_feature(enable = "avx2")]
fn run_avx2_inner<K: Kernel>(s: Avx2, k: K) -> K::Output {
    k.run(s)
}

/// Runs `k` with AVX2 lanes, compiled for AVX2.
pub fn run_avx2<K: Kernel>(s: Avx2, k: K) -> K::Output {
    // SAFETY: `s` proves AVX2 is available (see the module docs).
    unsafe { run_avx2_inner(s, k) }
}

vop!(F32x8, Add, add, _mm256_add_ps);
vop!(F32x8, Sub, sub, _mm256_sub_ps);
vop!(F32x8, Mul, mul, _mm256_mul_ps);
vop!(F32x8, Div, div, _mm256_div_ps);
vop!(M32x8, BitAnd, bitand, _mm256_and_ps);
vop!(M32x8, BitOr, bitor, _mm256_or_ps);

impl Not for M32x8 {
    type Output = Self;
    #[inline(always)]
    fn not(self) -> Self {
        // SAFETY: a value of this type proves the feature (module docs).
        M32x8(unsafe { _mm256_xor_ps(self.0, _mm256_castsi256_ps(_mm256_set1_epi32(-1))) })
    }
}

impl Mask for M32x8 {
    #[inline(always)]
    fn bits(self) -> u32 {
        // SAFETY: a value of this type proves the feature (module docs).
        unsafe { _mm256_movemask_ps(self.0) as u32 }
    }
    #[inline(always)]
    fn and_not(self, o: Self) -> Self {
        // SAFETY: as above.
        M32x8(unsafe { _mm256_andnot_ps(o.0, self.0) })
    }
}

macro_rules! cmp256 {
    ($f:ident, $pred:ident) => {
        #[inline(always)]
        fn $f(self, o: Self) -> M32x8 {
            // SAFETY: a value of this type proves the feature (module docs).
            M32x8(unsafe { _mm256_cmp_ps::<$pred>(self.0, o.0) })
        }
    };
}

impl Float for F32x8 {
    type M = M32x8;
    #[inline(always)]
    fn store(self, s: &mut [f32]) {
        let s = &mut s[..8];
        // SAFETY: `s` has 8 writable floats; the value proves the feature.
        unsafe { _mm256_storeu_ps(s.as_mut_ptr(), self.0) }
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        // SAFETY: as above. vminps(a, b) = a < b ? a : b.
        F32x8(unsafe { _mm256_min_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        // SAFETY: as above. vmaxps(a, b) = a > b ? a : b.
        F32x8(unsafe { _mm256_max_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn abs(self) -> Self {
        // SAFETY: as above.
        F32x8(unsafe { _mm256_and_ps(self.0, _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX))) })
    }
    cmp256!(lt, _CMP_LT_OQ);
    cmp256!(le, _CMP_LE_OQ);
    cmp256!(gt, _CMP_GT_OQ);
    cmp256!(ge, _CMP_GE_OQ);
    cmp256!(eq, _CMP_EQ_OQ);
    #[inline(always)]
    fn is_nan(self) -> M32x8 {
        // SAFETY: as above.
        M32x8(unsafe { _mm256_cmp_ps::<_CMP_UNORD_Q>(self.0, self.0) })
    }
    #[inline(always)]
    fn select(m: M32x8, a: Self, b: Self) -> Self {
        // SAFETY: as above; blendv takes its second operand where m is set.
        F32x8(unsafe { _mm256_blendv_ps(b.0, a.0, m.0) })
    }
}

impl Simd for Avx2 {
    const LANES: usize = 8;
    const LEVEL: Level = Level::Avx2;
    type F = F32x8;
    type M = M32x8;
    #[inline(always)]
    fn splat(self, x: f32) -> F32x8 {
        // SAFETY: `self` proves the feature.
        F32x8(unsafe { _mm256_set1_ps(x) })
    }
    #[inline(always)]
    fn load(self, s: &[f32]) -> F32x8 {
        let s = &s[..8];
        // SAFETY: `s` has 8 readable floats; `self` proves the feature.
        F32x8(unsafe { _mm256_loadu_ps(s.as_ptr()) })
    }
    #[inline(always)]
    fn gather(self, base: &[f32], idx: &[u32]) -> F32x8 {
        let i = &idx[..8];
        let ok = i.iter().fold(true, |ok, &k| ok & ((k as usize) < base.len()));
        assert!(ok, "gather index out of bounds");
        // SAFETY: every index was checked to be inside `base` (and below
        // 2^31, as base.len() <= isize::MAX / 4); `self` proves the feature.
        unsafe {
            let vi = _mm256_loadu_si256(i.as_ptr() as *const __m256i);
            F32x8(_mm256_i32gather_ps::<4>(base.as_ptr(), vi))
        }
    }
    #[inline(always)]
    fn gather_many<const K: usize>(self, bases: [&[f32]; K], idx: &[u32]) -> [F32x8; K] {
        let i = &idx[..8];
        let len = bases.iter().fold(usize::MAX, |m, b| m.min(b.len()));
        let ok = i.iter().fold(true, |ok, &k| ok & ((k as usize) < len));
        assert!(ok, "gather index out of bounds");
        // SAFETY: every index was checked to be inside every base (and below
        // 2^31); `self` proves the feature. (A loop, not `map`: closures do
        // not inherit target features.)
        unsafe {
            let vi = _mm256_loadu_si256(i.as_ptr() as *const __m256i);
            let mut out = [F32x8(std::mem::zeroed()); K];
            for (o, b) in out.iter_mut().zip(bases) {
                *o = F32x8(_mm256_i32gather_ps::<4>(b.as_ptr(), vi));
            }
            out
        }
    }
    #[inline(always)]
    fn mask(self, bits: u32) -> M32x8 {
        // SAFETY: `self` proves the feature.
        unsafe {
            let lane = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
            let b = _mm256_and_si256(_mm256_set1_epi32(bits as i32), lane);
            M32x8(_mm256_castsi256_ps(_mm256_cmpeq_epi32(b, lane)))
        }
    }
}

// ---------------------------------------------------------------- AVX-512

/// Proof that AVX-512F is available.
#[derive(Clone, Copy, Debug)]
pub struct Avx512(());

impl Avx512 {
    pub fn new() -> Option<Avx512> {
        (is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx2")).then_some(Avx512(()))
    }
}

/// 16 lanes of `f32` (AVX-512).
#[derive(Clone, Copy, Debug)]
pub struct F32x16(__m512);

/// 16 mask lanes (an AVX-512 mask register).
#[derive(Clone, Copy, Debug)]
pub struct M32x16(__mmask16);

#[target_feature(enable = "avx512f,avx2")]
fn run_avx512_inner<K: Kernel>(s: Avx512, k: K) -> K::Output {
    k.run(s)
}

/// Runs `k` with AVX-512 lanes, compiled for AVX-512F.
pub fn run_avx512<K: Kernel>(s: Avx512, k: K) -> K::Output {
    // SAFETY: `s` proves AVX-512F (and AVX2) are available (module docs).
    unsafe { run_avx512_inner(s, k) }
}

vop!(F32x16, Add, add, _mm512_add_ps);
vop!(F32x16, Sub, sub, _mm512_sub_ps);
vop!(F32x16, Mul, mul, _mm512_mul_ps);
vop!(F32x16, Div, div, _mm512_div_ps);

impl BitAnd for M32x16 {
    type Output = Self;
    #[inline(always)]
    fn bitand(self, o: Self) -> Self {
        M32x16(self.0 & o.0)
    }
}

impl BitOr for M32x16 {
    type Output = Self;
    #[inline(always)]
    fn bitor(self, o: Self) -> Self {
        M32x16(self.0 | o.0)
    }
}

impl Not for M32x16 {
    type Output = Self;
    #[inline(always)]
    fn not(self) -> Self {
        M32x16(!self.0)
    }
}

impl Mask for M32x16 {
    #[inline(always)]
    fn bits(self) -> u32 {
        self.0 as u32
    }
    #[inline(always)]
    fn and_not(self, o: Self) -> Self {
        M32x16(self.0 & !o.0)
    }
}

macro_rules! cmp512 {
    ($f:ident, $pred:ident) => {
        #[inline(always)]
        fn $f(self, o: Self) -> M32x16 {
            // SAFETY: a value of this type proves the feature (module docs).
            M32x16(unsafe { _mm512_cmp_ps_mask::<$pred>(self.0, o.0) })
        }
    };
}

impl Float for F32x16 {
    type M = M32x16;
    #[inline(always)]
    fn store(self, s: &mut [f32]) {
        let s = &mut s[..16];
        // SAFETY: `s` has 16 writable floats; the value proves the feature.
        unsafe { _mm512_storeu_ps(s.as_mut_ptr(), self.0) }
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        // SAFETY: as above. vminps(a, b) = a < b ? a : b.
        F32x16(unsafe { _mm512_min_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        // SAFETY: as above. vmaxps(a, b) = a > b ? a : b.
        F32x16(unsafe { _mm512_max_ps(self.0, o.0) })
    }
    #[inline(always)]
    fn abs(self) -> Self {
        // SAFETY: as above.
        F32x16(unsafe { _mm512_abs_ps(self.0) })
    }
    cmp512!(lt, _CMP_LT_OQ);
    cmp512!(le, _CMP_LE_OQ);
    cmp512!(gt, _CMP_GT_OQ);
    cmp512!(ge, _CMP_GE_OQ);
    cmp512!(eq, _CMP_EQ_OQ);
    #[inline(always)]
    fn is_nan(self) -> M32x16 {
        // SAFETY: as above.
        M32x16(unsafe { _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(self.0, self.0) })
    }
    #[inline(always)]
    fn select(m: M32x16, a: Self, b: Self) -> Self {
        // SAFETY: as above; mask_blend takes its last operand where m is set.
        F32x16(unsafe { _mm512_mask_blend_ps(m.0, b.0, a.0) })
    }
}

impl Simd for Avx512 {
    const LANES: usize = 16;
    const LEVEL: Level = Level::Avx512;
    type F = F32x16;
    type M = M32x16;
    #[inline(always)]
    fn splat(self, x: f32) -> F32x16 {
        // SAFETY: `self` proves the feature.
        F32x16(unsafe { _mm512_set1_ps(x) })
    }
    #[inline(always)]
    fn load(self, s: &[f32]) -> F32x16 {
        let s = &s[..16];
        // SAFETY: `s` has 16 readable floats; `self` proves the feature.
        F32x16(unsafe { _mm512_loadu_ps(s.as_ptr()) })
    }
    #[inline(always)]
    fn gather(self, base: &[f32], idx: &[u32]) -> F32x16 {
        let i = &idx[..16];
        let ok = i.iter().fold(true, |ok, &k| ok & ((k as usize) < base.len()));
        assert!(ok, "gather index out of bounds");
        // SAFETY: every index was checked to be inside `base` (and below
        // 2^31); `self` proves the feature.
        unsafe {
            let vi = _mm512_loadu_si512(i.as_ptr() as *const _);
            F32x16(_mm512_i32gather_ps::<4>(vi, base.as_ptr()))
        }
    }
    #[inline(always)]
    fn gather_many<const K: usize>(self, bases: [&[f32]; K], idx: &[u32]) -> [F32x16; K] {
        let i = &idx[..16];
        let len = bases.iter().fold(usize::MAX, |m, b| m.min(b.len()));
        let ok = i.iter().fold(true, |ok, &k| ok & ((k as usize) < len));
        assert!(ok, "gather index out of bounds");
        // SAFETY: every index was checked to be inside every base (and below
        // 2^31); `self` proves the feature. (A loop, not `map`: closures do
        // not inherit target features.)
        unsafe {
            let vi = _mm512_loadu_si512(i.as_ptr() as *const _);
            let mut out = [F32x16(std::mem::zeroed()); K];
            for (o, b) in out.iter_mut().zip(bases) {
                *o = F32x16(_mm512_i32gather_ps::<4>(vi, b.as_ptr()));
            }
            out
        }
    }
    #[inline(always)]
    fn mask(self, bits: u32) -> M32x16 {
        M32x16(bits as u16)
    }
}
