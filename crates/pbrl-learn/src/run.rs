//! The run loop, once for every agent ([`train`], generic over [`Agent`]): replay, batches,
//! metrics, evaluation, checkpoints, policy export.
//!
//! Replay is [`StreamingReplay`]: memory bounded by `--memory`, not by the store.
//! Atomic checkpoints (networks, targets, Adam moments, RNG, replay state) and `--resume`.
use crate::agent::{Agent, LabelledPairBatch, SegmentPairBatch, TransitionBatch};
use crate::policy::GaussianPolicy;
use crate::reward::{RewardModel, OBS_STD_EPS};
use crate::reward_cache::{RewardCache, SavedRewardKey};
use crate::{Error, Result};
use pbrl_pairs::batch::PairBatch;
use pbrl_pairs::rng::Rng;
use pbrl_pairs::segments::{SegmentSampler, StartMode};
use pbrl_store::{Episode, StoreReader};
use std::io::Write;
use std::path::Path;
use tch::{Device, Tensor};

/// How r̂ (the reward ensemble's mean, in (−1, 1)) is scaled before training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardScale {
    /// Min-max over the dataset to [0, 1] (LiRE's IQL).
    #[default]
    MinMax,
    /// The ensemble mean as it is.
    Raw,
    /// Standardised over the dataset: `(r̂ − mean) / std`.
    Standard,
}

/// Where the per-step reward that an agent learns from comes from.
#[derive(Clone, Copy)]
pub enum RewardSource<'a> {
    /// r̂ of a reward model learnt from preferences (the setting of the paper): the MLP
    /// ensemble's mean, or the Preference Transformer's windowed r̂.
    Model(&'a RewardModel),
    /// The store's own `reward` column: the ground truth that the preference labels stand
    /// in for. A run on it is the upper bound of the preference-based runs (LiRE's tables
    /// report IQL with it), and it tells a reward model that misleads an agent from an agent
    /// that cannot learn from the data.
    Store,
}

impl RewardSource<'_> {
    /// The reward of every step of `ep`, as a `[len]` tensor (on the model's device).
    pub fn per_step(&self, ep: &Episode, obs_dim: usize, action_dim: usize) -> Tensor {
        let len = ep.len() as i64;
        match self {
            RewardSource::Model(m) => {
                let _ = (len, obs_dim, action_dim);
                m.episode_reward(ep)
            }
            RewardSource::Store => Tensor::from_slice(&ep.reward),
        }
    }

}

/// Running statistics of raw r̂ over a store: what its scaling ([`RewardScaling`]) needs.
#[derive(Debug, Clone, Copy)]
pub struct RewardStats {
    lo: f64,
    hi: f64,
    count: f64,
    sum: f64,
    sum_sq: f64,
}

impl Default for RewardStats {
    fn default() -> Self {
        RewardStats { lo: f64::INFINITY, hi: f64::NEG_INFINITY, count: 0.0, sum: 0.0, sum_sq: 0.0 }
    }
}

impl RewardStats {
    /// Adds one episode's raw r̂ `[len]`.
    pub fn add(&mut self, r: &Tensor) {
        self.lo = self.lo.min(r.min().double_value(&[]));
        self.hi = self.hi.max(r.max().double_value(&[]));
        let r = r.to_kind(tch::Kind::Double);
        self.count += r.numel() as f64;
        self.sum += r.sum(tch::Kind::Double).double_value(&[]);
        self.sum_sq += r.square().sum(tch::Kind::Double).double_value(&[]);
    }

    /// The scaling `scale` gives with these statistics.
    pub fn scaling(&self, scale: RewardScale) -> RewardScaling {
        let mean = self.sum / self.count.max(1.0);
        let std = (self.sum_sq / self.count.max(1.0) - mean * mean).max(0.0).sqrt();
        let span = (self.hi - self.lo).max(1e-12);
        let (shift, divisor, clamp_unit) = match scale {
            RewardScale::MinMax => (self.lo, span, true),
            RewardScale::Raw => (0.0, 1.0, false),
            RewardScale::Standard => (mean, std.max(1e-12), false),
        };
        RewardScaling { kind: scale, min: self.lo, max: self.hi, mean, std, shift, divisor, clamp_unit }
    }
}

/// How raw r̂ becomes the reward an agent learns from: `(raw − shift) / divisor`, clamped to
/// [0, 1] for min-max; with the dataset statistics it came from (what `config.json` and a
/// relabelled store's manifest record).
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct RewardScaling {
    /// The kind.
    pub kind: RewardScale,
    /// Raw r̂ over the dataset: min, max, mean, std.
    pub min: f64,
    /// See `min`.
    pub max: f64,
    /// See `min`.
    pub mean: f64,
    /// See `min`.
    pub std: f64,
    /// Subtracted first.
    pub shift: f64,
    /// Then divided by.
    pub divisor: f64,
    /// Then clamped to [0, 1] (min-max).
    pub clamp_unit: bool,
}

impl RewardScaling {
    /// The scaled reward of raw r̂ `raw`.
    pub fn apply(&self, raw: f32) -> f32 {
        let x = (raw as f64 - self.shift) / self.divisor;
        (if self.clamp_unit { x.clamp(0.0, 1.0) } else { x }) as f32
    }
}

/// What config.json records as `run.reward_model` for a run on [`RewardSource::Store`].
pub const TRUE_REWARD_LABEL: &str = "true reward (the store's reward column)";

