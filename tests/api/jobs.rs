//! Jobs over HTTP: a synthetic recording uploaded, analysed by the worker pool and compared
//! with its truth; validation, idempotency, listing, events, cancellation, retries.

use std::time::Duration;

use futures_util::StreamExt;
use hedpf::modal::fit::{amplitude_at, rmse};
use hedpf::modal::trac::trac;
use hedpf::synth::{Scene, Square};
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{
    assert_problem, assert_problem_mentioning, job_spec, png8, spawn_app, spawn_app_with, spawn_on,
    tar_of,
};

/// The vision issue's acceptance case: σ = 2 noise, 1 px at 5 Hz.
fn square(frames: usize) -> Square {
    Square {
        noise_sigma: 2.0,
        amplitude_px: 1.0,
        frequency_hz: 5.0,
        fps: 250.0,
        frames,
        seed: 11,
        ..Square::default()
    }
}

#[tokio::test]
async fn a_square_uploaded_over_http_is_tracked_to_its_true_motion() {
    let app = spawn_app().await;
    let scene = square(250);
    let truth = scene.truth();
    let recording = app.upload_scene(&scene).await;

    let response = app
        .post_job(&job_spec(&recording, &truth, &[0, 1], 5000))
        .await;
    assert_eq!(response.status(), StatusCode::ACCEPTED);
    let location = response.headers()["location"].to_str().unwrap().to_owned();
    let job: Value = response.json().await.unwrap();
    let id = job["id"].as_str().unwrap().to_owned();
    assert_eq!(location, format!("/v1/jobs/{id}"));
    assert_eq!(job["progress"]["total"], 250);
    assert_eq!(job["spec"]["method"], "hed-pf", "defaults are filled in");
    assert_eq!(job["spec"]["edge_model"], "builtin");

    let done = app.wait_finished(&id).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(
        done["progress"],
        json!({ "stage": "done", "done": 250, "total": 250 })
    );
    assert_eq!(done["attempts"], 1);
    assert!(done["started_at"].is_string() && done["finished_at"].is_string());

    let out = app.displacements(&id).await;
    assert_eq!(
        (out.fps, out.units.as_str(), out.series.len()),
        (250.0, "px", 2)
    );
    for (series, want, got) in [
        (&out.series[0], &truth.rois[0].dx, &out.series[0].dx),
        (&out.series[1], &truth.rois[1].dy, &out.series[1].dy),
    ] {
        assert_eq!(series.band, None);
        assert_eq!(got.len(), 250);
        assert_eq!(series.std_x.len(), 250);
        let t = trac(got, want);
        let amp = amplitude_at(got, 5.0, 250.0);
        let e = rmse(got, want);
        eprintln!(
            "{}: TRAC {t:.5}, amplitude {amp:.4}, RMSE {e:.4} px",
            series.roi
        );
        assert!(t >= 0.999, "{}: TRAC {t}", series.roi);
        assert!((amp - 1.0).abs() <= 0.01, "{}: amplitude {amp}", series.roi);
        assert!(e <= 0.02, "{}: RMSE {e}", series.roi);
    }
}

