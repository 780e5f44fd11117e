//! Modal analysis over displacement series: spectra, the structure's resonances,
//! operational deflection shapes, and the agreement measures MAC, TRAC and MSE against
//! references (given series and shapes, or a cantilever's analytic modes). Pure
//! functions of the job's modal options and its displacements; the queue stores what
//! [`analyse`] returns in the same transaction as the job's success.

pub mod beam;
pub mod fit;
pub mod peaks;
pub mod shapes;
pub mod spectrum;
pub mod trac;

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::track::quality::{Severity, Verdict};
use crate::track::{Direction, Displacements, Series};
use shapes::OdsMethod;
use spectrum::{SpectrumOptions, Windowed};

/// A reference series for one ROI (one value per frame).
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceSeries {
    pub roi: String,
    pub direction: Direction,
    pub values: Vec<f64>,
}

// A reference mode shape as a job gives it: one value per ROI, and the mode's frequency
// when known.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReferenceShape {
    #[serde(default)]
    pub frequency_hz: Option<f64>,
    pub shape: Vec<f64>,
}

/// A reference shape: one value per ROI.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ReferenceMode {
    /// "mode_shapes" (given in the job) or "cantilever" (the beam's analytic mode).
    pub source: String,
    pub frequency_hz: Option<f64>,
    pub shape: Vec<f64>,
}

/// A validated cantilever reference: the beam, the ROIs' positions along it, and how
/// many elements its finite-element check has.
#[derive(Debug, Clone, PartialEq)]
pub struct CantileverModel {
    pub beam: beam::Beam,
    pub positions_m: Vec<f64>,
    pub elements: usize,
}

/// What the modal stage needs from a job.
#[derive(Debug, Clone, PartialEq)]
pub struct ModalSpec {
    pub rois: Vec<String>,
    /// Per ROI: the direction to analyse, when the job says; otherwise the one the ROI's
    /// edge pins down (the smaller mean uncertainty).
    pub directions: Vec<Option<Direction>>,
    /// Per band index: its [low, high] Hz.
    pub bands: Vec<(f64, f64)>,
    pub max_modes: usize,
    pub ods: OdsMethod,
    pub spectrum: SpectrumOptions,
    pub reference_series: Vec<ReferenceSeries>,
    pub reference_shapes: Vec<ReferenceShape>,
    pub cantilever: Option<CantileverModel>,
}

/// One series' spectrum, as served by `GET /v1/jobs/{id}/spectra`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SeriesSpectrum {
    pub roi: String,
    pub band: Option<u32>,
    pub direction: Direction,
    pub frequencies_hz: Vec<f64>,
    /// Single-sided amplitude (px), scaled by the window's coherent gain.
    pub amplitude: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FrequencyPeak {
    pub frequency_hz: f64,
    /// The largest amplitude of any analysed series at this frequency, px.
    pub amplitude: f64,
    pub band: Option<u32>,
    /// The average of the analysed series' spectra here, each normalised to its largest
    /// bin: about 1 where every series peaks alone (a peak between bins can read a little
    /// above 1), less where some series hardly take part.
    pub relative: f64,
    /// Height above the noise: √(the average over series of (amplitude / the series' own
    /// noise floor)²) over its median over the range. At least 2.5.
    pub snr: f64,
    /// The ROIs whose series stand above their own noise floor here by the support
    /// threshold (4× for one series, 3.2× for two of eight, 2.6× for four of sixteen: noise
    /// passes one false peak in a hundred spectra).
    #[serde(default)]
    pub support: Vec<String>,
}

/// A peak of the combined spectrum that is not reported as a resonance, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RejectedPeak {
    pub frequency_hz: f64,
    pub band: Option<u32>,
    pub snr: f64,
    pub support: Vec<String>,
    /// `unsupported` (fewer ROIs than `needed` above their noise) or `harmonic`
    /// (`order` × the resonance at `harmonic_of_hz`, at most a fifth of its amplitude).
    pub reason: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub needed: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub harmonic_of_hz: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub order: Option<usize>,
}

