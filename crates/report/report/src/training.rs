//! What people read of `train tracker` runs: one run's learning curves beside its checkpoint,
//! and several runs compared (`gentrack train compare`): their curves in one PNG against the
//! environment steps or the CPU seconds they cost, and each run's level where all of them
//! reached (the comparison at equal cost).

use std::path::{Path, PathBuf};

use gentrack_plot::{Chart, Figure, Layer, Mark, Panel, Series};
use gentrack_records::{DistillIteration, TrackerIteration};

use crate::{ReportError, Result};

/// Draws `<out>.curves.png` from a run's per-iteration records; says whether its text could be
/// drawn (a font was found).
pub fn learning_curves(history: &[TrackerIteration], out: &Path) -> Result<(PathBuf, bool)> {
    let mut path = out.as_os_str().to_owned();
    path.push(".curves.png");
    let path = PathBuf::from(path);
    let panel = |title: &str, read: fn(&TrackerIteration) -> Option<f64>| Series {
        title: title.to_owned(),
        points: history
            .iter()
            .filter_map(|r| Some((r.total_env_steps as f64, read(r)?)))
            .collect(),
    };
    let chart = Chart {
        title: format!("tracker training: {}", out.display()),
        x_label: "environment steps".into(),
        columns: 3,
        series: vec![
            panel("mean episode return", |r| r.ppo.mean_episode_return),
            panel("mean episode length (steps)", |r| r.ppo.mean_episode_length),
            panel("mean reward per step", |r| Some(r.ppo.mean_step_reward)),
            panel("KL", |r| Some(r.ppo.kl)),
            panel("learning rate", |r| Some(r.ppo.learning_rate)),
            panel("mean action std", |r| Some(r.ppo.mean_std)),
            panel("value loss", |r| Some(r.ppo.value_loss)),
            panel("entropy", |r| Some(r.ppo.entropy)),
            panel("env steps per second", |r| Some(r.env_steps_per_s)),
        ],
    };
    let with_text = chart.write_png(&path)?;
    Ok((path, with_text))
}

/// The learning curves of a distillation run (`train distill`), beside its checkpoint as
/// `<out>.curves.png`; says whether the text was drawn.
pub fn distillation_curves(
    history: &[gentrack_records::DistillIteration],
    out: &Path,
) -> Result<(PathBuf, bool)> {
    let mut path = out.as_os_str().to_owned();
    path.push(".curves.png");
    let path = PathBuf::from(path);
    type Read = fn(&gentrack_records::DistillIteration) -> Option<f64>;
    let panel = |title: &str, read: Read| Series {
        title: title.to_owned(),
        points: history
            .iter()
            .filter_map(|r| Some((r.total_env_steps as f64, read(r)?)))
            .collect(),
    };
    let chart = Chart {
        title: format!("tracker distillation (DAgger): {}", out.display()),
        x_label: "environment steps".into(),
        columns: 3,
        series: vec![
            panel("action MSE on the iteration's new states", |r| {
                Some(r.fresh_loss)
            }),
            panel("action MSE of the updates", |r| Some(r.loss)),
            panel("teacher's share of the actions (beta)", |r| Some(r.beta)),
            panel("mean episode length (steps)", |r| r.mean_episode_length),
            panel("falls per 1,000 steps", |r| {
                Some(1e3 * r.falls as f64 / r.env_steps.max(1) as f64)
            }),
            panel("mean reward per step", |r| Some(r.mean_step_reward)),
        ],
    };
    let with_text = chart.write_png(&path)?;
    Ok((path, with_text))
}

/// What the runs are compared against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// CPU seconds of every thread (the records' `cpu_s`, summed).
    Cpu,
    /// Environment steps.
    Steps,
}

impl Axis {
    /// The unit, as the comparison's JSON names it.
    pub fn unit(self) -> &'static str {
        match self {
            Axis::Cpu => "cpu_s",
            Axis::Steps => "env_steps",
        }
    }

    fn label(self) -> &'static str {
        match self {
            Axis::Cpu => "CPU seconds (all threads)",
            Axis::Steps => "environment steps",
        }
    }
}

