//! The raw r̂ of a whole store, computed once and kept on disk rather than in memory: the
//! range pass of a training run and of `pbrl relabel` writes it episode by episode, and the
//! replay's loader (or the relabel's writing pass) reads it back by episode position. A
//! transformer's r̂ costs a forward pass over a window per step, so computing it twice
//! doubled a relabel's time; four bytes a transition on disk bound nothing in memory.
//!
//! The same file is kept between processes beside the reward model ([`SavedRewardKey`]):
//! every run of one reward model on one store (an agent's seeds, PT + IQL beside PT + PVO,
//! each `--resume`) reads r̂ from it instead of computing it again, which for the transformer
//! is minutes of a core per run.
use crate::{Error, Result};
use pbrl_store::Episode;
use std::path::{Path, PathBuf};

/// First bytes of a saved r̂ file; then a little-endian u32 header length, the JSON header
/// (`model_sha256`, `store_manifest_sha256`, `transitions`) and the raw r̂ of every transition
/// in store order, f32 little-endian.
const MAGIC: &[u8; 10] = b"PBRL-RHAT\n";

/// Where a reward model's raw r̂ over one store is kept between runs, and what identifies it:
/// `NAME.STORE.rhat` beside the model `NAME.safetensors`, STORE the first 16 hex digits of the
/// store manifest's SHA-256. A file whose header names another model (the model was trained
/// again under the same name) or another store, or whose length is not its header's, is
/// ignored and written again.
#[derive(Debug, Clone)]
pub struct SavedRewardKey {
    /// The file.
    pub path: PathBuf,
    /// SHA-256 of the model file's bytes.
    pub model_sha256: String,
    /// SHA-256 of the store's manifest (as preference sets record it).
    pub store_manifest_sha256: String,
}

impl SavedRewardKey {
    /// The key of model file `model` (hashed here) on the store whose manifest hashes to
    /// `store_manifest_sha256`.
    pub fn for_model(model: &Path, store_manifest_sha256: &str) -> Result<SavedRewardKey> {
        use sha2::Digest;
        let bytes = std::fs::read(model).map_err(|e| Error::Io { path: model.to_path_buf(), source: e })?;
        let model_sha256 = sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
        let stem = model.file_stem().and_then(|s| s.to_str()).unwrap_or("reward");
        let path = model.with_file_name(format!("{stem}.{}.rhat", &store_manifest_sha256[..store_manifest_sha256.len().min(16)]));
        Ok(SavedRewardKey { path, model_sha256, store_manifest_sha256: store_manifest_sha256.to_string() })
    }

    fn header(&self, transitions: u64) -> Vec<u8> {
        let json = serde_json::json!({ "model_sha256": self.model_sha256, "store_manifest_sha256": self.store_manifest_sha256, "transitions": transitions }).to_string();
        let mut h = MAGIC.to_vec();
        h.extend((json.len() as u32).to_le_bytes());
        h.extend(json.as_bytes());
        h
    }
}

/// The raw r̂ of every transition of a store, in store order, in an anonymous temporary
/// file (removed when the last handle closes): read back by episode position with
/// positional reads, from the loader thread and the trainer alike.
pub(crate) struct RewardCache {
    file: std::fs::File,
    /// First row of each episode position, and its length.
    rows: Vec<(u64, u32)>,
    episode_ids: Vec<u64>,
    writer: Option<std::io::BufWriter<std::fs::File>>,
    written: usize,
    /// Where the r̂ values start in `file` (after a saved file's header).
    data_offset: u64,
}

impl RewardCache {
    pub(crate) fn new(index: &[pbrl_store::EpisodeMeta]) -> Result<Self> {
        let file = tempfile::tempfile().map_err(|e| Error::Invalid(format!("cannot create the temporary r̂ file in {}: {e}", std::env::temp_dir().display())))?;
        let rows = Self::rows_of(index);
        let writer = Some(std::io::BufWriter::with_capacity(1 << 20, file.try_clone().map_err(|e| Error::Invalid(format!("temporary r̂ file: {e}")))?));
        Ok(RewardCache { file, rows, episode_ids: index.iter().map(|e| e.episode_id).collect(), writer, written: 0, data_offset: 0 })
    }

    fn rows_of(index: &[pbrl_store::EpisodeMeta]) -> Vec<(u64, u32)> {
        let mut first = 0u64;
        index.iter().map(|e| {
            let r = (first, e.length);
            first += e.length as u64;
            r
        }).collect()
    }

