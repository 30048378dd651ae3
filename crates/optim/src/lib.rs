//! Adam (Kingma & Ba; PyTorch's defaults, no weight decay), as rsl_rl's PPO uses it, with moments a
//! checkpoint can carry: candle's own `AdamW` keeps them private, so a resumed run would restart
//! from fresh moments and full-size first steps.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

#[derive(Debug, thiserror::Error)]
pub enum OptimError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// Saved moments that do not fit the variables; `label` names their source (a file).
    #[error("{label}: {reason}")]
    State { label: String, reason: String },
}

/// Where the optimiser state of the checkpoint at `checkpoint` lives, for every trainer (tracker,
/// generator, evaluator): `<checkpoint>.optim.safetensors` beside it, as its `.metrics.jsonl` and
/// `.curves.png` are.
pub fn state_path(checkpoint: &Path) -> PathBuf {
    let mut p = checkpoint.as_os_str().to_owned();
    p.push(".optim.safetensors");
    PathBuf::from(p)
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// One Adam step outside candle, the same arithmetic as [`Adam::step`] in the same order and
/// precision (f32, the constants cast as candle casts them): for networks that live elsewhere
/// (the CPU update path of `gentrack-ppo`), element by element in whatever layout they keep.
#[derive(Debug, Clone, Copy)]
pub struct AdamStep {
    b1: f32,
    nb1: f32,
    b2: f32,
    nb2: f32,
    inv_c2: f32,
    eps: f32,
    rate: f32,
}

impl AdamStep {
    /// The step numbered `step` (the count after it) at `learning_rate`.
    pub fn new(learning_rate: f64, step: usize) -> AdamStep {
        let t = step as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        AdamStep {
            b1: BETA1 as f32,
            nb1: (1.0 - BETA1) as f32,
            b2: BETA2 as f32,
            nb2: (1.0 - BETA2) as f32,
            inv_c2: (1.0 / c2) as f32,
            eps: EPS as f32,
            rate: (learning_rate / c1) as f32,
        }
    }

    /// Updates one parameter `p` with gradient `g` and its moments `m`, `v`.
    #[inline]
    pub fn apply(&self, p: &mut f32, g: f32, m: &mut f32, v: &mut f32) {
        *m = *m * self.b1 + g * self.nb1;
        *v = *v * self.b2 + (g * g) * self.nb2;
        let denom = (*v * self.inv_c2).sqrt() + self.eps;
        *p -= (*m * self.rate) / denom;
    }

    /// [`AdamStep::apply`] over parameters `p`, their gradients `g` and moments `m`, `v`, side by
    /// side.
    #[inline]
    pub fn apply_all(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        for (((p, g), m), v) in p.iter_mut().zip(g).zip(m).zip(v) {
            self.apply(p, *g, m, v);
        }
    }
}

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
    pub fn new(vars: Vec<(String, Var)>, learning_rate: f64) -> Result<Adam, OptimError> {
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
    pub fn step(&mut self, grads: &GradStore) -> Result<(), OptimError> {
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
    ) -> Result<(), OptimError> {
        let bad = |reason: String| OptimError::State {
            label: label.to_owned(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn quadratic(x: &Var) -> GradStore {
        // loss = sum((x - 3)^2), gradient 2 (x - 3)
        x.as_tensor()
            .affine(1.0, -3.0)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
    }

    #[test]
    fn first_step_moves_each_coordinate_by_the_learning_rate() {
        // Bias correction makes Adam's first step lr * g / |g| whatever the gradient's size.
        let x = Var::from_slice(&[0.0f32, 10.0], 2, &Device::Cpu).unwrap();
        let mut adam = Adam::new(vec![("x".into(), x.clone())], 0.1).unwrap();
        adam.step(&quadratic(&x)).unwrap();
        let v = x.as_tensor().to_vec1::<f32>().unwrap();
        assert!(
            (v[0] - 0.1).abs() < 1e-6 && (v[1] - 9.9).abs() < 1e-6,
            "{v:?}"
        );
        assert_eq!(adam.steps(), 1);
    }

    #[test]
    fn a_restored_state_continues_exactly_where_it_stopped() {
        let run = |split: Option<usize>| {
            let x = Var::from_slice(&[0.0f32, 10.0], 2, &Device::Cpu).unwrap();
            let mut adam = Adam::new(vec![("x".into(), x.clone())], 0.1).unwrap();
            for k in 0..6 {
                if split == Some(k) {
                    let saved: HashMap<_, _> = adam.state().into_iter().collect();
                    let steps = adam.steps();
                    adam = Adam::new(vec![("x".into(), x.clone())], 0.1).unwrap();
                    adam.load_state(&saved, steps, "memory").unwrap();
                }
                adam.step(&quadratic(&x)).unwrap();
            }
            x.as_tensor().to_vec1::<f32>().unwrap()
        };
        assert_eq!(run(None), run(Some(3)));
        // Fresh moments at step 3 would take different steps.
        let x = Var::from_slice(&[0.0f32, 10.0], 2, &Device::Cpu).unwrap();
        let mut a = Adam::new(vec![("x".into(), x.clone())], 0.1).unwrap();
        for k in 0..6 {
            if k == 3 {
                a = Adam::new(vec![("x".into(), x.clone())], 0.1).unwrap();
            }
            a.step(&quadratic(&x)).unwrap();
        }
        assert_ne!(x.as_tensor().to_vec1::<f32>().unwrap(), run(None));
    }

    #[test]
    fn a_state_of_another_shape_is_refused_by_name() {
        let x = Var::from_slice(&[0.0f32, 1.0], 2, &Device::Cpu).unwrap();
        let mut adam = Adam::new(vec![("x".into(), x)], 0.1).unwrap();
        let wrong = Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap();
        let saved: HashMap<_, _> = [("m.x".to_owned(), wrong.clone()), ("v.x".to_owned(), wrong)]
            .into_iter()
            .collect();
        let err = adam
            .load_state(&saved, 1, "opt.safetensors")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("opt.safetensors") && err.contains("m.x"),
            "{err}"
        );
    }
}
