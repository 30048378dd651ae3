//! The loop end to end as real processes: `gentrack launch` with a `[loop]` config runs round 0
//! (the starting tracker's frozen evaluation) and two rounds of sampling, judged execution,
//! FlowGRPO, pool growth and tracker training on a corpus built here, then `gentrack report`
//! assembles its tables; a config whose budgets do not match is refused naming the key. The
//! controls' mechanisms (current-trainee judge, Diffusion-DPO, a frozen imported judge,
//! tracker-filtered SFT, reference-only continuation) run as one-round loops, and the static
//! replay bank as a two-round one.

use std::path::{Path, PathBuf};
use std::time::Duration;

use gentrack_records::{GeneratorRound, RoundRecord};

use crate::cli::{json, registry_library};

/// A loop config in `dir` whose run folder is `dir/<set>`; `extra` lines join its `[loop]`.
fn loop_config(
    dir: &Path,
    library: &Path,
    corpus: &Path,
    set: &str,
    (rounds, budget): (u32, usize),
    extra: &str,
) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let path = dir.join(format!("{set}.toml"));
    std::fs::write(
        &path,
        format!(
            r#"[set]
name = "{set}"
run_dir = "{run}"
library = "{lib}"

[actors]
count = 1
robots = 2

[tracker]
budget_env_steps = {budget}
batch_env_steps = 96
init = "{t0}"

[loop]
rounds = {rounds}
prompts_per_round = 2
candidates = 3
seconds = 1.0
generator = "{g0}"
corpus = "{corpus}"
tracker_env_steps_per_round = 192
validation_prompts = 2
rehearsal_batch = 4
{extra}
"#,
            run = dir.join(set).display(),
            lib = library.display(),
            t0 = root.join("assets/tracker/t0.safetensors").display(),
            g0 = root.join("assets/generator/g0.safetensors").display(),
            corpus = corpus.display(),
        ),
    )
    .unwrap();
    path
}

/// The registry library and a corpus of `procedural` composed motions built from it, in a
/// temporary folder.
fn library_and_corpus(procedural: u32) -> (tempfile::TempDir, PathBuf, PathBuf) {
    let (dir, library) = registry_library();
    let corpus = dir.path().join("corpus");
    let n = procedural.to_string();
    json(
        &[
            "corpus",
            "build",
            "--procedural",
            &n,
            "--out",
            corpus.to_str().unwrap(),
            "--library",
            library.to_str().unwrap(),
            "--json",
        ],
        None,
    );
    (dir, library, corpus)
}

