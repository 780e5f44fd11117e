//! One job's pipeline, pure over a frame source and an observer: frames are decoded in
//! parallel a chunk at a time and cropped per ROI with the edge model's margin (and the
//! method's); each band's magnifier streams its ROI crops through PMM; all crops of the
//! chunk (unmagnified and magnified) go through the edge model in one batched run when
//! the method reads edges; each track's tracker (HED-PF or a baseline) then walks the
//! chunk's frames in order, tracks in parallel. `hedpf run` and the service's workers
//! both call [`run`].

use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

mod layout;
mod magnified;
pub mod suggest;

use layout::Layout;
use magnified::{Magnified, magnify_chunk, preview_png};

use crate::edges::{EdgeError, EdgeModel};
use crate::ingest::{FrameError, FrameSource, GrayImage};
use crate::job::{Job, Method};
use crate::magnify::{MagnificationReport, Magnifier};
use crate::modal::{self, ModalResults};
use crate::report::{Documents, Preview};
use crate::rng::{NormalTable, Stream};
use crate::track::particle_filter::EdgeView;
use crate::track::pme::Pme;
use crate::track::quality::Meter;
use crate::track::subpixel::Across;
use crate::track::template::Template;
use crate::track::threshold::Threshold;
use crate::track::{Direction, Displacements, GrayView, HedPf, Measurement, Series, Tracker};

/// Frames handled per batch: edges for all ROIs of these frames in one model run.
const CHUNK_FRAMES: usize = 16;

/// Pixels around each crop that magnification sees and then drops: the pyramid's
/// filters are periodic, and this keeps the wrap-around away from what the edge model
/// reads.
const PMM_MARGIN: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error(transparent)]
    Edges(#[from] EdgeError),
    /// ROI `index` of the job cannot be tracked.
    #[error("{message}")]
    Roi { index: usize, message: String },
    #[error("cancelled")]
    Cancelled,
    /// The results could not be written as documents.
    #[error("writing the result documents: {0}")]
    Documents(serde_json::Error),
}

/// Told about progress; asked about cancellation between chunks of frames.
pub trait Observer: Sync {
    fn progress(&self, _stage: &str, _done: usize, _total: usize) {}
    fn cancelled(&self) -> bool {
        false
    }
}

/// An observer that ignores everything.
pub struct Quiet;
impl Observer for Quiet {}

/// What a run produces.
#[derive(Debug, Clone)]
pub struct Output {
    pub displacements: Displacements,
    pub previews: Vec<Preview>,
}

/// Wall time spent in each stage of a run.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    pub decode: std::time::Duration,
    pub magnify: std::time::Duration,
    pub edges: std::time::Duration,
    pub track: std::time::Duration,
    pub modal: std::time::Duration,
}

/// The checks [`run`] makes on the first frame, alone: what the service does before it
/// accepts a job, so that an ROI it cannot track is refused at once, not after queueing.
pub fn preflight(
    job: &Job,
    source: &dyn FrameSource,
    model: &dyn EdgeModel,
) -> Result<(), PipelineError> {
    let layout = Layout::new(job, model);
    let first = source.frame(0)?;
    if !job.method.uses_edges() {
        return Ok(());
    }
    let edges = model.edges(&layout.crops(std::slice::from_ref(&first), &[]))?;
    layout.check_first(job, &edges).map(drop)
}

/// A job run to its end: the track stage's displacements and the modal stage's results,
/// both as the documents the store keeps, and the time each stage took.
#[derive(Debug, Clone)]
pub struct Finished {
    pub displacements: Displacements,
    pub modal: ModalResults,
    pub documents: Documents,
    pub times: StageTimes,
}

/// Runs a validated job to its documents: the pipeline over `source` (see
/// [`run_timed`]), the modal stage over its displacements, the report. The service's
/// workers and `hedpf run` both run a job through this.
pub fn run_job(
    job: &Job,
    source: &dyn FrameSource,
    model: &dyn EdgeModel,
    observer: &dyn Observer,
) -> Result<Finished, PipelineError> {
    let (
        Output {
            displacements,
            previews,
        },
        mut times,
    ) = run_timed(job, source, model, observer)?;
    observer.progress("modal", job.frame_count, job.frame_count);
    let clock = Instant::now();
    let modal = modal::analyse(&job.modal, &displacements);
    times.modal = clock.elapsed();
    let documents =
        Documents::new(&displacements, &modal, previews).map_err(PipelineError::Documents)?;
    Ok(Finished {
        displacements,
        modal,
        documents,
        times,
    })
}

