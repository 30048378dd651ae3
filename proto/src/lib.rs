//! The wire contract of the service set: every iceoryx2 service name, message type and header
//! that actors, learners, the coordinator and the monitor exchange, and the protocol version.
//!
//! Every payload is `#[repr(C)]` and [`ZeroCopySend`]: it lives in shared memory and is read in
//! place, so a process built from another revision must never open a service whose layout it
//! does not share. Two checks stand guard: iceoryx2 refuses a service whose payload type name,
//! size or alignment differ, and every service carries the attribute
//! `gentrack.protocol = PROTOCOL_VERSION`, so a stale process whose types kept their sizes but
//! changed their meaning is refused too ([`ProtoError::Protocol`]). Bump [`PROTOCOL_VERSION`] with
//! any change to the layout or meaning of this crate's types or to the transition layout.
//!
//! Fields that name an enum hold its code type ([`RoleCode`], [`KindCode`], [`EventCode`],
//! [`PhaseCode`]: a `u32` on the wire, read only through `get()` or the messages' typed readers,
//! so an unknown code reads as `None` and no reader compares bare numbers); tracker versions and
//! rounds are [`TrackerVersion`] and [`Round`].
//!
//! Every payload is also plain data ([`bytemuck::Pod`], which the compiler checks: no padding,
//! every bit pattern valid), so the bridge between hosts (`gentrack-bridge`) sends its bytes as
//! they are; the `pad` fields exist for that check and are always zero.
//!
//! Who publishes what (`proto/README.md` draws it):
//!
//! | service | payload | publishers | subscribers |
//! |---|---|---|---|
//! | `transitions` | `[f32]` + [`BatchHeader`] | actors | tracker-learner |
//! | `jobs` | `[f32]` + [`JobHeader`] (a reference) | coordinator (the loop's candidates too) | actors (each takes its own) |
//! | `results` | [`ExecResult`] | actors | coordinator (which seals a round's scores for the generator-learner) |
//! | `checkpoints` | [`Checkpoint`] | tracker-learner, generator-learner, coordinator (a round's scores) | actors, coordinator, generator-learner (scores), monitor |
//! | `events` | [`Event`] | coordinator | everyone |
//! | `heartbeats` | [`Heartbeat`] | every node | coordinator, monitor |
//! | `learner` | [`LearnerStatus`] | tracker-learner | actors (credits), coordinator, monitor |
//! | `evaluations` | [`Evaluation`] | coordinator | monitor |
//! | `progress` | [`Progress`] | coordinator | monitor |
//! | `generator` | [`GeneratorStatus`] | generator-learner | monitor |
//!
//! Names are `gentrack/<set>/<service>`: a [`SetName`] keeps two sets (two runs, two tests) on
//! one machine apart.
//!
//! ```
//! use gentrack_proto::{SetName, Service, TransitionLayout};
//! let set = SetName::new("run-1").unwrap();
//! assert_eq!(set.service(Service::Transitions), "gentrack/run-1/transitions");
//! // A segment of 8 robots x 24 steps with the tracker's widths.
//! let layout = TransitionLayout { robots: 8, steps: 24, actor_obs: 361, critic_obs: 487, actions: 29 };
//! assert_eq!(layout.len(), 8 * 24 * (2 * (361 + 487) + 2 * 29 + 4) + 29);
//! ```

use iceoryx2::prelude::*;

/// The version of this contract; every service carries it as an attribute.
pub const PROTOCOL_VERSION: u32 = 6;
/// The attribute key that carries [`PROTOCOL_VERSION`].
pub const PROTOCOL_ATTRIBUTE: &str = "gentrack.protocol";
/// Most actors a set holds (per-actor tables in [`LearnerStatus`] have this many slots).
pub const MAX_ACTORS: usize = 64;
/// Longest text (a checkpoint path, a case id) a message carries, in bytes.
pub const MAX_LABEL: usize = 256;

#[derive(Debug, thiserror::Error)]
pub enum ProtoError {
    #[error("set name `{0}`: use 1-32 characters of a-z, 0-9 and -")]
    SetName(String),
    #[error(
        "service `{service}` speaks another protocol than this build ({PROTOCOL_VERSION}): a process of another revision is running; stop the set (and `gentrack launch --clean`) first"
    )]
    Protocol { service: String },
    #[error("service `{service}`: {reason}")]
    Service { service: String, reason: String },
    #[error("bridge endpoint `{0}`: use tcp/<host>:<port>")]
    Endpoint(String),
    #[error("{what} `{text}` is longer than {max} bytes")]
    TooLong {
        what: &'static str,
        text: String,
        max: usize,
    },
}

