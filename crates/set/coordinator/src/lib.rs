//! The coordinator: owns the schedule (tracker training until the budget, a frozen evaluation
//! every `every_versions` tracker versions and at the end), the checkpoint versions (which tracker
//! is the frozen judge of an evaluation), the explicit assignment of execution jobs to actors, and
//! the supervision of the set's processes through a [`Supervisor`].
//!
//! A dead actor (its process exited without being asked, or iceoryx2 lists its node as dead) has
//! its stale shared-memory resources removed, is restarted (up to `max_restarts`), and its
//! unfinished jobs go to the other actors. A dead learner is restarted to resume from its last
//! sealed checkpoint, or stops the set, as configured.
//!
//! With a `[bridge]` section the coordinator also starts the hub bridge, and actors on other
//! hosts (`gentrack join`, ids after the local ones) take part: they train and are assigned jobs
//! while their heartbeats arrive, and an actor silent for [`REMOTE_SILENCE`] counts as dead (its
//! jobs are reassigned; its own host restarts it).

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gentrack_proto::{
    CheckpointKind, Evaluation, Event, EventKind, ExecResult, Heartbeat, JOB_FRAME, LearnerStatus,
    PROTOCOL_VERSION, Phase, Role, Round, TrackerVersion,
};
use gentrack_records::{EvaluationRecord, FinalCheckpoint, FinalRecord, RoundRecord, StopReason};
use gentrack_transport::{Ports, liveness};

use gentrack_node::config::OnLearnerExit;
use gentrack_node::run_dir::{FINAL_DIR, RoundBoundary, rounds_path};
use gentrack_node::{NodeError, SetConfig, heartbeat_every, io};

use crate::jobs::{Jobs, PendingJobs};
use crate::round::{Announced, JobCase, Next, Opening, Purpose, RoundState};

pub use crate::round::{FROZEN_JUDGE, GENERATOR_PHASES, ROUND_PHASES};

mod jobs;
pub mod join;
pub mod processes;
mod round;

/// How a supervised process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// It stopped by itself with success (after a shutdown).
    Clean,
    /// It died or failed.
    Failed,
}

/// Starts and watches the set's processes: real processes ([`processes::Processes`]
/// in the binary), or threads in a test.
pub trait Supervisor {
    /// Starts a process; `incarnation` counts its restarts. An earlier process of the same role
    /// and id that is still known (the registry saw it die before its exit was reaped) is
    /// replaced: its exit is never reported, so one death is one restart.
    fn start(&mut self, role: Role, id: u32, incarnation: u32) -> Result<(), NodeError>;
    /// The processes that ended since the last call.
    fn exited(&mut self) -> Vec<(Role, u32, Exit)>;
    /// Waits up to `grace` for every process to end (they were sent a shutdown), then kills the
    /// rest.
    fn stop_all(&mut self, grace: Duration);
}

/// What a run did: the coordinator's record, written to `<run_dir>/summary.json`.
pub use gentrack_records::RunSummary;

/// Unfinished jobs are published again after this long (`Jobs::resend` says why).
const JOB_RESEND: Duration = Duration::from_secs(5);
/// A remote actor whose heartbeats (4 Hz) stop for this long is taken for dead.
pub const REMOTE_SILENCE: Duration = Duration::from_secs(3);

/// The actors jobs may go to: the live local ones, then the remote ones heard from lately.
fn assignable(live: &[bool], remote: &BTreeMap<u32, (Instant, bool)>) -> Vec<u32> {
    let local = (0..live.len() as u32).filter(|a| live[*a as usize]);
    local
        .chain(remote.iter().filter(|(_, (_, a))| *a).map(|(id, _)| *id))
        .collect()
}

/// A tracker-only set's evaluations: every `every` tracker versions as the learner passes them,
/// and the final version once the budget is trained out.
#[derive(Debug)]
struct EvaluationSchedule {
    every: u64,
    next: u64,
    last: Option<u64>,
    /// The evaluations opened so far (each is a "round" of the set's events).
    round: u32,
    final_done: bool,
}

