//! `gentrack bench tracker`: where a training iteration's time goes, on one core and on all.
//!
//! Each core count and update path runs in its own process (this binary with `--worker`), because
//! the rayon pool (candle's, and the CPU path's row blocks) is sized once per process:
//! `RAYON_NUM_THREADS` and the physics threads are both set to it. Every worker measures, at the
//! minibatch's shapes, both GEMMs this binary has (candle's matmul and faer's, on the CPU path's
//! row blocks), so a path's update rate stands beside the best product rate of the same process.

use std::process::Command;

use anyhow::Context;
use gentrack_ppo::{Backend, Ppo};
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
    let config = args.recipe.config();
    let backend = *args
        .backends
        .first()
        .context("--backends: name the worker's path")?;
    let mut ppo = Ppo::with_backend(policy, config.clone(), 0, Some(backend))?;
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
    let shapes = [
        (net.actor_obs, first),
        (net.critic_obs, first),
        (first, second),
    ];
    let mut candle_gemm = 0.0f64;
    let mut faer_gemm = 0.0f64;
    for (inner, cols) in shapes {
        candle_gemm = candle_gemm.max(gentrack_policy::matmul_gflops(
            &device, minibatch, inner, cols, 0.3,
        )?);
        faer_gemm = faer_gemm.max(gentrack_mlp::gemm_gflops(minibatch, inner, cols, 0.3));
    }
    let ceiling = candle_gemm.max(faer_gemm);
    let (actor, critic) = net.macs_per_sample();
    let forward_flop = 2.0 * (actor + critic) as f64;
    // Backward is two products per forward one, less, on the CPU path, the first layers' product
    // into the observations, which candle's autograd computes and nothing reads. Every sample
    // passes `epochs` times.
    let first_layers = (net.actor_obs + net.critic_obs) * first;
    let backward_flop = match backend {
        Backend::Cpu => 2.0 * forward_flop - 2.0 * first_layers as f64,
        Backend::Candle => 2.0 * forward_flop,
    };
    let update_flop = (forward_flop + backward_flop) * config.epochs as f64 * steps as f64;
    let inference_flop = forward_flop * steps as f64;
    let floor_s = (update_flop + inference_flop) / (ceiling * 1e9);
    Ok(json!({
        "backend": backend, "cores": args.threads, "robots": args.robots, "env_steps": steps,
        "candle_matmul_gflop_per_s": candle_gemm, "faer_gemm_gflop_per_s": faer_gemm,
        "update_of_best_gemm_percent": 100.0 * update_flop / update.max(1e-9) / 1e9 / ceiling,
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
        for backend in args.backends.iter().map(|b| b.name()) {
            let mut cmd = Command::new(&exe);
            cmd.args(["bench", "tracker", "--worker", "--json"])
                .args(["--backends", backend])
                .args(["--pool", &args.pool])
                .args(["--robots", &args.robots.to_string()])
                .args(["--iterations", &args.iterations.to_string()])
                .args(["--recipe", args.recipe.name()])
                .args(["--threads", &c.to_string()])
                .env("RAYON_NUM_THREADS", c.to_string());
            if let Some(h) = &args.hidden {
                let h: Vec<String> = h.iter().map(usize::to_string).collect();
                cmd.args(["--hidden", &h.join(",")]);
            }
            if let Some(lib) = &args.library.library {
                cmd.arg("--library").arg(lib);
            }
            let mut row = super::worker_json(&mut cmd, c)?;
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
    }
    // The new path against the old at each core count, both measured in this run.
    let rate = |backend: &str, c: &Value| {
        rows.iter()
            .find(|r| r["backend"] == backend && &r["cores"] == c)
            .and_then(|r| r["env_steps_per_s"].as_f64())
    };
    let speedups: Vec<Value> = cores
        .iter()
        .filter_map(|&c| {
            let c = json!(c);
            let (cpu, candle) = (
                rate(Backend::Cpu.name(), &c)?,
                rate(Backend::Candle.name(), &c)?,
            );
            Some(json!({"cores": c, "cpu_over_candle_env_steps_ratio": cpu / candle}))
        })
        .collect();
    let report = json!({
        "robots": args.robots, "iterations": args.iterations, "pool": args.pool, "runs": rows,
        "recipe": args.recipe,
        "speedups": speedups,
    });
    if args.json {
        super::print_json(&report);
        return Ok(());
    }
    println!(
        "bench tracker: PPO ({} recipe) on `{}`, {} robots, {} iterations after a warm-up (SPEC networks unless --hidden)",
        args.recipe.name(),
        args.pool,
        args.robots,
        args.iterations
    );
    println!(
        "{:>5} {:>7} {:>12} {:>9} {:>7} {:>9} {:>7} {:>10} {:>9} {:>13} {:>14} {:>12}",
        "cores",
        "path",
        "env steps/s",
        "physics",
        "task",
        "inference",
        "update",
        "overhead",
        "peak MiB",
        "update GF/s",
        "best GEMM GF/s",
        "at ceiling"
    );
    for r in &rows {
        let p = |k: &str| 100.0 * r[k].as_f64().unwrap_or(0.0);
        println!(
            "{:>5} {:>7} {:>12.0} {:>8.1}% {:>6.1}% {:>8.1}% {:>6.1}% {:>9.0}% {:>9.0} {:>13.1} {:>14.1} {:>11.0}%",
            r["cores"].as_u64().unwrap_or(0),
            r["backend"].as_str().unwrap_or(""),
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
    for s in &speedups {
        println!(
            "{} cores: the cpu path runs {:.2}x the environment steps per second of candle's",
            s["cores"],
            s["cpu_over_candle_env_steps_ratio"].as_f64().unwrap_or(0.0)
        );
    }
    println!("overhead: time beyond the physics engine's, relative to it (target 25 %)");
    println!(
        "update GF/s: the FLOPs each path performs (the cpu path computes no gradient into the observations)"
    );
    println!(
        "best GEMM: the faster of candle's matmul and faer's GEMM, measured in the worker at the minibatch's shapes"
    );
    println!(
        "at ceiling: the overhead if every network product ran at the measured matmul rate \
         (update + inference FLOPs, plus the task's own time): the floor on this device"
    );
    Ok(())
}
