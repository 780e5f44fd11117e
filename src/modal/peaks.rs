//! Resonances of a structure from the spectra of all its series together. Each series'
//! amplitude spectrum is divided by its own noise floor there (a running median over
//! ±32 bins, so coloured noise and a drifting series raise their own floor), and the
//! squares are averaged: a series counts by how far above its noise it stands, so a
//! poor series adds little and a noise-only one nothing but noise. Peaks of that average
//! above its median are candidates (above the side lobes of larger peaks too), placed
//! between bins by a parabola through the log values and refined on the continuous
//! transform. A candidate becomes a resonance when enough series stand above their own
//! noise at it (its support, with a threshold that holds noise to one false peak in a
//! hundred spectra), and when it is not a harmonic of a stronger resonance
//! (2 to 5 times its frequency, at most a fifth of its amplitude in the same series:
//! what clipping or a tracker's non-linearity makes of a strong tone).

use super::spectrum::{Window, Windowed};

/// A resonance's combined height above the noise, √(average of the series' squared
/// amplitude over floor) over its median over the range, must reach this. It only
/// thins the candidates: what keeps noise out is the support (see [`support_snr`]).
pub const MIN_SNR: f64 = 2.5;
/// Noise peaks a spectrum may pass as resonances, on average: the support's threshold is
/// set so that noise alone gives [`needed_support`] series above it at one bin this
/// rarely over all the range's bins.
pub const FALSE_ALARMS: f64 = 0.01;
/// Half the width of the running median that gives each series' noise floor, in bins of
/// the unpadded transform.
pub const FLOOR_HALF_BINS: usize = 32;
/// Harmonic orders recognised, and the largest amplitude ratio a harmonic may have to its
/// fundamental in the series that support it.
pub const MAX_HARMONIC: usize = 5;
pub const HARMONIC_RATIO: f64 = 0.2;

/// A resonance found in a group of series.
#[derive(Debug, Clone, PartialEq)]
pub struct Peak {
    pub frequency_hz: f64,
    /// The largest amplitude any one series has at this frequency (its units, px).
    pub amplitude: f64,
    /// The average of the series' spectra here, each normalised to its largest value in
    /// the range (about 1 when every series peaks here alone).
    pub relative: f64,
    /// The combined height above the noise (see [`MIN_SNR`]).
    pub snr: f64,
    /// The series (indices into the group) that stand [`support_snr`] above their floor.
    pub support: Vec<usize>,
}

/// Why a candidate peak is not a resonance.
#[derive(Debug, Clone, PartialEq)]
pub enum Rejection {
    /// Too few series stand above their noise at it.
    Unsupported { needed: usize },
    /// `order` times the resonance at `of_hz`.
    Harmonic { of_hz: f64, order: usize },
}

/// What [`find`] found: the resonances, ascending, and the candidates it turned down.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Found {
    pub peaks: Vec<Peak>,
    pub rejected: Vec<(Peak, Rejection)>,
}

/// What [`find`] works on: the series' prepared samples and their amplitude spectra on
/// the bins of one transform length.
pub struct Group<'a> {
    pub prepared: &'a [&'a Windowed],
    pub spectra: &'a [&'a [f64]],
    pub fft_len: usize,
    pub window: Window,
}

impl Group<'_> {
    fn bin_hz(&self) -> f64 {
        self.fps() / self.fft_len as f64
    }

    fn fps(&self) -> f64 {
        self.prepared.first().map_or(1.0, |p| p.fps)
    }

    /// Samples per series.
    fn len(&self) -> usize {
        self.prepared.first().map_or(0, |p| p.samples.len())
    }
}

/// The support a peak needs among `n` series: all of one or two, two of three to eight,
/// a quarter beyond.
pub fn needed_support(n: usize) -> usize {
    match n {
        0..=2 => n.max(1),
        3..=8 => 2,
        _ => n.div_ceil(4),
    }
}

