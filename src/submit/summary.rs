//! A succeeded job's results as `hedpf submit` prints them (a table, or JSON with
//! `--json`): the resonances, the MAC diagonal, TRAC per ROI and the warnings; and with
//! `--out` every document and export written to a folder.

use std::fmt::Write as _;

use reqwest::Method;
use serde::Serialize;
use serde_json::Value;

use super::upload::Uploaded;
use super::{Api, Failure, Options};
use crate::report::{bundle, csv, uff};

/// What `hedpf submit --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub job: String,
    pub recording: String,
    pub upload: Uploaded,
    pub method: String,
    pub frames: u64,
    /// The resonances (`frequencies.peaks`).
    pub resonances: Vec<Value>,
    /// MAC of mode k with reference shape k, for each k both have.
    pub mac_diagonal: Vec<f64>,
    /// `report.trac`.
    pub trac: Vec<Value>,
    /// The recording's warnings, series left out and why, and ROIs not judged good.
    pub warnings: Vec<String>,
    /// Files written with `--out`.
    pub written: Vec<String>,
}

async fn text(api: &Api, path: &str) -> Result<bytes::Bytes, Failure> {
    let response = api
        .send(api.request(Method::GET, path), &format!("reading {path}"))
        .await?;
    response
        .bytes()
        .await
        .map_err(|e| api.unreachable(&format!("reading {path}"), e))
}

fn parse(bytes: &[u8], what: &str) -> Result<Value, Failure> {
    serde_json::from_slice(bytes)
        .map_err(|e| Failure::Unreachable(format!("the server's {what} is not JSON: {e}")))
}

/// Reads the results of `job`, writes them under `--out`, prints the table or JSON.
pub(super) async fn collect(
    api: &Api,
    options: &Options,
    upload: Uploaded,
    job: Value,
) -> Result<Summary, Failure> {
    let id = job["id"].as_str().unwrap_or_default().to_owned();
    let mut documents = Vec::new();
    for name in ["displacements", "spectra", "frequencies", "report"] {
        documents.push((name, text(api, &format!("/v1/jobs/{id}/{name}")).await?));
    }
    let displacements = parse(&documents[0].1, "displacements")?;
    let frequencies = parse(&documents[2].1, "frequencies")?;
    let report = parse(&documents[3].1, "report")?;

    let mut written = Vec::new();
    if let Some(dir) = &options.out {
        let write = |name: &str, bytes: &[u8]| -> Result<String, Failure> {
            let path = dir.join(name);
            std::fs::write(&path, bytes)
                .map_err(|e| Failure::Refused(format!("{}: {e}", path.display())))?;
            Ok(path.display().to_string())
        };
        std::fs::create_dir_all(dir)
            .map_err(|e| Failure::Refused(format!("{}: {e}", dir.display())))?;
        for (name, bytes) in &documents {
            written.push(write(&format!("{name}.json"), bytes)?);
        }
        for name in csv::NAMES.into_iter().chain([uff::NAME, bundle::NAME]) {
            let bytes = text(api, &format!("/v1/jobs/{id}/exports/{name}")).await?;
            written.push(write(name, &bytes)?);
        }
        let bands = job["spec"]["bands"].as_array().map_or(0, Vec::len);
        let rois: Vec<&str> = job["spec"]["rois"]
            .as_array()
            .map(|r| r.iter().filter_map(|r| r["name"].as_str()).collect())
            .unwrap_or_default();
        for band in 0..bands {
            for roi in &rois {
                let path = format!("/v1/jobs/{id}/magnified?band={band}&roi={}", encode(roi));
                let png = text(api, &path).await?;
                written.push(write(&format!("magnified-band{band}-{roi}.png"), &png)?);
            }
        }
    }

    let mut warnings: Vec<String> = upload
        .warnings
        .iter()
        .map(|w| format!("recording: {}", w["message"].as_str().unwrap_or("")))
        .collect();
    for s in displacements["series"].as_array().into_iter().flatten() {
        let verdict = s["assessment"]["verdict"].as_str().unwrap_or("good");
        if verdict != "good" {
            let band = s["band"]
                .as_u64()
                .map(|b| format!(" band {b}"))
                .unwrap_or_default();
            let why: Vec<&str> = s["assessment"]["findings"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|f| f["message"].as_str())
                .collect();
            warnings.push(format!(
                "{}{band}: {verdict}: {}",
                s["roi"].as_str().unwrap_or("?"),
                why.join("; ")
            ));
        }
    }
    for l in frequencies["left_out"].as_array().into_iter().flatten() {
        warnings.push(format!(
            "{}: left out of the resonances and shapes",
            l["roi"].as_str().unwrap_or("?")
        ));
    }
    let mac_diagonal = report["mac"]["values"]
        .as_array()
        .map(|rows| {
            rows.iter()
                .enumerate()
                .filter_map(|(k, row)| row.get(k).and_then(Value::as_f64))
                .collect()
        })
        .unwrap_or_default();
    Ok(Summary {
        job: id,
        recording: upload.recording.clone(),
        method: job["spec"]["method"]
            .as_str()
            .unwrap_or("hed-pf")
            .to_owned(),
        frames: upload.frames,
        upload,
        resonances: frequencies["peaks"].as_array().cloned().unwrap_or_default(),
        mac_diagonal,
        trac: report["trac"].as_array().cloned().unwrap_or_default(),
        warnings,
        written,
    })
}

