//! One job's pipeline, pure over a frame source and an observer: frames are decoded in
//! parallel a chunk at a time and cropped per ROI with the edge model's margin (and the
//! method's); each band's magnifier streams its ROI crops through PMM; all crops of the
//! chunk (unmagnified and magnified) go through the edge model in one batched run when
//! the method reads edges; each track's tracker (HED-PF or a baseline) then walks the
//! chunk's frames in order, tracks in parallel. `hedpf run` and the service's workers
//! both call [`run`].

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::config::Limits;
use crate::ingest::decode::{self, Pixels};
use crate::ingest::{Label, natural_order};
use crate::job::{Band, Job, Method, Roi};
use crate::modal::Direction;
use crate::rng::{NormalTable, Stream};
use crate::vision::edges::{CropBatch, EdgeError, EdgeModel};
use crate::vision::pmm::pyramid::fast_size;
use crate::vision::pmm::{LevelReport, Magnifier};
use crate::vision::quality::{Assessment, Meter};
use crate::vision::track::particle_filter::EdgeView;
use crate::vision::track::particle_filter::Reading;
use crate::vision::track::pme::Pme;
use crate::vision::track::subpixel::{Across, across_of, choose_edge, mean_profiles, strong_peaks};
use crate::vision::track::template::Template;
use crate::vision::track::threshold::Threshold;
use crate::vision::track::{GrayView, HedPf, Measurement, Tracker};

/// Frames handled per batch: edges for all ROIs of these frames in one model run.
const CHUNK_FRAMES: usize = 16;

/// Pixels around each crop that magnification sees and then drops: the pyramid's
/// filters are periodic, and this keeps the wrap-around away from what the edge model
/// reads.
const PMM_MARGIN: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A frame that cannot be decoded: the input is bad, retrying will not help.
    #[error("frame {index}: {reason}")]
    Frame { index: usize, reason: String },
    /// A frame file that could not be read (I/O): may pass on a retry.
    #[error("frame {index}: {reason}")]
    FrameRead { index: usize, reason: String },
    #[error(transparent)]
    Edges(#[from] EdgeError),
    /// ROI `index` of the job cannot be tracked.
    #[error("{message}")]
    Roi { index: usize, message: String },
    #[error("cancelled")]
    Cancelled,
}

/// A frame in gray levels 0..255 (16-bit frames scaled by their bit depth).
#[derive(Debug, Clone)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<f32>,
}

impl GrayImage {
    /// From decoded samples: RGB becomes luma (Rec. 601), 16-bit is scaled to 0..255.
    pub fn from_pixels(
        width: usize,
        height: usize,
        channels: usize,
        bit_depth: u8,
        pixels: &Pixels,
    ) -> Self {
        let full = ((1u32 << bit_depth.min(16)) - 1) as f32;
        let to_gray = |s: &dyn Fn(usize) -> f32| -> Vec<f32> {
            (0..width * height)
                .map(|i| {
                    if channels == 3 {
                        0.299 * s(3 * i) + 0.587 * s(3 * i + 1) + 0.114 * s(3 * i + 2)
                    } else {
                        s(i)
                    }
                })
                .collect()
        };
        let pixels = match pixels {
            Pixels::U8(p) => to_gray(&|i| p[i] as f32),
            Pixels::U16(p) => to_gray(&|i| p[i] as f32 * (255.0 / full)),
        };
        Self {
            width,
            height,
            pixels,
        }
    }
}

/// Where frames come from.
pub trait FrameSource: Sync {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn frame(&self, index: usize) -> Result<GrayImage, PipelineError>;
}

/// Frames in a folder (PNG, TIFF, BMP, JPEG), in natural file-name order.
pub struct FolderSource {
    files: Vec<PathBuf>,
    limits: Limits,
    /// Significant bits of 16-bit frames (e.g. 12 for a 12-bit camera); default 16.
    pub bit_depth16: u8,
}

