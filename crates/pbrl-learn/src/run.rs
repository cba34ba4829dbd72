//! The PVO run loop: replay, batches, metrics, policy export.
//!
//! This first version keeps the whole store resident (episodes with normalised observations
//! and scaled r̂ computed once as they are loaded); the bounded-memory streaming replay,
//! checkpoints and `--resume` of the issue are still to come.
use crate::pvo::{Pvo, PvoConfig, SegmentPairBatch, TransitionBatch};
use crate::reward::{RewardEnsemble, OBS_STD_EPS};
use crate::{Error, Result};
use pbrl_pairs::batch::PairBatch;
use pbrl_pairs::rng::Rng;
use pbrl_pairs::segments::{SegmentSampler, StartMode};
use pbrl_store::{Episode, StoreReader};
use std::io::Write;
use std::path::Path;
use tch::{Device, Tensor};

/// Options of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunOptions {
    /// Gradient steps.
    pub steps: usize,
    /// Seed of the networks and of the batch draws.
    pub seed: u64,
    /// A metrics line every this many steps.
    pub log_every: usize,
}

/// What a finished run reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunSummary {
    /// Steps done.
    pub steps: usize,
    /// Steps per second.
    pub steps_per_second: f64,
    /// r̂ range before min-max scaling.
    pub reward_hat_min: f64,
    /// See `reward_hat_min`.
    pub reward_hat_max: f64,
}

struct Replay {
    episodes: Vec<Episode>,
    cum: Vec<u64>,
    obs_dim: usize,
    action_dim: usize,
}

/// Loads every episode, normalises observations and replaces rewards by scaled r̂.
fn load_replay(store: &StoreReader, reward: &RewardEnsemble) -> Result<(Replay, f64, f64)> {
    let m = store.manifest();
    let (od, ad) = (m.obs_dim, m.action_dim);
    let mut episodes = Vec::with_capacity(store.index().len());
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let scale: Vec<f32> = m.obs_std.iter().map(|s| (s + OBS_STD_EPS) as f32).collect();
    let mean: Vec<f32> = m.obs_mean.iter().map(|&v| v as f32).collect();
    for ep in store.episodes()? {
        let mut ep = ep?;
        let n = ep.len() as i64;
        let r = reward.reward(&Tensor::from_slice(&ep.obs).view([n, od as i64]), &Tensor::from_slice(&ep.action).view([n, ad as i64]));
        ep.reward = Vec::<f32>::try_from(r.to_device(Device::Cpu).contiguous().view([-1])).map_err(Error::Torch)?;
        for &v in &ep.reward {
            lo = lo.min(v as f64);
            hi = hi.max(v as f64);
        }
        for o in [&mut ep.obs, &mut ep.next_obs] {
            for (i, v) in o.iter_mut().enumerate() {
                let j = i % od;
                *v = (*v - mean[j]) / scale[j];
            }
        }
        episodes.push(ep);
    }
    if episodes.is_empty() {
        return Err(Error::Invalid("the store has no episodes".into()));
    }
    // Min-max scale r̂ to [0, 1] over the dataset (LiRE's IQL; the same for PVO and IQL).
    let span = (hi - lo).max(1e-12);
    for ep in &mut episodes {
        for v in &mut ep.reward {
            *v = ((*v as f64 - lo) / span) as f32;
        }
    }
    let mut total = 0;
    let cum = episodes.iter().map(|e| {
        total += e.len() as u64;
        total
    }).collect();
    Ok((Replay { episodes, cum, obs_dim: od, action_dim: ad }, lo, hi))
}

impl Replay {
    fn transitions(&self, rng: &mut Rng, n: usize, device: Device) -> TransitionBatch {
        let total = *self.cum.last().unwrap();
        let (mut obs, mut act) = (Vec::with_capacity(n * self.obs_dim), Vec::with_capacity(n * self.action_dim));
        for _ in 0..n {
            let u = rng.below(total);
            let e = self.cum.partition_point(|&c| c <= u);
            let t = (u - if e == 0 { 0 } else { self.cum[e - 1] }) as usize;
            let ep = &self.episodes[e];
            obs.extend_from_slice(&ep.obs[t * self.obs_dim..(t + 1) * self.obs_dim]);
            act.extend_from_slice(&ep.action[t * self.action_dim..(t + 1) * self.action_dim]);
        }
        TransitionBatch {
            obs: Tensor::from_slice(&obs).view([n as i64, self.obs_dim as i64]).to_device(device),
            action: Tensor::from_slice(&act).view([n as i64, self.action_dim as i64]).to_device(device),
        }
    }
}

