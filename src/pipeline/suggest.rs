//! Suggested ROIs: the first frame through the job's edge model, its long straight edges
//! found ([`straight_edges`]), and ROIs spaced evenly along the strongest of them, each
//! centred on its edge and kept only where it passes the job's own first-frame check
//! (`check_single_edge`, as strict as any method's), so an accepted suggestion is not
//! refused later.

use serde::Serialize;

use super::layout::{Window, check_single_edge, crop_into};
use crate::edges::lines::{LineSearch, Orientation, StraightEdge, straight_edges};
use crate::edges::{CropBatch, EdgeError, EdgeModel};
use crate::ingest::GrayImage;
use crate::job::Roi;
use crate::track::Direction;
use crate::track::particle_filter::EdgeView;
use crate::track::subpixel::{mean_profiles, strong_peaks};

/// What to propose.
#[derive(Debug, Clone, Copy)]
pub struct SuggestOptions {
    /// ROIs wanted in all.
    pub count: usize,
    /// Each ROI's size along its edge and across it, pixels.
    pub along: u32,
    pub across: u32,
}

/// One proposed ROI on edge `edge` of [`Suggestions::edges`].
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct SuggestedRoi {
    pub name: String,
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    /// Index into `edges`.
    pub edge: usize,
    /// The motion its edge measures: `y` for a horizontal edge, `x` for a vertical one.
    pub direction: Direction,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Suggestions {
    /// The straight edges found, strongest (length × mean edge value) first.
    pub edges: Vec<StraightEdge>,
    pub rois: Vec<SuggestedRoi>,
    /// Places along an edge where an ROI of this size would cover a second, parallel
    /// edge, and so was not proposed.
    pub passed_over: usize,
}

/// The edge map of a whole frame, the frame's size: the frame padded by the model's
/// context (edge pixels repeated), one crop of one batch.
pub fn frame_edge_map(frame: &GrayImage, model: &dyn EdgeModel) -> Result<Vec<f32>, EdgeError> {
    let pad = model.crop_padding() as usize;
    let margin = (model.output_margin() as usize).min(pad);
    let (cw, ch) = (frame.width + 2 * pad, frame.height + 2 * pad);
    let mut pixels = Vec::with_capacity(cw * ch);
    let window = Window {
        x0: -(pad as i64),
        y0: -(pad as i64),
    };
    crop_into(frame, &window, ch, cw, &mut pixels);
    let out = model.edges(&CropBatch {
        count: 1,
        height: ch,
        width: cw,
        pixels,
    })?;
    let offset = pad - margin;
    let mut map = Vec::with_capacity(frame.width * frame.height);
    for y in 0..frame.height {
        let row = (y + offset) * out.width + offset;
        map.extend_from_slice(&out.pixels[row..row + frame.width]);
    }
    Ok(map)
}

/// ROIs along the strongest straight edges of `frame`'s edge map.
pub fn suggest_rois(
    frame: &GrayImage,
    model: &dyn EdgeModel,
    options: &SuggestOptions,
) -> Result<Suggestions, EdgeError> {
    let map = frame_edge_map(frame, model)?;
    Ok(suggest_on_map(&map, frame.width, frame.height, options))
}

/// [`suggest_rois`] on an edge map already made.
pub fn suggest_on_map(
    map: &[f32],
    width: usize,
    height: usize,
    options: &SuggestOptions,
) -> Suggestions {
    let search = LineSearch {
        min_length: options.along as usize,
        ..LineSearch::default()
    };
    let edges = straight_edges(map, width, height, &search);
    let mut rois: Vec<SuggestedRoi> = Vec::new();
    let mut passed_over = 0;
    for (k, edge) in edges.iter().enumerate() {
        let left = options.count - rois.len();
        if left == 0 {
            break;
        }
        let (a, b) = edge.span();
        let length = b - a + 1.0;
        let along = options.along as f64;
        let places = ((length / along).floor() as usize).clamp(1, left);
        for i in 0..places {
            // Centres spread evenly from one end of the edge's run to the other, one ROI
            // length apart at least; a single ROI at its middle.
            let c = if places == 1 {
                (a + b) / 2.0
            } else {
                a - 0.5 + along / 2.0 + (length - along) * i as f64 / (places - 1) as f64
            };
            let direction = match edge.orientation {
                Orientation::Horizontal => Direction::Y,
                Orientation::Vertical => Direction::X,
            };
            let Some(roi) = place(edge, c, options, width, height) else {
                passed_over += 1;
                continue;
            };
            let overlaps = rois.iter().any(|r| {
                r.x < roi.x + roi.width
                    && roi.x < r.x + r.width
                    && r.y < roi.y + roi.height
                    && roi.y < r.y + r.height
            });
            let view = EdgeView {
                data: map,
                width,
                height,
                roi_x: roi.x as usize,
                roi_y: roi.y as usize,
            };
            // Its edge must show across it as one clear peak (a line traced through
            // texture does not), and it must pass the job's own first-frame check, as
            // strict as any method's.
            let (rows, cols) = mean_profiles(&view, roi.width as usize, roi.height as usize);
            let across = match edge.orientation {
                Orientation::Horizontal => &rows,
                Orientation::Vertical => &cols,
            };
            if overlaps
                || strong_peaks(across, 0.2).len() != 1
                || check_single_edge(0, &roi, &view, false, Some(direction.into())).is_err()
            {
                passed_over += 1;
                continue;
            }
            rois.push(SuggestedRoi {
                name: format!("e{}_{:02}", k + 1, i),
                x: roi.x,
                y: roi.y,
                width: roi.width,
                height: roi.height,
                edge: k,
                direction,
            });
        }
    }
    Suggestions {
        edges,
        rois,
        passed_over,
    }
}

/// The ROI centred on `edge` at `c` along it, inside the frame, or none where the frame is
/// too small for it.
fn place(
    edge: &StraightEdge,
    c: f64,
    options: &SuggestOptions,
    width: usize,
    height: usize,
) -> Option<Roi> {
    let v = edge.across_at(c);
    let (w, h, x, y) = match edge.orientation {
        Orientation::Horizontal => (options.along, options.across, c, v),
        Orientation::Vertical => (options.across, options.along, v, c),
    };
    let corner = |centre: f64, size: u32, limit: usize| {
        let start = (centre + 0.5 - size as f64 / 2.0).round();
        (size as usize <= limit).then(|| start.clamp(0.0, (limit - size as usize) as f64) as u32)
    };
    Some(Roi {
        name: String::new(),
        x: corner(x, w, width)?,
        y: corner(y, h, height)?,
        width: w,
        height: h,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A beam: a bright band rows 40..64 from x 16 to the frame's end, edges as a gradient
    /// magnitude would show them (value 1 on rows 40 and 63, soft across).
    fn beam_map(width: usize, height: usize) -> Vec<f32> {
        let mut map = vec![0.0f32; width * height];
        for y in 0..height {
            for x in 16..width {
                let e = |at: f64| (-(y as f64 - at).powi(2) / 2.0).exp() as f32;
                map[y * width + x] = e(40.0).max(e(63.0));
            }
        }
        map
    }

    #[test]
    fn spaces_rois_along_a_beams_sides_each_on_one_edge() {
        let (w, h) = (400, 120);
        let map = beam_map(w, h);
        let options = SuggestOptions {
            count: 10,
            along: 48,
            across: 16,
        };
        let s = suggest_on_map(&map, w, h, &options);
        assert_eq!(s.rois.len(), 10, "{s:#?}");
        // The first edge gets as many as fit along it (8 of 384 px), the other the rest.
        let on = |k: usize| s.rois.iter().filter(|r| r.edge == k).count();
        assert_eq!((on(0), on(1)), (8, 2), "{s:#?}");
        for r in &s.rois {
            let edge = &s.edges[r.edge];
            let centre_y = r.y as f64 + r.height as f64 / 2.0 - 0.5;
            assert!(
                (centre_y - edge.across_at(r.x as f64)).abs() <= 1.0,
                "{r:?} {edge:?}"
            );
            assert_eq!(r.direction, Direction::Y);
            assert!(r.x >= 16 && (r.x + r.width) as usize <= w, "{r:?}");
        }
        // Evenly spaced along the first edge, not overlapping.
        let xs: Vec<u32> = s.rois.iter().filter(|r| r.edge == 0).map(|r| r.x).collect();
        for pair in xs.windows(2) {
            assert!(pair[1] >= pair[0] + 48, "{xs:?}");
        }
    }

    #[test]
    fn an_roi_tall_enough_to_cover_both_sides_is_passed_over() {
        let (w, h) = (400, 120);
        let map = beam_map(w, h);
        let options = SuggestOptions {
            count: 4,
            along: 48,
            across: 64,
        };
        let s = suggest_on_map(&map, w, h, &options);
        assert!(s.rois.is_empty(), "{s:#?}");
        assert!(s.passed_over >= 4, "{s:#?}");
    }
}
