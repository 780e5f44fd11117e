//! Where each ROI's crop lies in a frame and on the batch canvas the edge model reads,
//! and the checks on the first frame's edge maps.

use super::{PMM_MARGIN, PipelineError};
use crate::edges::{CropBatch, EdgeError, EdgeModel};
use crate::ingest::GrayImage;
use crate::job::{Job, Method, Roi};
use crate::magnify::pyramid::fast_size;
use crate::track::particle_filter::{EdgeView, Reading};
use crate::track::subpixel::{
    Across, across_of, axis_choice, choose_edge, mean_profiles, strong_peaks,
};

/// Where one ROI's crop lies in the frame and in the shared batch canvas.
pub(super) struct Window {
    pub(super) x0: i64,
    pub(super) y0: i64,
}

pub(super) fn crop_into(
    frame: &GrayImage,
    w: &Window,
    height: usize,
    width: usize,
    out: &mut Vec<f32>,
) {
    for v in 0..height {
        let y = (w.y0 + v as i64).clamp(0, frame.height as i64 - 1) as usize;
        let row = &frame.pixels[y * frame.width..(y + 1) * frame.width];
        for u in 0..width {
            let x = (w.x0 + u as i64).clamp(0, frame.width as i64 - 1) as usize;
            out.push(row[x]);
        }
    }
}

/// Rejects an ROI whose first edge map shows two parallel edges that its tracker cannot
/// tell apart. HED-PF's sub-pixel reading follows the edge nearest the ROI's centre (the
/// one a user centres the ROI on) and reads its levels short of the others, so it is
/// refused only where that choice is open or the edges are too close (see
/// [`choose_edge`]); the series' assessment then names the edges it passed over. Every
/// other reading of the map (the map likelihood, thresholding, magnified crops' ridge) would
/// wander between two edges: peaks of the row- and column-mean profiles are counted.
pub(super) fn check_single_edge(
    index: usize,
    roi: &Roi,
    view: &EdgeView<'_>,
    follows_one: bool,
    given: Option<Across>,
) -> Result<(), PipelineError> {
    let (rows, cols) = mean_profiles(view, roi.width as usize, roi.height as usize);
    if follows_one {
        let (profile, across) = match given.unwrap_or_else(|| across_of(&rows, &cols)) {
            Across::Y => (&rows, "rows"),
            Across::X => (&cols, "columns"),
        };
        return match choose_edge(profile) {
            Some(Err(why)) => Err(PipelineError::Roi {
                index,
                message: format!("ROI {:?}: {why} (across its {across})", roi.name),
            }),
            _ => Ok(()),
        };
    }
    for (profile, across) in [(&rows, "rows"), (&cols, "columns")] {
        let peaks = strong_peaks(profile, 0.2);
        if peaks.len() >= 2 {
            return Err(PipelineError::Roi {
                index,
                message: format!(
                    "ROI {:?} covers {} parallel edges (at {across} {:?} of the ROI); the filter would wander between them. Make the ROI cover one edge",
                    roi.name,
                    peaks.len(),
                    peaks
                ),
            });
        }
    }
    Ok(())
}

/// Where each ROI's crop lies: the ROI plus the edge model's padding, all crops on one
/// canvas size so that a frame's crops form one batch. The model's maps are the canvas
/// less its output margin; the ROI starts `offset` pixels into them.
pub(super) struct Layout {
    /// Pixels around every ROI in its crop.
    pub(super) pad: usize,
    pub(super) canvas_w: usize,
    pub(super) canvas_h: usize,
    pub(super) map_w: usize,
    pub(super) map_h: usize,
    pub(super) offset: usize,
    pub(super) windows: Vec<Window>,
}

impl Layout {
    pub(super) fn new(job: &Job, model: &dyn EdgeModel) -> Self {
        let extra = job
            .rois
            .iter()
            .map(|r| job.method.extra_padding(r.width, r.height))
            .max()
            .unwrap_or(0);
        let pad = (model.crop_padding() + extra) as usize;
        let margin = (model.output_margin() as usize).min(pad);
        let side = |f: fn(&Roi) -> u32| job.rois.iter().map(|r| f(r) as usize).max().unwrap_or(0);
        let (canvas_w, canvas_h) = (side(|r| r.width) + 2 * pad, side(|r| r.height) + 2 * pad);
        Self {
            pad,
            canvas_w,
            canvas_h,
            map_w: canvas_w - 2 * margin,
            map_h: canvas_h - 2 * margin,
            offset: pad - margin,
            windows: job
                .rois
                .iter()
                .map(|r| Window {
                    x0: r.x as i64 - pad as i64,
                    y0: r.y as i64 - pad as i64,
                })
                .collect(),
        }
    }

