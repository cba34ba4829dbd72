//! Reward model: an ensemble of MLPs trained by Bradley-Terry maximum likelihood.
//!
//! Paper §3.1 and Table 7 (after LiRE / PT): K = 3 members, each `[obs ‖ action] → 128 → 128
//! → 128 → 1` with ReLU and a tanh output, r̂_k(s, a) ∈ (−1, 1); a segment's score is
//! `R̂_k(σ) = Σ_t r̂_k(s_t, a_t)`; the preference model is
//! `P(σ¹ ≻ σ⁰) = exp R̂(σ¹) / (exp R̂(σ⁰) + exp R̂(σ¹))`, fitted with soft labels (ties 0.5) by
//! Adam (lr 1e-3), batches of 512 pairs, 300 epochs. r̂ = the mean of the members.
//! Observations are normalised with the store manifest's mean and std.
//!
//! Each member has its own [`VarStore`](tch::nn::VarStore) and optimizer and sees the
//! training pairs in its own seeded order; gradients are zeroed before every step (LiRE's
//! reference zeroes them once per epoch, accumulating across batches: not copied).
use crate::nets::Mlp;
use crate::{Error, Result};
use pbrl_pairs::prefs::{self, PrefRow, PrefsMeta};
use pbrl_pairs::rng::Rng;
use pbrl_store::StoreReader;
use std::path::Path;
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

/// Added to the observation std before dividing (CORL's normalisation epsilon), so that
/// constant dimensions stay finite.
pub const OBS_STD_EPS: f64 = 1e-3;

/// Training configuration (paper Table 7 defaults).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RewardConfig {
    /// Ensemble members.
    pub ensemble: usize,
    /// Hidden layer widths.
    pub hidden: Vec<i64>,
    /// Passes over the training pairs.
    pub epochs: usize,
    /// Pairs per gradient step.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Seed of initial weights, the held-out split and the batch order.
    pub seed: u64,
    /// Fraction of pairs held out to measure accuracy.
    pub holdout: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig { ensemble: 3, hidden: vec![128, 128, 128], epochs: 300, batch: 512, lr: 1e-3, seed: 0, holdout: 0.1 }
    }
}

/// Segment pairs as tensors: `x` is `[N, 2, L, obs_dim + action_dim]` (normalised
/// observations then actions), `y` is `[N]` (1 = segment 1 preferred).
pub struct PairTensors {
    /// Inputs.
    pub x: Tensor,
    /// Labels.
    pub y: Tensor,
}

/// The ensemble.
pub struct RewardEnsemble {
    /// One variable store per member.
    pub stores: Vec<nn::VarStore>,
    members: Vec<Mlp>,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    obs_mean: Vec<f64>,
    obs_std: Vec<f64>,
    device: Device,
}

/// Bradley-Terry negative log-likelihood with soft labels (paper Eq. 1):
/// `−mean[(1 − y) log P(σ⁰ ≻ σ¹) + y log P(σ¹ ≻ σ⁰)]` for segment scores `[B, 2]`.
pub fn bradley_terry_loss(scores: &Tensor, y: &Tensor) -> Tensor {
    let logp = scores.log_softmax(-1, Kind::Float);
    let target = Tensor::stack(&[1.0 - y, y.shallow_clone()], -1);
    -(target * logp).sum_dim_intlist(-1, false, Kind::Float).mean(Kind::Float)
}

impl RewardEnsemble {
    /// A fresh ensemble for the given widths and observation statistics.
    pub fn new(obs_dim: usize, action_dim: usize, obs_mean: Vec<f64>, obs_std: Vec<f64>, cfg: &RewardConfig, device: Device) -> Self {
        let mut stores = Vec::new();
        let mut members = Vec::new();
        let mut dims = vec![(obs_dim + action_dim) as i64];
        dims.extend(&cfg.hidden);
        dims.push(1);
        for k in 0..cfg.ensemble {
            tch::manual_seed((cfg.seed.wrapping_mul(1000).wrapping_add(k as u64)) as i64);
            let vs = nn::VarStore::new(device);
            members.push(Mlp::new(&vs.root(), &dims));
            stores.push(vs);
        }
        RewardEnsemble { stores, members, obs_dim, action_dim, obs_mean, obs_std, device }
    }

