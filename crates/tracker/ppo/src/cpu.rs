//! The CPU path of the PPO update and of the rollout's inference: the actor and the critic as
//! `gentrack-mlp` networks on faer's GEMM, the loss's gradients written out by hand (no autograd
//! graph, no gradient into the observations), Adam on the parameters in place.
//!
//! It computes what the candle path computes, in the same order and precision where it can (the
//! products' summation order differs, so results agree to float tolerance, not bit for bit; a
//! test holds one minibatch's update to the candle path's). The gradient of one minibatch of `b`
//! rows, with `r = exp(lp - lp_old)`, `z = (a - mu) / sigma`, advantages `A`, returns `R`:
//!
//! ```text
//! L = -1/b sum min(r A, clip(r) A) + c_v 1/b sum max((v - R)^2, (v_c - R)^2) - c_e sum(log sigma + const)
//! dL/dlp_i = -1/b A_i r_i [w1_i + w2_i 1(r_i inside the clip)]
//! dL/dmu_ik = dL/dlp_i z_ik / sigma_k,   dL/dlog sigma_k = sum_i dL/dlp_i (z_ik^2 - 1) - c_e
//! dL/dv_i = c_v 1/b [u1_i 2 (v_i - R_i) + u2_i 2 (v_c,i - R_i) 1(|v_i - v_old,i| < clip)]
//! ```
//!
//! where `w1, w2` (and `u1, u2`) say which side of the `min` (the `max`) is taken, halved where
//! both are, as candle's autograd splits a tie.

use candle_core::{DType, Tensor};
use faer::Mat;
use gentrack_mlp::{Grads, Mlp, Tape, row_major};
use gentrack_policy::{ActorCritic, Dense, PolicyError};

use crate::{PpoConfig, Result};

/// One named parameter block's Adam moments, in the order [`CpuLearner`] walks the block: a
/// weight column by column (faer's layout), a bias or the log-std as it is.
#[derive(Debug, Clone)]
struct Moments {
    m: Vec<f32>,
    v: Vec<f32>,
    /// For a weight, its `(outputs, inputs)`: the moments are column-major.
    matrix: Option<(usize, usize)>,
}

impl Moments {
    /// Candle's row-major order of a moment vector.
    fn to_rows(&self, x: &[f32]) -> Vec<f32> {
        match self.matrix {
            Some((r, c)) => row_major(faer::MatRef::from_column_major_slice(x, r, c)),
            None => x.to_vec(),
        }
    }

    /// This block's order of a row-major moment vector: its column-major order, which is the
    /// row-major order of its transpose.
    fn in_block_order(&self, x: &[f32]) -> Vec<f32> {
        match self.matrix {
            Some((r, c)) => row_major(faer::MatRef::from_column_major_slice(x, c, r)),
            None => x.to_vec(),
        }
    }
}

/// One Adam step over a weight matrix, column by column (the moments' order).
struct AdamColumns<'a> {
    adam: &'a gentrack_optim::AdamStep,
    params: &'a mut Mat<f32>,
    grads: &'a Mat<f32>,
    moments: &'a mut Moments,
}

impl gentrack_mlp::Wide for AdamColumns<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let rows = self.params.nrows();
        for j in 0..self.params.ncols() {
            let span = j * rows..(j + 1) * rows;
            let (m, v) = (&mut self.moments.m[span.clone()], &mut self.moments.v[span]);
            let g = gentrack_mlp::column(self.grads.as_ref(), j);
            self.adam
                .apply_all(gentrack_mlp::column_mut(self.params, j), g, m, v);
        }
    }
}

/// The networks, their gradients and their optimiser state.
pub(crate) struct CpuLearner {
    actor: Mlp,
    critic: Mlp,
    log_std: Vec<f32>,
    /// The checkpoint names of the actor's and the critic's layers, the moments' keys.
    layer_names: [Vec<String>; 2],
    actor_tape: Tape,
    critic_tape: Tape,
    actor_grads: Grads,
    critic_grads: Grads,
    log_std_grad: Vec<f32>,
    /// Adam moments by parameter name (candle's names, sorted), and the step count.
    moments: std::collections::BTreeMap<String, Moments>,
    pub steps: usize,
}

impl std::fmt::Debug for CpuLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CpuLearner")
            .field("steps", &self.steps)
            .finish_non_exhaustive()
    }
}

