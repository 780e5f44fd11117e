//! Results over HTTP: spectra, resonances and the report of a job on the synthetic
//! square, checked against its truth (409 before success is in `jobs.rs`); a job stored
//! without modal documents (as by an earlier version) gets them on first request.

use hedpf::synth::{Scene, Square};
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{TestApp, assert_problem, job_spec, spawn_app, spawn_on};

fn square() -> Square {
    Square {
        noise_sigma: 2.0,
        amplitude_px: 1.0,
        frequency_hz: 5.0,
        fps: 250.0,
        frames: 250,
        seed: 12,
        ..Square::default()
    }
}

async fn get_json(app: &TestApp, path: &str) -> Value {
    let response = app.get(path).await;
    assert_eq!(response.status(), StatusCode::OK, "{path}");
    assert_eq!(response.headers()["content-type"], "application/json");
    response.json().await.unwrap()
}

#[tokio::test]
async fn spectra_frequencies_and_report_of_the_square_match_its_truth() {
    let app = spawn_app().await;
    let scene = square();
    let truth = scene.truth();
    let recording = app.upload_scene(&scene).await;
    let mut spec = job_spec(&recording, &truth, &[0, 1], 5000);
    spec["max_modes"] = json!(2);
    spec["reference"] = json!({
        "series": [
            { "roi": truth.rois[0].name, "dx": truth.rois[0].dx },
            { "roi": truth.rois[1].name, "dy": truth.rois[1].dy },
        ],
        // The square moves diagonally: both edges in phase, equally.
        "mode_shapes": [ { "frequency_hz": 5.0, "shape": [1.0, 1.0] } ],
    });
    let id = app.submit(&spec).await["id"].as_str().unwrap().to_owned();
    let done = app.wait_finished(&id).await;
    assert_eq!(done["state"], "succeeded", "{done}");

    let spectra = get_json(&app, &format!("/v1/jobs/{id}/spectra")).await;
    let spectra = spectra.as_array().expect("one entry per series");
    assert_eq!(spectra.len(), 4, "two ROIs, x and y each");
    for s in spectra {
        let f = s["frequencies_hz"].as_array().unwrap();
        let a = s["amplitude"].as_array().unwrap();
        // 250 samples padded to 256: 129 bins of 250/256 Hz.
        assert_eq!((f.len(), a.len()), (129, 129));
        assert!((f[1].as_f64().unwrap() - 250.0 / 256.0).abs() < 1e-12);
        assert_eq!(s["band"], Value::Null);
    }
    // In the direction each edge measures, the spectrum peaks at 5 Hz with about 1 px.
    for (roi, direction) in [("right_edge", "x"), ("bottom_edge", "y")] {
        let s = spectra
            .iter()
            .find(|s| s["roi"] == roi && s["direction"] == direction)
            .unwrap();
        let a: Vec<f64> = s["amplitude"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let k = (0..a.len()).max_by(|&i, &j| a[i].total_cmp(&a[j])).unwrap();
        assert_eq!(k, 5, "{roi}: peak at bin {k}");
        assert!(a[k] > 0.8 && a[k] < 1.05, "{roi}: {}", a[k]);
    }

    let frequencies = get_json(&app, &format!("/v1/jobs/{id}/frequencies")).await;
    eprintln!("frequencies: {frequencies}");
    assert_eq!(frequencies["resolution_hz"], 1.0);
    let peaks = frequencies["peaks"].as_array().unwrap();
    assert_eq!(
        peaks.len(),
        1,
        "one tone, no side lobes or noise: {peaks:?}"
    );
    let f = peaks[0]["frequency_hz"].as_f64().unwrap();
    assert!((f - 5.0).abs() / 5.0 < 5e-4, "{f}");
    let amplitude = peaks[0]["amplitude"].as_f64().unwrap();
    // Measured +0.5 %; the tracker's own amplitude error on this scene is +0.2–0.4 %.
    assert!((amplitude - 1.0).abs() < 0.015, "{amplitude}");
    assert_eq!(peaks[0]["band"], Value::Null);

    let report = get_json(&app, &format!("/v1/jobs/{id}/report")).await;
    eprintln!("report: {report}");
    assert_eq!(report["directions"], json!(["x", "y"]));
    assert_eq!(report["ods_method"], "real");
    let ods: Vec<f64> = report["modes"][0]["ods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(ods.iter().all(|v| (v - 1.0).abs() < 0.01), "{ods:?}");
    let mac = report["mac"]["values"][0][0].as_f64().unwrap();
    assert!(mac > 0.9999, "{mac}");
    assert_eq!(report["mac"]["reference"][0]["source"], "mode_shapes");
    let trac = report["trac"].as_array().unwrap();
    assert_eq!(trac.len(), 2);
    for t in trac {
        assert!(t["trac"].as_f64().unwrap() > 0.999, "{t}");
        assert!(t["mse"].as_f64().unwrap() < 4e-4, "{t}");
    }
    assert_eq!(report["cantilever"], Value::Null);

    // The same results as tables: each parsed back equals the JSON, value for value.
    let table = |name: &'static str| {
        let app = &app;
        let id = id.clone();
        async move {
            let r = app.get(&format!("/v1/jobs/{id}/exports/{name}")).await;
            assert_eq!(r.status(), 200, "{name}");
            assert_eq!(r.headers()["content-type"], "text/csv; charset=utf-8");
            assert_eq!(
                r.headers()["content-disposition"],
                format!("attachment; filename=\"{id}-{name}\"").as_str()
            );
            let text = r.text().await.unwrap();
            assert!(text.ends_with("\r\n"));
            text.split_terminator("\r\n")
                .map(|l| l.split(',').map(String::from).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        }
    };
    let num = |s: &str| s.parse::<f64>().unwrap();
    let displacements = get_json(&app, &format!("/v1/jobs/{id}/displacements")).await;
    let rows = table("series.csv").await;
    assert_eq!(
        rows[0][..5],
        [
            "time_s",
            "right_edge.dx_px",
            "right_edge.dy_px",
            "right_edge.std_x_px",
            "right_edge.std_y_px"
        ]
    );
    assert_eq!(rows.len(), 1 + 250);
    for (k, s) in displacements["series"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        for (j, key) in ["dx", "dy", "std_x", "std_y"].into_iter().enumerate() {
            let json: Vec<f64> = s[key]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let csv: Vec<f64> = rows[1..].iter().map(|r| num(&r[1 + 4 * k + j])).collect();
            assert_eq!(csv, json, "{key} of series {k}");
        }
    }
    assert_eq!(num(&rows[250][0]), 249.0 / 250.0);
    let rows = table("spectra.csv").await;
    assert_eq!(rows.len(), 1 + 4 * 129, "a row per series and bin");
    let mut at = 1;
    for s in spectra {
        for (f, a) in s["frequencies_hz"]
            .as_array()
            .unwrap()
            .iter()
            .zip(s["amplitude"].as_array().unwrap())
        {
            let r = &rows[at];
            assert_eq!(
                (r[0].as_str(), r[2].as_str()),
                (s["roi"].as_str().unwrap(), s["direction"].as_str().unwrap())
            );
            assert_eq!(
                (num(&r[3]), num(&r[4])),
                (f.as_f64().unwrap(), a.as_f64().unwrap())
            );
            at += 1;
        }
    }
    let rows = table("frequencies.csv").await;
    assert_eq!(rows.len(), 2);
    assert_eq!(num(&rows[1][0]), f);
    assert_eq!(num(&rows[1][2]), amplitude);
    let rows = table("shapes.csv").await;
    assert_eq!(
        rows[0],
        ["mode", "frequency_hz", "band", "roi", "direction", "ods"]
    );
    let f_text = f.to_string();
    let ods_text: Vec<String> = ods.iter().map(f64::to_string).collect();
    assert_eq!(rows[1], ["1", &f_text, "", "right_edge", "x", &ods_text[0]]);
    assert_eq!(
        rows[2],
        ["1", &f_text, "", "bottom_edge", "y", &ods_text[1]]
    );
    assert_eq!(rows.len(), 3);
    let rows = table("mac.csv").await;
    assert_eq!(
        rows[0],
        [
            "mode",
            "frequency_hz",
            "band",
            "reference",
            "reference_source",
            "reference_frequency_hz",
            "mac"
        ]
    );
    assert_eq!(
        rows[1],
        ["1", &f_text, "", "1", "mode_shapes", "5", &mac.to_string()]
    );
    assert_eq!(rows.len(), 2);
    let rows = table("trac.csv").await;
    assert_eq!(rows[0], ["roi", "band", "direction", "trac", "mse_px2"]);
    assert_eq!(rows.len(), 3);
    for (row, t) in rows[1..].iter().zip(trac) {
        assert_eq!(
            (row[0].as_str(), row[2].as_str()),
            (t["roi"].as_str().unwrap(), t["direction"].as_str().unwrap())
        );
        assert_eq!(
            (num(&row[3]), num(&row[4])),
            (t["trac"].as_f64().unwrap(), t["mse"].as_f64().unwrap())
        );
    }

    // The UFF file: made from the stored documents (pyuff reads it back in CI, see
    // .ci/uff_check.py); nodes at the ROI centres in px, as the recording has no pixel size.
    let r = app.get(&format!("/v1/jobs/{id}/exports/results.uff")).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "text/plain; charset=utf-8");
    let uff = r.text().await.unwrap();
    fn decode<T: serde::de::DeserializeOwned>(v: &Value) -> T {
        serde_json::from_value(v.clone()).unwrap()
    }
    let rois = &spec["rois"];
    let nodes: Vec<hedpf::report::uff::Node> = (0..2)
        .map(|i| hedpf::report::uff::Node {
            name: rois[i]["name"].as_str().unwrap().into(),
            x_px: rois[i]["x"].as_f64().unwrap() + rois[i]["width"].as_f64().unwrap() / 2.0,
            y_px: rois[i]["y"].as_f64().unwrap() + rois[i]["height"].as_f64().unwrap() / 2.0,
        })
        .collect();
    let want = hedpf::report::uff::render(hedpf::report::uff::Input {
        job: &id,
        nodes: &nodes,
        pixel_size_mm: None,
        displacements: &decode(&displacements),
        spectra: &decode::<Vec<_>>(&Value::Array(spectra.clone())),
        report: &decode(&report),
    });
    assert_eq!(uff, want);
    let datasets = |n: &str| uff.lines().filter(|l| *l == n).count();
    assert_eq!(
        (datasets("  2411"), datasets("    58"), datasets("    55")),
        (1, 2 * 2 + 4, 1)
    );

    // The bundle: the documents and exports as served, plots that are drawn, a page.
    let r = app.get(&format!("/v1/jobs/{id}/exports/bundle.zip")).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/zip");
    let bytes = r.bytes().await.unwrap();
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes.to_vec())).unwrap();
    let mut names: Vec<String> = zip.file_names().map(|n| n.unwrap().into_owned()).collect();
    names.sort();
    assert_eq!(
        names,
        [
            "documents/displacements.json",
            "documents/frequencies.json",
            "documents/report.json",
            "documents/spectra.json",
            "index.html",
            "plots/mac.png",
            "plots/ods-mode1.png",
            "plots/series.png",
            "plots/spectra.png",
            "results.uff",
            "tables/frequencies.csv",
            "tables/mac.csv",
            "tables/series.csv",
            "tables/shapes.csv",
            "tables/spectra.csv",
            "tables/trac.csv",
        ]
    );
    let mut read = |name: &str| {
        let mut out = Vec::new();
        std::io::Read::read_to_end(&mut zip.by_name(name).unwrap(), &mut out).unwrap();
        out
    };
    let served = |name: &'static str| {
        let app = &app;
        let id = id.clone();
        async move {
            app.get(&format!("/v1/jobs/{id}/{name}"))
                .await
                .bytes()
                .await
                .unwrap()
                .to_vec()
        }
    };
    assert_eq!(read("documents/report.json"), served("report").await);
    assert_eq!(
        read("tables/series.csv"),
        served("exports/series.csv").await
    );
    assert_eq!(read("results.uff"), uff.as_bytes());
    for plot in [
        "plots/series.png",
        "plots/spectra.png",
        "plots/ods-mode1.png",
        "plots/mac.png",
    ] {
        let image = image::load_from_memory(&read(plot)).unwrap().to_rgb8();
        let inked = image.pixels().filter(|p| p.0 != [255, 255, 255]).count();
        let share = inked as f64 / image.pixels().len() as f64;
        assert!(share > 0.02, "{plot} is drawn: {share:.3} of its pixels");
    }
    let page = String::from_utf8(read("index.html")).unwrap();
    assert!(
        page.contains(&format!("{f:.4}")),
        "the page lists the resonance"
    );
    assert!(
        page.contains("<img src=\"plots/mac.png\""),
        "the page shows the plots"
    );
    assert!(
        !page.contains("http://") && !page.contains("https://"),
        "nothing is fetched"
    );

    let missing = app.get(&format!("/v1/jobs/{id}/exports/series.xlsx")).await;
    assert_eq!(missing.status(), 404);
    let problem: Value = missing.json().await.unwrap();
    assert_eq!(problem["code"], "export_not_found", "{problem}");
    assert!(
        problem["detail"].as_str().unwrap().contains("results.uff"),
        "{problem}"
    );
}

