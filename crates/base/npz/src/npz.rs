//! The `.npz` archive: a zip of `<name>.npy` members, as `np.savez` writes.
//!
//! Reading loads every array eagerly (GenTrack's clips are a few MB) so the
//! typed accessors can check shape and dtype up front and report problems
//! against the archive's path. Writing deflates each member and replaces the
//! target atomically, so an interrupted export never leaves a file that
//! looks valid but is cut short.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Cursor, Read, Seek, Write};
use std::path::{Path, PathBuf};

use zip::CompressionMethod;
use zip::result::ZipError;
use zip::write::SimpleFileOptions;

use crate::array::{Array, ArrayData, tuple_repr};
use crate::error::NpzError;
use crate::npy::{read_npy, write_npy};

/// Members larger than this cannot be described without zip64 records.
const ZIP32_LIMIT: usize = 0xFFFF_FFFF;

/// A loaded `.npz` archive.
#[derive(Debug, Clone, PartialEq)]
pub struct Npz {
    path: PathBuf,
    arrays: BTreeMap<String, Array>,
}

impl Npz {
    /// Read every `<name>.npy` member of the archive at `path`.
    ///
    /// Members without the `.npy` suffix are not arrays (numpy itself only
    /// writes `.npy` members) and are skipped.
    pub fn read(path: &Path) -> Result<Npz, NpzError> {
        let file = File::open(path).map_err(|e| NpzError::io(path, e))?;
        Self::read_from(path, std::io::BufReader::new(file))
    }

