//! The tar upload reader: any bytes give frames or an error, never a panic or a hang, and
//! leave no temporary file behind once the frames are dropped.
#![no_main]

mod common;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let limits = common::limits();
    let _ = hedpf::ingest::tar_archive::read_frames(data, common::files(), &limits);
});
