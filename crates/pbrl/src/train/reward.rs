//! `pbrl train reward`: the reward-model ensemble, or the Preference Transformer.
use super::Compute;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use pbrl_learn::reward::{self, RewardConfig, RewardEnsemble, RewardModelFile};
use pbrl_store::StoreReader;
use std::path::PathBuf;

/// Which reward model.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ModelKind {
    /// An ensemble of MLPs r̂(s, a), segment score Σ_t r̂ (paper Table 7; LiRE).
    Mlp,
    /// The Preference Transformer (Kim et al. 2023): a causal transformer over the segment's
    /// (action, state) tokens, segment score an attention-weighted average of its r̂_t;
    /// sizes, AdamW and schedule of the authors' code (docs/agents/preference-transformer.md).
    Transformer,
    /// DPPO's preference predictor (An et al. 2023): the same network with attention both ways
    /// and an MLP head whose mean over the segment is its score, plus the smoothness penalty;
    /// a step's reward is the score of the window ending at it (`pbrl train dppo` ranks them).
    Dppo,
}

/// Flags of `pbrl train reward`.
#[derive(Args)]
#[command(after_help = "\
--model mlp (default): an ensemble of 3 MLPs [obs, action] -> 128 -> 128 -> 128 -> tanh, Adam lr 1e-3, \
batches of 512 pairs (paper Table 7). --model transformer: the Preference Transformer, D 256, 1 block, \
4 heads, preference attention of width 256, dropout 0.1, AdamW (weight decay 1e-4) with the learning \
rate warmed up from 1e-4 to 1e-3 over the first 10 % of steps and cosine-decayed back, batches of 256; \
a step is relabelled with r-hat at the end of the 25-step window ending at it. --model dppo: DPPO's \
predictor (the same sizes and optimiser, attention both ways, head 128 -> 1 averaged over the segment, \
smoothness penalty nu·mean(S(w) - S(w'))² on windows w' moved round(N(0,1)·M) steps; docs/agents/dppo.md), \
for `pbrl train dppo`. All: Bradley-Terry \
loss with soft labels (ties 0.5); accuracy on --holdout pairs. Any agent's --reward takes either.")]
pub(crate) struct RewardArgs {
    /// Trajectory store the preference set was sampled from (local or s3://…, as for
    /// `train pvo --store`).
    #[arg(long)]
    pub(crate) store: PathBuf,
    /// Preference set (from `pbrl-data pairs`).
    #[arg(long)]
    pub(crate) prefs: PathBuf,
    /// Output weights (NAME.safetensors); NAME.json beside it holds the configuration.
    #[arg(short, long)]
    pub(crate) output: PathBuf,
    /// The model.
    #[arg(long, value_enum, default_value_t = ModelKind::Mlp)]
    pub(crate) model: ModelKind,
    /// Passes over the training pairs.
    #[arg(long, default_value_t = 300)]
    pub(crate) epochs: usize,
    /// Ensemble members.
    #[arg(long, default_value_t = 3)]
    pub(crate) ensemble: usize,
    /// Pairs per gradient step (default 512 for mlp, 256 for transformer).
    #[arg(long)]
    pub(crate) batch: Option<usize>,
    /// Learning rate (default 1e-3 for mlp; for transformer 1e-4, the schedule's start and end).
    #[arg(long)]
    pub(crate) lr: Option<f64>,
    /// Transformer: embedding width.
    #[arg(long, default_value_t = 256)]
    pub(crate) embd: i64,
    /// Transformer: blocks.
    #[arg(long, default_value_t = 1)]
    pub(crate) layers: usize,
    /// Transformer: attention heads.
    #[arg(long, default_value_t = 4)]
    pub(crate) heads: i64,
    /// Transformer: width of the preference attention's queries and keys.
    #[arg(long, default_value_t = 256)]
    pub(crate) pref_dim: i64,
    /// Transformer: dropout.
    #[arg(long, default_value_t = 0.1)]
    pub(crate) dropout: f64,
    /// Transformer: AdamW weight decay.
    #[arg(long, default_value_t = 1e-4)]
    pub(crate) weight_decay: f64,
    /// Transformer: steps of context behind each relabelled step.
    #[arg(long, default_value_t = 25)]
    pub(crate) window: usize,
    /// DPPO: weight nu of the smoothness penalty (the authors pass it per task and record none;
    /// 1 here).
    #[arg(long, default_value_t = 1.0)]
    pub(crate) smooth_weight: f64,
    /// DPPO: std M, in steps, of the time shift between a smoothness pair's windows (5 here,
    /// a fifth of the 25-step segments).
    #[arg(long, default_value_t = 5.0)]
    pub(crate) smooth_sigma: f64,
    /// Hidden layer widths.
    #[arg(long, value_delimiter = ',', default_values_t = vec![128i64, 128, 128])]
    pub(crate) hidden: Vec<i64>,
    /// Fraction of pairs held out for the accuracy report.
    #[arg(long, default_value_t = 0.1)]
    pub(crate) holdout: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    #[command(flatten)]
    pub(crate) compute: Compute,
    /// Overwrite OUTPUT if it exists.
    #[arg(long)]
    pub(crate) force: bool,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

pub(crate) fn run(a: RewardArgs, quiet: bool) -> Result<()> {
    if a.output.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        bail!("{}: the output must end in .safetensors", a.output.display());
    }
    let json_path = a.output.with_extension("json");
    pbrl_store::check_output_path(&a.output, a.force)?;
    pbrl_store::check_output_path(&json_path, a.force)?;
    if !(0.0..1.0).contains(&a.holdout) {
        bail!("--holdout must be in [0, 1), got {}", a.holdout);
    }
    if a.ensemble == 0 || a.hidden.iter().any(|&h| h <= 0) {
        bail!("--ensemble and every --hidden width must be at least 1");
    }
    if a.batch == Some(0) || a.lr.is_some_and(|l| !(l.is_finite() && l > 0.0)) {
        bail!("--batch must be at least 1 and --lr a positive number");
    }
    let device = a.compute.apply()?;
    let reader = StoreReader::open(&a.store).with_context(|| format!("failed to open store '{}'", a.store.display()))?;
    let (meta, rows) = reward::load_prefs(&reader, &a.prefs).with_context(|| format!("failed to read preference set '{}'", a.prefs.display()))?;
    if a.model != ModelKind::Mlp {
        return run_transformer(&a, &reader, meta, &rows, &json_path, quiet);
    }
    let m = reader.manifest();
    let cfg = RewardConfig { ensemble: a.ensemble, hidden: a.hidden.clone(), epochs: a.epochs, batch: a.batch.unwrap_or(512), lr: a.lr.unwrap_or(1e-3), seed: a.seed, holdout: a.holdout };
    let ens = RewardEnsemble::new(m.obs_dim, m.action_dim, m.obs_mean.clone(), m.obs_std.clone(), &cfg, device);
    let pairs = ens.pair_tensors(&reader, &rows).with_context(|| format!("failed to read the segments of '{}' from '{}'", a.prefs.display(), a.store.display()))?;
    let bar = pbrl_cli::bar((a.epochs * a.ensemble) as u64, "{spinner} reward model [{bar:30}] {pos}/{len} epochs ({per_sec}, {eta}) {msg}", quiet || a.json);
    let t = std::time::Instant::now();
    let report = reward::train(&ens, &pairs, &cfg, &mut |k, _, loss| {
        bar.set_message(format!("member {k} loss {loss:.4}"));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    // Write both files under temporary names, then rename: never a half-written model.
    let tmp_w = a.output.with_extension("safetensors.tmp");
    let tmp_j = json_path.with_extension("json.tmp");
    let file = RewardModelFile {
        format: "pbrl-reward-model".into(),
        input: "concat((obs - obs_mean) / (obs_std + obs_std_eps), action)".into(),
        hidden: cfg.hidden.clone(),
        ensemble: cfg.ensemble,
        obs_dim: m.obs_dim,
        action_dim: m.action_dim,
        obs_mean: m.obs_mean.clone(),
        obs_std: m.obs_std.clone(),
        obs_std_eps: reward::OBS_STD_EPS,
        config: cfg,
        report: report.clone(),
        prefs: meta,
    };
    let result = (|| -> Result<()> {
        ens.save_weights(&tmp_w)?;
        std::fs::write(&tmp_j, serde_json::to_string_pretty(&file)?)?;
        std::fs::rename(&tmp_w, &a.output)?;
        std::fs::rename(&tmp_j, &json_path)?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp_w);
        let _ = std::fs::remove_file(&tmp_j);
        return Err(e).with_context(|| format!("failed to write '{}'", a.output.display()));
    }
    let secs = t.elapsed().as_secs_f64();
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "output": a.output, "report": report, "seconds": secs }))?);
    } else {
        let pct = |v: Option<f64>| v.map(|x| format!("{:.1}%", 100.0 * x)).unwrap_or_else(|| "n/a".into());
        outln!(
            "wrote {}: {} members, accuracy train {} ({} pairs), held-out {} ({} pairs), {:.1} s",
            a.output.display(),
            file.ensemble,
            pct(report.train_accuracy),
            report.train_pairs,
            pct(report.heldout_accuracy),
            report.heldout_pairs,
            secs
        );
    }
    Ok(())
}

