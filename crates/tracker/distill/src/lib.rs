//! A tracker learned from a teacher by DAgger (Ross, Gordon and Bagnell 2011): the student
//! acts, the teacher labels every state the student visits with the action it would take, and
//! the student regresses onto the labels of every state gathered so far. A released tracker
//! that already tracks (holosoma's PPO policy, imported) teaches the project's own layout, which
//! sees four future reference frames the teacher does not, in far fewer samples than PPO needs
//! from scratch; PPO can then go on from the distilled weights (`train tracker --init`).
//!
//! Each iteration:
//! - collects `steps_per_env` steps of every robot of the [`TrackingEnv`], a robot's step
//!   executing the teacher's action with chance `beta` and the student's mean action otherwise
//!   (`beta` falls linearly from 1 to 0 over `beta_iterations`: the first rounds are behaviour
//!   cloning on the teacher's own states, the later ones pure DAgger on the student's);
//! - labels every visited state with the teacher's mean action in the teacher's layout (the
//!   same robot, the same reference frame, each seen through its own observation), rewritten
//!   into the student's action mode where the two differ (the same PD targets: a residual
//!   student learns `a_teacher + (default - q_ref(t + 1)) / action_scale`);
//! - folds the student's observations into its normaliser and keeps the iteration's states and
//!   labels in a buffer of the last `buffer_iterations` iterations (DAgger's aggregate, bounded);
//! - takes `updates` Adam steps on minibatches drawn from the buffer, the loss the mean squared
//!   error per action, the gradient clipped to `max_grad_norm` (the same faer networks and
//!   hand-written backward pass as the PPO's CPU path).
//!
//! The checkpoint is an ordinary tracker in the student's layout (its actor and normaliser, a
//! fresh seeded critic, action std `student_std`), with provenance saying it was distilled and
//! from which teacher; `<out>.metrics.jsonl` holds a [`DistillIteration`] per iteration up to
//! it. A run resumes from its checkpoint and metrics; the buffer and Adam's moments start empty
//! again (a supervised loss at a fixed rate does not need the history a PPO schedule does).

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use faer::{Mat, MatRef};
use gentrack_mlp::{Grads, Mlp, Tape, column, column_mut, row_major};
use gentrack_policy::{ActorCritic, NetConfig, Noise, Normalizer, PolicyError};
use gentrack_ppo::{VecEnv, dense_of, mlp_of};
use gentrack_records::DistillIteration;
use gentrack_tracking::{ActorLayout, TrackerLayout, TrackingEnv};

/// Provenance key that marks a distilled tracker and says how.
pub const DISTILLED_KEY: &str = "distilled";

/// What a distillation run is asked to do.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DistillSettings {
    /// Total environment steps to reach, counting earlier stretches.
    pub budget_env_steps: usize,
    pub seed: u64,
    /// Iterations between checkpoints.
    pub save_every: usize,
    /// The student's networks (a fresh run's); its actor width must be `layout`'s.
    pub net: NetConfig,
    /// What the student observes and what its actions mean (the teacher's labels are rewritten
    /// into its action mode: [`TrackingEnv::actions_from`]).
    pub layout: TrackerLayout,
    pub steps_per_env: usize,
    pub learning_rate: f64,
    /// Adam steps per iteration, and rows per step.
    pub updates: usize,
    pub minibatch: usize,
    /// Iterations of labelled states the updates draw from.
    pub buffer_iterations: usize,
    /// Iterations over which the teacher's share of the actions falls from 1 to 0.
    pub beta_iterations: usize,
    pub max_grad_norm: f64,
    /// The action std the checkpoint is saved with (the exploration of a PPO stage after it).
    pub student_std: f64,
}

