//! Accuracy of the vision core against synthetic videos whose motion is known exactly.

mod common;

use common::scenes;
use hedpf::edges::OnnxEdgeModel;
use hedpf::job::{Job, JobLimits, JobSpec};
use hedpf::modal::fit::{amplitude_at, rmse};
use hedpf::modal::trac::trac;
use hedpf::models::builtin_manifest_path;
use hedpf::pipeline;
use hedpf::synth::SceneSource;
use hedpf::synth::{Cantilever, Scene, Square, Truth};
use hedpf::track::Displacements;

fn builtin() -> OnnxEdgeModel {
    hedpf::models::load(&builtin_manifest_path(), 2).expect("the built-in model loads")
}

/// A job over `truth`'s ROIs `rois` (M = 5000), with `extra` members of the spec merged
/// in (method, bands, other ROIs, ...).
fn job_with(truth: &Truth, rois: &[usize], extra: serde_json::Value) -> Job {
    let mut spec = serde_json::json!({
        "rois": rois.iter().map(|&i| {
            let r = &truth.rois[i];
            serde_json::json!({ "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height })
        }).collect::<Vec<_>>(),
        "particles": 5000,
    });
    for (k, v) in extra.as_object().unwrap() {
        spec[k] = v.clone();
    }
    let spec: JobSpec = serde_json::from_value(spec).unwrap();
    let rec = truth.recording();
    Job::parse(&spec, rec, |m| m == "builtin", &JobLimits::default()).unwrap()
}

fn job_for(truth: &Truth, rois: &[usize], particles: usize, seed: u64) -> Job {
    job_with(
        truth,
        rois,
        serde_json::json!({ "particles": particles, "seed": seed }),
    )
}

fn run(scene: &dyn Scene, job: &Job) -> Displacements {
    pipeline::run(job, &SceneSource(scene), &builtin(), &pipeline::Quiet)
        .expect("the job runs")
        .displacements
}

/// A square job's two series across their edges (right edge dx, bottom edge dy), each
/// with its truth.
fn across_edges<'a>(out: &'a Displacements, truth: &'a Truth) -> [(&'a [f64], &'a [f64]); 2] {
    [
        (&out.series[0].dx, &truth.rois[0].dx),
        (&out.series[1].dy, &truth.rois[1].dy),
    ]
}

#[test]
fn the_square_is_tracked_to_a_hundredth_of_its_amplitude() {
    let square = Square {
        noise_sigma: 2.0,
        amplitude_px: 1.0,
        frequency_hz: 5.0,
        fps: 250.0,
        frames: 250,
        seed: 11,
        ..Square::default()
    };
    let truth = square.truth();
    let job = job_for(&truth, &[0, 1], 5000, 0);
    let out = run(&square, &job);
    let template = square_rmse(&square, &[serde_json::json!({ "method": "template" })])[0];
    for (k, (name, (got, want))) in ["right dx", "bottom dy"]
        .into_iter()
        .zip(across_edges(&out, &truth))
        .enumerate()
    {
        let t = trac(got, want);
        let amp = amplitude_at(got, 5.0, 250.0);
        let e = rmse(got, want);
        eprintln!(
            "{name}: TRAC {t:.5} amplitude {amp:.4} (error {:+.2} %) RMSE {e:.4} px (template {:.4})",
            100.0 * (amp - 1.0),
            template[k]
        );
        assert!(t >= 0.999, "{name}: TRAC {t}");
        assert!((amp - 1.0).abs() <= 0.01, "{name}: amplitude {amp}");
        assert!(e <= 0.02, "{name}: RMSE {e}");
        assert!(
            e <= template[k],
            "{name}: hed-pf {e} vs template {}",
            template[k]
        );
    }
}

/// RMSE of each method's across-edge series on one square (both edges), in the order
/// of `methods`.
fn square_rmse(square: &Square, methods: &[serde_json::Value]) -> Vec<[f64; 2]> {
    let truth = square.truth();
    methods
        .iter()
        .map(|extra| {
            let out = run(square, &job_with(&truth, &[0, 1], extra.clone()));
            across_edges(&out, &truth).map(|(got, want)| rmse(got, want))
        })
        .collect()
}

/// The clean case: perfectly sharp edges (psf 0), 0.7 px at 7 Hz, noise σ 3,
/// M = 5000. The reading's own noise is σ/(160·√99) ≈ 0.0019 px per frame for the one
/// pixel that holds the edge on each of 99 lines, √2 that (0.0027 px) where it reads two
/// (an edge near a pixel boundary), and the Monte Carlo error about 0.0015 px, so
/// RMSE ≤ 0.010 px has a wide margin; TRAC ≥ 0.9995 follows (1 − TRAC ≈ RMSE²/(A²/2) =
/// 4e-4 at 0.01 px). Template matching on the same frames is the peer, and HED-PF must be
/// at least as accurate on both edges.
#[test]
fn sharp_edges_are_tracked_without_peak_locking_at_least_as_well_as_template_matching() {
    let square = scenes::sharp_square(scenes::SHARP_SQUARE_SEED);
    let truth = square.truth();
    let out = run(
        &square,
        &job_for(&truth, &[0, 1], 5000, scenes::SHARP_SQUARE_JOB_SEED),
    );
    let mut hed = [0.0; 2];
    for (k, (got, want)) in across_edges(&out, &truth).into_iter().enumerate() {
        let t = trac(got, want);
        let e = rmse(got, want);
        let amp = amplitude_at(got, 7.0, 250.0) / 0.7;
        // The gain's own standard error: the RMSE over √(N/2), relative to 0.7 px.
        let se = e / (0.7 * (got.len() as f64 / 2.0).sqrt());
        eprintln!("hed-pf edge {k}: TRAC {t:.6} RMSE {e:.4} px gain {amp:.4} ± {se:.4}");
        assert!(t >= 0.9995, "edge {k}: TRAC {t}");
        assert!(e <= 0.010, "edge {k}: RMSE {e}");
        assert!(
            (amp - 1.0).abs() <= 0.002 + 3.0 * se,
            "edge {k}: gain {amp} ± {se}"
        );
        hed[k] = e;
    }
    let template = square_rmse(&square, &[serde_json::json!({ "method": "template" })])[0];
    eprintln!("template RMSE {:.4} / {:.4} px", template[0], template[1]);
    for k in 0..2 {
        // The second pass reads only the transition and the first fit's error: on the
        // bottom edge, which rests on a pixel boundary, 0.0024 px against template's
        // 0.0025 (the single pass read 2–3 pixels a line there: 0.0030).
        assert!(
            hed[k] <= template[k],
            "edge {k}: hed-pf {} vs template {}",
            hed[k],
            template[k]
        );
    }
}

/// The first frame is every displacement's reference, so its estimate must be as good as
/// a later frame's: the filter settles on it (extra passes) before it moves on. The
/// series' mean error is then that frame's own error: its reading noise (≈ 0.0027 px, see
/// above) and Monte Carlo error (≈ 0.0015 px), ≈ 0.0031 px together. Over four scenes the
/// RMS of that offset stays within twice that; without settling it was 0.010–0.015 px on
/// every scene (the uniform first cloud leaves a few dozen particles near the edge).
#[test]
fn the_first_frame_is_estimated_as_well_as_the_others() {
    let mut offsets = Vec::new();
    for seed in 0..4 {
        let square = Square {
            noise_sigma: 3.0,
            amplitude_px: 0.7,
            frequency_hz: 7.0,
            psf_px: 0.0,
            frames: 40,
            seed,
            ..Square::default()
        };
        let truth = square.truth();
        let out = run(&square, &job_for(&truth, &[0, 1], 5000, seed));
        for (got, want) in across_edges(&out, &truth) {
            let mean = got.iter().zip(want).map(|(g, w)| g - w).sum::<f64>() / got.len() as f64;
            offsets.push(mean);
        }
    }
    let rms = (offsets.iter().map(|o| o * o).sum::<f64>() / offsets.len() as f64).sqrt();
    eprintln!("first-frame offsets {offsets:.4?}, RMS {rms:.4} px");
    assert!(rms <= 2.0 * 0.0031, "offsets {offsets:?}");
}

/// The bias curve across one pixel: the square's bottom edge, which rests on a pixel
/// boundary, swept once through a whole pixel (1 px sine, half a period in 250 frames),
/// no noise. Error = tracked − true per frame, binned by the edge's sub-pixel phase. The
/// map reading locks (its curve's peak-to-peak is several hundredths of a pixel); the
/// sub-pixel reading's curve is flat to its Monte Carlo noise (M = 20 000: ≈ 0.0015 px
/// per frame, ≈ 0.0005 px per bin of 25 frames).
#[test]
fn the_bias_curve_across_one_pixel_is_flat_with_the_sub_pixel_reading() {
    let square = Square {
        noise_sigma: 0.0,
        amplitude_px: 1.0,
        frequency_hz: 0.5,
        fps: 250.0,
        frames: 250,
        moves_y: true,
        psf_px: 0.0,
        ..Square::default()
    };
    let truth = square.truth();
    let curve = |filter: serde_json::Value| {
        let job = job_with(
            &truth,
            &[1],
            serde_json::json!({ "particles": 20_000, "seed": 2, "filter": filter }),
        );
        let out = run(&square, &job);
        let got = &out.series[0].dy;
        let want = &truth.rois[1].dy;
        let mut bins = [(0.0, 0usize); 10];
        for (g, w) in got.iter().zip(want) {
            let b = ((w.rem_euclid(1.0) * 10.0) as usize).min(9);
            bins[b].0 += g - w;
            bins[b].1 += 1;
        }
        bins.map(|(s, n)| s / n.max(1) as f64)
    };
    let spread = |c: &[f64; 10]| {
        c.iter().copied().fold(f64::MIN, f64::max) - c.iter().copied().fold(f64::MAX, f64::min)
    };
    let map = curve(serde_json::json!({ "reading": "map" }));
    let sub = curve(serde_json::json!({}));
    let show = |c: &[f64; 10]| {
        c.iter()
            .map(|v| format!("{v:+.4}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    eprintln!(
        "bias by phase (0.0–0.1 … 0.9–1.0 px), map:      {}",
        show(&map)
    );
    eprintln!(
        "bias by phase (0.0–0.1 … 0.9–1.0 px), sub-pixel: {}",
        show(&sub)
    );
    eprintln!(
        "peak to peak: map {:.4} px, sub-pixel {:.4} px",
        spread(&map),
        spread(&sub)
    );
    assert!(spread(&sub) < 0.003, "sub-pixel curve {sub:?}");
    assert!(spread(&map) > 3.0 * spread(&sub), "map {map:?} vs {sub:?}");
}

#[test]
fn more_particles_give_a_smaller_reported_std_that_matches_the_observed_error() {
    let square = Square {
        noise_sigma: 2.0,
        frames: 150,
        seed: 5,
        ..Square::default()
    };
    let truth = square.truth();
    let mut rows = Vec::new();
    // The filter on the map, whose error is the cloud's Monte Carlo error. (With the
    // sub-pixel reading most of the error is the reading's own, which M does not change.)
    for m in [500, 1000, 5000] {
        let job = job_with(
            &truth,
            &[0],
            serde_json::json!({ "particles": m, "seed": 1,
                "filter": { "reading": "map" } }),
        );
        let out = run(&square, &job);
        let s = &out.series[0];
        let t = trac(&s.dx, &truth.rois[0].dx);
        let e = rmse(&s.dx, &truth.rois[0].dx);
        // The mean-removed error compares with the reported std (itself per frame).
        let sd = (s.std_x.iter().map(|v| v * v).sum::<f64>() / s.std_x.len() as f64).sqrt();
        eprintln!("M = {m}: TRAC {t:.5} RMSE {e:.4} px, reported std {sd:.4} px");
        rows.push((m, t, e, sd));
    }
    let (_, _, _, sd500) = rows[0];
    let (_, t5000, e5000, sd5000) = rows[2];
    // Monte Carlo error falls as 1/√M: ten times the particles, about a third of the std.
    assert!(
        sd500 / sd5000 > 2.0,
        "std {sd500} at M=500 vs {sd5000} at M=5000"
    );
    assert!(
        rows[0].3 > rows[1].3 && rows[1].3 > rows[2].3,
        "std does not shrink with M: {rows:?}"
    );
    assert!(t5000 >= 0.999, "TRAC {t5000}");
    // At M = 5000 the reported std accounts for the error within a factor of two.
    assert!(
        e5000 < 2.0 * sd5000 && e5000 > 0.5 * sd5000,
        "RMSE {e5000} vs std {sd5000}"
    );
}

#[test]
fn the_same_seed_gives_bit_identical_series_on_one_and_two_threads() {
    let square = Square {
        noise_sigma: 2.0,
        frames: 40,
        seed: 2,
        ..Square::default()
    };
    let truth = square.truth();
    let job = job_for(&truth, &[0, 1], 3000, 42);
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run(&square, &job))
    };
    let (one, two) = (on(1), on(2));
    assert!(one == two, "series differ between 1 and 2 threads");
    let other_seed = run(&square, &job_for(&truth, &[0, 1], 3000, 43));
    assert!(other_seed != one, "the seed has no effect");
}

#[test]
fn an_roi_over_both_edges_of_a_thin_beam_is_rejected_with_a_reason() {
    // The ROI's centre (row 23.5) lies midway between the beam's top and bottom edges
    // (rows 12 and 36): which one it was drawn on cannot be told.
    let beam = Cantilever {
        frames: 4,
        ..Cantilever::default()
    };
    let truth = beam.truth();
    let spec: JobSpec = serde_json::from_value(serde_json::json!({
        "rois": [{ "name": "both", "x": 600, "y": 72, "width": 32, "height": 48 }],
    }))
    .unwrap();
    let rec = truth.recording();
    let job = Job::parse(&spec, rec, |m| m == "builtin", &JobLimits::default()).unwrap();
    let err = pipeline::run(&job, &SceneSource(&beam), &builtin(), &pipeline::Quiet)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("\"both\"") && err.contains("equally near its centre"),
        "{err}"
    );
    // On the map (and so for thresholding and magnified crops) any two edges are refused.
    let mut on_map = spec.clone();
    on_map.filter = serde_json::from_value(serde_json::json!({ "reading": "map" })).unwrap();
    let job = Job::parse(&on_map, rec, |m| m == "builtin", &JobLimits::default()).unwrap();
    let err = pipeline::run(&job, &SceneSource(&beam), &builtin(), &pipeline::Quiet)
        .unwrap_err()
        .to_string();
    assert!(err.contains("2 parallel edges"), "{err}");
}

