//! Trackers: from a sequence of one ROI's crops (and edge maps) to a displacement series.
//! HED-PF is the method; phase motion estimation, edge thresholding and template
//! matching are the paper's baselines, behind the same [`Tracker`].

pub mod particle_filter;
pub mod pme;
pub mod template;
pub mod threshold;

use particle_filter::{EdgeView, ParticleFilter};

/// One ROI's gray crop (0–255), with the ROI's top-left corner in it.
pub struct GrayView<'a> {
    pub data: &'a [f32],
    pub width: usize,
    pub height: usize,
    pub roi_x: usize,
    pub roi_y: usize,
}

/// One frame's estimate, whatever the method: the position (ROI pixels, any fixed
/// origin), its standard error, and what else the method knows.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Measurement {
    pub x: f64,
    pub y: f64,
    pub std_x: f64,
    pub std_y: f64,
    /// HED-PF: the cloud's spread (eq. 24) and effective sample size.
    pub spread: Option<(f64, f64)>,
    pub ess: Option<f64>,
    /// Template matching: the ZNCC of the final match.
    pub quality: Option<f64>,
    /// Thresholding: lines across the edge with no edge pixel.
    pub dropouts: Option<u32>,
}

pub enum Tracker {
    HedPf(ParticleFilter),
    Pme(pme::Pme),
    Threshold(threshold::Threshold),
    Template(template::Template),
}

impl Tracker {
    /// One frame. `edges` must be given for the edge-based methods (see
    /// [`crate::job::Method::uses_edges`]).
    pub fn step(&mut self, gray: &GrayView<'_>, edges: Option<&EdgeView<'_>>) -> Measurement {
        let edges = || edges.expect("an edge-based method is given edge maps");
        match self {
            Tracker::HedPf(f) => {
                let e = f.step(edges());
                Measurement {
                    x: e.x,
                    y: e.y,
                    std_x: e.std_x(),
                    std_y: e.std_y(),
                    spread: Some((e.spread_x, e.spread_y)),
                    ess: Some(e.ess),
                    ..Measurement::default()
                }
            }
            Tracker::Threshold(t) => t.step(edges()),
            Tracker::Pme(p) => p.step(gray),
            Tracker::Template(t) => t.step(gray),
        }
    }
}
