//! The no-server commands, run as a user would: `hedpf synth` writes a video, its truth
//! and a job; `hedpf run` tracks it and prints the displacements document on stdout.

use std::process::Command;

use hedpf::modal::trac::trac;
use hedpf::pipeline::Displacements;
use hedpf::synth::Truth;

#[test]
fn synth_then_run_reproduces_the_true_motion() {
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("square");
    let synth = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .args([
            "synth", "--kind", "square", "--frames", "80", "--fps", "250", "--noise", "2", "--out",
        ])
        .arg(&video)
        .output()
        .unwrap();
    assert!(
        synth.status.success(),
        "{}",
        String::from_utf8_lossy(&synth.stderr)
    );
    let truth: Truth =
        serde_json::from_slice(&std::fs::read(video.join("truth.json")).unwrap()).unwrap();
    assert_eq!(
        std::fs::read_dir(&video)
            .unwrap()
            .filter(|e| e
                .as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "png"))
            .count(),
        80
    );

    let run = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .arg("run")
        .arg(video.join("job.json"))
        .arg("--frames")
        .arg(&video)
        .args(["--fps", "250"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(
        stderr.contains("track: 80/80 frames"),
        "progress goes to stderr: {stderr}"
    );
    let out: Displacements =
        serde_json::from_slice(&run.stdout).expect("stdout is the displacements document");
    assert_eq!(
        (out.fps, out.units.as_str(), out.series.len()),
        (250.0, "px", 2)
    );
    let right = &out.series[0];
    assert_eq!(right.roi, "right_edge");
    assert_eq!(right.dx.len(), 80);
    let t = trac(&right.dx, &truth.rois[0].dx);
    assert!(t > 0.999, "TRAC {t}");
}

#[test]
fn run_names_the_bad_field_of_a_job() {
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("square");
    let synth = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .args(["synth", "--kind", "square", "--frames", "3", "--out"])
        .arg(&video)
        .output()
        .unwrap();
    assert!(synth.status.success());
    let job = dir.path().join("job.json");
    std::fs::write(
        &job,
        r#"{"rois": [{"name": "a", "x": 390, "y": 0, "width": 40, "height": 40}]}"#,
    )
    .unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .arg("run")
        .arg(&job)
        .arg("--frames")
        .arg(&video)
        .args(["--fps", "250"])
        .output()
        .unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("rois[0].x"), "{stderr}");
}