#[tokio::test]
async fn a_job_stored_without_modal_documents_gets_them_on_first_request() {
    let app = spawn_app().await;
    let scene = Square {
        frames: 100,
        ..square()
    };
    let recording = app.upload_scene(&scene).await;
    let id = app
        .submit(&job_spec(&recording, &scene.truth(), &[0, 1], 1000))
        .await["id"]
        .as_str()
        .unwrap()
        .to_owned();
    assert_eq!(app.wait_finished(&id).await["state"], "succeeded");
    let before = app
        .get(&format!("/v1/jobs/{id}/report"))
        .await
        .text()
        .await
        .unwrap();
    let dir = app.stop().await;

    // As a job finished before the modal stage existed: displacements only.
    let db = dir.path().join("hedpf.sqlite");
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display()))
        .await
        .unwrap();
    let cleared = sqlx::query(
        "UPDATE job_results SET spectra = NULL, frequencies = NULL, report = NULL WHERE job_id = ?",
    )
    .bind(&id)
    .execute(&pool)
    .await
    .unwrap();
    assert_eq!(cleared.rows_affected(), 1);
    pool.close().await;

    let app = spawn_on(dir, |_| {}).await;
    let after = app
        .get(&format!("/v1/jobs/{id}/report"))
        .await
        .text()
        .await
        .unwrap();
    assert_eq!(after, before, "the same analysis of the same stored series");
    let spectra = get_json(&app, &format!("/v1/jobs/{id}/spectra")).await;
    assert_eq!(spectra.as_array().unwrap().len(), 4);
    let dir = app.stop().await;
    let pool = sqlx::SqlitePool::connect(&format!(
        "sqlite://{}",
        dir.path().join("hedpf.sqlite").display()
    ))
    .await
    .unwrap();
    let (kept,): (i64,) = sqlx::query_as(
        "SELECT COUNT(*) FROM job_results WHERE job_id = ? AND spectra IS NOT NULL \
         AND frequencies IS NOT NULL AND report IS NOT NULL",
    )
    .bind(&id)
    .fetch_one(&pool)
    .await
    .unwrap();
    assert_eq!(kept, 1, "computed once, then kept");
}

