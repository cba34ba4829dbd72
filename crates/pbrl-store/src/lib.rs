//! The pbrl trajectory store, version 1.
//!
//! A store holds episodes of `(obs, action, reward, next_obs, terminated, truncated,
//! success)` steps, an episode index and a manifest, in one of two flavours that carry
//! the same information and convert into each other bit for bit:
//!
//! * **Parquet**: a directory with `manifest.json`, `episodes.parquet` and
//!   `transitions/part-NNNNN.parquet` (row groups hold whole episodes); see [`parquet_store`].
//! * **MCAP**: one `.mcap` file with protobuf messages on `/pbrl/transition` and
//!   `/pbrl/episode` and the manifest in a `pbrl.dataset` metadata record; see [`mcap_store`].
//!
//! Writers stream (one row group or chunk buffered at a time), write under a temporary
//! name and rename on [`StoreWriter::finish`], so a failed or interrupted write leaves no
//! store behind. Readers stream episodes in store order or fetch one episode by id.
//!
//! ```no_run
//! use pbrl_store::{Episode, StoreWriter, StoreWriterOptions, StoreReader};
//! let mut w = StoreWriter::create("out.mcap".as_ref(), StoreWriterOptions::new(2, 1))?;
//! let mut ep = Episode::new(0, "demo", 2, 1);
//! ep.push_step(&[0.0, 1.0], &[0.5], 1.0, &[1.0, 2.0], false, true, None);
//! w.write_episode(&ep)?;
//! let summary = w.finish()?;
//! assert_eq!(summary.transitions, 1);
//! let r = StoreReader::open("out.mcap".as_ref())?;
//! for ep in r.episodes()? { let ep = ep?; assert_eq!(ep.len(), 1); }
//! # Ok::<(), pbrl_store::Error>(())
//! ```
#![deny(missing_docs)]

pub mod atomic;
pub mod content;
mod episode;
mod error;
pub mod image;
mod manifest;
pub mod mcap_store;
pub mod object;
pub mod parquet_store;
mod stats;

pub use atomic::{check_output_path, remove_pending_outputs, DirLock, TempOutput};
pub use episode::{Episode, EpisodeMeta};
pub use error::{excerpt, one_line, Error, Result, EXCERPT_MAX_CHARS};
pub use manifest::{frame_encoding, Frames, Manifest, SimState, SourceInfo, WriterInfo, FORMAT_NAME, FORMAT_VERSION, FRAME_ENCODINGS, OLDEST_FORMAT_VERSION};
pub use stats::ObsStats;

use std::path::{Path, PathBuf};

/// Protobuf messages of the MCAP flavour, generated from `schemas/pbrl/v1/trajectory.proto`.
#[allow(missing_docs)]
pub mod proto {
    include!(concat!(env!("OUT_DIR"), "/pbrl.v1.rs"));
    /// The schema as an encoded `FileDescriptorSet` (the MCAP schema record's data).
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/trajectory_fds.bin"));
}

/// Which of the two store flavours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StoreKind {
    /// A directory of Parquet files.
    Parquet,
    /// One MCAP file.
    Mcap,
}

impl StoreKind {
    /// The flavour a path names when written: `.mcap` is MCAP, anything else a Parquet directory.
    pub fn for_output(path: &Path) -> StoreKind {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("mcap") => StoreKind::Mcap,
            _ => StoreKind::Parquet,
        }
    }

    /// The flavour of an existing store, from what is on disk (or in the bucket).
    pub fn detect(path: &Path) -> Result<StoreKind> {
        if object::is_url(path) {
            let location = object::ObjectLocation::parse(path)?;
            if StoreKind::for_output(path) == StoreKind::Mcap {
                // one object (its magic is checked when it is opened)
                if !location.exists("")? {
                    location.check_bucket()?;
                    return Err(Error::format(path, "no such MCAP store in the bucket"));
                }
                return Ok(StoreKind::Mcap);
            }
            if !location.exists(parquet_store::MANIFEST_FILE)? {
                location.check_bucket()?;
                return Err(Error::format(path, "not a pbrl Parquet store (no manifest.json under this prefix)"));
            }
            return Ok(StoreKind::Parquet);
        }
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        if meta.is_dir() {
            if path.join(parquet_store::MANIFEST_FILE).is_file() {
                return Ok(StoreKind::Parquet);
            }
            return Err(Error::format(path, "directory is not a pbrl Parquet store (no manifest.json)"));
        }
        let mut magic = [0u8; 8];
        use std::io::Read;
        let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let n = f.read(&mut magic).map_err(|e| Error::io(path, e))?;
        if n == 8 && magic[..] == ::mcap::MAGIC[..] {
            return Ok(StoreKind::Mcap);
        }
        Err(Error::format(path, "not a pbrl store (neither a Parquet store directory nor an MCAP file)"))
    }
}

