//! Edge models, in one process:
//! - cost: ms per ROI crop (one, and the beam's 16 in one batch) and per 1024×192 frame
//!   for `builtin`, the distilled `hed-student`, the truncated `hed-bsds-3` and the learned
//!   `hed-bsds`;
//! - context: how `hed-bsds`'s map inside an ROI differs from the full frame's map as the
//!   crop's padding grows (the cantilever's 16 ROIs of 15×16 px on the top edge, a clean
//!   frame and one with occluders);
//! - point-frames/s of edges + particle filter together for 16 ROIs of 16×15 px along the
//!   synthetic cantilever at M = 1000 (frames rendered ahead, as pyidi's are in memory),
//!   with each model.
//!
//! `cargo bench --bench edges` (`HEDPF_THREADS` sets ONNX Runtime's threads, default 2;
//! `HEDPF_BENCH_FRAMES` the tracking run's frames, default 300). `hed-bsds` is fetched
//! and converted on first use.

#[path = "../tests/common/scenes.rs"]
mod scenes;

use std::time::Instant;

use hedpf::edges::{CropBatch, EdgeModel};
use hedpf::ingest::{FrameError, FrameSource, GrayImage};
use hedpf::job::{Job, JobLimits, JobSpec};
use hedpf::modal::trac::trac;
use hedpf::models::Registry;
use hedpf::pipeline;
use hedpf::rng::Stream;
use hedpf::synth::{Cantilever, Scene};

