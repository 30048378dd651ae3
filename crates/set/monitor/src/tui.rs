//! The monitor's terminal view (ratatui): what a person leaves open beside a run. The round and
//! its phase with a progress bar; per node its rate, queue, version, busy share, restarts and
//! health; the tracker-learner's return, episode length and KL and the generator-learner's reward
//! and KL as sparklines; the latest evaluations. It redraws a few times a second and on resize,
//! and quits on q, Esc or Ctrl-C, leaving the set untouched.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gentrack_node::NodeError;
use gentrack_proto::SetName;
use ratatui::Frame;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Cell, Gauge, Paragraph, Row, Sparkline, Table};

use crate::{MonitorView, Subscriptions};

/// How often the view is redrawn while nothing else happens.
const REDRAW: Duration = Duration::from_millis(250);

fn io(e: std::io::Error) -> NodeError {
    NodeError::Io {
        path: "<terminal>".into(),
        source: e,
    }
}

/// Puts the terminal back however the view ends (an error, a panic unwinding through it).
struct Restore;

impl Drop for Restore {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

/// Ends the process once `stop` has been set (SIGHUP, SIGTERM, SIGINT) and the view has not
/// returned within [`HANG_UP_GRACE`]: a closed terminal reads as an endless end-of-file, on
/// which crossterm's event reader spins without returning, so the view's own loop would never
/// see the flag.
struct HangUp {
    done: Arc<AtomicBool>,
}

/// How long the view has to return after a signal before the process ends.
const HANG_UP_GRACE: Duration = Duration::from_secs(1);

impl HangUp {
    fn watch(stop: &Arc<AtomicBool>) -> HangUp {
        let done = Arc::new(AtomicBool::new(false));
        let (stop, finished) = (stop.clone(), done.clone());
        std::thread::spawn(move || {
            while !finished.load(Ordering::Relaxed) {
                if stop.load(Ordering::Relaxed) {
                    std::thread::sleep(HANG_UP_GRACE);
                    if !finished.load(Ordering::Relaxed) {
                        std::process::exit(0);
                    }
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        });
        HangUp { done }
    }
}

impl Drop for HangUp {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Relaxed);
    }
}

/// Shows `set` until q, `stop` or `duration`; returns what it saw.
pub fn run(
    set: &SetName,
    id: u32,
    duration: Option<Duration>,
    stop: &Arc<AtomicBool>,
) -> Result<MonitorView, NodeError> {
    let subs = Subscriptions::open(set, id)?;
    let mut terminal = ratatui::try_init().map_err(io)?;
    let _restore = Restore;
    let _hang_up = HangUp::watch(stop);
    let started = Instant::now();
    let mut view = MonitorView::attached();
    let mut drawn = None::<Instant>;
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| started.elapsed() < d) {
        subs.poll(&mut view)?;
        view.attached_s = started.elapsed().as_secs_f64();
        let mut redraw = drawn.is_none_or(|t| t.elapsed() >= REDRAW);
        if event::poll(Duration::from_millis(20)).map_err(io)? {
            match event::read().map_err(io)? {
                Event::Key(k) if k.kind != KeyEventKind::Release => {
                    let ctrl_c =
                        k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                    if matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) || ctrl_c {
                        break;
                    }
                }
                Event::Resize(..) => redraw = true,
                _ => {}
            }
        }
        if redraw {
            terminal
                .draw(|f| draw(f, &view, set.as_str()))
                .map_err(io)?;
            drawn = Some(Instant::now());
        }
    }
    Ok(view)
}

/// `values` scaled to the sparkline's 1-100 (the lowest still shows as a bar; a flat curve sits
/// in the middle), the newest `width` of them.
fn bars(values: &[f64], width: usize) -> Vec<u64> {
    let tail = &values[values.len().saturating_sub(width)..];
    let (lo, hi) = tail
        .iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(*v), hi.max(*v))
        });
    tail.iter()
        .map(|v| {
            if !v.is_finite() {
                0
            } else if hi > lo {
                1 + (99.0 * (v - lo) / (hi - lo)).round() as u64
            } else {
                50
            }
        })
        .collect()
}

fn title(text: String) -> Block<'static> {
    Block::bordered().title(Span::styled(
        text,
        Style::new().add_modifier(Modifier::BOLD),
    ))
}

