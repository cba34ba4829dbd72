//! A store whose reward column is a reward model's r̂, scaled as training scales it, so that
//! other tools (d3rlpy, CORL, Minari, through `pbrl-data convert --to …`) train on a
//! preference-learned reward. Two streaming passes over the store, one episode in memory:
//! the first computes raw r̂ and its statistics for the scaling ([`crate::run::RewardStats`])
//! into the file kept beside the model ([`crate::reward_cache::SavedRewardKey`]; read from
//! there instead when an earlier run or relabel of the model on this store left it), the
//! second writes every episode with its reward replaced by the scaled r̂ read back from that
//! file (r̂ is computed once: a transformer's costs a window's forward pass per step);
//! everything else (observations,
//! actions, flags, episode ids and boundaries, sources) is copied as it is.
use crate::reward::RewardModel;
use crate::reward_cache::SavedRewardKey;
use crate::run::{RewardScale, RewardScaling, RewardSource};
use crate::{Error, Result};
use pbrl_store::{StoreReader, StoreWriter, StoreWriterOptions, WriteSummary};
use std::path::Path;

/// What [`relabel`] wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Relabelled {
    /// The output store.
    pub output: WriteSummary,
    /// The scaling applied to raw r̂.
    pub scaling: RewardScaling,
}

/// Writes `store` with its reward column replaced by `model`'s r̂ scaled by `scale` into
/// `out`. `model_path` and the SHA-256 of its bytes are recorded in the manifest's `relabel`
/// field with the scaling; `progress` hears of every episode of each pass (`pass` 0 then 1).
#[allow(clippy::too_many_arguments)]
pub fn relabel(store: &StoreReader, store_name: &str, model: &RewardModel, model_path: &Path, scale: RewardScale, out: &Path, force: bool, progress: &mut dyn FnMut(usize, u64)) -> Result<Relabelled> {
    let m = store.manifest();
    if model.dims() != (m.obs_dim, m.action_dim) {
        return Err(Error::Invalid(format!("{}: the reward model is for obs/action {}/{}, the store has {}/{}", model_path.display(), model.dims().0, model.dims().1, m.obs_dim, m.action_dim)));
    }
    // raw r̂ once, from the file an earlier run or relabel of this model on this store left
    // beside the model when it is there, else computed and left there
    let store_sha256 = pbrl_pairs::prefs::manifest_sha256(m);
    let key = SavedRewardKey::for_model(model_path, &store_sha256)?;
    let (cache, stats) = crate::run::reward_range(store, RewardSource::Model(model), Some(&key), &mut |n| progress(0, n))?;
    let scaling = stats.scaling(scale);
    let mut opts = StoreWriterOptions::new(m.obs_dim, m.action_dim).with_env(m.env.clone()).with_force(force).with_allow_non_finite(true).with_sources(m.sources.clone()).with_sim_state(m.sim_state.clone()).with_frames(m.frames.clone());
    opts.extra = m.extra.clone();
    opts.extra.insert(
        "relabel".into(),
        serde_json::json!({
            "input": store_name,
            "input_manifest_sha256": store_sha256,
            "reward_model": model_path.display().to_string(),
            "reward_model_sha256": key.model_sha256,
            "reward": "the reward model's r̂ (the ensemble mean r̂(s, a), or the transformer's r̂ at the end of its window), then (r̂ − shift) / divisor, clamped to [0, 1] for min-max",
            "scaling": scaling,
        }),
    );
    let mut w = StoreWriter::create(out, opts)?;
    for (pos, ep) in store.episodes()?.enumerate() {
        let mut ep = ep?;
        cache.fill(pos, &mut ep)?;
        ep.reward = ep.reward.iter().map(|&x| scaling.apply(x)).collect();
        w.write_episode(&ep)?;
        progress(1, ep.len() as u64);
    }
    Ok(Relabelled { output: w.finish()?, scaling })
}
