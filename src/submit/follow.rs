//! The job: posted once per spec (its Idempotency-Key is the spec's hash, so a rerun of
//! the same command follows the first job instead of making a second), then followed
//! through its event stream with a bar per stage. Ctrl-C asks whether to cancel it.

use std::io::IsTerminal;
use std::time::Duration;

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use reqwest::{Method, Response};
use serde_json::Value;

use super::source::{canonical, key_of};
use super::{Api, Failure, Options};

/// Posts `spec`; the job, whether new or made by an earlier run.
pub(super) async fn submit_job(api: &Api, spec: &Value) -> Result<Value, Failure> {
    let text = canonical(spec);
    let response = api
        .send(
            api.request(Method::POST, "/v1/jobs")
                .header("idempotency-key", key_of("job", &[text.as_bytes()]))
                .header("content-type", "application/json")
                .body(text),
            "submitting the job",
        )
        .await?;
    let replayed = response.headers().contains_key("idempotent-replayed");
    let job: Value = response
        .json()
        .await
        .map_err(|e| api.unreachable("submitting the job", e))?;
    let id = job["id"].as_str().unwrap_or_default();
    if replayed {
        eprintln!("job {id}: submitted before with this spec; following it");
    }
    Ok(job)
}

/// Server-sent events, one `(event, data)` at a time.
struct Events {
    response: Response,
    buffer: Vec<u8>,
}

impl Events {
    async fn next(&mut self) -> Result<Option<(String, Value)>, reqwest::Error> {
        loop {
            if let Some(end) = self.buffer.windows(2).position(|w| w == b"\n\n") {
                let block: Vec<u8> = self.buffer.drain(..end + 2).collect();
                let block = String::from_utf8_lossy(&block);
                let (mut event, mut data) = (String::from("message"), String::new());
                for line in block.lines() {
                    if let Some(v) = line.strip_prefix("event:") {
                        event = v.trim().to_owned();
                    } else if let Some(v) = line.strip_prefix("data:") {
                        data.push_str(v.strip_prefix(' ').unwrap_or(v));
                    }
                }
                if let Ok(value) = serde_json::from_str(&data) {
                    return Ok(Some((event, value)));
                }
                continue;
            }
            match self.response.chunk().await? {
                Some(bytes) => self.buffer.extend_from_slice(&bytes),
                None => return Ok(None),
            }
        }
    }
}

/// One bar per stage; a new stage finishes the last one's bar.
struct StageBars<'a> {
    bars: &'a MultiProgress,
    current: Option<(String, ProgressBar)>,
    id: String,
}

impl StageBars<'_> {
    fn show(&mut self, job: &Value) {
        let stage = job["progress"]["stage"].as_str().unwrap_or("?").to_owned();
        let (done, total) = (
            job["progress"]["done"].as_u64().unwrap_or(0),
            job["progress"]["total"].as_u64().unwrap_or(0),
        );
        if self.current.as_ref().is_none_or(|(s, _)| *s != stage) {
            if let Some((_, bar)) = self.current.take() {
                bar.finish();
            }
            let frames = matches!(stage.as_str(), "decode" | "edges" | "track");
            let bar = self.bars.add(if frames {
                ProgressBar::new(total)
            } else {
                ProgressBar::new_spinner()
            });
            let template = if frames {
                "{prefix:>8} [{bar:30}] {pos}/{len} frames {per_sec} (eta {eta})"
            } else {
                "{prefix:>8} {spinner} {msg}"
            };
            bar.set_style(
                ProgressStyle::with_template(template)
                    .expect("a valid template")
                    .progress_chars("=> "),
            );
            bar.set_prefix(stage.clone());
            if !frames {
                bar.set_message(match stage.as_str() {
                    "queued" => "waiting for a worker",
                    "starting" => "loading",
                    _ => "",
                });
                bar.enable_steady_tick(Duration::from_millis(120));
            }
            if !std::io::stderr().is_terminal() {
                eprintln!("job {}: {stage}", self.id);
            }
            self.current = Some((stage, bar));
        }
        if let Some((_, bar)) = &self.current {
            bar.set_position(done);
        }
    }

    fn finish(&mut self) {
        if let Some((_, bar)) = self.current.take() {
            bar.finish();
        }
    }
}

