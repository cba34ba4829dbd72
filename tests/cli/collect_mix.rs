//! `collect` in the real simulator (Meta-World 3.1.1 through tools/sim_bridge.py) and `mix`.
use crate::util::*;
use std::path::Path;

fn collect(out: &Path, recipe: &str, episodes: &str, seed: &str, extra: &[&str]) -> serde_json::Value {
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"collect", &"--env", &"metaworld:drawer-open-v3", &"--recipe", &recipe, &"--episodes", &episodes, &"--seed", &seed, &"-o", &out, &"--json"];
    for e in extra {
        args.push(e);
    }
    serde_json::from_slice(&ok(&args).stdout).unwrap()
}

#[test]
fn expert_succeeds_random_fails_and_replays_in_python() {
    let dir = tmp();
    let (e, r) = (dir.path().join("expert"), dir.path().join("random.mcap"));
    let je = collect(&e, "expert", "3", "4", &[]);
    let jr = collect(&r, "random", "3", "4", &[]);
    assert!(je["success_rate"].as_f64().unwrap() >= 0.66, "{je}");
    assert!(jr["success_rate"].as_f64().unwrap() <= 0.34, "{jr}");
    check_store(&[&"engines", &"--store", &e]);
    check_store(&[&"engines", &"--store", &r]);
    // Independently: dims, lengths, labels, per-step success vs the index, continuity, and a
    // replay of the recorded actions in a fresh Meta-World env built the same way (fixed
    // layout of seed 4) reproducing the recorded observations and rewards.
    let v = py(
        "import sys,json,numpy as np,pyarrow.parquet as pq,warnings\nwarnings.filterwarnings('ignore')\nimport metaworld\nroot=sys.argv[1]\nm=json.load(open(root+'/manifest.json'))\nassert (m['obs_dim'],m['action_dim'])==(39,4),m\nidx=pq.read_table(root+'/episodes.parquet').to_pylist()\nt=pq.read_table(root+'/transitions')\nobs=t.column('obs').combine_chunks().flatten().to_numpy().reshape(-1,39)\nnxt=t.column('next_obs').combine_chunks().flatten().to_numpy().reshape(-1,39)\nact=t.column('action').combine_chunks().flatten().to_numpy().reshape(-1,4)\nrew=t.column('reward').to_numpy();succ=np.array(t.column('success').to_pylist())\nassert all(e['length']==500 and e['source']=='expert' and e['truncated'] and not e['terminated'] for e in idx)\nfor e in idx:\n  s=e['first_row'];sl=slice(s,s+500)\n  assert bool(succ[sl].any())==e['success']\n  assert np.array_equal(nxt[s:s+499],obs[s+1:s+500])\nenv=metaworld.env_dict.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE['drawer-open-v3-goal-observable'](seed=4)\no,_=env.reset()\nassert np.array_equal(o.astype(np.float32),obs[0]),'first obs'\nfor k in range(500):\n  o,r,te,tr,info=env.step(act[k])\n  assert np.array_equal(o.astype(np.float32),nxt[k]),k\n  assert np.float32(r)==rew[k],k\n  assert (info['success']>=1)==succ[k],k\nprint('ok')",
        &[&e],
    );
    assert_eq!(v.trim(), "ok");
}

