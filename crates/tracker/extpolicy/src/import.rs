//! An ONNX tracking policy as a project tracker checkpoint (`gentrack tracker import`), so that a
//! released policy is evaluated, judges and post-trains like one of ours.
//!
//! The importer reads exactly the graph an rsl_rl-style MLP actor exports to, and refuses
//! anything else naming the node and what it expected there:
//!
//! ```text
//! obs [1, N] -> Sub(mean) -> Div(std + eps) -> Gemm -> Elu -> ... -> Gemm -> actions [1, 29]
//! ```
//!
//! `N` picks the actor layout (154: holosoma's, 361 or 364: the project's own, see
//! `gentrack_tracking::layout`); every `Gemm` has `transB = 1`, `alpha = beta = 1`; every `Elu`
//! `alpha = 1`. The normaliser becomes the checkpoint's actor normaliser (`var = (d - eps)^2` for
//! the denominator `d`, the project's `eps` being rsl_rl's), with the sample count of the run
//! that made it (from the metadata where it says, so post-training moves it as little as the
//! original run would have), the layers the actor's. The metadata must name the canonical joint
//! order and the robot's gains. The critic is fresh (seeded), and the action standard deviation
//! small ([`ImportOptions::init_std`]), so that post-training neither starts from a random
//! value function nor undoes the policy with wide exploration.

use std::collections::BTreeMap;
use std::path::Path;

use gentrack_policy::{ActorCritic, Checkpoint, Dense, NetConfig, STD_EPS};
use gentrack_robot::constants::{JOINTS, NUM_JOINTS};
use gentrack_tracking::{ActorLayout, CRITIC_OBS};
use tract_onnx::pb;

use crate::PolicyError;
use crate::onnx::{self, DataType};

/// The action standard deviation an imported policy starts post-training with: a tenth of the
/// SPEC's initial 1.0 (about 0.04-0.05 rad on most joints), where a released PPO policy ends its
/// own training (rsl_rl's std decays from 1.0 over a run), so exploration does not throw the
/// robot off the references it already tracks.
pub const INIT_STD: f64 = 0.1;

/// Samples a normaliser is taken to have seen when the file does not say: a run of the released
/// policies' size is far beyond it, and post-training's own samples move it by under a percent.
pub const DEFAULT_NORMALIZER_COUNT: f64 = 1e8;

/// Metadata key of the exporter's normaliser sample count.
pub const COUNT_KEY: &str = "gentrack_normalizer_count";

#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// The action standard deviation of the imported policy.
    pub init_std: f64,
    /// Seed of the fresh critic.
    pub seed: u64,
    /// Where the file came from (package, version, wheel sha256...), kept in the provenance.
    pub origin: BTreeMap<String, String>,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            init_std: INIT_STD,
            seed: 0,
            origin: BTreeMap::new(),
        }
    }
}

/// An imported policy.
#[derive(Debug)]
pub struct Imported {
    pub checkpoint: Checkpoint,
    pub actor_layout: ActorLayout,
}

