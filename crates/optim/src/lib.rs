//! Adam (Kingma & Ba; PyTorch's defaults, no weight decay), as rsl_rl's PPO uses it, with moments a
//! checkpoint can carry: candle's own `AdamW` keeps them private, so a resumed run would restart
//! from fresh moments and full-size first steps.

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use gentrack_policy::PolicyError;

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// The optimiser over named variables.
pub struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: usize,
    pub learning_rate: f64,
}

impl std::fmt::Debug for Adam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Adam")
            .field("vars", &self.vars.len())
            .field("step", &self.step)
            .field("learning_rate", &self.learning_rate)
            .finish()
    }
}

impl Adam {
    pub fn new(vars: Vec<(String, Var)>, learning_rate: f64) -> Result<Adam, PolicyError> {
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        let m = vars
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<Result<_, _>>()?;
        let v = vars
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<Result<_, _>>()?;
        Ok(Adam {
            vars,
            m,
            v,
            step: 0,
            learning_rate,
        })
    }

    /// Steps taken so far.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// One update from `grads`; variables without a gradient keep their values and moments.
    pub fn step(&mut self, grads: &GradStore) -> Result<(), PolicyError> {
        self.step += 1;
        let t = self.step as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        for (k, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let m = (self.m[k].affine(BETA1, 0.0)? + g.affine(1.0 - BETA1, 0.0)?)?;
            let v = (self.v[k].affine(BETA2, 0.0)? + g.sqr()?.affine(1.0 - BETA2, 0.0)?)?;
            let denom = v.affine(1.0 / c2, 0.0)?.sqrt()?.affine(1.0, EPS)?;
            let delta = m.affine(self.learning_rate / c1, 0.0)?.div(&denom)?;
            var.set(&var.as_tensor().sub(&delta)?)?;
            self.m[k] = m;
            self.v[k] = v;
        }
        Ok(())
    }

    /// The moments, named `m.<var>` and `v.<var>`.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.vars.len());
        for (k, (name, _)) in self.vars.iter().enumerate() {
            out.push((format!("m.{name}"), self.m[k].clone()));
            out.push((format!("v.{name}"), self.v[k].clone()));
        }
        out
    }

    /// Restores moments saved by [`Adam::state`] after `steps` steps; every variable must have
    /// both, of its shape. `label` names the source in errors.
    pub fn load_state(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        steps: usize,
        label: &str,
    ) -> Result<(), PolicyError> {
        let bad = |reason: String| PolicyError::Checkpoint {
            path: label.to_owned(),
            reason,
        };
        let mut m = Vec::with_capacity(self.vars.len());
        let mut v = Vec::with_capacity(self.vars.len());
        for (name, var) in &self.vars {
            for (prefix, out) in [("m", &mut m), ("v", &mut v)] {
                let key = format!("{prefix}.{name}");
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| bad(format!("optimiser moment `{key}` missing")))?;
                if t.dims() != var.dims() {
                    return Err(bad(format!(
                        "optimiser moment `{key}` has shape {:?}, the variable {:?}",
                        t.dims(),
                        var.dims()
                    )));
                }
                out.push(t.to_device(var.device())?);
            }
        }
        self.m = m;
        self.v = v;
        self.step = steps;
        Ok(())
    }
}
