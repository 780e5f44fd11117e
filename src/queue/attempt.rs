//! One attempt at a claimed job: the run on the blocking pool with heartbeats, stop
//! flags for cancel, shutdown and a lost lease, and how it ended, recorded.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::{PROGRESS_INTERVAL, Prepared, Queue, Refusal};
use crate::error_code::ErrorCode;
use crate::ingest::FrameError;
use crate::job::JobSpec;
use crate::objects::ObjectError;
use crate::pipeline::{self, Observer, PipelineError};
use crate::report::Documents;
use crate::store::{JobRow, JobState, Lease, Progress, StoreError};

/// Why a running job is being stopped; the first reason set wins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub(super) enum Stop {
    None = 0,
    /// Someone asked to cancel it.
    Cancel = 1,
    /// The process is shutting down and the grace period is over.
    Shutdown = 2,
    /// The lease is no longer ours (swept after a stall): write nothing.
    LeaseLost = 3,
}

pub(super) struct StopFlag(AtomicU8);

impl StopFlag {
    pub(super) fn new(initial: Stop) -> Self {
        Self(AtomicU8::new(initial as u8))
    }
    pub(super) fn set(&self, why: Stop) {
        let _ = self
            .0
            .compare_exchange(0, why as u8, Ordering::SeqCst, Ordering::SeqCst);
    }
    pub(super) fn get(&self) -> Stop {
        match self.0.load(Ordering::SeqCst) {
            1 => Stop::Cancel,
            2 => Stop::Shutdown,
            3 => Stop::LeaseLost,
            _ => Stop::None,
        }
    }
}

/// The pipeline's progress and cancellation, bridged to the worker.
pub(super) struct JobObserver {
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
    pub(super) fn snapshot(&self) -> Progress {
        self.progress
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

/// How one attempt ended, as the queue records it.
pub(super) enum Outcome {
    Succeeded(Box<Documents>),
    Cancelled,
    /// Bad input: failed at once, no retry.
    Invalid {
        code: ErrorCode,
        detail: String,
    },
    /// May pass on another attempt.
    Transient {
        code: ErrorCode,
        detail: String,
    },
    /// Stopped for shutdown: back to the queue, attempt not counted.
    Released,
    /// Our lease was taken away: someone else owns the job now.
    Lost,
}

impl Queue {
    /// One attempt at a claimed job, with heartbeats while it runs. Returns how it
    /// ended and the progress it had made.
    pub(super) async fn attempt(&self, row: JobRow, worker: &str) -> (Outcome, Progress) {
        let before = Progress {
            stage: "starting".into(),
            done: 0,
            total: row.progress_total as u64,
        };
        let spec: JobSpec = match serde_json::from_str(&row.spec) {
            Ok(s) => s,
            Err(e) => {
                let detail = format!("the stored spec cannot be read: {e}");
                let code = ErrorCode::InvalidJobSpec;
                return (Outcome::Invalid { code, detail }, before);
            }
        };
        let lease_ms = (self.config.lease_secs * 1000.0) as i64;
        let renew_every = Duration::from_secs_f64(self.config.lease_secs / 4.0);
        // The checks and the reads before the run can outlast a lease on a loaded node
        // (three workers' first jobs on two cores, a 3 s lease: each ran out before its
        // run began, and every job was run twice): the lease is renewed meanwhile.
        let preparing = self.prepare(&spec, false);
        let mut preparing = std::pin::pin!(preparing);
        let prepared = loop {
            tokio::select! {
                prepared = &mut preparing => break prepared,
                _ = tokio::time::sleep(renew_every) => {}
            }
            match self
                .store
                .heartbeat(&row.id, worker, lease_ms, &before)
                .await
            {
                // A cancel is seen at the run's first heartbeat.
                Ok(Lease::Held { .. }) => {}
                Ok(Lease::Lost) => return (Outcome::Lost, before),
                // The lease runs on; the next renewal tries again.
                Err(e) => tracing::warn!(job = %row.id, "heartbeat: {e}"),
            }
        };
        let prepared = match prepared {
            Ok(p) => p,
            Err(Refusal::Spec(e)) => {
                let detail = e.to_string();
                let code = ErrorCode::InvalidJobSpec;
                return (Outcome::Invalid { code, detail }, before);
            }
            // The stored bytes are not those indexed: no retry brings them back.
            Err(Refusal::Store(StoreError::Objects(
                e @ (ObjectError::Corrupt { .. } | ObjectError::Missing(_)),
            ))) => {
                let detail = e.to_string();
                let code = ErrorCode::FrameCorrupt;
                return (Outcome::Invalid { code, detail }, before);
            }
            Err(e) => {
                let detail = e.to_string();
                let code = match e {
                    Refusal::EdgeModel(_) => ErrorCode::EdgeModelUnavailable,
                    Refusal::Store(StoreError::Objects(_)) => ErrorCode::StorageUnavailable,
                    _ => ErrorCode::InternalError,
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
            pipeline::run_job(&job, &source, model.as_ref(), run_observer.as_ref())
                .map(|finished| finished.documents)
        });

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
            (Ok(Ok(documents)), _) => Outcome::Succeeded(Box::new(documents)),
            (Ok(Err(PipelineError::Cancelled)), Stop::Shutdown) => Outcome::Released,
            (Ok(Err(PipelineError::Cancelled)), _) => Outcome::Cancelled,
            (Ok(Err(e)), _) => classify(e),
            (Err(panic), _) => Outcome::Transient {
                code: ErrorCode::InternalError,
                detail: format!("the job's worker failed: {panic}"),
            },
        };
        (outcome, observer.snapshot())
    }

    /// Writes how an attempt ended.
    pub(super) async fn record(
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
                        Some((*code, detail)),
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
                            Some((*code, &format!("after {attempts} attempt(s): {detail}"))),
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
                            Some((*code, detail)),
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

    pub(super) async fn finish_cancelled_if_asked(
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

pub(super) fn classify(e: PipelineError) -> Outcome {
    let detail = e.to_string();
    match e {
        PipelineError::Frame(FrameError::Undecodable { .. }) => Outcome::Invalid {
            code: ErrorCode::FrameUndecodable,
            detail,
        },
        PipelineError::Roi { .. } => Outcome::Invalid {
            code: ErrorCode::RoiRejected,
            detail,
        },
        PipelineError::Frame(FrameError::Unreadable { .. }) => Outcome::Transient {
            code: ErrorCode::FrameUnreadable,
            detail,
        },
        PipelineError::Edges(_) => Outcome::Transient {
            code: ErrorCode::EdgeModelFailed,
            detail,
        },
        PipelineError::Documents(_) => Outcome::Transient {
            code: ErrorCode::InternalError,
            detail,
        },
        PipelineError::Cancelled => Outcome::Cancelled,
    }
}