/// Runs a validated job's track stage over `source`: its displacements and previews.
pub fn run(
    job: &Job,
    source: &dyn FrameSource,
    model: &dyn EdgeModel,
    observer: &dyn Observer,
) -> Result<Output, PipelineError> {
    run_timed(job, source, model, observer).map(|(d, _)| d)
}

/// As [`run`], also returning the time spent per stage. Cancellation is checked before
/// each frame is decoded, magnified and tracked.
///
/// Every ROI is tracked unmagnified (band null) and, for each of the job's bands, on
/// its magnified crops: series are ROI-major within each band, unmagnified first.
pub fn run_timed(
    job: &Job,
    source: &dyn FrameSource,
    model: &dyn EdgeModel,
    observer: &dyn Observer,
) -> Result<(Output, StageTimes), PipelineError> {
    let mut times = StageTimes::default();
    let n = source.len().min(job.frame_count);
    let layout = Layout::new(job, model);
    let (map_w, map_h, offset) = (layout.map_w, layout.map_h, layout.offset);
    let rois = job.rois.len();
    let tracks = rois * (1 + job.bands.len());
    let normals = Arc::new(NormalTable::new());
    // Track t follows ROI t % rois; t < rois unmagnified (their seeds as before bands
    // existed), then band (t / rois − 1).
    let mut trackers: Vec<Tracker> = (0..tracks)
        .map(|t| {
            let r = &job.rois[t % rois];
            let (w, h) = (r.width as usize, r.height as usize);
            match job.method {
                Method::HedPf => Tracker::HedPf(Box::new(HedPf::new(
                    job.filter,
                    w,
                    h,
                    Stream::new(job.seed, t as u64),
                    normals.clone(),
                    t >= rois,
                    job.modal.directions[t % rois].map(Across::from),
                ))),
                Method::Pme(o) => Tracker::Pme(Pme::new(&o, w, h)),
                Method::Threshold(o) => Tracker::Threshold(Threshold::new(o, w, h)),
                Method::Template(o) => Tracker::Template(Template::new(o, w, h)),
            }
        })
        .collect();
    let (rh, rw, _, _) = layout.region();
    let mut magnified: Vec<Magnified> = job
        .bands
        .iter()
        .enumerate()
        .flat_map(|(b, band)| (0..rois).map(move |r| (b, band, r)))
        .map(|(b, band, r)| Magnified {
            band: b as u32,
            roi: r,
            magnifier: Magnifier::new(
                rh,
                rw,
                job.fps,
                (band.low_hz, band.high_hz, band.alpha),
                &job.magnification,
            ),
            region: Vec::with_capacity(rh * rw),
            out: Vec::with_capacity(rh * rw),
            original: Vec::new(),
            magnified: Vec::new(),
        })
        .collect();
    let mut estimates: Vec<Vec<Measurement>> = vec![Vec::with_capacity(n); tracks];
    let mut meters: Vec<Meter> = vec![Meter::default(); tracks];
    let uses_edges = job.method.uses_edges();
    let pad = layout.pad;

    for start in (0..n).step_by(CHUNK_FRAMES) {
        let end = (start + CHUNK_FRAMES).min(n);
        observer.progress("decode", start, n);
        let clock = Instant::now();
        let frames: Vec<GrayImage> = (start..end)
            .into_par_iter()
            .map(|i| {
                if observer.cancelled() {
                    return Err(PipelineError::Cancelled);
                }
                Ok(source.frame(i)?)
            })
            .collect::<Result<_, _>>()?;
        times.decode += clock.elapsed();
        if observer.cancelled() {
            return Err(PipelineError::Cancelled);
        }
        let clock = Instant::now();
        let canvases: Vec<Vec<f32>> = if magnified.is_empty() {
            Vec::new()
        } else {
            observer.progress("magnify", start, n);
            magnified
                .par_iter_mut()
                .map(|m| magnify_chunk(m, job, &layout, &frames, start, observer))
                .collect()
        };
        if observer.cancelled() {
            return Err(PipelineError::Cancelled);
        }
        times.magnify += clock.elapsed();
        observer.progress("edges", start, n);
        let clock = Instant::now();
        let batch = layout.crops(&frames, &canvases);
        let edges = if uses_edges {
            let edges = model.edges(&batch)?;
            if start == 0 {
                let axes = layout.check_first(job, &edges)?;
                for (t, tracker) in trackers.iter_mut().enumerate() {
                    if let (Tracker::HedPf(f), Some(a)) = (tracker, axes[t % rois]) {
                        f.read_across(a);
                    }
                }
            }
            Some(edges)
        } else {
            None
        };
        times.edges += clock.elapsed();
        observer.progress("track", start, n);
        let clock = Instant::now();
        // Each track's filter walks the chunk's frames (tracks in parallel), looking for
        // a cancel before every frame.
        trackers
            .par_iter_mut()
            .zip(estimates.par_iter_mut())
            .zip(meters.par_iter_mut())
            .enumerate()
            .for_each(|(t, ((tracker, out), meter))| {
                let r = &job.rois[t % rois];
                let roi = (r.width as usize, r.height as usize);
                for f in 0..frames.len() {
                    if observer.cancelled() {
                        return;
                    }
                    let view = edges.as_ref().map(|e| EdgeView {
                        data: e.crop(f * tracks + t),
                        width: map_w,
                        height: map_h,
                        roi_x: offset,
                        roi_y: offset,
                    });
                    let gray = GrayView {
                        data: batch.crop(f * tracks + t),
                        width: layout.canvas_w,
                        height: layout.canvas_h,
                        roi_x: pad,
                        roi_y: pad,
                    };
                    let m = tracker.step(&gray, view.as_ref());
                    meter.frame((t < rois).then_some(&gray), roi, &m);
                    out.push(m);
                    if t == 0 {
                        observer.progress("track", start + f + 1, n);
                    }
                }
            });
        if observer.cancelled() {
            return Err(PipelineError::Cancelled);
        }
        times.track += clock.elapsed();
    }
    observer.progress("track", n, n);

    // A magnified track's clipping and contrast are its ROI's, seen on the unmagnified
    // frames (read on its own crops, its contrast was 0 and every magnified series
    // `low_contrast`).
    let saturated: Vec<f64> = meters[..rois]
        .iter()
        .map(Meter::saturated_fraction)
        .collect();
    let contrasts: Vec<Option<f64>> = (0..rois)
        .map(|t| meters[t].edge_contrast(&trackers[t].setup()))
        .collect();
    let series = estimates
        .into_iter()
        .enumerate()
        .map(|(t, est)| {
            let (x0, y0) = est.first().map_or((0.0, 0.0), |e| (e.x, e.y));
            let setup = trackers[t].setup();
            let mean = |v: &mut dyn Iterator<Item = f64>| v.sum::<f64>() / est.len().max(1) as f64;
            let across_y = setup.measures.map_or_else(
                || mean(&mut est.iter().map(|e| e.std_y)) <= mean(&mut est.iter().map(|e| e.std_x)),
                |d| d == Direction::Y,
            );
            let along = |e: &Measurement| if across_y { e.y - y0 } else { e.x - x0 };
            let series: Vec<f64> = est.iter().map(along).collect();
            let ess: Vec<f64> = est.iter().filter_map(|e| e.ess).collect();
            let spread: Vec<f64> = est
                .iter()
                .filter_map(|e| e.spread.map(|s| if across_y { s.1 } else { s.0 }))
                .collect();
            let contrast = if t >= rois { contrasts[t % rois] } else { None };
            let assessment = meters[t].finish(
                &setup,
                Some(saturated[t % rois]),
                contrast,
                &series,
                &ess,
                &spread,
            );
            Series {
                roi: job.rois[t % rois].name.clone(),
                band: (t >= rois).then(|| (t / rois - 1) as u32),
                dx: est.iter().map(|e| e.x - x0).collect(),
                dy: est.iter().map(|e| e.y - y0).collect(),
                std_x: est.iter().map(|e| e.std_x).collect(),
                std_y: est.iter().map(|e| e.std_y).collect(),
                spread_x: est.iter().filter_map(|e| e.spread.map(|s| s.0)).collect(),
                spread_y: est.iter().filter_map(|e| e.spread.map(|s| s.1)).collect(),
                ess,
                quality: est.iter().filter_map(|e| e.quality).collect(),
                dropouts: est.iter().filter_map(|e| e.dropouts).collect(),
                assessment,
            }
        })
        .collect();
    let magnification = magnified
        .iter()
        .map(|m| {
            let band = &job.bands[m.band as usize];
            MagnificationReport::new(
                m.band,
                &job.rois[m.roi].name,
                (band.low_hz, band.high_hz),
                band.alpha,
                m.magnifier.report(),
            )
        })
        .collect();
    let previews = magnified
        .iter()
        .map(|m| {
            let frames = job.bands[m.band as usize]
                .preview_frames
                .iter()
                .copied()
                .filter(|&f| f < n)
                .collect::<Vec<_>>();
            Preview {
                band: m.band,
                roi: job.rois[m.roi].name.clone(),
                png: preview_png(m, layout.canvas_h, layout.canvas_w),
                frames,
            }
        })
        .collect();
    Ok((
        Output {
            displacements: Displacements {
                fps: job.fps,
                units: crate::track::UNITS.into(),
                series,
                magnification,
            },
            previews,
        },
        times,
    ))
}
