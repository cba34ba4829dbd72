//! Network helpers.
use tch::nn;

/// A ReLU MLP `dims[0] → dims[1] → … → dims[last]` with layers named `l0`, `l1`, … under
/// `p`; no activation after the last layer.
pub fn mlp(p: &nn::Path, dims: &[i64]) -> nn::Sequential {
    let mut s = nn::seq();
    for (i, w) in dims.windows(2).enumerate() {
        s = s.add(nn::linear(p / format!("l{i}"), w[0], w[1], Default::default()));
        if i + 2 < dims.len() {
            s = s.add_fn(|x| x.relu());
        }
    }
    s
}

/// Two ReLU MLPs of the same shape evaluated as one: layer `i` holds both networks' weights
/// as `w{i}` `[2, in, out]` and biases `b{i}` `[2, 1, out]`, so a forward pass is one
/// broadcast matmul for the first layer and one batched matmul per further layer, for both
/// networks at once. Member `k` computes exactly what an [`mlp`] with weights `w{i}[k]ᵀ`,
/// biases `b{i}[k]` computes; initialised like `nn::linear` (uniform ±1/√in).
#[derive(Debug)]
pub struct TwinMlp {
    layers: Vec<(tch::Tensor, tch::Tensor)>,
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

    /// `x [..., in]` → `[2, ...]`: both networks' (scalar) outputs, member first.
    pub fn forward(&self, x: &tch::Tensor) -> tch::Tensor {
        let lead = x.size()[..x.dim() - 1].to_vec();
        let mut h = x.reshape([-1, *x.size().last().expect("at least one dimension")]);
        for (i, (w, b)) in self.layers.iter().enumerate() {
            // [N, in] @ [2, in, out] broadcasts to [2, N, out]; then [2, N, h] @ [2, h, out].
            h = if i == 0 { h.matmul(w) + b } else { b.baddbmm(&h, w, 1.0, 1.0) };
            if i + 1 < self.layers.len() {
                h = h.relu();
            }
        }
        h.reshape([&[2i64][..], &lead[..]].concat())
    }
}

/// The inputs of every layer of one forward pass (layer `i`'s input is layer `i − 1`'s
/// ReLU output), all a hand-written backward pass needs.
pub struct Trace {
    inputs: Vec<tch::Tensor>,
}

/// Where a backward pass writes one layer's gradients: views of an optimiser's flat
/// gradient buffer ([`crate::adam::Adam::grad_view`]), overwritten, never accumulated.
pub struct LayerGrads {
    /// Same shape as the layer's weight.
    pub weight: tch::Tensor,
    /// Same shape as the layer's bias.
    pub bias: tch::Tensor,
}

/// A ReLU MLP like [`mlp`] (same variables, names `l{i}.weight|bias` under its path, same
/// initialisation) that is evaluated and differentiated by hand: no autograd graph, and the
/// gradients go straight into the optimiser's buffer.
pub struct Mlp {
    layers: Vec<nn::Linear>,
}

impl Mlp {
    /// `dims[0] → … → dims[last]` under `p`.
    pub fn new(p: &nn::Path, dims: &[i64]) -> Mlp {
        Mlp { layers: dims.windows(2).enumerate().map(|(i, w)| nn::linear(p / format!("l{i}"), w[0], w[1], Default::default())).collect() }
    }

    /// `(weight, bias)` of every layer, for binding gradient views.
    pub fn variables(&self) -> Vec<(&tch::Tensor, &tch::Tensor)> {
        self.layers.iter().map(|l| (&l.ws, l.bs.as_ref().expect("layers have biases"))).collect()
    }

    /// `x [N, in]` → `[N, out]`.
    pub fn forward(&self, x: &tch::Tensor) -> tch::Tensor {
        self.forward_traced(x).0
    }

    /// The output and the trace [`Mlp::backward`] needs.
    pub fn forward_traced(&self, x: &tch::Tensor) -> (tch::Tensor, Trace) {
        let mut inputs = Vec::with_capacity(self.layers.len());
        let mut h = x.shallow_clone();
        for (i, l) in self.layers.iter().enumerate() {
            let mut y = l.bs.as_ref().expect("layers have biases").addmm(&h, &l.ws.tr());
            if i + 1 < self.layers.len() {
                let _ = y.relu_();
            }
            inputs.push(h);
            h = y;
        }
        (h, Trace { inputs })
    }

    /// Writes the gradients of a loss into `grads` (one per layer) from the trace of the
    /// forward pass and `g = ∂loss/∂output [N, out]`: per layer from the last, the ReLU mask,
    /// `∂W = gᵀ x`, `∂b = Σ_rows g`, `g ← g W` (not for the first layer: inputs need none).
    pub fn backward(&self, trace: &Trace, g: &tch::Tensor, grads: &[LayerGrads]) {
        let mut g = g.shallow_clone();
        for (i, l) in self.layers.iter().enumerate().rev() {
            if i + 1 < self.layers.len() {
                g = trace.inputs[i + 1].threshold_backward(&g, 0.0);
            }
            let x = &trace.inputs[i];
            let _ = g.tr().mm_out(&grads[i].weight, x);
            let _ = g.sum_intlist_out(&grads[i].bias, [0i64].as_slice(), false, tch::Kind::Float);
            if i > 0 {
                g = g.mm(&l.ws);
            }
        }
    }
}

impl TwinMlp {
    /// `(weight, bias)` of every layer, for binding gradient views.
    pub fn variables(&self) -> Vec<(&tch::Tensor, &tch::Tensor)> {
        self.layers.iter().map(|(w, b)| (w, b)).collect()
    }

    /// `x [..., in]` → `[2, N, out]` (N: the product of the leading dimensions) and the
    /// trace [`TwinMlp::backward`] needs.
    pub fn forward_traced(&self, x: &tch::Tensor) -> (tch::Tensor, Trace) {
        let mut inputs = Vec::with_capacity(self.layers.len());
        let mut h = x.reshape([-1, *x.size().last().expect("at least one dimension")]);
        for (i, (w, b)) in self.layers.iter().enumerate() {
            let mut y = if i == 0 { h.matmul(w) + b } else { b.baddbmm(&h, w, 1.0, 1.0) };
            if i + 1 < self.layers.len() {
                let _ = y.relu_();
            }
            inputs.push(h);
            h = y;
        }
        (h, Trace { inputs })
    }

    /// As [`Mlp::backward`], for both members at once: `g [2, N, out]`.
    pub fn backward(&self, trace: &Trace, g: &tch::Tensor, grads: &[LayerGrads]) {
        let mut g = g.shallow_clone();
        for (i, (w, _)) in self.layers.iter().enumerate().rev() {
            if i + 1 < self.layers.len() {
                g = trace.inputs[i + 1].threshold_backward(&g, 0.0);
            }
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
