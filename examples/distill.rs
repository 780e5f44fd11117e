//! Distils `hed-student` from `hed-bsds`: the teacher's full-frame maps of the generator's
//! scenes (cantilevers at several seeds, each hazard, behind a lens and sharp; squares
//! sharp, blurred, speckled, at low contrast) and of the real Photron and Phantom fixtures;
//! 96 × 96 patches drawn from them (half centred on the teacher's edges, each turned by
//! one of the 8 symmetries of the square); soft-target cross-entropy on each patch's
//! centre (15 px in, where the student's zero padding does not reach); Adam. Every draw
//! comes from the seed, so a run gives the same weights on any machine with the same
//! float arithmetic.
//!
//! `cargo run --release --example distill` writes `models/hed-student.weights.json` and
//! `models/hed-student.onnx` (`DISTILL_STEPS`, default 1500; `DISTILL_WIDTH`, default 8).

#[path = "../tests/common/scenes.rs"]
mod scenes;

use std::path::Path;

use hedpf::edges::student::{self, Conv, Student};
use hedpf::edges::{CropBatch, hed_bsds};
use hedpf::ingest::{FrameSource, GrayImage};
use hedpf::models::Registry;
use hedpf::rng::Stream;
use hedpf::synth::SceneSource;
use hedpf::synth::{Cantilever, Square};
use rayon::prelude::*;

const PATCH: usize = 96;
/// Pixels at a patch's border left out of the loss.
const BORDER: usize = 15;
const BATCH: usize = 8;
const SEED: u64 = 2026;

/// A frame with the teacher's map of it.
struct Example {
    frame: GrayImage,
    teacher: Vec<f32>,
}

