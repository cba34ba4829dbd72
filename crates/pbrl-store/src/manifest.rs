//! `manifest.json` (Parquet flavour) / the `pbrl.dataset` metadata record (MCAP flavour).
use crate::{Error, Result};
use std::path::Path;

/// Value of the manifest's `format` field.
pub const FORMAT_NAME: &str = "pbrl-trajectory";
/// Store contract version this crate writes for a store with a `frame` column (3) ; a store
/// with a `sim_state` column and no frames is written as version 2, a store with neither as
/// version 1, byte for byte as before those columns existed.
pub const FORMAT_VERSION: u32 = 3;
/// Oldest store contract version this crate reads.
pub const OLDEST_FORMAT_VERSION: u32 = 1;

/// What the optional per-step `sim_state` column of a store holds: the simulator state that
/// renders step t again (the state at s_t, before a_t). Store contract version 2.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SimState {
    /// Values per step.
    pub dim: usize,
    /// How a renderer applies them: `mujoco-metaworld` (MuJoCo qpos, qvel, mocap_pos,
    /// mocap_quat, then the model's body_pos and site_pos, which Meta-World moves at each
    /// reset) or `mujoco-dm_control` (physics.get_state(): qpos, qvel, act).
    pub kind: String,
    /// The named parts, in order, with their lengths (summing to `dim`).
    pub layout: Vec<(String, usize)>,
}

/// What the optional per-step `frame` column of a store holds: one camera image per step
/// (the image at s_t), kept encoded as it was recorded. Store contract version 3.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Frames {
    /// `jpeg` or `png`: how every frame is encoded.
    pub encoding: String,
    /// Where the frames came from (the recording's topic, the dataset's feature).
    pub source: String,
}

/// The frame encodings a store may hold.
pub const FRAME_ENCODINGS: &[&str] = &["jpeg", "png"];

/// The encoding of an image by its first bytes (`jpeg`: `FF D8 FF`, `png`: its signature).
pub fn frame_encoding(bytes: &[u8]) -> Option<&'static str> {
    if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some("jpeg")
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some("png")
    } else {
        None
    }
}

/// What a store holds and where it came from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// Always [`FORMAT_VERSION`].
    pub version: u32,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Environment id, where known.
    pub env: Option<String>,
    /// Number of episodes.
    pub episodes: u64,
    /// Number of transitions.
    pub transitions: u64,
    /// Per-dimension mean of `obs` over all transitions.
    pub obs_mean: Vec<f64>,
    /// Per-dimension population standard deviation of `obs`.
    pub obs_std: Vec<f64>,
    /// The inputs, in the order they were read.
    pub sources: Vec<SourceInfo>,
    /// The tool that wrote the store.
    pub writer: WriterInfo,
    /// The per-step simulator state column, where the store has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim_state: Option<SimState>,
    /// The per-step camera frame column, where the store has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<Frames>,
    /// Fields added by later tools (mixture composition, collection recipe, ...).
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// One input of a store.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SourceInfo {
    /// Path as given.
    pub path: String,
    /// SHA-256 of the input bytes (for a directory input, of its main file).
    pub sha256: String,
    /// Detected or given format (`lire-pickle`, `ipl-npz`, ...).
    pub format: String,
    /// How episode boundaries were found, where that had to be decided.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boundaries: Option<String>,
    /// Episodes taken from it.
    pub episodes: u64,
    /// Transitions taken from it.
    pub transitions: u64,
    /// Episodes or steps left out, with the reason.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

/// Writer name and version.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WriterInfo {
    /// Tool name.
    pub tool: String,
    /// Tool version.
    pub version: String,
}

impl Default for WriterInfo {
    fn default() -> Self {
        WriterInfo { tool: "pbrl-store".into(), version: env!("CARGO_PKG_VERSION").into() }
    }
}

impl Manifest {
    /// Reads, parses and checks the manifest file at `path`.
    pub fn read(path: &Path) -> Result<Manifest> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Manifest::from_json(path, &text)
    }

    /// Parses and checks a manifest read from `path`.
    pub fn from_json(path: &Path, text: &str) -> Result<Manifest> {
        let m: Manifest = serde_json::from_str(text)
            .map_err(|e| Error::format(path, format!("invalid manifest: {e}")))?;
        if m.format != FORMAT_NAME {
            return Err(Error::format(path, format!("manifest format is '{}', expected '{FORMAT_NAME}'", crate::excerpt(&m.format))));
        }
        if !(OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&m.version) {
            return Err(Error::format(path, format!("store version {} is not supported (this build reads versions {OLDEST_FORMAT_VERSION} to {FORMAT_VERSION})", m.version)));
        }
        if let Some(s) = &m.sim_state {
            if m.version < 2 || s.dim == 0 || s.layout.iter().map(|(_, n)| n).sum::<usize>() != s.dim {
                return Err(Error::format(path, format!("manifest sim_state is inconsistent (dim {}, layout {:?}, store version {})", s.dim, s.layout, m.version)));
            }
        }
        if let Some(f) = &m.frames {
            if m.version < 3 || !FRAME_ENCODINGS.contains(&f.encoding.as_str()) {
                return Err(Error::format(path, format!("manifest frames are inconsistent (encoding '{}', store version {})", crate::excerpt(&f.encoding), m.version)));
            }
        }
        if m.obs_mean.len() != m.obs_dim || m.obs_std.len() != m.obs_dim {
            return Err(Error::format(path, "manifest obs_mean/obs_std do not match obs_dim"));
        }
        Ok(m)
    }

    /// The contract version a store is written as: 3 with a `frame` column, 2 with a
    /// `sim_state` column only, 1 with neither (so that such stores stay what they were).
    pub fn version_for(sim_state: Option<&SimState>, frames: Option<&Frames>) -> u32 {
        match (sim_state, frames) {
            (_, Some(_)) => FORMAT_VERSION,
            (Some(_), None) => 2,
            (None, None) => OLDEST_FORMAT_VERSION,
        }
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("manifest serialises")
    }
}
