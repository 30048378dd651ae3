//! The crate's tests: sampler correctness on an analytic field, log-probabilities, training,
//! padding invariance, checkpoints and determinism.

use std::collections::HashMap;

use candle_core::{Device, Tensor};

use gentrack_device::Backend;
use gentrack_motion::Motion38;
use gentrack_rng::Noise;

use crate::sample::{self, HALF_LN_2PI, Padding, SdeConfig, Solver, VelocityField};
use crate::train::optimiser_path;
use crate::{
    FlowConfig, FlowExample, FlowModel, FlowTrainer, FrameStats, Generator, GuidanceInterval,
    PromptEmbedding, Result, SampleOptions, TextBatch, flow_matching_loss,
};

const DIM: usize = 38;

fn tiny() -> FlowConfig {
    FlowConfig {
        d_model: 80,
        layers: 2,
        heads: 2,
        ff_mult: 2,
        patch: 2,
        max_frames: 32,
        ..FlowConfig::default()
    }
}

/// Sets every variable to small random values, so that the zero-initialised gates and head of
/// a fresh model do not make the velocity trivially zero.
fn randomise(model: &FlowModel, seed: u64) {
    let mut noise = Noise::new(seed);
    for (_, var) in model.vars() {
        let v: Vec<f32> = (0..var.elem_count())
            .map(|_| (0.15 * noise.normal()) as f32)
            .collect();
        var.set(&Tensor::from_vec(v, var.dims(), var.device()).unwrap())
            .unwrap();
    }
}

fn unit_text(seed: u64) -> Vec<f32> {
    let mut n = Noise::new(seed);
    let v: Vec<f64> = (0..384).map(|_| n.normal()).collect();
    let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    v.iter().map(|x| (x / norm) as f32).collect()
}

fn random_frames(len: usize, seed: u64) -> Vec<[f32; DIM]> {
    let mut n = Noise::new(seed);
    (0..len)
        .map(|_| std::array::from_fn(|_| n.normal() as f32))
        .collect()
}

fn frames_tensor(clips: &[Vec<[f32; DIM]>], padding: &Padding, fill: f32) -> Tensor {
    let t = padding.frames();
    let mut v = vec![fill; clips.len() * t * DIM];
    for (b, c) in clips.iter().enumerate() {
        for (i, f) in c.iter().enumerate() {
            v[(b * t + i) * DIM..][..DIM].copy_from_slice(f);
        }
    }
    Tensor::from_vec(v, (clips.len(), t, DIM), &Device::Cpu).unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
        .iter()
        .fold(0.0, |m, v| m.max(v.abs()))
}

fn vars_bits(model: &FlowModel) -> Vec<Vec<u32>> {
    model
        .vars()
        .iter()
        .map(|(_, v)| {
            v.as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
                .iter()
                .map(|x| x.to_bits())
                .collect()
        })
        .collect()
}

// --- The samplers on an analytic field ---------------------------------------------------------

/// The exact rectified-flow velocity of 1-D Gaussian data `x0 ~ N(mu, sigma^2)`: `x_s` is
/// Gaussian with mean `m = (1 - s) mu` and variance `V = (1 - s)^2 sigma^2 + s^2`, and
/// `v = E[eps - x0 | x_s = x] = (s - (1 - s) sigma^2) / V (x - m) - mu`.
struct GaussianField {
    mu: f64,
    sigma: f64,
}

impl VelocityField for GaussianField {
    type Cond = ();

    fn velocity(&self, x: &Tensor, s: &Tensor, _: &(), _: &Tensor) -> Result<Tensor> {
        let (b, t, d) = x.dims3()?;
        let s = s.to_vec1::<f32>()?;
        let (mut gain, mut offset) = (Vec::new(), Vec::new());
        for &s in &s {
            let s = s as f64;
            let var = (1.0 - s).powi(2) * self.sigma.powi(2) + s * s;
            let k = (s - (1.0 - s) * self.sigma.powi(2)) / var;
            gain.push(k as f32);
            offset.push((-k * (1.0 - s) * self.mu - self.mu) as f32);
        }
        let gain = Tensor::from_vec(gain, (b, 1, 1), x.device())?;
        let offset = Tensor::from_vec(offset, (b, 1, 1), x.device())?;
        Ok(x.broadcast_mul(&gain)?
            .broadcast_add(&offset)?
            .broadcast_as((b, t, d))?
            .contiguous()?)
    }
}

