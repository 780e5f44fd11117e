//! The one mapping from failures to HTTP: RFC 9457 problem+json with a stable `code`.
//! Database and I/O errors become an opaque 500 whose cause is logged, never sent.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

use crate::ingest::IngestError;
use crate::store::StoreError;

/// An RFC 9457 problem document.
#[derive(Debug, Serialize, ToSchema)]
pub struct Problem {
    /// A URI naming the problem type (`about:blank` plus `code` here).
    #[serde(rename = "type")]
    pub type_: String,
    pub title: String,
    pub status: u16,
    pub detail: String,
    /// Stable machine-readable code, e.g. `recording_not_found`.
    pub code: String,
    /// The request field the problem is about, as a path (`rois[0].x`), when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub detail: String,
    pub field: Option<String>,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, detail: impl Into<String>) -> Self {
        Self {
            status,
            code,
            detail: detail.into(),
            field: None,
        }
    }

    /// A 422 `invalid_job_spec` about `field`.
    pub fn invalid_job_spec(field: impl Into<String>, detail: impl Into<String>) -> Self {
        let field = field.into();
        Self {
            field: Some(field.clone()),
            ..Self::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid_job_spec",
                format!("{field}: {}", detail.into()),
            )
        }
    }

    pub fn internal(cause: impl std::fmt::Display) -> Self {
        let id = uuid::Uuid::now_v7();
        tracing::error!(error_id = %id, "internal error: {cause}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal_error",
            format!("the server failed; the log names this failure {id}"),
        )
    }

    pub fn payload_too_large(limit: u64) -> Self {
        Self::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload_too_large",
            format!("the request body is larger than the limit of {limit} bytes"),
        )
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let problem = Problem {
            type_: format!("https://hedpf.dev/problems/{}", self.code),
            title: self.status.canonical_reason().unwrap_or("Error").to_owned(),
            status: self.status.as_u16(),
            detail: self.detail,
            code: self.code.to_owned(),
            field: self.field,
        };
        let mut response = (self.status, axum::Json(problem)).into_response();
        response.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/problem+json"),
        );
        response
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        use StatusCode as S;
        let detail = e.to_string();
        match e {
            StoreError::RecordingNotFound(_) => {
                Self::new(S::NOT_FOUND, "recording_not_found", detail)
            }
            StoreError::FrameNotFound { .. } => Self::new(S::NOT_FOUND, "frame_not_found", detail),
            StoreError::Sealed(_) => Self::new(S::CONFLICT, "recording_sealed", detail),
            StoreError::FrameConflict { .. } => Self::new(S::CONFLICT, "frame_conflict", detail),
            StoreError::SizeMismatch { .. } => {
                Self::new(S::UNPROCESSABLE_ENTITY, "frame_size_mismatch", detail)
            }
            StoreError::TooManyFrames { .. } => {
                Self::new(S::PAYLOAD_TOO_LARGE, "too_many_frames", detail)
            }
            StoreError::Empty => Self::new(S::CONFLICT, "recording_empty", detail),
            StoreError::FramesMissing { .. } => Self::new(S::CONFLICT, "frames_missing", detail),
            StoreError::RecordingInUse { .. } => Self::new(S::CONFLICT, "recording_in_use", detail),
            StoreError::JobNotFound(_) => Self::new(S::NOT_FOUND, "job_not_found", detail),
            StoreError::JobNotFinished { .. } => Self::new(S::CONFLICT, "job_not_finished", detail),
            StoreError::JobFinished { .. } => Self::new(S::CONFLICT, "job_finished", detail),
            StoreError::IdempotencyKeyReused { .. } => {
                Self::new(S::UNPROCESSABLE_ENTITY, "idempotency_key_reused", detail)
            }
            StoreError::Db(e) => Self::internal(e),
            StoreError::Io(e) => Self::internal(e),
        }
    }
}

impl From<IngestError> for ApiError {
    fn from(e: IngestError) -> Self {
        use StatusCode as S;
        let detail = e.to_string();
        let (status, code) = match e {
            IngestError::PayloadTooLarge { .. } => (S::PAYLOAD_TOO_LARGE, "payload_too_large"),
            IngestError::FrameTooLarge { .. }
            | IngestError::DecoderLimit { .. }
            | IngestError::DecodeBudget { .. } => (S::PAYLOAD_TOO_LARGE, "frame_too_large"),
            IngestError::TooManyEntries { .. } => (S::PAYLOAD_TOO_LARGE, "too_many_entries"),
            IngestError::UnpackedTooLarge { .. } => (S::PAYLOAD_TOO_LARGE, "unpacked_too_large"),
            IngestError::TooManyFrames { .. } => (S::PAYLOAD_TOO_LARGE, "too_many_frames"),
            IngestError::Undecodable { .. } => (S::UNPROCESSABLE_ENTITY, "frame_undecodable"),
            IngestError::UnsupportedPixels { .. } => {
                (S::UNPROCESSABLE_ENTITY, "frame_pixel_type_unsupported")
            }
            IngestError::TarInvalid(_) => (S::UNPROCESSABLE_ENTITY, "tar_invalid"),
            IngestError::TarEntryRejected(..) => (S::UNPROCESSABLE_ENTITY, "tar_entry_rejected"),
            IngestError::Photron(_) => (S::UNPROCESSABLE_ENTITY, "photron_invalid"),
            IngestError::PhotronFpsMismatch { .. } => {
                (S::UNPROCESSABLE_ENTITY, "photron_fps_mismatch")
            }
            IngestError::Cine(_) => (S::UNPROCESSABLE_ENTITY, "cine_invalid"),
            IngestError::CineUnsupported(_) => (S::UNPROCESSABLE_ENTITY, "cine_unsupported"),
            IngestError::CineFpsMismatch { .. } => (S::UNPROCESSABLE_ENTITY, "cine_fps_mismatch"),
            IngestError::Video(_) => (S::UNPROCESSABLE_ENTITY, "video_invalid"),
            IngestError::VideoUnavailable(_) => {
                (S::SERVICE_UNAVAILABLE, "video_decoder_unavailable")
            }
            IngestError::VideoFpsMismatch { .. } => (S::UNPROCESSABLE_ENTITY, "video_fps_mismatch"),
            IngestError::NoFrames => (S::UNPROCESSABLE_ENTITY, "no_frames"),
            IngestError::Multipart(_) => (S::BAD_REQUEST, "multipart_invalid"),
            IngestError::Io(e) => return Self::internal(e),
        };
        Self::new(status, code, detail)
    }
}

pub type ApiResult<T> = Result<T, ApiError>;
