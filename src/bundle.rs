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
//! `<manifest>` is a JSON object written in this fixed key order (every format version since 2):
//!
//! ```text
//! {"magic":"facesynth-bundle","format_version":4,"header_crc32":"<8 hex digits>","id":"<64 hex digits>",
//!  "crc32":{"<array name>":"<8 hex digits>", ...},"model":<caller manifest>}
//! ```
//!
//! where `<caller manifest>` is the caller's JSON with object keys sorted (canonical form)
//! and `crc32` lists every array, in name order.
//!
//! # Integrity: checked at every open
//!
//! `crc32` holds the CRC-32 (IEEE 802.3, the one of zip, gzip and PNG) of each array's bytes.
//! `header_crc32` is the CRC-32 of the file's first 8+N bytes (the length, the whole header
//! with its padding) read with its own eight digits as `00000000`. So every byte of the file is
//! covered by one checksum, and [`Bundle::open`] checks them all: the header's before it is
//! parsed, then every array's (on all cores, in 1 MiB pieces joined with the CRC combination
//! rule, so the values are the plain CRC-32 of each array whatever the thread count). A CRC-32
//! catches every error burst of up to 32 bits, so any one damaged byte (and any damage within
//! 4 consecutive bytes) is always refused, with the array named; other damage slips through
//! with probability 2⁻³² per array. A checksum guards against damage, not forgery: anyone who
//! can write the file can write its checksums.
//!
//! Format version 1 had no checksums and recomputed the BLAKE3 id at open instead (about
//! 5 GB/s per core, 60 ms for the 279 MB default bundle); it is refused as another version.
//!
//! # Bundle id
//!
//! `id` is the BLAKE3 hash (hex) of, in order: the domain string `facesynth-bundle/<version>`,
//! the canonical caller-manifest bytes, then for every array in name order its name, dtype,
//! shape and bytes (each variable-length item preceded by its length as u64 LE). It is the
//! content hash, not a hash of the file: same content gives the same id and the same bytes
//! (the checksums are functions of the same content). The writer computes it; [`Bundle::open`]
//! does not recompute it (the checksums prove the bytes it was computed from are intact), and
//! [`Bundle::verify_id`] does.
//!
//! # Cost of opening (measured by the ignored tests `measure_open_100mb` and `measure_open_default`)
//!
//! Warm page cache, 2 cores: the 279 MB default bundle in about 20 ms (checksums at memory speed,
//! the page faults of the first touch included), [`Bundle::open_unverified`] about 1 ms (the header
//! and its checksum only; no array is paged in). Details in those tests' doc comments.

use std::collections::{BTreeMap, HashMap};
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use memmap2::Mmap;
use rayon::prelude::*;
use safetensors::tensor::{Dtype, SafeTensors, View};
use serde_json::Value;

#[cfg(target_endian = "big")]
compile_error!(
    "facesynth bundles are little-endian and are viewed without copying: a little-endian target is required"
);

/// Version of the on-disk format written by [`BundleWriter`] and accepted by [`Bundle::open`]
/// (6: no held blend weights or second Jacobian, since a blend no longer holds an unedited
/// feature's landmarks; a format-5 bundle's tables would still hold them; 5: the skin-tone slopes `texture/skin_tone/slopes`, without which a bundle cannot
/// follow a request's skin colour over the head; 4: a shape blend table names the feature vertex it follows by its place in the
/// feature's region, and moves other features' border vertices too; 3: each feature's
/// shape Jacobian covers all 52 measurements and a blend table gives a skin vertex several
/// entries; an older program would misread either without noticing; 2: CRC-32 checksums
/// of the header and of every array; 1 had none).
pub const FORMAT_VERSION: u32 = 6;
/// Value of the manifest's `magic` field.
pub const MAGIC: &str = "facesynth-bundle";
/// Key of the manifest in the safetensors `__metadata__` map.
const METADATA_KEY: &str = "facesynth";
/// Every bundle's file starts, after the 8-byte header length, with these bytes
/// (safetensors writes `__metadata__` first; a test checks it).
const HEADER_PREFIX: &str = r#"{"__metadata__":{"facesynth":"{\"magic\":\"facesynth-bundle\","#;
/// What follows [`HEADER_PREFIX`] in every version: the format version's digits come next.
const VERSION_KEY: &str = r#"\"format_version\":"#;
/// What follows the version's digits in this version: the header checksum's 8 digits come next, then `\"`.
const HEADER_CRC_KEY: &str = r#",\"header_crc32\":\""#;
/// The header checksum's digits as they are read when it is computed.
const HEADER_CRC_PLACEHOLDER: &str = "00000000";
/// safetensors refuses longer headers.
const MAX_HEADER_BYTES: u64 = 100_000_000;
/// Arrays larger than this are hashed on all cores (the bundle id).
const PARALLEL_HASH_BYTES: usize = 1 << 20;
/// Arrays are checksummed in pieces of this many bytes, on all cores.
const CRC_PIECE_BYTES: usize = 1 << 20;

