//! hedpf: vibration measurement from high-speed camera image sequences.
//!
//! The service shell (`api`, `store`, `ingest`, `app`) takes recordings in and keeps them;
//! `onnxruntime` provides the runtime that executes edge models and `ffmpeg` the program
//! that decodes video uploads, both fetched from the package index by `wheel` when the
//! machine lacks them.

pub mod api;
pub mod app;
pub mod config;
pub mod ffmpeg;
pub mod ingest;
pub mod onnxruntime;
pub mod store;
pub mod wheel;

/// The current time as RFC 3339 UTC, as stored and served.
pub fn time_now() -> String {
    time::OffsetDateTime::now_utc()
        .format(&time::format_description::well_known::Rfc3339)
        .expect("the current time formats as RFC 3339")
}
pub mod cli;
pub mod job;
pub mod modal;
pub mod pipeline;
pub mod queue;
pub mod rng;
pub mod simd;
pub mod synth;
pub mod vision;
