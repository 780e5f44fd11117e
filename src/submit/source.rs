//! What `hedpf submit` uploads (a folder of frames or one camera or video file, with its
//! frame rate) and the job spec it posts, assembled from `--job` and the other options.

use std::path::{Path, PathBuf};

use serde_json::{Value, json};
use sha2::{Digest, Sha256};

use super::{Failure, Options};
use crate::ingest;

/// A source's files.
#[derive(Debug, Clone)]
pub(super) enum Files {
    /// Frames in natural file-name order, each uploaded on its own (resumable per frame).
    Folder(Vec<PathBuf>),
    /// One multipart upload, all or nothing: `(part name, file)` pairs.
    Whole(Vec<(&'static str, PathBuf)>),
}

#[derive(Debug, Clone)]
pub(super) struct Source {
    pub files: Files,
    /// The frames' rate: given, or from a camera file's header; `None` for a folder or
    /// a video uploaded into an existing `--recording`, whose rate the server has.
    pub fps: Option<f64>,
    /// The recording's name.
    pub name: String,
    pub what: &'static str,
}

fn refused(text: impl Into<String>) -> Failure {
    Failure::Refused(text.into())
}

fn extension(p: &Path) -> String {
    p.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

impl Source {
    pub(super) fn open(options: &Options) -> Result<Self, Failure> {
        let path = &options.source;
        let shown = path.display();
        let meta = std::fs::metadata(path).map_err(|e| refused(format!("{shown}: {e}")))?;
        let name = options.name.clone().unwrap_or_else(|| {
            path.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .filter(|n| !n.trim().is_empty())
                .unwrap_or_else(|| "hedpf submit".into())
        });
        let need_fps = |what: &str| match (options.fps, &options.recording) {
            (Some(fps), _) => Ok(Some(fps)),
            (None, Some(_)) => Ok(None),
            (None, None) => Err(refused(format!(
                "--fps is needed for {what} ({shown}): the rate the frames were taken at"
            ))),
        };
        let (files, fps, what) = if meta.is_dir() {
            let frames = ingest::frame_files(path).map_err(|e| refused(format!("{shown}: {e}")))?;
            if frames.is_empty() {
                return Err(refused(format!(
                    "{shown} holds no frames (PNG, TIFF, BMP or JPEG files)"
                )));
            }
            (
                Files::Folder(frames),
                need_fps("a folder of frames")?,
                "frames",
            )
        } else {
            match extension(path).as_str() {
                "cih" | "cihx" => {
                    let mraw = path.with_extension("mraw");
                    if !mraw.is_file() {
                        return Err(refused(format!(
                            "{shown} is a Photron header; its images, {}, are not beside it",
                            mraw.display()
                        )));
                    }
                    let bytes =
                        std::fs::read(path).map_err(|e| refused(format!("{shown}: {e}")))?;
                    let header = ingest::photron::PhotronHeader::parse(&bytes)
                        .map_err(|e| refused(format!("{shown}: {e}")))?;
                    let fps = Some(options.fps.unwrap_or(header.fps()));
                    (
                        Files::Whole(vec![("header", path.clone()), ("mraw", mraw)]),
                        fps,
                        "Photron recording",
                    )
                }
                "cine" => {
                    let mut file =
                        std::fs::File::open(path).map_err(|e| refused(format!("{shown}: {e}")))?;
                    let header =
                        ingest::cine::CineHeader::read(&mut file, &ingest::Limits::default())
                            .map_err(|e| refused(format!("{shown}: {e}")))?;
                    let fps = Some(options.fps.unwrap_or(header.fps));
                    (
                        Files::Whole(vec![("cine", path.clone())]),
                        fps,
                        "Phantom .cine",
                    )
                }
                _ => (
                    Files::Whole(vec![("video", path.clone())]),
                    need_fps("a video file")?,
                    "video",
                ),
            }
        };
        if let Some(fps) = fps
            && !(fps.is_finite() && fps > 0.0)
        {
            return Err(refused(format!(
                "--fps: must be a number greater than 0, got {fps}"
            )));
        }
        Ok(Self {
            files,
            fps,
            name,
            what,
        })
    }
}

/// `NAME:X,Y,W,H` as an ROI.
fn parse_roi(text: &str) -> Result<Value, Failure> {
    let bad = || {
        refused(format!(
            "--roi {text:?}: give NAME:X,Y,W,H (pixels, e.g. tip:400,60,16,15)"
        ))
    };
    let (name, rect) = text.rsplit_once(':').ok_or_else(bad)?;
    let numbers: Vec<i64> = rect
        .split(',')
        .map(|n| n.trim().parse().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    let [x, y, width, height] = numbers[..] else {
        return Err(bad());
    };
    if name.trim().is_empty() {
        return Err(bad());
    }
    Ok(json!({ "name": name, "x": x, "y": y, "width": width, "height": height }))
}

/// `LOW:HIGH:ALPHA` as a band.
fn parse_band(text: &str) -> Result<Value, Failure> {
    let bad = || {
        refused(format!(
            "--band {text:?}: give LOW:HIGH:ALPHA (Hz, Hz, gain; e.g. 5:7:10)"
        ))
    };
    let numbers: Vec<f64> = text
        .split(':')
        .map(|n| n.trim().parse().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    let [low, high, alpha] = numbers[..] else {
        return Err(bad());
    };
    Ok(json!({ "low_hz": low, "high_hz": high, "alpha": alpha }))
}

fn read_json(path: &Path, what: &str) -> Result<Value, Failure> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| refused(format!("{what} {}: {e}", path.display())))?;
    serde_json::from_str(&text)
        .map_err(|e| refused(format!("{what} {}: not JSON: {e}", path.display())))
}

/// The job spec to post (without its `recording_id`): `--job`'s, with the ROIs, bands,
/// method, particles and edge model the options give in place of its own.
pub(super) fn job_spec(options: &Options) -> Result<Value, Failure> {
    let mut spec = match &options.job {
        Some(path) => read_json(path, "--job")?,
        None => json!({}),
    };
    let Some(object) = spec.as_object_mut() else {
        return Err(refused(
            "--job: the file must hold a JSON object (a job spec)",
        ));
    };
    let mut rois = Vec::new();
    if let Some(path) = &options.rois_file {
        let value = read_json(path, "--rois")?;
        let list = match value {
            Value::Array(list) => list,
            Value::Object(mut o) => match o.remove("rois") {
                Some(Value::Array(list)) => list,
                _ => {
                    return Err(refused(
                        "--rois: the file must hold a list of ROIs, or an object with `rois`",
                    ));
                }
            },
            _ => {
                return Err(refused(
                    "--rois: the file must hold a list of ROIs, or an object with `rois`",
                ));
            }
        };
        rois.extend(list);
    }
    for r in &options.rois {
        rois.push(parse_roi(r)?);
    }
    if !rois.is_empty() {
        object.insert("rois".into(), Value::Array(rois));
    }
    if object
        .get("rois")
        .and_then(Value::as_array)
        .is_none_or(Vec::is_empty)
    {
        return Err(refused(
            "no ROIs: give --roi NAME:X,Y,W,H (repeat it), --rois FILE.json or --job FILE.json",
        ));
    }
    if !options.bands.is_empty() {
        let bands = options
            .bands
            .iter()
            .map(|b| parse_band(b))
            .collect::<Result<_, _>>()?;
        object.insert("bands".into(), Value::Array(bands));
    }
    if let Some(m) = &options.method {
        object.insert("method".into(), json!(m));
    }
    if let Some(n) = options.particles {
        object.insert("particles".into(), json!(n));
    }
    if let Some(m) = &options.edge_model {
        object.insert("edge_model".into(), json!(m));
    }
    object.remove("recording_id");
    Ok(spec)
}

/// `value` with every object's keys in sorted order, written compactly: the same text
/// for the same inputs, however a file ordered them.
pub(super) fn canonical(value: &Value) -> String {
    match value {
        Value::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            let fields: Vec<String> = keys
                .into_iter()
                .map(|k| format!("{}:{}", Value::String(k.clone()), canonical(&map[k])))
                .collect();
            format!("{{{}}}", fields.join(","))
        }
        Value::Array(list) => format!(
            "[{}]",
            list.iter().map(canonical).collect::<Vec<_>>().join(",")
        ),
        other => other.to_string(),
    }
}

/// The hex SHA-256 of `parts`, each length-prefixed: an idempotency key.
pub(super) fn key_of(kind: &str, parts: &[&[u8]]) -> String {
    let mut h = Sha256::new();
    h.update(kind.as_bytes());
    for p in parts {
        h.update((p.len() as u64).to_le_bytes());
        h.update(p);
    }
    format!("hedpf-submit-{kind}-{}", hex::encode(&h.finalize()[..16]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rois_and_bands_parse_and_bad_ones_say_the_form() {
        assert_eq!(
            parse_roi("tip:1,2,16,15").unwrap(),
            json!({ "name": "tip", "x": 1, "y": 2, "width": 16, "height": 15 })
        );
        assert_eq!(parse_roi("a:b:1,2,3,4").unwrap()["name"], "a:b");
        for bad in ["tip", "tip:1,2,3", ":1,2,3,4", "tip:1,2,3,x"] {
            let e = parse_roi(bad).unwrap_err().to_string();
            assert!(e.contains("NAME:X,Y,W,H"), "{bad}: {e}");
        }
        assert_eq!(
            parse_band("5:7:10").unwrap(),
            json!({ "low_hz": 5.0, "high_hz": 7.0, "alpha": 10.0 })
        );
        assert!(parse_band("5:7").is_err());
    }

    #[test]
    fn the_options_override_the_job_file_and_the_key_ignores_key_order() {
        let dir = tempfile::tempdir().unwrap();
        let job = dir.path().join("job.json");
        std::fs::write(
            &job,
            r#"{"recording_id": "old", "particles": 100, "rois": [{"name": "a", "x": 0, "y": 0, "width": 8, "height": 8}]}"#,
        )
        .unwrap();
        let options = Options {
            job: Some(job.clone()),
            particles: Some(2000),
            bands: vec!["1:2:3".into()],
            ..Options::default()
        };
        let spec = job_spec(&options).unwrap();
        assert_eq!(spec["particles"], 2000);
        assert_eq!(spec["rois"][0]["name"], "a", "the file's ROIs, none given");
        assert_eq!(spec["bands"][0]["alpha"], 3.0);
        assert!(spec.get("recording_id").is_none());
        let with_roi = job_spec(&Options {
            rois: vec!["b:1,1,9,9".into()],
            ..options
        })
        .unwrap();
        assert_eq!(with_roi["rois"].as_array().unwrap().len(), 1);
        assert_eq!(
            with_roi["rois"][0]["name"], "b",
            "given ROIs replace the file's"
        );

        let a: Value = serde_json::from_str(r#"{"b": 1, "a": {"y": [1, 2], "x": null}}"#).unwrap();
        let b: Value = serde_json::from_str(r#"{"a": {"x": null, "y": [1, 2]}, "b": 1}"#).unwrap();
        assert_eq!(canonical(&a), canonical(&b));
        assert_eq!(canonical(&a), r#"{"a":{"x":null,"y":[1,2]},"b":1}"#);
        assert_ne!(
            key_of("job", &[canonical(&a).as_bytes()]),
            key_of("job", &[canonical(&with_roi).as_bytes()])
        );
        assert!(
            job_spec(&Options::default())
                .unwrap_err()
                .to_string()
                .contains("no ROIs")
        );
    }
}
