//! Video files (MP4, AVI, MOV, MKV; H.264, MJPEG, FFV1 and whatever else FFmpeg reads),
//! decoded by the FFmpeg program ([`crate::ffmpeg`]) to gray frames, one at a time from
//! its output pipe, so a long video never sits in memory.
//!
//! The container is probed first (`ffmpeg -i`, whose stream line gives the codec, pixel
//! format, size and frame rate): the size is checked against the pixel limit and the rate
//! against the recording's before a frame is decoded. Colour video is reduced to its luma
//! (FFmpeg's `gray` conversion). Samples of more than 8 bits stay 16-bit.

use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};

use serde::Serialize;

use super::Limits;
use super::{FrameFiles, NewFrame};
use super::{IngestError, Label, decode, gray_frame};

/// Codecs that give back exactly the pixels they were given. Every other codec is taken
/// for lossy (H.264 can be run lossless, but the stream does not say so).
const LOSSLESS: &[&str] = &[
    "ffv1", "huffyuv", "ffvhuff", "utvideo", "rawvideo", "png", "apng", "qtrle", "magicyuv",
    "lagarith", "tiff", "zlib", "zmbv", "v308", "v408", "v410", "y41p", "yuv4", "r210", "flashsv",
    "bmp", "gif", "jpegls", "ljpeg", "vble", "fits",
];

/// What the container's video stream is, from FFmpeg's description of it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VideoInfo {
    pub codec: String,
    pub pixel_format: String,
    pub width: u32,
    pub height: u32,
    /// The stream's frame rate as FFmpeg prints it (two decimals at most).
    pub fps: f64,
    pub lossy: bool,
    /// 8, or the source's bits per sample where it has more (then frames are 16-bit).
    pub bit_depth: u8,
}

impl VideoInfo {
    /// Whether `fps` is the rate FFmpeg printed, allowing for its rounding to two
    /// decimals (29.97 for 30000/1001) or to thousands (`1k`).
    pub fn rate_matches(&self, fps: f64) -> bool {
        let rounding = if self.fps >= 1000.0 && self.fps % 1000.0 == 0.0 {
            500.0
        } else {
            0.005
        };
        (self.fps - fps).abs() <= rounding + 1e-9 * fps
    }
}

fn invalid(message: impl Into<String>) -> IngestError {
    IngestError::Video(message.into())
}

/// Splits a stream description at the commas that are not inside parentheses.
fn top_level_fields(line: &str) -> Vec<&str> {
    let (mut fields, mut depth, mut start) = (Vec::new(), 0i32, 0);
    for (i, c) in line.char_indices() {
        match c {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' if depth == 0 => {
                fields.push(line[start..i].trim());
                start = i + 1;
            }
            _ => {}
        }
    }
    fields.push(line[start..].trim());
    fields
}

/// A rate as FFmpeg prints it: `100`, `29.97`, `1k`.
fn printed_number(text: &str) -> Option<f64> {
    match text.strip_suffix('k') {
        Some(thousands) => thousands.parse::<f64>().ok().map(|v| v * 1000.0),
        None => text.parse().ok(),
    }
}

/// Reads the first video stream's line of `ffmpeg -i`'s report.
pub fn parse_probe(report: &str) -> Result<VideoInfo, IngestError> {
    let line = report
        .lines()
        .filter(|l| l.trim_start().starts_with("Stream #"))
        .filter_map(|l| l.split_once(": Video: ").map(|(_, v)| v))
        .find(|v| !v.contains("(attached pic)"))
        .ok_or_else(|| {
            let last = report
                .lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("");
            invalid(format!(
                "FFmpeg finds no video stream in it ({})",
                last.trim()
            ))
        })?;
    let fields = top_level_fields(line);
    let codec = fields[0]
        .split_whitespace()
        .next()
        .unwrap_or_default()
        .to_owned();
    let pixel_format = fields
        .get(1)
        .map(|f| f.split(['(', ' ']).next().unwrap_or_default().to_owned())
        .unwrap_or_default();
    let (width, height) = fields
        .iter()
        .filter_map(|f| {
            let size = f.split_whitespace().next()?;
            let (w, h) = size.split_once('x')?;
            Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?))
        })
        .find(|&(w, h)| w > 0 && h > 0)
        .ok_or_else(|| {
            invalid(format!(
                "FFmpeg gives no frame size for the stream ({line})"
            ))
        })?;
    let rate = |unit: &str| {
        fields.iter().find_map(|f| {
            let number = f.strip_suffix(unit)?.trim();
            printed_number(number).filter(|r| r.is_finite() && *r > 0.0)
        })
    };
    let fps = rate(" fps").or_else(|| rate(" tbr")).ok_or_else(|| {
        invalid(format!(
            "FFmpeg gives no frame rate for the stream ({line})"
        ))
    })?;
    let bit_depth = sample_bits(&pixel_format);
    Ok(VideoInfo {
        lossy: !LOSSLESS.contains(&codec.as_str()),
        codec,
        pixel_format,
        width,
        height,
        fps,
        bit_depth,
    })
}

