//! `gentrack report <runs...>`: the loop runs' tables and curves, as Markdown, CSV and PNG.
//!
//! Each run folder holds what its processes wrote: `config.toml` (the set's config, copied at
//! start), `rounds.jsonl` (the coordinator's record of every round: phase times, the judge, the
//! exported tracker and its frozen evaluation; round 0 is the starting tracker's), and
//! `generator.metrics.jsonl` (the generator-learner's: rewards, group statistics, FlowGRPO's
//! ratio movement, clipping and KL, rehearsal, accepted and rejected candidates, the held-out
//! validation). The report puts one row per run and round side by side, states each run's
//! variant, budgets and seeds, and draws the per-round curves; with the final evaluations
//! (`gentrack_eval::final_eval`) it adds the paper's tables and the [`figures`].
//!
//! [`training`] is the same for `train tracker` runs: one run's learning curves, several runs
//! compared at equal cost (`gentrack train compare`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use gentrack_eval::final_eval::Scale;
use gentrack_eval::final_eval::{
    EXECUTOR, EXTERNAL_CACHE, FINAL_EVALUATION, FinalRow, G0_CACHE, GeneratorRow, PROTOCOL,
    Protocol, ROUND_GENERATORS, ROUND_TRACKERS, Sources, T0_CACHE, TrackerRow, Unchanged,
    baselines, evaluate_final, evaluate_round_trackers, evaluate_rounds, fixed_executor,
    read_cached,
};
use gentrack_node::SetConfig;
use gentrack_node::run_dir::{CHECKPOINTS, FINAL_DIR};
use gentrack_records::{GeneratorRound, RoundRecord};
use serde_json::{Value, json};

pub use error::ReportError;

use error::io;

mod error;
pub mod figures;
pub mod training;
pub mod verdicts;

type Result<T> = std::result::Result<T, ReportError>;

/// Where a report's evaluations read from: the run's library and corpus, the project's suite
/// and TMR-G1.
pub fn sources(library: Option<PathBuf>, corpus: PathBuf) -> Result<Sources> {
    let root = gentrack_assets::project_root()?;
    Ok(Sources {
        library,
        corpus,
        suite: root.join(gentrack_eval::generator::SUITE),
        tmr: root.join(gentrack_eval::generator::TMR),
    })
}

/// Line colours of the figures that compare runs, in order (a run's colour is its place): one
/// for each row of the tables.
pub(crate) const PALETTE: [(u8, u8, u8); 18] = [
    (31, 119, 180),
    (214, 39, 40),
    (44, 160, 44),
    (148, 103, 189),
    (255, 127, 14),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
    (0, 0, 0),
    (174, 199, 232),
    (255, 152, 150),
    (152, 223, 138),
    (197, 176, 213),
    (255, 187, 120),
    (196, 156, 148),
    (219, 219, 141),
];

/// One run's records.
struct Run {
    name: String,
    dir: PathBuf,
    config: SetConfig,
    rounds: Vec<RoundRecord>,
    /// The generator-learner's rounds, by round.
    generator: BTreeMap<u32, GeneratorRound>,
}

impl Run {
    /// The run's `[loop]` section (every run the report loads has one).
    fn loop_settings(&self) -> &gentrack_node::config::LoopSection {
        self.config.cotrain.as_ref().expect("checked at load")
    }
}

fn load(dir: &Path) -> Result<Run> {
    let config_path = dir.join("config.toml");
    if !config_path.is_file() {
        return Err(ReportError::Input {
            path: dir.to_owned(),
            reason: "not a run folder (no config.toml)".into(),
        });
    }
    let config = SetConfig::read_recorded(&config_path)?;
    if config.cotrain.is_none() {
        return Err(ReportError::Input {
            path: config_path,
            reason: "a tracker-only run (no [loop]); its summary.json has its evaluations".into(),
        });
    }
    let rounds = gentrack_records::read_lines(&dir.join(gentrack_records::ROUNDS))?;
    // A run stopped before the generator-learner finished a round has none.
    let generator: Vec<GeneratorRound> =
        gentrack_records::read_lines_if_present(&dir.join(gentrack_records::GENERATOR_ROUNDS))?;
    let generator = generator.into_iter().map(|g| (g.round, g)).collect();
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
    opt(v.as_f64(), digits)
}

/// A number of a table, or `-` where there is none.
fn opt(v: Option<f64>, digits: usize) -> String {
    // FlowGRPO's per-element ratio movement and KL are small: show them, not 0.000.
    v.map_or_else(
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

/// What a row of the per-round table reads: the coordinator's round, the generator-learner's
/// (none for round 0), the round's generator on the held-out prompts and its exported tracker
/// on the test splits (when measured).
struct RoundRow<'a> {
    round: &'a RoundRecord,
    generator: Option<&'a GeneratorRound>,
    tmr: Option<&'a GeneratorRow>,
    tests: Option<&'a TrackerRow>,
}

impl RoundRow<'_> {
    fn grpo(&self) -> Option<&gentrack_records::GrpoStats> {
        self.generator?.grpo.as_ref()
    }
}

