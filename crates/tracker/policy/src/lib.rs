//! The tracker's networks, in candle: actor and critic MLPs (ELU), a diagonal Gaussian policy
//! whose log standard deviation is a learned parameter, empirical observation normalisation that
//! travels with the weights, and self-describing safetensors checkpoints.
//!
//! This crate knows nothing of robots: the caller describes its observation and action layout in
//! [`Layout`], which a checkpoint stores and [`Checkpoint::load`] compares, refusing weights made
//! for another layout with a message that names the first difference.

mod checkpoint;
mod normalizer;

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{Linear, VarBuilder, VarMap};
#[cfg(test)]
use std::collections::BTreeMap;

pub use checkpoint::{Checkpoint, Layout, save_policy};
pub use gentrack_device::{Backend, candle_device, device_name, matmul_gflops};
pub use gentrack_rng::Noise;
pub use normalizer::{Normalizer, STD_EPS};

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("{path}: {reason}")]
    Checkpoint { path: String, reason: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// A training record (metrics beside a checkpoint) that cannot be read or written.
    #[error(transparent)]
    Record(#[from] gentrack_records::RecordError),
}

pub type Result<T> = std::result::Result<T, PolicyError>;

/// Network sizes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NetConfig {
    pub actor_obs: usize,
    pub critic_obs: usize,
    pub actions: usize,
    /// Hidden layer widths, shared by actor and critic (SPEC.md section 4: 512, 256, 128).
    pub hidden: Vec<usize>,
    /// Initial action standard deviation (SPEC.md section 4: 1.0).
    pub init_std: f64,
}

impl NetConfig {
    /// Multiply-accumulates of one sample through the actor and through the critic (the matrix
    /// products; biases and activations are a few per cent more).
    pub fn macs_per_sample(&self) -> (usize, usize) {
        let chain = |input: usize, output: usize| {
            let mut widths = vec![input];
            widths.extend(&self.hidden);
            widths.push(output);
            widths.windows(2).map(|w| w[0] * w[1]).sum::<usize>()
        };
        (
            chain(self.actor_obs, self.actions),
            chain(self.critic_obs, 1),
        )
    }
}

/// An ELU multilayer perceptron with a linear output.
#[derive(Debug)]
struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    fn new(input: usize, hidden: &[usize], output: usize, vb: VarBuilder) -> Result<Mlp> {
        let mut layers = Vec::new();
        let mut width = input;
        for (k, &h) in hidden.iter().enumerate() {
            layers.push(candle_nn::linear(width, h, vb.pp(format!("l{k}")))?);
            width = h;
        }
        layers.push(candle_nn::linear(width, output, vb.pp("out"))?);
        Ok(Mlp { layers })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.clone();
        let last = self.layers.len() - 1;
        for (k, l) in self.layers.iter().enumerate() {
            x = l.forward(&x)?;
            if k < last {
                x = x.elu(1.0)?;
            }
        }
        Ok(x)
    }
}

/// One linear layer's parameters, `y = x W^T + b`: what moves between this crate's networks and
/// other formats (ONNX `Gemm` with `transB = 1` holds exactly these).
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    /// `W`, row-major `(outputs, inputs)`.
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// Actor-critic with a learned log-std, and the normalisers of both observation vectors.
pub struct ActorCritic {
    pub config: NetConfig,
    varmap: VarMap,
    actor: Mlp,
    critic: Mlp,
    log_std: Var,
    pub actor_norm: Normalizer,
    pub critic_norm: Normalizer,
    device: Device,
}

impl std::fmt::Debug for ActorCritic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActorCritic")
            .field("config", &self.config)
            .field("device", &self.device)
            .finish_non_exhaustive()
    }
}

/// ln(2 pi) / 2: the Gaussian log-density's constant per dimension.
pub const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

