//! ONNX export of a multilayer perceptron (the DDPG actor, paper Sec. III-B), without protoc.
//!
//! # API
//!
//! ```text
//! pub struct Dense { n_in, n_out, weight: Vec<f32> /* row-major [n_out][n_in] */, bias: Vec<f32> }
//! pub enum Activation { Relu, Tanh, Identity }
//! pub fn export_mlp(input_name, output_name, layers: &[(Dense, Activation)]) -> Result<Vec<u8>, ExportError>
//! ```
//!
//! `weight` is laid out as candle's `Linear` stores it (`[out, in]`, row-major), so each
//! layer is one `Gemm(x, W, b)` with `transB = 1`: `y = x Wᵀ + b`, followed by `Relu`, `Tanh`
//! or nothing. The graph input is `float[batch, n_in]` with a symbolic batch dimension, the
//! output `float[batch, n_out]`. [`forward`] is the same computation in plain Rust (f32,
//! the reference the ONNX Runtime tests compare against).
//!
//! # Encoding
//!
//! The protobuf messages below are the subset of `onnx.proto` (ONNX IR) that such a graph
//! needs, written by hand as prost messages with the official field numbers — no `.proto`
//! compilation step, no protoc. Fields this exporter never sets are left out; protobuf
//! readers treat absent fields as defaults, so the file is a valid `ModelProto`.
//! IR version 8 and default-domain opset 17 are read by every ONNX Runtime ≥ 1.14 (the
//! `api-20` floor of `ort` is 1.20).

use prost::Message;

/// `TensorProto.DataType.FLOAT`.
const DATA_TYPE_FLOAT: i32 = 1;
/// `AttributeProto.AttributeType.INT`.
const ATTRIBUTE_TYPE_INT: i32 = 2;
/// ONNX IR version written (IR 8 = ONNX 1.10+).
pub const IR_VERSION: i64 = 8;
/// Default-domain operator set written.
pub const OPSET_VERSION: i64 = 17;

/// `onnx.ModelProto` (subset).
#[derive(Clone, PartialEq, Message)]
pub struct ModelProto {
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    #[prost(string, tag = "2")]
    pub producer_name: String,
    #[prost(string, tag = "3")]
    pub producer_version: String,
    #[prost(string, tag = "6")]
    pub doc_string: String,
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetIdProto>,
}

/// `onnx.OperatorSetIdProto`.
#[derive(Clone, PartialEq, Message)]
pub struct OperatorSetIdProto {
    /// Empty = the default `ai.onnx` domain.
    #[prost(string, tag = "1")]
    pub domain: String,
    #[prost(int64, tag = "2")]
    pub version: i64,
}

/// `onnx.GraphProto` (subset).
#[derive(Clone, PartialEq, Message)]
pub struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    pub name: String,
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

/// `onnx.NodeProto` (subset).
#[derive(Clone, PartialEq, Message)]
pub struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    #[prost(string, tag = "3")]
    pub name: String,
    #[prost(string, tag = "4")]
    pub op_type: String,
    #[prost(message, repeated, tag = "5")]
    pub attribute: Vec<AttributeProto>,
}

/// `onnx.AttributeProto` (subset: integer attributes).
#[derive(Clone, PartialEq, Message)]
pub struct AttributeProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(int64, tag = "3")]
    pub i: i64,
    /// `AttributeType`; required by ONNX Runtime to tell which value field is meant.
    #[prost(int32, tag = "20")]
    pub r#type: i32,
}

/// `onnx.TensorProto` (subset: float tensors stored as raw little-endian bytes).
#[derive(Clone, PartialEq, Message)]
pub struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    pub dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    #[prost(string, tag = "8")]
    pub name: String,
    #[prost(bytes = "vec", tag = "9")]
    pub raw_data: Vec<u8>,
}

/// `onnx.ValueInfoProto`.
#[derive(Clone, PartialEq, Message)]
pub struct ValueInfoProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
}

/// `onnx.TypeProto` (subset: the `tensor_type` arm of its `value` oneof, field 1).
#[derive(Clone, PartialEq, Message)]
pub struct TypeProto {
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TypeProtoTensor>,
}

/// `onnx.TypeProto.Tensor`.
#[derive(Clone, PartialEq, Message)]
pub struct TypeProtoTensor {
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

/// `onnx.TensorShapeProto`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<Dimension>,
}