fn env_or(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn frames() -> anyhow::Result<Vec<(String, GrayImage)>> {
    let mut out = Vec::new();
    for seed in [1u64, 2, 3] {
        for (name, beam) in scenes::scenes(200) {
            let beam = Cantilever { seed, ..beam };
            for i in [0, 61 + seed as usize] {
                out.push((
                    format!("{name}, seed {seed}, frame {i}"),
                    SceneSource(&beam).frame(i)?,
                ));
            }
        }
    }
    for (name, square) in [
        ("square, sharp", Square::default()),
        (
            "square, blurred",
            Square {
                psf_px: 1.5,
                ..Square::default()
            },
        ),
        (
            "square, speckled",
            Square {
                speckle: 0.5,
                ..Square::default()
            },
        ),
        (
            "square, low contrast",
            Square {
                background: 90.0,
                foreground: 110.0,
                noise_sigma: 3.0,
                ..Square::default()
            },
        ),
    ] {
        out.push((name.into(), SceneSource(&square).frame(17)?));
    }
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let header = hedpf::ingest::photron::PhotronHeader::parse(&std::fs::read(
        fixtures.join("photron/data_showcase.cih"),
    )?)?;
    let raw = std::fs::read(fixtures.join("photron/data_showcase.mraw"))?;
    let (w, h) = (header.width as usize, header.height as usize);
    let bytes = w * h * header.bit_depth.div_ceil(8) as usize;
    for i in [0usize, 40] {
        let pixels =
            hedpf::ingest::photron::unpack(&raw[i * bytes..(i + 1) * bytes], header.bit_depth);
        out.push((
            format!("Photron fixture, frame {i}"),
            GrayImage::from_pixels(w, h, 1, header.bit_depth, &pixels),
        ));
    }
    let cine =
        hedpf::cli::RunFrames::open(&fixtures.join("phantom/data_small_cine.cine"), None, 16)?;
    for i in [0usize, 5] {
        out.push((format!("Phantom fixture, frame {i}"), cine.source.frame(i)?));
    }
    Ok(out)
}

/// A patch of an example, turned by symmetry `sym` (bit 0: flip x, 1: flip y, 2: swap).
fn patch(e: &Example, x0: usize, y0: usize, sym: u64) -> (Vec<f32>, Vec<f32>) {
    let (mut img, mut map) = (
        Vec::with_capacity(PATCH * PATCH),
        Vec::with_capacity(PATCH * PATCH),
    );
    for v in 0..PATCH {
        for u in 0..PATCH {
            let (mut a, mut b) = (u, v);
            if sym & 4 != 0 {
                std::mem::swap(&mut a, &mut b);
            }
            if sym & 1 != 0 {
                a = PATCH - 1 - a;
            }
            if sym & 2 != 0 {
                b = PATCH - 1 - b;
            }
            let (x, y) = (
                (x0 + a).min(e.frame.width - 1),
                (y0 + b).min(e.frame.height - 1),
            );
            img.push(e.frame.pixels[y * e.frame.width + x]);
            map.push(e.teacher[y * e.frame.width + x]);
        }
    }
    (img, map)
}

/// One layer's gradients, given its input and the gradient at its output.
fn backward(
    layer: &Conv,
    input: &[f32],
    grad_out: &[f32],
    gw: &mut [f32],
    gb: &mut [f32],
) -> Vec<f32> {
    let (h, w) = (PATCH, PATCH);
    let plane = h * w;
    let mut grad_in = vec![0f32; layer.inputs * plane];
    let r = (layer.size / 2) as isize;
    for o in 0..layer.outputs {
        let g = &grad_out[o * plane..(o + 1) * plane];
        gb[o] += g.iter().sum::<f32>();
        for i in 0..layer.inputs {
            let src = &input[i * plane..(i + 1) * plane];
            let dst = &mut grad_in[i * plane..(i + 1) * plane];
            for ky in 0..layer.size {
                for kx in 0..layer.size {
                    let at = ((o * layer.inputs + i) * layer.size + ky) * layer.size + kx;
                    let k = layer.weight[at];
                    let dy = (ky as isize - r) * layer.dilation as isize;
                    let dx = (kx as isize - r) * layer.dilation as isize;
                    let (x_lo, x_hi) = ((-dx).max(0) as usize, (w as isize - dx.max(0)) as usize);
                    let mut acc = 0f32;
                    for y in 0..h {
                        let sy = y as isize + dy;
                        if sy < 0 || sy >= h as isize {
                            continue;
                        }
                        let sy = sy as usize;
                        let grow = &g[y * w..(y + 1) * w];
                        for (x, &gv) in grow.iter().enumerate().take(x_hi).skip(x_lo) {
                            let sx = (x as isize + dx) as usize;
                            acc += gv * src[sy * w + sx];
                            dst[sy * w + sx] += k * gv;
                        }
                    }
                    gw[at] += acc;
                }
            }
        }
    }
    grad_in
}

/// The loss and gradients of one patch.
fn patch_grads(s: &Student, img: &[f32], target: &[f32]) -> (f64, Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let acts = s.activations(img, PATCH, PATCH);
    let logits = acts.last().unwrap();
    let inner = ((PATCH - 2 * BORDER) * (PATCH - 2 * BORDER)) as f32;
    let mut grad = vec![0f32; PATCH * PATCH];
    let mut loss = 0f64;
    for y in BORDER..PATCH - BORDER {
        for x in BORDER..PATCH - BORDER {
            let p = y * PATCH + x;
            let (z, t) = (logits[p], target[p]);
            let q = 1.0 / (1.0 + (-z).exp());
            // Soft-target cross-entropy, written stably: log(1 + e^z) − t·z.
            loss += (z.max(0.0) + (-z.abs()).exp().ln_1p() - t * z) as f64;
            grad[p] = (q - t) / inner;
        }
    }
    let mut gws: Vec<Vec<f32>> = s.layers.iter().map(|l| vec![0.0; l.weight.len()]).collect();
    let mut gbs: Vec<Vec<f32>> = s.layers.iter().map(|l| vec![0.0; l.bias.len()]).collect();
    let last = s.layers.len() - 1;
    for l in (0..=last).rev() {
        if l < last {
            // Through the ReLU at layer l's output.
            for (g, a) in grad.iter_mut().zip(&acts[l + 1]) {
                if *a <= 0.0 {
                    *g = 0.0;
                }
            }
        }
        grad = backward(&s.layers[l], &acts[l], &grad, &mut gws[l], &mut gbs[l]);
    }
    (loss / inner as f64, gws, gbs)
}

fn main() -> anyhow::Result<()> {
    let steps = env_or("DISTILL_STEPS", 1500);
    let width = env_or("DISTILL_WIDTH", 8);
    let registry = Registry::new(&[], 2)?;
    let teacher = registry.get(hed_bsds::NAME)?;
    let clock = std::time::Instant::now();
    let examples: Vec<Example> = frames()?
        .into_iter()
        .map(|(_, frame)| {
            let teacher = teacher
                .edges(&CropBatch {
                    count: 1,
                    height: frame.height,
                    width: frame.width,
                    pixels: frame.pixels.clone(),
                })
                .expect("the teacher runs")
                .pixels;
            Example { frame, teacher }
        })
        .collect();
    eprintln!(
        "{} teacher maps in {:.1} s",
        examples.len(),
        clock.elapsed().as_secs_f64()
    );
    // Where each example has edges, for the edge-centred half of the patches.
    let edges: Vec<Vec<usize>> = examples
        .iter()
        .map(|e| {
            (0..e.teacher.len())
                .filter(|&p| e.teacher[p] > 0.5)
                .collect()
        })
        .collect();

    let mut student = Student::initial(width, SEED);
    let draws = Stream::new(SEED, 1);
    let mut counter = 0u64;
    let mut next = || {
        counter += 1;
        draws.uniform(counter)
    };
    let mut m: Vec<(Vec<f32>, Vec<f32>)> = student
        .layers
        .iter()
        .map(|l| (vec![0.0; l.weight.len()], vec![0.0; l.bias.len()]))
        .collect();
    let mut v = m.clone();
    let (beta1, beta2, eps) = (0.9f32, 0.999f32, 1e-8f32);
    let mut recent = Vec::new();
    for step in 0..steps {
        let patches: Vec<(Vec<f32>, Vec<f32>)> = (0..BATCH)
            .map(|b| {
                let k = (next() * examples.len() as f64) as usize % examples.len();
                let e = &examples[k];
                let (w, h) = (e.frame.width, e.frame.height);
                let (cx, cy) = if b % 2 == 0 && !edges[k].is_empty() {
                    let p = edges[k][(next() * edges[k].len() as f64) as usize % edges[k].len()];
                    (p % w, p / w)
                } else {
                    ((next() * w as f64) as usize, (next() * h as f64) as usize)
                };
                let x0 = cx.saturating_sub(PATCH / 2).min(w.saturating_sub(PATCH));
                let y0 = cy.saturating_sub(PATCH / 2).min(h.saturating_sub(PATCH));
                patch(e, x0, y0, (next() * 8.0) as u64 % 8)
            })
            .collect();
        let results: Vec<_> = patches
            .par_iter()
            .map(|(img, target)| patch_grads(&student, img, target))
            .collect();
        let loss = results.iter().map(|r| r.0).sum::<f64>() / BATCH as f64;
        recent.push(loss);
        let progress = step as f32 / steps as f32;
        let lr = 2e-4 + 0.5 * (3e-3 - 2e-4) * (1.0 + (std::f32::consts::PI * progress).cos());
        let t = (step + 1) as i32;
        for (l, layer) in student.layers.iter_mut().enumerate() {
            let update =
                |params: &mut [f32], m: &mut [f32], v: &mut [f32], grad: &dyn Fn(usize) -> f32| {
                    for j in 0..params.len() {
                        let g = grad(j) / BATCH as f32;
                        m[j] = beta1 * m[j] + (1.0 - beta1) * g;
                        v[j] = beta2 * v[j] + (1.0 - beta2) * g * g;
                        let mh = m[j] / (1.0 - beta1.powi(t));
                        let vh = v[j] / (1.0 - beta2.powi(t));
                        params[j] -= lr * mh / (vh.sqrt() + eps);
                    }
                };
            let (mw, mb) = &mut m[l];
            let (vw, vb) = &mut v[l];
            update(&mut layer.weight, mw, vw, &|j| {
                results.iter().map(|r| r.1[l][j]).sum()
            });
            update(&mut layer.bias, mb, vb, &|j| {
                results.iter().map(|r| r.2[l][j]).sum()
            });
        }
        if (step + 1) % 100 == 0 {
            let mean = recent.iter().sum::<f64>() / recent.len() as f64;
            eprintln!(
                "step {} loss {mean:.4} ({:.0} s)",
                step + 1,
                clock.elapsed().as_secs_f64()
            );
            recent.clear();
        }
    }

    // Agreement with the teacher on every example's interior.
    let (mut abs, mut n) = (0f64, 0usize);
    for e in &examples {
        let z = student.logits(&e.frame.pixels, e.frame.height, e.frame.width);
        for y in BORDER..e.frame.height.saturating_sub(BORDER) {
            for x in BORDER..e.frame.width - BORDER {
                let p = y * e.frame.width + x;
                abs += (1.0 / (1.0 + (-z[p]).exp()) - e.teacher[p]).abs() as f64;
                n += 1;
            }
        }
    }
    let agreement = abs / n as f64;
    student.recipe = format!(
        "hed-student: {width} channels, distilled from hed-bsds by `cargo run --release --example distill` \
         (DISTILL_STEPS={steps}, DISTILL_WIDTH={width}, seed {SEED}, batches of {BATCH} patches of {PATCH} px) \
         on {} frames; mean |student - teacher| on their interiors {agreement:.4}",
        examples.len()
    );
    eprintln!("{}", student.recipe);
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    std::fs::write(
        models.join("hed-student.weights.json"),
        serde_json::to_string(&student)? + "\n",
    )?;
    std::fs::write(
        models.join("hed-student.onnx"),
        student::onnx_bytes(&student),
    )?;
    eprintln!("wrote models/hed-student.weights.json and models/hed-student.onnx");
    Ok(())
}
