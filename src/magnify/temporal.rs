//! The temporal band-pass of PMM: a digital Butterworth band-pass (analog prototype,
//! low-pass to band-pass transform, bilinear transform with pre-warped edges), run as a
//! cascade of second-order sections. It streams: each coefficient keeps two state values
//! per section, so memory does not grow with the frame count.

use rustfft::num_complex::Complex64;

/// One second-order section, normalised so that a0 = 1; b1 is always 0 for a band-pass
/// section (one zero at DC, one at Nyquist).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Section {
    pub b0: f64,
    pub b2: f64,
    pub a1: f64,
    pub a2: f64,
}

/// A Butterworth band-pass of `order` sections (2·order poles).
#[derive(Debug, Clone, PartialEq)]
pub struct BandPass {
    pub sections: Vec<Section>,
    pub fps: f64,
    pub low_hz: f64,
    pub high_hz: f64,
}

impl BandPass {
    /// The band-pass with −3 dB edges at `low_hz` and `high_hz` and gain 1 at their
    /// (pre-warped) geometric centre. Needs 0 < low < high < fps/2 and 1 ≤ order ≤ 8.
    pub fn butterworth(low_hz: f64, high_hz: f64, fps: f64, order: usize) -> Self {
        assert!(0.0 < low_hz && low_hz < high_hz && high_hz < fps / 2.0);
        assert!((1..=8).contains(&order));
        let k = 2.0 * fps;
        let warp = |f: f64| k * (std::f64::consts::PI * f / fps).tan();
        let (w1, w2) = (warp(low_hz), warp(high_hz));
        let (w0sq, bw) = (w1 * w2, w2 - w1);
        let n = order as f64;
        let mut sections = Vec::with_capacity(order);
        for i in 0..order {
            // Prototype pole in the left half plane; each gives a quadratic
            // s² − p·B·s + Ω0², whose upper-half-plane root with its conjugate is a section.
            let angle = std::f64::consts::PI * (2.0 * i as f64 + n + 1.0) / (2.0 * n);
            let p = Complex64::from_polar(1.0, angle);
            let pb = p * bw;
            let disc = (pb * pb - 4.0 * w0sq).sqrt();
            let roots = [(pb + disc) / 2.0, (pb - disc) / 2.0];
            let q = if roots[0].im >= roots[1].im {
                roots[0]
            } else {
                roots[1]
            };
            // H(s) = B·s / (s² − 2 Re q · s + |q|²), then s = K (1 − z⁻¹)/(1 + z⁻¹).
            let (re, mag2) = (q.re, q.norm_sqr());
            let a0 = k * k - 2.0 * re * k + mag2;
            let a1 = -2.0 * k * k + 2.0 * mag2;
            let a2 = k * k + 2.0 * re * k + mag2;
            sections.push(Section {
                b0: bw * k / a0,
                b2: -bw * k / a0,
                a1: a1 / a0,
                a2: a2 / a0,
            });
        }
        let mut filter = Self {
            sections,
            fps,
            low_hz,
            high_hz,
        };
        // Exactly 1 at the centre: the analog design is, the rounding may not be.
        let centre = fps / std::f64::consts::PI * (w0sq.sqrt() / k).atan();
        let g = filter.response(centre).norm().powf(1.0 / n);
        for s in &mut filter.sections {
            s.b0 /= g;
            s.b2 /= g;
        }
        filter
    }

    /// The frequency (Hz) of unit gain and zero phase.
    pub fn centre_hz(&self) -> f64 {
        let k = 2.0 * self.fps;
        let warp = |f: f64| k * (std::f64::consts::PI * f / self.fps).tan();
        let w0 = (warp(self.low_hz) * warp(self.high_hz)).sqrt();
        self.fps / std::f64::consts::PI * (w0 / k).atan()
    }

    /// The complex response at `f` Hz.
    pub fn response(&self, f: f64) -> Complex64 {
        let z1 = Complex64::from_polar(1.0, -std::f64::consts::TAU * f / self.fps);
        let z2 = z1 * z1;
        self.sections
            .iter()
            .map(|s| (s.b0 + s.b2 * z2) / (1.0 + s.a1 * z1 + s.a2 * z2))
            .product()
    }

