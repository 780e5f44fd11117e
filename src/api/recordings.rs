//! `/v1/recordings`: create, upload frames (one, many as multipart or tar, Photron, Phantom
//! `.cine`, video), seal, read, list, delete.

use axum::Json;
use axum::body::Body;
use axum::extract::{FromRequest, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures_util::StreamExt;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::AppState;
use super::auth::Caller;
use super::error::{ApiError, ApiResult, Problem};
use super::extract::{ApiJson, ApiPath, ApiQuery};
use crate::error_code::ErrorCode;
use crate::ingest::spool::{broken_body, limited_reader, spool};
use crate::ingest::{self, IngestError, Label, cine, decode, photron, tar_archive, video};
use crate::ingest::{NewFrame, TempFile};
use crate::store::{FrameRow, NewRecording, PutOutcome, RecordingRow, SourceWarning};

/// What a lab station says about a new recording.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateRecording {
    /// A person's name for the recording (1 to 200 characters, trimmed).
    #[schema(min_length = 1, max_length = 200)]
    pub name: String,
    /// Frames per second of the stored frames (> 0).
    #[schema(exclusive_minimum = 0.0)]
    pub fps: f64,
    /// Size of one pixel on the structure, for reports in millimetres.
    #[serde(default)]
    #[schema(exclusive_minimum = 0.0)]
    pub pixel_size_mm: Option<f64>,
    /// Free text, at most 10 000 characters.
    #[serde(default)]
    #[schema(max_length = 10000)]
    pub notes: Option<String>,
}

#[derive(Debug, Clone, Copy, Serialize, ToSchema, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum RecordingState {
    Open,
    Sealed,
}

/// An uploaded image sequence.
#[derive(Debug, Serialize, ToSchema)]
pub struct Recording {
    pub id: String,
    pub name: String,
    pub fps: f64,
    pub pixel_size_mm: Option<f64>,
    pub notes: Option<String>,
    /// Set by the first frame; every frame shares it.
    pub width: Option<u32>,
    pub height: Option<u32>,
    /// 1 (gray) or 3 (RGB); set by the first frame.
    pub channels: Option<u8>,
    pub frame_count: u64,
    pub state: RecordingState,
    /// Total bytes of the stored frame files.
    pub bytes: u64,
    pub created_at: String,
    pub sealed_at: Option<String>,
    /// What the ingest noticed about the source that bears on the measurement, such as
    /// `lossy_codec` for frames decoded from a lossy video codec. Empty for most.
    pub warnings: Vec<RecordingWarning>,
}

/// A warning about a recording's source.
#[derive(Debug, Serialize, ToSchema)]
pub struct RecordingWarning {
    /// Stable code: `lossy_codec`.
    pub code: String,
    pub message: String,
}

impl From<RecordingRow> for Recording {
    fn from(r: RecordingRow) -> Self {
        let warnings = r
            .warnings()
            .into_iter()
            .map(|w| RecordingWarning {
                code: w.code,
                message: w.message,
            })
            .collect();
        Self {
            state: match r.state() {
                crate::store::RecordingState::Open => RecordingState::Open,
                crate::store::RecordingState::Sealed => RecordingState::Sealed,
            },
            id: r.id,
            name: r.name,
            fps: r.fps,
            pixel_size_mm: r.pixel_size_mm,
            notes: r.notes,
            width: r.width.map(|v| v as u32),
            height: r.height.map(|v| v as u32),
            channels: r.channels.map(|v| v as u8),
            frame_count: r.frame_count as u64,
            bytes: r.bytes as u64,
            warnings,
            created_at: r.created_at,
            sealed_at: r.sealed_at,
        }
    }
}

/// One page of recordings, newest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct RecordingPage {
    pub items: Vec<Recording>,
    pub total: u64,
    pub limit: u32,
    pub offset: u64,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PageQuery {
    /// Items per page, 1 to 500 (default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<u32>,
    /// Items to skip (default 0).
    #[param(maximum = 9223372036854775807_u64)]
    pub offset: Option<u64>,
}

