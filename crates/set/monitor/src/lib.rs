//! The monitor: attaches to a running set at any time (it only subscribes: nothing in the set
//! waits for it), shows the round and its phase's progress, per-node rate, queue depth, policy
//! version, busy share, restarts and health, the tracker-learner's return, length and KL and the
//! generator-learner's reward and KL as they evolve, lost batches and the evaluations: as a
//! terminal view a person can leave open ([`tui`]), as one plain log line a second, or as one
//! JSON object at the end; detaching drops its subscribers and leaves the set untouched.

use std::collections::BTreeMap;
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gentrack_proto::{
    Evaluation, Event, EventKind, GeneratorStatus, Heartbeat, LearnerStatus, Phase, Progress, Role,
    SetName,
};
use gentrack_transport::{Ports, Sub};

use gentrack_node::NodeError;

pub mod tui;

/// A node is reported stale when its last heartbeat is older than this.
pub const STALE_AFTER: Duration = Duration::from_secs(2);
/// Rates and busy shares are taken over this much of a node's latest heartbeats.
pub const RATE_WINDOW: Duration = Duration::from_secs(5);
/// Learner updates kept for the curves (the newest; a sparkline shows what fits its width).
pub const HISTORY: usize = 1024;

/// What the monitor has seen.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct MonitorView {
    pub heartbeats: u64,
    pub nodes: BTreeMap<String, NodeRow>,
    pub learner: Option<LearnerRow>,
    /// One point per learner update seen, oldest first (at most [`HISTORY`]).
    pub learner_history: Vec<LearnerPoint>,
    /// One row per generator round finished (those before the monitor attached: the latest only).
    pub generator: Vec<GeneratorRow>,
    pub progress: Option<ProgressRow>,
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
    /// Over the last [`RATE_WINDOW`] of its heartbeats.
    pub steps_per_s: f64,
    pub queue_depth: u32,
    /// Share of the last [`RATE_WINDOW`] the node spent working.
    pub busy_percent: f64,
    pub jobs_done: u32,
    /// Times this node came back under a new pid while the monitor watched.
    pub restarts: u32,
    pub healthy: bool,
    #[serde(skip)]
    seen: Option<Instant>,
    /// This process's recent heartbeats: when, env steps, busy seconds.
    #[serde(skip)]
    samples: Vec<(Instant, u64, f64)>,
}

/// One tracker-learner update, for the curves.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LearnerPoint {
    pub iteration: u64,
    pub mean_episode_return: f64,
    pub mean_episode_length: f64,
    pub kl: f64,
}

/// A finished generator round.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GeneratorRow {
    pub round: u32,
    pub candidates: u32,
    pub accepted: u32,
    pub reward_mean: f64,
    pub s_exec_mean: f64,
    pub succ_percent: f64,
    pub kl: f64,
    pub loss: f64,
    pub rehearsal_loss: f64,
    pub pool_size: u32,
}

/// Where the set is, from the coordinator.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProgressRow {
    /// 0 of 0 for a tracker-only set.
    pub round: u32,
    pub rounds: u32,
    pub phase: String,
    /// The phase's work: `done` of `total` `unit` (0 of 0 while nothing is counted).
    pub done: u64,
    pub total: u64,
    pub unit: String,
    /// Every restart the coordinator's supervision made.
    pub restarts: u32,
}

impl ProgressRow {
    /// `done / total` in 0-1, or `None` where the phase has no count.
    pub fn ratio(&self) -> Option<f64> {
        (self.total > 0).then(|| (self.done as f64 / self.total as f64).clamp(0.0, 1.0))
    }
}

/// What a person calls a phase.
pub fn phase_name(phase: Phase) -> &'static str {
    match phase {
        Phase::TrackerTraining => "tracker training",
        Phase::Evaluation => "frozen evaluation",
        Phase::Sampling => "sampling candidates",
        Phase::Execution => "executing candidates",
        Phase::GeneratorUpdate => "generator update",
        Phase::Done => "between rounds",
    }
}

