//! One module per subcommand.

mod bench_generator;
mod bench_loop;
mod bench_services;
mod bench_tracker;
mod compare;
mod corpus;
mod distill;
mod eval;
mod eval_generator;
mod generator;
mod launch;
mod loss_log;
mod motions;
mod physics;
mod pictures;
mod report;
mod robot;
mod setup;
mod tracker;
mod train;
mod train_tmr;

use crate::cli::{Cli, Command};

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Setup(args) => setup::run(args),
        Command::Robot(args) => robot::run(args),
        Command::Motions(cmd) => motions::run(cmd),
        Command::Sim2sim(args) => physics::sim2sim(args),
        Command::Bench(crate::cli::BenchCommand::Physics(args)) => physics::bench(args),
        Command::Bench(crate::cli::BenchCommand::Tracker(args)) => bench_tracker::run(args),
        Command::Bench(crate::cli::BenchCommand::Generator(args)) => bench_generator::run(args),
        Command::Bench(crate::cli::BenchCommand::Services(args)) => bench_services::run(args),
        Command::Bench(crate::cli::BenchCommand::Loop(args)) => bench_loop::run(args),
        Command::Eval(crate::cli::EvalCommand::Tracker(args)) => eval::tracker(args),
        Command::Eval(crate::cli::EvalCommand::Generator(args)) => eval_generator::run(args),
        Command::Eval(crate::cli::EvalCommand::GeneratorCurves(args)) => {
            eval_generator::curves(args)
        }
        Command::Train(crate::cli::TrainCommand::Tracker(args)) => train::tracker(args),
        Command::Train(crate::cli::TrainCommand::Tmr(args)) => train_tmr::run(args),
        Command::Train(crate::cli::TrainCommand::Generator(args)) => generator::train(args),
        Command::Train(crate::cli::TrainCommand::Compare(args)) => compare::run(args),
        Command::Train(crate::cli::TrainCommand::Distill(args)) => distill::run(args),
        Command::Tracker(crate::cli::TrackerCommand::Import(args)) => tracker::import_onnx(args),
        Command::Tracker(crate::cli::TrackerCommand::Export(args)) => tracker::export_onnx(args),
        Command::Generate(args) => generator::generate(args),
        Command::Corpus(crate::cli::CorpusCommand::Build(args)) => corpus::build(args),
        Command::Corpus(crate::cli::CorpusCommand::Stats(args)) => corpus::stats(args),
        Command::Corpus(crate::cli::CorpusCommand::Suite(args)) => corpus::suite(args),
        Command::Launch(args) => launch::launch(args),
        Command::Join(args) => launch::join(args),
        Command::Report(args) => report::run(args),
        Command::Experiment(args) => launch::experiment(args),
        Command::Monitor(args) => launch::monitor(args),
    }
}

/// The `--cores` of a benchmark: the counts asked for, or 1 and every core; sorted, unique, positive.
pub fn core_counts(requested: &[usize]) -> anyhow::Result<Vec<usize>> {
    let all = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut cores = if requested.is_empty() {
        vec![1, all]
    } else {
        requested.to_vec()
    };
    cores.sort_unstable();
    cores.dedup();
    anyhow::ensure!(
        cores.iter().all(|c| *c > 0),
        "--cores: give positive counts"
    );
    Ok(cores)
}

/// Prints a value as the one JSON object of a `--json` run.
/// Runs a bench worker (this binary with `--worker --json`, sized to `cores`) and reads the
/// one JSON object it prints.
pub fn worker_json(
    cmd: &mut std::process::Command,
    cores: usize,
) -> anyhow::Result<serde_json::Value> {
    use anyhow::Context;
    let out = cmd.output().context("running a bench worker")?;
    anyhow::ensure!(
        out.status.success(),
        "bench worker on {cores} cores failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).context("reading a bench worker")
}

pub fn print_json(value: &serde_json::Value) {
    println!(
        "{}",
        serde_json::to_string(value).expect("JSON value serialises")
    );
}
