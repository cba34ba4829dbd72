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
