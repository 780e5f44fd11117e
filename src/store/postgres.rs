//! The PostgreSQL backend: the same tables and rules as [`SqliteStore`](super::SqliteStore)
//! (migrations in `migrations/postgres/`), for several processes on one database. Where
//! SQLite serialises writers in one process (its commit lock), here a recording's writes
//! lock its row (`FOR UPDATE`; a new job `FOR SHARE`), so that a seal, a frame write, a
//! delete and a job's admission on the same recording come one after the other whichever
//! process makes them. Workers claim with `FOR UPDATE SKIP LOCKED`: two claims never
//! wait on each other and never take the same job.
//!
//! Frames are files in the local data dir, as with SQLite.

use std::path::Path;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::postgres::{PgConnectOptions, PgListener, PgPoolOptions};
use sqlx::{PgPool, Postgres, Transaction};
use tokio::sync::mpsc;

use super::shared::{self, PlacedFrame};
use super::{
    Backend, FrameRow, FrameStore, JobChange, JobQueue, JobRow, JobState, JobStore, Lease,
    ModalPart, NewJob, NewRecording, Progress, PutOutcome, RecordingRow, RecordingState,
    RecordingStore, ResultStore, SourceWarning, StoreError, StoredResults, Swept, now_ms,
};
use crate::error_code::ErrorCode;
use crate::ingest::{FrameFiles, NewFrame};
use crate::report::{Documents, ModalDocuments, Preview};

/// A PostgreSQL database (the index and the queue) and a data dir (the frame files).
#[derive(Clone)]
pub struct PgStore {
    pool: PgPool,
    files: FrameFiles,
}

impl PgStore {
    /// Connects to `url` (`postgres://…`), applies pending migrations (under sqlx's
    /// advisory lock, so processes starting together apply them once) and opens the data
    /// dir for frames.
    pub async fn open(url: &str, data_dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(data_dir)?;
        Self::open_with(url, FrameFiles::open(data_dir)?).await
    }

    /// As [`PgStore::open`], with the frame files `files` (of a data dir, or an object
    /// store's).
    pub async fn open_with(url: &str, files: FrameFiles) -> anyhow::Result<Self> {
        let options: PgConnectOptions = url
            .parse()
            .map_err(|e| anyhow::anyhow!("database.url is not a PostgreSQL URL: {e}"))?;
        tracing::info!(
            "the index and the queue are in PostgreSQL at {}:{}/{}",
            options.get_host(),
            options.get_port(),
            options.get_database().unwrap_or("(the user's database)")
        );
        let pool = PgPoolOptions::new()
            .max_connections(8)
            .acquire_timeout(Duration::from_secs(10))
            .connect_with(options)
            .await
            .map_err(|e| anyhow::anyhow!("cannot connect to PostgreSQL: {e}"))?;
        sqlx::migrate!("./migrations/postgres").run(&pool).await?;
        let store = Self { pool, files };
        store.remove_orphan_files().await?;
        Ok(store)
    }

    /// As [`SqliteStore::remove_orphan_files`](super::SqliteStore::remove_orphan_files).
    pub async fn remove_orphan_files(&self) -> anyhow::Result<u64> {
        let referenced = sqlx::query_as("SELECT file FROM frames")
            .fetch_all(&self.pool)
            .await?;
        shared::remove_orphans(&self.files, referenced).await
    }

    /// Recording `id`, its row locked for this transaction; refused when sealed.
    async fn lock_writable(
        tx: &mut Transaction<'_, Postgres>,
        id: &str,
    ) -> Result<RecordingRow, StoreError> {
        let rec = Self::lock_recording(tx, id).await?;
        if rec.state() == RecordingState::Sealed {
            return Err(StoreError::Sealed(id.to_owned()));
        }
        Ok(rec)
    }

    async fn lock_recording(
        tx: &mut Transaction<'_, Postgres>,
        id: &str,
    ) -> Result<RecordingRow, StoreError> {
        sqlx::query_as(select_recordings!("WHERE id = $1 FOR UPDATE"))
            .bind(id)
            .fetch_optional(&mut **tx)
            .await?
            .ok_or_else(|| StoreError::RecordingNotFound(id.to_owned()))
    }

