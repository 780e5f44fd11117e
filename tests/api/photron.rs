use reqwest::StatusCode;
use reqwest::multipart::{Form, Part};
use serde_json::Value;

use crate::helpers::*;

fn photron_form(header: &str, mraw: &str) -> Form {
    let cih = std::fs::read(fixture(header)).expect("Photron fixture header");
    let raw = std::fs::read(fixture(mraw)).expect("Photron fixture frames");
    // The .mraw first: the order of the parts must not matter.
    Form::new()
        .part("mraw", Part::bytes(raw).file_name("data_showcase.mraw"))
        .part("header", Part::bytes(cih).file_name("data_showcase.cih"))
}

#[tokio::test]
async fn the_photron_fixture_is_ingested_as_75_frames_of_640_by_40() {
    let app = spawn_app().await;
    let id = app.create_recording(150.0).await;
    let response = app
        .post_multipart(
            &id,
            photron_form("photron/data_showcase.cih", "photron/data_showcase.mraw"),
        )
        .await;
    assert_eq!(response.status(), StatusCode::CREATED);
    assert_eq!(
        response.json::<Value>().await.unwrap(),
        serde_json::json!({ "added": 75, "frame_count": 75 })
    );
    let rec = app.recording(&id).await;
    assert_eq!(
        (
            rec["width"].as_u64(),
            rec["height"].as_u64(),
            rec["channels"].as_u64()
        ),
        (Some(640), Some(40), Some(1))
    );
    assert_eq!(app.seal(&id).await.status(), StatusCode::OK);

    // Frame 10 is bytes 10·640·40 .. 11·640·40 of the .mraw, row by row.
    let raw = std::fs::read(fixture("photron/data_showcase.mraw")).unwrap();
    let png = app.frame_png(&id, 10).await;
    let frame = image::load_from_memory(&png).unwrap();
    let gray = frame.as_luma8().expect("8-bit gray");
    assert_eq!(gray.as_raw().as_slice(), &raw[10 * 640 * 40..11 * 640 * 40]);
}

#[tokio::test]
async fn a_photron_header_whose_rate_disagrees_with_the_recording_is_422() {
    let app = spawn_app().await;
    let id = app.create_recording(15_000.0).await;
    let response = app
        .post_multipart(
            &id,
            photron_form("photron/data_showcase.cih", "photron/data_showcase.mraw"),
        )
        .await;
    assert_problem_mentioning(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "photron_fps_mismatch",
        "save step 100",
    )
    .await;
    assert_eq!(app.recording(&id).await["frame_count"], 0);
}

#[tokio::test]
async fn a_short_mraw_is_422() {
    let app = spawn_app().await;
    let id = app.create_recording(150.0).await;
    let cih = std::fs::read(fixture("photron/data_showcase.cih")).unwrap();
    let mut raw = std::fs::read(fixture("photron/data_showcase.mraw")).unwrap();
    raw.truncate(raw.len() - 1);
    let form = Form::new()
        .part("header", Part::bytes(cih).file_name("x.cih"))
        .part("mraw", Part::bytes(raw).file_name("x.mraw"));
    let response = app.post_multipart(&id, form).await;
    assert_problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "photron_invalid",
    )
    .await;
}

#[tokio::test]
async fn a_packed_twelve_bit_recording_keeps_its_samples() {
    let app = spawn_app().await;
    let id = app.create_recording(500.0).await;
    let (w, h, n) = (6u32, 4u32, 3u32);
    let samples: Vec<u16> = (0..w * h * n).map(|i| ((i * 173) % 4096) as u16).collect();
    let packed: Vec<u8> = samples
        .chunks(2)
        .flat_map(|p| {
            [
                (p[0] >> 4) as u8,
                (((p[0] & 0xf) << 4) | (p[1] >> 8)) as u8,
                (p[1] & 0xff) as u8,
            ]
        })
        .collect();
    let cih = format!(
        "Record Rate(fps) : 1000\nTotal Frame : {n}\nSave Step : 2\nImage Width : {w}\nImage Height : {h}\nColor Type : Mono\nColor Bit : 12\nFile Format : MRaw\n"
    );
    let form = Form::new()
        .part(
            "header",
            Part::bytes(cih.into_bytes()).file_name("beam.cih"),
        )
        .part("mraw", Part::bytes(packed).file_name("beam.mraw"));
    let response = app.post_multipart(&id, form).await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let png = app.frame_png(&id, 2).await;
    let back = image::load_from_memory(&png).unwrap();
    let got = back.as_luma16().expect("16-bit gray").as_raw().clone();
    assert_eq!(got, samples[(2 * w * h) as usize..].to_vec());
}
