//! Phase-based motion magnification (the paper's PMM, eq. 10–11, after Wadhwa et al.).
//! Each frame is split by a complex steerable pyramid ([`pyramid`]); every coefficient's
//! local phase, relative to the first frame and unwrapped over time, goes through a
//! streaming Butterworth band-pass ([`temporal`]); the band-passed phase is multiplied
//! by α and added back, and the frame is rebuilt. Only the running filter state is kept,
//! so memory does not grow with the number of frames.
//!
//! A level of wavelength λ can carry a magnified motion α·δ of at most λ/2: beyond it the
//! amplified phase wraps past ±π and the level moves its detail the wrong way. The
//! amplified phase is bounded by π per coefficient, and the share of amplitude that hit
//! the bound is reported per level instead of passing silently. (Wadhwa et al. quote
//! λ/4 as where artefacts start; on the synthetic square a π/2 bound held the tracked
//! 5 Hz gain at α = 10 to 8.1× of 11, the π bound gives 10.0×.)

mod fastmath;
mod kernels;
pub mod pyramid;
pub mod temporal;

use rayon::prelude::*;
use rustfft::num_complex::Complex32;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use pyramid::{Pyramid, Scratch, Spacing, Transform};
use temporal::BandPass;

/// The magnified phase of a level is bounded by this (α·δ ≤ λ/2).
pub const PHASE_BOUND: f32 = std::f32::consts::PI;

/// How a job magnifies (the `magnification` member of a job spec); the band and α come
/// from `bands`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Options {
    /// Radial spacing of the pyramid: "octave" (default) or "half_octave".
    pub pyramid: Spacing,
    /// Orientations per level: 4 (default) or 8.
    pub orientations: usize,
    /// Pyramid levels; by default as many as the crop allows (the coarsest grid ≥ 8 px).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub levels: Option<usize>,
    /// σ (px, on each level's own grid) of the amplitude-weighted Gaussian smoothing of
    /// the band-passed phase; 0 = none (default).
    pub sigma: f64,
    /// Remove motion outside the band (the output phase is the reference phase plus
    /// (1 + α) times the band-passed phase); default false.
    pub attenuate: bool,
    /// Sections of the Butterworth band-pass (its order); default 4.
    pub filter_order: usize,
    /// Levels of a shorter wavelength (px) are left out of the magnified frames instead
    /// of clipped: their detail is blurred away, and what remains moves without the
    /// fine levels' ghosts. 2·α·δ (δ the band's largest motion) leaves out the levels
    /// whose bound the motion exceeds (a kept one may still clip a little where the
    /// band-pass overshoots as it settles: it is reported); default 0 (every level kept).
    #[serde(skip_serializing_if = "is_zero")]
    pub min_wavelength_px: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Options {
    /// Whether a level of this wavelength is left out (`min_wavelength_px`).
    pub fn leaves_out(&self, wavelength_px: f64) -> bool {
        wavelength_px < self.min_wavelength_px
    }
}

impl Default for Options {
    fn default() -> Self {
        Self {
            pyramid: Spacing::Octave,
            orientations: 4,
            levels: None,
            sigma: 0.0,
            attenuate: false,
            filter_order: 4,
            min_wavelength_px: 0.0,
        }
    }
}

/// What one pyramid level did over a run (one ROI, one band).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LevelReport {
    pub level: usize,
    /// Wavelength at the centre of the level, px.
    pub wavelength_px: f64,
    /// The largest in-band motion the level can magnify by α without wrapping:
    /// λ / (2 α), px (null when α = 0).
    pub max_motion_px: Option<f64>,
    /// Amplitude-weighted RMS of the band-passed motion the level saw, px (0 for a level
    /// left out: it is not computed).
    pub motion_rms_px: f64,
    /// Amplitude-weighted share of coefficient-frames whose magnified phase hit the bound.
    pub clipped_fraction: f64,
    /// The level was left out of the magnified frames (`min_wavelength_px`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub left_out: bool,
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
    /// The report of band `band` (its `low_hz`..`high_hz`, magnified by `alpha`) on ROI
    /// `roi`, from its levels' reports; warns of the levels that clipped.
    pub fn new(
        band: u32,
        roi: &str,
        (low_hz, high_hz): (f64, f64),
        alpha: f64,
        levels: Vec<LevelReport>,
    ) -> Self {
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
                alpha,
                clipped.join(", ")
            )
        });
        Self {
            band,
            roi: roi.to_owned(),
            low_hz,
            high_hz,
            alpha,
            levels,
            warning,
        }
    }
}

