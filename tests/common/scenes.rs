//! The cantilever as a user meets it, and the hard scenes of #15: perfectly sharp edges
//! (psf 0), noise σ 2.5, 1200 frames, four modes whose weakest moves the tip 0.015 px,
//! and 16 ROIs of 15 × 16 px centred on the top edge, as a user draws them; then the
//! same with occluders, a clipped hot spot, a moving distractor edge, and a quarter of
//! the light. A job runs in-process on a scene and is scored against the scene's truth.
//! Shared by `tests/scenes.rs` and `benches/scenes.rs`.

#![allow(dead_code)]

use hedpf::cli::{Hazard, with_hazards};
use hedpf::edges::EdgeModel;
use hedpf::job::{Job, JobLimits, JobSpec};
use hedpf::modal;
use hedpf::pipeline;
use hedpf::synth::SceneSource;
use hedpf::synth::{Cantilever, Mode, Scene, Square};

/// #15's clean square: perfectly sharp edges (psf 0), 0.7 px at 7 Hz, noise σ 3, 250
/// frames at 250 fps; `tests/vision.rs` tracks it at [`SHARP_SQUARE_SEED`] with
/// [`SHARP_SQUARE_JOB_SEED`], and `benches/scenes.rs` on each edge model.
pub fn sharp_square(seed: u64) -> Square {
    Square {
        noise_sigma: 3.0,
        amplitude_px: 0.7,
        frequency_hz: 7.0,
        psf_px: 0.0,
        seed,
        ..Square::default()
    }
}

/// The scene seed of the sharp square's test.
pub const SHARP_SQUARE_SEED: u64 = 23;
/// The job seed (the particle filter's draws) of the sharp square's test.
pub const SHARP_SQUARE_JOB_SEED: u64 = 4;

/// The user's beam: other amplitudes and phases than the default scene's.
pub fn user_beam(frames: usize) -> Cantilever {
    let mode = |frequency_hz, tip_amplitude_px, phase_rad| Mode {
        frequency_hz,
        tip_amplitude_px,
        phase_rad,
    };
    Cantilever {
        frames,
        psf_px: 0.0,
        noise_sigma: 2.5,
        seed: 11,
        roi_width: 15,
        roi_height: 16,
        modes: vec![
            mode(14.95, 0.45, 0.3),
            mode(93.10, 0.12, 1.1),
            mode(261.70, 0.04, 2.4),
            mode(498.50, 0.015, 0.9),
        ],
        ..Cantilever::default()
    }
}

/// The scenes, by name: clean (sharp), behind a lens (σ 0.5 px), and the four hard ones.
pub fn scenes(frames: usize) -> Vec<(&'static str, Cantilever)> {
    let beam = user_beam(frames);
    let hard = |h: Hazard| with_hazards(beam.clone(), &[h], 31.0);
    vec![
        ("clean, psf 0", beam.clone()),
        (
            "clean, lens σ 0.5",
            Cantilever {
                psf_px: 0.5,
                ..beam.clone()
            },
        ),
        ("occluders", hard(Hazard::Occluders)),
        ("hot spot", hard(Hazard::HotSpot)),
        ("distractor at 31 Hz", hard(Hazard::Distractor)),
        (
            "low light, noise σ 3",
            Cantilever {
                noise_sigma: 3.0,
                ..hard(Hazard::LowLight)
            },
        ),
    ]
}

