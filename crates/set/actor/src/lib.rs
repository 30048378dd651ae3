//! The rollout actor: a batch of simulated G1s that collects PPO segments with the tracker the
//! learner last announced and streams them as transition batches, and runs the execution jobs
//! assigned to it with the frozen tracker version each job names, returning the per-case metrics
//! and the execution score's terms (`gentrack-execscore`).
//!
//! Flow control: an actor keeps at most [`TRANSITION_WINDOW`] batches that the learner has not
//! consumed yet (the learner's status says how many it consumed from each actor), so a slow or
//! dead learner stalls actors instead of filling memory, and a batch is never dropped for space.
//! New weights are loaded between segments: the robots' episodes go on under the new policy.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use gentrack_engines::{EngineKind, EngineSpec};
use gentrack_eval::{Case, Tracker};
use gentrack_execscore::ExecScore;
use gentrack_ppo::{Ppo, PpoConfig};
use gentrack_proto::{
    CheckpointKind, EventKind, ExecResult, Heartbeat, JobHeader, PROTOCOL_VERSION, Phase, Role,
    TrackerVersion,
};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::SimConfig;
use gentrack_tracking::{ActorLayout, Pool, Reference, TrackingEnv};
use gentrack_transport::{CheckpointStore, Ports, TRANSITION_WINDOW, checkpoint};

use gentrack_node::job::job_clip;
use gentrack_node::node_loop::NodeLoop;
use gentrack_node::segment;
use gentrack_node::{NodeError, SetConfig, load_verified};

/// The training environments of an actor: the pool's references on `robots` robots, stepped on
/// one thread (one process per core).
pub fn training_env(
    config: &SetConfig,
    model: &Model,
    seed: u64,
) -> Result<TrackingEnv, NodeError> {
    training_env_on(config, model, seed, 1)
}

/// [`training_env`] on `threads` physics threads.
pub fn training_env_on(
    config: &SetConfig,
    model: &Model,
    seed: u64,
    threads: usize,
) -> Result<TrackingEnv, NodeError> {
    let splits = gentrack_splits::SplitSet::committed()?;
    let pool = splits.training_pool(&config.tracker.pool)?;
    let library = gentrack_library::Library::open(&config.library_dir()?)?;
    let kind: EngineKind = config.actors.engine.parse()?;
    let corpus = gentrack_node::split_corpus(config, pool)?;
    Ok(gentrack_tracking::pool_env(
        pool,
        &library,
        corpus.as_ref(),
        config.actors.robots,
        kind,
        threads,
        model,
        seed,
    )?
    .0)
}

/// The actor layout of the set's tracker: its starting checkpoint's (`tracker.init`), else the
/// own layout of fresh networks.
pub fn actor_layout(config: &SetConfig) -> Result<ActorLayout, NodeError> {
    match &config.tracker.init {
        Some(init) => Ok(gentrack_tracking::load_tracker(init)?.1.actor),
        None => Ok(ActorLayout::Lookahead),
    }
}

/// The layout of the transition batches an actor of `config` sends, for a tracker that observes
/// in `actor_layout`.
pub fn layout(config: &SetConfig, actor_layout: ActorLayout) -> gentrack_proto::TransitionLayout {
    gentrack_proto::TransitionLayout {
        robots: config.actors.robots,
        steps: PpoConfig::default().steps_per_env,
        actor_obs: actor_layout.actor_obs(),
        critic_obs: gentrack_tracking::CRITIC_OBS,
        actions: gentrack_robot::constants::NUM_JOINTS,
    }
}

/// Whether loading failed only because the file is gone (pruned after a newer version).
fn pruned(e: &NodeError) -> bool {
    matches!(e, NodeError::Checkpoint(c) if matches!(&**c,
        gentrack_transport::CheckpointError::Io { source, .. }
            if source.kind() == std::io::ErrorKind::NotFound))
}

/// What an actor did, for its caller and its log.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ActorSummary {
    pub batches: u64,
    pub env_steps: u64,
    pub jobs: u32,
    pub policy_versions_loaded: u32,
    /// Generated pools (the loop's) given to the upper half of the robots.
    pub pools_loaded: u32,
    /// Announcements whose file failed its check (digest, size, format).
    pub refused_checkpoints: u32,
    /// Announcements whose file was already pruned when this actor came to it (a newer version
    /// replaced it; the learner re-announces the newest).
    pub missed_checkpoints: u32,
}