/// Bits per sample of an FFmpeg pixel format: `gray16le` 16, `yuv420p10le` 10, else 8.
fn sample_bits(pixel_format: &str) -> u8 {
    let name = pixel_format
        .strip_suffix("le")
        .or_else(|| pixel_format.strip_suffix("be"));
    let Some(name) = name else { return 8 };
    let digits: String = name
        .chars()
        .rev()
        .take_while(char::is_ascii_digit)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    match digits.parse::<u8>() {
        Ok(bits @ 9..=16) => bits,
        // rgb48, rgba64: 16 bits a sample.
        Ok(48 | 64) => 16,
        _ => 8,
    }
}

/// Runs `ffmpeg -i` on the file and reads its stream description.
pub fn probe(ffmpeg: &Path, path: &Path) -> Result<VideoInfo, IngestError> {
    let output = Command::new(ffmpeg)
        .args(["-hide_banner", "-nostdin", "-i"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| {
            IngestError::VideoUnavailable(format!("cannot run {}: {e}", ffmpeg.display()))
        })?;
    parse_probe(&String::from_utf8_lossy(&output.stderr))
}

/// Kills the decoder when the reading stops early.
struct Decoder(Child);

impl Drop for Decoder {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Probes the file, checks it against the limits and the recording's fps (`None`: the
/// file's own rate is taken), then decodes
/// every frame to a gray PNG, one at a time. Nothing is stored here: the frames are
/// temporary files until the store commits them all.
pub fn read_frames(
    path: &Path,
    recording_fps: Option<f64>,
    files: &FrameFiles,
    limits: &Limits,
) -> Result<(Vec<NewFrame>, VideoInfo), IngestError> {
    let ffmpeg = crate::ffmpeg::ensure().map_err(IngestError::VideoUnavailable)?;
    let info = probe(&ffmpeg, path)?;
    let pixels = info.width as u64 * info.height as u64;
    if pixels > limits.max_frame_pixels {
        return Err(IngestError::FrameTooLarge {
            name: Label(Some("the video stream".into())),
            width: info.width,
            height: info.height,
            pixels,
            limit: limits.max_frame_pixels,
        });
    }
    if let Some(recording_fps) = recording_fps
        && !info.rate_matches(recording_fps)
    {
        return Err(IngestError::VideoFpsMismatch {
            video_fps: info.fps,
            recording_fps,
        });
    }
    let wide = info.bit_depth > 8;
    let child = Command::new(&ffmpeg)
        .args(["-hide_banner", "-nostdin", "-loglevel", "error", "-i"])
        .arg(path)
        // Every frame in stream order. Frame numbers as timestamps: a container whose
        // clock is coarser than the frame interval (Matroska's 1 ms at 1500 fps) repeats
        // timestamps, which the raw output would report as errors.
        .args([
            "-map",
            "0:v:0",
            "-an",
            "-sn",
            "-fps_mode",
            "passthrough",
            "-vf",
            "setpts=N",
        ])
        .args([
            "-f",
            "rawvideo",
            "-pix_fmt",
            if wide { "gray16le" } else { "gray" },
        ])
        .arg("pipe:1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            IngestError::VideoUnavailable(format!("cannot run {}: {e}", ffmpeg.display()))
        })?;
    let mut decoder = Decoder(child);
    let mut stdout = decoder.0.stdout.take().expect("piped stdout");
    let mut stderr = decoder.0.stderr.take().expect("piped stderr");
    // FFmpeg's complaints, read beside the frames so that neither pipe blocks it.
    let complaints = std::thread::spawn(move || {
        let mut text = Vec::new();
        let _ = (&mut stderr).take(64 << 10).read_to_end(&mut text);
        let _ = std::io::copy(&mut stderr, &mut std::io::sink());
        String::from_utf8_lossy(&text).trim().to_owned()
    });

    let frame_bytes = pixels as usize * if wide { 2 } else { 1 };
    let mut raw = vec![0u8; frame_bytes];
    let mut frames = Vec::new();
    loop {
        let filled = read_full(&mut stdout, &mut raw)?;
        if filled == 0 {
            break;
        }
        if filled < frame_bytes {
            return Err(invalid(format!(
                "FFmpeg's output ended inside frame {} ({filled} of {frame_bytes} bytes)",
                frames.len()
            )));
        }
        if frames.len() as u64 >= limits.max_frames_per_recording {
            return Err(IngestError::TooManyFrames {
                limit: limits.max_frames_per_recording,
                count: frames.len() as u64 + 1,
            });
        }
        let samples = if wide {
            decode::Pixels::U16(
                raw.chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]]))
                    .collect(),
            )
        } else {
            decode::Pixels::U8(raw.clone())
        };
        let bits = match info.bit_depth {
            8 => 8,
            b @ (10 | 12 | 16) => b,
            _ => 16,
        };
        frames.push(gray_frame(files, info.width, info.height, &samples, bits)?);
    }
    drop(stdout);
    let status = decoder.0.wait()?;
    let complaints = complaints.join().unwrap_or_default();
    // FFmpeg reads a file cut short ("File ended prematurely") or with damaged frames
    // as far as it can and still exits 0; an error-level message means frames are
    // missing or wrong, so the upload is refused.
    if !status.success() || !complaints.is_empty() {
        return Err(invalid(format!(
            "FFmpeg could not decode all of it: {}",
            if complaints.is_empty() {
                status.to_string()
            } else {
                complaints
            }
        )));
    }
    if frames.is_empty() {
        return Err(IngestError::NoFrames);
    }
    Ok((frames, info))
}

