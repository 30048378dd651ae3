//! MCAP recordings of robot pose trajectories, for viewing in Foxglove and the `mcap` tools.
//!
//! GenTrack exports a motion clip, and later a reference motion beside its physics execution, as
//! a 3-D animation. This crate is that export: a [`RecordingWriter`] holds one or more *tracks*
//! (one robot each, e.g. `"reference"` and `"execution"`), and every frame of a track becomes
//! JSON messages on three channels that Foxglove's 3-D panel understands without any plug-in:
//!
//! | topic | schema (`jsonschema`) | content |
//! | --- | --- | --- |
//! | `/<track>/tf` | `foxglove.FrameTransforms` | world pose of every body as frame `<track>/<body>`, parent `world` |
//! | `/<track>/skeleton` | `foxglove.SceneUpdate` | one entity `<track>` in `world`: spheres at body origins, a LINE_LIST from each body to its parent, in the track color |
//! | `/<track>/joints` | `gentrack.JointState` | `{"name": [..], "position": [..]}`, only for frames given joints |
//!
//! Each body's transform has parent `world` rather than its kinematic parent: the frame tree is
//! flat, so reading a pose back needs no chaining and a missing body cannot corrupt its children.
//! Message log and publish times are the frame time in nanoseconds; the file carries a metadata
//! record named `"gentrack"`, and the mcap writer's summary section (chunk and message indexes,
//! statistics) so players can seek. Chunks are zstd-compressed (about tenfold smaller for JSON
//! pose frames); Foxglove, the mcap CLI and the Python reader all decompress zstd.
//!
//! ```no_run
//! use std::collections::BTreeMap;
//! use gentrack_recording::{RecordingWriter, Rgba, Skeleton};
//! use nalgebra::Isometry3;
//! let skeleton = Skeleton {
//!     body_names: vec!["pelvis".into(), "torso".into()],
//!     parents: vec![None, Some(0)],
//! };
//! let path = std::path::Path::new("clip.mcap");
//! let mut w = RecordingWriter::create(path, &BTreeMap::new()).unwrap();
//! let track = w.add_track("reference", &skeleton, Rgba(0.2, 0.6, 1.0, 1.0)).unwrap();
//! let poses = [Isometry3::translation(0.0, 0.0, 0.8), Isometry3::translation(0.0, 0.0, 1.1)];
//! w.write_frame(track, 0.0, &poses, None).unwrap();
//! let summary = w.finish().unwrap();
//! assert_eq!(summary.channels.len(), 2);
//! ```

mod error;
mod reader;
pub mod schema;
mod writer;

pub use error::RecordingError;
pub use reader::{TransformFrames, read_metadata, read_summary, read_transforms};
pub use writer::RecordingWriter;

/// Name of the metadata record holding the key-values given to [`RecordingWriter::create`].
pub const METADATA_NAME: &str = "gentrack";

/// The kinematic tree of a track: body names and each body's parent index.
/// `parents[i] < i` (parents come first, as in a depth-first body order); a root has `None`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skeleton {
    pub body_names: Vec<String>,
    pub parents: Vec<Option<usize>>,
}

/// A display color, each component in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rgba(pub f32, pub f32, pub f32, pub f32);

/// Handle of a track within the [`RecordingWriter`] that returned it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TrackId(usize);

/// One channel of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSummary {
    pub topic: String,
    /// Empty for a channel without schema.
    pub schema_name: String,
    pub message_encoding: String,
    pub message_count: u64,
}

/// What a recording holds: its channels and the span of its message log times (0, 0 when it has
/// no messages).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingSummary {
    pub channels: Vec<ChannelSummary>,
    pub start_s: f64,
    pub end_s: f64,
}

