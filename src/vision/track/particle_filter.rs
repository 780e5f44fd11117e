//! The 2-D particle filter of HED-PF (paper §2.4, eq. 12–18; §3.1, eq. 23–24).
//!
//! State per particle: position and velocity (x, y, vx, vy) in ROI pixels. Each frame:
//! constant-velocity prediction with Gaussian process noise (eq. 12); the likelihood of
//! eq. 17, N(ζ; μ, σ_RGB) with ζ = |T − 255·E(p)| read from the edge map E by bilinear
//! interpolation (the gray-scale form of ‖RGB_T − RGB_p‖); normalised weights (eq. 18);
//! the estimate is the weighted mean of the cloud (eq. 23) and its spread the weighted
//! standard deviation (eq. 24); systematic resampling when the effective sample size
//! falls below a fraction of M. Particles are reflected at the ROI's borders.
//!
//! Every random draw is a function of (seed, ROI, frame, particle), and sums are taken
//! over fixed chunks of particles combined in chunk order, so the series is bit-identical
//! whatever the thread count.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::rng::{NormalTable, Stream};

/// Particles per chunk: the unit of summation order (fixed, so results do not depend on
/// how chunks are shared among threads).
const CHUNK: usize = 1024;
/// Chunks one parallel task takes at least: below ~8k particles waking a second thread
/// costs more than it saves (ROIs run in parallel anyway).
const CHUNKS_PER_TASK: usize = 8;

