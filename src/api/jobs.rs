//! `/v1/jobs`: post a job (validated in one place, `Idempotency-Key`), read, list, cancel,
//! follow by server-sent events. Results are served by [`super::results`].

use std::convert::Infallible;
use std::time::Duration;

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::Stream;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::AppState;
use super::auth::Caller;
use super::error::{ApiError, ApiResult, Problem};
use super::extract::{ApiPath, ApiQuery};
use crate::error_code::ErrorCode;
use crate::job::JobSpec;
use crate::queue::Refusal;
use crate::store::{JobRow, JobState, NewJob};

#[derive(Debug, Clone, Copy, Serialize, Deserialize, ToSchema, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum JobStateName {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl From<JobState> for JobStateName {
    fn from(s: JobState) -> Self {
        match s {
            JobState::Queued => Self::Queued,
            JobState::Running => Self::Running,
            JobState::Succeeded => Self::Succeeded,
            JobState::Failed => Self::Failed,
            JobState::Cancelled => Self::Cancelled,
        }
    }
}

/// Where a job stands: `stage` is `queued`, `starting`, `decode`, `edges`, `track`,
/// `done`, `failed` or `cancelled`; `done` of `total` frames.
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct JobProgress {
    pub stage: String,
    pub done: u64,
    pub total: u64,
}

#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct JobError {
    /// Stable code: `invalid_job_spec`, `roi_rejected`, `frame_undecodable`,
    /// `frame_unreadable`, `edge_model_failed`, `worker_lost`, `internal_error`.
    pub code: ErrorCode,
    pub detail: String,
}

// What the API serves of a stored job, named `Job` in the OpenAPI document; the validated
// job a worker runs is `crate::job::Job`.
/// A job and where it stands.
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
#[schema(as = Job)]
pub struct JobResource {
    pub id: String,
    pub recording_id: String,
    pub state: JobStateName,
    pub progress: JobProgress,
    /// The spec as accepted, defaults filled in.
    pub spec: JobSpec,
    /// Why the job failed; on a queued job, why its last attempt will be retried.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<JobError>,
    /// Attempts started so far (a crash or a transient failure costs one).
    pub attempts: u32,
    pub max_attempts: u32,
    pub cancel_requested: bool,
    pub created_at: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub started_at: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finished_at: Option<String>,
}

impl TryFrom<JobRow> for JobResource {
    type Error = ApiError;

    fn try_from(r: JobRow) -> Result<Self, ApiError> {
        let spec = serde_json::from_str(&r.spec).map_err(ApiError::internal)?;
        Ok(Self::with_spec(r, spec))
    }
}

/// Where the job of row `r` stands: what its event stream compares.
fn progress_of(r: &JobRow) -> JobProgress {
    JobProgress {
        stage: r.progress_stage.clone(),
        done: r.progress_done as u64,
        total: r.progress_total as u64,
    }
}

impl JobResource {
    /// The job of row `r`, whose stored spec is `spec` (already read: an event stream
    /// reads it once, not on every change).
    fn with_spec(r: JobRow, spec: JobSpec) -> Self {
        let progress = progress_of(&r);
        Self {
            state: r.state().into(),
            error: r.error_code.map(|code| JobError {
                code: ErrorCode::parse(&code).unwrap_or_else(|| {
                    tracing::warn!(job = %r.id, "stored error code {code:?} is not one of ours");
                    ErrorCode::InternalError
                }),
                detail: r.error_detail.unwrap_or_default(),
            }),
            progress,
            id: r.id,
            recording_id: r.recording_id,
            spec,
            attempts: r.attempts as u32,
            max_attempts: r.max_attempts as u32,
            cancel_requested: r.cancel_requested,
            created_at: r.created_at,
            started_at: r.started_at,
            finished_at: r.finished_at,
        }
    }
}

/// One page of jobs, newest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct JobPage {
    pub items: Vec<JobResource>,
    pub total: u64,
    pub limit: u32,
    pub offset: u64,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct JobQuery {
    /// Only jobs in this state: queued, running, succeeded, failed, cancelled.
    pub state: Option<String>,
    /// Only jobs of this recording.
    pub recording_id: Option<String>,
    /// Items per page, 1 to 500 (default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<u32>,
    /// Items to skip (default 0).
    #[param(maximum = 9223372036854775807_u64)]
    pub offset: Option<u64>,
}

fn refusal(e: Refusal) -> ApiError {
    match e {
        Refusal::Spec(e) => ApiError::invalid_job_spec(e.field, e.reason),
        Refusal::Store(e) => e.into(),
        Refusal::EdgeModel(detail) => ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            ErrorCode::EdgeModelUnavailable,
            detail,
        ),
        Refusal::Internal(e) => ApiError::internal(e),
    }
}

