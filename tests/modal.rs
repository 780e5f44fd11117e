//! The modal stage end to end on the synthetic cantilever (the paper's four bending
//! modes, 1500 fps, 1 s, 16 ROIs along the beam's top edge): resonances, deflection
//! shapes and series against the truth the scene was rendered from.

use hedpf::edges::OnnxEdgeModel;
use hedpf::job::{Job, JobLimits, JobSpec};
use hedpf::modal;
use hedpf::modal::shapes::{OdsMethod, mac_present};
use hedpf::models::builtin_manifest_path;
use hedpf::pipeline;
use hedpf::synth::SceneSource;
use hedpf::synth::{Cantilever, Scene, Truth};
use hedpf::track::Direction;

/// The true shape at each ROI: the mode's mean deflection over the ROI's columns.
fn true_shapes(beam: &Cantilever, truth: &Truth) -> Vec<Vec<f64>> {
    beam.roi_shapes(truth)
}

/// A job over the beam's 16 ROIs with the true series and shapes as references, and the
/// beam described as a lab would: 1 px = 1 mm, ROI centres from the clamp.
fn cantilever_job(beam: &Cantilever, truth: &Truth, particles: usize) -> Job {
    let shapes = true_shapes(beam, truth);
    let positions_px: Vec<f64> = truth
        .rois
        .iter()
        .map(|r| r.x as f64 + r.width as f64 / 2.0 - beam.clamp_x)
        .collect();
    let spec: JobSpec = serde_json::from_value(serde_json::json!({
        "rois": truth.rois.iter().map(|r| serde_json::json!({
            "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height
        })).collect::<Vec<_>>(),
        "particles": particles,
        "reference": {
            "series": truth.rois.iter().map(|r| serde_json::json!({ "roi": r.name, "dy": r.dy })).collect::<Vec<_>>(),
            "mode_shapes": beam.modes.iter().zip(&shapes).map(|(m, s)| serde_json::json!({
                "frequency_hz": m.frequency_hz, "shape": s
            })).collect::<Vec<_>>(),
            "cantilever": {
                "length_m": beam.length_px * 1e-3,
                "youngs_modulus_pa": 69e9,
                "density_kg_m3": 2700.0,
                "section": { "shape": "tube", "width_m": 0.05, "height_m": 0.025, "wall_m": 0.003 },
                "positions_px": positions_px,
                "metres_per_px": 1e-3
            }
        }
    }))
    .unwrap();
    let recording = truth.recording();
    Job::parse(&spec, recording, |m| m == "builtin", &JobLimits::default()).unwrap()
}

fn builtin() -> OnnxEdgeModel {
    hedpf::models::load(&builtin_manifest_path(), 2).expect("the built-in model loads")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n.is_multiple_of(2) {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    } else {
        v[n / 2]
    }
}