/// Writes `NAME.safetensors` and `NAME.json` under temporary names, then renames both.
fn write_model(output: &std::path::Path, json_path: &std::path::Path, weights: &dyn Fn(&std::path::Path) -> pbrl_learn::Result<()>, json: &str) -> Result<()> {
    let tmp_w = output.with_extension("safetensors.tmp");
    let tmp_j = json_path.with_extension("json.tmp");
    let result = (|| -> Result<()> {
        weights(&tmp_w)?;
        std::fs::write(&tmp_j, json)?;
        std::fs::rename(&tmp_w, output)?;
        std::fs::rename(&tmp_j, json_path)?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp_w);
        let _ = std::fs::remove_file(&tmp_j);
        return Err(e).with_context(|| format!("failed to write '{}'", output.display()));
    }
    Ok(())
}

fn run_transformer(a: &RewardArgs, reader: &StoreReader, meta: pbrl_pairs::prefs::PrefsMeta, rows: &[pbrl_pairs::prefs::PrefRow], json_path: &std::path::Path, quiet: bool) -> Result<()> {
    use pbrl_learn::preference_transformer::{self as pt, PreferenceTransformer, PtConfig};
    if !(0.0..1.0).contains(&a.dropout) || !(a.weight_decay.is_finite() && a.weight_decay >= 0.0) || a.window == 0 {
        bail!("--dropout must be in [0, 1), --weight-decay finite and >= 0, --window at least 1");
    }
    let m = reader.manifest();
    let base = if a.model == ModelKind::Dppo {
        if !(a.smooth_weight.is_finite() && a.smooth_weight >= 0.0 && a.smooth_sigma.is_finite() && a.smooth_sigma >= 0.0) {
            bail!("--smooth-weight and --smooth-sigma must be finite and >= 0");
        }
        PtConfig::dppo(a.smooth_weight, a.smooth_sigma)
    } else {
        PtConfig::default()
    };
    let cfg = PtConfig {
        embd: a.embd,
        layers: a.layers,
        heads: a.heads,
        pref_dim: a.pref_dim,
        dropout: a.dropout,
        lr: a.lr.unwrap_or(1e-4),
        weight_decay: a.weight_decay,
        batch: a.batch.unwrap_or(256),
        epochs: a.epochs,
        seed: a.seed,
        holdout: a.holdout,
        window: a.window,
        ..base
    };
    let model = PreferenceTransformer::new(m.obs_dim, m.action_dim, &cfg, tch::Device::Cpu)?;
    let (sa, sb) = model.pair_segments(reader, rows).with_context(|| format!("failed to read the segments of '{}' from '{}'", a.prefs.display(), a.store.display()))?;
    let y = tch::Tensor::from_slice(&rows.iter().map(|r| r.label).collect::<Vec<f32>>());
    let smooth = if cfg.smooth_weight > 0.0 {
        let len = rows.first().map_or(cfg.window as u32, |r| r.length);
        Some(model.smoothness_pairs(reader, len, (4 * rows.len()).max(2000), cfg.smooth_sigma, cfg.seed).context("failed to draw the smoothness pairs")?)
    } else {
        None
    };
    let kind = if a.model == ModelKind::Dppo { "dppo predictor" } else { "preference transformer" };
    let bar = pbrl_cli::bar(a.epochs as u64, &format!("{{spinner}} {kind} [{{bar:30}}] {{pos}}/{{len}} epochs ({{per_sec}}, {{eta}}) {{msg}}"), quiet || a.json);
    let t = std::time::Instant::now();
    let report = pt::train(&model, &sa, &sb, &y, smooth.as_ref(), &mut |_, loss| {
        bar.set_message(format!("loss {loss:.4}"));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let file = reward::TransformerModelFile {
        format: "pbrl-reward-model".into(),
        model: reward::TRANSFORMER_MODEL.into(),
        input: "raw observations and actions clipped to ±0.999, tokens (a_1, s_1, ..., a_T, s_T), timesteps 1..T".into(),
        obs_dim: m.obs_dim,
        action_dim: m.action_dim,
        config: cfg,
        report: serde_json::to_value(&report)?,
        prefs: serde_json::to_value(&meta)?,
    };
    write_model(&a.output, json_path, &|p| model.save_weights(p), &serde_json::to_string_pretty(&file)?)?;
    let secs = t.elapsed().as_secs_f64();
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "output": a.output, "model": reward::TRANSFORMER_MODEL, "report": report, "seconds": secs }))?);
    } else {
        let pct = |v: Option<f64>| v.map(|x| format!("{:.1}%", 100.0 * x)).unwrap_or_else(|| "n/a".into());
        outln!("wrote {}: {kind}, accuracy train {} ({} pairs), held-out {} ({} pairs), {:.1} s", a.output.display(), pct(report.train_accuracy), report.train_pairs, pct(report.heldout_accuracy), report.heldout_pairs, secs);
    }
    Ok(())
}
