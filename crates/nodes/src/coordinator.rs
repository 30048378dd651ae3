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
    CheckpointKind, Evaluation, Event, EventKind, ExecResult, Heartbeat, JOB_FRAME, JobHeader,
    Label, LearnerStatus, PROTOCOL_VERSION, Phase, Role,
};
use gentrack_transport::{Ports, liveness};
use serde_json::json;

use crate::config::{Judge, LoopSection, OnLearnerExit};
use crate::{NodeError, SetConfig, heartbeat_every, io};

/// How a supervised process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// It stopped by itself with success (after a shutdown).
    Clean,
    /// It died or failed.
    Failed,
}

/// Starts and watches the set's processes: real processes ([`crate::coordinator::Processes`]
/// in the binary), or threads in a test.
pub trait Supervisor {
    /// Starts a process; `incarnation` counts its restarts.
    fn start(&mut self, role: Role, id: u32, incarnation: u32) -> Result<(), NodeError>;
    /// The processes that ended since the last call.
    fn exited(&mut self) -> Vec<(Role, u32, Exit)>;
    /// Waits up to `grace` for every process to end (they were sent a shutdown), then kills the
    /// rest.
    fn stop_all(&mut self, grace: Duration);
}

/// What a run did: the coordinator's record, written to `<run_dir>/summary.json`.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RunSummary {
    pub actors: usize,
    pub tracker_versions: u64,
    pub env_steps: u64,
    pub dropped_stale_batches: u64,
    pub lost_batches: u64,
    pub actor_restarts: BTreeMap<u32, u32>,
    pub learner_restarts: u32,
    pub bridge_restarts: u32,
    /// Actors that joined from other hosts, by id.
    pub remote_actors: std::collections::BTreeSet<u32>,
    pub jobs_reassigned: u32,
    pub dead_nodes_cleaned: usize,
    /// Environment steps each actor reported collecting, and the learner received from it.
    pub collected_steps: BTreeMap<u32, u64>,
    pub received_steps: BTreeMap<u32, u64>,
    pub evaluations: Vec<serde_json::Value>,
    /// The loop's rounds (also `rounds.jsonl`).
    pub rounds: Vec<serde_json::Value>,
    pub generator_restarts: u32,
    pub wall_s: f64,
    pub stopped_by: String,
}

/// An evaluation case as jobs carry it: id, reference payload, frames, fps.
#[derive(Debug, Clone)]
struct JobCase {
    id: String,
    payload: Vec<f32>,
    frames: usize,
    fps: f64,
}

/// What a set of jobs is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Purpose {
    /// Frozen evaluation of a tracker version over the held-out split.
    Evaluation,
    /// A loop round's candidates (and validation samples), executed by the round's judge.
    Candidates,
}

struct PendingEvaluation {
    purpose: Purpose,
    /// The tracker file that runs the jobs: a learner version (`Tracker`) or the imported
    /// frozen judge (`Judge`).
    kind: CheckpointKind,
    version: u64,
    round: u32,
    cases: BTreeMap<u64, JobCase>,
    assigned: HashMap<u64, u32>,
    results: BTreeMap<u64, ExecResult>,
    reassigned: u32,
    /// When the unfinished jobs were last published.
    sent: Instant,
}

/// Jobs to open: what for, the tracker file that runs them (kind, version), the round, the cases.
type Opening = (Purpose, (CheckpointKind, u64), u32, Vec<JobCase>);

/// Unfinished jobs are published again after this long: a job sent to an actor in the moment it
/// restarted reaches no subscriber, and actors answer a job they already ran from their record.
const JOB_RESEND: Duration = Duration::from_secs(5);
/// A remote actor whose heartbeats (4 Hz) stop for this long is taken for dead.
pub const REMOTE_SILENCE: Duration = Duration::from_secs(3);

