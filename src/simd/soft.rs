//! Portable lanes: arrays of `f32` with the semantics documented in
//! [`super`]. They run anywhere and are the reference the SIMD paths are
//! tested against; the compiler vectorises some of it.

use std::ops::{Add, BitAnd, BitOr, Div, Mul, Not, Sub};

use super::{Float, Level, Mask, Simd};

/// `N` portable `f32` lanes.
#[derive(Clone, Copy, Debug)]
pub struct SoftF<const N: usize>([f32; N]);

/// `N` portable mask lanes, as bits.
#[derive(Clone, Copy, Debug)]
pub struct SoftM<const N: usize>(u32);

impl<const N: usize> SoftM<N> {
    const ALL: u32 = if N >= 32 { u32::MAX } else { (1u32 << N) - 1 };
}

macro_rules! binop {
    ($tr:ident, $f:ident, $op:tt) => {
        impl<const N: usize> $tr for SoftF<N> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                SoftF(std::array::from_fn(|k| self.0[k] $op o.0[k]))
            }
        }
    };
}
binop!(Add, add, +);
binop!(Sub, sub, -);
binop!(Mul, mul, *);
binop!(Div, div, /);

impl<const N: usize> SoftF<N> {
    #[inline(always)]
    fn cmp(self, o: Self, f: impl Fn(f32, f32) -> bool) -> SoftM<N> {
        let mut b = 0;
        for k in 0..N {
            if f(self.0[k], o.0[k]) {
                b |= 1 << k;
            }
        }
        SoftM(b)
    }
}

impl<const N: usize> Float for SoftF<N> {
    type M = SoftM<N>;
    #[inline(always)]
    fn store(self, s: &mut [f32]) {
        s[..N].copy_from_slice(&self.0);
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        SoftF(std::array::from_fn(|k| if self.0[k] < o.0[k] { self.0[k] } else { o.0[k] }))
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        SoftF(std::array::from_fn(|k| if self.0[k] > o.0[k] { self.0[k] } else { o.0[k] }))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        SoftF(self.0.map(f32::abs))
    }
    #[inline(always)]
    fn lt(self, o: Self) -> SoftM<N> {
        self.cmp(o, |a, b| a < b)
    }
    #[inline(always)]
    fn le(self, o: Self) -> SoftM<N> {
        self.cmp(o, |a, b| a <= b)
    }
    #[inline(always)]
    fn gt(self, o: Self) -> SoftM<N> {
        self.cmp(o, |a, b| a > b)
    }
    #[inline(always)]
    fn ge(self, o: Self) -> SoftM<N> {
        self.cmp(o, |a, b| a >= b)
    }
    #[inline(always)]
    fn eq(self, o: Self) -> SoftM<N> {
        self.cmp(o, |a, b| a == b)
    }
    #[inline(always)]
    fn is_nan(self) -> SoftM<N> {
        self.cmp(self, |a, _| a.is_nan())
    }
    #[inline(always)]
    fn select(m: SoftM<N>, a: Self, b: Self) -> Self {
        SoftF(std::array::from_fn(|k| if m.0 & (1 << k) != 0 { a.0[k] } else { b.0[k] }))
    }
}

impl<const N: usize> BitAnd for SoftM<N> {
    type Output = Self;
    #[inline(always)]
    fn bitand(self, o: Self) -> Self {
        SoftM(self.0 & o.0)
    }
}

impl<const N: usize> BitOr for SoftM<N> {
    type Output = Self;
    #[inline(always)]
    fn bitor(self, o: Self) -> Self {
        SoftM(self.0 | o.0)
    }
}

impl<const N: usize> Not for SoftM<N> {
    type Output = Self;
    #[inline(always)]
    fn not(self) -> Self {
        SoftM(!self.0 & Self::ALL)
    }
}

impl<const N: usize> Mask for SoftM<N> {
    #[inline(always)]
    fn bits(self) -> u32 {
        self.0
    }
    #[inline(always)]
    fn and_not(self, o: Self) -> Self {
        SoftM(self.0 & !o.0)
    }
}

macro_rules! soft_token {
    ($name:ident, $n:literal, $doc:literal) => {
        #[doc = $doc]
        #[derive(Clone, Copy, Debug, Default)]
        pub struct $name;

        impl Simd for $name {
            const LANES: usize = $n;
            const LEVEL: Level = Level::Soft;
            type F = SoftF<$n>;
            type M = SoftM<$n>;
            #[inline(always)]
            fn splat(self, x: f32) -> SoftF<$n> {
                SoftF([x; $n])
            }
            #[inline(always)]
            fn load(self, s: &[f32]) -> SoftF<$n> {
                SoftF(s[..$n].try_into().expect("slice of LANES values"))
            }
            #[inline(always)]
            fn gather(self, base: &[f32], idx: &[u32]) -> SoftF<$n> {
                let idx = &idx[..$n];
                SoftF(std::array::from_fn(|k| base[idx[k] as usize]))
            }
            #[inline(always)]
            fn mask(self, bits: u32) -> SoftM<$n> {
                SoftM(bits & SoftM::<$n>::ALL)
            }
        }
    };
}

soft_token!(Soft4, 4, "4 portable lanes.");
soft_token!(Soft8, 8, "8 portable lanes.");
soft_token!(Soft16, 16, "16 portable lanes.");