impl FolderSource {
    pub fn open(dir: &Path, limits: Limits) -> std::io::Result<Self> {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    ["png", "tif", "tiff", "bmp", "jpg", "jpeg"]
                        .contains(&e.to_ascii_lowercase().as_str())
                })
            })
            .collect();
        files.sort_by(|a, b| natural_order::compare(&a.to_string_lossy(), &b.to_string_lossy()));
        Ok(Self::from_files(files, limits))
    }

    /// These files, in this order.
    pub fn from_files(files: Vec<PathBuf>, limits: Limits) -> Self {
        Self {
            files,
            limits,
            bit_depth16: 16,
        }
    }

    /// Width and height of the first frame, from its header.
    pub fn dimensions(&self) -> Result<(u32, u32), PipelineError> {
        let err = |reason: String| PipelineError::Frame { index: 0, reason };
        let path = self.files.first().ok_or_else(|| err("no frames".into()))?;
        let bytes = std::fs::read(path).map_err(|e| err(format!("{}: {e}", path.display())))?;
        decode::dimensions(&bytes, Label(Some(path.display().to_string())))
            .map_err(|e| err(e.to_string()))
    }
}

impl FrameSource for FolderSource {
    fn len(&self) -> usize {
        self.files.len()
    }

    fn frame(&self, index: usize) -> Result<GrayImage, PipelineError> {
        let path = self.files.get(index).ok_or_else(|| PipelineError::Frame {
            index,
            reason: "no such frame".into(),
        })?;
        let err = |reason: String| PipelineError::Frame { index, reason };
        let bytes = std::fs::read(path).map_err(|e| PipelineError::FrameRead {
            index,
            reason: format!("{}: {e}", path.display()),
        })?;
        let (info, pixels) = decode::decode(
            &bytes,
            Label(Some(path.display().to_string())),
            &self.limits,
        )
        .map_err(|e| err(e.to_string()))?;
        let depth = if info.bit_depth == 16 {
            self.bit_depth16
        } else {
            info.bit_depth
        };
        Ok(GrayImage::from_pixels(
            info.width as usize,
            info.height as usize,
            info.channels as usize,
            depth,
            &pixels,
        ))
    }
}

/// Frames rendered straight from a synthetic scene (tests and benchmarks).
pub struct SceneSource<'a>(pub &'a dyn crate::synth::Scene);

impl FrameSource for SceneSource<'_> {
    fn len(&self) -> usize {
        self.0.frame_count()
    }

    fn frame(&self, index: usize) -> Result<GrayImage, PipelineError> {
        let f = self.0.render(index);
        Ok(GrayImage {
            width: f.width as usize,
            height: f.height as usize,
            pixels: f.pixels.iter().map(|&p| p as f32).collect(),
        })
    }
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

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct Displacements {
    pub fps: f64,
    pub units: String,
    pub series: Vec<Series>,
    /// Per magnified band and ROI, what each pyramid level carried (absent without bands).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub magnification: Vec<MagnificationReport>,
}

/// How one band's magnification of one ROI went.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct MagnificationReport {
    pub band: u32,
    pub roi: String,
    pub low_hz: f64,
    pub high_hz: f64,
    pub alpha: f64,
    pub levels: Vec<LevelReport>,
    /// Set when some level could not carry the magnified motion (more than 1 % of its
    /// amplitude clipped at α·δ = λ/2): that level's detail lags, and ghosts appear.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
}

impl MagnificationReport {
    fn new(band: u32, roi: &str, b: &Band, levels: Vec<LevelReport>) -> Self {
        let clipped: Vec<String> = levels
            .iter()
            .filter(|l| l.clipped_fraction > 0.01)
            .map(|l| {
                format!(
                    "level {} (λ {} px, carries ≤ {:.3} px) {:.0} %",
                    l.level,
                    l.wavelength_px,
                    l.max_motion_px.unwrap_or(f64::INFINITY),
                    100.0 * l.clipped_fraction
                )
            })
            .collect();
        let warning = (!clipped.is_empty()).then(|| {
            format!(
                "α = {} is more than these levels can carry; the share of their amplitude clipped at α·δ = λ/2: {}. Their detail lags the magnified motion (ghosting); lower α, or leave those levels out (magnification.min_wavelength_px, e.g. 2·α·δ)",
                b.alpha,
                clipped.join(", ")
            )
        });
        Self {
            band,
            roi: roi.to_owned(),
            low_hz: b.low_hz,
            high_hz: b.high_hz,
            alpha: b.alpha,
            levels,
            warning,
        }
    }
}

/// A strip of one band's frames for one ROI, as PNG: the crops the edge model sees,
/// original on top, magnified below, frames left to right.
#[derive(Debug, Clone, PartialEq)]
pub struct Preview {
    pub band: u32,
    pub roi: String,
    pub frames: Vec<usize>,
    pub png: Vec<u8>,
}

