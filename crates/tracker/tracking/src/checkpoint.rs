//! A tracker checkpoint with the optimiser state that continues it: what `train tracker`'s
//! trainer and the service set's tracker-learner both write, and how both resume from one.

use std::collections::BTreeMap;
use std::path::Path;

use gentrack_policy::{ActorCritic, PolicyError};
use gentrack_ppo::{Backend, Ppo, PpoConfig, PpoIteration};

use crate::TrackerLayout;

/// Writes `ppo`'s policy, observing in `layout`, with `provenance` to `path`, and its optimiser
/// state beside it under `tag`, each atomically.
pub fn save_tracker(
    ppo: &Ppo,
    layout: TrackerLayout,
    provenance: &BTreeMap<String, String>,
    path: &Path,
    tag: &str,
) -> Result<(), PolicyError> {
    gentrack_policy::save_policy(&ppo.policy, &layout.layout(), provenance, path)?;
    ppo.save_optimizer(&gentrack_optim::state_path(path), tag)
}

/// Where a run continues: the checkpoint it resumes, the iterations done, the tag its optimiser
/// state was saved under, and the last iteration it recorded.
#[derive(Debug, Clone, Copy)]
pub struct Resume<'a> {
    pub checkpoint: &'a Path,
    pub iterations: u64,
    pub tag: &'a str,
    pub last: Option<&'a PpoIteration>,
}

/// PPO on `policy` for a stretch of training: a fresh noise stream per stretch
/// ([`gentrack_ppo::resumed_seed`]), and when resuming, the optimiser state saved beside the
/// checkpoint under its tag, else the last recorded learning rate.
pub fn start_ppo(
    policy: ActorCritic,
    config: PpoConfig,
    seed: u64,
    backend: Option<Backend>,
    resume: Option<Resume>,
) -> Result<Ppo, PolicyError> {
    let iterations = resume.map_or(0, |r| r.iterations);
    let seed = gentrack_ppo::resumed_seed(seed, iterations);
    let mut ppo = Ppo::with_backend(policy, config, seed, backend)?;
    if let Some(r) = resume {
        ppo.resume(&gentrack_optim::state_path(r.checkpoint), r.tag, r.last)?;
    }
    Ok(ppo)
}
