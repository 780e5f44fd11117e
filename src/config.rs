//! Service configuration, layered: built-in defaults, then an optional TOML file, then
//! `HEDPF_*` environment variables, then command-line flags (applied by the caller).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::ingest::Limits;
pub use crate::objects::{ObjectStoreConfig, Secret};
pub use crate::tools::ToolsConfig;

/// Everything the service needs to start.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Address the HTTP server listens on: an IP and port, or a host name that resolves
    /// to one (`localhost:8080`).
    #[serde(deserialize_with = "deserialize_bind")]
    pub bind: SocketAddr,
    /// Folder holding the SQLite file and the frame store.
    pub data_dir: PathBuf,
    pub database: DatabaseConfig,
    /// Where frame files are kept when not in the data dir.
    pub object_store: ObjectStoreConfig,
    /// Bearer keys accepted on `/v1`; empty means no authentication (loopback only).
    pub api_keys: Vec<String>,
    pub limits: Limits,
    pub jobs: JobsConfig,
    pub quotas: QuotasConfig,
    pub http: HttpConfig,
    pub edges: EdgesConfig,
    pub tools: ToolsConfig,
    /// Test hook (`HEDPF_CRASH_AFTER_FRAME_RENAME=1`): abort after an upload's files are
    /// moved into place, before their rows commit.
    #[doc(hidden)]
    #[serde(skip)]
    pub crash_after_frame_rename: bool,
}

/// Where the index and the queue are kept.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct DatabaseConfig {
    /// `postgres://user:password@host:port/database` for a PostgreSQL server
    /// (`HEDPF_DATABASE_URL`); none (the default) keeps everything in a SQLite file in
    /// the data dir. Frame files stay in the data dir either way.
    pub url: Option<String>,
}

/// Where edge models come from and how they run.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct EdgesConfig {
    /// Manifests of extra models (`HEDPF_EDGE_MODELS`, `:`-separated).
    pub manifests: Vec<PathBuf>,
    /// Folder for the models hedpf provisions itself (`hed-bsds`), one subfolder each
    /// (`HEDPF_EDGE_MODEL_DIR`; default `.edge-models` in the project folder).
    pub model_dir: PathBuf,
    /// Threads of each ONNX Runtime session (`HEDPF_THREADS`); 0 = the machine's cores.
    pub threads: usize,
    /// Where the models run (`HEDPF_EDGES_PROVIDER`): "auto" (CUDA where
    /// `hedpf setup --provider cuda` provisioned it and an NVIDIA driver loads, else the
    /// CPU), "cpu", or "cuda" (or the process stops at start, saying why).
    pub provider: crate::onnxruntime::Provider,
}

impl Default for EdgesConfig {
    fn default() -> Self {
        Self {
            manifests: Vec::new(),
            model_dir: crate::models::default_cache_dir(),
            threads: 0,
            provider: crate::onnxruntime::Provider::Auto,
        }
    }
}

impl EdgesConfig {
    /// The threads per session, 0 resolved to the machine's cores.
    pub fn session_threads(&self) -> usize {
        if self.threads > 0 {
            self.threads
        } else {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        }
    }

    /// The registry of these models.
    pub fn registry(&self) -> Result<crate::models::Registry, crate::edges::EdgeError> {
        crate::models::Registry::with_cache(
            &self.manifests,
            self.model_dir.clone(),
            self.session_threads(),
        )
    }
}

/// What each lab may hold at once; 0 is no limit.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct QuotasConfig {
    /// Frame bytes a lab's recordings may hold (`HEDPF_QUOTA_BYTES_PER_LAB`); an upload
    /// that would pass it is 413 `storage_quota_exceeded`, before its body is read.
    pub max_bytes_per_lab: u64,
    /// Jobs of a lab queued or running at once (`HEDPF_QUOTA_ACTIVE_JOBS_PER_LAB`); one
    /// more is 429 `job_quota_exceeded` with `Retry-After`.
    pub max_active_jobs_per_lab: u64,
    /// The `Retry-After` of a 429, seconds.
    pub retry_after_secs: u64,
}

impl Default for QuotasConfig {
    fn default() -> Self {
        Self {
            max_bytes_per_lab: 0,
            max_active_jobs_per_lab: 0,
            retry_after_secs: 30,
        }
    }
}

