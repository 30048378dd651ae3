//! [`RecordingWriter`]: streams pose frames of one or more tracks into an MCAP file.
//!
//! The writer is the only producer of gentrack recordings. It checks every track and frame before
//! anything reaches the file, because a viewer shows a malformed frame silently wrong (a NaN in
//! JSON becomes `null`, a pose list one body short shifts every later body) rather than failing.
//! Bytes go to `<path>.tmp` and are renamed onto `<path>` only after the summary section has been
//! written and synced, so `<path>` is always either absent or a complete, indexed MCAP file.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::fmt;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use nalgebra::Isometry3;

use crate::error::RecordingError;
use crate::reader::summary_from_mcap;
use crate::schema::{
    self, Color, Duration, FrameTransform, FrameTransforms, IDENTITY, JointState, LINE_LIST,
    LinePrimitive, Pose, Quat, SceneEntity, SceneUpdate, SpherePrimitive, Time, WORLD_FRAME, Xyz,
};
use crate::{METADATA_NAME, RecordingSummary, Rgba, Skeleton, TrackId};

/// Diameter of the sphere drawn at each body origin (m): visible at whole-body zoom without
/// hiding the limbs of a 1.3 m robot.
const BODY_SPHERE_DIAMETER_M: f64 = 0.04;
/// Thickness of the bone lines (m, world units so they scale with zoom like the spheres).
const BONE_THICKNESS_M: f64 = 0.01;
/// Latest representable time: Foxglove timestamps carry whole seconds in a u32.
const MAX_TIME_S: f64 = u32::MAX as f64;

/// One MCAP channel and its running message sequence number.
#[derive(Debug)]
struct Channel {
    id: u16,
    sequence: u32,
}

impl Channel {
    fn header(&mut self, time_ns: u64) -> MessageHeader {
        self.sequence = self.sequence.wrapping_add(1);
        MessageHeader {
            channel_id: self.id,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        }
    }
}

#[derive(Debug)]
struct Track {
    name: String,
    skeleton: Skeleton,
    color: Color,
    /// "<track>/<body>" for every body, built once instead of per frame.
    frame_ids: Vec<String>,
    tf: Channel,
    scene: Channel,
    /// Created on the first frame that carries joints, so joint-less tracks have two channels.
    joints: Option<Channel>,
    last_time_ns: Option<u64>,
}

/// Writes a recording; see the crate docs for the channel layout.
pub struct RecordingWriter {
    path: PathBuf,
    tmp_path: PathBuf,
    /// `None` once `finish` has taken it (or after `Drop` did).
    mcap: Option<mcap::Writer<BufWriter<File>>>,
    tracks: Vec<Track>,
    /// Set once the finished file has been renamed onto `path`; until then `Drop` removes the
    /// temporary file.
    committed: bool,
}

impl fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.path)
            .field("tmp_path", &self.tmp_path)
            .field("open", &self.mcap.is_some())
            .field("tracks", &self.tracks)
            .finish_non_exhaustive()
    }
}

fn tmp_path_for(path: &Path) -> PathBuf {
    let mut name = OsString::from(path.as_os_str());
    name.push(".tmp");
    PathBuf::from(name)
}

/// Nanoseconds for a frame time, or why the time cannot be recorded.
fn time_ns(time_s: f64) -> Result<u64, String> {
    if !time_s.is_finite() || time_s < 0.0 {
        return Err("time must be finite and >= 0".into());
    }
    if time_s > MAX_TIME_S {
        return Err(format!("time exceeds {MAX_TIME_S} s"));
    }
    // In range by the checks above, so the cast neither saturates nor wraps.
    Ok((time_s * 1e9).round() as u64)
}

fn check_track_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("name is empty".into());
    }
    // The name becomes a topic segment and a frame-id prefix; '/' would nest topics and frames.
    if let Some(c) = name
        .chars()
        .find(|c| *c == '/' || c.is_whitespace() || c.is_control())
    {
        return Err(format!("name contains {c:?}"));
    }
    Ok(())
}

