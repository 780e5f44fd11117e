use reqwest::StatusCode;

use crate::helpers::*;

/// A PNG whose header claims `width` × `height` gray pixels, with one tiny IDAT.
fn png_claiming(width: u32, height: u32) -> Vec<u8> {
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = 0xffff_ffffu32;
        for &b in bytes {
            crc ^= b as u32;
            for _ in 0..8 {
                crc = if crc & 1 == 1 {
                    (crc >> 1) ^ 0xedb8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }
    fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
        out.extend((data.len() as u32).to_be_bytes());
        let start = out.len();
        out.extend(kind);
        out.extend(data);
        let crc = crc32(&out[start..]);
        out.extend(crc.to_be_bytes());
    }
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend(width.to_be_bytes());
    ihdr.extend(height.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 0]);
    chunk(&mut png, b"IHDR", &ihdr);
    chunk(
        &mut png,
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    );
    chunk(&mut png, b"IEND", &[]);
    png
}

#[tokio::test]
async fn a_header_claiming_ten_gigapixels_is_rejected_before_decoding() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let response = app.put_frame(&id, 0, png_claiming(100_000, 100_000)).await;
    assert_problem_mentioning(
        response,
        StatusCode::PAYLOAD_TOO_LARGE,
        "frame_too_large",
        "100000×100000",
    )
    .await;
    let tar = tar_of(&[("big.png", png_claiming(100_000, 100_000))]);
    assert_problem(
        app.post_tar(&id, tar).await,
        StatusCode::PAYLOAD_TOO_LARGE,
        "frame_too_large",
    )
    .await;
    assert_eq!(app.recording(&id).await["frame_count"], 0);
}

#[tokio::test]
async fn the_pixel_limit_is_configurable() {
    let app = spawn_app_with(|c| c.limits.max_frame_pixels = 1000).await;
    let id = app.create_recording(100.0).await;
    assert_eq!(
        app.put_frame(&id, 0, png8(40, 25, 0)).await.status(),
        StatusCode::CREATED
    );
    let response = app.put_frame(&id, 1, png8(40, 26, 0)).await;
    assert_problem(response, StatusCode::PAYLOAD_TOO_LARGE, "frame_too_large").await;
}

#[tokio::test]
async fn a_body_over_the_limit_is_413_and_the_server_stays_healthy() {
    let app = spawn_app_with(|c| c.limits.max_body_bytes = 64 * 1024).await;
    let id = app.create_recording(100.0).await;
    // Declared length over the limit: refused before the body is read.
    let big = vec![0u8; 512 * 1024];
    let response = app.put_frame(&id, 0, big.clone()).await;
    assert_problem(response, StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large").await;
    // No declared length (chunked): refused once the limit is passed while streaming.
    // A well-formed archive, so that only its size is wrong.
    let tar = tar_of(&[("big.png", vec![7u8; 256 * 1024])]);
    let chunks: Vec<Result<Vec<u8>, std::io::Error>> =
        tar.chunks(16 * 1024).map(|c| Ok(c.to_vec())).collect();
    let response = app
        .client
        .post(app.url(&format!("/v1/recordings/{id}/frames")))
        .header("content-type", "application/x-tar")
        .body(reqwest::Body::wrap_stream(futures_util::stream::iter(
            chunks,
        )))
        .send()
        .await
        .unwrap();
    assert_problem(response, StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large").await;
    assert!(app.temp_files().is_empty());
    let health = app.get("/healthz").await;
    assert_eq!(health.status(), StatusCode::OK);
    assert_eq!(
        app.put_frame(&id, 0, png8(32, 32, 0)).await.status(),
        StatusCode::CREATED
    );
}

#[tokio::test]
async fn frames_per_recording_and_tar_entries_are_bounded() {
    let app = spawn_app_with(|c| {
        c.limits.max_frames_per_recording = 3;
        c.limits.max_tar_entries = 4;
    })
    .await;
    let id = app.create_recording(100.0).await;
    let response = app.put_frame(&id, 3, png8(8, 8, 0)).await;
    assert_problem(response, StatusCode::PAYLOAD_TOO_LARGE, "too_many_frames").await;
    let five: Vec<(String, Vec<u8>)> = (0..5)
        .map(|i| (format!("{i}.png"), png8(8, 8, i)))
        .collect();
    let five: Vec<(&str, Vec<u8>)> = five.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    assert_problem(
        app.post_tar(&id, tar_of(&five)).await,
        StatusCode::PAYLOAD_TOO_LARGE,
        "too_many_entries",
    )
    .await;
    assert_problem(
        app.post_tar(&id, tar_of(&five[..4])).await,
        StatusCode::PAYLOAD_TOO_LARGE,
        "too_many_frames",
    )
    .await;
    assert_eq!(
        app.post_tar(&id, tar_of(&five[..3])).await.status(),
        StatusCode::CREATED
    );
    assert_eq!(app.recording(&id).await["frame_count"], 3);
}

#[tokio::test]
async fn unpacked_tar_bytes_are_bounded() {
    let app = spawn_app_with(|c| c.limits.max_unpacked_bytes = 1000).await;
    let id = app.create_recording(100.0).await;
    let tar = tar_of(&[("0.png", png8(64, 64, 0)), ("1.png", png8(64, 64, 1))]);
    assert_problem(
        app.post_tar(&id, tar).await,
        StatusCode::PAYLOAD_TOO_LARGE,
        "unpacked_too_large",
    )
    .await;
}

#[tokio::test]
async fn a_chunked_multipart_body_over_the_limit_is_413() {
    let app = spawn_app_with(|c| c.limits.max_body_bytes = 64 * 1024).await;
    let id = app.create_recording(100.0).await;
    // A streamed part has no declared length, so the limit is met while reading.
    let chunks: Vec<Result<Vec<u8>, std::io::Error>> =
        (0..16).map(|_| Ok(vec![1u8; 16 * 1024])).collect();
    let part = reqwest::multipart::Part::stream(reqwest::Body::wrap_stream(
        futures_util::stream::iter(chunks),
    ))
    .file_name("big.png");
    let response = app
        .post_multipart(&id, reqwest::multipart::Form::new().part("f", part))
        .await;
    assert_problem(response, StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large").await;
    assert!(app.temp_files().is_empty());
    assert_eq!(app.get("/healthz").await.status(), StatusCode::OK);
}
