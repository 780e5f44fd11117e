//! Suggested ROIs for a recording: the first frame's edge map, its long straight edges,
//! and ROIs spaced along them (the lab page offers them as dashed boxes to accept or drop).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::AppState;
use super::error::{ApiError, ApiResult, Problem};
use super::extract::{ApiPath, ApiQuery};
use crate::edges::EdgeError;
use crate::edges::lines::StraightEdge;
use crate::error_code::ErrorCode;
use crate::ingest::{FolderSource, FrameError, FrameSource};
use crate::pipeline::suggest::{SuggestOptions, SuggestedRoi, suggest_rois};

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct SuggestionQuery {
    /// ROIs wanted, 1 to 64 (default 8).
    #[param(minimum = 1, maximum = 64)]
    pub count: Option<u32>,
    /// Each ROI's size along its edge, 8 to 1024 px (default 48).
    #[param(minimum = 8, maximum = 1024)]
    pub along: Option<u32>,
    /// Each ROI's size across its edge, 8 to 1024 px (default 32).
    #[param(minimum = 8, maximum = 1024)]
    pub across: Option<u32>,
    /// The edge model whose map is read (default `builtin`).
    pub edge_model: Option<String>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct RoiSuggestions {
    pub recording_id: String,
    /// The frame read: always the first.
    pub frame: u64,
    pub edge_model: String,
    /// The frame's size.
    pub width: u32,
    pub height: u32,
    /// Long, nearly horizontal or vertical straight edges of the frame's edge map,
    /// strongest (length × mean edge value) first; coordinates are frame pixels.
    pub edges: Vec<StraightEdge>,
    /// ROIs spaced evenly along the strongest edges, each centred on one and covering it
    /// alone; named `e{edge}_{place}`, with the direction their edge measures.
    pub rois: Vec<SuggestedRoi>,
    /// Places along an edge passed over because an ROI of this size there would cover a
    /// second, parallel edge (or another suggestion).
    pub passed_over: u32,
}

fn bounded(
    v: Option<u32>,
    default: u32,
    range: std::ops::RangeInclusive<u32>,
    name: &str,
) -> ApiResult<u32> {
    let v = v.unwrap_or(default);
    if !range.contains(&v) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            ErrorCode::InvalidQuery,
            format!("{name}: must be {} to {}", range.start(), range.end()),
        ));
    }
    Ok(v)
}

#[utoipa::path(
    get, path = "/v1/recordings/{id}/roi-suggestions", tag = "recordings",
    params(("id" = String, Path, description = "Recording id"), SuggestionQuery),
    responses(
        (status = 200, description = "Straight edges of the first frame's edge map and ROIs along them", body = RoiSuggestions),
        (status = 400, description = "`invalid_query`: a parameter out of range", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "`recording_not_found`", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`recording_empty`: no frame uploaded yet", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "`frame_undecodable`: the first frame cannot be read; `edge_model_unavailable`: no such edge model", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "`edge_model_unavailable`: the edge model is not ready", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn suggest(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(q): ApiQuery<SuggestionQuery>,
) -> ApiResult<Json<RoiSuggestions>> {
    let options = SuggestOptions {
        count: bounded(q.count, 8, 1..=64, "count")? as usize,
        along: bounded(q.along, 48, 8..=1024, "along")?,
        across: bounded(q.across, 32, 8..=1024, "across")?,
    };
    let edge_model = q.edge_model.unwrap_or_else(|| "builtin".to_owned());
    let recording = state.store.recording(&id).await?;
    if recording.frame_count == 0 {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            ErrorCode::RecordingEmpty,
            format!("recording {id} has no frames yet"),
        ));
    }
    if !state.queue.models().contains(&edge_model) {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            ErrorCode::EdgeModelUnavailable,
            format!("edge_model: no edge model named {edge_model:?} (see GET /v1/edge-models)"),
        ));
    }
    let first = state.store.frame(&id, 0).await?;
    let (paths, pin) = state
        .store
        .files()
        .local_copies(
            &id,
            vec![(first.file.clone(), first.size as u64, first.sha256.clone())],
        )
        .await
        .map_err(crate::store::StoreError::from)?;
    let mut source = FolderSource::from_files(paths, state.config.limits);
    if first.bit_depth > 8 {
        source.bit_depth16 = first.bit_depth as u8;
    }
    let queue = state.queue.clone();
    let name = edge_model.clone();
    let found = tokio::task::spawn_blocking(move || {
        let frame = source.frame(0).map_err(Refusal::Frame)?;
        let model = queue.models().get(&name).map_err(Refusal::Edges)?;
        let s = suggest_rois(&frame, model.as_ref(), &options).map_err(Refusal::Edges)?;
        drop(pin);
        Ok::<_, Refusal>((frame.width, frame.height, s))
    })
    .await
    .map_err(ApiError::internal)?;
    let (width, height, s) = match found {
        Ok(v) => v,
        Err(Refusal::Frame(e @ FrameError::Undecodable { .. })) => {
            return Err(ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                ErrorCode::FrameUndecodable,
                e.to_string(),
            ));
        }
        Err(Refusal::Edges(e @ EdgeError::Unavailable { .. })) => {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                ErrorCode::EdgeModelUnavailable,
                e.to_string(),
            ));
        }
        Err(Refusal::Frame(e)) => return Err(ApiError::internal(e)),
        Err(Refusal::Edges(e)) => return Err(ApiError::internal(e)),
    };
    Ok(Json(RoiSuggestions {
        recording_id: id,
        frame: 0,
        edge_model,
        width: width as u32,
        height: height as u32,
        edges: s.edges,
        rois: s.rois,
        passed_over: s.passed_over as u32,
    }))
}

enum Refusal {
    Frame(FrameError),
    Edges(EdgeError),
}
