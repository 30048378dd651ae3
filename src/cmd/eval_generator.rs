//! `gentrack eval generator`: a generator on a prompt suite, measured as SPEC.md section 6 says,
//! beside the ground-truth test motions and a trivial baseline (the training clip whose caption is
//! nearest the prompt): the paper's source-validation table for our data.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{Value, json};

use gentrack_corpus::{Item, Role};
use gentrack_engines::{EngineKind, EngineSpec};
use gentrack_eval::Case;
use gentrack_flow::{Generator, SampleOptions};
use gentrack_metrics::reference::{ReferenceConfig, reference_quality};
use gentrack_motion::{Motion38, rep38};
use gentrack_robot::constants::MOTION_FPS;
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::SimConfig;
use gentrack_tmr::Tmr;

use crate::cli::EvalGeneratorArgs;

/// Prompts a batch of generation holds.
const GENERATE_BATCH: usize = 32;

fn asset(rel: &str) -> anyhow::Result<PathBuf> {
    Ok(gentrack_assets::project_root()?.join(rel))
}

/// Reads a suite: one prompt a line, blank lines skipped.
pub(crate) fn read_suite(path: &std::path::Path) -> anyhow::Result<Vec<String>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the suite {}", path.display()))?;
    let prompts: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(str::to_owned)
        .collect();
    if prompts.is_empty() {
        bail!("{}: no prompts (one a line)", path.display());
    }
    Ok(prompts)
}

