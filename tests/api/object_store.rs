//! Frames in an S3-compatible object store (`[object_store]`), over real HTTP, against a
//! real S3 server process (moto's, see `common/s3.rs`): uploads land in the bucket under
//! the keys the index records, with its sizes and sha256; a job reads them back to the
//! documents a data-dir run gives; a large frame goes up as a multipart upload; a
//! changed object is refused by its hash; a deleted recording leaves no objects.

use std::io::Cursor;

use hedpf::objects::ObjectFrames;
use hedpf::synth::{Scene, Square};
use image::{ImageBuffer, ImageFormat, Luma};
use object_store::ObjectStoreExt;
use reqwest::StatusCode;
use serde_json::Value;

use crate::helpers::{TestApp, assert_problem, job_spec, spawn_app, spawn_app_with};
use crate::s3;

/// A client of the bucket of our own, to change an object behind the service's back.
fn bucket_client(config: &hedpf::config::ObjectStoreConfig) -> object_store::aws::AmazonS3 {
    object_store::aws::AmazonS3Builder::new()
        .with_bucket_name(config.bucket.clone().unwrap())
        .with_endpoint(config.endpoint.clone().unwrap())
        .with_allow_http(true)
        .with_region("us-east-1")
        .with_access_key_id(s3::ACCESS_KEY_ID)
        .with_secret_access_key(s3::SECRET_ACCESS_KEY)
        .build()
        .unwrap()
}

/// Every frame row of `recording`, as listed.
async fn frame_rows(app: &TestApp, recording: &str) -> Vec<Value> {
    let page: Value = app
        .get(&format!("/v1/recordings/{recording}/frames?limit=500"))
        .await
        .json()
        .await
        .unwrap();
    page["items"].as_array().unwrap().clone()
}

/// Files under `dir`, recursively.
fn files_under(dir: &std::path::Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |entries| {
        entries
            .flatten()
            .map(|e| {
                if e.path().is_dir() {
                    files_under(&e.path())
                } else {
                    1
                }
            })
            .sum()
    })
}

#[tokio::test]
async fn frames_live_in_the_bucket_and_jobs_read_them_back_verified() {
    let Some(server) = s3::server() else {
        return;
    };
    let config = server.fresh_bucket().await;
    let objects = ObjectFrames::connect(&config)
        .await
        .expect("bucket answers");
    let app = spawn_app_with(|c| c.object_store = config.clone()).await;
    let local = spawn_app().await;
    let scene = Square {
        frames: 48,
        noise_sigma: 2.0,
        seed: 5,
        ..Square::default()
    };
    let recording = app.upload_scene(&scene).await;

    // Each frame is an object under the key its row names, of the size and hash it
    // records; none is kept in the data dir.
    let rows = frame_rows(&app, &recording).await;
    assert_eq!(rows.len(), 48);
    let mut keys = objects.keys_of(&recording).await.unwrap();
    keys.sort();
    assert_eq!(keys.len(), 48, "{keys:?}");
    for (row, key) in rows.iter().zip(&keys) {
        let index = row["index"].as_u64().unwrap();
        assert_eq!(key, &format!("frames/{recording}/{index:08}.png"));
        let size = row["size"].as_u64().unwrap();
        let sha = row["sha256"].as_str().unwrap();
        objects
            .read(key, size, sha)
            .await
            .expect("the object is the frame indexed");
    }
    assert_eq!(files_under(&app.data_dir.path().join("frames")), 0);

    // A job reads them back (through local copies) to the documents of the same job on
    // frames kept in a data dir, byte for byte; a frame is served as uploaded.
    let spec = job_spec(&recording, &scene.truth(), &[0, 1], 1000);
    let job = app.submit(&spec).await["id"].as_str().unwrap().to_owned();
    let done = app.wait_finished(&job).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    let local_recording = local.upload_scene(&scene).await;
    let local_job = local
        .submit(&job_spec(&local_recording, &scene.truth(), &[0, 1], 1000))
        .await["id"]
        .as_str()
        .unwrap()
        .to_owned();
    assert_eq!(local.wait_finished(&local_job).await["state"], "succeeded");
    for ((part, a), (_, b)) in app
        .documents(&job)
        .await
        .iter()
        .zip(&local.documents(&local_job).await)
    {
        assert!(
            a == b,
            "{part}: the object store's run and the data dir's differ"
        );
    }
    let served = app
        .get(&format!("/v1/recordings/{recording}/frames/7"))
        .await;
    assert_eq!(served.status(), StatusCode::OK);
    assert_eq!(
        served.bytes().await.unwrap().as_ref(),
        hedpf::synth::frame_png(&scene, 7).as_slice()
    );

    // An object changed behind the index (same size, other bytes) is refused by its hash:
    // served as frame_corrupt, and a job that has to fetch it fails at once with that code.
    let key = &keys[7];
    let mut bytes = objects
        .read(
            key,
            rows[7]["size"].as_u64().unwrap(),
            rows[7]["sha256"].as_str().unwrap(),
        )
        .await
        .unwrap()
        .to_vec();
    let last = bytes.len() - 20;
    bytes[last] ^= 0x55;
    bucket_client(&config)
        .put(&object_store::path::Path::from(key.as_str()), bytes.into())
        .await
        .expect("the object is replaced");
    let response = app
        .get(&format!("/v1/recordings/{recording}/frames/7"))
        .await;
    let body = assert_problem(response, StatusCode::INTERNAL_SERVER_ERROR, "frame_corrupt").await;
    assert!(
        body["detail"].as_str().unwrap().contains(key.as_str()),
        "{body}"
    );
    std::fs::remove_dir_all(app.data_dir.path().join("cache").join(&recording)).unwrap();
    let again = app.submit(&spec).await["id"].as_str().unwrap().to_owned();
    let failed = app.wait_finished(&again).await;
    assert_eq!(failed["state"], "failed", "{failed}");
    assert_eq!(failed["error"]["code"], "frame_corrupt", "{failed}");
    assert_eq!(failed["attempts"], 1, "{failed}");
}

