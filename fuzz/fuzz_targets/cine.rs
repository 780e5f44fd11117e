//! A Phantom `.cine` file, read as an upload that takes the file's own rate.
#![no_main]

mod common;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let dir = tempfile::tempdir().expect("a temp dir");
    let path = dir.path().join("take.cine");
    std::fs::write(&path, data).expect("file written");
    let _ = hedpf::ingest::cine::read_frames(&path, None, common::files(), &common::limits());
});
