//! Service configuration, layered: built-in defaults, then an optional TOML file, then
//! `HEDPF_*` environment variables, then command-line flags (applied by the caller).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Everything the service needs to start.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Address the HTTP server listens on.
    pub bind: SocketAddr,
    /// Folder holding the SQLite file and the frame store.
    pub data_dir: PathBuf,
    /// Bearer keys accepted on `/v1`; empty means no authentication (loopback only).
    pub api_keys: Vec<String>,
    pub limits: Limits,
}

/// Upper bounds enforced before any work is done on a request.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Bytes in one request body.
    pub max_body_bytes: u64,
    /// Pixels (width × height) in one frame, read from the header before decoding.
    pub max_frame_pixels: u64,
    /// Frames in one recording.
    pub max_frames_per_recording: u64,
    /// Entries in one tar upload.
    pub max_tar_entries: u64,
    /// Total bytes of the entries of one tar upload.
    pub max_unpacked_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_body_bytes: 4 << 30,
            max_frame_pixels: 64 << 20,
            max_frames_per_recording: 200_000,
            max_tar_entries: 200_000,
            max_unpacked_bytes: 8 << 30,
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: PathBuf::from("hedpf-data"),
            api_keys: Vec::new(),
            limits: Limits::default(),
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
            self.bind = parse_env("HEDPF_BIND", v)?;
        }
        if let Some(v) = env("HEDPF_DATA_DIR") {
            self.data_dir = PathBuf::from(v);
        }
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
        ] {
            if let Some(v) = env(name) {
                *slot = parse_env(name, v)?;
            }
        }
        Ok(())
    }

    /// Checks that hold across fields; called once before the service starts.
    pub fn validate(&self) -> Result<(), ConfigError> {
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