    /// The sections in f32, as the per-coefficient state runs them.
    pub fn coefficients_f32(&self) -> Vec<[f32; 4]> {
        self.sections
            .iter()
            .map(|s| [s.b0 as f32, s.b2 as f32, s.a1 as f32, s.a2 as f32])
            .collect()
    }
}

/// One sample of one coefficient through the cascade (transposed direct form II);
/// `state` holds two values per section. The reference the magnifier's section-major
/// passes (`kernels::section`) are tested against.
#[inline(always)]
pub fn step(coefficients: &[[f32; 4]], state: &mut [f32], x: f32) -> f32 {
    let mut v = x;
    for (c, s) in coefficients.iter().zip(state.chunks_exact_mut(2)) {
        let [b0, b2, a1, a2] = *c;
        let y = b0 * v + s[0];
        s[0] = s[1] - a1 * y;
        s[1] = b2 * v - a2 * y;
        v = y;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_edges_are_at_minus_3_db_and_the_centre_passes_unchanged() {
        for (lo, hi, fps, order) in [
            (4.0, 6.0, 50.0, 4),
            (14.0, 18.0, 250.0, 2),
            (90.0, 110.0, 1000.0, 3),
        ] {
            let f = BandPass::butterworth(lo, hi, fps, order);
            let c = f.response(f.centre_hz());
            assert!((c.norm() - 1.0).abs() < 1e-9, "centre gain {c}");
            assert!(c.arg().abs() < 1e-6, "centre phase {}", c.arg());
            for edge in [lo, hi] {
                let g = f.response(edge).norm();
                assert!((g - 0.5f64.sqrt()).abs() < 1e-6, "{edge} Hz: {g}");
            }
            // Everywhere, the Butterworth magnitude 1/√(1 + ((Ω² − Ω0²)/(Ω B))^(2N)) of
            // the pre-warped frequency Ω.
            let warp = |f: f64| 2.0 * fps * (std::f64::consts::PI * f / fps).tan();
            let (w1, w2) = (warp(lo), warp(hi));
            for k in 1..50 {
                let freq = fps / 2.0 * k as f64 / 50.0;
                let w = warp(freq);
                let x = (w * w - w1 * w2) / (w * (w2 - w1));
                let want = 1.0 / (1.0 + x.powi(2 * order as i32)).sqrt();
                let got = f.response(freq).norm();
                assert!(
                    (got - want).abs() < 1e-9 * want.max(1e-3),
                    "{freq} Hz: {got} vs {want}"
                );
            }
            assert!(f.response(0.0).norm() < 1e-9, "no DC");
        }
    }

    #[test]
    fn the_streamed_output_of_a_tone_has_the_response_gain_and_phase() {
        let (fps, order) = (50.0, 4);
        let f = BandPass::butterworth(4.0, 6.0, fps, order);
        let c = f.coefficients_f32();
        for tone in [5.0, 12.0, 4.5] {
            let mut state = vec![0f32; 2 * order];
            let n = 2000;
            let out: Vec<f64> = (0..n)
                .map(|i| {
                    let t = i as f64 / fps;
                    step(
                        &c,
                        &mut state,
                        (std::f64::consts::TAU * tone * t).sin() as f32,
                    ) as f64
                })
                .collect();
            // Least-squares sine fit over the settled second half.
            let (mut s, mut co) = (0.0, 0.0);
            for (i, y) in out.iter().enumerate().skip(n / 2) {
                let ph = std::f64::consts::TAU * tone * i as f64 / fps;
                s += y * ph.sin();
                co += y * ph.cos();
            }
            let norm = 2.0 / (n / 2) as f64;
            let got = Complex64::new(s * norm, co * norm);
            let want = f.response(tone);
            assert!((got - want).norm() < 2e-3, "{tone} Hz: {got} vs {want}");
        }
    }
}
