//! LeRobot dataset directories, format v3.0 (the layout `lerobot` 0.4's `LeRobotDataset`
//! loads from a local `root`):
//!
//! - `data/chunk-000/file-000.parquet`, ...: one row per frame with the observation
//!   features, `action`, `next.reward`, `next.done` (and `next.success` where the store has
//!   success flags), `timestamp` (`frame_index / fps`), `frame_index`, `episode_index`,
//!   `index` and `task_index`; a new file after about 100 MB, a new chunk after 1000 files,
//!   as `lerobot` rolls them;
//! - `meta/episodes/chunk-000/file-000.parquet`: one row per episode (its task, length, the
//!   file and row range of its frames, and its per-feature statistics);
//! - `meta/tasks.parquet` (the task strings, as pandas writes a frame indexed by them);
//! - `meta/info.json` and `meta/stats.json`.
//!
//! A step's observation becomes the features it was read from (a store converted from
//! LeRobot keeps their layout in its manifest's `lerobot.obs_features`), otherwise one
//! `observation.state`. The episode's source label is its task. A frame holds its state
//! and its action only: an episode whose `next_obs[t]` differs from `obs[t+1]` inside it is
//! refused, and each episode's last next observation is not kept (a store read from
//! LeRobot repeats the last state there, so its export is unchanged). `next.done` is a true
//! terminal; a truncated end is `next.done = false`.
//!
//! The store's camera frames (where it has them) become an `image` feature, each frame's
//! encoded bytes as recorded (`struct<bytes, path>`, as `datasets` stores an `Image`; no
//! re-encoding), named as the LeRobot feature it came from, else `observation.images.camera`;
//! every frame must have the first one's size (`info.json` states one shape).
//!
//! Statistics: per episode, exact (min, max, mean, population std, count, and the 1, 10, 50,
//! 90 and 99 % quantiles with linear interpolation, as `numpy.quantile`); for the dataset,
//! aggregated from the episodes' as `lerobot`'s `aggregate_stats` does (means and variances
//! pooled by count; quantiles the count-weighted mean of the episodes' quantiles). `lerobot`
//! computes per-episode quantiles from a 5000-bin histogram instead, so its own files differ
//! from these in the quantiles' last digits. An image's statistics are per channel of pixel
//! values / 255, over the frames `lerobot` samples (`sample_indices`: all of an episode of up
//! to 100, n^0.75 of a longer one) taken every ⌊side / 150⌋-th pixel where a side is 300 or
//! more, as its `compute_episode_stats` takes them; its quantiles are exact from the 256-level
//! histogram. (`lerobot-dataset` 0.4.4 squares the uint8 pixels in uint8 for its running
//! variance, so its own per-episode image std is 0; ours is the pixels' std.)
use crate::{first_break_inside, Error, ExportFormat, ExportOptions, ExportSummary, Pass, Result};
use arrow_array::builder::{BooleanBuilder, Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, LargeStringArray, RecordBatch};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::file::properties::WriterProperties;
use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The `codebase_version` written.
pub const LEROBOT_VERSION: &str = "v3.0";
/// Data files per chunk directory (`lerobot`'s `DEFAULT_CHUNK_SIZE`).
const CHUNK_SIZE: u64 = 1000;
/// A data file is closed once it holds about this many bytes (`DEFAULT_DATA_FILE_SIZE_IN_MB`).
const DATA_FILE_MB: u64 = 100;
/// Frame rate written when neither `--fps` nor the store says one.
pub const DEFAULT_FPS: f64 = 30.0;
const QUANTILES: [(f64, &str); 5] = [(0.01, "q01"), (0.10, "q10"), (0.50, "q50"), (0.90, "q90"), (0.99, "q99")];

/// One feature as `info.json` lists it.
#[derive(Debug, Clone, serde::Deserialize)]
struct Feature {
    name: String,
    shape: Vec<usize>,
    #[serde(default)]
    names: serde_json::Value,
}

/// How a column's statistics are typed (`info.json` dtype).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Float,
    Int,
    Bool,
    /// The store's camera frames, as an `image` feature (`struct<bytes, path>`, the encoded
    /// image as recorded); its statistics are per channel, of pixel values / 255.
    Image,
}

/// A column of the frame files, with the statistics of what was written to it.
struct Column {
    name: String,
    width: usize,
    /// `info.json`'s shape (`[1]` for scalars).
    shape: Vec<usize>,
    names: serde_json::Value,
    kind: Kind,
    /// Global aggregates: Σ count·mean, Σ count·(var + mean²), Σ count·q, min, max, count.
    sum_mean: Vec<f64>,
    sum_sq: Vec<f64>,
    sum_q: Vec<[f64; 5]>,
    min: Vec<f64>,
    max: Vec<f64>,
    count: u64,
}

