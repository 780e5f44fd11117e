//! The durable job queue: rows move queued → running → succeeded | failed | cancelled,
//! each move one conditional UPDATE (or one transaction) so that two workers, two
//! processes or a crash can never leave a job in two states or with half a result.

use async_trait::async_trait;
use sqlx::FromRow;

use super::{JobQueue, JobStore, SqliteStore, StoreError};
use crate::error_code::ErrorCode;
use crate::report::Documents;

/// The states of a job; the database's CHECK constraint holds the same list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    pub const ALL: [JobState; 5] = [
        Self::Queued,
        Self::Running,
        Self::Succeeded,
        Self::Failed,
        Self::Cancelled,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.as_str() == text)
    }

    pub fn is_final(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }
}

#[derive(Debug, Clone, FromRow, PartialEq)]
pub struct JobRow {
    pub id: String,
    pub recording_id: String,
    pub spec: String,
    pub idempotency_key: Option<String>,
    pub state: String,
    pub attempts: i64,
    pub max_attempts: i64,
    pub not_before_ms: i64,
    pub worker_id: Option<String>,
    pub lease_until_ms: Option<i64>,
    pub heartbeat_ms: Option<i64>,
    pub cancel_requested: bool,
    pub progress_stage: String,
    pub progress_done: i64,
    pub progress_total: i64,
    pub error_code: Option<String>,
    pub error_detail: Option<String>,
    pub created_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    /// The spec's method (`hed-pf`, `pme`, `threshold`, `template`).
    pub method: String,
    /// The lab it belongs to (its creating key's).
    pub lab: String,
}

impl JobRow {
    pub fn state(&self) -> JobState {
        JobState::parse(&self.state).unwrap_or(JobState::Failed)
    }
}

pub struct NewJob {
    pub recording_id: String,
    /// The accepted spec, as JSON.
    pub spec: String,
    /// Its method.
    pub method: String,
    pub idempotency_key: Option<String>,
    pub max_attempts: u32,
    /// Frames the job will walk (the progress total before it starts).
    pub frames: u64,
    /// The lab it will belong to.
    pub lab: String,
}

#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Progress {
    pub stage: String,
    pub done: u64,
    pub total: u64,
}

/// What a heartbeat learnt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lease {
    /// Still ours; `cancel_requested` says whether someone asked to cancel.
    Held { cancel_requested: bool },
    /// Swept or finished by someone else: stop and write nothing.
    Lost,
}

/// What a sweep did to one job whose lease had expired.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Swept {
    pub id: String,
    pub state: JobState,
}

/// Unix time in milliseconds.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