/// Asks to cancel once tracking has reached `at` frames; records how far it got.
struct CancelAt {
    at: usize,
    furthest: std::sync::atomic::AtomicUsize,
    asked: std::sync::atomic::AtomicBool,
}

impl pipeline::Observer for CancelAt {
    fn progress(&self, stage: &str, done: usize, _total: usize) {
        use std::sync::atomic::Ordering::SeqCst;
        if stage == "track" {
            self.furthest.fetch_max(done, SeqCst);
            if done >= self.at {
                self.asked.store(true, SeqCst);
            }
        }
    }
    fn cancelled(&self) -> bool {
        self.asked.load(std::sync::atomic::Ordering::SeqCst)
    }
}

#[test]
fn a_cancel_stops_the_pipeline_before_the_next_frame() {
    let square = Square {
        frames: 64,
        ..Square::default()
    };
    let job = job_for(&square.truth(), &[0, 1], 1000, 0);
    // Mid-chunk (frames go through the edge model 16 at a time) and at a chunk's end.
    for at in [21, 32] {
        let observer = CancelAt {
            at,
            furthest: Default::default(),
            asked: Default::default(),
        };
        let result = pipeline::run(&job, &SceneSource(&square), &builtin(), &observer);
        assert!(matches!(result, Err(pipeline::PipelineError::Cancelled)));
        let furthest = observer.furthest.into_inner();
        assert_eq!(furthest, at, "no frame was tracked after the cancel");
    }
}

