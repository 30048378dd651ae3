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
    LearnerStatus, PROTOCOL_VERSION, Phase, Progress, Role, Round, TrackerVersion,
};
use gentrack_records::{EvaluationRecord, FinalCheckpoint, FinalRecord, RoundRecord, StopReason};
use gentrack_transport::{Ports, Pub, SlicePub, Sub, liveness};

use gentrack_node::config::LoopSection;
use gentrack_node::run_dir::{FINAL_DIR, RoundBoundary, rounds_path};
use gentrack_node::{NodeError, SetConfig, heartbeat_every, io};

use crate::jobs::{Jobs, PendingJobs};
use crate::round::{Announced, JobCase, Next, Opening, Purpose, RoundState, Step};
use crate::supervision::{Action, Limits, Supervision};

pub use crate::round::{FROZEN_JUDGE, GENERATOR_PHASES, ROUND_PHASES, VALIDATION_EXECUTOR};

mod jobs;
pub mod join;
pub mod processes;
mod round;
mod supervision;

pub use supervision::REMOTE_SILENCE;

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
/// succeeds when it ran and never fell (the fall-only rule). Not `gentrack_metrics::Pooled`:
/// actors answer with per-case means, not the sums it pools, and a case that failed to run
/// counts against SR here.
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

    /// The evaluation split's name and its references as jobs (run by the learner's tracker).
    fn evaluation_cases(&self) -> Result<(String, Vec<JobCase>), NodeError> {
        let (split, cases) = gentrack_node::job::evaluation_references(&self.config)?;
        let jobs = cases
            .iter()
            .map(|c| JobCase {
                id: c.id.clone(),
                payload: gentrack_node::job::clip_payload(&c.clip),
                frames: c.clip.frames(),
                fps: c.clip.fps,
                executor: None,
            })
            .collect();
        Ok((split.name, jobs))
    }

    fn write_summary(&mut self) -> Result<(), NodeError> {
        self.summary.wall_s = self.started.elapsed().as_secs_f64();
        let path = self.config.set.run_dir.join(gentrack_records::SUMMARY);
        Ok(gentrack_records::write_json(&path, &self.summary)?)
    }

    /// A frozen tracker from outside the run (the key naming it: `loop.judge_tracker` as
    /// [`FROZEN_JUDGE`], `loop.validation_tracker` as [`VALIDATION_EXECUTOR`]), copied into the
    /// run's store and sealed once: a resumed run keeps the copy it ran with, and refuses a
    /// changed file.
    fn import_frozen(
        &self,
        key: &str,
        path: &std::path::Path,
        version: u64,
    ) -> Result<(), NodeError> {
        let store = gentrack_transport::CheckpointStore::new(&self.config.checkpoint_dir())?;
        let bytes = std::fs::read(path).map_err(io(path))?;
        if let Ok(sealed) = store.sealed(CheckpointKind::Judge, version) {
            if sealed.sha256 == gentrack_transport::checkpoint::sha256(&bytes) {
                return Ok(());
            }
            return Err(NodeError::Job(format!(
                "{key} {}: differs from the tracker this run already used ({})",
                path.display(),
                sealed.path.as_str()
            )));
        }
        let to = store.path(CheckpointKind::Judge, version);
        gentrack_atomic::write_bytes(&to, &bytes).map_err(io(&to))?;
        let sealed = store.seal(CheckpointKind::Judge, version)?;
        eprintln!(
            "coordinator: {key} is {} (sha256 {})",
            path.display(),
            gentrack_transport::checkpoint::hex(&sealed.sha256)
        );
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
        let mut wires = Wires::open(&self.ports)?;
        let mut run = self.prepare()?;
        // A loop that already ran its rounds has nothing to start: its records stay as they are.
        if let (Some(lp), Some((round, Some(export)))) = (&run.cotrain, run.next_round)
            && round > lp.rounds
        {
            eprintln!(
                "coordinator: {} ran its {} rounds already",
                self.config.set.run_dir.display(),
                lp.rounds
            );
            self.export_final(export, lp.rounds)?;
            let path = self.config.set.run_dir.join(gentrack_records::SUMMARY);
            return match gentrack_records::read_json::<RunSummary>(&path) {
                Ok(summary) => Ok(summary),
                Err(_) => {
                    self.summary.stopped_by = Some(StopReason::Rounds);
                    self.write_summary()?;
                    Ok(self.summary.clone())
                }
            };
        }
        let mut supervision = Supervision::new(
            Limits {
                max_restarts: self.config.actors.max_restarts as u32,
                on_learner_exit: self.config.tracker.on_learner_exit,
            },
            self.actors,
        );
        let launch = supervision.launch(self.config.bridge.is_some(), run.cotrain.is_some());
        self.carry_out(sup, &mut run.jobs, launch)?;
        let mut last_beat = Instant::now() - heartbeat_every();
        let mut last_clean = Instant::now();
        let stopped_by = loop {
            if stop.load(Ordering::Relaxed) {
                break StopReason::Signal;
            }
            if let Some(reason) =
                self.supervise(sup, &mut supervision, &mut run, &mut last_clean)?
            {
                break reason;
            }
            self.listen(&wires, &mut supervision, &mut run)?;
            match self.schedule(&mut run)? {
                Scheduled::Stop(reason) => break reason,
                Scheduled::Open(opening) => {
                    let (round, phase, version) =
                        (opening.round, opening.purpose.phase(), opening.version);
                    run.jobs.open(opening, &supervision.assignable())?;
                    wires.event(EventKind::Judge, round, phase, version)?;
                }
                Scheduled::Nothing => {}
            }
            run.jobs.resend(JOB_RESEND)?;
            run.jobs.record(gentrack_transport::drain(&wires.results)?);
            if let Some(finished) = run.jobs.take_finished() {
                self.finished(finished, &wires, &mut run)?;
            }
            if run.cotrain.is_none()
                && self.trained_out(&run)
                && run.schedule.final_done
                && run.jobs.is_free()
            {
                break StopReason::Budget;
            }
            if last_beat.elapsed() >= heartbeat_every() {
                self.beat(&mut wires, &run)?;
                last_beat = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        self.shut_down(sup, &mut wires, &run, stopped_by)
    }

    /// What a run needs before its nodes start: the evaluation's cases, a frozen judge sealed,
    /// the rounds a resumed loop already recorded, and the config it runs with copied into the
    /// run folder (the report reads it).
    fn prepare(&mut self) -> Result<Run, NodeError> {
        let (split, cases) = self.evaluation_cases()?;
        let loop_frames = self.config.loop_frames().unwrap_or(0) * JOB_FRAME;
        let max_len = cases
            .iter()
            .map(|c| c.payload.len())
            .max()
            .unwrap_or(1)
            .max(loop_frames);
        let cotrain = self.config.cotrain.clone();
        if let Some(path) = cotrain.as_ref().and_then(|l| l.judge_tracker.as_ref()) {
            self.import_frozen("loop.judge_tracker", path, FROZEN_JUDGE)?;
        }
        if let Some(path) = cotrain.as_ref().and_then(|l| l.validation_tracker.as_ref()) {
            self.import_frozen("loop.validation_tracker", path, VALIDATION_EXECUTOR)?;
        }
        let done_rounds: Vec<RoundRecord> =
            gentrack_records::read_lines_if_present(&rounds_path(&self.config))?;
        self.summary.rounds = done_rounds.clone();
        // A resumed loop continues after the last round it recorded.
        let next_round = cotrain.as_ref().map(|_| {
            let last = done_rounds.last().map(RoundBoundary::after);
            (
                last.map_or(1, |b| b.round + 1),
                last.map(|b| b.tracker_version),
            )
        });
        let copy = self.config.set.run_dir.join("config.toml");
        let text = self.config.to_toml()?;
        gentrack_atomic::write_bytes(&copy, text.as_bytes()).map_err(io(&copy))?;
        Ok(Run {
            split,
            cases,
            cotrain,
            round: None,
            next_round,
            status: LearnerStatus::default(),
            announced: HashMap::new(),
            schedule: EvaluationSchedule::new(self.config.evaluation.every_versions),
            scores: None,
            jobs: Jobs::new(self.ports.job_publisher(max_len)?),
            actor_beats: BTreeMap::new(),
        })
    }

    /// Whether the learner has trained the tracker's budget.
    fn trained_out(&self, run: &Run) -> bool {
        run.status.env_steps >= self.config.tracker.budget_env_steps as u64
    }

    /// Carries out the supervision's actions in order, up to one that stops the set.
    fn carry_out(
        &mut self,
        sup: &mut dyn Supervisor,
        jobs: &mut Jobs<SlicePub<JobHeader>>,
        actions: Vec<Action>,
    ) -> Result<Option<StopReason>, NodeError> {
        for action in actions {
            match action {
                Action::CleanDead => {
                    self.summary.dead_nodes_cleaned += liveness::clean_dead(&self.ports.set)?.len();
                }
                Action::Start {
                    role,
                    id,
                    incarnation,
                } => sup.start(role, id, incarnation)?,
                Action::Reassign { from, to } => {
                    self.summary.jobs_reassigned += jobs.reassign(from, &to)?;
                }
                Action::Stop(reason) => return Ok(Some(reason)),
            }
        }
        Ok(None)
    }

    /// Who ended since the last pass, by the supervisor, by iceoryx2's registry (once a second:
    /// nodes whose process died without the supervisor noticing, another host's) and by remote
    /// actors' silence; and what that does.
    fn supervise(
        &mut self,
        sup: &mut dyn Supervisor,
        supervision: &mut Supervision,
        run: &mut Run,
        last_clean: &mut Instant,
    ) -> Result<Option<StopReason>, NodeError> {
        let exits = sup.exited();
        let actions = supervision.exited(&exits, &mut self.summary);
        if let Some(reason) = self.carry_out(sup, &mut run.jobs, actions)? {
            return Ok(Some(reason));
        }
        let mut actions = Vec::new();
        if last_clean.elapsed() >= Duration::from_secs(1) {
            let dead: Vec<(Role, u32)> = liveness::clean_dead(&self.ports.set)?
                .iter()
                .map(|n| (n.role, n.id))
                .collect();
            actions.extend(supervision.dead_nodes(&dead, &mut self.summary));
            *last_clean = Instant::now();
        }
        actions.extend(supervision.silent_remotes(Instant::now()));
        if let Some(reason) = self.carry_out(sup, &mut run.jobs, actions)? {
            return Ok(Some(reason));
        }
        Ok(supervision
            .every_actor_down()
            .then_some(StopReason::EveryActorDown))
    }

    /// The learner's newest status, the actors' heartbeats, the checkpoints announced.
    fn listen(
        &mut self,
        wires: &Wires,
        supervision: &mut Supervision,
        run: &mut Run,
    ) -> Result<(), NodeError> {
        if let Some(s) = gentrack_transport::latest(&wires.learner)? {
            run.status = s;
        }
        for b in gentrack_transport::drain(&wires.heartbeats)? {
            if b.node_role() == Some(Role::Actor) {
                self.summary.collected_steps.insert(b.id, b.env_steps);
                if let Some(r) = &mut run.round {
                    r.heard(&b);
                }
                run.actor_beats.insert(b.id, b);
                supervision.heard(b.id, Instant::now(), &mut self.summary);
            }
        }
        for c in gentrack_transport::drain(&wires.checkpoints)? {
            if run
                .announced
                .get(&c.kind)
                .is_none_or(|a| c.version > a.version)
            {
                run.announced.insert(c.kind, c);
            }
        }
        Ok(())
    }

    /// The schedule's next step: a loop runs one round after another, each through its steps;
    /// a tracker-only set evaluates sealed versions as the learner passes them, and at the end.
    fn schedule(&mut self, run: &mut Run) -> Result<Scheduled, NodeError> {
        let Some(lp) = &run.cotrain else {
            let trained_out = self.trained_out(run);
            let due = run.jobs.is_free().then(|| {
                let version = run.status.policy_version.0;
                run.schedule.due(version, trained_out)
            });
            return Ok(match due.flatten() {
                Some((round, version)) => {
                    Scheduled::Open(Opening::evaluation(version, round, &run.cases))
                }
                None => Scheduled::Nothing,
            });
        };
        let mut opened = None;
        if run.round.is_none()
            && let Some((round, export)) = run.next_round
            && run.status.instance != 0
        {
            if round > lp.rounds {
                if let Some(v) = export {
                    self.export_final(v, lp.rounds)?;
                }
                return Ok(Scheduled::Stop(StopReason::Rounds));
            }
            let trainee = run.status.policy_version.0;
            let (mut r, opening) = RoundState::begin(lp, round, export, trainee, &run.cases);
            r.count_from(run.actor_beats.values());
            opened = opening;
            run.round = Some(r);
            run.next_round = None;
        }
        if let Some(r) = &mut run.round {
            let now = Announced {
                files: &run.announced,
                status: &run.status,
                jobs_free: run.jobs.is_free(),
            };
            match r.poll(lp, &now, &run.cases)? {
                Next::Wait => {}
                Next::Open(o) => opened = Some(o),
                Next::Close => {
                    let r = run.round.take().expect("in a round");
                    run.next_round = Some(self.close_round(r)?);
                }
            }
        }
        Ok(opened.map_or(Scheduled::Nothing, Scheduled::Open))
    }

    /// A finished set of jobs: a round's candidates become its sealed, announced scores (the
    /// generator-learner reads its rewards there, as does one restarted mid-update); an
    /// evaluation goes to the monitor and the summary, and may close the round.
    fn finished(&mut self, pe: PendingJobs, wires: &Wires, run: &mut Run) -> Result<(), NodeError> {
        match pe.purpose {
            Purpose::Candidates => {
                if let Some(r) = &mut run.round {
                    let store =
                        gentrack_transport::CheckpointStore::new(&self.config.checkpoint_dir())?;
                    let version = u64::from(r.round);
                    let results: Vec<ExecResult> = pe.results.values().copied().collect();
                    let path = store.path(CheckpointKind::Scores, version);
                    gentrack_node::scores::save(&path, &results)?;
                    let sealed = store.seal(CheckpointKind::Scores, version)?;
                    wires.announcer.send_copy(sealed).map_err(send_err)?;
                    run.scores = Some(sealed);
                    let ran = results.iter().filter(|r| r.status == 0).count();
                    r.executed(ran, pe.reassigned);
                }
            }
            Purpose::Evaluation => {
                let (eval, record) = evaluation_of(&pe, &run.split);
                wires.evaluations.send_copy(eval).map_err(send_err)?;
                self.summary.evaluations.push(record.clone());
                if let Some(r) = &mut run.round
                    && let Next::Close = r.validated(record)
                {
                    let r = run.round.take().expect("in a round");
                    run.next_round = Some(self.close_round(r)?);
                } else {
                    self.write_summary()?;
                }
            }
        }
        Ok(())
    }

    /// The set's phase (tracker-only sets train through their evaluations; a loop round is in
    /// one phase at a time, and its Sampling phase names the round's judge), the coordinator's
    /// heartbeat, and the sealed scores announced again for late subscribers.
    fn beat(&self, wires: &mut Wires, run: &Run) -> Result<(), NodeError> {
        let version = run.status.policy_version.0;
        let (phase, round, value) = match (&run.cotrain, &run.round) {
            (None, _) => (Phase::TrackerTraining, run.schedule.round, version),
            (Some(_), Some(r)) => (r.step.phase(), r.round, r.judge),
            (Some(_), None) => (Phase::Done, 0, version),
        };
        wires.event(EventKind::Phase, round, phase, value)?;
        let steps = run.status.env_steps;
        let (done, total) = match (&run.cotrain, &run.round) {
            (None, _) => (steps, self.config.tracker.budget_env_steps as u64),
            (Some(lp), Some(r)) => match r.step {
                // Targets are cumulative: the round's share is the last `per_round` steps.
                Step::TrackerTraining { target } => {
                    let per_round = lp.tracker_env_steps_per_round as u64;
                    let start = target.saturating_sub(per_round);
                    (steps.saturating_sub(start).min(per_round), per_round)
                }
                _ => run
                    .jobs
                    .answered()
                    .map_or((0, 0), |(d, t)| (d as u64, t as u64)),
            },
            (Some(_), None) => (0, 0),
        };
        let s = &self.summary;
        let restarts = s.actor_restarts.values().sum::<u32>()
            + s.learner_restarts
            + s.generator_restarts
            + s.bridge_restarts;
        // Between rounds, the round is the last one finished.
        let round = match (&run.cotrain, &run.round) {
            (Some(_), None) => s.rounds.last().map_or(0, |r| r.round),
            _ => round,
        };
        wires
            .progress
            .send_copy(Progress {
                protocol: PROTOCOL_VERSION,
                round: Round(round),
                rounds: run.cotrain.as_ref().map_or(0, |lp| lp.rounds),
                phase: phase.code(),
                done,
                total,
                restarts,
                pad: 0,
            })
            .map_err(send_err)?;
        wires
            .beat
            .send_copy(Heartbeat {
                protocol: PROTOCOL_VERSION,
                role: Role::Coordinator.code(),
                id: 0,
                pid: std::process::id(),
                uptime_ms: self.started.elapsed().as_millis() as u64,
                policy_version: version,
                env_steps: run.status.env_steps,
                ..Default::default()
            })
            .map_err(send_err)?;
        if let Some(c) = run.scores {
            wires.announcer.send_copy(c).map_err(send_err)?;
        }
        Ok(())
    }

    /// Tells everyone to stop, gives them time to finish their step, makes sure, and writes the
    /// summary.
    fn shut_down(
        &mut self,
        sup: &mut dyn Supervisor,
        wires: &mut Wires,
        run: &Run,
        stopped_by: StopReason,
    ) -> Result<RunSummary, NodeError> {
        let status = &run.status;
        for _ in 0..3 {
            wires.event(
                EventKind::Shutdown,
                run.schedule.round,
                Phase::Done,
                status.policy_version.0,
            )?;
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

fn send_err(e: impl std::fmt::Debug) -> NodeError {
    NodeError::Job(format!("coordinator publish: {e:?}"))
}

/// The ports a run talks on, and the sequence number of its events.
struct Wires {
    events: Pub<Event>,
    heartbeats: Sub<Heartbeat>,
    beat: Pub<Heartbeat>,
    learner: Sub<LearnerStatus>,
    results: Sub<ExecResult>,
    evaluations: Pub<Evaluation>,
    progress: Pub<Progress>,
    checkpoints: Sub<gentrack_proto::Checkpoint>,
    /// The coordinator announces the one file it seals, the round's scores, the way the
    /// learners announce theirs: at once and again with every heartbeat.
    announcer: Pub<gentrack_proto::Checkpoint>,
    sequence: u64,
}

impl Wires {
    fn open(ports: &Ports) -> Result<Wires, NodeError> {
        Ok(Wires {
            events: ports.event_publisher()?,
            heartbeats: ports.heartbeat_subscriber()?,
            beat: ports.heartbeat_publisher()?,
            learner: ports.learner_subscriber()?,
            results: ports.result_subscriber()?,
            evaluations: ports.evaluation_publisher()?,
            progress: ports.progress_publisher()?,
            checkpoints: ports.checkpoint_subscriber()?,
            announcer: ports.checkpoint_publisher()?,
            sequence: 0,
        })
    }

    fn event(
        &mut self,
        kind: EventKind,
        round: u32,
        phase: Phase,
        value: u64,
    ) -> Result<(), NodeError> {
        self.sequence += 1;
        self.events
            .send_copy(Event {
                protocol: PROTOCOL_VERSION,
                kind: kind.code(),
                round: Round(round),
                phase: phase.code(),
                value,
                sequence: self.sequence,
            })
            .map_err(send_err)?;
        Ok(())
    }
}

/// What one run has heard and is doing, beside its supervision.
struct Run {
    /// The evaluation split's name and its references, as jobs.
    split: String,
    cases: Vec<JobCase>,
    /// The config's loop section, copied once: the schedule reads it while the coordinator
    /// records rounds.
    cotrain: Option<LoopSection>,
    /// The loop round in progress.
    round: Option<RoundState>,
    /// The loop round to begin next, and the tracker the last one exported.
    next_round: Option<(u32, Option<u64>)>,
    status: LearnerStatus,
    /// The newest checkpoint announced of each kind.
    announced: HashMap<gentrack_proto::KindCode, gentrack_proto::Checkpoint>,
    schedule: EvaluationSchedule,
    /// The round's sealed scores, once announced.
    scores: Option<gentrack_proto::Checkpoint>,
    jobs: Jobs<SlicePub<JobHeader>>,
    /// Each actor's newest heartbeat: where a round's count of its work starts.
    actor_beats: BTreeMap<u32, Heartbeat>,
}

/// What the schedule does this pass.
enum Scheduled {
    Nothing,
    Open(Opening),
    Stop(StopReason),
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
                executor: None,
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
