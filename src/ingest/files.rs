//! Frame bytes: on disk under `frames/` (the default), or in an object store. Every file
//! is first written under `tmp/` and moved into `frames/` (or uploaded) only when the
//! database is about to reference it; [`FrameFiles::make_durable`] puts moved files on
//! stable storage (one `syncfs` for a whole batch on Linux) before the transaction that
//! indexes them commits. Jobs read an object store's frames from local copies kept under
//! `cache/`, each checked against the index when it is fetched.

use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures_util::{StreamExt, TryStreamExt};
use sha2::{Digest, Sha256};

use crate::objects::{ObjectError, ObjectFrames};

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

/// Objects under an object store's prefix that no frame row names are removed only once
/// they are this old: another API process may be between uploading a batch and
/// committing its rows.
const OBJECT_ORPHAN_AGE: Duration = Duration::from_secs(3600);

/// The file side of a data dir, and the object store when frames are kept in one.
#[derive(Clone, Debug)]
pub struct FrameFiles {
    frames: PathBuf,
    tmp: PathBuf,
    cache: PathBuf,
    /// This process takes uploads into the data dir: it clears `tmp/` at start and
    /// removes the frame files no row references.
    owner: bool,
    objects: Option<ObjectFrames>,
    cache_bytes: u64,
    /// Recordings whose local copies a job of this process is reading, and how many.
    pinned: Pinned,
}

impl FrameFiles {
    /// Creates `frames/` and `tmp/`, removing what a crashed process left in `tmp/`: for
    /// the process that takes uploads into this data dir.
    pub fn open(data_dir: &Path) -> std::io::Result<Self> {
        let mut files = Self::attach(data_dir)?;
        if files.tmp.exists() {
            std::fs::remove_dir_all(&files.tmp)?;
        }
        std::fs::create_dir_all(&files.tmp)?;
        files.owner = true;
        Ok(files)
    }

    /// The data dir of another process (a `hedpf worker` beside the API on one machine):
    /// creates the folders that are missing and leaves `tmp/` and `frames/` as they are.
    pub fn attach(data_dir: &Path) -> std::io::Result<Self> {
        let frames = data_dir.join("frames");
        let tmp = data_dir.join("tmp");
        let cache = data_dir.join("cache");
        std::fs::create_dir_all(&frames)?;
        std::fs::create_dir_all(&tmp)?;
        Ok(Self {
            frames,
            tmp,
            cache,
            owner: false,
            objects: None,
            cache_bytes: 0,
            pinned: Arc::default(),
        })
    }

    /// Keeps frames in `objects` instead of `frames/`, with at most `cache_bytes` of
    /// local copies for jobs.
    pub fn with_objects(mut self, objects: ObjectFrames, cache_bytes: u64) -> Self {
        self.objects = Some(objects);
        self.cache_bytes = cache_bytes;
        self
    }

    /// The object store, when frames are kept in one.
    pub fn objects(&self) -> Option<&ObjectFrames> {
        self.objects.as_ref()
    }

    /// Whether this process clears `tmp/` and removes unreferenced files.
    pub fn is_owner(&self) -> bool {
        self.owner
    }

    /// What a frame row names as its file: the path under `frames/`, or the object key.
    pub fn file_name(&self, recording: &str, index: u64, ext: &str) -> String {
        let relative = Self::relative_path(recording, index, ext);
        match &self.objects {
            Some(objects) => objects.key(&relative),
            None => relative,
        }
    }

