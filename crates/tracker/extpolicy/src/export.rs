//! A project tracker as an ONNX model a deployment stack loads (`gentrack tracker export`): the
//! actor's normaliser and layers as the graph [`crate::import`] reads, opset 13, batch 1.
//!
//! - **holosoma layout** (154): inputs `obs [1, 154]` and `time_step [1, 1]`, output
//!   `actions [1, 29]`, and the metadata holosoma-inference reads (every value JSON: `dof_names`,
//!   `kp`, `kd`, `action_scale`, `robot_urdf`). With a clip, its reference is baked in as the
//!   released files do: constant tables at 50 Hz indexed by `time_step` (cast, clamped to the
//!   clip) behind the outputs `joint_pos`, `joint_vel` (29 each), `ref_pos_xyz` and
//!   `ref_quat_xyzw` (the torso's world pose, quaternion x, y, z, w), so `sim2sim` and
//!   holosoma-inference run it on that clip with no motion file.
//! - **own layouts** (361, or 364 with the pelvis velocity): input `obs [1, 361]` (`[1, 364]`), output `actions [1, 29]`, with BeyondMimic-style
//!   metadata (comma-separated: `joint_names` in order, `joint_stiffness`, `joint_damping`,
//!   `action_scale`, `default_joint_pos`, `anchor_body_name`, `body_names`, `observation_names`
//!   and `observation_sizes`).
//!
//! Both carry the checkpoint's layout and provenance (`gentrack_layout`, `gentrack_provenance`)
//! and the normaliser's sample count, so an import of the file continues where it left off.

use std::path::Path;

use gentrack_policy::{Checkpoint, STD_EPS};
use gentrack_robot::constants::{ANCHOR_BODY, BODY_NAMES, JOINTS, NUM_JOINTS, TRACKED_BODIES};
use gentrack_robot::{Kinematics, Model};
use gentrack_tracking::{ActionMode, ActorLayout, Reference, TrackerLayout};
use tract_onnx::pb;

use crate::import::COUNT_KEY;
use crate::onnx::{self, IR_VERSION, OPSET};
use crate::{POLICY_HZ, PolicyError};

/// What to bake into an exported graph besides the policy.
#[derive(Debug, Clone, Default)]
pub struct ExportOptions<'a> {
    /// A reference (id, clip) baked in as the graph's own (holosoma layout only).
    pub clip: Option<(&'a str, &'a gentrack_motion::Clip)>,
    /// The robot description holosoma-inference builds its kinematics from (`robot_urdf`).
    pub robot_urdf: Option<String>,
}

/// What an export wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Exported {
    pub path: std::path::PathBuf,
    pub actor_layout: ActorLayout,
    pub bytes: usize,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    /// Frames of the baked reference (0 without one).
    pub reference_frames: usize,
}

fn json(v: &impl serde::Serialize) -> String {
    serde_json::to_string(v).expect("metadata serialises")
}

fn csv(values: impl IntoIterator<Item = String>) -> String {
    values.into_iter().collect::<Vec<_>>().join(",")
}

