//! The built-in edge model: HED's shape (paper eq. 2–4, Fig. 1) — side outputs at three
//! scales, a weighted fusion layer, a sigmoid — with weights set by hand rather than
//! learned, because the original HED weights cannot be fetched here.
//!
//! Each side output is the gradient magnitude of the image smoothed by a Gaussian of
//! σ = 1, 2 and 4 px (separable derivative-of-Gaussian convolutions; σ = 4 is the σ = 2
//! kernel dilated by 2), scaled so that a step of contrast C gives a peak of C on every
//! side. The fusion layer weights the sides 0.6 / 0.3 / 0.1 (fine scales dominate, so
//! edges stay thin), and the sigmoid maps a 0.6-contrast step to ≈ 0.93 at its centre
//! and flat background to ≈ 0.08. Across an edge the fused map is a smooth, symmetric
//! peak: what the particle filter's likelihood needs (a step would leave the position
//! undetermined inside it).
//!
//! This module is the single source of the weights: it writes the ONNX file
//! (`hedpf edge-model write-builtin`, committed as `models/builtin-edges.onnx`) and
//! evaluates the same graph in plain Rust, which tests the ONNX path.

use super::onnx_writer::{Attr, Dim, Message, float_tensor, float_value, graph, model, node};

/// One scale: Gaussian σ of the kernel, its radius in taps, the dilation, the fusion weight.
struct Scale {
    sigma: f64,
    radius: usize,
    dilation: usize,
    fusion: f32,
}

const SCALES: [Scale; 3] = [
    Scale {
        sigma: 1.0,
        radius: 3,
        dilation: 1,
        fusion: 0.6,
    },
    Scale {
        sigma: 2.0,
        radius: 6,
        dilation: 1,
        fusion: 0.3,
    },
    Scale {
        sigma: 2.0,
        radius: 6,
        dilation: 2,
        fusion: 0.1,
    },
];
/// Sigmoid gain and threshold of the side and fused classifiers.
const GAIN: f32 = 8.0;
const THRESHOLD: f32 = 0.3;
const EPSILON: f32 = 1e-6;

/// Pixels of context the model needs on each side of a crop.
pub const SUPPORT_PX: u32 = 12;

/// Smoothing and derivative taps for σ, normalised so that a unit step gives a unit
/// response and a unit ramp a unit slope.
fn kernels(sigma: f64, radius: usize) -> (Vec<f32>, Vec<f32>) {
    let taps: Vec<f64> = (0..=2 * radius).map(|i| i as f64 - radius as f64).collect();
    let g: Vec<f64> = taps
        .iter()
        .map(|u| (-u * u / (2.0 * sigma * sigma)).exp())
        .collect();
    let gs: f64 = g.iter().sum();
    let d: Vec<f64> = taps.iter().zip(&g).map(|(u, g)| -u * g).collect();
    // Correlation with d of the ramp f(u) = u gives Σ u·d(u); make it 1.
    let ds: f64 = taps.iter().zip(&d).map(|(u, d)| u * d).sum();
    (
        g.iter().map(|v| (v / gs) as f32).collect(),
        d.iter().map(|v| (v / ds) as f32).collect(),
    )
}

/// The gain that makes a step of contrast C peak at C: the inverse of the derivative
/// kernel's response to a unit step, which is the sum of its taps on one side (dilation
/// spreads the taps but does not change that sum).
fn side_scale(scale: &Scale) -> f32 {
    let (_, d) = kernels(scale.sigma, scale.radius);
    1.0 / d[scale.radius + 1..].iter().map(|v| v.abs()).sum::<f32>()
}

