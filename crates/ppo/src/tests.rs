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
