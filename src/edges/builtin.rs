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

use super::onnx_writer::{Attr, Dim, float_tensor, float_value, graph, model, node};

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

/// Taps of the merged filter bank: every scale's kernels (dilation applied) on one
/// support of 2·SUPPORT_PX + 1 taps, zero outside. Rows: for scale q, 2q is the
/// smoothing kernel and 2q + 1 the derivative.
fn filter_bank() -> Vec<[f32; TAPS]> {
    let mut rows = Vec::with_capacity(2 * SCALES.len());
    for scale in &SCALES {
        let (g, d) = kernels(scale.sigma, scale.radius);
        let mut smooth = [0f32; TAPS];
        let mut deriv = [0f32; TAPS];
        for t in 0..g.len() {
            let at = SUPPORT_PX as usize + (t * scale.dilation) - scale.radius * scale.dilation;
            smooth[at] = g[t];
            deriv[at] = d[t];
        }
        rows.push(smooth);
        rows.push(deriv);
    }
    rows
}

/// Taps of the shared support.
const TAPS: usize = 2 * SUPPORT_PX as usize + 1;

/// The ONNX file's bytes. Two convolution layers make the side outputs: the first filters
/// columns with the whole bank (1 → 6 maps: smoothed and differentiated in y at each
/// scale), the second filters each map's rows with its partner (the derivative for a
/// smoothed map, the smoothing for a differentiated one), giving gx and gy per scale.
/// Both are valid-mode (no padding), so the output is the input less `SUPPORT_PX` on
/// every side and only pixels with full context are computed.
pub fn onnx_bytes() -> Vec<u8> {
    let bank = filter_bank();
    let k = TAPS as i64;
    let maps = bank.len() as i64;
    let column: Vec<f32> = bank.iter().flatten().copied().collect();
    // Map 2q (smoothed in y) takes the derivative in x; map 2q+1 the smoothing.
    let row: Vec<f32> = (0..bank.len())
        .flat_map(|m| bank[m ^ 1].iter().copied())
        .collect();
    let energy: Vec<f32> = SCALES
        .iter()
        .flat_map(|s| {
            let g = side_scale(s);
            [g * g, g * g]
        })
        .collect();
    let sides = SCALES.len() as i64;
    let fusion: Vec<f32> = SCALES.iter().map(|s| GAIN * s.fusion).collect();
    let inits = vec![
        float_tensor("bank_y", &[maps, 1, k, 1], &column),
        float_tensor("bank_x", &[maps, 1, 1, k], &row),
        float_tensor("energy_w", &[sides, 2, 1, 1], &energy),
        float_tensor("energy_b", &[sides], &vec![EPSILON; sides as usize]),
        float_tensor("fuse_w", &[1, sides, 1, 1], &fusion),
        float_tensor("fuse_b", &[1], &[-GAIN * THRESHOLD]),
    ];
    let nodes = vec![
        node(
            "Conv",
            "filter_columns",
            &["image", "bank_y"],
            &["columns"],
            &[("kernel_shape", Attr::Ints(vec![k, 1]))],
        ),
        node(
            "Conv",
            "filter_rows",
            &["columns", "bank_x"],
            &["gradients"],
            &[
                ("kernel_shape", Attr::Ints(vec![1, k])),
                ("group", Attr::Int(maps)),
            ],
        ),
        node(
            "Mul",
            "square",
            &["gradients", "gradients"],
            &["squares"],
            &[],
        ),
        node(
            "Conv",
            "energy",
            &["squares", "energy_w", "energy_b"],
            &["energies"],
            &[
                ("kernel_shape", Attr::Ints(vec![1, 1])),
                ("group", Attr::Int(sides)),
            ],
        ),
        // The side outputs: gradient magnitude per scale, a step of contrast C peaking at C.
        node("Sqrt", "magnitude", &["energies"], &["sides"], &[]),
        node(
            "Conv",
            "fuse",
            &["sides", "fuse_w", "fuse_b"],
            &["fused_score"],
            &[("kernel_shape", Attr::Ints(vec![1, 1]))],
        ),
        node("Sigmoid", "fuse_sigmoid", &["fused_score"], &["fused"], &[]),
    ];
    let dims = |h: &'static str, w: &'static str| {
        [Dim::Named("N"), Dim::Fixed(1), Dim::Named(h), Dim::Named(w)]
    };
    let g = graph(
        "hedpf_builtin_edges",
        nodes,
        inits,
        vec![float_value("image", &dims("H", "W"))],
        vec![float_value("fused", &dims("H_minus_24", "W_minus_24"))],
    );
    model(
        g,
        17,
        "hedpf",
        "HED-shaped edge model with hand-set derivative-of-Gaussian side outputs (σ = 1, 2, 4 px), fusion 0.6/0.3/0.1 and a sigmoid. Input: gray in [0, 1], NCHW. Output: the fused map of the input's interior, 12 px smaller on every side (valid convolutions). Not trained.",
    )
}

