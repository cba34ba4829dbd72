//! IQL (Kostrikov et al., 2022) as the paper's baseline: the same networks, batches,
//! expectile V, AWR policy and target updates as PVO ([`crate::pvo`]), with the Q functions
//! trained by the TD loss on r̂ instead of the value alignment loss:
//! `L_Q = E[(Q(s, a) − (r̂(s, a) + γ (1 − terminated) V(s′)))²]`, V detached.
use tch::{Kind, Tensor};

/// The TD loss of both members of the twin, summed: `q [2, B]`, `target [B]` (computed
/// without gradient by the caller): `Σ_k mean_b (q_{k,b} − target_b)²` and `∂L/∂q`.
pub fn td_loss(q: &Tensor, target: &Tensor) -> (Tensor, Tensor) {
    let d = q - target;
    let n = target.numel() as f64;
    (d.square().sum(Kind::Float) / n, d * (2.0 / n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pvo::{Pvo, PvoConfig, QLoss, SegmentPairBatch, TransitionBatch};
    use tch::Device;

    #[test]
    fn iql_and_pvo_differ_only_in_the_q_update() {
        tch::set_num_threads(1);
        let o = (Kind::Float, Device::Cpu);
        tch::manual_seed(3);
        let (b, p, l, od, ad) = (8, 2, 4, 3, 2);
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
        let mk = |q_loss| {
            tch::manual_seed(7);
            Pvo::new(od as usize, ad as usize, PvoConfig { q_loss, hidden: vec![16, 16], batch: b as usize, pairs: p as usize, segment_len: l as u32, ..Default::default() }, Device::Cpu).unwrap()
        };
        let (mut pvo, mut iql) = (mk(QLoss::Pvo), mk(QLoss::Iql));
        // The seed alone does not make the two equal: libtorch's generator is global and the
        // other tests of this binary draw from it on their own threads. Copy the weights.
        iql.q_vs.copy(&pvo.q_vs).unwrap();
        iql.q_target_vs.copy(&pvo.q_target_vs).unwrap();
        iql.v_vs.copy(&pvo.v_vs).unwrap();
        iql.pi_vs.copy(&pvo.pi_vs).unwrap();
        let (mp, mi) = (pvo.train_step(&t, &pairs), iql.train_step(&t, &pairs));
        let same = |a: &tch::nn::VarStore, b: &tch::nn::VarStore| {
            let bv = b.variables();
            a.variables().iter().all(|(n, x)| (x - &bv[n]).abs().max().double_value(&[]) == 0.0)
        };
        // V and π see only the (shared, initially equal) target Q and V: identical updates.
        assert!(same(&pvo.v_vs, &iql.v_vs), "V updates differ");
        assert!(same(&pvo.pi_vs, &iql.pi_vs), "policy updates differ");
        assert_eq!(mp.v_loss, mi.v_loss);
        assert_eq!(mp.pi_loss, mi.pi_loss);
        // Q is where they differ.
        assert!(!same(&pvo.q_vs, &iql.q_vs), "Q updates should differ");
        assert_ne!(mp.q_loss, mi.q_loss);
    }
}
