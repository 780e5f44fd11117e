//! Fits of a series against a known sinusoid or a reference series: the measures the
//! accuracy tests, benchmarks and reports quote beside TRAC.

/// Root mean square of the mean-removed difference of two series (px when they are).
pub fn rmse(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "RMSE needs series of equal length");
    super::trac::mse(a, b).sqrt()
}

/// Amplitude of the component of `v` at `frequency_hz`, by least squares on a sine, a
/// cosine and a constant (exact for a sinusoid at that frequency, whatever its phase and
/// however many periods the series holds).
pub fn amplitude_at(v: &[f64], frequency_hz: f64, fps: f64) -> f64 {
    let w = std::f64::consts::TAU * frequency_hz / fps;
    // Normal equations of v ≈ a·sin + b·cos + c.
    let mut m = [[0.0f64; 3]; 3];
    let mut r = [0.0f64; 3];
    for (i, &x) in v.iter().enumerate() {
        let (s, c) = (w * i as f64).sin_cos();
        let basis = [s, c, 1.0];
        for (j, bj) in basis.iter().enumerate() {
            for (k, bk) in basis.iter().enumerate() {
                m[j][k] += bj * bk;
            }
            r[j] += bj * x;
        }
    }
    let [a, b, _] = solve3(m, r);
    a.hypot(b)
}

/// Solves the 3×3 system `m·x = r` by Gaussian elimination with partial pivoting.
fn solve3(mut m: [[f64; 3]; 3], mut r: [f64; 3]) -> [f64; 3] {
    for col in 0..3 {
        let pivot = (col..3)
            .max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))
            .unwrap_or(col);
        m.swap(col, pivot);
        r.swap(col, pivot);
        let (top, rest) = m.split_at_mut(col + 1);
        let pivot_row = top[col];
        for (offset, row) in rest.iter_mut().enumerate() {
            let f = row[col] / pivot_row[col];
            for (x, p) in row.iter_mut().zip(pivot_row).skip(col) {
                *x -= f * p;
            }
            r[col + 1 + offset] -= f * r[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..3).rev() {
        let tail: f64 = (row + 1..3).map(|k| m[row][k] * x[k]).sum();
        x[row] = (r[row] - tail) / m[row][row];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sinusoid_of_known_amplitude_and_phase() {
        let fps = 250.0;
        let v: Vec<f64> = (0..333)
            .map(|i| 3.0 + 0.7 * (std::f64::consts::TAU * 5.0 * i as f64 / fps + 0.4).sin())
            .collect();
        assert!((amplitude_at(&v, 5.0, fps) - 0.7).abs() < 1e-9);
        let shifted: Vec<f64> = v.iter().map(|x| x + 0.1).collect();
        assert!(rmse(&v, &shifted) < 1e-12);
        let w: Vec<f64> = v
            .iter()
            .enumerate()
            .map(|(i, x)| x + if i % 2 == 0 { 0.1 } else { -0.1 })
            .collect();
        assert!((rmse(&v, &w) - 0.1).abs() < 1e-3);
    }
}
