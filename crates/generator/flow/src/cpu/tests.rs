//! The CPU network held to the candle model: velocities, guided velocities and every variable's
//! gradient, on a batch with padding inside tokens and one text dropped for the null embedding.

use candle_core::{Device, Tensor};

use gentrack_rng::Noise;

use super::{CpuFlow, CpuGrads, CpuTape};
use crate::sample::Padding;
use crate::{FlowConfig, FlowModel, PromptEmbedding, TextBatch, TokenRows};

const DIM: usize = 38;

fn config() -> FlowConfig {
    FlowConfig {
        d_model: 80,
        layers: 2,
        heads: 4,
        ff_mult: 2,
        patch: 2,
        max_frames: 40,
        ..FlowConfig::default()
    }
}

/// The same network reading up to 5 text tokens.
fn token_config() -> FlowConfig {
    FlowConfig {
        text_tokens: 5,
        ..config()
    }
}

/// Sets every variable of `model` to `N(0, scale^2)` draws, the zero-initialised gates and head
/// included (which would make a fresh model's velocity 0).
fn randomise(model: &FlowModel, scale: f64, noise: &mut Noise) {
    for (_, var) in model.vars() {
        let v: Vec<f32> = (0..var.elem_count())
            .map(|_| (scale * noise.normal()) as f32)
            .collect();
        var.set(&Tensor::from_vec(v, var.dims(), var.device()).unwrap())
            .unwrap();
    }
}

/// A model whose every variable is random.
fn random_model(config: &FlowConfig, seed: u64) -> FlowModel {
    let model = FlowModel::new(config.clone(), &Device::Cpu, seed).unwrap();
    randomise(&model, 0.2, &mut Noise::new(seed + 1));
    model
}

/// Prompts of 3, 5 and 7 token rows (the last past the network's 5) where `config` reads
/// tokens; pooled embeddings alone where it does not.
fn prompts(config: &FlowConfig, count: usize, noise: &mut Noise) -> Vec<PromptEmbedding> {
    (0..count)
        .map(|c| PromptEmbedding {
            pooled: (0..384).map(|_| (noise.normal() / 20.0) as f32).collect(),
            tokens: if config.text_tokens > 0 {
                (0..(3 + 2 * (c % 3)) * 384)
                    .map(|_| (noise.normal() / 20.0) as f32)
                    .collect()
            } else {
                Vec::new()
            },
        })
        .collect()
}

struct Batch {
    x: Vec<f32>,
    s: Vec<f32>,
    text: Vec<f32>,
    tokens: TokenRows,
    mask: Vec<f32>,
    frames: usize,
}

/// Clips of 7, 12 and 10 frames (the first pads inside its last token) at the padding the
/// samplers use, with a garbage fill on padded frames that the mask must remove.
fn batch(config: &FlowConfig, seed: u64) -> Batch {
    let lengths = [7, 12, 10];
    let padding = Padding::new(&lengths, 1, &Device::Cpu).unwrap();
    let frames = padding.frames();
    let mask: Vec<f32> = padding.mask().flatten_all().unwrap().to_vec1().unwrap();
    let mut noise = Noise::new(seed);
    let x = (0..lengths.len() * frames * DIM)
        .map(|i| {
            if mask[i / DIM] > 0.0 {
                noise.normal() as f32
            } else {
                9.0
            }
        })
        .collect();
    let prompts = prompts(config, lengths.len(), &mut noise);
    Batch {
        x,
        s: vec![0.93, 0.4, 0.05],
        text: prompts.iter().flat_map(|p| p.pooled.clone()).collect(),
        tokens: TokenRows::of(config, &prompts).unwrap(),
        mask,
        frames,
    }
}

fn tensors(b: &Batch) -> (Tensor, Tensor, TextBatch, Tensor) {
    let n = b.s.len();
    let dev = Device::Cpu;
    (
        Tensor::from_slice(&b.x, (n, b.frames, DIM), &dev).unwrap(),
        Tensor::from_slice(&b.s, n, &dev).unwrap(),
        TextBatch {
            pooled: Tensor::from_slice(&b.text, (n, 384), &dev).unwrap(),
            tokens: b.tokens.tensors(384, &dev).unwrap(),
        },
        Tensor::from_slice(&b.mask, (n, b.frames), &dev).unwrap(),
    )
}

