//! Reading recordings back: the summary of any MCAP file, the metadata records, and the decoded
//! body poses of one track.
//!
//! These readers exist so tests and `gentrack` can check a recording without a viewer. They
//! stream the file through mcap's sans-io readers instead of loading it whole, so inspecting a
//! long clip costs memory proportional to one chunk. `read_summary` prefers the summary section
//! (a seek to the footer, no scan) and falls back to a full scan for files written without one.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{self, Read, Seek};
use std::path::Path;

use mcap::records::Record;
use mcap::sans_io::{
    LinearReadEvent, LinearReader, LinearReaderOptions, SummaryReadEvent, SummaryReader,
    SummaryReaderOptions,
};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::error::RecordingError;
use crate::schema::FrameTransforms;
use crate::{ChannelSummary, RecordingSummary};

/// Poses of one track as `read_transforms` returns them: per message, the time and every
/// `(child_frame_id, world pose)` pair.
pub type TransformFrames = Vec<(f64, Vec<(String, Isometry3<f64>)>)>;

fn ns_to_s(ns: u64) -> f64 {
    ns as f64 / 1e9
}

fn open(path: &Path) -> Result<File, RecordingError> {
    File::open(path).map_err(|source| RecordingError::Io {
        path: path.to_path_buf(),
        action: "open the recording",
        source,
    })
}

fn read_into(file: &mut File, path: &Path, buf: &mut [u8]) -> Result<usize, RecordingError> {
    loop {
        match file.read(buf) {
            Ok(n) => return Ok(n),
            // `Read` allows spurious interruptions; a zero-length notify would mean EOF.
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(source) => {
                return Err(RecordingError::Io {
                    path: path.to_path_buf(),
                    action: "read the recording",
                    source,
                });
            }
        }
    }
}

fn mcap_err(path: &Path) -> impl Fn(mcap::McapError) -> RecordingError + '_ {
    move |source| RecordingError::Read {
        path: path.to_path_buf(),
        source,
    }
}

/// Builds our summary from the mcap crate's, as the writer returns and the summary section holds.
pub(crate) fn summary_from_mcap(summary: &mcap::Summary) -> RecordingSummary {
    let stats = summary.stats.clone().unwrap_or_default();
    let mut ids: Vec<u16> = summary.channels.keys().copied().collect();
    ids.sort_unstable();
    let channels = ids
        .into_iter()
        .map(|id| {
            let channel = &summary.channels[&id];
            ChannelSummary {
                topic: channel.topic.clone(),
                schema_name: channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                message_encoding: channel.message_encoding.clone(),
                message_count: stats.channel_message_counts.get(&id).copied().unwrap_or(0),
            }
        })
        .collect();
    let (start_s, end_s) = if stats.message_count == 0 {
        (0.0, 0.0)
    } else {
        (
            ns_to_s(stats.message_start_time),
            ns_to_s(stats.message_end_time),
        )
    };
    RecordingSummary {
        channels,
        start_s,
        end_s,
    }
}

/// Reads every record of the file in order (entering chunks), handing each to `visit`.
/// Validates chunk CRCs and the end magic, so a truncated or corrupted file is an error.
fn scan(
    path: &Path,
    mut visit: impl FnMut(Record<'_>) -> Result<(), RecordingError>,
) -> Result<(), RecordingError> {
    let mut file = open(path)?;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_validate_chunk_crcs(true),
    );
    while let Some(event) = reader.next_event() {
        match event.map_err(mcap_err(path))? {
            LinearReadEvent::ReadRequest(n) => {
                let got = read_into(&mut file, path, reader.insert(n))?;
                reader.notify_read(got);
            }
            LinearReadEvent::Record { data, opcode } => {
                visit(mcap::parse_record(opcode, data).map_err(mcap_err(path))?)?;
            }
        }
    }
    Ok(())
}

/// Reads any MCAP file back (used by tests and by `gentrack` to inspect a recording).
///
/// Channels come in channel-id order (for gentrack recordings, the order tracks and their
/// channels were added). Files without a summary section or statistics are scanned in full.
pub fn read_summary(path: &Path) -> Result<RecordingSummary, RecordingError> {
    let mut file = open(path)?;
    let size = file
        .metadata()
        .map_err(|source| RecordingError::Io {
            path: path.to_path_buf(),
            action: "stat the recording",
            source,
        })?
        .len();
    let mut reader =
        SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event.map_err(mcap_err(path))? {
            SummaryReadEvent::ReadRequest(n) => {
                let got = read_into(&mut file, path, reader.insert(n))?;
                reader.notify_read(got);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(|source| RecordingError::Io {
                    path: path.to_path_buf(),
                    action: "seek in the recording",
                    source,
                })?;
                reader.notify_seeked(pos);
            }
        }
    }
    match reader.finish() {
        Some(summary) if summary.stats.is_some() => Ok(summary_from_mcap(&summary)),
        _ => scan_summary(path),
    }
}

