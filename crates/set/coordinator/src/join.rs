//! Actors on another host joining a running set (`gentrack join`): this host's spoke bridge
//! connects to the hub bridge that the set's coordinator started (`[bridge] listen`), and the
//! actors here train and run jobs for that set as if they were local to it.
//!
//! The joiner supervises what it started: a failed actor is cleaned up and restarted (up to
//! `actors.max_restarts`); the bridge ending after the set's shutdown has crossed ends the
//! join; SIGINT/SIGTERM here stops this host's processes only (a shutdown event on this host's
//! shared memory), and the hub's coordinator reassigns their jobs once their heartbeats stop.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gentrack_proto::{Event, EventKind, PROTOCOL_VERSION, Phase, Role, SetName};
use gentrack_transport::{Ports, liveness};

use gentrack_node::{NodeError, SetConfig};

use crate::{Exit, Supervisor};

/// What to join with.
#[derive(Debug, Clone)]
pub struct JoinSpec {
    /// The hub bridge's endpoint (`tcp/<host>:<port>`).
    pub hub: String,
    /// The id of this host's first actor: ids must not collide with the hub's actors (which are
    /// `0..N`) or another host's.
    pub first_id: u32,
    pub actors: usize,
    /// The set's name at the hub (default: this config's `set.name`).
    pub link_set: Option<String>,
}

impl JoinSpec {
    /// Checks the spec against the set's limits; returns the set's name on the link.
    pub fn check(&self, config: &SetConfig) -> Result<SetName, NodeError> {
        gentrack_proto::check_endpoint(&self.hub)?;
        let end = self.first_id as usize + self.actors;
        if self.actors == 0 || end > gentrack_proto::MAX_ACTORS {
            return Err(NodeError::Supervision(format!(
                "actors {}..{end}: a set holds ids 0..{}, and at least one actor joins",
                self.first_id,
                gentrack_proto::MAX_ACTORS
            )));
        }
        Ok(SetName::new(
            self.link_set.as_deref().unwrap_or(&config.set.name),
        )?)
    }

    /// The bridge's arguments after `--config`, `--id` and `--incarnation`.
    pub fn bridge_args(&self, link_set: &SetName) -> Vec<String> {
        vec![
            "--connect".into(),
            self.hub.clone(),
            "--link-set".into(),
            link_set.as_str().into(),
        ]
    }
}

/// What a join did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct JoinSummary {
    pub actors: Vec<u32>,
    pub actor_restarts: HashMap<u32, u32>,
    pub bridge_restarts: u32,
    pub dead_nodes_cleaned: usize,
    pub wall_s: f64,
    pub stopped_by: Option<gentrack_records::StopReason>,
}

/// Runs this host's part of the set until the set shuts down or `stop` is set. `sup` must start
/// the bridge with [`JoinSpec::bridge_args`].
pub fn run(
    config: &SetConfig,
    spec: &JoinSpec,
    sup: &mut dyn Supervisor,
    stop: &Arc<AtomicBool>,
) -> Result<JoinSummary, NodeError> {
    spec.check(config)?;
    let started = Instant::now();
    let set = config.set_name();
    let mut summary = JoinSummary {
        dead_nodes_cleaned: liveness::clean_dead(&set)?.len(),
        ..Default::default()
    };
    std::fs::create_dir_all(&config.set.run_dir).map_err(gentrack_node::io(&config.set.run_dir))?;
    // This host's stand-in for the coordinator: only to tell its own processes to stop.
    let ports = Ports::new(&set, Role::Coordinator, spec.first_id)?;
    let events = ports.event_publisher()?;
    sup.start(Role::Bridge, spec.first_id, 0)?;
    let ids: Vec<u32> = (spec.first_id..spec.first_id + spec.actors as u32).collect();
    for id in &ids {
        sup.start(Role::Actor, *id, 0)?;
    }
    summary.actors = ids.clone();
    let stopped_by = loop {
        if stop.load(Ordering::Relaxed) {
            for sequence in 1..=3 {
                events
                    .send_copy(Event {
                        protocol: PROTOCOL_VERSION,
                        kind: EventKind::Shutdown.code(),
                        round: gentrack_proto::Round(0),
                        phase: Phase::Done.code(),
                        value: 0,
                        sequence,
                    })
                    .map_err(|e| NodeError::Supervision(format!("shutdown event: {e:?}")))?;
            }
            break gentrack_records::StopReason::Signal;
        }
        let mut bridge_done = false;
        for (role, id, exit) in sup.exited() {
            match (role, exit) {
                (Role::Bridge, Exit::Clean) => bridge_done = true,
                (Role::Bridge, Exit::Failed) => {
                    if summary.bridge_restarts as usize >= config.actors.max_restarts {
                        return Err(NodeError::Supervision(format!(
                            "the bridge to {} failed {} times; see its log",
                            spec.hub, summary.bridge_restarts
                        )));
                    }
                    summary.bridge_restarts += 1;
                    summary.dead_nodes_cleaned += liveness::clean_dead(&set)?.len();
                    sup.start(Role::Bridge, spec.first_id, summary.bridge_restarts)?;
                }
                (Role::Actor, Exit::Failed) => {
                    let n = summary.actor_restarts.entry(id).or_insert(0);
                    if (*n as usize) < config.actors.max_restarts {
                        *n += 1;
                        eprintln!("join: actor {id} failed; cleaning and restarting it");
                        summary.dead_nodes_cleaned += liveness::clean_dead(&set)?.len();
                        sup.start(Role::Actor, id, *n)?;
                    } else {
                        eprintln!("join: actor {id} exceeded its restarts; leaving it down");
                    }
                }
                _ => {}
            }
        }
        if bridge_done {
            break gentrack_records::StopReason::SetShutdown;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    sup.stop_all(Duration::from_secs(20));
    summary.dead_nodes_cleaned += liveness::clean_dead(&set)?.len();
    summary.wall_s = started.elapsed().as_secs_f64();
    summary.stopped_by = Some(stopped_by);
    Ok(summary)
}
