//! The coordinator's supervision as a state machine that does no I/O: told who ended (the
//! supervisor's exits, iceoryx2's dead nodes, remote actors' heartbeats and their silence), it
//! says what to do ([`Action`]: clean shared memory, start a process again, hand an actor's jobs
//! to others, stop the set), counts it in the run's summary and keeps which actors can take jobs.
//! The coordinator's loop carries the actions out.
//!
//! The rules: a dead actor is cleaned up and restarted up to `actors.max_restarts` times, then
//! left down, and its unfinished jobs go to the live actors; a remote actor (another host's, ids
//! after the local ones) silent for [`REMOTE_SILENCE`] counts as dead until heard again (its host
//! restarts it), and its jobs go to the local actors; a dead tracker-learner is restarted
//! (`on_learner_exit = "resume"`, within the restart limit) or stops the set; a failed
//! generator-learner is restarted within the limit, else stops the set; the hub bridge is
//! restarted within the limit. With no actor left the set stops.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use gentrack_node::config::OnLearnerExit;
use gentrack_proto::Role;
use gentrack_records::{RunSummary, StopReason};

use crate::Exit;

/// A remote actor whose heartbeats (4 Hz) stop for this long is taken for dead.
pub const REMOTE_SILENCE: Duration = Duration::from_secs(3);

/// What the coordinator does for its supervision, in order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Action {
    /// Remove what dead nodes left in shared memory (and count them).
    CleanDead,
    /// Start a process (again): `incarnation` counts its restarts.
    Start {
        role: Role,
        id: u32,
        incarnation: u32,
    },
    /// Hand the unfinished jobs of actor `from` to `to`.
    Reassign { from: u32, to: Vec<u32> },
    /// Stop the set.
    Stop(StopReason),
}

/// The restart limits and the learner's rule, from the set's config.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Limits {
    pub max_restarts: u32,
    pub on_learner_exit: OnLearnerExit,
}

/// Who is alive, and how often each was restarted.
#[derive(Debug)]
pub(crate) struct Supervision {
    limits: Limits,
    /// Local actors by id: whether each is up (or being restarted).
    live: Vec<bool>,
    /// Local actors' incarnations (restarts so far).
    incarnation: BTreeMap<u32, u32>,
    /// Remote actors by id: when each was last heard, and whether it counts as alive.
    remote: BTreeMap<u32, (Instant, bool)>,
}

impl Supervision {
    pub(crate) fn new(limits: Limits, local_actors: usize) -> Supervision {
        Supervision {
            limits,
            live: vec![true; local_actors],
            incarnation: BTreeMap::new(),
            remote: BTreeMap::new(),
        }
    }

    /// What the set starts with: the tracker-learner, the local actors, then the hub bridge and
    /// the generator-learner where the set has them.
    pub(crate) fn launch(&self, bridge: bool, generator: bool) -> Vec<Action> {
        let start = |role, id| Action::Start {
            role,
            id,
            incarnation: 0,
        };
        let mut out = vec![start(Role::TrackerLearner, 0)];
        out.extend((0..self.live.len() as u32).map(|id| start(Role::Actor, id)));
        if bridge {
            out.push(start(Role::Bridge, 0));
        }
        if generator {
            out.push(start(Role::GeneratorLearner, 0));
        }
        out
    }

    /// The actors jobs may go to: the live local ones, then the remote ones heard from lately.
    pub(crate) fn assignable(&self) -> Vec<u32> {
        let local = self.live_local();
        let remote = self
            .remote
            .iter()
            .filter(|(_, (_, alive))| *alive)
            .map(|(id, _)| *id);
        local.chain(remote).collect()
    }

