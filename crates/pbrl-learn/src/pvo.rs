//! PVO: Preference-based Value Optimization (paper §3.4, Table 7).
//!
//! * V by expectile regression towards the twin target Q (Eq. 5):
//!   `L_V = E[L₂^τ(min_i Q̄_i(s, a) − V(s))]`, `L₂^τ(u) = |τ − 1{u < 0}| u²`.
//! * Each Q_i by the value alignment loss on unlabelled segment pairs (Eq. 6):
//!   `r_QV(σ) = Σ_l (Q_i(s_l, a_l) − γ V(s_{l+1}))` with V detached and `V(s_{l+1}) = 0`
//!   after a true termination (kept after a time-limit cut);
//!   `L_Q = E[(r_QV(σ⁰) − r_QV(σ¹) − r̂(σ⁰) + r̂(σ¹))²]`.
//! * π by advantage-weighted regression (Eq. 7): `L_π = −E[w log π(a|s)]`,
//!   `w = min(exp(β (min_i Q̄_i(s, a) − V(s))), 100)`.
//! * Target Q by Polyak averaging (τ = 0.005).
//!
//! This file holds the networks, the three losses and one training step; the run loop lives
//! in [`crate::run`]. r̂ is the reward ensemble's mean, min-max scaled over the dataset to
//! [0, 1] (LiRE's IQL does the same, so PVO and IQL see the same rewards).
use crate::nets::{LayerGrads, Mlp, Trace, TwinMlp};
use crate::adam::{Adam, FlatVars};
use tch::nn;
use tch::{Device, Kind, Tensor};

/// Cap on the AWR weights (IQL's `EXP_ADV_MAX`): exp(β·A) overflows quickly otherwise.
pub const EXP_ADV_MAX: f64 = 100.0;
/// Bounds of the policy's log standard deviation (CORL's IQL Gaussian policy).
pub const LOG_STD_MIN: f64 = -20.0;
/// See [`LOG_STD_MIN`].
pub const LOG_STD_MAX: f64 = 2.0;

/// How the Q functions are trained; everything else is shared (paper §5: "PVO and IQL share
/// identical network architectures and expectile regression but differ in the use of the
/// value alignment loss").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QLoss {
    /// PVO: the value alignment loss on unlabelled segment pairs (Eq. 6).
    #[default]
    Pvo,
    /// IQL: the TD loss `(Q(s, a) − r̂ − γ (1 − terminated) V(s′))²` on the transitions
    /// (see [`crate::iql`]).
    Iql,
}

/// Which V the value alignment loss uses on the segments' next states, `V(s_{l+1})` in
/// `r_QV` (Eq. 6 writes V; the text does not say which copy of it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NextV {
    /// V after this step's expectile update.
    #[default]
    Updated,
    /// V before this step's update (the one the Q target was computed with).
    Before,
    /// A Polyak-averaged copy of V (rate `target_tau`), like the target Q.
    Target,
}

/// How the segment pairs of a batch are compared in Eq. 6.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Pairing {
    /// `pairs` independent pairs: segment 2p against segment 2p + 1.
    #[default]
    Independent,
    /// Every pair among the batch's `2·pairs` segments: the U-statistic of the same
    /// expectation, `E[(e⁰ − e¹)²] = 2 Var(e)` for `e = r_QV(σ) − r̂(σ)`, at the same
    /// network cost (see [`value_alignment_loss_all_pairs`]).
    All,
}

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

/// Hyperparameters (paper Table 7 defaults).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct PvoConfig {
    /// Which Q loss: PVO's or IQL's.
    #[serde(default)]
    pub q_loss: QLoss,
    /// Discount γ.
    pub gamma: f64,
    /// Expectile τ of the V regression.
    pub expectile: f64,
    /// AWR inverse temperature β.
    pub beta: f64,
    /// Adam learning rate of Q, V and π.
    pub lr: f64,
    /// Polyak rate of the target Q.
    pub target_tau: f64,
    /// Hidden widths of Q, V and π.
    pub hidden: Vec<i64>,
    /// Transitions per batch (V and π updates).
    pub batch: usize,
    /// Unlabelled segment pairs per batch (Q update).
    pub pairs: usize,
    /// Segment length.
    pub segment_len: u32,
    /// Adam's ε (PyTorch's default 1e-8).
    #[serde(default = "default_adam_eps")]
    pub adam_eps: f64,
    /// Which V enters `r_QV` (PVO only).
    #[serde(default)]
    pub next_v: NextV,
    /// How the batch's segments are paired in Eq. 6 (PVO only).
    #[serde(default)]
    pub pairing: Pairing,
    /// How r̂ is scaled (PVO and IQL alike).
    #[serde(default)]
    pub reward_scale: RewardScale,
}

fn default_adam_eps() -> f64 {
    1e-8
}

