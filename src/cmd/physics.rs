//! `gentrack sim2sim` and `gentrack bench physics`: the external dance policy in our engines, for
//! fidelity (does it dance the whole clip?) and for speed (control steps per second per core).

use std::collections::BTreeMap;

use anyhow::Context;
use gentrack_engines::{EngineKind, EngineSpec, JointModel, parse_engines};
use gentrack_extpolicy::bench::{ParallelSample, measure_parallel};
use gentrack_extpolicy::sim2sim::{self, Sim2SimReport};
use gentrack_extpolicy::{DANCE_MEMBER, ExternalPolicy, POLICY_HZ};
use gentrack_robot::Model;
use gentrack_sim::SimConfig;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use crate::cli::{BenchPhysicsArgs, EngineArgs, Sim2SimArgs};

fn specs(args: &EngineArgs, num_envs: usize) -> anyhow::Result<Vec<EngineSpec>> {
    let kinds = parse_engines(&args.engine)?;
    kinds
        .into_iter()
        .map(|kind| {
            let sim = SimConfig {
                num_envs,
                ..SimConfig::default()
            };
            let mut spec = EngineSpec::new(kind, sim);
            if let Some(j) = &args.rapier_joints {
                spec.rapier.joints = match j.to_ascii_lowercase().as_str() {
                    "multibody" => JointModel::Multibody,
                    "limbs" => JointModel::Limbs,
                    "impulse" => JointModel::Impulse,
                    "tree" => JointModel::Tree,
                    other => anyhow::bail!(
                        "--rapier-joints: unknown joint model `{other}` (tree, multibody, limbs or impulse)"
                    ),
                };
            }
            if let Some(n) = args.tree_sweeps {
                anyhow::ensure!(n > 0, "--tree-sweeps: must be at least 1");
                spec.rapier.tree.max_sweeps = n;
            }
            if let Some(n) = args.rapier_iterations {
                anyhow::ensure!(n > 0, "--rapier-iterations: must be at least 1");
                spec.rapier.solver_iterations = n;
            }
            Ok(spec)
        })
        .collect()
}

fn bar(len: u64, label: &str, quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>8} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(label.to_owned());
    bar
}

pub fn sim2sim(args: Sim2SimArgs) -> anyhow::Result<()> {
    let model = Model::load_g1()?;
    let (policy, name) = match &args.policy {
        Some(path) => (
            ExternalPolicy::load(path, gentrack_extpolicy::ActionScale::Effort)?,
            path.display().to_string(),
        ),
        None => (ExternalPolicy::load_dance()?, DANCE_MEMBER.to_owned()),
    };
    anyhow::ensure!(
        policy.has_reference(),
        "--policy: {name} carries no reference of its own (export it with `gentrack tracker export --clip ID`)"
    );
    let clip_frames = policy.reference.frames();
    let frames = match args.seconds {
        Some(s) => {
            anyhow::ensure!(s > 0.0, "--seconds: must be positive, got {s}");
            ((s * POLICY_HZ).round() as usize + 1).min(clip_frames)
        }
        None => clip_frames,
    };
    let specs = specs(&args.engines, 1)?;
    let mut reports: Vec<(EngineSpec, Sim2SimReport)> = Vec::new();
    for spec in specs {
        let mut engine = spec
            .build(&model)
            .with_context(|| format!("building {}", spec.kind))?;
        let progress = bar(frames as u64, spec.kind.name(), args.json);
        let report = sim2sim::run(engine.as_mut(), &policy, &model, Some(frames), &mut |n| {
            progress.set_position(n as u64)
        })?;
        progress.finish_and_clear();
        reports.push((spec, report));
    }
    if args.json {
        super::print_json(&json!({
            "policy": name,
            "clip_frames": clip_frames,
            "clip_s": policy.reference.duration_s(),
            "frames": frames,
            "fall_rule": "pelvis height error over 0.25 m",
            "engines": reports.iter().map(|(spec, r)| {
                let mut v = serde_json::to_value(r).expect("report serialises");
                v["settings"] = json!(spec.describe());
                v
            }).collect::<Vec<_>>(),
        }));
        return Ok(());
    }
    println!(
        "sim2sim: {name}, frames 0..{frames} of {clip_frames} ({:.1} s of {:.1} s), \
         no randomisation; metrics at 30 FPS, fall = pelvis height error > 0.25 m",
        (frames - 1) as f64 / POLICY_HZ,
        policy.reference.duration_s()
    );
    let names: Vec<&str> = reports.iter().map(|(s, _)| s.kind.name()).collect();
    print!("{:<32}", "");
    for n in &names {
        print!("{n:>12}");
    }
    println!();
    let row = |label: &str, f: &dyn Fn(&Sim2SimReport) -> String| {
        print!("{label:<32}");
        for (_, r) in &reports {
            print!("{:>12}", f(r));
        }
        println!();
    };
    row("survived (s)", &|r| format!("{:.2}", r.survived_s));
    row("first fall (s)", &|r| {
        r.fell_at_s
            .map_or_else(|| "none".into(), |t| format!("{t:.2}"))
    });
    row("MPJPE (mm)", &|r| format!("{:.1}", r.mpjpe_mm));
    row("E_g (mm)", &|r| format!("{:.1}", r.e_g_mm));
    row("MPJVE (m/s)", &|r| format!("{:.3}", r.mpjve_mps));
    row("RootVelErr (m/s)", &|r| {
        format!("{:.3}", r.root_vel_err_mps)
    });
    row("mean joint error (rad)", &|r| {
        format!("{:.4}", r.joint_error_mean_rad)
    });
    row("pelvis height error mean (m)", &|r| {
        format!("{:.4}", r.pelvis_height_error_mean_m)
    });
    row("pelvis height error max (m)", &|r| {
        format!("{:.4}", r.pelvis_height_error_max_m)
    });
    row("final horizontal drift (m)", &|r| {
        format!("{:.3}", r.final_horizontal_drift_m)
    });
    row("control steps/s (with policy)", &|r| {
        format!("{:.0}", r.steps_per_s)
    });
    for (spec, _) in &reports {
        println!("{}: {}", spec.kind, spec.describe());
    }
    Ok(())
}

