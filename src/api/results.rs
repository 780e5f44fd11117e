//! A succeeded job's results: the displacements, and the modal stage's spectra,
//! resonances and report. Each is served as stored, byte for byte; a job that succeeded
//! before the modal documents were kept gets them computed from its stored
//! displacements and spec on first request, and keeps them.

use axum::extract::State;
use axum::http::StatusCode;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use utoipa::IntoParams;

use super::AppState;
use super::error::{ApiError, ApiResult, Problem};
use super::extract::{ApiPath, ApiQuery};
use crate::error_code::ErrorCode;
use crate::job::JobSpec;
use crate::modal::{Frequencies, Report, SeriesSpectrum};
use crate::store::ModalPart;
use crate::track::Displacements;

fn json(text: String) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], text).into_response()
}

#[utoipa::path(
    get, path = "/v1/jobs/{id}/displacements", tag = "results",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "One series per ROI and band, each with its `assessment`: a quality record (first-frame edge contrast, clipped pixels, frames with the edge lost or partly hidden, ESS and spread, the lines' residual, noise) and a verdict, good / degraded / unusable, with the findings behind it (stable codes)", body = Displacements),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`job_not_finished`: the job has not succeeded", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn displacements(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Response> {
    Ok(json(state.store.displacements(&id).await?))
}

/// One modal document of job `id`: as stored, or, for a job that has none, computed
/// from its stored displacements and spec and kept.
async fn modal(state: &AppState, id: &str, part: ModalPart) -> Result<String, ApiError> {
    if let Some(text) = state.store.modal_document(id, part).await? {
        return Ok(text);
    }
    let stored = state.store.results(id).await?;
    let documents = match stored.modal {
        Some(documents) => documents,
        None => {
            let documents = tokio::task::spawn_blocking(move || {
                let spec: JobSpec = serde_json::from_str(&stored.spec)
                    .map_err(|e| format!("the stored spec cannot be read: {e}"))?;
                let modal_spec = crate::job::modal_spec(&spec).map_err(|e| e.to_string())?;
                let displacements: Displacements = serde_json::from_str(&stored.displacements)
                    .map_err(|e| format!("the stored displacements cannot be read: {e}"))?;
                crate::report::ModalDocuments::analyse(&modal_spec, &displacements)
                    .map_err(|e| e.to_string())
            })
            .await
            .map_err(ApiError::internal)?
            .map_err(ApiError::internal)?;
            state.store.keep_modal(id, &documents).await?;
            documents
        }
    };
    Ok(match part {
        ModalPart::Spectra => documents.spectra,
        ModalPart::Frequencies => documents.frequencies,
        ModalPart::Report => documents.report,
    })
}

#[utoipa::path(
    get, path = "/v1/jobs/{id}/spectra", tag = "results",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "The amplitude spectrum of each series: per ROI, band and direction (x and y). Trend removed, windowed and zero padded as the job's `spectrum` says (default: linear detrend, Hann, next power of two); amplitudes in px, scaled by the window's coherent gain.", body = Vec<SeriesSpectrum>),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`job_not_finished`: the job has not succeeded", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn spectra(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Response> {
    Ok(json(modal(&state, &id, ModalPart::Spectra).await?))
}

#[utoipa::path(
    get, path = "/v1/jobs/{id}/frequencies", tag = "results",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "The structure's resonances from all ROIs together, in the direction each ROI measures: each series' spectrum over its own noise floor (a running median), squared and averaged, so a poor series adds little; interpolated between bins and refined on the continuous transform; ascending, at most `max_modes`, each at least 2.5× the combined spectrum's median, supported by enough ROIs (all of one or two, two of three to eight, a quarter of more, each above its own floor by a threshold that holds noise to one false peak in a hundred spectra: 4× for one series, 2.6× for four of sixteen) and no harmonic (2–5×, at most a fifth of the amplitude) of a stronger one. `rejected` lists the peaks turned down and why; `left_out` the series whose assessment is `unusable` (and `silent` ones, left out of the shapes only).", body = Frequencies),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`job_not_finished`: the job has not succeeded", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn frequencies(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Response> {
    Ok(json(modal(&state, &id, ModalPart::Frequencies).await?))
}

