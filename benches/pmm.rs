//! Phase-based magnification's cost: ms per 400 × 400 frame (the paper's Fig. 5 size)
//! for the pyramid settings a job can choose, and peak RSS for 250, 1000 and 2000 frames
//! (each in a child process of its own, so one run's peak does not hide another's).
//! Frames are one period of the square at 1 px, 5 Hz, 250 fps, rendered once and cycled;
//! the band is 4–6 Hz, α = 10.
//!
//! `cargo bench --bench pmm`

#[allow(dead_code)]
mod common;

use std::time::Instant;

use hedpf::magnify::pyramid::Spacing;
use hedpf::magnify::{Magnifier, Options};
use hedpf::synth::{Scene, Square};

const SIDE: usize = 400;

fn frames() -> Vec<Vec<f32>> {
    let square = Square::default();
    (0..50)
        .map(|i| square.render(i).pixels.iter().map(|&p| p as f32).collect())
        .collect()
}

/// Magnifies `n` frames; ms per frame (after a 10-frame warm-up) and the coefficients held.
fn run(options: &Options, n: usize) -> (f64, usize) {
    let frames = frames();
    let mut m = Magnifier::new(SIDE, SIDE, 250.0, (4.0, 6.0, 10.0), options);
    let mut out = Vec::new();
    for f in frames.iter().take(10) {
        m.push(f, &mut out);
    }
    let clock = Instant::now();
    for i in 0..n {
        m.push(&frames[i % frames.len()], &mut out);
    }
    let ms = clock.elapsed().as_secs_f64() * 1e3 / n as f64;
    (ms, m.pyramid().coefficient_count())
}

fn main() {
    if let Ok(n) = std::env::var("HEDPF_PMM_FRAMES") {
        let n: usize = n.parse().expect("a frame count");
        let (ms, _) = run(&Options::default(), n);
        println!("{ms} {}", common::peak_rss_kib(std::process::id()));
        return;
    }
    println!(
        "PMM at {SIDE}×{SIDE}, band 4–6 Hz, α = 10, order-4 band-pass, {} threads",
        rayon::current_num_threads()
    );
    println!();
    println!("| pyramid | orientations | levels | coefficients | ms/frame |");
    println!("|---|---|---|---|---|");
    for (pyramid, orientations) in [
        (Spacing::Octave, 4),
        (Spacing::Octave, 8),
        (Spacing::HalfOctave, 4),
    ] {
        let options = Options {
            pyramid,
            orientations,
            ..Options::default()
        };
        let (ms, coefficients) = run(&options, 100);
        let levels = hedpf::magnify::pyramid::Pyramid::levels_for(SIDE, SIDE, pyramid);
        println!("| {pyramid:?} | {orientations} | {levels} | {coefficients} | {ms:.1} |");
    }
    println!();
    println!("| frames | ms/frame | peak RSS (MiB) |");
    println!("|---|---|---|");
    let exe = std::env::current_exe().expect("the bench binary");
    for n in [250, 1000, 2000] {
        let out = std::process::Command::new(&exe)
            .env("HEDPF_PMM_FRAMES", n.to_string())
            .output()
            .expect("the child runs");
        let text = String::from_utf8_lossy(&out.stdout);
        let mut parts = text.split_whitespace();
        let ms: f64 = parts
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN);
        let rss: f64 = parts
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN);
        println!("| {n} | {ms:.1} | {:.0} |", rss / 1024.0);
    }
}
