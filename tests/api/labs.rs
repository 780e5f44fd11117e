//! Labs as tenants, over real HTTP, on SQLite and on PostgreSQL: keys stored hashed (made
//! here through the store, as `hedpf keys create` makes them), a lab's recordings and
//! jobs invisible to another lab (404, absent from lists), an admin key and the
//! configuration's key seeing all, the per-lab quotas (413 for bytes, 429 with
//! `Retry-After` for jobs), the audit log, and a revoked key refused.

use std::path::Path;
use std::sync::Arc;

use hedpf::api::auth::key_hash;
use hedpf::config::Config;
use hedpf::ingest::FrameFiles;
use hedpf::store::{PgStore, SqliteStore, Store};
use hedpf::synth::{Scene, Square};
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{TestApp, assert_problem, job_spec, png8, spawn_app_with};
use crate::postgres;

/// A second handle on the app's store (its data dir attached, as `hedpf keys` opens it).
async fn store_of(dir: &Path, url: Option<&str>) -> Store {
    let files = FrameFiles::attach(dir).unwrap();
    match url {
        Some(url) => Arc::new(PgStore::open_with(url, files).await.unwrap()),
        None => Arc::new(SqliteStore::open_with(dir, files).await.unwrap()),
    }
}

/// A new key of `lab` stored by its hash, as `hedpf keys create` does; returns the key
/// and its id.
async fn new_key(store: &Store, lab: &str, admin: bool) -> (String, String) {
    let key = format!("hedpf_test_{lab}_{admin}_{}", uuid::Uuid::now_v7().simple());
    let row = store.create_key(lab, admin, &key_hash(&key)).await.unwrap();
    assert_eq!((row.lab.as_str(), row.admin), (lab, admin));
    (key, row.id)
}

async fn get(app: &TestApp, key: &str, path: &str) -> reqwest::Response {
    app.client
        .get(app.url(path))
        .bearer_auth(key)
        .send()
        .await
        .unwrap()
}

async fn post(app: &TestApp, key: &str, path: &str, body: &Value) -> reqwest::Response {
    app.client
        .post(app.url(path))
        .bearer_auth(key)
        .json(body)
        .send()
        .await
        .unwrap()
}

async fn total(app: &TestApp, key: &str, path: &str) -> u64 {
    let response = get(app, key, path).await;
    assert_eq!(response.status(), StatusCode::OK, "{path}");
    response.json::<Value>().await.unwrap()["total"]
        .as_u64()
        .unwrap()
}

/// Creates a recording as `key`, uploads `scene` and seals it.
async fn sealed_recording(app: &TestApp, key: &str, scene: &Square) -> String {
    let created = post(
        app,
        key,
        "/v1/recordings",
        &json!({ "name": "beam", "fps": scene.truth().fps }),
    )
    .await;
    assert_eq!(created.status(), StatusCode::CREATED);
    let id = created.json::<Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let tar = crate::helpers::scene_tar(scene);
    let uploaded = app
        .client
        .post(app.url(&format!("/v1/recordings/{id}/frames")))
        .bearer_auth(key)
        .header("content-type", "application/x-tar")
        .body(tar)
        .send()
        .await
        .unwrap();
    assert_eq!(uploaded.status(), StatusCode::CREATED);
    let sealed = post(app, key, &format!("/v1/recordings/{id}/seal"), &json!({})).await;
    assert_eq!(sealed.status(), StatusCode::OK);
    id
}

