use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use gentrack_proto::Role;

use gentrack_coordinator::{Coordinator, Exit, Supervisor};
use gentrack_node::{NodeError, SetConfig};

use crate::Threads;

/// The registry library, imported once for this test binary.
fn library() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let cache = gentrack_assets::AssetCache::locate().unwrap();
        let assets =
            gentrack_assets::Manifest::load(&gentrack_assets::manifest_path().unwrap()).unwrap();
        let mut library = gentrack_library::Library::open(dir.path()).unwrap();
        let prepared =
            gentrack_library::registry::prepare_registry(&cache, &assets, |_| {}).unwrap();
        library.commit(prepared).unwrap();
        dir
    })
    .path()
}

fn write_config(dir: &Path, set: &str, extra_tracker: &str) -> PathBuf {
    let path = dir.join("set.toml");
    let text = format!(
        r#"
[set]
name = "{set}"
run_dir = "{run}"
library = "{lib}"

[actors]
count = 2
robots = 2

[tracker]
budget_env_steps = 480
batch_env_steps = 96
{extra_tracker}

[evaluation]
every_versions = 2
"#,
        run = dir.join("run").display(),
        lib = library().display(),
    );
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_config_is_refused_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let good = write_config(dir.path(), "cfg", "");
    let config = SetConfig::load(&good).unwrap();
    // Absent, the recipe is SPEC.md's and the update path the device's.
    assert_eq!(
        config.tracker.ppo_config(),
        gentrack_ppo::PpoConfig::default()
    );
    assert_eq!(
        config.tracker.ppo_config_for(0.1),
        gentrack_ppo::PpoConfig::default(),
        "the rates stay the SPEC's unless refitting is asked for"
    );
    assert_eq!(
        config.tracker.net(),
        gentrack_policy::NetConfig {
            init_std: 0.3,
            ..gentrack_tracking::train::spec_net()
        }
    );
    let text = std::fs::read_to_string(&good).unwrap();
    let recipe = dir.path().join("recipe.toml");
    std::fs::write(
        &recipe,
        text.replace(
            "[tracker]",
            "[tracker]\nrecipe = \"cpu\"\nminibatches = 3\nhidden = [64, 32]\nupdate = \"candle\"\nrates_fitted_to_std = true",
        ),
    )
    .unwrap();
    let t = SetConfig::load(&recipe).unwrap().tracker;
    assert_eq!(
        (
            t.ppo_config().epochs,
            t.ppo_config().minibatches,
            t.net().hidden
        ),
        (gentrack_ppo::CPU_RECIPE_EPOCHS, 3, vec![64, 32])
    );
    assert_eq!(t.update, Some(gentrack_ppo::Backend::Candle));
    // A tracker of std 0.1 learns at a tenth of the rate, within a tenth of the bounds.
    let (spec, fitted) = (t.ppo_config(), t.ppo_config_for(0.1));
    assert!((fitted.learning_rate - 0.1 * spec.learning_rate).abs() < 1e-12);
    assert!((fitted.learning_rate_bounds.0 - 0.1 * spec.learning_rate_bounds.0).abs() < 1e-15);
    let cases = [
        (text.replace("robots = 2", "robots = 2\nrobts = 3"), "robts"),
        (text.replace("robots = 2", "robots = 0"), "actors.robots"),
        (
            text.replace("batch_env_steps = 96", "batch_env_steps = 10"),
            "tracker.batch_env_steps",
        ),
        (
            text.replace(
                "budget_env_steps = 480",
                "budget_env_steps = 480\ninit = \"/no/such.safetensors\"",
            ),
            "tracker.init",
        ),
        (
            text.replace("name = \"cfg\"", "name = \"Bad Name\""),
            "set.name",
        ),
        (
            text.replace("every_versions = 2", "every_versions = 2\nsplit = \"base\""),
            "evaluation.split",
        ),
        (
            text.replace("[tracker]", "[tracker]\npool = \"registry-heldout\""),
            "tracker.pool",
        ),
        (text.replace("count = 2", "count = 65"), "actors.count"),
        (
            text.replace("[tracker]", "[tracker]\nepochs = 0"),
            "tracker.epochs",
        ),
        (
            text.replace("[tracker]", "[tracker]\nminibatches = 97"),
            "tracker.minibatches",
        ),
        (
            text.replace("[tracker]", "[tracker]\nhidden = []"),
            "tracker.hidden",
        ),
        (
            text.replace("[tracker]", "[tracker]\nupdate = \"gpu\""),
            "update",
        ),
        (
            format!("{text}\n[bridge]\nlisten = \"udp/0.0.0.0:7447\"\n"),
            "bridge.listen",
        ),
        (
            format!("{text}\n[bridge]\nlisten = \"tcp/0.0.0.0:7447\"\nport = 1\n"),
            "port",
        ),
    ];
    for (k, (bad, key)) in cases.iter().enumerate() {
        let path = dir.path().join(format!("bad{k}.toml"));
        std::fs::write(&path, bad).unwrap();
        let err = SetConfig::load(&path).unwrap_err().to_string();
        assert!(
            err.contains(&format!("bad{k}.toml")) && err.contains(key),
            "{key}: {err}"
        );
    }

    // A pool of corpus motions, likewise, needs the loop's corpus.
    let path = dir.path().join("corpus-pool.toml");
    std::fs::write(
        &path,
        text.replace("[tracker]", "[tracker]\npool = \"base-corpus\""),
    )
    .unwrap();
    let err = SetConfig::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("tracker.pool")
            && err.contains("base-corpus")
            && err.contains("has no [loop]"),
        "{err}"
    );

    // A validation manifest by path: refused where the tracker trains on one of its references,
    // or where it names corpus motions and the set has no loop to read them from.
    let base = std::fs::read_to_string(deploy().join("../assets/splits/base.toml")).unwrap();
    let first_clip = base.split("[[clip]]").nth(1).unwrap();
    let held = std::fs::read_to_string(deploy().join("../assets/splits/registry-heldout.toml"))
        .unwrap()
        .replace("name = \"registry-heldout\"", "name = \"my-validation\"")
        .replace("role = \"test\"", "role = \"train\"");
    let manifests = [
        (
            "trained.toml",
            format!("{held}\n[[clip]]{first_clip}"),
            "which tracker.pool `base` trains on",
        ),
        (
            "motions.toml",
            format!(
                "name = \"m\"\nrole = \"train\"\n[[corpus]]\nid = \"procedural/0/000001\"\nframes = 9\nhash = \"{}\"\ncomposition = \"walk forward\"\n",
                "0".repeat(64)
            ),
            "has no [loop]",
        ),
    ];
    for (file, manifest, reason) in manifests {
        let path = dir.path().join(file);
        std::fs::write(&path, manifest).unwrap();
        let config = dir.path().join(format!("set-{file}"));
        let split = format!("every_versions = 2\nsplit = \"{}\"", path.display());
        std::fs::write(&config, text.replace("every_versions = 2", &split)).unwrap();
        let err = SetConfig::load(&config).unwrap_err().to_string();
        assert!(
            err.contains("evaluation.split") && err.contains(reason),
            "{file}: {err}"
        );
    }
    // A held-out manifest of a training role is the frozen validation's.
    let path = dir.path().join("validation.toml");
    std::fs::write(&path, &held).unwrap();
    let config = dir.path().join("set-validation.toml");
    let split = format!("every_versions = 2\nsplit = \"{}\"", path.display());
    std::fs::write(&config, text.replace("every_versions = 2", &split)).unwrap();
    let (split, cases) =
        gentrack_node::job::evaluation_references(&SetConfig::load(&config).unwrap()).unwrap();
    assert_eq!((split.name.as_str(), cases.len()), ("my-validation", 5));
}

