//! The 2-D particle filter of HED-PF (paper §2.4, eq. 12–18; §3.1, eq. 23–24).
//!
//! State per particle: position and velocity (x, y, vx, vy) in ROI pixels. Each frame:
//! constant-velocity prediction with Gaussian process noise (eq. 12); the likelihood of
//! eq. 17, N(ζ; μ, σ_RGB) with ζ = |T − 255·E(p)| read from the edge map E by bilinear
//! interpolation (the gray-scale form of ‖RGB_T − RGB_p‖); normalised weights (eq. 18);
//! the estimate is the weighted mean of the cloud (eq. 23) and its spread the weighted
//! standard deviation (eq. 24); systematic resampling when the effective sample size
//! falls below a fraction of M. Particles are reflected at the ROI's borders, and held
//! at the ROI's centre along its edge (see [`FilterParams::along_edge_pull`]).
//!
//! Every random draw is a function of (seed, ROI, frame, particle), and sums are taken
//! over fixed chunks of particles combined in chunk order, so the series is bit-identical
//! whatever the thread count.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::rng::{NormalTable, Stream};
use crate::simd::Level;

pub mod reference;
mod resample;
mod weigh;

use resample::{Resampling, copy_picks, split_at_bounds};
use weigh::Weigh;

/// Particles per chunk: the unit of summation order (fixed, so results do not depend on
/// how chunks are shared among threads).
const CHUNK: usize = 1024;
/// Chunks one parallel task takes at least, so one ROI's cloud goes to two threads from
/// four chunks (~4k particles) on: on one ROI, M = 5000 runs 1.2× faster on two threads
/// than on one, 10 000 1.55×, 30 000 1.7× (`cargo bench --bench particle_filter`; with 8
/// per task, 5000 and 10 000 stayed on one thread). A job's ROIs run in parallel anyway.
const CHUNKS_PER_TASK: usize = 2;

/// The child of a filter's stream that [`ParticleFilter::settle`] draws from (frames use
/// their index, the initial cloud `u64::MAX`).
const SETTLE_STREAM: u64 = u64::MAX - 1;

/// Tuning of the filter. By default the likelihood reads the sub-pixel edge reading's
/// field ([`Reading::Subpixel`]): a Gaussian of `edge_sigma_px` about the located edge,
/// the same at every sub-pixel phase, so the cloud can be narrow and the process noise
/// small (0.3 px: a cloud of ±0.9 px after prediction still covers an edge moving half a
/// pixel per frame, and at M = 5000 the Monte Carlo error is about 0.001 px: the sharp
/// square reads RMSE 0.0031 px at M = 5000 and 0.0029 px at 40 000).
///
/// Reading the map itself ([`Reading::Map`], [`FilterParams::map_reading`]): the
/// settings below suit the built-in edge model (edge maps peaking
/// near 0.93 with a ~1.5 px wide profile). σ_RGB is wide on purpose: the maximum of a
/// bilinearly interpolated map always sits on a pixel centre, so a sharp likelihood locks
/// estimates to pixel centres (0.07 px bias at σ_RGB = 20 on the built-in map, < 0.01 px
/// at 60; see the `sub_pixel_bias` test); much wider and the flat background starts to
/// pull the estimate toward the ROI's centre. The position noise is large for the same
/// reason in time: the cloud must stay wider than the likelihood, or the posterior mean
/// lags the edge. On the paper's square (σ = 2 noise, 1 px at 5 Hz, M = 5000) a sweep of
/// σ_RGB ∈ {45, 55, 62, 70} × noise ∈ {0.8, 1.5, 2.5, 3.5, 5} px chose 2.5 px (RMSE
/// 0.016 px against 0.025 px at 1.5 px and 0.054 px at 0.8 px); σ_RGB = 60 then halves the
/// bias curve's slope at pixel boundaries relative to 55 (gain error 7 % instead of 9 %
/// for motions of hundredths of a pixel).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct FilterParams {
    /// M, the number of particles.
    pub particles: usize,
    /// T: the edge-map intensity (0–255) the filter looks for.
    pub target: f32,
    /// μ and σ_RGB of eq. 17.
    pub mu: f32,
    pub sigma_rgb: f32,
    /// Process noise per frame: position (px; unset, the reading's own default: see
    /// [`FilterParams::position_noise`]) and velocity (px/frame).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_noise_px: Option<f32>,
    pub velocity_noise_px: f32,
    /// Resample when ESS < this fraction of M.
    pub resample_below: f32,
    /// What is reported: the likelihood's centre recovered from the posterior (default),
    /// or the plain posterior mean of eq. 23.
    pub estimate: EstimateKind,
    /// Pull of the cloud toward the ROI's centre along the edge, per frame (0 = none):
    /// along a straight edge the likelihood says nothing, so without it the cloud drifts
    /// to wherever the map's ridge happens to be brightest, often an end of the ROI, and
    /// the series describes that point of the structure instead of the ROI's centre.
    /// Acts only along the edge's direction (found in the first frame), never across it.
    pub along_edge_pull: f32,
    /// What the likelihood reads: the field built from the sub-pixel edge reading
    /// (default; see [`super::subpixel`]) or the edge map itself (eq. 17 as it is).
    pub reading: Reading,
    /// Width s of the likelihood across the located edge with the sub-pixel reading, px.
    pub edge_sigma_px: f32,
    /// Half-length of each line's window of the sub-pixel reading, px: the edge's
    /// transition (lens blur) must fit in it with a pixel to spare.
    pub window_px: u32,
}

