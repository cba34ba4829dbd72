//! Readers for the offline-RL formats the field uses, each streaming episodes into a
//! pbrl trajectory store.
//!
//! | format | reader | boundaries from |
//! |---|---|---|
//! | LiRE / Choi et al. pickled replay buffers | [`lire`] | `dones`, validated by next-obs continuity; fixed-length fallback |
//! | IPL-style flat `.npz` logs | [`npz`] | `done` (one leading dummy entry per episode) |
//! | D4RL HDF5 | [`hdf5_formats`] | `terminals` / `timeouts` |
//! | Minari dataset directories | [`hdf5_formats`] | `episode_{id}` groups |
//! | LeRobot dataset directories (v2.1, v3.0) | [`lerobot`] | `episode_index` |
//! | pbrl stores (Parquet, MCAP) | [`store`] | the episode index |
//!
//! Every reader is a [`Source`]: opening one reads only headers (widths, counts), then
//! [`Source::stream`] hands episodes to a sink one at a time, so memory is one episode
//! plus the reader's read-ahead, not the input.
//!
//! ```no_run
//! use pbrl_ingest::{open_source, Format, IngestOptions};
//! let mut src = open_source("buffer_seed0.pkl".as_ref(), None, &IngestOptions::default())?;
//! let (obs_dim, action_dim) = src.dims();
//! src.stream(0, &mut |ep| { assert_eq!(ep.obs_dim, obs_dim); Ok(()) })?;
//! # Ok::<(), pbrl_ingest::Error>(())
//! ```
#![deny(missing_docs)]

pub mod hdf5_formats;
pub mod hdf5_process;
pub mod labels;
pub mod lerobot;
pub mod lire;
pub mod mcap_log;
pub mod npz;
pub mod pickle;
pub mod protobuf_msg;
pub mod robot;
pub mod ros2msg;
pub mod store;
pub mod video;

pub use pbrl_store::{Episode, SourceInfo};
use sha2::Digest;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Errors of the readers.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An I/O error on `path`.
    #[error("{}: {source}", path.display())]
    Io {
        /// File involved.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The input is malformed or not in the expected format.
    #[error("{}: {message}", path.display())]
    Format {
        /// File involved.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The trajectory store refused an episode or failed to write.
    #[error(transparent)]
    Store(#[from] pbrl_store::Error),
}

/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Error {
        Error::Io { path: path.to_path_buf(), source }
    }
    pub(crate) fn format(path: &Path, message: impl Into<String>) -> Error {
        Error::Format { path: path.to_path_buf(), message: message.into() }
    }
}

/// Input formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Format {
    /// LiRE / Choi et al. pickled dict of numpy arrays.
    LirePickle,
    /// IPL-style flat `.npz` log.
    IplNpz,
    /// D4RL HDF5 file.
    D4rlHdf5,
    /// Minari dataset directory.
    Minari,
    /// pbrl MCAP store.
    Mcap,
    /// pbrl Parquet store.
    Parquet,
    /// A robot recording in MCAP (ROS 2 CDR or JSON messages), read through a topic map.
    McapRecording,
    /// LeRobot dataset directory (`meta/info.json`, Parquet frames).
    LeRobot,
}

impl Format {
    /// The name used on the command line and in manifests.
    pub fn name(self) -> &'static str {
        match self {
            Format::LirePickle => "lire-pickle",
            Format::IplNpz => "ipl-npz",
            Format::D4rlHdf5 => "d4rl-hdf5",
            Format::Minari => "minari",
            Format::Mcap => "mcap",
            Format::Parquet => "parquet",
            Format::McapRecording => "mcap-recording",
            Format::LeRobot => "lerobot",
        }
    }

    /// Detects the format from what is on disk (magic bytes, directory layout).
    pub fn detect(path: &Path) -> Result<Format> {
        if pbrl_store::object::is_url(path) {
            // in a bucket: pbrl stores only (a Parquet prefix or an MCAP object)
            return match pbrl_store::StoreKind::detect(path)? {
                pbrl_store::StoreKind::Parquet => Ok(Format::Parquet),
                pbrl_store::StoreKind::Mcap => Ok(Format::Mcap),
            };
        }
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        if meta.is_dir() {
            if path.join("manifest.json").is_file() {
                return Ok(Format::Parquet);
            }
            if path.join("data").join("main_data.hdf5").is_file() {
                return Ok(Format::Minari);
            }
            if lerobot::is_lerobot_dir(path) {
                return Ok(Format::LeRobot);
            }
            return Err(Error::format(path, "directory is neither a pbrl Parquet store, a Minari dataset nor a LeRobot dataset (no manifest.json, data/main_data.hdf5 or meta/info.json)"));
        }
        let mut head = [0u8; 8];
        let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let n = f.read(&mut head).map_err(|e| Error::io(path, e))?;
        let head = &head[..n];
        if head.starts_with(b"\x89MCAP") {
            return Ok(Format::Mcap);
        }
        if head.starts_with(b"\x89HDF\r\n\x1a\n") {
            return Ok(Format::D4rlHdf5);
        }
        if head.starts_with(b"PK\x03\x04") || head.starts_with(b"PK\x05\x06") {
            return Ok(Format::IplNpz);
        }
        if head.first() == Some(&0x80) && head.get(1).is_some_and(|&p| (2..=5).contains(&p)) {
            return Ok(Format::LirePickle);
        }
        if n == 0 {
            return Err(Error::format(path, "file is empty"));
        }
        Err(Error::format(path, "unknown format (not a pickle, npz, HDF5, MCAP or pbrl store); pass --from to say what it is"))
    }
}

