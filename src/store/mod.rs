//! Persistence: the SQLite database (the only place with SQL) and the frame files beside it.
//!
//! Layout of a data dir: `hedpf.sqlite` (WAL), `frames/<recording>/<index>.<ext>`, and
//! `tmp/` for uploads in flight (emptied at start; files are renamed out of it only once
//! complete, so no half-written frame is ever visible).

mod frame_files;
mod jobs;
mod recordings;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};

pub use frame_files::{FrameFiles, TempFile};
pub use jobs::{
    JobRow, JobState, Lease, ModalDocuments, ModalPart, NewJob, Progress, ResultDocuments,
    StoredPreview, StoredResults, Swept, now_ms,
};
pub use recordings::{
    FrameRow, NewFrame, NewRecording, PutOutcome, RecordingRow, RecordingState, SourceWarning,
    StoreError,
};

/// Handle on one data dir: database pool plus frame files.
#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
    files: FrameFiles,
    /// Serialises the short check-and-commit step of frame writes, so that the
    /// "same recording shape" and "index free" checks cannot race.
    commit_lock: std::sync::Arc<tokio::sync::Mutex<()>>,
}

impl Store {
    /// Opens (creating if needed) the data dir and applies pending migrations.
    pub async fn open(data_dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(data_dir)?;
        let files = FrameFiles::open(data_dir)?;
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
        sqlx::migrate!("./migrations").run(&pool).await?;
        Ok(Self {
            pool,
            files,
            commit_lock: Default::default(),
        })
    }

    pub fn files(&self) -> &FrameFiles {
        &self.files
    }

    /// `PRAGMA integrity_check`, for tests and the readiness probe.
    pub async fn integrity_check(&self) -> Result<String, StoreError> {
        let (result,): (String,) = sqlx::query_as("PRAGMA integrity_check")
            .fetch_one(&self.pool)
            .await?;
        Ok(result)
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }
}
