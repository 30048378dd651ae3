//! `gentrack train compare`: several tracker runs' learning curves (PPO or distillation) in one
//! PNG, compared where all of them reached (`gentrack_report::training` compares them).

use std::path::Path;

use anyhow::Context;
use gentrack_report::training::{Axis, compare, read_curve};

use crate::cli::{CompareArgs, CompareAxis};

pub fn run(args: CompareArgs) -> anyhow::Result<()> {
    let mut runs = Vec::new();
    for spec in &args.run {
        let (name, path) = spec
            .split_once('=')
            .with_context(|| format!("--run `{spec}`: expected NAME=PATH"))?;
        runs.push((name.to_owned(), read_curve(Path::new(path))?));
    }
    let axis = match args.x {
        CompareAxis::Cpu => Axis::Cpu,
        CompareAxis::Steps => Axis::Steps,
    };
    let c = compare(&runs, axis, args.smooth, &args.out)?;
    if args.json {
        super::print_json(&serde_json::to_value(&c)?);
        return Ok(());
    }
    println!(
        "runs compared at {} = {:.0} (the least any reached); curves in {}",
        c.x,
        c.common_x,
        c.png.display()
    );
    for r in &c.runs {
        let level = |v: Option<f64>| v.unwrap_or(f64::NAN);
        println!(
            "{:>14}: episode length {:.1} steps, return {:.3}, reward/step {:.4} ({} env steps in all)",
            r.name,
            level(r.episode_length_steps_at_common_x),
            level(r.episode_return_at_common_x),
            level(r.step_reward_at_common_x),
            r.env_steps,
        );
    }
    Ok(())
}
