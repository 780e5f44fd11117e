//! Photron FASTCAM recordings: a `.cih` (text) or `.cihx` (XML) header plus the raw
//! `.mraw` frames, 8-bit, 16-bit (little-endian words, as pyMRAW reads them) or packed
//! 12-bit (two pixels in three bytes, high bits first) mono. Frames are stored as gray
//! PNG (8- or 16-bit samples).

use std::io::{BufReader, Read};
use std::path::Path;

use super::Limits;
use super::{FrameFiles, NewFrame};
use super::{IngestError, decode, gray_frame};

/// What the header says about the frames in the `.mraw`.
#[derive(Debug, Clone, PartialEq)]
pub struct PhotronHeader {
    pub width: u32,
    pub height: u32,
    pub frame_count: u64,
    pub bit_depth: u8,
    pub record_rate: f64,
    /// Every `save_step`-th recorded frame was saved.
    pub save_step: u64,
}

impl PhotronHeader {
    /// The frame rate of the saved frames.
    pub fn fps(&self) -> f64 {
        self.record_rate / self.save_step as f64
    }

    fn frame_bytes(&self) -> u64 {
        let pixels = self.width as u64 * self.height as u64;
        match self.bit_depth {
            8 => pixels,
            12 => pixels * 3 / 2,
            _ => pixels * 2,
        }
    }

    /// Parses a `.cih` (`Key : Value` lines) or `.cihx` (XML inside) header.
    pub fn parse(bytes: &[u8]) -> Result<Self, IngestError> {
        let text = String::from_utf8_lossy(bytes);
        if text.contains("<cih>") {
            Self::parse_cihx(&text)
        } else {
            Self::parse_cih(&text)
        }
    }

    fn parse_cih(text: &str) -> Result<Self, IngestError> {
        let field = |key: &str| {
            text.lines().find_map(|line| {
                let (k, v) = line.split_once(':')?;
                (k.trim() == key).then(|| v.trim().to_owned())
            })
        };
        if let Some(color) = field("Color Type")
            && !color.eq_ignore_ascii_case("mono")
        {
            return Err(IngestError::Photron(format!(
                "Color Type is {color:?}; only mono recordings are supported"
            )));
        }
        if let Some(format) = field("File Format")
            && !format.eq_ignore_ascii_case("mraw")
        {
            return Err(IngestError::Photron(format!(
                "File Format is {format:?}; only MRaw is supported"
            )));
        }
        Self::from_fields(
            field("Image Width"),
            field("Image Height"),
            field("Total Frame"),
            field("Color Bit"),
            field("Record Rate(fps)"),
            field("Save Step"),
        )
    }

    fn parse_cihx(text: &str) -> Result<Self, IngestError> {
        let tag = |name: &str| {
            let open = format!("<{name}>");
            let start = text.find(&open)? + open.len();
            let end = text[start..].find(&format!("</{name}>"))? + start;
            Some(text[start..end].trim().to_owned())
        };
        Self::from_fields(
            tag("width"),
            tag("height"),
            tag("totalFrame"),
            tag("bit"),
            tag("recordRate"),
            tag("saveStep"),
        )
    }

    fn from_fields(
        width: Option<String>,
        height: Option<String>,
        frames: Option<String>,
        bits: Option<String>,
        rate: Option<String>,
        step: Option<String>,
    ) -> Result<Self, IngestError> {
        fn required<T: std::str::FromStr>(v: Option<String>, what: &str) -> Result<T, IngestError> {
            let v = v.ok_or_else(|| IngestError::Photron(format!("the header has no {what}")))?;
            v.parse().map_err(|_| {
                IngestError::Photron(format!("the header's {what} {v:?} is not a number"))
            })
        }
        let header = Self {
            width: required(width, "image width")?,
            height: required(height, "image height")?,
            frame_count: required(frames, "total frame count")?,
            bit_depth: required(bits, "color bit depth")?,
            record_rate: required(rate, "record rate")?,
            save_step: match step {
                Some(s) => required(Some(s), "save step")?,
                None => 1,
            },
        };
        if header.width == 0 || header.height == 0 || header.frame_count == 0 {
            return Err(IngestError::Photron(
                "the header gives an empty image or no frames".into(),
            ));
        }
        if !matches!(header.bit_depth, 8 | 12 | 16) {
            return Err(IngestError::Photron(format!(
                "Color Bit {} is not supported (8, 12 or 16)",
                header.bit_depth
            )));
        }
        if header.bit_depth == 12 && (header.width as u64 * header.height as u64) % 2 == 1 {
            return Err(IngestError::Photron(
                "a packed 12-bit frame needs an even pixel count".into(),
            ));
        }
        if !(header.record_rate.is_finite() && header.record_rate > 0.0) || header.save_step == 0 {
            return Err(IngestError::Photron(
                "the header's record rate and save step must be positive".into(),
            ));
        }
        Ok(header)
    }
}

