//! The naive reference the fast filter is checked against: the method written again from
//! the paper, one particle at a time, in f64, with a prediction (eq. 12, the along-edge
//! pull, reflection), a bilinear reading and likelihood (eq. 17, through `f64::exp`),
//! moments, correction and edge direction of its own, and a plain systematic resampler
//! (one walk of M pointers over the cumulative weight). It shares only the random draws:
//! the same normals per particle and frame, the same initial cloud and resampling
//! offsets. The two clouds then stay alike unless the methods differ; they part only
//! where a pointer falls within rounding of a boundary of the cumulative weight (f32
//! weights there, f64 here), far less than the filter's own Monte Carlo error.

use std::sync::Arc;

use super::{EdgeView, Estimate, EstimateKind, FilterParams};
use crate::rng::{NormalTable, Stream};

/// One particle: position and velocity, ROI pixels (per frame).
#[derive(Debug, Clone, Copy)]
struct Particle {
    x: f64,
    y: f64,
    vx: f64,
    vy: f64,
}

/// The pull toward the ROI's centre along the edge's unit tangent t, by the factor k.
#[derive(Debug, Clone, Copy, Default)]
struct Pull {
    k: f64,
    tangent: (f64, f64),
    centre: (f64, f64),
}

impl Pull {
    /// Removes the share k of the along-edge part of (u, v) taken about `origin`.
    fn apply(&self, (u, v): (f64, f64), origin: (f64, f64)) -> (f64, f64) {
        let (tx, ty) = self.tangent;
        let along = self.k * ((u - origin.0) * tx + (v - origin.1) * ty);
        (u - along * tx, v - along * ty)
    }
}

/// Mirrors `v` at the ROI's borders 0 and `limit`, kept 10⁻³ px inside them.
fn mirror(v: f64, limit: f64) -> f64 {
    let inside = limit - 1e-3;
    let mut r = v.abs();
    if r >= limit {
        r = 2.0 * limit - r - 1e-3;
    }
    r.max(0.0).min(inside)
}

/// 255 × the map at ROI position (x, y) by bilinear interpolation, pixel centres at +0.5,
/// the position held within the map.
fn read(map: &EdgeView<'_>, x: f64, y: f64) -> f64 {
    let u = (x + map.roi_x as f64 - 0.5).clamp(0.0, (map.width - 1) as f64);
    let v = (y + map.roi_y as f64 - 0.5).clamp(0.0, (map.height - 1) as f64);
    let (i0, j0) = (u.floor() as usize, v.floor() as usize);
    let (i1, j1) = ((i0 + 1).min(map.width - 1), (j0 + 1).min(map.height - 1));
    let (a, b) = (u - i0 as f64, v - j0 as f64);
    let at = |i: usize, j: usize| map.data[j * map.width + i] as f64;
    let value = (1.0 - a) * (1.0 - b) * at(i0, j0)
        + a * (1.0 - b) * at(i1, j0)
        + (1.0 - a) * b * at(i0, j1)
        + a * b * at(i1, j1);
    255.0 * value
}

/// Eq. 17: N(ζ; μ, σ_RGB) up to its constant, ζ = |T − value|.
fn likelihood(p: &FilterParams, value: f64) -> f64 {
    let zeta = (p.target as f64 - value).abs();
    let d = zeta - p.mu as f64;
    let s = p.sigma_rgb as f64;
    (-d * d / (2.0 * s * s)).exp()
}

/// Weighted mean and variance of one coordinate.
fn moments(w: &[f64], v: impl Fn(usize) -> f64) -> (f64, f64) {
    let total: f64 = w.iter().sum();
    let mean = w.iter().enumerate().map(|(i, wi)| wi * v(i)).sum::<f64>() / total;
    let var = w
        .iter()
        .enumerate()
        .map(|(i, wi)| wi * (v(i) - mean).powi(2))
        .sum::<f64>()
        / total;
    (mean, var)
}

/// The likelihood's centre from the predicted cloud's mean and variance and the
/// posterior's, with the gain K = 1 − v/v_p; the posterior mean where K < 0.2.
fn likelihood_centre((prior_mean, prior_var): (f64, f64), (mean, var): (f64, f64)) -> (f64, f64) {
    let gain = if prior_var > 0.0 {
        1.0 - var / prior_var
    } else {
        0.0
    };
    if gain.is_finite() && gain >= 0.2 {
        (prior_mean + (mean - prior_mean) / gain, gain)
    } else {
        (mean, 1.0)
    }
}

