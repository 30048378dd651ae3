//! `gentrack eval tracker`: a controller on frozen splits, measured as the paper's protocol says.

use gentrack_eval::run::{SplitChoice, TrackerChoice, TrackerRun, evaluate_tracker, write_report};

use crate::cli::EvalTrackerArgs;

pub fn tracker(args: EvalTrackerArgs) -> anyhow::Result<()> {
    let report = tracker_report(&args)?;
    if args.json {
        super::print_json(&serde_json::to_value(&report)?);
        return Ok(());
    }
    print!("{}", report.markdown());
    if !report.skipped.is_empty() {
        println!(
            "\nskipped {} case(s) this controller cannot run: {}",
            report.skipped.len(),
            report.skipped.join(", ")
        );
    }
    println!("\nper case (diagnostics apart from the table: completion, mean joint error):");
    for c in &report.cases {
        println!(
            "  {:<18} {:<48} {:>5} frames  {}  MPJPE {:>6.1} mm  E_g {:>7.1} mm  completion {:>5.1} %  joints {:.3} rad",
            c.split,
            c.id,
            c.metrics.frames,
            if c.metrics.fell { "FELL" } else { "ok  " },
            c.metrics.mpjpe_mm(),
            c.metrics.e_g_mm(),
            100.0 * c.completion,
            c.joint_error_rad()
        );
    }
    Ok(())
}

/// The evaluation `gentrack eval tracker` prints: run, and written to `args.out` when given.
pub fn tracker_report(args: &EvalTrackerArgs) -> anyhow::Result<gentrack_eval::Report> {
    let run = TrackerRun {
        tracker: TrackerChoice::parse(&args.controller, args.ckpt.as_deref(), args.seed)?,
        splits: args.split.iter().map(|s| SplitChoice::parse(s)).collect(),
        library: gentrack_library::Library::root_or_default(args.library.library.as_deref())?,
        corpus: match &args.corpus {
            Some(p) => p.clone(),
            None => super::corpus::default_dir()?,
        },
        engine: args.engine.parse()?,
        progress: !args.json,
    };
    let report = evaluate_tracker(&run)?;
    if let Some(out) = &args.out {
        write_report(&report, out)?;
    }
    Ok(report)
}
