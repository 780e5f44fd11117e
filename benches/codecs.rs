//! What video compression does to sub-pixel motion: our square (sharp edges, 0.7 px at
//! 7 Hz, noise σ 3) and the user's cantilever (16 ROIs of 15 × 16 px, psf 0, noise σ 2.5,
//! weakest mode 0.015 px at the tip) written as PNG frames, encoded by FFmpeg (FFV1,
//! H.264 at CRF 10 and 23, MJPEG), decoded by the service's own video ingest and tracked,
//! every result against the generator's truth. Prints the README's table.
//!
//! `cargo bench --bench codecs` (`HEDPF_BENCH_METHODS=hed-pf,pme,template`, default
//! hed-pf and template; `HEDPF_BENCH_CODECS=H.264,MJPEG` for some codecs, by substring;
//! `HEDPF_BENCH_FRAMES` for the cantilever, default 1200).

#[path = "../tests/common/scenes.rs"]
mod scenes;

use std::path::Path;

use hedpf::edges::EdgeModel;
use hedpf::ingest::Limits;
use hedpf::ingest::video;
use hedpf::ingest::{FolderSource, FrameSource};
use hedpf::ingest::{FrameFiles, NewFrame};
use hedpf::job::{Job, JobLimits, JobSpec};
use hedpf::modal::trac::trac;
use hedpf::models::builtin_manifest_path;
use hedpf::pipeline;
use hedpf::synth::{self, Scene, Square};

const CODECS: &[(&str, &str, &[&str])] = &[
    ("PNG frames", "", &[]),
    (
        "FFV1 (lossless)",
        "mkv",
        &["-c:v", "ffv1", "-pix_fmt", "gray"],
    ),
    (
        "H.264 CRF 10",
        "mp4",
        &[
            "-c:v", "libx264", "-preset", "medium", "-crf", "10", "-pix_fmt", "gray",
        ],
    ),
    (
        "H.264 CRF 23 (default)",
        "mp4",
        &[
            "-c:v", "libx264", "-preset", "medium", "-crf", "23", "-pix_fmt", "gray",
        ],
    ),
    ("MJPEG q 3 (MOV)", "mov", &["-c:v", "mjpeg", "-q:v", "3"]),
];

/// The frames of `dir` as the service would store them after a video upload of them.
struct Decoded {
    source: FolderSource,
    bytes: u64,
    _frames: Vec<NewFrame>,
    _scratch: tempfile::TempDir,
}

fn decode(dir: &Path, fps: f64, ext: &str, codec: &[&str]) -> Decoded {
    let scratch = tempfile::tempdir().unwrap();
    let file = scratch.path().join(format!("video.{ext}"));
    synth::encode_video(dir, fps, codec, &file).unwrap();
    let bytes = std::fs::metadata(&file).unwrap().len();
    let files = FrameFiles::open(scratch.path()).unwrap();
    let (frames, _) = video::read_frames(&file, Some(fps), &files, &Limits::default()).unwrap();
    let source = FolderSource::from_files(
        frames.iter().map(|f| f.temp.path().to_owned()).collect(),
        Limits::default(),
    );
    Decoded {
        source,
        bytes,
        _frames: frames,
        _scratch: scratch,
    }
}

fn png_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "png"))
        .map(|e| e.metadata().unwrap().len())
        .sum()
}

fn rmse(a: &[f64], b: &[f64]) -> f64 {
    (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64).sqrt()
}

fn square_job(scene: &Square, method: &str) -> Job {
    let truth = scene.truth();
    let spec: JobSpec = serde_json::from_value(serde_json::json!({
        "rois": truth.rois.iter().map(|r| serde_json::json!({
            "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height
        })).collect::<Vec<_>>(),
        "method": method,
        "particles": 5000,
    }))
    .unwrap();
    let recording = truth.recording();
    Job::parse(&spec, recording, |m| m == "builtin", &JobLimits::default()).unwrap()
}

fn main() {
    let model = hedpf::models::load(&builtin_manifest_path(), 2).expect("the built-in model loads");
    let methods: Vec<String> = std::env::var("HEDPF_BENCH_METHODS")
        .unwrap_or_else(|_| "hed-pf,template".into())
        .split(',')
        .map(|m| m.trim().to_owned())
        .collect();
    let frames: usize = std::env::var("HEDPF_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1200);

    let square = Square {
        amplitude_px: 0.7,
        frequency_hz: 7.0,
        noise_sigma: 3.0,
        psf_px: 0.0,
        frames: 250,
        ..Square::default()
    };
    let square_dir = tempfile::tempdir().unwrap();
    let square_truth = synth::write_video(&square, square_dir.path()).unwrap();
    let beam = scenes::user_beam(frames);
    let beam_dir = tempfile::tempdir().unwrap();
    synth::write_video(&beam, beam_dir.path()).unwrap();

    let (rendered_square, rendered_beam) = (
        hedpf::synth::SceneSource(&square),
        hedpf::synth::SceneSource(&beam),
    );
    println!(
        "| codec | size vs PNG | method | square: TRAC right / bottom | square: RMSE right / bottom, px | cantilever: modes (worst error) | ODS MAC, worst mode | median TRAC |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let wanted = |name: &str| {
        std::env::var("HEDPF_BENCH_CODECS")
            .map_or(true, |v| v.split(',').any(|w| name.contains(w.trim())))
    };
    for (name, ext, codec) in CODECS.iter().filter(|(name, ..)| wanted(name)) {
        let clock = std::time::Instant::now();
        let decoded = (!codec.is_empty()).then(|| {
            (
                decode(square_dir.path(), square.fps, ext, codec),
                decode(beam_dir.path(), beam.fps, ext, codec),
            )
        });
        let (sq, bm, ratio): (&dyn FrameSource, &dyn FrameSource, f64) = match &decoded {
            Some((a, b)) => (
                &a.source,
                &b.source,
                (a.bytes + b.bytes) as f64
                    / (png_bytes(square_dir.path()) + png_bytes(beam_dir.path())) as f64,
            ),
            None => (&rendered_square, &rendered_beam, 1.0),
        };
        eprintln!(
            "{name}: encoded and decoded in {:.1} s",
            clock.elapsed().as_secs_f64()
        );
        for method in &methods {
            let job = square_job(&square, method);
            let d = pipeline::run(&job, sq, &model as &dyn EdgeModel, &pipeline::Quiet)
                .expect("the square job runs")
                .displacements;
            let right = (&d.series[0].dx, &square_truth.rois[0].dx);
            let bottom = (&d.series[1].dy, &square_truth.rois[1].dy);
            let s = scenes::score_on(&beam, bm, method, 5000, &model);
            let worst = s
                .errors
                .iter()
                .flatten()
                .fold(0.0f64, |m, e| m.max(e.abs()));
            println!(
                "| {name} | {ratio:.3} | {method} | {:.5} / {:.5} | {:.4} / {:.4} | {} of 4 ({:.4} %){} | {:.4} | {:.4} |",
                trac(right.0, right.1),
                trac(bottom.0, bottom.1),
                rmse(right.0, right.1),
                rmse(bottom.0, bottom.1),
                s.found(),
                100.0 * worst,
                if s.spurious.is_empty() {
                    String::new()
                } else {
                    format!(", spurious {:.1?} Hz", s.spurious)
                },
                s.min_mac(),
                s.median_trac,
            );
            eprintln!("  {method}: {:.1} s", clock.elapsed().as_secs_f64());
        }
    }
}
