use reqwest::StatusCode;
use serde_json::Value;

use crate::helpers::*;

#[tokio::test]
async fn tar_entries_become_frames_in_natural_name_order() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    // Written out of order, with a directory entry, and numbered without padding.
    let tar = tar_of(&[
        ("take/", Vec::new()),
        ("take/frame10.png", png8(20, 10, 10)),
        ("take/frame2.png", png8(20, 10, 2)),
        ("take/frame1.png", png8(20, 10, 1)),
        ("take/frame9.png", png8(20, 10, 9)),
    ]);
    let response = app.post_tar(&id, tar).await;
    assert_eq!(response.status(), StatusCode::CREATED);
    assert_eq!(response.json::<Value>().await.unwrap()["added"], 4);
    for (index, seed) in [1, 2, 9, 10].into_iter().enumerate() {
        assert_eq!(
            app.frame_png(&id, index as u64).await,
            png8(20, 10, seed),
            "index {index}"
        );
    }
}

#[tokio::test]
async fn the_archive_operation_takes_a_tar_and_only_a_tar() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let archive = |content_type: &'static str, body: Vec<u8>| {
        app.client
            .post(app.url(&format!("/v1/recordings/{id}/archive")))
            .header("content-type", content_type)
            .body(body)
            .send()
    };
    let tar = tar_of(&[("b.png", png8(20, 10, 2)), ("a.png", png8(20, 10, 1))]);
    let response = archive("application/x-tar", tar).await.unwrap();
    assert_eq!(response.status(), StatusCode::CREATED);
    assert_eq!(response.json::<Value>().await.unwrap()["frame_count"], 2);
    assert_eq!(app.frame_png(&id, 0).await, png8(20, 10, 1));
    assert_problem(
        archive("image/png", png8(20, 10, 3)).await.unwrap(),
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "unsupported_media_type",
    )
    .await;
    assert_eq!(app.recording(&id).await["frame_count"], 2, "nothing stored");
}

#[tokio::test]
async fn a_tar_with_one_broken_frame_stores_nothing() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    app.put_frame(&id, 0, png8(20, 10, 0)).await;
    let before = app.recording(&id).await;
    let mut broken = png8(20, 10, 5);
    broken.truncate(broken.len() / 2);
    let tar = tar_of(&[
        ("01.png", png8(20, 10, 1)),
        ("02.png", png8(20, 10, 2)),
        ("03.png", broken),
        ("04.png", png8(20, 10, 4)),
    ]);
    let response = app.post_tar(&id, tar).await;
    assert_problem_mentioning(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_undecodable",
        "03.png",
    )
    .await;
    assert_eq!(app.recording(&id).await, before);
    assert_eq!(app.frame_files(&id).len(), 1);
    assert!(app.temp_files().is_empty());
}

#[tokio::test]
async fn tar_entries_that_climb_out_or_are_absolute_are_rejected() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    for name in [
        "../escape.png",
        "frames/../../escape.png",
        "/etc/escape.png",
    ] {
        let response = app
            .post_tar(&id, tar_with_raw_name(name, &png8(8, 8, 0)))
            .await;
        assert_problem_mentioning(
            response,
            StatusCode::UNPROCESSABLE_ENTITY,
            "tar_entry_rejected",
            "escape.png",
        )
        .await;
    }
    let mut builder = tar::Builder::new(Vec::new());
    let mut link = tar::Header::new_gnu();
    link.set_entry_type(tar::EntryType::Symlink);
    link.set_size(0);
    link.set_cksum();
    builder
        .append_link(&mut link, "0.png", "/etc/passwd")
        .unwrap();
    let response = app.post_tar(&id, builder.into_inner().unwrap()).await;
    assert_problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "tar_entry_rejected",
    )
    .await;
    assert_eq!(app.recording(&id).await["frame_count"], 0);
    assert!(!app.data_dir.path().join("escape.png").exists());
}

#[tokio::test]
async fn garbage_that_is_no_tar_is_tar_invalid() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let response = app.post_tar(&id, vec![0x55; 1000]).await;
    assert_problem(response, StatusCode::UNPROCESSABLE_ENTITY, "tar_invalid").await;
}

#[tokio::test]
async fn an_archive_with_only_directories_has_no_frames() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let response = app.post_tar(&id, tar_of(&[("empty/", Vec::new())])).await;
    assert_problem(response, StatusCode::UNPROCESSABLE_ENTITY, "no_frames").await;
    assert_eq!(app.recording(&id).await["frame_count"], 0);
}
