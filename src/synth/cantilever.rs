//! A cantilever beam vibrating in Euler–Bernoulli modes in front of a cluttered, unevenly
//! lit background, with the hard parts of real scenes ([`Hazards`]) on request.

use serde::{Deserialize, Serialize};

use super::{GrayFrame, Scene, Truth, TruthRoi, quantise};
use crate::raster::{add_blurred_column, overlap};
use crate::rng::Stream;

/// One bending mode of the cantilever.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Mode {
    pub frequency_hz: f64,
    /// Deflection of the tip, pixels (positive down).
    pub tip_amplitude_px: f64,
    pub phase_rad: f64,
}

/// A horizontal cantilever clamped on the left, vibrating vertically.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default)]
pub struct Cantilever {
    pub width: u32,
    pub height: u32,
    /// Clamp position and beam length along x, pixels.
    pub clamp_x: f64,
    pub length_px: f64,
    /// Beam centreline at rest and thickness, pixels.
    pub center_y: f64,
    pub thickness_px: f64,
    pub modes: Vec<Mode>,
    pub fps: f64,
    pub frames: usize,
    pub beam_level: f64,
    /// Lighting falls from 1 + gradient/2 on the right to 1 − gradient/2 on the left.
    pub lighting_gradient: f64,
    /// Number of static clutter shapes behind the beam.
    pub clutter: usize,
    /// σ of the lens's Gaussian blur across the beam's edges, px (0 = perfect steps).
    /// The static background is drawn sharp; it carries no motion.
    pub psf_px: f64,
    pub noise_sigma: f64,
    pub seed: u64,
    /// ROIs suggested in the truth file, spread along the beam's top edge, each
    /// `roi_width` × `roi_height` px centred on it.
    pub rois: usize,
    pub roi_width: u32,
    pub roi_height: u32,
    /// All light scaled by this before the noise (0.25: a quarter of the light).
    pub brightness: f64,
    /// What a real rig puts in the way: occluders, a hot spot, a moving distractor.
    pub hazards: Hazards,
    /// The static background, computed on first render (not part of the parameters).
    #[serde(skip)]
    pub cache: BackgroundCache,
}

/// The hard parts of a real rig's scene, each off by default: what stands in front of the
/// beam, light that clips, and an edge nearby that moves on its own.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Hazards {
    pub bar: Option<Bar>,
    pub wires: Option<Wires>,
    pub hot_spot: Option<HotSpot>,
    pub distractor: Option<Distractor>,
}

/// A static vertical bar in front of everything (a stand, a cable duct), the frame's full
/// height.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Bar {
    pub x_px: f64,
    pub width_px: f64,
    pub level: f64,
}

/// Thin static wires in front of everything, slanted by `slant` px across per px down,
/// each crossing the beam's top edge (at rest) at one of `at_px`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Wires {
    pub at_px: Vec<f64>,
    pub width_px: f64,
    pub level: f64,
    pub slant: f64,
}

/// A specular hot spot: the beam's light times 1 + `gain` over [x0, x1) px (raised-cosine
/// flanks of `HOT_FLANK_PX` each side), enough to clip its face at 255.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct HotSpot {
    pub x0_px: f64,
    pub x1_px: f64,
    pub gain: f64,
}

/// A bright horizontal bar over [x0, x1) px whose bottom edge is `gap_px` above the beam's
/// top edge at rest, moving vertically by `amplitude_px`·sin(2π·`frequency_hz`·t): a
/// second edge in a user's ROI that is not the structure's.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Distractor {
    pub x0_px: f64,
    pub x1_px: f64,
    pub gap_px: f64,
    pub thickness_px: f64,
    pub level: f64,
    pub frequency_hz: f64,
    pub amplitude_px: f64,
}

/// Width of a hot spot's raised-cosine flanks, px.
const HOT_FLANK_PX: f64 = 16.0;

