//! The Preference Transformer end to end: trained by `pbrl train reward --model transformer`
//! on real Meta-World pairs, its held-out accuracy, and its per-step reward where any
//! `--reward` goes (an agent's run, `relabel`, `eval-reward`); `select` refuses it (query
//! selection needs the ensemble's members).
use super::{data, ok, run};

#[test]
fn the_transformer_learns_the_pairs_and_serves_as_every_reward() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (store, prefs) = data(d);
    let pt = d.join("pt.safetensors");
    // small sizes, so that the test takes seconds: the architecture is the authors'
    let j: serde_json::Value = serde_json::from_slice(
        &ok("pbrl", &[&"train", &"reward", &"--model", &"transformer", &"--store", &store, &"--prefs", &prefs, &"-o", &pt, &"--embd", &"32", &"--pref-dim", &"32", &"--heads", &"2", &"--epochs", &"40", &"--holdout", &"0.25", &"--threads", &"1", &"--json"]).stdout,
    )
    .unwrap();
    assert_eq!(j["model"], "transformer");
    let held = j["report"]["heldout_accuracy"].as_f64().unwrap();
    assert!(held >= 0.85, "held-out accuracy {held}");
    let cfg: serde_json::Value = serde_json::from_slice(&std::fs::read(pt.with_extension("json")).unwrap()).unwrap();
    assert_eq!((cfg["model"].as_str(), cfg["config"]["embd"].as_i64(), cfg["config"]["window"].as_i64()), (Some("transformer"), Some(32), Some(25)));
    // its accuracy on the same pairs, recomputed by eval-reward from the saved model, is the
    // training report's over all pairs: between the train and held-out figures
    let e: serde_json::Value = serde_json::from_slice(&ok("pbrl", &[&"eval-reward", &"--store", &store, &"--reward", &pt, &"--prefs", &prefs, &"--json", &"--threads", &"1"]).stdout).unwrap();
    let (tr, all) = (j["report"]["train_accuracy"].as_f64().unwrap(), e["accuracy"].as_f64().unwrap());
    assert!(all >= held.min(tr) - 1e-9 && all <= held.max(tr) + 1e-9, "eval-reward {all} outside [{held}, {tr}]");
    // an agent trains on it
    let runs = d.join("iql");
    ok("pbrl", &[&"train", &"iql", &"--store", &store, &"--reward", &pt, &"-o", &runs, &"--steps", &"200", &"--batch", &"64", &"--threads", &"1", &"-q"]);
    assert!(runs.join("policy.safetensors").is_file());
    let config: serde_json::Value = serde_json::from_slice(&std::fs::read(runs.join("config.json")).unwrap()).unwrap();
    assert!(config["run"]["reward_model"].as_str().unwrap().ends_with("pt.safetensors"), "{config}");
    // relabel writes its windowed r̂ (standardised) into a store
    let relabelled = d.join("relabelled");
    ok("pbrl", &[&"relabel", &store, &"--reward", &pt, &"-o", &relabelled, &"--threads", &"1", &"-q"]);
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(relabelled.join("manifest.json")).unwrap()).unwrap();
    assert!(m["relabel"]["reward_model"].as_str().unwrap().ends_with("pt.safetensors"));
    // select needs the ensemble
    let o = run("pbrl", &[&"select", &"--store", &store, &"--reward", &pt, &"-n", &"10", &"-o", &d.join("s.parquet")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.code() == Some(1) && err.contains("needs the MLP ensemble"), "{err}");
}

