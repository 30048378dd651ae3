//! The binary refuses a bad config before it starts anything, naming the file and the key.

use std::process::Command;

#[test]
fn a_bad_config_is_refused_naming_the_file_and_key() {
    let bin = env!("CARGO_BIN_EXE_gentrack-actor");
    let missing = Command::new(bin)
        .args(["--config", "/no/such/set.toml", "--id", "0"])
        .output()
        .unwrap();
    assert!(!missing.status.success());
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(err.contains("/no/such/set.toml"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let path = dir.path().join("set.toml");
    std::fs::write(
        &path,
        format!(
            "[set]\nname = \"x\"\nrun_dir = \"{}\"\n[actors]\nrobots = 2\nspeed = 3\n[tracker]\nbudget_env_steps = 100\n",
            run.display()
        ),
    )
    .unwrap();
    let out = Command::new(bin)
        .args(["--config", path.to_str().unwrap(), "--id", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("set.toml") && err.contains("speed"), "{err}");
    assert!(
        !run.exists(),
        "nothing may start before the config is checked"
    );
}
