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

    generator_trains_generates_and_is_evaluated(dir.path(), out_s, ck);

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

/// A tiny generator on the tiny corpus: resumable training, deterministic generation in the three
/// formats, and the evaluation table with every row and the tracker's execution.
fn generator_trains_generates_and_is_evaluated(dir: &std::path::Path, corpus: &str, tmr: &str) {
    let g = dir.join("g.safetensors");
    let gs = g.to_str().unwrap();
    let train = |steps: &str| {
        json(
            &[
                "train",
                "generator",
                "--corpus",
                corpus,
                "--steps",
                steps,
                "--out",
                gs,
                "--batch",
                "4",
                "--d-model",
                "80",
                "--layers",
                "1",
                "--save-every",
                "1",
                "--json",
            ],
            None,
        )
    };
    assert_eq!(train("2")["steps"], 2);
    assert_eq!(train("3")["steps"], 3);
    assert!(dir.join("g.safetensors.curves.png").exists());

    // A new run from those weights with the joint-smoothness terms, which then travel with it.
    let warm = dir.join("warm.safetensors");
    let warm_run = |extra: &[&str]| {
        let mut a = vec![
            "train",
            "generator",
            "--corpus",
            corpus,
            "--steps",
            "2",
            "--out",
            warm.to_str().unwrap(),
            "--batch",
            "4",
            "--save-every",
            "1",
            "--json",
        ];
        a.extend_from_slice(extra);
        gentrack(&a, None)
    };
    let certain = warm_run(&["--init", gs, "--cond-dropout", "1"]);
    assert!(!certain.status.success());
    let err = String::from_utf8_lossy(&certain.stderr);
    assert!(err.contains("cond_dropout"), "{err}");
    let negative = warm_run(&["--init", gs, "--joint-velocity-weight=-1"]);
    assert!(!negative.status.success());
    let err = String::from_utf8_lossy(&negative.stderr);
    assert!(err.contains("joint_velocity_weight"), "{err}");
    assert!(!warm.exists(), "a refused run wrote {}", warm.display());
    let smooth = [
        "--init",
        gs,
        "--joint-velocity-weight",
        "0.5",
        "--smoothness-space",
        "velocity",
    ];
    assert!(warm_run(&smooth).status.success());
    let config = gentrack_flow::Generator::load(&warm, &gentrack_policy::candle_device())
        .unwrap()
        .config()
        .clone();
    assert_eq!(config.joint_velocity_weight, 0.5);
    assert_eq!(
        config.smoothness_space,
        gentrack_flow::SmoothnessSpace::Velocity
    );
    assert_eq!(config.d_model, 80, "the --init generator's shape");
    let changed = warm_run(&["--joint-velocity-weight", "2"]);
    assert!(!changed.status.success());
    let err = String::from_utf8_lossy(&changed.stderr);
    assert!(
        err.contains("--joint-velocity-weight 2") && err.contains("keeps its own"),
        "{err}"
    );
    let other_space = warm_run(&["--smoothness-space", "motion"]);
    assert!(!other_space.status.success());
    let err = String::from_utf8_lossy(&other_space.stderr);
    assert!(
        err.contains("--smoothness-space motion") && err.contains("trains with velocity"),
        "{err}"
    );
    // Asking for the run's own choices resumes it.
    assert!(warm_run(&smooth[2..]).status.success());
    let other_time = warm_run(&["--time-sampling", "logit-normal:0,1"]);
    assert!(!other_time.status.success());
    let err = String::from_utf8_lossy(&other_time.stderr);
    assert!(
        err.contains("--time-sampling logit-normal:0,1") && err.contains("trains with uniform"),
        "{err}"
    );

    let generate = |stem: &str, seed: &str| {
        let outs: Vec<String> = ["npz", "csv", "mcap"]
            .iter()
            .map(|e| dir.join(format!("{stem}.{e}")).display().to_string())
            .collect();
        let mut a = vec![
            "generate",
            "a person walks forward",
            "--seconds",
            "2",
            "--seed",
            seed,
            "--ckpt",
            gs,
            "--json",
        ];
        for o in &outs {
            a.push("--out");
            a.push(o);
        }
        json(&a, None)
    };
    let first = generate("a", "7");
    assert_eq!(first["frames"], 61);
    // The shipped sampling: the joints held in their limits, the clean prediction smoothed.
    assert_eq!(first["hold_joint_limits"], true);
    assert_eq!(
        first["smoothing_frames"],
        gentrack_flow::DEFAULT_SMOOTHING_FRAMES
    );
    // ... and settled on the ground.
    assert_eq!(first["settle_on_ground"], true);
    generate("b", "7");
    generate("c", "8");
    let read = |name: &str| std::fs::read(dir.join(name)).unwrap();
    assert_eq!(
        read("a.csv"),
        read("b.csv"),
        "the same seed generated different motions"
    );
    assert_ne!(
        read("a.csv"),
        read("c.csv"),
        "another seed generated the same motion"
    );
    assert!(read("a.mcap").len() > 1000 && read("a.npz").len() > 1000);
    let csv = String::from_utf8(read("a.csv")).unwrap();
    assert_eq!(csv.lines().count(), 61);
    assert_eq!(
        csv.lines().next().unwrap().split(',').count(),
        36,
        "x y z, quaternion, 29 joints"
    );

    let too_long = gentrack(
        &[
            "generate",
            "walk",
            "--seconds",
            "60",
            "--ckpt",
            gs,
            "--out",
            "x.npz",
        ],
        None,
    );
    assert!(!too_long.status.success());
    assert!(String::from_utf8_lossy(&too_long.stderr).contains("--seconds 60"));

    // A suite of 40 corpus prompts; the tracker executes two motions of each row.
    let suite: Vec<String> =
        std::fs::read_to_string(std::path::Path::new(corpus).join("suite.txt"))
            .unwrap()
            .lines()
            .take(40)
            .map(str::to_owned)
            .collect();
    let suite_path = dir.join("suite.txt");
    std::fs::write(&suite_path, suite.join("\n")).unwrap();
    let report_dir = dir.join("eval");
    let common = [
        "eval",
        "generator",
        "--ckpt",
        gs,
        "--tmr",
        tmr,
        "--corpus",
        corpus,
    ];
    let mut args = common.to_vec();
    args.extend([
        "--suite",
        suite_path.to_str().unwrap(),
        "--execute",
        "2",
        "--out",
        report_dir.to_str().unwrap(),
        "--json",
    ]);
    let report = json(&args, None);
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(
        rows.len(),
        3,
        "ground truth, the generator, the nearest clip: {report}"
    );
    for r in rows {
        assert_eq!(r["execution"]["cases"], 2, "{r}");
        assert!(r["foot_skate_mps"].as_f64().unwrap().is_finite(), "{r}");
    }
    // A 3-step evaluator ranks nothing yet: the numbers only have to be there.
    assert!(rows[1]["r_precision_top1"].as_f64().unwrap().is_finite());
    assert!(report_dir.join("report.md").exists() && report_dir.join("report.json").exists());

    // Forty motions leave no generator-validation item (they follow the tracker's 320), and
    // none of the fresh prompts' test motions: both are refused, naming what is missing.
    let refused = |args: &[&str], want: &[&str]| {
        let mut a = common.to_vec();
        a.extend_from_slice(args);
        let out = gentrack(&a, None);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(want.iter().all(|w| err.contains(w)), "{args:?}: {err}");
    };
    refused(
        &["--split", "validation"],
        &[corpus, "no validation prompts"],
    );
    refused(
        &["--split", "validation-wording"],
        &[corpus, "no validation-wording prompts"],
    );
    refused(
        &[
            "--split",
            "validation",
            "--suite",
            suite_path.to_str().unwrap(),
        ],
        &["--suite", "the corpus's own"],
    );
    refused(
        &["--split", "fresh"],
        &["fresh.toml", "prompt[0].item", "not in the corpus"],
    );
    refused(
        &["--split", "train"],
        &[
            "--split",
            "expected test, validation, validation-wording or fresh",
        ],
    );
}