fn assert_close(name: &str, cpu: &[f32], candle: &[f32], tol: f32) {
    assert_eq!(cpu.len(), candle.len(), "{name}: lengths");
    let scale = candle.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-6);
    let worst = cpu
        .iter()
        .zip(candle)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(
        worst <= tol * scale,
        "{name}: worst difference {worst} against a largest value of {scale}"
    );
}

#[test]
fn the_velocity_is_the_candle_models() {
    for config in [config(), token_config()] {
        let label = format!("{} tokens", config.text_tokens);
        let model = random_model(&config, 3);
        let cpu = CpuFlow::from_model(&model).unwrap();
        let b = batch(&config, 5);
        let (x, s, text, mask) = tensors(&b);
        let want: Vec<f32> = model
            .velocity(&x, &s, &text, &mask)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let mut tape = CpuTape::default();
        let proj = cpu
            .project_text(&b.text, &b.tokens, &[], &mut tape)
            .unwrap();
        let got = cpu.forward(&b.x, &b.s, &proj, &b.mask, &mut tape).unwrap();
        assert_close(&format!("{label}: velocity"), got, &want, 1e-4);
        // Zero on padded frames, whatever they held.
        assert!(
            got.iter()
                .enumerate()
                .all(|(i, v)| b.mask[i / DIM] > 0.0 || *v == 0.0)
        );
        // A second pass on the same tape (a smaller batch first) gives the same numbers.
        let one = cpu
            .forward(
                &b.x[..b.frames * DIM],
                &b.s[..1],
                &proj.clips(0, 1, 80),
                &b.mask[..b.frames],
                &mut tape,
            )
            .unwrap()
            .to_vec();
        assert_close(
            &format!("{label}: first clip alone"),
            &one,
            &want[..b.frames * DIM],
            1e-4,
        );
    }
}

#[test]
fn the_text_tokens_steer_the_velocity_and_are_required() {
    let config = token_config();
    let model = random_model(&config, 3);
    let cpu = CpuFlow::from_model(&model).unwrap();
    let b = batch(&config, 5);
    let mut tape = CpuTape::default();
    let v = |tokens: &TokenRows, tape: &mut CpuTape| {
        let proj = cpu.project_text(&b.text, tokens, &[], tape).unwrap();
        cpu.forward(&b.x, &b.s, &proj, &b.mask, tape)
            .unwrap()
            .to_vec()
    };
    let base = v(&b.tokens, &mut tape);
    // Another word in the second prompt's last real row moves that clip's velocity alone.
    let mut other = b.tokens.clone();
    let row = (b.tokens.len + 4) * 384;
    other.rows[row..row + 384]
        .iter_mut()
        .for_each(|x| *x += 1.0);
    let moved = v(&other, &mut tape);
    let per = b.frames * DIM;
    let change = |c: usize| {
        (c * per..(c + 1) * per)
            .map(|i| (moved[i] - base[i]).abs())
            .fold(0f32, f32::max)
    };
    assert!(change(1) > 1e-3, "{}", change(1));
    assert_eq!((change(0), change(2)), (0.0, 0.0));
    // A padded row of the first prompt (it has 3 of 5) changes nothing.
    let mut padded = b.tokens.clone();
    assert!(!padded.valid[4]);
    padded.rows[4 * 384] = 50.0;
    assert_eq!(v(&padded, &mut tape), base);
    // Without its tokens the network refuses, naming them; the pooled network refuses them.
    let err = cpu
        .project_text(&b.text, &TokenRows::default(), &[], &mut tape)
        .unwrap_err()
        .to_string();
    assert!(err.contains("text tokens"), "{err}");
    let pooled = CpuFlow::from_model(&random_model(&crate::FlowConfig::default(), 1)).unwrap();
    let err = pooled
        .project_text(&b.text, &b.tokens, &[], &mut tape)
        .unwrap_err()
        .to_string();
    assert!(err.contains("pooled embedding only"), "{err}");
}

#[test]
fn the_guided_velocity_is_the_candle_models() {
    for config in [config(), token_config()] {
        let model = random_model(&config, 4);
        let cpu = CpuFlow::from_model(&model).unwrap();
        let b = batch(&config, 6);
        let (x, s, text, mask) = tensors(&b);
        let cond = model.prepare(&text, 2.5).unwrap();
        let want: Vec<f32> = model
            .guided_velocity(&x, &s, &cond, &mask)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let proj = cpu
            .project_text(&b.text, &b.tokens, &[], &mut CpuTape::default())
            .unwrap();
        let got = cpu
            .guided_velocity(&b.x, &b.s, &proj, &b.mask, 2.5)
            .unwrap();
        assert_close(
            &format!("{} tokens: guided velocity", config.text_tokens),
            &got,
            &want,
            1e-4,
        );
    }
}

