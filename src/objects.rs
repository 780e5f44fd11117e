//! Frame bytes in an S3-compatible object store, through the `object_store` crate: the
//! uploads (one PUT for a small file, a multipart upload in `part_size` parts for a large
//! one, streamed from its temporary file), the verified reads (size and sha256 against
//! the index, before a byte is used), the deletes, and the listing that finds objects no
//! frame row names. Keys are `<prefix>/<recording>/<index>.<ext>`; the index keeps each
//! frame's full key.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use futures_util::{StreamExt, TryStreamExt};
use object_store::aws::AmazonS3Builder;
use object_store::path::Path as Key;
use object_store::{ObjectStore, ObjectStoreExt, PutPayload, WriteMultipart};
use serde::Deserialize;
use sha2::{Digest, Sha256};
use tokio::io::AsyncReadExt;

/// Frames in an S3-compatible object store: unset (the default) keeps them under
/// `data_dir/frames`. Credentials come from the environment (`AWS_ACCESS_KEY_ID`,
/// `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`), as do settings left unset here.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ObjectStoreConfig {
    /// The bucket (`HEDPF_OBJECT_STORE_BUCKET`); setting it turns the object store on.
    pub bucket: Option<String>,
    /// The endpoint of an S3-compatible server, `http(s)://host:port`
    /// (`HEDPF_OBJECT_STORE_ENDPOINT`); none means AWS itself.
    pub endpoint: Option<String>,
    /// The region (`HEDPF_OBJECT_STORE_REGION`); none takes `AWS_REGION`, else us-east-1.
    pub region: Option<String>,
    /// Keys start with this (`HEDPF_OBJECT_STORE_PREFIX`).
    pub prefix: String,
    /// Files this large or larger go up as multipart uploads in parts of this size, MiB
    /// (S3 takes parts of 5 MiB and more).
    pub part_size_mib: u64,
    /// The most a process keeps of downloaded frames for its jobs, MiB; the recordings
    /// used least recently are removed first.
    pub cache_mib: u64,
    /// An access key, where the environment's `AWS_ACCESS_KEY_ID` is not to be used.
    pub access_key_id: Option<String>,
    /// Its secret (never printed); prefer `AWS_SECRET_ACCESS_KEY`.
    pub secret_access_key: Option<Secret>,
}

/// A value kept out of logs and debug output.
#[derive(Clone, Deserialize, PartialEq)]
#[serde(transparent)]
pub struct Secret(pub String);

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("\"…\"")
    }
}

impl Default for ObjectStoreConfig {
    fn default() -> Self {
        Self {
            bucket: None,
            endpoint: None,
            region: None,
            prefix: "frames".into(),
            part_size_mib: 8,
            cache_mib: 4096,
            access_key_id: None,
            secret_access_key: None,
        }
    }
}

/// What went wrong with the object store.
#[derive(Debug, thiserror::Error)]
pub enum ObjectError {
    /// The store did not answer, or refused (credentials, bucket, network).
    #[error("object store: {0}")]
    Unavailable(String),
    /// An object's bytes are not those the index recorded.
    #[error("object {key} is {got}, but the index recorded {expected}")]
    Corrupt {
        key: String,
        expected: String,
        got: String,
    },
    /// No object under this key.
    #[error("object {0} is missing from the object store")]
    Missing(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

impl From<object_store::Error> for ObjectError {
    fn from(e: object_store::Error) -> Self {
        match e {
            object_store::Error::NotFound { path, .. } => Self::Missing(path),
            e => Self::Unavailable(e.to_string()),
        }
    }
}

/// A bucket (and a prefix in it) holding frame objects.
#[derive(Clone)]
pub struct ObjectFrames {
    store: Arc<dyn ObjectStore>,
    prefix: String,
    part_size: usize,
    describe: String,
}

impl std::fmt::Debug for ObjectFrames {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe)
    }
}

