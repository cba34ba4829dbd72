//! DeepMind Control through the bridge: the evaluation loop's returns equal a direct
//! dm_control rollout (suite.load with the episode's seed, then the same actions), computed
//! by an independent Python script.
use pbrl_sim::bridge::BridgeLocation;
use pbrl_sim::collect::evaluate;
use std::process::Command;

/// A fixed open-loop action sequence both sides can compute: a_j(t) = 0.9 sin(0.7 j + 0.05 t + 0.3 e).
fn action(episode: usize, t: usize, dim: usize) -> Vec<f32> {
    (0..dim).map(|j| (0.9 * (0.7 * j as f64 + 0.05 * t as f64 + 0.3 * episode as f64).sin()) as f32).collect()
}

const DIRECT: &str = r#"
import json, sys
import numpy as np
from dm_control import suite
domain, task, seeds = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
out = []
for e, seed in enumerate(seeds):
    env = suite.load(domain, task, task_kwargs={"random": seed % 2**32})
    ts = env.reset()
    dim = env.action_spec().shape[0]
    ret, t = 0.0, 0
    while not ts.last():
        a = np.array([0.9 * np.sin(0.7 * j + 0.05 * t + 0.3 * e) for j in range(dim)], dtype=np.float32)
        ts = env.step(a.astype(np.float64))
        ret += float(np.float32(ts.reward))
        t += 1
    out.append({"return": ret, "steps": t})
print(json.dumps(out))
"#;

#[test]
fn dmc_returns_match_a_direct_dm_control_rollout() {
    let loc = BridgeLocation::find().unwrap();
    for (env, domain, task) in [("dmc:cheetah-run", "cheetah", "run"), ("dmc:walker-walk", "walker", "walk")] {
        // DMControl episodes always run to the time limit: that is where the next one starts.
        let (mut episode, mut t) = (0usize, 0usize);
        let report = evaluate(&loc, env, 2, 11, &mut |bridge, _obs| {
            if t == bridge.info.max_steps {
                episode += 1;
                t = 0;
            }
            let a = action(episode, t, bridge.info.action_dim);
            t += 1;
            Ok(a)
        })
        .unwrap();
        let seeds: Vec<u64> = report.per_episode.iter().map(|e| e.reset_seed).collect();
        assert_ne!(seeds[0], seeds[1], "episodes start from different seeds");
        let o = Command::new(&loc.python).arg("-c").arg(DIRECT).args([domain, task, &serde_json::to_string(&seeds).unwrap()]).env("MUJOCO_GL", "disable").output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let direct: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).unwrap();
        for (ours, theirs) in report.per_episode.iter().zip(&direct) {
            assert_eq!(ours.steps as u64, theirs["steps"].as_u64().unwrap(), "{env}");
            let r = theirs["return"].as_f64().unwrap();
            assert!((ours.episode_return - r).abs() <= 1e-9 * r.abs().max(1.0), "{env}: bridge {} vs direct {r}", ours.episode_return);
            assert!(!ours.success, "DMControl has no success flag");
        }
        assert_eq!(report.per_episode[0].steps, 1000);
        assert!(report.mean_return > 0.0, "{env}: {report:?}");
    }
}

#[test]
fn dmc_errors_are_one_line() {
    let loc = BridgeLocation::find().unwrap();
    let e = evaluate(&loc, "dmc:cheetah-fly", 1, 0, &mut |_, _| Ok(vec![])).unwrap_err().to_string();
    assert!(e.contains("unknown DeepMind Control task 'cheetah-fly'") && !e.contains('\n'), "{e}");
}
