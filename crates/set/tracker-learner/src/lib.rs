//! The tracker-learner: PPO (`gentrack-ppo`, the tracker issue's recipe) on the segments actors
//! stream, one update per `batch_env_steps` transitions, each update published as a new tracker
//! version (a sealed checkpoint file plus an announcement).
//!
//! Off-policy lag is bounded: a batch collected by a policy more than `max_policy_lag` versions
//! older than the learner's is dropped and counted (`dropped_stale`), never used; a gap in an
//! actor's batch sequence is counted as lost. Both travel in every [`LearnerStatus`].
//!
//! Restarting resumes from the newest sealed checkpoint in the run's checkpoint folder, with the
//! optimiser's state saved beside it and the metrics up to it: nothing half-written is ever read.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use gentrack_policy::ActorCritic;
use gentrack_ppo::{Ppo, Segment};
use gentrack_proto::{
    CheckpointKind, Heartbeat, LearnerStatus, MAX_ACTORS, PROTOCOL_VERSION, Role, TrackerVersion,
};
use gentrack_records::LearnerIteration;
use gentrack_tracking::{ActorLayout, TrackerLayout};
use gentrack_transport::{CheckpointStore, Ports};

use gentrack_node::node_loop::NodeLoop;
use gentrack_node::run_dir::{RoundBoundary, roll_back};
use gentrack_node::segment;
use gentrack_node::{NodeError, SetConfig, load_verified};

/// Versions kept on disk besides evaluation versions (multiples of `every_versions`).
const KEEP_RECENT: u64 = 3;

/// The tracker-learner's state.
pub struct TrackerLearner {
    config: SetConfig,
    ports: Ports,
    store: CheckpointStore,
    pub ppo: Ppo,
    /// What the tracker's actor observes and what its actions mean (its starting checkpoint's
    /// layout).
    pub layout: TrackerLayout,
    pub status: LearnerStatus,
    announcement: gentrack_proto::Checkpoint,
    last_sequence: [u64; MAX_ACTORS],
    history: Vec<LearnerIteration>,
    /// Versions the coordinator made judges (frozen evaluations, round exports): never pruned.
    judges: std::collections::HashSet<u64>,
    started: Instant,
}

impl std::fmt::Debug for TrackerLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrackerLearner")
            .field("version", &self.status.policy_version)
            .finish_non_exhaustive()
    }
}

/// The tracker-learner's records of a set (`tracker.metrics.jsonl`).
pub fn metrics_path(config: &SetConfig) -> PathBuf {
    config
        .set
        .run_dir
        .join(gentrack_records::TRACKER_ITERATIONS)
}

impl TrackerLearner {
    /// Starts from the newest sealed checkpoint of the run, else from `tracker.init`, else from
    /// fresh networks (SPEC.md section 4 with `init_std`) for the seed; version 0 is sealed and
    /// announced before any actor collects.
    ///
    /// A loop set's first incarnation (the set started, or started again) resumes at the last
    /// round boundary: the versions after the last round's export are what an interrupted round
    /// trained, and are removed. A restarted learner within a run resumes from its newest.
    pub fn new(config: &SetConfig, incarnation: u32) -> Result<TrackerLearner, NodeError> {
        let store = CheckpointStore::new(&config.checkpoint_dir())?;
        if config.cotrain.is_some() && incarnation == 0 {
            let boundary = RoundBoundary::read(config)?;
            let keep = boundary.map(|b| b.tracker_version);
            let dropped = roll_back(&store, CheckpointKind::Tracker, keep)?;
            if !dropped.is_empty() {
                eprintln!(
                    "tracker-learner: resuming at the round boundary {boundary:?}: removed tracker versions {dropped:?}"
                );
            }
        }
        let device = gentrack_policy::candle_device();
        let mut status = LearnerStatus {
            instance: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(1, |d| d.as_nanos() as u64)
                .max(1),
            ..Default::default()
        };
        let resumed = store.latest(CheckpointKind::Tracker)?;
        let mut history = Vec::new();
        let (policy, layout) = match &resumed {
            Some(latest) => {
                let loaded = load_verified(latest)?;
                status.policy_version = TrackerVersion(latest.version);
                history = gentrack_records::read_lines_if_present(&metrics_path(config))?;
                history.retain(|r: &LearnerIteration| r.policy_version <= latest.version);
                if let Some(last) = history.last() {
                    status.iteration = last.iteration;
                    status.env_steps = last.total_env_steps;
                }
                loaded
            }
            None => match &config.tracker.init {
                Some(init) => {
                    let (ck, layout) = gentrack_tracking::load_tracker(init)?;
                    (ck.policy, layout)
                }
                None => {
                    let net = config.tracker.net();
                    (
                        ActorCritic::new(net, &device, config.tracker.seed)?,
                        ActorLayout::Lookahead.into(),
                    )
                }
            },
        };
        let checkpoint = store.path(CheckpointKind::Tracker, status.policy_version.0);
        let tag = status.policy_version.to_string();
        let ppo_config = config.tracker.ppo_config_for(policy.config.init_std);
        let ppo = gentrack_tracking::start_ppo(
            policy,
            ppo_config,
            config.tracker.seed,
            config.tracker.update,
            resumed.is_some().then(|| gentrack_tracking::Resume {
                checkpoint: &checkpoint,
                iterations: status.iteration,
                tag: &tag,
                last: history.last().map(|r| &r.ppo),
            }),
        )?;
        let ports = Ports::new(&config.set_name(), Role::TrackerLearner, 0)?;
        let mut learner = TrackerLearner {
            config: config.clone(),
            ports,
            store,
            ppo,
            layout,
            status,
            announcement: Default::default(),
            last_sequence: [0; MAX_ACTORS],
            history,
            judges: Default::default(),
            started: Instant::now(),
        };
        learner.announcement = match resumed {
            Some(latest) => latest,
            None => learner.publish_version()?,
        };
        Ok(learner)
    }

