//! One file taken out of a pinned wheel on the Python package index: how the project
//! brings native programs and libraries (ONNX Runtime, FFmpeg) onto a machine that has
//! only Python and the registries. The machine's `pip` downloads the wheel; its sha256
//! and the unpacked file's are checked before the file is moved into place.

use std::path::{Path, PathBuf};
use std::process::Command;

use sha2::{Digest, Sha256};

/// A file inside a wheel, with the hashes that pin both.
pub struct PinnedFile {
    /// What it is, for messages ("ONNX Runtime 1.31.1").
    pub what: &'static str,
    /// `package==version`.
    pub requirement: &'static str,
    /// `pip download` options that pick the wheel (platform, Python, ABI).
    pub pip_args: &'static [&'static str],
    pub wheel_file: &'static str,
    pub wheel_sha256: &'static str,
    /// The file's path inside the wheel.
    pub member: &'static str,
    /// The name it gets in the target folder.
    pub file_name: &'static str,
    pub file_sha256: &'static str,
    /// Made executable once unpacked.
    pub executable: bool,
}

impl PinnedFile {
    /// Downloads the wheel with `python -m pip` into a scratch folder inside `dir`,
    /// checks it, unpacks the file into `dir` and removes the scratch folder, whatever
    /// happens. Returns the file's path.
    pub fn fetch(&self, dir: &Path, python: &str) -> Result<PathBuf, String> {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let work = dir.join(format!("fetch-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&work);
        std::fs::create_dir_all(&work).map_err(|e| e.to_string())?;
        let result = self.fetch_into(dir, &work, python);
        let _ = std::fs::remove_dir_all(&work);
        result
    }

    fn fetch_into(&self, dir: &Path, work: &Path, python: &str) -> Result<PathBuf, String> {
        tracing::info!("fetching {} from the Python package index", self.what);
        let output = Command::new(python)
            .args([
                "-m",
                "pip",
                "download",
                "--quiet",
                "--no-deps",
                "--only-binary=:all:",
            ])
            .args(self.pip_args)
            .arg(self.requirement)
            .arg("-d")
            .arg(work)
            .output()
            .map_err(|e| format!("cannot run `{python} -m pip`: {e}"))?;
        if !output.status.success() {
            return Err(format!(
                "pip download failed: {}",
                String::from_utf8_lossy(&output.stderr).trim()
            ));
        }
        let wheel = work.join(self.wheel_file);
        let actual =
            sha256_file(&wheel).map_err(|e| format!("reading {}: {e}", wheel.display()))?;
        if actual != self.wheel_sha256 {
            return Err(format!(
                "the downloaded wheel's sha256 is {actual}, expected {}",
                self.wheel_sha256
            ));
        }
        let unpacked = work.join(self.file_name);
        let script = "import sys, zipfile\nopen(sys.argv[3], 'wb').write(zipfile.ZipFile(sys.argv[1]).read(sys.argv[2]))";
        let status = Command::new(python)
            .args(["-c", script])
            .arg(&wheel)
            .arg(self.member)
            .arg(&unpacked)
            .status()
            .map_err(|e| format!("cannot run {python} to unpack the wheel: {e}"))?;
        if !status.success() {
            return Err("unpacking the wheel failed".into());
        }
        let actual = sha256_file(&unpacked).map_err(|e| e.to_string())?;
        if actual != self.file_sha256 {
            return Err(format!(
                "the unpacked file's sha256 is {actual}, expected {}",
                self.file_sha256
            ));
        }
        if self.executable {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&unpacked, std::fs::Permissions::from_mode(0o755))
                .map_err(|e| e.to_string())?;
        }
        let target = dir.join(self.file_name);
        std::fs::rename(&unpacked, &target).map_err(|e| e.to_string())?;
        Ok(target)
    }

    /// Whether `path` is this pinned file (by content).
    pub fn matches(&self, path: &Path) -> std::io::Result<Result<(), String>> {
        let actual = sha256_file(path)?;
        Ok(if actual == self.file_sha256 {
            Ok(())
        } else {
            Err(actual)
        })
    }
}

/// The first of `names` found beside the running executable, then in `project_dir`.
pub fn find_installed(project_dir: &Path, names: &[&str]) -> Option<PathBuf> {
    let beside_exe = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(Path::to_path_buf));
    beside_exe
        .into_iter()
        .chain([project_dir.to_path_buf()])
        .flat_map(|dir| names.iter().map(move |n| dir.join(n)))
        .find(|p| p.is_file())
}

pub fn sha256_file(path: &Path) -> std::io::Result<String> {
    let mut hasher = Sha256::new();
    std::io::copy(&mut std::fs::File::open(path)?, &mut hasher)?;
    Ok(hex::encode(hasher.finalize()))
}