/// The columns of the per-round table: header, unit-named key, and how to read it.
type Column = (&'static str, &'static str, fn(&RoundRow) -> Value);

const COLUMNS: [Column; 21] = [
    ("judge", "judge_tracker_version", |r| {
        json!(r.round.judge_tracker_version)
    }),
    ("export", "export_tracker_version", |r| {
        json!(r.round.export_tracker_version)
    }),
    ("S_exec", "s_exec_mean", |r| {
        json!(r.generator.map(|g| g.s_exec_mean))
    }),
    ("Succ (%)", "succ_percent", |r| {
        json!(r.generator.map(|g| g.succ_percent))
    }),
    ("accepted", "accepted", |r| {
        json!(r.generator.map(|g| g.accepted))
    }),
    ("rejected", "rejected", |r| {
        json!(r.generator.map(|g| g.rejected))
    }),
    ("accepted share", "accepted_share", |r| {
        json!(
            r.generator
                .map(|g| g.accepted as f64 / (g.accepted + g.rejected).max(1) as f64)
        )
    }),
    ("reward var", "reward_var", |r| {
        json!(r.generator.map(|g| g.reward_var))
    }),
    ("zero-var groups", "zero_variance_group_share", |r| {
        json!(r.generator.map(|g| g.zero_variance_group_share))
    }),
    ("ratio move", "ratio_movement", |r| {
        json!(r.grpo().map(|u| u.ratio_movement))
    }),
    ("clip frac", "clip_fraction", |r| {
        json!(r.grpo().map(|u| u.clip_fraction))
    }),
    ("KL", "kl", |r| json!(r.grpo().map(|u| u.kl))),
    ("rehearsal", "rehearsal_loss", |r| {
        json!(r.generator.and_then(|g| g.rehearsal_loss))
    }),
    ("val Succ (%)", "validation_succ_percent", |r| {
        json!(
            r.generator
                .and_then(|g| g.validation.as_ref())
                .map(|v| v.succ_percent)
        )
    }),
    ("val SR (%)", "tracker_sr_percent", |r| {
        json!(r.round.tracker_evaluation.as_ref().map(|e| e.sr_percent))
    }),
    ("val MPJPE (mm)", "tracker_mpjpe_mm", |r| {
        json!(r.round.tracker_evaluation.as_ref().map(|e| e.mpjpe_mm))
    }),
    ("test SR (%)", "test_sr_percent", |r| {
        json!(r.tests.map(|t| t.all.sr_percent))
    }),
    ("test MPJPE (mm)", "test_mpjpe_mm", |r| {
        json!(r.tests.map(|t| t.all.mpjpe_mm))
    }),
    ("R@1", "r_precision_top1", |r| {
        json!(r.tmr.and_then(|g| g.r_precision_top1))
    }),
    ("FID", "fid", |r| json!(r.tmr.and_then(|g| g.fid))),
    ("round (s)", "round_wall_s", |r| json!(r.round.wall_s)),
];

