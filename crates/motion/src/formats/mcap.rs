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
    let kin = g1()?;
    let model = crate::g1_model()?;
    let skeleton = Skeleton {
        body_names: BODY_NAMES.map(str::to_owned).to_vec(),
        parents: model.parents(),
    };
    let joint_names: Vec<String> = JOINTS.iter().map(|j| j.name.to_owned()).collect();
    let mut rec = RecordingWriter::create(path, metadata)?;
    let id = rec.add_track(track, &skeleton, Rgba(0.2, 0.6, 1.0, 1.0))?;
    for (t, poses) in clip.body_poses(kin).iter().enumerate() {
        rec.write_frame(
            id,
            t as f64 / clip.fps,
            poses,
            Some((&joint_names, &clip.joints[t])),
        )?;
    }
    Ok(rec.finish()?)
}
