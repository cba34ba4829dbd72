//! `pbrl eval-reward`: a reward model's accuracy on a preference set of its store.
use anyhow::{bail, Context, Result};
use clap::Args;
use pbrl_store::StoreReader;
use std::path::PathBuf;

/// Flags of `pbrl eval-reward`.
#[derive(Args)]
pub(crate) struct EvalRewardArgs {
    /// Trajectory store the preference set was sampled from.
    #[arg(long)]
    pub(crate) store: PathBuf,
    /// Reward model from `pbrl train reward` (NAME.safetensors with NAME.json beside it).
    #[arg(long)]
    pub(crate) reward: PathBuf,
    /// Preference set to score it on (e.g. uniform test pairs none of the models saw).
    #[arg(long)]
    pub(crate) prefs: PathBuf,
    /// Torch threads.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(i32).range(1..))]
    pub(crate) threads: i32,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

pub(crate) fn run(a: EvalRewardArgs) -> Result<()> {
    pbrl_learn::configure_cpu(a.threads, false)?;
    let reader = StoreReader::open(&a.store).with_context(|| format!("failed to open store '{}'", a.store.display()))?;
    let model = pbrl_learn::reward::RewardModel::load(&a.reward, tch::Device::Cpu).with_context(|| format!("failed to load reward model '{}'", a.reward.display()))?;
    let m = reader.manifest();
    if model.dims() != (m.obs_dim, m.action_dim) {
        bail!("{}: the reward model is for obs/action {}/{}, the store has {}/{}", a.reward.display(), model.dims().0, model.dims().1, m.obs_dim, m.action_dim);
    }
    let (_, rows) = pbrl_learn::reward::load_prefs(&reader, &a.prefs).with_context(|| format!("failed to read preference set '{}'", a.prefs.display()))?;
    let accuracy = model.accuracy_on(&reader, &rows).with_context(|| format!("failed to read the segments of '{}'", a.prefs.display()))?;
    let ties = rows.iter().filter(|r| r.label == 0.5).count();
    if a.json {
        outln!("{}", serde_json::json!({ "accuracy": accuracy, "pairs": rows.len(), "ties": ties }));
    } else {
        let acc = accuracy.map(|x| format!("{:.1}%", 100.0 * x)).unwrap_or_else(|| "n/a (every pair a tie)".into());
        outln!("{} on {}: accuracy {acc} on {} pairs ({ties} ties left out)", a.reward.display(), a.prefs.display(), rows.len());
    }
    Ok(())
}