    /// Per-step rewards of member `k` for inputs `[..., obs_dim + action_dim]`: `tanh(f_k(x))`.
    pub fn member_reward(&self, k: usize, x: &Tensor) -> Tensor {
        self.members[k].forward(x).tanh().squeeze_dim(-1)
    }

    /// Segment scores `[B, 2]` of member `k` for `x` of shape `[B, 2, L, d]`.
    pub fn member_scores(&self, k: usize, x: &Tensor) -> Tensor {
        self.member_reward(k, x).sum_dim_intlist(-1, false, Kind::Float)
    }

    /// r̂(s, a): the members' mean, for raw (unnormalised) observations `[N, obs_dim]` and
    /// actions `[N, action_dim]`.
    pub fn reward(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        let x = Tensor::cat(&[self.normalise(obs), action.to_device(self.device)], -1);
        tch::no_grad(|| {
            let all: Vec<Tensor> = (0..self.members.len()).map(|k| self.member_reward(k, &x)).collect();
            Tensor::stack(&all, 0).mean_dim(0, false, Kind::Float)
        })
    }

    fn normalise(&self, obs: &Tensor) -> Tensor {
        let mean = Tensor::from_slice(&self.obs_mean.iter().map(|&v| v as f32).collect::<Vec<_>>()).to_device(self.device);
        let std = Tensor::from_slice(&self.obs_std.iter().map(|&v| (v + OBS_STD_EPS) as f32).collect::<Vec<_>>()).to_device(self.device);
        (obs.to_device(self.device) - mean) / std
    }

    /// Builds the pair tensors for `rows` from the store.
    pub fn pair_tensors(&self, reader: &StoreReader, rows: &[PrefRow]) -> Result<PairTensors> {
        let segs = prefs::segments_of(reader, rows)?;
        let l = rows.first().map(|r| r.length as usize).unwrap_or(0);
        let (od, ad) = (self.obs_dim, self.action_dim);
        let mut obs = Vec::with_capacity(rows.len() * 2 * l * od);
        let mut act = Vec::with_capacity(rows.len() * 2 * l * ad);
        for [s0, s1] in &segs {
            obs.extend_from_slice(&s0.0);
            obs.extend_from_slice(&s1.0);
            act.extend_from_slice(&s0.1);
            act.extend_from_slice(&s1.1);
        }
        let n = rows.len() as i64;
        let obs = self.normalise(&Tensor::from_slice(&obs).view([n * 2 * l as i64, od as i64]));
        let act = Tensor::from_slice(&act).view([n * 2 * l as i64, ad as i64]).to_device(self.device);
        let x = Tensor::cat(&[obs, act], -1).view([n, 2, l as i64, (od + ad) as i64]);
        let y = Tensor::from_slice(&rows.iter().map(|r| r.label).collect::<Vec<f32>>()).to_device(self.device);
        Ok(PairTensors { x, y })
    }

    /// One gradient step of member `k` on a batch; returns the loss before the step.
    pub fn train_step(&self, k: usize, opt: &mut nn::Optimizer, x: &Tensor, y: &Tensor) -> f64 {
        let loss = bradley_terry_loss(&self.member_scores(k, x), y);
        opt.zero_grad();
        loss.backward();
        opt.step();
        loss.double_value(&[])
    }

    /// Fraction of non-tied pairs whose preferred segment the ensemble (mean score) picks.
    pub fn accuracy(&self, x: &Tensor, y: &Tensor) -> Option<f64> {
        tch::no_grad(|| {
            let scores: Vec<Tensor> = (0..self.members.len()).map(|k| self.member_scores(k, x)).collect();
            let s = Tensor::stack(&scores, 0).mean_dim(0, false, Kind::Float);
            let pred1 = s.select(-1, 1).gt_tensor(&s.select(-1, 0));
            let strict = y.ne(0.5);
            let n = strict.sum(Kind::Int64).int64_value(&[]);
            if n == 0 {
                return None;
            }
            let correct = pred1.eq_tensor(&y.gt(0.5)).logical_and(&strict).sum(Kind::Int64).int64_value(&[]);
            Some(correct as f64 / n as f64)
        })
    }