impl Column {
    fn new(name: &str, shape: Vec<usize>, names: serde_json::Value, kind: Kind) -> Column {
        let width = shape.iter().product();
        Column {
            name: name.into(),
            width,
            shape,
            names,
            kind,
            sum_mean: vec![0.0; width],
            sum_sq: vec![0.0; width],
            sum_q: vec![[0.0; 5]; width],
            min: vec![f64::INFINITY; width],
            max: vec![f64::NEG_INFINITY; width],
            count: 0,
        }
    }

    fn dtype(&self) -> &'static str {
        match self.kind {
            Kind::Float => "float32",
            Kind::Int => "int64",
            Kind::Bool => "bool",
            Kind::Image => "image",
        }
    }

    fn scalar(&self) -> bool {
        self.shape == [1]
    }
}

/// Per-dimension statistics of one episode's `rows x width` values.
struct Stats {
    min: Vec<f64>,
    max: Vec<f64>,
    mean: Vec<f64>,
    std: Vec<f64>,
    q: Vec<[f64; 5]>,
    count: u64,
}

/// `numpy.quantile(x, q)` (linear interpolation) of sorted `x`.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn episode_stats(values: &[f64], width: usize) -> Stats {
    let rows = values.len() / width;
    let mut s = Stats { min: vec![], max: vec![], mean: vec![], std: vec![], q: vec![], count: rows as u64 };
    let mut col = Vec::with_capacity(rows);
    for d in 0..width {
        col.clear();
        col.extend((0..rows).map(|r| values[r * width + d]));
        let mean = col.iter().sum::<f64>() / rows as f64;
        let var = col.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / rows as f64;
        col.sort_by(f64::total_cmp);
        s.min.push(col[0]);
        s.max.push(col[rows - 1]);
        s.mean.push(mean);
        s.std.push(var.sqrt());
        s.q.push(QUANTILES.map(|(q, _)| quantile(&col, q)));
    }
    s
}

impl Column {
    fn add(&mut self, s: &Stats) {
        let c = s.count as f64;
        for d in 0..self.width {
            self.sum_mean[d] += c * s.mean[d];
            self.sum_sq[d] += c * (s.std[d] * s.std[d] + s.mean[d] * s.mean[d]);
            for k in 0..5 {
                self.sum_q[d][k] += c * s.q[d][k];
            }
            self.min[d] = self.min[d].min(s.min[d]);
            self.max[d] = self.max[d].max(s.max[d]);
        }
        self.count += s.count;
    }

    /// `stats.json`'s entry: the aggregates of every episode added.
    fn global(&self) -> serde_json::Value {
        let n = self.count as f64;
        let mean: Vec<f64> = self.sum_mean.iter().map(|m| m / n).collect();
        let std: Vec<f64> = self.sum_sq.iter().zip(&mean).map(|(s, m)| (s / n - m * m).max(0.0).sqrt()).collect();
        let mut v = serde_json::json!({
            "min": self.typed(&self.min),
            "max": self.typed(&self.max),
            "mean": self.floats(&mean),
            "std": self.floats(&std),
            "count": [self.count],
        });
        for (k, (_, key)) in QUANTILES.iter().enumerate() {
            v[*key] = self.floats(&self.sum_q.iter().map(|q| q[k] / n).collect::<Vec<f64>>());
        }
        v
    }

    /// Floats as `stats.json` holds them: a list, or per channel `[[[c0]], [[c1]], [[c2]]]`
    /// (shape (3, 1, 1)) for an image.
    fn floats(&self, values: &[f64]) -> serde_json::Value {
        match self.kind {
            Kind::Image => serde_json::json!(values.iter().map(|&v| [[v]]).collect::<Vec<_>>()),
            _ => serde_json::json!(values),
        }
    }

    /// Min and max in the column's own type (`lerobot` writes `[false]`, `[0]`).
    fn typed(&self, values: &[f64]) -> serde_json::Value {
        match self.kind {
            Kind::Float => serde_json::json!(values),
            Kind::Image => self.floats(values),
            Kind::Int => serde_json::json!(values.iter().map(|&v| v as i64).collect::<Vec<_>>()),
            Kind::Bool => serde_json::json!(values.iter().map(|&v| v != 0.0).collect::<Vec<_>>()),
        }
    }
}

/// The frame file being filled.
struct DataFile {
    writer: ArrowWriter<File>,
    path: PathBuf,
    chunk: u64,
    file: u64,
    bytes: u64,
}

