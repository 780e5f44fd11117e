//! The `JobSpec` of the HTTP contract as a lab station sends it: every member, its
//! defaults, and its schema.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::magnify;
use crate::modal::ReferenceShape;
use crate::modal::beam::Section;
use crate::modal::shapes::OdsMethod;
use crate::modal::spectrum::SpectrumOptions;
use crate::track::Direction;
use crate::track::particle_filter::FilterParams;
use crate::track::pme::PmeOptions;
use crate::track::template::TemplateOptions;
use crate::track::threshold::ThresholdOptions;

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
    pub magnification: Option<magnify::Options>,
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