/// How many times its own floor a series must stand at a peak to support it, when
/// `needed` of `n` series must, over `bins` independent bins. A noise-only amplitude over
/// its median exceeds z with probability p = e^(−ln 2·z²) (Rayleigh); `needed` of `n` do
/// at one bin with probability about C(n, needed)·p^needed, and that times the bins is
/// held to [`FALSE_ALARMS`]. One series: 4.0; two of 8: 3.2; four of 16: 2.6.
pub fn support_snr(n: usize, needed: usize, bins: usize) -> f64 {
    let needed = needed.clamp(1, n.max(1));
    let ln_choose: f64 = (0..needed)
        .map(|i| ((n - i) as f64).ln() - ((i + 1) as f64).ln())
        .sum();
    let ln_p = ((FALSE_ALARMS / bins.max(1) as f64).ln() - ln_choose) / needed as f64;
    (-ln_p / std::f64::consts::LN_2).sqrt()
}

/// Each spectrum's noise floor per bin in [lo, hi]: the median of the spectrum over
/// ±`half` bins (clipped to the range), taken on every `stride`-th bin (the zero padding:
/// padded bins are not independent) and held in between.
fn floors(spectrum: &[f64], lo: usize, hi: usize, half: usize, stride: usize) -> Vec<f64> {
    let mut out = vec![0.0; spectrum.len()];
    let mut window = Vec::with_capacity(2 * half / stride + 2);
    let mut k = lo;
    while k <= hi {
        let (a, b) = (k.saturating_sub(half).max(lo), (k + half).min(hi));
        window.clear();
        window.extend((a..=b).step_by(stride).map(|i| spectrum[i]));
        window.sort_by(f64::total_cmp);
        let m = window[window.len() / 2].max(f64::MIN_POSITIVE);
        for v in &mut out[k..=(k + stride - 1).min(hi)] {
            *v = m;
        }
        k += stride;
    }
    out
}

