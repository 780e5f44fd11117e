//! The HTTP shell: routes, the OpenAPI document, auth, and the problem+json mapping.
//! Handlers parse requests and call the store and ingest layers; they hold no logic of
//! their own beyond that.

pub mod auth;
pub mod comparisons;
pub mod edge_models;
pub mod error;
pub mod extract;
pub mod health;
pub mod jobs;
pub mod recordings;
pub mod results;
pub mod suggestions;
pub mod timeouts;
pub mod web;

use std::sync::Arc;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::response::IntoResponse;
use axum::routing::{get, post, put};
use utoipa::OpenApi;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};

use crate::config::Config;
use crate::error_code::ErrorCode;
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
        recordings::seal, recordings::put_frame, recordings::post_frames, recordings::post_archive,
        recordings::list_frames,
        recordings::get_frame, suggestions::suggest,
        jobs::create, jobs::list, jobs::get, jobs::cancel, jobs::events,
        results::displacements, results::spectra, results::frequencies, results::report,
        results::magnified, results::export, comparisons::create, edge_models::list,
    ),
    components(schemas(error::Problem)),
    modifiers(&BearerAuth, &CommonResponses),
    tags(
        (name = "recordings", description = "Uploaded image sequences"),
        (name = "jobs", description = "Analyses of sealed recordings, run by the worker pool"),
        (name = "results", description = "What a succeeded job measured: displacements, spectra, resonances, deflection shapes and agreement figures"),
        (name = "edge-models", description = "The edge models a job can name"),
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

/// The answers every route of a kind can give, added to each operation that lacks them,
/// so that the document lists every status the server uses: 401 on `/v1` (when keys are
/// configured), 400 where a path, query or header can be malformed, 408/413/415 and 400
/// where a body is read, 404 where a path names a resource. Also the bounds that the
/// handlers enforce but the types cannot carry.
struct CommonResponses;

impl utoipa::Modify for CommonResponses {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::path::{Operation, ParameterIn};
        use utoipa::openapi::schema::{ObjectBuilder, Schema, Type};
        use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};

        let problem = |description: &str| {
            RefOr::T(
                ResponseBuilder::new()
                    .description(description)
                    .content(
                        "application/problem+json",
                        ContentBuilder::new()
                            .schema(Some(Ref::from_schema_name("Problem")))
                            .build(),
                    )
                    .build(),
            )
        };
        let add = |op: &mut Operation, status: &str, description: &str| {
            op.responses
                .responses
                .entry(status.to_owned())
                .or_insert_with(|| problem(description));
        };
        for (path, item) in openapi.paths.paths.iter_mut() {
            let operations = [
                item.get.as_mut(),
                item.put.as_mut(),
                item.post.as_mut(),
                item.delete.as_mut(),
            ];
            for op in operations.into_iter().flatten() {
                let takes = |place: ParameterIn| {
                    op.parameters
                        .iter()
                        .flatten()
                        .any(|p| matches!(p, RefOr::T(p) if p.parameter_in == place))
                };
                let in_path = takes(ParameterIn::Path);
                let parsed = in_path || takes(ParameterIn::Query) || takes(ParameterIn::Header);
                let has_body = op.request_body.is_some();
                if path.starts_with("/v1/") {
                    add(
                        op,
                        "401",
                        "`unauthorized`: API keys are configured and the bearer token is missing or not one of them",
                    );
                }
                if parsed || has_body {
                    add(
                        op,
                        "400",
                        "`invalid_path`, `invalid_query`, `invalid_header` or `malformed_json`: the request cannot be parsed",
                    );
                }
                if in_path {
                    add(op, "404", "Not found");
                }
                if has_body {
                    add(
                        op,
                        "408",
                        "`request_timeout`: the body stalled (`http.body_idle_timeout_secs`) or trickled below `http.min_body_bytes_per_sec`; nothing was stored",
                    );
                    add(
                        op,
                        "413",
                        "`payload_too_large`: the body is over `limits.max_body_bytes`",
                    );
                    add(
                        op,
                        "415",
                        "`unsupported_media_type`: the body's Content-Type is not one this route reads",
                    );
                }
                for p in op.parameters.iter_mut().flatten() {
                    if let RefOr::T(p) = p
                        && p.parameter_in == ParameterIn::Header
                        && p.name.eq_ignore_ascii_case("idempotency-key")
                    {
                        p.schema = Some(RefOr::T(Schema::Object(
                            ObjectBuilder::new()
                                .schema_type(Type::String)
                                .min_length(Some(1))
                                .max_length(Some(255))
                                .pattern(Some("^[\\x21-\\x7e]([\\x20-\\x7e]*[\\x21-\\x7e])?$"))
                                .build(),
                        )));
                    }
                }
            }
        }
        // `hedpf run` reads a spec without a recording; the API needs one.
        if let Some(components) = openapi.components.as_mut()
            && let Some(RefOr::T(Schema::Object(spec))) = components.schemas.get_mut("JobSpec")
            && !spec.required.iter().any(|r| r == "recording_id")
        {
            spec.required.push("recording_id".into());
        }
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
        .route(
            "/recordings/{id}/roi-suggestions",
            get(suggestions::suggest),
        )
        .route("/recordings/{id}/archive", post(recordings::post_archive))
        .route(
            "/recordings/{id}/frames",
            post(recordings::post_frames).get(recordings::list_frames),
        )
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
        .route("/jobs/{id}/exports/{name}", get(results::export))
        .route("/comparisons", post(comparisons::create))
        .route("/edge-models", get(edge_models::list))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            auth::require_key,
        ));
    Router::new()
        .route("/healthz", get(health::healthz))
        .route("/readyz", get(health::readyz))
        .route("/openapi.json", get(openapi))
        .route("/", get(web::index))
        .route("/docs", get(web::docs))
        .route("/assets/{*path}", get(web::asset))
        .nest("/v1", v1)
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(axum::middleware::from_fn_with_state(
            state.config.http,
            timeouts::watch_body,
        ))
        .layer(tower_http::trace::TraceLayer::new_for_http())
        .with_state(state)
}

