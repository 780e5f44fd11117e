//! Just enough of the ONNX protobuf format to write the built-in model: a graph of
//! nodes with float initializers, int/float attributes and symbolic input dimensions.
//! Field numbers are those of onnx.proto (ModelProto, GraphProto, NodeProto, ...).

/// A protobuf message under construction.
#[derive(Default)]
pub struct Message(Vec<u8>);

impl Message {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }

    fn key(&mut self, field: u32, wire: u8) {
        self.varint(((field as u64) << 3) | wire as u64);
    }

    pub fn int(mut self, field: u32, v: i64) -> Self {
        self.key(field, 0);
        self.varint(v as u64);
        self
    }

    pub fn float(mut self, field: u32, v: f32) -> Self {
        self.key(field, 5);
        self.0.extend(v.to_le_bytes());
        self
    }

    pub fn bytes(mut self, field: u32, data: &[u8]) -> Self {
        self.key(field, 2);
        self.varint(data.len() as u64);
        self.0.extend(data);
        self
    }

    pub fn string(self, field: u32, s: &str) -> Self {
        self.bytes(field, s.as_bytes())
    }

    pub fn message(self, field: u32, m: Message) -> Self {
        self.bytes(field, &m.0)
    }

    pub fn into_bytes(self) -> Vec<u8> {
        self.0
    }
}

/// A node attribute.
pub enum Attr {
    Int(i64),
    Ints(Vec<i64>),
    Float(f32),
    Str(&'static str),
}

/// NodeProto: inputs, outputs, op type and attributes.
pub fn node(
    op: &str,
    name: &str,
    inputs: &[&str],
    outputs: &[&str],
    attrs: &[(&str, Attr)],
) -> Message {
    let mut m = Message::default();
    for i in inputs {
        m = m.string(1, i);
    }
    for o in outputs {
        m = m.string(2, o);
    }
    m = m.string(3, name).string(4, op);
    for (attr_name, attr) in attrs {
        let mut a = Message::default().string(1, attr_name);
        a = match attr {
            Attr::Float(f) => a.float(2, *f).int(20, 1),
            Attr::Int(i) => a.int(3, *i).int(20, 2),
            Attr::Str(text) => a.string(4, text).int(20, 3),
            Attr::Ints(v) => {
                let mut a = a;
                for i in v {
                    a = a.int(8, *i);
                }
                a.int(20, 7)
            }
        };
        m = m.message(5, a);
    }
    m
}

/// TensorProto holding float data.
pub fn float_tensor(name: &str, dims: &[i64], data: &[f32]) -> Message {
    assert_eq!(
        dims.iter().product::<i64>() as usize,
        data.len(),
        "tensor {name}: dims and data disagree"
    );
    let mut m = Message::default();
    for d in dims {
        m = m.int(1, *d);
    }
    let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    m.int(2, 1).string(8, name).bytes(9, &raw)
}

/// A dimension: a fixed size or a symbolic name.
pub enum Dim<'a> {
    Fixed(i64),
    Named(&'a str),
}

/// ValueInfoProto for a float tensor.
pub fn float_value(name: &str, dims: &[Dim<'_>]) -> Message {
    let mut shape = Message::default();
    for d in dims {
        let dim = match d {
            Dim::Fixed(v) => Message::default().int(1, *v),
            Dim::Named(s) => Message::default().string(2, s),
        };
        shape = shape.message(1, dim);
    }
    let tensor_type = Message::default().int(1, 1).message(2, shape);
    let type_proto = Message::default().message(1, tensor_type);
    Message::default().string(1, name).message(2, type_proto)
}

/// ModelProto around a graph, for the default opset at `opset`.
pub fn model(graph: Message, opset: i64, producer: &str, doc: &str) -> Vec<u8> {
    let opset_import = Message::default().string(1, "").int(2, opset);
    Message::default()
        .int(1, 8) // IR version 8
        .string(2, producer)
        .string(3, env!("CARGO_PKG_VERSION"))
        .string(6, doc)
        .message(7, graph)
        .message(8, opset_import)
        .into_bytes()
}

/// GraphProto from its parts.
pub fn graph(
    name: &str,
    nodes: Vec<Message>,
    initializers: Vec<Message>,
    inputs: Vec<Message>,
    outputs: Vec<Message>,
) -> Message {
    let mut g = Message::default();
    for n in nodes {
        g = g.message(1, n);
    }
    g = g.string(2, name);
    for t in initializers {
        g = g.message(5, t);
    }
    for i in inputs {
        g = g.message(11, i);
    }
    for o in outputs {
        g = g.message(12, o);
    }
    g
}
