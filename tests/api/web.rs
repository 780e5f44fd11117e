//! The lab page and `/docs`: embedded files served over real HTTP, gzipped and cached,
//! open without a key while `/v1` still needs one; and the suggested-ROIs endpoint on a
//! synthetic cantilever whose beam edges are known.

use std::collections::BTreeSet;
use std::path::Path;

use hedpf::synth::{Cantilever, Scene};
use reqwest::StatusCode;
use reqwest::header::{ACCEPT_ENCODING, CONTENT_ENCODING, ETAG, IF_NONE_MATCH};
use serde_json::{Value, json};

use crate::helpers::{assert_problem, png8, spawn_app, spawn_app_with};

fn files_under(dir: &Path, root: &Path, out: &mut BTreeSet<String>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files_under(&path, root, out);
        } else {
            out.insert(
                path.strip_prefix(root)
                    .unwrap()
                    .to_str()
                    .unwrap()
                    .replace('\\', "/"),
            );
        }
    }
}

#[test]
fn every_file_in_web_is_embedded_and_the_pages_name_only_embedded_files() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("web");
    let mut on_disk = BTreeSet::new();
    files_under(&root, &root, &mut on_disk);
    on_disk.remove("vendor.sh");
    let embedded: BTreeSet<String> = hedpf::api::web::ASSETS
        .iter()
        .map(|a| a.path.to_owned())
        .collect();
    assert_eq!(on_disk, embedded, "web/ and the embedded list differ");
    // The page's own files load nothing from elsewhere: every src/href is one of ours.
    for page in ["index.html", "docs.html", "app.js", "docs.js", "app.css"] {
        let text = std::fs::read_to_string(root.join(page)).unwrap();
        assert!(
            !text.contains("http://") && !text.contains("https://") && !text.contains("//cdn"),
            "{page} names an outside URL"
        );
        for (at, _) in text.match_indices("/assets/") {
            let rest = &text[at + "/assets/".len()..];
            let name: String = rest
                .chars()
                .take_while(|c| !matches!(c, '"' | '\'' | ')' | ' ' | '`'))
                .collect();
            assert!(
                embedded.contains(&name),
                "{page} names /assets/{name}, not embedded"
            );
        }
    }
    // The vendored files are those the script pinned, unchanged.
    let sums = std::fs::read_to_string(root.join("vendor/SHA256SUMS")).unwrap();
    for line in sums.lines() {
        let (sum, name) = line.split_once("  ").unwrap();
        let bytes = std::fs::read(root.join("vendor").join(name)).unwrap();
        assert_eq!(
            hex_sha256(&bytes),
            sum,
            "vendor/{name} differs from SHA256SUMS"
        );
    }
}

fn hex_sha256(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))
}

#[tokio::test]
async fn the_page_and_its_assets_are_served_gzipped_with_etags_and_a_strict_policy() {
    let app = spawn_app().await;
    let page = app.get("/").await;
    assert_eq!(page.status(), StatusCode::OK);
    assert_eq!(page.headers()["content-type"], "text/html; charset=utf-8");
    let csp = page.headers()["content-security-policy"]
        .to_str()
        .unwrap()
        .to_owned();
    assert!(
        csp.contains("default-src 'self'") && csp.contains("connect-src 'self'"),
        "{csp}"
    );
    let html = page.text().await.unwrap();
    assert!(
        html.contains("/assets/app.js") && html.contains("uPlot.iife.min.js"),
        "{html}"
    );

    let plain = app
        .client
        .get(app.url("/assets/app.js"))
        .header(ACCEPT_ENCODING, "identity")
        .send()
        .await
        .unwrap();
    assert_eq!(plain.status(), StatusCode::OK);
    assert!(plain.headers().get(CONTENT_ENCODING).is_none());
    let etag = plain.headers()[ETAG].clone();
    let body = plain.bytes().await.unwrap();
    assert_eq!(
        &body[..],
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("web/app.js")).unwrap()
    );

    // reqwest is built without gzip: the raw body is the gzip stream, which decodes to the file.
    let gz = app
        .client
        .get(app.url("/assets/app.js"))
        .header(ACCEPT_ENCODING, "gzip, br")
        .send()
        .await
        .unwrap();
    assert_eq!(gz.headers()[CONTENT_ENCODING], "gzip");
    assert_eq!(gz.headers()[ETAG], etag);
    let packed = gz.bytes().await.unwrap();
    assert!(
        packed.len() < body.len() / 2,
        "{} of {}",
        packed.len(),
        body.len()
    );
    let mut unpacked = Vec::new();
    std::io::Read::read_to_end(
        &mut flate2::read::GzDecoder::new(&packed[..]),
        &mut unpacked,
    )
    .unwrap();
    assert_eq!(unpacked, body);

    let again = app
        .client
        .get(app.url("/assets/app.js"))
        .header(IF_NONE_MATCH, etag)
        .send()
        .await
        .unwrap();
    assert_eq!(again.status(), StatusCode::NOT_MODIFIED);

    let docs = app.get("/docs").await;
    assert_eq!(docs.status(), StatusCode::OK);
    let docs = docs.text().await.unwrap();
    assert!(
        docs.contains("/assets/vendor/swagger-ui/swagger-ui-bundle.js"),
        "{docs}"
    );
    let vendored = app
        .get("/assets/vendor/swagger-ui/swagger-ui-bundle.js")
        .await;
    assert_eq!(vendored.headers()["cache-control"], "public, max-age=86400");

    assert_problem(
        app.get("/assets/nothing.js").await,
        StatusCode::NOT_FOUND,
        "not_found",
    )
    .await;
    // Encoded slashes, so the client does not fold the `..` away: the asset handler
    // itself sees `vendor/../../Cargo.toml` and serves only what its table names.
    let escape = assert_problem(
        app.get("/assets/vendor%2F..%2F..%2FCargo.toml").await,
        StatusCode::NOT_FOUND,
        "not_found",
    )
    .await;
    assert_eq!(escape["detail"], "no such asset", "{escape}");
}

