//! The rpath to the registry's libmujoco for this crate's test binaries (see rpath.rs).

include!("rpath.rs");

fn main() {
    emit_mujoco_rpath();
}
