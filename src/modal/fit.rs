//! Fits of a series against a known sinusoid or a reference series: the measures the
//! accuracy tests, benchmarks and reports quote beside TRAC, and the least-squares tone
//! amplitudes the deflection shapes are read from.

use rustfft::num_complex::Complex64;

/// Root mean square of the mean-removed difference of two series (px when they are).
pub fn rmse(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "RMSE needs series of equal length");
    super::trac::mse(a, b).sqrt()
}

/// Amplitude of the component of `v` at `frequency_hz`, by least squares on a sine, a
/// cosine and a constant (exact for a sinusoid at that frequency, whatever its phase and
/// however many periods the series holds).
pub fn amplitude_at(v: &[f64], frequency_hz: f64, fps: f64) -> f64 {
    tones(v, &[frequency_hz], fps, false)[0].norm()
}

/// The complex amplitudes of tones at `frequencies_hz` in `v`, fitted together by least
/// squares with a constant (and a straight line when `trend`): for each, A·e^{iφ} of its
/// component A·cos(ωn + φ), n counted from the first sample (the phase convention of
/// [`super::spectrum::Windowed::at`]). Fitting the tones together removes their leakage
/// into one another exactly, and with no window every sample counts alike: on white noise
/// the amplitudes' variance is 2σ²/N, two thirds of what a Hann-windowed transform reads
/// at the same frequency. The frequencies should be at least a bin (fps/N) apart; an
/// amplitude the fit cannot determine (a series shorter than its unknowns) is 0.
pub fn tones(v: &[f64], frequencies_hz: &[f64], fps: f64, trend: bool) -> Vec<Complex64> {
    let n = v.len();
    let k = frequencies_hz.len();
    let extra = if trend { 2 } else { 1 };
    let p = 2 * k + extra;
    let steps: Vec<Complex64> = frequencies_hz
        .iter()
        .map(|f| Complex64::from_polar(1.0, std::f64::consts::TAU * f / fps))
        .collect();
    let mut m = vec![vec![0.0f64; p]; p];
    let mut r = vec![0.0f64; p];
    let mut basis = vec![0.0f64; p];
    let mut phasors = vec![Complex64::new(1.0, 0.0); k];
    let centre = (n as f64 - 1.0) / 2.0;
    let scale = 1.0 / (n as f64).max(1.0);
    for (i, &x) in v.iter().enumerate() {
        // Re-anchored every 64 samples, so rounding does not build up over long series.
        if i % 64 == 0 {
            for (ph, f) in phasors.iter_mut().zip(frequencies_hz) {
                *ph = Complex64::from_polar(1.0, std::f64::consts::TAU * f / fps * i as f64);
            }
        }
        for (j, ph) in phasors.iter().enumerate() {
            basis[2 * j] = ph.re;
            basis[2 * j + 1] = ph.im;
        }
        basis[2 * k] = 1.0;
        if trend {
            basis[2 * k + 1] = (i as f64 - centre) * scale;
        }
        for a in 0..p {
            for b in a..p {
                m[a][b] += basis[a] * basis[b];
            }
            r[a] += basis[a] * x;
        }
        for (ph, step) in phasors.iter_mut().zip(&steps) {
            *ph *= step;
        }
    }
    // The lower triangle from the upper.
    for a in 1..p {
        let (upper, lower) = m.split_at_mut(a);
        for (b, row) in upper.iter().enumerate() {
            lower[0][b] = row[a];
        }
    }
    let x = solve(m, r);
    // v ≈ c·cos ωn + s·sin ωn = A·cos(ωn + φ) with A·e^{iφ} = c − i·s.
    (0..k)
        .map(|j| Complex64::new(x[2 * j], -x[2 * j + 1]))
        .collect()
}

/// Solves the square system `m·x = r` by Gaussian elimination with partial pivoting; an
/// unknown whose pivot vanishes (a singular system) is taken as 0.
pub(crate) fn solve(mut m: Vec<Vec<f64>>, mut r: Vec<f64>) -> Vec<f64> {
    let p = r.len();
    let size: f64 = m.iter().flatten().fold(0.0, |a, v| a.max(v.abs()));
    for col in 0..p {
        let pivot = (col..p)
            .max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))
            .unwrap_or(col);
        m.swap(col, pivot);
        r.swap(col, pivot);
        if m[col][col].abs() <= 1e-12 * size {
            continue;
        }
        let (top, rest) = m.split_at_mut(col + 1);
        let pivot_row = &top[col];
        for (offset, row) in rest.iter_mut().enumerate() {
            let f = row[col] / pivot_row[col];
            for (x, q) in row.iter_mut().zip(pivot_row).skip(col) {
                *x -= f * q;
            }
            r[col + 1 + offset] -= f * r[col];
        }
    }
    let mut x = vec![0.0; p];
    for row in (0..p).rev() {
        if m[row][row].abs() <= 1e-12 * size {
            x[row] = 0.0;
            continue;
        }
        let tail: f64 = (row + 1..p).map(|k| m[row][k] * x[k]).sum();
        x[row] = (r[row] - tail) / m[row][row];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tones_fitted_together_come_back_exactly_and_with_two_thirds_of_the_hann_variance() {
        use crate::modal::spectrum::{SpectrumOptions, Windowed};
        use std::f64::consts::TAU;
        let fps = 1000.0;
        let n = 1000;
        // Two tones 1.3 bins apart on a drift: no window could hold them apart.
        let tone = |i: usize, f: f64, a: f64, p: f64| a * (TAU * f * i as f64 / fps + p).cos();
        let v: Vec<f64> = (0..n)
            .map(|i| tone(i, 40.0, 0.5, 0.3) + tone(i, 41.3, 0.05, -1.2) + 2.0 + 0.001 * i as f64)
            .collect();
        let z = tones(&v, &[40.0, 41.3], fps, true);
        for (got, (a, p)) in z.iter().zip([(0.5, 0.3), (0.05, -1.2)]) {
            assert!(
                (got - Complex64::from_polar(a, p)).norm() < 1e-9,
                "{got} vs {a}∠{p}"
            );
        }
        // White noise: the fitted amplitude's in-phase part has variance 2σ²/N, the Hann
        // transform's 3σ²/N (its noise bandwidth is 1.5 bins).
        let reps = 400;
        let (mut fit_var, mut hann_var) = (0.0, 0.0);
        for r in 0..reps {
            let s = crate::rng::Stream::new(77, r);
            let noise: Vec<f64> = (0..n).map(|i| s.normal(i as u64)).collect();
            fit_var += tones(&noise, &[123.4], fps, true)[0].re.powi(2) / reps as f64;
            let p = Windowed::new(&noise, fps, &SpectrumOptions::default());
            hann_var += (2.0 * p.at(123.4).re / p.window_sum).powi(2) / reps as f64;
        }
        let (fit_var, hann_var) = (fit_var * n as f64, hann_var * n as f64);
        // 400 draws: each variance within about ±15 % (3 standard errors of √(2/400)).
        assert!((fit_var - 2.0).abs() < 0.3, "fit {fit_var}");
        assert!((hann_var - 3.0).abs() < 0.45, "hann {hann_var}");
    }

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
