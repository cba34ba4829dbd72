//! Preference Transformer (Kim et al., ICLR 2023): a causal transformer over a segment's
//! (action, state) tokens whose preference-attention layer scores the segment as an
//! attention-weighted average of per-step rewards, trained by the same Bradley–Terry loss as
//! the MLP ensemble. `docs/agents/preference-transformer.md` is the spec, read from the
//! authors' code (csmile-1006/PreferenceTransformer); its §6 is the forward pass written out,
//! which `tools/pt_reference.py` computes again in numpy for the parity test.
//!
//! Forward pass of a segment of T steps (spec §1, §6):
//! * `e^s_t = W_s s_t + E[τ_t]`, `e^a_t = W_a a_t + E[τ_t]` (τ_t = 1..T from the segment's
//!   start, 0 for padding), tokens `(a_1, s_1, …, a_T, s_T)`, LayerNorm, dropout;
//! * pre-LN GPT-2 blocks: `x += Attn(LN(x))` (causal over the 2T tokens, H heads, logits
//!   /√(D/H)), `x += W₂ ReLU(W₁ LN(x))` (width 4D); a final LayerNorm;
//! * at the state tokens `h_t`: `[q_t, k_t, r̂_t] = W_p h_t`; `A = softmax_j(q_i·k_j)` (no
//!   scaling, bidirectional); `z_i = Σ_j A_ij r̂_j`; segment score `S = mean_i z_i`.
//!
//! Per-step reward for relabelling (spec §3): `r̂` at the last position of the window of the
//! L steps ending at that step, left-padded (timestep 0, masked) near an episode's start.
//!
//! Choices the spec's text leaves open, made here:
//! * Dropout masks are drawn independently for the two segments of a pair (the authors'
//!   code shares one key between them).
//! * Dense layers start from N(0, 1/fan_in) (Flax: a truncated LeCun normal); embeddings
//!   N(0, 1/D); LayerNorm 1, 0; biases 0.
//! * The model kept is the last one, and accuracy is measured on held-out pairs as for the
//!   MLP ensemble (the authors keep the best loss on the last 10 % of the training queries).
//!
//! The same network with [`PtConfig::dppo`] is DPPO's preference predictor (An et al. 2023,
//! `docs/agents/dppo.md` §1a): attention not causal, the head `Dense(D/2) → ReLU → Dense(1)`
//! at the state tokens, the segment score their mean; a smoothness penalty
//! `ν · mean (S(σ) − S(σ′))²` on unlabelled windows σ′ moved `round(N(0, 1)·M)` steps from σ;
//! and a step's "reward" is the score of the window ending at it (what DPPO's policy ranks).
//! Its mean is over the real steps of a window (the authors' includes the head's outputs at
//! padded positions), and its windows are all drawn uniformly (the authors draw half of them
//! at labelled queries' starts).
use crate::reward::{bradley_terry_loss, RewardReport};
use crate::{Error, Result};
use pbrl_pairs::prefs::{self, PrefRow};
use pbrl_pairs::rng::Rng;
use pbrl_store::{Episode, StoreReader};
use std::path::Path;
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

/// Logit added where attention must not look (the authors' −10000).
const MASKED: f64 = -1e4;

