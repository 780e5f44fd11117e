//! Liveness and readiness probes (open, no API key).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Serialize;
use utoipa::ToSchema;

use super::AppState;
use super::error::{ApiError, ApiResult, Problem};
use crate::error_code::ErrorCode;

#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    pub status: String,
    pub version: String,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct Readiness {
    pub status: String,
    pub database: String,
    /// Path of the loaded ONNX Runtime library.
    pub onnx_runtime: String,
}

#[utoipa::path(get, path = "/healthz", tag = "service",
    responses((status = 200, description = "The process is up", body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
    })
}

#[utoipa::path(get, path = "/readyz", tag = "service",
    responses(
        (status = 200, description = "Database and ONNX Runtime usable", body = Readiness),
        (status = 503, description = "Not ready; `detail` says why", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn readyz(State(state): State<AppState>) -> ApiResult<Json<Readiness>> {
    let not_ready = |detail: String| {
        ApiError::new(StatusCode::SERVICE_UNAVAILABLE, ErrorCode::NotReady, detail)
    };
    let database = state
        .store
        .integrity_check()
        .await
        .map_err(|e| not_ready(format!("database: {e}")))?;
    if database != "ok" {
        return Err(not_ready(format!("database integrity check: {database}")));
    }
    let runtime = tokio::task::spawn_blocking(crate::onnxruntime::init)
        .await
        .map_err(ApiError::internal)?
        .map_err(not_ready)?;
    Ok(Json(Readiness {
        status: "ready".into(),
        database,
        onnx_runtime: runtime.path.display().to_string(),
    }))
}
