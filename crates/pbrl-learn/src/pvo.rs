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
use crate::nets::{mlp, TwinMlp};
use crate::adam::{Adam, FlatVars};
use tch::nn::{self, Module};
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
}

fn default_adam_eps() -> f64 {
    1e-8
}

impl Default for PvoConfig {
    fn default() -> Self {
        PvoConfig { q_loss: QLoss::Pvo, gamma: 0.99, expectile: 0.7, beta: 10.0, lr: 3e-4, target_tau: 0.005, hidden: vec![256, 256, 256], batch: 256, pairs: 16, segment_len: 25, adam_eps: 1e-8 }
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

/// `L₂^τ(u) = |τ − 1{u < 0}| u²`, averaged (Eq. 5).
pub fn expectile_loss(u: &Tensor, tau: f64) -> Tensor {
    let weight = (u.lt(0.0).to_kind(Kind::Float) * -1.0 + tau).abs();
    (weight * u.square()).mean(Kind::Float)
}

/// Eq. 6 for one Q: `q [P, 2, L]`, `v_next [P, 2, L]` (detached), `not_done`, `r_hat`.
pub fn value_alignment_loss(q: &Tensor, v_next: &Tensor, not_done: &Tensor, r_hat: &Tensor, gamma: f64) -> Tensor {
    let r_qv = (q - v_next * not_done * gamma).sum_dim_intlist(-1, false, Kind::Float); // [P, 2]
    let r_h = r_hat.sum_dim_intlist(-1, false, Kind::Float);
    let d = (r_qv.select(-1, 0) - r_qv.select(-1, 1)) - (r_h.select(-1, 0) - r_h.select(-1, 1));
    d.square().mean(Kind::Float)
}

/// Eq. 7: `−mean(min(exp(β·adv), EXP_ADV_MAX) · log π(a|s))` with `adv` detached.
pub fn awr_loss(adv: &Tensor, log_prob: &Tensor, beta: f64) -> Tensor {
    let w = (adv * beta).exp().clamp_max(EXP_ADV_MAX).detach();
    -(w * log_prob).mean(Kind::Float)
}

/// Diagonal Gaussian policy with a tanh-squashed mean and a state-independent log std.
pub struct GaussianPolicy {
    net: nn::Sequential,
    log_std: Tensor,
}

impl GaussianPolicy {
    /// The policy's variables under `p`: `mean.l{i}.weight|bias` and `log_std`.
    pub fn new(p: &nn::Path, obs_dim: i64, action_dim: i64, hidden: &[i64]) -> Self {
        let mut dims = vec![obs_dim];
        dims.extend(hidden);
        dims.push(action_dim);
        GaussianPolicy { net: mlp(&(p / "mean"), &dims), log_std: p.zeros("log_std", &[action_dim]) }
    }

    /// Deterministic action: the mean.
    pub fn mean(&self, obs: &Tensor) -> Tensor {
        self.net.forward(obs).tanh()
    }

    /// `log π(a|s)`, summed over action dimensions.
    pub fn log_prob(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        let mu = self.mean(obs);
        let log_std = self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX);
        let z = (action - mu) / log_std.exp();
        (z.square() * -0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(-1, false, Kind::Float)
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
    /// π.
    pub pi_vs: nn::VarStore,
    q: TwinMlp,
    q_target: TwinMlp,
    v: nn::Sequential,
    /// The policy.
    pub pi: GaussianPolicy,
    /// Adam of the twin Q.
    pub q_opt: Adam,
    /// Adam of V.
    pub v_opt: Adam,
    /// Adam of π.
    pub pi_opt: Adam,
}

/// Losses and diagnostics of one step.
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
        let v = mlp(&v_vs.root(), &vd);
        let pi_vs = nn::VarStore::new(device);
        let pi = GaussianPolicy::new(&pi_vs.root(), od, ad, &cfg.hidden);
        let q_opt = Adam::with_eps(&q_vs, cfg.lr, cfg.adam_eps);
        let q_target_flat = FlatVars::new(&q_target_vs, false);
        assert_eq!(q_target_flat.layout(), q_opt.params().layout(), "target and online Q have the same variables");
        let v_opt = Adam::with_eps(&v_vs, cfg.lr, cfg.adam_eps);
        let pi_opt = Adam::with_eps(&pi_vs, cfg.lr, cfg.adam_eps);
        Ok(Pvo { cfg, q_vs, q_target_vs, q_target_flat, v_vs, pi_vs, q, q_target, v, pi, q_opt, v_opt, pi_opt })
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
    pub fn train_step(&mut self, t: &TransitionBatch, p: &SegmentPairBatch) -> StepMetrics {
        let cfg = self.cfg.clone();
        // V towards the twin target Q (targets without gradient → loss → step).
        let q_t = self.target_q(&t.obs, &t.action);
        let v = self.value(&t.obs);
        let v_loss = expectile_loss(&(&q_t - &v), cfg.expectile);
        self.v_opt.minimize(&v_loss);

        // The updated V, detached, wherever the Q and π losses need it: on the next states
        // (of the pairs for PVO, of the transitions for IQL) and on the batch's states (the
        // advantage), in one forward pass.
        let next_obs = match cfg.q_loss {
            QLoss::Pvo => p.next_obs.reshape([-1, *p.next_obs.size().last().expect("obs dimension")]),
            QLoss::Iql => t.next_obs.shallow_clone(),
        };
        let n_next = next_obs.size()[0];
        let (v_next, v_new) = tch::no_grad(|| {
            let all = self.value(&Tensor::cat(&[&next_obs, &t.obs], 0));
            (all.narrow(0, 0, n_next), all.narrow(0, n_next, t.obs.size()[0]))
        });

        // Q: PVO's value alignment loss on the unlabelled pairs, or IQL's TD loss on the
        // transitions.
        let q_loss = match cfg.q_loss {
            QLoss::Pvo => {
                let v_next = v_next.view_as(&p.not_done);
                let x = Self::q_in(&p.obs, &p.action);
                let q = self.q.forward(&x);
                value_alignment_loss(&q.get(0), &v_next, &p.not_done, &p.reward_hat, cfg.gamma)
                    + value_alignment_loss(&q.get(1), &v_next, &p.not_done, &p.reward_hat, cfg.gamma)
            }
            QLoss::Iql => {
                let target = tch::no_grad(|| &t.reward_hat + v_next * &t.not_done * cfg.gamma);
                let x = Self::q_in(&t.obs, &t.action);
                let q = self.q.forward(&x);
                crate::iql::td_loss(&q.get(0), &target) + crate::iql::td_loss(&q.get(1), &target)
            }
        };
        self.q_opt.minimize(&q_loss);

        // π by AWR with the advantage of the updated V.
        let adv = tch::no_grad(|| &q_t - v_new);
        let pi_loss = awr_loss(&adv, &self.pi.log_prob(&t.obs, &t.action), cfg.beta);
        self.pi_opt.minimize(&pi_loss);

        self.soft_update();
        let capped = tch::no_grad(|| (&adv * cfg.beta).exp().ge(EXP_ADV_MAX).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]));
        StepMetrics {
            v_loss: v_loss.double_value(&[]),
            q_loss: q_loss.double_value(&[]),
            pi_loss: pi_loss.double_value(&[]),
            q_mean: q_t.mean(Kind::Float).double_value(&[]),
            v_mean: v.mean(Kind::Float).double_value(&[]),
            adv_mean: adv.mean(Kind::Float).double_value(&[]),
            weight_capped: capped,
        }
    }

