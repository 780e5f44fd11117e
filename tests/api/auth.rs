use reqwest::StatusCode;

use crate::helpers::*;

#[tokio::test]
async fn configured_keys_are_required_on_v1_only() {
    let app = spawn_app_with(|c| c.api_keys = vec!["k-one".into(), "k-two".into()]).await;
    let response = app.get("/v1/recordings").await;
    assert_problem(response, StatusCode::UNAUTHORIZED, "unauthorized").await;
    let response = app
        .client
        .get(app.url("/v1/recordings"))
        .bearer_auth("k-three")
        .send()
        .await
        .unwrap();
    assert_problem(response, StatusCode::UNAUTHORIZED, "unauthorized").await;
    let response = app
        .client
        .get(app.url("/v1/recordings"))
        .bearer_auth("k-two")
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), StatusCode::OK);
    for open in ["/healthz", "/openapi.json", "/docs"] {
        let response = app.get(open).await;
        assert_eq!(response.status(), StatusCode::OK, "{open}");
    }
}

#[tokio::test]
async fn without_keys_the_service_refuses_a_public_address() {
    let config = hedpf::config::Config {
        bind: "0.0.0.0:0".parse().unwrap(),
        data_dir: tempfile::tempdir().unwrap().path().to_path_buf(),
        ..Default::default()
    };
    let err = hedpf::app::Application::build(config)
        .await
        .err()
        .expect("refused");
    assert!(err.to_string().contains("HEDPF_API_KEYS"), "{err}");
}
