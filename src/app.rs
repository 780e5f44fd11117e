//! Builds the service from a [`Config`]: store, router, listener; serves until a shutdown
//! signal, then lets requests in flight finish.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;

use tokio::net::TcpListener;

use tokio_util::sync::CancellationToken;

use crate::api::{self, AppState};
use crate::config::Config;
use crate::queue::Queue;
use crate::store::Store;
use crate::vision::edges::Registry;

pub struct Application {
    listener: TcpListener,
    state: AppState,
}

impl Application {
    /// Opens the data dir (applying migrations) and binds the listener.
    pub async fn build(config: Config) -> anyhow::Result<Self> {
        config.validate()?;
        let store = Store::open(&config.data_dir).await?;
        let models = tokio::task::spawn_blocking(|| {
            crate::onnxruntime::init().map_err(anyhow::Error::msg)?;
            Registry::new(&crate::cli::edge_model_paths(), crate::cli::threads())
                .map_err(anyhow::Error::from)
        })
        .await??;
        let queue = Arc::new(Queue::new(
            store.clone(),
            config.jobs,
            config.limits,
            Arc::new(models),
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
        let router = api::router(self.state);
        let signal = stop.clone();
        let result = axum::serve(self.listener, router)
            .with_graceful_shutdown(async move {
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
