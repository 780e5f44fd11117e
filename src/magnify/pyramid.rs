//! A complex steerable pyramid built in the frequency domain (Portilla–Simoncelli filters
//! in the form phase-based magnification uses): radial bands one octave or half an octave
//! apart, each split into 4 or 8 orientations by one-sided angular lobes, so that every
//! band's coefficients are complex with a local phase. A band keeps only the part of the
//! spectrum its filter covers, so coarse bands live on small grids (the crop is the
//! downsampling). The filters form a tight frame: with nothing changed, reconstruction
//! returns the input up to rounding.

use std::sync::Arc;

use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// Radial spacing of the bands.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Spacing {
    /// One band per octave.
    #[default]
    Octave,
    /// Two bands per octave: finer in scale, twice the bands.
    HalfOctave,
}

impl Spacing {
    pub fn per_octave(self) -> usize {
        match self {
            Spacing::Octave => 1,
            Spacing::HalfOctave => 2,
        }
    }
}

/// A 2-D complex FFT of one size (rows, transpose, rows, transpose back).
pub struct Fft2 {
    pub height: usize,
    pub width: usize,
    rows: Arc<dyn Fft<f32>>,
    cols: Arc<dyn Fft<f32>>,
}

impl Fft2 {
    pub fn new(planner: &mut FftPlanner<f32>, height: usize, width: usize, inverse: bool) -> Self {
        let plan = |p: &mut FftPlanner<f32>, n| {
            if inverse {
                p.plan_fft_inverse(n)
            } else {
                p.plan_fft_forward(n)
            }
        };
        Self {
            height,
            width,
            rows: plan(planner, width),
            cols: plan(planner, height),
        }
    }

    pub fn scratch_len(&self) -> usize {
        self.rows
            .get_inplace_scratch_len()
            .max(self.cols.get_inplace_scratch_len())
    }

    /// Transforms `data` (row-major, height × width) in place; `tmp` and `scratch` are
    /// resized as needed.
    pub fn run(
        &self,
        data: &mut [Complex32],
        tmp: &mut Vec<Complex32>,
        scratch: &mut Vec<Complex32>,
    ) {
        let (h, w) = (self.height, self.width);
        debug_assert_eq!(data.len(), h * w);
        scratch.resize(self.scratch_len(), Complex32::default());
        tmp.resize(h * w, Complex32::default());
        self.rows.process_with_scratch(data, scratch);
        transpose(data, tmp, h, w);
        self.cols.process_with_scratch(tmp, scratch);
        transpose(tmp, data, w, h);
    }
}

/// `dst` (w × h) = `src` (h × w) transposed, in cache-sized blocks.
fn transpose(src: &[Complex32], dst: &mut [Complex32], h: usize, w: usize) {
    const B: usize = 8;
    for y0 in (0..h).step_by(B) {
        for x0 in (0..w).step_by(B) {
            for y in y0..(y0 + B).min(h) {
                for x in x0..(x0 + B).min(w) {
                    dst[x * h + y] = src[y * w + x];
                }
            }
        }
    }
}

/// One oriented band: its grid and which spectrum cells its filter covers.
pub struct Band {
    /// Radial level, 0 = finest.
    pub level: usize,
    pub orientation: usize,
    /// The band's own grid (the spectrum crop), rows × columns.
    pub height: usize,
    pub width: usize,
    /// Wavelength at the centre of the band's radial pass, in frame pixels.
    pub wavelength_px: f64,
    /// (cell on the band's grid, cell of the full spectrum, filter value), nonzero only.
    cells: Vec<(u32, u32, f32)>,
}