/// The name of one service set; the prefix of all its services.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct SetName(String);

impl SetName {
    pub fn new(name: &str) -> Result<SetName, ProtoError> {
        let ok = !name.is_empty()
            && name.len() <= 32
            && name
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
        if ok {
            Ok(SetName(name.to_owned()))
        } else {
            Err(ProtoError::SetName(name.to_owned()))
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// `gentrack/<set>/<service>`.
    pub fn service(&self, service: Service) -> String {
        format!("{}{}", self.service_prefix(), service.name())
    }

    /// What every service and node name of this set begins with: `gentrack/<set>/`.
    pub fn service_prefix(&self) -> String {
        format!("gentrack/{}/", self.0)
    }

    /// The iceoryx2 node name of a process of this set: `gentrack/<set>/<role>-<id>`; the
    /// coordinator reads the role and id back from a dead node's name ([`SetName::parse_node`]).
    pub fn node(&self, role: Role, id: u32) -> String {
        format!("gentrack/{}/{}-{id}", self.0, role.name())
    }

    /// The role and id of one of this set's node names.
    pub fn parse_node(&self, node: &str) -> Option<(Role, u32)> {
        let rest = node.strip_prefix(&format!("gentrack/{}/", self.0))?;
        let (role, id) = rest.rsplit_once('-')?;
        Some((Role::from_name(role)?, id.parse().ok()?))
    }
}

/// Checks an endpoint of the link between hosts (`tcp/<host>:<port>`, the one link the bridge
/// carries).
pub fn check_endpoint(endpoint: &str) -> Result<(), ProtoError> {
    let ok = endpoint
        .strip_prefix("tcp/")
        .and_then(|rest| rest.rsplit_once(':'))
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
    if ok {
        Ok(())
    } else {
        Err(ProtoError::Endpoint(endpoint.to_owned()))
    }
}

/// The services of a set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Service {
    Transitions,
    Jobs,
    Results,
    Checkpoints,
    Events,
    Heartbeats,
    Learner,
    Evaluations,
    Progress,
    Generator,
}

impl Service {
    pub const ALL: [Service; 10] = [
        Service::Transitions,
        Service::Jobs,
        Service::Results,
        Service::Checkpoints,
        Service::Events,
        Service::Heartbeats,
        Service::Learner,
        Service::Evaluations,
        Service::Progress,
        Service::Generator,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Service::Transitions => "transitions",
            Service::Jobs => "jobs",
            Service::Results => "results",
            Service::Checkpoints => "checkpoints",
            Service::Events => "events",
            Service::Heartbeats => "heartbeats",
            Service::Learner => "learner",
            Service::Evaluations => "evaluations",
            Service::Progress => "progress",
            Service::Generator => "generator",
        }
    }
}

/// A wire field holding an enum's code (the enum's `from_code` and `code` with it): a plain
/// `u32` in shared memory (`repr(C)` with one field, which iceoryx2's `ZeroCopySend` derive
/// requires, has `u32`'s layout), read back only through [`get`](RoleCode::get), so no reader
/// compares bare numbers.
macro_rules! wire_code {
    ($(#[$doc:meta])* $code:ident => $enum:ident) => {
        $(#[$doc])*
        #[derive(
            Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord, ZeroCopySend,
            bytemuck::Pod, bytemuck::Zeroable,
        )]
        #[repr(C)]
        pub struct $code(u32);

        impl $enum {
            /// The variant whose code on the wire is `code`, if any.
            pub fn from_code(code: u32) -> Option<$enum> {
                $enum::ALL.into_iter().find(|v| *v as u32 == code)
            }

            /// Its code on the wire.
            pub fn code(self) -> $code {
                $code(self as u32)
            }
        }

        impl $code {
            /// What the code names; `None` for a code this protocol does not know (a zeroed
            /// message, or a newer peer).
            pub fn get(self) -> Option<$enum> {
                $enum::from_code(self.0)
            }

            /// The number on the wire (for keys and logs).
            pub fn raw(self) -> u32 {
                self.0
            }
        }

        impl From<$enum> for $code {
            fn from(v: $enum) -> $code {
                v.code()
            }
        }

        impl std::fmt::Display for $code {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "{}", self.0)
            }
        }
    };
}