/// Where a loop round is (SPEC.md section 8).
///
/// The generator-learner's work overlaps the actors': it samples the next round's candidates as
/// soon as its update is done, and it updates while the actors train the tracker, so a round
/// waits on the generator only where nothing else can run. The order of the results is the
/// sequential one: the candidates of round `r` come from the generator of round `r - 1`, its
/// rewards from the judge, and the tracker of round `r` trains on the pool that holds them.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Step {
    /// Waiting for the round's sealed candidates (sampled while the round before ran).
    Sampling,
    /// The judge executes the candidates.
    Execution,
    /// The scores are sealed; waiting for the generator-learner's grown pool (its update
    /// starts from the same scores and runs on from here).
    Pooling,
    /// Actors train the tracker (half base, half generated references) up to `target` steps.
    TrackerTraining { target: u64 },
    /// Frozen validation of the exported tracker.
    Validation,
    /// Waiting for the round's sealed generator: the part of its update nothing else hid.
    GeneratorUpdate,
}

impl Step {
    fn phase(self) -> Phase {
        match self {
            Step::Sampling => Phase::Sampling,
            Step::Execution => Phase::Execution,
            Step::Pooling | Step::GeneratorUpdate => Phase::GeneratorUpdate,
            Step::TrackerTraining { .. } => Phase::TrackerTraining,
            Step::Validation => Phase::Evaluation,
        }
    }

    /// The key of the step's wall time in a round's record (`phase_s`), one of [`ROUND_PHASES`].
    const fn name(self) -> &'static str {
        match self {
            Step::Sampling => "sampling",
            Step::Execution => "execution",
            Step::Pooling => "pooling",
            Step::TrackerTraining { .. } => "tracker_update",
            Step::Validation => "validation",
            Step::GeneratorUpdate => "generator_update",
        }
    }
}

/// The steps of a round in their (lagged-judge) order, as `rounds.jsonl`'s `phase_s` names them.
/// `sampling`, `pooling` and `generator_update` are the times the round waited on the
/// generator-learner; its own sampling and update times are in `generator.metrics.jsonl`.
pub const ROUND_PHASES: [&str; 6] = [
    Step::Sampling.name(),
    Step::Execution.name(),
    Step::Pooling.name(),
    Step::TrackerTraining { target: 0 }.name(),
    Step::Validation.name(),
    Step::GeneratorUpdate.name(),
];

/// The round's phases that wait on the generator-learner.
pub const GENERATOR_PHASES: [&str; 3] = [
    Step::Sampling.name(),
    Step::Pooling.name(),
    Step::GeneratorUpdate.name(),
];

/// One actor's working seconds over a round, from its heartbeats' `busy_s` (a restarted actor,
/// a new pid, starts a new count).
#[derive(Debug, Clone, Copy)]
struct BusySpan {
    pid: u32,
    first: f64,
    last: f64,
    /// Seconds of the actor's earlier processes in this round.
    earlier: f64,
}

/// A loop round in progress.
struct RoundState {
    round: u32,
    step: Step,
    /// The frozen judge of this round (the tracker exported at the end of the last, the one
    /// this round trained with a current judge, or the imported frozen one) and its kind.
    judge: u64,
    judge_kind: CheckpointKind,
    /// The tracker this round exports.
    export: u64,
    started: Instant,
    step_started: Instant,
    record: serde_json::Value,
    /// Per actor id: its working seconds in the round.
    busy: BTreeMap<u32, BusySpan>,
    /// The actors' working seconds when the current step began.
    worked_at_step: f64,
}

impl RoundState {
    fn new(round: u32, judge: u64, export: u64) -> RoundState {
        RoundState {
            round,
            step: Step::Sampling,
            judge,
            judge_kind: CheckpointKind::Tracker,
            export,
            started: Instant::now(),
            step_started: Instant::now(),
            record: json!({
                "round": round,
                "judge_tracker_version": judge,
                "phase_s": {},
                "actor_busy_phase": {},
            }),
            busy: BTreeMap::new(),
            worked_at_step: 0.0,
        }
    }

    fn heard(&mut self, actor: &Heartbeat) {
        let span = self.busy.entry(actor.id).or_insert(BusySpan {
            pid: actor.pid,
            first: actor.busy_s,
            last: actor.busy_s,
            earlier: 0.0,
        });
        if span.pid != actor.pid {
            span.earlier += span.last - span.first;
            span.pid = actor.pid;
            span.first = actor.busy_s;
        }
        span.last = actor.busy_s;
    }