#[utoipa::path(
    get, path = "/v1/jobs/{id}/report", tag = "results",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "Operational deflection shapes at each resonance (one value per ROI, max |value| = 1; null for an ROI left out, see `left_out`), MAC (over the ROIs a shape has) against the reference shapes (the job's `reference.mode_shapes`, then a `reference.cantilever`'s analytic modes), TRAC and MSE against the job's reference series, and the cantilever's analytic and finite-element frequencies.", body = Report),
        (status = 404, description = "Not found", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`job_not_finished`: the job has not succeeded", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn report(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Response> {
    Ok(json(modal(&state, &id, ModalPart::Report).await?))
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct MagnifiedQuery {
    /// Index into the job's `bands` (default 0).
    pub band: Option<u32>,
    /// ROI name (default: the job's first ROI).
    pub roi: Option<String>,
}

#[utoipa::path(
    get, path = "/v1/jobs/{id}/magnified", tag = "results",
    params(("id" = String, Path, description = "Job id"), MagnifiedQuery),
    responses(
        (status = 200, description = "A strip of one band's frames for one ROI, as the edge model saw them (the ROI plus the model's padding): originals on top, magnified below, frames left to right. Which frames: the job's `preview` (default 8 frames over one period of the band's centre frequency, from mid-recording); the `X-Frames` header lists them. Here the ghosting of phase-based magnification at large α·δ can be looked at.", body = super::recordings::ImageBytes, content_type = "image/png"),
        (status = 404, description = "`job_not_found`, or `preview_not_found`: the job has no such band or ROI (or magnified none)", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`job_not_finished`: the job has not succeeded", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn magnified(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(q): ApiQuery<MagnifiedQuery>,
) -> ApiResult<Response> {
    let band = q.band.unwrap_or(0);
    let preview = state
        .store
        .preview(&id, band, q.roi.as_deref())
        .await?
        .ok_or_else(|| {
            let roi = q
                .roi
                .as_ref()
                .map_or("any ROI".into(), |r| format!("ROI {r:?}"));
            ApiError::new(
                StatusCode::NOT_FOUND,
                ErrorCode::PreviewNotFound,
                format!("job {id} has no magnified preview for band {band} and {roi}"),
            )
        })?;
    let frames = preview
        .frames
        .iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(",");
    Ok((
        [
            (header::CONTENT_TYPE, "image/png".to_owned()),
            (header::HeaderName::from_static("x-frames"), frames),
        ],
        preview.png,
    )
        .into_response())
}

/// Job `id`'s spec and its recording's pixel size: where its ROIs are, and in what unit.
async fn layout(state: &AppState, id: &str) -> Result<(JobSpec, Option<f64>), ApiError> {
    let (spec, recording) = stored_spec(state, id).await?;
    // A job is deleted with its recording, so the recording is there.
    let recording = state.store.recording(&recording).await?;
    Ok((spec, recording.pixel_size_mm))
}

/// Job `id`'s stored spec and its recording's id.
async fn stored_spec(state: &AppState, id: &str) -> Result<(JobSpec, String), ApiError> {
    let job = state.store.job(id).await?;
    let spec = serde_json::from_str(&job.spec)
        .map_err(|e| ApiError::internal(format!("the stored spec cannot be read: {e}")))?;
    Ok((spec, job.recording_id))
}

#[utoipa::path(
    get, path = "/v1/jobs/{id}/exports/{name}", tag = "results",
    params(
        ("id" = String, Path, description = "Job id"),
        ("name" = String, Path, description = "`series.csv`, `spectra.csv`, `frequencies.csv`, `shapes.csv`, `mac.csv`, `trac.csv`, `results.uff` or `bundle.zip`"),
    ),
    responses(
        (status = 200, description = "A succeeded job's results as a file.\n\n**CSV tables** (`text/csv`; RFC 4180, CRLF, a header line; numbers in the shortest form that reads back to the JSON's value, so a parsed table equals the JSON):\n- `series.csv`: `time_s`, then per series `<roi>.dx_px`, `.dy_px`, `.std_x_px`, `.std_y_px` (`<roi>@band<k>` for a magnified band), a row per frame.\n- `spectra.csv`: `roi,band,direction,frequency_hz,amplitude_px`, a row per series and bin.\n- `frequencies.csv`: `frequency_hz,band,amplitude_px,relative,snr,support` (the supporting ROIs `;`-separated), a row per resonance.\n- `shapes.csv`: `mode,frequency_hz,band,roi,direction,ods`, a row per mode and ROI (modes from 1 in the report's order; `ods` empty for an ROI left out).\n- `mac.csv`: `mode,frequency_hz,band,reference,reference_source,reference_frequency_hz,mac`, a row per mode and reference shape (header only without a reference).\n- `trac.csv`: `roi,band,direction,trac,mse_px2`, a row per series with a reference series (header only without one).\n\n**`results.uff`** (`text/plain`): the Universal File Format, ASCII: dataset 2411 with the ROI centres as nodes (node n is the n-th ROI; x right, y down, z into the scene), 58 for every displacement series (time response; direction 1 = +x, 2 = +y) and every amplitude spectrum, 55 for every mode's ODS at its frequency (normal-mode layout, three translations per node). In mm where the recording has `pixel_size_mm`, else px. A magnified band's records have load case band + 1. Series values and coordinates in double precision, the abscissa's start and step and the shapes in E13.5.\n\n**`bundle.zip`** (`application/zip`): `index.html` (one page, opens offline: the resonances, MAC, TRAC, warnings and the plots), `documents/` (the four JSON documents as served), `tables/` (the CSV tables), `results.uff`, and `plots/` (PNG: `series.png`, `spectra.png` with the resonances marked, `ods-mode<k>.png` per mode, `mac.png` as a heat map).\n\nThe `Content-Disposition` names the file `<job>-<name>`.", content((String = "text/csv"), (String = "text/plain"), (Vec<u8> = "application/zip"))),
        (status = 404, description = "`job_not_found`, or `export_not_found`: no export of that name", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`job_not_finished`: the job has not succeeded", body = Problem, content_type = "application/problem+json"),
    ),
    security(("api_key" = []))
)]
pub async fn export(
    State(state): State<AppState>,
    ApiPath((id, name)): ApiPath<(String, String)>,
) -> ApiResult<Response> {
    use crate::report::{bundle, csv, uff};
    let read =
        |e: serde_json::Error| ApiError::internal(format!("a stored document cannot be read: {e}"));
    // Only the document a table is made from is read and decoded.
    let text = match name.as_str() {
        "series.csv" => {
            let d: Displacements =
                serde_json::from_str(&state.store.displacements(&id).await?).map_err(read)?;
            csv::series(&d)
        }
        "spectra.csv" => {
            let spectra: Vec<SeriesSpectrum> =
                serde_json::from_str(&modal(&state, &id, ModalPart::Spectra).await?)
                    .map_err(read)?;
            csv::spectra(&spectra)
        }
        "frequencies.csv" => {
            let frequencies: Frequencies =
                serde_json::from_str(&modal(&state, &id, ModalPart::Frequencies).await?)
                    .map_err(read)?;
            csv::frequencies(&frequencies)
        }
        "shapes.csv" | "mac.csv" | "trac.csv" => {
            let report: Report =
                serde_json::from_str(&modal(&state, &id, ModalPart::Report).await?)
                    .map_err(read)?;
            match name.as_str() {
                "shapes.csv" => {
                    let (spec, _) = stored_spec(&state, &id).await?;
                    let rois: Vec<String> = spec.rois.into_iter().map(|r| r.name).collect();
                    csv::shapes(&report, &rois)
                }
                "mac.csv" => csv::mac(&report),
                _ => csv::trac(&report),
            }
        }
        uff::NAME => {
            let report: Report =
                serde_json::from_str(&modal(&state, &id, ModalPart::Report).await?)
                    .map_err(read)?;
            let spectra: Vec<SeriesSpectrum> =
                serde_json::from_str(&modal(&state, &id, ModalPart::Spectra).await?)
                    .map_err(read)?;
            let d: Displacements =
                serde_json::from_str(&state.store.displacements(&id).await?).map_err(read)?;
            let (spec, pixel_size_mm) = layout(&state, &id).await?;
            uff::render(uff::Input {
                job: &id,
                nodes: &uff::Node::of_rois(&spec.rois),
                pixel_size_mm,
                displacements: &d,
                spectra: &spectra,
                report: &report,
            })
        }
        bundle::NAME => {
            let (spec, pixel_size_mm) = layout(&state, &id).await?;
            let displacements = state.store.displacements(&id).await?;
            let spectra = modal(&state, &id, ModalPart::Spectra).await?;
            let frequencies = modal(&state, &id, ModalPart::Frequencies).await?;
            let report = modal(&state, &id, ModalPart::Report).await?;
            let spec_job = id.clone();
            let zip = tokio::task::spawn_blocking(move || {
                let all = crate::report::exports(&crate::report::ExportSources {
                    job: &spec_job,
                    rois: &spec.rois,
                    pixel_size_mm,
                    displacements: &displacements,
                    spectra: &spectra,
                    frequencies: &frequencies,
                    report: &report,
                })?;
                all.into_iter()
                    .find(|(n, _)| *n == bundle::NAME)
                    .map(|(_, zip)| zip)
                    .ok_or_else(|| "the bundle was not made".to_owned())
            })
            .await
            .map_err(ApiError::internal)?
            .map_err(ApiError::internal)?;
            return Ok((
                [
                    (header::CONTENT_TYPE, "application/zip".to_owned()),
                    (
                        header::CONTENT_DISPOSITION,
                        format!("attachment; filename=\"{id}-{name}\""),
                    ),
                ],
                zip,
            )
                .into_response());
        }
        _ => {
            return Err(ApiError::new(
                StatusCode::NOT_FOUND,
                ErrorCode::ExportNotFound,
                format!(
                    "no export {name:?}; there are {}, {} and {}",
                    csv::NAMES.join(", "),
                    uff::NAME,
                    bundle::NAME
                ),
            ));
        }
    };
    let content_type = if name.ends_with(".csv") {
        "text/csv; charset=utf-8"
    } else {
        "text/plain; charset=utf-8"
    };
    Ok((
        [
            (header::CONTENT_TYPE, content_type.to_owned()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}-{name}\""),
            ),
        ],
        text,
    )
        .into_response())
}
