//! Phase motion estimation (the paper's PME baseline, eq. 5–9): each ROI pixel's complex
//! Gabor response, with the kernel oriented for x (θ = 0) or for y (θ = π/2); the change
//! of its phase since the reference frame, unwrapped over frames pixel by pixel, is
//! turned into pixels by the response's phase gradient (2π/λ for a pure grating) in one
//! amplitude-weighted least-squares fit over the ROI. (The paper converts through the
//! kernel's wavelength λ, `scale: wavelength`; near an edge the response's phase is not a
//! grating's, and on the synthetic square that reads the amplitude 12 % low.)

use rustfft::num_complex::Complex32;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::{GrayView, Measurement};

/// The Gabor kernel; by default λ is the ROI's extent across the measured direction over
/// 2.5 (6 to 24 px) and σ = λ/2.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PmeOptions {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wavelength_px: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_px: Option<f64>,
    /// How a phase change becomes pixels: through the response's measured phase gradient
    /// (default) or through the kernel's wavelength, 2π/λ, as the paper does.
    #[serde(default)]
    pub scale: PhaseScale,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PhaseScale {
    #[default]
    Gradient,
    Wavelength,
}

impl PmeOptions {
    pub fn wavelength(&self, across_px: usize) -> f64 {
        self.wavelength_px
            .unwrap_or((across_px as f64 / 2.5).clamp(6.0, 24.0))
    }
    pub fn sigma(&self, across_px: usize) -> f64 {
        self.sigma_px.unwrap_or(self.wavelength(across_px) / 2.0)
    }
    /// The kernel's half-width, px (the crop padding the method needs).
    pub fn radius(&self, across_px: usize) -> usize {
        (2.5 * self.sigma(across_px)).ceil() as usize
    }
}

/// One axis: the kernel and the reference frame's responses.
struct Axis {
    /// The kernel's phase rate, −2π/λ (the response follows the e^{−i2πx/λ} component).
    rate: f64,
    scale: PhaseScale,
    /// Complex taps along the axis, real Gaussian taps across it.
    along: Vec<Complex32>,
    across: Vec<f32>,
    radius: usize,
    /// Per ROI pixel of the reference frame: |z|² × phase gradient, and |z|².
    wg: Vec<f32>,
    weight: Vec<f32>,
    prev: Vec<Complex32>,
    phase: Vec<f32>,
}

pub struct Pme {
    width: usize,
    height: usize,
    axes: [Axis; 2],
    first: bool,
}

impl Axis {
    fn new(lambda: f64, sigma: f64, radius: usize, scale: PhaseScale) -> Self {
        let taps = |f: &dyn Fn(f64) -> f64| -> Vec<f64> {
            (-(radius as i64)..=radius as i64)
                .map(|k| f(k as f64))
                .collect()
        };
        let gauss = taps(&|k| (-k * k / (2.0 * sigma * sigma)).exp());
        // Zero mean (the Morlet correction): a plain Gabor answers a little to the local
        // mean brightness, which moves with the edge and biased the phase by ~2.5 %.
        let carrier = taps(&|k| std::f64::consts::TAU * k / lambda);
        let (mut re, mut im, mut sg) = (0.0, 0.0, 0.0);
        for (&g, &ph) in gauss.iter().zip(&carrier) {
            re += g * ph.cos();
            im += g * ph.sin();
            sg += g;
        }
        let along = gauss
            .iter()
            .zip(&carrier)
            .map(|(&g, &ph)| {
                Complex32::new(
                    (g * (ph.cos() - re / sg)) as f32,
                    (g * (ph.sin() - im / sg)) as f32,
                )
            })
            .collect();
        Self {
            rate: -std::f64::consts::TAU / lambda,
            scale,
            along,
            across: gauss.iter().map(|&g| g as f32).collect(),
            radius,
            wg: Vec::new(),
            weight: Vec::new(),
            prev: Vec::new(),
            phase: Vec::new(),
        }
    }

    /// Responses on the ROI grown by one pixel on every side (for the phase gradient),
    /// `(w + 2) × (h + 2)`; `vertical` turns the kernel to θ = π/2.
    fn responses(&self, g: &GrayView<'_>, w: usize, h: usize, vertical: bool) -> Vec<Complex32> {
        let r = self.radius as i64;
        let at = |x: i64, y: i64| {
            let x = (g.roi_x as i64 + x).clamp(0, g.width as i64 - 1) as usize;
            let y = (g.roi_y as i64 + y).clamp(0, g.height as i64 - 1) as usize;
            g.data[y * g.width + x]
        };
        let (gw, gh) = (w as i64 + 2, h as i64 + 2);
        // First pass: along the kernel's axis over the grown region ± r across.
        let (pw, ph) = if vertical {
            (gw + 2 * r, gh)
        } else {
            (gw, gh + 2 * r)
        };
        let mut pass = vec![Complex32::default(); (pw * ph) as usize];
        for y in 0..ph {
            for x in 0..pw {
                let (cx, cy) = if vertical {
                    (x - r - 1, y - 1)
                } else {
                    (x - 1, y - r - 1)
                };
                let mut s = Complex32::default();
                for (k, t) in self.along.iter().enumerate() {
                    let d = k as i64 - r;
                    let v = if vertical {
                        at(cx, cy + d)
                    } else {
                        at(cx + d, cy)
                    };
                    s += t * v;
                }
                pass[(y * pw + x) as usize] = s;
            }
        }
        // Second pass: the Gaussian across.
        let mut out = Vec::with_capacity((gw * gh) as usize);
        for y in 0..gh {
            for x in 0..gw {
                let mut s = Complex32::default();
                for (k, t) in self.across.iter().enumerate() {
                    let idx = if vertical {
                        y * pw + x + k as i64
                    } else {
                        (y + k as i64) * pw + x
                    };
                    s += pass[idx as usize] * *t;
                }
                out.push(s);
            }
        }
        out
    }
}

