//! Phantom `.cine` uploads: the fixture against pyidi's reader, files written here in
//! every pixel layout, and every malformed header refused with nothing stored.

use reqwest::StatusCode;
use reqwest::multipart::{Form, Part};
use serde_json::Value;

use crate::helpers::*;

const FIXTURE: &str = "phantom/data_small_cine.cine";

fn cine_form(bytes: Vec<u8>) -> Form {
    Form::new().part("cine", Part::bytes(bytes).file_name("recording.cine"))
}

/// pyidi's frames, as `reference.py` wrote them: (sha256, min, max) per frame.
fn pyidi_reference() -> Vec<(String, u16, u16)> {
    let text = std::fs::read_to_string(fixture("phantom/reference.tsv")).unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("index"))
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            (
                f[1].to_owned(),
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
            )
        })
        .collect()
}

fn samples16(png: &[u8]) -> Vec<u16> {
    let image = image::load_from_memory(png).unwrap();
    image.as_luma16().expect("16-bit gray").as_raw().clone()
}

fn le_bytes(samples: &[u16]) -> Vec<u8> {
    samples.iter().flat_map(|s| s.to_le_bytes()).collect()
}

#[tokio::test]
async fn every_frame_of_the_fixture_equals_what_pyidi_reads() {
    let app = spawn_app().await;
    let id = app.create_recording(100.0).await;
    let bytes = std::fs::read(fixture(FIXTURE)).unwrap();
    let response = app.post_multipart(&id, cine_form(bytes)).await;
    assert_eq!(response.status(), StatusCode::CREATED);
    let body: Value = response.json().await.unwrap();
    assert_eq!(body["added"], 235);
    assert_eq!(
        body["source"],
        serde_json::json!({
            "kind": "cine", "fps": 100.0, "bit_depth": 12, "first_image_number": 0,
            "fps_field": "FrameRate", "packing": "packed10"
        })
    );
    let rec = app.recording(&id).await;
    assert_eq!(
        (rec["width"].as_u64(), rec["height"].as_u64()),
        (Some(256), Some(32))
    );

    let reference = pyidi_reference();
    assert_eq!(reference.len(), 235);
    for (i, (sha, lo, hi)) in reference.iter().enumerate() {
        let samples = samples16(&app.frame_png(&id, i as u64).await);
        assert_eq!(samples.len(), 256 * 32);
        let (min, max) = (samples.iter().min().unwrap(), samples.iter().max().unwrap());
        assert_eq!((min, max), (lo, hi), "frame {i}'s range");
        assert_eq!(
            &sha256_hex(&le_bytes(&samples)),
            sha,
            "frame {i} differs from pyidi's"
        );
    }
}

#[tokio::test]
async fn a_cine_rate_that_disagrees_with_the_recording_is_422() {
    let app = spawn_app().await;
    let id = app.create_recording(1000.0).await;
    let bytes = std::fs::read(fixture(FIXTURE)).unwrap();
    let response = app.post_multipart(&id, cine_form(bytes)).await;
    assert_problem_mentioning(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "cine_fps_mismatch",
        "100 fps",
    )
    .await;
    assert_eq!(app.recording(&id).await["frame_count"], 0);
}

/// A `.cine` file written here: version-1 offsets, an 8-byte annotation per image, and a
/// setup block of `setup_len` bytes with the rate in the 32-bit `FrameRate` field.
struct CineFile {
    width: u32,
    height: i32,
    bit_count: u16,
    compression: u32,
    real_bpp: u32,
    fps: u32,
    setup_len: usize,
    images: Vec<Vec<u8>>,
}

impl CineFile {
    fn bytes(&self) -> Vec<u8> {
        let count = self.images.len() as u32;
        let (off_bitmap, off_setup) = (44u32, 84u32);
        let off_offsets = off_setup + self.setup_len as u32;
        let mut out = Vec::new();
        out.extend_from_slice(b"CI");
        out.extend_from_slice(&44u16.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes()); // gray
        out.extend_from_slice(&1u16.to_le_bytes()); // 64-bit offsets
        out.extend_from_slice(&(-5i32).to_le_bytes()); // first movie image
        out.extend_from_slice(&count.to_le_bytes());
        out.extend_from_slice(&(-5i32).to_le_bytes()); // first image number
        out.extend_from_slice(&count.to_le_bytes());
        for v in [off_bitmap, off_setup, off_offsets] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&[0u8; 8]); // trigger time
        let image_bytes = self.images.first().map_or(0, Vec::len) as u32;
        out.extend_from_slice(&40u32.to_le_bytes());
        out.extend_from_slice(&(self.width as i32).to_le_bytes());
        out.extend_from_slice(&self.height.to_le_bytes());
        out.extend_from_slice(&1u16.to_le_bytes());
        out.extend_from_slice(&self.bit_count.to_le_bytes());
        out.extend_from_slice(&self.compression.to_le_bytes());
        out.extend_from_slice(&image_bytes.to_le_bytes());
        out.extend_from_slice(&[0u8; 16]);
        let mut setup = vec![0u8; self.setup_len];
        setup[142..144].copy_from_slice(&(self.setup_len as u16).to_le_bytes());
        setup[768..772].copy_from_slice(&self.fps.to_le_bytes());
        setup[896..900].copy_from_slice(&self.real_bpp.to_le_bytes());
        out.extend_from_slice(&setup);
        let mut at = off_offsets as u64 + 8 * count as u64;
        for image in &self.images {
            out.extend_from_slice(&at.to_le_bytes());
            at += 8 + image.len() as u64;
        }
        for image in &self.images {
            out.extend_from_slice(&8u32.to_le_bytes());
            out.extend_from_slice(&(image.len() as u32).to_le_bytes());
            out.extend_from_slice(image);
        }
        out
    }
}

