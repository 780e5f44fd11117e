//! A Photron `.cih`/`.cihx` header and its `.mraw`: the first two bytes give the header's
//! length, the rest is the `.mraw`. The header is parsed; where it parses, the pair is
//! read as an upload of the header's own rate.
#![no_main]

mod common;

use hedpf::ingest::photron::{self, PhotronHeader};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if data.len() < 2 {
        return;
    }
    let split = (u16::from_le_bytes([data[0], data[1]]) as usize).min(data.len() - 2);
    let (header, mraw) = data[2..].split_at(split);
    let Ok(parsed) = PhotronHeader::parse(header) else {
        return;
    };
    let dir = tempfile::tempdir().expect("a temp dir");
    let (h, m) = (dir.path().join("take.cihx"), dir.path().join("take.mraw"));
    std::fs::write(&h, header).expect("header written");
    std::fs::write(&m, mraw).expect("mraw written");
    let fps = parsed.fps();
    if fps.is_finite() && fps > 0.0 {
        let _ = photron::read_frames(&h, &m, fps, common::files(), &common::limits());
    }
});
