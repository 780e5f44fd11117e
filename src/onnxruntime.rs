//! Finding, fetching and loading the ONNX Runtime shared library that runs edge models.
//!
//! `ort` is built with `load-dynamic`, so the library is opened at run time. It is looked
//! for in `ORT_DYLIB_PATH`, then beside the executable, then in the project's git-ignored
//! `.ort/` folder. When none has it, [`ensure`] fetches the pinned `onnxruntime` wheel from
//! the Python package index with the machine's `pip`, checks its sha256, and unpacks the
//! library into `.ort/`, so the README's two commands need nothing installed by hand.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::wheel::PinnedFile;

/// The ONNX Runtime release this build is tested with.
pub const VERSION: &str = "1.31.1";
const LIBRARY_FILE: &str = "libonnxruntime.so.1.31.1";
const PINNED: PinnedFile = PinnedFile {
    what: "ONNX Runtime 1.31.1",
    requirement: "onnxruntime==1.31.1",
    pip_args: &[
        "--platform",
        "manylinux_2_28_x86_64",
        "--python-version",
        "3.11",
        "--implementation",
        "cp",
        "--abi",
        "cp311",
    ],
    wheel_file: "onnxruntime-1.31.1-cp311-cp311-manylinux_2_28_x86_64.whl",
    wheel_sha256: "5752bd508126ae7c49894d3b9d2e83f0c3d487319246d04c444b393308d7ad7f",
    member: "onnxruntime/capi/libonnxruntime.so.1.31.1",
    file_name: LIBRARY_FILE,
    file_sha256: "fc44112fbe06d7d689c57e11d3862031f64711007e4ee020f8eed5185fd2c1d3",
    executable: false,
};

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error(
        "ONNX Runtime {VERSION} was not found (looked in ORT_DYLIB_PATH, beside the executable, and {project}) \
         and could not be fetched: {reason}. Fix: run `hedpf setup` on a machine that reaches the Python package index, \
         or set ORT_DYLIB_PATH to a libonnxruntime.so {VERSION}"
    )]
    Unavailable { project: String, reason: String },
    #[error(
        "{path} is not the pinned ONNX Runtime {VERSION} (sha256 {actual}); delete it and run `hedpf setup`"
    )]
    Mismatch { path: PathBuf, actual: String },
    #[error(
        "ONNX Runtime at {path} failed to load: {reason}. Fix: set ORT_DYLIB_PATH to a working libonnxruntime.so {VERSION}"
    )]
    Load { path: PathBuf, reason: String },
}

/// The project's folder for the fetched library.
pub fn project_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".ort")
}

/// The first library found, in lookup order, without fetching anything.
pub fn locate() -> Option<PathBuf> {
    if let Some(path) = &crate::tools::ToolsConfig::current().onnxruntime {
        return Some(path.clone());
    }
    crate::wheel::find_installed(&project_dir(), &[LIBRARY_FILE, "libonnxruntime.so"])
}

/// Finds the library, fetching it into `.ort/` when it is nowhere.
pub fn ensure() -> Result<PathBuf, RuntimeError> {
    if let Some(path) = locate() {
        return Ok(path);
    }
    fetch(&project_dir())
}

/// Downloads the pinned wheel with pip and unpacks the library into `dir`.
pub fn fetch(dir: &Path) -> Result<PathBuf, RuntimeError> {
    fetch_with(dir, &crate::tools::ToolsConfig::current().python)
}

/// As [`fetch`], with the Python interpreter that runs pip named.
pub fn fetch_with(dir: &Path, python: &str) -> Result<PathBuf, RuntimeError> {
    PINNED
        .fetch(dir, python)
        .map_err(|reason| RuntimeError::Unavailable {
            project: dir.display().to_string(),
            reason,
        })
}

/// The loaded runtime, shared by every session of the process.
pub struct Runtime {
    pub path: PathBuf,
    pub environment: ort::environment::Environment,
}

static RUNTIME: OnceLock<Result<Runtime, String>> = OnceLock::new();

/// Finds (or fetches), verifies and loads ONNX Runtime once per process.
pub fn init() -> Result<&'static Runtime, String> {
    RUNTIME
        .get_or_init(|| load().map_err(|e| e.to_string()))
        .as_ref()
        .map_err(Clone::clone)
}

fn load() -> Result<Runtime, RuntimeError> {
    let path = ensure()?;
    // A library we fetched must be the pinned one; a user's ORT_DYLIB_PATH is their choice.
    if path.file_name().is_some_and(|n| n == LIBRARY_FILE) && path.starts_with(project_dir()) {
        let checked = PINNED.matches(&path).map_err(|e| RuntimeError::Load {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        if let Err(actual) = checked {
            return Err(RuntimeError::Mismatch { path, actual });
        }
    }
    let load_error = |reason: String| RuntimeError::Load {
        path: path.clone(),
        reason,
    };
    let environment = ort::init_from(&path)
        .map_err(|e| load_error(e.to_string()))?
        .with_name("hedpf")
        .build()
        .map_err(|e| load_error(e.to_string()))?;
    Ok(Runtime { path, environment })
}

/// ONNX Runtime's own build description, once loaded.
pub fn build_info() -> Option<String> {
    init().ok().map(|_| ort::info().to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unfetchable_library_is_an_error_that_names_the_fix() {
        let dir = tempfile::tempdir().unwrap();
        let err = fetch_with(dir.path(), "/nonexistent/python3")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("hedpf setup") && err.contains("ORT_DYLIB_PATH"),
            "{err}"
        );
        assert!(
            err.contains("/nonexistent/python3"),
            "the cause is named: {err}"
        );
        // Nothing half-fetched is left behind.
        assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
    }
}