/// `onnx.TensorShapeProto.Dimension`: a fixed size or a symbolic name (oneof `value`).
#[derive(Clone, PartialEq, Message)]
pub struct Dimension {
    #[prost(oneof = "DimensionValue", tags = "1, 2")]
    pub value: Option<DimensionValue>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
pub enum DimensionValue {
    #[prost(int64, tag = "1")]
    DimValue(i64),
    #[prost(string, tag = "2")]
    DimParam(String),
}

/// One fully connected layer, weights as candle's `Linear` holds them.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub n_in: usize,
    pub n_out: usize,
    /// Row-major `[n_out][n_in]`.
    pub weight: Vec<f32>,
    /// `n_out` values.
    pub bias: Vec<f32>,
}

/// What follows a layer's affine map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
    Identity,
}

/// Why an MLP cannot be exported.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExportError {
    #[error("an MLP needs at least one layer")]
    NoLayers,
    #[error("layer {layer}: {what}")]
    Shape { layer: usize, what: String },
    #[error("tensor names must be non-empty and distinct (input {input:?}, output {output:?})")]
    Names { input: String, output: String },
}

/// Checks that the layers chain (`n_out` of one = `n_in` of the next) and match their data.
fn check(layers: &[(Dense, Activation)]) -> Result<(), ExportError> {
    if layers.is_empty() {
        return Err(ExportError::NoLayers);
    }
    let mut prev: Option<usize> = None;
    for (layer, (d, _)) in layers.iter().enumerate() {
        let shape = |what: String| ExportError::Shape { layer, what };
        if d.n_in == 0 || d.n_out == 0 {
            return Err(shape(format!("empty layer {}→{}", d.n_in, d.n_out)));
        }
        if d.weight.len() != d.n_in * d.n_out {
            return Err(shape(format!(
                "weight has {} values, [n_out = {}][n_in = {}] needs {}",
                d.weight.len(),
                d.n_out,
                d.n_in,
                d.n_out * d.n_in
            )));
        }
        if d.bias.len() != d.n_out {
            return Err(shape(format!(
                "bias has {} values, n_out = {}",
                d.bias.len(),
                d.n_out
            )));
        }
        if let Some(p) = prev
            && p != d.n_in
        {
            return Err(shape(format!(
                "n_in = {} but the previous layer outputs {p}",
                d.n_in
            )));
        }
        prev = Some(d.n_out);
    }
    Ok(())
}

fn float_tensor(name: String, dims: Vec<i64>, values: &[f32]) -> TensorProto {
    let mut raw_data = Vec::with_capacity(values.len() * 4);
    for v in values {
        raw_data.extend_from_slice(&v.to_le_bytes());
    }
    TensorProto {
        dims,
        data_type: DATA_TYPE_FLOAT,
        name,
        raw_data,
    }
}

fn value_info(name: &str, n: usize) -> ValueInfoProto {
    ValueInfoProto {
        name: name.to_owned(),
        r#type: Some(TypeProto {
            tensor_type: Some(TypeProtoTensor {
                elem_type: DATA_TYPE_FLOAT,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        Dimension {
                            value: Some(DimensionValue::DimParam("batch".into())),
                        },
                        Dimension {
                            value: Some(DimensionValue::DimValue(n as i64)),
                        },
                    ],
                }),
            }),
        }),
    }
}

fn node(op: &str, name: String, input: Vec<String>, output: String) -> NodeProto {
    NodeProto {
        input,
        output: vec![output],
        name,
        op_type: op.to_owned(),
        attribute: Vec::new(),
    }
}