/// What the particle filter's likelihood reads.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Reading {
    /// The edge map chooses the edge and the lines across it; the image's area sums
    /// locate it (exactly linear in its position, no peak locking); the filter reads a
    /// plane whose likelihood is a Gaussian of width `edge_sigma_px` about it.
    #[default]
    Subpixel,
    /// The edge map, by bilinear interpolation (eq. 17).
    Map,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum EstimateKind {
    /// The posterior mean m corrected for the prediction's pull: with the predicted cloud's
    /// mean m_p and variance v_p and the posterior variance v, the gain is K = 1 − v/v_p
    /// and the likelihood's centre z = m_p + (m − m_p)/K (exact for Gaussian prior and
    /// likelihood). Used on an axis only where K ≥ 0.2, i.e. where the edge informs it.
    #[default]
    Corrected,
    /// The weighted mean of the cloud (eq. 23) as it is.
    PosteriorMean,
}

impl Default for FilterParams {
    fn default() -> Self {
        Self {
            particles: 5000,
            target: 255.0,
            mu: 0.0,
            sigma_rgb: 60.0,
            position_noise_px: None,
            velocity_noise_px: 0.01,
            resample_below: 0.5,
            estimate: EstimateKind::Corrected,
            along_edge_pull: 0.2,
            reading: Reading::Subpixel,
            edge_sigma_px: 0.05,
            window_px: 4,
        }
    }
}

impl FilterParams {
    /// The defaults for reading the edge map itself ([`Reading::Map`]).
    pub fn map_reading() -> Self {
        Self {
            reading: Reading::Map,
            ..Self::default()
        }
    }

    /// The position noise per frame, px: as set, or the reading's own default (0.3 px on
    /// the sub-pixel field, [`MAP_POSITION_NOISE_PX`] on the map; see above).
    #[inline(always)]
    pub fn position_noise(&self) -> f32 {
        self.position_noise_px.unwrap_or(match self.reading {
            Reading::Subpixel => 0.3,
            Reading::Map => MAP_POSITION_NOISE_PX,
        })
    }
}

/// The position noise per frame on the map, px (and on magnified crops, whatever they
/// are read by: their motion is α times the structure's).
pub const MAP_POSITION_NOISE_PX: f32 = 2.5;

/// A view of one edge map (values in [0, 1]) and where the ROI sits inside it.
#[derive(Debug, Clone, Copy)]
pub struct EdgeView<'a> {
    pub data: &'a [f32],
    pub width: usize,
    pub height: usize,
    /// The ROI's top-left corner in the map, pixels.
    pub roi_x: usize,
    pub roi_y: usize,
}