    /// Writes the members' weights (`member{k}.l{i}.weight|bias`) as safetensors.
    pub fn save_weights(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (k, vs) in self.stores.iter().enumerate() {
            let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
            vars.sort_by(|a, b| a.0.cmp(&b.0));
            named.extend(vars.into_iter().map(|(n, t)| (format!("member{k}.{n}"), t.to_device(Device::Cpu))));
        }
        let refs: Vec<(&str, &Tensor)> = named.iter().map(|(n, t)| (n.as_str(), t)).collect();
        Tensor::write_safetensors(&refs, path)?;
        Ok(())
    }
}

/// What training measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RewardReport {
    /// Pairs trained on.
    pub train_pairs: usize,
    /// Pairs held out.
    pub heldout_pairs: usize,
    /// Ensemble accuracy on non-tied training pairs.
    pub train_accuracy: Option<f64>,
    /// Ensemble accuracy on non-tied held-out pairs.
    pub heldout_accuracy: Option<f64>,
    /// Mean loss of each member over its last epoch.
    pub final_loss: Vec<f64>,
    /// Positions (rows of the preference set) of the held-out pairs.
    pub heldout_rows: Vec<u64>,
}

/// The held-out split of `n` pairs, shared by every reward model: the first
/// `floor(n · holdout)` of a partial Fisher–Yates shuffle by `rng` are held out. Returns
/// `(held_out, train)` as row positions.
pub fn holdout_split(n: usize, holdout: f64, rng: &mut Rng) -> (Vec<i64>, Vec<i64>) {
    let n_hold = ((n as f64) * holdout).floor() as usize;
    let mut order: Vec<i64> = (0..n as i64).collect();
    for i in 0..n_hold {
        let j = i + rng.below((n - i) as u64) as usize;
        order.swap(i, j);
    }
    let train = order.split_off(n_hold);
    (order, train)
}

/// Trains `ens` on `pairs`; `on_epoch(member, epoch, mean_loss)` is called after each epoch.
pub fn train(ens: &RewardEnsemble, pairs: &PairTensors, cfg: &RewardConfig, on_epoch: &mut dyn FnMut(usize, usize, f64)) -> Result<RewardReport> {
    let n = pairs.y.size()[0] as usize;
    if n == 0 {
        return Err(Error::Invalid("the preference set has no pairs".into()));
    }
    if cfg.batch == 0 || cfg.epochs == 0 {
        return Err(Error::Invalid("--batch and --epochs must be at least 1".into()));
    }
    let mut rng = Rng::new(cfg.seed);
    let (hold, train_idx) = holdout_split(n, cfg.holdout, &mut rng);
    let hold = hold.as_slice();
    let sel = |idx: &[i64]| Tensor::from_slice(idx).to_device(ens.device);
    let (xt, yt) = (pairs.x.index_select(0, &sel(&train_idx)), pairs.y.index_select(0, &sel(&train_idx)));
    let mut final_loss = Vec::new();
    for k in 0..ens.members.len() {
        let mut opt = nn::Adam::default().build(&ens.stores[k], cfg.lr)?;
        let mut member_rng = Rng::new(cfg.seed ^ (0x5851_F42D_4C95_7F2D_u64.wrapping_mul(k as u64 + 1)));
        let mut last = 0.0;
        for epoch in 0..cfg.epochs {
            let mut perm: Vec<i64> = (0..train_idx.len() as i64).collect();
            for i in (1..perm.len()).rev() {
                let j = member_rng.below(i as u64 + 1) as usize;
                perm.swap(i, j);
            }
            let (mut total, mut batches) = (0.0, 0);
            for chunk in perm.chunks(cfg.batch) {
                let idx = sel(chunk);
                total += ens.train_step(k, &mut opt, &xt.index_select(0, &idx), &yt.index_select(0, &idx));
                batches += 1;
            }
            last = total / batches as f64;
            on_epoch(k, epoch, last);
        }
        final_loss.push(last);
    }
    let heldout_accuracy = if hold.is_empty() { None } else { ens.accuracy(&pairs.x.index_select(0, &sel(hold)), &pairs.y.index_select(0, &sel(hold))) };
    Ok(RewardReport {
        train_pairs: train_idx.len(),
        heldout_pairs: hold.len(),
        train_accuracy: ens.accuracy(&xt, &yt),
        heldout_accuracy,
        final_loss,
        heldout_rows: hold.iter().map(|&i| i as u64).collect(),
    })
}