fn mean_std(x: &Tensor) -> (f64, f64) {
    let v: Vec<f64> = x
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
        .iter()
        .map(|&v| v as f64)
        .collect();
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

#[test]
fn sde_and_ode_both_end_at_the_data_distribution_of_an_analytic_field() {
    let field = GaussianField {
        mu: 1.5,
        sigma: 0.5,
    };
    let n = 20_000;
    let padding = Padding::new(&vec![1; n], 1, &Device::Cpu).unwrap();
    // Standard errors of the sample mean and std of N(mu, sigma^2).
    let (se_mean, se_std) = (
        field.sigma / (n as f64).sqrt(),
        field.sigma / (2.0 * n as f64).sqrt(),
    );
    let check = |what: &str, x: &Tensor| {
        let (m, s) = mean_std(x);
        assert!(
            (m - field.mu).abs() < 4.0 * se_mean && (s - field.sigma).abs() < 4.0 * se_std,
            "{what}: mean {m} std {s}, want {} {} (se {se_mean:.4} {se_std:.4})",
            field.mu,
            field.sigma
        );
    };
    let mut streams = sample::streams(1, n);
    let x1 = padding.gaussian(&mut streams, 1).unwrap();
    let heun = sample::ode(&field, &(), &x1, &padding, 40, Solver::Heun).unwrap();
    check("ODE (Heun, 40 steps)", &heun);
    let euler = sample::ode(&field, &(), &x1, &padding, 200, Solver::Euler).unwrap();
    check("ODE (Euler, 200 steps)", &euler);
    // Every step, every step but the last, and Flow-GRPO-Fast's window of SDE steps between
    // ODE steps: each kind of step keeps the marginals, so every mix does.
    let window = Some(sample::SdeWindow { start: 30, len: 20 });
    for (deterministic_last, window) in [(true, None), (false, None), (true, window)] {
        let config = SdeConfig {
            steps: 100,
            noise_level: 0.7,
            deterministic_last,
            window,
        };
        let traj = sample::sde(&field, &(), &x1, &padding, &config, &mut streams).unwrap();
        let stochastic: Vec<usize> = (0..100).filter(|&k| traj.steps[k].stochastic).collect();
        let want: Vec<usize> = match window {
            Some(_) => (30..50).collect(),
            None => (0..100 - usize::from(deterministic_last)).collect(),
        };
        assert_eq!(stochastic, want, "the stochastic steps");
        check(
            &format!("SDE (100 steps, deterministic last {deterministic_last}, window {window:?})"),
            traj.sample(),
        );
        // The SDE is not the ODE in disguise: particles end far from their ODE images.
        let (moved, _) = mean_std(&(traj.sample() - &heun).unwrap().abs().unwrap());
        assert!(moved > 0.1, "SDE particles stay on ODE paths: {moved}");
    }
    // Without the drift correction the same noise inflates the spread: the check has teeth.
    let config = SdeConfig {
        steps: 100,
        ..SdeConfig::default()
    };
    let mut x = x1.clone();
    for k in 0..config.steps {
        let grid = sample::schedule(config.steps);
        let (s, dt) = (grid[k], grid[k + 1] - grid[k]);
        let level = Tensor::full(s as f32, n, &Device::Cpu).unwrap();
        let v = field.velocity(&x, &level, &(), padding.mask()).unwrap();
        let std = sample::sde_diffusion(0.7, s, dt) * (-dt).sqrt();
        let eps = padding.gaussian(&mut streams, 1).unwrap();
        x = ((&x + v.affine(dt, 0.0).unwrap()).unwrap() + eps.affine(std, 0.0).unwrap()).unwrap();
    }
    let (_, s) = mean_std(&x);
    assert!(s > 1.5 * field.sigma, "uncorrected SDE std {s}");
}

// --- SDE log-probabilities on the network --------------------------------------------------------

fn randomised_generator(seed: u64) -> Generator {
    let g = Generator::new(tiny(), FrameStats::identity(), &Device::Cpu, seed).unwrap();
    randomise(&g.model, seed + 100);
    g
}

#[test]
fn samples_carry_no_autograd_graph() {
    // A sample that kept its graph would hold every step's activations alive (50 steps of a batch
    // of 32 once exhausted 24 GiB) and would leak gradients into a later update.
    let g = randomised_generator(5);
    let texts = [unit_text(1), unit_text(2)];
    let padding = g.padding(&[9, 14]).unwrap();
    let cond = g
        .model
        .prepare(&g.text_batch(&texts).unwrap(), 2.0)
        .unwrap();
    let x1 = padding.gaussian(&mut sample::streams(1, 2), DIM).unwrap();
    let first = &g.model.vars()[0].1;
    for solver in [Solver::Euler, Solver::Heun] {
        let x0 = sample::ode(&g.model, &cond, &x1, &padding, 3, solver).unwrap();
        let grads = x0.sum_all().unwrap().backward().unwrap();
        assert!(
            grads.get(first.as_tensor()).is_none(),
            "{solver:?} sample has a graph"
        );
    }
    let out = g
        .sample_sde(&texts, &[9, 14], &SdeConfig::default(), 1.0, 2)
        .unwrap();
    for step in &out.trajectory.steps {
        for t in [&step.x_next, &step.mean, &step.log_prob] {
            let grads = t.sum_all().unwrap().backward().unwrap();
            assert!(
                grads.get(first.as_tensor()).is_none(),
                "a recorded SDE value has a graph"
            );
        }
    }
}

#[test]
fn sde_log_probs_are_the_density_of_the_sample_actually_drawn() {
    let g = randomised_generator(3);
    let texts = [unit_text(1), unit_text(2)];
    let lengths = [9, 14];
    let out = g
        .sample_sde(&texts, &lengths, &SdeConfig::default(), 1.5, 11)
        .unwrap();
    let steps = &out.trajectory.steps;
    assert_eq!(steps.len(), 10);
    assert!(steps[..9].iter().all(|s| s.stochastic) && !steps[9].stochastic);
    let t = out.padding.frames();
    let mut z2 = (0.0, 0usize);
    for step in &steps[..9] {
        let x = step.x_next.to_vec3::<f32>().unwrap();
        let m = step.mean.to_vec3::<f32>().unwrap();
        let lp = step.log_prob.to_vec1::<f32>().unwrap();
        assert!(step.std > 0.0 && step.dt < 0.0);
        for (b, &len) in lengths.iter().enumerate() {
            let mut want = 0.0f64;
            for i in 0..t {
                for k in 0..DIM {
                    let (xv, mv) = (x[b][i][k] as f64, m[b][i][k] as f64);
                    if i >= len {
                        assert_eq!((xv, mv), (0.0, 0.0), "padding must stay zero");
                        continue;
                    }
                    let z = (xv - mv) / step.std;
                    want += -0.5 * z * z - step.std.ln() - HALF_LN_2PI;
                    z2.0 += z * z;
                    z2.1 += 1;
                }
            }
            let got = lp[b] as f64;
            assert!(
                (got - want).abs() < 1e-4 * want.abs().max(1.0),
                "step s={} clip {b}: log-prob {got}, density {want}",
                step.s
            );
        }
    }
    // The residuals are standard normal once divided by the std that was returned.
    let var = z2.0 / z2.1 as f64;
    assert!((var - 1.0).abs() < 0.05, "residual variance {var}");
    // The first step's std follows flow_grpo's rule at s = 1: a sqrt(1 / -dt) sqrt(-dt) = a.
    assert!((steps[0].std - 0.7).abs() < 1e-12, "{}", steps[0].std);
    // Consecutive steps chain.
    let (a, b) = (&steps[3].x_next, &steps[4].x);
    assert_eq!(max_abs_diff(a, b), 0.0);
    assert_eq!(out.motions[1].data.len(), 14);
}

#[test]
fn recomputed_log_probs_under_unchanged_weights_give_a_ratio_of_one() {
    let g = randomised_generator(5);
    let texts = [unit_text(3), unit_text(4), unit_text(3)];
    let lengths = [12, 7, 10];
    let config = SdeConfig::default();
    let out = g.sample_sde(&texts, &lengths, &config, 2.0, 9).unwrap();
    for (k, step) in out.trajectory.steps.iter().enumerate() {
        if !step.stochastic {
            assert!(out.recompute(&g.model, k).is_err());
            continue;
        }
        let (mean, lp) = out.recompute(&g.model, k).unwrap();
        let (a, b) = (
            lp.to_vec1::<f32>().unwrap(),
            step.log_prob.to_vec1::<f32>().unwrap(),
        );
        for (x, y) in a.iter().zip(&b) {
            let ratio = ((x - y) as f64).exp();
            assert!(
                (ratio - 1.0).abs() < 1e-5,
                "ratio {ratio} at s = {}",
                step.s
            );
        }
        let kl = sample::kl_to_reference(&mean, &step.mean, step.std, &out.padding)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert!(kl.iter().all(|&k| k.abs() < 1e-6), "{kl:?}");
    }
    // The recomputation is differentiable, and a changed model changes it and its KL.
    let step = &out.trajectory.steps[4];
    let (mean, lp) = out.recompute(&g.model, 4).unwrap();
    let grads = lp.sum_all().unwrap().backward().unwrap();
    let with_grad = g
        .model
        .vars()
        .iter()
        .filter(|(_, v)| grads.get(v.as_tensor()).is_some())
        .count();
    assert!(
        with_grad > g.model.vars().len() / 2,
        "{with_grad} variables with a gradient"
    );
    let reference = randomised_generator(6);
    let (mean_ref, _) = out.recompute(&reference.model, 4).unwrap();
    let kl = sample::kl_to_reference(&mean, &mean_ref, step.std, &out.padding)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let (m, r) = (
        mean.to_vec3::<f32>().unwrap(),
        mean_ref.to_vec3::<f32>().unwrap(),
    );
    for (b, &len) in lengths.iter().enumerate() {
        let want: f64 = (0..len)
            .flat_map(|i| (0..DIM).map(move |k| (i, k)))
            .map(|(i, k)| ((m[b][i][k] - r[b][i][k]) as f64).powi(2))
            .sum::<f64>()
            / (2.0 * step.std * step.std);
        assert!(
            want > 0.0 && ((kl[b] as f64) - want).abs() < 1e-4 * want,
            "{} {want}",
            kl[b]
        );
    }
}

// --- The network -------------------------------------------------------------------------------

#[test]
fn the_velocity_of_valid_frames_ignores_padding() {
    let model = FlowModel::new(tiny(), &Device::Cpu, 1).unwrap();
    randomise(&model, 2);
    let a = random_frames(7, 1);
    let b = random_frames(20, 2);
    let text = Tensor::from_vec(
        [unit_text(1), unit_text(2)].concat(),
        (2, 384),
        &Device::Cpu,
    )
    .unwrap();
    let alone = Padding::new(&[7], 2, &Device::Cpu).unwrap();
    let v_alone = model
        .velocity(
            &frames_tensor(std::slice::from_ref(&a), &alone, 0.0),
            &Tensor::new(&[0.4f32], &Device::Cpu).unwrap(),
            &TextBatch::pooled(text.narrow(0, 0, 1).unwrap()),
            alone.mask(),
        )
        .unwrap()
        .to_vec3::<f32>()
        .unwrap();
    // The same clip beside a longer one, its padding full of large numbers.
    let both = Padding::new(&[7, 20], 2, &Device::Cpu).unwrap();
    let v_both = model
        .velocity(
            &frames_tensor(&[a, b], &both, 50.0),
            &Tensor::new(&[0.4f32, 0.9], &Device::Cpu).unwrap(),
            &TextBatch::pooled(text.clone()),
            both.mask(),
        )
        .unwrap()
        .to_vec3::<f32>()
        .unwrap();
    let mut scale = 0.0f32;
    for i in 0..7 {
        for k in 0..DIM {
            let (x, y) = (v_alone[0][i][k], v_both[0][i][k]);
            assert!(
                (x - y).abs() < 1e-5 * (1.0 + x.abs()),
                "frame {i} dim {k}: {x} {y}"
            );
            scale = scale.max(x.abs());
        }
    }
    assert!(scale > 0.1, "a trivial velocity proves nothing: {scale}");
    assert!(v_both[0][7..].iter().flatten().all(|&v| v == 0.0));
    assert!(v_alone[0][7].iter().all(|&v| v == 0.0));
}

#[test]
fn the_loss_of_a_clip_ignores_padding_and_the_rest_of_the_batch() {
    let model = FlowModel::new(tiny(), &Device::Cpu, 4).unwrap();
    randomise(&model, 5);
    let a = FlowExample {
        frames: random_frames(9, 7),
        text: unit_text(7),
        tokens: Vec::new(),
    };
    let b = FlowExample {
        frames: random_frames(24, 8),
        text: unit_text(8),
        tokens: Vec::new(),
    };
    let alone = flow_matching_loss(&model, std::slice::from_ref(&a), 42).unwrap();
    let both = flow_matching_loss(&model, &[a, b], 42).unwrap();
    let (x, y) = (
        alone.per_clip.to_vec1::<f32>().unwrap()[0],
        both.per_clip.to_vec1::<f32>().unwrap(),
    );
    assert!((x - y[0]).abs() < 1e-5 * x, "{x} vs {}", y[0]);
    assert_eq!(alone.total.to_scalar::<f32>().unwrap(), x);
    // The batch total weighs clips by their frames.
    let total = both.total.to_scalar::<f32>().unwrap();
    let want = (9.0 * y[0] + 24.0 * y[1]) / 33.0;
    assert!((total - want).abs() < 1e-5 * want, "{total} {want}");
}

#[test]
fn guided_velocity_combines_the_two_branches_of_one_batched_pass() {
    let model = FlowModel::new(tiny(), &Device::Cpu, 8).unwrap();
    randomise(&model, 9);
    let padding = Padding::new(&[6, 10], 2, &Device::Cpu).unwrap();
    let x = frames_tensor(&[random_frames(6, 1), random_frames(10, 2)], &padding, 0.0);
    let s = Tensor::new(&[0.3f32, 0.7], &Device::Cpu).unwrap();
    let text = Tensor::from_vec(
        [unit_text(5), unit_text(6)].concat(),
        (2, 384),
        &Device::Cpu,
    )
    .unwrap();
    let text = TextBatch::pooled(text);
    let w = 2.5;
    let guided = model
        .guided_velocity(&x, &s, &model.prepare(&text, w).unwrap(), padding.mask())
        .unwrap();
    let vc = model.velocity(&x, &s, &text, padding.mask()).unwrap();
    let null = model.project(&text, &[true, true]).unwrap();
    let vu = model.forward(&x, &s, &null, padding.mask()).unwrap();
    let want = ((&vc - &vu).unwrap().affine(w, 0.0).unwrap() + &vu).unwrap();
    let diff = max_abs_diff(&guided, &want);
    let scale = max_abs_diff(&want, &want.zeros_like().unwrap());
    assert!(
        scale > 0.1 && diff < 1e-5 * scale,
        "{diff} at scale {scale}"
    );
    // w = 1 is the conditional velocity itself.
    let plain = model
        .guided_velocity(&x, &s, &model.prepare(&text, 1.0).unwrap(), padding.mask())
        .unwrap();
    assert_eq!(max_abs_diff(&plain, &vc), 0.0);
}

// --- Training ----------------------------------------------------------------------------------

/// Four short synthetic clips, distinct in every dimension, each with its own text.
fn four_clips() -> Vec<FlowExample> {
    (0..4)
        .map(|c| {
            let len = 10 + 2 * c;
            let frames = (0..len)
                .map(|t| {
                    std::array::from_fn(|k| {
                        let phase = k as f32 * 0.7 + c as f32 * 1.9;
                        (0.35 * t as f32 * (1.0 + 0.25 * c as f32) + phase).sin()
                            + 0.4 * (c as f32 - 1.5)
                    })
                })
                .collect();
            FlowExample {
                frames,
                text: unit_text(20 + c as u64),
                tokens: Vec::new(),
            }
        })
        .collect()
}

#[test]
fn a_tiny_model_overfits_four_clips_and_samples_each_from_its_text() {
    let clips = four_clips();
    let g = Generator::new(tiny(), FrameStats::identity(), &Device::Cpu, 1).unwrap();
    let mut trainer = FlowTrainer::new(g, 3e-3, 2).unwrap();
    let losses: Vec<f32> = (0..600)
        .map(|_| trainer.train_step(&clips).unwrap())
        .collect();
    let early = losses[..10].iter().sum::<f32>() / 10.0;
    let late = losses[losses.len() - 50..].iter().sum::<f32>() / 50.0;
    assert!(late * 5.0 < early, "loss {early} -> {late}");
    assert_eq!(trainer.steps(), losses.len());

    let g = trainer.generator();
    let lengths: Vec<usize> = clips.iter().map(|c| c.frames.len()).collect();
    let texts: Vec<&[f32]> = clips.iter().map(|c| &c.text[..]).collect();
    let cond = g
        .model
        .prepare(&g.text_batch(&texts).unwrap(), 1.0)
        .unwrap();
    let padding = g.padding(&lengths).unwrap();
    let x1 = padding.gaussian(&mut sample::streams(3, 4), DIM).unwrap();
    let x0 = sample::ode(&g.model, &cond, &x1, &padding, 20, Solver::Euler)
        .unwrap()
        .to_vec3::<f32>()
        .unwrap();
    for (b, clip) in clips.iter().enumerate() {
        let dist = |other: &FlowExample| {
            let n = other.frames.len().min(clip.frames.len());
            let sq: f32 = (0..n)
                .flat_map(|i| (0..DIM).map(move |k| (i, k)))
                .map(|(i, k)| (x0[b][i][k] - other.frames[i][k]).powi(2))
                .sum();
            sq / (n * DIM) as f32
        };
        let own = dist(clip);
        let nearest_other = clips
            .iter()
            .enumerate()
            .filter(|(o, _)| *o != b)
            .map(|(_, o)| dist(o))
            .fold(f32::INFINITY, f32::min);
        assert!(
            own < 0.2 * nearest_other,
            "clip {b}: {own} to its own clip, {nearest_other} to the nearest other"
        );
    }
}

#[test]
fn a_resumed_run_continues_exactly_where_it_stopped() {
    let clips = four_clips();
    let fresh = || {
        let g = Generator::new(tiny(), FrameStats::identity(), &Device::Cpu, 4).unwrap();
        FlowTrainer::new(g, 2e-3, 5).unwrap()
    };
    let mut straight = fresh();
    let losses: Vec<f32> = (0..6)
        .map(|_| straight.train_step(&clips).unwrap())
        .collect();

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gen.safetensors");
    let mut first = fresh();
    for _ in 0..3 {
        first.train_step(&clips).unwrap();
    }
    first
        .save(&path, "gentrack train-generator", Some("abc123"))
        .unwrap();
    assert!(optimiser_path(&path).exists());
    let mut resumed = FlowTrainer::resume(&path, &Device::Cpu).unwrap();
    assert_eq!((resumed.steps(), resumed.seed()), (3, 5));
    let rest: Vec<f32> = (0..3)
        .map(|_| resumed.train_step(&clips).unwrap())
        .collect();
    assert_eq!(rest, losses[3..]);
    assert_eq!(
        vars_bits(&resumed.generator().model),
        vars_bits(&straight.generator().model)
    );
    // The steps' time is recorded and the resumed stretch adds to it.
    let saved = Generator::load(&path, &Device::Cpu).unwrap().provenance;
    assert_eq!(
        saved.train_wall_s,
        first.generator().provenance.train_wall_s
    );
    assert!(saved.train_wall_s > 0.0);
    assert!(resumed.generator().provenance.train_wall_s > saved.train_wall_s);
    // Fresh moments at the same step would not continue the same way.
    let g = Generator::load(&path, &Device::Cpu).unwrap();
    let mut restarted = FlowTrainer::new(g, 2e-3, 5).unwrap();
    let zeros: HashMap<String, Tensor> = restarted
        .optimiser()
        .unwrap()
        .state()
        .into_iter()
        .map(|(k, t)| (k, t.zeros_like().unwrap()))
        .collect();
    restarted
        .optimiser()
        .unwrap()
        .load_state(&zeros, 3, "fresh")
        .unwrap();
    for _ in 0..3 {
        restarted.train_step(&clips).unwrap();
    }
    assert_ne!(
        vars_bits(&restarted.generator().model),
        vars_bits(&straight.generator().model)
    );
}

// --- Checkpoints -------------------------------------------------------------------------------

fn some_stats() -> FrameStats {
    let m = |v: f64| Motion38 {
        fps: 30.0,
        data: (0..5)
            .map(|t| std::array::from_fn(|k| v * (t * k) as f64 * 0.01 + k as f64))
            .collect(),
    };
    FrameStats::from_motions(&[m(1.0), m(-2.0)])
}

#[test]
fn a_saved_generator_loads_with_identical_velocities_and_metadata() {
    let mut g = Generator::new(tiny(), some_stats(), &Device::Cpu, 7).unwrap();
    randomise(&g.model, 8);
    g.provenance.command = "gentrack train-generator --steps 3".into();
    g.provenance.steps = 3;
    g.provenance.git_revision = Some("deadbeef".into());
    g.provenance.train_wall_s = 12.345_678;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.safetensors");
    g.save(&path).unwrap();
    let back = Generator::load_expecting(&path, &tiny(), &Device::Cpu).unwrap();
    assert_eq!(back.stats, g.stats);
    assert_eq!(back.provenance, g.provenance);
    assert_eq!(back.config(), g.config());
    assert_eq!(vars_bits(&back.model), vars_bits(&g.model));
    let opts = SampleOptions {
        steps: 4,
        solver: Solver::Heun,
        guidance: 2.0,
        seed: 3,
        ..SampleOptions::default()
    };
    let texts = [unit_text(1)];
    assert_eq!(
        g.sample(&texts, &[11], &opts).unwrap(),
        back.sample(&texts, &[11], &opts).unwrap()
    );
    let meta = crate::generator::read_metadata(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(meta["frame_layout"], "dx,dy,z,r6,q29");
    assert_eq!(meta["fps"], "30");
    assert_eq!(meta["seed"], "7");
}

/// Rewrites the file at `path` with one metadata entry changed.
fn edit_metadata(path: &std::path::Path, key: &str, value: &str) {
    let bytes = std::fs::read(path).unwrap();
    let mut meta = crate::generator::read_metadata(&bytes).unwrap();
    meta.insert(key.into(), value.into());
    let tensors: Vec<(String, Tensor)> =
        candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .unwrap()
            .into_iter()
            .collect();
    crate::generator::write_safetensors(path, &tensors, meta).unwrap();
}

#[test]
fn a_mismatched_checkpoint_is_refused_naming_file_and_field() {
    let g = Generator::new(tiny(), some_stats(), &Device::Cpu, 7).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.safetensors");
    let shown = path.display().to_string();
    g.save(&path).unwrap();
    let wider = FlowConfig {
        d_model: 96,
        ..tiny()
    };
    let err = Generator::load_expecting(&path, &wider, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&shown) && err.contains("`d_model`") && err.contains("96"),
        "{err}"
    );

    for (key, value, needle) in [
        ("frame_layout", "x,y,z,quat,q29", "`frame_layout`"),
        ("fps", "50", "`fps`"),
        ("format", "gentrack-flow-v0", "`format`"),
        ("config", r#"{"d_model": 80, "colour": 1}"#, "colour"),
        ("stats", r#"{"mean": [0.0], "std": [1.0]}"#, "`mean`"),
    ] {
        g.save(&path).unwrap();
        edit_metadata(&path, key, value);
        let err = Generator::load(&path, &Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(err.contains(&shown) && err.contains(needle), "{key}: {err}");
    }
    // Weights of another shape under the same names.
    let other = Generator::new(
        FlowConfig {
            ff_mult: 3,
            ..tiny()
        },
        some_stats(),
        &Device::Cpu,
        7,
    )
    .unwrap();
    other.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut meta = crate::generator::read_metadata(&bytes).unwrap();
    meta.insert("config".into(), serde_json::to_string(&tiny()).unwrap());
    let tensors: Vec<(String, Tensor)> =
        candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .unwrap()
            .into_iter()
            .collect();
    crate::generator::write_safetensors(&path, &tensors, meta).unwrap();
    let err = Generator::load(&path, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("mlp.fc1.weight") && err.contains("shape"),
        "{err}"
    );
    // An optimiser sidecar from another save.
    let mut t = FlowTrainer::new(g, 1e-3, 1).unwrap();
    t.save(&path, "x", None).unwrap();
    let side = optimiser_path(&path);
    edit_metadata(&side, "steps", "9");
    let err = FlowTrainer::resume(&path, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&side.display().to_string()) && err.contains("`steps`"),
        "{err}"
    );
}

// --- Sampling ----------------------------------------------------------------------------------

#[test]
fn ode_samples_are_bit_identical_for_a_seed_and_independent_of_the_batch() {
    let g = randomised_generator(12);
    let texts = [unit_text(1), unit_text(2), unit_text(3)];
    let lengths = [17, 30, 8];
    for solver in [Solver::Euler, Solver::Heun] {
        let opts = SampleOptions {
            steps: 5,
            solver,
            guidance: 2.0,
            seed: 77,
            ..SampleOptions::default()
        };
        let a = g.sample(&texts, &lengths, &opts).unwrap();
        let b = g.sample(&texts, &lengths, &opts).unwrap();
        let bits = |m: &[Motion38]| -> Vec<u64> {
            m.iter()
                .flat_map(|m| m.data.iter().flatten().map(|v| v.to_bits()))
                .collect()
        };
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(
            a.iter().map(|m| m.data.len()).collect::<Vec<_>>(),
            lengths.to_vec()
        );
        assert!(a.iter().all(|m| m.data[0][0] == 0.0 && m.data[0][1] == 0.0));
        let other = g
            .sample(&texts, &lengths, &SampleOptions { seed: 78, ..opts })
            .unwrap();
        assert_ne!(bits(&a), bits(&other));
        // The first prompt alone, with less padding, gives the same motion.
        let alone = g.sample(&texts[..1], &lengths[..1], &opts).unwrap();
        for (x, y) in alone[0]
            .data
            .iter()
            .flatten()
            .zip(a[0].data.iter().flatten())
        {
            assert!((x - y).abs() < 1e-4 * (1.0 + x.abs()), "{x} {y}");
        }
    }
    let err = g
        .sample(&texts[..1], &[33], &SampleOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("33"), "{err}");
}

// --- Configuration and statistics --------------------------------------------------------------

#[test]
fn stats_standardise_each_dimension_and_floor_constant_ones() {
    let stats = some_stats();
    // Dimension 0 is 0 in every frame: its std is floored.
    assert_eq!(stats.std[0], crate::STD_FLOOR);
    assert!(stats.std[10] > 0.01);
    let m = Motion38 {
        fps: 30.0,
        data: vec![[0.5; 38], [1.5; 38]],
    };
    let back = stats.denormalize(&stats.normalize(&m));
    assert_eq!((back.data[0][0], back.data[0][1]), (0.0, 0.0));
    for k in 2..38 {
        assert!((back.data[0][k] - 0.5).abs() < 1e-4 && (back.data[1][k] - 1.5).abs() < 1e-4);
    }
    assert_eq!(FrameStats::from_json(&stats.to_json()).unwrap(), stats);
    assert!(FrameStats::from_json(r#"{"mean":[0.0],"std":[1.0]}"#).is_err());
}

#[test]
fn configs_refuse_unknown_keys_and_bad_sizes() {
    let c: FlowConfig = serde_json::from_str(r#"{"d_model": 64}"#).unwrap();
    assert_eq!((c.d_model, c.layers, c.frame_dim), (64, 4, 38));
    assert!(serde_json::from_str::<FlowConfig>(r#"{"d_modle": 64}"#).is_err());
    let bad = FlowConfig {
        heads: 3,
        ..FlowConfig::default()
    };
    assert!(bad.check().unwrap_err().contains("heads"));
    let narrow = FlowConfig {
        d_model: 64,
        heads: 4,
        ..FlowConfig::default()
    };
    assert!(narrow.check().unwrap_err().contains("patch * frame_dim"));
    // Guided Euler at 10 steps doubles the passes of unguided Euler (plus one text projection).
    let c = FlowConfig::default();
    let text = (c.text_dim * c.d_model) as u64;
    assert_eq!(
        c.macs_per_sample(120, 10, 1, true) - text,
        2 * (c.macs_per_sample(120, 10, 1, false) - text)
    );
}

/// Not a check (speed lives in the bench): prints the cost of a 4-second sample with the
/// default sizes. `RAYON_NUM_THREADS=1 cargo test -p gentrack-flow -- --ignored --nocapture`.
#[test]
#[ignore]
fn print_the_speed_of_a_4_second_sample() {
    let g = Generator::new(
        FlowConfig::default(),
        FrameStats::identity(),
        &Device::Cpu,
        1,
    )
    .unwrap();
    randomise(&g.model, 2);
    let texts = [unit_text(1)];
    let padding = g.padding(&[120]).unwrap();
    let x = padding.gaussian(&mut sample::streams(1, 1), DIM).unwrap();
    let s = Tensor::new(&[0.5f32], &Device::Cpu).unwrap();
    let text = g.text_batch(&texts).unwrap();
    let cond = g.model.prepare(&text, 1.0).unwrap();
    // The fastest of several runs: the machine is shared, and other work only adds time.
    let time = |f: &mut dyn FnMut()| {
        f();
        (0..10)
            .map(|_| {
                let clock = std::time::Instant::now();
                f();
                clock.elapsed().as_secs_f64() * 1e3
            })
            .fold(f64::INFINITY, f64::min)
    };
    let forward = time(&mut || {
        g.model
            .guided_velocity(&x, &s, &cond, padding.mask())
            .unwrap();
    });
    let mut report = HashMap::new();
    for (name, solver, w) in [
        ("euler w=1", Solver::Euler, 1.0),
        ("euler w=2", Solver::Euler, 2.0),
        ("heun w=1", Solver::Heun, 1.0),
    ] {
        let opts = SampleOptions {
            steps: 10,
            solver,
            guidance: w,
            seed: 1,
            ..SampleOptions::default()
        };
        report.insert(
            name,
            time(&mut || {
                g.sample(&texts, &[120], &opts).unwrap();
            }),
        );
    }
    let macs = g.config().macs_per_forward(120);
    let gemm = gentrack_device::matmul_gflops(&Device::Cpu, 60, 128, 512, 0.3).unwrap();
    println!("gemm 60x128x512 {gemm:.1} GFLOP/s");
    println!(
        "threads {}: forward {forward:.2} ms ({:.1} GFLOP/s, {macs} MACs); 10-step samples {report:?} ms",
        candle_core::utils::get_num_threads(),
        2.0 * macs as f64 / forward / 1e6
    );
}

#[test]
fn a_weight_average_is_what_the_file_holds_and_a_resumed_run_continues_it() {
    use gentrack_device::Backend;
    let clips = four_clips();
    let flat = |model: &FlowModel| -> Vec<Vec<f32>> {
        model
            .vars()
            .iter()
            .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
            .collect()
    };
    let fresh = || {
        let g = Generator::new(tiny(), FrameStats::identity(), &Device::Cpu, 4).unwrap();
        let mut t = FlowTrainer::with_backend(g, 2e-3, 5, Backend::Cpu).unwrap();
        t.average_weights(0.9).unwrap();
        t
    };
    // The average by hand, from the raw weights after each step.
    let mut straight = fresh();
    let mut want = flat(&straight.generator().model);
    for n in 0..6 {
        straight.train_step(&clips).unwrap();
        let r = 0.9f64.min((1.0 + n as f64) / (10.0 + n as f64)) as f32;
        for (a, w) in want.iter_mut().zip(flat(&straight.generator().model)) {
            for (x, y) in a.iter_mut().zip(w) {
                *x = r * *x + (1.0 - r) * y;
            }
        }
    }
    let average = straight.average().unwrap();
    assert_eq!(average.updates, 6);
    // Plain values: an average that recorded its ops would hold every earlier one alive.
    for (name, t) in average.named(&straight.generator().model) {
        assert!(!t.track_op(), "`{name}` of the average records its graph");
    }
    let got: Vec<Vec<f32>> = average
        .named(&straight.generator().model)
        .iter()
        .map(|(_, t)| t.flatten_all().unwrap().to_vec1().unwrap())
        .collect();
    let mut moved = 0f32;
    for ((g, w), raw) in got.iter().zip(&want).zip(flat(&straight.generator().model)) {
        for ((x, y), z) in g.iter().zip(w).zip(raw) {
            assert!((x - y).abs() < 1e-6, "{x} vs {y}");
            moved = moved.max((x - z).abs());
        }
    }
    assert!(moved > 1e-5, "the average lags the raw weights");

    // Saved after 3 steps: the file holds the average; resumed, the raw weights train on and
    // the average continues, both as if never stopped.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gen.safetensors");
    let mut first = fresh();
    for _ in 0..3 {
        first.train_step(&clips).unwrap();
    }
    first.save(&path, "gentrack train generator", None).unwrap();
    let saved = Generator::load(&path, &Device::Cpu).unwrap();
    let named = first.average().unwrap().named(&first.generator().model);
    for ((_, var), (_, avg)) in saved.model.vars().iter().zip(&named) {
        let (a, b): (Vec<f32>, Vec<f32>) = (
            var.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
            avg.flatten_all().unwrap().to_vec1().unwrap(),
        );
        assert_eq!(a, b);
    }
    let mut resumed = FlowTrainer::resume_with(&path, &Device::Cpu, Backend::Cpu).unwrap();
    assert_eq!(resumed.average().unwrap().updates, 3);
    assert_eq!(
        vars_bits(&resumed.generator().model),
        vars_bits(&first.generator().model)
    );
    for _ in 0..3 {
        resumed.train_step(&clips).unwrap();
    }
    assert_eq!(
        vars_bits(&resumed.generator().model),
        vars_bits(&straight.generator().model)
    );
    let bits = |t: &FlowTrainer| -> Vec<Vec<u32>> {
        t.average()
            .unwrap()
            .named(&t.generator().model)
            .iter()
            .map(|(_, w)| {
                let v: Vec<f32> = w.flatten_all().unwrap().to_vec1().unwrap();
                v.iter().map(|x| x.to_bits()).collect()
            })
            .collect()
    };
    assert_eq!(bits(&resumed), bits(&straight));
    // A decay outside [0, 1) is refused.
    let g = Generator::new(tiny(), FrameStats::identity(), &Device::Cpu, 4).unwrap();
    let mut t = FlowTrainer::with_backend(g, 2e-3, 5, Backend::Cpu).unwrap();
    assert!(t.average_weights(1.0).is_err());
}

#[test]
fn a_time_sampling_flag_reads_back_as_it_is_written() {
    use crate::TimeSampling;
    for t in [
        TimeSampling::Uniform,
        TimeSampling::LogitNormal {
            mean: -0.5,
            std: 1.25,
        },
    ] {
        assert_eq!(t.to_string().parse::<TimeSampling>(), Ok(t));
    }
    assert_eq!(
        "logit-normal:0,1".parse::<TimeSampling>(),
        Ok(TimeSampling::LogitNormal {
            mean: 0.0,
            std: 1.0
        })
    );
    for bad in [
        "logit-normal",
        "logit-normal:0",
        "logit-normal:a,1",
        "normal",
    ] {
        let err = bad.parse::<TimeSampling>().unwrap_err();
        assert!(
            err.contains(bad) && err.contains("logit-normal:MEAN,STD"),
            "{err}"
        );
    }
}

#[test]
fn a_generator_widened_to_read_text_tokens_keeps_its_weights() {
    let g = randomised_generator(12);
    let before: HashMap<String, Vec<f32>> = g
        .model
        .vars()
        .iter()
        .map(|(n, v)| (n.clone(), v.flatten_all().unwrap().to_vec1().unwrap()))
        .collect();
    let wide = g.with_text_tokens(6, 3).unwrap();
    assert_eq!(wide.config().text_tokens, 6);
    let names: Vec<&str> = wide.model.vars().iter().map(|(n, _)| n.as_str()).collect();
    assert!(names.contains(&"text_tokens.weight") && names.contains(&"null_tokens"));
    for (name, var) in wide.model.vars() {
        if let Some(old) = before.get(name) {
            let now: Vec<f32> = var.flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(&now, old, "`{name}` kept");
        }
    }
    assert_eq!(
        names.len(),
        before.len() + 3,
        "a projection (weight, bias) and a null token"
    );
    // It samples from prompts with tokens and refuses prompts without.
    let prompt = PromptEmbedding {
        pooled: unit_text(1),
        tokens: (0..4 * 384)
            .map(|i| ((i % 7) as f32 - 3.0) / 30.0)
            .collect(),
    };
    let opts = SampleOptions {
        steps: 2,
        guidance: 2.0,
        ..SampleOptions::default()
    };
    assert_eq!(
        wide.sample(&[&prompt], &[9], &opts).unwrap()[0].data.len(),
        9
    );
    let err = wide
        .sample(&[unit_text(1)], &[9], &opts)
        .unwrap_err()
        .to_string();
    assert!(err.contains("token"), "{err}");
    // And a saved one loads as what it is.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("wide.safetensors");
    wide.save(&path).unwrap();
    let back = Generator::load(&path, &Device::Cpu).unwrap();
    assert_eq!(back.config().text_tokens, 6);
    assert_eq!(
        back.sample(&[&prompt], &[9], &opts).unwrap(),
        wide.sample(&[&prompt], &[9], &opts).unwrap()
    );
    let narrow = back.with_text_tokens(2, 0).unwrap_err().to_string();
    assert!(narrow.contains("narrowed"), "{narrow}");
}

#[test]
fn guidance_applies_only_on_its_interval_of_flow_times() {
    let g = randomised_generator(41);
    let texts = [unit_text(2), unit_text(3)];
    let guided = SampleOptions {
        steps: 6,
        guidance: 3.0,
        seed: 9,
        ..SampleOptions::default()
    };
    let at = |lo: f64, hi: f64, backend: Backend| {
        let opts = SampleOptions {
            guidance_interval: GuidanceInterval { lo, hi },
            ..guided
        };
        g.sample_on(backend, &texts, &[10, 13], &opts).unwrap()
    };
    let all = g.sample(&texts, &[10, 13], &guided).unwrap();
    let none = g
        .sample(
            &texts,
            &[10, 13],
            &SampleOptions {
                guidance: 1.0,
                ..guided
            },
        )
        .unwrap();
    assert_ne!(all, none);
    // Every level of the grid (1, 5/6, ..., 1/6) inside: the guided sample; none inside: the
    // conditional one, bit for bit.
    assert_eq!(at(0.0, 1.0, Backend::Candle), all);
    assert_eq!(at(0.0, 0.1, Backend::Candle), none);
    // Half the steps guided: neither.
    let half = at(0.5, 1.0, Backend::Candle);
    assert!(half != all && half != none);
    // The CPU path agrees (to float tolerance) on the same split.
    let cpu = at(0.5, 1.0, Backend::Cpu);
    for (a, b) in half.iter().zip(&cpu) {
        let diff = a
            .data
            .iter()
            .flatten()
            .zip(b.data.iter().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0f64, f64::max);
        assert!(diff < 1e-3, "{diff}");
    }
    // Parsed from the command line's `LO,HI`; an empty or out-of-range interval is refused.
    assert_eq!(
        "0.2, 1".parse::<GuidanceInterval>().unwrap(),
        GuidanceInterval { lo: 0.2, hi: 1.0 }
    );
    for bad in ["1,0.2", "0,1.5", "-0.1,1", "0.3", "a,b"] {
        let err = bad.parse::<GuidanceInterval>().unwrap_err().to_string();
        assert!(err.contains("guidance interval"), "{bad}: {err}");
    }
    let err = g
        .sample(
            &texts,
            &[10, 13],
            &SampleOptions {
                guidance_interval: GuidanceInterval { lo: 0.6, hi: 0.4 },
                ..guided
            },
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("0.6"), "{err}");
}

#[test]
fn held_joint_limits_keep_every_sampled_joint_inside_them() {
    use gentrack_motion::rep38::Q;
    use gentrack_robot::constants::JOINTS;
    // A randomised network under identity statistics samples joints a radian or more from the
    // mean: free, many leave the G1's limits.
    let g = randomised_generator(43);
    let texts = [unit_text(4), unit_text(5)];
    let lengths = [12, 17];
    let outside = |motions: &[Motion38]| {
        motions
            .iter()
            .flat_map(|m| &m.data)
            .flat_map(|f| {
                JOINTS
                    .iter()
                    .enumerate()
                    .map(move |(j, spec)| (spec.lower - f[Q + j]).max(f[Q + j] - spec.upper))
            })
            .filter(|&over| over > 1e-5)
            .count()
    };
    for solver in [Solver::Euler, Solver::Heun] {
        let free = SampleOptions {
            steps: 6,
            solver,
            guidance: 2.5,
            seed: 3,
            ..SampleOptions::default()
        };
        let held = SampleOptions {
            hold_joint_limits: true,
            ..free
        };
        let loose = g.sample(&texts, &lengths, &free).unwrap();
        assert!(
            outside(&loose) > 0,
            "{solver:?}: the free sample stays inside"
        );
        for backend in [Backend::Candle, Backend::Cpu] {
            let kept = g.sample_on(backend, &texts, &lengths, &held).unwrap();
            assert_eq!(outside(&kept), 0, "{solver:?} on {backend:?}");
            assert_eq!(
                kept.iter().map(|m| m.data.len()).collect::<Vec<_>>(),
                lengths
            );
        }
    }
}

#[test]
fn clean_bounds_that_clip_nothing_leave_the_ode_bit_for_bit() {
    let g = randomised_generator(44);
    let texts = [unit_text(6), unit_text(7)];
    let padding = g.padding(&[9, 14]).unwrap();
    let cond = g
        .model
        .prepare(&g.text_batch(&texts).unwrap(), 2.0)
        .unwrap();
    let x1 = padding.gaussian(&mut sample::streams(2, 2), DIM).unwrap();
    let wide = sample::CleanProjection::default()
        .with_bounds(&[-1e30; DIM], &[1e30; DIM], &Device::Cpu)
        .unwrap();
    let bits = |x: &Tensor| -> Vec<u32> {
        x.flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect()
    };
    for solver in [Solver::Euler, Solver::Heun] {
        let free = sample::ode(&g.model, &cond, &x1, &padding, 5, solver).unwrap();
        let bounded =
            sample::ode_by_level(&g.model, |_| &cond, &x1, &padding, 5, solver, &wide).unwrap();
        assert_eq!(bits(&free), bits(&bounded), "{solver:?}");
    }
    // A box upside down is refused, naming its channel.
    let mut lo = [0f32; DIM];
    lo[11] = 2.0;
    let err = sample::CleanProjection::default()
        .with_bounds(&lo, &[1.0; DIM], &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("channel 11"), "{err}");
}

#[test]
fn smoothing_keeps_constants_and_padding_and_takes_out_wobble() {
    let padding = Padding::new(&[20, 7], 2, &Device::Cpu).unwrap();
    let constant = vec![[0.7f32; DIM]; 20];
    let wobbly = random_frames(7, 3);
    let x = frames_tensor(&[constant, wobbly.clone()], &padding, 0.0);
    let smooth = sample::CleanProjection::default()
        .with_smoothing(1.5)
        .unwrap()
        .project(&x, &padding)
        .unwrap()
        .to_vec3::<f32>()
        .unwrap();
    // A constant clip is left constant to its ends (the kernel renormalises there).
    for f in &smooth[0][..20] {
        assert!(f.iter().all(|v| (v - 0.7).abs() < 1e-5), "{f:?}");
    }
    // Padding stays 0.
    assert!(smooth[1][7..].iter().flatten().all(|v| *v == 0.0));
    // Noise loses most of its second difference (what jerk grows from).
    let second = |rows: &[[f32; DIM]]| -> f64 {
        (2..rows.len())
            .flat_map(|t| (0..DIM).map(move |k| (t, k)))
            .map(|(t, k)| f64::from(rows[t][k] - 2.0 * rows[t - 1][k] + rows[t - 2][k]).powi(2))
            .sum()
    };
    let after: Vec<[f32; DIM]> = smooth[1][..7]
        .iter()
        .map(|f| std::array::from_fn(|k| f[k]))
        .collect();
    assert!(
        second(&after) < 0.1 * second(&wobbly),
        "{} against {}",
        second(&after),
        second(&wobbly)
    );
    for bad in [-1.0, f64::NAN, f64::INFINITY] {
        let err = sample::CleanProjection::default()
            .with_smoothing(bad)
            .unwrap_err()
            .to_string();
        assert!(err.contains("smoothing"), "{err}");
    }
}
