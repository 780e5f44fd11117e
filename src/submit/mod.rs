//! `hedpf submit`: a lab station's client. It uploads a recording (resuming one that was
//! interrupted), seals it, posts a job with an Idempotency-Key derived from its inputs,
//! follows the job's event stream with a bar per stage, and prints the results as a
//! table (or JSON), writing every document and export with `--out`.

mod follow;
mod source;
mod summary;
mod upload;

use std::path::PathBuf;
use std::time::Duration;

use reqwest::{Method, RequestBuilder, Response, StatusCode};
use serde_json::Value;

pub use summary::Summary;

/// Why `hedpf submit` stopped short, each with its own exit status.
#[derive(Debug, thiserror::Error)]
pub enum Failure {
    /// Bad arguments or files here, or the server refused the request (a 4xx).
    #[error("{0}")]
    Refused(String),
    /// The job ran and failed.
    #[error("{0}")]
    JobFailed(String),
    /// The job was cancelled (asked here, or elsewhere).
    #[error("{0}")]
    Cancelled(String),
    /// No answer from the server, or an answer it should not give (a 5xx).
    #[error("{0}")]
    Unreachable(String),
    /// Ctrl-C while the job ran, left running.
    #[error("{0}")]
    Interrupted(String),
}

impl Failure {
    /// The exit status: 2 refused, 3 job failed, 4 cancelled, 5 server unreachable,
    /// 130 interrupted (0 is success).
    pub fn exit_code(&self) -> i32 {
        match self {
            Self::Refused(_) => 2,
            Self::JobFailed(_) => 3,
            Self::Cancelled(_) => 4,
            Self::Unreachable(_) => 5,
            Self::Interrupted(_) => 130,
        }
    }
}

impl From<std::io::Error> for Failure {
    fn from(e: std::io::Error) -> Self {
        Self::Refused(e.to_string())
    }
}

/// What `hedpf submit` was asked to do (its command line).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Options {
    /// A folder of frames (PNG, TIFF, BMP, JPEG; natural file-name order), a Photron
    /// .cih/.cihx (its .mraw beside it), a Phantom .cine or a video file.
    pub source: PathBuf,
    /// The service's address.
    #[arg(long, env = "HEDPF_SERVER", default_value = "http://127.0.0.1:8080")]
    pub server: String,
    /// API key, sent as the bearer token.
    #[arg(long, env = "HEDPF_API_KEY", hide_env_values = true)]
    pub key: Option<String>,
    /// Frames per second (needed for a folder or a video; a camera file's header gives it).
    #[arg(long)]
    pub fps: Option<f64>,
    /// The recording's name [default: the source's file name].
    #[arg(long)]
    pub name: Option<String>,
    /// Size of a pixel on the structure, mm (exports in mm).
    #[arg(long)]
    pub pixel_size_mm: Option<f64>,
    /// Upload into this recording (or, if sealed, use it as it is) instead of making one.
    #[arg(long)]
    pub recording: Option<String>,
    /// An ROI, NAME:X,Y,W,H in pixels (repeat for several); replaces --job's ROIs.
    #[arg(long = "roi", value_name = "NAME:X,Y,W,H")]
    pub rois: Vec<String>,
    /// A JSON file of ROIs: a list, or an object with `rois` (a job.json does).
    #[arg(long = "rois", value_name = "FILE.json")]
    pub rois_file: Option<PathBuf>,
    /// A band to magnify, LOW:HIGH:ALPHA (Hz, Hz, gain; repeat for several).
    #[arg(long = "band", value_name = "LOW:HIGH:ALPHA")]
    pub bands: Vec<String>,
    /// hed-pf, pme, threshold or template.
    #[arg(long)]
    pub method: Option<String>,
    /// Particles per ROI (M).
    #[arg(long)]
    pub particles: Option<u32>,
    /// The edge model to use (GET /v1/edge-models lists them).
    #[arg(long)]
    pub edge_model: Option<String>,
    /// A job spec to start from (its recording_id is replaced); the options above
    /// override its fields.
    #[arg(long, value_name = "FILE.json")]
    pub job: Option<PathBuf>,
    /// Write every result document, the CSV tables, results.uff, bundle.zip and the
    /// magnified preview strips into this folder.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the summary as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// On Ctrl-C while the job runs, cancel it without asking.
    #[arg(long)]
    pub cancel_on_interrupt: bool,
    /// Upload at most this many bytes a second (suffixes K, M, G: 1024-based).
    #[arg(long, value_parser = parse_rate, value_name = "BYTES")]
    pub limit_rate: Option<u64>,
}