/// Plain-Rust evaluation of the same graph for one `h`×`w` gray image in [0, 1]: the
/// fused map of its interior, (h − 24)×(w − 24), computed per scale with its own taps.
pub fn reference(image: &[f32], h: usize, w: usize) -> Vec<f32> {
    let m = SUPPORT_PX as isize;
    let (oh, ow) = (h - 2 * m as usize, w - 2 * m as usize);
    let mut stack = Vec::new();
    for scale in &SCALES {
        let (g, d) = kernels(scale.sigma, scale.radius);
        let r = scale.radius as isize;
        let dil = scale.dilation as isize;
        // Columns filtered over the full width, rows of the output only.
        let mut smooth_y = vec![0f32; oh * w];
        let mut deriv_y = vec![0f32; oh * w];
        for y in 0..oh as isize {
            for x in 0..w {
                let (mut s, mut dd) = (0f32, 0f32);
                for t in -r..=r {
                    let v = image[(y + m + t * dil) as usize * w + x];
                    s += g[(t + r) as usize] * v;
                    dd += d[(t + r) as usize] * v;
                }
                smooth_y[y as usize * w + x] = s;
                deriv_y[y as usize * w + x] = dd;
            }
        }
        let sc = side_scale(scale);
        let mut a = vec![0f32; oh * ow];
        for y in 0..oh {
            for x in 0..ow as isize {
                let (mut gx, mut gy) = (0f32, 0f32);
                for t in -r..=r {
                    let at = y * w + (x + m + t * dil) as usize;
                    gx += d[(t + r) as usize] * smooth_y[at];
                    gy += g[(t + r) as usize] * deriv_y[at];
                }
                a[y * ow + x as usize] =
                    ((sc * sc) * (gx * gx) + (sc * sc) * (gy * gy) + EPSILON).sqrt();
            }
        }
        stack.push(a);
    }
    (0..oh * ow)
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
        // The output is the input's interior: input column c is output column c − 12.
        let ow = w - 24;
        assert_eq!(e.len(), (h - 24) * ow);
        let row = &e[8 * ow..9 * ow];
        let peak = (8..32)
            .max_by(|&a, &b| row[a].partial_cmp(&row[b]).unwrap())
            .unwrap();
        assert!(peak == 19 || peak == 20, "peak at {peak}");
        assert!((row[19] - row[20]).abs() < 1e-6, "{} {}", row[19], row[20]);
        for k in 1..10 {
            assert!(
                (row[19 - k] - row[20 + k]).abs() < 1e-5,
                "asymmetric at {k}"
            );
            assert!(row[19 - k] <= row[19 - k + 1] + 1e-7, "not monotone at {k}");
        }
        assert!(
            row[19] > 0.85 && row[0] < 0.15,
            "peak {} background {}",
            row[19],
            row[0]
        );
    }
}