/// A stored frame's index entry.
#[derive(Debug, Serialize, ToSchema)]
pub struct Frame {
    pub index: u64,
    pub sha256: String,
    pub size: u64,
    pub width: u32,
    pub height: u32,
    pub bit_depth: u8,
    pub channels: u8,
    /// `png`, `tiff`, `bmp` or `jpeg`, as sniffed from the bytes.
    pub format: String,
}

impl From<FrameRow> for Frame {
    fn from(f: FrameRow) -> Self {
        Self {
            index: f.idx as u64,
            sha256: f.sha256,
            size: f.size as u64,
            width: f.width as u32,
            height: f.height as u32,
            bit_depth: f.bit_depth as u8,
            channels: f.channels as u8,
            format: f.format,
        }
    }
}

/// The result of a many-frames upload.
#[derive(Debug, Serialize, ToSchema)]
pub struct FramesAdded {
    pub added: u64,
    pub frame_count: u64,
    /// What a camera file or video said about itself; absent for image files.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<SourceInfo>,
}

/// What a `.cine` file's headers or a video container said about the frames.
#[derive(Debug, Serialize, ToSchema)]
pub struct SourceInfo {
    /// `cine` or `video`.
    pub kind: String,
    /// The frame rate the file gives (checked against the recording's).
    pub fps: f64,
    /// Significant bits of the stored samples.
    pub bit_depth: u8,
    /// `.cine`: the camera's number of the first saved image (negative before the trigger).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_image_number: Option<i32>,
    /// `.cine`: which setup field gave the rate (`dFrameRate`, `FrameRate`, `FrameRate16`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fps_field: Option<String>,
    /// `.cine`: the pixel layout (`raw8`, `raw16`, `packed10`, `packed12`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub packing: Option<String>,
    /// Video: FFmpeg's codec and pixel format names.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub codec: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pixel_format: Option<String>,
    /// Video: whether the codec loses detail (then the recording carries `lossy_codec`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lossy: Option<bool>,
}

/// Raw image bytes.
#[derive(ToSchema)]
#[schema(value_type = String, format = Binary)]
pub struct ImageBytes(#[allow(dead_code)] Vec<u8>);

/// A multipart upload: one file per part, taken in part order (part names are free); or
/// exactly two parts, a Photron `.cih`/`.cihx` header and its `.mraw`, told apart by the
/// parts' file names; or one part named `cine` (a Phantom `.cine` file) or `video` (a
/// video file).
#[derive(ToSchema)]
#[allow(dead_code)]
pub struct MultipartFrames {
    files: Vec<ImageBytes>,
}

fn validate_new(body: CreateRecording) -> ApiResult<NewRecording> {
    let invalid = |detail: &str| {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            ErrorCode::InvalidRecording,
            detail,
        )
    };
    let name = body.name.trim().to_owned();
    if name.is_empty() || name.chars().count() > 200 {
        return Err(invalid("name: must be 1 to 200 characters"));
    }
    if !(body.fps.is_finite() && body.fps > 0.0) {
        return Err(invalid("fps: must be a number greater than 0"));
    }
    if let Some(p) = body.pixel_size_mm
        && !(p.is_finite() && p > 0.0)
    {
        return Err(invalid("pixel_size_mm: must be a number greater than 0"));
    }
    if body
        .notes
        .as_ref()
        .is_some_and(|n| n.chars().count() > 10_000)
    {
        return Err(invalid("notes: must be at most 10000 characters"));
    }
    Ok(NewRecording {
        name,
        fps: body.fps,
        pixel_size_mm: body.pixel_size_mm,
        notes: body.notes,
        idempotency_key: None,
        lab: crate::store::DEFAULT_LAB.into(),
    })
}

