//! The hard scenes of #15, each method on the same frames: the cantilever as a user
//! draws its ROIs (16 of 15 × 16 px on the top edge, psf 0, noise σ 2.5, 1200 frames,
//! the weakest mode 0.015 px at the tip), then behind a lens, with occluders, a clipped
//! hot spot, a distractor edge moving at 31 Hz, and at a quarter of the light. Prints the
//! README's table: modes found within 0.05 %, spurious peaks, the worst ODS MAC, the
//! median TRAC, ROIs left out. Then #15's clean square (psf 0, noise σ 3, 0.7 px at 7 Hz):
//! HED-PF's TRAC, RMSE and gain across its two edges, on the same edge model.
//!
//! `cargo bench --bench scenes` (`HEDPF_BENCH_SCENES=occluders,hot` for some scenes, by
//! substring; `HEDPF_BENCH_METHODS=hed-pf` for some methods; `HEDPF_BENCH_EDGE_MODEL`
//! for another edge model than `builtin`; `HEDPF_BENCH_SEED=N` for a scene the tests
//! have not seen: other clutter, occluders, hot spot and noise; `HEDPF_BENCH_SHIFT=0.5`
//! for the beam moved down by that many pixels, its top edge from a pixel boundary to a
//! pixel's centre; `HEDPF_BENCH_ROI_HEIGHT=20` for taller ROIs; `HEDPF_BENCH_DISTRACTOR_HZ`
//! for the distractor at another frequency than 31 Hz; `HEDPF_BENCH_FREQ_SCALE=1.2` for
//! every mode's frequency scaled by that factor; `HEDPF_BENCH_PHASE=1.0` for that many
//! radians added to mode k's phase k times; `HEDPF_BENCH_SCENES=square` for the square
//! alone; `HEDPF_BENCH_BOUND=1` for each ROI's error against the bound of its pixels
//! ([`scenes::bounds`]), and the worst MAC with the errors shrunk to it and with white
//! errors at it: what no reading could better).

#[path = "../tests/common/scenes.rs"]
mod scenes;

use hedpf::edges::EdgeModel;
use hedpf::job::{Job, JobLimits, JobSpec};
use hedpf::modal::fit::{amplitude_at, rmse};
use hedpf::modal::trac::trac;
use hedpf::synth::{Scene, SceneSource};