/// The runs compared: where all of them reached, and each run's levels there and at its end.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Comparison {
    /// [`Axis::unit`].
    pub x: &'static str,
    /// The least x any run reached: where they are compared.
    pub common_x: f64,
    pub png: PathBuf,
    pub runs: Vec<ComparedRun>,
}

/// One run of a [`Comparison`]; the levels are of the smoothed curves.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ComparedRun {
    pub name: String,
    pub iterations: usize,
    pub env_steps: usize,
    pub x_total: f64,
    pub episode_length_steps_at_common_x: Option<f64>,
    pub episode_length_steps_final: Option<f64>,
    pub episode_return_at_common_x: Option<f64>,
    pub episode_return_final: Option<f64>,
    pub step_reward_at_common_x: Option<f64>,
    pub step_reward_final: Option<f64>,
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

/// What a comparison reads of one iteration of any training run: a PPO run's
/// ([`TrackerIteration`]) or a distillation's ([`DistillIteration`], which has no episode
/// return), so that runs of either kind share one chart.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    pub iteration: usize,
    pub total_env_steps: usize,
    pub cpu_s: Option<f64>,
    pub mean_episode_length: Option<f64>,
    pub mean_episode_return: Option<f64>,
    pub mean_step_reward: f64,
}

impl From<&TrackerIteration> for CurvePoint {
    fn from(r: &TrackerIteration) -> CurvePoint {
        CurvePoint {
            iteration: r.iteration,
            total_env_steps: r.total_env_steps,
            cpu_s: r.cpu_s,
            mean_episode_length: r.ppo.mean_episode_length,
            mean_episode_return: r.ppo.mean_episode_return,
            mean_step_reward: r.ppo.mean_step_reward,
        }
    }
}

impl From<&DistillIteration> for CurvePoint {
    fn from(r: &DistillIteration) -> CurvePoint {
        CurvePoint {
            iteration: r.iteration,
            total_env_steps: r.total_env_steps,
            cpu_s: r.cpu_s,
            mean_episode_length: r.mean_episode_length,
            mean_episode_return: None,
            mean_step_reward: r.mean_step_reward,
        }
    }
}

/// A training run's metrics file as curve points: `train tracker`'s records, else `train
/// distill`'s; neither, the error says what each reading found.
pub fn read_curve(path: &Path) -> Result<Vec<CurvePoint>> {
    let ppo = match gentrack_records::read_lines::<TrackerIteration>(path) {
        Ok(records) => return Ok(records.iter().map(CurvePoint::from).collect()),
        Err(e) => e,
    };
    match gentrack_records::read_lines::<DistillIteration>(path) {
        Ok(records) => Ok(records.iter().map(CurvePoint::from).collect()),
        Err(distill) => Err(ReportError::Input {
            path: path.to_owned(),
            reason: format!(
                "neither a `train tracker` metrics file ({ppo}) nor a `train distill` one ({distill})"
            ),
        }),
    }
}

/// Each iteration's x: cumulative CPU seconds or environment steps.
fn xs(name: &str, records: &[CurvePoint], axis: Axis) -> Result<Vec<f64>> {
    match axis {
        Axis::Steps => Ok(records.iter().map(|r| r.total_env_steps as f64).collect()),
        Axis::Cpu => {
            let mut total = 0.0;
            records
                .iter()
                .map(|r| {
                    total += r.cpu_s.ok_or_else(|| ReportError::Input {
                        path: PathBuf::from(name),
                        reason: format!("iteration {} has no `cpu_s`", r.iteration),
                    })?;
                    Ok(total)
                })
                .collect()
        }
    }
}

