//! A private PostgreSQL server for the tests: a fresh cluster (`initdb`) in a temporary
//! folder, listening only on a Unix socket there, started once per test process and
//! stopped when the process ends (a watchdog shell stops it and removes its folder once
//! the process is gone, however it ended). Each caller gets a database of its own.
//!
//! The server's programs are looked for in `HEDPF_PG_BIN`, then in the newest
//! `/usr/lib/postgresql/<version>/bin` (Debian's `postgresql` package), then on `PATH`.
//! Without them the tests that need PostgreSQL say so and run on SQLite alone, unless
//! `HEDPF_REQUIRE_POSTGRES=1` (as in `.ci/run`), which makes their absence a failure.
//! Run as root, the server runs as the `postgres` user (PostgreSQL refuses root).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use sqlx::Connection;

/// The running server: where its socket is.
pub struct Server {
    socket_dir: PathBuf,
    port: u16,
}

const PORT: u16 = 5432;

/// The test process's server, started on first use; `None` where PostgreSQL is not
/// installed and not required.
pub fn server() -> Option<&'static Server> {
    static SERVER: OnceLock<Option<Server>> = OnceLock::new();
    SERVER
        .get_or_init(|| {
            let required = std::env::var("HEDPF_REQUIRE_POSTGRES").as_deref() == Ok("1");
            match bin_dir() {
                Some(bin) => Some(start(&bin)),
                None if required => panic!(
                    "HEDPF_REQUIRE_POSTGRES=1, but no PostgreSQL server programs were found \
                     (HEDPF_PG_BIN, /usr/lib/postgresql/*/bin, PATH)"
                ),
                None => {
                    eprintln!(
                        "PostgreSQL is not installed here: the store's tests run on SQLite \
                         alone (set HEDPF_REQUIRE_POSTGRES=1 to make this a failure)"
                    );
                    None
                }
            }
        })
        .as_ref()
}

impl Server {
    /// A new, empty database on the server, as a connection URL.
    pub async fn fresh_database(&self) -> String {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let name = format!(
            "t{}_{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::SeqCst)
        );
        let mut admin = sqlx::PgConnection::connect(&self.url("postgres"))
            .await
            .expect("the test server takes connections");
        sqlx::raw_sql(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
            .execute(&mut admin)
            .await
            .expect("a database is created");
        admin.close().await.ok();
        self.url(&name)
    }

    fn url(&self, database: &str) -> String {
        format!(
            "postgres://postgres@localhost/{database}?host={}&port={}",
            self.socket_dir.display(),
            self.port
        )
    }
}

fn bin_dir() -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os("HEDPF_PG_BIN") {
        return Some(PathBuf::from(dir));
    }
    let mut versions: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let version = e.file_name().to_str()?.parse().ok()?;
            let bin = e.path().join("bin");
            bin.join("initdb").exists().then_some((version, bin))
        })
        .collect();
    versions.sort();
    if let Some((_, bin)) = versions.pop() {
        return Some(bin);
    }
    let found = Command::new("sh")
        .args(["-c", "command -v initdb"])
        .output()
        .ok()?;
    let path = String::from_utf8(found.stdout).ok()?;
    Path::new(path.trim()).parent().map(Path::to_path_buf)
}

/// Runs as `postgres` when this process is root.
fn as_server_user(program: &Path) -> Command {
    if is_root() {
        let mut c = Command::new("runuser");
        c.args(["-u", "postgres", "--"]).arg(program);
        c
    } else {
        Command::new(program)
    }
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| o.stdout.trim_ascii() == b"0")
}

fn start(bin: &Path) -> Server {
    let dir = tempfile::Builder::new()
        .prefix("hedpf-pg")
        .tempdir()
        .expect("a temporary folder")
        .keep(); // removed by the watchdog, after the server stops
    let data = dir.join("data");
    let socket_dir = dir.clone();
    if is_root() {
        let status = Command::new("chown")
            .args(["postgres:"])
            .arg(&dir)
            .status()
            .expect("chown runs");
        assert!(
            status.success(),
            "the postgres user owns the test cluster's folder"
        );
    }
    let init = as_server_user(&bin.join("initdb"))
        .args([
            "-U",
            "postgres",
            "--auth=trust",
            "--no-sync",
            "-E",
            "UTF8",
            "-D",
        ])
        .arg(&data)
        .output();
    if !init.as_ref().is_ok_and(|o| o.status.success()) {
        let _ = std::fs::remove_dir_all(&dir);
        match init {
            Ok(o) => panic!("initdb failed: {}", String::from_utf8_lossy(&o.stderr)),
            Err(e) => panic!("initdb in {} does not run: {e}", bin.display()),
        }
    }
    // The server, under a watchdog that stops it (fast shutdown) once this process is
    // gone; it listens on no TCP address, only on the socket in the cluster's folder.
    let postgres = as_server_user(&bin.join("postgres"));
    let mut argv: Vec<String> = std::iter::once(postgres.get_program())
        .chain(postgres.get_args())
        .map(|a| shell_quote(&a.to_string_lossy()))
        .collect();
    argv.extend(
        [
            "-D",
            &data.to_string_lossy(),
            "-k",
            &socket_dir.to_string_lossy(),
            "-p",
            &PORT.to_string(),
            "-c",
            "listen_addresses=",
            "-c",
            "fsync=off",
            "-c",
            "full_page_writes=off",
            "-c",
            "max_connections=200",
        ]
        .map(shell_quote),
    );
    let log = dir.join("server.log");
    let script = format!(
        "{} > {} 2>&1 & while kill -0 {} 2>/dev/null; do sleep 0.5; done; \
         kill -INT $(head -n 1 {}/postmaster.pid) 2>/dev/null; wait; rm -rf {}",
        argv.join(" "),
        shell_quote(&log.to_string_lossy()),
        std::process::id(),
        shell_quote(&data.to_string_lossy()),
        shell_quote(&dir.to_string_lossy()),
    );
    #[expect(
        clippy::zombie_processes,
        reason = "the watchdog outlives this process by design (it stops the server after it)"
    )]
    Command::new("sh")
        .args(["-c", &script])
        .stdin(std::process::Stdio::null())
        .spawn()
        .expect("the server starts");
    // Ready once it accepts connections (its socket appears while it still recovers).
    let ready = || {
        Command::new(bin.join("pg_isready"))
            .arg("-q")
            .arg("-h")
            .arg(&socket_dir)
            .args(["-p", &PORT.to_string()])
            .status()
            .is_ok_and(|s| s.success())
    };
    let started = Instant::now();
    while !ready() {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the test PostgreSQL did not start within 30 s: {}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Server {
        socket_dir,
        port: PORT,
    }
}

fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}
