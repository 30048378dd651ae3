//! A set on two hosts: the hub (coordinator, tracker-learner, one actor, the hub bridge) and a
//! spoke (`gentrack join`: a bridge and one actor) joined only by zenoh over TCP. Between two
//! network namespaces with private shared memory (`deploy/two-hosts.sh`) where this machine
//! allows user namespaces, else on the loopback with the spoke's set under another name. Either
//! way the remote actor's transitions train the learner, it loads checkpoints copied to its own
//! folder, it runs evaluation jobs, and both sides end cleanly.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::cli::registry_library;

fn config(path: &Path, set: &str, run: &Path, library: &Path, listen: Option<&str>) -> PathBuf {
    let bridge = listen.map_or(String::new(), |l| format!("\n[bridge]\nlisten = \"{l}\"\n"));
    std::fs::write(
        path,
        format!(
            r#"[set]
name = "{set}"
run_dir = "{run}"
library = "{lib}"

[actors]
count = 1
robots = 2

[tracker]
budget_env_steps = 1920
batch_env_steps = 96
max_policy_lag = 2

[evaluation]
every_versions = 0
{bridge}"#,
            run = run.display(),
            lib = library.display()
        ),
    )
    .unwrap();
    path.to_owned()
}

/// `GENTRACK_TEST_LOOPBACK=1` takes the loopback path even where namespaces work.
fn namespaces_available() -> bool {
    if std::env::var_os("GENTRACK_TEST_LOOPBACK").is_some() {
        return false;
    }
    Command::new("unshare")
        .args(["--user", "--map-root-user", "--net", "--mount", "true"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn actors_on_another_host_join_through_zenoh() {
    let (dir, library) = registry_library();
    let set = format!("hosts-{}", std::process::id());
    let (hub_run, spoke_run) = (dir.path().join("hub"), dir.path().join("spoke"));
    std::fs::create_dir_all(&spoke_run).unwrap();
    let gentrack = env!("CARGO_BIN_EXE_gentrack");
    let (hub_out, join_json) = if namespaces_available() {
        eprintln!("two network namespaces (deploy/two-hosts.sh)");
        let hub = config(
            &dir.path().join("hub.toml"),
            &set,
            &hub_run,
            &library,
            Some("tcp/10.77.0.1:7447"),
        );
        let spoke = config(
            &dir.path().join("spoke.toml"),
            &set,
            &spoke_run,
            &library,
            None,
        );
        let out = Command::new("bash")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/two-hosts.sh"))
            .args(["--hub-config", hub.to_str().unwrap()])
            .args(["--spoke-config", spoke.to_str().unwrap()])
            .env("GENTRACK", gentrack)
            .output()
            .unwrap();
        let join = std::fs::read_to_string(spoke_run.join("join.json")).unwrap_or_default();
        (out, join)
    } else {
        eprintln!("no user namespaces here: loopback, the spoke's set named apart");
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let hub = config(
            &dir.path().join("hub.toml"),
            &set,
            &hub_run,
            &library,
            Some(&endpoint),
        );
        let spoke_set = format!("{set}-b");
        let spoke = config(
            &dir.path().join("spoke.toml"),
            &spoke_set,
            &spoke_run,
            &library,
            None,
        );
        let joiner = Command::new(gentrack)
            .args(["join", "--config", spoke.to_str().unwrap()])
            .args(["--hub", &endpoint, "--first-id", "1", "--actors", "1"])
            .args(["--link-set", &set, "--json"])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let out = Command::new(gentrack)
            .args(["launch", "--config", hub.to_str().unwrap(), "--actors", "1"])
            .arg("--json")
            .output()
            .unwrap();
        let join = joiner.wait_with_output().unwrap();
        assert!(join.status.success(), "gentrack join failed");
        let names = [set.clone(), spoke_set];
        for name in names {
            let n = gentrack_proto::SetName::new(&name).unwrap();
            assert!(
                gentrack_transport::liveness::nodes(&n).unwrap().is_empty(),
                "set {name} left nodes in shared memory"
            );
        }
        (out, String::from_utf8(join.stdout).unwrap())
    };
    assert!(
        hub_out.status.success(),
        "{}",
        String::from_utf8_lossy(&hub_out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&hub_out.stdout).unwrap();
    assert_eq!(summary["stopped_by"], "budget", "{summary}");
    assert_eq!(
        summary["remote_actors"],
        serde_json::json!([1]),
        "{summary}"
    );
    // The learner trained on what the remote actor collected.
    assert!(
        summary["received_steps"]["1"].as_u64().unwrap() > 0,
        "{summary}"
    );
    assert!(
        summary["received_steps"]["0"].as_u64().unwrap() > 0,
        "{summary}"
    );
    // The final evaluation's jobs went to both hosts' actors, and all came back.
    let eval = &summary["evaluations"][0];
    assert_eq!(eval["cases_run"], eval["cases"], "{summary}");
    let by_actor: Vec<u64> = eval["by_actor"]
        .as_object()
        .unwrap()
        .values()
        .map(|a| a.as_u64().unwrap())
        .collect();
    assert!(by_actor.contains(&0) && by_actor.contains(&1), "{summary}");
    // The spoke ran from its own copies of the checkpoints, sealed in its own folder.
    let copies: Vec<_> = std::fs::read_dir(spoke_run.join("checkpoints"))
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        copies.iter().any(|n| n.ends_with(".safetensors.sha256")),
        "{copies:?}"
    );
    let last = crate::cli::last_json_line(&spoke_run.join("logs/actor-1.log"));
    assert!(
        last["policy_versions_loaded"].as_u64().unwrap() >= 2,
        "{last}"
    );
    assert_eq!(last["refused_checkpoints"], 0, "{last}");
    assert!(last["jobs"].as_u64().unwrap() > 0, "{last}");
    let join: serde_json::Value = serde_json::from_str(join_json.trim()).unwrap();
    assert_eq!(join["stopped_by"], "set shutdown", "{join}");
}

#[test]
fn join_refuses_a_bad_hub_or_ids_before_starting_anything() {
    let (dir, library) = registry_library();
    let run = dir.path().join("run");
    let path = config(
        &dir.path().join("spoke.toml"),
        "refused",
        &run,
        &library,
        None,
    );
    let gentrack = env!("CARGO_BIN_EXE_gentrack");
    for (args, says) in [
        (
            ["--hub", "udp/10.0.0.1:7447", "--first-id", "1"],
            "udp/10.0.0.1:7447",
        ),
        (
            ["--hub", "tcp/10.0.0.1:7447", "--first-id", "64"],
            "actors 64..65",
        ),
    ] {
        let out = Command::new(gentrack)
            .args(["join", "--config", path.to_str().unwrap(), "--actors", "1"])
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{err}");
    }
    assert!(
        !run.exists(),
        "nothing may start before the arguments are checked"
    );
}
