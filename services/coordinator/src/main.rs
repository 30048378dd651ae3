//! `gentrack-coordinator`: a thin shell over `gentrack_coordinator`, supervising real
//! processes.

mod cli;

use clap::Parser;

fn run() -> anyhow::Result<()> {
    let args = cli::Args::parse();
    let config = gentrack_node::SetConfig::load(&args.config)?;
    let actors = args.actors.unwrap_or_else(|| config.actor_count());
    let stop = gentrack_node::stop_on_signal()?;
    let mut processes = gentrack_coordinator::processes::Processes::new(&config)?;
    let mut coordinator = gentrack_coordinator::Coordinator::new(&config, actors)?;
    let summary = coordinator.run(&mut processes, &stop)?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "set `{}` stopped ({}): {} tracker versions, {} env steps, {} stale batches dropped, {} lost; summary in {}",
            config.set.name,
            summary.stopped_by.map_or("running", |r| r.name()),
            summary.tracker_versions,
            summary.env_steps,
            summary.dropped_stale_batches,
            summary.lost_batches,
            config.set.run_dir.join("summary.json").display()
        );
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gentrack-coordinator: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