/// The summary of a file without usable summary section, counted record by record.
fn scan_summary(path: &Path) -> Result<RecordingSummary, RecordingError> {
    let mut schema_names: BTreeMap<u16, String> = BTreeMap::new();
    // channel id -> (topic, schema id, message encoding)
    let mut channels: BTreeMap<u16, (String, u16, String)> = BTreeMap::new();
    let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
    let mut bounds: Option<(u64, u64)> = None;
    scan(path, |record| {
        match record {
            Record::Schema { header, .. } => {
                schema_names.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                channels.insert(c.id, (c.topic, c.schema_id, c.message_encoding));
            }
            Record::Message { header, .. } => {
                *counts.entry(header.channel_id).or_default() += 1;
                let t = header.log_time;
                bounds = Some(bounds.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
            }
            _ => {}
        }
        Ok(())
    })?;
    let (start, end) = bounds.unwrap_or((0, 0));
    Ok(RecordingSummary {
        channels: channels
            .into_iter()
            .map(
                |(id, (topic, schema_id, message_encoding))| ChannelSummary {
                    topic,
                    schema_name: schema_names.get(&schema_id).cloned().unwrap_or_default(),
                    message_encoding,
                    message_count: counts.get(&id).copied().unwrap_or(0),
                },
            )
            .collect(),
        start_s: ns_to_s(start),
        end_s: ns_to_s(end),
    })
}

/// Every metadata record of the file, by record name (a gentrack recording has one, named
/// `"gentrack"`, holding the key-values given to `RecordingWriter::create`). Reads the whole file.
pub fn read_metadata(
    path: &Path,
) -> Result<BTreeMap<String, BTreeMap<String, String>>, RecordingError> {
    let mut out = BTreeMap::new();
    scan(path, |record| {
        if let Record::Metadata(m) = record {
            out.insert(m.name, m.metadata);
        }
        Ok(())
    })?;
    Ok(out)
}

/// Decodes the FrameTransforms messages of a track's tf channel: per message, (time_s,
/// Vec<(child_frame_id, Isometry3)>), in file order (time order for gentrack recordings).
/// `time_s` is the message log time; rotations are renormalised after the JSON round trip.
pub fn read_transforms(path: &Path, track: &str) -> Result<TransformFrames, RecordingError> {
    let topic = format!("/{track}/tf");
    let mut channel_ids = BTreeSet::new();
    let mut frames = Vec::new();
    scan(path, |record| {
        match record {
            Record::Channel(c) if c.topic == topic => {
                channel_ids.insert(c.id);
            }
            Record::Message { header, data } if channel_ids.contains(&header.channel_id) => {
                let index = frames.len();
                let decode = |reason: String| RecordingError::Decode {
                    path: path.to_path_buf(),
                    topic: topic.clone(),
                    index,
                    reason,
                };
                let msg: FrameTransforms<String> =
                    serde_json::from_slice(&data).map_err(|e| decode(e.to_string()))?;
                let mut bodies = Vec::with_capacity(msg.transforms.len());
                for t in msg.transforms {
                    let r = t.rotation;
                    let q = Quaternion::new(r.w, r.x, r.y, r.z);
                    let norm = q.norm();
                    if !(norm.is_finite() && norm > 1e-9) {
                        return Err(decode(format!(
                            "rotation of {:?} is not a usable quaternion (norm {norm})",
                            t.child_frame_id
                        )));
                    }
                    let pose = Isometry3::from_parts(
                        Translation3::new(t.translation.x, t.translation.y, t.translation.z),
                        UnitQuaternion::from_quaternion(q),
                    );
                    bodies.push((t.child_frame_id, pose));
                }
                frames.push((ns_to_s(header.log_time), bodies));
            }
            _ => {}
        }
        Ok(())
    })?;
    if channel_ids.is_empty() {
        return Err(RecordingError::MissingChannel {
            path: path.to_path_buf(),
            topic,
        });
    }
    Ok(frames)
}