/// A series the modal stage did not use, and why: its assessment's findings (verdict
/// `unusable`), or `silent` (it stands above its own noise at none of the resonances, so
/// it is left out of the shapes only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LeftOut {
    pub roi: String,
    pub band: Option<u32>,
    pub verdict: crate::track::quality::Verdict,
    /// The assessment's finding codes, worst first (`edge_lost`, `no_edge`, …), or
    /// `silent`.
    pub reasons: Vec<String>,
}

/// `GET /v1/jobs/{id}/frequencies`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Frequencies {
    /// fps / frames: two resonances closer than about twice this cannot be told apart.
    pub resolution_hz: f64,
    /// Spacing of the spectra's bins (after zero padding).
    pub bin_hz: f64,
    pub window: spectrum::Window,
    pub detrend: spectrum::Detrend,
    /// Resonances of the whole structure, ascending, at most `max_modes`.
    pub peaks: Vec<FrequencyPeak>,
    /// Peaks turned down: too few ROIs behind them, or harmonics of a stronger one.
    #[serde(default)]
    pub rejected: Vec<RejectedPeak>,
    /// Series left out of the resonances and shapes (verdict `unusable`), or of the shapes
    /// only (`silent`).
    #[serde(default)]
    pub left_out: Vec<LeftOut>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ModeReport {
    pub frequency_hz: f64,
    pub band: Option<u32>,
    /// Operational deflection shape, one value per ROI in ROI order, max |value| = 1;
    /// null for an ROI whose series was left out (see `left_out`).
    pub ods: Vec<Option<f64>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MacReport {
    /// `values[m][r]`: MAC of mode m's ODS with reference shape r.
    pub values: Vec<Vec<f64>>,
    /// The reference shapes, in column order.
    pub reference: Vec<ReferenceMode>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TracEntry {
    pub roi: String,
    pub band: Option<u32>,
    pub direction: Direction,
    pub trac: f64,
    /// Mean squared difference of the mean-removed series, px².
    pub mse: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CantileverReport {
    pub positions_m: Vec<f64>,
    /// Euler–Bernoulli frequencies of the first `max_modes` bending modes.
    pub analytic_hz: Vec<f64>,
    pub finite_element: FiniteElementReport,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FiniteElementReport {
    pub elements: usize,
    pub frequencies_hz: Vec<f64>,
    /// (FE − analytic) / analytic, per mode.
    pub relative_error: Vec<f64>,
}

/// `GET /v1/jobs/{id}/report`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Report {
    /// The direction analysed for each ROI (ROI order).
    pub directions: Vec<Direction>,
    pub ods_method: OdsMethod,
    pub modes: Vec<ModeReport>,
    /// Series left out of the shapes and resonances, and why (as in `frequencies`).
    #[serde(default)]
    pub left_out: Vec<LeftOut>,
    pub mac: Option<MacReport>,
    pub trac: Option<Vec<TracEntry>>,
    pub cantilever: Option<CantileverReport>,
}

/// Everything the modal stage produces.
#[derive(Debug, Clone, PartialEq)]
pub struct ModalResults {
    pub spectra: Vec<SeriesSpectrum>,
    pub frequencies: Frequencies,
    pub report: Report,
}

/// The direction each ROI's series are analysed in: the job's choice, the one its
/// tracker found the edge to measure, or the one with the smaller mean uncertainty
/// (across an edge, not along it).
fn directions(spec: &ModalSpec, series: &[Series]) -> Vec<Direction> {
    spec.rois
        .iter()
        .zip(&spec.directions)
        .map(|(name, given)| {
            given.unwrap_or_else(|| {
                let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
                series
                    .iter()
                    .find(|s| &s.roi == name)
                    .map_or(Direction::Y, |s| {
                        if let Some(d) = s.assessment.measures {
                            return d;
                        }
                        if mean(Direction::X.std_of(s)) < mean(Direction::Y.std_of(s)) {
                            Direction::X
                        } else {
                            Direction::Y
                        }
                    })
            })
        })
        .collect()
}

/// Spectra, resonances, shapes and agreement figures of `displacements`.
pub fn analyse(spec: &ModalSpec, displacements: &Displacements) -> ModalResults {
    let fps = displacements.fps;
    let series = &displacements.series;
    let n = series.first().map_or(0, |s| s.dx.len());
    let options = spec.spectrum;
    let fft_len = options.fft_len(n);
    let bin_hz = fps / fft_len as f64;
    let mut planner = FftPlanner::new();
    let frequencies_hz: Vec<f64> = (0..=fft_len / 2).map(|k| k as f64 * bin_hz).collect();

    let mut spectra = Vec::with_capacity(2 * series.len());
    // Per series, both directions prepared; spectra served for both.
    let mut prepared: Vec<[Windowed; 2]> = Vec::with_capacity(series.len());
    let mut amplitudes: Vec<[Vec<f64>; 2]> = Vec::with_capacity(series.len());
    for s in series {
        let p = [Direction::X, Direction::Y].map(|d| Windowed::new(d.of(s), fps, &options));
        let a = [0, 1].map(|i| p[i].spectrum(fft_len, &mut planner));
        for (d, amp) in [Direction::X, Direction::Y].into_iter().zip(&a) {
            spectra.push(SeriesSpectrum {
                roi: s.roi.clone(),
                band: s.band,
                direction: d,
                frequencies_hz: frequencies_hz.clone(),
                amplitude: amp.clone(),
            });
        }
        prepared.push(p);
        amplitudes.push(a);
    }

    let dirs = directions(spec, series);
    let roi_index = |name: &str| spec.rois.iter().position(|r| r == name);
    let axis = |d: Direction| usize::from(d == Direction::Y);

    // Resonances per band group: each magnified band's series find the modes in their
    // band, the unmagnified series those outside every band (inside one, the band's
    // series report it).
    let mut groups: Vec<Option<u32>> = series.iter().map(|s| s.band).collect();
    groups.sort();
    groups.dedup();
    let magnified: Vec<(f64, f64)> = groups
        .iter()
        .filter_map(|b| b.and_then(|b| spec.bands.get(b as usize).copied()))
        .collect();
    let in_a_band = |f: f64| magnified.iter().any(|&(lo, hi)| (lo..=hi).contains(&f));
    let usable = |i: usize| series[i].assessment.verdict != Verdict::Unusable;
    let mut left_out: Vec<LeftOut> = (0..series.len())
        .filter(|&i| !usable(i) && roi_index(&series[i].roi).is_some())
        .map(|i| LeftOut {
            roi: series[i].roi.clone(),
            band: series[i].band,
            verdict: series[i].assessment.verdict,
            reasons: series[i]
                .assessment
                .findings
                .iter()
                .filter(|f| f.severity != Severity::Warning)
                .map(|f| f.code.clone())
                .collect(),
        })
        .collect();
    let mut found: Vec<(FrequencyPeak, Vec<usize>)> = Vec::new();
    let mut rejected: Vec<RejectedPeak> = Vec::new();
    for band in groups {
        let members: Vec<usize> = (0..series.len())
            .filter(|&i| series[i].band == band && roi_index(&series[i].roi).is_some())
            .filter(|&i| usable(i))
            .collect();
        let chosen = |i: usize| axis(dirs[roi_index(&series[i].roi).expect("member")]);
        let group_prepared: Vec<&Windowed> =
            members.iter().map(|&i| &prepared[i][chosen(i)]).collect();
        let group_spectra: Vec<&[f64]> = members
            .iter()
            .map(|&i| amplitudes[i][chosen(i)].as_slice())
            .collect();
        let range = band
            .and_then(|b| spec.bands.get(b as usize).copied())
            .unwrap_or((0.0, fps / 2.0));
        let group = peaks::Group {
            prepared: &group_prepared,
            spectra: &group_spectra,
            fft_len,
            window: options.window,
        };
        let names = |support: &[usize]| -> Vec<String> {
            support
                .iter()
                .map(|&j| series[members[j]].roi.clone())
                .collect()
        };
        let result = peaks::find(&group, range, spec.max_modes);
        for p in result.peaks {
            if band.is_none() && in_a_band(p.frequency_hz) {
                continue;
            }
            found.push((
                FrequencyPeak {
                    frequency_hz: p.frequency_hz,
                    amplitude: p.amplitude,
                    band,
                    relative: p.relative,
                    snr: p.snr,
                    support: names(&p.support),
                },
                members.clone(),
            ));
        }
        for (p, why) in result.rejected {
            let (reason, needed, harmonic_of_hz, order) = match why {
                peaks::Rejection::Unsupported { needed } => {
                    ("unsupported", Some(needed), None, None)
                }
                peaks::Rejection::Harmonic { of_hz, order } => {
                    ("harmonic", None, Some(of_hz), Some(order))
                }
            };
            rejected.push(RejectedPeak {
                frequency_hz: p.frequency_hz,
                band,
                snr: p.snr,
                support: names(&p.support),
                reason: reason.into(),
                needed,
                harmonic_of_hz,
                order,
            });
        }
    }
    // The strongest `max_modes` over all groups, ascending.
    found.sort_by(|a, b| b.0.snr.total_cmp(&a.0.snr));
    found.truncate(spec.max_modes);
    found.sort_by(|a, b| a.0.frequency_hz.total_cmp(&b.0.frequency_hz));

    // A series that stands above its noise at none of its group's resonances carries
    // no shape, only noise (an edge that does not move with the structure: an
    // occluder's, a static background's): it is left out of the shapes.
    let silent = |i: usize| {
        !found
            .iter()
            .filter(|(p, _)| p.band == series[i].band)
            .any(|(p, _)| p.support.contains(&series[i].roi))
    };
    let mut silenced = vec![false; series.len()];
    for (_, members) in &found {
        for &i in members {
            if !silenced[i] && silent(i) {
                silenced[i] = true;
                left_out.push(LeftOut {
                    roi: series[i].roi.clone(),
                    band: series[i].band,
                    verdict: series[i].assessment.verdict,
                    reasons: vec!["silent".into()],
                });
            }
        }
    }
    // The resonances' complex amplitudes per series, fitted together by least squares
    // with the tones turned down in its group (a harmonic, a distractor's line): no
    // window, so every frame counts alike (on white noise two thirds of the Hann
    // transform's variance), and no leakage between the tones fitted.
    let trend = options.detrend == spectrum::Detrend::Linear;
    let bin_of_record = fps / n.max(1) as f64;
    // Per series, per resonance (by its index in `found`): the fitted amplitude, for the
    // resonances of the series' own group.
    let mut amplitudes_at: Vec<Vec<Option<Complex64>>> =
        vec![vec![None; found.len()]; series.len()];
    for (i, s) in series.iter().enumerate() {
        let Some(r) = roi_index(&s.roi) else { continue };
        if !usable(i) || silenced[i] {
            continue;
        }
        let own: Vec<usize> = (0..found.len())
            .filter(|&m| found[m].0.band == s.band)
            .collect();
        if own.is_empty() {
            continue;
        }
        let mut freqs: Vec<f64> = own.iter().map(|&m| found[m].0.frequency_hz).collect();
        for q in rejected.iter().filter(|q| q.band == s.band) {
            let f = q.frequency_hz;
            let apart = freqs.iter().all(|g| (g - f).abs() >= bin_of_record);
            if apart && f >= bin_of_record && f <= fps / 2.0 - bin_of_record {
                freqs.push(f);
            }
        }
        let fitted = fit::tones(dirs[r].of(s), &freqs, fps, trend);
        for (&m, z) in own.iter().zip(fitted) {
            amplitudes_at[i][m] = Some(z);
        }
    }
    let modes: Vec<ModeReport> = found
        .iter()
        .enumerate()
        .map(|(m, (peak, members))| {
            // One value per ROI, from the ROI's series in this group; none for an ROI
            // whose series was left out.
            let z: Vec<Option<Complex64>> = spec
                .rois
                .iter()
                .map(|name| {
                    members
                        .iter()
                        .find(|&&i| &series[i].roi == name && !silenced[i])
                        .map(|&i| {
                            amplitudes_at[i][m]
                                .expect("every used series of a resonance's group is fitted")
                        })
                })
                .collect();
            let present: Vec<Complex64> = z.iter().flatten().copied().collect();
            let mut shape = shapes::ods(&present, spec.ods).into_iter();
            ModeReport {
                frequency_hz: peak.frequency_hz,
                band: peak.band,
                ods: z.iter().map(|v| v.and_then(|_| shape.next())).collect(),
            }
        })
        .collect();

    let cantilever = spec.cantilever.as_ref().map(|c| {
        let count = spec.max_modes;
        let analytic_hz = c.beam.frequencies_hz(count);
        let fe = c.beam.finite_elements(c.elements);
        let fe_hz: Vec<f64> = fe.frequencies_hz.iter().take(count).copied().collect();
        CantileverReport {
            positions_m: c.positions_m.clone(),
            finite_element: FiniteElementReport {
                elements: fe.elements,
                relative_error: fe_hz
                    .iter()
                    .zip(&analytic_hz)
                    .map(|(f, a)| (f - a) / a)
                    .collect(),
                frequencies_hz: fe_hz,
            },
            analytic_hz,
        }
    });
    let mut references: Vec<ReferenceMode> = spec
        .reference_shapes
        .iter()
        .map(|s| ReferenceMode {
            source: "mode_shapes".into(),
            frequency_hz: s.frequency_hz,
            shape: s.shape.clone(),
        })
        .collect();
    if let Some(c) = &spec.cantilever {
        for (k, f) in c
            .beam
            .frequencies_hz(spec.max_modes)
            .into_iter()
            .enumerate()
        {
            references.push(ReferenceMode {
                source: "cantilever".into(),
                frequency_hz: Some(f),
                shape: c.beam.shape_at(k, &c.positions_m),
            });
        }
    }
    let mac = (!references.is_empty()).then(|| MacReport {
        values: modes
            .iter()
            .map(|m| {
                references
                    .iter()
                    .map(|r| shapes::mac_present(&m.ods, &r.shape))
                    .collect()
            })
            .collect(),
        reference: references,
    });

    let trac = (!spec.reference_series.is_empty()).then(|| {
        let mut out = Vec::new();
        for r in &spec.reference_series {
            for s in series.iter().filter(|s| s.roi == r.roi) {
                let ours = r.direction.of(s);
                if ours.len() != r.values.len() {
                    continue;
                }
                out.push(TracEntry {
                    roi: r.roi.clone(),
                    band: s.band,
                    direction: r.direction,
                    trac: trac::trac(ours, &r.values),
                    mse: trac::mse(ours, &r.values),
                });
            }
        }
        out
    });

    ModalResults {
        spectra,
        frequencies: Frequencies {
            resolution_hz: fps / n.max(1) as f64,
            bin_hz,
            window: options.window,
            detrend: options.detrend,
            peaks: found.into_iter().map(|(p, _)| p).collect(),
            rejected,
            left_out: left_out.clone(),
        },
        report: Report {
            directions: dirs,
            ods_method: spec.ods,
            modes,
            left_out,
            mac,
            trac,
            cantilever,
        },
    }
}

/// TRAC and MSE of two methods' series on the same recording, per ROI, band and
/// direction they share.
pub fn compare(a: &Displacements, b: &Displacements) -> Vec<TracEntry> {
    let mut out = Vec::new();
    for sa in &a.series {
        let Some(sb) = b
            .series
            .iter()
            .find(|s| s.roi == sa.roi && s.band == sa.band)
        else {
            continue;
        };
        for d in [Direction::X, Direction::Y] {
            if d.of(sa).len() != d.of(sb).len() {
                continue;
            }
            out.push(TracEntry {
                roi: sa.roi.clone(),
                band: sa.band,
                direction: d,
                trac: trac::trac(d.of(sa), d.of(sb)),
                mse: trac::mse(d.of(sa), d.of(sb)),
            });
        }
    }
    out
}