/// A query value, percent-encoded.
fn encode(text: &str) -> String {
    text.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

impl Summary {
    /// The table `hedpf submit` prints.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let u = &self.upload;
        let _ = writeln!(
            out,
            "job {} succeeded: {} frames, {}, recording {} ({} frames sent, {} already stored)",
            self.job, self.frames, self.method, self.recording, u.sent, u.already_stored
        );
        let _ = writeln!(out, "\nresonances");
        if self.resonances.is_empty() {
            let _ = writeln!(out, "  none above the noise");
        } else {
            let _ = writeln!(
                out,
                "  {:>4}  {:>14}  {:>4}  {:>12}  {:>8}  ROIs",
                "mode", "frequency (Hz)", "band", "amplitude", "SNR"
            );
        }
        for (k, p) in self.resonances.iter().enumerate() {
            let band = p["band"].as_u64().map_or("-".into(), |b| b.to_string());
            let support = p["support"].as_array().map_or(0, Vec::len);
            let _ = writeln!(
                out,
                "  {:>4}  {:>14.4}  {:>4}  {:>9.4} px  {:>8.0}  {support}",
                k + 1,
                p["frequency_hz"].as_f64().unwrap_or(f64::NAN),
                band,
                p["amplitude"].as_f64().unwrap_or(f64::NAN),
                p["snr"].as_f64().unwrap_or(f64::NAN),
            );
        }
        if !self.mac_diagonal.is_empty() {
            let _ = writeln!(out, "\nMAC, mode k against reference shape k");
            for (k, m) in self.mac_diagonal.iter().enumerate() {
                let _ = writeln!(out, "  {:>4}  {m:.4}", k + 1);
            }
        }
        if !self.trac.is_empty() {
            let _ = writeln!(out, "\nTRAC against the reference series");
            for t in &self.trac {
                let band = t["band"]
                    .as_u64()
                    .map(|b| format!(" band {b}"))
                    .unwrap_or_default();
                let _ = writeln!(
                    out,
                    "  {:<20} {}  {:.4}",
                    format!("{}{band}", t["roi"].as_str().unwrap_or("?")),
                    t["direction"].as_str().unwrap_or("?"),
                    t["trac"].as_f64().unwrap_or(f64::NAN)
                );
            }
        }
        if !self.warnings.is_empty() {
            let _ = writeln!(out, "\nwarnings");
            for w in &self.warnings {
                let _ = writeln!(out, "  {w}");
            }
        }
        if !self.written.is_empty() {
            let _ = writeln!(out, "\nwrote {} files", self.written.len());
        }
        out
    }
}
