//! Typed, shape-checked reading and atomic writing of NumPy `.npz` archives.
//!
//! Every file format of empose (body models, motion clips, sensor recordings) is an
//! `.npz` archive. This crate reads its arrays into flat `Vec`s with their shape,
//! converting any integer or float dtype numpy writes, and turns every problem into
//! an error that names the file, the key, what was found and what was expected.
//! Writing collects arrays in memory and writes them to a temporary file beside the
//! target before renaming it into place, so a reader never sees a half-written file
//! and an existing file survives a failed write.
#![forbid(unsafe_code)]

use std::fmt;
use std::fs::File;
use std::io::{self, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use npyz::npz::{NpzArchive, NpzWriter};
use npyz::{DType, TypeChar, TypeStr, WriterBuilder};

/// Most values one array may hold (2^27: 1 GiB as float64, a 60 fps clip of
/// the open model for 13 hours); larger declared shapes are refused unread.
pub const MAX_ELEMENTS: usize = 1 << 27;

/// An error reading or writing an `.npz` archive, naming the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    /// The file could not be opened, read or written.
    #[error("{path}: {cause}")]
    Io { path: PathBuf, cause: io::Error },
    /// Writing failed (the message names the file).
    #[error("{cause}")]
    Write { cause: io::Error },
    /// A required array is absent.
    #[error("{path}: missing key '{key}'")]
    Missing { path: PathBuf, key: String },
    /// An array has a dtype that cannot be converted to what was asked.
    #[error("{path}: key '{key}' has dtype {found}, expected {expected}")]
    DType { path: PathBuf, key: String, found: String, expected: String },
    /// An array has the wrong shape.
    #[error("{path}: key '{key}' has shape {found}, expected {expected}")]
    Shape { path: PathBuf, key: String, found: Shape, expected: Shape },
    /// A float array holds NaN or infinity.
    #[error("{path}: key '{key}' holds a non-finite value ({value}) at flat index {index}")]
    NonFinite { path: PathBuf, key: String, index: usize, value: f64 },
    /// An array is readable but its content is wrong; the message says how.
    #[error("{path}: key '{key}': {message}")]
    Invalid { path: PathBuf, key: String, message: String },
}

/// An array shape for messages: `Some(n)` is a fixed size, `None` any size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Shape(pub Vec<Option<usize>>);

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "(")?;
        for (i, d) in self.0.iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            match d {
                Some(n) => write!(f, "{n}")?,
                None => write!(f, "*")?,
            }
        }
        if self.0.len() == 1 {
            write!(f, ",")?;
        }
        write!(f, ")")
    }
}

/// A dense, C-ordered array read from an archive.
#[derive(Debug, Clone, PartialEq)]
pub struct Array<T> {
    /// Size of each dimension.
    pub shape: Vec<usize>,
    /// Elements in row-major order.
    pub data: Vec<T>,
}

/// Anything an archive can be read from.
pub trait Source: io::Read + io::Seek {}
impl<T: io::Read + io::Seek> Source for T {}

/// An opened array: shape, dtype and the stream of its elements.
type OpenArray<'a> = (Vec<usize>, TypeStr, npyz::NpyFile<zip::read::ZipFile<'a>>);

/// Reader over one `.npz` archive.
pub struct NpzReader {
    path: PathBuf,
    archive: NpzArchive<Box<dyn Source>>,
}

