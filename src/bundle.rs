//! The model bundle (design §4): ONE read-only file that the service memory-maps.
//!
//! # On-disk layout
//!
//! The file is a plain [safetensors](https://docs.rs/safetensors) file, so any safetensors
//! reader can list and load its arrays:
//!
//! ```text
//! offset 0      u64 little-endian N = header length in bytes (a multiple of 8)
//! offset 8      N bytes of UTF-8 JSON, padded with spaces to the multiple of 8:
//!                 {"__metadata__":{"facesynth":"<manifest>"},
//!                  "<array name>":{"dtype":"F64","shape":[..],"data_offsets":[begin,end]}, ...}
//! offset 8+N    the arrays' bytes, little-endian, C order, back to back, no gaps;
//!               data_offsets are relative to 8+N; the file ends exactly at the last `end`.
//! ```
//!
//! Arrays are laid out by descending element size, then by name (f64 first, then u32
//! and f32), so, since 8+N is a multiple of 8 and every array's byte length is a multiple
//! of its element size, every array starts at a file offset that is a multiple of its
//! element size (every f64 array, and the first 4-byte array, at a multiple of 8). The
//! mapping starts on a page boundary, so the typed views need no copy; the cast is
//! checked all the same and a misaligned array is an error, never undefined behaviour.
//!
//! `<manifest>` is a JSON object written in this fixed key order:
//!
//! ```text
//! {"magic":"facesynth-bundle","format_version":1,"id":"<64 hex digits>","model":<caller manifest>}
//! ```
//!
//! where `<caller manifest>` is the caller's JSON with object keys sorted (canonical form).
//!
//! # Bundle id
//!
//! `id` is the BLAKE3 hash (hex) of, in order: the domain string `facesynth-bundle/<version>`,
//! the canonical caller-manifest bytes, then for every array in name order its name, dtype,
//! shape and bytes (each variable-length item preceded by its length as u64 LE). It is the
//! content hash, not a hash of the file: same content gives the same id and the same bytes.
//! [`Bundle::open`] recomputes it, so a flipped bit anywhere in the data or the manifest
//! is refused at start.
//!
//! # Cost of opening (measured by the ignored test `measure_open_100mb`)
//!
//! 100 MB, warm page cache, 2 cores: [`Bundle::open`] about 20 ms (almost all of it hashing),
//! [`Bundle::open_unverified`] about 0.1 ms. Details in that test's doc comment.

use std::collections::{BTreeMap, HashMap};
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use memmap2::Mmap;
use safetensors::tensor::{Dtype, SafeTensors, View};
use serde_json::Value;

#[cfg(target_endian = "big")]
compile_error!(
    "facesynth bundles are little-endian and are viewed without copying: a little-endian target is required"
);

/// Version of the on-disk format written by [`BundleWriter`] and accepted by [`Bundle::open`].
pub const FORMAT_VERSION: u32 = 1;
/// Value of the manifest's `magic` field.
pub const MAGIC: &str = "facesynth-bundle";
/// Key of the manifest in the safetensors `__metadata__` map.
const METADATA_KEY: &str = "facesynth";
/// Every bundle's file starts, after the 8-byte header length, with these bytes
/// (safetensors writes `__metadata__` first; a test checks it).
const HEADER_PREFIX: &str = r#"{"__metadata__":{"facesynth":"{\"magic\":\"facesynth-bundle\","#;
/// safetensors refuses longer headers.
const MAX_HEADER_BYTES: u64 = 100_000_000;
/// Arrays larger than this are hashed on all cores.
const PARALLEL_HASH_BYTES: usize = 1 << 20;

const REBUILD: &str = "rebuild it with `facesynth build` (or copy a good one over it)";