    /// Checks shapes, moves the files into place and indexes them, committing `tx` (which
    /// holds the recording's row). Returns the recording's new frame count. Files moved
    /// for a batch that does not commit are removed.
    async fn commit_frames(
        &self,
        mut tx: Transaction<'_, Postgres>,
        rec: &RecordingRow,
        frames: Vec<(u64, NewFrame)>,
        warnings: &[SourceWarning],
    ) -> Result<u64, StoreError> {
        if frames.is_empty() {
            return Ok(rec.frame_count as u64);
        }
        let shape = shared::batch_shape(rec, &frames)?;
        let added_bytes: i64 = frames.iter().map(|(_, f)| f.size as i64).sum();
        let mut placed = Vec::with_capacity(frames.len());
        let result = async {
            let rows = shared::place_files(&self.files, &rec.id, frames, &mut placed).await?;
            let count = index_frames(&mut tx, rec, &rows, shape, added_bytes, warnings).await?;
            tx.commit().await?;
            Ok(count)
        }
        .await;
        if result.is_err() {
            self.files.remove_files(placed).await;
        }
        result
    }
}

/// Inserts the rows of placed frames and updates their recording's shape, size, count and
/// warnings. Returns the new frame count.
async fn index_frames(
    tx: &mut Transaction<'_, Postgres>,
    rec: &RecordingRow,
    rows: &[PlacedFrame],
    (width, height, channels): (i64, i64, i64),
    added_bytes: i64,
    warnings: &[SourceWarning],
) -> Result<u64, StoreError> {
    for row in rows {
        sqlx::query(
            "INSERT INTO frames (recording_id, idx, sha256, size, width, height, bit_depth, \
             channels, format, file) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
        )
        .bind(&rec.id)
        .bind(row.index as i64)
        .bind(&row.sha256)
        .bind(row.size as i64)
        .bind(width)
        .bind(height)
        .bind(row.bit_depth as i64)
        .bind(channels)
        .bind(row.format)
        .bind(&row.relative)
        .execute(&mut **tx)
        .await?;
    }
    let (count,): (i64,) = sqlx::query_as(
        "UPDATE recordings SET width = $1, height = $2, channels = $3, bytes = bytes + $4, \
         frame_count = (SELECT COUNT(*) FROM frames WHERE recording_id = recordings.id) \
         WHERE id = $5 RETURNING frame_count",
    )
    .bind(width)
    .bind(height)
    .bind(channels)
    .bind(added_bytes)
    .bind(&rec.id)
    .fetch_one(&mut **tx)
    .await?;
    if let Some(all) = shared::merged_warnings(rec, warnings) {
        sqlx::query("UPDATE recordings SET warnings = $1 WHERE id = $2")
            .bind(all)
            .bind(&rec.id)
            .execute(&mut **tx)
            .await?;
    }
    Ok(count as u64)
}

#[async_trait]
impl RecordingStore for PgStore {
    async fn create_recording(
        &self,
        new: NewRecording,
    ) -> Result<(RecordingRow, bool), StoreError> {
        let id = uuid::Uuid::now_v7().to_string();
        let inserted = sqlx::query(
            "INSERT INTO recordings (id, name, fps, pixel_size_mm, notes, created_at, idempotency_key, lab) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8) ON CONFLICT (idempotency_key) DO NOTHING",
        )
        .bind(&id)
        .bind(&new.name)
        .bind(new.fps)
        .bind(new.pixel_size_mm)
        .bind(&new.notes)
        .bind(crate::time_now())
        .bind(&new.idempotency_key)
        .bind(&new.lab)
        .execute(&self.pool)
        .await?;
        if inserted.rows_affected() == 1 {
            return Ok((self.recording(&id).await?, true));
        }
        let key = new
            .idempotency_key
            .clone()
            .expect("only the key's unique index makes an insert do nothing");
        let first: RecordingRow = sqlx::query_as(select_recordings!("WHERE idempotency_key = $1"))
            .bind(&key)
            .fetch_one(&self.pool)
            .await?;
        shared::same_recording_again(first, &new, key)
    }