#[test]
fn every_gradient_is_the_candle_models() {
    for config in [config(), token_config()] {
        let label = format!("{} tokens", config.text_tokens);
        let model = random_model(&config, 7);
        let cpu = CpuFlow::from_model(&model).unwrap();
        let b = batch(&config, 8);
        let (x, s, text, mask) = tensors(&b);
        let drop = [false, true, false];
        // loss = sum(v * r) for a fixed random r: dv = r.
        let mut noise = Noise::new(9);
        let r: Vec<f32> = (0..b.x.len()).map(|_| noise.normal() as f32).collect();
        let proj = model.project(&text, &drop).unwrap();
        let v = model.forward(&x, &s, &proj, &mask).unwrap();
        let rt = Tensor::from_slice(&r, v.dims(), &Device::Cpu).unwrap();
        let grads = (v * rt).unwrap().sum_all().unwrap().backward().unwrap();

        let mut tape = CpuTape::default();
        let proj = cpu
            .project_text(&b.text, &b.tokens, &drop, &mut tape)
            .unwrap();
        cpu.forward(&b.x, &b.s, &proj, &b.mask, &mut tape).unwrap();
        let mut got: CpuGrads = cpu.zero_grads();
        cpu.backward(&mut tape, &r, &mut got).unwrap();
        assert!(
            got.null_text,
            "a dropped text gives the null embedding a gradient"
        );
        for ((name, var), g) in model.vars().iter().zip(&got.params) {
            let want: Vec<f32> = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{label}: candle has no gradient for `{name}`"))
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            assert_close(&format!("{label}: {name}"), g, &want, 2e-4);
        }

        // Without a dropped text, the null embedding has none (as in candle's graph).
        let proj = cpu
            .project_text(&b.text, &b.tokens, &[], &mut tape)
            .unwrap();
        cpu.forward(&b.x, &b.s, &proj, &b.mask, &mut tape).unwrap();
        cpu.backward(&mut tape, &r, &mut got).unwrap();
        assert!(!got.null_text);
    }
}

#[test]
fn weights_written_back_are_the_models() {
    let model = random_model(&config(), 11);
    let mut cpu = CpuFlow::from_model(&model).unwrap();
    cpu.params_mut()[0][0] = 0.125;
    let other = FlowModel::new(config(), &Device::Cpu, 1).unwrap();
    cpu.write_to(&other).unwrap();
    let back = CpuFlow::from_model(&other).unwrap();
    assert_eq!(back.params(), cpu.params());
    assert_eq!(back.params()[0][0], 0.125);
}

fn examples(config: &FlowConfig) -> Vec<crate::FlowExample> {
    let mut noise = Noise::new(21);
    let lengths = [9usize, 14, 31, 6];
    let prompts = prompts(config, lengths.len(), &mut noise);
    lengths
        .iter()
        .zip(prompts)
        .map(|(&len, p)| crate::FlowExample {
            frames: (0..len)
                .map(|_| std::array::from_fn(|_| noise.normal() as f32))
                .collect(),
            text: p.pooled,
            tokens: p.tokens,
        })
        .collect()
}

fn trainer(backend: gentrack_device::Backend, config: &FlowConfig) -> crate::FlowTrainer {
    trainer_with(
        backend,
        FlowConfig {
            // Half the texts dropped: the null embedding trains on some steps and not others.
            cond_dropout: 0.5,
            ..config.clone()
        },
    )
}

fn trainer_with(backend: gentrack_device::Backend, config: FlowConfig) -> crate::FlowTrainer {
    let g = crate::Generator::new(config, crate::FrameStats::identity(), &Device::Cpu, 2).unwrap();
    randomise(&g.model, 0.1, &mut Noise::new(3));
    crate::FlowTrainer::with_backend(g, 2e-3, 5, backend).unwrap()
}

fn weights(t: &crate::FlowTrainer) -> Vec<Vec<f32>> {
    CpuFlow::from_model(&t.generator().model)
        .unwrap()
        .params()
        .to_vec()
}