/// One episode's row of `meta/episodes`, with its statistics per column.
struct EpisodeRow {
    index: i64,
    task: String,
    length: i64,
    chunk: i64,
    file: i64,
    from: i64,
    to: i64,
    stats: Vec<Stats>,
}

fn props() -> WriterProperties {
    WriterProperties::builder().set_compression(parquet::basic::Compression::SNAPPY).set_max_row_group_row_count(Some(65_536)).build()
}

/// The `huggingface` schema metadata `datasets` writes beside the frames (their `Features`).
fn hf_metadata(columns: &[Column]) -> String {
    let mut features = serde_json::Map::new();
    for c in columns {
        let value = serde_json::json!({"dtype": c.dtype(), "_type": "Value"});
        let feature = match c.kind {
            Kind::Image => serde_json::json!({"_type": "Image"}),
            _ if c.scalar() => value,
            _ => serde_json::json!({"feature": value, "length": c.width, "_type": "List"}),
        };
        features.insert(c.name.clone(), feature);
    }
    serde_json::json!({"info": {"features": features}}).to_string()
}

fn frame_schema(columns: &[Column]) -> SchemaRef {
    let fields: Vec<Field> = columns
        .iter()
        .map(|c| {
            let item = match c.kind {
                Kind::Float => DataType::Float32,
                Kind::Int => DataType::Int64,
                Kind::Bool => DataType::Boolean,
                Kind::Image => return Field::new(&c.name, image_type(), true),
            };
            let dt = if c.scalar() { item } else { DataType::FixedSizeList(Arc::new(Field::new("element", item, true)), c.width as i32) };
            Field::new(&c.name, dt, true)
        })
        .collect();
    let meta = HashMap::from([("huggingface".to_string(), hf_metadata(columns))]);
    Arc::new(Schema::new_with_metadata(fields, meta))
}

/// `datasets`' `Image` in Arrow: the encoded bytes and a file name.
fn image_type() -> DataType {
    DataType::Struct(vec![Field::new("bytes", DataType::Binary, true), Field::new("path", DataType::Utf8, true)].into())
}

/// An episode's frames as an `image` column (`path` named as `lerobot`'s writer names its
/// frames, `frame-NNNNNN.png`).
fn image_array(frames: &[Vec<u8>]) -> ArrayRef {
    let bytes: ArrayRef = Arc::new(arrow_array::BinaryArray::from_iter_values(frames.iter().map(Vec::as_slice)));
    let paths: ArrayRef = Arc::new(arrow_array::StringArray::from_iter_values(
        frames.iter().enumerate().map(|(t, f)| format!("frame-{t:06}.{}", pbrl_store::frame_encoding(f).map_or("png", |e| if e == "jpeg" { "jpg" } else { e }))),
    ));
    let DataType::Struct(fields) = image_type() else { unreachable!("a struct") };
    Arc::new(arrow_array::StructArray::new(fields, vec![bytes, paths], None))
}

/// `lerobot`'s `sample_indices`: `round(linspace(0, n - 1, k))` with `k` from
/// `estimate_num_samples` (n^0.75 within [min(n, 100), 10000]).
fn sample_indices(n: usize) -> Vec<usize> {
    let k = ((n as f64).powf(0.75) as usize).min(10_000).max(n.min(100));
    if k <= 1 {
        return vec![0; k];
    }
    let step = (n - 1) as f64 / (k - 1) as f64;
    (0..k).map(|i| if i + 1 == k { n - 1 } else { (i as f64 * step).round_ties_even() as usize }).collect()
}

/// Per-channel statistics of an episode's frames as `lerobot`'s `compute_episode_stats`
/// takes them: the sampled frames, each taken every `f`-th pixel where its larger side is
/// 300 or more (`f = ⌊side / 150⌋`), pixel values / 255; exact quantiles (linear
/// interpolation) from the 256-level histogram of each channel. `count` is the number of
/// frames sampled.
fn image_stats(frames: &[Vec<u8>]) -> std::result::Result<Stats, String> {
    let picks = sample_indices(frames.len());
    let mut hist = [[0u64; 256]; 3];
    for &i in &picks {
        let (w, h, rgb) = pbrl_store::image::decode_rgb(&frames[i]).map_err(|e| format!("frame {i}: {e}"))?;
        let f = if w.max(h) < 300 { 1 } else if w > h { w / 150 } else { h / 150 } as usize;
        for y in (0..h as usize).step_by(f.max(1)) {
            for x in (0..w as usize).step_by(f.max(1)) {
                let p = (y * w as usize + x) * 3;
                for c in 0..3 {
                    hist[c][rgb[p + c] as usize] += 1;
                }
            }
        }
    }
    let mut s = Stats { min: vec![], max: vec![], mean: vec![], std: vec![], q: vec![], count: picks.len() as u64 };
    for h in &hist {
        let n: u64 = h.iter().sum();
        let level = |rank: u64| -> f64 {
            let mut seen = 0;
            for (v, &c) in h.iter().enumerate() {
                seen += c;
                if rank < seen {
                    return v as f64;
                }
            }
            255.0
        };
        let mean = h.iter().enumerate().map(|(v, &c)| v as f64 * c as f64).sum::<f64>() / n as f64;
        let var = h.iter().enumerate().map(|(v, &c)| (v as f64 - mean).powi(2) * c as f64).sum::<f64>() / n as f64;
        s.min.push(level(0) / 255.0);
        s.max.push(level(n - 1) / 255.0);
        s.mean.push(mean / 255.0);
        s.std.push(var.sqrt() / 255.0);
        s.q.push(QUANTILES.map(|(q, _)| {
            let pos = q * (n - 1) as f64;
            let (lo, hi) = (level(pos.floor() as u64), level(pos.ceil() as u64));
            (lo + (hi - lo) * (pos - pos.floor())) / 255.0
        }));
    }
    Ok(s)
}

