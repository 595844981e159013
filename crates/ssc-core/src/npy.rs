//! `.npy` read and write (C order; u8, u16, i32, i64, f32), on top of the `npyz` crate.
//!
//! * [`write_npy`] writes one C-order array of a supported element type ([`NpyElement`]: `u8`, `u16`, `i32`,
//!   `i64`, `f32`, numpy's little-endian `|u1 <u2 <i4 <i8 <f4`), atomically (temp file + rename).
//! * [`read_npy`] reads such a file back as an [`NpyArray`] (shape + typed data); any other dtype, a Fortran-order
//!   array, a malformed header or a truncated/over-long data section is a typed [`NpyError`] naming the path.
//! * [`read_labels`] is the lenient reader for label grids (`monomrn score`, MonoScene's float32 KITTI targets):
//!   it accepts every bool, integer and float dtype of either endianness and converts each value to a `u8`
//!   label, failing on values that are not integers in `0..=255` (NaN, 3.5, −1, 300).
//!
//! [`files_with_extensions`] (sorted listing) is the folder listing every ssc-core reader shares; every writer
//! goes through [`crate::atomic::write_atomic`].
//!
//! ```
//! # let dir = tempfile::tempdir().unwrap();
//! use ssc_core::npy::{read_labels, read_npy, write_npy, NpyData};
//! let path = dir.path().join("t.npy");
//! write_npy(&path, &[2, 3], &[0.0f32, 1.0, 2.0, 3.0, 4.0, 255.0]).unwrap();
//! let a = read_npy(&path).unwrap();
//! assert_eq!(a.shape, vec![2, 3]);
//! assert!(matches!(a.data, NpyData::F32(_)));
//! assert_eq!(read_labels(&path).unwrap().labels, vec![0, 1, 2, 3, 4, 255]);
//! ```

use std::io;
use std::path::{Path, PathBuf};

use npyz::{DType, TypeChar, WriterBuilder};

use crate::atomic::write_atomic;

#[cfg(test)]
pub(crate) mod reference;

/// Errors of `.npy` reading and writing.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NpyError {
    /// The file could not be opened, read or written.
    #[error("{}", path.display())] // the cause prints through `source()` ({:#} in anyhow)
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: io::Error,
    },
    /// The header is not a valid `.npy` header.
    #[error("{}: not a valid .npy file", path.display())]
    Header {
        /// The file.
        path: PathBuf,
        /// What npyz reported.
        #[source]
        source: io::Error,
    },
    /// The dtype is not one this reader accepts.
    #[error("{}: unsupported dtype {dtype} (expected {expected})", path.display())]
    UnsupportedDtype {
        /// The file.
        path: PathBuf,
        /// The file's dtype descriptor, e.g. `<c8`.
        dtype: String,
        /// What would have been accepted.
        expected: &'static str,
    },
    /// The array is stored in Fortran order; only C order is supported.
    #[error("{}: Fortran-order arrays are not supported (save with C order)", path.display())]
    FortranOrder {
        /// The file.
        path: PathBuf,
    },
    /// The data section does not hold exactly `product(shape)` elements.
    #[error("{}: data section has {actual} bytes, shape {shape:?} needs {}", path.display(), if *expected == u64::MAX { "more than any file holds".to_string() } else { expected.to_string() })]
    DataLength {
        /// The file.
        path: PathBuf,
        /// The header's shape.
        shape: Vec<u64>,
        /// Bytes needed.
        expected: u64,
        /// Bytes present.
        actual: u64,
    },
    /// A value of a label array is not an integer in `0..=255`.
    #[error("{}: element {index} is {value}, not a label in 0..=255", path.display())]
    NotALabel {
        /// The file.
        path: PathBuf,
        /// C-order flat index of the element.
        index: usize,
        /// The value, widened to f64.
        value: f64,
    },
    /// `write_npy` was given data whose length does not match the shape (a caller bug, reported not panicked).
    #[error("{}: {actual} values do not fill shape {shape:?}", path.display())]
    ShapeMismatch {
        /// The file.
        path: PathBuf,
        /// The requested shape.
        shape: Vec<usize>,
        /// Number of values given.
        actual: usize,
    },
}

