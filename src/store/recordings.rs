//! Recordings and their frame index.

use async_trait::async_trait;
use sqlx::FromRow;

use super::{FrameStore, JobStore, RecordingStore, SqliteStore, shared};
use crate::ingest::{FrameFiles, NewFrame};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("recording {0} not found")]
    RecordingNotFound(String),
    #[error("frame {index} of recording {recording} not found")]
    FrameNotFound { recording: String, index: u64 },
    #[error("recording {0} is sealed; no frames can be added")]
    Sealed(String),
    #[error("frame {index} already holds different bytes (sha256 {existing})")]
    FrameConflict { index: u64, existing: String },
    #[error("frame {index} is {got}, but the recording's frames are {expected}")]
    SizeMismatch {
        index: u64,
        expected: String,
        got: String,
    },
    #[error("a recording holds at most {limit} frames; frame index {index} is past that")]
    TooManyFrames { limit: u64, index: u64 },
    #[error("recording has no frames")]
    Empty,
    #[error(
        "frames are missing: {count} stored, but indices run to {max_index} (first missing: {first_missing})"
    )]
    FramesMissing {
        count: u64,
        max_index: u64,
        first_missing: u64,
    },
    #[error(
        "recording {id} has {jobs} queued or running job(s); cancel them or wait before deleting it"
    )]
    RecordingInUse { id: String, jobs: u64 },
    #[error("API key {0} not found")]
    KeyNotFound(String),
    #[error("job {0} not found")]
    JobNotFound(String),
    #[error("job {id} is {state}; its results exist once it has succeeded")]
    JobNotFinished { id: String, state: &'static str },
    #[error("job {id} has already {state}")]
    JobFinished { id: String, state: &'static str },
    /// `first` names what the key made first: `job <id>` or `recording <id>`. A key
    /// scoped to a lab (`<lab>\u{1f}<key>`) is shown as the client sent it.
    #[error(
        "Idempotency-Key {:?} was used for {first} with a different request",
        .key.rsplit('\u{1f}').next().unwrap_or_default()
    )]
    IdempotencyKeyReused { key: String, first: String },
    #[error(transparent)]
    Db(#[from] sqlx::Error),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The object store failed, or a stored frame's bytes are not those indexed.
    #[error(transparent)]
    Objects(crate::objects::ObjectError),
}

impl From<crate::objects::ObjectError> for StoreError {
    fn from(e: crate::objects::ObjectError) -> Self {
        match e {
            crate::objects::ObjectError::Io(e) => Self::Io(e),
            e => Self::Objects(e),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordingState {
    Open,
    Sealed,
}

impl RecordingState {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Open => "open",
            Self::Sealed => "sealed",
        }
    }
}

#[derive(Debug, Clone, FromRow)]
pub struct RecordingRow {
    pub id: String,
    pub name: String,
    pub fps: f64,
    pub pixel_size_mm: Option<f64>,
    pub notes: Option<String>,
    pub state: String,
    pub width: Option<i64>,
    pub height: Option<i64>,
    pub channels: Option<i64>,
    pub frame_count: i64,
    pub bytes: i64,
    pub created_at: String,
    pub sealed_at: Option<String>,
    /// JSON array of [`SourceWarning`].
    pub warnings: String,
    /// The lab it belongs to (its creating key's).
    pub lab: String,
}

/// Something the ingest noticed about a recording's source (a lossy codec, for one).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SourceWarning {
    pub code: String,
    pub message: String,
}

impl RecordingRow {
    /// The stored warnings; a row the store wrote always parses.
    pub fn warnings(&self) -> Vec<SourceWarning> {
        serde_json::from_str(&self.warnings).unwrap_or_default()
    }

    pub fn state(&self) -> RecordingState {
        if self.state == "sealed" {
            RecordingState::Sealed
        } else {
            RecordingState::Open
        }
    }
}

#[derive(Debug, Clone, FromRow)]
pub struct FrameRow {
    pub recording_id: String,
    pub idx: i64,
    pub sha256: String,
    pub size: i64,
    pub width: i64,
    pub height: i64,
    pub bit_depth: i64,
    pub channels: i64,
    pub format: String,
    pub file: String,
}

