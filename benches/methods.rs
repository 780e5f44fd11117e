//! Each tracking method's cost on the paper's square (400 × 400, two edge ROIs of
//! 40 × 99 px, 100 frames): ms per frame per ROI for the method's own stages (edges and
//! tracking for the edge-based ones, tracking for PME and template matching), HED-PF
//! (M = 5000) beside the baselines.
//!
//! `cargo bench --bench methods`

use hedpf::job::{Job, JobLimits, JobSpec};
use hedpf::models::builtin_manifest_path;
use hedpf::pipeline;
use hedpf::synth::SceneSource;
use hedpf::synth::{Scene, Square};

fn main() {
    let square = Square {
        frames: 100,
        ..Square::default()
    };
    let truth = square.truth();
    let model = hedpf::models::load(&builtin_manifest_path(), 2).expect("the built-in model loads");
    let rec = truth.recording();
    println!("| method | edges ms/frame/ROI | track ms/frame/ROI | total ms/frame/ROI |");
    println!("|---|---|---|---|");
    for method in ["hed-pf", "pme", "threshold", "template"] {
        let spec: JobSpec = serde_json::from_value(serde_json::json!({
            "rois": truth.rois.iter().map(|r| serde_json::json!({
                "name": r.name, "x": r.x, "y": r.y, "width": r.width, "height": r.height
            })).collect::<Vec<_>>(),
            "method": method,
        }))
        .expect("a spec");
        let job =
            Job::parse(&spec, rec, |m| m == "builtin", &JobLimits::default()).expect("a valid job");
        let (_, times) = pipeline::run_timed(&job, &SceneSource(&square), &model, &pipeline::Quiet)
            .expect("the job runs");
        let per = 1e3 / (square.frames * truth.rois.len()) as f64;
        let (e, t) = (
            times.edges.as_secs_f64() * per,
            times.track.as_secs_f64() * per,
        );
        println!("| {method} | {e:.2} | {t:.2} | {:.2} |", e + t);
    }
}