/// Model and training configuration (the authors' defaults: spec §4).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PtConfig {
    /// Embedding width D.
    pub embd: i64,
    /// Transformer blocks.
    pub layers: usize,
    /// Attention heads (D must be a multiple).
    pub heads: i64,
    /// Width P of the preference attention's queries and keys.
    pub pref_dim: i64,
    /// Dropout after the input norm, in attention and after each residual branch.
    pub dropout: f64,
    /// Largest timestep the embedding table holds.
    pub max_timestep: i64,
    /// Base learning rate; the schedule warms up to 10× it and decays back (spec §2).
    pub lr: f64,
    /// AdamW weight decay, on every parameter.
    pub weight_decay: f64,
    /// Share of the steps spent warming up.
    pub warmup: f64,
    /// Pairs per gradient step.
    pub batch: usize,
    /// Passes over the training pairs.
    pub epochs: usize,
    /// Seed of the weights, the held-out split and the batch order.
    pub seed: u64,
    /// Fraction of pairs held out for the accuracy report.
    pub holdout: f64,
    /// Window of past steps whose r̂ at the last position relabels a step (the authors' 25).
    pub window: usize,
    /// Causal attention over the tokens (PT); DPPO's predictor attends both ways.
    #[serde(default = "yes")]
    pub causal: bool,
    /// The head at the state tokens.
    #[serde(default)]
    pub head: PtHead,
    /// A step's reward is the score of the window ending at it (DPPO), not r̂ at its end (PT).
    #[serde(default)]
    pub window_score: bool,
    /// Weight ν of the smoothness penalty (DPPO; 0: none).
    #[serde(default)]
    pub smooth_weight: f64,
    /// Std M, in steps, of the shift between a smoothness pair's windows.
    #[serde(default)]
    pub smooth_sigma: f64,
}

fn yes() -> bool {
    true
}

/// The head at the state tokens.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PtHead {
    /// PT's preference attention: `[q, k, r̂] = W h`, `z = softmax(q·k) r̂`.
    #[default]
    PreferenceAttention,
    /// `r = Dense(1)(ReLU(Dense(D/2)(h)))`, `z = r` (DPPO; PT without its weighted sum).
    Mlp,
}

impl PtConfig {
    /// DPPO's preference predictor at the authors' sizes, with smoothness weight `nu` and
    /// shift std `sigma`.
    pub fn dppo(nu: f64, sigma: f64) -> PtConfig {
        PtConfig { causal: false, head: PtHead::Mlp, window_score: true, smooth_weight: nu, smooth_sigma: sigma, ..PtConfig::default() }
    }
}

impl Default for PtConfig {
    fn default() -> Self {
        PtConfig { embd: 256, layers: 1, heads: 4, pref_dim: 256, dropout: 0.1, max_timestep: 1000, lr: 1e-4, weight_decay: 1e-4, warmup: 0.1, batch: 256, epochs: 300, seed: 0, holdout: 0.1, window: 25, causal: true, head: PtHead::PreferenceAttention, window_score: false, smooth_weight: 0.0, smooth_sigma: 0.0 }
    }
}

/// `warmup_cosine_decay_schedule(init = lr, peak = 10 lr, warmup, decay = total, end = lr)`
/// of optax, at update `step` (0-based) of `total`.
pub fn learning_rate(cfg: &PtConfig, step: usize, total: usize) -> f64 {
    let (lr, peak) = (cfg.lr, 10.0 * cfg.lr);
    let warmup = (cfg.warmup * total as f64) as usize;
    if step < warmup {
        return lr + (peak - lr) * step as f64 / warmup as f64;
    }
    let span = total.saturating_sub(warmup).max(1) as f64;
    let t = ((step - warmup) as f64 / span).min(1.0);
    lr + (peak - lr) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
}

fn dense(p: nn::Path<'_>, fan_in: i64, out: i64) -> nn::Linear {
    let c = nn::LinearConfig { ws_init: nn::Init::Randn { mean: 0.0, stdev: 1.0 / (fan_in as f64).sqrt() }, bs_init: Some(nn::Init::Const(0.0)), bias: true };
    nn::linear(p, fan_in, out, c)
}

struct Block {
    ln1: nn::LayerNorm,
    qkv: nn::Linear,
    proj: nn::Linear,
    ln2: nn::LayerNorm,
    fc1: nn::Linear,
    fc2: nn::Linear,
}

/// The model.
pub struct PreferenceTransformer {
    /// Its variables.
    pub vs: nn::VarStore,
    /// Configuration.
    pub cfg: PtConfig,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    embed_s: nn::Linear,
    embed_a: nn::Linear,
    embed_t: nn::Embedding,
    ln_in: nn::LayerNorm,
    blocks: Vec<Block>,
    ln_f: nn::LayerNorm,
    head: Head,
    device: Device,
}