/// The `ModelProto` of the MLP (see the module docs); [`export_mlp`] encodes it.
pub fn mlp_model(
    input_name: &str,
    output_name: &str,
    layers: &[(Dense, Activation)],
) -> Result<ModelProto, ExportError> {
    check(layers)?;
    if input_name.is_empty() || output_name.is_empty() || input_name == output_name {
        return Err(ExportError::Names {
            input: input_name.to_owned(),
            output: output_name.to_owned(),
        });
    }
    let mut nodes = Vec::new();
    let mut initializer = Vec::new();
    let mut x = input_name.to_owned();
    let last = layers.len() - 1;
    for (k, (d, act)) in layers.iter().enumerate() {
        let (w, b) = (format!("l{k}.weight"), format!("l{k}.bias"));
        initializer.push(float_tensor(
            w.clone(),
            vec![d.n_out as i64, d.n_in as i64],
            &d.weight,
        ));
        initializer.push(float_tensor(b.clone(), vec![d.n_out as i64], &d.bias));
        let has_act = *act != Activation::Identity;
        let gemm_out = if k == last && !has_act {
            output_name.to_owned()
        } else {
            format!("l{k}.gemm")
        };
        let mut gemm = node(
            "Gemm",
            format!("l{k}.gemm"),
            vec![x, w, b],
            gemm_out.clone(),
        );
        gemm.attribute.push(AttributeProto {
            name: "transB".into(),
            i: 1,
            r#type: ATTRIBUTE_TYPE_INT,
        });
        nodes.push(gemm);
        x = gemm_out;
        if has_act {
            let op = if *act == Activation::Relu {
                "Relu"
            } else {
                "Tanh"
            };
            let out = if k == last {
                output_name.to_owned()
            } else {
                format!("l{k}.{}", op.to_lowercase())
            };
            nodes.push(node(
                op,
                format!("l{k}.{}", op.to_lowercase()),
                vec![x],
                out.clone(),
            ));
            x = out;
        }
    }
    let n_in = layers[0].0.n_in;
    let n_out = layers[last].0.n_out;
    Ok(ModelProto {
        ir_version: IR_VERSION,
        producer_name: "osprey".into(),
        producer_version: crate::VERSION.into(),
        doc_string: "Osprey DDPG arm policy (MLP)".into(),
        graph: Some(GraphProto {
            node: nodes,
            name: "mlp".into(),
            initializer,
            input: vec![value_info(input_name, n_in)],
            output: vec![value_info(output_name, n_out)],
        }),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET_VERSION,
        }],
    })
}

/// Encodes the MLP as ONNX model bytes (write them to `arm_policy.onnx`).
pub fn export_mlp(
    input_name: &str,
    output_name: &str,
    layers: &[(Dense, Activation)],
) -> Result<Vec<u8>, ExportError> {
    Ok(mlp_model(input_name, output_name, layers)?.encode_to_vec())
}

/// The MLP's forward pass for one input row, in plain f32 Rust (the reference the ONNX
/// Runtime tests compare with). `x.len()` must equal the first layer's `n_in`.
pub fn forward(layers: &[(Dense, Activation)], x: &[f32]) -> Result<Vec<f32>, ExportError> {
    check(layers)?;
    if x.len() != layers[0].0.n_in {
        return Err(ExportError::Shape {
            layer: 0,
            what: format!("input has {} values, n_in = {}", x.len(), layers[0].0.n_in),
        });
    }
    let mut cur = x.to_vec();
    for (d, act) in layers {
        let next: Vec<f32> = (0..d.n_out)
            .map(|o| {
                let row = &d.weight[o * d.n_in..(o + 1) * d.n_in];
                let y = row.iter().zip(&cur).map(|(w, v)| w * v).sum::<f32>() + d.bias[o];
                match act {
                    Activation::Relu => y.max(0.0),
                    Activation::Tanh => y.tanh(),
                    Activation::Identity => y,
                }
            })
            .collect();
        cur = next;
    }
    Ok(cur)
}