    async fn recording(&self, id: &str) -> Result<RecordingRow, StoreError> {
        sqlx::query_as(select_recordings!("WHERE id = $1"))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| StoreError::RecordingNotFound(id.to_owned()))
    }

    async fn list_recordings(
        &self,
        lab: Option<&str>,
        limit: u32,
        offset: u64,
    ) -> Result<(Vec<RecordingRow>, u64), StoreError> {
        let rows = sqlx::query_as(select_recordings!(
            "WHERE ($1::TEXT IS NULL OR lab = $1) \
             ORDER BY created_at DESC, id DESC LIMIT $2 OFFSET $3"
        ))
        .bind(lab)
        .bind(limit as i64)
        .bind(offset as i64)
        .fetch_all(&self.pool)
        .await?;
        let (total,): (i64,) =
            sqlx::query_as("SELECT COUNT(*) FROM recordings WHERE ($1::TEXT IS NULL OR lab = $1)")
                .bind(lab)
                .fetch_one(&self.pool)
                .await?;
        Ok((rows, total as u64))
    }

    async fn seal(&self, id: &str) -> Result<RecordingRow, StoreError> {
        let mut tx = self.pool.begin().await?;
        let rec = Self::lock_recording(&mut tx, id).await?;
        if rec.state() == RecordingState::Sealed {
            return Ok(rec);
        }
        let (count, max, has_zero, first_gap): (i64, Option<i64>, bool, i64) = sqlx::query_as(
            "SELECT COUNT(*), MAX(idx), COALESCE(BOOL_OR(idx = 0), FALSE), \
             COALESCE(MIN(idx + 1) FILTER (WHERE NOT EXISTS \
               (SELECT 1 FROM frames g WHERE g.recording_id = $1 AND g.idx = f.idx + 1)), 0) \
             FROM frames f WHERE recording_id = $1",
        )
        .bind(id)
        .fetch_one(&mut *tx)
        .await?;
        let Some(max) = max else {
            return Err(StoreError::Empty);
        };
        if max + 1 != count {
            return Err(shared::frames_missing(count, max, has_zero, first_gap));
        }
        let sealed: RecordingRow = sqlx::query_as(concat!(
            "UPDATE recordings SET state = 'sealed', sealed_at = $1 WHERE id = $2 \
             RETURNING ",
            recording_columns!()
        ))
        .bind(crate::time_now())
        .bind(id)
        .fetch_one(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(sealed)
    }

    async fn delete_recording(&self, id: &str) -> Result<(), StoreError> {
        // The recording's row is locked first, so a job being admitted (which holds it
        // FOR SHARE) either committed before (and is counted here) or waits, and then
        // finds no recording.
        let mut tx = self.pool.begin().await?;
        Self::lock_recording(&mut tx, id).await?;
        let (jobs,): (i64,) = sqlx::query_as(
            "SELECT COUNT(*) FROM jobs WHERE recording_id = $1 AND state IN ('queued', 'running')",
        )
        .bind(id)
        .fetch_one(&mut *tx)
        .await?;
        if jobs > 0 {
            return Err(StoreError::RecordingInUse {
                id: id.to_owned(),
                jobs: jobs as u64,
            });
        }
        sqlx::query("DELETE FROM recordings WHERE id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(self.files.remove_recording_files(id).await?)
    }
}

#[async_trait]
impl FrameStore for PgStore {
    fn files(&self) -> &FrameFiles {
        &self.files
    }

    async fn list_frames(
        &self,
        recording: &str,
        limit: u32,
        offset: u64,
    ) -> Result<(Vec<FrameRow>, u64), StoreError> {
        self.recording(recording).await?;
        let rows = sqlx::query_as(select_frames!(
            "WHERE recording_id = $1 \
             ORDER BY idx LIMIT $2 OFFSET $3"
        ))
        .bind(recording)
        .bind(limit as i64)
        .bind(offset as i64)
        .fetch_all(&self.pool)
        .await?;
        let (total,): (i64,) =
            sqlx::query_as("SELECT COUNT(*) FROM frames WHERE recording_id = $1")
                .bind(recording)
                .fetch_one(&self.pool)
                .await?;
        Ok((rows, total as u64))
    }

    async fn frame(&self, recording: &str, index: u64) -> Result<FrameRow, StoreError> {
        self.recording(recording).await?;
        sqlx::query_as(select_frames!("WHERE recording_id = $1 AND idx = $2"))
            .bind(recording)
            .bind(index as i64)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| StoreError::FrameNotFound {
                recording: recording.to_owned(),
                index,
            })
    }

    async fn put_frame(
        &self,
        recording: &str,
        index: u64,
        frame: NewFrame,
        max_frames: u64,
    ) -> Result<PutOutcome, StoreError> {
        let mut tx = self.pool.begin().await?;
        let rec = Self::lock_writable(&mut tx, recording).await?;
        let existing: Option<(String,)> =
            sqlx::query_as("SELECT sha256 FROM frames WHERE recording_id = $1 AND idx = $2")
                .bind(recording)
                .bind(index as i64)
                .fetch_optional(&mut *tx)
                .await?;
        if let Some((existing,)) = existing {
            return if existing == frame.sha256 {
                Ok(PutOutcome::Unchanged)
            } else {
                Err(StoreError::FrameConflict { index, existing })
            };
        }
        if index >= max_frames {
            return Err(StoreError::TooManyFrames {
                limit: max_frames,
                index,
            });
        }
        self.commit_frames(tx, &rec, vec![(index, frame)], &[])
            .await?;
        Ok(PutOutcome::Created)
    }

    async fn existing_sha(
        &self,
        recording: &str,
        index: u64,
    ) -> Result<Option<String>, StoreError> {
        let row: Option<(String,)> =
            sqlx::query_as("SELECT sha256 FROM frames WHERE recording_id = $1 AND idx = $2")
                .bind(recording)
                .bind(index as i64)
                .fetch_optional(&self.pool)
                .await?;
        Ok(row.map(|(sha,)| sha))
    }

    async fn append_frames(
        &self,
        recording: &str,
        frames: Vec<NewFrame>,
        max_frames: u64,
        warnings: &[SourceWarning],
    ) -> Result<(u64, u64), StoreError> {
        let mut tx = self.pool.begin().await?;
        let rec = Self::lock_writable(&mut tx, recording).await?;
        let (next,): (i64,) =
            sqlx::query_as("SELECT COALESCE(MAX(idx) + 1, 0) FROM frames WHERE recording_id = $1")
                .bind(recording)
                .fetch_one(&mut *tx)
                .await?;
        let next = next as u64;
        let added = frames.len() as u64;
        if added > 0 && next + added > max_frames {
            return Err(StoreError::TooManyFrames {
                limit: max_frames,
                index: next + added - 1,
            });
        }
        let numbered = frames
            .into_iter()
            .enumerate()
            .map(|(i, f)| (next + i as u64, f))
            .collect();
        let count = self.commit_frames(tx, &rec, numbered, warnings).await?;
        Ok((added, count))
    }

    async fn frame_files(&self, recording: &str) -> Result<Vec<FrameRow>, StoreError> {
        Ok(
            sqlx::query_as(select_frames!("WHERE recording_id = $1 ORDER BY idx"))
                .bind(recording)
                .fetch_all(&self.pool)
                .await?,
        )
    }
}