/// Typed contents of a `.npy` file of one of the supported dtypes.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `|u1`
    U8(Vec<u8>),
    /// `<u2`
    U16(Vec<u16>),
    /// `<i4`
    I32(Vec<i32>),
    /// `<i8`
    I64(Vec<i64>),
    /// `<f4`
    F32(Vec<f32>),
    /// `<f8` (numpy's default float, so what `np.save` of a float array writes unless told otherwise)
    F64(Vec<f64>),
}

/// A C-order array read by [`read_npy`].
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// Shape, outermost axis first.
    pub shape: Vec<usize>,
    /// Flat C-order values.
    pub data: NpyData,
}

/// A label grid read by [`read_labels`].
#[derive(Debug, Clone, PartialEq)]
pub struct LabelArray {
    /// Shape, outermost axis first.
    pub shape: Vec<usize>,
    /// Flat C-order labels.
    pub labels: Vec<u8>,
}

/// Element types [`write_npy`] can store (sealed: exactly the dtypes [`read_npy`] returns).
pub trait NpyElement: npyz::Serialize + npyz::AutoSerialize + Copy + sealed::Sealed {}
impl NpyElement for u8 {}
impl NpyElement for u16 {}
impl NpyElement for i32 {}
impl NpyElement for i64 {}
impl NpyElement for f32 {}
impl NpyElement for f64 {}
mod sealed {
    pub trait Sealed {}
    impl Sealed for u8 {}
    impl Sealed for u16 {}
    impl Sealed for i32 {}
    impl Sealed for i64 {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

const STRICT_DTYPES: &str = "|u1, <u2, <i4, <i8, <f4 or <f8";
const LABEL_DTYPES: &str = "a bool, integer or float dtype";

/// The files of `dir` whose extension is one of `extensions`, as `(stem, path)` sorted by stem, then path.
/// One listing for the NYU scenes, the KITTI frames and `monomrn score`'s folders, so none of them depends on
/// the filesystem's order (MonoScene's unsorted `glob` does).
///
/// # Errors
/// The I/O error of reading `dir`.
pub fn files_with_extensions(
    dir: &Path,
    extensions: &[&str],
) -> io::Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        let wanted = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| extensions.contains(&e));
        if wanted && path.is_file() {
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            out.push((stem, path));
        }
    }
    out.sort();
    Ok(out)
}

/// The names of the entries of `dir` whose name ends with one of `suffixes`, that suffix taken off, sorted and
/// without repeats. Entries of every kind count (files, links, FIFOs, folders): a dataset's scenes are listed
/// by any file they have, so that one with a file missing, or one that is no regular file, is found and named
/// by the reader's checks ([`crate::files::file_problem`]) rather than left out unseen.
///
/// # Errors
/// The I/O error of reading `dir`.
pub fn names_with_suffixes(dir: &Path, suffixes: &[&str]) -> io::Result<Vec<String>> {
    let mut out = std::collections::BTreeSet::new();
    for entry in std::fs::read_dir(dir)? {
        let file_name = entry?.file_name();
        let file_name = file_name.to_string_lossy();
        for suffix in suffixes {
            if let Some(name) = file_name.strip_suffix(suffix)
                && !name.is_empty()
            {
                out.insert(name.to_string());
            }
        }
    }
    Ok(out.into_iter().collect())
}

