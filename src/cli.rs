//! The library side of the no-server commands: `hedpf run` and `hedpf synth`.

use std::path::Path;

use anyhow::Context;

use crate::ingest;
use crate::ingest::FolderSource;
use crate::ingest::Limits;
use crate::ingest::RecordingInfo;
use crate::job::{Job, JobLimits, JobSpec};
use crate::pipeline::{self, Observer};
use crate::report::Documents;
use crate::synth::{Cantilever, Mode, Scene, Square, Truth};

/// Progress on stderr, one line per stage change or tenth of the work.
struct StderrProgress {
    last: std::sync::Mutex<(String, usize)>,
}

impl Observer for StderrProgress {
    fn progress(&self, stage: &str, done: usize, total: usize) {
        let mut last = self.last.lock().unwrap_or_else(|e| e.into_inner());
        let step = (total / 10).max(1);
        if last.0.is_empty() || done >= last.1 + step || (done == total && last.1 != total) {
            eprintln!(
                "{stage}: {done}/{total} frames ({:.0} %)",
                100.0 * done as f64 / total.max(1) as f64
            );
            *last = (stage.to_owned(), done);
        }
    }
}

/// Where `hedpf run` takes its frames from: a folder of image files, or a `.cine` or video
/// file decoded (one frame at a time) into a scratch folder that is removed afterwards.
pub struct RunFrames {
    pub source: FolderSource,
    pub fps: f64,
    /// The decoded frames' files and their folder, kept until the run ends.
    _decoded: Option<(Vec<crate::ingest::NewFrame>, ScratchDir)>,
}

/// A folder removed when dropped.
struct ScratchDir(std::path::PathBuf);

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

impl RunFrames {
    /// Opens `path`: a folder (`fps` required), a `.cine` file or a video file (`fps`
    /// optional: the file's own rate, which a given one must match). `bit_depth` is the
    /// significant bits of 16-bit image files; a camera file says its own.
    pub fn open(path: &Path, fps: Option<f64>, bit_depth: u8) -> anyhow::Result<Self> {
        let limits = Limits::default();
        if path.is_dir() {
            let mut source = FolderSource::open(path, limits)
                .with_context(|| format!("reading {}", path.display()))?;
            source.bit_depth16 = bit_depth;
            anyhow::ensure!(
                !crate::ingest::FrameSource::is_empty(&source),
                "no frames (PNG, TIFF, BMP, JPEG) in {}",
                path.display()
            );
            let fps = fps.context("--fps is needed for a folder of frames")?;
            anyhow::ensure!(fps.is_finite() && fps > 0.0, "--fps must be > 0");
            return Ok(Self {
                source,
                fps,
                _decoded: None,
            });
        }
        anyhow::ensure!(
            path.is_file(),
            "{} is neither a folder of frames nor a file",
            path.display()
        );
        let scratch = ScratchDir(
            std::env::temp_dir().join(format!("hedpf-run-{}", uuid::Uuid::now_v7().simple())),
        );
        let files = crate::ingest::FrameFiles::open(&scratch.0)?;
        let is_cine = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("cine"));
        let reading = || format!("reading {}", path.display());
        // The headers are read once, by the ingest, which also takes the file's own rate
        // when none is given.
        let (frames, fps, depth) = if is_cine {
            let (frames, header) =
                ingest::cine::read_frames(path, fps, &files, &limits).with_context(reading)?;
            (frames, fps.unwrap_or(header.fps), header.bit_depth)
        } else {
            let (frames, info) =
                ingest::video::read_frames(path, fps, &files, &limits).with_context(reading)?;
            if info.lossy {
                eprintln!(
                    "warning: {} is {}, a lossy codec; sub-pixel displacements carry its error",
                    path.display(),
                    info.codec
                );
            }
            (frames, fps.unwrap_or(info.fps), info.bit_depth)
        };
        eprintln!(
            "decoded {} frames from {} at {fps} fps",
            frames.len(),
            path.display()
        );
        let mut source = FolderSource::from_files(
            frames.iter().map(|f| f.temp.path().to_owned()).collect(),
            limits,
        );
        source.bit_depth16 = depth.max(9);
        Ok(Self {
            source,
            fps,
            _decoded: Some((frames, scratch)),
        })
    }
}