enum Head {
    PreferenceAttention(nn::Linear),
    Mlp(nn::Linear, nn::Linear),
}

/// One batch of segments: `obs [B, T, ds]`, `action [B, T, da]`, `timestep [B, T]` (int64),
/// `mask [B, T]` (1 real, 0 padding).
pub struct Segments {
    /// Observations.
    pub obs: Tensor,
    /// Actions (clipped to ±0.999 as the authors do).
    pub action: Tensor,
    /// 1..T from the segment start; 0 for padding.
    pub timestep: Tensor,
    /// 1 real, 0 padding.
    pub mask: Tensor,
}

impl PreferenceTransformer {
    /// A fresh model.
    pub fn new(obs_dim: usize, action_dim: usize, cfg: &PtConfig, device: Device) -> Result<Self> {
        if cfg.embd <= 0 || cfg.heads <= 0 || cfg.embd % cfg.heads != 0 || cfg.pref_dim <= 0 || cfg.layers == 0 {
            return Err(Error::Invalid(format!("transformer sizes: --embd {} must be a positive multiple of --heads {}, with --layers and --pref-dim at least 1", cfg.embd, cfg.heads)));
        }
        tch::manual_seed(cfg.seed as i64);
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let d = cfg.embd;
        let ln = |p: nn::Path<'_>| nn::layer_norm(p, vec![d], nn::LayerNormConfig { eps: 1e-5, ..Default::default() });
        let embed_s = dense(&root / "embed_state", obs_dim as i64, d);
        let embed_a = dense(&root / "embed_action", action_dim as i64, d);
        let embed_t = nn::embedding(&root / "embed_timestep", cfg.max_timestep + 1, d, nn::EmbeddingConfig { ws_init: nn::Init::Randn { mean: 0.0, stdev: 1.0 / (d as f64).sqrt() }, ..Default::default() });
        let ln_in = ln(&root / "ln_in");
        let blocks = (0..cfg.layers)
            .map(|i| {
                let p = &root / format!("block{i}");
                Block { ln1: ln(&p / "ln1"), qkv: dense(&p / "qkv", d, 3 * d), proj: dense(&p / "proj", d, d), ln2: ln(&p / "ln2"), fc1: dense(&p / "fc1", d, 4 * d), fc2: dense(&p / "fc2", 4 * d, d) }
            })
            .collect();
        let ln_f = ln(&root / "ln_f");
        let head = match cfg.head {
            PtHead::PreferenceAttention => Head::PreferenceAttention(dense(&root / "pref", d, 2 * cfg.pref_dim + 1)),
            PtHead::Mlp => Head::Mlp(dense(&root / "head1", d, d / 2), dense(&root / "head2", d / 2, 1)),
        };
        Ok(PreferenceTransformer { vs, cfg: cfg.clone(), obs_dim, action_dim, embed_s, embed_a, embed_t, ln_in, blocks, ln_f, head, device })
    }