/// Options common to all readers.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct IngestOptions {
    /// Source label for every episode (default: the input's file stem; stores keep theirs).
    pub source_label: Option<String>,
    /// Environment id, used for episode-length defaults (`metaworld:*` 500, `dmc:*` 1000).
    pub env: Option<String>,
    /// Episode length for the fixed-length fallback of boundary detection.
    pub episode_len: Option<usize>,
    /// Rows read per block by the HDF5 and npz readers (default [`DEFAULT_CHUNK_ROWS`]).
    pub chunk_rows: Option<usize>,
}

/// Default rows per read block for the chunked readers.
pub const DEFAULT_CHUNK_ROWS: usize = 65_536;

impl IngestOptions {
    pub(crate) fn chunk_rows(&self) -> usize {
        self.chunk_rows.unwrap_or(DEFAULT_CHUNK_ROWS).max(1)
    }

    pub(crate) fn label_for(&self, path: &Path) -> String {
        self.source_label.clone().unwrap_or_else(|| {
            path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "input".into())
        })
    }

    /// Whether the environment family never ends an episode in a true terminal state
    /// (Meta-World: `terminated` is always false, episodes end at the 500-step limit).
    pub fn env_never_terminates(&self) -> bool {
        self.env.as_deref().is_some_and(|e| e.starts_with("metaworld:"))
    }

    /// The environment's fixed episode length, where the environment family has one.
    pub fn env_episode_len(&self) -> Option<usize> {
        let env = self.env.as_deref()?;
        if env.starts_with("metaworld:") {
            Some(500)
        } else if env.starts_with("dmc:") {
            Some(1000)
        } else {
            None
        }
    }
}

/// The sink episodes are handed to.
pub type Sink<'a> = dyn FnMut(Episode) -> pbrl_store::Result<()> + 'a;

