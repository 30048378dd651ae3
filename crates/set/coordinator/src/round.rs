//! A loop round (SPEC.md section 8) as the coordinator schedules it: the steps it goes through,
//! what each waits for, the execution jobs each opens, and the round's record (`rounds.jsonl`).
//!
//! The schedule only reads what the set announced (sealed files, the learner's status) and says
//! what to do next; the coordinator owns the ports, the jobs and the files, so a test drives a
//! round here with announcements it seals itself.

use std::collections::{BTreeMap, HashMap};
use std::time::Instant;

use gentrack_proto::{Checkpoint, CheckpointKind, Heartbeat, KindCode, LearnerStatus, Phase};
use gentrack_records::{EvaluationRecord, RoundRecord};

use gentrack_node::NodeError;
use gentrack_node::config::{Judge, LoopSection};

/// An execution case as jobs carry it: id, reference payload, frames, fps.
#[derive(Debug, Clone)]
pub(crate) struct JobCase {
    pub id: String,
    pub payload: Vec<f32>,
    pub frames: usize,
    pub fps: f64,
    /// The tracker file that runs this case where it is not its set's (kind, version): the
    /// generator's validation samples on the loop's fixed executor.
    pub executor: Option<(CheckpointKind, u64)>,
}

/// What a set of jobs is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Purpose {
    /// Frozen evaluation of a tracker version over the held-out split.
    Evaluation,
    /// A loop round's candidates (and validation samples), executed by the round's judge.
    Candidates,
}

impl Purpose {
    /// The phase of a round the jobs run in.
    pub(crate) fn phase(self) -> Phase {
        match self {
            Purpose::Evaluation => Phase::Evaluation,
            Purpose::Candidates => Phase::Execution,
        }
    }
}

/// Jobs to open.
#[derive(Debug, Clone)]
pub(crate) struct Opening {
    pub purpose: Purpose,
    /// The tracker file that runs them: a learner version (`Tracker`) or the imported frozen
    /// judge (`Judge`).
    pub kind: CheckpointKind,
    pub version: u64,
    pub round: u32,
    pub cases: Vec<JobCase>,
}

impl Opening {
    /// The frozen evaluation of tracker `version` over `cases`.
    pub(crate) fn evaluation(version: u64, round: u32, cases: &[JobCase]) -> Opening {
        Opening {
            purpose: Purpose::Evaluation,
            kind: CheckpointKind::Tracker,
            version,
            round,
            cases: cases.to_vec(),
        }
    }
}

/// Where a loop round is.
///
/// The generator-learner's work overlaps the actors': it samples the next round's candidates as
/// soon as its update is done, and it updates while the actors train the tracker, so a round
/// waits on the generator only where nothing else can run. The order of the results is the
/// sequential one: the candidates of round `r` come from the generator of round `r - 1`, its
/// rewards from the judge, and the tracker of round `r` trains on the pool that holds them. A
/// current-judge round seals its pool at sampling and trains before it executes: sampling,
/// tracker training, execution by the fresh export, validation, generator update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Step {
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
    pub(crate) fn phase(self) -> Phase {
        match self {
            Step::Sampling => Phase::Sampling,
            Step::Execution => Phase::Execution,
            Step::Pooling | Step::GeneratorUpdate => Phase::GeneratorUpdate,
            Step::TrackerTraining { .. } => Phase::TrackerTraining,
            Step::Validation => Phase::Evaluation,
        }
    }

    /// The key of the step's wall time in a round's record (`phase_s`), one of [`ROUND_PHASES`].
    pub(crate) const fn name(self) -> &'static str {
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

pub use gentrack_proto::{FROZEN_JUDGE, VALIDATION_EXECUTOR};

/// Who runs a case of a round's candidates file: the loop's fixed executor for the generator's
/// validation samples where the loop names one, else the round's judge (`None`).
fn validation_executor(lp: &LoopSection, id: &str) -> Option<(CheckpointKind, u64)> {
    let validation = matches!(
        gentrack_genpool::SampleKey::parse(id),
        Some(gentrack_genpool::SampleKey::Validation { .. })
    );
    (validation && lp.validation_tracker.is_some())
        .then_some((CheckpointKind::Judge, VALIDATION_EXECUTOR))
}