/// The unit of a phase's `done` / `total` in [`Progress`].
fn phase_unit(phase: Phase) -> &'static str {
    match phase {
        Phase::TrackerTraining => "env steps",
        Phase::Evaluation | Phase::Execution => "jobs",
        Phase::Sampling | Phase::GeneratorUpdate | Phase::Done => "",
    }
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
        let name = format!("{role}-{}", b.id);
        let now = Instant::now();
        let (restarts, mut samples) = match self.nodes.remove(&name) {
            // A new pid is a new process: its counters start again.
            Some(n) if n.pid != b.pid => (n.restarts + 1, Vec::new()),
            Some(n) => (n.restarts, n.samples),
            None => (0, Vec::new()),
        };
        samples.retain(|(t, ..)| now.duration_since(*t) <= RATE_WINDOW);
        samples.push((now, b.env_steps, b.busy_s));
        // Over the window where it spans long enough; a heartbeat's own figures cover its last
        // quarter second only, which is all waiting or all work.
        let (steps_per_s, busy_percent) = match samples.first() {
            Some((t0, steps0, busy0)) if now.duration_since(*t0) >= RATE_WINDOW / 4 => {
                let span = now.duration_since(*t0).as_secs_f64();
                (
                    b.env_steps.saturating_sub(*steps0) as f64 / span,
                    (100.0 * (b.busy_s - busy0) / span).clamp(0.0, 100.0),
                )
            }
            _ => (b.steps_per_s, 100.0 * b.busy),
        };
        self.nodes.insert(
            name,
            NodeRow {
                role: role.to_owned(),
                id: b.id,
                pid: b.pid,
                policy_version: b.policy_version,
                env_steps: b.env_steps,
                steps_per_s,
                queue_depth: b.queue_depth,
                busy_percent,
                jobs_done: b.jobs_done,
                restarts,
                healthy: true,
                seen: Some(now),
                samples,
            },
        );
    }

    fn learner(&mut self, s: &LearnerStatus) {
        let new_update = self
            .learner_history
            .last()
            .is_none_or(|p| p.iteration != s.iteration);
        if new_update && s.iteration > 0 {
            if self.learner_history.len() == HISTORY {
                self.learner_history.remove(0);
            }
            self.learner_history.push(LearnerPoint {
                iteration: s.iteration,
                mean_episode_return: s.mean_episode_return,
                mean_episode_length: s.mean_episode_length,
                kl: s.kl,
            });
        }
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

    fn generator_round(&mut self, g: &GeneratorStatus) {
        if g.round.0 == 0 || self.generator.iter().any(|r| r.round == g.round.0) {
            return;
        }
        self.generator.push(GeneratorRow {
            round: g.round.0,
            candidates: g.candidates,
            accepted: g.accepted,
            reward_mean: g.reward_mean,
            s_exec_mean: g.s_exec_mean,
            succ_percent: g.succ_percent,
            kl: g.kl,
            loss: g.loss,
            rehearsal_loss: g.rehearsal_loss,
            pool_size: g.pool_size,
        });
        self.generator.sort_by_key(|r| r.round);
    }

    fn progress(&mut self, p: &Progress) {
        let phase = p.round_phase();
        self.progress = Some(ProgressRow {
            round: p.round.0,
            rounds: p.rounds,
            phase: phase.map_or_else(|| format!("phase {}", p.phase), |f| phase_name(f).into()),
            done: p.done,
            total: p.total,
            unit: phase.map_or("", phase_unit).into(),
            restarts: p.restarts,
        });
    }

    fn event(&mut self, e: &Event) {
        match e.event_kind() {
            Some(EventKind::Shutdown) => self.shutdown_seen = true,
            Some(EventKind::Phase) => {
                let name = e
                    .round_phase()
                    .map_or_else(|| format!("phase {}", e.phase), |p| phase_name(p).into());
                self.phase = format!("{name} (round {})", e.round.0);
            }
            Some(EventKind::Judge) | None => {}
        }
    }

    fn age(&mut self) {
        for n in self.nodes.values_mut() {
            n.healthy = n.seen.is_some_and(|s| s.elapsed() < STALE_AFTER);
        }
    }

    /// One log line: phase, learner, and per node rate and health.
    pub fn log_line(&self) -> String {
        let mut line = format!("[{:6.1} s] phase {}", self.attached_s, self.phase);
        if let Some(p) = &self.progress {
            if p.rounds > 0 {
                line += &format!(" | round {}/{}", p.round, p.rounds);
            }
            if p.total > 0 {
                line += &format!(" {}/{} {}", p.done, p.total, p.unit);
            }
            if p.restarts > 0 {
                line += &format!(" restarts {}", p.restarts);
            }
        }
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
        if let Some(g) = self.generator.last() {
            line += &format!(
                " | generator r{} reward {:.3} KL {:.2e} accepted {}/{}",
                g.round, g.reward_mean, g.kl, g.accepted, g.candidates
            );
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
            "GenTrack set monitor, attached {:.0} s, phase {}\n",
            self.attached_s, self.phase
        );
        if let Some(p) = &self.progress {
            out += &format!("{}\n", p.headline());
        }
        out += "\nnode                  pid      version  env steps    steps/s  queue  busy %  jobs  restarts  health\n";
        for (name, n) in &self.nodes {
            out += &format!(
                "{name:<21} {:<8} {:>7}  {:>9}  {:>9.0}  {:>5}  {:>6.0}  {:>4}  {:>8}  {}\n",
                n.pid,
                n.policy_version,
                n.env_steps,
                n.steps_per_s,
                n.queue_depth,
                n.busy_percent,
                n.jobs_done,
                n.restarts,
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
        for g in &self.generator {
            out += &format!("{}\n", g.line());
        }
        for e in &self.evaluations {
            out += &format!("{}\n", e.line());
        }
        out
    }
}

impl ProgressRow {
    /// "round 2 of 3 · tracker training · 2480 of 4000 env steps · 1 restart".
    pub fn headline(&self) -> String {
        let mut s = if self.rounds > 0 {
            format!("round {} of {} · {}", self.round, self.rounds, self.phase)
        } else {
            self.phase.clone()
        };
        if self.total > 0 {
            s += &format!(" · {} of {} {}", self.done, self.total, self.unit);
        }
        match self.restarts {
            0 => {}
            1 => s += " · 1 restart",
            n => s += &format!(" · {n} restarts"),
        }
        s
    }
}

impl GeneratorRow {
    pub fn line(&self) -> String {
        format!(
            "generator round {}: {}/{} accepted, reward {:.3}, S_exec {:.3}, Succ {:.1} %, KL {:.2e}, loss {:.4}, pool {}",
            self.round,
            self.accepted,
            self.candidates,
            self.reward_mean,
            self.s_exec_mean,
            self.succ_percent,
            self.kl,
            self.loss,
            self.pool_size
        )
    }
}

impl EvaluationRow {
    pub fn line(&self) -> String {
        format!(
            "evaluation round {} (tracker v{}): {} cases, SR {:.1} %, MPJPE {:.1} mm, completion {:.2}",
            self.round,
            self.tracker_version,
            self.cases,
            self.sr_percent,
            self.mpjpe_mm,
            self.completion
        )
    }
}

/// How the monitor shows what it sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Display {
    /// The terminal view ([`tui`]).
    Terminal,
    /// One line a second.
    Log,
    /// Nothing until the end (`--json`).
    Quiet,
}

/// The monitor's subscriptions to a set; only subscribers, so nothing in the set waits for it.
pub struct Subscriptions {
    heartbeats: Sub<Heartbeat>,
    learner: Sub<LearnerStatus>,
    evaluations: Sub<Evaluation>,
    events: Sub<Event>,
    progress: Sub<Progress>,
    generator: Sub<GeneratorStatus>,
    // Declared last: the subscribers go before the node that owns them.
    _ports: Ports,
}

impl std::fmt::Debug for Subscriptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Subscriptions").finish_non_exhaustive()
    }
}

