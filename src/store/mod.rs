//! Persistence behind traits: [`RecordingStore`], [`FrameStore`], [`JobStore`],
//! [`ResultStore`] and the workers' [`JobQueue`], together a [`Backend`]. Callers hold a
//! [`Store`] (a shared `dyn Backend`) and never name the implementation: [`SqliteStore`]
//! (the default, one process) or [`PgStore`] (PostgreSQL, for several processes on one
//! database; `database.url`). What both do alike around their SQL is in `shared`; the
//! contract both keep is `tests/store.rs`, run on each.
//!
//! [`SqliteStore`] keeps a data dir: the SQLite database and
//! the frame files beside it. Layout of a data dir: `hedpf.sqlite` (WAL), `frames/<recording>/<index>.<ext>`, and
//! `tmp/` for uploads in flight (emptied at start; files are renamed out of it only once
//! complete, so no half-written frame is ever visible).

/// The columns of a [`RecordingRow`], in its order, as a literal for `concat!`.
macro_rules! recording_columns {
    () => {
        "id, name, fps, pixel_size_mm, notes, state, width, height, channels, frame_count, \
         bytes, created_at, sealed_at, warnings, lab"
    };
}

/// The columns of a [`FrameRow`].
macro_rules! frame_columns {
    () => {
        "recording_id, idx, sha256, size, width, height, bit_depth, channels, format, file"
    };
}

/// The columns of a [`JobRow`].
macro_rules! job_columns {
    () => {
        "id, recording_id, spec, idempotency_key, state, attempts, max_attempts, \
         not_before_ms, worker_id, lease_until_ms, heartbeat_ms, cancel_requested, \
         progress_stage, progress_done, progress_total, error_code, error_detail, \
         created_at, started_at, finished_at, method, lab"
    };
}

/// `SELECT <every recording column> FROM recordings <tail>`, as a static string (the same
/// on both backends but for the placeholders in `tail`).
macro_rules! select_recordings {
    ($tail:literal) => {
        concat!("SELECT ", recording_columns!(), " FROM recordings ", $tail)
    };
}

/// `SELECT <every frame column> FROM frames <tail>`.
macro_rules! select_frames {
    ($tail:literal) => {
        concat!("SELECT ", frame_columns!(), " FROM frames ", $tail)
    };
}

/// `SELECT <every job column> FROM jobs <tail>`.
macro_rules! select_jobs {
    ($tail:literal) => {
        concat!("SELECT ", job_columns!(), " FROM jobs ", $tail)
    };
}

mod jobs;
mod postgres;
mod recordings;
mod results;
mod shared;
mod tenants;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use tokio::sync::mpsc;

use crate::error_code::ErrorCode;
use crate::ingest::{FrameFiles, NewFrame};
use crate::report::{Documents, ModalDocuments, Preview};

pub use jobs::{JobRow, JobState, Lease, NewJob, Progress, Swept, now_ms};
pub use postgres::PgStore;
pub use recordings::{
    FrameRow, NewRecording, PutOutcome, RecordingRow, RecordingState, SourceWarning, StoreError,
};
pub use results::{ModalPart, StoredResults};
pub use tenants::{ApiKeyRow, AuditRow, DEFAULT_LAB, LabUsage, NewAudit, TenantStore};

/// Recordings: created open, filled with frames, sealed, deleted.
#[async_trait]
pub trait RecordingStore: Send + Sync {
    /// Creates an open recording with no frames; with an idempotency key already used,
    /// returns the first recording instead (`false`) when the rest of `new` equals it.
    async fn create_recording(&self, new: NewRecording)
    -> Result<(RecordingRow, bool), StoreError>;

    /// Recording `id`, or [`StoreError::RecordingNotFound`].
    async fn recording(&self, id: &str) -> Result<RecordingRow, StoreError>;

    /// Newest first, of one lab or (`None`) of all. Returns the page and the total count.
    async fn list_recordings(
        &self,
        lab: Option<&str>,
        limit: u32,
        offset: u64,
    ) -> Result<(Vec<RecordingRow>, u64), StoreError>;

    /// Seals a recording whose frames are exactly 0..n-1. Sealing twice is a no-op.
    async fn seal(&self, id: &str) -> Result<RecordingRow, StoreError>;

    /// Deletes a recording, its frame index and its files.
    async fn delete_recording(&self, id: &str) -> Result<(), StoreError>;
}

/// A recording's frames: their index rows and their files (kept in, or staged through,
/// the local [`FrameFiles`] folder).
#[async_trait]
pub trait FrameStore: Send + Sync {
    /// The folder frame files are kept in, and uploads spooled through.
    fn files(&self) -> &FrameFiles;

