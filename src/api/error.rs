//! The one mapping from failures to HTTP: RFC 9457 problem+json with a stable `code`.
//! Database and I/O errors become an opaque 500 whose cause is logged, never sent.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

use crate::error_code::ErrorCode;
use crate::ingest::IngestError;
use crate::objects::ObjectError;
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
    pub code: ErrorCode,
    /// The request field the problem is about, as a path (`rois[0].x`), when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: ErrorCode,
    pub detail: String,
    pub field: Option<String>,
    /// Seconds for a `Retry-After` header.
    pub retry_after: Option<u64>,
}

impl ApiError {
    pub fn new(status: StatusCode, code: ErrorCode, detail: impl Into<String>) -> Self {
        Self {
            status,
            code,
            detail: detail.into(),
            field: None,
            retry_after: None,
        }
    }

    /// A 422 `invalid_job_spec` about `field`.
    pub fn invalid_job_spec(field: impl Into<String>, detail: impl Into<String>) -> Self {
        let field = field.into();
        Self {
            field: Some(field.clone()),
            ..Self::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                ErrorCode::InvalidJobSpec,
                format!("{field}: {}", detail.into()),
            )
        }
    }

    pub fn internal(cause: impl std::fmt::Display) -> Self {
        let id = uuid::Uuid::now_v7();
        tracing::error!(error_id = %id, "internal error: {cause}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            ErrorCode::InternalError,
            format!("the server failed; the log names this failure {id}"),
        )
    }

    /// With a `Retry-After` of `secs` seconds.
    pub fn retry_after(mut self, secs: u64) -> Self {
        self.retry_after = Some(secs);
        self
    }

    pub fn payload_too_large(limit: u64) -> Self {
        Self::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            ErrorCode::PayloadTooLarge,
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
            code: self.code,
            field: self.field,
        };
        let mut response = (self.status, axum::Json(problem)).into_response();
        response.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/problem+json"),
        );
        if let Some(secs) = self.retry_after {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(secs));
        }
        response
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        use StatusCode as S;
        let detail = e.to_string();
        match e {
            StoreError::RecordingNotFound(_) => {
                Self::new(S::NOT_FOUND, ErrorCode::RecordingNotFound, detail)
            }
            StoreError::FrameNotFound { .. } => {
                Self::new(S::NOT_FOUND, ErrorCode::FrameNotFound, detail)
            }
            StoreError::Sealed(_) => Self::new(S::CONFLICT, ErrorCode::RecordingSealed, detail),
            StoreError::FrameConflict { .. } => {
                Self::new(S::CONFLICT, ErrorCode::FrameConflict, detail)
            }
            StoreError::SizeMismatch { .. } => Self::new(
                S::UNPROCESSABLE_ENTITY,
                ErrorCode::FrameSizeMismatch,
                detail,
            ),
            StoreError::TooManyFrames { .. } => {
                Self::new(S::PAYLOAD_TOO_LARGE, ErrorCode::TooManyFrames, detail)
            }
            StoreError::Empty => Self::new(S::CONFLICT, ErrorCode::RecordingEmpty, detail),
            StoreError::FramesMissing { .. } => {
                Self::new(S::CONFLICT, ErrorCode::FramesMissing, detail)
            }
            StoreError::RecordingInUse { .. } => {
                Self::new(S::CONFLICT, ErrorCode::RecordingInUse, detail)
            }
            StoreError::JobNotFound(_) => Self::new(S::NOT_FOUND, ErrorCode::JobNotFound, detail),
            StoreError::KeyNotFound(_) => Self::new(S::NOT_FOUND, ErrorCode::NotFound, detail),
            StoreError::JobNotFinished { .. } => {
                Self::new(S::CONFLICT, ErrorCode::JobNotFinished, detail)
            }
            StoreError::JobFinished { .. } => {
                Self::new(S::CONFLICT, ErrorCode::JobFinished, detail)
            }
            StoreError::IdempotencyKeyReused { .. } => Self::new(
                S::UNPROCESSABLE_ENTITY,
                ErrorCode::IdempotencyKeyReused,
                detail,
            ),
            StoreError::Db(e) => Self::internal(e),
            StoreError::Io(e) => Self::internal(e),
            StoreError::Objects(ObjectError::Unavailable(e)) => {
                tracing::error!("object store: {e}");
                Self::new(
                    S::SERVICE_UNAVAILABLE,
                    ErrorCode::StorageUnavailable,
                    "the object store holding the frames did not answer; try again",
                )
            }
            StoreError::Objects(e @ (ObjectError::Corrupt { .. } | ObjectError::Missing(_))) => {
                tracing::error!("stored frame: {e}");
                Self::new(
                    S::INTERNAL_SERVER_ERROR,
                    ErrorCode::FrameCorrupt,
                    e.to_string(),
                )
            }
            StoreError::Objects(ObjectError::Io(e)) => Self::internal(e),
        }
    }
}

