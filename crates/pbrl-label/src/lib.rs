//! People label segment pairs.
//!
//! * [`journal`]: the append-only labelling journal (JSON lines, one `fsync`ed line per
//!   answer), tied to its store and candidate set by their hashes; replaying it gives each
//!   annotator's answers with undos applied.
//! * [`queue`]: the sequence of pairs an annotator is shown, a pure function of the
//!   candidates, the gold settings and the annotator's name, so that a restarted server
//!   resumes exactly where the journal stops.
//! * [`agreement`]: per-annotator agreement with gold pairs and with the candidates' teacher,
//!   Cohen's κ between annotators, time per label.
//! * [`clips`]: segments rendered again from their recorded simulator states, ahead of the
//!   page.
//! * [`server`]: the local web server and its one page (served from the binary).
#![deny(missing_docs)]

pub mod agreement;
pub mod clips;
pub mod journal;
pub mod queue;
pub mod server;

use std::path::PathBuf;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The store failed.
    #[error(transparent)]
    Store(#[from] pbrl_store::Error),
    /// The preference-set layer failed.
    #[error(transparent)]
    Pairs(#[from] pbrl_pairs::Error),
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
    /// A bad argument.
    #[error("{0}")]
    Invalid(String),
}

impl Error {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Error::Io { path: path.to_path_buf(), source }
    }
    pub(crate) fn format(path: &std::path::Path, message: impl Into<String>) -> Self {
        Error::Format { path: path.to_path_buf(), message: message.into() }
    }
}

/// Result of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// SHA-256 of a file's bytes, hex.
pub fn file_sha256(path: &std::path::Path) -> Result<String> {
    use sha2::Digest;
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut h = sha2::Sha256::new();
    std::io::copy(&mut f, &mut h).map_err(|e| Error::io(path, e))?;
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}
