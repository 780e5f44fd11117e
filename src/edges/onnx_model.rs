//! An edge model executed by ONNX Runtime. One session per model, built once; a batch of
//! crops goes through it in one run.

use std::sync::Mutex;

use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;

use super::{ChannelOrder, CropBatch, EdgeBatch, EdgeError, EdgeModel, Manifest};

/// Whether a session registers CUDA's execution provider: not at all, where it can (on the
/// CPU, with a warning, where CUDA refuses the model), or as a condition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cuda {
    No,
    Preferred,
    Required,
}

pub struct OnnxEdgeModel {
    manifest: Manifest,
    session: Mutex<Session>,
}

impl OnnxEdgeModel {
    /// The model `manifest` describes, from its ONNX file's `bytes`, with a session of
    /// `threads` threads in `environment`, on CUDA as `cuda` says.
    pub fn new(
        manifest: Manifest,
        bytes: &[u8],
        environment: &Environment,
        threads: usize,
        cuda: Cuda,
    ) -> Result<Self, EdgeError> {
        let model_error = |e: ort::Error| EdgeError::Model {
            model: manifest.name.clone(),
            reason: e.to_string(),
        };
        let session = if cuda != Cuda::No {
            match Self::session(environment, bytes, threads, true) {
                Ok(session) => Ok(session),
                Err(e) if cuda == Cuda::Required => {
                    return Err(EdgeError::Runtime(format!(
                        "edges.provider is \"cuda\", but CUDA's execution provider refused the model {:?}: {e}",
                        manifest.name
                    )));
                }
                Err(e) => {
                    tracing::warn!(
                        "edge model {:?} runs on the CPU: CUDA's execution provider refused it: {e}",
                        manifest.name
                    );
                    Self::session(environment, bytes, threads, false)
                }
            }
        } else {
            Self::session(environment, bytes, threads, false)
        }
        .map_err(model_error)?;
        Ok(Self {
            manifest,
            session: Mutex::new(session),
        })
    }

    fn session(
        environment: &Environment,
        bytes: &[u8],
        threads: usize,
        cuda: bool,
    ) -> Result<Session, ort::Error> {
        let mut builder = Session::builder(environment)?
            .with_optimization_level(GraphOptimizationLevel::Level3)?
            .with_intra_threads(threads.max(1))?
            // Its threads sleep between runs instead of spinning: the trackers' threads
            // need the cores in between.
            .with_intra_op_spinning(false)?;
        if cuda {
            builder = builder
                .with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()])?;
        }
        builder.commit_from_memory(bytes)
    }

    /// The model's input tensor for a batch: scaled, mean-subtracted, channels replicated.
    fn input(&self, batch: &CropBatch) -> (Vec<i64>, Vec<f32>) {
        let m = &self.manifest;
        let plane = batch.height * batch.width;
        let channels = if m.channels == ChannelOrder::Gray {
            1
        } else {
            3
        };
        let mut data = Vec::with_capacity(batch.count * channels * plane);
        for i in 0..batch.count {
            let crop = batch.crop(i);
            for c in 0..channels {
                let mean = m.mean[c];
                data.extend(crop.iter().map(|p| p * m.scale - mean));
            }
        }
        (
            vec![
                batch.count as i64,
                channels as i64,
                batch.height as i64,
                batch.width as i64,
            ],
            data,
        )
    }
}

impl EdgeModel for OnnxEdgeModel {
    fn name(&self) -> &str {
        &self.manifest.name
    }

    fn crop_padding(&self) -> u32 {
        self.manifest.crop_padding
    }

    fn output_margin(&self) -> u32 {
        self.manifest.output_margin
    }

    fn edges(&self, batch: &CropBatch) -> Result<EdgeBatch, EdgeError> {
        let (shape, data) = self.input(batch);
        let model_err = |reason: String| EdgeError::Model {
            model: self.manifest.name.clone(),
            reason,
        };
        let tensor = TensorRef::from_array_view((shape, data.as_slice()))
            .map_err(|e| model_err(e.to_string()))?;
        let mut session = self
            .session
            .lock()
            .map_err(|_| model_err("session poisoned".into()))?;
        let outputs = session
            .run(ort::inputs![self.manifest.input.as_str() => tensor])
            .map_err(|e| model_err(e.to_string()))?;
        let value = outputs
            .get(self.manifest.output.as_str())
            .ok_or_else(|| model_err(format!("no output named {:?}", self.manifest.output)))?;
        let (out_shape, out) = value
            .try_extract_tensor::<f32>()
            .map_err(|e| model_err(e.to_string()))?;
        let dims: Vec<i64> = out_shape.iter().copied().collect();
        let margin = 2 * self.manifest.output_margin as usize;
        let (height, width) = (
            batch.height.saturating_sub(margin),
            batch.width.saturating_sub(margin),
        );
        let expected = [batch.count as i64, 1, height as i64, width as i64];
        if dims != expected {
            return Err(model_err(format!(
                "output shape {dims:?}, expected {expected:?}"
            )));
        }
        let pixels = if self.manifest.output_is_probability {
            out.to_vec()
        } else {
            out.iter().map(|z| 1.0 / (1.0 + (-z).exp())).collect()
        };
        Ok(CropBatch {
            count: batch.count,
            height,
            width,
            pixels,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    #[test]
    fn onnx_runtime_computes_what_the_plain_rust_reference_does() {
        let model = crate::models::load(&crate::models::builtin_manifest_path(), 1)
            .expect("builtin model loads");
        let (h, w, count) = (37, 53, 3);
        let s = Stream::new(42, 0);
        // Seeded random blocks plus noise: edges of every orientation and contrast.
        let pixels: Vec<f32> = (0..count * h * w)
            .map(|i| {
                let (c, y, x) = (i / (h * w), (i / w) % h, i % w);
                let block = s.uniform(((c * 100 + y / 9) * 100 + x / 11) as u64) * 255.0;
                (block + 8.0 * s.normal(1_000_000 + i as u64)).clamp(0.0, 255.0) as f32
            })
            .collect();
        let batch = CropBatch {
            count,
            height: h,
            width: w,
            pixels,
        };
        let got = model.edges(&batch).expect("inference runs");
        assert_eq!(
            (got.height, got.width),
            (h - 24, w - 24),
            "valid-mode output"
        );
        let mut worst = 0f32;
        for c in 0..count {
            let input: Vec<f32> = batch.crop(c).iter().map(|p| p / 255.0).collect();
            let want = super::super::builtin::reference(&input, h, w);
            for (a, b) in got.crop(c).iter().zip(&want) {
                worst = worst.max((a - b).abs());
            }
        }
        // f32 sums in a different order: a few ulps of values in [0, 1].
        assert!(worst < 1e-5, "largest difference {worst}");
    }
}