impl NpzReader {
    /// Opens an archive.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, NpzError> {
        let path = path.as_ref().to_path_buf();
        if path.is_dir() {
            let cause = io::Error::new(io::ErrorKind::InvalidInput, "is a folder, not an .npz file");
            return Err(NpzError::Io { path, cause });
        }
        let file = File::open(&path).map_err(|cause| NpzError::Io { path: path.clone(), cause })?;
        Self::from_source(path, Box::new(BufReader::new(file)))
    }

    /// Reads an archive held in memory (embedded or owned bytes); `name` stands
    /// for the path in messages.
    pub fn from_bytes(name: impl Into<PathBuf>, bytes: impl AsRef<[u8]> + 'static) -> Result<Self, NpzError> {
        Self::from_source(name.into(), Box::new(io::Cursor::new(bytes)))
    }

    fn from_source(path: PathBuf, source: Box<dyn Source>) -> Result<Self, NpzError> {
        let archive = NpzArchive::new(source).map_err(|cause| NpzError::Io { path: path.clone(), cause })?;
        Ok(Self { path, archive })
    }

    /// The file this reader reads.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Names of the arrays in the archive.
    pub fn keys(&self) -> Vec<String> {
        self.archive.array_names().map(str::to_string).collect()
    }

    /// Whether the archive holds an array of that name.
    pub fn has(&self, key: &str) -> bool {
        self.archive.array_names().any(|k| k == key)
    }

    fn open_key(&mut self, key: &str) -> Result<Option<OpenArray<'_>>, NpzError> {
        let path = self.path.clone();
        let file = self.archive.by_name(key).map_err(|cause| NpzError::Io { path: path.clone(), cause })?;
        let Some(file) = file else { return Ok(None) };
        if file.order() == npyz::Order::Fortran && file.shape().len() > 1 {
            return Err(NpzError::Invalid {
                path,
                key: key.into(),
                message: "Fortran-ordered arrays are not supported; save with np.ascontiguousarray".into(),
            });
        }
        let shape: Vec<usize> = file.shape().iter().map(|&d| d as usize).collect();
        // Checked before reading: a small compressed file can declare gigabytes.
        let elements = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).filter(|&n| n <= MAX_ELEMENTS);
        if elements.is_none() {
            return Err(NpzError::Invalid {
                path,
                key: key.into(),
                message: format!("shape {shape:?} holds more than {MAX_ELEMENTS} values"),
            });
        }
        let ts = match file.dtype() {
            DType::Plain(ts) => ts,
            other => {
                return Err(NpzError::DType {
                    path,
                    key: key.into(),
                    found: other.descr(),
                    expected: "a plain numeric, bool or string dtype".into(),
                })
            }
        };
        Ok(Some((shape, ts, file)))
    }

    /// Reads a float array (any float or integer dtype) as f64, refusing NaN and infinity.
    pub fn floats(&mut self, key: &str) -> Result<Option<Array<f64>>, NpzError> {
        let path = self.path.clone();
        let a = self.floats_with_gaps(key)?;
        if let Some((index, &value)) = a.as_ref().and_then(|a| a.data.iter().enumerate().find(|(_, v)| !v.is_finite()))
        {
            return Err(NpzError::NonFinite { path, key: key.into(), index, value });
        }
        Ok(a)
    }

    /// Reads a float array keeping NaN and infinity: for measurements, where a
    /// non-finite value means "missing", not a broken file.
    pub fn floats_with_gaps(&mut self, key: &str) -> Result<Option<Array<f64>>, NpzError> {
        let path = self.path.clone();
        let Some((shape, ts, file)) = self.open_key(key)? else { return Ok(None) };
        let data: Vec<f64> = match (ts.type_char(), ts.size_field()) {
            (TypeChar::Float, 4) => file.into_vec::<f32>().map(|v| v.into_iter().map(f64::from).collect()),
            (TypeChar::Float, 8) => file.into_vec::<f64>(),
            (TypeChar::Int | TypeChar::Uint, _) => {
                drop(file);
                let ints = self.ints(key)?.expect("key was present");
                return Ok(Some(Array { shape, data: ints.data.into_iter().map(|v| v as f64).collect() }));
            }
            _ => {
                return Err(NpzError::DType {
                    path,
                    key: key.into(),
                    found: ts.to_string(),
                    expected: "float32 or float64".into(),
                })
            }
        }
        .map_err(|cause| NpzError::Io { path: path.clone(), cause })?;
        Ok(Some(Array { shape, data }))
    }

    /// Reads an integer array (any integer dtype) as i64; uint32/uint64 values that
    /// do not fit (SMPL's 2^32-1 root parent) are kept as their unsigned value.
    pub fn ints(&mut self, key: &str) -> Result<Option<Array<i64>>, NpzError> {
        let path = self.path.clone();
        let Some((shape, ts, file)) = self.open_key(key)? else { return Ok(None) };
        let conv = |r: io::Result<Vec<i64>>| r.map_err(|cause| NpzError::Io { path: path.clone(), cause });
        let data = match (ts.type_char(), ts.size_field()) {
            (TypeChar::Int, 1) => conv(file.into_vec::<i8>().map(|v| v.into_iter().map(i64::from).collect()))?,
            (TypeChar::Int, 2) => conv(file.into_vec::<i16>().map(|v| v.into_iter().map(i64::from).collect()))?,
            (TypeChar::Int, 4) => conv(file.into_vec::<i32>().map(|v| v.into_iter().map(i64::from).collect()))?,
            (TypeChar::Int, 8) => conv(file.into_vec::<i64>())?,
            (TypeChar::Uint, 1) => conv(file.into_vec::<u8>().map(|v| v.into_iter().map(i64::from).collect()))?,
            (TypeChar::Uint, 2) => conv(file.into_vec::<u16>().map(|v| v.into_iter().map(i64::from).collect()))?,
            (TypeChar::Uint, 4) => conv(file.into_vec::<u32>().map(|v| v.into_iter().map(i64::from).collect()))?,
            (TypeChar::Uint, 8) => {
                conv(file.into_vec::<u64>().map(|v| v.into_iter().map(|x| x.min(i64::MAX as u64) as i64).collect()))?
            }
            _ => {
                return Err(NpzError::DType {
                    path,
                    key: key.into(),
                    found: ts.to_string(),
                    expected: "an integer dtype".into(),
                })
            }
        };
        Ok(Some(Array { shape, data }))
    }

    /// Reads a bool array (or an integer array of 0/1).
    pub fn bools(&mut self, key: &str) -> Result<Option<Array<bool>>, NpzError> {
        let path = self.path.clone();
        let Some((shape, ts, file)) = self.open_key(key)? else { return Ok(None) };
        if ts.type_char() == TypeChar::Bool {
            let data = file.into_vec::<bool>().map_err(|cause| NpzError::Io { path, cause })?;
            return Ok(Some(Array { shape, data }));
        }
        drop(file);
        let ints = self.ints(key)?.expect("key was present");
        Ok(Some(Array { shape, data: ints.data.into_iter().map(|v| v != 0).collect() }))
    }

    /// Reads a unicode string array (numpy `<U`).
    pub fn strings(&mut self, key: &str) -> Result<Option<Array<String>>, NpzError> {
        let path = self.path.clone();
        let Some((shape, ts, file)) = self.open_key(key)? else { return Ok(None) };
        if ts.type_char() != TypeChar::UnicodeStr {
            return Err(NpzError::DType {
                path,
                key: key.into(),
                found: ts.to_string(),
                expected: "a unicode string dtype (<U)".into(),
            });
        }
        let data = file.into_vec::<String>().map_err(|cause| NpzError::Io { path, cause })?;
        Ok(Some(Array { shape, data }))
    }

    /// Reads a scalar or one-element string (e.g. `np.array("y")`).
    pub fn string(&mut self, key: &str) -> Result<Option<String>, NpzError> {
        match self.strings(key)? {
            None => Ok(None),
            Some(a) if a.data.len() == 1 => Ok(a.data.into_iter().next()),
            Some(a) => Err(self.shape_error(key, &a.shape, &[])),
        }
    }

    /// Like [`Self::floats`], but the key must exist.
    pub fn require_floats(&mut self, key: &str) -> Result<Array<f64>, NpzError> {
        self.floats(key)?.ok_or_else(|| self.missing(key))
    }

    /// Like [`Self::ints`], but the key must exist.
    pub fn require_ints(&mut self, key: &str) -> Result<Array<i64>, NpzError> {
        self.ints(key)?.ok_or_else(|| self.missing(key))
    }

    /// The error for a missing key.
    pub fn missing(&self, key: &str) -> NpzError {
        NpzError::Missing { path: self.path.clone(), key: key.into() }
    }

    /// The error for a wrong shape.
    pub fn shape_error(&self, key: &str, found: &[usize], expected: &[Option<usize>]) -> NpzError {
        NpzError::Shape {
            path: self.path.clone(),
            key: key.into(),
            found: Shape(found.iter().map(|&d| Some(d)).collect()),
            expected: Shape(expected.to_vec()),
        }
    }

    /// Checks a shape against an expectation (`None` = any size).
    pub fn check_shape(&self, key: &str, found: &[usize], expected: &[Option<usize>]) -> Result<(), NpzError> {
        let ok = found.len() == expected.len() && found.iter().zip(expected).all(|(f, e)| e.is_none_or(|e| e == *f));
        if ok {
            Ok(())
        } else {
            Err(self.shape_error(key, found, expected))
        }
    }

    /// An error about the content of a key.
    pub fn invalid(&self, key: &str, message: impl Into<String>) -> NpzError {
        NpzError::Invalid { path: self.path.clone(), key: key.into(), message: message.into() }
    }

    /// Every value of `key` within ±`limit`; `what` says why in the error (finite
    /// values far outside what the data can mean overflow later computations).
    pub fn check_within(&self, key: &str, data: &[f64], limit: f64, what: &str) -> Result<(), NpzError> {
        match data.iter().position(|x| x.abs() > limit) {
            Some(i) => {
                Err(self.invalid(key, format!("value {:e} at flat index {i}; {what} stay within ±{limit:e}", data[i])))
            }
            None => Ok(()),
        }
    }
}

