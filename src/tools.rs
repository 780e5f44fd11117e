//! Where the outside programs and libraries are: ONNX Runtime, ffmpeg, the Python whose
//! pip fetches pinned wheels. The config's `[tools]` section (and its variables) says so;
//! the process keeps one answer, since a loaded runtime library is the process's.

use std::path::PathBuf;

use serde::Deserialize;

/// Where the outside programs and libraries hedpf uses are, when not where it looks by
/// itself (beside the executable, then the project's `.ort/` and `.ffmpeg/`, fetched there
/// when missing).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ToolsConfig {
    /// The ONNX Runtime shared library (`ORT_DYLIB_PATH`, the name `ort` itself reads).
    pub onnxruntime: Option<PathBuf>,
    /// The ffmpeg program that decodes and writes videos (`HEDPF_FFMPEG`).
    pub ffmpeg: Option<PathBuf>,
    /// The Python interpreter whose pip fetches the pinned wheels (`PYTHON`; default
    /// `python3`).
    pub python: String,
}

impl Default for ToolsConfig {
    fn default() -> Self {
        Self {
            onnxruntime: None,
            ffmpeg: None,
            python: "python3".into(),
        }
    }
}

/// The tools' places for this process, set once by [`ToolsConfig::install`].
static TOOLS: std::sync::OnceLock<ToolsConfig> = std::sync::OnceLock::new();

impl ToolsConfig {
    /// Makes these the process's tools (the server and the CLI do so from their config
    /// before anything loads ONNX Runtime or runs ffmpeg). The first call wins: the
    /// runtime library, once loaded, is the process's. Returns whether this call set them.
    pub fn install(self) -> bool {
        TOOLS.set(self).is_ok()
    }

    /// The process's tools: those installed, else the defaults and the environment's
    /// (for a program that uses the library without a config).
    pub fn current() -> &'static ToolsConfig {
        TOOLS.get_or_init(|| {
            let mut tools = ToolsConfig::default();
            tools.apply_env(|name| std::env::var(name).ok());
            tools
        })
    }

    /// Applies the tools' variables, read through `env`.
    pub fn apply_env(&mut self, env: impl Fn(&str) -> Option<String>) {
        let path = |name| env(name).filter(|v| !v.is_empty()).map(PathBuf::from);
        if let Some(p) = path("ORT_DYLIB_PATH") {
            self.onnxruntime = Some(p);
        }
        if let Some(p) = path("HEDPF_FFMPEG") {
            self.ffmpeg = Some(p);
        }
        if let Some(v) = env("PYTHON").filter(|v| !v.is_empty()) {
            self.python = v;
        }
    }
}
