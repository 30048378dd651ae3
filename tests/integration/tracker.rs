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
    // T_0 and T_0 v2 (distilled), each against its committed evaluation.
    for name in ["t0", "t0v2"] {
        let ckpt = format!("{root}/assets/tracker/{name}.safetensors");
        let committed: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(format!("{root}/assets/tracker/{name}.eval.json")).unwrap(),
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
            assert_eq!(
                got[key], want[key],
                "{name}: {key}: {got} vs committed {want}"
            );
        }
        for key in ["mpjpe_mm", "e_g_mm", "mpjve_mps", "root_vel_err_mps"] {
            let (g, w) = (got[key].as_f64().unwrap(), want[key].as_f64().unwrap());
            assert!(
                (g - w).abs() <= 0.05 * w.abs(),
                "{name}: {key}: {g} vs committed {w}"
            );
        }
    }
    // What T_0 v2 was made for: it completes held-out references, which T_0 does not.
    let v2: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{root}/assets/tracker/t0v2.eval.json")).unwrap(),
    )
    .unwrap();
    assert!(
        v2["splits"]["registry-heldout"]["sr_percent"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    assert!(v2["splits"]["wild"]["sr_percent"].as_f64().unwrap() > 50.0);
}

/// The released-tracker issue end to end: holosoma's policy runs on held-out references in the
/// protocol (its command built from each reference), `tracker import` makes a checkpoint of it
/// that completes held-out references too, `train tracker --critic-warmup
/// --stop-after-warmup` fits a critic without moving the actor, and `tracker export --clip`
/// writes a file that `sim2sim` dances as it dances holosoma's.
#[test]
fn the_released_policy_is_imported_evaluated_warmed_up_and_exported() {
    let (dir, library) = registry_library();
    let heldout = |who: &[&str]| {
        let mut a = vec!["eval", "tracker", "--split", "registry-heldout", "--json"];
        a.extend_from_slice(who);
        json(&a, Some(&library))
    };
    let external = heldout(&["--controller", "external"]);
    assert_eq!(external["cases"].as_array().unwrap().len(), 5, "{external}");
    assert!(
        external["all"]["sr_percent"].as_f64().unwrap() > 0.0,
        "the released policy completes some held-out references: {external}"
    );

    let imported = dir.path().join("released.safetensors");
    let imported_s = imported.to_str().unwrap();
    let r = json(
        &["tracker", "import", "--out", imported_s, "--json"],
        Some(&library),
    );
    assert_eq!(r["actor_layout"], "holosoma", "{r}");
    assert_eq!(r["wheel_sha256"].as_str().unwrap().len(), 64);
    // The same policy through the project's networks (its actions agree with tract's to 1e-5,
    // `crates/tracker/extpolicy/tests/onnx.rs`) also completes held-out references. Case by case the two
    // runtimes may part: a difference in the sixth digit grows over seconds of contact dynamics.
    let ours = heldout(&["--ckpt", imported_s]);
    assert!(ours["all"]["sr_percent"].as_f64().unwrap() > 0.0, "{ours}");
    let t0 = dir.path().join("released-t0.safetensors");
    let t0_s = t0.to_str().unwrap();
    let warm = json(
        &[
            "train",
            "tracker",
            "--pool",
            "base",
            "--init",
            imported_s,
            "--critic-warmup",
            "--stop-after-warmup",
            "--budget",
            "1000000",
            "--robots",
            "8",
            "--out",
            t0_s,
            "--json",
        ],
        Some(&library),
    );
    assert_eq!(warm["actor_layout"], "holosoma", "{warm}");
    let n = warm["critic_warmup_iterations"].as_u64().unwrap();
    assert!(n >= 30 && warm["iterations"] == n, "{warm}");
    // The warmed-up T_0 still acts as the released policy.
    let warmed = heldout(&["--ckpt", t0_s]);
    assert_eq!(warmed["all"], ours["all"], "the warm-up moved the actor");

    let onnx = dir.path().join("released-dance.onnx");
    let onnx_s = onnx.to_str().unwrap();
    let e = json(
        &[
            "tracker",
            "export",
            t0_s,
            "--out",
            onnx_s,
            "--clip",
            "holosoma-inference/dance",
            "--json",
        ],
        Some(&library),
    );
    assert_eq!(e["reference_frames"], 6574, "{e}");
    let run = |policy: Option<&str>| {
        let mut a = vec!["sim2sim", "--engine", "rapier", "--seconds", "5", "--json"];
        if let Some(p) = policy {
            a.extend_from_slice(&["--policy", p]);
        }
        json(&a, Some(&library))
    };
    let (exported, released) = (run(Some(onnx_s)), run(None));
    let (a, b) = (&exported["engines"][0], &released["engines"][0]);
    assert!(
        a["fell_at_s"].is_null() && b["fell_at_s"].is_null(),
        "{a} / {b}"
    );
    assert!(
        (a["mpjpe_mm"].as_f64().unwrap() - b["mpjpe_mm"].as_f64().unwrap()).abs() < 5.0,
        "{a} / {b}"
    );
}
