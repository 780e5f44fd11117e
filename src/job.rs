//! A job: the `JobSpec` of the HTTP contract, parsed once into a validated [`Job`] that
//! the pipeline trusts. Every rejection names the field it is about.

use std::collections::HashSet;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::modal::beam::{Beam, Section};
use crate::modal::shapes::OdsMethod;
use crate::modal::spectrum::SpectrumOptions;
use crate::modal::{self, CantileverModel, Direction, ModalSpec};
use crate::vision::pmm;
use crate::vision::track::particle_filter::FilterParams;
use crate::vision::track::pme::PmeOptions;
use crate::vision::track::template::TemplateOptions;
use crate::vision::track::threshold::ThresholdOptions;

/// The `filter` object as given: the tuning, and M where the object named it too (it is
/// `particles`' to set; a different value here is an error, not overwritten).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FilterGiven {
    pub params: FilterParams,
    pub particles: Option<usize>,
}

impl From<FilterParams> for FilterGiven {
    fn from(params: FilterParams) -> Self {
        Self {
            params,
            particles: None,
        }
    }
}

impl<'de> Deserialize<'de> for FilterGiven {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let object = serde_json::Map::<String, serde_json::Value>::deserialize(d)?;
        let particles = match object.get("particles") {
            None => None,
            Some(v) => Some(
                v.as_u64()
                    .and_then(|m| usize::try_from(m).ok())
                    .ok_or_else(|| D::Error::custom("filter.particles: an integer ≥ 0"))?,
            ),
        };
        let params =
            serde_json::from_value(serde_json::Value::Object(object)).map_err(D::Error::custom)?;
        Ok(Self { params, particles })
    }
}

impl Serialize for FilterGiven {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::Error;
        let mut v = serde_json::to_value(self.params).map_err(S::Error::custom)?;
        if self.particles.is_none()
            && let Some(o) = v.as_object_mut()
        {
            o.remove("particles");
        }
        v.serialize(s)
    }
}

/// A region of interest, in frame pixels (origin top-left).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct RoiSpec {
    pub name: String,
    pub x: i64,
    pub y: i64,
    pub width: i64,
    pub height: i64,
    /// The direction the modal analysis reads for this ROI ("x" or "y"); by default the
    /// one its edge pins down (the smaller mean uncertainty).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<Direction>,
}

/// A band to magnify (phase-based motion magnification).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BandSpec {
    pub low_hz: f64,
    pub high_hz: f64,
    pub alpha: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSeries {
    pub roi: String,
    #[serde(default)]
    pub dx: Option<Vec<f64>>,
    #[serde(default)]
    pub dy: Option<Vec<f64>>,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReferenceShape {
    #[serde(default)]
    pub frequency_hz: Option<f64>,
    pub shape: Vec<f64>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Reference {
    #[serde(default)]
    pub series: Vec<ReferenceSeries>,
    #[serde(default)]
    pub mode_shapes: Vec<ReferenceShape>,
    /// A cantilever whose analytic modes the ODS are compared with (MAC).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cantilever: Option<CantileverSpec>,
}

/// A clamped-free beam, as the paper's Table 2 describes one, and where the ROIs lie
/// along it: `positions_m`, or `positions_px` (from the clamp) with `metres_per_px`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CantileverSpec {
    pub length_m: f64,
    pub youngs_modulus_pa: f64,
    pub density_kg_m3: f64,
    pub section: Section,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub positions_m: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub positions_px: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metres_per_px: Option<f64>,
    /// Elements of the finite-element check (default 20, as in Table 2).
    #[serde(default = "default_elements")]
    pub elements: i64,
}

fn default_elements() -> i64 {
    20
}

/// What a lab station asks for.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// The sealed recording to analyse (absent for `hedpf run`, which reads a folder).
    #[serde(default)]
    pub recording_id: Option<String>,
    pub rois: Vec<RoiSpec>,
    #[serde(default = "default_method")]
    pub method: String,
    #[serde(default)]
    pub bands: Vec<BandSpec>,
    #[serde(default = "default_particles")]
    pub particles: i64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_edge_model")]
    pub edge_model: String,
    #[serde(default = "default_max_modes")]
    pub max_modes: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<Reference>,
    /// How operational deflection shapes are read from the spectra: "real" (phase
    /// aligned, the default) or "imag" (the paper's imaginary part).
    #[serde(default)]
    pub ods: OdsMethod,
    /// Window, detrending and zero padding of the spectra.
    #[serde(default)]
    pub spectrum: SpectrumOptions,
    /// Particle-filter tuning beyond `particles` (σ_RGB, process noise, ...); defaults suit
    /// the built-in edge model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub filter: Option<FilterGiven>,
    /// How `bands` are magnified: pyramid spacing and orientations, phase smoothing,
    /// attenuation of other frequencies, band-pass order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub magnification: Option<pmm::Options>,
    /// Which frames the magnified preview strips show (`GET /v1/jobs/{id}/magnified`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preview: Option<PreviewSpec>,
    /// `method: "pme"`: the Gabor kernel's wavelength and σ.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pme: Option<PmeOptions>,
    /// `method: "threshold"`: the thresholding rule and centroid weighting.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threshold: Option<ThresholdOptions>,
    /// `method: "template"`: the integer search radius.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub template: Option<TemplateOptions>,
}