#[test]
fn magnifying_a_band_multiplies_its_tone_by_one_plus_alpha_and_leaves_the_other() {
    // 0.3 px at 5 Hz plus 0.3 px at 12 Hz in x; band 4–6 Hz, α = 10. Tracked by HED-PF on
    // the magnified crops, the 5 Hz amplitude should be 11× the true one (within 15 %),
    // the 12 Hz one unchanged (within 15 %). Amplitudes are read after the band-pass has
    // settled (the first 2 s dropped; 4 s left hold whole periods of both tones).
    let square = Square {
        width: 200,
        height: 200,
        side: 110.0,
        amplitude_px: 0.3,
        frequency_hz: 5.0,
        tones: vec![hedpf::synth::Tone {
            amplitude_px: 0.3,
            frequency_hz: 12.0,
            phase_rad: 0.0,
        }],
        moves_y: false,
        fps: 50.0,
        frames: 300,
        noise_sigma: 2.0,
        seed: 5,
        ..Square::default()
    };
    let truth = square.truth();
    let alpha = 10.0;
    let job = job_with(
        &truth,
        &[0],
        serde_json::json!({ "bands": [{ "low_hz": 4.0, "high_hz": 6.0, "alpha": alpha }] }),
    );
    let out = pipeline::run(&job, &SceneSource(&square), &builtin(), &pipeline::Quiet)
        .expect("the job runs");
    let d = &out.displacements;
    assert_eq!(d.series.len(), 2);
    assert_eq!((d.series[0].band, d.series[1].band), (None, Some(0)));
    let settled = 100;
    let amp = |s: &[f64], f: f64| amplitude_at(&s[settled..], f, 50.0);
    let plain = &d.series[0].dx;
    let magnified = &d.series[1].dx;
    let (g5, g12) = (amp(magnified, 5.0) / 0.3, amp(magnified, 12.0) / 0.3);
    eprintln!(
        "unmagnified: 5 Hz {:.4} px, 12 Hz {:.4} px; magnified: 5 Hz ×{g5:.3} (want {}), 12 Hz ×{g12:.3}",
        amp(plain, 5.0),
        amp(plain, 12.0),
        1.0 + alpha
    );
    assert!(
        (g5 / (1.0 + alpha) - 1.0).abs() <= 0.15,
        "5 Hz grew ×{g5:.3}, expected ×{}",
        1.0 + alpha
    );
    assert!((g12 - 1.0).abs() <= 0.15, "12 Hz changed ×{g12:.3}");
    // Resonances: 5 Hz from the band's series, 12 Hz (outside the band) from the plain.
    let modal = hedpf::modal::analyse(&job.modal, d);
    let peaks: Vec<(Option<u32>, f64)> = modal
        .frequencies
        .peaks
        .iter()
        .map(|p| (p.band, p.frequency_hz))
        .collect();
    eprintln!("resonances {peaks:?}");
    assert!(
        peaks
            .iter()
            .any(|&(b, f)| b == Some(0) && (f - 5.0).abs() < 0.05)
    );
    assert!(
        peaks
            .iter()
            .any(|&(b, f)| b.is_none() && (f - 12.0).abs() < 0.05)
    );
    assert_eq!(out.previews.len(), 1);
    assert_eq!(out.previews[0].frames.len(), 8);
}