impl Hazards {
    /// A dark bar 14 px wide at 30 % of the beam's length, and three wires 1.5 px wide
    /// crossing the top edge at 47, 64 and 86 % of it (through the middle of the 16 truth
    /// ROIs' 8th, 11th and 15th).
    pub fn occluders(beam: &Cantilever) -> Self {
        Self {
            bar: Some(Bar {
                x_px: beam.clamp_x + 0.3 * beam.length_px,
                width_px: 14.0,
                level: 30.0,
            }),
            wires: Some(Wires {
                at_px: [0.47, 0.64, 0.86]
                    .iter()
                    .map(|f| beam.clamp_x + f * beam.length_px)
                    .collect(),
                width_px: 1.5,
                level: 45.0,
                slant: 0.35,
            }),
            ..Self::default()
        }
    }

    /// Light × 2.2 over the quarter of the beam from 55 % to 80 % of its length.
    pub fn hot_spot(beam: &Cantilever) -> Self {
        Self {
            hot_spot: Some(HotSpot {
                x0_px: beam.clamp_x + 0.55 * beam.length_px,
                x1_px: beam.clamp_x + 0.80 * beam.length_px,
                gain: 1.2,
            }),
            ..Self::default()
        }
    }

    /// A bar 3 px thick, level 250, 5 px above the beam's top edge over its middle half,
    /// moving 0.8 px at `frequency_hz`.
    pub fn distractor(beam: &Cantilever, frequency_hz: f64) -> Self {
        Self {
            distractor: Some(Distractor {
                x0_px: beam.clamp_x + 0.25 * beam.length_px,
                x1_px: beam.clamp_x + 0.75 * beam.length_px,
                gap_px: 5.0,
                thickness_px: 3.0,
                level: 250.0,
                frequency_hz,
                amplitude_px: 0.8,
            }),
            ..Self::default()
        }
    }

    /// The light a hot spot adds at column centre `x`, as a factor.
    fn light_at(&self, x: f64) -> f64 {
        let Some(h) = self.hot_spot else {
            return 1.0;
        };
        let ramp = |d: f64| {
            if d >= HOT_FLANK_PX {
                1.0
            } else if d <= 0.0 {
                0.0
            } else {
                0.5 - 0.5 * (std::f64::consts::PI * d / HOT_FLANK_PX).cos()
            }
        };
        let inside = ramp(x - h.x0_px + HOT_FLANK_PX).min(ramp(h.x1_px + HOT_FLANK_PX - x));
        1.0 + h.gain * inside
    }
}

/// Remembers a cantilever's static background together with the parameters it was drawn
/// from, so frames reuse it and a changed scene never sees a stale one.
#[derive(Default)]
pub struct BackgroundCache(std::sync::Mutex<Option<CachedBackground>>);

/// The parameters a background was drawn from, and the background.
type CachedBackground = (Vec<u64>, std::sync::Arc<Background>);

/// What does not move: the clutter behind the beam, and the occluders in front of it
/// (per pixel the share of it they cover, and their level).
struct Background {
    behind: Vec<f64>,
    front: Vec<(f64, f64)>,
}

impl Clone for BackgroundCache {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl std::fmt::Debug for BackgroundCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BackgroundCache")
    }
}

impl Default for Cantilever {
    fn default() -> Self {
        Self {
            width: 1024,
            height: 192,
            clamp_x: 64.0,
            length_px: 896.0,
            center_y: 96.0,
            thickness_px: 24.0,
            modes: vec![
                Mode {
                    frequency_hz: 14.95,
                    tip_amplitude_px: 0.5,
                    phase_rad: 0.0,
                },
                Mode {
                    frequency_hz: 93.10,
                    tip_amplitude_px: 0.15,
                    phase_rad: 0.7,
                },
                Mode {
                    frequency_hz: 261.70,
                    tip_amplitude_px: 0.05,
                    phase_rad: 1.9,
                },
                Mode {
                    frequency_hz: 498.50,
                    tip_amplitude_px: 0.02,
                    phase_rad: 2.8,
                },
            ],
            fps: 1500.0,
            frames: 1500,
            beam_level: 215.0,
            lighting_gradient: 0.4,
            clutter: 40,
            psf_px: 0.5,
            noise_sigma: 1.0,
            seed: 0,
            rois: 16,
            roi_width: 48,
            roi_height: 32,
            brightness: 1.0,
            hazards: Hazards::default(),
            cache: BackgroundCache::default(),
        }
    }
}

pub use crate::modal::beam::mode_shape as cantilever_mode_shape;