    /// Parse an archive held in memory; `path` labels errors and is what
    /// [`Npz::path`] returns.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Npz, NpzError> {
        Self::read_from(path, Cursor::new(bytes))
    }

    /// An archive built in memory, e.g. for tests of code that consumes [`Npz`].
    pub fn from_arrays(path: impl Into<PathBuf>, arrays: BTreeMap<String, Array>) -> Npz {
        Npz {
            path: path.into(),
            arrays,
        }
    }

    fn read_from<R: Read + Seek>(path: &Path, reader: R) -> Result<Npz, NpzError> {
        let zip_err = |reason: String| NpzError::Zip {
            path: path.to_path_buf(),
            reason,
        };
        let mut archive = zip::ZipArchive::new(reader).map_err(|e| zip_err(e.to_string()))?;
        let mut arrays = BTreeMap::new();
        for i in 0..archive.len() {
            let mut member = archive
                .by_index(i)
                .map_err(|e| zip_err(format!("member #{i}: {e}")))?;
            if !member.is_file() {
                continue;
            }
            let name = member
                .name()
                .map_err(|e| zip_err(format!("member #{i}: {e}")))?
                .into_owned();
            let Some(field) = name.strip_suffix(".npy") else {
                continue;
            };
            // The declared size is untrusted; cap the up-front allocation.
            let hint = usize::try_from(member.size()).unwrap_or(0).min(1 << 28);
            let mut bytes = Vec::with_capacity(hint);
            member
                .read_to_end(&mut bytes)
                .map_err(|e| zip_err(format!("member '{name}': {e}")))?;
            let array = read_npy(&bytes, path, field)?;
            arrays.insert(field.to_owned(), array);
        }
        Ok(Npz {
            path: path.to_path_buf(),
            arrays,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Field names in sorted order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.arrays.keys().map(String::as_str)
    }

    pub fn contains(&self, field: &str) -> bool {
        self.arrays.contains_key(field)
    }

    pub fn get(&self, field: &str) -> Option<&Array> {
        self.arrays.get(field)
    }

    pub fn arrays(&self) -> &BTreeMap<String, Array> {
        &self.arrays
    }

    pub fn into_arrays(self) -> BTreeMap<String, Array> {
        self.arrays
    }

    pub fn len(&self) -> usize {
        self.arrays.len()
    }

    pub fn is_empty(&self) -> bool {
        self.arrays.is_empty()
    }

    /// The array, or [`NpzError::MissingField`].
    pub fn require(&self, field: &str) -> Result<&Array, NpzError> {
        self.get(field).ok_or_else(|| NpzError::MissingField {
            path: self.path.clone(),
            field: field.to_owned(),
        })
    }

    /// Float (or int) array with a checked shape; `shape` uses None for a free
    /// dimension, e.g. `[None, Some(29)]`. Returns the actual shape and the
    /// data widened to `f64`.
    pub fn f64_array(
        &self,
        field: &str,
        shape: &[Option<usize>],
    ) -> Result<(Vec<usize>, Vec<f64>), NpzError> {
        let array = self.require(field)?;
        let data = array
            .to_f64()
            .ok_or_else(|| self.dtype_err(field, "a float or integer array", array))?;
        self.check_shape(field, array, shape)?;
        Ok((array.shape.clone(), data))
    }

    /// Integer (or bool) array with a checked shape, as in [`Npz::f64_array`].
    pub fn i64_array(
        &self,
        field: &str,
        shape: &[Option<usize>],
    ) -> Result<(Vec<usize>, Vec<i64>), NpzError> {
        let array = self.require(field)?;
        let data = array
            .to_i64()
            .ok_or_else(|| self.dtype_err(field, "an integer array", array))?;
        self.check_shape(field, array, shape)?;
        Ok((array.shape.clone(), data))
    }

    /// A unicode array of any shape, flattened in C order.
    pub fn strings(&self, field: &str) -> Result<Vec<String>, NpzError> {
        let array = self.require(field)?;
        match &array.data {
            ArrayData::Str(v) => Ok(v.clone()),
            _ => Err(self.dtype_err(field, "a unicode string array", array)),
        }
    }

    /// A single number stored with shape `()` or `(1,)` (both are common:
    /// `np.savez(fps=50)` gives the former, `fps=[50]` the latter).
    pub fn scalar_f64(&self, field: &str) -> Result<f64, NpzError> {
        let array = self.require(field)?;
        let data = array
            .to_f64()
            .ok_or_else(|| self.dtype_err(field, "a float or integer scalar", array))?;
        match (array.shape.as_slice(), data.as_slice()) {
            ([] | [1], [x]) => Ok(*x),
            _ => Err(NpzError::Shape {
                path: self.path.clone(),
                field: field.to_owned(),
                expected: "() or (1,)".into(),
                got: array.shape.clone(),
            }),
        }
    }

    fn dtype_err(&self, field: &str, expected: &str, array: &Array) -> NpzError {
        NpzError::Dtype {
            path: self.path.clone(),
            field: field.to_owned(),
            expected: expected.to_owned(),
            got: array.descr(),
        }
    }

    fn check_shape(
        &self,
        field: &str,
        array: &Array,
        expected: &[Option<usize>],
    ) -> Result<(), NpzError> {
        let fits = array.shape.len() == expected.len()
            && array
                .shape
                .iter()
                .zip(expected)
                .all(|(&got, want)| want.is_none_or(|w| w == got));
        if fits {
            return Ok(());
        }
        Err(NpzError::Shape {
            path: self.path.clone(),
            field: field.to_owned(),
            expected: tuple_repr(
                expected
                    .iter()
                    .map(|d| d.map_or_else(|| "?".to_string(), |n| n.to_string())),
            ),
            got: array.shape.clone(),
        })
    }
}

/// Builder for an `.npz` archive; members keep insertion order, and adding a
/// name twice replaces the earlier array.
#[derive(Debug, Default, Clone)]
pub struct NpzWriter {
    arrays: Vec<(String, Array)>,
}

impl NpzWriter {
    pub fn new() -> NpzWriter {
        NpzWriter::default()
    }

    /// Add an array under `name` (stored as `<name>.npy`). A shape that does
    /// not match the data is reported when writing, naming the field.
    pub fn add(&mut self, name: impl Into<String>, array: Array) -> &mut Self {
        let name = name.into();
        match self.arrays.iter_mut().find(|(n, _)| *n == name) {
            Some(slot) => slot.1 = array,
            None => self.arrays.push((name, array)),
        }
        self
    }

    pub fn add_f64(&mut self, name: impl Into<String>, shape: &[usize], data: &[f64]) -> &mut Self {
        self.add_data(name, shape, ArrayData::F64(data.to_vec()))
    }

    pub fn add_f32(&mut self, name: impl Into<String>, shape: &[usize], data: &[f32]) -> &mut Self {
        self.add_data(name, shape, ArrayData::F32(data.to_vec()))
    }

    pub fn add_i64(&mut self, name: impl Into<String>, shape: &[usize], data: &[i64]) -> &mut Self {
        self.add_data(name, shape, ArrayData::I64(data.to_vec()))
    }

    pub fn add_i32(&mut self, name: impl Into<String>, shape: &[usize], data: &[i32]) -> &mut Self {
        self.add_data(name, shape, ArrayData::I32(data.to_vec()))
    }

    pub fn add_u8(&mut self, name: impl Into<String>, shape: &[usize], data: &[u8]) -> &mut Self {
        self.add_data(name, shape, ArrayData::U8(data.to_vec()))
    }

    pub fn add_bool(
        &mut self,
        name: impl Into<String>,
        shape: &[usize],
        data: &[bool],
    ) -> &mut Self {
        self.add_data(name, shape, ArrayData::Bool(data.to_vec()))
    }

    /// A 1-d unicode array, written as `<U{longest}` like `np.array(strings)`.
    pub fn add_str<S: AsRef<str>>(&mut self, name: impl Into<String>, data: &[S]) -> &mut Self {
        let strings: Vec<String> = data.iter().map(|s| s.as_ref().to_owned()).collect();
        let shape = [strings.len()];
        self.add_data(name, &shape, ArrayData::Str(strings))
    }

    fn add_data(&mut self, name: impl Into<String>, shape: &[usize], data: ArrayData) -> &mut Self {
        self.add(
            name,
            Array {
                shape: shape.to_vec(),
                data,
            },
        )
    }

    /// The archive as bytes; `path` labels errors.
    pub fn to_bytes(&self, path: &Path) -> Result<Vec<u8>, NpzError> {
        let mut cursor = Cursor::new(Vec::new());
        self.write_zip(path, &mut cursor)?;
        Ok(cursor.into_inner())
    }

    /// Write to a temp file in the same directory, fsync, rename: never a
    /// half-written file at `path`.
    pub fn write_atomic(self, path: &Path) -> Result<(), NpzError> {
        let bytes = self.to_bytes(path)?;
        gentrack_atomic::write_bytes(path, &bytes).map_err(|e| NpzError::io(path, e))
    }

    fn write_zip<W: Write + Seek>(&self, path: &Path, out: &mut W) -> Result<(), NpzError> {
        let zip_err = |e: ZipError| match e {
            ZipError::Io(source) => NpzError::io(path, source),
            other => NpzError::Zip {
                path: path.to_path_buf(),
                reason: other.to_string(),
            },
        };
        let mut zip = zip::ZipWriter::new(out);
        for (name, array) in &self.arrays {
            let bytes = write_npy(array, path, name)?;
            let options = SimpleFileOptions::default()
                .compression_method(CompressionMethod::Deflated)
                .large_file(bytes.len() >= ZIP32_LIMIT);
            zip.start_file(format!("{name}.npy"), options)
                .map_err(zip_err)?;
            zip.write_all(&bytes).map_err(|e| NpzError::io(path, e))?;
        }
        zip.finish().map_err(zip_err)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> NpzWriter {
        let mut w = NpzWriter::new();
        w.add_i64("fps", &[1], &[50])
            .add_f64("joint_pos", &[2, 3], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
            .add_f32("body_pos_w", &[2, 1, 3], &[0.5; 6])
            .add_i32("ids", &[2], &[7, -7])
            .add_u8("mask", &[3], &[1, 2, 3])
            .add_bool("contact", &[2, 2], &[true, false, true, true])
            .add_str("joint_names", &["left_hip_pitch_joint", "waist_yaw_joint"])
            .add_f64("dt", &[], &[0.02])
            .add_f64("empty", &[0, 29], &[])
            .add_str("no_names", &[] as &[&str]);
        w
    }

    #[test]
    fn archive_round_trips_every_dtype_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("clip.npz");
        let writer = sample();
        let expected: BTreeMap<String, Array> = writer.arrays.iter().cloned().collect();
        writer.write_atomic(&path).unwrap();

        let npz = Npz::read(&path).unwrap();
        assert_eq!(npz.path(), path);
        assert_eq!(npz.arrays(), &expected);
        assert_eq!(
            npz.names().collect::<Vec<_>>(),
            [
                "body_pos_w",
                "contact",
                "dt",
                "empty",
                "fps",
                "ids",
                "joint_names",
                "joint_pos",
                "mask",
                "no_names"
            ]
        );
        assert!(npz.contains("fps") && !npz.contains("fps.npy"));
        assert_eq!(npz.scalar_f64("fps").unwrap(), 50.0);
        assert_eq!(npz.scalar_f64("dt").unwrap(), 0.02);
        let (shape, data) = npz
            .f64_array("body_pos_w", &[None, Some(1), Some(3)])
            .unwrap();
        assert_eq!((shape, data), (vec![2, 1, 3], vec![0.5; 6]));
        assert_eq!(
            npz.f64_array("empty", &[None, Some(29)]).unwrap(),
            (vec![0, 29], vec![])
        );
        assert_eq!(npz.i64_array("ids", &[Some(2)]).unwrap().1, vec![7, -7]);
        assert_eq!(
            npz.strings("joint_names").unwrap(),
            ["left_hip_pitch_joint", "waist_yaw_joint"]
        );
        assert!(npz.strings("no_names").unwrap().is_empty());
        // Only the archive itself is left behind, no temp files.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn members_are_deflated_npy_files() {
        let bytes = sample().to_bytes(Path::new("mem.npz")).unwrap();
        let mut archive = zip::ZipArchive::new(Cursor::new(bytes)).unwrap();
        let names: Vec<String> = archive
            .file_names()
            .map(|n| n.unwrap().into_owned())
            .collect();
        assert_eq!(names[0], "fps.npy");
        assert_eq!(names.len(), 10);
        let member = archive.by_name("joint_pos.npy").unwrap();
        assert_eq!(member.compression(), CompressionMethod::Deflated);
    }

    #[test]
    fn reads_stored_members_as_numpy_savez_writes_them() {
        let npy = write_npy(
            &Array::new(vec![2], ArrayData::F64(vec![1.0, 2.0])).unwrap(),
            Path::new("x"),
            "a",
        )
        .unwrap();
        let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let stored = SimpleFileOptions::default().compression_method(CompressionMethod::Stored);
        zip.start_file("a.npy", stored).unwrap();
        zip.write_all(&npy).unwrap();
        zip.start_file("README.txt", stored).unwrap();
        zip.write_all(b"not an array").unwrap();
        let bytes = zip.finish().unwrap().into_inner();
        let npz = Npz::from_bytes(Path::new("stored.npz"), &bytes).unwrap();
        assert_eq!(npz.names().collect::<Vec<_>>(), ["a"]);
        assert_eq!(npz.get("a").unwrap().as_f64().unwrap(), &[1.0, 2.0]);
    }

    #[test]
    fn truncated_archive_is_a_zip_error_naming_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("half.npz");
        let bytes = sample().to_bytes(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = Npz::read(&path).unwrap_err();
        match &err {
            NpzError::Zip { path: p, .. } => assert_eq!(p, &path),
            other => panic!("expected a Zip error, got {other:?}"),
        }
        assert!(err.to_string().contains("half.npz"), "{err}");
    }

    #[test]
    fn missing_file_is_an_io_error_naming_the_path() {
        let err = Npz::read(Path::new("/nonexistent/dir/clip.npz")).unwrap_err();
        assert!(matches!(err, NpzError::Io { .. }));
        assert!(err.to_string().contains("/nonexistent/dir/clip.npz"));
    }

    #[test]
    fn corrupt_member_names_file_and_field() {
        let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
        zip.start_file("joint_pos.npy", SimpleFileOptions::default())
            .unwrap();
        zip.write_all(b"\x93NUMPY\x01\x00\x10\x00{'descr': '<f8'")
            .unwrap();
        let bytes = zip.finish().unwrap().into_inner();
        let err = Npz::from_bytes(Path::new("bad.npz"), &bytes).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("bad.npz") && msg.contains("joint_pos"),
            "{msg}"
        );
    }

    #[test]
    fn shape_mismatch_names_file_field_expected_and_got() {
        let npz = Npz::from_bytes(
            Path::new("motions/walk.npz"),
            &sample().to_bytes(Path::new("motions/walk.npz")).unwrap(),
        )
        .unwrap();
        let err = npz.f64_array("joint_pos", &[None, Some(29)]).unwrap_err();
        assert!(matches!(&err, NpzError::Shape { got, .. } if got == &vec![2, 3]));
        assert_eq!(
            err.to_string(),
            "motions/walk.npz: field 'joint_pos': expected shape (?, 29), got (2, 3)"
        );
        let err = npz.f64_array("joint_pos", &[None]).unwrap_err();
        assert!(
            err.to_string().contains("expected shape (?,), got (2, 3)"),
            "{err}"
        );
        let err = npz.scalar_f64("joint_pos").unwrap_err();
        assert!(
            err.to_string()
                .contains("expected shape () or (1,), got (2, 3)"),
            "{err}"
        );
    }

    #[test]
    fn wrong_dtype_and_missing_field_name_the_field() {
        let npz = Npz::from_bytes(
            Path::new("m.npz"),
            &sample().to_bytes(Path::new("m.npz")).unwrap(),
        )
        .unwrap();
        let err = npz.f64_array("joint_names", &[None]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "m.npz: field 'joint_names': expected a float or integer array, got dtype '<U20'"
        );
        let err = npz.strings("fps").unwrap_err();
        assert!(matches!(&err, NpzError::Dtype { got, .. } if got == "<i8"));
        let err = npz.f64_array("root_pos", &[None, Some(3)]).unwrap_err();
        assert_eq!(err.to_string(), "m.npz: field 'root_pos' is missing");
        assert!(npz.f64_array("contact", &[None, None]).is_err());
    }

    #[test]
    fn writer_refuses_inconsistent_shape_naming_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.npz");
        let mut w = NpzWriter::new();
        w.add_f64("joint_pos", &[2, 29], &[0.0; 10]);
        let err = w.write_atomic(&path).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("out.npz") && msg.contains("joint_pos") && msg.contains("(2, 29)"),
            "{msg}"
        );
        assert!(!path.exists());
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "temp file removed"
        );
    }

    #[test]
    fn adding_a_name_twice_replaces_it() {
        let mut w = NpzWriter::new();
        w.add_f64("a", &[1], &[1.0]).add_f64("a", &[1], &[2.0]);
        let npz =
            Npz::from_bytes(Path::new("m.npz"), &w.to_bytes(Path::new("m.npz")).unwrap()).unwrap();
        assert_eq!(npz.len(), 1);
        assert_eq!(npz.scalar_f64("a").unwrap(), 2.0);
    }
}