    /// A page of `recording`'s stored frames in index order, and how many it has.
    async fn list_frames(
        &self,
        recording: &str,
        limit: u32,
        offset: u64,
    ) -> Result<(Vec<FrameRow>, u64), StoreError>;

    /// Frame `index` of `recording`'s index.
    async fn frame(&self, recording: &str, index: u64) -> Result<FrameRow, StoreError>;

    /// Stores one frame at `index`. Same bytes again is a no-op; different bytes conflict.
    async fn put_frame(
        &self,
        recording: &str,
        index: u64,
        frame: NewFrame,
        max_frames: u64,
    ) -> Result<PutOutcome, StoreError>;

    /// The sha256 of frame `index` if one is stored (for retries that need no decoding).
    async fn existing_sha(&self, recording: &str, index: u64)
    -> Result<Option<String>, StoreError>;

    /// Appends `frames` after the highest stored index, all or nothing, and adds
    /// `warnings` (those not already there) to the recording in the same transaction.
    /// Returns (added, frame_count).
    async fn append_frames(
        &self,
        recording: &str,
        frames: Vec<NewFrame>,
        max_frames: u64,
        warnings: &[SourceWarning],
    ) -> Result<(u64, u64), StoreError>;

    /// Every frame row of `recording`, in index order (its files are read through
    /// [`FrameStore::files`]).
    async fn frame_files(&self, recording: &str) -> Result<Vec<FrameRow>, StoreError>;
}

/// Jobs as the API sees them: submitted, listed, read, cancelled.
#[async_trait]
pub trait JobStore: Send + Sync {
    /// Inserts a queued job. With an idempotency key already used, returns the job that
    /// key made (and `false`), provided the spec is the same.
    async fn create_job(&self, new: NewJob) -> Result<(JobRow, bool), StoreError>;

    /// Job `id`, or [`StoreError::JobNotFound`].
    async fn job(&self, id: &str) -> Result<JobRow, StoreError>;

    /// Newest first, optionally of one lab, in one state and of one recording. Returns
    /// the page and the total count.
    async fn list_jobs(
        &self,
        lab: Option<&str>,
        state: Option<JobState>,
        recording: Option<&str>,
        limit: u32,
        offset: u64,
    ) -> Result<(Vec<JobRow>, u64), StoreError>;

    /// Cancels a job: a queued one at once, a running one by flagging it for its worker
    /// (which stops at the next frame). Cancelling a cancelled job is a no-op.
    async fn request_cancel(&self, id: &str) -> Result<JobRow, StoreError>;

    /// Jobs of a recording that are queued or running.
    async fn active_jobs_of(&self, recording: &str) -> Result<u64, StoreError>;
}

/// The durable queue the workers share: claim a job, renew its lease, finish it
/// (succeeded, failed or cancelled), requeue it for a retry, and sweep the jobs whose
/// worker stopped renewing.
#[async_trait]
pub trait JobQueue: Send + Sync {
    /// Claims the oldest claimable queued job for `worker` under a lease of `lease_ms`.
    async fn claim_job(&self, worker: &str, lease_ms: i64) -> Result<Option<JobRow>, StoreError>;

    /// Extends `worker`'s lease on `id` and records its progress.
    async fn heartbeat(
        &self,
        id: &str,
        worker: &str,
        lease_ms: i64,
        progress: &Progress,
    ) -> Result<Lease, StoreError>;

    /// Stores the results and moves the job to succeeded, in one transaction. Returns
    /// false (writing nothing) if the lease is no longer held or a cancel was asked for.
    async fn finish_succeeded(
        &self,
        id: &str,
        worker: &str,
        results: &Documents,
        progress: &Progress,
    ) -> Result<bool, StoreError>;

    /// Ends a running job of `worker`'s in `state` (failed or cancelled).
    async fn finish_unsuccessful(
        &self,
        id: &str,
        worker: &str,
        state: JobState,
        error: Option<(ErrorCode, &str)>,
        progress: &Progress,
    ) -> Result<bool, StoreError>;

    /// Puts a running job of `worker`'s back in the queue: after a transient failure
    /// (`error` kept for people, claimable from `not_before_ms`), or released at shutdown
    /// (`error` none; the attempt is not counted).
    async fn requeue(
        &self,
        id: &str,
        worker: &str,
        not_before_ms: i64,
        error: Option<(ErrorCode, &str)>,
    ) -> Result<bool, StoreError>;

    /// Requeues running jobs whose lease ran out (their worker died), or fails them when
    /// they have used all their attempts, or cancels them when a cancel was asked for.
    async fn sweep_expired_leases(&self) -> Result<Vec<Swept>, StoreError>;
}

/// A succeeded job's stored documents.
#[async_trait]
pub trait ResultStore: Send + Sync {
    /// The stored displacements document of a succeeded job (alone: the spectra beside
    /// it are far larger).
    async fn displacements(&self, id: &str) -> Result<String, StoreError>;