#[utoipa::path(
    post, path = "/v1/recordings", tag = "recordings",
    request_body = CreateRecording,
    params(("Idempotency-Key" = Option<String>, Header,
        description = "Makes a retried POST return the first recording instead of a second one (a client resuming an upload finds the recording it made)")),
    responses(
        (status = 201, description = "Created", body = Recording),
        (status = 200, description = "The recording this Idempotency-Key made before (header `Idempotent-Replayed: true`)", body = Recording),
        (status = 422, description = "Invalid field, or `idempotency_key_reused`: the key made a recording with other fields", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    headers: HeaderMap,
    ApiJson(body): ApiJson<CreateRecording>,
) -> ApiResult<Response> {
    let new = NewRecording {
        idempotency_key: caller.scoped_key(super::idempotency_key(&headers)?),
        lab: caller.lab.clone(),
        ..validate_new(body)?
    };
    let (row, created) = state.store.create_recording(new).await?;
    if created {
        super::audit(&state, caller.did("recording.created", &row.lab, &row.id)).await;
    }
    let location = format!("/v1/recordings/{}", row.id);
    let mut response = (
        if created {
            StatusCode::CREATED
        } else {
            StatusCode::OK
        },
        [(header::LOCATION, location)],
        Json(Recording::from(row)),
    )
        .into_response();
    if !created {
        response.headers_mut().insert(
            "idempotent-replayed",
            header::HeaderValue::from_static("true"),
        );
    }
    Ok(response)
}

#[utoipa::path(
    get, path = "/v1/recordings/{id}", tag = "recordings",
    params(("id" = String, Path, description = "Recording id")),
    responses(
        (status = 200, description = "OK", body = Recording),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Json<Recording>> {
    Ok(Json(state.store.recording(&id).await?.into()))
}

#[utoipa::path(
    get, path = "/v1/recordings", tag = "recordings",
    params(PageQuery),
    responses((status = 200, description = "OK", body = RecordingPage)),
    security(("api_key" = []))
)]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(q): ApiQuery<PageQuery>,
) -> ApiResult<Json<RecordingPage>> {
    let (limit, offset) = super::page_bounds(q.limit, q.offset)?;
    let (rows, total) = state
        .store
        .list_recordings(caller.lab_filter(), limit, offset)
        .await?;
    Ok(Json(RecordingPage {
        items: rows.into_iter().map(Into::into).collect(),
        total,
        limit,
        offset,
    }))
}

