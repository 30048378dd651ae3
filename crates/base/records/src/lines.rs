//! Strict JSON and JSON-lines reading, atomic writing.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

/// A record file that cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Line `line` (from 1) of a JSON-lines file.
    #[error("{}: line {line}: {reason}", path.display())]
    Line {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    /// A whole-file JSON record.
    #[error("{}: {reason}", path.display())]
    File { path: PathBuf, reason: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io {
        path: path.to_owned(),
        source,
    }
}

/// One record from its JSON text, strictly: the reason names the field that is missing, of the
/// wrong type, or unknown to `T`.
///
/// Unknown fields are found by writing the record back and comparing keys, not by serde's
/// `deny_unknown_fields`, which cannot see through the `flatten`ed statistics of
/// [`crate::TrackerIteration`]. A key the type writes nothing for is allowed only holding `null`
/// (an absent optional).
pub fn parse<T: DeserializeOwned + Serialize>(text: &str) -> Result<T, String> {
    let value: Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
    let record: T = serde_path_to_error::deserialize(&value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        if path == "." {
            inner.to_string()
        } else {
            format!("field `{path}`: {inner}")
        }
    })?;
    let back = serde_json::to_value(&record).map_err(|e| e.to_string())?;
    match unknown(&value, &back, "") {
        Some(field) => Err(format!("unknown field `{field}`")),
        None => Ok(record),
    }
}

/// The first key of `read` (by path) that `written` lacks, other than a `null` one.
fn unknown(read: &Value, written: &Value, at: &str) -> Option<String> {
    match (read, written) {
        (Value::Object(r), Value::Object(w)) => r.iter().find_map(|(k, v)| {
            let path = if at.is_empty() {
                k.clone()
            } else {
                format!("{at}.{k}")
            };
            match w.get(k) {
                None if v.is_null() => None,
                None => Some(path),
                Some(x) => unknown(v, x, &path),
            }
        }),
        (Value::Array(r), Value::Array(w)) => r
            .iter()
            .zip(w)
            .enumerate()
            .find_map(|(n, (v, x))| unknown(v, x, &format!("{at}[{n}]"))),
        _ => None,
    }
}

/// Every record of a JSON-lines file, in order (blank lines skipped).
pub fn read_lines<T: DeserializeOwned + Serialize>(path: &Path) -> Result<Vec<T>, RecordError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(k, l)| {
            parse(l).map_err(|reason| RecordError::Line {
                path: path.to_owned(),
                line: k + 1,
                reason,
            })
        })
        .collect()
}

/// [`read_lines`], with no records where the file does not exist yet (a run that has not
/// written it).
pub fn read_lines_if_present<T: DeserializeOwned + Serialize>(
    path: &Path,
) -> Result<Vec<T>, RecordError> {
    if path.exists() {
        read_lines(path)
    } else {
        Ok(Vec::new())
    }
}

/// Writes `records` as JSON lines, atomically (the whole file each time).
pub fn write_lines<T: Serialize>(path: &Path, records: &[T]) -> Result<(), RecordError> {
    let mut text = String::new();
    for r in records {
        text += &serde_json::to_string(r).map_err(|e| RecordError::File {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        text.push('\n');
    }
    gentrack_atomic::write_bytes(path, text.as_bytes()).map_err(io(path))
}

/// A whole-file JSON record, strictly (see [`parse`]).
pub fn read_json<T: DeserializeOwned + Serialize>(path: &Path) -> Result<T, RecordError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    parse(&text).map_err(|reason| RecordError::File {
        path: path.to_owned(),
        reason,
    })
}

/// Writes `record` as pretty JSON, atomically.
pub fn write_json<T: Serialize>(path: &Path, record: &T) -> Result<(), RecordError> {
    let text = serde_json::to_string_pretty(record).map_err(|e| RecordError::File {
        path: path.to_owned(),
        reason: e.to_string(),
    })?;
    gentrack_atomic::write_bytes(path, text.as_bytes()).map_err(io(path))
}
