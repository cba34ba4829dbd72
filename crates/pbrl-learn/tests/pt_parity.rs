//! One Preference Transformer step from identical weights and batch equals the numpy
//! reference written from the spec (tools/pt_reference.py → fixtures/learn/pt_step.json):
//! segment scores and loss to 1e-5, every gradient to 1e-4 of the finite differences, the
//! AdamW update, and the windowed relabelling of an episode.
use pbrl_learn::preference_transformer::{self as pt, PreferenceTransformer, PtConfig, Segments};
use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor};

mod common;
use common::tensor;

#[test]
fn one_step_matches_the_numpy_reference() {
    tch::set_num_threads(1);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/learn/pt_step.json");
    let f: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let c = &f["config"];
    let cfg = PtConfig {
        embd: c["embd"].as_i64().unwrap(),
        heads: c["heads"].as_i64().unwrap(),
        pref_dim: c["pref_dim"].as_i64().unwrap(),
        layers: 1,
        max_timestep: c["max_timestep"].as_i64().unwrap(),
        window: c["window"].as_u64().unwrap() as usize,
        lr: c["lr"].as_f64().unwrap(),
        weight_decay: c["weight_decay"].as_f64().unwrap(),
        dropout: 0.0,
        ..PtConfig::default()
    };
    let (ds, da) = (f["dims"]["obs"].as_u64().unwrap() as usize, f["dims"]["action"].as_u64().unwrap() as usize);
    let (t, b) = (f["dims"]["segment_len"].as_i64().unwrap(), f["dims"]["pairs"].as_i64().unwrap());
    let model = PreferenceTransformer::new(ds, da, &cfg, Device::Cpu).unwrap();
    let vars = model.vs.variables();
    assert_eq!(vars.len(), f["weights"].as_object().unwrap().len(), "the reference names every variable");
    tch::no_grad(|| {
        for (name, v) in &vars {
            let w = f["weights"].get(name).unwrap_or_else(|| panic!("reference lacks {name}"));
            v.shallow_clone().copy_(&tensor(w));
        }
    });
    let seg = |o: &str, a: &str| Segments {
        obs: tensor(&f["batch"][o]),
        action: tensor(&f["batch"][a]),
        timestep: Tensor::arange_start(1, t + 1, (Kind::Int64, Device::Cpu)).unsqueeze(0).expand([b, t], false).contiguous(),
        mask: Tensor::ones([b, t], (Kind::Float, Device::Cpu)),
    };
    let (s0, s1) = (seg("obs_0", "action_0"), seg("obs_1", "action_1"));
    let y = tensor(&f["batch"]["y"]);
    let scores = tch::no_grad(|| Tensor::stack(&[model.scores(&s0, false), model.scores(&s1, false)], -1));
    let d = (&scores - tensor(&f["scores"])).abs().max().double_value(&[]);
    assert!(d <= 1e-5, "scores differ by {d:e}");
    // the schedule's first learning rate is its base rate
    assert_eq!(pt::learning_rate(&cfg, 0, 100), cfg.lr);
    let mut opt = tch::nn::AdamW { beta1: 0.9, beta2: 0.999, wd: cfg.weight_decay, eps: 1e-8, amsgrad: false }.build(&model.vs, cfg.lr).unwrap();
    let loss = model.loss(&s0, &s1, &y, true);
    opt.zero_grad();
    loss.backward();
    let want = f["loss"].as_f64().unwrap();
    assert!((loss.double_value(&[]) - want).abs() <= 1e-5, "loss {} vs reference {want}", loss.double_value(&[]));
    for (name, v) in &vars {
        let g = v.grad();
        let r = tensor(&f["grads"][name]);
        let d = (&g - &r).abs().max().double_value(&[]);
        let scale = r.abs().max().double_value(&[]).max(1.0);
        assert!(d <= 1e-4 * scale, "{name}: gradient differs by {d:e} (largest {scale:e})");
    }
    let before: Vec<(String, Tensor, Tensor)> = vars.iter().map(|(n, v)| (n.clone(), v.detach().copy(), v.grad().copy())).collect();
    opt.step();
    for (name, old, g) in &before {
        let v = &vars[name];
        let want = tensor(&f["updated"][name]);
        // where a gradient is near zero, m̂/(√v̂ + ε) is ill-conditioned (finite differences
        // against float32 autograd): check the decay alone there, the whole update elsewhere
        let big = g.abs().gt(1e-4);
        let decayed = old * (1.0 - cfg.lr * cfg.weight_decay);
        let d_big = ((v - &want).abs() * big.to_kind(Kind::Float)).max().double_value(&[]);
        let d_small = ((v - &decayed).abs() * big.logical_not().to_kind(Kind::Float) - cfg.lr).clamp_min(0.0).max().double_value(&[]);
        assert!(d_big <= 1e-6, "{name}: update differs by {d_big:e}");
        assert!(d_small <= 1e-7, "{name}: an update beyond lr where the gradient is ~0");
    }
    // relabelling: r̂ at the end of each left-padded window
    let ep_obs = tensor(&f["episode"]["obs"]);
    let ep_act = tensor(&f["episode"]["action"]);
    let n = ep_obs.size()[0] as usize;
    let mut ep = pbrl_store::Episode::new(0, "t", ds, da);
    let (o, a): (Vec<f32>, Vec<f32>) = (Vec::try_from(ep_obs.flatten(0, -1)).unwrap(), Vec::try_from(ep_act.flatten(0, -1)).unwrap());
    // the weights after the step would give other rewards: the reference's are of the first ones
    tch::no_grad(|| {
        for (name, old, _) in &before {
            vars[name].shallow_clone().copy_(old);
        }
    });
    for i in 0..n {
        ep.push_step(&o[i * ds..(i + 1) * ds], &a[i * da..(i + 1) * da], 0.0, &o[i * ds..(i + 1) * ds], false, i + 1 == n, None);
    }
    let r = model.episode_reward(&ep);
    let d = (&r - tensor(&f["episode"]["reward"])).abs().max().double_value(&[]);
    assert!(d <= 1e-5, "relabelled rewards differ by {d:e}");
}