impl Cantilever {
    /// Deflection (pixels, down positive) of the beam at `x` (pixels) and time `t`.
    pub fn deflection(&self, x: f64, t: f64) -> f64 {
        let xi = ((x - self.clamp_x) / self.length_px).clamp(0.0, 1.0);
        self.modes
            .iter()
            .enumerate()
            .map(|(k, m)| {
                m.tip_amplitude_px
                    * cantilever_mode_shape(k, xi)
                    * (std::f64::consts::TAU * m.frequency_hz * t + m.phase_rad).sin()
            })
            .sum()
    }

    /// Each mode's true shape at the truth's ROIs: the mode's mean deflection over each
    /// ROI's columns (what an edge tracked across the ROI sees), one value per ROI.
    pub fn roi_shapes(&self, truth: &Truth) -> Vec<Vec<f64>> {
        (0..self.modes.len())
            .map(|k| {
                truth
                    .rois
                    .iter()
                    .map(|r| {
                        (0..r.width)
                            .map(|c| {
                                let x = r.x as f64 + c as f64 + 0.5;
                                cantilever_mode_shape(k, (x - self.clamp_x) / self.length_px)
                            })
                            .sum::<f64>()
                            / r.width as f64
                    })
                    .collect()
            })
            .collect()
    }

    /// Frame `index`'s light before the noise and the 8-bit quantisation, row-major, with
    /// the beam (not its background, nor the distractor) moved down by `beam_shift_px`:
    /// what a bound on an ROI's reading is computed from (the change of each pixel's
    /// light with the beam's position).
    pub fn light(&self, index: usize, beam_shift_px: f64) -> Vec<f64> {
        const SUB: usize = 8;
        let t = index as f64 / self.fps;
        let (w, h) = (self.width as usize, self.height as usize);
        let bg = self.background();
        let (beam_x0, beam_x1) = (self.clamp_x, self.clamp_x + self.length_px);
        // Per column: how much of each row the beam covers, averaged over SUB sub-columns
        // (each with the beam's top and bottom at its centre), times how much of the
        // column's width the beam spans. Column-major.
        let mut cover = vec![0.0; w * h];
        for (x, rows) in cover.chunks_mut(h).enumerate() {
            let along = overlap(x as f64, x as f64 + 1.0, beam_x0, beam_x1);
            if along <= 0.0 {
                continue;
            }
            let weight = along / SUB as f64;
            for s in 0..SUB {
                let xs = x as f64 + (s as f64 + 0.5) / SUB as f64;
                let c = self.center_y + beam_shift_px + self.deflection(xs, t);
                let (top, bottom) = (c - self.thickness_px / 2.0, c + self.thickness_px / 2.0);
                add_blurred_column(rows, top, bottom, self.psf_px, weight);
            }
        }
        // The distractor's cover, the same way, column-major.
        let mut distractor = Vec::new();
        if let Some(d) = self.hazards.distractor {
            distractor = vec![0.0; w * h];
            let bottom = self.center_y - self.thickness_px / 2.0 - d.gap_px
                + d.amplitude_px * (std::f64::consts::TAU * d.frequency_hz * t).sin();
            for (x, rows) in distractor.chunks_mut(h).enumerate() {
                let along = overlap(x as f64, x as f64 + 1.0, d.x0_px, d.x1_px);
                if along > 0.0 {
                    add_blurred_column(rows, bottom - d.thickness_px, bottom, self.psf_px, along);
                }
            }
        }
        let hot: Vec<f64> = (0..w)
            .map(|x| self.hazards.light_at(x as f64 + 0.5))
            .collect();
        let level = self.hazards.distractor.map_or(0.0, |d| d.level);
        let mut light = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let cover = cover[x * h + y];
                let mut v = bg.behind[y * w + x] * (1.0 - cover) + self.beam_level * hot[x] * cover;
                if let Some(&d) = distractor.get(x * h + y) {
                    v = v * (1.0 - d) + level * d;
                }
                let (share, occluder) = bg.front[y * w + x];
                v = (v * (1.0 - share) + occluder * share) * self.lighting(x as u32);
                light.push(self.brightness * v);
            }
        }
        light
    }

    /// The static background, from the cache when the scene has not changed.
    fn background(&self) -> std::sync::Arc<Background> {
        use std::hash::{Hash, Hasher};
        let mut hazards = std::collections::hash_map::DefaultHasher::new();
        serde_json::to_string(&self.hazards)
            .expect("serialisable")
            .hash(&mut hazards);
        let key = vec![
            hazards.finish(),
            self.width as u64,
            self.height as u64,
            self.seed,
            self.clutter as u64,
            self.clamp_x.to_bits(),
            self.center_y.to_bits(),
            self.thickness_px.to_bits(),
        ];
        let mut slot = self.cache.0.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((k, bg)) = slot.as_ref()
            && *k == key
        {
            return bg.clone();
        }
        let bg = std::sync::Arc::new(Background {
            behind: self.draw_background(),
            front: self.draw_occluders(),
        });
        *slot = Some((key, bg.clone()));
        bg
    }

    /// The static occluders in front of everything: per pixel (share covered, level), the
    /// bar's by its exact column overlap, the wires' by 4 × 4 supersampling.
    fn draw_occluders(&self) -> Vec<(f64, f64)> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut front = vec![(0.0, 0.0); w * h];
        if let Some(b) = self.hazards.bar {
            for (i, f) in front.iter_mut().enumerate() {
                let x = (i % w) as f64;
                let c = overlap(x, x + 1.0, b.x_px, b.x_px + b.width_px);
                if c > 0.0 {
                    *f = (c, b.level);
                }
            }
        }
        if let Some(wr) = &self.hazards.wires {
            const SS: usize = 4;
            let norm = (1.0 + wr.slant * wr.slant).sqrt();
            let top = self.center_y - self.thickness_px / 2.0;
            for &at in &wr.at_px {
                let x0 = at - wr.slant * top;
                for (i, f) in front.iter_mut().enumerate() {
                    let (px, py) = ((i % w) as f64, (i / w) as f64);
                    // Far from this wire: nothing to sample.
                    if ((px + 0.5 - x0 - wr.slant * (py + 0.5)) / norm).abs() > wr.width_px + 1.0 {
                        continue;
                    }
                    let mut hits = 0;
                    for sy in 0..SS {
                        for sx in 0..SS {
                            let x = px + (sx as f64 + 0.5) / SS as f64;
                            let y = py + (sy as f64 + 0.5) / SS as f64;
                            if ((x - x0 - wr.slant * y) / norm).abs() <= wr.width_px / 2.0 {
                                hits += 1;
                            }
                        }
                    }
                    let c = hits as f64 / (SS * SS) as f64;
                    if c > f.0 {
                        *f = (c, wr.level);
                    }
                }
            }
        }
        front
    }

    /// The static background (clutter and flat field), before lighting and noise.
    fn draw_background(&self) -> Vec<f64> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut bg = vec![0.0; w * h];
        let s = Stream::new(self.seed, 0xb6);
        for (i, v) in bg.iter_mut().enumerate() {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            *v = 70.0 + 12.0 * (x / 37.0).sin() * (y / 23.0).cos();
        }
        for c in 0..self.clutter as u64 {
            let cx = s.uniform(4 * c) * w as f64;
            let cy = s.uniform(4 * c + 1) * h as f64;
            let r = 6.0 + 20.0 * s.uniform(4 * c + 2);
            let level = 30.0 + 120.0 * s.uniform(4 * c + 3);
            let (x0, x1) = ((cx - r).max(0.0) as usize, ((cx + r) as usize).min(w - 1));
            let (y0, y1) = ((cy - r).max(0.0) as usize, ((cy + r) as usize).min(h - 1));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    if (x as f64 - cx).hypot(y as f64 - cy) <= r {
                        bg[y * w + x] = level;
                    }
                }
            }
        }
        // The clamp: a dark block holding the beam's left end.
        let half = self.thickness_px * 1.5;
        for y in 0..h {
            for x in 0..w {
                if (x as f64) < self.clamp_x && ((y as f64 + 0.5) - self.center_y).abs() < half {
                    bg[y * w + x] = 25.0;
                }
            }
        }
        bg
    }

    fn lighting(&self, x: u32) -> f64 {
        1.0 + self.lighting_gradient * (x as f64 / self.width as f64 - 0.5)
    }
}

