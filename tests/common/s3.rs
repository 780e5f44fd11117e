//! A private S3-compatible server for the tests: moto's server mode (from the Python
//! package index, installed by `.ci/s3.sh`), started once per test process on a free
//! loopback port and stopped when the process ends (a watchdog shell kills it once the
//! process is gone, however it ended). Each caller gets a bucket of its own.
//!
//! The server program is looked for in `HEDPF_MOTO_SERVER`, then at
//! `target/s3-server/venv/bin/moto_server` (where `.ci/s3.sh` puts it). Without it the
//! tests that need an object store say so and return, unless `HEDPF_REQUIRE_S3=1` (as
//! in `.ci/run`), which makes its absence a failure.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use hedpf::config::{ObjectStoreConfig, Secret};

/// The running server: its endpoint.
pub struct Server {
    pub endpoint: String,
}

/// moto takes any credentials; these are what the clients sign with.
pub const ACCESS_KEY_ID: &str = "hedpf-test";
pub const SECRET_ACCESS_KEY: &str = "hedpf-test-secret";

/// The test process's server, started on first use; `None` where moto is not installed
/// and not required.
pub fn server() -> Option<&'static Server> {
    static SERVER: OnceLock<Option<Server>> = OnceLock::new();
    SERVER
        .get_or_init(|| {
            let required = std::env::var("HEDPF_REQUIRE_S3").as_deref() == Ok("1");
            match program() {
                Some(program) => Some(start(&program)),
                None if required => panic!(
                    "HEDPF_REQUIRE_S3=1, but moto_server was not found (HEDPF_MOTO_SERVER, \
                     target/s3-server/venv/bin/moto_server; `bash .ci/s3.sh` installs it)"
                ),
                None => {
                    eprintln!(
                        "no S3-compatible server here (run `bash .ci/s3.sh`): the object-store \
                         tests are skipped (set HEDPF_REQUIRE_S3=1 to make this a failure)"
                    );
                    None
                }
            }
        })
        .as_ref()
}

impl Server {
    /// A new, empty bucket, and the object-store configuration that uses it.
    pub async fn fresh_bucket(&self) -> ObjectStoreConfig {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let bucket = format!(
            "hedpf-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::SeqCst)
        );
        let response = reqwest::Client::new()
            .put(format!("{}/{bucket}", self.endpoint))
            .send()
            .await
            .expect("the S3 server answers");
        assert!(
            response.status().is_success(),
            "bucket {bucket} is created: {}",
            response.status()
        );
        ObjectStoreConfig {
            bucket: Some(bucket),
            endpoint: Some(self.endpoint.clone()),
            region: Some("us-east-1".into()),
            access_key_id: Some(ACCESS_KEY_ID.into()),
            secret_access_key: Some(Secret(SECRET_ACCESS_KEY.into())),
            ..ObjectStoreConfig::default()
        }
    }
}

fn program() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("HEDPF_MOTO_SERVER") {
        return Some(PathBuf::from(p));
    }
    let default =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/s3-server/venv/bin/moto_server");
    default.exists().then_some(default)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

fn start(program: &std::path::Path) -> Server {
    let port = free_port();
    let log = std::env::temp_dir().join(format!("hedpf-moto-{}.log", std::process::id()));
    // moto under a watchdog that kills it once this process is gone.
    let script = format!(
        "{} -H 127.0.0.1 -p {port} > {} 2>&1 & server=$!; \
         while kill -0 {} 2>/dev/null; do sleep 0.5; done; kill $server; wait; rm -f {}",
        shell_quote(&program.to_string_lossy()),
        shell_quote(&log.to_string_lossy()),
        std::process::id(),
        shell_quote(&log.to_string_lossy()),
    );
    #[expect(
        clippy::zombie_processes,
        reason = "the watchdog outlives this process by design (it stops the server after it)"
    )]
    Command::new("sh")
        .args(["-c", &script])
        .stdin(std::process::Stdio::null())
        .spawn()
        .expect("the S3 server starts");
    let endpoint = format!("http://127.0.0.1:{port}");
    let started = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the test S3 server did not start within 60 s: {}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    Server { endpoint }
}

fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}