/// Options of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunOptions {
    /// Gradient steps.
    pub steps: usize,
    /// Seed of the networks and of the batch draws.
    pub seed: u64,
    /// A metrics line every this many steps.
    pub log_every: usize,
    /// Resident replay budget in bytes.
    pub memory_bytes: u64,
    /// Swap one resident episode every this many steps (when the store does not fit).
    pub refresh_every: usize,
    /// An atomic checkpoint every this many steps.
    pub checkpoint_every: usize,
    /// Continue from the run directory's last checkpoint.
    #[serde(skip)]
    pub resume: bool,
    /// The reward model's path (or that the run used the store's true reward), recorded so
    /// that config.json says how to rerun.
    pub reward_model: String,
    /// Evaluate the policy every this many steps (0: never), through the `evaluate`
    /// callback of [`train`].
    pub eval_every: usize,
    /// How r̂ is scaled (the same for every agent).
    pub reward_scale: RewardScale,
    /// Denormals flushed to zero (`--flush-denormals`, see [`crate::set_flush_denormals`]).
    /// Left out of config.json when off, so that the configs of runs made before the flag
    /// existed still match (and resume).
    #[serde(skip_serializing_if = "is_false")]
    pub flush_denormals: bool,
    /// The preference set an agent that learns from the labels themselves (IPL) draws its
    /// labelled pairs from; left out of config.json for the others.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prefs: Option<String>,
    /// Where the reward model's raw r̂ over this store is kept between runs (read when it is
    /// there and whole, else computed and written); none: computed for this process only.
    #[serde(skip)]
    pub saved_reward: Option<crate::reward_cache::SavedRewardKey>,
}

/// The labelled pairs of a preference set in memory, normalised as the replay normalises
/// the store: what an agent that learns from the labels (IPL) draws its batches from. Read
/// from the preference set by every process of a run, never copied into a checkpoint (the
/// run's generator, which is, decides which pairs are drawn).
pub struct LabelledPairs {
    obs: Tensor,
    action: Tensor,
    next_obs: Tensor,
    not_done: Tensor,
    label: Tensor,
    /// Pairs held.
    pub pairs: usize,
    /// Steps per segment.
    pub segment_len: usize,
}

impl LabelledPairs {
    /// Reads the preference set `prefs` of `store` (refused when made on another store) and
    /// the steps of its segments, normalising observations by `(x − mean) / scale`.
    pub fn load(store: &StoreReader, prefs: &Path, mean: &[f32], scale: &[f32], device: Device) -> Result<Self> {
        let (_, rows) = crate::reward::load_prefs(store, prefs)?;
        if rows.is_empty() {
            return Err(Error::Invalid(format!("{}: the preference set has no pairs", prefs.display())));
        }
        let steps = pbrl_pairs::prefs::segment_steps_of(store, &rows)?;
        let m = store.manifest();
        let (od, ad, n, l) = (m.obs_dim, m.action_dim, rows.len(), rows[0].length as usize);
        let norm = |v: &[f32]| -> Vec<f32> { v.iter().enumerate().map(|(i, &x)| (x - mean[i % od]) / scale[i % od]).collect() };
        let (mut obs, mut action, mut next_obs, mut not_done) = (Vec::with_capacity(n * 2 * l * od), Vec::with_capacity(n * 2 * l * ad), Vec::with_capacity(n * 2 * l * od), Vec::with_capacity(n * 2 * l));
        for pair in &steps {
            for seg in pair {
                obs.extend(norm(&seg.obs));
                next_obs.extend(norm(&seg.next_obs));
                action.extend_from_slice(&seg.action);
                not_done.extend(seg.terminated.iter().map(|&t| if t { 0f32 } else { 1.0 }));
            }
        }
        let shape = |w: usize| -> Vec<i64> { if w == 0 { vec![n as i64, 2, l as i64] } else { vec![n as i64, 2, l as i64, w as i64] } };
        Ok(LabelledPairs {
            obs: Tensor::from_slice(&obs).view(shape(od).as_slice()).to_device(device),
            action: Tensor::from_slice(&action).view(shape(ad).as_slice()).to_device(device),
            next_obs: Tensor::from_slice(&next_obs).view(shape(od).as_slice()).to_device(device),
            not_done: Tensor::from_slice(&not_done).view(shape(0).as_slice()).to_device(device),
            label: Tensor::from_slice(&rows.iter().map(|r| r.label).collect::<Vec<f32>>()).to_device(device),
            pairs: n,
            segment_len: l,
        })
    }

    /// `pairs` pairs drawn uniformly with replacement, each segment cut to the `window`
    /// steps from one offset drawn for the whole batch (the whole segment when `window` is 0
    /// or longer than the set's segments).
    pub fn batch(&self, rng: &mut Rng, pairs: usize, window: u32) -> LabelledPairBatch {
        let l = self.segment_len;
        let w = if window == 0 { l } else { (window as usize).min(l) };
        let idx: Vec<i64> = (0..pairs).map(|_| rng.below(self.pairs as u64) as i64).collect();
        let offset = rng.below((l - w + 1) as u64) as i64;
        let idx = Tensor::from_slice(&idx).to_device(self.obs.device());
        let take = |t: &Tensor| t.index_select(0, &idx).narrow(2, offset, w as i64).contiguous();
        let obs = take(&self.obs);
        let zeros = Tensor::zeros([pairs as i64, 2, w as i64], (tch::Kind::Float, self.obs.device()));
        LabelledPairBatch { pairs: SegmentPairBatch { obs, action: take(&self.action), next_obs: take(&self.next_obs), not_done: take(&self.not_done), reward_hat: zeros }, label: self.label.index_select(0, &idx) }
    }