/// The edge's direction from the first posterior: its covariance's principal axis,
/// where that axis is at least 3 times as long as the other (in std).
fn pull_from(p: &FilterParams, width: f64, height: f64, cloud: &[Particle], w: &[f64]) -> Pull {
    let k = p.along_edge_pull as f64;
    if k.is_nan() || k <= 0.0 {
        return Pull::default();
    }
    let (mx, vxx) = moments(w, |i| cloud[i].x);
    let (my, vyy) = moments(w, |i| cloud[i].y);
    let total: f64 = w.iter().sum();
    let vxy = w
        .iter()
        .zip(cloud)
        .map(|(wi, c)| wi * (c.x - mx) * (c.y - my))
        .sum::<f64>()
        / total;
    let trace = vxx + vyy;
    let gap = ((vxx - vyy).powi(2) + 4.0 * vxy * vxy).sqrt();
    let (major, minor) = (0.5 * (trace + gap), 0.5 * (trace - gap));
    if !(major.is_finite() && major > 9.0 * minor.max(1e-12)) {
        return Pull::default();
    }
    let angle = 0.5 * (2.0 * vxy).atan2(vxx - vyy);
    Pull {
        k: k.min(1.0),
        tangent: (angle.cos(), angle.sin()),
        centre: (0.5 * width, 0.5 * height),
    }
}

/// The reference filter's state: the cloud, its normalised weights, the pull found on the
/// first frame, and the frame about to be stepped.
pub struct Reference {
    params: FilterParams,
    width: f64,
    height: f64,
    stream: Stream,
    normals: Arc<NormalTable>,
    frame: u64,
    cloud: Vec<Particle>,
    w: Vec<f64>,
    pull: Pull,
}

impl Reference {
    /// A cloud spread uniformly over a `width`×`height` ROI, from the ROI's `stream`.
    pub fn new(params: FilterParams, width: usize, height: usize, stream: Stream) -> Self {
        let m = params.particles;
        let init = stream.child(u64::MAX);
        let (wf, hf) = (width as f64, height as f64);
        let cloud = (0..m as u64)
            .map(|i| Particle {
                x: init.uniform(2 * i) * wf,
                y: init.uniform(2 * i + 1) * hf,
                vx: 0.0,
                vy: 0.0,
            })
            .collect();
        Self {
            params,
            width: wf,
            height: hf,
            stream,
            normals: Arc::new(NormalTable::new()),
            frame: 0,
            cloud,
            w: vec![1.0 / m as f64; m],
            pull: Pull::default(),
        }
    }

    /// The fast filter's state before its next step, taken over (for step-by-step
    /// comparisons): its cloud and normalised weights, and the pull this reference found
    /// on the first frame (`pull_from`, none before it).
    #[cfg(test)]
    pub(super) fn take_over(filter: &super::ParticleFilter, pull_from: Option<&Reference>) -> Self {
        let f = filter;
        let cloud = (0..f.x.len())
            .map(|i| Particle {
                x: f.x[i] as f64,
                y: f.y[i] as f64,
                vx: f.vx[i] as f64,
                vy: f.vy[i] as f64,
            })
            .collect();
        Self {
            params: f.params,
            width: f.width as f64,
            height: f.height as f64,
            stream: f.stream,
            normals: f.normals.clone(),
            frame: f.frame,
            cloud,
            w: f.w
                .iter()
                .map(|&w| (w as f64 * f.norm) as f32 as f64)
                .collect(),
            pull: pull_from.map_or(Pull::default(), |r| r.pull),
        }
    }

    /// The same reference with another σ_RGB (to show that comparisons see it).
    #[cfg(test)]
    pub(super) fn with_sigma_rgb(mut self, sigma_rgb: f32) -> Self {
        self.params.sigma_rgb = sigma_rgb;
        self
    }

    /// The cloud: (x, y, vx, vy) per particle.
    #[cfg(test)]
    pub(super) fn cloud(&self) -> Vec<[f64; 4]> {
        self.cloud.iter().map(|p| [p.x, p.y, p.vx, p.vy]).collect()
    }

    /// The pull's unit tangent and strength (k = 0: none).
    #[cfg(test)]
    pub(super) fn pull(&self) -> ((f64, f64), f64) {
        (self.pull.tangent, self.pull.k)
    }