fn variant(run: &Run) -> Value {
    let l = run.loop_settings();
    let rounds = run.rounds.iter().filter(|r| r.round > 0).count();
    let accepted: usize = run.generator.values().map(|g| g.accepted).sum();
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
          round's executed training candidates (the round's judge), val Succ over its held-out \
          validation samples (the loop's fixed executor where it names one), val SR and MPJPE the \
          exported tracker's on the evaluation split (validation references), test SR and MPJPE \
          its on every test split pooled, R@1 and FID the round's generator's on the held-out \
          prompts (both with `--evaluate`; round 0: T_0 and G_0).\n\n| run | round |";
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

/// The tracker a run starts from (`tracker.init`): runs that share it form one branch of the
/// tables (the paper's own-tracker and released-tracker branches), compared against their own
/// T_0 (the generators of every branch are executed by the one fixed executor).
fn branch_of(run: &Run) -> PathBuf {
    run.config.tracker.init.clone().unwrap_or_default()
}

/// A branch's name: its starting tracker's file stem.
fn branch_name(init: &Path) -> String {
    init.file_stem()
        .map_or_else(|| "fresh".to_owned(), |s| s.to_string_lossy().into_owned())
}

/// What a branch starts from, in words: the starting tracker, its actor layout, and for an
/// imported policy where it came from.
fn branch_line(init: &Path) -> String {
    match gentrack_tracking::load_tracker(init) {
        Ok((ck, layout)) => {
            let p = &ck.provenance;
            // A post-trained or warmed-up import keeps the import's provenance as its init's.
            let inner: BTreeMap<String, String> = p
                .get("init_provenance")
                .and_then(|s| serde_json::from_str(s).ok())
                .unwrap_or_default();
            let source = if inner.contains_key("package") {
                &inner
            } else {
                p
            };
            let field = |k: &str| source.get(k).map_or("", String::as_str);
            let mut origin = String::new();
            if source.contains_key("package") {
                origin = format!(
                    ", released: {} {} `{}` (wheel sha256 {}), imported",
                    field("package"),
                    field("package_version"),
                    field("member"),
                    &field("wheel_sha256")[..12.min(field("wheel_sha256").len())]
                );
            }
            if let Some(n) = p.get("critic_warmup_iterations").filter(|n| *n != "0") {
                origin += &format!("; critic warmed up for {n} iterations");
            }
            format!(
                "Branch `{}`: every run starts from the tracker {} ({} actor layout{origin}).\n\n",
                branch_name(init),
                init.display(),
                layout.name()
            )
        }
        Err(e) => format!(
            "Branch `{}`: the starting tracker {} cannot be read now ({e}).\n\n",
            branch_name(init),
            init.display()
        ),
    }
}

/// Writes the report of `dirs` into `out` (default `<first run>/report`); returns its JSON
/// object and its Markdown. Runs that start from different trackers are reported branch by
/// branch (each in `out/<branch>/`, with its own T_0 and baselines), and `out` gets
/// the branches' reports one after the other.
/// With `evaluate`, the final evaluations are measured first (at that scale) where no cache
/// holds them.
pub fn build(
    dirs: &[PathBuf],
    out: Option<PathBuf>,
    evaluate: Option<Scale>,
) -> Result<(Value, String)> {
    if dirs.is_empty() {
        return Err(ReportError::Input {
            path: PathBuf::from("<runs>"),
            reason: "name at least one run folder".into(),
        });
    }
    let runs: Vec<Run> = dirs.iter().map(|d| load(d)).collect::<Result<_>>()?;
    let out = out.unwrap_or_else(|| dirs[0].join("report"));
    let mut branches: Vec<(PathBuf, Vec<Run>)> = Vec::new();
    for run in runs {
        let b = branch_of(&run);
        match branches.iter_mut().find(|(init, _)| *init == b) {
            Some((_, members)) => members.push(run),
            None => branches.push((b, vec![run])),
        }
    }
    if branches.len() == 1 {
        let (_, runs) = branches.pop().expect("one branch");
        return build_branch(runs, &out, evaluate);
    }
    std::fs::create_dir_all(&out).map_err(io(&out))?;
    let mut md = format!(
        "# GenTrack loop report: {} branches\n\nThe runs start from {} different trackers; each \
         branch is reported on its own, against its own T_0; one fixed executor serves all.\n",
        branches.len(),
        branches.len()
    );
    let mut reports = Vec::new();
    for (init, runs) in branches {
        let name = branch_name(&init);
        let (report, branch_md) = build_branch(runs, &out.join(&name), evaluate)?;
        md += &format!("\n---\n\n(branch `{name}`: `{name}/report.md`)\n\n");
        // One level down: the branch's title becomes a section of this report.
        md += &branch_md
            .lines()
            .map(|l| {
                if l.starts_with('#') {
                    format!("#{l}")
                } else {
                    l.to_owned()
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
            .replace("](rounds.png)", &format!("]({name}/rounds.png)"))
            .replace("](qualitative.png)", &format!("]({name}/qualitative.png)"))
            .replace(
                "](qualitative.apng)",
                &format!("]({name}/qualitative.apng)"),
            )
            .replace("](gap.png)", &format!("]({name}/gap.png)"));
        reports
            .push(json!({ "branch": name, "init": init.display().to_string(), "report": report }));
    }
    let md_path = out.join("report.md");
    gentrack_atomic::write_bytes(&md_path, md.as_bytes()).map_err(io(&md_path))?;
    Ok((
        json!({ "report_md": md_path.display().to_string(), "branches": reports }),
        md,
    ))
}

/// The report of one branch's runs (see [`build`]).
fn build_branch(runs: Vec<Run>, out: &Path, evaluate: Option<Scale>) -> Result<(Value, String)> {
    let out = out.to_owned();
    std::fs::create_dir_all(&out).map_err(io(&out))?;
    let finals = final_results(&runs, &out, evaluate)?;
    let mut rows = Vec::new();
    for run in &runs {
        for r in &run.rounds {
            let updates = run.loop_settings().updates;
            let tmr = round_row(
                r.round,
                updates.generator(),
                finals.baselines.g0.as_ref(),
                finals.rounds.get(&run.name),
                None,
            );
            // The last round's exported tracker is the final tracker.
            let final_tracker = finals.run(&run.name).map(|f| &f.tracker);
            let tests = round_row(
                r.round,
                updates.tracker(),
                finals.baselines.t0.as_ref(),
                finals.round_trackers.get(&run.name),
                Some((run.loop_settings().rounds, final_tracker)),
            );
            let source = RoundRow {
                round: r,
                generator: run.generator.get(&r.round),
                tmr,
                tests,
            };
            let mut row = json!({ "run": run.name, "round": r.round });
            for (_, key, read) in COLUMNS {
                row[key] = read(&source);
            }
            rows.push(row);
        }
    }
    let variants: Vec<Value> = runs.iter().map(variant).collect();
    let mut md = markdown(&runs, &rows, &variants);
    let init = branch_of(&runs[0]);
    if !init.as_os_str().is_empty() {
        md = md.replacen(
            "\n\n## Runs",
            &format!("\n\n{}## Runs", branch_line(&init)),
            1,
        );
    }
    if let Some(scale) = evaluate {
        let flags = if scale == Scale::default() {
            String::new()
        } else {
            format!(
                " --prompts {} --execute {} --round-prompts {}",
                scale.prompts, scale.execute, scale.round_prompts
            )
        };
        md = md.replacen(
            "`gentrack report",
            &format!("`gentrack report --evaluate{flags}"),
            1,
        );
    }
    let verdicts = verdicts::verdicts(&runs, &finals, &start_generator(&runs));
    md += &tables(&runs, &finals, &verdicts);
    let md_path = out.join("report.md");
    gentrack_atomic::write_bytes(&md_path, md.as_bytes()).map_err(io(&md_path))?;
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
    gentrack_atomic::write_bytes(&csv_path, csv.as_bytes()).map_err(io(&csv_path))?;
    // One panel per curve, a line per run: GenTrack beside its controls.
    let curves = [
        ("reward mean of candidates (-S_exec)", "s_exec_mean", -1.0),
        ("Succ of candidates (%)", "succ_percent", 1.0),
        ("accepted share of candidates", "accepted_share", 1.0),
        (
            "Succ on held-out prompts (%)",
            "validation_succ_percent",
            1.0,
        ),
        ("R@1 on held-out prompts", "r_precision_top1", 1.0),
        ("FID on held-out prompts", "fid", 1.0),
        ("tracker SR, test splits (%)", "test_sr_percent", 1.0),
        ("tracker MPJPE, test splits (mm)", "test_mpjpe_mm", 1.0),
        ("tracker SR, validation (%)", "tracker_sr_percent", 1.0),
        ("tracker MPJPE, validation (mm)", "tracker_mpjpe_mm", 1.0),
    ];
    // A line per row of the tables (the mean over its seeds), named once, in the first panel.
    let g0 = start_generator(&runs);
    let mut lines: Vec<(String, Vec<&str>)> = Vec::new();
    for run in &runs {
        let name =
            verdicts::Arm::of(run, &g0).map_or_else(|| run.name.clone(), |a| a.name().to_owned());
        match lines.iter_mut().find(|(n, _)| *n == name) {
            Some((_, members)) => members.push(&run.name),
            None => lines.push((name, vec![&run.name])),
        }
    }
    let panels = curves
        .iter()
        .enumerate()
        .map(|(p, (title, key, sign))| gentrack_plot::Panel {
            title: (*title).into(),
            x_label: "round".into(),
            equal_aspect: false,
            layers: lines
                .iter()
                .enumerate()
                .map(|(k, (name, members))| {
                    let mut by_round: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
                    for r in rows
                        .iter()
                        .filter(|r| r["run"].as_str().is_some_and(|n| members.contains(&n)))
                    {
                        if let (Some(round), Some(v)) = (r["round"].as_u64(), r[*key].as_f64()) {
                            by_round.entry(round).or_default().push(sign * v);
                        }
                    }
                    let seeds = members.len();
                    gentrack_plot::Layer {
                        label: match (p, seeds) {
                            (0, 1) => name.clone(),
                            (0, n) => format!("{name} ({n} seeds)"),
                            _ => String::new(),
                        },
                        color: PALETTE[k % PALETTE.len()],
                        mark: gentrack_plot::Mark::Line,
                        points: by_round
                            .into_iter()
                            .map(|(round, v)| {
                                (round as f64, v.iter().sum::<f64>() / v.len() as f64)
                            })
                            .collect(),
                    }
                })
                .collect(),
        })
        .collect();
    let png = out.join("rounds.png");
    let branch = branch_of(&runs[0]);
    gentrack_plot::Figure {
        title: format!(
            "GenTrack loop per round, branch {}: a line per row (mean over its seeds)",
            branch_name(&branch)
        ),
        columns: 5,
        panel_size: (420, 420),
        panels,
    }
    .write_png(&png)?;
    let report = json!({
        "report_md": md_path.display().to_string(),
        "rounds_csv": csv_path.display().to_string(),
        "curves_png": png.display().to_string(),
        "runs": variants,
        "rows": rows,
        "final": finals,
        "verdicts": verdicts,
    });
    Ok((report, md))
}

/// What the report shows of the final evaluations: the protocol, the baselines, each run's final
/// tracker and generator and every round's generator (`None`: not measured, or the run did not
/// finish), and the figures.
#[derive(Debug, Default, serde::Serialize)]
struct Finals {
    protocol: Option<Protocol>,
    baselines: BaselineRows,
    runs: BTreeMap<String, Option<FinalRow>>,
    rounds: BTreeMap<String, Option<BTreeMap<u64, GeneratorRow>>>,
    /// Every round's exported tracker on the test splits, of the runs that train it.
    round_trackers: BTreeMap<String, Option<BTreeMap<u64, TrackerRow>>>,
    figures: Option<figures::Shown>,
}

/// The baselines as far as they were measured.
#[derive(Debug, Default, serde::Serialize)]
struct BaselineRows {
    t0: Option<TrackerRow>,
    g0: Option<GeneratorRow>,
    external: Option<TrackerRow>,
}

impl Finals {
    fn run(&self, name: &str) -> Option<&FinalRow> {
        self.runs.get(name).and_then(Option::as_ref)
    }
}

/// What the figures show, beside them in the report's folder.
const FIGURES: &str = "figures.json";

/// The final evaluations of the runs (`<run>/final/evaluation.json`) and the baselines
/// (`<out>/baselines`): measured first with `evaluate`, else read where they exist.
fn final_results(runs: &[Run], out: &Path, evaluate: Option<Scale>) -> Result<Finals> {
    let first = &runs[0];
    let lp = first.loop_settings();
    let t0 = first
        .config
        .tracker
        .init
        .clone()
        .ok_or_else(|| ReportError::Input {
            path: first.dir.join("config.toml"),
            reason:
                "no tracker.init: the runs' starting tracker (T_0) is the tracker table's baseline"
                    .into(),
        })?;
    let g0 = start_generator(runs);
    // Shared by every run folder beside the first (runs/experiments/*), so each experiment's
    // report reuses them; a dot-name keeps `runs/experiments/*` globs to the runs. One folder a
    // branch: each has its own T_0.
    let base_dir = first
        .dir
        .parent()
        .map_or_else(|| out.join(".baselines"), |p| p.join(".baselines"))
        .join(branch_name(&t0));
    let mut result = Finals::default();
    let Some(scale) = evaluate else {
        result.protocol = gentrack_records::read_json(&base_dir.join(PROTOCOL)).ok();
        result.baselines = BaselineRows {
            t0: read_cached(&base_dir.join(T0_CACHE)),
            g0: read_cached(&base_dir.join(G0_CACHE)),
            external: read_cached(&base_dir.join(EXTERNAL_CACHE)),
        };
        for r in runs {
            let fin = r.dir.join(FINAL_DIR);
            let row = read_cached(&fin.join(FINAL_EVALUATION));
            result.runs.insert(r.name.clone(), row);
            let rounds = read_cached(&fin.join(ROUND_GENERATORS));
            result.rounds.insert(r.name.clone(), rounds);
            let trackers = read_cached(&fin.join(ROUND_TRACKERS));
            result.round_trackers.insert(r.name.clone(), trackers);
        }
        result.figures = gentrack_records::read_json(&out.join(FIGURES)).ok();
        return Ok(result);
    };
    let executor = fixed_executor(Path::new(EXECUTOR))?;
    let protocol = Protocol::new(&executor, lp.guidance, scale)?;
    let sources = sources(first.config.set.library.clone(), lp.corpus.clone())?;
    let b = baselines(&t0, &g0, &sources, &protocol, &base_dir)?;
    result.baselines = BaselineRows {
        t0: Some(b.t0),
        g0: Some(b.g0),
        external: Some(b.external),
    };
    for r in runs {
        let fin = r.dir.join(FINAL_DIR);
        // Unchanged networks are their start's: T_0's row, G_0's (or the starting generator's,
        // final-G replay's, once its run is measured).
        let l = r.loop_settings();
        let unchanged = Unchanged {
            tracker: (!l.updates.tracker())
                .then(|| result.baselines.t0.clone())
                .flatten(),
            generator: if l.updates.generator() {
                None
            } else if l.generator == g0 {
                result.baselines.g0.clone()
            } else {
                runs.iter()
                    .find(|o| o.dir.join(FINAL_DIR).join("generator.safetensors") == l.generator)
                    .and_then(|o| result.run(&o.name))
                    .map(|f| f.generator.clone())
            },
        };
        let row = evaluate_final(&fin, &sources, &protocol, &unchanged)
            .inspect_err(|e| eprintln!("report: {}: {e}", r.name))
            .ok();
        result.runs.insert(r.name.clone(), row);
        let rounds = (scale.round_prompts > 0 && l.updates.generator())
            .then(|| {
                round_generators(&r.dir).and_then(|g| {
                    Ok(evaluate_rounds(
                        &g,
                        &fin,
                        &sources,
                        &protocol,
                        scale.round_prompts,
                    )?)
                })
            })
            .transpose()
            .inspect_err(|e| eprintln!("report: {}: the rounds' generators: {e}", r.name))
            .ok()
            .flatten();
        result.rounds.insert(r.name.clone(), rounds);
        let trains = r.loop_settings().updates.tracker();
        let trackers = round_trackers(r)
            .filter(|_| trains)
            .map(|t| Ok(evaluate_round_trackers(&t, &fin, &sources, &protocol)?))
            .transpose()
            .inspect_err(|e: &ReportError| {
                eprintln!("report: {}: the rounds' trackers: {e}", r.name)
            })
            .ok()
            .flatten();
        result.round_trackers.insert(r.name.clone(), trackers);
    }
    gentrack_records::write_json(&base_dir.join(PROTOCOL), &protocol)?;
    // The pictures show the GenTrack run (or the first run measured) against the baselines.
    let measured = |r: &&Run| result.run(&r.name).is_some();
    let shown = runs
        .iter()
        .filter(measured)
        .find(|r| verdicts::Arm::of(r, &g0) == Some(verdicts::Arm::GenTrack))
        .or_else(|| runs.iter().find(measured));
    if let Some(r) = shown {
        eprintln!("report: drawing the figures of {}", r.name);
        let fin = r.dir.join(FINAL_DIR);
        let drawn = figures::draw(
            &figures::Inputs {
                executor: executor.clone(),
                tracker: fin.join("tracker.safetensors"),
                g0: g0.clone(),
                aligned: fin.join("generator.safetensors"),
                guidance: lp.guidance,
                sources: sources.clone(),
            },
            out,
        )?;
        let shown = figures::Shown {
            run: r.name.clone(),
            figures: drawn,
        };
        gentrack_records::write_json(&out.join(FIGURES), &shown)?;
        result.figures = Some(shown);
    }
    result.protocol = Some(protocol);
    Ok(result)
}

/// Each round's generator in a run's checkpoint store (`generator-v<R>`), by round.
fn round_generators(run: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let kind = gentrack_proto::CheckpointKind::Generator;
    let store = gentrack_transport::CheckpointStore::new(&run.join(CHECKPOINTS))?;
    Ok(store
        .versions(kind)?
        .into_iter()
        .map(|v| (v, store.path(kind, v)))
        .collect())
}

/// A network's row for a round: `start`'s at round 0 or where the run never `updates` it; the
/// final evaluation's at the `last` round where the network's last round is measured there;
/// else the round's measured row, when measured.
fn round_row<'a, T>(
    round: u32,
    updates: bool,
    start: Option<&'a T>,
    measured: Option<&'a Option<BTreeMap<u64, T>>>,
    last: Option<(u32, Option<&'a T>)>,
) -> Option<&'a T> {
    match last {
        _ if round == 0 || !updates => start,
        Some((last_round, final_row)) if round == last_round => final_row,
        _ => measured?.as_ref()?.get(&u64::from(round)),
    }
}

/// Each finished round's exported tracker in a run's checkpoint store before the last (whose
/// export is the final tracker), by round; `None` while a round's export is missing.
fn round_trackers(run: &Run) -> Option<Vec<(u64, PathBuf)>> {
    let store = gentrack_transport::CheckpointStore::new(&run.dir.join(CHECKPOINTS)).ok()?;
    let kind = gentrack_proto::CheckpointKind::Tracker;
    run.rounds
        .iter()
        .filter(|r| r.round > 0 && r.round < run.loop_settings().rounds)
        .map(|r| {
            let path = store.path(kind, r.export_tracker_version);
            path.is_file().then_some((u64::from(r.round), path))
        })
        .collect()
}

/// G_0: the generator most runs start from (final-G replay starts from another).
fn start_generator(runs: &[Run]) -> PathBuf {
    let mut starts: BTreeMap<&Path, usize> = BTreeMap::new();
    for r in runs {
        *starts.entry(&r.loop_settings().generator).or_insert(0) += 1;
    }
    starts
        .into_iter()
        .max_by_key(|(_, n)| *n)
        .map(|(p, _)| p.to_path_buf())
        .unwrap_or_default()
}

/// What a run changes from GenTrack, in words.
fn label(run: &Run) -> String {
    format!("{} ({})", run.name, describe(run.loop_settings()))
}

/// A loop's variant in words: every setting a row of the tables differs by, not its seeds.
fn describe(l: &gentrack_node::config::LoopSection) -> String {
    let named = |v: Value| v.as_str().unwrap_or("").to_owned();
    let mut parts = vec![format!(
        "updates {}",
        named(serde_json::to_value(l.updates).unwrap_or_default())
    )];
    if l.reward != gentrack_node::config::Reward::Exec {
        parts.push(format!(
            "reward {}",
            named(serde_json::to_value(l.reward).unwrap_or_default())
        ));
    }
    if l.judge != gentrack_node::config::Judge::Lagged {
        parts.push(format!(
            "judge {}",
            named(serde_json::to_value(l.judge).unwrap_or_default())
        ));
    }
    if l.objective != gentrack_node::config::Objective::FlowGrpo {
        parts.push(l.objective.name().to_owned());
    }
    if l.tracker_references == gentrack_node::config::TrackerReferences::Base {
        parts.push("base references only".into());
    }
    if l.generated_pool == gentrack_node::config::PoolSource::Bank {
        parts.push("replay bank".into());
    }
    if l.grpo.kl_weight == 0.0 {
        parts.push("no KL".into());
    }
    if l.grpo.rehearse_every == 0 {
        parts.push("no rehearsal".into());
    }
    parts.join(", ")
}

/// `mean ± sample sd` of the numbers `read` finds (the mean alone for one), or `-`.
fn spread(rows: &[&FinalRow], read: impl Fn(&FinalRow) -> Option<f64>, digits: usize) -> String {
    let xs: Vec<f64> = rows.iter().filter_map(|v| read(v)).collect();
    if xs.is_empty() {
        return "-".into();
    }
    let mean = verdicts::mean(&xs);
    match verdicts::sample_sd(&xs) {
        Some(sd) => format!("{mean:.digits$} ± {sd:.digits$}"),
        None => format!("{mean:.digits$}"),
    }
}

/// A split's SR in a tracker row.
fn split_sr(t: &TrackerRow, split: &str) -> Option<f64> {
    t.splits.get(split).map(|s| s.sr_percent)
}

/// Rows that differ only in their seeds, side by side: mean and spread of the main numbers.
fn seed_table(runs: &[Run], finals: &Finals, splits: &[String]) -> String {
    let mut groups: BTreeMap<String, Vec<&Run>> = BTreeMap::new();
    for r in runs.iter().filter(|r| finals.run(&r.name).is_some()) {
        let l = r.loop_settings();
        let key = format!(
            "{} [{}{}]",
            describe(l),
            l.generator.display(),
            l.judge_tracker
                .as_ref()
                .map_or(String::new(), |j| format!(", judge {}", j.display()))
        );
        groups.entry(key).or_default().push(r);
    }
    let groups: Vec<(String, Vec<&Run>)> =
        groups.into_iter().filter(|(_, g)| g.len() > 1).collect();
    if groups.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "\n### Seeds\n\nRows that differ only in their seeds (`gentrack experiment --seed N`): mean ± sample \
         standard deviation over them.\n\n| variant | runs (loop seeds) |",
    );
    for sp in splits {
        s += &format!(" SR {sp} (%) |");
    }
    s += " MPJPE (mm) | Succ (%) | E_joint (rad) | R@1 | FID |\n|---|---|";
    for _ in splits {
        s += "---|";
    }
    s += "---|---|---|---|---|\n";
    for (key, members) in groups {
        let f: Vec<&FinalRow> = members.iter().filter_map(|r| finals.run(&r.name)).collect();
        let names: Vec<String> = members
            .iter()
            .map(|r| format!("{} ({})", r.name, r.loop_settings().seed))
            .collect();
        s += &format!("| {key} | {} |", names.join(", "));
        for sp in splits {
            s += &format!(" {} |", spread(&f, |v| split_sr(&v.tracker, sp), 1));
        }
        s += &format!(
            " {} | {} | {} | {} | {} |\n",
            spread(&f, |v| Some(v.tracker.all.mpjpe_mm), 1),
            spread(&f, |v| v.generator.succ_percent, 1),
            spread(&f, |v| v.generator.e_joint_rad, 3),
            spread(&f, |v| v.generator.r_precision_top1, 3),
            spread(&f, |v| v.generator.fid, 4),
        );
    }
    s
}

fn pct(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.1}"))
}

/// The paper's tables from the final evaluations: the claims' verdicts, tracker, generator,
/// three ablation panels.
fn tables(runs: &[Run], finals: &Finals, verdicts: &[verdicts::Verdict]) -> String {
    let mut s = String::from("\n## Final evaluation (the paper's tables)\n\n");
    let Some(protocol) = &finals.protocol else {
        s += "Not measured yet: `gentrack report --evaluate <runs...>` runs the final evaluation \
              of every finished run and of the baselines (cached; later reports reuse it).\n";
        return s;
    };
    s += &format!(
        "Protocol (every row): trackers on every test split, rapier; generators on the first {} \
         prompts of assets/generator/suite.txt (ODE, {} Euler steps, guidance {}), {} of them \
         executed by one fixed frozen executor that judges no run, holosoma's released tracker \
         imported, {} (sha256 {}), seed {}. Budgets and seeds of \
         each run: the Runs table above; rows run with several seeds have their spread in the \
         Seeds table.\n\n",
        protocol.prompts,
        protocol.ode_steps,
        protocol.guidance,
        protocol.execute,
        protocol.executor.display(),
        &protocol.executor_sha256[..12.min(protocol.executor_sha256.len())],
        protocol.seed,
    );
    s += &verdicts::markdown(verdicts);
    let b = &finals.baselines;
    let splits: Vec<String> =
        b.t0.as_ref()
            .map(|t| t.splits.keys().cloned().collect())
            .unwrap_or_default();
    // Tracker table.
    s += "\n### Tracker\n\n| tracker |";
    for sp in &splits {
        s += &format!(" SR {sp} (%) |");
    }
    s += " MPJPE (mm) | E_g (mm) | MPJVE (m/s) | RootVelErr (m/s) |\n|---|";
    for _ in &splits {
        s += "---|";
    }
    s += "---|---|---|---|\n";
    let tracker_line = |name: &str, t: &TrackerRow| -> String {
        let mut line = format!("| {name} |");
        for sp in &splits {
            let cell = match t.splits.get(sp) {
                Some(c) if c.cases > 0 => pct(Some(c.sr_percent)),
                _ => "-".into(),
            };
            line += &format!(" {cell} |");
        }
        let a = &t.all;
        line + &format!(
            " {} | {} | {} | {} |\n",
            opt(Some(a.mpjpe_mm), 1),
            opt(Some(a.e_g_mm), 1),
            opt(Some(a.mpjve_mps), 3),
            opt(Some(a.root_vel_err_mps), 3)
        )
    };
    if let Some(external) = &b.external {
        s += &tracker_line(
            "external policy (holosoma's released PPO policy, frozen)",
            external,
        );
    }
    if let Some(t0) = &b.t0 {
        s += &tracker_line("T_0", t0);
    }
    let g0 = start_generator(runs);
    for r in runs {
        let Some(f) = finals.run(&r.name) else {
            continue;
        };
        let l = r.loop_settings();
        if l.updates.tracker() {
            s += &tracker_line(&label(r), &f.tracker);
        }
    }
    // Generator table.
    s += "\n### Generator\n\n| generator | Succ (%) | E_joint (rad) | E_key (m) | R@1 | R@2 | R@3 | MM-Dist | FID | Diversity |\n|---|---|---|---|---|---|---|---|---|---|\n";
    let generator_line = |name: &str, g: &GeneratorRow| -> String {
        format!(
            "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            pct(g.succ_percent),
            opt(g.e_joint_rad, 3),
            opt(g.e_key_m, 3),
            opt(g.r_precision_top1, 3),
            opt(g.r_precision_top2, 3),
            opt(g.r_precision_top3, 3),
            opt(g.mm_dist, 3),
            opt(g.fid, 4),
            opt(g.diversity, 3),
        )
    };
    if let Some(g) = &b.g0 {
        s += &generator_line("G_0", g);
    }
    for r in runs {
        if let Some(f) = finals.run(&r.name)
            && r.loop_settings().updates.generator()
        {
            s += &generator_line(&label(r), &f.generator);
        }
    }
    // Ablation panels: the GenTrack row in each, for reference.
    for panel in verdicts::Panel::ALL {
        let name = panel.name();
        let members: Vec<(&Run, &FinalRow)> = runs
            .iter()
            .filter(|r| {
                verdicts::Arm::of(r, &g0)
                    .is_some_and(|a| a == verdicts::Arm::GenTrack || a.panel() == Some(panel))
            })
            .filter_map(|r| Some((r, finals.run(&r.name)?)))
            .collect();
        if members.len() < 2 {
            continue;
        }
        s += &format!("\n### Ablation: {name}\n\n| run |");
        for sp in &splits {
            s += &format!(" SR {sp} (%) |");
        }
        s += " Succ (%) | R@1 | E_joint (rad) | E_key (m) | FID |\n|---|";
        for _ in &splits {
            s += "---|";
        }
        s += "---|---|---|---|---|\n";
        for (r, f) in members {
            s += &format!("| {} |", label(r));
            for sp in &splits {
                s += &format!(" {} |", pct(split_sr(&f.tracker, sp)));
            }
            let g = &f.generator;
            s += &format!(
                " {} | {} | {} | {} | {} |\n",
                pct(g.succ_percent),
                opt(g.r_precision_top1, 3),
                opt(g.e_joint_rad, 3),
                opt(g.e_key_m, 3),
                opt(g.fid, 4)
            );
        }
    }
    s += &seed_table(runs, finals, &splits);
    if let Some(shown) = &finals.figures {
        let f = &shown.figures;
        s += &format!(
            "\n### Figures ({})\n\nQualitative: \"{}\" (seed 0) from G_0 and from the run's final generator, \
             both executed by the fixed executor; the held-out reference {} under T_0 and under \
             the run's final tracker; five uniformly spaced phases, the G1 rendered, reference \
             (blue) beside execution (red). The last row animated: \
             [qualitative.apng](qualitative.apng).\n\n![qualitative](qualitative.png)\n\n",
            shown.run, f.prompt, f.heldout_clip,
        );
        let g = &f.gap;
        s += &format!(
            "Reference-execution gap: the final generator's {} references executed by the fixed \
             executor, {} paired windows of {} s; in the shared PCA a window's execution lies {:.2} \
             reference spreads from its reference.\n\n| statistic | reference | execution |\n|---|---|---|\n",
            g.pairs,
            g.windows,
            gentrack_gap::WINDOW_S,
            g.relative_pca_gap
        );
        for st in &g.statistics {
            s += &format!(
                "| {} ({}) | {} | {} |\n",
                st.name,
                st.unit,
                opt(Some(st.reference_mean), 3),
                opt(Some(st.execution_mean), 3)
            );
        }
        s += "\n![gap](gap.png)\n";
    }
    s
}
