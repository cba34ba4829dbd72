//! Transition model: an ensemble of Gaussian MLPs fitted by maximum likelihood (paper Eq. 3,
//! appendix F.1), for PVO's `--transition-model`.
//!
//! Member k maps `[s̃ ‖ a]` (s̃: the observation normalised by the store manifest's mean and
//! std, as every network here sees it) to the mean `μ_k` and log variance `log σ²_k` of the
//! standardised step `z = (Δ − m) / d`, `Δ = s̃′ − s̃`, with `m`, `d` the steps' mean and std
//! per dimension over the training transitions (1 where a dimension never moves), a diagonal
//! Gaussian: `−log P̂_k = ½ Σ_j [(z_j − μ_kj)² e^{−log σ²_kj} + log σ²_kj] + const`, averaged
//! over transitions and dimensions. The log variance is softly bounded to
//! `[LOGVAR_MIN, LOGVAR_MAX]` (PETS' soft clamp, with fixed bounds). Sampling picks a member
//! uniformly per draw and adds its Gaussian noise: `s̃′ = s̃ + m + d (μ_k + σ_k ε)`.
//!
//! Each member's output is its MLP's plus a linear map of the input (`member{k}.skip`,
//! initialised at 0): on Meta-World the next hand position is mostly a linear function of
//! the current and previous frames (a linear regression explains 91 % of its steps' variance),
//! which the ReLU MLP alone did not find in 20 epochs. With it the held-out MSE of the hand's
//! steps falls to 0.69–0.80 of "nothing moves" after 10 epochs (0.84–0.90 after 3), still far
//! from the linear regression's 0.08–0.09: the fit on Meta-World remains an open problem.
//!
//! Standardising the steps matters: on Meta-World most normalised steps are ~0.03 while a few
//! dimensions jump by 3 at rare contacts; fitted unstandardised, the log variance of the calm
//! dimensions fell to the bound and the outliers' gradients killed 193 of the second layer's
//! 200 ReLUs, leaving a model no better than "nothing moves" (held-out step MSE 5.76e-4 against
//! 5.80e-4, where a linear regression explains 91 % of the hand's steps).
//!
//! Training data: every transition of the store if it holds at most `max_transitions`, else a
//! uniform sample of that many (reservoir sampling while streaming the episodes once), so
//! memory is bounded by the flag; a seeded fraction is held out to report the fit.
use crate::nets::Mlp;
use crate::reward::OBS_STD_EPS;
use crate::{Error, Result};
use pbrl_pairs::rng::Rng;
use pbrl_store::StoreReader;
use std::path::Path;
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

/// Soft lower bound of a member's log variance (standardised steps).
pub const LOGVAR_MIN: f64 = -10.0;
/// Soft upper bound of a member's log variance.
pub const LOGVAR_MAX: f64 = 2.0;

/// Training configuration.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct DynamicsConfig {
    /// Ensemble members.
    pub ensemble: usize,
    /// Hidden layer widths.
    pub hidden: Vec<i64>,
    /// Passes over the training transitions.
    pub epochs: usize,
    /// Transitions per gradient step.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Seed of the weights, the sample, the held-out split and the batch order.
    pub seed: u64,
    /// Fraction of transitions held out.
    pub holdout: f64,
    /// Most transitions kept in memory (a uniform sample of the store beyond it).
    pub max_transitions: usize,
    /// β of the β-NLL the members minimise ([`beta_nll`]; 0: the plain likelihood).
    pub nll_beta: f64,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        DynamicsConfig { ensemble: 5, hidden: vec![200, 200, 200, 200], epochs: 20, batch: 256, lr: 1e-3, seed: 0, holdout: 0.1, max_transitions: 1_000_000, nll_beta: 0.5 }
    }
}

/// How well the model fits held-out transitions.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct DynamicsReport {
    /// Transitions trained on.
    pub train_transitions: usize,
    /// Transitions held out.
    pub heldout_transitions: usize,
    /// Transitions of the store.
    pub store_transitions: u64,
    /// Each member's last epoch's mean training negative log-likelihood (over the
    /// dimensions that move).
    pub final_nll: Vec<f64>,
    /// Held-out negative log-likelihood of each member (over the dimensions that move).
    pub heldout_nll: Vec<f64>,
    /// Held-out mean squared error of the ensemble's mean step, per dimension (normalised).
    pub heldout_mse: f64,
    /// The same for "nothing moves" (Δ = 0), the baseline a model must beat.
    pub heldout_mse_no_change: f64,
}

