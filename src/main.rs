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
        /// Address to listen on: IP:PORT or HOST:PORT [default 127.0.0.1:8080; env HEDPF_BIND].
        #[arg(long, value_parser = hedpf::config::parse_bind)]
        bind: Option<std::net::SocketAddr>,
        /// Folder for the database and frames [default ./hedpf-data; env HEDPF_DATA_DIR].
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// TOML config file, read before the HEDPF_* environment [env HEDPF_CONFIG].
        #[arg(long, env = "HEDPF_CONFIG")]
        config: Option<PathBuf>,
        /// Jobs this process runs at once; 0 makes an API-only node whose jobs `hedpf
        /// worker` processes run [default 1; env HEDPF_WORKERS].
        #[arg(long)]
        workers: Option<usize>,
    },
    /// Run jobs, with no HTTP API: a worker beside `hedpf serve` on the same database
    /// (PostgreSQL, or the same data dir's SQLite file) and the same frames (the same
    /// object store, or the same data dir). Start as many as the machines allow; SIGTERM
    /// lets running jobs finish within jobs.shutdown_grace_secs, then releases them.
    Worker {
        /// Folder for the frames (or, with an object store, the local copies jobs read)
        /// [default ./hedpf-data; env HEDPF_DATA_DIR].
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// TOML config file, read before the HEDPF_* environment [env HEDPF_CONFIG].
        #[arg(long, env = "HEDPF_CONFIG")]
        config: Option<PathBuf>,
        /// Jobs this process runs at once [default 1; env HEDPF_WORKERS].
        #[arg(long)]
        workers: Option<usize>,
    },
    /// Upload a recording to a hedpf service, run a job on it and print its results.
    ///
    /// Makes the recording (or reuses --recording), uploads the frames with progress bars,
    /// seals it, posts the job and follows it with a bar per stage, then prints the
    /// resonances, the MAC diagonal, TRAC per ROI and the warnings. Run the same command
    /// again after an interruption: the upload resumes (only the missing frames are sent)
    /// and the job is not made twice (its Idempotency-Key is derived from the inputs).
    ///
    /// Exit status: 0 success, 2 input refused (here or by the server), 3 job failed,
    /// 4 job cancelled, 5 server unreachable (or failing), 130 interrupted with the job
    /// left running.
    Submit(hedpf::submit::Options),
    /// Print the OpenAPI document.
    Openapi,
    /// Fetch and check the ONNX Runtime library and the FFmpeg program (done
    /// automatically when missing), and with `--edge-model` make that model ready.
    Setup {
        /// An edge model to make ready: `hed-bsds` and `hed-bsds-3` are fetched (the pinned
        /// weights, checked) and converted to ONNX; any model is loaded once to check it.
        /// May be given more than once.
        #[arg(long = "edge-model")]
        edge_models: Vec<String>,
        /// `cuda`: also fetch the CUDA build of ONNX Runtime and the CUDA 13 and cuDNN 9
        /// libraries it needs (about 1.8 GB, each wheel's sha256 checked) into
        /// `.ort/cuda/`, for `edges.provider` "auto" or "cuda".
        #[arg(long)]
        provider: Option<hedpf::onnxruntime::Provider>,
    },
    /// Run one job spec on a folder of frames, a Phantom `.cine` or a video file, without
    /// a server: the displacements document on stdout, progress on stderr.
    Run {
        /// The JobSpec (JSON; `recording_id` is not needed).
        job: PathBuf,
        /// A folder of frames (PNG, TIFF, BMP, JPEG, taken in natural file-name order), a
        /// `.cine` file, or a video file (MP4, AVI, MOV, MKV …, decoded with FFmpeg).
        #[arg(long)]
        frames: PathBuf,
        /// Frame rate of the frames; a `.cine` or video file gives its own (a rate given
        /// here must match it).
        #[arg(long)]
        fps: Option<f64>,
        /// Significant bits of 16-bit frames (12 for a 12-bit camera).
        #[arg(long, default_value_t = 16)]
        bit_depth: u8,
        /// Also write displacements.json, spectra.json, frequencies.json, report.json and
        /// each magnified band's preview strip (magnified-band{B}-{ROI}.png)
        /// (the service's result documents), and its exports: the tables series.csv,
        /// spectra.csv, frequencies.csv, shapes.csv, mac.csv and trac.csv, results.uff
        /// (Universal File Format) and bundle.zip (all of it with plots and a page), into
        /// this folder.
        #[arg(long)]
        results: Option<PathBuf>,
        /// The size of a pixel on the structure, mm: results.uff is then in mm, not px.
        #[arg(long)]
        pixel_size_mm: Option<f64>,
    },
    /// The paper's Table 2 cantilever: analytic and finite-element bending frequencies.
    Beam {
        #[arg(long, default_value_t = 20)]
        elements: usize,
        #[arg(long, default_value_t = 4)]
        modes: usize,
    },
    /// Write a synthetic video with known motion: PNG frames, truth.json and job.json.
    Synth {
        #[arg(long, value_enum)]
        kind: SynthKind,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        frames: Option<usize>,
        #[arg(long)]
        fps: Option<f64>,
        /// Gaussian noise, gray levels.
        #[arg(long)]
        noise: Option<f64>,
        /// Square: amplitude (px) of the diagonal motion.
        #[arg(long)]
        amplitude: Option<f64>,
        /// Square: frequency (Hz) of the motion.
        #[arg(long)]
        frequency: Option<f64>,
        /// σ (px) of the lens's Gaussian blur (default: 0 for the square, 0.5 for the
        /// cantilever).
        #[arg(long)]
        psf: Option<f64>,
        /// Cantilever: modes as FREQ_HZ:TIP_AMPLITUDE_PX[:PHASE_RAD], comma-separated.
        #[arg(long)]
        modes: Option<String>,
        /// Cantilever: a hard part of a real scene (repeat for several): `occluders` (a
        /// dark bar and three thin wires in front of the beam), `hot-spot` (light × 2.2,
        /// clipping, over a quarter of the beam), `distractor` (a bright bar 5 px above
        /// the top edge moving 0.8 px at --distractor-hz), `low-light` (a quarter of the
        /// light; give the noise with --noise).
        #[arg(long, value_enum)]
        hazard: Vec<hedpf::cli::Hazard>,
        /// Cantilever: the distractor's frequency, Hz.
        #[arg(long, default_value_t = 31.0)]
        distractor_hz: f64,
        /// Cantilever: the size of the truth's (and job.json's) ROIs, WIDTHxHEIGHT px
        /// (default 48x32).
        #[arg(long, value_parser = parse_size)]
        roi_size: Option<(u32, u32)>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// API keys of labs, kept hashed in the service's database: `create --lab NAME`
    /// (prints the key, once), `list`, `revoke ID`.
    Keys {
        /// Folder of the database, when it is SQLite [default ./hedpf-data; env HEDPF_DATA_DIR].
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// TOML config file, read before the HEDPF_* environment [env HEDPF_CONFIG].
        #[arg(long, env = "HEDPF_CONFIG")]
        config: Option<PathBuf>,
        #[command(subcommand)]
        command: KeysCommand,
    },
    /// The audit log: who created, sealed, deleted and cancelled what, and when.
    Audit {
        /// Folder of the database, when it is SQLite [default ./hedpf-data; env HEDPF_DATA_DIR].
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// TOML config file, read before the HEDPF_* environment [env HEDPF_CONFIG].
        #[arg(long, env = "HEDPF_CONFIG")]
        config: Option<PathBuf>,
        /// Only this lab's lines.
        #[arg(long)]
        lab: Option<String>,
        /// The newest this many lines.
        #[arg(long, default_value_t = 50)]
        limit: u32,
    },
    /// Edge models.
    EdgeModel {
        #[command(subcommand)]
        command: EdgeModelCommand,
    },
}