enum Data {
    F32(Vec<f32>),
    F64(Vec<f64>),
    I64(Vec<i64>),
    Bool(Vec<bool>),
    Str(Vec<String>),
}

/// Collects arrays and writes them as one `.npz` archive, atomically.
#[derive(Default)]
pub struct NpzOut {
    arrays: Vec<(String, Vec<u64>, Data)>,
}

impl NpzOut {
    /// An empty archive.
    pub fn new() -> Self {
        Self::default()
    }

    fn push(&mut self, key: &str, shape: &[usize], len: usize, data: Data) -> &mut Self {
        assert_eq!(
            shape.iter().product::<usize>(),
            len,
            "npz array '{key}': shape {shape:?} does not match {len} elements"
        );
        self.arrays.push((key.to_string(), shape.iter().map(|&d| d as u64).collect(), data));
        self
    }

    /// Adds a float32 array.
    pub fn f32(&mut self, key: &str, shape: &[usize], data: Vec<f32>) -> &mut Self {
        let n = data.len();
        self.push(key, shape, n, Data::F32(data))
    }

    /// Adds a float64 array.
    pub fn f64(&mut self, key: &str, shape: &[usize], data: Vec<f64>) -> &mut Self {
        let n = data.len();
        self.push(key, shape, n, Data::F64(data))
    }