    /// An empty batch, for the agents that use no labels.
    pub fn empty(od: usize, ad: usize, device: Device) -> LabelledPairBatch {
        let z = |w: i64| Tensor::zeros([0, 2, 1, w], (tch::Kind::Float, device));
        LabelledPairBatch { pairs: SegmentPairBatch { obs: z(od as i64), action: z(ad as i64), next_obs: z(od as i64), not_done: Tensor::zeros([0, 2, 1], (tch::Kind::Float, device)), reward_hat: Tensor::zeros([0, 2, 1], (tch::Kind::Float, device)) }, label: Tensor::zeros([0], (tch::Kind::Float, device)) }
    }
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// What an evaluation callback reports: `(success rate, mean return)`.
pub type EvalResult = Result<(f64, f64)>;

/// The policy as an evaluation callback sees it: raw observation → deterministic action.
pub type ActFn<'a> = &'a dyn Fn(&[f32]) -> Result<Vec<f32>>;

/// The JSON half of a checkpoint (`checkpoint.json`); the tensors are in `tensors`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CheckpointMeta {
    /// Steps done.
    pub step: usize,
    /// The batch generator.
    pub rng: Rng,
    /// The replay buffer.
    pub replay: ReplayState,
    /// Adam step counts, in the agent's optimiser order.
    pub adam_steps: Vec<i64>,
    /// File with networks, target networks and Adam moments.
    pub tensors: String,
}

fn save_checkpoint<A: Agent>(dir: &Path, agent: &A, meta: &CheckpointMeta) -> Result<()> {
    let io = |p: &Path, e: std::io::Error| Error::Io { path: p.to_path_buf(), source: e };
    let mut named: Vec<(String, Tensor)> = Vec::new();
    for (prefix, vs) in agent.stores() {
        named.extend(vs.variables().into_iter().map(|(n, t)| (format!("{prefix}.{n}"), t)));
    }
    for (prefix, opt) in agent.optimizers() {
        named.extend(opt.state(prefix));
    }
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let refs: Vec<(&str, &Tensor)> = named.iter().map(|(n, t)| (n.as_str(), t)).collect();
    let tpath = dir.join(&meta.tensors);
    let ttmp = dir.join(format!("{}.tmp", meta.tensors));
    Tensor::write_safetensors(&refs, &ttmp)?;
    std::fs::rename(&ttmp, &tpath).map_err(|e| io(&tpath, e))?;
    // checkpoint.json is renamed into place last: it is the commit.
    let jpath = dir.join("checkpoint.json");
    let jtmp = dir.join("checkpoint.json.tmp");
    std::fs::write(&jtmp, serde_json::to_string_pretty(meta).unwrap()).map_err(|e| io(&jtmp, e))?;
    std::fs::rename(&jtmp, &jpath).map_err(|e| io(&jpath, e))?;
    for e in std::fs::read_dir(dir).map_err(|e| io(dir, e))?.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with("checkpoint-") && name.ends_with(".safetensors") && name != meta.tensors {
            let _ = std::fs::remove_file(e.path());
        }
    }
    Ok(())
}

fn load_checkpoint<A: Agent>(dir: &Path, agent: &mut A) -> Result<CheckpointMeta> {
    let jpath = dir.join("checkpoint.json");
    let bad = |m: String| Error::Invalid(format!("{}: corrupt checkpoint: {m}", jpath.display()));
    let text = std::fs::read_to_string(&jpath).map_err(|e| Error::Io { path: jpath.clone(), source: e })?;
    let meta: CheckpointMeta = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let tpath = dir.join(&meta.tensors);
    let tensors: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(&tpath).map_err(|e| bad(format!("{}: {e}", tpath.display())))?.into_iter().collect();
    for (prefix, vs) in agent.stores() {
        tch::no_grad(|| -> Result<()> {
            for (n, mut var) in vs.variables() {
                let key = format!("{prefix}.{n}");
                let src = tensors.get(&key).ok_or_else(|| bad(format!("missing '{key}'")))?;
                if src.size() != var.size() {
                    return Err(bad(format!("'{key}' has shape {:?}, the network {:?} (different --hidden?)", src.size(), var.size())));
                }
                var.copy_(src);
            }
            Ok(())
        })?;
    }
    let mut opts = agent.optimizers_mut();
    if opts.len() != meta.adam_steps.len() {
        return Err(bad(format!("{} optimiser step counts for {} optimisers", meta.adam_steps.len(), opts.len())));
    }
    for ((prefix, opt), &t) in opts.iter_mut().zip(&meta.adam_steps) {
        opt.load_state(prefix, t, &tensors).map_err(bad)?;
    }
    Ok(meta)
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

/// Bytes an episode takes in the resident buffer.
fn episode_bytes(ep: &Episode) -> u64 {
    let n = ep.len() as u64;
    n * ((2 * ep.obs_dim + ep.action_dim + 1) as u64 * 4 + 2) + 64
}

/// Parses `64MiB`, `512MiB`, `2GiB`, `100MB`, `4096` (bytes).
pub fn parse_size(s: &str) -> Result<u64> {
    let t = s.trim();
    let split = t.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num.parse().map_err(|_| Error::Invalid(format!("'{s}' is not a size (e.g. 512MiB, 2GiB)")))?;
    let mult: f64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "kib" => 1024.0,
        "mib" => 1024.0 * 1024.0,
        "gib" => 1024.0 * 1024.0 * 1024.0,
        "kb" => 1e3,
        "mb" => 1e6,
        "gb" => 1e9,
        other => return Err(Error::Invalid(format!("unknown size unit '{other}' in '{s}' (B, KiB, MiB, GiB, KB, MB, GB)"))),
    };
    Ok((v * mult) as u64)
}

