//! The upper bounds on what a request may bring in, checked before the work is done.

use serde::Deserialize;

/// Upper bounds enforced before any work is done on a request.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Bytes in one request body.
    pub max_body_bytes: u64,
    /// Pixels (width × height) in one frame, read from the header before decoding.
    pub max_frame_pixels: u64,
    /// Frames in one recording.
    pub max_frames_per_recording: u64,
    /// Entries in one tar upload.
    pub max_tar_entries: u64,
    /// Total bytes of the entries of one tar upload.
    pub max_unpacked_bytes: u64,
    /// Bytes of one job spec (it is read whole; reference series make it large).
    pub max_job_spec_bytes: u64,
    /// Bytes of decoded samples held by all frame decodes at once (uploads checking their
    /// frames, frames served as PNG); a decode waits for room, and a frame that needs
    /// more than all of it is refused (413 `frame_too_large`).
    pub max_decode_bytes: u64,
}

/// The default decode memory budget: two of the largest frames the default pixel limit
/// admits (64 Mi pixels of 16-bit RGB, 384 MiB each) with their decoders' buffers.
pub const DEFAULT_MAX_DECODE_BYTES: u64 = 800 << 20;

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_body_bytes: 4 << 30,
            max_frame_pixels: 64 << 20,
            max_frames_per_recording: 200_000,
            max_tar_entries: 200_000,
            max_unpacked_bytes: 8 << 30,
            max_job_spec_bytes: 64 << 20,
            max_decode_bytes: DEFAULT_MAX_DECODE_BYTES,
        }
    }
}
