//! Trackers: from a sequence of one ROI's crops (and edge maps) to a displacement series.
//! HED-PF is the method; phase motion estimation, edge thresholding and template
//! matching are the paper's baselines, behind the same [`Tracker`].

pub mod particle_filter;
pub mod pme;
pub mod quality;
pub mod ridge;
pub mod series;
pub mod subpixel;
pub mod template;
pub mod threshold;

use std::sync::Arc;

use crate::rng::{NormalTable, Stream};
use particle_filter::{EdgeView, FilterParams, MAP_POSITION_NOISE_PX, ParticleFilter, Reading};
use ridge::RidgeReading;
use subpixel::{Across, EdgeReading, Setup, Unreadable};

pub use series::{Direction, Displacements, Series, UNITS};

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
    /// HED-PF's sub-pixel reading: the lines that counted in this frame's fit (0 when
    /// the edge was lost: too few lines, the last position held), and the lines' robust
    /// scale about it (px).
    pub lines_used: Option<u32>,
    pub residual: Option<f64>,
}

/// HED-PF: the particle filter and what its likelihood reads.
pub struct HedPf {
    filter: ParticleFilter,
    /// The axis across the edge, when the job says which direction the ROI measures.
    given: Option<Across>,
    params: FilterParams,
    width: usize,
    height: usize,
    reading: ReadingState,
    /// Whether the first frame has been seen (and the filter settled on it).
    stepped: bool,
}

/// Extra passes of the filter over the first frame ([`ParticleFilter::settle`]): its
/// estimate is the reference of every displacement, so it should be as good as a later
/// frame's. On the sharp square (0.7 px, noise σ 3, M = 5000, scene seeds 0–2) the
/// series' constant offset fell from 0.010–0.015 px to ≤ 0.004 px with 2 passes; 4, 8 or
/// 16 did no better (what is left is the first frame's own reading noise).
const SETTLE_PASSES: u32 = 4;

/// The sub-pixel reading is set up on the first frame; an ROI where it finds no edge to
/// read (see [`subpixel::Unreadable`]) is tracked on the map.
enum ReadingState {
    Pending,
    Subpixel(Box<EdgeReading>),
    /// Magnified crops: the map's ridge, located line by line; on the map as it is where
    /// the first map shows no ridge to follow or a sharp one.
    PendingRidge,
    Ridge(Box<RidgeReading>),
    /// On the map: asked for, or (with why) because the first frame had no edge to read.
    Map(Option<Unreadable>),
}

impl HedPf {
    /// A filter over a `width` × `height` ROI, reading its edge across `across` when the
    /// job says (otherwise across the axis its map varies more along). Magnified crops
    /// are read by their map's ridge ([`ridge`]) where `params.reading` asks for the
    /// sub-pixel reading: the area of a magnified edge moves as the unmagnified one does.
    pub fn new(
        params: FilterParams,
        width: usize,
        height: usize,
        stream: Stream,
        normals: Arc<NormalTable>,
        magnified: bool,
        across: Option<Across>,
    ) -> Self {
        // Magnified motion is many pixels a second: unless the job sets it, the cloud
        // spreads by the map's process noise, not the sub-pixel reading's (0.3 px lost the
        // paper's square at α = 20 once it moved 1.2 px a frame).
        let spread = FilterParams {
            position_noise_px: params
                .position_noise_px
                .or(magnified.then_some(MAP_POSITION_NOISE_PX)),
            ..params
        };
        Self {
            filter: ParticleFilter::new(spread, width, height, stream, normals),
            given: across,
            params,
            width,
            height,
            reading: match params.reading {
                Reading::Subpixel if magnified => ReadingState::PendingRidge,
                Reading::Subpixel => ReadingState::Pending,
                Reading::Map => ReadingState::Map(None),
            },
            stepped: false,
        }
    }

    /// Reads the edge across `across` (set before the first frame: the job's direction,
    /// or the one the job's other ROIs settle on where this one's first map leaves it
    /// open).
    pub fn read_across(&mut self, across: Across) {
        debug_assert!(!self.stepped, "the axis is set before the first frame");
        self.given = Some(across);
    }

    /// What the sub-pixel reading found on the first frame, once it has been seen.
    pub fn setup(&self) -> Option<&Setup> {
        match &self.reading {
            ReadingState::Subpixel(r) => Some(&r.setup),
            _ => None,
        }
    }

