//! The queue on each backend (SQLite, and PostgreSQL on a private server started as the
//! tests start theirs): how many jobs a second the workers claim and finish, and how long
//! a submitted job waits before a worker starts it. `cargo bench --bench queue`.
//!
//! 1. The queue alone, through the store's traits: 200 queued jobs, 1, 2 and 4 workers
//!    each claiming and finishing (with a small result) until none is left.
//! 2. Short real jobs through the real `hedpf serve`: a 16-frame 96×96 square, its two
//!    edge ROIs, 100 particles; 24 submitted at once over HTTP to a service with 1, 2
//!    and 4 workers, timed from the first job's creation to the last one's finish.
//! 3. Submit-to-running latency (the job row's `started_at` − `created_at`) of 30 jobs
//!    one after another, to an idle worker: posted to the service's own API (its queue
//!    wakes a worker in-process), and made by another process's store handle (as another
//!    API node would): PostgreSQL's NOTIFY wakes the worker, SQLite's worker finds it on
//!    its next one-second poll.

#[path = "../tests/common/postgres.rs"]
mod postgres;
#[path = "../tests/common/server.rs"]
mod server;

use std::sync::Arc;
use std::time::{Duration, Instant};

use hedpf::report::{Documents, ModalDocuments};
use hedpf::store::{NewJob, NewRecording, PgStore, Progress, SqliteStore, Store};
use hedpf::synth::{Scene, Square};
use serde_json::Value;
use server::{Server, job_spec};

/// A backend's name, how to open a second handle on it, and its config.
struct Backend {
    name: &'static str,
    url: Option<String>,
}

impl Backend {
    /// The same backend, empty: a new database on PostgreSQL (SQLite's are new data dirs).
    async fn fresh(&self) -> Backend {
        let url = match &self.url {
            Some(_) => Some(postgres::server().unwrap().fresh_database().await),
            None => None,
        };
        Backend {
            name: self.name,
            url,
        }
    }

    async fn open(&self, dir: &std::path::Path) -> Store {
        match &self.url {
            Some(url) => Arc::new(PgStore::open(url, dir).await.unwrap()),
            None => Arc::new(SqliteStore::open(dir).await.unwrap()),
        }
    }
}

async fn backends() -> Vec<Backend> {
    let mut all = vec![Backend {
        name: "SQLite",
        url: None,
    }];
    if let Some(server) = postgres::server() {
        all.push(Backend {
            name: "PostgreSQL",
            url: Some(server.fresh_database().await),
        });
    }
    all
}

fn documents() -> Documents {
    Documents {
        displacements: r#"{"series":[]}"#.into(),
        modal: ModalDocuments {
            spectra: "[]".into(),
            frequencies: r#"{"modes":[]}"#.into(),
            report: r#"{"rois":[]}"#.into(),
        },
        previews: Vec::new(),
    }
}

/// Part 1: jobs a second claimed and finished by `workers` tasks on `store`.
async fn queue_alone(store: &Store, workers: usize) -> f64 {
    let recording = store
        .create_recording(NewRecording {
            name: "bench".into(),
            fps: 100.0,
            pixel_size_mm: None,
            notes: None,
            idempotency_key: None,
            lab: hedpf::store::DEFAULT_LAB.into(),
        })
        .await
        .unwrap()
        .0
        .id;
    const JOBS: usize = 200;
    for _ in 0..JOBS {
        store
            .create_job(NewJob {
                recording_id: recording.clone(),
                spec: "{}".into(),
                method: "hed-pf".into(),
                idempotency_key: None,
                max_attempts: 3,
                frames: 1,
                lab: hedpf::store::DEFAULT_LAB.into(),
            })
            .await
            .unwrap();
    }
    let started = Instant::now();
    let tasks: Vec<_> = (0..workers)
        .map(|w| {
            let store = store.clone();
            tokio::spawn(async move {
                let worker = format!("bench-{w}");
                let done = Progress {
                    stage: "done".into(),
                    done: 1,
                    total: 1,
                };
                let mut n = 0;
                while let Some(job) = store.claim_job(&worker, 60_000).await.unwrap() {
                    assert!(
                        store
                            .finish_succeeded(&job.id, &worker, &documents(), &done)
                            .await
                            .unwrap()
                    );
                    n += 1;
                }
                n
            })
        })
        .collect();
    let mut total = 0;
    for t in tasks {
        total += t.await.unwrap();
    }
    assert_eq!(total, JOBS);
    JOBS as f64 / started.elapsed().as_secs_f64()
}

