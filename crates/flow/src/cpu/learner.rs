//! Flow-matching training on the CPU network: the masked loss and its gradient
//! `dL/dv = 2 (v - target) mask / (38 sum_b len_b)`, then Adam ([`gentrack_optim::AdamStep`], the
//! candle optimiser's arithmetic) on the parameters in place, its moments in candle's order so
//! that a state saved by either path resumes on the other.

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use gentrack_mlp::{Wide, widest};
use gentrack_optim::AdamStep;

use super::{CpuFlow, CpuGrads, CpuTape};
use crate::model::FlowModel;
use crate::train::FlowExample;
use crate::{FlowError, Result};

/// The network, its buffers, the gradients accumulated since the last step, and Adam's
/// moments. An objective records passes on [`CpuLearner::tape`] (or tapes of its own),
/// [`CpuLearner::accumulate`]s their gradients and takes one [`CpuLearner::apply`].
#[derive(Debug)]
pub struct CpuLearner {
    net: CpuFlow,
    tape: CpuTape,
    grads: CpuGrads,
    acc: CpuGrads,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    steps: usize,
    pub learning_rate: f64,
}

struct Update<'a> {
    adam: AdamStep,
    p: &'a mut [f32],
    g: &'a [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
}

impl Wide for Update<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.adam.apply_all(self.p, self.g, self.m, self.v);
    }
}

struct AddInto<'a> {
    acc: &'a mut [f32],
    g: &'a [f32],
}

impl Wide for AddInto<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.acc.iter_mut().zip(self.g).for_each(|(a, g)| *a += g);
    }
}

impl CpuLearner {
    /// A learner starting from `model`'s weights with fresh moments.
    pub(crate) fn new(model: &FlowModel, learning_rate: f64) -> Result<CpuLearner> {
        let net = CpuFlow::from_model(model)?;
        let zeros = |n: &CpuFlow| n.params().iter().map(|p| vec![0f32; p.len()]).collect();
        Ok(CpuLearner {
            grads: net.zero_grads(),
            acc: net.zero_grads(),
            m: zeros(&net),
            v: zeros(&net),
            net,
            tape: CpuTape::default(),
            steps: 0,
            learning_rate,
        })
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The network as it is now (the weights the next pass uses).
    pub fn net(&self) -> &CpuFlow {
        &self.net
    }

    /// The network and the learner's own tape, for a pass to accumulate.
    pub fn net_and_tape(&mut self) -> (&CpuFlow, &mut CpuTape) {
        (&self.net, &mut self.tape)
    }

    /// Adds to the accumulated gradients those of a loss whose velocity gradient for the last
    /// pass on `tape` (the learner's own when `None`) is `dv`.
    pub fn accumulate(&mut self, tape: Option<&mut CpuTape>, dv: &[f32]) -> Result<()> {
        let tape = tape.unwrap_or(&mut self.tape);
        self.net.backward(tape, dv, &mut self.grads)?;
        for (a, g) in self.acc.params.iter_mut().zip(&self.grads.params) {
            widest(AddInto { acc: a, g });
        }
        self.acc.null_text |= self.grads.null_text;
        Ok(())
    }

    /// One Adam step on the accumulated gradients (then cleared); writes the new weights into
    /// `model`.
    pub fn apply(&mut self, model: &FlowModel) -> Result<()> {
        self.steps += 1;
        let adam = AdamStep::new(self.learning_rate, self.steps);
        let null = self.net.layout.null_text;
        let has_null = self.acc.null_text;
        for (k, (((p, g), m), v)) in self
            .net
            .params
            .iter_mut()
            .zip(&self.acc.params)
            .zip(&mut self.m)
            .zip(&mut self.v)
            .enumerate()
        {
            // A variable outside the step's graph keeps its value and moments, as in candle.
            if k == null && !has_null {
                continue;
            }
            widest(Update { adam, p, g, m, v });
        }
        for a in &mut self.acc.params {
            a.fill(0.0);
        }
        self.acc.null_text = false;
        self.net.write_to(model)
    }

    /// One Adam step on a batch's flow-matching loss with the draws of `seed`; returns the
    /// loss before the step.
    pub(crate) fn train_step(
        &mut self,
        batch: &[FlowExample],
        seed: u64,
        model: &FlowModel,
    ) -> Result<f32> {
        let pass = self.net.flow_matching(batch, seed, &mut self.tape)?;
        let dv = self
            .net
            .flow_matching_gradient(&pass, &pass.total_weights());
        self.accumulate(None, &dv)?;
        self.apply(model)?;
        Ok(pass.total())
    }

    /// The moments as [`gentrack_optim::Adam::state`] names and shapes them.
    pub fn state(&self, device: &Device) -> Result<Vec<(String, Tensor)>> {
        let mut out = Vec::with_capacity(2 * self.m.len());
        for (k, name) in self.net.names().iter().enumerate() {
            let shape = &self.net.shapes()[k][..];
            out.push((
                format!("m.{name}"),
                Tensor::from_slice(&self.m[k], shape, device)?,
            ));
            out.push((
                format!("v.{name}"),
                Tensor::from_slice(&self.v[k], shape, device)?,
            ));
        }
        Ok(out)
    }

    /// Restores moments saved by either path after `steps` steps; `label` names the source.
    pub fn load_state(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        steps: usize,
        label: &str,
    ) -> Result<()> {
        let bad = |reason: String| FlowError::Checkpoint {
            path: label.to_owned(),
            reason,
        };
        for (k, name) in self.net.names().iter().enumerate() {
            for (prefix, out) in [("m", &mut self.m[k]), ("v", &mut self.v[k])] {
                let key = format!("{prefix}.{name}");
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| bad(format!("optimiser moment `{key}` missing")))?;
                if t.dims() != &self.net.shapes()[k][..] {
                    return Err(bad(format!(
                        "optimiser moment `{key}` has shape {:?}, the variable {:?}",
                        t.dims(),
                        self.net.shapes()[k]
                    )));
                }
                *out = t.flatten_all()?.to_vec1()?;
            }
        }
        self.steps = steps;
        Ok(())
    }
}
