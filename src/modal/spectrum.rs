//! Amplitude spectra of displacement series: trend removal, a window, zero padding, and
//! an FFT (rustfft). A single-sided amplitude spectrum is scaled by the window's coherent
//! gain, so a sinusoid of amplitude A exactly on a bin reads A there.

use std::f64::consts::{PI, TAU};

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// The analysis window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Window {
    /// Hann: side lobes fall as 1/d³, the default.
    #[default]
    Hann,
    /// No window (rectangular): the narrowest main lobe, side lobes falling as 1/d.
    Rect,
}

impl Window {
    /// The window's N samples (the periodic-free, symmetric form).
    pub fn samples(self, n: usize) -> Vec<f64> {
        match self {
            Window::Rect => vec![1.0; n],
            Window::Hann if n < 2 => vec![1.0; n],
            Window::Hann => (0..n)
                .map(|i| 0.5 - 0.5 * (TAU * i as f64 / (n - 1) as f64).cos())
                .collect(),
        }
    }

    /// Half the width of the main lobe, in bins of the unpadded transform.
    pub fn main_lobe_bins(self) -> f64 {
        match self {
            Window::Hann => 2.0,
            Window::Rect => 1.0,
        }
    }

    /// An upper bound of the leakage of a tone into a bin `d` unpadded bins away, relative
    /// to its peak (the side-lobe envelope; 1 inside the main lobe).
    pub fn leakage(self, d: f64) -> f64 {
        let d = d.abs();
        if d <= self.main_lobe_bins() {
            return 1.0;
        }
        match self {
            Window::Hann => 1.0 / (PI * d * (d * d - 1.0)),
            Window::Rect => 1.0 / (PI * d),
        }
    }
}

/// How the trend is taken out before the window is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Detrend {
    /// The mean only.
    Mean,
    /// The least-squares line (mean and slow drift), the default.
    #[default]
    Linear,
}

/// How spectra are computed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SpectrumOptions {
    pub window: Window,
    pub detrend: Detrend,
    /// The transform length is the next power of two at or above the series length,
    /// times this (1, 2, 4, 8 or 16).
    pub zero_pad: u32,
}

impl Default for SpectrumOptions {
    fn default() -> Self {
        Self {
            window: Window::Hann,
            detrend: Detrend::Linear,
            zero_pad: 1,
        }
    }
}

impl SpectrumOptions {
    /// The transform length for a series of `n` samples.
    pub fn fft_len(&self, n: usize) -> usize {
        n.max(2).next_power_of_two() * self.zero_pad.max(1) as usize
    }
}

/// A series with its trend removed and the window applied: what is transformed, and
/// what the continuous-frequency evaluations ([`Windowed::at`]) work on.
#[derive(Debug, Clone)]
pub struct Windowed {
    pub samples: Vec<f64>,
    /// Σ w: a sinusoid of amplitude A gives |X| = A·Σw/2 at its frequency.
    pub window_sum: f64,
    pub fps: f64,
}

impl Windowed {
    pub fn new(series: &[f64], fps: f64, options: &SpectrumOptions) -> Self {
        let detrended = detrend(series, options.detrend);
        let w = options.window.samples(series.len());
        Self {
            samples: detrended.iter().zip(&w).map(|(x, w)| x * w).collect(),
            window_sum: w.iter().sum::<f64>().max(f64::MIN_POSITIVE),
            fps,
        }
    }

    /// The discrete-time Fourier transform at `frequency_hz` (any frequency, not only a
    /// bin): Σ x\[n\]·e^(−iωn), by a rotating phasor re-anchored every 64 samples.
    pub fn at(&self, frequency_hz: f64) -> Complex64 {
        let w = -TAU * frequency_hz / self.fps;
        let step = Complex64::from_polar(1.0, w);
        let mut sum = Complex64::new(0.0, 0.0);
        for (block, chunk) in self.samples.chunks(64).enumerate() {
            let mut phasor = Complex64::from_polar(1.0, w * (block * 64) as f64);
            for &x in chunk {
                sum += phasor * x;
                phasor *= step;
            }
        }
        sum
    }

    /// The single-sided amplitude at `frequency_hz` (px for a series in px).
    pub fn amplitude_at(&self, frequency_hz: f64) -> f64 {
        2.0 * self.at(frequency_hz).norm() / self.window_sum
    }