/// The ensemble.
pub struct DynamicsEnsemble {
    /// One variable store per member.
    pub stores: Vec<nn::VarStore>,
    /// Each member: a ReLU MLP plus a linear path from input to output (`skip`).
    members: Vec<(Mlp, nn::Linear)>,
    /// The steps' mean `m` and scale `d` per dimension (the standardisation of the targets);
    /// `d = 0` for a dimension that never moved in the training data (its step is `m`,
    /// without noise).
    step_mean: Tensor,
    step_std: Tensor,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    device: Device,
}

/// `(μ, log σ²)` from a member's raw output `[N, 2d]`, the log variance softly bounded.
fn split_output(out: &Tensor, d: i64) -> (Tensor, Tensor) {
    let mu = out.narrow(-1, 0, d);
    let raw = out.narrow(-1, d, d);
    let lv = -(-raw + LOGVAR_MAX).softplus() + LOGVAR_MAX;
    let lv = (lv - LOGVAR_MIN).softplus() + LOGVAR_MIN;
    (mu, lv)
}

/// β-NLL (Seitzer et al. 2022, "On the pitfalls of heteroscedastic uncertainty estimation"):
/// each element's negative log-likelihood weighed by its predicted variance to the power β,
/// the weight held constant (`σ^{2β}` detached). With β = 0 it is the plain likelihood, whose
/// mean gradient `(μ − z) / σ²` lets the dimensions predicted best (σ at its floor) dominate
/// the shared layers; β = 1 gives the mean the gradient of a squared error. Over the
/// dimensions where `mask [d]` is 1 (β = 0: the held-out likelihood the report gives).
pub fn beta_nll(delta: &Tensor, mu: &Tensor, logvar: &Tensor, beta: f64, mask: &Tensor) -> Tensor {
    let per = ((delta - mu).square() * (-logvar).exp() + logvar) * 0.5 * (logvar.detach() * beta).exp();
    (per * mask).sum(Kind::Float) / (mask.sum(Kind::Float).clamp_min(1.0) * delta.size()[0] as f64)
}

/// Normalised transitions in memory: inputs `[N, d + a]`, steps `[N, d]`.
pub struct Transitions {
    /// `[s̃ ‖ a]`.
    pub x: Tensor,
    /// `s̃′ − s̃`.
    pub delta: Tensor,
    /// Transitions of the store.
    pub store_transitions: u64,
}

/// Reads the store's transitions (a uniform sample of `max` when it holds more), normalised
/// by its manifest.
pub fn load_transitions(store: &StoreReader, max: usize, seed: u64, device: Device) -> Result<Transitions> {
    let m = store.manifest();
    let (od, ad) = (m.obs_dim, m.action_dim);
    let (mean, scale): (Vec<f32>, Vec<f32>) = (m.obs_mean.iter().map(|&v| v as f32).collect(), m.obs_std.iter().map(|&v| (v + OBS_STD_EPS) as f32).collect());
    let (mut x, mut delta) = (Vec::new(), Vec::new());
    let mut rng = Rng::new(seed ^ 0x2545_F491_4F6C_DD1D);
    let mut seen = 0u64;
    let mut row = vec![0f32; od + ad];
    let mut step = vec![0f32; od];
    for ep in store.episodes()? {
        let ep = ep?;
        for t in 0..ep.len() {
            for j in 0..od {
                let s = (ep.obs[t * od + j] - mean[j]) / scale[j];
                row[j] = s;
                step[j] = (ep.next_obs[t * od + j] - mean[j]) / scale[j] - s;
            }
            row[od..].copy_from_slice(&ep.action[t * ad..(t + 1) * ad]);
            seen += 1;
            // reservoir sampling (Algorithm R): the first `max`, then each replaces a kept
            // one with probability max / seen
            let slot = if (seen as usize) <= max { Some(seen as usize - 1) } else { Some(rng.below(seen) as usize).filter(|&j| j < max) };
            if let Some(j) = slot {
                if j == x.len() / (od + ad) {
                    x.extend_from_slice(&row);
                    delta.extend_from_slice(&step);
                } else {
                    x[j * (od + ad)..(j + 1) * (od + ad)].copy_from_slice(&row);
                    delta[j * od..(j + 1) * od].copy_from_slice(&step);
                }
            }
        }
    }
    let n = (x.len() / (od + ad)) as i64;
    if n == 0 {
        return Err(Error::Invalid("the store has no transitions".into()));
    }
    if x.iter().chain(&delta).any(|v| !v.is_finite()) {
        return Err(Error::Invalid("the store holds non-finite observations or actions".into()));
    }
    Ok(Transitions { x: Tensor::from_slice(&x).view([n, (od + ad) as i64]).to_device(device), delta: Tensor::from_slice(&delta).view([n, od as i64]).to_device(device), store_transitions: seen })
}