pub struct NewRecording {
    pub name: String,
    pub fps: f64,
    pub pixel_size_mm: Option<f64>,
    pub notes: Option<String>,
    /// A retried create with the same key returns the first recording (if the rest is
    /// equal) instead of making a second.
    pub idempotency_key: Option<String>,
    /// The lab it will belong to.
    pub lab: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PutOutcome {
    Created,
    /// The same bytes were already stored at that index.
    Unchanged,
}

#[async_trait]
impl RecordingStore for SqliteStore {
    async fn create_recording(
        &self,
        new: NewRecording,
    ) -> Result<(RecordingRow, bool), StoreError> {
        let id = uuid::Uuid::now_v7().to_string();
        let now = crate::time_now();
        let inserted = sqlx::query(
            "INSERT INTO recordings (id, name, fps, pixel_size_mm, notes, created_at, idempotency_key, lab) \
             VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (idempotency_key) DO NOTHING",
        )
        .bind(&id)
        .bind(&new.name)
        .bind(new.fps)
        .bind(new.pixel_size_mm)
        .bind(&new.notes)
        .bind(&now)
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
        let (first,): (String,) =
            sqlx::query_as("SELECT id FROM recordings WHERE idempotency_key = ?")
                .bind(&key)
                .fetch_one(&self.pool)
                .await?;
        shared::same_recording_again(self.recording(&first).await?, &new, key)
    }

    async fn recording(&self, id: &str) -> Result<RecordingRow, StoreError> {
        sqlx::query_as(select_recordings!("WHERE id = ?"))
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
            "WHERE (?1 IS NULL OR lab = ?1) ORDER BY created_at DESC, id DESC LIMIT ?2 OFFSET ?3"
        ))
        .bind(lab)
        .bind(limit as i64)
        .bind(offset as i64)
        .fetch_all(&self.pool)
        .await?;
        let (total,): (i64,) =
            sqlx::query_as("SELECT COUNT(*) FROM recordings WHERE (?1 IS NULL OR lab = ?1)")
                .bind(lab)
                .fetch_one(&self.pool)
                .await?;
        Ok((rows, total as u64))
    }

    async fn seal(&self, id: &str) -> Result<RecordingRow, StoreError> {
        let _guard = self.commit_lock.lock().await;
        let rec = self.recording(id).await?;
        if rec.state() == RecordingState::Sealed {
            return Ok(rec);
        }
        let (count, max): (i64, Option<i64>) =
            sqlx::query_as("SELECT COUNT(*), MAX(idx) FROM frames WHERE recording_id = ?")
                .bind(id)
                .fetch_one(&self.pool)
                .await?;
        let Some(max) = max else {
            return Err(StoreError::Empty);
        };
        if max + 1 != count {
            let (first_missing,): (i64,) = sqlx::query_as(
                "SELECT COALESCE(MIN(idx + 1), 0) FROM frames f WHERE recording_id = ?1 \
                 AND NOT EXISTS (SELECT 1 FROM frames g WHERE g.recording_id = ?1 AND g.idx = f.idx + 1)",
            )
            .bind(id)
            .fetch_one(&self.pool)
            .await?;
            let (has_zero,): (i64,) =
                sqlx::query_as("SELECT COUNT(*) FROM frames WHERE recording_id = ? AND idx = 0")
                    .bind(id)
                    .fetch_one(&self.pool)
                    .await?;
            return Err(shared::frames_missing(
                count,
                max,
                has_zero > 0,
                first_missing,
            ));
        }
        sqlx::query("UPDATE recordings SET state = 'sealed', sealed_at = ? WHERE id = ?")
            .bind(crate::time_now())
            .bind(id)
            .execute(&self.pool)
            .await?;
        self.recording(id).await
    }

    async fn delete_recording(&self, id: &str) -> Result<(), StoreError> {
        let _guard = self.commit_lock.lock().await;
        // The check for active jobs and the delete are one statement, so a job admitted
        // at the same moment (whose insert checks that the recording exists, likewise in
        // one statement) comes either wholly before the delete (409) or after it (404).
        loop {
            let done = sqlx::query(
                "DELETE FROM recordings WHERE id = ?1 AND NOT EXISTS \
                 (SELECT 1 FROM jobs WHERE recording_id = ?1 AND state IN ('queued', 'running'))",
            )
            .bind(id)
            .execute(&self.pool)
            .await?;
            if done.rows_affected() == 1 {
                break;
            }
            let jobs = self.active_jobs_of(id).await?;
            if jobs > 0 {
                return Err(StoreError::RecordingInUse {
                    id: id.to_owned(),
                    jobs,
                });
            }
            let exists: Option<(i64,)> = sqlx::query_as("SELECT 1 FROM recordings WHERE id = ?")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?;
            if exists.is_none() {
                return Err(StoreError::RecordingNotFound(id.to_owned()));
            }
            // Its last active job ended between the two statements: try again.
        }
        Ok(self.files.remove_recording_files(id).await?)
    }
}

