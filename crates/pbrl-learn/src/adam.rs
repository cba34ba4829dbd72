//! Adam with its state in plain tensors, so that checkpoints hold it and a resumed run
//! continues exactly (tch's optimizer keeps its moments inside libtorch, out of reach).
//!
//! PyTorch's formula (Kingma & Ba 2015, no weight decay, no amsgrad):
//! `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//! `p ← p − lr · (m / (1−β₁ᵗ)) / (√(v / (1−β₂ᵗ)) + ε)`.
use tch::{nn, Tensor};

/// Variables of a store moved into one flat buffer: each variable becomes a view of it
/// (every handle of the variable, the store's and the modules', reads the view), so that an
/// update of all of them is one element-wise operation over the buffer.
pub struct FlatVars {
    /// Variables in name order with their offsets into `flat`.
    vars: Vec<(String, Tensor, i64)>,
    /// All of them, flat.
    flat: Tensor,
}

impl FlatVars {
    /// The variables of `vs` (only the trainable ones with `trainable_only`), sorted by name.
    pub fn new(vs: &nn::VarStore, trainable_only: bool) -> FlatVars {
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| !trainable_only || t.requires_grad()).collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let total: i64 = named.iter().map(|(_, p)| p.numel() as i64).sum();
        let opts = named.first().map(|(_, p)| (p.kind(), p.device())).unwrap_or((tch::Kind::Float, vs.device()));
        let flat = Tensor::zeros([total], opts);
        let mut vars = Vec::with_capacity(named.len());
        let mut off = 0i64;
        tch::no_grad(|| {
            for (n, mut p) in named {
                let k = p.numel() as i64;
                let view = flat.narrow(0, off, k).view(p.size().as_slice());
                view.shallow_clone().copy_(&p);
                p.set_data(&view);
                vars.push((n, p, off));
                off += k;
            }
        });
        FlatVars { vars, flat }
    }

    /// The flat buffer (a handle to the same storage).
    pub fn flat(&self) -> &Tensor {
        &self.flat
    }

    /// `(name, size)` of the variables in buffer order.
    pub fn layout(&self) -> Vec<(&str, Vec<i64>)> {
        self.vars.iter().map(|(n, p, _)| (n.as_str(), p.size())).collect()
    }
}

/// Adam's hyperparameters (PyTorch defaults) and state for one variable store.
///
/// The store's trainable variables live in one [`FlatVars`] buffer and the moments in two
/// more of the same length, so that a step is a handful of element-wise operations over all
/// parameters at once instead of several per tensor.
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// Steps taken.
    pub t: i64,
    params: FlatVars,
    m: Tensor,
    v: Tensor,
    /// Gradients in the parameters' layout, written by hand-differentiated networks
    /// through [`Adam::grad_view`] and consumed by [`Adam::step_from_grad_views`].
    grad: Tensor,
}

impl Adam {
    /// Adam over every trainable variable of `vs` (ε = 1e-8, PyTorch's default).
    pub fn new(vs: &nn::VarStore, lr: f64) -> Adam {
        Self::with_eps(vs, lr, 1e-8)
    }

    /// Adam with a given ε.
    pub fn with_eps(vs: &nn::VarStore, lr: f64, eps: f64) -> Adam {
        let params = FlatVars::new(vs, true);
        let (m, v, grad) = (params.flat.zeros_like(), params.flat.zeros_like(), params.flat.zeros_like());
        Adam { lr, beta1: 0.9, beta2: 0.999, eps, t: 0, params, m, v, grad }
    }

    /// The parameters (the optimised variables, flat).
    pub fn params(&self) -> &FlatVars {
        &self.params
    }

    /// The view of the gradient buffer that holds `var`'s gradient (`var` is one of the
    /// optimised variables, or a handle to one). A backward pass must overwrite every view
    /// before [`Adam::step_from_grad_views`].
    pub fn grad_view(&self, var: &Tensor) -> Tensor {
        let (_, p, off) = self.params.vars.iter().find(|(_, p, _)| p.data_ptr() == var.data_ptr()).expect("a variable of this optimiser");
        self.grad.narrow(0, *off, p.numel() as i64).view(p.size().as_slice())
    }

    /// One update from the gradients written into the [`Adam::grad_view`]s.
    pub fn step_from_grad_views(&mut self) {
        let g = &self.grad;
        self.t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let bc1 = 1.0 - b1.powi(self.t as i32);
        let bc2 = 1.0 - b2.powi(self.t as i32);
        let (lr, eps) = (self.lr, self.eps);
        tch::no_grad(|| {
            // In place, like libtorch's own Adam: m ← lerp(m, g, 1 − β₁),
            // v ← β₂v + (1 − β₂)g², p ← p − (lr/bc₁) · m / (√(v/bc₂) + ε).
            let _ = self.m.lerp_(g, 1.0 - b1);
            let _ = self.v.g_mul_scalar_(b2);
            let _ = self.v.addcmul_(g, &(g * (1.0 - b2)));
            let mut denom = &self.v / bc2;
            let _ = denom.sqrt_();
            let _ = denom.g_add_scalar_(eps);
            let _ = self.params.flat.addcdiv_(&(&self.m * (-lr / bc1)), &denom);
        });
    }

    fn moment_view(&self, moment: &Tensor, p: &Tensor, off: i64) -> Tensor {
        moment.narrow(0, off, p.numel() as i64).view(p.size().as_slice())
    }

    /// `(name, tensor)` of the moments, for a checkpoint: `{prefix}.m.{name}`, `{prefix}.v.{name}`.
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        self.params
            .vars
            .iter()
            .flat_map(|(n, p, off)| [(format!("{prefix}.m.{n}"), self.moment_view(&self.m, p, *off)), (format!("{prefix}.v.{n}"), self.moment_view(&self.v, p, *off))])
            .collect()
    }

    /// Restores the moments written by [`Adam::state`] and the step count.
    pub fn load_state(&mut self, prefix: &str, t: i64, tensors: &std::collections::HashMap<String, Tensor>) -> Result<(), String> {
        self.t = t;
        tch::no_grad(|| {
            for (n, p, off) in &self.params.vars {
                for (kind, moment) in [("m", &self.m), ("v", &self.v)] {
                    let mut dst = self.moment_view(moment, p, *off);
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
            // ours: autograd's gradients written into the gradient views, then one step
            let l1 = la.forward(&x).square().mean(tch::Kind::Float);
            let vars = [&la.ws, la.bs.as_ref().unwrap()];
            for (v, g) in vars.iter().zip(Tensor::run_backward(&[&l1], &vars, false, false)) {
                tch::no_grad(|| ours.grad_view(v).copy_(&g));
            }
            ours.step_from_grad_views();
            let l2 = lb.forward(&x).square().mean(tch::Kind::Float);
            theirs.zero_grad();
            l2.backward();
            theirs.step();
        }
        let d = (&la.ws - &lb.ws).abs().max().double_value(&[]);
        assert!(d < 1e-6, "weights differ by {d}");
    }
}