/// A bundle in use is memory-mapped: copying over it in place crashes a running server
/// (SIGBUS) or changes what it serves under the old id, so the advice is to rename.
const REBUILD: &str = "rebuild it with `facesynth build`, or copy a good one beside the file, then `mv` it over \
                       (rename, never overwrite in place)";

/// Why a bundle could not be written, opened or read.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    /// The OS error is in the message, not a source, so that a chain printed whole says it once.
    #[error("cannot read bundle {path}: {error}; check that the file exists and is readable")]
    Read { path: PathBuf, error: std::io::Error },
    #[error("cannot write bundle {path}: {error}; check that its folder exists and is writable")]
    Write { path: PathBuf, error: std::io::Error },
    #[error("{path} is a folder, not a bundle file; pass the bundle file's path (e.g. models/default.facesynth)")]
    IsFolder { path: PathBuf },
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
    /// `part` names what is damaged (``array `name` ``, `its header`, `its content`), `detail` how it was found.
    #[error("bundle {path} is corrupt: {part} {detail}; the file was damaged on disk or in transit: {REBUILD}")]
    Corrupt { path: PathBuf, part: String, detail: String },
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
    /// canonical order) is the bundle id, stored in the header with the checksums. Returns the id.
    ///
    /// A process that has the previous file at `path` mapped keeps seeing the previous file.
    pub fn write(&self, path: &Path) -> Result<String, BundleError> {
        let io = |error| BundleError::Write { path: path.to_path_buf(), error };
        let model = serde_json::to_string(&canonical(&self.manifest)).map_err(|e| io(e.into()))?;
        let id = content_hash(
            self.format_version,
            model.as_bytes(),
            self.arrays.iter().map(|(name, a)| (name.as_str(), a.dtype, a.shape.as_slice(), a.bytes.as_slice())),
        );
        let slices: Vec<&[u8]> = self.arrays.values().map(|a| a.bytes.as_slice()).collect();
        let crcs: BTreeMap<&str, String> =
            self.arrays.keys().map(String::as_str).zip(crc32_all(&slices).into_iter().map(hex8)).collect();
        let manifest = format!(
            r#"{{"magic":{},"format_version":{},"header_crc32":"{HEADER_CRC_PLACEHOLDER}","id":"{id}","crc32":{},"model":{model}}}"#,
            serde_json::to_string(MAGIC).expect("a string serializes"),
            self.format_version,
            serde_json::to_string(&crcs).expect("a map of strings serializes"),
        );
        let metadata = HashMap::from([(METADATA_KEY.to_string(), manifest)]);
        let mut bytes = safetensors::serialize(self.arrays.iter().map(|(name, a)| (name.as_str(), a)), Some(metadata))
            .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string())))?;
        debug_assert!(bytes[8..].starts_with(HEADER_PREFIX.as_bytes()));
        let header_end = 8 + u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
        let at = match header_start(&bytes[..header_end]) {
            Some((_, Some(at))) => at,
            _ => unreachable!("the header starts as this writer lays it out"),
        };
        let crc = header_crc(&bytes[..header_end], at);
        bytes[at..at + HEADER_CRC_PLACEHOLDER.len()].copy_from_slice(hex8(crc).as_bytes());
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

/// The CRC-32 of each slice, on all cores: every slice is cut into [`CRC_PIECE_BYTES`] pieces, the pieces are
/// checksummed in parallel and each slice's are joined in order, so each value is the plain CRC-32 of its slice.
fn crc32_all(slices: &[&[u8]]) -> Vec<u32> {
    let pieces: Vec<(usize, &[u8])> = slices
        .iter()
        .enumerate()
        .flat_map(|(i, s)| {
            let count = s.len().div_ceil(CRC_PIECE_BYTES).max(1);
            (0..count).map(move |k| (i, &s[k * CRC_PIECE_BYTES..((k + 1) * CRC_PIECE_BYTES).min(s.len())]))
        })
        .collect();
    let sums: Vec<(usize, crc32fast::Hasher)> = pieces
        .into_par_iter()
        .map(|(i, piece)| {
            let mut h = crc32fast::Hasher::new();
            h.update(piece);
            (i, h)
        })
        .collect();
    let mut joined: Vec<Option<crc32fast::Hasher>> = (0..slices.len()).map(|_| None).collect();
    for (i, h) in sums {
        match &mut joined[i] {
            Some(acc) => acc.combine(&h),
            slot => *slot = Some(h),
        }
    }
    joined.into_iter().map(|h| h.expect("every slice has a piece").finalize()).collect()
}

