//! The worker pool over the durable queue in SQLite: claim, lease and heartbeat, the
//! sweeper that requeues jobs of dead workers, retries with backoff, cancellation, and
//! the drain on shutdown. Each running job's CPU work runs on the blocking pool (and
//! rayon's), never on the async runtime's threads.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{Notify, broadcast};
use tokio_util::sync::CancellationToken;

use crate::config::{JobsConfig, Limits};
use crate::job::{Job, JobLimits, JobSpec, Recording, SpecError};
use crate::modal::{self, ModalSpec};
use crate::pipeline::{self, FolderSource, Observer, PipelineError};
use crate::store::{
    JobRow, JobState, Lease, ModalDocuments, Progress, RecordingState, ResultDocuments, Store,
    StoreError, StoredPreview,
};
use crate::vision::edges::{EdgeError, EdgeModel, Registry};

/// How often a running job's progress is written (and its lease renewed when due).
const PROGRESS_INTERVAL: Duration = Duration::from_millis(250);
/// How long an idle worker sleeps before looking at the queue again (posting a job
/// wakes it at once; this catches jobs whose backoff ended and other processes' jobs).
const IDLE_POLL: Duration = Duration::from_secs(1);

/// The modal stage over a job's displacements, as the documents the store keeps.
pub fn modal_documents(
    spec: &ModalSpec,
    displacements: &pipeline::Displacements,
) -> serde_json::Result<ModalDocuments> {
    documents(&modal::analyse(spec, displacements))
}

/// The modal stage's results as the documents the store keeps.
pub fn documents(results: &modal::ModalResults) -> serde_json::Result<ModalDocuments> {
    Ok(ModalDocuments {
        spectra: serde_json::to_string(&results.spectra)?,
        frequencies: serde_json::to_string(&results.frequencies)?,
        report: serde_json::to_string(&results.report)?,
    })
}

/// The refusal of a spec whose `recording_id` names no recording.
pub fn no_recording(id: &str) -> SpecError {
    SpecError {
        field: "recording_id".into(),
        reason: format!("no recording {id:?}"),
    }
}

