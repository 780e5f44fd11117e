//! Admission: a spec checked against its recording, the edge models and the limits
//! (and, on POST, the first frame's edges), ready to run.

use std::sync::Arc;

use super::Queue;
use crate::edges::{EdgeError, EdgeModel};
use crate::ingest::{FolderSource, FrameError, Pin, RecordingInfo};
use crate::job::{Job, JobSpec, SpecError};
use crate::pipeline::{self, PipelineError};
use crate::store::{RecordingState, StoreError};

/// The refusal of a spec whose `recording_id` names no recording.
pub fn no_recording(id: &str) -> SpecError {
    SpecError {
        field: "recording_id".into(),
        reason: format!("no recording {id:?}"),
    }
}

/// Why a job refused to be prepared.
#[derive(Debug, thiserror::Error)]
pub enum Refusal {
    #[error(transparent)]
    Spec(#[from] SpecError),
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The job's edge model cannot be had here (see [`EdgeError::Unavailable`]).
    #[error("{0}")]
    EdgeModel(String),
    #[error("{0}")]
    Internal(String),
}

/// A job ready to run: validated against its recording, with its frames and model.
pub struct Prepared {
    pub job: Job,
    /// The frames, as local files: all of them for a run, the first for a preflight.
    pub source: FolderSource,
    pub model: Arc<dyn EdgeModel>,
    pub recording_id: String,
    /// Keeps the frames' local copies (of an object store's) while the job reads them.
    pub pin: Pin,
}

impl Queue {
    /// Validates `spec` against its recording, the edge models and the limits; with
    /// `preflight`, also checks the ROIs on the first frame's edges.
    pub async fn prepare(&self, spec: &JobSpec, preflight: bool) -> Result<Prepared, Refusal> {
        let result = self.check(spec, preflight).await;
        // A recording deleted while its job is checked: its frames vanish under the
        // checks, which then fail as reads, not as the spec. It reads as any recording
        // that is not there.
        if let Err(Refusal::Internal(_) | Refusal::Store(_)) = &result
            && let Some(id) = &spec.recording_id
            && matches!(
                self.store.recording(id).await,
                Err(StoreError::RecordingNotFound(_))
            )
        {
            return Err(no_recording(id).into());
        }
        result
    }

    pub(super) async fn check(&self, spec: &JobSpec, preflight: bool) -> Result<Prepared, Refusal> {
        let reject = |reason: String| SpecError {
            field: "recording_id".into(),
            reason,
        };
        let recording_id = spec
            .recording_id
            .clone()
            .ok_or_else(|| reject("required".into()))?;
        let rec = match self.store.recording(&recording_id).await {
            Ok(r) => r,
            Err(StoreError::RecordingNotFound(_)) => return Err(no_recording(&recording_id).into()),
            Err(e) => return Err(e.into()),
        };
        if rec.state() != RecordingState::Sealed {
            return Err(reject(format!(
                "recording {recording_id:?} is not sealed; seal it once all frames are uploaded"
            ))
            .into());
        }
        let recording = RecordingInfo {
            width: rec.width.unwrap_or(0) as u32,
            height: rec.height.unwrap_or(0) as u32,
            fps: rec.fps,
            frame_count: rec.frame_count as usize,
        };
        let job = Job::parse(
            spec,
            recording,
            |m| self.models.contains(m),
            &self.job_limits(),
        )?;
        let mut frames = self.store.frame_files(&recording_id).await?;
        let depth = frames.first().map_or(16, |f| f.bit_depth as u8);
        if preflight {
            // Only the first frame is read: an object store's others stay where they are.
            frames.truncate(1);
        }
        let wanted = frames
            .into_iter()
            .map(|f| (f.file, f.size as u64, f.sha256))
            .collect();
        let (paths, pin) = self
            .store
            .files()
            .local_copies(&recording_id, wanted)
            .await
            .map_err(StoreError::from)?;
        let mut source = FolderSource::from_files(paths, self.limits);
        if depth > 8 {
            source.bit_depth16 = depth;
        }
        let models = self.models.clone();
        let name = job.edge_model.clone();
        let checked = tokio::task::spawn_blocking(move || {
            let model = models.get(&name)?;
            if preflight {
                pipeline::preflight(&job, &source, model.as_ref())?;
            }
            Ok::<_, PipelineError>((job, source, model))
        })
        .await
        .map_err(|e| Refusal::Internal(e.to_string()))?;
        match checked {
            Ok((job, source, model)) => Ok(Prepared {
                job,
                source,
                model,
                recording_id,
                pin,
            }),
            Err(PipelineError::Roi { index, message }) => Err(SpecError {
                field: format!("rois[{index}]"),
                reason: message,
            }
            .into()),
            Err(PipelineError::Frame(FrameError::Undecodable { index, reason })) => {
                Err(SpecError {
                    field: "recording_id".into(),
                    reason: format!("frame {index} cannot be decoded: {reason}"),
                }
                .into())
            }
            Err(PipelineError::Edges(e @ EdgeError::Unavailable { .. })) => {
                Err(Refusal::EdgeModel(e.to_string()))
            }
            Err(e) => Err(Refusal::Internal(e.to_string())),
        }
    }
}
