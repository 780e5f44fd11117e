//! The paper's synthetic square (§3.3, Fig. 5): a bright square moving diagonally.

use serde::{Deserialize, Serialize};

use super::{GrayFrame, Scene, Truth, TruthRoi, quantise};
use crate::raster::blurred_overlap;
use crate::rng::Stream;

/// The paper's synthetic square: a bright square moving diagonally, x and y alike,
/// d(t) = amplitude · sin(2π f t + phase).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default)]
pub struct Square {
    pub width: u32,
    pub height: u32,
    pub side: f64,
    pub amplitude_px: f64,
    pub frequency_hz: f64,
    pub phase_rad: f64,
    pub fps: f64,
    pub frames: usize,
    pub background: f64,
    pub foreground: f64,
    pub noise_sigma: f64,
    pub seed: u64,
    /// More sinusoids added to the motion (e.g. a second mode).
    pub tones: Vec<Tone>,
    /// Whether the square also moves in y (the paper's diagonal motion); false = x only.
    pub moves_y: bool,
    /// Speckle on the square (for subset tracking): the contrast of a random pattern of
    /// Gaussian dots that moves with it, as a fraction of foreground − background; 0 = a
    /// plain square.
    pub speckle: f64,
    /// Radius (σ) of the speckle dots, px.
    pub speckle_px: f64,
    /// σ of the lens's Gaussian blur, px (0 = a perfect step at every edge).
    pub psf_px: f64,
}

/// One more sinusoid of a synthetic motion.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Tone {
    pub amplitude_px: f64,
    pub frequency_hz: f64,
    #[serde(default)]
    pub phase_rad: f64,
}

impl Default for Square {
    fn default() -> Self {
        Self {
            width: 400,
            height: 400,
            side: 220.0,
            amplitude_px: 1.0,
            frequency_hz: 5.0,
            phase_rad: 0.0,
            fps: 250.0,
            frames: 250,
            background: 40.0,
            foreground: 200.0,
            noise_sigma: 2.0,
            seed: 0,
            tones: Vec::new(),
            moves_y: true,
            speckle: 0.0,
            speckle_px: 1.5,
            psf_px: 0.0,
        }
    }
}

impl Square {
    /// Offset of the square from its rest position at frame `i` (x; y too if it moves).
    pub fn offset(&self, i: usize) -> f64 {
        let t = i as f64 / self.fps;
        let tone = |a: f64, f: f64, p: f64| a * (std::f64::consts::TAU * f * t + p).sin();
        tone(self.amplitude_px, self.frequency_hz, self.phase_rad)
            + self
                .tones
                .iter()
                .map(|k| tone(k.amplitude_px, k.frequency_hz, k.phase_rad))
                .sum::<f64>()
    }

    /// The speckle pattern at (u, v) px from the square's top-left corner, in about
    /// [−1, 1]: one dot of random sign per cell of a jittered grid.
    fn speckle_at(&self, u: f64, v: f64) -> f64 {
        let r = self.speckle_px;
        let cell = 2.5 * r;
        let dots = Stream::new(self.seed, 0x5EC);
        let (ci, cj) = ((u / cell).floor() as i64, (v / cell).floor() as i64);
        let mut t = 0.0;
        for j in cj - 1..=cj + 1 {
            for i in ci - 1..=ci + 1 {
                let k = ((j + 1_000) as u64) * 4_096 + (i + 1_000) as u64;
                let cx = (i as f64 + dots.uniform(3 * k)) * cell;
                let cy = (j as f64 + dots.uniform(3 * k + 1)) * cell;
                let sign = if dots.uniform(3 * k + 2) < 0.5 {
                    -1.0
                } else {
                    1.0
                };
                let d2 = (u - cx).powi(2) + (v - cy).powi(2);
                t += sign * (-d2 / (2.0 * r * r)).exp();
            }
        }
        t
    }

    /// Left/top edge of the square at rest.
    fn rest_min(&self) -> (f64, f64) {
        (
            (self.width as f64 - self.side) / 2.0,
            (self.height as f64 - self.side) / 2.0,
        )
    }
}

impl Scene for Square {
    fn width(&self) -> u32 {
        self.width
    }
    fn height(&self) -> u32 {
        self.height
    }
    fn fps(&self) -> f64 {
        self.fps
    }
    fn frame_count(&self) -> usize {
        self.frames
    }

    fn render(&self, index: usize) -> GrayFrame {
        let d = self.offset(index);
        let (x0, y0) = self.rest_min();
        let (x0, y0) = (x0 + d, y0 + if self.moves_y { d } else { 0.0 });
        let (x1, y1) = (x0 + self.side, y0 + self.side);
        let noise = Stream::new(self.seed, 0x5155).child(index as u64);
        // A Gaussian blur of the square is the product of two 1-D blurs.
        let cover = |p: u32, a0: f64, a1: f64| {
            blurred_overlap(p as f64, p as f64 + 1.0, a0, a1, self.psf_px)
        };
        let cover_x: Vec<f64> = (0..self.width).map(|x| cover(x, x0, x1)).collect();
        let mut pixels = Vec::with_capacity((self.width * self.height) as usize);
        for y in 0..self.height {
            let cy = cover(y, y0, y1);
            for (x, cx) in cover_x.iter().enumerate() {
                let mut contrast = self.foreground - self.background;
                if self.speckle > 0.0 && cx * cy > 0.0 {
                    // The dots are sampled at the pixel centre, in the square's frame.
                    let t = self.speckle_at(x as f64 + 0.5 - x0, y as f64 + 0.5 - y0);
                    contrast *= 1.0 + self.speckle * t;
                }
                let v = self.background + contrast * cx * cy;
                let n = (y as u64) * self.width as u64 + x as u64;
                pixels.push(quantise(v + self.noise_sigma * noise.normal(n)));
            }
        }
        GrayFrame {
            width: self.width,
            height: self.height,
            pixels,
        }
    }

    fn truth(&self) -> Truth {
        let (x0, y0) = self.rest_min();
        let d0 = self.offset(0);
        let series: Vec<f64> = (0..self.frames).map(|i| self.offset(i) - d0).collect();
        let series_y = if self.moves_y {
            series.clone()
        } else {
            vec![0.0; self.frames]
        };
        let (right, bottom) = (x0 + self.side, y0 + self.side);
        let half = 20u32;
        let span = (self.side * 0.45) as u32;
        let cx = (self.width / 2).saturating_sub(span / 2);
        let cy = (self.height / 2).saturating_sub(span / 2);
        Truth {
            kind: "square".into(),
            width: self.width,
            height: self.height,
            fps: self.fps,
            frame_count: self.frames,
            noise_sigma: self.noise_sigma,
            seed: self.seed,
            parameters: serde_json::to_value(self).expect("serialisable"),
            rois: vec![
                TruthRoi {
                    name: "right_edge".into(),
                    x: right as u32 - half,
                    y: cy,
                    width: 2 * half,
                    height: span,
                    direction: "x".into(),
                    dx: series.clone(),
                    dy: series_y.clone(),
                },
                TruthRoi {
                    name: "bottom_edge".into(),
                    x: cx,
                    y: bottom as u32 - half,
                    width: span,
                    height: 2 * half,
                    direction: "y".into(),
                    dx: series,
                    dy: series_y,
                },
            ],
        }
    }
}
