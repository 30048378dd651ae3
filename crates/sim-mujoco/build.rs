//! Run-time linking for the `mujoco` feature: mujoco-rs links test and example binaries against
//! `$MUJOCO_DYNAMIC_LINK_DIR/libmujoco.so`, but the loader would only look in the system folders
//! for it at run time. An rpath to the same folder lets `cargo test` and `cargo bench` binaries of
//! this crate start without LD_LIBRARY_PATH. (Cargo applies link arguments of a build script only
//! to the binaries of its own package: a binary elsewhere that links this engine needs the same
//! line in its own build script, or LD_LIBRARY_PATH.)

use std::env;

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        // Without the feature nothing links MuJoCo, so the folder need not exist.
        return;
    }
    // Unset means mujoco-rs found MuJoCo through pkg-config, which the loader finds by itself.
    if let Some(dir) = env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
        let dir = dir.to_string_lossy();
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
