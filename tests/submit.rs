//! `hedpf submit` against the real `hedpf serve` over loopback, on a synthetic cantilever
//! whose modes are known: an upload interrupted midway and resumed (no frame sent twice,
//! none missing), the printed results against the truth, and each exit status.

use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use sha2::{Digest, Sha256};

struct Server {
    child: Child,
    url: String,
    data: PathBuf,
}

impl Server {
    /// `hedpf serve` on a free port with `config` (TOML), once it answers.
    fn start(dir: &Path, config: &str) -> Self {
        let config_path = dir.join("hedpf.toml");
        std::fs::write(&config_path, config).unwrap();
        let data = dir.join("data");
        let mut child = Command::new(env!("CARGO_BIN_EXE_hedpf"))
            .args(["serve", "--bind", "127.0.0.1:0", "--data-dir"])
            .arg(&data)
            .arg("--config")
            .arg(&config_path)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let url = loop {
            let line = lines.next().expect("serve says where it listens").unwrap();
            if let Some(at) = line.find("listening on ") {
                break line[at + "listening on ".len()..].trim().to_owned();
            }
        };
        // Keep reading its log so that it never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines {});
        Self { child, url, data }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

fn submit(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hedpf"));
    c.arg("submit").args(args).env_remove("HEDPF_API_KEY");
    // The Ctrl-C this test sends must end the upload even where the test runs with
    // SIGINT ignored (a background job of a shell without job control), which a child
    // inherits: there the interrupted upload ran to the end and the test failed.
    // SAFETY: signal(2) is async-signal-safe, and nothing else runs between fork and exec.
    unsafe {
        c.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        });
    }
    c
}

fn run(c: &mut Command) -> Output {
    let out = c.output().unwrap();
    eprintln!("{}", String::from_utf8_lossy(&out.stderr));
    out
}

async fn get(url: &str) -> Value {
    reqwest::get(url).await.unwrap().json().await.unwrap()
}

fn sha256(path: &Path) -> String {
    hex::encode(Sha256::digest(std::fs::read(path).unwrap()))
}

fn interrupt(child: &Child) {
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
}

