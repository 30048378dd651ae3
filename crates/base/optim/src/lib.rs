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

/// The saved moment `<prefix>.<name>` of `tensors`, which must have `dims`; `label` names the
/// source in errors.
fn moment<'t>(
    tensors: &'t HashMap<String, Tensor>,
    prefix: &str,
    name: &str,
    dims: &[usize],
    label: &str,
) -> Result<&'t Tensor, OptimError> {
    let bad = |reason: String| OptimError::State {
        label: label.to_owned(),
        reason,
    };
    let key = format!("{prefix}.{name}");
    let t = tensors
        .get(&key)
        .ok_or_else(|| bad(format!("optimiser moment `{key}` missing")))?;
    if t.dims() != dims {
        return Err(bad(format!(
            "optimiser moment `{key}` has shape {:?}, the variable {dims:?}",
            t.dims()
        )));
    }
    Ok(t)
}

/// Adam's moments for named parameters kept outside candle as flat vectors in candle's
/// row-major order (the CPU update paths of `gentrack-flow` and `gentrack-tmr`), with the step
/// count; saved and restored under [`Adam::state`]'s names and shapes, so a state moves between
/// such a path and [`Adam`] unchanged.
#[derive(Debug, Clone)]
pub struct FlatMoments {
    names: Vec<String>,
    shapes: Vec<Vec<usize>>,
    pub m: Vec<Vec<f32>>,
    pub v: Vec<Vec<f32>>,
    pub steps: usize,
}

impl FlatMoments {
    /// Zero moments for parameters `names` of `shapes`, no step taken.
    pub fn new(names: Vec<String>, shapes: Vec<Vec<usize>>) -> FlatMoments {
        let zeros = || -> Vec<Vec<f32>> {
            shapes
                .iter()
                .map(|s| vec![0.0; s.iter().product()])
                .collect()
        };
        FlatMoments {
            m: zeros(),
            v: zeros(),
            names,
            shapes,
            steps: 0,
        }
    }

    /// The parameters' names, in order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Their shapes.
    pub fn shapes(&self) -> &[Vec<usize>] {
        &self.shapes
    }

    /// One Adam step at `learning_rate` on `params` with their `grads` (both in these moments'
    /// order and layout), each loop at the CPU's widest vector width; parameters whose
    /// `skip(k)` is true keep their values and moments (a variable outside the step's graph,
    /// as [`Adam::step`] leaves one without a gradient).
    pub fn step(
        &mut self,
        learning_rate: f64,
        params: &mut [Vec<f32>],
        grads: &[Vec<f32>],
        skip: impl Fn(usize) -> bool,
    ) {
        struct Update<'a> {
            adam: AdamStep,
            p: &'a mut [f32],
            g: &'a [f32],
            m: &'a mut [f32],
            v: &'a mut [f32],
        }
        impl gentrack_mlp::Wide for Update<'_> {
            type Output = ();
            #[inline(always)]
            fn run(self) {
                self.adam.apply_all(self.p, self.g, self.m, self.v);
            }
        }
        self.steps += 1;
        let adam = AdamStep::new(learning_rate, self.steps);
        for (k, (((p, g), m), v)) in params
            .iter_mut()
            .zip(grads)
            .zip(&mut self.m)
            .zip(&mut self.v)
            .enumerate()
        {
            if !skip(k) {
                gentrack_mlp::widest(Update { adam, p, g, m, v });
            }
        }
    }

    /// The moments named `m.<name>` and `v.<name>` ([`Adam::state`]'s form).
    pub fn state(&self, device: &candle_core::Device) -> Result<Vec<(String, Tensor)>, OptimError> {
        let mut out = Vec::with_capacity(2 * self.names.len());
        for (k, name) in self.names.iter().enumerate() {
            let shape = &self.shapes[k][..];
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

    /// Restores moments saved by [`FlatMoments::state`] or [`Adam::state`] after `steps`
    /// steps; every parameter must have both, of its shape. `label` names the source in errors.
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
        for (k, name) in self.names.iter().enumerate() {
            for (prefix, out) in [("m", &mut self.m[k]), ("v", &mut self.v[k])] {
                let key = format!("{prefix}.{name}");
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| bad(format!("optimiser moment `{key}` missing")))?;
                if t.dims() != &self.shapes[k][..] {
                    return Err(bad(format!(
                        "optimiser moment `{key}` has shape {:?}, the variable {:?}",
                        t.dims(),
                        self.shapes[k]
                    )));
                }
                *out = t
                    .flatten_all()?
                    .to_dtype(candle_core::DType::F32)?
                    .to_vec1()?;
            }
        }
        self.steps = steps;
        Ok(())
    }
}

/// The optimiser over named variables.
pub struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: usize,
    pub learning_rate: f64,
    /// Each variable's rate as a multiple of `learning_rate`.
    rate_scales: Vec<f64>,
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
        let rate_scales = vec![1.0; vars.len()];
        Ok(Adam {
            vars,
            m,
            v,
            step: 0,
            learning_rate,
            rate_scales,
        })
    }

    /// Steps the variable `name` at `scale` times the learning rate from now on; false when no
    /// variable has that name.
    pub fn set_rate_scale(&mut self, name: &str, scale: f64) -> bool {
        match self.vars.iter().position(|(n, _)| n == name) {
            Some(k) => {
                self.rate_scales[k] = scale;
                true
            }
            None => false,
        }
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
            let rate = self.learning_rate * self.rate_scales[k];
            let delta = m.affine(rate / c1, 0.0)?.div(&denom)?;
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
        let mut m = Vec::with_capacity(self.vars.len());
        let mut v = Vec::with_capacity(self.vars.len());
        for (name, var) in &self.vars {
            for (prefix, out) in [("m", &mut m), ("v", &mut v)] {
                let t = moment(tensors, prefix, name, var.dims(), label)?;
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

    #[test]
    fn flat_moments_and_adam_read_each_others_state() {
        // Two Adam steps through candle, their state into flat moments and back, unchanged.
        let x = Var::from_vec(vec![0.0f32, 1.0, -2.0, 5.0], (2, 2), &Device::Cpu).unwrap();
        let mut adam = Adam::new(vec![("x".into(), x.clone())], 0.1).unwrap();
        adam.step(&quadratic(&x)).unwrap();
        adam.step(&quadratic(&x)).unwrap();
        let saved: HashMap<String, Tensor> = adam.state().into_iter().collect();
        let mut flat = FlatMoments::new(vec!["x".into()], vec![vec![2, 2]]);
        flat.load_state(&saved, 2, "adam").unwrap();
        assert_eq!(flat.steps, 2);
        assert_eq!(
            flat.m[0],
            saved["m.x"]
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        );
        let back: HashMap<String, Tensor> = flat.state(&Device::Cpu).unwrap().into_iter().collect();
        let mut again = Adam::new(vec![("x".into(), x)], 0.1).unwrap();
        again.load_state(&back, 2, "flat").unwrap();
        assert_eq!(
            again.state()[1].1.to_vec2::<f32>().unwrap(),
            saved["v.x"].to_vec2::<f32>().unwrap()
        );
        // A moment of another shape is refused by name.
        let mut wrong = FlatMoments::new(vec!["x".into()], vec![vec![4]]);
        let err = wrong.load_state(&saved, 2, "adam").unwrap_err().to_string();
        assert!(err.contains("adam") && err.contains("m.x"), "{err}");
    }
}