async fn labs_keep_apart(url: Option<String>) {
    let dir = tempfile::tempdir().unwrap();
    let db = url.clone();
    // An API-only node (no workers: jobs stay queued), the operator's key in the
    // configuration, one job at a time per lab.
    let app = crate::helpers::spawn_on(dir, |c: &mut Config| {
        c.database.url = db;
        c.api_keys = vec!["operator".into()];
        c.jobs.workers = 0;
        c.quotas.max_active_jobs_per_lab = 1;
        c.quotas.retry_after_secs = 17;
    })
    .await;
    let store = store_of(app.data_dir.path(), url.as_deref()).await;
    let (a, a_id) = new_key(&store, "lab-a", false).await;
    let (b, _) = new_key(&store, "lab-b", false).await;
    let (admin, _) = new_key(&store, "ops", true).await;

    let scene = Square {
        frames: 24,
        ..Square::default()
    };
    let ra = sealed_recording(&app, &a, &scene).await;
    let r0 = sealed_recording(&app, "operator", &scene).await;

    // Lab B sees none of lab A's: 404 as for a recording that does not exist, and
    // nothing in its lists; every sub-resource likewise.
    for path in [
        format!("/v1/recordings/{ra}"),
        format!("/v1/recordings/{ra}/frames"),
        format!("/v1/recordings/{ra}/frames/0"),
    ] {
        assert_problem(
            get(&app, &b, &path).await,
            StatusCode::NOT_FOUND,
            "recording_not_found",
        )
        .await;
    }
    assert_eq!(total(&app, &b, "/v1/recordings").await, 0);
    assert_eq!(total(&app, &a, "/v1/recordings").await, 1);
    // The admin key and the configuration's key see every lab.
    assert_eq!(total(&app, &admin, "/v1/recordings").await, 2);
    assert_eq!(total(&app, "operator", "/v1/recordings").await, 2);
    // The default lab's recording is hidden from lab A as well.
    let r0_as_a = get(&app, &a, &format!("/v1/recordings/{r0}")).await;
    assert_problem(r0_as_a, StatusCode::NOT_FOUND, "recording_not_found").await;

    // A job on another lab's recording reads as a job on none.
    let spec = job_spec(&ra, &scene.truth(), &[0, 1], 200);
    let refused = post(&app, &b, "/v1/jobs", &spec).await;
    assert_problem(
        refused,
        StatusCode::UNPROCESSABLE_ENTITY,
        "invalid_job_spec",
    )
    .await;
    let job = post(&app, &a, "/v1/jobs", &spec).await;
    assert_eq!(job.status(), StatusCode::ACCEPTED);
    let job = job.json::<Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned();
    // One queued job is lab A's quota: the next is 429 with Retry-After; lab B's own
    // quota is untouched, and an admin acting on lab A's recording counts against A.
    let again = post(&app, &a, "/v1/jobs", &spec).await;
    assert_eq!(again.headers()["retry-after"], "17");
    assert_problem(again, StatusCode::TOO_MANY_REQUESTS, "job_quota_exceeded").await;
    let by_admin = post(&app, &admin, "/v1/jobs", &spec).await;
    assert_problem(
        by_admin,
        StatusCode::TOO_MANY_REQUESTS,
        "job_quota_exceeded",
    )
    .await;
    for path in [
        format!("/v1/jobs/{job}"),
        format!("/v1/jobs/{job}/displacements"),
    ] {
        assert_problem(
            get(&app, &b, &path).await,
            StatusCode::NOT_FOUND,
            "job_not_found",
        )
        .await;
    }
    let cancel = post(&app, &b, &format!("/v1/jobs/{job}/cancel"), &json!({})).await;
    assert_problem(cancel, StatusCode::NOT_FOUND, "job_not_found").await;
    assert_eq!(total(&app, &b, "/v1/jobs").await, 0);
    assert_eq!(total(&app, &a, "/v1/jobs").await, 1);
    assert_eq!(total(&app, &admin, "/v1/jobs").await, 1);
    let cancelled = post(&app, &a, &format!("/v1/jobs/{job}/cancel"), &json!({})).await;
    assert_eq!(cancelled.status(), StatusCode::ACCEPTED);

    // An Idempotency-Key of one lab is not another's: the same key makes a recording
    // of each.
    let mut made = Vec::new();
    for key in [&a, &b] {
        let response = app
            .client
            .post(app.url("/v1/recordings"))
            .bearer_auth(key)
            .header("idempotency-key", "take-1")
            .json(&json!({ "name": "same key", "fps": 100.0 }))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::CREATED);
        made.push(response.json::<Value>().await.unwrap()["id"].clone());
    }
    assert_ne!(made[0], made[1]);
    let reused = app
        .client
        .post(app.url("/v1/recordings"))
        .bearer_auth(&b)
        .header("idempotency-key", "take-1")
        .json(&json!({ "name": "another", "fps": 100.0 }))
        .send()
        .await
        .unwrap();
    let problem = assert_problem(
        reused,
        StatusCode::UNPROCESSABLE_ENTITY,
        "idempotency_key_reused",
    )
    .await;
    let detail = problem["detail"].as_str().unwrap();
    assert!(
        detail.contains("\"take-1\"") && !detail.contains("lab-b"),
        "{detail}"
    );

    // The audit log: who did what to what, in order.
    let log = store.audit_log(Some("lab-a"), 100).await.unwrap();
    let mut seen: Vec<(&str, &str, Option<&str>)> = log
        .iter()
        .map(|l| (l.action.as_str(), l.target.as_str(), l.key_id.as_deref()))
        .collect();
    seen.reverse();
    assert_eq!(
        &seen[..4],
        &[
            ("recording.created", ra.as_str(), Some(a_id.as_str())),
            ("recording.sealed", ra.as_str(), Some(a_id.as_str())),
            ("job.created", job.as_str(), Some(a_id.as_str())),
            ("job.cancelled", job.as_str(), Some(a_id.as_str())),
        ],
        "{log:?}"
    );
    let operator = store.audit_log(Some("default"), 100).await.unwrap();
    assert!(
        operator.iter().any(|l| l.action == "recording.created"
            && l.target == r0
            && l.key_id.as_deref() == Some("config")),
        "{operator:?}"
    );

    // A revoked key is refused from the next request on; a made-up one never works.
    store.revoke_key(&a_id).await.unwrap();
    assert_problem(
        get(&app, &a, "/v1/recordings").await,
        StatusCode::UNAUTHORIZED,
        "unauthorized",
    )
    .await;
    assert_problem(
        get(&app, "hedpf_made_up", "/v1/recordings").await,
        StatusCode::UNAUTHORIZED,
        "unauthorized",
    )
    .await;
    store.close().await;
}

