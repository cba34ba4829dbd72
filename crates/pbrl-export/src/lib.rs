//! Exports of a pbrl store into the formats other offline-RL tools read, so that a dataset
//! made, mixed or filtered here loads unchanged where people train:
//!
//! | format | layout | what it cannot carry |
//! |---|---|---|
//! | [`ExportFormat::D4rlHdf5`] | one HDF5 file with the root datasets CORL and d3rlpy read (`observations`, `actions`, `rewards`, `next_observations`, `terminals`, `timeouts`) and `infos/success` | episode sources and ids |
//! | [`ExportFormat::Minari`] | a Minari 0.5 dataset directory (`data/metadata.json`, `data/main_data.hdf5` with `episode_{i}` groups) | episodes whose `next_obs[t] != obs[t+1]` inside them (refused: Minari keeps `T + 1` observations) |
//! | [`ExportFormat::LeRobot`] | a LeRobot v3.0 dataset directory (`meta/info.json`, `meta/episodes/`, `meta/tasks.parquet`, `meta/stats.json`, `data/chunk-*/file-*.parquet`) as `LeRobotDataset` loads it | each episode's last next observation; episodes with `next_obs[t] != obs[t+1]` inside them (refused); `sim_state` |
//! | [`ExportFormat::LirePickle`] | a pickle of a dict of numpy arrays (`observations`, `actions`, `next_observations`, `rewards`, `dones` = true terminations, `timeouts` = other episode ends, `success`) as LiRE loads it | episode sources and ids |
//!
//! Every writer streams the store one episode at a time (the pickle once per array), writes
//! under a temporary name beside the output and renames it at the end, so a failed export
//! leaves nothing behind. Reading an export back with `pbrl-data convert` gives the store's
//! episodes bit for bit (floats are written at the store's `f32`; Minari's rewards as `f64`,
//! which holds every `f32` exactly).
use pbrl_store::{Episode, StoreReader, TempOutput};
use std::path::{Path, PathBuf};

mod d4rl;
pub mod labels;
pub mod lerobot;
mod lire;
mod minari;

/// Formats a store can be exported to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    /// D4RL-style HDF5 file.
    D4rlHdf5,
    /// Minari dataset directory.
    Minari,
    /// LiRE / Choi et al. pickled replay buffer.
    LirePickle,
    /// LeRobot dataset directory (format v3.0).
    LeRobot,
}

impl ExportFormat {
    /// The name used on the command line and in summaries.
    pub fn name(self) -> &'static str {
        match self {
            ExportFormat::D4rlHdf5 => "d4rl-hdf5",
            ExportFormat::Minari => "minari",
            ExportFormat::LirePickle => "lire-pickle",
            ExportFormat::LeRobot => "lerobot",
        }
    }

    /// How many times the writer reads the store (the progress total is this times the
    /// store's transitions).
    pub fn passes(self, has_success: bool) -> u64 {
        match self {
            ExportFormat::D4rlHdf5 | ExportFormat::Minari | ExportFormat::LeRobot => 1,
            // One pass per array.
            ExportFormat::LirePickle => 6 + u64::from(has_success),
        }
    }
}

/// Errors of an export.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading the store failed.
    #[error(transparent)]
    Store(#[from] pbrl_store::Error),
    /// Writing the output failed.
    #[error("{path}: {message}")]
    Write { path: PathBuf, message: String },
    /// The store holds something the target format cannot represent.
    #[error("{path}: cannot export to {format}: {message}")]
    Unrepresentable { path: PathBuf, format: &'static str, message: String },
}

impl Error {
    pub(crate) fn write(path: &Path, message: impl std::fmt::Display) -> Error {
        Error::Write { path: path.to_path_buf(), message: message.to_string() }
    }
}

/// Result of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// What an export wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportSummary {
    /// Format written.
    pub format: &'static str,
    /// Output path.
    pub path: String,
    /// Episodes written.
    pub episodes: u64,
    /// Transitions written.
    pub transitions: u64,
    /// Whether per-step success flags were written.
    pub success: bool,
    /// What the format could not carry, in words.
    pub dropped: Vec<String>,
}

