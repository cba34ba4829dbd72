//! Mixture datasets: exact numbers of episodes drawn without replacement from several
//! stores, copied intact into a new store.
//!
//! For the paper's expert/random mixtures (§5, appendix G.1): with `N` trajectories and
//! random ratio `R`, `round(N·R)` random episodes (half away from zero) and `N − round(N·R)`
//! expert episodes. Episodes are read one at a time by their index (one seek each), so
//! memory does not depend on the stores' size.
use crate::rng::Rng;
use crate::{Error, Result};
use pbrl_store::{StoreReader, StoreWriter, StoreWriterOptions, WriteSummary};
use std::path::Path;

/// One input of a mixture.
pub struct MixInput<'a> {
    /// Role in the mixture (`expert`, `random`, ...), recorded in the manifest.
    pub role: String,
    /// Store path as given.
    pub path: String,
    /// The opened store.
    pub reader: &'a StoreReader,
    /// Episodes to take.
    pub take: u64,
}

/// `(expert, random)` counts for `n` trajectories at random ratio `r`.
pub fn expert_random_counts(n: u64, r: f64) -> Result<(u64, u64)> {
    if !(0.0..=1.0).contains(&r) {
        return Err(Error::Invalid(format!("--random-ratio must be in [0, 1], got {r}")));
    }
    let random = (n as f64 * r).round() as u64;
    Ok((n - random, random))
}

/// `k` distinct positions of `0..n` drawn uniformly (partial Fisher–Yates), ascending.
pub fn choose(n: u64, k: u64, rng: &mut Rng) -> Vec<usize> {
    let mut pool: Vec<usize> = (0..n as usize).collect();
    for i in 0..k as usize {
        let j = i + rng.below((n as usize - i) as u64) as usize;
        pool.swap(i, j);
    }
    let mut chosen = pool[..k as usize].to_vec();
    chosen.sort_unstable();
    chosen
}

/// Writes the mixture to `out`; episodes get new ids `0..` in input order, keep their
/// source labels and data bit for bit.
pub fn mix(inputs: &[MixInput<'_>], seed: u64, out: &Path, force: bool) -> Result<WriteSummary> {
    let first = inputs.first().ok_or_else(|| Error::Invalid("nothing to mix".into()))?;
    let m0 = first.reader.manifest();
    for inp in inputs {
        let m = inp.reader.manifest();
        if (m.obs_dim, m.action_dim) != (m0.obs_dim, m0.action_dim) {
            return Err(Error::Invalid(format!("{}: obs/action dims {}/{} differ from {}/{} of {}", inp.path, m.obs_dim, m.action_dim, m0.obs_dim, m0.action_dim, first.path)));
        }
        if m.env != m0.env {
            return Err(Error::Invalid(format!("{}: environment {:?} differs from {:?} of {}", inp.path, m.env, m0.env, first.path)));
        }
        let have = inp.reader.index().len() as u64;
        if inp.take > have {
            return Err(Error::Invalid(format!("{}: {} {} episodes needed, the store has {have}", inp.path, inp.take, inp.role)));
        }
    }
    let mut rng = Rng::new(seed);
    let picks: Vec<Vec<usize>> = inputs.iter().map(|i| choose(i.reader.index().len() as u64, i.take, &mut rng)).collect();
    let composition: Vec<serde_json::Value> = inputs
        .iter()
        .map(|i| {
            serde_json::json!({
                "role": i.role, "store": i.path, "taken": i.take,
                "available": i.reader.index().len(),
                "manifest_sha256": crate::prefs::manifest_sha256(i.reader.manifest()),
            })
        })
        .collect();
    let total: u64 = inputs.iter().map(|i| i.take).sum();
    let opts = StoreWriterOptions::new(m0.obs_dim, m0.action_dim)
        .with_env(m0.env.clone())
        .with_force(force)
        .with_allow_non_finite(true)
        .with_sources(inputs.iter().flat_map(|i| i.reader.manifest().sources.clone()).collect());
    // simulator states travel when every input records them the same way
    let states = m0.sim_state.clone().filter(|s| inputs.iter().all(|i| i.reader.manifest().sim_state.as_ref() == Some(s)));
    let keep_states = states.is_some();
    // and so do camera frames
    let frames = m0.frames.clone().filter(|f| inputs.iter().all(|i| i.reader.manifest().frames.as_ref() == Some(f)));
    let keep_frames = frames.is_some();
    let mut opts = opts.with_sim_state(states).with_frames(frames);
    opts.extra.insert("mixture".into(), serde_json::json!({ "seed": seed, "trajectories": total, "inputs": composition }));
    let mut w = StoreWriter::create(out, opts)?;
    let mut next_id = 0u64;
    for (inp, pick) in inputs.iter().zip(&picks) {
        for &pos in pick {
            let mut ep = inp.reader.read_episode_at(pos)?;
            if !keep_states {
                ep.sim_state = None;
            }
            if !keep_frames {
                ep.frames = None;
            }
            ep.episode_id = next_id;
            next_id += 1;
            w.write_episode(&ep)?;
        }
    }
    Ok(w.finish()?)
}
