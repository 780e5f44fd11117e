//! The no-server commands, run as a user would: `hedpf synth` writes a video, its truth
//! and a job; `hedpf run` tracks it and prints the displacements document on stdout.

use std::process::Command;

use hedpf::modal::trac::trac;
use hedpf::synth::Truth;
use hedpf::track::Displacements;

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
        .arg("--results")
        .arg(dir.path().join("results"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(
        stderr.contains("track: 80/80 frames"),
        "progress goes to stderr: {stderr}"
    );
    let results = dir.path().join("results");
    assert_eq!(
        std::fs::read(results.join("displacements.json")).unwrap(),
        run.stdout.strip_suffix(b"\n").unwrap(),
        "the stored document is the one printed"
    );
    for table in ["spectra.csv", "frequencies.csv", "shapes.csv"] {
        let text = std::fs::read_to_string(results.join(table)).unwrap();
        assert!(text.lines().count() > 1, "{table}: {text}");
    }
    // No reference in this job: MAC and TRAC tables are their header.
    for table in ["mac.csv", "trac.csv"] {
        let text = std::fs::read_to_string(results.join(table)).unwrap();
        assert_eq!(text.lines().count(), 1, "{table}: {text}");
    }
    let bundle = std::fs::read(results.join("bundle.zip")).unwrap();
    assert!(bundle.starts_with(b"PK\x03\x04"), "a zip");
    let uff = std::fs::read_to_string(results.join("results.uff")).unwrap();
    assert!(uff.starts_with("    -1\n  2411\n"), "{}", &uff[..40]);
    assert_eq!(
        uff.lines().filter(|l| *l == "    58").count(),
        2 * 2 + 4,
        "dx and dy of 2 ROIs, 4 spectra"
    );
    let series = std::fs::read_to_string(results.join("series.csv")).unwrap();
    let rows: Vec<Vec<&str>> = series.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows[0][..2], ["time_s", "right_edge.dx_px"]);
    assert_eq!(rows.len(), 81);
    let out: Displacements =
        serde_json::from_slice(&run.stdout).expect("stdout is the displacements document");
    assert_eq!(
        (out.fps, out.units.as_str(), out.series.len()),
        (250.0, "px", 2)
    );
    let right = &out.series[0];
    assert_eq!(right.roi, "right_edge");
    assert_eq!(right.dx.len(), 80);
    let csv_dx: Vec<f64> = rows[1..].iter().map(|r| r[1].parse().unwrap()).collect();
    assert_eq!(csv_dx, right.dx, "the table holds the document's values");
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

fn hedpf<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn run_takes_a_video_file_and_reads_what_the_folder_reads() {
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("square");
    let synth = hedpf(&[
        "synth".as_ref(),
        "--kind".as_ref(),
        "square".as_ref(),
        "--frames".as_ref(),
        "40".as_ref(),
        "--fps".as_ref(),
        "250".as_ref(),
        "--out".as_ref(),
        video.as_os_str(),
    ]);
    assert!(synth.status.success());
    let mkv = dir.path().join("square.mkv");
    hedpf::synth::encode_video(&video, 250.0, &["-c:v", "ffv1", "-pix_fmt", "gray"], &mkv).unwrap();
    let job = video.join("job.json");
    let from_folder = hedpf(&[
        "run".as_ref(),
        job.as_os_str(),
        "--frames".as_ref(),
        video.as_os_str(),
        "--fps".as_ref(),
        "250".as_ref(),
    ]);
    assert!(from_folder.status.success());
    // No --fps: the container gives it.
    let from_video = hedpf(&[
        "run".as_ref(),
        job.as_os_str(),
        "--frames".as_ref(),
        mkv.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&from_video.stderr);
    assert!(from_video.status.success(), "{stderr}");
    assert!(stderr.contains("decoded 40 frames"), "{stderr}");
    assert_eq!(
        from_video.stdout, from_folder.stdout,
        "a lossless video tracks exactly as its frames"
    );

    // A rate that is not the file's is refused.
    let wrong = hedpf(&[
        "run".as_ref(),
        job.as_os_str(),
        "--frames".as_ref(),
        mkv.as_os_str(),
        "--fps".as_ref(),
        "100".as_ref(),
    ]);
    assert!(!wrong.status.success());
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("250 fps"));
}

#[test]
fn run_takes_a_cine_file_at_its_own_rate() {
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("job.json");
    std::fs::write(
        &job,
        r#"{"rois": [{"name": "bolt", "x": 130, "y": 2, "width": 40, "height": 24}], "method": "pme"}"#,
    )
    .unwrap();
    let cine = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/phantom/data_small_cine.cine");
    let run = hedpf(&[
        "run".as_ref(),
        job.as_os_str(),
        "--frames".as_ref(),
        cine.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("decoded 235 frames"), "{stderr}");
    let out: Displacements = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!((out.fps, out.series.len()), (100.0, 1));
    let s = &out.series[0];
    assert_eq!(s.dx.len(), 235);
    assert!(s.dx.iter().chain(&s.dy).all(|v| v.is_finite()));
}

#[test]
fn serve_looks_for_onnx_runtime_where_its_config_file_says() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-libonnxruntime.so");
    let config = dir.path().join("hedpf.toml");
    std::fs::write(
        &config,
        format!(
            "[tools]\nonnxruntime = {:?}\n",
            missing.display().to_string()
        ),
    )
    .unwrap();
    let mut serve = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .args(["serve", "--bind", "127.0.0.1:0", "--data-dir"])
        .arg(dir.path().join("data"))
        .arg("--config")
        .arg(&config)
        .env_remove("ORT_DYLIB_PATH")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Started with another library, it would serve until stopped.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let status = loop {
        if let Some(status) = serve.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            serve.kill().unwrap();
            panic!("serve started without the configured ONNX Runtime");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut serve.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(!status.success());
    assert!(
        stderr.contains("no-such-libonnxruntime.so"),
        "the error names the configured library: {stderr}"
    );
}

/// Whether this machine's NVIDIA driver loads (the CUDA tests' premise is a machine
/// without one, as CI's; on a GPU machine `cuda` starts, which the note's device run
/// checks instead).
fn has_nvidia_driver() -> bool {
    hedpf::onnxruntime::cuda::driver().is_ok()
}

#[test]
fn serve_with_cuda_asked_for_and_no_gpu_stops_and_says_how_to_go_on() {
    if has_nvidia_driver() {
        eprintln!("skipped: this machine has an NVIDIA driver");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("hedpf.toml");
    std::fs::write(&config, "[edges]\nprovider = \"cuda\"\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .args(["serve", "--bind", "127.0.0.1:0", "--data-dir"])
        .arg(dir.path().join("data"))
        .arg("--config")
        .arg(&config)
        .env_remove("HEDPF_EDGES_PROVIDER")
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "serve started on CUDA: {stderr}");
    assert!(
        stderr.contains("edges.provider is \"cuda\"")
            && stderr.contains("libcuda.so.1")
            && stderr.contains("\"auto\" or \"cpu\""),
        "the error names the cause and the way on: {stderr}"
    );
    // A provider that is none of the three is named as the variable's fault.
    let bad = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .args(["serve", "--bind", "127.0.0.1:0", "--data-dir"])
        .arg(dir.path().join("data"))
        .env("HEDPF_EDGES_PROVIDER", "gpu")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success());
    assert!(
        stderr.contains("HEDPF_EDGES_PROVIDER") && stderr.contains("auto, cpu or cuda"),
        "{stderr}"
    );
}