/// Appends `entry` to the audit log; a failure is logged (what it records is done).
async fn audit(state: &AppState, entry: crate::store::NewAudit) {
    if let Err(e) = state.store.audit(entry.clone()).await {
        tracing::error!(?entry, "writing the audit log: {e}");
    }
}

/// The `Idempotency-Key` header, if sent: 1 to 255 visible ASCII characters, trimmed.
pub(crate) fn idempotency_key(headers: &axum::http::HeaderMap) -> Result<Option<String>, ApiError> {
    let Some(v) = headers.get("idempotency-key") else {
        return Ok(None);
    };
    v.to_str()
        .ok()
        .map(str::trim)
        .filter(|k| !k.is_empty() && k.len() <= 255)
        .map(|k| Some(k.to_owned()))
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                ErrorCode::InvalidHeader,
                "Idempotency-Key must be 1 to 255 visible ASCII characters",
            )
        })
}

/// A list page's limit (1 to 500, default 50) and offset (default 0), checked.
pub(crate) fn page_bounds(limit: Option<u32>, offset: Option<u64>) -> Result<(u32, u64), ApiError> {
    let limit = limit.unwrap_or(50);
    if !(1..=500).contains(&limit) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            ErrorCode::InvalidQuery,
            "limit: must be 1 to 500",
        ));
    }
    let offset = offset.unwrap_or(0);
    if offset > i64::MAX as u64 {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            ErrorCode::InvalidQuery,
            format!("offset: must be 0 to {}", i64::MAX),
        ));
    }
    Ok((limit, offset))
}

async fn openapi() -> impl IntoResponse {
    ([("content-type", "application/json")], openapi_json())
}

async fn not_found() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        ErrorCode::NotFound,
        "no such resource",
    )
}

async fn method_not_allowed() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        ErrorCode::MethodNotAllowed,
        "this resource does not answer that method",
    )
}
