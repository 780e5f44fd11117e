//! How far each series can be trusted: a record of what its ROI showed and how its
//! tracker fared (the first frame's edge contrast, clipped pixels, frames with the edge
//! lost or partly hidden, the particle cloud's effective size and spread, the lines'
//! scatter about the edge), and a verdict drawn from it with the reasons. The modal
//! stage leaves `unusable` series out of frequencies and shapes and says so.
//!
//! A [`Meter`] follows one track frame by frame; [`Meter::finish`] gives the
//! [`Assessment`]. Every figure is finite: a statistic with nothing to measure is absent,
//! never NaN.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::Direction;
use super::median;
use super::subpixel::{MIN_CONTRAST, MIN_LINES, Setup, Unreadable};
use super::{GrayView, Measurement};

/// Of the frames, the share with the edge lost above which a series is unusable, and
/// above which it is degraded.
pub const LOST_UNUSABLE: f64 = 0.2;
pub const LOST_DEGRADED: f64 = 0.01;
/// The share of frames in which fewer than half the lines counted (part of the edge
/// hidden or clipped) above which a series is degraded.
pub const OCCLUDED_DEGRADED: f64 = 0.05;
/// The mean share of the ROI's pixels at 0 or 255 above which a series is degraded.
pub const SATURATED_DEGRADED: f64 = 0.01;
/// First-frame edge contrast (gray levels) below which a series is degraded.
pub const CONTRAST_DEGRADED: f64 = 20.0;
/// Median effective sample size, as a share of M, below which a series is degraded.
pub const ESS_DEGRADED: f64 = 0.02;

/// good, degraded (used, with reasons), unusable (left out of frequencies and shapes).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    #[default]
    Good,
    Degraded,
    Unusable,
}

/// How much a finding weighs: a warning leaves the verdict good.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    Warning,
    Degraded,
    Unusable,
}

/// One thing the assessment found, with a stable `code`: `no_edge`, `edges_apart`
/// (another edge in the ROI, passed over), `map_reading` (the sub-pixel reading found no
/// lines to read and the map was read), `crossing_edge` (an edge across the other axis
/// too), `edge_lost`, `occluded`, `saturated`,
/// `low_contrast`, `low_ess`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Finding {
    pub code: String,
    pub severity: Severity,
    pub message: String,
}

/// A series' quality record and verdict.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, ToSchema)]
pub struct Assessment {
    pub verdict: Verdict,
    /// The direction the ROI's edge measures (across it), where the tracker knows it
    /// (HED-PF's sub-pixel reading); the modal stage analyses this one unless the job
    /// says otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub measures: Option<Direction>,
    /// Why the verdict is what it is, worst first; empty when good without warnings.
    pub findings: Vec<Finding>,
    /// The first frame's contrast across the edge, gray levels: the lines' median step
    /// for HED-PF's sub-pixel reading, otherwise the ROI's 95th less 5th percentile.
    pub edge_contrast: f64,
    /// Mean over frames of the share of the ROI's pixels at 0 or 255 (unmagnified).
    pub saturated_fraction: f64,
    /// Frames in which the edge was lost (the position held), and in which only part of
    /// it could be read (fewer than half the lines; template matching: ZNCC below 0.5).
    pub frames_lost: usize,
    pub frames_occluded: usize,
    pub frames: usize,
    /// Noise of the series in the direction it measures, px: 1.4826 × the median
    /// absolute second difference over √6 (white noise's σ; a strong motion near the
    /// Nyquist frequency adds to it).
    pub noise_px: f64,
    /// HED-PF: the cloud's effective sample size (minimum and median over frames) as a
    /// share of M, and its median spread in that direction, px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ess_min: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ess_median: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spread_px: Option<f64>,
    /// HED-PF's sub-pixel reading: lines that see the edge, the median that counted,
    /// and the median robust scale of the lines about the fitted edge (the likelihood's
    /// residual), px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lines: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lines_used: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub residual_px: Option<f64>,
}

/// What a tracker told about its set-up on the first frame.
#[derive(Debug, Clone, Default)]
pub struct TrackerSetup {
    /// HED-PF's sub-pixel reading, when it reads the image.
    pub reading: Option<Setup>,
    /// HED-PF asked for the sub-pixel reading and fell back to the map, with why.
    pub unreadable: Option<Unreadable>,
    /// HED-PF's M.
    pub particles: Option<usize>,
    /// The direction the reading measures (across its edge), where it knows it.
    pub measures: Option<Direction>,
}