/// The ONNX file's bytes.
pub fn onnx_bytes() -> Vec<u8> {
    let mut nodes = Vec::new();
    let mut inits = Vec::new();
    let mut sides = Vec::new();
    for (q, scale) in SCALES.iter().enumerate() {
        let (g, d) = kernels(scale.sigma, scale.radius);
        let k = g.len() as i64;
        let pad = (scale.radius * scale.dilation) as i64;
        let dil = scale.dilation as i64;
        let mut vertical = g.clone();
        vertical.extend(&d);
        inits.push(float_tensor(&format!("v{q}"), &[2, 1, k, 1], &vertical));
        let mut horizontal = d.clone();
        horizontal.extend(&g);
        inits.push(float_tensor(&format!("h{q}"), &[2, 1, 1, k], &horizontal));
        let s = side_scale(scale);
        inits.push(float_tensor(
            &format!("sum{q}"),
            &[1, 2, 1, 1],
            &[s * s, s * s],
        ));
        inits.push(float_tensor(&format!("eps{q}"), &[1], &[EPSILON]));
        inits.push(float_tensor(&format!("cls{q}"), &[1, 1, 1, 1], &[GAIN]));
        inits.push(float_tensor(
            &format!("clsb{q}"),
            &[1],
            &[-GAIN * THRESHOLD],
        ));
        nodes.push(node(
            "Conv",
            &format!("smooth_y{q}"),
            &["image", &format!("v{q}")],
            &[&format!("vy{q}")],
            &[
                ("kernel_shape", Attr::Ints(vec![k, 1])),
                ("pads", Attr::Ints(vec![pad, 0, pad, 0])),
                ("dilations", Attr::Ints(vec![dil, 1])),
            ],
        ));
        nodes.push(node(
            "Conv",
            &format!("grad{q}"),
            &[&format!("vy{q}"), &format!("h{q}")],
            &[&format!("g{q}")],
            &[
                ("kernel_shape", Attr::Ints(vec![1, k])),
                ("pads", Attr::Ints(vec![0, pad, 0, pad])),
                ("dilations", Attr::Ints(vec![1, dil])),
                ("group", Attr::Int(2)),
            ],
        ));
        nodes.push(node(
            "Mul",
            &format!("square{q}"),
            &[&format!("g{q}"), &format!("g{q}")],
            &[&format!("gg{q}")],
            &[],
        ));
        nodes.push(node(
            "Conv",
            &format!("energy{q}"),
            &[&format!("gg{q}"), &format!("sum{q}"), &format!("eps{q}")],
            &[&format!("e{q}")],
            &[("kernel_shape", Attr::Ints(vec![1, 1]))],
        ));
        nodes.push(node(
            "Sqrt",
            &format!("magnitude{q}"),
            &[&format!("e{q}")],
            &[&format!("a{q}")],
            &[],
        ));
        nodes.push(node(
            "Conv",
            &format!("side_score{q}"),
            &[&format!("a{q}"), &format!("cls{q}"), &format!("clsb{q}")],
            &[&format!("sz{q}")],
            &[("kernel_shape", Attr::Ints(vec![1, 1]))],
        ));
        nodes.push(node(
            "Sigmoid",
            &format!("side_sigmoid{q}"),
            &[&format!("sz{q}")],
            &[&format!("side{}", q + 1)],
            &[],
        ));
        sides.push(format!("a{q}"));
    }
    let fusion: Vec<f32> = SCALES.iter().map(|s| GAIN * s.fusion).collect();
    inits.push(float_tensor(
        "fuse_w",
        &[1, SCALES.len() as i64, 1, 1],
        &fusion,
    ));
    inits.push(float_tensor("fuse_b", &[1], &[-GAIN * THRESHOLD]));
    let side_refs: Vec<&str> = sides.iter().map(String::as_str).collect();
    nodes.push(node(
        "Concat",
        "sides",
        &side_refs,
        &["stack"],
        &[("axis", Attr::Int(1))],
    ));
    nodes.push(node(
        "Conv",
        "fuse",
        &["stack", "fuse_w", "fuse_b"],
        &["fz"],
        &[("kernel_shape", Attr::Ints(vec![1, 1]))],
    ));
    nodes.push(node("Sigmoid", "fuse_sigmoid", &["fz"], &["fused"], &[]));

    let dims = || {
        [
            Dim::Named("N"),
            Dim::Fixed(1),
            Dim::Named("H"),
            Dim::Named("W"),
        ]
    };
    let mut outputs: Vec<Message> = vec![float_value("fused", &dims())];
    for q in 1..=SCALES.len() {
        outputs.push(float_value(&format!("side{q}"), &dims()));
    }
    let g = graph(
        "hedpf_builtin_edges",
        nodes,
        inits,
        vec![float_value("image", &dims())],
        outputs,
    );
    model(
        g,
        17,
        "hedpf",
        "HED-shaped edge model with hand-set derivative-of-Gaussian side outputs (σ = 1, 2, 4 px), fusion 0.6/0.3/0.1 and a sigmoid. Input: gray in [0, 1], NCHW. Not trained.",
    )
}