#[test]
fn alpha_zero_leaves_the_square_unchanged_to_rounding() {
    use hedpf::magnify::pyramid::Spacing;
    use hedpf::magnify::{Magnifier, Options};
    let square = Square {
        width: 160,
        height: 120,
        side: 70.0,
        frames: 30,
        seed: 4,
        ..Square::default()
    };
    for (pyramid, orientations) in [(Spacing::Octave, 4), (Spacing::HalfOctave, 8)] {
        let options = Options {
            pyramid,
            orientations,
            ..Options::default()
        };
        let mut m = Magnifier::new(120, 160, square.fps, (4.0, 6.0, 0.0), &options);
        let mut out = Vec::new();
        let mut worst = 0f32;
        for i in 0..square.frames {
            let frame: Vec<f32> = square.render(i).pixels.iter().map(|&p| p as f32).collect();
            m.push(&frame, &mut out);
            worst = frame
                .iter()
                .zip(&out)
                .fold(worst, |w, (a, b)| w.max((a - b).abs()));
        }
        eprintln!("{pyramid:?} × {orientations}: largest change {worst:.5} gray levels");
        // The issue asks ≤ 1 gray level; f32 rounding leaves a few 1e-5.
        assert!(worst <= 1e-3, "{pyramid:?}: {worst}");
    }
}