/// Reads until `buf` is full or the stream ends; returns the bytes read.
fn read_full(reader: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        match reader.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}

#[cfg(test)]
mod tests {
    use super::*;

    const H264: &str = "Input #0, mov,mp4,m4a,3gp,3g2,mj2, from 't.mp4':\n  Duration: 00:00:00.10, start: 0.000000, bitrate: 163 kb/s\n  Stream #0:0[0x1](und): Video: h264 (High) (avc1 / 0x31637661), yuvj420p(pc, progressive), 64x48 [SAR 1:1 DAR 4:3], 84 kb/s, 100 fps, 100 tbr, 12800 tbn (default)\nAt least one output file must be specified\n";

    #[test]
    fn a_stream_line_gives_codec_size_and_rate() {
        let info = parse_probe(H264).unwrap();
        assert_eq!(
            (info.codec.as_str(), info.pixel_format.as_str()),
            ("h264", "yuvj420p")
        );
        assert_eq!((info.width, info.height, info.fps), (64, 48, 100.0));
        assert!(info.lossy);
        assert_eq!(info.bit_depth, 8);
    }

    #[test]
    fn ffv1_sixteen_bit_at_ntsc_rate() {
        let line = "  Stream #0:0: Video: ffv1 (FFV1 / 0x31564646), gray16le(pc, progressive), 64x48, SAR 1:1 DAR 4:3, 29.97 fps, 29.97 tbr, 1k tbn\n";
        let info = parse_probe(line).unwrap();
        assert!(!info.lossy);
        assert_eq!(info.bit_depth, 16);
        assert!(info.rate_matches(30000.0 / 1001.0));
        assert!(!info.rate_matches(30.0));
    }

    #[test]
    fn thousands_are_printed_with_a_k() {
        let line =
            "Stream #0:0: Video: mjpeg (Baseline), yuvj444p(pc), 320x240, 2k fps, 2k tbr, 2k tbn";
        let info = parse_probe(line).unwrap();
        assert_eq!(info.fps, 2000.0);
        assert!(info.rate_matches(2000.0) && !info.rate_matches(3000.0));
    }

    #[test]
    fn no_video_stream_is_a_clear_error() {
        let report = "Input #0, wav, from 'a.wav':\n  Stream #0:0: Audio: pcm_s16le, 44100 Hz\n";
        assert!(matches!(parse_probe(report), Err(IngestError::Video(_))));
        let garbage = "x.mp4: Invalid data found when processing input\n";
        let err = parse_probe(garbage).unwrap_err().to_string();
        assert!(err.contains("Invalid data"), "{err}");
    }

    #[test]
    fn sample_bits_from_the_pixel_format() {
        assert_eq!(
            [
                "gray",
                "gray16le",
                "yuv420p10le",
                "yuv420p",
                "rgb48be",
                "nv12"
            ]
            .map(sample_bits),
            [8, 16, 10, 8, 16, 8]
        );
    }
}