impl Default for PvoConfig {
    fn default() -> Self {
        PvoConfig { q_loss: QLoss::Pvo, gamma: 0.99, expectile: 0.7, beta: 10.0, lr: 3e-4, target_tau: 0.005, hidden: vec![256, 256, 256], batch: 256, pairs: 16, segment_len: 25, adam_eps: 1e-8, next_v: NextV::Updated, pairing: Pairing::Independent, reward_scale: RewardScale::MinMax }
    }
}

/// A batch of transitions: `obs, next_obs [B, d]` (normalised), `action [B, a]`,
/// `reward_hat, not_done [B]` (the last two are used by IQL's TD loss only).
pub struct TransitionBatch {
    /// s.
    pub obs: Tensor,
    /// a.
    pub action: Tensor,
    /// s′.
    pub next_obs: Tensor,
    /// Scaled r̂(s, a).
    pub reward_hat: Tensor,
    /// 1 − terminated.
    pub not_done: Tensor,
}

/// A batch of segment pairs: `obs, next_obs [P, 2, L, d]`, `action [P, 2, L, a]`,
/// `not_done [P, 2, L]` (0 after a true termination), `reward_hat [P, 2, L]` (scaled r̂).
pub struct SegmentPairBatch {
    /// s_l.
    pub obs: Tensor,
    /// a_l.
    pub action: Tensor,
    /// s_{l+1}.
    pub next_obs: Tensor,
    /// 1 − terminated_l.
    pub not_done: Tensor,
    /// r̂(s_l, a_l).
    pub reward_hat: Tensor,
}

/// `L₂^τ(u) = |τ − 1{u < 0}| u²`, averaged (Eq. 5), and its gradient `∂L/∂u`.
pub fn expectile_loss(u: &Tensor, tau: f64) -> (Tensor, Tensor) {
    let weight = u.lt(0.0).to_kind(Kind::Float) * (1.0 - 2.0 * tau) + tau;
    let wu = &weight * u;
    let n = u.numel() as f64;
    ((&wu * u).mean(Kind::Float), wu * (2.0 / n))
}

/// Eq. 6 for both members of the twin, summed: `q [2, P, 2, L]`, `v_next [P, 2, L]`,
/// `not_done`, `r_hat` `[P, 2, L]`; returns the loss and `∂L/∂q`.
/// `r_QV(σ) = Σ_l (q_l − γ V(s_{l+1}) (1 − terminated_l))`,
/// `L = Σ_k mean_p (r_QV(σ⁰) − r_QV(σ¹) − r̂(σ⁰) + r̂(σ¹))²`, so that
/// `∂L/∂q_{k,p,s,l} = ±2 d_{k,p} / P` (+ for σ⁰, − for σ¹).
pub fn value_alignment_loss(q: &Tensor, v_next: &Tensor, not_done: &Tensor, r_hat: &Tensor, gamma: f64) -> (Tensor, Tensor) {
    let r_qv = (q - v_next * not_done * gamma).sum_dim_intlist(-1, false, Kind::Float); // [2, P, 2]
    let r_h = r_hat.sum_dim_intlist(-1, false, Kind::Float); // [P, 2]
    let d = (r_qv.select(-1, 0) - r_qv.select(-1, 1)) - (r_h.select(-1, 0) - r_h.select(-1, 1)); // [2, P]
    let pairs = d.size()[1] as f64;
    let loss = d.square().sum(Kind::Float) / pairs;
    let sign = Tensor::from_slice(&[1f32, -1.0]).to_device(q.device()).view([1, 1, 2, 1]);
    let grad = (d * (2.0 / pairs)).unsqueeze(-1).unsqueeze(-1) * sign; // [2, P, 2, 1]
    (loss, grad.expand_as(q))
}

/// `e_σ = r_QV(σ) − r̂(σ)` of every segment, for both members: `[2, P, 2]`, with
/// `r_QV(σ) = Σ_l (q_l − γ V(s_{l+1}) (1 − terminated_l))` (Eq. 6's inner sum).
pub fn segment_residuals(q: &Tensor, v_next: &Tensor, not_done: &Tensor, r_hat: &Tensor, gamma: f64) -> Tensor {
    let r_qv = (q - v_next * not_done * gamma).sum_dim_intlist(-1, false, Kind::Float);
    r_qv - r_hat.sum_dim_intlist(-1, false, Kind::Float)
}

/// Eq. 6 over every pair among the `K = 2P` segments of the batch, summed over the twin:
/// `L = Σ_k (1/M) Σ_{i<j} (e_{k,i} − e_{k,j})²` with `M = K(K−1)/2`, which equals
/// `Σ_k (2/(K−1)) Σ_i (e_{k,i} − ē_k)²`, so `∂L/∂q_{k,i,l} = 4 (e_{k,i} − ē_k)/(K−1)` for
/// every step l of segment i. Its expectation is that of [`value_alignment_loss`] (both
/// are `2 Var(e)` for segments drawn independently), with lower variance.
pub fn value_alignment_loss_all_pairs(q: &Tensor, v_next: &Tensor, not_done: &Tensor, r_hat: &Tensor, gamma: f64) -> (Tensor, Tensor) {
    let e = segment_residuals(q, v_next, not_done, r_hat, gamma).flatten(1, 2); // [2, K]
    let k = e.size()[1] as f64;
    let c = &e - e.mean_dim(-1, true, Kind::Float);
    let loss = c.square().sum(Kind::Float) * (2.0 / (k - 1.0));
    let grad = (c * (4.0 / (k - 1.0))).view_as(&q.select(-1, 0)).unsqueeze(-1);
    (loss, grad.expand_as(q))
}