/// One rollout actor.
pub struct Actor {
    pub id: u32,
    config: SetConfig,
    ports: Ports,
    ppo: Option<Ppo>,
    env: TrackingEnv,
    model: Model,
    store: CheckpointStore,
    version: Option<u64>,
    /// The generated pool's version the upper half of the robots track (the loop's).
    pool_version: Option<u64>,
    /// Frozen judges by (kind, version), loaded once each.
    frozen: HashMap<(gentrack_proto::KindCode, u64), Tracker>,
    done_jobs: HashMap<u64, ExecResult>,
    pub summary: ActorSummary,
    started: Instant,
}

impl std::fmt::Debug for Actor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Actor")
            .field("id", &self.id)
            .field("version", &self.version)
            .finish_non_exhaustive()
    }
}

impl Actor {
    /// `incarnation` counts restarts: a restarted actor draws fresh, still reproducible, noise.
    pub fn new(config: &SetConfig, id: u32, incarnation: u32) -> Result<Actor, NodeError> {
        let model = Model::load_g1()?;
        let seed = config.tracker.seed ^ (u64::from(id) << 32) ^ (u64::from(incarnation) << 48);
        let env = training_env(config, &model, seed)?;
        Ok(Actor {
            id,
            config: config.clone(),
            ports: Ports::new(&config.set_name(), Role::Actor, id)?,
            ppo: None,
            env,
            model,
            store: CheckpointStore::new(&config.checkpoint_dir())?,
            version: None,
            pool_version: None,
            frozen: HashMap::new(),
            done_jobs: HashMap::new(),
            summary: ActorSummary::default(),
            started: Instant::now(),
        })
    }

    fn load_policy(&mut self, announcement: &gentrack_proto::Checkpoint) -> Result<(), NodeError> {
        let (policy, layout) = load_verified(announcement)?;
        self.env.set_layout(layout);
        let seed =
            self.config.tracker.seed ^ 0xAC70 ^ (u64::from(self.id) << 20) ^ announcement.version;
        match &mut self.ppo {
            Some(ppo) => ppo.set_policy(policy)?,
            None => {
                let update = self.config.tracker.update;
                self.ppo = Some(Ppo::with_backend(
                    policy,
                    PpoConfig::default(),
                    seed,
                    update,
                )?)
            }
        }
        self.version = Some(announcement.version);
        self.summary.policy_versions_loaded += 1;
        Ok(())
    }

    /// Gives the generated pool of an announcement to the upper half of the robots.
    fn load_pool(&mut self, announcement: &gentrack_proto::Checkpoint) -> Result<(), NodeError> {
        let bytes = checkpoint::verified_bytes(announcement)?;
        let pool = gentrack_genpool::GeneratedPool::from_bytes(&bytes)
            .map_err(|e| NodeError::Job(format!("{}: {e}", announcement.path.as_str())))?;
        if !pool.is_empty() {
            let kin = Kinematics::new(&self.model);
            let control_hz = 1.0 / SimConfig::default().control_dt();
            // A pool version holds the last one's motions (an id names one motion in a run):
            // their references move over, so the actor never holds two copies of the pool.
            self.env.replace_generated(|old| {
                let mut known: HashMap<String, Reference> = old
                    .map(Pool::into_references)
                    .unwrap_or_default()
                    .into_iter()
                    .map(|r| (r.id.clone(), r))
                    .collect();
                let references = pool
                    .entries
                    .iter()
                    .zip(&pool.motions)
                    .map(|(e, m)| {
                        known
                            .remove(&e.id)
                            .unwrap_or_else(|| Reference::new(&e.id, m, control_hz, &kin))
                    })
                    .collect();
                Pool::new(references)
            });
        }
        self.pool_version = Some(announcement.version);
        self.summary.pools_loaded += 1;
        Ok(())
    }