wire_code!(
    /// A [`Role`] on the wire.
    RoleCode => Role
);
wire_code!(
    /// A [`CheckpointKind`] on the wire.
    KindCode => CheckpointKind
);
wire_code!(
    /// An [`EventKind`] on the wire.
    EventCode => EventKind
);
wire_code!(
    /// A [`Phase`] on the wire.
    PhaseCode => Phase
);

/// A counter on the wire: a plain number in shared memory (one-field `repr(C)`, as for the codes)
/// that says what it counts.
macro_rules! wire_number {
    ($(#[$doc:meta])* $name:ident($inner:ty)) => {
        $(#[$doc])*
        #[derive(
            Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord, ZeroCopySend,
            bytemuck::Pod, bytemuck::Zeroable,
        )]
        #[repr(C)]
        pub struct $name(pub $inner);

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "{}", self.0)
            }
        }
    };
}

wire_number!(
    /// A version of the run's tracker: the tracker-learner's update count (0: the tracker it
    /// started from).
    TrackerVersion(u64)
);
wire_number!(
    /// A loop round (0: the starting tracker's evaluation, then 1, 2, ...), or in a tracker-only
    /// set the number of an evaluation.
    Round(u32)
);

impl TrackerVersion {
    /// The version the next update publishes.
    pub fn next(self) -> TrackerVersion {
        TrackerVersion(self.0 + 1)
    }
}

/// What a process of the set is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Role {
    Coordinator = 1,
    Actor = 2,
    TrackerLearner = 3,
    GeneratorLearner = 4,
    Monitor = 5,
    /// Forwards a set's services to and from other hosts over zenoh.
    Bridge = 6,
}

impl Role {
    pub const ALL: [Role; 6] = [
        Role::Coordinator,
        Role::Actor,
        Role::TrackerLearner,
        Role::GeneratorLearner,
        Role::Monitor,
        Role::Bridge,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Role::Coordinator => "coordinator",
            Role::Actor => "actor",
            Role::TrackerLearner => "tracker-learner",
            Role::GeneratorLearner => "generator-learner",
            Role::Monitor => "monitor",
            Role::Bridge => "bridge",
        }
    }

    pub fn from_name(name: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == name)
    }
}

/// A fixed-capacity UTF-8 string for shared memory (one capacity for every text: a generic one
/// could not be checked for padding).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Label {
    len: u32,
    bytes: [u8; MAX_LABEL],
}

impl Default for Label {
    fn default() -> Self {
        Label {
            len: 0,
            bytes: [0; MAX_LABEL],
        }
    }
}

impl Label {
    pub fn new(what: &'static str, text: &str) -> Result<Self, ProtoError> {
        if text.len() > MAX_LABEL {
            return Err(ProtoError::TooLong {
                what,
                text: text.to_owned(),
                max: MAX_LABEL,
            });
        }
        let mut bytes = [0; MAX_LABEL];
        bytes[..text.len()].copy_from_slice(text.as_bytes());
        Ok(Label {
            len: text.len() as u32,
            bytes,
        })
    }