#[test]
fn the_default_corpus_build_reproduces_the_committed_suite_and_wild_split() {
    let (dir, library) = registry_library();
    let out = dir.path().join("corpus");
    json(
        &[
            "corpus",
            "build",
            "--out",
            out.to_str().unwrap(),
            "--library",
            library.to_str().unwrap(),
            "--json",
        ],
        None,
    );
    let committed = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/generator/suite.txt"),
    )
    .unwrap();
    let built = std::fs::read_to_string(out.join("suite.txt")).unwrap();
    assert_eq!(committed.lines().count(), 1024);
    assert!(
        built == committed,
        "assets/generator/suite.txt is not what `gentrack corpus build` makes"
    );
    // The suite split by what its test motions hold out: the three parts are the suite, in order.
    let mut parts = Vec::new();
    for kind in ["composition", "phrasing", "registry-clip"] {
        let part = dir.path().join(format!("{kind}.txt"));
        let args = [
            "corpus",
            "suite",
            "--held-out",
            kind,
            "--out",
            part.to_str().unwrap(),
        ];
        let report = json(
            &[&args[..], &["--corpus", out.to_str().unwrap(), "--json"]].concat(),
            None,
        );
        let text = std::fs::read_to_string(&part).unwrap();
        assert_eq!(report["kept_prompts"], text.lines().count(), "{report}");
        parts.push(text);
    }
    let mut lines: Vec<&str> = parts.iter().flat_map(|p| p.lines()).collect();
    assert!(parts.iter().all(|p| !p.is_empty()), "a kind is missing");
    lines.sort_unstable();
    let mut suite: Vec<&str> = committed.lines().collect();
    suite.sort_unstable();
    assert_eq!(lines, suite);
    // A prompt that is no test motion's caption is refused, naming the file and its line.
    let odd = dir.path().join("odd-suite.txt");
    std::fs::write(&odd, format!("{}\nwalk like nobody wrote it\n", suite[0])).unwrap();
    let refused = gentrack(
        &[
            "corpus",
            "suite",
            "--held-out",
            "phrasing",
            "--suite",
            odd.to_str().unwrap(),
            "--corpus",
            out.to_str().unwrap(),
            "--out",
            dir.path().join("no.txt").to_str().unwrap(),
        ],
        None,
    );
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        err.contains("odd-suite.txt") && err.contains("prompt 2"),
        "{err}"
    );
    assert!(!dir.path().join("no.txt").exists());

    // The reworded validation prompts: most validation motions get one, and their synonyms are
    // in no caption of the corpus (training, held out or the registry's) nor any fresh prompt.
    let corpus = gentrack_corpus::Corpus::load(&out).unwrap();
    let reworded = corpus.generator_validation_reworded();
    let motions = corpus.generator_validation().count();
    assert!(
        reworded.len() * 10 >= motions * 9,
        "{} of {motions}",
        reworded.len()
    );
    let words = |s: &str| -> Vec<String> {
        s.split(|c: char| !c.is_alphanumeric())
            .filter(|w| !w.is_empty())
            .map(str::to_lowercase)
            .collect()
    };
    let fresh = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/generator/fresh.toml"),
    )
    .unwrap();
    let written: std::collections::BTreeSet<String> = corpus
        .items
        .iter()
        .flat_map(|i| i.captions.iter())
        .flat_map(|c| words(c))
        .chain(words(&fresh))
        .collect();
    for (_, to) in gentrack_compose::reword::REWORDINGS {
        assert!(!written.contains(to), "`{to}` is written by a caption");
    }
    assert!(
        reworded
            .iter()
            .all(|(text, item)| !item.captions.contains(text))
    );

    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let committed = std::fs::read_to_string(root.join("assets/splits/wild.toml")).unwrap();
    let built = std::fs::read_to_string(out.join("wild.toml")).unwrap();
    assert!(
        built == committed,
        "assets/splits/wild.toml is not what `gentrack corpus build` makes"
    );
    let committed_pool =
        std::fs::read_to_string(root.join("assets/splits/base-corpus.toml")).unwrap();
    let built_pool = std::fs::read_to_string(out.join("base-corpus.toml")).unwrap();
    assert!(
        built_pool == committed_pool,
        "assets/splits/base-corpus.toml is not what `gentrack corpus build` makes"
    );
    // The shipped T_0 runs the Wild split from that corpus; without a corpus it is refused.
    let ckpt = root.join("assets/tracker/t0.safetensors");
    let eval = |corpus: &std::path::Path| {
        let (ckpt, corpus) = (ckpt.to_str().unwrap(), corpus.to_str().unwrap());
        let args = ["eval", "tracker", "--ckpt", ckpt, "--split", "wild"];
        gentrack(
            &[&args[..], &["--corpus", corpus, "--json"]].concat(),
            Some(&library),
        )
    };
    let missing = eval(&dir.path().join("no-corpus"));
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(!missing.status.success());
    assert!(
        err.contains("no-corpus") && err.contains("corpus build"),
        "{err}"
    );
    // A manifest whose hash no longer matches the corpus's motion is refused, naming the entry.
    let first = committed.find("hash = \"").unwrap() + 8;
    let tampered = format!(
        "{}{}{}",
        &committed[..first],
        "0".repeat(64),
        &committed[first + 64..]
    );
    let tampered_path = dir.path().join("tampered-wild.toml");
    std::fs::write(&tampered_path, tampered).unwrap();
    let refused = gentrack(
        &[
            "eval",
            "tracker",
            "--ckpt",
            ckpt.to_str().unwrap(),
            "--split",
            tampered_path.to_str().unwrap(),
            "--corpus",
            out.to_str().unwrap(),
        ],
        Some(&library),
    );
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        err.contains("tampered-wild.toml") && err.contains("corpus[0].hash"),
        "{err}"
    );
    let done = eval(&out);
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&done.stdout).unwrap();
    assert_eq!(
        report["splits"]["wild"]["cases"], 32,
        "{}",
        report["splits"]
    );
}