#[async_trait]
impl JobStore for PgStore {
    async fn create_job(&self, new: NewJob) -> Result<(JobRow, bool), StoreError> {
        let id = uuid::Uuid::now_v7().to_string();
        // The recording's row held FOR SHARE until the insert commits: a delete waits for
        // it (and then sees the job), or came first (and the recording is not found).
        let mut tx = self.pool.begin().await?;
        let exists: Option<(i64,)> =
            sqlx::query_as("SELECT 1::BIGINT FROM recordings WHERE id = $1 FOR SHARE")
                .bind(&new.recording_id)
                .fetch_optional(&mut *tx)
                .await?;
        let inserted = if exists.is_some() {
            sqlx::query(
                "INSERT INTO jobs (id, recording_id, spec, idempotency_key, max_attempts, \
                 progress_total, created_at, method, lab) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) \
                 ON CONFLICT (idempotency_key) DO NOTHING",
            )
            .bind(&id)
            .bind(&new.recording_id)
            .bind(&new.spec)
            .bind(&new.idempotency_key)
            .bind(new.max_attempts as i64)
            .bind(new.frames as i64)
            .bind(crate::time_now())
            .bind(&new.method)
            .bind(&new.lab)
            .execute(&mut *tx)
            .await?
            .rows_affected()
        } else {
            0
        };
        tx.commit().await?;
        if inserted == 1 {
            return Ok((self.job(&id).await?, true));
        }
        let not_found = || StoreError::RecordingNotFound(new.recording_id.clone());
        let Some(key) = new.idempotency_key.clone() else {
            return Err(not_found());
        };
        let first: JobRow = sqlx::query_as(select_jobs!("WHERE idempotency_key = $1"))
            .bind(&key)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(not_found)?;
        shared::same_job_again(first, &new, key)
    }

