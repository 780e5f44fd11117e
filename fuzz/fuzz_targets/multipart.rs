//! A multipart frame upload as `POST /v1/recordings/{id}/frames` reads it (parts spooled,
//! then frames, a Photron pair, a `.cine` or a video), with a fixed boundary.
#![no_main]

mod common;

use axum::body::Body;
use axum::http::Request;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    static RUNTIME: std::sync::OnceLock<tokio::runtime::Runtime> = std::sync::OnceLock::new();
    let runtime = RUNTIME.get_or_init(|| {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("a runtime")
    });
    let request = Request::builder()
        .method("POST")
        .header("content-type", "multipart/form-data; boundary=XyZ")
        .body(Body::from(data.to_vec()))
        .expect("a request");
    let files = common::files().clone();
    let _ = runtime.block_on(hedpf::api::recordings::read_multipart(
        request,
        100.0,
        files,
        common::limits(),
    ));
});
