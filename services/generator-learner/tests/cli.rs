//! The binary refuses a config it cannot serve before it starts anything.

use std::process::Command;

#[test]
fn a_config_without_a_loop_is_refused() {
    let bin = env!("CARGO_BIN_EXE_gentrack-generator-learner");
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
    let out = Command::new(bin)
        .args(["--config", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("set.toml") && err.contains("[loop]"), "{err}");
    assert!(
        !run.exists(),
        "nothing may start before the config is checked"
    );
}