/// Frames of the preview strips: `frames` frames from `start_frame`, `stride` apart. By
/// default 8 frames that span one period of each band's centre frequency, from the
/// middle of the recording (after the band-pass has settled).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, ToSchema, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct PreviewSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_frame: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stride: Option<i64>,
}

fn default_method() -> String {
    "hed-pf".into()
}
fn default_particles() -> i64 {
    5000
}
fn default_edge_model() -> String {
    "builtin".into()
}
fn default_max_modes() -> i64 {
    4
}

/// What the spec is checked against.
#[derive(Debug, Clone, Copy)]
pub struct Recording {
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub frame_count: usize,
}

#[derive(Debug, Clone, Copy)]
pub struct JobLimits {
    pub min_particles: usize,
    pub max_particles: usize,
    pub max_rois: usize,
    /// Smallest ROI side the method can work with, pixels.
    pub min_roi_side: u32,
    /// Most bands a job may magnify (each costs a pyramid per ROI and frame).
    pub max_bands: usize,
}

impl Default for JobLimits {
    fn default() -> Self {
        Self {
            min_particles: 100,
            max_particles: 100_000,
            max_rois: 256,
            min_roi_side: 8,
            max_bands: 8,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Method {
    HedPf,
    Pme(PmeOptions),
    Threshold(ThresholdOptions),
    Template(TemplateOptions),
}

impl Method {
    /// Whether the method tracks edge maps (HED-PF, thresholding) rather than gray crops.
    pub fn uses_edges(&self) -> bool {
        matches!(self, Method::HedPf | Method::Threshold(_))
    }

    /// Pixels the method reads around an ROI of this size beyond the edge model's
    /// padding: the Gabor kernel's half-width, or room for the template to move.
    pub fn extra_padding(&self, width: u32, height: u32) -> u32 {
        match self {
            Method::HedPf | Method::Threshold(_) => 0,
            Method::Pme(o) => (o.radius(width as usize).max(o.radius(height as usize)) + 1) as u32,
            Method::Template(o) => 2 * o.search_px as u32 + 3,
        }
    }
}

/// A validated ROI: inside the frame, at least the minimum size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Roi {
    pub name: String,
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

/// A validated band to magnify, with the frames its preview strip shows.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub low_hz: f64,
    pub high_hz: f64,
    pub alpha: f64,
    pub preview_frames: Vec<usize>,
}

/// A validated job.
#[derive(Debug, Clone)]
pub struct Job {
    pub rois: Vec<Roi>,
    /// Bands to magnify; each gives its own series beside the unmagnified ones.
    pub bands: Vec<Band>,
    pub magnification: pmm::Options,
    pub method: Method,
    pub filter: FilterParams,
    pub seed: u64,
    pub edge_model: String,
    pub fps: f64,
    pub frame_count: usize,
    pub modal: ModalSpec,
}

/// A spec field that is not acceptable, and why.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
#[error("{field}: {reason}")]
pub struct SpecError {
    pub field: String,
    pub reason: String,
}

fn reject(field: impl Into<String>, reason: impl Into<String>) -> SpecError {
    SpecError {
        field: field.into(),
        reason: reason.into(),
    }
}

impl Job {
    /// Checks `spec` against the recording, the known edge models and the limits.
    pub fn parse(
        spec: &JobSpec,
        recording: Recording,
        edge_model_known: impl Fn(&str) -> bool,
        limits: &JobLimits,
    ) -> Result<Job, SpecError> {
        let method = match spec.method.as_str() {
            "hed-pf" => Method::HedPf,
            "pme" => {
                let o = spec.pme.unwrap_or_default();
                if let Some(l) = o.wavelength_px
                    && !(l.is_finite() && (3.0..=256.0).contains(&l))
                {
                    return Err(reject("pme.wavelength_px", "must be 3 to 256 px"));
                }
                if let Some(s) = o.sigma_px
                    && !(s.is_finite() && (0.5..=64.0).contains(&s))
                {
                    return Err(reject("pme.sigma_px", "must be 0.5 to 64 px"));
                }
                Method::Pme(o)
            }
            "threshold" => Method::Threshold(spec.threshold.unwrap_or_default()),
            "template" => {
                let o = spec.template.unwrap_or_default();
                if !(1..=32).contains(&o.search_px) {
                    return Err(reject("template.search_px", "must be 1 to 32 px"));
                }
                Method::Template(o)
            }
            other => {
                return Err(reject(
                    "method",
                    format!("unknown method {other:?} (hed-pf, pme, threshold, template)"),
                ));
            }
        };
        for (name, given, used) in [
            ("pme", spec.pme.is_some(), matches!(method, Method::Pme(_))),
            (
                "threshold",
                spec.threshold.is_some(),
                matches!(method, Method::Threshold(_)),
            ),
            (
                "template",
                spec.template.is_some(),
                matches!(method, Method::Template(_)),
            ),
        ] {
            if given && !used {
                return Err(reject(
                    name,
                    format!(
                        "options for method {name:?}, but the job's method is {:?}",
                        spec.method
                    ),
                ));
            }
        }
        let nyquist = recording.fps / 2.0;
        for (i, b) in spec.bands.iter().enumerate() {
            let field = |f: &str| format!("bands[{i}].{f}");
            if !(b.low_hz > 0.0 && b.low_hz.is_finite()) {
                return Err(reject(field("low_hz"), "must be > 0"));
            }
            if !(b.high_hz > b.low_hz && b.high_hz < nyquist) {
                return Err(reject(
                    field("high_hz"),
                    format!(
                        "must lie between low_hz ({}) and half the frame rate ({nyquist} Hz)",
                        b.low_hz
                    ),
                ));
            }
            if !(b.alpha >= 0.0 && b.alpha.is_finite()) {
                return Err(reject(field("alpha"), "must be ≥ 0"));
            }
        }
        if spec.bands.len() > limits.max_bands {
            return Err(reject(
                "bands",
                format!("give at most {} bands", limits.max_bands),
            ));
        }
        let magnification = magnification_options(spec)?;
        let bands = spec
            .bands
            .iter()
            .map(|b| {
                Ok(Band {
                    low_hz: b.low_hz,
                    high_hz: b.high_hz,
                    alpha: b.alpha,
                    preview_frames: preview_frames(
                        spec.preview.unwrap_or_default(),
                        b,
                        recording.fps,
                        recording.frame_count,
                    )?,
                })
            })
            .collect::<Result<Vec<_>, SpecError>>()?;
        if spec.rois.is_empty() || spec.rois.len() > limits.max_rois {
            return Err(reject(
                "rois",
                format!("give 1 to {} ROIs", limits.max_rois),
            ));
        }
        let mut names = HashSet::new();
        let mut rois = Vec::with_capacity(spec.rois.len());
        for (i, r) in spec.rois.iter().enumerate() {
            let field = |f: &str| format!("rois[{i}].{f}");
            if r.name.trim().is_empty() {
                return Err(reject(field("name"), "must not be empty"));
            }
            if !names.insert(r.name.as_str()) {
                return Err(reject(
                    field("name"),
                    format!("{:?} is used by another ROI", r.name),
                ));
            }
            let min = limits.min_roi_side as i64;
            if r.width < min || r.height < min {
                return Err(reject(
                    field(if r.width < min { "width" } else { "height" }),
                    format!(
                        "ROI {:?} is {}×{}; the method needs at least {min}×{min} pixels",
                        r.name, r.width, r.height
                    ),
                ));
            }
            if r.x < 0
                || r.y < 0
                || r.x + r.width > recording.width as i64
                || r.y + r.height > recording.height as i64
            {
                return Err(reject(
                    field(if r.x < 0 || r.x + r.width > recording.width as i64 {
                        "x"
                    } else {
                        "y"
                    }),
                    format!(
                        "ROI {:?} ({}, {}, {}×{}) is not inside the {}×{} frame",
                        r.name, r.x, r.y, r.width, r.height, recording.width, recording.height
                    ),
                ));
            }
            rois.push(Roi {
                name: r.name.clone(),
                x: r.x as u32,
                y: r.y as u32,
                width: r.width as u32,
                height: r.height as u32,
            });
        }
        let particles = spec.particles;
        if particles < limits.min_particles as i64 || particles > limits.max_particles as i64 {
            return Err(reject(
                "particles",
                format!(
                    "{particles} is outside {}..={}",
                    limits.min_particles, limits.max_particles
                ),
            ));
        }
        if !edge_model_known(&spec.edge_model) {
            return Err(reject(
                "edge_model",
                format!("no edge model named {:?} is registered", spec.edge_model),
            ));
        }
        if recording.frame_count < 2 {
            return Err(reject(
                "recording_id",
                "the recording needs at least 2 frames",
            ));
        }
        let given = spec.filter.unwrap_or_default();
        if let Some(m) = given.particles
            && m as i64 != particles
        {
            return Err(reject(
                "filter.particles",
                format!(
                    "{m} differs from particles ({particles}, 5000 when absent): M is set once, by particles; leave filter.particles out"
                ),
            ));
        }
        let mut filter = given.params;
        filter.particles = particles as usize;
        check_filter(&filter)?;
        let modal = modal_spec(spec)?;
        // What only the recording can tell: one reference value per frame.
        let series = spec.reference.iter().flat_map(|r| r.series.iter());
        for (i, s) in series.enumerate() {
            for (dir, values) in [("dx", &s.dx), ("dy", &s.dy)] {
                if let Some(v) = values
                    && v.len() != recording.frame_count
                {
                    return Err(reject(
                        format!("reference.series[{i}].{dir}"),
                        format!(
                            "has {} values; the recording has {} frames",
                            v.len(),
                            recording.frame_count
                        ),
                    ));
                }
            }
        }
        Ok(Job {
            rois,
            bands,
            magnification,
            method,
            filter,
            seed: spec.seed,
            edge_model: spec.edge_model.clone(),
            fps: recording.fps,
            frame_count: recording.frame_count,
            modal,
        })
    }
}

/// The particle filter's tuning, each value in its range.
fn check_filter(f: &FilterParams) -> Result<(), SpecError> {
    let within = |name: &str, v: f32, lo: f32, hi: f32, open_lo: bool| {
        let above = if open_lo { v > lo } else { v >= lo };
        if v.is_finite() && above && v <= hi {
            Ok(())
        } else {
            let bracket = if open_lo { "(" } else { "[" };
            Err(reject(
                format!("filter.{name}"),
                format!("{v} is outside {bracket}{lo}, {hi}]"),
            ))
        }
    };
    within("target", f.target, 0.0, 255.0, false)?;
    within("mu", f.mu, -255.0, 255.0, false)?;
    within("sigma_rgb", f.sigma_rgb, 0.0, 1000.0, true)?;
    if let Some(p) = f.position_noise_px {
        within("position_noise_px", p, 0.0, 100.0, false)?;
    }
    within("velocity_noise_px", f.velocity_noise_px, 0.0, 100.0, false)?;
    within("resample_below", f.resample_below, 0.0, 1.0, false)?;
    within("along_edge_pull", f.along_edge_pull, 0.0, 1.0, false)?;
    within("edge_sigma_px", f.edge_sigma_px, 0.0, 10.0, true)?;
    if !(1..=32).contains(&f.window_px) {
        return Err(reject(
            "filter.window_px",
            format!("{} is outside 1..=32", f.window_px),
        ));
    }
    Ok(())
}

/// The `magnification` options, checked.
fn magnification_options(spec: &JobSpec) -> Result<pmm::Options, SpecError> {
    let o = spec.magnification.unwrap_or_default();
    let field = |f: &str| format!("magnification.{f}");
    if ![4, 8].contains(&o.orientations) {
        return Err(reject(field("orientations"), "must be 4 or 8"));
    }
    if let Some(l) = o.levels
        && !(1..=12).contains(&l)
    {
        return Err(reject(field("levels"), "must be 1 to 12"));
    }
    if !(o.sigma.is_finite() && (0.0..=16.0).contains(&o.sigma)) {
        return Err(reject(field("sigma"), "must be 0 to 16 px"));
    }
    if !(1..=8).contains(&o.filter_order) {
        return Err(reject(field("filter_order"), "must be 1 to 8"));
    }
    if !(o.min_wavelength_px.is_finite() && (0.0..=4096.0).contains(&o.min_wavelength_px)) {
        return Err(reject(field("min_wavelength_px"), "must be 0 to 4096 px"));
    }
    Ok(o)
}

/// The frames a band's preview strip shows, checked against the recording.
fn preview_frames(
    p: PreviewSpec,
    band: &BandSpec,
    fps: f64,
    frame_count: usize,
) -> Result<Vec<usize>, SpecError> {
    let mut count = p.frames.unwrap_or(8);
    if !(1..=32).contains(&count) {
        return Err(reject("preview.frames", "must be 1 to 32"));
    }
    let centre = (band.low_hz * band.high_hz).sqrt();
    let stride = match p.stride {
        Some(s) if s >= 1 => s,
        Some(_) => return Err(reject("preview.stride", "must be ≥ 1")),
        None => ((fps / (centre * count as f64)).round() as i64).max(1),
    };
    let n = frame_count as i64;
    if p.frames.is_none() {
        // A short recording gets a shorter strip.
        count = count.min((n - 1) / stride + 1);
    }
    let span = (count - 1) * stride;
    let start = match p.start_frame {
        Some(s) if s >= 0 && s + span < n => s,
        Some(s) => {
            return Err(reject(
                "preview.start_frame",
                format!("{s} + {span} (frames × stride) is not inside the recording's {n} frames"),
            ));
        }
        None if span < n => (n / 2).min(n - 1 - span),
        None => {
            return Err(reject(
                "preview.frames",
                format!("{count} frames {stride} apart do not fit the recording's {n} frames"),
            ));
        }
    };
    Ok((0..count).map(|k| (start + k * stride) as usize).collect())
}

/// The modal stage's part of a job, checked: what it reads from `spec` alone (the
/// recording's checks are [`Job::parse`]'s), so stored specs can be analysed again.
pub fn modal_spec(spec: &JobSpec) -> Result<ModalSpec, SpecError> {
    if !(1..=64).contains(&spec.max_modes) {
        return Err(reject("max_modes", "must be 1 to 64"));
    }
    let options = spec.spectrum;
    if ![1, 2, 4, 8, 16].contains(&options.zero_pad) {
        return Err(reject("spectrum.zero_pad", "must be 1, 2, 4, 8 or 16"));
    }
    let reference = spec.reference.clone().unwrap_or_default();
    let mut reference_series = Vec::new();
    for (i, s) in reference.series.iter().enumerate() {
        if !spec.rois.iter().any(|r| r.name == s.roi) {
            return Err(reject(
                format!("reference.series[{i}].roi"),
                format!("no ROI named {:?}", s.roi),
            ));
        }
        for (dir, values) in [(Direction::X, &s.dx), (Direction::Y, &s.dy)] {
            if let Some(v) = values {
                if v.iter().any(|x| !x.is_finite()) {
                    let name = if dir == Direction::X { "dx" } else { "dy" };
                    return Err(reject(
                        format!("reference.series[{i}].{name}"),
                        "values must be finite numbers",
                    ));
                }
                reference_series.push(modal::ReferenceSeries {
                    roi: s.roi.clone(),
                    direction: dir,
                    values: v.clone(),
                });
            }
        }
    }
    for (i, s) in reference.mode_shapes.iter().enumerate() {
        if s.shape.len() != spec.rois.len() {
            return Err(reject(
                format!("reference.mode_shapes[{i}].shape"),
                format!("has {} values for {} ROIs", s.shape.len(), spec.rois.len()),
            ));
        }
        if s.shape.iter().any(|x| !x.is_finite()) || s.shape.iter().all(|x| *x == 0.0) {
            return Err(reject(
                format!("reference.mode_shapes[{i}].shape"),
                "must be finite numbers, not all zero",
            ));
        }
    }
    let cantilever = match &reference.cantilever {
        None => None,
        Some(c) => Some(cantilever_model(c, spec.rois.len())?),
    };
    Ok(ModalSpec {
        rois: spec.rois.iter().map(|r| r.name.clone()).collect(),
        directions: spec.rois.iter().map(|r| r.direction).collect(),
        bands: spec.bands.iter().map(|b| (b.low_hz, b.high_hz)).collect(),
        max_modes: spec.max_modes as usize,
        ods: spec.ods,
        spectrum: options,
        reference_series,
        reference_shapes: reference.mode_shapes,
        cantilever,
    })
}

fn cantilever_model(c: &CantileverSpec, rois: usize) -> Result<CantileverModel, SpecError> {
    let field = |f: &str| format!("reference.cantilever.{f}");
    for (name, v) in [
        ("length_m", c.length_m),
        ("youngs_modulus_pa", c.youngs_modulus_pa),
        ("density_kg_m3", c.density_kg_m3),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(reject(field(name), "must be > 0"));
        }
    }
    let (area_m2, second_moment_m4) = c
        .section
        .properties()
        .map_err(|reason| reject(field("section"), reason))?;
    let positions_m: Vec<f64> = match (&c.positions_m, &c.positions_px, c.metres_per_px) {
        (Some(m), None, None) => m.clone(),
        (None, Some(px), Some(scale)) if scale.is_finite() && scale > 0.0 => {
            px.iter().map(|p| p * scale).collect()
        }
        (None, Some(_), _) => {
            return Err(reject(
                field("metres_per_px"),
                "must be > 0 with positions_px",
            ));
        }
        _ => {
            return Err(reject(
                field("positions_m"),
                "give positions_m, or positions_px with metres_per_px",
            ));
        }
    };
    let name = if c.positions_m.is_some() {
        "positions_m"
    } else {
        "positions_px"
    };
    if positions_m.len() != rois {
        return Err(reject(
            field(name),
            format!("has {} positions for {rois} ROIs", positions_m.len()),
        ));
    }
    if positions_m
        .iter()
        .any(|x| !(x.is_finite() && (0.0..=c.length_m).contains(x)))
    {
        return Err(reject(
            field(name),
            format!(
                "every position must lie on the beam, 0 to {} m from the clamp",
                c.length_m
            ),
        ));
    }
    if !(1..=200).contains(&c.elements) {
        return Err(reject(field("elements"), "must be 1 to 200"));
    }
    Ok(CantileverModel {
        beam: Beam {
            length_m: c.length_m,
            youngs_modulus_pa: c.youngs_modulus_pa,
            density_kg_m3: c.density_kg_m3,
            area_m2,
            second_moment_m4,
        },
        positions_m,
        elements: c.elements as usize,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> JobSpec {
        serde_json::from_value(serde_json::json!({
            "rois": [{ "name": "a", "x": 10, "y": 10, "width": 40, "height": 40 }]
        }))
        .unwrap()
    }

    fn rec() -> Recording {
        Recording {
            width: 100,
            height: 80,
            fps: 100.0,
            frame_count: 50,
        }
    }

    fn parse(s: &JobSpec) -> Result<Job, SpecError> {
        Job::parse(s, rec(), |m| m == "builtin", &JobLimits::default())
    }

    #[test]
    fn every_method_of_the_contract_parses_with_its_options() {
        for (name, want) in [
            ("hed-pf", Method::HedPf),
            ("pme", Method::Pme(PmeOptions::default())),
            ("threshold", Method::Threshold(ThresholdOptions::default())),
            ("template", Method::Template(TemplateOptions::default())),
        ] {
            let mut s = spec();
            s.method = name.into();
            assert_eq!(parse(&s).unwrap().method, want, "{name}");
        }
        // The template's room to move is padding around the ROI.
        assert_eq!(
            Method::Template(TemplateOptions::default()).extra_padding(40, 40),
            15
        );
    }

    #[test]
    fn defaults_follow_the_contract() {
        let job = parse(&spec()).unwrap();
        assert_eq!(job.method, Method::HedPf);
        assert_eq!(job.filter.particles, 5000);
        assert_eq!(job.edge_model, "builtin");
        assert_eq!(job.modal.max_modes, 4);
        assert_eq!(job.seed, 0);
    }

    #[test]
    fn m_is_set_once_and_a_stored_spec_reads_back_as_it_was_given() {
        let with = |filter: serde_json::Value| -> JobSpec {
            serde_json::from_value(serde_json::json!({
                "rois": [{ "name": "a", "x": 10, "y": 10, "width": 40, "height": 40 }],
                "particles": 2000,
                "filter": filter,
            }))
            .unwrap()
        };
        // The same M in both places is the same value given twice: accepted.
        let same = with(serde_json::json!({ "particles": 2000, "sigma_rgb": 50.0 }));
        let job = parse(&same).unwrap();
        assert_eq!((job.filter.particles, job.filter.sigma_rgb), (2000, 50.0));
        // Another is an error naming the field, not a silent choice of one.
        let other = with(serde_json::json!({ "particles": 9000 }));
        assert_eq!(parse(&other).unwrap_err().field, "filter.particles");
        // The stored form (the spec serialised) parses to the same spec, and names M in
        // `filter` only where the request did.
        for spec in [same, with(serde_json::json!({ "reading": "map" }))] {
            let text = serde_json::to_string(&spec).unwrap();
            let back: JobSpec = serde_json::from_str(&text).unwrap();
            assert_eq!(back.filter, spec.filter);
            let stored: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!(
                stored["filter"].get("particles").is_some(),
                spec.filter.unwrap().particles.is_some(),
                "{text}"
            );
        }
        // A filter field of the wrong kind is still refused when deserialising.
        let bad: Result<JobSpec, _> = serde_json::from_value(serde_json::json!({
            "rois": [], "filter": { "nope": 1 }
        }));
        assert!(bad.unwrap_err().to_string().contains("nope"));
    }

    #[test]
    fn a_band_preview_spans_one_period_of_its_centre_from_mid_recording() {
        let mut s = spec();
        // Centre √(4·9) = 6 Hz at 100 fps: 16.7 frames a period, 8 frames 2 apart.
        s.bands = band(4.0, 9.0, 10.0);
        let job = parse(&s).unwrap();
        assert_eq!(
            job.bands[0].preview_frames,
            vec![25, 27, 29, 31, 33, 35, 37, 39]
        );
        assert_eq!(job.magnification, pmm::Options::default());
        s.preview = Some(PreviewSpec {
            start_frame: Some(0),
            frames: Some(3),
            stride: Some(1),
        });
        assert_eq!(parse(&s).unwrap().bands[0].preview_frames, vec![0, 1, 2]);
    }

    type Change = Box<dyn Fn(&mut JobSpec)>;

    fn band(low_hz: f64, high_hz: f64, alpha: f64) -> Vec<BandSpec> {
        vec![BandSpec {
            low_hz,
            high_hz,
            alpha,
        }]
    }

    /// The Table 2 beam with `changes` merged in.
    fn cantilever(changes: serde_json::Value) -> Reference {
        let mut c = serde_json::json!({
            "length_m": 1.32, "youngs_modulus_pa": 69e9, "density_kg_m3": 2700.0,
            "section": { "shape": "tube", "width_m": 0.05, "height_m": 0.025, "wall_m": 0.003 }
        });
        for (k, v) in changes.as_object().unwrap() {
            c[k] = v.clone();
        }
        serde_json::from_value(serde_json::json!({ "cantilever": c })).unwrap()
    }

    #[test]
    fn a_cantilever_reference_gives_the_modal_stage_its_beam() {
        let mut s = spec();
        s.reference = Some(cantilever(
            serde_json::json!({ "positions_px": [660.0], "metres_per_px": 1e-3 }),
        ));
        let job = parse(&s).unwrap();
        let c = job.modal.cantilever.unwrap();
        assert_eq!(c.positions_m, vec![0.66]);
        assert_eq!(c.elements, 20);
        assert_eq!(c.beam, Beam::table2());
    }

    #[test]
    fn each_bad_field_is_named() {
        let cases: Vec<(Change, &str)> = vec![
            (Box::new(|s| s.rois[0].x = 70), "rois[0].x"),
            (Box::new(|s| s.rois[0].y = -1), "rois[0].y"),
            (Box::new(|s| s.rois[0].width = 4), "rois[0].width"),
            (Box::new(|s| s.rois[0].name = String::new()), "rois[0].name"),
            (Box::new(|s| s.rois.clear()), "rois"),
            (Box::new(|s| s.method = "optical-flow".into()), "method"),
            (Box::new(|s| s.particles = 10), "particles"),
            (Box::new(|s| s.particles = 10_000_000), "particles"),
            (Box::new(|s| s.edge_model = "nope".into()), "edge_model"),
            (Box::new(|s| s.max_modes = 0), "max_modes"),
            (
                Box::new(|s| s.bands = vec![band(1.0, 2.0, 5.0)[0].clone(); 9]),
                "bands",
            ),
            (
                Box::new(|s| {
                    s.bands = band(1.0, 2.0, 5.0);
                    s.magnification = Some(pmm::Options {
                        filter_order: 0,
                        ..pmm::Options::default()
                    })
                }),
                "magnification.filter_order",
            ),
            (
                Box::new(|s| {
                    s.filter = Some(FilterGiven {
                        params: FilterParams::default(),
                        particles: Some(2000),
                    })
                }),
                "filter.particles",
            ),
            (
                Box::new(|s| {
                    s.filter = Some(
                        FilterParams {
                            resample_below: 2.0,
                            ..FilterParams::default()
                        }
                        .into(),
                    )
                }),
                "filter.resample_below",
            ),
            (
                Box::new(|s| {
                    s.filter = Some(
                        FilterParams {
                            along_edge_pull: f32::NAN,
                            ..FilterParams::default()
                        }
                        .into(),
                    )
                }),
                "filter.along_edge_pull",
            ),
            (
                Box::new(|s| {
                    s.bands = band(1.0, 2.0, 5.0);
                    s.magnification = Some(pmm::Options {
                        min_wavelength_px: f64::NAN,
                        ..pmm::Options::default()
                    })
                }),
                "magnification.min_wavelength_px",
            ),
            (
                Box::new(|s| {
                    s.method = "pme".into();
                    s.pme = Some(PmeOptions {
                        wavelength_px: Some(1.0),
                        sigma_px: None,
                        ..PmeOptions::default()
                    })
                }),
                "pme.wavelength_px",
            ),
            (
                Box::new(|s| {
                    s.method = "template".into();
                    s.template = Some(TemplateOptions { search_px: 0 })
                }),
                "template.search_px",
            ),
            (
                Box::new(|s| s.template = Some(TemplateOptions::default())),
                "template",
            ),
            (
                Box::new(|s| {
                    s.bands = band(1.0, 2.0, 5.0);
                    s.magnification = Some(pmm::Options {
                        sigma: -1.0,
                        ..pmm::Options::default()
                    })
                }),
                "magnification.sigma",
            ),
            (
                Box::new(|s| {
                    s.bands = band(1.0, 2.0, 5.0);
                    s.preview = Some(PreviewSpec {
                        frames: Some(40),
                        ..PreviewSpec::default()
                    })
                }),
                "preview.frames",
            ),
            (
                Box::new(|s| s.bands = band(0.0, 2.0, 5.0)),
                "bands[0].low_hz",
            ),
            (
                Box::new(|s| s.bands = band(3.0, 2.0, 5.0)),
                "bands[0].high_hz",
            ),
            // At 100 fps nothing at or above 50 Hz can be seen.
            (
                Box::new(|s| s.bands = band(3.0, 50.0, 5.0)),
                "bands[0].high_hz",
            ),
            (
                Box::new(|s| s.bands = band(3.0, 4.0, -1.0)),
                "bands[0].alpha",
            ),
            (
                Box::new(|s| {
                    let r = s.rois[0].clone();
                    s.rois.push(r)
                }),
                "rois[1].name",
            ),
            (
                Box::new(|s| {
                    s.reference = Some(Reference {
                        series: vec![ReferenceSeries {
                            roi: "a".into(),
                            dx: Some(vec![0.0; 3]),
                            dy: None,
                        }],
                        mode_shapes: vec![],
                        cantilever: None,
                    })
                }),
                "reference.series[0].dx",
            ),
            (Box::new(|s| s.spectrum.zero_pad = 3), "spectrum.zero_pad"),
            (
                Box::new(|s| {
                    s.reference = Some(cantilever(serde_json::json!({ "positions_m": [0.1, 0.2] })))
                }),
                "reference.cantilever.positions_m",
            ),
            (
                Box::new(|s| {
                    s.reference = Some(cantilever(serde_json::json!({ "positions_m": [2.0] })))
                }),
                "reference.cantilever.positions_m",
            ),
            (
                Box::new(|s| {
                    s.reference = Some(cantilever(serde_json::json!({ "positions_px": [10.0] })))
                }),
                "reference.cantilever.metres_per_px",
            ),
            (
                Box::new(|s| {
                    s.reference = Some(cantilever(serde_json::json!({
                        "positions_m": [0.5],
                        "section": { "shape": "rectangle", "width_m": 0.02, "height_m": -1.0 }
                    })))
                }),
                "reference.cantilever.section",
            ),
            (
                Box::new(|s| {
                    s.reference = Some(cantilever(
                        serde_json::json!({ "positions_m": [0.5], "elements": 0 }),
                    ))
                }),
                "reference.cantilever.elements",
            ),
        ];
        for (change, field) in cases {
            let mut s = spec();
            change(&mut s);
            assert_eq!(parse(&s).unwrap_err().field, field);
        }
    }
}