fn ramp(n: usize, modulus: u32, seed: u32) -> Vec<u16> {
    (0..n as u32)
        .map(|i| (i.wrapping_mul(2654435761u32.wrapping_add(seed)) % modulus) as u16)
        .collect()
}

#[tokio::test]
async fn raw_and_packed_twelve_bit_cine_files_keep_their_samples() {
    let app = spawn_app().await;
    let (w, h) = (6u32, 4u32);
    let n = (w * h) as usize;
    // 16-bit words with 14 significant bits.
    let frames16: Vec<Vec<u16>> = (0..3).map(|k| ramp(n, 1 << 14, k)).collect();
    let raw16 = CineFile {
        width: w,
        height: h as i32,
        bit_count: 16,
        compression: 0,
        real_bpp: 14,
        fps: 2000,
        setup_len: 1024,
        images: frames16.iter().map(|f| le_bytes(f)).collect(),
    };
    // Packed 12-bit: two pixels in three bytes, high bits first.
    let frames12: Vec<Vec<u16>> = (0..3).map(|k| ramp(n, 1 << 12, 7 + k)).collect();
    let pack12 = |s: &[u16]| -> Vec<u8> {
        s.chunks(2)
            .flat_map(|p| {
                [
                    (p[0] >> 4) as u8,
                    (((p[0] & 0xf) << 4) | (p[1] >> 8)) as u8,
                    (p[1] & 0xff) as u8,
                ]
            })
            .collect()
    };
    let packed12 = CineFile {
        bit_count: 16,
        compression: 1024,
        real_bpp: 12,
        images: frames12.iter().map(|f| pack12(f)).collect(),
        ..raw16_like(w, h)
    };
    for (file, frames, depth) in [(raw16, &frames16, 14), (packed12, &frames12, 12)] {
        let id = app.create_recording(2000.0).await;
        let response = app.post_multipart(&id, cine_form(file.bytes())).await;
        assert_eq!(response.status(), StatusCode::CREATED);
        let body: Value = response.json().await.unwrap();
        assert_eq!(body["source"]["bit_depth"], depth);
        assert_eq!(body["source"]["first_image_number"], -5);
        for (i, expected) in frames.iter().enumerate() {
            assert_eq!(&samples16(&app.frame_png(&id, i as u64).await), expected);
        }
    }

    // 8-bit, rows padded to 4 bytes as in any bitmap: 6 px rows take 8 bytes.
    let frames8: Vec<Vec<u8>> = (0..2)
        .map(|k| ramp(n, 256, k).iter().map(|&v| v as u8).collect())
        .collect();
    let padded: Vec<Vec<u8>> = frames8
        .iter()
        .map(|f| {
            f.chunks(6)
                .flat_map(|r| r.iter().copied().chain([0, 0]))
                .collect()
        })
        .collect();
    let raw8 = CineFile {
        bit_count: 8,
        real_bpp: 8,
        images: padded,
        ..raw16_like(w, h)
    };
    let id = app.create_recording(2000.0).await;
    let response = app.post_multipart(&id, cine_form(raw8.bytes())).await;
    assert_eq!(response.status(), StatusCode::CREATED);
    for (i, expected) in frames8.iter().enumerate() {
        let image = image::load_from_memory(&app.frame_png(&id, i as u64).await).unwrap();
        assert_eq!(image.as_luma8().expect("8-bit gray").as_raw(), expected);
    }
}

fn raw16_like(w: u32, h: u32) -> CineFile {
    CineFile {
        width: w,
        height: h as i32,
        bit_count: 16,
        compression: 0,
        real_bpp: 16,
        fps: 2000,
        setup_len: 1024,
        images: vec![vec![0u8; (w * h * 2) as usize]; 2],
    }
}

/// Little-endian writes into a copy of the fixture.
fn patched(edit: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut bytes = std::fs::read(fixture(FIXTURE)).unwrap();
    edit(&mut bytes);
    bytes
}

