//! One XQL and one TD3+BC gradient step, each with its TD critic loss and with the value
//! alignment loss, one APPO and one PAC step, and one IPL step on labelled pairs, from
//! identical weights and batch, and one DPPO policy step on ranked windows, equal the numpy
//! reference (tools/agent_reference.py → fixtures/learn/{xql,td3bc,appo,ipl,dppo}_step.json): losses and every updated weight of the
//! networks and their targets to 1e-5.
use pbrl_learn::agent::{SegmentPairBatch, TransitionBatch};
use pbrl_learn::agents::td3bc::{Td3Bc, Td3BcConfig};
use pbrl_learn::agents::xql::{Xql, XqlConfig};
use tch::Device;

mod common;
use common::{check, set, tensor, twin};

fn cases(name: &str) -> serde_json::Value {
    let path = format!("{}/../../fixtures/learn/{name}_step.json", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn dims(f: &serde_json::Value) -> (i64, i64, i64, i64, i64, Vec<i64>) {
    let n = |k: &str| f[k].as_i64().unwrap();
    let hidden = f["hidden"].as_array().unwrap().iter().map(|x| x.as_i64().unwrap()).collect();
    (n("obs_dim"), n("action_dim"), n("batch"), n("pairs"), n("segment_len"), hidden)
}

fn batches(f: &serde_json::Value) -> (TransitionBatch, SegmentPairBatch) {
    let (od, ad, b, p, l, _) = dims(f);
    let t = TransitionBatch {
        obs: tensor(&f["batch_obs"]).view([b, od]),
        action: tensor(&f["batch_action"]).view([b, ad]),
        next_obs: tensor(&f["batch_next_obs"]).view([b, od]),
        reward_hat: tensor(&f["batch_reward_hat"]),
        not_done: tensor(&f["batch_not_done"]),
    };
    let pairs = SegmentPairBatch {
        obs: tensor(&f["pair_obs"]).view([p, 2, l, od]),
        action: tensor(&f["pair_action"]).view([p, 2, l, ad]),
        next_obs: tensor(&f["pair_next_obs"]).view([p, 2, l, od]),
        not_done: tensor(&f["pair_not_done"]).view([p, 2, l]),
        reward_hat: tensor(&f["pair_reward_hat"]).view([p, 2, l]),
    };
    (t, pairs)
}

fn close(got: f64, want: &serde_json::Value, what: &str) {
    let want = want.as_f64().unwrap();
    assert!((got - want).abs() <= 1e-5 * want.abs().max(1.0), "{what}: {got} vs {want}");
}

#[test]
fn xql_and_xql_va_steps_match_the_numpy_reference() {
    tch::set_num_threads(1);
    let all = cases("xql");
    for case in ["td", "va"] {
        let f = &all[case];
        let g = |k: &str| f[k].as_f64().unwrap();
        let (od, ad, b, p, l, hidden) = dims(f);
        let va = f["va"].as_bool().unwrap();
        let cfg = XqlConfig { gamma: g("gamma"), temperature: g("temperature"), max_clip: g("max_clip"), beta: g("beta"), lr: g("lr"), target_tau: g("target_tau"), hidden, batch: b as usize, adam_eps: g("adam_eps"), va, pairs: p as usize, segment_len: l as u32, actor_lr_cosine_steps: None };
        let mut agent = Xql::new(od as usize, ad as usize, cfg, Device::Cpu).unwrap();
        set(&agent.nets.q_vs, &twin(&f["init"]["q"]));
        set(&agent.nets.q_target_vs, &twin(&f["init"]["q"]));
        set(&agent.nets.v_vs, &f["init"]["v"]);
        set(&agent.nets.pi_vs, &f["init"]["pi"]);
        let (t, pairs) = batches(f);
        let m = agent.step(&t, &pairs);
        for (got, key) in [(m.v_loss, "v"), (m.q_loss, "q"), (m.pi_loss, "pi")] {
            close(got, &f["losses"][key], &format!("{case}: {key} loss"));
        }
        check(&agent.nets.q_vs, &twin(&f["after"]["q"]), &format!("{case}: Q"));
        check(&agent.nets.q_target_vs, &twin(&f["after"]["q_target"]), &format!("{case}: target Q"));
        check(&agent.nets.v_vs, &f["after"]["v"], &format!("{case}: V"));
        check(&agent.nets.pi_vs, &f["after"]["pi"], &format!("{case}: pi"));
    }
}

#[test]
fn td3bc_and_td3bc_va_steps_match_the_numpy_reference() {
    tch::set_num_threads(1);
    let all = cases("td3bc");
    for case in ["td", "va"] {
        let f = &all[case];
        let g = |k: &str| f[k].as_f64().unwrap();
        let (od, ad, b, p, l, hidden) = dims(f);
        let va = f["va"].as_bool().unwrap();
        let cfg = Td3BcConfig { gamma: g("gamma"), alpha: g("alpha"), policy_freq: f["policy_freq"].as_u64().unwrap() as u32, lr: g("lr"), target_tau: g("target_tau"), hidden, batch: b as usize, adam_eps: g("adam_eps"), va, pairs: p as usize, segment_len: l as u32, ..Default::default() };
        let mut agent = Td3Bc::new(od as usize, ad as usize, cfg, Device::Cpu).unwrap();
        set(&agent.q_vs, &twin(&f["init"]["q"]));
        set(&agent.q_target_vs, &twin(&f["init"]["q"]));
        set(&agent.pi_vs, &f["init"]["pi"]);
        set(&agent.pi_target_vs, &f["init"]["pi"]);
        let (t, pairs) = batches(f);
        let shape = if va { pairs.action.size() } else { t.action.size() };
        let m = agent.step_with_noise(&t, &pairs, &tensor(&f["noise"]).view(shape.as_slice()));
        close(m.q_loss, &f["losses"]["q"], &format!("{case}: q loss"));
        close(m.pi_loss.expect("an actor step"), &f["losses"]["pi"], &format!("{case}: pi loss"));
        close(m.bc_loss.unwrap(), &f["losses"]["bc"], &format!("{case}: bc"));
        close(m.lambda.unwrap(), &f["losses"]["lambda"], &format!("{case}: lambda"));
        close(m.q_mean, &f["losses"]["q_mean"], &format!("{case}: q mean"));
        check(&agent.q_vs, &twin(&f["after"]["q"]), &format!("{case}: Q"));
        check(&agent.q_target_vs, &twin(&f["after"]["q_target"]), &format!("{case}: target Q"));
        check(&agent.pi_vs, &f["after"]["pi"], &format!("{case}: pi"));
        check(&agent.pi_target_vs, &f["after"]["pi_target"], &format!("{case}: target pi"));
    }
}

#[test]
fn appo_and_pac_steps_match_the_numpy_reference() {
    use pbrl_learn::agents::appo::{Alignment, Appo, AppoConfig};
    tch::set_num_threads(1);
    let all = cases("appo");
    for case in ["appo", "pac", "appo-bounded", "pac-bounded"] {
        let f = &all[case];
        let g = |k: &str| f[k].as_f64().unwrap();
        let (od, ad, b, p, l, hidden) = dims(f);
        let alignment = if f["squared"].as_bool().unwrap() { Alignment::Squared } else { Alignment::L1 };
        let cfg = AppoConfig { alignment, gamma: g("gamma"), lambda: g("lambda"), lr: g("lr"), pi_lr: g("lr"), alpha_init: g("alpha_init"), target_tau: g("target_tau"), hidden, batch: b as usize, pairs: p as usize, segment_len: l as u32, adam_eps: g("adam_eps"), noise_seed: 0, q_bounds: f["q_bounds"].as_array().map(|b| (b[0].as_f64().unwrap(), b[1].as_f64().unwrap())) };
        assert_eq!(cfg.q_bounds.is_some(), case.ends_with("-bounded"), "{case}: the fixture's bounds");
        let mut agent = Appo::new(od as usize, ad as usize, cfg, Device::Cpu).unwrap();
        set(&agent.q_vs, &f["init"]["q"]);
        set(&agent.q_target_vs, &f["init"]["q"]);
        set(&agent.v_vs, &f["init"]["v"]);
        set(&agent.pi_vs, &f["init"]["pi"]);
        set(&agent.alpha_vs, &f["init"]["alpha"]);
        let (t, pairs) = batches(f);
        let m = agent.step_with(&t, &pairs, &tensor(&f["noise"]).view([b, ad]), f["critic"].as_u64().unwrap() as usize);
        for (got, key) in [(m.q_loss, "q"), (m.conservatism, "conservatism"), (m.alignment_loss, "alignment"), (m.v_loss, "v"), (m.pi_loss, "pi")] {
            close(got, &f["losses"][key], &format!("{case}: {key} loss"));
        }
        check(&agent.q_vs, &f["after"]["q"], &format!("{case}: Q"));
        check(&agent.q_target_vs, &f["after"]["q_target"], &format!("{case}: target Q"));
        check(&agent.v_vs, &f["after"]["v"], &format!("{case}: V"));
        check(&agent.pi_vs, &f["after"]["pi"], &format!("{case}: pi"));
        check(&agent.alpha_vs, &f["after"]["alpha"], &format!("{case}: alpha"));
    }
}

#[test]
fn an_ipl_step_matches_the_numpy_reference() {
    use pbrl_learn::agent::LabelledPairBatch;
    use pbrl_learn::agents::ipl::{Ipl, IplConfig};
    tch::set_num_threads(1);
    let all = cases("ipl");
    let f = &all["ipl"];
    let g = |k: &str| f[k].as_f64().unwrap();
    let n = |k: &str| f[k].as_i64().unwrap();
    let (od, ad, p, l) = (n("obs_dim"), n("action_dim"), n("pairs"), n("segment_len"));
    let hidden = f["hidden"].as_array().unwrap().iter().map(|x| x.as_i64().unwrap()).collect();
    let cfg = IplConfig { gamma: g("gamma"), expectile: g("expectile"), beta: g("beta"), chi2: g("chi2"), lr: g("lr"), target_tau: g("target_tau"), hidden, pairs: p as usize, segment_len: l as u32, adam_eps: g("adam_eps"), actor_lr_cosine_steps: None };
    let mut agent = Ipl::new(od as usize, ad as usize, cfg, Device::Cpu).unwrap();
    set(&agent.nets.q_vs, &twin(&f["init"]["q"]));
    set(&agent.nets.q_target_vs, &twin(&f["init"]["q"]));
    set(&agent.nets.v_vs, &f["init"]["v"]);
    set(&agent.nets.pi_vs, &f["init"]["pi"]);
    let batch = LabelledPairBatch {
        pairs: SegmentPairBatch {
            obs: tensor(&f["labelled_obs"]).view([p, 2, l, od]),
            action: tensor(&f["labelled_action"]).view([p, 2, l, ad]),
            next_obs: tensor(&f["labelled_next_obs"]).view([p, 2, l, od]),
            not_done: tensor(&f["labelled_not_done"]).view([p, 2, l]),
            reward_hat: tch::Tensor::zeros([p, 2, l], (tch::Kind::Float, Device::Cpu)),
        },
        label: tensor(&f["label"]),
    };
    let m = agent.step(&batch);
    for (got, key) in [(m.base.v_loss, "v"), (m.base.q_loss, "q"), (m.preference_loss, "preference"), (m.chi2, "chi2"), (m.base.pi_loss, "pi")] {
        close(got, &f["losses"][key], &format!("ipl: {key} loss"));
    }
    check(&agent.nets.q_vs, &twin(&f["after"]["q"]), "ipl: Q");
    check(&agent.nets.q_target_vs, &twin(&f["after"]["q_target"]), "ipl: target Q");
    check(&agent.nets.v_vs, &f["after"]["v"], "ipl: V");
    check(&agent.nets.pi_vs, &f["after"]["pi"], "ipl: pi");
}

#[test]
fn a_dppo_step_matches_the_numpy_reference() {
    use pbrl_learn::agent::{Agent, LabelledPairBatch};
    use pbrl_learn::agents::dppo::{Dppo, DppoConfig};
    tch::set_num_threads(1);
    let all = cases("dppo");
    let f = &all["dppo"];
    let g = |k: &str| f[k].as_f64().unwrap();
    let n = |k: &str| f[k].as_i64().unwrap();
    let (od, ad, p, l) = (n("obs_dim"), n("action_dim"), n("pairs"), n("segment_len"));
    let hidden = f["hidden"].as_array().unwrap().iter().map(|x| x.as_i64().unwrap()).collect();
    let cfg = DppoConfig { lambda: g("lambda"), dist_temperature: g("dist_temperature"), lr: g("lr"), hidden, windows: 2 * p as usize, segment_len: l as u32, adam_eps: g("adam_eps") };
    let mut agent = Dppo::new(od as usize, ad as usize, cfg, Device::Cpu).unwrap();
    set(&agent.pi_vs, &f["init"]["pi"]);
    let z = |shape: &[i64]| tch::Tensor::zeros(shape, (tch::Kind::Float, Device::Cpu));
    let pairs = SegmentPairBatch {
        obs: tensor(&f["pair_obs"]).view([p, 2, l, od]),
        action: tensor(&f["pair_action"]).view([p, 2, l, ad]),
        next_obs: z(&[p, 2, l, od]),
        not_done: z(&[p, 2, l]) + 1.0,
        reward_hat: tensor(&f["pair_reward_hat"]).view([p, 2, l]),
    };
    let t = TransitionBatch { obs: z(&[1, od]), action: z(&[1, ad]), next_obs: z(&[1, od]), reward_hat: z(&[1]), not_done: z(&[1]) };
    let labelled = LabelledPairBatch { pairs: SegmentPairBatch { obs: z(&[0, 2, l, od]), action: z(&[0, 2, l, ad]), next_obs: z(&[0, 2, l, od]), not_done: z(&[0, 2, l]), reward_hat: z(&[0, 2, l]) }, label: z(&[0]) };
    let m = agent.train_step(&t, &pairs, &labelled);
    close(m.pi_loss, &f["losses"]["pi"], "dppo: loss");
    close(m.distance_mean, &f["losses"]["distance_mean"], "dppo: mean distance");
    check(&agent.pi_vs, &f["after"]["pi"], "dppo: pi");
}