impl ActorCritic {
    /// A fresh network with weights drawn from `seed` (PyTorch's default `Linear` init,
    /// uniform in +-1/sqrt(fan_in), which rsl_rl keeps), so that a training run is reproducible
    /// from its seed: candle's own initialisers draw from an unseeded generator.
    pub fn new(config: NetConfig, device: &Device, seed: u64) -> Result<ActorCritic> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let actor = Mlp::new(
            config.actor_obs,
            &config.hidden,
            config.actions,
            vb.pp("actor"),
        )?;
        let critic = Mlp::new(config.critic_obs, &config.hidden, 1, vb.pp("critic"))?;
        vb.get_with_hints(
            config.actions,
            "log_std",
            candle_nn::Init::Const(config.init_std.ln()),
        )?;
        // The builder registered it as a variable; keep the handle to read and train it.
        let log_std = varmap
            .data()
            .lock()
            .expect("varmap lock")
            .get("log_std")
            .cloned()
            .expect("log_std was just created in this varmap");
        let mut noise = Noise::new(seed);
        {
            let data = varmap.data().lock().expect("varmap lock");
            let mut names: Vec<&String> = data.keys().collect();
            names.sort();
            for name in names {
                if name == "log_std" {
                    continue;
                }
                let var = &data[name];
                let dims = var.dims().to_vec();
                // Weights are (out, in); a bias shares its layer's fan-in.
                let fan_in = if dims.len() == 2 {
                    dims[1]
                } else {
                    let weight = name.replace(".bias", ".weight");
                    data.get(&weight).map_or(dims[0], |w| w.dims()[1])
                };
                let bound = 1.0 / (fan_in as f64).sqrt();
                let values: Vec<f32> = (0..var.elem_count())
                    .map(|_| ((2.0 * noise.unit() - 1.0) * bound) as f32)
                    .collect();
                var.set(&Tensor::from_vec(values, dims, device)?)?;
            }
        }
        Ok(ActorCritic {
            actor_norm: Normalizer::new(config.actor_obs),
            critic_norm: Normalizer::new(config.critic_obs),
            config,
            varmap,
            actor,
            critic,
            log_std,
            device: device.clone(),
        })
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Every trainable variable.
    pub fn vars(&self) -> Vec<Var> {
        self.varmap.all_vars()
    }