/// Gray levels of row `y` of a preview strip's crop `k` (top half = original, bottom
/// half = magnified).
fn strip_row(png: &[u8], crops: usize, k: usize, magnified: bool, y: usize) -> Vec<u8> {
    let img = image::load_from_memory(png).unwrap().to_luma8();
    let gap = 2;
    let cw = (img.width() as usize - (crops - 1) * gap) / crops;
    let ch = (img.height() as usize - gap) / 2;
    let row0 = if magnified { ch + gap } else { 0 };
    (0..cw)
        .map(|x| img.get_pixel((k * (cw + gap) + x) as u32, (row0 + y) as u32)[0])
        .collect()
}

#[tokio::test]
async fn the_papers_magnified_square_ghosts_and_the_job_reports_its_trac() {
    // Fig. 5: a 220 px square in a 400 px frame, 2 px peak to peak at 5 Hz, α = 20.
    let app = spawn_app().await;
    let scene = square();
    let truth = scene.truth();
    let recording = app.upload_scene(&scene).await;
    let mut spec = job_spec(&recording, &truth, &[0, 1], 3000);
    // The magnified edge swings ±21 px: the ROIs are 80 px across the edge.
    spec["rois"][0]["x"] = json!(truth.rois[0].x - 20);
    spec["rois"][0]["width"] = json!(80);
    spec["rois"][1]["y"] = json!(truth.rois[1].y - 20);
    spec["rois"][1]["height"] = json!(80);
    spec["bands"] = json!([{ "low_hz": 3.0, "high_hz": 7.0, "alpha": 20.0 }]);
    let clean: Vec<f64> = (0..scene.frames)
        .map(|i| (std::f64::consts::TAU * 5.0 * i as f64 / scene.fps).sin())
        .collect();
    spec["reference"] = json!({ "series": [
        { "roi": truth.rois[0].name, "dx": clean },
        { "roi": truth.rois[1].name, "dy": clean },
    ] });
    let id = app.submit(&spec).await["id"].as_str().unwrap().to_owned();
    let done = app.wait_finished(&id).await;
    assert_eq!(done["state"], "succeeded", "{done}");

    let d = app.displacements(&id).await;
    assert_eq!(d.series.len(), 4, "two ROIs, unmagnified and band 0");
    assert_eq!(d.magnification.len(), 2);
    for m in &d.magnification {
        // 1 px at α = 20 is beyond the finest levels (λ 4 px carries 0.1 px): reported.
        assert!(m.levels[0].clipped_fraction > 0.1, "{m:?}");
        assert!(m.warning.as_deref().unwrap().contains("level 0"), "{m:?}");
    }
    let report = get_json(&app, &format!("/v1/jobs/{id}/report")).await;
    let trac = report["trac"]
        .as_array()
        .expect("TRAC against the clean sinusoid");
    assert_eq!(trac.len(), 4);
    for t in trac {
        let v = t["trac"].as_f64().unwrap();
        eprintln!(
            "TRAC {} band {} {}: {v:.4}",
            t["roi"], t["band"], t["direction"]
        );
        if t["band"].is_null() {
            assert!(v >= 0.99, "unmagnified TRAC {v}");
        }
    }
    assert_eq!(
        trac.iter().filter(|t| t["band"] == 0).count(),
        2,
        "band 0 reported for both ROIs"
    );
    // The band series are the magnified motion, larger than the 1 px original (2.3 px
    // measured: the clipped levels hold most of the edge back).
    for (k, s) in d.series.iter().enumerate().skip(2) {
        let v = if k % 2 == 0 { &s.dx } else { &s.dy };
        let a = hedpf::modal::fit::amplitude_at(v, 5.0, scene.fps);
        assert!(a > 1.5, "{} band {:?}: 5 Hz amplitude {a}", s.roi, s.band);
    }

    // The preview strip: 8 frames over one period from mid-recording, originals above.
    let response = app
        .get(&format!("/v1/jobs/{id}/magnified?band=0&roi=right_edge"))
        .await;
    assert_eq!(response.status(), StatusCode::OK);
    assert_eq!(response.headers()["content-type"], "image/png");
    let frames: Vec<usize> = response.headers()["x-frames"]
        .to_str()
        .unwrap()
        .split(',')
        .map(|f| f.parse().unwrap())
        .collect();
    assert_eq!(frames, vec![125, 132, 139, 146, 153, 160, 167, 174]);
    let png = response.bytes().await.unwrap();
    // Ghosting: across the moving edge the magnified crops hold a wide band of
    // intermediate grays (detail left behind); the originals a pixel or two.
    let between = |row: &[u8]| row.iter().filter(|&&v| v > 40 + 24 && v < 200 - 24).count();
    let (mut original, mut magnified) = (0, 0);
    for k in 0..frames.len() {
        original = original.max(between(&strip_row(&png, frames.len(), k, false, 62)));
        magnified = magnified.max(between(&strip_row(&png, frames.len(), k, true, 62)));
    }
    eprintln!("intermediate pixels across the edge: original {original}, magnified {magnified}");
    assert!(
        original <= 3 && magnified >= 3 * original.max(2),
        "{original} vs {magnified}"
    );

    // Without an ROI, the job's first one's strip.
    let first = app.get(&format!("/v1/jobs/{id}/magnified?band=0")).await;
    assert_eq!(first.status(), StatusCode::OK);
    assert_eq!(first.bytes().await.unwrap(), png, "not right_edge's strip");

    for (query, code) in [
        ("band=1&roi=right_edge", "preview_not_found"),
        ("band=1", "preview_not_found"),
        ("band=0&roi=nowhere", "preview_not_found"),
    ] {
        let r = app.get(&format!("/v1/jobs/{id}/magnified?{query}")).await;
        assert_problem(r, StatusCode::NOT_FOUND, code).await;
    }
}