/// Why a bundle could not be written, opened or read.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    #[error("bundle {path}: {source}; check that the path exists and is readable (or its folder writable)")]
    Io { path: PathBuf, source: std::io::Error },
    #[error(
        "bundle {path} is truncated: it is {actual} bytes but its header declares {expected}; \
         the build or the copy was cut short: {REBUILD}"
    )]
    Truncated { path: PathBuf, expected: u64, actual: u64 },
    #[error("{path} is not a facesynth bundle ({reason}); pass a file made by `facesynth build`, or {REBUILD}")]
    NotABundle { path: PathBuf, reason: String },
    #[error(
        "bundle {path} has format version {found}, this program reads version {expected}; \
         rebuild it with this version's `facesynth build`, or run the facesynth that built it"
    )]
    WrongVersion { path: PathBuf, found: u64, expected: u32 },
    #[error(
        "bundle {path} is corrupt: its content hashes to {found} but its header says {expected}; \
         the file was damaged on disk or in transit: {REBUILD}"
    )]
    Checksum { path: PathBuf, expected: String, found: String },
    #[error("bundle {path} has no array `{name}`; it was built by a program that does not match this one: {REBUILD}")]
    MissingArray { path: PathBuf, name: String },
    #[error(
        "bundle {path}: array `{name}` is {found}, expected {expected}; \
         it was built by a program that does not match this one: {REBUILD}"
    )]
    WrongDtypeOrShape { path: PathBuf, name: String, expected: String, found: String },
    #[error(
        "bundle {path}: array `{name}` starts at file offset {offset}, not aligned for {dtype}, so it cannot be \
         viewed without a copy; the file was not written by `facesynth build`: {REBUILD}"
    )]
    Misaligned { path: PathBuf, name: String, dtype: String, offset: usize },
}

/// One array as the writer holds it: little-endian bytes.
struct Array {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl View for &Array {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

/// Collects a manifest and named arrays, then writes them as one bundle file.
pub struct BundleWriter {
    manifest: Value,
    arrays: BTreeMap<String, Array>,
    format_version: u32,
}

impl BundleWriter {
    /// A writer for a bundle whose model metadata is `manifest` (any JSON value).
    pub fn new(manifest: Value) -> Self {
        BundleWriter { manifest, arrays: BTreeMap::new(), format_version: FORMAT_VERSION }
    }

    /// Adds an f32 array. Panics if `shape` does not hold `data.len()` elements or the name is taken.
    pub fn add_f32(&mut self, name: &str, shape: &[usize], data: &[f32]) {
        self.add(name, Dtype::F32, shape, data.len(), bytemuck::cast_slice(data));
    }

    /// Adds an f64 array. Panics if `shape` does not hold `data.len()` elements or the name is taken.
    pub fn add_f64(&mut self, name: &str, shape: &[usize], data: &[f64]) {
        self.add(name, Dtype::F64, shape, data.len(), bytemuck::cast_slice(data));
    }

    /// Adds a u32 array. Panics if `shape` does not hold `data.len()` elements or the name is taken.
    pub fn add_u32(&mut self, name: &str, shape: &[usize], data: &[u32]) {
        self.add(name, Dtype::U32, shape, data.len(), bytemuck::cast_slice(data));
    }

    /// Adds a u8 array (8-bit images). Panics if `shape` does not hold `data.len()` elements or the name is taken.
    pub fn add_u8(&mut self, name: &str, shape: &[usize], data: &[u8]) {
        self.add(name, Dtype::U8, shape, data.len(), data);
    }

    fn add(&mut self, name: &str, dtype: Dtype, shape: &[usize], len: usize, bytes: &[u8]) {
        let elements = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        assert_eq!(
            elements,
            Some(len),
            "bundle array `{name}`: shape {shape:?} does not hold the {len} elements given"
        );
        assert!(!name.is_empty() && name != "__metadata__", "bundle array name `{name}` is reserved or empty");
        assert!(!self.arrays.contains_key(name), "bundle array `{name}` added twice");
        self.arrays.insert(name.to_string(), Array { dtype, shape: shape.to_vec(), bytes: bytes.to_vec() });
    }

    /// Writes atomically (temp file in the same folder + fsync + rename). Deterministic: same inputs → byte-identical
    /// file (sorted names, no timestamps). The content hash (blake3 over the array bytes and the caller manifest,
    /// canonical order) is the bundle id, stored in the header. Returns the id.
    ///
    /// A process that has the previous file at `path` mapped keeps seeing the previous file.
    pub fn write(&self, path: &Path) -> Result<String, BundleError> {
        let io = |source| BundleError::Io { path: path.to_path_buf(), source };
        let model = serde_json::to_string(&canonical(&self.manifest)).map_err(|e| io(e.into()))?;
        let id = content_hash(
            self.format_version,
            model.as_bytes(),
            self.arrays.iter().map(|(name, a)| (name.as_str(), a.dtype, a.shape.as_slice(), a.bytes.as_slice())),
        );
        let manifest = format!(
            r#"{{"magic":{},"format_version":{},"id":"{id}","model":{model}}}"#,
            serde_json::to_string(MAGIC).expect("a string serializes"),
            self.format_version,
        );
        let metadata = HashMap::from([(METADATA_KEY.to_string(), manifest)]);
        let bytes = safetensors::serialize(self.arrays.iter().map(|(name, a)| (name.as_str(), a)), Some(metadata))
            .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string())))?;
        debug_assert!(bytes[8..].starts_with(HEADER_PREFIX.as_bytes()));
        write_atomically(path, &bytes).map_err(io)?;
        Ok(id)
    }
}

