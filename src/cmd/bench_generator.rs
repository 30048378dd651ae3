//! `gentrack bench generator`: how long the generator takes to produce a 4 s motion (10 and 50
//! ODE steps, one prompt and a batch of 32, with and without guidance) and to take a training
//! step, measured beside the reference it must stay far below: executing the same motion with the
//! frozen tracker in physics. Each core count runs in its own process (candle's thread pool is
//! sized once per process).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::Context;
use serde_json::{Value, json};

use gentrack_engines::{EngineKind, EngineSpec};
use gentrack_flow::{FlowExample, FlowTrainer, Generator, SampleOptions, Solver};
use gentrack_policy::Backend;
use gentrack_rng::Noise;
use gentrack_robot::constants::MOTION_FPS;
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::SimConfig;

use crate::cli::BenchGeneratorArgs;

/// The target: a 4 s motion with 10 steps on one core (ms).
const TARGET_MS: f64 = 100.0;
const SECONDS: f64 = 4.0;
const BATCH: usize = 32;

fn time_ms(
    repeats: usize,
    mut f: impl FnMut() -> anyhow::Result<()>,
) -> anyhow::Result<(f64, f64)> {
    f()?; // warm-up: first-touch allocations
    let mut t = Vec::with_capacity(repeats);
    for _ in 0..repeats.max(1) {
        let c = Instant::now();
        f()?;
        t.push(c.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    Ok((t[0], t[t.len() / 2]))
}

fn worker(args: &BenchGeneratorArgs) -> anyhow::Result<Value> {
    let ckpt = match &args.ckpt {
        Some(p) => p.clone(),
        None => super::generator::default_generator()?,
    };
    let device = gentrack_policy::candle_device();
    let generator = Generator::load(&ckpt, &device).with_context(|| ckpt.display().to_string())?;
    let frames = (SECONDS * MOTION_FPS).round() as usize + 1;
    // Unit text vectors stand in for prompts: the cost does not depend on what they say.
    let mut noise = Noise::new(1);
    let texts: Vec<Vec<f32>> = (0..BATCH)
        .map(|_| {
            let v: Vec<f32> = (0..gentrack_flow::TEXT_DIM)
                .map(|_| noise.normal() as f32)
                .collect();
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.into_iter().map(|x| x / n).collect()
        })
        .collect();
    let mut row = serde_json::Map::new();
    let cfg = generator.config().clone();
    let mut last = None;
    for (label, steps, batch, guidance, solver) in [
        ("single_10_steps", 10, 1, 1.0, Solver::Euler),
        ("single_50_steps", 50, 1, 1.0, Solver::Euler),
        ("single_10_steps_guided", 10, 1, 2.0, Solver::Euler),
        ("single_10_steps_heun", 10, 1, 1.0, Solver::Heun),
        ("batch32_10_steps", 10, BATCH, 1.0, Solver::Euler),
        ("batch32_50_steps", 50, BATCH, 1.0, Solver::Euler),
    ] {
        let options = SampleOptions {
            steps,
            solver,
            guidance,
            seed: 0,
            ..SampleOptions::default()
        };
        let lengths = vec![frames; batch];
        let (min, median) = time_ms(args.repeats, || {
            last = generator.sample(&texts[..batch], &lengths, &options)?.pop();
            Ok(())
        })?;
        let passes = if solver == Solver::Heun { 2 } else { 1 };
        let macs =
            cfg.macs_per_sample(frames, steps, passes, guidance != 1.0) as f64 * batch as f64;
        row.insert(format!("{label}_ms"), json!(min));
        row.insert(format!("{label}_median_ms"), json!(median));
        row.insert(format!("{label}_ms_per_motion"), json!(min / batch as f64));
        row.insert(
            format!("{label}_gflops"),
            json!(2.0 * macs / (min * 1e-3) / 1e9),
        );
    }
    // Training: one optimiser step on a batch of 32 random 4 s clips, on each update path.
    let batch: Vec<FlowExample> = (0..BATCH)
        .map(|k| FlowExample {
            frames: (0..frames)
                .map(|_| std::array::from_fn(|_| noise.normal() as f32))
                .collect(),
            text: texts[k].clone(),
            tokens: Vec::new(),
        })
        .collect();
    // Forward, backward (about twice the forward) and no input gradient at the first layer.
    let train_flop = 3.0 * 2.0 * cfg.macs_per_forward(frames) as f64 * BATCH as f64;
    for backend in [Backend::Candle, Backend::Cpu] {
        let mut trainer = FlowTrainer::with_backend(
            Generator::new(cfg.clone(), generator.stats.clone(), &device, 0)?,
            1e-4,
            0,
            backend,
        )?;
        let (train_min, _) = time_ms(args.repeats.min(3), || {
            trainer.train_step(&batch)?;
            Ok(())
        })?;
        let name = backend.name();
        row.insert(format!("train_{name}_step_ms"), json!(train_min));
        row.insert(format!("train_{name}_steps_per_s"), json!(1e3 / train_min));
        row.insert(
            format!("train_{name}_gflops"),
            json!(train_flop / (train_min * 1e-3) / 1e9),
        );
    }
    row.insert(
        "train_cpu_over_candle".into(),
        json!(
            row["train_candle_step_ms"].as_f64().unwrap_or(f64::NAN)
                / row["train_cpu_step_ms"].as_f64().unwrap_or(f64::NAN)
        ),
    );

    // The reference: executing the generated 4 s motion with the tracker, robot 0 of rapier.
    let tracker_path = match &args.tracker {
        Some(p) => p.clone(),
        None => super::eval_generator::asset(super::eval_generator::T0)?,
    };
    let model = Model::load_g1()?;
    let kin = Kinematics::new(&model);
    let mut tracker = gentrack_eval::Tracker::load(&tracker_path, &model)?;
    let mut engine = EngineSpec::new(EngineKind::Rapier, SimConfig::default()).build(&model)?;
    let case = gentrack_eval::Case {
        split: "bench".into(),
        id: "generated".into(),
        clip: gentrack_motion::rep38::decode(&last.expect("sampled"))?,
    };
    let (exec_min, _) = time_ms(args.repeats.min(3), || {
        gentrack_eval::rollout(engine.as_mut(), &model, &kin, &mut tracker, &case)?;
        Ok(())
    })?;
    row.insert("execute_4s_ms".into(), json!(exec_min));
    let single = row["single_10_steps_ms"].as_f64().unwrap_or(f64::NAN);
    row.insert("generation_over_execution".into(), json!(single / exec_min));
    row.insert("target_ms".into(), json!(TARGET_MS));
    row.insert("meets_target".into(), json!(single < TARGET_MS));
    row.insert(
        "macs_per_forward_4s".into(),
        json!(cfg.macs_per_forward(frames)),
    );
    Ok(Value::Object(row))
}

pub fn run(args: BenchGeneratorArgs) -> anyhow::Result<()> {
    if args.worker {
        super::print_json(&worker(&args)?);
        return Ok(());
    }
    let cores = super::core_counts(&args.cores)?;
    let exe = std::env::current_exe().context("locating this binary")?;
    let mut runs = Vec::new();
    for &c in &cores {
        let mut cmd = Command::new(&exe);
        cmd.args(["bench", "generator", "--worker", "--json"])
            .args(["--repeats", &args.repeats.to_string()])
            .env("RAYON_NUM_THREADS", c.to_string());
        for (flag, path) in [("--ckpt", &args.ckpt), ("--tracker", &args.tracker)] {
            if let Some(p) = path {
                cmd.arg(flag).arg(p);
            }
        }
        let mut row = super::worker_json(&mut cmd, c)?;
        row["cores"] = json!(c);
        runs.push(row);
    }
    let report = json!({"seconds": SECONDS, "batch": BATCH, "runs": runs});
    let mut md = format!(
        "bench generator: a {SECONDS} s motion ({} frames), ODE, minimum of {} runs\n\n\
         | cores | 10 steps (ms) | 50 steps (ms) | 10 guided (ms) | 10 Heun (ms) | batch 32, 10 steps (ms/motion) | batch 32, 50 steps (ms/motion) | train steps/s, candle (32 clips) | train steps/s, cpu | cpu / candle | execute 4 s with T_0 (ms) | generation / execution |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
        (SECONDS * MOTION_FPS) as usize + 1,
        args.repeats
    );
    for r in &runs {
        let f = |k: &str, d: usize| r[k].as_f64().map_or("-".into(), |x| format!("{x:.d$}"));
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r["cores"],
            f("single_10_steps_ms", 1),
            f("single_50_steps_ms", 1),
            f("single_10_steps_guided_ms", 1),
            f("single_10_steps_heun_ms", 1),
            f("batch32_10_steps_ms_per_motion", 2),
            f("batch32_50_steps_ms_per_motion", 2),
            f("train_candle_steps_per_s", 2),
            f("train_cpu_steps_per_s", 2),
            f("train_cpu_over_candle", 2),
            f("execute_4s_ms", 0),
            f("generation_over_execution", 3),
        ));
    }
    md.push_str(&format!(
        "\nTarget: a 4 s motion in under {TARGET_MS} ms with 10 steps on one core.\n"
    ));
    if let Some(stem) = &args.out {
        let stem: PathBuf = stem.clone();
        if let Some(dir) = stem.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        gentrack_atomic::write_bytes(
            &stem.with_extension("json"),
            serde_json::to_string_pretty(&report)?.as_bytes(),
        )?;
        gentrack_atomic::write_bytes(&stem.with_extension("md"), md.as_bytes())?;
    }
    if args.json {
        super::print_json(&report);
    } else {
        print!("{md}");
    }
    Ok(())
}