    /// Writes the current policy as version `status.policy_version`, atomically, with its
    /// optimiser state, then seals it.
    fn publish_version(&mut self) -> Result<gentrack_proto::Checkpoint, NodeError> {
        let v = self.status.policy_version.0;
        let path = self.store.path(CheckpointKind::Tracker, v);
        let mut provenance = BTreeMap::new();
        provenance.insert("iterations".to_owned(), self.status.iteration.to_string());
        provenance.insert("env_steps".to_owned(), self.status.env_steps.to_string());
        provenance.insert("policy_version".to_owned(), v.to_string());
        provenance.insert("seed".to_owned(), self.config.tracker.seed.to_string());
        provenance.insert("pool".to_owned(), self.config.tracker.pool.clone());
        provenance.insert("config".to_owned(), self.config.path.display().to_string());
        provenance.insert(
            "command".to_owned(),
            "gentrack launch (tracker-learner)".to_owned(),
        );
        gentrack_tracking::save_tracker(
            &self.ppo,
            self.layout,
            &provenance,
            &path,
            &v.to_string(),
        )?;
        // Metrics before the seal: a resume keeps the records up to the sealed version, so a
        // death between the two redoes this version and the file stays one record per version.
        self.write_metrics()?;
        let sealed = self.store.seal(CheckpointKind::Tracker, v)?;
        self.prune(v);
        Ok(sealed)
    }

    /// Drops checkpoint files no one can need: older than the last few and not an evaluation's.
    fn prune(&self, newest: u64) {
        let every = self.config.evaluation.every_versions;
        if newest < KEEP_RECENT {
            return;
        }
        let old = newest - KEEP_RECENT;
        if old == 0 || (every > 0 && old.is_multiple_of(every)) || self.judges.contains(&old) {
            return;
        }
        let path = self.store.path(CheckpointKind::Tracker, old);
        for p in [
            gentrack_optim::state_path(&path),
            PathBuf::from(format!("{}.sha256", path.display())),
            path,
        ] {
            let _ = std::fs::remove_file(p);
        }
    }

    fn write_metrics(&self) -> Result<(), NodeError> {
        Ok(gentrack_records::write_lines(
            &metrics_path(&self.config),
            &self.history,
        )?)
    }

    /// One PPO update on `pending`; publishes the new version.
    fn update(&mut self, pending: &[Segment]) -> Result<(), NodeError> {
        for seg in pending {
            self.ppo.update_normalizers(seg)?;
        }
        let stats = self.ppo.update_on(pending)?;
        self.status.iteration += 1;
        self.status.policy_version = self.status.policy_version.next();
        self.status.env_steps += stats.env_steps as u64;
        if let Some(r) = stats.mean_episode_return {
            self.status.mean_episode_return = r;
        }
        if let Some(l) = stats.mean_episode_length {
            self.status.mean_episode_length = l;
        }
        self.status.mean_step_reward = stats.mean_step_reward;
        self.status.kl = stats.kl;
        self.status.learning_rate = stats.learning_rate;
        self.status.update_s = stats.update_s;
        self.history.push(LearnerIteration {
            ppo: stats,
            iteration: self.status.iteration,
            policy_version: self.status.policy_version.0,
            total_env_steps: self.status.env_steps,
            dropped_stale_batches: self.status.dropped_stale,
            lost_batches: self.status.lost_batches,
            segments: pending.len(),
            wall_s: self.started.elapsed().as_secs_f64(),
        });
        self.announcement = self.publish_version()?;
        Ok(())
    }