    /// The actors' working seconds in the round so far, all actors together.
    fn worked(&self) -> f64 {
        self.busy
            .values()
            .map(|s| s.earlier + s.last - s.first)
            .sum()
    }

    /// `worked` seconds as a share of `seconds` of every actor's time.
    fn share(&self, worked: f64, seconds: f64) -> f64 {
        (worked / (seconds * self.busy.len().max(1) as f64).max(1e-9)).min(1.0)
    }

    /// Ends the current step: its wall time, and the actors' working share of the step and of
    /// the round so far, go to the record.
    fn finish_step(&mut self) {
        let step_s = self.step_started.elapsed().as_secs_f64();
        let worked = self.worked();
        self.record["phase_s"][self.step.name()] = json!(step_s);
        self.record["actor_busy_phase"][self.step.name()] =
            json!(self.share(worked - self.worked_at_step, step_s));
        self.record["actor_busy"] = json!(self.share(worked, self.started.elapsed().as_secs_f64()));
        self.worked_at_step = worked;
    }

    /// Ends the current step and begins `next`.
    fn advance(&mut self, next: Step) {
        self.finish_step();
        eprintln!(
            "coordinator: round {} {} -> {}",
            self.round,
            self.step.name(),
            next.name()
        );
        self.step = next;
        self.step_started = Instant::now();
    }
}

/// The version under which a `judge = "frozen"` loop imports its judge (`CheckpointKind::Judge`).
pub const FROZEN_JUDGE: u64 = 0;

/// Where a finished loop leaves its last tracker and generator (and `final.json`), for the
/// controls that start from them (final-G replay, a frozen strong judge).
pub const FINAL_DIR: &str = "final";

/// Round `round`'s tracker training: cumulative targets, so what a phase change lets actors
/// collect past one round's target comes off the next round's.
fn tracker_target(lp: &LoopSection, round: u32) -> Step {
    Step::TrackerTraining {
        target: u64::from(round) * lp.tracker_env_steps_per_round as u64,
    }
}

/// The last round boundary of a loop run: the round `rounds.jsonl` recorded last and the
/// tracker it exported (round 0's: the starting tracker). A set started again resumes here:
/// the coordinator runs the next round, the learners roll back to it ([`roll_back`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoundBoundary {
    pub round: u32,
    pub tracker_version: u64,
}

impl RoundBoundary {
    /// `None` before round 0 is recorded (or for a tracker-only set).
    pub fn read(config: &SetConfig) -> Option<RoundBoundary> {
        config.cotrain.as_ref()?;
        let text = std::fs::read_to_string(rounds_path(config)).ok()?;
        let last: serde_json::Value = text
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .next_back()?;
        Some(RoundBoundary {
            round: last["round"].as_u64()? as u32,
            tracker_version: last["export_tracker_version"].as_u64()?,
        })
    }
}

/// Removes the files of `kind` after version `keep` (every one with `None`), with their seals
/// and optimiser states: what a round that did not finish left behind. Returns the versions
/// removed.
pub fn roll_back(
    store: &gentrack_transport::CheckpointStore,
    kind: CheckpointKind,
    keep: Option<u64>,
) -> Result<Vec<u64>, NodeError> {
    let after: Vec<u64> = store
        .versions(kind)?
        .into_iter()
        .filter(|v| keep.is_none_or(|k| *v > k))
        .collect();
    for v in &after {
        let _ = std::fs::remove_file(gentrack_optim::state_path(&store.path(kind, *v)));
        store.remove(kind, *v);
    }
    Ok(after)
}

/// The rounds a run finished, one JSON line each (`rounds.jsonl`).
fn rounds_path(config: &SetConfig) -> std::path::PathBuf {
    config.set.run_dir.join("rounds.jsonl")
}

/// The actors jobs may go to: the live local ones, then the remote ones heard from lately.
fn assignable(live: &[bool], remote: &BTreeMap<u32, (Instant, bool)>) -> Vec<u32> {
    let local = (0..live.len() as u32).filter(|a| live[*a as usize]);
    local
        .chain(remote.iter().filter(|(_, (_, a))| *a).map(|(id, _)| *id))
        .collect()
}

