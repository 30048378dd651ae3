//! The rpath to the registry's libmujoco for this package's binaries, which link it when a build
//! turns `gentrack-engines/mujoco` on (see crates/sim/sim-mujoco/rpath.rs).

include!("../../sim/sim-mujoco/rpath.rs");

fn main() {
    emit_mujoco_rpath_when_configured();
}