fn check_skeleton(skeleton: &Skeleton) -> Result<(), String> {
    let n = skeleton.body_names.len();
    if n == 0 {
        return Err("skeleton has no bodies".into());
    }
    if skeleton.parents.len() != n {
        return Err(format!(
            "skeleton has {n} body names but {} parents",
            skeleton.parents.len()
        ));
    }
    let mut seen = std::collections::BTreeSet::new();
    for (i, (name, parent)) in skeleton
        .body_names
        .iter()
        .zip(&skeleton.parents)
        .enumerate()
    {
        if name.is_empty() {
            return Err(format!("body {i} has an empty name"));
        }
        if !seen.insert(name.as_str()) {
            return Err(format!("body name {name:?} appears twice"));
        }
        if let Some(p) = parent
            && *p >= i
        {
            return Err(format!(
                "body {i} ({name:?}) has parent {p}; parents must come before their children"
            ));
        }
    }
    Ok(())
}

fn check_color(color: Rgba) -> Result<Color, String> {
    let Rgba(r, g, b, a) = color;
    if [r, g, b, a].iter().any(|c| !(0.0..=1.0).contains(c)) {
        return Err(format!(
            "color components must lie in [0, 1], got ({r}, {g}, {b}, {a})"
        ));
    }
    Ok(Color { r, g, b, a })
}

fn xyz(iso: &Isometry3<f64>) -> Xyz {
    let t = &iso.translation.vector;
    Xyz {
        x: t.x,
        y: t.y,
        z: t.z,
    }
}

fn quat(iso: &Isometry3<f64>) -> Quat {
    // nalgebra stores quaternion coordinates as (i, j, k, w).
    let c = &iso.rotation.coords;
    Quat {
        x: c[0],
        y: c[1],
        z: c[2],
        w: c[3],
    }
}

impl RecordingWriter {
    /// Writes to "<path>.tmp" and renames on finish(): a killed process never leaves a
    /// half-written .mcap at `path`. `metadata` becomes an MCAP metadata record named
    /// `"gentrack"`. An existing file at `path` is only replaced when `finish` succeeds.
    pub fn create(
        path: &Path,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, RecordingError> {
        let tmp_path = tmp_path_for(path);
        let file = File::create(&tmp_path).map_err(|source| RecordingError::Io {
            path: tmp_path.clone(),
            action: "create the temporary recording file",
            source,
        })?;
        let options = mcap::WriteOptions::new()
            // JSON pose frames repeat their keys on every message: zstd chunks shrink a G1 clip
            // about tenfold, and zstd is what Foxglove and the mcap CLI read by default.
            .compression(Some(mcap::Compression::Zstd))
            .library(format!(
                "gentrack-recording/{} ({})",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ));
        let mcap =
            options
                .create(BufWriter::new(file))
                .map_err(|source| RecordingError::Write {
                    path: path.to_path_buf(),
                    source,
                })?;
        // From here on `Drop` removes the temporary file if anything below fails.
        let mut writer = Self {
            path: path.to_path_buf(),
            tmp_path,
            mcap: Some(mcap),
            tracks: Vec::new(),
            committed: false,
        };
        let record = Metadata {
            name: METADATA_NAME.to_string(),
            metadata: metadata.clone(),
        };
        writer.with_mcap(|w| w.write_metadata(&record))?;
        Ok(writer)
    }

    /// The path the finished recording will have.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn with_mcap<T>(
        &mut self,
        op: impl FnOnce(&mut mcap::Writer<BufWriter<File>>) -> mcap::McapResult<T>,
    ) -> Result<T, RecordingError> {
        let w = self
            .mcap
            .as_mut()
            .expect("the mcap writer is only taken by finish and drop, which consume self");
        op(w).map_err(|source| RecordingError::Write {
            path: self.path.clone(),
            source,
        })
    }

    fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: serde_json::Value,
    ) -> Result<Channel, RecordingError> {
        let schema_text = schema.to_string();
        let id = self.with_mcap(|w| {
            // add_schema deduplicates identical schemas, so every track shares one record.
            let schema_id = w.add_schema(
                schema_name,
                schema::JSON_SCHEMA_ENCODING,
                schema_text.as_bytes(),
            )?;
            w.add_channel(
                schema_id,
                topic,
                schema::JSON_MESSAGE_ENCODING,
                &BTreeMap::new(),
            )
        })?;
        Ok(Channel { id, sequence: 0 })
    }

    /// A track is one robot (e.g. "reference", "execution"); channels are "/<name>/tf",
    /// "/<name>/skeleton", "/<name>/joints" (the last only once a frame carries joints).
    pub fn add_track(
        &mut self,
        name: &str,
        skeleton: &Skeleton,
        color: Rgba,
    ) -> Result<TrackId, RecordingError> {
        let invalid = |reason: String| RecordingError::InvalidTrack {
            path: self.path.clone(),
            track: name.to_string(),
            reason,
        };
        check_track_name(name).map_err(invalid)?;
        if self.tracks.iter().any(|t| t.name == name) {
            return Err(invalid("a track with this name already exists".into()));
        }
        check_skeleton(skeleton).map_err(invalid)?;
        let color = check_color(color).map_err(invalid)?;

        let tf = self.add_channel(
            &format!("/{name}/tf"),
            schema::FRAME_TRANSFORMS_SCHEMA,
            schema::frame_transforms_schema(),
        )?;
        let scene = self.add_channel(
            &format!("/{name}/skeleton"),
            schema::SCENE_UPDATE_SCHEMA,
            schema::scene_update_schema(),
        )?;
        self.tracks.push(Track {
            name: name.to_string(),
            skeleton: skeleton.clone(),
            color,
            frame_ids: skeleton
                .body_names
                .iter()
                .map(|body| format!("{name}/{body}"))
                .collect(),
            tf,
            scene,
            joints: None,
            last_time_ns: None,
        });
        Ok(TrackId(self.tracks.len() - 1))
    }

    /// One frame: world pose of every body (same order as the skeleton), and optionally joint
    /// names+positions. Times of one track must not decrease; different tracks are independent,
    /// though writing them interleaved in time keeps the file in time order for players.
    pub fn write_frame(
        &mut self,
        track: TrackId,
        time_s: f64,
        body_poses: &[Isometry3<f64>],
        joints: Option<(&[String], &[f64])>,
    ) -> Result<(), RecordingError> {
        let path = &self.path;
        let t = self
            .tracks
            .get(track.0)
            .ok_or_else(|| RecordingError::UnknownTrack {
                path: path.clone(),
                id: track.0,
            })?;
        let invalid = |reason: String| RecordingError::InvalidFrame {
            path: path.clone(),
            track: t.name.clone(),
            time_s,
            reason,
        };
        let ns = time_ns(time_s).map_err(invalid)?;
        if let Some(last) = t.last_time_ns
            && ns < last
        {
            return Err(invalid(format!(
                "time goes back from the previous frame at {} s",
                last as f64 / 1e9
            )));
        }
        let n = t.skeleton.body_names.len();
        if body_poses.len() != n {
            return Err(invalid(format!(
                "{} body poses for a skeleton of {n} bodies",
                body_poses.len()
            )));
        }
        if let Some(i) = body_poses.iter().position(|p| {
            p.translation.vector.iter().any(|v| !v.is_finite())
                || p.rotation.coords.iter().any(|v| !v.is_finite())
        }) {
            return Err(invalid(format!(
                "pose of body {:?} is not finite",
                t.skeleton.body_names[i]
            )));
        }
        if let Some((names, positions)) = joints {
            if names.len() != positions.len() {
                return Err(invalid(format!(
                    "{} joint names but {} joint positions",
                    names.len(),
                    positions.len()
                )));
            }
            if let Some(i) = positions.iter().position(|v| !v.is_finite()) {
                return Err(invalid(format!(
                    "position of joint {:?} is not finite",
                    names[i]
                )));
            }
        }

        let stamp = Time::from_ns(ns);
        let tf = FrameTransforms {
            transforms: body_poses
                .iter()
                .zip(&t.frame_ids)
                .map(|(pose, child)| FrameTransform {
                    timestamp: stamp,
                    parent_frame_id: WORLD_FRAME,
                    child_frame_id: child.as_str(),
                    translation: xyz(pose),
                    rotation: quat(pose),
                })
                .collect(),
        };
        let scene = scene_update(t, stamp, body_poses);
        let tf_bytes = serde_json::to_vec(&tf).expect("plain structs of finite numbers serialize");
        let scene_bytes =
            serde_json::to_vec(&scene).expect("plain structs of finite numbers serialize");
        let joint_bytes = joints.map(|(name, position)| {
            serde_json::to_vec(&JointState { name, position })
                .expect("strings and finite numbers serialize")
        });

        if joint_bytes.is_some() && self.tracks[track.0].joints.is_none() {
            let topic = format!("/{}/joints", self.tracks[track.0].name);
            let channel = self.add_channel(
                &topic,
                schema::JOINT_STATE_SCHEMA,
                schema::joint_state_schema(),
            )?;
            self.tracks[track.0].joints = Some(channel);
        }
        let t = &mut self.tracks[track.0];
        let tf_header = t.tf.header(ns);
        let scene_header = t.scene.header(ns);
        let joint_header = t.joints.as_mut().map(|c| c.header(ns));
        t.last_time_ns = Some(ns);
        self.with_mcap(|w| {
            w.write_to_known_channel(&tf_header, &tf_bytes)?;
            w.write_to_known_channel(&scene_header, &scene_bytes)?;
            if let (Some(header), Some(bytes)) = (joint_header, &joint_bytes) {
                w.write_to_known_channel(&header, bytes)?;
            }
            Ok(())
        })
    }

    /// Writes the summary section (chunk indexes, statistics), syncs and renames the file onto
    /// `path`, and returns what was written.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordingError> {
        let mut mcap = self
            .mcap
            .take()
            .expect("the mcap writer is present until finish or drop");
        // On any error below `self` drops uncommitted and removes the temporary file.
        let summary = mcap.finish().map_err(|source| RecordingError::Write {
            path: self.path.clone(),
            source,
        })?;
        let io_err = |path: &Path, action| {
            let path = path.to_path_buf();
            move |source| RecordingError::Io {
                path,
                action,
                source,
            }
        };
        let file = mcap
            .into_inner()
            .into_inner()
            .map_err(|e| e.into_error())
            .map_err(io_err(&self.tmp_path, "flush the recording"))?;
        // Sync before the rename so a crash cannot leave `path` naming a file whose data never
        // reached the disk.
        file.sync_all()
            .map_err(io_err(&self.tmp_path, "sync the recording"))?;
        drop(file);
        std::fs::rename(&self.tmp_path, &self.path)
            .map_err(io_err(&self.path, "move the finished recording into place"))?;
        self.committed = true;
        Ok(summary_from_mcap(&summary))
    }
}

