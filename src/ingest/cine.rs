//! Vision Research Phantom `.cine` recordings, read from a file on disk one image at a
//! time (never the whole file in memory).
//!
//! The layout, in little-endian order:
//! - a 44-byte file header (`CI`, version, first image number, image count, and the
//!   offsets of the bitmap header, the setup block and the table of image offsets);
//! - a 40-byte bitmap header (width, signed height, bits per pixel, `biCompression`:
//!   0 raw, 256 packed 10-bit, 1024 packed 12-bit);
//! - the camera's setup block, whose layout grew between file versions: its `Length`
//!   field says how much of it this file has, and a field is read only when it lies
//!   inside (the double `dFrameRate` at byte 10 400 is missing from shorter setups, where
//!   those bytes belong to whatever follows);
//! - the table of image offsets (32-bit in version 0, 64-bit in version 1);
//! - per image, an annotation block (its size first, the image's byte count last) and the
//!   pixels.
//!
//! Pixels: 8-bit; 16-bit little-endian words (`RealBPP` significant bits); packed 10-bit
//! (four pixels in five bytes, high bits first) expanded to 12 bits through Vision
//! Research's table (`cine_lut`); packed 12-bit (two pixels in three bytes, high
//! bits first). Rows are kept in the order the file stores them, as pyidi's reader
//! returns them. Colour files are refused: their pixels are a Bayer mosaic or BGR, and
//! turning them into the gray frames a tracker wants is a choice the lab should make.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use serde::Serialize;

use super::Limits;
use super::cine_lut::LUT_10_TO_12;
use super::{FrameFiles, NewFrame};
use super::{IngestError, Label, decode, gray_frame};

const FILE_HEADER_BYTES: u64 = 44;
const BITMAP_HEADER_BYTES: u64 = 40;
/// An annotation block holds at least its own size and the image size.
const MIN_ANNOTATION_BYTES: u32 = 8;
/// Larger annotation blocks than this are taken for a corrupt size.
const MAX_ANNOTATION_BYTES: u32 = 1 << 20;

/// How one image's pixels are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Packing {
    /// One byte a pixel.
    Raw8,
    /// One little-endian word a pixel.
    Raw16,
    /// Four pixels in five bytes, expanded to 12 bits through the lookup table.
    Packed10,
    /// Two pixels in three bytes.
    Packed12,
}

impl Packing {
    /// The name the API reports (`raw8`, `raw16`, `packed10`, `packed12`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Raw8 => "raw8",
            Self::Raw16 => "raw16",
            Self::Packed10 => "packed10",
            Self::Packed12 => "packed12",
        }
    }

    /// Bytes of one image of `pixels` pixels (rows of raw images are not padded: a
    /// padded row layout is recognised from the image size, see [`CineHeader::row_bytes`]).
    fn image_bytes(self, pixels: u64) -> u64 {
        match self {
            Self::Raw8 => pixels,
            Self::Raw16 => pixels * 2,
            Self::Packed10 => pixels * 5 / 4,
            Self::Packed12 => pixels * 3 / 2,
        }
    }
}

/// What the headers say, checked against each other and the file's size.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CineHeader {
    /// 0: 32-bit image offsets; 1: 64-bit.
    pub version: u16,
    /// The camera's number of the first saved image (often negative: before the trigger).
    pub first_image_number: i32,
    pub image_count: u32,
    pub width: u32,
    pub height: u32,
    /// `biHeight` > 0: the bitmap convention calls the rows bottom-up. They are kept in
    /// file order either way (as pyidi and cine-handler do); the flag is reported.
    pub bottom_up: bool,
    pub packing: Packing,
    /// Significant bits of a stored sample: 8, 12 for both packed forms, `RealBPP` for
    /// 16-bit words.
    pub bit_depth: u8,
    /// Frames per second, from the setup block.
    pub fps: f64,
    /// Which setup field gave `fps`: `dFrameRate`, `FrameRate` or `FrameRate16`.
    pub fps_field: &'static str,
    #[serde(skip)]
    off_image_offsets: u64,
    #[serde(skip)]
    file_bytes: u64,
    #[serde(skip)]
    image_bytes: u64,
}

fn invalid(message: impl Into<String>) -> IngestError {
    IngestError::Cine(message.into())
}