/// Writes `checkpoint` (a tracker in `layout`) to `out` as ONNX, atomically. Only default-pose
/// offsets are exported: the graph's actions are what holosoma-inference turns into targets.
pub fn export(
    checkpoint: &Checkpoint,
    layout: TrackerLayout,
    options: &ExportOptions,
    model: &Model,
    out: &Path,
) -> Result<Exported, PolicyError> {
    let refuse = |reason: String| PolicyError::Write {
        path: out.to_owned(),
        reason,
    };
    if layout.action != ActionMode::DefaultOffset {
        return Err(refuse(format!(
            "the tracker's actions are {} (`{}`); an exported graph's are offsets from the default pose, which a deployment would misread",
            layout.action.name(),
            layout.name()
        )));
    }
    let actor_layout = layout.actor;
    let policy = &checkpoint.policy;
    let width = policy.config.actor_obs;
    if width != actor_layout.actor_obs() {
        return Err(refuse(format!(
            "the actor reads {width} numbers, the {} layout {}",
            actor_layout.name(),
            actor_layout.actor_obs()
        )));
    }
    if options.clip.is_some() && actor_layout != ActorLayout::Holosoma {
        return Err(refuse(format!(
            "a clip is baked only into the holosoma layout, whose command is the current frame; the {} layout's command is the deployment's to build",
            actor_layout.name()
        )));
    }
    let mut nodes: Vec<pb::NodeProto> = Vec::new();
    let mut initializers: Vec<pb::TensorProto> = Vec::new();
    let norm = &policy.actor_norm;
    initializers.push(onnx::float_tensor(
        "normalizer.mean",
        &[1, width],
        &norm.mean.iter().map(|&m| m as f32).collect::<Vec<_>>(),
    ));
    initializers.push(onnx::float_tensor(
        "normalizer.denominator",
        &[1, width],
        &norm
            .var
            .iter()
            .map(|&v| (v.sqrt() + STD_EPS) as f32)
            .collect::<Vec<_>>(),
    ));
    nodes.push(onnx::node(
        "Sub",
        "/normalizer/Sub",
        &["obs", "normalizer.mean"],
        &["/normalizer/Sub_output"],
        vec![],
    ));
    nodes.push(onnx::node(
        "Div",
        "/normalizer/Div",
        &["/normalizer/Sub_output", "normalizer.denominator"],
        &["/normalizer/Div_output"],
        vec![],
    ));
    let layers = policy.actor_layers()?;
    let mut input = "/normalizer/Div_output".to_owned();
    for (k, layer) in layers.iter().enumerate() {
        let (w, b) = (format!("actor.{k}.weight"), format!("actor.{k}.bias"));
        initializers.push(onnx::float_tensor(
            &w,
            &[layer.outputs, layer.inputs],
            &layer.weight,
        ));
        initializers.push(onnx::float_tensor(&b, &[layer.outputs], &layer.bias));
        let last = k + 1 == layers.len();
        let output = if last {
            "actions".to_owned()
        } else {
            format!("/actor/{k}/Gemm_output")
        };
        nodes.push(onnx::node(
            "Gemm",
            &format!("/actor/{k}/Gemm"),
            &[&input, &w, &b],
            &[&output],
            vec![
                onnx::attr_float("alpha", 1.0),
                onnx::attr_float("beta", 1.0),
                onnx::attr_int("transB", 1),
            ],
        ));
        input = output;
        if !last {
            let elu = format!("/actor/{k}/Elu_output");
            nodes.push(onnx::node(
                "Elu",
                &format!("/actor/{k}/Elu"),
                &[&input],
                &[&elu],
                vec![onnx::attr_float("alpha", 1.0)],
            ));
            input = elu;
        }
    }

    let mut inputs = vec![onnx::value_info("obs", &[1, width])];
    let mut outputs = vec![onnx::value_info("actions", &[1, NUM_JOINTS])];
    let mut reference_frames = 0;
    if actor_layout == ActorLayout::Holosoma {
        inputs.push(onnx::value_info("time_step", &[1, 1]));
        if let Some((id, clip)) = options.clip {
            let kin = Kinematics::new(model);
            let r = Reference::new(id, clip, POLICY_HZ, &kin);
            reference_frames = r.frames();
            bake(&r, &mut nodes, &mut outputs);
        }
    }

    let mut metadata: Vec<(String, String)> = Vec::new();
    let names: Vec<&str> = JOINTS.iter().map(|j| j.name).collect();
    let kp: Vec<f64> = JOINTS.iter().map(|j| j.motor.kp()).collect();
    let kd: Vec<f64> = JOINTS.iter().map(|j| j.motor.kd()).collect();
    let scale: Vec<f64> = JOINTS.iter().map(|j| j.motor.action_scale()).collect();
    let default: Vec<f64> = JOINTS.iter().map(|j| j.default).collect();
    match actor_layout {
        ActorLayout::Holosoma => {
            metadata.push(("dof_names".into(), json(&names)));
            metadata.push(("kp".into(), json(&kp)));
            metadata.push(("kd".into(), json(&kd)));
            metadata.push(("action_scale".into(), json(&scale)));
            if let Some(urdf) = &options.robot_urdf {
                metadata.push(("robot_urdf".into(), json(urdf)));
            }
        }
        ActorLayout::Lookahead | ActorLayout::LookaheadLinVel => {
            let f = |v: &[f64]| csv(v.iter().map(|x| format!("{x:.9}")));
            let terms = actor_layout.terms();
            metadata.push(("joint_names".into(), names.join(",")));
            metadata.push(("joint_stiffness".into(), f(&kp)));
            metadata.push(("joint_damping".into(), f(&kd)));
            metadata.push(("action_scale".into(), f(&scale)));
            metadata.push(("default_joint_pos".into(), f(&default)));
            metadata.push((
                "anchor_body_name".into(),
                BODY_NAMES[ANCHOR_BODY].to_owned(),
            ));
            metadata.push((
                "body_names".into(),
                TRACKED_BODIES.map(|b| BODY_NAMES[b]).join(","),
            ));
            metadata.push((
                "observation_names".into(),
                csv(terms.iter().map(|(n, _)| n.clone())),
            ));
            metadata.push((
                "observation_sizes".into(),
                csv(terms.iter().map(|(_, k)| k.to_string())),
            ));
            metadata.push(("command_names".into(), "motion".into()));
        }
    }
    metadata.push(("gentrack_layout".into(), json(&checkpoint.layout)));
    metadata.push(("gentrack_provenance".into(), json(&checkpoint.provenance)));
    metadata.push((COUNT_KEY.into(), json(&norm.count)));

    let input_names = inputs.iter().map(|i| i.name.clone()).collect();
    let output_names = outputs.iter().map(|o| o.name.clone()).collect();
    let proto = pb::ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "gentrack".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        graph: Some(pb::GraphProto {
            name: format!("gentrack tracker ({})", actor_layout.name()),
            node: nodes,
            initializer: initializers,
            input: inputs,
            output: outputs,
            ..Default::default()
        }),
        metadata_props: metadata
            .into_iter()
            .map(|(key, value)| pb::StringStringEntryProto { key, value })
            .collect(),
        ..Default::default()
    };
    let bytes = onnx::encode(&proto);
    gentrack_atomic::write_bytes(out, &bytes).map_err(|e| refuse(e.to_string()))?;
    Ok(Exported {
        path: out.to_owned(),
        actor_layout,
        bytes: bytes.len(),
        inputs: input_names,
        outputs: output_names,
        reference_frames,
    })
}

