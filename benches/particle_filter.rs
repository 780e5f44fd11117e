//! Particle updates per second (predict + weigh + estimate, resampling included) on one
//! ROI, at M = 500, 5000 and 30 000, on 1 and 2 threads, beside the scalar reference
//! (one particle at a time, the same arithmetic) in the same process.
//!
//! `cargo bench --bench particle_filter`

use std::time::Instant;

use hedpf::rng::Stream;
use hedpf::vision::track::particle_filter::{self, EdgeView, FilterParams};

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

    println!(
        "| M | scalar reference, 1 thread | filter, 1 thread | filter, 2 threads | 2 threads / reference |"
    );
    println!("|---:|---:|---:|---:|---:|");
    for m in [500usize, 5000, 30_000] {
        let params = FilterParams {
            particles: m,
            ..FilterParams::default()
        };
        let updates = (m * frames) as f64;
        let rate = |f: &dyn Fn()| {
            f(); // warm-up
            let reps = 3;
            let start = Instant::now();
            for _ in 0..reps {
                f();
            }
            updates * reps as f64 / start.elapsed().as_secs_f64() / 1e6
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
        let r1 = one.install(|| {
            rate(&|| {
                std::hint::black_box(particle_filter::track(
                    params,
                    w,
                    h,
                    Stream::new(1, 0),
                    views.iter().copied(),
                ));
            })
        });
        let r2 = two.install(|| {
            rate(&|| {
                std::hint::black_box(particle_filter::track(
                    params,
                    w,
                    h,
                    Stream::new(1, 0),
                    views.iter().copied(),
                ));
            })
        });
        println!(
            "| {m} | {reference:.1} M/s | {r1:.1} M/s | {r2:.1} M/s | {:.2}× |",
            r2 / reference
        );
    }
}
