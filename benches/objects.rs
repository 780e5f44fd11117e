//! Frames through the object store against the data dir: how fast a batch of frames is
//! put in place (moved into `frames/` and synced, or uploaded: one PUT each, 8 at a
//! time) and how fast a job gets them as local files and reads them (the files
//! themselves, or fetched and checked into `cache/` first), in MB/s, for frames of 0.25,
//! 1 and 8 MiB (the last a 2-part multipart upload, at a part size of 5 MiB here). The S3 server is moto's on
//! loopback, as the tests start it (`bash .ci/s3.sh` installs it): what it measures is
//! this code's path plus a Python server, so read the ratios as an upper bound on the
//! cost of the store, not as a figure for a real S3. `cargo bench --bench objects`.

#[path = "../tests/common/s3.rs"]
mod s3;

use std::time::Instant;

use hedpf::ingest::FrameFiles;
use hedpf::objects::ObjectFrames;

/// `count` frames of `size` bytes (noise, so that nothing compresses), spooled as an
/// upload spools them; returns them with their names, sizes and hashes.
fn batch(files: &FrameFiles, recording: &str, count: usize, size: usize, seed: u64) -> Batch {
    let mut state = seed | 1;
    let mut items = Vec::new();
    let mut rows = Vec::new();
    for index in 0..count {
        let bytes: Vec<u8> = (0..size)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                state as u8
            })
            .collect();
        let mut temp = files.temp_file().unwrap();
        temp.write_all(&bytes).unwrap();
        let sha = temp.finish().unwrap();
        let name = files.file_name(recording, index as u64, "png");
        rows.push((name.clone(), size as u64, sha));
        items.push((temp, name));
    }
    Batch { items, rows }
}

struct Batch {
    items: Vec<(hedpf::ingest::TempFile, String)>,
    rows: Vec<(String, u64, String)>,
}

/// MB/s of placing and of making local copies of `count` frames of `size` bytes.
async fn measure(files: &FrameFiles, count: usize, size: usize, seed: u64) -> (f64, f64) {
    let recording = uuid::Uuid::now_v7().to_string();
    let Batch { items, rows } = batch(files, &recording, count, size, seed);
    let mb = (count * size) as f64 / 1e6;
    let started = Instant::now();
    let mut placed = Vec::new();
    files.place(items, &mut placed).await.unwrap();
    let place = mb / started.elapsed().as_secs_f64();
    // The job's side: its frames as local files, then read (as the pipeline reads them).
    let started = Instant::now();
    let (paths, _pin) = files.local_copies(&recording, rows).await.unwrap();
    for path in &paths {
        std::hint::black_box(std::fs::read(path).unwrap());
    }
    let read = mb / started.elapsed().as_secs_f64();
    (place, read)
}

#[tokio::main]
async fn main() {
    let Some(server) = s3::server() else {
        eprintln!("no S3 server (bash .ci/s3.sh installs moto): nothing to compare");
        return;
    };
    let local_dir = tempfile::tempdir().unwrap();
    let local = FrameFiles::open(local_dir.path()).unwrap();
    let mut config = server.fresh_bucket().await;
    config.part_size_mib = 5;
    let remote_dir = tempfile::tempdir().unwrap();
    let remote = FrameFiles::open(remote_dir.path())
        .unwrap()
        .with_objects(ObjectFrames::connect(&config).await.unwrap(), 1 << 34);
    println!(
        "| frame | frames | data dir: place / read, MB/s | moto S3: upload / fetch + read, MB/s | S3 ÷ data dir |"
    );
    println!("|---:|---:|---:|---:|---:|");
    for (size, count) in [(256 << 10, 64), (1 << 20, 32), (8 << 20, 8)] {
        let (lp, lr) = measure(&local, count, size, 7).await;
        let (rp, rr) = measure(&remote, count, size, 7).await;
        println!(
            "| {:.2} MiB | {count} | {lp:.0} / {lr:.0} | {rp:.0} / {rr:.0} | {:.3} / {:.3} |",
            size as f64 / (1 << 20) as f64,
            rp / lp,
            rr / lr
        );
    }
}