fn cosine(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// One row of the table: a source of motions for (some of) the prompts.
struct Row {
    label: String,
    /// Prompt index and motion.
    motions: Vec<(usize, Motion38)>,
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

pub fn run(args: EvalGeneratorArgs) -> anyhow::Result<()> {
    let (report, md) = evaluate(&args)?;
    if args.json {
        println!("{report}");
    } else {
        print!("{md}");
    }
    Ok(())
}

/// The evaluation `gentrack eval generator` prints (JSON and Markdown), written to `args.out`
/// when given.
pub fn evaluate(args: &EvalGeneratorArgs) -> anyhow::Result<(Value, String)> {
    let solver = super::generator::solver(&args.solver)?;
    let ckpt = match &args.ckpt {
        Some(p) => p.clone(),
        None => super::generator::default_generator()?,
    };
    let suite_path = match &args.suite {
        Some(p) => p.clone(),
        None => asset("assets/generator/suite.txt")?,
    };
    let tmr_path = match &args.tmr {
        Some(p) => p.clone(),
        None => asset("assets/generator/tmr.safetensors")?,
    };
    let mut prompts = read_suite(&suite_path)?;
    if let Some(n) = args.prompts {
        anyhow::ensure!(n > 0, "--prompts: at least 1");
        prompts.truncate(n);
    }
    let (dir, corpus) = super::loss_log::load_corpus(&args.corpus)?;
    let device = gentrack_policy::candle_device();
    let generator = Generator::load(&ckpt, &device)
        .with_context(|| format!("loading the generator {}", ckpt.display()))?;
    let tmr = Tmr::load(&tmr_path, &device)
        .with_context(|| format!("loading TMR-G1 {}", tmr_path.display()))?;
    let max_frames = generator.config().max_frames;

    // A prompt that is a test caption has that item's motion as ground truth and its length.
    let mut by_caption: HashMap<&str, &Item> = HashMap::new();
    for item in corpus.items_of(Role::Test) {
        for c in &item.captions {
            by_caption.entry(c.as_str()).or_insert(item);
        }
    }
    let fallback = (args.seconds * MOTION_FPS).round() as usize + 1;
    let lengths: Vec<usize> = prompts
        .iter()
        .map(|p| {
            by_caption
                .get(p.as_str())
                .map_or(fallback, |i| i.frames)
                .min(max_frames)
        })
        .collect();

    let refs: Vec<&str> = prompts.iter().map(String::as_str).collect();
    let prompt_emb = super::loss_log::embed_captions(&dir, &refs)?;
    let bar = |len: usize, what: &str| {
        if args.json {
            ProgressBar::hidden()
        } else {
            ProgressBar::new(len as u64).with_style(
                ProgressStyle::with_template(&format!("{what} {{bar:30}} {{pos}}/{{len}} {{eta}}"))
                    .expect("valid template"),
            )
        }
    };

    // G: the ODE sampler, in batches.
    let options = SampleOptions {
        steps: args.steps,
        solver,
        guidance: args.guidance,
        seed: args.seed,
    };
    let b = bar(prompts.len(), "generating");
    let clock = std::time::Instant::now();
    let mut generated = Vec::with_capacity(prompts.len());
    for start in (0..prompts.len()).step_by(GENERATE_BATCH) {
        let end = (start + GENERATE_BATCH).min(prompts.len());
        // Each batch gets its own seed so that a prompt's motion does not depend on the batch size.
        let opts = SampleOptions {
            seed: args.seed.wrapping_add(start as u64),
            ..options
        };
        let out = generator.sample(&prompt_emb[start..end], &lengths[start..end], &opts)?;
        generated.extend(out.into_iter().enumerate().map(|(k, m)| (start + k, m)));
        b.set_position(end as u64);
    }
    b.finish_and_clear();
    let generate_ms = clock.elapsed().as_secs_f64() * 1e3 / prompts.len() as f64;

    // The nearest training clip by caption embedding: retrieval, not generation.
    let train: Vec<&Item> = corpus.items_of(Role::Train).collect();
    let train_texts: Vec<&str> = train
        .iter()
        .flat_map(|i| i.captions.iter().map(String::as_str))
        .collect();
    let owner: Vec<usize> = train
        .iter()
        .enumerate()
        .flat_map(|(k, i)| std::iter::repeat_n(k, i.captions.len()))
        .collect();
    let train_emb = super::loss_log::embed_captions(&dir, &train_texts)?;
    let nearest: Vec<(usize, Motion38)> = prompt_emb
        .iter()
        .enumerate()
        .map(|(p, e)| {
            let best = (0..train_emb.len())
                .max_by(|&a, &b| cosine(e, &train_emb[a]).total_cmp(&cosine(e, &train_emb[b])))
                .expect("training captions");
            let mut m = corpus.motion(train[owner[best]]);
            m.data.truncate(max_frames);
            (p, m)
        })
        .collect();
    let truth: Vec<(usize, Motion38)> = prompts
        .iter()
        .enumerate()
        .filter_map(|(p, text)| {
            by_caption.get(text.as_str()).map(|i| {
                let mut m = corpus.motion(i);
                m.data.truncate(max_frames);
                (p, m)
            })
        })
        .collect();
    let name = ckpt
        .file_stem()
        .map_or("generator".into(), |s| s.to_string_lossy().into_owned());
    let mut rows = Vec::new();
    if !truth.is_empty() {
        rows.push(Row {
            label: "ground truth (test motions)".into(),
            motions: truth,
        });
    }
    rows.push(Row {
        label: name.clone(),
        motions: generated,
    });
    rows.push(Row {
        label: "nearest training clip by text".into(),
        motions: nearest,
    });

    // FID's reference: every ground-truth test motion of the corpus.
    let test_motions: Vec<Motion38> = corpus
        .items_of(Role::Test)
        .map(|i| {
            let mut m = corpus.motion(i);
            m.data.truncate(max_frames);
            m
        })
        .collect();
    let reference_latents = tmr.encode_motions(&test_motions)?;
    let text_refs: Vec<&[f32]> = prompt_emb.iter().map(Vec::as_slice).collect();
    let text_latents = tmr.encode_texts(&text_refs)?;

    let model = Model::load_g1()?;
    let kin = Kinematics::new(&model);
    let mut tracker = if args.execute > 0 {
        let path = match &args.tracker {
            Some(p) => p.clone(),
            None => asset("assets/tracker/t0.safetensors")?,
        };
        Some((gentrack_eval::Tracker::load(&path, &model)?, path))
    } else {
        None
    };
    let kind: EngineKind = args.engine.parse()?;
    let mut engine = EngineSpec::new(kind, SimConfig::default()).build(&model)?;

    let mut results = Vec::new();
    for row in &rows {
        let motions: Vec<Motion38> = row.motions.iter().map(|(_, m)| m.clone()).collect();
        let latents = tmr.encode_motions(&motions)?;
        let texts: Vec<Vec<f32>> = row
            .motions
            .iter()
            .map(|(p, _)| text_latents[*p].clone())
            .collect();
        let semantic = if latents.len() >= gentrack_tmr::metrics::R_PRECISION_BATCH {
            Some(gentrack_tmr::metrics::semantic_metrics(
                &latents,
                &texts,
                &reference_latents,
                args.seed,
            )?)
        } else {
            None
        };
        let mut valid = 0usize;
        let mut quality = Vec::with_capacity(motions.len());
        for m in &motions {
            if gentrack_motion::validity::check_motion38(
                m,
                &kin,
                &gentrack_motion::ValidityConfig::default(),
            )
            .is_empty()
            {
                valid += 1;
            }
            let clip = rep38::decode(m)?;
            quality.push(reference_quality(
                &clip,
                &model,
                &ReferenceConfig::default(),
            )?);
        }
        let mut exec = Value::Null;
        if let Some((t, path)) = tracker.as_mut() {
            let n = args.execute.min(motions.len());
            let b = bar(n, &format!("executing {}", row.label));
            let (mut succ, mut frames, mut e_key_sum, mut e_joint) =
                (0usize, 0usize, 0.0, Vec::new());
            for (k, (p, m)) in row.motions.iter().take(n).enumerate() {
                let case = Case {
                    split: row.label.clone(),
                    id: format!("prompt {p}"),
                    clip: rep38::decode(m)?,
                };
                let r = gentrack_eval::rollout(engine.as_mut(), &model, &kin, t, &case)?;
                succ += usize::from(!r.metrics.fell);
                frames += r.metrics.frames;
                e_key_sum += r.metrics.e_g_sum_m;
                e_joint.push(r.joint_error_rad);
                b.set_position(k as u64 + 1);
            }
            b.finish_and_clear();
            exec = json!({
                "tracker": path.display().to_string(),
                "cases": n,
                "succ_pct": 100.0 * succ as f64 / n.max(1) as f64,
                "e_joint_rad": mean(e_joint.iter().copied()),
                "e_key_m": e_key_sum / frames.max(1) as f64,
            });
        }
        results.push(json!({
            "row": row.label,
            "motions": motions.len(),
            "r_precision_top1": semantic.as_ref().map(|s| s.r_precision.top1),
            "r_precision_top2": semantic.as_ref().map(|s| s.r_precision.top2),
            "r_precision_top3": semantic.as_ref().map(|s| s.r_precision.top3),
            "mm_dist": semantic.as_ref().map(|s| s.mm_dist),
            "fid": semantic.as_ref().map(|s| s.fid),
            "diversity": semantic.as_ref().map(|s| s.diversity),
            "valid_frac": valid as f64 / motions.len().max(1) as f64,
            "foot_skate_mps": mean(quality.iter().map(|q| q.foot_skate_mps)),
            "penetration_mm": mean(quality.iter().map(|q| q.penetration_mm)),
            "jerk_mps3": mean(quality.iter().map(|q| q.jerk_mps3)),
            "limit_saturation_frac": mean(quality.iter().map(|q| q.limit_saturation_frac)),
            "root_speed_mps": mean(quality.iter().map(|q| q.root_speed_mps)),
            "execution": exec,
        }));
    }
    let report = json!({
        "generator": ckpt.display().to_string(),
        "tmr": tmr_path.display().to_string(),
        "suite": suite_path.display().to_string(),
        "prompts": prompts.len(),
        "steps": args.steps,
        "solver": args.solver,
        "guidance": args.guidance,
        "seed": args.seed,
        "engine": args.engine,
        "generate_ms_per_motion": generate_ms,
        "rows": results,
    });
    let md = markdown(&report);
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
        gentrack_atomic::write_bytes(
            &out.join("report.json"),
            serde_json::to_string_pretty(&report)?.as_bytes(),
        )?;
        gentrack_atomic::write_bytes(&out.join("report.md"), md.as_bytes())?;
    }
    Ok((report, md))
}

/// A table cell: the number with `digits` decimals, or `-`.
pub(crate) fn cell(v: &Value, digits: usize) -> String {
    v.as_f64().map_or("-".into(), |x| format!("{x:.digits$}"))
}

fn markdown(report: &Value) -> String {
    let mut s = format!(
        "{} on {} ({} prompts; {} {} steps, w = {}; TMR-G1 {})\n\n\
         | source | motions | R@1 | R@2 | R@3 | MM-Dist | FID | Diversity | Succ (%) | E_joint (rad) | E_key (m) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
        report["generator"].as_str().unwrap_or(""),
        report["suite"].as_str().unwrap_or(""),
        report["prompts"],
        report["solver"].as_str().unwrap_or(""),
        report["steps"],
        report["guidance"],
        report["tmr"].as_str().unwrap_or(""),
    );
    let rows = report["rows"].as_array().cloned().unwrap_or_default();
    for r in &rows {
        let e = &r["execution"];
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r["row"].as_str().unwrap_or(""),
            r["motions"],
            cell(&r["r_precision_top1"], 3),
            cell(&r["r_precision_top2"], 3),
            cell(&r["r_precision_top3"], 3),
            cell(&r["mm_dist"], 3),
            cell(&r["fid"], 4),
            cell(&r["diversity"], 3),
            cell(&e["succ_pct"], 1),
            cell(&e["e_joint_rad"], 3),
            cell(&e["e_key_m"], 3),
        ));
    }
    s.push_str(
        "\nReference-only diagnostics (no physics)\n\n\
         | source | valid (%) | foot skate (m/s) | penetration (mm) | jerk (m/s^3) | limit saturation (%) | root speed (m/s) |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for r in &rows {
        s.push_str(&format!(
            "| {} | {:.1} | {} | {} | {} | {:.2} | {} |\n",
            r["row"].as_str().unwrap_or(""),
            100.0 * r["valid_frac"].as_f64().unwrap_or(f64::NAN),
            cell(&r["foot_skate_mps"], 3),
            cell(&r["penetration_mm"], 1),
            cell(&r["jerk_mps3"], 1),
            100.0 * r["limit_saturation_frac"].as_f64().unwrap_or(f64::NAN),
            cell(&r["root_speed_mps"], 2),
        ));
    }
    if let Some(ms) = report["generate_ms_per_motion"].as_f64() {
        s.push_str(&format!(
            "\nGeneration: {ms:.1} ms per motion (batches of {GENERATE_BATCH}).\n"
        ));
    }
    s
}
