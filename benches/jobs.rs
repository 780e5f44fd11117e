//! End-to-end job benchmark: the two cases, each run twice in this process's
//! children — `hedpf run` on a folder of frames (wall, per-stage times, peak RSS) and the
//! same job through `hedpf serve` (upload, then POST → succeeded, server peak RSS) —
//! and `hedpf run` once more with the filter on the edge map (`"reading": "map"`), the
//! tracker as it was before the sub-pixel reading, for its cost and accuracy beside it.
//!
//! `cargo bench --bench jobs` (`HEDPF_BENCH_CASES=square`, `=cantilever` or
//! `=cantilever-16x15` for one, by name;
//! `HEDPF_BENCH_EDGE_MODELS=hed-student,hed-bsds` for the learned models run on the
//! cantilever beside builtin, default `hed-student`).

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use hedpf::synth::{Cantilever, Scene, Square};
use serde_json::{Value, json};

struct Case {
    name: &'static str,
    scene: Box<dyn Scene>,
    rois: usize,
    /// ROIs of this size centred on the truth's, instead of the truth's own.
    roi_size: Option<(u32, u32)>,
}

/// Median over ROIs of the TRAC along the direction each ROI's edge measures.
fn median_trac(out: &hedpf::track::Displacements, truth: &hedpf::synth::Truth) -> f64 {
    let mut tracs: Vec<f64> = out
        .series
        .iter()
        .zip(&truth.rois)
        .map(|(s, t)| {
            if t.direction == "x" {
                hedpf::modal::trac::trac(&s.dx, &t.dx)
            } else {
                hedpf::modal::trac::trac(&s.dy, &t.dy)
            }
        })
        .collect();
    tracs.sort_by(f64::total_cmp);
    let m = tracs.len();
    (tracs[(m - 1) / 2] + tracs[m / 2]) / 2.0
}

/// Wall time and peak RSS (KiB) of a child run to completion; stdout and stderr as text.
fn measured(cmd: &mut Command) -> anyhow::Result<(Duration, u64, String, String)> {
    let dir = tempfile::tempdir()?;
    let (out, err) = (dir.path().join("out"), dir.path().join("err"));
    let start = Instant::now();
    let child = cmd
        .stdout(std::fs::File::create(&out)?)
        .stderr(std::fs::File::create(&err)?)
        .spawn()?;
    let mut status = 0;
    // SAFETY: an all-zero rusage is valid; wait4 fills it for our own child.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: waiting on our own child's pid (not reaped elsewhere: `child` is forgotten).
    let pid = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut usage) };
    std::mem::forget(child);
    let wall = start.elapsed();
    anyhow::ensure!(pid > 0, "wait4 failed");
    let stderr = std::fs::read_to_string(&err)?;
    anyhow::ensure!(status == 0, "child failed: {stderr}");
    Ok((
        wall,
        usage.ru_maxrss as u64,
        std::fs::read_to_string(&out)?,
        stderr,
    ))
}

/// "stage times: decode 1.10 s, magnify 0.00 s, edges 8.50 s, track 4.60 s" → the
/// decode, edges and track seconds, each found by its name (NaN where it is missing).
fn stage_times(stderr: &str) -> (f64, f64, f64) {
    let line = stderr
        .lines()
        .find_map(|l| l.strip_prefix("stage times:"))
        .unwrap_or_default();
    let stage = |name: &str| {
        line.split(',')
            .find_map(|part| {
                let mut words = part.split_whitespace();
                (words.next() == Some(name)).then(|| words.next()?.parse().ok())?
            })
            .unwrap_or(f64::NAN)
    };
    (stage("decode"), stage("edges"), stage("track"))
}

fn tar_of_dir(dir: &Path, frames: usize) -> anyhow::Result<Vec<u8>> {
    let mut tar = tar::Builder::new(Vec::new());
    for i in 0..frames {
        let name = hedpf::synth::frame_name(i);
        tar.append_path_with_name(dir.join(&name), &name)?;
    }
    Ok(tar.into_inner()?)
}