fn pair_tensors(b: &PairBatch, od: usize, ad: usize, device: Device) -> SegmentPairBatch {
    let (p, l) = (b.pairs as i64, b.segment_len as i64);
    let f = |v: &[f32], w: usize| Tensor::from_slice(v).view([p, 2, l, w as i64]).to_device(device);
    let not_done: Vec<f32> = b.terminated.iter().map(|&t| if t { 0.0 } else { 1.0 }).collect();
    SegmentPairBatch {
        obs: f(&b.obs, od),
        action: f(&b.action, ad),
        next_obs: f(&b.next_obs, od),
        not_done: Tensor::from_slice(&not_done).view([p, 2, l]).to_device(device),
        reward_hat: Tensor::from_slice(&b.reward).view([p, 2, l]).to_device(device),
    }
}

/// Trains PVO on `store` with rewards from `reward`, writing `config.json`,
/// `metrics.jsonl`, `policy.safetensors` and `policy.json` into `out_dir`.
pub fn train_pvo(store: &StoreReader, reward: &RewardEnsemble, cfg: PvoConfig, opts: &RunOptions, out_dir: &Path, device: Device, progress: &mut dyn FnMut(usize, &crate::pvo::StepMetrics)) -> Result<RunSummary> {
    let m = store.manifest();
    if (reward.obs_dim, reward.action_dim) != (m.obs_dim, m.action_dim) {
        return Err(Error::Invalid(format!("reward model is for obs/action {}/{}, the store has {}/{}", reward.obs_dim, reward.action_dim, m.obs_dim, m.action_dim)));
    }
    let (replay, lo, hi) = load_replay(store, reward)?;
    let sampler = SegmentSampler::new(replay.episodes.iter().map(|e| e.len() as u32), cfg.segment_len, StartMode::Uniform);
    if sampler.segments() == 0 {
        return Err(Error::Invalid(format!("no episode holds a segment of {} steps", cfg.segment_len)));
    }
    let io = |p: &Path, e: std::io::Error| Error::Io { path: p.to_path_buf(), source: e };
    std::fs::create_dir_all(out_dir).map_err(|e| io(out_dir, e))?;
    let config = serde_json::json!({ "algorithm": "pvo", "pvo": cfg, "run": opts, "store_manifest_sha256": pbrl_pairs::prefs::manifest_sha256(m), "reward_hat_scaling": { "kind": "min-max to [0, 1] over the dataset", "min": lo, "max": hi } });
    let cpath = out_dir.join("config.json");
    std::fs::write(&cpath, serde_json::to_string_pretty(&config).unwrap()).map_err(|e| io(&cpath, e))?;
    tch::manual_seed(opts.seed as i64);
    let mut agent = Pvo::new(replay.obs_dim, replay.action_dim, cfg.clone(), device)?;
    let mut rng = Rng::new(opts.seed);
    let mut pairs = PairBatch::default();
    let mpath = out_dir.join("metrics.jsonl");
    let mut metrics = std::io::BufWriter::new(std::fs::File::create(&mpath).map_err(|e| io(&mpath, e))?);
    let start = std::time::Instant::now();
    for step in 1..=opts.steps {
        let t = replay.transitions(&mut rng, cfg.batch, device);
        pairs.fill(&replay.episodes, &sampler, &mut rng, cfg.pairs);
        let p = pair_tensors(&pairs, replay.obs_dim, replay.action_dim, device);
        let sm = agent.train_step(&t, &p);
        if step % opts.log_every.max(1) == 0 || step == opts.steps {
            let mut line = serde_json::to_value(&sm).unwrap();
            line["step"] = step.into();
            line["steps_per_second"] = (step as f64 / start.elapsed().as_secs_f64()).into();
            writeln!(metrics, "{line}").map_err(|e| io(&mpath, e))?;
            metrics.flush().map_err(|e| io(&mpath, e))?;
        }
        progress(step, &sm);
    }
    export_policy(&agent, m, &cfg, out_dir)?;
    Ok(RunSummary { steps: opts.steps, steps_per_second: opts.steps as f64 / start.elapsed().as_secs_f64(), reward_hat_min: lo, reward_hat_max: hi })
}