#[tokio::test]
async fn each_invalid_spec_field_is_named_in_a_422() {
    let app = spawn_app().await;
    let scene = Square {
        frames: 4,
        ..square(4)
    };
    let truth = scene.truth();
    let sealed = app.upload_scene(&scene).await;
    let open = app.create_recording(250.0).await;
    let good = job_spec(&sealed, &truth, &[0], 1000);
    // A 60-px-tall ROI across the whole square's right half sees its top and bottom edges.
    let both_edges = json!({ "name": "two", "x": 200, "y": 60, "width": 40, "height": 280 });

    type Change = Box<dyn Fn(&mut Value)>;
    let cases: Vec<(Change, &str)> = vec![
        (
            Box::new(|s| {
                s.as_object_mut().unwrap().remove("recording_id");
            }),
            "recording_id",
        ),
        (
            Box::new(|s| s["recording_id"] = json!("no-such-recording")),
            "recording_id",
        ),
        (
            Box::new(move |s| s["recording_id"] = json!(open)),
            "recording_id",
        ),
        (Box::new(|s| s["rois"] = json!([])), "rois"),
        (Box::new(|s| s["rois"][0]["x"] = json!(390)), "rois[0].x"),
        (Box::new(|s| s["rois"][0]["y"] = json!(-3)), "rois[0].y"),
        (
            Box::new(|s| s["rois"][0]["width"] = json!(3)),
            "rois[0].width",
        ),
        (Box::new(|s| s["rois"][0]["x"] = json!("left")), "rois[0].x"),
        (
            Box::new(|s| s["rois"][0]["name"] = json!("")),
            "rois[0].name",
        ),
        (
            Box::new(move |s| s["rois"][0] = both_edges.clone()),
            "rois[0]",
        ),
        (Box::new(|s| s["method"] = json!("optical-flow")), "method"),
        (Box::new(|s| s["particles"] = json!(50)), "particles"),
        (Box::new(|s| s["particles"] = json!(1_000_000)), "particles"),
        (
            Box::new(|s| s["edge_model"] = json!("hed-original")),
            "edge_model",
        ),
        (Box::new(|s| s["max_modes"] = json!(0)), "max_modes"),
        (
            Box::new(|s| s["bands"] = json!([{ "low_hz": 0, "high_hz": 10, "alpha": 5 }])),
            "bands[0].low_hz",
        ),
        (
            Box::new(|s| s["bands"] = json!([{ "low_hz": 4, "high_hz": 125, "alpha": 5 }])),
            "bands[0].high_hz",
        ),
        (
            Box::new(|s| s["bands"] = json!([{ "low_hz": 4, "high_hz": 6, "alpha": -1 }])),
            "bands[0].alpha",
        ),
        (
            Box::new(|s| {
                s["bands"] = json!(vec![json!({ "low_hz": 4, "high_hz": 6, "alpha": 5 }); 9])
            }),
            "bands",
        ),
        (
            Box::new(|s| {
                s["bands"] = json!([{ "low_hz": 4, "high_hz": 6, "alpha": 5 }]);
                s["magnification"] = json!({ "orientations": 6 });
            }),
            "magnification.orientations",
        ),
        (
            Box::new(|s| s["magnification"] = json!({ "pyramid": "third_octave" })),
            "magnification.pyramid",
        ),
        (
            Box::new(|s| {
                s["bands"] = json!([{ "low_hz": 4, "high_hz": 6, "alpha": 5 }]);
                s["preview"] = json!({ "start_frame": 0, "frames": 8, "stride": 1000 });
            }),
            "preview.start_frame",
        ),
        (
            Box::new(|s| {
                s["reference"] = json!({ "series": [{ "roi": "right_edge", "dx": [0.0] }] })
            }),
            "reference.series[0].dx",
        ),
        (Box::new(|s| s["colour"] = json!("red")), "colour"),
    ];
    for (change, field) in cases {
        let mut spec = good.clone();
        change(&mut spec);
        let problem = assert_problem(
            app.post_job(&spec).await,
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_job_spec",
        )
        .await;
        assert_eq!(problem["field"], field, "{problem}");
        assert!(
            problem["detail"].as_str().unwrap().starts_with(field),
            "{problem}"
        );
    }
    let (_, total) = list(&app, "").await;
    assert_eq!(total, 0, "no rejected spec was queued");
    // The good spec goes through.
    assert_eq!(app.post_job(&good).await.status(), StatusCode::ACCEPTED);
}