/// One column's values of an episode, as Arrow, and as f64 for the statistics.
fn column_array(c: &Column, values: &[f64]) -> ArrayRef {
    let flat: ArrayRef = match c.kind {
        Kind::Float => Arc::new(Float32Array::from_iter_values(values.iter().map(|&v| v as f32))),
        Kind::Image => unreachable!("an image column is built from its frames (image_array)"),
        Kind::Int => Arc::new(Int64Array::from_iter_values(values.iter().map(|&v| v as i64))),
        Kind::Bool => Arc::new(BooleanArray::from(values.iter().map(|&v| v != 0.0).collect::<Vec<bool>>())),
    };
    if c.scalar() {
        return flat;
    }
    let field = Arc::new(Field::new("element", flat.data_type().clone(), true));
    Arc::new(FixedSizeListArray::new(field, c.width as i32, flat, None))
}

pub(crate) fn write(pass: &mut Pass<'_>, tmp: &Path, opts: &ExportOptions, has_success: bool) -> Result<ExportSummary> {
    let m = pass.manifest().clone();
    let (od, ad) = (m.obs_dim, m.action_dim);
    let recorded = m.extra.get("lerobot");
    let mut dropped = Vec::new();
    // The observation's features: those it was read from, when they still add up to obs_dim.
    let obs_features: Vec<Feature> = match recorded.and_then(|l| serde_json::from_value::<Vec<Feature>>(l["obs_features"].clone()).ok()) {
        Some(f) if f.iter().map(|f| f.shape.iter().product::<usize>()).sum::<usize>() == od && !f.is_empty() => f,
        _ => vec![Feature { name: "observation.state".into(), shape: vec![od], names: serde_json::Value::Null }],
    };
    let action_names = recorded.map(|l| l["action_feature"]["names"].clone()).unwrap_or(serde_json::Value::Null);
    let fps = match (opts.fps, recorded.and_then(|l| l["fps"].as_f64())) {
        (Some(f), _) | (None, Some(f)) => f,
        (None, None) => {
            dropped.push(format!("the store records no frame rate: fps {DEFAULT_FPS} written (pass --fps)"));
            DEFAULT_FPS
        }
    };
    if !(fps.is_finite() && fps > 0.0) {
        return Err(Error::write(tmp, format!("fps must be a positive number, not {fps}")));
    }
    let mut columns: Vec<Column> = Vec::new();
    for f in &obs_features {
        // a feature of several axes is written flat (its shape's product), as a vector
        let shape = if f.shape.len() == 1 { f.shape.clone() } else { vec![f.shape.iter().product()] };
        columns.push(Column::new(&f.name, shape, f.names.clone(), Kind::Float));
    }
    let n_obs = columns.len();
    // the camera frames as an image feature: its LeRobot name where the store came from one
    let image_name = m.frames.as_ref().map(|f| {
        let cameras: Vec<String> = recorded.and_then(|l| serde_json::from_value(l["camera_features"].clone()).ok()).unwrap_or_default();
        if cameras.contains(&f.source) || f.source.starts_with("observation.images.") { f.source.clone() } else { "observation.images.camera".to_string() }
    });
    if let Some(name) = &image_name {
        columns.push(Column::new(name, vec![3], serde_json::json!(["height", "width", "channels"]), Kind::Image));
    }
    let mut image_size: Option<(u32, u32)> = None;
    columns.push(Column::new("action", vec![ad], action_names, Kind::Float));
    columns.push(Column::new("next.reward", vec![1], serde_json::Value::Null, Kind::Float));
    columns.push(Column::new("next.done", vec![1], serde_json::Value::Null, Kind::Bool));
    if has_success {
        columns.push(Column::new("next.success", vec![1], serde_json::Value::Null, Kind::Bool));
    }
    for (name, kind) in [("timestamp", Kind::Float), ("frame_index", Kind::Int), ("episode_index", Kind::Int), ("index", Kind::Int), ("task_index", Kind::Int)] {
        columns.push(Column::new(name, vec![1], serde_json::Value::Null, kind));
    }
    let schema = frame_schema(&columns);
    let row_bytes: u64 = columns.iter().filter(|c| c.kind != Kind::Image).map(|c| c.width as u64 * if c.kind == Kind::Bool { 1 } else { 4 }).sum();

    let meta = tmp.join("meta");
    let mut tasks: Vec<String> = Vec::new();
    let mut rows: Vec<EpisodeRow> = Vec::new();
    let mut episodes_file = EpisodesFile::new(&meta)?;
    let mut data: Option<DataFile> = None;
    let (mut files_written, mut index, mut episodes) = (0u64, 0i64, 0i64);
    let (mut last_lost, mut unflagged, mut unknown_success) = (0u64, 0u64, 0u64);
    let store = pass.store();
    let open = |n: u64| -> Result<DataFile> {
        let (chunk, file) = (n / CHUNK_SIZE, n % CHUNK_SIZE);
        let dir = tmp.join("data").join(format!("chunk-{chunk:03}"));
        std::fs::create_dir_all(&dir).map_err(|e| Error::write(&dir, e))?;
        let path = dir.join(format!("file-{file:03}.parquet"));
        let f = File::create(&path).map_err(|e| Error::write(&path, e))?;
        let writer = ArrowWriter::try_new(f, schema.clone(), Some(props())).map_err(|e| Error::write(&path, e))?;
        Ok(DataFile { writer, path, chunk, file, bytes: 0 })
    };
    // what a LeRobot dataset cannot hold, said of the store
    let unrepresentable = |message: String| Error::Unrepresentable { path: store.clone(), format: ExportFormat::LeRobot.name(), message };
    pass.each(|ep| {
        let t = ep.len();
        if let Some(step) = first_break_inside(ep) {
            return Err(unrepresentable(format!("episode {}: next_obs at step {step} differs from obs at step {} (LeRobot keeps one state per frame)", ep.episode_id, step + 1)));
        }
        let last = (t - 1) * od;
        if ep.next_obs[last..].iter().zip(&ep.obs[last..]).any(|(a, b)| a.to_bits() != b.to_bits()) {
            last_lost += 1;
        }
        let terminated = ep.terminated[t - 1];
        if !terminated && !ep.truncated[t - 1] {
            unflagged += 1;
        }
        let task_index = match tasks.iter().position(|s| s == &ep.source) {
            Some(k) => k,
            None => {
                tasks.push(ep.source.clone());
                tasks.len() - 1
            }
        } as f64;
        // every column's values of this episode, as f64 rows
        let mut values: Vec<Vec<f64>> = Vec::with_capacity(columns.len());
        let mut offset = 0;
        for c in &columns[..n_obs] {
            let w = c.width;
            values.push((0..t).flat_map(|r| ep.obs[r * od + offset..r * od + offset + w].iter().map(|&v| f64::from(v))).collect());
            offset += w;
        }
        let frames: &[Vec<u8>] = match (&image_name, &ep.frames) {
            (Some(_), Some(f)) => f,
            (Some(_), None) => return Err(unrepresentable(format!("episode {} has no frames (the manifest says the store has them)", ep.episode_id))),
            (None, _) => &[],
        };
        if image_name.is_some() {
            // one image size for the feature, as info.json states it
            for (step, f) in frames.iter().enumerate() {
                let size = pbrl_store::image::size(f).map_err(|e| unrepresentable(format!("episode {} step {step}: {e}", ep.episode_id)))?;
                if *image_size.get_or_insert(size) != size {
                    let (w0, h0) = image_size.expect("set");
                    return Err(unrepresentable(format!("episode {} step {step}: a {}x{} frame, the first is {w0}x{h0} (a LeRobot image feature has one shape)", ep.episode_id, size.0, size.1)));
                }
            }
            values.push(Vec::new());
        }
        values.push(ep.action.iter().map(|&v| f64::from(v)).collect());
        values.push(ep.reward.iter().map(|&v| f64::from(v)).collect());
        values.push((0..t).map(|r| if r + 1 == t && terminated { 1.0 } else { 0.0 }).collect());
        if has_success {
            match &ep.success {
                Some(s) => values.push(s.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect()),
                None => {
                    unknown_success += 1;
                    values.push(vec![0.0; t]);
                }
            }
        }
        values.push((0..t).map(|r| f64::from((r as f64 / fps) as f32)).collect());
        values.push((0..t).map(|r| r as f64).collect());
        values.push(vec![episodes as f64; t]);
        values.push((0..t).map(|r| (index + r as i64) as f64).collect());
        values.push(vec![task_index; t]);

        if data.is_none() {
            data = Some(open(files_written)?);
        }
        let file = data.as_mut().expect("opened above");
        let arrays: Vec<ArrayRef> = columns.iter().zip(&values).map(|(c, v)| if c.kind == Kind::Image { image_array(frames) } else { column_array(c, v) }).collect();
        let batch = RecordBatch::try_new(schema.clone(), arrays).map_err(|e| Error::write(&file.path, e))?;
        file.writer.write(&batch).map_err(|e| Error::write(&file.path, e))?;
        file.bytes += row_bytes * t as u64 + frames.iter().map(|f| f.len() as u64).sum::<u64>();
        let mut stats = Vec::with_capacity(columns.len());
        for (c, v) in columns.iter().zip(&values) {
            stats.push(match c.kind {
                Kind::Image => image_stats(frames).map_err(|e| unrepresentable(format!("episode {}: {e}", ep.episode_id)))?,
                _ => episode_stats(v, c.width),
            });
        }
        for (c, s) in columns.iter_mut().zip(&stats) {
            c.add(s);
        }
        rows.push(EpisodeRow { index: episodes, task: ep.source.clone(), length: t as i64, chunk: file.chunk as i64, file: file.file as i64, from: index, to: index + t as i64, stats });
        index += t as i64;
        episodes += 1;
        if rows.len() >= EPISODE_ROWS_PER_WRITE {
            episodes_file.write(&columns, &rows)?;
            rows.clear();
        }
        if file.bytes >= DATA_FILE_MB << 20 {
            let done = data.take().expect("open");
            done.writer.close().map_err(|e| Error::write(&done.path, e))?;
            files_written += 1;
        }
        Ok(())
    })?;
    if let Some(done) = data.take() {
        done.writer.close().map_err(|e| Error::write(&done.path, e))?;
    }
    episodes_file.write(&columns, &rows)?;
    episodes_file.close()?;
    write_tasks(&meta, &tasks)?;
    let mut features = serde_json::Map::new();
    let mut stats = serde_json::Map::new();
    for c in &columns {
        let shape = match (c.kind, image_size) {
            (Kind::Image, Some((w, h))) => vec![h as usize, w as usize, 3],
            _ => c.shape.clone(),
        };
        features.insert(c.name.clone(), serde_json::json!({"dtype": c.dtype(), "shape": shape, "names": c.names}));
        stats.insert(c.name.clone(), c.global());
    }
    let info = serde_json::json!({
        "codebase_version": LEROBOT_VERSION,
        "robot_type": recorded.map(|l| l["robot_type"].clone()).unwrap_or(serde_json::Value::Null),
        "total_episodes": episodes,
        "total_frames": index,
        "total_tasks": tasks.len(),
        "chunks_size": CHUNK_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": 200,
        "fps": if fps.fract() == 0.0 { serde_json::json!(fps as i64) } else { serde_json::json!(fps) },
        "splits": {"train": format!("0:{episodes}")},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": null,
        "features": features,
    });
    for (name, value) in [("info.json", info), ("stats.json", serde_json::Value::Object(stats))] {
        let path = meta.join(name);
        std::fs::write(&path, serde_json::to_string_pretty(&value).expect("serialisable")).map_err(|e| Error::write(&path, e))?;
    }
    if last_lost > 0 {
        dropped.push(format!("{last_lost} episodes' last next observation (LeRobot keeps one state per frame)"));
    }
    if unflagged > 0 {
        dropped.push(format!("{unflagged} episodes ended with neither flag (written as next.done = false, read back as truncated)"));
    }
    if unknown_success > 0 {
        dropped.push(format!("{unknown_success} episodes without success flags written as never successful"));
    }
    if m.sim_state.is_some() {
        dropped.push("the sim_state column (LeRobot has no simulator states)".into());
    }
    Ok(ExportSummary { format: ExportFormat::LeRobot.name(), path: String::new(), episodes: episodes as u64, transitions: index as u64, success: has_success, dropped })
}

