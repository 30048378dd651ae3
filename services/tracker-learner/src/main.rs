//! `gentrack-tracker-learner`: a thin shell over `gentrack_tracker_learner`.

mod cli;

use clap::Parser;

fn run() -> anyhow::Result<()> {
    let args = cli::Args::parse();
    anyhow::ensure!(
        args.id == 0,
        "--id {}: a set has one tracker-learner, id 0",
        args.id
    );
    let config = gentrack_node::SetConfig::load(&args.config)?;
    let stop = gentrack_node::stop_on_signal()?;
    let mut learner = gentrack_tracker_learner::TrackerLearner::new(&config, args.incarnation)?;
    let status = learner.run(&stop)?;
    println!(
        "{}",
        serde_json::json!({
            "iterations": status.iteration,
            "policy_version": status.policy_version.0,
            "env_steps": status.env_steps,
            "dropped_stale_batches": status.dropped_stale,
            "lost_batches": status.lost_batches,
            "incarnation": args.incarnation,
        })
    );
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gentrack-tracker-learner: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