/// The reference's tables behind `time_step` (cast to an index, clamped to the clip), as the
/// released holosoma files carry theirs.
fn bake(r: &Reference, nodes: &mut Vec<pb::NodeProto>, outputs: &mut Vec<pb::ValueInfoProto>) {
    let frames = r.frames();
    let mut const_node = |name: &str, t: pb::TensorProto| {
        nodes.push(onnx::node(
            "Constant",
            &format!("/{name}/Constant"),
            &[],
            &[name],
            vec![onnx::attr_tensor("value", t)],
        ));
    };
    const_node("time_step.axes", onnx::int_tensor("", &[1], &[1]));
    const_node("time_step.first", onnx::int_tensor("", &[], &[0]));
    const_node(
        "time_step.last",
        onnx::int_tensor("", &[], &[frames as i64 - 1]),
    );
    let anchor = |t: usize| *r.pose(t, ANCHOR_BODY);
    let tables: [(&str, usize, Vec<f32>); 4] = [
        (
            "joint_pos",
            NUM_JOINTS,
            r.clip.joints.iter().flatten().map(|&v| v as f32).collect(),
        ),
        (
            "joint_vel",
            NUM_JOINTS,
            r.qd.iter().flatten().map(|&v| v as f32).collect(),
        ),
        (
            "ref_pos_xyz",
            3,
            (0..frames)
                .flat_map(|t| {
                    let p = anchor(t).translation.vector;
                    [p.x, p.y, p.z].map(|v| v as f32)
                })
                .collect(),
        ),
        (
            "ref_quat_xyzw",
            4,
            (0..frames)
                .flat_map(|t| {
                    let q = anchor(t).rotation;
                    [q.i, q.j, q.k, q.w].map(|v| v as f32)
                })
                .collect(),
        ),
    ];
    for (name, width, values) in &tables {
        const_node(
            &format!("{name}.table"),
            onnx::float_tensor("", &[frames, *width], values),
        );
    }
    nodes.push(onnx::node(
        "Cast",
        "/time_step/Cast",
        &["time_step"],
        &["/time_step/Cast_output"],
        vec![onnx::attr_int("to", onnx::DataType::Int64 as i64)],
    ));
    nodes.push(onnx::node(
        "Squeeze",
        "/time_step/Squeeze",
        &["/time_step/Cast_output", "time_step.axes"],
        &["/time_step/Squeeze_output"],
        vec![],
    ));
    nodes.push(onnx::node(
        "Clip",
        "/time_step/Clip",
        &[
            "/time_step/Squeeze_output",
            "time_step.first",
            "time_step.last",
        ],
        &["/time_step/Clip_output"],
        vec![],
    ));
    for (name, width, _) in &tables {
        nodes.push(onnx::node(
            "Gather",
            &format!("/{name}/Gather"),
            &[&format!("{name}.table"), "/time_step/Clip_output"],
            &[name],
            vec![onnx::attr_int("axis", 0)],
        ));
        outputs.push(onnx::value_info(name, &[1, *width]));
    }
}
