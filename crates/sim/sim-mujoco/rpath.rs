// Run-time linking of the `mujoco` feature, shared by the build scripts of every package whose
// binaries (tests included) link libmujoco: mujoco-rs links them against
// `$MUJOCO_DYNAMIC_LINK_DIR/libmujoco.so` (set by .cargo/config.toml to the registry wheel that
// set-up unpacks), but the loader would only look in the system folders at run time. Cargo applies a
// build script's link arguments only to its own package's binaries, so each such package includes
// this file from its build.rs.

/// Emits the rpath to `$MUJOCO_DYNAMIC_LINK_DIR` when the package's `mujoco` feature is on.
#[allow(dead_code)]
fn emit_mujoco_rpath() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        // Without the feature nothing links MuJoCo, so the folder need not exist.
        return;
    }
    // Unset means mujoco-rs found MuJoCo through pkg-config, which the loader finds by itself.
    if let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.to_string_lossy());
    }
}

/// For packages without a `mujoco` feature of their own whose binaries link libmujoco when another
/// package of the same build turns `gentrack-engines/mujoco` on (the service set's crates under
/// `--features gentrack/mujoco`): a build script cannot see a dependency's features, so the rpath
/// is emitted whenever the folder is configured; without MuJoCo linked it is never searched.
#[allow(dead_code)]
fn emit_mujoco_rpath_when_configured() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.to_string_lossy());
    }
}
