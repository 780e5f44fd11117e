use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::*;

#[tokio::test]
async fn a_new_recording_is_open_and_empty() {
    let app = spawn_app().await;
    let response = app
        .client
        .post(app.url("/v1/recordings"))
        .json(&json!({ "name": "cantilever A", "fps": 1500, "pixel_size_mm": 0.05 }))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), StatusCode::CREATED);
    let location = response.headers()["location"].to_str().unwrap().to_owned();
    let created: Value = response.json().await.unwrap();
    assert_eq!(
        location,
        format!("/v1/recordings/{}", created["id"].as_str().unwrap())
    );
    assert_eq!(created["state"], "open");
    assert_eq!(created["frame_count"], 0);
    assert_eq!(created["fps"], 1500.0);
    assert_eq!(created["width"], Value::Null);
    assert!(created["created_at"].as_str().unwrap().ends_with('Z'));
    let fetched = app.recording(created["id"].as_str().unwrap()).await;
    assert_eq!(fetched, created);
}

#[tokio::test]
async fn a_retried_create_with_its_idempotency_key_returns_the_first_recording() {
    let app = spawn_app().await;
    let create = |name: &'static str, key: &'static str| {
        app.client
            .post(app.url("/v1/recordings"))
            .header("idempotency-key", key)
            .json(&json!({ "name": name, "fps": 500 }))
            .send()
    };
    let first = create("beam", "upload-7").await.unwrap();
    assert_eq!(first.status(), StatusCode::CREATED);
    assert!(first.headers().get("idempotent-replayed").is_none());
    let first: Value = first.json().await.unwrap();
    let again = create("beam", "upload-7").await.unwrap();
    assert_eq!(again.status(), StatusCode::OK);
    assert_eq!(again.headers()["idempotent-replayed"], "true");
    let again: Value = again.json().await.unwrap();
    assert_eq!(again, first);
    let problem = assert_problem(
        create("other", "upload-7").await.unwrap(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "idempotency_key_reused",
    )
    .await;
    assert!(
        problem["detail"]
            .as_str()
            .unwrap()
            .contains(first["id"].as_str().unwrap()),
        "{problem}"
    );
    let listed: Value = app.get("/v1/recordings").await.json().await.unwrap();
    assert_eq!(listed["total"], 1, "{listed}");
}

#[tokio::test]
async fn the_frame_list_gives_what_is_stored_in_index_order() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let frames: Vec<Vec<u8>> = (0..3).map(|i| png8(8, 8, i)).collect();
    for i in [2, 0] {
        assert_eq!(
            app.put_frame(&id, i, frames[i as usize].clone())
                .await
                .status(),
            201
        );
    }
    let page: Value = app
        .get(&format!("/v1/recordings/{id}/frames"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(page["total"], 2, "{page}");
    let items = page["items"].as_array().unwrap();
    assert_eq!(
        items
            .iter()
            .map(|f| (
                f["index"].as_u64().unwrap(),
                f["sha256"].as_str().unwrap().to_owned()
            ))
            .collect::<Vec<_>>(),
        [(0, sha256_hex(&frames[0])), (2, sha256_hex(&frames[2]))]
    );
    let page: Value = app
        .get(&format!("/v1/recordings/{id}/frames?limit=1&offset=1"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(
        (page["items"][0]["index"].as_u64(), page["limit"].as_u64()),
        (Some(2), Some(1))
    );
    assert_problem(
        app.get("/v1/recordings/nope/frames").await,
        StatusCode::NOT_FOUND,
        "recording_not_found",
    )
    .await;
    assert_problem(
        app.get(&format!("/v1/recordings/{id}/frames?limit=0"))
            .await,
        StatusCode::BAD_REQUEST,
        "invalid_query",
    )
    .await;
}

#[tokio::test]
async fn invalid_fields_are_named_in_a_422() {
    let app = spawn_app().await;
    for (body, field) in [
        (json!({ "name": "x", "fps": 0 }), "fps"),
        (json!({ "name": "x", "fps": -3 }), "fps"),
        (json!({ "name": "  ", "fps": 10 }), "name"),
        (
            json!({ "name": "x", "fps": 10, "pixel_size_mm": 0 }),
            "pixel_size_mm",
        ),
    ] {
        let response = app
            .client
            .post(app.url("/v1/recordings"))
            .json(&body)
            .send()
            .await
            .unwrap();
        let problem = assert_problem(
            response,
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_recording",
        )
        .await;
        assert!(
            problem["detail"].as_str().unwrap().starts_with(field),
            "{problem}"
        );
    }
    let response = app
        .client
        .post(app.url("/v1/recordings"))
        .json(&json!({ "name": "x" }))
        .send()
        .await
        .unwrap();
    assert_problem_mentioning(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "invalid_body",
        "fps",
    )
    .await;
    let response = app
        .client
        .post(app.url("/v1/recordings"))
        .header("content-type", "application/json")
        .body("{not json")
        .send()
        .await
        .unwrap();
    assert_problem(response, StatusCode::BAD_REQUEST, "malformed_json").await;
}

#[tokio::test]
async fn unknown_things_are_404_problems() {
    let app = spawn_app().await;
    let response = app.get("/v1/recordings/nope").await;
    assert_problem(response, StatusCode::NOT_FOUND, "recording_not_found").await;
    let response = app.put_frame("nope", 0, png8(4, 4, 0)).await;
    assert_problem(response, StatusCode::NOT_FOUND, "recording_not_found").await;
    let id = app.create_recording(100.0).await;
    let response = app.get(&format!("/v1/recordings/{id}/frames/3")).await;
    assert_problem(response, StatusCode::NOT_FOUND, "frame_not_found").await;
    let response = app.get("/v2/anything").await;
    assert_problem(response, StatusCode::NOT_FOUND, "not_found").await;
    let response = app
        .client
        .patch(app.url("/v1/recordings"))
        .send()
        .await
        .unwrap();
    assert_problem(
        response,
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
    )
    .await;
    let response = app
        .get(&format!("/v1/recordings/{id}/frames/minus-one"))
        .await;
    assert_problem(response, StatusCode::BAD_REQUEST, "invalid_path").await;
}

#[tokio::test]
async fn the_list_is_paged_newest_first() {
    let app = spawn_app().await;
    let mut ids = Vec::new();
    for _ in 0..5 {
        ids.push(app.create_recording(50.0).await);
    }
    let page: Value = app
        .get("/v1/recordings?limit=2&offset=1")
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(page["total"], 5);
    assert_eq!(page["limit"], 2);
    let got: Vec<&str> = page["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["id"].as_str().unwrap())
        .collect();
    assert_eq!(got, vec![ids[3].as_str(), ids[2].as_str()]);
    let response = app.get("/v1/recordings?limit=0").await;
    assert_problem(response, StatusCode::BAD_REQUEST, "invalid_query").await;
}

#[tokio::test]
async fn sealing_needs_every_index_from_zero() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    assert_problem(app.seal(&id).await, StatusCode::CONFLICT, "recording_empty").await;
    assert_eq!(
        app.put_frame(&id, 0, png8(8, 6, 0)).await.status(),
        StatusCode::CREATED
    );
    assert_eq!(
        app.put_frame(&id, 2, png8(8, 6, 2)).await.status(),
        StatusCode::CREATED
    );
    assert_problem_mentioning(
        app.seal(&id).await,
        StatusCode::CONFLICT,
        "frames_missing",
        "first missing: 1",
    )
    .await;
    assert_eq!(
        app.put_frame(&id, 1, png8(8, 6, 1)).await.status(),
        StatusCode::CREATED
    );
    let response = app.seal(&id).await;
    assert_eq!(response.status(), StatusCode::OK);
    let sealed: Value = response.json().await.unwrap();
    assert_eq!(sealed["state"], "sealed");
    assert_eq!(sealed["frame_count"], 3);
    assert_eq!(
        (sealed["width"].as_u64(), sealed["height"].as_u64()),
        (Some(8), Some(6))
    );
    // Sealing again is harmless; adding is not allowed.
    assert_eq!(app.seal(&id).await.status(), StatusCode::OK);
    let response = app.put_frame(&id, 3, png8(8, 6, 3)).await;
    assert_problem(response, StatusCode::CONFLICT, "recording_sealed").await;
    let response = app.post_tar(&id, tar_of(&[("a.png", png8(8, 6, 4))])).await;
    assert_problem(response, StatusCode::CONFLICT, "recording_sealed").await;
    assert_eq!(app.recording(&id).await["frame_count"], 3);
}

#[tokio::test]
async fn deleting_a_recording_removes_its_files() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    app.post_tar(
        &id,
        tar_of(&[("0.png", png8(8, 8, 0)), ("1.png", png8(8, 8, 1))]),
    )
    .await;
    assert_eq!(app.frame_files(&id).len(), 2);
    let response = app
        .client
        .delete(app.url(&format!("/v1/recordings/{id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), StatusCode::NO_CONTENT);
    assert!(app.frame_files(&id).is_empty());
    let response = app.get(&format!("/v1/recordings/{id}")).await;
    assert_problem(response, StatusCode::NOT_FOUND, "recording_not_found").await;
    let response = app
        .client
        .delete(app.url(&format!("/v1/recordings/{id}")))
        .send()
        .await
        .unwrap();
    assert_problem(response, StatusCode::NOT_FOUND, "recording_not_found").await;
}

#[tokio::test]
async fn everything_uploaded_survives_a_restart() {
    let app = spawn_app().await;
    let id = app.create_recording(250.0).await;
    let frames: Vec<Vec<u8>> = (0..4).map(|i| png8(16, 12, i)).collect();
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(
            app.put_frame(&id, i as u64, f.clone()).await.status(),
            StatusCode::CREATED
        );
    }
    assert_eq!(app.seal(&id).await.status(), StatusCode::OK);
    let before = app.recording(&id).await;
    let dir = app.stop().await;

    let app = spawn_on(dir, |_| {}).await;
    assert_eq!(app.recording(&id).await, before);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(&app.frame_png(&id, i as u64).await, f, "frame {i}");
    }
    let ready: Value = app.get("/readyz").await.json().await.unwrap();
    assert_eq!(ready["database"], "ok");
}
