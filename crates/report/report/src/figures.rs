//! The report's pictures, rendered by the project: the qualitative figure (G1 poses at five
//! uniformly spaced phases, reference beside execution) and the reference-execution gap
//! diagnostic (`gentrack_gap`: shared PCA of paired windows, densities of five statistics).
//!
//! Qualitative figure, four rows: the same held-out prompt and seed from G_0 and from the
//! aligned (final) generator, both executed by the fixed frozen executor; one held-out registry
//! reference under T_0 and under the run's final tracker. A panel is the G1 rendered at that
//! frame (`gentrack_render`: its collision primitives and links, in perspective over a ground
//! grid): the reference in blue on the left, the execution in red on the right, each about its
//! own pelvis and turned alike so posture is compared, not drift (the gap diagnostic and the
//! tracker table measure drift). Beside it, `qualitative.apng` animates the last row: the
//! held-out reference and its execution by the run's final tracker, side by side.

use std::path::{Path, PathBuf};

use gentrack_engines::{EngineKind, EngineSpec};
use gentrack_eval::{Case, CaseResult, Tracker};
use gentrack_flow::{Generator, SampleOptions};
use gentrack_motion::{Clip, rep38};
use gentrack_plot::{Figure, Layer, Mark, Mosaic, Panel, Tile};
use gentrack_render::{Mannequin, Posed};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::SimConfig;
use serde::{Deserialize, Serialize};

use gentrack_eval::final_eval::Sources;

use gentrack_eval::run::RunError;

/// Phases a row shows.
pub const PHASES: usize = 5;
/// Generated references the gap diagnostic executes (the suite's first).
pub const GAP_PROMPTS: usize = 16;

const REFERENCE_COLOR: (u8, u8, u8) = (40, 90, 200);
const EXECUTION_COLOR: (u8, u8, u8) = (210, 50, 40);
/// A qualitative panel's size, pixels.
const PANEL: (u32, u32) = (260, 240);
/// The animation's frame size, pixels, its rate (every other frame of a 30 FPS clip) and its
/// longest stretch, seconds.
const PREVIEW: (u32, u32) = (360, 270);
const PREVIEW_FPS: f64 = 15.0;
const PREVIEW_SECONDS: f64 = 10.0;
/// Metres between the reference and its execution in a picture.
const SPACING: f64 = 0.9;

fn linear((r, g, b): (u8, u8, u8)) -> [f64; 3] {
    [r, g, b].map(|c| f64::from(c) / 255.0)
}

/// What the pictures compare.
#[derive(Debug, Clone)]
pub struct Inputs {
    /// The fixed frozen executor of generated motions (T_0).
    pub executor: PathBuf,
    /// The run's final tracker.
    pub tracker: PathBuf,
    pub g0: PathBuf,
    /// The run's final generator.
    pub aligned: PathBuf,
    pub guidance: f64,
    pub sources: Sources,
}

struct World {
    model: Model,
    kin: Kinematics,
    mannequin: Mannequin,
    engine: Box<dyn gentrack_sim::Engine>,
}

impl World {
    fn new() -> Result<World, RunError> {
        let model = Model::load_g1()?;
        let engine = EngineSpec::new(EngineKind::Rapier, SimConfig::default()).build(&model)?;
        Ok(World {
            kin: Kinematics::new(&model),
            mannequin: Mannequin::new(&model),
            model,
            engine,
        })
    }

    fn tracker(&self, path: &Path) -> Result<Tracker, RunError> {
        Ok(Tracker::load(path, &self.model)?)
    }

    fn run(&mut self, tracker: &mut Tracker, id: &str, clip: Clip) -> Result<CaseResult, RunError> {
        let case = Case {
            split: "figure".into(),
            id: id.into(),
            clip,
        };
        Ok(gentrack_eval::rollout(
            self.engine.as_mut(),
            &self.model,
            &self.kin,
            tracker,
            &case,
        )?)
    }
}

/// The suite's first `n` prompts.
fn prompts(sources: &Sources, n: usize) -> Result<Vec<String>, RunError> {
    let mut prompts = gentrack_eval::generator::read_suite(&sources.suite)?;
    prompts.truncate(n);
    Ok(prompts)
}

/// Deterministic samples (ODE, seed 0) of `generator` for `texts`, decoded, each text embedded
/// as the generator reads it.
fn generate(
    path: &Path,
    sources: &Sources,
    texts: &[String],
    guidance: f64,
) -> Result<Vec<Clip>, RunError> {
    let g =
        Generator::load(path, &gentrack_policy::candle_device()).map_err(|e| RunError::Load {
            path: path.to_owned(),
            source: Box::new(e),
        })?;
    let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
    let input = gentrack_eval::generator::prompt_input(&sources.corpus, &g, &refs)?;
    let frames = (gentrack_eval::generator::PROMPT_SECONDS * gentrack_flow::FPS).round() as usize;
    let options = SampleOptions {
        guidance,
        seed: 0,
        ..SampleOptions::default()
    };
    g.sample(&input, &vec![frames; input.len()], &options)?
        .iter()
        .map(|m| Ok(rep38::decode(m)?))
        .collect()
}

