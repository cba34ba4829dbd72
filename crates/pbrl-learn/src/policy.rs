//! The Gaussian policy of the AWR agents (IQL, PVO): a tanh-squashed mean MLP and a
//! state-independent log standard deviation; the deterministic action is the mean. Its AWR
//! loss (paper Eq. 7) returns the gradients a hand-written backward pass needs.
use crate::nets::{Mlp, Trace};
use tch::nn;
use tch::{Kind, Tensor};

/// Bounds of the policy's log standard deviation (CORL's IQL Gaussian policy).
pub const LOG_STD_MIN: f64 = -20.0;
/// See [`LOG_STD_MIN`].
pub const LOG_STD_MAX: f64 = 2.0;

/// Diagonal Gaussian policy with a tanh-squashed mean and a state-independent log std.
pub struct GaussianPolicy {
    /// The mean network (before the tanh).
    pub net: Mlp,
    /// log σ, one per action dimension.
    pub log_std: Tensor,
}

/// Eq. 7's loss and where its gradient goes: into the mean network's output and `log_std`.
pub struct AwrGrads {
    /// `−mean(w · log π(a|s))`.
    pub loss: Tensor,
    /// The mean network's forward pass.
    pub trace: Trace,
    /// `∂L/∂pre`, the mean network's output gradient.
    pub d_pre: Tensor,
    /// `∂L/∂log_std`.
    pub d_log_std: Tensor,
}

impl GaussianPolicy {
    /// The policy's variables under `p`: `mean.l{i}.weight|bias` and `log_std`.
    pub fn new(p: &nn::Path, obs_dim: i64, action_dim: i64, hidden: &[i64]) -> Self {
        let mut dims = vec![obs_dim];
        dims.extend(hidden);
        dims.push(action_dim);
        GaussianPolicy { net: Mlp::new(&(p / "mean"), &dims), log_std: p.zeros("log_std", &[action_dim]) }
    }

    /// Hidden widths of the mean network.
    pub fn hidden(&self) -> Vec<i64> {
        let vars = self.net.variables();
        vars[..vars.len() - 1].iter().map(|(w, _)| w.size()[0]).collect()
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


#[cfg(test)]
mod tests {
    use super::*;
    use crate::agents::expectile_awr::awr_weights;
    use crate::nets::LayerGrads;
    use tch::Device;
    use crate::test_util::*;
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

}