#[tokio::test]
async fn labs_see_only_their_own_on_sqlite() {
    labs_keep_apart(None).await;
}

#[tokio::test]
async fn labs_see_only_their_own_on_postgresql() {
    let Some(server) = postgres::server() else {
        return;
    };
    labs_keep_apart(Some(server.fresh_database().await)).await;
}

#[tokio::test]
async fn a_lab_past_its_byte_quota_is_refused_before_its_upload_is_read() {
    let app = spawn_app_with(|c| {
        c.api_keys = vec!["operator".into()];
        c.quotas.max_bytes_per_lab = 4000;
    })
    .await;
    let store = store_of(app.data_dir.path(), None).await;
    let (key, _) = new_key(&store, "lab-q", false).await;
    let created = post(
        &app,
        &key,
        "/v1/recordings",
        &json!({ "name": "q", "fps": 100.0 }),
    )
    .await;
    let id = created.json::<Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let put = |index: u64, bytes: Vec<u8>| {
        app.client
            .put(app.url(&format!("/v1/recordings/{id}/frames/{index}")))
            .bearer_auth(&key)
            .body(bytes)
            .send()
    };
    let small = png8(32, 32, 1);
    assert!(small.len() < 2000, "{}", small.len());
    assert_eq!(
        put(0, small.clone()).await.unwrap().status(),
        StatusCode::CREATED
    );
    // Declared past the quota: refused with nothing read or stored.
    let big = png8(96, 96, 2);
    assert!(big.len() > 4000, "{}", big.len());
    let refused = put(1, big).await.unwrap();
    let problem = assert_problem(
        refused,
        StatusCode::PAYLOAD_TOO_LARGE,
        "storage_quota_exceeded",
    )
    .await;
    assert!(
        problem["detail"].as_str().unwrap().contains("lab-q"),
        "{problem}"
    );
    let frames: Value = app
        .client
        .get(app.url(&format!("/v1/recordings/{id}/frames")))
        .bearer_auth(&key)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(frames["total"], 1);
    // The operator's default lab has its own quota, untouched by lab-q's.
    let other = post(
        &app,
        "operator",
        "/v1/recordings",
        &json!({ "name": "o", "fps": 100.0 }),
    )
    .await;
    assert_eq!(other.status(), StatusCode::CREATED);
    store.close().await;
}