#[derive(Default, Clone, Copy)]
struct Stats {
    weight: f64,
    clipped: f64,
    phase_sq: f64,
}

/// One band's running state: per coefficient the previous value (for unwrapping), the
/// unwrapped phase relative to the first frame, the band-pass state and, when
/// attenuating, the first frame's unit phasor.
struct BandState {
    prev: Vec<Complex32>,
    phase: Vec<f32>,
    iir: Vec<f32>,
    reference: Vec<Complex32>,
    coefficients: Vec<Complex32>,
    passed: Vec<f32>,
    amplitude: Vec<f32>,
    share: Vec<(u32, Complex32)>,
    scratch: Scratch,
    stats: Stats,
}

/// Magnifies one stream of equally sized images (one ROI crop, one band).
pub struct Magnifier {
    transform: Transform,
    alpha: f32,
    options: Options,
    sections: Vec<[f32; 4]>,
    bands: Vec<BandState>,
    spectrum: Vec<Complex32>,
    scratch: Scratch,
    frames: usize,
}

impl Magnifier {
    /// For `height` × `width` images at `fps`, magnifying [low_hz, high_hz] by `alpha`.
    pub fn new(
        height: usize,
        width: usize,
        fps: f64,
        (low_hz, high_hz, alpha): (f64, f64, f64),
        options: &Options,
    ) -> Self {
        let levels = options
            .levels
            .unwrap_or_else(|| Pyramid::levels_for(height, width, options.pyramid));
        let pyramid = Pyramid::new(height, width, options.pyramid, options.orientations, levels);
        let filter = BandPass::butterworth(low_hz, high_hz, fps, options.filter_order);
        let order = filter.sections.len();
        let bands = pyramid
            .bands
            .iter()
            .map(|b| {
                // A band left out holds no state.
                let n = if options.leaves_out(b.wavelength_px) {
                    0
                } else {
                    b.len()
                };
                BandState {
                    prev: vec![Complex32::default(); n],
                    phase: vec![0.0; n],
                    iir: vec![0.0; 2 * order * n],
                    reference: if options.attenuate {
                        vec![Complex32::default(); n]
                    } else {
                        Vec::new()
                    },
                    coefficients: Vec::with_capacity(n),
                    passed: vec![0.0; n],
                    amplitude: vec![0.0; n],
                    share: Vec::new(),
                    scratch: Scratch::default(),
                    stats: Stats::default(),
                }
            })
            .collect();
        Self {
            transform: Transform::new(pyramid),
            alpha: alpha as f32,
            options: *options,
            sections: filter.coefficients_f32(),
            bands,
            spectrum: Vec::new(),
            scratch: Scratch::default(),
            frames: 0,
        }
    }

    pub fn pyramid(&self) -> &Pyramid {
        &self.transform.pyramid
    }

    /// The next frame, magnified, into `out` (same size, not clamped to 0..255).
    pub fn push(&mut self, image: &[f32], out: &mut Vec<f32>) {
        let t = &self.transform;
        t.spectrum(image, &mut self.spectrum, &mut self.scratch);
        let first = self.frames == 0;
        let (alpha, sections, options) = (self.alpha, &self.sections, &self.options);
        let spectrum = &self.spectrum;
        self.bands
            .par_iter_mut()
            .enumerate()
            .for_each(|(b, state)| {
                if options.leaves_out(t.pyramid.bands[b].wavelength_px) {
                    // Left out: the band adds nothing to the frame.
                    state.share.clear();
                    return;
                }
                let mut c = std::mem::take(&mut state.coefficients);
                t.band(b, spectrum, &mut c, &mut state.scratch);
                let band = &t.pyramid.bands[b];
                state.process(
                    &mut c,
                    first,
                    alpha,
                    sections,
                    options,
                    band.width,
                    band.height,
                );
                let mut share = std::mem::take(&mut state.share);
                t.band_back(b, &mut c, &mut share, &mut state.scratch);
                state.share = share;
                state.coefficients = c;
            });
        let shares = self.bands.iter().map(|s| s.share.as_slice());
        t.reconstruct(&mut self.spectrum, shares, out, &mut self.scratch);
        self.frames += 1;
    }

