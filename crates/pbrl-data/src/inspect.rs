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
    /// A pbrl store, a preference set, a labelling journal (`pbrl-data label`), an MCAP
    /// recording, or any input `convert` reads (summarised without writing anything).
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
    /// Read every episode of a store and recompute its content hash: the store is intact when
    /// it equals the one its manifest recorded (`content_sha256`, stores written since
    /// 2026-12-25); a mismatch is an error. One episode in memory at a time.
    #[arg(long)]
    pub verify: bool,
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
    /// What the observation and action are made of, where the input says (a LeRobot
    /// dataset's features, and a store converted from one).
    #[serde(skip_serializing_if = "Option::is_none")]
    lerobot: Option<serde_json::Value>,
    /// The per-step camera frames, where the store or input has them.
    #[serde(skip_serializing_if = "Option::is_none")]
    frames: Option<pbrl_store::Frames>,
    /// The store's content hash (`pbrl_store::content`), where its manifest records one:
    /// equal for two stores exactly when they hold the same data.
    #[serde(skip_serializing_if = "Option::is_none")]
    content_sha256: Option<String>,
    /// With `--verify`: the content hash recomputed from the episodes (equal to the
    /// manifest's, else the command failed).
    #[serde(skip_serializing_if = "Option::is_none")]
    verified: Option<String>,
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
        sources: per_source(index),
        inputs,
        obs_mean: None,
        obs_std: None,
        lerobot: None,
        frames: None,
        content_sha256: None,
        verified: None,
    }
}

/// Episodes, transitions, mean return and success rate (over the episodes with a flag) per
/// source: a polars group-by over the episode index.
fn per_source(index: &[EpisodeMeta]) -> BTreeMap<String, SourceSummary> {
    use pbrl_query::polars::prelude::*;
    let table = pbrl_query::episodes_frame(index).and_then(|df| {
        df.lazy()
            .group_by([col("source")])
            .agg([len().cast(DataType::UInt64).alias("episodes"), col("length").cast(DataType::UInt64).sum().alias("transitions"), col("return").mean().alias("return_mean"), col("success").cast(DataType::Float64).mean().alias("success_rate")])
            .collect()
    });
    let table = table.expect("a group-by over an in-memory index of fixed columns");
    use pbrl_query::{column_f64, column_str, column_u64};
    let (source, episodes, transitions, returns, success) = (column_str(&table, "source"), column_u64(&table, "episodes"), column_u64(&table, "transitions"), column_f64(&table, "return_mean"), column_f64(&table, "success_rate"));
    (0..table.height())
        .map(|i| {
            let summary = SourceSummary { episodes: episodes[i].unwrap_or(0), transitions: transitions[i].unwrap_or(0), return_mean: returns[i].unwrap_or(f64::NAN), success_rate: success[i] };
            (source[i].clone().unwrap_or_default(), summary)
        })
        .collect()
}

#[derive(Serialize)]
struct Quantiles {
    min: f64,
    p25: f64,
    median: f64,
    mean: f64,
    p75: f64,
    max: f64,
}

#[derive(Serialize)]
struct PrefsSummary {
    path: String,
    meta: pbrl_pairs::prefs::PrefsMeta,
    pairs: usize,
    /// Fraction labelled 1.0 (segment 1 preferred), 0.0 and 0.5.
    label_1: f64,
    label_0: f64,
    ties: f64,
    /// Fractions of labels strictly between 0 and 1 other than 0.5 (soft outside labels).
    soft: f64,
    /// Of the pairs with a strict label and different returns, the share that prefers the
    /// higher return.
    agrees_with_returns: Option<f64>,
    return_gap: Option<Quantiles>,
}

fn quantiles(mut v: Vec<f64>) -> Option<Quantiles> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Some(Quantiles { min: v[0], p25: q(0.25), median: q(0.5), mean: v.iter().sum::<f64>() / v.len() as f64, p75: q(0.75), max: v[v.len() - 1] })
}

