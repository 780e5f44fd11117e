use reqwest::StatusCode;
use serde_json::Value;

use crate::helpers::*;

#[test]
fn the_committed_spec_matches_the_code() {
    let committed =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json"))
            .expect("openapi/openapi.json is committed");
    assert!(
        committed == hedpf::api::openapi_json(),
        "openapi/openapi.json is stale: run `cargo run -- openapi > openapi/openapi.json`"
    );
}

#[tokio::test]
async fn the_served_spec_names_every_contract_path() {
    let app = spawn_app().await;
    let spec: Value = app.get("/openapi.json").await.json().await.unwrap();
    for path in [
        "/v1/recordings",
        "/v1/recordings/{id}",
        "/v1/recordings/{id}/seal",
        "/v1/recordings/{id}/frames",
        "/v1/recordings/{id}/frames/{index}",
    ] {
        assert!(
            spec["paths"][path].is_object(),
            "{path} missing from the spec"
        );
    }
}

#[tokio::test]
async fn ready_means_the_database_and_onnx_runtime_work() {
    let app = spawn_app().await;
    let response = app.get("/readyz").await;
    let status = response.status();
    let body: Value = response.json().await.unwrap();
    assert_eq!(status, StatusCode::OK, "{body}");
    assert!(
        body["onnx_runtime"]
            .as_str()
            .unwrap()
            .contains("libonnxruntime"),
        "{body}"
    );
    // A call into the loaded library answers.
    let info = hedpf::onnxruntime::build_info().expect("runtime loaded");
    assert!(info.starts_with("ORT Build Info"), "{info}");
}