impl Default for DistillSettings {
    fn default() -> Self {
        DistillSettings {
            budget_env_steps: 0,
            seed: 0,
            save_every: 10,
            net: ActorLayout::Lookahead.spec_net(),
            layout: ActorLayout::Lookahead.into(),
            steps_per_env: 24,
            learning_rate: 5e-4,
            updates: 8,
            minibatch: 4096,
            buffer_iterations: 20,
            beta_iterations: 30,
            max_grad_norm: 1.0,
            student_std: 0.1,
        }
    }
}

impl DistillSettings {
    /// The teacher's share of the actions in iteration `iteration` (from 0).
    pub fn beta(&self, iteration: usize) -> f64 {
        if self.beta_iterations == 0 {
            return 0.0;
        }
        (1.0 - iteration as f64 / self.beta_iterations as f64).max(0.0)
    }
}

/// One layer's Adam moments, column-major as faer keeps the weight.
#[derive(Debug, Clone)]
struct LayerMoments {
    mw: Vec<f32>,
    vw: Vec<f32>,
    mb: Vec<f32>,
    vb: Vec<f32>,
}

/// A frozen actor on the CPU path: its layers and its normaliser.
struct FrozenActor {
    net: Mlp,
    norm: Normalizer,
    tape: Tape,
}

impl FrozenActor {
    fn of(policy: &ActorCritic) -> Result<FrozenActor, PolicyError> {
        Ok(FrozenActor {
            net: mlp_of(&policy.actor_layers()?),
            norm: policy.actor_norm.clone(),
            tape: Tape::default(),
        })
    }

    /// Mean actions for raw observations, row-major.
    fn act(&mut self, raw: &[f32]) -> Vec<f32> {
        let x = self.norm.normalize(raw);
        let rows = x.len() / self.net.inputs();
        let y = self.net.forward(
            MatRef::from_row_major_slice(&x, rows, self.net.inputs()),
            &mut self.tape,
        );
        row_major(y)
    }
}

/// One iteration's labelled states.
struct Labelled {
    /// Raw student observations, row-major.
    obs: Vec<f32>,
    /// The teacher's actions, row-major.
    labels: Vec<f32>,
}

/// A distillation run in progress.
pub struct Distiller {
    pub env: TrackingEnv,
    pub settings: DistillSettings,
    pub iterations: usize,
    pub env_steps: usize,
    pub history: Vec<DistillIteration>,
    teacher: FrozenActor,
    teacher_layout: TrackerLayout,
    student: Mlp,
    norm: Normalizer,
    act_tape: Tape,
    tape: Tape,
    grads: Grads,
    moments: Vec<LayerMoments>,
    adam_steps: usize,
    buffer: VecDeque<Labelled>,
    noise: Noise,
    /// Each robot's running episode length.
    lengths: Vec<usize>,
    out: PathBuf,
    provenance: BTreeMap<String, String>,
}

impl std::fmt::Debug for Distiller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Distiller")
            .field("out", &self.out)
            .field("iterations", &self.iterations)
            .field("env_steps", &self.env_steps)
            .finish_non_exhaustive()
    }
}

fn metrics_path(out: &Path) -> PathBuf {
    let mut p = out.as_os_str().to_owned();
    p.push(".metrics.jsonl");
    PathBuf::from(p)
}

fn refused(out: &Path, reason: String) -> PolicyError {
    PolicyError::Checkpoint {
        path: out.display().to_string(),
        reason,
    }
}