async fn through_service(
    base: &str,
    video: &Path,
    fps: f64,
    frames: usize,
    job: &Value,
) -> anyhow::Result<(Duration, Duration)> {
    let client = reqwest::Client::new();
    for _ in 0..300 {
        if client.get(format!("{base}/healthz")).send().await.is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let rec: Value = client
        .post(format!("{base}/v1/recordings"))
        .json(&json!({ "name": "job bench", "fps": fps }))
        .send()
        .await?
        .json()
        .await?;
    let id = rec["id"].as_str().unwrap_or_default().to_owned();
    let tar = tar_of_dir(video, frames)?;
    let start = Instant::now();
    let up = client
        .post(format!("{base}/v1/recordings/{id}/frames"))
        .header("content-type", "application/x-tar")
        .body(tar)
        .send()
        .await?;
    anyhow::ensure!(up.status().as_u16() == 201, "upload: {}", up.text().await?);
    client
        .post(format!("{base}/v1/recordings/{id}/seal"))
        .send()
        .await?;
    let upload = start.elapsed();
    let mut spec = job.clone();
    spec["recording_id"] = json!(id);
    let start = Instant::now();
    let posted = client
        .post(format!("{base}/v1/jobs"))
        .json(&spec)
        .send()
        .await?;
    anyhow::ensure!(
        posted.status().as_u16() == 202,
        "post: {}",
        posted.text().await?
    );
    let job: Value = posted.json().await?;
    let job_id = job["id"].as_str().unwrap_or_default().to_owned();
    loop {
        let job: Value = client
            .get(format!("{base}/v1/jobs/{job_id}"))
            .send()
            .await?
            .json()
            .await?;
        match job["state"].as_str() {
            Some("succeeded") => break,
            Some("failed" | "cancelled") => anyhow::bail!("job ended {job}"),
            _ => tokio::time::sleep(Duration::from_millis(20)).await,
        }
    }
    Ok((upload, start.elapsed()))
}

fn main() -> anyhow::Result<()> {
    let only = std::env::var("HEDPF_BENCH_CASES").unwrap_or_default();
    let cases = [
        Case {
            name: "square",
            scene: Box::new(Square {
                noise_sigma: 2.0,
                frames: 250,
                ..Square::default()
            }),
            rois: 2,
            roi_size: None,
        },
        Case {
            name: "cantilever",
            scene: Box::new(Cantilever {
                frames: 1500,
                ..Cantilever::default()
            }),
            rois: 16,
            roi_size: None,
        },
        // The ROI size of pyidi's comparison: 16 points along the beam.
        Case {
            name: "cantilever-16x15",
            scene: Box::new(Cantilever {
                frames: 1500,
                ..Cantilever::default()
            }),
            rois: 16,
            roi_size: Some((16, 15)),
        },
    ];
    println!(
        "| case | frames | ROIs | M | `hedpf run` wall | decode | edges | track | edges+track | run peak RSS | median TRAC | track, map reading | median TRAC, map reading | upload | service POST→succeeded | server peak RSS |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    // The learned edge models on the same frames, `hedpf run` wall time against builtin's.
    let learned: Vec<String> = std::env::var("HEDPF_BENCH_EDGE_MODELS")
        .unwrap_or_else(|_| "hed-student".into())
        .split(',')
        .map(|m| m.trim().to_owned())
        .filter(|m| !m.is_empty())
        .collect();
    let mut by_model = Vec::new();
    for case in cases
        .iter()
        .filter(|c| only.is_empty() || only.split(',').any(|w| w.trim() == c.name))
    {
        let work = tempfile::tempdir()?;
        let video = work.path().join("video");
        let truth = hedpf::synth::write_video(case.scene.as_ref(), &video)?;
        assert_eq!(truth.rois.len(), case.rois, "{}: ROI count", case.name);
        let rois: Vec<Value> = truth
            .rois
            .iter()
            .map(|r| match case.roi_size {
                None => json!({ "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height }),
                Some((w, h)) => json!({ "name": r.name, "x": r.x + r.width / 2 - w / 2,
                    "y": r.y + r.height / 2 - h / 2, "width": w, "height": h }),
            })
            .collect();
        let job = json!({
            "rois": rois,
            "particles": 5000,
            "seed": 0,
        });
        std::fs::write(video.join("job.json"), job.to_string())?;
        let mut on_map = job.clone();
        on_map["filter"] = json!({ "reading": "map" });
        std::fs::write(video.join("job-map.json"), on_map.to_string())?;
        let fps = truth.fps.to_string();
        let run = |spec: &str| {
            measured(
                Command::new(env!("CARGO_BIN_EXE_hedpf"))
                    .arg("run")
                    .arg(video.join(spec))
                    .arg("--frames")
                    .arg(&video)
                    .args(["--fps", &fps]),
            )
        };

        let (wall, rss, stdout, stderr) = run("job.json")?;
        let (decode, edges, track) = stage_times(&stderr);
        let accuracy = median_trac(&serde_json::from_str(&stdout)?, &truth);
        let (_, _, stdout, stderr) = run("job-map.json")?;
        let (_, _, track_map) = stage_times(&stderr);
        let accuracy_map = median_trac(&serde_json::from_str(&stdout)?, &truth);
        if case.name.starts_with("cantilever") {
            for model in &learned {
                let mut spec = job.clone();
                spec["edge_model"] = json!(model);
                let file = format!("job-{model}.json");
                std::fs::write(video.join(&file), spec.to_string())?;
                let (model_wall, _, stdout, stderr) = run(&file)?;
                let (_, model_edges, model_track) = stage_times(&stderr);
                by_model.push(format!(
                    "| {} | {model} | {:.2} s | {:.2} | {model_edges:.2} s | {model_track:.2} s | {:.4} | {accuracy:.4} |",
                    case.name,
                    model_wall.as_secs_f64(),
                    model_wall.as_secs_f64() / wall.as_secs_f64(),
                    median_trac(&serde_json::from_str(&stdout)?, &truth),
                ));
            }
        }

        let (mut server, base) = common::spawn_server(&work.path().join("data"))?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let result = runtime.block_on(through_service(
            &base,
            &video,
            truth.fps,
            truth.frame_count,
            &job,
        ));
        let server_rss = common::peak_rss_kib(server.id());
        let _ = server.kill();
        let _ = server.wait();
        let (upload, service) = result?;
        println!(
            "| {} | {} | {} | {} | {:.2} s | {decode:.2} s | {edges:.2} s | {track:.2} s | {:.2} s | {:.0} MB | {accuracy:.4} | {track_map:.2} s | {accuracy_map:.4} | {:.2} s | {:.2} s | {:.0} MB |",
            case.name,
            truth.frame_count,
            case.rois,
            job["particles"],
            wall.as_secs_f64(),
            edges + track,
            rss as f64 / 1024.0,
            upload.as_secs_f64(),
            service.as_secs_f64(),
            server_rss as f64 / 1024.0,
        );
    }
    if !by_model.is_empty() {
        println!(
            "\n| case | edge model | `hedpf run` wall | × builtin's wall | edges | track | median TRAC | builtin's median TRAC |"
        );
        println!("|---|---|---:|---:|---:|---:|---:|---:|");
        for row in by_model {
            println!("{row}");
        }
    }
    Ok(())
}