/// Everything a reader of `reward.safetensors` needs, written beside it as JSON.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RewardModelFile {
    /// `pbrl-reward-model`.
    pub format: String,
    /// Input layout.
    pub input: String,
    /// Hidden widths, ReLU between, tanh on the output.
    pub hidden: Vec<i64>,
    /// Ensemble size.
    pub ensemble: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Normalisation: `(obs − obs_mean) / (obs_std + obs_std_eps)`.
    pub obs_mean: Vec<f64>,
    /// See `obs_mean`.
    pub obs_std: Vec<f64>,
    /// See `obs_mean`.
    pub obs_std_eps: f64,
    /// Training configuration.
    pub config: RewardConfig,
    /// Training results.
    pub report: RewardReport,
    /// The preference set's provenance.
    pub prefs: PrefsMeta,
}

impl RewardEnsemble {
    /// Loads a model written by `pbrl train reward` (`NAME.safetensors` + `NAME.json`).
    pub fn load(path: &Path, device: Device) -> Result<RewardEnsemble> {
        let json_path = path.with_extension("json");
        let text = std::fs::read_to_string(&json_path).map_err(|e| Error::Io { path: json_path.clone(), source: e })?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Invalid(format!("{}: invalid JSON: {e}", json_path.display())))?;
        if v["format"] != "pbrl-reward-model" {
            return Err(Error::Invalid(format!("{}: not a pbrl reward model", json_path.display())));
        }
        let get = |k: &str| v.get(k).cloned().ok_or_else(|| Error::Invalid(format!("{}: missing '{k}'", json_path.display())));
        let de = |k: &str| -> Result<serde_json::Value> { get(k) };
        let obs_dim: usize = serde_json::from_value(de("obs_dim")?).map_err(|e| Error::Invalid(e.to_string()))?;
        let action_dim: usize = serde_json::from_value(de("action_dim")?).map_err(|e| Error::Invalid(e.to_string()))?;
        let obs_mean: Vec<f64> = serde_json::from_value(de("obs_mean")?).map_err(|e| Error::Invalid(e.to_string()))?;
        let obs_std: Vec<f64> = serde_json::from_value(de("obs_std")?).map_err(|e| Error::Invalid(e.to_string()))?;
        let cfg: RewardConfig = serde_json::from_value(de("config")?).map_err(|e| Error::Invalid(e.to_string()))?;
        let ens = RewardEnsemble::new(obs_dim, action_dim, obs_mean, obs_std, &cfg, device);
        let tensors = Tensor::read_safetensors(path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        let by_name: std::collections::HashMap<String, Tensor> = tensors.into_iter().collect();
        tch::no_grad(|| -> Result<()> {
            for (k, vs) in ens.stores.iter().enumerate() {
                for (name, mut var) in vs.variables() {
                    let key = format!("member{k}.{name}");
                    let t = by_name.get(&key).ok_or_else(|| Error::Invalid(format!("{}: tensor '{key}' missing", path.display())))?;
                    if t.size() != var.size() {
                        return Err(Error::Invalid(format!("{}: '{key}' has shape {:?}, expected {:?}", path.display(), t.size(), var.size())));
                    }
                    var.copy_(t);
                }
            }
            Ok(())
        })?;
        Ok(ens)
    }
}

/// A trained reward model of either kind, as `--reward` loads it: the MLP ensemble or the
/// Preference Transformer (`NAME.json`'s `model`: absent or `mlp-ensemble`, `transformer`).
pub enum RewardModel {
    /// The ensemble of MLPs (paper Table 7).
    Ensemble(RewardEnsemble),
    /// The Preference Transformer.
    Transformer(crate::preference_transformer::PreferenceTransformer),
}

/// `model` of a transformer's `NAME.json`.
pub const TRANSFORMER_MODEL: &str = "transformer";

/// What a reader of a transformer's `NAME.safetensors` needs, written beside it as JSON.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct TransformerModelFile {
    /// `pbrl-reward-model`.
    pub format: String,
    /// [`TRANSFORMER_MODEL`].
    pub model: String,
    /// Input layout.
    pub input: String,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Sizes and training configuration.
    pub config: crate::preference_transformer::PtConfig,
    /// Training results.
    pub report: serde_json::Value,
    /// The preference set's provenance.
    pub prefs: serde_json::Value,
}

