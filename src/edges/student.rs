//! `hed-student`: a small network distilled from `hed-bsds` (see `examples/distill.rs`),
//! cheap enough to run on every ROI crop of every frame. Gray input scaled to about ±2;
//! dilated 3×3 convolutions with ReLU (dilations 1, 2, 4, 8: a 31-px receptive field and
//! no pooling, so its map moves with the image, whatever the crop's phase); a 1×1
//! convolution to one logit; sigmoid. 'Same' zero padding: the output is the input's size,
//! and a crop needs [`CROP_PADDING`] px of context for the ROI to be out of the padding's
//! reach.
//!
//! The weights are a small JSON file in `models/`, made again by
//! `cargo run --release --example distill`; [`onnx_bytes`] writes the graph and
//! [`Student::logits`] is the plain forward pass the tests hold the graph to.

use serde::{Deserialize, Serialize};

use super::conv::push_node;
pub use super::conv::{Conv, convolve};
use super::onnx_writer::{Dim, float_value, graph, model, node};

pub const NAME: &str = "hed-student";
/// Input scaling: pixel · SCALE − MEAN.
pub const SCALE: f32 = 1.0 / 64.0;
pub const MEAN: f32 = 2.0;
/// Each 3×3 layer's dilation.
pub const DILATIONS: [usize; 4] = [1, 2, 4, 8];
/// Half the receptive field (1 + 2·(1 + 2 + 4 + 8) = 31 px), plus one.
pub const CROP_PADDING: u32 = 16;

/// The student's layers, first to last; the last is the 1×1 to one logit.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Student {
    /// How the weights were made (the distillation's figures and command).
    pub recipe: String,
    pub layers: Vec<Conv>,
}

impl Student {
    /// `width` channels per hidden layer, weights drawn from `seed` (He initialisation).
    pub fn initial(width: usize, seed: u64) -> Self {
        let stream = crate::rng::Stream::new(seed, 0x5354_5544);
        let mut counter = 0u64;
        let mut layer = |inputs: usize, outputs: usize, size: usize, dilation: usize| {
            let scale = (2.0 / (inputs * size * size) as f64).sqrt();
            let weight = (0..outputs * inputs * size * size)
                .map(|_| {
                    counter += 1;
                    (stream.normal(counter) * scale) as f32
                })
                .collect();
            Conv {
                outputs,
                inputs,
                size,
                dilation,
                weight,
                bias: vec![0.0; outputs],
            }
        };
        let mut layers = Vec::new();
        let mut channels = 1;
        for d in DILATIONS {
            layers.push(layer(channels, width, 3, d));
            channels = width;
        }
        layers.push(layer(channels, 1, 1, 1));
        Self {
            recipe: String::new(),
            layers,
        }
    }

    /// Every layer's output for one gray image (pixels 0..255): the scaled input, then
    /// each layer's (after ReLU, but the last's logits).
    pub fn activations(&self, pixels: &[f32], height: usize, width: usize) -> Vec<Vec<f32>> {
        let mut maps = vec![pixels.iter().map(|p| p * SCALE - MEAN).collect::<Vec<_>>()];
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let mut out = convolve(layer, &maps[l], height, width);
            if l < last {
                out.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            maps.push(out);
        }
        maps
    }

    /// The logit map of one gray image.
    pub fn logits(&self, pixels: &[f32], height: usize, width: usize) -> Vec<f32> {
        self.activations(pixels, height, width)
            .pop()
            .expect("a layer")
    }
}

/// The ONNX graph: input `image` (N, 1, H, W), pixel · SCALE − MEAN; output `fused`
/// (N, 1, H, W), probabilities.
pub fn onnx_bytes(student: &Student) -> Vec<u8> {
    let mut nodes = Vec::new();
    let mut inits = Vec::new();
    let mut x = "image".to_owned();
    let last = student.layers.len() - 1;
    for (l, layer) in student.layers.iter().enumerate() {
        let name = format!("conv{}", l + 1);
        push_node(&mut nodes, &mut inits, &name, &x, layer);
        x = name;
        if l < last {
            let relu = format!("{x}.relu");
            nodes.push(node("Relu", &relu, &[&x], &[&relu], &[]));
            x = relu;
        }
    }
    nodes.push(node("Sigmoid", "fused", &[&x], &["fused"], &[]));
    let dims = [
        Dim::Named("batch"),
        Dim::Fixed(1),
        Dim::Named("height"),
        Dim::Named("width"),
    ];
    let g = graph(
        "hed_student",
        nodes,
        inits,
        vec![float_value("image", &dims)],
        vec![float_value("fused", &dims)],
    );
    model(g, 17, "hedpf", &student.recipe)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edges::CropBatch;
    use crate::models::Registry;

    #[test]
    fn the_shipped_student_graph_computes_its_plain_forward_pass() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/hed-student.weights.json"
        ))
        .expect("the student's weights are shipped");
        let student: Student = serde_json::from_str(&text).unwrap();
        let shipped = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/hed-student.onnx"
        ))
        .unwrap();
        assert!(
            shipped == onnx_bytes(&student),
            "models/hed-student.onnx is not the graph of models/hed-student.weights.json"
        );
        let model = Registry::new(&[], 1).unwrap().get(NAME).unwrap();
        let (h, w) = (29, 41);
        let stream = crate::rng::Stream::new(3, 9);
        let pixels: Vec<f32> = (0..2 * h * w)
            .map(|i| {
                let (c, y, x) = (i / (h * w), (i / w) % h, i % w);
                let block = if (x + 3 * c) / 9 % 2 == (y / 7) % 2 {
                    180.0
                } else {
                    60.0
                };
                (block + 10.0 * stream.normal(i as u64)) as f32
            })
            .collect();
        let batch = CropBatch {
            count: 2,
            height: h,
            width: w,
            pixels,
        };
        let got = model.edges(&batch).unwrap();
        let mut worst = 0f32;
        for c in 0..2 {
            let want = student.logits(batch.crop(c), h, w);
            for (a, z) in got.crop(c).iter().zip(&want) {
                worst = worst.max((a - 1.0 / (1.0 + (-z).exp())).abs());
            }
        }
        assert!(worst < 1e-5, "largest difference {worst}");
    }
}