#[tokio::test]
async fn a_spec_over_the_size_limit_is_refused_before_it_is_read() {
    let app = spawn_app_with(|c| c.limits.max_job_spec_bytes = 4096).await;
    let scene = square(4);
    let recording = app.upload_scene(&scene).await;
    let mut spec = job_spec(&recording, &scene.truth(), &[0], 500);
    spec["reference"] = json!({ "series": [{ "roi": "right_edge", "dx": vec![0.125; 1000] }] });
    assert_problem(
        app.post_job(&spec).await,
        StatusCode::PAYLOAD_TOO_LARGE,
        "payload_too_large",
    )
    .await;
    assert_eq!(list(&app, "").await.1, 0);
}

async fn list(app: &crate::helpers::TestApp, query: &str) -> (Vec<Value>, u64) {
    let response = app.get(&format!("/v1/jobs{query}")).await;
    assert_eq!(response.status(), StatusCode::OK);
    let page: Value = response.json().await.unwrap();
    (
        page["items"].as_array().unwrap().clone(),
        page["total"].as_u64().unwrap(),
    )
}

#[tokio::test]
async fn an_idempotency_key_makes_a_retried_post_return_the_first_job() {
    let app = spawn_app().await;
    let scene = square(20);
    let recording = app.upload_scene(&scene).await;
    let spec = job_spec(&recording, &scene.truth(), &[0], 500);
    let post = |spec: Value, key: &'static str| {
        app.client
            .post(app.url("/v1/jobs"))
            .header("Idempotency-Key", key)
            .json(&spec)
            .send()
    };
    let first = post(spec.clone(), "station-7-run-12").await.unwrap();
    assert_eq!(first.status(), StatusCode::ACCEPTED);
    let first: Value = first.json().await.unwrap();
    let again = post(spec.clone(), "station-7-run-12").await.unwrap();
    assert_eq!(again.status(), StatusCode::ACCEPTED);
    assert_eq!(again.headers()["idempotent-replayed"], "true");
    let again: Value = again.json().await.unwrap();
    assert_eq!(again["id"], first["id"]);

    let mut other = spec.clone();
    other["seed"] = json!(8);
    assert_problem_mentioning(
        post(other, "station-7-run-12").await.unwrap(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "idempotency_key_reused",
        first["id"].as_str().unwrap(),
    )
    .await;
    let (_, total) = list(&app, "").await;
    assert_eq!(total, 1);
}

#[tokio::test]
async fn jobs_are_listed_newest_first_filtered_by_state_and_paged() {
    let app = spawn_app().await;
    let scene = square(20);
    let recording = app.upload_scene(&scene).await;
    let mut ids = Vec::new();
    for seed in 0..3 {
        let mut spec = job_spec(&recording, &scene.truth(), &[0], 500);
        spec["seed"] = json!(seed);
        ids.push(app.submit(&spec).await["id"].as_str().unwrap().to_owned());
    }
    for id in &ids {
        assert_eq!(app.wait_finished(id).await["state"], "succeeded");
    }
    let (items, total) = list(&app, "?limit=2").await;
    assert_eq!(total, 3);
    assert_eq!(items.len(), 2);
    assert_eq!(items[0]["id"], ids[2].as_str());
    assert_eq!(items[1]["id"], ids[1].as_str());
    let (items, _) = list(&app, "?limit=2&offset=2").await;
    assert_eq!(items[0]["id"], ids[0].as_str());
    assert_eq!(list(&app, "?state=succeeded").await.1, 3);
    assert_eq!(list(&app, "?state=queued").await.1, 0);
    assert_eq!(list(&app, &format!("?recording_id={recording}")).await.1, 3);
    assert_eq!(
        list(&app, &format!("?recording_id={recording}&state=failed"))
            .await
            .1,
        0
    );
    assert_eq!(list(&app, "?recording_id=another").await.1, 0);
    assert_problem(
        app.get("/v1/jobs?state=done").await,
        StatusCode::BAD_REQUEST,
        "invalid_query",
    )
    .await;
    assert_problem(
        app.get("/v1/jobs/nope").await,
        StatusCode::NOT_FOUND,
        "job_not_found",
    )
    .await;
    assert_problem(
        app.get("/v1/jobs/nope/displacements").await,
        StatusCode::NOT_FOUND,
        "job_not_found",
    )
    .await;
}

