//! Operational deflection shapes from the ROIs' complex amplitudes at a resonance,
//! and the modal assurance criterion (paper eq. 26) that compares shapes.

use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// How a complex bin vector becomes a real deflection shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum OdsMethod {
    /// Rotate the vector by the one phase that makes it as real as possible, then take
    /// the real part: the default, whatever the response's phase.
    #[default]
    Real,
    /// The imaginary part of the complex amplitude, as in the paper. It collapses for a mode
    /// whose response is nearly in phase with the first frame (its amplitudes are then
    /// nearly real, and their imaginary parts mostly noise).
    Imag,
}

/// The real shape of `z` by `method`, normalised to max |value| = 1 with the largest
/// value positive (the paper's Fig. 16). All zeros stay zeros.
pub fn ods(z: &[Complex64], method: OdsMethod) -> Vec<f64> {
    let raw: Vec<f64> = match method {
        OdsMethod::Imag => z.iter().map(|c| c.im).collect(),
        OdsMethod::Real => {
            // Σ Re(z e^{−iθ})² is largest at θ = ½ arg Σ z².
            let sum: Complex64 = z.iter().map(|c| c * c).sum();
            let rot = Complex64::from_polar(1.0, -0.5 * sum.arg());
            z.iter().map(|c| (c * rot).re).collect()
        }
    };
    normalise(&raw)
}

/// `v` scaled to max |value| = 1, the value of largest magnitude positive.
pub fn normalise(v: &[f64]) -> Vec<f64> {
    let big = v
        .iter()
        .copied()
        .max_by(|a, b| a.abs().total_cmp(&b.abs()))
        .unwrap_or(0.0);
    if big == 0.0 || !big.is_finite() {
        return v.to_vec();
    }
    v.iter().map(|x| x / big).collect()
}

/// MAC of two complex shapes: |aᴴb|² / ((aᴴa)(bᴴb)); 1 for shapes that differ by a
/// complex scale, 0 for orthogonal ones (and when either is all zeros).
pub fn mac(a: &[Complex64], b: &[Complex64]) -> f64 {
    assert_eq!(a.len(), b.len(), "MAC needs shapes of equal length");
    let ab: Complex64 = a.iter().zip(b).map(|(x, y)| x.conj() * y).sum();
    let aa: f64 = a.iter().map(|x| x.norm_sqr()).sum();
    let bb: f64 = b.iter().map(|x| x.norm_sqr()).sum();
    if aa == 0.0 || bb == 0.0 {
        return 0.0;
    }
    ab.norm_sqr() / (aa * bb)
}

/// MAC of two real shapes.
pub fn mac_real(a: &[f64], b: &[f64]) -> f64 {
    let c = |v: &[f64]| {
        v.iter()
            .map(|&x| Complex64::new(x, 0.0))
            .collect::<Vec<_>>()
    };
    mac(&c(a), &c(b))
}

/// MAC of a shape with gaps (an ROI left out) and a full reference: over the entries
/// the shape has.
pub fn mac_present(a: &[Option<f64>], b: &[f64]) -> f64 {
    let (x, y): (Vec<f64>, Vec<f64>) = a
        .iter()
        .zip(b)
        .filter_map(|(x, y)| x.map(|x| (x, *y)))
        .unzip();
    mac_real(&x, &y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shape_with_gaps_is_compared_on_the_entries_it_has() {
        let full = [1.0, 2.0, -1.0, 0.5];
        let gappy = [Some(2.0), None, Some(-2.0), Some(1.0)];
        assert!((mac_present(&gappy, &full) - 1.0).abs() < 1e-15);
        assert_eq!(mac_present(&[None, None], &[1.0, 2.0]), 0.0);
    }

    fn c(re: f64, im: f64) -> Complex64 {
        Complex64::new(re, im)
    }

    #[test]
    fn mac_on_hand_computed_cases() {
        let a = [1.0, 2.0, -1.0];
        assert!((mac_real(&a, &a) - 1.0).abs() < 1e-15);
        // Scale and sign invariance.
        assert!((mac_real(&a, &[-3.0, -6.0, 3.0]) - 1.0).abs() < 1e-15);
        // Orthogonal.
        assert!(mac_real(&[1.0, 0.0, 1.0], &[1.0, 0.0, -1.0]).abs() < 1e-15);
        // [1, 1] vs [1, 0]: 1 / (2·1) = 0.5.
        assert!((mac_real(&[1.0, 1.0], &[1.0, 0.0]) - 0.5).abs() < 1e-15);
        // Complex: a complex scale of a shape is the same shape ...
        let z = [c(1.0, 2.0), c(-0.5, 0.1), c(0.0, -1.0)];
        let s = c(0.3, -2.0);
        let zs: Vec<Complex64> = z.iter().map(|x| x * s).collect();
        assert!((mac(&z, &zs) - 1.0).abs() < 1e-14);
        // ... and Hermitian: [1, i] and [1, −i] are orthogonal under aᴴb, not aᵀb.
        assert!(mac(&[c(1.0, 0.0), c(0.0, 1.0)], &[c(1.0, 0.0), c(0.0, -1.0)]).abs() < 1e-15);
        // [1, i] vs [1, 0]: |1|² / (2·1) = 0.5.
        assert!(
            (mac(&[c(1.0, 0.0), c(0.0, 1.0)], &[c(1.0, 0.0), c(0.0, 0.0)]) - 0.5).abs() < 1e-15
        );
        assert_eq!(mac_real(&[0.0, 0.0], &[1.0, 2.0]), 0.0);
    }

    #[test]
    fn the_phase_aligned_shape_survives_where_the_imaginary_part_collapses() {
        let shape = [0.2, 0.7, -0.4, 1.0];
        // A response in phase with the window: coefficients nearly real.
        let phase = Complex64::from_polar(1.0, 0.02);
        let noise = [c(0.0, 0.01), c(0.0, -0.02), c(0.0, 0.015), c(0.0, -0.01)];
        let z: Vec<Complex64> = shape
            .iter()
            .zip(&noise)
            .map(|(s, n)| phase * *s + n)
            .collect();
        let real = ods(&z, OdsMethod::Real);
        assert!(mac_real(&real, &shape) > 0.999);
        assert!((real.iter().fold(0.0f64, |m, v| m.max(v.abs())) - 1.0).abs() < 1e-12);
        assert!(mac_real(&ods(&z, OdsMethod::Imag), &shape) < 0.9);
        // In quadrature both methods agree.
        let q: Vec<Complex64> = shape.iter().map(|s| c(0.0, *s)).collect();
        assert!((mac_real(&ods(&q, OdsMethod::Imag), &shape) - 1.0).abs() < 1e-12);
        assert!((mac_real(&ods(&q, OdsMethod::Real), &shape) - 1.0).abs() < 1e-12);
        assert_eq!(ods(&q, OdsMethod::Real)[3], 1.0);
    }
}