/// Round `round`'s tracker training: cumulative targets, so what a phase change lets actors
/// collect past one round's target comes off the next round's.
fn tracker_target(lp: &LoopSection, round: u32) -> Step {
    Step::TrackerTraining {
        target: u64::from(round) * lp.tracker_env_steps_per_round as u64,
    }
}

/// What the set has announced, as a round's schedule reads it.
pub(crate) struct Announced<'a> {
    /// The newest sealed file of each kind (`CheckpointKind` as a number).
    pub files: &'a HashMap<KindCode, Checkpoint>,
    pub status: &'a LearnerStatus,
    /// No jobs are in flight, so new ones may open.
    pub jobs_free: bool,
}

impl Announced<'_> {
    fn file(&self, kind: CheckpointKind) -> Option<&Checkpoint> {
        self.files.get(&kind.code())
    }
}

/// What a round asks of the coordinator after a look at the set.
#[derive(Debug)]
pub(crate) enum Next {
    /// Nothing changed that the round waits for.
    Wait,
    /// Open these jobs (the round moved on to the step that runs them).
    Open(Opening),
    /// The round is done: record it ([`RoundState::close`]).
    Close,
}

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

impl BusySpan {
    /// Counting from `beat`, none of its work yet in the span.
    fn from_beat(beat: &Heartbeat) -> BusySpan {
        BusySpan {
            pid: beat.pid,
            first: beat.busy_s,
            last: beat.busy_s,
            earlier: 0.0,
        }
    }
}

/// A loop round in progress.
#[derive(Debug)]
pub(crate) struct RoundState {
    pub round: u32,
    pub step: Step,
    /// The frozen judge of this round (the tracker exported at the end of the last, the one
    /// this round trained with a current judge, or the imported frozen one) and its kind.
    pub judge: u64,
    judge_kind: CheckpointKind,
    /// The tracker this round exports.
    export: u64,
    /// A current-judge round's candidates, held while the tracker trains on the pool they
    /// joined at sampling (its fresh export judges them).
    held: Vec<JobCase>,
    started: Instant,
    step_started: Instant,
    record: RoundRecord,
    /// Per actor id: its working seconds in the round.
    busy: BTreeMap<u32, BusySpan>,
    /// The actors' working seconds when the current step began.
    worked_at_step: f64,
}

impl RoundState {
    fn new(round: u32, judge: u64, export: u64, step: Step) -> RoundState {
        RoundState {
            round,
            step,
            judge,
            judge_kind: CheckpointKind::Tracker,
            export,
            held: Vec::new(),
            started: Instant::now(),
            step_started: Instant::now(),
            record: RoundRecord {
                round,
                judge_tracker_version: judge,
                ..RoundRecord::default()
            },
            busy: BTreeMap::new(),
            worked_at_step: 0.0,
        }
    }

    /// Begins round `round` after a boundary that exported tracker `export`. With none (a run's
    /// start) it is round 0 instead, which evaluates the tracker the learner started from
    /// (`trainee`, T_0): round 1's judge and the baseline of every later round.
    pub(crate) fn begin(
        lp: &LoopSection,
        round: u32,
        export: Option<u64>,
        trainee: u64,
        cases: &[JobCase],
    ) -> (RoundState, Option<Opening>) {
        let Some(export) = export else {
            eprintln!("coordinator: round 0 evaluates the starting tracker v{trainee}");
            let r = RoundState::new(0, trainee, trainee, Step::Validation);
            return (r, Some(Opening::evaluation(trainee, 0, cases)));
        };
        let mut r = RoundState::new(round, export, export, Step::Sampling);
        match lp.judge {
            // A current judge is the round's own export (see `poll`).
            Judge::Lagged | Judge::Current => {}
            Judge::Frozen => {
                r.judge_kind = CheckpointKind::Judge;
                r.judge = FROZEN_JUDGE;
            }
        }
        r.record.judge_tracker_version = r.judge;
        r.record.judge_kind = Some(r.judge_kind.name().to_owned());
        eprintln!(
            "coordinator: round {round} begins ({} judge: {} v{})",
            format!("{:?}", lp.judge).to_lowercase(),
            r.judge_kind.name(),
            r.judge
        );
        (r, None)
    }