/// How long the server waits on a client before it gives up on the connection.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct HttpConfig {
    /// Seconds a connection may take to send a request's headers, counted from when the
    /// server is ready for them: a new connection, or an idle kept-alive one, that sends
    /// no complete head in this time is closed. 0 disables.
    pub header_timeout_secs: f64,
    /// Seconds a request body may pause between two chunks; then the request is answered
    /// 408 `request_timeout` and the connection closed. 0 disables.
    pub body_idle_timeout_secs: f64,
    /// The slowest a request body may arrive, bytes per second, averaged over each
    /// `body_rate_window_secs`: a body that trickles in slower is answered 408. 0 disables.
    pub min_body_bytes_per_sec: u64,
    /// The window over which `min_body_bytes_per_sec` is measured, seconds.
    pub body_rate_window_secs: f64,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            header_timeout_secs: 30.0,
            body_idle_timeout_secs: 60.0,
            min_body_bytes_per_sec: 1024,
            body_rate_window_secs: 30.0,
        }
    }
}

/// A bind address: `IP:PORT`, or `HOST:PORT` resolved now (the first address, IPv4
/// first, so that `localhost` means 127.0.0.1).
pub fn parse_bind(text: &str) -> Result<SocketAddr, String> {
    if let Ok(addr) = text.parse() {
        return Ok(addr);
    }
    use std::net::ToSocketAddrs;
    let addrs: Vec<SocketAddr> = text
        .to_socket_addrs()
        .map_err(|e| format!("{text:?} is not an IP:PORT or HOST:PORT address: {e}"))?
        .collect();
    addrs
        .iter()
        .find(|a| a.is_ipv4())
        .or(addrs.first())
        .copied()
        .ok_or_else(|| format!("{text:?} resolves to no address"))
}

fn deserialize_bind<'de, D: serde::Deserializer<'de>>(d: D) -> Result<SocketAddr, D::Error> {
    let text = String::deserialize(d)?;
    parse_bind(&text).map_err(serde::de::Error::custom)
}

/// The job queue and its workers.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct JobsConfig {
    /// Jobs run at once by this process (each uses every core for its own work); 0 makes
    /// an API-only node, whose jobs `hedpf worker` processes run.
    pub workers: usize,
    /// How long a running job's lease lasts without a heartbeat, seconds. A job whose
    /// worker died is requeued this long after its last heartbeat.
    pub lease_secs: f64,
    /// Attempts a job gets (crashes and transient failures count; invalid input fails at once).
    pub max_attempts: u32,
    /// Wait before the first retry, seconds; doubled for each further attempt.
    pub retry_backoff_secs: f64,
    /// On SIGTERM, how long running jobs may go on before their leases are released.
    pub shutdown_grace_secs: f64,
    /// Particles a job may ask for.
    pub max_particles: usize,
    /// ROIs in one job.
    pub max_rois: usize,
    /// Magnified bands in one job (each costs a pyramid per ROI and frame).
    pub max_bands: usize,
}

impl Default for JobsConfig {
    fn default() -> Self {
        Self {
            workers: 1,
            lease_secs: 30.0,
            max_attempts: 3,
            retry_backoff_secs: 5.0,
            shutdown_grace_secs: 30.0,
            max_particles: 100_000,
            max_rois: 256,
            max_bands: 8,
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: PathBuf::from("hedpf-data"),
            database: DatabaseConfig::default(),
            object_store: ObjectStoreConfig::default(),
            api_keys: Vec::new(),
            limits: Limits::default(),
            jobs: JobsConfig::default(),
            quotas: QuotasConfig::default(),
            http: HttpConfig::default(),
            edges: EdgesConfig::default(),
            tools: ToolsConfig::default(),
            crash_after_frame_rename: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config file {path} is not valid: {source}")]
    Parse {
        path: PathBuf,
        source: toml::de::Error,
    },
    #[error("environment variable {name}={value:?} is not valid: {reason}")]
    Env {
        name: &'static str,
        value: String,
        reason: String,
    },
    #[error(
        "refusing to listen on {0} without API keys: set HEDPF_API_KEYS (or api_keys in the config file), or bind a loopback address"
    )]
    OpenWithoutKeys(SocketAddr),
    #[error("configuration: {0}")]
    Invalid(&'static str),
}

impl Config {
    /// Defaults, then `file` if given, then the process environment.
    pub fn load(file: Option<&Path>) -> Result<Self, ConfigError> {
        Self::load_with(file, |name| std::env::var(name).ok())
    }

