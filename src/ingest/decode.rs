//! Format sniffing (from the bytes, never the name) and decoding under pixel limits.
//! The header is read first; a frame over the pixel limit is rejected before any pixel
//! buffer is allocated.

use std::io::{BufRead, BufReader, Cursor, Seek};
use std::path::Path;

use image::{ColorType, ImageDecoder, ImageFormat, ImageReader};

use super::Limits;
use super::{IngestError, Label};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameFormat {
    Png,
    Tiff,
    Bmp,
    Jpeg,
}

impl FrameFormat {
    pub fn extension(self) -> &'static str {
        match self {
            Self::Png => "png",
            Self::Tiff => "tiff",
            Self::Bmp => "bmp",
            Self::Jpeg => "jpeg",
        }
    }

    fn image_format(self) -> ImageFormat {
        match self {
            Self::Png => ImageFormat::Png,
            Self::Tiff => ImageFormat::Tiff,
            Self::Bmp => ImageFormat::Bmp,
            Self::Jpeg => ImageFormat::Jpeg,
        }
    }
}

/// What the store records about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameInfo {
    pub width: u32,
    pub height: u32,
    pub channels: u8,
    pub bit_depth: u8,
    pub format: FrameFormat,
}

/// The accepted formats, recognised by their magic bytes.
pub fn sniff(bytes: &[u8]) -> Option<FrameFormat> {
    match image::guess_format(bytes).ok()? {
        ImageFormat::Png => Some(FrameFormat::Png),
        ImageFormat::Tiff => Some(FrameFormat::Tiff),
        ImageFormat::Bmp => Some(FrameFormat::Bmp),
        ImageFormat::Jpeg => Some(FrameFormat::Jpeg),
        _ => None,
    }
}

/// Decoded samples of one frame, row-major, channels interleaved.
pub enum Pixels {
    U8(Vec<u8>),
    U16(Vec<u16>),
}

/// Width and height from the header alone, without decoding any pixels.
pub fn dimensions(bytes: &[u8], name: Label) -> Result<(u32, u32), IngestError> {
    let format = sniff(bytes).ok_or_else(|| IngestError::Undecodable {
        name: name.clone(),
        reason: "not a PNG, TIFF, BMP or JPEG image".into(),
    })?;
    ImageReader::with_format(Cursor::new(bytes), format.image_format())
        .into_dimensions()
        .map_err(|e| IngestError::Undecodable {
            name,
            reason: e.to_string(),
        })
}

/// Checks and fully decodes a frame (a truncated or corrupt file fails here).
pub fn inspect(bytes: &[u8], name: Label, limits: &Limits) -> Result<FrameInfo, IngestError> {
    decode(bytes, name, limits).map(|(info, _)| info)
}

/// Checks and fully decodes the frame in the file at `path`, read as it is decoded (the
/// file is never in memory whole; only the decoded samples are, under the budget).
pub fn inspect_file(path: &Path, name: Label, limits: &Limits) -> Result<FrameInfo, IngestError> {
    decode_file(path, name, limits).map(|(info, _)| info)
}

/// Decodes a frame under `limits`, returning its description and samples.
pub fn decode(
    bytes: &[u8],
    name: Label,
    limits: &Limits,
) -> Result<(FrameInfo, Pixels), IngestError> {
    decode_from(Cursor::new(bytes), sniff(bytes), name, limits)
}

/// [`decode`] of the frame in the file at `path`, read through a buffer (the format
/// from the buffer's first fill).
pub fn decode_file(
    path: &Path,
    name: Label,
    limits: &Limits,
) -> Result<(FrameInfo, Pixels), IngestError> {
    let mut reader = BufReader::with_capacity(64 << 10, std::fs::File::open(path)?);
    let format = sniff(reader.fill_buf()?);
    decode_from(reader, format, name, limits)
}

