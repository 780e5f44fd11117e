//! Video uploads: frames from our generator encoded by FFmpeg at test time, lossless
//! (every pixel back) and lossy (a warning on the recording), and the refusals.

use reqwest::StatusCode;
use reqwest::multipart::{Form, Part};
use serde_json::Value;

use crate::helpers::*;
use hedpf::synth::{self, Scene, Square};

fn video_form(bytes: Vec<u8>, name: &str) -> Form {
    Form::new().part("video", Part::bytes(bytes).file_name(name.to_owned()))
}

fn small_square() -> Square {
    Square {
        width: 64,
        height: 48,
        side: 24.0,
        amplitude_px: 0.7,
        frequency_hz: 7.0,
        fps: 100.0,
        frames: 12,
        noise_sigma: 3.0,
        psf_px: 0.0,
        ..Square::default()
    }
}

/// The scene's frames written as PNG and encoded with `codec` into `name`.
fn encoded(scene: &dyn Scene, codec: &[&str], name: &str) -> (Vec<u8>, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    synth::write_video(scene, dir.path()).unwrap();
    let out = dir.path().join(name);
    synth::encode_video(dir.path(), scene.fps(), codec, &out).unwrap();
    (std::fs::read(out).unwrap(), dir)
}

fn gray8(png: &[u8]) -> Vec<u8> {
    let image = image::load_from_memory(png).unwrap();
    image.as_luma8().expect("8-bit gray").as_raw().clone()
}

#[tokio::test]
async fn an_ffv1_video_gives_back_every_pixel_of_the_generated_frames() {
    let app = spawn_app().await;
    // At a high-speed camera's rate, finer than Matroska's 1 ms clock.
    let scene = Square {
        fps: 1500.0,
        frames: 30,
        ..small_square()
    };
    let (video, _dir) = encoded(&scene, &["-c:v", "ffv1", "-pix_fmt", "gray"], "square.mkv");
    let id = app.create_recording(1500.0).await;
    let response = app
        .post_multipart(&id, video_form(video, "square.mkv"))
        .await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let body: Value = response.json().await.unwrap();
    assert_eq!(body["added"], 30);
    assert_eq!(body["source"]["codec"], "ffv1");
    assert_eq!(body["source"]["lossy"], false);
    assert_eq!(body["source"]["bit_depth"], 8);
    let rec = app.recording(&id).await;
    assert_eq!(rec["warnings"], serde_json::json!([]));
    for i in 0..scene.frame_count() {
        assert_eq!(
            gray8(&app.frame_png(&id, i as u64).await),
            scene.render(i).pixels,
            "frame {i}"
        );
    }
}

#[tokio::test]
async fn a_sixteen_bit_ffv1_video_keeps_sixteen_bit_samples() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h, n) = (16u32, 8u32, 4usize);
    let frames: Vec<Vec<u16>> = (0..n)
        .map(|k| {
            (0..w * h)
                .map(|i| ((i * 977 + k as u32 * 4001) % 65536) as u16)
                .collect()
        })
        .collect();
    for (k, f) in frames.iter().enumerate() {
        let png = hedpf::ingest::decode::encode_png(
            w,
            h,
            1,
            &hedpf::ingest::decode::Pixels::U16(f.clone()),
        );
        std::fs::write(dir.path().join(synth::frame_name(k)), png).unwrap();
    }
    let out = dir.path().join("wide.mkv");
    synth::encode_video(
        dir.path(),
        500.0,
        &["-c:v", "ffv1", "-pix_fmt", "gray16le"],
        &out,
    )
    .unwrap();
    let app = spawn_app().await;
    let id = app.create_recording(500.0).await;
    let response = app
        .post_multipart(&id, video_form(std::fs::read(out).unwrap(), "wide.mkv"))
        .await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let body: Value = response.json().await.unwrap();
    assert_eq!(body["source"]["bit_depth"], 16);
    for (k, expected) in frames.iter().enumerate() {
        let png = app.frame_png(&id, k as u64).await;
        let image = image::load_from_memory(&png).unwrap();
        assert_eq!(image.as_luma16().expect("16-bit gray").as_raw(), expected);
    }
}

