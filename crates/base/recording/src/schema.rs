//! The JSON Schemas and JSON message shapes of the three channel kinds of a track.
//!
//! Foxglove picks its 3-D panel renderers by schema *name* (`foxglove.FrameTransforms`,
//! `foxglove.SceneUpdate`) and then reads the JSON payload by field name, so what matters for
//! display is that names and field layout match Foxglove's message definitions. The schema texts
//! here are written for this crate: they describe, as JSON Schema objects, exactly the fields we
//! emit (the Foxglove primitives gentrack never fills are described only as arrays of objects), so
//! a generic validator such as Python's `jsonschema` accepts every message we write. The serde
//! structs below are the single source of the payload layout for both the writer and the reader.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// Schema name of the `/<track>/tf` channels.
pub const FRAME_TRANSFORMS_SCHEMA: &str = "foxglove.FrameTransforms";
/// Schema name of the `/<track>/skeleton` channels.
pub const SCENE_UPDATE_SCHEMA: &str = "foxglove.SceneUpdate";
/// Schema name of the `/<track>/joints` channels.
pub const JOINT_STATE_SCHEMA: &str = "gentrack.JointState";
/// MCAP schema encoding of every channel.
pub const JSON_SCHEMA_ENCODING: &str = "jsonschema";
/// MCAP message encoding of every channel.
pub const JSON_MESSAGE_ENCODING: &str = "json";
/// The fixed frame every body pose is expressed in.
pub const WORLD_FRAME: &str = "world";

/// Foxglove's `LinePrimitive.type` value for independent segments 0-1, 2-3, ...
/// (LINE_STRIP = 0, LINE_LOOP = 1, LINE_LIST = 2 in foxglove's `LineType` enum).
pub(crate) const LINE_LIST: u8 = 2;

const DRAFT: &str = "https://json-schema.org/draft/2020-12/schema";

