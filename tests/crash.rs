//! The real `hedpf serve` binary, killed and stopped under a running job: a job survives a
//! kill -9 with bit-identical results, and SIGTERM hands its lease back for later.

#[path = "common/server.rs"]
mod server;

use hedpf::store::{Backend, JobStore};
use hedpf::synth::{Scene, Square};
use serde_json::Value;
use server::start;

fn scene() -> Square {
    Square {
        noise_sigma: 2.0,
        amplitude_px: 1.0,
        frequency_hz: 5.0,
        fps: 250.0,
        frames: 400,
        seed: 5,
        ..Square::default()
    }
}

fn spec(recording: &str, scene: &Square) -> Value {
    server::job_spec(recording, &scene.truth(), 20000)
}

fn running_past(frames: u64) -> impl Fn(&Value) -> bool {
    move |j| j["state"] == "running" && j["progress"]["done"].as_u64().unwrap() >= frames
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_survives_kill_9_and_its_results_are_bit_identical_to_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let env = [("HEDPF_LEASE_SECS", "1")];
    let scene = scene();
    let mut server = start(dir.path(), &env);
    let recording = server.upload(&scene).await;
    let spec = spec(&recording, &scene);
    let interrupted = server.submit(&spec).await;
    let seen = server.wait(&interrupted, running_past(40)).await;
    server.child.kill().unwrap(); // SIGKILL: no shutdown code runs
    server.child.wait().unwrap();
    eprintln!("killed at frame {} of 400", seen["progress"]["done"]);

    let mut server = start(dir.path(), &env);
    let job = server.wait_finished(&interrupted).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 2, "the killed attempt counts: {job}");
    let after_crash = server.displacements_text(&interrupted).await;

    let clean = server.submit(&spec).await;
    assert_eq!(server.wait_finished(&clean).await["state"], "succeeded");
    let uninterrupted = server.displacements_text(&clean).await;
    assert!(
        after_crash == uninterrupted,
        "the crashed job's displacements differ from an uninterrupted run"
    );
    let ready = server.json("/readyz").await;
    assert_eq!(ready["database"], "ok", "PRAGMA integrity_check: {ready}");
    assert!(server.terminate().success());

    // And the file itself, opened afresh after the server has gone.
    let store = hedpf::store::SqliteStore::open(dir.path()).await.unwrap();
    assert_eq!(store.integrity_check().await.unwrap(), "ok");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_stops_claiming_and_releases_a_job_past_the_grace_period() {
    let dir = tempfile::tempdir().unwrap();
    let env = [("HEDPF_SHUTDOWN_GRACE_SECS", "0.2")];
    let scene = scene();
    let mut server = start(dir.path(), &env);
    let recording = server.upload(&scene).await;
    let spec = spec(&recording, &scene);
    let first = server.submit(&spec).await;
    let waiting = server.submit(&spec).await;
    server.wait(&first, running_past(20)).await;
    let status = server.terminate();
    assert!(status.success(), "a clean exit: {status}");

    // Nothing was lost: the released job and the waiting one are both queued, and the
    // released attempt was not counted against the job.
    let store = hedpf::store::SqliteStore::open(dir.path()).await.unwrap();
    for id in [&first, &waiting] {
        let job = store.job(id).await.unwrap();
        assert_eq!(job.state, "queued", "{job:?}");
        assert_eq!(job.attempts, 0, "{job:?}");
        assert_eq!(job.worker_id, None);
    }
    store.close().await;

    let mut server = start(dir.path(), &env);
    for id in [&first, &waiting] {
        let job = server.wait_finished(id).await;
        assert_eq!(job["state"], "succeeded", "{job}");
        assert_eq!(job["attempts"], 1);
    }
    assert_eq!(
        server.displacements_text(&first).await,
        server.displacements_text(&waiting).await
    );
    assert!(server.terminate().success());
}
