//! Frames from a tar archive read as it arrives: entries checked (names, count, unpacked
//! size) as they are met, each streamed to its own temporary file (never held in memory
//! whole) and decoded on a few threads while the rest is still being received, ordered by
//! natural file name. All or nothing: the first bad entry in the archive fails it, and
//! reading stops there.

use std::io::Read;
use std::path::{Component, Path};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, mpsc};

use super::Limits;
use super::{FrameFiles, NewFrame, TempFile};
use super::{IngestError, Label, natural_order};

/// One regular file of the archive, spooled: its place in the archive, name and bytes.
struct Spooled {
    index: usize,
    name: String,
    temp: TempFile,
}

/// Reads every regular file in the archive as a frame, in natural name order.
pub fn read_frames<R: Read>(
    reader: R,
    files: &FrameFiles,
    limits: &Limits,
) -> Result<Vec<NewFrame>, IngestError> {
    let mut archive = tar::Archive::new(std::io::BufReader::with_capacity(1 << 20, reader));
    let entries = archive
        .entries()
        .map_err(|e| IngestError::TarInvalid(e.to_string()))?;

    let workers = std::thread::available_parallelism().map_or(2, |n| n.get().min(4));
    let (work_tx, work_rx) = mpsc::sync_channel::<Spooled>(workers * 2);
    let work_rx = Mutex::new(work_rx);
    let (done_tx, done_rx) = mpsc::channel::<(usize, String, Result<NewFrame, IngestError>)>();
    // The archive index of the earliest failure so far (usize::MAX: none). The reader
    // stops at its next entry once one is set; the workers keep draining the queue (so the
    // reader never waits on a full queue that nobody empties) and skip only entries after
    // that index. An entry is skipped only if an earlier one failed, so the earliest bad
    // entry is always decoded and reported, whichever worker finishes first.
    let first_failure = AtomicUsize::new(usize::MAX);

    let read_result = std::thread::scope(|scope| {
        let mut handles = Vec::with_capacity(workers);
        for _ in 0..workers {
            let done_tx = done_tx.clone();
            let (work_rx, first_failure) = (&work_rx, &first_failure);
            handles.push(scope.spawn(move || {
                loop {
                    let job = work_rx.lock().map(|rx| rx.recv());
                    let Ok(Ok(Spooled { index, name, temp })) = job else {
                        break;
                    };
                    if index > first_failure.load(Ordering::SeqCst) {
                        continue; // after a bad entry: dropped, its file removed
                    }
                    let frame = super::frame_from_temp(temp, Label(Some(name.clone())), limits);
                    if frame.is_err() {
                        first_failure.fetch_min(index, Ordering::SeqCst);
                    }
                    if done_tx.send((index, name, frame)).is_err() {
                        break;
                    }
                }
            }));
        }
        drop(done_tx);
        let result = feed_entries(entries, files, limits, &work_tx, &first_failure);
        drop(work_tx);
        // Joined, not left to the scope: the scope returns once each closure has
        // returned, while the thread may still be freeing its own state (its handle on
        // the scope, its thread-locals). A join waits for the thread to end, so nothing
        // of a read outlives it.
        for handle in handles {
            if let Err(panic) = handle.join() {
                std::panic::resume_unwind(panic);
            }
        }
        result
    });

    let mut frames: Vec<(String, NewFrame)> = Vec::new();
    let mut first_error: Option<(usize, IngestError)> = None;
    for (index, name, frame) in done_rx {
        match frame {
            Ok(frame) => frames.push((name, frame)),
            Err(e) => {
                if first_error.as_ref().is_none_or(|(i, _)| index < *i) {
                    first_error = Some((index, e));
                }
            }
        }
    }
    // The reader's own failure is at the entry it was reading, after every entry it
    // queued; a frame that failed before it is the first bad entry.
    match (read_result, first_error) {
        (_, Some((_, e))) | (Err(e), None) => return Err(e),
        (Ok(()), None) => {}
    }
    if frames.is_empty() {
        return Err(IngestError::NoFrames);
    }
    frames.sort_by(|(a, _), (b, _)| natural_order::compare(a, b));
    Ok(frames.into_iter().map(|(_, f)| f).collect())
}

/// Walks the entries, enforcing the limits, and hands each regular file to the workers,
/// spooled to a temporary file; stops at the first entry after a worker failed.
fn feed_entries<R: Read>(
    entries: tar::Entries<'_, R>,
    files: &FrameFiles,
    limits: &Limits,
    work_tx: &mpsc::SyncSender<Spooled>,
    first_failure: &AtomicUsize,
) -> Result<(), IngestError> {
    let mut count = 0u64;
    let mut unpacked = 0u64;
    for (index, entry) in entries.enumerate() {
        if first_failure.load(Ordering::SeqCst) != usize::MAX {
            return Ok(()); // a worker's error is the one to report
        }
        let mut entry = entry.map_err(|e| IngestError::TarInvalid(e.to_string()))?;
        count += 1;
        if count > limits.max_tar_entries {
            return Err(IngestError::TooManyEntries {
                limit: limits.max_tar_entries,
            });
        }
        let name = entry_name(&entry)?;
        match entry.header().entry_type() {
            tar::EntryType::Regular | tar::EntryType::Continuous => {}
            tar::EntryType::Directory | tar::EntryType::XGlobalHeader | tar::EntryType::XHeader => {
                continue;
            }
            _ => {
                return Err(IngestError::TarEntryRejected(
                    name,
                    "only regular files and directories may appear in a frame archive",
                ));
            }
        }
        let size = entry.size();
        unpacked = unpacked.saturating_add(size);
        if unpacked > limits.max_unpacked_bytes {
            return Err(IngestError::UnpackedTooLarge {
                limit: limits.max_unpacked_bytes,
            });
        }
        let mut temp = files.temp_file()?;
        let copied = std::io::copy(&mut entry, &mut temp)
            .map_err(|e| IngestError::TarInvalid(format!("entry {name:?}: {e}")))?;
        if copied < size {
            return Err(IngestError::TarInvalid(format!(
                "entry {name:?} is truncated"
            )));
        }
        if work_tx.send(Spooled { index, name, temp }).is_err() {
            return Ok(()); // no worker is left; theirs are the errors to report
        }
    }
    Ok(())
}

/// The entry's path as text, rejecting absolute paths and `..` components.
fn entry_name<R: Read>(entry: &tar::Entry<'_, R>) -> Result<String, IngestError> {
    let raw = entry.path_bytes();
    let name = String::from_utf8_lossy(&raw).into_owned();
    if name.starts_with('/') || name.starts_with('\\') {
        return Err(IngestError::TarEntryRejected(
            name,
            "absolute paths are not allowed",
        ));
    }
    let path = Path::new(&name);
    for component in path.components() {
        match component {
            Component::ParentDir => {
                return Err(IngestError::TarEntryRejected(
                    name,
                    "paths may not contain '..'",
                ));
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(IngestError::TarEntryRejected(
                    name,
                    "absolute paths are not allowed",
                ));
            }
            _ => {}
        }
    }
    if name.split(['/', '\\']).any(|part| part == "..") {
        return Err(IngestError::TarEntryRejected(
            name,
            "paths may not contain '..'",
        ));
    }
    Ok(name)
}