    /// `Q̄ ← Q̄ + τ (Q − Q̄)` over all target variables at once.
    fn soft_update(&mut self) {
        let tau = self.cfg.target_tau;
        tch::no_grad(|| {
            let _ = self.q_target_flat.flat().shallow_clone().lerp_(self.q_opt.params().flat(), tau);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }

    #[test]
    fn expectile_weights_the_two_sides() {
        // u = [2, -1]: 0.7·4 and 0.3·1, mean 1.55
        let l = expectile_loss(&t(&[2.0, -1.0]), 0.7).double_value(&[]);
        assert!((l - 1.55).abs() < 1e-6, "{l}");
    }

    #[test]
    fn value_alignment_matches_a_hand_computation() {
        // one pair, L = 2; Q = [[1, 2], [0, 1]], V(next) = [[1, 1], [2, 2]], the last step of
        // segment 1 terminated; r̂ = [[0.5, 0.5], [0, 1]], γ = 0.5
        // r_QV(σ0) = (1 − 0.5) + (2 − 0.5) = 2; r_QV(σ1) = (0 − 1) + (1 − 0) = 0
        // r̂(σ0) = 1, r̂(σ1) = 1 → (2 − 0 − 1 + 1)² = 4
        let q = t(&[1.0, 2.0, 0.0, 1.0]).view([1, 2, 2]);
        let v = t(&[1.0, 1.0, 2.0, 2.0]).view([1, 2, 2]);
        let nd = t(&[1.0, 1.0, 1.0, 0.0]).view([1, 2, 2]);
        let r = t(&[0.5, 0.5, 0.0, 1.0]).view([1, 2, 2]);
        let l = value_alignment_loss(&q, &v, &nd, &r, 0.5).double_value(&[]);
        assert!((l - 4.0).abs() < 1e-6, "{l}");
        // blind to a constant shift of r̂ over both segments
        let l2 = value_alignment_loss(&q, &v, &nd, &(&r + 3.0), 0.5).double_value(&[]);
        assert!((l - l2).abs() < 1e-6);
    }

    #[test]
    fn awr_weights_are_capped_and_detached() {
        let adv = t(&[0.0, 1.0]).set_requires_grad(true);
        let logp = t(&[-1.0, -2.0]).set_requires_grad(true);
        // β = 10: weights 1 and min(e^10, 100) = 100 → −(−1·1 + −2·100)/2 = 100.5
        let l = awr_loss(&adv, &logp, 10.0);
        assert!((l.double_value(&[]) - 100.5).abs() < 1e-4);
        l.backward();
        assert!(!adv.grad().defined() || adv.grad().abs().sum(Kind::Float).double_value(&[]) == 0.0, "no gradient into the advantage");
        assert!((logp.grad().double_value(&[1]) + 50.0).abs() < 1e-4);
    }
}
