//! A round's execution results on disk (`scores-v<round>.safetensors`, sealed and announced as
//! [`CheckpointKind::Scores`](gentrack_proto::CheckpointKind::Scores)).
//!
//! The coordinator writes the file once every candidate of the round is back, before it tells
//! the generator-learner to update; the generator-learner reads its rewards from it. Results
//! that live only in a queue are lost with the process that held them: from the file, a
//! generator-learner restarted in the middle of its update runs the same update again.
//!
//! The results are stored as they travel ([`ExecResult`] is plain old data): one `u8` tensor
//! `exec_results` of shape `[n, size_of::<ExecResult>()]`, with the protocol version in the
//! metadata, so a file from another version of the contract is refused, not misread.

use std::path::Path;

use gentrack_proto::{ExecResult, PROTOCOL_VERSION};

use crate::NodeError;

const TENSOR: &str = "exec_results";

fn format(path: &Path, field: &str, reason: impl std::fmt::Display) -> NodeError {
    NodeError::Job(format!("{}: {field}: {reason}", path.display()))
}

/// Writes `results` to `path` (atomically: a reader sees the old file or the whole new one).
pub fn save(path: &Path, results: &[ExecResult]) -> Result<(), NodeError> {
    let width = std::mem::size_of::<ExecResult>();
    let bytes: &[u8] = bytemuck::cast_slice(results);
    let view = safetensors::tensor::TensorView::new(
        safetensors::Dtype::U8,
        vec![results.len(), width],
        bytes,
    )
    .map_err(|e| format(path, TENSOR, e))?;
    let meta = std::collections::HashMap::from([
        ("protocol".to_owned(), PROTOCOL_VERSION.to_string()),
        ("layout".to_owned(), "gentrack_proto::ExecResult".to_owned()),
    ]);
    let out = safetensors::serialize([(TENSOR, view)], Some(meta))
        .map_err(|e| format(path, TENSOR, e))?;
    gentrack_atomic::write_bytes(path, &out).map_err(crate::io(path))
}

/// The results in the file's bytes (`path` names it in errors).
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Vec<ExecResult>, NodeError> {
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| format(path, "header", e))?;
    let protocol = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("protocol"))
        .ok_or_else(|| format(path, "metadata.protocol", "missing"))?;
    if protocol != &PROTOCOL_VERSION.to_string() {
        return Err(format(
            path,
            "metadata.protocol",
            format!("written by protocol {protocol}, this is {PROTOCOL_VERSION}"),
        ));
    }
    let tensors =
        safetensors::SafeTensors::deserialize(bytes).map_err(|e| format(path, "tensors", e))?;
    let t = tensors
        .tensor(TENSOR)
        .map_err(|e| format(path, TENSOR, e))?;
    let width = std::mem::size_of::<ExecResult>();
    if t.dtype() != safetensors::Dtype::U8 || t.shape().len() != 2 || t.shape()[1] != width {
        return Err(format(
            path,
            TENSOR,
            format!("{:?} {:?}, expected U8 [n, {width}]", t.dtype(), t.shape()),
        ));
    }
    // The tensor's bytes need not be aligned for `ExecResult`: read each one by value.
    Ok(t.data()
        .chunks_exact(width)
        .map(bytemuck::pod_read_unaligned)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(job: u64, s_exec: f64, fell: u32) -> ExecResult {
        ExecResult {
            protocol: PROTOCOL_VERSION,
            job,
            round: gentrack_proto::Round(3),
            s_exec,
            fell,
            case: gentrack_proto::Label::new("case id", &format!("r3-p{job}-k0")).unwrap(),
            ..Default::default()
        }
    }

    #[test]
    fn results_come_back_as_they_were_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scores-v000003.safetensors");
        let results = vec![result(1, 0.25, 0), result(2, 1.5, 1), result(3, -0.0, 0)];
        save(&path, &results).unwrap();
        let back = from_bytes(&std::fs::read(&path).unwrap(), &path).unwrap();
        assert_eq!(back, results);
        assert_eq!(back[1].case.as_str(), "r3-p2-k0");
        save(&path, &[]).unwrap();
        assert!(
            from_bytes(&std::fs::read(&path).unwrap(), &path)
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn another_layout_or_protocol_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scores-v000001.safetensors");
        let data = vec![0u8; 24];
        let view = safetensors::tensor::TensorView::new(safetensors::Dtype::U8, vec![2, 12], &data)
            .unwrap();
        let meta = std::collections::HashMap::from([(
            "protocol".to_owned(),
            PROTOCOL_VERSION.to_string(),
        )]);
        let bytes = safetensors::serialize([(TENSOR, view)], Some(meta)).unwrap();
        let err = from_bytes(&bytes, &path).unwrap_err().to_string();
        assert!(
            err.contains("scores-v000001") && err.contains("exec_results") && err.contains("12"),
            "{err}"
        );
        let view =
            safetensors::tensor::TensorView::new(safetensors::Dtype::U8, vec![0, 8], &data[..0])
                .unwrap();
        let meta = std::collections::HashMap::from([("protocol".to_owned(), "1".to_owned())]);
        let bytes = safetensors::serialize([(TENSOR, view)], Some(meta)).unwrap();
        let err = from_bytes(&bytes, &path).unwrap_err().to_string();
        assert!(
            err.contains("metadata.protocol") && err.contains("1"),
            "{err}"
        );
        let err = from_bytes(b"not a file", &path).unwrap_err().to_string();
        assert!(
            err.contains("scores-v000001") && err.contains("header"),
            "{err}"
        );
    }
}
