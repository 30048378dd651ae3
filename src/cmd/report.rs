//! `gentrack report <runs...>`: the loop runs' tables and curves, as Markdown, CSV and PNG.
//!
//! Each run folder holds what its processes wrote: `config.toml` (the set's config, copied at
//! start), `rounds.jsonl` (the coordinator's record of every round: phase times, the judge, the
//! exported tracker and its frozen evaluation; round 0 is the starting tracker's), and
//! `generator.metrics.jsonl` (the generator-learner's: rewards, group statistics, FlowGRPO's
//! ratio movement, clipping and KL, rehearsal, accepted and rejected candidates, the held-out
//! validation). The report puts one row per run and round side by side, states each run's
//! variant, budgets and seeds, and draws the per-round curves.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use gentrack_nodes::SetConfig;
use gentrack_plot::{Chart, Series};
use serde_json::{Value, json};

use crate::cli::ReportArgs;

/// One run's records.
struct Run {
    name: String,
    dir: PathBuf,
    config: SetConfig,
    rounds: Vec<Value>,
    generator: BTreeMap<u64, Value>,
}

fn lines(path: &Path) -> anyhow::Result<Vec<Value>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(k, l)| {
            serde_json::from_str(l).with_context(|| format!("{}: line {}", path.display(), k + 1))
        })
        .collect()
}

