//! The HTTP shell: routes, the OpenAPI document, auth, and the problem+json mapping.
//! Handlers parse requests and call the store and ingest layers; they hold no logic of
//! their own beyond that.

pub mod auth;
pub mod comparisons;
pub mod error;
pub mod extract;
pub mod health;
pub mod jobs;
pub mod recordings;
pub mod results;

use std::sync::Arc;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::response::{Html, IntoResponse};
use axum::routing::{get, post, put};
use utoipa::OpenApi;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};

use crate::config::Config;
use crate::store::Store;
use error::ApiError;

#[derive(Clone)]
pub struct AppState {
    pub store: Store,
    pub config: Arc<Config>,
    pub queue: Arc<crate::queue::Queue>,
    /// Fires when the service begins to shut down (ends event streams).
    pub shutdown: tokio_util::sync::CancellationToken,
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "hedpf",
        description = "Vibration measurement from high-speed camera recordings (HED-PF). Errors are RFC 9457 problem+json with a stable `code`.",
        license(name = "MIT OR Apache-2.0"),
    ),
    paths(
        health::healthz, health::readyz,
        recordings::create, recordings::list, recordings::get, recordings::delete,
        recordings::seal, recordings::put_frame, recordings::post_frames, recordings::get_frame,
        jobs::create, jobs::list, jobs::get, jobs::cancel, jobs::events,
        results::displacements, results::spectra, results::frequencies, results::report,
        results::magnified, comparisons::create,
    ),
    components(schemas(error::Problem)),
    modifiers(&BearerAuth),
    tags(
        (name = "recordings", description = "Uploaded image sequences"),
        (name = "jobs", description = "Analyses of sealed recordings, run by the worker pool"),
        (name = "results", description = "What a succeeded job measured: displacements, spectra, resonances, deflection shapes and agreement figures"),
        (name = "service", description = "Probes"),
    )
)]
pub struct ApiDoc;

struct BearerAuth;

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "api_key",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
    }
}

/// The OpenAPI document as committed in `openapi/openapi.json`.
pub fn openapi_json() -> String {
    let mut text = ApiDoc::openapi()
        .to_pretty_json()
        .expect("the OpenAPI document serialises");
    text.push('\n');
    text
}

pub fn router(state: AppState) -> Router {
    let body_limit = usize::try_from(state.config.limits.max_body_bytes).unwrap_or(usize::MAX);
    let job_spec_limit =
        usize::try_from(state.config.limits.max_job_spec_bytes).unwrap_or(usize::MAX);
    let keys = Arc::new(state.config.api_keys.clone());
    let v1 = Router::new()
        .route(
            "/recordings",
            post(recordings::create).get(recordings::list),
        )
        .route(
            "/recordings/{id}",
            get(recordings::get).delete(recordings::delete),
        )
        .route("/recordings/{id}/seal", post(recordings::seal))
        .route("/recordings/{id}/frames", post(recordings::post_frames))
        .route(
            "/recordings/{id}/frames/{index}",
            put(recordings::put_frame).get(recordings::get_frame),
        )
        .route(
            "/jobs",
            post(jobs::create)
                .layer(DefaultBodyLimit::max(job_spec_limit))
                .get(jobs::list),
        )
        .route("/jobs/{id}", get(jobs::get))
        .route("/jobs/{id}/cancel", post(jobs::cancel))
        .route("/jobs/{id}/events", get(jobs::events))
        .route("/jobs/{id}/displacements", get(results::displacements))
        .route("/jobs/{id}/spectra", get(results::spectra))
        .route("/jobs/{id}/frequencies", get(results::frequencies))
        .route("/jobs/{id}/report", get(results::report))
        .route("/jobs/{id}/magnified", get(results::magnified))
        .route("/comparisons", post(comparisons::create))
        .layer(axum::middleware::from_fn_with_state(
            keys,
            auth::require_key,
        ));
    Router::new()
        .route("/healthz", get(health::healthz))
        .route("/readyz", get(health::readyz))
        .route("/openapi.json", get(openapi))
        .route("/docs", get(docs))
        .nest("/v1", v1)
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(tower_http::trace::TraceLayer::new_for_http())
        .with_state(state)
}

/// A list page's limit (1 to 500, default 50) and offset (default 0), checked.
pub(crate) fn page_bounds(limit: Option<u32>, offset: Option<u64>) -> Result<(u32, u64), ApiError> {
    let limit = limit.unwrap_or(50);
    if !(1..=500).contains(&limit) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "invalid_query",
            "limit: must be 1 to 500",
        ));
    }
    Ok((limit, offset.unwrap_or(0)))
}

async fn openapi() -> impl IntoResponse {
    ([("content-type", "application/json")], openapi_json())
}

/// A small page that renders the OpenAPI document (the renderer loads from a CDN; the
/// document itself is always at `/openapi.json`).
async fn docs() -> Html<&'static str> {
    Html(include_str!("docs.html"))
}

async fn not_found() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, "not_found", "no such resource")
}

async fn method_not_allowed() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        "this resource does not answer that method",
    )
}