#[test]
fn each_baseline_tracks_the_square_to_a_trac_of_099_and_3_percent_in_amplitude() {
    // The paper's square, unmagnified, σ = 2 gray levels of noise: each edge read across
    // itself (right edge x, bottom edge y).
    let square = Square {
        noise_sigma: 2.0,
        seed: 11,
        ..Square::default()
    };
    let truth = square.truth();
    for method in ["pme", "threshold", "template"] {
        let job = job_with(&truth, &[0, 1], serde_json::json!({ "method": method }));
        let out = pipeline::run(&job, &SceneSource(&square), &builtin(), &pipeline::Quiet)
            .expect("the job runs");
        let d = &out.displacements;
        for (got, want, name) in [
            (&d.series[0].dx, &truth.rois[0].dx, "right dx"),
            (&d.series[1].dy, &truth.rois[1].dy, "bottom dy"),
        ] {
            let t = trac(got, want);
            let amp = amplitude_at(got, 5.0, 250.0);
            let e = rmse(got, want);
            eprintln!(
                "{method} {name}: TRAC {t:.5}, amplitude {amp:.4} ({:+.2} %), RMSE {e:.4} px",
                100.0 * (amp - 1.0)
            );
            assert!(t >= 0.99, "{method} {name}: TRAC {t}");
            assert!(
                (amp - 1.0).abs() <= 0.03,
                "{method} {name}: amplitude {amp}"
            );
        }
        match method {
            "pme" => {
                assert!(d.series[0].ess.is_empty() && d.series[0].quality.is_empty());
                // The paper's conversion, 2π/λ, reads the edge's phase as if it were a
                // grating's: a gain error of a few per cent at λ = 16 px.
                let job = job_with(
                    &truth,
                    &[0],
                    serde_json::json!({ "method": "pme", "pme": { "scale": "wavelength" } }),
                );
                let out = pipeline::run(&job, &SceneSource(&square), &builtin(), &pipeline::Quiet)
                    .expect("the job runs");
                let amp = amplitude_at(&out.displacements.series[0].dx, 5.0, 250.0);
                eprintln!("pme through 2π/λ: amplitude {amp:.4}");
                assert!((amp - 1.0).abs() > 0.01, "{amp}");
            }
            "threshold" => assert_eq!(d.series[0].dropouts.len(), square.frames),
            "template" => {
                let q = &d.series[0].quality;
                assert!(
                    q.len() == square.frames && q.iter().all(|&q| q > 0.9),
                    "{q:?}"
                );
            }
            _ => unreachable!(),
        }
    }
}

#[test]
fn template_matching_follows_a_speckled_square_to_two_hundredths_of_a_pixel() {
    // DIC's own case: a subset on a speckled surface (dots of σ = 1.5 px, ±40 % contrast),
    // 1 px diagonal motion at 5 Hz, σ = 2 noise. The subset is 41 × 41 px in the
    // square's middle.
    let square = Square {
        noise_sigma: 2.0,
        speckle: 0.4,
        frames: 100,
        seed: 21,
        ..Square::default()
    };
    let truth = square.truth();
    let job = job_with(
        &truth,
        &[],
        serde_json::json!({
            "rois": [{ "name": "subset", "x": 180, "y": 180, "width": 41, "height": 41 }],
            "method": "template",
        }),
    );
    let out = pipeline::run(&job, &SceneSource(&square), &builtin(), &pipeline::Quiet)
        .expect("the job runs");
    let s = &out.displacements.series[0];
    let (ex, ey) = (
        rmse(&s.dx, &truth.rois[0].dx),
        rmse(&s.dy, &truth.rois[0].dy),
    );
    let worst_q = s.quality.iter().copied().fold(1.0f64, f64::min);
    let mean_std = s.std_x.iter().sum::<f64>() / s.std_x.len() as f64;
    eprintln!(
        "template on speckle: RMSE x {ex:.4} px, y {ey:.4} px; lowest ZNCC {worst_q:.4}; mean std_x {mean_std:.4} px"
    );
    assert!(ex <= 0.02 && ey <= 0.02, "RMSE {ex}, {ey}");
    assert!(worst_q > 0.95, "ZNCC {worst_q}");
}

/// The square's two ROIs (right edge, bottom edge) made `across` px long across their edge,
/// starting `before` px ahead of the truth's ROI, for magnified motion.
fn widened_rois(truth: &Truth, before: u32, across: u32) -> Vec<serde_json::Value> {
    truth
        .rois
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let (x, y, w, h) = if i == 0 {
                (r.x - before, r.y, across, r.height)
            } else {
                (r.x, r.y - before, r.width, across)
            };
            serde_json::json!({ "name": r.name, "x": x, "y": y, "width": w, "height": h })
        })
        .collect()
}