#[test]
fn medium_expert_composition_and_determinism() {
    let dir = tmp();
    let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
    let j = collect(&a, "medium-expert", "12", "9", &[]);
    assert_eq!(j["composition"], serde_json::json!({"expert": 1, "goal-expert": 1, "cross-expert": 2, "random": 4, "eps-greedy": 4}));
    collect(&b, "medium-expert", "12", "9", &["--workers", "1"]);
    collect(&c, "medium-expert", "12", "10", &[]);
    assert_eq!(tree_bytes(&a), tree_bytes(&b), "same seed must give the same store, whatever the worker count");
    assert_ne!(tree_bytes(&a).iter().find(|f| f.0.contains("part-")).unwrap().1, tree_bytes(&c).iter().find(|f| f.0.contains("part-")).unwrap().1, "different seeds");
    let v = py(
        "import sys,json,numpy as np,pyarrow.parquet as pq\nroot=sys.argv[1]\nidx=pq.read_table(root+'/episodes.parquet').to_pylist()\nprint(' '.join(e['source'] for e in idx))\nm=json.load(open(root+'/manifest.json'))\nprint(m['collection']['noise_std'], m['env'])\nt=pq.read_table(root+'/transitions')\na=t.column('action').combine_chunks().flatten().to_numpy()\nprint(float(np.abs(a).max()))",
        &[&a],
    );
    let lines: Vec<&str> = v.lines().collect();
    assert_eq!(lines[0], "expert goal-expert cross-expert cross-expert random random random random eps-greedy eps-greedy eps-greedy eps-greedy");
    assert_eq!(lines[1], "1.0 metaworld:drawer-open-v3");
    assert!(lines[2].parse::<f64>().unwrap() <= 1.0, "actions are clipped to [-1, 1]");
}

#[test]
fn collect_errors_are_clear() {
    let dir = tmp();
    let out = dir.path().join("x");
    let fail = |args: &[&dyn AsRef<std::ffi::OsStr>], envs: &[(&str, &std::ffi::OsStr)], want: &str| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_pbrl-data"));
        c.current_dir(root()).args(args.iter().map(|a| a.as_ref()));
        for (k, v) in envs {
            c.env(k, v);
        }
        let r = c.output().unwrap();
        let e = String::from_utf8_lossy(&r.stderr).into_owned();
        assert_eq!(r.status.code(), Some(1), "{e}");
        assert!(e.contains(want), "expected '{want}' in: {e}");
        assert!(!out.exists(), "output left behind");
    };
    fail(&[&"collect", &"--env", &"metaworld:no-such-task-v3", &"--recipe", &"random", &"--episodes", &"1", &"-o", &out], &[], "unknown Meta-World task 'no-such-task-v3'");
    fail(&[&"collect", &"--env", &"dmc:walker-walk", &"--recipe", &"random", &"-o", &out], &[], "metaworld:TASK-v3");
    fail(&[&"collect", &"--env", &"metaworld:drawer-open-v3", &"--recipe", &"random", &"--episodes", &"1", &"-o", &out], &[("PBRL_PYTHON", "/usr/bin/python3".as_ref())], "Python package missing");
    let fake = dir.path().join("tools");
    std::fs::create_dir_all(&fake).unwrap();
    std::fs::write(fake.join("sim_bridge.py"), "import sys\nsys.stderr.write('bridge blew up\\n')\nsys.exit(3)\n").unwrap();
    fail(&[&"collect", &"--env", &"metaworld:drawer-open-v3", &"--recipe", &"random", &"--episodes", &"1", &"-o", &out], &[("PBRL_TOOLS", fake.as_os_str())], "bridge blew up");
}

fn mix_stores(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let (e, r) = (dir.join("expert"), dir.join("random.mcap"));
    ok(&[&"convert", &fixture("lire/np2_p4_ends_seed0.pkl"), &fixture("lire/np2_p3_ends_seed1.pkl"), &"-o", &e, &"--env", &"metaworld:drawer-open-v3"]);
    ok(&[&"convert", &fixture("ipl/mw_drawer_open.npz"), &"-o", &r, &"--env", &"metaworld:drawer-open-v3", &"--source", &"random"]);
    (e, r)
}

