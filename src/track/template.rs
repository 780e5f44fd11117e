//! 2-D point tracking of a subset (the DICe-style baseline): the ROI of the reference
//! frame is the template; each frame, zero-normalised cross-correlation (ZNCC) over
//! integer shifts around the last position finds the peak, and an inverse-compositional
//! Gauss–Newton iteration on the ZNSSD criterion, with bicubic interpolation of the
//! frame, refines it to sub-pixel. The correlation quality of the final match (its ZNCC)
//! is reported per frame.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::{GrayView, Measurement};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TemplateOptions {
    /// Integer search radius around the last position, px (default 6).
    pub search_px: usize,
}

impl Default for TemplateOptions {
    fn default() -> Self {
        Self { search_px: 6 }
    }
}

pub struct Template {
    options: TemplateOptions,
    width: usize,
    height: usize,
    /// Reference subset, mean-removed, and its gradients; its norm.
    t: Vec<f64>,
    gx: Vec<f64>,
    gy: Vec<f64>,
    t_norm: f64,
    /// Inverse of the Gauss–Newton Hessian (2 × 2), damped.
    h_inv: [[f64; 2]; 2],
    /// Last position (shift from the reference, px).
    p: [f64; 2],
    first: bool,
    /// The frame's subset under one trial shift (reused).
    trial: Vec<f64>,
}

/// Keys' cubic convolution kernel (a = −0.5).
#[inline]
fn keys(t: f64) -> f64 {
    let t = t.abs();
    if t <= 1.0 {
        (1.5 * t - 2.5) * t * t + 1.0
    } else if t < 2.0 {
        ((-0.5 * t + 2.5) * t - 4.0) * t + 2.0
    } else {
        0.0
    }
}

/// The image at (x, y) in canvas pixels (pixel centres at integers), bicubic, edges
/// clamped.
fn bicubic(g: &GrayView<'_>, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let wx = [keys(1.0 + fx), keys(fx), keys(1.0 - fx), keys(2.0 - fx)];
    let wy = [keys(1.0 + fy), keys(fy), keys(1.0 - fy), keys(2.0 - fy)];
    let mut s = 0.0;
    for (j, wyj) in wy.iter().enumerate() {
        let yy = (y0 as i64 - 1 + j as i64).clamp(0, g.height as i64 - 1) as usize;
        let row = &g.data[yy * g.width..(yy + 1) * g.width];
        let mut r = 0.0;
        for (i, wxi) in wx.iter().enumerate() {
            let xx = (x0 as i64 - 1 + i as i64).clamp(0, g.width as i64 - 1) as usize;
            r += wxi * row[xx] as f64;
        }
        s += wyj * r;
    }
    s
}

impl Template {
    pub fn new(options: TemplateOptions, width: usize, height: usize) -> Self {
        Self {
            options,
            width,
            height,
            t: Vec::new(),
            gx: Vec::new(),
            gy: Vec::new(),
            t_norm: 1.0,
            h_inv: [[0.0; 2]; 2],
            p: [0.0; 2],
            first: true,
            trial: Vec::new(),
        }
    }

    fn at(g: &GrayView<'_>, x: i64, y: i64) -> f64 {
        let x = (g.roi_x as i64 + x).clamp(0, g.width as i64 - 1) as usize;
        let y = (g.roi_y as i64 + y).clamp(0, g.height as i64 - 1) as usize;
        g.data[y * g.width + x] as f64
    }