impl EdgeView<'_> {
    /// Whether the map holds its `width` × `height` values (checked once per map, so that
    /// sampling needs no bounds checks).
    pub fn is_valid(&self) -> bool {
        self.width > 0 && self.height > 0 && self.data.len() >= self.width * self.height
    }

    /// 255·E at ROI coordinates (px, py), pixel centres at +0.5, clamped to the map.
    #[inline(always)]
    fn sample(&self, px: f32, py: f32) -> f32 {
        debug_assert!(self.is_valid());
        // max before min: a NaN coordinate lands on 0 instead of passing through.
        let u = (px + self.roi_x as f32 - 0.5)
            .max(0.0)
            .min((self.width - 1) as f32);
        let v = (py + self.roi_y as f32 - 0.5)
            .max(0.0)
            .min((self.height - 1) as f32);
        // 32-bit indices, so that a vector unit can compute them side by side.
        // SAFETY: u and v are finite, in [0, width − 1] and [0, height − 1].
        let (x0, y0) = unsafe {
            (
                u.to_int_unchecked::<i32>() as u32,
                v.to_int_unchecked::<i32>() as u32,
            )
        };
        let (w, h) = (self.width as u32, self.height as u32);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (u - x0 as f32, v - y0 as f32);
        let (row0, row1) = (y0 * w, y1 * w);
        // SAFETY: x0, x1 < width and y0, y1 < height by the clamps, and the map holds
        // width × height values (every caller checks `is_valid` once per map).
        let at = |i: u32| unsafe { *self.data.get_unchecked(i as usize) };
        let top = at(row0 + x0) + fx * (at(row0 + x1) - at(row0 + x0));
        let bottom = at(row1 + x0) + fx * (at(row1 + x1) - at(row1 + x0));
        255.0 * (top + fy * (bottom - top))
    }
}

/// The filter's answer for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Weighted mean of the cloud (eq. 23), ROI pixels.
    pub x: f64,
    pub y: f64,
    /// Weighted standard deviation of the cloud (eq. 24).
    pub spread_x: f64,
    pub spread_y: f64,
    /// Effective sample size, 1 / Σ ξ².
    pub ess: f64,
    /// The gain K the correction divided by on each axis (1 when uncorrected).
    pub gain_x: f64,
    pub gain_y: f64,
}

impl Estimate {
    /// The estimate's own standard error: the cloud's spread over √ESS, over the gain.
    pub fn std_x(&self) -> f64 {
        self.spread_x / self.ess.max(1.0).sqrt() / self.gain_x
    }
    pub fn std_y(&self) -> f64 {
        self.spread_y / self.ess.max(1.0).sqrt() / self.gain_y
    }
}

/// Smallest gain at which an axis is corrected; below it the edge says little about that
/// axis (it runs along the edge) and the posterior mean is reported.
const MIN_GAIN: f64 = 0.2;

/// The likelihood's centre on one axis from prior and posterior moments, and the gain.
fn corrected(prior_mean: f64, prior_var: f64, mean: f64, var: f64) -> (f64, f64) {
    let gain = if prior_var > 0.0 {
        1.0 - var / prior_var
    } else {
        0.0
    };
    if gain >= MIN_GAIN && gain.is_finite() {
        (prior_mean + (mean - prior_mean) / gain, gain)
    } else {
        (mean, 1.0)
    }
}

/// Weighted sums over a chunk, combined in chunk order.
#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    w: f64,
    wx: f64,
    wy: f64,
    wxx: f64,
    wyy: f64,
    wxy: f64,
    ww: f64,
    /// The same over the predicted cloud, before the likelihood.
    p: f64,
    px: f64,
    py: f64,
    pxx: f64,
    pyy: f64,
}

impl Sums {
    fn add(self, o: Sums) -> Sums {
        Sums {
            w: self.w + o.w,
            wx: self.wx + o.wx,
            wy: self.wy + o.wy,
            wxx: self.wxx + o.wxx,
            wyy: self.wyy + o.wyy,
            wxy: self.wxy + o.wxy,
            ww: self.ww + o.ww,
            p: self.p + o.p,
            px: self.px + o.px,
            py: self.py + o.py,
            pxx: self.pxx + o.pxx,
            pyy: self.pyy + o.pyy,
        }
    }
}

