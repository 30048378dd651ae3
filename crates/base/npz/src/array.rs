//! In-memory n-dimensional arrays as read from or written to `.npy` members.
//!
//! Arrays are kept as a flat C-order buffer plus a shape; the element type is
//! one of the handful of dtypes GenTrack's data actually uses, so callers can
//! match on [`ArrayData`] instead of going through a generic byte view.

use std::fmt;

/// Element type of an [`Array`], mirroring the numpy dtypes this crate supports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dtype {
    /// `<f8`
    F64,
    /// `<f4`
    F32,
    /// `<i8`
    I64,
    /// `<i4`
    I32,
    /// `|u1`
    U8,
    /// `|b1`
    Bool,
    /// `<U{n}`: fixed-width unicode, stored as UTF-32LE code units.
    Str,
}

impl Dtype {
    /// Bytes per element; `None` for [`Dtype::Str`], whose width depends on the data.
    pub fn item_size(self) -> Option<usize> {
        match self {
            Dtype::F64 | Dtype::I64 => Some(8),
            Dtype::F32 | Dtype::I32 => Some(4),
            Dtype::U8 | Dtype::Bool => Some(1),
            Dtype::Str => None,
        }
    }

    /// Whether [`Array::to_f64`] converts arrays of this type.
    pub fn is_numeric(self) -> bool {
        !matches!(self, Dtype::Str | Dtype::Bool)
    }
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // numpy's own names, so messages read the same as in Python.
        f.write_str(match self {
            Dtype::F64 => "float64",
            Dtype::F32 => "float32",
            Dtype::I64 => "int64",
            Dtype::I32 => "int32",
            Dtype::U8 => "uint8",
            Dtype::Bool => "bool",
            Dtype::Str => "str",
        })
    }
}

/// Flat C-order element buffer of an [`Array`].
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    F64(Vec<f64>),
    F32(Vec<f32>),
    I64(Vec<i64>),
    I32(Vec<i32>),
    U8(Vec<u8>),
    Bool(Vec<bool>),
    Str(Vec<String>),
}