/// #15's clean square ([`scenes::sharp_square`], the test's scene unless `seed`, M = 5000),
/// tracked by HED-PF on `model`: TRAC, RMSE and gain at 7 Hz across the right and the
/// bottom edge.
fn square_row(model: &dyn EdgeModel, seed: Option<u64>) -> String {
    let square = scenes::sharp_square(seed.unwrap_or(scenes::SHARP_SQUARE_SEED));
    let truth = square.truth();
    let spec: JobSpec = serde_json::from_value(serde_json::json!({
        "rois": truth.rois[..2].iter().map(|r| serde_json::json!({
            "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height
        })).collect::<Vec<_>>(),
        "particles": 5000,
        "seed": scenes::SHARP_SQUARE_JOB_SEED,
    }))
    .expect("a spec");
    let job = Job::parse(
        &spec,
        truth.recording(),
        |m| m == "builtin",
        &JobLimits::default(),
    )
    .expect("a valid job");
    let d = hedpf::pipeline::run(&job, &SceneSource(&square), model, &hedpf::pipeline::Quiet)
        .expect("the job runs")
        .displacements;
    let edges = [
        (&d.series[0].dx, &truth.rois[0].dx),
        (&d.series[1].dy, &truth.rois[1].dy),
    ];
    let cell = |f: &dyn Fn(&[f64], &[f64]) -> f64, digits: usize| {
        edges
            .iter()
            .map(|(got, want)| format!("{:.*}", digits, f(got, want)))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    format!(
        "| square, psf 0, noise σ 3, 0.7 px at 7 Hz | {} | {} px | {} |",
        cell(&|g, w| trac(g, w), 5),
        cell(&|g, w| rmse(g, w), 4),
        cell(&|g, _| amplitude_at(g, 7.0, 250.0) / 0.7, 4),
    )
}

fn main() {
    let name = std::env::var("HEDPF_BENCH_EDGE_MODEL").unwrap_or_else(|_| "builtin".into());
    let registry = hedpf::models::Registry::new(&[], 2).expect("the registry");
    let model = registry.get(&name).expect("the edge model loads");
    let model = model.as_ref();
    eprintln!("edge model {name}");
    let wanted = |var: &str, name: &str| {
        std::env::var(var).map_or(true, |v| v.split(',').any(|w| name.contains(w.trim())))
    };
    println!(
        "| scene | method | modes within 0.05 % | spurious | ODS MAC, worst mode | median TRAC | ROIs left out |"
    );
    println!("|---|---|---|---|---|---|---|");
    let seed: Option<u64> = std::env::var("HEDPF_BENCH_SEED")
        .ok()
        .map(|v| v.parse().expect("HEDPF_BENCH_SEED is an integer"));
    let shift: f64 = std::env::var("HEDPF_BENCH_SHIFT").map_or(0.0, |v| {
        v.parse().expect("HEDPF_BENCH_SHIFT is a number of pixels")
    });
    let roi_height: Option<u32> = std::env::var("HEDPF_BENCH_ROI_HEIGHT").ok().map(|v| {
        v.parse()
            .expect("HEDPF_BENCH_ROI_HEIGHT is a number of pixels")
    });
    let distractor_hz: Option<f64> = std::env::var("HEDPF_BENCH_DISTRACTOR_HZ")
        .ok()
        .map(|v| v.parse().expect("HEDPF_BENCH_DISTRACTOR_HZ is a frequency"));
    let freq_scale: f64 = std::env::var("HEDPF_BENCH_FREQ_SCALE").map_or(1.0, |v| {
        v.parse().expect("HEDPF_BENCH_FREQ_SCALE is a factor")
    });
    let phase: f64 = std::env::var("HEDPF_BENCH_PHASE").map_or(0.0, |v| {
        v.parse().expect("HEDPF_BENCH_PHASE is a number of radians")
    });
    let square = wanted("HEDPF_BENCH_SCENES", "square") && wanted("HEDPF_BENCH_METHODS", "hed-pf");
    for (name, mut beam) in scenes::scenes(1200) {
        if !wanted("HEDPF_BENCH_SCENES", name) {
            continue;
        }
        if let Some(seed) = seed {
            beam.seed = seed;
        }
        beam.center_y += shift;
        if let Some(h) = roi_height {
            beam.roi_height = h;
        }
        for (k, m) in beam.modes.iter_mut().enumerate() {
            m.frequency_hz *= freq_scale;
            m.phase_rad += phase * k as f64;
        }
        if let (Some(f), Some(d)) = (distractor_hz, beam.hazards.distractor.as_mut()) {
            d.frequency_hz = f;
        }
        for method in ["hed-pf", "pme", "template"] {
            if !wanted("HEDPF_BENCH_METHODS", method) {
                continue;
            }
            let clock = std::time::Instant::now();
            let s = scenes::score(&beam, method, 5000, model);
            println!("{}", s.row(name, method));
            if s.non_finite {
                println!("|  | ↑ a NaN or infinity in the documents |  |  |  |  |  |");
            }
            eprintln!("{name}, {method}: {:.1} s", clock.elapsed().as_secs_f64());
            eprintln!("  TRAC per ROI {:.4?}; MAC {:.4?}", s.tracs, s.macs);
            eprintln!("  peaks: {}", s.peaks.join("; "));
            let gains: Vec<String> = s
                .mode_gains
                .iter()
                .map(|g| {
                    let g: Vec<String> = g.iter().map(|g| format!("{g:.3}")).collect();
                    g.join("/")
                })
                .collect();
            eprintln!("  gain per ROI at modes 1/2/3/4: {}", gains.join(" "));
            for (k, r) in s.shape_residuals.iter().enumerate() {
                let r: Vec<String> = r
                    .iter()
                    .map(|v| v.map_or("-".into(), |v| format!("{:+.1}", 100.0 * v)))
                    .collect();
                eprintln!("  shape residual %, found mode {}: {}", k + 1, r.join(" "));
            }
            if std::env::var("HEDPF_BENCH_BOUND").is_ok() {
                let bounds = scenes::bounds(&beam);
                let r: Vec<String> = s
                    .error_var
                    .iter()
                    .zip(&bounds)
                    .map(|(e, b)| format!("{:.3}@{:.3}", (e / b).sqrt(), b.sqrt()))
                    .collect();
                eprintln!("  error rms / bound's @ bound px: {}", r.join(" "));
                // The same errors shrunk to each ROI's bound, and white errors at the
                // bound (20 seeded draws): what the worst MAC would be.
                let truth = beam.truth();
                let job = scenes::job(&beam, method, 5000);
                let worst = |dy: &[Vec<f64>]| {
                    scenes::macs_with(&beam, &job, &s.displacements, dy)
                        .into_iter()
                        .fold(f64::INFINITY, f64::min)
                };
                let shrunk: Vec<Vec<f64>> = s
                    .displacements
                    .series
                    .iter()
                    .zip(&truth.rois)
                    .zip(s.error_var.iter().zip(&bounds))
                    .map(|((m, t), (e, b))| {
                        let k = (b / e).sqrt();
                        m.dy.iter()
                            .zip(&t.dy)
                            .map(|(m, t)| t + k * (m - t))
                            .collect()
                    })
                    .collect();
                let mut ideal: Vec<f64> = (0..20u64)
                    .map(|draw| {
                        let noise = hedpf::rng::Stream::new(draw, 0xb0d);
                        let dy: Vec<Vec<f64>> = truth
                            .rois
                            .iter()
                            .zip(&bounds)
                            .enumerate()
                            .map(|(r, (t, b))| {
                                let n = noise.child(r as u64);
                                t.dy.iter()
                                    .enumerate()
                                    .map(|(i, t)| t + b.sqrt() * n.normal(i as u64))
                                    .collect()
                            })
                            .collect();
                        worst(&dy)
                    })
                    .collect();
                ideal.sort_by(f64::total_cmp);
                eprintln!(
                    "  worst MAC, errors shrunk to the bound {:.4}; white errors at the bound: median {:.4}, {} of 20 below 0.98, range {:.4}..{:.4}",
                    worst(&shrunk),
                    (ideal[9] + ideal[10]) / 2.0,
                    ideal.iter().filter(|m| **m < 0.98).count(),
                    ideal[0],
                    ideal[19]
                );
            }
            if !s.rejected.is_empty() {
                eprintln!("  rejected: {}", s.rejected.join("; "));
            }
            if !s.left_out.is_empty() {
                eprintln!("  left out: {}", s.left_out.join("; "));
            }
        }
    }
    if square {
        println!("\n| scene (HED-PF) | TRAC right / bottom | RMSE right / bottom | gain at 7 Hz |");
        println!("|---|---:|---:|---:|");
        println!("{}", square_row(model, seed));
    }
}