fn assert_weights_close(a: &[Vec<f32>], b: &[Vec<f32>], names: &[String]) {
    let d = config().d_model;
    for ((a, b), name) in a.iter().zip(b).zip(names) {
        // The keys' bias adds `q . b` to every score of a query alike, which the softmax
        // cancels: its true gradient is 0, and Adam turns either path's rounding noise there
        // into full-size steps of its own sign. The queries' and values' biases are compared.
        let keys = if name.ends_with("attn.qkv.bias") {
            d..2 * d
        } else {
            0..0
        };
        let worst = (0..a.len())
            .filter(|i| !keys.contains(i))
            .map(|i| (a[i] - b[i]).abs())
            .fold(0f32, f32::max);
        // Adam moves a weight by about the learning rate a step whatever its gradient's size,
        // so the paths agree to a small share of one step.
        assert!(worst < 2e-4, "`{name}` differs by {worst}");
    }
}

#[test]
fn a_cpu_training_step_is_the_candle_trainers() {
    use gentrack_device::Backend;
    let perturbed = FlowConfig {
        text_noise: 0.5,
        token_dropout: 0.3,
        ..token_config()
    };
    for config in [config(), token_config(), perturbed] {
        let batch = examples(&config);
        let (mut cpu, mut candle) = (
            trainer(Backend::Cpu, &config),
            trainer(Backend::Candle, &config),
        );
        assert_eq!(cpu.backend(), Backend::Cpu);
        assert!(cpu.optimiser().is_err());
        let before = weights(&cpu);
        let label = format!("{} tokens, ", config.text_tokens);
        three_steps_agree(&mut cpu, &mut candle, &batch, &label);
        assert_eq!((cpu.steps(), cpu.generator().provenance.steps), (3, 3));
        assert_ne!(weights(&cpu), before, "the weights moved");
    }
}

/// Three training steps of `cpu` and `candle` on `batch`: the same losses, then the same weights.
fn three_steps_agree(
    cpu: &mut crate::FlowTrainer,
    candle: &mut crate::FlowTrainer,
    batch: &[crate::FlowExample],
    label: &str,
) {
    let names = CpuFlow::from_model(&cpu.generator().model)
        .unwrap()
        .names()
        .to_vec();
    for step in 0..3 {
        let (a, b) = (
            cpu.train_step(batch).unwrap(),
            candle.train_step(batch).unwrap(),
        );
        assert!(
            (a - b).abs() < 1e-4 * b.abs(),
            "{label}step {step}: loss {a} against {b}"
        );
    }
    assert_weights_close(&weights(cpu), &weights(candle), &names);
}

#[test]
fn the_smoothness_stencils_charge_wobble_not_offset() {
    use crate::train::SmoothnessTerm;
    let (frames, len) = (6, 5);
    let energy = |stencil: &'static [f32], r: &dyn Fn(usize, usize) -> f32| {
        let mut x = vec![0f32; frames * DIM];
        for t in 0..frames {
            for k in 0..DIM {
                // Garbage on the padded frame, which no difference may span.
                x[t * DIM + k] = if t < len { r(t, k) } else { 100.0 };
            }
        }
        let term = SmoothnessTerm {
            stencil,
            coefficients: vec![1.0],
        };
        let mut sq = 0f32;
        super::objectives::stencil_walk(&x, frames, DIM, 0, len, &term, |_, d| sq += d * d);
        sq
    };
    let (vel, acc): (&'static [f32], &'static [f32]) = (&[-1.0, 1.0], &[1.0, -2.0, 1.0]);
    let offset = |_: usize, k: usize| k as f32;
    let ramp = |t: usize, _: usize| t as f32;
    // The root channels (dx, dy, z, r6) are left to the flow-matching term alone.
    let root_only = |t: usize, k: usize| if k < 9 { (t % 2) as f32 } else { 0.0 };
    let zigzag = |t: usize, _: usize| (t % 2) as f32;
    assert_eq!(energy(vel, &offset), 0.0);
    assert_eq!(energy(acc, &offset), 0.0);
    assert_eq!(energy(vel, &root_only), 0.0);
    // A ramp: a unit step on each of 4 pairs and 29 joints; no curvature.
    assert_eq!(energy(vel, &ramp), 4.0 * 29.0);
    assert_eq!(energy(acc, &ramp), 0.0);
    // 0 1 0 1 0: second differences of +-2 on 3 triples.
    assert_eq!(energy(acc, &zigzag), 3.0 * 4.0 * 29.0);
}

