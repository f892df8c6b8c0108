//! Rounding-error bounds for f32 arithmetic (Higham, "Accuracy and
//! Stability of Numerical Algorithms", 3.1; pbrt-v4 6.8.1): a sum or product
//! of n rounded f32 operations is within `gamma(n)` relative of the exact
//! result, `gamma(n) = n u / (1 - n u)` with the unit roundoff `u = 2^-24`.

/// The f32 unit roundoff 2^-24, as f64 (exact).
pub const UNIT_ROUNDOFF: f64 = f32::EPSILON as f64 * 0.5;

/// `gamma(n)` rounded to f32 (for bounds applied in f32 kernels).
pub const fn gamma(n: i32) -> f32 {
    let e = f32::EPSILON * 0.5;
    (n as f32 * e) / (1.0 - n as f32 * e)
}

/// `gamma(n)` in f64 (for bounds computed once, e.g. per instance or by the
/// f64 reference).
pub const fn gamma64(n: f64) -> f64 {
    let e = n * UNIT_ROUNDOFF;
    e / (1.0 - e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_matches_its_definition() {
        assert_eq!(UNIT_ROUNDOFF, 2f64.powi(-24));
        assert_eq!(gamma64(3.0), 3.0 * 2f64.powi(-24) / (1.0 - 3.0 * 2f64.powi(-24)));
        assert!((gamma(3) as f64 / gamma64(3.0) - 1.0).abs() < 1e-7);
        // One rounded product really stays within gamma(1) of the exact one.
        let (a, b) = (1.1f32, 3.3f32);
        let exact = a as f64 * b as f64;
        assert!(((a * b) as f64 - exact).abs() <= gamma64(1.0) * exact);
    }
}
