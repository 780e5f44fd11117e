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

mod kernels;
#[cfg(target_arch = "x86_64")]
use kernels::{avx2, avx512};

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
    /// the sub-pixel field, 2.5 px on the map; see above).
    #[inline(always)]
    pub fn position_noise(&self) -> f32 {
        self.position_noise_px.unwrap_or(match self.reading {
            Reading::Subpixel => 0.3,
            Reading::Map => 2.5,
        })
    }
}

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

/// The prediction of eq. 12 for one particle: velocity noise, the along-edge pull on the
/// velocity, the constant-velocity move with position noise, the pull on the position,
/// reflection into the ROI. `nrm` holds four standard normals. Shared by the chunked
/// filter and the scalar reference, so both compute the same bits.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn predict_one(
    p: &FilterParams,
    a: &Anchor,
    nrm: [f32; 4],
    x: &mut f32,
    y: &mut f32,
    vx: &mut f32,
    vy: &mut f32,
    width: f32,
    height: f32,
) {
    let mut ux = *vx + p.velocity_noise_px * nrm[2];
    let mut uy = *vy + p.velocity_noise_px * nrm[3];
    let sv = a.k * (ux * a.tx + uy * a.ty);
    ux -= sv * a.tx;
    uy -= sv * a.ty;
    let noise = p.position_noise();
    let mut px = *x + ux + noise * nrm[0];
    let mut py = *y + uy + noise * nrm[1];
    let sp = a.k * ((px - a.cx) * a.tx + (py - a.cy) * a.ty);
    px -= sp * a.tx;
    py -= sp * a.ty;
    *vx = ux;
    *vy = uy;
    *x = reflect(px, width);
    *y = reflect(py, height);
}

/// Lanes of the f64 sums in [`Weigh`]: particle i of a block adds to lane i mod LANES.
const LANES: usize = 8;

/// One chunk's share of a step, in passes over its particles: the draws
/// ([`NormalTable::fill`]); the prediction; the weights; the f64 sums, in [`LANES`]
/// lanes. With AVX2 each pass runs eight particles per instruction (four f64 lanes for the
/// sums, the maps read by gathers), with AVX-512 sixteen (eight), else one at a time
/// ([`kernels`]); every level gives the same bits.
/// Each particle's arithmetic is exactly the scalar reference's, so the f32 states are
/// bit-identical to it on any CPU; only the order of the f64 sums differs (fixed by the
/// chunk, so not by the thread count).
struct Weigh<'a> {
    params: &'a FilterParams,
    map: &'a EdgeView<'a>,
    normals: &'a NormalTable,
    draws: Stream,
    predict: bool,
    anchor: Anchor,
    width: f32,
    height: f32,
    norm: f64,
    /// Index of the chunk's first particle.
    base: usize,
    kernels: Level,
}

/// The sums of [`Sums`], one lane per particle of a block.
#[derive(Default)]
struct LaneSums {
    s: [[f64; LANES]; 12],
}

impl Weigh<'_> {
    fn run(
        &self,
        x: &mut [f32],
        y: &mut [f32],
        vx: &mut [f32],
        vy: &mut [f32],
        w: &mut [f32],
    ) -> Sums {
        #[cfg(target_arch = "x86_64")]
        match self.kernels.min(Level::detected()) {
            // SAFETY: the CPU has AVX-512 F and VL (the detected level says so).
            Level::Avx512 => return unsafe { avx512::run(self, x, y, vx, vy, w) },
            // SAFETY: the CPU has AVX2 (the detected level says so).
            Level::Avx2 => return unsafe { avx2::run(self, x, y, vx, vy, w) },
            Level::Portable => {}
        }
        self.blocks(
            x,
            y,
            vx,
            vy,
            w,
            (
                |nrm, x, y, vx, vy| self.predict_portable(nrm, x, y, vx, vy),
                |prev, x, y, w| weigh_portable(self.map, self.params, prev, x, y, w),
                lane_sums_portable,
            ),
        )
    }

    /// [`predict_one`] over a chunk, one particle at a time.
    fn predict_portable(
        &self,
        nrm: &[[f32; CHUNK]; 4],
        x: &mut [f32],
        y: &mut [f32],
        vx: &mut [f32],
        vy: &mut [f32],
    ) {
        for i in 0..x.len() {
            predict_one(
                self.params,
                &self.anchor,
                [nrm[0][i], nrm[1][i], nrm[2][i], nrm[3][i]],
                &mut x[i],
                &mut y[i],
                &mut vx[i],
                &mut vy[i],
                self.width,
                self.height,
            );
        }
    }

    // The loops index several per-particle arrays in step; zipped iterators would hide it.
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    fn blocks(
        &self,
        x: &mut [f32],
        y: &mut [f32],
        vx: &mut [f32],
        vy: &mut [f32],
        w: &mut [f32],
        (move_, weigh, sum): (
            impl Fn(&[[f32; CHUNK]; 4], &mut [f32], &mut [f32], &mut [f32], &mut [f32]),
            impl Fn(&[f32], &[f32], &[f32], &mut [f32]),
            impl Fn(&[f32], &[f32], &[f32], &[f32]) -> LaneSums,
        ),
    ) -> Sums {
        let n = x.len().min(CHUNK);
        let (x, y, vx, vy, w) = (
            &mut x[..n],
            &mut y[..n],
            &mut vx[..n],
            &mut vy[..n],
            &mut w[..n],
        );
        // Pass 1, particle by particle with no branches and no calls: vectorisable.
        let mut prev = [0f32; CHUNK];
        if self.predict {
            // The draws first (integer hashing and table reads), then the arithmetic in a
            // loop of its own, which the compiler turns into vector code.
            let mut nrm = [[0f32; CHUNK]; 4];
            self.normals
                .fill_at(self.kernels, self.draws, self.base as u64, n, &mut nrm);
            move_(&nrm, x, y, vx, vy);
        }
        for i in 0..n {
            prev[i] = (w[i] as f64 * self.norm) as f32;
        }
        weigh(&prev[..n], x, y, w);
        // Pass 2: the f64 sums, one lane per particle of a block of LANES, then the tail.
        let full = n - n % LANES;
        let lanes = sum(&prev[..full], &x[..full], &y[..full], &w[..full]);
        let mut t = [0f64; 12];
        for (total, lane) in t.iter_mut().zip(&lanes.s) {
            *total = lane.iter().sum();
        }
        for i in full..n {
            for (total, v) in t.iter_mut().zip(terms(prev[i], x[i], y[i], w[i])) {
                *total += v;
            }
        }
        Sums {
            p: t[0],
            px: t[1],
            py: t[2],
            pxx: t[3],
            pyy: t[4],
            w: t[5],
            wx: t[6],
            wy: t[7],
            wxx: t[8],
            wyy: t[9],
            ww: t[10],
            wxy: t[11],
        }
    }
}

