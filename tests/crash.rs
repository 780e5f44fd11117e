//! The real `hedpf serve` binary, killed and stopped under a running job: a job survives a
//! kill -9 with bit-identical results, and SIGTERM hands its lease back for later.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use hedpf::synth::{Scene, Square};
use serde_json::{Value, json};

struct Server {
    child: Child,
    base: String,
    client: reqwest::Client,
}

/// Starts `hedpf serve` on a free loopback port over `data_dir`.
fn start(data_dir: &std::path::Path, env: &[(&str, &str)]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .args(["serve", "--bind", "127.0.0.1:0", "--data-dir"])
        .arg(data_dir)
        .env("HEDPF_LOG", "hedpf=info")
        .env("NO_COLOR", "1")
        .envs(env.iter().copied())
        .stderr(Stdio::piped())
        .spawn()
        .expect("hedpf serve starts");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    // Reads the log until the listening line, then keeps draining it (to our stderr).
    std::thread::spawn(move || {
        let mut sent = false;
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("[server] {line}");
            if !sent && let Some(at) = line.find("listening on http://") {
                let addr: String = line[at + "listening on ".len()..]
                    .chars()
                    .take_while(|c| !c.is_whitespace() && *c != '\u{1b}')
                    .collect();
                let _ = tx.send(addr);
                sent = true;
            }
        }
    });
    let base = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the server says where it listens");
    Server {
        child,
        base,
        client: reqwest::Client::new(),
    }
}

impl Server {
    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn json(&self, path: &str) -> Value {
        let response = self.client.get(self.url(path)).send().await.unwrap();
        assert!(
            response.status().is_success(),
            "GET {path}: {}",
            response.status()
        );
        response.json().await.unwrap()
    }

    async fn upload(&self, scene: &dyn Scene) -> String {
        let rec: Value = self
            .client
            .post(self.url("/v1/recordings"))
            .json(&json!({ "name": "square", "fps": scene.truth().fps }))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let id = rec["id"].as_str().unwrap().to_owned();
        let mut tar = tar::Builder::new(Vec::new());
        for i in 0..scene.frame_count() {
            let png = hedpf::synth::frame_png(scene, i);
            let mut header = tar::Header::new_gnu();
            header.set_size(png.len() as u64);
            header.set_mode(0o644);
            header.set_cksum();
            tar.append_data(&mut header, hedpf::synth::frame_name(i), png.as_slice())
                .unwrap();
        }
        let response = self
            .client
            .post(self.url(&format!("/v1/recordings/{id}/frames")))
            .header("content-type", "application/x-tar")
            .body(tar.into_inner().unwrap())
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), 201);
        let sealed = self
            .client
            .post(self.url(&format!("/v1/recordings/{id}/seal")))
            .send()
            .await
            .unwrap();
        assert_eq!(sealed.status(), 200);
        id
    }

    async fn submit(&self, spec: &Value) -> String {
        let response = self
            .client
            .post(self.url("/v1/jobs"))
            .json(spec)
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), 202);
        response.json::<Value>().await.unwrap()["id"]
            .as_str()
            .unwrap()
            .to_owned()
    }

    async fn wait(&self, id: &str, done: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + Duration::from_secs(180);
        loop {
            let job = self.json(&format!("/v1/jobs/{id}")).await;
            if done(&job) {
                return job;
            }
            assert!(Instant::now() < deadline, "job never got there: {job}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn wait_finished(&self, id: &str) -> Value {
        self.wait(id, |j| {
            ["succeeded", "failed", "cancelled"].contains(&j["state"].as_str().unwrap())
        })
        .await
    }

    /// The displacements document exactly as served.
    async fn displacements_text(&self, id: &str) -> String {
        let response = self
            .client
            .get(self.url(&format!("/v1/jobs/{id}/displacements")))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), 200);
        response.text().await.unwrap()
    }

    fn terminate(&mut self) -> std::process::ExitStatus {
        // SAFETY: signalling our own child process by its pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "the server did not stop on SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

fn scene() -> Square {
    Square {
        noise_sigma: 2.0,
        amplitude_px: 1.0,
        frequency_hz: 5.0,
        fps: 250.0,
        frames: 400,
        seed: 5,
        ..Square::default()
    }
}

fn spec(recording: &str, scene: &Square) -> Value {
    let truth = scene.truth();
    json!({
        "recording_id": recording,
        "rois": truth.rois.iter().map(|r| json!({ "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height })).collect::<Vec<_>>(),
        "particles": 20000,
        "seed": 3,
    })
}

fn running_past(frames: u64) -> impl Fn(&Value) -> bool {
    move |j| j["state"] == "running" && j["progress"]["done"].as_u64().unwrap() >= frames
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_survives_kill_9_and_its_results_are_bit_identical_to_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let env = [("HEDPF_LEASE_SECS", "1")];
    let scene = scene();
    let mut server = start(dir.path(), &env);
    let recording = server.upload(&scene).await;
    let spec = spec(&recording, &scene);
    let interrupted = server.submit(&spec).await;
    let seen = server.wait(&interrupted, running_past(40)).await;
    server.child.kill().unwrap(); // SIGKILL: no shutdown code runs
    server.child.wait().unwrap();
    eprintln!("killed at frame {} of 400", seen["progress"]["done"]);

    let mut server = start(dir.path(), &env);
    let job = server.wait_finished(&interrupted).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 2, "the killed attempt counts: {job}");
    let after_crash = server.displacements_text(&interrupted).await;

    let clean = server.submit(&spec).await;
    assert_eq!(server.wait_finished(&clean).await["state"], "succeeded");
    let uninterrupted = server.displacements_text(&clean).await;
    assert!(
        after_crash == uninterrupted,
        "the crashed job's displacements differ from an uninterrupted run"
    );
    let ready = server.json("/readyz").await;
    assert_eq!(ready["database"], "ok", "PRAGMA integrity_check: {ready}");
    assert!(server.terminate().success());

    // And the file itself, opened afresh after the server has gone.
    let store = hedpf::store::Store::open(dir.path()).await.unwrap();
    assert_eq!(store.integrity_check().await.unwrap(), "ok");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_stops_claiming_and_releases_a_job_past_the_grace_period() {
    let dir = tempfile::tempdir().unwrap();
    let env = [("HEDPF_SHUTDOWN_GRACE_SECS", "0.2")];
    let scene = scene();
    let mut server = start(dir.path(), &env);
    let recording = server.upload(&scene).await;
    let spec = spec(&recording, &scene);
    let first = server.submit(&spec).await;
    let waiting = server.submit(&spec).await;
    server.wait(&first, running_past(20)).await;
    let status = server.terminate();
    assert!(status.success(), "a clean exit: {status}");

    // Nothing was lost: the released job and the waiting one are both queued, and the
    // released attempt was not counted against the job.
    let store = hedpf::store::Store::open(dir.path()).await.unwrap();
    for id in [&first, &waiting] {
        let job = store.job(id).await.unwrap();
        assert_eq!(job.state, "queued", "{job:?}");
        assert_eq!(job.attempts, 0, "{job:?}");
        assert_eq!(job.worker_id, None);
    }
    store.close().await;

    let mut server = start(dir.path(), &env);
    for id in [&first, &waiting] {
        let job = server.wait_finished(id).await;
        assert_eq!(job["state"], "succeeded", "{job}");
        assert_eq!(job["attempts"], 1);
    }
    assert_eq!(
        server.displacements_text(&first).await,
        server.displacements_text(&waiting).await
    );
    assert!(server.terminate().success());
}
