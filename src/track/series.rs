//! A tracked ROI's displacement series, as served by `GET /v1/jobs/{id}/displacements`,
//! and the image axes they run along: what the track stage hands to the modal stage.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::quality::Assessment;
use crate::magnify::MagnificationReport;

/// An axis of the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    X,
    Y,
}

impl Direction {
    /// `"x"` or `"y"`, as the documents spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Direction::X => "x",
            Direction::Y => "y",
        }
    }

    /// The series' displacements along this axis.
    pub fn of(self, s: &Series) -> &[f64] {
        match self {
            Direction::X => &s.dx,
            Direction::Y => &s.dy,
        }
    }

    /// The standard errors of the series' displacements along this axis.
    pub fn std_of(self, s: &Series) -> &[f64] {
        match self {
            Direction::X => &s.std_x,
            Direction::Y => &s.std_y,
        }
    }
}

/// One ROI's series, as served by `GET /v1/jobs/{id}/displacements`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct Series {
    pub roi: String,
    /// Index into the job's bands; null when unmagnified.
    pub band: Option<u32>,
    /// Displacement from the first frame's estimate, px, one per frame.
    pub dx: Vec<f64>,
    pub dy: Vec<f64>,
    /// Standard error of each estimate: for HED-PF the cloud's weighted standard
    /// deviation (eq. 24) over √ESS; for the baselines their own (PME: the phase fit's
    /// residual; thresholding: the edge pixels' spread over √lines; template: the
    /// Gauss–Newton covariance).
    pub std_x: Vec<f64>,
    pub std_y: Vec<f64>,
    /// HED-PF: the cloud's weighted standard deviation itself (eq. 24), px.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub spread_x: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub spread_y: Vec<f64>,
    /// HED-PF: effective sample size of the cloud, per frame.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ess: Vec<f64>,
    /// Template matching: the ZNCC of each frame's final match (1 = perfect).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub quality: Vec<f64>,
    /// Thresholding: per frame, the lines across the edge with no edge pixel (the pixel
    /// dropouts of the paper's Fig. 6(b)).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dropouts: Vec<u32>,
    /// How far this series can be trusted: its quality record and verdict.
    #[serde(default)]
    pub assessment: Assessment,
}

/// What every displacement, standard error and spectrum amplitude is measured in.
pub const UNITS: &str = "px";

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct Displacements {
    pub fps: f64,
    pub units: String,
    pub series: Vec<Series>,
    /// Per magnified band and ROI, what each pyramid level carried (absent without bands).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub magnification: Vec<MagnificationReport>,
}
