//! Joins a service set across hosts. iceoryx2 is shared memory, so it ends at the machine; a
//! bridge process on each host forwards the set's services over zenoh (an existing transport
//! that builds from the crate registry: the iceoryx2 tunnel and gateway crates are not published
//! there). The host with the coordinator and learners runs the [`Side::Hub`]; every other host
//! runs a [`Side::Spoke`] beside its actors.
//!
//! Each service crosses in one direction only, so nothing a bridge publishes comes back to it:
//!
//! | up (spoke to hub) | down (hub to spoke) |
//! |---|---|
//! | `transitions`, `heartbeats`, `results` | `jobs`, `checkpoints`, `events`, `learner`, `evaluations` |
//!
//! A checkpoint announcement names a file on the hub, so the spoke fetches the file through a
//! zenoh query (the hub answers from its checkpoint folder, checked against the file's seal),
//! refuses bytes whose SHA-256 differs from the announcement, writes and seals them in its own
//! folder, and announces its copy locally. A job is held back until the judge it names is on
//! the spoke. Zenoh key expressions are the iceoryx2 service names (`gentrack/<set>/<service>`),
//! and every payload is [`wire`]-encoded with the protocol version, so a peer of another
//! revision is refused.
//!
//! Flow control stays end to end: actors on a spoke see the learner's per-actor consumption
//! (forwarded down) and keep their window, and the publishers that must not drop (transitions,
//! jobs, results) block rather than discard when the network is slow.

pub mod wire;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gentrack_proto::{
    BatchHeader, Checkpoint, CheckpointKind, Evaluation, Event, EventKind, ExecResult, Heartbeat,
    JobHeader, KindCode, LearnerStatus, PROTOCOL_VERSION, Role, Service, SetName,
};
use gentrack_transport::{
    CheckpointStore, Ports, Pub, SlicePub, SliceSub, Sub, checkpoint, liveness,
};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

pub use wire::WireError;

/// Which end of the link a bridge is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The host of the coordinator and learners: listens for spokes.
    Hub,
    /// A host of actors only: connects to the hub.
    Spoke,
}