    /// The text; a label damaged in transit reads as far as it is valid UTF-8.
    pub fn as_str(&self) -> &str {
        let bytes = &self.bytes[..(self.len as usize).min(MAX_LABEL)];
        match std::str::from_utf8(bytes) {
            Ok(s) => s,
            Err(e) => std::str::from_utf8(&bytes[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

/// The widths and counts of a transition batch, and where each array sits in its flat `[f32]`
/// payload. Arrays in order, rows `t * robots + e`: `actor_obs`, `critic_obs` (normalised as the
/// actor's policy saw them), `raw_actor_obs`, `raw_critic_obs` (for the learner's running
/// normalisers), `actions`, `means`, `log_probs`, `values`, `advantages` (raw GAE), `returns`,
/// then the policy's `log_std` (one per action).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TransitionLayout {
    pub robots: usize,
    pub steps: usize,
    pub actor_obs: usize,
    pub critic_obs: usize,
    pub actions: usize,
}

impl TransitionLayout {
    pub fn rows(&self) -> usize {
        self.robots * self.steps
    }

    /// Numbers per row, then `log_std`.
    pub fn len(&self) -> usize {
        self.rows() * (2 * (self.actor_obs + self.critic_obs) + 2 * self.actions + 4) + self.actions
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The widths of the arrays, in payload order.
    pub fn widths(&self) -> [usize; 10] {
        let (a, c, u) = (self.actor_obs, self.critic_obs, self.actions);
        [a, c, a, c, u, u, 1, 1, 1, 1]
    }

    pub fn of(header: &BatchHeader) -> TransitionLayout {
        TransitionLayout {
            robots: header.robots as usize,
            steps: header.steps as usize,
            actor_obs: header.actor_obs as usize,
            critic_obs: header.critic_obs as usize,
            actions: header.actions as usize,
        }
    }
}

/// The user header of a transition batch (payload: [`TransitionLayout`]).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct BatchHeader {
    pub protocol: u32,
    pub actor: u32,
    /// The tracker version whose policy collected it.
    pub policy_version: TrackerVersion,
    /// The actor's count of batches sent, from 1: a gap is a lost batch.
    pub sequence: u64,
    pub robots: u32,
    pub steps: u32,
    pub actor_obs: u32,
    pub critic_obs: u32,
    pub actions: u32,
    pub episodes: u32,
    pub return_sum: f64,
    pub length_sum: f64,
    pub reward_sum: f64,
    /// Seconds the actor spent collecting it, and of that in its physics engine.
    pub collect_s: f64,
    pub physics_s: f64,
}

/// The user header of an execution job: run a reference (the payload: `frames` rows of
/// `[root x y z, root quaternion w x y z, 29 joints]` at `fps`) with a frozen tracker version.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct JobHeader {
    pub protocol: u32,
    /// The actor that must run it: publish-subscribe delivers to every actor, so jobs are
    /// assigned explicitly and the others skip them.
    pub actor: u32,
    pub job: u64,
    pub tracker_version: TrackerVersion,
    /// The round (or evaluation) it belongs to.
    pub round: Round,
    pub frames: u32,
    pub fps: f64,
    /// The tracker file that runs it: `Tracker` (a version of the run's learner) or `Judge` (a
    /// frozen tracker from outside the run).
    pub tracker_kind: KindCode,
    pub case: Label,
}

/// Numbers per frame of a job's reference (the generated pool's rows too: `gentrack-genpool`).
pub const JOB_FRAME: usize = 3 + 4 + 29;

/// An execution's outcome: the paper's per-case metrics, from the actor that ran it.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct ExecResult {
    pub protocol: u32,
    pub actor: u32,
    pub job: u64,
    pub tracker_version: TrackerVersion,
    pub round: Round,
    /// 0 ran, 1 the reference could not be run (see the actor's log).
    pub status: u32,
    pub frames: u32,
    /// The first frame at which the fall-only rule failed the execution (`u32::MAX`: never).
    pub first_fall_frame: u32,
    /// The executed-frame ratio (`gentrack_metrics::clips`).
    pub completion: f64,
    pub mpjpe_mm: f64,
    pub e_g_mm: f64,
    pub mpjve_mps: f64,
    pub root_vel_err_mps: f64,
    /// The wrapped joint error over the 29 joints, mean over the 30 FPS frames (rad).
    pub joint_error_rad: f64,
    /// The execution score's terms (SPEC.md section 5; `gentrack-execscore` defines them):
    /// completion is `completion` above, then e_j, e_t, e_d and the score itself.
    pub max_joint_error_rad: f64,
    pub root_traj_error_m: f64,
    pub root_disp_error_m: f64,
    pub s_exec: f64,
    /// 1 when the execution fell by the fall-only rule (Succ's), else 0.
    pub fell: u32,
    /// 1 when it fell by the Unexpected-Fall rule (the score's indicator), else 0.
    pub unexpected_fall: u32,
    /// Zero: keeps the record free of implicit padding (plain old data).
    pub reserved: u32,
    pub case: Label,
}

/// What a sealed, announced file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum CheckpointKind {
    /// A tracker policy (version: the learner's update count).
    Tracker = 1,
    /// A generator (version: the round whose update made it).
    Generator = 2,
    /// The loop's cumulative generated pool (version: the round that last grew it).
    Pool = 3,
    /// A round's structurally valid candidates, to be executed (version: the round).
    Candidates = 4,
    /// A frozen tracker from outside the run, imported by the coordinator: the strong judge of
    /// a `judge = "frozen"` loop ([`FROZEN_JUDGE`]) or the fixed executor of the generator's
    /// validation samples ([`VALIDATION_EXECUTOR`]).
    Judge = 5,
    /// A round's execution results, sealed by the coordinator once every candidate is back
    /// (version: the round): what the generator's update reads, and what a restarted
    /// generator-learner reads again.
    Scores = 6,
}

/// The `Judge` version of a `judge = "frozen"` loop's judge.
pub const FROZEN_JUDGE: u64 = 0;

/// The `Judge` version of a loop's fixed executor of the generator's validation samples
/// (`loop.validation_tracker`).
pub const VALIDATION_EXECUTOR: u64 = 1;

impl CheckpointKind {
    pub const ALL: [CheckpointKind; 6] = [
        CheckpointKind::Tracker,
        CheckpointKind::Generator,
        CheckpointKind::Pool,
        CheckpointKind::Candidates,
        CheckpointKind::Judge,
        CheckpointKind::Scores,
    ];