    /// Consumes batches until `stop` or a shutdown event; returns the final status.
    pub fn run(&mut self, stop: &Arc<AtomicBool>) -> Result<LearnerStatus, NodeError> {
        let transitions = self.ports.transition_subscriber()?;
        let events = self.ports.event_subscriber()?;
        let status_pub = self.ports.learner_publisher()?;
        let checkpoints = self.ports.checkpoint_publisher()?;
        let heartbeats = self.ports.heartbeat_publisher()?;
        let mut pending: Vec<Segment> = Vec::new();
        let mut pending_steps = 0usize;
        let mut steps_at_beat = self.status.env_steps;
        let mut batches = 0u64;
        let send_err = |e: &dyn std::fmt::Debug| NodeError::Job(format!("learner publish: {e:?}"));
        // Every update is sealed as it is published: nothing sealed is lost by stopping.
        let mut node = NodeLoop::new("tracker-learner", &self.ports.set, stop);
        while let Some(events) = node.begin(&events)? {
            for e in events {
                if e.event_kind() == Some(gentrack_proto::EventKind::Judge) {
                    self.judges.insert(e.value);
                }
            }
            let clock = Instant::now();
            let mut got = false;
            while let Some(sample) = transitions
                .receive()
                .map_err(|e| NodeError::Job(format!("receiving transitions: {e:?}")))?
            {
                got = true;
                batches += 1;
                let h = *sample.user_header();
                let a = h.actor as usize;
                if a >= MAX_ACTORS {
                    self.status.lost_batches += 1;
                    continue;
                }
                if h.sequence > self.last_sequence[a] + 1 && self.last_sequence[a] > 0 {
                    self.status.lost_batches += h.sequence - self.last_sequence[a] - 1;
                }
                self.last_sequence[a] = self.last_sequence[a].max(h.sequence);
                self.status.consumed[a] = self.last_sequence[a];
                self.status.actors = self.status.actors.max(h.actor + 1);
                let rows = (h.robots * h.steps) as u64;
                self.status.received_steps[a] += rows;
                if h.policy_version.0 + self.config.tracker.max_policy_lag
                    < self.status.policy_version.0
                {
                    self.status.dropped_stale += 1;
                    continue;
                }
                if self.status.env_steps >= self.config.tracker.budget_env_steps as u64 {
                    continue;
                }
                let seg = segment::read(&h, sample.payload())?;
                pending_steps += seg.stats.env_steps;
                pending.push(seg);
                if pending_steps >= self.config.tracker.batch_env_steps {
                    break;
                }
            }
            // What was consumed is said at once, before an update: an actor whose window is
            // full collects its next batch while this one trains (the lag `max_policy_lag`
            // admits), instead of waiting for the update and the next heartbeat.
            if got {
                status_pub
                    .send_copy(self.status)
                    .map_err(|e| send_err(&e))?;
            }
            if pending_steps >= self.config.tracker.batch_env_steps {
                let batch = std::mem::take(&mut pending);
                pending_steps = 0;
                self.update(&batch)?;
                checkpoints
                    .send_copy(self.announcement)
                    .map_err(|e| send_err(&e))?;
                status_pub
                    .send_copy(self.status)
                    .map_err(|e| send_err(&e))?;
            }
            if got {
                node.worked(clock);
            } else {
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            if node.beat_due() {
                let busy = node.beat();
                self.status.steps_per_s =
                    (self.status.env_steps - steps_at_beat) as f64 / busy.window_s;
                status_pub
                    .send_copy(self.status)
                    .map_err(|e| send_err(&e))?;
                // Re-announced so actors that start or restart later catch up.
                checkpoints
                    .send_copy(self.announcement)
                    .map_err(|e| send_err(&e))?;
                heartbeats
                    .send_copy(Heartbeat {
                        protocol: PROTOCOL_VERSION,
                        role: Role::TrackerLearner.code(),
                        id: 0,
                        pid: std::process::id(),
                        uptime_ms: self.started.elapsed().as_millis() as u64,
                        policy_version: self.status.policy_version.0,
                        env_steps: self.status.env_steps,
                        steps_per_s: self.status.steps_per_s,
                        batches,
                        queue_depth: pending.len() as u32,
                        jobs_done: 0,
                        busy: busy.share,
                        busy_s: busy.total_s,
                    })
                    .map_err(|e| send_err(&e))?;
                steps_at_beat = self.status.env_steps;
            }
        }
        Ok(self.status)
    }
}