fn inspect_prefs(args: &InspectArgs) -> Result<()> {
    let p = &args.path;
    let (meta, rows) = pbrl_pairs::prefs::read_prefs(p).with_context(|| format!("failed to read preference set '{}'", p.display()))?;
    let n = rows.len().max(1) as f64;
    let frac = |f: &dyn Fn(f32) -> bool| rows.iter().filter(|r| f(r.label)).count() as f64 / n;
    let strict: Vec<_> = rows.iter().filter(|r| (r.label == 0.0 || r.label == 1.0) && r.return_0 != r.return_1).collect();
    let agree = (!strict.is_empty()).then(|| strict.iter().filter(|r| (r.label == 1.0) == (r.return_1 > r.return_0)).count() as f64 / strict.len() as f64);
    let s = PrefsSummary {
        path: p.display().to_string(),
        pairs: rows.len(),
        label_1: frac(&|l| l == 1.0),
        label_0: frac(&|l| l == 0.0),
        ties: frac(&|l| l == 0.5),
        soft: frac(&|l| l > 0.0 && l < 1.0 && l != 0.5),
        agrees_with_returns: agree,
        return_gap: quantiles(rows.iter().map(|r| (r.return_0 - r.return_1).abs()).collect()),
        meta,
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    let m = &s.meta;
    outln!("{}  (pbrl preference set)", s.path);
    outln!("  store        {}  (manifest sha256 {})", m.store, &m.store_manifest_sha256[..12.min(m.store_manifest_sha256.len())]);
    outln!("  env          {}", m.env.as_deref().unwrap_or("(not recorded)"));
    match (&m.teacher, &m.labels_file) {
        (Some(t), _) => outln!("  teacher      {}  seed {}", serde_json::to_string(t)?, m.seed),
        (None, Some(f)) => outln!("  labels       from {f}"),
        _ => {}
    }
    outln!("  pairs        {}  of {} steps ({:?} starts{}{})", s.pairs, m.segment_len, m.start_mode, if m.distinct { ", distinct segments" } else { "" }, if m.embedded { ", segments embedded" } else { "" });
    outln!("  labels       1.0: {:.3}  0.0: {:.3}  tie: {:.3}{}", s.label_1, s.label_0, s.ties, if s.soft > 0.0 { format!("  soft: {:.3}", s.soft) } else { String::new() });
    if let Some(a) = s.agrees_with_returns {
        outln!("  agreement    {a:.3} of strict labels prefer the higher return");
    }
    if let Some(q) = &s.return_gap {
        outln!("  |R0 - R1|    min {:.3}  p25 {:.3}  median {:.3}  mean {:.3}  p75 {:.3}  max {:.3}", q.min, q.p25, q.median, q.mean, q.p75, q.max);
    }
    if m.skipped_by_teacher > 0 {
        outln!("  skipped      {} pairs dropped by the teacher", m.skipped_by_teacher);
    }
    Ok(())
}

/// Any MCAP recording that is not a pbrl store (a ROS 2 bag, a Foxglove log): its topics,
/// schemas, counts, rates, span and fields, for writing a map from it.
fn inspect_recording(args: &InspectArgs, shown: &str) -> Result<()> {
    let s = pbrl_ingest::mcap_log::summarize(&args.path).with_context(|| format!("failed to inspect '{shown}'"))?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "path": shown, "kind": "mcap recording", "recording": s }))?);
        return Ok(());
    }
    let span = match (s.start_ns, s.end_ns) {
        (Some(a), Some(b)) => format!("{:.3} s", (b - a) as f64 / 1e9),
        _ => "no messages".into(),
    };
    outln!("{shown}  (MCAP recording: {} topics, {} messages, {span})", s.topics.len(), s.messages);
    outln!("  {:<24} {:<32} {:<20} {:>9} {:>10}", "topic", "schema", "encoding", "messages", "rate");
    for t in &s.topics {
        let enc = format!("{}/{}", t.schema_encoding.as_deref().unwrap_or("-"), t.message_encoding);
        let rate = t.rate_hz.map(|r| format!("{r:.2} Hz")).unwrap_or_else(|| "-".into());
        outln!("  {:<24} {:<32} {:<20} {:>9} {:>10}", t.topic, t.schema.as_deref().unwrap_or("-"), enc, t.messages, rate);
        if !t.fields.is_empty() {
            outln!("    fields: {}", t.fields.iter().map(|(n, ty)| format!("{n}: {ty}")).collect::<Vec<_>>().join(", "));
        }
    }
    Ok(())
}

