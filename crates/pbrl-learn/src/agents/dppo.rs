//! DPPO: Direct Preference-based Policy Optimization without reward modeling (An et al.,
//! NeurIPS 2023), as the authors' code trains the policy (`docs/agents/dppo.md` §1b, §5).
//!
//! A preference predictor (`pbrl train reward --model dppo`: a transformer that scores a
//! segment) has scored, before training, the window of L steps ending at every step; the run
//! loop hands those scores to this agent as each segment's last `reward_hat` (any monotone
//! scaling of them leaves the ranking alone). There is no critic. Each step, on W windows of
//! L dataset steps:
//!
//! * the policy's actions `â = π(s)` on every step of every window (a deterministic tanh MLP:
//!   the exported policy's mean);
//! * each window's distance `D = mean_l ‖(â_l − a_l) / 2‖₂` (2: the action range);
//! * the windows ranked by score, best first, `x_k = D_{p_k} / τ` (τ = 0.1);
//! * for every pair k < l (k ranked above l): `log σ(λ x_l − x_k)` — the policy is pulled
//!   towards the better window's actions and, weighted by the conservatism λ (1.0), pushed
//!   from the worse one's; the loss is minus their mean;
//! * Adam (3e-4, constant).
//!
//! Choices of ours: the windows are the run loop's uniform segments of L steps inside an
//! episode (the authors' also include the partial windows at an episode's start); the mean is
//! over all pairs k < l (the authors' leaves out the float32 terms that are exactly 0);
//! ‖·‖₂ has its gradient taken at max(‖·‖², 1e-12) (the authors zero it where a component is
//! exactly 0); the policy MLP starts as pbrl's others do (the authors': orthogonal, gain √2).
use crate::adam::Adam;
use crate::agent::{Agent, BatchShape, LabelledPairBatch, SegmentPairBatch, TransitionBatch};
use crate::policy::GaussianPolicy;
use tch::{nn, Device, Kind, Tensor};

/// Hyperparameters (the authors' defaults).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct DppoConfig {
    /// Conservatism λ: the weight on the distance to the less preferred window.
    pub lambda: f64,
    /// Distance temperature τ.
    pub dist_temperature: f64,
    /// Adam learning rate.
    pub lr: f64,
    /// Hidden widths of π.
    pub hidden: Vec<i64>,
    /// Windows per batch (the run loop draws them as W/2 pairs).
    pub windows: usize,
    /// Steps per window.
    pub segment_len: u32,
    /// Adam's ε (PyTorch's default 1e-8, the authors' optax default too).
    #[serde(default = "default_eps")]
    pub adam_eps: f64,
}

fn default_eps() -> f64 {
    1e-8
}

impl Default for DppoConfig {
    fn default() -> Self {
        DppoConfig { lambda: 1.0, dist_temperature: 0.1, lr: 3e-4, hidden: vec![256, 256], windows: 256, segment_len: 25, adam_eps: 1e-8 }
    }
}

/// What one DPPO step logs.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DppoMetrics {
    /// The ranking loss.
    pub pi_loss: f64,
    /// Mean distance D of the batch's windows.
    pub distance_mean: f64,
    /// Mean distance of the better-scored half of the windows.
    pub distance_top_half: f64,
    /// Mean distance of the worse-scored half.
    pub distance_bottom_half: f64,
}

/// DPPO's policy loss (`docs/agents/dppo.md` §5, steps 2–6) of the policy's actions
/// `a_hat [N, L, a]` against the windows' actions `a [N, L, a]` and scores `score [N]`:
/// `−mean_{k<l} log σ(λ x_l − x_k)`, `x = D/τ` in order of decreasing score. Also the
/// distances `D [N]`, in the windows' own order.
pub fn dppo_policy_loss(a_hat: &Tensor, a: &Tensor, score: &Tensor, lambda: f64, tau: f64) -> (Tensor, Tensor) {
    let d = ((a_hat - a) / 2.0).square().sum_dim_intlist(-1, false, Kind::Float).clamp_min(1e-12).sqrt(); // [N, L]
    let dist = d.mean_dim(-1, false, Kind::Float); // [N]
    let order = score.argsort_stable(true, 0, true);
    let x = dist.index_select(0, &order) / tau;
    let n = x.size()[0];
    // logit of pair (k, l): λ x_l − x_k; log σ(z) = −softplus(−z)
    let z = x.unsqueeze(0) * lambda - x.unsqueeze(1); // [k, l]
    let upper = Tensor::ones([n, n], (Kind::Float, x.device())).triu(1);
    let log_p = -(-z).softplus();
    let loss = -(log_p * &upper).sum(Kind::Float) / upper.sum(Kind::Float).clamp_min(1.0);
    (loss, dist)
}

/// A DPPO agent.
pub struct Dppo {
    /// Configuration.
    pub cfg: DppoConfig,
    /// π's variables.
    pub pi_vs: nn::VarStore,
    /// π (its mean is the policy; its log std is unused and stays 0).
    pub pi: GaussianPolicy,
    /// π's optimiser.
    pub opt: Adam,
}

impl Dppo {
    /// A fresh policy (seeded through `tch::manual_seed` by the caller).
    pub fn new(obs_dim: usize, action_dim: usize, cfg: DppoConfig, device: Device) -> tch::Result<Self> {
        let pi_vs = nn::VarStore::new(device);
        let pi = GaussianPolicy::new(&pi_vs.root(), obs_dim as i64, action_dim as i64, &cfg.hidden);
        let opt = Adam::with_eps(&pi_vs, cfg.lr, cfg.adam_eps);
        Ok(Dppo { cfg, pi_vs, pi, opt })
    }

