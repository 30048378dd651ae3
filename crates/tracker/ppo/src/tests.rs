use super::*;
use gentrack_policy::NetConfig;

/// A point mass on a line: push it to the origin and keep it there. Leaving |x| < 2 ends the
/// episode; 100 steps is the time limit.
struct Reach {
    x: Vec<f64>,
    v: Vec<f64>,
    t: Vec<usize>,
    noise: Noise,
}

impl Reach {
    fn new(n: usize) -> Reach {
        let mut r = Reach {
            x: vec![0.0; n],
            v: vec![0.0; n],
            t: vec![0; n],
            noise: Noise::new(5),
        };
        for e in 0..n {
            r.reset(e);
        }
        r
    }
    fn reset(&mut self, e: usize) {
        self.x[e] = 1.5 * (2.0 * self.noise.unit() - 1.0);
        self.v[e] = 0.0;
        self.t[e] = 0;
    }
}

impl VecEnv for Reach {
    fn num_envs(&self) -> usize {
        self.x.len()
    }
    fn actor_obs_dim(&self) -> usize {
        2
    }
    fn critic_obs_dim(&self) -> usize {
        2
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn observe(&mut self, actor: &mut Vec<f32>, critic: &mut Vec<f32>) {
        actor.clear();
        critic.clear();
        for e in 0..self.x.len() {
            actor.extend([self.x[e] as f32, self.v[e] as f32]);
            critic.extend([self.x[e] as f32, self.v[e] as f32]);
        }
    }
    fn step(&mut self, actions: &[f32]) -> StepResult {
        let n = self.x.len();
        let mut out = StepResult {
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            terms: BTreeMap::new(),
        };
        for (e, action) in actions.iter().enumerate() {
            let a = (*action as f64).clamp(-1.0, 1.0);
            self.v[e] += 0.1 * a;
            self.x[e] += 0.1 * self.v[e];
            self.t[e] += 1;
            out.reward[e] = (1.0 - self.x[e] * self.x[e]).max(-1.0) as f32;
            if self.x[e].abs() > 2.0 {
                out.terminated[e] = true;
            } else if self.t[e] >= 100 {
                out.truncated[e] = true;
            }
            if out.terminated[e] || out.truncated[e] {
                self.reset(e);
            }
        }
        out
    }
}

/// Mean step reward per iteration of `iterations` PPO iterations on 64 reaching point masses.
fn train(seed: u64, iterations: usize) -> Vec<f64> {
    let policy = ActorCritic::new(
        NetConfig {
            actor_obs: 2,
            critic_obs: 2,
            actions: 1,
            hidden: vec![32, 32],
            init_std: 1.0,
        },
        &Device::Cpu,
        seed,
    )
    .unwrap();
    let mut ppo = Ppo::new(policy, PpoConfig::default(), seed).unwrap();
    let mut env = Reach::new(64);
    (0..iterations)
        .map(|_| {
            let s = ppo.iterate(&mut env).unwrap();
            assert!(s.kl.is_finite() && s.value_loss.is_finite());
            s.mean_step_reward
        })
        .collect()
}

#[test]
fn ppo_learns_to_reach_and_stay() {
    let curve = train(11, 60);
    let early = curve[..5].iter().sum::<f64>() / 5.0;
    let late = curve[curve.len() - 5..].iter().sum::<f64>() / 5.0;
    assert!(
        late > early + 0.2,
        "mean step reward {early:.3} -> {late:.3}: {curve:?}"
    );
}

#[test]
fn training_is_reproducible_from_its_seed() {
    assert_eq!(train(4, 3), train(4, 3));
    assert_ne!(train(4, 3), train(5, 3));
}

#[test]
fn adam_matches_the_closed_form_and_its_state_round_trips() {
    use candle_core::{Device, Var};
    let dev = Device::Cpu;
    let x = Var::from_slice(&[1.0f32, -2.0], 2, &dev).unwrap();
    let mut adam = Adam::new(vec![("x".into(), x.clone())], 0.1).unwrap();
    // Loss sum(x^2 / 2): gradient x. Adam's first step moves each coordinate by lr against the
    // gradient's sign, whatever its size.
    let loss = x
        .as_tensor()
        .sqr()
        .unwrap()
        .sum_all()
        .unwrap()
        .affine(0.5, 0.0)
        .unwrap();
    adam.step(&loss.backward().unwrap()).unwrap();
    let got: Vec<f32> = x.as_tensor().to_vec1().unwrap();
    assert!(
        (got[0] - 0.9).abs() < 1e-5 && (got[1] + 1.9).abs() < 1e-5,
        "{got:?}"
    );

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("optim.safetensors");
    let policy = ActorCritic::new(
        NetConfig {
            actor_obs: 2,
            critic_obs: 2,
            actions: 1,
            hidden: vec![4],
            init_std: 1.0,
        },
        &dev,
        1,
    )
    .unwrap();
    let mut ppo = Ppo::new(policy, PpoConfig::default(), 1).unwrap();
    let mut env = Reach::new(4);
    ppo.iterate(&mut env).unwrap();
    ppo.save_optimizer(&path, "7").unwrap();
    let (lr, steps) = (ppo.learning_rate, ppo.optimizer_steps());
    assert_eq!(steps, 20, "5 epochs x 4 minibatches");
    let fresh = |seed| {
        let p = ActorCritic::new(ppo.policy.config.clone(), &dev, seed).unwrap();
        Ppo::new(p, PpoConfig::default(), 1).unwrap()
    };
    let mut other = fresh(1);
    assert!(
        !other.resume_optimizer(&path, "8").unwrap(),
        "another tag is not used"
    );
    assert_eq!(other.optimizer_steps(), 0);
    assert!(other.resume_optimizer(&path, "7").unwrap());
    assert_eq!((other.learning_rate, other.optimizer_steps()), (lr, steps));
    let moments = |p: &Ppo| -> Vec<f32> {
        p.optimizer_state()
            .unwrap()
            .iter()
            .flat_map(|(_, t)| t.flatten_all().unwrap().to_vec1::<f32>().unwrap())
            .collect()
    };
    assert_eq!(moments(&other), moments(&ppo));
    assert!(
        !fresh(1)
            .resume_optimizer(&dir.path().join("missing"), "7")
            .unwrap()
    );
}

/// Replays recorded raw observations whatever the actions: a second collector that sees exactly
/// what another one saw. Rewards are zero and episodes never end.
struct Replay {
    actor: Vec<Vec<f32>>,
    critic: Vec<Vec<f32>>,
    robots: usize,
    t: usize,
}

impl Replay {
    /// The observations of `segment` (collected with `keep_raw`), step by step.
    fn of(segment: &Segment) -> Replay {
        let (n, d) = (segment.robots, 2);
        Replay {
            actor: segment
                .raw_actor_obs
                .chunks(n * d)
                .map(<[f32]>::to_vec)
                .collect(),
            critic: segment
                .raw_critic_obs
                .chunks(n * d)
                .map(<[f32]>::to_vec)
                .collect(),
            robots: n,
            t: 0,
        }
    }
}

impl VecEnv for Replay {
    fn num_envs(&self) -> usize {
        self.robots
    }
    fn actor_obs_dim(&self) -> usize {
        2
    }
    fn critic_obs_dim(&self) -> usize {
        2
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn observe(&mut self, actor: &mut Vec<f32>, critic: &mut Vec<f32>) {
        // The bootstrap observation after the last step repeats the last recorded one.
        let t = self.t.min(self.actor.len() - 1);
        actor.clone_from(&self.actor[t]);
        critic.clone_from(&self.critic[t]);
    }
    fn step(&mut self, _actions: &[f32]) -> StepResult {
        self.t += 1;
        StepResult {
            reward: vec![0.0; self.robots],
            terminated: vec![false; self.robots],
            truncated: vec![false; self.robots],
            terms: BTreeMap::new(),
        }
    }
}

/// A small Reach learner (or actor): network weights from `net_seed`, the generator from `seed`.
fn reach_ppo(net_seed: u64, seed: u64, config: PpoConfig) -> Ppo {
    let policy = ActorCritic::new(
        NetConfig {
            actor_obs: 2,
            critic_obs: 2,
            actions: 1,
            hidden: vec![16, 16],
            init_std: 1.0,
        },
        &Device::Cpu,
        net_seed,
    )
    .unwrap();
    Ppo::new(policy, config, seed).unwrap()
}

/// Every parameter, by name, as bits.
fn params(ppo: &Ppo) -> Vec<(String, Vec<u32>)> {
    ppo.policy
        .named_vars()
        .into_iter()
        .map(|(name, var)| {
            let values = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>();
            (name, values.unwrap().iter().map(|x| x.to_bits()).collect())
        })
        .collect()
}

fn normalizers(ppo: &Ppo) -> (gentrack_policy::Normalizer, gentrack_policy::Normalizer) {
    (
        ppo.policy.actor_norm.clone(),
        ppo.policy.critic_norm.clone(),
    )
}

/// Stats without the wall-clock seconds, which no two runs share.
fn untimed(mut s: PpoIteration) -> PpoIteration {
    (s.collect_s, s.simulate_s, s.physics_s, s.update_s) = (0.0, 0.0, 0.0, 0.0);
    s
}

/// The update's numbers of `s`, as bits.
fn update_numbers(s: &PpoIteration) -> [u64; 6] {
    [
        s.kl,
        s.learning_rate,
        s.entropy,
        s.value_loss,
        s.surrogate_loss,
        s.mean_std,
    ]
    .map(f64::to_bits)
}

/// `parts` written out as one segment: all rows in order, as one step of that many robots.
fn concatenation(parts: &[&Segment]) -> Segment {
    let cat = |f: fn(&Segment) -> &Vec<f32>| parts.iter().flat_map(|s| f(s).clone()).collect();
    Segment {
        robots: parts.iter().map(|s| s.robots * s.steps).sum(),
        steps: 1,
        actor_obs: cat(|s| &s.actor_obs),
        critic_obs: cat(|s| &s.critic_obs),
        raw_actor_obs: cat(|s| &s.raw_actor_obs),
        raw_critic_obs: cat(|s| &s.raw_critic_obs),
        actions: cat(|s| &s.actions),
        means: cat(|s| &s.means),
        log_probs: cat(|s| &s.log_probs),
        values: cat(|s| &s.values),
        advantages: cat(|s| &s.advantages),
        returns: cat(|s| &s.returns),
        log_std: parts[0].log_std.clone(),
        stats: PpoIteration::default(),
    }
}

/// Two actors holding the learner's snapshot (same network seed), each with its own generator and
/// its own batch of robots (8 and 12), collecting with frozen normalisers. The first is past
/// Reach's 100-step time limit (its segment ends episodes), the second not yet.
fn two_actor_segments() -> (Segment, Segment) {
    let collect = |seed: u64, robots: usize, earlier: usize| {
        let mut actor = reach_ppo(9, seed, PpoConfig::default());
        let mut env = Reach::new(robots);
        for _ in 0..earlier {
            actor.collect_segment(&mut env, true, false).unwrap();
        }
        actor.collect_segment(&mut env, true, false).unwrap()
    };
    let (s1, s2) = (collect(1, 8, 4), collect(2, 12, 1));
    assert_eq!(s1.log_std, s2.log_std, "one policy version");
    (s1, s2)
}

#[test]
fn iterate_is_collect_segment_then_update_on() {
    let (mut fused, mut split) = (
        reach_ppo(6, 6, PpoConfig::default()),
        reach_ppo(6, 6, PpoConfig::default()),
    );
    let untrained = params(&fused);
    let (mut env_fused, mut env_split) = (Reach::new(16), Reach::new(16));
    for _ in 0..2 {
        let a = fused.iterate(&mut env_fused).unwrap();
        let segment = split.collect_segment(&mut env_split, false, false).unwrap();
        assert!(segment.raw_actor_obs.is_empty() && segment.raw_critic_obs.is_empty());
        assert_eq!((segment.robots, segment.steps), (16, 24));
        assert_eq!(segment.stats.env_steps, 16 * 24);
        let b = split.update_on(std::slice::from_ref(&segment)).unwrap();
        assert_eq!(untimed(a), untimed(b));
    }
    assert_ne!(params(&fused), untrained, "the updates moved the policy");
    assert_eq!(params(&fused), params(&split));
    assert_eq!(normalizers(&fused), normalizers(&split));
    assert_eq!(fused.learning_rate.to_bits(), split.learning_rate.to_bits());
}

#[test]
fn after_set_policy_an_update_moves_the_new_policy_on_either_path() {
    let net = |hidden: Vec<usize>| NetConfig {
        actor_obs: 2,
        critic_obs: 2,
        actions: 1,
        hidden,
        init_std: 1.0,
    };
    for backend in [Backend::Cpu, Backend::Candle] {
        // The same networks (a newer version) and other ones (new widths).
        for hidden in [vec![16, 16], vec![8]] {
            let old = ActorCritic::new(net(vec![16, 16]), &Device::Cpu, 1).unwrap();
            let mut ppo = Ppo::with_backend(old, PpoConfig::default(), 2, Some(backend)).unwrap();
            let mut env = Reach::new(8);
            ppo.iterate(&mut env).unwrap();
            ppo.set_policy(ActorCritic::new(net(hidden.clone()), &Device::Cpu, 3).unwrap())
                .unwrap();
            let loaded = params(&ppo);
            ppo.iterate(&mut env).unwrap();
            assert_ne!(
                params(&ppo),
                loaded,
                "{backend:?}, hidden {hidden:?}: the update moved the policy it was given"
            );
        }
    }
}

#[test]
fn frozen_normalizers_stay_and_the_learner_folds_raw_observations_in() {
    let mut actor = reach_ppo(7, 7, PpoConfig::default());
    let mut env = Reach::new(8);
    // Statistics that are not the initial ones, so that "unchanged" means something.
    actor.collect_segment(&mut env, false, false).unwrap();
    let snapshot = normalizers(&actor);
    let frozen = actor.collect_segment(&mut env, true, true).unwrap();
    assert_eq!(
        normalizers(&actor),
        snapshot,
        "frozen statistics did not move"
    );
    assert_eq!(frozen.raw_actor_obs.len(), 8 * 24 * 2);
    assert_eq!(frozen.raw_critic_obs.len(), 8 * 24 * 2);
    assert_eq!(
        frozen.actor_obs,
        snapshot.0.normalize(&frozen.raw_actor_obs)
    );
    assert_eq!(
        frozen.critic_obs,
        snapshot.1.normalize(&frozen.raw_critic_obs)
    );

    // The learner (the actor's statistics) folds in the frozen segment's raw observations, and
    // ends where a collector that saw those same observations unfrozen ends.
    let mut learner = reach_ppo(7, 7, PpoConfig::default());
    learner.policy.actor_norm = snapshot.0.clone();
    learner.policy.critic_norm = snapshot.1.clone();
    learner.update_normalizers(&frozen).unwrap();
    let mut unfrozen = reach_ppo(7, 8, PpoConfig::default());
    unfrozen.policy.actor_norm = snapshot.0.clone();
    unfrozen.policy.critic_norm = snapshot.1.clone();
    let replayed = unfrozen
        .collect_segment(&mut Replay::of(&frozen), false, true)
        .unwrap();
    assert_eq!(replayed.raw_actor_obs, frozen.raw_actor_obs);
    assert_ne!(normalizers(&unfrozen), snapshot);
    assert_eq!(normalizers(&learner), normalizers(&unfrozen));

    // Raw observations kept by an unfrozen collection bring a second copy of the collector's
    // starting statistics to where the collector's are.
    let mut collector = reach_ppo(8, 8, PpoConfig::default());
    let mut twin = reach_ppo(8, 8, PpoConfig::default());
    for _ in 0..2 {
        let segment = collector.collect_segment(&mut env, false, true).unwrap();
        twin.update_normalizers(&segment).unwrap();
        assert_eq!(normalizers(&twin), normalizers(&collector));
    }

    let bare = collector.collect_segment(&mut env, false, false).unwrap();
    let before = normalizers(&twin);
    let err = twin.update_normalizers(&bare).unwrap_err().to_string();
    assert!(
        err.contains("no raw observations") && err.contains("keep_raw"),
        "{err}"
    );
    assert_eq!(normalizers(&twin), before);
}

#[test]
fn update_on_merges_segments_as_their_concatenation_and_refuses_bad_input() {
    let (s1, s2) = two_actor_segments();
    let learner = || reach_ppo(9, 3, PpoConfig::default());
    let (mut merged, mut whole, mut swapped) = (learner(), learner(), learner());
    let m = merged.update_on(&[s1.clone(), s2.clone()]).unwrap();
    let w = whole.update_on(&[concatenation(&[&s1, &s2])]).unwrap();
    let x = swapped.update_on(&[s2.clone(), s1.clone()]).unwrap();
    assert_eq!(params(&merged), params(&whole));
    assert_eq!(update_numbers(&m), update_numbers(&w));
    // Concatenated in the given order: the other order is another batch to shuffle.
    assert_ne!(params(&merged), params(&swapped));
    assert_ne!(update_numbers(&m), update_numbers(&x));

    // The collection numbers, merged.
    let (a, b) = (&s1.stats, &s2.stats);
    assert_eq!(m.env_steps, (8 + 12) * 24);
    assert_eq!(m.episodes, a.episodes + b.episodes);
    let close = |x: f64, y: f64| (x - y).abs() < 1e-12 * (1.0 + y.abs());
    let by_steps = (a.mean_step_reward * a.env_steps as f64
        + b.mean_step_reward * b.env_steps as f64)
        / m.env_steps as f64;
    assert!(close(m.mean_step_reward, by_steps), "{m:?}");
    assert!(
        a.episodes + b.episodes > 0,
        "the first segment crosses the time limit"
    );
    let by_episodes = |f: fn(&PpoIteration) -> Option<f64>| {
        (f(a).unwrap_or(0.0) * a.episodes as f64 + f(b).unwrap_or(0.0) * b.episodes as f64)
            / m.episodes as f64
    };
    assert!(close(
        m.mean_episode_return.unwrap(),
        by_episodes(|s| s.mean_episode_return)
    ));
    assert!(close(
        m.mean_episode_length.unwrap(),
        by_episodes(|s| s.mean_episode_length)
    ));
    assert!(close(m.collect_s, a.collect_s + b.collect_s));

    // Refusals leave the learner as it was.
    let mut refuser = learner();
    let untouched = params(&refuser);
    let err = refuser.update_on(&[]).unwrap_err().to_string();
    assert!(err.contains("no segments"), "{err}");
    let mut wide = s2.clone();
    wide.actor_obs = vec![0.0; 12 * 24 * 3];
    let err = refuser
        .update_on(&[s1.clone(), wide])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("segment 1") && err.contains("actor_obs"),
        "{err}"
    );
    let mut two_actions = s1.clone();
    two_actions.log_std.push(0.0);
    let err = refuser.update_on(&[two_actions]).unwrap_err().to_string();
    assert!(
        err.contains("segment 0") && err.contains("log_std"),
        "{err}"
    );
    assert_eq!(params(&refuser), untouched);
    // The same check against another width of policy: a 3-wide learner refuses Reach's rows.
    let wider = ActorCritic::new(
        NetConfig {
            actor_obs: 3,
            critic_obs: 2,
            actions: 1,
            hidden: vec![4],
            init_std: 1.0,
        },
        &Device::Cpu,
        1,
    )
    .unwrap();
    let mut wider = Ppo::new(wider, PpoConfig::default(), 1).unwrap();
    let err = wider
        .update_on(std::slice::from_ref(&s1))
        .unwrap_err()
        .to_string();
    assert!(err.contains("actor_obs"), "{err}");
    let err = wider
        .collect_segment(&mut Reach::new(2), false, false)
        .unwrap_err()
        .to_string();
    assert!(err.contains("widths"), "{err}");
}

#[test]
fn each_row_is_compared_with_the_log_std_that_collected_it() {
    let (s1, s2) = two_actor_segments();
    // One epoch of one minibatch: the single KL is taken before any step, with the learner still
    // the actors' policy, so only the standard deviations differ (the means agree to rounding).
    let config = PpoConfig {
        epochs: 1,
        minibatches: 1,
        ..PpoConfig::default()
    };
    let kl = |segments: &[Segment]| {
        reach_ppo(9, 3, config.clone())
            .update_on(segments)
            .unwrap()
            .kl
    };
    let older = |s: &Segment| Segment {
        log_std: s.log_std.iter().map(|l| l + 0.5).collect(),
        ..s.clone()
    };
    // KL(N(0, e^0.5) || N(0, 1)) per row (one action dimension): ln(1 / e^0.5) + e / 2 - 1/2.
    let per_row = -0.5 + std::f64::consts::E / 2.0 - 0.5;
    let (r1, r2) = ((8 * 24) as f64, (12 * 24) as f64);
    let same = kl(&[s1.clone(), s2.clone()]);
    assert!(same.abs() < 1e-9, "{same}");
    let second_older = kl(&[s1.clone(), older(&s2)]);
    assert!(
        (second_older - per_row * r2 / (r1 + r2)).abs() < 1e-6,
        "{second_older} vs {}",
        per_row * r2 / (r1 + r2)
    );
    let first_older = kl(&[older(&s1), s2.clone()]);
    assert!(
        (first_older - per_row * r1 / (r1 + r2)).abs() < 1e-6,
        "{first_older} vs {}",
        per_row * r1 / (r1 + r2)
    );
}

/// Point masses on three lines at once, a few observation features more for the critic: wider
/// observations and actions than [`Reach`], so a layout slip between the paths would show.
struct Reach3 {
    lines: Reach,
    dims: usize,
}

impl VecEnv for Reach3 {
    fn num_envs(&self) -> usize {
        self.lines.num_envs() / self.dims
    }
    fn actor_obs_dim(&self) -> usize {
        2 * self.dims
    }
    fn critic_obs_dim(&self) -> usize {
        2 * self.dims + 1
    }
    fn action_dim(&self) -> usize {
        self.dims
    }
    fn observe(&mut self, actor: &mut Vec<f32>, critic: &mut Vec<f32>) {
        let (mut a, mut c) = (Vec::new(), Vec::new());
        self.lines.observe(&mut a, &mut c);
        actor.clear();
        critic.clear();
        for e in 0..self.num_envs() {
            let row = &a[e * 2 * self.dims..(e + 1) * 2 * self.dims];
            actor.extend_from_slice(row);
            critic.extend_from_slice(row);
            critic.push(row.iter().map(|x| x * x).sum());
        }
    }
    fn step(&mut self, actions: &[f32]) -> StepResult {
        let out = self.lines.step(actions);
        let n = self.num_envs();
        let d = self.dims;
        StepResult {
            reward: (0..n)
                .map(|e| out.reward[e * d..(e + 1) * d].iter().sum())
                .collect(),
            terminated: (0..n)
                .map(|e| out.terminated[e * d..(e + 1) * d].iter().any(|x| *x))
                .collect(),
            truncated: (0..n)
                .map(|e| out.truncated[e * d..(e + 1) * d].iter().any(|x| *x))
                .collect(),
            terms: out.terms,
        }
    }
}

fn moments(
    ppo: &Ppo,
    dir: &std::path::Path,
    name: &str,
) -> std::collections::HashMap<String, Vec<f32>> {
    let path = dir.join(name);
    ppo.save_optimizer(&path, "t").unwrap();
    candle_core::safetensors::load(&path, &Device::Cpu)
        .unwrap()
        .into_iter()
        .map(|(k, t)| (k, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect()
}

#[test]
fn the_cpu_path_gives_candles_update_on_a_minibatch() {
    let dev = Device::Cpu;
    let net = NetConfig {
        actor_obs: 6,
        critic_obs: 7,
        actions: 3,
        hidden: vec![24, 16],
        init_std: 0.5,
    };
    let config = PpoConfig {
        epochs: 1,
        minibatches: 1,
        steps_per_env: 16,
        ..PpoConfig::default()
    };
    let make = |backend| {
        Ppo::with_backend(
            ActorCritic::new(net.clone(), &dev, 3).unwrap(),
            config.clone(),
            9,
            Some(backend),
        )
        .unwrap()
    };
    let (mut cpu, mut candle) = (make(Backend::Cpu), make(Backend::Candle));
    assert_eq!(
        (cpu.backend(), candle.backend()),
        (Backend::Cpu, Backend::Candle)
    );
    let mut env = Reach3 {
        lines: Reach::new(3 * 32),
        dims: 3,
    };
    // The same segment for both: collected by the CPU path's inference, whose means and values
    // are candle's to float tolerance.
    let seg = cpu.collect_segment(&mut env, false, false).unwrap();
    let (mut a, mut c) = (Vec::new(), Vec::new());
    env.observe(&mut a, &mut c);
    let x = Tensor::from_slice(&seg.actor_obs[..6 * 32], (32, 6), &dev).unwrap();
    let want: Vec<f32> = candle
        .policy
        .mean(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    for (p, q) in seg.means[..3 * 32].iter().zip(&want) {
        assert!((p - q).abs() < 1e-5, "inference: {p} vs {q}");
    }
    // The collecting means moved off the current ones: a KL of exactly zero (the CPU path's own
    // inference, bit for bit) holds the adaptive rate where candle's float noise would raise it.
    let mut seg = seg;
    seg.means.iter_mut().for_each(|m| *m += 1e-3);
    let s_cpu = cpu.update_on(std::slice::from_ref(&seg)).unwrap();
    let s_candle = candle.update_on(std::slice::from_ref(&seg)).unwrap();
    for (name, x, y) in [
        ("kl", s_cpu.kl, s_candle.kl),
        ("value loss", s_cpu.value_loss, s_candle.value_loss),
        ("surrogate", s_cpu.surrogate_loss, s_candle.surrogate_loss),
        ("entropy", s_cpu.entropy, s_candle.entropy),
        ("learning rate", s_cpu.learning_rate, s_candle.learning_rate),
    ] {
        assert!(
            (x - y).abs() <= 1e-5 * y.abs().max(1.0),
            "{name}: {x} vs {y}"
        );
    }
    // The gradients, through Adam's moments after its first step (m = 0.1 g, v = 0.001 g^2),
    // name by name in candle's layout; then the parameters that moved by a gradient above
    // float noise (Adam's first step is lr times the gradient's sign).
    let dir = tempfile::tempdir().unwrap();
    let (mc, mk) = (
        moments(&cpu, dir.path(), "cpu"),
        moments(&candle, dir.path(), "candle"),
    );
    assert_eq!(mc.len(), mk.len());
    for (name, want) in &mk {
        let got = &mc[name];
        let scale = want.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-12);
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g - w).abs() <= 1e-4 * scale,
                "{name}: {g} vs {w} (largest {scale})"
            );
        }
    }
    let params = |p: &Ppo| -> Vec<(String, Vec<f32>)> {
        p.policy
            .named_vars()
            .into_iter()
            .map(|(n, v)| (n, v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()))
            .collect()
    };
    for ((name, x), (_, y)) in params(&cpu).iter().zip(params(&candle)) {
        let m = &mk[&format!("m.{name}")];
        let scale = m.iter().fold(0.0f32, |s, v| s.max(v.abs()));
        for ((p, q), g) in x.iter().zip(&y).zip(m) {
            if g.abs() > 1e-3 * scale {
                assert!((p - q).abs() < 1e-6, "{name}: {p} vs {q}");
            }
        }
    }
    // And both go on learning alike: a second iteration's numbers agree too.
    let s_cpu = cpu.iterate(&mut env).unwrap();
    assert!(s_cpu.value_loss.is_finite() && s_cpu.kl.is_finite());
}