impl EvaluationSchedule {
    fn new(every: u64) -> EvaluationSchedule {
        EvaluationSchedule {
            every,
            next: if every > 0 { every } else { u64::MAX },
            last: None,
            round: 0,
            final_done: false,
        }
    }

    /// The evaluation due now, as (round, tracker version), with the learner at `version`.
    fn due(&mut self, version: u64, trained_out: bool) -> Option<(u32, u64)> {
        let due = if version >= self.next {
            let v = self.next;
            self.next = self.next.saturating_add(self.every);
            Some(v)
        } else if trained_out && !self.final_done {
            self.final_done = true;
            // The final version, unless the schedule just evaluated it.
            (self.last != Some(version)).then_some(version)
        } else {
            None
        };
        let version = due?;
        self.last = Some(version);
        self.round += 1;
        Some((self.round, version))
    }
}

/// A finished set of jobs as an evaluation: the message for the monitor, and the record of
/// `summary.json` (`split` names the cases). Errors and distances are weighted by frames; a case
/// succeeds when it ran and never fell (the fall-only rule).
fn evaluation_of(pe: &PendingJobs, split: &str) -> (Evaluation, EvaluationRecord) {
    let ran: Vec<&ExecResult> = pe.results.values().filter(|r| r.status == 0).collect();
    let frames: u64 = pe.results.values().map(|r| u64::from(r.frames)).sum();
    let weighted = |f: &dyn Fn(&ExecResult) -> f64| {
        pe.results
            .values()
            .map(|r| f(r) * f64::from(r.frames))
            .sum::<f64>()
            / frames.max(1) as f64
    };
    let cases = pe.cases.len().max(1) as f64;
    let succeeded = ran.iter().filter(|r| r.fell_at().is_none()).count();
    let eval = Evaluation {
        protocol: PROTOCOL_VERSION,
        round: Round(pe.round),
        tracker_version: TrackerVersion(pe.version),
        cases: pe.cases.len() as u32,
        succeeded: succeeded as u32,
        frames,
        sr_percent: 100.0 * succeeded as f64 / cases,
        mpjpe_mm: weighted(&|r| r.mpjpe_mm),
        e_g_mm: weighted(&|r| r.e_g_mm),
        completion: pe.results.values().map(|r| r.completion).sum::<f64>() / cases,
        reassigned: pe.reassigned,
        ..Default::default()
    };
    let record = EvaluationRecord {
        round: pe.round,
        tracker_version: pe.version,
        split: split.to_owned(),
        cases: eval.cases,
        cases_run: ran.len(),
        succeeded: eval.succeeded,
        sr_percent: eval.sr_percent,
        mpjpe_mm: eval.mpjpe_mm,
        e_g_mm: eval.e_g_mm,
        completion: eval.completion,
        s_exec_mean: ran.iter().map(|r| r.s_exec).sum::<f64>() / ran.len().max(1) as f64,
        frames: eval.frames,
        jobs_reassigned: eval.reassigned,
        by_actor: pe
            .results
            .values()
            .map(|r| (r.case.as_str().to_owned(), r.actor))
            .collect(),
    };
    (eval, record)
}

/// The coordinator of one set.
pub struct Coordinator {
    config: SetConfig,
    ports: Ports,
    actors: usize,
    started: Instant,
    pub summary: RunSummary,
}

impl std::fmt::Debug for Coordinator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Coordinator")
            .field("actors", &self.actors)
            .finish_non_exhaustive()
    }
}

impl Coordinator {
    /// Cleans what dead processes of an earlier run of this set left in shared memory, then
    /// opens the coordinator's node.
    pub fn new(config: &SetConfig, actors: usize) -> Result<Coordinator, NodeError> {
        if actors == 0 || actors > gentrack_proto::MAX_ACTORS {
            return Err(NodeError::Supervision(format!(
                "{actors} actors: 1-{} are possible",
                gentrack_proto::MAX_ACTORS
            )));
        }
        let cleaned = liveness::clean_dead(&config.set_name())?.len();
        std::fs::create_dir_all(&config.set.run_dir).map_err(io(&config.set.run_dir))?;
        Ok(Coordinator {
            config: config.clone(),
            ports: Ports::new(&config.set_name(), Role::Coordinator, 0)?,
            actors,
            started: Instant::now(),
            summary: RunSummary {
                actors,
                dead_nodes_cleaned: cleaned,
                ..Default::default()
            },
        })
    }

