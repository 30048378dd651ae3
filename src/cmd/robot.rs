//! `gentrack robot`: the loaded G1 and, with `--check`, FK against the registry's recorded bodies.

use gentrack_assets::AssetCache;
use gentrack_library::registry::registry_clips;
use gentrack_motion::formats;
use gentrack_robot::constants::JOINTS;
use gentrack_robot::{Kinematics, Model};
use serde_json::json;

use crate::cli::RobotArgs;

pub fn run(args: RobotArgs) -> anyhow::Result<()> {
    let model = Model::load_g1()?;
    let kin = Kinematics::new(&model);
    let joints: Vec<_> = model
        .joints
        .iter()
        .zip(JOINTS.iter())
        .map(|(j, s)| {
            json!({
                "name": j.name, "lower_rad": j.lower, "upper_rad": j.upper, "effort_nm": j.effort,
                "velocity_radps": j.velocity, "armature_kgm2": s.motor.armature(), "kp_nm_per_rad": s.motor.kp(),
                "kd_nms_per_rad": s.motor.kd(), "action_scale_rad": s.motor.action_scale(), "default_rad": s.default,
            })
        })
        .collect();
    let mut checks = Vec::new();
    if args.check {
        let cache = AssetCache::locate()?;
        for rc in registry_clips(&cache)? {
            let a = formats::fk_agreement(&rc.path, rc.format, &kin)?;
            // holosoma's files were recorded with the pre-rev-1.0 waist, which moves every body above
            // the waist roll joint; the first 14 bodies (pelvis, legs, waist_yaw_link) do not depend on it.
            let below_waist = a.per_body_worst_m[..14]
                .iter()
                .map(|(_, e)| *e)
                .fold(0.0, f64::max);
            checks.push(json!({
                "below_waist_worst_position_mm": below_waist * 1e3,
                "id": rc.id.as_str(), "frames": a.frames, "bodies": a.bodies_compared,
                "worst_position_mm": a.worst_position_m * 1e3, "mean_position_mm": a.mean_position_m * 1e3,
                "worst_rotation_rad": a.worst_rotation_rad, "worst_body": a.worst_body,
                "per_body_worst_mm": a.per_body_worst_m.iter().map(|(n, e)| json!({"body": n, "worst_mm": e * 1e3})).collect::<Vec<_>>(),
            }));
        }
    }
    let worst_mm = checks
        .iter()
        .filter_map(|c| c["worst_position_mm"].as_f64())
        .fold(0.0, f64::max);
    if args.json {
        super::print_json(&json!({
            "urdf": model.source, "bodies": model.bodies.len(), "joints": joints, "fixed_frames": model.frames.len(),
            "mass_kg": model.mass(), "fk_check": checks, "fk_worst_position_mm": worst_mm,
        }));
        return Ok(());
    }
    println!("G1 from {}", model.source.display());
    println!(
        "{} bodies, {} joints, {} merged fixed links, mass {:.3} kg",
        model.bodies.len(),
        model.joints.len(),
        model.frames.len(),
        model.mass()
    );
    println!(
        "{:<28} {:>8} {:>8} {:>6} {:>6} {:>8} {:>7} {:>6} {:>6}",
        "joint", "lower", "upper", "effort", "vel", "kp", "kd", "scale", "default"
    );
    for j in &joints {
        println!(
            "{:<28} {:>8.4} {:>8.4} {:>6.0} {:>6.0} {:>8.2} {:>7.3} {:>6.4} {:>6.3}",
            j["name"].as_str().unwrap(),
            j["lower_rad"].as_f64().unwrap(),
            j["upper_rad"].as_f64().unwrap(),
            j["effort_nm"].as_f64().unwrap(),
            j["velocity_radps"].as_f64().unwrap(),
            j["kp_nm_per_rad"].as_f64().unwrap(),
            j["kd_nms_per_rad"].as_f64().unwrap(),
            j["action_scale_rad"].as_f64().unwrap(),
            j["default_rad"].as_f64().unwrap(),
        );
    }
    if args.check {
        println!("\nFK against recorded body poses (every frame, 30 bodies):");
        println!(
            "{:<45} {:>6} {:>12} {:>12} {:>12} {:>16}",
            "clip", "frames", "worst mm", "mean mm", "worst rad", "below waist mm"
        );
        for c in &checks {
            println!(
                "{:<45} {:>6} {:>12.6} {:>12.6} {:>12.2e} {:>16.6}",
                c["id"].as_str().unwrap(),
                c["frames"],
                c["worst_position_mm"].as_f64().unwrap(),
                c["mean_position_mm"].as_f64().unwrap(),
                c["worst_rotation_rad"].as_f64().unwrap(),
                c["below_waist_worst_position_mm"].as_f64().unwrap()
            );
        }
        println!(
            "worst over all clips: {worst_mm:.6} mm (holosoma's clips use the pre-rev-1.0 waist; see README)"
        );
    }
    Ok(())
}