/// Checks the header against the `.mraw`'s size, the limits and the recording's fps,
/// then converts every frame.
pub fn read_frames(
    header_path: &Path,
    mraw_path: &Path,
    recording_fps: f64,
    files: &FrameFiles,
    limits: &Limits,
) -> Result<Vec<NewFrame>, IngestError> {
    let header = PhotronHeader::parse(&std::fs::read(header_path)?)?;
    let pixels = header.width as u64 * header.height as u64;
    if pixels > limits.max_frame_pixels {
        return Err(IngestError::FrameTooLarge {
            name: super::Label(Some("the Photron header".into())),
            width: header.width,
            height: header.height,
            pixels,
            limit: limits.max_frame_pixels,
        });
    }
    if header.frame_count > limits.max_frames_per_recording {
        return Err(IngestError::TooManyFrames {
            limit: limits.max_frames_per_recording,
            count: header.frame_count,
        });
    }
    let fps = header.fps();
    if ((fps - recording_fps) / recording_fps).abs() > 1e-6 {
        return Err(IngestError::PhotronFpsMismatch {
            header_fps: fps,
            record_rate: header.record_rate,
            save_step: header.save_step,
            recording_fps,
        });
    }
    let mraw = std::fs::File::open(mraw_path)?;
    let expected = header.frame_bytes() * header.frame_count;
    let actual = mraw.metadata()?.len();
    if actual != expected {
        return Err(IngestError::Photron(format!(
            "the .mraw holds {actual} bytes, but {} frames of {}×{} at {} bit need {expected}",
            header.frame_count, header.width, header.height, header.bit_depth
        )));
    }

    let mut reader = BufReader::with_capacity(1 << 20, mraw);
    let mut raw = vec![0u8; header.frame_bytes() as usize];
    let mut frames = Vec::with_capacity(header.frame_count as usize);
    for _ in 0..header.frame_count {
        reader.read_exact(&mut raw)?;
        let samples = unpack(&raw, header.bit_depth);
        frames.push(gray_frame(
            files,
            header.width,
            header.height,
            &samples,
            header.bit_depth,
        )?);
    }
    Ok(frames)
}

/// One frame's raw bytes as samples.
pub fn unpack(raw: &[u8], bit_depth: u8) -> decode::Pixels {
    match bit_depth {
        8 => decode::Pixels::U8(raw.to_vec()),
        12 => decode::Pixels::U16(
            raw.chunks_exact(3)
                .flat_map(|b| {
                    let (b0, b1, b2) = (b[0] as u16, b[1] as u16, b[2] as u16);
                    [(b0 << 4) | (b1 >> 4), ((b1 & 0x0f) << 8) | b2]
                })
                .collect(),
        ),
        _ => decode::Pixels::U16(
            raw.chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect(),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_twelve_bit_unpacks_big_endian() {
        // 0xABC and 0x123 packed as AB C1 23.
        match unpack(&[0xAB, 0xC1, 0x23], 12) {
            decode::Pixels::U16(p) => assert_eq!(p, vec![0xABC, 0x123]),
            decode::Pixels::U8(_) => panic!("expected 16-bit samples"),
        }
    }

    #[test]
    fn sixteen_bit_mraw_is_little_endian() {
        match unpack(&[0x34, 0x12, 0x00, 0xff], 16) {
            decode::Pixels::U16(p) => assert_eq!(p, vec![0x1234, 0xff00]),
            decode::Pixels::U8(_) => panic!("expected 16-bit samples"),
        }
    }

    #[test]
    fn cihx_headers_are_read_from_their_xml() {
        let xml = b"\x00\x01binary preamble<cih><frameInfo><totalFrame>10</totalFrame><recordRate>2000</recordRate></frameInfo>\
            <imageDataInfo><resolution><width>64</width><height>8</height></resolution>\
            <colorInfo><bit>12</bit></colorInfo></imageDataInfo></cih>";
        let h = PhotronHeader::parse(xml).unwrap();
        assert_eq!(
            (h.width, h.height, h.frame_count, h.bit_depth),
            (64, 8, 10, 12)
        );
        assert_eq!(h.fps(), 2000.0);
    }

    #[test]
    fn the_fixture_header_gives_150_fps() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/photron/data_showcase.cih");
        let Ok(bytes) = std::fs::read(&path) else {
            panic!("fixture missing at {}", path.display());
        };
        let h = PhotronHeader::parse(&bytes).unwrap();
        assert_eq!(
            (h.width, h.height, h.frame_count, h.bit_depth),
            (640, 40, 75, 8)
        );
        assert_eq!(h.fps(), 150.0);
    }
}
