//! `gentrack train compare`: the learning curves of several tracker runs in one PNG, against
//! environment steps or against the CPU seconds they cost, and each run's level at the budget
//! all of them reached (the comparison at equal cost).

use std::path::Path;

use anyhow::Context;
use gentrack_plot::{Figure, Layer, Mark, Panel};
use gentrack_records::TrackerIteration;
use serde_json::json;

use crate::cli::{CompareArgs, CompareAxis};

/// The iterations of a `train tracker` metrics file (`<ckpt>.metrics.jsonl`).
fn read_run(path: &Path) -> anyhow::Result<Vec<TrackerIteration>> {
    Ok(gentrack_records::read_lines(path)?)
}

/// The centred moving average of `y` over `window` points (fewer at the ends).
fn smooth(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let h = window / 2;
    (0..points.len())
        .map(|i| {
            let span = &points[i.saturating_sub(h)..(i + h + 1).min(points.len())];
            let y = span.iter().map(|p| p.1).sum::<f64>() / span.len() as f64;
            (points[i].0, y)
        })
        .collect()
}

/// `points` (sorted by x) read at `x` by linear interpolation; `None` outside their range.
fn at(points: &[(f64, f64)], x: f64) -> Option<f64> {
    let k = points.iter().position(|p| p.0 >= x)?;
    if k == 0 {
        return (points[0].0 == x).then_some(points[0].1);
    }
    let (a, b) = (points[k - 1], points[k]);
    Some(a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0).max(1e-12))
}

const COLORS: [(u8, u8, u8); 4] = [
    (31, 119, 180),
    (214, 39, 40),
    (44, 160, 44),
    (148, 103, 189),
];

pub fn run(args: CompareArgs) -> anyhow::Result<()> {
    let mut runs = Vec::new();
    for spec in &args.run {
        let (name, path) = spec
            .split_once('=')
            .with_context(|| format!("--run `{spec}`: expected NAME=PATH"))?;
        let records = read_run(Path::new(path))?;
        anyhow::ensure!(!records.is_empty(), "{path}: no iterations");
        runs.push((name.to_owned(), records));
    }
    // Each run's x per iteration: cumulative CPU seconds or environment steps.
    let mut xs = Vec::new();
    for (name, records) in &runs {
        let x: Vec<f64> = match args.x {
            CompareAxis::Steps => records.iter().map(|r| r.total_env_steps as f64).collect(),
            CompareAxis::Cpu => {
                let mut total = 0.0;
                records
                    .iter()
                    .map(|r| {
                        total += r.cpu_s.with_context(|| {
                            format!("--run {name}: an iteration has no `cpu_s`")
                        })?;
                        Ok(total)
                    })
                    .collect::<anyhow::Result<_>>()?
            }
        };
        xs.push(x);
    }
    let common = xs
        .iter()
        .map(|x| x.last().copied().unwrap_or(0.0))
        .fold(f64::INFINITY, f64::min);
    type Field = fn(&TrackerIteration) -> Option<f64>;
    let fields: [(&str, &str, Field); 3] = [
        ("mean episode length (steps)", "episode_length_steps", |r| {
            r.ppo.mean_episode_length
        }),
        ("mean episode return", "episode_return", |r| {
            r.ppo.mean_episode_return
        }),
        ("mean reward per step", "step_reward", |r| {
            Some(r.ppo.mean_step_reward)
        }),
    ];
    let mut panels = Vec::new();
    let mut summary: Vec<serde_json::Value> = runs
        .iter()
        .zip(&xs)
        .map(|((name, records), x)| {
            json!({
                "name": name,
                "iterations": records.len(),
                "env_steps": records.last().map(|r| r.total_env_steps),
                "x_total": x.last(),
            })
        })
        .collect();
    for (title, key, field) in fields {
        let mut layers = Vec::new();
        for (k, ((name, records), x)) in runs.iter().zip(&xs).enumerate() {
            let points: Vec<(f64, f64)> = records
                .iter()
                .zip(x)
                .filter_map(|(r, &x)| Some((x, field(r)?)))
                .collect();
            let curve = smooth(&points, args.smooth.max(1));
            summary[k][format!("{key}_at_common_x")] = json!(at(&curve, common));
            summary[k][format!("{key}_final")] = json!(curve.last().map(|p| p.1));
            layers.push(Layer {
                label: name.clone(),
                color: COLORS[k % COLORS.len()],
                mark: Mark::Line,
                points: curve,
            });
        }
        panels.push(Panel {
            title: format!("{title}, moving average of {}", args.smooth.max(1)),
            x_label: match args.x {
                CompareAxis::Cpu => "CPU seconds (all threads)".into(),
                CompareAxis::Steps => "environment steps".into(),
            },
            equal_aspect: false,
            layers,
        });
    }
    Figure {
        title: "tracker training runs compared".into(),
        columns: panels.len(),
        panel_size: (420, 300),
        panels,
    }
    .write_png(&args.out)?;
    let x_unit = match args.x {
        CompareAxis::Cpu => "cpu_s",
        CompareAxis::Steps => "env_steps",
    };
    let report = json!({
        "x": x_unit,
        "common_x": common,
        "png": args.out.display().to_string(),
        "runs": summary,
    });
    if args.json {
        super::print_json(&report);
        return Ok(());
    }
    println!(
        "runs compared at {x_unit} = {common:.0} (the least any reached); curves in {}",
        args.out.display()
    );
    for r in report["runs"].as_array().into_iter().flatten() {
        println!(
            "{:>14}: episode length {:.1} steps, return {:.3}, reward/step {:.4} ({} env steps in all)",
            r["name"].as_str().unwrap_or(""),
            r["episode_length_steps_at_common_x"]
                .as_f64()
                .unwrap_or(f64::NAN),
            r["episode_return_at_common_x"].as_f64().unwrap_or(f64::NAN),
            r["step_reward_at_common_x"].as_f64().unwrap_or(f64::NAN),
            r["env_steps"],
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_are_read_at_a_common_x_between_points() {
        let p = [(0.0, 1.0), (10.0, 3.0), (20.0, 3.0)];
        assert_eq!(at(&p, 5.0), Some(2.0));
        assert_eq!(at(&p, 0.0), Some(1.0));
        assert_eq!(at(&p, 25.0), None);
        let s = smooth(&p, 3);
        assert_eq!(s[0].1, 2.0);
        assert!((s[1].1 - 7.0 / 3.0).abs() < 1e-12);
    }
}