/// The real `hedpf serve` on `backend` with `workers` workers, over `dir`.
fn service(backend: &Backend, workers: usize, dir: &std::path::Path) -> Server {
    let workers = workers.to_string();
    let mut env = vec![("HEDPF_WORKERS", workers.as_str())];
    if let Some(url) = &backend.url {
        env.push(("HEDPF_DATABASE_URL", url));
    }
    server::start(dir, &env)
}

/// The short square: 16 frames of 96×96, its two edge ROIs.
fn short_square() -> Square {
    Square {
        width: 96,
        height: 96,
        side: 40.0,
        frames: 16,
        ..Square::default()
    }
}

fn seconds(rfc3339: &Value) -> f64 {
    let t = time::OffsetDateTime::parse(
        rfc3339.as_str().unwrap(),
        &time::format_description::well_known::Rfc3339,
    )
    .unwrap();
    t.unix_timestamp_nanos() as f64 * 1e-9
}

/// How long a finished job waited for a worker, ms.
fn waited_ms(job: &Value) -> f64 {
    (seconds(&job["started_at"]) - seconds(&job["created_at"])) * 1e3
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[tokio::main(flavor = "multi_thread", worker_threads = 4)]
async fn main() {
    println!(
        "| backend | queue alone, 1 / 2 / 4 workers (jobs/s) | short jobs, 1 / 2 / 4 workers (jobs/s) | submit → running, own API: p50 / p99 (ms) | made by another process: p50 / p99 (ms) |"
    );
    println!("|---|---|---|---|---|");
    for backend in backends().await {
        let mut alone = Vec::new();
        for workers in [1, 2, 4] {
            let dir = tempfile::tempdir().unwrap();
            let store = backend.fresh().await.open(dir.path()).await;
            alone.push(queue_alone(&store, workers).await);
            store.close().await;
        }

        let mut short = Vec::new();
        for workers in [1, 2, 4] {
            let dir = tempfile::tempdir().unwrap();
            let mut server = service(&backend.fresh().await, workers, dir.path());
            let scene = short_square();
            let recording = server.upload(&scene).await;
            let spec = job_spec(&recording, &scene.truth(), 100);
            let mut ids = Vec::new();
            for _ in 0..24 {
                ids.push(server.submit(&spec).await);
            }
            // From the first job's creation to the last one's finish, as the rows say.
            let (mut first, mut last) = (f64::INFINITY, f64::NEG_INFINITY);
            for id in &ids {
                let job = server.wait_finished(id).await;
                assert_eq!(job["state"], "succeeded", "{job}");
                first = first.min(seconds(&job["created_at"]));
                last = last.max(seconds(&job["finished_at"]));
            }
            short.push(ids.len() as f64 / (last - first));
            server.terminate();
        }

        let backend = backend.fresh().await;
        let dir = tempfile::tempdir().unwrap();
        let mut server = service(&backend, 1, dir.path());
        let scene = short_square();
        let recording = server.upload(&scene).await;
        let spec = job_spec(&recording, &scene.truth(), 100);
        let mut own = Vec::new();
        let mut accepted = String::new();
        for _ in 0..30 {
            let id = server.submit(&spec).await;
            let job = server.wait_finished(&id).await;
            own.push(waited_ms(&job));
            accepted = job["spec"].to_string();
        }
        // Another process's handle on the same database (and, for SQLite, file).
        let other = backend.open(dir.path()).await;
        let mut elsewhere = Vec::new();
        for _ in 0..30 {
            // Idle first: the worker is waiting, not in the middle of its last job's end.
            tokio::time::sleep(Duration::from_millis(50)).await;
            let (job, _) = other
                .create_job(NewJob {
                    recording_id: recording.clone(),
                    spec: accepted.clone(),
                    method: "hed-pf".into(),
                    idempotency_key: None,
                    max_attempts: 3,
                    frames: 16,
                    lab: hedpf::store::DEFAULT_LAB.into(),
                })
                .await
                .unwrap();
            elsewhere.push(waited_ms(&server.wait_finished(&job.id).await));
        }
        server.terminate();
        own.sort_by(f64::total_cmp);
        elsewhere.sort_by(f64::total_cmp);
        let list = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:.0}"))
                .collect::<Vec<_>>()
                .join(" / ")
        };
        println!(
            "| {} | {} | {} | {:.1} / {:.1} | {:.1} / {:.1} |",
            backend.name,
            list(&alone),
            list(&short),
            percentile(&own, 0.5),
            percentile(&own, 0.99),
            percentile(&elsewhere, 0.5),
            percentile(&elsewhere, 0.99),
        );
    }
    if postgres::server().is_none() {
        println!("(PostgreSQL is not installed here: SQLite alone)");
    }
}
