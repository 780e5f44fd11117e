//! Frames from a tar archive read as it arrives: entries checked (names, count, unpacked
//! size) as they are met, decoded on a few threads while the rest is still being received,
//! ordered by natural file name. All or nothing: the first bad entry fails the archive.

use std::io::Read;
use std::path::{Component, Path};
use std::sync::{Mutex, mpsc};

use super::{IngestError, Label, decode, frame_from_bytes, natural_order};
use crate::config::Limits;
use crate::store::{FrameFiles, NewFrame};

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
    let (work_tx, work_rx) = mpsc::sync_channel::<(String, Vec<u8>)>(workers * 2);
    let work_rx = Mutex::new(work_rx);
    let (done_tx, done_rx) = mpsc::channel::<(String, Result<NewFrame, IngestError>)>();

    let read_result = std::thread::scope(|scope| {
        for _ in 0..workers {
            let done_tx = done_tx.clone();
            let work_rx = &work_rx;
            scope.spawn(move || {
                loop {
                    let job = work_rx.lock().map(|rx| rx.recv());
                    let Ok(Ok((name, bytes))) = job else { break };
                    let label = Label(Some(name.clone()));
                    let frame = decode::inspect(&bytes, label, limits)
                        .and_then(|info| frame_from_bytes(files, &bytes, info));
                    let failed = frame.is_err();
                    if done_tx.send((name, frame)).is_err() || failed {
                        break;
                    }
                }
            });
        }
        drop(done_tx);
        let result = feed_entries(entries, limits, &work_tx);
        drop(work_tx);
        result
    });

    let mut frames: Vec<(String, NewFrame)> = Vec::new();
    let mut first_error: Option<(String, IngestError)> = None;
    for (name, frame) in done_rx {
        match frame {
            Ok(frame) => frames.push((name, frame)),
            Err(e) => {
                let earlier = first_error
                    .as_ref()
                    .is_some_and(|(n, _)| natural_order::compare(n, &name).is_le());
                if !earlier {
                    first_error = Some((name, e));
                }
            }
        }
    }
    read_result?;
    if let Some((_, e)) = first_error {
        return Err(e);
    }
    if frames.is_empty() {
        return Err(IngestError::NoFrames);
    }
    frames.sort_by(|(a, _), (b, _)| natural_order::compare(a, b));
    Ok(frames.into_iter().map(|(_, f)| f).collect())
}

/// Walks the entries, enforcing the limits, and hands each regular file to the workers.
fn feed_entries<R: Read>(
    entries: tar::Entries<'_, R>,
    limits: &Limits,
    work_tx: &mpsc::SyncSender<(String, Vec<u8>)>,
) -> Result<(), IngestError> {
    let mut count = 0u64;
    let mut unpacked = 0u64;
    for entry in entries {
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
        // The header's size is a claim; reading proves it, so reserve only a bounded part.
        let mut bytes = Vec::with_capacity(size.min(64 << 20) as usize);
        entry
            .read_to_end(&mut bytes)
            .map_err(|e| IngestError::TarInvalid(format!("entry {name:?}: {e}")))?;
        if (bytes.len() as u64) < size {
            return Err(IngestError::TarInvalid(format!(
                "entry {name:?} is truncated"
            )));
        }
        if work_tx.send((name, bytes)).is_err() {
            // A worker stopped on a bad frame; its error is the one to report.
            return Ok(());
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