#[test]
fn the_joint_smoothness_terms_train_alike_on_both_paths() {
    use gentrack_device::Backend;
    let batch = examples(&config());
    let plain = trainer_with(Backend::Candle, config());
    let seed = crate::train::step_seed(5, 0);
    let loss = |t: &crate::FlowTrainer| {
        crate::flow_matching_loss(&t.generator().model, &batch, seed)
            .unwrap()
            .total
            .to_scalar::<f32>()
            .unwrap()
    };
    let without = loss(&plain);
    let mut added = Vec::new();
    for space in [
        crate::SmoothnessSpace::Motion,
        crate::SmoothnessSpace::Velocity,
    ] {
        let smooth = FlowConfig {
            joint_velocity_weight: 1.5,
            joint_acceleration_weight: 0.75,
            smoothness_space: space,
            ..config()
        };
        let (mut cpu, mut candle) = (
            trainer_with(Backend::Cpu, smooth.clone()),
            trainer_with(Backend::Candle, smooth),
        );
        // The same draws: the terms only add, so the smooth loss is above the plain one.
        let with = loss(&candle);
        assert!(
            with > without * 1.01,
            "{space:?}: the smoothness terms add to the loss: {with} against {without}"
        );
        added.push(with - without);
        three_steps_agree(&mut cpu, &mut candle, &batch, &format!("{space:?}, "));
    }
    // On the clean motion a clip is weighed by s^2 <= 1: less than on the velocity.
    assert!(added[0] < added[1], "{added:?}");
}

#[test]
fn a_run_saved_on_one_path_resumes_on_the_other() {
    use gentrack_device::Backend;
    let dir = tempfile::tempdir().unwrap();
    let batch = examples(&token_config());
    let mut straight = trainer(Backend::Candle, &token_config());
    let mut cpu = trainer(Backend::Cpu, &token_config());
    let names = CpuFlow::from_model(&cpu.generator().model)
        .unwrap()
        .names()
        .to_vec();
    for _ in 0..2 {
        straight.train_step(&batch).unwrap();
        cpu.train_step(&batch).unwrap();
    }
    let path = dir.path().join("g.safetensors");
    cpu.save(&path, "test", None).unwrap();
    let mut resumed =
        crate::FlowTrainer::resume_with(&path, &Device::Cpu, Backend::Candle).unwrap();
    assert_eq!((resumed.steps(), resumed.seed()), (2, 5));
    straight.train_step(&batch).unwrap();
    resumed.train_step(&batch).unwrap();
    assert_weights_close(&weights(&resumed), &weights(&straight), &names);
    // And back: candle's save resumes on the CPU path.
    resumed.save(&path, "test", None).unwrap();
    let mut again = crate::FlowTrainer::resume_with(&path, &Device::Cpu, Backend::Cpu).unwrap();
    straight.train_step(&batch).unwrap();
    again.train_step(&batch).unwrap();
    assert_eq!(again.steps(), 4);
    assert_weights_close(&weights(&again), &weights(&straight), &names);
}

#[test]
fn sampling_on_the_cpu_path_gives_the_candle_paths_motions() {
    for config in [config(), token_config()] {
        sampling_agrees(config);
    }
}