/// Gives the unfinished jobs of actor `from` to the next of `alive` (round the ring of ids);
/// returns how many moved.
fn reassign(
    pe: &mut PendingEvaluation,
    from: u32,
    alive: &[u32],
    publish: &dyn Fn(&PendingEvaluation, u64, u32) -> Result<(), NodeError>,
) -> Result<u32, NodeError> {
    let orphans: Vec<u64> = pe
        .assigned
        .iter()
        .filter(|(job, a)| **a == from && !pe.results.contains_key(*job))
        .map(|(job, _)| *job)
        .collect();
    let others: Vec<u32> = alive.iter().copied().filter(|a| *a != from).collect();
    let mut moved = 0;
    for job in orphans {
        let to = others
            .iter()
            .copied()
            .find(|a| *a > from)
            .or_else(|| others.first().copied())
            .unwrap_or(from);
        pe.assigned.insert(job, to);
        pe.reassigned += 1;
        moved += 1;
        publish(pe, job, to)?;
    }
    Ok(moved)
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
                    payload: crate::actor::clip_payload(&clip),
                    frames: clip.frames(),
                    fps: clip.fps,
                })
            })
            .collect()
    }

    fn write_summary(&mut self) -> Result<(), NodeError> {
        self.summary.wall_s = self.started.elapsed().as_secs_f64();
        let path = self.config.set.run_dir.join("summary.json");
        let text = serde_json::to_string_pretty(&self.summary).expect("summary serialises");
        gentrack_atomic::write_bytes(&path, text.as_bytes()).map_err(io(&path))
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
        let mut record = json!({ "config": self.config.path, "seed": self.config.cotrain.as_ref().map(|l| l.seed) });
        for (kind, version, name) in [
            (CheckpointKind::Tracker, tracker, "tracker"),
            (CheckpointKind::Generator, u64::from(rounds), "generator"),
        ] {
            let (sealed, bytes) = store.sealed_bytes(kind, version)?;
            let to = dir.join(format!("{name}.safetensors"));
            gentrack_atomic::write_bytes(&to, &bytes).map_err(io(&to))?;
            record[name] = json!({
                "version": version,
                "from": sealed.path.as_str(),
                "sha256": gentrack_transport::checkpoint::hex(&sealed.sha256),
            });
        }
        let to = dir.join("final.json");
        let text = serde_json::to_string_pretty(&record).expect("serialises");
        gentrack_atomic::write_bytes(&to, text.as_bytes()).map_err(io(&to))?;
        eprintln!(
            "coordinator: final tracker and generator in {}",
            dir.display()
        );
        Ok(())
    }

    /// Records a finished round (`rounds.jsonl`, the boundary a resumed run starts after) and
    /// returns the next round and the tracker this one exported.
    fn close_round(&mut self, mut r: RoundState) -> Result<(u32, Option<u64>), NodeError> {
        r.finish_step();
        r.record["export_tracker_version"] = json!(r.export);
        r.record["wall_s"] = json!(r.started.elapsed().as_secs_f64());
        self.summary.rounds.push(r.record.clone());
        crate::write_jsonl(&rounds_path(&self.config), &self.summary.rounds)?;
        Ok((r.round + 1, Some(r.export)))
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
        let done_rounds: Vec<serde_json::Value> =
            std::fs::read_to_string(rounds_path(&self.config))
                .map(|t| {
                    t.lines()
                        .filter_map(|l| serde_json::from_str(l).ok())
                        .collect()
                })
                .unwrap_or_default();
        self.summary.rounds = done_rounds.clone();
        let mut rs: Option<RoundState> = None;
        let mut next_round: Option<(u32, Option<u64>)> = cotrain.as_ref().map(|_| {
            let last = done_rounds.last();
            (
                last.and_then(|r| r["round"].as_u64())
                    .map_or(1, |r| r as u32 + 1),
                last.and_then(|r| r["export_tracker_version"].as_u64()),
            )
        });
        let mut announced: HashMap<u32, gentrack_proto::Checkpoint> = HashMap::new();
        let mut baseline: Option<u64> = None;
        // The run folder keeps the config it ran with (the report reads it).
        let copy = self.config.set.run_dir.join("config.toml");
        let text = self.config.to_toml()?;
        gentrack_atomic::write_bytes(&copy, text.as_bytes()).map_err(io(&copy))?;
        let jobs = self.ports.job_publisher(max_len)?;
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
        let mut job_id = 0u64;
        let mut round = 0u32;
        let every = self.config.evaluation.every_versions;
        let mut next_eval = if every > 0 { every } else { u64::MAX };
        let mut pending: Option<PendingEvaluation> = None;
        let mut final_done = false;
        let mut last_evaluated: Option<u64> = None;
        let mut last_beat = Instant::now() - heartbeat_every();
        let mut last_clean = Instant::now();
        let budget = self.config.tracker.budget_env_steps as u64;
        let publish_job = |pe: &PendingEvaluation, job: u64, actor: u32| -> Result<(), NodeError> {
            let JobCase {
                id: case,
                payload,
                frames,
                fps,
            } = &pe.cases[&job];
            let sample = jobs
                .loan_slice_uninit(payload.len())
                .map_err(|e| NodeError::Job(format!("loaning a job: {e:?}")))?;
            let mut sample = sample.write_from_slice(payload);
            *sample.user_header_mut() = JobHeader {
                protocol: PROTOCOL_VERSION,
                actor,
                job,
                tracker_version: pe.version,
                tracker_kind: pe.kind as u32,
                round: pe.round,
                frames: *frames as u32,
                fps: *fps,
                case: Label::new("case id", case)?,
            };
            debug_assert_eq!(payload.len(), frames * JOB_FRAME);
            sample
                .send()
                .map_err(|e| NodeError::Job(format!("sending a job: {e:?}")))?;
            Ok(())
        };
        let stopped_by = loop {
            if stop.load(Ordering::Relaxed) {
                break "signal".to_owned();
            }
            // Supervision: who ended, and is that expected?
            let mut dead_actors = Vec::new();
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
                                self.summary.stopped_by = "learner exit".into();
                            }
                        }
                    }
                    Role::GeneratorLearner if exit == Exit::Failed => {
                        eprintln!(
                            "coordinator: the generator-learner failed; it resumes from its last round"
                        );
                        if self.summary.generator_restarts >= self.config.actors.max_restarts as u32
                        {
                            self.summary.stopped_by = "generator-learner exit".into();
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
            if self.summary.stopped_by == "learner exit" {
                break "learner exit".to_owned();
            }
            if self.summary.stopped_by == "generator-learner exit" {
                break "generator-learner exit".to_owned();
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
                    if let Some(pe) = &mut pending {
                        let alive_now = assignable(&live, &BTreeMap::new());
                        self.summary.jobs_reassigned +=
                            reassign(pe, *id, &alive_now, &publish_job)?;
                    }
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
                if let Some(pe) = &mut pending {
                    let alive_now = assignable(&live, &remote);
                    self.summary.jobs_reassigned += reassign(pe, id, &alive_now, &publish_job)?;
                }
            }
            if !live.iter().any(|l| *l) {
                break "every actor down".to_owned();
            }

            if let Some(s) = gentrack_transport::latest(&learner)? {
                status = s;
            }
            for b in gentrack_transport::drain(&heartbeats)? {
                if b.role == Role::Actor as u32 {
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
            // Jobs to open now: what for, the tracker version that runs them, the round, the cases.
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
                        break "rounds".to_owned();
                    }
                    // Round 1 is judged by the tracker the learner started from (T_0), which a
                    // round 0 first evaluates: the baseline of every later round.
                    let trainee = export.unwrap_or(status.policy_version);
                    let mut r =
                        RoundState::new(if export.is_none() { 0 } else { round }, trainee, trainee);
                    if export.is_none() {
                        r.step = Step::Validation;
                        baseline = Some(trainee);
                        eprintln!("coordinator: round 0 evaluates the starting tracker v{trainee}");
                    } else {
                        match lp.judge {
                            Judge::Lagged => {}
                            // The round trains first; its export is the judge (see below).
                            Judge::Current => r.step = tracker_target(lp, round),
                            Judge::Frozen => {
                                r.judge_kind = CheckpointKind::Judge;
                                r.judge = FROZEN_JUDGE;
                            }
                        }
                        r.record["judge_tracker_version"] = json!(r.judge);
                        r.record["judge_kind"] = json!(r.judge_kind.name());
                        eprintln!(
                            "coordinator: round {round} begins ({} judge: {} v{})",
                            format!("{:?}", lp.judge).to_lowercase(),
                            r.judge_kind.name(),
                            r.judge
                        );
                    }
                    rs = Some(r);
                    next_round = None;
                }
                if let Some(v) = baseline.take() {
                    start = Some((
                        Purpose::Evaluation,
                        (CheckpointKind::Tracker, v),
                        0,
                        cases.clone(),
                    ));
                }
                if let Some(r) = &mut rs {
                    match r.step {
                        Step::Sampling => {
                            if let Some(c) = announced.get(&(CheckpointKind::Candidates as u32))
                                && c.version == u64::from(r.round)
                                && pending.is_none()
                            {
                                let bytes = gentrack_transport::checkpoint::verified_bytes(c)?;
                                let pool = gentrack_genpool::GeneratedPool::from_bytes(&bytes)
                                    .map_err(|e| {
                                        NodeError::Job(format!("{}: {e}", c.path.as_str()))
                                    })?;
                                let jobs: Vec<JobCase> = pool
                                    .entries
                                    .iter()
                                    .zip(&pool.motions)
                                    .map(|(e, m)| JobCase {
                                        id: e.id.clone(),
                                        payload: gentrack_genpool::rows(m),
                                        frames: m.frames(),
                                        fps: m.fps,
                                    })
                                    .collect();
                                r.record["candidates_executed"] = json!(jobs.len());
                                start = Some((
                                    Purpose::Candidates,
                                    (r.judge_kind, r.judge),
                                    r.round,
                                    jobs,
                                ));
                                r.advance(Step::Execution);
                            }
                        }
                        Step::Execution => {}
                        Step::Pooling => {
                            if announced
                                .get(&(CheckpointKind::Pool as u32))
                                .is_some_and(|c| c.version == u64::from(r.round))
                            {
                                // A current-judge round trained before it sampled.
                                let next = if lp.updates.tracker() && lp.judge != Judge::Current {
                                    tracker_target(lp, r.round)
                                } else {
                                    Step::Validation
                                };
                                if next == Step::Validation {
                                    start = Some((
                                        Purpose::Evaluation,
                                        (CheckpointKind::Tracker, r.export),
                                        r.round,
                                        cases.clone(),
                                    ));
                                }
                                r.advance(next);
                            }
                        }
                        Step::TrackerTraining { target } => {
                            if status.env_steps >= target {
                                r.export = status.policy_version;
                                r.record["tracker_env_steps"] = json!(status.env_steps);
                                if lp.judge == Judge::Current {
                                    // The trainee just exported judges this round's candidates.
                                    r.judge = r.export;
                                    r.record["judge_tracker_version"] = json!(r.judge);
                                    r.advance(Step::Sampling);
                                } else {
                                    start = Some((
                                        Purpose::Evaluation,
                                        (CheckpointKind::Tracker, r.export),
                                        r.round,
                                        cases.clone(),
                                    ));
                                    r.advance(Step::Validation);
                                }
                            }
                        }
                        Step::Validation => {}
                        Step::GeneratorUpdate => {
                            if announced
                                .get(&(CheckpointKind::Generator as u32))
                                .is_some_and(|c| c.version >= u64::from(r.round))
                            {
                                let r = rs.take().expect("in a round");
                                next_round = Some(self.close_round(r)?);
                                self.write_summary()?;
                            }
                        }
                    }
                }
            }
            // The tracker-only schedule: evaluate sealed versions as the learner passes them, and
            // at the end.
            let trained_out = status.env_steps >= budget;
            if cotrain.is_none() && pending.is_none() {
                let version = if status.policy_version >= next_eval {
                    let v = next_eval;
                    next_eval = next_eval.saturating_add(every);
                    Some(v)
                } else if trained_out && !final_done {
                    final_done = true;
                    // The final version, unless the schedule just evaluated it.
                    (last_evaluated != Some(status.policy_version)).then_some(status.policy_version)
                } else {
                    None
                };
                if let Some(version) = version {
                    last_evaluated = Some(version);
                    round += 1;
                    start = Some((
                        Purpose::Evaluation,
                        (CheckpointKind::Tracker, version),
                        round,
                        cases.clone(),
                    ));
                }
            }
            if let Some((purpose, (kind, version), round_no, jobs)) = start {
                let mut pe = PendingEvaluation {
                    purpose,
                    kind,
                    version,
                    round: round_no,
                    cases: BTreeMap::new(),
                    assigned: HashMap::new(),
                    results: BTreeMap::new(),
                    reassigned: 0,
                    sent: Instant::now(),
                };
                let alive = assignable(&live, &remote);
                for (k, c) in jobs.into_iter().enumerate() {
                    job_id += 1;
                    pe.cases.insert(job_id, c);
                    pe.assigned.insert(job_id, alive[k % alive.len()]);
                }
                for (job, actor) in pe.assigned.clone() {
                    publish_job(&pe, job, actor)?;
                }
                sequence += 1;
                let phase = match purpose {
                    Purpose::Evaluation => Phase::Evaluation,
                    Purpose::Candidates => Phase::Execution,
                };
                events
                    .send_copy(Event {
                        protocol: PROTOCOL_VERSION,
                        kind: EventKind::Judge as u32,
                        round: round_no,
                        phase: phase as u32,
                        value: version,
                        sequence,
                    })
                    .map_err(|e| send_err(&e))?;
                pending = Some(pe);
            }
            if let Some(pe) = &mut pending
                && pe.sent.elapsed() >= JOB_RESEND
            {
                let unfinished: Vec<(u64, u32)> = pe
                    .assigned
                    .iter()
                    .filter(|(job, _)| !pe.results.contains_key(*job))
                    .map(|(j, a)| (*j, *a))
                    .collect();
                for (job, actor) in unfinished {
                    publish_job(pe, job, actor)?;
                }
                pe.sent = Instant::now();
            }
            for r in gentrack_transport::drain(&results)? {
                if let Some(pe) = &mut pending
                    && pe.cases.contains_key(&r.job)
                {
                    pe.results.insert(r.job, r);
                }
            }
            if let Some(pe) = &pending
                && pe.results.len() == pe.cases.len()
                && pe.purpose == Purpose::Candidates
            {
                let pe = pending.take().expect("checked");
                let run: Vec<&ExecResult> = pe.results.values().filter(|r| r.status == 0).collect();
                if let Some(r) = &mut rs {
                    r.record["candidates_run"] = json!(run.len());
                    r.record["jobs_reassigned"] = json!(pe.reassigned);
                    // The generator-learner reads the round's rewards from this file, and so
                    // does one restarted in the middle of its update.
                    let store =
                        gentrack_transport::CheckpointStore::new(&self.config.checkpoint_dir())?;
                    let version = u64::from(r.round);
                    let results: Vec<ExecResult> = pe.results.values().copied().collect();
                    crate::scores::save(&store.path(CheckpointKind::Scores, version), &results)?;
                    store.seal(CheckpointKind::Scores, version)?;
                    r.advance(Step::Pooling);
                }
            }
            if let Some(pe) = &pending
                && pe.results.len() == pe.cases.len()
            {
                let pe = pending.take().expect("checked");
                let done = pe.results.values().filter(|r| r.status == 0).count();
                let frames: u64 = pe.results.values().map(|r| u64::from(r.frames)).sum();
                let weighted = |f: &dyn Fn(&ExecResult) -> f64| {
                    pe.results
                        .values()
                        .map(|r| f(r) * f64::from(r.frames))
                        .sum::<f64>()
                        / frames.max(1) as f64
                };
                let succeeded = pe
                    .results
                    .values()
                    .filter(|r| r.status == 0 && r.first_fall_frame == u32::MAX)
                    .count();
                let eval = Evaluation {
                    protocol: PROTOCOL_VERSION,
                    round: pe.round,
                    tracker_version: pe.version,
                    cases: pe.cases.len() as u32,
                    succeeded: succeeded as u32,
                    frames,
                    sr_percent: 100.0 * succeeded as f64 / pe.cases.len().max(1) as f64,
                    mpjpe_mm: weighted(&|r| r.mpjpe_mm),
                    e_g_mm: weighted(&|r| r.e_g_mm),
                    completion: pe.results.values().map(|r| r.completion).sum::<f64>()
                        / pe.cases.len().max(1) as f64,
                    reassigned: pe.reassigned,
                    ..Default::default()
                };
                evaluations.send_copy(eval).map_err(|e| send_err(&e))?;
                self.summary.evaluations.push(json!({
                    "round": eval.round,
                    "tracker_version": eval.tracker_version,
                    "split": self.config.evaluation.split,
                    "cases": eval.cases,
                    "cases_run": done,
                    "succeeded": eval.succeeded,
                    "sr_percent": eval.sr_percent,
                    "mpjpe_mm": eval.mpjpe_mm,
                    "e_g_mm": eval.e_g_mm,
                    "completion": eval.completion,
                    "s_exec_mean": pe.results.values().filter(|r| r.status == 0).map(|r| r.s_exec).sum::<f64>() / done.max(1) as f64,
                    "frames": eval.frames,
                    "jobs_reassigned": eval.reassigned,
                    "by_actor": pe.results.values().map(|r| (r.case.as_str().to_owned(), r.actor)).collect::<BTreeMap<_, _>>(),
                }));
                if let Some(mut r) = rs.take() {
                    r.record["tracker_evaluation"] =
                        self.summary.evaluations.last().cloned().unwrap_or_default();
                    // Round 0 has no generator; a later round ends with its sealed generator.
                    if r.round == 0 {
                        next_round = Some(self.close_round(r)?);
                    } else {
                        r.advance(Step::GeneratorUpdate);
                        rs = Some(r);
                    }
                }
                self.write_summary()?;
            }
            if cotrain.is_none() && trained_out && final_done && pending.is_none() {
                break "budget".to_owned();
            }
            if last_beat.elapsed() >= heartbeat_every() {
                sequence += 1;
                // Tracker-only sets train through their evaluations; a loop round is in one
                // phase at a time (actors collect only in TrackerTraining). The Sampling phase
                // names the round's judge.
                let (phase, phase_round, value) = match (&cotrain, &rs) {
                    (None, _) => (Phase::TrackerTraining, round, status.policy_version),
                    (Some(_), Some(r)) => (r.step.phase(), r.round, r.judge),
                    (Some(_), None) => (Phase::Done, 0, status.policy_version),
                };
                events
                    .send_copy(Event {
                        protocol: PROTOCOL_VERSION,
                        kind: EventKind::Phase as u32,
                        round: phase_round,
                        phase: phase as u32,
                        value,
                        sequence,
                    })
                    .map_err(|e| send_err(&e))?;
                beat_pub
                    .send_copy(Heartbeat {
                        protocol: PROTOCOL_VERSION,
                        role: Role::Coordinator as u32,
                        id: 0,
                        pid: std::process::id(),
                        uptime_ms: self.started.elapsed().as_millis() as u64,
                        policy_version: status.policy_version,
                        env_steps: status.env_steps,
                        ..Default::default()
                    })
                    .map_err(|e| send_err(&e))?;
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
                    kind: EventKind::Shutdown as u32,
                    round,
                    phase: Phase::Done as u32,
                    value: status.policy_version,
                    sequence,
                })
                .map_err(|e| send_err(&e))?;
        }
        sup.stop_all(Duration::from_secs(20));
        self.summary.dead_nodes_cleaned += liveness::clean_dead(&self.ports.set)?.len();
        self.summary.tracker_versions = status.policy_version;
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
        self.summary.stopped_by = stopped_by;
        self.write_summary()?;
        Ok(self.summary.clone())
    }
}
