//! The monitor attaches to a set that is not running, sees nothing, and detaches.

use std::process::Command;

#[test]
fn it_attaches_to_an_idle_set_and_detaches_on_time() {
    let bin = env!("CARGO_BIN_EXE_gentrack-monitor");
    let set = format!("idle-{}", std::process::id());
    let out = Command::new(bin)
        .args(["--set", &set, "--seconds", "0.5", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let view: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(view["heartbeats"], 0, "{view}");
    assert!(view["attached_s"].as_f64().unwrap() >= 0.5, "{view}");
    let bad = Command::new(bin)
        .args(["--set", "Bad Name"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("Bad Name"));
}
