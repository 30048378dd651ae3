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
    let (lr, steps) = (ppo.learning_rate, ppo.optimizer.steps());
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
    assert_eq!(other.optimizer.steps(), 0);
    assert!(other.resume_optimizer(&path, "7").unwrap());
    assert_eq!((other.learning_rate, other.optimizer.steps()), (lr, steps));
    let moments = |p: &Ppo| -> Vec<f32> {
        p.optimizer
            .state()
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
