//! `gentrack report <runs...>`: the loop runs' tables and curves (`gentrack_report` builds them).

use crate::cli::ReportArgs;

pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    let scale = gentrack_report::Scale::new(args.prompts, args.execute, args.round_prompts)
        .map_err(anyhow::Error::msg)?;
    let (report, md) =
        gentrack_report::build(&args.runs, args.out.clone(), args.evaluate.then_some(scale))?;
    if args.json {
        println!("{report}");
    } else {
        print!("{md}");
        eprintln!(
            "report: {} ({} and {} beside it)",
            report["report_md"].as_str().unwrap_or(""),
            report["rounds_csv"].as_str().unwrap_or(""),
            report["curves_png"].as_str().unwrap_or("")
        );
    }
    Ok(())
}