    /// The amplitude spectrum on the transform's bins, 0 ..= fft_len/2.
    pub fn spectrum(&self, fft_len: usize, planner: &mut FftPlanner<f64>) -> Vec<f64> {
        let fft = planner.plan_fft_forward(fft_len);
        let mut buf: Vec<Complex64> = self
            .samples
            .iter()
            .map(|&x| Complex64::new(x, 0.0))
            .chain(std::iter::repeat(Complex64::new(0.0, 0.0)))
            .take(fft_len)
            .collect();
        fft.process(&mut buf);
        let scale = 2.0 / self.window_sum;
        let mut out: Vec<f64> = buf[..=fft_len / 2]
            .iter()
            .map(|c| c.norm() * scale)
            .collect();
        // DC and Nyquist have no mirror image.
        out[0] /= 2.0;
        if fft_len.is_multiple_of(2) {
            out[fft_len / 2] /= 2.0;
        }
        out
    }
}

/// `v` less its mean, or less its least-squares line.
pub fn detrend(v: &[f64], how: Detrend) -> Vec<f64> {
    let n = v.len();
    if n == 0 {
        return Vec::new();
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    match how {
        Detrend::Mean => v.iter().map(|x| x - mean).collect(),
        Detrend::Linear => {
            let tc = (n - 1) as f64 / 2.0;
            let (mut stt, mut sty) = (0.0, 0.0);
            for (i, x) in v.iter().enumerate() {
                let t = i as f64 - tc;
                stt += t * t;
                sty += t * (x - mean);
            }
            let slope = if stt > 0.0 { sty / stt } else { 0.0 };
            v.iter()
                .enumerate()
                .map(|(i, x)| x - mean - slope * (i as f64 - tc))
                .collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The transform by its definition, O(N²).
    fn naive_dft(x: &[f64], n: usize) -> Vec<Complex64> {
        (0..n)
            .map(|k| {
                x.iter()
                    .enumerate()
                    .map(|(i, &v)| Complex64::from_polar(v, -TAU * (k * i) as f64 / n as f64))
                    .sum()
            })
            .collect()
    }

    fn seeded(n: usize, seed: u64) -> Vec<f64> {
        let s = crate::rng::Stream::new(seed, 0);
        (0..n).map(|i| s.uniform(i as u64) - 0.5).collect()
    }

    #[test]
    fn the_fft_spectrum_matches_the_naive_transform_on_seeded_series() {
        let mut planner = FftPlanner::new();
        for (n, pad, window) in [
            (300, 1, Window::Hann),
            (257, 4, Window::Rect),
            (64, 2, Window::Hann),
        ] {
            let options = SpectrumOptions {
                window,
                detrend: Detrend::Mean,
                zero_pad: pad,
            };
            let p = Windowed::new(&seeded(n, n as u64), 100.0, &options);
            let len = options.fft_len(n);
            let fast = p.spectrum(len, &mut planner);
            let slow = naive_dft(&p.samples, len);
            for (k, a) in fast.iter().enumerate() {
                let edge = if k == 0 || k == len / 2 { 1.0 } else { 2.0 };
                let want = edge * slow[k].norm() / p.window_sum;
                assert!((a - want).abs() < 1e-10, "bin {k}: {a} vs {want}");
                // The continuous evaluation agrees with the bins it passes through.
                let f = k as f64 * 100.0 / len as f64;
                assert!((p.at(f) - slow[k]).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn a_sinusoid_reads_its_amplitude_at_its_frequency() {
        let fps = 1000.0;
        let n = 1000;
        // 12.3 cycles in the record (between bins), on a drift the detrend removes.
        let v: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / fps;
                0.4 * (TAU * 12.3 * t + 0.3).sin() + 2.0 + 5.0 * t
            })
            .collect();
        let p = Windowed::new(&v, fps, &SpectrumOptions::default());
        // What is left: the line's projection on the tone and the mirror image's leakage
        // (measured 3.8e-6).
        assert!(
            (p.amplitude_at(12.3) - 0.4).abs() < 2e-5,
            "{}",
            p.amplitude_at(12.3)
        );
        // On a bin, with the window's coherent gain, exactly.
        let on_bin: Vec<f64> = (0..1024)
            .map(|i| 0.4 * (TAU * 64.0 * i as f64 / 1024.0).cos())
            .collect();
        let p = Windowed::new(&on_bin, 1024.0, &SpectrumOptions::default());
        let s = p.spectrum(1024, &mut FftPlanner::new());
        assert!((s[64] - 0.4).abs() < 1e-6, "{}", s[64]);
    }

    #[test]
    fn detrending_removes_a_line_exactly() {
        let v: Vec<f64> = (0..50).map(|i| 3.0 - 0.25 * i as f64).collect();
        assert!(detrend(&v, Detrend::Linear).iter().all(|x| x.abs() < 1e-12));
        let m = detrend(&v, Detrend::Mean);
        assert!(m.iter().sum::<f64>().abs() < 1e-9);
    }
}