impl Subscriptions {
    pub fn open(set: &SetName, id: u32) -> Result<Subscriptions, NodeError> {
        let ports = Ports::new(set, Role::Monitor, id)?;
        Ok(Subscriptions {
            heartbeats: ports.heartbeat_subscriber()?,
            learner: ports.learner_subscriber()?,
            evaluations: ports.evaluation_subscriber()?,
            events: ports.event_subscriber()?,
            progress: ports.progress_subscriber()?,
            generator: ports.generator_status_subscriber()?,
            _ports: ports,
        })
    }

    /// Everything that arrived since the last call, into `view`.
    pub fn poll(&self, view: &mut MonitorView) -> Result<(), NodeError> {
        for b in gentrack_transport::drain(&self.heartbeats)? {
            view.beat(&b);
        }
        for s in gentrack_transport::drain(&self.learner)? {
            view.learner(&s);
        }
        for e in gentrack_transport::drain(&self.evaluations)? {
            view.evaluation(&e);
        }
        for e in gentrack_transport::drain(&self.events)? {
            view.event(&e);
        }
        if let Some(p) = gentrack_transport::latest(&self.progress)? {
            view.progress(&p);
        }
        for g in gentrack_transport::drain(&self.generator)? {
            view.generator_round(&g);
        }
        view.age();
        Ok(())
    }
}