pub struct ParticleFilter {
    params: FilterParams,
    width: f32,
    height: f32,
    x: Vec<f32>,
    y: Vec<f32>,
    vx: Vec<f32>,
    vy: Vec<f32>,
    /// Unnormalised weights; the normalised weight of particle i is `(w[i] · norm) as f32`.
    w: Vec<f32>,
    norm: f64,
    /// Buffers the resampler writes into, swapped with the live ones.
    spare: [Vec<f32>; 4],
    stream: Stream,
    frame: u64,
    normals: std::sync::Arc<NormalTable>,
    /// The pull along the edge, set after the first frame.
    anchor: Anchor,
    /// The resampler's picks, one per particle.
    ancestors: Vec<u32>,
    /// The vector kernels it runs (the same bits at every level).
    kernels: Level,
}

/// A pull of strength `k` toward the ROI's centre (cx, cy) along the unit tangent (tx, ty)
/// of its edge: the along-edge part s = (p − c)·t of each particle's position (and of its
/// velocity) shrinks by the factor 1 − k each frame; the part across the edge is untouched.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Anchor {
    pub tx: f32,
    pub ty: f32,
    pub cx: f32,
    pub cy: f32,
    pub k: f32,
}

/// The smallest ratio of the first posterior's principal variances at which its long axis
/// is taken for an edge's direction (std ratio 3): below it (a corner, a blob, no edge)
/// there is no along-edge pull.
const LINE_RATIO: f64 = 9.0;

impl Anchor {
    /// From the first frame's weighted moments: the cloud starts uniform over the ROI, so
    /// after weighing it lies along the edge and its long axis is the edge's direction.
    fn from_first_posterior(k: f32, width: f32, height: f32, vx: f64, vy: f64, cxy: f64) -> Self {
        let none = Anchor::default();
        if k.is_nan() || k <= 0.0 {
            return none;
        }
        let half = 0.5 * (vx - vy);
        let r = (half * half + cxy * cxy).sqrt();
        let (major, minor) = (0.5 * (vx + vy) + r, 0.5 * (vx + vy) - r);
        if !(major.is_finite() && major > LINE_RATIO * minor.max(1e-12)) {
            return none;
        }
        let theta = 0.5 * (2.0 * cxy).atan2(vx - vy);
        Anchor {
            tx: theta.cos() as f32,
            ty: theta.sin() as f32,
            cx: 0.5 * width,
            cy: 0.5 * height,
            k: k.min(1.0),
        }
    }
}

impl ParticleFilter {
    /// A cloud spread uniformly over a `width`×`height` ROI; `stream` is the ROI's own.
    pub fn new(
        params: FilterParams,
        width: usize,
        height: usize,
        stream: Stream,
        normals: std::sync::Arc<NormalTable>,
    ) -> Self {
        let m = params.particles;
        let init = stream.child(u64::MAX);
        let x = (0..m)
            .map(|i| (init.uniform(2 * i as u64) * width as f64) as f32)
            .collect();
        let y = (0..m)
            .map(|i| (init.uniform(2 * i as u64 + 1) * height as f64) as f32)
            .collect();
        Self {
            params,
            width: width as f32,
            height: height as f32,
            x,
            y,
            vx: vec![0.0; m],
            vy: vec![0.0; m],
            w: vec![1.0 / m as f32; m],
            norm: 1.0,
            spare: [vec![0.0; m], vec![0.0; m], vec![0.0; m], vec![0.0; m]],
            stream,
            frame: 0,
            normals,
            anchor: Anchor::default(),
            ancestors: vec![0; m],
            kernels: Level::detected(),
        }
    }

    /// The same filter on vector kernels of at most `level` (for comparisons: every
    /// level gives the same bits).
    pub fn with_kernels(mut self, level: Level) -> Self {
        self.kernels = level.min(Level::detected());
        self
    }

