//! The rpath to the registry's libmujoco for the `gentrack` binary and its tests (see
//! crates/sim/sim-mujoco/rpath.rs).

include!("crates/sim/sim-mujoco/rpath.rs");

fn main() {
    emit_mujoco_rpath();
}
