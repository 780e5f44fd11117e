//! Turning uploaded bytes into stored frames: format sniffing and decoding under limits
//! (`decode`), request bodies streamed to disk (`spool`), tar archives (`tar_archive`),
//! Photron and Phantom camera files (`photron`, `cine`) and video files (`video`).
//! Everything here checks sizes from headers before it allocates, and leaves nothing
//! behind when it fails.

pub mod cine;
mod cine_lut;
pub mod decode;
pub mod files;
mod frames;
mod limits;
pub mod natural_order;
pub mod photron;
pub mod spool;
pub mod tar_archive;
pub mod video;

pub use decode::{FrameFormat, FrameInfo};
pub use files::{FrameFiles, NewFrame, Pin, TempFile};
pub use frames::{FolderSource, FrameError, FrameSource, GrayImage, RecordingInfo, frame_files};
pub use limits::{DEFAULT_MAX_DECODE_BYTES, Limits};

#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error("the request body is larger than the limit of {limit} bytes")]
    PayloadTooLarge { limit: u64 },
    #[error("{name}is {width}×{height} = {pixels} pixels, more than the limit of {limit}")]
    FrameTooLarge {
        name: Label,
        width: u32,
        height: u32,
        pixels: u64,
        limit: u64,
    },
    #[error("{name}needs more memory to decode than the pixel limit of {limit} allows ({reason})")]
    DecoderLimit {
        name: Label,
        limit: u64,
        reason: String,
    },
    #[error(
        "{name}needs {need} bytes to decode, more than the whole decode memory budget of {capacity} bytes (limits.max_decode_bytes)"
    )]
    DecodeBudget {
        name: Label,
        need: u64,
        capacity: u64,
    },
    #[error("{name}cannot be decoded: {reason}")]
    Undecodable { name: Label, reason: String },
    #[error("{name}has pixel type {color}; frames must be gray or RGB, 8 or 16 bit")]
    UnsupportedPixels { name: Label, color: String },
    #[error("the tar archive is invalid: {0}")]
    TarInvalid(String),
    #[error("tar entry {0:?} is not allowed: {1}")]
    TarEntryRejected(String, &'static str),
    #[error("the tar archive has more than {limit} entries")]
    TooManyEntries { limit: u64 },
    #[error("the tar archive unpacks to more than the limit of {limit} bytes")]
    UnpackedTooLarge { limit: u64 },
    #[error("a recording holds at most {limit} frames; this upload has {count}")]
    TooManyFrames { limit: u64, count: u64 },
    #[error("the Photron upload is invalid: {0}")]
    Photron(String),
    #[error(
        "the Photron header gives {header_fps} fps (record rate {record_rate} / save step {save_step}), but the recording was created with {recording_fps} fps"
    )]
    PhotronFpsMismatch {
        header_fps: f64,
        record_rate: f64,
        save_step: u64,
        recording_fps: f64,
    },
    #[error("the .cine file is invalid: {0}")]
    Cine(String),
    #[error("the .cine file cannot be read: {0}")]
    CineUnsupported(String),
    #[error(
        "the .cine setup gives {header_fps} fps (field {field}), but the recording was created with {recording_fps} fps"
    )]
    CineFpsMismatch {
        header_fps: f64,
        field: &'static str,
        recording_fps: f64,
    },
    #[error("the video cannot be read: {0}")]
    Video(String),
    #[error("the video decoder is not available: {0}")]
    VideoUnavailable(String),
    #[error(
        "the video stream runs at {video_fps} fps, but the recording was created with {recording_fps} fps"
    )]
    VideoFpsMismatch { video_fps: f64, recording_fps: f64 },
    #[error("the upload holds no frames")]
    NoFrames,
    #[error("the multipart body is invalid: {0}")]
    Multipart(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// An optional name ("frame_003.png ") that prefixes error messages.
#[derive(Debug, Clone, Default)]
pub struct Label(pub Option<String>);

impl std::fmt::Display for Label {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.0 {
            Some(name) => write!(f, "{name:?} "),
            None => f.write_str("the frame "),
        }
    }
}

/// Decodes a spooled frame file under `limits` and describes it for the store.
pub fn frame_from_temp(
    mut temp: TempFile,
    name: Label,
    limits: &Limits,
) -> Result<NewFrame, IngestError> {
    let sha256 = temp.finish()?;
    let info = decode::inspect_file(temp.path(), name, limits)?;
    Ok(NewFrame {
        size: temp.size(),
        temp,
        sha256,
        width: info.width,
        height: info.height,
        bit_depth: info.bit_depth,
        channels: info.channels,
        format: info.format.extension(),
    })
}

/// Writes already-checked frame bytes to a temporary file and describes them.
pub fn frame_from_bytes(
    files: &crate::ingest::FrameFiles,
    bytes: &[u8],
    info: FrameInfo,
) -> Result<NewFrame, IngestError> {
    let mut temp = files.temp_file()?;
    temp.write_all(bytes)?;
    let sha256 = temp.finish()?;
    Ok(NewFrame {
        size: temp.size(),
        temp,
        sha256,
        width: info.width,
        height: info.height,
        bit_depth: info.bit_depth,
        channels: info.channels,
        format: info.format.extension(),
    })
}

/// One camera or video frame's gray samples, stored as a PNG (8- or 16-bit samples) whose
/// index entry records `significant_bits` (8, 10, 12 or 16).
pub fn gray_frame(
    files: &crate::ingest::FrameFiles,
    width: u32,
    height: u32,
    samples: &decode::Pixels,
    significant_bits: u8,
) -> Result<NewFrame, IngestError> {
    let png = decode::encode_png(width, height, 1, samples);
    let info = FrameInfo {
        width,
        height,
        channels: 1,
        bit_depth: match samples {
            decode::Pixels::U8(_) => 8,
            decode::Pixels::U16(_) => 16,
        },
        format: FrameFormat::Png,
    };
    let mut frame = frame_from_bytes(files, &png, info)?;
    frame.bit_depth = significant_bits;
    Ok(frame)
}