fn unsupported(message: impl Into<String>) -> IngestError {
    IngestError::CineUnsupported(message.into())
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn i32_at(b: &[u8], at: usize) -> i32 {
    i32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

/// Setup fields this reader uses, by byte offset in the setup block.
mod setup {
    pub const FRAME_RATE_16: usize = 0;
    pub const LENGTH: usize = 142;
    pub const FRAME_RATE: usize = 768;
    pub const ENABLE_COLOR: usize = 788;
    pub const REAL_BPP: usize = 896;
    pub const D_FRAME_RATE: usize = 10_400;
}

impl CineHeader {
    /// Reads and checks every header of the file, before any image is read.
    pub fn read(file: &mut File, limits: &Limits) -> Result<Self, IngestError> {
        let file_bytes = file.metadata()?.len();
        let mut head = [0u8; FILE_HEADER_BYTES as usize];
        read_at(file, 0, &mut head).map_err(|_| {
            invalid(format!(
                "the file is {file_bytes} bytes, shorter than the 44-byte .cine header"
            ))
        })?;
        if &head[0..2] != b"CI" {
            return Err(invalid(format!(
                "not a .cine file: it starts with {:02x?}, not \"CI\"",
                &head[0..2]
            )));
        }
        let header_size = u16_at(&head, 2);
        if header_size as u64 != FILE_HEADER_BYTES {
            return Err(invalid(format!(
                "the file header gives its size as {header_size} bytes, not 44"
            )));
        }
        match u16_at(&head, 4) {
            0 => {}
            1 => {
                return Err(unsupported(
                    "the images are JPEG-compressed (Compression 1); only uncompressed gray .cine files are read",
                ));
            }
            2 => {
                return Err(unsupported(
                    "the images are raw colour-sensor data (Compression 2, a Bayer mosaic); export the recording as gray (monochrome) .cine or as image files",
                ));
            }
            other => {
                return Err(invalid(format!(
                    "unknown Compression {other} in the file header"
                )));
            }
        }
        let version = u16_at(&head, 6);
        if version > 1 {
            return Err(invalid(format!(
                "unknown file version {version} (0 and 1 are known)"
            )));
        }
        let first_image_number = i32_at(&head, 16);
        let image_count = u32_at(&head, 20);
        let off_image_header = u32_at(&head, 24) as u64;
        let off_setup = u32_at(&head, 28) as u64;
        let off_image_offsets = u32_at(&head, 32) as u64;
        if image_count == 0 {
            return Err(IngestError::NoFrames);
        }
        if image_count as u64 > limits.max_frames_per_recording {
            return Err(IngestError::TooManyFrames {
                limit: limits.max_frames_per_recording,
                count: image_count as u64,
            });
        }
        if off_image_header < FILE_HEADER_BYTES
            || off_setup < off_image_header + BITMAP_HEADER_BYTES
            || off_image_offsets <= off_setup
        {
            return Err(invalid(format!(
                "the header's offsets are out of order: bitmap header at {off_image_header}, setup at {off_setup}, image offsets at {off_image_offsets}"
            )));
        }
        let offset_bytes = if version == 0 { 4 } else { 8 };
        let table_end = off_image_offsets + image_count as u64 * offset_bytes;
        if table_end > file_bytes {
            return Err(invalid(format!(
                "the table of {image_count} image offsets ends at byte {table_end}, past the end of the {file_bytes}-byte file"
            )));
        }

        let mut bitmap = [0u8; BITMAP_HEADER_BYTES as usize];
        read_at(file, off_image_header, &mut bitmap)?;
        let width = i32_at(&bitmap, 4);
        let signed_height = i32_at(&bitmap, 8);
        let bit_count = u16_at(&bitmap, 14);
        let compression = u32_at(&bitmap, 16);
        let size_image = u32_at(&bitmap, 20) as u64;
        if width <= 0 || signed_height == 0 || signed_height == i32::MIN {
            return Err(invalid(format!(
                "the bitmap header gives an image of {width} × {signed_height} pixels"
            )));
        }
        let (width, height) = (width as u32, signed_height.unsigned_abs());
        let pixels = width as u64 * height as u64;
        if pixels > limits.max_frame_pixels {
            return Err(IngestError::FrameTooLarge {
                name: Label(Some("the .cine bitmap header".into())),
                width,
                height,
                pixels,
                limit: limits.max_frame_pixels,
            });
        }
        let packing = match (bit_count, compression) {
            (8, 0) => Packing::Raw8,
            (16, 0) => Packing::Raw16,
            (8 | 16, 256) => Packing::Packed10,
            (8 | 16, 1024) => Packing::Packed12,
            (24 | 48, _) => {
                return Err(unsupported(format!(
                    "the images are colour ({bit_count} bits per pixel); only gray (monochrome) .cine files are read"
                )));
            }
            _ => {
                return Err(unsupported(format!(
                    "{bit_count} bits per pixel with biCompression {compression} is not a known gray pixel layout (8 or 16 bits; 0 raw, 256 packed 10-bit, 1024 packed 12-bit)"
                )));
            }
        };
        let group = match packing {
            Packing::Packed10 => 4,
            Packing::Packed12 => 2,
            _ => 1,
        };
        if !pixels.is_multiple_of(group) {
            return Err(invalid(format!(
                "a packed image must hold a multiple of {group} pixels; {width} × {height} does not"
            )));
        }

        // The setup block: its Length says how much of it this file version has.
        let available = off_image_offsets - off_setup;
        let mut setup_bytes = vec![0u8; available.min(64 << 10) as usize];
        read_at(file, off_setup, &mut setup_bytes)?;
        let setup_len = if setup_bytes.len() >= setup::LENGTH + 2 {
            match u16_at(&setup_bytes, setup::LENGTH) as usize {
                0 => setup_bytes.len(),
                n => n.min(setup_bytes.len()),
            }
        } else {
            setup_bytes.len()
        };
        let setup_bytes = &setup_bytes[..setup_len];
        let has = |at: usize, n: usize| setup_len >= at + n;
        if has(setup::ENABLE_COLOR, 4) && u32_at(setup_bytes, setup::ENABLE_COLOR) != 0 {
            return Err(unsupported(
                "the camera recorded in colour (bEnableColor); only gray (monochrome) .cine files are read",
            ));
        }
        let real_bpp = has(setup::REAL_BPP, 4).then(|| u32_at(setup_bytes, setup::REAL_BPP));
        let bit_depth = match packing {
            Packing::Raw8 => 8,
            Packing::Packed10 | Packing::Packed12 => 12,
            Packing::Raw16 => match real_bpp {
                Some(b @ 9..=16) => b as u8,
                None | Some(0) => 16,
                Some(other) => {
                    return Err(invalid(format!(
                        "the setup gives RealBPP {other} for 16-bit pixels (9 to 16 expected)"
                    )));
                }
            },
        };
        let (fps, fps_field) = frame_rate(setup_bytes)?;

        // Raw rows may be padded to 4 bytes, as in any bitmap.
        let tight = packing.image_bytes(pixels);
        let image_bytes = if size_image == tight || size_image == 0 {
            tight
        } else if matches!(packing, Packing::Raw8 | Packing::Raw16)
            && size_image == padded_row_bytes(width, packing) * height as u64
        {
            size_image
        } else {
            return Err(invalid(format!(
                "the bitmap header gives {size_image} bytes an image, but {width} × {height} {} pixels take {tight}",
                packing_name(packing)
            )));
        };

        Ok(Self {
            version,
            first_image_number,
            image_count,
            width,
            height,
            bottom_up: signed_height > 0,
            packing,
            bit_depth,
            fps,
            fps_field,
            off_image_offsets,
            file_bytes,
            image_bytes,
        })
    }

    /// Bytes of one row as stored (raw rows may be padded to a multiple of 4).
    fn row_bytes(&self) -> u64 {
        let tight = self.packing.image_bytes(self.width as u64);
        if self.image_bytes
            == self
                .packing
                .image_bytes(self.width as u64 * self.height as u64)
        {
            tight
        } else {
            padded_row_bytes(self.width, self.packing)
        }
    }

    /// Where every image starts, checked to lie after the table and inside the file.
    pub fn image_offsets(&self, file: &mut File) -> Result<Vec<u64>, IngestError> {
        let wide = self.version == 1;
        let size = if wide { 8 } else { 4 };
        let mut reader = BufReader::new(&mut *file);
        reader.seek(SeekFrom::Start(self.off_image_offsets))?;
        let table_end = self.off_image_offsets + self.image_count as u64 * size;
        let mut offsets = Vec::with_capacity(self.image_count as usize);
        let mut buf = [0u8; 8];
        for i in 0..self.image_count {
            reader.read_exact(&mut buf[..size as usize])?;
            let offset = if wide {
                u64::from_le_bytes(buf)
            } else {
                u32::from_le_bytes(buf[..4].try_into().expect("4 bytes")) as u64
            };
            if offset < table_end
                || offset.saturating_add(MIN_ANNOTATION_BYTES as u64) > self.file_bytes
            {
                return Err(invalid(format!(
                    "image {i}'s offset {offset} is outside the image data (bytes {table_end} to {} of the file)",
                    self.file_bytes
                )));
            }
            offsets.push(offset);
        }
        Ok(offsets)
    }

    /// Reads image `index` at `offset`: its annotation block, then its pixels.
    pub fn read_image(
        &self,
        file: &mut File,
        index: u32,
        offset: u64,
        raw: &mut Vec<u8>,
    ) -> Result<decode::Pixels, IngestError> {
        let mut size = [0u8; 4];
        read_at(file, offset, &mut size)?;
        let annotation = u32::from_le_bytes(size);
        if !(MIN_ANNOTATION_BYTES..=MAX_ANNOTATION_BYTES).contains(&annotation) {
            return Err(invalid(format!(
                "image {index}'s annotation block gives its size as {annotation} bytes (8 to {MAX_ANNOTATION_BYTES} expected)"
            )));
        }
        if offset + annotation as u64 > self.file_bytes {
            return Err(invalid(format!(
                "image {index}'s annotation block runs past the end of the {}-byte file (truncated?)",
                self.file_bytes
            )));
        }
        read_at(file, offset + annotation as u64 - 4, &mut size)?;
        let stated = u32::from_le_bytes(size) as u64;
        if stated != self.image_bytes {
            return Err(invalid(format!(
                "image {index}'s annotation gives {stated} bytes of pixels, the bitmap header {}",
                self.image_bytes
            )));
        }
        let start = offset + annotation as u64;
        if start + self.image_bytes > self.file_bytes {
            return Err(invalid(format!(
                "image {index} ends at byte {}, past the end of the {}-byte file (truncated?)",
                start + self.image_bytes,
                self.file_bytes
            )));
        }
        raw.resize(self.image_bytes as usize, 0);
        read_at(file, start, raw)?;
        Ok(self.unpack(raw))
    }

    /// One image's bytes as samples, row by row.
    pub fn unpack(&self, raw: &[u8]) -> decode::Pixels {
        let row = self.row_bytes() as usize;
        let used = self.packing.image_bytes(self.width as u64) as usize;
        let rows = raw.chunks_exact(row).map(|r| &r[..used]);
        match self.packing {
            Packing::Raw8 => decode::Pixels::U8(rows.flatten().copied().collect()),
            Packing::Raw16 => decode::Pixels::U16(
                rows.flat_map(|r| r.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])))
                    .collect(),
            ),
            Packing::Packed10 => decode::Pixels::U16(unpack_10(raw)),
            Packing::Packed12 => decode::Pixels::U16(
                raw.chunks_exact(3)
                    .flat_map(|b| {
                        let (b0, b1, b2) = (b[0] as u16, b[1] as u16, b[2] as u16);
                        [(b0 << 4) | (b1 >> 4), ((b1 & 0x0f) << 8) | b2]
                    })
                    .collect(),
            ),
        }
    }
}

