//! `gentrack bench tracker`: where a training iteration's time goes, on one core and on all.
//!
//! Each core count runs in its own process (this binary with `--worker`), because candle's thread
//! pool is sized once per process: `RAYON_NUM_THREADS` and the physics threads are both set to it.

use std::process::Command;

use anyhow::Context;
use gentrack_ppo::{Ppo, PpoConfig};
use gentrack_tracking::train::spec_net;
use serde_json::{Value, json};

use crate::cli::BenchTrackerArgs;

/// Peak resident memory of this process (MiB), from /proc/self/status.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn worker(args: &BenchTrackerArgs) -> anyhow::Result<Value> {
    let setup = super::train::training_setup(
        &args.pool,
        &args.library,
        args.robots,
        0,
        "rapier",
        Some(args.threads),
    )?;
    let mut env = setup.env;
    let mut net = spec_net();
    if let Some(h) = &args.hidden {
        net.hidden = h.clone();
    }
    let device = gentrack_policy::candle_device();
    let policy = gentrack_policy::ActorCritic::new(net.clone(), &device, 0)?;
    let config = PpoConfig::default();
    let mut ppo = Ppo::new(policy, config.clone(), 0)?;
    ppo.iterate(&mut env)?;
    let (mut steps, mut physics, mut simulate, mut collect, mut update) = (0, 0.0, 0.0, 0.0, 0.0);
    for _ in 0..args.iterations.max(1) {
        let s = ppo.iterate(&mut env)?;
        steps += s.env_steps;
        physics += s.physics_s;
        simulate += s.simulate_s;
        collect += s.collect_s;
        update += s.update_s;
    }
    // The roofline: how fast this device multiplies matrices of a minibatch's shapes, and what
    // the networks' arithmetic alone would then cost per environment step.
    let minibatch = (args.robots * config.steps_per_env / config.minibatches.max(1)).max(1);
    let first = net.hidden.first().copied().unwrap_or(net.actions);
    let second = net.hidden.get(1).copied().unwrap_or(first);
    let ceiling = gentrack_policy::matmul_gflops(&device, minibatch, net.actor_obs, first, 0.5)?
        .max(gentrack_policy::matmul_gflops(
            &device, minibatch, first, second, 0.5,
        )?);
    let (actor, critic) = net.macs_per_sample();
    let forward_flop = 2.0 * (actor + critic) as f64;
    // Backward is two products per forward one; every sample passes `epochs` times.
    let update_flop = 3.0 * forward_flop * config.epochs as f64 * steps as f64;
    let inference_flop = forward_flop * steps as f64;
    let floor_s = (update_flop + inference_flop) / (ceiling * 1e9);
    Ok(json!({
        "cores": args.threads, "robots": args.robots, "env_steps": steps,
        "physics_s": physics, "task_s": simulate - physics, "inference_s": collect - simulate,
        "update_s": update, "peak_rss_mib": peak_rss_mib(),
        "matmul_ceiling_gflop_per_s": ceiling,
        "update_gflop_per_s": update_flop / update.max(1e-9) / 1e9,
        "network_flop_per_env_step": (update_flop + inference_flop) / steps.max(1) as f64,
        "overhead_at_ceiling_percent": 100.0 * (floor_s + simulate - physics) / physics.max(1e-9),
    }))
}

pub fn run(args: BenchTrackerArgs) -> anyhow::Result<()> {
    if args.worker {
        super::print_json(&worker(&args)?);
        return Ok(());
    }
    let cores = super::core_counts(&args.cores)?;
    let exe = std::env::current_exe().context("locating this binary")?;
    let mut rows = Vec::new();
    for &c in &cores {
        let mut cmd = Command::new(&exe);
        cmd.args(["bench", "tracker", "--worker", "--json"])
            .args(["--pool", &args.pool])
            .args(["--robots", &args.robots.to_string()])
            .args(["--iterations", &args.iterations.to_string()])
            .args(["--threads", &c.to_string()])
            .env("RAYON_NUM_THREADS", c.to_string());
        if let Some(h) = &args.hidden {
            let h: Vec<String> = h.iter().map(usize::to_string).collect();
            cmd.args(["--hidden", &h.join(",")]);
        }
        if let Some(lib) = &args.library.library {
            cmd.arg("--library").arg(lib);
        }
        let out = cmd.output().context("running a bench worker")?;
        anyhow::ensure!(
            out.status.success(),
            "bench worker on {c} cores failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let mut row: Value =
            serde_json::from_slice(&out.stdout).context("reading a bench worker")?;
        let parts = ["physics_s", "task_s", "inference_s", "update_s"]
            .map(|k| (k, row[k].as_f64().unwrap_or(0.0)));
        let total: f64 = parts.iter().map(|(_, v)| v).sum::<f64>().max(1e-9);
        let physics = parts[0].1.max(1e-9);
        let steps = row["env_steps"].as_f64().unwrap_or(0.0);
        row["env_steps_per_s"] = json!(steps / total);
        row["physics_only_env_steps_per_s"] = json!(steps / physics);
        row["overhead_over_physics_percent"] = json!(100.0 * (total / physics - 1.0));
        for (k, v) in parts {
            row[format!("{}_share", k.trim_end_matches("_s"))] = json!(v / total);
        }
        rows.push(row);
    }
    let report = json!({"robots": args.robots, "iterations": args.iterations, "pool": args.pool, "runs": rows});
    if args.json {
        super::print_json(&report);
        return Ok(());
    }
    println!(
        "bench tracker: PPO on `{}`, {} robots, {} iterations after a warm-up (SPEC networks unless --hidden)",
        args.pool, args.robots, args.iterations
    );
    println!(
        "{:>5} {:>12} {:>9} {:>7} {:>9} {:>7} {:>10} {:>9} {:>13} {:>14} {:>12}",
        "cores",
        "env steps/s",
        "physics",
        "task",
        "inference",
        "update",
        "overhead",
        "peak MiB",
        "update GF/s",
        "matmul GF/s",
        "at ceiling"
    );
    for r in &rows {
        let p = |k: &str| 100.0 * r[k].as_f64().unwrap_or(0.0);
        println!(
            "{:>5} {:>12.0} {:>8.1}% {:>6.1}% {:>8.1}% {:>6.1}% {:>9.0}% {:>9.0} {:>13.1} {:>14.1} {:>11.0}%",
            r["cores"],
            r["env_steps_per_s"].as_f64().unwrap_or(0.0),
            p("physics_share"),
            p("task_share"),
            p("inference_share"),
            p("update_share"),
            r["overhead_over_physics_percent"].as_f64().unwrap_or(0.0),
            r["peak_rss_mib"].as_f64().unwrap_or(0.0),
            r["update_gflop_per_s"].as_f64().unwrap_or(0.0),
            r["matmul_ceiling_gflop_per_s"].as_f64().unwrap_or(0.0),
            r["overhead_at_ceiling_percent"].as_f64().unwrap_or(0.0),
        );
    }
    println!("overhead: time beyond the physics engine's, relative to it (target 25 %)");
    println!(
        "at ceiling: the overhead if every network product ran at the measured matmul rate \
         (update + inference FLOPs, plus the task's own time): the floor on this device"
    );
    Ok(())
}
