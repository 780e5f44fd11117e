//! The contract of the store and the queue, checked through their traits alone: what
//! every backend must do for the API and the workers to be right on it. Each test runs
//! on every backend of [`backends`] (SQLite, PostgreSQL, PostgreSQL with an object
//! store), with the same assertions.

#[path = "common/postgres.rs"]
mod postgres;
#[path = "common/s3.rs"]
mod s3;

use std::sync::Arc;
use std::time::Duration;

use hedpf::error_code::ErrorCode;
use hedpf::ingest::{FrameFiles, NewFrame};
use hedpf::objects::{ObjectError, ObjectFrames};
use hedpf::report::{Documents, ModalDocuments, Preview};
use hedpf::store::{
    JobRow, JobState, Lease, NewAudit, NewJob, NewRecording, PgStore, Progress, PutOutcome,
    SourceWarning, SqliteStore, Store, StoreError, Swept, now_ms,
};

/// A fresh, empty store of each backend, with what keeps it alive: SQLite, PostgreSQL on
/// the test process's own server (see `common/postgres.rs`), and PostgreSQL with the
/// frames in a bucket of the test process's S3 server (see `common/s3.rs`).
async fn backends() -> Vec<(&'static str, Store, tempfile::TempDir)> {
    let dir = tempfile::tempdir().unwrap();
    let sqlite = SqliteStore::open(dir.path()).await.unwrap();
    let mut all: Vec<(&'static str, Store, tempfile::TempDir)> =
        vec![("sqlite", Arc::new(sqlite), dir)];
    if let Some(server) = postgres::server() {
        let dir = tempfile::tempdir().unwrap();
        let url = server.fresh_database().await;
        let pg = PgStore::open(&url, dir.path()).await.unwrap();
        all.push(("postgres", Arc::new(pg), dir));
        // PostgreSQL with the frames in an object store.
        if let Some(s3) = s3::server() {
            let dir = tempfile::tempdir().unwrap();
            let objects = ObjectFrames::connect(&s3.fresh_bucket().await)
                .await
                .unwrap();
            let files = FrameFiles::open(dir.path())
                .unwrap()
                .with_objects(objects, 1 << 30);
            let url = server.fresh_database().await;
            let pg = PgStore::open_with(&url, files).await.unwrap();
            all.push(("postgres+s3", Arc::new(pg), dir));
        }
    }
    let names: Vec<&str> = all.iter().map(|(name, ..)| *name).collect();
    eprintln!("backends: {names:?}");
    all
}

/// A frame of `bytes`, spooled through the store's own folder as an upload is.
fn frame(store: &Store, bytes: &[u8], width: u32, height: u32) -> NewFrame {
    let mut temp = store.files().temp_file().unwrap();
    temp.write_all(bytes).unwrap();
    let sha256 = temp.finish().unwrap();
    NewFrame {
        temp,
        sha256,
        size: bytes.len() as u64,
        width,
        height,
        bit_depth: 8,
        channels: 1,
        format: "png",
    }
}

fn new_recording(name: &str) -> NewRecording {
    NewRecording {
        name: name.into(),
        fps: 250.0,
        pixel_size_mm: Some(0.1),
        notes: None,
        idempotency_key: None,
        lab: hedpf::store::DEFAULT_LAB.into(),
    }
}

/// A sealed recording of `frames` 4×3 frames.
async fn sealed(store: &Store, frames: usize) -> String {
    let id = store
        .create_recording(new_recording("r"))
        .await
        .unwrap()
        .0
        .id;
    let batch = (0..frames)
        .map(|i| frame(store, format!("frame {i}").as_bytes(), 4, 3))
        .collect();
    store.append_frames(&id, batch, 100, &[]).await.unwrap();
    store.seal(&id).await.unwrap();
    id
}

fn new_job(recording: &str, spec: &str, key: Option<&str>, max_attempts: u32) -> NewJob {
    NewJob {
        recording_id: recording.into(),
        spec: spec.into(),
        method: "hed-pf".into(),
        idempotency_key: key.map(String::from),
        max_attempts,
        frames: 3,
        lab: hedpf::store::DEFAULT_LAB.into(),
    }
}

/// A new queued job of `recording` with an empty spec and no idempotency key.
async fn queued(store: &Store, recording: &str, max_attempts: u32) -> JobRow {
    store
        .create_job(new_job(recording, "{}", None, max_attempts))
        .await
        .unwrap()
        .0
}

fn progress(stage: &str, done: u64) -> Progress {
    Progress {
        stage: stage.into(),
        done,
        total: 3,
    }
}

#[tokio::test]
async fn a_recording_is_made_once_per_idempotency_key() {
    for (backend, store, _dir) in backends().await {
        let keyed = |name: &str| NewRecording {
            idempotency_key: Some("upload-1".into()),
            lab: hedpf::store::DEFAULT_LAB.into(),
            ..new_recording(name)
        };
        let (first, created) = store.create_recording(keyed("beam")).await.unwrap();
        assert!(created, "{backend}");
        let (again, created) = store.create_recording(keyed("beam")).await.unwrap();
        assert_eq!(
            (again.id.as_str(), created),
            (first.id.as_str(), false),
            "{backend}"
        );
        match store.create_recording(keyed("other")).await {
            Err(StoreError::IdempotencyKeyReused { key, first: made }) => {
                assert_eq!(
                    (key.as_str(), made),
                    ("upload-1", format!("recording {}", first.id))
                )
            }
            other => panic!("{backend}: a reused key with another name gave {other:?}"),
        }
        // Without a key, every create makes one.
        let a = store.create_recording(new_recording("beam")).await.unwrap();
        let b = store.create_recording(new_recording("beam")).await.unwrap();
        assert!(a.1 && b.1 && a.0.id != b.0.id, "{backend}");
        let (_, total) = store.list_recordings(None, 10, 0).await.unwrap();
        assert_eq!(total, 3, "{backend}");
    }
}

#[tokio::test]
async fn a_recording_fills_seals_and_is_deleted_with_its_files() {
    for (backend, store, _dir) in backends().await {
        let (row, created) = store.create_recording(new_recording("beam")).await.unwrap();
        assert!(created);
        let id = row.id.clone();
        assert_eq!(
            (row.state.as_str(), row.frame_count),
            ("open", 0),
            "{backend}"
        );
        assert_eq!(store.recording(&id).await.unwrap().name, "beam");
        assert!(matches!(store.seal(&id).await, Err(StoreError::Empty)));

        // Frames may come in any order; sealing needs all of 0..n-1.
        let one = frame(&store, b"one", 4, 3);
        let one_sha = one.sha256.clone();
        let put = store.put_frame(&id, 1, one, 100).await.unwrap();
        assert_eq!(put, PutOutcome::Created, "{backend}");
        match store.seal(&id).await {
            Err(StoreError::FramesMissing {
                count: 1,
                max_index: 1,
                first_missing: 0,
            }) => {}
            other => panic!("{backend}: sealing with frame 0 missing gave {other:?}"),
        }
        let zero = frame(&store, b"zero", 4, 3);
        assert_eq!(
            store.put_frame(&id, 0, zero, 100).await.unwrap(),
            PutOutcome::Created
        );

        // A retry with the same bytes changes nothing; other bytes or another size are
        // refused, and so is an index past the limit.
        let again = frame(&store, b"one", 4, 3);
        assert_eq!(
            store.put_frame(&id, 1, again, 100).await.unwrap(),
            PutOutcome::Unchanged
        );
        let other = frame(&store, b"not one", 4, 3);
        match store.put_frame(&id, 1, other, 100).await {
            Err(StoreError::FrameConflict { index: 1, existing }) => assert_eq!(existing, one_sha),
            other => panic!("{backend}: other bytes at a stored index gave {other:?}"),
        }
        let bigger = frame(&store, b"two", 5, 3);
        assert!(matches!(
            store.put_frame(&id, 2, bigger, 100).await,
            Err(StoreError::SizeMismatch { index: 2, .. })
        ));
        let far = frame(&store, b"far", 4, 3);
        assert!(matches!(
            store.put_frame(&id, 100, far, 100).await,
            Err(StoreError::TooManyFrames {
                limit: 100,
                index: 100
            })
        ));
        assert_eq!(
            store.existing_sha(&id, 1).await.unwrap(),
            Some(one_sha.clone())
        );
        assert_eq!(store.existing_sha(&id, 2).await.unwrap(), None);
        assert_eq!(store.frame(&id, 0).await.unwrap().size, 4);
        // The frame list, in index order whatever the upload order, paged.
        let (page, total) = store.list_frames(&id, 1, 1).await.unwrap();
        assert_eq!((page.len(), total), (1, 2), "{backend}");
        assert_eq!(
            (page[0].idx, page[0].sha256.as_str()),
            (1, one_sha.as_str())
        );
        let (page, _) = store.list_frames(&id, 10, 0).await.unwrap();
        assert_eq!(page.iter().map(|f| f.idx).collect::<Vec<_>>(), [0, 1]);
        assert!(matches!(
            store.list_frames("no-such", 10, 0).await,
            Err(StoreError::RecordingNotFound(_))
        ));
        assert!(matches!(
            store.frame(&id, 2).await,
            Err(StoreError::FrameNotFound { index: 2, .. })
        ));

        let row = store.seal(&id).await.unwrap();
        assert_eq!(
            (row.state.as_str(), row.frame_count, row.width),
            ("sealed", 2, Some(4))
        );
        assert_eq!(
            store.seal(&id).await.unwrap().frame_count,
            2,
            "sealing twice"
        );
        let late = frame(&store, b"late", 4, 3);
        assert!(matches!(
            store.put_frame(&id, 2, late, 100).await,
            Err(StoreError::Sealed(_))
        ));

        // The files, in index order, hold the bytes given, checked against their rows.
        let files = store.frame_files(&id).await.unwrap();
        let mut contents = Vec::new();
        for f in &files {
            let bytes = store.files().read(&f.file, f.size as u64, &f.sha256).await;
            contents.push(bytes.unwrap());
        }
        assert_eq!(
            contents,
            vec![b"zero".to_vec(), b"one".to_vec()],
            "{backend}"
        );
        assert!(files.iter().all(|f| f.bit_depth == 8));

        // Deleting takes the row and the files; nothing else is touched.
        let kept = sealed(&store, 2).await;
        let (page, total) = store.list_recordings(None, 1, 0).await.unwrap();
        assert_eq!((page.len(), total), (1, 2));
        assert_eq!(page[0].id, kept, "newest first");
        store.delete_recording(&id).await.unwrap();
        assert!(matches!(
            store.recording(&id).await,
            Err(StoreError::RecordingNotFound(_))
        ));
        for f in &files {
            let read = store.files().read(&f.file, f.size as u64, &f.sha256).await;
            assert!(
                matches!(read, Err(ObjectError::Missing(_))),
                "{backend}: {} left",
                f.file
            );
        }
        assert_eq!(store.frame_files(&kept).await.unwrap().len(), 2);
        assert_eq!(store.integrity_check().await.unwrap(), "ok");
    }
}

#[tokio::test]
async fn appending_is_all_or_nothing_and_keeps_each_warning_once() {
    for (backend, store, _dir) in backends().await {
        let id = store
            .create_recording(new_recording("v"))
            .await
            .unwrap()
            .0
            .id;
        let warning = SourceWarning {
            code: "lossy_codec".into(),
            message: "h264".into(),
        };
        let batch = vec![frame(&store, b"a", 4, 3), frame(&store, b"b", 4, 3)];
        let added = store
            .append_frames(&id, batch, 100, std::slice::from_ref(&warning))
            .await
            .unwrap();
        assert_eq!(added, (2, 2), "{backend}");
        // A batch with one frame of another size adds none of them.
        let batch = vec![frame(&store, b"c", 4, 3), frame(&store, b"d", 9, 9)];
        assert!(
            store.append_frames(&id, batch, 100, &[]).await.is_err(),
            "{backend}"
        );
        assert_eq!(store.recording(&id).await.unwrap().frame_count, 2);
        // Past the frame limit: none either.
        let batch = vec![frame(&store, b"e", 4, 3), frame(&store, b"f", 4, 3)];
        assert!(matches!(
            store.append_frames(&id, batch, 3, &[]).await,
            Err(StoreError::TooManyFrames { limit: 3, .. })
        ));
        let batch = vec![frame(&store, b"g", 4, 3)];
        let added = store
            .append_frames(&id, batch, 100, std::slice::from_ref(&warning))
            .await
            .unwrap();
        assert_eq!(added, (1, 3));
        let warnings: Vec<SourceWarning> =
            serde_json::from_str(&store.recording(&id).await.unwrap().warnings).unwrap();
        assert_eq!(warnings, vec![warning], "{backend}: the warning once");
    }
}

#[tokio::test]
async fn a_job_is_made_once_per_idempotency_key_and_holds_its_recording() {
    for (backend, store, _dir) in backends().await {
        let recording = sealed(&store, 3).await;
        let spec = r#"{"rois":[]}"#;
        let (first, created) = store
            .create_job(new_job(&recording, spec, Some("k1"), 3))
            .await
            .unwrap();
        assert!(created, "{backend}");
        assert_eq!(first.state(), JobState::Queued);
        assert_eq!((first.progress_done, first.progress_total), (0, 3));
        let (again, created) = store
            .create_job(new_job(&recording, spec, Some("k1"), 3))
            .await
            .unwrap();
        assert!(!created);
        assert_eq!(again.id, first.id, "{backend}: the key's job");
        assert!(matches!(
            store
                .create_job(new_job(&recording, r#"{"rois":[1]}"#, Some("k1"), 3))
                .await,
            Err(StoreError::IdempotencyKeyReused { .. })
        ));
        assert!(matches!(
            store.create_job(new_job("nowhere", spec, None, 3)).await,
            Err(StoreError::RecordingNotFound(_))
        ));
        let (second, _) = store
            .create_job(new_job(&recording, spec, None, 3))
            .await
            .unwrap();

        // Listed newest first, by state and recording, with totals.
        let (page, total) = store
            .list_jobs(None, Some(JobState::Queued), Some(&recording), 1, 0)
            .await
            .unwrap();
        assert_eq!((page[0].id.as_str(), total), (second.id.as_str(), 2));
        let (page, total) = store.list_jobs(None, None, None, 10, 1).await.unwrap();
        assert_eq!((page.len(), total), (1, 2));
        let (_, total) = store
            .list_jobs(None, Some(JobState::Running), None, 10, 0)
            .await
            .unwrap();
        assert_eq!(total, 0);

        // A recording with jobs to do is not deleted; a cancelled job no longer holds it.
        assert_eq!(store.active_jobs_of(&recording).await.unwrap(), 2);
        assert!(matches!(
            store.delete_recording(&recording).await,
            Err(StoreError::RecordingInUse { jobs: 2, .. })
        ));
        let cancelled = store.request_cancel(&first.id).await.unwrap();
        assert_eq!(cancelled.state(), JobState::Cancelled, "{backend}");
        assert_eq!(
            store.request_cancel(&first.id).await.unwrap().state(),
            JobState::Cancelled,
            "cancelling twice"
        );
        assert_eq!(store.active_jobs_of(&recording).await.unwrap(), 1);
        assert!(matches!(
            store.job("nope").await,
            Err(StoreError::JobNotFound(_))
        ));
    }
}

fn documents() -> Documents {
    Documents {
        displacements: r#"{"series":[]}"#.into(),
        modal: ModalDocuments {
            spectra: "[]".into(),
            frequencies: r#"{"modes":[]}"#.into(),
            report: r#"{"rois":[]}"#.into(),
        },
        previews: vec![
            Preview {
                band: 0,
                roi: "left".into(),
                frames: vec![0, 2],
                png: vec![1, 2, 3],
            },
            Preview {
                band: 0,
                roi: "right".into(),
                frames: vec![0, 2],
                png: vec![4, 5],
            },
        ],
    }
}

#[tokio::test]
async fn workers_claim_oldest_first_and_only_the_lease_holder_finishes() {
    for (backend, store, _dir) in backends().await {
        let recording = sealed(&store, 3).await;
        let a = queued(&store, &recording, 3).await;
        let b = queued(&store, &recording, 3).await;
        let claimed = store.claim_job("w1", 60_000).await.unwrap().unwrap();
        assert_eq!(claimed.id, a.id, "{backend}: the oldest first");
        assert_eq!(
            (
                claimed.state(),
                claimed.attempts,
                claimed.worker_id.as_deref()
            ),
            (JobState::Running, 1, Some("w1"))
        );
        assert_eq!(
            store.claim_job("w2", 60_000).await.unwrap().unwrap().id,
            b.id
        );
        assert!(store.claim_job("w3", 60_000).await.unwrap().is_none());

        // The holder's heartbeat renews and records progress; another worker's does not.
        let lease = store
            .heartbeat(&a.id, "w1", 60_000, &progress("track", 2))
            .await
            .unwrap();
        assert_eq!(
            lease,
            Lease::Held {
                cancel_requested: false
            }
        );
        let row = store.job(&a.id).await.unwrap();
        assert_eq!(
            (row.progress_stage.as_str(), row.progress_done),
            ("track", 2)
        );
        assert_eq!(
            store
                .heartbeat(&a.id, "w2", 60_000, &progress("track", 3))
                .await
                .unwrap(),
            Lease::Lost
        );
        assert!(matches!(
            store.displacements(&a.id).await,
            Err(StoreError::JobNotFinished { .. })
        ));

        // Only the holder stores results, in one step with the state.
        let docs = documents();
        let done = progress("done", 3);
        assert!(
            !store
                .finish_succeeded(&a.id, "w2", &docs, &done)
                .await
                .unwrap()
        );
        assert!(
            store
                .finish_succeeded(&a.id, "w1", &docs, &done)
                .await
                .unwrap()
        );
        assert_eq!(store.job(&a.id).await.unwrap().state(), JobState::Succeeded);
        assert_eq!(
            store.displacements(&a.id).await.unwrap(),
            docs.displacements
        );
        let results = store.results(&a.id).await.unwrap();
        assert_eq!(results.modal, Some(docs.modal.clone()), "{backend}");
        assert_eq!(results.spec, "{}");
        let first = store.preview(&a.id, 0, None).await.unwrap().unwrap();
        assert_eq!((first.roi.as_str(), first.png), ("left", vec![1, 2, 3]));
        let right = store
            .preview(&a.id, 0, Some("right"))
            .await
            .unwrap()
            .unwrap();
        assert_eq!((right.frames, right.png), (vec![0, 2], vec![4, 5]));
        assert!(store.preview(&a.id, 1, None).await.unwrap().is_none());
        assert!(matches!(
            store.request_cancel(&a.id).await,
            Err(StoreError::JobFinished { .. })
        ));

        // A cancel asked of a running job reaches its worker by the heartbeat; the
        // worker's success is then refused, and it ends the job cancelled.
        let row = store.request_cancel(&b.id).await.unwrap();
        assert_eq!(
            (row.state(), row.cancel_requested),
            (JobState::Running, true)
        );
        assert_eq!(
            store
                .heartbeat(&b.id, "w2", 60_000, &progress("track", 1))
                .await
                .unwrap(),
            Lease::Held {
                cancel_requested: true
            }
        );
        assert!(
            !store
                .finish_succeeded(&b.id, "w2", &docs, &done)
                .await
                .unwrap()
        );
        assert!(
            store
                .finish_unsuccessful(&b.id, "w2", JobState::Cancelled, None, &done)
                .await
                .unwrap()
        );
        let row = store.job(&b.id).await.unwrap();
        assert_eq!(row.state(), JobState::Cancelled, "{backend}");
        assert!(row.finished_at.is_some());
    }
}

#[tokio::test]
async fn a_failed_job_keeps_its_code_and_a_requeued_one_waits_its_turn() {
    for (backend, store, _dir) in backends().await {
        let recording = sealed(&store, 3).await;
        let job = queued(&store, &recording, 3).await;
        store.claim_job("w1", 60_000).await.unwrap().unwrap();

        // A transient failure: queued again, claimable only from `not_before`, the
        // attempt counted and the reason kept.
        let later = now_ms() + 60_000;
        let why = Some((ErrorCode::EdgeModelUnavailable, "the model folder was busy"));
        assert!(!store.requeue(&job.id, "w2", later, why).await.unwrap());
        assert!(store.requeue(&job.id, "w1", later, why).await.unwrap());
        let row = store.job(&job.id).await.unwrap();
        assert_eq!(
            (row.state(), row.attempts, row.error_code.as_deref()),
            (JobState::Queued, 1, Some("edge_model_unavailable")),
            "{backend}"
        );
        assert!(
            store.claim_job("w1", 60_000).await.unwrap().is_none(),
            "not before its time"
        );

        // Released at shutdown: claimable at once, the attempt not counted.
        let other = queued(&store, &recording, 3).await;
        assert_eq!(
            store.claim_job("w1", 60_000).await.unwrap().unwrap().id,
            other.id
        );
        assert!(store.requeue(&other.id, "w1", 0, None).await.unwrap());
        let row = store.job(&other.id).await.unwrap();
        assert_eq!(
            (row.state(), row.attempts),
            (JobState::Queued, 0),
            "{backend}"
        );

        // A failure ends it with its stable code.
        store.claim_job("w1", 60_000).await.unwrap().unwrap();
        let failed = Some((ErrorCode::InvalidJobSpec, "roi a is outside the frame"));
        assert!(
            store
                .finish_unsuccessful(
                    &other.id,
                    "w1",
                    JobState::Failed,
                    failed,
                    &progress("track", 0)
                )
                .await
                .unwrap()
        );
        let row = store.job(&other.id).await.unwrap();
        assert_eq!(
            (
                row.state(),
                row.error_code.as_deref(),
                row.error_detail.as_deref()
            ),
            (
                JobState::Failed,
                Some("invalid_job_spec"),
                Some("roi a is outside the frame")
            )
        );
        assert!(
            !store
                .finish_unsuccessful(
                    &other.id,
                    "w1",
                    JobState::Failed,
                    failed,
                    &progress("track", 0)
                )
                .await
                .unwrap(),
            "a finished job is not finished again"
        );
    }
}

#[tokio::test]
async fn the_sweep_requeues_a_dead_workers_job_until_its_attempts_run_out() {
    for (backend, store, _dir) in backends().await {
        let recording = sealed(&store, 3).await;
        let job = queued(&store, &recording, 2).await;
        let cancelled = queued(&store, &recording, 2).await;
        // Both claimed under a lease that runs out at once; one of them asked to cancel.
        store.claim_job("w1", 1).await.unwrap().unwrap();
        store.claim_job("w2", 1).await.unwrap().unwrap();
        store.request_cancel(&cancelled.id).await.unwrap();
        // A live lease is left alone.
        let live = queued(&store, &recording, 2).await;
        store.claim_job("w3", 60_000).await.unwrap().unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;

        let mut swept = store.sweep_expired_leases().await.unwrap();
        swept.sort_by(|a, b| a.id.cmp(&b.id));
        let mut want = vec![
            Swept {
                id: job.id.clone(),
                state: JobState::Queued,
            },
            Swept {
                id: cancelled.id.clone(),
                state: JobState::Cancelled,
            },
        ];
        want.sort_by(|a, b| a.id.cmp(&b.id));
        assert_eq!(swept, want, "{backend}");
        let row = store.job(&job.id).await.unwrap();
        assert_eq!(
            (row.attempts, row.error_code.as_deref(), row.worker_id),
            (1, Some("worker_lost"), None)
        );
        assert_eq!(
            store.job(&live.id).await.unwrap().state(),
            JobState::Running
        );
        // The dead worker's heartbeat learns it lost the job.
        assert_eq!(
            store
                .heartbeat(&job.id, "w1", 60_000, &progress("track", 1))
                .await
                .unwrap(),
            Lease::Lost
        );

        // The second attempt dies too: that was its last.
        assert_eq!(store.claim_job("w4", 1).await.unwrap().unwrap().id, job.id);
        tokio::time::sleep(Duration::from_millis(20)).await;
        let swept = store.sweep_expired_leases().await.unwrap();
        assert_eq!(
            swept,
            vec![Swept {
                id: job.id.clone(),
                state: JobState::Failed
            }],
            "{backend}"
        );
        let row = store.job(&job.id).await.unwrap();
        assert_eq!((row.state(), row.attempts), (JobState::Failed, 2));
        assert!(row.finished_at.is_some());
        assert!(store.sweep_expired_leases().await.unwrap().is_empty());
    }
}

/// Several workers (processes, on PostgreSQL) claiming at once: every job is taken, and
/// none twice.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_claims_take_each_job_once() {
    for (backend, store, _dir) in backends().await {
        let recording = sealed(&store, 3).await;
        let mut made = Vec::new();
        for _ in 0..24 {
            made.push(queued(&store, &recording, 3).await.id);
        }
        let claimers: Vec<_> = (0..6)
            .map(|w| {
                let store = store.clone();
                tokio::spawn(async move {
                    let mut taken = Vec::new();
                    while let Some(job) = store.claim_job(&format!("w{w}"), 60_000).await.unwrap() {
                        assert_eq!(job.worker_id, Some(format!("w{w}")));
                        taken.push(job.id);
                    }
                    taken
                })
            })
            .collect();
        let mut taken = Vec::new();
        for c in claimers {
            taken.extend(c.await.unwrap());
        }
        taken.sort();
        made.sort();
        assert_eq!(taken, made, "{backend}: each job claimed exactly once");
    }
}

/// A delete and a job's admission racing on one recording: either the job came first
/// (and the delete is refused) or the delete did (and the job is refused); never a job
/// admitted onto a recording that is then deleted under it.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_delete_and_a_new_job_on_one_recording_never_both_succeed() {
    for (backend, store, _dir) in backends().await {
        let (mut jobs_first, mut deletes_first) = (0, 0);
        for _ in 0..12 {
            let recording = sealed(&store, 2).await;
            let (job, deleted) = tokio::join!(
                {
                    let (store, recording) = (store.clone(), recording.clone());
                    tokio::spawn(async move {
                        store.create_job(new_job(&recording, "{}", None, 3)).await
                    })
                },
                {
                    let (store, recording) = (store.clone(), recording.clone());
                    tokio::spawn(async move { store.delete_recording(&recording).await })
                }
            );
            match (job.unwrap(), deleted.unwrap()) {
                (Ok((job, true)), Err(StoreError::RecordingInUse { jobs: 1, .. })) => {
                    assert_eq!(store.job(&job.id).await.unwrap().state(), JobState::Queued);
                    jobs_first += 1;
                }
                (Err(StoreError::RecordingNotFound(_)), Ok(())) => {
                    let (_, total) = store
                        .list_jobs(None, None, Some(&recording), 10, 0)
                        .await
                        .unwrap();
                    assert_eq!(total, 0, "{backend}");
                    deletes_first += 1;
                }
                other => panic!("{backend}: job and delete gave {other:?}"),
            }
        }
        eprintln!("{backend}: job first {jobs_first}, delete first {deletes_first}");
        assert_eq!(jobs_first + deletes_first, 12, "{backend}");
    }
}

/// Writers racing on one recording: two frames for one index store one (the other is a
/// conflict), two appends take distinct indices, and a seal takes in exactly the frames
/// committed before it.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn racing_writers_of_one_recording_keep_its_index_whole() {
    for (backend, store, _dir) in backends().await {
        let id = store
            .create_recording(new_recording("r"))
            .await
            .unwrap()
            .0
            .id;
        let put = |bytes: &'static [u8]| {
            let (store, id) = (store.clone(), id.clone());
            tokio::spawn(async move {
                let f = frame(&store, bytes, 4, 3);
                store.put_frame(&id, 0, f, 100).await
            })
        };
        let (a, b) = tokio::join!(put(b"first"), put(b"second"));
        let outcomes = [a.unwrap(), b.unwrap()];
        let created = outcomes
            .iter()
            .filter(|o| matches!(o, Ok(PutOutcome::Created)))
            .count();
        let conflicts = outcomes
            .iter()
            .filter(|o| matches!(o, Err(StoreError::FrameConflict { index: 0, .. })))
            .count();
        assert_eq!((created, conflicts), (1, 1), "{backend}: {outcomes:?}");

        let append = |tag: &'static str| {
            let (store, id) = (store.clone(), id.clone());
            tokio::spawn(async move {
                let batch = (0..5)
                    .map(|i| frame(&store, format!("{tag} {i}").as_bytes(), 4, 3))
                    .collect();
                store.append_frames(&id, batch, 100, &[]).await
            })
        };
        let (a, b) = tokio::join!(append("a"), append("b"));
        let counts = [a.unwrap().unwrap(), b.unwrap().unwrap()];
        let mut finals: Vec<u64> = counts.iter().map(|(_, count)| *count).collect();
        finals.sort();
        assert_eq!(
            finals,
            vec![6, 11],
            "{backend}: the appends one after the other"
        );
        let (frames, total) = store.list_frames(&id, 100, 0).await.unwrap();
        let indices: Vec<i64> = frames.iter().map(|f| f.idx).collect();
        assert_eq!(indices, (0..11).collect::<Vec<i64>>(), "{backend}");
        assert_eq!(total, 11);

        let (sealed, late) = tokio::join!(
            {
                let (store, id) = (store.clone(), id.clone());
                tokio::spawn(async move { store.seal(&id).await })
            },
            put(b"late")
        );
        let sealed = sealed.unwrap().unwrap();
        let stored = store.list_frames(&id, 100, 0).await.unwrap().1;
        match late.unwrap() {
            Ok(PutOutcome::Created) => panic!("{backend}: frame 0 was already stored"),
            Err(StoreError::Sealed(_)) | Err(StoreError::FrameConflict { .. }) => {}
            other => panic!("{backend}: a put racing the seal gave {other:?}"),
        }
        assert_eq!(
            (sealed.frame_count as u64, stored),
            (11, 11),
            "{backend}: the seal counts what is stored"
        );
        assert_eq!(store.integrity_check().await.unwrap(), "ok", "{backend}");
    }
}