    /// One frame: predict (except on the first), weigh, estimate, resample if needed.
    pub fn step(&mut self, map: &EdgeView<'_>) -> Estimate {
        assert!(map.is_valid(), "an edge map smaller than its stated size");
        let (params, m) = (self.params, self.params.particles);
        let frame = self.frame;
        self.frame += 1;
        if frame > 0 {
            self.predict(self.stream.child(frame));
        }
        let cloud = &self.cloud;
        let prior = (
            moments(&self.w, |i| cloud[i].x),
            moments(&self.w, |i| cloud[i].y),
        );
        let mut posterior: Vec<f64> = self
            .w
            .iter()
            .zip(cloud)
            .map(|(wi, p)| wi * likelihood(&params, read(map, p.x, p.y)))
            .collect();
        let total: f64 = posterior.iter().sum();
        if !(total > 0.0 && total.is_finite()) {
            // No particle sees an edge: the cloud stays, evenly weighed.
            self.w = vec![1.0 / m as f64; m];
            return Estimate {
                x: cloud.iter().map(|p| p.x).sum::<f64>() / m as f64,
                y: cloud.iter().map(|p| p.y).sum::<f64>() / m as f64,
                spread_x: f64::NAN,
                spread_y: f64::NAN,
                ess: 0.0,
                gain_x: 1.0,
                gain_y: 1.0,
            };
        }
        posterior.iter_mut().for_each(|v| *v /= total);
        let (px, py) = (
            moments(&posterior, |i| cloud[i].x),
            moments(&posterior, |i| cloud[i].y),
        );
        let ess = 1.0 / posterior.iter().map(|v| v * v).sum::<f64>();
        if frame == 0 {
            self.pull = pull_from(&params, self.width, self.height, cloud, &posterior);
        }
        let ((x, gain_x), (y, gain_y)) = match params.estimate {
            EstimateKind::PosteriorMean => ((px.0, 1.0), (py.0, 1.0)),
            EstimateKind::Corrected => (
                likelihood_centre(prior.0, px),
                likelihood_centre(prior.1, py),
            ),
        };
        self.w = posterior;
        if ess < params.resample_below as f64 * m as f64 {
            self.resample(self.stream.child(frame + 1).uniform(u64::MAX));
        }
        Estimate {
            x,
            y,
            spread_x: px.1.sqrt(),
            spread_y: py.1.sqrt(),
            ess,
            gain_x,
            gain_y,
        }
    }

    /// Eq. 12 for every particle: velocity noise, the pull on the velocity, the move
    /// with position noise, the pull on the position, mirroring into the ROI.
    fn predict(&mut self, draws: Stream) {
        let (sigma_p, sigma_v) = (
            self.params.position_noise() as f64,
            self.params.velocity_noise_px as f64,
        );
        let pull = self.pull;
        for (i, p) in self.cloud.iter_mut().enumerate() {
            // Normals 0 and 1 move the position, 2 and 3 the velocity.
            let n = self.normals.four(draws.bits(i as u64)).map(f64::from);
            let velocity = pull.apply((p.vx + sigma_v * n[2], p.vy + sigma_v * n[3]), (0.0, 0.0));
            let position = pull.apply(
                (
                    p.x + velocity.0 + sigma_p * n[0],
                    p.y + velocity.1 + sigma_p * n[1],
                ),
                pull.centre,
            );
            (p.vx, p.vy) = velocity;
            p.x = mirror(position.0, self.width);
            p.y = mirror(position.1, self.height);
        }
    }

    /// Systematic resampling: pointers (u0 + k) / M, k = 0..M, into the cumulative
    /// weight (total 1); particle j takes those in (C_{j−1}, C_j].
    fn resample(&mut self, u0: f64) {
        let m = self.cloud.len();
        let mut picked = Vec::with_capacity(m);
        let (mut j, mut cumulative) = (0, self.w[0]);
        for k in 0..m {
            let pointer = (u0 + k as f64) / m as f64;
            while pointer > cumulative && j + 1 < m {
                j += 1;
                cumulative += self.w[j];
            }
            picked.push(self.cloud[j]);
        }
        self.cloud = picked;
        self.w = vec![1.0 / m as f64; m];
    }
}

/// Runs the reference filter over `maps`.
pub fn track(
    params: FilterParams,
    width: usize,
    height: usize,
    stream: Stream,
    maps: &[EdgeView<'_>],
) -> Vec<Estimate> {
    let mut filter = Reference::new(params, width, height, stream);
    maps.iter().map(|m| filter.step(m)).collect()
}