#[tokio::test]
async fn two_methods_on_one_recording_are_compared_per_roi_and_direction() {
    let app = spawn_app().await;
    let scene = Square {
        frames: 100,
        ..square()
    };
    let truth = scene.truth();
    let recording = app.upload_scene(&scene).await;
    let mut ids = Vec::new();
    for method in ["hed-pf", "pme"] {
        let mut spec = job_spec(&recording, &truth, &[0, 1], 3000);
        spec["method"] = json!(method);
        let id = app.submit(&spec).await["id"].as_str().unwrap().to_owned();
        assert_eq!(app.wait_finished(&id).await["state"], "succeeded");
        ids.push(id);
    }
    let post = |body: Value| {
        let app = &app;
        async move {
            app.client
                .post(app.url("/v1/comparisons"))
                .json(&body)
                .send()
                .await
                .unwrap()
        }
    };
    let response = post(json!({ "job_a": ids[0], "job_b": ids[1] })).await;
    assert_eq!(response.status(), StatusCode::OK);
    let c: Value = response.json().await.unwrap();
    assert_eq!(
        (c["method_a"].as_str(), c["method_b"].as_str()),
        (Some("hed-pf"), Some("pme"))
    );
    assert_eq!(c["recording_id"], json!(recording));
    let entries = c["entries"].as_array().unwrap();
    assert_eq!(entries.len(), 4, "two ROIs, x and y: {c}");
    for (roi, direction) in [("right_edge", "x"), ("bottom_edge", "y")] {
        let e = entries
            .iter()
            .find(|e| e["roi"] == roi && e["direction"] == direction)
            .unwrap();
        // Both follow the same 1 px motion: the two series agree.
        assert!(e["trac"].as_f64().unwrap() >= 0.99, "{e}");
        assert!(e["mse"].as_f64().unwrap() < 0.01, "{e}");
    }

    // Another recording's job, an unknown job, a malformed body.
    let other = app
        .upload_scene(&Square {
            frames: 20,
            ..square()
        })
        .await;
    let spec = job_spec(&other, &truth, &[0], 1000);
    let third = app.submit(&spec).await["id"].as_str().unwrap().to_owned();
    app.wait_finished(&third).await;
    let r = post(json!({ "job_a": ids[0], "job_b": third })).await;
    assert_problem(r, StatusCode::UNPROCESSABLE_ENTITY, "recordings_differ").await;
    let r = post(json!({ "job_a": ids[0], "job_b": "nope" })).await;
    assert_problem(r, StatusCode::NOT_FOUND, "job_not_found").await;
    let r = post(json!({ "job_a": ids[0] })).await;
    assert_problem(r, StatusCode::UNPROCESSABLE_ENTITY, "invalid_body").await;
}
