//! Finding or fetching the FFmpeg program that decodes video uploads.
//!
//! Looked for in `HEDPF_FFMPEG`, then beside the executable, then in the project's
//! git-ignored `.ffmpeg/` folder. When none has it, [`ensure`] fetches the pinned static
//! build that the `imageio-ffmpeg` wheel ships (FFmpeg 7.0.2, with FFV1, H.264, MJPEG …)
//! from the Python package index and checks its sha256, as ONNX Runtime is fetched. Only
//! when that fails too is an `ffmpeg` on the `PATH` used, with a warning: its version and
//! codecs are the machine's.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

use crate::wheel::PinnedFile;

/// The FFmpeg release this build is tested with.
pub const VERSION: &str = "7.0.2";
const PROGRAM_FILE: &str = "ffmpeg-7.0.2";
const PINNED: PinnedFile = PinnedFile {
    what: "FFmpeg 7.0.2 (the static build in imageio-ffmpeg 0.6.0)",
    requirement: "imageio-ffmpeg==0.6.0",
    pip_args: &["--platform", "manylinux2014_x86_64"],
    wheel_file: "imageio_ffmpeg-0.6.0-py3-none-manylinux2014_x86_64.whl",
    wheel_sha256: "c7e46fcec401dd990405049d2e2f475e2b397779df2519b544b8aab515195282",
    member: "imageio_ffmpeg/binaries/ffmpeg-linux-x86_64-v7.0.2",
    file_name: PROGRAM_FILE,
    file_sha256: "e7e7fb30477f717e6f55f9180a70386c62677ef8a4d4d1a5d948f4098aa3eb99",
    executable: true,
};

/// The project's folder for the fetched program.
pub fn project_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".ffmpeg")
}

/// The first program found, in lookup order, without fetching anything.
pub fn locate() -> Option<PathBuf> {
    if let Some(path) = &crate::tools::ToolsConfig::current().ffmpeg {
        return Some(path.clone());
    }
    crate::wheel::find_installed(&project_dir(), &[PROGRAM_FILE])
}

/// A found program is kept for the process; a failed fetch is tried again next time.
static FOUND: Mutex<Option<PathBuf>> = Mutex::new(None);

/// Finds the program, fetching it into `.ffmpeg/` when it is nowhere, else falling back
/// to `ffmpeg` on the `PATH`. The error says what to do.
pub fn ensure() -> Result<PathBuf, String> {
    let mut found = FOUND.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(path) = found.as_ref() {
        return Ok(path.clone());
    }
    let path = match locate() {
        Some(path) => path,
        None => match PINNED.fetch(&project_dir(), &crate::tools::ToolsConfig::current().python) {
            Ok(path) => path,
            Err(reason) if runs(Path::new("ffmpeg")) => {
                tracing::warn!(
                    "FFmpeg {VERSION} could not be fetched ({reason}); using the ffmpeg on the PATH"
                );
                PathBuf::from("ffmpeg")
            }
            Err(reason) => {
                return Err(format!(
                    "FFmpeg {VERSION} was not found (looked in HEDPF_FFMPEG, beside the executable, {} and the PATH) and could not be fetched: {reason}. \
                     Fix: run `hedpf setup` on a machine that reaches the Python package index, or set HEDPF_FFMPEG to an ffmpeg program",
                    project_dir().display()
                ));
            }
        },
    };
    *found = Some(path.clone());
    Ok(path)
}

/// Fetches the pinned program into `dir` (for `hedpf setup`).
pub fn fetch(dir: &Path) -> Result<PathBuf, String> {
    PINNED.fetch(dir, &crate::tools::ToolsConfig::current().python)
}

fn runs(program: &Path) -> bool {
    Command::new(program)
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success())
}
