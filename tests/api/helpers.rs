use std::io::Cursor;
use std::path::{Path, PathBuf};

use hedpf::app::Application;
use hedpf::config::Config;
use image::{DynamicImage, ImageBuffer, ImageFormat, Luma, Rgb};
use reqwest::StatusCode;
use serde_json::Value;
use tempfile::TempDir;

pub struct TestApp {
    pub base: String,
    pub client: reqwest::Client,
    pub data_dir: TempDir,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

/// A server on 127.0.0.1:0 with a fresh data dir and default limits.
pub async fn spawn_app() -> TestApp {
    spawn_app_with(|_| {}).await
}

pub async fn spawn_app_with(configure: impl FnOnce(&mut Config)) -> TestApp {
    spawn_on(tempfile::tempdir().expect("temp dir"), configure).await
}

/// A server on an existing data dir (for restarts).
pub async fn spawn_on(data_dir: TempDir, configure: impl FnOnce(&mut Config)) -> TestApp {
    let mut config = Config {
        bind: "127.0.0.1:0".parse().unwrap(),
        data_dir: data_dir.path().to_path_buf(),
        ..Config::default()
    };
    configure(&mut config);
    let app = Application::build(config).await.expect("app builds");
    let base = format!("http://127.0.0.1:{}", app.port());
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(app.run_until_stopped(async {
        let _ = rx.await;
    }));
    TestApp {
        base,
        client: reqwest::Client::new(),
        data_dir,

        stop: Some(tx),
        server: Some(server),
    }
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    /// Stops the server gracefully and hands back its data dir.
    pub async fn stop(mut self) -> TempDir {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(server) = self.server.take() {
            server.await.expect("server task").expect("server ran");
        }
        let dir = tempfile::tempdir().unwrap();
        std::mem::replace(&mut self.data_dir, dir)
    }

    pub async fn create_recording(&self, fps: f64) -> String {
        let response = self
            .client
            .post(self.url("/v1/recordings"))
            .json(&serde_json::json!({ "name": "test beam", "fps": fps }))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::CREATED);
        response.json::<Value>().await.unwrap()["id"]
            .as_str()
            .unwrap()
            .to_owned()
    }

    pub async fn recording(&self, id: &str) -> Value {
        let response = self
            .client
            .get(self.url(&format!("/v1/recordings/{id}")))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::OK);
        response.json().await.unwrap()
    }

    pub async fn put_frame(&self, id: &str, index: u64, bytes: Vec<u8>) -> reqwest::Response {
        self.client
            .put(self.url(&format!("/v1/recordings/{id}/frames/{index}")))
            .body(bytes)
            .send()
            .await
            .unwrap()
    }

    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.client.get(self.url(path)).send().await.unwrap()
    }

    pub async fn post_multipart(
        &self,
        id: &str,
        form: reqwest::multipart::Form,
    ) -> reqwest::Response {
        self.client
            .post(self.url(&format!("/v1/recordings/{id}/frames")))
            .multipart(form)
            .send()
            .await
            .unwrap()
    }

    pub async fn post_tar(&self, id: &str, tar: Vec<u8>) -> reqwest::Response {
        self.client
            .post(self.url(&format!("/v1/recordings/{id}/frames")))
            .header("content-type", "application/x-tar")
            .body(tar)
            .send()
            .await
            .unwrap()
    }

    pub async fn seal(&self, id: &str) -> reqwest::Response {
        self.client
            .post(self.url(&format!("/v1/recordings/{id}/seal")))
            .send()
            .await
            .unwrap()
    }

    pub async fn frame_png(&self, id: &str, index: u64) -> Vec<u8> {
        let response = self
            .client
            .get(self.url(&format!("/v1/recordings/{id}/frames/{index}")))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::OK);
        assert_eq!(response.headers()["content-type"], "image/png");
        response.bytes().await.unwrap().to_vec()
    }

    /// Every file under the data dir's `frames/<id>` folder.
    pub fn frame_files(&self, id: &str) -> Vec<PathBuf> {
        files_under(&self.data_dir.path().join("frames").join(id))
    }

    /// Files left in the upload scratch folder.
    pub fn temp_files(&self) -> Vec<PathBuf> {
        files_under(&self.data_dir.path().join("tmp"))
    }
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    match std::fs::read_dir(dir) {
        Ok(entries) => entries.map(|e| e.unwrap().path()).collect(),
        Err(_) => Vec::new(),
    }
}

