//! The upload: the recording made once per source (an Idempotency-Key from the files'
//! SHA-256 and the recording's fields), only the frames the server lacks sent, then
//! sealed. An interrupted upload resumes where it stopped when the same command is run
//! again: the server lists what it holds, and a frame it holds is not sent again.

use std::io::IsTerminal;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use bytes::Bytes;
use futures_util::StreamExt;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use reqwest::Method;
use serde_json::{Value, json};
use sha2::{Digest, Sha256};

use super::source::{Files, Source, key_of};
use super::{Api, Failure, Options};

/// What the upload did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Uploaded {
    pub recording: String,
    /// The sealed recording's frames.
    pub frames: u64,
    /// Frames (or files, for a camera or video file) sent by this run.
    pub sent: u64,
    /// Frames the server already held, from an earlier, interrupted run.
    pub already_stored: u64,
    /// Frames sent that the server turned out to hold already (0 unless another client
    /// uploads into the same recording at once).
    pub resent: u64,
    pub bytes_sent: u64,
    /// The recording was made by an earlier run with the same inputs.
    pub resumed: bool,
    /// The recording's warnings (e.g. `lossy_codec`).
    pub warnings: Vec<Value>,
}

/// At most `rate` bytes per second over all uploads together, from the first byte sent.
struct Limiter {
    rate: Option<u64>,
    start: std::sync::OnceLock<Instant>,
    sent: AtomicU64,
}

impl Limiter {
    async fn take(&self, n: u64) {
        let Some(rate) = self.rate else { return };
        let start = *self.start.get_or_init(Instant::now);
        let sent = self.sent.fetch_add(n, Ordering::Relaxed) + n;
        let due = start + Duration::from_secs_f64(sent as f64 / rate as f64);
        tokio::time::sleep_until(due.into()).await;
    }
}

/// `bytes` as a request body in chunks, each paced by `limiter` and counted on `bar`.
fn body(bytes: Bytes, limiter: Arc<Limiter>, bar: ProgressBar) -> reqwest::Body {
    let chunk = if limiter.rate.is_some() {
        8 << 10
    } else {
        256 << 10
    };
    let stream = futures_util::stream::unfold((bytes, 0usize), move |(bytes, at)| {
        let limiter = limiter.clone();
        let bar = bar.clone();
        async move {
            if at >= bytes.len() {
                return None;
            }
            let end = (at + chunk).min(bytes.len());
            limiter.take((end - at) as u64).await;
            bar.inc((end - at) as u64);
            Some((Ok::<_, std::io::Error>(bytes.slice(at..end)), (bytes, end)))
        }
    });
    reqwest::Body::wrap_stream(stream)
}

fn bytes_bar(bars: &MultiProgress, total: u64, prefix: &str) -> ProgressBar {
    let bar = bars.add(ProgressBar::new(total));
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>8} [{bar:30}] {bytes}/{total_bytes} {binary_bytes_per_sec} {msg} (eta {eta})",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    bar.set_prefix(prefix.to_owned());
    bar
}

fn note(text: &str) {
    // The bars say it on a terminal; a log gets a line.
    if !std::io::stderr().is_terminal() {
        eprintln!("{text}");
    }
}

async fn read(path: &std::path::Path) -> Result<Bytes, Failure> {
    tokio::fs::read(path)
        .await
        .map(Bytes::from)
        .map_err(|e| Failure::Refused(format!("{}: {e}", path.display())))
}

