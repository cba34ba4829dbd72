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