impl From<IngestError> for ApiError {
    fn from(e: IngestError) -> Self {
        use StatusCode as S;
        let detail = e.to_string();
        let (status, code) = match e {
            IngestError::PayloadTooLarge { .. } => {
                (S::PAYLOAD_TOO_LARGE, ErrorCode::PayloadTooLarge)
            }
            IngestError::FrameTooLarge { .. }
            | IngestError::DecoderLimit { .. }
            | IngestError::DecodeBudget { .. } => (S::PAYLOAD_TOO_LARGE, ErrorCode::FrameTooLarge),
            IngestError::TooManyEntries { .. } => (S::PAYLOAD_TOO_LARGE, ErrorCode::TooManyEntries),
            IngestError::UnpackedTooLarge { .. } => {
                (S::PAYLOAD_TOO_LARGE, ErrorCode::UnpackedTooLarge)
            }
            IngestError::TooManyFrames { .. } => (S::PAYLOAD_TOO_LARGE, ErrorCode::TooManyFrames),
            IngestError::Undecodable { .. } => {
                (S::UNPROCESSABLE_ENTITY, ErrorCode::FrameUndecodable)
            }
            IngestError::UnsupportedPixels { .. } => (
                S::UNPROCESSABLE_ENTITY,
                ErrorCode::FramePixelTypeUnsupported,
            ),
            IngestError::TarInvalid(_) => (S::UNPROCESSABLE_ENTITY, ErrorCode::TarInvalid),
            IngestError::TarEntryRejected(..) => {
                (S::UNPROCESSABLE_ENTITY, ErrorCode::TarEntryRejected)
            }
            IngestError::Photron(_) => (S::UNPROCESSABLE_ENTITY, ErrorCode::PhotronInvalid),
            IngestError::PhotronFpsMismatch { .. } => {
                (S::UNPROCESSABLE_ENTITY, ErrorCode::PhotronFpsMismatch)
            }
            IngestError::Cine(_) => (S::UNPROCESSABLE_ENTITY, ErrorCode::CineInvalid),
            IngestError::CineUnsupported(_) => {
                (S::UNPROCESSABLE_ENTITY, ErrorCode::CineUnsupported)
            }
            IngestError::CineFpsMismatch { .. } => {
                (S::UNPROCESSABLE_ENTITY, ErrorCode::CineFpsMismatch)
            }
            IngestError::Video(_) => (S::UNPROCESSABLE_ENTITY, ErrorCode::VideoInvalid),
            IngestError::VideoUnavailable(_) => {
                (S::SERVICE_UNAVAILABLE, ErrorCode::VideoDecoderUnavailable)
            }
            IngestError::VideoFpsMismatch { .. } => {
                (S::UNPROCESSABLE_ENTITY, ErrorCode::VideoFpsMismatch)
            }
            IngestError::NoFrames => (S::UNPROCESSABLE_ENTITY, ErrorCode::NoFrames),
            IngestError::Multipart(_) => (S::BAD_REQUEST, ErrorCode::MultipartInvalid),
            IngestError::Io(e) => return Self::internal(e),
        };
        Self::new(status, code, detail)
    }
}

pub type ApiResult<T> = Result<T, ApiError>;
