//! How one iceoryx2 message travels as one zenoh payload: the protocol version, the size of the
//! header type, the header's bytes (every proto type is plain data, checked by the compiler),
//! then the tail (a transition batch's or a job's numbers, or a checkpoint file's bytes).
//!
//! Bytes are in the sending host's order; a peer of the other byte order, like a peer of another
//! revision, reads a protocol number that is not [`PROTOCOL_VERSION`] and is refused.

use bytemuck::Pod;
use gentrack_proto::PROTOCOL_VERSION;

/// Bytes before the header: the protocol version and the header's size, two `u32`s.
const PREAMBLE: usize = 8;

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum WireError {
    #[error("{len} bytes: shorter than a message's preamble and header ({need})")]
    Short { len: usize, need: usize },
    #[error(
        "protocol {found}, this build speaks {PROTOCOL_VERSION}: the peer is another revision (or byte order)"
    )]
    Protocol { found: u32 },
    #[error("a header of {found} bytes where this build's type has {expected}")]
    HeaderSize { found: usize, expected: usize },
    #[error("a tail of {len} bytes is not a whole number of {width}-byte values")]
    Tail { len: usize, width: usize },
}

/// One message's bytes.
pub fn encode<H: Pod>(header: &H, tail: &[u8]) -> Vec<u8> {
    let head = bytemuck::bytes_of(header);
    let mut out = Vec::with_capacity(PREAMBLE + head.len() + tail.len());
    out.extend_from_slice(&PROTOCOL_VERSION.to_ne_bytes());
    out.extend_from_slice(&(head.len() as u32).to_ne_bytes());
    out.extend_from_slice(head);
    out.extend_from_slice(tail);
    out
}

/// A message's header and its tail's bytes.
pub fn decode<H: Pod>(bytes: &[u8]) -> Result<(H, &[u8]), WireError> {
    let size = std::mem::size_of::<H>();
    if bytes.len() < PREAMBLE {
        return Err(WireError::Short {
            len: bytes.len(),
            need: PREAMBLE + size,
        });
    }
    let word = |i: usize| u32::from_ne_bytes(bytes[i..i + 4].try_into().expect("4 bytes"));
    let protocol = word(0);
    if protocol != PROTOCOL_VERSION {
        return Err(WireError::Protocol { found: protocol });
    }
    let found = word(4) as usize;
    if found != size {
        return Err(WireError::HeaderSize {
            found,
            expected: size,
        });
    }
    if bytes.len() < PREAMBLE + size {
        return Err(WireError::Short {
            len: bytes.len(),
            need: PREAMBLE + size,
        });
    }
    // Network buffers carry no alignment promise: read the header by copy.
    let header = bytemuck::pod_read_unaligned(&bytes[PREAMBLE..PREAMBLE + size]);
    Ok((header, &bytes[PREAMBLE + size..]))
}

/// A tail of `f32`s (a transition batch, a job's reference) back as numbers.
pub fn numbers(tail: &[u8]) -> Result<Vec<f32>, WireError> {
    if !tail.len().is_multiple_of(4) {
        return Err(WireError::Tail {
            len: tail.len(),
            width: 4,
        });
    }
    Ok(tail
        .chunks_exact(4)
        .map(|c| f32::from_ne_bytes(c.try_into().expect("4 bytes")))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gentrack_proto::{BatchHeader, Checkpoint, Label};

    #[test]
    fn a_message_comes_back_as_it_went() {
        let header = BatchHeader {
            protocol: PROTOCOL_VERSION,
            actor: 3,
            policy_version: gentrack_proto::TrackerVersion(17),
            sequence: 9,
            return_sum: -2.5,
            ..Default::default()
        };
        let values = [1.0f32, -0.0, f32::MAX, 3.25];
        let bytes = encode(&header, bytemuck::cast_slice(&values));
        // Decoding from an odd offset: zenoh buffers carry no alignment.
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&bytes);
        let (back, tail) = decode::<BatchHeader>(&shifted[1..]).unwrap();
        assert_eq!(back, header);
        assert_eq!(numbers(tail).unwrap(), values);

        let ck = Checkpoint {
            version: 4,
            path: Label::new("path", "/runs/a/tracker-v000004.safetensors").unwrap(),
            ..Default::default()
        };
        let bytes = encode(&ck, b"file");
        let (back, tail) = decode::<Checkpoint>(&bytes).unwrap();
        assert_eq!(back.path.as_str(), "/runs/a/tracker-v000004.safetensors");
        assert_eq!(tail, b"file");
    }

    #[test]
    fn a_foreign_or_damaged_message_is_refused() {
        let header = BatchHeader::default();
        let mut bytes = encode(&header, &[0; 8]);
        assert!(matches!(
            decode::<Checkpoint>(&bytes),
            Err(WireError::HeaderSize { .. })
        ));
        assert!(matches!(
            decode::<BatchHeader>(&bytes[..20]),
            Err(WireError::Short { .. })
        ));
        assert_eq!(numbers(&[0; 7]), Err(WireError::Tail { len: 7, width: 4 }));
        bytes[..4].copy_from_slice(&(PROTOCOL_VERSION + 1).to_ne_bytes());
        let err = decode::<BatchHeader>(&bytes).unwrap_err();
        assert_eq!(
            err,
            WireError::Protocol {
                found: PROTOCOL_VERSION + 1
            }
        );
        assert!(err.to_string().contains("another revision"), "{err}");
    }
}