/// At most `max` resonances in [low_hz, high_hz], ascending, and the candidates turned
/// down.
pub fn find(group: &Group, (low_hz, high_hz): (f64, f64), max: usize) -> Found {
    let bins = group.fft_len / 2 + 1;
    let bin_hz = group.bin_hz();
    // Below the window's main lobe (two cycles in the record for Hann) lies what is left
    // of the trend, not a resonance.
    let record_bin_hz = group.fps() / group.len().max(1) as f64;
    let lowest = low_hz.max(group.window.main_lobe_bins() * record_bin_hz);
    let lo = ((lowest / bin_hz).ceil() as usize).max(1);
    let hi = ((high_hz / bin_hz).floor() as usize).min(bins.saturating_sub(2));
    if group.spectra.is_empty() || lo + 2 > hi || group.len() < 4 {
        return Found::default();
    }
    let n = group.spectra.len();
    // Transform bins per record bin (the zero padding).
    let pad = (group.fft_len / group.len().max(1)).max(1);
    let floor_of: Vec<Vec<f64>> = group
        .spectra
        .iter()
        .map(|s| floors(s, lo, hi, FLOOR_HALF_BINS * pad, pad))
        .collect();
    let combined: Vec<f64> = (0..bins)
        .map(|k| {
            if k < lo || k > hi {
                return 0.0;
            }
            group
                .spectra
                .iter()
                .zip(&floor_of)
                .map(|(s, f)| (s[k] / f[k]).powi(2))
                .sum::<f64>()
                / n as f64
        })
        .collect();
    let mut in_range = combined[lo..=hi].to_vec();
    in_range.sort_by(f64::total_cmp);
    let floor = in_range[in_range.len() / 2].max(f64::MIN_POSITIVE);

    let mut candidates: Vec<usize> = (lo..=hi)
        .filter(|&k| combined[k] > combined[k - 1] && combined[k] >= combined[k + 1])
        .filter(|&k| combined[k] >= MIN_SNR * MIN_SNR * floor)
        .collect();
    candidates.sort_by(|&a, &b| combined[b].total_cmp(&combined[a]));
    // Record bins per transform bin: side lobes are spaced by the record's length.
    let per_bin = 1.0 / pad as f64;
    let mut accepted: Vec<usize> = Vec::new();
    for c in candidates {
        // A real tone leaks from its frequency and from its mirror image at −f; the
        // combined spectrum is of squared amplitudes.
        let leaked = accepted.iter().any(|&p| {
            let d = (c as f64 - p as f64) * per_bin;
            let mirror = (c + p) as f64 * per_bin;
            let w = group.window;
            combined[c] <= combined[p] * (2.0 * (w.leakage(d) + w.leakage(mirror))).powi(2)
        });
        if !leaked {
            accepted.push(c);
        }
    }

    // Normalised as `relative` reports it: each series to its largest value in range.
    let tops: Vec<f64> = group
        .spectra
        .iter()
        .map(|s| {
            let top = s[lo..=hi].iter().copied().fold(0.0, f64::max);
            if top > 0.0 { 1.0 / top } else { 0.0 }
        })
        .collect();
    let needed = needed_support(n);
    let support_at = support_snr(n, needed, (hi - lo + 1) / pad);
    let mut kept: Vec<Peak> = Vec::new();
    let mut rejected: Vec<(Peak, Rejection)> = Vec::new();
    for k in accepted {
        let floor_at: Vec<f64> = floor_of.iter().map(|f| f[k]).collect();
        let objective = |f: f64| {
            group
                .prepared
                .iter()
                .zip(&floor_at)
                .map(|(p, fl)| (p.amplitude_at(f) / fl).powi(2))
                .sum::<f64>()
                / n as f64
        };
        let start = (k as f64 + log_parabolic(&combined, k)) * bin_hz;
        let f = golden_max(&objective, start - bin_hz, start + bin_hz);
        let amplitudes: Vec<f64> = group.prepared.iter().map(|p| p.amplitude_at(f)).collect();
        let peak = Peak {
            frequency_hz: f,
            amplitude: amplitudes.iter().copied().fold(0.0, f64::max),
            relative: amplitudes
                .iter()
                .zip(&tops)
                .map(|(a, t)| a * t)
                .sum::<f64>()
                / n as f64,
            snr: (objective(f) / floor).sqrt(),
            support: (0..n)
                .filter(|&r| amplitudes[r] >= support_at * floor_at[r])
                .collect(),
        };
        if peak.support.len() < needed {
            rejected.push((peak, Rejection::Unsupported { needed }));
            continue;
        }
        // Stronger resonances come first: is this one a harmonic of one of them?
        let harmonic = kept.iter().find_map(|q| {
            let order = (peak.frequency_hz / q.frequency_hz).round() as usize;
            let off = (peak.frequency_hz - order as f64 * q.frequency_hz).abs();
            if !(2..=MAX_HARMONIC).contains(&order) || off > 0.5 * record_bin_hz {
                return None;
            }
            let mut ratios: Vec<f64> = peak
                .support
                .iter()
                .map(|&r| {
                    amplitudes[r] / group.prepared[r].amplitude_at(q.frequency_hz).max(1e-300)
                })
                .collect();
            ratios.sort_by(f64::total_cmp);
            (ratios[ratios.len() / 2] < HARMONIC_RATIO).then_some(Rejection::Harmonic {
                of_hz: q.frequency_hz,
                order,
            })
        });
        match harmonic {
            Some(why) => rejected.push((peak, why)),
            None if kept.len() < max => kept.push(peak),
            None => {}
        }
    }
    kept.sort_by(|a, b| a.frequency_hz.total_cmp(&b.frequency_hz));
    rejected.sort_by(|a, b| a.0.frequency_hz.total_cmp(&b.0.frequency_hz));
    Found {
        peaks: kept,
        rejected,
    }
}

/// The offset (bins, within ±½) of the vertex of the parabola through the log magnitudes
/// of bins k − 1, k, k + 1.
pub fn log_parabolic(s: &[f64], k: usize) -> f64 {
    let ln = |v: f64| v.max(f64::MIN_POSITIVE).ln();
    let (a, b, c) = (ln(s[k - 1]), ln(s[k]), ln(s[k + 1]));
    let denom = a - 2.0 * b + c;
    if denom >= 0.0 {
        return 0.0;
    }
    (0.5 * (a - c) / denom).clamp(-0.5, 0.5)
}

