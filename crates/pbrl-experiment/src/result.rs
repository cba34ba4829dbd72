//! What a finished run left (`RUN_DIR/result.json`) and its evaluation curve: what the
//! runner writes and the report, the plots and the archive read.
use crate::health::Health;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One evaluation point of a run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EvalPoint {
    /// Gradient steps done.
    pub step: u64,
    /// Success rate (Meta-World).
    pub success: f64,
    /// Mean return.
    pub episode_return: f64,
}

/// What a finished run left, as `RUN_DIR/result.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunResult {
    /// Dataset name.
    pub dataset: String,
    /// Evaluation environment.
    pub env: String,
    /// Label count.
    pub labels: usize,
    /// `iql` or `pvo`.
    pub algorithm: String,
    /// Seed.
    pub seed: u64,
    /// Gradient steps.
    pub steps: u64,
    /// Success rate at the last evaluation (after the last step).
    pub final_success: f64,
    /// Best success rate over the evaluations.
    pub best_success: f64,
    /// Mean return at the last evaluation.
    pub final_return: f64,
    /// Best mean return over the evaluations.
    pub best_return: f64,
    /// Held-out preference accuracy of the run's reward model.
    pub reward_heldout_accuracy: Option<f64>,
    /// Seconds the training process of this run took (the last part only when resumed;
    /// estimated from its logged steps/s when it finished while no runner was there).
    pub wall_seconds: f64,
    /// Whether the run was continued from a checkpoint.
    pub resumed: bool,
    /// Every evaluation, in step order.
    pub curve: Vec<EvalPoint>,
    /// The run's health summary (among it, where its critic left the range every value of
    /// its reward lies in), read from the run directory's `metrics.jsonl` and `config.json`
    /// whenever the result is (so archived runs have it too); not part of `result.json`.
    #[serde(skip)]
    pub health: Option<Health>,
    /// The SHA-256 of the manifest of the store the run trained on (its `config.json`'s
    /// `store_manifest_sha256`), read whenever the result is: two runs of one dataset with
    /// different ones trained on different data (a store made again elsewhere); not part of
    /// `result.json`.
    #[serde(skip)]
    pub store_manifest_sha256: Option<String>,
    /// The content hash of that store's data (`store_content_sha256`: stores written since
    /// 2026-12-25 record one), which two makings of the same data share; not part of
    /// `result.json`.
    #[serde(skip)]
    pub store_content_sha256: Option<String>,
}

/// The `store_manifest_sha256` and `store_content_sha256` of the run in `run_dir` (from its
/// `config.json`), where it records them.
pub fn read_store_shas(run_dir: &Path) -> (Option<String>, Option<String>) {
    let Some(v) = std::fs::read_to_string(run_dir.join("config.json")).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok()) else { return (None, None) };
    let get = |k: &str| v[k].as_str().map(str::to_string);
    (get("store_manifest_sha256"), get("store_content_sha256"))
}

/// Evaluations logged in a run's `metrics.jsonl`.
pub fn read_curve(run_dir: &Path) -> Result<Vec<EvalPoint>> {
    let path = run_dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::Io(path.clone(), e))?;
    let mut curve = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| Error::Run(format!("{}:{}: {e}", path.display(), i + 1)))?;
        if let (Some(step), Some(success), Some(ret)) = (v["step"].as_u64(), v["eval_success"].as_f64(), v["eval_return"].as_f64()) {
            curve.push(EvalPoint { step, success, episode_return: ret });
        }
    }
    Ok(curve)
}