/// Reads the body as a JobSpec, naming the field of the first problem.
fn parse_spec(body: &[u8]) -> Result<JobSpec, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(body);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        use serde_json::error::Category;
        let path = e.path().to_string();
        let inner = e.into_inner();
        match inner.classify() {
            // Not JSON at all: the same answer as every other JSON body gets.
            Category::Syntax | Category::Eof | Category::Io => ApiError::new(
                StatusCode::BAD_REQUEST,
                ErrorCode::MalformedJson,
                format!("the body is not valid JSON: {inner}"),
            ),
            Category::Data => {
                let field = if path == "." { "body".into() } else { path };
                ApiError::invalid_job_spec(field, inner.to_string())
            }
        }
    })
}

#[utoipa::path(
    post, path = "/v1/jobs", tag = "jobs",
    request_body = JobSpec,
    params(("Idempotency-Key" = Option<String>, Header,
        description = "Makes a retried POST return the first job instead of a second one")),
    responses(
        (status = 202, description = "Queued (or, for a repeated Idempotency-Key, the first job)", body = JobResource),
        (status = 413, description = "`payload_too_large`: the spec is over `limits.max_job_spec_bytes`", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "`invalid_job_spec` naming the field, or `idempotency_key_reused`", body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "`job_quota_exceeded`: the lab has `quotas.max_active_jobs_per_lab` jobs queued or running; `Retry-After` says when to try again", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "`edge_model_unavailable`: the spec names a model hedpf provisions itself (`hed-bsds`) and it could not be fetched or converted here; `detail` says why and how to fix it (`hedpf setup --edge-model NAME`)", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<Response> {
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::payload_too_large(state.config.limits.max_job_spec_bytes)
        } else {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                ErrorCode::UnreadableBody,
                e.body_text(),
            )
        }
    })?;
    let key = caller.scoped_key(super::idempotency_key(&headers)?);
    let spec = parse_spec(&body)?;
    // Another lab's recording reads as none; the job is the recording's lab's.
    let lab = match spec.recording_id.as_deref() {
        Some(id) => match state.store.recording(id).await {
            Ok(rec) if caller.sees(&rec.lab) => rec.lab,
            Ok(_) | Err(crate::store::StoreError::RecordingNotFound(_)) => {
                return Err(refusal(crate::queue::no_recording(id).into()));
            }
            Err(e) => return Err(e.into()),
        },
        None => caller.lab.clone(),
    };
    let quota = state.config.quotas.max_active_jobs_per_lab;
    if quota > 0 {
        let active = state.store.lab_usage(&lab).await?.active_jobs;
        if active >= quota {
            return Err(ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                ErrorCode::JobQuotaExceeded,
                format!(
                    "lab {lab:?} has {active} jobs queued or running, its quota; submit again once one has finished"
                ),
            )
            .retry_after(state.config.quotas.retry_after_secs));
        }
    }
    let prepared = state.queue.prepare(&spec, true).await.map_err(refusal)?;
    // Stored with its defaults filled in: the spec a worker runs is the one shown.
    let text = serde_json::to_string(&spec).map_err(ApiError::internal)?;
    let (row, created) = state
        .store
        .create_job(NewJob {
            recording_id: prepared.recording_id,
            spec: text,
            method: spec.method.clone(),
            idempotency_key: key,
            max_attempts: state.config.jobs.max_attempts,
            frames: prepared.job.frame_count as u64,
            lab,
        })
        .await
        .map_err(|e| match e {
            // Deleted between the checks and the insert.
            crate::store::StoreError::RecordingNotFound(id) => {
                refusal(crate::queue::no_recording(&id).into())
            }
            e => e.into(),
        })?;
    if created {
        tracing::info!(job = %row.id, "job queued");
        state.queue.queued(&row.id);
        super::audit(&state, caller.did("job.created", &row.lab, &row.id)).await;
    }
    let location = format!("/v1/jobs/{}", row.id);
    let job = JobResource::try_from(row)?;
    let mut response = (StatusCode::ACCEPTED, Json(job)).into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::LOCATION,
        location.parse().map_err(ApiError::internal)?,
    );
    if !created {
        headers.insert(
            "idempotent-replayed",
            header::HeaderValue::from_static("true"),
        );
    }
    Ok(response)
}

#[utoipa::path(
    get, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "OK", body = JobResource),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Json<JobResource>> {
    Ok(Json(state.store.job(&id).await?.try_into()?))
}