impl Distiller {
    /// Starts a run from `teacher` (a tracker checkpoint of any layout), or resumes the one
    /// whose checkpoint is at `out`. `provenance` (command, pool, revision...) goes into every
    /// checkpoint beside the counters.
    pub fn new_or_resume(
        out: &Path,
        teacher: &Path,
        mut env: TrackingEnv,
        settings: DistillSettings,
        mut provenance: BTreeMap<String, String>,
    ) -> Result<Distiller, PolicyError> {
        let (teacher_ck, teacher_layout) = gentrack_tracking::load_tracker(teacher)?;
        let (student, norm, iterations, env_steps, history, layout) = if out.exists() {
            let (ck, layout) = gentrack_tracking::load_tracker(out)?;
            if ck.provenance.get(DISTILLED_KEY).map(String::as_str) != Some("dagger") {
                return Err(refused(
                    out,
                    "not a distillation run's checkpoint: cannot resume it as one".into(),
                ));
            }
            let count = |k: &str| -> Result<usize, PolicyError> {
                ck.provenance
                    .get(k)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| refused(out, format!("provenance `{k}` missing: cannot resume")))
            };
            let (it, steps) = (count("iterations")?, count("env_steps")?);
            let mut history: Vec<DistillIteration> =
                gentrack_records::read_lines_if_present(&metrics_path(out))?;
            history.truncate(it);
            let student = mlp_of(&ck.policy.actor_layers()?);
            (student, ck.policy.actor_norm, it, steps, history, layout)
        } else {
            if settings.net.actor_obs != settings.layout.actor.actor_obs() {
                return Err(refused(
                    out,
                    format!(
                        "the student's network reads {} numbers, the {} layout {}",
                        settings.net.actor_obs,
                        settings.layout.actor.name(),
                        settings.layout.actor.actor_obs()
                    ),
                ));
            }
            let device = gentrack_policy::candle_device();
            let fresh = ActorCritic::new(settings.net.clone(), &device, settings.seed)?;
            let student = mlp_of(&fresh.actor_layers()?);
            let norm = Normalizer::new(settings.net.actor_obs);
            (student, norm, 0, 0, Vec::new(), settings.layout)
        };
        env.set_layout(layout);
        provenance.insert(DISTILLED_KEY.into(), "dagger".into());
        provenance.insert("teacher".into(), teacher.display().to_string());
        provenance.insert(
            "teacher_provenance".into(),
            serde_json::to_string(&teacher_ck.provenance).expect("provenance serialises"),
        );
        provenance.insert(
            "distill".into(),
            serde_json::to_string(&settings).expect("settings serialise"),
        );
        let moments = student
            .layers
            .iter()
            .map(|l| LayerMoments {
                mw: vec![0.0; l.w.nrows() * l.w.ncols()],
                vw: vec![0.0; l.w.nrows() * l.w.ncols()],
                mb: vec![0.0; l.b.len()],
                vb: vec![0.0; l.b.len()],
            })
            .collect();
        let grads = Grads::zeros_like(&student);
        let robots = env.num_envs();
        Ok(Distiller {
            teacher: FrozenActor::of(&teacher_ck.policy)?,
            teacher_layout,
            student,
            norm,
            act_tape: Tape::default(),
            tape: Tape::default(),
            grads,
            moments,
            adam_steps: 0,
            buffer: VecDeque::new(),
            noise: Noise::new(gentrack_ppo::resumed_seed(settings.seed, iterations as u64)),
            lengths: vec![0; robots],
            env,
            settings,
            iterations,
            env_steps,
            history,
            out: out.to_owned(),
            provenance,
        })
    }

    pub fn done(&self) -> bool {
        self.env_steps >= self.settings.budget_env_steps
    }

    pub fn metrics_path(&self) -> PathBuf {
        metrics_path(&self.out)
    }

    /// The student's mean actions for raw observations in its layout, row-major.
    pub fn student_actions(&mut self, raw: &[f32]) -> Vec<f32> {
        let x = self.norm.normalize(raw);
        let width = self.student.inputs();
        let y = self.student.forward(
            MatRef::from_row_major_slice(&x, x.len() / width, width),
            &mut self.act_tape,
        );
        row_major(y)
    }

    /// One DAgger iteration (the crate docs); saves when due. Returns its record.
    pub fn iterate(&mut self) -> Result<&DistillIteration, PolicyError> {
        let cpu_before = gentrack_tracking::train::process_cpu_s();
        let clock = std::time::Instant::now();
        let beta = self.settings.beta(self.iterations);
        let robots = self.env.num_envs();
        let du = self.env.action_dim();
        let (mut obs, mut critic, mut teacher_obs) = (Vec::new(), Vec::new(), Vec::new());
        let mut batch = Labelled {
            obs: Vec::new(),
            labels: Vec::new(),
        };
        let (mut reward, mut episodes, mut falls, mut ended_steps) = (0.0f64, 0, 0, 0usize);
        // The student's error on this iteration's states, from the actions it computed to act.
        let mut fresh_se = 0.0f64;
        for _ in 0..self.settings.steps_per_env {
            self.env.observe(&mut obs, &mut critic);
            self.env
                .observe_actor_in(self.teacher_layout, &mut teacher_obs);
            let mut labels = self.teacher.act(&teacher_obs);
            self.env
                .actions_from(self.teacher_layout.action, &mut labels);
            let mut actions = self.student_actions(&obs);
            fresh_se += actions
                .iter()
                .zip(&labels)
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>();
            for e in 0..robots {
                if beta > 0.0 && self.noise.unit() < beta {
                    actions[e * du..(e + 1) * du].copy_from_slice(&labels[e * du..(e + 1) * du]);
                }
            }
            let step = self.env.step(&actions);
            batch.obs.extend_from_slice(&obs);
            batch.labels.extend_from_slice(&labels);
            reward += step.reward.iter().map(|r| *r as f64).sum::<f64>();
            for e in 0..robots {
                self.lengths[e] += 1;
                if step.terminated[e] || step.truncated[e] {
                    episodes += 1;
                    falls += usize::from(step.terminated[e]);
                    ended_steps += self.lengths[e];
                    self.lengths[e] = 0;
                }
            }
        }
        let rows = robots * self.settings.steps_per_env;
        let fresh_loss = fresh_se / batch.labels.len().max(1) as f64;
        self.norm.update(&batch.obs);
        self.buffer.push_back(batch);
        while self.buffer.len() > self.settings.buffer_iterations.max(1) {
            self.buffer.pop_front();
        }
        let collect_s = clock.elapsed().as_secs_f64();

        let clock = std::time::Instant::now();
        let mut loss = 0.0;
        for _ in 0..self.settings.updates {
            loss += self.update_step();
        }
        loss /= self.settings.updates.max(1) as f64;
        let update_s = clock.elapsed().as_secs_f64();

        self.iterations += 1;
        self.env_steps += rows;
        self.history.push(DistillIteration {
            iteration: self.iterations,
            env_steps: rows,
            total_env_steps: self.env_steps,
            beta,
            loss,
            fresh_loss,
            mean_step_reward: reward / rows as f64,
            episodes,
            falls,
            mean_episode_length: (episodes > 0).then(|| ended_steps as f64 / episodes as f64),
            buffer_rows: self.buffer.iter().map(|b| b.labels.len() / du).sum(),
            collect_s,
            update_s,
            env_steps_per_s: rows as f64 / (collect_s + update_s).max(1e-9),
            cpu_s: gentrack_tracking::train::process_cpu_s()
                .zip(cpu_before)
                .map(|(after, before)| after - before),
        });
        if self
            .iterations
            .is_multiple_of(self.settings.save_every.max(1))
            || self.done()
        {
            self.save()?;
        }
        Ok(self.history.last().expect("just pushed"))
    }

    /// One Adam step on a minibatch drawn from the buffer; returns its loss.
    fn update_step(&mut self) -> f64 {
        let width = self.student.inputs();
        let du = self.student.outputs();
        let sizes: Vec<usize> = self.buffer.iter().map(|b| b.labels.len() / du).collect();
        let total: usize = sizes.iter().sum();
        let b = self.settings.minibatch.min(total).max(1);
        let mut raw = Vec::with_capacity(b * width);
        let mut labels = Vec::with_capacity(b * du);
        for _ in 0..b {
            let mut row = ((self.noise.unit() * total as f64) as usize).min(total - 1);
            let mut it = 0;
            while row >= sizes[it] {
                row -= sizes[it];
                it += 1;
            }
            let src = &self.buffer[it];
            raw.extend_from_slice(&src.obs[row * width..(row + 1) * width]);
            labels.extend_from_slice(&src.labels[row * du..(row + 1) * du]);
        }
        let x = self.norm.normalize(&raw);
        let xr = MatRef::from_row_major_slice(&x, b, width);
        let y = self.student.forward(xr, &mut self.tape);
        // L = 1/(b du) sum (y - label)^2, so dL/dy = 2 (y - label) / (b du).
        let k = 2.0 / (b * du) as f32;
        let mut se = 0.0f64;
        let d_out = Mat::<f32>::from_fn(b, du, |i, j| {
            let d = y[(i, j)] - labels[i * du + j];
            se += (d as f64).powi(2);
            k * d
        });
        self.student
            .backward(xr, &mut self.tape, d_out.as_ref(), &mut self.grads);
        let norm = self.grads.norm2().sqrt();
        if norm > self.settings.max_grad_norm {
            self.grads
                .scale((self.settings.max_grad_norm / (norm + 1e-6)) as f32);
        }
        self.adam_steps += 1;
        let adam = gentrack_optim::AdamStep::new(self.settings.learning_rate, self.adam_steps);
        for ((layer, m), (gw, gb)) in self
            .student
            .layers
            .iter_mut()
            .zip(&mut self.moments)
            .zip(self.grads.w.iter().zip(&self.grads.b))
        {
            let rows = layer.w.nrows();
            for j in 0..layer.w.ncols() {
                let span = j * rows..(j + 1) * rows;
                adam.apply_all(
                    column_mut(&mut layer.w, j),
                    column(gw.as_ref(), j),
                    &mut m.mw[span.clone()],
                    &mut m.vw[span],
                );
            }
            adam.apply_all(&mut layer.b, gb, &mut m.mb, &mut m.vb);
        }
        se / (b * du) as f64
    }

    /// The student as a tracker checkpoint: its actor and normaliser, a fresh critic seeded by
    /// the run's seed, the action std of the settings.
    pub fn policy(&self) -> Result<ActorCritic, PolicyError> {
        let device = gentrack_policy::candle_device();
        let net = NetConfig {
            actor_obs: self.env.layout().actor.actor_obs(),
            critic_obs: gentrack_tracking::CRITIC_OBS,
            actions: self.student.outputs(),
            hidden: self.student.layers[..self.student.layers.len() - 1]
                .iter()
                .map(|l| l.w.nrows())
                .collect(),
            init_std: self.settings.student_std,
        };
        let mut policy = ActorCritic::new(net, &device, self.settings.seed)?;
        policy.set_actor_layers(&dense_of(&self.student))?;
        policy.actor_norm = self.norm.clone();
        Ok(policy)
    }

    /// Writes the checkpoint and the metrics up to it, each atomically.
    pub fn save(&self) -> Result<(), PolicyError> {
        let mut provenance = self.provenance.clone();
        provenance.insert("iterations".into(), self.iterations.to_string());
        provenance.insert("env_steps".into(), self.env_steps.to_string());
        provenance.insert("seed".into(), self.settings.seed.to_string());
        provenance.insert(
            "budget_env_steps".into(),
            self.settings.budget_env_steps.to_string(),
        );
        let wall: f64 = self.history.iter().map(|r| r.collect_s + r.update_s).sum();
        provenance.insert("train_wall_s".into(), format!("{wall:.1}"));
        gentrack_policy::save_policy(
            &self.policy()?,
            &self.env.layout().layout(),
            &provenance,
            &self.out,
        )?;
        Ok(gentrack_records::write_lines(
            &metrics_path(&self.out),
            &self.history,
        )?)
    }
}

#[cfg(test)]
mod tests;