#[tokio::test]
async fn the_event_stream_carries_progress_and_ends_with_the_final_state() {
    let app = spawn_app().await;
    // Progress is stored every 250 ms, so the job must outlast a few of those intervals
    // on a fast machine too: 96 frames at 5000 particles ran in a quarter of a second.
    let scene = square(600);
    let recording = app.upload_scene(&scene).await;
    let job = app
        .submit(&job_spec(&recording, &scene.truth(), &[0, 1], 20_000))
        .await;
    let id = job["id"].as_str().unwrap();
    let response = app.get(&format!("/v1/jobs/{id}/events")).await;
    assert_eq!(response.status(), StatusCode::OK);
    assert_eq!(response.headers()["content-type"], "text/event-stream");
    let mut text = String::new();
    let mut body = response.bytes_stream();
    // The stream ends by itself after the final state.
    while let Some(chunk) = tokio::time::timeout(Duration::from_secs(60), body.next())
        .await
        .expect("events keep coming until the job ends")
    {
        text.push_str(&String::from_utf8_lossy(&chunk.unwrap()));
    }
    let events: Vec<(String, Value)> = text
        .split("\n\n")
        .filter_map(|block| {
            let kind = block.lines().find_map(|l| l.strip_prefix("event: "))?;
            let data = block.lines().find_map(|l| l.strip_prefix("data: "))?;
            Some((kind.to_owned(), serde_json::from_str(data).unwrap()))
        })
        .collect();
    let states: Vec<&str> = events
        .iter()
        .filter(|(k, _)| k == "state")
        .map(|(_, j)| j["state"].as_str().unwrap())
        .collect();
    // Each state event is a change, along queued → running → succeeded (the stream may
    // join after the claim, never before the post).
    let path = ["queued", "running", "succeeded"];
    let at: Vec<usize> = states
        .iter()
        .map(|s| {
            path.iter()
                .position(|p| p == s)
                .expect("a state on the path")
        })
        .collect();
    assert!(at.windows(2).all(|w| w[0] < w[1]), "states {states:?}");
    assert_eq!(states.last(), Some(&"succeeded"), "{text}");
    assert!(states.contains(&"running"), "the run is seen: {states:?}");
    let done: Vec<u64> = events
        .iter()
        .filter(|(k, _)| k == "progress")
        .map(|(_, j)| j["progress"]["done"].as_u64().unwrap())
        .collect();
    assert!(!done.is_empty(), "progress events: {text}");
    assert!(
        done.windows(2).all(|w| w[0] <= w[1]),
        "progress only grows: {done:?}"
    );
}

