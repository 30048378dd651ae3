//! `gentrack bench services`: the service set's throughput and latencies, each beside its
//! reference measured in the same run (see `gentrack_set::bench`).

use anyhow::Context;
use gentrack_node::SetConfig;
use gentrack_plot::{Chart, Series};
use gentrack_set::bench;
use serde_json::json;

use crate::cli::BenchServicesArgs;

fn config(
    dir: &std::path::Path,
    library: &std::path::Path,
    name: &str,
    args: &BenchServicesArgs,
    actors: usize,
) -> anyhow::Result<SetConfig> {
    let batch = args.robots * gentrack_ppo::PpoConfig::default().steps_per_env * actors;
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(
        &path,
        format!(
            "[set]\nname = \"{name}\"\nrun_dir = \"{}\"\nlibrary = \"{}\"\n\n[actors]\ncount = {actors}\nrobots = {}\n\n[tracker]\nbudget_env_steps = {}\nbatch_env_steps = {batch}\n\n[evaluation]\nevery_versions = 0\n",
            dir.join(name).display(),
            library.display(),
            args.robots,
            batch * (args.updates + 1),
        ),
    )?;
    Ok(SetConfig::load(&path)?)
}

pub fn run(args: BenchServicesArgs) -> anyhow::Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut counts = if args.actors.is_empty() {
        vec![1, cores]
    } else {
        args.actors.clone()
    };
    counts.dedup();
    let library = super::motions::open(&args.library)?;
    let dir = tempfile::tempdir()?;
    let tag = std::process::id();
    let mut rows = Vec::new();
    for &k in &counts {
        let cfg = config(
            dir.path(),
            library.root(),
            &format!("bench-{tag}-{k}"),
            &args,
            k,
        )?;
        if !args.json {
            eprintln!(
                "{k} actor(s): physics only for {} s, then the set for {} updates",
                args.seconds, args.updates
            );
        }
        let physics = bench::physics_only_rate(&cfg, k, args.seconds)?;
        let single = bench::single_process_rate(&cfg, k, 3)?;
        let (distributed, summary) = bench::distributed_rate(&cfg, k).with_context(|| {
            format!("the set with {k} actors (build the binaries: cargo build --workspace --bins)")
        })?;
        rows.push(json!({
            "actors": k,
            "robots_per_actor": args.robots,
            "physics_only_steps_per_s": physics,
            "distributed_steps_per_s": distributed,
            "single_process_steps_per_s": single,
            "ratio": distributed / physics.max(1e-9),
            "ratio_to_single_process": distributed / single.max(1e-9),
            "dropped_stale_batches": summary.dropped_stale_batches,
            "lost_batches": summary.lost_batches,
            "tracker_versions": summary.tracker_versions,
        }));
    }
    let cfg = config(
        dir.path(),
        library.root(),
        &format!("bench-{tag}-t"),
        &args,
        1,
    )?;
    let set = cfg.set_name();
    let latency = bench::broadcast_latency_ms(&set, &dir.path().join("broadcast"), 20)?;
    let layout = gentrack_actor::layout(&cfg, gentrack_actor::actor_layout(&cfg)?);
    let transport = bench::transport_rate(&set, layout, args.seconds.min(3.0))?;
    let report = json!({
        "cores": cores,
        "scaling": rows,
        "weight_broadcast_ms": latency,
        "transport": transport,
        "target_ratio": 0.9,
    });
    let mut md = format!(
        "# `gentrack bench services` ({cores} cores)\n\nDistributed training (actors as processes, one tracker-learner, the coordinator) against the physics-only rate of as many threads stepping the same environments with zero actions, and against the single-process trainer (`Ppo::iterate`, as many robots on as many physics threads), in the same run; {} robots an actor, one segment per actor per update, {} updates timed after the first.\n\n| actors | physics only (steps/s) | single-process PPO (steps/s) | distributed (steps/s) | distributed / physics | distributed / single-process | stale batches dropped | lost |\n|---|---|---|---|---|---|---|---|\n",
        args.robots, args.updates
    );
    for r in &rows {
        md += &format!(
            "| {} | {:.0} | {:.0} | {:.0} | {:.2} | {:.2} | {} | {} |\n",
            r["actors"],
            r["physics_only_steps_per_s"].as_f64().unwrap_or(0.0),
            r["single_process_steps_per_s"].as_f64().unwrap_or(0.0),
            r["distributed_steps_per_s"].as_f64().unwrap_or(0.0),
            r["ratio"].as_f64().unwrap_or(0.0),
            r["ratio_to_single_process"].as_f64().unwrap_or(0.0),
            r["dropped_stale_batches"],
            r["lost_batches"]
        );
    }
    md += &format!(
        "\nWeight broadcast (announcement -> SHA-256 verified -> policy loaded in another node): {latency:.1} ms (median of 20).\n\nTransition batch of {} robots x 24 steps ({:.2} MB): iceoryx2 {:.0} batches/s ({:.2} GB/s) against a Unix socket pair {:.0} batches/s ({:.2} GB/s): ratio {:.2}.\n",
        args.robots,
        transport.batch_mb,
        transport.iceoryx2_batches_per_s,
        transport.iceoryx2_gb_per_s,
        transport.unix_socket_batches_per_s,
        transport.unix_socket_gb_per_s,
        transport.iceoryx2_batches_per_s / transport.unix_socket_batches_per_s.max(1e-9)
    );
    if let Some(out) = &args.out {
        let with = |ext: &str| out.with_extension(ext);
        gentrack_atomic::write_bytes(&with("md"), md.as_bytes())?;
        gentrack_atomic::write_bytes(
            &with("json"),
            serde_json::to_string_pretty(&report)?.as_bytes(),
        )?;
        let series = |title: &str, key: &str| Series {
            title: title.to_owned(),
            points: rows
                .iter()
                .map(|r| {
                    (
                        r["actors"].as_f64().unwrap_or(0.0),
                        r[key].as_f64().unwrap_or(0.0),
                    )
                })
                .collect(),
        };
        Chart {
            title: "service set scaling".into(),
            x_label: "actors".into(),
            series: vec![
                series("physics only (env steps/s)", "physics_only_steps_per_s"),
                series(
                    "distributed training (env steps/s)",
                    "distributed_steps_per_s",
                ),
                series("ratio", "ratio"),
            ],
            columns: 3,
        }
        .write_png(&with("png"))?;
    }
    if args.json {
        println!("{report}");
    } else {
        print!("{md}");
    }
    Ok(())
}
