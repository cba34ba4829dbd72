//! One PVO gradient step from identical weights and batch equals the numpy reference
//! (tools/pvo_reference.py → fixtures/learn/pvo_step.json): losses and every updated
//! weight of Q, target Q, V and π to 1e-5.
use pbrl_learn::agent::{SegmentPairBatch, TransitionBatch};
use pbrl_learn::agents::pvo::{Pvo, PvoConfig};
use tch::{Device, Tensor};

mod common;
use common::tensor;

/// The reference's two Q networks (`q1.l{i}.weight` `[out, in]`, `q1.l{i}.bias`, `q2.…`)
/// in the twin layout of `TwinMlp` (`w{i}` `[2, in, out]`, `b{i}` `[2, 1, out]`).
fn twin(values: &serde_json::Value) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    for i in 0.. {
        let key = |k: usize, what: &str| format!("q{k}.l{i}.{what}");
        if values.get(key(1, "weight")).is_none() {
            break;
        }
        let w = |k| tensor(&values[key(k, "weight")]).tr();
        let b = |k| tensor(&values[key(k, "bias")]).unsqueeze(0);
        for (name, t) in [(format!("w{i}"), Tensor::stack(&[w(1), w(2)], 0)), (format!("b{i}"), Tensor::stack(&[b(1), b(2)], 0))] {
            let shape = t.size();
            let flat: Vec<f32> = Vec::try_from(t.contiguous().view([-1])).unwrap();
            let nested = |flat: &[f32]| -> serde_json::Value {
                // [2, r, c] as nested arrays
                let (r, c) = (shape[1] as usize, shape[2] as usize);
                (0..2).map(|k| (0..r).map(|j| flat[(k * r + j) * c..(k * r + j + 1) * c].to_vec()).collect::<Vec<_>>()).collect::<Vec<_>>().into()
            };
            out.insert(name, nested(&flat));
        }
    }
    out.into()
}

fn set(vs: &tch::nn::VarStore, values: &serde_json::Value) {
    tch::no_grad(|| {
        for (name, v) in vs.variables() {
            let mut v = v.shallow_clone();
            v.copy_(&tensor(&values[&name]));
        }
    });
}

fn check(vs: &tch::nn::VarStore, values: &serde_json::Value, what: &str) {
    for (name, v) in vs.variables() {
        let d = (&v - tensor(&values[&name])).abs().max().double_value(&[]);
        assert!(d <= 1e-5, "{what} {name}: max |Δ| {d:e}");
    }
}

#[test]
fn one_step_matches_the_numpy_reference() {
    tch::set_num_threads(1);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/learn/pvo_step.json");
    let f: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let g = |k: &str| f[k].as_f64().unwrap();
    let n = |k: &str| f[k].as_i64().unwrap();
    let (od, ad, b, p, l) = (n("obs_dim"), n("action_dim"), n("batch"), n("pairs"), n("segment_len"));
    let hidden: Vec<i64> = f["hidden"].as_array().unwrap().iter().map(|x| x.as_i64().unwrap()).collect();
    let cfg = PvoConfig { gamma: g("gamma"), expectile: g("expectile"), beta: g("beta"), lr: g("lr"), target_tau: g("target_tau"), hidden, batch: b as usize, pairs: p as usize, segment_len: l as u32, adam_eps: g("adam_eps"), ..Default::default() };
    let mut agent = Pvo::new(od as usize, ad as usize, cfg, Device::Cpu).unwrap();
    set(&agent.nets.q_vs, &twin(&f["init"]["q"]));
    set(&agent.nets.q_target_vs, &twin(&f["init"]["q"]));
    set(&agent.nets.v_vs, &f["init"]["v"]);
    set(&agent.nets.pi_vs, &f["init"]["pi"]);
    let t = TransitionBatch { obs: tensor(&f["batch_obs"]).view([b, od]), action: tensor(&f["batch_action"]).view([b, ad]), next_obs: Tensor::zeros([b, od], (tch::Kind::Float, Device::Cpu)), reward_hat: Tensor::zeros([b], (tch::Kind::Float, Device::Cpu)), not_done: Tensor::ones([b], (tch::Kind::Float, Device::Cpu)) };
    let pairs = SegmentPairBatch {
        obs: tensor(&f["pair_obs"]).view([p, 2, l, od]),
        action: tensor(&f["pair_action"]).view([p, 2, l, ad]),
        next_obs: tensor(&f["pair_next_obs"]).view([p, 2, l, od]),
        not_done: tensor(&f["pair_not_done"]).view([p, 2, l]),
        reward_hat: tensor(&f["pair_reward_hat"]).view([p, 2, l]),
    };
    let m = agent.step(&t, &pairs);
    for (got, key) in [(m.v_loss, "v"), (m.q_loss, "q"), (m.pi_loss, "pi")] {
        let want = f["losses"][key].as_f64().unwrap();
        assert!((got - want).abs() <= 1e-5 * want.abs().max(1.0), "{key} loss {got} vs {want}");
    }
    check(&agent.nets.q_vs, &twin(&f["after"]["q"]), "Q");
    check(&agent.nets.q_target_vs, &twin(&f["after"]["q_target"]), "target Q");
    check(&agent.nets.v_vs, &f["after"]["v"], "V");
    check(&agent.nets.pi_vs, &f["after"]["pi"], "pi");
}
