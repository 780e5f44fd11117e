//! Edge models where they are kept: the shipped ones' manifests, the folder hedpf
//! provisions `hed-bsds` into, a [`Registry`] that finds a model by name and builds its
//! ONNX Runtime session once. The `edges` stage gets from here a manifest and a model's
//! bytes, and never reads the disk itself.

pub mod hed_bsds;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use serde::Serialize;

use crate::edges::{EdgeError, EdgeModel, Manifest, OnnxEdgeModel};

/// Reads and checks the manifest at `path`; returns it with its model file's path.
pub fn load_manifest(path: &Path) -> Result<(Manifest, PathBuf), EdgeError> {
    let err = |reason: String| EdgeError::Manifest {
        path: path.to_owned(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let manifest = Manifest::parse(&text).map_err(err)?;
    let model_path = path.parent().unwrap_or(Path::new(".")).join(&manifest.file);
    Ok((manifest, model_path))
}

/// The model of the manifest at `manifest_path`, its session with `threads` threads, on
/// the process's ONNX Runtime (found, or fetched, on first use).
pub fn load(manifest_path: &Path, threads: usize) -> Result<OnnxEdgeModel, EdgeError> {
    let (manifest, model_path) = load_manifest(manifest_path)?;
    let bytes = std::fs::read(&model_path).map_err(|e| EdgeError::Model {
        model: manifest.name.clone(),
        reason: format!("{}: {e}", model_path.display()),
    })?;
    let runtime = crate::onnxruntime::init().map_err(EdgeError::Runtime)?;
    OnnxEdgeModel::new(
        manifest,
        &bytes,
        &runtime.environment,
        threads,
        cuda_use(runtime),
    )
    .map_err(|e| match e {
        EdgeError::Model { model, reason } => EdgeError::Model {
            model,
            reason: format!("{}: {reason}", model_path.display()),
        },
        e => e,
    })
}

/// How sessions on `runtime` use CUDA: not where it runs on the CPU, as a condition where
/// `edges.provider` is "cuda", else where CUDA takes the model.
fn cuda_use(runtime: &crate::onnxruntime::Runtime) -> crate::edges::Cuda {
    use crate::edges::Cuda;
    use crate::onnxruntime::Provider;
    match (runtime.cuda, runtime.requested) {
        (false, _) => Cuda::No,
        (true, Provider::Cuda) => Cuda::Required,
        (true, _) => Cuda::Preferred,
    }
}

/// The built-in model's manifest and file, shipped in `models/`.
pub fn builtin_manifest_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/builtin-edges.json")
}

/// The distilled student's manifest and file, shipped in `models/`.
pub fn student_manifest_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/hed-student.json")
}

/// The models hedpf provisions itself (fetched, checked and converted on first use or by
/// `hedpf setup --edge-model NAME`), beside `builtin` and those registered by manifest.
pub const PROVISIONED: [&str; 2] = [
    crate::edges::hed_bsds::NAME,
    crate::edges::hed_bsds::TRUNCATED,
];

/// The git-ignored folder provisioned models are kept in, one subfolder per model.
pub fn default_cache_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".edge-models")
}

/// What `GET /v1/edge-models` says of a model.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct ModelInfo {
    pub name: String,
    /// Its file is here, so a job can use it without fetching anything.
    pub ready: bool,
    /// hedpf fetches and converts it itself when a job or `hedpf setup` first needs it.
    pub provisioned: bool,
    pub manifest: Manifest,
}

/// Models by name; each ONNX session is built once, on first use, and shared.
pub struct Registry {
    manifests: Mutex<HashMap<String, PathBuf>>,
    cache: PathBuf,
    loaded: Mutex<HashMap<String, Arc<dyn EdgeModel>>>,
    threads: usize,
}

impl Registry {
    /// The built-in model plus `extra` manifests; provisioned models in the default cache;
    /// `threads` per ONNX session.
    pub fn new(extra: &[PathBuf], threads: usize) -> Result<Self, EdgeError> {
        Self::with_cache(extra, default_cache_dir(), threads)
    }

    /// As [`Registry::new`], with provisioned models kept in `cache`.
    pub fn with_cache(
        extra: &[PathBuf],
        cache: PathBuf,
        threads: usize,
    ) -> Result<Self, EdgeError> {
        let mut manifests = HashMap::new();
        for path in [builtin_manifest_path(), student_manifest_path()]
            .into_iter()
            .chain(extra.iter().cloned())
        {
            let (manifest, _) = load_manifest(&path)?;
            manifests.insert(manifest.name.clone(), path);
        }
        Ok(Self {
            manifests: Mutex::new(manifests),
            cache,
            loaded: Mutex::default(),
            threads,
        })
    }

    fn registered(&self) -> HashMap<String, PathBuf> {
        self.manifests
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    pub fn names(&self) -> Vec<String> {
        let mut names: Vec<String> = self.registered().into_keys().collect();
        names.extend(PROVISIONED.iter().map(|n| n.to_string()));
        names.sort();
        names.dedup();
        names
    }

    pub fn contains(&self, name: &str) -> bool {
        PROVISIONED.contains(&name) || self.registered().contains_key(name)
    }

    /// The folder the provisioned models live in: both HED variants, with the weights
    /// they are made from.
    pub fn provisioned_dir(&self) -> PathBuf {
        self.cache.join(crate::edges::hed_bsds::NAME)
    }

    /// Every model with its manifest and whether it can run without fetching anything.
    pub fn list(&self) -> Vec<ModelInfo> {
        let registered = self.registered();
        self.names()
            .into_iter()
            .filter_map(|name| {
                let provisioned = PROVISIONED.contains(&name.as_str());
                let (manifest, ready) = match registered.get(&name) {
                    Some(path) => {
                        let (manifest, file) = load_manifest(path).ok()?;
                        (manifest, file.is_file())
                    }
                    None => (
                        crate::edges::hed_bsds::manifest(&name),
                        hed_bsds::is_ready(&self.provisioned_dir(), &name),
                    ),
                };
                Some(ModelInfo {
                    name,
                    ready,
                    provisioned,
                    manifest,
                })
            })
            .collect()
    }

    /// Makes a provisioned model ready (fetching and converting it if needed) and
    /// registers it; returns its manifest's path.
    pub fn provision(&self, name: &str) -> Result<PathBuf, EdgeError> {
        if !PROVISIONED.contains(&name) {
            return Err(EdgeError::Unknown(name.to_owned(), self.names().join(", ")));
        }
        let dir = self.provisioned_dir();
        let path = hed_bsds::provision(&dir, name, &crate::tools::ToolsConfig::current().python)
            .map_err(|reason| EdgeError::Unavailable {
                model: name.to_owned(),
                dir: dir.display().to_string(),
                reason,
            })?;
        self.manifests
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name.to_owned(), path.clone());
        Ok(path)
    }

    pub fn get(&self, name: &str) -> Result<Arc<dyn EdgeModel>, EdgeError> {
        let path = match self.registered().get(name) {
            Some(path) => path.clone(),
            None if PROVISIONED.contains(&name) => self.provision(name)?,
            None => return Err(EdgeError::Unknown(name.to_owned(), self.names().join(", "))),
        };
        let mut loaded = self
            .loaded
            .lock()
            .map_err(|_| EdgeError::Runtime("model cache poisoned".into()))?;
        if let Some(model) = loaded.get(name) {
            return Ok(model.clone());
        }
        let model: Arc<dyn EdgeModel> = Arc::new(load(&path, self.threads)?);
        loaded.insert(name.to_owned(), model.clone());
        Ok(model)
    }
}