/// Copies a spoke keeps of the announced versions of a kind, besides the judges its jobs named
/// (actors load the newest; older ones only take disk).
const KEEP_COPIES: usize = 3;
/// How long a spoke waits for a checkpoint file from the hub.
const FETCH_TIMEOUT: Duration = Duration::from_secs(60);
/// How long a bridge keeps forwarding after a shutdown event, so the last results and the
/// event itself reach the other side.
const SHUTDOWN_LINGER: Duration = Duration::from_secs(2);

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("zenoh: {what}: {reason}")]
    Zenoh { what: String, reason: String },
    #[error(transparent)]
    Transport(#[from] gentrack_transport::TransportError),
    #[error(transparent)]
    Checkpoint(#[from] gentrack_transport::CheckpointError),
    #[error(transparent)]
    Proto(#[from] gentrack_proto::ProtoError),
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BridgeError {
    let what = what.into();
    move |e| BridgeError::Zenoh {
        what,
        reason: e.to_string(),
    }
}

fn local(what: &str, e: impl std::fmt::Debug) -> BridgeError {
    BridgeError::Transport(gentrack_transport::TransportError::Port {
        what: what.into(),
        reason: format!("{e:?}"),
    })
}

/// What a bridge is to do.
#[derive(Debug, Clone)]
pub struct BridgeSpec {
    pub side: Side,
    /// The set on this host (its iceoryx2 services).
    pub set: SetName,
    /// The set's name on the link: the hub's set name (the same as `set` unless two sets share
    /// one machine's shared memory, as in a test without network namespaces).
    pub link_set: SetName,
    pub id: u32,
    /// A hub listens on these, a spoke connects to them.
    pub endpoints: Vec<String>,
    /// This host's checkpoint folder: the hub serves files from it, a spoke stores its copies.
    pub checkpoint_dir: PathBuf,
}

/// What a bridge forwarded: messages per service and direction, refusals, files fetched.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct BridgeSummary {
    pub sent: HashMap<String, u64>,
    pub received: HashMap<String, u64>,
    /// Messages from the link that were refused (another revision, damaged).
    pub refused: u64,
    pub checkpoints_fetched: u64,
    pub checkpoint_bytes: u64,
    /// Checkpoint files refused because their digest differed from the announcement.
    pub checkpoints_refused: u64,
    pub files_served: u64,
}

type ZSub = Subscriber<FifoChannelHandler<Sample>>;

/// A zenoh session and the keys of the set on the link.
struct Link {
    session: zenoh::Session,
    set: SetName,
}

impl Link {
    fn open(spec: &BridgeSpec) -> Result<Link, BridgeError> {
        let mut config = zenoh::Config::default();
        let endpoints = serde_json::to_string(&spec.endpoints).expect("strings serialise");
        let set = |c: &mut zenoh::Config, key: &str, value: &str| {
            c.insert_json5(key, value)
                .map_err(zerr(format!("config {key}")))
        };
        set(&mut config, "mode", "\"peer\"")?;
        // Peers are named, not discovered: no multicast on networks that may not carry it.
        set(&mut config, "scouting/multicast/enabled", "false")?;
        match spec.side {
            Side::Hub => set(&mut config, "listen/endpoints", &endpoints)?,
            Side::Spoke => {
                set(&mut config, "connect/endpoints", &endpoints)?;
                // A spoke only dials out: no listening socket to fail on a bare host.
                set(&mut config, "listen/endpoints", "[]")?
            }
        }
        let session = zenoh::open(config)
            .wait()
            .map_err(zerr("opening a session"))?;
        Ok(Link {
            session,
            set: spec.link_set.clone(),
        })
    }

    fn key(&self, service: Service) -> String {
        self.set.service(service)
    }

    fn files_key(&self) -> String {
        format!("gentrack/{}/checkpoint-files", self.set.as_str())
    }

    fn publisher(&self, service: Service) -> Result<Publisher<'static>, BridgeError> {
        let key = self.key(service);
        // Status messages supersede each other; the rest must arrive.
        let congestion = match service {
            Service::Transitions | Service::Jobs | Service::Results | Service::Checkpoints => {
                CongestionControl::Block
            }
            _ => CongestionControl::Drop,
        };
        self.session
            .declare_publisher(key.clone())
            .congestion_control(congestion)
            .wait()
            .map_err(zerr(format!("publisher {key}")))
    }

    fn subscriber(&self, service: Service) -> Result<ZSub, BridgeError> {
        let key = self.key(service);
        self.session
            .declare_subscriber(key.clone())
            .wait()
            .map_err(zerr(format!("subscriber {key}")))
    }
}

fn put(publisher: &Publisher<'_>, bytes: Vec<u8>) -> Result<(), BridgeError> {
    publisher
        .put(bytes)
        .wait()
        .map_err(zerr(format!("put {}", publisher.key_expr())))
}

/// Messages from the link, decoded; a refused one is counted and reported once per key.
fn receive<H: bytemuck::Pod>(
    sub: &ZSub,
    refused: &mut u64,
) -> Result<Vec<(H, Vec<u8>)>, BridgeError> {
    let mut out = Vec::new();
    while let Some(sample) = sub
        .try_recv()
        .map_err(zerr(format!("receive {}", sub.key_expr())))?
    {
        let bytes = sample.payload().to_bytes();
        match wire::decode::<H>(&bytes) {
            Ok((header, tail)) => out.push((header, tail.to_vec())),
            Err(e) => {
                if *refused == 0 {
                    eprintln!("bridge: {}: refused: {e}", sub.key_expr());
                }
                *refused += 1;
            }
        }
    }
    Ok(out)
}

/// Local fixed-size messages of one service, up the link.
fn pump_up<T: bytemuck::Pod + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    sub: &Sub<T>,
    publisher: &Publisher<'_>,
) -> Result<u64, BridgeError> {
    let mut n = 0;
    for m in gentrack_transport::drain(sub)? {
        put(publisher, wire::encode(&m, &[]))?;
        n += 1;
    }
    Ok(n)
}

/// Local slice messages of one service (transition batches, jobs), up the link.
fn pump_slices_up<H: bytemuck::Pod + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    sub: &SliceSub<H>,
    publisher: &Publisher<'_>,
) -> Result<u64, BridgeError> {
    let mut n = 0;
    while let Some(sample) = sub.receive().map_err(|e| local("receive", e))? {
        put(
            publisher,
            wire::encode(sample.user_header(), bytemuck::cast_slice(sample.payload())),
        )?;
        n += 1;
    }
    Ok(n)
}

