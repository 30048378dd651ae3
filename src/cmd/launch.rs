//! `gentrack launch` and `gentrack monitor`: the service set from one config file.
//!
//! `launch` checks the config and that the set's binaries are built, removes what dead processes
//! of an earlier run left in shared memory, then becomes the coordinator process (exec), so
//! SIGINT and SIGTERM reach it directly and it stops the whole set cleanly.

use std::os::unix::process::CommandExt;

use anyhow::Context;
use gentrack_nodes::SetConfig;
use gentrack_nodes::supervisor::find_binary;
use gentrack_proto::Role;

use crate::cli::LaunchArgs;

pub fn launch(args: LaunchArgs) -> anyhow::Result<()> {
    let config = SetConfig::load(&args.config)?;
    let actors = args.actors.unwrap_or_else(|| config.actor_count());
    anyhow::ensure!(
        (1..=gentrack_proto::MAX_ACTORS).contains(&actors),
        "--actors {actors}: 1-{} are possible",
        gentrack_proto::MAX_ACTORS
    );
    let exe = std::env::current_exe().context("locating this binary")?;
    let coordinator = find_binary(&exe, Role::Coordinator)?;
    for role in [Role::Actor, Role::TrackerLearner] {
        find_binary(&exe, role)?;
    }
    let cleaned = gentrack_transport::liveness::clean_dead(&config.set_name())?;
    if args.check {
        let v = serde_json::json!({
            "config": config.path.display().to_string(),
            "set": config.set.name,
            "actors": actors,
            "dead_nodes_cleaned": cleaned.len(),
            "coordinator": coordinator.display().to_string(),
        });
        println!("{v}");
        return Ok(());
    }
    let mut cmd = std::process::Command::new(&coordinator);
    cmd.arg("--config")
        .arg(&args.config)
        .args(["--actors", &actors.to_string()]);
    if args.json {
        cmd.arg("--json");
    }
    let err = cmd.exec();
    Err(err).with_context(|| format!("starting {}", coordinator.display()))
}

pub fn monitor(args: gentrack_nodes::monitor::MonitorArgs) -> anyhow::Result<()> {
    Ok(gentrack_nodes::monitor::attach(&args)?)
}