    /// Adds an int64 array.
    pub fn i64(&mut self, key: &str, shape: &[usize], data: Vec<i64>) -> &mut Self {
        let n = data.len();
        self.push(key, shape, n, Data::I64(data))
    }

    /// Adds a bool array.
    pub fn bool(&mut self, key: &str, shape: &[usize], data: Vec<bool>) -> &mut Self {
        let n = data.len();
        self.push(key, shape, n, Data::Bool(data))
    }

    /// Adds a unicode string array.
    pub fn strings(&mut self, key: &str, shape: &[usize], data: Vec<String>) -> &mut Self {
        let n = data.len();
        self.push(key, shape, n, Data::Str(data))
    }

    /// Adds a scalar string.
    pub fn string(&mut self, key: &str, value: &str) -> &mut Self {
        self.push(key, &[], 1, Data::Str(vec![value.to_string()]))
    }

    /// Writes the archive (deflate-compressed) atomically (`empose_io::write_atomic_file`).
    pub fn write_atomic(&self, path: impl AsRef<Path>) -> Result<(), NpzError> {
        empose_io::write_atomic_file(path.as_ref(), |file| {
            let mut inner = self.write_to(BufWriter::new(file))?;
            inner.flush()
        })
        .map_err(|cause| NpzError::Write { cause })
    }