#[test]
fn the_shipped_generator_reproduces_its_committed_table() {
    // The corpus the table was made on: the default build (ground truth, lengths, the baseline).
    let (dir, library) = registry_library();
    let corpus = dir.path().join("corpus");
    let c = corpus.to_str().unwrap();
    json(
        &[
            "corpus",
            "build",
            "--out",
            c,
            "--library",
            library.to_str().unwrap(),
            "--json",
        ],
        None,
    );
    let report = json(
        &[
            "eval",
            "generator",
            "--corpus",
            c,
            "--execute",
            "0",
            "--json",
        ],
        None,
    );
    // The validation split of the same corpus: its own prompts and motions, none of them
    // retrievable by the baseline, whose clips are what generators train on.
    let validation = json(
        &[
            "eval",
            "generator",
            "--corpus",
            c,
            "--split",
            "validation",
            "--prompts",
            "64",
            "--execute",
            "0",
            "--json",
        ],
        None,
    );
    assert_eq!(validation["split"], "validation");
    let rows = validation["rows"].as_array().unwrap();
    assert_eq!(rows[0]["row"], "ground truth (validation motions)");
    let r1 = |k: usize| rows[k]["r_precision_top1"].as_f64().unwrap();
    let fid = |k: usize| rows[k]["fid"].as_f64().unwrap();
    assert!(rows.iter().all(|r| r["motions"] == 64), "{validation}");
    // TMR-G1 separates the validation motions' actions; the shipped generator can retrieve its
    // prompts as well as they do (it ties the truth on these 64), but its motions are not theirs.
    assert!(r1(0) > 0.9 && r1(1) > 1.0 / 32.0, "{validation}");
    assert!(fid(1) > fid(0), "{validation}");
    assert!(
        rows[2]["fid"].as_f64().unwrap() > 0.0,
        "the baseline found the motions themselves"
    );
    // Each invalid motion fails at least one check, and no check more motions than are invalid.
    for row in rows.iter().chain(report["rows"].as_array().unwrap()) {
        let motions = row["motions"].as_f64().unwrap();
        let invalid = ((1.0 - row["valid_frac"].as_f64().unwrap()) * motions).round() as u64;
        let counts: Vec<u64> = row["failing"]
            .as_object()
            .unwrap()
            .values()
            .map(|n| n.as_u64().unwrap())
            .collect();
        let (most, sum) = (
            counts.iter().max().copied().unwrap_or(0),
            counts.iter().sum(),
        );
        assert!(most <= invalid && invalid <= sum, "{row}");
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let committed: serde_json::Value = serde_json::from_str(
        // `eval generator`'s default generator is G_0 v3.
        &std::fs::read_to_string(root.join("assets/generator/g0v3.eval/report.json")).unwrap(),
    )
    .unwrap();
    for (now, then) in report["rows"]
        .as_array()
        .unwrap()
        .iter()
        .zip(committed["rows"].as_array().unwrap())
    {
        assert_eq!(now["row"], then["row"]);
        for key in [
            "r_precision_top1",
            "r_precision_top3",
            "fid",
            "mm_dist",
            "jerk_mps3",
            "valid_frac",
        ] {
            let (a, b) = (now[key].as_f64().unwrap(), then[key].as_f64().unwrap());
            assert!(
                (a - b).abs() <= 0.05 * b.abs() + 1e-3,
                "{}: {key} {a} against the committed {b}",
                now["row"]
            );
        }
    }
}
