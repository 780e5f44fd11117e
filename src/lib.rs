//! hedpf: vibration measurement from high-speed camera image sequences.
//!
//! The service shell (`api`, `store`, `ingest`, `app`) takes recordings in and keeps them;
//! `models` keeps the edge models on disk, `onnxruntime` provides the runtime that
//! executes them and `ffmpeg` the program that decodes video uploads, both fetched from
//! the package index by `wheel` when the machine lacks them. The numeric core (magnify,
//! edges, track, modal) takes values and never reads the disk or the environment.

// The flow of a job: ingest → magnify → edges → track → modal → report, run by
// `pipeline` as `job` (the validated spec) says; `synth` makes videos with known motion.
pub mod edges;
pub mod ingest;
pub mod job;
pub mod magnify;
pub mod modal;
pub mod pipeline;
pub mod report;
pub mod synth;
pub mod track;

// Shared: the stable error codes, and maths.
pub mod error_code;
pub mod raster;
pub mod rng;
pub mod simd;

// The shell: configuration, persistence, the job queue, the HTTP API, the service and
// the no-server commands; the native parts fetched when missing.
pub mod api;
pub mod app;
pub mod cli;
pub mod config;
pub mod ffmpeg;
pub mod models;
pub mod objects;
pub mod onnxruntime;
pub mod queue;
pub mod store;
pub mod submit;
pub mod tools;
pub mod wheel;

/// The current time as RFC 3339 UTC, as stored and served.
pub fn time_now() -> String {
    time::OffsetDateTime::now_utc()
        .format(&time::format_description::well_known::Rfc3339)
        .expect("the current time formats as RFC 3339")
}