/// The paper's magnified comparison (Fig. 5 case, 2 px peak to peak, α = 20): each
/// method's band series against the true motion and against the ideal magnification of
/// it, with every level kept and with the levels that would clip left out
/// (`min_wavelength_px` 2·α·δ = 40); asserts that every method reads the unmagnified
/// motion and sees the magnified one grown. Heavy, so ignored
/// (`cargo test --release --test vision -- --ignored --nocapture magnified_methods`).
#[test]
#[ignore = "sixteen magnified 250-frame runs"]
fn magnified_methods_compared_on_the_papers_square() {
    let square = Square {
        seed: 12,
        ..Square::default()
    };
    let truth = square.truth();
    // ±21 px of magnified motion: 80 px across the edge.
    let rois = widened_rois(&truth, 20, 80);
    // What an ideal magnifier would put in the frames: δ + α·(band-passed δ), through the
    // same causal Butterworth band-pass, settling over the record's first ~0.4 s.
    let ideal = |want: &[f64]| -> Vec<f64> {
        let filter = hedpf::magnify::temporal::BandPass::butterworth(3.0, 7.0, 250.0, 4);
        let c = filter.coefficients_f32();
        let mut state = vec![0f32; 2 * c.len()];
        want.iter()
            .map(|&d| {
                let passed = hedpf::magnify::temporal::step(&c, &mut state, (d - want[0]) as f32);
                d + 20.0 * passed as f64
            })
            .collect()
    };
    // The x series of the first ROI, the y series of the second.
    let ideals = [ideal(&truth.rois[0].dx), ideal(&truth.rois[1].dy)];
    for (ideal, want) in ideals.iter().zip([&truth.rois[0].dx, &truth.rois[1].dy]) {
        // Over one second the band-pass settles for most of the record: even the ideal
        // magnification is a poor copy of the sinusoid (TRAC 0.673), the ceiling of any
        // tracker's TRAC against the true motion.
        assert!((trac(ideal, want) - 0.673).abs() < 0.01);
    }
    for (method, min_wavelength) in ["hed-pf", "pme", "threshold", "template"]
        .into_iter()
        .flat_map(|m| [(m, 0.0), (m, 40.0)])
    {
        let mut extra = serde_json::json!({
            "rois": rois,
            "method": method,
            "bands": [{ "low_hz": 3.0, "high_hz": 7.0, "alpha": 20.0 }],
            "magnification": { "min_wavelength_px": min_wavelength },
        });
        if method == "template" {
            extra["template"] = serde_json::json!({ "search_px": 24 });
        }
        let job = job_with(&truth, &[0, 1], extra);
        let out = pipeline::run(&job, &SceneSource(&square), &builtin(), &pipeline::Quiet)
            .expect("the job runs");
        let d = &out.displacements;
        for (k, s) in d.series.iter().enumerate() {
            let (got, want) = if k % 2 == 0 {
                (&s.dx, &truth.rois[0].dx)
            } else {
                (&s.dy, &truth.rois[1].dy)
            };
            let (t, amplitude) = (trac(got, want), amplitude_at(got, 5.0, 250.0));
            let ideal = &ideals[k % 2];
            let to_ideal = trac(got, ideal);
            eprintln!(
                "{method:9} λ ≥ {min_wavelength:2} {:11} band {:?}: TRAC {t:.4} (to the ideal magnification {to_ideal:.4}; the ideal's own {:.4}), 5 Hz amplitude {amplitude:.2} px (ideal {:.2})",
                s.roi,
                s.band,
                trac(ideal, want),
                amplitude_at(ideal, 5.0, 250.0)
            );
            if s.band.is_some() && min_wavelength > 0.0 {
                // With the levels that would clip left out, the magnified frames hold a
                // blurred edge moving as the ideal does, and every method reads it
                // (measured 0.9991 threshold, 0.9993 hed-pf reading the map's ridge,
                // 0.9997 template, 0.9998 pme; hed-pf on the map as it was, 0.922).
                assert!(to_ideal >= 0.998, "{method}: {to_ideal}");
            }
            if s.band.is_none() {
                // Unmagnified, every method reads the 1 px motion (measured ≥ 0.9986,
                // amplitude within 2 %).
                assert!(
                    t >= 0.998 && (amplitude - 1.0).abs() <= 0.03,
                    "{method}: {t} {amplitude}"
                );
            } else {
                // Magnified, every method sees more than twice the motion (measured 2.3 px
                // for hed-pf, the most ghosted, to 13.8 px for template).
                assert!(amplitude > 2.0, "{method}, magnified: {amplitude} px");
            }
        }
    }
}

#[test]
fn a_magnified_job_gives_bit_identical_series_on_one_and_two_threads() {
    let square = Square {
        width: 160,
        height: 160,
        side: 88.0,
        frames: 32,
        seed: 3,
        ..Square::default()
    };
    let truth = square.truth();
    let job = job_with(
        &truth,
        &[0, 1],
        serde_json::json!({ "bands": [{ "low_hz": 3.0, "high_hz": 7.0, "alpha": 5.0 }], "particles": 1000 }),
    );
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                pipeline::run(&job, &SceneSource(&square), &builtin(), &pipeline::Quiet)
                    .expect("the job runs")
            })
    };
    let (one, two) = (on(1), on(2));
    assert!(
        one.displacements == two.displacements,
        "series differ between 1 and 2 threads"
    );
    // A magnified series is assessed with its ROI's contrast, seen unmagnified (its own
    // crops have no unmagnified frame: it read 0, and every one was `low_contrast`).
    let series = &one.displacements.series;
    for s in series.iter().filter(|s| s.band.is_some()) {
        let roi = series
            .iter()
            .find(|u| u.band.is_none() && u.roi == s.roi)
            .expect("its unmagnified series");
        assert_eq!(s.assessment.edge_contrast, roi.assessment.edge_contrast);
        assert!(s.assessment.edge_contrast > 20.0, "{:?}", s.assessment);
        assert!(
            s.assessment
                .findings
                .iter()
                .all(|f| f.code != "low_contrast"),
            "{:?}",
            s.assessment.findings
        );
    }
    assert_eq!(one.previews, two.previews);
}

