//! An exponential moving average of the generator's weights during supervised training (Polyak
//! averaging, which diffusion and flow text-to-motion models sample from): the last steps' noise
//! in the weights averages out of the weights a sample uses, while training goes on from the raw
//! weights.
//!
//! After update `n` (from 0) the average is `a = r a + (1 - r) w` with
//! `r = min(decay, (1 + n) / (10 + n))`: the first updates follow the weights closely, so the
//! average does not keep the random initialisation for the `1 / (1 - decay)` steps it would
//! take to forget it.

use candle_core::Tensor;

use crate::model::FlowModel;
use crate::{FlowError, Result};

/// The averaged weights, in the model's variable order.
#[derive(Debug, Clone)]
pub struct WeightAverage {
    pub decay: f64,
    /// Updates folded in so far.
    pub updates: usize,
    weights: Vec<Tensor>,
}

impl WeightAverage {
    /// An average that starts at `model`'s weights now. `decay` must lie in `[0, 1)`.
    pub fn new(model: &FlowModel, decay: f64) -> Result<WeightAverage> {
        let weights = model
            .vars()
            .iter()
            .map(|(_, v)| v.as_tensor().detach().copy())
            .collect::<candle_core::Result<Vec<_>>>()?;
        WeightAverage::from_parts(model, decay, 0, weights)
    }

    /// An average saved after `updates` updates (a resumed run's), checked against `model`.
    pub fn from_parts(
        model: &FlowModel,
        decay: f64,
        updates: usize,
        weights: Vec<Tensor>,
    ) -> Result<WeightAverage> {
        if !(0.0..1.0).contains(&decay) {
            return Err(FlowError::Input(format!(
                "a weight average's decay must lie in [0, 1), got {decay}"
            )));
        }
        if weights.len() != model.vars().len() {
            return Err(FlowError::Input(format!(
                "{} averaged tensors for a network of {} variables",
                weights.len(),
                model.vars().len()
            )));
        }
        for ((name, var), w) in model.vars().iter().zip(&weights) {
            if w.dims() != var.dims() {
                return Err(FlowError::Input(format!(
                    "averaged `{name}` has shape {:?}, the variable {:?}",
                    w.dims(),
                    var.dims()
                )));
            }
        }
        Ok(WeightAverage {
            decay,
            updates,
            weights,
        })
    }

    /// The weight the average keeps of itself at the next update (the module docs).
    pub fn rate(&self) -> f64 {
        let n = self.updates as f64;
        self.decay.min((1.0 + n) / (10.0 + n))
    }

    /// Folds `model`'s current weights in.
    pub fn update(&mut self, model: &FlowModel) -> Result<()> {
        let r = self.rate();
        for (a, (_, var)) in self.weights.iter_mut().zip(model.vars()) {
            // Detached: an op on a variable records the op, so each average would keep every
            // earlier one alive through its graph (5 GB in 300 steps).
            let w = var.as_tensor().detach();
            *a = (a.affine(r, 0.0)? + w.affine(1.0 - r, 0.0)?)?;
        }
        self.updates += 1;
        Ok(())
    }

    /// The averaged weights named as `model`'s variables (what a checkpoint stores).
    pub fn named(&self, model: &FlowModel) -> Vec<(String, Tensor)> {
        model
            .vars()
            .iter()
            .zip(&self.weights)
            .map(|((name, _), w)| (name.clone(), w.clone()))
            .collect()
    }
}