#[utoipa::path(
    delete, path = "/v1/recordings/{id}", tag = "recordings",
    params(("id" = String, Path, description = "Recording id")),
    responses(
        (status = 204, description = "Deleted with its frames and its finished jobs"),
        (status = 409, description = "`recording_in_use`: it has queued or running jobs", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn delete(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<StatusCode> {
    let lab = state.store.recording(&id).await?.lab;
    state.store.delete_recording(&id).await?;
    super::audit(&state, caller.did("recording.deleted", &lab, &id)).await;
    Ok(StatusCode::NO_CONTENT)
}

#[utoipa::path(
    post, path = "/v1/recordings/{id}/seal", tag = "recordings",
    params(("id" = String, Path, description = "Recording id")),
    responses(
        (status = 200, description = "OK", body = Recording),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Frames missing or none", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn seal(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Json<Recording>> {
    let before = state.store.recording(&id).await?;
    let row = state.store.seal(&id).await?;
    if before.sealed_at.is_none() {
        super::audit(&state, caller.did("recording.sealed", &row.lab, &id)).await;
    }
    Ok(Json(row.into()))
}

/// Rejects a declared body over the limit before a byte of it is read.
fn check_declared_length(headers: &HeaderMap, limit: u64) -> ApiResult<()> {
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    match declared {
        Some(len) if len > limit => Err(ApiError::payload_too_large(limit)),
        _ => Ok(()),
    }
}

/// Recording `id`, open for frames, and room for `headers`' declared body in its lab's
/// storage quota (checked before a byte of the body is read).
async fn open_recording(
    state: &AppState,
    id: &str,
    headers: &HeaderMap,
) -> ApiResult<RecordingRow> {
    let rec = state.store.recording(id).await?;
    if rec.state() == crate::store::RecordingState::Sealed {
        return Err(crate::store::StoreError::Sealed(id.to_owned()).into());
    }
    let quota = state.config.quotas.max_bytes_per_lab;
    if quota > 0 {
        let used = state.store.lab_usage(&rec.lab).await?.bytes;
        let declared = headers
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(0);
        if used.saturating_add(declared) > quota || used >= quota {
            return Err(ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                ErrorCode::StorageQuotaExceeded,
                format!(
                    "lab {:?} stores {used} bytes of its quota of {quota}; this upload ({declared} bytes) does not fit (delete recordings to make room)",
                    rec.lab
                ),
            ));
        }
    }
    Ok(rec)
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, IngestError> + Send + 'static,
) -> ApiResult<T> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
        .map_err(Into::into)
}

#[utoipa::path(
    put, path = "/v1/recordings/{id}/frames/{index}", tag = "recordings",
    params(
        ("id" = String, Path, description = "Recording id"),
        ("index" = u64, Path, description = "Frame index, from 0"),
    ),
    request_body(description = "One image: PNG, TIFF, BMP or JPEG, 8- or 16-bit, gray or RGB; the format is sniffed from the bytes, whatever the Content-Type says",
        content((ImageBytes = "image/*"))),
    responses(
        (status = 201, description = "Stored", body = Frame),
        (status = 200, description = "The same bytes were already stored here", body = Frame),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`frame_conflict` or `recording_sealed`", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body or pixel count over the limit", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "`frame_undecodable` or `frame_size_mismatch`", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn put_frame(
    State(state): State<AppState>,
    ApiPath((id, index)): ApiPath<(String, u64)>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<Response> {
    let limits = state.config.limits;
    check_declared_length(&headers, limits.max_body_bytes)?;
    open_recording(&state, &id, &headers).await?;
    let body = body
        .into_data_stream()
        .map(|chunk| chunk.map_err(broken_body));
    let temp = spool(body, state.store.files(), limits.max_body_bytes).await?;
    let (temp, sha) = blocking(move || {
        let mut temp = temp;
        let sha = temp.finish()?;
        Ok((temp, sha))
    })
    .await?;
    // A retry of a stored frame needs no decoding.
    if let Some(existing) = state.store.existing_sha(&id, index).await? {
        if existing == sha {
            let frame = state.store.frame(&id, index).await?;
            return Ok((StatusCode::OK, Json(Frame::from(frame))).into_response());
        }
        return Err(crate::store::StoreError::FrameConflict { index, existing }.into());
    }
    let frame = blocking(move || ingest::frame_from_temp(temp, Label::default(), &limits)).await?;
    let status = match state
        .store
        .put_frame(&id, index, frame, limits.max_frames_per_recording)
        .await?
    {
        PutOutcome::Created => StatusCode::CREATED,
        PutOutcome::Unchanged => StatusCode::OK,
    };
    let frame = state.store.frame(&id, index).await?;
    Ok((status, Json(Frame::from(frame))).into_response())
}

#[utoipa::path(
    post, path = "/v1/recordings/{id}/frames", tag = "recordings",
    params(("id" = String, Path, description = "Recording id")),
    request_body(description = "Many frames, appended after the last one, all or nothing. Multipart: one part per image file, in part order; or a Photron `.cih`/`.cihx` header plus its `.mraw`; or one part named `cine` holding a Phantom `.cine` file (gray; 8- or 16-bit, packed 10- or 12-bit; its setup's frame rate must equal the recording's fps, else 422 `cine_fps_mismatch`; a malformed file is 422 `cine_invalid`, a colour or compressed one 422 `cine_unsupported`); or one part named `video` holding a video file (MP4, AVI, MOV, MKV …; decoded by FFmpeg to gray, the luma of colour video; the stream's rate must equal the recording's fps, else 422 `video_fps_mismatch`; unreadable or damaged: 422 `video_invalid`; frames from a lossy codec are stored and the recording gets a `lossy_codec` warning). A tar archive (`application/x-tar`, entries in natural file-name order) is taken here too; `POST /v1/recordings/{id}/archive` is its own operation.",
        content((MultipartFrames = "multipart/form-data"))),
    responses(
        (status = 201, description = "Created", body = FramesAdded),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Conflict with the recording's state", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Over a configured limit", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Neither multipart nor tar", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unprocessable content", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "A video upload while the FFmpeg program can be neither found nor fetched (`video_decoder_unavailable`)", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn post_frames(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    request: Request,
) -> ApiResult<(StatusCode, Json<FramesAdded>)> {
    let limits = state.config.limits;
    check_declared_length(request.headers(), limits.max_body_bytes)?;
    let rec = open_recording(&state, &id, request.headers()).await?;
    let content_type = content_type(request.headers());
    let files = state.store.files().clone();
    let Ingested {
        frames,
        source,
        warnings,
    } = if content_type.starts_with("multipart/form-data") {
        read_multipart(request, rec.fps, files, limits).await?
    } else if is_tar(&content_type) {
        let (reader, exceeded) = limited_reader(
            request.into_body().into_data_stream(),
            limits.max_body_bytes,
        );
        let frames = blocking(move || tar_archive::read_frames(reader, &files, &limits)).await;
        if exceeded.load(std::sync::atomic::Ordering::SeqCst) {
            return Err(ApiError::payload_too_large(limits.max_body_bytes));
        }
        Ingested::frames(frames?)
    } else {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ErrorCode::UnsupportedMediaType,
            "send multipart/form-data (one part per frame; a Photron .cih/.cihx with its .mraw; one part named cine or video) or application/x-tar",
        ));
    };
    let (added, frame_count) = state
        .store
        .append_frames(&id, frames, limits.max_frames_per_recording, &warnings)
        .await?;
    Ok((
        StatusCode::CREATED,
        Json(FramesAdded {
            added,
            frame_count,
            source,
        }),
    ))
}

/// A request's Content-Type, lower-cased (empty when missing).
fn content_type(headers: &HeaderMap) -> String {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_ascii_lowercase()
}

fn is_tar(content_type: &str) -> bool {
    content_type.starts_with("application/x-tar") || content_type.starts_with("application/tar")
}

#[utoipa::path(
    post, path = "/v1/recordings/{id}/archive", tag = "recordings",
    params(("id" = String, Path, description = "Recording id")),
    request_body(description = "A tar archive of image files (PNG, TIFF, BMP, JPEG), appended after the last frame in natural file-name order, all or nothing: the first bad entry fails it (422 naming it) and nothing is stored",
        content((ImageBytes = "application/x-tar"))),
    responses(
        (status = 201, description = "Created", body = FramesAdded),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Conflict with the recording's state", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Over a configured limit", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not `application/x-tar`", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unprocessable content", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
/// `POST …/frames` for a tar archive alone: one content type per operation, so that a
/// generated client has a plain function for each kind of upload.
pub async fn post_archive(
    state: State<AppState>,
    id: ApiPath<String>,
    request: Request,
) -> ApiResult<(StatusCode, Json<FramesAdded>)> {
    if !is_tar(&content_type(request.headers())) {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ErrorCode::UnsupportedMediaType,
            "send application/x-tar (a tar archive of frames); multipart uploads go to POST …/frames",
        ));
    }
    post_frames(state, id, request).await
}