    /// The file-name stem: `<name>-vNNNNNN.safetensors`.
    pub fn name(self) -> &'static str {
        match self {
            CheckpointKind::Tracker => "tracker",
            CheckpointKind::Generator => "generator",
            CheckpointKind::Pool => "pool",
            CheckpointKind::Candidates => "candidates",
            CheckpointKind::Judge => "judge",
            CheckpointKind::Scores => "scores",
        }
    }
}

/// A checkpoint was written (atomically: write, fsync, rename) and may be loaded: its path,
/// version and SHA-256, which a loader checks before it trusts the file.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct Checkpoint {
    pub protocol: u32,
    pub kind: KindCode,
    pub version: u64,
    pub bytes: u64,
    pub sha256: [u8; 32],
    pub pad: u32,
    pub path: Label,
}

/// What the coordinator tells everyone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum EventKind {
    /// A phase of a round began (`phase`: [`Phase`] as a number).
    Phase = 1,
    /// Everyone stops now, cleanly.
    Shutdown = 2,
    /// The judge (frozen tracker version `value`) for the round.
    Judge = 3,
}

impl EventKind {
    pub const ALL: [EventKind; 3] = [EventKind::Phase, EventKind::Shutdown, EventKind::Judge];
}

/// The phases of a round (SPEC.md section 8; for now training and frozen evaluation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Phase {
    TrackerTraining = 1,
    Evaluation = 2,
    Sampling = 3,
    Execution = 4,
    GeneratorUpdate = 5,
    Done = 6,
}

impl Phase {
    pub const ALL: [Phase; 6] = [
        Phase::TrackerTraining,
        Phase::Evaluation,
        Phase::Sampling,
        Phase::Execution,
        Phase::GeneratorUpdate,
        Phase::Done,
    ];
}

#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct Event {
    pub protocol: u32,
    pub kind: EventCode,
    pub round: Round,
    /// The phase an [`EventKind::Phase`] event begins.
    pub phase: PhaseCode,
    pub value: u64,
    /// Its number in the coordinator's sequence.
    pub sequence: u64,
}

/// A node's state, twice a second.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct Heartbeat {
    pub protocol: u32,
    pub role: RoleCode,
    pub id: u32,
    pub pid: u32,
    /// Milliseconds since the node started.
    pub uptime_ms: u64,
    /// The tracker version the node runs (actors) or has published (tracker-learner); the rounds
    /// the generator-learner has finished.
    pub policy_version: u64,
    /// Environment steps collected (actors) or trained on (learner).
    pub env_steps: u64,
    pub steps_per_s: f64,
    /// Batches sent (actors) or received (learner).
    pub batches: u64,
    /// Messages waiting for this node (its subscriber queues).
    pub queue_depth: u32,
    pub jobs_done: u32,
    /// Share of the last second spent working, not waiting (0-1).
    pub busy: f64,
    /// Seconds spent working since the node started: differences of it give a share over any
    /// span that does not depend on how many heartbeats fell into it.
    pub busy_s: f64,
}

/// The tracker-learner after each update: its progress, and per actor how many batches it has
/// consumed (an actor keeps at most a window of batches unconsumed: the set's flow control).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct LearnerStatus {
    pub protocol: u32,
    pub actors: u32,
    /// Which start of the learner this is (its start time): consumption counts restart with it.
    pub instance: u64,
    pub iteration: u64,
    pub policy_version: TrackerVersion,
    pub env_steps: u64,
    /// Batches dropped because their policy was older than the lag bound, and missing from an
    /// actor's sequence.
    pub dropped_stale: u64,
    pub lost_batches: u64,
    pub mean_episode_return: f64,
    pub mean_episode_length: f64,
    pub mean_step_reward: f64,
    pub kl: f64,
    pub learning_rate: f64,
    pub steps_per_s: f64,
    pub update_s: f64,
    pub consumed: [u64; MAX_ACTORS],
    /// Environment steps received from each actor, to compare with what it collected.
    pub received_steps: [u64; MAX_ACTORS],
}