/// Writes `bytes` to a fresh temp file beside `path`, syncs it, renames it over `path`, syncs the folder.
fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let file_name = path.file_name().ok_or_else(|| std::io::Error::other("the path names no file"))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        file_name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut f = OpenOptions::new().write(true).create_new(true).open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)?;
        // Make the rename itself durable; not every platform can sync a folder, which is harmless.
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// `v` with every object's keys in sorted order (whatever serde_json's map type).
fn canonical(v: &Value) -> Value {
    match v {
        Value::Object(m) => {
            let mut keys: Vec<&String> = m.keys().collect();
            keys.sort();
            Value::Object(keys.into_iter().map(|k| (k.clone(), canonical(&m[k]))).collect())
        }
        Value::Array(a) => Value::Array(a.iter().map(canonical).collect()),
        other => other.clone(),
    }
}

/// The bundle id: see the module doc. `arrays` must come in name order.
fn content_hash<'a>(
    version: u32,
    model: &[u8],
    arrays: impl ExactSizeIterator<Item = (&'a str, Dtype, &'a [usize], &'a [u8])>,
) -> String {
    fn item(h: &mut blake3::Hasher, bytes: &[u8]) {
        h.update(&(bytes.len() as u64).to_le_bytes());
        if bytes.len() >= PARALLEL_HASH_BYTES {
            h.update_rayon(bytes);
        } else {
            h.update(bytes);
        }
    }
    let mut h = blake3::Hasher::new();
    item(&mut h, format!("{MAGIC}/{version}").as_bytes());
    item(&mut h, model);
    h.update(&(arrays.len() as u64).to_le_bytes());
    for (name, dtype, shape, bytes) in arrays {
        item(&mut h, name.as_bytes());
        item(&mut h, format!("{dtype:?}").as_bytes());
        h.update(&(shape.len() as u64).to_le_bytes());
        for &d in shape {
            h.update(&(d as u64).to_le_bytes());
        }
        item(&mut h, bytes);
    }
    h.finalize().to_hex().to_string()
}

/// Where one array lives in the mapping (absolute file offsets).
#[derive(Debug)]
struct Entry {
    dtype: Dtype,
    shape: Vec<usize>,
    start: usize,
    end: usize,
}

/// An open, validated bundle. The arrays stay in the mapping; views borrow from it.
/// `Send + Sync`: share one behind an `Arc`.
pub struct Bundle {
    path: PathBuf,
    mmap: Mmap,
    manifest: Value,
    id: String,
    arrays: BTreeMap<String, Entry>,
}

impl std::fmt::Debug for Bundle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bundle")
            .field("path", &self.path)
            .field("id", &self.id)
            .field("bytes", &self.mmap.len())
            .field("arrays", &self.arrays.len())
            .finish()
    }
}

impl Bundle {
    /// Maps the file, parses ONLY the header (no array is copied), checks magic, version, declared sizes against
    /// the file length (truncation), and the blake3 hash of the data (corruption).
    pub fn open(path: &Path) -> Result<Bundle, BundleError> {
        Self::open_inner(path, true)
    }

    /// Same as [`Bundle::open`] but skips hashing the data (for callers that verified this file before); the
    /// structure (magic, version, sizes, table) is still checked.
    pub fn open_unverified(path: &Path) -> Result<Bundle, BundleError> {
        Self::open_inner(path, false)
    }

