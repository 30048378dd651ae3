//! `gentrack-monitor`: a thin shell over `gentrack_nodes::monitor`.

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = cli::Args::parse();
    match gentrack_nodes::monitor::attach(&args.monitor) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gentrack-monitor: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