    /// One frame: predict (except on the first), weigh, estimate, resample if needed.
    pub fn step(&mut self, map: &EdgeView<'_>) -> Estimate {
        let draws = self.stream.child(self.frame);
        let (predict, first) = (self.frame > 0, self.frame == 0);
        self.frame += 1;
        // The resampling offset comes from the next frame's stream (its own index there).
        let resampling = self.stream.child(self.frame);
        self.pass(map, draws, resampling, predict, first)
    }

    /// Weighs the frame just stepped on `passes` more times, each after a prediction
    /// whose velocity is then set back to zero; returns the last estimate. On the first
    /// frame the cloud starts uniform over the ROI and only the few particles that land
    /// within the likelihood's width of the edge carry weight, so that frame's estimate,
    /// the reference every displacement is taken from, has a Monte Carlo error several
    /// times a later frame's (the sharp square: a 0.010–0.015 px offset on every sample
    /// of a series, at M = 5000). Settling gives the first frame a cloud like a later
    /// frame's. The draws come from a stream of their own, so the frames' draws are
    /// those of a filter that did not settle.
    pub fn settle(&mut self, map: &EdgeView<'_>, passes: u32) -> Option<Estimate> {
        let settle = self.stream.child(SETTLE_STREAM);
        let mut last = None;
        for pass in 0..passes as u64 {
            let draws = settle.child(2 * pass);
            let resampling = settle.child(2 * pass + 1);
            last = Some(self.pass(map, draws, resampling, true, false));
            self.vx.fill(0.0);
            self.vy.fill(0.0);
        }
        last
    }

    fn pass(
        &mut self,
        map: &EdgeView<'_>,
        draws: Stream,
        resampling: Stream,
        predict: bool,
        first: bool,
    ) -> Estimate {
        assert!(map.is_valid(), "an edge map smaller than its stated size");
        let params = self.params;
        let (width, height) = (self.width, self.height);
        let normals = &*self.normals;
        let norm = self.norm;
        let anchor = self.anchor;
        let kernels = self.kernels;
        let sums: Vec<Sums> = self
            .x
            .par_chunks_mut(CHUNK)
            .zip(self.y.par_chunks_mut(CHUNK))
            .zip(self.vx.par_chunks_mut(CHUNK))
            .zip(self.vy.par_chunks_mut(CHUNK))
            .zip(self.w.par_chunks_mut(CHUNK))
            .enumerate()
            .with_min_len(CHUNKS_PER_TASK)
            .map(|(c, ((((x, y), vx), vy), w))| {
                let ctx = Weigh {
                    params: &params,
                    map,
                    normals,
                    draws,
                    predict,
                    anchor,
                    width,
                    height,
                    norm,
                    base: c * CHUNK,
                    kernels,
                };
                ctx.run(x, y, vx, vy, w)
            })
            .collect();
        let total = sums.iter().copied().fold(Sums::default(), Sums::add);
        self.finish(total, &sums, resampling, first)
    }