    /// Why the sub-pixel reading was not used though asked for.
    pub fn unreadable(&self) -> Option<&Unreadable> {
        match &self.reading {
            ReadingState::Map(why) => why.as_ref(),
            _ => None,
        }
    }

    /// The sub-pixel reading's axis across the edge.
    pub fn across(&self) -> Option<Across> {
        match &self.reading {
            ReadingState::Subpixel(r) => Some(r.across()),
            ReadingState::Ridge(r) => Some(r.across()),
            _ => None,
        }
    }

    /// The filter's particle count.
    pub fn particles(&self) -> usize {
        self.params.particles
    }

    fn step(&mut self, gray: &GrayView<'_>, map: &EdgeView<'_>) -> Measurement {
        if let ReadingState::Pending = self.reading {
            let reading =
                EdgeReading::new(gray, map, self.width, self.height, &self.params, self.given);
            self.reading = match reading {
                Ok(r) => ReadingState::Subpixel(Box::new(r)),
                Err(why) => ReadingState::Map(Some(why)),
            };
        }
        if let ReadingState::PendingRidge = self.reading {
            self.reading =
                match RidgeReading::new(map, self.width, self.height, &self.params, self.given) {
                    Ok(r) => ReadingState::Ridge(Box::new(r)),
                    Err(_) => ReadingState::Map(None),
                };
        }
        let first = !self.stepped;
        self.stepped = true;
        let filter = &mut self.filter;
        let mut weigh = |field: &EdgeView<'_>| {
            let e = filter.step(field);
            if first {
                filter.settle(field, SETTLE_PASSES).unwrap_or(e)
            } else {
                e
            }
        };
        let (e, located) = match &mut self.reading {
            ReadingState::Subpixel(r) => {
                let across = r.across();
                let (located, field) = r.read(gray);
                (weigh(&field), Some((across, located)))
            }
            ReadingState::Ridge(r) => {
                let across = r.across();
                let (located, field) = r.read(map);
                (weigh(&field), Some((across, located)))
            }
            _ => (weigh(map), None),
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
            lines_used: located.map(|(_, l)| l.lines_used as u32),
            residual: located.map(|(_, l)| l.scale),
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
    /// What the tracker set up on the first frame, for the series' assessment.
    pub fn setup(&self) -> crate::track::quality::TrackerSetup {
        match self {
            Tracker::HedPf(f) => crate::track::quality::TrackerSetup {
                reading: f.setup().cloned(),
                unreadable: f.unreadable().cloned(),
                particles: Some(f.particles()),
                measures: f.across().map(Across::direction),
            },
            _ => crate::track::quality::TrackerSetup::default(),
        }
    }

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

/// The median of finite values; `None` when there are none.
fn median(v: &[f64]) -> Option<f64> {
    median_in(&mut v.to_vec())
}

/// [`median`] of a buffer the caller lends and gets back reordered, without its
/// non-finite values: no allocation, and a selection instead of a sort (the per-frame
/// repeated medians of the lines' gains).
fn median_in(v: &mut Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    let n = v.len();
    if n == 0 {
        return None;
    }
    let (below, &mut upper, _) = v.select_nth_unstable_by(n / 2, f64::total_cmp);
    let lower = if n.is_multiple_of(2) {
        below
            .iter()
            .copied()
            .max_by(f64::total_cmp)
            .unwrap_or(upper)
    } else {
        upper
    };
    Some((lower + upper) / 2.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    /// The selection agrees with a sort's middle, odd and even counts, ties and
    /// non-finite values among seeded draws.
    #[test]
    fn the_selected_median_is_the_sorted_middle() {
        let stream = Stream::new(7, 0);
        let mut counter = 0;
        for len in 0..40 {
            let mut v: Vec<f64> = (0..len)
                .map(|_| {
                    counter += 1;
                    match stream.bits(counter) % 10 {
                        0 => f64::NAN,
                        1 => f64::INFINITY,
                        2 => 0.5,
                        _ => stream.normal(counter),
                    }
                })
                .collect();
            let mut sorted: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
            sorted.sort_by(f64::total_cmp);
            let n = sorted.len();
            let expected = (n > 0).then(|| (sorted[(n - 1) / 2] + sorted[n / 2]) / 2.0);
            assert_eq!(median(&v), expected, "{len} values");
            assert_eq!(median_in(&mut v), expected, "{len} values, in place");
        }
    }
}
