//! Branch-light polynomial atan2 and sin/cos in f32 for the per-coefficient loop of PMM,
//! accurate to a few 1e-7 rad (std's are exact to an ulp but several times slower, and
//! PMM's phases are far noisier than that).

use std::f32::consts::{FRAC_PI_2, PI};

/// atan2(y, x) in (−π, π]; 0 at the origin. Abramowitz & Stegun 4.4.49 on [0, 1] (the
/// coefficients as published).
#[allow(clippy::excessive_precision)]
#[inline(always)]
pub fn atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = if ay > ax { (ax, ay) } else { (ay, ax) };
    if hi == 0.0 {
        return 0.0;
    }
    let a = lo / hi;
    let s = a * a;
    let p = -0.004_054_058_f32;
    let p = p * s + 0.021_861_229;
    let p = p * s - 0.055_909_886;
    let p = p * s + 0.096_420_044;
    let p = p * s - 0.139_085_335;
    let p = p * s + 0.199_465_360;
    let p = p * s - 0.333_298_56;
    let p = p * s + 0.999_999_33;
    let mut r = p * a;
    if ay > ax {
        r = FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 { -r } else { r }
}

/// (sin x, cos x) for |x| ≤ π (Taylor series to x¹² on [−π/2, π/2]).
#[inline(always)]
pub fn sin_cos(x: f32) -> (f32, f32) {
    let (v, flip) = if x > FRAC_PI_2 {
        (PI - x, true)
    } else if x < -FRAC_PI_2 {
        (-PI - x, true)
    } else {
        (x, false)
    };
    let s2 = v * v;
    let sin = v
        * (1.0
            + s2 * (-1.0 / 6.0
                + s2 * (1.0 / 120.0
                    + s2 * (-1.0 / 5040.0 + s2 * (1.0 / 362_880.0 + s2 * (-1.0 / 39_916_800.0))))));
    let cos = 1.0
        + s2 * (-0.5
            + s2 * (1.0 / 24.0
                + s2 * (-1.0 / 720.0
                    + s2 * (1.0 / 40_320.0 + s2 * (-1.0 / 3_628_800.0 + s2 / 479_001_600.0)))));
    (sin, if flip { -cos } else { cos })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    #[test]
    fn atan2_matches_std_on_seeded_points() {
        let s = Stream::new(3, 1);
        let mut worst = 0f64;
        for i in 0..200_000u64 {
            let (y, x) = (s.normal(2 * i) as f32, s.normal(2 * i + 1) as f32);
            let want = (y as f64).atan2(x as f64);
            worst = worst.max((atan2(y, x) as f64 - want).abs());
        }
        for (y, x) in [
            (0.0, 1.0),
            (1.0, 0.0),
            (0.0, -1.0),
            (-1.0, 0.0),
            (1.0, 1.0),
            (-2.0, -2.0),
        ] {
            let want = (y as f64).atan2(x as f64);
            worst = worst.max((atan2(y, x) as f64 - want).abs());
        }
        assert_eq!(atan2(0.0, 0.0), 0.0);
        assert!(worst < 5e-7, "largest error {worst}");
    }

    #[test]
    fn sin_cos_match_std_over_the_phase_range() {
        let mut worst = 0f64;
        for i in 0..=100_000 {
            let x = -PI + 2.0 * PI * i as f32 / 100_000.0;
            let (s, c) = sin_cos(x);
            worst = worst
                .max((s as f64 - (x as f64).sin()).abs())
                .max((c as f64 - (x as f64).cos()).abs());
        }
        assert!(worst < 5e-7, "largest error {worst}");
    }
}