fn records<T: serde::de::DeserializeOwned + serde::Serialize>(path: &Path) -> Vec<T> {
    gentrack_records::read_lines(path).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn two_loop_rounds_run_on_the_service_set_and_report() {
    let (dir, library, corpus) = library_and_corpus(40);
    // Budgets are matched: 2 rounds x 192 steps, nothing else.
    let bad = loop_config(dir.path(), &library, &corpus, "loop-bad", (2, 500), "");
    let out = crate::cli::gentrack(&["launch", "--config", bad.to_str().unwrap()], None);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("tracker.budget_env_steps") && err.contains("384"),
        "{err}"
    );

    let set = format!("loop-{}", std::process::id());
    let path = loop_config(dir.path(), &library, &corpus, &set, (2, 384), "");
    // A person's monitor, opened before the set starts and left open after it ends.
    let monitor = format!("{} monitor --set {set}", env!("CARGO_BIN_EXE_gentrack"));
    let view = crate::terminal::Tmux::start("loop", 110, 40, &monitor);
    let summary = json(
        &["launch", "--config", path.to_str().unwrap(), "--json"],
        None,
    );
    assert_eq!(summary["stopped_by"], "rounds", "{summary}");
    let screen = view
        .wait_for("set shut down", Duration::from_secs(30))
        .join("\n");
    for needle in [
        "round 2 of 2",
        "coordinator-0",
        "tracker-learner-0",
        "generator-learner-0",
        "actor-0",
        "tracker-learner · iteration",
        "generator-learner · round",
        "reward ",
        "evaluation round 2",
    ] {
        assert!(screen.contains(needle), "{needle} missing:\n{screen}");
    }
    // Resized, the view is laid out again for the new width (the gauge's frame closes at it).
    view.resize(80, 30);
    view.wait_until(
        |s| {
            s.get(1)
                .is_some_and(|l| l.chars().count() == 80 && l.ends_with('┐'))
        },
        "the view redrawn at 80 columns",
        Duration::from_secs(10),
    );
    // q quits, cleanly, leaving the last table in the terminal.
    view.keys("q");
    let screen = view.wait_for("exited ", Duration::from_secs(10)).join("\n");
    assert!(screen.contains("exited 0"), "{screen}");
    assert!(screen.contains("GenTrack set monitor"), "{screen}");
    drop(view);
    let run = dir.path().join(&set);
    let rounds: Vec<RoundRecord> = records(&run.join(gentrack_records::ROUNDS));
    assert_eq!(rounds.len(), 3, "round 0 and two rounds: {rounds:?}");
    for (r, rec) in rounds.iter().enumerate() {
        assert_eq!(rec.round as usize, r, "{rec:?}");
        let evaluation = rec.tracker_evaluation.as_ref().expect("validated");
        assert_eq!(evaluation.cases_run, 5, "{rec:?}");
        if r > 0 {
            // The trainee of the round before is this round's judge.
            assert_eq!(
                rec.judge_tracker_version,
                rounds[r - 1].export_tracker_version,
                "{rounds:?}"
            );
            assert!(
                rec.export_tracker_version > rec.judge_tracker_version,
                "the tracker trained in round {r}: {rec:?}"
            );
            // Every step of the round is timed; the waits on the generator may be short (it
            // samples ahead and updates while the tracker trains), the actors' work is not.
            for phase in gentrack_coordinator::ROUND_PHASES {
                let t = rec.phase_s.get(phase);
                assert!(t.is_some_and(|t| *t >= 0.0), "{phase}: {rec:?}");
            }
            for phase in ["execution", "tracker_update", "validation"] {
                assert!(rec.phase(phase) > 0.0, "{phase}: {rec:?}");
            }
            assert!(rec.actor_busy > 0.0, "{rec:?}");
            let training = rec.actor_busy_phase["tracker_update"];
            assert!(training > 0.0 && training <= 1.0, "{rec:?}");
        }
    }
    // The generator branch: every candidate accounted for, FlowGRPO and rehearsal logged, the
    // pool growing by each round's accepted candidates.
    let generator: Vec<GeneratorRound> = records(&run.join(gentrack_records::GENERATOR_ROUNDS));
    assert_eq!(generator.len(), 2);
    let mut pool = 0;
    for g in &generator {
        assert_eq!(g.accepted + g.rejected, 6, "{g:?}");
        assert_eq!(g.grpo.as_ref().map(|u| u.replays), Some(4), "{g:?}");
        pool += g.accepted;
        assert_eq!(g.pool_size, pool, "{g:?}");
        assert_eq!(g.validation.as_ref().map(|v| v.prompts), Some(2), "{g:?}");
    }
    assert!(
        generator[1].rehearsal_loss.unwrap() > 0.0,
        "rehearsal every 2 rounds"
    );
    let store = gentrack_transport::CheckpointStore::new(&run.join("checkpoints")).unwrap();
    use gentrack_proto::CheckpointKind::{Candidates, Generator, Pool, Scores};
    for kind in [Generator, Pool, Candidates, Scores] {
        assert!(store.sealed(kind, 2).is_ok(), "{kind:?} v2 sealed");
    }
    let last = store.sealed(Pool, 2).unwrap();
    let bytes = gentrack_transport::checkpoint::verified_bytes(&last).unwrap();
    let grown = gentrack_genpool::GeneratedPool::from_bytes(&bytes).unwrap();
    assert_eq!(grown.len(), pool);
    // The actor trained on the generated pool once it existed.
    let actor = crate::cli::last_json_line(&run.join("logs/actor-0.log"));
    if pool > 0 {
        assert!(actor["pools_loaded"].as_u64().unwrap() >= 1, "{actor}");
    }
    assert!(actor["jobs"].as_u64().unwrap() >= 15, "{actor}");
    // The report: a row per round, with the files beside it.
    let report = json(&["report", run.to_str().unwrap(), "--json"], None);
    assert_eq!(report["rows"].as_array().unwrap().len(), 3, "{report}");
    assert_eq!(report["runs"][0]["generator_samples"], 12, "{report}");
    for key in ["report_md", "rounds_csv", "curves_png"] {
        assert!(Path::new(report[key].as_str().unwrap()).is_file(), "{key}");
    }
    // The loop's benchmark runs the same config in a set and folder of its own.
    let out = dir.path().join("bench/loop");
    let bench = json(
        &[
            "bench",
            "loop",
            "--config",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--json",
        ],
        None,
    );
    assert_eq!(bench["rounds"].as_array().unwrap().len(), 2, "{bench}");
    for key in [
        "candidates_per_s",
        "jobs_per_s",
        "actor_busy_share",
        "actor_busy_tracker_update_share",
        "generator_wait_share",
        "generator_compute_share",
    ] {
        let v = bench[key].as_f64().unwrap();
        assert!(v.is_finite() && v > 0.0, "{key}: {bench}");
    }
    assert!(dir.path().join("bench/loop.md").is_file());
}

