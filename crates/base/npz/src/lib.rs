//! NumPy `.npy` and `.npz` reading and writing.
//!
//! GenTrack's motion clips, robot assets and exported datasets are exchanged
//! with Python tooling as NumPy archives, so this crate speaks the format
//! numpy itself writes (npy versions 1.0 to 3.0, little-endian, C order) and
//! writes files numpy reads back unchanged. Anything it cannot represent
//! faithfully (big-endian data, Fortran order, pickled objects, structured
//! dtypes) is refused with an error naming the file and the field rather
//! than guessed at.

mod array;
mod error;
mod npy;
mod npz;

pub use array::{Array, ArrayData, Dtype, element_count};
pub use error::NpzError;
pub use npy::{read_npy, read_npy_file, write_npy, write_npy_atomic};
pub use npz::{Npz, NpzWriter};