#[tokio::test]
async fn a_missing_bucket_stops_the_start_with_its_name() {
    let Some(server) = s3::server() else {
        return;
    };
    let mut config = server.fresh_bucket().await;
    config.bucket = Some("no-such-bucket-here".into());
    let dir = tempfile::tempdir().unwrap();
    let err = hedpf::app::Application::build(hedpf::config::Config {
        bind: "127.0.0.1:0".parse().unwrap(),
        data_dir: dir.path().to_path_buf(),
        object_store: config,
        ..hedpf::config::Config::default()
    })
    .await
    .err()
    .expect("the start is refused");
    let text = format!("{err:#}");
    assert!(
        text.contains("object store") && text.contains("no-such-bucket-here"),
        "{text}"
    );
}

#[tokio::test]
async fn a_large_frame_goes_up_in_parts_and_comes_back_whole() {
    let Some(server) = s3::server() else {
        return;
    };
    let mut config = server.fresh_bucket().await;
    config.part_size_mib = 5;
    let objects = ObjectFrames::connect(&config).await.unwrap();
    let app = spawn_app_with(|c| c.object_store = config.clone()).await;
    // 16-bit noise does not compress: a PNG of ~6 MiB, two parts of 5 MiB and the rest.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let image = ImageBuffer::<Luma<u16>, _>::from_fn(1800, 1800, |_, _| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        Luma([state as u16])
    });
    let mut png = Vec::new();
    image
        .write_to(&mut Cursor::new(&mut png), ImageFormat::Png)
        .unwrap();
    assert!(png.len() > 5 << 20, "{} bytes", png.len());
    let recording = app.create_recording(100.0).await;
    let response = app
        .client
        .put(app.url(&format!("/v1/recordings/{recording}/frames/0")))
        .body(png.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(
        response.status(),
        StatusCode::CREATED,
        "{:?}",
        response.text().await
    );
    let key = format!("frames/{recording}/00000000.png");
    let head = reqwest::Client::new()
        .head(format!(
            "{}/{}/{key}",
            server.endpoint,
            config.bucket.as_deref().unwrap()
        ))
        .send()
        .await
        .unwrap();
    let etag = head.headers()["etag"].to_str().unwrap().to_owned();
    assert!(
        etag.trim_matches('"').ends_with("-2"),
        "a 2-part upload's ETag: {etag}"
    );
    let served = app
        .get(&format!("/v1/recordings/{recording}/frames/0"))
        .await;
    assert_eq!(served.status(), StatusCode::OK);
    assert!(served.bytes().await.unwrap().as_ref() == png.as_slice());

    // Deleting the recording deletes its objects.
    let deleted = app
        .client
        .delete(app.url(&format!("/v1/recordings/{recording}")))
        .send()
        .await
        .unwrap();
    assert_eq!(deleted.status(), StatusCode::NO_CONTENT);
    assert!(objects.keys_of(&recording).await.unwrap().is_empty());
}