/// Default number of transitions buffered before a Parquet row group is closed (always at an
/// episode end, so groups hold whole episodes).
pub const DEFAULT_GROUP_TARGET_ROWS: usize = 8192;

/// Default number of transitions of an MCAP chunk (closed at an episode end). A reader
/// decompresses a whole chunk to read one of its episodes, so chunks are kept small: on a
/// 300k-transition Meta-World store (500-step episodes) a random episode costs 0.70 ms at
/// 1024 rows against 2.35 ms at 8192 and 0.68 ms from the Parquet store, for a file 0.2 %
/// larger and sequential reads 5 % slower (`cargo run --release -p pbrl-store --example
/// bench_read`).
pub const DEFAULT_MCAP_CHUNK_ROWS: usize = 1024;

/// Default number of transitions after which a Parquet store starts a new part file.
pub const DEFAULT_FILE_TARGET_ROWS: u64 = 1 << 20;

/// Compression of Parquet pages and MCAP chunks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// zstd level 1: fast, and real observations (constant goal and padding dimensions)
    /// compress well.
    #[default]
    Zstd,
    /// Uncompressed: fastest to write and read, largest.
    None,
}

/// Options shared by both writers.
#[derive(Debug, Clone)]
pub struct StoreWriterOptions {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Environment id recorded in the manifest (`metaworld:drawer-open-v3`, `dmc:walker-walk`, ...).
    pub env: Option<String>,
    /// Accept NaN and infinite values instead of failing.
    pub allow_non_finite: bool,
    /// Overwrite an existing output.
    pub force: bool,
    /// Row group / chunk target, in transitions (`None`: [`DEFAULT_GROUP_TARGET_ROWS`] for
    /// Parquet, [`DEFAULT_MCAP_CHUNK_ROWS`] for MCAP).
    pub group_target_rows: Option<usize>,
    /// Parquet part-file target, in transitions.
    pub file_target_rows: u64,
    /// Page / chunk compression.
    pub compression: Compression,
    /// Inputs the store was made from, recorded in the manifest.
    pub sources: Vec<SourceInfo>,
    /// Extra manifest fields (for example the composition of a mixture).
    pub extra: serde_json::Map<String, serde_json::Value>,
    /// The per-step simulator state column: every episode then carries `sim_state`.
    pub sim_state: Option<SimState>,
    /// The per-step camera frame column: every episode then carries `frames`.
    pub frames: Option<Frames>,
}