    /// `(z, r̂)`, each `[B, T]`: the preference attention's outputs and the per-step rewards.
    pub fn forward(&self, seg: &Segments, train: bool) -> (Tensor, Tensor) {
        let (b, t) = (seg.obs.size()[0], seg.obs.size()[1]);
        let (d, h) = (self.cfg.embd, self.cfg.heads);
        let dh = d / h;
        let p = self.cfg.dropout;
        let te = seg.timestep.apply(&self.embed_t);
        let es = seg.obs.apply(&self.embed_s) + &te;
        let ea = seg.action.apply(&self.embed_a) + &te;
        let mut x = Tensor::stack(&[ea, es], 2).reshape([b, 2 * t, d]).apply(&self.ln_in).dropout(p, train);
        // [B, 1, 2T, 2T]: causal, and padded keys masked
        let tokens = seg.mask.repeat_interleave_self_int(2, Some(1), None);
        let keys = (1.0 - tokens.view([b, 1, 1, 2 * t])) * MASKED;
        let bias = if self.cfg.causal { (1.0 - Tensor::ones([2 * t, 2 * t], (Kind::Float, self.device)).tril(0)) * MASKED + keys } else { keys };
        for blk in &self.blocks {
            let u = x.apply(&blk.ln1).apply(&blk.qkv).view([b, 2 * t, 3, h, dh]).permute([2, 0, 3, 1, 4]); // [3, B, H, 2T, dh]
            let (q, k, v) = (u.get(0), u.get(1), u.get(2));
            let att = (q.matmul(&k.transpose(-2, -1)) / (dh as f64).sqrt() + &bias).softmax(-1, Kind::Float).dropout(p, train);
            let y = att.matmul(&v).transpose(1, 2).reshape([b, 2 * t, d]).apply(&blk.proj).dropout(p, train);
            x = x + y;
            let y = x.apply(&blk.ln2).apply(&blk.fc1).relu().apply(&blk.fc2).dropout(p, train);
            x = x + y;
        }
        let x = x.apply(&self.ln_f);
        let hs = x.view([b, t, 2, d]).select(2, 1); // the state tokens
        match &self.head {
            Head::PreferenceAttention(pref) => {
                let out = hs.apply(pref);
                let pd = self.cfg.pref_dim;
                let (q, k, r) = (out.narrow(-1, 0, pd), out.narrow(-1, pd, pd), out.select(-1, 2 * pd));
                let logits: Tensor = q.matmul(&k.transpose(-2, -1)) + (1.0 - seg.mask.view([b, 1, t])) * MASKED;
                let z = logits.softmax(-1, Kind::Float).matmul(&r.unsqueeze(-1)).squeeze_dim(-1);
                (z, r)
            }
            Head::Mlp(h1, h2) => {
                let r = hs.apply(h1).relu().apply(h2).squeeze_dim(-1);
                (r.shallow_clone(), r)
            }
        }
    }

    /// Segment scores `S = mean over real steps of z`, `[B]`.
    pub fn scores(&self, seg: &Segments, train: bool) -> Tensor {
        let (z, _) = self.forward(seg, train);
        (z * &seg.mask).sum_dim_intlist(-1, false, Kind::Float) / seg.mask.sum_dim_intlist(-1, false, Kind::Float)
    }

    /// Both segments of each pair of `rows`, as model inputs: `(first, second)` of `[N, L, ·]`.
    pub fn pair_segments(&self, reader: &StoreReader, rows: &[PrefRow]) -> Result<(Segments, Segments)> {
        let segs = prefs::segments_of(reader, rows)?;
        let l = rows.first().map(|r| r.length as i64).unwrap_or(0);
        if l as i64 > self.cfg.max_timestep {
            return Err(Error::Invalid(format!("segments of {l} steps exceed the timestep table ({})", self.cfg.max_timestep)));
        }
        let n = rows.len() as i64;
        let (od, ad) = (self.obs_dim as i64, self.action_dim as i64);
        let side = |k: usize| {
            let obs: Vec<f32> = segs.iter().flat_map(|s| s[k].0.iter().copied()).collect();
            let act: Vec<f32> = segs.iter().flat_map(|s| s[k].1.iter().map(|a| a.clamp(-0.999, 0.999))).collect();
            Segments {
                obs: Tensor::from_slice(&obs).view([n, l, od]).to_device(self.device),
                action: Tensor::from_slice(&act).view([n, l, ad]).to_device(self.device),
                timestep: Tensor::arange_start(1, l + 1, (Kind::Int64, self.device)).unsqueeze(0).expand([n, l], false).contiguous(),
                mask: Tensor::ones([n, l], (Kind::Float, self.device)),
            }
        };
        Ok((side(0), side(1)))
    }