    async fn job(&self, id: &str) -> Result<JobRow, StoreError> {
        sqlx::query_as(select_jobs!("WHERE id = $1"))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| StoreError::JobNotFound(id.to_owned()))
    }

    async fn list_jobs(
        &self,
        lab: Option<&str>,
        state: Option<JobState>,
        recording: Option<&str>,
        limit: u32,
        offset: u64,
    ) -> Result<(Vec<JobRow>, u64), StoreError> {
        let state = state.map(JobState::as_str);
        let rows = sqlx::query_as(select_jobs!(
            "\
             WHERE ($1::TEXT IS NULL OR state = $1) AND ($2::TEXT IS NULL OR recording_id = $2) \
             AND ($5::TEXT IS NULL OR lab = $5) \
             ORDER BY created_at DESC, id DESC LIMIT $3 OFFSET $4"
        ))
        .bind(state)
        .bind(recording)
        .bind(limit as i64)
        .bind(offset as i64)
        .bind(lab)
        .fetch_all(&self.pool)
        .await?;
        let (total,): (i64,) = sqlx::query_as(
            "SELECT COUNT(*) FROM jobs WHERE ($1::TEXT IS NULL OR state = $1) \
             AND ($2::TEXT IS NULL OR recording_id = $2) AND ($3::TEXT IS NULL OR lab = $3)",
        )
        .bind(state)
        .bind(recording)
        .bind(lab)
        .fetch_one(&self.pool)
        .await?;
        Ok((rows, total as u64))
    }

    async fn request_cancel(&self, id: &str) -> Result<JobRow, StoreError> {
        // One statement, so it needs no read-then-write transaction; it returns the row
        // as the update left it.
        let changed: Option<JobRow> = sqlx::query_as(concat!(
            "UPDATE jobs SET cancel_requested = TRUE, \
               finished_at = CASE WHEN state = 'queued' THEN $1 ELSE finished_at END, \
               progress_stage = CASE WHEN state = 'queued' THEN 'cancelled' ELSE progress_stage END, \
               state = CASE WHEN state = 'queued' THEN 'cancelled' ELSE state END \
             WHERE id = $2 AND state IN ('queued', 'running', 'cancelled') RETURNING ", job_columns!()
        ))
        .bind(crate::time_now())
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        match changed {
            Some(row) => Ok(row),
            None => Err(StoreError::JobFinished {
                id: id.to_owned(),
                state: self.job(id).await?.state().as_str(),
            }),
        }
    }

    async fn active_jobs_of(&self, recording: &str) -> Result<u64, StoreError> {
        let (n,): (i64,) = sqlx::query_as(
            "SELECT COUNT(*) FROM jobs WHERE recording_id = $1 AND state IN ('queued', 'running')",
        )
        .bind(recording)
        .fetch_one(&self.pool)
        .await?;
        Ok(n as u64)
    }
}