    /// Moves (or uploads) each temporary file to the place its name says and makes the
    /// moved ones durable. Every name placed is added to `placed`, also on failure, so
    /// that the caller can remove them with [`FrameFiles::remove_files`] if it does not
    /// commit.
    pub async fn place(
        &self,
        items: Vec<(TempFile, String)>,
        placed: &mut Vec<String>,
    ) -> Result<(), ObjectError> {
        let Some(objects) = self.objects.clone() else {
            let files = self.clone();
            let (moved, result) = tokio::task::spawn_blocking(move || {
                let mut moved = Vec::with_capacity(items.len());
                for (temp, name) in items {
                    match files.persist(temp, &name) {
                        Ok(path) => moved.push((name, path)),
                        Err(e) => return (moved, Err(e)),
                    }
                }
                let paths: Vec<PathBuf> = moved.iter().map(|(_, p)| p.clone()).collect();
                let result = files.make_durable(&paths);
                (moved, result)
            })
            .await
            .map_err(std::io::Error::other)?;
            placed.extend(moved.into_iter().map(|(name, _)| name));
            return Ok(result?);
        };
        let uploads = futures_util::stream::iter(items.into_iter().map(|(mut temp, key)| {
            let objects = objects.clone();
            async move {
                let result = match temp.finish() {
                    Ok(_) => objects.upload(temp.path(), &key, temp.size()).await,
                    Err(e) => Err(e.into()),
                };
                drop(temp);
                match result {
                    Ok(()) => Ok(key),
                    Err(e) => Err((key, e)),
                }
            }
        }))
        .buffer_unordered(crate::objects::CONCURRENCY);
        let results: Vec<Result<String, (String, ObjectError)>> = uploads.collect().await;
        let mut first_error = None;
        for r in results {
            match r {
                Ok(key) => placed.push(key),
                // A failed upload may have left an object (a PUT that timed out late).
                Err((key, e)) => {
                    placed.push(key);
                    first_error.get_or_insert(e);
                }
            }
        }
        first_error.map_or(Ok(()), Err)
    }

    /// Removes these placed files (or objects); failures are logged, not returned: they
    /// are orphans the next sweep removes.
    pub async fn remove_files(&self, names: Vec<String>) {
        if names.is_empty() {
            return;
        }
        if let Some(objects) = &self.objects {
            if let Err(e) = objects.delete(names).await {
                tracing::warn!("removing objects of a batch that did not commit: {e}");
            }
            return;
        }
        let files = self.clone();
        let _ = tokio::task::spawn_blocking(move || {
            for name in names {
                let _ = std::fs::remove_file(files.absolute(&name));
            }
        })
        .await;
    }

    /// Removes every frame file (or object) of a recording, and its local copies.
    pub async fn remove_recording_files(&self, recording: &str) -> Result<(), ObjectError> {
        let files = self.clone();
        let id = recording.to_owned();
        tokio::task::spawn_blocking(move || files.remove_recording(&id))
            .await
            .map_err(std::io::Error::other)??;
        if let Some(objects) = &self.objects {
            objects.delete(objects.keys_of(recording).await?).await?;
        }
        Ok(())
    }

    /// Removes the files under `frames/` (or the objects under the store's prefix, once an
    /// hour old) that `referenced` (every frame row's file) does not name. Returns how
    /// many were removed.
    pub async fn remove_unreferenced_files(
        &self,
        referenced: HashSet<String>,
    ) -> Result<u64, ObjectError> {
        if let Some(objects) = &self.objects {
            let orphans: Vec<String> = objects
                .keys_older_than(OBJECT_ORPHAN_AGE)
                .await?
                .into_iter()
                .filter(|k| !referenced.contains(k))
                .collect();
            let n = orphans.len() as u64;
            objects.delete(orphans).await?;
            return Ok(n);
        }
        let files = self.clone();
        Ok(
            tokio::task::spawn_blocking(move || files.remove_unreferenced(&referenced))
                .await
                .map_err(std::io::Error::other)??,
        )
    }