    fn run_job(&mut self, header: &JobHeader, payload: &[f32]) -> ExecResult {
        let mut result = ExecResult {
            protocol: PROTOCOL_VERSION,
            actor: self.id,
            job: header.job,
            tracker_version: header.tracker_version,
            round: header.round,
            status: 1,
            frames: header.frames,
            first_fall_frame: gentrack_proto::NEVER_FELL,
            case: header.case,
            ..Default::default()
        };
        let outcome = (|| -> Result<(gentrack_eval::CaseResult, ExecScore), NodeError> {
            let clip = job_clip(header, payload)?;
            let v = header.tracker_version.0;
            let kind = header
                .tracker_kind
                .get()
                .filter(|k| matches!(k, CheckpointKind::Tracker | CheckpointKind::Judge))
                .ok_or_else(|| {
                    NodeError::Job(format!(
                        "job {}: tracker kind {} is no tracker",
                        header.job, header.tracker_kind
                    ))
                })?;
            let key = (kind.code(), v);
            if !self.frozen.contains_key(&key) {
                // A frozen judge is a sealed file of the run: its sidecar digest vouches for it.
                let sealed = self.store.sealed(kind, v)?;
                let (policy, layout) = load_verified(&sealed)?;
                self.frozen.insert(
                    key,
                    Tracker::new(
                        policy,
                        layout,
                        &format!("{} v{v}", kind.name()),
                        &self.model,
                    ),
                );
            }
            let tracker = self.frozen.get_mut(&key).expect("inserted above");
            let kind: EngineKind = self.config.actors.engine.parse()?;
            let mut engine = EngineSpec::new(kind, SimConfig::default()).build(&self.model)?;
            let kin = Kinematics::new(&self.model);
            let case = Case {
                split: "job".into(),
                id: header.case.as_str().to_owned(),
                clip,
            };
            let r = gentrack_eval::rollout(engine.as_mut(), &self.model, &kin, tracker, &case)?;
            let score = ExecScore::new(&r.reference, &r.execution)
                .map_err(|e| NodeError::Job(format!("job {}: {e}", header.job)))?;
            Ok((r, score))
        })();
        match outcome {
            Ok((r, score)) => {
                let m = &r.metrics;
                result.status = 0;
                result.frames = m.frames as u32;
                result.first_fall_frame =
                    ExecResult::fall_code(m.first_fall_frame.map(|f| f as u32));
                result.completion = score.completion;
                result.mpjpe_mm = m.mpjpe_mm();
                result.e_g_mm = m.e_g_mm();
                result.mpjve_mps = m.mpjve_mps();
                result.root_vel_err_mps = m.root_vel_err_mps();
                result.joint_error_rad = r.joint_error_rad();
                result.max_joint_error_rad = score.max_joint_error_rad;
                result.root_traj_error_m = score.root_traj_error_m;
                result.root_disp_error_m = score.root_disp_error_m;
                result.s_exec = score.s_exec;
                result.fell = u32::from(m.fell);
                result.unexpected_fall = u32::from(score.fell());
            }
            Err(e) => eprintln!(
                "actor {}: job {} ({}): {e}",
                self.id,
                header.job,
                header.case.as_str()
            ),
        }
        result
    }