/// The CRC-32 of a file's first 8+N bytes (`header`), its checksum digits at `at` read as the placeholder.
fn header_crc(header: &[u8], at: usize) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&header[..at]);
    h.update(HEADER_CRC_PLACEHOLDER.as_bytes());
    h.update(&header[at + HEADER_CRC_PLACEHOLDER.len()..]);
    h.finalize()
}

fn hex8(crc: u32) -> String {
    format!("{crc:08x}")
}

fn parse_hex8(s: &[u8]) -> Option<u32> {
    if s.len() != 8 || !s.iter().all(u8::is_ascii_hexdigit) {
        return None;
    }
    u32::from_str_radix(std::str::from_utf8(s).ok()?, 16).ok()
}

/// Whether the file at `path` starts as every facesynth bundle does (the test the reader
/// makes first, to tell "not ours" from "ours but damaged"): what `facesynth build` may
/// replace, as the reader's errors advise for a damaged bundle. A bundle cut short
/// inside that fixed start counts too, and so does an empty file (the reader calls it
/// empty and advises a rebuild; nothing is lost). A file of 1–7 bytes cannot be told
/// from any other and is not one.
pub fn looks_like_bundle(path: &Path) -> std::io::Result<bool> {
    use std::io::Read;
    let mut start = vec![0u8; 8 + HEADER_PREFIX.len()];
    let mut file = File::open(path)?;
    let mut read = 0;
    while read < start.len() {
        match file.read(&mut start[read..])? {
            0 => break,
            n => read += n,
        }
    }
    Ok(read == 0 || (read >= 8 && HEADER_PREFIX.as_bytes().starts_with(&start[8..read])))
}

