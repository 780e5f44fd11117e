//! What every target shares: a frame store in a temporary folder and small limits, so
//! that an input can ask for little and each run is quick.

use std::sync::OnceLock;

use hedpf::ingest::{FrameFiles, Limits};

pub fn files() -> &'static FrameFiles {
    static FILES: OnceLock<(tempfile::TempDir, FrameFiles)> = OnceLock::new();
    let (_, files) = FILES.get_or_init(|| {
        let dir = tempfile::tempdir().expect("a temp dir");
        let files = FrameFiles::open(dir.path()).expect("a frame store");
        (dir, files)
    });
    files
}

pub fn limits() -> Limits {
    Limits {
        max_body_bytes: 1 << 20,
        max_frame_pixels: 1 << 16,
        max_frames_per_recording: 64,
        max_tar_entries: 64,
        max_unpacked_bytes: 1 << 20,
        max_job_spec_bytes: 1 << 20,
        max_decode_bytes: 16 << 20,
    }
}
