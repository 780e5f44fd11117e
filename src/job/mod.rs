//! A job: the `JobSpec` of the HTTP contract, parsed once into a validated [`Job`] that
//! the pipeline trusts. Every rejection names the field it is about.

use std::collections::HashSet;

use serde::{Deserialize, Serialize};

use crate::ingest::RecordingInfo;
use crate::magnify;
use crate::modal::ModalSpec;
use crate::track::particle_filter::FilterParams;
use crate::track::pme::PmeOptions;
use crate::track::template::TemplateOptions;
use crate::track::threshold::ThresholdOptions;

mod modal_spec;
mod spec;

pub use modal_spec::modal_spec;
pub use spec::*;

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
    pub magnification: magnify::Options,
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
        recording: RecordingInfo,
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
fn magnification_options(spec: &JobSpec) -> Result<magnify::Options, SpecError> {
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

#[cfg(test)]
mod tests;
