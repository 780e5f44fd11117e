//! The numeric core's vision stages: edges (HED-style CNN through ONNX Runtime) and
//! tracking (the 2-D particle filter). No I/O beyond reading model files.

pub mod edges;
pub mod pmm;
pub mod quality;
pub mod track;
