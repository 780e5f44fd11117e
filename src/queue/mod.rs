//! The worker pool over the durable queue in SQLite: claim, lease and heartbeat, the
//! sweeper that requeues jobs of dead workers, retries with backoff, cancellation, and
//! the drain on shutdown. Each running job's CPU work runs on the blocking pool (and
//! rayon's), never on the async runtime's threads.

mod admission;
mod attempt;

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{Notify, broadcast};
use tokio_util::sync::CancellationToken;

use crate::config::JobsConfig;
use crate::ingest::Limits;
use crate::job::JobLimits;
use crate::models::Registry;
use crate::store::{JobRow, JobState, Store, StoreError};

pub use admission::{Prepared, Refusal, no_recording};
use attempt::{Stop, StopFlag};

/// How often a running job's progress is written (and its lease renewed when due).
const PROGRESS_INTERVAL: Duration = Duration::from_millis(250);
/// How long an idle worker sleeps before looking at the queue again (posting a job
/// wakes it at once, and so does another process's on a backend that announces changes;
/// this catches jobs whose backoff ended, and other processes' jobs on SQLite).
const IDLE_POLL: Duration = Duration::from_secs(1);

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

    /// Cancels a job (see [`crate::store::JobStore::request_cancel`]); a job running here
    /// stops at once.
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
        let feed = {
            let queue = self.clone();
            let stop = stop.clone();
            tokio::spawn(async move { queue.follow_other_processes(stop).await })
        };
        stop.cancelled().await;
        *self.shutdown_at.lock().unwrap_or_else(|e| e.into_inner()) = Some(Instant::now());
        self.wake.notify_waiters();
        for w in workers {
            let _ = w.await;
        }
        let _ = sweeper.await;
        let _ = feed.await;
    }

    /// Passes on the changes other processes commit, where the backend announces them:
    /// a queued job wakes an idle worker, any change wakes the job's event streams.
    async fn follow_other_processes(&self, stop: CancellationToken) {
        let mut feed = match self.store.job_changes().await {
            Ok(Some(feed)) => feed,
            Ok(None) => return,
            Err(e) => {
                tracing::warn!("no feed of job changes (polling instead): {e}");
                return;
            }
        };
        loop {
            let change = tokio::select! {
                _ = stop.cancelled() => return,
                change = feed.recv() => change,
            };
            let Some(change) = change else { return };
            self.changed(&change.id);
            if change.state == JobState::Queued {
                self.wake.notify_one();
            }
        }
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
}