impl Default for LearnerStatus {
    fn default() -> Self {
        LearnerStatus {
            protocol: PROTOCOL_VERSION,
            actors: 0,
            instance: 0,
            iteration: 0,
            policy_version: TrackerVersion(0),
            env_steps: 0,
            dropped_stale: 0,
            lost_batches: 0,
            mean_episode_return: 0.0,
            mean_episode_length: 0.0,
            mean_step_reward: 0.0,
            kl: 0.0,
            learning_rate: 0.0,
            steps_per_s: 0.0,
            update_s: 0.0,
            consumed: [0; MAX_ACTORS],
            received_steps: [0; MAX_ACTORS],
        }
    }
}

/// A frozen evaluation the coordinator finished: a tracker version over its validation split.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct Evaluation {
    pub protocol: u32,
    pub round: Round,
    pub tracker_version: TrackerVersion,
    pub cases: u32,
    pub succeeded: u32,
    pub frames: u64,
    pub sr_percent: f64,
    pub mpjpe_mm: f64,
    pub e_g_mm: f64,
    pub completion: f64,
    /// Jobs reassigned because their actor died.
    pub reassigned: u32,
    pub pad: u32,
}

/// Where the set is, as the coordinator sees it, with each of its heartbeats: the round (of
/// `rounds`; 0 of 0 for a tracker-only set), its phase, and how far the phase's own work has come,
/// `done` of `total` (environment steps while the tracker trains, finished jobs while a frozen
/// evaluation or the candidates run; 0 of 0 while the round waits on the generator-learner, whose
/// work has no count the coordinator sees); and the restarts of the set's nodes so far.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct Progress {
    pub protocol: u32,
    pub round: Round,
    pub rounds: u32,
    pub phase: PhaseCode,
    pub done: u64,
    pub total: u64,
    /// Every restart the coordinator's supervision made (actors, learners, bridge).
    pub restarts: u32,
    pub pad: u32,
}

impl Progress {
    /// The phase the set is in.
    pub fn round_phase(&self) -> Option<Phase> {
        self.phase.get()
    }
}

/// The generator-learner's last finished round, with each of its heartbeats once it has finished
/// one: the candidates and their rewards, and what the update did.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct GeneratorStatus {
    pub protocol: u32,
    pub round: Round,
    pub candidates: u32,
    /// Candidates that passed the validity check and joined the pool.
    pub accepted: u32,
    pub reward_mean: f64,
    pub s_exec_mean: f64,
    pub succ_percent: f64,
    /// Mean per-element KL to the reference generator (FlowGRPO; 0 for the other objectives).
    pub kl: f64,
    /// FlowGRPO's policy loss, or the SFT / DPO objective's loss.
    pub loss: f64,
    pub rehearsal_loss: f64,
    pub pool_size: u32,
    pub pad: u32,
}

/// Typed readings of the messages' code fields: `None` for a code this build does not know (a
/// peer of another protocol revision would have been refused at the port; a corrupt message
/// reads as unknown rather than as some other value).
impl Event {
    /// What the event says.
    pub fn event_kind(&self) -> Option<EventKind> {
        self.kind.get()
    }

    /// The round phase a [`EventKind::Phase`] event begins.
    pub fn round_phase(&self) -> Option<Phase> {
        self.phase.get()
    }
}

impl Heartbeat {
    /// What the sending node is.
    pub fn node_role(&self) -> Option<Role> {
        self.role.get()
    }
}

impl Checkpoint {
    /// What the announced file holds.
    pub fn checkpoint_kind(&self) -> Option<CheckpointKind> {
        self.kind.get()
    }
}

/// The wire's "never fell" in [`ExecResult::first_fall_frame`].
pub const NEVER_FELL: u32 = u32::MAX;

impl ExecResult {
    /// The first frame at which the robot fell, or `None` when it never did.
    pub fn fell_at(&self) -> Option<u32> {
        (self.first_fall_frame != NEVER_FELL).then_some(self.first_fall_frame)
    }

    /// The wire form of [`ExecResult::fell_at`].
    pub fn fall_code(fell_at: Option<u32>) -> u32 {
        fell_at.unwrap_or(NEVER_FELL)
    }
}

#[cfg(test)]
mod tests;
