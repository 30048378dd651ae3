//! The `.npy` single-array format.
//!
//! A file is `\x93NUMPY`, a major/minor version byte pair, a little-endian
//! header length (u16 for 1.0, u32 for 2.0 and 3.0), a Python dict literal
//! describing dtype, order and shape, then the raw elements. The header is
//! parsed with a small literal parser rather than by pattern matching so
//! that files from any numpy version (key order, spacing, `3L` longs) read,
//! while anything outside the supported subset is refused by name.

use std::fmt::Write as _;
use std::path::Path;

use crate::array::{Array, ArrayData, element_count, shape_repr, str_width};
use crate::error::NpzError;

const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// numpy aligns the data start to 64 bytes so it can be memory-mapped.
const ARRAY_ALIGN: usize = 64;
/// numpy leaves room in the header for the first axis to grow to this many
/// digits (appending in place); matching it keeps our bytes identical to numpy's.
const GROWTH_AXIS_MAX_DIGITS: usize = 21;

/// Decode one `.npy` byte string. `path` and `field` only label errors.
pub fn read_npy(bytes: &[u8], path: &Path, field: &str) -> Result<Array, NpzError> {
    decode(bytes).map_err(|reason| NpzError::npy(path, field, reason))
}

/// Encode one array as `.npy` bytes, numpy-identical for the same array.
/// `path` and `field` only label errors (a shape that disagrees with the data).
pub fn write_npy(array: &Array, path: &Path, field: &str) -> Result<Vec<u8>, NpzError> {
    encode(array).map_err(|reason| NpzError::npy(path, field, reason))
}

/// Read a standalone `.npy` file; errors name the file stem as the field.
pub fn read_npy_file(path: &Path) -> Result<Array, NpzError> {
    let bytes = std::fs::read(path).map_err(|e| NpzError::io(path, e))?;
    read_npy(&bytes, path, &stem(path))
}