/// Encodes `values` (C order) with `shape` as `.npy` bytes.
///
/// # Errors
/// [`NpyError::ShapeMismatch`] if `values.len()` is not the product of `shape` (`path` only names the error).
pub fn encode_npy<T: NpyElement>(
    path: &Path,
    shape: &[usize],
    values: &[T],
) -> Result<Vec<u8>, NpyError> {
    if shape.iter().product::<usize>() != values.len() {
        return Err(NpyError::ShapeMismatch {
            path: path.into(),
            shape: shape.to_vec(),
            actual: values.len(),
        });
    }
    let io_err = |source| NpyError::Io {
        path: path.into(),
        source,
    };
    let shape_u64: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    let mut bytes = Vec::with_capacity(128 + std::mem::size_of_val(values));
    let mut writer = npyz::WriteOptions::new()
        .default_dtype()
        .shape(&shape_u64)
        .writer(&mut bytes)
        .begin_nd()
        .map_err(io_err)?;
    writer.extend(values.iter().copied()).map_err(io_err)?;
    writer.finish().map_err(io_err)?;
    Ok(bytes)
}

/// Writes a C-order `.npy` file atomically.
///
/// # Errors
/// [`NpyError::ShapeMismatch`] for a wrong `values` length, [`NpyError::Io`] when writing fails.
pub fn write_npy<T: NpyElement>(
    path: &Path,
    shape: &[usize],
    values: &[T],
) -> Result<(), NpyError> {
    let bytes = encode_npy(path, shape, values)?;
    write_atomic(path, &bytes).map_err(|source| NpyError::Io {
        path: path.into(),
        source,
    })
}

/// A parsed header plus the raw data section, checked for C order and exact length.
struct RawNpy<'a> {
    shape: Vec<usize>,
    dtype: npyz::TypeStr,
    data: &'a [u8],
}

/// npyz quotes a malformed header whole, over several lines; an error is one line naming the file, so the
/// quote is joined and cut to 160 characters.
fn one_line(e: io::Error) -> io::Error {
    let text: String = e
        .to_string()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    let cut: String = text.chars().take(160).collect();
    let text = if cut.len() < text.len() {
        cut + "..."
    } else {
        text
    };
    io::Error::new(e.kind(), text)
}