#[async_trait]
impl JobQueue for PgStore {
    async fn claim_job(&self, worker: &str, lease_ms: i64) -> Result<Option<JobRow>, StoreError> {
        let now = now_ms();
        Ok(sqlx::query_as(concat!(
            "UPDATE jobs SET state = 'running', worker_id = $1, lease_until_ms = $2, \
             heartbeat_ms = $3, attempts = attempts + 1, started_at = COALESCE(started_at, $4), \
             progress_stage = 'starting' \
             WHERE id = (SELECT id FROM jobs WHERE state = 'queued' AND not_before_ms <= $3 \
                         ORDER BY created_at, id LIMIT 1 FOR UPDATE SKIP LOCKED) \
             AND state = 'queued' RETURNING ",
            job_columns!()
        ))
        .bind(worker)
        .bind(now + lease_ms)
        .bind(now)
        .bind(crate::time_now())
        .fetch_optional(&self.pool)
        .await?)
    }

    async fn heartbeat(
        &self,
        id: &str,
        worker: &str,
        lease_ms: i64,
        progress: &Progress,
    ) -> Result<Lease, StoreError> {
        let now = now_ms();
        let row: Option<(bool,)> = sqlx::query_as(
            "UPDATE jobs SET lease_until_ms = $1, heartbeat_ms = $2, progress_stage = $3, \
             progress_done = $4, progress_total = $5 \
             WHERE id = $6 AND worker_id = $7 AND state = 'running' RETURNING cancel_requested",
        )
        .bind(now + lease_ms)
        .bind(now)
        .bind(&progress.stage)
        .bind(progress.done as i64)
        .bind(progress.total as i64)
        .bind(id)
        .bind(worker)
        .fetch_optional(&self.pool)
        .await?;
        Ok(match row {
            Some((cancel_requested,)) => Lease::Held { cancel_requested },
            None => Lease::Lost,
        })
    }

    async fn finish_succeeded(
        &self,
        id: &str,
        worker: &str,
        results: &Documents,
        progress: &Progress,
    ) -> Result<bool, StoreError> {
        let mut tx = self.pool.begin().await?;
        let moved = sqlx::query(
            "UPDATE jobs SET state = 'succeeded', finished_at = $1, worker_id = NULL, \
             lease_until_ms = NULL, error_code = NULL, error_detail = NULL, \
             progress_stage = $2, progress_done = $3, progress_total = $4 \
             WHERE id = $5 AND worker_id = $6 AND state = 'running' AND NOT cancel_requested",
        )
        .bind(crate::time_now())
        .bind(&progress.stage)
        .bind(progress.done as i64)
        .bind(progress.total as i64)
        .bind(id)
        .bind(worker)
        .execute(&mut *tx)
        .await?;
        if moved.rows_affected() != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        sqlx::query(
            "INSERT INTO job_results (job_id, displacements, spectra, frequencies, report) \
             VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(id)
        .bind(&results.displacements)
        .bind(&results.modal.spectra)
        .bind(&results.modal.frequencies)
        .bind(&results.modal.report)
        .execute(&mut *tx)
        .await?;
        for p in &results.previews {
            sqlx::query(
                "INSERT INTO job_previews (job_id, band, roi, frames, png) \
                 VALUES ($1, $2, $3, $4, $5)",
            )
            .bind(id)
            .bind(p.band as i64)
            .bind(&p.roi)
            .bind(serde_json::to_string(&p.frames).expect("a list of numbers serialises"))
            .bind(&p.png)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(true)
    }

    async fn finish_unsuccessful(
        &self,
        id: &str,
        worker: &str,
        state: JobState,
        error: Option<(ErrorCode, &str)>,
        progress: &Progress,
    ) -> Result<bool, StoreError> {
        debug_assert!(matches!(state, JobState::Failed | JobState::Cancelled));
        let done = sqlx::query(
            "UPDATE jobs SET state = $1, finished_at = $2, worker_id = NULL, \
             lease_until_ms = NULL, error_code = $3, error_detail = $4, progress_stage = $5, \
             progress_done = $6, progress_total = $7 \
             WHERE id = $8 AND worker_id = $9 AND state = 'running'",
        )
        .bind(state.as_str())
        .bind(crate::time_now())
        .bind(error.map(|e| e.0.as_str()))
        .bind(error.map(|e| e.1))
        .bind(&progress.stage)
        .bind(progress.done as i64)
        .bind(progress.total as i64)
        .bind(id)
        .bind(worker)
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected() == 1)
    }

    async fn requeue(
        &self,
        id: &str,
        worker: &str,
        not_before_ms: i64,
        error: Option<(ErrorCode, &str)>,
    ) -> Result<bool, StoreError> {
        let done = sqlx::query(
            "UPDATE jobs SET state = 'queued', worker_id = NULL, lease_until_ms = NULL, \
             not_before_ms = $1, progress_stage = 'queued', progress_done = 0, \
             attempts = CASE WHEN $2::TEXT IS NULL THEN GREATEST(attempts - 1, 0) ELSE attempts END, \
             error_code = COALESCE($2, error_code), error_detail = COALESCE($3, error_detail) \
             WHERE id = $4 AND worker_id = $5 AND state = 'running'",
        )
        .bind(not_before_ms)
        .bind(error.map(|e| e.0.as_str()))
        .bind(error.map(|e| e.1))
        .bind(id)
        .bind(worker)
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected() == 1)
    }