/// Options of an export.
#[derive(Debug, Clone, Default)]
pub struct ExportOptions {
    /// Replace an existing output.
    pub force: bool,
    /// Minari `dataset_id` (default `pbrl/NAME` with NAME the output directory's name).
    pub dataset_id: Option<String>,
    /// LeRobot frame rate (default: the one the store records, else [`lerobot::DEFAULT_FPS`]).
    pub fps: Option<f64>,
}

/// Progress callback: transitions processed so far and the total (over every pass).
pub type Progress<'a> = &'a mut dyn FnMut(u64, u64);

/// Writes the store read by `reader` (found at `store`) to `dest` in `format`.
pub fn export(reader: &StoreReader, store: &Path, format: ExportFormat, dest: &Path, opts: &ExportOptions, progress: Progress<'_>) -> Result<ExportSummary> {
    let m = reader.manifest();
    if m.episodes == 0 {
        return Err(Error::Unrepresentable { path: store.to_path_buf(), format: format.name(), message: "the store has no episodes".into() });
    }
    let has_success = reader.index().iter().any(|e| e.success.is_some());
    let out = TempOutput::new(dest, opts.force)?;
    let mut pass = Pass { reader, store, total: m.transitions * format.passes(has_success), done: 0, progress };
    let summary = match format {
        ExportFormat::D4rlHdf5 => d4rl::write(&mut pass, out.path(), has_success)?,
        ExportFormat::Minari => minari::write(&mut pass, out.path(), dest, opts, has_success)?,
        ExportFormat::LirePickle => lire::write(&mut pass, out.path(), has_success)?,
        ExportFormat::LeRobot => lerobot::write(&mut pass, out.path(), opts, has_success)?,
    };
    out.commit()?;
    Ok(ExportSummary { path: dest.display().to_string(), ..summary })
}

/// One or more passes over the store's episodes, reporting progress.
pub(crate) struct Pass<'a> {
    reader: &'a StoreReader,
    store: &'a Path,
    total: u64,
    done: u64,
    progress: Progress<'a>,
}

impl Pass<'_> {
    /// Calls `f` on every episode in store order.
    pub(crate) fn each(&mut self, mut f: impl FnMut(&Episode) -> Result<()>) -> Result<()> {
        for ep in self.reader.episodes()? {
            let ep = ep?;
            f(&ep)?;
            self.done += ep.len() as u64;
            (self.progress)(self.done, self.total);
        }
        Ok(())
    }

    pub(crate) fn manifest(&self) -> &pbrl_store::Manifest {
        self.reader.manifest()
    }

    /// The store's path, for errors about its contents.
    pub(crate) fn store(&self) -> PathBuf {
        self.store.to_path_buf()
    }
}

/// The index of the first step `t < len - 1` with `next_obs[t] != obs[t + 1]` (bit for bit).
pub(crate) fn first_break_inside(ep: &Episode) -> Option<usize> {
    let d = ep.obs_dim;
    (0..ep.len().saturating_sub(1)).find(|&t| ep.next_obs[t * d..(t + 1) * d].iter().zip(&ep.obs[(t + 1) * d..(t + 2) * d]).any(|(a, b)| a.to_bits() != b.to_bits()))
}

/// Whether the episode ends with neither flag set (the formats that keep only flags turn
/// that end into a time-limit end).
pub(crate) fn ends_unflagged(ep: &Episode) -> bool {
    let n = ep.len();
    n > 0 && !ep.terminated[n - 1] && !ep.truncated[n - 1]
}

/// `rows x width` values as a 2-D view.
pub(crate) fn view2<'a>(values: &'a [f32], rows: usize, width: usize, path: &Path) -> Result<ndarray::ArrayView2<'a, f32>> {
    ndarray::ArrayView2::from_shape((rows, width), values).map_err(|e| Error::write(path, e))
}