/// A labelling journal (`pbrl-data label`): per annotator, answers, skips, time per label,
/// agreement with gold pairs, with their own repeats and with the candidates' teacher; Cohen's
/// kappa between annotators.
fn inspect_journal(args: &InspectArgs, shown: &str) -> Result<()> {
    let (header, records) = pbrl_label::journal::read(&args.path).with_context(|| format!("failed to read labelling journal '{shown}'"))?;
    let report = pbrl_label::agreement::report(&records);
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "path": shown, "kind": "labelling journal", "header": header, "records": records.len(), "report": report }))?);
        return Ok(());
    }
    let pct = |a: &pbrl_label::agreement::Agreement| match a.rate {
        Some(r) => format!("{:>5.1} % of {}", 100.0 * r, a.compared),
        None => "        -".into(),
    };
    let ms = |v: Option<u64>| v.map_or("-".into(), |m| format!("{:.1} s", m as f64 / 1000.0));
    outln!("{shown}  (labelling journal, {} records)", records.len());
    outln!("  store        {}  (manifest sha256 {})", header.store, &header.store_manifest_sha256[..12.min(header.store_manifest_sha256.len())]);
    outln!("  candidates   {}", header.candidates);
    let gold = match &header.gold {
        Some(g) => format!("{g}, rate {}", header.gold_rate),
        None => format!("repeats of earlier pairs, sides swapped, rate {}", header.gold_rate),
    };
    outln!("  gold         {gold}");
    outln!("  started      {}", header.created);
    if report.annotators.is_empty() {
        outln!("  no answers yet");
        return Ok(());
    }
    outln!("  {:<14} {:>8} {:>8} {:>6} {:>6} {:>6} {:>8} {:>8}  {:<16} {:<16} {:<16}", "annotator", "answers", "labelled", "skips", "equal", "undos", "median", "p90", "gold", "repeats", "teacher");
    for a in &report.annotators {
        outln!(
            "  {:<14} {:>8} {:>8} {:>6} {:>6} {:>6} {:>8} {:>8}  {:<16} {:<16} {:<16}",
            a.annotator, a.answers, a.labelled, a.skipped, a.equal, a.undos, ms(a.median_ms), ms(a.p90_ms), pct(&a.gold), pct(&a.repeats), pct(&a.teacher)
        );
    }
    for k in &report.kappa {
        let kappa = k.kappa.map_or("undefined".into(), |v| format!("{v:.3}"));
        let raw = k.agreement.map_or(String::new(), |v| format!(", raw agreement {:.1} %", 100.0 * v));
        outln!("  kappa        {} vs {}: {kappa} on {} pairs both labelled{raw}", k.a, k.b, k.common);
    }
    Ok(())
}

pub fn run(args: InspectArgs, quiet: bool) -> Result<()> {
    let p = &args.path;
    if p.is_file() && pbrl_label::journal::is_journal(p) {
        return inspect_journal(&args, &p.display().to_string());
    }
    if p.is_file() && pbrl_pairs::prefs::is_prefs_file(p) {
        return inspect_prefs(&args);
    }
    let shown = p.display().to_string();
    if p.is_file() && p.extension().is_some_and(|e| e == "mcap") && !pbrl_ingest::mcap_log::is_pbrl_store(p) {
        return inspect_recording(&args, &shown);
    }
    let format = Format::detect(p).with_context(|| format!("failed to inspect '{shown}'"))?;
    let summary = match format {
        Format::Parquet | Format::Mcap => {
            let r = StoreReader::open(p).with_context(|| format!("failed to open store '{shown}'"))?;
            let m = r.manifest();
            let mut s = summarise(shown.clone(), format!("pbrl {} store", format.name()), m.env.clone(), (m.obs_dim, m.action_dim), r.index(), m.sources.clone());
            s.obs_mean = Some(m.obs_mean.clone());
            s.obs_std = Some(m.obs_std.clone());
            s.lerobot = m.extra.get("lerobot").cloned();
            s.frames = m.frames.clone();
            s.content_sha256 = m.extra.get(pbrl_store::CONTENT_SHA256).and_then(|v| v.as_str()).map(str::to_string);
            if args.verify {
                s.verified = Some(verify(&r, &shown, s.content_sha256.as_deref(), quiet || args.json)?);
            }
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
            let mut s = summarise(shown.clone(), format.name().into(), args.env.clone().or(src.env()), src.dims(), &index, vec![info]);
            s.lerobot = src.manifest_extra().get("lerobot").cloned();
            s.frames = src.frames();
            s
        }
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_human(&summary);
    }
    Ok(())
}