/// The exports of a run's documents by file name: the CSV tables, the UFF file and the
/// bundle (see [`crate::report::exports`]), made as the service makes them, from the
/// documents as stored; `pixel_size_mm` puts the UFF file in mm.
pub fn exports(
    spec_json: &str,
    documents: &Documents,
    pixel_size_mm: Option<f64>,
) -> anyhow::Result<Vec<(&'static str, Vec<u8>)>> {
    let spec: JobSpec = serde_json::from_str(spec_json)?;
    crate::report::exports(&crate::report::ExportSources {
        job: "run",
        rois: &spec.rois,
        pixel_size_mm,
        displacements: &documents.displacements,
        spectra: &documents.modal.spectra,
        frequencies: &documents.modal.frequencies,
        report: &documents.modal.report,
    })
    .map_err(anyhow::Error::msg)
}

/// Parses `spec_json`, runs it over the frames in `frames` (see [`RunFrames::open`]),
/// returns the documents the service would store; stage times and the resonances go to
/// stderr.
pub fn run_job(
    spec_json: &str,
    frames: &Path,
    fps: Option<f64>,
    bit_depth: u8,
) -> anyhow::Result<Documents> {
    let spec: JobSpec =
        serde_json::from_str(spec_json).context("the job spec is not valid JSON for a JobSpec")?;
    let RunFrames {
        source,
        fps,
        _decoded,
    } = RunFrames::open(frames, fps, bit_depth)?;
    let (width, height) = source.dimensions()?;
    let models = crate::config::Config::load(None)?.edges.registry()?;
    let recording = RecordingInfo {
        width,
        height,
        fps,
        frame_count: crate::ingest::FrameSource::len(&source),
    };
    let job = Job::parse(
        &spec,
        recording,
        |m| models.contains(m),
        &JobLimits::default(),
    )
    .map_err(|e| anyhow::anyhow!("invalid job spec: {e}"))?;
    let model = models.get(&job.edge_model)?;
    let progress = StderrProgress {
        last: Default::default(),
    };
    let finished = pipeline::run_job(&job, &source, model.as_ref(), &progress)?;
    let times = finished.times;
    eprintln!(
        "stage times: decode {:.2} s, magnify {:.2} s, edges {:.2} s, track {:.2} s",
        times.decode.as_secs_f64(),
        times.magnify.as_secs_f64(),
        times.edges.as_secs_f64(),
        times.track.as_secs_f64()
    );
    for m in &finished.displacements.magnification {
        if let Some(w) = &m.warning {
            eprintln!("band {} ROI {}: {w}", m.band, m.roi);
        }
    }
    eprintln!("modal: {:.3} s", times.modal.as_secs_f64());
    for p in &finished.modal.frequencies.peaks {
        eprintln!(
            "resonance {:.4} Hz, amplitude {:.4} px, {:.0}× the noise floor",
            p.frequency_hz, p.amplitude, p.snr
        );
    }
    Ok(finished.documents)
}

/// The analytic and finite-element frequencies of the paper's Table 2 beam, as a table.
pub fn beam_table(elements: usize, modes: usize) -> String {
    let beam = crate::modal::beam::Beam::table2();
    let analytic = beam.frequencies_hz(modes);
    let fe = beam.finite_elements(elements);
    let mut out = format!(
        "Table 2 beam: L = {} m, E = {} GPa, ρ = {} kg/m³, A = {:.4e} m², I = {:.4e} m⁴\n\
         mode  analytic Hz  FE ({elements} el.) Hz  FE − analytic\n",
        beam.length_m,
        beam.youngs_modulus_pa / 1e9,
        beam.density_kg_m3,
        beam.area_m2,
        beam.second_moment_m4
    );
    for (k, a) in analytic.iter().enumerate() {
        let f = fe.frequencies_hz.get(k).copied().unwrap_or(f64::NAN);
        out += &format!(
            "{:>4}  {a:>11.3}  {f:>17.3}  {:>+12.4} %\n",
            k + 1,
            100.0 * (f - a) / a
        );
    }
    out
}

pub struct SynthParams {
    pub frames: Option<usize>,
    pub fps: Option<f64>,
    pub noise: Option<f64>,
    pub amplitude: Option<f64>,
    pub frequency: Option<f64>,
    pub modes: Option<String>,
    pub psf: Option<f64>,
    /// Cantilever only.
    pub hazards: Vec<Hazard>,
    pub distractor_hz: f64,
    pub roi_size: Option<(u32, u32)>,
    pub seed: u64,
}