impl ArrayData {
    pub fn dtype(&self) -> Dtype {
        match self {
            ArrayData::F64(_) => Dtype::F64,
            ArrayData::F32(_) => Dtype::F32,
            ArrayData::I64(_) => Dtype::I64,
            ArrayData::I32(_) => Dtype::I32,
            ArrayData::U8(_) => Dtype::U8,
            ArrayData::Bool(_) => Dtype::Bool,
            ArrayData::Str(_) => Dtype::Str,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            ArrayData::F64(v) => v.len(),
            ArrayData::F32(v) => v.len(),
            ArrayData::I64(v) => v.len(),
            ArrayData::I32(v) => v.len(),
            ArrayData::U8(v) => v.len(),
            ArrayData::Bool(v) => v.len(),
            ArrayData::Str(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Number of elements a shape holds, or `None` if the product overflows.
///
/// The empty shape is a 0-d scalar and holds one element.
pub fn element_count(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

/// An n-dimensional array: shape plus flat C-order data.
///
/// The fields are public for convenient construction and destructuring; the
/// writer checks that `shape` and `data` agree before anything is written.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: ArrayData,
}

impl Array {
    /// An array, or `None` when `shape` does not hold exactly `data.len()` elements.
    pub fn new(shape: Vec<usize>, data: ArrayData) -> Option<Array> {
        (element_count(&shape) == Some(data.len())).then_some(Array { shape, data })
    }

    pub fn dtype(&self) -> Dtype {
        self.data.dtype()
    }

    /// Number of elements (not the length of the first axis).
    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    pub fn ndim(&self) -> usize {
        self.shape.len()
    }

    /// The elements widened to `f64`; `None` for string and bool arrays.
    ///
    /// 64-bit integers beyond 2^53 lose precision, which is acceptable for the
    /// counts and frame rates stored as ints in GenTrack's data.
    pub fn to_f64(&self) -> Option<Vec<f64>> {
        match &self.data {
            ArrayData::F64(v) => Some(v.clone()),
            ArrayData::F32(v) => Some(v.iter().map(|&x| f64::from(x)).collect()),
            ArrayData::I64(v) => Some(v.iter().map(|&x| x as f64).collect()),
            ArrayData::I32(v) => Some(v.iter().map(|&x| f64::from(x)).collect()),
            ArrayData::U8(v) => Some(v.iter().map(|&x| f64::from(x)).collect()),
            ArrayData::Bool(_) | ArrayData::Str(_) => None,
        }
    }

    /// The elements as `i64` for integer arrays (bools count as 0/1); `None` otherwise.
    pub fn to_i64(&self) -> Option<Vec<i64>> {
        match &self.data {
            ArrayData::I64(v) => Some(v.clone()),
            ArrayData::I32(v) => Some(v.iter().map(|&x| i64::from(x)).collect()),
            ArrayData::U8(v) => Some(v.iter().map(|&x| i64::from(x)).collect()),
            ArrayData::Bool(v) => Some(v.iter().map(|&x| i64::from(x)).collect()),
            _ => None,
        }
    }

    /// The numpy `descr` this array is written with, e.g. `<f8` or `<U7`.
    ///
    /// String width is the longest string in code points, at least 1 as numpy
    /// itself never writes `<U0` for `np.array([''])`.
    pub fn descr(&self) -> String {
        match &self.data {
            ArrayData::F64(_) => "<f8".into(),
            ArrayData::F32(_) => "<f4".into(),
            ArrayData::I64(_) => "<i8".into(),
            ArrayData::I32(_) => "<i4".into(),
            ArrayData::U8(_) => "|u1".into(),
            ArrayData::Bool(_) => "|b1".into(),
            ArrayData::Str(v) => format!("<U{}", str_width(v)),
        }
    }

    pub fn as_f64(&self) -> Option<&[f64]> {
        match &self.data {
            ArrayData::F64(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_f32(&self) -> Option<&[f32]> {
        match &self.data {
            ArrayData::F32(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_i64(&self) -> Option<&[i64]> {
        match &self.data {
            ArrayData::I64(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_i32(&self) -> Option<&[i32]> {
        match &self.data {
            ArrayData::I32(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_u8(&self) -> Option<&[u8]> {
        match &self.data {
            ArrayData::U8(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_bool(&self) -> Option<&[bool]> {
        match &self.data {
            ArrayData::Bool(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_strings(&self) -> Option<&[String]> {
        match &self.data {
            ArrayData::Str(v) => Some(v),
            _ => None,
        }
    }
}

/// Width in code points of a `<U{n}` column holding `strings`.
pub(crate) fn str_width(strings: &[String]) -> usize {
    strings
        .iter()
        .map(|s| s.chars().count())
        .max()
        .unwrap_or(0)
        .max(1)
}

/// A shape in Python tuple notation, `()`, `(3,)` or `(2, 3)`, as numpy prints it.
pub(crate) fn shape_repr(shape: &[usize]) -> String {
    tuple_repr(shape.iter().map(ToString::to_string))
}

pub(crate) fn tuple_repr(items: impl Iterator<Item = String>) -> String {
    let items: Vec<String> = items.collect();
    match items.len() {
        1 => format!("({},)", items[0]),
        _ => format!("({})", items.join(", ")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn element_count_treats_empty_shape_as_scalar() {
        assert_eq!(element_count(&[]), Some(1));
        assert_eq!(element_count(&[0, 29]), Some(0));
        assert_eq!(element_count(&[2, 3, 4]), Some(24));
        assert_eq!(element_count(&[usize::MAX, 2]), None);
    }

    #[test]
    fn new_checks_element_count() {
        assert!(Array::new(vec![2, 2], ArrayData::F64(vec![0.0; 4])).is_some());
        assert!(Array::new(vec![2, 2], ArrayData::F64(vec![0.0; 3])).is_none());
        assert!(Array::new(vec![], ArrayData::I64(vec![7])).is_some());
    }

    #[test]
    fn to_f64_widens_numbers_and_refuses_text_and_bool() {
        let a = Array::new(vec![3], ArrayData::I32(vec![1, -2, 3])).unwrap();
        assert_eq!(a.to_f64(), Some(vec![1.0, -2.0, 3.0]));
        let a = Array::new(vec![1], ArrayData::F32(vec![0.5])).unwrap();
        assert_eq!(a.to_f64(), Some(vec![0.5]));
        let a = Array::new(vec![1], ArrayData::U8(vec![255])).unwrap();
        assert_eq!(a.to_f64(), Some(vec![255.0]));
        let a = Array::new(vec![1], ArrayData::Bool(vec![true])).unwrap();
        assert_eq!(a.to_f64(), None);
        let a = Array::new(vec![1], ArrayData::Str(vec!["x".into()])).unwrap();
        assert_eq!(a.to_f64(), None);
    }

    #[test]
    fn descr_and_shape_repr_match_numpy_spelling() {
        let a = Array::new(vec![2], ArrayData::Str(vec!["ab".into(), "héllo".into()])).unwrap();
        assert_eq!(a.descr(), "<U5");
        let empty = Array::new(vec![0], ArrayData::Str(vec![])).unwrap();
        assert_eq!(empty.descr(), "<U1");
        assert_eq!(shape_repr(&[]), "()");
        assert_eq!(shape_repr(&[3]), "(3,)");
        assert_eq!(shape_repr(&[3, 4]), "(3, 4)");
    }
}