/// Follows one track frame by frame.
#[derive(Debug, Clone, Default)]
pub struct Meter {
    contrast: Option<f64>,
    saturated: f64,
    saturated_frames: usize,
    /// Template matching's frames with a ZNCC below 0.5.
    poor_matches: usize,
    lost: usize,
    lines_used: Vec<f64>,
    residuals: Vec<f64>,
}

impl Meter {
    /// One frame: the ROI's gray crop (`None` for a magnified crop, whose clipping is
    /// the unmagnified track's) and the tracker's measurement.
    pub fn frame(&mut self, gray: Option<&GrayView<'_>>, roi: (usize, usize), m: &Measurement) {
        if let Some(g) = gray {
            let (w, h) = roi;
            let mut clipped = 0usize;
            let mut values = Vec::with_capacity(if self.contrast.is_none() { w * h } else { 0 });
            for y in 0..h {
                let row = &g.data[(g.roi_y + y) * g.width + g.roi_x..][..w];
                clipped += row.iter().filter(|v| !(0.5..254.5).contains(*v)).count();
                if self.contrast.is_none() {
                    values.extend_from_slice(row);
                }
            }
            if self.contrast.is_none() && !values.is_empty() {
                values.sort_by(f32::total_cmp);
                let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize] as f64;
                self.contrast = Some(at(0.95) - at(0.05));
            }
            self.saturated += clipped as f64 / (w * h).max(1) as f64;
            self.saturated_frames += 1;
        }
        if m.lines_used == Some(0) {
            self.lost += 1;
        } else if let Some(r) = m.residual {
            self.residuals.push(r);
        }
        if let Some(u) = m.lines_used {
            self.lines_used.push(u as f64);
        }
        if m.quality.is_some_and(|q| q < 0.5) {
            self.poor_matches += 1;
        }
    }

    /// The mean share of the ROI's pixels clipped, over the frames seen unmagnified.
    pub fn saturated_fraction(&self) -> f64 {
        if self.saturated_frames > 0 {
            self.saturated / self.saturated_frames as f64
        } else {
            0.0
        }
    }

    /// The first frame's contrast across the edge, gray levels: the sub-pixel reading's
    /// lines' median step, else the ROI's 95th less 5th percentile once seen unmagnified.
    pub fn edge_contrast(&self, setup: &TrackerSetup) -> Option<f64> {
        setup.reading.as_ref().map(|r| r.contrast).or(self.contrast)
    }

    /// The record and verdict of a finished track. `saturated` and `contrast` override
    /// this track's own (a magnified track takes its ROI's: it sees no unmagnified
    /// frame); `series` is the motion in the direction the ROI measures, `ess` and
    /// `spread` HED-PF's per-frame figures in that direction.
    pub fn finish(
        &self,
        setup: &TrackerSetup,
        saturated: Option<f64>,
        contrast: Option<f64>,
        series: &[f64],
        ess: &[f64],
        spread: &[f64],
    ) -> Assessment {
        let frames = series.len();
        let share = |n: usize| n as f64 / frames.max(1) as f64;
        let saturated = saturated.unwrap_or_else(|| self.saturated_fraction());
        let contrast = contrast
            .or_else(|| self.edge_contrast(setup))
            .unwrap_or(0.0);
        let m = setup.particles.unwrap_or(1).max(1) as f64;
        let ess_share: Vec<f64> = ess.iter().map(|e| e / m).collect();
        // Frames in which fewer than half the lines that see the edge counted.
        let occluded = setup.reading.as_ref().map_or(0, |r| {
            let half = (r.lines as f64 / 2.0).ceil();
            self.lines_used
                .iter()
                .filter(|&&u| u > 0.0 && u < half)
                .count()
        }) + self.poor_matches;
        let mut a = Assessment {
            measures: setup.measures,
            edge_contrast: contrast,
            saturated_fraction: saturated,
            frames_lost: self.lost,
            frames_occluded: occluded,
            frames,
            noise_px: second_difference_noise(series),
            ess_min: (!ess.is_empty()).then(|| ess_share.iter().copied().fold(f64::MAX, f64::min)),
            ess_median: median(&ess_share),
            spread_px: median(spread),
            lines: setup.reading.as_ref().map(|r| r.lines),
            lines_used: median(&self.lines_used),
            residual_px: median(&self.residuals),
            ..Assessment::default()
        };
        let clipped_edge = matches!(
            setup.unreadable,
            Some(Unreadable::TooFewLines { clipped, faint }) if clipped > faint
        );
        let mut add = |code: &str, severity: Severity, message: String| {
            a.findings.push(Finding {
                code: code.into(),
                severity,
                message,
            });
        };
        match &setup.unreadable {
            Some(Unreadable::NoEdge) => add(
                "no_edge",
                Severity::Unusable,
                "the first frame's edge map shows no edge in the ROI".into(),
            ),
            Some(Unreadable::Hidden { lines, along }) => add(
                "occluded",
                Severity::Unusable,
                format!(
                    "the edge is seen on only {lines} of the ROI's {along} lines across it: something in front hides the rest, and what is left cannot be read as well as the ROIs beside it; draw the ROI where more of the edge shows"
                ),
            ),
            Some(Unreadable::TooFewLines { clipped, faint }) if clipped > faint => add(
                "saturated",
                Severity::Unusable,
                format!(
                    "the edge's window is clipped at 0 or 255 on {clipped} of the lines that see it, leaving too few to read; a clipped edge cannot be located (read on the edge map instead, it locks to where the clipping starts)"
                ),
            ),
            Some(why) => add(
                "map_reading",
                Severity::Degraded,
                format!(
                    "the sub-pixel reading could not be set up ({}); the edge map was read instead, which locks toward the pixel grid",
                    match why {
                        Unreadable::TooFewLines { faint, .. } => format!(
                            "fewer than {MIN_LINES} lines across the edge with an unclipped window and a step of {MIN_CONTRAST} gray levels; {faint} too faint"
                        ),
                        Unreadable::Ambiguous(a) => a.to_string(),
                        Unreadable::Sharp => {
                            "a magnified crop's ridge is as narrow as a sharp edge's".into()
                        }
                        Unreadable::NoEdge | Unreadable::Hidden { .. } => {
                            unreachable!("matched above")
                        }
                    }
                ),
            ),
            None => {}
        }
        if let Some(r) = &setup.reading
            && !r.others.is_empty()
        {
            let axis = if setup.measures == Some(Direction::X) {
                "x"
            } else {
                "y"
            };
            add(
                "edges_apart",
                Severity::Warning,
                format!(
                    "the ROI holds {} other edge(s) at {axis} = {:?} px; the one at {axis} = {} px, nearest the ROI's centre, is tracked and its levels read short of the others",
                    r.others.len(),
                    r.others,
                    r.ridge
                ),
            );
        }
        if let Some(r) = &setup.reading
            && !r.crossing.is_empty()
        {
            let (axis, other) = if setup.measures == Some(Direction::X) {
                ("x", "y")
            } else {
                ("y", "x")
            };
            add(
                "crossing_edge",
                Severity::Warning,
                format!(
                    "the ROI also holds an edge running across the tracked one, at {other} = {:?} px (an occluder or a corner); the edge across {axis} is tracked. If the structure moves along {other} here, give the ROI \"direction\": \"{other}\"",
                    r.crossing
                ),
            );
        }
        if let Some(r) = &setup.reading
            && 2 * r.lines < r.along
        {
            add(
                "occluded",
                Severity::Degraded,
                format!(
                    "the edge is read on {} of the ROI's {} lines across it (something in front of the rest, or the edge ends there): the series rests on a short stretch of the edge",
                    r.lines, r.along
                ),
            );
        } else if let Some(r) = &setup.reading
            && r.crossed > 0
        {
            add(
                "occluded",
                if 2 * r.crossed > r.lines + r.crossed {
                    Severity::Degraded
                } else {
                    Severity::Warning
                },
                format!(
                    "{} of the {} lines across the edge are crossed by something static (a wire, an occluder's end, clutter's edge beside the edge) and are not read",
                    r.crossed,
                    r.lines + r.crossed
                ),
            );
        }
        let lost = share(self.lost);
        if lost > LOST_DEGRADED {
            add(
                "edge_lost",
                if lost > LOST_UNUSABLE {
                    Severity::Unusable
                } else {
                    Severity::Degraded
                },
                format!(
                    "the edge was lost in {} of {frames} frames ({:.1} %): too few lines could be read (hidden or clipped), and the last position was held",
                    self.lost,
                    100.0 * lost
                ),
            );
        }
        if share(occluded) > OCCLUDED_DEGRADED {
            add(
                "occluded",
                Severity::Degraded,
                format!(
                    "only part of the edge could be read in {} of {frames} frames ({:.1} %)",
                    occluded,
                    100.0 * share(occluded)
                ),
            );
        }
        if saturated > SATURATED_DEGRADED && !clipped_edge {
            add(
                "saturated",
                Severity::Degraded,
                format!(
                    "{:.1} % of the ROI's pixels are clipped at 0 or 255 on average",
                    100.0 * saturated
                ),
            );
        }
        if contrast < CONTRAST_DEGRADED && setup.unreadable != Some(Unreadable::NoEdge) {
            add(
                "low_contrast",
                Severity::Degraded,
                format!(
                    "the edge's contrast is {contrast:.1} gray levels (below {CONTRAST_DEGRADED}): noise weighs more"
                ),
            );
        }
        if let Some(e) = a.ess_median
            && e < ESS_DEGRADED
        {
            add(
                "low_ess",
                Severity::Degraded,
                format!(
                    "the particle cloud's median effective size is {:.1} % of M (below {:.0} %): the likelihood is sharper than the cloud",
                    100.0 * e,
                    100.0 * ESS_DEGRADED
                ),
            );
        }
        a.findings.sort_by_key(|f| std::cmp::Reverse(f.severity));
        a.verdict = match a.findings.first().map(|f| f.severity) {
            Some(Severity::Unusable) => Verdict::Unusable,
            Some(Severity::Degraded) => Verdict::Degraded,
            _ => Verdict::Good,
        };
        a
    }
}