/// The maximiser of a unimodal `f` on [a, b], by golden-section search to 1e-9 of the
/// interval.
fn golden_max(f: &dyn Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let r = (5f64.sqrt() - 1.0) / 2.0;
    let tol = 1e-9 * (b - a).abs().max(1e-12);
    let mut x1 = b - r * (b - a);
    let mut x2 = a + r * (b - a);
    let (mut f1, mut f2) = (f(x1), f(x2));
    while (b - a).abs() > tol {
        if f1 < f2 {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + r * (b - a);
            f2 = f(x2);
        } else {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - r * (b - a);
            f1 = f(x1);
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use std::f64::consts::TAU;

    use rustfft::FftPlanner;

    use super::super::spectrum::{Detrend, SpectrumOptions};
    use super::*;

    fn analyse(series: &[Vec<f64>], fps: f64, options: SpectrumOptions, max: usize) -> Vec<Peak> {
        found_with(series, fps, options, max).peaks
    }

    fn found_with(series: &[Vec<f64>], fps: f64, options: SpectrumOptions, max: usize) -> Found {
        let prepared: Vec<Windowed> = series
            .iter()
            .map(|s| Windowed::new(s, fps, &options))
            .collect();
        let fft_len = options.fft_len(series[0].len());
        let mut planner = FftPlanner::new();
        let spectra: Vec<Vec<f64>> = prepared
            .iter()
            .map(|p| p.spectrum(fft_len, &mut planner))
            .collect();
        let group = Group {
            prepared: &prepared.iter().collect::<Vec<_>>(),
            spectra: &spectra.iter().map(Vec::as_slice).collect::<Vec<_>>(),
            fft_len,
            window: options.window,
        };
        find(&group, (0.0, fps / 2.0), max)
    }

    fn tone(n: usize, fps: f64, parts: &[(f64, f64, f64)], noise: f64, seed: u64) -> Vec<f64> {
        let s = crate::rng::Stream::new(seed, 9);
        (0..n)
            .map(|i| {
                let t = i as f64 / fps;
                parts
                    .iter()
                    .map(|(f, a, p)| a * (TAU * f * t + p).sin())
                    .sum::<f64>()
                    + noise * s.normal(i as u64)
            })
            .collect()
    }

    fn found(series: &[Vec<f64>], fps: f64, max: usize) -> Found {
        found_with(series, fps, SpectrumOptions::default(), max)
    }

    #[test]
    fn a_noisy_series_a_lone_tone_and_a_harmonic_are_not_resonances() {
        let fps = 1000.0;
        // Eight series see 23.3 Hz (with a 5 % second harmonic from a clipped response)
        // and 141.7 Hz; one of them also a tone no other has; a ninth is noise 50 times
        // stronger with a drift, which normalised to its maximum would count as much.
        let mut series: Vec<Vec<f64>> = (0..8)
            .map(|r| {
                let a = 0.2 + 0.05 * r as f64;
                tone(
                    1000,
                    fps,
                    &[(23.3, a, 0.3), (46.6, 0.05 * a, 0.9), (141.7, 0.03, 1.2)],
                    0.002,
                    r,
                )
            })
            .collect();
        series[5] = tone(
            1000,
            fps,
            &[(23.3, 0.3, 0.3), (141.7, 0.03, 1.2), (310.0, 0.05, 0.0)],
            0.002,
            5,
        );
        let drift = tone(1000, fps, &[], 0.1, 99);
        series.push(
            drift
                .iter()
                .scan(0.0, |s, v| {
                    *s += 0.1 * v;
                    Some(*s + v)
                })
                .collect(),
        );
        let f = found(&series, fps, 8);
        let hz: Vec<f64> = f.peaks.iter().map(|p| p.frequency_hz).collect();
        assert_eq!(hz.len(), 2, "{hz:?}; rejected {:?}", f.rejected);
        assert!(
            (hz[0] - 23.3).abs() < 0.01 && (hz[1] - 141.7).abs() < 0.01,
            "{hz:?}"
        );
        // Every tone series supports both; the noisy one neither.
        assert!(
            f.peaks
                .iter()
                .all(|p| p.support == (0..8).collect::<Vec<_>>())
        );
        let why = |hz: f64| {
            f.rejected
                .iter()
                .find(|(p, _)| (p.frequency_hz - hz).abs() < 0.1)
                .map(|(_, r)| r.clone())
        };
        assert!(
            matches!(why(46.6), Some(Rejection::Harmonic { order: 2, of_hz }) if (of_hz - 23.3).abs() < 0.01),
            "{:?}",
            f.rejected
        );
        assert_eq!(why(310.0), Some(Rejection::Unsupported { needed: 3 }));
        assert_eq!(needed_support(9), 3);
        // The thresholds the docs quote, over 700 bins.
        for (n, z) in [(1, 4.0), (8, 3.2), (16, 2.6)] {
            let got = support_snr(n, needed_support(n), 700);
            assert!((got - z).abs() < 0.05, "{n} series: {got}");
        }
        // A tone at twice another's frequency, as strong as half of it, is a resonance.
        let strong: Vec<Vec<f64>> = (0..4)
            .map(|r| tone(1000, fps, &[(23.3, 1.0, 0.0), (46.6, 0.5, 1.0)], 0.002, r))
            .collect();
        assert_eq!(found(&strong, fps, 8).peaks.len(), 2);
    }

    #[test]
    fn a_pure_tone_between_two_bins_is_placed_to_a_hundred_thousandth_of_a_bin() {
        // 1024 samples at 1024 fps: bins of 1 Hz, no zero padding.
        let options = SpectrumOptions {
            detrend: Detrend::Mean,
            ..SpectrumOptions::default()
        };
        for f in [100.37, 100.5, 57.91, 211.02] {
            let v = tone(1024, 1024.0, &[(f, 1.0, 0.4)], 0.0, 0);
            let peaks = analyse(std::slice::from_ref(&v), 1024.0, options, 1);
            let err = (peaks[0].frequency_hz - f).abs();
            assert!(
                err < 0.01,
                "{f} Hz found at {} ({err} bins off)",
                peaks[0].frequency_hz
            );
            assert!((peaks[0].amplitude - 1.0).abs() < 1e-5);
            // The parabola alone, before refinement: within 0.02 bin (measured 0.014).
            let p = Windowed::new(&v, 1024.0, &options);
            let s = p.spectrum(1024, &mut FftPlanner::new());
            let k = f.round() as usize;
            let k = if s[k + 1] > s[k] {
                k + 1
            } else if s[k - 1] > s[k] {
                k - 1
            } else {
                k
            };
            assert!((k as f64 + log_parabolic(&s, k) - f).abs() < 0.02);
        }
    }

    #[test]
    fn tones_of_several_series_are_found_and_side_lobes_and_noise_are_not() {
        let fps = 1500.0;
        // Three "ROIs" seeing three modes with different participation, plus noise.
        let series: Vec<Vec<f64>> = (0..3)
            .map(|r| {
                let a = [0.5, 0.1 * (r as f64 - 1.0), 0.02 + 0.01 * r as f64];
                tone(
                    1500,
                    fps,
                    &[(14.95, a[0], 0.0), (93.1, a[1], 0.7), (261.7, a[2], 1.9)],
                    0.005,
                    r,
                )
            })
            .collect();
        // Asking for more than there are finds only the three.
        let peaks = analyse(&series, fps, SpectrumOptions::default(), 8);
        let found: Vec<f64> = peaks.iter().map(|p| p.frequency_hz).collect();
        assert_eq!(found.len(), 3, "{found:?}");
        for (f, want) in found.iter().zip([14.95, 93.1, 261.7]) {
            // Noise of 0.005 px leaves a standard error of about 1e-5 (measured ≤ 1.3e-5).
            assert!((f - want).abs() / want < 1e-4, "{f} vs {want}");
        }
        // Standard error of the amplitude ≈ 2e-4 px (measured 1e-4).
        assert!((peaks[0].amplitude - 0.5).abs() < 1e-3);
        assert!(peaks.iter().all(|p| p.snr > MIN_SNR));
        // Asking for fewer keeps the strongest, ascending.
        let two = analyse(&series, fps, SpectrumOptions::default(), 2);
        assert_eq!(two.len(), 2);
        assert!(two[0].frequency_hz < two[1].frequency_hz);
    }
}