#[test]
fn the_cantilever_s_modes_are_found_to_a_hundredth_of_a_percent_with_their_shapes() {
    let beam = Cantilever {
        seed: 4,
        ..Cantilever::default()
    };
    let truth = beam.truth();
    assert_eq!(
        (truth.frame_count, truth.fps, truth.rois.len()),
        (1500, 1500.0, 16)
    );
    let true_shapes = true_shapes(&beam, &truth);
    // M = 20 000: the ROIs near the clamp move by a hundredth of a pixel, where M = 5000
    // leaves Monte Carlo noise of about 0.02 px.
    let job = cantilever_job(&beam, &truth, 20_000);
    let displacements = pipeline::run(&job, &SceneSource(&beam), &builtin(), &pipeline::Quiet)
        .expect("the job runs")
        .displacements;
    let clock = std::time::Instant::now();
    let results = modal::analyse(&job.modal, &displacements);
    eprintln!("modal stage: {:.1} ms", clock.elapsed().as_secs_f64() * 1e3);

    // Every ROI is read across its edge.
    assert!(results.report.directions.iter().all(|d| *d == Direction::Y));

    // Series: median TRAC against the truth.
    let report = &results.report;
    let tracs: Vec<f64> = report
        .trac
        .as_ref()
        .expect("reference series give TRAC")
        .iter()
        .map(|t| t.trac)
        .collect();
    assert_eq!(tracs.len(), 16);
    eprintln!("dy TRAC per ROI: {tracs:.4?}");
    let median = median(tracs);
    eprintln!("median TRAC {median:.4}");
    assert!(median >= 0.99, "median TRAC {median}");

    // Resonances: all four, each within 0.05 % of the truth.
    let peaks = &results.frequencies.peaks;
    let found: Vec<f64> = peaks.iter().map(|p| p.frequency_hz).collect();
    eprintln!("resonances {found:?}");
    assert_eq!(found.len(), 4, "{found:?}");
    for (f, m) in found.iter().zip(&beam.modes) {
        let rel = (f - m.frequency_hz).abs() / m.frequency_hz;
        eprintln!(
            "{:.2} Hz: found {f:.4} ({:.4} %)",
            m.frequency_hz,
            100.0 * rel
        );
        assert!(rel < 5e-4, "{f} vs {}", m.frequency_hz);
    }
    assert!((results.frequencies.resolution_hz - 1.0).abs() < 1e-12);

    // Shapes: the default ODS against the true shapes; the columns of the MAC matrix are
    // the given shapes (0..4), then the cantilever's analytic modes (4..8).
    let mac = report.mac.as_ref().expect("reference shapes give MAC");
    assert_eq!(mac.values.len(), 4);
    assert_eq!(mac.reference.len(), 8);
    for (k, row) in mac.values.iter().enumerate() {
        eprintln!(
            "mode {k}: MAC vs true {:.5}, vs analytic {:.5}",
            row[k],
            row[4 + k]
        );
    }
    // #5's bound for every mode. (Measured 0.9992, 0.9988, 0.9988, 0.9976 on this scene.)
    for (k, row) in mac.values.iter().enumerate() {
        assert!(row[k] >= 0.99, "mode {k}: MAC {}", row[k]);
        assert!(
            row[4 + k] >= 0.99,
            "mode {k}: MAC vs the analytic shape {}",
            row[4 + k]
        );
        // And it tells the modes apart.
        for (j, v) in row[..4].iter().enumerate() {
            if j != k {
                assert!(*v < 0.5, "mode {k} looks like mode {j}: {v}");
            }
        }
        let peak = report.modes[k]
            .ods
            .iter()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        assert!((peak - 1.0).abs() < 1e-12);
    }

    // The modal stage itself, on the true series: shapes and frequencies as rendered.
    let exact = hedpf::track::Displacements {
        series: displacements
            .series
            .iter()
            .zip(&truth.rois)
            .map(|(s, t)| hedpf::track::Series {
                dy: t.dy.clone(),
                ..s.clone()
            })
            .collect(),
        ..displacements.clone()
    };
    let ideal = modal::analyse(&job.modal, &exact);
    let ideal_mac = ideal.report.mac.as_ref().unwrap();
    for (k, m) in beam.modes.iter().enumerate() {
        let f = ideal.frequencies.peaks[k].frequency_hz;
        assert!(
            (f - m.frequency_hz).abs() / m.frequency_hz < 1e-4,
            "true series: {f}"
        );
        let v = ideal_mac.values[k][k];
        eprintln!("true series, mode {k}: {f:.4} Hz, MAC {v:.6}");
        assert!(v > 0.9999, "true series, mode {k}: MAC {v}");
    }
    let c = report.cantilever.as_ref().expect("a cantilever reference");
    assert!(
        c.finite_element
            .relative_error
            .iter()
            .all(|e| e.abs() < 5e-3)
    );

    // The paper's imaginary part, for comparison (it may collapse where a mode's
    // response is in phase with the window).
    let imag = modal::analyse(
        &modal::ModalSpec {
            ods: OdsMethod::Imag,
            ..job.modal.clone()
        },
        &displacements,
    );
    let imag_macs: Vec<f64> = imag
        .report
        .modes
        .iter()
        .zip(&true_shapes)
        .map(|(m, s)| mac_present(&m.ods, s))
        .collect();
    eprintln!("imaginary-part ODS MAC vs true: {imag_macs:.4?}");
}

/// The same scene with perfectly sharp edges (no lens blur) and with the default blur, at
/// M = 5000 and 20 000: MAC per mode and median TRAC (the README's table). Sharp edges
/// lock the filter's estimate toward the pixel grid for motions of hundredths of a pixel
/// (see the README, "Peak locking"), so for them MAC is asserted at 0.98, behind the lens
/// at #5's 0.99. `cargo test --release --test modal -- --ignored --nocapture`
#[test]
#[ignore = "four 1500-frame runs"]
fn sharp_and_blurred_edges_compared() {
    for psf_px in [0.0, 0.5] {
        for particles in [5000, 20_000] {
            let beam = Cantilever {
                seed: 4,
                psf_px,
                ..Cantilever::default()
            };
            let truth = beam.truth();
            let job = cantilever_job(&beam, &truth, particles);
            let d = pipeline::run(&job, &SceneSource(&beam), &builtin(), &pipeline::Quiet)
                .expect("the job runs")
                .displacements;
            let results = modal::analyse(&job.modal, &d);
            let mac = results.report.mac.as_ref().unwrap();
            let macs: Vec<f64> = (0..4).map(|k| mac.values[k][k]).collect();
            let tracs = results
                .report
                .trac
                .as_ref()
                .unwrap()
                .iter()
                .map(|t| t.trac)
                .collect();
            let median = median(tracs);
            eprintln!("psf {psf_px} px, M = {particles}: MAC {macs:.4?}, median TRAC {median:.4}");
            let floor = if psf_px > 0.0 { 0.99 } else { 0.98 };
            assert!(
                macs.iter().all(|&m| m >= floor),
                "psf {psf_px}, M = {particles}: {macs:?}"
            );
            // Monte Carlo noise: the weakest ROIs fall as 1/√M.
            assert!(
                median >= if particles >= 20_000 { 0.99 } else { 0.985 },
                "{median}"
            );
        }
    }
}