    /// Every trainable variable with its checkpoint name, sorted by name (a stable order for
    /// optimiser state).
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let data = self.varmap.data().lock().expect("varmap lock");
        let mut vars: Vec<(String, Var)> =
            data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }

    pub(crate) fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// The checkpoint names of a network's layers (`actor` or `critic`), input to output; each
    /// holds `<name>.weight` and `<name>.bias`.
    pub fn layer_names(&self, net: &str) -> Vec<String> {
        (0..self.config.hidden.len())
            .map(|k| format!("{net}.l{k}"))
            .chain([format!("{net}.out")])
            .collect()
    }

    fn layers(&self, net: &str) -> Result<Vec<Dense>> {
        let data = self.varmap.data().lock().expect("varmap lock");
        self.layer_names(net)
            .iter()
            .map(|name| {
                let w = &data[&format!("{name}.weight")];
                let (outputs, inputs) = w.dims2()?;
                Ok(Dense {
                    inputs,
                    outputs,
                    weight: w.flatten_all()?.to_vec1()?,
                    bias: data[&format!("{name}.bias")].to_vec1()?,
                })
            })
            .collect()
    }

    fn set_layers(&mut self, net: &str, layers: &[Dense]) -> Result<()> {
        let names = self.layer_names(net);
        let bad = |reason: String| PolicyError::Checkpoint {
            path: format!("ActorCritic::set_layers({net})"),
            reason,
        };
        if layers.len() != names.len() {
            return Err(bad(format!(
                "{} layers for a network of {}",
                layers.len(),
                names.len()
            )));
        }
        let data = self.varmap.data().lock().expect("varmap lock");
        for (k, (name, layer)) in names.iter().zip(layers).enumerate() {
            let w = &data[&format!("{name}.weight")];
            let (outputs, inputs) = w.dims2()?;
            if (layer.outputs, layer.inputs) != (outputs, inputs)
                || layer.weight.len() != outputs * inputs
                || layer.bias.len() != outputs
            {
                return Err(bad(format!(
                    "layer {k} is {}x{} ({} weights, {} biases), the network's is {outputs}x{inputs}",
                    layer.outputs,
                    layer.inputs,
                    layer.weight.len(),
                    layer.bias.len()
                )));
            }
            w.set(&Tensor::from_vec(
                layer.weight.clone(),
                (outputs, inputs),
                &self.device,
            )?)?;
            data[&format!("{name}.bias")].set(&Tensor::from_vec(
                layer.bias.clone(),
                outputs,
                &self.device,
            )?)?;
        }
        Ok(())
    }

    /// The actor's layers, input to output (ELU between them, none after the last).
    pub fn actor_layers(&self) -> Result<Vec<Dense>> {
        self.layers("actor")
    }

    /// The critic's layers, input to output.
    pub fn critic_layers(&self) -> Result<Vec<Dense>> {
        self.layers("critic")
    }

    /// Replaces the actor's weights by `layers`, which must have the network's widths.
    pub fn set_actor_layers(&mut self, layers: &[Dense]) -> Result<()> {
        self.set_layers("actor", layers)
    }

    /// Replaces the critic's weights by `layers`, which must have the network's widths.
    pub fn set_critic_layers(&mut self, layers: &[Dense]) -> Result<()> {
        self.set_layers("critic", layers)
    }

    /// Multiplies the actor's output layer (weights and bias) by `gain`: a fresh policy's means
    /// then start near zero, the default pose, whatever the observation (Andrychowicz et al.
    /// 2021, "What matters in on-policy RL", scale 0.01).
    pub fn scale_actor_output(&mut self, gain: f32) -> Result<()> {
        let mut layers = self.actor_layers()?;
        let last = layers.last_mut().expect("an actor has an output layer");
        last.weight.iter_mut().for_each(|w| *w *= gain);
        last.bias.iter_mut().for_each(|b| *b *= gain);
        self.set_actor_layers(&layers)
    }

    /// The same policy with a critic that reads `critic_obs` inputs, the old ones first: the
    /// new inputs get zero weights in the first layer and a unit normaliser (mean 0, variance
    /// 1), so every value is what it was until training moves them. Refuses to narrow.
    pub fn with_critic_inputs(self, critic_obs: usize) -> Result<ActorCritic> {
        let old = self.config.critic_obs;
        if critic_obs < old {
            return Err(PolicyError::Checkpoint {
                path: "ActorCritic::with_critic_inputs".to_owned(),
                reason: format!("cannot narrow a critic of {old} inputs to {critic_obs}"),
            });
        }
        let config = NetConfig {
            critic_obs,
            ..self.config.clone()
        };
        let mut wider = ActorCritic::new(config, &self.device, 0)?;
        wider.set_actor_layers(&self.actor_layers()?)?;
        wider.set_log_std(&self.log_std.to_vec1::<f32>()?)?;
        let mut critic = self.critic_layers()?;
        let first = &mut critic[0];
        first.weight = first
            .weight
            .chunks(old)
            .flat_map(|row| {
                row.iter()
                    .copied()
                    .chain(std::iter::repeat_n(0.0, critic_obs - old))
            })
            .collect();
        first.inputs = critic_obs;
        wider.set_critic_layers(&critic)?;
        wider.actor_norm = self.actor_norm.clone();
        let mut norm = self.critic_norm.clone();
        norm.mean.resize(critic_obs, 0.0);
        norm.var.resize(critic_obs, 1.0);
        wider.critic_norm = norm;
        Ok(wider)
    }

    /// Replaces the log standard deviations.
    pub fn set_log_std(&mut self, log_std: &[f32]) -> Result<()> {
        self.log_std.set(&Tensor::from_vec(
            log_std.to_vec(),
            log_std.len(),
            &self.device,
        )?)?;
        Ok(())
    }

    /// Sets every action dimension's standard deviation to `std`.
    pub fn set_std(&mut self, std: f64) -> Result<()> {
        self.set_log_std(&vec![std.ln() as f32; self.config.actions])
    }

    /// The actor's variables (its layers and the log-std), the ones a critic warm-up holds still.
    pub fn actor_vars(&self) -> Vec<Var> {
        let data = self.varmap.data().lock().expect("varmap lock");
        data.iter()
            .filter(|(k, _)| k.starts_with("actor.") || k.as_str() == "log_std")
            .map(|(_, v)| v.clone())
            .collect()
    }

    /// Action means for normalised observations `(batch, actor_obs)`.
    pub fn mean(&self, obs: &Tensor) -> Result<Tensor> {
        self.actor.forward(obs)
    }

    /// Values for normalised critic observations `(batch, critic_obs)`, shape `(batch,)`.
    pub fn value(&self, obs: &Tensor) -> Result<Tensor> {
        Ok(self.critic.forward(obs)?.squeeze(1)?)
    }

    pub fn log_std(&self) -> &Tensor {
        self.log_std.as_tensor()
    }

    /// Log-density of `actions` under the policy at `mean`, summed over action dimensions:
    /// shape `(batch,)`.
    pub fn log_prob(&self, mean: &Tensor, actions: &Tensor) -> Result<Tensor> {
        let log_std = self.log_std.as_tensor().unsqueeze(0)?;
        let z = actions.sub(mean)?.broadcast_div(&log_std.exp()?)?;
        let per_dim = z
            .sqr()?
            .affine(-0.5, -HALF_LN_2PI)?
            .broadcast_sub(&log_std)?;
        Ok(per_dim.sum(1)?)
    }

    /// Entropy of the Gaussian (independent of the mean).
    pub fn entropy(&self) -> Result<Tensor> {
        Ok(self
            .log_std
            .as_tensor()
            .affine(1.0, 0.5 + HALF_LN_2PI)?
            .sum_all()?)
    }

    /// The current standard deviations.
    pub fn std(&self) -> Result<Vec<f32>> {
        Ok(self.log_std.as_tensor().exp()?.to_vec1()?)
    }

    /// Deterministic actions (the means) for raw observations, normalised here: what evaluation
    /// and deployment run.
    pub fn act_mean(&self, raw_obs: &[f32]) -> Result<Vec<f32>> {
        let n = self.config.actor_obs;
        let batch = raw_obs.len() / n;
        let obs = self.actor_norm.normalize(raw_obs);
        let t = Tensor::from_vec(obs, (batch, n), &self.device)?;
        Ok(self.mean(&t)?.flatten_all()?.to_vec1()?)
    }
}

#[cfg(test)]
mod tests;
