//! How a straight-edged shape covers pixels, sharp or blurred by a lens's Gaussian
//! point-spread function, in closed form: the maths the generator renders with and the
//! tracker's edge model reads a blurred step with.

/// erfc(x), to a relative error below 1.2·10⁻⁷ everywhere (the Chebyshev fit of
/// Numerical Recipes §6.2); smooth, which is what rendering needs.
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// Ψ(z) = ∫ Φ from −∞ to z = z·Φ(z) + φ(z), with Φ and φ the standard normal CDF and
/// density.
pub fn psi(z: f64) -> f64 {
    let cdf = 0.5 * erfc(-z * std::f64::consts::FRAC_1_SQRT_2);
    z * cdf
        + (-0.5 * z * z).exp()
            * (0.5 * std::f64::consts::FRAC_2_SQRT_PI * std::f64::consts::FRAC_1_SQRT_2)
}

/// How much of the pixel span [p0, p1) the interval [a0, a1) covers once blurred by a
/// Gaussian of σ `sigma`: ∫ over [p0, p1) of Φ((v − a0)/σ) − Φ((v − a1)/σ) dv, in closed
/// form through Ψ. With σ = 0 it is the plain overlap.
pub fn blurred_overlap(p0: f64, p1: f64, a0: f64, a1: f64, sigma: f64) -> f64 {
    if sigma <= 0.0 {
        return overlap(p0, p1, a0, a1);
    }
    blurred_ramp(p1, a0, sigma) - blurred_ramp(p0, a0, sigma) - blurred_ramp(p1, a1, sigma)
        + blurred_ramp(p0, a1, sigma)
}

/// ∫ from −∞ to v of Φ((u − a)/σ) du = σ·Ψ((v − a)/σ): how much of (−∞, v) the blurred
/// half-line [a, ∞) covers. Beyond 6 σ from `a` it is 0 or v − a to within 10⁻⁹ σ.
pub fn blurred_ramp(v: f64, a: f64, sigma: f64) -> f64 {
    let z = (v - a) / sigma;
    if z <= -6.0 {
        0.0
    } else if z >= 6.0 {
        v - a
    } else {
        sigma * psi(z)
    }
}

/// Adds `weight` times how much of row y (the span [y, y + 1)) the blurred interval
/// [a0, a1) covers to `rows[y]`, for every row: [`blurred_overlap`] with each row
/// boundary's ramps computed once (with σ = 0, the plain overlap).
pub fn add_blurred_column(rows: &mut [f64], a0: f64, a1: f64, sigma: f64, weight: f64) {
    if sigma <= 0.0 {
        for (y, row) in rows.iter_mut().enumerate() {
            *row += weight * overlap(y as f64, y as f64 + 1.0, a0, a1);
        }
        return;
    }
    let at = |v: f64| blurred_ramp(v, a0, sigma) - blurred_ramp(v, a1, sigma);
    let mut below = at(0.0);
    for (y, row) in rows.iter_mut().enumerate() {
        let above = at(y as f64 + 1.0);
        *row += weight * (above - below);
        below = above;
    }
}

/// Length of the overlap of [a0, a1) and [b0, b1).
#[inline]
pub fn overlap(a0: f64, a1: f64, b0: f64, b1: f64) -> f64 {
    (a1.min(b1) - a0.max(b0)).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    #[test]
    fn erfc_matches_tabulated_values() {
        for (x, want) in [
            (0.0, 1.0),
            (0.5, 0.479_500_122_186_953_5),
            (1.0, 0.157_299_207_050_285_1),
            (-0.5, 1.520_499_877_813_046_5),
            (2.5, 4.069_520_174_449_59e-4),
            (4.0, 1.541_725_790_028_002e-8),
        ] {
            let got = erfc(x);
            assert!(
                ((got - want) / want).abs() < 1.2e-7,
                "erfc({x}) = {got}, not {want}"
            );
        }
    }

    #[test]
    fn the_blurred_overlap_is_the_integral_of_the_blurred_interval() {
        // Naive reference: the blurred interval's profile, integrated over the pixel by the
        // midpoint rule, the blur itself by the midpoint rule over the interval.
        let naive = |p0: f64, p1: f64, a0: f64, a1: f64, s: f64| {
            let (n, m) = (400, 2000);
            let mut total = 0.0;
            for i in 0..n {
                let v = p0 + (p1 - p0) * (i as f64 + 0.5) / n as f64;
                let mut inner = 0.0;
                for j in 0..m {
                    let u = a0 + (a1 - a0) * (j as f64 + 0.5) / m as f64;
                    inner += (-(v - u).powi(2) / (2.0 * s * s)).exp();
                }
                total += inner * (a1 - a0) / m as f64 / (s * (std::f64::consts::TAU).sqrt());
            }
            total * (p1 - p0) / n as f64
        };
        let draws = Stream::new(5, 6);
        for k in 0..12u64 {
            let a0 = 10.0 + 2.0 * draws.uniform(4 * k);
            let a1 = a0 + 0.5 + 3.0 * draws.uniform(4 * k + 1);
            let s = 0.2 + 0.8 * draws.uniform(4 * k + 2);
            let p0 = (a0 - 1.5 + 3.0 * draws.uniform(4 * k + 3)).floor();
            let (got, want) = (
                blurred_overlap(p0, p0 + 1.0, a0, a1, s),
                naive(p0, p0 + 1.0, a0, a1, s),
            );
            assert!(
                (got - want).abs() < 2e-6,
                "[{a0}, {a1}) σ {s} over [{p0}, +1): {got} vs {want}"
            );
        }
        // No blur is the plain overlap; a blur moves light between rows but keeps it all.
        assert_eq!(blurred_overlap(3.0, 4.0, 3.25, 9.0, 0.0), 0.75);
        let mut rows = vec![0.0; 40];
        add_blurred_column(&mut rows, 12.3, 30.05, 0.6, 1.0);
        let sum: f64 = rows.iter().sum();
        assert!((sum - (30.05 - 12.3)).abs() < 1e-9, "{sum}");
        for (y, r) in rows.iter().enumerate() {
            let one = blurred_overlap(y as f64, y as f64 + 1.0, 12.3, 30.05, 0.6);
            assert!((r - one).abs() < 1e-12, "row {y}: {r} vs {one}");
        }
    }
}