/// Tuning of the filter. The defaults suit the built-in edge model (edge maps peaking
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
    /// Process noise per frame: position (px) and velocity (px/frame).
    pub position_noise_px: f32,
    pub velocity_noise_px: f32,
    /// Resample when ESS < this fraction of M.
    pub resample_below: f32,
    /// What is reported: the likelihood's centre recovered from the posterior (default),
    /// or the plain posterior mean of eq. 23.
    pub estimate: EstimateKind,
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
            position_noise_px: 2.5,
            velocity_noise_px: 0.01,
            resample_below: 0.5,
            estimate: EstimateKind::Corrected,
        }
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
    /// 255·E at ROI coordinates (px, py), pixel centres at +0.5, clamped to the map.
    #[inline]
    fn sample(&self, px: f32, py: f32) -> f32 {
        let u = (px + self.roi_x as f32 - 0.5).clamp(0.0, (self.width - 1) as f32);
        let v = (py + self.roi_y as f32 - 0.5).clamp(0.0, (self.height - 1) as f32);
        let (x0, y0) = (u as usize, v as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (u - x0 as f32, v - y0 as f32);
        let row0 = y0 * self.width;
        let row1 = y1 * self.width;
        let top = self.data[row0 + x0] + fx * (self.data[row0 + x1] - self.data[row0 + x0]);
        let bottom = self.data[row1 + x0] + fx * (self.data[row1 + x1] - self.data[row1 + x0]);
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
}

/// Reflects `v` into [0, limit).
#[inline]
fn reflect(v: f32, limit: f32) -> f32 {
    let mut r = v;
    if r < 0.0 {
        r = -r;
    }
    if r >= limit {
        r = 2.0 * limit - r - 1e-3;
    }
    r.clamp(0.0, limit - 1e-3)
}

#[inline]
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
    let x = x.clamp(-87.0, 0.0);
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
        }
    }

    /// One frame: predict (except on the first), weigh, estimate, resample if needed.
    pub fn step(&mut self, map: &EdgeView<'_>) -> Estimate {
        let draws = self.stream.child(self.frame);
        let predict = self.frame > 0;
        let params = self.params;
        let (width, height) = (self.width, self.height);
        let normals = &*self.normals;
        let norm = self.norm;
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
                let mut s = Sums::default();
                for i in 0..x.len() {
                    if predict {
                        let n = normals.four(draws.bits((c * CHUNK + i) as u64));
                        vx[i] += params.velocity_noise_px * n[2];
                        vy[i] += params.velocity_noise_px * n[3];
                        x[i] = reflect(x[i] + vx[i] + params.position_noise_px * n[0], width);
                        y[i] = reflect(y[i] + vy[i] + params.position_noise_px * n[1], height);
                    }
                    // The previous frame's normalised weight, rounded as the reference does.
                    let prev = (w[i] as f64 * norm) as f32;
                    let (pd, xd, yd) = (prev as f64, x[i] as f64, y[i] as f64);
                    s.p += pd;
                    s.px += pd * xd;
                    s.py += pd * yd;
                    s.pxx += pd * xd * xd;
                    s.pyy += pd * yd * yd;
                    let wi = prev * likelihood(&params, map.sample(x[i], y[i]));
                    w[i] = wi;
                    let wd = wi as f64;
                    s.ww += wd * wd;
                    s.w += wd;
                    s.wx += wd * xd;
                    s.wy += wd * yd;
                    s.wxx += wd * xd * xd;
                    s.wyy += wd * yd * yd;
                }
                s
            })
            .collect();
        let total = sums.into_iter().fold(Sums::default(), Sums::add);
        self.frame += 1;
        self.finish(total)
    }

    /// Normalises the weights (eq. 18, lazily through `norm`), forms the estimate, and
    /// resamples if needed.
    fn finish(&mut self, s: Sums) -> Estimate {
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
            self.resample();
        }
        estimate
    }

    /// Systematic resampling: one uniform offset, M evenly spaced pointers. Chunks of
    /// particles find their own pointers from their cumulative weight range and pick in
    /// parallel into the spare buffers (no allocation), which then become the live ones.
    /// The partition into chunks is fixed, so the picks do not depend on the thread count.
    fn resample(&mut self) {
        let m = self.params.particles;
        let norm = self.norm;
        let u0 = self.stream.child(self.frame).uniform(u64::MAX) / m as f64;
        let pointer = |k: usize| u0 + k as f64 / m as f64;
        let weight = |w: f32| ((w as f64 * norm) as f32) as f64;
        let totals: Vec<f64> = self
            .w
            .par_chunks(CHUNK)
            .with_min_len(CHUNKS_PER_TASK)
            .map(|c| c.iter().map(|&w| weight(w)).sum())
            .collect();
        let mut starts = Vec::with_capacity(totals.len());
        let mut acc = 0.0;
        for t in &totals {
            starts.push(acc);
            acc += t;
        }
        // Chunk c takes the pointers above its starting cumulative weight (chunk 0 from 0).
        let first_above = |c: f64| {
            let mut k = ((c - u0) * m as f64).floor().clamp(0.0, m as f64) as usize;
            while k > 0 && pointer(k - 1) > c {
                k -= 1;
            }
            while k < m && pointer(k) <= c {
                k += 1;
            }
            k
        };
        let mut bounds: Vec<usize> = std::iter::once(0)
            .chain(starts[1..].iter().map(|&c| first_above(c)))
            .collect();
        bounds.push(m);

        let [sx, sy, svx, svy] = &mut self.spare;
        let (x, y, vx, vy, w) = (&self.x, &self.y, &self.vx, &self.vy, &self.w);
        split_at_bounds(sx, &bounds)
            .into_par_iter()
            .zip(split_at_bounds(sy, &bounds))
            .zip(split_at_bounds(svx, &bounds))
            .zip(split_at_bounds(svy, &bounds))
            .enumerate()
            .with_min_len(CHUNKS_PER_TASK)
            .for_each(|(c, (((ox, oy), ovx), ovy))| {
                let first = c * CHUNK;
                let last = ((c + 1) * CHUNK).min(m) - 1;
                let mut j = first;
                let mut cumulative = starts[c] + weight(w[j]);
                for (i, k) in (bounds[c]..bounds[c + 1]).enumerate() {
                    let u = pointer(k);
                    while u > cumulative && j < last {
                        j += 1;
                        cumulative += weight(w[j]);
                    }
                    ox[i] = x[j];
                    oy[i] = y[j];
                    ovx[i] = vx[j];
                    ovy[i] = vy[j];
                }
            });
        std::mem::swap(&mut self.x, sx);
        std::mem::swap(&mut self.y, sy);
        std::mem::swap(&mut self.vx, svx);
        std::mem::swap(&mut self.vy, svy);
        self.w.iter_mut().for_each(|w| *w = 1.0 / m as f32);
        self.norm = 1.0;
    }
}