fn object(title: &str, description: &str, properties: Value, required: &[&str]) -> Value {
    json!({
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

fn number(description: &str) -> Value {
    json!({ "type": "number", "description": description })
}

fn time(description: &str) -> Value {
    json!({
        "title": "time",
        "description": description,
        "type": "object",
        "properties": {
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 },
        },
        "required": ["sec", "nsec"],
    })
}

fn duration(description: &str) -> Value {
    json!({
        "title": "duration",
        "description": description,
        "type": "object",
        "properties": {
            "sec": { "type": "integer" },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 },
        },
        "required": ["sec", "nsec"],
    })
}

fn xyz(title: &str, description: &str) -> Value {
    object(
        title,
        description,
        json!({ "x": number("x"), "y": number("y"), "z": number("z") }),
        &["x", "y", "z"],
    )
}

fn quaternion(description: &str) -> Value {
    object(
        "foxglove.Quaternion",
        description,
        json!({ "x": number("x"), "y": number("y"), "z": number("z"), "w": number("w") }),
        &["x", "y", "z", "w"],
    )
}

fn pose(description: &str) -> Value {
    object(
        "foxglove.Pose",
        description,
        json!({
            "position": xyz("foxglove.Vector3", "Position in the reference frame (m)"),
            "orientation": quaternion("Orientation in the reference frame"),
        }),
        &["position", "orientation"],
    )
}

fn color(description: &str) -> Value {
    object(
        "foxglove.Color",
        description,
        json!({
            "r": number("Red in [0, 1]"),
            "g": number("Green in [0, 1]"),
            "b": number("Blue in [0, 1]"),
            "a": number("Alpha in [0, 1]"),
        }),
        &["r", "g", "b", "a"],
    )
}

fn array(items: Value, description: &str) -> Value {
    json!({ "type": "array", "items": items, "description": description })
}

/// An array of a Foxglove primitive kind gentrack never emits; always empty in our messages.
fn unused_primitives(kind: &str) -> Value {
    array(
        json!({ "type": "object" }),
        &format!("{kind} primitives (not used by gentrack, always empty)"),
    )
}

/// JSON Schema of `foxglove.FrameTransforms` as this crate writes it.
pub fn frame_transforms_schema() -> Value {
    let transform = object(
        "foxglove.FrameTransform",
        "Pose of a child frame in its parent frame: translation first, then rotation",
        json!({
            "timestamp": time("Time of the transform"),
            "parent_frame_id": { "type": "string", "description": "Parent frame (always \"world\")" },
            "child_frame_id": { "type": "string", "description": "Child frame, \"<track>/<body>\"" },
            "translation": xyz("foxglove.Vector3", "Origin of the child frame in the parent frame (m)"),
            "rotation": quaternion("Orientation of the child frame in the parent frame"),
        }),
        &[
            "timestamp",
            "parent_frame_id",
            "child_frame_id",
            "translation",
            "rotation",
        ],
    );
    let mut schema = object(
        FRAME_TRANSFORMS_SCHEMA,
        "World poses of every body of one track at one instant",
        json!({ "transforms": array(transform, "One transform per body, in skeleton order") }),
        &["transforms"],
    );
    schema["$schema"] = json!(DRAFT);
    schema
}

/// JSON Schema of `foxglove.SceneUpdate` as this crate writes it.
pub fn scene_update_schema() -> Value {
    let sphere = object(
        "foxglove.SpherePrimitive",
        "A sphere at a body origin",
        json!({
            "pose": pose("Centre and orientation of the sphere"),
            "size": xyz("foxglove.Vector3", "Diameter along each axis (m)"),
            "color": color("Color of the sphere"),
        }),
        &["pose", "size", "color"],
    );
    let line = object(
        "foxglove.LinePrimitive",
        "Segments joining each body to its parent",
        json!({
            "type": {
                "title": "foxglove.LineType",
                "description": "How points form lines",
                "oneOf": [
                    { "title": "LINE_STRIP", "const": 0 },
                    { "title": "LINE_LOOP", "const": 1 },
                    { "title": "LINE_LIST", "const": 2 },
                ],
            },
            "pose": pose("Origin of the points"),
            "thickness": number("Line thickness"),
            "scale_invariant": { "type": "boolean", "description": "Thickness in pixels (true) or metres (false)" },
            "points": array(xyz("foxglove.Point3", "A point (m)"), "Segment end points, two per segment"),
            "color": color("Color of the whole line"),
            "colors": array(color("Per-point color"), "Per-point colors (empty: use color)"),
            "indices": array(json!({ "type": "integer", "minimum": 0 }), "Point indices (empty: use points in order)"),
        }),
        &[
            "type",
            "pose",
            "thickness",
            "scale_invariant",
            "points",
            "color",
            "colors",
            "indices",
        ],
    );
    let key_value = object(
        "foxglove.KeyValuePair",
        "A key with its value",
        json!({ "key": { "type": "string" }, "value": { "type": "string" } }),
        &["key", "value"],
    );
    let entity = object(
        "foxglove.SceneEntity",
        "The stick figure of one track at one instant",
        json!({
            "timestamp": time("Time of the entity"),
            "frame_id": { "type": "string", "description": "Frame of the primitives (always \"world\")" },
            "id": { "type": "string", "description": "Entity id (the track name); replaces the previous figure" },
            "lifetime": duration("Zero: visible until replaced"),
            "frame_locked": { "type": "boolean", "description": "Follow frame_id as it moves" },
            "metadata": array(key_value, "User metadata"),
            "arrows": unused_primitives("Arrow"),
            "cubes": unused_primitives("Cube"),
            "spheres": array(sphere, "One sphere per body origin"),
            "cylinders": unused_primitives("Cylinder"),
            "lines": array(line, "At most one LINE_LIST joining bodies to parents"),
            "triangles": unused_primitives("Triangle list"),
            "texts": unused_primitives("Text"),
            "models": unused_primitives("Model"),
        }),
        &[
            "timestamp",
            "frame_id",
            "id",
            "lifetime",
            "frame_locked",
            "metadata",
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models",
        ],
    );
    let mut schema = object(
        SCENE_UPDATE_SCHEMA,
        "Entities to add or replace in the 3-D scene",
        json!({
            "deletions": array(json!({ "type": "object" }), "Entities to delete (always empty)"),
            "entities": array(entity, "One stick-figure entity"),
        }),
        &["deletions", "entities"],
    );
    schema["$schema"] = json!(DRAFT);
    schema
}

/// JSON Schema of `gentrack.JointState`.
pub fn joint_state_schema() -> Value {
    let mut schema = object(
        JOINT_STATE_SCHEMA,
        "Joint positions of one track at one instant",
        json!({
            "name": array(json!({ "type": "string" }), "Joint names"),
            "position": array(json!({ "type": "number" }), "Joint positions (rad or m), same order as name"),
        }),
        &["name", "position"],
    );
    schema["$schema"] = json!(DRAFT);
    schema
}

// ---- Payloads. Field names are the wire format; keep them in step with the schemas above. ----

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub(crate) struct Time {
    pub sec: u32,
    pub nsec: u32,
}

impl Time {
    pub fn from_ns(ns: u64) -> Self {
        // The writer caps times at u32::MAX seconds, so the quotient fits.
        Self {
            sec: u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub(crate) struct Xyz {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub(crate) struct Quat {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

pub(crate) const IDENTITY: Quat = Quat {
    x: 0.0,
    y: 0.0,
    z: 0.0,
    w: 1.0,
};

#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Pose {
    pub position: Xyz,
    pub orientation: Quat,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Color {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}

#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct FrameTransform<S> {
    pub timestamp: Time,
    pub parent_frame_id: S,
    pub child_frame_id: S,
    pub translation: Xyz,
    pub rotation: Quat,
}

#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct FrameTransforms<S> {
    pub transforms: Vec<FrameTransform<S>>,
}

#[derive(Debug, Serialize)]
pub(crate) struct SpherePrimitive {
    pub pose: Pose,
    pub size: Xyz,
    pub color: Color,
}

#[derive(Debug, Serialize)]
pub(crate) struct LinePrimitive {
    #[serde(rename = "type")]
    pub kind: u8,
    pub pose: Pose,
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: Vec<Xyz>,
    pub color: Color,
    pub colors: Vec<Color>,
    pub indices: Vec<u32>,
}

/// Stands for the Foxglove primitive arrays gentrack leaves empty; never constructed.
#[derive(Debug, Serialize)]
pub(crate) enum Unused {}

#[derive(Debug, Serialize)]
pub(crate) struct Duration {
    pub sec: i32,
    pub nsec: u32,
}

#[derive(Debug, Serialize)]
pub(crate) struct SceneEntity<'a> {
    pub timestamp: Time,
    pub frame_id: &'a str,
    pub id: &'a str,
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub metadata: Vec<Unused>,
    pub arrows: Vec<Unused>,
    pub cubes: Vec<Unused>,
    pub spheres: Vec<SpherePrimitive>,
    pub cylinders: Vec<Unused>,
    pub lines: Vec<LinePrimitive>,
    pub triangles: Vec<Unused>,
    pub texts: Vec<Unused>,
    pub models: Vec<Unused>,
}

#[derive(Debug, Serialize)]
pub(crate) struct SceneUpdate<'a> {
    pub deletions: Vec<Unused>,
    pub entities: Vec<SceneEntity<'a>>,
}

#[derive(Debug, Serialize)]
pub(crate) struct JointState<'a> {
    pub name: &'a [String],
    pub position: &'a [f64],
}
