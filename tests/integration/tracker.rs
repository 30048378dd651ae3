//! `gentrack train tracker` and `gentrack eval tracker --ckpt` end to end: a tiny run on the base
//! pool, resumed, evaluated; test splits refused as training pools.

use crate::cli::{gentrack, json, registry_library};

#[test]
fn a_tiny_training_run_resumes_and_its_checkpoint_is_evaluated() {
    let (dir, library) = registry_library();
    let ckpt = dir.path().join("t.safetensors");
    let ckpt_s = ckpt.to_str().unwrap();
    let train = |budget: &str| {
        json(
            &[
                "train",
                "tracker",
                "--pool",
                "base",
                "--budget",
                budget,
                "--out",
                ckpt_s,
                "--robots",
                "4",
                "--hidden",
                "32",
                "--save-every",
                "1",
                "--json",
            ],
            Some(&library),
        )
    };
    let first = train("96");
    assert_eq!(first["iterations"], 1, "{first}");
    let second = train("192");
    assert_eq!(second["resumed_at_iteration"], 1, "{second}");
    assert_eq!(second["iterations"], 2);
    let png = std::fs::read(second["curves_png"].as_str().unwrap()).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    let metrics = std::fs::read_to_string(second["metrics"].as_str().unwrap()).unwrap();
    assert_eq!(metrics.lines().count(), 2);

    let report = json(
        &[
            "eval",
            "tracker",
            "--ckpt",
            ckpt_s,
            "--split",
            "registry-heldout",
            "--json",
        ],
        Some(&library),
    );
    assert_eq!(report["cases"].as_array().unwrap().len(), 5, "{report}");
    assert!(
        report["controller"]
            .as_str()
            .unwrap()
            .contains("t.safetensors")
    );
}

#[test]
fn test_splits_are_refused_as_training_pools() {
    let dir = tempfile::tempdir().unwrap();
    let out = gentrack(
        &[
            "train",
            "tracker",
            "--pool",
            "registry-heldout",
            "--budget",
            "10",
            "--out",
            dir.path().join("x.safetensors").to_str().unwrap(),
        ],
        None,
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is a test split"), "{err}");
}

#[test]
fn bench_tracker_splits_the_iteration_time_per_core_count() {
    let (_dir, library) = registry_library();
    let report = json(
        &[
            "bench",
            "tracker",
            "--robots",
            "4",
            "--iterations",
            "1",
            "--hidden",
            "32",
            "--cores",
            "1",
            "--json",
        ],
        Some(&library),
    );
    let run = &report["runs"][0];
    assert_eq!(run["cores"], 1, "{report}");
    let shares: f64 = [
        "physics_share",
        "task_share",
        "inference_share",
        "update_share",
    ]
    .iter()
    .map(|k| run[*k].as_f64().unwrap())
    .sum();
    assert!((shares - 1.0).abs() < 1e-9, "{run}");
    assert!(run["physics_share"].as_f64().unwrap() > 0.0);
    assert!(run["env_steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(run["peak_rss_mib"].as_f64().unwrap() > 10.0);
    assert!(run["matmul_ceiling_gflop_per_s"].as_f64().unwrap() > 0.0);
    assert!(run["update_gflop_per_s"].as_f64().unwrap() > 0.0);
    assert!(
        run["overhead_at_ceiling_percent"]
            .as_f64()
            .unwrap()
            .is_finite()
    );
}

#[test]
fn an_untrained_policy_is_a_baseline_that_falls() {
    let (_dir, library) = registry_library();
    let report = json(
        &[
            "eval",
            "tracker",
            "--controller",
            "untrained",
            "--seed",
            "0",
            "--split",
            "registry-heldout",
            "--json",
        ],
        Some(&library),
    );
    assert_eq!(report["controller"], "untrained (seed 0)", "{report}");
    assert_eq!(report["cases"].as_array().unwrap().len(), 5);
    assert_eq!(report["all"]["sr_percent"], 0.0, "{}", report["all"]);
}
/// The shipped T_0 and its committed evaluation: `gentrack eval tracker` reproduces the held-out
/// row from a fresh clone. Success counts must match; the errors within 5 % (the rollout is
/// deterministic on one machine, but candle picks its matrix kernels by CPU, and a falling robot
/// amplifies the last bit).
#[test]
fn the_shipped_t0_reproduces_its_committed_table() {
    let (_dir, library) = registry_library();
    let root = env!("CARGO_MANIFEST_DIR");
    let ckpt = format!("{root}/assets/tracker/t0.safetensors");
    let committed: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{root}/assets/tracker/t0.eval.json")).unwrap(),
    )
    .unwrap();
    let report = json(
        &[
            "eval",
            "tracker",
            "--ckpt",
            &ckpt,
            "--split",
            "registry-heldout",
            "--json",
        ],
        Some(&library),
    );
    let split = "registry-heldout";
    let (got, want) = (&report["splits"][split], &committed["splits"][split]);
    for key in ["cases", "frames", "sr_percent"] {
        assert_eq!(got[key], want[key], "{key}: {got} vs committed {want}");
    }
    for key in ["mpjpe_mm", "e_g_mm", "mpjve_mps", "root_vel_err_mps"] {
        let (g, w) = (got[key].as_f64().unwrap(), want[key].as_f64().unwrap());
        assert!(
            (g - w).abs() <= 0.05 * w.abs(),
            "{key}: {g} vs committed {w}"
        );
    }
}
