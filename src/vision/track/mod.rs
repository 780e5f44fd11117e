//! Trackers: from a sequence of one ROI's crops (and edge maps) to a displacement series.
//! HED-PF is the method; phase motion estimation, edge thresholding and template
//! matching are the paper's baselines, behind the same [`Tracker`].

pub mod particle_filter;
pub mod pme;
pub mod subpixel;
pub mod template;
pub mod threshold;

use std::sync::Arc;

use crate::rng::{NormalTable, Stream};
use particle_filter::{EdgeView, FilterParams, ParticleFilter, Reading};
use subpixel::{Across, EdgeReading};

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

/// HED-PF: the particle filter and what its likelihood reads.
pub struct HedPf {
    filter: ParticleFilter,
    params: FilterParams,
    width: usize,
    height: usize,
    reading: ReadingState,
}

/// The sub-pixel reading is set up on the first frame; an ROI where it finds no edge to
/// read (see [`subpixel::Unreadable`]) is tracked on the map.
enum ReadingState {
    Pending,
    Subpixel(Box<EdgeReading>),
    Map,
}

impl HedPf {
    /// A filter over a `width` × `height` ROI. Magnified crops are read on the map
    /// whatever `params.reading` says: magnification's ghosts are no step between two
    /// levels, and α·δ may be many pixels a frame.
    pub fn new(
        params: FilterParams,
        width: usize,
        height: usize,
        stream: Stream,
        normals: Arc<NormalTable>,
        magnified: bool,
    ) -> Self {
        let params = if magnified {
            FilterParams {
                reading: Reading::Map,
                ..params
            }
        } else {
            params
        };
        Self {
            filter: ParticleFilter::new(params, width, height, stream, normals),
            params,
            width,
            height,
            reading: match params.reading {
                Reading::Subpixel => ReadingState::Pending,
                Reading::Map => ReadingState::Map,
            },
        }
    }

    fn step(&mut self, gray: &GrayView<'_>, map: &EdgeView<'_>) -> Measurement {
        if let ReadingState::Pending = self.reading {
            self.reading = match EdgeReading::new(gray, map, self.width, self.height, &self.params)
            {
                Ok(r) => ReadingState::Subpixel(Box::new(r)),
                Err(_) => ReadingState::Map,
            };
        }
        let (e, located) = match &mut self.reading {
            ReadingState::Subpixel(r) => {
                let across = r.across();
                let (located, field) = r.read(gray);
                (self.filter.step(&field), Some((across, located)))
            }
            _ => (self.filter.step(map), None),
        };
        let (mut std_x, mut std_y) = (e.std_x(), e.std_y());
        // The reading's own error (the lines' scatter about the fit) adds to the filter's
        // Monte Carlo error across the edge.
        if let Some((across, l)) = located {
            let add = |s: f64| (s * s + l.std_err * l.std_err).sqrt();
            match across {
                Across::Y => std_y = add(std_y),
                Across::X => std_x = add(std_x),
            }
        }
        Measurement {
            x: e.x,
            y: e.y,
            std_x,
            std_y,
            spread: Some((e.spread_x, e.spread_y)),
            ess: Some(e.ess),
            ..Measurement::default()
        }
    }
}

pub enum Tracker {
    HedPf(Box<HedPf>),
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
            Tracker::HedPf(f) => f.step(gray, edges()),
            Tracker::Threshold(t) => t.step(edges()),
            Tracker::Pme(p) => p.step(gray),
            Tracker::Template(t) => t.step(gray),
        }
    }
}