#[async_trait]
impl JobStore for SqliteStore {
    async fn create_job(&self, new: NewJob) -> Result<(JobRow, bool), StoreError> {
        let id = uuid::Uuid::now_v7().to_string();
        // One statement: the job is inserted only while its recording exists, so a
        // concurrent delete of the recording either sees this job (and refuses) or came
        // first (and this insert does nothing).
        let inserted = sqlx::query(
            "INSERT INTO jobs (id, recording_id, spec, idempotency_key, max_attempts, progress_total, created_at, method, lab) \
             SELECT ?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9 WHERE EXISTS (SELECT 1 FROM recordings WHERE id = ?2) \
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
        .execute(&self.pool)
        .await?;
        if inserted.rows_affected() == 1 {
            return Ok((self.job(&id).await?, true));
        }
        let not_found = || StoreError::RecordingNotFound(new.recording_id.clone());
        let Some(key) = new.idempotency_key.clone() else {
            return Err(not_found());
        };
        let first: JobRow = sqlx::query_as(select_jobs!("WHERE idempotency_key = ?"))
            .bind(&key)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(not_found)?;
        super::shared::same_job_again(first, &new, key)
    }

    async fn job(&self, id: &str) -> Result<JobRow, StoreError> {
        sqlx::query_as(select_jobs!("WHERE id = ?"))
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
            "WHERE (?1 IS NULL OR state = ?1) AND (?2 IS NULL OR recording_id = ?2) \
             AND (?5 IS NULL OR lab = ?5) ORDER BY created_at DESC, id DESC LIMIT ?3 OFFSET ?4"
        ))
        .bind(state)
        .bind(recording)
        .bind(limit as i64)
        .bind(offset as i64)
        .bind(lab)
        .fetch_all(&self.pool)
        .await?;
        let (total,): (i64,) = sqlx::query_as(
            "SELECT COUNT(*) FROM jobs WHERE (?1 IS NULL OR state = ?1) \
             AND (?2 IS NULL OR recording_id = ?2) AND (?3 IS NULL OR lab = ?3)",
        )
        .bind(state)
        .bind(recording)
        .bind(lab)
        .fetch_one(&self.pool)
        .await?;
        Ok((rows, total as u64))
    }

    async fn request_cancel(&self, id: &str) -> Result<JobRow, StoreError> {
        // One statement, so it needs no read-then-write transaction.
        let changed: Option<(String,)> = sqlx::query_as(
            "UPDATE jobs SET cancel_requested = 1, \
               finished_at = CASE WHEN state = 'queued' THEN ?1 ELSE finished_at END, \
               progress_stage = CASE WHEN state = 'queued' THEN 'cancelled' ELSE progress_stage END, \
               state = CASE WHEN state = 'queued' THEN 'cancelled' ELSE state END \
             WHERE id = ?2 AND state IN ('queued', 'running', 'cancelled') RETURNING state",
        )
        .bind(crate::time_now())
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        let row = self.job(id).await?;
        if changed.is_none() {
            return Err(StoreError::JobFinished {
                id: id.to_owned(),
                state: row.state().as_str(),
            });
        }
        Ok(row)
    }

    async fn active_jobs_of(&self, recording: &str) -> Result<u64, StoreError> {
        let (n,): (i64,) = sqlx::query_as(
            "SELECT COUNT(*) FROM jobs WHERE recording_id = ? AND state IN ('queued', 'running')",
        )
        .bind(recording)
        .fetch_one(&self.pool)
        .await?;
        Ok(n as u64)
    }
}

