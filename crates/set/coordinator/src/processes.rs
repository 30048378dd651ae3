//! [`Processes`], the [`Supervisor`] of real processes: starts the set's binaries (one log file
//! each, optionally pinned to a core); what `gentrack launch` and `gentrack-coordinator` use.
//! (`gentrack_set::Threads` runs the same library code as threads of one process, for tests.)

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use gentrack_node::{NodeError, SetConfig, io};
use gentrack_proto::Role;

use crate::{Exit, Supervisor};

/// The binary of a supervised role.
pub fn binary_name(role: Role) -> &'static str {
    match role {
        Role::Actor => "gentrack-actor",
        Role::TrackerLearner => "gentrack-tracker-learner",
        Role::Coordinator => "gentrack-coordinator",
        Role::GeneratorLearner => "gentrack-generator-learner",
        Role::Monitor => "gentrack-monitor",
        Role::Bridge => "gentrack-bridge",
    }
}

/// Finds a service binary beside `exe` (a test executable in `deps/` looks one folder up).
pub fn find_binary(exe: &Path, role: Role) -> Result<PathBuf, NodeError> {
    let name = binary_name(role);
    let dir = exe.parent().unwrap_or(Path::new("."));
    for d in [Some(dir), dir.parent()].into_iter().flatten() {
        let candidate = d.join(name);
        if candidate.is_file() {
            return Ok(candidate);
        }
    }
    Err(NodeError::Supervision(format!(
        "{name} is not beside {}: build the set with `cargo build --workspace --bins`",
        exe.display()
    )))
}

/// Checks that every binary a set of `config` starts is beside `exe`, before anything starts.
pub fn check_binaries(exe: &Path, config: &SetConfig) -> Result<(), NodeError> {
    let mut roles = vec![Role::Actor, Role::TrackerLearner];
    if config.bridge.is_some() {
        roles.push(Role::Bridge);
    }
    if config.cotrain.is_some() {
        roles.push(Role::GeneratorLearner);
    }
    for role in roles {
        find_binary(exe, role)?;
    }
    Ok(())
}

/// Real processes.
#[derive(Debug)]
pub struct Processes {
    pub config_path: PathBuf,
    pub log_dir: PathBuf,
    pub pin: bool,
    /// Arguments a role's processes get after `--config`, `--id` and `--incarnation`.
    pub extra_args: std::collections::HashMap<Role, Vec<String>>,
    exe: PathBuf,
    children: Vec<(Role, u32, Child)>,
}

impl Processes {
    pub fn new(config: &SetConfig) -> Result<Processes, NodeError> {
        let log_dir = config.set.run_dir.join("logs");
        std::fs::create_dir_all(&log_dir).map_err(io(&log_dir))?;
        let exe = std::env::current_exe().map_err(io(Path::new("<current exe>")))?;
        check_binaries(&exe, config)?;
        Ok(Processes {
            config_path: config.path.clone(),
            log_dir,
            pin: config.actors.pin,
            extra_args: Default::default(),
            exe,
            children: Vec::new(),
        })
    }

    /// The pids of the running children, by role and id.
    pub fn pids(&self) -> Vec<(Role, u32, u32)> {
        self.children
            .iter()
            .map(|(r, i, c)| (*r, *i, c.id()))
            .collect()
    }
}

impl Supervisor for Processes {
    fn start(&mut self, role: Role, id: u32, incarnation: u32) -> Result<(), NodeError> {
        let bin = find_binary(&self.exe, role)?;
        self.children.retain_mut(|(r, i, child)| {
            if (*r, *i) != (role, id) {
                return true;
            }
            // Dead already (the registry said so) or as good as: reaped here, not reported.
            let _ = child.kill();
            let _ = child.wait();
            false
        });
        let log = self.log_dir.join(format!("{}-{id}.log", role.name()));
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .map_err(io(&log))?;
        let err = file.try_clone().map_err(io(&log))?;
        let mut cmd = Command::new(&bin);
        cmd.arg("--config")
            .arg(&self.config_path)
            .args([
                "--id",
                &id.to_string(),
                "--incarnation",
                &incarnation.to_string(),
            ])
            .args(self.extra_args.get(&role).into_iter().flatten())
            .stdin(Stdio::null())
            .stdout(file)
            .stderr(err);
        if self.pin && role == Role::Actor {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            cmd.args(["--pin-core", &(id as usize % cores).to_string()]);
        }
        let child = cmd
            .spawn()
            .map_err(|e| NodeError::Supervision(format!("starting {}: {e}", bin.display())))?;
        self.children.push((role, id, child));
        Ok(())
    }

    fn exited(&mut self) -> Vec<(Role, u32, Exit)> {
        let mut out = Vec::new();
        self.children
            .retain_mut(|(role, id, child)| match child.try_wait() {
                Ok(Some(status)) => {
                    out.push((
                        *role,
                        *id,
                        if status.success() {
                            Exit::Clean
                        } else {
                            Exit::Failed
                        },
                    ));
                    false
                }
                Ok(None) => true,
                Err(_) => {
                    out.push((*role, *id, Exit::Failed));
                    false
                }
            });
        out
    }

    fn stop_all(&mut self, grace: Duration) {
        let start = Instant::now();
        while start.elapsed() < grace && !self.children.is_empty() {
            self.exited();
            std::thread::sleep(Duration::from_millis(20));
        }
        for (role, id, child) in &mut self.children {
            eprintln!(
                "coordinator: {} {id} did not stop within {grace:?}; killing it",
                role.name()
            );
            let _ = child.kill();
            let _ = child.wait();
        }
        self.children.clear();
    }
}
