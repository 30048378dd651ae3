//! `gentrack sim2sim` and `gentrack bench physics` end to end: the external policy dancing in our
//! engines, reported as one JSON object. MuJoCo takes part when the binary has the feature.

use crate::cli::{gentrack, json, registry_library};

fn engines() -> &'static str {
    if cfg!(feature = "mujoco") {
        "both"
    } else {
        "rapier"
    }
}

#[test]
fn sim2sim_dances_the_first_seconds_without_falling() {
    let report = json(
        &["sim2sim", "--engine", engines(), "--seconds", "4", "--json"],
        None,
    );
    assert_eq!(report["frames"], 201, "{report}");
    let runs = report["engines"].as_array().unwrap();
    assert_eq!(runs.len(), if cfg!(feature = "mujoco") { 2 } else { 1 });
    for r in runs {
        assert!(r["fell_at_s"].is_null(), "{r}");
        assert_eq!(r["survived_s"], 4.0, "{r}");
        // The policy tracks its own dance: a fallen or frozen robot is off by far more.
        let mpjpe = r["mpjpe_mm"].as_f64().unwrap();
        assert!(mpjpe > 1.0 && mpjpe < 60.0, "{r}");
        assert!(
            r["pelvis_height_error_max_m"].as_f64().unwrap() < 0.1,
            "{r}"
        );
    }
}

#[test]
fn bench_physics_reports_rates_and_limits_per_engine_and_batch() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bench.json");
    let report = json(
        &[
            "bench",
            "physics",
            "--engine",
            engines(),
            "--robots",
            "1,2",
            "--cores",
            "1",
            "--steps",
            "20",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ],
        None,
    );
    let samples = report["samples"].as_array().unwrap();
    let kinds = if cfg!(feature = "mujoco") { 2 } else { 1 };
    assert_eq!(samples.len(), 2 * kinds, "{report}");
    for s in samples {
        assert!(
            s["robot_steps_per_s_per_core"].as_f64().unwrap() > 0.0,
            "{s}"
        );
        assert_eq!(s["fallen_robots"], 0, "{s}");
        assert!(
            s["worst_limit_overshoot_rad"].as_f64().unwrap() < 0.01,
            "{s}"
        );
    }
    assert_eq!(report["ratios"].as_array().unwrap().len(), 2 * (kinds - 1));
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(written, report);
}

#[test]
fn physics_commands_refuse_bad_flags_with_the_reason() {
    let out = gentrack(&["sim2sim", "--engine", "bullet"], None);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown engine `bullet`"), "{err}");
    let out = gentrack(&["bench", "physics", "--rapier-joints", "ropes"], None);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--rapier-joints"), "{err}");
    if !cfg!(feature = "mujoco") {
        let out = gentrack(&["sim2sim", "--engine", "mujoco", "--seconds", "1"], None);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--features mujoco"), "{err}");
    }
}

#[test]
fn eval_tracker_measures_the_splits_and_writes_the_report_and_recordings() {
    let (dir, library) = registry_library();
    let out = dir.path().join("eval");
    let report = json(
        &[
            "eval",
            "tracker",
            "--controller",
            "pd",
            "--split",
            "registry-heldout",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ],
        Some(&library),
    );
    let cases = report["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 5, "{report}");
    // Open-loop PD cannot balance the G1: every held-out clip ends in a fall.
    assert_eq!(report["all"]["sr_percent"], 0.0, "{report}");
    assert!(report["all"]["mpjpe_mm"].as_f64().unwrap() > 100.0);
    for c in cases {
        let file = out.join("registry-heldout").join(format!(
            "{}.mcap",
            c["id"].as_str().unwrap().replace('/', "__")
        ));
        assert!(file.is_file(), "{}", file.display());
    }
    assert!(out.join("report.md").is_file() && out.join("report.json").is_file());

    // The external policy dances its own clip with the command built from the split's reference.
    let report = json(
        &[
            "eval",
            "tracker",
            "--controller",
            "external",
            "--split",
            "dance",
            "--json",
        ],
        Some(&library),
    );
    assert_eq!(report["all"]["sr_percent"], 100.0, "{report}");
    assert_eq!(report["all"]["frames"], 3944);
}