/// How a job did against the truth.
#[derive(Debug, Clone)]
pub struct Score {
    /// Per true mode: the found frequency's relative error, if one was within 0.05 %.
    pub errors: Vec<Option<f64>>,
    /// Found peaks more than 0.5 % from every true mode.
    pub spurious: Vec<f64>,
    /// Per true mode: MAC of the found mode's ODS with the true shape (0 when missed).
    pub macs: Vec<f64>,
    /// Per ROI, the dy TRAC against the truth, and its median.
    pub tracs: Vec<f64>,
    pub median_trac: f64,
    /// ROIs the modal stage left out, with the reason.
    pub left_out: Vec<String>,
    /// Any NaN or infinity in the documents.
    pub non_finite: bool,
    /// Peaks turned down, with why and their support.
    pub rejected: Vec<String>,
    /// Per found peak: frequency, snr and support count.
    pub peaks: Vec<String>,
    /// Per true mode found, each ROI's ODS entry less the true shape's, the ODS scaled
    /// by least squares onto the true shape, as a fraction of the shape's largest entry
    /// (`None` for an ROI left out): where a MAC's shortfall comes from.
    pub shape_residuals: Vec<Vec<Option<f64>>>,
    /// Per ROI, per true mode: the measured series' tone at the mode's frequency over the
    /// true series', both fitted together with every mode's tone and a mean
    /// ([`modal::fit::tones`]).
    pub mode_gains: Vec<Vec<f64>>,
    /// Per ROI: the variance of its dy's error about the truth, its mean taken out, px²
    /// (the report's MSE beside its TRAC, [`modal::trac::mse`]).
    pub error_var: Vec<f64>,
    /// The job's displacements.
    pub displacements: hedpf::track::series::Displacements,
}

impl Score {
    pub fn found(&self) -> usize {
        self.errors.iter().flatten().count()
    }

    pub fn min_mac(&self) -> f64 {
        self.macs.iter().copied().fold(f64::INFINITY, f64::min)
    }

    /// A table row: | scene | method | modes | spurious | MAC min | median TRAC | left out |
    pub fn row(&self, scene: &str, method: &str) -> String {
        let spurious = if self.spurious.is_empty() {
            "none".to_owned()
        } else {
            self.spurious
                .iter()
                .map(|f| format!("{f:.1}"))
                .collect::<Vec<_>>()
                .join(", ")
                + " Hz"
        };
        let worst = self
            .errors
            .iter()
            .flatten()
            .fold(0.0f64, |m, e| m.max(e.abs()));
        format!(
            "| {scene} | {method} | {} of 4 (worst {:.4} %) | {spurious} | {:.4} | {:.4} | {} |",
            self.found(),
            100.0 * worst,
            self.min_mac(),
            self.median_trac,
            if self.left_out.is_empty() {
                "none".to_owned()
            } else {
                self.left_out.len().to_string()
            }
        )
    }
}

/// The job a user would post on `beam`'s truth ROIs, with the true series and shapes as
/// references.
pub fn job(beam: &Cantilever, method: &str, particles: usize) -> Job {
    let truth = beam.truth();
    let shapes = beam.roi_shapes(&truth);
    let spec: JobSpec = serde_json::from_value(serde_json::json!({
        "rois": truth.rois.iter().map(|r| serde_json::json!({
            "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height
        })).collect::<Vec<_>>(),
        "method": method,
        "particles": particles,
        "reference": {
            "series": truth.rois.iter().map(|r| serde_json::json!({ "roi": r.name, "dy": r.dy })).collect::<Vec<_>>(),
            "mode_shapes": beam.modes.iter().zip(&shapes).map(|(m, s)| serde_json::json!({
                "frequency_hz": m.frequency_hz, "shape": s
            })).collect::<Vec<_>>(),
        }
    }))
    .expect("a spec");
    let recording = truth.recording();
    Job::parse(&spec, recording, |m| m == "builtin", &JobLimits::default()).expect("a valid job")
}

/// Runs `method` on `beam` and scores it.
pub fn score(beam: &Cantilever, method: &str, particles: usize, model: &dyn EdgeModel) -> Score {
    score_on(beam, &SceneSource(beam), method, particles, model)
}

