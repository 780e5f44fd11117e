use image::{DynamicImage, ImageBuffer, ImageFormat, Luma};
use reqwest::StatusCode;
use serde_json::Value;

use crate::helpers::*;

#[tokio::test]
async fn the_same_frame_twice_is_a_no_op() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let frame = png8(32, 24, 1);
    let first = app.put_frame(&id, 0, frame.clone()).await;
    assert_eq!(first.status(), StatusCode::CREATED);
    let first: Value = first.json().await.unwrap();
    assert_eq!(first["sha256"], sha256_hex(&frame));
    let again = app.put_frame(&id, 0, frame.clone()).await;
    assert_eq!(again.status(), StatusCode::OK);
    assert_eq!(again.json::<Value>().await.unwrap(), first);
    assert_eq!(app.frame_files(&id).len(), 1);
    let rec = app.recording(&id).await;
    assert_eq!(rec["frame_count"], 1);
    assert_eq!(rec["bytes"], frame.len());
}

#[tokio::test]
async fn different_bytes_at_a_stored_index_conflict_and_leave_the_original() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let original = png8(32, 24, 1);
    app.put_frame(&id, 0, original.clone()).await;
    let response = app.put_frame(&id, 0, png8(32, 24, 2)).await;
    assert_problem(response, StatusCode::CONFLICT, "frame_conflict").await;
    assert_eq!(app.frame_png(&id, 0).await, original);
    assert!(app.temp_files().is_empty());
}

#[tokio::test]
async fn every_frame_shares_the_first_frames_size_and_channels() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    app.put_frame(&id, 0, png8(32, 24, 0)).await;
    let response = app.put_frame(&id, 1, png8(24, 32, 0)).await;
    assert_problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_size_mismatch",
    )
    .await;
    let rgb = encode(DynamicImage::ImageRgb8(rgb8(32, 24)), ImageFormat::Png);
    let response = app.put_frame(&id, 1, rgb).await;
    assert_problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_size_mismatch",
    )
    .await;
    assert_eq!(app.recording(&id).await["frame_count"], 1);
    assert_eq!(app.frame_files(&id).len(), 1);
}

#[tokio::test]
async fn bytes_that_are_no_image_are_undecodable() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let response = app.put_frame(&id, 0, b"GIF89a not accepted".to_vec()).await;
    assert_problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_undecodable",
    )
    .await;
    let mut truncated = png8(64, 64, 3);
    truncated.truncate(truncated.len() - 40);
    let response = app.put_frame(&id, 0, truncated).await;
    assert_problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_undecodable",
    )
    .await;
    let rgba = encode(
        DynamicImage::ImageRgba8(ImageBuffer::from_pixel(4, 4, image::Rgba([1, 2, 3, 4]))),
        ImageFormat::Png,
    );
    let response = app.put_frame(&id, 0, rgba).await;
    assert_problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_pixel_type_unsupported",
    )
    .await;
    assert_eq!(app.recording(&id).await["frame_count"], 0);
    assert!(app.temp_files().is_empty());
}

#[tokio::test]
async fn a_sixteen_bit_tiff_round_trips_as_sixteen_bit_png() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let samples: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_fn(40, 30, |x, y| Luma([(x * 1500 + y * 97) as u16]));
    let tiff = encode(
        DynamicImage::ImageLuma16(samples.clone()),
        ImageFormat::Tiff,
    );
    let response = app.put_frame(&id, 0, tiff).await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let stored: Value = response.json().await.unwrap();
    assert_eq!(stored["format"], "tiff");
    assert_eq!(stored["bit_depth"], 16);
    assert_eq!(stored["channels"], 1);
    let png = app.frame_png(&id, 0).await;
    let back = image::load_from_memory_with_format(&png, ImageFormat::Png).unwrap();
    assert_eq!(back.as_luma16().expect("16-bit gray PNG"), &samples);
}

#[tokio::test]
async fn an_rgb_jpeg_and_a_bmp_round_trip() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let jpeg = encode(DynamicImage::ImageRgb8(rgb8(48, 32)), ImageFormat::Jpeg);
    let response = app.put_frame(&id, 0, jpeg.clone()).await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let stored: Value = response.json().await.unwrap();
    assert_eq!(
        (stored["format"].as_str(), stored["channels"].as_u64()),
        (Some("jpeg"), Some(3))
    );
    let decoded = image::load_from_memory_with_format(&jpeg, ImageFormat::Jpeg)
        .unwrap()
        .to_rgb8();
    let png = app.frame_png(&id, 0).await;
    let back = image::load_from_memory_with_format(&png, ImageFormat::Png).unwrap();
    assert_eq!(back.as_rgb8().expect("8-bit RGB PNG"), &decoded);

    let bmp = encode(DynamicImage::ImageRgb8(rgb8(48, 32)), ImageFormat::Bmp);
    let response = app.put_frame(&id, 1, bmp).await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let back = image::load_from_memory(&app.frame_png(&id, 1).await).unwrap();
    assert_eq!(back.as_rgb8().unwrap(), &rgb8(48, 32));
}

#[tokio::test]
async fn multipart_frames_are_appended_in_part_order_all_or_nothing() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    app.put_frame(&id, 0, png8(16, 16, 0)).await;
    let frames: Vec<Vec<u8>> = (1..4).map(|i| png8(16, 16, i)).collect();
    let mut form = reqwest::multipart::Form::new();
    for (i, f) in frames.iter().enumerate() {
        form = form.part(
            format!("f{i}"),
            reqwest::multipart::Part::bytes(f.clone()).file_name(format!("z{i}.png")),
        );
    }
    let response = app.post_multipart(&id, form).await;
    assert_eq!(response.status(), StatusCode::CREATED);
    assert_eq!(
        response.json::<Value>().await.unwrap(),
        serde_json::json!({ "added": 3, "frame_count": 4 })
    );
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(&app.frame_png(&id, i as u64 + 1).await, f);
    }

    let form = reqwest::multipart::Form::new()
        .part(
            "a",
            reqwest::multipart::Part::bytes(png8(16, 16, 9)).file_name("a.png"),
        )
        .part(
            "b",
            reqwest::multipart::Part::bytes(b"broken".to_vec()).file_name("b.png"),
        );
    let response = app.post_multipart(&id, form).await;
    assert_problem_mentioning(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_undecodable",
        "b.png",
    )
    .await;
    assert_eq!(app.recording(&id).await["frame_count"], 4);
    assert_eq!(app.frame_files(&id).len(), 4);
    assert!(app.temp_files().is_empty());
}

#[tokio::test]
async fn an_empty_body_is_no_frame() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let response = app.put_frame(&id, 0, Vec::new()).await;
    assert_problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_undecodable",
    )
    .await;
    assert_eq!(app.recording(&id).await["frame_count"], 0);
    assert!(app.temp_files().is_empty());
}

#[tokio::test]
async fn other_media_types_are_415() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let response = app
        .client
        .post(app.url(&format!("/v1/recordings/{id}/frames")))
        .header("content-type", "image/png")
        .body(png8(4, 4, 0))
        .send()
        .await
        .unwrap();
    assert_problem(
        response,
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "unsupported_media_type",
    )
    .await;
}
