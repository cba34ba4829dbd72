//! `pbrl select`: which pairs to ask, chosen by the reward ensemble's disagreement.
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use pbrl_pairs::prefs::{PairsOptions, PrefSet};
use pbrl_pairs::segments::StartMode;
use pbrl_pairs::teacher::{self, Teacher};
use pbrl_store::StoreReader;
use std::path::PathBuf;

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum SelectBy {
    /// The pairs on which the ensemble's members disagree most (variance of their
    /// preference probabilities, as B-Pref and PEBBLE select queries).
    Disagreement,
    /// The first N pairs of the pool: uniform, the baseline.
    Uniform,
}

/// Flags of `pbrl select`.
#[derive(Args)]
pub(crate) struct SelectArgs {
    /// Trajectory store the pairs are drawn from.
    #[arg(long)]
    pub(crate) store: PathBuf,
    /// Reward-model ensemble from `pbrl train reward` on this store (at least two members).
    #[arg(long)]
    pub(crate) reward: PathBuf,
    /// Pairs to select.
    #[arg(short = 'n', long = "pairs")]
    pub(crate) pairs: usize,
    /// Output preference set (Parquet): the selected pairs (after --add-to's, if given),
    /// labelled by the oracle teacher, which stands in for a person here.
    #[arg(short, long)]
    pub(crate) output: PathBuf,
    /// Uniformly drawn candidate pairs to choose from (default: 10 × --pairs).
    #[arg(long)]
    pub(crate) pool: Option<usize>,
    /// How to choose.
    #[arg(long, value_enum, default_value_t = SelectBy::Disagreement)]
    pub(crate) by: SelectBy,
    /// A preference set of this store (e.g. the uniform labels the reward model was trained
    /// on) that the output starts with.
    #[arg(long)]
    pub(crate) add_to: Option<PathBuf>,
    /// Steps per segment (--add-to's length when given).
    #[arg(long, default_value_t = pbrl_pairs::prefs::DEFAULT_SEGMENT_LEN)]
    pub(crate) segment_len: u32,
    /// The oracle's tie threshold (default: the task's, as `pbrl-data pairs`).
    #[arg(long)]
    pub(crate) tie_threshold: Option<f64>,
    /// Seed of the pool's draw.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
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

pub(crate) fn run(a: SelectArgs, _quiet: bool) -> Result<()> {
    pbrl_store::check_output_path(&a.output, a.force)?;
    if a.pairs == 0 {
        bail!("--pairs must be at least 1");
    }
    let pool = a.pool.unwrap_or(10 * a.pairs);
    if pool < a.pairs {
        bail!("--pool ({pool}) must be at least --pairs ({})", a.pairs);
    }
    pbrl_learn::configure_cpu(a.threads, false)?;
    let shown = a.store.display().to_string();
    let reader = StoreReader::open(&a.store).with_context(|| format!("failed to open store '{shown}'"))?;
    let loaded = pbrl_learn::reward::RewardModel::load(&a.reward, tch::Device::Cpu).with_context(|| format!("failed to load reward model '{}'", a.reward.display()))?;
    let Some(model) = loaded.ensemble() else {
        bail!("{}: query selection by disagreement needs the MLP ensemble, and this is a Preference Transformer", a.reward.display());
    };
    let m = reader.manifest();
    if (model.obs_dim, model.action_dim) != (m.obs_dim, m.action_dim) {
        bail!("{}: the reward model is for obs/action {}/{}, the store has {}/{}", a.reward.display(), model.obs_dim, model.action_dim, m.obs_dim, m.action_dim);
    }
    if a.by == SelectBy::Disagreement && model.stores.len() < 2 {
        bail!("{}: one member cannot disagree with itself (train the reward model with --ensemble 2 or more)", a.reward.display());
    }
    let base = match &a.add_to {
        Some(p) => Some(pbrl_learn::reward::load_prefs(&reader, p).with_context(|| format!("failed to read preference set '{}'", p.display()))?),
        None => None,
    };
    let segment_len = match base.as_ref().and_then(|(_, rows)| rows.first()) {
        Some(r) => r.length,
        None => a.segment_len,
    };
    let tie = a.tie_threshold.unwrap_or_else(|| teacher::default_tie_threshold(m.env.as_deref(), segment_len));
    let opts = PairsOptions { pairs: pool as u64, segment_len, start_mode: StartMode::Uniform, teacher: Teacher::Oracle { tie_threshold: tie }, seed: a.seed, distinct: false, embed: false };
    let drawn = pbrl_pairs::prefs::sample_preferences(&reader, &shown, &opts).with_context(|| format!("failed to draw pairs from '{shown}'"))?;
    let scores = pbrl_learn::select::disagreement(&model, &reader, &drawn.rows).with_context(|| format!("failed to score the pairs of '{shown}'"))?;
    let chosen: Vec<usize> = match a.by {
        SelectBy::Disagreement => pbrl_learn::select::most_disagreed(&scores, a.pairs),
        SelectBy::Uniform => (0..a.pairs.min(drawn.rows.len())).collect(),
    };
    let mean = |idx: &mut dyn Iterator<Item = usize>| -> f64 {
        let v: Vec<f64> = idx.map(|i| scores[i]).collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let (pool_mean, chosen_mean) = (mean(&mut (0..scores.len())), mean(&mut chosen.iter().copied()));
    let mut rows = base.as_ref().map(|(_, r)| r.clone()).unwrap_or_default();
    let first_id = rows.iter().map(|r| r.pair_id + 1).max().unwrap_or(0);
    for (k, &i) in chosen.iter().enumerate() {
        let mut r = drawn.rows[i].clone();
        r.pair_id = first_id + k as u64;
        rows.push(r);
    }
    let mut meta = drawn.meta.clone();
    meta.requested = rows.len() as u64;
    meta.pairs = rows.len() as u64;
    let set = PrefSet { rows, meta, embedded: None, teacher_name: drawn.teacher_name.clone() };
    pbrl_pairs::prefs::write_prefs(&a.output, &set, a.force).with_context(|| format!("failed to write '{}'", a.output.display()))?;
    let base_n = base.as_ref().map_or(0, |(_, r)| r.len());
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "output": a.output, "pairs": set.rows.len(), "base": base_n, "selected": chosen.len(), "pool": drawn.rows.len(), "by": match a.by { SelectBy::Disagreement => "disagreement", SelectBy::Uniform => "uniform" }, "mean_disagreement_selected": chosen_mean, "mean_disagreement_pool": pool_mean }))?);
    } else {
        outln!("wrote {}: {} pairs ({base_n} given, {} selected of {} drawn); mean disagreement {:.4} selected, {:.4} in the pool", a.output.display(), set.rows.len(), chosen.len(), drawn.rows.len(), chosen_mean, pool_mean);
    }
    Ok(())
}
