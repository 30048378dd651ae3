//! The service set as real processes: `gentrack launch` with two actors trains a tracker from a
//! config; a monitor attaches and detaches; an actor killed with SIGKILL mid-run is cleaned up,
//! restarted and its jobs reassigned; the tracker-learner killed the same way resumes from its
//! last sealed checkpoint; and the run leaves no node in shared memory. The coordinator killed
//! the same way takes the set with it: every node stops by itself, nothing sealed is lost, and a
//! second launch of the config resumes the run.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::cli::{gentrack, registry_library};

/// Reads a child's pipe to its end as the child runs: a full pipe would block the child's
/// writes and stall the set.
fn read_in_background(
    mut pipe: impl std::io::Read + Send + 'static,
) -> std::thread::JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut text = Vec::new();
        pipe.read_to_end(&mut text).unwrap();
        text
    })
}

/// The environment steps of one tracker version.
const BATCH_ENV_STEPS: u64 = 96;

/// The budget of the sets that run to their end (30 versions).
const BUDGET_ENV_STEPS: u64 = 30 * BATCH_ENV_STEPS;

/// A tracker-only set of two actors training for `budget` environment steps, evaluated six times.
fn config(dir: &Path, library: &Path, set: &str, budget: u64) -> std::path::PathBuf {
    let path = dir.join("set.toml");
    std::fs::write(
        &path,
        format!(
            r#"[set]
name = "{set}"
run_dir = "{run}"
library = "{lib}"

[actors]
count = 2
robots = 2

[tracker]
budget_env_steps = {budget}
batch_env_steps = {BATCH_ENV_STEPS}
on_learner_exit = "resume"

[evaluation]
every_versions = {every}
"#,
            every = budget / BATCH_ENV_STEPS / 6,
            run = dir.join("run").display(),
            lib = library.display()
        ),
    )
    .unwrap();
    path
}