/// Plain-Rust evaluation of the same graph for one `h`×`w` gray image in [0, 1]:
/// the fused map, in the ONNX operators' order of operations.
pub fn reference(image: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut stack = Vec::new();
    for scale in &SCALES {
        let (g, d) = kernels(scale.sigma, scale.radius);
        let r = scale.radius as isize;
        let dil = scale.dilation as isize;
        let at = |img: &[f32], y: isize, x: isize| -> f32 {
            if y < 0 || x < 0 || y >= h as isize || x >= w as isize {
                0.0
            } else {
                img[y as usize * w + x as usize]
            }
        };
        let mut smooth_y = vec![0f32; h * w];
        let mut deriv_y = vec![0f32; h * w];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let (mut s, mut dd) = (0f32, 0f32);
                for t in -r..=r {
                    let v = at(image, y + t * dil, x);
                    s += g[(t + r) as usize] * v;
                    dd += d[(t + r) as usize] * v;
                }
                smooth_y[y as usize * w + x as usize] = s;
                deriv_y[y as usize * w + x as usize] = dd;
            }
        }
        let sc = side_scale(scale);
        let mut a = vec![0f32; h * w];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let (mut gx, mut gy) = (0f32, 0f32);
                for t in -r..=r {
                    gx += d[(t + r) as usize] * at(&smooth_y, y, x + t * dil);
                    gy += g[(t + r) as usize] * at(&deriv_y, y, x + t * dil);
                }
                a[y as usize * w + x as usize] =
                    ((sc * sc) * (gx * gx) + (sc * sc) * (gy * gy) + EPSILON).sqrt();
            }
        }
        stack.push(a);
    }
    (0..h * w)
        .map(|i| {
            let z: f32 = SCALES
                .iter()
                .zip(&stack)
                .map(|(s, a)| GAIN * s.fusion * a[i])
                .sum::<f32>()
                - GAIN * THRESHOLD;
            1.0 / (1.0 + (-z).exp())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_onnx_file_is_what_this_module_writes() {
        let committed = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/builtin-edges.onnx"
        ))
        .expect("models/builtin-edges.onnx is committed");
        assert!(
            committed == onnx_bytes(),
            "models/builtin-edges.onnx is stale: run `cargo run -- edge-model write-builtin`"
        );
    }

    #[test]
    fn a_step_of_contrast_c_peaks_at_c_on_every_side() {
        for scale in &SCALES {
            let (_, d) = kernels(scale.sigma, scale.radius);
            // Unit step between taps r and r+1, dilated taps: the peak response.
            let peak: f32 = d[scale.radius + 1..].iter().map(|v| v.abs()).sum::<f32>();
            assert!((peak * side_scale(scale) - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn the_fused_profile_across_a_step_is_a_symmetric_peak() {
        let (h, w) = (40, 64);
        // A vertical step at x = 32 (between columns 31 and 32), contrast 0.6.
        let img: Vec<f32> = (0..h * w)
            .map(|i| if i % w >= 32 { 0.7 } else { 0.1 })
            .collect();
        let e = reference(&img, h, w);
        let row = &e[20 * w..21 * w];
        let peak = (20..44)
            .max_by(|&a, &b| row[a].partial_cmp(&row[b]).unwrap())
            .unwrap();
        assert!(peak == 31 || peak == 32, "peak at {peak}");
        assert!((row[31] - row[32]).abs() < 1e-6, "{} {}", row[31], row[32]);
        for k in 1..10 {
            assert!(
                (row[31 - k] - row[32 + k]).abs() < 1e-5,
                "asymmetric at {k}"
            );
            assert!(row[31 - k] <= row[31 - k + 1] + 1e-7, "not monotone at {k}");
        }
        assert!(
            row[31] > 0.85 && row[10] < 0.15,
            "peak {} background {}",
            row[31],
            row[10]
        );
    }
}