/// The stick figure of a track: spheres at the body origins and one LINE_LIST of bones.
fn scene_update<'a>(t: &'a Track, stamp: Time, poses: &[Isometry3<f64>]) -> SceneUpdate<'a> {
    let identity = Pose {
        position: Xyz {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        },
        orientation: IDENTITY,
    };
    let spheres = poses
        .iter()
        .map(|p| SpherePrimitive {
            pose: Pose {
                position: xyz(p),
                orientation: IDENTITY,
            },
            size: Xyz {
                x: BODY_SPHERE_DIAMETER_M,
                y: BODY_SPHERE_DIAMETER_M,
                z: BODY_SPHERE_DIAMETER_M,
            },
            color: t.color,
        })
        .collect();
    let points: Vec<Xyz> = t
        .skeleton
        .parents
        .iter()
        .enumerate()
        .filter_map(|(i, parent)| parent.map(|p| [xyz(&poses[p]), xyz(&poses[i])]))
        .flatten()
        .collect();
    // A skeleton without parent links (a single body) gets no line: an empty LINE_LIST is
    // pointless to render.
    let lines = if points.is_empty() {
        Vec::new()
    } else {
        vec![LinePrimitive {
            kind: LINE_LIST,
            pose: identity,
            thickness: BONE_THICKNESS_M,
            scale_invariant: false,
            points,
            color: t.color,
            colors: Vec::new(),
            indices: Vec::new(),
        }]
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: stamp,
            frame_id: WORLD_FRAME,
            id: &t.name,
            // Zero lifetime: the figure stays until the next message replaces it by id.
            lifetime: Duration { sec: 0, nsec: 0 },
            frame_locked: false,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres,
            cylinders: Vec::new(),
            lines,
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }],
    }
}

impl Drop for RecordingWriter {
    fn drop(&mut self) {
        if let Some(mcap) = self.mcap.take() {
            // into_inner, unlike dropping the mcap writer, does not write a summary section
            // into a file we are about to delete.
            drop(mcap.into_inner());
        }
        if !self.committed {
            // Best effort: Drop cannot report, and a leftover .tmp never masquerades as `path`.
            let _ = std::fs::remove_file(&self.tmp_path);
        }
    }
}
