//! Hostile but honest clients against the real `hedpf serve` binary (a child process, so
//! that its threads and memory can be read from `/proc`): a tar with more bad frames than
//! decode workers, a job admitted while its recording is deleted, bodies far larger than
//! memory should hold, clients that stall, a crash between moving files and committing
//! them, and the small things (paging bounds, the bearer scheme's case, malformed JSON,
//! a host name to bind).

#[path = "common/server.rs"]
mod server;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::time::{Duration, Instant};

use hedpf::synth::{Scene, Square};
use reqwest::StatusCode;
use serde_json::{Value, json};
use server::{Server, job_spec, png8, start, start_on, tar_of};

async fn create_recording(server: &Server, fps: f64) -> String {
    server.create_recording("hostile", fps).await
}

async fn problem(response: reqwest::Response, status: StatusCode, code: &str) -> Value {
    assert_eq!(response.status(), status);
    let body: Value = response.json().await.unwrap();
    assert_eq!(body["code"], code, "{body}");
    body
}

/// Bytes that are no image (a seeded xorshift).
fn garbage(len: usize, seed: u64) -> Vec<u8> {
    let mut x = seed | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

fn files_under(dir: &Path) -> usize {
    match std::fs::read_dir(dir) {
        Ok(entries) => entries
            .map(|e| {
                let e = e.unwrap();
                if e.file_type().unwrap().is_dir() {
                    files_under(&e.path())
                } else {
                    1
                }
            })
            .sum(),
        Err(_) => 0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tar_with_more_bad_frames_than_decoders_is_refused_at_once_and_leaks_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path(), &[]);
    let id = create_recording(&server, 100.0).await;
    // One good frame, then more bad entries than there are decode workers (at most 4),
    // then ten good frames: before the fix every worker stopped at its bad entry and the
    // reader waited for ever on the full queue.
    let good: Vec<Vec<u8>> = (0..11).map(|i| png8(64, 48, i)).collect();
    let bad: Vec<Vec<u8>> = (0..6).map(|i| garbage(3000, i + 1)).collect();
    let bad_names: Vec<String> = (0..6).map(|i| format!("bad{i}.png")).collect();
    let good_names: Vec<String> = (0..11).map(|i| format!("good{i:02}.png")).collect();
    let mut entries: Vec<(&str, &[u8])> = vec![(&good_names[0], &good[0])];
    entries.extend(
        bad_names
            .iter()
            .map(String::as_str)
            .zip(bad.iter().map(Vec::as_slice)),
    );
    entries.extend(
        good_names[1..]
            .iter()
            .map(String::as_str)
            .zip(good[1..].iter().map(Vec::as_slice)),
    );
    let tar = tar_of(&entries);
    let mut marks = Vec::new();
    for round in 0..100 {
        let response = server
            .post_tar(&id, tar.clone())
            .timeout(Duration::from_secs(30))
            .send()
            .await
            .unwrap_or_else(|e| panic!("round {round}: no answer: {e}"));
        let body = problem(
            response,
            StatusCode::UNPROCESSABLE_ENTITY,
            "frame_undecodable",
        )
        .await;
        // The first bad entry in the archive, whichever worker failed first.
        assert!(
            body["detail"].as_str().unwrap().contains("\"bad0.png\""),
            "{body}"
        );
        assert_eq!(files_under(&dir.path().join("tmp")), 0, "round {round}");
        if round == 9 || round == 99 {
            marks.push((server.status("Threads"), server.status("VmRSS")));
        }
    }
    let ((threads_10, rss_10), (threads_100, rss_100)) = (marks[0], marks[1]);
    eprintln!(
        "after 10 rounds: {threads_10} threads, {rss_10} kB; after 100: {threads_100}, {rss_100} kB"
    );
    assert!(threads_100 <= threads_10 + 4, "threads grew: {marks:?}");
    assert!(rss_100 <= rss_10 + 32 * 1024, "memory grew: {marks:?}");
    let recording = server.json(&format!("/v1/recordings/{id}")).await;
    assert_eq!(recording["frame_count"], 0);
    assert_eq!(files_under(&dir.path().join("frames")), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_posted_while_its_recording_is_deleted_is_either_kept_or_never_made() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path(), &[]);
    let scene = Square {
        width: 120,
        height: 120,
        side: 60.0,
        frames: 40,
        ..Square::default()
    };
    let truth = scene.truth();
    let (mut kept, mut refused) = (0, 0);
    for round in 0..24 {
        let recording = server.upload(&scene).await;
        // Long enough to be running still when the delete lands.
        let spec = job_spec(&recording, &truth, 50000);
        let post = server
            .client
            .post(server.url("/v1/jobs"))
            .json(&spec)
            .send();
        let delete = server
            .client
            .delete(server.url(&format!("/v1/recordings/{recording}")))
            .send();
        // The delete leaves a little later on odd rounds, so both orders are met.
        let delete = async {
            if round % 2 == 1 {
                tokio::time::sleep(Duration::from_micros(300 * (round as u64 % 7))).await;
            }
            delete.await
        };
        let (post, delete) = tokio::join!(post, delete);
        let (post, delete) = (post.unwrap(), delete.unwrap());
        let (post_status, delete_status) = (post.status(), delete.status());
        let post: Value = post.json().await.unwrap();
        match (post_status, delete_status) {
            (StatusCode::ACCEPTED, StatusCode::CONFLICT) => {
                kept += 1;
                let job = post["id"].as_str().unwrap();
                // The job is there, and runs to its end (cancelled here, to be quick).
                server
                    .client
                    .post(server.url(&format!("/v1/jobs/{job}/cancel")))
                    .send()
                    .await
                    .unwrap();
                let job = server.wait_finished(job).await;
                assert!(
                    ["cancelled", "succeeded"].contains(&job["state"].as_str().unwrap()),
                    "{job}"
                );
            }
            // As for any spec naming a recording that is not there.
            (StatusCode::UNPROCESSABLE_ENTITY, StatusCode::NO_CONTENT) => {
                refused += 1;
                assert_eq!(post["code"], "invalid_job_spec", "{post}");
                assert_eq!(post["field"], "recording_id", "{post}");
            }
            other => panic!("round {round}: POST and DELETE answered {other:?}: {post}"),
        }
    }
    eprintln!("{kept} jobs kept (delete refused), {refused} never made (delete first)");
    let ready = server.json("/readyz").await;
    assert_eq!(ready["database"], "ok", "{ready}");
}

/// A 16-bit RGB PNG of `side` × `side` (6 bytes a pixel decoded, a few KB encoded).
fn big_rgb16_png(side: u32) -> Vec<u8> {
    let image = image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_fn(side, side, |x, y| {
        image::Rgb([(x % 7) as u16, (y % 5) as u16, 3])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageRgb16(image)
        .write_to(&mut out, image::ImageFormat::Png)
        .unwrap();
    out.into_inner()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn memory_stays_within_the_decode_budget_whatever_the_body_size() {
    let dir = tempfile::tempdir().unwrap();
    const BUDGET_MIB: u64 = 220;
    let budget = (BUDGET_MIB << 20).to_string();
    let server = start(dir.path(), &[("HEDPF_MAX_DECODE_BYTES", &budget)]);
    let base = server.status("VmRSS");

    // A 200 MiB body that is no image, as one frame: spooled to disk, sniffed, refused.
    let id = create_recording(&server, 100.0).await;
    let response = server
        .put_frame(&id, 0, garbage(200 << 20, 9))
        .send()
        .await
        .unwrap();
    problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_undecodable",
    )
    .await;

    // The same inside a tar: the entry is streamed to a file, never read whole.
    let big = garbage(200 << 20, 10);
    let tar = tar_of(&[("huge.png", &big)]);
    drop(big);
    let response = server.post_tar(&id, tar).send().await.unwrap();
    problem(
        response,
        StatusCode::UNPROCESSABLE_ENTITY,
        "frame_undecodable",
    )
    .await;

    // Four valid 4096 × 4096 RGB16 frames (96 MiB each decoded) at once: the budget lets
    // two decode together, the others wait; all four are stored.
    let png = big_rgb16_png(4096);
    let mut uploads = Vec::new();
    for _ in 0..4 {
        let id = create_recording(&server, 100.0).await;
        let request = server.put_frame(&id, 0, png.clone());
        uploads.push(tokio::spawn(request.send()));
    }
    for upload in uploads {
        assert_eq!(upload.await.unwrap().unwrap().status(), StatusCode::CREATED);
    }

    let peak = server.status("VmHWM");
    let grew_mib = peak.saturating_sub(base) / 1024;
    eprintln!(
        "RSS at start {} MiB, peak {} MiB: +{grew_mib} MiB (budget {BUDGET_MIB} MiB)",
        base / 1024,
        peak / 1024
    );
    // The budget plus the spooling buffers, the tar reader's and the PNG encoder's
    // (without the budget, four decodes at once would add 4 × 96 MiB; reading the bodies
    // whole, 200 MiB each).
    assert!(grew_mib <= BUDGET_MIB + 64, "peak grew by {grew_mib} MiB");

    // A frame that needs more than the whole budget is refused, not waited for.
    let id = create_recording(&server, 100.0).await;
    let response = server
        .put_frame(&id, 0, big_rgb16_png(6200))
        .send()
        .await
        .unwrap();
    let body = problem(response, StatusCode::PAYLOAD_TOO_LARGE, "frame_too_large").await;
    assert!(
        body["detail"]
            .as_str()
            .unwrap()
            .contains("max_decode_bytes"),
        "{body}"
    );
}

/// Writes `writes` (bytes, then a pause) to the server while reading what it answers;
/// returns the answer (up to EOF or reset), how long after connecting its first byte came
/// (the close, when it sent nothing) and when the server closed.
fn exchange(addr: &str, writes: &[(&[u8], Duration)]) -> (String, Duration, Duration) {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let mut stream = TcpStream::connect(addr).unwrap();
    let mut reader = stream.try_clone().unwrap();
    reader
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let start = Instant::now();
    let done = Arc::new(AtomicBool::new(false));
    let seen = done.clone();
    let read = std::thread::spawn(move || {
        let (mut answer, mut first) = (Vec::new(), None);
        let mut buf = [0u8; 4096];
        loop {
            match reader.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    first.get_or_insert_with(|| start.elapsed());
                    answer.extend_from_slice(&buf[..n]);
                }
            }
        }
        seen.store(true, Ordering::SeqCst);
        let closed = start.elapsed();
        let first = first.unwrap_or(closed);
        (String::from_utf8_lossy(&answer).into_owned(), first, closed)
    });
    for (bytes, pause) in writes {
        // The server may have answered or closed already: then the rest is not sent.
        if done.load(Ordering::SeqCst) || stream.write_all(bytes).is_err() {
            break;
        }
        std::thread::sleep(*pause);
    }
    read.join().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_that_stall_are_cut_off() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(
        dir.path(),
        &[
            ("HEDPF_HEADER_TIMEOUT_SECS", "1"),
            ("HEDPF_BODY_IDLE_TIMEOUT_SECS", "1"),
            ("HEDPF_MIN_BODY_BYTES_PER_SEC", "1000"),
            ("HEDPF_BODY_RATE_WINDOW_SECS", "1"),
        ],
    );
    let id = create_recording(&server, 100.0).await;
    let addr = server.addr();
    let put_head = format!(
        "PUT /v1/recordings/{id}/frames/0 HTTP/1.1\r\nHost: x\r\nContent-Length: 100000\r\n\r\n"
    );
    let cases = tokio::task::spawn_blocking(move || {
        let addr = addr.as_str();
        let no = Duration::ZERO;
        // Connects and says nothing.
        let silent = exchange(addr, &[]);
        // Sends its head a byte every 300 ms.
        let head = b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n";
        let slow_head: Vec<(&[u8], Duration)> = head
            .chunks(1)
            .map(|c| (c, Duration::from_millis(300)))
            .collect();
        let slow_head = exchange(addr, &slow_head);
        // Sends a tenth of its body, then nothing.
        let part = vec![7u8; 10_000];
        let stalled = exchange(addr, &[(put_head.as_bytes(), no), (&part, no)]);
        // Sends 10 bytes every 200 ms: 50 bytes/s, never a pause of a second.
        let drip = [7u8; 10];
        let mut trickle: Vec<(&[u8], Duration)> = vec![(put_head.as_bytes(), no)];
        trickle.extend((0..40).map(|_| (&drip[..], Duration::from_millis(200))));
        let trickle = exchange(addr, &trickle);
        // A kept-alive connection that goes quiet after one request.
        let idle = exchange(addr, &[(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n", no)]);
        (silent, slow_head, stalled, trickle, idle)
    })
    .await
    .unwrap();
    let (silent, slow_head, stalled, trickle, idle) = cases;
    eprintln!(
        "closed after: silent {:?}, slow head {:?}, stalled body {:?}, trickle {:?}, idle {:?}",
        silent.2, slow_head.2, stalled.1, trickle.1, idle.2
    );
    let within = |d: Duration, low: f64, high: f64| {
        d >= Duration::from_secs_f64(low) && d <= Duration::from_secs_f64(high)
    };
    assert!(
        silent.0.is_empty() && within(silent.1, 0.9, 5.0),
        "{silent:?}"
    );
    assert!(
        !slow_head.0.contains("200 OK") && within(slow_head.1, 0.9, 5.0),
        "{slow_head:?}"
    );
    for (name, (answer, after, _)) in [("stalled", &stalled), ("trickle", &trickle)] {
        assert!(answer.starts_with("HTTP/1.1 408"), "{name}: {answer}");
        assert!(
            answer.contains("\"code\":\"request_timeout\""),
            "{name}: {answer}"
        );
        assert!(within(*after, 0.9, 6.0), "{name}: {after:?}");
    }
    assert!(
        idle.0.starts_with("HTTP/1.1 200") && within(idle.2, 0.9, 5.0),
        "{idle:?}"
    );
    // Nothing of the cut-off bodies was kept.
    assert_eq!(files_under(&dir.path().join("tmp")), 0);
    let recording = server.json(&format!("/v1/recordings/{id}")).await;
    assert_eq!(recording["frame_count"], 0);
    // And a client that keeps up is served as before.
    let response = server
        .put_frame(&id, 0, png8(64, 48, 1))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), StatusCode::CREATED);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn files_moved_into_place_by_an_upload_that_never_committed_are_removed_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let frames: Vec<Vec<u8>> = (0..12).map(|i| png8(64, 48, i)).collect();
    let names: Vec<String> = (0..12).map(|i| format!("{i:03}.png")).collect();
    let entries: Vec<(&str, &[u8])> = names
        .iter()
        .map(String::as_str)
        .zip(frames.iter().map(Vec::as_slice))
        .collect();
    let tar = tar_of(&entries);

    let mut server = start(dir.path(), &[("HEDPF_CRASH_AFTER_FRAME_RENAME", "1")]);
    let id = create_recording(&server, 100.0).await;
    let post = |server: &Server| server.post_tar(&id, tar.clone()).send();
    // The process aborts after the rename, before the commit: no answer comes.
    assert!(post(&server).await.is_err());
    let status = server.child.wait().unwrap();
    assert!(!status.success(), "{status}");
    let recording_dir = dir.path().join("frames").join(&id);
    assert_eq!(
        files_under(&recording_dir),
        12,
        "the crash left the moved files"
    );

    let server = start(dir.path(), &[]);
    assert_eq!(
        files_under(&dir.path().join("frames")),
        0,
        "orphans removed at start"
    );
    let recording = server.json(&format!("/v1/recordings/{id}")).await;
    assert_eq!(recording["frame_count"], 0);
    // The same upload now goes through, and every frame is the one sent.
    assert_eq!(post(&server).await.unwrap().status(), StatusCode::CREATED);
    for (i, png) in frames.iter().enumerate() {
        let got = server
            .client
            .get(server.url(&format!("/v1/recordings/{id}/frames/{i}")))
            .send()
            .await
            .unwrap()
            .bytes()
            .await
            .unwrap();
        assert_eq!(&got[..], &png[..], "frame {i}");
    }
    let ready = server.json("/readyz").await;
    assert_eq!(ready["database"], "ok", "{ready}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paging_past_i64_the_bearer_scheme_malformed_job_json_and_a_host_name_to_bind() {
    let dir = tempfile::tempdir().unwrap();
    let server = start_on("localhost:0", dir.path(), &[("HEDPF_API_KEYS", "k1")]);
    assert!(
        server.base.starts_with("http://127.0.0.1:"),
        "{}",
        server.base
    );
    let get = |path: &str, auth: &str| {
        server
            .client
            .get(server.url(path))
            .header("authorization", auth)
            .send()
    };
    for auth in ["Bearer k1", "bearer k1", "BEARER k1"] {
        assert_eq!(
            get("/v1/recordings", auth).await.unwrap().status(),
            StatusCode::OK,
            "{auth}"
        );
    }
    problem(
        get("/v1/recordings", "Basic k1").await.unwrap(),
        StatusCode::UNAUTHORIZED,
        "unauthorized",
    )
    .await;
    for path in [
        "/v1/recordings?offset=9223372036854775808",
        "/v1/jobs?offset=18446744073709551615",
        "/v1/recordings?limit=0",
    ] {
        problem(
            get(path, "Bearer k1").await.unwrap(),
            StatusCode::BAD_REQUEST,
            "invalid_query",
        )
        .await;
    }
    let page: Value = get("/v1/recordings?offset=9223372036854775807", "Bearer k1")
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(page["items"], json!([]), "{page}");
    let malformed = server
        .client
        .post(server.url("/v1/jobs"))
        .header("authorization", "Bearer k1")
        .header("content-type", "application/json")
        .body("{\"rois\": [")
        .send()
        .await
        .unwrap();
    let body = problem(malformed, StatusCode::BAD_REQUEST, "malformed_json").await;
    assert!(body.get("field").is_none(), "{body}");
}
