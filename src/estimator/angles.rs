//! Angle helpers. Every heading difference in the program goes through [`wrap_pi`], so that
//! 359° to 1° is a 2° step, never 358°.

use std::f64::consts::{PI, TAU};

/// Reduces an angle (rad) to (−π, π].
#[inline]
pub fn wrap_pi(a: f64) -> f64 {
    // Most angles are one step from the range: skip the division then.
    if a > -PI && a <= PI {
        return a;
    }
    if a > PI && a <= PI + TAU {
        return a - TAU;
    }
    if a <= -PI && a > -PI - TAU {
        return a + TAU;
    }
    let w = a.rem_euclid(TAU);
    if w > PI {
        w - TAU
    } else {
        w
    }
}

/// Reduces an angle (rad) to [0, 2π).
#[inline]
pub fn wrap_2pi(a: f64) -> f64 {
    if (0.0..TAU).contains(&a) {
        return a;
    }
    if (-TAU..0.0).contains(&a) {
        let w = a + TAU;
        // a tiny negative a rounds up to TAU itself.
        return if w >= TAU { 0.0 } else { w };
    }
    let w = a.rem_euclid(TAU);
    // rem_euclid can return TAU itself for tiny negative inputs.
    if w >= TAU {
        0.0
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps() {
        let d = |x: f64| x.to_radians();
        assert!((wrap_pi(d(359.0) - d(1.0)) - d(-2.0)).abs() < 1e-12);
        assert!((wrap_pi(d(1.0) - d(359.0)) - d(2.0)).abs() < 1e-12);
        assert_eq!(wrap_pi(PI), PI);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-12);
        assert!((wrap_2pi(d(-1.0)) - d(359.0)).abs() < 1e-12);
        assert!(wrap_2pi(-1e-18) < TAU);
        assert!(wrap_2pi(d(720.0)).abs() < 1e-12);
    }
}