/// `policy.safetensors` (`mean.l{i}.weight|bias`, `log_std`) and `policy.json`: enough for a
/// numpy script to reproduce the deterministic action
/// `tanh(MLP((obs − obs_mean) / (obs_std + obs_std_eps)))`.
fn export_policy(agent: &Pvo, m: &pbrl_store::Manifest, cfg: &PvoConfig, out_dir: &Path) -> Result<()> {
    let mut vars: Vec<(String, Tensor)> = agent.pi_vs.variables().into_iter().map(|(n, t)| (n, t.to_device(Device::Cpu))).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let refs: Vec<(&str, &Tensor)> = vars.iter().map(|(n, t)| (n.as_str(), t)).collect();
    let tmp = out_dir.join("policy.safetensors.tmp");
    Tensor::write_safetensors(&refs, &tmp)?;
    let spec = serde_json::json!({
        "format": "pbrl-policy", "obs_dim": m.obs_dim, "action_dim": m.action_dim,
        "obs_mean": m.obs_mean, "obs_std": m.obs_std, "obs_std_eps": OBS_STD_EPS,
        "hidden": cfg.hidden, "activation": "relu", "output": "tanh",
        "layers": "mean.l0 .. mean.lN (weight [out, in], bias [out])",
        "action": "tanh(mlp((obs - obs_mean) / (obs_std + obs_std_eps)))",
    });
    let jtmp = out_dir.join("policy.json.tmp");
    let io = |p: &Path, e: std::io::Error| Error::Io { path: p.to_path_buf(), source: e };
    std::fs::write(&jtmp, serde_json::to_string_pretty(&spec).unwrap()).map_err(|e| io(&jtmp, e))?;
    std::fs::rename(&tmp, out_dir.join("policy.safetensors")).map_err(|e| io(&tmp, e))?;
    std::fs::rename(&jtmp, out_dir.join("policy.json")).map_err(|e| io(&jtmp, e))?;
    Ok(())
}

/// Deterministic actions of an exported policy for raw observations (`[n·obs_dim]`).
pub fn policy_actions(run_dir: &Path, obs: &[f32]) -> Result<Vec<f32>> {
    let spec: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("policy.json")).map_err(|e| Error::Io { path: run_dir.join("policy.json"), source: e })?)
        .map_err(|e| Error::Invalid(format!("policy.json: {e}")))?;
    let od = spec["obs_dim"].as_u64().unwrap_or(0) as usize;
    let ad = spec["action_dim"].as_u64().unwrap_or(0) as usize;
    let hidden: Vec<i64> = serde_json::from_value(spec["hidden"].clone()).map_err(|e| Error::Invalid(e.to_string()))?;
    let mean: Vec<f32> = spec["obs_mean"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
    let std: Vec<f32> = spec["obs_std"].as_array().unwrap().iter().map(|v| (v.as_f64().unwrap() + OBS_STD_EPS) as f32).collect();
    let mut vs = tch::nn::VarStore::new(Device::Cpu);
    let cfg = PvoConfig { hidden, ..Default::default() };
    let agent_pi = crate::pvo::GaussianPolicy::new(&vs.root(), od as i64, ad as i64, &cfg.hidden);
    vs.load(run_dir.join("policy.safetensors"))?;
    let n = obs.len() / od;
    let x: Vec<f32> = obs.iter().enumerate().map(|(i, &v)| (v - mean[i % od]) / std[i % od]).collect();
    let a = tch::no_grad(|| agent_pi.mean(&Tensor::from_slice(&x).view([n as i64, od as i64])));
    Ok(Vec::<f32>::try_from(a.contiguous().view([-1]))?)
}
