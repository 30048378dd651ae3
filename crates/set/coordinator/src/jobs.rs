//! The coordinator's execution jobs: one set in flight at a time (a frozen evaluation, or a
//! round's candidates), each job assigned to one actor by name, published again while
//! unfinished, and moved to another actor when its own dies.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use gentrack_proto::{CheckpointKind, ExecResult, JOB_FRAME, JobHeader, Label, PROTOCOL_VERSION};
use gentrack_transport::SlicePub;

use crate::round::{JobCase, Opening, Purpose};
use gentrack_node::NodeError;

/// Where jobs go: the set's job service, or a test's record.
pub(crate) trait JobSink {
    fn send(&self, header: JobHeader, payload: &[f32]) -> Result<(), NodeError>;
}

impl JobSink for SlicePub<JobHeader> {
    fn send(&self, header: JobHeader, payload: &[f32]) -> Result<(), NodeError> {
        let sample = self
            .loan_slice_uninit(payload.len())
            .map_err(|e| NodeError::Job(format!("loaning a job: {e:?}")))?;
        let mut sample = sample.write_from_slice(payload);
        *sample.user_header_mut() = header;
        sample
            .send()
            .map_err(|e| NodeError::Job(format!("sending a job: {e:?}")))?;
        Ok(())
    }
}

/// A set of jobs in flight, by job id.
#[derive(Debug)]
pub(crate) struct PendingJobs {
    pub purpose: Purpose,
    /// The tracker file that runs the jobs: a learner version (`Tracker`) or the imported
    /// frozen judge (`Judge`).
    pub kind: CheckpointKind,
    pub version: u64,
    pub round: u32,
    pub cases: BTreeMap<u64, JobCase>,
    pub assigned: BTreeMap<u64, u32>,
    pub results: BTreeMap<u64, ExecResult>,
    /// Jobs moved off a dead actor.
    pub reassigned: u32,
    /// When the unfinished jobs were last published.
    sent: Instant,
}

impl PendingJobs {
    fn unfinished(&self) -> impl Iterator<Item = (u64, u32)> + '_ {
        self.assigned
            .iter()
            .filter(|(job, _)| !self.results.contains_key(*job))
            .map(|(j, a)| (*j, *a))
    }
}

/// Sends job `job` of `pe` to `actor`.
fn publish(sink: &impl JobSink, pe: &PendingJobs, job: u64, actor: u32) -> Result<(), NodeError> {
    let JobCase {
        id,
        payload,
        frames,
        fps,
        executor,
    } = &pe.cases[&job];
    debug_assert_eq!(payload.len(), frames * JOB_FRAME);
    let (kind, version) = executor.unwrap_or((pe.kind, pe.version));
    let header = JobHeader {
        protocol: PROTOCOL_VERSION,
        actor,
        job,
        tracker_version: gentrack_proto::TrackerVersion(version),
        tracker_kind: kind.code(),
        round: gentrack_proto::Round(pe.round),
        frames: *frames as u32,
        fps: *fps,
        case: Label::new("case id", id)?,
    };
    sink.send(header, payload)
}

/// The jobs of one coordinator: ids unique over its run.
pub(crate) struct Jobs<S: JobSink> {
    sink: S,
    last_id: u64,
    pending: Option<PendingJobs>,
}

impl<S: JobSink> Jobs<S> {
    pub(crate) fn new(sink: S) -> Jobs<S> {
        Jobs {
            sink,
            last_id: 0,
            pending: None,
        }
    }

    /// No jobs are in flight.
    pub(crate) fn is_free(&self) -> bool {
        self.pending.is_none()
    }

    /// Opens `opening`'s jobs, dealt round `alive` (actor ids) in turn, and publishes them.
    pub(crate) fn open(&mut self, opening: Opening, alive: &[u32]) -> Result<(), NodeError> {
        if alive.is_empty() {
            return Err(NodeError::Job("jobs to open and no actor alive".into()));
        }
        let mut pe = PendingJobs {
            purpose: opening.purpose,
            kind: opening.kind,
            version: opening.version,
            round: opening.round,
            cases: BTreeMap::new(),
            assigned: BTreeMap::new(),
            results: BTreeMap::new(),
            reassigned: 0,
            sent: Instant::now(),
        };
        for (k, c) in opening.cases.into_iter().enumerate() {
            self.last_id += 1;
            pe.cases.insert(self.last_id, c);
            pe.assigned.insert(self.last_id, alive[k % alive.len()]);
        }
        for (job, actor) in &pe.assigned {
            publish(&self.sink, &pe, *job, *actor)?;
        }
        self.pending = Some(pe);
        Ok(())
    }

