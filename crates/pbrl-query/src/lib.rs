//! SQL over pbrl stores and preference sets, with polars: lazy plans whose predicates and
//! projections are pushed into the Parquet scans, run by polars' streaming engine, so a
//! query reads only the columns and row groups it needs.
//!
//! Tables a store exposes:
//!
//! | table | rows | columns |
//! |---|---|---|
//! | `episodes` | one per episode | `episode_id`, `source`, `length`, `return`, `success`, `terminated`, `truncated`, `first_row` |
//! | `transitions` | one per step | `episode_id`, `step`, `obs`, `action`, `reward`, `next_obs`, `terminated`, `truncated`, `success` |
//!
//! and a preference set: `pairs` (its Parquet columns: `pair_id`, `episode_0`, `start_0`,
//! `episode_1`, `start_1`, `length`, `label`, `return_0`, `return_1`, `teacher`, ...).
//! `obs`, `action` and `next_obs` are lists of float32, indexed from 1 as in SQL (`obs[1]`);
//! `reward` is float64 (exactly the stored float32); `return` is an SQL keyword and is written
//! `"return"`.
//!
//! A Parquet store is scanned in place, on local disk or in a bucket (`s3://…`, `gs://…`,
//! `az://…`, `http(s)://…`, configured from the environment as pbrl-store's own reads are:
//! polars then makes the ranged GETs). An MCAP store (local or in a bucket) has its episode index read into memory
//! (one row per episode); its transitions, when a query names them, are first streamed into
//! a temporary Parquet copy (one chunk in memory at a time), removed afterwards.
use pbrl_store::parquet_store::MANIFEST_FILE;
use pbrl_store::{EpisodeMeta, StoreKind, StoreReader};
use polars::prelude::*;
use polars::sql::SQLContext;
use std::path::{Path, PathBuf};

pub use polars;

/// Errors of a query.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Opening or reading the store.
    #[error(transparent)]
    Store(#[from] pbrl_store::Error),
    /// The query could not be planned or run (bad SQL, unknown table or column, ...).
    #[error("{path}: {message}")]
    Query { path: PathBuf, message: String },
    /// Writing the result.
    #[error("{path}: {message}")]
    Write { path: PathBuf, message: String },
}