#[tokio::test]
async fn an_h264_video_is_stored_with_a_lossy_codec_warning() {
    let app = spawn_app().await;
    let scene = small_square();
    let (video, _dir) = encoded(
        &scene,
        &["-c:v", "libx264", "-crf", "18", "-pix_fmt", "gray"],
        "square.mp4",
    );
    let id = app.create_recording(100.0).await;
    let response = app
        .post_multipart(&id, video_form(video, "square.mp4"))
        .await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let body: Value = response.json().await.unwrap();
    assert_eq!(body["source"]["codec"], "h264");
    assert_eq!(body["source"]["lossy"], true);
    let rec = app.recording(&id).await;
    assert_eq!(rec["frame_count"], 12);
    assert_eq!(rec["warnings"][0]["code"], "lossy_codec", "{rec}");
    // Close to the frames, not equal: the noise (σ 3) is what H.264 drops first.
    let got = gray8(&app.frame_png(&id, 5).await);
    let want = scene.render(5).pixels;
    let mean_abs = got
        .iter()
        .zip(&want)
        .map(|(&a, &b)| (a as f64 - b as f64).abs())
        .sum::<f64>()
        / want.len() as f64;
    assert!(mean_abs > 0.0 && mean_abs < 6.0, "mean |Δ| {mean_abs}");

    // A second lossy upload does not repeat the warning.
    let (more, _dir2) = encoded(
        &scene,
        &["-c:v", "libx264", "-crf", "18", "-pix_fmt", "gray"],
        "more.mp4",
    );
    let response = app.post_multipart(&id, video_form(more, "more.mp4")).await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let rec = app.recording(&id).await;
    assert_eq!(rec["frame_count"], 24);
    assert_eq!(rec["warnings"].as_array().unwrap().len(), 1);
}

#[tokio::test]
async fn an_mjpeg_avi_is_read_too() {
    let app = spawn_app().await;
    let scene = small_square();
    let (video, _dir) = encoded(&scene, &["-c:v", "mjpeg", "-q:v", "2"], "square.avi");
    let id = app.create_recording(100.0).await;
    let response = app
        .post_multipart(&id, video_form(video, "square.avi"))
        .await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let body: Value = response.json().await.unwrap();
    assert_eq!(
        (body["added"].as_u64(), body["source"]["codec"].as_str()),
        (Some(12), Some("mjpeg"))
    );
}

#[tokio::test]
async fn bad_videos_are_refused_with_nothing_stored() {
    let app = spawn_app().await;
    let scene = small_square();
    let (video, _dir) = encoded(&scene, &["-c:v", "ffv1", "-pix_fmt", "gray"], "square.mkv");

    // A rate other than the recording's.
    let id = app.create_recording(250.0).await;
    let response = app
        .post_multipart(&id, video_form(video.clone(), "square.mkv"))
        .await;
    assert_problem_mentioning(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "video_fps_mismatch",
        "100 fps",
    )
    .await;

    // Frames over the pixel limit (64 × 48 > 1000), refused before decoding.
    let small = spawn_app_with(|c| c.limits.max_frame_pixels = 1000).await;
    let id2 = small.create_recording(100.0).await;
    let response = small
        .post_multipart(&id2, video_form(video.clone(), "square.mkv"))
        .await;
    assert_problem(response, StatusCode::PAYLOAD_TOO_LARGE, "frame_too_large").await;
    assert!(small.frame_files(&id2).is_empty() && small.temp_files().is_empty());

    // Bytes that are no video at all, and a video cut short.
    let id3 = app.create_recording(100.0).await;
    let response = app
        .post_multipart(
            &id3,
            video_form(b"not a video, just text".repeat(100), "x.mp4"),
        )
        .await;
    assert_problem(response, StatusCode::UNPROCESSABLE_ENTITY, "video_invalid").await;
    let response = app
        .post_multipart(
            &id3,
            video_form(video[..video.len() / 3].to_vec(), "cut.mkv"),
        )
        .await;
    assert_problem(response, StatusCode::UNPROCESSABLE_ENTITY, "video_invalid").await;

    // A video part beside another part.
    let form = video_form(video, "square.mkv")
        .part("frame", Part::bytes(png8(4, 4, 1)).file_name("a.png"));
    let response = app.post_multipart(&id3, form).await;
    assert_problem(response, StatusCode::UNPROCESSABLE_ENTITY, "video_invalid").await;

    for id in [&id, &id3] {
        assert_eq!(app.recording(id).await["frame_count"], 0);
        assert!(app.frame_files(id).is_empty());
    }
    assert!(app.temp_files().is_empty(), "upload files left");
}