/// Rewrites the loop config at `path` to start from G_0 continued one step as a network that
/// reads 8 of the caption's tokens (`train generator --init --text-tokens`).
fn start_from_a_token_network(dir: &Path, corpus: &Path, path: &Path) {
    let g0 = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/generator/g0.safetensors");
    let tokens = dir.join("g0-tokens.safetensors");
    json(
        &[
            "train",
            "generator",
            "--steps",
            "1",
            "--batch",
            "4",
            "--init",
            g0.to_str().unwrap(),
            "--text-tokens",
            "8",
            "--corpus",
            corpus.to_str().unwrap(),
            "--out",
            tokens.to_str().unwrap(),
            "--json",
        ],
        None,
    );
    let text = std::fs::read_to_string(path)
        .unwrap()
        .replace(&g0.display().to_string(), &tokens.display().to_string());
    std::fs::write(path, text).unwrap();
}

/// A generator that reads the caption's tokens (`train generator --text-tokens`) runs the loop:
/// its candidates, validation samples and rehearsal pairs carry the encoder's token outputs (a
/// batch without them is refused by the network), and FlowGRPO and the rehearsal update it.
#[test]
fn a_loop_aligns_a_generator_that_reads_text_tokens() {
    let (dir, library, corpus) = library_and_corpus(40);
    let set = format!("tokens-{}", std::process::id());
    let path = loop_config(
        dir.path(),
        &library,
        &corpus,
        &set,
        (1, 192),
        "[loop.grpo]\nrehearse_every = 1",
    );
    start_from_a_token_network(dir.path(), &corpus, &path);
    let summary = json(
        &["launch", "--config", path.to_str().unwrap(), "--json"],
        None,
    );
    assert_eq!(summary["stopped_by"], "rounds", "{summary}");
    let run = dir.path().join(&set);
    let generator: Vec<GeneratorRound> = records(&run.join(gentrack_records::GENERATOR_ROUNDS));
    let g = &generator[0];
    assert_eq!(g.accepted + g.rejected, 6, "{g:?}");
    assert_eq!(g.grpo.as_ref().map(|u| u.replays), Some(4), "{g:?}");
    assert_eq!(g.validation.as_ref().map(|v| v.prompts), Some(2), "{g:?}");
    assert!(g.rehearsal_loss.is_some_and(|l| l > 0.0), "{g:?}");
    let updated = gentrack_flow::Generator::load(
        &run.join("checkpoints/generator-v000001.safetensors"),
        &gentrack_policy::candle_device(),
    )
    .unwrap();
    assert_eq!(updated.config().text_tokens, 8);
}

/// `gentrack experiment --seed N` runs the row with loop and tracker seed N in a folder of its
/// own, whose config extends the row's; `--no-report` leaves the report to the caller.
#[test]
fn an_experiment_runs_its_row_with_another_seed_in_a_folder_of_its_own() {
    let (dir, library, corpus) = library_and_corpus(40);
    let set = format!("exp-{}", std::process::id());
    let path = loop_config(dir.path(), &library, &corpus, &set, (1, 192), "");
    let out = json(
        &[
            "experiment",
            "--seed",
            "3",
            "--no-report",
            "--json",
            path.to_str().unwrap(),
        ],
        None,
    );
    assert_eq!(out["summary"]["stopped_by"], "rounds", "{out}");
    assert!(out.get("report").is_none(), "--no-report: {out}");
    let run = dir.path().join(format!("{set}-s3"));
    assert!(
        !dir.path().join(&set).exists(),
        "the seed-0 folder is not touched"
    );
    let seeded = std::fs::read_to_string(run.join("experiment.toml")).unwrap();
    assert!(
        seeded.contains("extends = \"") && seeded.contains(&format!("{set}.toml\"")),
        "{seeded}"
    );
    let recorded: gentrack_records::FinalRecord = serde_json::from_str(
        &std::fs::read_to_string(run.join("final").join(gentrack_records::FINAL_RECORD)).unwrap(),
    )
    .unwrap();
    assert_eq!(recorded.seed, Some(3));
    let rounds: Vec<RoundRecord> = records(&run.join(gentrack_records::ROUNDS));
    assert_eq!(rounds.len(), 2, "round 0 and the one round");
}