/// Result of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// polars' error text on one line (its messages can span several).
pub fn polars_message(e: &PolarsError) -> String {
    e.to_string().split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The tables of one store or preference set, ready for SQL.
pub struct Tables {
    path: PathBuf,
    ctx: SQLContext,
    names: Vec<&'static str>,
    /// The temporary Parquet copy of an MCAP store's transitions, when one was made.
    _scratch: Option<tempfile::TempDir>,
}

/// Whether `sql` names `table` as a word (so an MCAP store's transitions are copied only
/// for queries that read them).
fn mentions(sql: &str, table: &str) -> bool {
    let lower = sql.to_ascii_lowercase();
    lower.match_indices(table).any(|(i, _)| {
        let before = lower[..i].chars().next_back();
        let after = lower[i + table.len()..].chars().next();
        let word = |c: Option<char>| c.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_');
        !word(before) && !word(after)
    })
}

/// The `episodes` table of an in-memory index (MCAP stores, and any index a caller holds).
pub fn episodes_frame(index: &[EpisodeMeta]) -> PolarsResult<DataFrame> {
    df!(
        "episode_id" => index.iter().map(|e| e.episode_id).collect::<Vec<_>>(),
        "source" => index.iter().map(|e| e.source.as_str()).collect::<Vec<_>>(),
        "length" => index.iter().map(|e| e.length).collect::<Vec<_>>(),
        "return" => index.iter().map(|e| e.episode_return).collect::<Vec<_>>(),
        "success" => index.iter().map(|e| e.success).collect::<Vec<_>>(),
        "terminated" => index.iter().map(|e| e.terminated).collect::<Vec<_>>(),
        "truncated" => index.iter().map(|e| e.truncated).collect::<Vec<_>>(),
        "first_row" => index.iter().map(|e| e.first_row).collect::<Vec<_>>(),
    )
}

/// The transition columns that are vectors (lists of float32 in SQL).
const VECTOR_COLUMNS: [&str; 3] = ["obs", "action", "next_obs"];

const EPISODE_COLUMNS: [&str; 8] = ["episode_id", "source", "length", "return", "success", "terminated", "truncated", "first_row"];

fn scan(path: &Path, files: Vec<PathBuf>) -> Result<LazyFrame> {
    let url = pbrl_store::object::is_url(path);
    let paths: Vec<PlRefPath> = if url {
        files.iter().map(|f| PlRefPath::new(f.to_string_lossy().as_ref())).collect()
    } else {
        files.iter().map(|f| PlRefPath::try_from_path(f)).collect::<PolarsResult<_>>().map_err(|e| query_error(path, &e))?
    };
    let args = ScanArgsParquet { cloud_options: if url { Some(cloud_options(path)?) } else { None }, ..Default::default() };
    LazyFrame::scan_parquet_files(paths.into_iter().collect(), args).map_err(|e| query_error(path, &e))
}

/// polars' options for the bucket `url` is in: what the environment says (polars reads
/// `AWS_*` etc. itself, as pbrl-store does), and, as pbrl-store allows, an `http://`
/// `AWS_ENDPOINT_URL` (a server on the local network or loopback).
fn cloud_options(url: &Path) -> Result<polars::io::cloud::CloudOptions> {
    let s = url.to_string_lossy();
    let scheme = polars::prelude::CloudScheme::from_path(&s);
    let mut config: Vec<(String, String)> = Vec::new();
    if s.starts_with("s3://") && std::env::var("AWS_ENDPOINT_URL").is_ok_and(|e| e.starts_with("http://")) && std::env::var_os("AWS_ALLOW_HTTP").is_none() {
        config.push(("aws_allow_http".into(), "true".into()));
    }
    polars::io::cloud::CloudOptions::from_untyped_config(scheme, config).map_err(|e| query_error(url, &e))
}

fn query_error(path: &Path, e: &PolarsError) -> Error {
    Error::Query { path: path.to_path_buf(), message: polars_message(e) }
}

/// Vector columns as lists, so that SQL can index them (`obs[1]`), and `reward` as float64
/// (exact), so that `SUM(reward)` is a return as `episodes."return"` is (polars would sum a
/// float32 column in float32).
fn indexable(lf: LazyFrame, names: &[&str]) -> LazyFrame {
    let mut exprs: Vec<Expr> = names.iter().map(|n| col(*n).cast(DataType::List(Box::new(DataType::Float32)))).collect();
    exprs.push(col("reward").cast(DataType::Float64));
    lf.with_columns(exprs)
}

impl Tables {
    /// Opens a store (Parquet directory or MCAP file) or a preference set (Parquet file) and
    /// registers its tables; `sql` decides whether an MCAP store's transitions are needed.
    pub fn open(path: &Path, sql: &str) -> Result<Tables> {
        let ctx = SQLContext::new();
        if pbrl_store::object::is_url(path) && StoreKind::for_output(path) == StoreKind::Parquet {
            return Tables::open_url(path);
        }
        if path.is_file() && pbrl_store::StoreKind::detect(path).is_err() {
            // Not a store: a preference set is a Parquet file.
            ctx.register("pairs", scan(path, vec![path.to_path_buf()])?);
            return Ok(Tables { path: path.to_path_buf(), ctx, names: vec!["pairs"], _scratch: None });
        }
        let kind = StoreKind::detect(path)?;
        let mut scratch = None;
        match kind {
            StoreKind::Parquet => {
                // Scanned in place: only the manifest is read here (so that a directory
                // without a valid one is refused in pbrl's words), not the episode index.
                pbrl_store::Manifest::read(&path.join(MANIFEST_FILE))?;
                register_parquet_store(&ctx, path, path.join("episodes.parquet"), transition_files(path)?)?;
            }
            StoreKind::Mcap => {
                let reader = StoreReader::open(path)?;
                let (obs_dim, action_dim) = (reader.manifest().obs_dim, reader.manifest().action_dim);
                let episodes = episodes_frame(reader.index()).map_err(|e| query_error(path, &e))?;
                ctx.register("episodes", episodes.lazy());
                if mentions(sql, "transitions") {
                    let dir = tempfile::Builder::new().prefix(".pbrl-query-").tempdir().map_err(|e| Error::Write { path: std::env::temp_dir(), message: e.to_string() })?;
                    let copy = dir.path().join("store");
                    let opts = pbrl_store::StoreWriterOptions::new(obs_dim, action_dim).with_allow_non_finite(true).with_compression(pbrl_store::Compression::None).with_sim_state(reader.manifest().sim_state.clone()).with_frames(reader.manifest().frames.clone());
                    let mut w = pbrl_store::StoreWriter::create_kind(&copy, StoreKind::Parquet, opts)?;
                    for ep in reader.episodes()? {
                        w.write_episode(&ep?)?;
                    }
                    w.finish()?;
                    ctx.register("transitions", indexable(scan(path, transition_files(&copy)?)?, &VECTOR_COLUMNS));
                    scratch = Some(dir);
                }
            }
        }
        let names = if scratch.is_some() || kind == StoreKind::Parquet { vec!["episodes", "transitions"] } else { vec!["episodes"] };
        Ok(Tables { path: path.to_path_buf(), ctx, names, _scratch: scratch })
    }

    /// A Parquet store or a preference set in a bucket: the store's files are listed under
    /// its prefix (a preference set is one object ending in `.parquet`).
    fn open_url(path: &Path) -> Result<Tables> {
        let ctx = SQLContext::new();
        let shown = path.to_string_lossy().trim_end_matches('/').to_string();
        let location = pbrl_store::object::ObjectLocation::parse(path)?;
        let Some(manifest) = location.read_if_exists(MANIFEST_FILE)? else {
            if shown.ends_with(".parquet") && location.exists("")? {
                ctx.register("pairs", scan(path, vec![PathBuf::from(&shown)])?);
                return Ok(Tables { path: path.to_path_buf(), ctx, names: vec!["pairs"], _scratch: None });
            }
            // in pbrl-store's words: no manifest under this prefix, or no such bucket
            pbrl_store::StoreKind::detect(path)?;
            return Err(Error::Query { path: path.to_path_buf(), message: format!("no {MANIFEST_FILE} under this prefix: not a pbrl store") });
        };
        let file = |name: &str| PathBuf::from(format!("{shown}/{name}"));
        pbrl_store::Manifest::from_json(&file(MANIFEST_FILE), &String::from_utf8_lossy(&manifest))?;
        let mut parts: Vec<String> = location.list()?.into_iter().filter(|k| k.starts_with("transitions/") && k.ends_with(".parquet")).collect();
        parts.sort();
        register_parquet_store(&ctx, path, file("episodes.parquet"), parts.iter().map(|p| file(p)).collect())?;
        Ok(Tables { path: path.to_path_buf(), ctx, names: vec!["episodes", "transitions"], _scratch: None })
    }

    /// The table names registered.
    pub fn names(&self) -> &[&'static str] {
        &self.names
    }

    /// Plans `sql` (lazily; nothing is read yet).
    pub fn plan(&mut self, sql: &str) -> Result<LazyFrame> {
        self.ctx.execute(sql).map_err(|e| query_error(&self.path, &e))
    }

    /// Runs `sql` with polars' streaming engine.
    pub fn run(&mut self, sql: &str) -> Result<DataFrame> {
        let lf = self.plan(sql)?;
        collect(&self.path, lf)
    }
}

/// Collects a plan with the streaming engine.
pub fn collect(path: &Path, lf: LazyFrame) -> Result<DataFrame> {
    // One plan root gives one frame (several arise only from several sinks).
    lf.collect_with_engine(Engine::Streaming).map(|r| r.unwrap_single()).map_err(|e| query_error(path, &e))
}

/// A column of a frame whose schema the caller's own plan fixes (the reports' group-bys), as
/// Rust values, `None` for nulls. Panics if the column is missing or not of that type: a bug in
/// the plan, not bad input.
pub fn column_u64(df: &DataFrame, name: &str) -> Vec<Option<u64>> {
    let c = df.column(name).unwrap_or_else(|e| panic!("column {name}: {e}"));
    let c = c.cast(&DataType::UInt64).unwrap_or_else(|e| panic!("column {name}: {e}")).u64().expect("cast to u64").clone();
    (0..c.len()).map(|i| c.get(i)).collect()
}

/// See [`column_u64`].
pub fn column_f64(df: &DataFrame, name: &str) -> Vec<Option<f64>> {
    let c = df.column(name).unwrap_or_else(|e| panic!("column {name}: {e}"));
    let c = c.cast(&DataType::Float64).unwrap_or_else(|e| panic!("column {name}: {e}")).f64().expect("cast to f64").clone();
    (0..c.len()).map(|i| c.get(i)).collect()
}

/// See [`column_u64`].
pub fn column_str(df: &DataFrame, name: &str) -> Vec<Option<String>> {
    let c = df.column(name).unwrap_or_else(|e| panic!("column {name}: {e}"));
    let c = c.str().unwrap_or_else(|e| panic!("column {name}: {e}"));
    (0..c.len()).map(|i| c.get(i).map(str::to_string)).collect()
}

/// Registers a Parquet store's `episodes` (its index file) and `transitions` (its part files,
/// in order), local or in a bucket; `path` names the store in errors.
fn register_parquet_store(ctx: &SQLContext, path: &Path, episodes: PathBuf, parts: Vec<PathBuf>) -> Result<()> {
    ctx.register("episodes", scan(path, vec![episodes])?.select(EPISODE_COLUMNS.iter().map(|c| col(*c)).collect::<Vec<_>>()));
    ctx.register("transitions", indexable(scan(path, parts)?, &VECTOR_COLUMNS));
    Ok(())
}

fn transition_files(store: &Path) -> Result<Vec<PathBuf>> {
    let dir = store.join("transitions");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| Error::Query { path: dir.clone(), message: format!("cannot list the transition files: {e}") })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
        .collect();
    files.sort();
    Ok(files)
}

/// The ids, in store order, of the episodes of an opened store for which `predicate` (SQL
/// over `episodes`) holds: evaluated on the reader's episode index, already in memory, the
/// same table for both flavours (`path` names the store in errors).
pub fn matching_episodes(reader: &StoreReader, path: &Path, predicate: &str) -> Result<Vec<u64>> {
    let sql = format!("SELECT episode_id FROM episodes WHERE {predicate} ORDER BY episode_id");
    let ctx_error = |e: PolarsError| query_error(path, &e);
    let mut ctx = SQLContext::new();
    ctx.register("episodes", episodes_frame(reader.index()).map_err(ctx_error)?.lazy());
    let df = collect(path, ctx.execute(&sql).map_err(ctx_error)?)?;
    Ok(column_u64(&df, "episode_id").into_iter().flatten().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_names_are_found_as_words() {
        assert!(mentions("SELECT * FROM transitions", "transitions"));
        assert!(mentions("select avg(reward) from Transitions t", "transitions"));
        assert!(!mentions("SELECT * FROM episodes WHERE source = 'my_transitions_x'", "transitions"));
        assert!(!mentions("SELECT transitions_count FROM episodes", "transitions"));
    }
}