impl RecordingSummary {
    /// The channel with this topic, if any.
    pub fn channel(&self, topic: &str) -> Option<&ChannelSummary> {
        self.channels.iter().find(|c| c.topic == topic)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use serde_json::Value;
    use std::collections::BTreeMap;
    use std::path::{Path, PathBuf};

    const FRAMES: usize = 10;
    const DT: f64 = 0.02;
    const T0: f64 = 1.5;

    fn skeleton() -> Skeleton {
        Skeleton {
            body_names: vec!["pelvis".into(), "left_hip".into(), "right_hip".into()],
            parents: vec![None, Some(0), Some(0)],
        }
    }

    fn joint_names() -> Vec<String> {
        vec!["left_hip_pitch".into(), "right_hip_pitch".into()]
    }

    /// Distinct, non-trivial poses per track, frame and body so a mix-up shows.
    fn poses(track: usize, frame: usize) -> Vec<Isometry3<f64>> {
        (0..3)
            .map(|b| {
                let s = (track * 100 + frame * 10 + b) as f64;
                Isometry3::from_parts(
                    Translation3::new(0.1 * s, -0.03 * s + 0.7, 1.0 / (1.0 + s)),
                    UnitQuaternion::from_euler_angles(0.1 * s, -0.05 * s, 0.3 + 0.01 * s),
                )
            })
            .collect()
    }

    fn time(frame: usize) -> f64 {
        T0 + frame as f64 * DT
    }

    fn metadata() -> BTreeMap<String, String> {
        BTreeMap::from([
            ("clip".to_string(), "walk_01".to_string()),
            ("fps".to_string(), "50".to_string()),
        ])
    }

    /// Two tracks of the 3-body skeleton, 10 interleaved frames; only "reference" has joints.
    fn write_two_tracks(path: &Path) -> RecordingSummary {
        let mut w = RecordingWriter::create(path, &metadata()).unwrap();
        let reference = w
            .add_track("reference", &skeleton(), Rgba(0.2, 0.6, 1.0, 1.0))
            .unwrap();
        let execution = w
            .add_track("execution", &skeleton(), Rgba(1.0, 0.4, 0.1, 0.8))
            .unwrap();
        let names = joint_names();
        for f in 0..FRAMES {
            let q = [0.1 * f as f64, -0.2 * f as f64];
            w.write_frame(
                reference,
                time(f),
                &poses(0, f),
                Some((names.as_slice(), q.as_slice())),
            )
            .unwrap();
            w.write_frame(execution, time(f), &poses(1, f), None)
                .unwrap();
        }
        w.finish().unwrap()
    }

    fn dir_entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn summary_lists_channels_counts_and_times() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("two.mcap");
        let written = write_two_tracks(&path);
        let read = read_summary(&path).unwrap();
        assert_eq!(written, read);

        let expect = [
            ("/reference/tf", schema::FRAME_TRANSFORMS_SCHEMA, FRAMES),
            ("/reference/skeleton", schema::SCENE_UPDATE_SCHEMA, FRAMES),
            ("/execution/tf", schema::FRAME_TRANSFORMS_SCHEMA, FRAMES),
            ("/execution/skeleton", schema::SCENE_UPDATE_SCHEMA, FRAMES),
            ("/reference/joints", schema::JOINT_STATE_SCHEMA, FRAMES),
        ];
        assert_eq!(read.channels.len(), expect.len(), "{read:?}");
        for (topic, schema_name, count) in expect {
            let c = read.channel(topic).unwrap_or_else(|| panic!("no {topic}"));
            assert_eq!(c.schema_name, schema_name, "{topic}");
            assert_eq!(c.message_encoding, "json", "{topic}");
            assert_eq!(c.message_count, count as u64, "{topic}");
        }
        for track in ["reference", "execution"] {
            let n = read
                .channels
                .iter()
                .filter(|c| c.topic.starts_with(&format!("/{track}/")))
                .count();
            assert_eq!(n, if track == "reference" { 3 } else { 2 }, "{track}");
        }
        assert!((read.start_s - time(0)).abs() < 1e-9, "{}", read.start_s);
        assert!(
            (read.end_s - time(FRAMES - 1)).abs() < 1e-9,
            "{}",
            read.end_s
        );

        let meta = read_metadata(&path).unwrap();
        assert_eq!(meta.get(METADATA_NAME), Some(&metadata()));
    }

