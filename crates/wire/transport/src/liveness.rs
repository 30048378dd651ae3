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
