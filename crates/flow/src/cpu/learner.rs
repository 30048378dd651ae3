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
use crate::train::Draws;
use crate::{FlowError, Result};

/// The network, its buffers and Adam's moments.
#[derive(Debug)]
pub(crate) struct CpuLearner {
    net: CpuFlow,
    tape: CpuTape,
    grads: CpuGrads,
    dv: Vec<f32>,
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

impl CpuLearner {
    /// A learner starting from `model`'s weights with fresh moments.
    pub fn new(model: &FlowModel, learning_rate: f64) -> Result<CpuLearner> {
        let net = CpuFlow::from_model(model)?;
        let zeros = |n: &CpuFlow| n.params().iter().map(|p| vec![0f32; p.len()]).collect();
        Ok(CpuLearner {
            grads: net.zero_grads(),
            m: zeros(&net),
            v: zeros(&net),
            net,
            tape: CpuTape::default(),
            dv: Vec::new(),
            steps: 0,
            learning_rate,
        })
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    /// One Adam step on a batch's draws; writes the new weights into `model` and returns the
    /// loss before the step.
    pub fn step(&mut self, draws: &Draws, model: &FlowModel) -> Result<f32> {
        let dim = self.net.config().frame_dim;
        let mask = draws.mask();
        let proj = self
            .net
            .project_text(&draws.text, &draws.drop, &mut self.tape)?;
        let v = self
            .net
            .forward(&draws.xs, &draws.times, &proj, &mask, &mut self.tape)?;
        let inv = 1.0 / draws.elements(dim) as f32;
        self.dv.clear();
        let mut loss = 0f64;
        for (i, (v, t)) in v.iter().zip(&draws.target).enumerate() {
            let e = (v - t) * mask[i / dim];
            loss += f64::from(e * e);
            self.dv.push(2.0 * e * inv);
        }
        self.net
            .backward(&mut self.tape, &self.dv, &mut self.grads)?;
        self.steps += 1;
        let adam = AdamStep::new(self.learning_rate, self.steps);
        let null = self.net.layout.null_text;
        let has_null = self.grads.null_text;
        for (k, (((p, g), m), v)) in self
            .net
            .params
            .iter_mut()
            .zip(&self.grads.params)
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
        self.net.write_to(model)?;
        Ok((loss * f64::from(inv)) as f32)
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
