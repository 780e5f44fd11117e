//! Edge models and tracking throughput, in one process:
//! - ms per crop for `builtin` and for a full 5-stage VGG16-shaped HED with random
//!   weights (written here with the project's ONNX writer), at 128², 400², and crops/s for
//!   a batch of 16 crops of 48×48 (a beam's ROIs in one frame);
//! - point-frames/s of edges + particle filter together for 16 ROIs of 16×15 px along the
//!   synthetic cantilever at M = 1000 (frames rendered ahead, as pyidi's are in memory).
//!
//! `cargo bench --bench edges` (`HEDPF_THREADS` sets ONNX Runtime's threads, default 2).

use std::time::Instant;

use hedpf::job::{Job, JobLimits, JobSpec};
use hedpf::modal::trac::trac;
use hedpf::pipeline::{self, FrameSource, GrayImage, PipelineError};
use hedpf::rng::Stream;
use hedpf::synth::{Cantilever, Scene};
use hedpf::vision::edges::onnx_writer::{
    Attr, Dim, Message, float_tensor, float_value, graph, model, node,
};
use hedpf::vision::edges::{CropBatch, EdgeModel, OnnxEdgeModel, builtin_manifest_path};

/// HED on VGG16 (Xie & Tu 2015): 13 3×3 conv layers with ReLU in 5 stages, 2×2 max
/// pooling between stages, a 1×1 side output per stage upsampled by a transposed
/// convolution, a 1×1 fusion of the 5 sides and a sigmoid. He-normal random weights.
fn vgg16_hed(seed: u64) -> Vec<u8> {
    let stages: [&[i64]; 5] = [
        &[64, 64],
        &[128, 128],
        &[256, 256, 256],
        &[512, 512, 512],
        &[512, 512, 512],
    ];
    let draws = Stream::new(seed, 0x4ed);
    let mut counter = 0u64;
    let mut random = |n: usize, std: f64| -> Vec<f32> {
        (0..n)
            .map(|_| {
                counter += 1;
                (draws.normal(counter) * std) as f32
            })
            .collect()
    };
    let mut nodes: Vec<Message> = Vec::new();
    let mut inits: Vec<Message> = Vec::new();
    let mut input = "image".to_string();
    let mut channels = 3i64;
    let mut sides = Vec::new();
    for (s, widths) in stages.iter().enumerate() {
        if s > 0 {
            let pooled = format!("pool{s}");
            nodes.push(node(
                "MaxPool",
                &pooled,
                &[&input],
                &[&pooled],
                &[
                    ("kernel_shape", Attr::Ints(vec![2, 2])),
                    ("strides", Attr::Ints(vec![2, 2])),
                ],
            ));
            input = pooled;
        }
        for (l, &out) in widths.iter().enumerate() {
            let name = format!("conv{}_{}", s + 1, l + 1);
            let std = (2.0 / (9 * channels) as f64).sqrt();
            inits.push(float_tensor(
                &format!("{name}_w"),
                &[out, channels, 3, 3],
                &random((out * channels * 9) as usize, std),
            ));
            inits.push(float_tensor(
                &format!("{name}_b"),
                &[out],
                &vec![0.0; out as usize],
            ));
            nodes.push(node(
                "Conv",
                &name,
                &[&input, &format!("{name}_w"), &format!("{name}_b")],
                &[&format!("{name}_z")],
                &[
                    ("kernel_shape", Attr::Ints(vec![3, 3])),
                    ("pads", Attr::Ints(vec![1, 1, 1, 1])),
                ],
            ));
            nodes.push(node(
                "Relu",
                &format!("{name}_relu"),
                &[&format!("{name}_z")],
                &[&name],
                &[],
            ));
            input = name;
            channels = out;
        }
        let side = format!("side{}", s + 1);
        inits.push(float_tensor(
            &format!("{side}_w"),
            &[1, channels, 1, 1],
            &random(channels as usize, (1.0 / channels as f64).sqrt()),
        ));
        inits.push(float_tensor(&format!("{side}_b"), &[1], &[0.0]));
        let score = format!("{side}_score");
        nodes.push(node(
            "Conv",
            &score,
            &[&input, &format!("{side}_w"), &format!("{side}_b")],
            &[&score],
            &[("kernel_shape", Attr::Ints(vec![1, 1]))],
        ));
        if s == 0 {
            sides.push(score);
        } else {
            let f = 1i64 << s;
            inits.push(float_tensor(
                &format!("{side}_up"),
                &[1, 1, f, f],
                &vec![1.0; (f * f) as usize],
            ));
            nodes.push(node(
                "ConvTranspose",
                &format!("{side}_upsample"),
                &[&score, &format!("{side}_up")],
                &[&side],
                &[
                    ("kernel_shape", Attr::Ints(vec![f, f])),
                    ("strides", Attr::Ints(vec![f, f])),
                ],
            ));
            sides.push(side);
        }
    }
    let refs: Vec<&str> = sides.iter().map(String::as_str).collect();
    nodes.push(node(
        "Concat",
        "sides",
        &refs,
        &["stack"],
        &[("axis", Attr::Int(1))],
    ));
    inits.push(float_tensor("fuse_w", &[1, 5, 1, 1], &[0.2; 5]));
    inits.push(float_tensor("fuse_b", &[1], &[0.0]));
    nodes.push(node(
        "Conv",
        "fuse",
        &["stack", "fuse_w", "fuse_b"],
        &["fuse_score"],
        &[("kernel_shape", Attr::Ints(vec![1, 1]))],
    ));
    nodes.push(node(
        "Sigmoid",
        "fuse_sigmoid",
        &["fuse_score"],
        &["fused"],
        &[],
    ));
    let dims = |c: i64| {
        [
            Dim::Named("N"),
            Dim::Fixed(c),
            Dim::Named("H"),
            Dim::Named("W"),
        ]
    };
    let g = graph(
        "vgg16_hed_random",
        nodes,
        inits,
        vec![float_value("image", &dims(3))],
        vec![float_value("fused", &dims(1))],
    );
    model(g, 17, "hedpf-bench", "VGG16-shaped HED, random weights")
}

