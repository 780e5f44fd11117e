//! Ingest throughput: a tar of PNG frames (1 GiB by default; `HEDPF_BENCH_MB` to change)
//! streamed over loopback to the real `hedpf` binary. Prints MB/s, frames/s and the
//! server's peak RSS (VmHWM), and, for scale, the in-process decode-only rate of the same
//! frames (the floor the server cannot beat).
//!
//! `cargo bench --bench ingest`

mod common;

use std::io::Write;

use std::time::{Duration, Instant};

use hedpf::ingest::Limits;
use hedpf::ingest::{Label, decode};

const WIDTH: u32 = 1024;
const HEIGHT: u32 = 192;

/// A cantilever-like frame: a bright beam on a textured background with sensor noise.
fn frame(seed: u32) -> Vec<u8> {
    let mut state = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    let mut pixels = Vec::with_capacity((WIDTH * HEIGHT) as usize);
    for y in 0..HEIGHT {
        for x in 0..WIDTH {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            let noise = (state % 9) as i32 - 4;
            let beam = if (80..112).contains(&(y as i32 + (seed % 3) as i32)) {
                150
            } else {
                0
            };
            let texture = ((x / 16 + y / 16) % 2) as i32 * 30;
            pixels.push((50 + beam + texture + noise).clamp(0, 255) as u8);
        }
    }
    decode::encode_png(WIDTH, HEIGHT, 1, &decode::Pixels::U8(pixels))
}

fn main() -> anyhow::Result<()> {
    let target_mb: u64 = std::env::var("HEDPF_BENCH_MB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1024);
    let work = tempfile::tempdir()?;
    let tar_path = work.path().join("frames.tar");

    // 64 distinct frames, repeated under new names up to the target size.
    let distinct: Vec<Vec<u8>> = (0..64).map(frame).collect();
    let mut builder = tar::Builder::new(std::io::BufWriter::new(std::fs::File::create(&tar_path)?));
    let (mut bytes, mut count) = (0u64, 0u64);
    while bytes < target_mb << 20 {
        let png = &distinct[(count % 64) as usize];
        let mut header = tar::Header::new_gnu();
        header.set_size(png.len() as u64);
        header.set_mode(0o644);
        header.set_cksum();
        builder.append_data(&mut header, format!("frame_{count:06}.png"), png.as_slice())?;
        bytes += png.len() as u64;
        count += 1;
    }
    builder.into_inner()?.flush()?;
    let tar_len = std::fs::metadata(&tar_path)?.len();

    // Decode-only floor, single thread, in this process.
    let limits = Limits::default();
    let start = Instant::now();
    for png in &distinct {
        decode::inspect(png, Label::default(), &limits)?;
    }
    let decode_mb_s = distinct.iter().map(|p| p.len()).sum::<usize>() as f64
        / 1e6
        / start.elapsed().as_secs_f64();

    let data_dir = work.path().join("data");
    let (mut server, base) = common::spawn_server(&data_dir)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let result = runtime.block_on(async {
        let client = reqwest::Client::new();
        for _ in 0..300 {
            if client.get(format!("{base}/healthz")).send().await.is_ok() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let rec: serde_json::Value = client
            .post(format!("{base}/v1/recordings"))
            .json(&serde_json::json!({ "name": "ingest bench", "fps": 1500 }))
            .send()
            .await?
            .json()
            .await?;
        let id = rec["id"].as_str().unwrap_or_default().to_owned();
        let file = tokio::fs::File::open(&tar_path).await?;
        let body = reqwest::Body::wrap_stream(tokio_util_stream(file));
        let start = Instant::now();
        let response = client
            .post(format!("{base}/v1/recordings/{id}/frames"))
            .header("content-type", "application/x-tar")
            .header("content-length", tar_len)
            .body(body)
            .send()
            .await?;
        let elapsed = start.elapsed();
        let status = response.status();
        let text = response.text().await?;
        anyhow::ensure!(status.as_u16() == 201, "upload failed: {status} {text}");
        Ok::<_, anyhow::Error>(elapsed)
    });
    let rss = common::peak_rss_kib(server.id());
    let _ = server.kill();
    let _ = server.wait();
    let elapsed = result?;

    let secs = elapsed.as_secs_f64();
    println!("| what | value |");
    println!("|---|---|");
    println!(
        "| tar size | {:.1} MB ({count} frames of {WIDTH}×{HEIGHT}, {:.0} KB each) |",
        tar_len as f64 / 1e6,
        bytes as f64 / count as f64 / 1e3
    );
    println!("| wall time | {secs:.2} s |");
    println!("| throughput | {:.0} MB/s |", tar_len as f64 / 1e6 / secs);
    println!("| frames/s | {:.0} |", count as f64 / secs);
    println!("| server peak RSS | {:.1} MB |", rss as f64 / 1024.0);
    println!("| decode-only, 1 thread, same frames | {decode_mb_s:.0} MB/s |");
    Ok(())
}

/// The file as a stream of 256 KiB chunks.
fn tokio_util_stream(
    file: tokio::fs::File,
) -> impl futures_util::Stream<Item = std::io::Result<Vec<u8>>> {
    use tokio::io::AsyncReadExt;
    futures_util::stream::unfold(file, |mut file| async move {
        let mut buf = vec![0u8; 256 << 10];
        match file.read(&mut buf).await {
            Ok(0) => None,
            Ok(n) => {
                buf.truncate(n);
                Some((Ok(buf), file))
            }
            Err(e) => Some((Err(e), file)),
        }
    })
}