/// A deterministic pseudo-random MLP (ReLU layers, a tanh output; weights scaled by
/// 1/√n_in), for the tests and benchmarks of the export and the runtime.
pub fn random_mlp(sizes: &[usize], seed: u64) -> Vec<(Dense, Activation)> {
    let mut rng = crate::rng::Rng::new(seed);
    let mut next = move || (rng.uniform() * 2.0 - 1.0) as f32;
    let n = sizes.len() - 1;
    (0..n)
        .map(|k| {
            let (n_in, n_out) = (sizes[k], sizes[k + 1]);
            let gain = 1.0 / (n_in as f32).sqrt();
            let weight = (0..n_in * n_out).map(|_| next() * gain).collect();
            let bias = (0..n_out).map(|_| next() * 0.1).collect();
            let act = if k + 1 == n {
                Activation::Tanh
            } else {
                Activation::Relu
            };
            (
                Dense {
                    n_in,
                    n_out,
                    weight,
                    bias,
                },
                act,
            )
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn given_an_mlp_when_exported_then_the_bytes_decode_to_the_graph() {
        let layers = random_mlp(&[7, 64, 64, 2], 3);
        let bytes = export_mlp("obs", "action", &layers).unwrap();
        let m = ModelProto::decode(bytes.as_slice()).unwrap();
        assert_eq!(m.ir_version, IR_VERSION);
        assert_eq!(m.opset_import[0].version, OPSET_VERSION);
        let g = m.graph.unwrap();
        let ops: Vec<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(ops, ["Gemm", "Relu", "Gemm", "Relu", "Gemm", "Tanh"]);
        assert_eq!(g.node[0].input, ["obs", "l0.weight", "l0.bias"]);
        assert_eq!(g.node[5].output, ["action"]);
        assert_eq!(g.node[2].attribute[0].name, "transB");
        assert_eq!(g.node[2].attribute[0].i, 1);
        assert_eq!(g.initializer.len(), 6);
        assert_eq!(
            g.initializer[0].dims,
            [64, 7],
            "[out, in] as candle stores it"
        );
        let w0 = &g.initializer[0].raw_data;
        assert_eq!(w0.len(), 64 * 7 * 4);
        assert_eq!(
            f32::from_le_bytes([w0[4], w0[5], w0[6], w0[7]]),
            layers[0].0.weight[1]
        );
        let dims = &g.input[0]
            .r#type
            .as_ref()
            .unwrap()
            .tensor_type
            .as_ref()
            .unwrap();
        let dims = &dims.shape.as_ref().unwrap().dim;
        assert_eq!(
            dims[0].value,
            Some(DimensionValue::DimParam("batch".into()))
        );
        assert_eq!(dims[1].value, Some(DimensionValue::DimValue(7)));
    }

    #[test]
    fn given_field_numbers_then_the_first_bytes_are_the_official_tags() {
        // ModelProto field 1 (ir_version, varint) = tag byte 0x08, value 8.
        let bytes = export_mlp("x", "y", &random_mlp(&[2, 1], 1)).unwrap();
        assert_eq!(&bytes[..2], &[0x08, 0x08]);
    }

    #[test]
    fn given_an_identity_last_layer_then_gemm_writes_the_output() {
        let mut layers = random_mlp(&[3, 4, 2], 5);
        layers[1].1 = Activation::Identity;
        let m = mlp_model("in", "out", &layers).unwrap();
        let g = m.graph.unwrap();
        assert_eq!(g.node.len(), 3);
        assert_eq!(g.node[2].op_type, "Gemm");
        assert_eq!(g.node[2].output, ["out"]);
    }

    #[test]
    fn given_bad_layers_then_export_refuses_with_the_layer() {
        assert_eq!(export_mlp("a", "b", &[]), Err(ExportError::NoLayers));
        let mut layers = random_mlp(&[3, 4, 2], 5);
        layers[1].0.n_in = 5;
        layers[1].0.weight.extend([0.0; 2]);
        assert!(matches!(
            export_mlp("a", "b", &layers),
            Err(ExportError::Shape { layer: 1, .. })
        ));
        let mut layers = random_mlp(&[3, 4, 2], 5);
        layers[0].0.bias.pop();
        let e = export_mlp("a", "b", &layers).unwrap_err();
        assert!(e.to_string().contains("bias"), "{e}");
        let layers = random_mlp(&[3, 2], 5);
        assert!(matches!(
            export_mlp("a", "a", &layers),
            Err(ExportError::Names { .. })
        ));
    }

    #[test]
    fn forward_matches_a_hand_computation() {
        let layers = vec![
            (
                Dense {
                    n_in: 2,
                    n_out: 2,
                    weight: vec![1.0, 2.0, -1.0, 0.5],
                    bias: vec![0.5, -3.0],
                },
                Activation::Relu,
            ),
            (
                Dense {
                    n_in: 2,
                    n_out: 1,
                    weight: vec![0.25, 1.0],
                    bias: vec![0.0],
                },
                Activation::Tanh,
            ),
        ];
        // Layer 1: [1·1 + 2·2 + 0.5, −1·1 + 0.5·2 − 3] = [5.5, −3] → relu [5.5, 0].
        let y = forward(&layers, &[1.0, 2.0]).unwrap();
        assert!((y[0] - (5.5f32 * 0.25).tanh()).abs() < 1e-7, "{y:?}");
        assert!(forward(&layers, &[1.0]).is_err());
    }
}