/// Peak locking, measured: the gain (least-squares amplitude ÷ true amplitude) of the
/// square's bottom edge for motions from 0.02 to 1 px at 5 Hz, with perfectly sharp edges
/// and behind a lens blur of σ = 0.5 px; M = 20 000, noise σ = 2, 500 frames (the README's
/// "Peak locking" quotes the figures):
/// `cargo test --release --test vision -- --ignored --nocapture small_motions`.
///
/// Each gain carries the tracker's noise: its standard error is the error's RMS over
/// A·√(N/2). Asserted, with 3 of those: at 1 px both read within 1 %; behind the lens
/// every amplitude reads within the 4 % peak-locking budget the README states; a perfect
/// step reads a 0.02 px motion with a lower gain than a 1 px one (the locking itself).
/// Small motions on perfectly sharp and on blurred edges, noise σ 3, M = 5000 (the issue's
/// case): the gain within 2 % at 0.02, 0.05, 0.2 and 1 px, allowing three standard errors
/// of the gain's own estimate (the RMSE over √(N/2) of the amplitude), and the map reading
/// beside it, which locks on the perfect step.
#[test]
#[ignore = "twelve 1000-frame runs"]
fn small_motions_read_with_unit_gain_on_sharp_and_blurred_edges() {
    for (psf_px, filter) in [
        (0.0, serde_json::json!({})),
        (0.5, serde_json::json!({})),
        (0.0, serde_json::json!({ "reading": "map" })),
    ] {
        let mut line = format!("psf {psf_px} px, filter {filter}:");
        let mut gains = Vec::new();
        for amplitude_px in [0.02, 0.05, 0.2, 1.0] {
            let square = Square {
                amplitude_px,
                frames: 1000,
                noise_sigma: 3.0,
                psf_px,
                seed: 9,
                ..Square::default()
            };
            let truth = square.truth();
            let job = job_with(
                &truth,
                &[1],
                serde_json::json!({ "particles": 5000, "seed": 3, "filter": filter }),
            );
            let out = run(&square, &job);
            let got = &out.series[0].dy;
            let gain = amplitude_at(got, 5.0, 250.0) / amplitude_px;
            let half_n = (truth.frame_count as f64 / 2.0).sqrt();
            let se = rmse(got, &truth.rois[1].dy) / (amplitude_px * half_n);
            line += &format!("  {amplitude_px} px → gain {gain:.4} (± {se:.4})");
            gains.push((amplitude_px, gain, se));
        }
        eprintln!("{line}");
        if filter.get("reading").is_none() {
            for &(a, g, se) in &gains {
                assert!(
                    (g - 1.0).abs() <= 0.02 + 3.0 * se,
                    "psf {psf_px}, {a} px: gain {g} ± {se}"
                );
            }
        } else {
            let (_, g, se) = gains[0];
            let (_, g1, se1) = gains[3];
            assert!(
                g < g1 - 3.0 * (se + se1),
                "map reading, perfect step: 0.02 px gain {g} vs 1 px {g1}"
            );
        }
    }
}

/// #15's two-tone case: 0.25 px at 6 Hz and 0.35 px at 15 Hz, band 5–7 Hz, α = 10. Each
/// method's band series is read at 6 Hz; its gain there, over 1 + α = 11, is what the
/// magnification delivered to the tracker. The band-pass is causal (a streaming
/// Butterworth of 2 Hz width), so the magnified motion builds up over its first second;
/// the gain is read over the whole record and over the part after 1 s. Swept over the
/// lens (psf 0: perfect steps; 1 px) and the pyramid's spacing. Prints the figures:
/// `cargo test --release --test vision -- --ignored --nocapture two_tone`.
#[test]
#[ignore = "magnified 750-frame runs of every method"]
fn two_tone_in_band_gain() {
    for (psf, pyramid) in [
        (0.0, "octave"),
        (0.0, "half_octave"),
        (1.0, "octave"),
        (1.0, "half_octave"),
    ] {
        let square = Square {
            amplitude_px: 0.25,
            frequency_hz: 6.0,
            tones: vec![hedpf::synth::Tone {
                amplitude_px: 0.35,
                frequency_hz: 15.0,
                phase_rad: 0.0,
            }],
            noise_sigma: 2.0,
            psf_px: psf,
            frames: 750,
            seed: 5,
            ..Square::default()
        };
        let truth = square.truth();
        // ±3 px of magnified motion and the other tone: 48 px across the edge.
        let rois = widened_rois(&truth, 8, 48);
        for method in ["hed-pf", "pme", "threshold", "template"] {
            let mut extra = serde_json::json!({
                "rois": rois,
                "method": method,
                "bands": [{ "low_hz": 5.0, "high_hz": 7.0, "alpha": 10.0 }],
                "magnification": { "pyramid": pyramid },
            });
            if method == "template" {
                extra["template"] = serde_json::json!({ "search_px": 8 });
            }
            let job = job_with(&truth, &[0, 1], extra);
            let out = pipeline::run(&job, &SceneSource(&square), &builtin(), &pipeline::Quiet)
                .expect("the job runs");
            let gains: Vec<String> = out
                .displacements
                .series
                .iter()
                .enumerate()
                .filter(|(_, s)| s.band.is_some())
                .map(|(k, s)| {
                    let v = if k % 2 == 0 { &s.dx } else { &s.dy };
                    let (whole, settled) = (
                        amplitude_at(v, 6.0, 250.0) / 0.25,
                        amplitude_at(&v[250..], 6.0, 250.0) / 0.25,
                    );
                    // Measured 10.0–11.0 after the band-pass's first second, every method
                    // and setting; over the whole record lower by the build-up (8.8–9.6).
                    assert!(
                        (settled / 11.0 - 1.0).abs() <= 0.10 && whole < settled,
                        "{method}, psf {psf}, {pyramid}: {whole} / {settled}"
                    );
                    format!(
                        "{:.2}, after 1 s {:.2} (15 Hz {:.2})",
                        amplitude_at(v, 6.0, 250.0) / 0.25,
                        amplitude_at(&v[250..], 6.0, 250.0) / 0.25,
                        amplitude_at(&v[250..], 15.0, 250.0) / 0.35
                    )
                })
                .collect();
            let clipped: Vec<String> = out.displacements.magnification[0]
                .levels
                .iter()
                .filter(|l| l.clipped_fraction > 0.005)
                .map(|l| {
                    format!(
                        "λ {} px {:.0} %",
                        l.wavelength_px,
                        100.0 * l.clipped_fraction
                    )
                })
                .collect();
            eprintln!(
                "| psf {psf} | {pyramid} | {method} | {} | {} |",
                gains.join(" / "),
                clipped.join(", ")
            );
        }
    }
}

