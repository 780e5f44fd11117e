//! Method comparisons: the series of two succeeded jobs on the same recording, TRAC and
//! MSE per ROI, band and direction they share (the paper's Figs. 12–13: HED-PF against
//! PME and thresholding). Computed from the stored displacements on each request.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::AppState;
use super::auth::Caller;
use super::error::{ApiError, ApiResult, Problem};
use super::extract::ApiJson;
use crate::error_code::ErrorCode;
use crate::modal::TracEntry;
use crate::track::Displacements;

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ComparisonRequest {
    pub job_a: String,
    pub job_b: String,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct Comparison {
    pub job_a: String,
    pub job_b: String,
    pub recording_id: String,
    /// Each job's method.
    pub method_a: String,
    pub method_b: String,
    /// Per ROI, band and direction both jobs measured: TRAC (eq. 25) and MSE of the
    /// mean-removed series, in `job_a`'s series order.
    pub entries: Vec<TracEntry>,
}

#[utoipa::path(
    post, path = "/v1/comparisons", tag = "results",
    request_body = ComparisonRequest,
    responses(
        (status = 200, description = "TRAC and MSE of job_b's series against job_a's", body = Comparison),
        (status = 404, description = "`job_not_found`", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`job_not_finished`: one of the jobs has not succeeded", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "`recordings_differ`: the jobs measured different recordings; `nothing_in_common`: they share no ROI (by name) and band; `invalid_body`", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(body): ApiJson<ComparisonRequest>,
) -> ApiResult<Json<Comparison>> {
    // Another lab's job reads as none.
    let visible = |job: crate::store::JobRow| {
        if caller.sees(&job.lab) {
            Ok(job)
        } else {
            Err(crate::store::StoreError::JobNotFound(job.id))
        }
    };
    let (a, b) = (
        visible(state.store.job(&body.job_a).await?)?,
        visible(state.store.job(&body.job_b).await?)?,
    );
    let (da, db) = (
        state.store.displacements(&a.id).await?,
        state.store.displacements(&b.id).await?,
    );
    if a.recording_id != b.recording_id {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            ErrorCode::RecordingsDiffer,
            format!(
                "job {} measured recording {} and job {} recording {}; compare jobs on one recording",
                a.id, a.recording_id, b.id, b.recording_id
            ),
        ));
    }
    // Two displacement documents (megabytes for a long recording) are parsed and compared
    // on the blocking pool, not on the runtime's threads.
    let entries = tokio::task::spawn_blocking(move || {
        let read = |text: &str| serde_json::from_str::<Displacements>(text);
        Ok::<_, serde_json::Error>(crate::modal::compare(&read(&da)?, &read(&db)?))
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(ApiError::internal)?;
    if entries.is_empty() {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            ErrorCode::NothingInCommon,
            "the jobs share no ROI name and band with series of equal length",
        ));
    }
    Ok(Json(Comparison {
        method_a: a.method,
        method_b: b.method,
        job_a: a.id,
        job_b: b.id,
        recording_id: a.recording_id,
        entries,
    }))
}
