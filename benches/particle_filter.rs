//! Particle updates per second (predict + weigh + estimate, resampling included) on one
//! ROI, at M = 500, 5000 and 30 000, on 1 and 2 threads, for every kernel level the CPU
//! runs (portable, AVX2, AVX-512), beside the naive reference (`particle_filter::reference`:
//! the method written again in f64, one particle at a time, a plain pointer-walk
//! resampler) in the same process.
//!
//! `cargo bench --bench particle_filter`

use std::time::Instant;

use std::sync::Arc;

use hedpf::rng::{NormalTable, Stream};
use hedpf::simd::Level;
use hedpf::track::particle_filter::{self, EdgeView, FilterParams, ParticleFilter};

fn main() {
    let (w, h) = (40usize, 100usize);
    let frames = 200usize;
    // A vertical ridge moving 1 px peak at 5 Hz, 250 fps, as the built-in model draws it.
    let maps: Vec<Vec<f32>> = (0..frames)
        .map(|i| {
            let c = 20.0 + (std::f64::consts::TAU * 5.0 * i as f64 / 250.0).sin();
            (0..w * h)
                .map(|k| {
                    let x = (k % w) as f64 + 0.5;
                    (0.08 + 0.85 * (-(x - c).powi(2) / (2.0 * 1.2f64.powi(2))).exp()) as f32
                })
                .collect()
        })
        .collect();
    let views: Vec<EdgeView<'_>> = maps
        .iter()
        .map(|d| EdgeView {
            data: d,
            width: w,
            height: h,
            roi_x: 0,
            roi_y: 0,
        })
        .collect();

    let levels = Level::available();
    println!(
        "Kernels: {} (every level computes the same bits).",
        levels
            .iter()
            .map(|l| l.name())
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!();
    println!("| M | kernels | 1 thread | 2 threads | 2 threads / reference |");
    println!("|---:|---|---:|---:|---:|");
    for m in [500usize, 5000, 30_000] {
        let params = FilterParams {
            particles: m,
            ..FilterParams::map_reading()
        };
        let updates = (m * frames) as f64;
        // Best of five timed runs after a warm-up: the machine's noise only slows runs.
        let rate = |f: &dyn Fn()| {
            f();
            (0..5)
                .map(|_| {
                    let start = Instant::now();
                    f();
                    updates / start.elapsed().as_secs_f64() / 1e6
                })
                .fold(0.0, f64::max)
        };
        let pool = |n: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .expect("pool")
        };
        let (one, two) = (pool(1), pool(2));
        let reference = one.install(|| {
            rate(&|| {
                std::hint::black_box(particle_filter::reference::track(
                    params,
                    w,
                    h,
                    Stream::new(1, 0),
                    &views,
                ));
            })
        });
        let resampled = particle_filter::reference::track(params, w, h, Stream::new(1, 0), &views)
            .iter()
            .filter(|e| e.ess < params.resample_below as f64 * m as f64)
            .count();
        println!(
            "| {m} | naive reference (resamples on {resampled} of {frames} frames) | {reference:.1} M/s | | 1× |"
        );
        for &level in &levels {
            let filter = || {
                let normals = Arc::new(NormalTable::new());
                let mut f = ParticleFilter::new(params, w, h, Stream::new(1, 0), normals)
                    .with_kernels(level);
                for v in &views {
                    std::hint::black_box(f.step(v));
                }
            };
            let r1 = one.install(|| rate(&filter));
            let r2 = two.install(|| rate(&filter));
            println!(
                "| {m} | {} | {r1:.1} M/s | {r2:.1} M/s | {:.2}× |",
                level.name(),
                r2 / reference
            );
        }
    }
}