    /// Moves the round on by one step where what the set announced allows it (called every
    /// pass of the coordinator's loop).
    pub(crate) fn poll(
        &mut self,
        lp: &LoopSection,
        now: &Announced<'_>,
        cases: &[JobCase],
    ) -> Result<Next, NodeError> {
        // Every step waits while the round's jobs run: the steps that open jobs open one set at
        // a time, and the others wait on files sealed after the jobs' results.
        if !now.jobs_free {
            return Ok(Next::Wait);
        }
        let round = u64::from(self.round);
        match self.step {
            Step::Sampling => {
                let Some(c) = now
                    .file(CheckpointKind::Candidates)
                    .filter(|c| c.version == round)
                else {
                    return Ok(Next::Wait);
                };
                // A current-judge round's candidates join the pool as they are sampled, so the
                // tracker trains on them before its export judges them.
                let current = lp.judge == Judge::Current;
                if current
                    && now
                        .file(CheckpointKind::Pool)
                        .is_none_or(|p| p.version != round)
                {
                    return Ok(Next::Wait);
                }
                let bytes = gentrack_transport::checkpoint::verified_bytes(c)?;
                let pool = gentrack_genpool::GeneratedPool::from_bytes(&bytes)
                    .map_err(|e| NodeError::Job(format!("{}: {e}", c.path.as_str())))?;
                let jobs: Vec<JobCase> = pool
                    .entries
                    .iter()
                    .zip(&pool.motions)
                    .map(|(e, m)| JobCase {
                        id: e.id.clone(),
                        payload: gentrack_genpool::rows(m),
                        frames: m.frames(),
                        fps: m.fps,
                        executor: validation_executor(lp, &e.id),
                    })
                    .collect();
                self.record.candidates_executed = Some(jobs.len());
                if current {
                    self.held = jobs;
                    self.advance(tracker_target(lp, self.round));
                    return Ok(Next::Wait);
                }
                self.advance(Step::Execution);
                Ok(Next::Open(self.judging(jobs)))
            }
            Step::Pooling => {
                if now
                    .file(CheckpointKind::Pool)
                    .is_none_or(|c| c.version != round)
                {
                    return Ok(Next::Wait);
                }
                // A current-judge round trained before its judge ran.
                if lp.updates.tracker() && lp.judge != Judge::Current {
                    self.advance(tracker_target(lp, self.round));
                    Ok(Next::Wait)
                } else {
                    Ok(self.validate(cases))
                }
            }
            Step::TrackerTraining { target } => {
                if now.status.env_steps < target {
                    return Ok(Next::Wait);
                }
                self.export = now.status.policy_version.0;
                self.record.tracker_env_steps = Some(now.status.env_steps);
                if lp.judge == Judge::Current {
                    // The trainee just exported judges this round's candidates.
                    self.judge = self.export;
                    self.record.judge_tracker_version = self.judge;
                    self.advance(Step::Execution);
                    let jobs = std::mem::take(&mut self.held);
                    Ok(Next::Open(self.judging(jobs)))
                } else {
                    Ok(self.validate(cases))
                }
            }
            Step::GeneratorUpdate => Ok(
                if now
                    .file(CheckpointKind::Generator)
                    .is_some_and(|c| c.version >= round)
                {
                    Next::Close
                } else {
                    Next::Wait
                },
            ),
            // The jobs the step opened are running; the coordinator reports their end.
            Step::Execution | Step::Validation => Ok(Next::Wait),
        }
    }

    /// The round's candidates (and the generator's validation samples) for its judge.
    fn judging(&self, cases: Vec<JobCase>) -> Opening {
        Opening {
            purpose: Purpose::Candidates,
            kind: self.judge_kind,
            version: self.judge,
            round: self.round,
            cases,
        }
    }

    /// The frozen validation of the tracker this round exports.
    fn validate(&mut self, cases: &[JobCase]) -> Next {
        self.advance(Step::Validation);
        Next::Open(Opening::evaluation(self.export, self.round, cases))
    }

    /// The round's candidates ran (`run` of them without error; `reassigned` jobs moved off a
    /// dead actor) and their scores are sealed.
    pub(crate) fn executed(&mut self, run: usize, reassigned: u32) {
        self.record.candidates_run = Some(run);
        self.record.jobs_reassigned = Some(reassigned);
        self.advance(Step::Pooling);
    }