fn parse<'a>(path: &Path, bytes: &'a [u8], expected: &'static str) -> Result<RawNpy<'a>, NpyError> {
    // `from_reader` advances the slice to the first data byte, so what is left is the data section.
    let mut data = bytes;
    let header = npyz::NpyHeader::from_reader(&mut data).map_err(|source| NpyError::Header {
        path: path.into(),
        source: one_line(source),
    })?;
    let file = npyz::NpyFile::with_header(header, data);
    let dtype = match file.dtype() {
        DType::Plain(ts) => ts,
        other => {
            return Err(NpyError::UnsupportedDtype {
                path: path.into(),
                dtype: other.descr(),
                expected,
            });
        }
    };
    if file.order() == npyz::Order::Fortran {
        return Err(NpyError::FortranOrder { path: path.into() });
    }
    let shape_u64 = file.shape().to_vec();
    let elem_bytes = dtype.num_bytes().unwrap_or(0) as u64;
    // Checked: a header may announce a shape whose size overflows (it then matches no data section).
    let expected_bytes = shape_u64
        .iter()
        .try_fold(elem_bytes, |acc, &d| acc.checked_mul(d))
        .unwrap_or(u64::MAX);
    let actual = data.len() as u64;
    if actual != expected_bytes {
        return Err(NpyError::DataLength {
            path: path.into(),
            shape: shape_u64,
            expected: expected_bytes,
            actual,
        });
    }
    let shape = shape_u64.iter().map(|&d| d as usize).collect();
    Ok(RawNpy { shape, dtype, data })
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, NpyError> {
    crate::files::read_capped(path, crate::files::MAX_ARRAY_BYTES).map_err(|source| NpyError::Io {
        path: path.into(),
        source,
    })
}

/// A numeric element decoded straight from the data bytes. npyz's element-wise `io::Read` decoding costs
/// ~5 ns per value, which made `monomrn score` CPU-bound; a bulk `chunks_exact` decode runs at memory speed.
trait Element: Sized {
    const SIZE: usize;
    fn from_le(bytes: &[u8]) -> Self;
    fn from_be(bytes: &[u8]) -> Self;
}

macro_rules! element {
    ($($t:ty),*) => {$(
        impl Element for $t {
            const SIZE: usize = std::mem::size_of::<$t>();
            fn from_le(bytes: &[u8]) -> Self {
                let mut a = [0u8; std::mem::size_of::<$t>()];
                a.copy_from_slice(bytes);
                <$t>::from_le_bytes(a)
            }
            fn from_be(bytes: &[u8]) -> Self {
                let mut a = [0u8; std::mem::size_of::<$t>()];
                a.copy_from_slice(bytes);
                <$t>::from_be_bytes(a)
            }
        }
    )*};
}
element!(u16, u32, u64, i8, i16, i32, i64, f32, f64);

/// Decodes the whole data section as `T` (the dtype's size was checked to be `T::SIZE` by the caller's match).
fn decode<T: Element>(raw: &RawNpy<'_>) -> Vec<T> {
    let chunks = raw.data.chunks_exact(T::SIZE);
    if raw.dtype.endianness() == npyz::Endianness::Big {
        chunks.map(T::from_be).collect()
    } else {
        chunks.map(T::from_le).collect()
    }
}

/// Reads a `.npy` of one of the writable dtypes (either endianness).
///
/// # Errors
/// [`NpyError`] naming `path`: unreadable file, bad header, other dtype, Fortran order, wrong data length.
pub fn read_npy(path: &Path) -> Result<NpyArray, NpyError> {
    let bytes = read_bytes(path)?;
    let raw = parse(path, &bytes, STRICT_DTYPES)?;
    let data = match (raw.dtype.type_char(), raw.dtype.size_field()) {
        (TypeChar::Uint, 1) => NpyData::U8(raw.data.to_vec()),
        (TypeChar::Uint, 2) => NpyData::U16(decode(&raw)),
        (TypeChar::Int, 4) => NpyData::I32(decode(&raw)),
        (TypeChar::Int, 8) => NpyData::I64(decode(&raw)),
        (TypeChar::Float, 4) => NpyData::F32(decode(&raw)),
        (TypeChar::Float, 8) => NpyData::F64(decode(&raw)),
        _ => {
            return Err(NpyError::UnsupportedDtype {
                path: path.into(),
                dtype: raw.dtype.to_string(),
                expected: STRICT_DTYPES,
            });
        }
    };
    Ok(NpyArray {
        shape: raw.shape,
        data,
    })
}

/// Integer values to labels; `to_f64` only formats the offending value (i64/u64 do not widen to f64 losslessly,
/// so they go through `as`).
fn int_labels<T>(path: &Path, values: Vec<T>, to_f64: fn(T) -> f64) -> Result<Vec<u8>, NpyError>
where
    T: Copy + TryInto<u8>,
{
    values
        .into_iter()
        .enumerate()
        .map(|(index, v)| {
            v.try_into().map_err(|_| NpyError::NotALabel {
                path: path.into(),
                index,
                value: to_f64(v),
            })
        })
        .collect()
}

fn float_labels(path: &Path, values: impl IntoIterator<Item = f64>) -> Result<Vec<u8>, NpyError> {
    values
        .into_iter()
        .enumerate()
        .map(|(index, v)| {
            if v.fract() == 0.0 && (0.0..=255.0).contains(&v) {
                Ok(v as u8)
            } else {
                Err(NpyError::NotALabel {
                    path: path.into(),
                    index,
                    value: v,
                })
            }
        })
        .collect()
}

/// Reads a label grid of any bool, integer or float dtype and converts it to `u8` labels.
///
/// # Errors
/// As [`read_npy`], plus [`NpyError::NotALabel`] for the first value that is not an integer in `0..=255`.
pub fn read_labels(path: &Path) -> Result<LabelArray, NpyError> {
    let bytes = read_bytes(path)?;
    let raw = parse(path, &bytes, LABEL_DTYPES)?;
    let labels = match (raw.dtype.type_char(), raw.dtype.size_field()) {
        (TypeChar::Bool, 1) => raw.data.iter().map(|&b| u8::from(b != 0)).collect(),
        (TypeChar::Uint, 1) => raw.data.to_vec(),
        (TypeChar::Uint, 2) => int_labels(path, decode::<u16>(&raw), f64::from)?,
        (TypeChar::Uint, 4) => int_labels(path, decode::<u32>(&raw), f64::from)?,
        (TypeChar::Uint, 8) => int_labels(path, decode::<u64>(&raw), |v| v as f64)?,
        (TypeChar::Int, 1) => int_labels(path, decode::<i8>(&raw), f64::from)?,
        (TypeChar::Int, 2) => int_labels(path, decode::<i16>(&raw), f64::from)?,
        (TypeChar::Int, 4) => int_labels(path, decode::<i32>(&raw), f64::from)?,
        (TypeChar::Int, 8) => int_labels(path, decode::<i64>(&raw), |v| v as f64)?,
        (TypeChar::Float, 4) => float_labels(path, decode::<f32>(&raw).into_iter().map(f64::from))?,
        (TypeChar::Float, 8) => float_labels(path, decode::<f64>(&raw))?,
        _ => {
            return Err(NpyError::UnsupportedDtype {
                path: path.into(),
                dtype: raw.dtype.to_string(),
                expected: LABEL_DTYPES,
            });
        }
    };
    Ok(LabelArray {
        shape: raw.shape,
        labels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A shape whose element count overflows 64 bits is a length error, not a wrap-around that empty data
    /// would match.
    #[test]
    fn overflowing_shapes_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("huge.npy");
        std::fs::write(&path, npy_bytes("|u1", "(4294967296, 4294967296)", &[])).unwrap();
        let e = read_labels(&path).unwrap_err();
        assert!(matches!(e, NpyError::DataLength { .. }), "{e}");
    }

    /// A hand-made numpy 1.0 file: magic, version 1.0, u16 header length, header padded to 64 bytes.
    fn npy_bytes(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut header =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn round_trips_every_writable_dtype() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        write_npy(&p, &[2, 2], &[1u8, 2, 3, 255]).unwrap();
        assert_eq!(read_npy(&p).unwrap().data, NpyData::U8(vec![1, 2, 3, 255]));
        write_npy(&p, &[3], &[1u16, 300, 65535]).unwrap();
        assert_eq!(
            read_npy(&p).unwrap().data,
            NpyData::U16(vec![1, 300, 65535])
        );
        write_npy(&p, &[1, 2], &[-1i32, 7]).unwrap();
        assert_eq!(read_npy(&p).unwrap().data, NpyData::I32(vec![-1, 7]));
        write_npy(&p, &[2], &[-5i64, 1 << 40]).unwrap();
        assert_eq!(read_npy(&p).unwrap().data, NpyData::I64(vec![-5, 1 << 40]));
        write_npy(&p, &[2, 1, 1], &[0.5f32, -2.0]).unwrap();
        let a = read_npy(&p).unwrap();
        assert_eq!(a.shape, vec![2, 1, 1]);
        assert_eq!(a.data, NpyData::F32(vec![0.5, -2.0]));
        assert!(matches!(
            write_npy(&p, &[3], &[1u8]),
            Err(NpyError::ShapeMismatch { .. })
        ));
    }

    /// f64, bool, i8, u32 and big-endian u2 label files convert; 3.5, −1 and NaN are rejected with the index.
    #[test]
    fn lenient_label_reader() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("l.npy");
        let f64s: Vec<u8> = [0.0f64, 7.0, 255.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        std::fs::write(&p, npy_bytes("<f8", "(3,)", &f64s)).unwrap();
        assert_eq!(read_labels(&p).unwrap().labels, vec![0, 7, 255]);
        std::fs::write(&p, npy_bytes("|b1", "(2,)", &[1, 0])).unwrap();
        assert_eq!(read_labels(&p).unwrap().labels, vec![1, 0]);
        std::fs::write(&p, npy_bytes("|i1", "(2,)", &[3, 4])).unwrap();
        assert_eq!(read_labels(&p).unwrap().labels, vec![3, 4]);
        std::fs::write(&p, npy_bytes("<u4", "(1,)", &9u32.to_le_bytes())).unwrap();
        assert_eq!(read_labels(&p).unwrap().labels, vec![9]);
        std::fs::write(&p, npy_bytes(">u2", "(1,)", &[0, 17])).unwrap();
        assert_eq!(read_labels(&p).unwrap().labels, vec![17]);
        assert!(matches!(read_npy(&p).unwrap().data, NpyData::U16(ref v) if v == &[17]));

        let bad: Vec<u8> = [1.0f32, 3.5].iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&p, npy_bytes("<f4", "(2,)", &bad)).unwrap();
        let e = read_labels(&p).unwrap_err();
        assert!(matches!(e, NpyError::NotALabel { index: 1, .. }), "{e}");
        std::fs::write(&p, npy_bytes("|i1", "(1,)", &[0xff])).unwrap();
        assert!(matches!(
            read_labels(&p),
            Err(NpyError::NotALabel { index: 0, .. })
        ));
        let nan: Vec<u8> = f64::NAN.to_le_bytes().to_vec();
        std::fs::write(&p, npy_bytes("<f8", "(1,)", &nan)).unwrap();
        assert!(matches!(read_labels(&p), Err(NpyError::NotALabel { .. })));
        // i1 is a label dtype but not a strict one.
        std::fs::write(&p, npy_bytes("|i1", "(1,)", &[3])).unwrap();
        assert_eq!(read_labels(&p).unwrap().labels, vec![3]);
        assert!(matches!(
            read_npy(&p),
            Err(NpyError::UnsupportedDtype { .. })
        ));
    }

    #[test]
    fn malformed_files_are_typed_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.npy");
        // Truncated data: shape (4,) u8 with 3 bytes; over-long: 5 bytes.
        std::fs::write(&p, npy_bytes("|u1", "(4,)", &[1, 2, 3])).unwrap();
        let e = read_labels(&p).unwrap_err();
        assert!(
            matches!(
                e,
                NpyError::DataLength {
                    expected: 4,
                    actual: 3,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("bad.npy"));
        std::fs::write(&p, npy_bytes("|u1", "(4,)", &[1, 2, 3, 4, 5])).unwrap();
        assert!(matches!(
            read_npy(&p),
            Err(NpyError::DataLength {
                expected: 4,
                actual: 5,
                ..
            })
        ));
        // Truncated header, complex dtype, Fortran order, missing file.
        std::fs::write(&p, &b"\x93NUMPY\x01\x00\x40"[..]).unwrap();
        assert!(matches!(read_npy(&p), Err(NpyError::Header { .. })));
        std::fs::write(&p, npy_bytes("<c8", "(1,)", &[0; 8])).unwrap();
        assert!(matches!(
            read_labels(&p),
            Err(NpyError::UnsupportedDtype { .. })
        ));
        let mut f = npy_bytes("|u1", "(1,)", &[1]);
        let pos = f.windows(5).position(|w| w == b"False").unwrap();
        f.splice(pos..pos + 5, b"True ".iter().copied());
        std::fs::write(&p, f).unwrap();
        assert!(matches!(read_npy(&p), Err(NpyError::FortranOrder { .. })));
        assert!(matches!(
            read_npy(&dir.path().join("none.npy")),
            Err(NpyError::Io { .. })
        ));
    }
}