async fn open(api: &Api, id: &str) -> Result<Events, Failure> {
    let response = api
        .send(
            api.request(Method::GET, &format!("/v1/jobs/{id}/events")),
            "following the job",
        )
        .await?;
    Ok(Events {
        response,
        buffer: Vec::new(),
    })
}

async fn cancel(api: &Api, id: &str) -> Result<(), Failure> {
    match api
        .send(
            api.request(Method::POST, &format!("/v1/jobs/{id}/cancel")),
            "cancelling the job",
        )
        .await
    {
        Ok(_) => Ok(()),
        // It finished meanwhile: the stream says how.
        Err(Failure::Refused(e)) if e.contains("job_finished") => Ok(()),
        Err(e) => Err(e),
    }
}

/// Asks on the terminal whether to cancel job `id`.
async fn ask_cancel(bars: &MultiProgress, id: &str) -> bool {
    let id = id.to_owned();
    let bars = bars.clone();
    tokio::task::spawn_blocking(move || {
        bars.suspend(|| {
            eprint!("\ncancel job {id}? [y/N] ");
            let mut line = String::new();
            std::io::stdin().read_line(&mut line).ok();
            matches!(line.trim(), "y" | "Y" | "yes")
        })
    })
    .await
    .unwrap_or(false)
}

/// Follows `job` to its end: the succeeded job, or how it ended.
pub(super) async fn follow(
    api: &Api,
    options: &Options,
    job: Value,
    bars: &MultiProgress,
    mut interrupts: tokio::signal::unix::Signal,
) -> Result<Value, Failure> {
    let id = job["id"].as_str().unwrap_or_default().to_owned();
    let mut stages = StageBars {
        bars,
        current: None,
        id: id.clone(),
    };
    stages.show(&job);
    let mut events = open(api, &id).await?;
    let mut lost = 0;
    let mut cancelling = false;
    let last = loop {
        tokio::select! {
            next = events.next() => match next {
                Ok(Some((_, job))) => {
                    lost = 0;
                    stages.show(&job);
                    if matches!(job["state"].as_str(), Some("succeeded" | "failed" | "cancelled")) {
                        break job;
                    }
                }
                // The stream broke or ended early (a restart of the server): open it
                // again; its first event is where the job stands.
                Ok(None) | Err(_) => {
                    lost += 1;
                    if lost > 30 {
                        stages.finish();
                        return Err(Failure::Unreachable(format!(
                            "lost job {id}'s event stream from {}; the job goes on on the server (GET /v1/jobs/{id})",
                            options.server
                        )));
                    }
                    tokio::time::sleep(Duration::from_secs(1)).await;
                    if let Ok(again) = open(api, &id).await {
                        events = again;
                    }
                }
            },
            _ = interrupts.recv() => {
                if cancelling {
                    stages.finish();
                    return Err(Failure::Interrupted(format!("job {id}: cancel asked; not waiting for it to stop")));
                }
                let interactive = std::io::stdin().is_terminal() && std::io::stderr().is_terminal();
                let yes = options.cancel_on_interrupt || (interactive && ask_cancel(bars, &id).await);
                if yes {
                    cancel(api, &id).await?;
                    cancelling = true;
                    eprintln!("job {id}: cancel asked; it stops at its next frame");
                } else {
                    stages.finish();
                    return Err(Failure::Interrupted(format!(
                        "job {id} goes on on the server; run the same command again to follow it, or GET /v1/jobs/{id}"
                    )));
                }
            }
        }
    };
    stages.finish();
    match last["state"].as_str() {
        Some("succeeded") => Ok(last),
        Some("cancelled") => Err(Failure::Cancelled(format!("job {id} was cancelled"))),
        _ => Err(Failure::JobFailed(format!(
            "job {id} failed after {} attempt(s): {}: {}",
            last["attempts"],
            last["error"]["code"].as_str().unwrap_or("?"),
            last["error"]["detail"].as_str().unwrap_or("")
        ))),
    }
}
