//! The stable machine-readable codes of every failure the service reports: in problem
//! documents (`code`) and on failed jobs (`error.code`). One enum, so that a code is
//! spelled once; each serialises to the string the API has always sent (its variant in
//! snake_case, the string listed beside it: a test holds the two equal).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

macro_rules! error_codes {
    ($($variant:ident = $text:literal,)*) => {
        /// A stable error code.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
        #[serde(rename_all = "snake_case")]
        pub enum ErrorCode {
            $($variant,)*
        }

        impl ErrorCode {
            /// Every code, in the order listed.
            pub const ALL: &[ErrorCode] = &[$(ErrorCode::$variant,)*];

            /// The code as sent and stored.
            pub const fn as_str(self) -> &'static str {
                match self {
                    $(ErrorCode::$variant => $text,)*
                }
            }

            /// The code spelled `text`, if it is one.
            pub fn parse(text: &str) -> Option<Self> {
                match text {
                    $($text => Some(ErrorCode::$variant),)*
                    _ => None,
                }
            }
        }
    };
}

error_codes! {
    // Requests.
    MalformedJson = "malformed_json",
    InvalidBody = "invalid_body",
    InvalidPath = "invalid_path",
    InvalidQuery = "invalid_query",
    InvalidHeader = "invalid_header",
    UnreadableBody = "unreadable_body",
    UnsupportedMediaType = "unsupported_media_type",
    PayloadTooLarge = "payload_too_large",
    StorageQuotaExceeded = "storage_quota_exceeded",
    JobQuotaExceeded = "job_quota_exceeded",
    RequestTimeout = "request_timeout",
    Unauthorized = "unauthorized",
    NotFound = "not_found",
    MethodNotAllowed = "method_not_allowed",
    NotReady = "not_ready",
    StorageUnavailable = "storage_unavailable",
    InternalError = "internal_error",
    // Recordings and their frames.
    InvalidRecording = "invalid_recording",
    RecordingNotFound = "recording_not_found",
    RecordingSealed = "recording_sealed",
    RecordingEmpty = "recording_empty",
    RecordingInUse = "recording_in_use",
    RecordingsDiffer = "recordings_differ",
    NothingInCommon = "nothing_in_common",
    FrameNotFound = "frame_not_found",
    FrameConflict = "frame_conflict",
    FrameCorrupt = "frame_corrupt",
    FrameSizeMismatch = "frame_size_mismatch",
    FramesMissing = "frames_missing",
    TooManyFrames = "too_many_frames",
    FrameTooLarge = "frame_too_large",
    FrameUndecodable = "frame_undecodable",
    FramePixelTypeUnsupported = "frame_pixel_type_unsupported",
    NoFrames = "no_frames",
    MultipartInvalid = "multipart_invalid",
    TarInvalid = "tar_invalid",
    TarEntryRejected = "tar_entry_rejected",
    TooManyEntries = "too_many_entries",
    UnpackedTooLarge = "unpacked_too_large",
    PhotronInvalid = "photron_invalid",
    PhotronFpsMismatch = "photron_fps_mismatch",
    CineInvalid = "cine_invalid",
    CineUnsupported = "cine_unsupported",
    CineFpsMismatch = "cine_fps_mismatch",
    VideoInvalid = "video_invalid",
    VideoFpsMismatch = "video_fps_mismatch",
    VideoDecoderUnavailable = "video_decoder_unavailable",
    // Jobs.
    InvalidJobSpec = "invalid_job_spec",
    IdempotencyKeyReused = "idempotency_key_reused",
    JobNotFound = "job_not_found",
    JobNotFinished = "job_not_finished",
    JobFinished = "job_finished",
    PreviewNotFound = "preview_not_found",
    ExportNotFound = "export_not_found",
    EdgeModelUnavailable = "edge_model_unavailable",
    // A job's run.
    RoiRejected = "roi_rejected",
    FrameUnreadable = "frame_unreadable",
    EdgeModelFailed = "edge_model_failed",
    WorkerLost = "worker_lost",
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_code_serialises_to_its_string_and_parses_back() {
        let mut seen = std::collections::HashSet::new();
        for &code in ErrorCode::ALL {
            let json = serde_json::to_string(&code).unwrap();
            assert_eq!(json, format!("\"{}\"", code.as_str()));
            assert_eq!(ErrorCode::parse(code.as_str()), Some(code));
            assert_eq!(serde_json::from_str::<ErrorCode>(&json).unwrap(), code);
            assert!(seen.insert(code.as_str()), "{code} listed twice");
            assert!(
                code.as_str()
                    .bytes()
                    .all(|b| b.is_ascii_lowercase() || b == b'_'),
                "{code} is snake_case"
            );
        }
        assert_eq!(ErrorCode::parse("no_such_code"), None);
    }
}