/// At most this many requests of one batch (uploads, reads, deletes) are in flight.
pub const CONCURRENCY: usize = 8;

impl ObjectFrames {
    /// The bucket `config` names, with credentials (and anything `config` leaves unset)
    /// from the `AWS_*` environment variables. Checks that the bucket answers.
    pub async fn connect(config: &ObjectStoreConfig) -> Result<Self, ObjectError> {
        install_tls_provider();
        let bucket = config
            .bucket
            .clone()
            .ok_or_else(|| ObjectError::Unavailable("no bucket configured".into()))?;
        // The client options first: they replace what `with_allow_http` sets.
        let options = object_store::ClientOptions::new()
            .with_connect_timeout(Duration::from_secs(10))
            .with_timeout(Duration::from_secs(300));
        let mut builder = AmazonS3Builder::from_env()
            .with_client_options(options)
            .with_bucket_name(&bucket);
        if let (Some(id), Some(secret)) = (&config.access_key_id, &config.secret_access_key) {
            builder = builder
                .with_access_key_id(id)
                .with_secret_access_key(&secret.0);
        }
        if let Some(region) = &config.region {
            builder = builder.with_region(region);
        }
        if let Some(endpoint) = &config.endpoint {
            builder = builder
                .with_endpoint(endpoint)
                .with_allow_http(endpoint.starts_with("http://"))
                // A custom endpoint (MinIO, Ceph, moto…) addresses buckets by path.
                .with_virtual_hosted_style_request(false);
        }
        let store = builder
            .build()
            .map_err(|e| ObjectError::Unavailable(e.to_string()))?;
        let prefix = config.prefix.trim_matches('/').to_owned();
        let describe = format!(
            "s3://{bucket}/{prefix} at {}",
            config.endpoint.as_deref().unwrap_or("AWS")
        );
        let frames = Self {
            store: Arc::new(store),
            prefix,
            part_size: (config.part_size_mib as usize) << 20,
            describe,
        };
        frames.check().await?;
        tracing::info!("frames are kept in {}", frames.describe);
        Ok(frames)
    }

    /// Lists one key under the prefix: refused credentials, a missing bucket or an
    /// unreachable endpoint fail here, at start, rather than on the first upload.
    async fn check(&self) -> Result<(), ObjectError> {
        let prefix = Key::from(self.prefix.as_str());
        let mut list = self.store.list(Some(&prefix));
        match list.next().await {
            Some(Err(e)) => Err(ObjectError::Unavailable(format!("{}: {e}", self.describe))),
            _ => Ok(()),
        }
    }

    /// The full key of a frame file named `relative` (`<recording>/<index>.<ext>`).
    pub fn key(&self, relative: &str) -> String {
        if self.prefix.is_empty() {
            relative.to_owned()
        } else {
            format!("{}/{relative}", self.prefix)
        }
    }

    /// Uploads the `size` bytes of the local file `path` as `key`: one PUT when it fits
    /// in a part, else a multipart upload streamed from the file, aborted on failure.
    pub async fn upload(&self, path: &Path, key: &str, size: u64) -> Result<(), ObjectError> {
        let location = Key::from(key);
        let mut file = tokio::fs::File::open(path).await?;
        if size < self.part_size as u64 {
            let mut bytes = Vec::with_capacity(size as usize);
            file.read_to_end(&mut bytes).await?;
            self.store
                .put(&location, PutPayload::from(bytes))
                .await
                .map_err(ObjectError::from)?;
            return Ok(());
        }
        let upload = self
            .store
            .put_multipart(&location)
            .await
            .map_err(ObjectError::from)?;
        let mut writer = WriteMultipart::new_with_chunk_size(upload, self.part_size);
        let mut chunk = vec![0u8; 1 << 20];
        let streamed = async {
            loop {
                let n = file.read(&mut chunk).await?;
                if n == 0 {
                    return Ok::<_, ObjectError>(());
                }
                writer.wait_for_capacity(4).await?;
                writer.write(&chunk[..n]);
            }
        }
        .await;
        match streamed {
            Ok(()) => {
                writer.finish().await?;
                Ok(())
            }
            Err(e) => {
                let _ = writer.abort().await;
                Err(e)
            }
        }
    }