/// w[i] ← prev[i] · likelihood at (x[i], y[i]), one particle at a time.
#[inline(always)]
fn weigh_portable(
    map: &EdgeView<'_>,
    params: &FilterParams,
    prev: &[f32],
    x: &[f32],
    y: &[f32],
    w: &mut [f32],
) {
    for i in 0..w.len() {
        w[i] = prev[i] * likelihood(params, map.sample(x[i], y[i]));
    }
}

/// Σ w over a chunk exactly as [`Weigh`] sums it (lanes, then the lanes in order, then
/// the tail): the chunk totals the scalar reference resamples with.
fn chunk_total(w: &[f32]) -> f64 {
    let full = w.len() - w.len() % LANES;
    let mut lanes = [0f64; LANES];
    for b in (0..full).step_by(LANES) {
        for (k, lane) in lanes.iter_mut().enumerate() {
            *lane += w[b + k] as f64;
        }
    }
    let mut total: f64 = lanes.iter().sum();
    for &v in &w[full..] {
        total += v as f64;
    }
    total
}

/// The f64 sums of [`Sums`] over whole blocks of [`LANES`] particles, particle i adding to
/// lane i mod LANES (the prior's weight `prev`, the posterior's `w`).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn lane_sums_portable(prev: &[f32], x: &[f32], y: &[f32], w: &[f32]) -> LaneSums {
    let mut lanes = LaneSums::default();
    for b in (0..w.len() - w.len() % LANES).step_by(LANES) {
        for k in 0..LANES {
            let i = b + k;
            for (sum, v) in lanes.s.iter_mut().zip(terms(prev[i], x[i], y[i], w[i])) {
                sum[k] += v;
            }
        }
    }
    lanes
}

/// The twelve f64 terms one particle adds to the sums, in [`LaneSums`] order: the prior's
/// weight p, p·x, p·y, p·x², p·y², then the posterior's w, w·x, w·y, w·x², w·y², w²,
/// w·x·y. The vector kernels form the same products in the same order.
#[inline(always)]
fn terms(prev: f32, x: f32, y: f32, w: f32) -> [f64; 12] {
    let (pd, xd, yd, wd) = (prev as f64, x as f64, y as f64, w as f64);
    [
        pd,
        pd * xd,
        pd * yd,
        pd * xd * xd,
        pd * yd * yd,
        wd,
        wd * xd,
        wd * yd,
        wd * xd * xd,
        wd * yd * yd,
        wd * wd,
        wd * xd * yd,
    ]
}

/// Reflects `v` into [0, limit).
#[inline(always)]
fn reflect(v: f32, limit: f32) -> f32 {
    let r = v.abs();
    let r = if r >= limit {
        2.0 * limit - r - 1e-3
    } else {
        r
    };
    r.clamp(0.0, limit - 1e-3)
}

#[inline(always)]
fn likelihood(params: &FilterParams, value: f32) -> f32 {
    let zeta = (params.target - value).abs();
    let d = zeta - params.mu;
    exp_nonpositive(-d * d * (0.5 / (params.sigma_rgb * params.sigma_rgb)))
}

/// e^x for x ≤ 0, to within 2 ulp of f32 (0 below −87): x = n·ln 2 + r with
/// |r| ≤ ln 2 / 2, e^r by its degree-7 Taylor polynomial, 2^n from the exponent bits.
/// Inline and branch-free, unlike the libm call it replaces (a fifth of the filter's
/// time); plain IEEE operations, so every machine computes the same bits.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split so that n·LN2_HI is exact for the n that occur.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding and subtracting 1.5·2^23 rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    // min then max rather than clamp: a NaN comes out as 1, exactly as in the vector code.
    #[allow(clippy::manual_clamp)]
    let x = x.min(0.0).max(-87.0);
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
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

/// A systematic resampling's plan. Pointer k is (u0 + k)·S/M; the number of pointers at
/// or below a cumulative weight C is `slots_below(C)` = ⌊C·M/S − u0⌋ + 1 (within
/// [0, M]), so particle j, whose weight spans (C_{j−1}, C_j], owns the slots from
/// `slots_below(C_{j−1})` to `slots_below(C_j)`. The cumulative weight runs per chunk:
/// C = the chunk's start (from the chunk totals the weighing pass summed) + the chunk's
/// own running sum, taken by blocks of [`SCAN`]. The two sums may differ in the last bits at
/// a chunk's end, so each chunk keeps to its own slots, [its start's slot, the next
/// chunk's): a slot past them is the next chunk's, and one its particles do not reach
/// takes its last particle. The scalar reference resamples with the same arithmetic.
pub(crate) struct Resampling {
    /// Cumulative weight at each chunk's start.
    starts: Vec<f64>,
    scale: f64,
    u0: f64,
    m: usize,
    /// Each chunk's first slot, then M.
    bounds: Vec<usize>,
    kernels: Level,
}

impl Resampling {
    fn new(chunk_totals: &[f64], u0: f64, m: usize, kernels: Level) -> Self {
        let mut starts = Vec::with_capacity(chunk_totals.len());
        let mut acc = 0.0;
        for t in chunk_totals {
            starts.push(acc);
            acc += t;
        }
        let mut plan = Resampling {
            starts,
            scale: m as f64 / acc,
            u0,
            m,
            bounds: Vec::new(),
            kernels: kernels.min(Level::detected()),
        };
        let mut bounds: Vec<usize> = std::iter::once(0)
            .chain(plan.starts[1..].iter().map(|&c| plan.slots_below(c)))
            .collect();
        bounds.push(m);
        plan.bounds = bounds;
        plan
    }

    /// `slots_below(C)`; the argument is above −1 (u0 < 1), so truncation is the floor,
    /// and a cast saturates at 0.
    #[inline(always)]
    fn slots_below(&self, c: f64) -> usize {
        // Through i64, which x86 converts in one instruction (usize takes a branch); the
        // same value as `as usize` then `min(m)` for every input, NaN (0) included.
        ((c * self.scale - self.u0 + 1.0) as i64).clamp(0, self.m as i64) as usize
    }

    /// The ancestors of chunk `c`'s slots, into `out` (one per slot): every particle
    /// writes its index at its first slot, in order, so a slot ends with the last
    /// particle that starts there, the one whose weight reaches past it; slots no
    /// particle starts at (inside a heavy particle's run) take the index before them.
    /// Branch-free but for the end of the chunk's slots.
    fn ancestors(&self, c: usize, w: &[f32], first: u32, out: &mut [u32]) {
        self.first_slots(c, w, first, out);
        let mut running = first;
        for a in out.iter_mut() {
            running = running.max(*a);
            *a = running;
        }
    }