fn padded_row_bytes(width: u32, packing: Packing) -> u64 {
    packing.image_bytes(width as u64).div_ceil(4) * 4
}

fn packing_name(packing: Packing) -> &'static str {
    match packing {
        Packing::Raw8 => "8-bit",
        Packing::Raw16 => "16-bit",
        Packing::Packed10 => "packed 10-bit",
        Packing::Packed12 => "packed 12-bit",
    }
}

/// Four 10-bit codes in five bytes, high bits first, each through the 12-bit table.
fn unpack_10(raw: &[u8]) -> Vec<u16> {
    raw.chunks_exact(5)
        .flat_map(|b| {
            let bits = b.iter().fold(0u64, |acc, &x| (acc << 8) | x as u64);
            [30, 20, 10, 0].map(|shift| LUT_10_TO_12[((bits >> shift) & 0x3ff) as usize])
        })
        .collect()
}

/// The frame rate: `dFrameRate` where the setup is long enough to hold it and it is a
/// plausible rate, else the 32-bit `FrameRate`, else the 16-bit one of the oldest files.
fn frame_rate(setup_bytes: &[u8]) -> Result<(f64, &'static str), IngestError> {
    let len = setup_bytes.len();
    let plausible = |r: f64| r.is_finite() && r > 0.0 && r < 1e8;
    if len >= setup::D_FRAME_RATE + 8 {
        let rate = f64_at(setup_bytes, setup::D_FRAME_RATE);
        if plausible(rate) {
            return Ok((rate, "dFrameRate"));
        }
    }
    if len >= setup::FRAME_RATE + 4 {
        let rate = u32_at(setup_bytes, setup::FRAME_RATE);
        if rate > 0 && plausible(rate as f64) {
            return Ok((rate as f64, "FrameRate"));
        }
    }
    if len >= setup::FRAME_RATE_16 + 2 {
        let rate = u16_at(setup_bytes, setup::FRAME_RATE_16);
        if rate > 0 {
            return Ok((rate as f64, "FrameRate16"));
        }
    }
    Err(invalid("the setup block gives no frame rate"))
}