/// What a run produces.
#[derive(Debug, Clone)]
pub struct Output {
    pub displacements: Displacements,
    pub previews: Vec<Preview>,
}

/// Where one ROI's crop lies in the frame and in the shared batch canvas.
struct Window {
    x0: i64,
    y0: i64,
}

fn crop_into(frame: &GrayImage, w: &Window, height: usize, width: usize, out: &mut Vec<f32>) {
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
/// other reading of the map (the map likelihood, thresholding, magnified crops) would
/// wander between two edges: peaks of the row- and column-mean profiles are counted.
fn check_single_edge(
    index: usize,
    roi: &Roi,
    map: &[f32],
    map_w: usize,
    offset: usize,
    follows_one: bool,
    given: Option<Direction>,
) -> Result<(), PipelineError> {
    let view = EdgeView {
        data: map,
        width: map_w,
        height: map.len() / map_w,
        roi_x: offset,
        roi_y: offset,
    };
    let (rows, cols) = mean_profiles(&view, roi.width as usize, roi.height as usize);
    if follows_one {
        let (profile, across) = match given
            .map(Across::from)
            .unwrap_or_else(|| across_of(&rows, &cols))
        {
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

/// Wall time spent in each stage of a run.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    pub decode: std::time::Duration,
    pub magnify: std::time::Duration,
    pub edges: std::time::Duration,
    pub track: std::time::Duration,
}

/// Where each ROI's crop lies: the ROI plus the edge model's padding, all crops on one
/// canvas size so that a frame's crops form one batch. The model's maps are the canvas
/// less its output margin; the ROI starts `offset` pixels into them.
struct Layout {
    /// Pixels around every ROI in its crop.
    pad: usize,
    canvas_w: usize,
    canvas_h: usize,
    map_w: usize,
    map_h: usize,
    offset: usize,
    windows: Vec<Window>,
}

impl Layout {
    fn new(job: &Job, model: &dyn EdgeModel) -> Self {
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
    fn crops(&self, frames: &[GrayImage], magnified: &[Vec<f32>]) -> CropBatch {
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

    fn batch(&self, count: usize, pixels: Vec<f32>) -> CropBatch {
        CropBatch {
            count,
            height: self.canvas_h,
            width: self.canvas_w,
            pixels,
        }
    }

    /// The region magnification works on: the canvas plus [`PMM_MARGIN`] on every side,
    /// grown to a fast FFT size; returns (height, width, rows above, columns left).
    fn region(&self) -> (usize, usize, usize, usize) {
        let h = fast_size(self.canvas_h + 2 * PMM_MARGIN);
        let w = fast_size(self.canvas_w + 2 * PMM_MARGIN);
        (h, w, (h - self.canvas_h) / 2, (w - self.canvas_w) / 2)
    }

    /// Rejects ROIs whose first edge map cannot be tracked (see [`check_single_edge`]).
    fn check_first(&self, job: &Job, edges: &CropBatch) -> Result<(), PipelineError> {
        if (edges.width, edges.height) != (self.map_w, self.map_h) {
            return Err(PipelineError::Edges(EdgeError::Runtime(format!(
                "the edge model answered {}×{} maps for {}×{} crops; expected {}×{}",
                edges.width, edges.height, self.canvas_w, self.canvas_h, self.map_w, self.map_h
            ))));
        }
        // HED-PF reading the image at sub-pixel level follows one edge; magnified crops
        // are read on the map.
        let follows_one = job.method == Method::HedPf
            && job.filter.reading == Reading::Subpixel
            && job.bands.is_empty();
        for (r, roi) in job.rois.iter().enumerate() {
            let given = job.modal.directions[r];
            check_single_edge(
                r,
                roi,
                edges.crop(r),
                self.map_w,
                self.offset,
                follows_one,
                given,
            )?;
        }
        Ok(())
    }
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
    layout.check_first(job, &edges)
}

/// Runs a validated HED-PF job over `source`.
pub fn run(
    job: &Job,
    source: &dyn FrameSource,
    model: &dyn EdgeModel,
    observer: &dyn Observer,
) -> Result<Output, PipelineError> {
    run_timed(job, source, model, observer).map(|(d, _)| d)
}

/// One band's magnification of one ROI as the frames go by, and the preview it keeps.
struct Magnified {
    band: u32,
    roi: usize,
    magnifier: Magnifier,
    region: Vec<f32>,
    out: Vec<f32>,
    original: Vec<Vec<f32>>,
    magnified: Vec<Vec<f32>>,
}

/// Magnifies `frames` (frame indices from `start`) for one band and ROI, returning the
/// magnified canvases, frame after frame.
fn magnify_chunk(
    m: &mut Magnified,
    job: &Job,
    layout: &Layout,
    frames: &[GrayImage],
    start: usize,
    observer: &dyn Observer,
) -> Vec<f32> {
    let (rh, rw, top, left) = layout.region();
    let w = &layout.windows[m.roi];
    let window = Window {
        x0: w.x0 - left as i64,
        y0: w.y0 - top as i64,
    };
    let (ch, cw) = (layout.canvas_h, layout.canvas_w);
    let mut canvases = Vec::with_capacity(frames.len() * ch * cw);
    for (f, frame) in frames.iter().enumerate() {
        if observer.cancelled() {
            break;
        }
        m.region.clear();
        crop_into(frame, &window, rh, rw, &mut m.region);
        m.magnifier.push(&m.region, &mut m.out);
        let at = canvases.len();
        for y in 0..ch {
            let row = &m.out[(top + y) * rw + left..(top + y) * rw + left + cw];
            canvases.extend(row.iter().map(|v| v.clamp(0.0, 255.0)));
        }
        if job.bands[m.band as usize]
            .preview_frames
            .contains(&(start + f))
        {
            let mut original = Vec::with_capacity(ch * cw);
            for y in 0..ch {
                original.extend_from_slice(
                    &m.region[(top + y) * rw + left..(top + y) * rw + left + cw],
                );
            }
            m.original.push(original);
            m.magnified.push(canvases[at..].to_vec());
        }
    }
    canvases
}

/// The preview strip as PNG: originals above, magnified below, 2 px gaps.
fn preview_png(m: &Magnified, ch: usize, cw: usize) -> Vec<u8> {
    let n = m.original.len().max(1);
    let gap = 2;
    let (w, h) = (n * cw + (n - 1) * gap, 2 * ch + gap);
    let mut img = image::GrayImage::from_pixel(w as u32, h as u32, image::Luma([128]));
    for (k, (o, g)) in m.original.iter().zip(&m.magnified).enumerate() {
        for (row0, plane) in [(0, o), (ch + gap, g)] {
            for y in 0..ch {
                for x in 0..cw {
                    let v = plane[y * cw + x].round().clamp(0.0, 255.0) as u8;
                    img.put_pixel(
                        (k * (cw + gap) + x) as u32,
                        (row0 + y) as u32,
                        image::Luma([v]),
                    );
                }
            }
        }
    }
    let mut png = Vec::new();
    image::DynamicImage::ImageLuma8(img)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .expect("encoding a PNG in memory does not fail");
    png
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
        let clock = std::time::Instant::now();
        let frames: Vec<GrayImage> = (start..end)
            .into_par_iter()
            .map(|i| {
                if observer.cancelled() {
                    return Err(PipelineError::Cancelled);
                }
                source.frame(i)
            })
            .collect::<Result<_, _>>()?;
        times.decode += clock.elapsed();
        if observer.cancelled() {
            return Err(PipelineError::Cancelled);
        }
        let clock = std::time::Instant::now();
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
        let clock = std::time::Instant::now();
        let batch = layout.crops(&frames, &canvases);
        let edges = if uses_edges {
            let edges = model.edges(&batch)?;
            if start == 0 {
                layout.check_first(job, &edges)?;
            }
            Some(edges)
        } else {
            None
        };
        times.edges += clock.elapsed();
        observer.progress("track", start, n);
        let clock = std::time::Instant::now();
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

    // A magnified track's clipping is its ROI's, seen on the unmagnified frames.
    let saturated: Vec<f64> = meters[..rois]
        .iter()
        .map(Meter::saturated_fraction)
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
            let assessment =
                meters[t].finish(&setup, Some(saturated[t % rois]), &series, &ess, &spread);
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
            MagnificationReport::new(
                m.band,
                &job.rois[m.roi].name,
                &job.bands[m.band as usize],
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
                units: "px".into(),
                series,
                magnification,
            },
            previews,
        },
        times,
    ))
}
