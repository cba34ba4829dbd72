use crate::progress::transitions_bar;
use anyhow::{Context, Result};
use clap::Args;
use pbrl_ingest::{open_source, Format, IngestOptions, SourceInfo};
use pbrl_store::{EpisodeMeta, StoreReader};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Flags of `pbrl-data inspect`.
#[derive(Args)]
pub struct InspectArgs {
    /// A pbrl store, or any input `convert` reads (summarised without writing anything).
    pub path: PathBuf,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Environment id, for inputs whose boundaries depend on the episode length.
    #[arg(long)]
    pub env: Option<String>,
    /// Episode length for the fixed-length fallback of raw inputs.
    #[arg(long)]
    pub episode_len: Option<usize>,
}

#[derive(Serialize)]
struct Range3 {
    min: f64,
    mean: f64,
    max: f64,
}

#[derive(Serialize)]
struct LengthSummary {
    min: u32,
    median: u32,
    mean: f64,
    max: u32,
}

#[derive(Serialize)]
struct SourceSummary {
    episodes: u64,
    transitions: u64,
    return_mean: f64,
    success_rate: Option<f64>,
}

#[derive(Serialize)]
struct Summary {
    path: String,
    kind: String,
    env: Option<String>,
    obs_dim: usize,
    action_dim: usize,
    episodes: u64,
    transitions: u64,
    length: Option<LengthSummary>,
    #[serde(rename = "return")]
    episode_return: Option<Range3>,
    success_rate: Option<f64>,
    episodes_with_success_flag: u64,
    terminated: u64,
    truncated: u64,
    sources: BTreeMap<String, SourceSummary>,
    inputs: Vec<SourceInfo>,
    #[serde(skip_serializing_if = "Option::is_none")]
    obs_mean: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    obs_std: Option<Vec<f64>>,
}

fn summarise(path: String, kind: String, env: Option<String>, dims: (usize, usize), index: &[EpisodeMeta], inputs: Vec<SourceInfo>) -> Summary {
    let n = index.len();
    let transitions: u64 = index.iter().map(|e| e.length as u64).sum();
    let length = (n > 0).then(|| {
        let mut l: Vec<u32> = index.iter().map(|e| e.length).collect();
        l.sort_unstable();
        LengthSummary { min: l[0], median: l[n / 2], mean: transitions as f64 / n as f64, max: l[n - 1] }
    });
    let episode_return = (n > 0).then(|| {
        let r = index.iter().map(|e| e.episode_return);
        Range3 {
            min: r.clone().fold(f64::INFINITY, f64::min),
            mean: r.clone().sum::<f64>() / n as f64,
            max: r.fold(f64::NEG_INFINITY, f64::max),
        }
    });
    let flagged: Vec<bool> = index.iter().filter_map(|e| e.success).collect();
    let rate = |v: &[bool]| (!v.is_empty()).then(|| v.iter().filter(|&&b| b).count() as f64 / v.len() as f64);
    let mut sources: BTreeMap<String, (u64, u64, f64, Vec<bool>)> = BTreeMap::new();
    for e in index {
        let s = sources.entry(e.source.clone()).or_default();
        s.0 += 1;
        s.1 += e.length as u64;
        s.2 += e.episode_return;
        if let Some(b) = e.success {
            s.3.push(b);
        }
    }
    Summary {
        path,
        kind,
        env,
        obs_dim: dims.0,
        action_dim: dims.1,
        episodes: n as u64,
        transitions,
        length,
        episode_return,
        success_rate: rate(&flagged),
        episodes_with_success_flag: flagged.len() as u64,
        terminated: index.iter().filter(|e| e.terminated).count() as u64,
        truncated: index.iter().filter(|e| e.truncated).count() as u64,
        sources: sources
            .into_iter()
            .map(|(k, (e, t, r, s))| (k, SourceSummary { episodes: e, transitions: t, return_mean: r / e as f64, success_rate: rate(&s) }))
            .collect(),
        inputs,
        obs_mean: None,
        obs_std: None,
    }
}

pub fn run(args: InspectArgs, quiet: bool) -> Result<()> {
    let p = &args.path;
    let shown = p.display().to_string();
    let format = Format::detect(p).with_context(|| format!("failed to inspect '{shown}'"))?;
    let summary = match format {
        Format::Parquet | Format::Mcap => {
            let r = StoreReader::open(p).with_context(|| format!("failed to open store '{shown}'"))?;
            let m = r.manifest();
            let mut s = summarise(shown.clone(), format!("pbrl {} store", format.name()), m.env.clone(), (m.obs_dim, m.action_dim), r.index(), m.sources.clone());
            s.obs_mean = Some(m.obs_mean.clone());
            s.obs_std = Some(m.obs_std.clone());
            s
        }
        _ => {
            let opts = IngestOptions { env: args.env.clone(), episode_len: args.episode_len, ..Default::default() };
            let mut src = open_source(p, Some(format), &opts).with_context(|| format!("failed to read '{shown}'"))?;
            let mut index = Vec::new();
            let mut row = 0u64;
            let bar = transitions_bar(quiet || args.json, None);
            let info = src
                .stream(0, &mut |ep| {
                    bar.inc(ep.len() as u64);
                    index.push(ep.meta(row));
                    row += ep.len() as u64;
                    Ok(())
                })
                .with_context(|| format!("failed to read '{shown}'"))?;
            bar.finish_and_clear();
            summarise(shown.clone(), format.name().into(), args.env.clone().or(src.env()), src.dims(), &index, vec![info])
        }
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_human(&summary);
    }
    Ok(())
}

fn print_human(s: &Summary) {
    println!("{}  ({})", s.path, s.kind);
    println!("  env          {}", s.env.as_deref().unwrap_or("(not recorded)"));
    println!("  episodes     {}", s.episodes);
    println!("  transitions  {}", s.transitions);
    println!("  obs_dim      {}    action_dim {}", s.obs_dim, s.action_dim);
    if let Some(l) = &s.length {
        println!("  length       min {}  median {}  mean {:.1}  max {}", l.min, l.median, l.mean, l.max);
    }
    if let Some(r) = &s.episode_return {
        println!("  return       min {:.3}  mean {:.3}  max {:.3}", r.min, r.mean, r.max);
    }
    match s.success_rate {
        Some(r) => println!("  success      {:.3}  ({} episodes with a success flag)", r, s.episodes_with_success_flag),
        None => println!("  success      (not recorded)"),
    }
    println!("  ends         {} terminated, {} truncated", s.terminated, s.truncated);
    println!("  sources");
    for (name, src) in &s.sources {
        let succ = src.success_rate.map(|r| format!("  success {r:.3}")).unwrap_or_default();
        println!("    {name:<24} {:>7} episodes {:>10} transitions  return mean {:.3}{succ}", src.episodes, src.transitions, src.return_mean);
    }
    println!("  inputs");
    for i in &s.inputs {
        let sha = if i.sha256.is_empty() { String::new() } else { format!("  sha256 {}", &i.sha256[..12.min(i.sha256.len())]) };
        println!("    {}  [{}]  boundaries: {}{sha}", i.path, i.format, i.boundaries.as_deref().unwrap_or("-"));
        for n in &i.notes {
            println!("      note: {n}");
        }
    }
}
