//! Adam with its state in plain tensors, so that checkpoints hold it and a resumed run
//! continues exactly (tch's optimizer keeps its moments inside libtorch, out of reach).
//!
//! PyTorch's formula (Kingma & Ba 2015, no weight decay, no amsgrad):
//! `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//! `p ← p − lr · (m / (1−β₁ᵗ)) / (√(v / (1−β₂ᵗ)) + ε)`.
use tch::{nn, Tensor};

/// Adam's hyperparameters (PyTorch defaults) and state for one variable store.
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// Steps taken.
    pub t: i64,
    /// Variables in a fixed (name) order with their first and second moments.
    vars: Vec<(String, Tensor, Tensor, Tensor)>,
}

impl Adam {
    /// Adam over every trainable variable of `vs` (ε = 1e-8, PyTorch's default).
    pub fn new(vs: &nn::VarStore, lr: f64) -> Adam {
        Self::with_eps(vs, lr, 1e-8)
    }

    /// Adam with a given ε.
    pub fn with_eps(vs: &nn::VarStore, lr: f64, eps: f64) -> Adam {
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let vars = named.into_iter().map(|(n, p)| {
            let (m, v) = (p.zeros_like(), p.zeros_like());
            (n, p, m, v)
        }).collect();
        Adam { lr, beta1: 0.9, beta2: 0.999, eps, t: 0, vars }
    }

    /// Clears the gradients.
    pub fn zero_grad(&mut self) {
        for (_, p, _, _) in &mut self.vars {
            p.zero_grad();
        }
    }

    /// One update from the current gradients.
    pub fn step(&mut self) {
        self.t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let bc1 = 1.0 - b1.powi(self.t as i32);
        let bc2 = 1.0 - b2.powi(self.t as i32);
        let (lr, eps) = (self.lr, self.eps);
        tch::no_grad(|| {
            for (_, p, m, v) in &mut self.vars {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                // In place, like libtorch's own Adam: m ← lerp(m, g, 1 − β₁),
                // v ← β₂v + (1 − β₂)g², p ← p − (lr/bc₁) · m / (√(v/bc₂) + ε).
                let _ = m.lerp_(&g, 1.0 - b1);
                let _ = v.g_mul_scalar_(b2);
                let _ = v.addcmul_(&g, &(&g * (1.0 - b2)));
                let mut denom = &*v / bc2;
                let _ = denom.sqrt_();
                let _ = denom.g_add_scalar_(eps);
                let _ = p.addcdiv_(&(&*m * (-lr / bc1)), &denom);
            }
        });
    }

    /// `(name, tensor)` of the moments, for a checkpoint: `{prefix}.m.{name}`, `{prefix}.v.{name}`.
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        self.vars
            .iter()
            .flat_map(|(n, _, m, v)| [(format!("{prefix}.m.{n}"), m.shallow_clone()), (format!("{prefix}.v.{n}"), v.shallow_clone())])
            .collect()
    }

    /// Restores the moments written by [`Adam::state`] and the step count.
    pub fn load_state(&mut self, prefix: &str, t: i64, tensors: &std::collections::HashMap<String, Tensor>) -> Result<(), String> {
        self.t = t;
        tch::no_grad(|| {
            for (n, _, m, v) in &mut self.vars {
                for (kind, dst) in [("m", &mut *m), ("v", &mut *v)] {
                    let key = format!("{prefix}.{kind}.{n}");
                    let src = tensors.get(&key).ok_or_else(|| format!("checkpoint lacks '{key}'"))?;
                    if src.size() != dst.size() {
                        return Err(format!("checkpoint '{key}' has shape {:?}, expected {:?}", src.size(), dst.size()));
                    }
                    dst.copy_(src);
                }
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::OptimizerConfig;

    #[test]
    fn matches_libtorch_adam() {
        tch::manual_seed(1);
        let (a, b) = (nn::VarStore::new(tch::Device::Cpu), nn::VarStore::new(tch::Device::Cpu));
        let la = nn::linear(a.root() / "l", 4, 3, Default::default());
        let mut bvs = b;
        let lb = nn::linear(bvs.root() / "l", 4, 3, Default::default());
        bvs.copy(&a).unwrap();
        let mut ours = Adam::new(&a, 1e-2);
        let mut theirs = nn::Adam::default().build(&bvs, 1e-2).unwrap();
        let x = Tensor::randn([8, 4], (tch::Kind::Float, tch::Device::Cpu));
        use tch::nn::Module;
        for _ in 0..5 {
            let l1 = la.forward(&x).square().mean(tch::Kind::Float);
            ours.zero_grad();
            l1.backward();
            ours.step();
            let l2 = lb.forward(&x).square().mean(tch::Kind::Float);
            theirs.zero_grad();
            l2.backward();
            theirs.step();
        }
        let d = (&la.ws - &lb.ws).abs().max().double_value(&[]);
        assert!(d < 1e-6, "weights differ by {d}");
    }
}