impl StoreWriterOptions {
    /// Options for a store of the given widths, everything else at its default.
    pub fn new(obs_dim: usize, action_dim: usize) -> Self {
        StoreWriterOptions {
            obs_dim,
            action_dim,
            env: None,
            allow_non_finite: false,
            force: false,
            group_target_rows: None,
            file_target_rows: DEFAULT_FILE_TARGET_ROWS,
            compression: Compression::default(),
            sources: Vec::new(),
            extra: serde_json::Map::new(),
            sim_state: None,
            frames: None,
        }
    }
    /// Gives the store a per-step camera frame column (see [`Frames`]).
    pub fn with_frames(mut self, frames: Option<Frames>) -> Self {
        self.frames = frames;
        self
    }
    /// Gives the store a per-step simulator state column (see [`SimState`]).
    pub fn with_sim_state(mut self, sim_state: Option<SimState>) -> Self {
        self.sim_state = sim_state;
        self
    }
    /// Sets the environment id.
    pub fn with_env(mut self, env: Option<String>) -> Self {
        self.env = env;
        self
    }
    /// Accepts non-finite values.
    pub fn with_allow_non_finite(mut self, allow: bool) -> Self {
        self.allow_non_finite = allow;
        self
    }
    /// Overwrites an existing output.
    pub fn with_force(mut self, force: bool) -> Self {
        self.force = force;
        self
    }
    /// Sets the row group / chunk target in transitions.
    pub fn with_group_target_rows(mut self, rows: usize) -> Self {
        self.group_target_rows = Some(rows.max(1));
        self
    }
    /// Sets the Parquet part-file target in transitions.
    pub fn with_file_target_rows(mut self, rows: u64) -> Self {
        self.file_target_rows = rows.max(1);
        self
    }
    /// Sets the page / chunk compression.
    pub fn with_compression(mut self, compression: Compression) -> Self {
        self.compression = compression;
        self
    }
    /// Sets the inputs recorded in the manifest.
    pub fn with_sources(mut self, sources: Vec<SourceInfo>) -> Self {
        self.sources = sources;
        self
    }
}

/// What a finished writer wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct WriteSummary {
    /// Final path of the store.
    pub path: PathBuf,
    /// Flavour written.
    pub kind: StoreKind,
    /// Episodes written.
    pub episodes: u64,
    /// Transitions written.
    pub transitions: u64,
}

/// Checks an episode against the store's widths and (unless allowed) for non-finite values.
pub(crate) fn validate_episode(ep: &Episode, opts: &StoreWriterOptions) -> Result<()> {
    let n = ep.len();
    if n == 0 {
        return Err(Error::InvalidEpisode { episode_id: ep.episode_id, reason: "episode has no steps".into() });
    }
    let checks = [
        ("obs", ep.obs.len(), n * opts.obs_dim),
        ("next_obs", ep.next_obs.len(), n * opts.obs_dim),
        ("action", ep.action.len(), n * opts.action_dim),
        ("terminated", ep.terminated.len(), n),
        ("sim_state", ep.sim_state.as_ref().map_or(0, Vec::len), opts.sim_state.as_ref().map_or(0, |s| n * s.dim)),
        ("frames", ep.frames.as_ref().map_or(0, Vec::len), if opts.frames.is_some() { n } else { 0 }),
        ("truncated", ep.truncated.len(), n),
    ];
    for (field, found, expected) in checks {
        if found != expected {
            return Err(Error::InvalidEpisode {
                episode_id: ep.episode_id,
                reason: format!("{field} has {found} values, expected {expected} for {n} steps"),
            });
        }
    }
    if let Some(s) = &ep.success {
        if s.len() != n {
            return Err(Error::InvalidEpisode {
                episode_id: ep.episode_id,
                reason: format!("success has {} values, expected {n}", s.len()),
            });
        }
    }
    if !opts.allow_non_finite {
        let fields: [(&str, &[f32], usize); 4] = [
            ("obs", &ep.obs, opts.obs_dim),
            ("action", &ep.action, opts.action_dim),
            ("reward", &ep.reward, 1),
            ("next_obs", &ep.next_obs, opts.obs_dim),
        ];
        for (field, values, width) in fields {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(Error::NonFinite {
                    episode_id: ep.episode_id,
                    step: (i / width.max(1)) as u32,
                    field,
                    value: values[i],
                });
            }
        }
    }
    Ok(())
}

/// The encoder of one flavour, behind the shared front of [`StoreWriter`].
enum Encoder {
    Parquet(Box<parquet_store::ParquetStoreWriter>),
    Mcap(Box<mcap_store::McapStoreWriter>),
}