    /// The frozen validation ended with `evaluation` (the coordinator's record of it). Round 0
    /// has no generator; a later round ends with its sealed generator.
    pub(crate) fn validated(&mut self, evaluation: EvaluationRecord) -> Next {
        self.record.tracker_evaluation = Some(evaluation);
        if self.round == 0 {
            Next::Close
        } else {
            self.advance(Step::GeneratorUpdate);
            Next::Wait
        }
    }

    /// The finished round's record, and the tracker it exported (the next round's judge).
    pub(crate) fn close(mut self) -> (RoundRecord, u64) {
        self.finish_step();
        self.record.export_tracker_version = self.export;
        self.record.wall_s = self.started.elapsed().as_secs_f64();
        (self.record, self.export)
    }

    /// Counts each actor's work from its newest heartbeat before the round, so the work its
    /// first beat in the round carries belongs to the round (a round shorter than a heartbeat
    /// period hears one beat an actor).
    pub(crate) fn count_from<'a>(&mut self, beats: impl IntoIterator<Item = &'a Heartbeat>) {
        for b in beats {
            self.busy.insert(b.id, BusySpan::from_beat(b));
        }
    }

    pub(crate) fn heard(&mut self, actor: &Heartbeat) {
        let span = self
            .busy
            .entry(actor.id)
            .or_insert_with(|| BusySpan::from_beat(actor));
        if span.pid != actor.pid {
            // A restarted actor: the new process counts from its own start, within the round.
            span.earlier += span.last - span.first;
            span.pid = actor.pid;
            span.first = 0.0;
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
        let name = self.step.name().to_owned();
        let busy = self.share(worked - self.worked_at_step, step_s);
        self.record.phase_s.insert(name.clone(), step_s);
        self.record.actor_busy_phase.insert(name, busy);
        self.record.actor_busy = self.share(worked, self.started.elapsed().as_secs_f64());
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

#[cfg(test)]
mod tests {
    use super::*;
    use gentrack_genpool::{GeneratedPool, PoolEntry};
    use gentrack_node::SetConfig;
    use gentrack_node::config::Updates;
    use gentrack_transport::CheckpointStore;

    fn loop_section() -> LoopSection {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../deploy/loop.toml");
        let config = SetConfig::read_recorded(&path).unwrap();
        config.cotrain.expect("deploy/loop.toml is a loop")
    }

    /// A set's announcements, sealed in a store of its own.
    struct Set {
        _dir: tempfile::TempDir,
        store: CheckpointStore,
        files: HashMap<KindCode, Checkpoint>,
        status: LearnerStatus,
        jobs_free: bool,
    }

    impl Set {
        fn new() -> Set {
            let dir = tempfile::tempdir().unwrap();
            let store = CheckpointStore::new(dir.path()).unwrap();
            Set {
                _dir: dir,
                store,
                files: HashMap::new(),
                status: LearnerStatus::default(),
                jobs_free: true,
            }
        }

        fn seal(&mut self, kind: CheckpointKind, version: u64, bytes: &[u8]) {
            let path = self.store.path(kind, version);
            std::fs::write(&path, bytes).unwrap();
            let c = self.store.seal(kind, version).unwrap();
            self.files.insert(kind.code(), c);
        }

        /// Round `round`'s candidates: `n` motions of `frames` frames.
        fn candidates(&mut self, round: u32, n: usize, frames: usize) {
            let mut pool = GeneratedPool::default();
            for k in 0..n {
                let rows: Vec<f32> = (0..frames * gentrack_proto::JOB_FRAME)
                    .map(|i| {
                        if i % gentrack_proto::JOB_FRAME == 3 {
                            1.0
                        } else {
                            0.01 * k as f32
                        }
                    })
                    .collect();
                let entry = PoolEntry {
                    id: gentrack_genpool::SampleKey::Candidate {
                        round,
                        prompt: 0,
                        candidate: k as u32,
                    }
                    .label(),
                    prompt: "a person walks forward".into(),
                    round,
                    candidate: k as u32,
                    fps: 30.0,
                    frames,
                    s_exec: None,
                };
                pool.push(entry, gentrack_genpool::clip_of(&rows, 30.0))
                    .unwrap();
            }
            self.seal(
                CheckpointKind::Candidates,
                u64::from(round),
                &pool.to_bytes().unwrap(),
            );
        }

        fn now(&self) -> Announced<'_> {
            Announced {
                files: &self.files,
                status: &self.status,
                jobs_free: self.jobs_free,
            }
        }
    }

    fn cases() -> Vec<JobCase> {
        vec![JobCase {
            id: "held-out".into(),
            payload: vec![0.0; gentrack_proto::JOB_FRAME],
            frames: 1,
            fps: 30.0,
            executor: None,
        }]
    }

    fn opened(next: Next) -> Opening {
        match next {
            Next::Open(o) => o,
            other => panic!("expected jobs, got {other:?}"),
        }
    }

    fn waits(next: Next) {
        assert!(matches!(next, Next::Wait), "expected a wait, got {next:?}");
    }

    #[test]
    fn a_run_starts_with_round_0_evaluating_the_starting_tracker() {
        let (mut r, opening) = RoundState::begin(&loop_section(), 1, None, 7, &cases());
        let o = opening.expect("round 0 opens the baseline evaluation");
        assert_eq!((r.round, r.step, r.judge), (0, Step::Validation, 7));
        assert_eq!(
            (o.purpose, o.kind, o.version, o.round),
            (Purpose::Evaluation, CheckpointKind::Tracker, 7, 0)
        );
        assert_eq!(o.cases.len(), 1);
        assert!(matches!(
            r.validated(EvaluationRecord::default()),
            Next::Close
        ));
        let (record, export) = r.close();
        assert_eq!(export, 7);
        assert_eq!((record.round, record.export_tracker_version), (0, 7));
        assert_eq!(record.tracker_evaluation, Some(EvaluationRecord::default()));
        assert!(record.phase_s.contains_key("validation"));
        assert_eq!(record.judge_kind, None);
    }

    #[test]
    fn a_lagged_round_runs_its_steps_in_order_and_waits_for_each() {
        let lp = loop_section();
        assert_eq!(lp.judge, Judge::Lagged);
        assert!(lp.updates.tracker());
        let mut set = Set::new();
        let (mut r, opening) = RoundState::begin(&lp, 2, Some(40), 40, &cases());
        assert!(opening.is_none());
        assert_eq!((r.step, r.judge), (Step::Sampling, 40));

        // Round 1's candidates, or round 2's while jobs run, do not start the round.
        set.candidates(1, 3, 5);
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());
        set.candidates(2, 3, 5);
        set.jobs_free = false;
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());
        set.jobs_free = true;
        let o = opened(r.poll(&lp, &set.now(), &cases()).unwrap());
        assert_eq!(
            (o.purpose, o.kind, o.version, o.round),
            (Purpose::Candidates, CheckpointKind::Tracker, 40, 2)
        );
        assert_eq!(
            o.cases.iter().map(|c| c.id.as_str()).collect::<Vec<_>>(),
            ["r2-p0-k0", "r2-p0-k1", "r2-p0-k2"]
        );
        assert!(
            o.cases
                .iter()
                .all(|c| c.frames == 5 && c.payload.len() == 5 * gentrack_proto::JOB_FRAME)
        );
        assert_eq!(r.step, Step::Execution);
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());

        r.executed(3, 1);
        assert_eq!(r.step, Step::Pooling);
        set.seal(CheckpointKind::Pool, 1, b"round 1's pool");
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());
        assert_eq!(r.step, Step::Pooling);
        set.seal(CheckpointKind::Pool, 2, b"round 2's pool");
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());
        let target = 2 * lp.tracker_env_steps_per_round as u64;
        assert_eq!(r.step, Step::TrackerTraining { target });

        set.status.env_steps = target - 1;
        set.status.policy_version = gentrack_proto::TrackerVersion(45);
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());
        set.status.env_steps = target + 10;
        set.status.policy_version = gentrack_proto::TrackerVersion(46);
        let o = opened(r.poll(&lp, &set.now(), &cases()).unwrap());
        assert_eq!(
            (o.purpose, o.version, o.round),
            (Purpose::Evaluation, 46, 2)
        );
        assert_eq!(r.step, Step::Validation);

        let evaluation = EvaluationRecord {
            tracker_version: 46,
            ..Default::default()
        };
        waits(r.validated(evaluation.clone()));
        assert_eq!(r.step, Step::GeneratorUpdate);
        set.seal(CheckpointKind::Generator, 1, b"G_1");
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());
        set.seal(CheckpointKind::Generator, 2, b"G_2");
        assert!(matches!(
            r.poll(&lp, &set.now(), &cases()).unwrap(),
            Next::Close
        ));

        let (record, export) = r.close();
        assert_eq!(export, 46, "the trainee of round 2 judges round 3");
        assert_eq!(record.judge_tracker_version, 40);
        assert_eq!(
            record.judge_kind.as_deref(),
            Some(CheckpointKind::Tracker.name())
        );
        assert_eq!(record.candidates_executed, Some(3));
        assert_eq!(
            (record.candidates_run, record.jobs_reassigned),
            (Some(3), Some(1))
        );
        assert_eq!(record.tracker_env_steps, Some(target + 10));
        assert_eq!(record.tracker_evaluation, Some(evaluation));
        for phase in ROUND_PHASES {
            assert!(record.phase_s.contains_key(phase), "{phase}: {record:?}");
            assert!(record.actor_busy_phase.contains_key(phase), "{phase}");
        }
    }

    #[test]
    fn a_current_judge_round_trains_on_its_sealed_pool_and_its_export_judges_it() {
        let mut lp = loop_section();
        lp.judge = Judge::Current;
        let mut set = Set::new();
        let (mut r, _) = RoundState::begin(&lp, 1, Some(10), 10, &cases());
        assert_eq!(r.step, Step::Sampling);
        set.candidates(1, 2, 4);
        // The round's pool (its candidates in it) is sealed before the tracker trains.
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());
        assert_eq!(r.step, Step::Sampling);
        set.seal(CheckpointKind::Pool, 1, b"pool with round 1's candidates");
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());
        let target = lp.tracker_env_steps_per_round as u64;
        assert_eq!(r.step, Step::TrackerTraining { target });
        set.status.env_steps = target - 1;
        waits(r.poll(&lp, &set.now(), &cases()).unwrap());
        set.status.env_steps = target;
        set.status.policy_version = gentrack_proto::TrackerVersion(12);
        let o = opened(r.poll(&lp, &set.now(), &cases()).unwrap());
        assert_eq!(
            (o.purpose, o.kind, o.version, o.cases.len(), r.step),
            (
                Purpose::Candidates,
                CheckpointKind::Tracker,
                12,
                2,
                Step::Execution
            )
        );
        r.executed(2, 0);
        // Trained already: the sealed pool goes straight to validation of the same export.
        let o = opened(r.poll(&lp, &set.now(), &cases()).unwrap());
        assert_eq!(
            (o.purpose, o.version, r.step),
            (Purpose::Evaluation, 12, Step::Validation)
        );
        waits(r.validated(EvaluationRecord::default()));
        set.seal(CheckpointKind::Generator, 1, b"G_1");
        assert!(matches!(
            r.poll(&lp, &set.now(), &cases()).unwrap(),
            Next::Close
        ));
        let (record, export) = r.close();
        assert_eq!((record.judge_tracker_version, export), (12, 12));
        assert_eq!(record.tracker_env_steps, Some(target));
    }

    #[test]
    fn validation_samples_run_on_the_fixed_executor_where_the_loop_names_one() {
        let mut lp = loop_section();
        let mut set = Set::new();
        let mut pool = GeneratedPool::default();
        let rows = vec![0.5f32; 3 * gentrack_proto::JOB_FRAME];
        for key in [
            gentrack_genpool::SampleKey::Candidate {
                round: 1,
                prompt: 0,
                candidate: 0,
            },
            gentrack_genpool::SampleKey::Validation {
                round: 1,
                prompt: 0,
            },
        ] {
            let entry = PoolEntry {
                id: key.label(),
                prompt: "a person waves".into(),
                round: 1,
                candidate: 0,
                fps: 30.0,
                frames: 3,
                s_exec: None,
            };
            pool.push(entry, gentrack_genpool::clip_of(&rows, 30.0))
                .unwrap();
        }
        set.seal(CheckpointKind::Candidates, 1, &pool.to_bytes().unwrap());
        let executors = |lp: &LoopSection| {
            let (mut r, _) = RoundState::begin(lp, 1, Some(5), 5, &cases());
            let o = opened(r.poll(lp, &set.now(), &cases()).unwrap());
            assert_eq!((o.kind, o.version), (CheckpointKind::Tracker, 5));
            o.cases.iter().map(|c| c.executor).collect::<Vec<_>>()
        };
        assert!(
            lp.validation_tracker.is_some(),
            "deploy/loop.toml names one"
        );
        assert_eq!(
            executors(&lp),
            [None, Some((CheckpointKind::Judge, VALIDATION_EXECUTOR))]
        );
        lp.validation_tracker = None;
        assert_eq!(executors(&lp), [None, None], "the round's judge runs both");
    }

    #[test]
    fn a_frozen_judge_or_a_frozen_tracker_changes_who_runs_and_what_trains() {
        let mut lp = loop_section();
        lp.judge = Judge::Frozen;
        lp.updates = Updates::Generator;
        let mut set = Set::new();
        let (mut r, _) = RoundState::begin(&lp, 3, Some(20), 20, &cases());
        set.candidates(3, 1, 2);
        let o = opened(r.poll(&lp, &set.now(), &cases()).unwrap());
        assert_eq!((o.kind, o.version), (CheckpointKind::Judge, FROZEN_JUDGE));
        r.executed(1, 0);
        set.seal(CheckpointKind::Pool, 3, b"pool");
        // No tracker update: the round validates the tracker it started with.
        let o = opened(r.poll(&lp, &set.now(), &cases()).unwrap());
        assert_eq!(
            (o.purpose, o.kind, o.version),
            (Purpose::Evaluation, CheckpointKind::Tracker, 20)
        );
        r.validated(EvaluationRecord::default());
        set.seal(CheckpointKind::Generator, 3, b"G_3");
        assert!(matches!(
            r.poll(&lp, &set.now(), &cases()).unwrap(),
            Next::Close
        ));
        let (record, export) = r.close();
        assert_eq!(export, 20);
        assert_eq!(
            record.judge_kind.as_deref(),
            Some(CheckpointKind::Judge.name())
        );
        assert_eq!(record.tracker_env_steps, None);
    }

    #[test]
    fn a_candidate_file_that_does_not_match_its_seal_is_refused() {
        let lp = loop_section();
        let mut set = Set::new();
        let (mut r, _) = RoundState::begin(&lp, 1, Some(0), 0, &cases());
        set.candidates(1, 1, 2);
        let path = set.store.path(CheckpointKind::Candidates, 1);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[0] ^= 1;
        std::fs::write(&path, bytes).unwrap();
        let err = r.poll(&lp, &set.now(), &cases()).unwrap_err().to_string();
        assert!(err.contains(path.to_str().unwrap()), "{err}");
        assert_eq!(r.step, Step::Sampling);
    }

    #[test]
    fn busy_shares_count_every_process_of_an_actor() {
        let lp = loop_section();
        let (mut r, _) = RoundState::begin(&lp, 1, Some(0), 0, &cases());
        let beat = |id, pid, busy_s| Heartbeat {
            id,
            pid,
            busy_s,
            ..Default::default()
        };
        // Actor 0 was last heard before the round at 4 s of work; actor 1 not at all.
        r.count_from(&[beat(0, 100, 4.0)]);
        r.heard(&beat(0, 100, 5.0));
        r.heard(&beat(0, 100, 7.0));
        // Restarted: a new process counts from its own start.
        r.heard(&beat(0, 101, 0.5));
        r.heard(&beat(0, 101, 1.5));
        r.heard(&beat(1, 200, 3.0));
        r.heard(&beat(1, 200, 4.0));
        assert!((r.worked() - 5.5).abs() < 1e-12, "{}", r.worked());
        assert!((r.share(4.0, 4.0) - 0.5).abs() < 1e-12);
        assert_eq!(r.share(100.0, 1.0), 1.0);
        // One beat in a round is enough where the actor was heard before it.
        let (mut short, _) = RoundState::begin(&lp, 2, Some(0), 0, &cases());
        short.count_from(&[beat(0, 101, 1.5)]);
        short.heard(&beat(0, 101, 1.75));
        assert!((short.worked() - 0.25).abs() < 1e-12, "{}", short.worked());
    }
}