pub fn bench(args: BenchPhysicsArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.steps > 0, "--steps: must be at least 1");
    anyhow::ensure!(
        !args.robots.is_empty() && args.robots.iter().all(|r| *r > 0),
        "--robots: give positive counts"
    );
    let cores = super::core_counts(&args.cores)?;

    let model = Model::load_g1()?;
    let policy = ExternalPolicy::load_dance()?;
    let kinds = parse_engines(&args.engines.engine)?;
    let cells = kinds.len() * args.robots.len() * cores.len();
    let progress = bar(cells as u64, "bench", args.json);
    let mut samples: Vec<(EngineSpec, ParallelSample)> = Vec::new();
    for &robots in &args.robots {
        for spec in specs(&args.engines, robots)? {
            for &c in &cores {
                progress.set_message(format!("{} x{robots} on {c}", spec.kind));
                let build = || spec.build(&model).map_err(|e| e.to_string());
                let sample = measure_parallel(&build, &policy, &model, args.steps, c)
                    .map_err(anyhow::Error::msg)
                    .with_context(|| format!("{} with {robots} robots on {c} cores", spec.kind))?;
                samples.push((spec.clone(), sample));
                progress.inc(1);
            }
        }
    }
    progress.finish_and_clear();

    let rate = |kind: EngineKind, robots: usize, c: usize| {
        samples
            .iter()
            .find(|(s, p)| s.kind == kind && s.sim.num_envs == robots && p.cores == c)
            .map(|(_, p)| p.robot_steps_per_s_per_core)
    };
    let mut ratios = Vec::new();
    for &robots in &args.robots {
        for &c in &cores {
            if let (Some(r), Some(m)) = (
                rate(EngineKind::Rapier, robots, c),
                rate(EngineKind::Mujoco, robots, c),
            ) {
                ratios.push(json!({"robots": robots, "cores": c, "rapier_over_mujoco": r / m}));
            }
        }
    }
    let mut worst = BTreeMap::new();
    let mut fallen = BTreeMap::new();
    for (spec, s) in &samples {
        let w = worst.entry(spec.kind.name()).or_insert(0.0f64);
        for p in &s.per_core {
            *w = w.max(p.worst_limit_overshoot_rad);
            *fallen.entry(spec.kind.name()).or_insert(0usize) += p.fallen;
        }
    }
    let settings: BTreeMap<&str, String> = kinds
        .iter()
        .filter_map(|k| samples.iter().find(|(s, _)| s.kind == *k))
        .map(|(s, _)| (s.kind.name(), s.describe()))
        .collect();
    let report = json!({
        "policy": DANCE_MEMBER,
        "control_steps": args.steps,
        "control_hz": POLICY_HZ,
        "settings": settings,
        "samples": samples.iter().map(|(spec, s)| json!({
            "engine": spec.kind.name(),
            "robots": spec.sim.num_envs,
            "cores": s.cores,
            "robot_steps_per_s_per_core": s.robot_steps_per_s_per_core,
            "robot_steps_per_s": s.robot_steps_per_s,
            "physics_steps_per_s_per_core": s.robot_steps_per_s_per_core * spec.sim.decimation as f64,
            "policy_share": s.per_core.iter().map(|p| p.policy_share).sum::<f64>() / s.cores as f64,
            "worst_limit_overshoot_rad": s.per_core.iter().map(|p| p.worst_limit_overshoot_rad).fold(0.0, f64::max),
            "fallen_robots": s.per_core.iter().map(|p| p.fallen).sum::<usize>(),
        })).collect::<Vec<_>>(),
        "ratios": ratios,
        "worst_limit_overshoot_rad": worst,
        "fallen_robots": fallen,
    });
    if let Some(out) = &args.out {
        let text = serde_json::to_string_pretty(&report)?;
        gentrack_atomic::write_bytes(out, text.as_bytes())
            .with_context(|| format!("writing {}", out.display()))?;
    }
    if args.json {
        super::print_json(&report);
        return Ok(());
    }
    println!(
        "bench physics: G1s dancing under {DANCE_MEMBER}, {} control steps (50 Hz) from frame 0; \
         physics time only",
        args.steps
    );
    println!(
        "{:<8} {:>6} {:>6} {:>16} {:>16} {:>12} {:>8}",
        "engine",
        "robots",
        "cores",
        "ctrl steps/s/core",
        "phys steps/s/core",
        "overshoot rad",
        "fallen"
    );
    for s in report["samples"].as_array().expect("array") {
        println!(
            "{:<8} {:>6} {:>6} {:>16.0} {:>16.0} {:>12.4} {:>8}",
            s["engine"].as_str().unwrap_or(""),
            s["robots"],
            s["cores"],
            s["robot_steps_per_s_per_core"].as_f64().unwrap_or(0.0),
            s["physics_steps_per_s_per_core"].as_f64().unwrap_or(0.0),
            s["worst_limit_overshoot_rad"].as_f64().unwrap_or(0.0),
            s["fallen_robots"],
        );
    }
    for r in &ratios {
        println!(
            "rapier / mujoco, {} robots on {} cores: {:.3}",
            r["robots"],
            r["cores"],
            r["rapier_over_mujoco"].as_f64().unwrap_or(0.0)
        );
    }
    for (name, s) in &settings {
        println!("{name}: {s}");
    }
    Ok(())
}