/// DPPO end to end: its predictor (`train reward --model dppo`) scores windows, the policy
/// learns to stay nearer the better-scored windows' actions than the worse ones', a run
/// killed after its checkpoint resumes to the same metrics and policy, and a reward model
/// that does not score windows is refused.
#[test]
fn dppo_ranks_windows_by_its_predictor_and_resumes_exactly() {
    use std::process::Command;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (store, prefs) = data(d);
    let pred = d.join("dppo.safetensors");
    let j: serde_json::Value = serde_json::from_slice(
        &ok("pbrl", &[&"train", &"reward", &"--model", &"dppo", &"--store", &store, &"--prefs", &prefs, &"-o", &pred, &"--embd", &"32", &"--heads", &"2", &"--epochs", &"30", &"--holdout", &"0.25", &"--threads", &"1", &"--json"]).stdout,
    )
    .unwrap();
    let held = j["report"]["heldout_accuracy"].as_f64().unwrap();
    assert!(held >= 0.8, "the predictor's held-out accuracy {held}");
    let cfg: serde_json::Value = serde_json::from_slice(&std::fs::read(pred.with_extension("json")).unwrap()).unwrap();
    assert_eq!((cfg["config"]["causal"].as_bool(), cfg["config"]["head"].as_str(), cfg["config"]["window_score"].as_bool()), (Some(false), Some("mlp"), Some(true)));
    let flags = |out: &std::path::Path, steps: &str| -> Vec<std::ffi::OsString> {
        ["train", "dppo", "--store"].iter().map(|x| x.into()).chain([store.clone().into_os_string(), "--reward".into(), pred.clone().into_os_string(), "-o".into(), out.to_path_buf().into_os_string()])
            .chain(["--steps", steps, "--log-every", "20", "--checkpoint-every", "60", "--hidden", "64,64", "--windows", "64", "--threads", "1", "--seed", "3", "-q"].iter().map(|x| x.into()))
            .collect()
    };
    let lines = |p: &std::path::Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(p.join("metrics.jsonl")).unwrap().lines().map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("steps_per_second");
            v
        }).collect()
    };
    let (a, b) = (d.join("a"), d.join("b"));
    for out in [&a, &b] {
        assert!(Command::new(super::exe("pbrl")).current_dir(super::root()).args(flags(out, "120")).status().unwrap().success());
    }
    std::fs::remove_file(b.join("policy.safetensors")).unwrap();
    let mut resume = flags(&b, "120");
    resume.push("--resume".into());
    assert!(Command::new(super::exe("pbrl")).current_dir(super::root()).args(&resume).status().unwrap().success());
    assert_eq!(lines(&a), lines(&b), "resumed metrics differ from the uninterrupted run");
    assert_eq!(std::fs::read(a.join("policy.safetensors")).unwrap(), std::fs::read(b.join("policy.safetensors")).unwrap());
    // longer: the better windows' actions are nearer the policy than the worse ones'
    let long = d.join("long");
    ok("pbrl", &[&"train", &"dppo", &"--store", &store, &"--reward", &pred, &"-o", &long, &"--steps", &"600", &"--log-every", &"100", &"--hidden", &"64,64", &"--windows", &"64", &"--threads", &"1", &"-q"]);
    let last = lines(&long).pop().unwrap();
    let (top, bottom) = (last["distance_top_half"].as_f64().unwrap(), last["distance_bottom_half"].as_f64().unwrap());
    assert!(top < bottom, "better-scored windows at distance {top}, worse at {bottom}");
    // its policy export is what `pbrl eval` runs in the simulator; --eval logs during training
    let r = super::eval_report(long.as_os_str(), "2");
    assert!((0.0..=1.0).contains(&r["success_rate"].as_f64().unwrap()) && r["episodes"].as_u64() == Some(2), "{r}");
    let evald = d.join("evald");
    ok("pbrl", &[&"train", &"dppo", &"--store", &store, &"--reward", &pred, &"-o", &evald, &"--steps", &"40", &"--hidden", &"32,32", &"--windows", &"16", &"--threads", &"1", &"--eval", &"metaworld:drawer-open-v3", &"--eval-every", &"20", &"--eval-episodes", &"1", &"-q"]);
    let evals = lines(&evald).into_iter().filter(|l| l.get("eval_success").is_some()).count();
    assert_eq!(evals, 2, "an evaluation at steps 20 and 40");
    // an MLP ensemble scores steps, not windows
    let rm = d.join("r.safetensors");
    ok("pbrl", &[&"train", &"reward", &"--store", &store, &"--prefs", &prefs, &"-o", &rm, &"--epochs", &"2", &"--threads", &"1", &"-q"]);
    let o = run("pbrl", &[&"train", &"dppo", &"--store", &store, &"--reward", &rm, &"-o", &d.join("x"), &"--steps", &"10"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.code() == Some(1) && e.contains("not a DPPO predictor"), "{e}");
    assert!(!d.join("x").exists());
}
