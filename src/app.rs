//! Builds the service from a [`Config`]: store, router, listener; serves until a shutdown
//! signal, then lets requests in flight finish.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;

use tokio_util::sync::CancellationToken;

use crate::api::{self, AppState};
use crate::config::{Config, ConfigError, HttpConfig};
use crate::ingest::FrameFiles;
use crate::objects::ObjectFrames;
use crate::queue::Queue;
use crate::store::{NewAudit, PgStore, SqliteStore, Store};
use crate::tools::ToolsConfig;

pub struct Application {
    listener: TcpListener,
    state: AppState,
}

impl Application {
    /// Opens the data dir (applying migrations) and binds the listener.
    pub async fn build(config: Config) -> anyhow::Result<Self> {
        let open = match config.validate() {
            Err(ConfigError::OpenWithoutKeys(addr)) => Some(addr),
            other => {
                other?;
                None
            }
        };
        crate::ingest::decode::budget::set_capacity(config.limits.max_decode_bytes);
        if !config.tools.clone().install() && ToolsConfig::current() != &config.tools {
            tracing::warn!(
                "this process already uses the tools {:?}; {:?} is not applied",
                ToolsConfig::current(),
                config.tools
            );
        }
        crate::onnxruntime::choose_provider(config.edges.provider);
        let store = open_store(&config, Role::Api).await?;
        if let Some(addr) = open
            && !store.has_keys().await?
        {
            store.close().await;
            return Err(ConfigError::OpenWithoutKeys(addr).into());
        }
        let queue = Arc::new(Queue::new(
            store.clone(),
            config.jobs,
            config.limits,
            Arc::new(load_models(&config).await?),
        ));
        let listener = TcpListener::bind(config.bind)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", config.bind))?;
        Ok(Self {
            listener,
            state: AppState {
                store,
                config: Arc::new(config),
                queue,
                shutdown: CancellationToken::new(),
            },
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.listener
            .local_addr()
            .expect("a bound listener has an address")
    }

    pub fn port(&self) -> u16 {
        self.local_addr().port()
    }

    /// Serves (and runs the job workers) until `shutdown` resolves; then stops claiming
    /// jobs, lets running ones finish within the grace period (releasing the rest back to
    /// the queue), drains connections and closes the database.
    pub async fn run_until_stopped(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let store = self.state.store.clone();
        let stop = self.state.shutdown.clone();
        let workers = tokio::spawn(self.state.queue.clone().run(stop.clone()));
        let http = self.state.config.http;
        let router = api::router(self.state);
        let signal = stop.clone();
        let result = serve(self.listener, router, http, async move {
            shutdown.await;
            signal.cancel();
        })
        .await;
        stop.cancel();
        if let Err(e) = workers.await {
            tracing::error!("job workers: {e}");
        }
        store.close().await;
        result
    }
}

/// What a process is to the data dir and the queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// `hedpf serve`: takes uploads (it clears the data dir's `tmp/` at start and removes
    /// frame files no row references) and runs `jobs.workers` workers.
    Api,
    /// `hedpf worker`: runs jobs only, beside an API process on the same database and
    /// frames (the same data dir, or the same object store).
    Worker,
}

/// The store `config` names (SQLite in the data dir, or PostgreSQL), with its frames in
/// the data dir or the object store.
pub async fn open_store(config: &Config, role: Role) -> anyhow::Result<Store> {
    std::fs::create_dir_all(&config.data_dir)?;
    let mut files = match role {
        Role::Api => FrameFiles::open(&config.data_dir)?,
        Role::Worker => FrameFiles::attach(&config.data_dir)?,
    };
    if config.object_store.bucket.is_some() {
        let objects = ObjectFrames::connect(&config.object_store)
            .await
            .map_err(|e| anyhow::anyhow!("cannot use the object store: {e}"))?;
        files = files.with_objects(objects, config.object_store.cache_mib << 20);
    }
    Ok(match config.database.url.as_deref() {
        Some(url) => Arc::new(PgStore::open_with(url, files).await?),
        None => {
            let mut sqlite = SqliteStore::open_with(&config.data_dir, files).await?;
            sqlite.crash_after_rename(config.crash_after_frame_rename);
            Arc::new(sqlite)
        }
    })
}

/// The edge models `config` names, with ONNX Runtime loaded for them.
async fn load_models(config: &Config) -> anyhow::Result<crate::models::Registry> {
    let edges = config.edges.clone();
    tokio::task::spawn_blocking(move || {
        let runtime = crate::onnxruntime::init().map_err(anyhow::Error::msg)?;
        let registry = edges.registry()?;
        // The built-in model's session now, so that a provider that refuses it (CUDA
        // asked for, no device) stops the start rather than the first job.
        registry.get("builtin")?;
        tracing::info!(
            "edge models run on the {} (edges.provider {}: {})",
            runtime.device(),
            runtime.requested.as_str(),
            runtime.detail
        );
        Ok(registry)
    })
    .await?
}

/// `hedpf worker`: runs `config.jobs.workers` job workers (and the lease sweeper) on the
/// store `config` names, with no HTTP API, until `shutdown` resolves; then drains as
/// [`Application::run_until_stopped`] does.
pub async fn run_worker(
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    // A worker listens on nothing: the listener's rule is not its own.
    match config.validate() {
        Ok(()) | Err(ConfigError::OpenWithoutKeys(_)) => {}
        Err(e) => return Err(e.into()),
    }
    if config.jobs.workers == 0 {
        anyhow::bail!("configuration: a worker process needs jobs.workers of at least 1");
    }
    crate::ingest::decode::budget::set_capacity(config.limits.max_decode_bytes);
    config.tools.clone().install();
    crate::onnxruntime::choose_provider(config.edges.provider);
    let store = open_store(&config, Role::Worker).await?;
    let queue = Arc::new(Queue::new(
        store.clone(),
        config.jobs,
        config.limits,
        Arc::new(load_models(&config).await?),
    ));
    let stop = CancellationToken::new();
    let workers = tokio::spawn(queue.run(stop.clone()));
    tracing::info!(
        "hedpf worker running {} job worker(s), no HTTP API",
        config.jobs.workers
    );
    shutdown.await;
    stop.cancel();
    if let Err(e) = workers.await {
        tracing::error!("job workers: {e}");
    }
    store.close().await;
    Ok(())
}

/// What `hedpf keys` does.
#[derive(Debug, Clone)]
pub enum KeysAction {
    /// A new key of `lab` (an admin key sees every lab); the key is printed once.
    Create {
        lab: String,
        admin: bool,
    },
    List,
    Revoke {
        id: String,
    },
}

/// `hedpf keys`: manages the labs' API keys in the store `config` names, printing to
/// stdout. A key is 32 random bytes from the operating system, shown once; the store
/// keeps its sha256.
pub async fn keys(config: &Config, action: KeysAction) -> anyhow::Result<()> {
    let store = open_store(config, Role::Worker).await?;
    let result = async {
        match action {
            KeysAction::Create { lab, admin } => {
                let lab = lab.trim();
                if lab.is_empty() || lab.len() > 100 || lab.chars().any(char::is_control) {
                    anyhow::bail!("--lab: a name of 1 to 100 characters, no control characters");
                }
                let mut secret = [0u8; 32];
                std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom")?, &mut secret)?;
                let key = format!("hedpf_{}", hex::encode(secret));
                let row = store
                    .create_key(lab, admin, &crate::api::auth::key_hash(&key))
                    .await?;
                store
                    .audit(NewAudit {
                        key_id: None,
                        lab: row.lab.clone(),
                        action: "key.created",
                        target: row.id.clone(),
                    })
                    .await?;
                println!(
                    "key {} of lab {:?}{}",
                    row.id,
                    row.lab,
                    if admin {
                        " (admin: sees every lab)"
                    } else {
                        ""
                    }
                );
                println!("{key}");
                eprintln!("the key is shown this once; the service keeps only its sha256");
            }
            KeysAction::List => {
                for k in store.keys().await? {
                    let state = match &k.revoked_at {
                        Some(at) => format!("revoked {at}"),
                        None => "active".into(),
                    };
                    println!(
                        "{}\t{}\t{}\tcreated {}\t{state}",
                        k.id,
                        k.lab,
                        if k.admin { "admin" } else { "lab" },
                        k.created_at
                    );
                }
            }
            KeysAction::Revoke { id } => {
                let row = store.revoke_key(&id).await?;
                store
                    .audit(NewAudit {
                        key_id: None,
                        lab: row.lab.clone(),
                        action: "key.revoked",
                        target: row.id.clone(),
                    })
                    .await?;
                println!("key {} of lab {:?} revoked", row.id, row.lab);
            }
        }
        Ok(())
    }
    .await;
    store.close().await;
    result
}

/// `hedpf audit`: the newest `limit` lines of the audit log, of one lab or of all.
pub async fn audit(config: &Config, lab: Option<&str>, limit: u32) -> anyhow::Result<()> {
    let store = open_store(config, Role::Worker).await?;
    let lines = store.audit_log(lab, limit).await;
    store.close().await;
    for a in lines? {
        println!(
            "{}\t{}\t{}\t{}\t{}",
            a.at,
            a.lab,
            a.key_id.as_deref().unwrap_or("-"),
            a.action,
            a.target
        );
    }
    Ok(())
}

/// Accepts connections and serves `router` on each until `shutdown` resolves, then
/// stops accepting and waits (30 s at most) for the connections to finish their requests. A connection
/// that sends no complete request head within `http.header_timeout_secs` of being ready
/// for one (new, or idle between requests) is closed.
async fn serve(
    listener: TcpListener,
    router: axum::Router,
    http: HttpConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use hyper_util::rt::{TokioIo, TokioTimer};
    use tower::ServiceExt;

    let mut builder = hyper::server::conn::http1::Builder::new();
    builder.timer(TokioTimer::new());
    builder.header_read_timeout(
        (http.header_timeout_secs > 0.0).then(|| Duration::from_secs_f64(http.header_timeout_secs)),
    );
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let (stream, peer) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(e) => {
                    // Out of descriptors or a connection reset before it was accepted:
                    // keep serving the others.
                    tracing::warn!("accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        let _ = stream.set_nodelay(true);
        let service = hyper_util::service::TowerToHyperService::new(router.clone().map_request(
            |request: axum::http::Request<hyper::body::Incoming>| {
                request.map(axum::body::Body::new)
            },
        ));
        let connection = graceful.watch(builder.serve_connection(TokioIo::new(stream), service));
        tokio::spawn(async move {
            if let Err(e) = connection.await {
                tracing::debug!("connection from {peer}: {e}");
            }
        });
    }
    drop(listener);
    // Requests in flight finish; a client that keeps its connection busy past this is
    // cut off, so that SIGTERM always stops the process.
    const DRAIN: Duration = Duration::from_secs(30);
    if tokio::time::timeout(DRAIN, graceful.shutdown())
        .await
        .is_err()
    {
        tracing::warn!(
            "connections still open {} s after shutdown began; closing them",
            DRAIN.as_secs()
        );
    }
    Ok(())
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = terminate => {},
    }
    tracing::info!("shutdown signal received; finishing requests in flight");
}