/// Kills actor 1 once, as a dying process would, after the set has run a while: once the
/// learner has sealed its first tracker version (so actor 1 has streamed), whatever the machine's
/// speed (a fixed poll count let a fast run finish its budget first).
struct KillOnce {
    inner: Threads,
    store: gentrack_transport::CheckpointStore,
    killed: bool,
}

impl Supervisor for KillOnce {
    fn start(&mut self, role: Role, id: u32, incarnation: u32) -> Result<(), NodeError> {
        self.inner.start(role, id, incarnation)
    }
    fn exited(&mut self) -> Vec<(Role, u32, Exit)> {
        if !self.killed
            && self
                .store
                .versions(gentrack_proto::CheckpointKind::Tracker)
                .is_ok_and(|v| v.iter().any(|&v| v >= 1))
        {
            self.inner.kill(Role::Actor, 1);
            self.killed = true;
        }
        self.inner.exited()
    }
    fn stop_all(&mut self, grace: Duration) {
        self.inner.stop_all(grace)
    }
}

#[test]
fn an_in_process_set_trains_evaluates_and_restarts_a_dead_actor() {
    let dir = tempfile::tempdir().unwrap();
    let set = format!("inproc-{}", std::process::id());
    let config = SetConfig::load(&write_config(dir.path(), &set, "")).unwrap();
    let mut sup = KillOnce {
        inner: Threads::new(&config),
        store: gentrack_transport::CheckpointStore::new(&config.checkpoint_dir()).unwrap(),
        killed: false,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let mut coordinator = Coordinator::new(&config, 2).unwrap();
    let summary = coordinator.run(&mut sup, &stop).unwrap();
    assert_eq!(
        summary.stopped_by,
        Some(gentrack_records::StopReason::Budget),
        "{summary:?}"
    );
    assert!(summary.env_steps >= 480, "{summary:?}");
    assert_eq!(
        summary.tracker_versions,
        summary.env_steps / 96,
        "{summary:?}"
    );
    assert_eq!(summary.actor_restarts.get(&1), Some(&1), "{summary:?}");
    // Actor 1 started twice, everything else once.
    let starts = &sup.inner.starts;
    assert!(starts.contains(&(Role::Actor, 1, 1)), "{starts:?}");
    assert_eq!(
        starts
            .iter()
            .filter(|s| s.0 == Role::TrackerLearner)
            .count(),
        1
    );
    // Evaluations at versions 2 and 4, and the final version, each over the 5 held-out clips.
    let versions: Vec<u64> = summary
        .evaluations
        .iter()
        .map(|e| e.tracker_version)
        .collect();
    assert!(versions.starts_with(&[2, 4]), "{versions:?}");
    assert_eq!(*versions.last().unwrap(), summary.tracker_versions);
    for e in &summary.evaluations {
        assert_eq!((e.cases, e.cases_run), (5, 5), "{e:?}");
        // Every result carried its execution score: a barely trained tracker scores far from 0
        // (each term is bounded, so the mean is at most 1 + 2 + 2 + 1 + 2).
        let s = e.s_exec_mean;
        assert!(s > 0.0 && s <= 8.0, "{e:?}");
    }
    // What the learner received is what the actors collected, minus what died with actor 1.
    let received: u64 = summary.received_steps.values().sum();
    assert!(received >= summary.env_steps, "{summary:?}");
    // The run folder: sealed checkpoints, the metrics up to them, and the summary.
    let store = gentrack_transport::CheckpointStore::new(&config.checkpoint_dir()).unwrap();
    let latest = store
        .latest(gentrack_proto::CheckpointKind::Tracker)
        .unwrap()
        .unwrap();
    assert_eq!(latest.version, summary.tracker_versions);
    let metrics: Vec<gentrack_records::LearnerIteration> = gentrack_records::read_lines(
        &config
            .set
            .run_dir
            .join(gentrack_records::TRACKER_ITERATIONS),
    )
    .unwrap();
    assert_eq!(metrics.len() as u64, summary.tracker_versions);
    let written: gentrack_records::RunSummary =
        gentrack_records::read_json(&config.set.run_dir.join(gentrack_records::SUMMARY)).unwrap();
    assert_eq!(written.evaluations, summary.evaluations);
    // Once the coordinator closes, no node of the set is left.
    drop(coordinator);
    assert!(
        gentrack_transport::liveness::nodes(&config.set_name())
            .unwrap()
            .is_empty()
    );
}

fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../deploy")
}

