//! `pbrl train dppo`.
use super::{Learn, TrainArgs};
use anyhow::{bail, Context, Result};
use clap::Args;

/// Flags of `pbrl train dppo`. Defaults are the authors' (snu-mllab/DPPO `train.py`,
/// `learner.py`; docs/agents/dppo.md): λ 1, τ 0.1, Adam 3e-4 constant, 256 windows per batch;
/// π is a tanh MLP of --hidden (the authors': 256,256). `--reward` must be a DPPO predictor
/// (`pbrl train reward --model dppo`): the run ranks windows by its score of each; `--batch`
/// (transitions) is not used.
#[derive(Args)]
pub(crate) struct DppoArgs {
    #[command(flatten)]
    pub(crate) common: TrainArgs,
    /// The DPPO preference predictor (`pbrl train reward --model dppo`; NAME.json beside it).
    #[arg(long)]
    pub(crate) reward: std::path::PathBuf,
    /// Conservatism lambda: the weight on the distance to the less preferred window.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) lambda: f64,
    /// Distance temperature tau: x = D / tau.
    #[arg(long, default_value_t = 0.1)]
    pub(crate) dist_temperature: f64,
    /// Windows per batch (every pair of them is ranked).
    #[arg(long, default_value_t = 256)]
    pub(crate) windows: usize,
    /// Steps per window (the predictor scored windows of its own --window length).
    #[arg(long, default_value_t = 25)]
    pub(crate) segment_len: u32,
}

pub(crate) fn run(a: DppoArgs, quiet: bool) -> Result<()> {
    if a.windows < 2 || a.segment_len == 0 {
        bail!("--windows must be at least 2 and --segment-len at least 1");
    }
    if !(a.lambda.is_finite() && a.lambda >= 0.0) || !(a.dist_temperature.is_finite() && a.dist_temperature > 0.0) {
        bail!("--lambda must be finite and >= 0, --dist-temperature positive");
    }
    let c = &a.common;
    let reward = &a.reward;
    // the predictor's own record says whether it scores windows
    let json = reward.with_extension("json");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).with_context(|| format!("cannot read '{}'", json.display()))?).with_context(|| format!("{}: invalid JSON", json.display()))?;
    if v["config"]["window_score"] != true {
        bail!("{}: not a DPPO predictor (train one with `pbrl train reward --model dppo`): DPPO ranks windows by a predictor's score of each", reward.display());
    }
    let window = v["config"]["window"].as_u64().unwrap_or(0);
    if window != a.segment_len as u64 {
        bail!("--segment-len {} differs from the predictor's window of {window} steps (its scores are of windows that long)", a.segment_len);
    }
    let cfg = pbrl_learn::agents::dppo::DppoConfig { lambda: a.lambda, dist_temperature: a.dist_temperature, lr: c.lr, hidden: c.hidden.clone(), windows: a.windows, segment_len: a.segment_len, adam_eps: 1e-8 };
    super::train_agent(a.common, Learn::Model(a.reward.clone()), quiet, "DPPO", |od, ad, device| pbrl_learn::agents::dppo::Dppo::new(od, ad, cfg, device))
}
