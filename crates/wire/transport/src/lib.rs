//! How the service set's messages move.
//!
//! - [`Ports`]: one iceoryx2 node per process and the set's services opened the one way every
//!   process opens them (the same limits, the protocol attribute required), so processes start in
//!   any order and a process of another revision is refused at connect.
//! - [`checkpoint`]: versioned checkpoint files, written atomically with their SHA-256, and
//!   announcements a loader verifies before it trusts the file.
//! - [`liveness`]: which of a set's nodes died, and the clean-up of what they left in shared memory.
//!
//! ```
//! use gentrack_proto::{Heartbeat, SetName};
//! let set = SetName::new(&format!("doc-{}", std::process::id())).unwrap();
//! let ports = gentrack_transport::Ports::new(&set, gentrack_proto::Role::Monitor, 0).unwrap();
//! let publisher = ports.heartbeat_publisher().unwrap();
//! let subscriber = ports.heartbeat_subscriber().unwrap();
//! publisher.send_copy(Heartbeat { id: 7, ..Default::default() }).unwrap();
//! assert_eq!(subscriber.receive().unwrap().unwrap().id, 7);
//! ```

pub mod checkpoint;
pub mod liveness;

use std::fmt::Debug;

use gentrack_proto::{
    BatchHeader, Checkpoint, Evaluation, Event, ExecResult, GeneratorStatus, Heartbeat, JobHeader,
    LearnerStatus, MAX_ACTORS, PROTOCOL_ATTRIBUTE, PROTOCOL_VERSION, Progress, ProtoError, Role,
    Service, SetName,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};

pub use checkpoint::{CheckpointError, CheckpointStore};

pub type Ipc = ipc::Service;
pub type Pub<T> = Publisher<Ipc, T, ()>;
pub type Sub<T> = Subscriber<Ipc, T, ()>;
pub type SlicePub<H> = Publisher<Ipc, [f32], H>;
pub type SliceSub<H> = Subscriber<Ipc, [f32], H>;

/// Batches an actor may have sent and the learner not yet consumed; also each actor-to-learner
/// queue's length, so a queue never overflows while the window holds.
pub const TRANSITION_WINDOW: usize = 4;
/// Nodes a service admits: every actor plus the coordinator, learners, monitors and spares.
const MAX_NODES: usize = MAX_ACTORS + 16;
/// Queue length of the small periodic messages, per publisher-subscriber connection.
const STATUS_QUEUE: usize = 64;

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error(transparent)]
    Proto(#[from] ProtoError),
    #[error("{what}: {reason}")]
    Port { what: String, reason: String },
}

pub(crate) fn port_error(what: impl Into<String>, e: impl Debug) -> TransportError {
    TransportError::Port {
        what: what.into(),
        reason: format!("{e:?}"),
    }
}

/// A process's node and its way into the set's services.
#[derive(Debug)]
pub struct Ports {
    pub set: SetName,
    pub node: Node<Ipc>,
}

