//! The generator's corpus and the TMR-G1 trainer, end to end through the binary.

use crate::cli::{gentrack, json, registry_library};

#[test]
fn a_corpus_builds_from_its_seed_and_tmr_trains_and_resumes_on_it() {
    let (dir, library) = registry_library();
    let lib = library.to_str().unwrap();
    let out = dir.path().join("corpus");
    let out_s = out.to_str().unwrap();
    let build = |o: &str| {
        json(
            &[
                "corpus",
                "build",
                "--procedural",
                "40",
                "--seed",
                "3",
                "--out",
                o,
                "--library",
                lib,
                "--json",
            ],
            None,
        )
    };
    let report = build(out_s);
    assert_eq!(report["procedural_motions"], 40);
    assert!(
        report["registry_windows"].as_u64().unwrap() >= 25,
        "{report}"
    );
    assert!(report["test_motions"].as_u64().unwrap() > 0, "{report}");
    // The same seed rebuilds the same corpus and suite, byte for byte.
    let again = dir.path().join("again");
    build(again.to_str().unwrap());
    for f in ["index.json", "motions.safetensors", "suite.txt"] {
        assert_eq!(
            std::fs::read(out.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap(),
            "{f} differs between two builds from one seed"
        );
    }
    let stats = json(&["corpus", "stats", "--corpus", out_s, "--json"], None);
    assert_eq!(stats["motions"], report["motions"]);

    let ckpt = dir.path().join("tmr.safetensors");
    let ck = ckpt.to_str().unwrap();
    let train = |steps: &str| {
        json(
            &[
                "train",
                "tmr",
                "--corpus",
                out_s,
                "--steps",
                steps,
                "--out",
                ck,
                "--batch",
                "8",
                "--d-model",
                "32",
                "--layers",
                "1",
                "--save-every",
                "1",
                "--json",
            ],
            None,
        )
    };
    let first = train("2");
    assert_eq!(first["steps"], 2);
    let resumed = train("3");
    assert_eq!(resumed["steps"], 3);
    let log = std::fs::read_to_string(dir.path().join("tmr.safetensors.metrics.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 3, "{log}");
    assert!(dir.path().join("tmr.safetensors.curves.png").exists());

    let bad = gentrack(
        &[
            "train",
            "tmr",
            "--corpus",
            "/nonexistent",
            "--steps",
            "1",
            "--out",
            ck,
        ],
        None,
    );
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("/nonexistent") && err.contains("corpus build"),
        "{err}"
    );
}
