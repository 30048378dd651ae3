//! What every worker node's loop does around its own work (actors, tracker-learner,
//! generator-learner): stop on the flag, on the coordinator's shutdown event or on its death;
//! count the time spent working; say when a heartbeat is due and how busy the node was since
//! the last one.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gentrack_proto::{Event, EventKind};
use gentrack_transport::Sub;
use gentrack_transport::liveness::CoordinatorWatch;

use crate::{NodeError, heartbeat_every};

/// One node's loop bookkeeping.
#[derive(Debug)]
pub struct NodeLoop<'a> {
    /// The node as its log lines name it (`actor 1`, `tracker-learner`).
    who: String,
    stop: &'a AtomicBool,
    coordinator: CoordinatorWatch,
    last_beat: Instant,
    busy_total: Duration,
    busy_at_beat: Duration,
}

/// How busy a node was, as its heartbeat says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Busy {
    /// Share of the window since the last heartbeat spent working (0-1).
    pub share: f64,
    /// Seconds spent working since the node started.
    pub total_s: f64,
    /// The window's length.
    pub window_s: f64,
}

impl<'a> NodeLoop<'a> {
    /// The first heartbeat is due at once.
    pub fn new(
        who: impl Into<String>,
        set: &gentrack_proto::SetName,
        stop: &'a AtomicBool,
    ) -> Self {
        NodeLoop {
            who: who.into(),
            stop,
            coordinator: CoordinatorWatch::new(set),
            last_beat: Instant::now() - heartbeat_every(),
            busy_total: Duration::ZERO,
            busy_at_beat: Duration::ZERO,
        }
    }

    /// Begins a pass: the coordinator's events since the last one, or `None` when the node must
    /// stop (the flag, a shutdown event, or a coordinator that is gone).
    pub fn begin(&mut self, events: &Sub<Event>) -> Result<Option<Vec<Event>>, NodeError> {
        if self.stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        if self.coordinator.gone()? {
            eprintln!("{}: the coordinator is gone; stopping", self.who);
            return Ok(None);
        }
        let events = gentrack_transport::drain(events)?;
        if events
            .iter()
            .any(|e| e.event_kind() == Some(EventKind::Shutdown))
        {
            return Ok(None);
        }
        Ok(Some(events))
    }

    /// The node worked from `since` until now.
    pub fn worked(&mut self, since: Instant) {
        self.busy_total += since.elapsed();
    }

    pub fn beat_due(&self) -> bool {
        self.last_beat.elapsed() >= heartbeat_every()
    }

    /// How busy the node was since the last heartbeat; the next window starts now.
    pub fn beat(&mut self) -> Busy {
        let window_s = self.last_beat.elapsed().as_secs_f64().max(1e-9);
        let busy = Busy {
            share: ((self.busy_total - self.busy_at_beat).as_secs_f64() / window_s).min(1.0),
            total_s: self.busy_total.as_secs_f64(),
            window_s,
        };
        self.busy_at_beat = self.busy_total;
        self.last_beat = Instant::now();
        busy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn busy_shares_are_of_the_window_since_the_last_beat() {
        let stop = AtomicBool::new(false);
        let set = gentrack_proto::SetName::new("node-loop").unwrap();
        let mut l = NodeLoop::new("test", &set, &stop);
        assert!(l.beat_due(), "the first heartbeat is due at once");
        l.beat();
        assert!(!l.beat_due());
        let start = Instant::now();
        std::thread::sleep(Duration::from_millis(30));
        l.worked(start);
        std::thread::sleep(Duration::from_millis(30));
        let b = l.beat();
        // Worked part of the window, at least the 30 ms slept inside it.
        assert!(b.share > 0.0 && b.share < 1.0, "{b:?}");
        assert!(b.total_s >= 0.03 && b.window_s >= b.total_s, "{b:?}");
        // Nothing worked in the next window.
        std::thread::sleep(Duration::from_millis(10));
        let b = l.beat();
        assert_eq!(b.share, 0.0);
    }
}
