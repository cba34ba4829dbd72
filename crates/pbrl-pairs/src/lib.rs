//! Segment pairs and scripted preference teachers over pbrl trajectory stores.
//!
//! * [`segments`]: segments of `L` consecutive steps inside one episode, drawn so that
//!   every valid segment is equally likely; the same sampler serves the trainer's
//!   unlabelled pairs ([`batch`]).
//! * [`teacher`]: the oracle and B-Pref's stochastic, mistake, skip, equal and myopic
//!   teachers.
//! * [`prefs`]: preference sets (Parquet), sampled with a teacher or brought in from a
//!   labels file, tied to their store by the manifest's SHA-256.
//! * [`mix`]: mixture datasets (exact composition, episodes copied intact).
//! * [`rng`]: the seeded generator that makes all of it reproducible bit for bit.
//!
//! ```no_run
//! use pbrl_pairs::prefs::{sample_preferences, write_prefs, PairsOptions};
//! use pbrl_pairs::{segments::StartMode, teacher::Teacher};
//! let store = pbrl_store::StoreReader::open("drawer.parquet".as_ref())?;
//! let opts = PairsOptions { pairs: 1000, segment_len: 25, start_mode: StartMode::Uniform,
//!     teacher: Teacher::Oracle { tie_threshold: 12.5 }, seed: 0, distinct: false, embed: false };
//! let set = sample_preferences(&store, "drawer.parquet", &opts)?;
//! write_prefs("prefs.parquet".as_ref(), &set, false)?;
//! # Ok::<(), pbrl_pairs::Error>(())
//! ```
#![deny(missing_docs)]

pub mod batch;
pub mod mix;
pub mod prefs;
pub mod rng;
pub mod segments;
pub mod teacher;

use std::path::{Path, PathBuf};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The store failed.
    #[error(transparent)]
    Store(#[from] pbrl_store::Error),
    /// An I/O error on `path`.
    #[error("{}: {source}", path.display())]
    Io {
        /// File involved.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// A file is not what it should be.
    #[error("{}: {message}", path.display())]
    Format {
        /// File involved.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// No episode is long enough for one segment.
    #[error("no episode holds a segment of {segment_len} steps (the longest has {longest})")]
    NoSegments {
        /// Segment length asked for.
        segment_len: u32,
        /// Longest episode.
        longest: u32,
    },
    /// Too few segments for distinct pairs.
    #[error("{pairs} pairs of distinct segments need {} segments, the store holds {segments}", 2 * pairs)]
    TooFewSegments {
        /// Pairs asked for.
        pairs: u64,
        /// Segments available.
        segments: u64,
    },
    /// A labels file row is wrong.
    #[error("{}: row {row}: {message}", path.display())]
    Labels {
        /// Labels file.
        path: PathBuf,
        /// 1-based data row.
        row: usize,
        /// What is wrong.
        message: String,
    },
    /// An invalid request.
    #[error("{0}")]
    Invalid(String),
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
    pub(crate) fn parquet(path: &Path, e: impl std::fmt::Display) -> Error {
        Error::Format { path: path.to_path_buf(), message: format!("parquet: {e}") }
    }
}