impl Imported {
    /// Writes the checkpoint atomically.
    pub fn save(&self, path: &Path) -> Result<(), PolicyError> {
        Ok(self.checkpoint.save(path)?)
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Reads the ONNX policy at `path` (see the module docs).
pub fn import(path: &Path, options: &ImportOptions) -> Result<Imported, PolicyError> {
    let bytes = std::fs::read(path).map_err(|e| PolicyError::Load {
        path: path.to_owned(),
        reason: e.to_string(),
    })?;
    let model = onnx::decode(path, &bytes)?;
    let graph_err = |at: &str, reason: String| PolicyError::Graph {
        path: path.to_owned(),
        at: at.to_owned(),
        reason,
    };
    let graph = model
        .graph
        .as_ref()
        .ok_or_else(|| graph_err("graph", "the model has no graph".into()))?;
    let reader = GraphReader::new(graph, &graph_err);

    let obs = graph
        .input
        .iter()
        .find(|i| i.name == "obs")
        .ok_or_else(|| {
            graph_err(
                "inputs",
                format!(
                    "no input `obs` (inputs: {:?})",
                    graph.input.iter().map(|i| &i.name).collect::<Vec<_>>()
                ),
            )
        })?;
    let width = *onnx::dims_of(obs).last().unwrap_or(&0);
    let actor_layout = ActorLayout::ALL
        .into_iter()
        .find(|l| l.actor_obs() == width)
        .ok_or_else(|| {
            graph_err(
                "input `obs`",
                format!(
                    "{width} numbers wide: expected one of {}",
                    ActorLayout::ALL
                        .map(|l| format!("{} ({})", l.actor_obs(), l.name()))
                        .join(", ")
                ),
            )
        })?;

    // The normaliser.
    let sub = reader.consumer("obs", "Sub", "the observation normaliser's mean")?;
    let mean = reader.vector(sub, 1, width, "the normaliser's mean")?;
    let div = reader.consumer(&sub.output[0], "Div", "the normaliser's scale")?;
    let denom = reader.vector(div, 1, width, "the normaliser's denominator")?;
    if let Some((k, d)) = denom
        .iter()
        .enumerate()
        .find(|(_, d)| !(**d as f64 > STD_EPS && d.is_finite()))
    {
        return Err(graph_err(
            &format!("node `{}` (Div)", div.name),
            format!(
                "denominator {d} of observation {k}: expected a standard deviation plus {STD_EPS}"
            ),
        ));
    }

    // The layers.
    let mut layers: Vec<Dense> = Vec::new();
    let mut tensor = div.output[0].clone();
    loop {
        let gemm = reader.consumer(&tensor, "Gemm", "a linear layer")?;
        let at = format!("node `{}` (Gemm)", gemm.name);
        for (name, want) in [("transB", 1), ("transA", 0)] {
            let got = onnx::attribute(gemm, name).map_or(0, |a| a.i);
            if got != want {
                return Err(graph_err(&at, format!("{name} = {got}, expected {want}")));
            }
        }
        for name in ["alpha", "beta"] {
            let got = onnx::attribute(gemm, name).map_or(1.0, |a| a.f);
            if got != 1.0 {
                return Err(graph_err(&at, format!("{name} = {got}, expected 1")));
            }
        }
        let inputs = layers.last().map_or(width, |l| l.outputs);
        let (weight, dims) = reader.constant(gemm, 1, "the layer's weight")?;
        if dims.len() != 2 || dims[1] != inputs {
            return Err(graph_err(
                &at,
                format!("weight of shape {dims:?}: expected (outputs, {inputs})"),
            ));
        }
        let bias = reader.vector(gemm, 2, dims[0], "the layer's bias")?;
        layers.push(Dense {
            inputs,
            outputs: dims[0],
            weight,
            bias,
        });
        let out = &gemm.output[0];
        if out == "actions" {
            break;
        }
        let elu = reader.consumer(out, "Elu", "the ELU between layers")?;
        let alpha = onnx::attribute(elu, "alpha").map_or(1.0, |a| a.f);
        if alpha != 1.0 {
            return Err(graph_err(
                &format!("node `{}` (Elu)", elu.name),
                format!("alpha = {alpha}, expected 1"),
            ));
        }
        tensor = elu.output[0].clone();
    }
    let last = layers.last().expect("one layer at least");
    if last.outputs != NUM_JOINTS {
        return Err(graph_err(
            "output `actions`",
            format!("{} actions: expected {NUM_JOINTS}", last.outputs),
        ));
    }
    if layers.len() < 2 {
        return Err(graph_err(
            "output `actions`",
            "one linear layer: expected an MLP with hidden layers".into(),
        ));
    }

    check_robot(&model, &graph_err)?;

    let net = NetConfig {
        actor_obs: width,
        critic_obs: CRITIC_OBS,
        actions: NUM_JOINTS,
        hidden: layers[..layers.len() - 1]
            .iter()
            .map(|l| l.outputs)
            .collect(),
        init_std: options.init_std,
    };
    let mut policy = ActorCritic::new(net, &gentrack_policy::candle_device(), options.seed)?;
    policy.set_actor_layers(&layers)?;
    policy.actor_norm.mean = mean.iter().map(|&m| m as f64).collect();
    policy.actor_norm.var = denom
        .iter()
        .map(|&d| (d as f64 - STD_EPS).powi(2))
        .collect();
    policy.actor_norm.count = normalizer_count(&model);

    let mut provenance = options.origin.clone();
    provenance.insert("imported_from".into(), path.display().to_string());
    provenance.insert("onnx_sha256".into(), sha256_hex(&bytes));
    provenance.insert(
        "graph_sha256".into(),
        sha256_hex(&prost::Message::encode_to_vec(graph)),
    );
    provenance.insert("onnx_producer".into(), {
        let (n, v) = (&model.producer_name, &model.producer_version);
        format!("{n} {v}").trim().to_owned()
    });
    provenance.insert("init_std".into(), options.init_std.to_string());
    provenance.insert("critic_seed".into(), options.seed.to_string());
    provenance.insert(
        "normalizer_count".into(),
        policy.actor_norm.count.to_string(),
    );
    for key in ["experiment_config", "iteration", "wandb_run_path"] {
        if let Some(v) = onnx::metadata(&model, key) {
            provenance.insert(format!("onnx_{key}"), v.to_owned());
        }
    }
    Ok(Imported {
        checkpoint: Checkpoint {
            policy,
            layout: actor_layout.layout(),
            provenance,
        },
        actor_layout,
    })
}

/// Joint order and gains from the metadata (holosoma's JSON `dof_names`/`kp`/`kd`, or the
/// BeyondMimic-style comma-separated `joint_names`/`joint_stiffness`/`joint_damping` the
/// exporter writes for the own layout), held to the robot's.
fn check_robot(
    model: &pb::ModelProto,
    graph_err: &dyn Fn(&str, String) -> PolicyError,
) -> Result<(), PolicyError> {
    let read = |keys: [&str; 2]| -> Result<(String, Vec<String>), PolicyError> {
        for key in keys {
            if let Some(v) = onnx::metadata(model, key) {
                let values = match serde_json::from_str::<Vec<serde_json::Value>>(v) {
                    Ok(list) => list
                        .iter()
                        .map(|x| x.as_str().map_or_else(|| x.to_string(), str::to_owned))
                        .collect(),
                    Err(_) => v.split(',').map(|s| s.trim().to_owned()).collect(),
                };
                return Ok((key.to_owned(), values));
            }
        }
        Err(graph_err(
            &format!("metadata `{}`", keys[0]),
            format!("missing (nor `{}`)", keys[1]),
        ))
    };
    let (key, names) = read(["dof_names", "joint_names"])?;
    let canonical: Vec<&str> = JOINTS.iter().map(|j| j.name).collect();
    if names != canonical {
        return Err(graph_err(
            &format!("metadata `{key}`"),
            format!("joint order {names:?} is not the canonical G1 order {canonical:?}"),
        ));
    }
    for (keys, ours) in [
        (
            ["kp", "joint_stiffness"],
            JOINTS.map(|j| j.motor.kp()).to_vec(),
        ),
        (
            ["kd", "joint_damping"],
            JOINTS.map(|j| j.motor.kd()).to_vec(),
        ),
    ] {
        let (key, values) = read(keys)?;
        let at = format!("metadata `{key}`");
        if values.len() != NUM_JOINTS {
            return Err(graph_err(
                &at,
                format!("{} values, expected {NUM_JOINTS}", values.len()),
            ));
        }
        for (j, (v, want)) in values.iter().zip(&ours).enumerate() {
            let got: f64 = v
                .parse()
                .map_err(|_| graph_err(&at, format!("value {j} `{v}` is not a number")))?;
            if (got - want).abs() > 1e-6 * want.abs().max(1.0) {
                return Err(graph_err(
                    &at,
                    format!(
                        "{} is {got}, this robot's is {want}: a policy for other gains",
                        JOINTS[j].name
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The normaliser's sample count: the exporter's, else the training run's from holosoma's
/// experiment config (iterations x environments x steps per environment), else
/// [`DEFAULT_NORMALIZER_COUNT`].
fn normalizer_count(model: &pb::ModelProto) -> f64 {
    if let Some(c) = onnx::metadata(model, COUNT_KEY).and_then(|v| v.parse::<f64>().ok()) {
        return c;
    }
    let run = || -> Option<f64> {
        let config: serde_json::Value =
            serde_json::from_str(onnx::metadata(model, "experiment_config")?).ok()?;
        let iterations: f64 = onnx::metadata(model, "iteration")?.parse().ok()?;
        let envs = config["training"]["num_envs"].as_f64()?;
        let steps = config["algo"]["config"]["num_steps_per_env"].as_f64()?;
        Some((iterations + 1.0) * envs * steps)
    };
    run().unwrap_or(DEFAULT_NORMALIZER_COUNT)
}

/// The graph's nodes and constants, looked up by tensor name.
struct GraphReader<'a> {
    graph: &'a pb::GraphProto,
    constants: BTreeMap<&'a str, &'a pb::TensorProto>,
    err: &'a dyn Fn(&str, String) -> PolicyError,
}

impl<'a> GraphReader<'a> {
    fn new(graph: &'a pb::GraphProto, err: &'a dyn Fn(&str, String) -> PolicyError) -> Self {
        let mut constants: BTreeMap<&str, &pb::TensorProto> = graph
            .initializer
            .iter()
            .map(|t| (t.name.as_str(), t))
            .collect();
        for n in graph.node.iter().filter(|n| n.op_type == "Constant") {
            if let (Some(out), Some(t)) = (
                n.output.first(),
                onnx::attribute(n, "value").and_then(|a| a.t.as_ref()),
            ) {
                constants.insert(out.as_str(), t);
            }
        }
        GraphReader {
            graph,
            constants,
            err,
        }
    }

    /// The one node that reads `tensor`, which must be an `op` (`what` says what it is for).
    fn consumer(
        &self,
        tensor: &str,
        op: &str,
        what: &str,
    ) -> Result<&'a pb::NodeProto, PolicyError> {
        let readers: Vec<&pb::NodeProto> = self
            .graph
            .node
            .iter()
            .filter(|n| n.input.iter().any(|i| i == tensor))
            .collect();
        match readers.as_slice() {
            [n] if n.op_type == op && !n.output.is_empty() => Ok(n),
            [n] => Err((self.err)(
                &format!("node `{}` ({})", n.name, n.op_type),
                format!("reads `{tensor}`: expected {op} ({what})"),
            )),
            [] => Err((self.err)(
                &format!("tensor `{tensor}`"),
                format!("nothing reads it: expected {op} ({what})"),
            )),
            many => Err((self.err)(
                &format!("tensor `{tensor}`"),
                format!(
                    "read by {} nodes ({}): expected one {op} ({what})",
                    many.len(),
                    many.iter()
                        .map(|n| format!("`{}`", n.name))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )),
        }
    }

    /// Input `k` of `node` as a constant float tensor.
    fn constant(
        &self,
        node: &pb::NodeProto,
        k: usize,
        what: &str,
    ) -> Result<(Vec<f32>, Vec<usize>), PolicyError> {
        let at = format!("node `{}` ({})", node.name, node.op_type);
        let name = node
            .input
            .get(k)
            .ok_or_else(|| (self.err)(&at, format!("no input {k}: expected {what}")))?;
        let t = self.constants.get(name.as_str()).ok_or_else(|| {
            (self.err)(
                &at,
                format!("input `{name}` is computed, expected a constant ({what})"),
            )
        })?;
        if t.data_type != DataType::Float as i32 {
            return Err((self.err)(
                &at,
                format!("input `{name}` ({what}) is not float"),
            ));
        }
        onnx::floats(t).map_err(|reason| (self.err)(&at, reason))
    }

    /// Input `k` of `node` as a constant of `len` numbers (any shape that holds them in a row).
    fn vector(
        &self,
        node: &pb::NodeProto,
        k: usize,
        len: usize,
        what: &str,
    ) -> Result<Vec<f32>, PolicyError> {
        let (values, dims) = self.constant(node, k, what)?;
        let row = dims.iter().filter(|&&d| d != 1).count() <= 1;
        if values.len() != len || !row {
            return Err((self.err)(
                &format!("node `{}` ({})", node.name, node.op_type),
                format!("{what} has shape {dims:?}: expected {len} numbers"),
            ));
        }
        Ok(values)
    }
}

/// holosoma-inference's released PPO policy (`member` of the pinned wheel) from the asset cache,
/// with the package, version, wheel and its sha256 in the provenance.
pub fn import_released(member: &str, options: &ImportOptions) -> Result<Imported, PolicyError> {
    let cache = gentrack_assets::AssetCache::locate()?;
    let path = cache.file(crate::PACKAGE, member)?;
    let manifest = gentrack_assets::Manifest::load(&gentrack_assets::manifest_path()?)?;
    let package = manifest.require(crate::PACKAGE)?;
    let mut options = options.clone();
    for (k, v) in [
        ("package", package.name.as_str()),
        ("package_version", package.version.as_str()),
        ("wheel", package.wheel.as_str()),
        ("wheel_sha256", package.sha256.as_str()),
        ("member", member),
    ] {
        options.origin.insert(k.to_owned(), v.to_owned());
    }
    import(&path, &options)
}