    /// Publishes the unfinished jobs again once `after` passed since they last were: a job sent
    /// to an actor in the moment it restarted reaches no subscriber, and actors answer a job
    /// they already ran from their record.
    pub(crate) fn resend(&mut self, after: Duration) -> Result<(), NodeError> {
        let Some(pe) = &mut self.pending else {
            return Ok(());
        };
        if pe.sent.elapsed() < after {
            return Ok(());
        }
        for (job, actor) in pe.unfinished() {
            publish(&self.sink, pe, job, actor)?;
        }
        pe.sent = Instant::now();
        Ok(())
    }

    /// Keeps the results of the jobs in flight (others, late answers to earlier sets, are
    /// dropped).
    pub(crate) fn record(&mut self, results: impl IntoIterator<Item = ExecResult>) {
        if let Some(pe) = &mut self.pending {
            for r in results {
                if pe.cases.contains_key(&r.job) {
                    pe.results.insert(r.job, r);
                }
            }
        }
    }

    /// The jobs in flight that answered, and how many there are; `None` with none in flight.
    pub(crate) fn answered(&self) -> Option<(usize, usize)> {
        self.pending
            .as_ref()
            .map(|pe| (pe.results.len(), pe.cases.len()))
    }

    /// The set in flight, once every job of it answered.
    pub(crate) fn take_finished(&mut self) -> Option<PendingJobs> {
        self.pending
            .take_if(|pe| pe.results.len() == pe.cases.len())
    }

