//! Persistence: the SQLite database (the only place with SQL) and the frame files beside it.
//!
//! Layout of a data dir: `hedpf.sqlite` (WAL), `frames/<recording>/<index>.<ext>`, and
//! `tmp/` for uploads in flight (emptied at start; files are renamed out of it only once
//! complete, so no half-written frame is ever visible).

mod jobs;
mod recordings;
mod results;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};

use crate::ingest::FrameFiles;

pub use jobs::{JobRow, JobState, Lease, NewJob, Progress, Swept, now_ms};
pub use recordings::{
    FrameRow, NewRecording, PutOutcome, RecordingRow, RecordingState, SourceWarning, StoreError,
};
pub use results::{ModalPart, StoredResults};

/// Handle on one data dir: database pool plus frame files.
#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
    files: FrameFiles,
    /// Serialises the short check-and-commit step of frame writes, so that the
    /// "same recording shape" and "index free" checks cannot race.
    commit_lock: std::sync::Arc<tokio::sync::Mutex<()>>,
    crash_after_rename: bool,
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
        let store = Self {
            pool,
            files,
            commit_lock: Default::default(),
            crash_after_rename: false,
        };
        let removed = store.remove_orphan_files().await?;
        if removed > 0 {
            tracing::warn!(
                "removed {removed} frame file(s) that no committed frame references (left by a process that stopped mid-upload)"
            );
        }
        Ok(store)
    }

    /// Test hook: abort the process after an upload's files are renamed into `frames/`
    /// and before the transaction that indexes them commits (the crash window that
    /// [`Store::remove_orphan_files`] cleans up after).
    #[doc(hidden)]
    pub fn crash_after_rename(&mut self, crash: bool) {
        self.crash_after_rename = crash;
    }

    /// Removes every file under `frames/` that no frame row references, and the folders
    /// of recordings that no longer exist. A process stopped between moving an upload's
    /// files into place and committing their rows leaves such files; run at start,
    /// before any request is served. Returns how many files were removed.
    pub async fn remove_orphan_files(&self) -> anyhow::Result<u64> {
        let referenced: Vec<(String,)> = sqlx::query_as("SELECT file FROM frames")
            .fetch_all(&self.pool)
            .await?;
        let referenced: std::collections::HashSet<String> =
            referenced.into_iter().map(|(f,)| f).collect();
        let files = self.files.clone();
        let removed =
            tokio::task::spawn_blocking(move || files.remove_unreferenced(&referenced)).await??;
        Ok(removed)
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
