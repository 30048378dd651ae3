//! `gentrack tracker import` and `gentrack tracker export`: tracker checkpoints in and out of
//! ONNX (`gentrack_extpolicy::{import, export}`).

use anyhow::Context;
use gentrack_extpolicy::export::{ExportOptions, export};
use gentrack_extpolicy::import::{ImportOptions, import, import_released};
use gentrack_extpolicy::{DANCE_MEMBER, PACKAGE};
use gentrack_robot::{Kinematics, Model};
use serde_json::json;

use crate::cli::{TrackerExportArgs, TrackerImportArgs};

pub fn import_onnx(args: TrackerImportArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.init_std.is_finite() && args.init_std > 0.0,
        "--init-std: must be positive, got {}",
        args.init_std
    );
    let command: Vec<String> = std::env::args().collect();
    let options = ImportOptions {
        init_std: args.init_std,
        seed: args.seed,
        origin: [
            ("command".to_owned(), command.join(" ")),
            ("git_revision".to_owned(), super::train::git_revision()),
        ]
        .into(),
    };
    let imported = match &args.onnx {
        Some(path) => import(path, &options)?,
        None => import_released(DANCE_MEMBER, &options)?,
    };
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    imported.save(&args.out)?;
    let p = &imported.checkpoint.provenance;
    let report = json!({
        "checkpoint": args.out,
        "actor_layout": imported.actor_layout,
        "actor_obs": imported.checkpoint.policy.config.actor_obs,
        "hidden": imported.checkpoint.policy.config.hidden,
        "init_std": args.init_std,
        "normalizer_count": imported.checkpoint.policy.actor_norm.count,
        "source": args.onnx.as_ref().map_or_else(|| format!("{PACKAGE}: {DANCE_MEMBER}"), |p| p.display().to_string()),
        "onnx_sha256": p.get("onnx_sha256"),
        "graph_sha256": p.get("graph_sha256"),
        "wheel_sha256": p.get("wheel_sha256"),
    });
    if args.json {
        super::print_json(&report);
    } else {
        println!(
            "imported {} ({} layout, {} -> {:?} -> 29, normaliser of {:.3e} samples, action std {}) into {}",
            report["source"].as_str().unwrap_or(""),
            imported.actor_layout.name(),
            report["actor_obs"],
            imported.checkpoint.policy.config.hidden,
            imported.checkpoint.policy.actor_norm.count,
            args.init_std,
            args.out.display()
        );
    }
    Ok(())
}

pub fn export_onnx(args: TrackerExportArgs) -> anyhow::Result<()> {
    let model = Model::load_g1()?;
    let (checkpoint, layout) = gentrack_tracking::load_tracker(&args.ckpt)?;
    let clip = match &args.clip {
        None => None,
        Some(id) if id == gentrack_eval::cases::DANCE_ID => {
            let policy = gentrack_extpolicy::ExternalPolicy::load_dance()?;
            let kin = Kinematics::new(&model);
            Some(gentrack_extpolicy::sim2sim::reference_clip(
                &kin,
                &policy.reference,
            ))
        }
        Some(id) => Some(
            super::motions::open(&args.library)?
                .load(id)
                .with_context(|| format!("--clip: `{id}`"))?,
        ),
    };
    // holosoma-inference builds its kinematics from the URDF in the metadata.
    let urdf = std::fs::read_to_string(&model.source)
        .with_context(|| format!("reading {}", model.source.display()))?;
    let options = ExportOptions {
        clip: args.clip.as_deref().zip(clip.as_ref()),
        robot_urdf: Some(urdf),
    };
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let exported = export(&checkpoint, layout, &options, &model, &args.out)?;
    if args.json {
        super::print_json(&serde_json::to_value(&exported)?);
    } else {
        println!(
            "exported {} ({} layout; inputs {:?}, outputs {:?}{}) to {} ({} bytes)",
            args.ckpt.display(),
            layout.name(),
            exported.inputs,
            exported.outputs,
            if exported.reference_frames > 0 {
                format!(", {} reference frames baked in", exported.reference_frames)
            } else {
                String::new()
            },
            args.out.display(),
            exported.bytes
        );
    }
    Ok(())
}