/// Decodes the image `source` holds, of the `format` its first bytes were sniffed as.
fn decode_from<R: BufRead + Seek>(
    source: R,
    format: Option<FrameFormat>,
    name: Label,
    limits: &Limits,
) -> Result<(FrameInfo, Pixels), IngestError> {
    let format = format.ok_or_else(|| IngestError::Undecodable {
        name: name.clone(),
        reason: "not a PNG, TIFF, BMP or JPEG image".into(),
    })?;
    let undecodable = |e: image::ImageError| IngestError::Undecodable {
        name: name.clone(),
        reason: e.to_string(),
    };
    let mut reader = ImageReader::with_format(source, format.image_format());
    let mut image_limits = image::Limits::default();
    // Bounds the decoder's own allocations as well; the pixel check below gives the
    // clear error, this keeps a lying header from allocating before we see it.
    image_limits.max_alloc = Some(limits.max_frame_pixels.saturating_mul(8).max(1 << 20));
    reader.limits(image_limits);
    let mut decoder = reader.into_decoder().map_err(|e| match e {
        image::ImageError::Limits(e) => IngestError::DecoderLimit {
            name: name.clone(),
            limit: limits.max_frame_pixels,
            reason: e.to_string(),
        },
        e => undecodable(e),
    })?;
    let (width, height) = decoder.dimensions();
    let pixels = width as u64 * height as u64;
    if pixels > limits.max_frame_pixels {
        return Err(IngestError::FrameTooLarge {
            name,
            width,
            height,
            pixels,
            limit: limits.max_frame_pixels,
        });
    }
    if pixels == 0 {
        return Err(IngestError::Undecodable {
            name,
            reason: "the image has no pixels".into(),
        });
    }
    let color = decoder.color_type();
    let (channels, bit_depth) = match color {
        ColorType::L8 => (1, 8),
        ColorType::L16 => (1, 16),
        ColorType::Rgb8 => (3, 8),
        ColorType::Rgb16 => (3, 16),
        other => {
            return Err(IngestError::UnsupportedPixels {
                name,
                color: format!("{other:?}"),
            });
        }
    };
    // The decoded samples and the decoder's own buffers come out of the process's
    // decode budget: a decode waits while others hold it, and one that could never fit
    // is refused.
    let need = decoder.total_bytes().saturating_add(DECODER_SLACK);
    let _reserved = budget::reserve(need).map_err(|capacity| IngestError::DecodeBudget {
        name: name.clone(),
        need,
        capacity,
    })?;
    let mut image_limits = image::Limits::default();
    image_limits.max_alloc = Some(need);
    decoder.set_limits(image_limits).map_err(undecodable)?;
    let samples = width as usize * height as usize * channels as usize;
    let samples = if bit_depth == 8 {
        let mut buf = vec![0u8; samples];
        decoder.read_image(&mut buf).map_err(undecodable)?;
        Pixels::U8(buf)
    } else {
        let mut buf = vec![0u16; samples];
        decoder
            .read_image(bytemuck_u16(&mut buf))
            .map_err(undecodable)?;
        Pixels::U16(buf)
    };
    Ok((
        FrameInfo {
            width,
            height,
            channels,
            bit_depth,
            format,
        },
        samples,
    ))
}

/// What a decoder may allocate beside the samples it returns (row and inflate buffers).
const DECODER_SLACK: u64 = 1 << 20;

/// The process's memory for decoded samples: what every frame decode holds while it runs.
/// Memory is the process's, so the budget is too; [`budget::set_capacity`] sizes it from
/// `limits.max_decode_bytes` when the service starts.
pub mod budget {
    use std::sync::{Condvar, Mutex};

    struct State {
        capacity: u64,
        used: u64,
    }

    static STATE: Mutex<State> = Mutex::new(State {
        capacity: crate::ingest::DEFAULT_MAX_DECODE_BYTES,
        used: 0,
    });
    static FREED: Condvar = Condvar::new();

    /// Sets the budget (bytes). Reservations already held keep theirs.
    pub fn set_capacity(bytes: u64) {
        lock().capacity = bytes;
        FREED.notify_all();
    }

    fn lock() -> std::sync::MutexGuard<'static, State> {
        STATE.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Bytes of the budget held until it is dropped.
    #[derive(Debug)]
    pub struct Reservation(u64);

    impl Drop for Reservation {
        fn drop(&mut self) {
            lock().used -= self.0;
            FREED.notify_all();
        }
    }