#[tokio::test]
async fn a_cancelled_job_stops_is_never_picked_up_again_and_serves_no_results() {
    let app = spawn_app().await;
    let scene = square(600);
    let recording = app.upload_scene(&scene).await;
    let spec = job_spec(&recording, &scene.truth(), &[0, 1], 20_000);
    let running = app.submit(&spec).await;
    let running = running["id"].as_str().unwrap().to_owned();
    // One worker: the second job waits in the queue.
    let queued = app.submit(&spec).await;
    let queued = queued["id"].as_str().unwrap().to_owned();

    // Running and 20 frames in, in whichever stage: the progress is stored every 250 ms,
    // and tracking a chunk of frames now takes a few milliseconds against the edges'
    // tens, so a poll for the "track" stage could miss it until the job had finished.
    let seen = app
        .wait_job(&running, |j| {
            j["state"] == "running" && j["progress"]["done"].as_u64().unwrap() >= 20
        })
        .await;
    assert_problem(
        app.get(&format!("/v1/jobs/{running}/displacements")).await,
        StatusCode::CONFLICT,
        "job_not_finished",
    )
    .await;
    let cancel = |id: String| {
        app.client
            .post(app.url(&format!("/v1/jobs/{id}/cancel")))
            .send()
    };
    let answer = cancel(queued.clone()).await.unwrap();
    assert_eq!(answer.status(), StatusCode::ACCEPTED);
    let answer: Value = answer.json().await.unwrap();
    assert_eq!(
        answer["state"], "cancelled",
        "a queued job is cancelled at once"
    );

    let answer: Value = cancel(running.clone()).await.unwrap().json().await.unwrap();
    assert_eq!(answer["cancel_requested"], true);
    let stopped = app.wait_finished(&running).await;
    assert_eq!(stopped["state"], "cancelled", "{stopped}");
    let done = stopped["progress"]["done"].as_u64().unwrap();
    eprintln!(
        "cancel seen at frame {}, stopped at frame {done}",
        seen["progress"]["done"]
    );
    assert!(done < 600, "stopped early: {stopped}");
    for id in [&running, &queued] {
        for what in ["displacements", "spectra", "frequencies", "report"] {
            assert_problem(
                app.get(&format!("/v1/jobs/{id}/{what}")).await,
                StatusCode::CONFLICT,
                "job_not_finished",
            )
            .await;
        }
    }
    assert_problem(
        app.get("/v1/jobs/no-such-job/report").await,
        StatusCode::NOT_FOUND,
        "job_not_found",
    )
    .await;
    // Cancelling again is harmless; a finished job cannot be cancelled.
    assert_eq!(
        cancel(running.clone()).await.unwrap().status(),
        StatusCode::ACCEPTED
    );

    // Never picked up again, not even by a restarted service.
    let dir = app.stop().await;
    let app = spawn_on(dir, |_| {}).await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    for id in [&running, &queued] {
        let job = app.job(id).await;
        assert_eq!(job["state"], "cancelled");
        assert!(job["attempts"].as_u64().unwrap() <= 1, "{job}");
    }
}

#[tokio::test]
async fn a_finished_job_cannot_be_cancelled_and_a_recording_with_active_jobs_is_not_deleted() {
    let app = spawn_app().await;
    let scene = square(600);
    let recording = app.upload_scene(&scene).await;
    let cancel = |id: &str| {
        app.client
            .post(app.url(&format!("/v1/jobs/{id}/cancel")))
            .send()
    };
    let delete = || {
        app.client
            .delete(app.url(&format!("/v1/recordings/{recording}")))
            .send()
    };

    let mut short = job_spec(&recording, &scene.truth(), &[0], 500);
    short["reference"] =
        json!({ "series": [{ "roi": "right_edge", "dx": scene.truth().rois[0].dx }] });
    let finished = app.submit(&short).await["id"].as_str().unwrap().to_owned();
    assert_eq!(app.wait_finished(&finished).await["state"], "succeeded");
    assert_problem(
        cancel(&finished).await.unwrap(),
        StatusCode::CONFLICT,
        "job_finished",
    )
    .await;

    let long = app
        .submit(&job_spec(&recording, &scene.truth(), &[0, 1], 20_000))
        .await;
    let long = long["id"].as_str().unwrap().to_owned();
    assert_problem_mentioning(
        delete().await.unwrap(),
        StatusCode::CONFLICT,
        "recording_in_use",
        "1 queued or running",
    )
    .await;
    assert_eq!(cancel(&long).await.unwrap().status(), StatusCode::ACCEPTED);
    assert_eq!(app.wait_finished(&long).await["state"], "cancelled");
    assert_eq!(delete().await.unwrap().status(), StatusCode::NO_CONTENT);
    for id in [&finished, &long] {
        assert_problem(
            app.get(&format!("/v1/jobs/{id}")).await,
            StatusCode::NOT_FOUND,
            "job_not_found",
        )
        .await;
    }
}