fn parse_size(text: &str) -> Result<(u32, u32), String> {
    let (w, h) = text
        .split_once(['x', 'X', '×'])
        .ok_or_else(|| format!("{text:?}: give WIDTHxHEIGHT, e.g. 15x16"))?;
    let n = |v: &str| {
        v.trim()
            .parse::<u32>()
            .ok()
            .filter(|n| (3..=4096).contains(n))
            .ok_or_else(|| format!("{text:?}: sizes are whole pixels, 3 to 4096"))
    };
    Ok((n(w)?, n(h)?))
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SynthKind {
    Square,
    Cantilever,
}

#[derive(Subcommand)]
enum KeysCommand {
    /// A new key of a lab; the key is printed once and kept only as its sha256.
    Create {
        /// The lab the key's recordings and jobs belong to.
        #[arg(long)]
        lab: String,
        /// An admin key: sees (and acts on) every lab's recordings and jobs.
        #[arg(long)]
        admin: bool,
    },
    /// Every key: id, lab, kind, when made, whether revoked.
    List,
    /// Revokes a key: it is refused from the next request on.
    Revoke { id: String },
}

#[derive(Subcommand)]
enum EdgeModelCommand {
    /// Write the built-in model's ONNX file (committed as models/builtin-edges.onnx).
    WriteBuiltin {
        #[arg(long, default_value = "models/builtin-edges.onnx")]
        out: PathBuf,
    },
}

/// The configuration (file, then environment), with the flags every service command
/// shares applied over it.
fn load_config(
    file: Option<PathBuf>,
    data_dir: Option<PathBuf>,
    workers: Option<usize>,
) -> anyhow::Result<Config> {
    let mut config = Config::load(file.as_deref())?;
    if let Some(dir) = data_dir {
        config.data_dir = dir;
    }
    if let Some(n) = workers {
        config.jobs.workers = n;
    }
    Ok(config)
}

/// Installs the tools the config names (before anything looks for them) and loads ONNX
/// Runtime, for the commands that run jobs.
async fn prepare_tools(config: &Config) -> anyhow::Result<()> {
    config.tools.clone().install();
    hedpf::onnxruntime::choose_provider(config.edges.provider);
    let runtime = load_runtime().await?;
    tracing::info!(
        "ONNX Runtime loaded from {}; edge models run on the {} ({})",
        runtime.path.display(),
        runtime.device(),
        runtime.detail
    );
    Ok(())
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
            workers,
        } => {
            let mut config = load_config(config, data_dir, workers)?;
            if let Some(bind) = bind {
                config.bind = bind;
            }
            prepare_tools(&config).await?;
            let app = Application::build(config).await?;
            tracing::info!("hedpf listening on http://{}", app.local_addr());
            app.run_until_stopped(shutdown_signal()).await?;
        }
        Command::Worker {
            data_dir,
            config,
            workers,
        } => {
            let config = load_config(config, data_dir, workers)?;
            prepare_tools(&config).await?;
            hedpf::app::run_worker(config, shutdown_signal()).await?;
        }
        Command::Submit(options) => {
            let json = options.json;
            match hedpf::submit::run(options).await {
                Ok(summary) if json => println!(
                    "{}",
                    serde_json::to_string_pretty(&summary).expect("a summary serialises")
                ),
                Ok(summary) => print!("{}", summary.table()),
                Err(e) => {
                    eprintln!("error: {e}");
                    std::process::exit(e.exit_code());
                }
            }
        }
        Command::Openapi => print!("{}", hedpf::api::openapi_json()),
        Command::Run {
            job,
            frames,
            fps,
            bit_depth,
            results,
            pixel_size_mm,
        } => {
            if let Some(p) = pixel_size_mm
                && !(p.is_finite() && p > 0.0)
            {
                anyhow::bail!("--pixel-size-mm: must be a number greater than 0, got {p}");
            }
            let text = std::fs::read_to_string(&job)
                .map_err(|e| anyhow::anyhow!("{}: {e}", job.display()))?;
            let spec_json = text.clone();
            let out = tokio::task::spawn_blocking(move || {
                hedpf::cli::run_job(&text, &frames, fps, bit_depth)
            })
            .await??;
            if let Some(dir) = results {
                std::fs::create_dir_all(&dir)?;
                for (name, text) in [
                    ("displacements.json", &out.displacements),
                    ("spectra.json", &out.modal.spectra),
                    ("frequencies.json", &out.modal.frequencies),
                    ("report.json", &out.modal.report),
                ] {
                    std::fs::write(dir.join(name), text)?;
                }
                for (name, text) in hedpf::cli::exports(&spec_json, &out, pixel_size_mm)? {
                    std::fs::write(dir.join(name), text)?;
                }
                for p in &out.previews {
                    std::fs::write(
                        dir.join(format!("magnified-band{}-{}.png", p.band, p.roi)),
                        &p.png,
                    )?;
                }
            }
            println!("{}", out.displacements);
        }
        Command::Beam { elements, modes } => {
            anyhow::ensure!(
                (1..=200).contains(&elements) && (1..=2 * elements).contains(&modes),
                "--elements must be 1 to 200 and --modes 1 to twice the elements"
            );
            print!("{}", hedpf::cli::beam_table(elements, modes));
        }
        Command::Synth {
            kind,
            out,
            frames,
            fps,
            noise,
            amplitude,
            frequency,
            modes,
            psf,
            hazard,
            distractor_hz,
            roi_size,
            seed,
        } => {
            let params = hedpf::cli::SynthParams {
                frames,
                fps,
                noise,
                amplitude,
                frequency,
                modes,
                psf,
                hazards: hazard,
                distractor_hz,
                roi_size,
                seed,
            };
            let kind = match kind {
                SynthKind::Square => "square",
                SynthKind::Cantilever => "cantilever",
            };
            let truth = tokio::task::spawn_blocking(move || hedpf::cli::synth(kind, &params, &out))
                .await??;
            eprintln!(
                "wrote {} frames of {}×{} at {} fps",
                truth.frame_count, truth.width, truth.height, truth.fps
            );
        }
        Command::Keys {
            data_dir,
            config,
            command,
        } => {
            let config = load_config(config, data_dir, None)?;
            let action = match command {
                KeysCommand::Create { lab, admin } => hedpf::app::KeysAction::Create { lab, admin },
                KeysCommand::List => hedpf::app::KeysAction::List,
                KeysCommand::Revoke { id } => hedpf::app::KeysAction::Revoke { id },
            };
            hedpf::app::keys(&config, action).await?;
        }
        Command::Audit {
            data_dir,
            config,
            lab,
            limit,
        } => {
            let config = load_config(config, data_dir, None)?;
            hedpf::app::audit(&config, lab.as_deref(), limit).await?;
        }
        Command::EdgeModel {
            command: EdgeModelCommand::WriteBuiltin { out },
        } => {
            std::fs::write(&out, hedpf::edges::builtin::onnx_bytes())?;
            eprintln!("wrote {}", out.display());
        }
        Command::Setup {
            edge_models,
            provider,
        } => {
            if provider == Some(hedpf::onnxruntime::Provider::Cuda) {
                let dir = hedpf::onnxruntime::cuda::project_dir();
                let python = hedpf::tools::ToolsConfig::current().python.clone();
                let at = dir.clone();
                tokio::task::spawn_blocking(move || hedpf::onnxruntime::cuda::fetch(&at, &python))
                    .await?
                    .map_err(|e| anyhow::anyhow!("the CUDA runtime could not be fetched: {e}"))?;
                println!(
                    "ONNX Runtime {} for CUDA ready at {}",
                    hedpf::onnxruntime::VERSION,
                    dir.display()
                );
                if let Err(why) = hedpf::onnxruntime::cuda::driver() {
                    println!("but {why}; with edges.provider \"auto\" models run on the CPU here");
                }
            }
            let runtime = load_runtime().await?;
            println!(
                "ONNX Runtime {} ready at {}; edge models run on the {} ({})",
                hedpf::onnxruntime::VERSION,
                runtime.path.display(),
                runtime.device(),
                runtime.detail
            );
            let ffmpeg = tokio::task::spawn_blocking(hedpf::ffmpeg::ensure)
                .await?
                .map_err(anyhow::Error::msg)?;
            println!(
                "FFmpeg {} ready at {}",
                hedpf::ffmpeg::VERSION,
                ffmpeg.display()
            );
            for name in edge_models {
                let registry = Config::load(None)?.edges.registry()?;
                // Fetches and converts a provisioned model if needed; loading it checks that
                // ONNX Runtime accepts the graph.
                let name = tokio::task::spawn_blocking(move || registry.get(&name).map(|_| name))
                    .await??;
                println!("edge model {name} ready");
            }
        }
    }
    Ok(())
}

/// Finds (fetching if needed) and loads ONNX Runtime, off the async threads.
async fn load_runtime() -> anyhow::Result<&'static hedpf::onnxruntime::Runtime> {
    tokio::task::spawn_blocking(hedpf::onnxruntime::init)
        .await?
        .map_err(anyhow::Error::msg)
}
