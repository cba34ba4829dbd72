//! One reward-model step from identical weights and batch equals the numpy reference
//! (tools/reward_reference.py → fixtures/learn/reward_step.json) to 1e-5.
use pbrl_learn::reward::{RewardConfig, RewardEnsemble};
use tch::nn::OptimizerConfig;
use tch::Device;

mod common;
use common::tensor;

#[test]
fn one_step_matches_the_numpy_reference() {
    tch::set_num_threads(1);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/learn/reward_step.json");
    let f: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let dims: Vec<i64> = f["dims"].as_array().unwrap().iter().map(|d| d.as_i64().unwrap()).collect();
    let (b, l) = (f["pairs"].as_i64().unwrap(), f["segment_len"].as_i64().unwrap());
    let cfg = RewardConfig { ensemble: 1, hidden: dims[1..dims.len() - 1].to_vec(), ..Default::default() };
    // obs_dim + action_dim = dims[0]; the batch below is already normalised.
    let ens = RewardEnsemble::new(dims[0] as usize - 1, 1, vec![0.0; dims[0] as usize - 1], vec![1.0; dims[0] as usize - 1], &cfg, Device::Cpu);
    let vars = ens.stores[0].variables();
    tch::no_grad(|| {
        for (name, v) in &vars {
            let mut v = v.shallow_clone();
            v.copy_(&tensor(&f["weights"][name]));
        }
    });
    let x = tensor(&f["x"]).view([b, 2, l, dims[0]]);
    let y = tensor(&f["y"]);
    let mut opt = tch::nn::Adam::default().build(&ens.stores[0], f["lr"].as_f64().unwrap()).unwrap();
    let loss = ens.train_step(0, &mut opt, &x, &y);
    let want = f["loss"].as_f64().unwrap();
    assert!((loss - want).abs() <= 1e-5, "loss {loss} vs reference {want}");
    for (name, v) in &vars {
        let diff = (v - tensor(&f["updated"][name])).abs().max().double_value(&[]);
        assert!(diff <= 1e-5, "{name}: max |Δ| {diff:e}");
    }
}