/// Recomputes the content hash of store `r` from its episodes and requires it to equal
/// `recorded` (when the manifest records one).
fn verify(r: &StoreReader, shown: &str, recorded: Option<&str>, quiet: bool) -> Result<String> {
    let m = r.manifest();
    let bar = transitions_bar(quiet, Some(m.transitions));
    bar.set_message("verify");
    let mut h = pbrl_store::content::ContentHash::new(m.obs_dim, m.action_dim);
    for ep in r.episodes().with_context(|| format!("failed to read store '{shown}'"))? {
        let ep = ep.with_context(|| format!("failed to read store '{shown}'"))?;
        bar.inc(ep.len() as u64);
        h.add(&ep);
    }
    bar.finish_and_clear();
    let got = h.hex();
    match recorded {
        Some(want) if want != got => anyhow::bail!("{shown}: the data do not match the manifest's content_sha256 (recorded {}…, recomputed {}…): the store was changed or damaged after it was written", &want[..want.len().min(12)], &got[..12]),
        _ => Ok(got),
    }
}

fn print_human(s: &Summary) {
    outln!("{}  ({})", s.path, s.kind);
    outln!("  env          {}", s.env.as_deref().unwrap_or("(not recorded)"));
    outln!("  episodes     {}", s.episodes);
    outln!("  transitions  {}", s.transitions);
    outln!("  obs_dim      {}    action_dim {}", s.obs_dim, s.action_dim);
    if let Some(c) = &s.content_sha256 {
        outln!("  content      sha256 {c}{}", if s.verified.is_some() { "  (verified: the data match)" } else { "" });
    } else if let Some(v) = &s.verified {
        outln!("  content      sha256 {v}  (recomputed; the manifest records none)");
    }
    if let Some(l) = &s.lerobot {
        // the features the observation and action were made of, with their dimension names
        let describe = |f: &serde_json::Value| {
            let names = f["names"].as_array().map(|n| n.iter().filter_map(|x| x.as_str()).collect::<Vec<_>>().join(", ")).filter(|n| !n.is_empty());
            format!("{} {}{}", f["name"].as_str().unwrap_or("?"), f["shape"], names.map(|n| format!(" ({n})")).unwrap_or_default())
        };
        for f in l["obs_features"].as_array().into_iter().flatten() {
            outln!("  obs from     {}", describe(f));
        }
        outln!("  action from  {}", describe(&l["action_feature"]));
        outln!("  fps          {}", l["fps"]);
    }
    if let Some(f) = &s.frames {
        outln!("  frames       {} from {}", f.encoding, f.source);
    }
    if let Some(l) = &s.length {
        outln!("  length       min {}  median {}  mean {:.1}  max {}", l.min, l.median, l.mean, l.max);
    }
    if let Some(r) = &s.episode_return {
        outln!("  return       min {:.3}  mean {:.3}  max {:.3}", r.min, r.mean, r.max);
    }
    match s.success_rate {
        Some(r) => outln!("  success      {:.3}  ({} episodes with a success flag)", r, s.episodes_with_success_flag),
        None => outln!("  success      (not recorded)"),
    }
    outln!("  ends         {} terminated, {} truncated", s.terminated, s.truncated);
    outln!("  sources");
    for (name, src) in &s.sources {
        let succ = src.success_rate.map(|r| format!("  success {r:.3}")).unwrap_or_default();
        outln!("    {name:<24} {:>7} episodes {:>10} transitions  return mean {:.3}{succ}", src.episodes, src.transitions, src.return_mean);
    }
    outln!("  inputs");
    for i in &s.inputs {
        let sha = if i.sha256.is_empty() { String::new() } else { format!("  sha256 {}", &i.sha256[..12.min(i.sha256.len())]) };
        outln!("    {}  [{}]  boundaries: {}{sha}", i.path, i.format, i.boundaries.as_deref().unwrap_or("-"));
        for n in &i.notes {
            outln!("      note: {n}");
        }
    }
}