/// Reads a multipart frame upload, as `POST …/frames` does: every part spooled to disk,
/// then read as frames, a Photron pair, a `.cine` or a video (for a recording of `fps`).
/// The frames are not yet stored. (Also the multipart fuzz target's entry point.)
pub async fn read_multipart(
    request: Request,
    fps: f64,
    files: crate::ingest::FrameFiles,
    limits: crate::ingest::Limits,
) -> ApiResult<Ingested> {
    let multipart = axum::extract::Multipart::from_request(request, &())
        .await
        .map_err(|e| ApiError::from(IngestError::Multipart(e.body_text())))?;
    let parts = spool_parts(multipart, &files, &limits).await?;
    frames_from_parts(parts, fps, files, limits).await
}

/// Frames read from an upload, with what the source said about itself.
pub struct Ingested {
    pub frames: Vec<NewFrame>,
    pub source: Option<SourceInfo>,
    pub warnings: Vec<SourceWarning>,
}

impl Ingested {
    fn frames(frames: Vec<NewFrame>) -> Self {
        Self {
            frames,
            source: None,
            warnings: Vec::new(),
        }
    }

    fn cine((frames, header): (Vec<NewFrame>, cine::CineHeader)) -> Self {
        Self {
            frames,
            source: Some(SourceInfo {
                kind: "cine".into(),
                fps: header.fps,
                bit_depth: header.bit_depth,
                first_image_number: Some(header.first_image_number),
                fps_field: Some(header.fps_field.into()),
                packing: Some(header.packing.as_str().into()),
                codec: None,
                pixel_format: None,
                lossy: None,
            }),
            warnings: Vec::new(),
        }
    }

