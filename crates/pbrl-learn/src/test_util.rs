//! Helpers of the unit tests: tensor literals and comparisons, autograd as the reference.
use crate::agent::{SegmentPairBatch, TransitionBatch};
use tch::{Device, Kind, Tensor};

pub(crate) fn t(v: &[f32]) -> Tensor {
    Tensor::from_slice(v)
}

pub(crate) fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

/// `a` equals `b` to `1e-5` relative to `b`'s largest entry (float32 sums of random
/// batches reach tens, where an absolute 1e-5 is a few ulps).
pub(crate) fn close(a: &Tensor, b: &Tensor) -> bool {
    max_diff(a, b) <= 1e-5 * b.abs().max().double_value(&[]).max(1.0)
}

/// ∂f(x)/∂x by libtorch's autograd, the reference the hand-written gradients meet.
pub(crate) fn autograd(x: &Tensor, f: impl Fn(&Tensor) -> Tensor) -> (f64, Tensor) {
    let x = x.detach().set_requires_grad(true);
    let y = f(&x);
    let g = Tensor::run_backward(&[&y], &[&x], false, false).remove(0);
    (y.double_value(&[]), g)
}


/// Random transition and pair batches of the given sizes.
pub(crate) fn batches(b: i64, p: i64, l: i64, od: i64, ad: i64) -> (TransitionBatch, SegmentPairBatch) {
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