    /// DPPO's unlabelled smoothness pairs: `count` windows of `len` steps drawn uniformly
    /// over the store's valid windows, each with a partner moved `round(N(0, 1)·sigma)` steps
    /// in time, clipped to its episode.
    pub fn smoothness_pairs(&self, reader: &StoreReader, len: u32, count: usize, sigma: f64, seed: u64) -> Result<(Segments, Segments)> {
        use pbrl_pairs::segments::{SegmentSampler, StartMode};
        let index = reader.index();
        let sampler = SegmentSampler::new(index.iter().map(|m| m.length), len, StartMode::Uniform);
        if sampler.segments() == 0 {
            return Err(Error::Invalid(format!("no episode holds a window of {len} steps for the smoothness pairs")));
        }
        let mut rng = Rng::new(seed ^ 0x5300_7400_0000_0001);
        let rows: Vec<PrefRow> = (0..count)
            .map(|i| {
                let s = sampler.sample(&mut rng);
                let last = index[s.episode].length - len;
                let moved = (s.start as f64 + (rng.normal() * sigma).round()).clamp(0.0, last as f64) as u32;
                let ep = index[s.episode].episode_id;
                PrefRow { pair_id: i as u64, episode_0: ep, start_0: s.start, episode_1: ep, start_1: moved, length: len, label: 0.5, return_0: 0.0, return_1: 0.0 }
            })
            .collect();
        self.pair_segments(reader, &rows)
    }

    /// Per-step rewards of an episode: r̂ at the last position of the window of the
    /// `cfg.window` steps ending at each step (left-padded), `[len]`.
    pub fn episode_reward(&self, ep: &Episode) -> Tensor {
        let (n, w) = (ep.len(), self.cfg.window.max(1));
        let (od, ad) = (self.obs_dim, self.action_dim);
        let mut out = Vec::with_capacity(n);
        for chunk in (0..n).collect::<Vec<_>>().chunks(256) {
            let c = chunk.len();
            let mut obs = vec![0f32; c * w * od];
            let mut act = vec![0f32; c * w * ad];
            let mut ts = vec![0i64; c * w];
            let mut mask = vec![0f32; c * w];
            for (row, &k) in chunk.iter().enumerate() {
                let first = (k + 1).saturating_sub(w); // window steps first..=k, right-aligned
                let pad = w - (k + 1 - first);
                for (j, step) in (first..=k).enumerate() {
                    let slot = row * w + pad + j;
                    obs[slot * od..(slot + 1) * od].copy_from_slice(&ep.obs[step * od..(step + 1) * od]);
                    for (dst, &a) in act[slot * ad..(slot + 1) * ad].iter_mut().zip(&ep.action[step * ad..(step + 1) * ad]) {
                        *dst = a.clamp(-0.999, 0.999);
                    }
                    ts[slot] = j as i64 + 1;
                    mask[slot] = 1.0;
                }
            }
            let (c, wl) = (c as i64, w as i64);
            let seg = Segments {
                obs: Tensor::from_slice(&obs).view([c, wl, od as i64]).to_device(self.device),
                action: Tensor::from_slice(&act).view([c, wl, ad as i64]).to_device(self.device),
                timestep: Tensor::from_slice(&ts).view([c, wl]).to_device(self.device),
                mask: Tensor::from_slice(&mask).view([c, wl]).to_device(self.device),
            };
            let r = tch::no_grad(|| if self.cfg.window_score { self.scores(&seg, false) } else { self.forward(&seg, false).1.select(-1, wl - 1) });
            out.push(r);
        }
        if out.is_empty() {
            return Tensor::zeros([0], (Kind::Float, self.device));
        }
        Tensor::cat(&out, 0)
    }

    /// Bradley–Terry loss of a batch (`y` = 1 when the second segment is preferred).
    pub fn loss(&self, a: &Segments, b: &Segments, y: &Tensor, train: bool) -> Tensor {
        let s = Tensor::stack(&[self.scores(a, train), self.scores(b, train)], -1);
        bradley_terry_loss(&s, y)
    }