#[tokio::test]
async fn an_unreadable_frame_is_retried_with_backoff_then_fails_naming_it() {
    let app = spawn_app_with(|c| {
        c.jobs.max_attempts = 2;
        c.jobs.retry_backoff_secs = 0.05;
    })
    .await;
    let scene = square(40);
    let recording = app.upload_scene(&scene).await;
    // A disk fault after sealing: frame 30's file is gone.
    let mut files = app.frame_files(&recording);
    files.sort();
    std::fs::remove_file(&files[30]).unwrap();
    let id = app
        .submit(&job_spec(&recording, &scene.truth(), &[0], 500))
        .await["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let job = app.wait_finished(&id).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert_eq!(job["attempts"], 2, "retried once: {job}");
    assert_eq!(job["error"]["code"], "frame_unreadable");
    let detail = job["error"]["detail"].as_str().unwrap();
    assert!(
        detail.contains("after 2 attempt(s)") && detail.contains("frame 30"),
        "{detail}"
    );
}

#[tokio::test]
async fn two_jobs_run_at_once_while_eight_uploads_arrive_and_nothing_is_lost() {
    let app = spawn_app_with(|c| c.jobs.workers = 2).await;
    let scenes = [
        square(120),
        Square {
            seed: 12,
            ..square(120)
        },
    ];
    let mut recordings = Vec::new();
    for s in &scenes {
        recordings.push(app.upload_scene(s).await);
    }
    let mut jobs = Vec::new();
    for (s, r) in scenes.iter().zip(&recordings) {
        jobs.push(
            app.submit(&job_spec(r, &s.truth(), &[0, 1], 5000)).await["id"]
                .as_str()
                .unwrap()
                .to_owned(),
        );
    }
    let uploads = (0..8u32).map(|u| {
        let app = &app;
        async move {
            let id = app.create_recording(100.0).await;
            let frames: Vec<Vec<u8>> = (0..30).map(|i| png8(96, 64, u * 100 + i)).collect();
            let names: Vec<String> = (0..30).map(|i| format!("f{i}.png")).collect();
            let entries: Vec<(&str, Vec<u8>)> = names
                .iter()
                .map(String::as_str)
                .zip(frames.iter().cloned())
                .collect();
            let response = app.post_tar(&id, tar_of(&entries)).await;
            assert_eq!(response.status(), StatusCode::CREATED);
            (id, frames)
        }
    });
    let uploaded = futures_util::future::join_all(uploads).await;
    let finished: Vec<Value> =
        futures_util::future::join_all(jobs.iter().map(|id| app.wait_finished(id))).await;
    for job in &finished {
        assert_eq!(job["state"], "succeeded", "{job}");
    }
    let at = |j: &Value, k: &str| {
        time::OffsetDateTime::parse(
            j[k].as_str().unwrap(),
            &time::format_description::well_known::Rfc3339,
        )
        .unwrap()
    };
    assert!(
        at(&finished[0], "started_at") < at(&finished[1], "finished_at")
            && at(&finished[1], "started_at") < at(&finished[0], "finished_at"),
        "the two jobs overlapped in time: {finished:?}"
    );
    for (id, frames) in &uploaded {
        assert_eq!(app.recording(id).await["frame_count"], 30);
        for (i, bytes) in frames.iter().enumerate() {
            assert_eq!(
                &app.frame_png(id, i as u64).await,
                bytes,
                "recording {id} frame {i}"
            );
        }
    }
    // The jobs' own recordings are intact too, and each job matches a solo run's output.
    for (s, (r, job)) in scenes.iter().zip(recordings.iter().zip(&jobs)) {
        for i in [0usize, 60, 119] {
            assert_eq!(
                app.frame_png(r, i as u64).await,
                hedpf::synth::frame_png(s, i)
            );
        }
        let out = app.displacements(job).await;
        assert!(trac(&out.series[0].dx, &s.truth().rois[0].dx) > 0.999);
    }
}
