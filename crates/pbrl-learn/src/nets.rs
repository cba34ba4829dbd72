//! The ReLU MLPs of every network: a plain one ([`Mlp`]: the reward model, V, π) and the
//! twin Q ([`TwinMlp`]: both members in one set of tensors). Both run under autograd (the
//! reward model trains that way) and also differentiate themselves by hand from a
//! [`Trace`] of their forward pass (the PVO / IQL step), writing parameter gradients
//! straight into an optimiser's buffer.
use tch::{nn, Tensor};

/// The inputs of every layer of one forward pass (layer `i`'s input is layer `i − 1`'s
/// ReLU output), all a hand-written backward pass needs.
pub struct Trace {
    inputs: Vec<Tensor>,
}

impl Trace {
    /// Runs `layers` affine maps from `x`, ReLU (in place) between them, keeping each input:
    /// `affine(i, h)` is layer `i` applied to `h`.
    fn record(x: Tensor, layers: usize, affine: impl Fn(usize, &Tensor) -> Tensor) -> (Tensor, Trace) {
        let mut inputs = Vec::with_capacity(layers);
        let mut h = x;
        for i in 0..layers {
            let mut y = affine(i, &h);
            if i + 1 < layers {
                let _ = y.relu_();
            }
            inputs.push(h);
            h = y;
        }
        (h, Trace { inputs })
    }

    /// `g = ∂loss/∂(layer i's output)` → `∂loss/∂(its pre-activation)`: the ReLU mask of
    /// every layer but the last (`layers` of them in all).
    fn relu_backward(&self, i: usize, layers: usize, g: Tensor) -> Tensor {
        if i + 1 < layers {
            self.inputs[i + 1].threshold_backward(&g, 0.0)
        } else {
            g
        }
    }
}

/// `[..., d]` → `[N, d]`.
fn rows(x: &Tensor) -> Tensor {
    x.reshape([-1, *x.size().last().expect("at least one dimension")])
}

/// Where a backward pass writes one layer's gradients: views of an optimiser's flat
/// gradient buffer ([`crate::adam::Adam::grad_view`]), overwritten, never accumulated.
pub struct LayerGrads {
    /// Same shape as the layer's weight.
    pub weight: Tensor,
    /// Same shape as the layer's bias.
    pub bias: Tensor,
}

impl LayerGrads {
    /// The gradient views of `opt`'s flat buffer for every `(weight, bias)` of a network, in
    /// layer order: where a hand-written backward pass writes.
    pub fn bind(opt: &crate::adam::Adam, vars: Vec<(&Tensor, &Tensor)>) -> Vec<LayerGrads> {
        vars.into_iter().map(|(w, b)| LayerGrads { weight: opt.grad_view(w), bias: opt.grad_view(b) }).collect()
    }
}

/// A twin critic `dims` and its target, a frozen copy (created in this order, so that a
/// seeded run draws the same initial weights as before).
pub fn twin_with_target(device: tch::Device, dims: &[i64]) -> tch::Result<(nn::VarStore, TwinMlp, nn::VarStore, TwinMlp)> {
    let vs = nn::VarStore::new(device);
    let twin = TwinMlp::new(&vs.root(), dims);
    let mut target_vs = nn::VarStore::new(device);
    let target = TwinMlp::new(&target_vs.root(), dims);
    target_vs.copy(&vs)?;
    target_vs.freeze();
    Ok((vs, twin, target_vs, target))
}

/// A ReLU MLP `dims[0] → … → dims[last]`, layers `nn::linear` named `l{i}.weight|bias`
/// under its path (uniform ±1/√in initialisation), no activation after the last layer.
pub struct Mlp {
    layers: Vec<nn::Linear>,
}

impl Mlp {
    /// `dims[0] → … → dims[last]` under `p`.
    pub fn new(p: &nn::Path, dims: &[i64]) -> Mlp {
        Mlp { layers: dims.windows(2).enumerate().map(|(i, w)| nn::linear(p / format!("l{i}"), w[0], w[1], Default::default())).collect() }
    }

    /// `(weight, bias)` of every layer, for binding gradient views.
    pub fn variables(&self) -> Vec<(&Tensor, &Tensor)> {
        self.layers.iter().map(|l| (&l.ws, l.bs.as_ref().expect("layers have biases"))).collect()
    }

    /// `x [..., in]` → `[..., out]`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut lead = x.size();
        let (y, _) = self.forward_traced(&rows(x));
        *lead.last_mut().expect("at least one dimension") = *y.size().last().expect("2-D");
        y.reshape(lead.as_slice())
    }

    /// `x [N, in]` → `[N, out]` and the trace [`Mlp::backward`] needs.
    pub fn forward_traced(&self, x: &Tensor) -> (Tensor, Trace) {
        Trace::record(x.shallow_clone(), self.layers.len(), |i, h| {
            let l = &self.layers[i];
            l.bs.as_ref().expect("layers have biases").addmm(h, &l.ws.tr())
        })
    }

    /// Writes the gradients of a loss into `grads` (one per layer) from the trace of the
    /// forward pass and `g = ∂loss/∂output [N, out]`: per layer from the last, the ReLU mask,
    /// `∂W = gᵀ x`, `∂b = Σ_rows g`, `g ← g W` (not for the first layer: inputs need none).
    pub fn backward(&self, trace: &Trace, g: &Tensor, grads: &[LayerGrads]) {
        let n = self.layers.len();
        let mut g = g.shallow_clone();
        for (i, l) in self.layers.iter().enumerate().rev() {
            g = trace.relu_backward(i, n, g);
            let _ = g.tr().mm_out(&grads[i].weight, &trace.inputs[i]);
            let _ = g.sum_intlist_out(&grads[i].bias, [0i64].as_slice(), false, tch::Kind::Float);
            if i > 0 {
                g = g.mm(&l.ws);
            }
        }
    }
}

