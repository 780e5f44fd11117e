//! A soak of the real `hedpf serve` binary: 8 uploaders and 2 job runners for
//! `HEDPF_SOAK_SECS` (default 600), with the hostile inputs of `tests/hostile.rs` mixed
//! in (garbage frames, tars with more bad frames than decoders, bodies that stall,
//! jobs racing deletes). Prints p50 / p99 latency per kind of request, the server's RSS
//! over time, and checks at the end that every stored frame still has the sha256 it was
//! uploaded with. `cargo bench --bench soak` (`HEDPF_SOAK_SECS=60` for a short one).

#[path = "../tests/common/server.rs"]
mod server;

use server::{Server, job_spec, png8, tar_of};

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hedpf::synth::{Scene, Square};
use serde_json::Value;
use sha2::{Digest, Sha256};

type Latencies = Arc<Mutex<BTreeMap<&'static str, Vec<f64>>>>;
type Stored = Arc<Mutex<Vec<(String, u64, String)>>>;

fn record(lat: &Latencies, kind: &'static str, since: Instant) {
    let ms = since.elapsed().as_secs_f64() * 1e3;
    lat.lock().unwrap().entry(kind).or_default().push(ms);
}

fn sha(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// One uploader: recordings of 24 frames (PUTs and a tar), with a hostile request in
/// every round.
async fn uploader(
    who: u32,
    server: Arc<Server>,
    addr: String,
    until: Instant,
    lat: Latencies,
    stored: Stored,
    server_errors: Arc<Mutex<u64>>,
) {
    let client = reqwest::Client::new();
    let base = server.base.clone();
    let mut round = 0u32;
    while Instant::now() < until {
        round += 1;
        let t = Instant::now();
        let id = server.create_recording("soak", 250.0).await;
        record(&lat, "create recording", t);
        for index in 0..16u64 {
            let png = png8(96, 64, who * 1000 + round * 16 + index as u32);
            let t = Instant::now();
            let r = server
                .put_frame(&id, index, png.clone())
                .send()
                .await
                .unwrap();
            record(&lat, "PUT frame", t);
            if r.status().is_server_error() {
                *server_errors.lock().unwrap() += 1;
            } else if r.status().is_success() {
                stored.lock().unwrap().push((id.clone(), index, sha(&png)));
            }
        }
        let frames: Vec<(String, Vec<u8>)> = (16..24u32)
            .map(|i| {
                (
                    format!("{i:03}.png"),
                    png8(96, 64, who * 1000 + round * 16 + i),
                )
            })
            .collect();
        let t = Instant::now();
        let r = server.post_tar(&id, tar_of(&frames)).send().await.unwrap();
        record(&lat, "POST tar (8 frames)", t);
        if r.status().is_success() {
            let mut s = stored.lock().unwrap();
            for (i, (_, png)) in frames.iter().enumerate() {
                s.push((id.clone(), 16 + i as u64, sha(png)));
            }
        } else if r.status().is_server_error() {
            *server_errors.lock().unwrap() += 1;
        }
        // The hostile part of the round, in turn.
        let t = Instant::now();
        let kind = match round % 3 {
            0 => {
                let r = server
                    .put_frame(&id, 99, vec![0x5a; 3 << 20])
                    .send()
                    .await
                    .unwrap();
                assert_eq!(r.status(), 422);
                "garbage PUT (3 MiB, 422)"
            }
            1 => {
                let mut entries = vec![("a.png".to_owned(), png8(96, 64, 1))];
                entries.extend((0..6).map(|i| (format!("bad{i}.png"), vec![i as u8; 3000])));
                entries.extend((0..10).map(|i| (format!("z{i}.png"), png8(96, 64, i))));
                let r = server.post_tar(&id, tar_of(&entries)).send().await.unwrap();
                assert_eq!(r.status(), 422);
                "tar, 6 bad of 17 (422)"
            }
            _ => {
                // A body that stalls after its first kilobyte: answered 408.
                let addr = addr.clone();
                let id = id.clone();
                let answer = tokio::task::spawn_blocking(move || {
                    let mut s = std::net::TcpStream::connect(&addr).unwrap();
                    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
                    let head = format!(
                        "PUT /v1/recordings/{id}/frames/98 HTTP/1.1\r\nHost: x\r\nContent-Length: 65536\r\n\r\n"
                    );
                    s.write_all(head.as_bytes()).unwrap();
                    s.write_all(&[1u8; 1024]).unwrap();
                    let mut buf = [0u8; 12];
                    let _ = s.read_exact(&mut buf);
                    String::from_utf8_lossy(&buf).into_owned()
                })
                .await
                .unwrap();
                assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
                "stalled body (408)"
            }
        };
        record(&lat, kind, t);
        let t = Instant::now();
        let r = client
            .post(format!("{base}/v1/recordings/{id}/seal"))
            .send()
            .await
            .unwrap();
        record(&lat, "seal", t);
        assert!(r.status().is_success(), "seal: {}", r.status());
    }
}

/// One job runner: a square recording, then jobs on it one after the other, each raced
/// by a delete of a second recording that a job was just posted for.
async fn job_runner(base: String, until: Instant, lat: Latencies, server: &Server) {
    let client = reqwest::Client::new();
    let scene = Square {
        width: 160,
        height: 160,
        side: 80.0,
        frames: 120,
        ..Square::default()
    };
    let truth = scene.truth();
    let recording = server.upload(&scene).await;
    let spec = |recording: &str| job_spec(recording, &truth, 2000);
    while Instant::now() < until {
        let t = Instant::now();
        let job: Value = client
            .post(format!("{base}/v1/jobs"))
            .json(&spec(&recording))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        record(&lat, "POST job", t);
        let id = job["id"].as_str().unwrap().to_owned();
        let done = server.wait_finished(&id).await;
        assert_eq!(done["state"], "succeeded", "{done}");
        record(&lat, "job, queued to done", t);
        // A job and a delete of its recording at once: 202 + 409, or 422 + 204.
        let other = server.upload(&scene).await;
        let (post, delete) = tokio::join!(
            client
                .post(format!("{base}/v1/jobs"))
                .json(&spec(&other))
                .send(),
            client
                .delete(format!("{base}/v1/recordings/{other}"))
                .send()
        );
        let (post, delete) = (post.unwrap().status(), delete.unwrap().status());
        assert!(
            matches!((post.as_u16(), delete.as_u16()), (202, 409) | (422, 204)),
            "job vs delete: {post} {delete}"
        );
        if post == 202 {
            let jobs: Value = client
                .get(format!("{base}/v1/jobs?recording_id={other}&state=queued"))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            for j in jobs["items"].as_array().unwrap() {
                let id = j["id"].as_str().unwrap();
                client
                    .post(format!("{base}/v1/jobs/{id}/cancel"))
                    .send()
                    .await
                    .unwrap();
            }
        }
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[tokio::main(flavor = "multi_thread", worker_threads = 4)]
async fn main() {
    let secs: u64 = std::env::var("HEDPF_SOAK_SECS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(600);
    let dir = tempfile::tempdir().unwrap();
    let server = Arc::new(server::start(
        dir.path(),
        &[
            ("HEDPF_BODY_IDLE_TIMEOUT_SECS", "2"),
            ("HEDPF_WORKERS", "2"),
        ],
    ));
    let base = server.base.clone();
    let addr = server.addr();
    let until = Instant::now() + Duration::from_secs(secs);
    let lat: Latencies = Default::default();
    let stored: Stored = Default::default();
    let server_errors = Arc::new(Mutex::new(0u64));
    let rss = Arc::new(Mutex::new(Vec::new()));
    eprintln!("soak: 8 uploaders and 2 job runners for {secs} s");

    let sampler = {
        let (server, rss) = (server.clone(), rss.clone());
        tokio::spawn(async move {
            let start = Instant::now();
            while Instant::now() < until {
                let mib = server.status("VmRSS") / 1024;
                rss.lock().unwrap().push((start.elapsed().as_secs(), mib));
                tokio::time::sleep(Duration::from_secs(5)).await;
            }
        })
    };
    let mut tasks = Vec::new();
    for who in 0..8 {
        tasks.push(tokio::spawn(uploader(
            who,
            server.clone(),
            addr.clone(),
            until,
            lat.clone(),
            stored.clone(),
            server_errors.clone(),
        )));
    }
    for _ in 0..2 {
        let (base, lat, server) = (base.clone(), lat.clone(), server.clone());
        tasks.push(tokio::spawn(async move {
            job_runner(base, until, lat, &server).await;
        }));
    }
    for t in tasks {
        t.await.expect("a soak task panicked");
    }
    sampler.await.unwrap();

    // Every frame stored is still the one uploaded.
    let client = reqwest::Client::new();
    let stored = stored.lock().unwrap().clone();
    let mut mismatched = 0;
    for (id, index, want) in &stored {
        let got = client
            .get(format!("{base}/v1/recordings/{id}/frames/{index}"))
            .send()
            .await
            .unwrap()
            .bytes()
            .await
            .unwrap();
        if &sha(&got) != want {
            mismatched += 1;
        }
    }

    println!("| request | count | p50 ms | p99 ms | max ms |");
    println!("|---|---|---|---|---|");
    for (kind, v) in lat.lock().unwrap().iter_mut() {
        v.sort_by(f64::total_cmp);
        println!(
            "| {kind} | {} | {:.1} | {:.1} | {:.1} |",
            v.len(),
            percentile(v, 0.5),
            percentile(v, 0.99),
            v.last().copied().unwrap_or(f64::NAN)
        );
    }
    let rss = rss.lock().unwrap();
    let line: Vec<String> = rss
        .iter()
        .step_by((rss.len() / 12).max(1))
        .map(|(t, m)| format!("{t} s: {m}"))
        .collect();
    println!("\nRSS (MiB) over time: {}", line.join(", "));
    println!(
        "RSS min {} MiB, max {} MiB",
        rss.iter().map(|r| r.1).min().unwrap_or(0),
        rss.iter().map(|r| r.1).max().unwrap_or(0)
    );
    println!(
        "server errors (5xx): {}; frames checked against their sha256: {}, mismatched: {mismatched}",
        server_errors.lock().unwrap(),
        stored.len()
    );
    assert_eq!(mismatched, 0, "stored frames changed");
    assert_eq!(*server_errors.lock().unwrap(), 0, "the server answered 5xx");
}