    /// The archive's bytes, exactly as [`Self::write_atomic`] would write them
    /// (the same arrays always give the same bytes).
    pub fn to_bytes(&self) -> Vec<u8> {
        self.write_to(io::Cursor::new(Vec::new())).expect("writing an archive to memory cannot fail").into_inner()
    }

    fn write_to<W: io::Write + io::Seek>(&self, sink: W) -> io::Result<W> {
        let mut npz = NpzWriter::new(sink);
        // A fixed entry time (1980-01-01, zip's epoch) instead of the clock, so that
        // the same arrays always give the same bytes.
        let options = zip::write::FileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .last_modified_time(zip::DateTime::default());
        for (key, shape, data) in &self.arrays {
            write_array(&mut npz, key, shape, data, options)?;
        }
        npz.zip_writer().finish().map_err(io::Error::other)
    }
}

fn write_array<W: io::Write + io::Seek>(
    npz: &mut NpzWriter<W>,
    key: &str,
    shape: &[u64],
    data: &Data,
    options: zip::write::FileOptions,
) -> io::Result<()> {
    match data {
        Data::F32(v) => {
            let mut w = npz.array::<f32>(key, options)?.default_dtype().shape(shape).begin_nd()?;
            w.extend(v.iter().copied())?;
            w.finish()
        }
        Data::F64(v) => {
            let mut w = npz.array::<f64>(key, options)?.default_dtype().shape(shape).begin_nd()?;
            w.extend(v.iter().copied())?;
            w.finish()
        }
        Data::I64(v) => {
            let mut w = npz.array::<i64>(key, options)?.default_dtype().shape(shape).begin_nd()?;
            w.extend(v.iter().copied())?;
            w.finish()
        }
        Data::Bool(v) => {
            let mut w = npz.array::<bool>(key, options)?.default_dtype().shape(shape).begin_nd()?;
            w.extend(v.iter().copied())?;
            w.finish()
        }
        Data::Str(v) => {
            let width = v.iter().map(|s| s.chars().count()).max().unwrap_or(0).max(1);
            let ts: TypeStr = format!("<U{width}").parse().map_err(io::Error::other)?;
            let mut w = npz.array::<str>(key, options)?.dtype(DType::Plain(ts)).shape(shape).begin_nd()?;
            for s in v {
                w.push(s.as_str())?;
            }
            w.finish()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_declared_shape_past_the_limit_is_refused_unread() {
        // A few hundred bytes that declare 3 x 10^8 float64 values (2.4 GB).
        let mut bytes = Vec::new();
        {
            let mut zip = zip::ZipWriter::new(io::Cursor::new(&mut bytes));
            zip.start_file("poses.npy", zip::write::FileOptions::default()).unwrap();
            let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (300000000,), }";
            let pad = 64 - (10 + header.len() + 1) % 64;
            let mut npy = b"\x93NUMPY\x01\x00".to_vec();
            npy.extend(((header.len() + pad + 1) as u16).to_le_bytes());
            npy.extend(header.as_bytes());
            npy.extend(std::iter::repeat_n(b' ', pad));
            npy.push(b'\n');
            npy.extend([0u8; 64]);
            io::Write::write_all(&mut zip, &npy).unwrap();
            zip.finish().unwrap();
        }
        let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        let mut r = NpzReader::from_bytes("bomb.npz", leaked).unwrap();
        let err = r.floats("poses").unwrap_err().to_string();
        assert!(err.starts_with("bomb.npz: key 'poses'") && err.contains("more than 134217728 values"), "{err}");
    }

    #[test]
    fn round_trip_all_dtypes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.npz");
        let mut out = NpzOut::new();
        out.f32("a", &[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.5])
            .f64("b", &[2], vec![0.25, -1e300])
            .i64("c", &[3], vec![-1, 0, 4_294_967_295])
            .bool("d", &[2], vec![true, false])
            .strings("e", &[2], vec!["Hips".into(), "Левый".into()])
            .string("s", "y");
        out.write_atomic(&path).unwrap();
        let mut r = NpzReader::open(&path).unwrap();
        let a = r.require_floats("a").unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.data[5], 6.5);
        assert_eq!(r.require_floats("b").unwrap().data, vec![0.25, -1e300]);
        assert_eq!(r.require_ints("c").unwrap().data, vec![-1, 0, 4_294_967_295]);
        assert_eq!(r.bools("d").unwrap().unwrap().data, vec![true, false]);
        assert_eq!(r.strings("e").unwrap().unwrap().data, vec!["Hips".to_string(), "Левый".to_string()]);
        assert_eq!(r.string("s").unwrap().as_deref(), Some("y"));
        assert!(r.floats("zzz").unwrap().is_none());
        assert!(matches!(r.require_floats("zzz"), Err(NpzError::Missing { .. })));
        assert!(matches!(r.strings("a"), Err(NpzError::DType { .. })));
    }

    #[test]
    fn the_same_arrays_give_the_same_bytes_on_disk_and_in_memory() {
        let dir = tempfile::tempdir().unwrap();
        let mut out = NpzOut::new();
        out.f64("b", &[2], vec![0.25, -1.0]).string("s", "y");
        out.write_atomic(dir.path().join("a.npz")).unwrap();
        // Entries carry zip's epoch, not the clock: a later write is identical.
        std::thread::sleep(std::time::Duration::from_millis(2100));
        out.write_atomic(dir.path().join("b.npz")).unwrap();
        let a = std::fs::read(dir.path().join("a.npz")).unwrap();
        assert_eq!(a, std::fs::read(dir.path().join("b.npz")).unwrap());
        assert_eq!(a, out.to_bytes());
        let mut r = NpzReader::from_bytes("<memory>", out.to_bytes()).unwrap();
        assert_eq!(r.require_floats("b").unwrap().data, vec![0.25, -1.0]);
    }

    #[test]
    fn nan_is_refused_with_key_and_index() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("n.npz");
        NpzOut::new().f64("x", &[3], vec![0.0, f64::NAN, 1.0]).write_atomic(&path).unwrap();
        let err = NpzReader::open(&path).unwrap().floats("x").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("'x'") && msg.contains("index 1"), "{msg}");
    }

    #[test]
    fn shape_messages_name_found_and_expected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.npz");
        NpzOut::new().f64("x", &[3, 2], vec![0.0; 6]).write_atomic(&path).unwrap();
        let r = NpzReader::open(&path).unwrap();
        let e = r.check_shape("x", &[3, 2], &[Some(3), Some(3)]).unwrap_err().to_string();
        assert!(e.contains("(3, 2)") && e.contains("(3, 3)"), "{e}");
        assert!(r.check_shape("x", &[3, 2], &[None, Some(2)]).is_ok());
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = NpzReader::open("/nonexistent/x.npz").err().unwrap().to_string();
        assert!(e.contains("/nonexistent/x.npz"), "{e}");
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("g.npz");
        std::fs::write(&path, b"not a zip at all").unwrap();
        assert!(NpzReader::open(&path).is_err());
    }
}