/// Checkpoint layers as a CPU network.
pub fn mlp_of(layers: &[Dense]) -> Mlp {
    Mlp::from_rows(
        &layers
            .iter()
            .map(|l| (l.outputs, l.inputs, l.weight.clone(), l.bias.clone()))
            .collect::<Vec<_>>(),
    )
}

/// A CPU network's layers as a checkpoint stores them.
pub fn dense_of(net: &Mlp) -> Vec<Dense> {
    net.layers
        .iter()
        .enumerate()
        .map(|(k, l)| Dense {
            inputs: l.w.ncols(),
            outputs: l.w.nrows(),
            weight: net.weight_rows(k),
            bias: l.b.clone(),
        })
        .collect()
}

/// Rows of `width` numbers, row-major, as the `(rows, width)` batch the networks read (a view).
fn batch(rows: &[f32], width: usize) -> faer::MatRef<'_, f32> {
    faer::MatRef::from_row_major_slice(rows, rows.len() / width, width)
}

/// What one minibatch's update measured.
pub(crate) struct StepStats {
    pub value_loss: f64,
    pub surrogate: f64,
    pub entropy: f64,
}

/// One minibatch, row-major, as the shared loop assembles it.
pub(crate) struct Minibatch<'a> {
    pub actions: &'a [f32],
    pub old_log_probs: &'a [f32],
    pub advantages: &'a [f32],
    pub returns: &'a [f32],
    pub old_values: &'a [f32],
}

impl Minibatch<'_> {
    pub fn rows(&self) -> usize {
        self.old_log_probs.len()
    }
}

impl CpuLearner {
    pub(crate) fn new(policy: &ActorCritic) -> Result<CpuLearner> {
        let actor = mlp_of(&policy.actor_layers()?);
        let critic = mlp_of(&policy.critic_layers()?);
        let log_std: Vec<f32> = policy.log_std().to_vec1()?;
        let moments = policy
            .named_vars()
            .into_iter()
            .map(|(name, var)| {
                let n = var.elem_count();
                let matrix = var.dims2().ok();
                (
                    name,
                    Moments {
                        m: vec![0.0; n],
                        v: vec![0.0; n],
                        matrix,
                    },
                )
            })
            .collect();
        Ok(CpuLearner {
            actor_grads: Grads::zeros_like(&actor),
            critic_grads: Grads::zeros_like(&critic),
            log_std_grad: vec![0.0; log_std.len()],
            layer_names: [policy.layer_names("actor"), policy.layer_names("critic")],
            actor,
            critic,
            log_std,
            actor_tape: Tape::default(),
            critic_tape: Tape::default(),
            moments,
            steps: 0,
        })
    }

    /// Takes `policy`'s weights; the optimiser state stays while the shapes do (a newer version
    /// of the same networks), and starts afresh for other networks.
    pub(crate) fn load_weights(&mut self, policy: &ActorCritic) -> Result<()> {
        let (actor, critic) = (
            mlp_of(&policy.actor_layers()?),
            mlp_of(&policy.critic_layers()?),
        );
        let shapes = |net: &Mlp| -> Vec<(usize, usize)> {
            net.layers
                .iter()
                .map(|l| (l.w.nrows(), l.w.ncols()))
                .collect()
        };
        if shapes(&actor) != shapes(&self.actor) || shapes(&critic) != shapes(&self.critic) {
            *self = CpuLearner::new(policy)?;
            return Ok(());
        }
        self.actor = actor;
        self.critic = critic;
        self.log_std = policy.log_std().to_vec1()?;
        Ok(())
    }

    /// Writes the weights into `policy`'s variables (what checkpoints and other readers see).
    pub(crate) fn store_weights(&self, policy: &mut ActorCritic) -> Result<()> {
        policy.set_actor_layers(&dense_of(&self.actor))?;
        policy.set_critic_layers(&dense_of(&self.critic))?;
        policy.set_log_std(&self.log_std)?;
        Ok(())
    }

    /// Action means and values for normalised observations (row-major), the rollout's inference.
    pub(crate) fn infer(&mut self, obs: &[f32], critic_obs: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let x = batch(obs, self.actor.inputs());
        let mean = row_major(self.actor.forward(x, &mut self.actor_tape));
        let value = self.values(critic_obs);
        (mean, value)
    }

    /// Values for normalised critic observations (row-major).
    pub(crate) fn values(&mut self, critic_obs: &[f32]) -> Vec<f32> {
        let c = batch(critic_obs, self.critic.inputs());
        row_major(self.critic.forward(c, &mut self.critic_tape))
    }