impl Ports {
    /// Creates this process's node, named after its role and id (how the coordinator tells which
    /// process a dead node was). iceoryx2's own logging is turned down to errors: the set reports
    /// through its own messages.
    pub fn new(set: &SetName, role: Role, id: u32) -> Result<Ports, TransportError> {
        set_log_level(LogLevel::Error);
        let name = set.node(role, id);
        let node_name: NodeName = name
            .as_str()
            .try_into()
            .map_err(|e| port_error(format!("node `{name}`"), e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            // The processes handle SIGINT/SIGTERM themselves (a clean shutdown over `events`).
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| port_error(format!("node `{name}`"), e))?;
        Ok(Ports {
            set: set.clone(),
            node,
        })
    }

    fn name(&self, service: Service) -> Result<ServiceName, TransportError> {
        let name = self.set.service(service);
        name.as_str()
            .try_into()
            .map_err(|e| port_error(format!("service `{name}`"), e))
    }

    fn verifier() -> AttributeVerifier {
        let key: AttributeKey = PROTOCOL_ATTRIBUTE.try_into().expect("a valid key");
        let value: AttributeValue = PROTOCOL_VERSION
            .to_string()
            .as_str()
            .try_into()
            .expect("a valid value");
        AttributeVerifier::new()
            .require(&key, &value)
            .expect("one attribute fits")
    }

    fn open_error(&self, service: Service, e: impl Debug) -> TransportError {
        let text = format!("{e:?}");
        if text.contains("Attribute") {
            TransportError::Proto(ProtoError::Protocol {
                service: self.set.service(service),
            })
        } else {
            port_error(format!("service `{}`", self.set.service(service)), text)
        }
    }

    fn fixed<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        service: Service,
        queue: usize,
        subscribers: usize,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>,
        TransportError,
    > {
        self.node
            .service_builder(&self.name(service)?)
            .publish_subscribe::<T>()
            .max_publishers(MAX_NODES)
            .max_subscribers(subscribers)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(queue)
            .subscriber_max_borrowed_samples(4)
            .history_size(0)
            .open_or_create_with_attributes(&Self::verifier())
            .map_err(|e| self.open_error(service, e))
    }

    fn slice<H: Debug + ZeroCopySend + Default + Copy + 'static>(
        &self,
        service: Service,
        queue: usize,
        subscribers: usize,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [f32], H>,
        TransportError,
    > {
        self.node
            .service_builder(&self.name(service)?)
            .publish_subscribe::<[f32]>()
            .user_header::<H>()
            .max_publishers(MAX_NODES)
            .max_subscribers(subscribers)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(queue)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .open_or_create_with_attributes(&Self::verifier())
            .map_err(|e| self.open_error(service, e))
    }

    /// Transition batches of at most `max_len` numbers ([`gentrack_proto::TransitionLayout::len`]).
    /// Only learners subscribe, so the shared memory an actor reserves stays a few batches.
    pub fn transition_publisher(
        &self,
        max_len: usize,
    ) -> Result<SlicePub<BatchHeader>, TransportError> {
        let s = Service::Transitions;
        self.slice::<BatchHeader>(s, TRANSITION_WINDOW, 2)?
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            // The window keeps the queue from filling; if a learner stalls anyway, wait for it.
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .create()
            .map_err(|e| self.open_error(s, e))
    }

    pub fn transition_subscriber(&self) -> Result<SliceSub<BatchHeader>, TransportError> {
        let s = Service::Transitions;
        self.slice::<BatchHeader>(s, TRANSITION_WINDOW, 2)?
            .subscriber_builder()
            .buffer_size(TRANSITION_WINDOW)
            .create()
            .map_err(|e| self.open_error(s, e))
    }

    /// Execution jobs; each actor subscribes and runs the ones assigned to it.
    pub fn job_publisher(&self, max_len: usize) -> Result<SlicePub<JobHeader>, TransportError> {
        let s = Service::Jobs;
        self.slice::<JobHeader>(s, STATUS_QUEUE, MAX_NODES)?
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .create()
            .map_err(|e| self.open_error(s, e))
    }

    pub fn job_subscriber(&self) -> Result<SliceSub<JobHeader>, TransportError> {
        let s = Service::Jobs;
        self.slice::<JobHeader>(s, STATUS_QUEUE, MAX_NODES)?
            .subscriber_builder()
            .create()
            .map_err(|e| self.open_error(s, e))
    }
}

macro_rules! fixed_ports {
    ($($service:ident, $ty:ty, $publisher:ident, $subscriber:ident, $queue:expr, $doc:literal;)*) => {
        impl Ports {
            $(
                #[doc = $doc]
                pub fn $publisher(&self) -> Result<Pub<$ty>, TransportError> {
                    self.fixed::<$ty>(Service::$service, $queue, MAX_NODES)?
                        .publisher_builder()
                        .max_loaned_samples(2)
                        .backpressure_strategy(BackpressureStrategy::DiscardData)
                        .create()
                        .map_err(|e| self.open_error(Service::$service, e))
                }

                #[doc = $doc]
                pub fn $subscriber(&self) -> Result<Sub<$ty>, TransportError> {
                    self.fixed::<$ty>(Service::$service, $queue, MAX_NODES)?
                        .subscriber_builder()
                        .create()
                        .map_err(|e| self.open_error(Service::$service, e))
                }
            )*
        }
    };
}

// Status messages are re-sent periodically, so a full queue may drop one (DiscardData); results
// are not: their queue holds every job a round can have in flight and the coordinator drains it
// each cycle.
fixed_ports! {
    Results, ExecResult, result_publisher, result_subscriber, 1024, "Execution results.";
    Checkpoints, Checkpoint, checkpoint_publisher, checkpoint_subscriber, STATUS_QUEUE, "Checkpoint announcements (re-sent periodically: late joiners catch up).";
    Events, Event, event_publisher, event_subscriber, STATUS_QUEUE, "Round, phase and shutdown events.";
    Heartbeats, Heartbeat, heartbeat_publisher, heartbeat_subscriber, 256, "Every node's heartbeat.";
    Learner, LearnerStatus, learner_publisher, learner_subscriber, STATUS_QUEUE, "The tracker-learner's status and per-actor consumption.";
    Evaluations, Evaluation, evaluation_publisher, evaluation_subscriber, STATUS_QUEUE, "Finished frozen evaluations.";
    Progress, Progress, progress_publisher, progress_subscriber, STATUS_QUEUE, "The coordinator's round, phase and phase progress.";
    Generator, GeneratorStatus, generator_status_publisher, generator_status_subscriber, STATUS_QUEUE, "The generator-learner's last finished round.";
}

/// Drains a subscriber, keeping the newest message (status messages supersede each other).
pub fn latest<T: Debug + ZeroCopySend + Copy>(sub: &Sub<T>) -> Result<Option<T>, TransportError> {
    let mut last = None;
    while let Some(sample) = sub.receive().map_err(|e| port_error("receive", e))? {
        last = Some(*sample.payload());
    }
    Ok(last)
}

/// Whether the coordinator has announced shutdown since the last call (drains the events).
pub fn shutdown_requested(events: &Sub<Event>) -> Result<bool, TransportError> {
    Ok(drain(events)?
        .iter()
        .any(|e| e.event_kind() == Some(gentrack_proto::EventKind::Shutdown)))
}

/// Every message waiting on a subscriber, oldest first.
pub fn drain<T: Debug + ZeroCopySend + Copy>(sub: &Sub<T>) -> Result<Vec<T>, TransportError> {
    let mut all = Vec::new();
    while let Some(sample) = sub.receive().map_err(|e| port_error("receive", e))? {
        all.push(*sample.payload());
    }
    Ok(all)
}

#[cfg(test)]
mod tests;