/// Episode rows kept before they are written (memory is bounded by this, not the store).
const EPISODE_ROWS_PER_WRITE: usize = 1000;

/// `meta/episodes/chunk-000/file-000.parquet`, written a thousand rows at a time.
struct EpisodesFile {
    path: PathBuf,
    writer: Option<ArrowWriter<File>>,
}

impl EpisodesFile {
    fn new(meta: &Path) -> Result<Self> {
        let dir = meta.join("episodes").join("chunk-000");
        std::fs::create_dir_all(&dir).map_err(|e| Error::write(&dir, e))?;
        Ok(EpisodesFile { path: dir.join("file-000.parquet"), writer: None })
    }

    fn write(&mut self, columns: &[Column], rows: &[EpisodeRow]) -> Result<()> {
        if rows.is_empty() {
            return Ok(());
        }
        let batch = episodes_batch(columns, rows, &self.path)?;
        if self.writer.is_none() {
            let f = File::create(&self.path).map_err(|e| Error::write(&self.path, e))?;
            self.writer = Some(ArrowWriter::try_new(f, batch.schema(), Some(props())).map_err(|e| Error::write(&self.path, e))?);
        }
        self.writer.as_mut().expect("opened above").write(&batch).map_err(|e| Error::write(&self.path, e))
    }