#[tokio::test]
async fn with_keys_the_page_is_open_and_v1_still_asks_for_one() {
    let app = spawn_app_with(|c| c.api_keys = vec!["k1".into()]).await;
    for path in [
        "/",
        "/docs",
        "/assets/app.js",
        "/assets/vendor/uplot/uPlot.iife.min.js",
    ] {
        assert_eq!(app.get(path).await.status(), StatusCode::OK, "{path}");
    }
    assert_problem(
        app.get("/v1/recordings").await,
        StatusCode::UNAUTHORIZED,
        "unauthorized",
    )
    .await;
}

fn beam() -> Cantilever {
    Cantilever {
        frames: 24,
        ..Cantilever::default()
    }
}

#[tokio::test]
async fn suggested_rois_lie_along_the_beams_edges_and_a_job_on_them_is_accepted() {
    let app = spawn_app().await;
    let scene = beam();
    let truth = scene.truth();
    let recording = app.upload_scene(&scene).await;
    let response = app
        .get(&format!(
            "/v1/recordings/{recording}/roi-suggestions?count=6"
        ))
        .await;
    assert_eq!(response.status(), StatusCode::OK);
    let s: Value = response.json().await.unwrap();
    assert_eq!(
        (s["width"].as_u64(), s["height"].as_u64()),
        (Some(1024), Some(192))
    );
    let rois = s["rois"].as_array().unwrap();
    assert_eq!(rois.len(), 6, "{s}");
    // The beam's sides: its top at centre_y − thickness/2 and its bottom 24 px below; the
    // truth's ROIs sit on the top side.
    let top = truth.rois[0].y as f64 + truth.rois[0].height as f64 / 2.0;
    let bottom = top + scene.thickness_px;
    let (start, end) = (scene.clamp_x, scene.clamp_x + scene.length_px);
    for r in rois {
        let centre_y = r["y"].as_f64().unwrap() + r["height"].as_f64().unwrap() / 2.0;
        // Within the rounding of the ROI's corner and of the truth's.
        let on_side = (centre_y - top).abs() <= 1.0 || (centre_y - bottom).abs() <= 1.0;
        assert!(on_side, "{r} is on neither side ({top}, {bottom})");
        let (x, w) = (r["x"].as_f64().unwrap(), r["width"].as_f64().unwrap());
        assert!(
            x >= start - 2.0 && x + w <= end + 2.0,
            "{r} is off the beam ({start}..{end})"
        );
        assert_eq!(r["direction"], "y");
        assert_eq!(
            (r["width"].as_u64(), r["height"].as_u64()),
            (Some(48), Some(32))
        );
        let edge = &s["edges"][r["edge"].as_u64().unwrap() as usize];
        assert_eq!(edge["orientation"], "horizontal", "{edge}");
    }
    // Every suggestion passes the job's checks of the first frame.
    let spec = json!({
        "recording_id": recording,
        "rois": rois.iter().map(|r| json!({ "name": r["name"], "x": r["x"], "y": r["y"], "width": r["width"], "height": r["height"] })).collect::<Vec<_>>(),
        "particles": 500,
    });
    let job = app.submit(&spec).await;
    assert_eq!(job["state"], "queued", "{job}");

    // Taller than the beam: each place would cover both sides, so none is offered.
    let tall: Value = app
        .get(&format!(
            "/v1/recordings/{recording}/roi-suggestions?across=64"
        ))
        .await
        .json()
        .await
        .unwrap();
    assert!(tall["rois"].as_array().unwrap().is_empty(), "{tall}");
    assert!(tall["passed_over"].as_u64().unwrap() >= 2, "{tall}");
}

#[tokio::test]
async fn suggestions_refuse_what_they_cannot_do() {
    let app = spawn_app().await;
    let missing = "/v1/recordings/nope/roi-suggestions";
    assert_problem(
        app.get(missing).await,
        StatusCode::NOT_FOUND,
        "recording_not_found",
    )
    .await;
    let empty = app.create_recording(100.0).await;
    let path = format!("/v1/recordings/{empty}/roi-suggestions");
    assert_problem(
        app.get(&path).await,
        StatusCode::CONFLICT,
        "recording_empty",
    )
    .await;
    assert_eq!(
        app.put_frame(&empty, 0, png8(64, 32, 1)).await.status(),
        StatusCode::CREATED
    );
    for query in ["count=0", "count=65", "along=4", "across=2000", "count=x"] {
        let problem = assert_problem(
            app.get(&format!("{path}?{query}")).await,
            StatusCode::BAD_REQUEST,
            "invalid_query",
        )
        .await;
        assert!(
            problem["detail"]
                .as_str()
                .unwrap()
                .contains(query.split('=').next().unwrap()),
            "{problem}"
        );
    }
    assert_problem(
        app.get(&format!("{path}?edge_model=nothing")).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "edge_model_unavailable",
    )
    .await;
    // A frame with no straight edge: nothing suggested, and no error.
    let s: Value = app.get(&path).await.json().await.unwrap();
    assert_eq!(s["rois"].as_array().map(Vec::len), Some(0), "{s}");
}