impl Default for SynthParams {
    fn default() -> Self {
        Self {
            frames: None,
            fps: None,
            noise: None,
            amplitude: None,
            frequency: None,
            modes: None,
            psf: None,
            hazards: Vec::new(),
            distractor_hz: 31.0,
            roi_size: None,
            seed: 0,
        }
    }
}

/// A hard part of a real scene (see [`crate::synth::Hazards`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Hazard {
    Occluders,
    HotSpot,
    Distractor,
    LowLight,
}

/// `c` with `hazards` added.
pub fn with_hazards(mut c: Cantilever, hazards: &[Hazard], distractor_hz: f64) -> Cantilever {
    use crate::synth::Hazards;
    for h in hazards {
        let add = match h {
            Hazard::Occluders => Hazards::occluders(&c),
            Hazard::HotSpot => Hazards::hot_spot(&c),
            Hazard::Distractor => Hazards::distractor(&c, distractor_hz),
            Hazard::LowLight => {
                c.brightness = 0.25;
                continue;
            }
        };
        c.hazards = Hazards {
            bar: add.bar.or(c.hazards.bar),
            wires: add.wires.or(c.hazards.wires),
            hot_spot: add.hot_spot.or(c.hazards.hot_spot),
            distractor: add.distractor.or(c.hazards.distractor),
        };
    }
    c
}

fn parse_modes(text: &str) -> anyhow::Result<Vec<Mode>> {
    text.split(',')
        .map(|m| {
            let parts: Vec<&str> = m.split(':').collect();
            anyhow::ensure!(
                parts.len() == 2 || parts.len() == 3,
                "mode {m:?}: give FREQ_HZ:TIP_AMPLITUDE_PX[:PHASE_RAD]"
            );
            Ok(Mode {
                frequency_hz: parts[0]
                    .trim()
                    .parse()
                    .with_context(|| format!("mode {m:?}: frequency"))?,
                tip_amplitude_px: parts[1]
                    .trim()
                    .parse()
                    .with_context(|| format!("mode {m:?}: amplitude"))?,
                phase_rad: parts
                    .get(2)
                    .map(|p| p.trim().parse())
                    .transpose()
                    .with_context(|| format!("mode {m:?}: phase"))?
                    .unwrap_or(0.0),
            })
        })
        .collect()
}

/// Writes the synthetic video, its truth and a job spec over the truth's ROIs.
pub fn synth(kind: &str, p: &SynthParams, out: &Path) -> anyhow::Result<Truth> {
    let scene: Box<dyn Scene> = match kind {
        "square" => {
            anyhow::ensure!(
                p.hazards.is_empty() && p.roi_size.is_none(),
                "--hazard and --roi-size are the cantilever's; the square has its own two ROIs"
            );
            let mut s = Square {
                seed: p.seed,
                ..Square::default()
            };
            if let Some(v) = p.frames {
                s.frames = v;
            }
            if let Some(v) = p.fps {
                s.fps = v;
            }
            if let Some(v) = p.noise {
                s.noise_sigma = v;
            }
            if let Some(v) = p.amplitude {
                s.amplitude_px = v;
            }
            if let Some(v) = p.frequency {
                s.frequency_hz = v;
            }
            if let Some(v) = p.psf {
                s.psf_px = v;
            }
            Box::new(s)
        }
        _ => {
            let mut c = Cantilever {
                seed: p.seed,
                ..Cantilever::default()
            };
            if let Some(v) = p.frames {
                c.frames = v;
            }
            if let Some(v) = p.fps {
                c.fps = v;
            }
            if let Some(v) = p.noise {
                c.noise_sigma = v;
            }
            if let Some(m) = &p.modes {
                c.modes = parse_modes(m)?;
            }
            if let Some(v) = p.psf {
                c.psf_px = v;
            }
            if let Some((w, h)) = p.roi_size {
                (c.roi_width, c.roi_height) = (w, h);
            }
            Box::new(with_hazards(c, &p.hazards, p.distractor_hz))
        }
    };
    let truth = crate::synth::write_video(scene.as_ref(), out)?;
    let job = serde_json::json!({
        "rois": truth.rois.iter().map(|r| serde_json::json!({ "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height })).collect::<Vec<_>>(),
        "particles": 5000,
        "seed": 0,
    });
    std::fs::write(out.join("job.json"), serde_json::to_string_pretty(&job)?)?;
    Ok(truth)
}