#[test]
fn every_experiment_extends_the_loop_and_keeps_its_budgets() {
    let base = SetConfig::read_recorded(&deploy().join("loop.toml")).unwrap();
    let budgets = |c: &SetConfig| {
        let l = c.cotrain.as_ref().expect("a loop config");
        (
            (
                l.rounds,
                l.prompts_per_round,
                l.candidates,
                l.seconds.to_bits(),
            ),
            l.tracker_env_steps_per_round,
            (c.tracker.budget_env_steps, c.tracker.batch_env_steps),
            c.actors.robots,
        )
    };
    let mut names = std::collections::HashSet::new();
    let mut runs = std::collections::HashSet::new();
    let mut variants = std::collections::HashSet::new();
    let files: Vec<PathBuf> = std::fs::read_dir(deploy().join("experiments"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    assert!(files.len() >= 34, "every row in both branches: {files:?}");
    for f in &files {
        let c = SetConfig::read_recorded(f).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(budgets(&c), budgets(&base), "{}", f.display());
        assert!(
            names.insert(c.set.name.clone()),
            "{}: set name reused",
            f.display()
        );
        assert!(
            runs.insert(c.set.run_dir.clone()),
            "{}: run_dir reused",
            f.display()
        );
        let l = c.cotrain.as_ref().unwrap();
        // The branch (the tracker a row starts from) is part of the variant.
        let variant = serde_json::to_string(&(
            (&c.tracker.init, c.tracker.learning_rate.to_bits()),
            (l.updates, l.reward, l.judge, &l.judge_tracker),
            (
                l.objective,
                l.tracker_references,
                l.generated_pool,
                &l.generator,
                &l.grpo,
            ),
        ))
        .unwrap();
        assert!(
            variants.insert(variant),
            "{}: the same variant twice",
            f.display()
        );
    }
}

#[test]
fn an_experiment_that_changes_a_budget_or_names_an_unknown_key_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let base = deploy().join("loop.toml");
    for (extra, key) in [
        ("[loop]\nrounds = 4\n", "loop.rounds"),
        (
            "[tracker]\nbudget_env_steps = 1\n",
            "tracker.budget_env_steps",
        ),
        ("[actors]\nrobots = 9\n", "actors.robots"),
        ("[loop]\nroundz = 4\n", "roundz"),
    ] {
        let path = dir.path().join("x.toml");
        std::fs::write(&path, format!("extends = \"{}\"\n{extra}", base.display())).unwrap();
        let err = SetConfig::read_recorded(&path).unwrap_err().to_string();
        assert!(err.contains(key), "{key}: {err}");
        if key != "roundz" {
            assert!(
                err.contains("x.toml") && err.contains("keeps the budgets"),
                "{err}"
            );
        }
    }
    // The same value as the base is no change.
    let path = dir.path().join("same.toml");
    std::fs::write(
        &path,
        format!("extends = \"{}\"\n[loop]\nrounds = 3\n", base.display()),
    )
    .unwrap();
    assert_eq!(
        SetConfig::read_recorded(&path)
            .unwrap()
            .cotrain
            .unwrap()
            .rounds,
        3
    );
}

#[test]
fn a_loop_judge_is_checked_against_the_loop_it_judges() {
    let dir = tempfile::tempdir().unwrap();
    let base = deploy().join("loop.toml");
    for (extra, key, reason) in [
        (
            "judge = \"frozen\"\n",
            "loop.judge_tracker",
            "needs the frozen tracker",
        ),
        (
            "judge = \"frozen\"\njudge_tracker = \"/no/such.safetensors\"\n",
            "loop.judge_tracker",
            "does not exist",
        ),
        (
            "judge_tracker = \"/no/such.safetensors\"\n",
            "loop.judge_tracker",
            "only a judge = \"frozen\"",
        ),
        (
            "judge = \"current\"\nupdates = \"generator\"\n",
            "loop.judge",
            "does not train the tracker",
        ),
        ("objective = \"ppo\"\n", "objective", "unknown variant"),
        (
            "validation_tracker = \"/no/such.safetensors\"\n",
            "loop.validation_tracker",
            "does not exist",
        ),
    ] {
        let t0 = deploy().join("../assets/tracker/t0.safetensors");
        let path = dir.path().join("judge.toml");
        std::fs::write(
            &path,
            // The test runs in the crate's folder: T_0's path made absolute.
            format!(
                "extends = \"{}\"\n[tracker]\ninit = \"{t0}\"\n[evaluation]\nsplit = \"registry-heldout\"\n[loop]\n{executor}{extra}",
                base.display(),
                t0 = t0.display(),
                executor = if extra.contains("validation_tracker") {
                    String::new()
                } else {
                    format!("validation_tracker = \"{}\"\n", t0.display())
                },
            ),
        )
        .unwrap();
        let err = SetConfig::load(&path).unwrap_err().to_string();
        assert!(
            err.contains(key) && err.contains(reason) && err.contains("judge.toml"),
            "{extra}: {err}"
        );
    }
}
