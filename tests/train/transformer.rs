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