    /// Each particle's index at its first slot (0 elsewhere): [`Self::ancestors`] before
    /// the running maximum, which the filter takes while it copies. The whole blocks of
    /// [`SCAN`] particles go to the kernels, the rest one at a time.
    fn first_slots(&self, c: usize, w: &[f32], first: u32, out: &mut [u32]) {
        let n = out.len();
        if n == 0 {
            return;
        }
        assert!(n < i32::MAX as usize && self.m < i32::MAX as usize);
        out.fill(0);
        let full = w.len() - w.len() % SCAN;
        let blocks = &w[..full];
        // The running weight after the whole blocks.
        let offset = match self.kernels {
            // SAFETY: the CPU has AVX-512 F and VL (the level is at most the detected one).
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => unsafe { self.slots_avx512(c, blocks, first, out) },
            // SAFETY: the CPU has AVX2 (the level is at most the detected one).
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => unsafe { self.slots_avx2(c, blocks, first, out) },
            _ => self.slots_portable(c, blocks, first, 0.0, out),
        };
        self.slots_portable(c, &w[full..], first + full as u32, offset, out);
    }

    /// [`Self::first_slots`] one particle at a time, for particles `first`… of chunk
    /// `c` whose running weight within the chunk starts at `offset`; returns it at their
    /// end. A last block shorter than [`SCAN`] is scanned as if zero-padded.
    fn slots_portable(&self, c: usize, w: &[f32], first: u32, offset: f64, out: &mut [u32]) -> f64 {
        let (lo, n, start) = (self.bounds[c], out.len(), self.starts[c]);
        let mut offset = offset;
        for (b, block) in w.chunks(SCAN).enumerate() {
            let (before, total) = block_scan(block);
            for (k, &within) in before[..block.len()].iter().enumerate() {
                let slot = self.slots_below(start + (offset + within)).wrapping_sub(lo);
                if slot < n {
                    out[slot] = first + (SCAN * b + k) as u32;
                }
            }
            offset += total;
        }
        offset
    }

    /// [`Self::slots_portable`] with AVX2: a block's scan and slots in two vectors of four
    /// f64 (the same operations), its writes one at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn slots_avx2(&self, c: usize, w: &[f32], first: u32, out: &mut [u32]) -> f64 {
        use std::arch::x86_64::*;
        const _: () = assert!(SCAN == 8);
        let (lo, n) = (self.bounds[c], out.len());
        let zero = _mm256_setzero_pd();
        // The eight lanes (l, h) shifted up by one lane, zero in.
        let shift1 = |l: __m256d, h: __m256d| {
            (
                _mm256_blend_pd::<0b0001>(_mm256_permute4x64_pd::<0b10_01_00_00>(l), zero),
                _mm256_blend_pd::<0b0001>(
                    _mm256_permute4x64_pd::<0b10_01_00_00>(h),
                    _mm256_permute4x64_pd::<0b11_11_11_11>(l),
                ),
            )
        };
        let (start, scale) = (_mm256_set1_pd(self.starts[c]), _mm256_set1_pd(self.scale));
        let (u0, one) = (_mm256_set1_pd(self.u0), _mm256_set1_pd(1.0));
        let (floor, m) = (_mm_setzero_si128(), _mm_set1_epi32(self.m as i32));
        let lo_i = _mm_set1_epi32(lo as i32);
        let mut offset = zero;
        let full = w.len() - w.len() % SCAN;
        for b in (0..full).step_by(SCAN) {
            let mut slots = [0u32; SCAN];
            // SAFETY: b + 8 ≤ full ≤ w.len(); the stores go to a local array of 8.
            unsafe {
                let l = _mm256_cvtps_pd(_mm_loadu_ps(w.as_ptr().add(b)));
                let h = _mm256_cvtps_pd(_mm_loadu_ps(w.as_ptr().add(b + 4)));
                let (sl, sh) = shift1(l, h);
                let (l, h) = (_mm256_add_pd(l, sl), _mm256_add_pd(h, sh));
                let (sl, sh) = (
                    _mm256_permute2f128_pd::<0x08>(l, l),
                    _mm256_permute2f128_pd::<0x21>(l, h),
                );
                let (l, h) = (_mm256_add_pd(l, sl), _mm256_add_pd(h, sh));
                let (l, h) = (_mm256_add_pd(l, zero), _mm256_add_pd(h, l));
                let (bl, bh) = shift1(l, h);
                for (k, before) in [bl, bh].into_iter().enumerate() {
                    let cum = _mm256_add_pd(start, _mm256_add_pd(offset, before));
                    let t = _mm256_add_pd(_mm256_sub_pd(_mm256_mul_pd(cum, scale), u0), one);
                    let slot = _mm_min_epi32(_mm_max_epi32(_mm256_cvttpd_epi32(t), floor), m);
                    _mm_storeu_si128(
                        slots.as_mut_ptr().add(4 * k) as *mut __m128i,
                        _mm_sub_epi32(slot, lo_i),
                    );
                }
                offset = _mm256_add_pd(offset, _mm256_permute4x64_pd::<0b11_11_11_11>(h));
            }
            for (k, &slot) in slots.iter().enumerate() {
                if (slot as usize) < n {
                    out[slot as usize] = first + (b + k) as u32;
                }
            }
        }
        _mm256_cvtsd_f64(offset)
    }

    /// [`Self::slots_portable`] with AVX-512, a block of [`SCAN`] particles per
    /// vector: the same scan, the same f64 operations, so the same slots; a block's
    /// writes go out by one scatter, whose overlapping lanes land in lane order, so a slot
    /// keeps the last particle that starts there, as in the one-at-a-time loop.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl")]
    fn slots_avx512(&self, c: usize, w: &[f32], first: u32, out: &mut [u32]) -> f64 {
        use std::arch::x86_64::*;
        const _: () = assert!(SCAN == 8);
        let (lo, n) = (self.bounds[c], out.len());
        let zero = _mm512_setzero_pd();
        // Lane k takes lane k − d (0 below d): the scan's shifted copy.
        let shift = |v: __m512d, d: i32| -> __m512d {
            let (v, z) = (_mm512_castpd_si512(v), _mm512_castpd_si512(zero));
            _mm512_castsi512_pd(match d {
                1 => _mm512_alignr_epi64::<7>(v, z),
                2 => _mm512_alignr_epi64::<6>(v, z),
                _ => _mm512_alignr_epi64::<4>(v, z),
            })
        };
        let (start, scale) = (_mm512_set1_pd(self.starts[c]), _mm512_set1_pd(self.scale));
        let (u0, one) = (_mm512_set1_pd(self.u0), _mm512_set1_pd(1.0));
        let (m, lo_i, n_i) = (
            _mm256_set1_epi32(self.m as i32),
            _mm256_set1_epi32(lo as i32),
            _mm256_set1_epi32(n as i32),
        );
        let last = _mm512_set1_epi64(SCAN as i64 - 1);
        let mut index = _mm256_add_epi32(
            _mm256_set1_epi32(first as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        );
        let step = _mm256_set1_epi32(SCAN as i32);
        let mut offset = zero;
        let full = w.len() - w.len() % SCAN;
        for b in (0..full).step_by(SCAN) {
            // SAFETY: b + 8 ≤ full ≤ w.len(); the scatter writes only lanes whose slot is
            // below n = out.len() (the mask), as unsigned 32-bit indices.
            unsafe {
                let v = _mm512_cvtps_pd(_mm256_loadu_ps(w.as_ptr().add(b)));
                let v = _mm512_add_pd(v, shift(v, 1));
                let v = _mm512_add_pd(v, shift(v, 2));
                let v = _mm512_add_pd(v, shift(v, 4));
                let cum = _mm512_add_pd(start, _mm512_add_pd(offset, shift(v, 1)));
                let t = _mm512_add_pd(_mm512_sub_pd(_mm512_mul_pd(cum, scale), u0), one);
                let slot = _mm256_sub_epi32(_mm256_min_epi32(_mm512_cvttpd_epi32(t), m), lo_i);
                let inside = _mm256_cmplt_epu32_mask(slot, n_i);
                _mm256_mask_i32scatter_epi32::<4>(
                    out.as_mut_ptr() as *mut i32,
                    inside,
                    slot,
                    index,
                );
                offset = _mm512_add_pd(offset, _mm512_permutexvar_pd(last, v));
            }
            index = _mm256_add_epi32(index, step);
        }
        _mm512_cvtsd_f64(offset)
    }
}

