//! The raw r̂ of a whole store, computed once and kept on disk rather than in memory: the
//! range pass of a training run and of `pbrl relabel` writes it episode by episode, and the
//! replay's loader (or the relabel's writing pass) reads it back by episode position. A
//! transformer's r̂ costs a forward pass over a window per step, so computing it twice
//! doubled a relabel's time; four bytes a transition on disk bound nothing in memory.
use crate::{Error, Result};
use pbrl_store::Episode;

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
}

impl RewardCache {
    pub(crate) fn new(index: &[pbrl_store::EpisodeMeta]) -> Result<Self> {
        let file = tempfile::tempfile().map_err(|e| Error::Invalid(format!("cannot create the temporary r̂ file in {}: {e}", std::env::temp_dir().display())))?;
        let mut first = 0u64;
        let rows = index.iter().map(|e| {
            let r = (first, e.length);
            first += e.length as u64;
            r
        }).collect();
        let writer = Some(std::io::BufWriter::with_capacity(1 << 20, file.try_clone().map_err(|e| Error::Invalid(format!("temporary r̂ file: {e}")))?));
        Ok(RewardCache { file, rows, episode_ids: index.iter().map(|e| e.episode_id).collect(), writer, written: 0 })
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
        use std::os::unix::fs::FileExt;
        let (first, len) = self.rows[pos];
        if self.episode_ids[pos] != ep.episode_id || len as usize != ep.len() {
            let e = std::io::Error::new(std::io::ErrorKind::InvalidData, format!("episode {} at position {pos} is not the one whose r̂ was computed (episode {}, {len} steps)", ep.episode_id, self.episode_ids[pos]));
            return Err(pbrl_store::Error::Io { path: std::env::temp_dir(), source: e });
        }
        let mut bytes = vec![0u8; len as usize * 4];
        self.file.read_exact_at(&mut bytes, first * 4).map_err(|e| pbrl_store::Error::Io { path: std::env::temp_dir(), source: e })?;
        ep.reward = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        Ok(())
    }
}