/// Runs `method` on `frames`, which show `beam` (rendered, or decoded from a video of
/// it), and scores it against `beam`'s truth.
pub fn score_on(
    beam: &Cantilever,
    frames: &dyn hedpf::ingest::FrameSource,
    method: &str,
    particles: usize,
    model: &dyn EdgeModel,
) -> Score {
    let job = job(beam, method, particles);
    let d = pipeline::run(&job, frames, model, &pipeline::Quiet)
        .expect("the job runs")
        .displacements;
    let results = modal::analyse(&job.modal, &d);
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    let non_finite = d.series.iter().any(|s| {
        ![
            &s.dx,
            &s.dy,
            &s.std_x,
            &s.std_y,
            &s.spread_x,
            &s.spread_y,
            &s.ess,
        ]
        .iter()
        .all(|v| finite(v))
    }) || results
        .frequencies
        .peaks
        .iter()
        .any(|p| !finite(&[p.frequency_hz, p.amplitude, p.relative, p.snr]))
        || results
            .report
            .modes
            .iter()
            .any(|m| m.ods.iter().flatten().any(|v| !v.is_finite()))
        || results
            .report
            .mac
            .iter()
            .any(|m| m.values.iter().any(|r| !finite(r)))
        || results
            .report
            .trac
            .iter()
            .flatten()
            .any(|t| !finite(&[t.trac, t.mse]));
    let (peaks, mac) = peaks_and_mac(&results);
    let truth = beam.truth();
    let true_shapes = beam.roi_shapes(&truth);
    let freqs: Vec<f64> = beam.modes.iter().map(|m| m.frequency_hz).collect();
    let mode_gains = d
        .series
        .iter()
        .zip(&truth.rois)
        .map(|(s, t)| {
            let tones = |v: &[f64]| modal::fit::tones(v, &freqs, truth.fps, false);
            let (a, b) = (tones(&s.dy), tones(&t.dy));
            a.iter()
                .zip(&b)
                .map(|(a, b)| a.norm() / b.norm().max(1e-12))
                .collect()
        })
        .collect();
    let mut errors = Vec::new();
    let mut macs = Vec::new();
    let mut shape_residuals = Vec::new();
    for (k, m) in beam.modes.iter().enumerate() {
        let hit = nearest_peak(&peaks, m.frequency_hz);
        errors.push(hit.map(|(_, e)| e));
        macs.push(hit.map_or(0.0, |(i, _)| mac.values[i][k]));
        if let Some((i, _)) = hit {
            shape_residuals.push(residuals(&results.report.modes[i].ods, &true_shapes[k]));
        }
    }
    let spurious = peaks
        .iter()
        .copied()
        .filter(|f| {
            beam.modes
                .iter()
                .all(|m| (f - m.frequency_hz).abs() / m.frequency_hz > 5e-3)
        })
        .collect();
    let entries = results
        .report
        .trac
        .as_ref()
        .expect("reference series give TRAC");
    let tracs: Vec<f64> = entries
        .iter()
        .map(|t| if t.trac.is_finite() { t.trac } else { 0.0 })
        .collect();
    let error_var = entries.iter().map(|t| t.mse).collect();
    let mut sorted = tracs.clone();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let median_trac = (sorted[(n - 1) / 2] + sorted[n / 2]) / 2.0;
    Score {
        errors,
        spurious,
        macs,
        tracs,
        median_trac,
        left_out: results
            .report
            .left_out
            .iter()
            .map(|l| format!("{} ({})", l.roi, l.reasons.join(", ")))
            .collect(),
        non_finite,
        shape_residuals,
        mode_gains,
        error_var,
        displacements: d,
        rejected: results
            .frequencies
            .rejected
            .iter()
            .map(|r| {
                format!(
                    "{:.2} Hz {} (snr {:.1}, {} ROIs)",
                    r.frequency_hz,
                    r.reason,
                    r.snr,
                    r.support.len()
                )
            })
            .collect(),
        peaks: results
            .frequencies
            .peaks
            .iter()
            .map(|p| {
                format!(
                    "{:.2} Hz (snr {:.1}, {} ROIs)",
                    p.frequency_hz,
                    p.snr,
                    p.support.len()
                )
            })
            .collect(),
    }
}