/// A writer of either flavour: the front both share (validation, episode order, refusal of
/// every write after a failed one) before the flavour's encoding.
pub struct StoreWriter {
    encoder: Encoder,
    /// Writing to a bucket: the local staging directory, uploaded on `finish`.
    staged: Option<object::Staged>,
    opts: StoreWriterOptions,
    last_episode: Option<u64>,
    written: u64,
    poisoned: bool,
    /// The content hash of the episodes written so far (the manifest's `content_sha256`),
    /// computed on a thread of its own so that it does not slow the writing.
    content: content::HashThread,
}

impl StoreWriter {
    /// Creates a writer of the flavour `path` names (`.mcap` or a directory).
    pub fn create(path: &Path, opts: StoreWriterOptions) -> Result<StoreWriter> {
        Self::create_kind(path, StoreKind::for_output(path), opts)
    }

    /// Creates a writer of the given flavour. A URL (`s3://BUCKET/PATH`, see [`object`]) is
    /// written to a local staging directory and uploaded by [`StoreWriter::finish`].
    pub fn create_kind(path: &Path, kind: StoreKind, opts: StoreWriterOptions) -> Result<StoreWriter> {
        let staged = if object::is_url(path) {
            Some(object::Staged::new(path, upload_marker(kind), opts.force)?)
        } else {
            None
        };
        let local = staged.as_ref().map(|s| s.local.as_path()).unwrap_or(path);
        let encoder = match kind {
            StoreKind::Parquet => Encoder::Parquet(Box::new(parquet_store::ParquetStoreWriter::try_new(local, opts.clone())?)),
            StoreKind::Mcap => Encoder::Mcap(Box::new(mcap_store::McapStoreWriter::try_new(local, opts.clone())?)),
        };
        let content = content::HashThread::start(opts.obs_dim, opts.action_dim);
        Ok(StoreWriter { encoder, staged, opts, last_episode: None, written: 0, poisoned: false, content })
    }

    /// Appends one episode. Episode ids must increase; after a failed write every further
    /// write (and `finish`) is refused.
    pub fn write_episode(&mut self, ep: &Episode) -> Result<()> {
        if self.poisoned {
            return Err(Error::Poisoned);
        }
        let r = self.write_checked(ep);
        self.poisoned = r.is_err();
        r
    }

    fn write_checked(&mut self, ep: &Episode) -> Result<()> {
        validate_episode(ep, &self.opts)?;
        if let Some(previous) = self.last_episode {
            if ep.episode_id <= previous {
                return Err(Error::EpisodeOrder { previous, found: ep.episode_id });
            }
        }
        match &mut self.encoder {
            Encoder::Parquet(w) => w.encode_episode(ep)?,
            Encoder::Mcap(w) => w.encode_episode(ep)?,
        }
        self.content.add(ep);
        self.last_episode = Some(ep.episode_id);
        self.written += 1;
        Ok(())
    }

    /// Replaces the inputs recorded in the manifest (known only once they were read).
    pub fn set_sources(&mut self, sources: Vec<SourceInfo>) {
        match &mut self.encoder {
            Encoder::Parquet(w) => w.options_mut().sources = sources,
            Encoder::Mcap(w) => w.options_mut().sources = sources,
        }
    }

    /// Sets an extra manifest field (known only at the end, e.g. a collecting agent's
    /// evaluation curve).
    pub fn set_extra(&mut self, key: &str, value: serde_json::Value) {
        match &mut self.encoder {
            Encoder::Parquet(w) => w.options_mut().extra.insert(key.to_string(), value),
            Encoder::Mcap(w) => w.options_mut().extra.insert(key.to_string(), value),
        };
    }

    /// Episodes written so far.
    pub fn episodes_written(&self) -> u64 {
        self.written
    }

    /// Writes the index and manifest and moves the store to its final name.
    pub fn finish(mut self) -> Result<WriteSummary> {
        if self.poisoned {
            return Err(Error::Poisoned);
        }
        if let Some(hash) = std::mem::replace(&mut self.content, content::HashThread::idle()).finish() {
            self.set_extra(CONTENT_SHA256, serde_json::Value::String(hash));
        }
        let mut summary = match self.encoder {
            Encoder::Parquet(w) => w.finish()?,
            Encoder::Mcap(w) => w.finish()?,
        };
        if let Some(staged) = self.staged {
            summary.path = PathBuf::from(staged.dest.url());
            staged.upload(upload_marker(summary.kind))?;
        }
        Ok(summary)
    }
}