    fn live_local(&self) -> impl Iterator<Item = u32> + '_ {
        self.live
            .iter()
            .enumerate()
            .filter(|(_, l)| **l)
            .map(|(id, _)| id as u32)
    }

    /// Whether no local actor is left up.
    pub(crate) fn every_actor_down(&self) -> bool {
        !self.live.iter().any(|l| *l)
    }

    /// The processes the supervisor saw end. The other roles come first: when one of them stops
    /// the set, the actors that ended with it are not restarted.
    pub(crate) fn exited(
        &mut self,
        exits: &[(Role, u32, Exit)],
        summary: &mut RunSummary,
    ) -> Vec<Action> {
        let mut out = Vec::new();
        let max = self.limits.max_restarts;
        for &(role, _, exit) in exits {
            match role {
                Role::TrackerLearner => {
                    eprintln!("coordinator: the tracker-learner ended ({exit:?})");
                    out.push(Action::CleanDead);
                    if self.limits.on_learner_exit == OnLearnerExit::Resume
                        && summary.learner_restarts < max
                    {
                        summary.learner_restarts += 1;
                        out.push(Action::Start {
                            role,
                            id: 0,
                            incarnation: summary.learner_restarts,
                        });
                    } else {
                        out.push(Action::Stop(StopReason::LearnerExit));
                    }
                }
                Role::GeneratorLearner if exit == Exit::Failed => {
                    eprintln!(
                        "coordinator: the generator-learner failed; it resumes from its last round"
                    );
                    if summary.generator_restarts >= max {
                        out.push(Action::Stop(StopReason::GeneratorLearnerExit));
                    } else {
                        summary.generator_restarts += 1;
                        out.push(Action::CleanDead);
                        out.push(Action::Start {
                            role,
                            id: 0,
                            incarnation: summary.generator_restarts,
                        });
                    }
                }
                Role::Bridge => {
                    eprintln!("coordinator: the hub bridge ended ({exit:?})");
                    if summary.bridge_restarts < max {
                        summary.bridge_restarts += 1;
                        out.push(Action::Start {
                            role,
                            id: 0,
                            incarnation: summary.bridge_restarts,
                        });
                    }
                }
                _ => {}
            }
        }
        if out.iter().any(|a| matches!(a, Action::Stop(_))) {
            return out;
        }
        for &(role, id, exit) in exits {
            if role == Role::Actor {
                out.extend(self.actor_died(id, exit, summary));
            }
        }
        out
    }

    /// The nodes iceoryx2 listed as dead (their resources already cleaned): a live local actor
    /// among them died without its supervisor noticing (another host's view of it, or a process
    /// not reaped yet).
    pub(crate) fn dead_nodes(
        &mut self,
        nodes: &[(Role, u32)],
        summary: &mut RunSummary,
    ) -> Vec<Action> {
        summary.dead_nodes_cleaned += nodes.len();
        let mut out = Vec::new();
        for &(role, id) in nodes {
            if role == Role::Actor && self.live.get(id as usize) == Some(&true) {
                out.extend(self.actor_died(id, Exit::Failed, summary));
            }
        }
        out
    }

    fn actor_died(&mut self, id: u32, exit: Exit, summary: &mut RunSummary) -> Vec<Action> {
        // A remote id, or an actor already left down: nothing to restart here.
        if self.live.get(id as usize) != Some(&true) {
            return Vec::new();
        }
        eprintln!("coordinator: actor {id} ended ({exit:?}); cleaning and restarting it");
        let mut out = vec![Action::CleanDead];
        let n = self.incarnation.entry(id).or_insert(0);
        *n += 1;
        *summary.actor_restarts.entry(id).or_insert(0) += 1;
        if *n > self.limits.max_restarts {
            self.live[id as usize] = false;
            eprintln!(
                "coordinator: actor {id} exceeded {} restarts; leaving it down",
                self.limits.max_restarts
            );
        } else {
            out.push(Action::Start {
                role: Role::Actor,
                id,
                incarnation: *n,
            });
        }
        out.push(Action::Reassign {
            from: id,
            to: self.assignable(),
        });
        out
    }

    /// An actor's heartbeat: a remote one (id past the local actors) counts as alive again.
    pub(crate) fn heard(&mut self, id: u32, now: Instant, summary: &mut RunSummary) {
        if (id as usize) < self.live.len() || id as usize >= gentrack_proto::MAX_ACTORS {
            return;
        }
        if summary.remote_actors.insert(id) {
            eprintln!("coordinator: remote actor {id} joined");
        }
        self.remote.insert(id, (now, true));
    }

    /// Remote actors silent for [`REMOTE_SILENCE`] by `now`: their jobs go to the local actors
    /// (the other hosts may be failing alike).
    pub(crate) fn silent_remotes(&mut self, now: Instant) -> Vec<Action> {
        let local: Vec<u32> = self.live_local().collect();
        let mut out = Vec::new();
        for (id, (seen, alive)) in self.remote.iter_mut() {
            if *alive && now.saturating_duration_since(*seen) > REMOTE_SILENCE {
                *alive = false;
                eprintln!(
                    "coordinator: remote actor {id} silent for {REMOTE_SILENCE:?}; its jobs go to others"
                );
                out.push(Action::Reassign {
                    from: *id,
                    to: local.clone(),
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_actors(max_restarts: u32, on_learner_exit: OnLearnerExit) -> Supervision {
        Supervision::new(
            Limits {
                max_restarts,
                on_learner_exit,
            },
            2,
        )
    }

    fn starts(actions: &[Action]) -> Vec<(Role, u32, u32)> {
        actions
            .iter()
            .filter_map(|a| match a {
                Action::Start {
                    role,
                    id,
                    incarnation,
                } => Some((*role, *id, *incarnation)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_set_starts_its_learner_actors_bridge_and_generator_learner() {
        let s = two_actors(1, OnLearnerExit::Resume);
        assert_eq!(
            starts(&s.launch(true, true)),
            [
                (Role::TrackerLearner, 0, 0),
                (Role::Actor, 0, 0),
                (Role::Actor, 1, 0),
                (Role::Bridge, 0, 0),
                (Role::GeneratorLearner, 0, 0)
            ]
        );
        assert_eq!(starts(&s.launch(false, false)).len(), 3);
        assert_eq!(s.assignable(), [0, 1]);
    }

    #[test]
    fn a_dead_actor_is_cleaned_restarted_then_left_down_and_its_jobs_go_to_the_others() {
        let mut s = two_actors(1, OnLearnerExit::Resume);
        let mut summary = RunSummary::default();
        let first = s.exited(&[(Role::Actor, 1, Exit::Failed)], &mut summary);
        assert_eq!(
            first,
            [
                Action::CleanDead,
                Action::Start {
                    role: Role::Actor,
                    id: 1,
                    incarnation: 1
                },
                Action::Reassign {
                    from: 1,
                    to: vec![0, 1]
                }
            ]
        );
        // The registry sees the same actor dead again: past the limit it stays down.
        let second = s.dead_nodes(&[(Role::Actor, 1)], &mut summary);
        assert_eq!(
            second,
            [
                Action::CleanDead,
                Action::Reassign {
                    from: 1,
                    to: vec![0]
                }
            ]
        );
        assert_eq!(summary.actor_restarts[&1], 2);
        assert_eq!(summary.dead_nodes_cleaned, 1);
        // Once down, it is not restarted again, and the set runs on with actor 0.
        assert!(
            s.exited(&[(Role::Actor, 1, Exit::Failed)], &mut summary)
                .is_empty()
        );
        assert!(!s.every_actor_down());
        s.exited(&[(Role::Actor, 0, Exit::Failed)], &mut summary);
        s.exited(&[(Role::Actor, 0, Exit::Failed)], &mut summary);
        assert!(s.every_actor_down());
    }

    #[test]
    fn the_learner_resumes_within_the_limit_and_otherwise_stops_the_set_before_any_actor_restarts()
    {
        let mut s = two_actors(1, OnLearnerExit::Resume);
        let mut summary = RunSummary::default();
        let exits = [
            (Role::Actor, 0, Exit::Failed),
            (Role::TrackerLearner, 0, Exit::Failed),
        ];
        let first = s.exited(&exits, &mut summary);
        assert_eq!(
            starts(&first),
            [(Role::TrackerLearner, 0, 1), (Role::Actor, 0, 1)]
        );
        let second = s.exited(&exits[1..], &mut summary);
        assert_eq!(second.last(), Some(&Action::Stop(StopReason::LearnerExit)));
        // A learner set to stop stops the set at once, and the actor that died with it stays.
        let mut s = two_actors(5, OnLearnerExit::Stop);
        let mut summary = RunSummary::default();
        let out = s.exited(&exits, &mut summary);
        assert_eq!(
            out,
            [Action::CleanDead, Action::Stop(StopReason::LearnerExit)]
        );
        assert!(summary.actor_restarts.is_empty());
    }

    #[test]
    fn a_failed_generator_learner_and_the_bridge_restart_within_the_limit() {
        let mut s = two_actors(1, OnLearnerExit::Resume);
        let mut summary = RunSummary::default();
        let failed = [(Role::GeneratorLearner, 0, Exit::Failed)];
        assert_eq!(
            starts(&s.exited(&failed, &mut summary)),
            [(Role::GeneratorLearner, 0, 1)]
        );
        assert_eq!(
            s.exited(&failed, &mut summary),
            [Action::Stop(StopReason::GeneratorLearnerExit)]
        );
        // One that ended cleanly (after the shutdown) is not restarted.
        assert!(
            s.exited(&[(Role::GeneratorLearner, 0, Exit::Clean)], &mut summary)
                .is_empty()
        );
        let bridge = [(Role::Bridge, 0, Exit::Failed)];
        assert_eq!(
            starts(&s.exited(&bridge, &mut summary)),
            [(Role::Bridge, 0, 1)]
        );
        assert!(s.exited(&bridge, &mut summary).is_empty());
        assert_eq!(
            (summary.generator_restarts, summary.bridge_restarts),
            (1, 1)
        );
    }

    #[test]
    fn a_silent_remote_actor_loses_its_jobs_to_the_local_ones_until_heard_again() {
        let mut s = two_actors(1, OnLearnerExit::Resume);
        let mut summary = RunSummary::default();
        let t0 = Instant::now();
        s.heard(5, t0, &mut summary);
        // A local id or one past the wire's limit is no remote actor.
        s.heard(1, t0, &mut summary);
        s.heard(gentrack_proto::MAX_ACTORS as u32, t0, &mut summary);
        assert_eq!(
            summary.remote_actors.iter().copied().collect::<Vec<_>>(),
            [5]
        );
        assert_eq!(s.assignable(), [0, 1, 5]);
        assert!(s.silent_remotes(t0 + REMOTE_SILENCE / 2).is_empty());
        let late = t0 + REMOTE_SILENCE + Duration::from_millis(1);
        assert_eq!(
            s.silent_remotes(late),
            [Action::Reassign {
                from: 5,
                to: vec![0, 1]
            }]
        );
        assert!(s.silent_remotes(late).is_empty());
        assert_eq!(s.assignable(), [0, 1]);
        s.heard(5, late, &mut summary);
        assert_eq!(s.assignable(), [0, 1, 5]);
        // A dead remote node is counted as cleaned but restarted by its own host.
        assert!(s.dead_nodes(&[(Role::Actor, 5)], &mut summary).is_empty());
    }
}