    /// Per level, what the run saw so far.
    pub fn report(&self) -> Vec<LevelReport> {
        let p = &self.transform.pyramid;
        (0..p.levels)
            .map(|level| {
                let mut s = Stats::default();
                let mut wavelength_px = 0.0;
                for (band, state) in p.bands.iter().zip(&self.bands) {
                    if band.level == level {
                        s.weight += state.stats.weight;
                        s.clipped += state.stats.clipped;
                        s.phase_sq += state.stats.phase_sq;
                        wavelength_px = band.wavelength_px;
                    }
                }
                let w = s.weight.max(f64::MIN_POSITIVE);
                LevelReport {
                    level,
                    wavelength_px,
                    max_motion_px: (self.alpha > 0.0)
                        .then(|| wavelength_px / (2.0 * self.alpha as f64)),
                    motion_rms_px: (s.phase_sq / w).sqrt() * wavelength_px / std::f64::consts::TAU,
                    clipped_fraction: s.clipped / w,
                    left_out: self.options.leaves_out(wavelength_px),
                }
            })
            .collect()
    }
}

impl BandState {
    #[allow(clippy::too_many_arguments)]
    fn process(
        &mut self,
        c: &mut [Complex32],
        first: bool,
        alpha: f32,
        sections: &[[f32; 4]],
        options: &Options,
        width: usize,
        height: usize,
    ) {
        if first {
            self.prev.copy_from_slice(c);
            if options.attenuate {
                for (r, z) in self.reference.iter_mut().zip(c.iter()) {
                    let n = z.norm();
                    *r = if n > 0.0 {
                        z / n
                    } else {
                        Complex32::new(1.0, 0.0)
                    };
                }
            }
            // The first frame is the reference: its band-passed phase is 0.
            return;
        }
        // Unwrap, band-pass (one section at a time over all coefficients: the state is
        // section-major), magnify: plain passes over arrays, vectorised.
        let n = c.len();
        kernels::unwrap(c, &mut self.prev, &mut self.phase);
        self.passed.copy_from_slice(&self.phase);
        for (k, &coefficients) in sections.iter().enumerate() {
            let (s0, s1) = self.iir[2 * k * n..2 * (k + 1) * n].split_at_mut(n);
            kernels::section(&mut self.passed, s0, s1, coefficients);
        }
        kernels::amplitude(c, &mut self.amplitude);
        if options.sigma > 0.0 {
            smooth_weighted(
                &mut self.passed,
                &self.amplitude,
                width,
                height,
                options.sigma,
            );
        }
        // What the level carried, in f32 partial sums folded into f64 every 4096.
        let mut stats = Stats::default();
        for (a, p) in self.amplitude.chunks(4096).zip(self.passed.chunks(4096)) {
            let (mut weight, mut clipped, mut phase_sq) = (0f32, 0f32, 0f32);
            for (&a, &p) in a.iter().zip(p) {
                weight += a;
                phase_sq += a * p * p;
                if (alpha * p).abs() > PHASE_BOUND {
                    clipped += a;
                }
            }
            stats.weight += weight as f64;
            stats.clipped += clipped as f64;
            stats.phase_sq += phase_sq as f64;
        }
        kernels::rotate(
            c,
            &self.passed,
            &self.amplitude,
            &self.reference,
            alpha,
            PHASE_BOUND,
        );
        self.stats.weight += stats.weight;
        self.stats.clipped += stats.clipped;
        self.stats.phase_sq += stats.phase_sq;
    }
}

/// `x` wrapped into [−π, π].
#[inline(always)]
fn wrap(x: f32) -> f32 {
    let t = std::f32::consts::TAU;
    x - t * ((x + std::f32::consts::PI) / t).floor()
}

