//! One convolution layer of a learned edge model: its weights, its plain-Rust evaluation
//! ('same' zero padding, any dilation) and its ONNX node. `hed-bsds` and `hed-student`
//! write their graphs with [`push_node`] and check them against forward passes built on
//! [`convolve`].

use serde::{Deserialize, Serialize};

use super::onnx_writer::{Attr, Message, float_tensor, node};

/// Weights in ONNX order (out, in, k, k), biases, and the dilation.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Conv {
    pub outputs: usize,
    pub inputs: usize,
    pub size: usize,
    pub dilation: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Conv {
    pub fn at(&self, o: usize, i: usize, ky: usize, kx: usize) -> f32 {
        self.weight[((o * self.inputs + i) * self.size + ky) * self.size + kx]
    }
}

/// The layer over `input` (its `inputs` planes of `height × width`), zero padding: its
/// `outputs` planes of the same size.
pub fn convolve(conv: &Conv, input: &[f32], height: usize, width: usize) -> Vec<f32> {
    let plane = height * width;
    let mut out = vec![0f32; conv.outputs * plane];
    let r = (conv.size / 2) as isize;
    for o in 0..conv.outputs {
        let dst = &mut out[o * plane..(o + 1) * plane];
        dst.fill(conv.bias[o]);
        for i in 0..conv.inputs {
            let src = &input[i * plane..(i + 1) * plane];
            for ky in 0..conv.size {
                for kx in 0..conv.size {
                    let k = conv.at(o, i, ky, kx);
                    let dy = (ky as isize - r) * conv.dilation as isize;
                    let dx = (kx as isize - r) * conv.dilation as isize;
                    let (x_lo, x_hi) = (
                        (-dx).max(0) as usize,
                        (width as isize - dx.max(0)).max(0) as usize,
                    );
                    for y in 0..height {
                        let sy = y as isize + dy;
                        if sy < 0 || sy >= height as isize || x_lo >= x_hi {
                            continue;
                        }
                        let row = &src[sy as usize * width..(sy as usize + 1) * width];
                        let d = &mut dst[y * width..(y + 1) * width];
                        for x in x_lo..x_hi {
                            d[x] += k * row[(x as isize + dx) as usize];
                        }
                    }
                }
            }
        }
    }
    out
}

/// Adds the layer as an ONNX `Conv` node named `name` reading `input` (output `name`),
/// with its initializers `name.w` and `name.b`, 'same' zero padding.
pub fn push_node(
    nodes: &mut Vec<Message>,
    inits: &mut Vec<Message>,
    name: &str,
    input: &str,
    conv: &Conv,
) {
    let (w, b) = (format!("{name}.w"), format!("{name}.b"));
    let k = conv.size as i64;
    inits.push(float_tensor(
        &w,
        &[conv.outputs as i64, conv.inputs as i64, k, k],
        &conv.weight,
    ));
    inits.push(float_tensor(&b, &[conv.outputs as i64], &conv.bias));
    let d = conv.dilation as i64;
    let pad = (k - 1) / 2 * d;
    nodes.push(node(
        "Conv",
        name,
        &[input, &w, &b],
        &[name],
        &[
            ("kernel_shape", Attr::Ints(vec![k, k])),
            ("dilations", Attr::Ints(vec![d, d])),
            ("pads", Attr::Ints(vec![pad, pad, pad, pad])),
        ],
    ));
}