/// Write a standalone `.npy` file via a temp file and rename.
pub fn write_npy_atomic(path: &Path, array: &Array) -> Result<(), NpzError> {
    let bytes = write_npy(array, path, &stem(path))?;
    gentrack_atomic::write_bytes(path, &bytes).map_err(|e| NpzError::io(path, e))
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Element type plus, for strings, the width in code points.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Elem {
    F64,
    F32,
    I64,
    I32,
    U8,
    Bool,
    Str(usize),
}

impl Elem {
    fn size(self) -> Option<usize> {
        match self {
            Elem::F64 | Elem::I64 => Some(8),
            Elem::F32 | Elem::I32 => Some(4),
            Elem::U8 | Elem::Bool => Some(1),
            Elem::Str(n) => n.checked_mul(4),
        }
    }
}

fn parse_descr(descr: &str) -> Result<Elem, String> {
    let unsupported =
        || format!("unsupported dtype '{descr}' (supported: <f8 <f4 <i8 <i4 |u1 |b1 <U{{n}})");
    let mut chars = descr.chars();
    let order = chars.next().ok_or_else(unsupported)?;
    let kind = chars.as_str();
    if kind.starts_with('O') {
        return Err(format!(
            "object array (dtype '{descr}') would need pickle, which is refused"
        ));
    }
    if order == '>' {
        // Single-byte types have no byte order, so numpy never writes '>' for
        // them; any '>' means genuinely big-endian data.
        return Err(format!(
            "big-endian dtype '{descr}' is not supported; re-save it little-endian"
        ));
    }
    let single_byte_order = matches!(order, '|' | '<' | '=');
    match (order, kind) {
        ('<', "f8") => Ok(Elem::F64),
        ('<', "f4") => Ok(Elem::F32),
        ('<', "i8") => Ok(Elem::I64),
        ('<', "i4") => Ok(Elem::I32),
        (_, "u1") if single_byte_order => Ok(Elem::U8),
        (_, "b1") if single_byte_order => Ok(Elem::Bool),
        ('<', k) if k.starts_with('U') => k[1..]
            .parse::<usize>()
            .map(Elem::Str)
            .map_err(|_| unsupported()),
        _ => Err(unsupported()),
    }
}

fn decode(bytes: &[u8]) -> Result<Array, String> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        let shown = &bytes[..bytes.len().min(MAGIC.len())];
        return Err(format!(
            "bad magic: not an npy array (expected \\x93NUMPY, got {})",
            escape_bytes(shown)
        ));
    }
    let rest = &bytes[MAGIC.len()..];
    let (major, minor) = match rest {
        [a, b, ..] => (*a, *b),
        _ => return Err("truncated before the format version".into()),
    };
    let (len_size, utf8) = match (major, minor) {
        (1, 0) => (2, false),
        (2, 0) => (4, false),
        (3, 0) => (4, true),
        _ => return Err(format!("unsupported npy format version {major}.{minor}")),
    };
    let rest = &rest[2..];
    if rest.len() < len_size {
        return Err("truncated inside the header length".into());
    }
    let header_len = if len_size == 2 {
        usize::from(u16::from_le_bytes([rest[0], rest[1]]))
    } else {
        u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize
    };
    let rest = &rest[len_size..];
    if rest.len() < header_len {
        return Err(format!(
            "truncated header: length field says {header_len} bytes, only {} follow",
            rest.len()
        ));
    }
    let (header_bytes, data) = rest.split_at(header_len);
    let header_text = if utf8 {
        std::str::from_utf8(header_bytes)
            .map_err(|e| format!("header is not valid UTF-8: {e}"))?
            .to_owned()
    } else {
        // Versions 1 and 2 are latin-1, which maps bytes to code points 1:1.
        header_bytes.iter().map(|&b| char::from(b)).collect()
    };
    let header = parse_header(&header_text).map_err(|e| format!("header does not parse: {e}"))?;
    if header.fortran_order {
        return Err("fortran_order is True; only C-order arrays are supported".into());
    }
    let elem = parse_descr(&header.descr)?;
    let count = element_count(&header.shape)
        .ok_or_else(|| format!("shape {} overflows", shape_repr(&header.shape)))?;
    let item = elem
        .size()
        .ok_or_else(|| format!("dtype '{}' is too wide", header.descr))?;
    let need = count
        .checked_mul(item)
        .ok_or_else(|| format!("shape {} overflows", shape_repr(&header.shape)))?;
    if data.len() < need {
        return Err(format!(
            "truncated data: header promises {need} bytes (shape {}, dtype '{}') but only {} follow",
            shape_repr(&header.shape),
            header.descr,
            data.len()
        ));
    }
    // Like numpy, bytes past the promised data are ignored.
    let data = &data[..need];
    let data = match elem {
        Elem::F64 => ArrayData::F64(
            data.chunks_exact(8)
                .map(|c| f64::from_le_bytes(arr(c)))
                .collect(),
        ),
        Elem::F32 => ArrayData::F32(
            data.chunks_exact(4)
                .map(|c| f32::from_le_bytes(arr(c)))
                .collect(),
        ),
        Elem::I64 => ArrayData::I64(
            data.chunks_exact(8)
                .map(|c| i64::from_le_bytes(arr(c)))
                .collect(),
        ),
        Elem::I32 => ArrayData::I32(
            data.chunks_exact(4)
                .map(|c| i32::from_le_bytes(arr(c)))
                .collect(),
        ),
        Elem::U8 => ArrayData::U8(data.to_vec()),
        Elem::Bool => ArrayData::Bool(data.iter().map(|&b| b != 0).collect()),
        Elem::Str(width) => ArrayData::Str(decode_strings(data, width, count)?),
    };
    Ok(Array {
        shape: header.shape,
        data,
    })
}

fn arr<const N: usize>(c: &[u8]) -> [u8; N] {
    let mut a = [0u8; N];
    a.copy_from_slice(c);
    a
}

fn decode_strings(data: &[u8], width: usize, count: usize) -> Result<Vec<String>, String> {
    let mut out = Vec::with_capacity(count);
    if width == 0 {
        out.resize(count, String::new());
        return Ok(out);
    }
    for (i, item) in data.chunks_exact(width * 4).enumerate() {
        let mut s = String::with_capacity(width);
        for unit in item.chunks_exact(4) {
            let code = u32::from_le_bytes(arr(unit));
            let c = char::from_u32(code)
                .ok_or_else(|| format!("string element {i} holds invalid code point {code:#x}"))?;
            s.push(c);
        }
        // numpy pads short strings with NULs and strips them on access.
        let trimmed = s.trim_end_matches('\0').len();
        s.truncate(trimmed);
        out.push(s);
    }
    Ok(out)
}