/// Frame `t` of `clip` (its last, past its end) in `color`.
fn posed(clip: &Clip, t: usize, color: (u8, u8, u8)) -> Posed {
    let t = t.min(clip.frames() - 1);
    Posed {
        root: clip.root_pose(t),
        q: clip.joints[t],
        color: linear(color),
    }
}

/// Frame `t` of a reference beside the same frame of its execution.
fn pair_at(r: &CaseResult, t: usize, world: &World, (w, h): (u32, u32)) -> gentrack_render::Image {
    gentrack_render::side_by_side(
        &world.mannequin,
        &world.kin,
        &[
            posed(&r.reference, t, REFERENCE_COLOR),
            posed(&r.execution, t, EXECUTION_COLOR),
        ],
        SPACING,
        w,
        h,
    )
}

/// A reference's layer and its execution's, in the figures' two colours (`labelled`: in the
/// legend).
fn reference_and_execution(
    mark: Mark,
    labelled: bool,
    reference: Vec<(f64, f64)>,
    execution: Vec<(f64, f64)>,
) -> Vec<Layer> {
    let label = |name: &str| if labelled { name.into() } else { String::new() };
    vec![
        Layer {
            label: label("reference"),
            color: REFERENCE_COLOR,
            mark,
            points: reference,
        },
        Layer {
            label: label("execution"),
            color: EXECUTION_COLOR,
            mark,
            points: execution,
        },
    ]
}

/// One row of the qualitative figure: `PHASES` panels of the pair.
fn row(name: &str, r: &CaseResult, world: &World) -> Vec<Tile> {
    let n = r.reference.frames();
    let fell = r
        .metrics
        .first_fall_frame
        .map(|f| format!(", fell {:.1} s", f as f64 / r.execution.fps));
    (0..PHASES)
        .map(|k| {
            let t = k * (n - 1) / (PHASES - 1);
            let image = pair_at(r, t, world, PANEL);
            Tile {
                caption: format!(
                    "{name} {:.2}{}",
                    k as f64 / (PHASES - 1) as f64,
                    if k == 0 {
                        fell.clone().unwrap_or_default()
                    } else {
                        String::new()
                    }
                ),
                width: image.width,
                height: image.height,
                rgb: image.rgb,
            }
        })
        .collect()
}

/// The pair animated, from frame 0 for at most [`PREVIEW_SECONDS`].
fn preview(r: &CaseResult, world: &World, path: &Path) -> crate::Result<usize> {
    let fps = r.reference.fps;
    let step = (fps / PREVIEW_FPS).round().max(1.0) as usize;
    let last = r.reference.frames().min((PREVIEW_SECONDS * fps) as usize);
    let frames: Vec<gentrack_render::Image> = (0..last)
        .step_by(step)
        .map(|t| pair_at(r, t, world, PREVIEW))
        .collect();
    gentrack_render::write_apng(path, &frames, fps / step as f64)?;
    Ok(frames.len())
}

/// `text` cut to `n` characters.
fn short(text: &str, n: usize) -> String {
    if text.chars().count() <= n {
        text.to_owned()
    } else {
        text.chars().take(n).collect::<String>() + "..."
    }
}

/// What the figures show (`figures.json` beside them): the prompt and held-out clip of the
/// qualitative figure, how each of its rows ran, and the gap diagnostic's numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Drawn {
    pub qualitative_png: PathBuf,
    /// The last qualitative row animated (APNG).
    pub qualitative_apng: PathBuf,
    pub qualitative_apng_frames: usize,
    pub gap_png: PathBuf,
    pub prompt: String,
    pub heldout_clip: String,
    pub qualitative_rows: Vec<RowRun>,
    pub gap: GapNumbers,
}

/// A run of the qualitative figure's row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowRun {
    pub row: String,
    pub fell: bool,
    pub first_fall_frame: Option<usize>,
    pub frames: usize,
    pub mpjpe_mm: f64,
    pub completion: f64,
}

/// The gap diagnostic's numbers (`gentrack_gap::GapReport` without its points).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GapNumbers {
    pub pairs: usize,
    pub windows: usize,
    pub explained_variance: [f64; 2],
    pub relative_pca_gap: f64,
    pub statistics: Vec<GapStatistic>,
}

/// One statistic's mean over the references and over the executions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GapStatistic {
    pub name: String,
    pub unit: String,
    pub reference_mean: f64,
    pub execution_mean: f64,
}

/// The figures a report shows, and whose run they are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Shown {
    pub run: String,
    #[serde(flatten)]
    pub figures: Drawn,
}

fn row_run(name: &str, r: &CaseResult) -> RowRun {
    RowRun {
        row: name.to_owned(),
        fell: r.metrics.fell,
        first_fall_frame: r.metrics.first_fall_frame,
        frames: r.metrics.frames,
        mpjpe_mm: r.metrics.mpjpe_mm(),
        completion: r.completion,
    }
}