fn publish_slice<H: bytemuck::Pod + std::fmt::Debug + Default + iceoryx2::prelude::ZeroCopySend>(
    publisher: &SlicePub<H>,
    header: &H,
    values: &[f32],
) -> Result<(), BridgeError> {
    let sample = publisher
        .loan_slice_uninit(values.len())
        .map_err(|e| local("loan", e))?;
    let mut sample = sample.write_from_slice(values);
    *sample.user_header_mut() = *header;
    sample.send().map_err(|e| local("send", e))?;
    Ok(())
}

fn publish<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy>(
    publisher: &Pub<T>,
    message: T,
) -> Result<(), BridgeError> {
    publisher.send_copy(message).map_err(|e| local("send", e))?;
    Ok(())
}

/// One bridge process's work.
pub struct Bridge {
    spec: BridgeSpec,
    ports: Ports,
    link: Link,
    store: CheckpointStore,
    /// The spoke's local announcements of the checkpoints it holds, by kind and version.
    copies: HashMap<(KindCode, u64), Checkpoint>,
    /// Versions a job named as its judge: kept for the run.
    judges: std::collections::HashSet<(KindCode, u64)>,
    pub summary: BridgeSummary,
    started: Instant,
}

impl std::fmt::Debug for Bridge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bridge")
            .field("side", &self.spec.side)
            .field("set", &self.spec.set)
            .finish_non_exhaustive()
    }
}

impl Bridge {
    pub fn new(spec: &BridgeSpec) -> Result<Bridge, BridgeError> {
        for e in &spec.endpoints {
            gentrack_proto::check_endpoint(e)?;
        }
        let store = CheckpointStore::new(&spec.checkpoint_dir)?;
        Ok(Bridge {
            ports: Ports::new(&spec.set, Role::Bridge, spec.id)?,
            link: Link::open(spec)?,
            store,
            spec: spec.clone(),
            copies: HashMap::new(),
            judges: Default::default(),
            summary: BridgeSummary::default(),
            started: Instant::now(),
        })
    }

    fn count(map: &mut HashMap<String, u64>, service: Service, n: u64) {
        if n > 0 {
            *map.entry(service.name().to_owned()).or_insert(0) += n;
        }
    }

    /// Forwards until `stop` is set or a shutdown event has crossed.
    pub fn run(&mut self, stop: &Arc<AtomicBool>) -> Result<BridgeSummary, BridgeError> {
        match self.spec.side {
            Side::Hub => self.run_hub(stop)?,
            Side::Spoke => self.run_spoke(stop)?,
        }
        Ok(self.summary.clone())
    }

    fn heartbeat(&self, forwarded: u64) -> Heartbeat {
        Heartbeat {
            protocol: PROTOCOL_VERSION,
            role: Role::Bridge.code(),
            id: self.spec.id,
            pid: std::process::id(),
            uptime_ms: self.started.elapsed().as_millis() as u64,
            batches: forwarded,
            ..Default::default()
        }
    }

    fn forwarded(&self) -> u64 {
        self.summary.sent.values().sum::<u64>() + self.summary.received.values().sum::<u64>()
    }

