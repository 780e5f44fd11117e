//! Frame bytes on disk. Every file is first written under `tmp/` and renamed into
//! `frames/` only when the database is about to reference it; [`FrameFiles::make_durable`]
//! puts the renamed files on stable storage (one `syncfs` for a whole batch on Linux)
//! before the transaction that indexes them commits.

use std::io::Write;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

/// A frame written to a temporary file and decoded once, ready to be committed.
pub struct NewFrame {
    pub temp: TempFile,
    pub sha256: String,
    pub size: u64,
    pub width: u32,
    pub height: u32,
    pub bit_depth: u8,
    pub channels: u8,
    /// `png`, `tiff`, `bmp` or `jpeg`; also the file extension.
    pub format: &'static str,
}

/// The file side of a data dir.
#[derive(Clone, Debug)]
pub struct FrameFiles {
    frames: PathBuf,
    tmp: PathBuf,
}

impl FrameFiles {
    /// Creates `frames/` and `tmp/`, removing what a crashed process left in `tmp/`.
    pub fn open(data_dir: &Path) -> std::io::Result<Self> {
        let frames = data_dir.join("frames");
        let tmp = data_dir.join("tmp");
        std::fs::create_dir_all(&frames)?;
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp)?;
        }
        std::fs::create_dir_all(&tmp)?;
        Ok(Self { frames, tmp })
    }

    /// A new empty temporary file, removed on drop unless persisted.
    pub fn temp_file(&self) -> std::io::Result<TempFile> {
        let path = self
            .tmp
            .join(format!("{}.part", uuid::Uuid::now_v7().simple()));
        let file = std::fs::File::create_new(&path)?;
        Ok(TempFile {
            path,
            file: Some(file),
            hasher: Sha256::new(),
            size: 0,
        })
    }

    /// Where frame `index` of `recording` with extension `ext` lives, relative to `frames/`.
    pub fn relative_path(recording: &str, index: u64, ext: &str) -> String {
        format!("{recording}/{index:08}.{ext}")
    }

    pub fn absolute(&self, relative: &str) -> PathBuf {
        self.frames.join(relative)
    }

    /// Moves a finished temporary file to its place in `frames/`.
    pub fn persist(&self, temp: TempFile, relative: &str) -> std::io::Result<PathBuf> {
        let target = self.absolute(relative);
        if let Some(parent) = target.parent() {
            std::fs::create_dir_all(parent)?;
        }
        temp.persist(&target)?;
        Ok(target)
    }

    /// Flushes `paths` (and their directory entries) to stable storage.
    pub fn make_durable(&self, paths: &[PathBuf]) -> std::io::Result<()> {
        if paths.is_empty() {
            return Ok(());
        }
        #[cfg(target_os = "linux")]
        {
            use std::os::fd::AsRawFd;
            let dir = std::fs::File::open(&self.frames)?;
            // SAFETY: syncfs takes any open descriptor on the filesystem and touches no memory.
            if unsafe { libc::syncfs(dir.as_raw_fd()) } == 0 {
                return Ok(());
            }
        }
        for path in paths {
            std::fs::File::open(path)?.sync_all()?;
        }
        let mut dirs: Vec<&Path> = paths.iter().filter_map(|p| p.parent()).collect();
        dirs.dedup();
        for dir in dirs {
            std::fs::File::open(dir)?.sync_all()?;
        }
        Ok(())
    }

    /// Removes the files under `frames/` whose path relative to it is not in `keep`,
    /// and folders left empty. Returns how many files were removed.
    pub fn remove_unreferenced(
        &self,
        keep: &std::collections::HashSet<String>,
    ) -> std::io::Result<u64> {
        let mut removed = 0;
        for dir in std::fs::read_dir(&self.frames)? {
            let dir = dir?;
            let recording = dir.file_name().to_string_lossy().into_owned();
            if !dir.file_type()?.is_dir() {
                std::fs::remove_file(dir.path())?;
                removed += 1;
                continue;
            }
            let mut left = 0;
            for file in std::fs::read_dir(dir.path())? {
                let file = file?;
                let relative = format!("{recording}/{}", file.file_name().to_string_lossy());
                if keep.contains(&relative) {
                    left += 1;
                } else if file.file_type()?.is_dir() {
                    std::fs::remove_dir_all(file.path())?;
                } else {
                    std::fs::remove_file(file.path())?;
                    removed += 1;
                }
            }
            if left == 0 {
                std::fs::remove_dir(dir.path())?;
            }
        }
        Ok(removed)
    }

    /// Removes every frame file of a recording.
    pub fn remove_recording(&self, recording: &str) -> std::io::Result<()> {
        let dir = self.frames.join(recording);
        match std::fs::remove_dir_all(&dir) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }
}

/// A file being written under `tmp/`, hashed as it is written.
pub struct TempFile {
    path: PathBuf,
    file: Option<std::fs::File>,
    hasher: Sha256,
    size: u64,
}

impl TempFile {
    /// Appends `bytes`, hashing them.
    pub fn write_all(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        let file = self
            .file
            .as_mut()
            .ok_or_else(|| std::io::Error::other("temporary file already finished"))?;
        file.write_all(bytes)?;
        self.hasher.update(bytes);
        self.size += bytes.len() as u64;
        Ok(())
    }

    pub fn size(&self) -> u64 {
        self.size
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Closes the file and returns the hex sha256 of everything written. Durability comes
    /// later, from [`FrameFiles::make_durable`], once per batch.
    pub fn finish(&mut self) -> std::io::Result<String> {
        if let Some(mut file) = self.file.take() {
            file.flush()?;
        }
        Ok(hex::encode(self.hasher.clone().finalize()))
    }

    fn persist(mut self, target: &Path) -> std::io::Result<()> {
        self.finish()?;
        std::fs::rename(&self.path, target)?;
        self.path = PathBuf::new();
        Ok(())
    }
}

impl Write for TempFile {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.write_all(bytes)?;
        Ok(bytes.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if !self.path.as_os_str().is_empty() {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}