/// Seconds per run of `batch` crops of `h`×`w`, best of `reps` after a warm-up.
fn time_model(model: &dyn EdgeModel, count: usize, h: usize, w: usize, reps: usize) -> f64 {
    let s = Stream::new(1, 2);
    let pixels: Vec<f32> = (0..count * h * w)
        .map(|i| (s.uniform(i as u64) * 255.0) as f32)
        .collect();
    let batch = CropBatch {
        count,
        height: h,
        width: w,
        pixels,
    };
    model.edges(&batch).expect("the model runs");
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            model.edges(&batch).expect("the model runs");
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Frames rendered once, ahead of the run.
struct InMemory(Vec<GrayImage>);

impl FrameSource for InMemory {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn frame(&self, index: usize) -> Result<GrayImage, FrameError> {
        Ok(self.0[index].clone())
    }
}

/// The ROIs a user draws on the cantilever: 15 wide, 16 tall, centred on the top edge.
fn user_rois(beam: &Cantilever) -> Vec<(usize, usize, usize, usize)> {
    beam.truth()
        .rois
        .iter()
        .map(|r| {
            let (cx, cy) = (r.x + r.width / 2, r.y + r.height / 2);
            (cx as usize - 7, cy as usize - 8, 15, 16)
        })
        .collect()
}

/// One crop of `frame` from (x0, y0), `w` × `h`, edge pixels repeated past the frame.
fn crop(frame: &GrayImage, x0: i64, y0: i64, w: usize, h: usize) -> CropBatch {
    let mut pixels = Vec::with_capacity(w * h);
    for v in 0..h {
        let y = (y0 + v as i64).clamp(0, frame.height as i64 - 1) as usize;
        for u in 0..w {
            let x = (x0 + u as i64).clamp(0, frame.width as i64 - 1) as usize;
            pixels.push(frame.pixels[y * frame.width + x]);
        }
    }
    CropBatch {
        count: 1,
        height: h,
        width: w,
        pixels,
    }
}

/// Inside the ROIs, crop maps against the full frame's: the largest and the mean absolute
/// difference, and the largest shift of a column's map centroid (px). Each crop has at
/// least `pad` px of context; `grid` > 1 puts its corners on the frame's multiples of
/// `grid` (HED pools 4 times: its map shifts with the crop's phase on a 16-px grid).
fn context_error(
    full: &CropBatch,
    model: &dyn EdgeModel,
    frame: &GrayImage,
    rois: &[(usize, usize, usize, usize)],
    pad: usize,
    grid: i64,
) -> (f32, f32, f64) {
    let (mut worst, mut sum, mut n, mut shift) = (0f32, 0f32, 0usize, 0f64);
    for &(x0, y0, w, h) in rois {
        let down = |v: i64| v.div_euclid(grid) * grid;
        let up = |v: i64| -(-v).div_euclid(grid) * grid;
        let (cx, cy) = (down(x0 as i64 - pad as i64), down(y0 as i64 - pad as i64));
        let (cw, ch) = (
            (up((x0 + w + pad) as i64) - cx) as usize,
            (up((y0 + h + pad) as i64) - cy) as usize,
        );
        let maps = model
            .edges(&crop(frame, cx, cy, cw, ch))
            .expect("the model runs");
        let map = maps.crop(0);
        let (ox, oy) = ((x0 as i64 - cx) as usize, (y0 as i64 - cy) as usize);
        for u in 0..w {
            let (mut m_full, mut m_crop, mut s_full, mut s_crop) = (0.0, 0.0, 0.0, 0.0);
            for v in 0..h {
                let a = full.pixels[(y0 + v) * full.width + x0 + u];
                let b = map[(v + oy) * maps.width + u + ox];
                worst = worst.max((a - b).abs());
                sum += (a - b).abs();
                n += 1;
                m_full += a as f64;
                m_crop += b as f64;
                s_full += a as f64 * v as f64;
                s_crop += b as f64 * v as f64;
            }
            if m_full > 0.0 && m_crop > 0.0 {
                shift = shift.max((s_full / m_full - s_crop / m_crop).abs());
            }
        }
    }
    (worst, sum / n as f32, shift)
}

fn main() -> anyhow::Result<()> {
    let threads: usize = std::env::var("HEDPF_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let registry = Registry::new(&[], threads)?;
    let names = ["builtin", "hed-student", "hed-bsds-3", "hed-bsds"];
    let loaded = names
        .iter()
        .map(|n| registry.get(n))
        .collect::<Result<Vec<_>, _>>()?;
    let models: Vec<(&str, &dyn EdgeModel)> = names
        .iter()
        .copied()
        .zip(loaded.iter().map(|m| m.as_ref()))
        .collect();
    let hed = &loaded[3];

    println!("ONNX Runtime threads: {threads}\n");
    println!("| model | run | input | ms per run | ms per crop |");
    println!("|---|---|---:|---:|---:|");
    for &(name, model) in &models {
        let pad = model.crop_padding() as usize;
        let (w, h) = (15 + 2 * pad, 16 + 2 * pad);
        for (what, count, w, h, reps) in [
            ("one ROI crop", 1, w, h, 10),
            ("16 ROI crops, one batch", 16, w, h, 3),
            ("a full frame", 1, 1024, 192, 2),
        ] {
            let secs = time_model(model, count, h, w, reps);
            println!(
                "| {name} | {what} | {count} × {w}×{h} | {:.1} | {:.2} |",
                1e3 * secs,
                1e3 * secs / count as f64
            );
        }
    }

    // Context: the map inside each ROI from crops with more and more padding, against
    // the map of the whole frame.
    println!(
        "\n| hed-bsds: padding px | scene | max abs diff in ROI | mean abs diff | ridge centroid shift px | same, crop on the 16-px grid: max | mean | shift px |"
    );
    println!("|---:|---|---:|---:|---:|---:|---:|---:|");
    for (scene, beam) in scenes::scenes(2).into_iter().filter(|(n, _)| {
        ["clean", "occluders", "distractor"]
            .iter()
            .any(|w| n.contains(w))
    }) {
        let frame = hedpf::synth::SceneSource(&beam).frame(0)?;
        let full = hed.edges(&CropBatch {
            count: 1,
            height: frame.height,
            width: frame.width,
            pixels: frame.pixels.clone(),
        })?;
        let rois = user_rois(&beam);
        for pad in [0, 4, 8, 16, 24, 32, 48, 64, 96] {
            let mut row = format!("| {pad} | {scene} |");
            for grid in [1, 16] {
                let (worst, mean, shift) =
                    context_error(&full, hed.as_ref(), &frame, &rois, pad, grid);
                row += &format!(" {worst:.4} | {mean:.5} | {shift:.4} |");
            }
            println!("{row}");
        }
    }

    // Tracking: 16 ROIs of 16×15 px centred on the beam's top edge, each model on the
    // same frames.
    let frames_n: usize = std::env::var("HEDPF_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let beam = Cantilever {
        frames: frames_n,
        ..Cantilever::default()
    };
    let truth = beam.truth();
    let rois: Vec<serde_json::Value> = truth
        .rois
        .iter()
        .map(|r| {
            serde_json::json!({ "name": r.name, "x": r.x + r.width / 2 - 8,
                "y": r.y + r.height / 2 - 7, "width": 16, "height": 15 })
        })
        .collect();
    let frames = InMemory(
        (0..beam.frames)
            .map(|i| hedpf::synth::SceneSource(&beam).frame(i))
            .collect::<Result<_, _>>()?,
    );
    println!(
        "\n| tracking, 16 ROIs of 16×15 px, M = 1000, {} frames | edges µs per point-frame | filter µs per point-frame | edges + filter s | × builtin | median dy TRAC |",
        beam.frames
    );
    println!("|---|---:|---:|---:|---:|---:|");
    let mut base = None;
    for &(name, model) in &models {
        let spec: JobSpec = serde_json::from_value(
            serde_json::json!({ "rois": rois, "particles": 1000, "edge_model": name }),
        )?;
        let job = Job::parse(&spec, truth.recording(), |_| true, &JobLimits::default())?;
        let (out, times) = pipeline::run_timed(&job, &frames, model, &pipeline::Quiet)?;
        let point_frames = (job.rois.len() * beam.frames) as f64;
        let (edges, track) = (times.edges.as_secs_f64(), times.track.as_secs_f64());
        let mut tracs: Vec<f64> = out
            .displacements
            .series
            .iter()
            .zip(&truth.rois)
            .map(|(s, t)| trac(&s.dy, &t.dy))
            .collect();
        tracs.sort_by(f64::total_cmp);
        let total = edges + track;
        let base_total = *base.get_or_insert(total);
        println!(
            "| {name} | {:.1} | {:.1} | {total:.2} | {:.2} | {:.4} |",
            1e6 * edges / point_frames,
            1e6 * track / point_frames,
            total / base_total,
            (tracs[7] + tracs[8]) / 2.0
        );
    }
    Ok(())
}