impl DynamicsEnsemble {
    /// A fresh ensemble (member k seeded from `seed` and k).
    pub fn new(obs_dim: usize, action_dim: usize, cfg: &DynamicsConfig, device: Device) -> Self {
        let dims = [&[(obs_dim + action_dim) as i64][..], &cfg.hidden, &[2 * obs_dim as i64]].concat();
        let (mut stores, mut members) = (Vec::new(), Vec::new());
        for k in 0..cfg.ensemble {
            tch::manual_seed(cfg.seed.wrapping_mul(1000).wrapping_add(7 + k as u64) as i64);
            let vs = nn::VarStore::new(device);
            let skip = nn::linear(vs.root() / "skip", dims[0], dims[dims.len() - 1], nn::LinearConfig { ws_init: nn::Init::Const(0.0), bs_init: Some(nn::Init::Const(0.0)), bias: true });
            members.push((Mlp::new(&vs.root(), &dims), skip));
            stores.push(vs);
        }
        let step_mean = Tensor::zeros([obs_dim as i64], (Kind::Float, device));
        DynamicsEnsemble { stores, members, obs_dim, action_dim, step_std: step_mean.ones_like(), step_mean, device }
    }

    /// Member k's `(μ, log σ²)` of the normalised step `Δ` itself (not standardised).
    pub fn member_step(&self, k: usize, x: &Tensor) -> (Tensor, Tensor) {
        let (mu, lv) = self.member(k, x);
        (&self.step_mean + mu * &self.step_std, lv + self.step_std.log() * 2.0)
    }

    /// Members.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    /// Whether it has no member.
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// Member k's `(μ, log σ²)` of the standardised step for inputs `[N, d + a]`.
    pub fn member(&self, k: usize, x: &Tensor) -> (Tensor, Tensor) {
        use tch::nn::Module;
        let (mlp, skip) = &self.members[k];
        split_output(&(mlp.forward(x) + skip.forward(x)), self.obs_dim as i64)
    }