    /// Gives the unfinished jobs of actor `from` to the next of `alive` (round the ring of ids);
    /// returns how many moved.
    pub(crate) fn reassign(&mut self, from: u32, alive: &[u32]) -> Result<u32, NodeError> {
        let Some(pe) = &mut self.pending else {
            return Ok(0);
        };
        let orphans: Vec<u64> = pe
            .unfinished()
            .filter(|(_, a)| *a == from)
            .map(|(job, _)| job)
            .collect();
        let others: Vec<u32> = alive.iter().copied().filter(|a| *a != from).collect();
        let to = others
            .iter()
            .copied()
            .find(|a| *a > from)
            .or_else(|| others.first().copied())
            .unwrap_or(from);
        for job in &orphans {
            pe.assigned.insert(*job, to);
            pe.reassigned += 1;
            publish(&self.sink, pe, *job, to)?;
        }
        Ok(orphans.len() as u32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::RefCell;

    /// Every job published, in order.
    #[derive(Default)]
    struct Sent(RefCell<Vec<(JobHeader, Vec<f32>)>>);

    impl JobSink for &Sent {
        fn send(&self, header: JobHeader, payload: &[f32]) -> Result<(), NodeError> {
            self.0.borrow_mut().push((header, payload.to_vec()));
            Ok(())
        }
    }

    impl Sent {
        /// (job, actor) of what was sent since the last call.
        fn take(&self) -> Vec<(u64, u32)> {
            self.0
                .borrow_mut()
                .drain(..)
                .map(|(h, _)| (h.job, h.actor))
                .collect()
        }
    }

    fn opening(cases: usize) -> Opening {
        Opening {
            purpose: Purpose::Candidates,
            kind: CheckpointKind::Judge,
            version: 3,
            round: 2,
            cases: (0..cases)
                .map(|k| JobCase {
                    id: format!("r2-p0-k{k}"),
                    payload: vec![k as f32; 2 * JOB_FRAME],
                    frames: 2,
                    fps: 50.0,
                    executor: None,
                })
                .collect(),
        }
    }

    fn answer(job: u64, actor: u32) -> ExecResult {
        ExecResult {
            job,
            actor,
            ..Default::default()
        }
    }

    #[test]
    fn jobs_are_dealt_in_turn_and_carry_their_tracker_and_case() {
        let sent = Sent::default();
        let mut jobs = Jobs::new(&sent);
        jobs.open(opening(5), &[0, 1, 4]).unwrap();
        assert!(!jobs.is_free());
        {
            let all = sent.0.borrow();
            let to: Vec<(u64, u32)> = all.iter().map(|(h, _)| (h.job, h.actor)).collect();
            assert_eq!(to, [(1, 0), (2, 1), (3, 4), (4, 0), (5, 1)]);
            let (h, payload) = &all[2];
            assert_eq!(
                (h.tracker_version, h.tracker_kind, h.round, h.frames, h.fps),
                (
                    gentrack_proto::TrackerVersion(3),
                    CheckpointKind::Judge.code(),
                    gentrack_proto::Round(2),
                    2,
                    50.0
                )
            );
            assert_eq!(h.case.as_str(), "r2-p0-k2");
            assert_eq!(payload, &vec![2.0; 2 * JOB_FRAME]);
        }
        sent.take();
        // Ids go on counting over the run's sets.
        jobs.record((1..=5).map(|j| answer(j, 0)));
        assert!(jobs.take_finished().is_some());
        jobs.open(opening(1), &[1]).unwrap();
        assert_eq!(sent.take(), [(6, 1)]);
    }

    #[test]
    fn a_case_that_names_its_executor_runs_on_it() {
        let sent = Sent::default();
        let mut jobs = Jobs::new(&sent);
        let mut o = opening(2);
        o.kind = CheckpointKind::Tracker;
        o.cases[1].executor = Some((CheckpointKind::Judge, 1));
        jobs.open(o, &[0]).unwrap();
        let trackers: Vec<_> = sent
            .0
            .borrow()
            .iter()
            .map(|(h, _)| (h.tracker_kind, h.tracker_version.0))
            .collect();
        assert_eq!(
            trackers,
            [
                (CheckpointKind::Tracker.code(), 3),
                (CheckpointKind::Judge.code(), 1)
            ]
        );
    }

    #[test]
    fn a_set_finishes_when_every_job_answered_and_only_its_own_answers_count() {
        let sent = Sent::default();
        let mut jobs = Jobs::new(&sent);
        assert!(jobs.take_finished().is_none());
        jobs.open(opening(3), &[0, 1]).unwrap();
        jobs.record([answer(1, 0), answer(1, 0), answer(99, 1)]);
        assert!(jobs.take_finished().is_none());
        jobs.record([answer(2, 1), answer(3, 0)]);
        let done = jobs.take_finished().expect("every job answered");
        assert_eq!(done.results.keys().copied().collect::<Vec<_>>(), [1, 2, 3]);
        assert!(jobs.is_free());
        assert!(jobs.open(opening(1), &[]).is_err());
    }

    #[test]
    fn unfinished_jobs_are_sent_again_and_a_dead_actors_go_round_the_ring() {
        let sent = Sent::default();
        let mut jobs = Jobs::new(&sent);
        jobs.open(opening(6), &[0, 1, 2]).unwrap();
        sent.take();
        jobs.record([answer(1, 0), answer(5, 1)]);
        jobs.resend(Duration::from_secs(3600)).unwrap();
        assert!(sent.take().is_empty(), "not due yet");
        jobs.resend(Duration::ZERO).unwrap();
        let mut again = sent.take();
        again.sort_unstable();
        assert_eq!(again, [(2, 1), (3, 2), (4, 0), (6, 2)]);

        // Actor 2 dies: its unfinished jobs go to the next id after it, round to 0.
        assert_eq!(jobs.reassign(2, &[0, 1]).unwrap(), 2);
        assert_eq!(sent.take(), [(3, 0), (6, 0)]);
        // Actor 0 dies: its unfinished jobs (4, and 3 and 6 it was given) go to 1; job 1 is done.
        assert_eq!(jobs.reassign(0, &[1]).unwrap(), 3);
        assert_eq!(sent.take(), [(3, 1), (4, 1), (6, 1)]);
        assert_eq!(jobs.reassign(0, &[1]).unwrap(), 0);
        jobs.record([2, 3, 4, 6].map(|j| answer(j, 1)));
        let done = jobs.take_finished().unwrap();
        assert_eq!(done.reassigned, 5);
    }
}