/// Particles per block of the resampler's running weight.
const SCAN: usize = 8;

/// The running weight before each particle of a block of up to [`SCAN`] (zero-padded),
/// and the block's total, taken the way a vector unit takes it: three steps of adding
/// the block shifted by 1, 2 and 4 lanes. The sums within a block do not wait on the
/// block before, so only one addition per block is on the critical path.
#[inline(always)]
fn block_scan(block: &[f32]) -> ([f64; SCAN], f64) {
    const _: () = assert!(SCAN == 8);
    let a: [f64; SCAN] = match block.try_into() {
        Ok(full) => <[f32; SCAN]>::map(full, f64::from),
        Err(_) => std::array::from_fn(|k| block.get(k).map_or(0.0, |&w| w as f64)),
    };
    // Written out, so that every value stays in a register; + 0.0 where the vector unit
    // adds a lane shifted in from outside the block.
    let [a0, a1, a2, a3, a4, a5, a6, a7] = a;
    let (b0, b1, b2, b3) = (a0 + 0.0, a1 + a0, a2 + a1, a3 + a2);
    let (b4, b5, b6, b7) = (a4 + a3, a5 + a4, a6 + a5, a7 + a6);
    let (c0, c1, c2, c3) = (b0 + 0.0, b1 + 0.0, b2 + b0, b3 + b1);
    let (c4, c5, c6, c7) = (b4 + b2, b5 + b3, b6 + b4, b7 + b5);
    let (e0, e1, e2, e3) = (c0 + 0.0, c1 + 0.0, c2 + 0.0, c3 + 0.0);
    let (e4, e5, e6, e7) = (c4 + c0, c5 + c1, c6 + c2, c7 + c3);
    ([0.0, e0, e1, e2, e3, e4, e5, e6], e7)
}

/// The resampler's copy for one chunk's slots: `anc` holds each particle's index at its
/// first slot (see [`Resampling::first_slots`]); slot i takes the state of the running
/// maximum of `anc[..=i]` (at least `first`), from `src` (x, y, vx, vy) into `dst`.
fn copy_picks(level: Level, first: u32, anc: &[u32], src: [&[f32]; 4], dst: [&mut [f32]; 4]) {
    let m = src[0].len();
    assert!(src.iter().all(|s| s.len() == m) && dst.iter().all(|d| d.len() == anc.len()));
    assert!((first as usize) < m && m <= i32::MAX as usize);
    #[cfg(target_arch = "x86_64")]
    if level.min(Level::detected()) == Level::Avx512 {
        // SAFETY: the CPU has AVX-512 F and VL; the sources are m long (asserted), and
        // the kernel clamps its indices below m.
        unsafe { copy_picks_avx512(first, anc, src, dst) };
        return;
    }
    copy_picks_portable(first, anc, src, dst);
}

fn copy_picks_portable(first: u32, anc: &[u32], src: [&[f32]; 4], dst: [&mut [f32]; 4]) {
    let n = anc.len();
    let [sx, sy, svx, svy] = src;
    let [ox, oy, ovx, ovy] = dst;
    let (ox, oy, ovx, ovy) = (&mut ox[..n], &mut oy[..n], &mut ovx[..n], &mut ovy[..n]);
    // Indices clamped below the sources' length, as in the vector copy: valid picks
    // always are, and the clamp lets the compiler drop the bounds checks.
    let last = sx.len() - 1;
    let (sx, sy, svx, svy) = (&sx[..=last], &sy[..=last], &svx[..=last], &svy[..=last]);
    let mut j = first as usize;
    for i in 0..n {
        j = j.max(anc[i] as usize);
        let k = j.min(last);
        ox[i] = sx[k];
        oy[i] = sy[k];
        ovx[i] = svx[k];
        ovy[i] = svy[k];
    }
}

/// [`copy_picks`] sixteen slots at a time: the running maximum by four shifted maxima
/// and a carry, the states read by gathers (at indices clamped below the sources'
/// length, which valid picks always are, so that a bad one cannot read outside them).
///
/// # Safety
/// The CPU has AVX-512 F and VL; the four sources have one length, at most `i32::MAX`,
/// and `first` is below it; each destination is `anc.len()` long.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl")]
unsafe fn copy_picks_avx512(first: u32, anc: &[u32], src: [&[f32]; 4], dst: [&mut [f32]; 4]) {
    use std::arch::x86_64::*;
    let n = anc.len();
    let full = n - n % 16;
    let zero = _mm512_setzero_si512();
    let last = _mm512_set1_epi32(15);
    let mut running = _mm512_set1_epi32(first as i32);
    let top = _mm512_set1_epi32(src[0].len() as i32 - 1);
    let [ox, oy, ovx, ovy] = dst;
    for b in (0..full).step_by(16) {
        // SAFETY: b + 16 ≤ full ≤ n, the length of anc and of every destination; the
        // gathered indices are maxima of indices below the sources' length.
        unsafe {
            let a = _mm512_loadu_si512(anc.as_ptr().add(b) as *const _);
            let a = _mm512_max_epu32(a, _mm512_alignr_epi32::<15>(a, zero));
            let a = _mm512_max_epu32(a, _mm512_alignr_epi32::<14>(a, zero));
            let a = _mm512_max_epu32(a, _mm512_alignr_epi32::<12>(a, zero));
            let a = _mm512_max_epu32(a, _mm512_alignr_epi32::<8>(a, zero));
            let a = _mm512_max_epu32(a, running);
            running = _mm512_permutexvar_epi32(last, a);
            let a = _mm512_min_epu32(a, top);
            for (s, d) in src.iter().zip([&mut *ox, &mut *oy, &mut *ovx, &mut *ovy]) {
                let v = _mm512_i32gather_ps::<4>(a, s.as_ptr());
                _mm512_storeu_ps(d.as_mut_ptr().add(b), v);
            }
        }
    }
    // The tail one at a time, from the running maximum so far.
    let carry = _mm_cvtsi128_si32(_mm512_castsi512_si128(running)) as u32;
    copy_picks_portable(
        carry,
        &anc[full..],
        src,
        [
            &mut ox[full..],
            &mut oy[full..],
            &mut ovx[full..],
            &mut ovy[full..],
        ],
    );
}