/// An opened input.
pub trait Source {
    /// `(obs_dim, action_dim)`.
    fn dims(&self) -> (usize, usize);
    /// The environment id the input records, if any.
    fn env(&self) -> Option<String> {
        None
    }
    /// The format.
    fn format(&self) -> Format;
    /// Manifest sources the input carries (a store's own provenance); empty for raw files.
    fn upstream_sources(&self) -> Vec<SourceInfo> {
        Vec::new()
    }
    /// The manifest's added fields the input carries (a store's mixture, filters, collection
    /// recipe, ...); empty for raw files.
    fn manifest_extra(&self) -> serde_json::Map<String, serde_json::Value> {
        serde_json::Map::new()
    }
    /// The per-step simulator state the input records (a store's `sim_state` column).
    fn sim_state(&self) -> Option<pbrl_store::SimState> {
        None
    }
    /// The per-step camera frames the input carries (a store's `frame` column, a recording's
    /// image topic, a LeRobot image feature).
    fn frames(&self) -> Option<pbrl_store::Frames> {
        None
    }
    /// Streams every episode to `sink`, numbering them from `first_episode_id` (stores
    /// read as the first input keep their ids). Returns what was taken, for the manifest.
    fn stream(&mut self, first_episode_id: u64, sink: &mut Sink<'_>) -> Result<SourceInfo>;
    /// The whole input file, when the reader holds it memory-mapped: hashing the mapping
    /// in place saves reading the file a second time (on a 320 MiB pickle, half of the
    /// hash's cost) without mapping it twice.
    fn mapped_file(&self) -> Option<std::sync::Arc<memmap2::Mmap>> {
        None
    }
}

/// Opens `path` as `format` (detected when `None`).
pub fn open_source(path: &Path, format: Option<Format>, opts: &IngestOptions) -> Result<Box<dyn Source>> {
    let format = match format {
        Some(f) => f,
        None => Format::detect(path)?,
    };
    if pbrl_store::object::is_url(path) {
        if !matches!(format, Format::Parquet | Format::Mcap) {
            return Err(Error::format(path, format!("only pbrl stores are read from a bucket, not {} (download it first)", format.name())));
        }
    } else if !path.exists() {
        return Err(Error::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or directory")));
    }
    Ok(match format {
        Format::LirePickle => Box::new(lire::LireSource::open(path, opts)?),
        Format::IplNpz => Box::new(npz::IplNpzSource::open(path, opts)?),
        // libhdf5 can crash on a damaged file: in a child process where the binary allows it
        Format::D4rlHdf5 | Format::Minari if hdf5_process::isolated() => Box::new(hdf5_process::ChildSource::open(path, format, opts)?),
        Format::D4rlHdf5 => Box::new(hdf5_formats::D4rlSource::open(path, opts)?),
        Format::Minari => Box::new(hdf5_formats::MinariSource::open(path, opts)?),
        Format::Mcap | Format::Parquet => Box::new(store::StoreSource::open(path, format, opts)?),
        Format::LeRobot => Box::new(lerobot::LeRobotSource::open(path, opts)?),
        Format::McapRecording => return Err(Error::format(path, "a robot recording is read through a topic map (convert --map MAP.toml)")),
    })
}

pub use pbrl_store::{excerpt, EXCERPT_MAX_CHARS};

/// The names an input holds, for a "missing X (present: …)" message: each name escaped
/// (a corrupted file's names can hold control bytes and newlines, and the message must stay
/// one line), the list cut after [`NAME_LIST_MAX_CHARS`] characters with a count of the rest.
pub fn name_list<S: AsRef<str>>(names: &[S]) -> String {
    let mut out = String::new();
    for (i, n) in names.iter().enumerate() {
        let escaped: String = n.as_ref().chars().flat_map(char::escape_debug).collect();
        let sep = if i == 0 { "" } else { ", " };
        if out.chars().count() + sep.len() + escaped.chars().count() > NAME_LIST_MAX_CHARS {
            out.push_str(&format!("{sep}… {} more", names.len() - i));
            break;
        }
        out.push_str(sep);
        out.push_str(&escaped);
    }
    out
}

/// See [`name_list`].
pub const NAME_LIST_MAX_CHARS: usize = 200;

/// SHA-256 of bytes, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&sha2::Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 of a file (for a directory: of the file that holds its data), hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    let target = if pbrl_store::object::is_url(path) {
        if pbrl_store::StoreKind::for_output(path) == pbrl_store::StoreKind::Mcap {
            path.to_path_buf() // an MCAP store in a bucket: the object's bytes, as for a local file
        } else {
            // a Parquet store in a bucket: its manifest object, as for a local store directory
            let bytes = pbrl_store::object::ObjectLocation::parse(path)?.read(pbrl_store::parquet_store::MANIFEST_FILE)?;
            return Ok(sha256_hex(&bytes));
        }
    } else if path.is_dir() && lerobot::is_lerobot_dir(path) {
        // a LeRobot dataset: its info.json, then its frame files in order
        let mut h = sha2::Sha256::new();
        let info = path.join("meta").join("info.json");
        for f in std::iter::once(info).chain(lerobot::data_files(path)?) {
            let mut r = std::fs::File::open(&f).map_err(|e| Error::io(&f, e))?;
            std::io::copy(&mut r, &mut h).map_err(|e| Error::io(&f, e))?;
        }
        return Ok(hex(&h.finalize()));
    } else if path.is_dir() {
        let minari = path.join("data").join("main_data.hdf5");
        if minari.is_file() { minari } else { path.join("manifest.json") }
    } else {
        path.to_path_buf()
    };
    // one sequential read for both: a local file, or an object fetched in 1 MiB ranges
    let blob = pbrl_store::object::open_file(&target)?;
    let mut r = blob.read_from(&target, 0)?;
    let mut h = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = r.read(&mut buf).map_err(|e| Error::io(&target, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

/// Builds per-step terminated/truncated flags: all false but the last step.
pub(crate) fn end_flags(len: usize, terminated: bool, truncated: bool) -> (Vec<bool>, Vec<bool>) {
    let mut term = vec![false; len];
    let mut trunc = vec![false; len];
    if len > 0 {
        term[len - 1] = terminated;
        trunc[len - 1] = truncated;
    }
    (term, trunc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn name_lists_stay_one_bounded_line() {
        assert_eq!(name_list(&["observations", "actions"]), "observations, actions");
        // a corrupted name: control bytes and newlines escaped, nothing raw
        let l = name_list(&["obs\nerv\u{1}ations", "ok"]);
        assert_eq!(l, "obs\\nerv\\u{1}ations, ok");
        let many: Vec<String> = (0..100).map(|i| format!("dataset_{i:03}")).collect();
        let l = name_list(&many);
        assert!(l.chars().count() <= NAME_LIST_MAX_CHARS + 20 && l.ends_with("more") && !l.contains('\n'), "{l}");
        let shown = l.matches("dataset_").count();
        assert!(l.contains(&format!("… {} more", 100 - shown)), "{l}");
        assert_eq!(name_list::<&str>(&[]), "");
    }
}