/// The manifest field holding the store's content hash ([`content`]).
pub const CONTENT_SHA256: &str = "content_sha256";

/// What marks a store in a bucket as complete, uploaded last: a Parquet store's manifest; an
/// MCAP store is one object (one upload, multipart above 8 MiB, visible only when whole).
fn upload_marker(kind: StoreKind) -> &'static str {
    match kind {
        StoreKind::Parquet => parquet_store::MANIFEST_FILE,
        StoreKind::Mcap => "",
    }
}

/// A reader of either flavour.
pub enum StoreReader {
    /// Parquet directory reader.
    Parquet(parquet_store::ParquetStoreReader),
    /// MCAP file reader.
    Mcap(mcap_store::McapStoreReader),
}

impl StoreReader {
    /// Opens a store, detecting its flavour; reads the manifest and episode index.
    pub fn open(path: &Path) -> Result<StoreReader> {
        Ok(match StoreKind::detect(path)? {
            StoreKind::Parquet => StoreReader::Parquet(parquet_store::ParquetStoreReader::try_new(path)?),
            StoreKind::Mcap => StoreReader::Mcap(mcap_store::McapStoreReader::try_new(path)?),
        })
    }

    /// The flavour.
    pub fn kind(&self) -> StoreKind {
        match self {
            StoreReader::Parquet(_) => StoreKind::Parquet,
            StoreReader::Mcap(_) => StoreKind::Mcap,
        }
    }

    /// The store's manifest.
    pub fn manifest(&self) -> &Manifest {
        match self {
            StoreReader::Parquet(r) => r.manifest(),
            StoreReader::Mcap(r) => r.manifest(),
        }
    }

    /// The episode index, in store order.
    pub fn index(&self) -> &[EpisodeMeta] {
        match self {
            StoreReader::Parquet(r) => r.index(),
            StoreReader::Mcap(r) => r.index(),
        }
    }

    /// Reads one episode by its position in the index (one seek).
    pub fn read_episode_at(&self, position: usize) -> Result<Episode> {
        match self {
            StoreReader::Parquet(r) => r.read_episode_at(position),
            StoreReader::Mcap(r) => r.read_episode_at(position),
        }
    }

    /// Steps `start..start + len` of the episode at `position`, as an [`Episode`] of `len`
    /// steps (its arrays hold those steps only): only their rows (Parquet) or the chunks of
    /// their log-time range (MCAP) are read, however long the episode, e.g. a segment's
    /// camera frames for a clip.
    pub fn read_steps_at(&self, position: usize, start: usize, len: usize) -> Result<Episode> {
        let meta = self.index().get(position).ok_or(Error::NoSuchEpisode { episode_id: position as u64 })?;
        if len == 0 || start + len > meta.length as usize {
            return Err(Error::InvalidEpisode { episode_id: meta.episode_id, reason: format!("steps {start}..{} are not inside it ({} steps)", start + len, meta.length) });
        }
        match self {
            StoreReader::Parquet(r) => r.read_steps_at(position, start, len),
            StoreReader::Mcap(r) => r.read_steps_at(position, start, len),
        }
    }

    /// Reads one episode by id.
    pub fn read_episode(&self, episode_id: u64) -> Result<Episode> {
        let pos = self
            .index()
            .binary_search_by_key(&episode_id, |m| m.episode_id)
            .map_err(|_| Error::NoSuchEpisode { episode_id })?;
        self.read_episode_at(pos)
    }

    /// Streams all episodes in store order; memory is one row group / chunk.
    pub fn episodes(&self) -> Result<Box<dyn Iterator<Item = Result<Episode>> + Send + '_>> {
        Ok(match self {
            StoreReader::Parquet(r) => Box::new(r.episodes()?),
            StoreReader::Mcap(r) => Box::new(r.episodes()?),
        })
    }
}