    fn reference(&mut self, g: &GrayView<'_>) {
        let (w, h) = (self.width, self.height);
        let n = (w * h) as f64;
        let raw: Vec<f64> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| Self::at(g, x as i64, y as i64))
            .collect();
        let mean = raw.iter().sum::<f64>() / n;
        self.t = raw.iter().map(|v| v - mean).collect();
        self.t_norm = self.t.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-9);
        self.gx.clear();
        self.gy.clear();
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                self.gx
                    .push((Self::at(g, x + 1, y) - Self::at(g, x - 1, y)) / 2.0);
                self.gy
                    .push((Self::at(g, x, y + 1) - Self::at(g, x, y - 1)) / 2.0);
            }
        }
        let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
        for i in 0..self.gx.len() {
            a += self.gx[i] * self.gx[i];
            b += self.gx[i] * self.gy[i];
            c += self.gy[i] * self.gy[i];
        }
        // A little damping: along an edge the subset fixes nothing, and the step there
        // should be zero rather than undefined.
        let damp = 1e-6 * (a + c) + 1e-12;
        let (a, c) = (a + damp, c + damp);
        let det = a * c - b * b;
        self.h_inv = [[c / det, -b / det], [-b / det, a / det]];
    }

    /// ZNCC of the template against the frame shifted by (dx, dy) px (integer).
    fn zncc_integer(&mut self, g: &GrayView<'_>, dx: i64, dy: i64) -> f64 {
        let (w, h) = (self.width, self.height);
        let n = (w * h) as f64;
        let mut sum = 0.0;
        self.trial.clear();
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let v = Self::at(g, x + dx, y + dy);
                sum += v;
                self.trial.push(v);
            }
        }
        let mean = sum / n;
        let (mut dot, mut norm) = (0.0, 0.0);
        for (t, v) in self.t.iter().zip(&self.trial) {
            let v = v - mean;
            dot += t * v;
            norm += v * v;
        }
        dot / (self.t_norm * norm.sqrt().max(1e-9))
    }

    pub fn step(&mut self, g: &GrayView<'_>) -> Measurement {
        let (w, h) = (self.width, self.height);
        if self.first {
            self.first = false;
            self.reference(g);
            return Measurement {
                quality: Some(1.0),
                ..Measurement::default()
            };
        }
        // Integer search around the last position.
        let r = self.options.search_px as i64;
        let (cx, cy) = (self.p[0].round() as i64, self.p[1].round() as i64);
        let mut best = (f64::MIN, cx, cy);
        for dy in cy - r..=cy + r {
            for dx in cx - r..=cx + r {
                let z = self.zncc_integer(g, dx, dy);
                if z > best.0 {
                    best = (z, dx, dy);
                }
            }
        }
        let mut p = [best.1 as f64, best.2 as f64];
        let n = (w * h) as f64;
        let mut residual_ss = 0.0;
        let mut quality = best.0;
        let mut cur = vec![0.0; w * h];
        for _ in 0..30 {
            let mut sum = 0.0;
            for y in 0..h {
                for x in 0..w {
                    let v = bicubic(
                        g,
                        g.roi_x as f64 + x as f64 + p[0],
                        g.roi_y as f64 + y as f64 + p[1],
                    );
                    cur[y * w + x] = v;
                    sum += v;
                }
            }
            let mean = sum / n;
            let norm = cur
                .iter()
                .map(|v| (v - mean).powi(2))
                .sum::<f64>()
                .sqrt()
                .max(1e-9);
            let scale = self.t_norm / norm;
            // ZNSSD residual in the template's units: t − (‖t‖/‖f‖)(f − f̄).
            let (mut bx, mut by) = (0.0, 0.0);
            let (mut ss, mut dot) = (0.0, 0.0);
            for (i, &c) in cur.iter().enumerate() {
                let f = c - mean;
                let e = self.t[i] - scale * f;
                bx += self.gx[i] * e;
                by += self.gy[i] * e;
                ss += e * e;
                dot += self.t[i] * f;
            }
            residual_ss = ss;
            quality = dot / (self.t_norm * norm);
            // Inverse compositional: the template's step Δp = −H⁻¹ Σ ∇T e is undone on
            // the frame's warp, p ← p − Δp.
            let dp = [
                self.h_inv[0][0] * bx + self.h_inv[0][1] * by,
                self.h_inv[1][0] * bx + self.h_inv[1][1] * by,
            ];
            p = [p[0] + dp[0], p[1] + dp[1]];
            if dp[0].abs().max(dp[1].abs()) < 1e-5 {
                break;
            }
        }
        self.p = p;
        // Gauss–Newton covariance: σ² (JᵀJ)⁻¹ with σ² the residual variance.
        let s2 = residual_ss / (n - 2.0).max(1.0);
        Measurement {
            x: p[0],
            y: p[1],
            std_x: (s2 * self.h_inv[0][0]).max(0.0).sqrt(),
            std_y: (s2 * self.h_inv[1][1]).max(0.0).sqrt(),
            quality: Some(quality),
            ..Measurement::default()
        }
    }
}