    /// The saved r̂ of `key` for the store of `index`, if its file is there and whole (its
    /// header names this model and store, and its length is the header's).
    pub(crate) fn load(key: &SavedRewardKey, index: &[pbrl_store::EpisodeMeta]) -> Option<RewardCache> {
        use std::os::unix::fs::FileExt;
        let file = std::fs::File::open(&key.path).ok()?;
        let rows = Self::rows_of(index);
        let transitions: u64 = index.iter().map(|e| e.length as u64).sum();
        let want = key.header(transitions);
        let mut got = vec![0u8; want.len()];
        file.read_exact_at(&mut got, 0).ok()?;
        let len = file.metadata().ok()?.len();
        (got == want && len == want.len() as u64 + 4 * transitions).then(|| RewardCache { file, rows, episode_ids: index.iter().map(|e| e.episode_id).collect(), writer: None, written: index.len(), data_offset: want.len() as u64 })
    }

    /// Writes this (complete) r̂ as `key`'s file, under a temporary name renamed at the end.
    pub(crate) fn save(&self, key: &SavedRewardKey) -> std::io::Result<()> {
        use std::io::Write;
        use std::os::unix::fs::FileExt;
        let transitions: u64 = self.rows.iter().map(|r| r.1 as u64).sum();
        let name = key.path.file_name().and_then(|n| n.to_str()).unwrap_or("reward.rhat");
        let tmp = key.path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
        let result = (|| {
            let mut w = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&tmp)?);
            w.write_all(&key.header(transitions))?;
            let mut buf = vec![0u8; 1 << 20];
            let (mut at, end) = (self.data_offset, self.data_offset + 4 * transitions);
            while at < end {
                let n = buf.len().min((end - at) as usize);
                self.file.read_exact_at(&mut buf[..n], at)?;
                w.write_all(&buf[..n])?;
                at += n as u64;
            }
            w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
            std::fs::rename(&tmp, &key.path)
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result
    }

    /// The raw r̂ of episode position `pos`.
    fn read(&self, pos: usize) -> std::io::Result<Vec<f32>> {
        use std::os::unix::fs::FileExt;
        let (first, len) = self.rows[pos];
        let mut bytes = vec![0u8; len as usize * 4];
        self.file.read_exact_at(&mut bytes, self.data_offset + first * 4)?;
        Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
    }

    /// Calls `f` with the raw r̂ of every episode, in index order.
    pub(crate) fn for_each_episode(&self, mut f: impl FnMut(&[f32])) -> Result<()> {
        for pos in 0..self.rows.len() {
            f(&self.read(pos).map_err(|e| Error::Invalid(format!("r̂ file: {e}")))?);
        }
        Ok(())
    }

    /// Appends episode `pos`'s r̂ (the range pass reads the episodes in index order).
    pub(crate) fn append(&mut self, pos: usize, episode_id: u64, r: &[f32]) -> Result<()> {
        use std::io::Write;
        if pos != self.written || self.episode_ids.get(pos) != Some(&episode_id) || self.rows[pos].1 as usize != r.len() {
            return Err(Error::Invalid(format!("the store's episodes are not read in index order (episode {episode_id} at position {pos})")));
        }
        let w = self.writer.as_mut().expect("appending before the first read");
        let bytes: Vec<u8> = r.iter().flat_map(|v| v.to_le_bytes()).collect();
        w.write_all(&bytes).map_err(|e| Error::Invalid(format!("temporary r̂ file: {e}")))?;
        self.written += 1;
        if self.written == self.rows.len() {
            self.writer.take().expect("writer").flush().map_err(|e| Error::Invalid(format!("temporary r̂ file: {e}")))?;
        }
        Ok(())
    }

    /// Refuses a store whose episode stream ended before its index did.
    pub(crate) fn check_complete(&self) -> Result<()> {
        if self.written != self.rows.len() {
            return Err(Error::Invalid(format!("the store yielded {} of the {} episodes of its index", self.written, self.rows.len())));
        }
        Ok(())
    }

    /// Replaces `ep.reward` by the raw r̂ of episode position `pos`.
    pub(crate) fn fill(&self, pos: usize, ep: &mut Episode) -> pbrl_store::Result<()> {
        let len = self.rows[pos].1;
        if self.episode_ids[pos] != ep.episode_id || len as usize != ep.len() {
            let e = std::io::Error::new(std::io::ErrorKind::InvalidData, format!("episode {} at position {pos} is not the one whose r̂ was computed (episode {}, {len} steps)", ep.episode_id, self.episode_ids[pos]));
            return Err(pbrl_store::Error::Io { path: std::env::temp_dir(), source: e });
        }
        ep.reward = self.read(pos).map_err(|e| pbrl_store::Error::Io { path: std::env::temp_dir(), source: e })?;
        Ok(())
    }
}
