//! `hedpf worker` processes beside an API-only `hedpf serve --workers 0`, all real
//! processes: on one PostgreSQL with the frames in one S3 bucket, three workers run
//! twelve jobs while one of them is killed with SIGKILL mid-job, and every job succeeds
//! exactly once with the documents a one-process run gives; on SQLite, a worker shares
//! the API's data dir (its database file and its frames).

#[path = "common/postgres.rs"]
mod postgres;
#[path = "common/s3.rs"]
mod s3;
#[path = "common/server.rs"]
mod server;

use std::time::{Duration, Instant};

use hedpf::synth::{Scene, Square};
use serde_json::Value;
use sqlx::Connection;

use server::{Server, job_spec, start, start_worker};

/// The scene every job here runs on: long enough (per job, a second or more on this
/// machine) for a kill to land mid-job.
fn scene() -> Square {
    Square {
        frames: 160,
        noise_sigma: 2.0,
        seed: 11,
        ..Square::default()
    }
}

/// Twelve specs on `recording`, one seed each.
fn specs(recording: &str, scene: &Square) -> Vec<Value> {
    (1..=12)
        .map(|seed| {
            let mut spec = job_spec(recording, &scene.truth(), 1500);
            spec["seed"] = seed.into();
            spec
        })
        .collect()
}

/// The documents of one finished job, exactly as served.
async fn documents(server: &Server, job: &str) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for part in ["displacements", "spectra", "frequencies", "report"] {
        let response = server
            .client
            .get(server.url(&format!("/v1/jobs/{job}/{part}")))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), 200, "{job} {part}");
        out.push(response.bytes().await.unwrap().to_vec());
    }
    out
}

/// Environment pairs as the starters take them.
fn pairs(env: &[(String, String)]) -> Vec<(&str, &str)> {
    env.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_workers_run_twelve_jobs_once_each_though_one_is_killed_mid_job() {
    let Some(pg) = postgres::server() else {
        return;
    };
    let Some(s3) = s3::server() else {
        return;
    };
    let url = pg.fresh_database().await;
    let bucket = s3.fresh_bucket().await;
    let mut env: Vec<(String, String)> = [
        ("HEDPF_DATABASE_URL", url.as_str()),
        (
            "HEDPF_OBJECT_STORE_BUCKET",
            bucket.bucket.as_deref().unwrap(),
        ),
        ("HEDPF_OBJECT_STORE_ENDPOINT", &s3.endpoint),
        ("HEDPF_OBJECT_STORE_REGION", "us-east-1"),
        ("AWS_ACCESS_KEY_ID", s3::ACCESS_KEY_ID),
        ("AWS_SECRET_ACCESS_KEY", s3::SECRET_ACCESS_KEY),
        // A dead worker's job goes back to the queue 3 s after its last heartbeat.
        ("HEDPF_LEASE_SECS", "3"),
        ("HEDPF_RETRY_BACKOFF_SECS", "0.2"),
        ("HEDPF_THREADS", "1"),
        ("RAYON_NUM_THREADS", "1"),
    ]
    .map(|(k, v)| (k.to_owned(), v.to_owned()))
    .to_vec();
    let dirs: Vec<tempfile::TempDir> = (0..4).map(|_| tempfile::tempdir().unwrap()).collect();
    env.push(("HEDPF_WORKERS".into(), "0".into()));
    let api = start(dirs[0].path(), &pairs(&env));
    env.pop();
    let mut workers: Vec<Server> = (1..=3)
        .map(|i| start_worker(dirs[i].path(), &pairs(&env), &format!("worker{i}")))
        .collect();

    let scene = scene();
    let recording = api.upload(&scene).await;
    let mut ids = Vec::new();
    for spec in specs(&recording, &scene) {
        ids.push(api.submit(&spec).await);
    }

    // Kill the worker process of a job that has made progress, as soon as one has.
    let mut db = sqlx::PgConnection::connect(&url).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    let (killed_job, pid) = loop {
        let running: Option<(String, String)> = sqlx::query_as(
            "SELECT id, worker_id FROM jobs WHERE state = 'running' AND progress_done > 0 LIMIT 1",
        )
        .fetch_optional(&mut db)
        .await
        .unwrap();
        if let Some((id, worker)) = running {
            let pid: u32 = worker.split('-').next().unwrap().parse().unwrap();
            break (id, pid);
        }
        assert!(Instant::now() < deadline, "no job got going");
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    let victim = workers
        .iter()
        .position(|w| w.child.id() == pid)
        .expect("the job runs on one of the workers");
    let mut dead = workers.remove(victim);
    dead.child.kill().unwrap(); // SIGKILL
    dead.child.wait().unwrap();

    let mut finished = Vec::new();
    for id in &ids {
        finished.push(api.wait_finished(id).await);
    }
    for job in &finished {
        assert_eq!(job["state"], "succeeded", "{job}");
        let expected = if job["id"] == killed_job.as_str() {
            2
        } else {
            1
        };
        assert_eq!(job["attempts"], expected, "{job}");
    }
    // Exactly once: one result row per job, written by the worker that finished it.
    let (results,): (i64,) = sqlx::query_as("SELECT count(*) FROM job_results")
        .fetch_one(&mut db)
        .await
        .unwrap();
    assert_eq!(results, 12);

    // A one-process run (SQLite, frames in its data dir) gives the same documents.
    let single_dir = tempfile::tempdir().unwrap();
    let single = start(single_dir.path(), &[("HEDPF_THREADS", "1")]);
    let single_recording = single.upload(&scene).await;
    for (spec, id) in specs(&single_recording, &scene).iter().zip(&ids) {
        let reference = single.submit(spec).await;
        assert_eq!(single.wait_finished(&reference).await["state"], "succeeded");
        assert!(
            documents(&single, &reference).await == documents(&api, id).await,
            "job {id} (seed {}) differs from the one-process run",
            spec["seed"]
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_beside_an_api_only_node_shares_its_data_dir_on_sqlite() {
    let dir = tempfile::tempdir().unwrap();
    let api = start(dir.path(), &[("HEDPF_WORKERS", "0")]);
    let scene = Square {
        frames: 40,
        ..Square::default()
    };
    let recording = api.upload(&scene).await;
    let id = api.submit(&job_spec(&recording, &scene.truth(), 500)).await;
    // Nothing here runs it: the API-only node has no workers.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let waiting: Value = api.json(&format!("/v1/jobs/{id}")).await;
    assert_eq!(waiting["state"], "queued", "{waiting}");

    let _worker = start_worker(dir.path(), &[], "worker");
    let done = api.wait_finished(&id).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    // The upload folder of the API survives the worker's start: a second upload works.
    let second = api.upload(&scene).await;
    let again = api.submit(&job_spec(&second, &scene.truth(), 500)).await;
    assert_eq!(api.wait_finished(&again).await["state"], "succeeded");
}
