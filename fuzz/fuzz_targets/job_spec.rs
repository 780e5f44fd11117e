//! A job spec as `POST /v1/jobs` reads it: JSON into the spec type, then every check
//! against a 400 × 300 recording of 500 frames.
#![no_main]

use hedpf::ingest::RecordingInfo;
use hedpf::job::{Job, JobLimits, JobSpec};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(spec) = serde_json::from_slice::<JobSpec>(data) else {
        return;
    };
    let recording = RecordingInfo {
        width: 400,
        height: 300,
        fps: 1500.0,
        frame_count: 500,
    };
    let _ = Job::parse(&spec, recording, |m| m == "builtin", &JobLimits::default());
});
