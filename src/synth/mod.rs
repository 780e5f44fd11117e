//! Synthetic videos with known motion, for tests, benchmarks and demos: the paper's
//! square (§3.3, Fig. 5) and a cantilever beam vibrating in Euler–Bernoulli modes in
//! front of a cluttered, unevenly lit background.
//!
//! Sub-pixel motion is rendered exactly: a pixel's value is the area of it that the
//! moving object covers (the object's edges are straight lines), never an integer shift
//! or a resampled image. Noise is Gaussian, drawn from the video's seed per frame.
//!
//! A lens can blur the moving object before the pixels integrate it (`psf_px`, the σ of a
//! Gaussian point-spread function): the pixel's value is then the exact integral of the
//! blurred object over the pixel, in closed form (see [`crate::raster::blurred_overlap`]). Every real
//! camera has such a blur; without one an edge is a perfect step, which no lens makes.
//!
//! Scenes render in memory; `files` writes what they render as a recording folder or a
//! video file.

mod cantilever;
mod files;
mod square;

use serde::{Deserialize, Serialize};

use crate::ingest::{FrameError, FrameSource, GrayImage, RecordingInfo};

pub use cantilever::*;
pub use files::{encode_video, write_video};
pub use square::*;

/// One 8-bit gray frame, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayFrame {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

/// Something that renders frame `i` of a video whose motion it knows.
pub trait Scene: Send + Sync {
    fn width(&self) -> u32;
    fn height(&self) -> u32;
    fn fps(&self) -> f64;
    fn frame_count(&self) -> usize;
    fn render(&self, index: usize) -> GrayFrame;
    /// The truth document written beside the frames.
    fn truth(&self) -> Truth;
}

/// What `truth.json` holds: the scene's parameters and the true displacement of each
/// suggested ROI, per frame, relative to frame 0 (the same convention as the results).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Truth {
    pub kind: String,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub frame_count: usize,
    pub noise_sigma: f64,
    pub seed: u64,
    pub parameters: serde_json::Value,
    pub rois: Vec<TruthRoi>,
}

impl Truth {
    /// The recording a job on this video runs against.
    pub fn recording(&self) -> RecordingInfo {
        RecordingInfo {
            width: self.width,
            height: self.height,
            fps: self.fps,
            frame_count: self.frame_count,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TruthRoi {
    pub name: String,
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    /// The direction in which this ROI's edge measures motion ("x" or "y").
    pub direction: String,
    pub dx: Vec<f64>,
    pub dy: Vec<f64>,
}

/// Frames rendered straight from a synthetic scene (tests and benchmarks).
pub struct SceneSource<'a>(pub &'a dyn Scene);

impl FrameSource for SceneSource<'_> {
    fn len(&self) -> usize {
        self.0.frame_count()
    }

    fn frame(&self, index: usize) -> Result<GrayImage, FrameError> {
        let f = self.0.render(index);
        Ok(GrayImage {
            width: f.width as usize,
            height: f.height as usize,
            pixels: f.pixels.iter().map(|&p| p as f32).collect(),
        })
    }
}

/// A rendered value as an 8-bit gray level.
fn quantise(value: f64) -> u8 {
    value.round().clamp(0.0, 255.0) as u8
}

/// The file name of frame `index` in a written video.
pub fn frame_name(index: usize) -> String {
    format!("frame_{index:06}.png")
}

/// Frame `index` of `scene`, as an 8-bit gray PNG.
pub fn frame_png(scene: &dyn Scene, index: usize) -> Vec<u8> {
    let f = scene.render(index);
    crate::ingest::decode::encode_png(
        f.width,
        f.height,
        1,
        &crate::ingest::decode::Pixels::U8(f.pixels),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_pixels_are_its_covered_area() {
        let sq = Square {
            width: 20,
            height: 20,
            side: 10.0,
            amplitude_px: 0.25,
            fps: 4.0,
            frequency_hz: 1.0,
            noise_sigma: 0.0,
            background: 0.0,
            foreground: 200.0,
            frames: 2,
            ..Square::default()
        };
        // Frame 1 is a quarter period in: offset 0.25 px, so the square spans [5.25, 15.25).
        let f = sq.render(1);
        let at = |x: usize, y: usize| f.pixels[y * 20 + x];
        assert_eq!(at(5, 10), 150); // 0.75 of the column covered
        assert_eq!(at(15, 10), 50); // 0.25
        assert_eq!(at(5, 5), quantise(200.0 * 0.75 * 0.75));
        assert_eq!(at(10, 10), 200);
        assert_eq!(at(4, 10), 0);
    }

    /// The intensity-weighted centroid shift of noise-free frames equals the true offset.
    fn assert_moves_by_its_truth(sq: &Square) {
        let truth = sq.truth();
        let centroid = |f: &GrayFrame| {
            let (mut sx, mut s) = (0.0, 0.0);
            for (i, &p) in f.pixels.iter().enumerate() {
                let v = p as f64 - 40.0;
                sx += v * ((i % 400) as f64 + 0.5);
                s += v;
            }
            sx / s
        };
        let c0 = centroid(&sq.render(0));
        for i in [3, 12, 37] {
            let shift = centroid(&sq.render(i)) - c0;
            assert!(
                (shift - truth.rois[0].dx[i]).abs() < 0.01,
                "frame {i}: {shift} vs {}",
                truth.rois[0].dx[i]
            );
        }
    }

    #[test]
    fn the_square_moves_by_its_truth() {
        assert_moves_by_its_truth(&Square {
            noise_sigma: 0.0,
            ..Square::default()
        });
    }

    #[test]
    fn a_blurred_square_still_moves_by_its_truth() {
        let sq = Square {
            noise_sigma: 0.0,
            psf_px: 0.7,
            ..Square::default()
        };
        assert_moves_by_its_truth(&sq);
        // And the edge is spread: the row through the square's middle climbs over ~3 px.
        let f = sq.render(0);
        let row: Vec<u8> = f.pixels[200 * 400 + 86..200 * 400 + 95].to_vec();
        let between = row.iter().filter(|&&v| v > 42 && v < 198).count();
        assert!((3..=5).contains(&between), "{row:?}");
    }
}
