//! pbrl stores as inputs: Parquet → MCAP and back, bit for bit.
use crate::{Error, Format, IngestOptions, Result, Sink, Source, SourceInfo};
use pbrl_store::StoreReader;
use std::path::{Path, PathBuf};

/// An opened pbrl store.
pub struct StoreSource {
    path: PathBuf,
    reader: StoreReader,
    format: Format,
    label: Option<String>,
}

impl StoreSource {
    /// Opens the store (manifest and episode index).
    pub fn open(path: &Path, format: Format, opts: &IngestOptions) -> Result<Self> {
        let reader = StoreReader::open(path)?;
        let found = match reader.kind() {
            pbrl_store::StoreKind::Parquet => Format::Parquet,
            pbrl_store::StoreKind::Mcap => Format::Mcap,
        };
        if found != format {
            return Err(Error::format(path, format!("is a {} store, not {}", found.name(), format.name())));
        }
        Ok(StoreSource { path: path.to_path_buf(), reader, format, label: opts.source_label.clone() })
    }
}

impl Source for StoreSource {
    fn dims(&self) -> (usize, usize) {
        let m = self.reader.manifest();
        (m.obs_dim, m.action_dim)
    }

    fn env(&self) -> Option<String> {
        self.reader.manifest().env.clone()
    }

    fn format(&self) -> Format {
        self.format
    }

    fn upstream_sources(&self) -> Vec<SourceInfo> {
        self.reader.manifest().sources.clone()
    }

    fn manifest_extra(&self) -> serde_json::Map<String, serde_json::Value> {
        self.reader.manifest().extra.clone()
    }

    fn sim_state(&self) -> Option<pbrl_store::SimState> {
        self.reader.manifest().sim_state.clone()
    }

    fn frames(&self) -> Option<pbrl_store::Frames> {
        self.reader.manifest().frames.clone()
    }

    fn stream(&mut self, first_episode_id: u64, sink: &mut Sink<'_>) -> Result<SourceInfo> {
        // The first input keeps its episode ids, so a store converts to the other flavour
        // unchanged; later inputs are renumbered after the ones already written.
        let mut transitions = 0u64;
        let mut episodes = 0u64;
        for ep in self.reader.episodes()? {
            let mut ep = ep?;
            if first_episode_id > 0 {
                ep.episode_id = first_episode_id + episodes;
            }
            if let Some(l) = &self.label {
                ep.source = l.clone();
            }
            transitions += ep.len() as u64;
            episodes += 1;
            sink(ep)?;
        }
        Ok(SourceInfo {
            path: self.path.display().to_string(),
            sha256: String::new(),
            format: self.format.name().into(),
            boundaries: Some("store-episode-index".into()),
            episodes,
            transitions,
            notes: Vec::new(),
        })
    }
}