fn escape_bytes(b: &[u8]) -> String {
    let mut s = String::from("b\"");
    for &c in b {
        if c.is_ascii_graphic() || c == b' ' {
            s.push(char::from(c));
        } else {
            let _ = write!(s, "\\x{c:02x}");
        }
    }
    s.push('"');
    s
}

fn encode(array: &Array) -> Result<Vec<u8>, String> {
    let count = element_count(&array.shape)
        .ok_or_else(|| format!("shape {} overflows", shape_repr(&array.shape)))?;
    if count != array.len() {
        return Err(format!(
            "shape {} holds {count} elements but the data has {}",
            shape_repr(&array.shape),
            array.len()
        ));
    }
    let descr = array.descr();
    let mut out = header_bytes(&descr, &array.shape);
    match &array.data {
        ArrayData::F64(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::F32(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::I64(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::I32(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::U8(v) => out.extend_from_slice(v),
        ArrayData::Bool(v) => out.extend(v.iter().map(|&b| u8::from(b))),
        ArrayData::Str(v) => {
            let width = str_width(v);
            for s in v {
                let mut n = 0;
                for c in s.chars() {
                    out.extend_from_slice(&u32::from(c).to_le_bytes());
                    n += 1;
                }
                out.resize(out.len() + (width - n) * 4, 0);
            }
        }
    }
    Ok(out)
}

/// Magic, version, length and padded header dict, laid out as numpy's
/// `_write_array_header` does so our files are byte-identical to `np.save`.
fn header_bytes(descr: &str, shape: &[usize]) -> Vec<u8> {
    let mut dict = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': {}, }}",
        shape_repr(shape)
    );
    if let Some(first) = shape.first() {
        let digits = first.to_string().len();
        dict.push_str(&" ".repeat(GROWTH_AXIS_MAX_DIGITS.saturating_sub(digits)));
    }
    let hlen = dict.len() + 1; // the closing newline
    let (version, len_size) = {
        let pad = ARRAY_ALIGN - (MAGIC.len() + 2 + 2 + hlen) % ARRAY_ALIGN;
        if hlen + pad <= usize::from(u16::MAX) {
            (1u8, 2)
        } else {
            (2u8, 4)
        }
    };
    let pad = ARRAY_ALIGN - (MAGIC.len() + 2 + len_size + hlen) % ARRAY_ALIGN;
    let total_header = hlen + pad;
    let mut out = Vec::with_capacity(MAGIC.len() + 2 + len_size + total_header);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[version, 0]);
    if len_size == 2 {
        out.extend_from_slice(&(total_header as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(total_header as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    out.resize(out.len() + pad, b' ');
    out.push(b'\n');
    out
}

#[derive(Debug)]
struct Header {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
}

/// The subset of Python literals that can appear in an npy header.
#[derive(Debug)]
enum Lit {
    Str(String),
    Bool(bool),
    Int(u64),
    None,
    /// Tuples and lists alike: numpy's readers accept either for the shape.
    Seq(Vec<Lit>),
    Dict(Vec<(Lit, Lit)>),
}

fn parse_header(text: &str) -> Result<Header, String> {
    let mut p = LitParser {
        s: text.as_bytes(),
        pos: 0,
    };
    let lit = p.value()?;
    p.ws();
    if p.pos != p.s.len() {
        return Err(format!("unexpected text after the dict at byte {}", p.pos));
    }
    let Lit::Dict(entries) = lit else {
        return Err("header is not a dict".into());
    };
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    for (k, v) in entries {
        let Lit::Str(k) = k else {
            return Err("dict key is not a string".into());
        };
        match (k.as_str(), v) {
            ("descr", Lit::Str(s)) => descr = Some(s),
            ("descr", Lit::Seq(_)) => {
                return Err("structured dtypes (a list descr) are not supported".into());
            }
            ("fortran_order", Lit::Bool(b)) => fortran = Some(b),
            ("shape", Lit::Seq(items)) => {
                let dims = items
                    .into_iter()
                    .map(|d| match d {
                        Lit::Int(n) => {
                            usize::try_from(n).map_err(|_| "shape dimension too large".to_string())
                        }
                        other => Err(format!("shape dimension is not an integer: {other:?}")),
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                shape = Some(dims);
            }
            ("descr" | "fortran_order" | "shape", v) => {
                return Err(format!("key '{k}' has an unexpected value {v:?}"));
            }
            (other, _) => return Err(format!("unexpected key '{other}'")),
        }
    }
    Ok(Header {
        descr: descr.ok_or("key 'descr' is missing")?,
        fortran_order: fortran.ok_or("key 'fortran_order' is missing")?,
        shape: shape.ok_or("key 'shape' is missing")?,
    })
}

struct LitParser<'a> {
    s: &'a [u8],
    pos: usize,
}

impl LitParser<'_> {
    fn ws(&mut self) {
        while self.pos < self.s.len() && self.s[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
    }

    fn peek(&self) -> Option<u8> {
        self.s.get(self.pos).copied()
    }

    fn expect(&mut self, c: u8) -> Result<(), String> {
        self.ws();
        if self.peek() == Some(c) {
            self.pos += 1;
            Ok(())
        } else {
            Err(format!("expected '{}' at byte {}", char::from(c), self.pos))
        }
    }

    fn value(&mut self) -> Result<Lit, String> {
        self.ws();
        match self.peek() {
            Some(b'{') => {
                self.pos += 1;
                let mut entries = Vec::new();
                loop {
                    self.ws();
                    if self.peek() == Some(b'}') {
                        self.pos += 1;
                        return Ok(Lit::Dict(entries));
                    }
                    let k = self.value()?;
                    self.expect(b':')?;
                    let v = self.value()?;
                    entries.push((k, v));
                    self.ws();
                    match self.peek() {
                        Some(b',') => self.pos += 1,
                        Some(b'}') => {}
                        _ => return Err(format!("expected ',' or '}}' at byte {}", self.pos)),
                    }
                }
            }
            Some(open @ (b'(' | b'[')) => {
                let close = if open == b'(' { b')' } else { b']' };
                self.pos += 1;
                let mut items = Vec::new();
                loop {
                    self.ws();
                    if self.peek() == Some(close) {
                        self.pos += 1;
                        return Ok(Lit::Seq(items));
                    }
                    items.push(self.value()?);
                    self.ws();
                    match self.peek() {
                        Some(b',') => self.pos += 1,
                        Some(c) if c == close => {}
                        _ => {
                            return Err(format!(
                                "expected ',' or '{}' at byte {}",
                                char::from(close),
                                self.pos
                            ));
                        }
                    }
                }
            }
            Some(q @ (b'\'' | b'"')) => {
                self.pos += 1;
                let mut out = Vec::new();
                loop {
                    match self.peek() {
                        None => return Err("unterminated string".into()),
                        Some(c) if c == q => {
                            self.pos += 1;
                            break;
                        }
                        Some(b'\\') => {
                            let esc = self.s.get(self.pos + 1).copied();
                            let Some(e) = esc else {
                                return Err("unterminated string".into());
                            };
                            out.push(e);
                            self.pos += 2;
                        }
                        Some(c) => {
                            out.push(c);
                            self.pos += 1;
                        }
                    }
                }
                String::from_utf8(out)
                    .map(Lit::Str)
                    .map_err(|_| "string is not valid UTF-8".into())
            }
            Some(c) if c.is_ascii_digit() => {
                let start = self.pos;
                while self.peek().is_some_and(|c| c.is_ascii_digit()) {
                    self.pos += 1;
                }
                let digits = std::str::from_utf8(&self.s[start..self.pos]).unwrap_or("");
                let n = digits
                    .parse::<u64>()
                    .map_err(|_| format!("integer {digits} out of range"))?;
                // Python 2 era numpy wrote longs as `3L`.
                if matches!(self.peek(), Some(b'L' | b'l')) {
                    self.pos += 1;
                }
                Ok(Lit::Int(n))
            }
            Some(c) if c.is_ascii_alphabetic() => {
                let start = self.pos;
                while self
                    .peek()
                    .is_some_and(|c| c.is_ascii_alphanumeric() || c == b'_')
                {
                    self.pos += 1;
                }
                match &self.s[start..self.pos] {
                    b"True" => Ok(Lit::Bool(true)),
                    b"False" => Ok(Lit::Bool(false)),
                    b"None" => Ok(Lit::None),
                    w => Err(format!(
                        "unexpected word '{}' at byte {start}",
                        String::from_utf8_lossy(w)
                    )),
                }
            }
            Some(b'-') => Err(format!("negative number at byte {}", self.pos)),
            Some(c) => Err(format!(
                "unexpected character '{}' at byte {}",
                char::from(c).escape_default(),
                self.pos
            )),
            None => Err("unexpected end of header".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("clip.npz")
    }

    /// An npy v1 file exactly as numpy lays it out, from a header dict text.
    fn npy_v1(dict: &str, data: &[u8]) -> Vec<u8> {
        let mut header = dict.to_string();
        let pad = 64 - (10 + header.len() + 1) % 64;
        header.push_str(&" ".repeat(pad));
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(data);
        out
    }

    fn npy_reason(err: NpzError) -> String {
        match err {
            NpzError::Npy {
                path,
                field,
                reason,
            } => {
                assert_eq!(path, p());
                assert_eq!(field, "x");
                reason
            }
            other => panic!("expected an Npy error, got {other:?}"),
        }
    }

    fn roundtrip(a: Array) {
        let bytes = write_npy(&a, p(), "x").unwrap();
        assert_eq!(
            bytes.len() % 64,
            (a.len() * item_len(&a)) % 64,
            "data starts 64-aligned"
        );
        let back = read_npy(&bytes, p(), "x").unwrap();
        assert_eq!(back, a);
    }

    fn item_len(a: &Array) -> usize {
        match &a.data {
            ArrayData::Str(v) => 4 * str_width(v),
            _ => a.dtype().item_size().unwrap(),
        }
    }

    #[test]
    fn every_dtype_round_trips() {
        roundtrip(
            Array::new(
                vec![2, 3],
                ArrayData::F64(vec![1.0, -2.5, 3e300, f64::MIN_POSITIVE, 0.0, -0.0]),
            )
            .unwrap(),
        );
        roundtrip(Array::new(vec![3], ArrayData::F32(vec![1.5, f32::MAX, -7.25])).unwrap());
        roundtrip(Array::new(vec![2], ArrayData::I64(vec![i64::MIN, i64::MAX])).unwrap());
        roundtrip(Array::new(vec![2, 1], ArrayData::I32(vec![-1, 42])).unwrap());
        roundtrip(Array::new(vec![3], ArrayData::U8(vec![0, 128, 255])).unwrap());
        roundtrip(Array::new(vec![2, 2], ArrayData::Bool(vec![true, false, false, true])).unwrap());
        roundtrip(
            Array::new(
                vec![3],
                ArrayData::Str(vec![
                    "left_hip_pitch_joint".into(),
                    "".into(),
                    "ünï😀".into(),
                ]),
            )
            .unwrap(),
        );
    }

    #[test]
    fn zero_d_and_empty_arrays_round_trip() {
        roundtrip(Array::new(vec![], ArrayData::F64(vec![30.0])).unwrap());
        roundtrip(Array::new(vec![], ArrayData::I64(vec![50])).unwrap());
        roundtrip(Array::new(vec![], ArrayData::Str(vec!["only".into()])).unwrap());
        roundtrip(Array::new(vec![0], ArrayData::F64(vec![])).unwrap());
        roundtrip(Array::new(vec![0, 29], ArrayData::F32(vec![])).unwrap());
        roundtrip(Array::new(vec![4, 0], ArrayData::I32(vec![])).unwrap());
        roundtrip(Array::new(vec![0], ArrayData::U8(vec![])).unwrap());
        roundtrip(Array::new(vec![0], ArrayData::Bool(vec![])).unwrap());
        roundtrip(Array::new(vec![0], ArrayData::Str(vec![])).unwrap());
    }

    #[test]
    fn writer_output_is_byte_identical_to_numpy_save() {
        // `np.save(f, np.arange(3.0))` from numpy 2.x.
        let numpy = "934e554d5059010076007b276465736372273a20273c6638272c2027666f727472616e5f6f\
            72646572273a2046616c73652c20277368617065273a2028332c292c207d20202020202020202020202020\
            2020202020202020202020202020202020202020202020202020202020202020202020202020202020202020\
            2020200a0000000000000000000000000000f03f0000000000000040";
        let expected: Vec<u8> = (0..numpy.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&numpy[i..i + 2], 16).unwrap())
            .collect();
        let ours = write_npy(
            &Array::new(vec![3], ArrayData::F64(vec![0.0, 1.0, 2.0])).unwrap(),
            p(),
            "x",
        )
        .unwrap();
        assert_eq!(ours, expected);
    }

    #[test]
    fn writer_headers_match_numpy_layout() {
        // Header dict lengths numpy 2.x writes (all pad to a 128-byte prefix).
        let cases: [(Array, &str); 3] = [
            (
                Array::new(vec![2, 3], ArrayData::F32(vec![0.0; 6])).unwrap(),
                "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }",
            ),
            (
                Array::new(vec![], ArrayData::I64(vec![5])).unwrap(),
                "{'descr': '<i8', 'fortran_order': False, 'shape': (), }",
            ),
            (
                Array::new(vec![2], ArrayData::Str(vec!["ab".into(), "c".into()])).unwrap(),
                "{'descr': '<U2', 'fortran_order': False, 'shape': (2,), }",
            ),
        ];
        for (a, dict) in cases {
            let bytes = write_npy(&a, p(), "x").unwrap();
            assert_eq!(&bytes[..10], b"\x93NUMPY\x01\x00v\x00");
            let header = std::str::from_utf8(&bytes[10..128]).unwrap();
            assert!(header.starts_with(dict), "{header:?}");
            assert!(header.ends_with(" \n"));
            assert!(
                header[dict.len()..header.len() - 1]
                    .bytes()
                    .all(|b| b == b' ')
            );
        }
    }

    #[test]
    fn reads_hand_built_v1_headers_as_numpy_writes_them() {
        let mut data = Vec::new();
        for x in [1.0f64, 2.0, 3.0, 4.0, 5.0, 6.0] {
            data.extend_from_slice(&x.to_le_bytes());
        }
        let bytes = npy_v1(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }",
            &data,
        );
        let a = read_npy(&bytes, p(), "x").unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.as_f64().unwrap(), &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);

        let bytes = npy_v1(
            "{'descr': '<i8', 'fortran_order': False, 'shape': (1,), }",
            &30i64.to_le_bytes(),
        );
        let a = read_npy(&bytes, p(), "x").unwrap();
        assert_eq!(
            (a.shape.clone(), a.as_i64().unwrap().to_vec()),
            (vec![1], vec![30])
        );

        // '<U3' holding "ab" and "xyz": UTF-32LE units, NUL padded.
        let mut data = Vec::new();
        for c in ['a', 'b', '\0', 'x', 'y', 'z'] {
            data.extend_from_slice(&u32::from(c).to_le_bytes());
        }
        let bytes = npy_v1(
            "{'descr': '<U3', 'fortran_order': False, 'shape': (2,), }",
            &data,
        );
        let a = read_npy(&bytes, p(), "x").unwrap();
        assert_eq!(
            a.as_strings().unwrap(),
            &["ab".to_string(), "xyz".to_string()]
        );

        let bytes = npy_v1(
            "{'descr': '|b1', 'fortran_order': False, 'shape': (3,), }",
            &[1, 0, 1],
        );
        assert_eq!(
            read_npy(&bytes, p(), "x").unwrap().as_bool().unwrap(),
            &[true, false, true]
        );

        let bytes = npy_v1(
            "{'descr': '|u1', 'fortran_order': False, 'shape': (), }",
            &[200],
        );
        let a = read_npy(&bytes, p(), "x").unwrap();
        assert!(a.shape.is_empty());
        assert_eq!(a.as_u8().unwrap(), &[200]);
    }

    #[test]
    fn tolerates_other_key_orders_spacing_and_python2_longs() {
        let bytes = npy_v1(
            "{\"shape\":(2L,),\"fortran_order\":False,\"descr\":\"<i4\"}",
            &[1, 0, 0, 0, 2, 0, 0, 0],
        );
        let a = read_npy(&bytes, p(), "x").unwrap();
        assert_eq!(a.as_i32().unwrap(), &[1, 2]);
    }

    #[test]
    fn reads_versions_2_and_3() {
        for major in [2u8, 3] {
            let mut header =
                "{'descr': '<f4', 'fortran_order': False, 'shape': (1,), }".to_string();
            let pad = 64 - (12 + header.len() + 1) % 64;
            header.push_str(&" ".repeat(pad));
            header.push('\n');
            let mut bytes = vec![0x93, b'N', b'U', b'M', b'P', b'Y', major, 0];
            bytes.extend_from_slice(&(header.len() as u32).to_le_bytes());
            bytes.extend_from_slice(header.as_bytes());
            bytes.extend_from_slice(&2.5f32.to_le_bytes());
            let a = read_npy(&bytes, p(), "x").unwrap();
            assert_eq!(a.as_f32().unwrap(), &[2.5]);
        }
    }

    #[test]
    fn refuses_truncated_data() {
        let bytes = npy_v1(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (4,), }",
            &[0u8; 31],
        );
        let reason = npy_reason(read_npy(&bytes, p(), "x").unwrap_err());
        assert!(reason.contains("truncated data"), "{reason}");
        assert!(
            reason.contains("32 bytes") && reason.contains("31"),
            "{reason}"
        );

        let full = write_npy(
            &Array::new(vec![1], ArrayData::F64(vec![1.0])).unwrap(),
            p(),
            "x",
        )
        .unwrap();
        for cut in [3, 7, 9, 40] {
            let reason = npy_reason(read_npy(&full[..cut], p(), "x").unwrap_err());
            assert!(
                reason.contains("truncated") || reason.contains("magic"),
                "{cut}: {reason}"
            );
        }
    }

    #[test]
    fn refuses_bad_magic() {
        let mut bytes = write_npy(
            &Array::new(vec![1], ArrayData::U8(vec![1])).unwrap(),
            p(),
            "x",
        )
        .unwrap();
        bytes[1] = b'X';
        let err = read_npy(&bytes, p(), "x").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("clip.npz") && msg.contains("'x'") && msg.contains("bad magic"),
            "{msg}"
        );
        assert!(npy_reason(read_npy(b"PK\x03\x04", p(), "x").unwrap_err()).contains("bad magic"));
    }

    #[test]
    fn refuses_fortran_order_big_endian_and_objects() {
        let cases = [
            (
                "{'descr': '<f8', 'fortran_order': True, 'shape': (1,), }",
                "fortran_order",
            ),
            (
                "{'descr': '>f8', 'fortran_order': False, 'shape': (1,), }",
                "big-endian",
            ),
            (
                "{'descr': '>i4', 'fortran_order': False, 'shape': (1,), }",
                "big-endian",
            ),
            (
                "{'descr': '|O', 'fortran_order': False, 'shape': (1,), }",
                "pickle",
            ),
            (
                "{'descr': '<c16', 'fortran_order': False, 'shape': (1,), }",
                "unsupported dtype",
            ),
            (
                "{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (1,), }",
                "structured",
            ),
        ];
        for (dict, needle) in cases {
            let reason = npy_reason(read_npy(&npy_v1(dict, &[0u8; 16]), p(), "x").unwrap_err());
            assert!(reason.contains(needle), "{dict}: {reason}");
        }
    }

    #[test]
    fn refuses_headers_that_do_not_parse() {
        let cases = [
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1,)",
            "{'descr': '<f8', 'fortran_order': False}",
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), 'extra': 1}",
            "{'descr': '<f8', 'fortran_order': Maybe, 'shape': (1,)}",
            "{'descr': '<f8', 'fortran_order': False, 'shape': (-1,)}",
            "['descr']",
            "",
        ];
        for dict in cases {
            let reason = npy_reason(read_npy(&npy_v1(dict, &[0u8; 8]), p(), "x").unwrap_err());
            assert!(reason.contains("header does not parse"), "{dict}: {reason}");
        }
    }

    #[test]
    fn refuses_shape_that_disagrees_with_data_on_write() {
        let bad = Array {
            shape: vec![2, 2],
            data: ArrayData::F64(vec![1.0]),
        };
        let reason = npy_reason(write_npy(&bad, p(), "x").unwrap_err());
        assert!(
            reason.contains("(2, 2)") && reason.contains("4 elements"),
            "{reason}"
        );
    }

    #[test]
    fn standalone_npy_files_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fps.npy");
        let a = Array::new(vec![], ArrayData::F64(vec![50.0])).unwrap();
        write_npy_atomic(&path, &a).unwrap();
        assert_eq!(read_npy_file(&path).unwrap(), a);
        let err = read_npy_file(&dir.path().join("absent.npy")).unwrap_err();
        assert!(matches!(err, NpzError::Io { .. }));
        assert!(err.to_string().contains("absent.npy"));
    }
}
