//! MCAP export of a clip: the 30 body poses per frame as Foxglove frame transforms and a skeleton,
//! plus the joint angles, so Foxglove (or any MCAP reader) plays the motion back in 3-D.

use std::collections::BTreeMap;
use std::path::Path;

use gentrack_recording::{RecordingSummary, RecordingWriter, Rgba, Skeleton};
use gentrack_robot::constants::{BODY_NAMES, JOINTS};

use crate::{Clip, MotionError, g1};

/// Writes `clip` as one track named `track` into a new MCAP file at `path` (atomically).
pub fn write_mcap(
    clip: &Clip,
    path: &Path,
    track: &str,
    metadata: &BTreeMap<String, String>,
) -> Result<RecordingSummary, MotionError> {
    write_mcap_tracks(&[(clip, track, Rgba(0.2, 0.6, 1.0, 1.0))], path, metadata)
}

/// Writes several clips, each as its own named and coloured track, into one new MCAP file (a
/// reference and its execution, played side by side). Frames are interleaved by time.
pub fn write_mcap_tracks(
    tracks: &[(&Clip, &str, Rgba)],
    path: &Path,
    metadata: &BTreeMap<String, String>,
) -> Result<RecordingSummary, MotionError> {
    let kin = g1()?;
    let model = crate::g1_model()?;
    let skeleton = Skeleton {
        body_names: BODY_NAMES.map(str::to_owned).to_vec(),
        parents: model.parents(),
    };
    let joint_names: Vec<String> = JOINTS.iter().map(|j| j.name.to_owned()).collect();
    let mut rec = RecordingWriter::create(path, metadata)?;
    let mut ids = Vec::new();
    let mut poses = Vec::new();
    for (clip, name, colour) in tracks {
        ids.push(rec.add_track(name, &skeleton, *colour)?);
        poses.push(clip.body_poses(kin));
    }
    let longest = tracks.iter().map(|(c, _, _)| c.frames()).max().unwrap_or(0);
    for t in 0..longest {
        for ((clip, _, _), (id, track)) in tracks.iter().zip(ids.iter().zip(&poses)) {
            if let (Some(p), Some(q)) = (track.get(t), clip.joints.get(t)) {
                rec.write_frame(*id, t as f64 / clip.fps, p, Some((&joint_names, q)))?;
            }
        }
    }
    Ok(rec.finish()?)
}
