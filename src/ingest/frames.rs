//! The frames a job reads, as gray images: from a folder of image files (a stored
//! recording's, or any), decoded one at a time under the limits; and what a job spec is
//! checked against about its recording.

use std::path::{Path, PathBuf};

use super::decode::{self, Pixels};
use super::{Label, Limits, natural_order};

/// What a job spec is checked against: the recording's frame size, rate and length.
#[derive(Debug, Clone, Copy)]
pub struct RecordingInfo {
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub frame_count: usize,
}

/// Why a frame could not be had.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// A frame that cannot be decoded: the input is bad, retrying will not help.
    #[error("frame {index}: {reason}")]
    Undecodable { index: usize, reason: String },
    /// A frame file that could not be read (I/O): may pass on a retry.
    #[error("frame {index}: {reason}")]
    Unreadable { index: usize, reason: String },
}

/// A frame in gray levels 0..255 (16-bit frames scaled by their bit depth).
#[derive(Debug, Clone)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<f32>,
}

impl GrayImage {
    /// From decoded samples: RGB becomes luma (Rec. 601), 16-bit is scaled to 0..255.
    pub fn from_pixels(
        width: usize,
        height: usize,
        channels: usize,
        bit_depth: u8,
        pixels: &Pixels,
    ) -> Self {
        let full = ((1u32 << bit_depth.min(16)) - 1) as f32;
        let to_gray = |s: &dyn Fn(usize) -> f32| -> Vec<f32> {
            (0..width * height)
                .map(|i| {
                    if channels == 3 {
                        0.299 * s(3 * i) + 0.587 * s(3 * i + 1) + 0.114 * s(3 * i + 2)
                    } else {
                        s(i)
                    }
                })
                .collect()
        };
        let pixels = match pixels {
            Pixels::U8(p) => to_gray(&|i| p[i] as f32),
            Pixels::U16(p) => to_gray(&|i| p[i] as f32 * (255.0 / full)),
        };
        Self {
            width,
            height,
            pixels,
        }
    }
}

/// Where frames come from.
pub trait FrameSource: Sync {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn frame(&self, index: usize) -> Result<GrayImage, FrameError>;
}

/// The image files (PNG, TIFF, BMP, JPEG) in `dir`, in natural file-name order: a folder's
/// frames, as a run reads them and `hedpf submit` uploads them.
pub fn frame_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                ["png", "tif", "tiff", "bmp", "jpg", "jpeg"]
                    .contains(&e.to_ascii_lowercase().as_str())
            })
        })
        .collect();
    files.sort_by(|a, b| natural_order::compare(&a.to_string_lossy(), &b.to_string_lossy()));
    Ok(files)
}

/// Frames in a folder (PNG, TIFF, BMP, JPEG), in natural file-name order.
pub struct FolderSource {
    files: Vec<PathBuf>,
    limits: Limits,
    /// Significant bits of 16-bit frames (e.g. 12 for a 12-bit camera); default 16.
    pub bit_depth16: u8,
}

impl FolderSource {
    pub fn open(dir: &Path, limits: Limits) -> std::io::Result<Self> {
        Ok(Self::from_files(frame_files(dir)?, limits))
    }

    /// These files, in this order.
    pub fn from_files(files: Vec<PathBuf>, limits: Limits) -> Self {
        Self {
            files,
            limits,
            bit_depth16: 16,
        }
    }

    /// Width and height of the first frame, from its header.
    pub fn dimensions(&self) -> Result<(u32, u32), FrameError> {
        let err = |reason: String| FrameError::Undecodable { index: 0, reason };
        let path = self.files.first().ok_or_else(|| err("no frames".into()))?;
        let bytes = std::fs::read(path).map_err(|e| err(format!("{}: {e}", path.display())))?;
        decode::dimensions(&bytes, Label(Some(path.display().to_string())))
            .map_err(|e| err(e.to_string()))
    }
}

impl FrameSource for FolderSource {
    fn len(&self) -> usize {
        self.files.len()
    }

    fn frame(&self, index: usize) -> Result<GrayImage, FrameError> {
        let path = self
            .files
            .get(index)
            .ok_or_else(|| FrameError::Undecodable {
                index,
                reason: "no such frame".into(),
            })?;
        let err = |reason: String| FrameError::Undecodable { index, reason };
        let bytes = std::fs::read(path).map_err(|e| FrameError::Unreadable {
            index,
            reason: format!("{}: {e}", path.display()),
        })?;
        let (info, pixels) = decode::decode(
            &bytes,
            Label(Some(path.display().to_string())),
            &self.limits,
        )
        .map_err(|e| err(e.to_string()))?;
        let depth = if info.bit_depth == 16 {
            self.bit_depth16
        } else {
            info.bit_depth
        };
        Ok(GrayImage::from_pixels(
            info.width as usize,
            info.height as usize,
            info.channels as usize,
            depth,
            &pixels,
        ))
    }
}