    fn video((frames, info): (Vec<NewFrame>, video::VideoInfo)) -> Self {
        let warnings = if info.lossy {
            vec![SourceWarning {
                code: "lossy_codec".into(),
                message: format!(
                    "frames were decoded from {}, a lossy codec: compression moves edges by fractions of a pixel, so sub-pixel displacements carry its error (see the README's table of codecs); record with a lossless codec (FFV1) or as image files where you can",
                    info.codec
                ),
            }]
        } else {
            Vec::new()
        };
        Self {
            frames,
            source: Some(SourceInfo {
                kind: "video".into(),
                fps: info.fps,
                bit_depth: info.bit_depth,
                first_image_number: None,
                fps_field: None,
                packing: None,
                lossy: Some(info.lossy),
                codec: Some(info.codec),
                pixel_format: Some(info.pixel_format),
            }),
            warnings,
        }
    }
}

/// One multipart part on disk, with the file name (or field name) it came with.
struct Part {
    name: String,
    /// The form field's name, which marks a `cine` or `video` part.
    field: Option<String>,
    temp: TempFile,
}

async fn spool_parts(
    mut multipart: axum::extract::Multipart,
    files: &crate::ingest::FrameFiles,
    limits: &crate::ingest::Limits,
) -> ApiResult<Vec<Part>> {
    let mut parts = Vec::new();
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(field)) => field,
            Ok(None) => break,
            Err(e) => return Err(multipart_error(e, limits.max_body_bytes).into()),
        };
        if parts.len() as u64 >= limits.max_tar_entries {
            return Err(IngestError::TooManyEntries {
                limit: limits.max_tar_entries,
            }
            .into());
        }
        let name = field
            .file_name()
            .or(field.name())
            .map(str::to_owned)
            .unwrap_or_else(|| format!("part {}", parts.len()));
        let field_name = field.name().map(str::to_owned);
        let field = field.map(|chunk| chunk.map_err(|e| multipart_error(e, limits.max_body_bytes)));
        let temp = spool(field, files, limits.max_body_bytes).await?;
        parts.push(Part {
            name,
            field: field_name,
            temp,
        });
    }
    Ok(parts)
}

/// A multipart error classified by its own status (axum reports its body limit as 413).
fn multipart_error(e: axum::extract::multipart::MultipartError, limit: u64) -> IngestError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        IngestError::PayloadTooLarge { limit }
    } else {
        IngestError::Multipart(e.body_text())
    }
}