/// `v` cut into consecutive slices at `bounds` (which start at 0 and end at v.len()).
fn split_at_bounds<'a, T>(v: &'a mut [T], bounds: &[usize]) -> Vec<&'a mut [T]> {
    let mut out = Vec::with_capacity(bounds.len().saturating_sub(1));
    let mut rest = v;
    for pair in bounds.windows(2) {
        let (head, tail) = std::mem::take(&mut rest).split_at_mut(pair[1] - pair[0]);
        out.push(head);
        rest = tail;
    }
    out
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

#[doc(hidden)]
pub mod reference {
    //! The scalar reference: one particle at a time, in order, f64 sums, no chunks.
    use super::*;

    pub fn track(
        params: FilterParams,
        width: usize,
        height: usize,
        stream: Stream,
        maps: &[EdgeView<'_>],
    ) -> Vec<Estimate> {
        let normals = NormalTable::new();
        let m = params.particles;
        let init = stream.child(u64::MAX);
        let mut x: Vec<f32> = (0..m)
            .map(|i| (init.uniform(2 * i as u64) * width as f64) as f32)
            .collect();
        let mut y: Vec<f32> = (0..m)
            .map(|i| (init.uniform(2 * i as u64 + 1) * height as f64) as f32)
            .collect();
        let mut vx = vec![0f32; m];
        let mut vy = vec![0f32; m];
        let mut w = vec![1.0 / m as f32; m];
        let mut out = Vec::new();
        let mut anchor = Anchor::default();
        for (frame, map) in maps.iter().enumerate() {
            assert!(map.is_valid(), "an edge map smaller than its stated size");
            let draws = stream.child(frame as u64);
            let mut sums = [0f64; 6];
            let mut prior = [0f64; 5];
            for i in 0..m {
                if frame > 0 {
                    let n = normals.four(draws.bits(i as u64));
                    predict_one(
                        &params,
                        &anchor,
                        n,
                        &mut x[i],
                        &mut y[i],
                        &mut vx[i],
                        &mut vy[i],
                        width as f32,
                        height as f32,
                    );
                }
                let (pd, xd, yd) = (w[i] as f64, x[i] as f64, y[i] as f64);
                prior[0] += pd;
                prior[1] += pd * xd;
                prior[2] += pd * yd;
                prior[3] += pd * xd * xd;
                prior[4] += pd * yd * yd;
                w[i] *= likelihood(&params, map.sample(x[i], y[i]));
                let wd = w[i] as f64;
                sums[0] += wd;
                sums[1] += wd * xd;
                sums[2] += wd * yd;
                sums[3] += wd * xd * xd;
                sums[4] += wd * yd * yd;
                sums[5] += wd * xd * yd;
            }
            let inv = 1.0 / sums[0];
            let raw = w.clone();
            let mut ww = 0.0;
            for wi in w.iter_mut() {
                let n = *wi as f64 * inv;
                ww += n * n;
                *wi = n as f32;
            }
            let (mx, my) = (sums[1] * inv, sums[2] * inv);
            let (var_x, var_y) = (
                (sums[3] * inv - mx * mx).max(0.0),
                (sums[4] * inv - my * my).max(0.0),
            );
            let ess = 1.0 / ww;
            if frame == 0 {
                anchor = Anchor::from_first_posterior(
                    params.along_edge_pull,
                    width as f32,
                    height as f32,
                    var_x,
                    var_y,
                    sums[5] * inv - mx * my,
                );
            }
            let pinv = 1.0 / prior[0];
            let (px, py) = (prior[1] * pinv, prior[2] * pinv);
            let (cx, gain_x) = corrected(px, (prior[3] * pinv - px * px).max(0.0), mx, var_x);
            let (cy, gain_y) = corrected(py, (prior[4] * pinv - py * py).max(0.0), my, var_y);
            out.push(Estimate {
                x: cx,
                y: cy,
                spread_x: var_x.sqrt(),
                spread_y: var_y.sqrt(),
                ess,
                gain_x,
                gain_y,
            });
            if ess < params.resample_below as f64 * m as f64 {
                let totals: Vec<f64> = raw.chunks(CHUNK).map(chunk_total).collect();
                let plan = Resampling::new(
                    &totals,
                    stream.child(frame as u64 + 1).uniform(u64::MAX),
                    m,
                    Level::Portable,
                );
                let mut picks = vec![0u32; m];
                for (c, chunk) in raw.chunks(CHUNK).enumerate() {
                    let (lo, hi) = (plan.bounds[c], plan.bounds[c + 1]);
                    plan.ancestors(c, chunk, (c * CHUNK) as u32, &mut picks[lo..hi]);
                }
                let picks: Vec<usize> = picks.into_iter().map(|j| j as usize).collect();
                x = picks.iter().map(|&j| x[j]).collect();
                y = picks.iter().map(|&j| y[j]).collect();
                vx = picks.iter().map(|&j| vx[j]).collect();
                vy = picks.iter().map(|&j| vy[j]).collect();
                w = vec![1.0 / m as f32; m];
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 40×30 maps of a ridge wobbling 0.8 px about x = 20, `frames` of them.
    fn wobbling_ridge(frames: usize) -> Vec<Vec<f32>> {
        let centres: Vec<f64> = (0..frames)
            .map(|i| 20.0 + 0.8 * (i as f64 * 0.4).sin())
            .collect();
        ridge_maps(&centres, 40, 30)
    }

    /// A vertical ridge at x = c(t) with a Gaussian profile, as an edge model gives.
    fn ridge_maps(centres: &[f64], w: usize, h: usize) -> Vec<Vec<f32>> {
        centres
            .iter()
            .map(|c| {
                (0..w * h)
                    .map(|i| {
                        let x = (i % w) as f64 + 0.5;
                        (0.93 * (-(x - c).powi(2) / (2.0 * 1.2f64.powi(2))).exp()) as f32
                    })
                    .collect()
            })
            .collect()
    }

    fn views(maps: &[Vec<f32>], w: usize, h: usize) -> Vec<EdgeView<'_>> {
        maps.iter().map(|d| view(d, w, h)).collect()
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_vector_kernels_give_the_portable_kernels_bits() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 here; nothing to compare");
            return;
        }
        let s = Stream::new(3, 4);
        let (w, h) = (37usize, 23usize);
        let data: Vec<f32> = (0..w * h).map(|i| s.uniform(i as u64) as f32).collect();
        let map = EdgeView {
            data: &data,
            width: w,
            height: h,
            roi_x: 2,
            roi_y: 1,
        };
        let n = 1003; // not a multiple of 8 or 16: the tails go the portable way
        // Positions inside, outside and on the borders of the map, and one NaN.
        let mut x: Vec<f32> = (0..n)
            .map(|i| (s.uniform(10_000 + i as u64) * 44.0 - 4.0) as f32)
            .collect();
        let y: Vec<f32> = (0..n)
            .map(|i| (s.uniform(20_000 + i as u64) * 30.0 - 4.0) as f32)
            .collect();
        x[5] = f32::NAN;
        x[6] = 0.0;
        x[7] = (w - 1) as f32;
        let prev: Vec<f32> = (0..n)
            .map(|i| s.uniform(30_000 + i as u64) as f32)
            .collect();
        let params = FilterParams::map_reading();
        let mut a = vec![0f32; n];
        weigh_portable(&map, &params, &prev, &x, &y, &mut a);
        let mut kernels = vec![("AVX2", vec![0f32; n])];
        // SAFETY: the CPU has AVX2 (checked above).
        unsafe { avx2::weigh(&map, &params, &prev, &x, &y, &mut kernels[0].1) };
        if Level::detected() == Level::Avx512 {
            let mut b = vec![0f32; n];
            // SAFETY: the CPU has AVX-512 F (checked).
            unsafe { avx512::weigh(&map, &params, &prev, &x, &y, &mut b) };
            kernels.push(("AVX-512", b));
        }
        for (name, b) in &kernels {
            for i in 0..n {
                assert_eq!(
                    a[i].to_bits(),
                    b[i].to_bits(),
                    "{name}, particle {i}: {} vs {}",
                    a[i],
                    b[i]
                );
            }
        }
        // The exponential alone, over its whole range.
        for k in 0..=10_000 {
            let v = -90.0 * k as f32 / 10_000.0;
            // SAFETY: as above.
            let lanes: [f32; 8] = unsafe {
                std::mem::transmute(avx2::exp_nonpositive(std::arch::x86_64::_mm256_set1_ps(v)))
            };
            assert_eq!(lanes[0].to_bits(), exp_nonpositive(v).to_bits(), "e^{v}");
            if Level::detected() == Level::Avx512 {
                // SAFETY: the CPU has AVX-512 F (checked).
                let lanes: [f32; 16] = unsafe {
                    std::mem::transmute(avx512::exp_nonpositive(std::arch::x86_64::_mm512_set1_ps(
                        v,
                    )))
                };
                assert_eq!(lanes[0].to_bits(), exp_nonpositive(v).to_bits(), "e^{v}");
            }
        }
    }

    #[test]
    fn the_inline_exponential_matches_libm_to_two_ulp() {
        let mut worst = 0f64;
        for i in 0..=200_000 {
            let x = -87.0 * i as f32 / 200_000.0;
            let (got, want) = (exp_nonpositive(x) as f64, (x as f64).exp());
            worst = worst.max(((got - want) / want).abs());
        }
        assert!(worst < 2.5e-7, "relative error {worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        // Below −87 the answer is e^−87 (≈ 1.6e−38), the smallest it gives.
        assert_eq!(exp_nonpositive(-1e4), exp_nonpositive(-87.0));
    }

    #[test]
    fn the_chunked_parallel_filter_equals_the_scalar_reference() {
        let maps = wobbling_ridge(30);
        let params = FilterParams {
            particles: 3000,
            ..FilterParams::map_reading()
        };
        let fast = track(params, 40, 30, Stream::new(9, 1), views(&maps, 40, 30));
        let slow = reference::track(params, 40, 30, Stream::new(9, 1), &views(&maps, 40, 30));
        for (f, s) in fast.iter().zip(&slow) {
            // Same draws and same f32 states; only the f64 summation order differs.
            assert!(
                (f.x - s.x).abs() < 1e-9 && (f.y - s.y).abs() < 1e-9,
                "{f:?} vs {s:?}"
            );
            assert!((f.ess - s.ess).abs() / s.ess < 1e-9);
        }
    }

    /// The bias of the posterior mean as the edge moves through one pixel, on the built-in
    /// model's map of a step from 40 to 200 gray levels: the likelihood times the filter's
    /// own prior (a Gaussian of σ = the position noise, centred on the edge), integrated
    /// finely along a row, at 20 sub-pixel phases. The README's "up to about 0.01 px" of
    /// peak locking, with and without a lens blur of σ = 0.5 px; and the curve's slope at
    /// a pixel boundary, the gain error of tiny motions there: negative for a perfect step
    /// (the square's 0.02–0.2 px motions read 0.87–0.96), smaller behind the lens.
    #[test]
    fn sub_pixel_bias_stays_under_a_hundredth_of_a_pixel_and_its_slope_is_smaller_behind_a_lens() {
        let (w, h) = (48usize, 32usize);
        let params = FilterParams::map_reading();
        let s2 = (params.position_noise() as f64).powi(2);
        let curve = |psf: f64| {
            let mut worst = 0f64;
            let mut biases = Vec::new();
            for k in 0..20 {
                let c = 24.0 + k as f64 / 20.0;
                // The step at x = c of the map; the model's input carries 12 px more on
                // every side.
                let (iw, ih) = (w + 24, h + 24);
                let img: Vec<f32> = (0..iw * ih)
                    .map(|i| {
                        let x = (i % iw) as f64 - 12.0;
                        let cover = crate::synth::blurred_overlap(x, x + 1.0, c, 1e9, psf);
                        ((40.0 + 160.0 * cover) / 255.0) as f32
                    })
                    .collect();
                let e = crate::vision::edges::builtin::reference(&img, ih, iw);
                let map = view(&e, w, h);
                let (mut s, mut sx) = (0f64, 0f64);
                for j in 0..8000 {
                    let x = 14.0 + 20.0 * j as f64 / 8000.0;
                    let prior = (-(x - c).powi(2) / (2.0 * s2)).exp();
                    let l = likelihood(&params, map.sample(x as f32, 16.0)) as f64 * prior;
                    s += l;
                    sx += l * (x - c);
                }
                biases.push(sx / s);
            }
            // Relative to the mean: a constant offset is removed with the first frame.
            let mean = biases.iter().sum::<f64>() / biases.len() as f64;
            for b in &biases {
                worst = worst.max((b - mean).abs());
            }
            // The bias curve's slope where the edge crosses a pixel boundary: the gain
            // error of motions much smaller than a pixel about that position.
            (worst, (biases[1] - biases[19]) / 0.1)
        };
        let ((sharp, sharp_slope), (blurred, blurred_slope)) = (curve(0.0), curve(0.5));
        eprintln!(
            "sub-pixel bias: perfect step {sharp:.4} px (slope {sharp_slope:+.3} at a pixel boundary), lens blur 0.5 px {blurred:.4} px (slope {blurred_slope:+.3})"
        );
        assert!(sharp < 0.01 && blurred < 0.01, "{sharp} px, {blurred} px");
        // Measured −0.070 and +0.043.
        assert!(
            sharp_slope < 0.0 && blurred_slope.abs() < sharp_slope.abs(),
            "slopes {sharp_slope} and {blurred_slope}"
        );
    }

    #[test]
    fn a_moving_ridge_is_followed_to_a_few_hundredths_of_a_pixel() {
        let centres: Vec<f64> = (0..120)
            .map(|i| 20.0 + (i as f64 * std::f64::consts::TAU / 40.0).sin())
            .collect();
        let maps = ridge_maps(&centres, 40, 60);
        let est = track(
            FilterParams::map_reading(),
            40,
            60,
            Stream::new(3, 0),
            views(&maps, 40, 60),
        );
        let err: Vec<f64> = est.iter().zip(&centres).map(|(e, c)| e.x - c).collect();
        let mean = err.iter().sum::<f64>() / err.len() as f64;
        let rmse = (err.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / err.len() as f64).sqrt();
        assert!(rmse < 0.02, "rmse {rmse}");
    }

    /// A straight ridge through the map's centre at angle θ (radians from the x axis),
    /// whose crest brightens by `tilt` per px along it: where a free cloud would gather.
    fn oblique_ridge(w: usize, h: usize, theta: f64, tilt: f64) -> Vec<f32> {
        let (c, s) = (theta.cos(), theta.sin());
        (0..w * h)
            .map(|i| {
                let x = (i % w) as f64 + 0.5 - w as f64 / 2.0;
                let y = (i / w) as f64 + 0.5 - h as f64 / 2.0;
                let (along, across) = (x * c + y * s, -x * s + y * c);
                let crest = (0.8 + tilt * along).clamp(0.3, 0.97);
                (crest * (-(across * across) / (2.0 * 1.2f64.powi(2))).exp()) as f32
            })
            .collect()
    }

    fn view(map: &[f32], w: usize, h: usize) -> EdgeView<'_> {
        EdgeView {
            data: map,
            width: w,
            height: h,
            roi_x: 0,
            roi_y: 0,
        }
    }

    #[test]
    fn the_cloud_is_held_at_the_roi_s_centre_along_the_edge_and_free_across_it() {
        let (w, h) = (48usize, 32usize);
        for theta in [0.0f64, 0.3] {
            let maps = vec![oblique_ridge(w, h, theta, 0.004); 150];
            let (c, s) = (theta.cos(), theta.sin());
            let along = |e: &Estimate| (e.x - 24.0) * c + (e.y - 16.0) * s;
            let across = |e: &Estimate| -(e.x - 24.0) * s + (e.y - 16.0) * c;
            let late = |est: &[Estimate], f: &dyn Fn(&Estimate) -> f64| {
                est[100..].iter().map(f).sum::<f64>() / 50.0
            };
            let free = FilterParams {
                along_edge_pull: 0.0,
                ..FilterParams::map_reading()
            };
            let drift = track(free, w, h, Stream::new(8, 0), views(&maps, w, h));
            let held = track(
                FilterParams::map_reading(),
                w,
                h,
                Stream::new(8, 0),
                views(&maps, w, h),
            );
            // Without the pull the cloud walks to the bright end; with it, it stays.
            let (a_free, a_held) = (late(&drift, &along), late(&held, &along));
            assert!(a_free > 8.0, "θ {theta}: free cloud at {a_free} px");
            assert!(a_held.abs() < 1.5, "θ {theta}: held cloud at {a_held} px");
            // Across the edge both sit on the ridge.
            for est in [&drift, &held] {
                let a = late(est, &across);
                assert!(a.abs() < 0.05, "θ {theta}: {a} px off the ridge");
            }
        }
    }

    #[test]
    fn the_edge_s_direction_comes_from_the_first_posterior_and_a_blob_gets_no_pull() {
        let (w, h) = (48usize, 32usize);
        let normals = std::sync::Arc::new(NormalTable::new());
        let first = |map: &[f32]| {
            let mut f = ParticleFilter::new(
                FilterParams::map_reading(),
                w,
                h,
                Stream::new(1, 2),
                normals.clone(),
            );
            f.step(&view(map, w, h));
            f.anchor
        };
        for theta in [0.0f64, 0.3, -1.2, std::f64::consts::FRAC_PI_2] {
            let a = first(&oblique_ridge(w, h, theta, 0.0));
            let dot = (a.tx as f64 * theta.cos() + a.ty as f64 * theta.sin()).abs();
            assert!(dot > 0.999, "θ {theta}: tangent ({}, {})", a.tx, a.ty);
            assert_eq!((a.cx, a.cy, a.k), (24.0, 16.0, 0.2));
        }
        let blob: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 - 23.5, (i / w) as f64 - 15.5);
                (0.93 * (-(x * x + y * y) / 8.0).exp()) as f32
            })
            .collect();
        assert_eq!(first(&blob), Anchor::default());
    }

    #[test]
    fn resampling_by_slots_picks_what_a_pointer_walk_picks() {
        let s = Stream::new(21, 5);
        for (m, zeros) in [(1000usize, 0.0), (5000, 0.3), (30_000, 0.9)] {
            // Seeded weights: some zero, some heavy (a particle may own many slots).
            let w: Vec<f32> = (0..m)
                .map(|i| {
                    let u = s.uniform(i as u64);
                    if u < zeros {
                        0.0
                    } else if u > 0.999 {
                        50.0
                    } else {
                        u as f32
                    }
                })
                .collect();
            let u0 = s.uniform(u64::MAX);
            let totals: Vec<f64> = w.chunks(CHUNK).map(chunk_total).collect();
            let plan = Resampling::new(&totals, u0, m, Level::detected());
            let mut picks = vec![0u32; m];
            for (c, chunk) in w.chunks(CHUNK).enumerate() {
                let (lo, hi) = (plan.bounds[c], plan.bounds[c + 1]);
                plan.ancestors(c, chunk, (c * CHUNK) as u32, &mut picks[lo..hi]);
            }
            // The naive walk: pointer k goes to the first particle whose cumulative
            // weight reaches it.
            let step = totals.iter().sum::<f64>() / m as f64;
            let (mut j, mut cumulative) = (0usize, w[0] as f64);
            for (k, &pick) in picks.iter().enumerate() {
                let pointer = (u0 + k as f64) * step;
                while pointer > cumulative && j + 1 < m {
                    j += 1;
                    cumulative += w[j] as f64;
                }
                assert_eq!(pick as usize, j, "M = {m}, slot {k}");
            }
        }
    }

    /// The whole filter, frame after frame (prediction, weights, sums, resampling), on
    /// every kernel level the CPU has and on one and two threads: the same bits.
    #[test]
    fn every_kernel_level_and_thread_count_tracks_the_same_bits() {
        let maps = wobbling_ridge(24);
        // 9 chunks and a tail of 1003 (not a multiple of 8 or 16); resampling every frame.
        let params = FilterParams {
            particles: 8 * CHUNK + 1003,
            ..FilterParams::map_reading()
        };
        let run = |level: Level, threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| {
                let normals = std::sync::Arc::new(NormalTable::new());
                let mut f = ParticleFilter::new(params, 40, 30, Stream::new(5, 2), normals)
                    .with_kernels(level);
                views(&maps, 40, 30)
                    .iter()
                    .map(|m| {
                        let e = f.step(m);
                        [e.x, e.y, e.spread_x, e.spread_y, e.ess].map(f64::to_bits)
                    })
                    .collect::<Vec<_>>()
            })
        };
        let want = run(Level::Portable, 1);
        for level in Level::available() {
            for threads in [1, 2] {
                assert_eq!(
                    run(level, threads),
                    want,
                    "{}, {threads} threads",
                    level.name()
                );
            }
        }
    }

    #[test]
    fn every_resampler_kernel_picks_and_copies_what_the_portable_one_does() {
        let s = Stream::new(22, 6);
        // M not a multiple of 8 or 16, so that both tails run; weights with zeros, heavy
        // particles (one owning many slots, across a chunk's end) and tiny ones (many
        // particles starting at one slot, so that the scatter's lane order matters).
        for (m, zeros, heavy) in [
            (1000usize, 0.0, 0.999),
            (5003, 0.3, 0.99),
            (30_011, 0.9, 0.9999),
        ] {
            let w: Vec<f32> = (0..m)
                .map(|i| {
                    let u = s.uniform(i as u64 + 7 * m as u64);
                    if u < zeros {
                        0.0
                    } else if u > heavy {
                        400.0
                    } else if u < zeros + 0.05 {
                        1e-6
                    } else {
                        u as f32
                    }
                })
                .collect();
            let totals: Vec<f64> = w.chunks(CHUNK).map(chunk_total).collect();
            let u0 = s.uniform(u64::MAX - m as u64);
            let plans: Vec<Resampling> = Level::available()
                .into_iter()
                .map(|level| Resampling::new(&totals, u0, m, level))
                .collect();
            let plan = &plans[0];
            let src: Vec<Vec<f32>> = (0..4)
                .map(|q| (0..m).map(|i| (q * m + i) as f32).collect())
                .collect();
            for (c, chunk) in w.chunks(CHUNK).enumerate() {
                let (lo, hi) = (plan.bounds[c], plan.bounds[c + 1]);
                let first = (c * CHUNK) as u32;
                let mut a = vec![0u32; hi - lo];
                plan.first_slots(c, chunk, first, &mut a);
                for other in &plans {
                    assert_eq!(other.bounds, plan.bounds);
                    let mut b = vec![0u32; hi - lo];
                    other.first_slots(c, chunk, first, &mut b);
                    assert_eq!(a, b, "{}: M = {m}, chunk {c}", other.kernels.name());
                }
                if Level::detected() < Level::Avx512 {
                    continue;
                }
                let mut outs = [(); 2].map(|_| vec![vec![0f32; hi - lo]; 4]);
                for (k, out) in outs.iter_mut().enumerate() {
                    let [o0, o1, o2, o3] = &mut out[..] else {
                        unreachable!()
                    };
                    let sources = [&src[0][..], &src[1][..], &src[2][..], &src[3][..]];
                    let dst = [&mut o0[..], &mut o1[..], &mut o2[..], &mut o3[..]];
                    if k == 0 {
                        copy_picks_portable(first, &a, sources, dst);
                    } else {
                        // SAFETY: AVX-512 F and VL (checked); indices below m.
                        unsafe { copy_picks_avx512(first, &a, sources, dst) };
                    }
                }
                assert_eq!(outs[0], outs[1], "M = {m}, chunk {c}");
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_vector_predictions_and_sums_give_the_portable_bits() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 here; nothing to compare");
            return;
        }
        let s = Stream::new(4, 4);
        let n = 1003;
        let draw = |k: u64, lo: f64, hi: f64| -> Vec<f32> {
            (0..n)
                .map(|i| (lo + (hi - lo) * s.uniform(k * 10_000 + i as u64)) as f32)
                .collect()
        };
        let mut nrm = Box::new([[0f32; CHUNK]; 4]);
        for (q, column) in nrm.iter_mut().enumerate() {
            column[..n].copy_from_slice(&draw(q as u64, -4.0, 4.0));
        }
        // Positions past both borders, so that both reflections happen.
        let (x0, y0, vx0, vy0) = (
            draw(5, -3.0, 43.0),
            draw(6, -3.0, 33.0),
            draw(7, -0.5, 0.5),
            draw(8, -0.5, 0.5),
        );
        let params = FilterParams::map_reading();
        let anchor = Anchor {
            tx: 0.8,
            ty: 0.6,
            cx: 20.0,
            cy: 15.0,
            k: 0.2,
        };
        let ctx = Weigh {
            params: &params,
            map: &EdgeView {
                data: &[0.0],
                width: 1,
                height: 1,
                roi_x: 0,
                roi_y: 0,
            },
            normals: &NormalTable::new(),
            draws: s,
            predict: true,
            anchor,
            width: 40.0,
            height: 30.0,
            norm: 1.0,
            base: 0,
            kernels: Level::Portable,
        };
        let (mut a, mut b) = (
            [x0.clone(), y0.clone(), vx0.clone(), vy0.clone()],
            [x0, y0, vx0, vy0],
        );
        let [ax, ay, avx, avy] = &mut a;
        ctx.predict_portable(&nrm, ax, ay, avx, avy);
        let c = b.clone();
        let [bx, by, bvx, bvy] = &mut b;
        // SAFETY: the CPU has AVX2 (checked above).
        unsafe { avx2::predict(&params, &anchor, &nrm, bx, by, bvx, bvy, 40.0, 30.0) };
        let mut kernels = vec![("AVX2", b)];
        if Level::detected() == Level::Avx512 {
            let mut c = c;
            let [cx, cy, cvx, cvy] = &mut c;
            // SAFETY: the CPU has AVX-512 F (checked).
            unsafe { avx512::predict(&params, &anchor, &nrm, cx, cy, cvx, cvy, 40.0, 30.0) };
            kernels.push(("AVX-512", c));
        }
        for (name, b) in &kernels {
            for (q, (p, v)) in a.iter().zip(b).enumerate() {
                for i in 0..n {
                    assert_eq!(
                        p[i].to_bits(),
                        v[i].to_bits(),
                        "{name}: state {q}, particle {i}"
                    );
                }
            }
        }
        let (prev, w) = (draw(9, 0.0, 1.0), draw(10, 0.0, 1.0));
        let portable = lane_sums_portable(&prev, &a[0], &a[1], &w);
        // SAFETY: the CPU has AVX2 (checked above).
        let mut sums = vec![("AVX2", unsafe { avx2::lane_sums(&prev, &a[0], &a[1], &w) })];
        if Level::detected() == Level::Avx512 {
            // SAFETY: the CPU has AVX-512 F (checked).
            sums.push(("AVX-512", unsafe {
                avx512::lane_sums(&prev, &a[0], &a[1], &w)
            }));
        }
        for (name, vector) in &sums {
            for (p, v) in portable.s.iter().zip(&vector.s) {
                for k in 0..LANES {
                    assert_eq!(p[k].to_bits(), v[k].to_bits(), "{name}: lane {k}");
                }
            }
        }
    }
}
