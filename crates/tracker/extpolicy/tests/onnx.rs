//! ONNX in and out, against the registry's released policies: the imported checkpoint acts as
//! the ONNX file does on observations of a real rollout, exports round-trip, tract and `sim2sim`
//! run the exported files, and graphs of another kind are refused by the node.

use gentrack_extpolicy::export::{ExportOptions, export};
use gentrack_extpolicy::import::{ImportOptions, import, import_released};
use gentrack_extpolicy::{
    DANCE_MEMBER, ExternalPolicy, FASTSAC_DANCE_MEMBER, OBS_DIM, PACKAGE, observation, sim2sim,
};
use gentrack_policy::ActorCritic;
use gentrack_robot::constants::{ANCHOR_BODY, NUM_JOINTS};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::{Engine, SimConfig};
use gentrack_sim_rapier::RapierEngine;
use gentrack_tracking::{ActionMode, ActorLayout, TrackerLayout};
use prost::Message;
use tract_onnx::pb;
use tract_onnx::prelude::*;

fn model() -> Model {
    Model::load_g1().expect("G1 model (run deploy/setup.sh)")
}

/// Observations of the released policy dancing its own clip in rapier from frame 0, one per
/// control step: what the imported checkpoint must answer as the ONNX file does.
fn recorded_observations(policy: &ExternalPolicy, steps: usize) -> Vec<[f32; OBS_DIM]> {
    let model = model();
    let kin = Kinematics::new(&model);
    let mut engine = RapierEngine::new(&model, SimConfig::default()).unwrap();
    let (start, _) = sim2sim::start_state(&kin, &model, &policy.reference);
    engine.reset(0, &start);
    let mut last = [0.0f32; NUM_JOINTS];
    let mut out = Vec::with_capacity(steps);
    for t in 0..steps {
        let state = engine.robot_state(0);
        let torso = engine.body_states(0)[ANCHOR_BODY].pose.rotation;
        let obs = observation(&state, &torso, &last, &policy.reference, t);
        let action = policy.act(&obs, t).unwrap();
        engine.set_targets(0, &policy.targets(&action));
        engine.step();
        last = action;
        out.push(obs);
    }
    out
}