#[utoipa::path(
    get, path = "/v1/jobs", tag = "jobs",
    params(JobQuery),
    responses(
        (status = 200, description = "OK", body = JobPage),
        (status = 400, description = "Bad state, limit or offset", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(q): ApiQuery<JobQuery>,
) -> ApiResult<Json<JobPage>> {
    let (limit, offset) = super::page_bounds(q.limit, q.offset)?;
    let bad =
        |detail: String| ApiError::new(StatusCode::BAD_REQUEST, ErrorCode::InvalidQuery, detail);
    let filter = match q.state.as_deref() {
        None | Some("") => None,
        Some(s) => Some(JobState::parse(s).ok_or_else(|| {
            bad(format!(
                "state: {s:?} is not one of queued, running, succeeded, failed, cancelled"
            ))
        })?),
    };
    let recording = q.recording_id.as_deref().filter(|r| !r.is_empty());
    let (rows, total) = state
        .store
        .list_jobs(caller.lab_filter(), filter, recording, limit, offset)
        .await?;
    Ok(Json(JobPage {
        items: rows
            .into_iter()
            .map(JobResource::try_from)
            .collect::<Result<_, _>>()?,
        total,
        limit,
        offset,
    }))
}

#[utoipa::path(
    post, path = "/v1/jobs/{id}/cancel", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 202, description = "A queued job is cancelled at once; a running one has `cancel_requested` and stops at its next frame", body = JobResource),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`job_finished`: it has already succeeded or failed", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn cancel(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<(StatusCode, Json<JobResource>)> {
    let before = state.store.job(&id).await?;
    let row = state.queue.cancel(&id).await?;
    if !before.cancel_requested && before.state() != JobState::Cancelled {
        super::audit(&state, caller.did("job.cancelled", &row.lab, &id)).await;
    }
    Ok((StatusCode::ACCEPTED, Json(row.try_into()?)))
}

#[utoipa::path(
    get, path = "/v1/jobs/{id}/events", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "Server-sent events: `state` when the state changes (the first event is always one), `progress` as frames are done; each carries the Job as JSON. The stream ends after a final state.",
         content_type = "text/event-stream", body = String),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn events(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Sse<impl Stream<Item = Result<Event, Infallible>>>> {
    let first: JobResource = state.store.job(&id).await?.try_into()?;
    let follower = Follower {
        spec: first.spec.clone(),
        rx: state.queue.subscribe(),
        state,
        id,
        last: None,
        pending: Some(first),
        ended: false,
    };
    let stream = futures_util::stream::unfold(follower, |mut f| async move {
        f.next().await.map(|event| (Ok(event), f))
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}

/// Follows one job for its event stream: wakes on the queue's change hints (and every
/// second regardless, for jobs run by another process) and reads the job from the store.
struct Follower {
    state: AppState,
    rx: tokio::sync::broadcast::Receiver<String>,
    id: String,
    /// The job's spec, read when the stream opened (it never changes).
    spec: JobSpec,
    /// The state and progress of the last event sent.
    last: Option<(JobStateName, JobProgress)>,
    pending: Option<JobResource>,
    ended: bool,
}

impl Follower {
    async fn next(&mut self) -> Option<Event> {
        loop {
            if self.ended {
                return None;
            }
            if let Some(job) = self.pending.take() {
                let kind = match &self.last {
                    Some((state, _)) if *state == job.state => "progress",
                    _ => "state",
                };
                self.ended = matches!(
                    job.state,
                    JobStateName::Succeeded | JobStateName::Failed | JobStateName::Cancelled
                );
                let data = serde_json::to_string(&job).unwrap_or_default();
                self.last = Some((job.state, job.progress));
                return Some(Event::default().event(kind).data(data));
            }
            tokio::select! {
                _ = self.state.shutdown.cancelled() => return None,
                hint = self.rx.recv() => match hint {
                    Ok(id) if id != self.id => continue,
                    Err(tokio::sync::broadcast::error::RecvError::Closed) => return None,
                    _ => {}
                },
                _ = tokio::time::sleep(Duration::from_secs(1)) => {}
            }
            match self.state.store.job(&self.id).await {
                // The job resource (and its spec) is built only for an event to send.
                Ok(row) => {
                    let unchanged = self.last.as_ref().is_some_and(|(state, progress)| {
                        *state == row.state().into() && *progress == progress_of(&row)
                    });
                    if !unchanged {
                        self.pending = Some(JobResource::with_spec(row, self.spec.clone()));
                    }
                }
                // Deleted with its recording, or the store is closing.
                Err(_) => return None,
            }
        }
    }
}
