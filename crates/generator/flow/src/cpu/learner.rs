//! Flow-matching training on the CPU network: the masked loss and its gradient
//! `dL/dv = 2 (v - target) mask / (38 sum_b len_b)`, then Adam ([`gentrack_optim::AdamStep`], the
//! candle optimiser's arithmetic) on the parameters in place, its moments in candle's order so
//! that a state saved by either path resumes on the other.

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use gentrack_mlp::{Wide, widest};
use gentrack_optim::FlatMoments;

use super::{CpuFlow, CpuGrads, CpuTape};
use crate::Result;
use crate::model::FlowModel;
use crate::train::FlowExample;

/// The network, its buffers, the gradients accumulated since the last step, and Adam's
/// moments. An objective records passes on [`CpuLearner::tape`] (or tapes of its own),
/// [`CpuLearner::accumulate`]s their gradients and takes one [`CpuLearner::apply`].
#[derive(Debug)]
pub struct CpuLearner {
    net: CpuFlow,
    tape: CpuTape,
    grads: CpuGrads,
    acc: CpuGrads,
    moments: FlatMoments,
    pub learning_rate: f64,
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
        Ok(CpuLearner {
            grads: net.zero_grads(),
            acc: net.zero_grads(),
            moments: FlatMoments::new(net.names().to_vec(), net.shapes().to_vec()),
            net,
            tape: CpuTape::default(),
            learning_rate,
        })
    }

    pub fn steps(&self) -> usize {
        self.moments.steps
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
        // A variable outside the step's graph keeps its value and moments, as in candle.
        let (null, has_null) = (self.net.layout.null_text, self.acc.null_text);
        let null_tokens = self.net.layout.text_tokens.map(|(_, k)| k);
        self.moments.step(
            self.learning_rate,
            &mut self.net.params,
            &self.acc.params,
            |k| (k == null || Some(k) == null_tokens) && !has_null,
        );
        for a in &mut self.acc.params {
            a.fill(0.0);
        }
        self.acc.null_text = false;
        self.net.write_to(model)
    }

    /// One Adam step on `weight` times a batch's flow-matching loss with the draws of `seed`
    /// (the trainer's step, and FlowGRPO's rehearsal); writes the new weights into `model` and
    /// returns the loss before the step.
    pub fn flow_matching_step(
        &mut self,
        batch: &[FlowExample],
        seed: u64,
        weight: f32,
        model: &FlowModel,
    ) -> Result<f32> {
        let pass = self.net.flow_matching(batch, seed, &mut self.tape)?;
        let weights: Vec<f32> = pass.total_weights().iter().map(|w| w * weight).collect();
        let dv = self.net.flow_matching_gradient(&pass, &weights);
        self.accumulate(None, &dv)?;
        self.apply(model)?;
        Ok(pass.total())
    }

    /// The moments as [`gentrack_optim::Adam::state`] names and shapes them.
    pub(crate) fn state(&self, device: &Device) -> Result<Vec<(String, Tensor)>> {
        Ok(self.moments.state(device)?)
    }

    /// Restores moments saved by either path after `steps` steps; `label` names the source.
    pub(crate) fn load_state(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        steps: usize,
        label: &str,
    ) -> Result<()> {
        Ok(self.moments.load_state(tensors, steps, label)?)
    }
}