/// Asserts a problem+json answer with `status` and `code`; returns the document.
pub async fn assert_problem(response: reqwest::Response, status: StatusCode, code: &str) -> Value {
    let actual = response.status();
    let content_type = response.headers()["content-type"]
        .to_str()
        .unwrap()
        .to_owned();
    let text = response.text().await.unwrap();
    assert_eq!(actual, status, "status; body {text}");
    assert_eq!(content_type, "application/problem+json", "content type");
    let body: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(body["code"], code, "code in {body}");
    assert_eq!(body["status"], status.as_u16());
    assert!(body["detail"].as_str().is_some_and(|d| !d.is_empty()));
    body
}

/// As [`assert_problem`], and the detail mentions `text` (a field, a file name, a limit).
pub async fn assert_problem_mentioning(
    response: reqwest::Response,
    status: StatusCode,
    code: &str,
    text: &str,
) -> Value {
    let problem = assert_problem(response, status, code).await;
    assert!(
        problem["detail"].as_str().unwrap().contains(text),
        "{text:?} not in {problem}"
    );
    problem
}

/// A deterministic gray gradient with a per-frame offset, as 8-bit samples.
pub fn gray8(width: u32, height: u32, seed: u32) -> ImageBuffer<Luma<u8>, Vec<u8>> {
    ImageBuffer::from_fn(width, height, |x, y| {
        Luma([((x * 7 + y * 13 + seed * 31) % 256) as u8])
    })
}

pub fn encode(image: DynamicImage, format: ImageFormat) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    image.write_to(&mut out, format).unwrap();
    out.into_inner()
}

pub fn png8(width: u32, height: u32, seed: u32) -> Vec<u8> {
    encode(
        DynamicImage::ImageLuma8(gray8(width, height, seed)),
        ImageFormat::Png,
    )
}

pub fn rgb8(width: u32, height: u32) -> ImageBuffer<Rgb<u8>, Vec<u8>> {
    ImageBuffer::from_fn(width, height, |x, y| {
        Rgb([
            (x * 5 % 256) as u8,
            (y * 9 % 256) as u8,
            ((x + y) % 256) as u8,
        ])
    })
}

/// A tar archive of `(name, bytes)` entries, as `tar` writes them; a name ending in `/`
/// is a directory.
pub fn tar_of(entries: &[(&str, Vec<u8>)]) -> Vec<u8> {
    let mut builder = tar::Builder::new(Vec::new());
    for (name, bytes) in entries {
        let mut header = tar::Header::new_gnu();
        if name.ends_with('/') {
            header.set_entry_type(tar::EntryType::Directory);
            header.set_mode(0o755);
        } else {
            header.set_mode(0o644);
        }
        header.set_size(bytes.len() as u64);
        header.set_cksum();
        builder
            .append_data(&mut header, name, bytes.as_slice())
            .unwrap();
    }
    builder.into_inner().unwrap()
}

/// A tar whose single entry has exactly `name`, bypassing the writer's own path checks.
pub fn tar_with_raw_name(name: &str, bytes: &[u8]) -> Vec<u8> {
    let mut header = tar::Header::new_old();
    header.as_old_mut().name[..name.len()].copy_from_slice(name.as_bytes());
    header.set_size(bytes.len() as u64);
    header.set_mode(0o644);
    header.set_entry_type(tar::EntryType::Regular);
    header.set_cksum();
    let mut builder = tar::Builder::new(Vec::new());
    builder.append(&header, bytes).unwrap();
    builder.into_inner().unwrap()
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))
}