/// The replay's part of a checkpoint.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ReplayState {
    /// Store positions of the resident episodes, in buffer order.
    pub resident: Vec<usize>,
    /// Episodes that entered the buffer.
    pub loaded: u64,
    /// Episodes taken from the loader.
    pub received: u64,
    /// The eviction generator.
    pub rng: Rng,
    /// Whether the whole store is resident.
    pub all_resident: bool,
}

/// Episodes the replay loader fetches at once from a store in a bucket.
const REMOTE_LOADS_IN_FLIGHT: usize = 8;

/// Streaming replay with bounded memory.
///
/// A loader thread reads whole episodes from the store (one seek each) in a seeded,
/// reshuffled-every-epoch order and hands them over a bounded channel; the trainer keeps
/// as many as `budget_bytes` allows resident (observations normalised, rewards replaced by
/// scaled r̂) and, every `refresh_every` steps, swaps one
/// seeded-random resident episode for the next one from the loader. The swap happens at a
/// fixed step whatever the loader's timing (the trainer blocks on the channel if it must),
/// so a run is deterministic. When the whole store fits, every episode is loaded once and
/// the loader stops: plain uniform sampling over the dataset.
///
/// r̂ is computed once per transition, in the pass over the store that measures its range,
/// and kept in a temporary file (4 bytes per transition, not in memory); the loader reads an
/// episode's r̂ beside its transitions, so an episode entering the buffer costs the trainer
/// no reward-model forward pass (it did: ≈ 115 MFLOP per 500-step episode, a quarter of a
/// PVO step, every `refresh_every` steps).
pub struct StreamingReplay {
    resident: Vec<Episode>,
    bytes: u64,
    budget: u64,
    rx: Option<std::sync::mpsc::Receiver<(usize, pbrl_store::Result<Episode>)>>,
    /// Store positions of the resident episodes, in buffer order.
    positions: Vec<usize>,
    loader: Option<std::thread::JoinHandle<()>>,
    cum: Vec<u64>,
    sampler: SegmentSampler,
    segment_len: u32,
    rng: Rng,
    mean: Vec<f32>,
    scale: Vec<f32>,
    lo: f64,
    span: f64,
    /// r̂ = (raw − shift) / divisor, clamped to [0, 1] for min-max.
    shift: f64,
    divisor: f64,
    clamp_unit: bool,
    /// Mean and standard deviation of raw r̂ over the dataset.
    r_mean: f64,
    r_std: f64,
    /// Episodes that entered the buffer so far.
    pub loaded: u64,
    /// Episodes taken from the loader (entered or not): its position, for a resume.
    received: u64,
    all_resident: bool,
}

impl StreamingReplay {
    /// Scales an episode's raw r̂ (in `ep.reward`, from the loader) and normalises its
    /// observations.
    fn prepare(&self, mut ep: Episode) -> Episode {
        let od = ep.obs_dim;
        for v in ep.reward.iter_mut() {
            *v = RewardScaling { kind: RewardScale::Raw, min: 0.0, max: 0.0, mean: 0.0, std: 0.0, shift: self.shift, divisor: self.divisor, clamp_unit: self.clamp_unit }.apply(*v);
        }
        for o in [&mut ep.obs, &mut ep.next_obs] {
            for (i, v) in o.iter_mut().enumerate() {
                let j = i % od;
                *v = (*v - self.mean[j]) / self.scale[j];
            }
        }
        ep
    }

    fn next_raw(&mut self) -> Result<Option<(usize, Episode)>> {
        match self.rx.as_ref().map(|rx| rx.recv()) {
            Some(Ok((pos, ep))) => {
                self.received += 1;
                Ok(Some((pos, ep?)))
            }
            _ => Ok(None),
        }
    }

    fn rebuild(&mut self) {
        let mut total = 0;
        self.cum = self.resident.iter().map(|e| {
            total += e.len() as u64;
            total
        }).collect();
        self.sampler = SegmentSampler::new(self.resident.iter().map(|e| e.len() as u32), self.segment_len, StartMode::Uniform);
    }

