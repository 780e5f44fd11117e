//! A scene on disk: its frames as a folder of PNGs with `truth.json` beside them, or
//! encoded into one video file by FFmpeg.

use std::path::Path;

use super::{Scene, Truth, frame_name, frame_png};

/// Writes `frame_000000.png`… and `truth.json` into `dir`, rendering frames in parallel.
pub fn write_video(scene: &dyn Scene, dir: &Path) -> std::io::Result<Truth> {
    use rayon::prelude::*;
    std::fs::create_dir_all(dir)?;
    (0..scene.frame_count())
        .into_par_iter()
        .try_for_each(|i| std::fs::write(dir.join(frame_name(i)), frame_png(scene, i)))?;
    let truth = scene.truth();
    let text = serde_json::to_string_pretty(&truth).map_err(std::io::Error::other)?;
    std::fs::write(dir.join("truth.json"), text)?;
    Ok(truth)
}

/// Encodes the frames [`write_video`] wrote into `dir` as one video file `out`, with
/// FFmpeg and the given codec options (e.g. `["-c:v", "ffv1", "-pix_fmt", "gray"]`).
pub fn encode_video(dir: &Path, fps: f64, codec: &[&str], out: &Path) -> Result<(), String> {
    let ffmpeg = crate::ffmpeg::ensure()?;
    let output = std::process::Command::new(&ffmpeg)
        .args(["-hide_banner", "-nostdin", "-loglevel", "error", "-y"])
        .arg("-framerate")
        .arg(fps.to_string())
        .arg("-i")
        .arg(dir.join("frame_%06d.png"))
        .args(codec)
        .arg(out)
        .output()
        .map_err(|e| format!("cannot run {}: {e}", ffmpeg.display()))?;
    if output.status.success() {
        Ok(())
    } else {
        Err(format!(
            "FFmpeg could not encode {}: {}",
            out.display(),
            String::from_utf8_lossy(&output.stderr).trim()
        ))
    }
}