/// Two ReLU MLPs of the same shape evaluated as one: layer `i` holds both networks' weights
/// as `w{i}` `[2, in, out]` and biases `b{i}` `[2, 1, out]`, so a forward pass is one
/// broadcast matmul for the first layer and one batched matmul per further layer, for both
/// networks at once. Member `k` computes exactly what an [`Mlp`] with weights `w{i}[k]ᵀ`,
/// biases `b{i}[k]` computes; initialised like `nn::linear` (uniform ±1/√in).
#[derive(Debug)]
pub struct TwinMlp {
    layers: Vec<(Tensor, Tensor)>,
}

impl TwinMlp {
    /// The twin `dims[0] → … → dims[last]` under `p`.
    pub fn new(p: &nn::Path, dims: &[i64]) -> TwinMlp {
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                let bound = 1.0 / (w[0] as f64).sqrt();
                let init = nn::Init::Uniform { lo: -bound, up: bound };
                (p.var(&format!("w{i}"), &[2, w[0], w[1]], init), p.var(&format!("b{i}"), &[2, 1, w[1]], init))
            })
            .collect();
        TwinMlp { layers }
    }

    /// `(weight, bias)` of every layer, for binding gradient views.
    pub fn variables(&self) -> Vec<(&Tensor, &Tensor)> {
        self.layers.iter().map(|(w, b)| (w, b)).collect()
    }

    /// `x [..., in]` → `[2, ...]`: both networks' (scalar) outputs, member first.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let lead = x.size()[..x.dim() - 1].to_vec();
        self.forward_traced(x).0.reshape([&[2i64][..], &lead[..]].concat())
    }

    /// `x [..., in]` → `[2, N, out]` (N: the product of the leading dimensions) and the
    /// trace [`TwinMlp::backward`] needs.
    pub fn forward_traced(&self, x: &Tensor) -> (Tensor, Trace) {
        Trace::record(rows(x), self.layers.len(), |i, h| {
            let (w, b) = &self.layers[i];
            // [N, in] @ [2, in, out] broadcasts to [2, N, out]; then [2, N, h] @ [2, h, out].
            if i == 0 { h.matmul(w) + b } else { b.baddbmm(h, w, 1.0, 1.0) }
        })
    }

    /// `∂loss/∂x [N, in]` from the trace and `g = ∂loss/∂output [2, N, out]` (both
    /// members' contributions summed), without any parameter gradient: how an actor's loss
    /// reaches the action through a critic (TD3+BC).
    pub fn input_grad(&self, trace: &Trace, g: &Tensor) -> Tensor {
        let n = self.layers.len();
        let mut g = g.shallow_clone();
        for (i, (w, _)) in self.layers.iter().enumerate().rev() {
            g = trace.relu_backward(i, n, g);
            g = g.bmm(&w.transpose(1, 2));
        }
        g.sum_dim_intlist(0, false, tch::Kind::Float)
    }

    /// As [`Mlp::backward`], for both members at once: `g [2, N, out]`.
    pub fn backward(&self, trace: &Trace, g: &Tensor, grads: &[LayerGrads]) {
        let n = self.layers.len();
        let mut g = g.shallow_clone();
        for (i, (w, _)) in self.layers.iter().enumerate().rev() {
            g = trace.relu_backward(i, n, g);
            if i == 0 {
                // The input [N, in] is shared by both members.
                let xt = trace.inputs[0].tr();
                for k in 0..2 {
                    let _ = xt.mm_out(&grads[0].weight.get(k), &g.get(k));
                }
            } else {
                let _ = trace.inputs[i].transpose(1, 2).bmm_out(&grads[i].weight, &g);
            }
            let _ = g.sum_intlist_out(&grads[i].bias, [1i64].as_slice(), true, tch::Kind::Float);
            if i > 0 {
                g = g.bmm(&w.transpose(1, 2));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};
    use crate::test_util::*;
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

    #[test]
    fn twin_input_gradient_matches_autograd() {
        let o = (Kind::Float, Device::Cpu);
        let vs = nn::VarStore::new(Device::Cpu);
        let twin = TwinMlp::new(&vs.root(), &[5, 8, 6, 1]);
        let x = Tensor::randn([9, 5], o);
        // only member 0 carries a gradient, as in TD3+BC's actor loss on Q₁
        let g_out = Tensor::cat(&[Tensor::randn([1, 9, 1], o), Tensor::zeros([1, 9, 1], o)], 0);
        let (_, want) = autograd(&x, |x| (twin.forward(x).view([2, 9, 1]) * &g_out).sum(Kind::Float));
        let (_, trace) = tch::no_grad(|| twin.forward_traced(&x));
        let got = tch::no_grad(|| twin.input_grad(&trace, &g_out));
        assert!(close(&got, &want), "{}", max_diff(&got, &want));
    }
}