#[test]
fn the_controls_run_as_loops_from_their_settings() {
    let (dir, library, corpus) = library_and_corpus(40);
    let pid = std::process::id();
    let launch = |set: &str, budget: usize, extra: &str| {
        let path = loop_config(dir.path(), &library, &corpus, set, (1, budget), extra);
        let summary = json(
            &["launch", "--config", path.to_str().unwrap(), "--json"],
            None,
        );
        assert_eq!(summary["stopped_by"], "rounds", "{set}: {summary}");
        let run = dir.path().join(set);
        let rounds: Vec<RoundRecord> = records(&run.join(gentrack_records::ROUNDS));
        let generator: Vec<GeneratorRound> =
            gentrack_records::read_lines_if_present(&run.join(gentrack_records::GENERATOR_ROUNDS))
                .unwrap();
        (rounds, generator, run)
    };
    // The current trainee judges: the round trains first, its export scores the candidates;
    // Diffusion-DPO updates the generator.
    let a = format!("ctl-{pid}-a");
    let (rounds, generator, run) = launch(&a, 192, "judge = \"current\"\nobjective = \"dpo\"");
    let r1 = &rounds[1];
    assert_eq!(
        r1.judge_tracker_version, r1.export_tracker_version,
        "{r1:?}"
    );
    assert!(r1.judge_tracker_version > rounds[0].export_tracker_version);
    let g = &generator[0];
    assert_eq!(g.objective.as_deref(), Some("dpo"), "{g:?}");
    assert_eq!(g.judge_tracker_version, Some(r1.judge_tracker_version));
    assert!(
        g.dpo.as_ref().is_some_and(|d| d.replays == 4) || g.update_skipped.is_some(),
        "{g:?}"
    );
    // Its pool was sealed as the candidates were, and the tracker trained on it before the
    // judge ran (a one-round run: nothing else could have reached the actor).
    let ckpt = |file: &str| run.join("checkpoints").join(file);
    let pool = gentrack_genpool::GeneratedPool::load(&ckpt("pool-v000001.safetensors")).unwrap();
    let drawn =
        gentrack_genpool::GeneratedPool::load(&ckpt("candidates-v000001.safetensors")).unwrap();
    let training: Vec<&str> = drawn
        .entries
        .iter()
        .map(|e| e.id.as_str())
        .filter(|id| !id.starts_with(gentrack_generator_learner::VALIDATION))
        .collect();
    let pooled: Vec<&str> = pool.entries.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(pooled, training);
    assert!(
        pool.entries.iter().all(|e| e.s_exec.is_none()),
        "sealed before any score"
    );
    if !pooled.is_empty() {
        let actor = crate::cli::last_json_line(&run.join("logs/actor-0.log"));
        assert!(actor["pools_loaded"].as_u64().unwrap() >= 1, "{actor}");
    }
    // Launched again, the finished run starts nothing and keeps its records.
    let before = std::fs::read_to_string(run.join(gentrack_records::SUMMARY)).unwrap();
    let rounds_before = std::fs::read_to_string(run.join(gentrack_records::ROUNDS)).unwrap();
    let path = loop_config(
        dir.path(),
        &library,
        &corpus,
        &a,
        (1, 192),
        "judge = \"current\"\nobjective = \"dpo\"",
    );
    let again = json(
        &["launch", "--config", path.to_str().unwrap(), "--json"],
        None,
    );
    let kept: serde_json::Value = serde_json::from_str(&before).unwrap();
    assert_eq!(again, kept);
    assert_eq!(
        std::fs::read_to_string(run.join(gentrack_records::ROUNDS)).unwrap(),
        rounds_before
    );
    let strong = run.join("final/tracker.safetensors");
    assert!(strong.is_file() && run.join("final/generator.safetensors").is_file());
    let fin: gentrack_records::FinalRecord =
        gentrack_records::read_json(&run.join("final").join(gentrack_records::FINAL_RECORD))
            .unwrap();
    assert_eq!(fin.tracker.version, r1.export_tracker_version, "{fin:?}");
    assert_eq!(fin.generator.version, 1, "{fin:?}");

    // One way: run a's final tracker, imported and frozen, judges; tracker-filtered SFT; the
    // run's own tracker never trains. T_0 v2, imported too, executes the generator's validation
    // samples, and the tracker's validation runs two corpus motions no pool trains on.
    let wider = std::fs::read_to_string(corpus.join("base-corpus.toml")).unwrap();
    let motions: String = wider
        .split("[[corpus]]")
        .skip(1)
        .take(2)
        .map(|m| format!("[[corpus]]{m}"))
        .collect();
    let manifest = dir.path().join("loop-validation.toml");
    std::fs::write(
        &manifest,
        format!("name = \"loop-validation\"\nrole = \"train\"\n{motions}"),
    )
    .unwrap();
    let executor = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/tracker/t0v2.safetensors");
    let b = format!("ctl-{pid}-b");
    let (rounds, generator, run) = launch(
        &b,
        384,
        &format!(
            "updates = \"generator\"\nobjective = \"filtered-sft\"\njudge = \"frozen\"\njudge_tracker = \"{}\"\nvalidation_tracker = \"{}\"\n[evaluation]\nsplit = \"{}\"",
            strong.display(),
            executor.display(),
            manifest.display()
        ),
    );
    for r in &rounds {
        let e = r.tracker_evaluation.as_ref().unwrap();
        assert_eq!(
            (e.split.as_str(), e.cases_run),
            ("loop-validation", 2),
            "{r:?}"
        );
    }
    assert_eq!(
        rounds[1].judge_kind.as_deref(),
        Some("judge"),
        "{:?}",
        rounds[1]
    );
    assert_eq!(
        rounds[1].export_tracker_version, rounds[0].export_tracker_version,
        "the tracker must not train"
    );
    let store = gentrack_transport::CheckpointStore::new(&run.join("checkpoints")).unwrap();
    let judge = store
        .sealed(gentrack_proto::CheckpointKind::Judge, 0)
        .unwrap();
    assert_eq!(
        gentrack_transport::checkpoint::verified_bytes(&judge).unwrap(),
        std::fs::read(&strong).unwrap()
    );
    let fixed = store
        .sealed(gentrack_proto::CheckpointKind::Judge, 1)
        .unwrap();
    assert_eq!(
        gentrack_transport::checkpoint::verified_bytes(&fixed).unwrap(),
        std::fs::read(&executor).unwrap()
    );
    // Who ran what: the candidates on the judge (v0), the validation samples on the fixed
    // executor (v1).
    let scores = store
        .sealed(gentrack_proto::CheckpointKind::Scores, 1)
        .unwrap();
    let results = gentrack_node::scores::from_bytes(
        &gentrack_transport::checkpoint::verified_bytes(&scores).unwrap(),
        Path::new(scores.path.as_str()),
    )
    .unwrap();
    let by_executor = |validation: bool| -> Vec<u64> {
        results
            .iter()
            .filter(|r| {
                r.case
                    .as_str()
                    .starts_with(gentrack_generator_learner::VALIDATION)
                    == validation
            })
            .map(|r| r.tracker_version.0)
            .collect()
    };
    assert!(by_executor(true).iter().all(|v| *v == 1) && !by_executor(true).is_empty());
    assert!(by_executor(false).iter().all(|v| *v == 0) && !by_executor(false).is_empty());
    assert!(generator[0].validation.is_some(), "{:?}", generator[0]);
    assert_eq!(
        generator[0].judge_tracker_version,
        Some(0),
        "the judge, not the executor"
    );
    let g = &generator[0];
    assert_eq!(g.objective.as_deref(), Some("filtered-sft"));
    assert!(g.sft.is_some() || g.update_skipped.is_some(), "{g:?}");
    assert!(rounds[1].candidates_run.unwrap() > 0, "{:?}", rounds[1]);

    // Reference-only continuation: the tracker trains, the generated pool never reaches it.
    let c = format!("ctl-{pid}-c");
    let (rounds, _, run) = launch(
        &c,
        192,
        "updates = \"tracker\"\ntracker_references = \"base\"",
    );
    assert!(rounds[1].export_tracker_version > rounds[0].export_tracker_version);
    let actor = crate::cli::last_json_line(&run.join("logs/actor-0.log"));
    assert_eq!(actor["pools_loaded"], 0, "{actor}");

    // Static replay from the frozen G_0: round 1's pool is already the bank of both rounds'
    // candidates (the very motions each round then samples and executes), and round 2 adds none.
    let d = format!("ctl-{pid}-d");
    let path = loop_config(
        dir.path(),
        &library,
        &corpus,
        &d,
        (2, 384),
        "updates = \"tracker\"\ngenerated_pool = \"bank\"",
    );
    let summary = json(
        &["launch", "--config", path.to_str().unwrap(), "--json"],
        None,
    );
    assert_eq!(summary["stopped_by"], "rounds", "{summary}");
    let ckpt = |file: &str| dir.path().join(&d).join("checkpoints").join(file);
    let load = |file: &str| gentrack_genpool::GeneratedPool::load(&ckpt(file)).unwrap();
    let (bank, again) = (
        load("pool-v000001.safetensors"),
        load("pool-v000002.safetensors"),
    );
    let mut sampled = Vec::new();
    for file in [
        "candidates-v000001.safetensors",
        "candidates-v000002.safetensors",
    ] {
        let c = load(file);
        for (e, m) in c.entries.iter().zip(&c.motions) {
            if !e.id.starts_with(gentrack_generator_learner::VALIDATION) {
                sampled.push((e.id.clone(), gentrack_genpool::rows(m)));
            }
        }
    }
    assert!(
        sampled.iter().any(|(id, _)| id.starts_with("r2-")),
        "{sampled:?}"
    );
    let banked: Vec<(String, Vec<f32>)> = bank
        .entries
        .iter()
        .zip(&bank.motions)
        .map(|(e, m)| (e.id.clone(), gentrack_genpool::rows(m)))
        .collect();
    assert_eq!(
        banked, sampled,
        "the bank is every round's valid candidates"
    );
    let ids = |p: &gentrack_genpool::GeneratedPool| -> Vec<String> {
        p.entries.iter().map(|e| e.id.clone()).collect()
    };
    assert_eq!(ids(&again), ids(&bank), "round 2 adds nothing to a bank");
    // Round 2's executions score the bank's entries of round 2.
    assert!(
        again
            .entries
            .iter()
            .filter(|e| e.id.starts_with("r2-"))
            .any(|e| e.s_exec.is_some()),
        "{:?}",
        again.entries
    );
    // The bank needs a frozen generator.
    let bad = loop_config(
        dir.path(),
        &library,
        &corpus,
        &format!("ctl-{pid}-e"),
        (2, 384),
        "generated_pool = \"bank\"",
    );
    let err = gentrack_node::SetConfig::load(&bad)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("loop.generated_pool") && err.contains("frozen generator"),
        "{err}"
    );
}

