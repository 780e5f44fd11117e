use std::path::PathBuf;

use clap::{Parser, Subcommand};
use hedpf::app::{Application, shutdown_signal};
use hedpf::config::Config;

/// hedpf: measure structural vibration from high-speed camera recordings.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP service.
    Serve {
        /// Address to listen on [default 127.0.0.1:8080; env HEDPF_BIND].
        #[arg(long)]
        bind: Option<std::net::SocketAddr>,
        /// Folder for the database and frames [default ./hedpf-data; env HEDPF_DATA_DIR].
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// TOML config file, read before the HEDPF_* environment [env HEDPF_CONFIG].
        #[arg(long, env = "HEDPF_CONFIG")]
        config: Option<PathBuf>,
    },
    /// Print the OpenAPI document.
    Openapi,
    /// Fetch and check the ONNX Runtime library (done automatically when missing).
    Setup,
    /// Edge models.
    EdgeModel {
        #[command(subcommand)]
        command: EdgeModelCommand,
    },
}

#[derive(Subcommand)]
enum EdgeModelCommand {
    /// Write the built-in model's ONNX file (committed as models/builtin-edges.onnx).
    WriteBuiltin {
        #[arg(long, default_value = "models/builtin-edges.onnx")]
        out: PathBuf,
    },
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("HEDPF_LOG")
                .unwrap_or_else(|_| "hedpf=info,tower_http=info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Serve {
            bind,
            data_dir,
            config,
        } => {
            let mut config = Config::load(config.as_deref())?;
            if let Some(bind) = bind {
                config.bind = bind;
            }
            if let Some(dir) = data_dir {
                config.data_dir = dir;
            }
            let runtime = tokio::task::spawn_blocking(hedpf::onnxruntime::init)
                .await?
                .map_err(anyhow::Error::msg)?;
            tracing::info!("ONNX Runtime loaded from {}", runtime.path.display());
            let app = Application::build(config).await?;
            tracing::info!("hedpf listening on http://{}", app.local_addr());
            app.run_until_stopped(shutdown_signal()).await?;
        }
        Command::Openapi => print!("{}", hedpf::api::openapi_json()),
        Command::EdgeModel {
            command: EdgeModelCommand::WriteBuiltin { out },
        } => {
            std::fs::write(&out, hedpf::vision::edges::builtin::onnx_bytes())?;
            eprintln!("wrote {}", out.display());
        }
        Command::Setup => {
            let runtime = tokio::task::spawn_blocking(hedpf::onnxruntime::init)
                .await?
                .map_err(anyhow::Error::msg)?;
            println!(
                "ONNX Runtime {} ready at {}",
                hedpf::onnxruntime::VERSION,
                runtime.path.display()
            );
        }
    }
    Ok(())
}