impl MonitorView {
    fn attached() -> MonitorView {
        MonitorView {
            phase: "unknown (no coordinator heard yet)".into(),
            ..Default::default()
        }
    }
}

/// Attaches to `set` until `stop`, the set's shutdown, or `duration`, printing a line a second
/// (`Display::Log`), the text table redrawn (`Display::Terminal`; the full terminal view is
/// [`tui::run`]) or nothing (`Display::Quiet`); returns what it saw.
pub fn watch(
    set: &SetName,
    id: u32,
    duration: Option<Duration>,
    display: Display,
    stop: &Arc<AtomicBool>,
    out: &mut dyn Write,
) -> Result<MonitorView, NodeError> {
    let subs = Subscriptions::open(set, id)?;
    let started = Instant::now();
    let mut view = MonitorView::attached();
    let mut last_draw = Instant::now();
    let io = |e: std::io::Error| NodeError::Io {
        path: "<monitor output>".into(),
        source: e,
    };
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| started.elapsed() < d) {
        subs.poll(&mut view)?;
        view.attached_s = started.elapsed().as_secs_f64();
        if view.shutdown_seen {
            break;
        }
        if last_draw.elapsed() >= Duration::from_secs(1) {
            match display {
                Display::Log => writeln!(out, "{}", view.log_line()).map_err(io)?,
                Display::Terminal => write!(out, "\x1b[2J\x1b[H{}", view.table()).map_err(io)?,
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
    /// One plain log line a second instead of the terminal view (for files and CI).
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

/// The monitor command: attach to the set and show it as asked. The terminal view stays until
/// q (or Ctrl-C, or `--seconds`), also after the set shut down; the log and JSON forms detach at
/// the set's shutdown too. Where standard output is not a terminal, the view falls back to the log.
pub fn attach(args: &MonitorArgs) -> Result<(), NodeError> {
    use std::io::IsTerminal;
    let set = SetName::new(&args.set)?;
    let stop = gentrack_node::stop_on_signal()?;
    let mut display = match (args.json, args.log) {
        (true, _) => Display::Quiet,
        (false, true) => Display::Log,
        (false, false) => Display::Terminal,
    };
    if display == Display::Terminal && !std::io::stdout().is_terminal() {
        eprintln!(
            "gentrack monitor: standard output is not a terminal; printing log lines (--log)"
        );
        display = Display::Log;
    }
    let duration = args.seconds.map(Duration::from_secs_f64);
    let view = if display == Display::Terminal {
        tui::run(&set, args.id, duration, &stop)?
    } else {
        watch(
            &set,
            args.id,
            duration,
            display,
            &stop,
            &mut std::io::stdout(),
        )?
    };
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&view).expect("a view serialises")
        );
    } else if display == Display::Terminal {
        // The view lived on the alternate screen: leave its last state in the scrollback.
        println!("{}", view.table());
    }
    Ok(())
}