fn has_extension(name: &str, ext: &str) -> bool {
    std::path::Path::new(name)
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

async fn frames_from_parts(
    mut parts: Vec<Part>,
    fps: f64,
    files: crate::ingest::FrameFiles,
    limits: crate::ingest::Limits,
) -> ApiResult<Ingested> {
    let named = |p: &Part, kind: &str| {
        p.field
            .as_deref()
            .is_some_and(|f| f.eq_ignore_ascii_case(kind))
    };
    for kind in ["cine", "video"] {
        if !parts.iter().any(|p| named(p, kind)) {
            continue;
        }
        if parts.len() != 1 {
            let message = format!(
                "a {kind} upload is one multipart part named {kind}; got {} parts",
                parts.len()
            );
            return Err(match kind {
                "cine" => IngestError::Cine(message),
                _ => IngestError::Video(message),
            }
            .into());
        }
        let mut part = parts.pop().expect("one part");
        return blocking(move || {
            part.temp.finish()?;
            let path = part.temp.path();
            if kind == "cine" {
                cine::read_frames(path, Some(fps), &files, &limits).map(Ingested::cine)
            } else {
                video::read_frames(path, Some(fps), &files, &limits).map(Ingested::video)
            }
        })
        .await;
    }
    let is_header = |p: &Part| has_extension(&p.name, "cih") || has_extension(&p.name, "cihx");
    let is_mraw = |p: &Part| has_extension(&p.name, "mraw");
    let headers = parts.iter().filter(|p| is_header(p)).count();
    let mraws = parts.iter().filter(|p| is_mraw(p)).count();
    if headers > 0 || mraws > 0 {
        if headers != 1 || mraws != 1 || parts.len() != 2 {
            return Err(IngestError::Photron(format!(
                "a Photron upload is exactly one .cih or .cihx header and one .mraw; got {} part(s), {headers} header(s), {mraws} .mraw",
                parts.len()
            ))
            .into());
        }
        let mut parts = parts;
        let (header, mraw) = if is_header(&parts[0]) {
            let mraw = parts.pop().expect("two parts");
            (parts.pop().expect("two parts"), mraw)
        } else {
            let header = parts.pop().expect("two parts");
            (header, parts.pop().expect("two parts"))
        };
        return blocking(move || {
            let (mut h, mut m) = (header.temp, mraw.temp);
            h.finish()?;
            m.finish()?;
            photron::read_frames(h.path(), m.path(), fps, &files, &limits).map(Ingested::frames)
        })
        .await;
    }
    if parts.is_empty() {
        return Err(IngestError::NoFrames.into());
    }
    blocking(move || {
        parts
            .into_iter()
            .map(|p| ingest::frame_from_temp(p.temp, Label(Some(p.name)), &limits))
            .collect::<Result<_, _>>()
            .map(Ingested::frames)
    })
    .await
}

/// A page of a recording's stored frames, in index order.
#[derive(Debug, Serialize, ToSchema)]
pub struct FramePage {
    pub items: Vec<Frame>,
    /// Frames the recording holds.
    pub total: u64,
    pub limit: u32,
    pub offset: u64,
}

#[utoipa::path(
    get, path = "/v1/recordings/{id}/frames", tag = "recordings",
    params(("id" = String, Path, description = "Recording id"), PageQuery),
    responses(
        (status = 200, description = "The stored frames' index entries (index, sha256, size …) in index order: what a client resuming an upload compares with its files, to send only those missing", body = FramePage),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn list_frames(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(q): ApiQuery<PageQuery>,
) -> ApiResult<Json<FramePage>> {
    let (limit, offset) = super::page_bounds(q.limit, q.offset)?;
    let (rows, total) = state.store.list_frames(&id, limit, offset).await?;
    Ok(Json(FramePage {
        items: rows.into_iter().map(Into::into).collect(),
        total,
        limit,
        offset,
    }))
}

#[utoipa::path(
    get, path = "/v1/recordings/{id}/frames/{index}", tag = "recordings",
    params(
        ("id" = String, Path, description = "Recording id"),
        ("index" = u64, Path, description = "Frame index, from 0"),
    ),
    responses(
        (status = 200, description = "The frame as PNG (8- or 16-bit, gray or RGB)", body = ImageBytes, content_type = "image/png"),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn get_frame(
    State(state): State<AppState>,
    ApiPath((id, index)): ApiPath<(String, u64)>,
) -> ApiResult<Response> {
    let frame = state.store.frame(&id, index).await?;
    let bytes = state
        .store
        .files()
        .read(&frame.file, frame.size as u64, &frame.sha256)
        .await
        .map_err(crate::store::StoreError::from)?;
    let limits = state.config.limits;
    let png = blocking(move || {
        if frame.format == "png" {
            return Ok(bytes);
        }
        let (info, pixels) = decode::decode(&bytes, Label::default(), &limits)?;
        Ok(decode::encode_png(
            info.width,
            info.height,
            info.channels,
            &pixels,
        ))
    })
    .await?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png".to_owned()),
            (
                header::CACHE_CONTROL,
                "private, max-age=31536000, immutable".to_owned(),
            ),
        ],
        png,
    )
        .into_response())
}