    async fn sweep_expired_leases(&self) -> Result<Vec<Swept>, StoreError> {
        let rows: Vec<(String, String)> = sqlx::query_as(
            "UPDATE jobs SET \
               state = CASE WHEN cancel_requested THEN 'cancelled' \
                            WHEN attempts >= max_attempts THEN 'failed' ELSE 'queued' END, \
               error_code = CASE WHEN NOT cancel_requested THEN $3 ELSE error_code END, \
               error_detail = CASE WHEN NOT cancel_requested THEN \
                   'the worker running attempt ' || attempts || ' stopped renewing its lease (crash or kill)' \
                   ELSE error_detail END, \
               finished_at = CASE WHEN cancel_requested OR attempts >= max_attempts THEN $1 ELSE NULL END, \
               progress_stage = CASE WHEN cancel_requested THEN 'cancelled' \
                                     WHEN attempts >= max_attempts THEN progress_stage ELSE 'queued' END, \
               progress_done = CASE WHEN cancel_requested OR attempts >= max_attempts THEN progress_done ELSE 0 END, \
               worker_id = NULL, lease_until_ms = NULL \
             WHERE state = 'running' AND lease_until_ms < $2 RETURNING id, state",
        )
        .bind(crate::time_now())
        .bind(now_ms())
        .bind(ErrorCode::WorkerLost.as_str())
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .into_iter()
            .map(|(id, state)| Swept {
                id,
                state: JobState::parse(&state).unwrap_or(JobState::Failed),
            })
            .collect())
    }
}

#[async_trait]
impl ResultStore for PgStore {
    async fn displacements(&self, id: &str) -> Result<String, StoreError> {
        shared::succeeded_job(self, id).await?;
        let (text,): (String,) =
            sqlx::query_as("SELECT displacements FROM job_results WHERE job_id = $1")
                .bind(id)
                .fetch_one(&self.pool)
                .await?;
        Ok(text)
    }