    /// A succeeded job's preview strip for `band` and `roi` (its first ROI's without one);
    /// `None` where it has none.
    async fn preview(
        &self,
        id: &str,
        band: u32,
        roi: Option<&str>,
    ) -> Result<Option<Preview>, StoreError>;

    /// One modal document of a succeeded job, as stored; `None` for a job that succeeded
    /// before they were kept.
    async fn modal_document(&self, id: &str, part: ModalPart)
    -> Result<Option<String>, StoreError>;

    /// A succeeded job's stored documents, and its spec. The modal documents are empty
    /// for a job that succeeded before they were kept (see [`ResultStore::keep_modal`]).
    async fn results(&self, id: &str) -> Result<StoredResults, StoreError>;

    /// Keeps modal documents computed after the fact for a job that has none; a job
    /// that has them keeps its own.
    async fn keep_modal(&self, id: &str, modal: &ModalDocuments) -> Result<(), StoreError>;
}
/// Everything the service keeps, in one backend.
#[async_trait]
pub trait Backend:
    RecordingStore + FrameStore + JobStore + JobQueue + ResultStore + TenantStore
{
    /// The backend's own consistency check (`ok` when sound), for tests and the
    /// readiness probe.
    async fn integrity_check(&self) -> Result<String, StoreError>;

    /// Closes its connections; the calls after this fail.
    async fn close(&self);

    /// A feed of the job changes that any process commits on this backend, where it has
    /// one (PostgreSQL: LISTEN/NOTIFY). They are hints, which may be dropped (a full
    /// feed, a lost connection): readers look at the store, and poll as well. SQLite has
    /// none, as its one process's queue sees its own changes.
    async fn job_changes(&self) -> Result<Option<mpsc::Receiver<JobChange>>, StoreError> {
        Ok(None)
    }
}

/// A job's row changed: its id and its state now.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JobChange {
    pub id: String,
    pub state: JobState,
}

/// The backend the service runs on, shared by the API and the workers.
pub type Store = Arc<dyn Backend>;

/// One data dir: database pool plus frame files.
#[derive(Clone)]
pub struct SqliteStore {
    pool: SqlitePool,
    files: FrameFiles,
    /// Serialises the short check-and-commit step of frame writes, so that the
    /// "same recording shape" and "index free" checks cannot race.
    commit_lock: std::sync::Arc<tokio::sync::Mutex<()>>,
    crash_after_rename: bool,
}

impl SqliteStore {
    /// Opens (creating if needed) the data dir and applies pending migrations.
    pub async fn open(data_dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(data_dir)?;
        Self::open_with(data_dir, FrameFiles::open(data_dir)?).await
    }

    /// As [`SqliteStore::open`], with the frame files `files` (of `data_dir`, or an
    /// object store's).
    pub async fn open_with(data_dir: &Path, files: FrameFiles) -> anyhow::Result<Self> {
        std::fs::create_dir_all(data_dir)?;
        let db_path: PathBuf = data_dir.join("hedpf.sqlite");
        let options = SqliteConnectOptions::from_str(&format!("sqlite://{}", db_path.display()))?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(8)
            .connect_with(options)
            .await?;
        sqlx::migrate!("./migrations/sqlite").run(&pool).await?;
        let store = Self {
            pool,
            files,
            commit_lock: Default::default(),
            crash_after_rename: false,
        };
        store.remove_orphan_files().await?;
        Ok(store)
    }

    /// Test hook: abort the process after an upload's files are renamed into `frames/`
    /// and before the transaction that indexes them commits (the crash window that
    /// [`SqliteStore::remove_orphan_files`] cleans up after).
    #[doc(hidden)]
    pub fn crash_after_rename(&mut self, crash: bool) {
        self.crash_after_rename = crash;
    }

    /// Removes every file under `frames/` that no frame row references, and the folders
    /// of recordings that no longer exist. A process stopped between moving an upload's
    /// files into place and committing their rows leaves such files; run at start,
    /// before any request is served. Returns how many files were removed.
    pub async fn remove_orphan_files(&self) -> anyhow::Result<u64> {
        let referenced = sqlx::query_as("SELECT file FROM frames")
            .fetch_all(&self.pool)
            .await?;
        shared::remove_orphans(&self.files, referenced).await
    }
}

tenants::tenant_store!(SqliteStore);

#[async_trait]
impl Backend for SqliteStore {
    /// `PRAGMA integrity_check`.
    async fn integrity_check(&self) -> Result<String, StoreError> {
        let (result,): (String,) = sqlx::query_as("PRAGMA integrity_check")
            .fetch_one(&self.pool)
            .await?;
        Ok(result)
    }

    async fn close(&self) {
        self.pool.close().await;
    }
}