/// The frames' SHA-256s, read once (a resumed upload compares them with the server's).
async fn hashes(
    files: &[std::path::PathBuf],
    bars: &MultiProgress,
) -> Result<Vec<String>, Failure> {
    let bar = bars.add(ProgressBar::new(files.len() as u64));
    bar.set_style(
        ProgressStyle::with_template("{prefix:>8} [{bar:30}] {pos}/{len} files")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix("hashing");
    let files = files.to_vec();
    let b = bar.clone();
    let out = tokio::task::spawn_blocking(move || {
        files
            .iter()
            .map(|f| {
                let mut h = Sha256::new();
                let mut file = std::fs::File::open(f)
                    .map_err(|e| Failure::Refused(format!("{}: {e}", f.display())))?;
                std::io::copy(&mut file, &mut h)
                    .map_err(|e| Failure::Refused(format!("{}: {e}", f.display())))?;
                b.inc(1);
                Ok(hex::encode(h.finalize()))
            })
            .collect::<Result<Vec<_>, Failure>>()
    })
    .await
    .map_err(|e| Failure::Refused(format!("hashing the frames: {e}")))?;
    bar.finish_and_clear();
    out
}

/// Every frame the server holds, index → SHA-256.
async fn stored(
    api: &Api,
    recording: &str,
) -> Result<std::collections::BTreeMap<u64, String>, Failure> {
    let mut out = std::collections::BTreeMap::new();
    loop {
        let page = api
            .json(
                api.request(
                    Method::GET,
                    &format!(
                        "/v1/recordings/{recording}/frames?limit=500&offset={}",
                        out.len()
                    ),
                ),
                "listing the stored frames",
            )
            .await?;
        let items = page["items"].as_array().cloned().unwrap_or_default();
        for f in &items {
            if let (Some(i), Some(sha)) = (f["index"].as_u64(), f["sha256"].as_str()) {
                out.insert(i, sha.to_owned());
            }
        }
        if items.is_empty() || out.len() as u64 >= page["total"].as_u64().unwrap_or(0) {
            return Ok(out);
        }
    }
}

/// Uploads `source` (see the module's documentation) and seals the recording.
pub(super) async fn upload(
    api: &Api,
    options: &Options,
    source: &Source,
    bars: &MultiProgress,
) -> Result<Uploaded, Failure> {
    let limiter = Arc::new(Limiter {
        rate: options.limit_rate,
        start: std::sync::OnceLock::new(),
        sent: AtomicU64::new(0),
    });
    let hashes = match &source.files {
        Files::Folder(files) => hashes(files, bars).await?,
        Files::Whole(parts) => {
            let files: Vec<_> = parts.iter().map(|(_, f)| f.clone()).collect();
            hashes(&files, bars).await?
        }
    };
    let (recording, resumed) = match &options.recording {
        Some(id) => (
            api.json(
                api.request(Method::GET, &format!("/v1/recordings/{id}")),
                "reading --recording",
            )
            .await?,
            true,
        ),
        None => {
            let fps = source
                .fps
                .expect("a source without --recording has its rate");
            let fps_text = fps.to_string();
            let pixel = options
                .pixel_size_mm
                .map(|p| p.to_string())
                .unwrap_or_default();
            let mut parts: Vec<&[u8]> = vec![
                source.name.as_bytes(),
                fps_text.as_bytes(),
                pixel.as_bytes(),
            ];
            parts.extend(hashes.iter().map(|h| h.as_bytes()));
            let response = api
                .send(
                    api.request(Method::POST, "/v1/recordings")
                        .header("idempotency-key", key_of("recording", &parts))
                        .json(&json!({
                            "name": source.name,
                            "fps": fps,
                            "pixel_size_mm": options.pixel_size_mm,
                        })),
                    "creating the recording",
                )
                .await?;
            let resumed = response.headers().contains_key("idempotent-replayed");
            let value: Value = response
                .json()
                .await
                .map_err(|e| api.unreachable("creating the recording", e))?;
            (value, resumed)
        }
    };
    let id = recording["id"].as_str().unwrap_or_default().to_owned();
    let mut done = Uploaded {
        recording: id.clone(),
        resumed,
        ..Uploaded::default()
    };
    let sealed = recording["state"] == "sealed";

    match &source.files {
        Files::Folder(files) => {
            let held = stored(api, &id).await?;
            if let Some((&i, _)) = held.range(files.len() as u64..).next() {
                return Err(Failure::Refused(format!(
                    "recording {id} holds frame {i}, but {} has {} frames: upload into a new recording",
                    options.source.display(),
                    files.len()
                )));
            }
            for (i, sha) in &held {
                if hashes[*i as usize] != *sha {
                    return Err(Failure::Refused(format!(
                        "recording {id}'s frame {i} holds other bytes than {}: the folder changed since the upload began; upload into a new recording",
                        files[*i as usize].display()
                    )));
                }
            }
            done.already_stored = held.len() as u64;
            let missing: Vec<usize> = (0..files.len())
                .filter(|i| !held.contains_key(&(*i as u64)))
                .collect();
            if sealed && !missing.is_empty() {
                return Err(Failure::Refused(format!(
                    "recording {id} is sealed without {} of the folder's frames",
                    missing.len()
                )));
            }
            let mut total = 0;
            for &i in &missing {
                total += std::fs::metadata(&files[i]).map(|m| m.len()).unwrap_or(0);
            }
            note(&format!(
                "upload: recording {id}, sending {} of {} frames ({} already stored), {total} bytes",
                missing.len(),
                files.len(),
                done.already_stored
            ));
            let bar = bytes_bar(bars, total, "upload");
            bar.set_message(format!("0/{} frames", missing.len()));
            let sent = AtomicU64::new(0);
            let results: Vec<Result<bool, Failure>> =
                futures_util::stream::iter(missing.iter().copied())
                    .map(|i| {
                        let (limiter, bar, sent, id) = (limiter.clone(), bar.clone(), &sent, &id);
                        let count = missing.len();
                        async move {
                            let bytes = read(&files[i]).await?;
                            let response = api
                                .send(
                                    api.request(
                                        Method::PUT,
                                        &format!("/v1/recordings/{id}/frames/{i}"),
                                    )
                                    .header("content-type", "application/octet-stream")
                                    .body(body(
                                        bytes,
                                        limiter,
                                        bar.clone(),
                                    )),
                                    &format!("uploading frame {i} ({})", files[i].display()),
                                )
                                .await?;
                            let n = sent.fetch_add(1, Ordering::Relaxed) + 1;
                            bar.set_message(format!("{n}/{count} frames"));
                            Ok(response.status() == reqwest::StatusCode::OK)
                        }
                    })
                    .buffer_unordered(4)
                    .collect()
                    .await;
            bar.finish_and_clear();
            for r in results {
                done.resent += u64::from(r?);
                done.sent += 1;
            }
            done.bytes_sent = total;
        }
        Files::Whole(parts) => {
            let held = recording["frame_count"].as_u64().unwrap_or(0);
            if held > 0 {
                // All or nothing: an earlier run's upload went through.
                done.already_stored = held;
                note(&format!(
                    "upload: recording {id} already holds its {held} frames"
                ));
            } else {
                let mut form = reqwest::multipart::Form::new();
                let mut total = 0;
                let mut contents = Vec::new();
                for (_, path) in parts {
                    let bytes = read(path).await?;
                    total += bytes.len() as u64;
                    contents.push(bytes);
                }
                note(&format!(
                    "upload: recording {id}, sending the {} ({total} bytes)",
                    source.what
                ));
                let bar = bytes_bar(bars, total, "upload");
                for ((part, path), bytes) in parts.iter().zip(contents) {
                    let file_name = path
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    let len = bytes.len() as u64;
                    form = form.part(
                        *part,
                        reqwest::multipart::Part::stream_with_length(
                            body(bytes, limiter.clone(), bar.clone()),
                            len,
                        )
                        .file_name(file_name),
                    );
                }
                let added = api
                    .json(
                        api.request(Method::POST, &format!("/v1/recordings/{id}/frames"))
                            .multipart(form),
                        &format!("uploading {}", options.source.display()),
                    )
                    .await?;
                bar.finish_and_clear();
                done.sent = added["added"].as_u64().unwrap_or(0);
                done.bytes_sent = total;
            }
        }
    }
    let sealed = api
        .json(
            api.request(Method::POST, &format!("/v1/recordings/{id}/seal")),
            "sealing the recording",
        )
        .await?;
    done.frames = sealed["frame_count"].as_u64().unwrap_or(0);
    done.warnings = sealed["warnings"].as_array().cloned().unwrap_or_default();
    note(&format!(
        "upload: recording {id} sealed, {} frames ({} sent now, {} stored before)",
        done.frames, done.sent, done.already_stored
    ));
    Ok(done)
}