/// Why a job refused to be prepared.
#[derive(Debug, thiserror::Error)]
pub enum Refusal {
    #[error(transparent)]
    Spec(#[from] SpecError),
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The job's edge model cannot be had here (see [`EdgeError::Unavailable`]).
    #[error("{0}")]
    EdgeModel(String),
    #[error("{0}")]
    Internal(String),
}

/// A job ready to run: validated against its recording, with its frames and model.
pub struct Prepared {
    pub job: Job,
    pub source: FolderSource,
    pub model: Arc<dyn EdgeModel>,
    pub recording_id: String,
}

/// Why a running job is being stopped; the first reason set wins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
enum Stop {
    None = 0,
    /// Someone asked to cancel it.
    Cancel = 1,
    /// The process is shutting down and the grace period is over.
    Shutdown = 2,
    /// The lease is no longer ours (swept after a stall): write nothing.
    LeaseLost = 3,
}

struct StopFlag(AtomicU8);

impl StopFlag {
    fn new(initial: Stop) -> Self {
        Self(AtomicU8::new(initial as u8))
    }
    fn set(&self, why: Stop) {
        let _ = self
            .0
            .compare_exchange(0, why as u8, Ordering::SeqCst, Ordering::SeqCst);
    }
    fn get(&self) -> Stop {
        match self.0.load(Ordering::SeqCst) {
            1 => Stop::Cancel,
            2 => Stop::Shutdown,
            3 => Stop::LeaseLost,
            _ => Stop::None,
        }
    }
}

/// The pipeline's progress and cancellation, bridged to the worker.
struct JobObserver {
    progress: Mutex<Progress>,
    stop: Arc<StopFlag>,
}

impl Observer for JobObserver {
    fn progress(&self, stage: &str, done: usize, total: usize) {
        let mut p = self.progress.lock().unwrap_or_else(|e| e.into_inner());
        p.stage.clear();
        p.stage.push_str(stage);
        p.done = done as u64;
        p.total = total as u64;
    }
    fn cancelled(&self) -> bool {
        self.stop.get() != Stop::None
    }
}

impl JobObserver {
    fn snapshot(&self) -> Progress {
        self.progress
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

/// How one attempt ended, as the queue records it.
enum Outcome {
    Succeeded(Box<ResultDocuments>),
    Cancelled,
    /// Bad input: failed at once, no retry.
    Invalid {
        code: &'static str,
        detail: String,
    },
    /// May pass on another attempt.
    Transient {
        code: &'static str,
        detail: String,
    },
    /// Stopped for shutdown: back to the queue, attempt not counted.
    Released,
    /// Our lease was taken away: someone else owns the job now.
    Lost,
}

pub struct Queue {
    store: Store,
    config: JobsConfig,
    limits: Limits,
    models: Arc<Registry>,
    wake: Notify,
    events: broadcast::Sender<String>,
    running: Mutex<HashMap<String, Arc<StopFlag>>>,
    /// Set when shutdown begins: running jobs may go on until then + grace.
    shutdown_at: Mutex<Option<Instant>>,
    process: String,
}

impl Queue {
    pub fn new(store: Store, config: JobsConfig, limits: Limits, models: Arc<Registry>) -> Self {
        let process = uuid::Uuid::now_v7().simple().to_string();
        Self {
            store,
            config,
            limits,
            models,
            wake: Notify::new(),
            events: broadcast::channel(1024).0,
            running: Mutex::default(),
            shutdown_at: Mutex::default(),
            process: format!("{}-{}", std::process::id(), &process[process.len() - 8..]),
        }
    }

    pub fn models(&self) -> &Registry {
        &self.models
    }

    pub fn job_limits(&self) -> JobLimits {
        JobLimits {
            max_particles: self.config.max_particles,
            max_rois: self.config.max_rois,
            max_bands: self.config.max_bands,
            ..JobLimits::default()
        }
    }

    /// Job ids whose state or progress changed (a hint: readers look at the store).
    pub fn subscribe(&self) -> broadcast::Receiver<String> {
        self.events.subscribe()
    }

    fn changed(&self, id: &str) {
        let _ = self.events.send(id.to_owned());
    }

    /// A job was queued: wake an idle worker.
    pub fn queued(&self, id: &str) {
        self.changed(id);
        self.wake.notify_one();
    }

    /// Cancels a job (see [`Store::request_cancel`]); a job running here stops at once.
    pub async fn cancel(&self, id: &str) -> Result<JobRow, StoreError> {
        let row = self.store.request_cancel(id).await?;
        if let Some(flag) = self.running_flag(id) {
            flag.set(Stop::Cancel);
        }
        self.changed(id);
        Ok(row)
    }

    fn running_flag(&self, id: &str) -> Option<Arc<StopFlag>> {
        self.running
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(id)
            .cloned()
    }

    /// Validates `spec` against its recording, the edge models and the limits; with
    /// `preflight`, also checks the ROIs on the first frame's edges.
    pub async fn prepare(&self, spec: &JobSpec, preflight: bool) -> Result<Prepared, Refusal> {
        let result = self.check(spec, preflight).await;
        // A recording deleted while its job is checked: its frames vanish under the
        // checks, which then fail as reads, not as the spec. It reads as any recording
        // that is not there.
        if let Err(Refusal::Internal(_) | Refusal::Store(_)) = &result
            && let Some(id) = &spec.recording_id
            && matches!(
                self.store.recording(id).await,
                Err(StoreError::RecordingNotFound(_))
            )
        {
            return Err(no_recording(id).into());
        }
        result
    }

    async fn check(&self, spec: &JobSpec, preflight: bool) -> Result<Prepared, Refusal> {
        let reject = |reason: String| SpecError {
            field: "recording_id".into(),
            reason,
        };
        let recording_id = spec
            .recording_id
            .clone()
            .ok_or_else(|| reject("required".into()))?;
        let rec = match self.store.recording(&recording_id).await {
            Ok(r) => r,
            Err(StoreError::RecordingNotFound(_)) => return Err(no_recording(&recording_id).into()),
            Err(e) => return Err(e.into()),
        };
        if rec.state() != RecordingState::Sealed {
            return Err(reject(format!(
                "recording {recording_id:?} is not sealed; seal it once all frames are uploaded"
            ))
            .into());
        }
        let recording = Recording {
            width: rec.width.unwrap_or(0) as u32,
            height: rec.height.unwrap_or(0) as u32,
            fps: rec.fps,
            frame_count: rec.frame_count as usize,
        };
        let job = Job::parse(
            spec,
            recording,
            |m| self.models.contains(m),
            &self.job_limits(),
        )?;
        let frames = self.store.frame_files(&recording_id).await?;
        let depth = frames.first().map_or(16, |f| f.1);
        let mut source =
            FolderSource::from_files(frames.into_iter().map(|f| f.0).collect(), self.limits);
        if depth > 8 {
            source.bit_depth16 = depth;
        }
        let models = self.models.clone();
        let name = job.edge_model.clone();
        let checked = tokio::task::spawn_blocking(move || {
            let model = models.get(&name)?;
            if preflight {
                pipeline::preflight(&job, &source, model.as_ref())?;
            }
            Ok::<_, PipelineError>((job, source, model))
        })
        .await
        .map_err(|e| Refusal::Internal(e.to_string()))?;
        match checked {
            Ok((job, source, model)) => Ok(Prepared {
                job,
                source,
                model,
                recording_id,
            }),
            Err(PipelineError::Roi { index, message }) => Err(SpecError {
                field: format!("rois[{index}]"),
                reason: message,
            }
            .into()),
            Err(PipelineError::Frame { index, reason }) => Err(SpecError {
                field: "recording_id".into(),
                reason: format!("frame {index} cannot be decoded: {reason}"),
            }
            .into()),
            Err(PipelineError::Edges(e @ EdgeError::Unavailable { .. })) => {
                Err(Refusal::EdgeModel(e.to_string()))
            }
            Err(e) => Err(Refusal::Internal(e.to_string())),
        }
    }

    /// Runs the workers and the sweeper until `stop` fires, then drains: no more claims,
    /// running jobs finish within the grace period or are released back to the queue.
    pub async fn run(self: Arc<Self>, stop: CancellationToken) {
        let workers: Vec<_> = (0..self.config.workers)
            .map(|n| {
                let queue = self.clone();
                let stop = stop.clone();
                tokio::spawn(async move { queue.worker(n, stop).await })
            })
            .collect();
        let sweeper = {
            let queue = self.clone();
            let stop = stop.clone();
            tokio::spawn(async move { queue.sweeper(stop).await })
        };
        stop.cancelled().await;
        *self.shutdown_at.lock().unwrap_or_else(|e| e.into_inner()) = Some(Instant::now());
        self.wake.notify_waiters();
        for w in workers {
            let _ = w.await;
        }
        let _ = sweeper.await;
    }

    async fn sweeper(&self, stop: CancellationToken) {
        let every = Duration::from_secs_f64((self.config.lease_secs / 2.0).clamp(0.1, 5.0));
        loop {
            match self.store.sweep_expired_leases().await {
                Ok(swept) => {
                    for s in &swept {
                        tracing::warn!(job = %s.id, "lease expired; job is now {}", s.state.as_str());
                        self.changed(&s.id);
                    }
                    if swept.iter().any(|s| s.state == JobState::Queued) {
                        self.wake.notify_waiters();
                    }
                }
                Err(e) => tracing::error!("sweeping expired leases: {e}"),
            }
            tokio::select! {
                _ = stop.cancelled() => return,
                _ = tokio::time::sleep(every) => {}
            }
        }
    }

    async fn worker(&self, n: usize, stop: CancellationToken) {
        let worker = format!("{}-w{n}", self.process);
        let lease_ms = (self.config.lease_secs * 1000.0) as i64;
        while !stop.is_cancelled() {
            match self.store.claim_job(&worker, lease_ms).await {
                Ok(Some(row)) => {
                    tracing::info!(job = %row.id, attempt = row.attempts, %worker, "job claimed");
                    self.changed(&row.id);
                    let id = row.id.clone();
                    let attempts = (row.attempts, row.max_attempts);
                    let (outcome, progress) = self.attempt(row, &worker).await;
                    self.record(&id, &worker, attempts, outcome, progress).await;
                    self.changed(&id);
                }
                Ok(None) => {
                    tokio::select! {
                        _ = stop.cancelled() => {}
                        _ = self.wake.notified() => {}
                        _ = tokio::time::sleep(IDLE_POLL) => {}
                    }
                }
                Err(e) => {
                    tracing::error!(%worker, "claiming a job: {e}");
                    tokio::time::sleep(IDLE_POLL).await;
                }
            }
        }
    }

    /// One attempt at a claimed job, with heartbeats while it runs. Returns how it
    /// ended and the progress it had made.
    async fn attempt(&self, row: JobRow, worker: &str) -> (Outcome, Progress) {
        let before = Progress {
            stage: "starting".into(),
            done: 0,
            total: row.progress_total as u64,
        };
        let spec: JobSpec = match serde_json::from_str(&row.spec) {
            Ok(s) => s,
            Err(e) => {
                let detail = format!("the stored spec cannot be read: {e}");
                let code = "invalid_job_spec";
                return (Outcome::Invalid { code, detail }, before);
            }
        };
        let prepared = match self.prepare(&spec, false).await {
            Ok(p) => p,
            Err(Refusal::Spec(e)) => {
                let detail = e.to_string();
                let code = "invalid_job_spec";
                return (Outcome::Invalid { code, detail }, before);
            }
            Err(e) => {
                let detail = e.to_string();
                let code = if matches!(e, Refusal::EdgeModel(_)) {
                    "edge_model_unavailable"
                } else {
                    "internal_error"
                };
                return (Outcome::Transient { code, detail }, before);
            }
        };
        let stop = Arc::new(StopFlag::new(if row.cancel_requested {
            Stop::Cancel
        } else {
            Stop::None
        }));
        self.running
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(row.id.clone(), stop.clone());
        let total = prepared.job.frame_count as u64;
        let observer = Arc::new(JobObserver {
            progress: Mutex::new(Progress {
                stage: "starting".into(),
                done: 0,
                total,
            }),
            stop: stop.clone(),
        });
        let run_observer = observer.clone();
        let mut handle = tokio::task::spawn_blocking(move || {
            let Prepared {
                job, source, model, ..
            } = prepared;
            let pipeline::Output {
                displacements,
                previews,
            } = pipeline::run(&job, &source, model.as_ref(), run_observer.as_ref())?;
            let frames = job.frame_count;
            run_observer.progress("modal", frames, frames);
            let documents = (|| {
                Ok::<_, serde_json::Error>(ResultDocuments {
                    displacements: serde_json::to_string(&displacements)?,
                    modal: modal_documents(&job.modal, &displacements)?,
                    previews: previews
                        .into_iter()
                        .map(|p| StoredPreview {
                            band: p.band,
                            roi: p.roi,
                            frames: p.frames,
                            png: p.png,
                        })
                        .collect(),
                })
            })();
            Ok(documents)
        });

        let lease_ms = (self.config.lease_secs * 1000.0) as i64;
        let renew_every = Duration::from_secs_f64(self.config.lease_secs / 4.0);
        let grace = Duration::from_secs_f64(self.config.shutdown_grace_secs);
        let mut last_written: Option<(Progress, Instant)> = None;
        let mut ticker = tokio::time::interval(PROGRESS_INTERVAL);
        let result = loop {
            tokio::select! {
                result = &mut handle => break result,
                _ = ticker.tick() => {}
            }
            let progress = observer.snapshot();
            let due = last_written
                .as_ref()
                .is_none_or(|(p, at)| *p != progress || at.elapsed() >= renew_every);
            if due {
                match self
                    .store
                    .heartbeat(&row.id, worker, lease_ms, &progress)
                    .await
                {
                    Ok(Lease::Held { cancel_requested }) => {
                        if cancel_requested {
                            stop.set(Stop::Cancel);
                        }
                        last_written = Some((progress, Instant::now()));
                        self.changed(&row.id);
                    }
                    Ok(Lease::Lost) => stop.set(Stop::LeaseLost),
                    // The lease runs on; the next tick tries again.
                    Err(e) => tracing::warn!(job = %row.id, "heartbeat: {e}"),
                }
            }
            let shutdown_at = *self.shutdown_at.lock().unwrap_or_else(|e| e.into_inner());
            if shutdown_at.is_some_and(|t| t.elapsed() >= grace) {
                stop.set(Stop::Shutdown);
            }
        };
        self.running
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&row.id);

        let outcome = match (result, stop.get()) {
            (_, Stop::LeaseLost) => Outcome::Lost,
            (Ok(Ok(documents)), _) => match documents {
                Ok(documents) => Outcome::Succeeded(Box::new(documents)),
                Err(e) => Outcome::Transient {
                    code: "internal_error",
                    detail: e.to_string(),
                },
            },
            (Ok(Err(PipelineError::Cancelled)), Stop::Shutdown) => Outcome::Released,
            (Ok(Err(PipelineError::Cancelled)), _) => Outcome::Cancelled,
            (Ok(Err(e)), _) => classify(e),
            (Err(panic), _) => Outcome::Transient {
                code: "internal_error",
                detail: format!("the job's worker failed: {panic}"),
            },
        };
        (outcome, observer.snapshot())
    }

    /// Writes how an attempt ended.
    async fn record(
        &self,
        id: &str,
        worker: &str,
        (attempts, max): (i64, i64),
        outcome: Outcome,
        progress: Progress,
    ) {
        let with_stage = |stage: &str| Progress {
            stage: stage.into(),
            ..progress.clone()
        };
        let result = match &outcome {
            Outcome::Succeeded(documents) => {
                let finished = Progress {
                    stage: "done".into(),
                    done: progress.total,
                    total: progress.total,
                };
                match self
                    .store
                    .finish_succeeded(id, worker, documents, &finished)
                    .await
                {
                    // Not ours any more, or cancelled at the last moment.
                    Ok(false) => self.finish_cancelled_if_asked(id, worker, &progress).await,
                    other => other,
                }
            }
            Outcome::Cancelled => self.finish_cancelled_if_asked(id, worker, &progress).await,
            Outcome::Invalid { code, detail } => {
                self.store
                    .finish_unsuccessful(
                        id,
                        worker,
                        JobState::Failed,
                        Some((code, detail)),
                        &with_stage("failed"),
                    )
                    .await
            }
            Outcome::Transient { code, detail } => {
                if attempts >= max {
                    self.store
                        .finish_unsuccessful(
                            id,
                            worker,
                            JobState::Failed,
                            Some((code, &format!("after {attempts} attempt(s): {detail}"))),
                            &with_stage("failed"),
                        )
                        .await
                } else {
                    let backoff = self.config.retry_backoff_secs
                        * 2f64.powi((attempts - 1).clamp(0, 20) as i32);
                    tracing::warn!(job = %id, attempt = attempts, "{code}: {detail}; retrying in {backoff:.1} s");
                    self.store
                        .requeue(
                            id,
                            worker,
                            crate::store::now_ms() + (backoff * 1000.0) as i64,
                            Some((code, detail)),
                        )
                        .await
                }
            }
            Outcome::Released => {
                tracing::info!(job = %id, "shutdown: lease released, the job goes back to the queue");
                self.store.requeue(id, worker, 0, None).await
            }
            Outcome::Lost => {
                tracing::warn!(job = %id, %worker, "lease lost while running; result dropped");
                Ok(false)
            }
        };
        if let Err(e) = result {
            // The lease will expire and the sweeper will put the job back.
            tracing::error!(job = %id, "recording the outcome of an attempt: {e}");
        }
        if matches!(outcome, Outcome::Transient { .. } | Outcome::Released) {
            self.wake.notify_waiters();
        }
    }

    async fn finish_cancelled_if_asked(
        &self,
        id: &str,
        worker: &str,
        progress: &Progress,
    ) -> Result<bool, StoreError> {
        let job = self.store.job(id).await?;
        if !job.cancel_requested {
            return Ok(false);
        }
        let progress = Progress {
            stage: "cancelled".into(),
            ..progress.clone()
        };
        self.store
            .finish_unsuccessful(id, worker, JobState::Cancelled, None, &progress)
            .await
    }
}

fn classify(e: PipelineError) -> Outcome {
    let detail = e.to_string();
    match e {
        PipelineError::Frame { .. } => Outcome::Invalid {
            code: "frame_undecodable",
            detail,
        },
        PipelineError::Roi { .. } => Outcome::Invalid {
            code: "roi_rejected",
            detail,
        },
        PipelineError::FrameRead { .. } => Outcome::Transient {
            code: "frame_unreadable",
            detail,
        },
        PipelineError::Edges(_) => Outcome::Transient {
            code: "edge_model_failed",
            detail,
        },
        PipelineError::Cancelled => Outcome::Cancelled,
    }
}