impl Pme {
    pub fn new(options: &PmeOptions, width: usize, height: usize) -> Self {
        let axis = |across: usize| {
            Axis::new(
                options.wavelength(across),
                options.sigma(across),
                options.radius(across),
                options.scale,
            )
        };
        Self {
            width,
            height,
            axes: [axis(width), axis(height)],
            first: true,
        }
    }

    pub fn step(&mut self, g: &GrayView<'_>) -> Measurement {
        let (w, h) = (self.width, self.height);
        let gw = w + 2;
        let mut shift = [0.0f64; 2];
        let mut std = [0.0f64; 2];
        for (a, axis) in self.axes.iter_mut().enumerate() {
            let vertical = a == 1;
            let c = axis.responses(g, w, h, vertical);
            let inner = |x: usize, y: usize| c[(y + 1) * gw + x + 1];
            if self.first {
                axis.wg.clear();
                axis.weight.clear();
                for y in 0..h {
                    for x in 0..w {
                        let z = inner(x, y);
                        let (fwd, back) = if vertical {
                            (c[(y + 2) * gw + x + 1], c[y * gw + x + 1])
                        } else {
                            (c[(y + 1) * gw + x + 2], c[(y + 1) * gw + x])
                        };
                        // φ' from the phase step over two pixels (a central difference
                        // of z itself would give sin φ' instead); stored times |z|².
                        let weight = z.norm_sqr();
                        let wg = 0.5 * (fwd * back.conj()).arg() * weight;
                        axis.wg.push(wg);
                        axis.weight.push(weight);
                    }
                }
                axis.prev = (0..h)
                    .flat_map(|y| (0..w).map(move |x| (x, y)))
                    .map(|(x, y)| inner(x, y))
                    .collect();
                axis.phase = vec![0.0; w * h];
                continue;
            }
            // Per pixel: the unwrapped phase change, and the phase gradient halfway
            // between the reference and now (the mean of both frames' gradients: Δφ =
            // −φ'(u − δ/2)·δ to second order), weighted by |z₀||z|.
            let mut grad = vec![0f64; w * h];
            let mut weight = vec![0f64; w * h];
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    let z = inner(x, y);
                    axis.phase[i] += (z * axis.prev[i].conj()).arg();
                    axis.prev[i] = z;
                    let (fwd, back) = if vertical {
                        (c[(y + 2) * gw + x + 1], c[y * gw + x + 1])
                    } else {
                        (c[(y + 1) * gw + x + 2], c[(y + 1) * gw + x])
                    };
                    let n2 = z.norm_sqr() as f64;
                    let w0 = axis.weight[i] as f64;
                    if n2 > 0.0 && w0 > 0.0 {
                        let g_now = 0.5 * (fwd * back.conj()).arg() as f64;
                        let g_ref = axis.wg[i] as f64 / w0;
                        grad[i] = match axis.scale {
                            PhaseScale::Gradient => 0.5 * (g_now + g_ref),
                            PhaseScale::Wavelength => axis.rate,
                        };
                        weight[i] = (w0 * n2).sqrt();
                    }
                }
            }
            // Δφ ≈ −φ' δ: weighted least squares, δ = −Σ w φ' Δφ / Σ w φ'².
            let (mut num, mut den) = (0.0f64, 0.0f64);
            for i in 0..w * h {
                num += weight[i] * grad[i] * axis.phase[i] as f64;
                den += weight[i] * grad[i] * grad[i];
            }
            let d = if den > 0.0 { -num / den } else { 0.0 };
            let (mut res, mut sw, mut sw2) = (0.0f64, 0.0f64, 0.0f64);
            for i in 0..w * h {
                let wt = weight[i];
                if wt > 0.0 {
                    let r = axis.phase[i] as f64 + grad[i] * d;
                    res += wt * r * r;
                    sw += wt;
                    sw2 += wt * wt;
                }
            }
            let n_eff = if sw2 > 0.0 { sw * sw / sw2 } else { 1.0 };
            shift[a] = d;
            std[a] = if den > 0.0 && n_eff > 1.0 {
                (res / den / (n_eff - 1.0)).sqrt()
            } else {
                0.0
            };
        }
        self.first = false;
        Measurement {
            x: shift[0],
            y: shift[1],
            std_x: std[0],
            std_y: std[1],
            ..Measurement::default()
        }
    }
}