fn read_at(file: &mut File, offset: u64, buf: &mut [u8]) -> std::io::Result<()> {
    file.seek(SeekFrom::Start(offset))?;
    file.read_exact(buf)
}

/// Checks the headers against the file, the limits and the recording's fps (`None`: the
/// file's own rate is taken), then converts every image to a gray PNG, one at a time. Nothing is stored here: the frames
/// are temporary files until the store commits them all.
pub fn read_frames(
    path: &Path,
    recording_fps: Option<f64>,
    files: &FrameFiles,
    limits: &Limits,
) -> Result<(Vec<NewFrame>, CineHeader), IngestError> {
    let mut file = File::open(path)?;
    let header = CineHeader::read(&mut file, limits)?;
    if let Some(recording_fps) = recording_fps
        && ((header.fps - recording_fps) / recording_fps).abs() > 1e-6
    {
        return Err(IngestError::CineFpsMismatch {
            header_fps: header.fps,
            field: header.fps_field,
            recording_fps,
        });
    }
    let offsets = header.image_offsets(&mut file)?;
    let mut raw = Vec::new();
    let mut frames = Vec::with_capacity(offsets.len());
    for (i, &offset) in offsets.iter().enumerate() {
        let samples = header.read_image(&mut file, i as u32, offset, &mut raw)?;
        frames.push(gray_frame(
            files,
            header.width,
            header.height,
            &samples,
            store_depth(header.bit_depth),
        )?);
    }
    Ok((frames, header))
}

