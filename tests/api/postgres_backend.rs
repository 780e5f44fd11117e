//! The service on PostgreSQL (`database.url`), over real HTTP: the same requests give the
//! same answers as on SQLite, and a job's documents are byte for byte those of the same
//! job on SQLite. The server is the test process's own (see `common/postgres.rs`).

use hedpf::synth::{Scene, Square};
use reqwest::StatusCode;
use serde_json::Value;

use crate::helpers::{TestApp, assert_problem, job_spec, spawn_app, spawn_app_with};
use crate::postgres;

/// Uploads `scene`, runs the job and returns the finished job with its documents.
async fn run_job(app: &TestApp, scene: &Square) -> (Value, Vec<(String, Vec<u8>)>) {
    let recording = app.upload_scene(scene).await;
    let job = app
        .submit(&job_spec(&recording, &scene.truth(), &[0, 1], 1000))
        .await;
    let id = job["id"].as_str().unwrap().to_owned();
    let done = app.wait_finished(&id).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    (done, app.documents(&id).await)
}

#[tokio::test]
async fn a_job_on_postgresql_gives_the_documents_it_gives_on_sqlite() {
    let Some(server) = postgres::server() else {
        return;
    };
    let url = server.fresh_database().await;
    let pg = spawn_app_with(|c| c.database.url = Some(url)).await;
    let sqlite = spawn_app().await;
    let scene = Square {
        frames: 60,
        noise_sigma: 2.0,
        seed: 3,
        ..Square::default()
    };
    let (pg_job, pg_docs) = run_job(&pg, &scene).await;
    let (_, sqlite_docs) = run_job(&sqlite, &scene).await;
    assert_eq!(pg_job["attempts"], 1);
    for ((part, a), (_, b)) in pg_docs.iter().zip(&sqlite_docs) {
        assert!(a == b, "{part}: PostgreSQL and SQLite differ");
    }

    // The rest of a recording's life on PostgreSQL: listed, refused while a job holds it
    // (none does now), deleted, then gone.
    let recording = pg_job["recording_id"].as_str().unwrap();
    let list: Value = pg.get("/v1/recordings").await.json().await.unwrap();
    assert_eq!(list["total"], 1, "{list}");
    let response = pg
        .client
        .delete(pg.url(&format!("/v1/recordings/{recording}")))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), StatusCode::NO_CONTENT);
    assert_problem(
        pg.get(&format!("/v1/recordings/{recording}")).await,
        StatusCode::NOT_FOUND,
        "recording_not_found",
    )
    .await;
    let ready: Value = pg.get("/readyz").await.json().await.unwrap();
    assert_eq!(ready["database"], "ok", "{ready}");
}