    /// `samples` draws of the next (normalised) state for each of `obs [N, d]`, `action
    /// [N, a]`: `[samples, N, d]`; draw i of row n uses member `members[i][n]` and noise
    /// `eps[i, n]` (`[samples, N, d]`), both chosen by the caller (so that a run can make
    /// them a pure function of its seed and step).
    pub fn sample(&self, obs: &Tensor, action: &Tensor, members: &Tensor, eps: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let x = Tensor::cat(&[obs, action], -1);
            let (mus, sds): (Vec<Tensor>, Vec<Tensor>) = (0..self.len()).map(|k| {
                let (mu, lv) = self.member_step(k, &x);
                (mu, (lv * 0.5).exp())
            }).unzip();
            let (mu, sd) = (Tensor::stack(&mus, 0), Tensor::stack(&sds, 0)); // [K, N, d]
            let d = self.obs_dim as i64;
            let idx = members.unsqueeze(-1).expand([-1, -1, d], false); // [S, N, d]
            obs.unsqueeze(0) + mu.gather(0, &idx, false) + sd.gather(0, &idx, false) * eps
        })
    }

    /// Fits every member on `data` (all but a seeded held-out fraction); `on_epoch(k, epoch,
    /// mean nll)` after each epoch.
    pub fn fit(&mut self, data: &Transitions, cfg: &DynamicsConfig, on_epoch: &mut dyn FnMut(usize, usize, f64)) -> Result<DynamicsReport> {
        if !(0.0..=1.0).contains(&cfg.nll_beta) {
            return Err(Error::Invalid(format!("--nll-beta {} is outside [0, 1]", cfg.nll_beta)));
        }
        if cfg.batch == 0 || cfg.epochs == 0 || cfg.ensemble == 0 {
            return Err(Error::Invalid("--batch, --epochs and --ensemble must be at least 1".into()));
        }
        let n = data.x.size()[0] as usize;
        let mut rng = Rng::new(cfg.seed);
        let mut order: Vec<i64> = (0..n as i64).collect();
        for i in (1..n).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let n_hold = ((n as f64) * cfg.holdout).floor() as usize;
        if n - n_hold == 0 {
            return Err(Error::Invalid(format!("{n} transitions leave none to train on after the held-out {:.0} %", cfg.holdout * 100.0)));
        }
        let sel = |idx: &[i64]| Tensor::from_slice(idx).to_device(self.device);
        let (hold, train) = order.split_at(n_hold);
        let (xt, dt) = (data.x.index_select(0, &sel(train)), data.delta.index_select(0, &sel(train)));
        // the targets' standardisation, from the training transitions
        self.step_mean = dt.mean_dim(0, false, Kind::Float);
        let sd = dt.std_dim(0, false, false);
        // Dimensions that never move (in Meta-World 27 of 39: the second object, the goal
        // within an episode) are predicted exactly and left out of the likelihood: in it
        // their log variance falls to its floor, and their mean errors, weighed by e^10,
        // then drown the moving dimensions' gradients in the shared layers (measured on
        // dial-turn: held-out MSE 0.69–0.78× "no change" for 5 members × 20 epochs, against
        // 0.25× for least squares).
        let moving = sd.gt(1e-8);
        let mask = moving.to_kind(Kind::Float);
        self.step_std = sd.where_self(&moving, &sd.zeros_like());
        let scale = sd.where_self(&moving, &sd.ones_like());
        let zt = (&dt - &self.step_mean) / &scale;
        let mut final_nll = Vec::new();
        for k in 0..self.len() {
            let mut opt = nn::Adam::default().build(&self.stores[k], cfg.lr)?;
            let mut member_rng = Rng::new(cfg.seed ^ 0x9E37_79B9_7F4A_7C15u64.wrapping_mul(k as u64 + 1));
            let mut last = 0.0;
            for epoch in 0..cfg.epochs {
                let mut perm: Vec<i64> = (0..train.len() as i64).collect();
                for i in (1..perm.len()).rev() {
                    perm.swap(i, member_rng.below(i as u64 + 1) as usize);
                }
                let (mut total, mut batches) = (0.0, 0usize);
                for chunk in perm.chunks(cfg.batch) {
                    let idx = sel(chunk);
                    let (mu, lv) = self.member(k, &xt.index_select(0, &idx));
                    let loss = beta_nll(&zt.index_select(0, &idx), &mu, &lv, cfg.nll_beta, &mask);
                    opt.zero_grad();
                    loss.backward();
                    opt.step();
                    total += loss.double_value(&[]);
                    batches += 1;
                }
                last = total / batches as f64;
                if !last.is_finite() {
                    return Err(Error::Invalid(format!("member {k} diverged at epoch {epoch} (loss {last}); try a smaller --lr")));
                }
                on_epoch(k, epoch, last);
            }
            final_nll.push(last);
        }
        let (heldout_nll, heldout_mse, heldout_mse_no_change) = if hold.is_empty() {
            (Vec::new(), f64::NAN, f64::NAN)
        } else {
            tch::no_grad(|| {
                let (xh, dh) = (data.x.index_select(0, &sel(hold)), data.delta.index_select(0, &sel(hold)));
                let zh = (&dh - &self.step_mean) / &scale;
                let nll = (0..self.len()).map(|k| {
                    let (mu, lv) = self.member(k, &xh);
                    beta_nll(&zh, &mu, &lv, 0.0, &mask).double_value(&[])
                }).collect();
                let outs: Vec<(Tensor, Tensor)> = (0..self.len()).map(|k| self.member_step(k, &xh)).collect();
                let mean_mu = Tensor::stack(&outs.iter().map(|(mu, _)| mu.shallow_clone()).collect::<Vec<_>>(), 0).mean_dim(0, false, Kind::Float);
                (nll, (&dh - mean_mu).square().mean(Kind::Float).double_value(&[]), dh.square().mean(Kind::Float).double_value(&[]))
            })
        };
        Ok(DynamicsReport { train_transitions: train.len(), heldout_transitions: hold.len(), store_transitions: data.store_transitions, final_nll, heldout_nll, heldout_mse, heldout_mse_no_change })
    }

    /// Writes `NAME.safetensors` (`member{k}.l{i}.weight|bias`) and `NAME.json` beside it,
    /// each through a temporary name.
    pub fn save(&self, path: &Path, cfg: &DynamicsConfig, report: &DynamicsReport, store: &StoreReader) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (k, vs) in self.stores.iter().enumerate() {
            named.extend(vs.variables().into_iter().map(|(n, t)| (format!("member{k}.{n}"), t.to_device(Device::Cpu))));
        }
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let refs: Vec<(&str, &Tensor)> = named.iter().map(|(n, t)| (n.as_str(), t)).collect();
        let json_path = path.with_extension("json");
        let (tmp, jtmp) = (path.with_extension("safetensors.tmp"), path.with_extension("json.tmp"));
        Tensor::write_safetensors(&refs, &tmp)?;
        let m = store.manifest();
        let spec = serde_json::json!({
            "format": "pbrl-dynamics-model", "obs_dim": self.obs_dim, "action_dim": self.action_dim,
            "input": "[(obs - obs_mean) / (obs_std + obs_std_eps), action]",
            "output": "mean and log variance of z = (step - step_mean) / step_std, step = (next_obs - obs) / (obs_std + obs_std_eps); log variance soft-bounded; step_std 0: the step is step_mean",
            "logvar_min": LOGVAR_MIN, "logvar_max": LOGVAR_MAX, "hidden": cfg.hidden, "ensemble": self.len(),
            "step_mean": Vec::<f32>::try_from(self.step_mean.to_device(Device::Cpu))?, "step_std": Vec::<f32>::try_from(self.step_std.to_device(Device::Cpu))?,
            "obs_mean": m.obs_mean, "obs_std": m.obs_std, "obs_std_eps": OBS_STD_EPS,
            "store_manifest_sha256": pbrl_pairs::prefs::manifest_sha256(m), "config": cfg, "report": report,
        });
        let io = |p: &Path, e: std::io::Error| Error::Io { path: p.to_path_buf(), source: e };
        let r = std::fs::write(&jtmp, serde_json::to_string_pretty(&spec).unwrap())
            .map_err(|e| io(&jtmp, e))
            .and_then(|_| std::fs::rename(&tmp, path).map_err(|e| io(path, e)))
            .and_then(|_| std::fs::rename(&jtmp, &json_path).map_err(|e| io(&json_path, e)));
        if r.is_err() {
            let _ = std::fs::remove_file(&tmp);
            let _ = std::fs::remove_file(&jtmp);
        }
        r
    }

    /// Loads a model written by [`DynamicsEnsemble::save`]; returns it and the manifest hash
    /// of the store it was fitted on.
    pub fn load(path: &Path, device: Device) -> Result<(DynamicsEnsemble, String)> {
        let json_path = path.with_extension("json");
        let text = std::fs::read_to_string(&json_path).map_err(|e| Error::Io { path: json_path.clone(), source: e })?;
        let bad = |m: String| Error::Invalid(format!("{}: {m}", json_path.display()));
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("invalid JSON: {e}")))?;
        if v["format"] != "pbrl-dynamics-model" {
            return Err(bad("not a pbrl transition model (from `pbrl train dynamics`)".into()));
        }
        let num = |k: &str| v[k].as_u64().map(|x| x as usize).ok_or_else(|| bad(format!("missing '{k}'")));
        let (od, ad, ensemble) = (num("obs_dim")?, num("action_dim")?, num("ensemble")?);
        let hidden: Vec<i64> = serde_json::from_value(v["hidden"].clone()).map_err(|e| bad(format!("'hidden': {e}")))?;
        let sha = v["store_manifest_sha256"].as_str().ok_or_else(|| bad("missing 'store_manifest_sha256'".into()))?.to_string();
        let mut model = DynamicsEnsemble::new(od, ad, &DynamicsConfig { ensemble, hidden, ..Default::default() }, device);
        let vec = |k: &str| -> Result<Tensor> {
            let v: Vec<f32> = serde_json::from_value(v[k].clone()).map_err(|e| bad(format!("'{k}': {e}")))?;
            if v.len() != od || v.iter().any(|x| !x.is_finite()) || (k == "step_std" && v.iter().any(|&x| x < 0.0)) {
                return Err(bad(format!("'{k}' must hold {od} finite values (not negative for step_std)")));
            }
            Ok(Tensor::from_slice(&v).to_device(device))
        };
        (model.step_mean, model.step_std) = (vec("step_mean")?, vec("step_std")?);
        let tensors: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?.into_iter().collect();
        for (k, vs) in model.stores.iter().enumerate() {
            tch::no_grad(|| -> Result<()> {
                for (n, mut var) in vs.variables() {
                    let key = format!("member{k}.{n}");
                    let src = tensors.get(&key).ok_or_else(|| Error::Invalid(format!("{}: missing '{key}'", path.display())))?;
                    if src.size() != var.size() {
                        return Err(Error::Invalid(format!("{}: '{key}' has shape {:?}, expected {:?}", path.display(), src.size(), var.size())));
                    }
                    var.copy_(&src.to_device(device));
                }
                Ok(())
            })?;
        }
        Ok((model, sha))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::*;

    /// Meta-World's shape in small: two dimensions moved by the action, two that never move,
    /// two that copy the moving ones a step late (its "previous frame"). The plain likelihood
    /// (β = 0) fitted such data badly (dial-turn: 0.69–0.94× the "no change" error); the
    /// fit must get the moving dimensions right and predict the still ones exactly.
    fn metaworld_like(n: i64) -> Transitions {
        tch::manual_seed(3);
        let cur = Tensor::randn([n, 2], (Kind::Float, Device::Cpu));
        let prev = &cur + Tensor::randn([n, 2], (Kind::Float, Device::Cpu)) * 0.3;
        let still = Tensor::zeros([n, 2], (Kind::Float, Device::Cpu));
        let act = Tensor::rand([n, 2], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let moved = &act * 0.3 + Tensor::randn([n, 2], (Kind::Float, Device::Cpu)) * 0.01;
        let x = Tensor::cat(&[&cur, &still, &prev, &act], 1);
        let delta = Tensor::cat(&[moved, still.shallow_clone(), &cur - &prev], 1);
        Transitions { x, delta, store_transitions: n as u64 }
    }

    #[test]
    fn the_fit_gets_moving_dimensions_right_and_still_ones_exact() {
        let data = metaworld_like(6000);
        let cfg = DynamicsConfig { ensemble: 1, hidden: vec![32, 32], epochs: 15, batch: 64, ..Default::default() };
        let mut model = DynamicsEnsemble::new(6, 2, &cfg, Device::Cpu);
        let rep = model.fit(&data, &cfg, &mut |_, _, _| {}).unwrap();
        // measured: 0.009× "no change" here; the plain likelihood (β = 0) 0.081×
        assert!(rep.heldout_mse < 0.02 * rep.heldout_mse_no_change, "{rep:?}");
        // the dimensions that never moved: their step exactly, without noise
        let (x, members) = (data.x.narrow(0, 0, 5), Tensor::zeros([3, 5], (Kind::Int64, Device::Cpu)));
        let draws = model.sample(&x.narrow(1, 0, 6), &x.narrow(1, 6, 2), &members, &Tensor::randn([3, 5, 6], (Kind::Float, Device::Cpu)));
        assert_eq!(draws.narrow(2, 2, 2).abs().max().double_value(&[]), 0.0, "{draws}");
        // β outside [0, 1] is refused
        let bad = DynamicsConfig { nll_beta: 1.5, ..cfg };
        assert!(model.fit(&data, &bad, &mut |_, _, _| {}).unwrap_err().to_string().contains("--nll-beta 1.5"));
    }

    #[test]
    fn soft_bounds_and_sampling() {
        let raw = t(&[0.0, 0.0, -100.0, 100.0]).view([1, 4]);
        let (mu, lv) = split_output(&raw, 2);
        assert_eq!(mu.size(), [1, 2]);
        assert!((lv.double_value(&[0, 0]) - LOGVAR_MIN).abs() < 1e-3 && (lv.double_value(&[0, 1]) - LOGVAR_MAX).abs() < 1e-3, "{lv}");
        // sampling gathers the chosen member's mean and scale per draw
        let model = DynamicsEnsemble::new(2, 1, &DynamicsConfig { ensemble: 3, hidden: vec![4], ..Default::default() }, Device::Cpu);
        let (obs, act) = (t(&[0.1, -0.2, 0.3, 0.4]).view([2, 2]), t(&[0.5, -0.5]).view([2, 1]));
        let members = Tensor::from_slice(&[2i64, 0, 1, 1]).view([2, 2]);
        let eps = Tensor::randn([2, 2, 2], (Kind::Float, Device::Cpu));
        let got = model.sample(&obs, &act, &members, &eps);
        let x = Tensor::cat(&[&obs, &act], -1);
        for (i, n, k) in [(0, 0, 2), (0, 1, 0), (1, 0, 1), (1, 1, 1)] {
            let (mu, lv) = tch::no_grad(|| model.member(k, &x));
            let want = obs.get(n) + mu.get(n) + (lv.get(n) * 0.5).exp() * eps.get(i).get(n);
            assert!(max_diff(&got.get(i).get(n), &want) < 1e-6);
        }
    }
}