    /// Normalises the weights (eq. 18, lazily through `norm`), forms the estimate, and
    /// resamples if needed; `chunks` are the step's per-chunk sums, whose Σ w place each
    /// chunk's slots.
    fn finish(&mut self, s: Sums, chunks: &[Sums], resampling: Stream, first: bool) -> Estimate {
        let m = self.params.particles as f64;
        if !(s.w > 0.0 && s.w.is_finite()) {
            // No particle sees an edge: keep the cloud, weigh it evenly.
            self.w.iter_mut().for_each(|w| *w = 1.0 / m as f32);
            self.norm = 1.0;
            let (mx, my) = (mean(&self.x), mean(&self.y));
            return Estimate {
                x: mx,
                y: my,
                spread_x: f64::NAN,
                spread_y: f64::NAN,
                ess: 0.0,
                gain_x: 1.0,
                gain_y: 1.0,
            };
        }
        let inv = 1.0 / s.w;
        self.norm = inv;
        let (mx, my) = (s.wx * inv, s.wy * inv);
        let (vx, vy) = (
            (s.wxx * inv - mx * mx).max(0.0),
            (s.wyy * inv - my * my).max(0.0),
        );
        let ess = 1.0 / (s.ww * inv * inv);
        if first {
            self.anchor = Anchor::from_first_posterior(
                self.params.along_edge_pull,
                self.width,
                self.height,
                vx,
                vy,
                s.wxy * inv - mx * my,
            );
        }
        let ((x, gain_x), (y, gain_y)) = match self.params.estimate {
            EstimateKind::PosteriorMean => ((mx, 1.0), (my, 1.0)),
            EstimateKind::Corrected => {
                let pinv = 1.0 / s.p;
                let (px, py) = (s.px * pinv, s.py * pinv);
                (
                    corrected(px, (s.pxx * pinv - px * px).max(0.0), mx, vx),
                    corrected(py, (s.pyy * pinv - py * py).max(0.0), my, vy),
                )
            }
        };
        let estimate = Estimate {
            x,
            y,
            spread_x: vx.sqrt(),
            spread_y: vy.sqrt(),
            ess,
            gain_x,
            gain_y,
        };
        if ess < self.params.resample_below as f64 * m {
            let totals: Vec<f64> = chunks.iter().map(|c| c.w).collect();
            self.resample(&totals, resampling);
        }
        estimate
    }

    /// Systematic resampling: one uniform offset u0 ∈ [0, 1) and M evenly spaced pointers
    /// (u0 + k)·S/M into the cumulative unnormalised weight (S = Σ w). Particle j takes
    /// the pointers in (C_{j−1}, C_j], i.e. the slots from `slots_below(C_{j−1})` on (see
    /// [`Resampling`]). Chunks find their own slots from the cumulative weight at their
    /// start and fill them in parallel into the spare buffers (no allocation), which then
    /// become the live ones. The partition into chunks is fixed, so the picks do not
    /// depend on the thread count.
    fn resample(&mut self, chunk_totals: &[f64], draws: Stream) {
        let m = self.params.particles;
        let plan = Resampling::new(chunk_totals, draws.uniform(u64::MAX), m, self.kernels);
        let bounds = &plan.bounds;
        let [sx, sy, svx, svy] = &mut self.spare;
        let (x, y, vx, vy, w) = (&self.x, &self.y, &self.vx, &self.vy, &self.w);
        let ancestors = split_at_bounds(&mut self.ancestors, bounds);
        split_at_bounds(sx, bounds)
            .into_par_iter()
            .zip(split_at_bounds(sy, bounds))
            .zip(split_at_bounds(svx, bounds))
            .zip(split_at_bounds(svy, bounds))
            .zip(ancestors)
            .enumerate()
            .with_min_len(CHUNKS_PER_TASK)
            .for_each(|(c, ((((ox, oy), ovx), ovy), anc))| {
                let first = c * CHUNK;
                let last = ((c + 1) * CHUNK).min(m);
                plan.first_slots(c, &w[first..last], first as u32, anc);
                copy_picks(
                    plan.kernels,
                    first as u32,
                    anc,
                    [x, y, vx, vy],
                    [ox, oy, ovx, ovy],
                );
            });
        std::mem::swap(&mut self.x, sx);
        std::mem::swap(&mut self.y, sy);
        std::mem::swap(&mut self.vx, svx);
        std::mem::swap(&mut self.vy, svy);
        self.w.iter_mut().for_each(|w| *w = 1.0 / m as f32);
        self.norm = 1.0;
    }
}

fn mean(v: &[f32]) -> f64 {
    v.iter().map(|&x| x as f64).sum::<f64>() / v.len().max(1) as f64
}

/// Runs a filter over a sequence of edge maps; the plain entry point for one ROI.
pub fn track<'a>(
    params: FilterParams,
    width: usize,
    height: usize,
    stream: Stream,
    maps: impl IntoIterator<Item = EdgeView<'a>>,
) -> Vec<Estimate> {
    let normals = std::sync::Arc::new(NormalTable::new());
    let mut filter = ParticleFilter::new(params, width, height, stream, normals);
    maps.into_iter().map(|m| filter.step(&m)).collect()
}

#[cfg(test)]
mod tests;