/// The depth the frame index records (it knows 8, 10, 12 and 16).
fn store_depth(bits: u8) -> u8 {
    match bits {
        8 | 10 | 12 | 16 => bits,
        b if b < 10 => 10,
        b if b < 12 => 12,
        _ => 16,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_ten_bit_reads_high_bits_first_through_the_table() {
        // Codes 1, 2, 1023 and 0, packed as 40 bits.
        let codes = [1u64, 2, 1023, 0];
        let bits = codes.iter().fold(0u64, |acc, &c| (acc << 10) | c);
        let raw: Vec<u8> = (0..5).rev().map(|i| (bits >> (8 * i)) as u8).collect();
        assert_eq!(
            unpack_10(&raw),
            vec![
                LUT_10_TO_12[1],
                LUT_10_TO_12[2],
                LUT_10_TO_12[1023],
                LUT_10_TO_12[0]
            ]
        );
        assert_eq!((LUT_10_TO_12[0], LUT_10_TO_12[1023]), (2, 4095));
    }

    #[test]
    fn the_table_rises_from_2_to_4095() {
        assert!(LUT_10_TO_12.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn store_depths_round_up_to_a_known_one() {
        assert_eq!([8, 10, 12, 14, 16].map(store_depth), [8, 10, 12, 16, 16]);
    }
}