/// The paper's tables and figures of a finished loop: `report --evaluate` measures the final
/// tracker and generator and the baselines by one protocol, and draws the qualitative and gap
/// figures (about 3 minutes: run with `--ignored`). The corpus holds the Wild split's
/// procedural motions (up to 000278), which the tracker table evaluates.
#[test]
#[ignore]
fn a_finished_loop_is_evaluated_into_tables_and_figures() {
    let (dir, library, corpus) = library_and_corpus(300);
    let set = format!("eval-{}", std::process::id());
    let path = loop_config(dir.path(), &library, &corpus, &set, (1, 192), "");
    // The figures sample the run's generator: one that reads tokens needs them (as G_0 v3 does).
    start_from_a_token_network(dir.path(), &corpus, &path);
    let summary = json(
        &["launch", "--config", path.to_str().unwrap(), "--json"],
        None,
    );
    assert_eq!(summary["stopped_by"], "rounds", "{summary}");
    let run = dir.path().join(&set);
    let report = json(
        &["report", "--evaluate", run.to_str().unwrap(), "--json"],
        None,
    );
    let f = &report["final"];
    let t = &f["runs"][set.as_str()]["tracker"];
    assert!(t["all"]["cases"].as_u64().unwrap() > 0, "{f}");
    for split in ["registry-heldout", "wild"] {
        assert!(t["splits"][split]["sr_percent"].is_number(), "{split}: {t}");
    }
    let g = &f["runs"][set.as_str()]["generator"];
    for key in [
        "succ_percent",
        "e_joint_rad",
        "r_precision_top1",
        "fid",
        "diversity",
    ] {
        assert!(g[key].is_number(), "{key}: {g}");
    }
    assert!(f["baselines"]["t0"]["all"]["mpjpe_mm"].is_number(), "{f}");
    assert!(f["baselines"]["g0"]["fid"].is_number(), "{f}");
    assert_eq!(f["protocol"]["executor_sha256"].as_str().unwrap().len(), 64);
    let figures = &f["figures"];
    for key in ["qualitative_png", "qualitative_apng", "gap_png"] {
        let png = std::fs::read(figures[key].as_str().unwrap()).unwrap();
        assert_eq!(&png[..4], b"\x89PNG", "{key}");
    }
    // The animation is one: its animation-control chunk counts the frames the report says.
    let apng = std::fs::read(figures["qualitative_apng"].as_str().unwrap()).unwrap();
    let actl = apng
        .windows(4)
        .position(|w| w == b"acTL")
        .expect("an acTL chunk");
    let frames = u32::from_be_bytes(apng[actl + 4..actl + 8].try_into().unwrap());
    assert_eq!(
        u64::from(frames),
        figures["qualitative_apng_frames"].as_u64().unwrap()
    );
    assert!(frames > 1, "{figures}");
    assert!(figures["gap"]["windows"].as_u64().unwrap() > 0, "{figures}");
    // Every round's exported tracker on the test splits, a row's curve beside T_0's (a
    // one-round run's only export is its final tracker, measured once).
    assert!(f["round_trackers"][set.as_str()].is_object(), "{f}");
    let rows = report["rows"].as_array().unwrap();
    assert!(
        rows.iter().all(|r| r["test_sr_percent"].is_number()),
        "{rows:?}"
    );
    // The claims put to the run: GenTrack against the baselines is measured, controls that
    // did not run are not.
    let verdicts = report["verdicts"].as_array().unwrap();
    assert_eq!(verdicts.len(), gentrack_report::verdicts::CLAIMS.len());
    let outcome = |claim: &str| {
        verdicts
            .iter()
            .find(|v| v["claim"] == claim)
            .map(|v| v["outcome"].as_str().unwrap().to_owned())
            .unwrap()
    };
    assert_ne!(
        outcome("GenTrack raises the generator's execution success"),
        "not-measurable"
    );
    assert_eq!(
        outcome("generator-only alignment raises execution success"),
        "not-measurable"
    );
    let md = std::fs::read_to_string(report["report_md"].as_str().unwrap()).unwrap();
    for heading in [
        "### The paper's claims",
        "### Tracker",
        "### Generator",
        "### Figures",
        "![gap](gap.png)",
    ] {
        assert!(md.contains(heading), "{heading}");
    }
    // A second report reuses the cached evaluations.
    let again = json(
        &["report", "--evaluate", run.to_str().unwrap(), "--json"],
        None,
    );
    assert_eq!(again["final"]["runs"], f["runs"]);
}

