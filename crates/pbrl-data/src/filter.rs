use crate::progress::transitions_bar;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use pbrl_store::{StoreKind, StoreReader, StoreWriter, StoreWriterOptions};
use std::collections::BTreeSet;
use std::path::PathBuf;

#[derive(Clone, Copy, ValueEnum)]
pub enum FilterTo {
    /// Parquet store directory.
    Parquet,
    /// One MCAP file.
    Mcap,
}

/// Flags of `pbrl-data filter`.
#[derive(Args)]
#[command(after_long_help = r#"The predicate is SQL over the episodes table (the columns episode_id, source,
length, "return", success, terminated, truncated), as in `pbrl-data query`. Episodes keep
their ids, sources and data bit for bit; the manifest's statistics are recomputed and the
predicate is recorded under "filters".

Examples:
  pbrl-data filter dial.parquet --where "source = 'expert' AND success" -o expert-ok.parquet
  pbrl-data filter dial.parquet --where "\"return\" > 1000" -o high.parquet
  pbrl-data filter dial.parquet --where "episode_id % 10 = 0" -o tenth.mcap

With mix: `filter` selects by content, `mix` draws an exact expert/random composition; to mix
only successful experts, filter first, then mix the filtered store:
  pbrl-data filter pool.parquet --where "success" -o ok.parquet
  pbrl-data mix --expert ok.parquet --random random.parquet --random-ratio 0.25 -o mix.parquet
"#)]
pub struct FilterArgs {
    /// The store to filter (Parquet directory or MCAP file).
    pub store: PathBuf,
    /// SQL predicate over the episodes table; the episodes for which it holds are kept.
    #[arg(long = "where", value_name = "PREDICATE")]
    pub predicate: String,
    /// Output store: NAME.mcap, or a directory for the Parquet flavour.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Output flavour (default: from the output name).
    #[arg(long, value_enum)]
    pub to: Option<FilterTo>,
    /// Overwrite OUTPUT if it exists.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: FilterArgs, quiet: bool) -> Result<()> {
    let shown = args.store.display().to_string();
    pbrl_store::check_output_path(&args.output, args.force)?;
    if args.output == args.store {
        bail!("{shown}: input and output are the same path");
    }
    let reader = StoreReader::open(&args.store).with_context(|| format!("failed to open store '{shown}'"))?;
    let keep: BTreeSet<u64> = pbrl_query::matching_episodes(&reader, &args.store, &args.predicate).with_context(|| format!("failed to filter '{shown}'"))?.into_iter().collect();
    if keep.is_empty() {
        bail!("{shown}: the predicate matches no episode ({})", args.predicate);
    }
    let m = reader.manifest();
    let mut opts = StoreWriterOptions::new(m.obs_dim, m.action_dim).with_env(m.env.clone()).with_force(args.force).with_allow_non_finite(true).with_sources(m.sources.clone()).with_sim_state(m.sim_state.clone()).with_frames(m.frames.clone());
    opts.extra = m.extra.clone();
    let mut filters = opts.extra.remove("filters").and_then(|v| v.as_array().cloned()).unwrap_or_default();
    filters.push(serde_json::json!({
        "input": shown,
        "manifest_sha256": pbrl_pairs::prefs::manifest_sha256(m),
        "predicate": args.predicate,
        "episodes": keep.len(),
        "of": reader.index().len(),
    }));
    opts.extra.insert("filters".into(), serde_json::Value::Array(filters));
    let kind = match args.to {
        Some(FilterTo::Parquet) => StoreKind::Parquet,
        Some(FilterTo::Mcap) => StoreKind::Mcap,
        None => StoreKind::for_output(&args.output),
    };
    let mut w = StoreWriter::create_kind(&args.output, kind, opts).with_context(|| format!("failed to create '{}'", args.output.display()))?;
    let bar = transitions_bar(quiet || args.json, Some(m.transitions));
    bar.set_message("filter");
    for ep in reader.episodes()? {
        let ep = ep.with_context(|| format!("failed to read '{shown}'"))?;
        bar.inc(ep.len() as u64);
        if keep.contains(&ep.episode_id) {
            w.write_episode(&ep).with_context(|| format!("failed to write '{}'", args.output.display()))?;
        }
    }
    bar.finish_and_clear();
    let summary = w.finish().with_context(|| format!("failed to finish '{}'", args.output.display()))?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "output": summary, "of": reader.index().len() }))?);
    } else {
        outln!("wrote {}: {} of {} episodes, {} transitions", summary.path.display(), summary.episodes, reader.index().len(), summary.transitions);
    }
    Ok(())
}