/// Reads the fixed start of a file's first 8+N bytes (`header`) without parsing the JSON, so that a damaged
/// header is named as damaged rather than as malformed: the format version (`None` if the header does not start
/// with one) and, where this version puts it, the offset of the header checksum's digits (`None` if they are not
/// there).
fn header_start(header: &[u8]) -> Option<(u64, Option<usize>)> {
    let rest = header.get(8 + HEADER_PREFIX.len()..)?.strip_prefix(VERSION_KEY.as_bytes())?;
    let digits = rest.iter().take_while(|b| b.is_ascii_digit()).count();
    if digits == 0 || digits > 9 {
        return None;
    }
    let version: u64 = std::str::from_utf8(&rest[..digits]).ok()?.parse().ok()?;
    let at = header.len() - rest.len() + digits + HEADER_CRC_KEY.len();
    let field = rest[digits..]
        .strip_prefix(HEADER_CRC_KEY.as_bytes())
        .and_then(|r| r.get(HEADER_CRC_PLACEHOLDER.len()..))
        .is_some_and(|r| r.starts_with(br#"\""#));
    Some((version, field.then_some(at)))
}

/// Where one array lives in the mapping (absolute file offsets).
#[derive(Debug)]
struct Entry {
    dtype: Dtype,
    shape: Vec<usize>,
    start: usize,
    end: usize,
    crc32: u32,
}

/// An open, validated bundle. The arrays stay in the mapping; views borrow from it.
/// `Send + Sync`: share one behind an `Arc`.
pub struct Bundle {
    path: PathBuf,
    mmap: Mmap,
    manifest: Value,
    /// The caller manifest exactly as written (the bytes its id hashed: re-serializing parsed floats need not
    /// reproduce them).
    model_json: String,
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
    /// Maps the file, checks magic, version, the header's checksum, the declared sizes against the file length
    /// (truncation), then every array's checksum (corruption; on all cores). Parses ONLY the header: no array is
    /// copied (every page is read once, for its checksum).
    pub fn open(path: &Path) -> Result<Bundle, BundleError> {
        Self::open_inner(path, true)
    }

    /// Same as [`Bundle::open`] but skips the arrays' checksums (for callers that verified this file before): the
    /// structure (magic, version, the header and its checksum, sizes, table) is still checked, and no array is
    /// paged in.
    pub fn open_unverified(path: &Path) -> Result<Bundle, BundleError> {
        Self::open_inner(path, false)
    }

    fn open_inner(path: &Path, verify: bool) -> Result<Bundle, BundleError> {
        let pb = || path.to_path_buf();
        let io = |error| BundleError::Read { path: pb(), error };
        let not = |reason: String| BundleError::NotABundle { path: pb(), reason };
        let corrupt = |part: String, detail: String| BundleError::Corrupt { path: pb(), part, detail };
        if path.is_dir() {
            return Err(BundleError::IsFolder { path: pb() });
        }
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

        // 2. The version, first, so that another format is named as such; then the header's checksum, before the
        //    header is believed.
        let (version, crc_at) =
            header_start(&buf[..header_end]).ok_or_else(|| not("its manifest does not start with a version".into()))?;
        if version != u64::from(FORMAT_VERSION) {
            return Err(BundleError::WrongVersion { path: pb(), found: version, expected: FORMAT_VERSION });
        }
        let header_part = || "its header".to_string();
        let crc_at =
            crc_at.ok_or_else(|| corrupt(header_part(), "has no readable checksum where it should be".into()))?;
        let header_crc32 = parse_hex8(&buf[crc_at..crc_at + HEADER_CRC_PLACEHOLDER.len()])
            .ok_or_else(|| corrupt(header_part(), "has an unreadable checksum".into()))?;
        let found = header_crc(&buf[..header_end], crc_at);
        if found != header_crc32 {
            return Err(corrupt(
                header_part(),
                format!(
                    "(its first {header_end} bytes) has CRC-32 {}, not the {} it records",
                    hex8(found),
                    hex8(header_crc32)
                ),
            ));
        }

        // 3. Our manifest.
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
        if wrapper.get("format_version").and_then(Value::as_u64) != Some(version) {
            return Err(not("its manifest's format_version is not the one it starts with".into()));
        }
        let id = wrapper
            .get("id")
            .and_then(Value::as_str)
            .filter(|s| s.len() == 64 && s.bytes().all(|b| b.is_ascii_hexdigit()))
            .ok_or_else(|| not("its manifest has no 64-hex-digit id".into()))?
            .to_string();
        let crc_table: BTreeMap<String, String> = wrapper
            .get("crc32")
            .and_then(|t| serde_json::from_value(t.clone()).ok())
            .ok_or_else(|| not("its manifest has no table of array checksums".into()))?;
        let crcs: BTreeMap<&str, u32> = crc_table
            .iter()
            .map(|(k, v)| Some((k.as_str(), parse_hex8(v.as_bytes())?)))
            .collect::<Option<_>>()
            .ok_or_else(|| not("its manifest's array checksums are not 8 hex digits each".into()))?;
        let manifest =
            wrapper.get_mut("model").map(Value::take).ok_or_else(|| not("its manifest has no model".into()))?;
        // The exact bytes the writer hashed (re-serializing parsed floats need not reproduce them): all that follows
        // the fields before it, which re-serialize exactly as written.
        let before_model = format!(
            r#"{{"magic":{},"format_version":{version},"header_crc32":"{}","id":"{id}","crc32":{},"model":"#,
            serde_json::to_string(MAGIC).expect("a string serializes"),
            hex8(header_crc32),
            serde_json::to_string(&crc_table).expect("a map of strings serializes"),
        );
        let model_json = manifest_str
            .strip_prefix(&before_model)
            .and_then(|rest| rest.strip_suffix('}'))
            .ok_or_else(|| not("its manifest is not in the written layout".into()))?
            .to_string();

        // 4. Declared data size against the file length, then safetensors' own validation of the table.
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
            let crc32 = *crcs
                .get(name.as_str())
                .ok_or_else(|| not(format!("its checksum table does not list array `{name}`")))?;
            arrays.insert(
                name,
                Entry {
                    dtype: info.dtype,
                    shape: info.shape.clone(),
                    start: header_end + s,
                    end: header_end + e,
                    crc32,
                },
            );
        }
        if crcs.len() != arrays.len() {
            return Err(not("its checksum table lists arrays it does not have".into()));
        }

        // 5. Every array's checksum.
        if verify {
            let slices: Vec<&[u8]> = arrays.values().map(|a| &buf[a.start..a.end]).collect();
            let bad: Vec<(&String, u32, u32)> = arrays
                .iter()
                .zip(crc32_all(&slices))
                .filter(|((_, a), found)| a.crc32 != *found)
                .map(|((name, a), found)| (name, a.crc32, found))
                .collect();
            if let Some(&(name, expected, found)) = bad.first() {
                let more = match bad.len() {
                    1 => String::new(),
                    k => format!(" (and {} more arrays)", k - 1),
                };
                return Err(corrupt(
                    format!("array `{name}`"),
                    format!("has CRC-32 {}, not the {} its header records{more}", hex8(found), hex8(expected)),
                ));
            }
        }
        Ok(Bundle { path: pb(), mmap, manifest, model_json, id, arrays })
    }

    /// Recomputes the bundle id (BLAKE3 over the manifest and every array, about 5 GB/s per core) and compares it
    /// with the stored one. [`Bundle::open`] does not: its checksums already prove the bytes are the ones the
    /// writer hashed.
    pub fn verify_id(&self) -> Result<(), BundleError> {
        let found = content_hash(
            FORMAT_VERSION,
            self.model_json.as_bytes(),
            self.arrays
                .iter()
                .map(|(name, a)| (name.as_str(), a.dtype, a.shape.as_slice(), &self.mmap[a.start..a.end])),
        );
        if found != self.id {
            return Err(BundleError::Corrupt {
                path: self.path.clone(),
                part: "its content".into(),
                detail: format!("hashes to {found}, not to its id {}", self.id),
            });
        }
        Ok(())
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
        b.verify_id().unwrap();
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

    /// The arrays' file byte ranges, from the header (as any safetensors reader sees them).
    fn ranges(bytes: &[u8]) -> Vec<(String, std::ops::Range<usize>)> {
        let (n, meta) = SafeTensors::read_metadata(bytes).unwrap();
        meta.tensors().into_iter().map(|(name, i)| (name, 8 + n + i.data_offsets.0..8 + n + i.data_offsets.1)).collect()
    }

    /// `bytes` with the header checksum recomputed after a deliberate change to the header.
    fn restamp(mut bytes: Vec<u8>) -> Vec<u8> {
        let header_end = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let (_, at) = header_start(&bytes[..header_end]).unwrap();
        let at = at.unwrap();
        let crc = header_crc(&bytes[..header_end], at);
        bytes[at..at + 8].copy_from_slice(hex8(crc).as_bytes());
        bytes
    }

    #[test]
    fn checksums_are_plain_crc32_of_each_array_and_of_the_header() {
        let (_d, path) = scratch("m.bundle");
        write_sample(&path);
        let bytes = fs::read(&path).unwrap();
        let b = Bundle::open(&path).unwrap();
        for (name, range) in ranges(&bytes) {
            assert_eq!(b.arrays[&name].crc32, crc32fast::hash(&bytes[range]), "{name}");
        }
        // The header's, over the length and the header with its own digits as zeros.
        let header_end = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let (version, at) = header_start(&bytes[..header_end]).unwrap();
        let at = at.unwrap();
        assert_eq!(version, u64::from(FORMAT_VERSION));
        let mut zeroed = bytes[..header_end].to_vec();
        zeroed[at..at + 8].copy_from_slice(b"00000000");
        assert_eq!(parse_hex8(&bytes[at..at + 8]), Some(crc32fast::hash(&zeroed)));
        // The piecewise parallel CRC is the plain CRC of the whole, across piece boundaries.
        let long: Vec<u8> = (0..3 * CRC_PIECE_BYTES + 5).map(|i| (i * 7 % 251) as u8).collect();
        let cuts = [0, 1, CRC_PIECE_BYTES - 1, CRC_PIECE_BYTES, CRC_PIECE_BYTES + 1, 2 * CRC_PIECE_BYTES, long.len()];
        let slices: Vec<&[u8]> = cuts.iter().map(|&c| &long[..c]).collect();
        let expected: Vec<u32> = slices.iter().map(|s| crc32fast::hash(s)).collect();
        assert_eq!(crc32_all(&slices), expected);
        assert_eq!(crc32_all(&[]), Vec::<u32>::new());
    }

    /// Every single flipped byte of a bundle is refused by `open`: a flipped array byte names the array, a flipped
    /// header byte is named as a damaged header (or, in the first bytes, as another version or not a bundle).
    #[test]
    fn every_flipped_byte_is_refused() {
        let (_d, path) = scratch("m.bundle");
        write_sample(&path);
        let bytes = fs::read(&path).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let (_, crc_at) = header_start(&bytes[..8 + n]).unwrap();
        let version_at = 8 + HEADER_PREFIX.len() + VERSION_KEY.len();
        let ranges = ranges(&bytes);
        let bad = path.with_file_name("bad.bundle");
        for at in 0..bytes.len() {
            for mask in [0x01u8, 0x80, 0xff] {
                let mut b = bytes.clone();
                b[at] ^= mask;
                fs::write(&bad, &b).unwrap();
                let e = Bundle::open(&bad).unwrap_err();
                let text = e.to_string();
                let flip = format!("byte {at} ^ {mask:#04x} of {}: {text}", bytes.len());
                if at < 8 {
                    // The header length: the header no longer ends where its checksum says, or not in the file.
                    assert!(
                        matches!(e, BundleError::Truncated { .. } | BundleError::NotABundle { .. })
                            || matches!(e, BundleError::Corrupt { ref part, .. } if part == "its header"),
                        "{flip}"
                    );
                } else if at < version_at {
                    assert!(matches!(e, BundleError::NotABundle { .. }), "{flip}");
                } else if at == version_at {
                    assert!(matches!(e, BundleError::WrongVersion { .. } | BundleError::NotABundle { .. }), "{flip}");
                } else if at < 8 + n {
                    assert!(matches!(e, BundleError::Corrupt { ref part, .. } if part == "its header"), "{flip}");
                    assert!(text.contains("is corrupt: its header"), "{flip}");
                } else {
                    let (name, _) = ranges.iter().find(|(_, r)| r.contains(&at)).expect("data bytes are in an array");
                    assert!(
                        matches!(e, BundleError::Corrupt { ref part, .. } if *part == format!("array `{name}`")),
                        "{flip}"
                    );
                    assert!(text.contains(&format!("is corrupt: array `{name}` has CRC-32")), "{flip}");
                    // Skipping the arrays' checksums trusts the caller.
                    assert!(Bundle::open_unverified(&bad).is_ok(), "{flip}");
                }
                if at >= 8 + n || crc_at.is_some_and(|c| (c..c + 8).contains(&at)) {
                    assert!(text.contains("damaged on disk or in transit"), "{flip}");
                }
            }
        }
        // A changed manifest value in the header (same length, still valid JSON) is refused by `open_unverified` too.
        let text = String::from_utf8_lossy(&bytes[8..8 + n]).into_owned();
        let at = 8 + text.find("test model").unwrap();
        let mut b = bytes.clone();
        b[at] = b'b';
        fs::write(&bad, &b).unwrap();
        let e = Bundle::open_unverified(&bad).unwrap_err();
        assert!(matches!(e, BundleError::Corrupt { ref part, .. } if part == "its header"), "{e}");
    }

    #[test]
    fn damage_in_a_large_array_is_found_and_named() {
        let (_d, path) = scratch("big.bundle");
        let mut w = sample();
        let big: Vec<u8> = (0..3 * CRC_PIECE_BYTES + 1000).map(|i| (i % 253) as u8).collect();
        w.add_u8("big", &[big.len()], &big);
        w.write(&path).unwrap();
        let bytes = fs::read(&path).unwrap();
        let range = ranges(&bytes).into_iter().find(|(n, _)| n == "big").unwrap().1;
        let bad = path.with_file_name("bad.bundle");
        // In every piece, at the ends of pieces, and several damaged arrays at once.
        for at in [0, CRC_PIECE_BYTES - 1, CRC_PIECE_BYTES, 2 * CRC_PIECE_BYTES + 77, big.len() - 1] {
            let mut b = bytes.clone();
            b[range.start + at] ^= 0x04;
            fs::write(&bad, &b).unwrap();
            let e = Bundle::open(&bad).unwrap_err();
            assert!(matches!(e, BundleError::Corrupt { ref part, .. } if part == "array `big`"), "{at}: {e}");
        }
        let mut b = bytes.clone();
        b[range.start + 5] ^= 1;
        b[bytes.len() - 1] ^= 1;
        fs::write(&bad, &b).unwrap();
        let e = Bundle::open(&bad).unwrap_err().to_string();
        assert!(e.contains("array `big`") && e.contains("(and 1 more arrays)"), "{e}");
        // Four adjacent damaged bytes (a burst of up to 32 bits) are always found.
        let mut b = bytes.clone();
        for k in 0..4 {
            b[range.start + CRC_PIECE_BYTES - 2 + k] = !b[range.start + CRC_PIECE_BYTES - 2 + k];
        }
        fs::write(&bad, &b).unwrap();
        assert!(matches!(Bundle::open(&bad), Err(BundleError::Corrupt { .. })));
        assert_eq!(Bundle::open(&path).unwrap().u8("big").unwrap().1, &big[..]);
    }

    #[test]
    fn the_id_is_the_content_hash_and_verify_id_checks_it() {
        let (_d, path) = scratch("m.bundle");
        let id = write_sample(&path);
        let b = Bundle::open(&path).unwrap();
        b.verify_id().unwrap();
        let arrays = sample().arrays;
        let model = serde_json::to_string(&canonical(&sample_manifest())).unwrap();
        let hashed = content_hash(
            FORMAT_VERSION,
            model.as_bytes(),
            arrays.iter().map(|(n, a)| (n.as_str(), a.dtype, a.shape.as_slice(), a.bytes.as_slice())),
        );
        assert_eq!(hashed, id);
        // A header whose checksums are right but whose id is not the content's: `open` trusts the checksums (they
        // prove the bytes are the writer's), `verify_id` recomputes the hash.
        let bytes = fs::read(&path).unwrap();
        let text = String::from_utf8_lossy(&bytes).into_owned();
        let at = text.find(&id).unwrap();
        let mut b = bytes.clone();
        b[at] = if b[at] == b'0' { b'1' } else { b'0' };
        let forged = path.with_file_name("forged.bundle");
        fs::write(&forged, restamp(b)).unwrap();
        let f = Bundle::open(&forged).unwrap();
        assert_ne!(f.id(), id);
        let e = f.verify_id().unwrap_err();
        assert!(matches!(e, BundleError::Corrupt { ref part, .. } if part == "its content"), "{e}");
        assert!(e.to_string().contains(&id), "{e}");
    }

    #[test]
    fn other_versions_are_refused() {
        let (_d, path) = scratch("v.bundle");
        for version in [0, 1, 2, 3, 4, 5, 7, 12345] {
            let mut w = sample();
            w.format_version = version;
            w.write(&path).unwrap();
            let e = Bundle::open(&path).unwrap_err();
            assert!(
                matches!(e, BundleError::WrongVersion { found, expected: FORMAT_VERSION, .. } if found == u64::from(version)),
                "{e}"
            );
            assert!(
                e.to_string()
                    .contains(&format!("format version {version}, this program reads version {FORMAT_VERSION}")),
                "{e}"
            );
            assert!(matches!(Bundle::open_unverified(&path), Err(BundleError::WrongVersion { .. })));
        }
        // A version-1 file as that version wrote it (no checksums).
        let a = Array { dtype: Dtype::F32, shape: vec![2], bytes: vec![0; 8] };
        let v1 = format!(r#"{{"magic":"facesynth-bundle","format_version":1,"id":"{}","model":{{}}}}"#, "0".repeat(64));
        let meta = HashMap::from([(METADATA_KEY.to_string(), v1)]);
        fs::write(&path, safetensors::serialize([("x", &a)], Some(meta)).unwrap()).unwrap();
        let e = Bundle::open(&path).unwrap_err();
        assert!(matches!(e, BundleError::WrongVersion { found: 1, expected: FORMAT_VERSION, .. }), "{e}");
        assert!(e.to_string().contains("rebuild it with this version's `facesynth build`"), "{e}");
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
        // A missing file is an I/O error that names the path.
        let e = Bundle::open(&path.with_file_name("missing")).unwrap_err();
        assert!(matches!(e, BundleError::Read { .. }) && e.to_string().contains("missing"), "{e}");
    }

    /// 8a: a folder is named as a folder (not "No such device"); reading and writing say
    /// which they failed at, and the OS error is said once however the chain is printed.
    #[test]
    fn folders_and_missing_paths_get_their_own_messages() {
        let (d, path) = scratch("x.bin");
        let e = Bundle::open(d.path()).unwrap_err().to_string();
        assert!(e.contains("is a folder, not a bundle file") && e.contains(&d.path().display().to_string()), "{e}");
        assert!(!e.contains("os error"), "{e}");
        let missing = path.with_file_name("missing.facesynth");
        let e = format!("{:#}", anyhow::Error::from(Bundle::open(&missing).unwrap_err()));
        assert!(e.starts_with("cannot read bundle") && e.contains("missing.facesynth"), "{e}");
        assert_eq!(e.matches("os error").count(), 1, "{e}");
        assert!(!e.contains("writable"), "{e}");
        let e =
            format!("{:#}", anyhow::Error::from(sample().write(&d.path().join("no/such/dir/b.bundle")).unwrap_err()));
        assert!(e.starts_with("cannot write bundle") && e.contains("writable"), "{e}");
        assert_eq!(e.matches("os error").count(), 1, "{e}");
    }

    #[test]
    fn only_bundles_look_like_bundles() {
        let (_d, path) = scratch("x.bin");
        write_sample(&path);
        assert!(looks_like_bundle(&path).unwrap());
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..200]).unwrap();
        assert!(looks_like_bundle(&path).unwrap(), "a damaged bundle is still one");
        for cut in [0, 8, 12, 8 + HEADER_PREFIX.len()] {
            fs::write(&path, &bytes[..cut]).unwrap();
            assert!(looks_like_bundle(&path).unwrap(), "a bundle cut to {cut} bytes, which the reader says to rebuild");
        }
        for other in [&b"{\"landmarks\": []}"[..], &bytes[..5], b"12345678not a bundle"] {
            fs::write(&path, other).unwrap();
            assert!(!looks_like_bundle(&path).unwrap(), "{:?}", String::from_utf8_lossy(other));
        }
    }

    /// 8b: the advice for a bad bundle is to rename a good copy over it, never to copy
    /// over it in place (a running server has it mapped).
    #[test]
    fn the_advice_is_to_rename_never_to_overwrite_in_place() {
        let (_d, path) = scratch("x.bin");
        write_sample(&path);
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..bytes.len() - 1]).unwrap();
        let e = Bundle::open(&path).unwrap_err().to_string();
        assert!(e.contains("then `mv` it over (rename, never overwrite in place)"), "{e}");
        assert!(!e.contains("copy a good one over it"), "{e}");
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

    /// The minimum and the median of `runs` timings of `f`, in ms.
    fn min_median(runs: usize, mut f: impl FnMut()) -> (f64, f64) {
        let mut t: Vec<f64> = (0..runs)
            .map(|_| {
                let start = std::time::Instant::now();
                f();
                start.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        t.sort_by(f64::total_cmp);
        (t[0], t[runs / 2])
    }

    /// Opening a 100 MB bundle (12.5 M f64 in 4 arrays + 2 small ones), warm page cache:
    /// `cargo test --release --lib bundle::tests::measure_open_100mb -- --ignored --nocapture`.
    /// Measured on the project's 2-core machine: see `measure_open_default` (the same per byte).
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
        let (min, median) = min_median(15, || drop(Bundle::open(&path).unwrap()));
        println!("open (checksums verified): min {min:.1} ms, median {median:.1} ms");
        let (min, median) = min_median(15, || drop(Bundle::open_unverified(&path).unwrap()));
        println!("open_unverified:           min {min:.2} ms, median {median:.2} ms");
        assert_eq!(Bundle::open(&path).unwrap().f64("basis3").unwrap().1.len(), 3_125_000);
    }

    /// Where the time of opening the default bundle goes (279 MB, 132 arrays; warm page cache):
    /// `cargo test --release --lib bundle::tests::measure_open_default -- --ignored --nocapture`
    /// (`FACESYNTH_BENCH_BUNDLE=FILE` for another bundle). On the project's 2-core machine, 25 runs each,
    /// min / median, idle: `open` 18.6 / 19.9 ms, `open_unverified` 0.82 / 0.85 ms (three JSON parses of the
    /// 94 kB header: ours, the manifest inside it, safetensors' own); of `open`, the first touch of every
    /// page of a fresh mapping (page faults, both cores) 5.1 / 5.6 ms and the CRC-32s on pages already mapped
    /// 9.8 / 10.5 ms (27 GB/s: memory speed; 26 ms on one core). The BLAKE3 id that format version 1
    /// recomputed at every open (`verify_id`) takes 27.6 / 28.2 ms on pages already mapped (50 ms on one
    /// core). `Model::open` (this `open`, then loading the model) 35.6 / 37.7 ms, `Model::from_bundle` after
    /// `open_unverified` 15.4 / 15.7 ms. With another build taking the cores, `open` took 20–43 ms.
    #[test]
    #[ignore]
    fn measure_open_default() {
        let path = std::env::var_os("FACESYNTH_BENCH_BUNDLE")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(crate::synth::DEFAULT_BUNDLE));
        let runs = 25;
        let b = match Bundle::open(&path) {
            Ok(b) => b,
            Err(e) => panic!("{e}"),
        };
        println!("{}: {} bytes, {} arrays", path.display(), b.bytes().len(), b.names().len());
        let (min, median) = min_median(runs, || drop(Bundle::open(&path).unwrap()));
        println!("open (every checksum verified)       min {min:6.2} ms  median {median:6.2} ms");
        let (min, median) = min_median(runs, || drop(Bundle::open_unverified(&path).unwrap()));
        println!("open_unverified (header only)        min {min:6.2} ms  median {median:6.2} ms");
        let file = File::open(&path).unwrap();
        let (min, median) = min_median(runs, || {
            // SAFETY: as in `open_inner`.
            let m = unsafe { Mmap::map(&file) }.unwrap();
            let touched: usize =
                m.par_chunks(1 << 20).map(|c| c.iter().step_by(4096).map(|&x| x as usize).sum::<usize>()).sum();
            std::hint::black_box(touched);
        });
        println!("  map + first touch of every page    min {min:6.2} ms  median {median:6.2} ms");
        let slices: Vec<&[u8]> = b.arrays.values().map(|a| &b.bytes()[a.start..a.end]).collect();
        let (min, median) = min_median(runs, || drop(std::hint::black_box(crc32_all(&slices))));
        println!("  CRC-32s, pages already mapped      min {min:6.2} ms  median {median:6.2} ms");
        let (min, median) = min_median(runs, || b.verify_id().unwrap());
        println!("verify_id (BLAKE3, pages mapped)     min {min:6.2} ms  median {median:6.2} ms");
        let (min, median) = min_median(runs, || drop(crate::synth::Model::open(&path).unwrap()));
        println!("Model::open (open + load the model)  min {min:6.2} ms  median {median:6.2} ms");
        let (min, median) =
            min_median(runs, || drop(crate::synth::Model::from_bundle(Bundle::open_unverified(&path).unwrap())));
        println!("  open_unverified + load the model   min {min:6.2} ms  median {median:6.2} ms");
    }
}
