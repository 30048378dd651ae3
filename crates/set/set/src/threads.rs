//! [`Threads`]: the set's nodes as threads of this process, supervised like real processes, so
//! a test drives a whole set (and kills a node) without building the binaries.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gentrack_coordinator::{Exit, Supervisor};
use gentrack_node::{NodeError, SetConfig};
use gentrack_proto::Role;

type Handle = JoinHandle<Result<(), String>>;

/// The set's nodes as threads of this process (tests).
#[derive(Debug)]
pub struct Threads {
    config: SetConfig,
    running: Vec<(Role, u32, Arc<AtomicBool>, Handle)>,
    /// Starts, by role and id, in order.
    pub starts: Vec<(Role, u32, u32)>,
}

impl Threads {
    pub fn new(config: &SetConfig) -> Threads {
        Threads {
            config: config.clone(),
            running: Vec::new(),
            starts: Vec::new(),
        }
    }

    /// Stops a node abruptly, as if its process died (it ends with a failure).
    pub fn kill(&mut self, role: Role, id: u32) {
        for (r, i, flag, _) in &self.running {
            if *r == role && *i == id {
                flag.store(true, Ordering::Relaxed);
            }
        }
    }
}

impl Supervisor for Threads {
    fn start(&mut self, role: Role, id: u32, incarnation: u32) -> Result<(), NodeError> {
        let (earlier, others): (Vec<_>, Vec<_>) = self
            .running
            .drain(..)
            .partition(|(r, i, _, _)| (*r, *i) == (role, id));
        self.running = others;
        for (_, _, flag, handle) in earlier {
            flag.store(true, Ordering::Relaxed);
            let _ = handle.join();
        }
        let config = self.config.clone();
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        let handle = std::thread::spawn(move || -> Result<(), String> {
            let result = match role {
                Role::Actor => gentrack_actor::Actor::new(&config, id, incarnation)
                    .and_then(|mut a| a.run(&f).map(|_| ())),
                Role::TrackerLearner => {
                    gentrack_tracker_learner::TrackerLearner::new(&config, incarnation)
                        .and_then(|mut l| l.run(&f).map(|_| ()))
                }
                Role::GeneratorLearner => {
                    gentrack_generator_learner::GeneratorLearner::new(&config, incarnation)
                        .and_then(|mut g| g.run(&f))
                }
                other => Err(NodeError::Supervision(format!(
                    "cannot run a {} as a thread",
                    other.name()
                ))),
            };
            match result {
                Err(e) => Err(e.to_string()),
                Ok(()) if f.load(Ordering::Relaxed) => Err("killed".into()),
                Ok(()) => Ok(()),
            }
        });
        self.running.push((role, id, flag, handle));
        self.starts.push((role, id, incarnation));
        Ok(())
    }

    fn exited(&mut self) -> Vec<(Role, u32, Exit)> {
        let mut out = Vec::new();
        let mut keep = Vec::new();
        for (role, id, flag, handle) in self.running.drain(..) {
            if handle.is_finished() {
                let exit = match handle.join() {
                    Ok(Ok(())) => Exit::Clean,
                    Ok(Err(e)) => {
                        eprintln!("{} {id}: {e}", role.name());
                        Exit::Failed
                    }
                    Err(_) => Exit::Failed,
                };
                out.push((role, id, exit));
            } else {
                keep.push((role, id, flag, handle));
            }
        }
        self.running = keep;
        out
    }

    fn stop_all(&mut self, grace: Duration) {
        let start = Instant::now();
        while start.elapsed() < grace && self.running.iter().any(|r| !r.3.is_finished()) {
            std::thread::sleep(Duration::from_millis(20));
        }
        for (_, _, flag, handle) in self.running.drain(..) {
            flag.store(true, Ordering::Relaxed);
            let _ = handle.join();
        }
    }
}