    /// The actor's means for a minibatch's observations (row-major), kept for
    /// [`CpuLearner::step`] (its forward pass).
    pub(crate) fn means(&mut self, obs: &[f32]) -> Vec<f32> {
        let x = batch(obs, self.actor.inputs());
        row_major(self.actor.forward(x, &mut self.actor_tape))
    }

    pub(crate) fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// The loss's gradients at the minibatch whose actor forward pass [`CpuLearner::means`] just
    /// ran (`obs` its input, `means` its output; both observations row-major), clipped to the
    /// global norm, and one Adam step at `learning_rate`; the actor and the log-std only with
    /// `train_actor`.
    pub(crate) fn step(
        &mut self,
        mb: &Minibatch,
        (obs, cobs): (&[f32], &[f32]),
        means: &[f32],
        config: &PpoConfig,
        learning_rate: f64,
        train_actor: bool,
    ) -> Result<StepStats> {
        let b = mb.rows();
        let du = self.log_std.len();
        let bf = b as f32;
        let clip = config.clip as f32;
        let std: Vec<f32> = self.log_std.iter().map(|l| l.exp()).collect();
        let half_ln_2pi = gentrack_policy::HALF_LN_2PI as f32;

        // The policy term: log-densities, ratios, the clipped surrogate and its gradient.
        let mut d_mean = Mat::<f32>::zeros(b, du);
        self.log_std_grad.iter_mut().for_each(|g| *g = 0.0);
        let mut surrogate = 0.0f32;
        let mut z = vec![0.0f32; du];
        for i in 0..b {
            let mut lp = 0.0f32;
            for k in 0..du {
                z[k] = (mb.actions[i * du + k] - means[i * du + k]) / std[k];
                lp += z[k] * z[k] * -0.5 + -half_ln_2pi - self.log_std[k];
            }
            let ratio = (lp - mb.old_log_probs[i]).exp();
            let a = mb.advantages[i];
            let clipped = ratio.clamp(1.0 - clip, 1.0 + clip);
            let (s1, s2) = (ratio * a, clipped * a);
            let taken = s1.min(s2);
            surrogate += taken;
            let (t1, t2) = (
                f32::from(u8::from(s1 == taken)),
                f32::from(u8::from(s2 == taken)),
            );
            let (w1, w2) = (t1 / (1.0 + t2), t2 / (1.0 + t1));
            let inside = f32::from(u8::from(ratio > 1.0 - clip && ratio < 1.0 + clip));
            let d_lp = -1.0 / bf * (w1 * a + w2 * a * inside) * ratio;
            for k in 0..du {
                d_mean[(i, k)] = d_lp * z[k] / std[k];
                self.log_std_grad[k] += d_lp * (z[k] * z[k] - 1.0);
            }
        }
        let surrogate = -(surrogate / bf);
        let entropy: f32 = self.log_std.iter().map(|l| l + 0.5 + half_ln_2pi).sum();
        let ec = config.entropy_coef as f32;
        self.log_std_grad.iter_mut().for_each(|g| *g -= ec);

        // The value term.
        let (obs, cobs) = (
            batch(obs, self.actor.inputs()),
            batch(cobs, self.critic.inputs()),
        );
        let values = row_major(self.critic.forward(cobs, &mut self.critic_tape));
        let vc = config.value_loss_coef as f32;
        let mut d_value = Mat::<f32>::zeros(b, 1);
        let mut value_loss = 0.0f32;
        for i in 0..b {
            let (v, r, old) = (values[i], mb.returns[i], mb.old_values[i]);
            let e1 = (v - r) * (v - r);
            let g = if config.clip_value {
                let dv = (v - old).clamp(-clip, clip);
                let vcl = old + dv;
                let e2 = (vcl - r) * (vcl - r);
                let taken = e1.max(e2);
                value_loss += taken;
                let (t1, t2) = (
                    f32::from(u8::from(e1 == taken)),
                    f32::from(u8::from(e2 == taken)),
                );
                let (u1, u2) = (t1 / (1.0 + t2), t2 / (1.0 + t1));
                let inside = f32::from(u8::from(v - old > -clip && v - old < clip));
                u1 * 2.0 * (v - r) + u2 * 2.0 * (vcl - r) * inside
            } else {
                value_loss += e1;
                2.0 * (v - r)
            };
            d_value[(i, 0)] = vc / bf * g;
        }
        let value_loss = value_loss / bf;

        // Backward, the global norm, Adam.
        self.critic.backward(
            cobs,
            &mut self.critic_tape,
            d_value.as_ref(),
            &mut self.critic_grads,
        );
        let mut norm2 = self.critic_grads.norm2();
        if train_actor {
            self.actor.backward(
                obs,
                &mut self.actor_tape,
                d_mean.as_ref(),
                &mut self.actor_grads,
            );
            norm2 += self.actor_grads.norm2();
            norm2 += self
                .log_std_grad
                .iter()
                .map(|g| (*g as f64).powi(2))
                .sum::<f64>();
        }
        let norm = norm2.sqrt();
        if norm > config.max_grad_norm {
            let scale = (config.max_grad_norm / (norm + 1e-6)) as f32;
            self.critic_grads.scale(scale);
            if train_actor {
                self.actor_grads.scale(scale);
                self.log_std_grad.iter_mut().for_each(|g| *g *= scale);
            }
        }
        self.steps += 1;
        let adam = gentrack_optim::AdamStep::new(learning_rate, self.steps);
        let moments = &mut self.moments;
        let mut update_net = |net: &mut Mlp, grads: &Grads, names: &[String]| {
            for ((layer, name), (gw, gb)) in net
                .layers
                .iter_mut()
                .zip(names)
                .zip(grads.w.iter().zip(&grads.b))
            {
                let m = moments
                    .get_mut(&format!("{name}.weight"))
                    .expect("a moment per parameter");
                gentrack_mlp::widest(AdamColumns {
                    adam: &adam,
                    params: &mut layer.w,
                    grads: gw,
                    moments: m,
                });
                let m = moments
                    .get_mut(&format!("{name}.bias"))
                    .expect("a moment per parameter");
                adam.apply_all(&mut layer.b, gb, &mut m.m, &mut m.v);
            }
        };
        let [actor_names, critic_names] = &self.layer_names;
        update_net(&mut self.critic, &self.critic_grads, critic_names);
        if train_actor {
            update_net(&mut self.actor, &self.actor_grads, actor_names);
            let m = moments.get_mut("log_std").expect("a moment per parameter");
            let log_std_adam = gentrack_optim::AdamStep::new(
                learning_rate * config.log_std_rate_scale,
                self.steps,
            );
            log_std_adam.apply_all(&mut self.log_std, &self.log_std_grad, &mut m.m, &mut m.v);
        }
        Ok(StepStats {
            value_loss: value_loss as f64,
            surrogate: surrogate as f64,
            entropy: entropy as f64,
        })
    }