/// `v` cut into consecutive slices at `bounds` (which start at 0 and end at v.len()).
fn split_at_bounds<'a>(v: &'a mut [f32], bounds: &[usize]) -> Vec<&'a mut [f32]> {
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
        for (frame, map) in maps.iter().enumerate() {
            let draws = stream.child(frame as u64);
            let mut sums = [0f64; 5];
            let mut prior = [0f64; 5];
            for i in 0..m {
                if frame > 0 {
                    let n = normals.four(draws.bits(i as u64));
                    vx[i] += params.velocity_noise_px * n[2];
                    vy[i] += params.velocity_noise_px * n[3];
                    x[i] = reflect(x[i] + vx[i] + params.position_noise_px * n[0], width as f32);
                    y[i] = reflect(
                        y[i] + vy[i] + params.position_noise_px * n[1],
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
            }
            let inv = 1.0 / sums[0];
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
                let u0 = stream.child(frame as u64 + 1).uniform(u64::MAX) / m as f64;
                let (mut j, mut c) = (0usize, w[0] as f64);
                let mut picks = Vec::with_capacity(m);
                for k in 0..m {
                    let u = u0 + k as f64 / m as f64;
                    while u > c && j + 1 < m {
                        j += 1;
                        c += w[j] as f64;
                    }
                    picks.push(j);
                }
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
        maps.iter()
            .map(|d| EdgeView {
                data: d,
                width: w,
                height: h,
                roi_x: 0,
                roi_y: 0,
            })
            .collect()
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
        let centres: Vec<f64> = (0..30)
            .map(|i| 20.0 + 0.8 * (i as f64 * 0.4).sin())
            .collect();
        let maps = ridge_maps(&centres, 40, 30);
        let params = FilterParams {
            particles: 3000,
            ..FilterParams::default()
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

    #[test]
    fn sub_pixel_bias_on_the_builtin_edge_map_is_under_a_hundredth_of_a_pixel() {
        let (w, h) = (48usize, 32usize);
        let params = FilterParams::default();
        for k in 0..10 {
            let c = 24.0 + k as f64 / 10.0;
            // An area-coverage step from 40 to 200 gray levels at x = c of the map; the
            // model's input carries 12 px more on every side.
            let (iw, ih) = (w + 24, h + 24);
            let img: Vec<f32> = (0..iw * ih)
                .map(|i| {
                    let x = (i % iw) as f64 - 12.0;
                    ((40.0 + 160.0 * (x + 1.0 - c).clamp(0.0, 1.0)) / 255.0) as f32
                })
                .collect();
            let e = crate::vision::edges::builtin::reference(&img, ih, iw);
            let view = EdgeView {
                data: &e,
                width: w,
                height: h,
                roi_x: 0,
                roi_y: 0,
            };
            // The likelihood's centroid along a row, integrated finely over a 20 px ROI.
            let (mut s, mut sx) = (0f64, 0f64);
            for j in 0..4000 {
                let x = 14.0 + 20.0 * j as f32 / 4000.0;
                let l = likelihood(&params, view.sample(x, 16.0)) as f64;
                s += l;
                sx += l * x as f64;
            }
            let bias = sx / s - c;
            assert!(bias.abs() < 0.01, "edge at {c}: centroid off by {bias}");
        }
    }

    #[test]
    fn a_moving_ridge_is_followed_to_a_few_hundredths_of_a_pixel() {
        let centres: Vec<f64> = (0..120)
            .map(|i| 20.0 + (i as f64 * std::f64::consts::TAU / 40.0).sin())
            .collect();
        let maps = ridge_maps(&centres, 40, 60);
        let est = track(
            FilterParams::default(),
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
}