    /// Opens the store a second time for the loader, measures the reward's (r̂'s or the
    /// store's own) range, mean and standard deviation over the whole store (one streaming
    /// pass), then fills the buffer up to the budget with it scaled as `scale` says.
    #[allow(clippy::too_many_arguments)]
    pub fn start(store_path: &Path, store: &StoreReader, reward: RewardSource<'_>, scale: RewardScale, budget_bytes: u64, segment_len: u32, seed: u64, resume: Option<&ReplayState>, saved: Option<&SavedRewardKey>) -> Result<Self> {
        let m = store.manifest();
        let n = store.index().len();
        if n == 0 {
            return Err(Error::Invalid("the store has no episodes".into()));
        }
        let (cache, stats) = reward_range(store, reward, saved, &mut |_| {})?;
        let sc = stats.scaling(scale);
        let (lo, span, r_mean, r_std) = (sc.min, (sc.max - sc.min).max(1e-12), sc.mean, sc.std);
        let (shift, divisor, clamp_unit) = (sc.shift, sc.divisor, sc.clamp_unit);
        let cache = std::sync::Arc::new(cache);
        let (tx, rx) = std::sync::mpsc::sync_channel::<(usize, pbrl_store::Result<Episode>)>(4);
        let path = store_path.to_path_buf();
        let loader_cache = cache.clone();
        // A resumed loader replays its seeded order and skips what the trainer took before.
        let mut skip = resume.map(|r| r.received).unwrap_or(0);
        // From a bucket each episode costs a round trip (tens of ms): several are fetched at
        // once. From disk one at a time is fast enough and leaves the cores to training.
        let concurrency = if pbrl_store::object::is_url(store_path) { REMOTE_LOADS_IN_FLIGHT } else { 1 };
        let loader = std::thread::Builder::new()
            .name("pbrl-replay-loader".into())
            .spawn(move || {
                let reader = match StoreReader::open(&path) {
                    Ok(r) => r,
                    Err(e) => {
                        let _ = tx.send((usize::MAX, Err(e)));
                        return;
                    }
                };
                let mut rng = Rng::new(seed ^ 0x6C8E_9CF5_7093_2BD5);
                loop {
                    let mut order: Vec<usize> = (0..n).collect();
                    for i in (1..n).rev() {
                        order.swap(i, rng.below(i as u64 + 1) as usize);
                    }
                    let skipped = skip.min(order.len() as u64);
                    skip -= skipped;
                    let skipped = skipped as usize;
                    let load = |pos: usize| reader.read_episode_at(pos).and_then(|mut ep| loader_cache.fill(pos, &mut ep).map(|()| ep));
                    for window in order[skipped..].chunks(concurrency) {
                        // Read together, handed over in order: the trainer sees the same
                        // sequence however many are in flight.
                        let eps: Vec<pbrl_store::Result<Episode>> = if window.len() == 1 {
                            vec![load(window[0])]
                        } else {
                            std::thread::scope(|sc| {
                                let handles: Vec<_> = window.iter().map(|&pos| sc.spawn(move || load(pos))).collect();
                                handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(pbrl_store::Error::Poisoned))).collect()
                            })
                        };
                        for (&pos, ep) in window.iter().zip(eps) {
                            if tx.send((pos, ep)).is_err() {
                                return;
                            }
                        }
                    }
                }
            })
            .map_err(|e| Error::Invalid(format!("cannot start the replay loader: {e}")))?;
        let mut r = StreamingReplay {
            resident: Vec::new(),
            bytes: 0,
            budget: budget_bytes,
            rx: Some(rx),
            loader: Some(loader),
            cum: Vec::new(),
            sampler: SegmentSampler::new(std::iter::empty(), segment_len, StartMode::Uniform),
            segment_len,
            rng: Rng::new(seed ^ 0x1B87_3593_D5A2_A4C1),
            mean: m.obs_mean.iter().map(|&v| v as f32).collect(),
            scale: m.obs_std.iter().map(|s| (s + OBS_STD_EPS) as f32).collect(),
            lo,
            span,
            shift,
            divisor,
            clamp_unit,
            r_mean,
            r_std,
            loaded: 0,
            received: 0,
            all_resident: false,
            positions: Vec::new(),
        };
        if let Some(st) = resume {
            r.rng = st.rng.clone();
            r.loaded = st.loaded;
            r.received = st.received;
            for &pos in &st.resident {
                let mut ep = store.read_episode_at(pos)?;
                cache.fill(pos, &mut ep)?;
                r.bytes += episode_bytes(&ep);
                let ep = r.prepare(ep);
                r.resident.push(ep);
                r.positions.push(pos);
            }
            r.all_resident = st.all_resident;
            if r.all_resident {
                r.rx = None;
            }
            r.rebuild();
            return Ok(r);
        }
        // Initial fill: until the budget is reached or every episode is in.
        let mut pending = None;
        while (r.resident.len() as u64) < n as u64 {
            let Some((pos, ep)) = r.next_raw()? else { break };
            let cost = episode_bytes(&ep);
            if r.bytes + cost > budget_bytes {
                pending = Some(ep);
                break;
            }
            let ep = r.prepare(ep);
            r.bytes += cost;
            r.loaded += 1;
            r.resident.push(ep);
            r.positions.push(pos);
        }
        if r.resident.is_empty() {
            let need = pending.as_ref().map(episode_bytes).unwrap_or(0);
            return Err(Error::Invalid(format!("--memory {budget_bytes} bytes is too small for one episode ({need} bytes)")));
        }
        drop(pending);
        if r.resident.len() == n {
            r.all_resident = true;
            r.rx = None; // the loader sees the closed channel and stops
        }
        r.rebuild();
        if r.sampler.segments() == 0 {
            return Err(Error::Invalid(format!("no resident episode holds a segment of {segment_len} steps (raise --memory, or no episode is that long)")));
        }
        Ok(r)
    }

    /// Swaps one resident episode for the loader's next (no-op when everything is resident).
    pub fn refresh(&mut self) -> Result<()> {
        if self.all_resident {
            return Ok(());
        }
        let Some((pos, ep)) = self.next_raw()? else { return Ok(()) };
        let cost = episode_bytes(&ep);
        let ep = self.prepare(ep);
        while !self.resident.is_empty() && self.bytes + cost > self.budget {
            let victim = self.rng.below(self.resident.len() as u64) as usize;
            let old = self.resident.swap_remove(victim);
            self.positions.swap_remove(victim);
            self.bytes -= episode_bytes(&old);
        }
        self.bytes += cost;
        self.loaded += 1;
        self.resident.push(ep);
        self.positions.push(pos);
        self.rebuild();
        Ok(())
    }

    /// What a checkpoint needs to rebuild this buffer exactly.
    pub fn state(&self) -> ReplayState {
        ReplayState { resident: self.positions.clone(), loaded: self.loaded, received: self.received, rng: self.rng.clone(), all_resident: self.all_resident }
    }

    /// Resident episodes and bytes.
    pub fn resident(&self) -> (usize, u64) {
        (self.resident.len(), self.bytes)
    }

    fn transitions(&self, rng: &mut Rng, n: usize, device: Device) -> TransitionBatch {
        let total = *self.cum.last().unwrap();
        let (od, ad) = (self.resident[0].obs_dim, self.resident[0].action_dim);
        let (mut obs, mut act, mut next) = (Vec::with_capacity(n * od), Vec::with_capacity(n * ad), Vec::with_capacity(n * od));
        let (mut rew, mut not_done) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for _ in 0..n {
            let u = rng.below(total);
            let e = self.cum.partition_point(|&c| c <= u);
            let t = (u - if e == 0 { 0 } else { self.cum[e - 1] }) as usize;
            let ep = &self.resident[e];
            obs.extend_from_slice(&ep.obs[t * od..(t + 1) * od]);
            act.extend_from_slice(&ep.action[t * ad..(t + 1) * ad]);
            next.extend_from_slice(&ep.next_obs[t * od..(t + 1) * od]);
            rew.push(ep.reward[t]);
            not_done.push(if ep.terminated[t] { 0f32 } else { 1.0 });
        }
        let (n, od, ad) = (n as i64, od as i64, ad as i64);
        TransitionBatch {
            obs: Tensor::from_slice(&obs).view([n, od]).to_device(device),
            action: Tensor::from_slice(&act).view([n, ad]).to_device(device),
            next_obs: Tensor::from_slice(&next).view([n, od]).to_device(device),
            reward_hat: Tensor::from_slice(&rew).to_device(device),
            not_done: Tensor::from_slice(&not_done).to_device(device),
        }
    }
}