    /// As [`Config::load`], reading variables through `env` (tests pass a map).
    pub fn load_with(
        file: Option<&Path>,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Self, ConfigError> {
        let mut config = match file {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
                    path: path.to_owned(),
                    source,
                })?;
                toml::from_str(&text).map_err(|source| ConfigError::Parse {
                    path: path.to_owned(),
                    source,
                })?
            }
            None => Config::default(),
        };
        config.apply_env(env)?;
        Ok(config)
    }

    fn apply_env(&mut self, env: impl Fn(&str) -> Option<String>) -> Result<(), ConfigError> {
        if let Some(v) = env("HEDPF_BIND") {
            self.bind = parse_bind(&v).map_err(|reason| ConfigError::Env {
                name: "HEDPF_BIND",
                value: v.clone(),
                reason,
            })?;
        }
        self.crash_after_frame_rename =
            env("HEDPF_CRASH_AFTER_FRAME_RENAME").as_deref() == Some("1");
        if let Some(v) = env("HEDPF_DATABASE_URL").filter(|v| !v.is_empty()) {
            self.database.url = Some(v);
        }
        let store = &mut self.object_store;
        for (name, field) in [
            ("HEDPF_OBJECT_STORE_BUCKET", &mut store.bucket),
            ("HEDPF_OBJECT_STORE_ENDPOINT", &mut store.endpoint),
            ("HEDPF_OBJECT_STORE_REGION", &mut store.region),
        ] {
            if let Some(v) = env(name).filter(|v| !v.is_empty()) {
                *field = Some(v);
            }
        }
        if let Some(v) = env("HEDPF_OBJECT_STORE_PREFIX") {
            store.prefix = v;
        }
        if let Some(v) = env("HEDPF_DATA_DIR") {
            self.data_dir = PathBuf::from(v);
        }
        if let Some(v) = env("HEDPF_EDGE_MODELS") {
            self.edges.manifests = v
                .split(':')
                .filter(|p| !p.is_empty())
                .map(PathBuf::from)
                .collect();
        }
        if let Some(v) = env("HEDPF_EDGE_MODEL_DIR").filter(|v| !v.is_empty()) {
            self.edges.model_dir = PathBuf::from(v);
        }
        if let Some(v) = env("HEDPF_THREADS") {
            self.edges.threads = parse_env("HEDPF_THREADS", v)?;
        }
        if let Some(v) = env("HEDPF_EDGES_PROVIDER").filter(|v| !v.is_empty()) {
            self.edges.provider = parse_env("HEDPF_EDGES_PROVIDER", v)?;
        }
        self.tools.apply_env(&env);
        if let Some(v) = env("HEDPF_API_KEYS") {
            self.api_keys = v
                .split(',')
                .map(str::trim)
                .filter(|k| !k.is_empty())
                .map(String::from)
                .collect();
        }
        let limits = &mut self.limits;
        for (name, slot) in [
            ("HEDPF_MAX_BODY_BYTES", &mut limits.max_body_bytes),
            ("HEDPF_MAX_FRAME_PIXELS", &mut limits.max_frame_pixels),
            (
                "HEDPF_MAX_FRAMES_PER_RECORDING",
                &mut limits.max_frames_per_recording,
            ),
            ("HEDPF_MAX_TAR_ENTRIES", &mut limits.max_tar_entries),
            ("HEDPF_MAX_UNPACKED_BYTES", &mut limits.max_unpacked_bytes),
            ("HEDPF_MAX_JOB_SPEC_BYTES", &mut limits.max_job_spec_bytes),
            ("HEDPF_MAX_DECODE_BYTES", &mut limits.max_decode_bytes),
            (
                "HEDPF_MIN_BODY_BYTES_PER_SEC",
                &mut self.http.min_body_bytes_per_sec,
            ),
        ] {
            if let Some(v) = env(name) {
                *slot = parse_env(name, v)?;
            }
        }
        let jobs = &mut self.jobs;
        for (name, slot) in [
            ("HEDPF_WORKERS", &mut jobs.workers),
            ("HEDPF_MAX_PARTICLES", &mut jobs.max_particles),
            ("HEDPF_MAX_ROIS", &mut jobs.max_rois),
            ("HEDPF_MAX_BANDS", &mut jobs.max_bands),
        ] {
            if let Some(v) = env(name) {
                *slot = parse_env(name, v)?;
            }
        }
        for (name, slot) in [
            ("HEDPF_LEASE_SECS", &mut jobs.lease_secs),
            ("HEDPF_RETRY_BACKOFF_SECS", &mut jobs.retry_backoff_secs),
            ("HEDPF_SHUTDOWN_GRACE_SECS", &mut jobs.shutdown_grace_secs),
            (
                "HEDPF_HEADER_TIMEOUT_SECS",
                &mut self.http.header_timeout_secs,
            ),
            (
                "HEDPF_BODY_IDLE_TIMEOUT_SECS",
                &mut self.http.body_idle_timeout_secs,
            ),
            (
                "HEDPF_BODY_RATE_WINDOW_SECS",
                &mut self.http.body_rate_window_secs,
            ),
        ] {
            if let Some(v) = env(name) {
                *slot = parse_env(name, v)?;
            }
        }
        if let Some(v) = env("HEDPF_MAX_ATTEMPTS") {
            jobs.max_attempts = parse_env("HEDPF_MAX_ATTEMPTS", v)?;
        }
        for (name, slot) in [
            (
                "HEDPF_QUOTA_BYTES_PER_LAB",
                &mut self.quotas.max_bytes_per_lab,
            ),
            (
                "HEDPF_QUOTA_ACTIVE_JOBS_PER_LAB",
                &mut self.quotas.max_active_jobs_per_lab,
            ),
        ] {
            if let Some(v) = env(name) {
                *slot = parse_env(name, v)?;
            }
        }
        Ok(())
    }

    /// Checks that hold across fields; called once before the service starts.
    /// The listener's rule, last: with no keys in the configuration, only a loopback
    /// address (the service lifts it where the store holds keys of `hedpf keys`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let j = &self.jobs;
        let positive = |x: f64| x.is_finite() && x > 0.0;
        let problem = if self
            .database
            .url
            .as_deref()
            .is_some_and(|u| !(u.starts_with("postgres://") || u.starts_with("postgresql://")))
        {
            Some("database.url must be a postgres:// (or postgresql://) URL")
        } else if self
            .object_store
            .endpoint
            .as_deref()
            .is_some_and(|e| !(e.starts_with("http://") || e.starts_with("https://")))
        {
            Some("object_store.endpoint must be an http:// or https:// URL")
        } else if self.object_store.part_size_mib < 5 {
            Some("object_store.part_size_mib must be at least 5 (S3's smallest part)")
        } else if !positive(j.lease_secs) {
            Some("jobs.lease_secs must be > 0")
        } else if j.max_attempts == 0 {
            Some("jobs.max_attempts must be at least 1")
        } else if !(j.retry_backoff_secs.is_finite() && j.retry_backoff_secs >= 0.0) {
            Some("jobs.retry_backoff_secs must be ≥ 0")
        } else if !(j.shutdown_grace_secs.is_finite() && j.shutdown_grace_secs >= 0.0) {
            Some("jobs.shutdown_grace_secs must be ≥ 0")
        } else if j.max_particles < 100 || j.max_rois == 0 {
            Some("jobs.max_particles must be ≥ 100 and jobs.max_rois ≥ 1")
        } else if self.limits.max_decode_bytes < 1 << 20 {
            Some("limits.max_decode_bytes must be at least 1 MiB")
        } else if ![
            self.http.header_timeout_secs,
            self.http.body_idle_timeout_secs,
        ]
        .iter()
        .all(|t| t.is_finite() && *t >= 0.0)
        {
            Some("http.header_timeout_secs and http.body_idle_timeout_secs must be ≥ 0")
        } else if !positive(self.http.body_rate_window_secs) {
            Some("http.body_rate_window_secs must be > 0")
        } else {
            None
        };
        if let Some(p) = problem {
            return Err(ConfigError::Invalid(p));
        }
        if self.api_keys.is_empty() && !self.bind.ip().is_loopback() {
            return Err(ConfigError::OpenWithoutKeys(self.bind));
        }
        Ok(())
    }
}