/// The AWR weights of Eq. 7: `min(exp(β·adv), EXP_ADV_MAX)`.
pub fn awr_weights(adv: &Tensor, beta: f64) -> Tensor {
    (adv * beta).exp().clamp_max(EXP_ADV_MAX)
}

/// Diagonal Gaussian policy with a tanh-squashed mean and a state-independent log std.
pub struct GaussianPolicy {
    net: Mlp,
    log_std: Tensor,
}

/// Eq. 7's loss and where its gradient goes: into the mean network's output and `log_std`.
pub struct AwrGrads {
    /// `−mean(w · log π(a|s))`.
    pub loss: Tensor,
    trace: Trace,
    d_pre: Tensor,
    d_log_std: Tensor,
}

impl GaussianPolicy {
    /// The policy's variables under `p`: `mean.l{i}.weight|bias` and `log_std`.
    pub fn new(p: &nn::Path, obs_dim: i64, action_dim: i64, hidden: &[i64]) -> Self {
        let mut dims = vec![obs_dim];
        dims.extend(hidden);
        dims.push(action_dim);
        GaussianPolicy { net: Mlp::new(&(p / "mean"), &dims), log_std: p.zeros("log_std", &[action_dim]) }
    }

    /// Deterministic action: the mean.
    pub fn mean(&self, obs: &Tensor) -> Tensor {
        self.net.forward(obs).tanh()
    }

    /// Eq. 7 with AWR weights `w [B]` (no gradient through them) and its gradients:
    /// with `μ = tanh(pre)`, `σ = exp(clamp(log_std))`, `z = (a − μ)/σ`,
    /// `∂L/∂pre = −(w/B) (z/σ) (1 − μ²)`, `∂L/∂log_std = −Σ_b (w_b/B)(z_b² − 1)` inside the
    /// clamp's range, 0 outside (as PyTorch's clamp passes it).
    pub fn awr_loss(&self, obs: &Tensor, action: &Tensor, w: &Tensor) -> AwrGrads {
        let (pre, trace) = self.net.forward_traced(obs);
        let mu = pre.tanh();
        let log_std = self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX);
        let inv_std = (-&log_std).exp();
        let z = (action - &mu) * &inv_std;
        let log_prob = (z.square() * -0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(-1, false, Kind::Float);
        let loss = -(w * log_prob).mean(Kind::Float);
        let wb = (w * (-1.0 / w.numel() as f64)).unsqueeze(-1); // ∂L/∂log π, [B, 1]
        let d_pre = &wb * &z * inv_std * (-mu.square() + 1.0);
        let inside = self.log_std.ge(LOG_STD_MIN).logical_and(&self.log_std.le(LOG_STD_MAX)).to_kind(Kind::Float);
        let d_log_std = (wb * (z.square() - 1.0)).sum_dim_intlist(0, false, Kind::Float) * inside;
        AwrGrads { loss, trace, d_pre, d_log_std }
    }
}

/// Networks and optimizers of a PVO agent.
pub struct Pvo {
    /// Configuration.
    pub cfg: PvoConfig,
    /// Twin Q, both members in each tensor (`w{i}` `[2, in, out]`, `b{i}` `[2, 1, out]`).
    pub q_vs: nn::VarStore,
    /// Target twin Q.
    pub q_target_vs: nn::VarStore,
    /// The target's variables, flat and in the same order as `q_opt`'s parameters, so that
    /// the Polyak update is one `lerp_`.
    q_target_flat: FlatVars,
    /// V.
    pub v_vs: nn::VarStore,
    /// The Polyak-averaged V of `NextV::Target` (absent otherwise).
    pub v_target_vs: Option<nn::VarStore>,
    v_target: Option<(Mlp, FlatVars)>,
    /// π.
    pub pi_vs: nn::VarStore,
    q: TwinMlp,
    q_target: TwinMlp,
    v: Mlp,
    /// The policy.
    pub pi: GaussianPolicy,
    /// Adam of the twin Q.
    pub q_opt: Adam,
    /// Adam of V.
    pub v_opt: Adam,
    /// Adam of π.
    pub pi_opt: Adam,
    /// Where the hand-written backward passes write: views of each Adam's gradient buffer.
    grads: Grads,
}

struct Grads {
    q: Vec<LayerGrads>,
    v: Vec<LayerGrads>,
    pi: Vec<LayerGrads>,
    log_std: Tensor,
}

fn bind(opt: &Adam, vars: Vec<(&Tensor, &Tensor)>) -> Vec<LayerGrads> {
    vars.into_iter().map(|(w, b)| LayerGrads { weight: opt.grad_view(w), bias: opt.grad_view(b) }).collect()
}