fn monitor(set: &str, seconds: f64) -> serde_json::Value {
    let out = gentrack(
        &[
            "monitor",
            "--set",
            set,
            "--seconds",
            &seconds.to_string(),
            "--json",
        ],
        None,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn kill9(pid: u64) {
    let status = Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap();
    assert!(status.success(), "kill -9 {pid}");
}

#[test]
fn launch_trains_with_two_actors_and_survives_killed_processes() {
    let (dir, library) = registry_library();
    let set = format!("it-{}", std::process::id());
    // Long enough that the set is still training after the monitor's window and the kills, however
    // fast the machine (the kills come at version 3 and 6 s later).
    let budget = 4 * BUDGET_ENV_STEPS;
    let path = config(dir.path(), &library, &set, budget);
    let run = dir.path().join("run");
    let mut set_process = Command::new(env!("CARGO_BIN_EXE_gentrack"))
        .args(["launch", "--config", path.to_str().unwrap(), "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = read_in_background(set_process.stdout.take().unwrap());
    let mut stderr = Some(read_in_background(set_process.stderr.take().unwrap()));
    // The set ended before its budget: what it said, as the failure.
    let mut ended = |set: &mut std::process::Child, when: &str| {
        if let Some(status) = set.try_wait().unwrap() {
            let said = stderr.take().map(|t| t.join().unwrap()).unwrap_or_default();
            panic!(
                "the set ended {when} ({status}): {}",
                String::from_utf8_lossy(&said)
            );
        }
    };
    // A watchdog: the set must finish; a hung set fails the test instead of hanging CI.
    let started = Instant::now();
    let deadline = Duration::from_secs(900);
    let metrics = run.join("tracker.metrics.jsonl");
    let versions = || std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count());
    while versions() < 3 {
        assert!(
            started.elapsed() < deadline,
            "no tracker version 3 in {deadline:?}"
        );
        ended(&mut set_process, "early");
        std::thread::sleep(Duration::from_millis(200));
    }
    // The monitor attaches to the running set, sees every node, and detaches. It hears a node
    // by its heartbeats, which the learner sends between updates: on a loaded 2-core machine (the
    // loop test runs beside this one) an update with its sealed checkpoint can take seconds.
    let view = monitor(&set, 6.0);
    let nodes = view["nodes"].as_object().unwrap();
    for name in ["coordinator-0", "tracker-learner-0", "actor-0", "actor-1"] {
        assert!(nodes.contains_key(name), "{name} missing from {view}");
    }
    assert!(
        view["learner"]["policy_version"].as_u64().unwrap() >= 3,
        "{view}"
    );
    // A tracker-only set's progress is its budget of environment steps.
    assert_eq!(view["progress"]["rounds"], 0, "{view}");
    assert_eq!(view["progress"]["total"], budget, "{view}");
    assert_eq!(view["progress"]["unit"], "env steps", "{view}");
    assert!(view["learner_history"].as_array().is_some(), "{view}");
    // SIGKILL actor 1 mid-rollout, then the learner.
    kill9(nodes["actor-1"]["pid"].as_u64().unwrap());
    let before = versions();
    while versions() < before + 2 {
        assert!(
            started.elapsed() < deadline,
            "training stopped after the actor kill"
        );
        ended(&mut set_process, "after the actor kill");
        std::thread::sleep(Duration::from_millis(200));
    }
    kill9(nodes["tracker-learner-0"]["pid"].as_u64().unwrap());
    let status = set_process.wait().unwrap();
    let stdout = stdout.join().unwrap();
    let stderr = stderr.take().unwrap().join().unwrap();
    assert!(
        started.elapsed() < deadline,
        "the set took longer than {deadline:?}"
    );
    assert!(status.success(), "{}", String::from_utf8_lossy(&stderr));
    let summary: serde_json::Value = serde_json::from_slice(&stdout).unwrap();
    assert_eq!(summary["stopped_by"], "budget", "{summary}");
    assert!(
        summary["env_steps"].as_u64().unwrap() >= budget,
        "{summary}"
    );
    assert_eq!(summary["actor_restarts"]["1"], 1, "{summary}");
    assert_eq!(summary["learner_restarts"], 1, "{summary}");
    assert!(
        summary["dead_nodes_cleaned"].as_u64().unwrap() >= 2,
        "{summary}"
    );
    // Evaluations: six, the last the final one, all five cases each.
    let evals = summary["evaluations"].as_array().unwrap();
    assert!(evals.len() >= 3, "{summary}");
    for e in evals {
        assert_eq!(e["cases_run"], 5, "{e}");
    }
    // Every actor loaded checkpoints as they were announced (their last log line is their summary).
    for id in 0..2 {
        let last = crate::cli::last_json_line(&run.join(format!("logs/actor-{id}.log")));
        assert!(
            last["policy_versions_loaded"].as_u64().unwrap() >= 2,
            "actor {id}: {last}"
        );
        assert_eq!(last["refused_checkpoints"], 0, "actor {id}: {last}");
    }
    // The learner's metrics are one record per version, in order, across its restart.
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&metrics)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for (k, r) in lines.iter().enumerate() {
        assert_eq!(r["policy_version"], k as u64 + 1, "{r}");
    }
    // Nothing of the set is left in shared memory.
    let set_name = gentrack_proto::SetName::new(&set).unwrap();
    assert!(
        gentrack_transport::liveness::nodes(&set_name)
            .unwrap()
            .is_empty()
    );
}

#[test]
fn a_killed_coordinator_takes_its_nodes_with_it_and_the_run_resumes() {
    let (dir, library) = registry_library();
    let set = format!("headless-{}", std::process::id());
    let path = config(dir.path(), &library, &set, BUDGET_ENV_STEPS);
    let run = dir.path().join("run");
    let metrics = run.join(gentrack_records::TRACKER_ITERATIONS);
    let versions = || std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count());
    let mut coordinator = Command::new(env!("CARGO_BIN_EXE_gentrack"))
        .args(["launch", "--config", path.to_str().unwrap(), "--json"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    let deadline = Duration::from_secs(600);
    while versions() < 3 {
        assert!(started.elapsed() < deadline, "no tracker version 3");
        assert!(
            coordinator.try_wait().unwrap().is_none(),
            "the set ended early"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    // `launch` became the coordinator (exec): this is its SIGKILL, mid-run.
    kill9(u64::from(coordinator.id()));
    coordinator.wait().unwrap();
    let killed = Instant::now();
    let set_name = gentrack_proto::SetName::new(&set).unwrap();
    let running = || {
        let nodes = gentrack_transport::liveness::nodes(&set_name).unwrap();
        let services = gentrack_transport::liveness::services(&set_name).unwrap();
        (nodes, services)
    };
    // Every node notices (a watchdog, not a timing claim: a learner mid-update finishes it).
    loop {
        let (nodes, services) = running();
        if nodes.is_empty() && services.is_empty() {
            break;
        }
        assert!(
            killed.elapsed() < Duration::from_secs(120),
            "left behind: {nodes:?} {services:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    for log in ["actor-0", "actor-1", "tracker-learner-0"] {
        let text = std::fs::read_to_string(run.join(format!("logs/{log}.log"))).unwrap();
        assert!(text.contains("the coordinator is gone"), "{log}: {text}");
    }
    // Nothing sealed is lost: every sealed version verifies, and the learner's records stop at
    // its newest.
    let store = gentrack_transport::CheckpointStore::new(&run.join("checkpoints")).unwrap();
    let tracker = gentrack_proto::CheckpointKind::Tracker;
    let sealed = store.versions(tracker).unwrap();
    for v in &sealed {
        let c = store.sealed(tracker, *v).unwrap();
        gentrack_transport::checkpoint::verified_bytes(&c).unwrap();
    }
    let records: Vec<gentrack_records::LearnerIteration> =
        gentrack_records::read_lines(&metrics).unwrap();
    let newest = records.last().unwrap().policy_version;
    assert!(
        newest >= 3 && sealed.contains(&newest),
        "{sealed:?} v{newest}"
    );
    // Nothing to adopt or clean up, and the same config resumes from the newest version.
    let check = crate::cli::json(
        &["launch", "--check", "--config", path.to_str().unwrap()],
        None,
    );
    assert_eq!(check["dead_nodes_cleaned"], 0, "{check}");
    let summary = crate::cli::json(
        &["launch", "--config", path.to_str().unwrap(), "--json"],
        None,
    );
    assert_eq!(summary["stopped_by"], "budget", "{summary}");
    let records: Vec<gentrack_records::LearnerIteration> =
        gentrack_records::read_lines(&metrics).unwrap();
    for (k, r) in records.iter().enumerate() {
        assert_eq!(
            r.policy_version,
            k as u64 + 1,
            "one record a version: {r:?}"
        );
    }
    assert!(records.last().unwrap().total_env_steps >= BUDGET_ENV_STEPS);
}

#[test]
fn launch_refuses_a_bad_config_before_starting_anything() {
    let (dir, library) = registry_library();
    let path = config(dir.path(), &library, "refused", BUDGET_ENV_STEPS);
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, text.replace("robots = 2", "robots = 2\nrobts = 2")).unwrap();
    let out = gentrack(&["launch", "--config", path.to_str().unwrap()], None);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("set.toml") && err.contains("robts"), "{err}");
    assert!(!dir.path().join("run").exists());
}

#[test]
fn bench_services_reports_its_ratios() {
    let (dir, library) = registry_library();
    let out = dir.path().join("services");
    let report = crate::cli::json(
        &[
            "bench",
            "services",
            "--actors",
            "1",
            "--robots",
            "2",
            "--updates",
            "2",
            "--seconds",
            "0.3",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ],
        Some(&library),
    );
    let row = &report["scaling"][0];
    assert_eq!(row["actors"], 1, "{report}");
    for key in [
        "physics_only_steps_per_s",
        "single_process_steps_per_s",
        "distributed_steps_per_s",
    ] {
        assert!(row[key].as_f64().unwrap() > 0.0, "{key}: {report}");
    }
    assert!(row["ratio"].as_f64().unwrap().is_finite(), "{report}");
    assert!(
        report["weight_broadcast_ms"].as_f64().unwrap() > 0.0,
        "{report}"
    );
    let t = &report["transport"];
    assert!(
        t["iceoryx2_batches_per_s"].as_f64().unwrap() > 0.0,
        "{report}"
    );
    assert!(
        t["unix_socket_batches_per_s"].as_f64().unwrap() > 0.0,
        "{report}"
    );
    for ext in ["md", "json", "png"] {
        assert!(out.with_extension(ext).is_file(), "{ext}");
    }
}
