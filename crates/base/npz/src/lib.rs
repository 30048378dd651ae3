//! NumPy `.npy` and `.npz` reading and writing.
//!
//! GenTrack's motion clips, robot assets and exported datasets are exchanged
//! with Python tooling as NumPy archives, so this crate speaks the format
//! numpy itself writes (npy versions 1.0 to 3.0, little-endian, C order) and
//! writes files numpy reads back unchanged. Anything it cannot represent
//! faithfully (big-endian data, Fortran order, pickled objects, structured
//! dtypes) is refused with an error naming the file and the field rather
//! than guessed at.
//!
//! Why a crate of its own rather than `npyz` or `ndarray-npy` (both tried on 2026-12-21, npyz
//! 0.9.1 and ndarray-npy 0.9): neither reads a header whose shape has Python 2 longs
//! (`(2L,)`, as numpy under Python 2 wrote them; both fail in the shared `py_literal` parser),
//! neither writes numpy's bytes (npyz writes `(3, )`, ndarray-npy drops the trailing `, `, and
//! both omit the room numpy leaves for the first axis to grow), ndarray-npy reads no `<U`
//! strings, and the `.npz` feature of both pins `zip` 0.6 beside the workspace's `zip` 9. What
//! this crate keeps is the part they do not do as well; the zip container is the `zip` crate's.

mod array;
mod error;
mod npy;
mod npz;

pub use array::{Array, ArrayData, Dtype, element_count};
pub use error::NpzError;
pub use npy::{read_npy, read_npy_file, write_npy, write_npy_atomic};
pub use npz::{Npz, NpzWriter};