/// `hed-bsds`, fetched and converted on first use: the converted graph computes what a
/// plain forward pass of the same weights does, and its fused map peaks on a square's
/// true edges and stays low on the flat inside and outside.
#[test]
fn the_learned_hed_runs_its_own_forward_pass_and_peaks_on_the_true_edges() {
    use hedpf::edges::{CropBatch, hed_bsds};
    use hedpf::ingest::FrameSource;
    use hedpf::models::Registry;
    let registry = Registry::new(&[], 2).expect("the registry");
    let model = registry
        .get(hed_bsds::NAME)
        .expect("hed-bsds is provisioned from the Python package index");
    // A square 60 px on a side, its left edge between columns 33 and 34 and its top edge
    // between rows 17 and 18 (at rest in frame 0).
    let square = Square {
        width: 128,
        height: 96,
        side: 60.0,
        noise_sigma: 2.0,
        frames: 1,
        ..Square::default()
    };
    let frame = SceneSource(&square).frame(0).unwrap();
    let batch = CropBatch {
        count: 1,
        height: frame.height,
        width: frame.width,
        pixels: frame.pixels.clone(),
    };
    let map = model.edges(&batch).unwrap();
    let at = |x: usize, y: usize| map.pixels[y * map.width + x];
    let mut worst_offset = 0f64;
    let mut weakest_peak = f32::INFINITY;
    for y in 26..70 {
        let (x, v) = (20..50)
            .map(|x| (x, at(x, y)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        worst_offset = worst_offset.max((x as f64 + 0.5 - 34.0).abs());
        weakest_peak = weakest_peak.min(v);
    }
    let flat = [(64, 48), (10, 48), (64, 6), (120, 90)]
        .iter()
        .map(|&(x, y)| at(x, y))
        .fold(0f32, f32::max);
    eprintln!("peak offset {worst_offset} px, weakest peak {weakest_peak}, flat {flat}");
    // The step lies between two columns: the peak must be on one of them.
    assert!(
        worst_offset <= 0.5,
        "the ridge strays {worst_offset} px from the edge"
    );
    assert!(
        weakest_peak > 0.5 && flat < 0.1,
        "peak {weakest_peak}, flat {flat}"
    );

    // The graph against the forward pass, on a 20×24 crop over the square's corner.
    let weights = hedpf::models::hed_bsds::read_keras(&hedpf::models::hed_bsds::weights_path(
        &registry.provisioned_dir(),
    ))
    .unwrap();
    let (h, w, x0, y0) = (20, 24, 22, 8);
    let crop: Vec<f32> = (0..h * w)
        .map(|i| frame.pixels[(y0 + i / w) * frame.width + x0 + i % w])
        .collect();
    let got = model
        .edges(&CropBatch {
            count: 1,
            height: h,
            width: w,
            pixels: crop.clone(),
        })
        .unwrap();
    let mut image = Vec::new();
    for mean in hed_bsds::MEAN_BGR {
        image.extend(crop.iter().map(|p| p - mean));
    }
    let want = hed_bsds::reference(&weights, &image, h, w);
    let worst = got
        .pixels
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    let spread =
        want.iter().fold(0f32, |m, v| m.max(*v)) - want.iter().fold(1f32, |m, v| m.min(*v));
    eprintln!("graph vs forward pass: {worst}; map spans {spread}");
    assert!(worst < 1e-4, "largest difference {worst}");
    assert!(
        spread > 0.5,
        "the crop's map is flat ({spread}): the check would be empty"
    );
}