impl Drop for StreamingReplay {
    fn drop(&mut self) {
        self.rx.take();
        if let Some(h) = self.loader.take() {
            let _ = h.join();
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

/// The raw reward of every transition of `store` in a [`RewardCache`] and its statistics: read
/// from `saved` when its file is there and whole (a reward model's r̂ from an earlier run),
/// else computed in one streaming pass and, for a reward model, written there (a failure to
/// write it only costs the next run the pass). `progress` hears of every episode's steps.
pub(crate) fn reward_range(store: &StoreReader, reward: RewardSource<'_>, saved: Option<&SavedRewardKey>, progress: &mut dyn FnMut(u64)) -> Result<(RewardCache, RewardStats)> {
    let saved = saved.filter(|_| matches!(reward, RewardSource::Model(_)));
    let mut stats = RewardStats::default();
    if let Some(cache) = saved.and_then(|k| RewardCache::load(k, store.index())) {
        cache.for_each_episode(|r| {
            stats.add(&Tensor::from_slice(r));
            progress(r.len() as u64);
        })?;
        return Ok((cache, stats));
    }
    let m = store.manifest();
    let mut cache = RewardCache::new(store.index())?;
    for (pos, ep) in store.episodes()?.enumerate() {
        let ep = ep?;
        let t = reward.per_step(&ep, m.obs_dim, m.action_dim).to_device(Device::Cpu);
        stats.add(&t);
        let r = Vec::<f32>::try_from(t.contiguous().view([-1]))?;
        cache.append(pos, ep.episode_id, &r)?;
        progress(r.len() as u64);
    }
    cache.check_complete()?;
    if let Some(k) = saved {
        let _ = cache.save(k);
    }
    Ok((cache, stats))
}

/// Trains the agent that `make_agent(obs_dim, action_dim)` builds (after seeding libtorch
/// with the run's seed) on `store` with the rewards `reward` gives, writing `config.json`,
/// `metrics.jsonl`, checkpoints, `policy.safetensors` and `policy.json` into `out_dir`.
#[allow(clippy::too_many_arguments)]
pub fn train<A: Agent>(
    store_path: &Path,
    store: &StoreReader,
    reward: RewardSource<'_>,
    make_agent: impl FnOnce(usize, usize) -> tch::Result<A>,
    opts: &RunOptions,
    out_dir: &Path,
    device: Device,
    progress: &mut dyn FnMut(usize, &A::Metrics),
    evaluate: &mut dyn FnMut(ActFn<'_>) -> EvalResult,
) -> Result<RunSummary> {
    let m = store.manifest();
    let (od, ad) = (m.obs_dim, m.action_dim);
    tch::manual_seed(opts.seed as i64);
    let mut agent = make_agent(od, ad)?;
    let shape = agent.batch_shape();
    if let RewardSource::Model(r) = reward {
        if r.dims() != (m.obs_dim, m.action_dim) {
            return Err(Error::Invalid(format!("reward model is for obs/action {}/{}, the store has {}/{}", r.dims().0, r.dims().1, m.obs_dim, m.action_dim)));
        }
    }
    if shape.pairs > 0 && !store.index().iter().any(|e| e.length >= shape.segment_len) {
        return Err(Error::Invalid(format!("no episode holds a segment of {} steps", shape.segment_len)));
    }
    let io = |p: &Path, e: std::io::Error| Error::Io { path: p.to_path_buf(), source: e };
    let mut config = serde_json::json!({ "algorithm": agent.algorithm(), "agent": agent.config(), "run": opts, "store": store_path, "store_manifest_sha256": pbrl_pairs::prefs::manifest_sha256(m) });
    // what the data is, apart from how the store was made (stores written since 2026-12-25)
    if let Some(c) = m.extra.get(pbrl_store::CONTENT_SHA256) {
        config["store_content_sha256"] = c.clone();
    }
    let cpath = out_dir.join("config.json");
    let mpath = out_dir.join("metrics.jsonl");
    // One process per run directory (a second `--resume` would interleave its metrics and
    // checkpoints with the first's).
    let _lock = if opts.resume && !out_dir.is_dir() { None } else { Some(pbrl_store::DirLock::acquire(out_dir, "another training process")?) };
    let resumed = if opts.resume {
        let old: serde_json::Value = std::fs::read_to_string(&cpath)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .ok_or_else(|| Error::Invalid(format!("{}: nothing to resume (no config.json)", out_dir.display())))?;
        for key in ["algorithm", "agent", "run", "store_manifest_sha256"] {
            if old[key] != config[key] {
                return Err(Error::Invalid(format!("{}: --resume with a different configuration ('{key}' differs from the run's config.json)", out_dir.display())));
            }
        }
        if out_dir.join("checkpoint.json").exists() { Some(load_checkpoint(out_dir, &mut agent)?) } else { None }
    } else {
        std::fs::create_dir_all(out_dir).map_err(|e| io(out_dir, e))?;
        std::fs::write(&cpath, serde_json::to_string_pretty(&config).unwrap()).map_err(|e| io(&cpath, e))?;
        None
    };
    let mut replay = StreamingReplay::start(store_path, store, reward, opts.reward_scale, opts.memory_bytes, shape.segment_len, opts.seed, resumed.as_ref().map(|c| &c.replay), opts.saved_reward.as_ref())?;
    let labelled = match (shape.labelled_pairs, &opts.prefs) {
        (0, _) => None,
        (_, None) => return Err(Error::Invalid(format!("{} learns from preference labels: give the preference set (--prefs)", agent.algorithm()))),
        (_, Some(p)) => Some(LabelledPairs::load(store, Path::new(p), &replay.mean, &replay.scale, device)?),
    };
    let no_labels = LabelledPairs::empty(od, ad, device);
    let (lo, hi) = (replay.lo, replay.lo + replay.span);
    if resumed.is_none() && !opts.resume {
        let mut c = config.clone();
        let kind = match opts.reward_scale {
            RewardScale::MinMax => "min-max to [0, 1] over the dataset",
            RewardScale::Raw => "none (as it is)",
            RewardScale::Standard => "standardised over the dataset",
        };
        c["reward_hat_scaling"] = serde_json::json!({ "kind": kind, "min": lo, "max": hi, "mean": replay.r_mean, "std": replay.r_std, "shift": replay.shift, "divisor": replay.divisor });
        std::fs::write(&cpath, serde_json::to_string_pretty(&c).unwrap()).map_err(|e| io(&cpath, e))?;
    }
    let mut rng = resumed.as_ref().map(|c| c.rng.clone()).unwrap_or_else(|| Rng::new(opts.seed));
    let first = resumed.as_ref().map(|c| c.step + 1).unwrap_or(1);
    // Keep the metrics of the steps the checkpoint covers, drop those of the lost tail.
    let kept: Vec<String> = if first > 1 {
        std::fs::read_to_string(&mpath).unwrap_or_default().lines().filter(|l| serde_json::from_str::<serde_json::Value>(l).ok().and_then(|v| v["step"].as_u64()).is_some_and(|s| (s as usize) < first)).map(String::from).collect()
    } else {
        Vec::new()
    };
    let mut metrics = if first > 1 {
        // Replaced whole, under a temporary name: a resume killed before its first flush
        // once left metrics.jsonl empty, and the next resume then kept nothing before the
        // checkpoint.
        let tmp = mpath.with_extension("jsonl.tmp");
        let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(|e| io(&tmp, e))?);
        for l in &kept {
            writeln!(w, "{l}").map_err(|e| io(&tmp, e))?;
        }
        let f = w.into_inner().map_err(|e| io(&tmp, e.into_error()))?;
        f.sync_all().map_err(|e| io(&tmp, e))?;
        std::fs::rename(&tmp, &mpath).map_err(|e| io(&mpath, e))?;
        std::io::BufWriter::new(std::fs::OpenOptions::new().append(true).open(&mpath).map_err(|e| io(&mpath, e))?)
    } else {
        std::io::BufWriter::new(std::fs::File::create(&mpath).map_err(|e| io(&mpath, e))?)
    };
    let mut pairs = PairBatch::default();
    let start = std::time::Instant::now();
    for step in first..=opts.steps {
        if step % opts.refresh_every.max(1) == 0 {
            replay.refresh()?;
        }
        let t = replay.transitions(&mut rng, shape.transitions, device);
        // An agent without pairs (IQL) gets an empty pair batch, drawn once.
        if shape.pairs > 0 || step == first {
            pairs.fill(&replay.resident, &replay.sampler, &mut rng, shape.pairs);
        }
        let p = pair_tensors(&pairs, od, ad, device);
        let l = labelled.as_ref().map(|lp| lp.batch(&mut rng, shape.labelled_pairs, shape.labelled_len));
        let sm = agent.train_step(&t, &p, l.as_ref().unwrap_or(&no_labels));
        if step % opts.log_every.max(1) == 0 || step == opts.steps {
            let mut line = serde_json::to_value(&sm).unwrap();
            let (eps, bytes) = replay.resident();
            line["step"] = step.into();
            line["steps_per_second"] = ((step + 1 - first) as f64 / start.elapsed().as_secs_f64()).into();
            line["resident_episodes"] = eps.into();
            line["resident_bytes"] = bytes.into();
            line["episodes_loaded"] = replay.loaded.into();
            writeln!(metrics, "{line}").map_err(|e| io(&mpath, e))?;
            metrics.flush().map_err(|e| io(&mpath, e))?;
        }
        if opts.eval_every > 0 && step % opts.eval_every == 0 {
            let (mean, scale) = (&replay.mean, &replay.scale);
            let pi = agent.policy().0;
            let act = |obs: &[f32]| -> Result<Vec<f32>> {
                let x: Vec<f32> = obs.iter().enumerate().map(|(i, &v)| (v - mean[i % od]) / scale[i % od]).collect();
                let a = tch::no_grad(|| pi.mean(&Tensor::from_slice(&x).view([1, od as i64]).to_device(device)));
                Ok(Vec::<f32>::try_from(a.to_device(Device::Cpu).contiguous().view([-1]))?)
            };
            let (success, ret) = evaluate(&act)?;
            writeln!(metrics, "{}", serde_json::json!({ "step": step, "eval_success": success, "eval_return": ret })).map_err(|e| io(&mpath, e))?;
            metrics.flush().map_err(|e| io(&mpath, e))?;
        }
        if opts.checkpoint_every > 0 && step % opts.checkpoint_every == 0 && step < opts.steps {
            metrics.flush().map_err(|e| io(&mpath, e))?;
            let meta = CheckpointMeta {
                step,
                rng: rng.clone(),
                replay: replay.state(),
                adam_steps: agent.optimizers().iter().map(|(_, o)| o.t).collect(),
                tensors: format!("checkpoint-{step:09}.safetensors"),
            };
            save_checkpoint(out_dir, &agent, &meta)?;
        }
        progress(step, &sm);
    }
    export_policy(agent.policy(), m, out_dir)?;
    Ok(RunSummary { steps: opts.steps, steps_per_second: opts.steps as f64 / start.elapsed().as_secs_f64(), reward_hat_min: lo, reward_hat_max: hi })
}

/// `policy.safetensors` (`mean.l{i}.weight|bias`, `log_std`) and `policy.json`: enough for a
/// numpy script to reproduce the deterministic action
/// `tanh(MLP((obs − obs_mean) / (obs_std + obs_std_eps)))`.
fn export_policy((pi, pi_vs): (&GaussianPolicy, &tch::nn::VarStore), m: &pbrl_store::Manifest, out_dir: &Path) -> Result<()> {
    let mut vars: Vec<(String, Tensor)> = pi_vs.variables().into_iter().map(|(n, t)| (n, t.to_device(Device::Cpu))).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let refs: Vec<(&str, &Tensor)> = vars.iter().map(|(n, t)| (n.as_str(), t)).collect();
    let tmp = out_dir.join("policy.safetensors.tmp");
    Tensor::write_safetensors(&refs, &tmp)?;
    let spec = serde_json::json!({
        "format": "pbrl-policy", "obs_dim": m.obs_dim, "action_dim": m.action_dim,
        "obs_mean": m.obs_mean, "obs_std": m.obs_std, "obs_std_eps": OBS_STD_EPS,
        "hidden": pi.hidden(), "activation": "relu", "output": "tanh",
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

/// An exported policy, loaded once: `tanh(MLP((obs − mean) / (std + eps)))`.
pub struct LoadedPolicy {
    _vs: tch::nn::VarStore,
    pi: GaussianPolicy,
    mean: Vec<f32>,
    scale: Vec<f32>,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
}

impl LoadedPolicy {
    /// Loads `policy.json` + `policy.safetensors` from a run directory (or the directory of
    /// a given `policy.safetensors`).
    pub fn load(path: &Path) -> Result<LoadedPolicy> {
        std::fs::metadata(path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })?;
        let dir = if path.is_dir() { path.to_path_buf() } else { path.parent().map(Path::to_path_buf).unwrap_or_default() };
        let jpath = dir.join("policy.json");
        let text = std::fs::read_to_string(&jpath).map_err(|e| Error::Io { path: jpath.clone(), source: e })?;
        let spec: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Invalid(format!("{}: {e}", jpath.display())))?;
        if spec["format"] != "pbrl-policy" {
            return Err(Error::Invalid(format!("{}: not a pbrl policy", jpath.display())));
        }
        let num = |k: &str| spec[k].as_u64().map(|v| v as usize).ok_or_else(|| Error::Invalid(format!("{}: missing '{k}'", jpath.display())));
        let (od, ad) = (num("obs_dim")?, num("action_dim")?);
        let floats = |k: &str| -> Result<Vec<f64>> { serde_json::from_value(spec[k].clone()).map_err(|e| Error::Invalid(format!("{}: '{k}': {e}", jpath.display()))) };
        let hidden: Vec<i64> = serde_json::from_value(spec["hidden"].clone()).map_err(|e| Error::Invalid(format!("{}: 'hidden': {e}", jpath.display())))?;
        let eps = spec["obs_std_eps"].as_f64().unwrap_or(OBS_STD_EPS);
        let mut vs = tch::nn::VarStore::new(Device::Cpu);
        let pi = GaussianPolicy::new(&vs.root(), od as i64, ad as i64, &hidden);
        vs.load(dir.join("policy.safetensors"))?;
        Ok(LoadedPolicy {
            _vs: vs,
            pi,
            mean: floats("obs_mean")?.iter().map(|&v| v as f32).collect(),
            scale: floats("obs_std")?.iter().map(|&v| (v + eps) as f32).collect(),
            obs_dim: od,
            action_dim: ad,
        })
    }

    /// Deterministic actions for raw observations `[n·obs_dim]`.
    pub fn act(&self, obs: &[f32]) -> Result<Vec<f32>> {
        let od = self.obs_dim;
        if obs.len() % od != 0 {
            return Err(Error::Invalid(format!("{} observation values are not a multiple of obs_dim {od}", obs.len())));
        }
        let x: Vec<f32> = obs.iter().enumerate().map(|(i, &v)| (v - self.mean[i % od]) / self.scale[i % od]).collect();
        let a = tch::no_grad(|| self.pi.mean(&Tensor::from_slice(&x).view([(obs.len() / od) as i64, od as i64])));
        Ok(Vec::<f32>::try_from(a.contiguous().view([-1]))?)
    }
}

/// Deterministic actions of an exported policy for raw observations (`[n·obs_dim]`).
pub fn policy_actions(run_dir: &Path, obs: &[f32]) -> Result<Vec<f32>> {
    LoadedPolicy::load(run_dir)?.act(obs)
}
