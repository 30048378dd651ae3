//! ONNX protobuf, read and written through the message types tract-onnx generates (`pb`): the
//! few pieces the importer and exporter share, each refusing what it cannot read by name.

use std::path::Path;

use prost::Message;
use tract_onnx::pb;

use crate::PolicyError;

pub use pb::tensor_proto::DataType;

/// The opset every exported graph declares (holosoma's files are opset 13).
pub const OPSET: i64 = 13;
/// The ONNX IR version of opset 13's release, what holosoma's files declare.
pub const IR_VERSION: i64 = 7;

/// Decodes the model in `bytes` read from `path`.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<pb::ModelProto, PolicyError> {
    pb::ModelProto::decode(bytes).map_err(|e| PolicyError::Load {
        path: path.to_owned(),
        reason: format!("not an ONNX model: {e}"),
    })
}

pub fn encode(model: &pb::ModelProto) -> Vec<u8> {
    model.encode_to_vec()
}

/// The metadata entry `key`, if the model has one.
pub fn metadata<'a>(model: &'a pb::ModelProto, key: &str) -> Option<&'a str> {
    model
        .metadata_props
        .iter()
        .find(|p| p.key == key)
        .map(|p| p.value.as_str())
}

/// A float tensor's values and dimensions (`float_data` or little-endian `raw_data`).
pub fn floats(t: &pb::TensorProto) -> Result<(Vec<f32>, Vec<usize>), String> {
    if t.data_type != DataType::Float as i32 {
        return Err(format!(
            "tensor `{}` holds {}, not float",
            t.name,
            DataType::try_from(t.data_type).map_or("an unknown type", |d| d.as_str_name())
        ));
    }
    if t.data_location == Some(pb::tensor_proto::DataLocation::External as i32) {
        return Err(format!(
            "tensor `{}` keeps its data in an external file, which this reader does not follow",
            t.name
        ));
    }
    let dims: Vec<usize> = t.dims.iter().map(|&d| d.max(0) as usize).collect();
    let n: usize = dims.iter().product();
    let values: Vec<f32> = if !t.raw_data.is_empty() {
        if t.raw_data.len() != 4 * n {
            return Err(format!(
                "tensor `{}`: {} bytes of data for shape {dims:?}",
                t.name,
                t.raw_data.len()
            ));
        }
        t.raw_data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    } else {
        t.float_data.clone()
    };
    if values.len() != n {
        return Err(format!(
            "tensor `{}`: {} values for shape {dims:?}",
            t.name,
            values.len()
        ));
    }
    Ok((values, dims))
}

/// A float tensor as raw little-endian data.
pub fn float_tensor(name: &str, dims: &[usize], values: &[f32]) -> pb::TensorProto {
    debug_assert_eq!(dims.iter().product::<usize>(), values.len());
    pb::TensorProto {
        name: name.to_owned(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: DataType::Float as i32,
        raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ..Default::default()
    }
}

/// An int64 tensor.
pub fn int_tensor(name: &str, dims: &[usize], values: &[i64]) -> pb::TensorProto {
    pb::TensorProto {
        name: name.to_owned(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: DataType::Int64 as i32,
        int64_data: values.to_vec(),
        ..Default::default()
    }
}

/// A float tensor's value info of fixed `dims`.
pub fn value_info(name: &str, dims: &[usize]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    pb::ValueInfoProto {
        name: name.to_owned(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(pb::TensorShapeProto {
                    dim: dims
                        .iter()
                        .map(|&d| Dimension {
                            value: Some(Value::DimValue(d as i64)),
                            ..Default::default()
                        })
                        .collect(),
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// The fixed dimensions of a graph input or output (a symbolic one reads as 0).
pub fn dims_of(info: &pb::ValueInfoProto) -> Vec<usize> {
    use pb::tensor_shape_proto::dimension::Value;
    match info.r#type.as_ref().and_then(|t| t.value.as_ref()) {
        Some(pb::type_proto::Value::TensorType(t)) => t
            .shape
            .as_ref()
            .map(|s| {
                s.dim
                    .iter()
                    .map(|d| match d.value {
                        Some(Value::DimValue(v)) => v.max(0) as usize,
                        _ => 0,
                    })
                    .collect()
            })
            .unwrap_or_default(),
        None => Vec::new(),
    }
}

/// A node.
pub fn node(
    op: &str,
    name: &str,
    inputs: &[&str],
    outputs: &[&str],
    attributes: Vec<pb::AttributeProto>,
) -> pb::NodeProto {
    pb::NodeProto {
        op_type: op.to_owned(),
        name: name.to_owned(),
        input: inputs.iter().map(|s| (*s).to_owned()).collect(),
        output: outputs.iter().map(|s| (*s).to_owned()).collect(),
        attribute: attributes,
        ..Default::default()
    }
}

pub fn attr_float(name: &str, f: f32) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.to_owned(),
        r#type: pb::attribute_proto::AttributeType::Float as i32,
        f,
        ..Default::default()
    }
}

pub fn attr_int(name: &str, i: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.to_owned(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

pub fn attr_tensor(name: &str, t: pb::TensorProto) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.to_owned(),
        r#type: pb::attribute_proto::AttributeType::Tensor as i32,
        t: Some(t),
        ..Default::default()
    }
}

/// A node's attribute `name`.
pub fn attribute<'a>(n: &'a pb::NodeProto, name: &str) -> Option<&'a pb::AttributeProto> {
    n.attribute.iter().find(|a| a.name == name)
}