/// Seconds per run of `batch` crops of `h`×`w`, best of `reps` after a warm-up.
fn time_model(model: &dyn EdgeModel, count: usize, h: usize, w: usize, reps: usize) -> f64 {
    let s = Stream::new(1, 2);
    let pixels: Vec<f32> = (0..count * h * w)
        .map(|i| (s.uniform(i as u64) * 255.0) as f32)
        .collect();
    let batch = CropBatch {
        count,
        height: h,
        width: w,
        pixels,
    };
    model.edges(&batch).expect("the model runs");
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            model.edges(&batch).expect("the model runs");
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Frames rendered once, ahead of the run.
struct InMemory(Vec<GrayImage>);

impl FrameSource for InMemory {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn frame(&self, index: usize) -> Result<GrayImage, PipelineError> {
        Ok(self.0[index].clone())
    }
}

fn main() -> anyhow::Result<()> {
    let threads: usize = std::env::var("HEDPF_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let builtin = OnnxEdgeModel::load(&builtin_manifest_path(), threads)?;
    let dir = tempfile::tempdir()?;
    std::fs::write(dir.path().join("vgg16-hed.onnx"), vgg16_hed(7))?;
    let manifest = dir.path().join("vgg16-hed.json");
    std::fs::write(
        &manifest,
        serde_json::json!({
            "name": "vgg16-hed-random", "file": "vgg16-hed.onnx", "input": "image",
            "layout": "NCHW", "channels": "bgr", "scale": 1.0,
            "mean": [104.00698793, 116.66876762, 122.67891434],
            "output": "fused", "crop_padding": 0,
        })
        .to_string(),
    )?;
    let hed = OnnxEdgeModel::load(&manifest, threads)?;

    println!("ONNX Runtime threads: {threads}\n");
    println!("| model | crops | crop size | ms per crop | crops/s |");
    println!("|---|---:|---:|---:|---:|");
    for (name, model, cases) in [
        (
            "builtin",
            &builtin as &dyn EdgeModel,
            &[
                (1usize, 128usize, 50usize),
                (1, 400, 20),
                (16, 48, 200),
                (256, 56, 10),
            ][..],
        ),
        (
            "VGG16 HED (random weights)",
            &hed,
            &[(1, 128, 5), (1, 400, 2), (16, 48, 5)][..],
        ),
    ] {
        for &(count, side, reps) in cases {
            // The cantilever's crop is 72×56 (a 48×32 ROI with 12 px of context).
            let (h, w) = if side == 56 { (56, 72) } else { (side, side) };
            let secs = time_model(model, count, h, w, reps);
            println!(
                "| {name} | {count} | {w}×{h} | {:.3} | {:.0} |",
                1e3 * secs / count as f64,
                count as f64 / secs
            );
        }
    }

    // Tracking: 16 ROIs of 16×15 px centred on the beam's top edge.
    let beam = Cantilever {
        frames: 600,
        ..Cantilever::default()
    };
    let truth = beam.truth();
    let rois: Vec<serde_json::Value> = truth
        .rois
        .iter()
        .map(|r| {
            serde_json::json!({ "name": r.name, "x": r.x + r.width / 2 - 8,
                "y": r.y + r.height / 2 - 7, "width": 16, "height": 15 })
        })
        .collect();
    let spec: JobSpec =
        serde_json::from_value(serde_json::json!({ "rois": rois, "particles": 1000 }))?;
    let job = Job::parse(
        &spec,
        truth.recording(),
        |m| m == "builtin",
        &JobLimits::default(),
    )?;
    let frames = InMemory(
        (0..beam.frames)
            .map(|i| pipeline::SceneSource(&beam).frame(i))
            .collect::<Result<_, _>>()?,
    );
    let (out, times) = pipeline::run_timed(&job, &frames, &builtin, &pipeline::Quiet)?;
    let point_frames = (job.rois.len() * beam.frames) as f64;
    let (edges, track) = (times.edges.as_secs_f64(), times.track.as_secs_f64());
    let mut tracs: Vec<f64> = out
        .displacements
        .series
        .iter()
        .zip(&truth.rois)
        .map(|(s, t)| trac(&s.dy, &t.dy))
        .collect();
    tracs.sort_by(f64::total_cmp);
    println!(
        "\n| tracking, 16 ROIs of 16×15 px, M = 1000, {} frames | value |",
        beam.frames
    );
    println!("|---|---:|");
    println!(
        "| edges | {:.1} µs per point-frame |",
        1e6 * edges / point_frames
    );
    println!(
        "| particle filter | {:.1} µs per point-frame |",
        1e6 * track / point_frames
    );
    println!(
        "| edges + filter | {:.0} point-frames/s ({:.1} µs each) |",
        point_frames / (edges + track),
        1e6 * (edges + track) / point_frames
    );
    println!(
        "| median dy TRAC vs truth | {:.4} |",
        (tracs[7] + tracs[8]) / 2.0
    );
    Ok(())
}
