//! `gentrack-monitor`: a thin shell over `gentrack_monitor`.

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = cli::Args::parse();
    match gentrack_monitor::attach(&args.monitor) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gentrack-monitor: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
