//! One module per subcommand.

mod bench_tracker;
mod curves;
mod eval;
mod motions;
mod physics;
mod robot;
mod setup;
mod train;

use crate::cli::{Cli, Command};

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Setup(args) => setup::run(args),
        Command::Robot(args) => robot::run(args),
        Command::Motions(cmd) => motions::run(cmd),
        Command::Sim2sim(args) => physics::sim2sim(args),
        Command::Bench(crate::cli::BenchCommand::Physics(args)) => physics::bench(args),
        Command::Bench(crate::cli::BenchCommand::Tracker(args)) => bench_tracker::run(args),
        Command::Eval(crate::cli::EvalCommand::Tracker(args)) => eval::tracker(args),
        Command::Train(crate::cli::TrainCommand::Tracker(args)) => train::tracker(args),
    }
}

/// Prints a value as the one JSON object of a `--json` run.
pub fn print_json(value: &serde_json::Value) {
    println!(
        "{}",
        serde_json::to_string(value).expect("JSON value serialises")
    );
}
