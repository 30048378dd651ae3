//! `gentrack-generator-learner`: a thin shell over `gentrack_generator_learner`.

mod cli;

use clap::Parser;

fn run() -> anyhow::Result<()> {
    let args = cli::Args::parse();
    anyhow::ensure!(
        args.id == 0,
        "--id {}: a set has one generator-learner, id 0",
        args.id
    );
    let config = gentrack_node::SetConfig::load(&args.config)?;
    anyhow::ensure!(
        config.cotrain.is_some(),
        "{}: no [loop] section, so there is nothing for a generator-learner to do",
        args.config.display()
    );
    let stop = gentrack_node::stop_on_signal()?;
    let mut learner = gentrack_generator_learner::GeneratorLearner::new(&config, args.incarnation)?;
    learner.run(&stop)?;
    println!(
        "{}",
        serde_json::json!({ "rounds_done": learner.round_done, "incarnation": args.incarnation })
    );
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gentrack-generator-learner: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