/// The rounds `generator.metrics.jsonl` of a run folder has a record of.
fn generator_rounds(run: &Path) -> Vec<u32> {
    records::<GeneratorRound>(&run.join(gentrack_records::GENERATOR_ROUNDS))
        .iter()
        .map(|g| g.round)
        .collect()
}

/// Starts `gentrack launch` on `config` (its JSON summary on a pipe) and returns once `file`
/// exists, the set still running.
fn launch_until(config: &Path, file: &Path, never: &str) -> std::process::Child {
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_gentrack"))
        .args(["launch", "--config", config.to_str().unwrap(), "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let clock = std::time::Instant::now();
    while !file.is_file() {
        assert!(clock.elapsed().as_secs() < 300, "{never}");
        assert!(child.try_wait().unwrap().is_none(), "the set ended early");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child
}

/// A loop stopped in the middle of a round (in its tracker phase) resumes at its last round
/// boundary: the interrupted round's files are removed and the round runs again; a
/// generator-learner killed in the middle of its update inside a running set repeats the round.
/// The generator branch then matches an uninterrupted run with the same seed (the motions of
/// both rounds' candidates, round 1's pool and generator: their judge T_0 and the physics are
/// deterministic; round 2's judge was trained by actors whose batches interleave by timing, so
/// later files may differ).
#[test]
fn a_stopped_loop_resumes_at_its_round_boundary() {
    let (dir, library, corpus) = library_and_corpus(40);
    let pid = std::process::id();
    let whole = format!("res-{pid}-a");
    let path = loop_config(dir.path(), &library, &corpus, &whole, (2, 384), "");
    let summary = json(
        &["launch", "--config", path.to_str().unwrap(), "--json"],
        None,
    );
    assert_eq!(summary["stopped_by"], "rounds", "{summary}");

    let stopped = format!("res-{pid}-b");
    let path = loop_config(dir.path(), &library, &corpus, &stopped, (2, 384), "");
    let run = dir.path().join(&stopped);
    let sealed = run.join("checkpoints/pool-v000002.safetensors.sha256");
    // Stop it once round 2's pool is sealed: its tracker phase and its generator update are
    // under way, so the round has left candidates, scores, a pool and tracker versions (and
    // perhaps its generator) that the resume must drop.
    let child = launch_until(&path, &sealed, "round 2 never grew its pool");
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    child.wait_with_output().unwrap();
    let before: Vec<RoundRecord> = records(&run.join(gentrack_records::ROUNDS));
    assert_eq!(before.len(), 2, "rounds 0 and 1 were finished: {before:?}");
    let summary = json(
        &["launch", "--config", path.to_str().unwrap(), "--json"],
        None,
    );
    assert_eq!(summary["stopped_by"], "rounds", "{summary}");
    let log = std::fs::read_to_string(run.join("logs/generator-learner-0.log")).unwrap();
    assert!(
        log.contains("resuming at the round boundary")
            && log.contains("pool versions [2]")
            && log.contains("scores versions [2]"),
        "{log}"
    );
    let rounds: Vec<RoundRecord> = records(&run.join(gentrack_records::ROUNDS));
    assert_eq!(rounds.len(), 3, "{rounds:?}");
    assert_eq!(
        rounds[..2],
        before[..],
        "the finished rounds are kept as they were"
    );
    assert_eq!(
        rounds[2].judge_tracker_version, rounds[1].export_tracker_version,
        "round 2 is judged by round 1's export again"
    );
    assert_eq!(generator_rounds(&run), [1, 2], "one record a round");

    // The generator-learner killed in the middle of round 1's update, inside the running set:
    // restarted, it samples the round again, checks it against the sealed candidates and
    // updates from the sealed scores.
    let killed = format!("res-{pid}-c");
    let path = loop_config(dir.path(), &library, &corpus, &killed, (2, 384), "");
    let run = dir.path().join(&killed);
    let ckpts = run.join("checkpoints");
    let child = launch_until(
        &path,
        &ckpts.join("pool-v000001.safetensors.sha256"),
        "round 1 never grew its pool",
    );
    let mid_update = !ckpts.join("generator-v000001.safetensors.sha256").is_file();
    let status = std::process::Command::new("pkill")
        .args([
            "-9",
            "-f",
            &format!("gentrack-generator-learner --config {}", path.display()),
        ])
        .status()
        .unwrap();
    assert!(status.success(), "no generator-learner to kill");
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["stopped_by"], "rounds", "{summary}");
    assert_eq!(summary["generator_restarts"], 1, "{summary}");
    assert_eq!(generator_rounds(&run), [1, 2], "one record a round");
    let ckpt = |set: &str, file: &str| dir.path().join(set).join("checkpoints").join(file);
    let weights = |set: &str, round: u32| -> Vec<Vec<f32>> {
        let g = gentrack_flow::Generator::load(
            &ckpt(set, &format!("generator-v{round:06}.safetensors")),
            &gentrack_policy::candle_device(),
        )
        .unwrap();
        g.model
            .vars()
            .iter()
            .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
            .collect()
    };
    assert!(mid_update, "the kill came after round 1's update");
    assert_eq!(
        weights(&whole, 1),
        weights(&killed, 1),
        "round 1's generator, updated again after the kill"
    );
    // Contents, not bytes: safetensors writes its metadata map in any order.
    let rows = |p: &gentrack_genpool::GeneratedPool| -> Vec<Vec<f32>> {
        p.motions.iter().map(gentrack_genpool::rows).collect()
    };
    // Round 1's pool too (its scores are T_0's, the same in every run; round 2's judge is a
    // trained tracker, whose asynchronous training is not repeated exactly).
    let files = [
        "candidates-v000001.safetensors",
        "candidates-v000002.safetensors",
        "pool-v000001.safetensors",
    ];
    for file in files {
        let a = gentrack_genpool::GeneratedPool::load(&ckpt(&whole, file)).unwrap();
        for other in [&stopped, &killed] {
            let b = gentrack_genpool::GeneratedPool::load(&ckpt(other, file)).unwrap();
            assert_eq!(a.entries, b.entries, "{other}: {file}");
            assert_eq!(
                rows(&a),
                rows(&b),
                "{other}: {file}: the resumed run must sample the same motions"
            );
        }
    }
    assert_eq!(
        weights(&whole, 1),
        weights(&stopped, 1),
        "round 1's generator"
    );
}