    /// The bytes of a stored frame, checked against the `size` and `sha256` its row
    /// records.
    pub async fn read(&self, name: &str, size: u64, sha256: &str) -> Result<Vec<u8>, ObjectError> {
        if let Some(objects) = &self.objects {
            return Ok(objects.read(name, size, sha256).await?.to_vec());
        }
        let path = self.absolute(name);
        let bytes = match tokio::fs::read(&path).await {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(ObjectError::Missing(path.display().to_string()));
            }
            other => other?,
        };
        crate::objects::verify(&path.display().to_string(), &bytes, size, sha256)?;
        Ok(bytes)
    }

    /// Local files holding `frames` (name, size, sha256) of `recording`, in order, for a
    /// job to read: the files under `frames/` themselves, or copies of the objects
    /// fetched into `cache/` (those not there yet, each checked as it arrives). The
    /// copies stay while the returned [`Pin`] lives; past the cache's size, the
    /// recordings used least recently and not pinned are removed.
    pub async fn local_copies(
        &self,
        recording: &str,
        frames: Vec<(String, u64, String)>,
    ) -> Result<(Vec<PathBuf>, Pin), ObjectError> {
        let Some(objects) = self.objects.clone() else {
            let paths = frames
                .iter()
                .map(|(name, ..)| self.absolute(name))
                .collect();
            return Ok((paths, Pin(None)));
        };
        let pin = self.pin(recording);
        let dir = self.cache.join(recording);
        tokio::fs::create_dir_all(&dir).await?;
        // Marks the recording as just used, for the eviction order.
        let _ =
            std::fs::File::open(&dir).and_then(|d| d.set_modified(std::time::SystemTime::now()));
        let paths: Vec<PathBuf> = frames
            .iter()
            .map(|(name, ..)| dir.join(name.rsplit('/').next().unwrap_or(name)))
            .collect();
        let fetches = frames
            .into_iter()
            .zip(paths.clone())
            .map(|((key, size, sha), path)| {
                let objects = objects.clone();
                async move {
                    let cached = tokio::fs::metadata(&path)
                        .await
                        .is_ok_and(|m| m.len() == size);
                    if !cached {
                        objects.download(&key, size, &sha, &path).await?;
                    }
                    Ok::<_, ObjectError>(!cached)
                }
            });
        let fetched = futures_util::stream::iter(fetches)
            .buffer_unordered(crate::objects::CONCURRENCY)
            .try_collect::<Vec<bool>>()
            .await?;
        // Only a fetch makes the cache grow.
        if fetched.contains(&true) {
            let files = self.clone();
            tokio::task::spawn_blocking(move || files.evict())
                .await
                .map_err(std::io::Error::other)??;
        }
        Ok((paths, pin))
    }

    fn pin(&self, recording: &str) -> Pin {
        *self
            .pinned
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry(recording.to_owned())
            .or_default() += 1;
        Pin(Some((self.pinned.clone(), recording.to_owned())))
    }

    /// Removes the local copies of the recordings used least recently, none pinned, until
    /// the cache holds at most `cache_bytes`.
    fn evict(&self) -> std::io::Result<()> {
        let mut entries = Vec::new();
        let mut total = 0u64;
        for dir in std::fs::read_dir(&self.cache)? {
            let dir = dir?;
            let used = dir.metadata()?.modified()?;
            let mut size = 0;
            for file in std::fs::read_dir(dir.path())? {
                size += file?.metadata()?.len();
            }
            total += size;
            entries.push((used, dir.file_name().to_string_lossy().into_owned(), size));
        }
        entries.sort();
        let pinned = self
            .pinned
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        for (_, recording, size) in entries {
            if total <= self.cache_bytes {
                break;
            }
            if pinned.contains_key(&recording) {
                continue;
            }
            std::fs::remove_dir_all(self.cache.join(&recording))?;
            total -= size;
        }
        Ok(())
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
    fn remove_unreferenced(&self, keep: &HashSet<String>) -> std::io::Result<u64> {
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

    /// Removes every frame file of a recording, and its local copies.
    fn remove_recording(&self, recording: &str) -> std::io::Result<()> {
        for dir in [self.frames.join(recording), self.cache.join(recording)] {
            match std::fs::remove_dir_all(&dir) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
                _ => {}
            }
        }
        Ok(())
    }
}

/// Keeps a recording's local copies from eviction while it lives.
pub struct Pin(Option<(Pinned, String)>);

/// Recordings pinned, and how many times each.
type Pinned = Arc<Mutex<HashMap<String, usize>>>;

impl Drop for Pin {
    fn drop(&mut self) {
        if let Some((pinned, recording)) = self.0.take() {
            let mut pinned = pinned.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(n) = pinned.get_mut(&recording) {
                *n -= 1;
                if *n == 0 {
                    pinned.remove(&recording);
                }
            }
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