impl Scene for Cantilever {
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
        let noise = Stream::new(self.seed, 0xca).child(index as u64);
        let pixels = self
            .light(index, 0.0)
            .iter()
            .enumerate()
            .map(|(n, v)| quantise(v + self.noise_sigma * noise.normal(n as u64)))
            .collect();
        GrayFrame {
            width: self.width,
            height: self.height,
            pixels,
        }
    }

    fn truth(&self) -> Truth {
        let n = self.rois.max(1);
        let (roi_w, roi_h) = (self.roi_width.max(1), self.roi_height.max(1));
        // Centres spread as for 48-px ROIs whatever their size, so that smaller ones
        // sit where the default ones do.
        let margin = roi_w.max(48) as f64;
        let usable = self.length_px - 2.0 * margin;
        let top = self.center_y - self.thickness_px / 2.0;
        let rois = (0..n)
            .map(|r| {
                let centre = self.clamp_x + margin + usable * (r as f64 + 0.5) / n as f64;
                let x = (centre - roi_w as f64 / 2.0).round() as u32;
                // The edge's true motion: the mean deflection over the ROI's columns.
                let centres: Vec<f64> = (0..roi_w).map(|c| x as f64 + c as f64 + 0.5).collect();
                let at = |i: usize| {
                    let t = i as f64 / self.fps;
                    centres
                        .iter()
                        .map(|&cx| self.deflection(cx, t))
                        .sum::<f64>()
                        / centres.len() as f64
                };
                let d0 = at(0);
                let dy: Vec<f64> = (0..self.frames).map(|i| at(i) - d0).collect();
                TruthRoi {
                    name: format!("top_{r:02}"),
                    x,
                    y: (top - roi_h as f64 / 2.0).round() as u32,
                    width: roi_w,
                    height: roi_h,
                    direction: "y".into(),
                    dx: vec![0.0; self.frames],
                    dy,
                }
            })
            .collect();
        Truth {
            kind: "cantilever".into(),
            width: self.width,
            height: self.height,
            fps: self.fps,
            frame_count: self.frames,
            noise_sigma: self.noise_sigma,
            seed: self.seed,
            parameters: serde_json::to_value(self).expect("serialisable"),
            rois,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_changed_beam_never_renders_a_stale_background() {
        let mut beam = Cantilever {
            frames: 2,
            seed: 1,
            ..Cantilever::default()
        };
        let first = beam.render(0);
        assert_eq!(
            beam.render(0),
            first,
            "the cached background gives the same frame"
        );
        beam.seed = 2;
        let fresh = Cantilever {
            frames: 2,
            seed: 2,
            ..Cantilever::default()
        };
        assert_eq!(beam.render(0), fresh.render(0));
        assert_ne!(beam.render(0), first);
    }

    #[test]
    fn the_beam_column_sums_follow_the_deflection() {
        let beam = Cantilever {
            noise_sigma: 0.0,
            clutter: 0,
            lighting_gradient: 0.0,
            frames: 40,
            ..Cantilever::default()
        };
        let truth = beam.truth();
        let bg = beam.background();
        // Coverage recovered from the pixel values; its centroid down a column is the
        // centreline plus the deflection there.
        let centroid = |f: &GrayFrame, x: usize| {
            let (mut sy, mut s) = (0.0, 0.0);
            for y in 80..112 {
                let b = bg.behind[y * 1024 + x];
                let cover = (f.pixels[y * 1024 + x] as f64 - b) / (beam.beam_level - b);
                sy += cover * (y as f64 + 0.5);
                s += cover;
            }
            sy / s
        };
        let roi = &truth.rois[15];
        let x = (roi.x + roi.width / 2) as usize;
        for i in [3, 5, 17] {
            let t = i as f64 / beam.fps;
            let expected = beam.center_y + beam.deflection(x as f64 + 0.5, t);
            let got = centroid(&beam.render(i), x);
            // u8 quantisation: ±0.5 gray level over a 145-level step, across ~26 rows.
            assert!(
                (got - expected).abs() < 0.01,
                "frame {i}: {got} vs {expected}"
            );
        }
    }
}
