//! One episode in memory, and its row in the episode index.

/// One episode: `len()` steps, each field stored flat (row-major for vectors).
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Episode id, increasing in store order.
    pub episode_id: u64,
    /// Source label (`expert`, `random`, the input file, ...).
    pub source: String,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// `len() * obs_dim` observations s_t.
    pub obs: Vec<f32>,
    /// `len() * action_dim` actions a_t.
    pub action: Vec<f32>,
    /// `len()` ground-truth rewards r_t.
    pub reward: Vec<f32>,
    /// `len() * obs_dim` next observations s_{t+1}.
    pub next_obs: Vec<f32>,
    /// True terminal at step t (only ever at the last step).
    pub terminated: Vec<bool>,
    /// Time-limit or end-of-log cut at step t (only ever at the last step).
    pub truncated: Vec<bool>,
    /// Per-step task success, where the source records it.
    pub success: Option<Vec<bool>>,
    /// `len() * dim` simulator states (the state at s_t), in stores with a `sim_state`
    /// column ([`crate::SimState`]).
    pub sim_state: Option<Vec<f32>>,
    /// `len()` encoded camera frames (the image at s_t), in stores with a `frame` column
    /// ([`crate::Frames`]).
    pub frames: Option<Vec<Vec<u8>>>,
}

impl Episode {
    /// An empty episode with the given id, source and widths.
    pub fn new(episode_id: u64, source: impl Into<String>, obs_dim: usize, action_dim: usize) -> Self {
        Episode {
            episode_id,
            source: source.into(),
            obs_dim,
            action_dim,
            obs: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            success: None,
            sim_state: None,
            frames: None,
        }
    }

    /// An empty episode of an index row, with room for the `meta.length` steps a reader is
    /// about to append.
    pub fn for_meta(meta: &EpisodeMeta, obs_dim: usize, action_dim: usize) -> Self {
        let mut ep = Episode::new(meta.episode_id, meta.source.clone(), obs_dim, action_dim);
        let n = meta.length as usize;
        ep.obs.reserve_exact(n * obs_dim);
        ep.next_obs.reserve_exact(n * obs_dim);
        ep.action.reserve_exact(n * action_dim);
        ep
    }

    /// Checks that a reader found the `meta.length` steps the index of the store at `path`
    /// promised.
    pub(crate) fn check_length(&self, meta: &EpisodeMeta, path: &std::path::Path) -> crate::Result<()> {
        if self.len() != meta.length as usize {
            return Err(crate::Error::format(path, format!("episode {} has {} transitions, the index says {}", meta.episode_id, self.len(), meta.length)));
        }
        Ok(())
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// Whether the episode has no steps.
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// Appends one step. `success` must be given for every step or for none.
    #[allow(clippy::too_many_arguments)]
    pub fn push_step(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminated: bool,
        truncated: bool,
        success: Option<bool>,
    ) {
        self.obs.extend_from_slice(obs);
        self.action.extend_from_slice(action);
        self.reward.push(reward);
        self.next_obs.extend_from_slice(next_obs);
        self.terminated.push(terminated);
        self.truncated.push(truncated);
        if let Some(s) = success {
            self.success.get_or_insert_with(Vec::new).push(s);
        }
    }

    /// Undiscounted return, accumulated in f64 in step order.
    pub fn episode_return(&self) -> f64 {
        self.reward.iter().map(|&r| r as f64).sum()
    }

    /// The episode's index row (with `first_row` left to the writer).
    pub fn meta(&self, first_row: u64) -> EpisodeMeta {
        EpisodeMeta {
            episode_id: self.episode_id,
            source: self.source.clone(),
            length: self.len() as u32,
            episode_return: self.episode_return(),
            success: self.success.as_ref().map(|s| s.iter().any(|&b| b)),
            terminated: self.terminated.last().copied().unwrap_or(false),
            truncated: self.truncated.last().copied().unwrap_or(false),
            first_row,
        }
    }
}

/// One row of the episode index (`episodes.parquet`, the `/pbrl/episode` topic).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeMeta {
    /// Episode id.
    pub episode_id: u64,
    /// Source label.
    pub source: String,
    /// Number of steps.
    pub length: u32,
    /// Undiscounted return.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Succeeded at any step, where known.
    pub success: Option<bool>,
    /// Ended in a true terminal state.
    pub terminated: bool,
    /// Cut by a time limit or the end of the log.
    pub truncated: bool,
    /// Index of its first transition in the whole store.
    pub first_row: u64,
}