    fn run_hub(&mut self, stop: &Arc<AtomicBool>) -> Result<(), BridgeError> {
        let ports = &self.ports;
        // Down: what the hub's nodes say to actors.
        let jobs = ports.job_subscriber()?;
        let checkpoints = ports.checkpoint_subscriber()?;
        let events = ports.event_subscriber()?;
        let learner = ports.learner_subscriber()?;
        let evaluations = ports.evaluation_subscriber()?;
        let z_jobs = self.link.publisher(Service::Jobs)?;
        let z_checkpoints = self.link.publisher(Service::Checkpoints)?;
        let z_events = self.link.publisher(Service::Events)?;
        let z_learner = self.link.publisher(Service::Learner)?;
        let z_evaluations = self.link.publisher(Service::Evaluations)?;
        // Up: what remote actors send.
        let z_transitions = self.link.subscriber(Service::Transitions)?;
        let z_heartbeats = self.link.subscriber(Service::Heartbeats)?;
        let z_results = self.link.subscriber(Service::Results)?;
        let heartbeats = ports.heartbeat_publisher()?;
        let results = ports.result_publisher()?;
        let mut transitions: Option<SlicePub<BatchHeader>> = None;
        let files = self
            .link
            .session
            .declare_queryable(format!("{}/**", self.link.files_key()))
            .wait()
            .map_err(zerr("checkpoint-file queryable"))?;
        let mut shutdown_at: Option<Instant> = None;
        let mut last_beat = Instant::now() - Duration::from_secs(1);
        let mut coordinator = gentrack_transport::liveness::CoordinatorWatch::new(&self.ports.set);
        loop {
            if stop.load(Ordering::Relaxed)
                || shutdown_at.is_some_and(|t| t.elapsed() > SHUTDOWN_LINGER)
            {
                return Ok(());
            }
            // A dead coordinator sends no shutdown: the hub says it for it, so the other hosts'
            // actors stop too.
            if shutdown_at.is_none() && coordinator.gone()? {
                eprintln!("bridge: the coordinator is gone; telling the other hosts to stop");
                let e = Event {
                    protocol: PROTOCOL_VERSION,
                    kind: EventKind::Shutdown.code(),
                    ..Default::default()
                };
                put(&z_events, wire::encode(&e, &[]))?;
                shutdown_at = Some(Instant::now());
            }
            let mut moved = 0;
            let n = pump_slices_up(&jobs, &z_jobs)?;
            Self::count(&mut self.summary.sent, Service::Jobs, n);
            moved += n;
            let n = pump_up(&checkpoints, &z_checkpoints)?;
            Self::count(&mut self.summary.sent, Service::Checkpoints, n);
            moved += n;
            let local_events = gentrack_transport::drain(&events)?;
            for e in &local_events {
                put(&z_events, wire::encode(e, &[]))?;
                if e.event_kind() == Some(EventKind::Shutdown) && shutdown_at.is_none() {
                    shutdown_at = Some(Instant::now());
                }
            }
            Self::count(
                &mut self.summary.sent,
                Service::Events,
                local_events.len() as u64,
            );
            let n = pump_up(&learner, &z_learner)?;
            Self::count(&mut self.summary.sent, Service::Learner, n);
            moved += n;
            let n = pump_up(&evaluations, &z_evaluations)?;
            Self::count(&mut self.summary.sent, Service::Evaluations, n);

            for (header, tail) in receive::<BatchHeader>(&z_transitions, &mut self.summary.refused)?
            {
                let Ok(values) = wire::numbers(&tail) else {
                    self.summary.refused += 1;
                    continue;
                };
                if transitions.is_none() {
                    transitions = Some(ports.transition_publisher(values.len())?);
                }
                publish_slice(transitions.as_ref().expect("created"), &header, &values)?;
                Self::count(&mut self.summary.received, Service::Transitions, 1);
                moved += 1;
            }
            for (beat, _) in receive::<Heartbeat>(&z_heartbeats, &mut self.summary.refused)? {
                publish(&heartbeats, beat)?;
                Self::count(&mut self.summary.received, Service::Heartbeats, 1);
            }
            for (result, _) in receive::<ExecResult>(&z_results, &mut self.summary.refused)? {
                publish(&results, result)?;
                Self::count(&mut self.summary.received, Service::Results, 1);
                moved += 1;
            }
            while let Some(query) = files.try_recv().map_err(zerr("checkpoint-file query"))? {
                let key = query.key_expr().as_str().to_owned();
                match self.serve_file(&key) {
                    Ok(bytes) => {
                        query
                            .reply(query.key_expr().clone(), bytes)
                            .wait()
                            .map_err(zerr(format!("reply {key}")))?;
                        self.summary.files_served += 1;
                    }
                    Err(e) => {
                        eprintln!("bridge: {key}: {e}");
                        query
                            .reply_err(e.to_string())
                            .wait()
                            .map_err(zerr(format!("reply {key}")))?;
                    }
                }
                moved += 1;
            }
            if last_beat.elapsed() >= Duration::from_millis(250) {
                publish(&heartbeats, self.heartbeat(self.forwarded()))?;
                last_beat = Instant::now();
            }
            if moved == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }

    /// A checkpoint file for `<files key>/<kind>/<version>`: its sealed announcement and bytes.
    fn serve_file(&self, key: &str) -> Result<Vec<u8>, BridgeError> {
        let bad = || BridgeError::Zenoh {
            what: format!("query {key}"),
            reason: "expected <kind code>/<version>".into(),
        };
        let rest = key
            .strip_prefix(&format!("{}/", self.link.files_key()))
            .ok_or_else(bad)?;
        let (kind, version) = rest.split_once('/').ok_or_else(bad)?;
        let kind = kind
            .parse()
            .ok()
            .and_then(CheckpointKind::from_code)
            .ok_or_else(bad)?;
        let version: u64 = version.parse().map_err(|_| bad())?;
        let (sealed, bytes) = self.store.sealed_bytes(kind, version)?;
        Ok(wire::encode(&sealed, &bytes))
    }

    /// The spoke's copy of a hub checkpoint: from its record, else fetched, checked against
    /// `expected` (the hub's digest), written atomically and sealed.
    fn copy_of(
        &mut self,
        kind: KindCode,
        version: u64,
        expected: Option<[u8; 32]>,
    ) -> Result<Checkpoint, BridgeError> {
        if let Some(c) = self.copies.get(&(kind, version)) {
            return Ok(*c);
        }
        let k = kind.get().ok_or_else(|| BridgeError::Zenoh {
            what: "checkpoint announcement".into(),
            reason: format!("unknown kind {kind}"),
        })?;
        // Already here from an earlier run of this spoke, and still matching its seal.
        if let Ok(sealed) = self.store.sealed(k, version)
            && expected.is_none_or(|d| d == sealed.sha256)
        {
            self.copies.insert((kind, version), sealed);
            return Ok(sealed);
        }
        let key = format!("{}/{kind}/{version}", self.link.files_key());
        let replies = self
            .link
            .session
            .get(key.clone())
            .timeout(FETCH_TIMEOUT)
            .wait()
            .map_err(zerr(format!("get {key}")))?;
        let mut why = "no hub answered".to_owned();
        while let Ok(reply) = replies.recv() {
            let sample = match reply.result() {
                Ok(s) => s,
                Err(e) => {
                    why = format!(
                        "the hub: {}",
                        String::from_utf8_lossy(&e.payload().to_bytes())
                    );
                    continue;
                }
            };
            let bytes = sample.payload().to_bytes();
            let (theirs, file) = match wire::decode::<Checkpoint>(&bytes) {
                Ok(d) => d,
                Err(e) => {
                    why = e.to_string();
                    continue;
                }
            };
            let digest = checkpoint::sha256(file);
            if digest != theirs.sha256 || expected.is_some_and(|d| d != digest) {
                self.summary.checkpoints_refused += 1;
                why = format!(
                    "SHA-256 {} differs from the announcement's {}",
                    checkpoint::hex(&digest),
                    checkpoint::hex(&expected.unwrap_or(theirs.sha256))
                );
                continue;
            }
            let path = self.store.path(k, version);
            gentrack_atomic::write_bytes(&path, file).map_err(|source| {
                BridgeError::Checkpoint(gentrack_transport::CheckpointError::Io {
                    path: path.clone(),
                    source,
                })
            })?;
            let mine = self.store.seal(k, version)?;
            self.summary.checkpoints_fetched += 1;
            self.summary.checkpoint_bytes += file.len() as u64;
            self.copies.insert((kind, version), mine);
            return Ok(mine);
        }
        Err(BridgeError::Zenoh {
            what: format!("fetching {key}"),
            reason: why,
        })
    }

    /// Removes the spoke's copies of a kind beyond the newest [`KEEP_COPIES`], judges excepted.
    fn prune(&mut self, kind: KindCode) {
        let Some(k) = kind.get() else {
            return;
        };
        let mut versions: Vec<u64> = self
            .copies
            .keys()
            .filter(|(c, v)| *c == kind && !self.judges.contains(&(*c, *v)))
            .map(|(_, v)| *v)
            .collect();
        versions.sort_unstable();
        let excess = versions.len().saturating_sub(KEEP_COPIES);
        for v in &versions[..excess] {
            self.store.remove(k, *v);
            self.copies.remove(&(kind, *v));
        }
    }

    fn run_spoke(&mut self, stop: &Arc<AtomicBool>) -> Result<(), BridgeError> {
        let set = self.spec.set.clone();
        let ports = &self.ports;
        // Up.
        let transitions = ports.transition_subscriber()?;
        let heartbeats = ports.heartbeat_subscriber()?;
        let results = ports.result_subscriber()?;
        let z_transitions = self.link.publisher(Service::Transitions)?;
        let z_heartbeats = self.link.publisher(Service::Heartbeats)?;
        let z_results = self.link.publisher(Service::Results)?;
        // Down.
        let z_jobs = self.link.subscriber(Service::Jobs)?;
        let z_checkpoints = self.link.subscriber(Service::Checkpoints)?;
        let z_events = self.link.subscriber(Service::Events)?;
        let z_learner = self.link.subscriber(Service::Learner)?;
        let z_evaluations = self.link.subscriber(Service::Evaluations)?;
        let mut jobs: Option<SlicePub<JobHeader>> = None;
        let checkpoints = ports.checkpoint_publisher()?;
        let events = ports.event_publisher()?;
        let learner = ports.learner_publisher()?;
        let evaluations = ports.evaluation_publisher()?;
        let beats = ports.heartbeat_publisher()?;
        // This host's own stop (`gentrack join` interrupted) arrives on its shared memory.
        let local_events = ports.event_subscriber()?;
        let mut shutdown_at: Option<Instant> = None;
        let (mut last_beat, mut last_clean) =
            (Instant::now() - Duration::from_secs(1), Instant::now());
        loop {
            if stop.load(Ordering::Relaxed)
                || shutdown_at.is_some_and(|t| t.elapsed() > SHUTDOWN_LINGER)
            {
                return Ok(());
            }
            let mut moved = 0;
            let n = pump_slices_up(&transitions, &z_transitions)?;
            Self::count(&mut self.summary.sent, Service::Transitions, n);
            moved += n;
            let n = pump_up(&heartbeats, &z_heartbeats)?;
            Self::count(&mut self.summary.sent, Service::Heartbeats, n);
            let n = pump_up(&results, &z_results)?;
            Self::count(&mut self.summary.sent, Service::Results, n);
            moved += n;

            let mut refused = self.summary.refused;
            let announced = receive::<Checkpoint>(&z_checkpoints, &mut refused)?;
            let incoming_jobs = receive::<JobHeader>(&z_jobs, &mut refused)?;
            let incoming_events = receive::<Event>(&z_events, &mut refused)?;
            let statuses = receive::<LearnerStatus>(&z_learner, &mut refused)?;
            let evals = receive::<Evaluation>(&z_evaluations, &mut refused)?;
            self.summary.refused = refused;
            // The newest of each kind is what actors load; older re-announcements are skipped.
            let mut newest: HashMap<KindCode, Checkpoint> = HashMap::new();
            for (c, _) in announced {
                let e = newest.entry(c.kind).or_insert(c);
                if c.version > e.version {
                    *e = c;
                }
            }
            for c in newest.into_values() {
                match self.copy_of(c.kind, c.version, Some(c.sha256)) {
                    Ok(mine) => {
                        publish(&checkpoints, mine)?;
                        Self::count(&mut self.summary.received, Service::Checkpoints, 1);
                        self.prune(c.kind);
                    }
                    Err(e) => eprintln!("bridge: checkpoint v{}: {e}", c.version),
                }
                moved += 1;
            }
            for (header, tail) in incoming_jobs {
                let Ok(values) = wire::numbers(&tail) else {
                    self.summary.refused += 1;
                    continue;
                };
                // The judge must be on this host before an actor is asked to run it.
                let judge = (header.tracker_kind, header.tracker_version.0);
                self.judges.insert(judge);
                if let Err(e) = self.copy_of(judge.0, judge.1, None) {
                    eprintln!(
                        "bridge: job {} needs {} v{}: {e}",
                        header.job,
                        header.tracker_kind.get().map_or("?", |k| k.name()),
                        header.tracker_version
                    );
                }
                if jobs.is_none() {
                    jobs = Some(self.ports.job_publisher(values.len())?);
                }
                publish_slice(jobs.as_ref().expect("created"), &header, &values)?;
                Self::count(&mut self.summary.received, Service::Jobs, 1);
                moved += 1;
            }
            for (e, _) in &incoming_events {
                publish(&events, *e)?;
            }
            if gentrack_transport::shutdown_requested(&local_events)? && shutdown_at.is_none() {
                shutdown_at = Some(Instant::now());
            }
            Self::count(
                &mut self.summary.received,
                Service::Events,
                incoming_events.len() as u64,
            );
            if let Some((s, _)) = statuses.last() {
                publish(&learner, *s)?;
                Self::count(
                    &mut self.summary.received,
                    Service::Learner,
                    statuses.len() as u64,
                );
            }
            for (e, _) in evals {
                publish(&evaluations, e)?;
                Self::count(&mut self.summary.received, Service::Evaluations, 1);
            }
            if last_beat.elapsed() >= Duration::from_millis(250) {
                // Published locally, so it crosses with the actors' heartbeats: the hub's
                // monitor sees this bridge.
                publish(&beats, self.heartbeat(self.forwarded()))?;
                last_beat = Instant::now();
            }
            // No coordinator on this host: the bridge frees what dead local nodes left.
            if last_clean.elapsed() >= Duration::from_secs(1) {
                liveness::clean_dead(&set)?;
                last_clean = Instant::now();
            }
            if moved == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }
}

#[cfg(test)]
mod tests;