fn curve(f: &mut Frame, area: Rect, name: &str, values: &[f64], color: Color) {
    let latest = values
        .last()
        .map_or_else(|| "-".to_owned(), |v| format_number(*v));
    let width = area.width.saturating_sub(2) as usize;
    let data = bars(values, width);
    let spark = Sparkline::default()
        .block(title(format!("{name} {latest}")))
        .data(&data)
        .max(100)
        .style(Style::new().fg(color));
    f.render_widget(spark, area);
}

fn format_number(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-2 || v.abs() >= 1e5) {
        format!("{v:.2e}")
    } else {
        format!("{v:.3}")
    }
}

fn draw(f: &mut Frame, view: &MonitorView, set: &str) {
    let nodes = view.nodes.len() as u16;
    let [header, gauge, table, learner, generator, evaluations] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(3),
        Constraint::Length(nodes.max(1) + 3),
        Constraint::Length(6),
        Constraint::Length(6),
        Constraint::Min(3),
    ])
    .areas(f.area());

    let state = if view.shutdown_seen {
        Span::styled("set shut down", Style::new().fg(Color::Yellow))
    } else {
        Span::raw(view.phase.clone())
    };
    f.render_widget(
        Paragraph::new(Line::from(vec![
            Span::styled(
                format!(
                    "GenTrack monitor · set {set} · attached {:.0} s · ",
                    view.attached_s
                ),
                Style::new().add_modifier(Modifier::BOLD),
            ),
            state,
            Span::raw(" · q quits"),
        ])),
        header,
    );

    let (label, ratio) = match &view.progress {
        Some(p) => (p.headline(), p.ratio().unwrap_or(0.0)),
        None => ("no coordinator heard yet".to_owned(), 0.0),
    };
    f.render_widget(
        Gauge::default()
            .block(title("round".into()))
            .gauge_style(Style::new().fg(Color::Cyan))
            .ratio(ratio)
            .label(label),
        gauge,
    );

    let head = Row::new(
        [
            "node",
            "pid",
            "version",
            "env steps",
            "steps/s",
            "queue",
            "busy %",
            "jobs",
            "restarts",
            "health",
        ]
        .map(|h| Cell::from(h).style(Style::new().add_modifier(Modifier::BOLD))),
    );
    let rows = view.nodes.iter().map(|(name, n)| {
        let health = if n.healthy {
            Cell::from("ok").style(Style::new().fg(Color::Green))
        } else {
            Cell::from("STALE").style(Style::new().fg(Color::Red))
        };
        Row::new(vec![
            Cell::from(name.clone()),
            Cell::from(n.pid.to_string()),
            Cell::from(n.policy_version.to_string()),
            Cell::from(n.env_steps.to_string()),
            Cell::from(format!("{:.0}", n.steps_per_s)),
            Cell::from(n.queue_depth.to_string()),
            Cell::from(format!("{:.0}", n.busy_percent)),
            Cell::from(n.jobs_done.to_string()),
            Cell::from(n.restarts.to_string()),
            health,
        ])
    });
    let widths = [
        Constraint::Length(20),
        Constraint::Length(8),
        Constraint::Length(7),
        Constraint::Length(10),
        Constraint::Length(8),
        Constraint::Length(5),
        Constraint::Length(6),
        Constraint::Length(5),
        Constraint::Length(8),
        Constraint::Length(6),
    ];
    f.render_widget(
        Table::new(rows, widths)
            .header(head)
            .block(title("nodes".into())),
        table,
    );

    let learner_title = match &view.learner {
        Some(l) => format!(
            "tracker-learner · iteration {} · v{} · {} env steps · {:.0}/s · stale {} · lost {}",
            l.iteration,
            l.policy_version,
            l.env_steps,
            l.steps_per_s,
            l.dropped_stale_batches,
            l.lost_batches
        ),
        None => "tracker-learner · no update heard yet".into(),
    };
    let outer = title(learner_title);
    let inner = outer.inner(learner);
    f.render_widget(outer, learner);
    let h = &view.learner_history;
    let [ret, len, kl] = Layout::horizontal([Constraint::Ratio(1, 3); 3]).areas(inner);
    let series = |pick: fn(&crate::LearnerPoint) -> f64| h.iter().map(pick).collect::<Vec<_>>();
    curve(
        f,
        ret,
        "return",
        &series(|p| p.mean_episode_return),
        Color::Green,
    );
    curve(
        f,
        len,
        "length",
        &series(|p| p.mean_episode_length),
        Color::Blue,
    );
    curve(f, kl, "KL", &series(|p| p.kl), Color::Magenta);

    let g = &view.generator;
    let generator_title = match g.last() {
        Some(r) => format!(
            "generator-learner · round {} · {}/{} accepted · Succ {:.1} % · pool {}",
            r.round, r.accepted, r.candidates, r.succ_percent, r.pool_size
        ),
        None => "generator-learner · no round finished yet".into(),
    };
    let outer = title(generator_title);
    let inner = outer.inner(generator);
    f.render_widget(outer, generator);
    let [reward, s_exec, kl] = Layout::horizontal([Constraint::Ratio(1, 3); 3]).areas(inner);
    let rounds = |pick: fn(&crate::GeneratorRow) -> f64| g.iter().map(pick).collect::<Vec<_>>();
    curve(
        f,
        reward,
        "reward",
        &rounds(|r| r.reward_mean),
        Color::Green,
    );
    curve(
        f,
        s_exec,
        "S_exec",
        &rounds(|r| r.s_exec_mean),
        Color::Yellow,
    );
    curve(f, kl, "KL", &rounds(|r| r.kl), Color::Magenta);

    let shown = evaluations.height.saturating_sub(2) as usize;
    let lines: Vec<Line> = view
        .evaluations
        .iter()
        .rev()
        .take(shown)
        .rev()
        .map(|e| Line::from(e.line()))
        .collect();
    f.render_widget(
        Paragraph::new(lines).block(title(format!(
            "evaluations ({}, newest last)",
            view.evaluations.len()
        ))),
        evaluations,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    #[test]
    fn bars_span_the_range_and_keep_the_newest() {
        assert_eq!(bars(&[0.0, 1.0, 2.0], 10), [1, 51, 100]);
        assert_eq!(bars(&[5.0, 0.0, 1.0, 2.0], 3), [1, 51, 100]);
        assert_eq!(bars(&[3.0, 3.0], 5), [50, 50]);
        assert_eq!(bars(&[f64::NAN, 1.0, 2.0], 5), [0, 1, 100]);
        assert!(bars(&[], 5).is_empty());
    }

    fn screen(view: &MonitorView, width: u16, height: u16) -> String {
        let mut t = Terminal::new(TestBackend::new(width, height)).unwrap();
        t.draw(|f| draw(f, view, "demo")).unwrap();
        let buffer = t.backend().buffer().clone();
        (0..height)
            .map(|y| {
                (0..width)
                    .map(|x| buffer[(x, y)].symbol().to_owned())
                    .collect::<String>()
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn the_view_shows_progress_nodes_curves_and_evaluations_at_any_size() {
        let mut view = MonitorView::attached();
        view.progress(&gentrack_proto::Progress {
            round: gentrack_proto::Round(2),
            rounds: 3,
            phase: gentrack_proto::Phase::TrackerTraining.code(),
            done: 1_000,
            total: 4_000,
            restarts: 1,
            ..Default::default()
        });
        view.beat(&gentrack_proto::Heartbeat {
            role: gentrack_proto::Role::Actor.code(),
            id: 1,
            pid: 42,
            steps_per_s: 900.0,
            busy: 0.5,
            ..Default::default()
        });
        for it in 1..=5u64 {
            view.learner(&gentrack_proto::LearnerStatus {
                iteration: it,
                mean_episode_return: it as f64,
                ..Default::default()
            });
        }
        view.generator_round(&gentrack_proto::GeneratorStatus {
            round: gentrack_proto::Round(1),
            candidates: 32,
            accepted: 31,
            reward_mean: 1.86,
            ..Default::default()
        });
        view.evaluation(&gentrack_proto::Evaluation {
            round: gentrack_proto::Round(1),
            cases: 5,
            sr_percent: 60.0,
            ..Default::default()
        });
        for (w, h) in [(120, 40), (80, 30)] {
            let s = screen(&view, w, h);
            for needle in [
                "round 2 of 3 · tracker training · 1000 of 4000 env steps · 1 restart",
                "actor-1",
                "return 5.000",
                "generator-learner · round 1 · 31/32 accepted",
                "reward 1.860",
                "evaluation round 1",
            ] {
                assert!(s.contains(needle), "{needle} missing at {w}x{h}:\n{s}");
            }
        }
        assert_eq!(view.progress.as_ref().and_then(|p| p.ratio()), Some(0.25));
    }
}
