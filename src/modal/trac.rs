//! TRAC (paper eq. 25) and MSE between two series, both mean-removed (ours are relative
//! to the first frame, a reference's may be absolute).

/// `v` less its mean.
pub fn demeaned(v: &[f64]) -> Vec<f64> {
    let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
    v.iter().map(|x| x - m).collect()
}

/// Time response assurance criterion: (aᵀb)² / (aᵀa · bᵀb) of the mean-removed series;
/// 1 for identical shapes (any scale and sign), 0 for orthogonal ones.
pub fn trac(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "TRAC needs series of equal length");
    let (a, b) = (demeaned(a), demeaned(b));
    let ab: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    let aa: f64 = a.iter().map(|x| x * x).sum();
    let bb: f64 = b.iter().map(|x| x * x).sum();
    if aa == 0.0 || bb == 0.0 {
        return 0.0;
    }
    ab * ab / (aa * bb)
}

/// Mean squared difference of the mean-removed series.
pub fn mse(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "MSE needs series of equal length");
    let (a, b) = (demeaned(a), demeaned(b));
    a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_cases() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert!((trac(&a, &a) - 1.0).abs() < 1e-15);
        assert!((trac(&a, &[-2.0, -4.0, -6.0, -8.0]) - 1.0).abs() < 1e-15);
        // Demeaned: [1, -1, 1, -1] and [1, 1, -1, -1] are orthogonal.
        assert!(trac(&[2.0, 0.0, 2.0, 0.0], &[5.0, 5.0, 3.0, 3.0]).abs() < 1e-15);
        // [1,-1,0] vs [1,0,-1]: (1)² / (2·2) = 0.25.
        assert!((trac(&[1.0, -1.0, 0.0], &[1.0, 0.0, -1.0]) - 0.25).abs() < 1e-15);
        assert!((mse(&[1.0, 2.0], &[11.0, 12.0])).abs() < 1e-15);
        assert!((mse(&[0.0, 2.0], &[0.0, 0.0]) - 1.0).abs() < 1e-15);
    }
}
