//! A job: the `JobSpec` of the HTTP contract, parsed once into a validated [`Job`] that
//! the pipeline trusts. Every rejection names the field it is about.

use std::collections::HashSet;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::vision::track::particle_filter::FilterParams;

/// A region of interest, in frame pixels (origin top-left).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct RoiSpec {
    pub name: String,
    pub x: i64,
    pub y: i64,
    pub width: i64,
    pub height: i64,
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
    /// Particle-filter tuning beyond `particles` (σ_RGB, process noise, ...); defaults suit
    /// the built-in edge model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub filter: Option<FilterParams>,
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
}

impl Default for JobLimits {
    fn default() -> Self {
        Self {
            min_particles: 100,
            max_particles: 100_000,
            max_rois: 256,
            min_roi_side: 8,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Method {
    HedPf,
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

/// A validated job.
#[derive(Debug, Clone)]
pub struct Job {
    pub rois: Vec<Roi>,
    pub method: Method,
    pub filter: FilterParams,
    pub seed: u64,
    pub edge_model: String,
    pub max_modes: usize,
    pub fps: f64,
    pub frame_count: usize,
    pub reference: Reference,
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
            "pme" | "threshold" | "template" => {
                return Err(reject(
                    "method",
                    format!(
                        "{:?} is part of the API but not available in this version; use \"hed-pf\"",
                        spec.method
                    ),
                ));
            }
            other => {
                return Err(reject(
                    "method",
                    format!("unknown method {other:?} (hed-pf, pme, threshold, template)"),
                ));
            }
        };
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
        if !spec.bands.is_empty() {
            return Err(reject(
                "bands",
                "motion magnification is not available in this version; omit bands or send []",
            ));
        }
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
        if !(1..=64).contains(&spec.max_modes) {
            return Err(reject("max_modes", "must be 1 to 64"));
        }
        if recording.frame_count < 2 {
            return Err(reject(
                "recording_id",
                "the recording needs at least 2 frames",
            ));
        }
        let mut filter = spec.filter.unwrap_or_default();
        filter.particles = particles as usize;
        if !(filter.sigma_rgb > 0.0 && filter.sigma_rgb.is_finite()) {
            return Err(reject("filter.sigma_rgb", "must be > 0"));
        }
        if !(filter.position_noise_px >= 0.0 && filter.velocity_noise_px >= 0.0) {
            return Err(reject("filter", "process noise must be ≥ 0"));
        }
        let reference = spec.reference.clone().unwrap_or_default();
        for (i, s) in reference.series.iter().enumerate() {
            if !names.contains(s.roi.as_str()) {
                return Err(reject(
                    format!("reference.series[{i}].roi"),
                    format!("no ROI named {:?}", s.roi),
                ));
            }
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
        for (i, s) in reference.mode_shapes.iter().enumerate() {
            if s.shape.len() != rois.len() {
                return Err(reject(
                    format!("reference.mode_shapes[{i}].shape"),
                    format!("has {} values for {} ROIs", s.shape.len(), rois.len()),
                ));
            }
        }
        Ok(Job {
            rois,
            method,
            filter,
            seed: spec.seed,
            edge_model: spec.edge_model.clone(),
            max_modes: spec.max_modes as usize,
            fps: recording.fps,
            frame_count: recording.frame_count,
            reference,
        })
    }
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
    fn defaults_follow_the_contract() {
        let job = parse(&spec()).unwrap();
        assert_eq!(job.method, Method::HedPf);
        assert_eq!(job.filter.particles, 5000);
        assert_eq!(job.edge_model, "builtin");
        assert_eq!(job.max_modes, 4);
        assert_eq!(job.seed, 0);
    }

    type Change = Box<dyn Fn(&mut JobSpec)>;

    fn band(low_hz: f64, high_hz: f64, alpha: f64) -> Vec<BandSpec> {
        vec![BandSpec {
            low_hz,
            high_hz,
            alpha,
        }]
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
                Box::new(|s| {
                    s.bands = vec![BandSpec {
                        low_hz: 1.0,
                        high_hz: 2.0,
                        alpha: 5.0,
                    }]
                }),
                "bands",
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
                    })
                }),
                "reference.series[0].dx",
            ),
        ];
        for (change, field) in cases {
            let mut s = spec();
            change(&mut s);
            assert_eq!(parse(&s).unwrap_err().field, field);
        }
    }
}