fn sampling_agrees(config: FlowConfig) {
    use gentrack_device::Backend;
    let g = crate::Generator::new(
        config.clone(),
        crate::FrameStats::identity(),
        &Device::Cpu,
        2,
    )
    .unwrap();
    let mut noise = Noise::new(4);
    randomise(&g.model, 0.1, &mut noise);
    let texts = prompts(&config, 3, &mut noise);
    let frames = [13, 20, 7];
    let flat = |m: &[gentrack_motion::Motion38]| -> Vec<f32> {
        m.iter()
            .flat_map(|m| m.data.iter().flatten().map(|x| *x as f32))
            .collect()
    };
    let options = crate::SampleOptions {
        guidance: 2.5,
        ..Default::default()
    };
    let (a, b) = (
        g.sample_on(Backend::Candle, &texts, &frames, &options)
            .unwrap(),
        g.sample_on(Backend::Cpu, &texts, &frames, &options)
            .unwrap(),
    );
    assert_eq!(a.iter().map(|m| m.data.len()).collect::<Vec<_>>(), frames);
    assert_close("ODE sample", &flat(&b), &flat(&a), 1e-4);
    let sde = crate::SdeConfig::default();
    let (a, b) = (
        g.sample_sde_on(Backend::Candle, &texts, &frames, &sde, 2.5, 9)
            .unwrap(),
        g.sample_sde_on(Backend::Cpu, &texts, &frames, &sde, 2.5, 9)
            .unwrap(),
    );
    assert_close("SDE sample", &flat(&b.motions), &flat(&a.motions), 1e-4);
    // The recorded log-probabilities are what the CPU path recomputes under the same weights:
    // FlowGRPO's first replay starts at a per-element log-ratio within a hundredth of its clip
    // range (1e-4).
    let net = CpuFlow::from_model(&g.model).unwrap();
    let mut tape = CpuTape::default();
    for k in (0..sde.steps).filter(|&k| b.trajectory.steps[k].stochastic) {
        let pass = net.sde_step(&b, k, &mut tape).unwrap();
        let old: Vec<f32> = b.trajectory.steps[k].log_prob.to_vec1().unwrap();
        for c in 0..3 {
            let log_ratio = (pass.log_prob[c] - old[c]) / (frames[c] * DIM) as f32;
            assert!(log_ratio.abs() < 1e-6, "step {k}, clip {c}: {log_ratio}");
        }
    }
}

#[test]
fn text_perturbation_touches_only_kept_texts_and_never_the_first_token() {
    use crate::train::Draws;
    let base = FlowConfig {
        cond_dropout: 0.5,
        ..token_config()
    };
    let perturbed = FlowConfig {
        text_noise: 0.5,
        token_dropout: 0.5,
        ..base.clone()
    };
    let batch = examples(&base);
    let k = base.text_dim;
    let rms = |v: &[f32]| (v.iter().map(|x| x * x).sum::<f32>() / v.len() as f32).sqrt();
    let (mut hidden, mut eligible, mut kept_texts) = (0, 0, 0);
    for seed in 0..16 {
        let (a, b) = (
            Draws::new(&base, &batch, seed).unwrap(),
            Draws::new(&perturbed, &batch, seed).unwrap(),
        );
        // The flow's own draws are those of the run without perturbation.
        assert_eq!(
            (&a.xs, &a.target, &a.times, &a.drop),
            (&b.xs, &b.target, &b.times, &b.drop)
        );
        assert_eq!(a.tokens.len, b.tokens.len);
        let l = a.tokens.len;
        for (i, &dropped) in a.drop.iter().enumerate() {
            let (pa, pb) = (&a.text[i * k..][..k], &b.text[i * k..][..k]);
            let row = |d: &Draws, t: usize| d.tokens.rows[(i * l + t) * k..][..k].to_vec();
            if dropped {
                assert_eq!(
                    pa, pb,
                    "a dropped text stays as it was (the null embedding replaces it)"
                );
                assert_eq!(a.tokens.valid[i * l..][..l], b.tokens.valid[i * l..][..l]);
                continue;
            }
            kept_texts += 1;
            let diff: Vec<f32> = pa.iter().zip(pb).map(|(x, y)| y - x).collect();
            let ratio = rms(&diff) / rms(pa);
            assert!(
                (0.4..0.6).contains(&ratio),
                "pooled noise {ratio} of its rms"
            );
            assert!(b.tokens.valid[i * l], "the first token is never hidden");
            for t in 0..l {
                match (a.tokens.valid[i * l + t], b.tokens.valid[i * l + t]) {
                    (false, v) => assert!(!v, "padding stays padding"),
                    (true, false) => {
                        hidden += 1;
                        eligible += 1;
                        assert!(row(&b, t).iter().all(|&x| x == 0.0));
                    }
                    (true, true) => {
                        eligible += usize::from(t > 0);
                        let (ra, rb) = (row(&a, t), row(&b, t));
                        let d: Vec<f32> = ra.iter().zip(&rb).map(|(x, y)| y - x).collect();
                        let ratio = rms(&d) / rms(&ra);
                        assert!(
                            (0.4..0.6).contains(&ratio),
                            "token noise {ratio} of its rms"
                        );
                    }
                }
            }
        }
    }
    assert!(kept_texts > 16, "{kept_texts} kept texts");
    let share = hidden as f64 / eligible as f64;
    assert!(
        (0.35..0.65).contains(&share),
        "{hidden} of {eligible} tokens hidden"
    );
}