    /// The moments as candle's `Adam::state` names and shapes them (`m.<var>`, `v.<var>`).
    pub(crate) fn state(&self, policy: &ActorCritic) -> Result<Vec<(String, Tensor)>> {
        let mut out = Vec::new();
        for (name, var) in policy.named_vars() {
            let m = &self.moments[&name];
            let shape = var.shape().clone();
            out.push((
                format!("m.{name}"),
                Tensor::from_vec(m.to_rows(&m.m), shape.clone(), &candle_core::Device::Cpu)?,
            ));
            out.push((
                format!("v.{name}"),
                Tensor::from_vec(m.to_rows(&m.v), shape, &candle_core::Device::Cpu)?,
            ));
        }
        Ok(out)
    }

    /// Restores [`CpuLearner::state`]'s moments after `steps` steps; `label` names the source.
    pub(crate) fn load_state(
        &mut self,
        tensors: &std::collections::HashMap<String, Tensor>,
        steps: usize,
        label: &str,
    ) -> Result<()> {
        let bad = |reason: String| PolicyError::Checkpoint {
            path: label.to_owned(),
            reason,
        };
        for (name, m) in self.moments.iter_mut() {
            let read = |kind: &str| -> Result<Vec<f32>> {
                let t = tensors
                    .get(&format!("{kind}.{name}"))
                    .ok_or_else(|| bad(format!("moment `{kind}.{name}` missing")))?;
                let values: Vec<f32> = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
                if values.len() != m.m.len() {
                    return Err(bad(format!(
                        "moment `{kind}.{name}` holds {} values, the variable {}",
                        values.len(),
                        m.m.len()
                    )));
                }
                Ok(m.in_block_order(&values))
            };
            let (first, second) = (read("m")?, read("v")?);
            m.m = first;
            m.v = second;
        }
        self.steps = steps;
        Ok(())
    }
}