    fn evaluation_cases(&self) -> Result<Vec<JobCase>, NodeError> {
        let splits = gentrack_splits::SplitSet::committed()?;
        let split = splits.get(&self.config.evaluation.split)?;
        let library = gentrack_library::Library::open(&self.config.library_dir()?)?;
        split.verify(&library)?;
        split
            .clips
            .iter()
            .map(|c| {
                let clip = library.load(&c.id)?;
                Ok(JobCase {
                    id: c.id.clone(),
                    payload: gentrack_node::job::clip_payload(&clip),
                    frames: clip.frames(),
                    fps: clip.fps,
                })
            })
            .collect()
    }

    fn write_summary(&mut self) -> Result<(), NodeError> {
        self.summary.wall_s = self.started.elapsed().as_secs_f64();
        let path = self.config.set.run_dir.join(gentrack_records::SUMMARY);
        Ok(gentrack_records::write_json(&path, &self.summary)?)
    }

    /// A `judge = "frozen"` loop's judge, copied into the run's store and sealed once (a resumed
    /// run keeps the copy it judged with, and refuses a changed file).
    fn import_judge(&self, path: &std::path::Path) -> Result<(), NodeError> {
        let store = gentrack_transport::CheckpointStore::new(&self.config.checkpoint_dir())?;
        let bytes = std::fs::read(path).map_err(io(path))?;
        if let Ok(sealed) = store.sealed(CheckpointKind::Judge, FROZEN_JUDGE) {
            if sealed.sha256 == gentrack_transport::checkpoint::sha256(&bytes) {
                return Ok(());
            }
            return Err(NodeError::Job(format!(
                "loop.judge_tracker {}: differs from the judge this run already used ({})",
                path.display(),
                sealed.path.as_str()
            )));
        }
        let to = store.path(CheckpointKind::Judge, FROZEN_JUDGE);
        gentrack_atomic::write_bytes(&to, &bytes).map_err(io(&to))?;
        store.seal(CheckpointKind::Judge, FROZEN_JUDGE)?;
        eprintln!("coordinator: the frozen judge is {}", path.display());
        Ok(())
    }

    /// Copies the loop's last exported tracker and last generator to `<run_dir>/final/`, with
    /// `final.json` naming their versions and digests.
    fn export_final(&self, tracker: u64, rounds: u32) -> Result<(), NodeError> {
        let store = gentrack_transport::CheckpointStore::new(&self.config.checkpoint_dir())?;
        let dir = self.config.set.run_dir.join(FINAL_DIR);
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        let export = |kind, version, name: &str| -> Result<FinalCheckpoint, NodeError> {
            let (sealed, bytes) = store.sealed_bytes(kind, version)?;
            let to = dir.join(format!("{name}.safetensors"));
            gentrack_atomic::write_bytes(&to, &bytes).map_err(io(&to))?;
            Ok(FinalCheckpoint {
                version,
                from: sealed.path.as_str().to_owned(),
                sha256: gentrack_transport::checkpoint::hex(&sealed.sha256),
            })
        };
        let record = FinalRecord {
            config: self.config.path.clone(),
            seed: self.config.cotrain.as_ref().map(|l| l.seed),
            tracker: export(CheckpointKind::Tracker, tracker, "tracker")?,
            generator: export(CheckpointKind::Generator, u64::from(rounds), "generator")?,
        };
        gentrack_records::write_json(&dir.join(gentrack_records::FINAL_RECORD), &record)?;
        eprintln!(
            "coordinator: final tracker and generator in {}",
            dir.display()
        );
        Ok(())
    }