fn load(dir: &Path) -> anyhow::Result<Run> {
    let config_path = dir.join("config.toml");
    anyhow::ensure!(
        config_path.is_file(),
        "{}: not a run folder (no config.toml)",
        dir.display()
    );
    let config = SetConfig::read_recorded(&config_path)?;
    anyhow::ensure!(
        config.cotrain.is_some(),
        "{}: a tracker-only run (no [loop]); its summary.json has its evaluations",
        config_path.display()
    );
    let rounds = lines(&dir.join("rounds.jsonl"))?;
    let generator = match lines(&dir.join("generator.metrics.jsonl")) {
        Ok(g) => g
            .into_iter()
            .filter_map(|v| Some((v["round"].as_u64()?, v)))
            .collect(),
        Err(_) => BTreeMap::new(),
    };
    let name = dir.file_name().map_or_else(
        || dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    Ok(Run {
        name,
        dir: dir.to_owned(),
        config,
        rounds,
        generator,
    })
}

fn num(v: &Value, digits: usize) -> String {
    // FlowGRPO's per-element ratio movement and KL are small: show them, not 0.000.
    v.as_f64().map_or_else(
        || "-".to_owned(),
        |x| {
            if x != 0.0 && x.abs() < 0.01 {
                format!("{x:.2e}")
            } else {
                format!("{x:.digits$}")
            }
        },
    )
}

/// The columns of the per-round table: header, unit-named key, and how to read it.
type Column = (&'static str, &'static str, fn(&Value, &Value) -> Value);

const COLUMNS: [Column; 16] = [
    ("judge", "judge_tracker_version", |r, _| {
        r["judge_tracker_version"].clone()
    }),
    ("export", "export_tracker_version", |r, _| {
        r["export_tracker_version"].clone()
    }),
    ("S_exec", "s_exec_mean", |_, g| g["s_exec_mean"].clone()),
    ("Succ (%)", "succ_percent", |_, g| g["succ_percent"].clone()),
    ("accepted", "accepted", |_, g| g["accepted"].clone()),
    ("rejected", "rejected", |_, g| g["rejected"].clone()),
    ("reward var", "reward_var", |_, g| g["reward_var"].clone()),
    ("zero-var groups", "zero_variance_group_share", |_, g| {
        g["zero_variance_group_share"].clone()
    }),
    ("ratio move", "ratio_movement", |_, g| {
        g["grpo"]["ratio_movement"].clone()
    }),
    ("clip frac", "clip_fraction", |_, g| {
        g["grpo"]["clip_fraction"].clone()
    }),
    ("KL", "kl", |_, g| g["grpo"]["kl"].clone()),
    ("rehearsal", "rehearsal_loss", |_, g| {
        g["rehearsal_loss"].clone()
    }),
    ("val Succ (%)", "validation_succ_percent", |_, g| {
        g["validation"]["succ_percent"].clone()
    }),
    ("SR (%)", "tracker_sr_percent", |r, _| {
        r["tracker_evaluation"]["sr_percent"].clone()
    }),
    ("MPJPE (mm)", "tracker_mpjpe_mm", |r, _| {
        r["tracker_evaluation"]["mpjpe_mm"].clone()
    }),
    ("round (s)", "round_wall_s", |r, _| r["wall_s"].clone()),
];

fn variant(run: &Run) -> Value {
    let l = run.config.cotrain.as_ref().expect("checked at load");
    let rounds = run
        .rounds
        .iter()
        .filter(|r| r["round"].as_u64() > Some(0))
        .count();
    let accepted: u64 = run
        .generator
        .values()
        .filter_map(|g| g["accepted"].as_u64())
        .sum();
    json!({
        "run": run.name,
        "dir": run.dir.display().to_string(),
        "updates": l.updates,
        "reward": l.reward,
        "rounds_done": rounds,
        "rounds_planned": l.rounds,
        "generator_samples": rounds * l.prompts_per_round * l.candidates,
        "accepted_motions": accepted,
        "tracker_env_steps_per_round": l.tracker_env_steps_per_round,
        "kl_weight": l.grpo.kl_weight,
        "rehearse_every": l.grpo.rehearse_every,
        "loop_seed": l.seed,
        "tracker_seed": run.config.tracker.seed,
        "evaluation_split": run.config.evaluation.split,
    })
}

fn markdown(runs: &[Run], rows: &[Value], variants: &[Value]) -> String {
    let mut s = String::from("# GenTrack loop report\n\n");
    s += "Regenerate: `gentrack report";
    for r in runs {
        s += &format!(" {}", r.dir.display());
    }
    s += "`\n\n## Runs (variant, budgets, seeds)\n\n| run | updates | reward | rounds | generator samples | accepted motions | tracker env steps / round | KL weight | rehearse every | seeds (loop, tracker) |\n|---|---|---|---|---|---|---|---|---|---|\n";
    for v in variants {
        s += &format!(
            "| {} | {} | {} | {}/{} | {} | {} | {} | {} | {} | {}, {} |\n",
            v["run"].as_str().unwrap_or(""),
            v["updates"].as_str().unwrap_or(""),
            v["reward"].as_str().unwrap_or(""),
            v["rounds_done"],
            v["rounds_planned"],
            v["generator_samples"],
            v["accepted_motions"],
            v["tracker_env_steps_per_round"],
            v["kl_weight"],
            v["rehearse_every"],
            v["loop_seed"],
            v["tracker_seed"],
        );
    }
    s += "\n## Per round\n\nRound 0 is the starting tracker's frozen evaluation; a round's candidates \
          are sampled before its update (round 1's are G_0's). S_exec and Succ are over the \
          round's executed training candidates, val Succ over its held-out validation samples, \
          SR and MPJPE the exported tracker's on the evaluation split.\n\n| run | round |";
    for (h, _, _) in COLUMNS {
        s += &format!(" {h} |");
    }
    s += "\n|---|---|";
    for _ in COLUMNS {
        s += "---|";
    }
    s += "\n";
    for row in rows {
        s += &format!(
            "| {} | {} |",
            row["run"].as_str().unwrap_or(""),
            row["round"]
        );
        for (_, key, _) in COLUMNS {
            let v = &row[key];
            let cell = if v.is_u64() { v.to_string() } else { num(v, 3) };
            s += &format!(" {cell} |");
        }
        s += "\n";
    }
    s += "\n![per-round curves](rounds.png)\n";
    s
}

pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    let (report, md) = build(&args.runs, args.out.clone())?;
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

/// Writes the report of `dirs` into `out` (default `<first run>/report`); returns its JSON
/// object and its Markdown.
pub fn build(dirs: &[PathBuf], out: Option<PathBuf>) -> anyhow::Result<(Value, String)> {
    anyhow::ensure!(!dirs.is_empty(), "name at least one run folder");
    let runs: Vec<Run> = dirs
        .iter()
        .map(|d| load(d))
        .collect::<anyhow::Result<_>>()?;
    let out = out.unwrap_or_else(|| dirs[0].join("report"));
    std::fs::create_dir_all(&out).with_context(|| format!("{}", out.display()))?;
    let mut rows = Vec::new();
    for run in &runs {
        for r in &run.rounds {
            let round = r["round"].as_u64().unwrap_or(0);
            let g = run.generator.get(&round).cloned().unwrap_or(Value::Null);
            let mut row = json!({ "run": run.name, "round": round });
            for (_, key, read) in COLUMNS {
                row[key] = read(r, &g);
            }
            rows.push(row);
        }
    }
    let variants: Vec<Value> = runs.iter().map(variant).collect();
    let md = markdown(&runs, &rows, &variants);
    let md_path = out.join("report.md");
    gentrack_atomic::write_bytes(&md_path, md.as_bytes())?;
    let mut csv = String::from("run,round");
    for (_, key, _) in COLUMNS {
        csv += &format!(",{key}");
    }
    csv += "\n";
    for row in &rows {
        csv += &format!("{},{}", row["run"].as_str().unwrap_or(""), row["round"]);
        for (_, key, _) in COLUMNS {
            csv += &format!(
                ",{}",
                row[key].as_f64().map_or(String::new(), |x| x.to_string())
            );
        }
        csv += "\n";
    }
    let csv_path = out.join("rounds.csv");
    gentrack_atomic::write_bytes(&csv_path, csv.as_bytes())?;
    // One panel per (run, curve): reward, Succ, validation Succ, tracker SR, tracker MPJPE.
    let curves = [
        ("reward mean (-S_exec)", "s_exec_mean", -1.0),
        ("Succ of candidates (%)", "succ_percent", 1.0),
        (
            "Succ on held-out prompts (%)",
            "validation_succ_percent",
            1.0,
        ),
        ("tracker SR (%)", "tracker_sr_percent", 1.0),
        ("tracker MPJPE (mm)", "tracker_mpjpe_mm", 1.0),
    ];
    let mut series = Vec::new();
    for run in &runs {
        for (title, key, sign) in curves {
            let points: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| r["run"] == run.name.as_str())
                .filter_map(|r| Some((r["round"].as_f64()?, sign * r[key].as_f64()?)))
                .collect();
            series.push(Series {
                title: format!("{}: {title}", run.name),
                points,
            });
        }
    }
    let png = out.join("rounds.png");
    Chart {
        title: "GenTrack loop: per-round curves".into(),
        x_label: "round".into(),
        columns: curves.len(),
        series,
    }
    .write_png(&png)?;
    let report = json!({
        "report_md": md_path.display().to_string(),
        "rounds_csv": csv_path.display().to_string(),
        "curves_png": png.display().to_string(),
        "runs": variants,
        "rows": rows,
    });
    Ok((report, md))
}
