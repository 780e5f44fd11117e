//! The edge models over HTTP: the list, a job on the learned HED (provisioned on first
//! use), and the refusal, with its fix, where that model cannot be had.

use hedpf::modal::trac::trac;
use hedpf::synth::{Scene, Square};
use reqwest::StatusCode;
use serde_json::Value;

use crate::helpers::{assert_problem, job_spec, spawn_app, spawn_app_with};

fn small_square() -> Square {
    Square {
        width: 128,
        height: 128,
        side: 60.0,
        amplitude_px: 1.0,
        frequency_hz: 10.0,
        fps: 250.0,
        frames: 40,
        noise_sigma: 2.0,
        seed: 5,
        ..Square::default()
    }
}

fn model<'a>(list: &'a Value, name: &str) -> &'a Value {
    list["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == name)
        .unwrap_or_else(|| panic!("{name} is listed: {list}"))
}

#[tokio::test]
async fn a_learned_model_that_cannot_be_had_refuses_the_job_with_the_fix_and_stores_nothing() {
    // A model folder that cannot be created: hed-bsds cannot be provisioned here.
    let app = spawn_app_with(|c| c.edges.model_dir = "/dev/null/edge-models".into()).await;
    let list: Value = app.get("/v1/edge-models").await.json().await.unwrap();
    assert_eq!(model(&list, "builtin")["ready"], true);
    assert_eq!(model(&list, "builtin")["provisioned"], false);
    let hed = model(&list, "hed-bsds");
    assert_eq!(hed["ready"], false, "{hed}");
    assert_eq!(hed["provisioned"], true);
    assert_eq!(hed["manifest"]["channels"], "bgr");
    // Where the models run: on a machine without an NVIDIA driver (CI's), auto is the
    // CPU, with the reason.
    let execution = &list["execution"];
    assert_eq!(execution["provider"], "auto", "{execution}");
    if hedpf::onnxruntime::cuda::driver().is_err() {
        assert_eq!(execution["device"], "cpu", "{execution}");
        let detail = execution["detail"].as_str().unwrap();
        assert!(
            detail.contains("hedpf setup --provider cuda") || detail.contains("libcuda.so.1"),
            "{detail}"
        );
    }

    let scene = small_square();
    let recording = app.upload_scene(&scene).await;
    let mut spec = job_spec(&recording, &scene.truth(), &[0], 200);
    spec["edge_model"] = "hed-bsds".into();
    let problem = assert_problem(
        app.post_job(&spec).await,
        StatusCode::SERVICE_UNAVAILABLE,
        "edge_model_unavailable",
    )
    .await;
    let detail = problem["detail"].as_str().unwrap();
    assert!(
        detail.contains("hedpf setup --edge-model hed-bsds") && detail.contains("/dev/null"),
        "{detail}"
    );
    let jobs: Value = app.get("/v1/jobs").await.json().await.unwrap();
    assert_eq!(jobs["total"], 0, "no job was stored: {jobs}");
    assert_eq!(app.recording(&recording).await["state"], "sealed");
}

#[tokio::test]
async fn a_job_on_the_learned_hed_gets_it_and_follows_the_true_motion() {
    let app = spawn_app().await;
    let scene = small_square();
    let truth = scene.truth();
    let recording = app.upload_scene(&scene).await;
    let mut spec = job_spec(&recording, &truth, &[0, 1], 1000);
    spec["edge_model"] = "hed-bsds".into();
    let job = app.submit(&spec).await;
    let done = app.wait_finished(job["id"].as_str().unwrap()).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(
        done["spec"]["edge_model"], "hed-bsds",
        "the job says which model"
    );
    let list: Value = app.get("/v1/edge-models").await.json().await.unwrap();
    assert_eq!(model(&list, "hed-bsds")["ready"], true, "{list}");

    let displacements: Value = app
        .get(&format!(
            "/v1/jobs/{}/displacements",
            job["id"].as_str().unwrap()
        ))
        .await
        .json()
        .await
        .unwrap();
    for (series, roi) in displacements["series"]
        .as_array()
        .unwrap()
        .iter()
        .zip(&truth.rois)
    {
        let across = if roi.direction == "x" { "dx" } else { "dy" };
        let got: Vec<f64> = series[across]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let want = if roi.direction == "x" {
            &roi.dx
        } else {
            &roi.dy
        };
        let t = trac(&got, want);
        // 1 px of motion (variance 0.5 px²) read to about 0.01 px: 1 − TRAC ≈ 2e-4, so
        // 1e-3 leaves room for the Monte Carlo of M = 1000 (measured 0.99997).
        assert!(t > 0.999, "{}: TRAC {t}", roi.name);
    }
}