/// `values` ← G_σ ∗ (w · values) / G_σ ∗ w, separable, edges clamped.
fn smooth_weighted(values: &mut [f32], weights: &[f32], width: usize, height: usize, sigma: f64) {
    let radius = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let mut num: Vec<f32> = values.iter().zip(weights).map(|(v, w)| v * w).collect();
    let mut den: Vec<f32> = weights.to_vec();
    let mut tmp = vec![0f32; values.len()];
    // One pass of the kernel along x (step 1) or y (step = width), edges clamped.
    let pass = |src: &[f32], dst: &mut [f32], along_x: bool| {
        let (n, step) = if along_x { (width, 1) } else { (height, width) };
        for y in 0..height {
            for x in 0..width {
                let (at, base) = if along_x { (x, y * width) } else { (y, x) };
                let mut s = 0.0;
                for (j, k) in kernel.iter().enumerate() {
                    let i = (at as i64 + j as i64 - radius).clamp(0, n as i64 - 1) as usize;
                    s += k * src[base + i * step];
                }
                dst[y * width + x] = s;
            }
        }
    };
    for plane in [&mut num, &mut den] {
        pass(plane, &mut tmp, true);
        pass(&tmp, plane, false);
    }
    for ((v, n), d) in values.iter_mut().zip(&num).zip(&den) {
        *v = if *d > 0.0 { n / d } else { 0.0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vertical edge (step) at `x0 + shift`, anti-aliased by area coverage.
    fn edge(h: usize, w: usize, x0: f64, shift: f64) -> Vec<f32> {
        (0..h * w)
            .map(|i| {
                let x = (i % w) as f64;
                let cover = (x + 1.0 - (x0 + shift)).clamp(0.0, 1.0);
                (40.0 + 160.0 * cover) as f32
            })
            .collect()
    }

    #[test]
    fn alpha_zero_leaves_frames_unchanged() {
        let (h, w, fps) = (48, 64, 50.0);
        let mut m = Magnifier::new(h, w, fps, (4.0, 6.0, 0.0), &Options::default());
        let mut out = Vec::new();
        for i in 0..20 {
            let s = 0.5 * (std::f64::consts::TAU * 5.0 * i as f64 / fps).sin();
            let img = edge(h, w, 30.0, s);
            m.push(&img, &mut out);
            let err = img
                .iter()
                .zip(&out)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            // f32 FFTs over a 200-gray range: rounding of a few 1e-5.
            assert!(err < 1e-3, "frame {i}: max change {err} gray levels");
        }
    }

    /// A grating of wavelength `lambda` along x, shifted by `shift`.
    fn grating(h: usize, w: usize, lambda: f64, shift: f64) -> Vec<f32> {
        (0..h * w)
            .map(|i| {
                let x = (i % w) as f64 - shift;
                (100.0 + 50.0 * (std::f64::consts::TAU * x / lambda).cos()) as f32
            })
            .collect()
    }

    /// The grating's shift on the middle row, from its phase.
    fn grating_shift(img: &[f32], h: usize, w: usize, lambda: f64) -> f64 {
        let (mut s, mut c) = (0.0, 0.0);
        for x in 0..w {
            let v = img[(h / 2) * w + x] as f64;
            let ph = std::f64::consts::TAU * x as f64 / lambda;
            s += v * ph.sin();
            c += v * ph.cos();
        }
        s.atan2(c) * lambda / std::f64::consts::TAU
    }

    #[test]
    fn an_in_band_shift_is_magnified_and_an_out_of_band_one_is_not() {
        // 0.2 px of motion through a 4–6 Hz band with α = 4: at 5 Hz the grating should
        // move (1 + α) · 0.2 px once the filter has settled, at 15 Hz by 0.2 px (the
        // band-pass leaves |H(15 Hz)| ≈ 3e-4), on a fine and a coarse level alike.
        // With and without the amplitude-weighted smoothing of the phase.
        let (h, w, fps, alpha) = (64, 64, 50.0, 4.0);
        for (lambda, sigma) in [(6.4, 0.0), (16.0, 0.0), (16.0, 1.5)] {
            for (tone, want) in [(5.0, 1.0 + alpha), (15.0, 1.0)] {
                let options = Options {
                    sigma,
                    ..Options::default()
                };
                let mut m = Magnifier::new(h, w, fps, (4.0, 6.0, alpha), &options);
                let mut out = Vec::new();
                let (mut s, mut c, mut count) = (0.0, 0.0, 0);
                for i in 0..200 {
                    let ph = std::f64::consts::TAU * tone * i as f64 / fps;
                    m.push(&grating(h, w, lambda, 0.2 * ph.sin()), &mut out);
                    if i >= 100 {
                        let d = grating_shift(&out, h, w, lambda);
                        s += d * ph.sin();
                        c += d * ph.cos();
                        count += 1;
                    }
                }
                let gain = 2.0 * (s * s + c * c).sqrt() / count as f64 / 0.2;
                assert!(
                    (gain - want).abs() < 0.02 * want,
                    "λ {lambda}, {tone} Hz: gain {gain:.4}, expected {want}"
                );
            }
        }
    }

    #[test]
    fn attenuation_removes_the_motion_outside_the_band() {
        let (h, w, fps, alpha) = (64, 64, 50.0, 4.0);
        let options = Options {
            attenuate: true,
            ..Options::default()
        };
        for (tone, want) in [(5.0, 1.0 + alpha), (15.0, 0.0)] {
            let mut m = Magnifier::new(h, w, fps, (4.0, 6.0, alpha), &options);
            let mut out = Vec::new();
            let (mut s, mut c, mut count) = (0.0, 0.0, 0);
            for i in 0..200 {
                let ph = std::f64::consts::TAU * tone * i as f64 / fps;
                m.push(&grating(h, w, 16.0, 0.2 * ph.sin()), &mut out);
                if i >= 100 {
                    let d = grating_shift(&out, h, w, 16.0);
                    s += d * ph.sin();
                    c += d * ph.cos();
                    count += 1;
                }
            }
            let gain = 2.0 * (s * s + c * c).sqrt() / count as f64 / 0.2;
            assert!(
                (gain - want).abs() < 0.02 * want.max(1.0),
                "{tone} Hz: gain {gain:.4}, expected {want}"
            );
        }
    }

    #[test]
    fn a_motion_beyond_a_level_bound_is_reported_clipped() {
        let (h, w, fps) = (48, 64, 50.0);
        let mut m = Magnifier::new(h, w, fps, (4.0, 6.0, 20.0), &Options::default());
        let mut out = Vec::new();
        for i in 0..100 {
            let ph = std::f64::consts::TAU * 5.0 * i as f64 / fps;
            m.push(&edge(h, w, 30.0, 1.0 * ph.sin()), &mut out);
        }
        let r = m.report();
        // λ0 = 4 px carries α·δ ≤ 2 px, so δ ≤ 0.1 px: the 1 px motion exceeds it.
        assert_eq!(r[0].wavelength_px, 4.0);
        assert!((r[0].max_motion_px.unwrap() - 0.1).abs() < 1e-9);
        assert!(r[0].clipped_fraction > 0.2, "{:?}", r[0]);
        assert!(r[0].motion_rms_px > 0.3, "{:?}", r[0]);
    }

    #[test]
    fn levels_below_the_minimum_wavelength_are_left_out_and_do_not_clip() {
        // The 1 px motion at α = 20 needs λ ≥ 2·α·δ = 40 px: of λ 4…64 only 64 is kept.
        let (h, w, fps) = (96, 128, 50.0);
        let options = Options {
            min_wavelength_px: 40.0,
            ..Options::default()
        };
        let mut m = Magnifier::new(h, w, fps, (4.0, 6.0, 20.0), &options);
        let mut out = Vec::new();
        // A fine grating (λ 4 px, ±10) over the edge: level 0's detail.
        let fine = grating(h, w, 4.0, 0.0);
        let fine_amplitude = |img: &[f32]| {
            let (mut s, mut c) = (0.0, 0.0);
            for x in 0..w {
                let ph = std::f64::consts::TAU * x as f64 / 4.0;
                s += img[(h / 2) * w + x] as f64 * ph.sin();
                c += img[(h / 2) * w + x] as f64 * ph.cos();
            }
            2.0 * (s * s + c * c).sqrt() / w as f64
        };
        for i in 0..100 {
            let ph = std::f64::consts::TAU * 5.0 * i as f64 / fps;
            let mut frame = edge(h, w, 60.0, ph.sin());
            for (v, g) in frame.iter_mut().zip(&fine) {
                *v += 0.2 * (g - 100.0);
            }
            m.push(&frame, &mut out);
        }
        let r = m.report();
        assert_eq!(r.len(), 5);
        for l in &r {
            assert_eq!(l.left_out, l.wavelength_px < 40.0, "{l:?}");
            if l.left_out {
                assert_eq!((l.clipped_fraction, l.motion_rms_px), (0.0, 0.0), "{l:?}");
            }
        }
        // The grating (±10 in, measured on the frame before) is gone from the output.
        assert!(fine_amplitude(&out) < 0.5, "{}", fine_amplitude(&out));
    }

    #[test]
    fn smoothing_keeps_a_constant_phase() {
        let (w, h) = (9, 7);
        let mut v = vec![0.3f32; w * h];
        let wt: Vec<f32> = (0..w * h).map(|i| (i % 5) as f32).collect();
        smooth_weighted(&mut v, &wt, w, h, 1.5);
        assert!(v.iter().all(|x| (x - 0.3).abs() < 1e-6));
    }
}
