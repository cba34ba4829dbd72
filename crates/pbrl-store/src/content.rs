//! The content hash of a store: SHA-256 over its episodes in store order, each field's bytes
//! as written, so that two stores hold the same data exactly when their hashes are equal,
//! whatever their flavour (Parquet or MCAP), row groups, chunks or manifest provenance (a
//! collection's wall time, the input paths). A writer computes it as it writes and records it
//! in the manifest as `content_sha256` (stores written before 2026-12-25 have none).
//!
//! The bytes, little-endian: `pbrl-content-1`, obs_dim and action_dim as u32; then per
//! episode its id (u64), its source (u32 byte length, UTF-8), its length n (u32), the n·obs_dim
//! observations, n·action_dim actions, n rewards and n·obs_dim next observations as f32 bits,
//! n `terminated` and n `truncated` bytes (0 or 1), then for each of success (n bytes), the
//! simulator states (f32 bits) and the frames (each a u32 byte length and its bytes) a 0 byte
//! when the episode has none, else a 1 byte and the values. `tools/check_store.py
//! content-hash` is a second implementation.
use crate::Episode;
use sha2::{Digest, Sha256};

/// A running content hash (see the module documentation).
#[derive(Clone)]
pub struct ContentHash(Sha256);

impl ContentHash {
    /// The hash of a store of these widths before its first episode.
    pub fn new(obs_dim: usize, action_dim: usize) -> Self {
        let mut h = Sha256::new();
        h.update(b"pbrl-content-1");
        h.update((obs_dim as u32).to_le_bytes());
        h.update((action_dim as u32).to_le_bytes());
        ContentHash(h)
    }

    /// Adds the next episode.
    pub fn add(&mut self, ep: &Episode) {
        let h = &mut self.0;
        h.update(ep.episode_id.to_le_bytes());
        h.update((ep.source.len() as u32).to_le_bytes());
        h.update(ep.source.as_bytes());
        h.update((ep.len() as u32).to_le_bytes());
        for v in [&ep.obs, &ep.action, &ep.reward, &ep.next_obs] {
            floats(h, v);
        }
        h.update(ep.terminated.iter().map(|&b| b as u8).collect::<Vec<u8>>());
        h.update(ep.truncated.iter().map(|&b| b as u8).collect::<Vec<u8>>());
        match &ep.success {
            None => h.update([0u8]),
            Some(s) => {
                h.update([1u8]);
                h.update(s.iter().map(|&b| b as u8).collect::<Vec<u8>>());
            }
        }
        match &ep.sim_state {
            None => h.update([0u8]),
            Some(s) => {
                h.update([1u8]);
                floats(h, s);
            }
        }
        match &ep.frames {
            None => h.update([0u8]),
            Some(f) => {
                h.update([1u8]);
                for frame in f {
                    h.update((frame.len() as u32).to_le_bytes());
                    h.update(frame);
                }
            }
        }
    }

    /// The hash, as 64 lowercase hex digits.
    pub fn hex(self) -> String {
        self.0.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// A [`ContentHash`] updated on a thread of its own from copies of the episodes, so that a
/// writer's own thread does not hash. At most one copy waits (a store of camera frames has
/// episodes of tens of megabytes): the hash runs at about 1.5 GB/s, faster than the writing.
pub struct HashThread {
    tx: Option<std::sync::mpsc::SyncSender<Episode>>,
    handle: Option<std::thread::JoinHandle<String>>,
}

impl HashThread {
    /// Starts the hashing thread of a store of these widths.
    pub fn start(obs_dim: usize, action_dim: usize) -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Episode>(1);
        let handle = std::thread::spawn(move || {
            let mut h = ContentHash::new(obs_dim, action_dim);
            for ep in rx {
                h.add(&ep);
            }
            h.hex()
        });
        HashThread { tx: Some(tx), handle: Some(handle) }
    }

    /// A finished hash (what a writer holds after `finish`).
    pub fn idle() -> Self {
        HashThread { tx: None, handle: None }
    }

    /// Hands the next episode to the thread.
    pub fn add(&mut self, ep: &Episode) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(ep.clone());
        }
    }

    /// The hash of every episode added (none from an idle one).
    pub fn finish(mut self) -> Option<String> {
        self.tx.take();
        self.handle.take().and_then(|h| h.join().ok())
    }
}

fn floats(h: &mut Sha256, v: &[f32]) {
    #[cfg(target_endian = "little")]
    {
        // SAFETY: an f32 slice is valid as bytes (no padding, any alignment for u8); on a
        // little-endian target those bytes are the little-endian encoding the layout names.
        let bytes = unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) };
        h.update(bytes);
    }
    #[cfg(not(target_endian = "little"))]
    {
        let mut buf = Vec::with_capacity(4 * v.len().min(16384));
        for chunk in v.chunks(16384) {
            buf.clear();
            buf.extend(chunk.iter().flat_map(|x| x.to_le_bytes()));
            h.update(&buf);
        }
    }
}