fn worst_difference(
    a: &ActorCritic,
    run: impl Fn(&[f32; OBS_DIM]) -> Vec<f32>,
    obs: &[[f32; OBS_DIM]],
) -> f64 {
    obs.iter()
        .map(|o| {
            let x = a.act_mean(o).unwrap();
            let y = run(o);
            assert_eq!(x.len(), y.len());
            x.iter()
                .zip(&y)
                .map(|(p, q)| (p - q).abs() as f64)
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_imported_policy_acts_as_the_onnx_file_on_a_recorded_rollout() {
    let released = ExternalPolicy::load_dance().unwrap();
    let imported = import_released(DANCE_MEMBER, &ImportOptions::default()).unwrap();
    assert_eq!(imported.actor_layout, ActorLayout::Holosoma);
    let p = &imported.checkpoint.policy;
    assert_eq!(p.config.actor_obs, 154);
    assert_eq!(p.config.hidden, vec![512, 256, 128]);
    let std = p.std().unwrap();
    assert!(std.iter().all(|s| (s - 0.1).abs() < 1e-6), "{std:?}");
    // The normaliser saw the released run's samples: 30,000 iterations of 4,096 robots x 24 steps.
    assert_eq!(p.actor_norm.count, 30_000.0 * 4096.0 * 24.0);
    let prov = &imported.checkpoint.provenance;
    assert_eq!(prov["package"], PACKAGE);
    assert_eq!(prov["package_version"], "0.1.3");
    assert_eq!(
        prov["wheel_sha256"],
        "3c11fd4595bc82921d4c44f77357667828761548c1ce74782ea77937b2ab0ef7"
    );
    assert_eq!(prov["onnx_sha256"].len(), 64);
    assert_eq!(prov["graph_sha256"].len(), 64);
    assert!(prov["onnx_experiment_config"].contains("WholeBodyTracking"));

    let obs = recorded_observations(&released, 1200);
    // The rollout moves: its observations are not one point repeated.
    assert!(obs.windows(2).filter(|w| w[0] != w[1]).count() > 1000);
    let worst = worst_difference(p, |o| released.act(o, 0).unwrap().to_vec(), &obs);
    assert!(worst < 1e-5, "worst action difference {worst}");

    // Saved and loaded as any tracker checkpoint, in its layout.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("released.safetensors");
    imported.save(&path).unwrap();
    let (back, layout) = gentrack_tracking::load_tracker(&path).unwrap();
    assert_eq!(layout, ActorLayout::Holosoma.into());
    assert_eq!(
        back.policy.act_mean(&obs[500]).unwrap(),
        p.act_mean(&obs[500]).unwrap()
    );
    assert_eq!(back.provenance["onnx_sha256"], prov["onnx_sha256"]);
}

fn released_proto() -> (std::path::PathBuf, pb::ModelProto) {
    let cache = gentrack_assets::AssetCache::locate().unwrap();
    let path = cache.file(PACKAGE, DANCE_MEMBER).unwrap();
    let model = pb::ModelProto::decode(std::fs::read(&path).unwrap().as_slice()).unwrap();
    (path, model)
}

fn import_err(dir: &std::path::Path, name: &str, model: &pb::ModelProto) -> String {
    let path = dir.join(name);
    std::fs::write(&path, model.encode_to_vec()).unwrap();
    let err = import(&path, &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains(name), "the error names the file: {err}");
    err
}

#[test]
fn foreign_and_malformed_graphs_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    // FastSAC's actor is a LayerNorm/SiLU/tanh network, not the rsl_rl MLP the importer reads.
    let cache = gentrack_assets::AssetCache::locate().unwrap();
    let fastsac = cache.file(PACKAGE, FASTSAC_DANCE_MEMBER).unwrap();
    let err = import(&fastsac, &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("fastsac_g1_29dof_dancing.onnx")
            && err.contains("/_wrapped_actor/actor/actor/Slice")
            && err.contains("expected Gemm"),
        "{err}"
    );

    let (path, released) = released_proto();
    // Truncated bytes are no ONNX model.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.onnx");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let err = import(&cut, &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("cut.onnx") && err.contains("not an ONNX model"),
        "{err}"
    );

    // An observation of another width fits no layout.
    let mut wide = released.clone();
    let graph = wide.graph.as_mut().unwrap();
    graph.input[0] = float_input("obs", &[1, 150]);
    let err = import_err(dir.path(), "wide.onnx", &wide);
    assert!(err.contains("input `obs`") && err.contains("150"), "{err}");

    // A second layer of another shape is refused at its node.
    let mut narrow = released.clone();
    let graph = narrow.graph.as_mut().unwrap();
    let w = graph
        .initializer
        .iter_mut()
        .find(|t| t.name.ends_with("module.2.weight"))
        .unwrap();
    w.dims = vec![512, 256];
    let err = import_err(dir.path(), "narrow.onnx", &narrow);
    assert!(
        err.contains("/_wrapped_actor/actor/actor_module/module/module.2/Gemm")
            && err.contains("expected (outputs, 512)"),
        "{err}"
    );

    // Another activation.
    let mut relu = released.clone();
    let graph = relu.graph.as_mut().unwrap();
    graph
        .node
        .iter_mut()
        .find(|n| n.op_type == "Elu")
        .unwrap()
        .op_type = "Relu".into();
    let err = import_err(dir.path(), "relu.onnx", &relu);
    assert!(
        err.contains("(Relu)") && err.contains("expected Elu"),
        "{err}"
    );

    // Gains of another robot.
    let mut gains = released.clone();
    let kp = gains
        .metadata_props
        .iter_mut()
        .find(|p| p.key == "kp")
        .unwrap();
    kp.value = kp.value.replacen("40.179238471", "50.0", 1);
    let err = import_err(dir.path(), "gains.onnx", &gains);
    assert!(
        err.contains("metadata `kp`") && err.contains("left_hip_pitch_joint"),
        "{err}"
    );
}

/// A float input of fixed dimensions, as a graph declares it.
fn float_input(name: &str, dims: &[i64]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: Some(pb::TensorShapeProto {
                    dim: dims
                        .iter()
                        .map(|&d| Dimension {
                            value: Some(Value::DimValue(d)),
                            ..Default::default()
                        })
                        .collect(),
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

#[test]
fn exports_round_trip_and_run_in_tract_and_sim2sim() {
    let model = model();
    let kin = Kinematics::new(&model);
    let dir = tempfile::tempdir().unwrap();
    let released = ExternalPolicy::load_dance().unwrap();
    let imported = import_released(DANCE_MEMBER, &ImportOptions::default()).unwrap();
    let obs = recorded_observations(&released, 1000);

    // The holosoma layout with the dance baked in: what holosoma-inference and sim2sim load.
    let clip = sim2sim::reference_clip(&kin, &released.reference);
    let urdf = std::fs::read_to_string(&model.source).unwrap();
    let path = dir.path().join("released-dance.onnx");
    let exported = export(
        &imported.checkpoint,
        ActorLayout::Holosoma.into(),
        &ExportOptions {
            clip: Some(("holosoma-inference/dance", &clip)),
            robot_urdf: Some(urdf),
        },
        &model,
        &path,
    )
    .unwrap();
    assert_eq!(exported.inputs, ["obs", "time_step"]);
    assert_eq!(
        exported.outputs,
        [
            "actions",
            "joint_pos",
            "joint_vel",
            "ref_pos_xyz",
            "ref_quat_xyzw"
        ]
    );
    assert_eq!(exported.reference_frames, released.reference.frames());
    // Every metadata value is JSON, as holosoma-inference parses them.
    let proto = pb::ModelProto::decode(std::fs::read(&path).unwrap().as_slice()).unwrap();
    for p in &proto.metadata_props {
        serde_json::from_str::<serde_json::Value>(&p.value)
            .unwrap_or_else(|e| panic!("metadata `{}` is not JSON: {e}", p.key));
    }
    for key in ["dof_names", "kp", "kd", "action_scale", "robot_urdf"] {
        assert!(proto.metadata_props.iter().any(|p| p.key == key), "{key}");
    }

    // Export then import: the same actions.
    let again = import(&path, &ImportOptions::default()).unwrap();
    assert_eq!(again.actor_layout, ActorLayout::Holosoma);
    assert_eq!(
        again.checkpoint.policy.actor_norm.count,
        imported.checkpoint.policy.actor_norm.count
    );
    let worst = worst_difference(
        &imported.checkpoint.policy,
        |o| again.checkpoint.policy.act_mean(o).unwrap(),
        &obs,
    );
    assert!(worst < 1e-6, "export -> import moved an action by {worst}");

    // tract runs the exported file, and its baked reference is the clip's.
    let exported_policy =
        ExternalPolicy::load(&path, gentrack_extpolicy::ActionScale::Effort).unwrap();
    let worst = worst_difference(
        &imported.checkpoint.policy,
        |o| exported_policy.act(o, 0).unwrap().to_vec(),
        &obs,
    );
    assert!(worst < 1e-5, "tract on the export differs by {worst}");
    let (a, b) = (&exported_policy.reference, &released.reference);
    assert_eq!(a.frames(), b.frames());
    for t in [0, 1000, b.frames() - 1] {
        for j in 0..NUM_JOINTS {
            assert!((a.joint_pos[t][j] - b.joint_pos[t][j]).abs() < 1e-5);
        }
        assert!((a.torso_pos[t] - b.torso_pos[t]).norm() < 1e-4, "frame {t}");
        assert!(a.torso_rot[t].angle_to(&b.torso_rot[t]) < 1e-4, "frame {t}");
    }

    // sim2sim runs the export exactly as it runs holosoma's file: both dance 4 s without a fall,
    // and track alike.
    let run = |p: &ExternalPolicy| {
        let mut engine = RapierEngine::new(&model, SimConfig::default()).unwrap();
        sim2sim::run(&mut engine, p, &model, Some(201), &mut |_| {}).unwrap()
    };
    let (ours, theirs) = (run(&exported_policy), run(&released));
    assert!(ours.fell_at_s.is_none() && theirs.fell_at_s.is_none());
    assert!(
        (ours.mpjpe_mm - theirs.mpjpe_mm).abs() < 5.0,
        "{} vs {} mm",
        ours.mpjpe_mm,
        theirs.mpjpe_mm
    );

    // The own layout: BeyondMimic-style metadata, one input, round trip and tract alike.
    let fresh = ActorCritic::new(
        ActorLayout::Lookahead.spec_net(),
        &gentrack_policy::candle_device(),
        3,
    )
    .unwrap();
    let own = gentrack_policy::Checkpoint {
        policy: fresh,
        layout: ActorLayout::Lookahead.layout(),
        provenance: Default::default(),
    };
    let path = dir.path().join("own.onnx");
    let exported = export(
        &own,
        ActorLayout::Lookahead.into(),
        &ExportOptions::default(),
        &model,
        &path,
    )
    .unwrap();
    assert_eq!(exported.inputs, ["obs"]);
    let proto = pb::ModelProto::decode(std::fs::read(&path).unwrap().as_slice()).unwrap();
    let meta = |k: &str| {
        proto
            .metadata_props
            .iter()
            .find(|p| p.key == k)
            .map(|p| p.value.clone())
            .unwrap_or_else(|| panic!("metadata `{k}`"))
    };
    assert!(meta("joint_names").starts_with("left_hip_pitch_joint,left_hip_roll_joint"));
    assert_eq!(meta("anchor_body_name"), "torso_link");
    let sizes: usize = meta("observation_sizes")
        .split(',')
        .map(|s| s.parse::<usize>().unwrap())
        .sum();
    assert_eq!(sizes, 361);
    let again = import(&path, &ImportOptions::default()).unwrap();
    assert_eq!(again.actor_layout, ActorLayout::Lookahead);
    let plan = tract_onnx::onnx()
        .model_for_path(&path)
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let mut noise = gentrack_policy::Noise::new(9);
    for _ in 0..50 {
        let o: Vec<f32> = (0..361).map(|_| noise.normal() as f32).collect();
        let want = own.policy.act_mean(&o).unwrap();
        let back = again.checkpoint.policy.act_mean(&o).unwrap();
        let t = Tensor::from_shape(&[1, 361], &o).unwrap();
        let out = plan.run(tvec![t.into()]).unwrap();
        let tract: Vec<f32> = out[0]
            .try_as_plain_ram()
            .unwrap()
            .as_slice::<f32>()
            .unwrap()
            .to_vec();
        for k in 0..NUM_JOINTS {
            assert!(
                (want[k] - back[k]).abs() < 1e-6,
                "{} vs {}",
                want[k],
                back[k]
            );
            assert!(
                (want[k] - tract[k]).abs() < 1e-5,
                "{} vs {}",
                want[k],
                tract[k]
            );
        }
    }
    // A clip cannot be baked into the own layout's graph.
    let err = export(
        &own,
        ActorLayout::Lookahead.into(),
        &ExportOptions {
            clip: Some(("dance", &clip)),
            robot_urdf: None,
        },
        &model,
        &dir.path().join("x.onnx"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("x.onnx") && err.contains("holosoma layout"),
        "{err}"
    );
    // Nor a tracker whose actions are residuals to the reference.
    let err = export(
        &own,
        TrackerLayout {
            actor: ActorLayout::Lookahead,
            action: ActionMode::ReferenceResidual,
        },
        &ExportOptions::default(),
        &model,
        &dir.path().join("r.onnx"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("r.onnx") && err.contains("reference-residual"),
        "{err}"
    );
    assert!(!dir.path().join("r.onnx").exists());
}