/// Losses and diagnostics of one step (the batch's statistics are over its transitions).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StepMetrics {
    /// Eq. 5.
    pub v_loss: f64,
    /// Eq. 6, summed over the twin.
    pub q_loss: f64,
    /// Eq. 7.
    pub pi_loss: f64,
    /// Mean min target Q on the batch.
    pub q_mean: f64,
    /// Mean V on the batch.
    pub v_mean: f64,
    /// Mean advantage.
    pub adv_mean: f64,
    /// Fraction of AWR weights at the cap.
    pub weight_capped: f64,
    /// Standard deviation of the min target Q on the batch.
    pub q_std: f64,
    /// Standard deviation of V on the batch.
    pub v_std: f64,
    /// Standard deviation of the advantage on the batch.
    pub adv_std: f64,
    /// Mean `|r_QV(σ) − r̂(σ)|` over the pairs' segments and the twin (PVO only): the
    /// per-segment constant that Eq. 6, a loss on differences, leaves free.
    pub va_residual_abs: Option<f64>,
    /// Mean of `r_QV(σ) − r̂(σ)` (PVO only): the free constant's level.
    pub va_residual_mean: Option<f64>,
    /// Mean of the policy's (clamped) log standard deviation.
    pub log_std_mean: f64,
}

impl Pvo {
    /// Fresh networks (seeded through `tch::manual_seed` by the caller).
    pub fn new(obs_dim: usize, action_dim: usize, cfg: PvoConfig, device: Device) -> tch::Result<Self> {
        let (od, ad) = (obs_dim as i64, action_dim as i64);
        let mut qd = vec![od + ad];
        qd.extend(&cfg.hidden);
        qd.push(1);
        let mut vd = vec![od];
        vd.extend(&cfg.hidden);
        vd.push(1);
        let q_vs = nn::VarStore::new(device);
        let q = TwinMlp::new(&q_vs.root(), &qd);
        let mut q_target_vs = nn::VarStore::new(device);
        let q_target = TwinMlp::new(&q_target_vs.root(), &qd);
        q_target_vs.copy(&q_vs)?;
        q_target_vs.freeze();
        let v_vs = nn::VarStore::new(device);
        let v = Mlp::new(&v_vs.root(), &vd);
        let (v_target_vs, v_target) = if cfg.next_v == NextV::Target && cfg.q_loss == QLoss::Pvo {
            let mut vs = nn::VarStore::new(device);
            let net = Mlp::new(&vs.root(), &vd);
            vs.copy(&v_vs)?;
            vs.freeze();
            let flat = FlatVars::new(&vs, false);
            (Some(vs), Some((net, flat)))
        } else {
            (None, None)
        };
        let pi_vs = nn::VarStore::new(device);
        let pi = GaussianPolicy::new(&pi_vs.root(), od, ad, &cfg.hidden);
        let q_opt = Adam::with_eps(&q_vs, cfg.lr, cfg.adam_eps);
        let q_target_flat = FlatVars::new(&q_target_vs, false);
        assert_eq!(q_target_flat.layout(), q_opt.params().layout(), "target and online Q have the same variables");
        let v_opt = Adam::with_eps(&v_vs, cfg.lr, cfg.adam_eps);
        let pi_opt = Adam::with_eps(&pi_vs, cfg.lr, cfg.adam_eps);
        if let Some((_, flat)) = &v_target {
            assert_eq!(flat.layout(), v_opt.params().layout(), "target and online V have the same variables");
        }
        let grads = Grads { q: bind(&q_opt, q.variables()), v: bind(&v_opt, v.variables()), pi: bind(&pi_opt, pi.net.variables()), log_std: pi_opt.grad_view(&pi.log_std) };
        Ok(Pvo { cfg, q_vs, q_target_vs, q_target_flat, v_vs, v_target_vs, v_target, pi_vs, q, q_target, v, pi, q_opt, v_opt, pi_opt, grads })
    }

    fn q_in(obs: &Tensor, action: &Tensor) -> Tensor {
        Tensor::cat(&[obs, action], -1)
    }

