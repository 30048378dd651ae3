//! Run-time linking of the `mujoco` feature: the binary links `$MUJOCO_DYNAMIC_LINK_DIR/libmujoco.so`
//! (set by .cargo/config.toml to the registry wheel set-up unpacks), and the rpath lets it start
//! without LD_LIBRARY_PATH. Cargo applies a build script's link arguments only to its own package's
//! binaries, so this repeats what crates/sim-mujoco/build.rs does for that crate's tests.

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        return;
    }
    if let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.to_string_lossy());
    }
}
