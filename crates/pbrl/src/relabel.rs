//! `pbrl relabel`: a store whose reward column is a reward model's scaled r̂.
use anyhow::{Context, Result};
use clap::Args;
use pbrl_store::StoreReader;
use std::path::PathBuf;

/// Flags of `pbrl relabel`.
#[derive(Args)]
pub(crate) struct RelabelArgs {
    /// Trajectory store to relabel (local or s3://…).
    pub(crate) store: PathBuf,
    /// Reward model from `pbrl train reward` (NAME.safetensors with NAME.json beside it). Its
    /// raw r̂ over the store is computed once and kept beside it as NAME.STORE.rhat (4 bytes a
    /// transition), which later runs and relabels of the same model and store read.
    #[arg(long)]
    pub(crate) reward: PathBuf,
    /// Output store (NAME.mcap or a Parquet directory).
    #[arg(short, long)]
    pub(crate) output: PathBuf,
    /// How r̂ is scaled, as `pbrl train` scales it: min-max to [0, 1] over the store, as it
    /// is, or standardised over the store.
    #[arg(long, value_enum, default_value_t = super::train::RewardScaleArg::MinMax)]
    pub(crate) reward_scale: super::train::RewardScaleArg,
    /// Torch threads.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(i32).range(1..))]
    pub(crate) threads: i32,
    /// Overwrite OUTPUT if it exists.
    #[arg(long)]
    pub(crate) force: bool,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

pub(crate) fn run(a: RelabelArgs, quiet: bool) -> Result<()> {
    pbrl_store::check_output_path(&a.output, a.force)?;
    if a.output == a.store {
        anyhow::bail!("{}: input and output are the same path", a.store.display());
    }
    pbrl_learn::configure_cpu(a.threads, false)?;
    let shown = a.store.display().to_string();
    let reader = StoreReader::open(&a.store).with_context(|| format!("failed to open store '{shown}'"))?;
    let model = pbrl_learn::reward::RewardModel::load(&a.reward, tch::Device::Cpu).with_context(|| format!("failed to load reward model '{}'", a.reward.display()))?;
    let total = reader.manifest().transitions;
    let bar = pbrl_cli::bar(2 * total, "{spinner} relabel [{bar:30}] {pos}/{len} transitions, two passes ({per_sec}, {eta})", quiet || a.json);
    let t = std::time::Instant::now();
    let r = pbrl_learn::relabel::relabel(&reader, &shown, &model, &a.reward, a.reward_scale.into(), &a.output, a.force, &mut |_, n| bar.inc(n))
        .with_context(|| format!("failed to relabel '{shown}' into '{}'", a.output.display()))?;
    bar.finish_and_clear();
    let secs = t.elapsed().as_secs_f64();
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "output": r.output, "scaling": r.scaling, "seconds": secs, "peak_rss_bytes": pbrl_cli::peak_rss_bytes() }))?);
    } else {
        outln!(
            "wrote {}: {} episodes, {} transitions, reward = r̂ of {} scaled {:?} (raw r̂ {:.4} .. {:.4}), {:.1} s",
            r.output.path.display(), r.output.episodes, r.output.transitions, a.reward.display(), r.scaling.kind, r.scaling.min, r.scaling.max, secs
        );
    }
    Ok(())
}