impl Band {
    pub fn len(&self) -> usize {
        self.height * self.width
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The pyramid's filters for one image size.
pub struct Pyramid {
    pub height: usize,
    pub width: usize,
    pub spacing: Spacing,
    pub orientations: usize,
    pub levels: usize,
    pub bands: Vec<Band>,
    /// |H0|² + |L|²: the high-pass and low-pass residuals, passed through unchanged.
    residual: Vec<f32>,
}

/// The smallest number ≥ n with no prime factor above 5 (fast FFT sizes).
pub fn fast_size(n: usize) -> usize {
    (n.max(1)..)
        .find(|&m| {
            let mut k = m;
            for p in [2, 3, 5] {
                while k % p == 0 {
                    k /= p;
                }
            }
            k == 1
        })
        .expect("a 5-smooth number exists")
}

/// Signed frequency index of cell `i` of an `n`-point spectrum.
fn signed(i: usize, n: usize) -> i64 {
    if i < n - n / 2 {
        i as i64
    } else {
        i as i64 - n as i64
    }
}

/// Raised-cosine transition on log₂ radius: 0 below `edge` − `width` octaves, 1 above
/// `edge`; its complement is √(1 − hi²).
fn hi_mask(log_r: f64, log_edge: f64, width: f64) -> f64 {
    let t = ((log_r - (log_edge - width)) / width).clamp(0.0, 1.0);
    (std::f64::consts::FRAC_PI_2 * t).sin()
}

fn binomial(n: u64, k: u64) -> f64 {
    (0..k).fold(1.0, |acc, i| acc * (n - i) as f64 / (i + 1) as f64)
}

impl Pyramid {
    /// Levels that fit an image of this size: down to wavelengths of about the image's
    /// side (what is left to the low-pass residual is not magnified, so it should hold
    /// little more than the mean); the coarsest band's grid keeps about 8 cells.
    pub fn levels_for(height: usize, width: usize, spacing: Spacing) -> usize {
        let side = height.min(width) as f64;
        let per = spacing.per_octave() as f64;
        ((side / 3.0).log2() * per).floor().max(1.0) as usize
    }

    pub fn new(
        height: usize,
        width: usize,
        spacing: Spacing,
        orientations: usize,
        levels: usize,
    ) -> Self {
        assert!(orientations >= 1 && levels >= 1 && height >= 2 && width >= 2);
        let per = spacing.per_octave() as f64;
        let step = 1.0 / per; // octaves between band edges, also the transition width
        // Radius in units of Nyquist (1 = half a cycle per pixel).
        let radius = |ky: i64, kx: i64| {
            let fy = 2.0 * ky as f64 / height as f64;
            let fx = 2.0 * kx as f64 / width as f64;
            ((fy * fy + fx * fx).sqrt(), fy.atan2(fx))
        };
        // Edges r_k = 2^(−k·step): band k passes [r_{k+2}, r_k].
        let log_edge = |k: usize| -(k as f64) * step;
        let n_or = orientations as u64;
        let lobe = (4f64.powi(orientations as i32 - 1)
            / (orientations as f64 * binomial(2 * n_or - 2, n_or - 1)))
        .sqrt();

        let mut residual = vec![0f32; height * width];
        for y in 0..height {
            for x in 0..width {
                let (r, _) = radius(signed(y, height), signed(x, width));
                let lr = r.max(1e-12).log2();
                // The high-pass residual holds only what lies beyond the Nyquist circle:
                // the finest band reaches up to it, so a sharp edge's finest detail is
                // magnified with the rest (a soft high-pass would keep it in place).
                let h0 = if r >= 1.0 { 1.0 } else { 0.0 };
                let lo = (1.0 - hi_mask(lr, log_edge(levels), step).powi(2)).sqrt();
                residual[y * width + x] = (h0 * h0 + lo * lo) as f32;
            }
        }

        let mut bands = Vec::with_capacity(levels * orientations);
        for level in 0..levels {
            let outer = 2f64.powf(log_edge(level));
            // The crop holds every frequency up to `outer` on both axes, on a fast size.
            let crop = |n: usize| {
                let need = 2 * (outer * n as f64 / 2.0).floor() as usize + 2;
                if need >= n { n } else { fast_size(need).min(n) }
            };
            let (ch, cw) = (crop(height), crop(width));
            let wavelength_px = 2.0 / 2f64.powf(log_edge(level + 1));
            for orientation in 0..orientations {
                let theta0 = std::f64::consts::PI * orientation as f64 / orientations as f64;
                let mut cells = Vec::new();
                for cy in 0..ch {
                    let ky = signed(cy, ch);
                    for cx in 0..cw {
                        let kx = signed(cx, cw);
                        let (r, theta) = radius(ky, kx);
                        if r == 0.0 {
                            continue;
                        }
                        let lr = r.log2();
                        let outer = if level == 0 {
                            if r < 1.0 { 1.0 } else { 0.0 }
                        } else {
                            (1.0 - hi_mask(lr, log_edge(level), step).powi(2)).sqrt()
                        };
                        let radial = outer * hi_mask(lr, log_edge(level + 1), step);
                        if radial == 0.0 {
                            continue;
                        }
                        // One-sided lobe around θ0: the band is analytic, its phase local.
                        let mut d = theta - theta0;
                        d = (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI;
                        if d.abs() >= std::f64::consts::FRAC_PI_2 {
                            continue;
                        }
                        let angular = lobe * d.cos().powi(orientations as i32 - 1);
                        let v = radial * angular;
                        if v == 0.0 {
                            continue;
                        }
                        let full = (ky.rem_euclid(height as i64) as usize) * width
                            + kx.rem_euclid(width as i64) as usize;
                        cells.push(((cy * cw + cx) as u32, full as u32, v as f32));
                    }
                }
                bands.push(Band {
                    level,
                    orientation,
                    height: ch,
                    width: cw,
                    wavelength_px,
                    cells,
                });
            }
        }
        Self {
            height,
            width,
            spacing,
            orientations,
            levels,
            bands,
            residual,
        }
    }

    /// Coefficients held per frame, all bands together.
    pub fn coefficient_count(&self) -> usize {
        self.bands.iter().map(Band::len).sum()
    }
}

/// FFT plans and buffers for one pyramid: decomposes frames and puts them back together.
pub struct Transform {
    pub pyramid: Pyramid,
    forward: Fft2,
    inverse: Fft2,
    band_forward: Vec<Fft2>,
    band_inverse: Vec<Fft2>,
}

/// A thread's buffers for one band.
#[derive(Default)]
pub struct Scratch {
    tmp: Vec<Complex32>,
    fft: Vec<Complex32>,
}

impl Transform {
    pub fn new(pyramid: Pyramid) -> Self {
        let mut planner = FftPlanner::new();
        let (h, w) = (pyramid.height, pyramid.width);
        let forward = Fft2::new(&mut planner, h, w, false);
        let inverse = Fft2::new(&mut planner, h, w, true);
        let band_forward = pyramid
            .bands
            .iter()
            .map(|b| Fft2::new(&mut planner, b.height, b.width, false))
            .collect();
        let band_inverse = pyramid
            .bands
            .iter()
            .map(|b| Fft2::new(&mut planner, b.height, b.width, true))
            .collect();
        Self {
            pyramid,
            forward,
            inverse,
            band_forward,
            band_inverse,
        }
    }

    /// The spectrum of a real image (row-major, the pyramid's size).
    pub fn spectrum(&self, image: &[f32], out: &mut Vec<Complex32>, scratch: &mut Scratch) {
        out.clear();
        out.extend(image.iter().map(|&v| Complex32::new(v, 0.0)));
        self.forward.run(out, &mut scratch.tmp, &mut scratch.fft);
    }

    /// Band `b`'s complex coefficients on its own grid, from the image's spectrum.
    pub fn band(
        &self,
        b: usize,
        spectrum: &[Complex32],
        out: &mut Vec<Complex32>,
        scratch: &mut Scratch,
    ) {
        let band = &self.pyramid.bands[b];
        out.clear();
        out.resize(band.len(), Complex32::default());
        for &(c, f, v) in &band.cells {
            out[c as usize] = spectrum[f as usize] * v;
        }
        self.band_inverse[b].run(out, &mut scratch.tmp, &mut scratch.fft);
        let n = 1.0 / band.len() as f32;
        for z in out.iter_mut() {
            *z *= n;
        }
    }

    /// Band `b`'s share of the reconstructed spectrum, from (changed) coefficients:
    /// (full-spectrum cell, value) pairs, written to `out`. `coefficients` is overwritten.
    pub fn band_back(
        &self,
        b: usize,
        coefficients: &mut [Complex32],
        out: &mut Vec<(u32, Complex32)>,
        scratch: &mut Scratch,
    ) {
        let band = &self.pyramid.bands[b];
        self.band_forward[b].run(coefficients, &mut scratch.tmp, &mut scratch.fft);
        out.clear();
        // Twice the one-sided filter: the real part of the inverse supplies the mirror.
        out.extend(
            band.cells
                .iter()
                .map(|&(c, f, v)| (f, coefficients[c as usize] * (2.0 * v))),
        );
    }

    /// The image from its residual-filtered spectrum plus every band's share. `spectrum`
    /// is the original image's spectrum (its residuals are kept as they are) and is
    /// overwritten.
    pub fn reconstruct<'a>(
        &self,
        spectrum: &mut [Complex32],
        shares: impl IntoIterator<Item = &'a [(u32, Complex32)]>,
        out: &mut Vec<f32>,
        scratch: &mut Scratch,
    ) {
        for (z, &g) in spectrum.iter_mut().zip(&self.pyramid.residual) {
            *z *= g;
        }
        for share in shares {
            for &(f, v) in share {
                spectrum[f as usize] += v;
            }
        }
        self.inverse
            .run(spectrum, &mut scratch.tmp, &mut scratch.fft);
        let n = 1.0 / spectrum.len() as f32;
        out.clear();
        out.extend(spectrum.iter().map(|z| z.re * n));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    fn image(h: usize, w: usize, seed: u64) -> Vec<f32> {
        // A bright disc with texture and noise: edges at every scale and orientation.
        let s = Stream::new(seed, 7);
        (0..h * w)
            .map(|i| {
                let (y, x) = ((i / w) as f64, (i % w) as f64);
                let r = ((y - h as f64 / 2.3).powi(2) + (x - w as f64 / 1.8).powi(2)).sqrt();
                let disc = if r < h.min(w) as f64 / 3.0 {
                    180.0
                } else {
                    40.0
                };
                (disc + 10.0 * (x / 3.0).sin() * (y / 5.0).cos() + 3.0 * s.normal(i as u64)) as f32
            })
            .collect()
    }

    fn round_trip(t: &Transform, img: &[f32]) -> Vec<f32> {
        let mut scratch = Scratch::default();
        let mut spec = Vec::new();
        t.spectrum(img, &mut spec, &mut scratch);
        let mut shares = Vec::new();
        for b in 0..t.pyramid.bands.len() {
            let mut c = Vec::new();
            t.band(b, &spec, &mut c, &mut scratch);
            let mut share = Vec::new();
            t.band_back(b, &mut c, &mut share, &mut scratch);
            shares.push(share);
        }
        let mut out = Vec::new();
        t.reconstruct(
            &mut spec,
            shares.iter().map(|s| s.as_slice()),
            &mut out,
            &mut scratch,
        );
        out
    }

    #[test]
    fn with_nothing_changed_the_pyramid_returns_its_input() {
        for (h, w, spacing, orientations) in [
            (64, 64, Spacing::Octave, 4),
            (90, 120, Spacing::Octave, 8),
            (75, 64, Spacing::HalfOctave, 4),
            (128, 96, Spacing::HalfOctave, 8),
        ] {
            let levels = Pyramid::levels_for(h, w, spacing);
            let t = Transform::new(Pyramid::new(h, w, spacing, orientations, levels));
            let img = image(h, w, 3);
            let out = round_trip(&t, &img);
            let range = img.iter().fold(f32::MIN, |a, &b| a.max(b))
                - img.iter().fold(f32::MAX, |a, &b| a.min(b));
            let err = img
                .iter()
                .zip(&out)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(
                err <= 1e-4 * range,
                "{h}×{w} {spacing:?} {orientations}: max error {err} of range {range}"
            );
        }
    }

    #[test]
    fn the_filters_tile_the_spectrum() {
        // Σ over bands of F(ω)² + F(−ω)², plus the residuals, is 1 at every frequency.
        let (h, w) = (48, 40);
        for spacing in [Spacing::Octave, Spacing::HalfOctave] {
            let p = Pyramid::new(h, w, spacing, 4, Pyramid::levels_for(h, w, spacing));
            let mut total: Vec<f64> = p.residual.iter().map(|&v| v as f64).collect();
            for b in &p.bands {
                for &(_, f, v) in &b.cells {
                    let (y, x) = (f as usize / w, f as usize % w);
                    let mirror = ((h - y) % h) * w + (w - x) % w;
                    total[f as usize] += (v as f64).powi(2);
                    total[mirror] += (v as f64).powi(2);
                }
            }
            for (i, t) in total.iter().enumerate() {
                assert!((t - 1.0).abs() < 1e-5, "{spacing:?} cell {i}: {t}");
            }
        }
    }

    #[test]
    fn a_shift_moves_each_band_phase_by_its_frequency() {
        // The local phase of an oriented band tracks a sub-pixel shift: the basis of PMM.
        let (h, w) = (64, 64);
        let t = Transform::new(Pyramid::new(h, w, Spacing::Octave, 4, 3));
        let grating = |shift: f64| -> Vec<f32> {
            (0..h * w)
                .map(|i| {
                    let x = (i % w) as f64 - shift;
                    (100.0 + 50.0 * (std::f64::consts::TAU * x / 16.0).cos()) as f32
                })
                .collect()
        };
        let mut scratch = Scratch::default();
        let mut phase = |img: &[f32]| {
            let mut spec = Vec::new();
            t.spectrum(img, &mut spec, &mut scratch);
            // Level 2 (λ ≈ 16 px), orientation 0 (x).
            let b = t
                .pyramid
                .bands
                .iter()
                .position(|b| b.level == 2 && b.orientation == 0)
                .unwrap();
            let mut c = Vec::new();
            t.band(b, &spec, &mut c, &mut scratch);
            c[c.len() / 2 + t.pyramid.bands[b].width / 2]
        };
        let a = phase(&grating(0.0));
        let b = phase(&grating(0.5));
        let dphi = (b * a.conj()).arg() as f64;
        let want = -std::f64::consts::TAU * 0.5 / 16.0;
        assert!(
            (dphi - want).abs() < 1e-3,
            "phase change {dphi}, expected {want}"
        );
    }
}
