//! The rpath to the registry's libmujoco for this crate's test binaries (see
//! crates/sim/sim-mujoco/rpath.rs).

include!("../sim-mujoco/rpath.rs");

fn main() {
    emit_mujoco_rpath();
}