fn put_u32(bytes: &mut [u8], at: usize, v: u32) {
    bytes[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

/// Where the fixture keeps things: the setup at 84 and the offset table after it.
fn off_setup(bytes: &[u8]) -> usize {
    u32::from_le_bytes(bytes[28..32].try_into().unwrap()) as usize
}

fn off_offsets(bytes: &[u8]) -> usize {
    u32::from_le_bytes(bytes[32..36].try_into().unwrap()) as usize
}

fn image_offset(bytes: &[u8], i: usize) -> usize {
    let at = off_offsets(bytes) + 8 * i;
    u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize
}

#[tokio::test]
async fn malformed_cine_files_are_refused_with_nothing_stored() {
    let app = spawn_app_with(|c| c.limits.max_frame_pixels = 100_000).await;
    type Edit = Box<dyn FnOnce(&mut Vec<u8>)>;
    let cases: Vec<(&str, Edit, StatusCode, &str, &str)> = vec![
        (
            "signature",
            Box::new(|b| b[0..2].copy_from_slice(b"XX")),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "not a .cine",
        ),
        (
            "header size",
            Box::new(|b| b[2] = 40),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "44",
        ),
        (
            "JPEG compression",
            Box::new(|b| b[4] = 1),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_unsupported",
            "JPEG",
        ),
        (
            "colour sensor",
            Box::new(|b| b[4] = 2),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_unsupported",
            "Bayer",
        ),
        (
            "version",
            Box::new(|b| b[6] = 9),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "version 9",
        ),
        (
            "no images",
            Box::new(|b| put_u32(b, 20, 0)),
            StatusCode::UNPROCESSABLE_ENTITY,
            "no_frames",
            "no frames",
        ),
        (
            "too many images",
            Box::new(|b| put_u32(b, 20, 10_000_000)),
            StatusCode::PAYLOAD_TOO_LARGE,
            "too_many_frames",
            "200000",
        ),
        (
            "offsets table past the end",
            Box::new(|b| {
                let n = b.len() as u32;
                put_u32(b, 32, n - 16)
            }),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "past the end",
        ),
        (
            "setup before the bitmap header",
            Box::new(|b| put_u32(b, 28, 50)),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "out of order",
        ),
        (
            "zero width",
            Box::new(|b| put_u32(b, 48, 0)),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "0 × 32",
        ),
        (
            "over the pixel limit",
            Box::new(|b| put_u32(b, 48, 4096)),
            StatusCode::PAYLOAD_TOO_LARGE,
            "frame_too_large",
            "limit",
        ),
        (
            "colour bitmap",
            Box::new(|b| b[58] = 24),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_unsupported",
            "colour",
        ),
        (
            "unknown compression",
            Box::new(|b| put_u32(b, 60, 7)),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_unsupported",
            "biCompression 7",
        ),
        (
            "image size",
            Box::new(|b| put_u32(b, 64, 10_000)),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "10000 bytes",
        ),
        (
            "colour setup",
            Box::new(|b| {
                let s = off_setup(b);
                put_u32(b, s + 788, 1)
            }),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_unsupported",
            "bEnableColor",
        ),
        (
            "no frame rate",
            Box::new(|b| {
                let s = off_setup(b);
                put_u32(b, s + 768, 0);
                b[s] = 0;
                b[s + 1] = 0
            }),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "no frame rate",
        ),
        (
            "an offset past the end",
            Box::new(|b| {
                let t = off_offsets(b) + 8 * 100;
                b[t..t + 8].copy_from_slice(&u64::MAX.to_le_bytes()[..8])
            }),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "image 100's offset",
        ),
        (
            "an annotation size",
            Box::new(|b| {
                let at = image_offset(b, 7);
                put_u32(b, at, 3)
            }),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "image 7's annotation",
        ),
        (
            "a short final image",
            Box::new(|b| {
                let n = b.len();
                b.truncate(n - 100)
            }),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "image 234 ends",
        ),
        (
            "a file shorter than its header",
            Box::new(|b| b.truncate(30)),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cine_invalid",
            "shorter than",
        ),
    ];
    for (what, edit, status, code, mention) in cases {
        let id = app.create_recording(100.0).await;
        let response = app.post_multipart(&id, cine_form(patched(edit))).await;
        let problem = assert_problem(response, status, code).await;
        let detail = problem["detail"].as_str().unwrap_or_default();
        assert!(detail.contains(mention), "{what}: {detail}");
        assert_eq!(app.recording(&id).await["frame_count"], 0, "{what}");
        assert!(app.frame_files(&id).is_empty(), "{what}: frame files left");
        assert!(app.temp_files().is_empty(), "{what}: upload files left");
    }

    // A cine part beside another part is refused, not half-read.
    let id = app.create_recording(100.0).await;
    let form = cine_form(std::fs::read(fixture(FIXTURE)).unwrap())
        .part("frame", Part::bytes(png8(4, 4, 1)).file_name("x.png"));
    let response = app.post_multipart(&id, form).await;
    assert_problem(response, StatusCode::UNPROCESSABLE_ENTITY, "cine_invalid").await;
}