    /// Fraction of non-tied pairs whose preferred segment scores higher (dropout off).
    pub fn accuracy(&self, a: &Segments, b: &Segments, y: &Tensor) -> Option<f64> {
        tch::no_grad(|| {
            let (sa, sb) = (self.scores(a, false), self.scores(b, false));
            let strict = y.ne(0.5);
            let n = strict.sum(Kind::Int64).int64_value(&[]);
            (n > 0).then(|| sb.gt_tensor(&sa).eq_tensor(&y.gt(0.5)).logical_and(&strict).sum(Kind::Int64).int64_value(&[]) as f64 / n as f64)
        })
    }

    /// Writes the weights as safetensors, names sorted.
    pub fn save_weights(&self, path: &Path) -> Result<()> {
        let mut vars: Vec<(String, Tensor)> = self.vs.variables().into_iter().map(|(n, t)| (n, t.to_device(Device::Cpu))).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let refs: Vec<(&str, &Tensor)> = vars.iter().map(|(n, t)| (n.as_str(), t)).collect();
        Tensor::write_safetensors(&refs, path)?;
        Ok(())
    }

    /// Loads weights written by [`Self::save_weights`] into this model (same configuration).
    pub fn load_weights(&mut self, path: &Path) -> Result<()> {
        let tensors = Tensor::read_safetensors(path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        let by_name: std::collections::HashMap<String, Tensor> = tensors.into_iter().collect();
        tch::no_grad(|| {
            for (name, mut var) in self.vs.variables() {
                let t = by_name.get(&name).ok_or_else(|| Error::Invalid(format!("{}: tensor '{name}' missing", path.display())))?;
                if t.size() != var.size() {
                    return Err(Error::Invalid(format!("{}: '{name}' has shape {:?}, expected {:?}", path.display(), t.size(), var.size())));
                }
                var.copy_(t);
            }
            Ok(())
        })
    }
}

/// Trains `model` on the pairs `(a, b, y)`, with DPPO's smoothness penalty on a batch of
/// `smooth` pairs per step where the configuration weighs it; `on_epoch(epoch, mean_loss)`
/// after each epoch.
pub fn train(model: &PreferenceTransformer, a: &Segments, b: &Segments, y: &Tensor, smooth: Option<&(Segments, Segments)>, on_epoch: &mut dyn FnMut(usize, f64)) -> Result<RewardReport> {
    let cfg = &model.cfg;
    let n = y.size()[0] as usize;
    if n == 0 {
        return Err(Error::Invalid("the preference set has no pairs".into()));
    }
    if cfg.batch == 0 || cfg.epochs == 0 {
        return Err(Error::Invalid("--batch and --epochs must be at least 1".into()));
    }
    let mut rng = Rng::new(cfg.seed);
    let (hold, train_idx) = crate::reward::holdout_split(n, cfg.holdout, &mut rng);
    let (hold, train_idx) = (hold.as_slice(), train_idx.as_slice());
    let sel = |idx: &[i64]| Tensor::from_slice(idx).to_device(model.device);
    let pick = |s: &Segments, idx: &Tensor| Segments { obs: s.obs.index_select(0, idx), action: s.action.index_select(0, idx), timestep: s.timestep.index_select(0, idx), mask: s.mask.index_select(0, idx) };
    let ti = sel(train_idx);
    let (ta, tb, ty) = (pick(a, &ti), pick(b, &ti), y.index_select(0, &ti));
    let per_epoch = train_idx.len().div_ceil(cfg.batch);
    let total = per_epoch * cfg.epochs;
    let mut opt = nn::AdamW { beta1: 0.9, beta2: 0.999, wd: cfg.weight_decay, eps: 1e-8, amsgrad: false }.build(&model.vs, cfg.lr)?;
    let mut step = 0usize;
    let mut last = 0.0;
    for epoch in 0..cfg.epochs {
        let mut perm: Vec<i64> = (0..train_idx.len() as i64).collect();
        for i in (1..perm.len()).rev() {
            perm.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let mut sum = 0.0;
        for chunk in perm.chunks(cfg.batch) {
            let idx = sel(chunk);
            opt.set_lr(learning_rate(cfg, step, total));
            let mut loss = model.loss(&pick(&ta, &idx), &pick(&tb, &idx), &ty.index_select(0, &idx), true);
            if let (Some((s0, s1)), true) = (smooth, cfg.smooth_weight > 0.0) {
                let pool = s0.obs.size()[0] as u64;
                let draw: Vec<i64> = (0..chunk.len()).map(|_| rng.below(pool) as i64).collect();
                let di = sel(&draw);
                let gap = model.scores(&pick(s0, &di), true) - model.scores(&pick(s1, &di), true);
                loss = loss + gap.square().mean(Kind::Float) * cfg.smooth_weight;
            }
            opt.zero_grad();
            loss.backward();
            opt.step();
            sum += loss.double_value(&[]);
            step += 1;
        }
        last = sum / per_epoch as f64;
        on_epoch(epoch, last);
    }
    let heldout_accuracy = if hold.is_empty() {
        None
    } else {
        let hi = sel(hold);
        model.accuracy(&pick(a, &hi), &pick(b, &hi), &y.index_select(0, &hi))
    };
    Ok(RewardReport {
        train_pairs: train_idx.len(),
        heldout_pairs: hold.len(),
        train_accuracy: model.accuracy(&ta, &tb, &ty),
        heldout_accuracy,
        final_loss: vec![last],
        heldout_rows: hold.iter().map(|&i| i as u64).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_warms_up_to_ten_times_and_decays_back() {
        let cfg = PtConfig { lr: 1e-4, warmup: 0.1, ..Default::default() };
        assert!((learning_rate(&cfg, 0, 1000) - 1e-4).abs() < 1e-12);
        assert!((learning_rate(&cfg, 50, 1000) - 5.5e-4).abs() < 1e-12);
        assert!((learning_rate(&cfg, 100, 1000) - 1e-3).abs() < 1e-12);
        assert!((learning_rate(&cfg, 550, 1000) - 5.5e-4).abs() < 1e-12); // half way down the cosine
        assert!((learning_rate(&cfg, 1000, 1000) - 1e-4).abs() < 1e-12);
    }

    #[test]
    fn a_padded_window_gives_the_same_reward_as_the_unpadded_one() {
        // the mask must make padding invisible: r̂ at step k of a left-padded window equals
        // r̂ at the last position of the window holding only steps 0..=k
        let cfg = PtConfig { embd: 16, heads: 2, pref_dim: 4, window: 6, dropout: 0.0, ..Default::default() };
        let m = PreferenceTransformer::new(3, 2, &cfg, Device::Cpu).unwrap();
        let mut ep = Episode::new(0, "t", 3, 2);
        for i in 0..9 {
            let o = [i as f32 * 0.1, -0.2, 0.3];
            ep.push_step(&o, &[0.5, -0.5], 0.0, &o, false, i == 8, None);
        }
        let r = m.episode_reward(&ep);
        for k in [0usize, 2, 5, 8] {
            let first = (k + 1).saturating_sub(6);
            let len = (k + 1 - first) as i64;
            let obs: Vec<f32> = ep.obs[first * 3..(k + 1) * 3].to_vec();
            let act: Vec<f32> = ep.action[first * 2..(k + 1) * 2].to_vec();
            let seg = Segments {
                obs: Tensor::from_slice(&obs).view([1, len, 3]),
                action: Tensor::from_slice(&act).view([1, len, 2]),
                timestep: Tensor::arange_start(1, len + 1, (Kind::Int64, Device::Cpu)).view([1, len]),
                mask: Tensor::ones([1, len], (Kind::Float, Device::Cpu)),
            };
            let want = tch::no_grad(|| m.forward(&seg, false).1.double_value(&[0, len - 1]));
            let got = r.double_value(&[k as i64]);
            assert!((got - want).abs() < 1e-5, "step {k}: {got} vs {want}");
        }
    }
}
