//! The modal stage's cost for the cantilever acceptance case: 16 series × 1500 samples
//! (x and y each), spectra, resonances, shapes and agreement figures, beside a naive
//! O(N²) transform of the same series as the baseline.
//!
//! `cargo bench --bench modal`

use std::f64::consts::TAU;
use std::time::Instant;

use hedpf::job::{JobSpec, modal_spec};
use hedpf::modal;
use hedpf::rng::Stream;
use hedpf::synth::{Cantilever, Scene};
use hedpf::track::{Displacements, Series};

fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let clock = Instant::now();
            f();
            clock.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[runs / 2]
}

fn main() {
    let truth = Cantilever::default().truth();
    let noise = Stream::new(1, 2);
    // The truth plus 0.01 px of tracking noise, as a job would measure it.
    let series: Vec<Series> = truth
        .rois
        .iter()
        .enumerate()
        .map(|(r, t)| {
            let n = t.dy.len();
            let jitter = |i: usize, axis: u64| {
                0.01 * noise.normal((r as u64 * 2 + axis) * 10_000 + i as u64)
            };
            Series {
                roi: t.name.clone(),
                band: None,
                dx: (0..n).map(|i| jitter(i, 0) * 50.0).collect(),
                dy: t
                    .dy
                    .iter()
                    .enumerate()
                    .map(|(i, v)| v + jitter(i, 1))
                    .collect(),
                std_x: vec![0.5; n],
                std_y: vec![0.01; n],
                spread_x: vec![5.0; n],
                spread_y: vec![0.1; n],
                ess: vec![1000.0; n],
                quality: Vec::new(),
                dropouts: Vec::new(),
                assessment: Default::default(),
            }
        })
        .collect();
    let displacements = Displacements {
        fps: truth.fps,
        units: "px".into(),
        series,
        magnification: Vec::new(),
    };
    let spec: JobSpec = serde_json::from_value(serde_json::json!({
        "rois": truth.rois.iter().map(|r| serde_json::json!({
            "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height
        })).collect::<Vec<_>>(),
        "reference": {
            "series": truth.rois.iter().map(|r| serde_json::json!({ "roi": r.name, "dy": r.dy })).collect::<Vec<_>>()
        }
    }))
    .unwrap();
    let modal_spec = modal_spec(&spec).unwrap();

    let mut found = Vec::new();
    let analyse = median_ms(21, || {
        found = modal::analyse(&modal_spec, &displacements)
            .frequencies
            .peaks;
    });
    let serialise = median_ms(11, || {
        let r = modal::analyse(&modal_spec, &displacements);
        std::hint::black_box(serde_json::to_string(&r.spectra).unwrap().len());
    });
    // Baseline: the amplitude spectrum of every series by the DFT's definition.
    let naive = median_ms(3, || {
        for s in &displacements.series {
            for v in [&s.dx, &s.dy] {
                let n = v.len();
                let mut out = vec![0.0; n / 2 + 1];
                for (k, o) in out.iter_mut().enumerate() {
                    let (mut re, mut im) = (0.0, 0.0);
                    for (i, x) in v.iter().enumerate() {
                        let (sn, cs) = (TAU * (k * i) as f64 / n as f64).sin_cos();
                        re += x * cs;
                        im -= x * sn;
                    }
                    *o = re.hypot(im);
                }
                std::hint::black_box(out);
            }
        }
    });
    println!("modal stage, 16 ROIs × 1500 samples (x and y), 1 thread");
    println!("{:<44} {:>10}", "case", "ms");
    println!(
        "{:<44} {:>10.2}",
        "analyse (spectra, peaks, ODS, MAC, TRAC)", analyse
    );
    println!("{:<44} {:>10.2}", "analyse + spectra JSON", serialise);
    println!(
        "{:<44} {:>10.2}",
        "naive DFT spectra only (baseline)", naive
    );
    println!("naive / analyse: {:.1}×", naive / analyse);
    println!(
        "resonances: {:?}",
        found
            .iter()
            .map(|p| (p.frequency_hz * 1e4).round() / 1e4)
            .collect::<Vec<_>>()
    );
}
