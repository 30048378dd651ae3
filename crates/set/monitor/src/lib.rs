//! The monitor: attaches to a running set at any time (it only subscribes: nothing in the set
//! waits for it), shows per-node rate, queue depth, policy version and health, the learner's
//! iteration, returns, lag and loss counts, and the evaluations, as a refreshing terminal table or
//! as one plain log line a second; detaching drops its subscribers and leaves the set untouched.

use std::collections::BTreeMap;
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gentrack_proto::{Evaluation, EventKind, Heartbeat, LearnerStatus, Phase, Role, SetName};
use gentrack_transport::Ports;

use gentrack_node::NodeError;

/// A node is reported stale when its last heartbeat is older than this.
pub const STALE_AFTER: Duration = Duration::from_secs(2);

/// What the monitor has seen.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct MonitorView {
    pub heartbeats: u64,
    pub nodes: BTreeMap<String, NodeRow>,
    pub learner: Option<LearnerRow>,
    pub evaluations: Vec<EvaluationRow>,
    pub phase: String,
    pub shutdown_seen: bool,
    pub attached_s: f64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct NodeRow {
    pub role: String,
    pub id: u32,
    pub pid: u32,
    pub policy_version: u64,
    pub env_steps: u64,
    pub steps_per_s: f64,
    pub queue_depth: u32,
    pub busy_percent: f64,
    pub jobs_done: u32,
    pub healthy: bool,
    #[serde(skip)]
    seen: Option<Instant>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct LearnerRow {
    pub iteration: u64,
    pub policy_version: u64,
    pub env_steps: u64,
    pub steps_per_s: f64,
    pub mean_episode_return: f64,
    pub mean_episode_length: f64,
    pub dropped_stale_batches: u64,
    pub lost_batches: u64,
    pub kl: f64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct EvaluationRow {
    pub round: u32,
    pub tracker_version: u64,
    pub cases: u32,
    pub sr_percent: f64,
    pub mpjpe_mm: f64,
    pub completion: f64,
}

impl MonitorView {
    fn beat(&mut self, b: &Heartbeat) {
        self.heartbeats += 1;
        let role = b.node_role().map_or("unknown", |r| r.name());
        self.nodes.insert(
            format!("{role}-{}", b.id),
            NodeRow {
                role: role.to_owned(),
                id: b.id,
                pid: b.pid,
                policy_version: b.policy_version,
                env_steps: b.env_steps,
                steps_per_s: b.steps_per_s,
                queue_depth: b.queue_depth,
                busy_percent: 100.0 * b.busy,
                jobs_done: b.jobs_done,
                healthy: true,
                seen: Some(Instant::now()),
            },
        );
    }

    fn learner(&mut self, s: &LearnerStatus) {
        self.learner = Some(LearnerRow {
            iteration: s.iteration,
            policy_version: s.policy_version.0,
            env_steps: s.env_steps,
            steps_per_s: s.steps_per_s,
            mean_episode_return: s.mean_episode_return,
            mean_episode_length: s.mean_episode_length,
            dropped_stale_batches: s.dropped_stale,
            lost_batches: s.lost_batches,
            kl: s.kl,
        });
    }

    fn evaluation(&mut self, e: &Evaluation) {
        if self.evaluations.iter().any(|r| r.round == e.round.0) {
            return;
        }
        self.evaluations.push(EvaluationRow {
            round: e.round.0,
            tracker_version: e.tracker_version.0,
            cases: e.cases,
            sr_percent: e.sr_percent,
            mpjpe_mm: e.mpjpe_mm,
            completion: e.completion,
        });
    }

    fn age(&mut self) {
        for n in self.nodes.values_mut() {
            n.healthy = n.seen.is_some_and(|s| s.elapsed() < STALE_AFTER);
        }
    }

    /// One log line: phase, learner, and per node rate and health.
    pub fn log_line(&self) -> String {
        let mut line = format!("[{:6.1} s] phase {}", self.attached_s, self.phase);
        if let Some(l) = &self.learner {
            line += &format!(
                " | learner it {} v{} {} steps {:.0}/s return {:.2} len {:.1} stale {} lost {}",
                l.iteration,
                l.policy_version,
                l.env_steps,
                l.steps_per_s,
                l.mean_episode_return,
                l.mean_episode_length,
                l.dropped_stale_batches,
                l.lost_batches
            );
        }
        for (name, n) in &self.nodes {
            if n.role == "actor" {
                line += &format!(
                    " | {name} {:.0}/s q{} {:.0}%{}",
                    n.steps_per_s,
                    n.queue_depth,
                    n.busy_percent,
                    if n.healthy { "" } else { " STALE" }
                );
            }
        }
        if let Some(e) = self.evaluations.last() {
            line += &format!(
                " | eval r{} v{} SR {:.1}% MPJPE {:.1} mm",
                e.round, e.tracker_version, e.sr_percent, e.mpjpe_mm
            );
        }
        line
    }

    /// The terminal view.
    pub fn table(&self) -> String {
        let mut out = format!(
            "GenTrack set monitor, attached {:.0} s, phase {}\n\n",
            self.attached_s, self.phase
        );
        out += "node                  pid      version  env steps    steps/s  queue  busy %  jobs  health\n";
        for (name, n) in &self.nodes {
            out += &format!(
                "{name:<21} {:<8} {:>7}  {:>9}  {:>9.0}  {:>5}  {:>6.0}  {:>4}  {}\n",
                n.pid,
                n.policy_version,
                n.env_steps,
                n.steps_per_s,
                n.queue_depth,
                n.busy_percent,
                n.jobs_done,
                if n.healthy { "ok" } else { "STALE" }
            );
        }
        if let Some(l) = &self.learner {
            out += &format!(
                "\nlearner: iteration {}, version {}, {} env steps ({:.0}/s), episode return {:.3}, length {:.1}, KL {:.4}, stale batches dropped {}, lost {}\n",
                l.iteration,
                l.policy_version,
                l.env_steps,
                l.steps_per_s,
                l.mean_episode_return,
                l.mean_episode_length,
                l.kl,
                l.dropped_stale_batches,
                l.lost_batches
            );
        }
        for e in &self.evaluations {
            out += &format!(
                "evaluation round {} (tracker v{}): {} cases, SR {:.1} %, MPJPE {:.1} mm, completion {:.2}\n",
                e.round, e.tracker_version, e.cases, e.sr_percent, e.mpjpe_mm, e.completion
            );
        }
        out
    }
}

/// How the monitor shows what it sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Display {
    /// A table redrawn in place.
    Terminal,
    /// One line a second.
    Log,
    /// Nothing until the end (`--json`).
    Quiet,
}

/// Attaches to `set` until `stop`, the set's shutdown, or `duration`; returns what it saw.
pub fn watch(
    set: &SetName,
    id: u32,
    duration: Option<Duration>,
    display: Display,
    stop: &Arc<AtomicBool>,
    out: &mut dyn Write,
) -> Result<MonitorView, NodeError> {
    let ports = Ports::new(set, Role::Monitor, id)?;
    let heartbeats = ports.heartbeat_subscriber()?;
    let learner = ports.learner_subscriber()?;
    let evaluations = ports.evaluation_subscriber()?;
    let events = ports.event_subscriber()?;
    let started = Instant::now();
    let mut view = MonitorView {
        phase: "unknown (no coordinator heard yet)".into(),
        ..Default::default()
    };
    let mut last_draw = Instant::now();
    let io = |e: std::io::Error| NodeError::Io {
        path: "<monitor output>".into(),
        source: e,
    };
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| started.elapsed() < d) {
        for b in gentrack_transport::drain(&heartbeats)? {
            view.beat(&b);
        }
        if let Some(s) = gentrack_transport::latest(&learner)? {
            view.learner(&s);
        }
        for e in gentrack_transport::drain(&evaluations)? {
            view.evaluation(&e);
        }
        for e in gentrack_transport::drain(&events)? {
            if e.event_kind() == Some(EventKind::Shutdown) {
                view.shutdown_seen = true;
            } else if e.event_kind() == Some(EventKind::Phase) {
                let name = [
                    (Phase::TrackerTraining, "tracker training"),
                    (Phase::Evaluation, "frozen evaluation"),
                    (Phase::Sampling, "sampling candidates"),
                    (Phase::Execution, "executing candidates"),
                    (Phase::GeneratorUpdate, "generator update"),
                    (Phase::Done, "between rounds"),
                ]
                .iter()
                .find(|(p, _)| Some(*p) == e.round_phase())
                .map_or_else(|| format!("phase {}", e.phase), |(_, n)| (*n).to_owned());
                view.phase = format!("{name} (round {})", e.round);
            }
        }
        view.attached_s = started.elapsed().as_secs_f64();
        view.age();
        if view.shutdown_seen {
            break;
        }
        if last_draw.elapsed() >= Duration::from_secs(1) {
            match display {
                Display::Terminal => write!(out, "\x1b[2J\x1b[H{}", view.table()).map_err(io)?,
                Display::Log => writeln!(out, "{}", view.log_line()).map_err(io)?,
                Display::Quiet => {}
            }
            out.flush().map_err(io)?;
            last_draw = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    view.attached_s = started.elapsed().as_secs_f64();
    Ok(view)
}

/// The monitor's flags, shared by `gentrack monitor` and `gentrack-monitor`.
#[derive(Debug, Clone, clap::Args)]
pub struct MonitorArgs {
    /// The set's name (`set.name` in its config).
    #[arg(long)]
    pub set: String,
    /// One plain log line a second instead of the terminal view.
    #[arg(long)]
    pub log: bool,
    /// Detach after this many seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// This monitor's number (several may attach at once).
    #[arg(long, default_value_t = 0)]
    pub id: u32,
    /// Print nothing while attached, then what was seen as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The monitor command: attach to the set, show it as asked, detach on Ctrl-C, after
/// `--seconds`, or at the set's shutdown.
pub fn attach(args: &MonitorArgs) -> Result<(), NodeError> {
    let set = SetName::new(&args.set)?;
    let stop = gentrack_node::stop_on_signal()?;
    let display = match (args.json, args.log) {
        (true, _) => Display::Quiet,
        (false, true) => Display::Log,
        (false, false) => Display::Terminal,
    };
    let duration = args.seconds.map(Duration::from_secs_f64);
    let mut stdout = std::io::stdout();
    let view = watch(&set, args.id, duration, display, &stop, &mut stdout)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&view).expect("a view serialises")
        );
    } else if display == Display::Terminal {
        println!("{}", view.table());
    }
    Ok(())
}