    #[test]
    fn transforms_reproduce_the_poses() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("two.mcap");
        write_two_tracks(&path);
        for (k, track) in ["reference", "execution"].into_iter().enumerate() {
            let frames = read_transforms(&path, track).unwrap();
            assert_eq!(frames.len(), FRAMES, "{track}");
            for (f, (t, bodies)) in frames.iter().enumerate() {
                assert!((t - time(f)).abs() < 1e-9, "{track} frame {f}: t = {t}");
                let want = poses(k, f);
                assert_eq!(bodies.len(), want.len());
                for ((frame_id, got), (name, want)) in
                    bodies.iter().zip(skeleton().body_names.iter().zip(&want))
                {
                    assert_eq!(frame_id, &format!("{track}/{name}"));
                    let dt = (got.translation.vector - want.translation.vector).norm();
                    let dr = got.rotation.angle_to(&want.rotation);
                    let dq = (got.rotation.coords - want.rotation.coords).amax();
                    assert!(
                        dt < 1e-9 && dr < 1e-9 && dq < 1e-9,
                        "{frame_id} f{f}: {dt} {dr}"
                    );
                }
            }
        }
        let err = read_transforms(&path, "nobody").unwrap_err();
        assert!(
            matches!(err, RecordingError::MissingChannel { .. }),
            "{err}"
        );
        assert!(err.to_string().contains(&path.display().to_string()));
    }

    /// Just enough JSON Schema (type, const, oneOf, minimum, maximum, required, properties,
    /// items) to check our messages against the schema texts stored in the file.
    fn validate(value: &Value, schema: &Value, at: &str) -> Result<(), String> {
        if let Some(options) = schema.get("oneOf").and_then(Value::as_array) {
            let matching = options
                .iter()
                .filter(|s| validate(value, s, at).is_ok())
                .count();
            if matching != 1 {
                return Err(format!("{at}: {value} matches {matching} oneOf branches"));
            }
        }
        if let Some(c) = schema.get("const")
            && c != value
        {
            return Err(format!("{at}: {value} != const {c}"));
        }
        if let Some(ty) = schema.get("type").and_then(Value::as_str) {
            let ok = match ty {
                "object" => value.is_object(),
                "array" => value.is_array(),
                "string" => value.is_string(),
                "number" => value.is_number(),
                "integer" => value.is_u64() || value.is_i64(),
                "boolean" => value.is_boolean(),
                other => return Err(format!("{at}: schema uses unknown type {other}")),
            };
            if !ok {
                return Err(format!("{at}: {value} is not of type {ty}"));
            }
        }
        if let Some(x) = value.as_f64() {
            if let Some(min) = schema.get("minimum").and_then(Value::as_f64)
                && x < min
            {
                return Err(format!("{at}: {x} < minimum {min}"));
            }
            if let Some(max) = schema.get("maximum").and_then(Value::as_f64)
                && x > max
            {
                return Err(format!("{at}: {x} > maximum {max}"));
            }
        }
        if let Some(required) = schema.get("required").and_then(Value::as_array) {
            for key in required {
                let key = key.as_str().ok_or(format!("{at}: non-string required"))?;
                if value.get(key).is_none() {
                    return Err(format!("{at}: missing required field {key:?}"));
                }
            }
        }
        if let (Some(props), Some(obj)) = (
            schema.get("properties").and_then(Value::as_object),
            value.as_object(),
        ) {
            for (key, sub) in props {
                if let Some(v) = obj.get(key) {
                    validate(v, sub, &format!("{at}.{key}"))?;
                }
            }
        }
        if let (Some(items), Some(arr)) = (schema.get("items"), value.as_array()) {
            for (i, v) in arr.iter().enumerate() {
                validate(v, items, &format!("{at}[{i}]"))?;
            }
        }
        Ok(())
    }

    #[test]
    fn every_message_parses_and_satisfies_its_schema() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("two.mcap");
        write_two_tracks(&path);
        let bytes = std::fs::read(&path).unwrap();
        let mut per_topic: BTreeMap<String, usize> = BTreeMap::new();
        for message in mcap::MessageStream::new(&bytes).unwrap() {
            let message = message.unwrap();
            let channel = &message.channel;
            let schema = channel.schema.as_ref().expect("every channel has a schema");
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(channel.message_encoding, "json");
            assert_eq!(message.log_time, message.publish_time);
            let schema_json: Value = serde_json::from_slice(&schema.data).unwrap();
            assert_eq!(schema_json["title"], schema.name.as_str());
            assert_eq!(schema_json["type"], "object");
            let value: Value = serde_json::from_slice(&message.data)
                .unwrap_or_else(|e| panic!("{}: not JSON: {e}", channel.topic));
            validate(&value, &schema_json, &channel.topic).unwrap();

            let track = channel.topic.split('/').nth(1).unwrap();
            let (sec, nsec) = (
                message.log_time / 1_000_000_000,
                message.log_time % 1_000_000_000,
            );
            match schema.name.as_str() {
                schema::FRAME_TRANSFORMS_SCHEMA => {
                    let transforms = value["transforms"].as_array().unwrap();
                    assert_eq!(transforms.len(), 3);
                    for t in transforms {
                        assert_eq!(t["parent_frame_id"], "world");
                        assert!(t["child_frame_id"].as_str().unwrap().starts_with(track));
                        assert_eq!(t["timestamp"]["sec"], sec);
                        assert_eq!(t["timestamp"]["nsec"], nsec);
                    }
                }
                schema::SCENE_UPDATE_SCHEMA => {
                    let entities = value["entities"].as_array().unwrap();
                    assert_eq!(entities.len(), 1);
                    let e = &entities[0];
                    assert_eq!(e["id"], track);
                    assert_eq!(e["frame_id"], "world");
                    assert_eq!(e["frame_locked"], false);
                    assert_eq!(e["timestamp"]["sec"], sec);
                    assert_eq!(e["spheres"].as_array().unwrap().len(), 3);
                    let lines = e["lines"].as_array().unwrap();
                    assert_eq!(lines.len(), 1);
                    assert_eq!(lines[0]["type"], 2, "LINE_LIST");
                    // Two bones (pelvis-left_hip, pelvis-right_hip), two points each.
                    assert_eq!(lines[0]["points"].as_array().unwrap().len(), 4);
                    let alpha = if track == "reference" { 1.0 } else { 0.8 };
                    let a = lines[0]["color"]["a"].as_f64().unwrap();
                    assert!((a - alpha).abs() < 1e-6);
                }
                schema::JOINT_STATE_SCHEMA => {
                    assert_eq!(value["name"].as_array().unwrap().len(), 2);
                    assert_eq!(value["position"].as_array().unwrap().len(), 2);
                }
                other => panic!("unexpected schema {other}"),
            }
            *per_topic.entry(channel.topic.clone()).or_default() += 1;
        }
        assert_eq!(per_topic.len(), 5);
        assert!(per_topic.values().all(|n| *n == FRAMES), "{per_topic:?}");
    }

    #[test]
    fn scene_bones_join_each_body_to_its_parent() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bones.mcap");
        write_two_tracks(&path);
        let bytes = std::fs::read(&path).unwrap();
        let first_scene = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .find(|m| m.channel.topic == "/reference/skeleton")
            .unwrap();
        let value: Value = serde_json::from_slice(&first_scene.data).unwrap();
        let points = value["entities"][0]["lines"][0]["points"]
            .as_array()
            .unwrap();
        let p = poses(0, 0);
        let at = |v: &Value| {
            Vector3::new(
                v["x"].as_f64().unwrap(),
                v["y"].as_f64().unwrap(),
                v["z"].as_f64().unwrap(),
            )
        };
        let want = [0, 1, 0, 2];
        for (point, body) in points.iter().zip(want) {
            assert!((at(point) - p[body].translation.vector).norm() < 1e-12);
        }
    }

    #[test]
    fn finish_leaves_only_the_recording() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("clip.mcap");
        write_two_tracks(&path);
        assert_eq!(dir_entries(dir.path()), ["clip.mcap"]);
    }

    #[test]
    fn dropped_writer_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("clip.mcap");
        {
            let mut w = RecordingWriter::create(&path, &metadata()).unwrap();
            let t = w
                .add_track("reference", &skeleton(), Rgba(1.0, 1.0, 1.0, 1.0))
                .unwrap();
            w.write_frame(t, 0.0, &poses(0, 0), None).unwrap();
            assert!(
                dir.path().join("clip.mcap.tmp").exists(),
                "writes go to the .tmp file"
            );
            assert!(!path.exists());
        }
        assert!(
            dir_entries(dir.path()).is_empty(),
            "{:?}",
            dir_entries(dir.path())
        );

        // An earlier recording at `path` survives an abandoned rewrite.
        write_two_tracks(&path);
        let before = std::fs::read(&path).unwrap();
        drop(RecordingWriter::create(&path, &BTreeMap::new()).unwrap());
        assert_eq!(std::fs::read(&path).unwrap(), before);
        assert_eq!(dir_entries(dir.path()), ["clip.mcap"]);
    }

    #[test]
    fn truncated_file_is_an_error_naming_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.mcap");
        write_two_tracks(&good);
        let bytes = std::fs::read(&good).unwrap();
        for keep in [bytes.len() - 1, bytes.len() - 30, bytes.len() / 2, 20, 0] {
            let cut: PathBuf = dir.path().join(format!("cut_{keep}.mcap"));
            std::fs::write(&cut, &bytes[..keep]).unwrap();
            let name = cut.display().to_string();
            let err = read_summary(&cut).expect_err("truncated summary read");
            assert!(err.to_string().contains(&name), "{err}");
            let err = read_transforms(&cut, "reference").expect_err("truncated transforms read");
            assert!(err.to_string().contains(&name), "{err}");
        }
        let missing = dir.path().join("missing.mcap");
        let err = read_summary(&missing).unwrap_err();
        assert!(
            err.to_string().contains(&missing.display().to_string()),
            "{err}"
        );
    }

    #[test]
    fn summary_falls_back_to_a_scan_without_statistics() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plain.mcap");
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .emit_statistics(false)
            .create(file)
            .unwrap();
        let ch = w
            .add_channel(0, "/raw", "application/octet-stream", &BTreeMap::new())
            .unwrap();
        for (seq, t) in [
            (1, 5_000_000_000u64),
            (2, 2_000_000_000),
            (3, 7_500_000_000),
        ] {
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: seq,
                log_time: t,
                publish_time: t,
            };
            w.write_to_known_channel(&header, &[1, 2, 3]).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        let s = read_summary(&path).unwrap();
        assert_eq!(
            s.channels,
            [ChannelSummary {
                topic: "/raw".into(),
                schema_name: String::new(),
                message_encoding: "application/octet-stream".into(),
                message_count: 3,
            }]
        );
        assert_eq!((s.start_s, s.end_s), (2.0, 7.5));
    }

    #[test]
    fn bad_tracks_and_frames_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.mcap");
        let mut w = RecordingWriter::create(&path, &BTreeMap::new()).unwrap();
        let white = Rgba(1.0, 1.0, 1.0, 1.0);
        let mut cyclic = skeleton();
        cyclic.parents[1] = Some(2);
        let mut short = skeleton();
        short.parents.pop();
        let mut twice = skeleton();
        twice.body_names[2] = "pelvis".into();
        for (name, sk, color) in [
            ("a/b", skeleton(), white),
            ("", skeleton(), white),
            ("r", cyclic, white),
            ("r", short, white),
            ("r", twice, white),
            ("r", skeleton(), Rgba(f32::NAN, 0.0, 0.0, 1.0)),
            ("r", skeleton(), Rgba(2.0, 0.0, 0.0, 1.0)),
        ] {
            let err = w.add_track(name, &sk, color).unwrap_err();
            assert!(matches!(err, RecordingError::InvalidTrack { .. }), "{err}");
            assert!(
                err.to_string().contains(&path.display().to_string()),
                "{err}"
            );
        }
        let t = w.add_track("r", &skeleton(), white).unwrap();
        assert!(
            w.add_track("r", &skeleton(), white).is_err(),
            "duplicate name"
        );

        let p = poses(0, 0);
        let mut nan = p.clone();
        nan[1].translation.vector.x = f64::NAN;
        let names = joint_names();
        let frame_errors = [
            w.write_frame(t, 0.5, &p[..2], None),
            w.write_frame(t, 0.5, &nan, None),
            w.write_frame(t, -1.0, &p, None),
            w.write_frame(t, f64::INFINITY, &p, None),
            w.write_frame(t, 0.5, &p, Some((names.as_slice(), &[0.0][..]))),
            w.write_frame(t, 0.5, &p, Some((names.as_slice(), &[0.0, f64::NAN][..]))),
        ];
        for r in frame_errors {
            let err = r.unwrap_err();
            assert!(matches!(err, RecordingError::InvalidFrame { .. }), "{err}");
        }
        w.write_frame(t, 1.0, &p, None).unwrap();
        w.write_frame(t, 1.0, &p, None).unwrap();
        let err = w.write_frame(t, 0.9, &p, None).unwrap_err();
        assert!(err.to_string().contains("goes back"), "{err}");
        let err = w.write_frame(TrackId(7), 2.0, &p, None).unwrap_err();
        assert!(
            matches!(err, RecordingError::UnknownTrack { id: 7, .. }),
            "{err}"
        );

        // Rejected frames wrote nothing: only the two good frames are in the file.
        let s = w.finish().unwrap();
        assert_eq!(s.channel("/r/tf").unwrap().message_count, 2);
        assert_eq!(s.channels.len(), 2);
    }

    #[test]
    fn errors_can_cross_threads() {
        fn assert_send_sync<T: Send + Sync + 'static>() {}
        assert_send_sync::<RecordingError>();
        assert_send_sync::<RecordingWriter>();
    }
}