    fn close(self) -> Result<()> {
        if let Some(w) = self.writer {
            w.close().map_err(|e| Error::write(&self.path, e))?;
        }
        Ok(())
    }
}

fn episodes_batch(columns: &[Column], rows: &[EpisodeRow], path: &Path) -> Result<RecordBatch> {
    let mut fields = Vec::new();
    let mut arrays: Vec<ArrayRef> = Vec::new();
    let int = |f: &dyn Fn(&EpisodeRow) -> i64| -> ArrayRef { Arc::new(Int64Array::from_iter_values(rows.iter().map(f))) };
    let mut push = |name: String, a: ArrayRef| {
        fields.push(Field::new(name, a.data_type().clone(), true));
        arrays.push(a);
    };
    push("episode_index".into(), int(&|r| r.index));
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for r in rows {
        tasks.values().append_value(&r.task);
        tasks.append(true);
    }
    push("tasks".into(), Arc::new(tasks.finish()));
    push("length".into(), int(&|r| r.length));
    push("data/chunk_index".into(), int(&|r| r.chunk));
    push("data/file_index".into(), int(&|r| r.file));
    push("dataset_from_index".into(), int(&|r| r.from));
    push("dataset_to_index".into(), int(&|r| r.to));
    for (k, c) in columns.iter().enumerate() {
        // per channel, shape (3, 1, 1), as lerobot writes an image's statistics
        let nested = |values: &mut dyn Iterator<Item = Vec<f64>>| -> ArrayRef {
            let mut b = ListBuilder::new(ListBuilder::new(ListBuilder::new(Float64Builder::new())));
            for v in values {
                for x in v {
                    b.values().values().values().append_value(x);
                    b.values().values().append(true);
                    b.values().append(true);
                }
                b.append(true);
            }
            Arc::new(b.finish())
        };
        let typed = |pick: &dyn Fn(&Stats) -> &Vec<f64>| -> ArrayRef {
            match c.kind {
                Kind::Image => nested(&mut rows.iter().map(|r| pick(&r.stats[k]).clone())),
                Kind::Float => {
                    let mut b = ListBuilder::new(Float64Builder::new());
                    for r in rows {
                        b.values().append_slice(pick(&r.stats[k]));
                        b.append(true);
                    }
                    Arc::new(b.finish())
                }
                Kind::Int => {
                    let mut b = ListBuilder::new(Int64Builder::new());
                    for r in rows {
                        for &v in pick(&r.stats[k]) {
                            b.values().append_value(v as i64);
                        }
                        b.append(true);
                    }
                    Arc::new(b.finish())
                }
                Kind::Bool => {
                    let mut b = ListBuilder::new(BooleanBuilder::new());
                    for r in rows {
                        for &v in pick(&r.stats[k]) {
                            b.values().append_value(v != 0.0);
                        }
                        b.append(true);
                    }
                    Arc::new(b.finish())
                }
            }
        };
        let floats = |get: &dyn Fn(&Stats) -> Vec<f64>| -> ArrayRef {
            if c.kind == Kind::Image {
                return nested(&mut rows.iter().map(|r| get(&r.stats[k])));
            }
            let mut b = ListBuilder::new(Float64Builder::new());
            for r in rows {
                b.values().append_slice(&get(&r.stats[k]));
                b.append(true);
            }
            Arc::new(b.finish())
        };
        push(format!("stats/{}/min", c.name), typed(&|s| &s.min));
        push(format!("stats/{}/max", c.name), typed(&|s| &s.max));
        push(format!("stats/{}/mean", c.name), floats(&|s| s.mean.clone()));
        push(format!("stats/{}/std", c.name), floats(&|s| s.std.clone()));
        let mut count = ListBuilder::new(Int64Builder::new());
        for r in rows {
            count.values().append_value(r.stats[k].count as i64);
            count.append(true);
        }
        push(format!("stats/{}/count", c.name), Arc::new(count.finish()));
        for (q, (_, key)) in QUANTILES.iter().enumerate() {
            push(format!("stats/{}/{key}", c.name), floats(&|s| s.q.iter().map(|v| v[q]).collect()));
        }
    }
    push("meta/episodes/chunk_index".into(), int(&|_| 0));
    push("meta/episodes/file_index".into(), int(&|_| 0));
    RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays).map_err(|e| Error::write(path, e))
}