/// `ods` less `truth`, `ods` scaled by least squares onto `truth`, as fractions of
/// `truth`'s largest entry.
fn residuals(ods: &[Option<f64>], truth: &[f64]) -> Vec<Option<f64>> {
    let (mut os, mut oo) = (0.0, 0.0);
    for (o, t) in ods.iter().zip(truth) {
        if let Some(o) = o {
            os += o * t;
            oo += o * o;
        }
    }
    let scale = if oo > 0.0 { os / oo } else { 0.0 };
    let peak = truth
        .iter()
        .fold(0.0f64, |m, t| m.max(t.abs()))
        .max(f64::MIN_POSITIVE);
    ods.iter()
        .zip(truth)
        .map(|(o, t)| o.map(|o| (o * scale - t) / peak))
        .collect()
}

/// Per ROI of `beam`'s truth: the least variance of any reading of its edge's position
/// that follows the motion at a gain of 1 on either side, px², averaged over the frames.
/// Each frame's is the two-point bound from the change of the ROI's pixels as the beam
/// moves `H` down and up (noise σ, and a quantisation's 1/12, per pixel): where both
/// moves change the same pixels alike it is the Cramér–Rao bound σ²/Σ(∂I/∂y)², and
/// where they change different pixels (the edge on a pixel boundary) up to twice that.
pub fn bounds(beam: &Cantilever) -> Vec<f64> {
    const H: f64 = 0.01;
    let truth = beam.truth();
    let w = beam.width as usize;
    let var = beam.noise_sigma.powi(2) + 1.0 / 12.0;
    let mut sums = vec![0.0; truth.rois.len()];
    for i in 0..beam.frames {
        // Clipped as the camera clips: a saturated pixel tells nothing.
        let light = |shift: f64| -> Vec<f64> {
            let mut v = beam.light(i, shift);
            v.iter_mut().for_each(|v| *v = v.clamp(0.0, 255.0));
            v
        };
        let (now, down, up) = (light(0.0), light(H), light(-H));
        for (r, sum) in truth.rois.iter().zip(&mut sums) {
            let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
            for y in r.y as usize..(r.y + r.height) as usize {
                for x in r.x as usize..(r.x + r.width) as usize {
                    let k = y * w + x;
                    let (p, m) = ((down[k] - now[k]) / H, (now[k] - up[k]) / H);
                    a += p * p;
                    b += m * m;
                    c += p * m;
                }
            }
            let det = a * b - c * c;
            *sum += if det > 1e-9 * a * b {
                var * (a + b - 2.0 * c) / det
            } else {
                var * 2.0 / (a + b).max(f64::MIN_POSITIVE)
            };
        }
    }
    sums.iter().map(|s| s / beam.frames.max(1) as f64).collect()
}

/// The resonances found, by frequency, and their MAC with the reference shapes.
fn peaks_and_mac(results: &modal::ModalResults) -> (Vec<f64>, &modal::MacReport) {
    let peaks = results
        .frequencies
        .peaks
        .iter()
        .map(|p| p.frequency_hz)
        .collect();
    let mac = results
        .report
        .mac
        .as_ref()
        .expect("reference shapes give MAC");
    (peaks, mac)
}

/// The found peak nearest `frequency_hz` within 0.05 % of it: its index and relative error.
fn nearest_peak(peaks: &[f64], frequency_hz: f64) -> Option<(usize, f64)> {
    peaks
        .iter()
        .enumerate()
        .map(|(i, f)| (i, (f - frequency_hz) / frequency_hz))
        .filter(|(_, e)| e.abs() < 5e-4)
        .min_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
}

/// Per true mode of `beam`: the MAC of the resonance found within 0.05 % of it (0 when
/// none) when `job` (on `beam`) reads `dy` per ROI, every other series as in `d`.
pub fn macs_with(
    beam: &Cantilever,
    job: &Job,
    d: &hedpf::track::series::Displacements,
    dy: &[Vec<f64>],
) -> Vec<f64> {
    let mut d = d.clone();
    for (s, dy) in d.series.iter_mut().zip(dy) {
        s.dy = dy.clone();
    }
    let results = modal::analyse(&job.modal, &d);
    let (peaks, mac) = peaks_and_mac(&results);
    beam.modes
        .iter()
        .enumerate()
        .map(|(k, m)| nearest_peak(&peaks, m.frequency_hz).map_or(0.0, |(i, _)| mac.values[i][k]))
        .collect()
}