/// What one process commits reaches the others' feeds (PostgreSQL's LISTEN/NOTIFY), so
/// that a worker wakes for a job another process queued and an event stream follows a
/// job another process runs. SQLite, one process, has no feed.
#[tokio::test]
async fn changes_committed_by_one_process_reach_the_others() {
    for (backend, store, _dir) in backends().await {
        if backend == "sqlite" {
            assert!(store.job_changes().await.unwrap().is_none());
        }
    }
    let Some(server) = postgres::server() else {
        return;
    };
    let url = server.fresh_database().await;
    let (dir_a, dir_b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let a: Store = Arc::new(PgStore::open(&url, dir_a.path()).await.unwrap());
    let b: Store = Arc::new(PgStore::open(&url, dir_b.path()).await.unwrap());
    let mut feed = b
        .job_changes()
        .await
        .unwrap()
        .expect("PostgreSQL has a feed");
    let recording = sealed(&a, 2).await;
    let job = queued(&a, &recording, 3).await;
    let change = next_change(&mut feed).await;
    assert_eq!(
        (change.id.as_str(), change.state),
        (job.id.as_str(), JobState::Queued)
    );
    a.claim_job("elsewhere", 60_000).await.unwrap().unwrap();
    let change = next_change(&mut feed).await;
    assert_eq!(
        (change.id.as_str(), change.state),
        (job.id.as_str(), JobState::Running)
    );
    // A change rolled back is never announced: a finish by a worker without the lease.
    assert!(
        !a.finish_succeeded(&job.id, "nobody", &documents(), &progress("done", 3))
            .await
            .unwrap()
    );
    a.request_cancel(&job.id).await.unwrap();
    let change = next_change(&mut feed).await;
    assert_eq!(
        (change.id.as_str(), change.state),
        (job.id.as_str(), JobState::Running)
    );
    assert!(
        a.job(&job.id).await.unwrap().cancel_requested,
        "the cancel asked for is what was announced"
    );
}

/// The next change on `feed`, within 5 s.
async fn next_change(
    feed: &mut tokio::sync::mpsc::Receiver<hedpf::store::JobChange>,
) -> hedpf::store::JobChange {
    tokio::time::timeout(Duration::from_secs(5), feed.recv())
        .await
        .expect("a change within 5 s")
        .unwrap()
}

/// A seal over gaps names the first index missing after frame 0, and how many are stored.
#[tokio::test]
async fn a_seal_over_gaps_names_the_first_missing_frame() {
    for (backend, store, _dir) in backends().await {
        let id = store
            .create_recording(new_recording("gaps"))
            .await
            .unwrap()
            .0
            .id;
        for index in [0, 1, 3, 4, 6] {
            let f = frame(&store, format!("frame {index}").as_bytes(), 4, 3);
            store.put_frame(&id, index, f, 100).await.unwrap();
        }
        match store.seal(&id).await {
            Err(StoreError::FramesMissing {
                count: 5,
                max_index: 6,
                first_missing: 2,
            }) => {}
            other => panic!("{backend}: sealing frames 0, 1, 3, 4, 6 gave {other:?}"),
        }
        assert_eq!(
            store.recording(&id).await.unwrap().state,
            "open",
            "{backend}"
        );
    }
}

#[tokio::test]
async fn keys_audit_and_usage_are_kept_per_lab() {
    for (backend, store, _dir) in backends().await {
        assert!(!store.has_keys().await.unwrap(), "{backend}");
        let a = store
            .create_key("lab-a", false, &"a".repeat(64))
            .await
            .unwrap();
        let admin = store
            .create_key("ops", true, &"b".repeat(64))
            .await
            .unwrap();
        assert!(store.has_keys().await.unwrap());
        // Found by hash, with its lab and kind; one hash is one key.
        let found = store.active_key(&"a".repeat(64)).await.unwrap().unwrap();
        assert_eq!(
            (found.id.as_str(), found.lab.as_str(), found.admin),
            (a.id.as_str(), "lab-a", false)
        );
        assert!(store.active_key(&"c".repeat(64)).await.unwrap().is_none());
        assert!(
            store
                .create_key("lab-x", false, &"a".repeat(64))
                .await
                .is_err(),
            "{backend}: a hash twice"
        );
        let listed: Vec<_> = store
            .keys()
            .await
            .unwrap()
            .into_iter()
            .map(|k| k.id)
            .collect();
        assert_eq!(listed, vec![a.id.clone(), admin.id.clone()], "{backend}");
        // Revoked: no longer found, listed with when; revoking again changes nothing.
        let revoked = store.revoke_key(&a.id).await.unwrap();
        assert!(revoked.revoked_at.is_some());
        assert_eq!(store.revoke_key(&a.id).await.unwrap(), revoked);
        assert!(store.active_key(&"a".repeat(64)).await.unwrap().is_none());
        assert!(matches!(
            store.revoke_key("no-such-key").await,
            Err(StoreError::KeyNotFound(_))
        ));
        store.revoke_key(&admin.id).await.unwrap();
        assert!(
            store.has_keys().await.unwrap(),
            "{backend}: revoked keys still count"
        );

        // Recordings and jobs belong to their lab: listed per lab, counted in its usage.
        let in_lab = |name: &str, lab: &str| NewRecording {
            lab: lab.into(),
            ..new_recording(name)
        };
        let (ra, _) = store.create_recording(in_lab("a", "lab-a")).await.unwrap();
        let (rb, _) = store.create_recording(in_lab("b", "lab-b")).await.unwrap();
        let batch = vec![frame(&store, b"twelve bytes", 4, 3)];
        store.append_frames(&ra.id, batch, 100, &[]).await.unwrap();
        store.seal(&ra.id).await.unwrap();
        let (job, _) = store
            .create_job(NewJob {
                lab: "lab-a".into(),
                ..new_job(&ra.id, "{}", None, 3)
            })
            .await
            .unwrap();
        assert_eq!(job.lab, "lab-a");
        assert_eq!(store.recording(&rb.id).await.unwrap().lab, "lab-b");
        let (page, total) = store.list_recordings(Some("lab-a"), 10, 0).await.unwrap();
        assert_eq!(
            (page.len(), total, page[0].id.as_str()),
            (1, 1, ra.id.as_str())
        );
        assert_eq!(store.list_recordings(None, 10, 0).await.unwrap().1, 2);
        assert_eq!(
            store
                .list_jobs(Some("lab-b"), None, None, 10, 0)
                .await
                .unwrap()
                .1,
            0
        );
        assert_eq!(
            store
                .list_jobs(Some("lab-a"), None, None, 10, 0)
                .await
                .unwrap()
                .1,
            1
        );
        let usage = store.lab_usage("lab-a").await.unwrap();
        assert_eq!((usage.bytes, usage.active_jobs), (12, 1), "{backend}");
        let none = store.lab_usage("lab-c").await.unwrap();
        assert_eq!((none.bytes, none.active_jobs), (0, 0));

        // The audit log: newest first, per lab or all.
        for (action, lab, target) in [
            ("recording.created", "lab-a", ra.id.as_str()),
            ("recording.created", "lab-b", rb.id.as_str()),
            ("job.created", "lab-a", job.id.as_str()),
        ] {
            store
                .audit(NewAudit {
                    key_id: Some("k1".into()),
                    lab: lab.into(),
                    action,
                    target: target.into(),
                })
                .await
                .unwrap();
        }
        let all = store.audit_log(None, 10).await.unwrap();
        assert_eq!(all.len(), 3);
        assert_eq!(all[0].action, "job.created", "{backend}: newest first");
        let of_a: Vec<_> = store
            .audit_log(Some("lab-a"), 10)
            .await
            .unwrap()
            .into_iter()
            .map(|l| l.target)
            .collect();
        assert_eq!(of_a, vec![job.id.clone(), ra.id.clone()], "{backend}");
        assert_eq!(store.audit_log(None, 1).await.unwrap().len(), 1);
    }
}