#[async_trait]
impl FrameStore for SqliteStore {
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
        let rows = sqlx::query_as(
            "SELECT recording_id, idx, sha256, size, width, height, bit_depth, channels, format, file \
             FROM frames WHERE recording_id = ? ORDER BY idx LIMIT ? OFFSET ?",
        )
        .bind(recording)
        .bind(limit as i64)
        .bind(offset as i64)
        .fetch_all(&self.pool)
        .await?;
        let (total,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM frames WHERE recording_id = ?")
            .bind(recording)
            .fetch_one(&self.pool)
            .await?;
        Ok((rows, total as u64))
    }

    async fn frame(&self, recording: &str, index: u64) -> Result<FrameRow, StoreError> {
        self.recording(recording).await?;
        sqlx::query_as(select_frames!("WHERE recording_id = ? AND idx = ?"))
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
        let _guard = self.commit_lock.lock().await;
        let rec = self.writable_recording(recording).await?;
        if let Some(existing) = self.existing_sha(recording, index).await? {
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
        self.commit_frames(&rec, vec![(index, frame)], &[]).await?;
        Ok(PutOutcome::Created)
    }

    async fn existing_sha(
        &self,
        recording: &str,
        index: u64,
    ) -> Result<Option<String>, StoreError> {
        let row: Option<(String,)> =
            sqlx::query_as("SELECT sha256 FROM frames WHERE recording_id = ? AND idx = ?")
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
        let _guard = self.commit_lock.lock().await;
        let rec = self.writable_recording(recording).await?;
        let (next,): (i64,) =
            sqlx::query_as("SELECT COALESCE(MAX(idx) + 1, 0) FROM frames WHERE recording_id = ?")
                .bind(recording)
                .fetch_one(&self.pool)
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
        let count = self.commit_frames(&rec, numbered, warnings).await?;
        Ok((added, count))
    }

    async fn frame_files(&self, recording: &str) -> Result<Vec<FrameRow>, StoreError> {
        Ok(
            sqlx::query_as(select_frames!("WHERE recording_id = ? ORDER BY idx"))
                .bind(recording)
                .fetch_all(&self.pool)
                .await?,
        )
    }
}

impl SqliteStore {
    async fn writable_recording(&self, id: &str) -> Result<RecordingRow, StoreError> {
        let rec = self.recording(id).await?;
        if rec.state() == RecordingState::Sealed {
            return Err(StoreError::Sealed(id.to_owned()));
        }
        Ok(rec)
    }

    /// Checks shapes, moves the files into place and indexes them in one transaction.
    /// Called with the commit lock held. Returns the recording's new frame count.
    async fn commit_frames(
        &self,
        rec: &RecordingRow,
        frames: Vec<(u64, NewFrame)>,
        warnings: &[SourceWarning],
    ) -> Result<u64, StoreError> {
        if frames.is_empty() {
            return Ok(rec.frame_count as u64);
        }
        let shape = shared::batch_shape(rec, &frames)?;
        let mut placed = Vec::with_capacity(frames.len());
        let result = self
            .place_and_index(rec, frames, shape, warnings, &mut placed)
            .await;
        if result.is_err() {
            self.files.remove_files(placed).await;
        }
        result
    }

    async fn place_and_index(
        &self,
        rec: &RecordingRow,
        frames: Vec<(u64, NewFrame)>,
        (width, height, channels): (i64, i64, i64),
        warnings: &[SourceWarning],
        placed: &mut Vec<String>,
    ) -> Result<u64, StoreError> {
        let added_bytes: i64 = frames.iter().map(|(_, f)| f.size as i64).sum();
        let rows = shared::place_files(&self.files, &rec.id, frames, placed).await?;
        if self.crash_after_rename {
            tracing::error!("crash_after_rename: aborting before the frames' rows commit");
            std::process::abort();
        }

        let mut tx = self.pool.begin().await?;
        for row in &rows {
            sqlx::query(
                "INSERT INTO frames (recording_id, idx, sha256, size, width, height, bit_depth, channels, format, file) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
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
            .execute(&mut *tx)
            .await?;
        }
        let (count,): (i64,) = sqlx::query_as(
            "UPDATE recordings SET width = ?, height = ?, channels = ?, bytes = bytes + ?, \
             frame_count = (SELECT COUNT(*) FROM frames WHERE recording_id = recordings.id) \
             WHERE id = ? RETURNING frame_count",
        )
        .bind(width)
        .bind(height)
        .bind(channels)
        .bind(added_bytes)
        .bind(&rec.id)
        .fetch_one(&mut *tx)
        .await?;
        if let Some(all) = shared::merged_warnings(rec, warnings) {
            sqlx::query("UPDATE recordings SET warnings = ? WHERE id = ?")
                .bind(all)
                .bind(&rec.id)
                .execute(&mut *tx)
                .await?;
        }
        tx.commit().await?;
        Ok(count as u64)
    }
}