/// `meta/tasks.parquet`: a pandas frame of `task_index` indexed by the task strings.
fn write_tasks(meta: &Path, tasks: &[String]) -> Result<()> {
    let path = meta.join("tasks.parquet");
    let pandas = serde_json::json!({
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null},
        ],
        "attributes": {},
        "creator": {"library": "pbrl-data", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.0.0",
    });
    let schema = Arc::new(Schema::new_with_metadata(
        vec![Field::new("task_index", DataType::Int64, true), Field::new("__index_level_0__", DataType::LargeUtf8, true)],
        HashMap::from([("pandas".to_string(), pandas.to_string())]),
    ));
    let arrays: Vec<ArrayRef> = vec![Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)), Arc::new(LargeStringArray::from_iter_values(tasks.iter()))];
    let batch = RecordBatch::try_new(schema.clone(), arrays).map_err(|e| Error::write(&path, e))?;
    let f = File::create(&path).map_err(|e| Error::write(&path, e))?;
    let mut w = ArrowWriter::try_new(f, schema, Some(props())).map_err(|e| Error::write(&path, e))?;
    w.write(&batch).map_err(|e| Error::write(&path, e))?;
    w.close().map_err(|e| Error::write(&path, e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `numpy.round(numpy.linspace(0, n - 1, k)).astype(int)` with lerobot's
    /// `estimate_num_samples(n)` for k, as numpy 2.3 printed them: (n, k, sum, first six, last).
    #[test]
    fn frames_are_sampled_as_lerobot_samples_them() {
        let want: [(usize, usize, usize, [usize; 6], usize); 5] = [
            (100, 100, 4950, [0, 1, 2, 3, 4, 5], 99),
            (101, 100, 5000, [0, 1, 2, 3, 4, 5], 100),
            (1000, 177, 88412, [0, 6, 11, 17, 23, 28], 999),
            (5000, 594, 1484703, [0, 8, 17, 25, 34, 42], 4999),
            (123457, 6586, 406540608, [0, 19, 37, 56, 75, 94], 123456),
        ];
        for (n, k, sum, first, last) in want {
            let idx = super::sample_indices(n);
            assert_eq!((idx.len(), idx.iter().sum::<usize>(), &idx[..6], idx[k - 1]), (k, sum, &first[..], last), "n = {n}");
        }
        assert_eq!(super::sample_indices(1), vec![0]);
        assert_eq!(super::sample_indices(7), (0..7).collect::<Vec<_>>());
    }

    #[test]
    fn quantiles_interpolate_as_numpy() {
        // numpy.quantile([1, 2, 3, 4], [0.01, 0.1, 0.5, 0.9, 0.99]) = 1.03, 1.3, 2.5, 3.7, 3.97
        let s = episode_stats(&[3.0, 1.0, 4.0, 2.0], 1);
        let want = [1.03, 1.3, 2.5, 3.7, 3.97];
        for (got, want) in s.q[0].iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        assert_eq!((s.min[0], s.max[0], s.mean[0]), (1.0, 4.0, 2.5));
        assert!((s.std[0] - 1.25f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn aggregates_pool_as_lerobot() {
        // two episodes [1, 2] and [3, 4, 5]: pooled mean 3, population std sqrt(2)
        let mut c = Column::new("x", vec![1], serde_json::Value::Null, Kind::Float);
        c.add(&episode_stats(&[1.0, 2.0], 1));
        c.add(&episode_stats(&[3.0, 4.0, 5.0], 1));
        let g = c.global();
        assert_eq!(g["mean"][0].as_f64(), Some(3.0));
        assert!((g["std"][0].as_f64().unwrap() - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(g["count"][0].as_u64(), Some(5));
        // q50: (2 * 1.5 + 3 * 4) / 5
        assert!((g["q50"][0].as_f64().unwrap() - 3.0).abs() < 1e-12);
        assert_eq!((g["min"][0].as_f64(), g["max"][0].as_f64()), (Some(1.0), Some(5.0)));
    }
}