    /// min over the twin target Q, no gradient.
    fn target_q(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let x = Self::q_in(obs, action);
            let q = self.q_target.forward(&x);
            q.get(0).minimum(&q.get(1))
        })
    }

    /// V(s).
    pub fn value(&self, obs: &Tensor) -> Tensor {
        self.v.forward(obs).squeeze_dim(-1)
    }

    /// One gradient step of V (Eq. 5), each Q (Eq. 6), π (Eq. 7), then the target update.
    ///
    /// The networks are differentiated by hand (no autograd graph): each loss returns its
    /// gradient with respect to the network's output, the network's backward pass writes
    /// the parameter gradients into the optimiser's buffer, the optimiser steps. The
    /// `pvo_parity` test holds this to a numpy reference of Eqs. 5–7, the unit tests below
    /// to libtorch's autograd of the same losses.
    pub fn train_step(&mut self, t: &TransitionBatch, p: &SegmentPairBatch) -> StepMetrics {
        tch::no_grad(|| self.train_step_by_hand(t, p))
    }

    fn train_step_by_hand(&mut self, t: &TransitionBatch, p: &SegmentPairBatch) -> StepMetrics {
        let cfg = self.cfg.clone();
        let pvo = cfg.q_loss == QLoss::Pvo;
        // V(s_{l+1}) of the pairs before V's update (NextV::Before) or of the target V.
        let pair_next = || p.next_obs.reshape([-1, *p.next_obs.size().last().expect("obs dimension")]);
        let v_next_early = match (pvo, cfg.next_v, &self.v_target) {
            (true, NextV::Before, _) => Some(self.value(&pair_next())),
            (true, NextV::Target, Some((net, _))) => Some(net.forward(&pair_next()).squeeze_dim(-1)),
            _ => None,
        };
        // V towards the twin target Q.
        let q_t = self.target_q(&t.obs, &t.action);
        let (v_out, v_trace) = self.v.forward_traced(&t.obs);
        let v = v_out.squeeze_dim(-1);
        let (v_loss, d_u) = expectile_loss(&(&q_t - &v), cfg.expectile);
        self.v.backward(&v_trace, &(-d_u).unsqueeze(-1), &self.grads.v);
        self.v_opt.step_from_grad_views();

        // The updated V wherever the Q and π losses need it: on the next states (of the
        // pairs for PVO, of the transitions for IQL) and on the batch's states (the
        // advantage), in one forward pass.
        let (v_next, v_new) = match (&v_next_early, cfg.q_loss) {
            (Some(early), _) => (early.shallow_clone(), self.value(&t.obs)),
            (None, q_loss) => {
                let next_obs = if q_loss == QLoss::Pvo { pair_next() } else { t.next_obs.shallow_clone() };
                let n_next = next_obs.size()[0];
                let all = self.value(&Tensor::cat(&[&next_obs, &t.obs], 0));
                (all.narrow(0, 0, n_next), all.narrow(0, n_next, t.obs.size()[0]))
            }
        };
        let mut residuals = None;

        // Q: PVO's value alignment loss on the unlabelled pairs, or IQL's TD loss on the
        // transitions.
        let (q_loss, q_trace, d_q) = match cfg.q_loss {
            QLoss::Pvo => {
                let (q, trace) = self.q.forward_traced(&Self::q_in(&p.obs, &p.action));
                let q = q.view([&[2i64][..], &p.not_done.size()[..]].concat().as_slice());
                let v_next = v_next.view_as(&p.not_done);
                let (loss, d_q) = match cfg.pairing {
                    Pairing::Independent => value_alignment_loss(&q, &v_next, &p.not_done, &p.reward_hat, cfg.gamma),
                    Pairing::All => value_alignment_loss_all_pairs(&q, &v_next, &p.not_done, &p.reward_hat, cfg.gamma),
                };
                residuals = Some(segment_residuals(&q, &v_next, &p.not_done, &p.reward_hat, cfg.gamma));
                (loss, trace, d_q.reshape([2, -1, 1]))
            }
            QLoss::Iql => {
                let target = &t.reward_hat + v_next * &t.not_done * cfg.gamma;
                let (q, trace) = self.q.forward_traced(&Self::q_in(&t.obs, &t.action));
                let (loss, d_q) = crate::iql::td_loss(&q.squeeze_dim(-1), &target);
                (loss, trace, d_q.unsqueeze(-1))
            }
        };
        self.q.backward(&q_trace, &d_q, &self.grads.q);
        self.q_opt.step_from_grad_views();

        // π by AWR with the advantage of the updated V.
        let adv = &q_t - v_new;
        let w = awr_weights(&adv, cfg.beta);
        let awr = self.pi.awr_loss(&t.obs, &t.action, &w);
        self.pi.net.backward(&awr.trace, &awr.d_pre, &self.grads.pi);
        self.grads.log_std.copy_(&awr.d_log_std);
        self.pi_opt.step_from_grad_views();

        self.soft_update();
        let capped = w.ge(EXP_ADV_MAX).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        let scalar = |x: Tensor| x.double_value(&[]);
        let std = |x: &Tensor| scalar(x.std(false));
        StepMetrics {
            q_std: std(&q_t),
            v_std: std(&v),
            adv_std: std(&adv),
            va_residual_abs: residuals.as_ref().map(|e| scalar(e.abs().mean(Kind::Float))),
            va_residual_mean: residuals.as_ref().map(|e| scalar(e.mean(Kind::Float))),
            log_std_mean: scalar(self.pi.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).mean(Kind::Float)),
            v_loss: v_loss.double_value(&[]),
            q_loss: q_loss.double_value(&[]),
            pi_loss: awr.loss.double_value(&[]),
            q_mean: q_t.mean(Kind::Float).double_value(&[]),
            v_mean: v.mean(Kind::Float).double_value(&[]),
            adv_mean: adv.mean(Kind::Float).double_value(&[]),
            weight_capped: capped,
        }
    }

    /// `Q̄ ← Q̄ + τ (Q − Q̄)` over all target variables at once (and `V̄` likewise).
    fn soft_update(&mut self) {
        let tau = self.cfg.target_tau;
        tch::no_grad(|| {
            let _ = self.q_target_flat.flat().shallow_clone().lerp_(self.q_opt.params().flat(), tau);
            if let Some((_, flat)) = &self.v_target {
                let _ = flat.flat().shallow_clone().lerp_(self.v_opt.params().flat(), tau);
            }
        });
    }

    /// The variable stores a checkpoint holds, with their name prefixes.
    pub fn stores(&self) -> Vec<(&'static str, &nn::VarStore)> {
        let mut v = vec![("q", &self.q_vs), ("q_target", &self.q_target_vs), ("v", &self.v_vs), ("pi", &self.pi_vs)];
        if let Some(vs) = &self.v_target_vs {
            v.push(("v_target", vs));
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// `a` equals `b` to `1e-5` relative to `b`'s largest entry (float32 sums of random
    /// batches reach tens, where an absolute 1e-5 is a few ulps).
    fn close(a: &Tensor, b: &Tensor) -> bool {
        max_diff(a, b) <= 1e-5 * b.abs().max().double_value(&[]).max(1.0)
    }

    /// ∂f(x)/∂x by libtorch's autograd, the reference the hand-written gradients meet.
    fn autograd(x: &Tensor, f: impl Fn(&Tensor) -> Tensor) -> (f64, Tensor) {
        let x = x.detach().set_requires_grad(true);
        let y = f(&x);
        let g = Tensor::run_backward(&[&y], &[&x], false, false).remove(0);
        (y.double_value(&[]), g)
    }

    #[test]
    fn expectile_weights_the_two_sides() {
        // u = [2, -1]: 0.7·4 and 0.3·1, mean 1.55; ∂/∂u = [0.7·2·2, 0.3·2·(−1)]/2
        let (l, g) = expectile_loss(&t(&[2.0, -1.0]), 0.7);
        assert!((l.double_value(&[]) - 1.55).abs() < 1e-6);
        assert!(max_diff(&g, &t(&[1.4, -0.3])) < 1e-6, "{g}");
        let u = Tensor::randn([64], (Kind::Float, Device::Cpu));
        let (want_l, want_g) = autograd(&u, |u| ((u.lt(0.0).to_kind(Kind::Float) * -1.0 + 0.7).abs() * u.square()).mean(Kind::Float));
        let (l, g) = expectile_loss(&u, 0.7);
        assert!((l.double_value(&[]) - want_l).abs() <= 1e-5 * want_l.abs().max(1.0) && close(&g, &want_g));
    }

    #[test]
    fn value_alignment_matches_a_hand_computation_and_autograd() {
        // one pair, L = 2; Q = [[1, 2], [0, 1]], V(next) = [[1, 1], [2, 2]], the last step of
        // segment 1 terminated; r̂ = [[0.5, 0.5], [0, 1]], γ = 0.5
        // r_QV(σ0) = (1 − 0.5) + (2 − 0.5) = 2; r_QV(σ1) = (0 − 1) + (1 − 0) = 0
        // r̂(σ0) = 1, r̂(σ1) = 1 → d = 2, (2 − 0 − 1 + 1)² = 4 per member; ∂/∂q = ±2·2
        let q1 = t(&[1.0, 2.0, 0.0, 1.0]).view([1, 1, 2, 2]);
        let q = Tensor::cat(&[&q1, &q1], 0);
        let v = t(&[1.0, 1.0, 2.0, 2.0]).view([1, 2, 2]);
        let nd = t(&[1.0, 1.0, 1.0, 0.0]).view([1, 2, 2]);
        let r = t(&[0.5, 0.5, 0.0, 1.0]).view([1, 2, 2]);
        let (l, g) = value_alignment_loss(&q, &v, &nd, &r, 0.5);
        assert!((l.double_value(&[]) - 8.0).abs() < 1e-6, "{l}");
        assert!(max_diff(&g, &t(&[4.0, 4.0, -4.0, -4.0, 4.0, 4.0, -4.0, -4.0]).view([2, 1, 2, 2])) < 1e-6, "{g}");
        // blind to a constant shift of r̂ over both segments
        let (l2, _) = value_alignment_loss(&q, &v, &nd, &(&r + 3.0), 0.5);
        assert!((l.double_value(&[]) - l2.double_value(&[])).abs() < 1e-6);
        // random batch against autograd of Eq. 6 written plainly
        let o = (Kind::Float, Device::Cpu);
        let (p, len) = (5, 7);
        let (q, v, r) = (Tensor::randn([2, p, 2, len], o), Tensor::randn([p, 2, len], o), Tensor::rand([p, 2, len], o));
        let nd = Tensor::rand([p, 2, len], o).gt(0.2).to_kind(Kind::Float);
        let (want_l, want_g) = autograd(&q, |q| {
            let r_qv = (q - &v * &nd * 0.99).sum_dim_intlist(-1, false, Kind::Float);
            let r_h = r.sum_dim_intlist(-1, false, Kind::Float);
            let d = (r_qv.select(-1, 0) - r_qv.select(-1, 1)) - (r_h.select(-1, 0) - r_h.select(-1, 1));
            d.get(0).square().mean(Kind::Float) + d.get(1).square().mean(Kind::Float)
        });
        let (l, g) = value_alignment_loss(&q, &v, &nd, &r, 0.99);
        assert!((l.double_value(&[]) - want_l).abs() < 1e-4 * want_l.abs().max(1.0));
        assert!(close(&g, &want_g), "{}", max_diff(&g, &want_g));
    }

    #[test]
    fn all_pairs_loss_is_the_mean_over_every_pair_of_segments() {
        let o = (Kind::Float, Device::Cpu);
        let (p, len) = (3, 4);
        let (q, v, r) = (Tensor::randn([2, p, 2, len], o), Tensor::randn([p, 2, len], o), Tensor::rand([p, 2, len], o));
        let nd = Tensor::rand([p, 2, len], o).gt(0.2).to_kind(Kind::Float);
        // the reference: Eq. 6 over each of the K(K−1)/2 pairs of the K = 2P segments, written
        // as an explicit double loop, differentiated by autograd
        let (want_l, want_g) = autograd(&q, |q| {
            let r_qv = (q - &v * &nd * 0.99).sum_dim_intlist(-1, false, Kind::Float).flatten(1, 2);
            let r_h = r.sum_dim_intlist(-1, false, Kind::Float).flatten(0, 1);
            let k = 2 * p;
            let mut total = Tensor::zeros([], o);
            for m in 0..2 {
                for i in 0..k {
                    for j in i + 1..k {
                        let d = (r_qv.get(m).get(i) - r_qv.get(m).get(j)) - (r_h.get(i) - r_h.get(j));
                        total = total + d.square();
                    }
                }
            }
            total / (k * (k - 1) / 2) as f64
        });
        let (l, g) = value_alignment_loss_all_pairs(&q, &v, &nd, &r, 0.99);
        assert!((l.double_value(&[]) - want_l).abs() < 1e-4 * want_l.abs().max(1.0), "{} vs {want_l}", l.double_value(&[]));
        assert!(close(&g, &want_g), "{}", max_diff(&g, &want_g));
        // blind to a constant added to every segment's residual, like Eq. 6
        let (l2, _) = value_alignment_loss_all_pairs(&(&q + 0.3), &v, &nd, &r, 0.99);
        assert!((l.double_value(&[]) - l2.double_value(&[])).abs() < 1e-3 * want_l.max(1.0));
    }

    fn batches(b: i64, p: i64, l: i64, od: i64, ad: i64) -> (TransitionBatch, SegmentPairBatch) {
        let o = (Kind::Float, Device::Cpu);
        let t = TransitionBatch {
            obs: Tensor::randn([b, od], o),
            action: Tensor::rand([b, ad], o) * 1.8 - 0.9,
            next_obs: Tensor::randn([b, od], o),
            reward_hat: Tensor::rand([b], o),
            not_done: Tensor::ones([b], o),
        };
        let pairs = SegmentPairBatch {
            obs: Tensor::randn([p, 2, l, od], o),
            action: Tensor::rand([p, 2, l, ad], o) * 1.8 - 0.9,
            next_obs: Tensor::randn([p, 2, l, od], o),
            not_done: Tensor::ones([p, 2, l], o),
            reward_hat: Tensor::rand([p, 2, l], o),
        };
        (t, pairs)
    }

    #[test]
    fn next_v_choices_use_the_v_they_name() {
        tch::set_num_threads(1);
        let (b, p, l, od, ad) = (8, 2, 3, 3, 2);
        tch::manual_seed(5);
        let (t, pairs) = batches(b, p, l, od, ad);
        let agent = |next_v| {
            tch::manual_seed(9);
            Pvo::new(od as usize, ad as usize, PvoConfig { hidden: vec![8, 8], batch: b as usize, pairs: p as usize, segment_len: l as u32, next_v, ..Default::default() }, Device::Cpu).unwrap()
        };
        let flat_next = pairs.next_obs.reshape([-1, od]);
        // the residual of each choice, recomputed from the V it names and the Q before the step
        let residual = |a: &Pvo, v_next: &Tensor| {
            let q = tch::no_grad(|| a.q.forward(&Pvo::q_in(&pairs.obs, &pairs.action))).view([2, p, 2, l]);
            segment_residuals(&q, &v_next.view([p, 2, l]), &pairs.not_done, &pairs.reward_hat, a.cfg.gamma).abs().mean(Kind::Float).double_value(&[])
        };
        for choice in [NextV::Updated, NextV::Before, NextV::Target] {
            let mut a = agent(choice);
            let v_before = tch::no_grad(|| a.value(&flat_next));
            let m = a.train_step(&t, &pairs);
            let v_after = tch::no_grad(|| a.value(&flat_next));
            // the step changed Q: take Q as it was from a fresh agent of the same seed; the
            // target V starts as a copy of V, so at the first step it is V before its update
            let fresh = agent(choice);
            let want = residual(&fresh, if choice == NextV::Updated { &v_after } else { &v_before });
            let got = m.va_residual_abs.expect("PVO logs the residual");
            assert!((got - want).abs() < 1e-5 * want.max(1.0), "{choice:?}: {got} vs {want}");
            assert!(v_before.ne_tensor(&v_after).any().int64_value(&[]) == 1, "V moved");
        }
        // the target V moves by τ towards V at each step
        let mut a = agent(NextV::Target);
        a.train_step(&t, &pairs);
        let (vt, v) = (a.v_target_vs.as_ref().unwrap().variables(), a.v_vs.variables());
        let w = "l0.weight";
        let before = {
            let fresh = agent(NextV::Target);
            fresh.v_vs.variables()[w].copy()
        };
        let want = &before + (&v[w] - &before) * a.cfg.target_tau;
        assert!(max_diff(&vt[w], &want) < 1e-6);
        assert_eq!(a.stores().last().unwrap().0, "v_target");
    }

    #[test]
    fn awr_weights_are_capped() {
        // β = 10: weights 1 and min(e^10, 100) = 100
        assert!(max_diff(&awr_weights(&t(&[0.0, 1.0]), 10.0), &t(&[1.0, 100.0])) < 1e-4);
    }

    #[test]
    fn awr_gradients_match_autograd_inside_and_outside_the_log_std_clamp() {
        let o = (Kind::Float, Device::Cpu);
        let vs = nn::VarStore::new(Device::Cpu);
        let pi = GaussianPolicy::new(&vs.root(), 5, 3, &[8, 8]);
        // one log std above the clamp: its gradient is cut, as PyTorch's clamp cuts it
        tch::no_grad(|| pi.log_std.shallow_clone().copy_(&t(&[0.3, -0.5, 2.5])));
        let (obs, act) = (Tensor::randn([16, 5], o), Tensor::rand([16, 3], o) * 1.8 - 0.9);
        let w = awr_weights(&Tensor::randn([16], o), 3.0);
        let awr = tch::no_grad(|| pi.awr_loss(&obs, &act, &w));
        // the reference: Eq. 7 written plainly, log π(a|s) of the tanh-mean Gaussian
        let log_std = pi.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX);
        let z = (&act - pi.mean(&obs)) / log_std.exp();
        let log_prob = (z.square() * -0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(-1, false, Kind::Float);
        let want = -(&w * log_prob).mean(Kind::Float);
        assert!(close(&awr.loss, &want), "{} vs {}", awr.loss, want);
        let mut vars: Vec<&Tensor> = pi.net.variables().into_iter().flat_map(|(w, b)| [w, b]).collect();
        vars.push(&pi.log_std);
        let want_g = Tensor::run_backward(&[&want], &vars, false, false);
        let got: Vec<LayerGrads> = pi.net.variables().iter().map(|(w, b)| LayerGrads { weight: w.zeros_like(), bias: b.zeros_like() }).collect();
        tch::no_grad(|| pi.net.backward(&awr.trace, &awr.d_pre, &got));
        for (k, g) in got.iter().flat_map(|g| [&g.weight, &g.bias]).enumerate() {
            assert!(close(g, &want_g[k]), "parameter {k}: {}", max_diff(g, &want_g[k]));
        }
        assert!(close(&awr.d_log_std, want_g.last().unwrap()), "{} vs {}", awr.d_log_std, want_g.last().unwrap());
        assert_eq!(awr.d_log_std.double_value(&[2]), 0.0);
    }

    #[test]
    fn twin_backward_matches_autograd() {
        let o = (Kind::Float, Device::Cpu);
        let vs = nn::VarStore::new(Device::Cpu);
        let twin = TwinMlp::new(&vs.root(), &[6, 9, 7, 1]);
        let x = Tensor::randn([11, 6], o);
        let g_out = Tensor::randn([2, 11, 1], o);
        let y = twin.forward(&x).view([2, 11, 1]);
        let loss = (&y * &g_out).sum(Kind::Float);
        let vars: Vec<&Tensor> = twin.variables().into_iter().flat_map(|(w, b)| [w, b]).collect();
        let want = Tensor::run_backward(&[&loss], &vars, false, false);
        let got: Vec<LayerGrads> = twin.variables().iter().map(|(w, b)| LayerGrads { weight: w.zeros_like(), bias: b.zeros_like() }).collect();
        let (y2, trace) = tch::no_grad(|| twin.forward_traced(&x));
        assert!(close(&y2, &y), "{}", max_diff(&y2, &y));
        tch::no_grad(|| twin.backward(&trace, &g_out, &got));
        for (k, g) in got.iter().flat_map(|g| [&g.weight, &g.bias]).enumerate() {
            assert!(close(g, &want[k]), "parameter {k}: {}", max_diff(g, &want[k]));
        }
    }
}