#[tokio::test(flavor = "multi_thread")]
async fn submit_resumes_an_interrupted_upload_and_prints_the_cantilevers_modes() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), "[jobs]\nmax_attempts = 1\nworkers = 1\n");
    let video = dir.path().join("beam");
    let synth = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .args([
            "synth",
            "--kind",
            "cantilever",
            "--frames",
            "400",
            "--seed",
            "3",
            "--out",
        ])
        .arg(&video)
        .output()
        .unwrap();
    assert!(synth.status.success());
    let truth: Value =
        serde_json::from_slice(&std::fs::read(video.join("truth.json")).unwrap()).unwrap();
    let fps = truth["fps"].as_f64().unwrap().to_string();
    let job = video.join("job.json");
    let frames = hedpf::ingest::frame_files(&video).unwrap();
    assert_eq!(frames.len(), 400);
    let total: u64 = frames.iter().map(|f| f.metadata().unwrap().len()).sum();
    let args = |extra: &[&str]| {
        let mut a = vec![
            video.to_str().unwrap().to_owned(),
            "--server".into(),
            server.url.clone(),
            "--fps".into(),
            fps.clone(),
            "--job".into(),
            job.to_str().unwrap().to_owned(),
            "--particles".into(),
            "2000".into(),
        ];
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };

    // A slow link (the whole upload would take about 4 s), cut off at about a quarter.
    let rate = (total / 4).to_string();
    let first_args = args(&["--limit-rate", &rate]);
    let first_args: Vec<&str> = first_args.iter().map(String::as_str).collect();
    let mut first = submit(&first_args).stderr(Stdio::null()).spawn().unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let recording = loop {
        assert!(Instant::now() < deadline, "no frames arrived");
        let list = get(&format!("{}/v1/recordings", server.url)).await;
        if let Some(id) = list["items"][0]["id"].as_str() {
            let page = get(&format!("{}/v1/recordings/{id}/frames?limit=1", server.url)).await;
            if page["total"].as_u64().unwrap() >= 60 {
                break id.to_owned();
            }
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    interrupt(&first);
    let status = first.wait().unwrap();
    assert!(!status.success(), "interrupted: {status:?}");
    let rec = get(&format!("{}/v1/recordings/{recording}", server.url)).await;
    assert_eq!(rec["state"], "open");
    let stored = get(&format!(
        "{}/v1/recordings/{recording}/frames?limit=1",
        server.url
    ))
    .await["total"]
        .as_u64()
        .unwrap();
    assert!(
        (60..400).contains(&stored),
        "cut off midway: {stored} stored"
    );

    // The same command again: only the missing frames go, and the job runs.
    let out_dir = dir.path().join("results");
    let second_args = args(&["--json", "--out", out_dir.to_str().unwrap()]);
    let second_args: Vec<&str> = second_args.iter().map(String::as_str).collect();
    let second = run(&mut submit(&second_args));
    assert!(second.status.success(), "{:?}", second.status);
    let summary: Value = serde_json::from_slice(&second.stdout).unwrap();
    let upload = &summary["upload"];
    assert_eq!(upload["recording"], recording.as_str(), "{summary}");
    assert_eq!(upload["resumed"], true);
    assert_eq!(upload["already_stored"], stored);
    assert_eq!(
        upload["sent"],
        400 - stored,
        "only the missing frames were sent"
    );
    assert_eq!(upload["resent"], 0, "no frame was sent twice");
    assert_eq!(upload["frames"], 400);
    // Every frame on the server is the file at its index: none missing, none other.
    let mut held = Vec::new();
    for offset in [0, 500] {
        let page = get(&format!(
            "{}/v1/recordings/{recording}/frames?limit=500&offset={offset}",
            server.url
        ))
        .await;
        held.extend(page["items"].as_array().unwrap().iter().map(|f| {
            (
                f["index"].as_u64().unwrap(),
                f["sha256"].as_str().unwrap().to_owned(),
            )
        }));
    }
    let local: Vec<(u64, String)> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| (i as u64, sha256(f)))
        .collect();
    assert_eq!(held, local);

    // The four modes, each within 0.05 % (400 frames: bins of 3.75 Hz, interpolated).
    let modes: Vec<f64> = truth["parameters"]["modes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["frequency_hz"].as_f64().unwrap())
        .collect();
    assert_eq!(modes.len(), 4, "{}", truth["parameters"]);
    let found: Vec<f64> = summary["resonances"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["frequency_hz"].as_f64().unwrap())
        .collect();
    assert_eq!(found.len(), 4, "{found:?}");
    for (f, want) in found.iter().zip(&modes) {
        assert!((f - want).abs() / want < 5e-4, "{f} Hz against {want} Hz");
    }
    // --out: every document and export, as the server serves them.
    let written = summary["written"].as_array().unwrap();
    assert_eq!(written.len(), 4 + 8, "{written:?}");
    let report = std::fs::read(out_dir.join("report.json")).unwrap();
    let served = reqwest::get(format!(
        "{}/v1/jobs/{}/report",
        server.url,
        summary["job"].as_str().unwrap()
    ))
    .await
    .unwrap()
    .bytes()
    .await
    .unwrap();
    assert_eq!(report, served);
    assert!(
        std::fs::read_to_string(out_dir.join("results.uff"))
            .unwrap()
            .starts_with("    -1\n  2411\n")
    );

    // A third run makes no second job, and prints the table.
    let third = run(&mut submit(&second_args[..second_args.len() - 3]));
    assert!(third.status.success());
    let table = String::from_utf8(third.stdout).unwrap();
    assert!(
        String::from_utf8_lossy(&third.stderr).contains("submitted before with this spec"),
        "the same job is followed"
    );
    assert!(
        table.contains(&format!(
            "job {} succeeded",
            summary["job"].as_str().unwrap()
        )),
        "{table}"
    );
    let listed = get(&format!("{}/v1/jobs", server.url)).await;
    assert_eq!(listed["total"], 1, "{listed}");
    for f in &found {
        assert!(table.contains(&format!("{f:.4}")), "{f:.4} in {table}");
    }

    // Exit statuses: a refused job (2), an unreachable server (5), a failed job (3), a
    // job cancelled on Ctrl-C (4).
    let outside = run(&mut submit(&[
        video.to_str().unwrap(),
        "--server",
        &server.url,
        "--fps",
        &fps,
        "--roi",
        "off:1020,0,40,40",
    ]));
    assert_eq!(outside.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&outside.stderr).contains("invalid_job_spec"));
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let nowhere = format!("http://{}", closed.local_addr().unwrap());
    drop(closed);
    let unreachable = run(&mut submit(&[
        video.to_str().unwrap(),
        "--server",
        &nowhere,
        "--fps",
        &fps,
        "--job",
        job.to_str().unwrap(),
    ]));
    assert_eq!(unreachable.status.code(), Some(5));
    assert!(String::from_utf8_lossy(&unreachable.stderr).contains("no answer from the server"));

    // A disk fault after sealing: frame 7's file is gone, so a job on it fails.
    let frame_dir = server.data.join("frames").join(&recording);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&frame_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let kept = std::fs::read(&files[7]).unwrap();
    std::fs::remove_file(&files[7]).unwrap();
    let failed = run(&mut submit(&[
        video.to_str().unwrap(),
        "--server",
        &server.url,
        "--recording",
        &recording,
        "--job",
        job.to_str().unwrap(),
        "--particles",
        "500",
    ]));
    assert_eq!(failed.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&failed.stderr).contains("frame_unreadable"));
    std::fs::write(&files[7], kept).unwrap();

    let mut long = submit(&[
        video.to_str().unwrap(),
        "--server",
        &server.url,
        "--recording",
        &recording,
        "--job",
        job.to_str().unwrap(),
        "--particles",
        "100000",
        "--cancel-on-interrupt",
    ])
    .stderr(Stdio::null())
    .spawn()
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(Instant::now() < deadline, "the long job never ran");
        let running = get(&format!("{}/v1/jobs?state=running", server.url)).await;
        if running["total"].as_u64() == Some(1) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    interrupt(&long);
    let status = tokio::task::spawn_blocking(move || long.wait().unwrap())
        .await
        .unwrap();
    assert_eq!(status.code(), Some(4), "cancelled on Ctrl-C");
    let cancelled = get(&format!("{}/v1/jobs?state=cancelled", server.url)).await;
    assert_eq!(cancelled["total"], 1, "{cancelled}");
}