fn parse_env<T>(name: &'static str, value: String) -> Result<T, ConfigError>
where
    T: std::str::FromStr,
    T::Err: std::fmt::Display,
{
    value.trim().parse().map_err(|e: T::Err| ConfigError::Env {
        name,
        reason: e.to_string(),
        value,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env_of(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let map: HashMap<String, String> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |k| map.get(k).cloned()
    }

    #[test]
    fn environment_overrides_the_file_which_overrides_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("hedpf.toml");
        std::fs::write(
            &file,
            "data_dir = \"/srv/hedpf\"\nbind = \"127.0.0.1:9000\"\n[limits]\nmax_tar_entries = 7\n",
        )
        .unwrap();
        let config = Config::load_with(
            Some(&file),
            env_of(&[("HEDPF_BIND", "127.0.0.1:9100"), ("HEDPF_API_KEYS", "a, b")]),
        )
        .unwrap();
        assert_eq!(config.bind.port(), 9100);
        assert_eq!(config.data_dir, PathBuf::from("/srv/hedpf"));
        assert_eq!(config.limits.max_tar_entries, 7);
        assert_eq!(
            config.limits.max_body_bytes,
            Limits::default().max_body_bytes
        );
        assert_eq!(config.api_keys, vec!["a", "b"]);
    }

    #[test]
    fn the_database_url_comes_from_the_file_then_its_variable_and_must_be_postgres() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("hedpf.toml");
        std::fs::write(&file, "[database]\nurl = \"postgres://lab@db/hedpf\"\n").unwrap();
        let config = Config::load_with(Some(&file), env_of(&[])).unwrap();
        assert_eq!(
            config.database.url.as_deref(),
            Some("postgres://lab@db/hedpf")
        );
        config.validate().unwrap();
        let config = Config::load_with(
            Some(&file),
            env_of(&[("HEDPF_DATABASE_URL", "postgresql://other/hedpf")]),
        )
        .unwrap();
        assert_eq!(
            config.database.url.as_deref(),
            Some("postgresql://other/hedpf")
        );
        assert_eq!(Config::default().database.url, None, "SQLite by default");
        let config =
            Config::load_with(None, env_of(&[("HEDPF_DATABASE_URL", "mysql://db/x")])).unwrap();
        assert!(matches!(
            config.validate(),
            Err(ConfigError::Invalid(m)) if m.contains("database.url")
        ));
    }

    #[test]
    fn the_tools_come_from_the_file_then_their_variables() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("hedpf.toml");
        std::fs::write(
            &file,
            "[tools]\nffmpeg = \"/opt/ffmpeg\"\nonnxruntime = \"/opt/libonnxruntime.so\"\n",
        )
        .unwrap();
        let config =
            Config::load_with(Some(&file), env_of(&[("HEDPF_FFMPEG", "/usr/bin/ffmpeg")])).unwrap();
        assert_eq!(config.tools.ffmpeg, Some(PathBuf::from("/usr/bin/ffmpeg")));
        assert_eq!(
            config.tools.onnxruntime,
            Some(PathBuf::from("/opt/libonnxruntime.so"))
        );
        assert_eq!(config.tools.python, "python3");
        let config = Config::load_with(
            None,
            env_of(&[("ORT_DYLIB_PATH", ""), ("PYTHON", "/usr/bin/python3.11")]),
        )
        .unwrap();
        assert_eq!(config.tools.onnxruntime, None, "an empty variable is unset");
        assert_eq!(config.tools.python, "/usr/bin/python3.11");
    }

    #[test]
    fn the_edge_provider_comes_from_the_file_then_its_variable() {
        use crate::onnxruntime::Provider;
        assert_eq!(Config::default().edges.provider, Provider::Auto);
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("hedpf.toml");
        std::fs::write(&file, "[edges]\nprovider = \"cpu\"\n").unwrap();
        let config = Config::load_with(Some(&file), env_of(&[])).unwrap();
        assert_eq!(config.edges.provider, Provider::Cpu);
        let config =
            Config::load_with(Some(&file), env_of(&[("HEDPF_EDGES_PROVIDER", "cuda")])).unwrap();
        assert_eq!(config.edges.provider, Provider::Cuda);
        std::fs::write(&file, "[edges]\nprovider = \"gpu\"\n").unwrap();
        let err = Config::load_with(Some(&file), env_of(&[]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("gpu") && err.contains("cuda"), "{err}");
    }

    #[test]
    fn a_bad_variable_is_named_in_the_error() {
        let err = Config::load_with(None, env_of(&[("HEDPF_MAX_BODY_BYTES", "lots")]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("HEDPF_MAX_BODY_BYTES"), "{err}");
    }

    #[test]
    fn unknown_keys_in_the_file_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("hedpf.toml");
        std::fs::write(&file, "bnid = \"127.0.0.1:1\"\n").unwrap();
        assert!(matches!(
            Config::load_with(Some(&file), env_of(&[])),
            Err(ConfigError::Parse { .. })
        ));
    }

    #[test]
    fn a_public_address_needs_api_keys() {
        let mut config = Config {
            bind: "0.0.0.0:8080".parse().unwrap(),
            ..Config::default()
        };
        assert!(config.validate().is_err());
        config.api_keys = vec!["k".into()];
        assert!(config.validate().is_ok());
    }
}