#[async_trait]
impl JobQueue for SqliteStore {
    async fn claim_job(&self, worker: &str, lease_ms: i64) -> Result<Option<JobRow>, StoreError> {
        let now = now_ms();
        let claimed: Option<(String,)> = sqlx::query_as(
            "UPDATE jobs SET state = 'running', worker_id = ?1, lease_until_ms = ?2, heartbeat_ms = ?3, \
             attempts = attempts + 1, started_at = COALESCE(started_at, ?4), progress_stage = 'starting' \
             WHERE id = (SELECT id FROM jobs WHERE state = 'queued' AND not_before_ms <= ?3 \
                         ORDER BY created_at, id LIMIT 1) \
             AND state = 'queued' RETURNING id",
        )
        .bind(worker)
        .bind(now + lease_ms)
        .bind(now)
        .bind(crate::time_now())
        .fetch_optional(&self.pool)
        .await?;
        match claimed {
            Some((id,)) => Ok(Some(self.job(&id).await?)),
            None => Ok(None),
        }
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
            "UPDATE jobs SET lease_until_ms = ?, heartbeat_ms = ?, progress_stage = ?, \
             progress_done = ?, progress_total = ? \
             WHERE id = ? AND worker_id = ? AND state = 'running' RETURNING cancel_requested",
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
            "UPDATE jobs SET state = 'succeeded', finished_at = ?, worker_id = NULL, \
             lease_until_ms = NULL, error_code = NULL, error_detail = NULL, \
             progress_stage = ?, progress_done = ?, progress_total = ? \
             WHERE id = ? AND worker_id = ? AND state = 'running' AND cancel_requested = 0",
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
             VALUES (?, ?, ?, ?, ?)",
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
                "INSERT INTO job_previews (job_id, band, roi, frames, png) VALUES (?, ?, ?, ?, ?)",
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
            "UPDATE jobs SET state = ?, finished_at = ?, worker_id = NULL, lease_until_ms = NULL, \
             error_code = ?, error_detail = ?, progress_stage = ?, progress_done = ?, progress_total = ? \
             WHERE id = ? AND worker_id = ? AND state = 'running'",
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
             not_before_ms = ?1, progress_stage = 'queued', progress_done = 0, \
             attempts = CASE WHEN ?2 IS NULL THEN MAX(attempts - 1, 0) ELSE attempts END, \
             error_code = COALESCE(?2, error_code), error_detail = COALESCE(?3, error_detail) \
             WHERE id = ?4 AND worker_id = ?5 AND state = 'running'",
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
               state = CASE WHEN cancel_requested = 1 THEN 'cancelled' \
                            WHEN attempts >= max_attempts THEN 'failed' ELSE 'queued' END, \
               error_code = CASE WHEN cancel_requested = 0 THEN ?3 ELSE error_code END, \
               error_detail = CASE WHEN cancel_requested = 0 THEN \
                   'the worker running attempt ' || attempts || ' stopped renewing its lease (crash or kill)' \
                   ELSE error_detail END, \
               finished_at = CASE WHEN cancel_requested = 1 OR attempts >= max_attempts THEN ?1 ELSE NULL END, \
               progress_stage = CASE WHEN cancel_requested = 1 THEN 'cancelled' \
                                     WHEN attempts >= max_attempts THEN progress_stage ELSE 'queued' END, \
               progress_done = CASE WHEN cancel_requested = 1 OR attempts >= max_attempts THEN progress_done ELSE 0 END, \
               worker_id = NULL, lease_until_ms = NULL \
             WHERE state = 'running' AND lease_until_ms < ?2 RETURNING id, state",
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

#[cfg(test)]
mod tests {
    use std::borrow::Cow;
    use std::str::FromStr;

    use sqlx::sqlite::{SqliteConnectOptions, SqlitePoolOptions};

    /// A database made before the `method` column (the migrations before it, and a job of
    /// each kind of spec in it) gets the column filled from the stored specs.
    #[tokio::test]
    async fn the_method_column_is_filled_from_the_specs_stored_before_it() {
        const METHOD_COLUMN: i64 = 20261219000006;
        let pool = SqlitePoolOptions::new()
            .max_connections(1)
            .connect_with(SqliteConnectOptions::from_str("sqlite::memory:").unwrap())
            .await
            .unwrap();
        let mut before = sqlx::migrate!("./migrations/sqlite");
        before.migrations = Cow::Owned(
            before
                .migrations
                .iter()
                .filter(|m| m.version < METHOD_COLUMN)
                .cloned()
                .collect(),
        );
        assert!(before.migrations.len() < sqlx::migrate!("./migrations/sqlite").migrations.len());
        before.run(&pool).await.unwrap();
        sqlx::query(
            "INSERT INTO recordings (id, name, fps, created_at) VALUES ('r', 'r', 100, 'now')",
        )
        .execute(&pool)
        .await
        .unwrap();
        for (id, spec) in [
            ("pme", r#"{"method":"pme","rois":[]}"#),
            ("template", r#"{"method":"template","rois":[]}"#),
            ("default", r#"{"rois":[]}"#),
        ] {
            sqlx::query(
                "INSERT INTO jobs (id, recording_id, spec, max_attempts, created_at) \
                 VALUES (?, 'r', ?, 3, 'now')",
            )
            .bind(id)
            .bind(spec)
            .execute(&pool)
            .await
            .unwrap();
        }
        sqlx::migrate!("./migrations/sqlite")
            .run(&pool)
            .await
            .unwrap();
        let methods: Vec<(String, String)> =
            sqlx::query_as("SELECT id, method FROM jobs ORDER BY id")
                .fetch_all(&pool)
                .await
                .unwrap();
        let want = [
            ("default", "hed-pf"),
            ("pme", "pme"),
            ("template", "template"),
        ];
        let want: Vec<(String, String)> = want
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
        assert_eq!(methods, want);
    }
}