    async fn preview(
        &self,
        id: &str,
        band: u32,
        roi: Option<&str>,
    ) -> Result<Option<Preview>, StoreError> {
        shared::succeeded_job(self, id).await?;
        // Without an ROI, the job's first: the strips of a band are written in ROI order.
        let row: Option<(String, String, Vec<u8>)> = sqlx::query_as(
            "SELECT roi, frames, png FROM job_previews WHERE job_id = $1 AND band = $2 \
             AND ($3::TEXT IS NULL OR roi = $3) ORDER BY seq LIMIT 1",
        )
        .bind(id)
        .bind(band as i64)
        .bind(roi)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(|(roi, frames, png)| Preview {
            band,
            roi,
            frames: serde_json::from_str(&frames).unwrap_or_default(),
            png,
        }))
    }

    async fn modal_document(
        &self,
        id: &str,
        part: ModalPart,
    ) -> Result<Option<String>, StoreError> {
        shared::succeeded_job(self, id).await?;
        let query = match part {
            ModalPart::Spectra => "SELECT spectra FROM job_results WHERE job_id = $1",
            ModalPart::Frequencies => "SELECT frequencies FROM job_results WHERE job_id = $1",
            ModalPart::Report => "SELECT report FROM job_results WHERE job_id = $1",
        };
        let (text,): (Option<String>,) =
            sqlx::query_as(query).bind(id).fetch_one(&self.pool).await?;
        Ok(text)
    }

    async fn results(&self, id: &str) -> Result<StoredResults, StoreError> {
        let job = shared::succeeded_job(self, id).await?;
        let (displacements, spectra, frequencies, report): (
            String,
            Option<String>,
            Option<String>,
            Option<String>,
        ) = sqlx::query_as(
            "SELECT displacements, spectra, frequencies, report FROM job_results WHERE job_id = $1",
        )
        .bind(id)
        .fetch_one(&self.pool)
        .await?;
        Ok(StoredResults {
            spec: job.spec,
            displacements,
            modal: ModalDocuments::complete(spectra, frequencies, report),
        })
    }

    async fn keep_modal(&self, id: &str, modal: &ModalDocuments) -> Result<(), StoreError> {
        sqlx::query(
            "UPDATE job_results SET spectra = $1, frequencies = $2, report = $3 \
             WHERE job_id = $4 AND (spectra IS NULL OR frequencies IS NULL OR report IS NULL)",
        )
        .bind(&modal.spectra)
        .bind(&modal.frequencies)
        .bind(&modal.report)
        .bind(id)
        .execute(&self.pool)
        .await?;
        Ok(())
    }
}

super::tenants::tenant_store!(PgStore);

#[async_trait]
impl Backend for PgStore {
    /// The index agrees with itself: every recording's frame count and size are its
    /// frames' (PostgreSQL keeps its own pages sound; this checks what is ours).
    async fn integrity_check(&self) -> Result<String, StoreError> {
        let bad: Vec<(String,)> = sqlx::query_as(
            "SELECT r.id FROM recordings r LEFT JOIN (SELECT recording_id, COUNT(*) AS n, \
             SUM(size) AS bytes FROM frames GROUP BY recording_id) f ON f.recording_id = r.id \
             WHERE r.frame_count <> COALESCE(f.n, 0) OR r.bytes <> COALESCE(f.bytes, 0) \
             ORDER BY r.id LIMIT 5",
        )
        .fetch_all(&self.pool)
        .await?;
        if bad.is_empty() {
            return Ok("ok".into());
        }
        let ids: Vec<String> = bad.into_iter().map(|(id,)| id).collect();
        Ok(format!(
            "recordings whose frame count or size disagrees with their frames: {}",
            ids.join(", ")
        ))
    }

    async fn close(&self) {
        self.pool.close().await;
    }

    /// LISTEN on `hedpf_jobs` (the `jobs_notify` trigger's channel), on one of the pool's
    /// connections, held for it and replaced when lost; ends when the store is closed.
    async fn job_changes(&self) -> Result<Option<mpsc::Receiver<JobChange>>, StoreError> {
        let mut listener = PgListener::connect_with(&self.pool).await?;
        listener.listen(JOB_CHANNEL).await?;
        let (tx, rx) = mpsc::channel(1024);
        tokio::spawn(async move {
            loop {
                let next = tokio::select! {
                    _ = tx.closed() => return,
                    next = listener.try_recv() => next,
                };
                match next {
                    Ok(Some(note)) => {
                        let change = note.payload().split_once(' ').and_then(|(state, id)| {
                            Some(JobChange {
                                id: id.to_owned(),
                                state: JobState::parse(state)?,
                            })
                        });
                        // A full feed drops the hint; its reader polls as well.
                        if let Some(change) = change {
                            let _ = tx.try_send(change);
                        }
                    }
                    Ok(None) => tracing::warn!(
                        "the PostgreSQL notification connection was lost; reconnecting (changes meanwhile are seen by polling)"
                    ),
                    Err(sqlx::Error::PoolClosed) => return, // the store was closed
                    Err(e) => {
                        tracing::error!("listening for job changes: {e}");
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                }
            }
        });
        Ok(Some(rx))
    }
}

/// The channel the `jobs_notify` trigger announces job changes on.
const JOB_CHANNEL: &str = "hedpf_jobs";