    /// One step on windows `obs [N, L, d]` (normalised), `action [N, L, a]`, `score [N]`.
    pub fn step(&mut self, obs: &Tensor, action: &Tensor, score: &Tensor) -> DppoMetrics {
        for (_, v) in self.pi_vs.variables() {
            let mut g = v.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
        let a_hat = self.pi.mean(obs);
        let (loss, dist) = dppo_policy_loss(&a_hat, action, score, self.cfg.lambda, self.cfg.dist_temperature);
        loss.backward();
        tch::no_grad(|| {
            for v in self.pi_vs.trainable_variables() {
                let g = v.grad();
                let mut view = self.opt.grad_view(&v);
                if g.defined() {
                    view.copy_(&g);
                } else {
                    let _ = view.zero_();
                }
            }
        });
        self.opt.step_from_grad_views();
        let n = dist.size()[0];
        let ranked = tch::no_grad(|| dist.index_select(0, &score.argsort_stable(true, 0, true)));
        let half = (n / 2).max(1);
        DppoMetrics {
            pi_loss: loss.double_value(&[]),
            distance_mean: dist.mean(Kind::Float).double_value(&[]),
            distance_top_half: ranked.narrow(0, 0, half).mean(Kind::Float).double_value(&[]),
            distance_bottom_half: ranked.narrow(0, n - half, half).mean(Kind::Float).double_value(&[]),
        }
    }
}

impl Agent for Dppo {
    type Metrics = DppoMetrics;

    fn algorithm(&self) -> &'static str {
        "dppo"
    }

    fn config(&self) -> serde_json::Value {
        serde_json::to_value(&self.cfg).expect("config serialises")
    }

    fn batch_shape(&self) -> BatchShape {
        // the windows are segment pairs' segments; one transition is drawn and left unused
        BatchShape { transitions: 1, pairs: self.cfg.windows.div_ceil(2), segment_len: self.cfg.segment_len, labelled_pairs: 0, labelled_len: 0 }
    }

    fn train_step(&mut self, _t: &TransitionBatch, pairs: &SegmentPairBatch, _labelled: &LabelledPairBatch) -> DppoMetrics {
        let s = pairs.obs.size(); // [P, 2, L, d]
        let (n, l) = (s[0] * 2, s[2]);
        let obs = pairs.obs.reshape([n, l, s[3]]);
        let action = pairs.action.reshape([n, l, -1]);
        let score = pairs.reward_hat.reshape([n, l]).select(1, l - 1); // the window's score, at its last step
        self.step(&obs, &action, &score)
    }

    fn progress(m: &DppoMetrics) -> String {
        format!("loss {:.4} D {:.3} (top {:.3}, bottom {:.3})", m.pi_loss, m.distance_mean, m.distance_top_half, m.distance_bottom_half)
    }

    fn stores(&self) -> Vec<(&'static str, &nn::VarStore)> {
        vec![("pi", &self.pi_vs)]
    }

    fn optimizers(&self) -> Vec<(&'static str, &Adam)> {
        vec![("pi_opt", &self.opt)]
    }

    fn optimizers_mut(&mut self) -> Vec<(&'static str, &mut Adam)> {
        vec![("pi_opt", &mut self.opt)]
    }

    fn policy(&self) -> (&GaussianPolicy, &nn::VarStore) {
        (&self.pi, &self.pi_vs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loss_is_the_papers_sum_written_out() {
        let o = (Kind::Double, Device::Cpu);
        tch::manual_seed(5);
        let (n, l, a) = (4, 3, 2);
        let a_hat = Tensor::rand([n, l, a], o) * 2.0 - 1.0;
        let act = Tensor::rand([n, l, a], o) * 2.0 - 1.0;
        let score = Tensor::from_slice(&[0.3f64, -1.0, 2.0, 0.5]);
        let (lambda, tau) = (0.7, 0.1);
        let (loss, dist) = dppo_policy_loss(&a_hat, &act, &score, lambda, tau);
        // by hand in f64 (the loss sums in float32): D_b, the order by score (2, 3, 0, 1), every k < l
        let dv: Vec<f64> = (0..n)
            .map(|b| {
                (0..l).map(|t| (0..a).map(|j| ((a_hat.double_value(&[b, t, j]) - act.double_value(&[b, t, j])) / 2.0).powi(2)).sum::<f64>().sqrt()).sum::<f64>() / l as f64
            })
            .collect();
        for b in 0..n {
            assert!((dist.double_value(&[b]) - dv[b as usize]).abs() < 1e-6);
        }
        let order = [2usize, 3, 0, 1];
        let x: Vec<f64> = order.iter().map(|&i| dv[i] / tau).collect();
        let mut sum = 0.0;
        let mut count = 0.0;
        for k in 0..4 {
            for m in k + 1..4 {
                let p = (-x[k]).exp() / ((-x[k]).exp() + (-lambda * x[m]).exp());
                sum += p.ln();
                count += 1.0;
            }
        }
        assert!((loss.double_value(&[]) + sum / count).abs() < 1e-6, "{} vs {}", loss.double_value(&[]), -sum / count);
    }
}