    /// The bytes of `key`, checked against the `size` and `sha256` the index recorded.
    pub async fn read(&self, key: &str, size: u64, sha256: &str) -> Result<Bytes, ObjectError> {
        let got = self
            .store
            .get(&Key::from(key))
            .await
            .map_err(ObjectError::from)?;
        let bytes = got.bytes().await.map_err(ObjectError::from)?;
        verify(key, &bytes, size, sha256)?;
        Ok(bytes)
    }

    /// Writes `key` to the local file `dest` (through a temporary name beside it), checked
    /// against the `size` and `sha256` the index recorded; nothing is left at `dest` when
    /// the check fails.
    pub async fn download(
        &self,
        key: &str,
        size: u64,
        sha256: &str,
        dest: &Path,
    ) -> Result<(), ObjectError> {
        let bytes = self.read(key, size, sha256).await?;
        let part = dest.with_extension(format!("part-{}", uuid::Uuid::now_v7().simple()));
        tokio::fs::write(&part, &bytes).await?;
        if let Err(e) = tokio::fs::rename(&part, dest).await {
            let _ = tokio::fs::remove_file(&part).await;
            return Err(e.into());
        }
        Ok(())
    }

    /// Deletes these keys; one already gone is not an error.
    pub async fn delete(&self, keys: Vec<String>) -> Result<(), ObjectError> {
        let locations = futures_util::stream::iter(keys.into_iter().map(|k| Ok(Key::from(k))));
        let results: Vec<_> = self
            .store
            .delete_stream(locations.boxed())
            .collect::<Vec<_>>()
            .await;
        for r in results {
            match r {
                Ok(_) | Err(object_store::Error::NotFound { .. }) => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }

    /// Every key under `<prefix>/<recording>/`.
    pub async fn keys_of(&self, recording: &str) -> Result<Vec<String>, ObjectError> {
        let prefix = Key::from(self.key(recording));
        Ok(self
            .store
            .list(Some(&prefix))
            .map_ok(|meta| meta.location.to_string())
            .try_collect()
            .await?)
    }

    /// Every key under the prefix last written more than `age` ago.
    pub async fn keys_older_than(&self, age: Duration) -> Result<Vec<String>, ObjectError> {
        let prefix = Key::from(self.prefix.as_str());
        let cutoff = time::OffsetDateTime::now_utc().unix_timestamp() - age.as_secs() as i64;
        Ok(self
            .store
            .list(Some(&prefix))
            .try_filter_map(|meta| async move {
                Ok((meta.last_modified.timestamp() < cutoff).then(|| meta.location.to_string()))
            })
            .try_collect()
            .await?)
    }
}

/// `bytes` are `size` long and hash to `sha256`.
pub fn verify(key: &str, bytes: &[u8], size: u64, sha256: &str) -> Result<(), ObjectError> {
    if bytes.len() as u64 != size {
        return Err(ObjectError::Corrupt {
            key: key.to_owned(),
            expected: format!("{size} bytes"),
            got: format!("{} bytes", bytes.len()),
        });
    }
    let got = hex::encode(Sha256::digest(bytes));
    if got != sha256 {
        return Err(ObjectError::Corrupt {
            key: key.to_owned(),
            expected: format!("sha256 {sha256}"),
            got: format!("sha256 {got}"),
        });
    }
    Ok(())
}

/// The client's TLS (rustls) runs on ring: install it as the process's provider once,
/// before the first client is built. ring rather than aws-lc-rs keeps a C library of
/// several minutes' build out of the project; what it lacks is post-quantum key
/// exchange, which rustls now deprecates ring's provider for.
fn install_tls_provider() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
    });
}