    /// The crops of `frames`, frame-major: each frame's ROI crops, then its magnified
    /// canvases (`magnified[k]` holds track k's canvases for these frames, frame after
    /// frame).
    pub(super) fn crops(&self, frames: &[GrayImage], magnified: &[Vec<f32>]) -> CropBatch {
        let plane = self.canvas_w * self.canvas_h;
        let per_frame = self.windows.len() + magnified.len();
        let mut pixels = Vec::with_capacity(frames.len() * per_frame * plane);
        for (f, frame) in frames.iter().enumerate() {
            for w in &self.windows {
                crop_into(frame, w, self.canvas_h, self.canvas_w, &mut pixels);
            }
            for c in magnified {
                pixels.extend_from_slice(&c[f * plane..(f + 1) * plane]);
            }
        }
        self.batch(frames.len() * per_frame, pixels)
    }

    pub(super) fn batch(&self, count: usize, pixels: Vec<f32>) -> CropBatch {
        CropBatch {
            count,
            height: self.canvas_h,
            width: self.canvas_w,
            pixels,
        }
    }

    /// The region magnification works on: the canvas plus [`PMM_MARGIN`] on every side,
    /// grown to a fast FFT size; returns (height, width, rows above, columns left).
    pub(super) fn region(&self) -> (usize, usize, usize, usize) {
        let h = fast_size(self.canvas_h + 2 * PMM_MARGIN);
        let w = fast_size(self.canvas_w + 2 * PMM_MARGIN);
        (h, w, (h - self.canvas_h) / 2, (w - self.canvas_w) / 2)
    }

    /// Rejects ROIs whose first edge map cannot be tracked (see [`check_single_edge`]),
    /// and returns the axis each ROI's edge is to be read across: the job's direction,
    /// or, for an ROI whose first map leaves it open ([`axis_choice`]), the axis most of
    /// the job's settled ROIs measure (an occluder's edge across a beam's ROI as strong as
    /// what shows of the beam); `None` lets the tracker choose as it reads.
    pub(super) fn check_first(
        &self,
        job: &Job,
        edges: &CropBatch,
    ) -> Result<Vec<Option<Across>>, PipelineError> {
        if (edges.width, edges.height) != (self.map_w, self.map_h) {
            return Err(PipelineError::Edges(EdgeError::Runtime(format!(
                "the edge model answered {}×{} maps for {}×{} crops; expected {}×{}",
                edges.width, edges.height, self.canvas_w, self.canvas_h, self.map_w, self.map_h
            ))));
        }
        let view = |r: usize| EdgeView {
            data: edges.crop(r),
            width: self.map_w,
            height: self.map_h,
            roi_x: self.offset,
            roi_y: self.offset,
        };
        let choices: Vec<Option<(Across, bool)>> = job
            .rois
            .iter()
            .enumerate()
            .map(|(r, roi)| {
                job.modal.directions[r].is_none().then(|| {
                    let (rows, cols) =
                        mean_profiles(&view(r), roi.width as usize, roi.height as usize);
                    axis_choice(&rows, &cols)
                })
            })
            .collect();
        let settled = |a: Across| {
            choices
                .iter()
                .flatten()
                .filter(|&&(b, settled)| settled && b == a)
                .count()
        };
        let (ys, xs) = (settled(Across::Y), settled(Across::X));
        let most = match ys.cmp(&xs) {
            std::cmp::Ordering::Greater => Some(Across::Y),
            std::cmp::Ordering::Less => Some(Across::X),
            std::cmp::Ordering::Equal => None,
        };
        let axes: Vec<Option<Across>> = job
            .modal
            .directions
            .iter()
            .zip(&choices)
            .map(|(given, choice)| match (given, choice) {
                (Some(d), _) => Some(Across::from(*d)),
                (None, Some((_, false))) => most,
                _ => None,
            })
            .collect();
        // HED-PF reading the image at sub-pixel level follows one edge; magnified crops
        // are read on the map or by its ridge, looked for pixels about where the fits
        // expect it, where a second ridge could take over.
        let follows_one = job.method == Method::HedPf
            && job.filter.reading == Reading::Subpixel
            && job.bands.is_empty();
        for (r, roi) in job.rois.iter().enumerate() {
            check_single_edge(r, roi, &view(r), follows_one, axes[r])?;
        }
        Ok(axes)
    }
}