/// Compares `runs` (name, records) against `axis`, the curves smoothed over `window`
/// iterations, and draws them into `png`.
pub fn compare(
    runs: &[(String, Vec<CurvePoint>)],
    axis: Axis,
    window: usize,
    png: &Path,
) -> Result<Comparison> {
    let window = window.max(1);
    let mut all_x = Vec::new();
    for (name, records) in runs {
        if records.is_empty() {
            return Err(ReportError::Input {
                path: PathBuf::from(name),
                reason: "no iterations".into(),
            });
        }
        all_x.push(xs(name, records, axis)?);
    }
    let common_x = all_x
        .iter()
        .map(|x| x.last().copied().unwrap_or(0.0))
        .fold(f64::INFINITY, f64::min);
    type Field = fn(&CurvePoint) -> Option<f64>;
    let fields: [(&str, Field); 3] = [
        ("mean episode length (steps)", |r| r.mean_episode_length),
        ("mean episode return", |r| r.mean_episode_return),
        ("mean reward per step", |r| Some(r.mean_step_reward)),
    ];
    // Per run and field: the smoothed curve's level at the common x and at its end.
    let mut levels = vec![[(None, None); 3]; runs.len()];
    let mut panels = Vec::new();
    for (f, (title, field)) in fields.iter().enumerate() {
        let mut layers = Vec::new();
        for (k, ((name, records), x)) in runs.iter().zip(&all_x).enumerate() {
            let points: Vec<(f64, f64)> = records
                .iter()
                .zip(x)
                .filter_map(|(r, &x)| Some((x, field(r)?)))
                .collect();
            let curve = smooth(&points, window);
            levels[k][f] = (at(&curve, common_x), curve.last().map(|p| p.1));
            layers.push(Layer {
                label: name.clone(),
                color: super::PALETTE[k % super::PALETTE.len()],
                mark: Mark::Line,
                points: curve,
            });
        }
        panels.push(Panel {
            title: format!("{title}, moving average of {window}"),
            x_label: axis.label().into(),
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
    .write_png(png)?;
    let runs = runs
        .iter()
        .zip(&all_x)
        .zip(levels)
        .map(
            |(((name, records), x), [length, ret, reward])| ComparedRun {
                name: name.clone(),
                iterations: records.len(),
                env_steps: records.last().map_or(0, |r| r.total_env_steps),
                x_total: x.last().copied().unwrap_or(0.0),
                episode_length_steps_at_common_x: length.0,
                episode_length_steps_final: length.1,
                episode_return_at_common_x: ret.0,
                episode_return_final: ret.1,
                step_reward_at_common_x: reward.0,
                step_reward_final: reward.1,
            },
        )
        .collect();
    Ok(Comparison {
        x: axis.unit(),
        common_x,
        png: png.to_owned(),
        runs,
    })
}

/// One generator's evaluation along its run (`eval generator --json` of a checkpoint).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GeneratorPoint {
    pub steps: usize,
    pub r_precision_top1: Option<f64>,
    pub r_precision_top3: Option<f64>,
    pub fid: Option<f64>,
    pub valid_percent: f64,
    pub jerk_mps3: f64,
}

impl GeneratorPoint {
    /// The generator's own row of `report`, at `steps`; refused (naming `path`) without one.
    pub fn from_report(
        steps: usize,
        report: &gentrack_eval::generator::GeneratorReport,
        path: &Path,
    ) -> Result<GeneratorPoint> {
        let row = report.generator_row().ok_or_else(|| ReportError::Input {
            path: path.to_owned(),
            reason: "no generator row".into(),
        })?;
        Ok(GeneratorPoint {
            steps,
            r_precision_top1: row.r_precision_top1,
            r_precision_top3: row.r_precision_top3,
            fid: row.fid,
            valid_percent: 100.0 * row.valid_frac,
            jerk_mps3: row.jerk_mps3,
        })
    }
}

/// Several generator runs' evaluations against their optimiser steps, one panel a metric, drawn
/// into `png`; says whether the text was drawn. Each run's points are drawn in step order.
pub fn generator_curves(runs: &[(String, Vec<GeneratorPoint>)], png: &Path) -> Result<bool> {
    type Field = fn(&GeneratorPoint) -> Option<f64>;
    let fields: [(&str, Field); 5] = [
        ("R@1 (TMR-G1, among 32)", |p| p.r_precision_top1),
        ("R@3", |p| p.r_precision_top3),
        ("FID", |p| p.fid),
        ("valid, every check (%)", |p| Some(p.valid_percent)),
        ("jerk (m/s^3)", |p| Some(p.jerk_mps3)),
    ];
    let panels = fields
        .iter()
        .map(|(title, field)| Panel {
            title: (*title).to_owned(),
            x_label: "optimiser steps".into(),
            equal_aspect: false,
            layers: runs
                .iter()
                .enumerate()
                .flat_map(|(k, (name, points))| {
                    let mut points: Vec<(f64, f64)> = points
                        .iter()
                        .filter_map(|p| Some((p.steps as f64, field(p)?)))
                        .collect();
                    points.sort_by(|a, b| a.0.total_cmp(&b.0));
                    let color = super::PALETTE[k % super::PALETTE.len()];
                    [
                        Layer {
                            label: name.clone(),
                            color,
                            mark: Mark::Line,
                            points: points.clone(),
                        },
                        Layer {
                            label: String::new(),
                            color,
                            mark: Mark::Dots,
                            points,
                        },
                    ]
                })
                .collect(),
        })
        .collect();
    Ok(Figure {
        title: "generator runs on validation".into(),
        columns: fields.len(),
        panel_size: (340, 280),
        panels,
    }
    .write_png(png)?)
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

    #[test]
    fn runs_are_compared_where_the_shorter_ended() {
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../assets/tracker/t0.safetensors.metrics.jsonl");
        let t0 = read_curve(&shipped).unwrap();
        let half = t0[..t0.len() / 2].to_vec();
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("compare.png");
        let runs = [("all".to_owned(), t0.clone()), ("half".to_owned(), half)];
        let c = compare(&runs, Axis::Steps, 1, &png).unwrap();
        assert_eq!(c.x, "env_steps");
        assert_eq!(c.common_x, c.runs[1].x_total);
        assert_eq!(c.runs[0].env_steps, t0.last().unwrap().total_env_steps);
        // Unsmoothed, both runs are the same run up to where the shorter ended.
        let (a, b) = (
            c.runs[0].step_reward_at_common_x.unwrap(),
            c.runs[1].step_reward_final.unwrap(),
        );
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} vs {b}");
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
        // A run with nothing in it is refused by name.
        let err = compare(&[("empty".to_owned(), Vec::new())], Axis::Cpu, 3, &png).unwrap_err();
        assert!(err.to_string().contains("empty"), "{err}");
    }

    #[test]
    fn a_distillation_and_a_ppo_run_share_a_chart_against_steps() {
        let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../assets/tracker");
        let ppo = read_curve(&assets.join("t0.safetensors.metrics.jsonl")).unwrap();
        let distill = read_curve(&assets.join("t0v2.safetensors.metrics.jsonl")).unwrap();
        assert!(ppo[0].mean_episode_return.is_some() && ppo[0].cpu_s.is_none());
        assert!(distill[0].mean_episode_return.is_none());
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("both.png");
        let runs = [("ppo".to_owned(), ppo), ("distill".to_owned(), distill)];
        let c = compare(&runs, Axis::Steps, 5, &png).unwrap();
        assert!(c.runs[1].step_reward_at_common_x.is_some());
        assert_eq!(c.runs[1].episode_return_final, None);
        // Against CPU seconds a run without them is refused by name.
        let err = compare(&runs, Axis::Cpu, 5, &png).unwrap_err().to_string();
        assert!(err.contains("ppo") || err.contains("distill"), "{err}");
        // A file that is neither kind says so, naming it.
        let bad = dir.path().join("bad.jsonl");
        std::fs::write(&bad, "{\"iteration\": 1}\n").unwrap();
        let err = read_curve(&bad).unwrap_err().to_string();
        assert!(
            err.contains("bad.jsonl") && err.contains("train distill"),
            "{err}"
        );
    }

    #[test]
    fn a_generators_evaluations_are_drawn_against_steps_and_a_report_without_its_row_refused() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../assets/generator/g0.eval/report.json");
        let mut report: gentrack_eval::generator::GeneratorReport =
            gentrack_records::read_json(&path).unwrap();
        let point = GeneratorPoint::from_report(4500, &report, &path).unwrap();
        let row = report.generator_row().unwrap();
        assert_eq!(point.r_precision_top1, row.r_precision_top1);
        assert_eq!(point.valid_percent, 100.0 * row.valid_frac);
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("g.png");
        let early = GeneratorPoint {
            steps: 900,
            ..point.clone()
        };
        generator_curves(&[("g0".to_owned(), vec![point, early])], &png).unwrap();
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
        report.generator = PathBuf::from("renamed.safetensors");
        let err = GeneratorPoint::from_report(1, &report, &path)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("report.json") && err.contains("no generator row"),
            "{err}"
        );
    }
}