/// The first reference of the `registry-heldout` split: its id and clip.
fn heldout_reference(sources: &Sources) -> Result<(String, Clip), RunError> {
    let splits = gentrack_splits::SplitSet::committed()?;
    let heldout = splits.get("registry-heldout")?;
    let root = gentrack_library::Library::root_or_default(sources.library.as_deref())?;
    let library = gentrack_library::Library::open(&root)?;
    let id = &heldout
        .clips
        .first()
        .ok_or_else(|| RunError::Setting("the split registry-heldout is empty".into()))?
        .id;
    Ok((id.clone(), library.load(id)?))
}

/// Draws `qualitative.png` and `gap.png` into `out`; returns what they show.
pub fn draw(inputs: &Inputs, out: &Path) -> crate::Result<Drawn> {
    let mut world = World::new()?;
    let mut executor = world.tracker(&inputs.executor)?;
    let mut trained = world.tracker(&inputs.tracker)?;
    let texts = prompts(&inputs.sources, GAP_PROMPTS)?;
    // Qualitative: prompt 0 from both generators, one held-out reference under both trackers.
    let first = std::slice::from_ref(&texts[0]);
    let g0 = generate(&inputs.g0, &inputs.sources, first, inputs.guidance)?.remove(0);
    let aligned_all = generate(&inputs.aligned, &inputs.sources, &texts, inputs.guidance)?;
    let (clip_id, heldout_clip) = heldout_reference(&inputs.sources)?;
    let rows = [
        ("G_0 / T_0", world.run(&mut executor, "g0", g0)?),
        (
            "aligned G / T_0",
            world.run(&mut executor, "aligned", aligned_all[0].clone())?,
        ),
        (
            "held-out / T_0",
            world.run(&mut executor, &clip_id, heldout_clip.clone())?,
        ),
        (
            "held-out / trained",
            world.run(&mut trained, &clip_id, heldout_clip)?,
        ),
    ];
    let mosaic = Mosaic {
        title: format!(
            "\"{}\" (seed 0); held-out {clip_id}; phase 0-1",
            short(&texts[0], 70)
        ),
        columns: PHASES,
        tiles: rows.iter().flat_map(|(n, r)| row(n, r, &world)).collect(),
        legend: vec![
            ("reference".into(), REFERENCE_COLOR),
            ("execution".into(), EXECUTION_COLOR),
        ],
    };
    let qualitative = out.join("qualitative.png");
    mosaic.write_png(&qualitative)?;
    let qualitative_apng = out.join("qualitative.apng");
    let qualitative_apng_frames = preview(&rows[3].1, &world, &qualitative_apng)?;
    // The gap: the aligned generator's references and the fixed executor's executions.
    let mut pairs = Vec::new();
    for (k, clip) in aligned_all.into_iter().enumerate() {
        let r = world.run(&mut executor, &format!("prompt {k}"), clip)?;
        pairs.push(gentrack_gap::Pair {
            executed_frames: r.unexpected_fall.unwrap_or(r.reference.frames()),
            reference: r.reference,
            execution: r.execution,
        });
    }
    let report = gentrack_gap::gap(&pairs, &world.model)?;
    let mut panels = vec![Panel {
        title: format!(
            "shared PCA of {} paired {} s windows ({:.0} % + {:.0} %)",
            report.windows,
            gentrack_gap::WINDOW_S,
            100.0 * report.explained_variance[0],
            100.0 * report.explained_variance[1]
        ),
        x_label: "PC 1".into(),
        equal_aspect: false,
        layers: reference_and_execution(
            Mark::Dots,
            true,
            report.reference_pca.iter().map(|p| (p[0], p[1])).collect(),
            report.execution_pca.iter().map(|p| (p[0], p[1])).collect(),
        ),
    }];
    for s in &report.statistics {
        panels.push(Panel {
            title: format!(
                "{} ({}): ref {:.3}, exec {:.3}",
                s.name, s.unit, s.reference_mean, s.execution_mean
            ),
            x_label: s.unit.clone(),
            equal_aspect: false,
            layers: reference_and_execution(
                Mark::Line,
                true,
                s.reference_density.clone(),
                s.execution_density.clone(),
            ),
        });
    }
    let gap_png = out.join("gap.png");
    Figure {
        title: format!(
            "Reference-execution gap: the aligned generator's {} references, executed by the fixed executor",
            pairs.len()
        ),
        columns: 3,
        panel_size: (380, 280),
        panels,
    }
    .write_png(&gap_png)?;
    Ok(Drawn {
        qualitative_png: qualitative,
        qualitative_apng,
        qualitative_apng_frames,
        gap_png,
        prompt: texts[0].clone(),
        heldout_clip: clip_id,
        qualitative_rows: rows.iter().map(|(n, r)| row_run(n, r)).collect(),
        gap: GapNumbers {
            pairs: report.pairs,
            windows: report.windows,
            explained_variance: report.explained_variance,
            relative_pca_gap: report.relative_pca_gap,
            statistics: report
                .statistics
                .iter()
                .map(|s| GapStatistic {
                    name: s.name.clone(),
                    unit: s.unit.clone(),
                    reference_mean: s.reference_mean,
                    execution_mean: s.execution_mean,
                })
                .collect(),
        },
    })
}
