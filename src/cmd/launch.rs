//! `gentrack launch`, `gentrack join` and `gentrack monitor`: the service set from one config
//! file, on one host or several.
//!
//! `launch` checks the config and that the set's binaries are built, removes what dead processes
//! of an earlier run left in shared memory, then becomes the coordinator process (exec), so
//! SIGINT and SIGTERM reach it directly and it stops the whole set cleanly.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};

use anyhow::Context;
use gentrack_coordinator::processes::{check_binaries, find_binary};
use gentrack_node::SetConfig;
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
    check_binaries(&exe, &config)?;
    let cleaned = gentrack_transport::liveness::clean_dead(&config.set_name())?;
    if args.check {
        let v = serde_json::json!({
            "config": config.path.display().to_string(),
            "set": config.set.name,
            "actors": actors,
            "run_dir": config.set.run_dir.display().to_string(),
            "loop": config.cotrain.is_some(),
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

/// Runs a loop set from `config_path` to its end with the coordinator as a child (forwarding
/// SIGINT/SIGTERM to it, which stops the set cleanly); returns the coordinator's summary.
pub(crate) fn run_loop_set(
    config_path: &std::path::Path,
    actors: Option<usize>,
) -> anyhow::Result<(SetConfig, gentrack_records::RunSummary)> {
    let config = SetConfig::load(config_path)?;
    anyhow::ensure!(
        config.cotrain.is_some(),
        "{}: not a loop config (no [loop] section; see deploy/loop.toml and deploy/experiments)",
        config_path.display()
    );
    let actors = actors.unwrap_or_else(|| config.actor_count());
    let exe = std::env::current_exe().context("locating this binary")?;
    let coordinator = find_binary(&exe, Role::Coordinator)?;
    check_binaries(&exe, &config)?;
    gentrack_transport::liveness::clean_dead(&config.set_name())?;
    let stop = gentrack_node::stop_on_signal()?;
    let mut child = std::process::Command::new(&coordinator)
        .arg("--config")
        .arg(config_path)
        .args(["--actors", &actors.to_string(), "--json"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", coordinator.display()))?;
    let mut forwarded = false;
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) && !forwarded {
            let _ = std::process::Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            forwarded = true;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    let mut text = String::new();
    if let Some(mut out) = child.stdout.take() {
        use std::io::Read;
        out.read_to_string(&mut text)?;
    }
    anyhow::ensure!(
        status.success(),
        "the set failed ({status}); see {}",
        config.set.run_dir.join("logs").display()
    );
    let summary = gentrack_records::parse(text.trim())
        .map_err(|e| anyhow::anyhow!("the coordinator's summary on its stdout: {e}"))?;
    Ok((config, summary))
}

/// One row of the paper's tables: a loop config run to its end through the service set, then
/// its report.
pub fn experiment(args: crate::cli::ExperimentArgs) -> anyhow::Result<()> {
    let path = match args.seed {
        None => args.config.clone(),
        Some(seed) => seeded(&args.config, seed)?,
    };
    let (config, summary) = run_loop_set(&path, args.actors)?;
    if args.no_report {
        if args.json {
            println!("{}", serde_json::json!({ "summary": summary }));
        } else {
            println!(
                "{}: finished; its last tracker and generator are in {}",
                config.set.run_dir.display(),
                config.set.run_dir.join("final").display()
            );
        }
        return Ok(());
    }
    let (report, md) = gentrack_report::build(
        std::slice::from_ref(&config.set.run_dir),
        None,
        Some(gentrack_report::Scale::default()),
    )?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "summary": summary, "report": report })
        );
    } else {
        print!("{md}");
    }
    Ok(())
}

/// A config that `extends` `config` with another seed (the loop's and the tracker's), in a
/// set and run folder of its own; written into that folder, which it returns the path in.
fn seeded(config: &Path, seed: u64) -> anyhow::Result<PathBuf> {
    let base = SetConfig::read_recorded(config)?;
    anyhow::ensure!(
        base.cotrain.is_some(),
        "{}: --seed is for loop configs",
        config.display()
    );
    let abs = std::fs::canonicalize(config).with_context(|| config.display().to_string())?;
    let run_dir = PathBuf::from(format!("{}-s{seed}", base.set.run_dir.display()));
    std::fs::create_dir_all(&run_dir).with_context(|| run_dir.display().to_string())?;
    let path = run_dir.join("experiment.toml");
    let text = format!(
        "# Written by `gentrack experiment --seed {seed}`: {} with seed {seed}.\nextends = \"{}\"\n\n[set]\nname = \"{}-s{seed}\"\nrun_dir = \"{}\"\n\n[tracker]\nseed = {seed}\n\n[loop]\nseed = {seed}\n",
        config.display(),
        abs.display(),
        base.set.name,
        run_dir.display()
    );
    gentrack_atomic::write_bytes(&path, text.as_bytes())?;
    Ok(path)
}

/// This host's actors and a spoke bridge, for a set whose hub runs elsewhere.
pub fn join(args: crate::cli::JoinArgs) -> anyhow::Result<()> {
    let config = SetConfig::load(&args.config)?;
    let spec = gentrack_coordinator::join::JoinSpec {
        hub: args.hub,
        first_id: args.first_id,
        actors: args.actors.unwrap_or_else(|| config.actor_count()),
        link_set: args.link_set,
    };
    let link_set = spec.check(&config)?;
    let exe = std::env::current_exe().context("locating this binary")?;
    find_binary(&exe, Role::Bridge)?;
    let stop = gentrack_node::stop_on_signal()?;
    let mut processes = gentrack_coordinator::processes::Processes::new(&config)?;
    processes
        .extra_args
        .insert(Role::Bridge, spec.bridge_args(&link_set));
    let summary = gentrack_coordinator::join::run(&config, &spec, &mut processes, &stop)?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        eprintln!(
            "joined set `{}` with actors {:?} ({}); logs in {}",
            link_set.as_str(),
            summary.actors,
            summary.stopped_by.map_or("running", |r| r.name()),
            config.set.run_dir.join("logs").display()
        );
    }
    Ok(())
}

pub fn monitor(args: gentrack_monitor::MonitorArgs) -> anyhow::Result<()> {
    Ok(gentrack_monitor::attach(&args)?)
}
