//! The binary refuses what it cannot be before it opens anything: a missing config, a config
//! with no `[bridge]` to be a hub on (and no `--connect`), a hub endpoint of another transport.

use std::process::Command;

#[test]
fn a_bridge_without_a_place_on_the_link_is_refused() {
    let bin = env!("CARGO_BIN_EXE_gentrack-bridge");
    let missing = Command::new(bin)
        .args(["--config", "/no/such/set.toml"])
        .output()
        .unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/no/such/set.toml"));
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let path = dir.path().join("set.toml");
    std::fs::write(
        &path,
        format!(
            "[set]\nname = \"x\"\nrun_dir = \"{}\"\n[actors]\nrobots = 2\n[tracker]\nbudget_env_steps = 100\nbatch_env_steps = 48\n",
            run.display()
        ),
    )
    .unwrap();
    let hubless = Command::new(bin)
        .args(["--config", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!hubless.status.success());
    let err = String::from_utf8_lossy(&hubless.stderr);
    assert!(
        err.contains("[bridge] listen") && err.contains("--connect"),
        "{err}"
    );
    let foreign = Command::new(bin)
        .args(["--config", path.to_str().unwrap(), "--connect", "quic/h:1"])
        .output()
        .unwrap();
    assert!(!foreign.status.success());
    let err = String::from_utf8_lossy(&foreign.stderr);
    assert!(
        err.contains("quic/h:1") && err.contains("tcp/<host>:<port>"),
        "{err}"
    );
    assert!(
        !run.exists(),
        "nothing may start before the arguments are checked"
    );
}
