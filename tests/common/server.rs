//! The real `hedpf serve` binary as a child process, for tests that kill it, restart it
//! or watch its threads and memory. Each test binary uses a part of it.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use hedpf::synth::Scene;
use serde_json::{Value, json};

pub struct Server {
    pub child: Child,
    pub base: String,
    pub client: reqwest::Client,
}

/// Starts `hedpf serve` on a free loopback port over `data_dir`.
pub fn start(data_dir: &std::path::Path, env: &[(&str, &str)]) -> Server {
    start_on("127.0.0.1:0", data_dir, env)
}

/// As [`start`], listening on `bind` (which may name a host, as `localhost:0`).
pub fn start_on(bind: &str, data_dir: &std::path::Path, env: &[(&str, &str)]) -> Server {
    let mut command = Command::new(env!("CARGO_BIN_EXE_hedpf"));
    command
        .args(["serve", "--bind", bind, "--data-dir"])
        .arg(data_dir);
    let (child, line) = spawn(command, env, "listening on http://", "[server]");
    let at = line.find("listening on ").unwrap() + "listening on ".len();
    let base = line[at..]
        .chars()
        .take_while(|c| !c.is_whitespace() && *c != '\u{1b}')
        .collect();
    Server {
        child,
        base,
        client: reqwest::Client::new(),
    }
}

/// Starts `hedpf worker` over `data_dir`, once it says it runs (its `base` is empty: it
/// serves no HTTP).
pub fn start_worker(data_dir: &std::path::Path, env: &[(&str, &str)], name: &str) -> Server {
    let mut command = Command::new(env!("CARGO_BIN_EXE_hedpf"));
    command.args(["worker", "--data-dir"]).arg(data_dir);
    let (child, _) = spawn(command, env, "hedpf worker running", &format!("[{name}]"));
    Server {
        child,
        base: String::new(),
        client: reqwest::Client::new(),
    }
}

/// Runs `command` with `env`, its log copied to our stderr under `tag`, until a line
/// holding `ready` (returned).
fn spawn(mut command: Command, env: &[(&str, &str)], ready: &str, tag: &str) -> (Child, String) {
    let mut child = command
        .env("HEDPF_LOG", "hedpf=info")
        .env("NO_COLOR", "1")
        .envs(env.iter().copied())
        .stderr(Stdio::piped())
        .spawn()
        .expect("hedpf starts");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let (ready, tag) = (ready.to_owned(), tag.to_owned());
    // Reads the log until the ready line, then keeps draining it (to our stderr).
    std::thread::spawn(move || {
        let mut sent = false;
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{tag} {line}");
            if !sent && line.contains(&ready) {
                let _ = tx.send(line);
                sent = true;
            }
        }
    });
    let line = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the process says it is ready");
    (child, line)
}

impl Server {
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn json(&self, path: &str) -> Value {
        let response = self.client.get(self.url(path)).send().await.unwrap();
        assert!(
            response.status().is_success(),
            "GET {path}: {}",
            response.status()
        );
        response.json().await.unwrap()
    }

    /// Creates an empty recording and returns its id.
    pub async fn create_recording(&self, name: &str, fps: f64) -> String {
        let response = self
            .client
            .post(self.url("/v1/recordings"))
            .json(&json!({ "name": name, "fps": fps }))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), 201);
        response.json::<Value>().await.unwrap()["id"]
            .as_str()
            .unwrap()
            .to_owned()
    }

    /// `PUT` of frame `index` of recording `id`, ready to send.
    pub fn put_frame(
        &self,
        id: &str,
        index: u64,
        body: impl Into<reqwest::Body>,
    ) -> reqwest::RequestBuilder {
        self.client
            .put(self.url(&format!("/v1/recordings/{id}/frames/{index}")))
            .body(body)
    }

    /// `POST` of a tar of frames to recording `id`, ready to send.
    pub fn post_tar(&self, id: &str, tar: impl Into<reqwest::Body>) -> reqwest::RequestBuilder {
        self.client
            .post(self.url(&format!("/v1/recordings/{id}/frames")))
            .header("content-type", "application/x-tar")
            .body(tar)
    }

    /// Creates a recording, uploads every frame of `scene` as one tar and seals it.
    pub async fn upload(&self, scene: &dyn Scene) -> String {
        let id = self.create_recording("square", scene.truth().fps).await;
        let frames: Vec<(String, Vec<u8>)> = (0..scene.frame_count())
            .map(|i| {
                (
                    hedpf::synth::frame_name(i),
                    hedpf::synth::frame_png(scene, i),
                )
            })
            .collect();
        let response = self.post_tar(&id, tar_of(&frames)).send().await.unwrap();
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

    pub async fn submit(&self, spec: &Value) -> String {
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

    pub async fn wait(&self, id: &str, done: impl Fn(&Value) -> bool) -> Value {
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

    pub async fn wait_finished(&self, id: &str) -> Value {
        self.wait(id, |j| {
            ["succeeded", "failed", "cancelled"].contains(&j["state"].as_str().unwrap())
        })
        .await
    }

    /// The displacements document exactly as served.
    pub async fn displacements_text(&self, id: &str) -> String {
        let response = self
            .client
            .get(self.url(&format!("/v1/jobs/{id}/displacements")))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), 200);
        response.text().await.unwrap()
    }

    pub fn terminate(&mut self) -> std::process::ExitStatus {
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

impl Server {
    /// A line of the child's `/proc/<pid>/status` (`VmHWM`, `VmRSS`, `Threads`), as the
    /// number it starts with (kB for memory).
    pub fn status(&self, field: &str) -> u64 {
        let text = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .expect("the server's /proc status");
        text.lines()
            .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
            .unwrap_or_else(|| panic!("no {field} in /proc status"))
    }

    /// The host:port the server listens on.
    pub fn addr(&self) -> String {
        self.base.trim_start_matches("http://").to_owned()
    }
}

/// A job spec over every truth ROI of `truth`, with `particles` and seed 3.
pub fn job_spec(recording: &str, truth: &hedpf::synth::Truth, particles: u32) -> Value {
    json!({
        "recording_id": recording,
        "rois": truth.rois.iter().map(|r| json!({ "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height })).collect::<Vec<_>>(),
        "particles": particles,
        "seed": 3,
    })
}

/// A gray 8-bit PNG whose pixels follow from `seed`.
pub fn png8(width: u32, height: u32, seed: u32) -> Vec<u8> {
    let pixels: Vec<u8> = (0..width * height)
        .map(|i| i.wrapping_mul(7).wrapping_add(seed.wrapping_mul(31)) as u8)
        .collect();
    let image = image::GrayImage::from_raw(width, height, pixels).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    image.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// A tar of `(name, bytes)` entries, in order.
pub fn tar_of<N: AsRef<str>, B: AsRef<[u8]>>(entries: &[(N, B)]) -> Vec<u8> {
    let mut tar = tar::Builder::new(Vec::new());
    for (name, bytes) in entries {
        let bytes = bytes.as_ref();
        let mut header = tar::Header::new_gnu();
        header.set_size(bytes.len() as u64);
        header.set_mode(0o644);
        header.set_cksum();
        tar.append_data(&mut header, name.as_ref(), bytes).unwrap();
    }
    tar.into_inner().unwrap()
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