/// The real recordings committed under `tests/fixtures/` (each with its source and licence).
pub fn fixture(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(path)
}

impl TestApp {
    /// Creates a recording, uploads every frame of `scene` as one tar and seals it.
    pub async fn upload_scene(&self, scene: &dyn hedpf::synth::Scene) -> String {
        let id = self.create_recording(scene.truth().fps).await;
        let response = self.post_tar(&id, scene_tar(scene)).await;
        assert_eq!(response.status(), StatusCode::CREATED);
        assert_eq!(self.seal(&id).await.status(), StatusCode::OK);
        id
    }

    pub async fn post_job(&self, spec: &Value) -> reqwest::Response {
        self.client
            .post(self.url("/v1/jobs"))
            .json(spec)
            .send()
            .await
            .unwrap()
    }

    /// Posts `spec` and returns the queued job.
    pub async fn submit(&self, spec: &Value) -> Value {
        let response = self.post_job(spec).await;
        let status = response.status();
        let body: Value = response.json().await.unwrap();
        assert_eq!(status, StatusCode::ACCEPTED, "{body}");
        body
    }

    pub async fn job(&self, id: &str) -> Value {
        let response = self.get(&format!("/v1/jobs/{id}")).await;
        assert_eq!(response.status(), StatusCode::OK);
        response.json().await.unwrap()
    }

    /// Polls the job until `done` holds of it (two minutes at most).
    pub async fn wait_job(&self, id: &str, done: impl Fn(&Value) -> bool) -> Value {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
        loop {
            let job = self.job(id).await;
            if done(&job) {
                return job;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "job never got there: {job}"
            );
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
    }

    /// Waits for a final state and returns the job.
    pub async fn wait_finished(&self, id: &str) -> Value {
        self.wait_job(id, |j| {
            ["succeeded", "failed", "cancelled"].contains(&j["state"].as_str().unwrap())
        })
        .await
    }

    /// The four documents of a finished job, exactly as served.
    pub async fn documents(&self, job: &str) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        for part in ["displacements", "spectra", "frequencies", "report"] {
            let response = self.get(&format!("/v1/jobs/{job}/{part}")).await;
            assert_eq!(response.status(), StatusCode::OK, "{part}");
            out.push((part.to_owned(), response.bytes().await.unwrap().to_vec()));
        }
        out
    }

    pub async fn displacements(&self, id: &str) -> hedpf::track::Displacements {
        let response = self.get(&format!("/v1/jobs/{id}/displacements")).await;
        assert_eq!(response.status(), StatusCode::OK);
        response.json().await.unwrap()
    }
}

/// Every frame of `scene` as PNG entries of one tar, in order.
pub fn scene_tar(scene: &dyn hedpf::synth::Scene) -> Vec<u8> {
    use rayon::prelude::*;
    let frames: Vec<Vec<u8>> = (0..scene.frame_count())
        .into_par_iter()
        .map(|i| hedpf::synth::frame_png(scene, i))
        .collect();
    let names: Vec<String> = (0..frames.len()).map(hedpf::synth::frame_name).collect();
    let entries: Vec<(&str, Vec<u8>)> = names.iter().map(String::as_str).zip(frames).collect();
    tar_of(&entries)
}

/// A job spec over the truth ROIs `rois` of `truth`.
pub fn job_spec(
    recording: &str,
    truth: &hedpf::synth::Truth,
    rois: &[usize],
    particles: u32,
) -> Value {
    serde_json::json!({
        "recording_id": recording,
        "rois": rois.iter().map(|&i| {
            let r = &truth.rois[i];
            serde_json::json!({ "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height })
        }).collect::<Vec<_>>(),
        "particles": particles,
        "seed": 7,
    })
}