    /// Waits until `bytes` are free and holds them; `Err(capacity)` at once when `bytes`
    /// exceed the whole budget.
    pub fn reserve(bytes: u64) -> Result<Reservation, u64> {
        let mut state = lock();
        loop {
            if bytes > state.capacity {
                return Err(state.capacity);
            }
            if state.used + bytes <= state.capacity {
                state.used += bytes;
                return Ok(Reservation(bytes));
            }
            state = FREED.wait(state).unwrap_or_else(|e| e.into_inner());
        }
    }
}

/// `image` writes 16-bit samples in native byte order into a byte buffer.
fn bytemuck_u16(buf: &mut [u16]) -> &mut [u8] {
    // SAFETY: u16 has no invalid bit patterns and u8 has alignment 1; the length covers
    // exactly the same bytes.
    unsafe { std::slice::from_raw_parts_mut(buf.as_mut_ptr().cast::<u8>(), buf.len() * 2) }
}

/// Encodes samples as PNG (8- or 16-bit, gray or RGB), quickly rather than small.
pub fn encode_png(width: u32, height: u32, channels: u8, pixels: &Pixels) -> Vec<u8> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let mut out = Vec::new();
    let encoder = PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub);
    let result = match (pixels, channels) {
        (Pixels::U8(p), 1) => encoder.write_image(p, width, height, image::ExtendedColorType::L8),
        (Pixels::U8(p), _) => encoder.write_image(p, width, height, image::ExtendedColorType::Rgb8),
        (Pixels::U16(p), c) => {
            let native: Vec<u8> = p.iter().flat_map(|v| v.to_ne_bytes()).collect();
            let color = if c == 1 {
                image::ExtendedColorType::L16
            } else {
                image::ExtendedColorType::Rgb16
            };
            encoder.write_image(&native, width, height, color)
        }
    };
    // Encoding in-memory samples whose size matches their dimensions cannot fail.
    result.expect("PNG encoding of a well-formed buffer");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits::default()
    }

    #[test]
    fn a_decode_larger_than_the_whole_budget_is_refused_not_waited_for() {
        let capacity = budget::reserve(u64::MAX).unwrap_err();
        assert!(capacity >= 1 << 20, "{capacity}");
        // One that fits is granted and handed back on drop.
        drop(budget::reserve(1024).unwrap());
    }

    #[test]
    fn sixteen_bit_gray_png_round_trips() {
        let pixels: Vec<u16> = (0..12 * 5).map(|i| (i * 1000) as u16).collect();
        let png = encode_png(12, 5, 1, &Pixels::U16(pixels.clone()));
        let (info, back) = decode(&png, Label::default(), &limits()).unwrap();
        assert_eq!(
            (info.width, info.height, info.channels, info.bit_depth),
            (12, 5, 1, 16)
        );
        match back {
            Pixels::U16(p) => assert_eq!(p, pixels),
            Pixels::U8(_) => panic!("expected 16-bit samples"),
        }
    }

    #[test]
    fn dimensions_come_from_the_header() {
        let png = encode_png(7, 3, 1, &Pixels::U8(vec![0; 21]));
        assert_eq!(dimensions(&png, Label::default()).unwrap(), (7, 3));
        // No pixel is decoded: corrupt compressed pixels do not matter here (they do to
        // a full decode).
        let mut broken = png.clone();
        let n = broken.len();
        broken[n - 16] ^= 0xff;
        assert_eq!(dimensions(&broken, Label::default()).unwrap(), (7, 3));
        assert!(inspect(&broken, Label::default(), &limits()).is_err());
    }

    #[test]
    fn the_format_comes_from_the_bytes_not_the_name() {
        let png = encode_png(2, 2, 1, &Pixels::U8(vec![0, 1, 2, 3]));
        assert_eq!(sniff(&png), Some(FrameFormat::Png));
        assert_eq!(sniff(b"GIF89a......"), None);
    }

    #[test]
    fn a_truncated_frame_is_undecodable() {
        let pixels: Vec<u8> = (0..64 * 64).map(|i| (i * 7 % 251) as u8).collect();
        let png = encode_png(64, 64, 1, &Pixels::U8(pixels));
        let err = inspect(&png[..png.len() / 2], Label::default(), &limits()).unwrap_err();
        assert!(matches!(err, IngestError::Undecodable { .. }), "{err}");
    }
}