    /// Runs until `stop` is set or the coordinator announces shutdown.
    pub fn run(&mut self, stop: &Arc<AtomicBool>) -> Result<ActorSummary, NodeError> {
        let ports = &self.ports;
        let layout = layout(&self.config, actor_layout(&self.config)?);
        let transitions = ports.transition_publisher(layout.len())?;
        let checkpoints = ports.checkpoint_subscriber()?;
        let events = ports.event_subscriber()?;
        let learner = ports.learner_subscriber()?;
        let jobs = ports.job_subscriber()?;
        let results = ports.result_publisher()?;
        let heartbeats = ports.heartbeat_publisher()?;
        // Flow control against the learner instance now running (a restarted learner has consumed
        // nothing of what was sent to the one before).
        let (mut consumed, mut instance, mut baseline) = (0u64, 0u64, 0u64);
        let mut steps_at_beat = 0u64;
        // The coordinator's phase: training segments are collected only in TrackerTraining.
        let mut phase: Option<Phase> = None;
        let mut node = NodeLoop::new(format!("actor {}", self.id), &self.ports.set, stop);
        while let Some(events) = node.begin(&events)? {
            for e in events {
                if e.event_kind() == Some(EventKind::Phase) {
                    phase = e.round_phase();
                }
            }
            let announced = gentrack_transport::drain(&checkpoints)?;
            let newest = |kind: CheckpointKind| {
                announced
                    .iter()
                    .filter(|c| c.checkpoint_kind() == Some(kind))
                    .max_by_key(|c| c.version)
                    .copied()
            };
            if let Some(c) = newest(CheckpointKind::Tracker)
                && self.version.is_none_or(|v| c.version > v)
                && let Err(e) = self.load_policy(&c)
            {
                if pruned(&e) {
                    self.summary.missed_checkpoints += 1;
                } else {
                    self.summary.refused_checkpoints += 1;
                    eprintln!("actor {}: tracker v{}: {e}", self.id, c.version);
                }
            }
            // Reference-only continuation trains on the base pool alone.
            let mixed = self.config.cotrain.as_ref().is_some_and(|l| {
                l.tracker_references == gentrack_node::config::TrackerReferences::BaseAndGenerated
            });
            if let Some(c) = newest(CheckpointKind::Pool)
                && mixed
                && self.pool_version.is_none_or(|v| c.version > v)
                && let Err(e) = self.load_pool(&c)
            {
                self.summary.refused_checkpoints += 1;
                eprintln!("actor {}: generated pool v{}: {e}", self.id, c.version);
            }
            if let Some(status) = gentrack_transport::latest(&learner)? {
                if status.instance != instance {
                    instance = status.instance;
                    baseline = self.summary.batches;
                }
                consumed = status.consumed[self.id as usize];
            }
            let clock = Instant::now();
            let mut answers = Vec::new();
            while let Some(job) = jobs
                .receive()
                .map_err(|e| NodeError::Job(format!("{e:?}")))?
            {
                let header = *job.user_header();
                if header.actor != self.id {
                    continue;
                }
                // A job published again (its result was not seen yet) is answered from the record.
                let result = match self.done_jobs.get(&header.job) {
                    Some(r) => *r,
                    None => {
                        let r = self.run_job(&header, job.payload());
                        self.done_jobs.insert(header.job, r);
                        self.summary.jobs += 1;
                        r
                    }
                };
                answers.push(result);
            }
            let in_flight = self.summary.batches.saturating_sub(consumed.max(baseline));
            let mut segment = None;
            if let (Some(ppo), Some(version)) = (&mut self.ppo, self.version)
                && instance != 0
                && phase == Some(Phase::TrackerTraining)
                && (in_flight as usize) < TRANSITION_WINDOW
            {
                let seg = ppo.collect_segment(&mut self.env, true, true)?;
                if segment::check(&seg)? != layout {
                    return Err(NodeError::Job(format!(
                        "a segment of layout {:?}, the set's is {layout:?}",
                        segment::layout(&seg)
                    )));
                }
                self.summary.batches += 1;
                self.summary.env_steps += seg.stats.env_steps as u64;
                segment = Some((seg, version));
            }
            let worked = !answers.is_empty() || segment.is_some();
            if worked {
                node.worked(clock);
            }
            // The coordinator counts a round's work from heartbeats, and a result or a batch can
            // end the round's step: the beat that carries this work goes out before them.
            if worked || node.beat_due() {
                let busy = node.beat();
                heartbeats
                    .send_copy(Heartbeat {
                        protocol: PROTOCOL_VERSION,
                        role: Role::Actor.code(),
                        id: self.id,
                        pid: std::process::id(),
                        uptime_ms: self.started.elapsed().as_millis() as u64,
                        policy_version: self.version.unwrap_or(0),
                        env_steps: self.summary.env_steps,
                        steps_per_s: (self.summary.env_steps - steps_at_beat) as f64
                            / busy.window_s,
                        batches: self.summary.batches,
                        queue_depth: in_flight as u32,
                        jobs_done: self.summary.jobs,
                        busy: busy.share,
                        busy_s: busy.total_s,
                    })
                    .map_err(|e| NodeError::Job(format!("heartbeat: {e:?}")))?;
                steps_at_beat = self.summary.env_steps;
            }
            for result in answers {
                results
                    .send_copy(result)
                    .map_err(|e| NodeError::Job(format!("sending a result: {e:?}")))?;
            }
            if let Some((seg, version)) = segment {
                let sample = transitions
                    .loan_slice_uninit(layout.len())
                    .map_err(|e| NodeError::Job(format!("loaning a transition batch: {e:?}")))?;
                let mut sample = sample.write_from_fn(|_| 0.0);
                segment::write(&seg, sample.payload_mut())?;
                *sample.user_header_mut() =
                    segment::header(&seg, self.id, TrackerVersion(version), self.summary.batches);
                sample
                    .send()
                    .map_err(|e| NodeError::Job(format!("sending a transition batch: {e:?}")))?;
            }
            if !worked {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        Ok(self.summary.clone())
    }
}