impl RewardModel {
    /// Loads `NAME.safetensors` + `NAME.json` written by `pbrl train reward` (either model).
    pub fn load(path: &Path, device: Device) -> Result<RewardModel> {
        let json_path = path.with_extension("json");
        let text = std::fs::read_to_string(&json_path).map_err(|e| Error::Io { path: json_path.clone(), source: e })?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Invalid(format!("{}: invalid JSON: {e}", json_path.display())))?;
        if v["model"] != TRANSFORMER_MODEL {
            return Ok(RewardModel::Ensemble(RewardEnsemble::load(path, device)?));
        }
        let f: TransformerModelFile = serde_json::from_value(v).map_err(|e| Error::Invalid(format!("{}: {e}", json_path.display())))?;
        if f.format != "pbrl-reward-model" {
            return Err(Error::Invalid(format!("{}: not a pbrl reward model", json_path.display())));
        }
        let mut m = crate::preference_transformer::PreferenceTransformer::new(f.obs_dim, f.action_dim, &f.config, device)?;
        m.load_weights(path)?;
        Ok(RewardModel::Transformer(m))
    }

    /// `(obs_dim, action_dim)`.
    pub fn dims(&self) -> (usize, usize) {
        match self {
            RewardModel::Ensemble(e) => (e.obs_dim, e.action_dim),
            RewardModel::Transformer(t) => (t.obs_dim, t.action_dim),
        }
    }

    /// r̂ of every step of `ep`, `[len]`: the ensemble mean of r̂(s_t, a_t), or the
    /// transformer's r̂ at the end of the window ending at step t.
    pub fn episode_reward(&self, ep: &pbrl_store::Episode) -> Tensor {
        match self {
            RewardModel::Ensemble(e) => {
                let len = ep.len() as i64;
                e.reward(&Tensor::from_slice(&ep.obs).view([len, e.obs_dim as i64]), &Tensor::from_slice(&ep.action).view([len, e.action_dim as i64]))
            }
            RewardModel::Transformer(t) => t.episode_reward(ep),
        }
    }

    /// The ensemble, for what needs its members (query selection by disagreement).
    pub fn ensemble(&self) -> Option<&RewardEnsemble> {
        match self {
            RewardModel::Ensemble(e) => Some(e),
            RewardModel::Transformer(_) => None,
        }
    }

    /// Fraction of the non-tied pairs of `rows` whose preferred segment the model scores
    /// higher.
    pub fn accuracy_on(&self, reader: &StoreReader, rows: &[PrefRow]) -> Result<Option<f64>> {
        Ok(match self {
            RewardModel::Ensemble(e) => {
                let p = e.pair_tensors(reader, rows)?;
                e.accuracy(&p.x, &p.y)
            }
            RewardModel::Transformer(t) => {
                let (a, b) = t.pair_segments(reader, rows)?;
                let y = Tensor::from_slice(&rows.iter().map(|r| r.label).collect::<Vec<f32>>());
                t.accuracy(&a, &b, &y)
            }
        })
    }

    /// What a run's config records as the kind of model.
    pub fn kind(&self) -> &'static str {
        match self {
            RewardModel::Ensemble(_) => "mlp-ensemble",
            RewardModel::Transformer(_) => TRANSFORMER_MODEL,
        }
    }
}

/// Opens a preference set and checks that it was made on `reader`'s store.
pub fn load_prefs(reader: &StoreReader, path: &Path) -> Result<(PrefsMeta, Vec<PrefRow>)> {
    let (meta, rows) = prefs::read_prefs(path)?;
    let ours = prefs::manifest_sha256(reader.manifest());
    if meta.store_manifest_sha256 != ours {
        return Err(Error::Invalid(format!(
            "{}: preference set was made on another store (its manifest sha256 {}…, this store's {}…)",
            path.display(),
            &meta.store_manifest_sha256[..12.min(meta.store_manifest_sha256.len())],
            &ours[..12]
        )));
    }
    if (meta.obs_dim, meta.action_dim) != (reader.manifest().obs_dim, reader.manifest().action_dim) {
        return Err(Error::Invalid(format!("{}: dims {}/{} differ from the store's", path.display(), meta.obs_dim, meta.action_dim)));
    }
    Ok((meta, rows))
}
