//! Streams a request body to a temporary file, hashing as it goes, so that no upload is
//! ever held in memory whole. The writing happens on the blocking pool; the async side
//! only moves chunks.

use bytes::Bytes;
use futures_util::{Stream, StreamExt};

use super::IngestError;
use super::{FrameFiles, TempFile};

/// Writes `body` to a new temporary file; fails with `PayloadTooLarge` past `limit` bytes.
/// The stream's own errors arrive already classified by the caller, who knows what they
/// mean (a multipart limit, a dropped connection) and is returned as they are.
pub async fn spool<S>(body: S, files: &FrameFiles, limit: u64) -> Result<TempFile, IngestError>
where
    S: Stream<Item = Result<Bytes, IngestError>>,
{
    let mut temp = files.temp_file()?;
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Bytes>(32);
    let writer = tokio::task::spawn_blocking(move || -> std::io::Result<TempFile> {
        while let Some(chunk) = rx.blocking_recv() {
            temp.write_all(&chunk)?;
        }
        Ok(temp)
    });

    let mut received = 0u64;
    let mut body = std::pin::pin!(body);
    let mut failure = None;
    while let Some(chunk) = body.next().await {
        let chunk = match chunk {
            Ok(chunk) => chunk,
            Err(e) => {
                failure = Some(e);
                break;
            }
        };
        received += chunk.len() as u64;
        if received > limit {
            failure = Some(IngestError::PayloadTooLarge { limit });
            break;
        }
        if tx.send(chunk).await.is_err() {
            break; // the writer failed; its error is reported below
        }
    }
    drop(tx);
    let temp = writer.await.map_err(std::io::Error::other)??;
    match failure {
        Some(e) => Err(e),
        None => Ok(temp),
    }
}

/// A request body that broke off (the client went away or sent a malformed stream).
pub fn broken_body(e: impl std::fmt::Display) -> IngestError {
    IngestError::Io(std::io::Error::other(format!(
        "the request body broke off: {e}"
    )))
}

/// A blocking reader over `body` for parsing while it arrives (call from async context,
/// read on the blocking pool). Past `limit` bytes the read fails and the returned flag is
/// set, so the caller can answer 413 rather than "truncated".
pub fn limited_reader<S, E>(
    body: S,
    limit: u64,
) -> (
    impl std::io::Read + Send + 'static,
    std::sync::Arc<std::sync::atomic::AtomicBool>,
)
where
    S: Stream<Item = Result<Bytes, E>> + Send + 'static,
    E: std::fmt::Display,
{
    use std::sync::atomic::{AtomicBool, Ordering};
    let exceeded = std::sync::Arc::new(AtomicBool::new(false));
    let flag = exceeded.clone();
    let mut received = 0u64;
    let stream = Box::pin(body).map(move |chunk| {
        let chunk = chunk.map_err(|e| std::io::Error::other(e.to_string()))?;
        received += chunk.len() as u64;
        if received > limit {
            flag.store(true, Ordering::SeqCst);
            return Err(std::io::Error::other("request body over the limit"));
        }
        Ok(chunk)
    });
    let reader = tokio_util::io::SyncIoBridge::new(tokio_util::io::StreamReader::new(stream));
    (reader, exceeded)
}