/// White noise's σ from a series: 1.4826 × median |x\[i+1\] − 2x\[i\] + x\[i−1\]| / √6.
pub fn second_difference_noise(x: &[f64]) -> f64 {
    let d: Vec<f64> = x
        .windows(3)
        .map(|w| (w[2] - 2.0 * w[1] + w[0]).abs())
        .collect();
    median(&d).map_or(0.0, |m| 1.4826 * m / 6f64.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    #[test]
    fn the_second_difference_noise_is_white_noise_s_sigma() {
        let s = Stream::new(3, 1);
        let x: Vec<f64> = (0..20_000)
            .map(|i| 0.02 * s.normal(i) + 0.5 * (i as f64 * 0.01).sin())
            .collect();
        // The standard error of a median-based σ over 20 000 samples is about 1 %.
        let noise = second_difference_noise(&x);
        assert!((noise - 0.02).abs() < 0.0006, "{noise}");
        assert_eq!(second_difference_noise(&[1.0, 2.0]), 0.0);
    }

    fn measured(lines_used: u32) -> Measurement {
        Measurement {
            lines_used: Some(lines_used),
            residual: Some(0.05),
            ..Measurement::default()
        }
    }

    fn setup(others: Vec<usize>) -> TrackerSetup {
        TrackerSetup {
            reading: Some(Setup {
                ridge: 8,
                others,
                crossed: 0,
                crossing: Vec::new(),
                contrast: 140.0,
                lines: 15,
                along: 15,
            }),
            particles: Some(1000),
            measures: Some(Direction::Y),
            ..TrackerSetup::default()
        }
    }

    #[test]
    fn the_verdict_follows_the_worst_finding() {
        let run = |lost: usize, part: usize, others: Vec<usize>| {
            let mut meter = Meter::default();
            for i in 0..100 {
                let m = if i < lost {
                    measured(0)
                } else if i < lost + part {
                    measured(5)
                } else {
                    measured(15)
                };
                meter.frame(None, (15, 16), &m);
            }
            meter.finish(
                &setup(others),
                Some(0.0),
                None,
                &[0.0; 100],
                &[900.0; 100],
                &[0.1; 100],
            )
        };
        let clean = run(0, 0, vec![]);
        assert_eq!((clean.verdict, clean.findings.len()), (Verdict::Good, 0));
        assert_eq!((clean.lines, clean.lines_used), (Some(15), Some(15.0)));
        assert_eq!(clean.ess_median, Some(0.9));
        // Another edge: a warning only.
        let apart = run(0, 0, vec![3]);
        assert_eq!(apart.verdict, Verdict::Good);
        assert_eq!(apart.findings[0].code, "edges_apart");
        // Hidden in 10 frames: degraded; lost in 30: unusable, that reason first.
        let hidden = run(0, 10, vec![]);
        assert_eq!(hidden.verdict, Verdict::Degraded);
        assert_eq!(hidden.findings[0].code, "occluded");
        let lost = run(30, 10, vec![3]);
        assert_eq!(lost.verdict, Verdict::Unusable);
        let codes: Vec<&str> = lost.findings.iter().map(|f| f.code.as_str()).collect();
        assert_eq!(codes, ["edge_lost", "occluded", "edges_apart"]);
        assert_eq!((lost.frames_lost, lost.frames_occluded), (30, 10));
    }

    #[test]
    fn an_roi_without_an_edge_is_unusable_with_every_figure_finite() {
        let a = Meter::default().finish(
            &TrackerSetup {
                unreadable: Some(Unreadable::NoEdge),
                ..TrackerSetup::default()
            },
            None,
            None,
            &[],
            &[],
            &[],
        );
        assert_eq!(a.verdict, Verdict::Unusable);
        assert_eq!(a.findings[0].code, "no_edge");
        let text = serde_json::to_string(&a).unwrap();
        assert!(!text.contains("null"), "{text}");
    }
}