#[test]
fn mix_exact_composition_intact_episodes_determinism() {
    let dir = tmp();
    let (e, r) = mix_stores(dir.path());
    // N = 3: R -> random = round(3 R) (half away from zero), expert = 3 - random
    for (ratio, want_random) in [("0", 0u64), ("0.25", 1), ("0.5", 2), ("0.75", 2), ("1", 3)] {
        for flavour in ["p", "m.mcap"] {
            let out = dir.path().join(format!("mix-{ratio}-{flavour}"));
            let j: serde_json::Value = serde_json::from_slice(&ok(&[&"mix", &"--expert", &e, &"--random", &r, &"--random-ratio", &ratio, &"--trajectories", &"3", &"--seed", &"1", &"-o", &out, &"--json"]).stdout).unwrap();
            assert_eq!(j["random"], want_random);
            assert_eq!(j["expert"], 3 - want_random);
            if flavour == "p" {
                let v = py(
                    "import sys,json,numpy as np,pyarrow.parquet as pq\nsys.path.insert(0,'tools')\nfrom check_store import read_store\n_,_,mixed=read_store(sys.argv[1])\n_,_,ex=read_store(sys.argv[2])\n_,_,ra=read_store(sys.argv[3])\nkey=lambda e:(e['obs'].tobytes(),e['action'].tobytes(),e['reward'].tobytes(),e['next_obs'].tobytes(),e['terminated'].tobytes(),e['truncated'].tobytes(),e['source'])\nE={key(x):i for i,x in enumerate(ex)};R={key(x):i for i,x in enumerate(ra)}\nfrom_e=[E[key(m)] for m in mixed if key(m) in E];from_r=[R[key(m)] for m in mixed if key(m) in R]\nassert len(from_e)+len(from_r)==len(mixed),'an episode is not bit-identical to any source episode'\nassert len(set(from_e))==len(from_e) and len(set(from_r))==len(from_r),'duplicate'\nassert [m['episode_id'] for m in mixed]==list(range(len(mixed)))\nman=json.load(open(sys.argv[1]+'/manifest.json'))\nprint(len(from_e),len(from_r),man['mixture']['inputs'][1]['taken'])",
                    &[&out, &e, &r],
                );
                assert_eq!(v.trim(), format!("{} {} {}", 3 - want_random, want_random, want_random));
            }
        }
    }
    let a = dir.path().join("s1");
    let b = dir.path().join("s1b");
    let c = dir.path().join("s2");
    for (o, seed) in [(&a, "5"), (&b, "5"), (&c, "6")] {
        ok(&[&"mix", &"--expert", &e, &"--random", &r, &"--random-ratio", &"0.5", &"--trajectories", &"4", &"--seed", &seed, &"-o", o]);
    }
    assert_eq!(tree_bytes(&a), tree_bytes(&b));
    assert_ne!(tree_bytes(&a), tree_bytes(&c), "different seeds draw different episodes here (C(6,2) x C(3,2) choices)");
}

#[test]
fn mix_errors() {
    let dir = tmp();
    let (e, r) = mix_stores(dir.path());
    let out = dir.path().join("x");
    let fail = |args: &[&dyn AsRef<std::ffi::OsStr>], want: &str| {
        let res = pbrl_data(args);
        let msg = String::from_utf8_lossy(&res.stderr).into_owned();
        assert_eq!(res.status.code(), Some(1), "{msg}");
        assert!(msg.contains(want), "expected '{want}' in: {msg}");
        assert!(!out.exists());
    };
    fail(&[&"mix", &"--expert", &e, &"--random", &r, &"--random-ratio", &"1", &"--trajectories", &"4", &"-o", &out], "4 random episodes needed, the store has 3");
    fail(&[&"mix", &"--expert", &e, &"--random", &r, &"--random-ratio", &"1.5", &"-o", &out], "--random-ratio must be in [0, 1]");
    let other = dir.path().join("other");
    ok(&[&"convert", &fixture("lire/np2_p5_terminations.pkl"), &"-o", &other, &"--env", &"metaworld:drawer-open-v3"]);
    fail(&[&"mix", &"--expert", &e, &"--random", &other, &"--random-ratio", &"0.5", &"-o", &out], "dims");
    let dial = dir.path().join("dial");
    ok(&[&"convert", &fixture("ipl/mw_drawer_open.npz"), &"-o", &dial, &"--env", &"metaworld:dial-turn-v3"]);
    fail(&[&"mix", &"--expert", &e, &"--random", &dial, &"--random-ratio", &"0.5", &"-o", &out], "environment");
}