/// `100000`, `64K`, `2M`, `1G` (1024-based) as bytes.
fn parse_rate(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let (number, unit) = match t.char_indices().last() {
        Some((i, c)) if c.is_ascii_alphabetic() => (&t[..i], c.to_ascii_uppercase()),
        _ => (t, ' '),
    };
    let scale: u64 = match unit {
        ' ' => 1,
        'K' => 1 << 10,
        'M' => 1 << 20,
        'G' => 1 << 30,
        _ => {
            return Err(format!(
                "{text:?}: a number of bytes, with K, M or G after it"
            ));
        }
    };
    number
        .trim()
        .parse::<u64>()
        .ok()
        .and_then(|n| n.checked_mul(scale))
        .filter(|&n| n > 0)
        .ok_or_else(|| {
            format!("{text:?}: a number of bytes greater than 0, with K, M or G after it")
        })
}

/// The service at `base`, with its key.
#[derive(Clone)]
pub(crate) struct Api {
    http: reqwest::Client,
    base: String,
    key: Option<String>,
}

impl Api {
    fn new(base: &str, key: Option<String>) -> Result<Self, Failure> {
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(10))
            .build()
            .map_err(|e| Failure::Refused(format!("cannot make an HTTP client: {e}")))?;
        Ok(Self {
            http,
            base: base.trim_end_matches('/').to_owned(),
            key,
        })
    }

    pub(crate) fn request(&self, method: Method, path: &str) -> RequestBuilder {
        let r = self.http.request(method, format!("{}{path}", self.base));
        match &self.key {
            Some(k) => r.bearer_auth(k),
            None => r,
        }
    }

    /// Sends `r`; a 4xx becomes `Refused` with the problem's code and detail, a 5xx or
    /// no answer `Unreachable`.
    pub(crate) async fn send(&self, r: RequestBuilder, what: &str) -> Result<Response, Failure> {
        let response = r.send().await.map_err(|e| self.unreachable(what, e))?;
        let status = response.status();
        if status.is_success() {
            return Ok(response);
        }
        let text = response.text().await.unwrap_or_default();
        let problem = serde_json::from_str::<Value>(&text).ok();
        let said = problem
            .as_ref()
            .map(|p| {
                format!(
                    "{} ({}): {}",
                    status.as_u16(),
                    p["code"].as_str().unwrap_or("?"),
                    p["detail"].as_str().unwrap_or(&text)
                )
            })
            .unwrap_or_else(|| format!("{}: {text}", status.as_u16()));
        if status.is_client_error() {
            let hint = if status == StatusCode::UNAUTHORIZED {
                " (give the key with --key or HEDPF_API_KEY)"
            } else {
                ""
            };
            Err(Failure::Refused(format!("{what}: refused, {said}{hint}")))
        } else {
            Err(Failure::Unreachable(format!(
                "{what}: the server failed, {said}"
            )))
        }
    }

    pub(crate) async fn json(&self, r: RequestBuilder, what: &str) -> Result<Value, Failure> {
        let response = self.send(r, what).await?;
        response.json().await.map_err(|e| self.unreachable(what, e))
    }

    pub(crate) fn unreachable(&self, what: &str, e: reqwest::Error) -> Failure {
        // The innermost cause says most (e.g. "Connection refused").
        let mut cause: &dyn std::error::Error = &e;
        while let Some(inner) = cause.source() {
            cause = inner;
        }
        Failure::Unreachable(format!(
            "{what}: no answer from the server at {}: {cause}",
            self.base
        ))
    }
}

/// Runs `hedpf submit`: the summary of the succeeded job, or why it stopped.
pub async fn run(options: Options) -> Result<Summary, Failure> {
    let api = Api::new(&options.server, options.key.clone())?;
    let bars = indicatif::MultiProgress::with_draw_target(
        indicatif::ProgressDrawTarget::stderr_with_hz(8),
    );
    let source = source::Source::open(&options)?;
    let spec = source::job_spec(&options)?;
    let uploaded = upload::upload(&api, &options, &source, &bars).await?;
    let mut spec = spec;
    spec["recording_id"] = Value::String(uploaded.recording.clone());
    // Ctrl-C from here on is ours (during the upload it ends the process, and a rerun
    // resumes): the handler is in place before the job exists.
    let interrupts = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())
        .map_err(|e| Failure::Refused(format!("cannot watch for Ctrl-C: {e}")))?;
    let job = follow::submit_job(&api, &spec).await?;
    let job = follow::follow(&api, &options, job, &bars, interrupts).await?;
    summary::collect(&api, &options, uploaded, job).await
}

#[cfg(test)]
mod tests {
    use super::parse_rate;

    #[test]
    fn rates_take_binary_suffixes() {
        assert_eq!(parse_rate("1000"), Ok(1000));
        assert_eq!(parse_rate("64K"), Ok(64 << 10));
        assert_eq!(parse_rate("2m"), Ok(2 << 20));
        assert_eq!(parse_rate("1G"), Ok(1 << 30));
        for bad in ["0", "", "K", "3X", "-1", "99999999999G"] {
            assert!(parse_rate(bad).is_err(), "{bad}");
        }
    }
}