    /// Records a finished round (`rounds.jsonl`, the boundary a resumed run starts after) and
    /// returns the next round and the tracker this one exported.
    fn close_round(&mut self, r: RoundState) -> Result<(u32, Option<u64>), NodeError> {
        let round = r.round;
        let (record, export) = r.close();
        self.summary.rounds.push(record);
        gentrack_records::write_lines(&rounds_path(&self.config), &self.summary.rounds)?;
        self.write_summary()?;
        Ok((round + 1, Some(export)))
    }

    /// Runs the set to its budget (or until `stop`), supervising through `sup`.
    pub fn run(
        &mut self,
        sup: &mut dyn Supervisor,
        stop: &Arc<AtomicBool>,
    ) -> Result<RunSummary, NodeError> {
        let events = self.ports.event_publisher()?;
        let heartbeats = self.ports.heartbeat_subscriber()?;
        let beat_pub = self.ports.heartbeat_publisher()?;
        let learner = self.ports.learner_subscriber()?;
        let results = self.ports.result_subscriber()?;
        let evaluations = self.ports.evaluation_publisher()?;
        let checkpoints = self.ports.checkpoint_subscriber()?;
        // The coordinator announces the one file it seals, the round's scores, the way the
        // learners announce theirs: at once and again with every heartbeat.
        let announcer = self.ports.checkpoint_publisher()?;
        let mut scores: Option<gentrack_proto::Checkpoint> = None;
        let cases = self.evaluation_cases()?;
        let loop_frames = self.config.loop_frames().unwrap_or(0) * JOB_FRAME;
        let max_len = cases
            .iter()
            .map(|c| c.payload.len())
            .max()
            .unwrap_or(1)
            .max(loop_frames);
        let cotrain = self.config.cotrain.clone();
        if let Some(path) = cotrain.as_ref().and_then(|l| l.judge_tracker.as_ref()) {
            self.import_judge(path)?;
        }
        // A resumed loop continues after the last round it recorded.
        let done_rounds: Vec<RoundRecord> =
            gentrack_records::read_lines_if_present(&rounds_path(&self.config))?;
        self.summary.rounds = done_rounds.clone();
        let mut rs: Option<RoundState> = None;
        let mut next_round: Option<(u32, Option<u64>)> = cotrain.as_ref().map(|_| {
            let last = done_rounds.last().map(RoundBoundary::after);
            (
                last.map_or(1, |b| b.round + 1),
                last.map(|b| b.tracker_version),
            )
        });
        let mut announced: HashMap<gentrack_proto::KindCode, gentrack_proto::Checkpoint> =
            HashMap::new();
        // The run folder keeps the config it ran with (the report reads it).
        let copy = self.config.set.run_dir.join("config.toml");
        let text = self.config.to_toml()?;
        gentrack_atomic::write_bytes(&copy, text.as_bytes()).map_err(io(&copy))?;
        let mut jobs = Jobs::new(self.ports.job_publisher(max_len)?);
        let send_err =
            |e: &dyn std::fmt::Debug| NodeError::Job(format!("coordinator publish: {e:?}"));

        sup.start(Role::TrackerLearner, 0, 0)?;
        for id in 0..self.actors as u32 {
            sup.start(Role::Actor, id, 0)?;
        }
        if self.config.bridge.is_some() {
            sup.start(Role::Bridge, 0, 0)?;
        }
        if cotrain.is_some() {
            sup.start(Role::GeneratorLearner, 0, 0)?;
        }
        // Remote actors by id: when each was last heard, and whether it counts as alive.
        let mut remote: BTreeMap<u32, (Instant, bool)> = BTreeMap::new();
        let mut incarnation: HashMap<(Role, u32), u32> = HashMap::new();
        let mut live: Vec<bool> = vec![true; self.actors];
        let mut status = LearnerStatus::default();
        let mut sequence = 0u64;
        let mut schedule = EvaluationSchedule::new(self.config.evaluation.every_versions);
        let mut last_beat = Instant::now() - heartbeat_every();
        let mut last_clean = Instant::now();
        let budget = self.config.tracker.budget_env_steps as u64;
        let stopped_by = loop {
            if stop.load(Ordering::Relaxed) {
                break StopReason::Signal;
            }
            // Supervision: who ended, and is that expected?
            let mut dead_actors = Vec::new();
            let mut ended = None;
            for (role, id, exit) in sup.exited() {
                match role {
                    Role::Actor => dead_actors.push((id, exit)),
                    Role::TrackerLearner => {
                        eprintln!("coordinator: the tracker-learner ended ({exit:?})");
                        self.summary.dead_nodes_cleaned +=
                            liveness::clean_dead(&self.ports.set)?.len();
                        match self.config.tracker.on_learner_exit {
                            OnLearnerExit::Resume
                                if self.summary.learner_restarts
                                    < self.config.actors.max_restarts as u32 =>
                            {
                                self.summary.learner_restarts += 1;
                                sup.start(Role::TrackerLearner, 0, self.summary.learner_restarts)?;
                            }
                            _ => {
                                ended = Some(StopReason::LearnerExit);
                            }
                        }
                    }
                    Role::GeneratorLearner if exit == Exit::Failed => {
                        eprintln!(
                            "coordinator: the generator-learner failed; it resumes from its last round"
                        );
                        if self.summary.generator_restarts >= self.config.actors.max_restarts as u32
                        {
                            ended = Some(StopReason::GeneratorLearnerExit);
                        } else {
                            self.summary.generator_restarts += 1;
                            self.summary.dead_nodes_cleaned +=
                                liveness::clean_dead(&self.ports.set)?.len();
                            sup.start(Role::GeneratorLearner, 0, self.summary.generator_restarts)?;
                        }
                    }
                    Role::Bridge => {
                        eprintln!("coordinator: the hub bridge ended ({exit:?})");
                        if self.summary.bridge_restarts < self.config.actors.max_restarts as u32 {
                            self.summary.bridge_restarts += 1;
                            sup.start(Role::Bridge, 0, self.summary.bridge_restarts)?;
                        }
                    }
                    _ => {}
                }
            }
            if let Some(reason) = ended {
                break reason;
            }
            if last_clean.elapsed() >= Duration::from_secs(1) {
                // Nodes whose process died without the supervisor noticing (another host's).
                for n in liveness::clean_dead(&self.ports.set)? {
                    self.summary.dead_nodes_cleaned += 1;
                    if n.role == Role::Actor && live.get(n.id as usize) == Some(&true) {
                        dead_actors.push((n.id, Exit::Failed));
                    }
                }
                last_clean = Instant::now();
            }
            for (id, (seen, alive)) in remote.iter_mut() {
                if *alive && seen.elapsed() > REMOTE_SILENCE {
                    *alive = false;
                    eprintln!(
                        "coordinator: remote actor {id} silent for {REMOTE_SILENCE:?}; its jobs go to others"
                    );
                    let alive_now = assignable(&live, &BTreeMap::new());
                    self.summary.jobs_reassigned += jobs.reassign(*id, &alive_now)?;
                }
            }
            for (id, exit) in dead_actors {
                let Some(slot) = live.get_mut(id as usize) else {
                    continue;
                };
                if !*slot {
                    continue;
                }
                eprintln!("coordinator: actor {id} ended ({exit:?}); cleaning and restarting it");
                self.summary.dead_nodes_cleaned += liveness::clean_dead(&self.ports.set)?.len();
                let n = incarnation.entry((Role::Actor, id)).or_insert(0);
                *n += 1;
                *self.summary.actor_restarts.entry(id).or_insert(0) += 1;
                if *n as usize > self.config.actors.max_restarts {
                    *slot = false;
                    eprintln!(
                        "coordinator: actor {id} exceeded {} restarts; leaving it down",
                        self.config.actors.max_restarts
                    );
                } else {
                    sup.start(Role::Actor, id, *n)?;
                }
                // Its unfinished jobs go to the next live actor.
                let alive_now = assignable(&live, &remote);
                self.summary.jobs_reassigned += jobs.reassign(id, &alive_now)?;
            }
            if !live.iter().any(|l| *l) {
                break StopReason::EveryActorDown;
            }

            if let Some(s) = gentrack_transport::latest(&learner)? {
                status = s;
            }
            for b in gentrack_transport::drain(&heartbeats)? {
                if b.node_role() == Some(Role::Actor) {
                    self.summary.collected_steps.insert(b.id, b.env_steps);
                    if let Some(r) = &mut rs {
                        r.heard(&b);
                    }
                    if b.id as usize >= self.actors && (b.id as usize) < gentrack_proto::MAX_ACTORS
                    {
                        if self.summary.remote_actors.insert(b.id) {
                            eprintln!("coordinator: remote actor {} joined", b.id);
                        }
                        remote.insert(b.id, (Instant::now(), true));
                    }
                }
            }
            for c in gentrack_transport::drain(&checkpoints)? {
                let newer = announced.get(&c.kind).is_none_or(|a| c.version > a.version);
                if newer {
                    announced.insert(c.kind, c);
                }
            }
            // The jobs this pass opens.
            let mut start: Option<Opening> = None;
            // The loop's schedule: one round after another, each through its steps.
            if let Some(lp) = &cotrain {
                if rs.is_none()
                    && let Some((round, export)) = next_round
                    && status.instance != 0
                {
                    if round > lp.rounds {
                        if let Some(v) = export {
                            self.export_final(v, lp.rounds)?;
                        }
                        break StopReason::Rounds;
                    }
                    let trainee = status.policy_version.0;
                    let (r, opening) = RoundState::begin(lp, round, export, trainee, &cases);
                    start = opening;
                    rs = Some(r);
                    next_round = None;
                }
                if let Some(r) = &mut rs {
                    let now = Announced {
                        files: &announced,
                        status: &status,
                        jobs_free: jobs.is_free(),
                    };
                    match r.poll(lp, &now, &cases)? {
                        Next::Wait => {}
                        Next::Open(o) => start = Some(o),
                        Next::Close => {
                            let r = rs.take().expect("in a round");
                            next_round = Some(self.close_round(r)?);
                        }
                    }
                }
            }
            // The tracker-only schedule: evaluate sealed versions as the learner passes them, and
            // at the end.
            let trained_out = status.env_steps >= budget;
            if cotrain.is_none()
                && jobs.is_free()
                && let Some((round, version)) = schedule.due(status.policy_version.0, trained_out)
            {
                start = Some(Opening::evaluation(version, round, &cases));
            }
            if let Some(opening) = start {
                sequence += 1;
                let judge = Event {
                    protocol: PROTOCOL_VERSION,
                    kind: EventKind::Judge.code(),
                    round: Round(opening.round),
                    phase: opening.purpose.phase().code(),
                    value: opening.version,
                    sequence,
                };
                jobs.open(opening, &assignable(&live, &remote))?;
                events.send_copy(judge).map_err(|e| send_err(&e))?;
            }
            jobs.resend(JOB_RESEND)?;
            jobs.record(gentrack_transport::drain(&results)?);
            if let Some(pe) = jobs.take_finished() {
                match pe.purpose {
                    Purpose::Candidates => {
                        if let Some(r) = &mut rs {
                            // The generator-learner reads the round's rewards from this file,
                            // and so does one restarted in the middle of its update.
                            let store = gentrack_transport::CheckpointStore::new(
                                &self.config.checkpoint_dir(),
                            )?;
                            let version = u64::from(r.round);
                            let results: Vec<ExecResult> = pe.results.values().copied().collect();
                            let path = store.path(CheckpointKind::Scores, version);
                            gentrack_node::scores::save(&path, &results)?;
                            let sealed = store.seal(CheckpointKind::Scores, version)?;
                            announcer.send_copy(sealed).map_err(|e| send_err(&e))?;
                            scores = Some(sealed);
                            let run = results.iter().filter(|r| r.status == 0).count();
                            r.executed(run, pe.reassigned);
                        }
                    }
                    Purpose::Evaluation => {
                        let (eval, record) = evaluation_of(&pe, &self.config.evaluation.split);
                        evaluations.send_copy(eval).map_err(|e| send_err(&e))?;
                        self.summary.evaluations.push(record.clone());
                        if let Some(r) = &mut rs
                            && let Next::Close = r.validated(record)
                        {
                            let r = rs.take().expect("in a round");
                            next_round = Some(self.close_round(r)?);
                        } else {
                            self.write_summary()?;
                        }
                    }
                }
            }
            if cotrain.is_none() && trained_out && schedule.final_done && jobs.is_free() {
                break StopReason::Budget;
            }
            if last_beat.elapsed() >= heartbeat_every() {
                sequence += 1;
                // Tracker-only sets train through their evaluations; a loop round is in one
                // phase at a time (actors collect only in TrackerTraining). The Sampling phase
                // names the round's judge.
                let (phase, phase_round, value) = match (&cotrain, &rs) {
                    (None, _) => (
                        Phase::TrackerTraining,
                        schedule.round,
                        status.policy_version.0,
                    ),
                    (Some(_), Some(r)) => (r.step.phase(), r.round, r.judge),
                    (Some(_), None) => (Phase::Done, 0, status.policy_version.0),
                };
                events
                    .send_copy(Event {
                        protocol: PROTOCOL_VERSION,
                        kind: EventKind::Phase.code(),
                        round: Round(phase_round),
                        phase: phase.code(),
                        value,
                        sequence,
                    })
                    .map_err(|e| send_err(&e))?;
                beat_pub
                    .send_copy(Heartbeat {
                        protocol: PROTOCOL_VERSION,
                        role: Role::Coordinator.code(),
                        id: 0,
                        pid: std::process::id(),
                        uptime_ms: self.started.elapsed().as_millis() as u64,
                        policy_version: status.policy_version.0,
                        env_steps: status.env_steps,
                        ..Default::default()
                    })
                    .map_err(|e| send_err(&e))?;
                if let Some(c) = scores {
                    announcer.send_copy(c).map_err(|e| send_err(&e))?;
                }
                last_beat = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        // Shutdown: tell everyone, give them time to finish their step, then make sure.
        for _ in 0..3 {
            sequence += 1;
            events
                .send_copy(Event {
                    protocol: PROTOCOL_VERSION,
                    kind: EventKind::Shutdown.code(),
                    round: Round(schedule.round),
                    phase: Phase::Done.code(),
                    value: status.policy_version.0,
                    sequence,
                })
                .map_err(|e| send_err(&e))?;
        }
        sup.stop_all(Duration::from_secs(20));
        self.summary.dead_nodes_cleaned += liveness::clean_dead(&self.ports.set)?.len();
        self.summary.tracker_versions = status.policy_version.0;
        self.summary.env_steps = status.env_steps;
        self.summary.dropped_stale_batches = status.dropped_stale;
        self.summary.lost_batches = status.lost_batches;
        for a in 0..self
            .actors
            .max(status.actors as usize)
            .min(gentrack_proto::MAX_ACTORS)
        {
            self.summary
                .received_steps
                .insert(a as u32, status.received_steps[a]);
        }
        self.summary.stopped_by = Some(stopped_by);
        self.write_summary()?;
        Ok(self.summary.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tracker_only_set_evaluates_every_few_versions_and_the_last_once() {
        let mut s = EvaluationSchedule::new(3);
        assert_eq!(s.due(2, false), None);
        assert_eq!(s.due(3, false), Some((1, 3)));
        assert_eq!(s.due(4, false), None);
        // A learner that passed two marks at once is evaluated at each, in order.
        assert_eq!(s.due(7, false), Some((2, 6)));
        assert_eq!(s.due(7, false), None);
        assert!(!s.final_done);
        assert_eq!(s.due(8, true), Some((3, 8)));
        assert!(s.final_done);
        assert_eq!(s.due(8, true), None);

        // The last version was evaluated on schedule already: no second evaluation of it.
        let mut s = EvaluationSchedule::new(4);
        assert_eq!(s.due(4, false), Some((1, 4)));
        assert_eq!(s.due(4, true), None);
        assert!(s.final_done);

        // `every = 0`: only the final version.
        let mut s = EvaluationSchedule::new(0);
        assert_eq!(s.due(1_000, false), None);
        assert_eq!(s.due(1_000, true), Some((1, 1_000)));
    }

    fn result(
        job: u64,
        frames: u32,
        fell_at: Option<u32>,
        mpjpe_mm: f64,
        s_exec: f64,
    ) -> ExecResult {
        ExecResult {
            job,
            actor: (job % 2) as u32,
            frames,
            first_fall_frame: ExecResult::fall_code(fell_at),
            completion: fell_at.map_or(1.0, |f| f64::from(f) / f64::from(frames)),
            mpjpe_mm,
            e_g_mm: 2.0 * mpjpe_mm,
            s_exec,
            fell: u32::from(fell_at.is_some()),
            case: gentrack_proto::Label::new("case id", &format!("case-{job}")).unwrap(),
            ..Default::default()
        }
    }

    /// Jobs that go nowhere: the evaluation's numbers come from the answers alone.
    struct Unheard;

    impl crate::jobs::JobSink for Unheard {
        fn send(&self, _: gentrack_proto::JobHeader, _: &[f32]) -> Result<(), NodeError> {
            Ok(())
        }
    }

    #[test]
    fn an_evaluation_weights_errors_by_frames_and_counts_only_runs_that_never_fell() {
        let failed = ExecResult {
            status: 1,
            completion: 0.0,
            ..result(4, 0, None, 0.0, 0.0)
        };
        let answers = [
            result(1, 100, None, 10.0, 0.5),
            result(2, 300, Some(150), 30.0, 2.5),
            result(3, 100, None, 50.0, 1.0),
            failed,
        ];
        let cases = answers
            .iter()
            .map(|r| JobCase {
                id: r.case.as_str().to_owned(),
                payload: vec![0.0; r.frames as usize * JOB_FRAME],
                frames: r.frames as usize,
                fps: 30.0,
            })
            .collect();
        let mut jobs = Jobs::new(Unheard);
        let opening = Opening {
            cases,
            ..Opening::evaluation(9, 2, &[])
        };
        jobs.open(opening, &[0, 1, 2]).unwrap();
        // Job 3 was actor 2's.
        assert_eq!(jobs.reassign(2, &[0, 1]).unwrap(), 1);
        jobs.record(answers);
        let pe = jobs.take_finished().expect("every job answered");
        let (eval, record) = evaluation_of(&pe, "test-held");
        assert_eq!(
            (eval.round, eval.tracker_version, eval.cases),
            (Round(2), TrackerVersion(9), 4)
        );
        // Cases 1 and 3 never fell; the one that could not run is no success.
        assert_eq!(eval.succeeded, 2);
        assert!((eval.sr_percent - 50.0).abs() < 1e-12);
        assert_eq!(eval.frames, 500);
        // (100 x 10 + 300 x 30 + 100 x 50) / 500.
        assert!((eval.mpjpe_mm - 30.0).abs() < 1e-12, "{}", eval.mpjpe_mm);
        assert!((eval.e_g_mm - 60.0).abs() < 1e-12);
        // (1 + 0.5 + 1 + 0) / 4 cases.
        assert!((eval.completion - 0.625).abs() < 1e-12);
        assert_eq!(eval.reassigned, 1);
        assert_eq!(record.split, "test-held");
        assert_eq!(record.cases_run, 3);
        // The mean score is over the cases that ran.
        assert!((record.s_exec_mean - 4.0 / 3.0).abs() < 1e-12);
        assert_eq!(record.by_actor["case-2"], 0);
        assert_eq!(record.by_actor["case-3"], 1);
    }
}
