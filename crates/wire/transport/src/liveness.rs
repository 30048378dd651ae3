//! Which of a set's processes died, from iceoryx2's node registry: a node whose process is gone
//! shows as dead, and removing its stale resources frees its ports and shared memory and
//! disconnects it from every service (so publishers stop waiting for its queues).

use gentrack_proto::{Role, SetName};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use crate::{Ipc, TransportError, port_error};

/// A node of the set, alive or dead.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeEntry {
    pub role: Role,
    pub id: u32,
    pub alive: bool,
}

/// Every node of `set` iceoryx2 knows of.
pub fn nodes(set: &SetName) -> Result<Vec<NodeEntry>, TransportError> {
    set_log_level(LogLevel::Error);
    let mut out = Vec::new();
    Node::<Ipc>::list(Config::global_config(), |state| {
        let (name, alive) = match &state {
            NodeState::Alive(view) => (
                view.details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_owned()),
                true,
            ),
            NodeState::Dead(view) => (
                view.details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_owned()),
                false,
            ),
            _ => (None, false),
        };
        if let Some((role, id)) = name.as_deref().and_then(|n| set.parse_node(n)) {
            out.push(NodeEntry { role, id, alive });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| port_error("listing nodes", e))?;
    Ok(out)
}

/// The names of `set`'s services that still exist (each holds shared memory while it does): a
/// set whose processes all ended, alive or cleaned up, has none.
pub fn services(set: &SetName) -> Result<Vec<String>, TransportError> {
    use iceoryx2::service::Service as _;
    set_log_level(LogLevel::Error);
    let prefix = set.service_prefix();
    let mut out = Vec::new();
    Ipc::list(Config::global_config(), |service| {
        let name = service.static_details.name().as_str();
        if name.starts_with(&prefix) {
            out.push(name.to_owned());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| port_error("listing services", e))?;
    Ok(out)
}

/// Removes what the set's dead nodes left behind; returns who they were.
pub fn clean_dead(set: &SetName) -> Result<Vec<NodeEntry>, TransportError> {
    set_log_level(LogLevel::Error);
    let mut dead = Vec::new();
    Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let name = view
                .details()
                .as_ref()
                .map(|d| d.name().as_str().to_owned());
            if let Some((role, id)) = name.as_deref().and_then(|n| set.parse_node(n)) {
                // Another process may be cleaning it at the same moment; either way it is gone.
                let _ = view.try_remove_stale_resources();
                dead.push(NodeEntry {
                    role,
                    id,
                    alive: false,
                });
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| port_error("listing nodes", e))?;
    Ok(dead)
}

/// How long a node goes on once its set's coordinator is gone, before it stops: long enough
/// for iceoryx2's registry to settle while a coordinator starts, short enough that a node
/// notices a dead coordinator within [`COORDINATOR_NOTICE`].
pub const COORDINATOR_GRACE: std::time::Duration = std::time::Duration::from_secs(2);
/// How often a [`CoordinatorWatch`] lists the set's nodes.
const WATCH_EVERY: std::time::Duration = std::time::Duration::from_secs(1);
/// The longest a node of the set runs on after its coordinator died: a listing interval and
/// the grace.
pub const COORDINATOR_NOTICE: std::time::Duration = std::time::Duration::from_secs(5);
const _: () = assert!(
    WATCH_EVERY.as_secs() + COORDINATOR_GRACE.as_secs() < COORDINATOR_NOTICE.as_secs(),
    "a dead coordinator must be noticed within COORDINATOR_NOTICE"
);

/// Whether the set's coordinator still runs, as another node of the set sees it.
///
/// A node whose coordinator died (SIGKILL, a crash: its node shows dead, or its entry is gone)
/// must not train on headless, reparented to init: every node of the set keeps one of these and
/// stops cleanly once [`gone`](CoordinatorWatch::gone) says so, its last work sealed, so a later
/// launch of the same config resumes the run. A node that has never seen a coordinator (a test
/// driving it alone, or the actors of a joined host, whose coordinator is on the hub) never
/// stops for this.
#[derive(Debug)]
pub struct CoordinatorWatch {
    set: SetName,
    checked: Option<std::time::Instant>,
    seen: bool,
    missing_since: Option<std::time::Instant>,
}

impl CoordinatorWatch {
    pub fn new(set: &SetName) -> CoordinatorWatch {
        CoordinatorWatch {
            set: set.clone(),
            checked: None,
            seen: false,
            missing_since: None,
        }
    }

    /// Whether the coordinator has been gone for [`COORDINATOR_GRACE`]; lists the set's nodes
    /// at most once a second, so it may be called on every pass of a node's loop. When it says
    /// so it has removed what the dead coordinator left in shared memory, so the set's services
    /// go with the last node that stops.
    pub fn gone(&mut self) -> Result<bool, TransportError> {
        if self.checked.is_some_and(|t| t.elapsed() < WATCH_EVERY) {
            return Ok(false);
        }
        self.checked = Some(std::time::Instant::now());
        let alive = nodes(&self.set)?
            .iter()
            .any(|n| n.role == Role::Coordinator && n.alive);
        let gone = self.heard(alive, std::time::Instant::now());
        if gone {
            clean_dead(&self.set)?;
        }
        Ok(gone)
    }

    /// The watch's rule, on one listing at `now`.
    fn heard(&mut self, alive: bool, now: std::time::Instant) -> bool {
        if alive {
            self.seen = true;
            self.missing_since = None;
            return false;
        }
        if !self.seen {
            return false;
        }
        let since = *self.missing_since.get_or_insert(now);
        now.duration_since(since) >= COORDINATOR_GRACE
    }
}

#[cfg(test)]
mod watch_tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn a_watch_stops_only_for_a_coordinator_it_saw_and_lost_for_the_grace() {
        let set = SetName::new("watch-rule").unwrap();
        let t0 = Instant::now();
        let mut w = CoordinatorWatch::new(&set);
        // Never seen: a node run alone goes on.
        assert!(!w.heard(false, t0));
        assert!(!w.heard(false, t0 + Duration::from_secs(60)));
        assert!(!w.heard(true, t0) && w.seen);
        // Gone, then back within the grace: nothing happened.
        assert!(!w.heard(false, t0 + Duration::from_secs(1)));
        assert!(!w.heard(true, t0 + Duration::from_secs(2)));
        // Gone for the grace.
        assert!(!w.heard(false, t0 + Duration::from_secs(3)));
        assert!(w.heard(false, t0 + Duration::from_secs(3) + COORDINATOR_GRACE));
    }
}
