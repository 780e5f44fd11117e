//! What the backends do alike around their SQL: the checks on a batch of frames before it
//! is indexed, moving its files into place, merging source warnings, and the answers to
//! an idempotent retry and to a seal over a gap.

use super::{JobStore, NewRecording, RecordingRow, SourceWarning, StoreError};
use crate::ingest::{FrameFiles, NewFrame};

/// A frame's index row, once its file is in place.
pub(super) struct PlacedFrame {
    pub index: u64,
    pub sha256: String,
    pub size: u64,
    pub bit_depth: u8,
    pub format: &'static str,
    /// Its file: relative to the frames folder, or its object key.
    pub relative: String,
}

/// The shape every frame of `rec` has (its stored one, or for a recording without
/// frames the first of `frames`, which is not empty), checked against each of `frames`.
pub(super) fn batch_shape(
    rec: &RecordingRow,
    frames: &[(u64, NewFrame)],
) -> Result<(i64, i64, i64), StoreError> {
    let of = |f: &NewFrame| (f.width as i64, f.height as i64, f.channels as i64);
    let shape = match (rec.width, rec.height, rec.channels) {
        (Some(w), Some(h), Some(c)) => (w, h, c),
        _ => of(&frames[0].1),
    };
    for (index, f) in frames {
        if of(f) != shape {
            return Err(StoreError::SizeMismatch {
                index: *index,
                expected: describe(shape),
                got: describe(of(f)),
            });
        }
    }
    Ok(shape)
}

/// A frame shape as people read it.
fn describe((width, height, channels): (i64, i64, i64)) -> String {
    format!("{width}×{height}, {channels} channel(s)")
}

/// Moves (or uploads) each frame's temporary file to its place, durably. Every file
/// placed is added to `placed` (also on failure), so that the caller can remove them
/// with [`FrameFiles::remove_files`] if it does not commit.
pub(super) async fn place_files(
    files: &FrameFiles,
    recording: &str,
    frames: Vec<(u64, NewFrame)>,
    placed: &mut Vec<String>,
) -> Result<Vec<PlacedFrame>, StoreError> {
    let mut rows = Vec::with_capacity(frames.len());
    let mut items = Vec::with_capacity(frames.len());
    for (index, f) in frames {
        let relative = files.file_name(recording, index, f.format);
        items.push((f.temp, relative.clone()));
        rows.push(PlacedFrame {
            index,
            sha256: f.sha256,
            size: f.size,
            bit_depth: f.bit_depth,
            format: f.format,
            relative,
        });
    }
    files.place(items, placed).await?;
    Ok(rows)
}

/// Removes every file (or object) that none of `referenced` (every frame row's file)
/// names, and says so when there were some: for the process that owns the data dir.
/// Returns how many were removed.
pub(super) async fn remove_orphans(
    files: &FrameFiles,
    referenced: Vec<(String,)>,
) -> anyhow::Result<u64> {
    if !files.is_owner() {
        return Ok(0);
    }
    let referenced = referenced.into_iter().map(|(f,)| f).collect();
    let removed = files.remove_unreferenced_files(referenced).await?;
    if removed > 0 {
        tracing::warn!(
            "removed {removed} frame file(s) that no committed frame references (left by a process that stopped mid-upload)"
        );
    }
    Ok(removed)
}

/// Job `id` of `jobs`, if it has succeeded (its results exist only then).
pub(super) async fn succeeded_job(
    jobs: &(impl JobStore + ?Sized),
    id: &str,
) -> Result<super::JobRow, StoreError> {
    let job = jobs.job(id).await?;
    if job.state() != super::JobState::Succeeded {
        return Err(StoreError::JobNotFinished {
            id: id.to_owned(),
            state: job.state().as_str(),
        });
    }
    Ok(job)
}

/// `rec`'s warnings with those of `new` that it lacks, as the stored JSON; `None` when
/// nothing is new.
pub(super) fn merged_warnings(rec: &RecordingRow, new: &[SourceWarning]) -> Option<String> {
    let mut all = rec.warnings();
    let before = all.len();
    for w in new {
        if !all.contains(w) {
            all.push(w.clone());
        }
    }
    (all.len() > before).then(|| serde_json::to_string(&all).expect("warnings serialise"))
}

/// The answer to a create whose idempotency key made `first`: `first` again when the
/// request is the same, else the key's reuse.
pub(super) fn same_recording_again(
    first: RecordingRow,
    new: &NewRecording,
    key: String,
) -> Result<(RecordingRow, bool), StoreError> {
    if (&first.name, first.fps, first.pixel_size_mm, &first.notes)
        != (&new.name, new.fps, new.pixel_size_mm, &new.notes)
    {
        return Err(StoreError::IdempotencyKeyReused {
            key,
            first: format!("recording {}", first.id),
        });
    }
    Ok((first, false))
}

/// The answer to a create whose idempotency key made job `first`: `first` again when the
/// request is the same, else the key's reuse.
pub(super) fn same_job_again(
    first: super::JobRow,
    new: &super::NewJob,
    key: String,
) -> Result<(super::JobRow, bool), StoreError> {
    if first.spec != new.spec || first.recording_id != new.recording_id {
        return Err(StoreError::IdempotencyKeyReused {
            key,
            first: format!("job {}", first.id),
        });
    }
    Ok((first, false))
}

/// Why a recording with `count` frames up to index `max` cannot be sealed:
/// `first_gap` is the first index after a stored frame that is missing, and `has_zero`
/// whether frame 0 is stored.
pub(super) fn frames_missing(count: i64, max: i64, has_zero: bool, first_gap: i64) -> StoreError {
    StoreError::FramesMissing {
        count: count as u64,
        max_index: max as u64,
        first_missing: if has_zero { first_gap as u64 } else { 0 },
    }
}