    fn open_inner(path: &Path, verify: bool) -> Result<Bundle, BundleError> {
        let pb = || path.to_path_buf();
        let io = |source| BundleError::Io { path: pb(), source };
        let not = |reason: String| BundleError::NotABundle { path: pb(), reason };
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        if len == 0 {
            return Err(not("the file is empty".into()));
        }
        if len < 8 {
            return Err(BundleError::Truncated { path: pb(), expected: 8, actual: len });
        }
        // SAFETY: the mapping is read-only and bundles are replaced by rename, never rewritten in place,
        // so the mapped bytes do not change under us (a process that truncates the file in place
        // breaks that contract, as for any mapped file).
        let mmap = unsafe { Mmap::map(&file) }.map_err(io)?;
        let buf: &[u8] = &mmap;

        // 1. Header length and the fixed start of the header: tell "not ours" from "ours but cut".
        let n = u64::from_le_bytes(buf[..8].try_into().expect("8 bytes"));
        let avail = &buf[8..buf.len().min(8 + HEADER_PREFIX.len())];
        if !HEADER_PREFIX.as_bytes().starts_with(avail) {
            return Err(not("it does not start with a facesynth bundle header".into()));
        }
        if n > MAX_HEADER_BYTES {
            return Err(not(format!("its header length {n} is implausible")));
        }
        let header_end = n + 8;
        if header_end > len {
            return Err(BundleError::Truncated { path: pb(), expected: header_end, actual: len });
        }
        let header_end = header_end as usize;

        // 2. Our manifest: magic and version first, so a future format is named as such.
        let header =
            std::str::from_utf8(&buf[8..header_end]).map_err(|e| not(format!("its header is not UTF-8: {e}")))?;
        let header: Value =
            serde_json::from_str(header).map_err(|e| not(format!("its header is not valid JSON: {e}")))?;
        let manifest_str = header
            .get("__metadata__")
            .and_then(|m| m.get(METADATA_KEY))
            .and_then(Value::as_str)
            .ok_or_else(|| not(format!("its header has no `__metadata__.{METADATA_KEY}` manifest")))?;
        let mut wrapper: Value =
            serde_json::from_str(manifest_str).map_err(|e| not(format!("its manifest is not valid JSON: {e}")))?;
        if wrapper.get("magic").and_then(Value::as_str) != Some(MAGIC) {
            return Err(not(format!("its manifest's magic is not \"{MAGIC}\"")));
        }
        let version = wrapper
            .get("format_version")
            .and_then(Value::as_u64)
            .ok_or_else(|| not("its manifest has no format_version".into()))?;
        if version != u64::from(FORMAT_VERSION) {
            return Err(BundleError::WrongVersion { path: pb(), found: version, expected: FORMAT_VERSION });
        }
        let id = wrapper
            .get("id")
            .and_then(Value::as_str)
            .filter(|s| s.len() == 64 && s.bytes().all(|b| b.is_ascii_hexdigit()))
            .ok_or_else(|| not("its manifest has no 64-hex-digit id".into()))?
            .to_string();
        let manifest =
            wrapper.get_mut("model").map(Value::take).ok_or_else(|| not("its manifest has no model".into()))?;
        // The exact bytes the writer hashed (re-serializing parsed floats need not reproduce them).
        let raw_model = manifest_str
            .find(r#","model":"#)
            .map(|i| &manifest_str[i + r#","model":"#.len()..manifest_str.len() - 1])
            .ok_or_else(|| not("its manifest is not in the written layout".into()))?;

        // 3. Declared data size against the file length, then safetensors' own validation of the table.
        let mut declared = 0u64;
        for (name, info) in header.as_object().expect("parsed as an object above") {
            if name == "__metadata__" {
                continue;
            }
            let end = info.get("data_offsets").and_then(|o| o.get(1)).and_then(Value::as_u64);
            let end = end.ok_or_else(|| not(format!("array `{name}` has no data_offsets")))?;
            declared = declared.max(end);
        }
        let expected = (header_end as u64).saturating_add(declared);
        if expected > len {
            return Err(BundleError::Truncated { path: pb(), expected, actual: len });
        }
        if expected < len {
            return Err(not(format!("it has {} bytes after its last array", len - expected)));
        }
        let (_, metadata) =
            SafeTensors::read_metadata(buf).map_err(|e| not(format!("its array table is invalid: {e}")))?;
        let mut arrays = BTreeMap::new();
        for (name, info) in metadata.tensors() {
            let (s, e) = info.data_offsets;
            arrays.insert(
                name,
                Entry { dtype: info.dtype, shape: info.shape.clone(), start: header_end + s, end: header_end + e },
            );
        }

        // 4. Content hash.
        if verify {
            let found = content_hash(
                version as u32,
                raw_model.as_bytes(),
                arrays.iter().map(|(name, a)| (name.as_str(), a.dtype, a.shape.as_slice(), &buf[a.start..a.end])),
            );
            if found != id {
                return Err(BundleError::Checksum { path: pb(), expected: id, found });
            }
        }
        Ok(Bundle { path: pb(), mmap, manifest, id, arrays })
    }

    /// The bundle id (content hash, 64 hex digits).
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The model metadata the writer was given (keys in sorted order).
    pub fn manifest(&self) -> &Value {
        &self.manifest
    }

    /// The array names, sorted.
    pub fn names(&self) -> Vec<&str> {
        self.arrays.keys().map(String::as_str).collect()
    }

    /// The file this bundle was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The mapped file's bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.mmap
    }

    /// Zero-copy view of an f32 array: its shape and its elements (C order).
    pub fn f32(&self, name: &str) -> Result<(&[usize], &[f32]), BundleError> {
        self.view(name, Dtype::F32)
    }

    /// Zero-copy view of an f64 array: its shape and its elements (C order).
    pub fn f64(&self, name: &str) -> Result<(&[usize], &[f64]), BundleError> {
        self.view(name, Dtype::F64)
    }

    /// Zero-copy view of a u32 array: its shape and its elements (C order).
    pub fn u32(&self, name: &str) -> Result<(&[usize], &[u32]), BundleError> {
        self.view(name, Dtype::U32)
    }

    /// Zero-copy view of a u8 array: its shape and its elements (C order).
    pub fn u8(&self, name: &str) -> Result<(&[usize], &[u8]), BundleError> {
        self.view(name, Dtype::U8)
    }

    fn view<T: bytemuck::Pod>(&self, name: &str, dtype: Dtype) -> Result<(&[usize], &[T]), BundleError> {
        let e = self
            .arrays
            .get(name)
            .ok_or_else(|| BundleError::MissingArray { path: self.path.clone(), name: name.to_string() })?;
        if e.dtype != dtype {
            return Err(BundleError::WrongDtypeOrShape {
                path: self.path.clone(),
                name: name.to_string(),
                expected: format!("{dtype:?}"),
                found: format!("{:?} {:?}", e.dtype, e.shape),
            });
        }
        let data = bytemuck::try_cast_slice(&self.mmap[e.start..e.end]).map_err(|_| BundleError::Misaligned {
            path: self.path.clone(),
            name: name.to_string(),
            dtype: format!("{dtype:?}"),
            offset: e.start,
        })?;
        Ok((&e.shape, data))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use serde_json::json;

    fn scratch(name: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        (dir, path)
    }

    fn sample_manifest() -> Value {
        json!({"name": "test model", "features": ["eyes", "nose", "mouth"], "sd": [1.5, 0.1, 1e-300],
               "nested": {"z": 1, "a": {"y": null, "b": true}}})
    }

    fn sample() -> BundleWriter {
        let mut w = BundleWriter::new(sample_manifest());
        w.add_f64("mean", &[2, 3], &[1.0, -2.5, 3.25, f64::MAX, f64::MIN_POSITIVE, 0.1]);
        w.add_f64("scalar", &[], &[std::f64::consts::PI]);
        w.add_f32("basis", &[3], &[0.5, -1.0, 7.0]); // odd length: the next 4-byte array is 4-aligned
        w.add_f32("texture", &[2, 2, 1], &[0.0, 1.0, f32::EPSILON, -0.0]);
        w.add_u32("faces", &[2, 3], &[0, 1, 2, 2, 3, u32::MAX]);
        w.add_u32("empty", &[0, 3], &[]);
        w.add_u8("image", &[1, 3], &[0, 128, 255]);
        w
    }

    fn write_sample(path: &Path) -> String {
        sample().write(path).unwrap()
    }

    fn ptr_in<T>(b: &Bundle, s: &[T]) -> bool {
        let base = b.bytes().as_ptr() as usize;
        let p = s.as_ptr() as usize;
        p >= base && p + std::mem::size_of_val(s) <= base + b.bytes().len()
    }

    #[test]
    fn round_trip_all_dtypes_and_manifest() {
        let (_d, path) = scratch("m.bundle");
        let id = write_sample(&path);
        let b = Bundle::open(&path).unwrap();
        assert_eq!(b.id(), id);
        assert_eq!(id.len(), 64);
        assert_eq!(b.manifest(), &sample_manifest());
        assert_eq!(b.names(), vec!["basis", "empty", "faces", "image", "mean", "scalar", "texture"]);
        let (s, v) = b.f64("mean").unwrap();
        assert_eq!((s, v), (&[2usize, 3][..], &[1.0, -2.5, 3.25, f64::MAX, f64::MIN_POSITIVE, 0.1][..]));
        assert_eq!(b.f64("scalar").unwrap(), (&[][..], &[std::f64::consts::PI][..]));
        assert_eq!(b.f32("basis").unwrap(), (&[3usize][..], &[0.5f32, -1.0, 7.0][..]));
        let (s, v) = b.f32("texture").unwrap();
        assert_eq!(s, &[2, 2, 1]);
        assert_eq!(
            v.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            [0.0f32, 1.0, f32::EPSILON, -0.0].map(f32::to_bits)
        );
        assert_eq!(b.u32("faces").unwrap(), (&[2usize, 3][..], &[0u32, 1, 2, 2, 3, u32::MAX][..]));
        assert_eq!(b.u32("empty").unwrap(), (&[0usize, 3][..], &[][..]));
        assert_eq!(b.u8("image").unwrap(), (&[1usize, 3][..], &[0u8, 128, 255][..]));
        // The unverified open sees the same thing.
        let u = Bundle::open_unverified(&path).unwrap();
        assert_eq!((u.id(), u.manifest(), u.names()), (b.id(), b.manifest(), b.names()));
        // It is a plain safetensors file, header first with our manifest.
        let bytes = fs::read(&path).unwrap();
        assert!(bytes[8..].starts_with(HEADER_PREFIX.as_bytes()), "{}", String::from_utf8_lossy(&bytes[8..120]));
        let st = SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(st.len(), 7);
        assert_eq!(st.tensor("faces").unwrap().dtype(), Dtype::U32);
    }

    #[test]
    fn views_are_zero_copy_and_aligned() {
        let (_d, path) = scratch("m.bundle");
        write_sample(&path);
        let b = Bundle::open(&path).unwrap();
        for name in ["mean", "scalar"] {
            let v = b.f64(name).unwrap().1;
            assert!(ptr_in(&b, v) && v.as_ptr().align_offset(8) == 0);
        }
        for name in ["basis", "texture"] {
            let v = b.f32(name).unwrap().1;
            assert!(ptr_in(&b, v) && v.as_ptr().align_offset(4) == 0);
        }
        assert!(ptr_in(&b, b.u32("faces").unwrap().1));
        // The data section starts 8-aligned in the file; so does the mapping.
        let n = u64::from_le_bytes(b.bytes()[..8].try_into().unwrap()) as usize;
        assert_eq!((8 + n) % 8, 0);
        assert_eq!(b.bytes().as_ptr().align_offset(8), 0);
    }

    #[test]
    fn wrong_names_and_types_are_errors() {
        let (_d, path) = scratch("m.bundle");
        write_sample(&path);
        let b = Bundle::open(&path).unwrap();
        let e = b.f32("nope").unwrap_err();
        assert!(matches!(e, BundleError::MissingArray { ref name, .. } if name == "nope"), "{e}");
        assert!(e.to_string().contains("facesynth build"));
        let e = b.f32("mean").unwrap_err();
        assert!(matches!(e, BundleError::WrongDtypeOrShape { .. }), "{e}");
        assert!(e.to_string().contains("F64 [2, 3]"), "{e}");
        assert!(matches!(b.u32("basis"), Err(BundleError::WrongDtypeOrShape { .. })));
        assert!(matches!(b.f64("faces"), Err(BundleError::WrongDtypeOrShape { .. })));
    }

    #[test]
    #[should_panic(expected = "does not hold")]
    fn shape_mismatch_panics() {
        BundleWriter::new(json!({})).add_f32("x", &[2, 2], &[1.0; 3]);
    }

    #[test]
    #[should_panic(expected = "added twice")]
    fn duplicate_name_panics() {
        let mut w = BundleWriter::new(json!({}));
        w.add_u32("x", &[1], &[1]);
        w.add_f32("x", &[1], &[1.0]);
    }

    #[test]
    fn deterministic_and_content_addressed() {
        let (_d, path) = scratch("a.bundle");
        let other = path.with_file_name("b.bundle");
        let id1 = write_sample(&path);
        // Same content added in another order, manifest keys in another order.
        let mut w = BundleWriter::new(json!({"nested": {"a": {"b": true, "y": null}, "z": 1},
            "sd": [1.5, 0.1, 1e-300], "features": ["eyes", "nose", "mouth"], "name": "test model"}));
        w.add_u8("image", &[1, 3], &[0, 128, 255]);
        w.add_u32("empty", &[0, 3], &[]);
        w.add_u32("faces", &[2, 3], &[0, 1, 2, 2, 3, u32::MAX]);
        w.add_f32("texture", &[2, 2, 1], &[0.0, 1.0, f32::EPSILON, -0.0]);
        w.add_f32("basis", &[3], &[0.5, -1.0, 7.0]);
        w.add_f64("scalar", &[], &[std::f64::consts::PI]);
        w.add_f64("mean", &[2, 3], &[1.0, -2.5, 3.25, f64::MAX, f64::MIN_POSITIVE, 0.1]);
        let id2 = w.write(&other).unwrap();
        assert_eq!(id1, id2);
        assert_eq!(fs::read(&path).unwrap(), fs::read(&other).unwrap());
        assert_eq!(Bundle::open(&other).unwrap().id(), id1);

        // A different manifest → a different id.
        let mut w = sample();
        w.manifest["name"] = json!("another model");
        assert_ne!(w.write(&other).unwrap(), id1);
        // One changed array value → a different id.
        let mut w = BundleWriter::new(sample_manifest());
        for (name, a) in &sample().arrays {
            let mut bytes = a.bytes.clone();
            if name == "basis" {
                bytes[0] ^= 1;
            }
            w.arrays.insert(name.clone(), Array { dtype: a.dtype, shape: a.shape.clone(), bytes });
        }
        let id3 = w.write(&other).unwrap();
        assert_ne!(id3, id1);
        assert_eq!(Bundle::open(&other).unwrap().id(), id3);
        // The same bytes under another shape → a different id.
        let mut w = sample();
        w.arrays.get_mut("faces").unwrap().shape = vec![3, 2];
        assert_ne!(w.write(&other).unwrap(), id1);
        // No temp files are left behind.
        let left: Vec<_> = fs::read_dir(path.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left.len(), 2, "{left:?}");
    }

    #[test]
    fn truncated_files_are_refused_without_panic() {
        let (_d, path) = scratch("m.bundle");
        write_sample(&path);
        let bytes = fs::read(&path).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let cut = path.with_file_name("cut.bundle");
        let cuts = [1, 3, 7, 8, 9, 20, 8 + n / 2, 8 + n - 1, 8 + n, 8 + n + 1, 8 + n + 13, bytes.len() - 1];
        for at in cuts {
            fs::write(&cut, &bytes[..at]).unwrap();
            match Bundle::open(&cut) {
                Err(BundleError::Truncated { expected, actual, .. }) => {
                    assert_eq!(actual, at as u64);
                    assert!(expected > actual);
                }
                Err(BundleError::NotABundle { .. }) => {}
                other => panic!("cut at {at} of {}: {other:?}", bytes.len()),
            }
        }
        // Cuts after the header are always named as truncation, with the full length expected.
        for at in [8 + n, 8 + n + 13, bytes.len() - 1] {
            fs::write(&cut, &bytes[..at]).unwrap();
            let e = Bundle::open(&cut).unwrap_err();
            assert!(matches!(e, BundleError::Truncated { expected, .. } if expected == bytes.len() as u64), "{e}");
            assert!(e.to_string().contains("truncated"), "{e}");
        }
        // Trailing garbage is refused too.
        let mut longer = bytes.clone();
        longer.extend_from_slice(b"junk");
        fs::write(&cut, &longer).unwrap();
        assert!(matches!(Bundle::open(&cut), Err(BundleError::NotABundle { .. })));
    }

    #[test]
    fn flipped_bytes_fail_the_checksum() {
        let (_d, path) = scratch("m.bundle");
        write_sample(&path);
        let bytes = fs::read(&path).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let bad = path.with_file_name("bad.bundle");
        for at in [8 + n, 8 + n + 5, bytes.len() / 2 + n / 2, bytes.len() - 1] {
            let mut b = bytes.clone();
            b[at] ^= 0x10;
            fs::write(&bad, &b).unwrap();
            let e = Bundle::open(&bad).unwrap_err();
            assert!(matches!(e, BundleError::Checksum { .. }), "flip at {at}: {e}");
            assert!(e.to_string().contains("corrupt"));
            // Skipping the hash trusts the caller.
            assert!(Bundle::open_unverified(&bad).is_ok());
        }
        // A changed manifest value in the header (same length, still valid JSON) also fails.
        let text = String::from_utf8_lossy(&bytes[8..8 + n]).into_owned();
        let at = 8 + text.find("test model").unwrap();
        let mut b = bytes.clone();
        b[at] = b'b';
        fs::write(&bad, &b).unwrap();
        assert!(matches!(Bundle::open(&bad), Err(BundleError::Checksum { .. })));
    }

    #[test]
    fn other_versions_are_refused() {
        let (_d, path) = scratch("v2.bundle");
        let mut w = sample();
        w.format_version = 2;
        w.write(&path).unwrap();
        let e = Bundle::open(&path).unwrap_err();
        assert!(matches!(e, BundleError::WrongVersion { found: 2, expected: 1, .. }), "{e}");
        assert!(e.to_string().contains("version 2"), "{e}");
    }

    #[test]
    fn foreign_files_are_not_bundles() {
        let (_d, path) = scratch("x.bin");
        fs::write(&path, b"").unwrap();
        let e = Bundle::open(&path).unwrap_err();
        assert!(matches!(e, BundleError::NotABundle { .. }), "{e}");
        assert!(e.to_string().contains("empty"));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for len in [8, 9, 64, 1000, 4096, 100_000] {
            for _ in 0..20 {
                let bytes: Vec<u8> = (0..len).map(|_| rng.gen()).collect();
                fs::write(&path, &bytes).unwrap();
                let e = Bundle::open(&path).unwrap_err();
                assert!(matches!(e, BundleError::NotABundle { .. }), "{len} random bytes: {e}");
            }
        }
        // A plausible header length followed by noise.
        let mut bytes = 64u64.to_le_bytes().to_vec();
        bytes.extend((0..200).map(|_| rng.gen::<u8>()));
        fs::write(&path, &bytes).unwrap();
        assert!(matches!(Bundle::open(&path), Err(BundleError::NotABundle { .. })));
        // A valid safetensors file that is not ours.
        let a = Array { dtype: Dtype::F32, shape: vec![2], bytes: vec![0; 8] };
        fs::write(&path, safetensors::serialize([("x", &a)], None).unwrap()).unwrap();
        assert!(matches!(Bundle::open(&path), Err(BundleError::NotABundle { .. })));
        let meta = HashMap::from([("facesynth".to_string(), "{\"magic\":\"other\"}".to_string())]);
        fs::write(&path, safetensors::serialize([("x", &a)], Some(meta)).unwrap()).unwrap();
        assert!(matches!(Bundle::open(&path), Err(BundleError::NotABundle { .. })));
        // A missing file is an I/O error that name the path.
        let e = Bundle::open(&path.with_file_name("missing")).unwrap_err();
        assert!(matches!(e, BundleError::Io { .. }) && e.to_string().contains("missing"), "{e}");
    }

    #[test]
    fn rewriting_leaves_an_open_mapping_intact() {
        let (_d, path) = scratch("m.bundle");
        let old_id = write_sample(&path);
        let old = Bundle::open(&path).unwrap();
        let mut w = BundleWriter::new(json!({"name": "new"}));
        w.add_f64("mean", &[2, 3], &[9.0; 6]);
        let new_id = w.write(&path).unwrap();
        assert_ne!(new_id, old_id);
        assert_eq!(old.id(), old_id);
        assert_eq!(old.f64("mean").unwrap().1, &[1.0, -2.5, 3.25, f64::MAX, f64::MIN_POSITIVE, 0.1]);
        assert_eq!(old.u32("faces").unwrap().1, &[0, 1, 2, 2, 3, u32::MAX]);
        let new = Bundle::open(&path).unwrap();
        assert_eq!(new.id(), new_id);
        assert_eq!(new.f64("mean").unwrap().1, &[9.0; 6]);
        assert_eq!(new.manifest(), &json!({"name": "new"}));
    }

    /// Opening a 100 MB bundle (12.5 M f64 in 4 arrays + 2 small ones), warm page cache:
    /// `cargo test --lib bundle::tests::measure_open_100mb -- --ignored --nocapture`.
    /// Measured on the project's 2-core machine (test profile): write 0.24 s; `open` (blake3 of the
    /// 100 MB on both cores) 18–28 ms; `open_unverified` 0.09–0.15 ms (header only, nothing paged in).
    #[test]
    #[ignore]
    fn measure_open_100mb() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.bundle");
        let mut w = BundleWriter::new(json!({"what": "100 MB timing"}));
        let quarter: Vec<f64> = (0..3_125_000).map(|i| (i as f64).sin()).collect();
        for k in 0..4 {
            w.add_f64(&format!("basis{k}"), &[3_125_000], &quarter);
        }
        w.add_u32("faces", &[1000, 3], &vec![7; 3000]);
        w.add_f32("texture", &[64, 64], &vec![0.5; 4096]);
        let t = std::time::Instant::now();
        w.write(&path).unwrap();
        println!("write: {:?} for {} bytes", t.elapsed(), fs::metadata(&path).unwrap().len());
        for _ in 0..3 {
            let t = std::time::Instant::now();
            let b = Bundle::open(&path).unwrap();
            let verified = t.elapsed();
            drop(b);
            let t = std::time::Instant::now();
            let b = Bundle::open_unverified(&path).unwrap();
            let unverified = t.elapsed();
            assert_eq!(b.f64("basis3").unwrap().1.len(), 3_125_000);
            println!("open (hash verified): {verified:?}   open_unverified: {unverified:?}");
        }
    }
}