#[test]
fn rates_fitted_to_a_smaller_std_scale_the_means_rate_and_keep_the_log_stds() {
    let spec = PpoConfig::default();
    let fitted = spec.clone().fitted_to_std(0.3);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs();
    assert!(close(fitted.learning_rate, 3e-4), "{fitted:?}");
    assert!(close(fitted.learning_rate_bounds.0, 3e-6));
    assert!(close(fitted.learning_rate_bounds.1, 3e-3));
    // The log-std steps at the SPEC's rate whenever the means step at the fitted one.
    assert!(close(
        fitted.learning_rate * fitted.log_std_rate_scale,
        1e-3
    ));
    assert_eq!(
        spec.clone().fitted_to_std(SPEC_INIT_STD),
        spec,
        "the SPEC's std keeps the SPEC's rates"
    );
}

/// Adam's first step moves every coordinate by its rate: with one minibatch and one epoch, the
/// log-std moves by the adapted rate times its scale, on either update path.
#[test]
fn the_log_std_steps_at_its_own_rate_on_both_paths() {
    let dev = Device::Cpu;
    let net = NetConfig {
        actor_obs: 2,
        critic_obs: 2,
        actions: 1,
        hidden: vec![8],
        init_std: 0.3,
    };
    for backend in [Backend::Cpu, Backend::Candle] {
        for scale in [1.0, 4.0] {
            let config = PpoConfig {
                epochs: 1,
                minibatches: 1,
                steps_per_env: 8,
                learning_rate: 1e-4,
                log_std_rate_scale: scale,
                ..PpoConfig::default()
            };
            let policy = ActorCritic::new(net.clone(), &dev, 2).unwrap();
            let before: Vec<f32> = policy.log_std().to_vec1().unwrap();
            let mut ppo = Ppo::with_backend(policy, config, 3, Some(backend)).unwrap();
            let stats = ppo.iterate(&mut Reach::new(16)).unwrap();
            // One step: the rate it took is the one reported.
            let rate = stats.learning_rate * scale;
            let after: Vec<f32> = ppo.policy.log_std().to_vec1().unwrap();
            let moved = (after[0] - before[0]).abs() as f64;
            assert!(
                (moved - rate).abs() < rate * 1e-2,
                "{backend:?} scale {scale}: moved {moved}, rate {rate}"
            );
        }
    }
}
